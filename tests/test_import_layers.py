"""Imports go one way: the import-linter contracts in ``pyproject.toml``
([tool.importlinter]): ``service -> optimizer -> models`` (layers), and the geometry
modules of the optimizer never import its planning modules (forbidden)."""

from __future__ import annotations

import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LINT_IMPORTS = Path(sys.executable).with_name("lint-imports")
CONFIG = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]


def _lint(cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(LINT_IMPORTS), "--config", "pyproject.toml", "--no-cache"],
                          cwd=cwd, capture_output=True, text=True, timeout=300,
                          env={"PYTHONPATH": str(cwd), "PATH": "/usr/bin:/bin"})


def _toml_list(values: list[str]) -> str:
    return "[" + ", ".join(f'"{v}"' for v in values) + "]"


def _toy(root: Path, contract: dict, files: dict[str, str]) -> None:
    """Toy packages holding every module ``contract`` names, plus ``files``; its config."""
    modules = {m for key in ("layers", "source_modules", "forbidden_modules")
               for m in contract.get(key, [])}
    for module in sorted(modules | set(CONFIG["root_packages"])):
        parts = module.split(".")
        for depth in range(1, len(parts) + 1):
            package = root.joinpath(*parts[:depth])
            package.mkdir(exist_ok=True)
            (package / "__init__.py").touch()
    for name, body in files.items():
        (root / name).write_text(body)
    lines = ["[tool.importlinter]", f"root_packages = {_toml_list(CONFIG['root_packages'])}",
             "", "[[tool.importlinter.contracts]]", f'name = "{contract["name"]}"',
             f'type = "{contract["type"]}"']
    lines += [f"{key} = {_toml_list(contract[key])}"
              for key in ("layers", "source_modules", "forbidden_modules") if key in contract]
    (root / "pyproject.toml").write_text("\n".join(lines) + "\n")


def _contracts(kind: str) -> list[dict]:
    return [c for c in CONFIG["contracts"] if c["type"] == kind]


def test_the_contracts_are_kept():
    run = _lint(ROOT)
    assert run.returncode == 0, run.stdout + run.stderr
    n = len(CONFIG["contracts"])
    assert n >= 2 and re.search(rf"\b{n} kept, 0 broken", run.stdout), run.stdout


def test_the_layers_contract_catches_an_upward_import(tmp_path):
    (layers,) = _contracts("layers")
    _toy(tmp_path, layers, {"models/__init__.py": "import service\n"})
    run = _lint(tmp_path)
    assert run.returncode != 0
    assert "BROKEN" in run.stdout and "models -> service" in run.stdout


@pytest.mark.parametrize("contract", _contracts("forbidden"), ids=lambda c: c["name"])
def test_a_forbidden_contract_catches_a_function_level_import(tmp_path, contract):
    source, forbidden = contract["source_modules"][-1], contract["forbidden_modules"][0]
    path = Path(*source.split(".")) / "__init__.py"
    _toy(tmp_path, contract, {path.as_posix(): f"def f():\n    import {forbidden}\n"})
    run = _lint(tmp_path)
    assert run.returncode != 0
    assert "BROKEN" in run.stdout and f"{source} -> {forbidden}" in run.stdout, run.stdout
