r"""Contour error: the closed-form second-order estimate and the exact value.

The contour error is the distance from the actual tool point ``p`` to the
reference curve. The optimizer needs it at every 250 us sample for every
candidate profile, so it uses a closed-form estimate from the axis following
errors and the local geometry at the *reference* point (Zhu et al., 2013, the
estimate the paper combines with its NARX predictions). The exact value, from
the projection of ``p`` onto the NURBS, is the ground truth the estimate is
checked against (:func:`actual_errors`).

Derivation of the estimate
--------------------------
Let ``r = C(u)`` be the reference point, ``t`` and ``n`` the unit tangent and
unit normal there (``n`` is ``t`` rotated by +90 deg) and ``kappa`` the signed
curvature (``kappa > 0``: the path turns towards ``n``). The following error
is ``e = r - p``; write its tangential and normal components
``e_t = e . t`` and ``e_n = e . n``.

Near ``r`` the curve agrees to second order with its osculating circle:
centre ``c = r + n / kappa``, radius ``1 / |kappa|``. The second-order
contour error is the signed distance from ``p`` to that circle. With
``p - c = -e - n / kappa``,

.. math::

    |\kappa|\,|p - c| = \sqrt{(1 + \kappa e_n)^2 + (\kappa e_t)^2},

and the signed distance (positive on the ``n`` side of the curve, the sign
of :meth:`optimizer.geometry.nurbs.Nurbs.project`) is

.. math::

    \varepsilon = \frac{1 - \sqrt{(1 + \kappa e_n)^2 + (\kappa e_t)^2}}{\kappa}.

This is eq. 2 of the paper with the square on ``(1 + kappa e_n)`` that the
printed version lost. For ``kappa -> 0`` it is a 0/0 form and loses all
digits to cancellation; multiplying by ``1 + sqrt(...)`` (rationalizing)
gives the form evaluated here,

.. math::

    \varepsilon = -\frac{2 e_n + \kappa (e_t^2 + e_n^2)}
                       {1 + \sqrt{(1 + \kappa e_n)^2 + (\kappa e_t)^2}},

exact for every ``kappa`` (including 0, where it is ``-e_n``, the distance to
the tangent line) and free of cancellation: the denominator is >= 1.

At a zero-speed cusp (infinite curvature) the osculating circle is the point
    ``r`` itself and the estimate is ``-sign(kappa) |e|``, the limit of the formula.

Accuracy: the estimate replaces the curve by its osculating circle, so its
error grows with ``|e|^3`` times the curvature derivative, and it assumes the
nearest curve point is near ``r`` (it is not near a self-intersection or a
second pass of the path closer than ``|e|``).
:mod:`bench.bench_contour_estimate` prints the figures on the shared paths.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from optimizer.geometry.path import Path
from optimizer.planning.profile import Setpoints, TimedProfile, axis_setpoints

__all__ = [
    "ActualErrors",
    "ContourErrors",
    "ErrorModel",
    "PredictedErrors",
    "actual_errors",
    "contour_error_estimate",
    "estimate_along",
    "predict_errors",
    "predict_axis_errors",
]

logger = logging.getLogger(__name__)


def contour_error_estimate(
    e_mm: np.ndarray, tangent: np.ndarray, normal: np.ndarray, curvature_1_mm: np.ndarray
) -> np.ndarray:
    """Signed second-order contour-error estimate (Zhu et al. 2013), rationalized.

    Parameters
    ----------
    e_mm : ndarray, shape (N, 2)
        Following-error vectors ``e = r - p`` (reference minus actual), mm.
    tangent, normal : ndarray, shape (N, 2)
        Unit tangent and unit normal (tangent rotated +90 deg) at the reference points.
    curvature_1_mm : ndarray, shape (N,)
        Signed curvature at the reference points, 1/mm.

    Returns
    -------
    ndarray, shape (N,)
        Signed distance from the actual point to the osculating circle at the
        reference point, mm, positive on the normal side (see the module docstring).

    Examples
    --------
    On a circle of radius 10 mm the estimate is exact, whatever the error:

    >>> import numpy as np
    >>> phi = 0.3
    >>> r = 10 * np.array([[np.cos(phi), np.sin(phi)]])
    >>> t = np.array([[-np.sin(phi), np.cos(phi)]]); n = -r / 10
    >>> p = 9.0 * np.array([[np.cos(0.5), np.sin(0.5)]])  # 1 mm inside
    >>> round(float(contour_error_estimate(r - p, t, n, np.array([0.1]))[0]), 12)
    1.0
    """
    e = np.asarray(e_mm, dtype=float)
    k = np.asarray(curvature_1_mm, dtype=float)
    e_t = np.einsum("ij,ij->i", e, np.asarray(tangent, dtype=float))
    e_n = np.einsum("ij,ij->i", e, np.asarray(normal, dtype=float))
    finite = np.isfinite(k)
    kf = np.where(finite, k, 0.0)
    root = np.sqrt((1.0 + kf * e_n) ** 2 + (kf * e_t) ** 2)
    eps: np.ndarray = -(2.0 * e_n + kf * (e_t**2 + e_n**2)) / (1.0 + root)
    if not np.all(finite):
        # A zero-speed cusp (kappa = +-inf): the osculating circle shrinks to the
        # point r, the limit of the formula is -sign(kappa) |e|.
        dist = np.hypot(e_t, e_n)
        sign = np.where(np.isnan(k), -np.sign(e_n), -np.sign(k))
        eps = np.where(finite, eps, sign * dist)
    return eps


def estimate_along(curve: Path, u: np.ndarray, e_mm: np.ndarray) -> np.ndarray:
    """:func:`contour_error_estimate` with the geometry of ``curve`` at parameters ``u``.

    Parameters
    ----------
    curve : optimizer.geometry.path.Path
        2-D reference curve.
    u : ndarray, shape (N,)
        Curve parameters of the reference points.
    e_mm : ndarray, shape (N, 2)
        Following errors ``reference - actual``, mm.
    """
    u = np.asarray(u, dtype=float)
    if hasattr(curve, "geometry"):  # one evaluation for the frame and the curvature
        g = curve.geometry(u)
        return contour_error_estimate(e_mm, g.tangent, g.normal, g.curvature_1_mm)
    return contour_error_estimate(e_mm, curve.tangent(u), curve.normal(u), curve.curvature(u))


@dataclass(frozen=True, eq=False)
class ContourErrors:
    """Per-sample following and contour errors of one segment.

    Parameters
    ----------
    ex_mm, ey_mm : ndarray, shape (N,)
        Axis following errors ``reference - actual``, mm.
    contour_mm : ndarray, shape (N,)
        Signed contour error, mm, positive on the normal side of the path.
    """

    ex_mm: np.ndarray
    ey_mm: np.ndarray
    contour_mm: np.ndarray

    def __post_init__(self) -> None:
        for name in ("ex_mm", "ey_mm", "contour_mm"):
            arr = np.array(getattr(self, name), dtype=float)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        if not self.ex_mm.shape == self.ey_mm.shape == self.contour_mm.shape:
            raise ValueError("ex_mm, ey_mm and contour_mm must have the same shape")

    @property
    def max_contour_error_mm(self) -> float:
        """``max |contour_mm|``, mm (0 for an empty series)."""
        return float(np.abs(self.contour_mm).max()) if self.contour_mm.size else 0.0

    @property
    def argmax_sample(self) -> int:
        """Sample index of the largest |contour error|."""
        return int(np.argmax(np.abs(self.contour_mm))) if self.contour_mm.size else 0

    def to_dict(self) -> dict[str, Any]:
        return {
            "max_contour_error_mm": self.max_contour_error_mm,
            "ex_mm": self.ex_mm.tolist(),
            "ey_mm": self.ey_mm.tolist(),
            "contour_mm": self.contour_mm.tolist(),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Any:
        return cls(data["ex_mm"], data["ey_mm"], data["contour_mm"])


class PredictedErrors(ContourErrors):
    """Errors predicted by a NARX model; contour error from the closed-form estimate."""


class ActualErrors(ContourErrors):
    """Measured (or twin) errors; contour error exact, by projection onto the curve."""


class _FreeRun(Protocol):
    def simulate(self, u: np.ndarray, y0: np.ndarray | None = None) -> np.ndarray: ...


class ErrorModel(Protocol):
    """What :func:`predict_errors` needs of a model (``models.narx.MachineModel``)."""

    @property
    def x(self) -> _FreeRun: ...

    @property
    def y(self) -> _FreeRun: ...


def predict_axis_errors(model: ErrorModel, velocity_mm_s: np.ndarray) -> np.ndarray:
    """Free-run both axis models on velocity demands, shape (N, 2) -> errors (N, 2), mm."""
    v = np.asarray(velocity_mm_s, dtype=float)
    ex = np.asarray(model.x.simulate(np.ascontiguousarray(v[:, 0])), dtype=float).reshape(-1)
    ey = np.asarray(model.y.simulate(np.ascontiguousarray(v[:, 1])), dtype=float).reshape(-1)
    return np.column_stack([ex, ey])


def predict_errors(curve: Path, profile: TimedProfile, model: ErrorModel) -> PredictedErrors:
    """Predicted following errors and contour error of ``profile`` on ``curve``.

    The axis setpoints of the profile give the velocity demands (backward
    differences, ``v[0] = 0``: the same definition as
    ``models.traces.velocity_demand``); each axis model runs free (parallel
    mode, its own predictions fed back) from rest; the contour error is
    :func:`contour_error_estimate` at the reference points.

    Parameters
    ----------
    curve : optimizer.geometry.path.Path
    profile : TimedProfile
        ``s(t)`` along ``curve``.
    model : models.narx.MachineModel
        ``model.x.simulate(u)`` / ``model.y.simulate(u)``: velocity demand
        in mm/s -> following error in mm.
    """
    sp = axis_setpoints(curve, profile)
    e = predict_axis_errors(model, sp.velocity_mm_s)
    contour = estimate_along(curve, sp.u, e)
    return PredictedErrors(e[:, 0], e[:, 1], contour)


#: The exact contour error is the distance to the curve within ``BRANCH_REACH * |e| +
#: BRANCH_REACH_MM`` of arc length around the reference point (its branch).
BRANCH_REACH = 3.0
BRANCH_REACH_MM = 1.0
#: ... extended back to the reference of this long ago, s (50x the default twin's lag).
BRANCH_LAG_S = 0.05


def actual_errors(
    curve: Path, profile: TimedProfile, x_mm: np.ndarray, y_mm: np.ndarray, *,
    setpoints: Setpoints | None = None,
) -> ActualErrors:
    """Exact errors of a recorded (or simulated) run of ``profile``.

    Parameters
    ----------
    curve : optimizer.geometry.path.Path
    profile : TimedProfile
        The commanded profile (gives the reference points).
    x_mm, y_mm : ndarray, shape (N,)
        Actual axis positions at the command samples, mm.
    setpoints : Setpoints, optional
        ``axis_setpoints(curve, profile)`` when the caller has it already.

    Returns
    -------
    ActualErrors
        Following errors ``reference - actual`` and the exact signed contour
        error: the distance from the actual point to the curve within
        ``BRANCH_REACH * |e| + BRANCH_REACH_MM`` of arc length around the
        reference point, and back to the reference of ``BRANCH_LAG_S`` before
        (Newton from the reference parameter, certified within that part),
        positive on the normal side.
    """
    sp = axis_setpoints(curve, profile) if setpoints is None else setpoints
    actual = np.column_stack([np.asarray(x_mm, dtype=float), np.asarray(y_mm, dtype=float)])
    if actual.shape != sp.position_mm.shape:
        raise ValueError(
            f"x_mm/y_mm have {actual.shape[0]} samples, the profile has {sp.position_mm.shape[0]}"
        )
    e = sp.position_mm - actual
    # The reference's own branch: where the path crosses itself a
    # point 0.3 mm off one branch can be nearer the other, and the distance to the
    # whole curve would hide its error there. The foot of a point that lags by |e|
    # lies within about |e| of arc length of the reference.
    L = float(curve.length)
    reach = BRANCH_REACH * np.hypot(e[:, 0], e[:, 1]) + BRANCH_REACH_MM
    s_ref = profile.s_mm
    # ... and back to where the reference was BRANCH_LAG_S ago: along a hairpin the tool
    # lags further along the path than |e|
    k_lag = max(1, int(round(BRANCH_LAG_S / profile.sample_period_s)))
    s_past = s_ref[np.maximum(np.arange(s_ref.size) - k_lag, 0)]
    lo = curve.arc_length.u_of_s(np.clip(np.minimum(s_ref - reach, s_past), 0.0, L))
    hi = curve.arc_length.u_of_s(np.clip(s_ref + reach, 0.0, L))
    proj = curve.project(actual, u_ref=sp.u, within_u=(lo, hi))
    return ActualErrors(e[:, 0], e[:, 1], np.asarray(proj.distance, dtype=float))
