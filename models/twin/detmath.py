r"""Elementary functions that give the same bits on every IEEE-754 machine.

The twin's stick/slip switch and the encoder's rounding are discontinuous: a
last-bit difference of one input can flip a branch and change the rest of a
run by a quantization step. ``math.sin``/``math.exp``/``**`` call the
platform's libm, whose last bit differs between builds and CPUs (glibc picks
FMA variants of ``exp``, ``sin``, ``pow`` at run time on x86-64 CPUs that
have FMA; arm64 has its own implementations). The functions here use only
``+ - * /``, comparisons, :func:`math.floor` and :func:`math.ldexp`, which
IEEE-754 defines exactly (correctly rounded or exact), evaluated in a fixed
order: numba compiles them without ``fastmath``, so LLVM neither
reassociates nor fuses a multiply and an add, and the result is the same bit
for bit on x86-64 and arm64, compiled or run as plain Python
(``NUMBA_DISABLE_JIT=1``).

Accuracy (against libm): a few ulp on the ranges the twin uses, which is
far below every physical tolerance of the model.

* :func:`det_exp`: ``x = k ln2 + r`` (Cody-Waite, two-part ln2), Taylor
  series of degree 13 on ``|r| <= ln2/2`` (truncation < 2e-16), then
  ``ldexp(., k)``.
* :func:`det_log`: ``x = m 2^e`` with ``m`` in ``[sqrt(1/2), sqrt(2))``,
  ``log m = 2 atanh(s)``, ``s = (m-1)/(m+1)``, ``|s| < 0.172``, 12 odd terms.
* :func:`det_sin`: ``x = k pi/2 + r`` (three-part pi/2, exact products for
  ``|k| < 2^20``), Taylor series of sin and cos of degree 17 / 16 on
  ``|r| <= pi/4``, quadrant by ``k mod 4``.
* :func:`fill_standard_normal`: Box-Muller on uniforms from
  ``Generator.random`` (53 random bits times 2^-53, exact on every
  platform), with the functions above.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["det_exp", "det_log", "det_pow", "det_sin", "fill_standard_normal"]

_LN2_HI = 6.93147180369123816490e-01  # ln 2, upper 32 bits (k * _LN2_HI exact for |k| < 2^20)
_LN2_LO = 1.90821492927058770002e-10
_INV_LN2 = 1.44269504088896338700e00
_PIO2_1 = 1.57079632673412561417e00  # pi/2 in three parts (fdlibm's split)
_PIO2_2 = 6.07710050650619224932e-11
_PIO2_3 = 2.02226624879595063154e-21
_TWO_OVER_PI = 6.36619772367581382433e-01
_SQRT_HALF = 0.7071067811865476


@njit(cache=True, nogil=True)
def det_exp(x: float) -> float:  # pragma: no cover - compiled
    """``e**x`` from IEEE-exact operations; 0 below -745, inf above 709.8."""
    if x < -745.0:
        return 0.0
    if x > 709.78:
        return math.inf
    k = math.floor(x * _INV_LN2 + 0.5)
    r = (x - k * _LN2_HI) - k * _LN2_LO
    # Horner, Taylor coefficients 1/n! for n = 13..0
    p = 1.0 / 6227020800.0
    p = p * r + 1.0 / 479001600.0
    p = p * r + 1.0 / 39916800.0
    p = p * r + 1.0 / 3628800.0
    p = p * r + 1.0 / 362880.0
    p = p * r + 1.0 / 40320.0
    p = p * r + 1.0 / 5040.0
    p = p * r + 1.0 / 720.0
    p = p * r + 1.0 / 120.0
    p = p * r + 1.0 / 24.0
    p = p * r + 1.0 / 6.0
    p = p * r + 0.5
    p = p * r + 1.0
    p = p * r + 1.0
    return math.ldexp(p, int(k))


@njit(cache=True, nogil=True)
def det_log(x: float) -> float:  # pragma: no cover - compiled
    """Natural logarithm of ``x > 0`` from IEEE-exact operations (-inf at 0, nan below)."""
    if x < 0.0 or x != x:
        return math.nan
    if x == 0.0:
        return -math.inf
    if x == math.inf:
        return math.inf
    m, e = math.frexp(x)  # x = m 2^e, m in [0.5, 1): exact
    if m < _SQRT_HALF:
        m = m * 2.0
        e -= 1
    s = (m - 1.0) / (m + 1.0)
    s2 = s * s
    p = 1.0 / 23.0
    p = p * s2 + 1.0 / 21.0
    p = p * s2 + 1.0 / 19.0
    p = p * s2 + 1.0 / 17.0
    p = p * s2 + 1.0 / 15.0
    p = p * s2 + 1.0 / 13.0
    p = p * s2 + 1.0 / 11.0
    p = p * s2 + 1.0 / 9.0
    p = p * s2 + 1.0 / 7.0
    p = p * s2 + 1.0 / 5.0
    p = p * s2 + 1.0 / 3.0
    p = p * s2 + 1.0
    fe = float(e)
    return (fe * _LN2_HI + 2.0 * s * p) + fe * _LN2_LO


@njit(cache=True, nogil=True)
def det_pow(x: float, y: float) -> float:  # pragma: no cover - compiled
    """``x**y`` for ``x >= 0`` as ``exp(y log x)`` (relative error ~1e-15 for |y log x| < 40)."""
    if x == 0.0:
        return 0.0 if y > 0.0 else (1.0 if y == 0.0 else math.inf)
    return det_exp(y * det_log(x))


@njit(cache=True, nogil=True)
def det_sin(x: float) -> float:  # pragma: no cover - compiled
    """``sin(x)`` from IEEE-exact operations, for ``|x| < 1.6e6`` (the twin's ``|x| < 1e4``)."""
    k = math.floor(x * _TWO_OVER_PI + 0.5)
    r = ((x - k * _PIO2_1) - k * _PIO2_2) - k * _PIO2_3
    r2 = r * r
    q = int(k) & 3
    if q == 0 or q == 2:
        # sin r: Taylor, odd terms up to r^17
        p = 1.0 / 355687428096000.0
        p = -p * r2 + 1.0 / 1307674368000.0
        p = -p * r2 + 1.0 / 6227020800.0
        p = -p * r2 + 1.0 / 39916800.0
        p = -p * r2 + 1.0 / 362880.0
        p = -p * r2 + 1.0 / 5040.0
        p = -p * r2 + 1.0 / 120.0
        p = -p * r2 + 1.0 / 6.0
        val = r - r * r2 * p
    else:
        # cos r: Taylor, even terms up to r^16
        p = 1.0 / 20922789888000.0
        p = -p * r2 + 1.0 / 87178291200.0
        p = -p * r2 + 1.0 / 479001600.0
        p = -p * r2 + 1.0 / 3628800.0
        p = -p * r2 + 1.0 / 40320.0
        p = -p * r2 + 1.0 / 720.0
        p = -p * r2 + 1.0 / 24.0
        p = -p * r2 + 0.5
        val = 1.0 - r2 * p
    return val if q < 2 else -val


@njit(cache=True, nogil=True)
def _box_muller(u: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover - compiled
    n = out.shape[0]
    half_pi = 0.5 * math.pi
    for i in range(0, n, 2):
        u1 = 1.0 - u[i]  # in (0, 1]: log is finite
        radius = math.sqrt(-2.0 * det_log(u1))
        angle = 2.0 * math.pi * u[i + 1]
        out[i] = radius * det_sin(angle + half_pi)
        if i + 1 < n:
            out[i + 1] = radius * det_sin(angle)


def fill_standard_normal(rng: np.random.Generator, size: int) -> np.ndarray:
    """``size`` standard normal draws, the same bits on every platform.

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of uniforms (``rng.random``: the PCG64 bit stream times 2^-53).
    size : int
        Number of draws.

    Returns
    -------
    ndarray, shape (size,)
    """
    n_even = size + (size & 1)
    u = rng.random(n_even)
    out = np.empty(size)
    if size:
        _box_muller(u, out)
    return out
