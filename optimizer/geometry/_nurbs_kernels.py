"""Compiled kernels of the NURBS evaluation (numba): span search, basis derivatives, Horner.

Private module: :class:`optimizer.geometry.nurbs.Nurbs`, :mod:`optimizer.geometry.arclength` and
:mod:`optimizer.geometry.projection` call these on the arrays a ``Nurbs`` holds, as
``scipy.interpolate`` keeps its compiled ``_bspl`` apart from ``BSpline``.

Two representations are used (Piegl & Tiller, *The NURBS Book*):

- the knot vector and homogeneous control points ``cw`` (n, D), ``D = d + 1``
  (coordinates times weight, then the weight), evaluated through the
  basis-function derivatives of algorithm A2.3 (:func:`_ders_basis`);
- the piecewise power basis: breakpoints ``brk`` (m + 1,) at the starts of the
  non-empty knot spans and coefficients ``coef`` (m, p + 1, D) of the
  homogeneous polynomial in the local variable ``x = (u - brk[j]) / h_j``,
  evaluated by Horner's scheme with derivatives and the Leibniz quotient rule
  (eq. 4.8) :math:`C^{(k)} = (A^{(k)} - \\sum_{i=1}^{k} \\binom{k}{i} w^{(i)} C^{(k-i)}) / w`.

numba's on-disk cache (``cache=True``) keys each compiled function on the file
that defines it; a kernel inlined into a caller of another module is not
recompiled when this file changes. After editing a kernel, touch
``nurbs.py``, ``arclength.py`` and ``projection.py`` too (or delete the
``__pycache__/*.nbi`` files).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def _find_span(knots: np.ndarray, u: float, first: int,
               last: int) -> int:  # pragma: no cover - compiled
    """Index k of the non-empty span with ``knots[k] <= u < knots[k+1]``.

    Clamped to ``[first, last]`` (the first and last non-empty spans of the
    domain), so parameters outside the domain use the end polynomials and
    ``u == knots[n]`` belongs to the last span.
    """
    if u >= knots[last]:
        return last
    if u < knots[first + 1]:
        return first
    lo = first
    hi = last
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if u < knots[mid]:
            hi = mid
        else:
            lo = mid
    return lo


@njit(cache=True, nogil=True)
def _ders_basis(span: int, u: float, p: int, nd: int, knots: np.ndarray, ndu: np.ndarray,
                left: np.ndarray, right: np.ndarray, a: np.ndarray,
                ders: np.ndarray) -> None:  # pragma: no cover - compiled
    """Non-zero basis functions and derivatives (Piegl & Tiller A2.3).

    Fills ``ders[k, j]`` = k-th derivative of ``N_{span-p+j, p}(u)`` for
    ``k <= nd`` (orders above ``p`` are zero).
    """
    ndu[0, 0] = 1.0
    for j in range(1, p + 1):
        left[j] = u - knots[span + 1 - j]
        right[j] = knots[span + j] - u
        saved = 0.0
        for r in range(j):
            ndu[j, r] = right[r + 1] + left[j - r]
            temp = ndu[r, j - 1] / ndu[j, r]
            ndu[r, j] = saved + right[r + 1] * temp
            saved = left[j - r] * temp
        ndu[j, j] = saved
    for j in range(p + 1):
        ders[0, j] = ndu[j, p]
    ndp = min(nd, p)
    for r in range(p + 1):
        s1 = 0
        s2 = 1
        a[0, 0] = 1.0
        for k in range(1, ndp + 1):
            d = 0.0
            rk = r - k
            pk = p - k
            if r >= k:
                a[s2, 0] = a[s1, 0] / ndu[pk + 1, rk]
                d = a[s2, 0] * ndu[rk, pk]
            j1 = 1 if rk >= -1 else -rk
            j2 = k - 1 if r - 1 <= pk else p - r
            for j in range(j1, j2 + 1):
                a[s2, j] = (a[s1, j] - a[s1, j - 1]) / ndu[pk + 1, rk + j]
                d += a[s2, j] * ndu[rk + j, pk]
            if r <= pk:
                a[s2, k] = -a[s1, k - 1] / ndu[pk + 1, r]
                d += a[s2, k] * ndu[r, pk]
            ders[k, r] = d
            s1, s2 = s2, s1
    fac = float(p)  # p! / (p - k)!: an int64 overflows from p = 21 on
    for k in range(1, ndp + 1):
        for j in range(p + 1):
            ders[k, j] *= fac
        fac *= p - k
    for k in range(ndp + 1, nd + 1):
        for j in range(p + 1):
            ders[k, j] = 0.0


@njit(cache=True, nogil=True)
def _make_scratch(p: int, nd: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                            np.ndarray]:  # pragma: no cover - compiled
    ndu = np.empty((p + 1, p + 1))
    left = np.empty(p + 1)
    right = np.empty(p + 1)
    a = np.empty((2, p + 1))
    ders = np.empty((nd + 1, p + 1))
    return ndu, left, right, a, ders


@njit(cache=True, nogil=True)
def _binomials(n: int) -> np.ndarray:  # pragma: no cover - compiled
    b = np.zeros((n + 1, n + 1))
    for k in range(n + 1):
        b[k, 0] = 1.0
        for i in range(1, k + 1):
            b[k, i] = b[k - 1, i - 1] + (b[k - 1, i] if i < k else 0.0)
    return b


@njit(cache=True, nogil=True)
def _find_piece(brk: np.ndarray, u: float) -> int:  # pragma: no cover - compiled
    """Index j of the polynomial piece with ``brk[j] <= u < brk[j+1]`` (clamped)."""
    m: int = brk.shape[0] - 2
    if u >= brk[m]:
        return m
    if u < brk[1]:
        return 0
    lo = 0
    hi = m
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if u < brk[mid]:
            hi = mid
        else:
            lo = mid
    return lo


@njit(cache=True, nogil=True)
def _eval_point(brk: np.ndarray, coef: np.ndarray, u: float, nd: int, hom: np.ndarray,
                binom: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover - compiled
    """Derivatives 0..nd of the rational curve at one parameter (into ``out``).

    ``coef`` (m, p+1, D) holds, per non-empty knot span ``[brk[j], brk[j+1]]``,
    the homogeneous polynomial in the local variable ``x = (u - brk[j]) / h``;
    Horner's scheme with derivatives gives A^(k), w^(k) in ``hom`` (nd+1, D),
    the Leibniz quotient rule the Euclidean derivatives in ``out`` (nd+1, d).
    """
    _eval_point_on(brk, coef, _find_piece(brk, u), u, nd, hom, binom, out)


@njit(cache=True, nogil=True)
def _eval_point_on(brk: np.ndarray, coef: np.ndarray, j: int, u: float, nd: int,
                   hom: np.ndarray, binom: np.ndarray,
                   out: np.ndarray) -> None:  # pragma: no cover - compiled
    """As :func:`_eval_point` with the polynomial piece ``j`` given (one-sided at knots)."""
    h = brk[j + 1] - brk[j]
    x = (u - brk[j]) / h
    p = coef.shape[1] - 1
    dim_h = coef.shape[2]
    dim = dim_h - 1
    if nd <= 3:
        # scalar Horner recurrences (see _eval_many_order3), then the quotient rule
        for c in range(dim_h):
            v0 = coef[j, p, c]
            v1 = 0.0
            v2 = 0.0
            v3 = 0.0
            for i in range(p - 1, -1, -1):
                v3 = v3 * x + v2
                v2 = v2 * x + v1
                v1 = v1 * x + v0
                v0 = v0 * x + coef[j, i, c]
            hom[0, c] = v0
            if nd >= 1:
                hom[1, c] = v1 / h
            if nd >= 2:
                hom[2, c] = 2.0 * v2 / (h * h)
            if nd >= 3:
                hom[3, c] = 6.0 * v3 / (h * h * h)
        inv_w = 1.0 / hom[0, dim]
        for c in range(dim):
            c0 = hom[0, c] * inv_w
            out[0, c] = c0
            if nd >= 1:
                c1 = (hom[1, c] - hom[1, dim] * c0) * inv_w
                out[1, c] = c1
                if nd >= 2:
                    c2 = (hom[2, c] - 2.0 * hom[1, dim] * c1 - hom[2, dim] * c0) * inv_w
                    out[2, c] = c2
                    if nd >= 3:
                        out[3, c] = (hom[3, c] - 3.0 * hom[1, dim] * c2
                                     - 3.0 * hom[2, dim] * c1 - hom[3, dim] * c0) * inv_w
        return
    for c in range(dim_h):
        for k in range(nd + 1):
            hom[k, c] = 0.0
        hom[0, c] = coef[j, p, c]
        for i in range(p - 1, -1, -1):
            for k in range(min(nd, p - i), 0, -1):
                hom[k, c] = hom[k, c] * x + hom[k - 1, c]
            hom[0, c] = hom[0, c] * x + coef[j, i, c]
    scale = 1.0
    for k in range(1, nd + 1):
        scale *= k / h
        for c in range(dim_h):
            hom[k, c] *= scale
    w0 = hom[0, dim]
    for k in range(nd + 1):
        for c in range(dim):
            v = hom[k, c]
            for i in range(1, k + 1):
                v -= binom[k, i] * hom[i, dim] * out[k - i, c]
            out[k, c] = v / w0


@njit(cache=True, nogil=True)
def _eval_many(brk: np.ndarray, coef: np.ndarray, u: np.ndarray, nd: int,
               result: np.ndarray) -> None:  # pragma: no cover - compiled
    """Rational derivatives 0..nd at every ``u[i]`` into ``result`` (nd+1, N, d)."""
    dim = coef.shape[2] - 1
    hom = np.empty((nd + 1, dim + 1))
    out = np.empty((nd + 1, dim))
    binom = _binomials(nd)
    for i in range(u.shape[0]):
        _eval_point(brk, coef, u[i], nd, hom, binom, out)
        for k in range(nd + 1):
            for c in range(dim):
                result[k, i, c] = out[k, c]


@njit(cache=True, nogil=True)
def _eval_many_order3(brk: np.ndarray, coef: np.ndarray, u: np.ndarray, nd: int,
                      result: np.ndarray) -> None:  # pragma: no cover - compiled
    """Fast path of :func:`_eval_many` for ``nd <= 3``: Horner in scalar registers.

    For p(x) = sum_k a_k x^k the recurrences v3 = v3 x + v2, v2 = v2 x + v1,
    v1 = v1 x + v0, v0 = v0 x + a_k give p, p', p''/2 and p'''/6; the chain
    rule with x = (u - brk[j]) / h and the quotient rule up to order 3 follow.
    """
    p = coef.shape[1] - 1
    dim_h = coef.shape[2]
    dim = dim_h - 1
    a0 = np.empty(dim_h)
    a1 = np.empty(dim_h)
    a2 = np.empty(dim_h)
    a3 = np.empty(dim_h)
    for i in range(u.shape[0]):
        ui = u[i]
        j = _find_piece(brk, ui)
        h = brk[j + 1] - brk[j]
        x = (ui - brk[j]) / h
        for c in range(dim_h):
            v0 = coef[j, p, c]
            v1 = 0.0
            v2 = 0.0
            v3 = 0.0
            for k in range(p - 1, -1, -1):
                if nd >= 3:
                    v3 = v3 * x + v2
                v2 = v2 * x + v1
                v1 = v1 * x + v0
                v0 = v0 * x + coef[j, k, c]
            a0[c] = v0
            a1[c] = v1 / h
            a2[c] = 2.0 * v2 / (h * h)
            a3[c] = 6.0 * v3 / (h * h * h)
        inv_w = 1.0 / a0[dim]
        w1 = a1[dim]
        w2 = a2[dim]
        w3 = a3[dim]
        for c in range(dim):
            c0 = a0[c] * inv_w
            result[0, i, c] = c0
            if nd >= 1:
                c1 = (a1[c] - w1 * c0) * inv_w
                result[1, i, c] = c1
                if nd >= 2:
                    c2 = (a2[c] - 2.0 * w1 * c1 - w2 * c0) * inv_w
                    result[2, i, c] = c2
                    if nd >= 3:
                        result[3, i, c] = (a3[c] - 3.0 * w1 * c2 - 3.0 * w2 * c1
                                           - w3 * c0) * inv_w


@njit(cache=True, nogil=True)
def _eval_homogeneous_many(knots: np.ndarray, cw: np.ndarray, p: int, first: int, last: int,
                           u: np.ndarray, nd: int, result: np.ndarray,
                           absolute: bool = False) -> None:  # pragma: no cover - compiled
    """Homogeneous derivatives A^(k), w^(k) (k <= nd) at every ``u[i]`` into (nd+1, N, D).

    With ``absolute`` the sums of ``|N_j^(k)| |cw_j|`` instead: the magnitude of
    the terms summed, which scales the rounding error of the derivatives.
    """
    ndu, left, right, a, bders = _make_scratch(p, nd)
    dim_h = cw.shape[1]
    for i in range(u.shape[0]):
        span = _find_span(knots, u[i], first, last)
        _ders_basis(span, u[i], p, nd, knots, ndu, left, right, a, bders)
        base = span - p
        for k in range(nd + 1):
            for c in range(dim_h):
                s = 0.0
                for j in range(p + 1):
                    if absolute:
                        s += abs(bders[k, j]) * abs(cw[base + j, c])
                    else:
                        s += bders[k, j] * cw[base + j, c]
                result[k, i, c] = s
