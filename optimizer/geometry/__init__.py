"""Curve geometry: NURBS evaluation and its compiled kernels, arc length,
projection (contour error), curve constructors and example curves.

Imports nothing from :mod:`optimizer.planning` or :mod:`optimizer.toolpath`
(an import-linter contract in pyproject.toml)."""
