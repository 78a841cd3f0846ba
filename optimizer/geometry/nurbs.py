"""NURBS curves: validated construction, exact vectorized evaluation, differential geometry.

A NURBS curve of degree :math:`p` with control points :math:`P_i`, weights
:math:`w_i > 0` and knot vector :math:`t_0 \\le \\dots \\le t_{n+p}` is

.. math::

    C(u) = \\frac{\\sum_i N_{i,p}(u)\\, w_i P_i}{\\sum_i N_{i,p}(u)\\, w_i}
         = \\frac{A(u)}{w(u)}, \\qquad u \\in [t_p, t_n],

i.e. a B-spline over the homogeneous coordinates :math:`(w_i P_i, w_i)`
divided by its last coordinate (the same view as ``scipy.interpolate.BSpline``
with a ``(n, d + 1)`` coefficient array). Derivatives of the quotient follow the
Leibniz rule (Piegl & Tiller, *The NURBS Book*, eq. 4.8 / algorithm A4.2):

.. math::

    C^{(k)} = \\frac{1}{w}\\Big(A^{(k)} - \\sum_{i=1}^{k} \\binom{k}{i}
              w^{(i)} C^{(k-i)}\\Big).

How it is computed (numba-compiled kernels, :mod:`optimizer.geometry._nurbs_kernels`): once
per curve, the exact B-spline derivatives of the homogeneous curve at each
non-empty knot span start (basis-function derivatives by algorithm A2.3 of the
same book) give the span's homogeneous polynomial in the local variable
:math:`x = (u - t_j)/h_j \\in [0, 1]`,
:math:`(A, w) = \\sum_i c_{ji} x^i` with :math:`c_{ji} = h_j^i (A, w)^{(i)}(t_j) / i!`.
Evaluation is then a binary search for the span plus Horner's scheme with
derivatives and the quotient rule, so one pass gives every order at once:
1,000,000 parameters with C, C', C'' take about 0.06 s of CPU time
(docs/BENCHMARKS.md, "Geometry"). Agreement with geomdl's A4.2 is 1e-14..1e-13
relative (``tests/optimizer/test_nurbs.py``). At an interior knot the span to
the right is used (right-continuous derivatives).

Parameters outside the domain ``[t_p, t_n]`` are evaluated by extending the
polynomial of the first or last non-empty knot span (as ``scipy`` does with
``extrapolate=True``); callers that need the curve itself clip ``u`` first.

Examples
--------
>>> import numpy as np
>>> from optimizer.geometry.nurbs import Nurbs
>>> c = Nurbs([[0, 0], [1, 2], [3, 2], [4, 0]], degree=3)
>>> c(0.5)
array([2. , 1.5])
>>> c(np.array([0.0, 1.0])).shape
(2, 2)
>>> c.derivatives(0.5, order=2).shape
(3, 2)
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from optimizer.errors import ToolpathError
from optimizer.geometry._nurbs_kernels import _eval_homogeneous_many, _eval_many, _eval_many_order3
from optimizer.geometry.arclength import ArcLengthTable
from optimizer.geometry.projection import Projection, Projector

__all__ = ["Nurbs", "DifferentialGeometry"]

logger = logging.getLogger(__name__)

#: Largest derivative order the compiled kernels accept (A2.3 works for any
#: order; this bounds the scratch arrays).
MAX_DERIVATIVE_ORDER = 12
#: Largest degree accepted. Each span is evaluated in the power basis, whose
#: rounding error grows about 3x per degree: against exact (de Casteljau)
#: evaluation a rational Bezier of degree 15 is within 1e-9 of its coordinate
#: magnitude (C' within 1e-6 relative), degree 16 already above 1e-9 and degree
#: 24 about 1e-5 (``tests/optimizer/test_nurbs.py``).
MAX_DEGREE = 15


# --------------------------------------------------------------------------
# validation helpers
# --------------------------------------------------------------------------


def _fmt(value: float) -> str:
    """Shortest faithful text of a float: 0.2 -> '0.2', -1.0 -> '-1'."""
    text = repr(float(value))
    return text[:-2] if text.endswith(".0") else text


def _as_float_array(value: object, field: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ToolpathError(f"{field} must be an array of numbers ({exc})", field=field) from None
    return arr


def _check_finite(arr: np.ndarray, field: str) -> None:
    bad = np.argwhere(~np.isfinite(arr))
    if bad.size:
        idx = ", ".join(str(int(i)) for i in bad[0])
        raise ToolpathError(
            f"all values must be finite ({field}[{idx}] is {_fmt(float(arr[tuple(bad[0])]))})",
            field=field,
        )


def clamped_uniform_knots(n_control_points: int, degree: int) -> np.ndarray:
    """Clamped uniform knot vector on [0, 1].

    Parameters
    ----------
    n_control_points : int
        Number of control points n (>= degree + 1).
    degree : int
        Polynomial degree p >= 1.

    Returns
    -------
    numpy.ndarray, shape (n + p + 1,)
        ``p + 1`` zeros, the ``n - p - 1`` interior knots ``k / (n - p)``,
        ``p + 1`` ones.
    """
    n, p = int(n_control_points), int(degree)
    interior = np.arange(1, n - p) / (n - p)
    return np.concatenate([np.zeros(p + 1), interior, np.ones(p + 1)])


def _validate(control_points: ArrayLike, degree: int, weights: ArrayLike | None,
              knots: ArrayLike | None) -> tuple[np.ndarray, int, np.ndarray, np.ndarray]:
    if isinstance(degree, bool):
        raise ToolpathError(f"degree must be an integer >= 1, got {degree!r}", field="degree")
    try:
        p = int(degree)
    except (TypeError, ValueError):
        raise ToolpathError(
            f"degree must be an integer >= 1, got {degree!r}", field="degree"
        ) from None
    if p != degree:
        raise ToolpathError(f"degree must be an integer >= 1, got {degree!r}", field="degree")
    if p < 1:
        raise ToolpathError(f"degree must be >= 1, got {p}", field="degree")
    if p > MAX_DEGREE:
        raise ToolpathError(f"degree must be <= {MAX_DEGREE} (higher degrees cannot be "
                            f"evaluated accurately), got {p}", field="degree")

    cp = _as_float_array(control_points, "control_points")
    if cp.ndim != 2 or cp.shape[1] not in (2, 3):
        raise ToolpathError(
            f"control_points must have shape (n, 2) or (n, 3), got {cp.shape}",
            field="control_points",
        )
    n: int = cp.shape[0]
    if n < p + 1:
        raise ToolpathError(
            f"at least degree+1 = {p + 1} control points needed, got {n}",
            field="control_points",
        )
    _check_finite(cp, "control_points")

    if weights is None:
        w = np.ones(n)
    else:
        w = _as_float_array(weights, "weights")
        if w.shape != (n,):
            raise ToolpathError(
                f"weights must have shape (n_control_points,) = ({n},), got {w.shape}",
                field="weights",
            )
        _check_finite(w, "weights")
        bad = np.flatnonzero(w <= 0)
        if bad.size:
            i = int(bad[0])
            raise ToolpathError(f"weights must be > 0 (weights[{i}]={_fmt(w[i])})",
                                field="weights")

    if knots is None:
        t = clamped_uniform_knots(n, p)
    else:
        t = _as_float_array(knots, "knots")
        if t.ndim != 1 or t.shape[0] != n + p + 1:
            got = t.shape[0] if t.ndim == 1 else t.shape
            raise ToolpathError(
                f"knot count must be n_control_points + degree + 1 = {n + p + 1}, got {got}",
                field="knots",
            )
        _check_finite(t, "knots")
        dec = np.flatnonzero(np.diff(t) < 0)
        if dec.size:
            i = int(dec[0])
            raise ToolpathError(
                f"knots must be non-decreasing (knots[{i}]={_fmt(t[i])} > "
                f"knots[{i + 1}]={_fmt(t[i + 1])})",
                field="knots",
            )
        # a value repeated more than p+1 times gives an identically zero basis function
        starts = np.flatnonzero(np.concatenate([[True], np.diff(t) > 0]))
        counts = np.diff(np.concatenate([starts, [t.shape[0]]]))
        worst = int(np.argmax(counts))
        if counts[worst] > p + 1:
            i0 = int(starts[worst])
            raise ToolpathError(
                f"knot {_fmt(t[i0])} has multiplicity {int(counts[worst])} "
                f"(knots[{i0}..{i0 + int(counts[worst]) - 1}]), at most degree+1 = {p + 1}",
                field="knots",
            )
        if not t[p] < t[n]:
            raise ToolpathError(
                f"empty parameter domain (knots[{p}]={_fmt(t[p])} must be < "
                f"knots[{n}]={_fmt(t[n])})",
                field="knots",
            )
        # each span's polynomial is scaled by its width**i (i <= max(p, 3))
        h = np.diff(t[p:n + 1])
        h = h[h > 0]
        with np.errstate(over="ignore", under="ignore"):
            scaled = h ** max(p, 3)
        bad = np.flatnonzero(~(np.isfinite(scaled) & (scaled >= np.finfo(float).tiny)))
        if bad.size:
            raise ToolpathError(
                f"a knot span {_fmt(h[bad[0]])} wide cannot be evaluated in floating point "
                f"(its width**{max(p, 3)} under- or overflows); rescale the knots",
                field="knots",
            )
    return cp, p, w, t


def _readonly(arr: np.ndarray) -> np.ndarray:
    arr = np.ascontiguousarray(arr, dtype=float)
    arr.setflags(write=False)
    return arr


def _cross2(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    cross: np.ndarray = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return cross


def _rot90(v: np.ndarray) -> np.ndarray:
    out = np.empty_like(v)
    out[..., 0] = -v[..., 1]
    out[..., 1] = v[..., 0]
    return out


# --------------------------------------------------------------------------
# results
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class DifferentialGeometry:
    """Point, Frenet frame, curvature and their derivatives at parameters ``u``.

    Shapes are ``(N,)`` / ``(N, d)`` for an array ``u`` and ``()`` / ``(d,)``
    for a scalar. Lengths in mm, ``u`` in the curve's parameter units.

    Attributes
    ----------
    u : parameter values.
    point : C(u), mm.
    tangent : unit tangent T = C'/|C'|.
    normal : unit normal N; in 2-D T rotated by +90 deg, in 3-D the principal
        normal (NaN where the curve is straight).
    speed_mm : ds/du = |C'|, mm per parameter unit.
    dspeed_du_mm : d^2 s / du^2 = C'.C''/|C'|.
    curvature_1_mm : kappa; signed in 2-D, (x'y'' - y'x'')/|C'|^3 (> 0 turning
        left), unsigned |C' x C''|/|C'|^3 in 3-D.
    dcurvature_du_1_mm : d kappa / du.
    dcurvature_ds_1_mm2 : d kappa / ds = (d kappa / du) / |C'|.
    dtangent_ds_1_mm : dT/ds = kappa N (Frenet).
    dnormal_ds_1_mm : dN/ds = -kappa T (2-D; in 3-D the torsion term is left out).
    """

    u: np.ndarray
    point: np.ndarray
    tangent: np.ndarray
    normal: np.ndarray
    speed_mm: np.ndarray
    dspeed_du_mm: np.ndarray
    curvature_1_mm: np.ndarray
    dcurvature_du_1_mm: np.ndarray
    dcurvature_ds_1_mm2: np.ndarray
    dtangent_ds_1_mm: np.ndarray
    dnormal_ds_1_mm: np.ndarray


# --------------------------------------------------------------------------
# the curve
# --------------------------------------------------------------------------


class Nurbs:
    """A validated NURBS curve in 2-D (or 3-D), evaluated exactly and vectorized.

    Parameters
    ----------
    control_points : array_like, shape (n, d), d in {2, 3}
        Control points, mm.
    degree : int
        Polynomial degree p >= 1 (order p + 1).
    weights : array_like, shape (n,), optional
        Positive weights; default all ones (a non-rational B-spline).
    knots : array_like, shape (n + p + 1,), optional
        Non-decreasing knot vector, clamped or not; each value at most p + 1
        times. The parameter domain is ``[knots[p], knots[n]]``. Default:
        clamped uniform on [0, 1].

    Raises
    ------
    ToolpathError
        With ``field`` set to ``"control_points"``, ``"degree"``, ``"weights"``
        or ``"knots"`` and a message naming the offending entry, e.g.
        ``"knots: knot count must be n_control_points + degree + 1 = 12, got 11"``.

    Notes
    -----
    The object is immutable: arrays are read-only and the arc-length table and
    the projection index are built lazily once (``functools.cached_property``).

    Zero speed (|C'| = 0, e.g. a doubled control point at a clamped end or a
    cusp): ``tangent`` falls back to the first non-vanishing higher derivative
    (C'' then C'''), i.e. the one-sided limit of C'/|C'| from inside the
    domain (from the right; from the left at the domain end); it is NaN only if
    C', C'' and C''' all vanish. ``curvature`` there is the limit
    ``sign(C'' x C''') * inf`` (a cusp needs the feed to stop), or 0 when
    C'' x C''' = 0; ``dcurvature_*`` are NaN. Nothing else divides by |C'|.
    """

    __slots__ = ("_cp", "_w", "_knots", "_p", "_cw", "_first", "_last", "__dict__")

    def __init__(self, control_points: ArrayLike, degree: int, weights: ArrayLike | None = None,
                 knots: ArrayLike | None = None) -> None:
        cp, p, w, t = _validate(control_points, degree, weights, knots)
        self._setup(cp, p, w, t)

    @classmethod
    def from_trusted(cls, control_points: ArrayLike, degree: int, weights: ArrayLike,
                     knots: ArrayLike) -> Nurbs:
        """Build without validation (internal fast path for data already checked).

        Parameters are as for :class:`Nurbs`, but ``weights`` and ``knots`` are
        required and nothing is checked: invalid data gives undefined results.
        """
        obj = cls.__new__(cls)
        obj._setup(np.asarray(control_points, dtype=float), int(degree),
                   np.asarray(weights, dtype=float), np.asarray(knots, dtype=float))
        return obj

    def __reduce__(self) -> tuple[Callable[..., Nurbs],
                                  tuple[np.ndarray, int, np.ndarray, np.ndarray]]:
        """Pickle the defining data only; the lazy tables are rebuilt on use."""
        return (Nurbs.from_trusted, (np.array(self._cp), self._p, np.array(self._w),
                                     np.array(self._knots)))

    def _setup(self, cp: np.ndarray, p: int, w: np.ndarray, t: np.ndarray) -> None:
        self._cp = _readonly(cp)
        self._w = _readonly(w)
        self._knots = _readonly(t)
        self._p = p
        self._cw = _readonly(np.column_stack([cp * w[:, None], w]))
        n = cp.shape[0]
        nonempty = np.flatnonzero(t[p:n] < t[p + 1:n + 1]) + p
        self._first = int(nonempty[0])
        self._last = int(nonempty[-1])

    @cached_property
    def _poly(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-span homogeneous polynomials: breakpoints (m+1,), coefficients (m, p+1, D).

        On span j, ``(A, w)(u) = sum_i coef[j, i] x**i`` with
        ``x = (u - brk[j]) / (brk[j+1] - brk[j])``; ``coef[j, i] = h**i A^(i)(brk[j]) / i!``
        from the exact B-spline derivatives (A2.3) at the span start.
        """
        brk = np.ascontiguousarray(self.spans)
        return _readonly(brk), self._span_polynomials(brk, absolute=False)

    @cached_property
    def _poly_magnitude(self) -> np.ndarray:
        """Magnitudes behind :attr:`_poly`'s coefficients, shape (m, p+1, D).

        ``h**i / i! * sum_j |N_j^(i)(brk[k])| |cw_j|`` on span k: at least
        ``|coef|``, and what the coefficients' rounding errors scale with (so
        :mod:`optimizer.geometry.arclength` can tell rounding noise from shape).
        """
        return self._span_polynomials(self._poly[0], absolute=True)

    def _span_polynomials(self, brk: np.ndarray, absolute: bool) -> np.ndarray:
        p = self._p
        flat = np.ascontiguousarray(brk[:-1])
        hd = np.empty((p + 1, flat.shape[0], self.dim + 1))  # (p+1, m, D)
        _eval_homogeneous_many(self._knots, self._cw, p, self._first, self._last, flat, p, hd,
                               absolute)
        h = np.diff(brk)
        fact = np.array([float(math.factorial(i)) for i in range(p + 1)])
        powers = h[None, :] ** np.arange(p + 1)[:, None] / fact[:, None]  # (p+1, m)
        return _readonly(np.transpose(hd * powers[:, :, None], (1, 0, 2)))

    # -- basic data --------------------------------------------------------
    @property
    def control_points(self) -> np.ndarray:
        """Control points, shape (n, d), mm (read-only)."""
        return self._cp

    @property
    def weights(self) -> np.ndarray:
        """Weights, shape (n,) (read-only)."""
        return self._w

    @property
    def knots(self) -> np.ndarray:
        """Knot vector, shape (n + p + 1,) (read-only)."""
        return self._knots

    @property
    def degree(self) -> int:
        """Polynomial degree p."""
        return self._p

    @property
    def dim(self) -> int:
        """Space dimension d (2 or 3)."""
        return int(self._cp.shape[1])

    @property
    def n_control_points(self) -> int:
        """Number of control points n."""
        return int(self._cp.shape[0])

    @property
    def domain(self) -> tuple[float, float]:
        """Parameter domain ``(knots[p], knots[n])``."""
        return float(self._knots[self._p]), float(self._knots[self.n_control_points])

    @property
    def is_rational(self) -> bool:
        """True when the weights are not all equal (a true NURBS)."""
        return bool(np.ptp(self._w) > 0)

    @property
    def spans(self) -> np.ndarray:
        """Breakpoints of the non-empty knot spans in the domain, shape (m + 1,)."""
        u0, u1 = self.domain
        t = self._knots
        inner = np.unique(t[(t > u0) & (t < u1)])
        return np.concatenate([[u0], inner, [u1]])

    @property
    def homogeneous_coefficients(self) -> np.ndarray:
        """B-spline coefficients (w P, w), shape (n, d + 1) (read-only)."""
        return self._cw

    def __repr__(self) -> str:
        u0, u1 = self.domain
        return (f"Nurbs(degree={self._p}, n_control_points={self.n_control_points}, "
                f"dim={self.dim}, rational={self.is_rational}, domain=({u0:g}, {u1:g}))")

    # -- evaluation --------------------------------------------------------
    def _eval(self, u: ArrayLike, order: int) -> tuple[np.ndarray, bool, tuple[int, ...]]:
        order = int(order)
        if not 0 <= order <= MAX_DERIVATIVE_ORDER:
            raise ValueError(f"derivative order must be in 0..{MAX_DERIVATIVE_ORDER}, "
                             f"got {order}")
        u_arr = np.asarray(u, dtype=float)
        flat = np.ascontiguousarray(u_arr.reshape(-1))
        result = np.empty((order + 1, flat.shape[0], self.dim))
        brk, coef = self._poly
        if order <= 3:
            _eval_many_order3(brk, coef, flat, order, result)
        else:
            _eval_many(brk, coef, flat, order, result)
        return result, u_arr.ndim == 0, u_arr.shape

    def __call__(self, u: ArrayLike, nu: int = 0) -> np.ndarray:
        """The curve (or its ``nu``-th derivative) at ``u``.

        Parameters
        ----------
        u : float or array_like, shape (N,)
            Parameter values (in the domain; outside it the end polynomials
            are extended).
        nu : int, default 0
            Derivative order, 0..12 (d^nu C / du^nu, mm per parameter unit^nu).

        Returns
        -------
        numpy.ndarray
            Shape (d,) for a scalar ``u``, else ``u.shape + (d,)``.
        """
        result, scalar, shape = self._eval(u, nu)
        out: np.ndarray = result[int(nu)]
        return out[0, ...] if scalar else out.reshape(shape + (self.dim,))

    def derivatives(self, u: ArrayLike, order: int = 3) -> np.ndarray:
        """C, C', ..., C^(order) at ``u`` in one pass.

        Parameters
        ----------
        u : float or array_like, shape (N,)
        order : int, default 3
            Highest derivative order (0..12).

        Returns
        -------
        numpy.ndarray
            Shape (order + 1, N, d), or (order + 1, d) for a scalar ``u``.
        """
        result, scalar, shape = self._eval(u, order)
        if scalar:
            return result[:, 0, :]
        return result.reshape((result.shape[0],) + shape + (self.dim,))

    def homogeneous_derivatives(self, u: ArrayLike, order: int = 1) -> np.ndarray:
        """Derivatives of the homogeneous curve (A, w) = sum N_i (w_i P_i, w_i).

        Returns
        -------
        numpy.ndarray
            Shape (order + 1, N, d + 1) for an array ``u`` of shape (N,).
        """
        flat = np.ascontiguousarray(np.asarray(u, dtype=float).reshape(-1))
        result = np.empty((int(order) + 1, flat.shape[0], self.dim + 1))
        _eval_homogeneous_many(self._knots, self._cw, self._p, self._first, self._last,
                               flat, int(order), result)
        return result

    # -- differential geometry --------------------------------------------
    def speed(self, u: ArrayLike) -> np.ndarray:
        """ds/du = |C'(u)|, mm per parameter unit; shape (N,) or ()."""
        speed: np.ndarray = np.linalg.norm(self(u, 1), axis=-1)
        return speed

    def _tangent_from(self, u: ArrayLike, ders: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Unit tangent and speed from derivatives (order >= 3), zero-speed safe."""
        d1 = ders[1]
        speed = np.linalg.norm(d1, axis=-1)
        with np.errstate(invalid="ignore", divide="ignore"):
            tangent = d1 / speed[..., None]
        stopped = ~(speed > 0)
        if np.any(stopped):
            # one-sided limit of C'/|C'| from inside the domain
            side = np.where(np.asarray(u, dtype=float) >= self.domain[1], -1.0, 1.0)
            side = np.broadcast_to(side, speed.shape)
            d2 = ders[2][stopped]
            d3 = ders[3][stopped]
            n2 = np.linalg.norm(d2, axis=-1)
            n3 = np.linalg.norm(d3, axis=-1)
            with np.errstate(invalid="ignore", divide="ignore"):
                t2 = side[stopped][:, None] * d2 / n2[:, None]
                t3 = d3 / n3[:, None]
            fallback = np.where((n2 > 0)[:, None], t2, t3)
            tangent[stopped] = fallback
        return tangent, speed

    def geometry(self, u: ArrayLike) -> DifferentialGeometry:
        """Everything the feedrate optimizer needs at ``u`` from one evaluation.

        Parameters
        ----------
        u : float or array_like, shape (N,)

        Returns
        -------
        DifferentialGeometry
            See its attributes for the formulas; zero-speed handling as in the
            class notes.

        Notes
        -----
        With :math:`b = C' \\times C''` (a scalar in 2-D):

        .. math::

            \\kappa = b / |C'|^3, \\qquad
            \\frac{d\\kappa}{du} = \\frac{C' \\times C'''}{|C'|^3}
                - 3 \\kappa \\frac{C' \\cdot C''}{|C'|^2},

        and :math:`d/ds = |C'|^{-1} d/du`. In 3-D :math:`\\kappa = |b|/|C'|^3`
        and :math:`d|b|/du = b \\cdot (C' \\times C''') / |b|`.
        """
        u_arr = np.asarray(u, dtype=float)
        ders = self.derivatives(u_arr, order=3)
        d1, d2, d3 = ders[1], ders[2], ders[3]
        tangent, speed = self._tangent_from(u_arr, ders)
        dot12 = np.sum(d1 * d2, axis=-1)
        with np.errstate(invalid="ignore", divide="ignore"):
            dspeed = dot12 / speed
            if self.dim == 2:
                b = _cross2(d1, d2)
                b3 = _cross2(d1, d3)
                normal = _rot90(tangent)
                kappa = b / speed**3
                dkappa_du = b3 / speed**3 - 3.0 * kappa * dot12 / speed**2
            else:
                bv = np.cross(d1, d2)
                b = np.linalg.norm(bv, axis=-1)
                b3 = np.sum(bv * np.cross(d1, d3), axis=-1) / b
                kappa = b / speed**3
                dkappa_du = b3 / speed**3 - 3.0 * kappa * dot12 / speed**2
                nvec = np.cross(np.cross(d1, d2), d1)
                normal = nvec / np.linalg.norm(nvec, axis=-1)[..., None]
            stopped = ~(speed > 0)
            if np.any(stopped):
                d23 = (_cross2(d2, d3) if self.dim == 2
                       else np.linalg.norm(np.cross(d2, d3), axis=-1))
                limit = np.where(d23 == 0, 0.0, np.sign(d23) * np.inf)
                kappa = np.where(stopped, limit, kappa)
                dspeed = np.where(stopped, np.linalg.norm(d2, axis=-1), dspeed)
                dkappa_du = np.where(stopped, np.nan, dkappa_du)
            dkappa_ds = dkappa_du / speed
            finite_k = np.where(np.isfinite(kappa), kappa, 0.0)
            dtangent = finite_k[..., None] * normal
            dnormal = -finite_k[..., None] * tangent
        return DifferentialGeometry(
            u=u_arr, point=ders[0], tangent=tangent, normal=normal, speed_mm=speed,
            dspeed_du_mm=dspeed, curvature_1_mm=kappa, dcurvature_du_1_mm=dkappa_du,
            dcurvature_ds_1_mm2=dkappa_ds, dtangent_ds_1_mm=dtangent,
            dnormal_ds_1_mm=dnormal,
        )

    def tangent(self, u: ArrayLike) -> np.ndarray:
        """Unit tangent C'/|C'|, shape (N, d) or (d,)."""
        u_arr = np.asarray(u, dtype=float)
        return self._tangent_from(u_arr, self.derivatives(u_arr, order=3))[0]

    def normal(self, u: ArrayLike) -> np.ndarray:
        """Unit normal: tangent rotated +90 deg (2-D), principal normal (3-D)."""
        if self.dim == 2:
            return _rot90(self.tangent(u))
        return self.geometry(u).normal

    def curvature(self, u: ArrayLike) -> np.ndarray:
        """Curvature kappa, 1/mm: signed (x'y'' - y'x'')/|C'|^3 in 2-D; shape (N,) or ()."""
        return self.geometry(u).curvature_1_mm

    def curvature_derivative(self, u: ArrayLike) -> np.ndarray:
        """d kappa / du, 1/mm per parameter unit; shape (N,) or ()."""
        return self.geometry(u).dcurvature_du_1_mm

    # -- lazily built companions ------------------------------------------
    @cached_property
    def arc_length(self) -> ArcLengthTable:
        """Arc-length table s(u) <-> u(s), built on first use (see
        :mod:`optimizer.geometry.arclength`)."""
        return ArcLengthTable(self)

    @property
    def length(self) -> float:
        """Total arc length, mm (relative accuracy about 1e-12)."""
        return self.arc_length.length_mm

    @cached_property
    def projector(self) -> Projector:
        """Projection index (Bezier pieces and bounding-circle tree), built on first use."""
        return Projector(self)

    def project(self, points: ArrayLike, u_ref: ArrayLike | None = None,
                **kwargs: Any) -> Projection:
        """Signed minimum distance from ``points`` to the curve, and the foot points.

        Parameters
        ----------
        points : array_like, shape (N, d) or (d,)
            Points, mm.
        u_ref : float or array_like, shape (N,), optional
            Reference parameters (e.g. the commanded position) that seed a local
            Newton search; the global minimum is certified either way.
        **kwargs
            Passed to :meth:`optimizer.geometry.projection.Projector.project`.

        Returns
        -------
        optimizer.geometry.projection.Projection
        """
        return self.projector.project(points, u_ref=u_ref, **kwargs)

