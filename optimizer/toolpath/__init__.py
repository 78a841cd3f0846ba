"""Toolpaths: the program model (segments, rapids, machine words) and the
readers of G-code, DXF and JSON.

Imports only :mod:`optimizer.geometry` and :mod:`optimizer.errors` of the
optimizer (an import-linter contract in pyproject.toml)."""
