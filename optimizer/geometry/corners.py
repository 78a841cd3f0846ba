"""Interior corners of a curve: tangent discontinuities, at knots and at cusps.

A corner cannot be passed at a non-zero feed under finite acceleration and jerk
(the tangent turns in no time), so the planner stops there: a segment is planned
as rest-to-rest pieces between its corners. Two kinds are found:

* at an interior knot of multiplicity ``>= degree`` the curve is only C0: the one-sided
  tangents are compared directly;
* inside a knot span the parametric speed ``|C'(u)|`` may vanish (a cusp: the tangent
  reverses); sampled every ``step_mm`` of arc length, a turn of more than
  :data:`CUSP_TURN_DEG` between neighbours marks one, and a golden-section search
  for the least speed between the neighbours (:func:`least_speed_u`) places it where
  the curve stops.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = [
    "CORNER_END_MM",
    "CORNER_MERGE_MM",
    "CORNER_SKIP_MM",
    "CUSP_TURN_DEG",
    "corner_arc_lengths",
    "least_speed_u",
]

#: A corner closer than this to an end of the curve is that end (float noise of the arc
#: length; any longer piece after a corner is planned rest to rest, however short), mm.
CORNER_END_MM = 1e-6
#: A sampled sharp turn within this of a corner found at a knot is that corner (the
#: samples are ``step_mm`` apart), mm.
CORNER_SKIP_MM = 0.1
#: Corners closer than this are one (the same cusp found from two samples), mm.
CORNER_MERGE_MM = 1e-3
#: A turn of the tangent by more than this between two samples ``step_mm`` apart is a
#: cusp inside a span, deg.
CUSP_TURN_DEG = 30.0


def least_speed_u(curve: Any, lo: float, hi: float, iterations: int = 80) -> float:
    """Parameter of the smallest parametric speed ``|C'(u)|`` on ``[lo, hi]`` (golden section).

    A cusp inside a knot span (``C' = 0``, the tangent reverses) found between two
    samples 0.05 mm apart is placed where the curve stops, so the pieces planned on
    either side end exactly there. ``iterations`` golden-section steps shrink the
    bracket by ``0.618**iterations`` (80: below the float resolution of ``u``).
    """
    golden = (math.sqrt(5.0) - 1.0) / 2.0

    def speed(u: float) -> float:
        return float(np.linalg.norm(np.asarray(curve(np.array([u]), 1))[0]))

    a, b = float(lo), float(hi)
    c, d = b - golden * (b - a), a + golden * (b - a)
    fc, fd = speed(c), speed(d)
    for _ in range(iterations):
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - golden * (b - a)
            fc = speed(c)
        else:
            a, c, fc = c, d, fd
            d = a + golden * (b - a)
            fd = speed(d)
    return 0.5 * (a + b)


def _knot_corners(curve: Any, angle_deg: float) -> list[float]:
    """Arc lengths of the interior knots of multiplicity ``>= degree`` whose one-sided
    tangents are more than ``angle_deg`` apart, mm."""
    u0, u1 = curve.domain
    out: list[float] = []
    knots = np.asarray(curve.knots, dtype=float)
    vals, counts = np.unique(knots, return_counts=True)
    eps = 1e-9 * (u1 - u0)
    for u_k, c in zip(vals, counts, strict=True):
        if c >= curve.degree and u0 + eps < u_k < u1 - eps:
            t = np.asarray(curve.tangent(np.array([u_k - eps, u_k + eps])), dtype=float)
            if np.degrees(np.arccos(np.clip(np.dot(t[0], t[1]), -1.0, 1.0))) > angle_deg:
                out.append(float(curve.arc_length.s_of_u(u_k)))
    return out


def _cusps(curve: Any, at_knots: np.ndarray, step_mm: float) -> list[float]:
    """Arc lengths of the cusps inside spans (a turn over :data:`CUSP_TURN_DEG` between
    samples ``step_mm`` apart, not within :data:`CORNER_SKIP_MM` of a knot corner), mm."""
    L = float(curve.length)
    n = max(3, int(math.ceil(L / step_mm)) + 1)
    s = np.linspace(0.0, L, n)
    g = curve.geometry(curve.arc_length.u_of_s(s))
    t = np.asarray(g.tangent, dtype=float)[:, :2]
    turn = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", t[:-1], t[1:]), -1.0, 1.0)))
    out: list[float] = []
    for k in np.flatnonzero(turn > CUSP_TURN_DEG):
        if at_knots.size and np.min(np.abs(at_knots - s[k])) <= CORNER_SKIP_MM:
            continue  # a corner at a knot is exact; the samples only saw it
        # refine to the parameter of least speed |C'(u)| between the neighbours
        lo_u, hi_u = curve.arc_length.u_of_s(np.array([s[max(int(k) - 1, 0)],
                                                       s[min(int(k) + 2, n - 1)]]))
        out.append(float(curve.arc_length.s_of_u(least_speed_u(curve, lo_u, hi_u))))
    return out


def corner_arc_lengths(curve: Any, *, angle_deg: float = 2.0, step_mm: float = 0.05) -> np.ndarray:
    """Arc lengths of the interior corners (tangent discontinuities) of ``curve``, mm.

    Parameters
    ----------
    curve : optimizer.geometry.nurbs.Nurbs
        Needs ``knots``, ``degree``, ``domain``, ``tangent``, ``geometry`` and
        ``arc_length``.
    angle_deg : float
        One-sided tangents at a knot of multiplicity ``>= degree`` more than this
        apart make a corner.
    step_mm : float
        Sampling step of the search for cusps inside spans.

    Returns
    -------
    ndarray, shape (K,)
        Sorted, strictly inside ``(CORNER_END_MM, L - CORNER_END_MM)``, corners
        within :data:`CORNER_MERGE_MM` merged into the first.
    """
    L = float(curve.length)
    out = _knot_corners(curve, angle_deg)
    out += _cusps(curve, np.asarray(out), step_mm)
    out = sorted(x for x in out if CORNER_END_MM < x < L - CORNER_END_MM)
    merged: list[float] = []
    for x in out:
        if not merged or x - merged[-1] > CORNER_MERGE_MM:
            merged.append(x)
    return np.asarray(merged)
