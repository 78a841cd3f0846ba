"""Bounds every toolpath reader applies: what a sane, numerically resolvable toolpath is.

One definition for all formats (G-code, JSON, DXF). Each reader locates a
violation in its own terms (G-code: line and word; JSON: the field path such
as ``segments[0].weights[1]``; DXF: the entity) and raises a
:class:`~optimizer.errors.ToolpathError` with the message these helpers
return. The REST service's object form states the same numbers in its schema
(``service/schemas.py``; ``tests/service/test_toolpath_limits.py`` checks
they agree).

>>> index, message = weight_ratio_problem([1.0, 1e12, 1.0])
>>> index, message.split(" (")[0]
(1, 'weight 1e+12 is 1e+12 times the smallest weight 1')
>>> weight_ratio_problem([1.0, 2.0]) is None
True
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from optimizer.geometry.nurbs import MAX_DEGREE, Nurbs

__all__ = [
    "MAX_DEGREE",
    "MAX_COORDINATE_MM",
    "MAX_WEIGHT_RATIO",
    "MIN_SEGMENT_LENGTH_MM",
    "coordinate_problem",
    "discontinuity_problem",
    "weight_ratio_problem",
    "zero_length_problem",
]

#: Largest |coordinate| of a point, mm (a 2 km work area is plenty).
MAX_COORDINATE_MM = 1e6
#: Largest ratio of the largest to the smallest weight of one NURBS. Beyond it
#: the curve is numerically degenerate (a corner at the heavy control point
#: whose derivatives drown in rounding).
MAX_WEIGHT_RATIO = 1e6
#: Shortest cutting segment, mm (shorter ones are degenerate).
MIN_SEGMENT_LENGTH_MM = 1e-6


def coordinate_problem(value_mm: float) -> str | None:
    """What is wrong with a coordinate (mm), or None if it is within the work-area bound."""
    if math.isfinite(value_mm) and abs(value_mm) <= MAX_COORDINATE_MM:
        return None
    return (f"coordinate {value_mm:.6g} mm is beyond the bound of +-{MAX_COORDINATE_MM:g} mm "
            "for a machine work area")


def weight_ratio_problem(weights: ArrayLike) -> tuple[int, str] | None:
    """The weight that makes the spread of ``weights`` too large, and why; None if fine.

    Parameters
    ----------
    weights : array_like, shape (n,)
        Positive weights of one NURBS.

    Returns
    -------
    tuple of (int, str) or None
        Index of the weight farthest (by ratio) from the median, and the message.
    """
    w = np.asarray(weights, dtype=float)
    if w.size == 0:
        return None
    lo, hi = float(w.min()), float(w.max())
    if hi <= MAX_WEIGHT_RATIO * lo:
        return None
    median = float(np.median(w))
    if hi / median >= median / lo:
        i = int(np.argmax(w))
        message = f"weight {hi:g} is {hi / lo:.3g} times the smallest weight {lo:g}"
    else:
        i = int(np.argmin(w))
        message = f"weight {lo:g} is {hi / lo:.3g} times smaller than the largest weight {hi:g}"
    return i, (f"{message} (the ratio of the largest to the smallest weight may be at most "
               f"{MAX_WEIGHT_RATIO:g})")


def zero_length_problem(curve: Nurbs, index: int) -> str | None:
    """Why cutting segment ``index`` (0-based) is degenerate, or None if it is long enough.

    The message is the one the REST service gives for the same segment.
    """
    length_mm = float(curve.length)
    if math.isfinite(length_mm) and length_mm > MIN_SEGMENT_LENGTH_MM:
        return None
    return (f"cutting segment {index + 1} has zero length ({length_mm:.3g} mm, at least "
            f"{MIN_SEGMENT_LENGTH_MM:g} mm needed): nothing to cut")


def discontinuity_problem(curve: Nurbs, index: int) -> str | None:
    """Where cutting segment ``index`` (0-based) jumps in position, or None if it does not.

    An interior knot of multiplicity ``degree + 1`` ends one piece of the curve
    at control point ``P[k-1]`` and starts the next at ``P[k]`` (``k`` the
    knot's first index): the curve is discontinuous there unless the two
    points coincide (then it is a corner, position-continuous). No machine
    follows a jump; the segment must be split at that knot.
    """
    p = int(curve.degree)
    t = np.asarray(curve.knots, dtype=float)
    cp = np.asarray(curve.control_points, dtype=float)
    n = cp.shape[0]
    starts = np.flatnonzero(np.concatenate([[True], np.diff(t) > 0]))  # first index of a value
    counts = np.diff(np.concatenate([starts, [t.shape[0]]]))
    inside = (t[starts] > t[p]) & (t[starts] < t[n]) & (counts >= p + 1)
    for k, m in zip(starts[inside].tolist(), counts[inside].tolist(), strict=True):
        gap_mm = float(np.linalg.norm(cp[k] - cp[k - 1]))
        if gap_mm > MIN_SEGMENT_LENGTH_MM:
            return (f"cutting segment {index + 1} jumps at knot {t[k]:.9g} "
                    f"(knots[{k}..{k + m - 1}], multiplicity {m} = degree + 1): the "
                    f"curve ends at control point {k - 1} and restarts at control point "
                    f"{k}, {gap_mm:.6g} mm away; split the segment at that knot")
    return None
