"""Arc length of a NURBS curve: s(u) and its inverse u(s), vectorized, about 1e-12 relative.

The speed :math:`|C'(u)|` is smooth (analytic) inside every knot span, so each
span is approximated by a Legendre series: ``n_nodes`` Gauss-Legendre nodes per
piece give the interpolating polynomial of the speed exactly (the discrete
Legendre transform), and its antiderivative, again a Legendre series, gives
the arc length anywhere inside the piece:

.. math::

    s(u) = s_j + \\frac{h_j}{2} \\sum_k g_{jk} P_k(x), \\qquad
    x = \\frac{2 (u - a_j)}{h_j} - 1 \\in [-1, 1],

using :math:`\\int_{-1}^{x} P_k = (P_{k+1} - P_{k-1}) / (2k + 1)`. A piece is
accepted when the last Legendre coefficients of the speed are below
``rel_tol`` times the mean speed (the spectral tail bounds the interpolation
error), or when they are at the rounding noise of the speed samples (a bound
from the magnitudes behind the span's coefficients, ``Nurbs._poly_magnitude``,
and the rounding of the nodes: halving cannot remove noise, and without this
far-off coordinates or extreme weights refined to depth 40 everywhere);
otherwise it is halved (adaptive refinement, depth first in compiled code;
needed near zero-speed points and on strongly rational spans). A knot span
gets at most 2048 pieces, so time and memory are bounded for any curve. A
50-segment path builds in about 10 ms (docs/BENCHMARKS.md, "Geometry").

The inverse u(s) first locates the piece in the monotone table of piece
boundaries ``(s_j, u_j)``, starts from the linear interpolant between them,
and polishes with safeguarded Newton steps on the series (the derivative is
the speed series; bisection keeps the iterate in its bracket), so
``s_of_u(u_of_s(s)) == s`` to rounding.

Examples
--------
>>> import numpy as np
>>> from optimizer.geometry.examples import circle
>>> table = circle(10.0).arc_length
>>> round(table.length_mm / (2 * np.pi * 10.0), 12)
1.0
>>> round(float(table.s_of_u(table.u_of_s(5.0))), 12)
5.0
"""

from __future__ import annotations

import functools
import logging
import math
from typing import TYPE_CHECKING

import numpy as np
from numba import njit
from numpy.typing import ArrayLike

from optimizer.errors import ToolpathError
from optimizer.geometry._nurbs_kernels import _binomials, _eval_point_on

if TYPE_CHECKING:
    from optimizer.geometry.nurbs import Nurbs

__all__ = ["ArcLengthTable"]

logger = logging.getLogger(__name__)

_MAX_DEPTH = 40
#: Hard bound of the pieces of one knot span: bounded time and memory whatever the
#: curve (the shared sample programs need at most 26; a zero-speed point about 80).
_MAX_SPAN_PIECES = 2048


_K = np.arange(1, 64, dtype=float)
#: Legendre recurrence P_{k+1} = A_k x P_k - B_k P_{k-1}, as multiplications.
_REC_A = (2 * _K + 1) / (_K + 1)
_REC_B = _K / (_K + 1)


@njit(cache=True, nogil=True)
def _legendre_series(g: np.ndarray, x: float) -> float:  # pragma: no cover - compiled
    """sum_k g[k] P_k(x) by the three-term recurrence."""
    p_prev = 1.0
    total: float = g[0]
    p_cur = x
    total += g[1] * p_cur
    for k in range(1, g.shape[0] - 1):
        p_next = _REC_A[k - 1] * x * p_cur - _REC_B[k - 1] * p_prev
        total += g[k + 1] * p_next
        p_prev = p_cur
        p_cur = p_next
    return total


@njit(cache=True, nogil=True)
def _legendre_pair(g: np.ndarray, c: np.ndarray,
                   x: float) -> tuple[float, float]:  # pragma: no cover - compiled
    """(sum_k g[k] P_k(x), sum_k c[k] P_k(x)) in one recurrence (len(c) < len(g))."""
    p_prev = 1.0
    p_cur = x
    total_g = g[0] + g[1] * x
    total_c = c[0] + c[1] * x
    nc = c.shape[0]
    for k in range(1, g.shape[0] - 1):
        p_next = _REC_A[k - 1] * x * p_cur - _REC_B[k - 1] * p_prev
        total_g += g[k + 1] * p_next
        if k + 1 < nc:
            total_c += c[k + 1] * p_next
        p_prev = p_cur
        p_cur = p_next
    return total_g, total_c


@njit(cache=True, nogil=True)
def _bracket(brk: np.ndarray, v: float) -> int:  # pragma: no cover - compiled
    """Index j with brk[j] <= v < brk[j+1], clamped to [0, len(brk) - 2]."""
    m: int = brk.shape[0] - 2
    if v >= brk[m]:
        return m
    lo = 0
    hi = m + 1
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if v < brk[mid]:
            hi = mid
        else:
            lo = mid
    return lo


@njit(cache=True, nogil=True)
def _s_of_u(u_brk: np.ndarray, s_brk: np.ndarray, anti: np.ndarray, u: np.ndarray,
            out: np.ndarray) -> None:  # pragma: no cover - compiled
    u0 = u_brk[0]
    u1 = u_brk[u_brk.shape[0] - 1]
    for i in range(u.shape[0]):
        v = min(max(u[i], u0), u1)
        j = _bracket(u_brk, v)
        h = u_brk[j + 1] - u_brk[j]
        x = 2.0 * (v - u_brk[j]) / h - 1.0
        if v == u_brk[j]:
            out[i] = s_brk[j]
            continue
        val = s_brk[j] + 0.5 * h * _legendre_series(anti[j], x)
        # clamp rounding to the piece's own range: exact ends, monotone across pieces
        out[i] = min(max(val, s_brk[j]), s_brk[j + 1])


@njit(cache=True, nogil=True)
def _u_of_s(u_brk: np.ndarray, s_brk: np.ndarray, anti: np.ndarray, speed: np.ndarray,
            s: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover - compiled
    m = s_brk.shape[0] - 1
    total = s_brk[m]
    for i in range(s.shape[0]):
        v = min(max(s[i], 0.0), total)
        j = _bracket(s_brk, v)
        ds = s_brk[j + 1] - s_brk[j]
        h = u_brk[j + 1] - u_brk[j]
        if ds <= 0.0 or v >= total:
            out[i] = u_brk[j + 1]
            continue
        if v == s_brk[j]:
            out[i] = u_brk[j]
            continue
        target = 2.0 * (v - s_brk[j]) / h
        lo = -1.0
        hi = 1.0
        x = -1.0 + 2.0 * (v - s_brk[j]) / ds
        for _ in range(100):
            f, df = _legendre_pair(anti[j], speed[j], x)
            f -= target
            if f < 0.0:
                lo = x
            else:
                hi = x
            x_new = x - f / df if df > 0.0 else 0.5 * (lo + hi)
            if not (lo <= x_new <= hi):
                x_new = 0.5 * (lo + hi)
            if abs(x_new - x) <= 1e-15 or hi - lo <= 1e-15:
                x = x_new
                break
            x = x_new
        out[i] = u_brk[j] + 0.5 * (x + 1.0) * h


@njit(cache=True, nogil=True)
def _speed_noise(brk: np.ndarray, mag: np.ndarray, j: int, u: float, hom: np.ndarray,
                 out: np.ndarray) -> float:  # pragma: no cover - compiled
    """Bound of the rounding error of |C'(u)| as :func:`_eval_point_on` computes it.

    ``hom``/``out`` hold that evaluation (order 1) at ``u`` on piece ``j``;
    ``mag`` is ``Nurbs._poly_magnitude``. The homogeneous values carry errors
    of about ``gamma * M`` (``M``: the Horner sum of the magnitudes), and the
    quotient rule C' = (A' - w' C) / w passes them on.
    """
    p = mag.shape[1] - 1
    dim = mag.shape[2] - 1
    h = brk[j + 1] - brk[j]
    x = abs((u - brk[j]) / h)
    gamma = (p + 2) * 2.220446049250313e-16
    m0 = np.empty(dim + 1)
    m1 = np.empty(dim + 1)
    for c in range(dim + 1):
        v0 = mag[j, p, c]
        v1 = 0.0
        for i in range(p - 1, -1, -1):
            v1 = v1 * x + v0
            v0 = v0 * x + mag[j, i, c]
        m0[c] = gamma * v0
        m1[c] = gamma * v1 / h
    inv_w = 1.0 / abs(hom[0, dim])
    dw1 = abs(hom[1, dim])
    total = 0.0
    for c in range(dim):
        err0 = (m0[c] + abs(out[0, c]) * m0[dim]) * inv_w
        err1 = (m1[c] + abs(out[0, c]) * m1[dim] + dw1 * err0) * inv_w
        total += err1 * err1
    return math.sqrt(total)


@njit(cache=True, nogil=True)
def _refine(brk: np.ndarray, coef: np.ndarray, mag: np.ndarray, nodes: np.ndarray,
            transform: np.ndarray, rel_tol: float, max_depth: int, max_span_pieces: int,
            out_lo: np.ndarray, out_hi: np.ndarray, out_c: np.ndarray) -> int:
    """Adaptive Legendre pieces of the speed |C'| on every knot span (depth first).

    Writes sorted pieces into ``out_*`` and returns their count; -1 when the
    buffers are too small, ``-2 - j`` when knot span ``j`` needs more than
    ``max_span_pieces`` pieces. A piece is accepted when the largest of its
    last three Legendre coefficients is <= ``rel_tol`` * |c_0| or at the
    rounding noise of the speed samples (the bound of :func:`_speed_noise`
    plus the speed's slope times the rounding of the nodes: halving cannot
    remove noise), or contributes less than 1e-15 of the total length, or
    after ``max_depth`` halvings.
    """  # pragma: no cover - compiled
    m = nodes.shape[0]
    dim = coef.shape[2] - 1
    hom = np.empty((2, dim + 1))
    out = np.empty((2, dim))
    binom = _binomials(1)
    speed = np.empty(m)
    c = np.empty(m)
    n_spans = brk.shape[0] - 1
    total = 0.0
    for j in range(n_spans):
        mid = 0.5 * (brk[j] + brk[j + 1])
        half = 0.5 * (brk[j + 1] - brk[j])
        c0 = 0.0
        for i in range(m):
            _eval_point_on(brk, coef, j, mid + half * nodes[i], 1, hom, binom, out)
            sp = 0.0
            for d in range(dim):
                sp += out[1, d] * out[1, d]
            c0 += transform[0, i] * math.sqrt(sp)
        total += 2.0 * half * c0
    abs_tol = 1e-15 * total
    stack_lo = np.empty(max_depth + 2)
    stack_hi = np.empty(max_depth + 2)
    stack_depth = np.empty(max_depth + 2, dtype=np.int64)
    count = 0
    for j in range(n_spans):
        span_start = count
        stack_lo[0] = brk[j]
        stack_hi[0] = brk[j + 1]
        stack_depth[0] = 0
        top = 1
        while top > 0:
            top -= 1
            lo = stack_lo[top]
            hi = stack_hi[top]
            depth = stack_depth[top]
            mid = 0.5 * (lo + hi)
            half = 0.5 * (hi - lo)
            noise = 0.0
            for i in range(m):
                ui = mid + half * nodes[i]
                _eval_point_on(brk, coef, j, ui, 1, hom, binom, out)
                sp = 0.0
                for d in range(dim):
                    sp += out[1, d] * out[1, d]
                speed[i] = math.sqrt(sp)
                noise = max(noise, _speed_noise(brk, mag, j, ui, hom, out))
            # the nodes themselves are rounded to the spacing of floats near u
            slope = 0.0
            for i in range(m - 1):
                du = half * (nodes[i + 1] - nodes[i])
                slope = max(slope, abs(speed[i + 1] - speed[i]) / du)
            noise += slope * 2.220446049250313e-16 * max(abs(lo), abs(hi))
            for k in range(m):
                acc = 0.0
                for i in range(m):
                    acc += transform[k, i] * speed[i]
                c[k] = acc
            tail = max(abs(c[m - 1]), abs(c[m - 2]), abs(c[m - 3]))
            if (tail <= max(rel_tol * abs(c[0]), noise) or tail * 2.0 * half <= abs_tol
                    or depth >= max_depth):
                if count - span_start >= max_span_pieces:
                    return -2 - j
                if count >= out_lo.shape[0]:
                    return -1
                out_lo[count] = lo
                out_hi[count] = hi
                for k in range(m):
                    out_c[count, k] = c[k]
                count += 1
            else:
                stack_lo[top] = mid
                stack_hi[top] = hi
                stack_depth[top] = depth + 1
                stack_lo[top + 1] = lo
                stack_hi[top + 1] = mid
                stack_depth[top + 1] = depth + 1
                top += 2
    return count


@functools.lru_cache(maxsize=8)
def _gauss_legendre_transform(n_nodes: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre nodes x_i and the matrix T with c_k = sum_i T[k, i] f(x_i).

    ``T[k, i] = (2k + 1) / 2 * w_i * P_k(x_i)``: the Legendre coefficients of the
    polynomial of degree m - 1 interpolating f at the m nodes (exact because the
    m-point rule integrates degree 2m - 1 exactly).
    """
    nodes, qw = np.polynomial.legendre.leggauss(n_nodes)
    vander = np.polynomial.legendre.legvander(nodes, n_nodes - 1)  # (m, m): P_k(x_i)
    transform = (vander * qw[:, None]).T * ((2 * np.arange(n_nodes) + 1) / 2)[:, None]
    nodes, transform = np.ascontiguousarray(nodes), np.ascontiguousarray(transform)
    nodes.setflags(write=False)
    transform.setflags(write=False)
    return nodes, transform


class ArcLengthTable:
    """Arc length s(u) and inverse u(s) of one curve.

    Parameters
    ----------
    curve : Nurbs
        The curve (usually reached as ``curve.arc_length``, built lazily).
    rel_tol : float, default 1e-13
        Acceptance threshold of the Legendre tail relative to the mean speed
        of a piece. The resulting s(u) is accurate to about 1e-12 relative.
    n_nodes : int, default 16
        Gauss-Legendre nodes (and series length) per piece.

    Raises
    ------
    ToolpathError
        When a knot span needs more than 2048 pieces (a curve too degenerate
        to resolve in floating point).

    Attributes
    ----------
    length_mm : float
        Total arc length, mm.
    u_breaks : numpy.ndarray, shape (m + 1,)
        Piece boundaries in the parameter (refinement of the knot spans).
    s_breaks_mm : numpy.ndarray, shape (m + 1,)
        Arc length at ``u_breaks``, mm (non-decreasing, 0 .. length_mm).
    """

    def __init__(self, curve: Nurbs, *, rel_tol: float = 1e-13, n_nodes: int = 16) -> None:
        if not 4 <= n_nodes <= 48:
            raise ValueError(f"n_nodes must be in 4..48, got {n_nodes}")
        self._curve = curve
        nodes, transform = _gauss_legendre_transform(n_nodes)

        brk, coef = curve._poly
        n_spans = brk.size - 1
        limit = _MAX_SPAN_PIECES * n_spans  # the refinement never writes more
        capacity = min(32 * n_spans, limit)
        while True:
            lo = np.empty(capacity)
            hi = np.empty(capacity)
            coeffs = np.empty((capacity, n_nodes))
            count = _refine(brk, coef, curve._poly_magnitude, nodes, transform, rel_tol,
                            _MAX_DEPTH, _MAX_SPAN_PIECES, lo, hi, coeffs)
            if count >= 0 or (count == -1 and capacity == limit):
                break
            if count == -1:
                capacity = min(8 * capacity, limit)
                continue
            j = -2 - count
            raise ToolpathError(
                f"the arc length cannot be resolved: knot span {j} "
                f"[{brk[j]:.6g}, {brk[j + 1]:.6g}] needs more than {_MAX_SPAN_PIECES} pieces "
                "(the speed varies too sharply; are weights or coordinates extreme?)"
            )
        if count < 0:  # pragma: no cover - the per-span bound keeps count <= limit
            raise RuntimeError("arc-length buffer overflow")
        lo, hi, coeffs = lo[:count], hi[:count], coeffs[:count]

        # antiderivative series g with G(-1) = 0, one degree higher
        k = np.arange(n_nodes)
        anti = np.zeros((coeffs.shape[0], n_nodes + 1))
        anti[:, 0] += coeffs[:, 0]
        anti[:, 1] += coeffs[:, 0]
        scaled = coeffs[:, 1:] / (2 * k[1:] + 1)
        anti[:, 2:] += scaled
        anti[:, :-2] -= scaled

        piece_len = (hi - lo) * coeffs[:, 0]  # h/2 * integral over [-1, 1] = h * c0
        self.u_breaks = np.concatenate([lo, hi[-1:]])
        self.s_breaks_mm = np.concatenate([[0.0], np.cumsum(piece_len)])
        self.length_mm = float(self.s_breaks_mm[-1])
        self._anti = np.ascontiguousarray(anti)
        self._speed = np.ascontiguousarray(coeffs)
        for arr in (self.u_breaks, self.s_breaks_mm, self._anti, self._speed):
            arr.setflags(write=False)
        logger.debug("arc length table: %d pieces over %d spans, length %.6f mm",
                     count, brk.size - 1, self.length_mm)

    @property
    def n_pieces(self) -> int:
        """Number of polynomial pieces after adaptive refinement."""
        return int(self.u_breaks.size - 1)

    def s_of_u(self, u: ArrayLike) -> float | np.ndarray:
        """Arc length from the domain start to ``u``, mm.

        Parameters
        ----------
        u : float or array_like
            Parameters; clipped to the domain.

        Returns
        -------
        float or numpy.ndarray
            Same shape as ``u``.
        """
        u_arr = np.asarray(u, dtype=float)
        flat = np.ascontiguousarray(u_arr.reshape(-1))
        out = np.empty_like(flat)
        _s_of_u(self.u_breaks, self.s_breaks_mm, self._anti, flat, out)
        return float(out[0]) if u_arr.ndim == 0 else out.reshape(u_arr.shape)

    def u_of_s(self, s_mm: ArrayLike) -> float | np.ndarray:
        """Parameter at arc length ``s_mm`` (the inverse of :meth:`s_of_u`).

        Parameters
        ----------
        s_mm : float or array_like
            Arc lengths, mm; clipped to ``[0, length_mm]``.

        Returns
        -------
        float or numpy.ndarray
            Same shape as ``s_mm``.
        """
        s_arr = np.asarray(s_mm, dtype=float)
        flat = np.ascontiguousarray(s_arr.reshape(-1))
        out = np.empty_like(flat)
        _u_of_s(self.u_breaks, self.s_breaks_mm, self._anti, self._speed, flat, out)
        return float(out[0]) if s_arr.ndim == 0 else out.reshape(s_arr.shape)

    def ds_du(self, u: ArrayLike) -> np.ndarray:
        """Exact speed ds/du = |C'(u)|, mm per parameter unit (same shape as ``u``)."""
        return self._curve.speed(u)

    def __repr__(self) -> str:
        return f"ArcLengthTable(length_mm={self.length_mm:.6f}, n_pieces={self.n_pieces})"
