"""The ``contourfeed`` console entry point: are ``optimizer``, ``models`` and ``service`` ours?

contourfeed installs three top-level packages with generic names. Another
distribution in the same environment that ships a top-level package of one of
these names either shadows ours (it comes first on ``sys.path``) or shares its
folder in ``site-packages`` (pip wrote one package's files over the other's).
Either way the import would give a mixture, and the first symptom would be an
unrelated ``ImportError`` or, worse, a silently different module.

:func:`check_top_level_packages` finds both cases before anything is imported:

* every name is located with :func:`importlib.util.find_spec` (no import) and
  must come from the same folder as ``service`` itself;
* no installed distribution other than contourfeed may list the name among its
  top-level packages (:func:`importlib.metadata.packages_distributions`).

The console script (``contourfeed``, which starts the service too) runs it
before it imports any of the three (:func:`main`). This module has the
distribution's own name, the one top-level name no other project can claim, so
it cannot be shadowed itself. The cure it names is one virtual environment per
project.
"""

from __future__ import annotations

import importlib.metadata
import importlib.util
import re
import sys
from pathlib import Path

__all__ = ["DISTRIBUTION", "TOP_LEVEL", "ShadowedPackage", "check_top_level_packages", "main"]

#: The distribution that owns the packages.
DISTRIBUTION = "contourfeed"
#: The top-level packages it installs.
TOP_LEVEL = ("optimizer", "models", "service")


class ShadowedPackage(RuntimeError):
    """A top-level package name resolves to something that is not contourfeed's."""


def _canonical(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _package_dir(name: str) -> Path | None:
    spec = importlib.util.find_spec(name)
    if spec is None or not spec.submodule_search_locations:
        return None
    return Path(next(iter(spec.submodule_search_locations))).resolve()


def check_top_level_packages() -> None:
    """Raise :class:`ShadowedPackage` naming the package, where it comes from and the cure."""
    own_root = Path(__file__).resolve().parent
    cure = ("install contourfeed in a virtual environment of its own "
            "(python3 dev.py serve makes one in .venv)")
    for name in TOP_LEVEL:
        where = _package_dir(name)
        if where is None or where.parent != own_root:
            found = "is not a package" if where is None else f"is imported from {where}"
            raise ShadowedPackage(
                f"the package {name!r} {found}, not from contourfeed's {own_root / name}: "
                f"another project's {name!r} comes first on sys.path; {cure}")
    owners = importlib.metadata.packages_distributions()
    for name in TOP_LEVEL:
        others = sorted({d for d in owners.get(name, []) if _canonical(d) != DISTRIBUTION})
        if others:
            raise ShadowedPackage(
                f"the distribution {', '.join(others)} also installs a top-level package "
                f"{name!r} into this environment, so its files and contourfeed's share one "
                f"folder; {cure}")


def main() -> None:
    """Console entry point: check the packages, then run the command line."""
    try:
        check_top_level_packages()
    except ShadowedPackage as err:
        sys.stderr.write(f"error: {err}\n")
        raise SystemExit(2) from None
    from service.cli import main as cli_main

    cli_main()
