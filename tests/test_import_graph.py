"""No import cycles between the modules of ``optimizer``, ``models`` and ``service``.

The graph is grimp's (import-linter's graph library): every ``import`` statement
of a module, at the top or inside a function, is an edge; imports under
``if TYPE_CHECKING:`` are left out (they never run, so they cannot form a cycle
at import time). A cycle is a strongly connected component of more than one
module (Tarjan's algorithm); the test names one closed chain through each.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable

import grimp
import pytest

PACKAGES = ("optimizer", "models", "service")

#: Cycles that exist today in modules other work is rewriting, with the owner of the
#: files. An entry must go as soon as its cycle is gone (the test fails on a stale
#: entry), and nothing may be added: the list only shrinks.
KNOWN_CYCLES: dict[frozenset[str], str] = {}


def _graph(*packages: str) -> grimp.ImportGraph:
    return grimp.build_graph(*packages, exclude_type_checking_imports=True, cache_dir=None)


def strongly_connected(graph: grimp.ImportGraph) -> list[frozenset[str]]:
    """Strongly connected components with more than one module (iterative Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[frozenset[str]] = []
    for root in sorted(graph.modules):
        if root in index:
            continue
        work = [(root, iter(sorted(graph.find_modules_directly_imported_by(root))))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append(
                        (child, iter(sorted(graph.find_modules_directly_imported_by(child)))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                parent = work[-1][0]
                low[parent] = min(low[parent], low[node])
            if low[node] == index[node]:
                component = set()
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.add(member)
                    if member == node:
                        break
                if len(component) > 1:
                    found.append(frozenset(component))
    return found


def closed_chain(graph: grimp.ImportGraph, component: Iterable[str]) -> list[str]:
    """One import chain ``a -> b -> ... -> a`` inside a strongly connected component."""
    members = set(component)
    start = min(members)
    previous: dict[str, str] = {}
    queue = deque([start])
    while queue:
        node = queue.popleft()
        for child in sorted(graph.find_modules_directly_imported_by(node)):
            if child == start:
                chain = [start]
                while node != start:
                    chain.append(node)
                    node = previous[node]
                return [start, *reversed(chain[1:]), start]
            if child in members and child not in previous:
                previous[child] = node
                queue.append(child)
    raise AssertionError(f"{sorted(members)} is not strongly connected")


def describe(graph: grimp.ImportGraph, component: Iterable[str]) -> str:
    chain = closed_chain(graph, component)
    lines = []
    for importer, imported in zip(chain, chain[1:], strict=False):
        details = graph.get_import_details(importer=importer, imported=imported)
        where = ", ".join(f"line {d['line_number']}" for d in details)
        lines.append(f"{importer} -> {imported} ({where})")
    return "\n  ".join(lines)


def test_no_import_cycles():
    graph = _graph(*PACKAGES)
    cycles = strongly_connected(graph)
    new = [c for c in cycles if c not in KNOWN_CYCLES]
    assert not new, "import cycles:\n  " + "\n\n  ".join(describe(graph, c) for c in new)
    stale = [f"{sorted(c)} ({owner})" for c, owner in KNOWN_CYCLES.items() if c not in cycles]
    assert not stale, f"no longer cycles, delete from KNOWN_CYCLES: {stale}"


def _write(root, files: dict[str, str]) -> None:
    for name, body in files.items():
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(body)


@pytest.fixture
def toy(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(tmp_path))
    return tmp_path


def test_a_cycle_through_a_function_level_import_is_found_and_named(toy):
    _write(toy, {
        "toycycle/__init__.py": "",
        "toycycle/a.py": "import toycycle.b\n",
        "toycycle/b.py": "def f():\n    from toycycle import c\n    return c\n",
        "toycycle/c.py": "from toycycle.a import *\n",
        "toycycle/d.py": "import toycycle.a\n",
    })
    graph = _graph("toycycle")
    cycles = strongly_connected(graph)
    assert cycles == [frozenset({"toycycle.a", "toycycle.b", "toycycle.c"})]
    text = describe(graph, cycles[0])
    assert text.splitlines()[0] == "toycycle.a -> toycycle.b (line 1)"
    assert "toycycle.b -> toycycle.c (line 2)" in text
    assert text.endswith("toycycle.c -> toycycle.a (line 1)")


def test_a_type_checking_import_back_is_not_a_cycle(toy):
    _write(toy, {
        "toytc/__init__.py": "",
        "toytc/curve.py": "import toytc.table\n",
        "toytc/table.py": ("from typing import TYPE_CHECKING\n"
                           "if TYPE_CHECKING:\n    from toytc.curve import Curve\n"),
    })
    assert strongly_connected(_graph("toytc")) == []
