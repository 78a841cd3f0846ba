"""No function of the library code (``optimizer``, ``models``, ``service``) is over 120 lines.

A function's length is counted from its ``def`` line (decorators excluded) to its
last line, docstring and comments included, as ``ast`` reports them; nested
functions count inside their parent and on their own.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("optimizer", "models", "service")
MAX_LINES = 120

#: Functions over the limit today in files other work is rewriting, with the owner
#: of the file. An entry must go as soon as its function is short enough (the test
#: fails on a stale entry), and nothing may be added: the list only shrinks.
KNOWN_LONG: dict[str, str] = {}


def long_functions(root: Path, packages: tuple[str, ...] = PACKAGES,
                   limit: int = MAX_LINES) -> dict[str, int]:
    """``{"path::Qualified.name": lines}`` of every function longer than ``limit`` lines."""
    found: dict[str, int] = {}

    def visit(node: ast.AST, path: str, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.ClassDef):
                visit(child, path, f"{prefix}{child.name}.")
            elif isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef):
                lines = (child.end_lineno or child.lineno) - child.lineno + 1
                if lines > limit:
                    found[f"{path}::{prefix}{child.name}"] = lines
                visit(child, path, f"{prefix}{child.name}.")
            else:
                visit(child, path, prefix)

    for package in packages:
        for file in sorted((root / package).rglob("*.py")):
            path = file.relative_to(root).as_posix()
            visit(ast.parse(file.read_text(), filename=path), path, "")
    return found


def test_no_function_is_over_the_limit():
    found = long_functions(ROOT)
    new = {name: n for name, n in found.items() if name not in KNOWN_LONG}
    assert not new, f"functions over {MAX_LINES} lines: " + ", ".join(
        f"{name} ({n} lines)" for name, n in sorted(new.items()))
    stale = sorted(set(KNOWN_LONG) - set(found))
    assert not stale, f"no longer over {MAX_LINES} lines, delete from KNOWN_LONG: {stale}"


def test_the_count_names_methods_and_nested_functions(tmp_path):
    def body(indent: int) -> str:  # MAX_LINES - 1 statement lines
        return "\n".join(" " * indent + f"x{i} = {i}" for i in range(MAX_LINES - 1))

    (tmp_path / "pkg").mkdir()
    (tmp_path / "pkg" / "m.py").write_text(
        f"def short():\n    return 1\n\n"
        f"def exact():\n{body(4)}\n\n"
        f"class C:\n    @property\n    def long(self):\n{body(8)}\n        y = 0\n\n"
        f"def outer():\n    def inner():\n{body(8)}\n        y = 0\n    return inner\n")
    found = long_functions(tmp_path, ("pkg",))
    assert found == {"pkg/m.py::C.long": MAX_LINES + 1, "pkg/m.py::outer": MAX_LINES + 3,
                     "pkg/m.py::outer.inner": MAX_LINES + 1}
