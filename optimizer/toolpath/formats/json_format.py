"""The JSON toolpath format (what the REST API takes).

.. code-block:: json

    {"units": "mm",
     "segments": [{"degree": 3,
                   "control_points": [[0, 0], [10, 5], [20, 5], [30, 0]],
                   "weights": [1, 1, 1, 1],
                   "knots": [0, 0, 0, 0, 1, 1, 1, 1],
                   "feed_mm_min": 3000}]}

``weights`` (default all 1), ``knots`` (default clamped uniform on [0, 1]) and
``feed_mm_min`` are optional; a single segment object without the
``segments`` wrapper is accepted too (it may carry ``units``). ``units`` is
``"mm"`` (default) or ``"inch"``; inches are converted to mm (control points
and feed; weights and knots have no unit). Unknown keys are errors, so a
misspelled ``"wieghts"`` is not silently dropped.

The same rules are written as a JSON schema (draft 2020-12) in
``optimizer/toolpath/schemas/toolpath.schema.json``; the reader also checks what a
schema cannot say (knot count, knot order, dimensions agreeing).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from optimizer.errors import ToolpathError
from optimizer.geometry.nurbs import Nurbs
from optimizer.toolpath.formats.bounds import (
    MAX_DEGREE,
    coordinate_problem,
    discontinuity_problem,
    weight_ratio_problem,
    zero_length_problem,
)
from optimizer.toolpath.program import Program, Segment

__all__ = ["read_json", "program_to_json", "toolpath_schema", "SCHEMA_PATH", "UNIT_SCALE_MM"]

#: The JSON schema (draft 2020-12) of the format, shipped as package data.
SCHEMA_PATH = Path(__file__).resolve().parents[1] / "schemas" / "toolpath.schema.json"

#: mm per unit of each accepted ``units`` value.
UNIT_SCALE_MM = {"mm": 1.0, "inch": 25.4}
_TOP_KEYS = {"units", "segments"}
_SEGMENT_KEYS = {"degree", "control_points", "weights", "knots", "feed_mm_min"}


def _reject_constant(token: str) -> float:
    raise ValueError(f"{token} is not valid JSON (numbers must be finite)")


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


class _Reader:
    def __init__(self, name: str) -> None:
        self.name = name

    def fail(self, message: str, field: str | None = None) -> ToolpathError:
        return ToolpathError(message, file=self.name, field=field)

    def number(self, v: Any, path: str) -> float:
        if not _is_number(v):
            raise self.fail(f"must be a number, got {_describe(v)}", path)
        try:
            x = float(v)
        except OverflowError:
            x = math.inf
        if not math.isfinite(x):
            raise self.fail("must be a finite number", path)
        return x

    def array(self, v: Any, path: str) -> list[Any]:
        if not isinstance(v, list):
            raise self.fail(f"must be an array, got {_describe(v)}", path)
        return v

    def segment(self, obj: Any, path: str, scale: float, index: int = 0) -> Segment:
        prefix = f"{path}." if path else ""
        if not isinstance(obj, dict):
            raise self.fail(f"a segment must be an object, got {_describe(obj)}", path or None)
        unknown = sorted(set(obj) - _SEGMENT_KEYS)
        if unknown:
            raise self.fail(
                f"unknown key {unknown[0]!r} (a segment has {', '.join(sorted(_SEGMENT_KEYS))})",
                f"{prefix}{_key(unknown[0])}",
            )
        for key in ("degree", "control_points"):
            if key not in obj:
                raise self.fail(f"required key {key!r} is missing", f"{prefix}{key}")

        degree = obj["degree"]
        if not _is_number(degree) or not (
            isinstance(degree, int) or (math.isfinite(degree) and degree.is_integer())
        ):
            raise self.fail(f"must be an integer, got {_describe(degree)}", f"{prefix}degree")
        if not 1 <= degree <= MAX_DEGREE:
            shown = f"{degree:g}" if abs(degree) < 1e15 else "a huge number"
            raise self.fail(f"must be between 1 and {MAX_DEGREE} (higher degrees cannot be "
                            f"evaluated accurately), got {shown}",
                            f"{prefix}degree")
        p = int(degree)

        raw_cp = self.array(obj["control_points"], f"{prefix}control_points")
        if len(raw_cp) < p + 1:
            raise self.fail(
                f"degree {p} needs at least {p + 1} control points, got {len(raw_cp)}",
                f"{prefix}control_points",
            )
        cp = np.empty((len(raw_cp), 2))
        for i, pt in enumerate(raw_cp):
            where = f"{prefix}control_points[{i}]"
            self.array(pt, where)
            if len(pt) != 2:
                raise self.fail(f"a control point is [x, y], got {len(pt)} values", where)
            for j, v in enumerate(pt):
                cp[i, j] = self.number(v, f"{where}[{j}]") * scale
                problem = coordinate_problem(cp[i, j])
                if problem:
                    raise self.fail(problem, f"{where}[{j}]")
        n = len(raw_cp)

        weights = None
        if "weights" in obj:
            raw_w = self.array(obj["weights"], f"{prefix}weights")
            if len(raw_w) != n:
                raise self.fail(f"needs one weight per control point ({n}), got {len(raw_w)}",
                                f"{prefix}weights")
            weights = np.array([self.number(v, f"{prefix}weights[{i}]")
                                for i, v in enumerate(raw_w)])
            for i, w in enumerate(weights):
                if w <= 0:
                    raise self.fail(f"weights must be > 0, got {w:g}", f"{prefix}weights[{i}]")
            spread = weight_ratio_problem(weights)
            if spread:
                raise self.fail(spread[1], f"{prefix}weights[{spread[0]}]")

        knots = None
        if "knots" in obj:
            raw_k = self.array(obj["knots"], f"{prefix}knots")
            if len(raw_k) != n + p + 1:
                raise self.fail(
                    f"needs n_control_points + degree + 1 = {n + p + 1} knots, got {len(raw_k)}",
                    f"{prefix}knots",
                )
            knots = np.array([self.number(v, f"{prefix}knots[{i}]")
                              for i, v in enumerate(raw_k)])
            for i in range(1, len(knots)):
                if knots[i] < knots[i - 1]:
                    raise self.fail(
                        f"knots must be non-decreasing, {knots[i]:g} < {knots[i - 1]:g}",
                        f"{prefix}knots[{i}]",
                    )

        feed = None
        if "feed_mm_min" in obj:
            feed = self.number(obj["feed_mm_min"], f"{prefix}feed_mm_min") * scale
            if not (feed > 0 and math.isfinite(feed)):
                raise self.fail("must be a positive number", f"{prefix}feed_mm_min")

        try:
            curve = Nurbs(cp, p, weights=weights, knots=knots)
        except ToolpathError as err:
            raise self.fail(err.message, f"{prefix}{err.field}" if err.field else path) from None
        problem = zero_length_problem(curve, index)
        if problem:
            raise self.fail(problem, path or None)
        problem = discontinuity_problem(curve, index)
        if problem:
            raise self.fail(problem, f"{prefix}knots")
        return Segment(curve, kind="nurbs", feed_mm_min=feed, source_line=None)

    def units(self, obj: dict[str, Any]) -> float:
        units = obj.get("units", "mm")
        if not isinstance(units, str) or units not in UNIT_SCALE_MM:
            raise self.fail(f'must be "mm" or "inch", got {_describe(units)}', "units")
        return UNIT_SCALE_MM[units]

    def document(self, doc: Any) -> Program:
        if not isinstance(doc, dict):
            raise self.fail(f"a toolpath is a JSON object, got {_describe(doc)}")
        if "segments" not in doc:
            if "control_points" not in doc and "degree" not in doc:
                raise self.fail('expected "segments" (or a single segment with '
                                '"degree" and "control_points")')
            seg_doc = {k: v for k, v in doc.items() if k != "units"}
            return Program((self.segment(seg_doc, "", self.units(doc)),), (), "mm", self.name)
        unknown = sorted(set(doc) - _TOP_KEYS)
        if unknown:
            raise self.fail(f"unknown key {unknown[0]!r} next to \"segments\"", _key(unknown[0]))
        scale = self.units(doc)
        segs = self.array(doc["segments"], "segments")
        if not segs:
            raise self.fail("needs at least one segment", "segments")
        segments = tuple(self.segment(s, f"segments[{i}]", scale, i) for i, s in enumerate(segs))
        return Program(segments, (), "mm", self.name)


def _key(key: str) -> str:
    """A key as it appears in a field path: plain names bare, anything else JSON-quoted."""
    return key if key.isidentifier() else json.dumps(key)


def _describe(v: Any) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return repr(v) if len(v) <= 40 else "a string"
    if isinstance(v, list):
        return "an array"
    if isinstance(v, dict):
        return "an object"
    return repr(v)


def read_json(text: str | bytes, name: str = "<request>") -> Program:
    """Read a JSON toolpath document into a :class:`Program` (mm).

    Parameters
    ----------
    text : str or bytes
        The JSON document (bytes are decoded as UTF-8).
    name : str
        File name used in error messages and as ``Program.source``.

    Returns
    -------
    Program
        One segment per JSON segment; no rapids (JSON carries none).

    Raises
    ------
    ToolpathError
        Syntax errors name line and column; content errors name the field
        path, e.g. ``segments[2].knots[5]``.
    """
    if isinstance(text, (bytes, bytearray)):
        try:
            text = bytes(text).decode("utf-8-sig")
        except UnicodeDecodeError as exc:
            raise ToolpathError(f"not UTF-8 text (byte {exc.start})", file=name) from None
    try:
        doc = json.loads(text, parse_constant=_reject_constant)
    except json.JSONDecodeError as exc:
        raise ToolpathError(
            f"invalid JSON: {exc.msg} (column {exc.colno})", file=name, line=exc.lineno
        ) from None
    except (ValueError, RecursionError) as exc:
        raise ToolpathError(f"invalid JSON: {exc}", file=name) from None
    return _Reader(name).document(doc)


def toolpath_schema() -> dict[str, Any]:
    """The JSON schema of the toolpath format, as a dict (for the API's OpenAPI document)."""
    schema: dict[str, Any] = json.loads(SCHEMA_PATH.read_text(encoding="utf-8"))
    return schema


def program_to_json(program: Program) -> dict[str, Any]:
    """The JSON document of a program's cutting segments (mm), readable by :func:`read_json`."""
    return {
        "units": "mm",
        "segments": [
            {
                "degree": seg.curve.degree,
                "control_points": seg.curve.control_points[:, :2].tolist(),
                "weights": seg.curve.weights.tolist(),
                "knots": seg.curve.knots.tolist(),
                **({"feed_mm_min": seg.feed_mm_min} if seg.feed_mm_min is not None else {}),
            }
            for seg in program.segments
        ],
    }
