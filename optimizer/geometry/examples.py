"""Example curves: exact lines, arcs and circles, a seeded random NURBS, the butterfly.

The line and arc constructors are what the G-code reader calls for G1 and
G2/G3 moves; all curves here are ordinary :class:`~optimizer.geometry.nurbs.Nurbs`
objects with the domain ``[0, 1]``.

Examples
--------
>>> import numpy as np
>>> from optimizer.geometry.examples import arc_nurbs, circle, line_nurbs
>>> c = circle(5.0, center_mm=(10.0, 0.0))
>>> np.allclose(c(0.25), [10.0, 5.0])
True
>>> quarter = arc_nurbs((1, 0), (0, 1), (0, 0), clockwise=False)
>>> round(quarter.length, 12) == round(np.pi / 2, 12)
True
>>> line_nurbs((0, 0), (3, 4)).length
5.0
"""

from __future__ import annotations

import functools
import logging
import math

import numpy as np
from numpy.typing import ArrayLike
from scipy.interpolate import make_lsq_spline

from optimizer.errors import ToolpathError
from optimizer.geometry.nurbs import Nurbs

__all__ = [
    "arc_nurbs",
    "butterfly_curve",
    "butterfly_points",
    "butterfly_radius",
    "circle",
    "line_nurbs",
    "polyline_nurbs",
    "random_nurbs",
]

logger = logging.getLogger(__name__)

#: Default work area of the reference machine, mm (both axes travel 0..1200).
WORK_AREA_MM = (0.0, 1200.0)


def _point2(value: ArrayLike, field: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (2,) or not np.all(np.isfinite(arr)):
        raise ToolpathError(f"{field} must be a finite 2-D point (x, y), got {value!r}",
                            field=field)
    return arr


def line_nurbs(p0: ArrayLike, p1: ArrayLike) -> Nurbs:
    """Straight line from ``p0`` to ``p1`` as a degree-1 NURBS on [0, 1].

    Parameters
    ----------
    p0, p1 : array_like, shape (2,)
        Start and end point, mm.

    Returns
    -------
    Nurbs
        Degree 1, control points ``[p0, p1]``, knots ``[0, 0, 1, 1]``; the speed
        is constant, |p1 - p0| mm per parameter unit.

    Raises
    ------
    ToolpathError
        If a point is not finite or the line has zero length (a G1 to the
        current position carries no path: the caller should skip it).
    """
    a, b = _point2(p0, "start"), _point2(p1, "end")
    if np.array_equal(a, b):
        raise ToolpathError(f"line has zero length (start = end = {a.tolist()})",
                            field="end")
    return Nurbs.from_trusted(np.stack([a, b]), 1, np.ones(2), np.array([0.0, 0.0, 1.0, 1.0]))


def polyline_nurbs(points: ArrayLike) -> Nurbs:
    """Polyline through ``points`` as a degree-1 NURBS, knots at chord-length fractions.

    Parameters
    ----------
    points : array_like, shape (n, 2), n >= 2
        Vertices, mm. Consecutive duplicates are dropped.

    Returns
    -------
    Nurbs
        Degree 1 on [0, 1]; the parameter is proportional to arc length.

    Raises
    ------
    ToolpathError
        Fewer than two distinct consecutive vertices, or non-finite values.
    """
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2 or not np.all(np.isfinite(pts)):
        raise ToolpathError("polyline points must be a finite (n, 2) array", field="points")
    keep = np.concatenate([[True], np.any(np.diff(pts, axis=0) != 0, axis=1)])
    pts = pts[keep]
    if pts.shape[0] < 2:
        raise ToolpathError("polyline needs at least two distinct points", field="points")
    chord = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    frac = chord / chord[-1]
    knots = np.concatenate([[0.0], frac, [1.0]])
    knots[-2] = 1.0
    return Nurbs.from_trusted(pts, 1, np.ones(pts.shape[0]), knots)


def _arc_pieces(center: np.ndarray, radius: float, theta0: float, sweep: float,
                end: np.ndarray | None = None) -> Nurbs:
    """Rational quadratic arc from angle theta0 over ``sweep`` (signed, rad), <= 90 deg pieces."""
    n_pieces = max(1, math.ceil(abs(sweep) / (math.pi / 2) - 1e-12))
    dtheta = sweep / n_pieces
    w_mid = math.cos(dtheta / 2)
    angles = theta0 + dtheta * np.arange(n_pieces + 1)
    ends = center + radius * np.column_stack([np.cos(angles), np.sin(angles)])
    mids_ang = angles[:-1] + dtheta / 2
    mids = center + (radius / w_mid) * np.column_stack([np.cos(mids_ang), np.sin(mids_ang)])
    cp = np.empty((2 * n_pieces + 1, 2))
    cp[0::2] = ends
    cp[1::2] = mids
    if end is not None:
        cp[-1] = end
    weights = np.ones(2 * n_pieces + 1)
    weights[1::2] = w_mid
    inner = np.repeat(np.arange(1, n_pieces) / n_pieces, 2)
    knots = np.concatenate([[0.0, 0.0, 0.0], inner, [1.0, 1.0, 1.0]])
    return Nurbs.from_trusted(cp, 2, weights, knots)


def arc_nurbs(start: ArrayLike, end: ArrayLike, center: ArrayLike, clockwise: bool, *,
              radius_tolerance_mm: float = 0.01, extra_turns: int = 0) -> Nurbs:
    """Circular arc (G2/G3 in the XY plane) as an exact rational quadratic NURBS.

    Parameters
    ----------
    start, end : array_like, shape (2,)
        Start and end point, mm. ``start == end`` means a full circle.
    center : array_like, shape (2,)
        Arc center, mm (absolute, i.e. start + (I, J) for G-code).
    clockwise : bool
        True for G2 (clockwise seen from +Z), False for G3.
    radius_tolerance_mm : float, default 0.01
        Largest accepted difference |end - center| - |start - center|; the arc
        has the start radius and its last control point is moved onto ``end``
        exactly, so the path stays continuous.
    extra_turns : int, default 0
        Full turns added before reaching ``end`` (G-code ``P`` minus 1).

    Returns
    -------
    Nurbs
        Degree 2 on [0, 1], split into pieces of at most 90 degrees (middle
        weights cos(half piece angle)), so curvature is exactly 1/R (signed:
        + for counterclockwise).

    Raises
    ------
    ToolpathError
        Zero radius, or end radius differing from the start radius by more than
        ``radius_tolerance_mm``.
    """
    a, b, c = _point2(start, "start"), _point2(end, "end"), _point2(center, "center")
    r0 = float(np.linalg.norm(a - c))
    r1 = float(np.linalg.norm(b - c))
    if r0 == 0.0:
        raise ToolpathError(f"arc has zero radius (start = center = {a.tolist()})",
                            field="center")
    if abs(r1 - r0) > radius_tolerance_mm:
        raise ToolpathError(
            f"arc end radius {r1:.6g} mm differs from start radius {r0:.6g} mm by more than "
            f"{radius_tolerance_mm:g} mm",
            field="center",
        )
    theta0 = math.atan2(a[1] - c[1], a[0] - c[0])
    theta1 = math.atan2(b[1] - c[1], b[0] - c[0])
    if clockwise:
        sweep = -((theta0 - theta1) % (2 * math.pi))
    else:
        sweep = (theta1 - theta0) % (2 * math.pi)
    if sweep == 0.0:
        sweep = -2 * math.pi if clockwise else 2 * math.pi
    sweep += (-2 * math.pi if clockwise else 2 * math.pi) * int(extra_turns)
    return _arc_pieces(c, r0, theta0, sweep, end=b)


def circle(radius_mm: float, center_mm: ArrayLike = (0.0, 0.0)) -> Nurbs:
    """Exact circle as the classic 9-point rational quadratic NURBS.

    Parameters
    ----------
    radius_mm : float
        Radius R > 0, mm.
    center_mm : array_like, shape (2,), default (0, 0)
        Center, mm.

    Returns
    -------
    Nurbs
        Degree 2, 9 control points (square corners with weights sqrt(2)/2),
        knots ``[0, 0, 0, 1/4, 1/4, 1/2, 1/2, 3/4, 3/4, 1, 1, 1]``; starts at
        angle 0 and runs counterclockwise, so the signed curvature is +1/R and
        the length 2 pi R.
    """
    r = float(radius_mm)
    if not (math.isfinite(r) and r > 0):
        raise ToolpathError(f"radius must be > 0, got {radius_mm!r}", field="radius_mm")
    c = _point2(center_mm, "center_mm")
    unit = np.array([[1, 0], [1, 1], [0, 1], [-1, 1], [-1, 0], [-1, -1], [0, -1], [1, -1],
                     [1, 0]], dtype=float)
    weights = np.ones(9)
    weights[1::2] = math.sqrt(2) / 2
    knots = np.array([0, 0, 0, 0.25, 0.25, 0.5, 0.5, 0.75, 0.75, 1, 1, 1], dtype=float)
    return Nurbs.from_trusted(c + r * unit, 2, weights, knots)


def random_nurbs(n_control_points: int, seed: int, degree: int = 3,
                 area_mm: tuple[float, float] = WORK_AREA_MM, *,
                 weight_range: tuple[float, float] | None = None) -> Nurbs:
    """Seeded random NURBS with control points anywhere in a square.

    Used for the machine identification run (a random cubic NURBS over the
    0..1200 mm square).

    Parameters
    ----------
    n_control_points : int
        Number of control points (>= degree + 1).
    seed : int
        Seed of ``numpy.random.default_rng``; equal seeds give equal curves.
    degree : int, default 3
    area_mm : (float, float), default (0, 1200)
        Lower and upper coordinate of the square, mm, for both axes.
    weight_range : (float, float), optional
        If given, weights are drawn uniformly from it (a rational curve);
        default all weights 1.

    Returns
    -------
    Nurbs
        Clamped uniform knots on [0, 1]; the curve stays inside the square
        (convex hull property).
    """
    rng = np.random.default_rng(seed)
    lo, hi = float(area_mm[0]), float(area_mm[1])
    n = int(n_control_points)
    cp = rng.uniform(lo, hi, size=(n, 2))
    if weight_range is None:
        weights = np.ones(n)
    else:
        weights = rng.uniform(float(weight_range[0]), float(weight_range[1]), size=n)
    return Nurbs(cp, degree, weights)


def butterfly_radius(t: ArrayLike) -> np.ndarray:
    """Temple Fay's butterfly in polar form, r(t) = e^sin t - 2 cos 4t + sin^5((2t - pi)/24)."""
    t_arr = np.asarray(t, dtype=float)
    r: np.ndarray = (np.exp(np.sin(t_arr)) - 2.0 * np.cos(4.0 * t_arr)
                     + np.sin((2.0 * t_arr - np.pi) / 24.0) ** 5)
    return r


def _butterfly_xy(t: np.ndarray) -> np.ndarray:
    r = butterfly_radius(t)
    return np.column_stack([r * np.cos(t), r * np.sin(t)])


_BUTTERFLY_SAMPLES_PER_TURN = 40_000
_BUTTERFLY_KNOTS_PER_TURN = 600
_BUTTERFLY_TOLERANCE_MM = 0.005


@functools.lru_cache(maxsize=8)
def _butterfly_map(t_max: float, lo_mm: float, hi_mm: float) -> tuple[float, tuple[float, float],
                                                                       float]:
    """Uniform scale and shift taking the curve's bounding box into [lo, hi]^2, centered."""
    turns = t_max / (2 * math.pi)
    t = np.linspace(0.0, t_max, max(2, int(math.ceil(_BUTTERFLY_SAMPLES_PER_TURN * turns))))
    xy = _butterfly_xy(t)
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    scale = (hi_mm - lo_mm) / float(np.max(hi - lo))
    center = 0.5 * (lo + hi)
    return scale, (float(center[0]), float(center[1])), 0.5 * (lo_mm + hi_mm)


def _check_butterfly_args(t_max: float,
                          area_mm: tuple[float, float]) -> tuple[float, float, float]:
    t_max = float(t_max)
    if not (0.0 < t_max <= 12 * math.pi + 1e-12):
        raise ValueError(f"t_max must be in (0, 12 pi], got {t_max!r}")
    lo, hi = float(area_mm[0]), float(area_mm[1])
    if not lo < hi:
        raise ValueError(f"area_mm must be (lo, hi) with lo < hi, got {area_mm!r}")
    return t_max, lo, hi


def butterfly_points(t: ArrayLike, t_max: float = 2 * math.pi,
                     area_mm: tuple[float, float] = (100.0, 1100.0)) -> np.ndarray:
    """Analytic butterfly points, scaled and shifted exactly like :func:`butterfly_curve`.

    Parameters
    ----------
    t : array_like, shape (N,)
        Polar angles, rad (in ``[0, t_max]`` for points of the fitted curve).
    t_max, area_mm
        As for :func:`butterfly_curve` (they fix the affine map).

    Returns
    -------
    numpy.ndarray, shape (N, 2)
        Points in mm.
    """
    t_max, lo, hi = _check_butterfly_args(t_max, area_mm)
    scale, center, mid = _butterfly_map(t_max, lo, hi)
    xy = _butterfly_xy(np.atleast_1d(np.asarray(t, dtype=float)))
    points: np.ndarray = (xy - np.array(center)) * scale + mid
    return points


@functools.lru_cache(maxsize=8)
def _butterfly_fit(t_max: float, lo: float, hi: float) -> Nurbs:
    turns = t_max / (2 * math.pi)
    n_samples = max(1000, int(math.ceil(_BUTTERFLY_SAMPLES_PER_TURN * turns)))
    t = np.linspace(0.0, t_max, n_samples)
    xy = butterfly_points(t, t_max, (lo, hi))
    chord = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
    u = chord / chord[-1]
    # knot density ~ (|kappa| + kappa_0)^(3/4) along the arc: the error of a cubic on a
    # span of length h scales like h^4 kappa^3, so this equidistributes it
    d1 = np.gradient(xy, t, axis=0)
    d2 = np.gradient(d1, t, axis=0)
    speed = np.linalg.norm(d1, axis=1)
    kappa = np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / speed**3
    density = (kappa + 0.003) ** 0.75
    cum = np.concatenate([[0.0], np.cumsum(0.5 * (density[1:] + density[:-1]) * np.diff(chord))])
    n_inner = max(4, int(math.ceil(_BUTTERFLY_KNOTS_PER_TURN * turns)))
    for _ in range(4):
        inner = np.interp(np.linspace(0.0, cum[-1], n_inner + 2)[1:-1], cum, u)
        knots = np.concatenate([np.zeros(4), inner, np.ones(4)])
        spline = make_lsq_spline(u, xy, knots, k=3)
        deviation = float(np.max(np.linalg.norm(spline(u) - xy, axis=1)))
        if deviation <= _BUTTERFLY_TOLERANCE_MM:
            break
        n_inner *= 2
    logger.debug("butterfly fit: %d control points, max deviation at the samples %.2e mm",
                 spline.c.shape[0], deviation)
    return Nurbs(spline.c, 3, None, spline.t)


def butterfly_curve(t_max: float = 2 * math.pi,
                    area_mm: tuple[float, float] = (100.0, 1100.0)) -> Nurbs:
    r"""Temple Fay's butterfly fitted by a cubic B-spline, scaled into the work area.

    The analytic curve is :math:`r(t) = e^{\sin t} - 2 \cos 4t + \sin^5((2t - \pi)/24)`,
    :math:`(x, y) = r (\cos t, \sin t)` for :math:`t \in [0, t_{max}]`, scaled uniformly
    and centered so that its bounding box fills ``area_mm`` in its larger direction
    (default [100, 1100] mm, inside the 0..1200 mm work area with a 100 mm margin).

    It is sampled densely (40,000 points per turn), parametrized by chord length and
    fitted in the least-squares sense (``scipy.interpolate.make_lsq_spline``) with
    600 interior knots per turn, placed with density ~ (|kappa| + 0.003/mm)^(3/4) so
    that the tight wing tips (radius about 3 mm) get short spans.

    Measured fitting deviation (``tests/optimizer/test_examples.py``, exact projection):
    for the default 604 control points, 1.24e-3 mm from 20,000 analytic points that
    were not fitted to the curve and 1.24e-3 mm from 20,001 curve points to the analytic
    curve; for ``t_max = 4 pi`` (1,204 control points) 1.31e-3 mm, for ``12 pi``
    (3,604 control points, several seconds to fit) 1.51e-3 mm
    (analytic to curve). The default fits in about 0.15 s. The requirement is
    < 0.01 mm. If a fit stays above 0.005 mm at its samples the knot count doubles (up
    to 3 times).

    Parameters
    ----------
    t_max : float, default 2 pi
        Last polar angle, rad; up to 12 pi (six turns; the sin^5 term makes every turn
        different).
    area_mm : (float, float), default (100, 1100)
        Square the curve is scaled into, mm.

    Returns
    -------
    Nurbs
        Cubic, clamped, non-rational, domain [0, 1] with u ~ arc length / total
        length. Cached per arguments (the object is immutable).
    """
    t_max, lo, hi = _check_butterfly_args(t_max, area_mm)
    return _butterfly_fit(t_max, lo, hi)
