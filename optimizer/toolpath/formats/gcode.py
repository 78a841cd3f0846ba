"""LinuxCNC G-code (rs274ngc dialect) reader for NURBS toolpaths.

Reads what LinuxCNC's interpreter would cut in the XY plane and returns it as
a :class:`~optimizer.toolpath.program.Program`:

- ``G5.2``/``G5.3`` NURBS blocks (weight ``P``, order ``L``). As in
  ``Interp::convert_nurbs`` (``src/emc/rs274ngc/interp_convert.cc``), the
  first control point is always the *current position*; X/Y on the ``G5.2``
  line itself is the second control point. The order is 3 unless an ``L``
  word greater than 3 is given. The knot vector is the one
  ``knot_vector_creator`` (``nurbs_additional_functions.cc``) builds: ``order``
  zeros, ``1 .. n - order + 1``, then ``n - order + 1`` repeated ``order``
  times, for n control points.
- ``G6.2`` NURBS blocks (weight ``R``, knot ``K``, order ``P``, method ``Q``),
  as in the ``G_6_2`` branch of ``Interp::convert_nurbs``: every line with X/Y
  or K is one entry; the block is fed on the line where its last ``P`` knots
  become equal; the first ``entries - P`` lines are the control points and the
  ``K`` of all entries the knot vector (``NURBS_G6_FEED``,
  ``nurbs_g6_knot_vector_creator``). ``Q`` picks LinuxCNC's interpolation
  method and does not change the curve; it is validated (1, 2 or 3) and ignored.
- ``G0`` rapids (kept as metadata), ``G1`` lines, ``G2``/``G3`` arcs (I/J or R,
  ``G90.1``/``G91.1``), exact as rational quadratic NURBS.
- ``G93`` inverse time (``F`` on every ``G1``/``G2``/``G3`` line: 1 / minutes of the
  move; the segment's feed is its length times ``F``) and ``G94`` (back to units per
  minute, which needs a new ``F``); NURBS blocks in ``G93`` are refused.
- ``G20``/``G21`` units (everything is returned in mm), ``G90``/``G91``,
  ``G17`` (``G18``/``G19`` are rejected), modal ``F`` words, modal motion.
- ``( )`` and ``;`` comments, ``N`` words, ``#n = expr`` and ``#<name> = expr``
  parameters with ``[ ]`` expressions (operators ``** * / MOD + - EQ NE GT GE
  LT LE AND OR XOR`` and LinuxCNC's functions), read with LinuxCNC's rule that
  assignments on a line take effect after the line.

Anything else that changes the path (cutter compensation, canned cycles,
coordinate offsets, ``O`` words, other planes, helices) is refused with a
:class:`~optimizer.errors.ToolpathError` naming the file, the line and the word.
See ``docs/TOOLPATH_FORMATS.md`` for the full list.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import NoReturn

import numpy as np

from optimizer.errors import ToolpathError
from optimizer.geometry.examples import arc_nurbs, line_nurbs
from optimizer.geometry.nurbs import Nurbs
from optimizer.toolpath.formats.bounds import (
    MAX_DEGREE,
    coordinate_problem,
    discontinuity_problem,
    weight_ratio_problem,
    zero_length_problem,
)
from optimizer.toolpath.program import MachineWord, Program, RapidMove, Segment

__all__ = ["read_gcode", "linuxcnc_g5_knots"]

logger = logging.getLogger(__name__)

MM_PER_INCH = 25.4
#: LinuxCNC's RS274NGC_MAX_PARAMETERS: numbered parameters are #1 .. #5601.
MAX_PARAMETER = 5601
#: ``RADIUS_TOLERANCE_MM`` of rs274ngc (0.00005 inch): smallest arc radius.
RADIUS_TOLERANCE_MM = 0.00005 * MM_PER_INCH
#: ``CENTER_ARC_RADIUS_TOLERANCE_MM`` / ``_INCH`` and ``SPIRAL_RELATIVE_TOLERANCE``.
SPIRAL_ABS_TOLERANCE_MM = 2 * 0.01 * math.sqrt(2.0)
SPIRAL_ABS_TOLERANCE_INCH_IN_MM = 2 * 0.001 * math.sqrt(2.0) * MM_PER_INCH
SPIRAL_REL_TOLERANCE = 0.001
#: A G6.2 curve must start where the tool is (mm).
START_TOLERANCE_MM = 1e-4
#: X/Y changes below this are not XY motion (mm).
XY_TOLERANCE_MM = 1e-9
#: Longest line we read (a guard against garbage, LinuxCNC's LINELEN is 256).
MAX_LINE_CHARS = 4096

# G codes are keyed by round(10 * value): G5.2 -> 52, G90.1 -> 901, G0 -> 0.
_MOTION = {0: "G0", 10: "G1", 20: "G2", 30: "G3", 52: "G5.2", 53: "G5.3", 62: "G6.2", 800: "G80"}
_SKIPPED = {
    40: "G4 dwell",
    400: "G40 cutter compensation off",
    430: "G43 tool length offset",
    431: "G43.1 tool length offset",
    490: "G49 tool length offset cancel",
    540: "G54",
    550: "G55",
    560: "G56",
    570: "G57",
    580: "G58",
    590: "G59",
    591: "G59.1",
    592: "G59.2",
    593: "G59.3",
    610: "G61 exact path",
    611: "G61.1 exact stop",
    640: "G64 path blending",
    960: "G96 constant surface speed",
    970: "G97 spindle RPM mode",
    980: "G98",
    990: "G99",
    80: "G8 radius mode",
}
_REFUSED = {
    50: "G5 cubic spline",
    51: "G5.1 quadratic spline",
    70: "G7 lathe diameter mode",
    100: "G10 (setting offsets)",
    180: "G18 plane (XZ) is not supported, only G17 (XY)",
    190: "G19 plane (YZ) is not supported, only G17 (XY)",
    171: "G17.1 plane (UV) is not supported, only G17 (XY)",
    181: "G18.1 plane (WU) is not supported, only G17 (XY)",
    191: "G19.1 plane (VW) is not supported, only G17 (XY)",
    280: "G28 (go to predefined position)",
    281: "G28.1",
    300: "G30 (go to predefined position)",
    301: "G30.1",
    330: "G33 spindle synchronized motion",
    331: "G33.1 rigid tapping",
    410: "G41 cutter radius compensation",
    411: "G41.1 cutter radius compensation",
    420: "G42 cutter radius compensation",
    421: "G42.1 cutter radius compensation",
    520: "G52 local offset",
    530: "G53 machine coordinates",
    700: "G70 lathe finishing cycle",
    710: "G71 lathe roughing cycle",
    720: "G72 lathe roughing cycle",
    730: "G73 canned cycle",
    740: "G74 canned cycle",
    760: "G76 threading cycle",
    920: "G92 coordinate offset",
    921: "G92.1",
    922: "G92.2",
    923: "G92.3",
    950: "G95 feed per revolution",
}
_REFUSED.update({c: f"G{c // 10} canned cycle" for c in range(810, 900, 10)})
_REFUSED.update({c: f"G38.{c - 380} probing" for c in range(382, 386)})
_UNITS = {200: MM_PER_INCH, 210: 1.0}
_FEED_MODES = {930: True, 940: False}
_DISTANCE = {900: True, 910: False}
_ARC_DISTANCE = {901: True, 911: False}
_PROGRAM_END = {2, 30}
_AXIS_LETTERS = "XYZ"
_OTHER_AXES = "ABCUVW"


def linuxcnc_g5_knots(n_control_points: int, order: int) -> np.ndarray:
    """The knot vector LinuxCNC builds for a ``G5.2`` block.

    ``knot_vector_creator(n, k)`` in ``nurbs_additional_functions.cc`` with
    ``n = n_control_points - 1`` and ``k = order``: ``k`` zeros, then
    ``1, 2, ..., n - k + 1``, then ``n - k + 2`` repeated ``k`` times.

    Parameters
    ----------
    n_control_points : int
        Number of control points (the current position included).
    order : int
        Order ``k = degree + 1``.

    Returns
    -------
    numpy.ndarray, shape (n_control_points + order,)
        Clamped uniform integer knots on ``[0, n_control_points - order + 1]``.

    Examples
    --------
    >>> linuxcnc_g5_knots(5, 3).tolist()
    [0.0, 0.0, 0.0, 1.0, 2.0, 3.0, 3.0, 3.0]
    """
    n, k = n_control_points - 1, order
    values = [0.0 if i < k else float(i - k + 1) if i <= n else float(n - k + 2)
              for i in range(n + k + 1)]
    return np.array(values)


# --------------------------------------------------------------------------- lexing


@dataclass
class _Block:
    """The words of one line, values already evaluated."""

    number: int
    words: dict[str, float] = field(default_factory=dict)
    gcodes: list[int] = field(default_factory=list)
    mcodes: list[int] = field(default_factory=list)
    assignments: list[tuple[object, float]] = field(default_factory=list)

    @property
    def empty(self) -> bool:
        return not (self.words or self.gcodes or self.mcodes or self.assignments)


def _degrees(f: Callable[[float], float]) -> Callable[[float], float]:
    return lambda x: f(math.radians(x))


def _round_half_away(x: float) -> float:
    return float(math.floor(x + 0.5)) if x >= 0 else -float(math.floor(-x + 0.5))


_FUNCTIONS: dict[str, Callable[[float], float]] = {
    "ABS": abs,
    "ACOS": lambda x: math.degrees(math.acos(x)),
    "ASIN": lambda x: math.degrees(math.asin(x)),
    "COS": _degrees(math.cos),
    "EXP": math.exp,
    "FIX": lambda x: float(math.floor(x)),
    "FUP": lambda x: float(math.ceil(x)),
    "ROUND": _round_half_away,
    "LN": math.log,
    "SIN": _degrees(math.sin),
    "SQRT": math.sqrt,
    "TAN": _degrees(math.tan),
}


def _bool(x: bool) -> float:
    return 1.0 if x else 0.0


def _mod(a: float, b: float) -> float:
    return a - b * math.floor(a / b)


def _power(a: float, b: float) -> float:
    out = a**b
    if isinstance(out, complex):
        raise ValueError(f"{a:g} ** {b:g} is not a real number")
    return float(out)


# precedence levels, lowest first; each operator maps to its function
_BINARY: list[dict[str, Callable[[float, float], float]]] = [
    {
        "AND": lambda a, b: _bool(a != 0 and b != 0),
        "XOR": lambda a, b: _bool((a != 0) != (b != 0)),
        "OR": lambda a, b: _bool(a != 0 or b != 0),
    },
    {
        "EQ": lambda a, b: _bool(a == b),
        "NE": lambda a, b: _bool(a != b),
        "GT": lambda a, b: _bool(a > b),
        "GE": lambda a, b: _bool(a >= b),
        "LT": lambda a, b: _bool(a < b),
        "LE": lambda a, b: _bool(a <= b),
    },
    {"+": lambda a, b: a + b, "-": lambda a, b: a - b},
    {"*": lambda a, b: a * b, "/": lambda a, b: a / b, "MOD": _mod},
    {"**": lambda a, b: _power(a, b)},
]


class _LineReader:
    """Reads the words of one line; evaluates numbers, parameters and expressions."""

    def __init__(self, text: str, number: int, params: dict[object, float],
                 fail: Callable[[str], NoReturn]) -> None:
        self.s = text
        self.i = 0
        self.number = number
        self.params = params
        self.fail = fail

    # -- characters
    def peek(self, k: int = 0) -> str:
        j = self.i + k
        return self.s[j] if j < len(self.s) else ""

    def expect(self, c: str, what: str) -> None:
        if self.peek() != c:
            got = repr(self.peek()) if self.peek() else "end of line"
            self.fail(f"expected '{c}' {what}, got {got}")
        self.i += 1

    # -- values
    def number_literal(self) -> float:
        j = self.i
        while self.peek().isdigit() or self.peek() == ".":
            self.i += 1
        text = self.s[j : self.i]
        if text.count(".") > 1 or text in ("", "."):
            self.fail(f"bad number {text!r}" if text else "number expected")
        return float(text)

    def real_value(self) -> float:
        c = self.peek()
        if c == "[":
            self.i += 1
            v = self.expression()
            self.expect("]", "to close the expression")
            return v
        if c in "+-" and c:
            self.i += 1
            v = self.real_value()
            return -v if c == "-" else v
        if c == "#":
            self.i += 1
            return self.param_value(self.param_key())
        if c.isalpha():
            return self.function()
        if c.isdigit() or c == ".":
            return self.number_literal()
        self.fail("number expected" if not c else f"number expected, got {c!r}")
        raise AssertionError  # pragma: no cover - fail raises

    def function(self) -> float:
        j = self.i
        while self.peek().isalpha():
            self.i += 1
        name = self.s[j : self.i]
        if name == "ATAN":
            self.expect("[", "after ATAN")
            y = self.expression()
            self.expect("]", "after ATAN's first argument")
            self.expect("/", "in ATAN[y]/[x]")
            self.expect("[", "in ATAN[y]/[x]")
            x = self.expression()
            self.expect("]", "after ATAN's second argument")
            return math.degrees(math.atan2(y, x))
        if name == "EXISTS":
            self.expect("[", "after EXISTS")
            self.expect("#", "in EXISTS[#<name>]")
            key = self.param_key()
            self.expect("]", "after EXISTS's argument")
            return _bool(key in self.params)
        fn = _FUNCTIONS.get(name)
        if fn is None:
            self.fail(f"unknown function or misplaced letters {name!r}")
        self.expect("[", f"after {name}")
        v = self.expression()
        self.expect("]", f"after {name}'s argument")
        return fn(v)

    def expression(self, level: int = 0) -> float:
        if level == len(_BINARY):
            return self.real_value()
        ops = _BINARY[level]
        left = self.expression(level + 1)
        while True:
            op = next((o for o in sorted(ops, key=len, reverse=True)
                       if self.s.startswith(o, self.i)), None)
            if op is None:
                return left
            self.i += len(op)
            right = self.expression(level + 1)
            left = ops[op](left, right)

    def param_key(self) -> object:
        if self.peek() == "<":
            j = self.s.find(">", self.i)
            if j < 0:
                self.fail("named parameter '#<' is not closed by '>'")
            name = self.s[self.i + 1 : j].lower()
            if not name:
                self.fail("empty parameter name '#<>'")
            self.i = j + 1
            return name
        v = self.real_value()
        if abs(v - round(v)) > 1e-6 or not 1 <= round(v) <= MAX_PARAMETER:
            self.fail(f"parameter number must be an integer 1..{MAX_PARAMETER}, got #{v:g}")
        return int(round(v))

    def param_value(self, key: object) -> float:
        if key in self.params:
            return self.params[key]
        if isinstance(key, str):
            self.fail(f"named parameter #<{key}> is not defined")
        return 0.0  # unset numbered parameters read as 0, as in LinuxCNC

    # -- the line
    def read(self) -> _Block:
        block = _Block(self.number)
        if self.peek() == "N":
            self.i += 1
            while self.peek().isdigit() or self.peek() == ".":
                self.i += 1
        while self.i < len(self.s):
            c = self.peek()
            if c == "#":
                self.i += 1
                key = self.param_key()
                self.expect("=", "in a parameter assignment '#n=value'")
                block.assignments.append((key, self.real_value()))
                continue
            if c == "O":
                self.fail("O-word subroutines and control flow are not supported")
            if not c.isalpha():
                self.fail(f"unexpected character {c!r}")
            self.i += 1
            value = self.real_value()
            if not math.isfinite(value):
                self.fail(f"{c} word is not a finite number")
            if c == "G":
                code = round(value * 10)
                if abs(value * 10 - code) > 1e-6:
                    self.fail(f"G{value:g} is not a G-code")
                block.gcodes.append(code)
            elif c == "M":
                if value != round(value):
                    self.fail(f"M{value:g} is not an M-code")
                block.mcodes.append(int(value))
            elif c in block.words:
                self.fail(f"{c} word appears twice on one line")
            else:
                block.words[c] = value
        return block


def _strip_comments(line: str, fail: Callable[[str], NoReturn]) -> str:
    """Remove ``( )`` and ``;`` comments and all white space; upper-case the rest."""
    out = []
    i = 0
    while i < len(line):
        c = line[i]
        if c == ";":
            break
        if c == "(":
            j = line.find(")", i + 1)
            if j < 0:
                fail("comment '(' is not closed by ')'")
            i = j + 1
            continue
        if c == ")":
            fail("')' without an opening '('")
        if not c.isspace():
            out.append(c)
        i += 1
    return "".join(out).upper()


# --------------------------------------------------------------------------- interpreting


@dataclass
class _G5Block:
    start_line: int
    points: list[tuple[float, float, float]]
    order: int = 3
    feed: float | None = None
    lines: list[int] = field(default_factory=list)  # the line of each point


@dataclass
class _G6Entry:
    """One line of a G6.2 block, as LinuxCNC stores it (``NURBS_G6_CONTROL_POINT``)."""

    line: int
    xy: tuple[float, float] | None  # None on knot-only lines
    weight: float | None
    knot: float


@dataclass
class _G6Block:
    start_line: int
    order: int
    start_xy: tuple[float, float]  # the interpreter's position before the block
    entries: list[_G6Entry] = field(default_factory=list)


class _Interpreter:
    def __init__(self, name: str) -> None:
        self.name = name
        self.line = 0
        self.params: dict[object, float] = {}
        self.pos = [0.0, 0.0, 0.0]
        self.xy_known = False
        self.scale = 1.0  # mm per program unit
        self.absolute = True
        self.arc_absolute = False
        self.feed: float | None = None  # mm/min
        # G93 inverse time: F is 1 / minutes of the move, on every feed move's line
        self.inverse_time = False
        self.line_f: float | None = None
        self.motion: str | None = None
        self.g5: _G5Block | None = None
        self.g6: _G6Block | None = None
        # after a G6.2 block LinuxCNC's interpreter keeps the X/Y of the block's last
        # line as current position, which is not where the tool is: (xy, line)
        self.stale: tuple[tuple[float, float], int] | None = None
        self.segments: list[Segment] = []
        self.rapids: list[RapidMove] = []
        self.words: list[MachineWord] = []
        self.ended = False

    # -- errors
    def fail(self, message: str, line: int | None = None, field: str | None = None) -> NoReturn:
        raise ToolpathError(message, file=self.name, line=line or self.line, field=field)

    # -- main loop
    def run(self, text: str) -> Program:
        # lines end at "\n" only (as for LinuxCNC): form feeds or a Latin-1 NEL do not
        # start a new line, so line numbers match what an editor shows
        lines = [raw.removesuffix("\r") for raw in text.split("\n")]
        for number, raw in enumerate(lines, start=1):
            self.line = number
            if len(raw) > MAX_LINE_CHARS:
                self.fail(f"line is longer than {MAX_LINE_CHARS} characters")
            if "\x00" in raw:
                self.fail("NUL byte: this is not a text file")
            stripped = raw.strip()
            if stripped == "%":
                continue
            if stripped.startswith("/"):
                self.fail("block delete '/' is not supported")
            code = _strip_comments(raw, self.fail)
            if not code:
                continue
            try:
                block = _LineReader(code, number, self.params, self.fail).read()
                self.execute(block)
            except (ArithmeticError, ValueError) as exc:
                self.fail(f"arithmetic error: {exc}")
            except RecursionError:
                self.fail("expression nested too deeply")
            for key, value in block.assignments:
                self.params[key] = value
            if self.ended:
                break
        self.line = len(lines)
        if self.g5 is not None:
            self.fail(
                f"G5.2 block opened on line {self.g5.start_line} is not closed by G5.3",
                line=self.g5.start_line,
            )
        self.check_g6_closed("the program ends")
        if not self.segments:
            raise ToolpathError(
                "no cutting moves (G1/G2/G3/G5.2/G6.2 in the XY plane) found", file=self.name
            )
        return Program(tuple(self.segments), tuple(self.rapids), "mm", self.name,
                       tuple(self.words))

    # -- one line
    def execute(self, b: _Block) -> None:
        motion_codes = [c for c in b.gcodes if c in _MOTION]
        if len(motion_codes) > 1:
            names = " and ".join(_MOTION[c] for c in motion_codes)
            self.fail(f"{names} on one line: two motion codes of the same modal group")
        for c in b.gcodes:
            if c in _REFUSED:
                text = _REFUSED[c]
                if "not supported" not in text:
                    text += " is not supported"
                self.fail(text)
            if c not in _MOTION and c not in _SKIPPED and c not in _UNITS and (
                c not in _DISTANCE and c not in _ARC_DISTANCE and c != 170
                and c not in _FEED_MODES
            ):
                self.fail(f"G{c / 10:g} is not supported")
        for letter in _OTHER_AXES:
            if letter in b.words:
                self.fail(f"axis {letter} is not supported, only X, Y and Z", field=letter)
        for letter in b.words:
            if letter not in "XYZIJKRPQLFSTHD":
                self.fail(f"{letter} word is not supported", field=letter)
        for m in b.mcodes:
            if m in (98, 99):
                self.fail(f"M{m} subprogram calls are not supported", field=f"M{m}")

        # LinuxCNC's order of execution: F (in the units before the line), then
        # units, distance modes, then motion, then program end.
        for c in b.gcodes:
            if c in _FEED_MODES:
                self.inverse_time = _FEED_MODES[c]
                if not self.inverse_time:
                    self.feed = None  # LinuxCNC: leaving G93 needs a new F
        self.line_f = None
        if "F" in b.words:
            if b.words["F"] < 0:
                self.fail("negative feed rate", field="F")
            if self.inverse_time:
                self.line_f = b.words["F"]
            else:
                self.feed = b.words["F"] * self.scale
        for c in b.gcodes:
            if c in _UNITS:
                self.scale = _UNITS[c]
            elif c in _DISTANCE:
                self.absolute = _DISTANCE[c]
            elif c in _ARC_DISTANCE:
                self.arc_absolute = _ARC_DISTANCE[c]
        self.note_machine_words(b)
        uses_pq = any(c in (40, 640) for c in b.gcodes)
        motion = _MOTION[motion_codes[0]] if motion_codes else None
        self.motion_step(b, motion, uses_pq)
        if any(m in _PROGRAM_END for m in b.mcodes):
            if self.g5 is not None:
                self.fail(f"program ends inside the G5.2 block opened on line {self.g5.start_line}")
            self.check_g6_closed("the program ends")
            self.ended = True

    def motion_step(self, b: _Block, motion: str | None, uses_pq: bool) -> None:
        w = b.words
        has_axis = any(a in w for a in _AXIS_LETTERS)
        if self.g5 is not None:
            if motion == "G5.3":
                self.close_g5(b)
            elif motion not in (None, "G5.2"):
                self.fail(
                    f"{motion} inside the G5.2 block opened on line {self.g5.start_line}: "
                    "close it with G5.3 first"
                )
            elif has_axis or motion == "G5.2":
                self.g5_point(b)
            return
        if self.g6 is not None:
            # LinuxCNC runs convert_nurbs for an explicit G6.2 or for axis words in the
            # modal G6.2; lines with only F, S, M words or parameters leave the block open
            if motion == "G6.2" or (motion is None and has_axis):
                self.g6_line(b)
                return
            if motion is None:
                if "K" in w or "R" in w:
                    self.fail("knot-only lines of a G6.2 block must repeat G6.2 ('G6.2 K..')")
                self.check_unused(b, uses_pq, mode=None)
                return
            self.check_g6_closed(motion)
        if motion == "G5.3":
            self.fail("G5.3 without an open G5.2 block")
        if motion == "G80":
            self.motion = None
            if has_axis:
                self.fail("axis words with G80 (motion cancelled)")
            return
        if motion is not None:
            self.motion = motion
        if motion == "G5.2":
            self.open_g5(b)
            return
        if motion == "G6.2":
            self.open_g6(b)
            return
        mode = self.motion
        arc_words = any(a in w for a in "IJ") or ("R" in w and mode in ("G2", "G3"))
        if not has_axis and not (mode in ("G2", "G3") and arc_words and motion is not None):
            self.check_unused(b, uses_pq, mode=None)
            return
        if mode is None:
            self.fail("axis words without a motion mode (G0/G1/G2/G3); after G5.3 or G80 "
                      "the motion mode must be given again")
        self.check_unused(b, uses_pq, mode)
        moves: dict[str, Callable[[_Block], None]] = {
            "G0": self.rapid,
            "G1": self.line_move,
            "G2": lambda blk: self.arc_move(blk, clockwise=True),
            "G3": lambda blk: self.arc_move(blk, clockwise=False),
        }
        move = moves.get(mode)
        if move is None:
            self.fail(f"axis words after the {mode} block ended: give the motion code "
                      "(G0/G1/G2/G3) again")
        move(b)

    def check_unused(self, b: _Block, uses_pq: bool, mode: str | None) -> None:
        allowed = set("XYZFSTHD")
        if uses_pq:
            allowed |= set("PQ")
        if mode in ("G2", "G3"):
            allowed |= set("IJRP")
        for letter in b.words:
            if letter not in allowed:
                hint = "K (arcs in G17 take I and J)" if letter == "K" else letter
                context = mode or "this line"
                self.fail(f"{hint} word has no meaning with {context}", field=letter)

    # -- positions
    def target(self, b: _Block) -> list[float]:
        out = list(self.pos)
        for k, a in enumerate(_AXIS_LETTERS):
            if a in b.words:
                v = b.words[a] * self.scale
                out[k] = v if self.absolute else out[k] + v
                self.check_coordinate(out[k], a)
        return out

    def check_coordinate(self, value_mm: float, letter: str) -> None:
        problem = coordinate_problem(value_mm)
        if problem:
            self.fail(problem, field=letter)

    def check_weights(self, weights: list[float], lines: list[int], letter: str) -> None:
        spread = weight_ratio_problem(weights)
        if spread:
            i, message = spread
            self.fail(f"NURBS block: {message}", line=lines[i], field=letter)

    def note_machine_words(self, b: _Block) -> None:
        """Keep the line's S, T and M words (program ends aside) for the exports; LinuxCNC
        runs them before the line's motion."""
        words = [f"S{b.words['S']:g}"] if "S" in b.words else []
        if "T" in b.words:
            words.append(f"T{b.words['T']:g}")
        words += [f"M{m}" for m in b.mcodes if m not in _PROGRAM_END]
        if words:
            self.words.append(MachineWord(" ".join(words), self.line,
                                          before_segment=len(self.segments),
                                          after_rapids=len(self.rapids)))

    def need_feed(self, what: str) -> float:
        if self.inverse_time:
            if self.line_f is None or self.line_f <= 0:
                self.fail(f"{what} in inverse time mode (G93) needs an F word > 0 on its line",
                          field="F")
            return -self.line_f  # resolved to mm/min by add_segment: length * F
        if self.feed is None or self.feed <= 0:
            self.fail(f"cannot do {what} with zero feed rate (no F word yet)", field="F")
        return self.feed

    def note_unknown_start(self) -> None:
        if not self.xy_known:
            logger.info(
                "%s:%d: cutting before any X/Y position was programmed; "
                "the machine's start position is taken as X0 Y0", self.name, self.line
            )
            self.xy_known = True

    def rapid(self, b: _Block) -> None:
        self.check_stale(b, "G0")
        end = self.target(b)
        if end != self.pos:
            self.rapids.append(
                RapidMove(tuple(self.pos), tuple(end), self.line,
                          before_segment=len(self.segments), kind="rapid")
            )
        if "X" in b.words or "Y" in b.words:
            self.xy_known = True
        self.pos = end

    def line_move(self, b: _Block) -> None:
        self.check_stale(b, "G1")
        feed = self.need_feed("G1")
        end = self.target(b)
        moves_xy = math.hypot(end[0] - self.pos[0], end[1] - self.pos[1]) > XY_TOLERANCE_MM
        if moves_xy and end[2] != self.pos[2]:
            self.fail("G1 moves X/Y and Z together (a ramp): only XY cuts and Z-only "
                      "plunges are supported")
        if moves_xy:
            self.note_unknown_start()
            curve = line_nurbs(np.array(self.pos[:2]), np.array(end[:2]))
            self.add_segment(curve, "line", feed, self.line)
        elif end[2] != self.pos[2]:
            if feed < 0:  # G93: F is 1 / minutes of the plunge
                feed = abs(end[2] - self.pos[2]) * -feed
            self.rapids.append(
                RapidMove(tuple(self.pos), tuple(end), self.line,
                          before_segment=len(self.segments), kind="plunge", feed_mm_min=feed)
            )
        self.pos = end

    def arc_move(self, b: _Block, clockwise: bool) -> None:
        w = b.words
        self.check_stale(b, "G2" if clockwise else "G3")
        feed = self.need_feed("G2" if clockwise else "G3")
        if "R" in w and ("I" in w or "J" in w):
            self.fail("arc with both R and I/J (mixed radius and center format)")
        if "R" not in w and "I" not in w and "J" not in w:
            self.fail("arc needs I/J (center) or R (radius)")
        turns = w.get("P", 1.0)
        if turns != round(turns) or turns < 1:
            self.fail(f"arc turns P must be a positive integer, got P{turns:g}", field="P")
        end = self.target(b)
        if end[2] != self.pos[2]:
            self.fail("helical arc (Z changes during G2/G3) is not supported")
        start = np.array(self.pos[:2])
        stop = np.array(end[:2])
        if "R" in w:
            self.check_coordinate(w["R"] * self.scale, "R")
            center = self.arc_center_r(start, stop, w["R"] * self.scale, clockwise)
        else:
            if self.arc_absolute and ("I" not in w or "J" not in w):
                missing = "I" if "I" not in w else "J"
                self.fail(f"{missing} word missing in absolute center arc (G90.1)",
                          field=missing)
            ij = np.array([w.get("I", 0.0), w.get("J", 0.0)]) * self.scale
            center = ij if self.arc_absolute else start + ij
            for letter, value in zip("IJ", center, strict=True):
                self.check_coordinate(float(value), letter)
            center = self.checked_center(start, stop, center)
        self.note_unknown_start()
        try:
            curve = arc_nurbs(start, stop, center, clockwise, radius_tolerance_mm=math.inf,
                              extra_turns=int(turns) - 1)
        except ToolpathError as err:
            self.fail(f"arc: {err.message}", field=err.field)
        self.add_segment(curve, "arc", feed, self.line)
        self.pos = end

    def checked_center(self, start: np.ndarray, stop: np.ndarray,
                       center: np.ndarray) -> np.ndarray:
        """LinuxCNC's arc_data_ijk checks; returns the center on the chord's bisector."""
        r1 = float(np.hypot(*(start - center)))
        r2 = float(np.hypot(*(stop - center)))
        if r1 < RADIUS_TOLERANCE_MM or r2 < RADIUS_TOLERANCE_MM:
            self.fail(f"zero-radius arc (r1={r1:.4f} mm, r2={r2:.4f} mm)")
        spiral_abs = (SPIRAL_ABS_TOLERANCE_INCH_IN_MM if self.scale != 1.0
                      else SPIRAL_ABS_TOLERANCE_MM)
        abs_err = abs(r1 - r2)
        rel_err = abs_err / max(r1, r2)
        too_far = abs_err > spiral_abs and rel_err > SPIRAL_REL_TOLERANCE
        if abs_err > spiral_abs * 100.0 or too_far:
            self.fail(
                f"radius to end of arc differs from radius to start: r1={r1:.4f} mm, "
                f"r2={r2:.4f} mm (abs_err={abs_err:.4g} mm)"
            )
        chord = stop - start
        length = float(np.hypot(*chord))
        if abs_err == 0.0 or length == 0.0:
            return np.asarray(center)
        # LinuxCNC cuts a slight spiral here; an exact arc through both ends with
        # the center moved onto the bisector is within the same tolerance.
        mid = 0.5 * (start + stop)
        unit = chord / length
        return np.asarray(center - np.dot(center - mid, unit) * unit)

    def arc_center_r(self, start: np.ndarray, stop: np.ndarray, radius: float,
                     clockwise: bool) -> np.ndarray:
        """LinuxCNC's arc_data_r: R > 0 the short way, R < 0 the long way."""
        half = 0.5 * float(np.hypot(*(stop - start)))
        if half == 0.0:
            self.fail("R-format arc with the end point equal to the current point "
                      "(a full circle needs I/J)")
        r = abs(radius)
        if r < RADIUS_TOLERANCE_MM:
            self.fail("zero-radius arc", field="R")
        if r - half < -RADIUS_TOLERANCE_MM:
            self.fail(f"arc radius {r:.4f} mm too small to reach the end point "
                      f"(needs at least {half:.4f} mm)", field="R")
        r = max(r, half)
        turn = -1.0 if (clockwise == (radius > 0)) else 1.0
        theta = math.atan2(stop[1] - start[1], stop[0] - start[0]) + turn * math.pi / 2
        offset = math.sqrt(max(r * r - half * half, 0.0))
        mid = 0.5 * (start + stop)
        return np.asarray(mid + offset * np.array([math.cos(theta), math.sin(theta)]))

    def add_segment(self, curve: Nurbs, kind: str, feed: float | None, line: int) -> None:
        problem = (zero_length_problem(curve, len(self.segments))
                   or discontinuity_problem(curve, len(self.segments)))
        if problem:
            self.fail(problem, line=line)
        if feed is not None and feed < 0:  # G93: F is 1 / minutes; the feed is length * F
            feed = float(curve.length) * -feed
        self.segments.append(Segment(curve, kind=kind, feed_mm_min=feed, source_line=line))

    # -- G5.2 / G5.3
    def g5_words(self, b: _Block) -> None:
        for letter in b.words:
            if letter not in "XYPLFSTHD":
                self.fail(f"{letter} word is not allowed in a G5.2 block", field=letter)
        if "Z" in b.words:  # pragma: no cover - rejected above
            self.fail("Z inside a G5.2 block")
        if not self.absolute:
            self.fail("G91 incremental distance inside a NURBS block is not supported")

    def open_g5(self, b: _Block) -> None:
        self.check_stale(b, "G5.2")
        self.g5_words(b)
        self.need_feed("a NURBS (G5.2)")
        w = b.words
        has_x, has_y = "X" in w, "Y" in w
        if has_x != has_y:
            self.fail("you must specify both X and Y coordinates for control points")
        # Interp::convert_nurbs: the current position is the first control point;
        # its weight is P only when the G5.2 line has no X/Y.
        first_w = w["P"] if (not has_x and "P" in w and w["P"] > 0) else 1.0
        self.note_unknown_start()
        self.g5 = _G5Block(self.line, [(self.pos[0], self.pos[1], first_w)], lines=[self.line])
        self.g5_order(b)
        if has_x:
            self.g5_push(b)

    def g5_block(self) -> _G5Block:
        assert self.g5 is not None
        return self.g5

    def g5_order(self, b: _Block) -> None:
        if "L" in b.words:
            order = b.words["L"]
            if order != round(order) or order < 1:
                self.fail(f"order L must be a positive integer, got L{order:g}", field="L")
            if order - 1 > MAX_DEGREE:
                self.fail(f"order L{order:g} (degree {order - 1:g}) is above the largest "
                          f"supported order {MAX_DEGREE + 1} (higher degrees cannot be "
                          "evaluated accurately)", field="L")
            if order > 3:  # L <= 3 leaves the order at 3, as in LinuxCNC
                self.g5_block().order = int(order)

    def g5_push(self, b: _Block) -> None:
        w = b.words
        if "P" not in w or w["P"] <= 0:
            self.fail("must specify a positive weight P for every control point", field="P")
        x, y = w["X"] * self.scale, w["Y"] * self.scale
        self.check_coordinate(x, "X")
        self.check_coordinate(y, "Y")
        self.g5_block().points.append((x, y, w["P"]))
        self.g5_block().lines.append(self.line)

    def g5_point(self, b: _Block) -> None:
        self.g5_words(b)
        self.need_feed("a NURBS (G5.2)")
        w = b.words
        has_x, has_y = "X" in w, "Y" in w
        if has_x != has_y:
            self.fail("you must specify both X and Y coordinates for control points")
        if not has_x:
            if "P" in w:
                self.fail("can specify P without X and Y only for the first control point")
            self.g5_order(b)
            return
        self.g5_order(b)
        self.g5_push(b)

    def close_g5(self, b: _Block) -> None:
        for letter in b.words:
            if letter not in "FSTHD":
                self.fail(f"{letter} word on the G5.3 line", field=letter)
        blk = self.g5_block()
        pts = np.array(blk.points)
        if len(pts) < blk.order:
            self.fail(
                "you must specify a number of control points at least equal to the "
                f"order L = {blk.order} (got {len(pts)}, the current position included)"
            )
        self.check_weights([p[2] for p in blk.points], blk.lines, "P")
        knots = linuxcnc_g5_knots(len(pts), blk.order)
        curve = self.make_nurbs(pts[:, :2], blk.order - 1, pts[:, 2], knots, blk.start_line)
        if self.inverse_time:
            self.fail("NURBS blocks in inverse time mode (G93) are not supported",
                      line=blk.start_line)
        self.add_segment(curve, "nurbs", self.feed, blk.start_line)
        self.pos[0], self.pos[1] = float(pts[-1, 0]), float(pts[-1, 1])
        self.g5 = None
        self.motion = None  # LinuxCNC sets motion_mode = -1 after G5.3

    def make_nurbs(self, cp: np.ndarray, degree: int, weights: np.ndarray, knots: np.ndarray,
                   line: int) -> Nurbs:
        try:
            return Nurbs(cp, degree, weights=weights, knots=knots)
        except ToolpathError as err:
            self.fail(f"NURBS block: {err.message}", line=line, field=err.field)
            raise  # pragma: no cover

    # -- G6.2
    def open_g6(self, b: _Block) -> None:
        self.check_stale(b, "G6.2")
        self.need_feed("a NURBS (G6.2)")
        self.note_unknown_start()
        self.g6 = _G6Block(self.line, 0, (self.pos[0], self.pos[1]))
        self.g6_line(b, first=True)

    def g6_line(self, b: _Block, first: bool = False) -> None:
        """One line of a G6.2 block, checked and stored as ``Interp::convert_nurbs`` does."""
        w = b.words
        blk = self.g6
        assert blk is not None
        for letter in w:
            if letter not in "XYRKPQFSTHD":
                self.fail(f"{letter} word is not allowed in a G6.2 block", field=letter)
        if not self.absolute:
            self.fail("G91 incremental distance inside a NURBS block is not supported")
        self.need_feed("a NURBS (G6.2)")
        has_x, has_y = "X" in w, "Y" in w
        if has_x != has_y:
            self.fail("you must specify both X and Y coordinates for control points")
        if first and "P" not in w:
            self.fail("program the NURBS order P in the first line of a G6.2 block", field="P")
        if "P" in w:
            p = w["P"]
            if abs(p - round(p)) >= 1e-4:
                self.fail(f"NURBS order P must be an integer, got P{p:g}", field="P")
            if int(p) < 2:
                self.fail(f"NURBS order P must be at least 2, got P{p:g}", field="P")
            if int(p) - 1 > MAX_DEGREE:
                self.fail(f"NURBS order P{p:g} (degree {int(p) - 1}) is above the largest "
                          f"supported order {MAX_DEGREE + 1} (higher degrees cannot be "
                          "evaluated accurately)", field="P")
            blk.order = int(p)  # LinuxCNC: nurbs_order = p_number, on any line of the block
        if first and "Q" not in w:
            self.fail("program the NURBS Q value (1, 2, 3) in the first line of a G6.2 block",
                      field="Q")
        if "Q" in w:
            q = w["Q"]
            if not 1.0 <= q <= 3.0 or abs(q - round(q)) >= 1e-4:
                self.fail(f"NURBS Q value must be 1 (NICU), 2 (NICC) or 3 (NICL), got Q{q:g}",
                          field="Q")
        if "K" not in w:
            self.fail("must specify the NURBS knot K on every line of a G6.2 block", field="K")
        k = w["K"]
        if k < 0 or abs(k - round(k)) >= 1e-4:
            self.fail(f"NURBS knot K must be a non-negative integer, got K{k:g}", field="K")
        if has_x and ("R" not in w or w["R"] <= 0):
            self.fail("must specify a positive NURBS weight R for every control point",
                      field="R")
        if "R" in w and w["R"] <= 0:
            self.fail("NURBS weight R must be positive", field="R")
        xy = (w["X"] * self.scale, w["Y"] * self.scale) if has_x else None
        if xy is not None:
            self.check_coordinate(xy[0], "X")
            self.check_coordinate(xy[1], "Y")
        if xy is None and first:
            self.fail("the G6.2 line that opens a block needs its first control point X Y")
        blk.entries.append(_G6Entry(self.line, xy, w.get("R"), k))
        # LinuxCNC feeds the block as soon as the last `order` knots are equal
        n = len(blk.entries)
        if n > blk.order and blk.entries[-1].knot == blk.entries[n - blk.order].knot:
            self.finish_g6()

    def check_g6_closed(self, what: str) -> None:
        blk = self.g6
        if blk is not None:
            self.fail(
                f"{what} inside the G6.2 block opened on line {blk.start_line}: LinuxCNC "
                f"completes a block only when its last P{blk.order} knots are equal "
                "('G6.2 K..' lines)",
            )

    def finish_g6(self) -> None:
        """``NURBS_G6_FEED``: the first ``entries - order`` lines are the control points."""
        blk = self.g6
        assert blk is not None
        self.g6 = None
        k = blk.order
        n = len(blk.entries) - k
        points = blk.entries[:n]
        for i, e in enumerate(points):
            if e.xy is None:
                self.fail(
                    f"knot-only line {e.line} would be control point {i} of the G6.2 block "
                    f"(LinuxCNC takes the first {n} of its {len(blk.entries)} lines as "
                    f"control points and the last P{k} as closing knots)",
                    line=blk.start_line,
                )
        for e in blk.entries[n:]:
            if e.xy is not None:
                logger.warning(
                    "%s:%d: control point X%g Y%g falls in the closing run of P%d equal knots "
                    "of the G6.2 block opened on line %d; LinuxCNC does not use it",
                    self.name, e.line, e.xy[0], e.xy[1], k, blk.start_line,
                )
        cp = np.array([e.xy for e in points], dtype=float).reshape(-1, 2)
        weights = np.array([e.weight for e in points], dtype=float)
        self.check_weights(weights.tolist(), [e.line for e in points], "R")
        knots = np.array([e.knot for e in blk.entries], dtype=float)
        curve = self.make_nurbs(cp, k - 1, weights, knots, blk.start_line)
        u0, u1 = curve.domain
        start = curve(u0)
        gap = float(np.hypot(start[0] - self.pos[0], start[1] - self.pos[1]))
        if gap > START_TOLERANCE_MM:
            self.fail(
                f"G6.2 curve starts at X{start[0]:.4f} Y{start[1]:.4f}, {gap:.4g} mm away "
                "from the current position (an unclamped start is not supported)",
                line=blk.start_line,
            )
        if self.inverse_time:
            self.fail("NURBS blocks in inverse time mode (G93) are not supported",
                      line=blk.start_line)
        self.add_segment(curve, "nurbs", self.feed, blk.start_line)
        end = curve(u1)
        if float(np.hypot(*(end - cp[-1]))) <= START_TOLERANCE_MM:
            end = cp[-1]  # clamped end: the tool stops on the last control point exactly
        self.pos[0], self.pos[1] = float(end[0]), float(end[1])
        self.motion = None  # LinuxCNC sets motion_mode = -1 once the block is fed
        # LinuxCNC sets current_x/y to the block's last line, whose X/Y (find_ends
        # without X/Y words) is the position before the block on a knot-only line
        last = blk.entries[-1].xy or blk.start_xy
        if math.dist(last, (self.pos[0], self.pos[1])) > START_TOLERANCE_MM:
            self.stale = (last, self.line)

    def check_stale(self, b: _Block, what: str) -> None:
        """Refuse moves that depend on LinuxCNC's out-of-date position after a G6.2 block."""
        if self.stale is None:
            return
        (x, y), line = self.stale
        if what in ("G0", "G1") and self.absolute and "X" in b.words and "Y" in b.words:
            self.stale = None
            return
        self.fail(
            f"after the G6.2 block completed on line {line} LinuxCNC takes X{x:g} Y{y:g} "
            f"as current position while the tool is at the curve's end X{self.pos[0]:g} "
            f"Y{self.pos[1]:g}; program the next move ({what}) with absolute X and Y"
        )


def read_gcode(text: str, name: str = "<request>") -> Program:
    """Read a LinuxCNC G-code program into a :class:`Program` (mm).

    Parameters
    ----------
    text : str
        The program text.
    name : str
        File name used in error messages and as ``Program.source``.

    Returns
    -------
    Program
        The cutting segments (``G1`` lines, ``G2``/``G3`` arcs, ``G5.2``/``G6.2``
        NURBS) and the rapids and plunges between them.

    Raises
    ------
    ToolpathError
        For anything malformed or unsupported, naming file, line and word.
    """
    return _Interpreter(name).run(text)
