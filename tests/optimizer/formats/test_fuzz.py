"""Fuzzing: random and garbled JSON and G-code give a Program or a ToolpathError, nothing else.

Hypothesis runs derandomized (the same examples every run), a few hundred
examples per reader. For a longer random campaign set
``CONTOURFEED_FUZZ_EXAMPLES=5000`` (examples are then drawn at random).
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from optimizer.errors import ToolpathError
from optimizer.toolpath.formats import parse_toolpath
from optimizer.toolpath.program import Program

TOOLPATHS = Path(__file__).resolve().parents[2] / "data" / "linuxcnc"
_CAMPAIGN = os.environ.get("CONTOURFEED_FUZZ_EXAMPLES")
FUZZ = settings(max_examples=int(_CAMPAIGN or 300), deadline=None, derandomize=not _CAMPAIGN,
                database=None, suppress_health_check=[HealthCheck.too_slow])


def outcome(data, fmt: str) -> None:
    """The reader returns a Program or raises a ToolpathError that names the input."""
    try:
        program = parse_toolpath(data, fmt, "fuzz")
    except ToolpathError as err:
        assert err.file == "fuzz"
        assert str(err).startswith("fuzz")
        assert "\n" not in str(err)
        return
    assert isinstance(program, Program)
    for seg in program.segments:
        assert math.isfinite(seg.curve.length)


numbers = st.one_of(
    st.integers(-(10**6), 10**6),
    st.floats(allow_nan=False, allow_infinity=False),
    st.sampled_from([0, -1, 1, 2, 3, 25, 10**400, 0.5, 1e308]),
)
json_values = st.recursive(
    st.none() | st.booleans() | numbers | st.text(max_size=8),
    lambda children: st.lists(children, max_size=6)
    | st.dictionaries(st.sampled_from(["degree", "control_points", "weights", "knots", "x",
                                       "segments", "units", "feed_mm_min"])
                      | st.text(max_size=4),
                      children, max_size=6),
    max_leaves=40,
)
points = st.lists(st.lists(numbers, min_size=1, max_size=3), min_size=0, max_size=8)
segments = st.fixed_dictionaries(
    {"degree": numbers, "control_points": points},
    optional={"weights": st.lists(numbers, max_size=9), "knots": st.lists(numbers, max_size=14),
              "feed_mm_min": numbers, "units": st.sampled_from(["mm", "inch", "cm", 1])},
)
near_valid = st.one_of(segments, st.fixed_dictionaries(
    {"segments": st.lists(segments, max_size=3)},
    optional={"units": st.sampled_from(["mm", "inch", "m", None])},
))
VALID_JSON = json.dumps({"units": "mm", "segments": [
    {"degree": 2, "control_points": [[0, 0], [1, 2], [3, 1], [4, 0]],
     "weights": [1, 2, 1, 1], "knots": [0, 0, 0, 0.5, 1, 1, 1]}]})


@FUZZ
@given(json_values)
def test_random_json_documents(doc):
    outcome(json.dumps(doc), "json")


@FUZZ
@given(near_valid)
def test_near_valid_json_documents(doc):
    outcome(json.dumps(doc), "json")


@FUZZ
@given(st.data())
def test_garbled_json_text(data):
    text = list(VALID_JSON)
    for _ in range(data.draw(st.integers(1, 6))):
        i = data.draw(st.integers(0, len(text) - 1))
        op = data.draw(st.sampled_from(["delete", "insert", "replace"]))
        ch = data.draw(st.sampled_from(list('{}[],:"0123456789.-eE truenull\n') + ["\x00"]))
        if op == "delete":
            del text[i]
        elif op == "insert":
            text.insert(i, ch)
        else:
            text[i] = ch
    outcome("".join(text), "json")
    outcome("".join(text).encode("utf-8", "surrogatepass")[:-1], "json")


GCODE_ALPHABET = list("GXYZIJKRPQLFMNOST#<>[]()=;/%.-+*ED ") + list("0123456789") + \
    ["\n", "\n", "G5.2 ", "G5.3\n", "G6.2 ", "G1 ", "G0 ", "G2 ", "G3 ", "F100 ", "K1 ",
     "P2 ", "R1 ", "#1=", "[1+2]", "ATAN[1]/[2]", "SQRT[", "**", "MOD", "G20\n", "G91\n"]


@FUZZ
@given(st.lists(st.sampled_from(GCODE_ALPHABET), max_size=80))
def test_random_gcode_texts(tokens):
    outcome("".join(tokens), "gcode")


def _real_lines() -> list[str]:
    lines: list[str] = []
    for name in ("g5_butterfly-xy.ngc", "g6_curva_stella_v1.ngc", "g6_homer_v1.ngc"):
        lines += (TOOLPATHS / name).read_text().splitlines()[:60]
    return lines


REAL_LINES = _real_lines()


@FUZZ
@given(st.data())
def test_garbled_real_gcode(data):
    lines = list(REAL_LINES)
    start = data.draw(st.integers(0, len(lines) - 1))
    chunk = lines[start:start + data.draw(st.integers(1, 60))]
    for _ in range(data.draw(st.integers(0, 8))):
        k = data.draw(st.integers(0, len(chunk) - 1))
        line = chunk[k]
        j = data.draw(st.integers(0, max(0, len(line))))
        tok = data.draw(st.sampled_from(GCODE_ALPHABET))
        action = data.draw(st.sampled_from(["insert", "cut", "drop", "dup"]))
        if action == "insert":
            chunk[k] = line[:j] + tok + line[j:]
        elif action == "cut":
            chunk[k] = line[:j]
        elif action == "drop" and len(chunk) > 1:
            del chunk[k]
        else:
            chunk.insert(k, line)
    text = "\n".join(chunk)
    outcome(text, "gcode")
    outcome(text.encode("latin-1", "replace"), "gcode")


@settings(max_examples=100, deadline=None, derandomize=True, database=None)
@given(st.data())
def test_random_g5_blocks_follow_linuxcnc_rules(data):
    """Generated G5.2 programs: current position first, LinuxCNC knots, units converted."""
    import numpy as np

    from optimizer.toolpath.formats.gcode import linuxcnc_g5_knots

    coord = st.floats(-500, 500, allow_nan=False).map(lambda v: round(v, 4))
    n = data.draw(st.integers(2, 12))
    pts = data.draw(st.lists(st.tuples(coord, coord), min_size=n, max_size=n))
    weights = data.draw(st.lists(st.floats(0.1, 10).map(lambda v: round(v, 3)),
                                 min_size=n, max_size=n))
    start = data.draw(st.tuples(coord, coord))
    assume(len({start, *pts}) > 1)  # coincident points: a zero-length segment, refused
    order = data.draw(st.integers(1, n + 1))
    inch = data.draw(st.booleans())
    xy_on_g52 = data.draw(st.booleans())
    lines = ["G20" if inch else "G21", f"G0 X{start[0]} Y{start[1]}", "F100"]
    if xy_on_g52:
        lines.append(f"G5.2 X{pts[0][0]} Y{pts[0][1]} P{weights[0]} L{order}")
    else:
        lines.append(f"G5.2 P1 L{order}")
        lines.append(f"X{pts[0][0]} Y{pts[0][1]} P{weights[0]}")
    lines += [f"X{x} Y{y} P{w}" for (x, y), w in zip(pts[1:], weights[1:], strict=True)]
    lines.append("G5.3")
    program = parse_toolpath("\n".join(lines), "gcode", "g5")
    curve = program.segments[0].curve
    k = max(3, order)
    scale = 25.4 if inch else 1.0
    assert curve.degree == k - 1
    np.testing.assert_allclose(curve.control_points,
                               np.array([start, *pts]) * scale, rtol=1e-15, atol=0)
    np.testing.assert_array_equal(curve.weights, [1.0, *weights])
    np.testing.assert_array_equal(curve.knots, linuxcnc_g5_knots(n + 1, k))


@settings(max_examples=100, deadline=None, derandomize=True, database=None)
@given(st.data())
def test_random_g6_blocks_follow_linuxcnc_rules(data):
    """Generated G6.2 programs with clamped integer knots parse to exactly those data."""
    import numpy as np

    coord = st.floats(-500, 500, allow_nan=False).map(lambda v: round(v, 4))
    order = data.draw(st.integers(2, 6))
    n = data.draw(st.integers(order, 14))
    pts = data.draw(st.lists(st.tuples(coord, coord), min_size=n, max_size=n))
    assume(len(set(pts)) > 1)  # coincident points: a zero-length segment, refused
    weights = data.draw(st.lists(st.floats(0.1, 10).map(lambda v: round(v, 3)),
                                 min_size=n, max_size=n))
    # interior knots: non-decreasing integers, multiplicity < order so no early close
    steps = data.draw(st.lists(st.integers(0, 2), min_size=n - order, max_size=n - order))
    interior, k = [], 0
    for step in steps:
        k += step
        if len(interior) >= order - 2 and all(v == k for v in interior[-(order - 1):]):
            k += 1
        interior.append(k)
    interior = [v + 1 for v in interior]  # strictly after the clamped zeros
    last = (interior[-1] if interior else 0) + 1
    knots = [0] * order + interior + [last] * order
    inch = data.draw(st.booleans())
    lines = ["G20" if inch else "G21", f"G0 X{pts[0][0]} Y{pts[0][1]}", "F100"]
    for i, ((x, y), w) in enumerate(zip(pts, weights, strict=True)):
        head = f"G6.2 P{order} Q1 " if i == 0 else ""
        lines.append(f"{head}X{x} Y{y} R{w} K{knots[i]}")
    lines += [f"G6.2 K{last}"] * order
    lines.append(f"G1 X{pts[-1][0]} Y{pts[-1][1]} Z1")
    try:
        program = parse_toolpath("\n".join(lines), "gcode", "g6")
    except ToolpathError as err:
        # the only refusal expected: a generated curve that does not start on the
        # current position cannot happen with clamped knots
        raise AssertionError(str(err)) from None
    curve = program.segments[0].curve
    scale = 25.4 if inch else 1.0
    assert curve.degree == order - 1
    np.testing.assert_allclose(curve.control_points, np.array(pts) * scale, rtol=1e-15, atol=0)
    np.testing.assert_array_equal(curve.weights, weights)
    np.testing.assert_array_equal(curve.knots, knots)
