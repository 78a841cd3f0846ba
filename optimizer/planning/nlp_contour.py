"""The symbolic contour-error estimate of the feedrate OCP (:mod:`optimizer.planning.ocp`).

:func:`contour_estimate_sx` is :func:`optimizer.planning.contour.contour_error_estimate`
written with CasADi expressions: the second-order estimate of the contour error from
the two axes' following errors and the path's unit tangent, unit normal and signed
curvature at the reference point (C. Zhu et al., 2013). The OCP bounds it at the
stage samples, ``|eps| <= tolerance - margin``; the pipeline's acceptance check
predicts the error again on the true curve.
"""

from __future__ import annotations

from typing import Any

import casadi as ca

__all__ = ["contour_estimate_sx"]


def contour_estimate_sx(e: Any, tangent: Any, normal: Any, kappa: Any) -> Any:
    """Symbolic :func:`optimizer.planning.contour.contour_error_estimate` (same formula).

    Parameters
    ----------
    e, tangent, normal : casadi expressions, shape (2, 1) or (N, 2) columns
        ``(e_x, e_y)``, unit tangent and unit normal; given as pairs of columns
        ``(x, y)`` of equal length.
    kappa : casadi expression
        Signed curvature, 1/mm.

    Returns
    -------
    casadi expression
        ``-(2 e_n + kappa (e_t^2 + e_n^2)) / (1 + sqrt((1 + kappa e_n)^2 + (kappa e_t)^2))``, mm.
    """
    ex, ey = e
    tx, ty = tangent
    nx, ny = normal
    e_t = ex * tx + ey * ty
    e_n = ex * nx + ey * ny
    root = ca.sqrt((1.0 + kappa * e_n) ** 2 + (kappa * e_t) ** 2)
    return -(2.0 * e_n + kappa * (e_t**2 + e_n**2)) / (1.0 + root)
