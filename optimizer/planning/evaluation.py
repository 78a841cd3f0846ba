"""One pass over a profile: axis limits and predicted errors of every sample.

The first pass of the optimizer (:func:`optimizer.planning.pipeline.first_pass`) checks
a profile tens of times per segment. :func:`check_profile` gives the same
numbers as :func:`optimizer.planning.pipeline.check_limits` followed by
:func:`optimizer.planning.contour.predict_errors` (the reference implementations, kept
for everything else: the limit ratios and following errors bit for bit, the
contour error to 1e-15 mm), for half the cost: one curve evaluation gives the
setpoints and the frame of the contour estimate (the two calls evaluate the
curve twice, the second time up to the third derivative), and compiled loops
take the finite differences with the limit ratios, and the contour estimate
(about 310 against 740 ns per sample).

Every check covers the whole profile: the feed-cap changes of a first-pass
iteration are spread over half the path or more, and every change delays the rest
of the profile by a fraction of a sample; the sampled jerk depends on where the
samples fall (the moving average turns each acceleration step of the feed table
into a one-sample spike), so values carried over from the last profile would be off
by a few percent of the limit, and the limits must be checked everywhere anyway.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from optimizer.geometry.path import Path
from optimizer.planning.constraints import ContourBound
from optimizer.planning.contour import (
    ErrorModel,
    PredictedErrors,
    contour_error_estimate,
    predict_axis_errors,
)
from optimizer.planning.limits import MachineLimits
from optimizer.planning.profile import TimedProfile

__all__ = ["Check", "check_profile", "limit_ratios"]


def limit_ratios(
    velocity: np.ndarray, acceleration: np.ndarray, jerk: np.ndarray,
    feed_mm_s: np.ndarray, limits: MachineLimits,
) -> tuple[np.ndarray, np.ndarray]:
    """Largest of |v|/v_max, |a|/a_max, |j|/j_max over the axes at each sample, and which.

    Parameters
    ----------
    velocity, acceleration, jerk : ndarray, shape (N, d)
        Setpoint derivatives, mm/s, mm/s^2, mm/s^3.
    feed_mm_s : ndarray, shape (N,)
        Path feed, checked against ``limits.feed_max_mm_s`` when set.

    Returns
    -------
    ratio : ndarray, shape (N,)
    order : ndarray of int, shape (N,)
        1 velocity (or feed), 2 acceleration, 3 jerk; the lowest on a tie.
    """
    lim = np.array([[ax.v_max_mm_s, ax.a_max_mm_s2, ax.jerk_max_mm_s3] for ax in limits.axes])
    r = np.stack([np.abs(velocity) / lim[:, 0], np.abs(acceleration) / lim[:, 1],
                  np.abs(jerk) / lim[:, 2]]).max(axis=2)  # (3, N)
    if limits.feed_max_mm_s is not None:
        r[0] = np.maximum(r[0], feed_mm_s / limits.feed_max_mm_s)
    return r.max(axis=0), r.argmax(axis=0) + 1


@numba.njit(cache=True, nogil=True)
def _max_nan(a: float, b: float) -> float:  # pragma: no cover - compiled
    """``max(a, b)``, NaN if either is (as ``np.max``: a NaN setpoint fails the check)."""
    if a != a or b != b:
        return np.nan
    return a if a >= b else b


@numba.njit(cache=True, nogil=True)
def _difference_kernel(pos: np.ndarray, s: np.ndarray, period_s: float, lim: np.ndarray,
                       feed_max: float, velocity: np.ndarray, ratio: np.ndarray,
                       order: np.ndarray, room: np.ndarray) -> None:  # pragma: no cover
    """Backward differences of ``pos`` (at rest before sample 0) and :func:`limit_ratios`.

    The same operations in the same order as ``optimizer.planning.profile.backward_difference``
    chained three times, so the same floating-point values. ``room`` (left alone when
    empty: its three powers cost a third of the kernel): the smallest of ``r_v ** -1``,
    ``r_a ** -1/2``, ``r_j ** -1/3`` (each limit's ratio to the power of how it scales
    with a uniform speed-up; inf at rest, NaN with a NaN setpoint).
    """
    n, d = pos.shape
    v_prev = np.zeros(d)
    a_prev = np.zeros(d)
    for k in range(n):
        rv = 0.0
        ra = 0.0
        rj = 0.0
        for i in range(d):
            if k == 0:
                v = 0.0
                a = 0.0
                j = 0.0
            else:
                v = (pos[k, i] - pos[k - 1, i]) / period_s
                a = (v - v_prev[i]) / period_s
                j = (a - a_prev[i]) / period_s
            velocity[k, i] = v
            v_prev[i] = v
            a_prev[i] = a
            rv = _max_nan(rv, abs(v) / lim[i, 0])
            ra = _max_nan(ra, abs(a) / lim[i, 1])
            rj = _max_nan(rj, abs(j) / lim[i, 2])
        if feed_max > 0.0:
            f = 0.0 if k == 0 else (s[k] - s[k - 1]) / period_s
            rv = _max_nan(rv, f / feed_max)
        best = rv
        which = 1
        if ra > best or (ra != ra and best == best):
            best = ra
            which = 2
        if rj > best or (rj != rj and best == best):
            best = rj
            which = 3
        ratio[k] = best
        order[k] = which
        if room.size == 0:
            continue
        q = np.inf
        if rv != rv or ra != ra or rj != rj:
            q = np.nan
        else:
            if rv > 0.0:
                q = min(q, 1.0 / rv)
            if ra > 0.0:
                q = min(q, ra ** -0.5)
            if rj > 0.0:
                q = min(q, rj ** (-1.0 / 3.0))
        room[k] = q


@dataclass(frozen=True, eq=False)
class Check:
    """Limit ratios and predicted errors of one profile, per sample.

    ``ratio`` / ``order`` as in :func:`limit_ratios`; ``errors_mm`` (N, 2) the
    predicted following errors and ``contour_mm`` (N,) the contour error
    estimate (``None`` without a model); ``room`` (N,) the uniform speed-up each
    sample's limits leave (the smallest of ``r ** (-1 / p)`` over velocity,
    acceleration and jerk, p = 1, 2, 3; only when asked for).
    """

    ratio: np.ndarray
    order: np.ndarray
    errors_mm: np.ndarray | None = None
    contour_mm: np.ndarray | None = None
    room: np.ndarray | None = None

    @property
    def worst(self) -> float:
        """Largest limit ratio (0 for an empty profile)."""
        return float(self.ratio.max()) if self.ratio.size else 0.0

    @property
    def max_contour_error_mm(self) -> float:
        """Largest predicted |contour error|, mm (0 without a model)."""
        if self.contour_mm is None or not self.contour_mm.size:
            return 0.0
        return float(np.abs(self.contour_mm).max())

    def holds(self, bound: ContourBound, limit_rtol: float) -> bool:
        """Within every axis limit (to ``limit_rtol``) and the contour ``bound``."""
        return self.worst <= 1.0 + limit_rtol and bound.holds(self.max_contour_error_mm)

    def predicted(self) -> PredictedErrors:
        """The predicted errors as :func:`optimizer.planning.contour.predict_errors` returns
        them."""
        if self.errors_mm is None or self.contour_mm is None:
            raise ValueError("checked without a model: no predicted errors")
        return PredictedErrors(self.errors_mm[:, 0], self.errors_mm[:, 1], self.contour_mm)


def check_profile(
    curve: Path, profile: TimedProfile, limits: MachineLimits | None,
    model: ErrorModel | None = None, *, room: bool = False,
) -> Check:
    """Axis-limit ratios and (with ``model``) predicted errors of every sample of ``profile``.

    The values of ``check_limits(curve, profile, limits)`` (``ratio``,
    ``order``) and ``predict_errors(curve, profile, model)`` (following and
    contour errors), from one evaluation of the curve.

    Parameters
    ----------
    curve : optimizer.geometry.path.Path
        A planar curve.
    profile : TimedProfile
        ``s(t)`` within ``[0, curve.length]``.
    limits : MachineLimits or None
        ``None``: the predicted errors only (every ratio 0).
    model : models.narx.MachineModel, optional
    room : bool
        Also ``Check.room`` (the limit-only refinement's; else ``None``).
    """
    profile.check_within(curve.length)
    s = np.clip(profile.s_mm, 0.0, curve.length)
    u = curve.arc_length.u_of_s(s)
    ders = curve.derivatives(u, order=2 if model is not None else 0)
    pos = np.ascontiguousarray(ders[0])
    n, d = pos.shape
    if limits is None:  # errors only: every ratio 0
        lim = np.full((d, 3), np.inf)
        feed_max = 0.0
    else:
        lim = np.array([[ax.v_max_mm_s, ax.a_max_mm_s2, ax.jerk_max_mm_s3]
                        for ax in limits.axes])
        feed_max = 0.0 if limits.feed_max_mm_s is None else float(limits.feed_max_mm_s)
    if lim.shape[0] != d:
        raise ValueError(f"limits have {lim.shape[0]} axes, the curve {d}")
    velocity = np.empty((n, d))
    ratio = np.empty(n)
    order = np.empty(n, dtype=np.int64)
    room_out = np.empty(n if room else 0)
    _difference_kernel(pos, np.ascontiguousarray(profile.s_mm), float(profile.sample_period_s),
                       lim, feed_max, velocity, ratio, order, room_out)
    rooms = room_out if room else None
    if model is None:
        return Check(ratio, order, room=rooms)
    if d != 2:
        raise ValueError(f"the contour error estimate needs a planar curve, got {d} axes")
    e = predict_axis_errors(model, velocity)
    contour = np.empty(n)
    _contour_kernel(e, np.ascontiguousarray(ders[1]), np.ascontiguousarray(ders[2]), contour)
    stopped = np.flatnonzero(np.isnan(contour))
    if stopped.size:
        # zero parametric speed (a cusp): the curve's own one-sided limits
        g = curve.geometry(u[stopped])
        contour[stopped] = contour_error_estimate(e[stopped], g.tangent, g.normal,
                                                  g.curvature_1_mm)
    return Check(ratio, order, e, contour, rooms)


@numba.njit(cache=True, nogil=True)
def _contour_kernel(e: np.ndarray, d1: np.ndarray, d2: np.ndarray,
                    out: np.ndarray) -> None:  # pragma: no cover - compiled
    """:func:`optimizer.planning.contour.contour_error_estimate` with the frame from C', C''.

    Tangent ``C'/|C'|``, normal the tangent turned +90 deg, signed curvature
    ``C' x C'' / |C'|^3``; NaN where ``|C'| = 0`` (left to the caller).
    """
    for k in range(e.shape[0]):
        speed = np.hypot(d1[k, 0], d1[k, 1])
        if not speed > 0.0:
            out[k] = np.nan
            continue
        tx = d1[k, 0] / speed
        ty = d1[k, 1] / speed
        kappa = (d1[k, 0] * d2[k, 1] - d1[k, 1] * d2[k, 0]) / speed**3
        e_t = e[k, 0] * tx + e[k, 1] * ty
        e_n = -e[k, 0] * ty + e[k, 1] * tx
        root = np.sqrt((1.0 + kappa * e_n) ** 2 + (kappa * e_t) ** 2)
        out[k] = -(2.0 * e_n + kappa * (e_t * e_t + e_n * e_n)) / (1.0 + root)
