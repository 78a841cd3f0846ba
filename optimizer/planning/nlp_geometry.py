"""Polynomial pieces of the OCP's stage geometry: their degree and Horner's scheme.

The OCP (:mod:`optimizer.planning.ocp`, :func:`~optimizer.planning.ocp.stage_geometry`)
gives each stage ``Q`` quintic Hermite pieces of the curve in arc length: position, unit
tangent and ``kappa n`` (the first and second arc-length derivatives) exact at the
breakpoints, C2 across them. The axis jerk it bounds is ``q3 v^3 + 3 q2 v a + q1 j``
(``qk`` the k-th arc-length derivative), so the pieces must carry the curve's third
derivative too, which a quintic Hermite interpolant does and a least-squares position fit
does not. Inside the stage function the pieces are evaluated with their first two
derivatives by :func:`horner_derivatives`, the same code for floats and CasADi
expressions.
"""

from __future__ import annotations

__all__ = ["DEGREE", "horner_derivatives"]

#: Degree of the geometry pieces (quintics: C2 Hermite data at both ends).
DEGREE = 5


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
