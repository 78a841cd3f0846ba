"""Window-local path geometry for the feedrate NLP: piecewise quintics in arc length.

The NLP evaluates the axis positions ``x(s), y(s)`` at every 250 us sample of a
receding-horizon window, at arc lengths ``s`` that are decision expressions.
Inside CasADi the geometry is a piecewise polynomial on a *uniform* grid of
``n_intervals`` pieces over the window's arc-length range: each sample looks up
its piece with ``floor`` and a parametric gather (``MX.get_nz`` with a symbolic
index), then evaluates a degree-5 polynomial in the local coordinate
``tau in [0, 1)`` by Horner's rule. The coefficients are NLP parameters, so one
compiled solver serves every window and every path. This is far cheaper than
CasADi's parametric ``bspline`` node, whose derivatives rebuild the derivative
coefficients at every mapped point (two orders of magnitude in the Hessian).

The pieces are quintic Hermite interpolants of the true curve at the
breakpoints: position, unit tangent and ``kappa n`` (the first and second
arc-length derivatives) exact there, C2 across pieces. The axis jerk the NLP
bounds is ``q3 v^3 + 3 q2 v a + q1 j`` (``qk`` the k-th arc-length derivative),
so the third derivative matters (a least-squares position fit gets it wrong by
tenths of a percent of the jerk). A cubic NURBS has jumps of ``q3`` at its knots
that no smooth piece follows exactly; the driver's a-posteriori check on the
true curve (:func:`optimizer.planning.pipeline.check_profile` of the OCP's answer) catches what the
margin
does not.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

__all__ = ["DEGREE", "WindowGeometry", "fit_window_geometry", "piecewise_poly",
           "piecewise_poly_derivatives"]

#: Degree of the window-local pieces (C4 quintics).
DEGREE = 5
_SAMPLES_PER_PIECE = 4


@dataclass(frozen=True)
class WindowGeometry:
    """Piecewise-quintic ``x(s), y(s)`` over ``[s_lo_mm, s_lo_mm + n * h_mm]``.

    Parameters
    ----------
    s_lo_mm : float
        Arc length of the window's origin, mm (local coordinate 0).
    h_mm : float
        Piece length, mm.
    origin_mm : ndarray, shape (2,)
        Position subtracted from every piece (the curve at ``s_lo_mm``), mm.
    coefficients : ndarray, shape (2, n, DEGREE + 1)
        Per axis and piece, the coefficients of ``tau**j`` (``tau = (s - s_j)/h``)
        of the position relative to ``origin_mm``, mm.
    """

    s_lo_mm: float
    h_mm: float
    origin_mm: np.ndarray
    coefficients: np.ndarray

    @property
    def n_intervals(self) -> int:
        return int(self.coefficients.shape[1])

    def flat(self, axis: int) -> np.ndarray:
        """Coefficients of one axis, piece-major, shape (n * (DEGREE + 1),)."""
        return np.ascontiguousarray(self.coefficients[axis]).ravel()

    def __call__(self, s_mm: np.ndarray, nu: int = 0) -> np.ndarray:
        """Evaluate the pieces (or their ``nu``-th derivative in s) at ``s_mm``, shape (N, 2).

        Positions are absolute (``origin_mm`` added back) for ``nu == 0``.
        """
        s = np.atleast_1d(np.asarray(s_mm, dtype=float))
        xn = (s - self.s_lo_mm) / self.h_mm
        idx = np.clip(np.floor(xn), 0, self.n_intervals - 1).astype(int)
        tau = xn - idx
        out = np.zeros((s.size, 2))
        for a in range(2):
            c = self.coefficients[a, idx]  # (N, D+1)
            acc = np.zeros(s.size)
            for j in range(DEGREE, nu - 1, -1):
                fac = math.factorial(j) / math.factorial(j - nu)
                acc = acc * tau + fac * c[:, j]
            out[:, a] = acc / self.h_mm**nu
        if nu == 0:
            out += self.origin_mm
        return out


def fit_window_geometry(
    curve: Any, s_lo_mm: float, s_hi_mm: float, n_intervals: int
) -> WindowGeometry:
    """Fit the window pieces to ``curve`` over ``[s_lo_mm, s_hi_mm]``.

    Parameters
    ----------
    curve : optimizer.geometry.nurbs.Nurbs
        2-D curve with ``arc_length.u_of_s`` and ``length``.
    s_lo_mm, s_hi_mm : float
        Arc-length range, mm; clipped to ``[0, curve.length]``.
    n_intervals : int
        Number of uniform pieces (fixed per compiled NLP).
    """
    length = float(curve.length)
    lo = min(max(float(s_lo_mm), 0.0), length)
    hi = min(max(float(s_hi_mm), lo), length)
    span = max(hi - lo, 1e-9)
    h = span / n_intervals
    n_pts = n_intervals * _SAMPLES_PER_PIECE + 1
    s = np.linspace(lo, lo + span, n_pts)
    u = curve.arc_length.u_of_s(np.clip(s, 0.0, length))
    pos = np.asarray(curve(u), dtype=float)
    if hi - lo < 1e-6:
        # A degenerate window (already at the end): constant pieces.
        coef = np.zeros((2, n_intervals, DEGREE + 1))
        return WindowGeometry(lo, h, pos[0].copy(), coef)
    origin = pos[0].copy()
    # quintic Hermite pieces: position, tangent and kappa*n (d/ds, d2/ds2 of the
    # arc-length parametrization) exact at every breakpoint, C2 across them
    sb = np.linspace(lo, lo + span, n_intervals + 1)
    g = curve.geometry(curve.arc_length.u_of_s(np.clip(sb, 0.0, length)))
    p = np.asarray(g.point, dtype=float)[:, :2] - origin
    kappa = np.nan_to_num(np.asarray(g.curvature_1_mm, dtype=float), nan=0.0)
    d1 = h * np.asarray(g.tangent, dtype=float)[:, :2]
    d2 = h**2 * kappa[:, None] * np.asarray(g.normal, dtype=float)[:, :2]
    dp = p[1:] - p[:-1]
    p0, v0, a0, v1, a1 = p[:-1], d1[:-1], d2[:-1], d1[1:], d2[1:]
    c = np.empty((n_intervals, DEGREE + 1, 2))
    c[:, 0], c[:, 1], c[:, 2] = p0, v0, a0 / 2.0
    c[:, 3] = 10 * dp - 6 * v0 - 4 * v1 - (3 * a0 - a1) / 2.0
    c[:, 4] = -15 * dp + 8 * v0 + 7 * v1 + (3 * a0 - 2 * a1) / 2.0
    c[:, 5] = 6 * dp - 3 * v0 - 3 * v1 - (a0 - a1) / 2.0
    coef = np.transpose(c, (2, 0, 1)).copy()
    return WindowGeometry(lo, h, origin, coef)


def piecewise_poly(coef_flat: ca.MX, xn: ca.MX, n_intervals: int) -> ca.MX:
    """CasADi evaluation of one axis' pieces at normalized coordinates ``xn``.

    Parameters
    ----------
    coef_flat : MX, shape (n_intervals * (DEGREE + 1), 1)
        Piece-major coefficients (:meth:`WindowGeometry.flat`).
    xn : MX, shape (N, 1)
        ``(s - s_lo) / h``; values outside ``[0, n)`` extrapolate the end pieces.
    n_intervals : int
    """
    idx = ca.fmin(ca.fmax(ca.floor(xn), 0), n_intervals - 1)
    tau = xn - idx
    base = idx * (DEGREE + 1)
    acc = coef_flat.get_nz(False, base + DEGREE)
    for j in range(DEGREE - 1, -1, -1):
        acc = acc * tau + coef_flat.get_nz(False, base + j)
    return acc


def piecewise_poly_derivatives(coef_flat: ca.MX, xn: ca.MX, n_intervals: int
                               ) -> tuple[ca.MX, ca.MX, ca.MX]:
    """Value and first two derivatives in ``xn`` of one axis' pieces (see :func:`piecewise_poly`).

    Divide the derivatives by ``h`` and ``h**2`` for ``d/ds`` and ``d2/ds2``.
    """
    idx = ca.fmin(ca.fmax(ca.floor(xn), 0), n_intervals - 1)
    tau = xn - idx
    base = idx * (DEGREE + 1)
    return horner_derivatives([coef_flat.get_nz(False, base + j) for j in range(DEGREE + 1)],
                              tau)


def horner_derivatives(c: list, tau: object) -> tuple:
    """``p(tau), p'(tau), p''(tau)`` of ``p = sum_j c[j] tau**j`` by Horner's scheme
    (``c`` of length ``DEGREE + 1``; any type with ``*`` and ``+``: floats, SX, MX)."""
    val, d1, d2 = c[DEGREE], DEGREE * c[DEGREE], DEGREE * (DEGREE - 1) * c[DEGREE]
    for j in range(DEGREE - 1, -1, -1):
        val = val * tau + c[j]
        if j >= 1:
            d1 = d1 * tau + j * c[j]
        if j >= 2:
            d2 = d2 * tau + j * (j - 1) * c[j]
    return val, d1, d2
