"""Optimize a whole program: toppra baseline -> first pass -> retime [-> OCP], per segment.

For each cutting segment, rest to rest:

1. **Kinematic baseline** (:func:`optimizer.planning.baseline.kinematic_baseline`):
   toppra under the axis velocity and acceleration limits. Its cycle time is
   the kinematic lower bound; its controllable set is the NLP's terminal set.
2. **First pass** (cheap, no NLP): the toppra profile under a per-grid feed
   cap is made jerk-limited by a moving average of ``s(t)`` over
   ``2 a_max / j_max`` (a box filter bounds the jerk of a bang-bang profile
   by ``2 a_max / T_w``; ``s`` is filtered, not the axes, so the path is kept
   exactly). The sampled setpoints are checked against every axis limit by
   finite differences, and the fast NARX free run predicts the contour error.
   Where a limit is exceeded, or the predicted ``|contour| > tolerance -
   margin``, the feed cap is lowered locally (over the arc-length window the
   error builds up in, around one place every ``flag_spacing_mm`` of each
   flagged run) and the pass repeats. Contour error is not monotonic
   in speed (friction glitches at axis reversals), so the pass never assumes
   that slower is safer: it only accepts a profile the model has checked, and
   declares the tolerance infeasible when lowering the cap no longer helps.
   Once a profile holds, a refinement raises the cap wherever the predicted
   error (without a model: every axis-limit ratio) over the grid point's
   window of influence has slack, puts it back (and leaves it) wherever a raise
   broke a limit or the tolerance, repairs below the cap that held where that
   changes nothing, and keeps the fastest profile that holds
   (``refine_iterations``): lowering alone overshoots by its step, and the
   refinement takes that back. Each try is timed under :func:`sloped_cap` of the cap, so that
   a lowered stretch is braked into and left at a fraction of the axis acceleration.
3. **Retime** (:func:`optimizer.planning.retime.speed_up`): the moving average has one
   width for the whole path, set by the largest acceleration swing, so every
   smaller transition (the ramps from and to rest above all) is slower than
   the jerk limit allows, and no cap raise helps there. The profile that held
   is played faster by a smooth time warp wherever its limits and its
   predicted error leave room, checked again like every try. The
   jerk-limited profile (the limit-only pass) gets the same.
4. **OCP** (planner ``"nlp"``, :func:`optimizer.planning.ocp.plan_ocp`): the receding-horizon
   optimal control problem warm-started from the retimed profile. Its answer is
   accepted only if it passes the same checks (axis limits by finite
   differences, predicted contour error) and is faster.

The jerk-limited baseline is the first pass without the contour check (an upper
bound on the jerk-limited optimum; ``stages["jerk_limited_method"]`` is
``"first_pass"``). When the jerk-limited profile already holds the tolerance it
is the answer (nothing is faster).

Details:

- The first pass re-solves the time-optimal feed under each new cap with
  :func:`optimizer.planning.baseline.fast_time_optimal` (toppra's recursion, compiled),
  so an iteration costs milliseconds plus one check of every sample
  (:func:`optimizer.planning.evaluation.check_profile`: one curve evaluation, the
  finite differences, the NARX free runs, the contour estimate; about 310 ns
  per sample): linear in the number of samples.
- A tolerance below what the model predicts even for slow motion (a uniform
  feed override of the jerk-limited profile, :func:`slow_motion_probe`, asked
  by a pass that has not held after ``probe_iterations`` tries and has not come
  within ``probe_hopeless`` times the target either) ends the pass early (the
  other filter widths' passes take its verdict), ``infeasible`` with the
  smallest predicted error seen (``min_achievable_contour_error_mm``).
- A segment where every pass stalls (lowering the cap around a predicted
  glitch does not remove it) but the jerk-limited profile slowed as a whole
  holds gets that uniform feed override, bisected on the model
  (:func:`_slowed_that_holds`, ``stages["uniform_override"]``), status ``ok``.
- The margin is :func:`models.margin.model_margin_mm` (the card's calibrated margin,
  or ``MARGIN_SIGMAS`` RMS validation errors); the result reports it.
- Interior corners (tangent discontinuities, :func:`corner_arc_lengths`)
  cannot be passed at a non-zero feed under finite jerk: the segment is
  planned as rest-to-rest pieces joined by a short dwell.
- A path feature finer than the planning grid that no feed >= 1 mm/s can pass
  within the limits ends ``solver_failed`` with the place in the message; the
  profile is never silently out of limits.
- Every tuning constant is a field of :class:`optimizer.planning.settings.PlannerSettings`
  (``settings=``, default :data:`optimizer.planning.settings.DEFAULT_SETTINGS`); the report of
  each segment is an :class:`optimizer.planning.reports.SegmentReport` (``SegmentResult.stages``).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.ndimage import maximum_filter1d, minimum_filter1d

from models.constants import COMMAND_PERIOD_S
from models.margin import load_default_model, model_margin_mm
from optimizer.errors import ProfileError
from optimizer.geometry.corners import corner_arc_lengths
from optimizer.geometry.path import Path, SubPath
from optimizer.planning.baseline import (
    BaselineFailed,
    KinematicBaseline,
    PathDerivatives,
    fast_time_optimal,
    kinematic_baseline,
)
from optimizer.planning.constraints import ContourBound
from optimizer.planning.contour import ErrorModel, PredictedErrors, predict_errors
from optimizer.planning.evaluation import Check, check_profile, limit_ratios
from optimizer.planning.limits import MachineLimits
from optimizer.planning.profile import TimedProfile, axis_setpoints, profile_from_feed_table
from optimizer.planning.reports import (
    CreepReport,
    JoinedPlannerReport,
    PassReport,
    PieceReport,
    PlannerCode,
    PlannerReport,
    RetimeReport,
    SegmentReport,
)
from optimizer.planning.result import (
    BaselineTimes,
    ProgramResult,
    ResultProfile,
    ResultStatus,
    SegmentResult,
)
from optimizer.planning.retime import Retimed, speed_up
from optimizer.planning.settings import DEFAULT_SETTINGS, PlannerSettings

__all__ = [
    "FirstPass",
    "JerkLimitFailed",
    "JerkLimited",
    "LimitCheck",
    "check_limits",
    "corner_arc_lengths",
    "first_pass",
    "geometric_jerk_cap_mm_s",
    "jerk_limited_profile",
    "jerk_limited_segment",
    "load_default_model",
    "model_margin_mm",
    "PLANNERS",
    "PLANNER_DEFAULT",
    "optimize_program",
    "optimize_segment",
    "predict_program",
    "slow_motion_probe",
    "smooth_profile",
    "time_scaled",
]

logger = logging.getLogger(__name__)

#: Planners of a cutting segment: ``"heuristic"`` (first pass + retime) or ``"nlp"`` (the
#: receding-horizon OCP of :mod:`optimizer.planning.ocp`, warm-started from the heuristic, which
#: stays the answer when the OCP does not beat it).
PLANNERS = ("heuristic", "nlp")
#: The default planner: the heuristic until the OCP beats it on every benchmark row.
PLANNER_DEFAULT = "heuristic"



def min_feed_cap_mm_s(limits: MachineLimits,
                      settings: PlannerSettings = DEFAULT_SETTINGS) -> float:
    """The first pass's floor on the feed cap under ``limits``, mm/s:
    ``min(min_feed_cap_mm_s, min_feed_cap_per_v_max * v)`` with ``v`` the smallest axis
    velocity limit (a feed limit counts as one: under 0.02 mm/s a 1 mm/s floor could
    never hold it)."""
    v = min(ax.v_max_mm_s for ax in limits.axes)
    if limits.feed_max_mm_s is not None:
        v = min(v, limits.feed_max_mm_s)
    return min(settings.min_feed_cap_mm_s, settings.min_feed_cap_per_v_max * v)


# ---------------------------------------------------------------------------
# profile checks and the jerk-limiting filter
# ---------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class LimitCheck:
    """Finite-difference check of sampled setpoints against the axis limits.

    ``ratio`` (N,) is the largest of |v|/v_max, |a|/a_max, |j|/j_max over both
    axes at each sample; ``order`` (N,) says which (1 velocity, 2 acceleration,
    3 jerk); ``ok`` is ``ratio <= 1 + rtol`` everywhere (``rtol``: rounding only).
    """

    ratio: np.ndarray
    order: np.ndarray
    reached: dict[str, list[float]]
    rtol: float = DEFAULT_SETTINGS.limit_rtol

    @property
    def ok(self) -> bool:
        return bool(self.ratio.max() <= 1.0 + self.rtol) if self.ratio.size else True

    @property
    def worst(self) -> float:
        return float(self.ratio.max()) if self.ratio.size else 0.0


def check_limits(curve: Path, profile: TimedProfile, limits: MachineLimits,
                 settings: PlannerSettings = DEFAULT_SETTINGS) -> LimitCheck:
    """Check every sample's backward-difference v, a, j (both axes) and the feed limit."""
    sp = axis_setpoints(curve, profile)
    ratio, order = limit_ratios(sp.velocity_mm_s, sp.acceleration_mm_s2, sp.jerk_mm_s3,
                                profile.feed_mm_s, limits)
    return LimitCheck(ratio=ratio, order=order, reached=sp.max_abs(),
                      rtol=settings.limit_rtol)


def _holds(check: Check, bound: ContourBound,
           settings: PlannerSettings = DEFAULT_SETTINGS) -> bool:
    """Within every axis limit and the contour bound."""
    return check.holds(bound, settings.limit_rtol)



def sloped_cap(grid_mm: np.ndarray, cap_mm_s: np.ndarray, accel_mm_s2: float) -> np.ndarray:
    """The largest cap below ``cap_mm_s`` whose ``v**2`` changes by at most ``2 a`` per mm.

    ``v(s)**2 = min_j (cap_j**2 + 2 a |s - s_j|)``, from two running minima. The
    time-optimal feed under a cap lowered on a stretch (a repair) brakes into it
    and accelerates out of it at the full axis acceleration, so a short lowered
    stretch gives an acceleration pulse much shorter than the jerk filter, whose two
    edges, a full ``+a -> -a`` swing within the filter window, break the jerk limit
    again; each repair made the next. Under the sloped cap the feed follows the
    slopes at ``a`` instead (``a`` a fraction of the axis limit,
    ``PlannerSettings.cap_slope_fraction``). An infinite cap stays infinite.
    """
    if not accel_mm_s2 > 0:
        return cap_mm_s
    c2 = np.asarray(cap_mm_s, dtype=float) ** 2
    slope = 2.0 * accel_mm_s2 * np.asarray(grid_mm, dtype=float)
    ahead = slope + np.fmin.accumulate(c2 - slope)  # fmin: a NaN stays where it is
    behind = -slope + np.fmin.accumulate((c2 + slope)[::-1])[::-1]
    # The differences round by ulp(2 a s): off by ~1e-7 of the cap at the default limits
    # (a cap below sqrt(ulp(2 a s)) would round to 0: 0.02 mm/s at 1e6 mm and 1e6 mm/s^2).
    # Left unclipped: the iterations' path is sensitive to perturbations of that size.
    out: np.ndarray = np.sqrt(np.fmin(ahead, behind))
    return out


def smooth_profile(profile: TimedProfile, window_samples: int) -> TimedProfile:
    """Moving average of ``s(t)`` over ``window_samples`` (rest before and after).

    The result is ``window_samples - 1`` samples longer, starts and ends at
    rest, stays monotonic and on the same path. A box filter of width ``T_w``
    turns a jump ``Delta a`` of the path acceleration into a ramp of slope
    ``Delta a / T_w``.
    """
    m = int(window_samples)
    if m <= 1:
        return profile
    s = profile.s_mm
    padded = np.concatenate([np.zeros(m - 1), s, np.full(m - 1, s[-1])])
    c = np.concatenate([[0.0], np.cumsum(padded)])
    avg = (c[m:] - c[:-m]) / m  # len = len(padded) - m + 1 = N + m - 1
    avg = np.minimum(np.maximum.accumulate(avg), s[-1])
    avg[0] = 0.0 if s[0] == 0 else avg[0]
    avg[-1] = s[-1]
    return TimedProfile(profile.sample_period_s, avg)


def scaled_samples(profile: TimedProfile, factor: float) -> int:
    """Number of samples of :func:`time_scaled` ``(profile, factor)``."""
    return int(math.ceil(profile.duration_s / factor / profile.sample_period_s)) + 1


def time_scaled(profile: TimedProfile, factor: float) -> TimedProfile:
    """``profile`` run at ``factor`` times its speed: ``s_new(t) = s(factor t)``.

    Velocity, acceleration and jerk scale with ``factor``, ``factor**2``,
    ``factor**3``; cubic interpolation between the original samples.
    """
    from scipy.interpolate import CubicSpline

    t_old = profile.t_s
    n = scaled_samples(profile, factor)
    t_new = np.minimum(np.arange(n) * profile.sample_period_s * factor, t_old[-1])
    s_new = CubicSpline(t_old, profile.s_mm, bc_type="clamped")(t_new)
    s_new = np.clip(np.maximum.accumulate(s_new), 0.0, profile.s_mm[-1])
    s_new[-1] = profile.s_mm[-1]
    return TimedProfile(profile.sample_period_s, s_new)


def slow_motion_probe(
    curve: Path, profile: TimedProfile, model: Any, stop_below_mm: float = 0.0, *,
    settings: PlannerSettings = DEFAULT_SETTINGS,
) -> dict[str, float]:
    """Predicted max |contour error| of ``profile`` under uniform feed overrides, mm.

    What "even slow motion" achieves according to the model. Overrides are
    tried from the fastest of ``settings.probe_factors`` down, stopping at the first
    one whose error is below ``stop_below_mm`` (contour error is not monotonic
    in speed, so a miss at one override does not rule out the others).
    """
    out: dict[str, float] = {}
    for f in sorted(settings.probe_factors, reverse=True):
        err = check_profile(curve, time_scaled(profile, f), None, model).max_contour_error_mm
        out[f"{f:g}"] = err
        if err <= stop_below_mm:
            break
    return out


def _window_samples(limits: MachineLimits, period_s: float, fraction: float = 1.0) -> int:
    """Width of the jerk filter in samples: ``fraction`` of ``2 max(a_max / j_max)``
    (the width that bounds the jerk of any bang-bang profile; the full width is slow
    to follow small feed changes, a change of dv needs only ``2 sqrt(dv / j_max)``)."""
    ratio = max(ax.a_max_mm_s2 / ax.jerk_max_mm_s3 for ax in limits.axes)
    return max(1, int(math.ceil(fraction * 2.0 * ratio / period_s)))


def _lower_cap(
    cap: np.ndarray,
    grid: np.ndarray,
    s_at: np.ndarray,
    feed_at: np.ndarray,
    factor: np.ndarray,
    back_mm: np.ndarray,
    ahead_mm: np.ndarray,
    floor_mm_s: float = DEFAULT_SETTINGS.min_feed_cap_mm_s,
) -> np.ndarray:
    """``cap <= factor * feed`` on ``[s - back, s + ahead]`` around each flagged sample."""
    cap = cap.copy()
    targets = np.maximum(floor_mm_s, np.asarray(factor) * np.asarray(feed_at))
    for (lo, hi), target in zip(_grid_windows(grid, s_at, back_mm, ahead_mm), targets,
                                strict=True):
        cap[lo:hi] = np.minimum(cap[lo:hi], target)
    return cap


def _grid_windows(
    grid: np.ndarray, s_at: np.ndarray, back_mm: np.ndarray, ahead_mm: np.ndarray
) -> list[tuple[int, int]]:
    """Index ranges of ``grid`` covering ``[s - back, s + ahead]``, at least one point each."""
    s_at = np.asarray(s_at, dtype=float)
    lo = np.searchsorted(grid, s_at - np.asarray(back_mm))
    hi = np.maximum(np.searchsorted(grid, s_at + np.asarray(ahead_mm)), lo + 1)
    return list(zip(lo.tolist(), hi.tolist(), strict=True))


def _revert_cap(
    cap: np.ndarray,
    held_cap: np.ndarray,
    frozen: np.ndarray,
    grid: np.ndarray,
    s_at: np.ndarray,
    back_mm: np.ndarray,
    ahead_mm: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """``cap`` back to ``held_cap`` on ``[s - back, s + ahead]`` around each sample, frozen."""
    cap = cap.copy()
    frozen = frozen.copy()
    for lo, hi in _grid_windows(grid, s_at, back_mm, ahead_mm):
        cap[lo:hi] = np.minimum(cap[lo:hi], held_cap[lo:hi])
        frozen[lo:hi] = True
    return cap, frozen


def _raise_cap(
    cap: np.ndarray,
    ceiling: np.ndarray,
    frozen: np.ndarray,
    grid: np.ndarray,
    s_mm: np.ndarray,
    abs_contour_mm: np.ndarray,
    target_mm: float,
    window_samples: int,
    period_s: float,
    settings: PlannerSettings = DEFAULT_SETTINGS,
) -> np.ndarray:
    """Raise the cap where every error the grid point influences has slack.

    The feed at grid point ``s_g`` shapes the filtered profile over the filter
    window around the time the profile passes ``s_g``, and the error answers
    ``settings.error_memory_s`` later still; the largest |error| over that span,
    ``e``, sets the raise ``min(raise_max, sqrt(target / e))`` where ``e <
    raise_below * target``, never above ``ceiling`` (the limit-only cap) and not
    where ``frozen`` (a raise there broke a limit or the tolerance before).
    """
    behind = window_samples // 2 + 1
    ahead = window_samples // 2 + int(round(settings.error_memory_s / period_s)) + 1
    size = behind + ahead + 1
    centred = maximum_filter1d(abs_contour_mm, size=size, mode="nearest")
    shift = (ahead - behind) // 2
    local = centred[np.clip(np.arange(centred.size) + shift, 0, centred.size - 1)]
    with np.errstate(divide="ignore"):
        factor = np.where(local < settings.raise_below * target_mm,
                          np.minimum(settings.raise_max,
                                     np.sqrt(target_mm / np.maximum(local, 1e-12))),
                          1.0)
    return _raised(cap, ceiling, frozen, grid, s_mm, factor)


def _raised(cap: np.ndarray, ceiling: np.ndarray, frozen: np.ndarray, grid: np.ndarray,
            s_mm: np.ndarray, factor_at: np.ndarray) -> np.ndarray:
    """``cap`` times the raise ``factor_at`` of the sample where the profile passes each
    grid point, not where ``frozen``, never above ``ceiling`` (nor below ``cap``)."""
    k = np.clip(np.searchsorted(s_mm, grid), 0, s_mm.size - 1)
    factor = np.where(frozen, 1.0, factor_at[k])
    raised: np.ndarray = np.minimum(cap * factor, np.maximum(ceiling, cap))
    return raised


def _raise_cap_for_limits(
    cap: np.ndarray,
    ceiling: np.ndarray,
    frozen: np.ndarray,
    grid: np.ndarray,
    s_mm: np.ndarray,
    ratio: np.ndarray,
    room: np.ndarray,
    window_samples: int,
    settings: PlannerSettings = DEFAULT_SETTINGS,
) -> np.ndarray:
    """Raise the cap where every sample the grid point shapes is below its axis limits.

    The refinement of a limit-only pass (the jerk-limited profile): the feed at
    grid point ``s_g`` shapes the filtered profile over the filter window around
    the time the profile passes ``s_g``; over that span the smallest ``room``
    (:class:`optimizer.planning.evaluation.Check`: the speed-up that would bring a sample
    to its first limit if velocity, acceleration and jerk scaled with it to the
    powers 1, 2, 3), ``q``, sets the raise ``min(raise_max, q)`` where every
    ratio there is below ``raise_below``; never above ``ceiling``, not where
    ``frozen``.
    """
    q = np.where(ratio < settings.raise_below,
                 np.minimum(settings.raise_max, np.nan_to_num(room, nan=1.0)), 1.0)
    half = window_samples // 2 + 1
    local = minimum_filter1d(q, size=2 * half + 1, mode="nearest")
    return _raised(cap, ceiling, frozen, grid, s_mm, local)


def _flag_runs(mask: np.ndarray, value: np.ndarray, s_mm: np.ndarray,
               settings: PlannerSettings = DEFAULT_SETTINGS) -> np.ndarray:
    """Samples at which to lower the cap, for each run of consecutive ``True`` in ``mask``.

    The worst sample of each run, plus one sample every ``settings.flag_spacing_mm``
    along it: a long run (a stretch at the velocity limit, a fast diagonal over
    the tolerance) is repaired in one iteration instead of one place per
    iteration, and each place by its own factor.
    """
    idx = np.flatnonzero(mask)
    if idx.size == 0:
        return idx
    breaks = np.flatnonzero(np.diff(idx) > 1) + 1
    out = []
    for run in np.split(idx, breaks):
        out.append(run[np.argmax(value[run])])
        if run.size > 1:
            cells = np.floor((s_mm[run] - s_mm[run[0]]) / settings.flag_spacing_mm)
            firsts = np.flatnonzero(np.diff(cells, prepend=-1.0) > 0)
            out.extend(run[firsts].tolist())
    return np.unique(np.asarray(out, dtype=int))


def geometric_jerk_cap_mm_s(curve: Path, s_mm: np.ndarray, limits: MachineLimits) -> np.ndarray:
    """Feed at which the path geometry alone reaches an axis jerk limit, mm/s.

    At constant feed ``v`` the axis jerk is ``v**3 q3(s)`` with the third
    arc-length derivative of the path ``q3 = d(kappa n)/ds = kappa' n - kappa**2 t``;
    the cap is ``min_i (j_max_i / |q3_i|)**(1/3)`` (``inf`` where ``q3 = 0``: a straight
    line caps nothing).
    """
    g = curve.geometry(curve.arc_length.u_of_s(np.asarray(s_mm, dtype=float)))
    dk = np.nan_to_num(np.asarray(g.dcurvature_ds_1_mm2, dtype=float), nan=0.0)
    k = np.nan_to_num(np.asarray(g.curvature_1_mm, dtype=float), nan=0.0, posinf=1e6,
                      neginf=-1e6)
    q3 = dk[:, None] * g.normal[:, :2] - (k**2)[:, None] * g.tangent[:, :2]
    j = np.array([ax.jerk_max_mm_s3 for ax in limits.axes])
    with np.errstate(divide="ignore"):
        cap = np.cbrt(j[None, :] / np.abs(q3))
    out: np.ndarray = cap.min(axis=1)
    return out


@dataclass(frozen=True, eq=False)
class FirstPass:
    """Outcome of the first pass on one segment.

    ``profile`` is the fastest profile that passed every check (``None`` if
    none did); ``predicted`` its prediction; ``best_max_contour_mm`` the
    smallest predicted max |contour error| among all limit-respecting
    profiles tried (what is achievable according to the model);
    ``samples_checked`` the samples of all its checks together (the pass's
    work: each costs one evaluation of the curve, the differences and, with a
    model, the NARX); ``held_after`` the iteration whose profile held first
    (0: none did); ``contour_repairs`` how many iterations before that lowered
    the cap for the contour error.
    """

    profile: TimedProfile | None
    predicted: PredictedErrors | None
    feed_cap_mm_s: np.ndarray
    iterations: int
    best_max_contour_mm: float
    best_profile: TimedProfile | None
    best_predicted: PredictedErrors | None
    stalled: bool
    samples_checked: int = 0
    held_after: int = 0
    contour_repairs: int = 0
    last_profile: TimedProfile | None = None
    last_limit_ratio: float = 0.0
    last_limit_s_mm: float = 0.0


def first_pass(
    curve: Path,
    limits: MachineLimits,
    baseline: KinematicBaseline,
    *,
    model: ErrorModel | None = None,
    target_mm: float | None = None,
    max_iterations: int | None = None,
    deadline: float | None = None,
    initial_cap_mm_s: np.ndarray | None = None,
    refine_iterations: int | None = None,
    window_fraction: float = 1.0,
    hopeless: Callable[[], bool] | None = None,
    settings: PlannerSettings = DEFAULT_SETTINGS,
) -> FirstPass:
    """Lower the toppra feed cap until the filtered profile passes every check.

    Parameters
    ----------
    curve : Path
    limits : MachineLimits
    baseline : KinematicBaseline
        Its grid is reused; its ``feed_cap_mm_s`` (if any) is the starting cap.
    model : optional
        NARX model; without it (or without ``target_mm``) only the limits are checked.
    target_mm : float, optional
        Bound on the predicted |contour error| (tolerance minus margin), mm.
    max_iterations : int, optional
        Iterations before a profile holds; default ``settings.max_iterations``.
    deadline : float, optional
        ``time.perf_counter()`` value after which the pass stops.
    initial_cap_mm_s : ndarray, shape (M,), optional
        Start from this cap (e.g. the limit-only pass's final cap).
    refine_iterations : int, optional
        Default ``settings.refine_iterations``. Once a profile holds, up to this many
        more iterations raise the cap where the predicted error (without a model or
        target: the axis-limit ratios) has slack (:func:`_raise_cap`,
        :func:`_raise_cap_for_limits`); where a raise breaks a limit or the tolerance
        the cap goes back to the one that held and stays there (:func:`_revert_cap`),
        or, if that changes nothing, is repaired below it. The fastest profile that
        holds is kept; they stop after ``refine_patience`` iterations without
        progress (``refine_min_gain``). Each profile is timed under :func:`sloped_cap`.
    window_fraction : float
        Width of the jerk filter as a fraction of ``2 a_max / j_max``
        (``settings.jerk_window_fractions``).
    hopeless : callable, optional
        Asked once, after ``settings.probe_iterations`` iterations without a profile
        that holds, unless a try within the limits came within ``probe_hopeless``
        times the target (the tolerance is within reach, and the probe, slowed copies
        of 4x..20x the samples, would cost 10..30 iterations); ``True`` ends the pass.
    settings : PlannerSettings

    Each iteration re-solves the time-optimal feed under the new cap with
    :func:`optimizer.planning.baseline.fast_time_optimal` (the toppra recursion,
    compiled), not toppra itself: the pass solves tens of times.
    """
    T = baseline.profile.sample_period_s
    m = _window_samples(limits, T, window_fraction)
    lag_s = 0.5 * m * T  # the filter shifts s(t) by half its width
    grid = baseline.s_grid_mm
    floor = min_feed_cap_mm_s(limits, settings)
    cap = _initial_cap(curve, baseline, limits, initial_cap_mm_s, floor)
    derivs = PathDerivatives.of(curve, grid)
    a_soft = settings.cap_slope_fraction * min(ax.a_max_mm_s2 for ax in limits.axes)

    def timed(cap_mm_s: np.ndarray) -> TimedProfile:
        feed_grid = fast_time_optimal(derivs, limits, sloped_cap(grid, cap_mm_s, a_soft))
        return profile_from_feed_table(grid, feed_grid, sample_period_s=T)

    max_iterations = settings.max_iterations if max_iterations is None else max_iterations
    refine_iterations = (settings.refine_iterations if refine_iterations is None
                         else refine_iterations)
    st = _PassState(cap=cap, ceiling=cap.copy(), frozen=np.zeros(cap.shape, dtype=bool),
                    accepted_cap=cap)
    limits_only = model is None or target_mm is None
    refine = refine_iterations > 0
    base_profile = timed(cap)
    it = 0
    for it in range(1, max_iterations + refine_iterations + 1):
        prof = smooth_profile(base_profile, m)
        lc = check_profile(curve, prof, limits, model, room=limits_only)
        st.checked += prof.s_mm.size
        fl = _flags(lc, prof, model, target_mm, m, lag_s, st, settings)
        if st.accepted is not None:
            st.refined += 1
        if fl.limits_ok and fl.contour_ok:
            _accept(st, prof, lc, it, settings)
            if not refine:
                break
        # (a refinement try that broke a limit or the tolerance is reverted and frozen
        # there: not progress, but not a sign of convergence either)
        if st.accepted is not None and (st.refined >= refine_iterations
                                        or st.no_gain >= settings.refine_patience):
            break
        if st.accepted is None and it >= max_iterations:
            break
        if st.accepted is None and it == settings.probe_iterations and hopeless is not None \
                and target_mm is not None and st.best[0] > settings.probe_hopeless * target_mm \
                and hopeless():
            st.stalled = True
            break
        new_cap = _next_cap(st, fl, grid, prof, lc, target_mm, limits_only, m, T, floor,
                            settings)
        if new_cap is None:
            break
        if np.array_equal(new_cap, st.cap):
            # before a profile holds: every flagged place is at the smallest cap already;
            # after: nothing left to trim
            st.stalled = st.accepted is None
            break
        if st.accepted is None and _no_longer_helps(st.history, settings):
            # Slowing down no longer lowers the predicted error: friction
            # glitches the feed cannot remove. Stop, report what is achievable.
            st.stalled = True
            break
        st.cap = new_cap
        if deadline is not None and time.perf_counter() > deadline:
            break
        base_profile = timed(st.cap)
    return st.outcome(it, prof, lc, with_model=model is not None)


def _initial_cap(curve: Path, baseline: KinematicBaseline, limits: MachineLimits,
                 initial_cap_mm_s: np.ndarray | None, floor: float) -> np.ndarray:
    """The first pass's starting cap on the grid, mm/s: the baseline's cap (or its
    largest velocity), under ``initial_cap_mm_s`` and the geometric jerk cap
    (:func:`geometric_jerk_cap_mm_s`), at least ``floor``; ``inf`` where nothing caps."""
    grid = baseline.s_grid_mm
    cap = (np.asarray(baseline.max_velocity_mm_s, dtype=float).copy()
           if baseline.feed_cap_mm_s is None else baseline.feed_cap_mm_s.copy())
    if initial_cap_mm_s is not None:
        cap = np.minimum(cap, initial_cap_mm_s)
    capped: np.ndarray = np.maximum(np.minimum(cap, geometric_jerk_cap_mm_s(curve, grid, limits)),
                                    floor)
    return capped


@dataclass(eq=False)
class _PassState:
    """What one first pass carries from iteration to iteration.

    ``cap`` the cap being tried; ``ceiling`` the starting cap (no raise goes above);
    ``frozen`` the grid points where a raise broke something; ``accepted`` (with its
    check and cap) the fastest profile that held so far; ``best`` ``(max error,
    profile, check)`` of the limit-respecting profile with the smallest predicted
    error; ``history`` the predicted max error of each limit-respecting try.
    """

    cap: np.ndarray
    ceiling: np.ndarray
    frozen: np.ndarray
    accepted_cap: np.ndarray
    accepted: TimedProfile | None = None
    accepted_check: Check | None = None
    best: tuple[float, TimedProfile | None, Check | None] = (math.inf, None, None)
    history: list[float] = field(default_factory=list)
    stalled: bool = False
    refined: int = 0
    no_gain: int = 0
    checked: int = 0
    held_after: int = 0
    contour_repairs: int = 0

    def outcome(self, iterations: int, last: TimedProfile, last_check: Check, *,
                with_model: bool) -> FirstPass:
        """The pass's :class:`FirstPass` after ``iterations``, ``last`` the last try."""
        return FirstPass(
            profile=self.accepted,
            predicted=None if self.accepted_check is None or not with_model
            else self.accepted_check.predicted(),
            feed_cap_mm_s=self.accepted_cap if self.accepted is not None else self.cap,
            iterations=iterations,
            best_max_contour_mm=self.best[0],
            best_profile=self.best[1],
            best_predicted=None if self.best[2] is None else self.best[2].predicted(),
            stalled=self.stalled,
            samples_checked=self.checked,
            held_after=self.held_after,
            contour_repairs=self.contour_repairs,
            last_profile=last,
            last_limit_ratio=last_check.worst,
            last_limit_s_mm=float(last.s_mm[int(np.argmax(last_check.ratio))]),
        )


@dataclass(frozen=True, eq=False)
class _Flags:
    """Where one try broke a bound, and the repair of each place.

    ``s_mm``, ``feed_mm_s`` the flagged samples' arc length and feed; ``factor`` the
    cap factor each gets; ``back_mm``, ``ahead_mm`` the window of the repair around it;
    ``contour_abs_mm`` the predicted |contour error| (``None`` without a model).
    """

    limits_ok: bool
    contour_ok: bool
    s_mm: np.ndarray
    feed_mm_s: np.ndarray
    factor: np.ndarray
    back_mm: np.ndarray
    ahead_mm: np.ndarray
    contour_abs_mm: np.ndarray | None

    flagged: bool


def _flags(lc: Check, prof: TimedProfile, model: ErrorModel | None, target_mm: float | None,
           m: int, lag_s: float, st: _PassState, settings: PlannerSettings) -> _Flags:
    """The places of ``prof`` to repair, and the pass's best-so-far and error history.

    A sample over an axis limit by ``ratio`` (order ``p``) gets the factor
    ``limit_repair_factor * ratio**(-1/p)`` over ``feed * lag + 1`` mm each side; a
    sample over the contour target by ``e`` gets ``(target / e)**exponent`` (within
    ``contour_repair_min .. contour_repair_max``) over ``feed * (lag + memory) + 2``
    mm behind and ``feed * lag + 1`` mm ahead (the filter averages ahead too).
    """
    limits_ok = lc.worst <= 1.0 + settings.limit_rtol
    s = prof.s_mm
    feed = prof.feed_mm_s
    parts: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
    if not limits_ok:
        k = _flag_runs(lc.ratio > 1.0, lc.ratio, s, settings)
        p = lc.order[k].astype(float)
        span = feed[k] * lag_s + 1.0
        parts.append((s[k], feed[k], settings.limit_repair_factor * lc.ratio[k] ** (-1.0 / p),
                      span, span))
    contour_ok = True
    ac = None
    if model is not None and target_mm is not None:
        assert lc.contour_mm is not None  # checked with a model
        ac = np.abs(lc.contour_mm)
        if limits_ok:
            if lc.max_contour_error_mm < st.best[0]:
                st.best = (lc.max_contour_error_mm, prof, lc)
            st.history.append(lc.max_contour_error_mm)
        bad = ac > target_mm
        contour_ok = not bool(bad.any())
        if not contour_ok:
            if not limits_ok:
                # The errors next to a limit violation say little about a legal
                # profile: there the limits are repaired first; elsewhere both at once.
                near = maximum_filter1d((lc.ratio > 1.0).astype(np.int8),
                                        size=2 * m + 1) > 0
                bad = bad & ~near
            k = _flag_runs(bad, ac, s, settings)
            parts.append((s[k], feed[k],
                          np.clip((target_mm / ac[k]) ** settings.contour_repair_exponent,
                                  settings.contour_repair_min, settings.contour_repair_max),
                          feed[k] * (lag_s + settings.error_memory_s) + 2.0,
                          feed[k] * lag_s + 1.0))
    s_at, feed_at, factor, back, ahead = (
        np.concatenate([p[i] for p in parts]) if parts else np.zeros(0) for i in range(5))
    return _Flags(limits_ok, contour_ok, s_at, feed_at, factor, back, ahead,
                  contour_abs_mm=ac, flagged=bool(parts))


def _accept(st: _PassState, prof: TimedProfile, lc: Check, it: int,
            settings: PlannerSettings) -> None:
    """Keep ``prof`` (which held, at iteration ``it``) if it is the first or faster than
    the one kept, and count the refinement iterations without progress."""
    if st.accepted is None or prof.duration_s < st.accepted.duration_s:
        gain = 1.0 if st.accepted is None else 1.0 - prof.duration_s / st.accepted.duration_s
        if st.accepted is None:
            logger.debug("first pass holds after %d iterations, T=%.4f s", it, prof.duration_s)
            st.held_after = it
        st.accepted, st.accepted_check = prof, lc
        st.accepted_cap = st.cap
        st.no_gain = 0 if gain >= settings.refine_min_gain else st.no_gain + 1
    else:
        st.no_gain += 1


def _next_cap(st: _PassState, fl: _Flags, grid: np.ndarray, prof: TimedProfile, lc: Check,
              target_mm: float | None, limits_only: bool, m: int, period_s: float,
              floor: float, settings: PlannerSettings) -> np.ndarray | None:
    """The cap of the next try (``st.cap`` itself: nothing left to change; ``None``: the
    refinement cannot undo what broke the last try).

    Before a profile holds, the flagged places are lowered (:func:`_lower_cap`). After:
    where the last try broke a bound the cap goes back to the one that held and freezes
    there (:func:`_revert_cap`, twice the repair windows), or, when that changes nothing
    (the raise that did it changed the feed further away, through a braking or an
    acceleration), those places are lowered below the cap that held; otherwise the cap
    is raised where the error (:func:`_raise_cap`) or, limit-only, the limit ratios
    (:func:`_raise_cap_for_limits`) leave slack.
    """
    cap = st.cap
    if st.accepted is not None and fl.flagged:
        new_cap, st.frozen = _revert_cap(cap, st.accepted_cap, st.frozen, grid, fl.s_mm,
                                         2.0 * fl.back_mm, 2.0 * fl.ahead_mm)
        if np.array_equal(new_cap, cap):
            new_cap = _lower_cap(cap, grid, fl.s_mm, fl.feed_mm_s, fl.factor, fl.back_mm,
                                 fl.ahead_mm, floor)
            if np.array_equal(new_cap, cap):
                return None
        return new_cap
    if st.accepted is not None and fl.contour_abs_mm is not None and target_mm is not None:
        return _raise_cap(cap, st.ceiling, st.frozen, grid, prof.s_mm, fl.contour_abs_mm,
                          target_mm, m, period_s, settings)
    if st.accepted is not None and limits_only:
        assert lc.room is not None
        return _raise_cap_for_limits(cap, st.ceiling, st.frozen, grid, prof.s_mm, lc.ratio,
                                     lc.room, m, settings)
    if fl.flagged:
        st.contour_repairs += not fl.contour_ok
        return _lower_cap(cap, grid, fl.s_mm, fl.feed_mm_s, fl.factor, fl.back_mm,
                          fl.ahead_mm, floor)
    return cap


def _no_longer_helps(history: list[float], settings: PlannerSettings) -> bool:
    """The best predicted error of the last ``stall_recent`` tries is above
    ``stall_gain`` times the best before them (after at least ``stall_history``)."""
    n = settings.stall_recent
    return len(history) >= settings.stall_history \
        and min(history[-n:]) > settings.stall_gain * min(history[:-n])


class JerkLimitFailed(BaselineFailed):
    """The first pass found no profile within the axis limits; ``profile`` is its last try,
    ``samples_checked`` the work of all its passes."""

    profile: TimedProfile | None = None
    samples_checked: int = 0


@dataclass(frozen=True, eq=False)
class JerkLimited:
    """The jerk-limited kinematic profile, how it was made, and the first-pass caps.

    ``feed_cap_mm_s`` and ``window_fraction`` are those of ``profile``;
    ``first_passes`` holds ``(window_fraction, profile, feed_cap_mm_s)`` of every
    filter width that gave a profile within the limits (the contour pass starts
    from each); ``pass_iterations`` the iterations of each width's limit-only
    pass (``settings.jerk_window_fractions`` order) and ``samples_checked`` their
    samples checked together (:class:`FirstPass`).
    """

    profile: TimedProfile
    method: str
    feed_cap_mm_s: np.ndarray
    window_fraction: float = 1.0
    first_passes: tuple[tuple[float, TimedProfile, np.ndarray], ...] = ()
    pass_iterations: tuple[int, ...] = ()
    samples_checked: int = 0
    retimed: Retimed | None = None


def jerk_limited_profile(
    curve: Path,
    limits: MachineLimits,
    baseline: KinematicBaseline | None = None,
    *,
    time_limit_s: float | None = None,
    settings: PlannerSettings = DEFAULT_SETTINGS,
) -> JerkLimited:
    """The jerk-limited kinematic profile (no contour constraint).

    The fastest limit-only first pass over ``settings.jerk_window_fractions``, retimed
    (method ``"first_pass"``: an upper bound on the jerk-limited optimum).
    ``time_limit_s`` bounds the widths after the first that holds (their refinement
    stops, later widths are skipped).
    """
    if baseline is None:
        baseline = kinematic_baseline(curve, limits, settings=settings)
    passes: list[tuple[float, TimedProfile, np.ndarray]] = []
    failed: FirstPass | None = None
    iterations = []
    checked = 0
    deadline = None if time_limit_s is None else time.perf_counter() + time_limit_s
    for fraction in settings.jerk_window_fractions:
        if passes and _past(deadline):
            break
        # the first width that holds is the profile the rest needs: no deadline before it
        fp = first_pass(curve, limits, baseline, window_fraction=fraction,
                        deadline=deadline if passes else None, settings=settings)
        iterations.append(fp.iterations)
        checked += fp.samples_checked
        if fp.profile is None:
            failed = fp if failed is None else failed
            continue
        passes.append((fraction, fp.profile, fp.feed_cap_mm_s))
    if not passes:
        assert failed is not None
        err = JerkLimitFailed(
            f"no profile within the axis limits found: the last try exceeds a limit "
            f"{failed.last_limit_ratio:.3g}x at s = {failed.last_limit_s_mm:.4f} mm "
            f"(a path feature finer than the {np.diff(baseline.s_grid_mm).max():.3g} mm grid?)")
        err.profile = failed.last_profile
        err.samples_checked = checked
        raise err
    fraction, best, cap = min(passes, key=lambda p: p[1].duration_s)
    # the moving average is slower than the jerk limit wherever the acceleration swings
    # by less than the most: play it faster there (optimizer.planning.retime)
    retimed = speed_up(curve, best, limits, deadline=deadline, settings=settings)
    checked += retimed.samples_checked
    passes = [(f, retimed.profile if p is best else p, c) for f, p, c in passes]
    best = retimed.profile
    return JerkLimited(best, "first_pass", cap, fraction, tuple(passes), tuple(iterations),
                       checked, retimed)


# ---------------------------------------------------------------------------
# segments and programs
# ---------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class _SpanOutcome:
    """What the planner of one rest-to-rest piece found: the profile, its status and
    message, the smallest achievable error (``INFEASIBLE``), the kinematic and
    jerk-limited cycle times, s, the report, and the profile before the retime (when
    the answer is a retimed profile)."""

    profile: TimedProfile
    status: ResultStatus
    message: str
    min_achievable: float | None
    kinematic_s: float
    jerk_limited_s: float
    report: PieceReport
    unretimed: TimedProfile | None = None


def _past(deadline: float | None) -> bool:
    return deadline is not None and time.perf_counter() > deadline


@dataclass(eq=False)
class _Work:
    """Samples checked so far on one piece (each check costs one evaluation of the
    curve, the differences and the NARX: the planner's work measure)."""

    samples: int = 0


def _slowed_that_holds(
    curve: Path, profile: TimedProfile, limits: MachineLimits, model: Any, bound: ContourBound,
    work: _Work, *, known: dict[str, float] | None = None,
    deadline: float | None = None, settings: PlannerSettings = DEFAULT_SETTINGS,
) -> tuple[float, TimedProfile] | None:
    """The fastest uniform slow-down of ``profile`` found to hold, ``(factor, profile)``.

    The fallback of a segment whose first passes all stalled: lowering the cap
    where the error is too large did not help (a glitch the model predicts
    however slowly that place is passed), but slowing the whole motion may (the
    model's errors are neither monotonic in speed nor local). ``settings.probe_factors``
    from the fastest down, then ``settings.override_bisections`` bisections (in log
    factor) between the first that holds and the faster one that did not (1 for
    the fastest: ``profile`` itself fails). Slowing ``s(t)`` by ``f`` scales
    velocity, acceleration and jerk by ``f``, ``f**2``, ``f**3``: the limits
    still hold, and are checked again. ``None`` if no factor holds (or the
    ``deadline`` passed before one did; the bisection stops at it). Factors that
    ``known`` (:func:`slow_motion_probe` of this same ``profile``) found above
    the target are not tried again; each check adds its samples to ``work``.
    """
    known = {} if known is None else known
    target_mm = bound.target_mm

    def holds(f: float) -> TimedProfile | None:
        if known.get(f"{f:g}", 0.0) > target_mm:
            return None
        slowed = time_scaled(profile, f)
        work.samples += slowed.s_mm.size
        return slowed if _holds(check_profile(curve, slowed, limits, model), bound,
                                settings) else None

    fails = 1.0
    for f in sorted(settings.probe_factors, reverse=True):
        if _past(deadline):
            return None
        slowed = holds(f)
        if slowed is None:
            fails = f
            continue
        best = (f, slowed)
        lo, hi = math.log(f), math.log(fails)
        for _ in range(settings.override_bisections):
            if _past(deadline):
                break
            mid = 0.5 * (lo + hi)
            faster = holds(math.exp(mid))
            if faster is None:
                hi = mid
            else:
                lo = mid
                best = (math.exp(mid), faster)
        return best
    return None


def _retime_report(retimed: Retimed) -> RetimeReport:
    return RetimeReport(retimed.rounds, retimed.checks, retimed.before_s)


def _optimize_span(
    curve: Path, bound: ContourBound, limits: MachineLimits, model: Any,
    deadline: float | None, planner: str = PLANNER_DEFAULT,
    solver: str = "ipopt", settings: PlannerSettings = DEFAULT_SETTINGS,
    ocp_options: Any = None,
) -> _SpanOutcome:
    """One rest-to-rest piece: the heuristic (:func:`_heuristic_span`), then with
    planner ``"nlp"`` the OCP from its profile (:func:`_ocp_span`)."""
    out = _heuristic_span(curve, bound, limits, model, deadline, settings)
    if planner != "nlp":
        return _with_planner(out, PlannerReport(PlannerCode.ASKED_FOR, "asked for"))
    if out.status is not ResultStatus.OK:
        return _with_planner(out, PlannerReport(
            PlannerCode.NO_WARM_START, f"no warm start: the heuristic ended {out.status}"))
    return _ocp_span(curve, bound, limits, model, out, deadline, solver, settings,
                     ocp_options)


def _with_planner_reason(result: SegmentResult, code: PlannerCode, reason: str
                         ) -> SegmentResult:
    """``result`` (the heuristic's) with every piece's planner report saying ``code`` and
    ``reason`` instead (and the segment's aggregate of them)."""
    st = result.stages

    def piece(p: PieceReport | None) -> PieceReport | None:
        if p is None:
            return None
        heur = None if p.planner is None else p.planner.heuristic_cycle_time_s
        return dataclasses.replace(p, planner=PlannerReport(code, reason, heur))

    pieces = None if st.pieces is None else tuple(piece(p) for p in st.pieces)
    st = dataclasses.replace(st, piece=piece(st.piece), pieces=pieces)  # type: ignore[arg-type]
    if pieces is not None:
        st = dataclasses.replace(st, planner=JoinedPlannerReport.of(
            [None if p is None else p.planner for p in pieces]))
    return dataclasses.replace(result, stages=st)


def _with_planner(out: _SpanOutcome, report: PlannerReport, **changes: Any) -> _SpanOutcome:
    """``out`` with ``report`` as its piece's planner report (and ``changes``)."""
    return dataclasses.replace(out, report=dataclasses.replace(out.report, planner=report),
                               **changes)


def _ocp_span(curve: Path, bound: ContourBound, limits: MachineLimits, model: Any,
              out: _SpanOutcome, deadline: float | None, solver: str,
              settings: PlannerSettings = DEFAULT_SETTINGS,
              ocp_options: Any = None) -> _SpanOutcome:
    """The heuristic's outcome, or the OCP's profile where it is shorter and holds.

    ``ocp_options`` (an :class:`~optimizer.planning.ocp.OcpOptions`; default
    ``OcpOptions(solver=solver)``) must name the same solver as ``solver``.

    The OCP runs up to ``ocp_options.passes`` times: pass 1 from the heuristic's
    profile ``P_0``, pass ``k + 1`` from pass ``k``'s profile ``P_k`` run at
    ``ocp_options.pass_speed`` times its speed (:func:`_next_warm_start`; warm start
    and terminal feed table of :func:`~optimizer.planning.ocp.plan_ocp`) while ``P_k``
    holds the check, ``T(P_k) < T(P_{k-1})`` and ``1 - T(P_k) / T(P_{k-1})`` exceeds
    ``ocp_options.pass_gain``. The answer is the last ``P_k`` that held and was
    shorter (``P_0`` when none was).

    The piece's :class:`~optimizer.planning.reports.PlannerReport` says what planned it
    (:class:`~optimizer.planning.reports.PlannerCode`, with the reason), the solver, its
    iterations, whether it converged, the largest dual infeasibility and constraint
    violation, the CPU time and the heuristic's cycle time, and with more than one
    pass allowed each pass (:class:`~optimizer.planning.reports.PassReport`).
    """
    from optimizer.planning.ocp import OcpOptions

    if ocp_options is None:
        ocp_options = OcpOptions(solver=solver)
    elif ocp_options.solver != solver:
        raise ProfileError(f"ocp_options.solver {ocp_options.solver!r} differs from solver "
                           f"{solver!r}", field="ocp_options")
    heuristic_s = out.profile.duration_s
    if not all(hasattr(reg, "module_") for reg in (model.x, model.y)):
        return _with_planner(out, PlannerReport(
            PlannerCode.NO_CASADI_EXPORT,
            "the NLP needs NARX networks with a CasADi export (model.x/y have no module_)",
            heuristic_cycle_time_s=heuristic_s))
    kept: tuple[PlannerReport, TimedProfile] | None = None
    runs: list[PlannerReport] = []
    passes: list[PassReport] = []
    warm = out.profile
    for k in range(ocp_options.passes):
        if k and _past(deadline):
            break
        beat = out.profile.duration_s if kept is None else kept[1].duration_s
        ran, prof, outcome, out = _ocp_pass(curve, bound, limits, model, out, warm, beat,
                                            deadline, solver, settings, ocp_options)
        runs.append(ran)
        passes.append(PassReport(None if prof is None else prof.duration_s, outcome,
                                 float(ran.cpu_s or 0.0), int(ran.iterations or 0),
                                 ran.reason))
        if outcome != "shorter" or prof is None:
            break
        kept = (ran, prof)
        if 1.0 - prof.duration_s / beat <= ocp_options.pass_gain:
            break
        if k + 1 < ocp_options.passes:
            warm = _next_warm_start(prof, ocp_options.pass_speed)
    base = runs[0] if kept is None else kept[0]
    report = base
    if len(runs) > 1:
        split = _sum_parts(r.solver_cpu_s for r in runs)
        report = dataclasses.replace(
            base, iterations=sum(r.iterations or 0 for r in runs),
            cpu_s=sum(r.cpu_s or 0.0 for r in runs),
            build_cpu_s=sum(r.build_cpu_s or 0.0 for r in runs),
            windows=sum(r.windows or 0 for r in runs), solver_cpu_s=split or None)
    if ocp_options.passes > 1:
        report = dataclasses.replace(report, passes=tuple(passes))
    if kept is None:
        return _with_planner(out, report)
    return _with_planner(out, report, profile=kept[1], unretimed=None)


def _next_warm_start(prof: TimedProfile, speed: float) -> TimedProfile:
    """The warm start of the pass after the one that planned ``prof``: ``prof`` run at
    ``speed`` times its speed (:func:`time_scaled`).

    The warm start is also the OCP's terminal feed table, the smallest feed and
    ``min(0, acceleration)`` of the warm start over each terminal node's cell; an
    answer of the OCP runs on that table's edge, and slowing it gives the windows'
    terminal sets room around it. The slowed profile is not checked: it only guides
    the windows (the resampling of :func:`time_scaled` can put its jerk a little over
    the answer's), and the pass's answer is checked as every pass's is."""
    return prof if speed == 1.0 else time_scaled(prof, speed)


def _ocp_pass(curve: Path, bound: ContourBound, limits: MachineLimits, model: Any,
              out: _SpanOutcome, warm: TimedProfile, beat: float, deadline: float | None,
              solver: str, settings: PlannerSettings, ocp_options: Any,
              ) -> tuple[PlannerReport, TimedProfile | None, str, _SpanOutcome]:
    """One OCP pass from ``warm``: its planner report (``code`` :attr:`PlannerCode.NLP`
    when its profile holds the check and is shorter than ``beat``, s), the profile (``None``
    when the OCP returned none), the :class:`~optimizer.planning.reports.PassReport`
    outcome, and ``out`` with the checked samples counted."""
    from optimizer.planning.ocp import OcpStatus, plan_ocp

    try:
        res = plan_ocp(curve, limits, model, bound.target_mm, warm,
                       options=ocp_options, deadline=deadline)
        if (res.status is OcpStatus.FAILED and ocp_options.rescue_no_reversal
                and not ocp_options.no_reversal and not _past(deadline)):
            res = _summed(res, plan_ocp(
                curve, limits, model, bound.target_mm, warm, deadline=deadline,
                options=dataclasses.replace(ocp_options, no_reversal=True)))
    except RuntimeError as exc:  # CasADi refuses a problem (e.g. bounds it finds ill-posed)
        logger.warning("the NLP raised: %s", exc)
        first = str(exc).strip().splitlines()[-1] if str(exc).strip() else type(exc).__name__
        return PlannerReport(PlannerCode.NLP_FAILED, f"the NLP raised: {first[:200]}",
                             out.profile.duration_s, solver=solver), None, "failed", out
    ran = PlannerReport(PlannerCode.NLP, None, out.profile.duration_s, solver=res.solver,
                        iterations=res.iterations, converged=res.converged,
                        max_dual_infeasibility=res.max_dual_infeasibility,
                        max_constraint_violation=res.max_constraint_violation,
                        cpu_s=res.cpu_s, build_cpu_s=res.build_cpu_s,
                        windows=len(res.windows),
                        solver_cpu_s=res.extra.get("solver_cpu_s"),
                        windows_followed=res.extra.get("followed_windows"),
                        windows_guarded=res.extra.get("reversal_guards_kept"))
    if res.status is not OcpStatus.OK or res.profile is None:
        return dataclasses.replace(
            ran, code=PlannerCode.NLP_FAILED, reason=f"the NLP {res.status}: {res.message}"
        ), None, "failed", out
    check = check_profile(curve, res.profile, limits, model)
    out = dataclasses.replace(out, report=dataclasses.replace(
        out.report, samples_checked=(out.report.samples_checked or 0) + res.profile.s_mm.size))
    ran = dataclasses.replace(ran, nlp_cycle_time_s=res.profile.duration_s)
    if not _holds(check, bound, settings):
        return dataclasses.replace(ran, code=PlannerCode.CHECK_FAILED, reason=(
            f"the NLP's profile fails the check (limit ratio {check.worst:.4f}, "
            f"predicted {check.max_contour_error_mm:.4g} mm)")), res.profile, \
            "check failed", out
    if res.profile.duration_s >= beat:
        return dataclasses.replace(
            ran, code=PlannerCode.NOT_FASTER, reason="the NLP did not beat its warm start"
        ), res.profile, "not faster", out
    return ran, res.profile, "shorter", out


def _sum_parts(splits: Any) -> dict[str, float]:
    """CPU times by part (dicts, or None) summed part by part."""
    total: dict[str, float] = {}
    for split in splits:
        for part, v in (split or {}).items():
            total[part] = total.get(part, 0.0) + v
    return total


def _summed(first: Any, again: Any) -> Any:
    """The OCP's result planned again (``again``, with the no-reversal row) after ``first``
    failed: ``again``'s status and profile, both runs' iterations, CPU times and solver
    CPU by part summed, the largest infeasibilities, both messages."""
    split = _sum_parts(r.extra.get("solver_cpu_s") for r in (first, again))

    def most(a: float | None, b: float | None) -> float | None:
        return a if b is None else b if a is None else max(a, b)

    return dataclasses.replace(
        again, iterations=first.iterations + again.iterations,
        cpu_s=first.cpu_s + again.cpu_s, build_cpu_s=first.build_cpu_s + again.build_cpu_s,
        max_dual_infeasibility=most(first.max_dual_infeasibility,
                                    again.max_dual_infeasibility),
        max_constraint_violation=most(first.max_constraint_violation,
                                      again.max_constraint_violation),
        message=(f"{again.message}; " if again.message else "")
        + f"planned again with the no-reversal row after: {first.message}",
        extra={**again.extra, "solver_cpu_s": split})


def _heuristic_span(
    curve: Path, bound: ContourBound, limits: MachineLimits, model: Any,
    deadline: float | None, settings: PlannerSettings = DEFAULT_SETTINGS,
) -> _SpanOutcome:
    """The heuristic planner of one rest-to-rest piece.

    The kinematic baseline, the jerk-limited profile (:func:`jerk_limited_profile`),
    and, unless that already holds ``bound`` (or the margin leaves nothing, or the
    deadline passed), the contour passes (:func:`_contour_span`).
    """
    target = bound.target_mm
    base = kinematic_baseline(curve, limits, settings=settings)
    rep = PieceReport(toppra_solve_time_s=base.solve_time_s,
                      grid_points=int(base.s_grid_mm.size))
    remaining = None if deadline is None else max(0.0, deadline - time.perf_counter())
    try:
        jl = jerk_limited_profile(curve, limits, base, time_limit_s=remaining,
                                  settings=settings)
    except JerkLimitFailed as err:
        # Never a silent violation: the profile is returned only with this status.
        assert err.profile is not None
        return _SpanOutcome(err.profile, ResultStatus.SOLVER_FAILED,
                            f"{err}; the profile violates the limits, do not run it", None,
                            base.cycle_time_s, math.nan,
                            dataclasses.replace(rep, samples_checked=err.samples_checked))
    jl_profile = jl.profile
    rep = dataclasses.replace(
        rep, jerk_limited_method=jl.method, limit_pass_iterations=tuple(jl.pass_iterations),
        samples_checked=jl.samples_checked,
        retime_jerk_limited=None if jl.retimed is None else _retime_report(jl.retimed))
    if _past(deadline):
        # The budget went into the baselines: the jerk-limited profile respects
        # every axis limit, but its contour error was not checked.
        return _SpanOutcome(jl_profile, ResultStatus.TIME_LIMIT,
                            "time limit reached after the jerk-limited kinematic profile; "
                            "its contour error was not checked against the tolerance",
                            None, base.cycle_time_s, jl_profile.duration_s, rep)
    if target <= 0:
        # what the model predicts slow motion achieves (the jerk-limited profile and its
        # slowed copies): the smallest of them, not a lower bound
        probe = slow_motion_probe(curve, jl_profile, model, settings=settings)
        min_achievable = min(check_profile(curve, jl_profile, None, model).max_contour_error_mm,
                             *probe.values())
        rep = dataclasses.replace(rep, slow_motion_probe_mm=probe, samples_checked=(
            jl.samples_checked + jl_profile.s_mm.size
            + sum(scaled_samples(jl_profile, float(f)) for f in probe)))
        return _SpanOutcome(jl_profile, ResultStatus.INFEASIBLE,
                            f"tolerance {bound.tolerance_mm} mm is not larger than the model "
                            f"margin {bound.margin_mm:.4g} mm", min_achievable, base.cycle_time_s,
                            jl_profile.duration_s, rep)
    jl_pred = check_profile(curve, jl_profile, limits, model)
    rep = dataclasses.replace(rep, samples_checked=jl.samples_checked + jl_profile.s_mm.size,
                              jerk_limited_predicted_max_mm=jl_pred.max_contour_error_mm)
    if _holds(jl_pred, bound, settings):
        # The jerk-limited optimum already holds the tolerance: nothing is faster.
        return _SpanOutcome(jl_profile, ResultStatus.OK, "", None, base.cycle_time_s,
                            jl_profile.duration_s,
                            dataclasses.replace(rep, contour_constraint="inactive"),
                            None if jl.method != "first_pass" or jl.retimed is None
                            else jl.retimed.original)
    return _contour_span(curve, limits, model, bound, base, jl, jl_pred, rep, deadline,
                         settings)


@dataclass(eq=False)
class _Prober:
    """The slow-motion probe of each filter width's start, asked by a contour pass that is
    slow to hold (:func:`first_pass`'s ``hopeless``).

    A width after one whose probe found the tolerance hopeless takes that verdict
    without a probe of its own (slowed down 4..20x, the widths' starts are alike).
    ``probed`` holds ``(start, probe)`` of every probe made; ``reported`` the probe of
    the jerk-limited profile's width (the one the report shows).
    """

    curve: Path
    model: Any
    target: float
    jl_profile: TimedProfile
    jl_pred: Check
    jl_fraction: float
    work: _Work
    settings: PlannerSettings
    probed: list[tuple[TimedProfile, dict[str, float]]] = field(default_factory=list)
    verdicts: list[bool] = field(default_factory=list)
    reported: dict[str, float] | None = None

    def hopeless(self, start: TimedProfile, fraction: float) -> bool:
        """Whether even slow motion of ``start`` stays above ``probe_hopeless`` times the
        target (probed only when ``start`` itself is above the target)."""
        if any(self.verdicts):
            return True
        hopeless_mm = self.settings.probe_hopeless * self.target
        start_max = (self.jl_pred if start is self.jl_profile
                     else check_profile(self.curve, start, None, self.model)
                     ).max_contour_error_mm
        probe = ({} if start_max <= self.target
                 else slow_motion_probe(self.curve, start, self.model, hopeless_mm,
                                        settings=self.settings))
        self.work.samples += (0 if start is self.jl_profile else start.s_mm.size) + sum(
            scaled_samples(start, float(f)) for f in probe)
        if fraction == self.jl_fraction:
            self.reported = probe
        self.probed.append((start, probe))
        self.verdicts.append(bool(probe) and min(probe.values()) > hopeless_mm)
        return self.verdicts[-1]


def _contour_runs(curve: Path, limits: MachineLimits, model: Any, target: float,
                  base: KinematicBaseline, jl: JerkLimited, prober: _Prober,
                  deadline: float | None, settings: PlannerSettings
                  ) -> tuple[list[tuple[float, FirstPass]], CreepReport | None]:
    """The contour passes: one per filter width, each from its own limit-only cap (the
    jerk-limited profile's width first), and the restart of one that crept.

    A pass that has not held after ``probe_iterations`` and has not come within
    ``probe_hopeless`` times the target asks the slow-motion probe (``prober``), and
    ends if even slow motion stays far above the target (once a pass held, the
    tolerance is not hopeless: no probe). When the fastest pass that held cut for the
    contour error ``creep_iterations`` times or more before it held (feed cut after
    feed cut the error barely fell: a band of feeds where friction keeps it up), it is
    run again with repairs aimed at ``creep_target_fraction`` of the target, which cut
    past such a band; the refinement raises back where there is slack, and the
    restart's profile holds the real target a fortiori.
    """
    candidates = sorted(jl.first_passes
                        or ((jl.window_fraction, jl.profile, jl.feed_cap_mm_s),),
                        key=lambda c: c[0] != jl.window_fraction)
    runs: list[tuple[float, FirstPass]] = []
    for fraction, start, cap0 in candidates:
        if runs and _past(deadline):
            break

        def hopeless(start: TimedProfile = start, fraction: float = fraction) -> bool:
            return prober.hopeless(start, fraction)

        runs.append((fraction, first_pass(
            curve, limits, base, model=model, target_mm=target, deadline=deadline,
            initial_cap_mm_s=cap0, window_fraction=fraction,
            hopeless=None if any(r.profile is not None for _, r in runs) else hopeless,
            settings=settings)))
    held = [(f, r) for f, r in runs if r.profile is not None]
    creep = None
    if held and not _past(deadline):
        fraction, fp = min(held, key=lambda fr: fr[1].profile.duration_s)  # type: ignore[union-attr]
        if fp.contour_repairs >= settings.creep_iterations:
            cap0 = next(c for f, _, c in candidates if f == fraction)
            harder = first_pass(curve, limits, base, model=model,
                                target_mm=settings.creep_target_fraction * target,
                                deadline=deadline, initial_cap_mm_s=cap0,
                                window_fraction=fraction, settings=settings)
            creep = CreepReport(
                fp.contour_repairs, fp.profile.duration_s,  # type: ignore[union-attr]
                None if harder.profile is None else harder.profile.duration_s)
            runs.append((fraction, harder))
    return runs, creep


def _contour_span(curve: Path, limits: MachineLimits, model: Any, bound: ContourBound,
                  base: KinematicBaseline, jl: JerkLimited, jl_pred: Check, rep: PieceReport,
                  deadline: float | None, settings: PlannerSettings) -> _SpanOutcome:
    """The contour passes of a piece whose jerk-limited profile breaks the target, and
    the answer: the fastest pass that held, retimed (:func:`optimizer.planning.retime.speed_up`);
    else a uniform override that holds (:func:`_slowed_that_holds`); else the closest
    profile, ``INFEASIBLE`` or ``TIME_LIMIT``."""
    assert rep.samples_checked is not None
    target = bound.target_mm
    work = _Work(rep.samples_checked)
    jl_profile = jl.profile
    prober = _Prober(curve, model, target, jl_profile, jl_pred, jl.window_fraction, work,
                     settings)
    runs, creep = _contour_runs(curve, limits, model, target, base, jl, prober, deadline,
                                settings)
    held = [(f, r) for f, r in runs if r.profile is not None]
    if not held and not prober.probed and not _past(deadline):
        # every pass ended (stalled) before it asked: what slow motion achieves still
        # belongs in the report
        prober.hopeless(jl_profile, jl.window_fraction)
    work.samples += sum(r.samples_checked for _, r in runs)
    fraction, fp = (min(held, key=lambda fr: fr[1].profile.duration_s) if held  # type: ignore[union-attr]
                    else min(runs, key=lambda fr: fr[1].best_max_contour_mm))
    rep = dataclasses.replace(rep, creep_restart=creep,
                              contour_pass_iterations=tuple(r.iterations for _, r in runs),
                              first_pass_iterations=fp.iterations, jerk_window_fraction=fraction)

    def done(profile: TimedProfile, status: ResultStatus, message: str,
             min_achievable: float | None = None, unretimed: TimedProfile | None = None,
             **fields: Any) -> _SpanOutcome:
        report = dataclasses.replace(rep, samples_checked=work.samples,
                                     slow_motion_probe_mm=prober.reported, **fields)
        return _SpanOutcome(profile, status, message, min_achievable, base.cycle_time_s,
                            jl_profile.duration_s, report, unretimed)

    if fp.profile is not None:
        retimed = speed_up(curve, fp.profile, limits, model=model, bound=bound,
                           deadline=deadline, settings=settings)
        work.samples += retimed.samples_checked
        return done(retimed.profile, ResultStatus.OK, "", unretimed=retimed.original,
                    first_pass_cycle_time_s=fp.profile.duration_s,
                    retime_contour=_retime_report(retimed))
    if not _past(deadline):
        # Slowed as a whole: the jerk-limited profile, then any other width's start whose
        # probe found a factor within the target (a probe checks no limits, but a slowed
        # copy keeps them).
        known = {id(s): p for s, p in prober.probed}
        starts = [jl_profile, *(s for s, p in prober.probed if s is not jl_profile
                                and p and min(p.values()) <= target)]
        for start in starts:
            slowed = _slowed_that_holds(curve, start, limits, model, bound, work,
                                        known=known.get(id(start)), deadline=deadline,
                                        settings=settings)
            if slowed is None:
                continue
            factor, profile = slowed
            what = ("the jerk-limited profile" if start is jl_profile
                    else "a jerk-limited profile of another filter width")
            return done(profile, ResultStatus.OK,
                        f"no local slow-down held the tolerance; {what} at {factor:.3g} of "
                        f"its speed does (a uniform feed override)",
                        uniform_override=factor, first_pass_cycle_time_s=profile.duration_s)
    timed_out = deadline is not None and time.perf_counter() > deadline
    stalled = all(r.stalled for _, r in runs)
    probe_values = [v for _, probe in prober.probed for v in probe.values()]
    min_achievable = min([*(r.best_max_contour_mm for _, r in runs), *probe_values])
    # Infeasible only on the model's word: a probe within the target means a slowed
    # copy holds, and the fallback above finds it unless the deadline cut it short.
    reachable = min_achievable <= target
    status = ResultStatus.TIME_LIMIT if (timed_out and not stalled) or reachable \
        else ResultStatus.INFEASIBLE
    message = (
        f"the model predicts at best {min_achievable:.4g} mm max contour error on "
        f"this segment; the tolerance minus margin is {target:.4g} mm"
        if status is ResultStatus.INFEASIBLE
        else "time limit reached before the first pass held the tolerance"
        + (f" (the model predicts {min_achievable:.4g} mm reachable by slowing the "
           f"whole segment)" if reachable else "")
    )
    return done(fp.best_profile if fp.best_profile is not None else jl_profile, status,
                message, min_achievable)


def _pieces(curve: Path, corners: np.ndarray) -> list[tuple[float, Path]]:
    """``(s0, piece)`` of the rest-to-rest pieces between interior ``corners`` (the curve itself
    when there are none)."""
    bounds = np.concatenate([[0.0], corners, [float(curve.length)]])
    if bounds.size == 2:
        return [(0.0, curve)]
    return [(float(s0), SubPath(curve, s0, s1))
            for s0, s1 in zip(bounds[:-1], bounds[1:], strict=True)]


def _join(pieces: list[tuple[float, TimedProfile]], dwell_samples: int) -> TimedProfile:
    """Concatenate rest-to-rest span profiles (offset by their ``s0``) with dwells."""
    T = pieces[0][1].sample_period_s
    parts = []
    for k, (s0, prof) in enumerate(pieces):
        s = prof.s_mm + s0
        parts.append(s if k == 0 else s[1:])
        if k < len(pieces) - 1:
            parts.append(np.full(dwell_samples, s[-1]))
    return TimedProfile(T, np.concatenate(parts))


def jerk_limited_segment(curve: Path, limits: MachineLimits,
                         settings: PlannerSettings = DEFAULT_SETTINGS) -> TimedProfile:
    """The jerk-limited kinematic profile of a whole segment, interior corners as stops.

    What :func:`optimize_segment` reports as the jerk-limited baseline: each
    rest-to-rest piece between corners (:func:`optimizer.geometry.corners.corner_arc_lengths`)
    gets :func:`jerk_limited_profile`, joined by a dwell of ``settings.corner_dwell_s``.

    Raises
    ------
    JerkLimitFailed
        A piece has no profile within the limits.
    """
    pieces = [(s0, jerk_limited_profile(span, limits, settings=settings).profile)
              for s0, span in _pieces(curve, corner_arc_lengths(curve))]
    T = pieces[0][1].sample_period_s
    return _join(pieces, int(round(settings.corner_dwell_s / T)))


@dataclass(frozen=True, eq=False)
class _Joined:
    """The pieces' profiles joined: the profile, its prediction, the pieces put back to
    their profile before the retime, and the samples of the joined checks."""

    profile: TimedProfile
    predicted: PredictedErrors
    unretimed: tuple[int, ...]
    samples_checked: int


def _join_checked(curve: Path, outcomes: list[tuple[float, _SpanOutcome]], model: Any,
                  target: float, dwell: int, ok: bool) -> _Joined:
    """Join the pieces' profiles and predict the whole; while the prediction breaks
    ``target`` across a corner stop (and the pieces are ``ok``), put a piece back to its
    profile before the retime.

    An error carried across a corner stop: the model's state at the end of a piece
    enters the next. A retimed piece stops harder than its first pass did: the piece
    before the place (then the piece itself) goes back to its profile before the retime.
    """
    chosen = [o.profile for _, o in outcomes]
    profile = _join([(s0, p) for (s0, _), p in zip(outcomes, chosen, strict=True)], dwell)
    predicted = check_profile(curve, profile, None, model).predicted()
    checked = profile.s_mm.size
    fallbacks = []
    while ok and len(outcomes) > 1 and predicted.max_contour_error_mm > target * (1 + 1e-9):
        k = int(np.argmax(np.abs(predicted.contour_mm)))
        ends = np.cumsum([p.n_samples - 1 + dwell for p in chosen])
        here = int(np.searchsorted(ends, k))
        back = next((i for i in (here - 1, here) if 0 <= i < len(chosen)
                     and outcomes[i][1].unretimed is not None
                     and chosen[i] is not outcomes[i][1].unretimed), None)
        if back is None:
            break
        chosen[back] = outcomes[back][1].unretimed  # type: ignore[assignment]
        fallbacks.append(back)
        profile = _join([(s0, p) for (s0, _), p in zip(outcomes, chosen, strict=True)], dwell)
        predicted = check_profile(curve, profile, None, model).predicted()
        checked += profile.s_mm.size
    return _Joined(profile, predicted, tuple(fallbacks), checked)


def optimize_segment(
    curve: Path,
    tolerance_mm: float,
    limits: MachineLimits = MachineLimits(),  # noqa: B008  (frozen, immutable)
    model: Any = None,
    *,
    margin_mm: float | None = None,
    time_limit_s: float | None = None,
    index: int = 0,
    source_line: int | None = None,
    planner: str = PLANNER_DEFAULT,
    solver: str = "ipopt",
    settings: PlannerSettings = DEFAULT_SETTINGS,
    ocp_options: Any = None,
) -> SegmentResult:
    """Fastest profile along one segment (rest to rest) within the contour tolerance.

    A segment with interior corners (:func:`optimizer.geometry.corners.corner_arc_lengths`) is
    planned as rest-to-rest pieces joined by a dwell of ``settings.corner_dwell_s``; the
    prediction of the joined profile is checked as a whole (:func:`_join_checked`).

    Parameters
    ----------
    curve : Path
        Usually an :class:`optimizer.geometry.nurbs.Nurbs` (corner detection needs its knots).
    tolerance_mm : float
        Bound on the contour error, mm, > 0.
    limits : MachineLimits
    model : models.narx.MachineModel, optional
        Default: :func:`load_default_model`.
    margin_mm : float, optional
        Kept inside the tolerance for the model's error; default
        :func:`model_margin_mm`.
    time_limit_s : float, optional
        Wall-clock budget of this segment, s.
    planner : {"heuristic", "nlp"}
        ``"nlp"``: each piece is planned again by :func:`optimizer.planning.ocp.plan_ocp` from
        the heuristic's profile, kept where shorter and it holds (the piece's
        :class:`~optimizer.planning.reports.PlannerReport` says which planned it and why).
    solver : {"ipopt", "fatrop"}
        The NLP's solver.
    settings : PlannerSettings
    ocp_options : optimizer.planning.ocp.OcpOptions, optional
        The OCP's shape and solver settings (default ``OcpOptions(solver=solver)``); its
        ``solver`` must be ``solver``.
    """
    if planner not in PLANNERS:
        raise ProfileError(f"must be one of {PLANNERS}, got {planner!r}", field="planner")
    if not (isinstance(tolerance_mm, int | float) and math.isfinite(tolerance_mm)
            and tolerance_mm > 0):
        raise ProfileError(f"must be a number > 0, got {tolerance_mm!r}", field="tolerance_mm")
    t0 = time.perf_counter()
    deadline = None if time_limit_s is None else t0 + time_limit_s
    model = load_default_model() if model is None else model
    margin = model_margin_mm(model) if margin_mm is None else float(margin_mm)
    bound = ContourBound(tolerance_mm, margin)
    target = bound.target_mm
    corners = corner_arc_lengths(curve)
    outcomes = [(s0, _optimize_span(span, bound, limits, model, deadline, planner, solver,
                                    settings, ocp_options))
                for s0, span in _pieces(curve, corners)]
    T = outcomes[0][1].profile.sample_period_s
    dwell = int(round(settings.corner_dwell_s / T))
    worst = max((o for _, o in outcomes), key=lambda o: o.status.severity)
    status, message = worst.status, worst.message
    mins = [o.min_achievable for _, o in outcomes if o.min_achievable is not None]
    min_achievable = max(mins) if mins else None
    joined = _join_checked(curve, outcomes, model, target, dwell, status is ResultStatus.OK)
    profile, predicted = joined.profile, joined.predicted
    if status is ResultStatus.OK and predicted.max_contour_error_mm > target * (1 + 1e-9):
        # Only possible across a corner stop (errors carried over the dwell).
        status = ResultStatus.INFEASIBLE
        min_achievable = predicted.max_contour_error_mm
        message = (f"predicted {predicted.max_contour_error_mm:.4g} mm across a corner stop "
                   f"exceeds the tolerance minus margin {target:.4g} mm")
    reports = [o.report for _, o in outcomes]
    report = SegmentReport(
        piece=reports[0] if len(reports) == 1 else None,
        pieces=None if len(reports) == 1 else tuple(reports),
        planner=None if len(reports) == 1 else JoinedPlannerReport.of(
            [r.planner for r in reports]),
        # the segment's work: its pieces' checks and the check of the joined profile
        samples_checked=joined.samples_checked + sum(r.samples_checked or 0 for r in reports),
        unretimed_pieces=joined.unretimed or None,
        margin_source="card" if margin_mm is None else "given",
        corners_mm=tuple(corners.tolist()))
    kin = float(sum(o.kinematic_s for _, o in outcomes))
    jl = float(sum(o.jerk_limited_s for _, o in outcomes)) + dwell * T * (len(outcomes) - 1)
    return SegmentResult(
        index=index,
        status=status,
        cycle_time_s=profile.duration_s,
        solve_time_s=time.perf_counter() - t0,
        tolerance_mm=float(tolerance_mm),
        margin_mm=margin,
        baseline=BaselineTimes(kin, jl if math.isfinite(jl) else None),
        predicted=predicted,
        profile=ResultProfile.from_profile(curve, profile),
        limits=limits,
        source_line=source_line,
        message=message,
        min_achievable_contour_error_mm=min_achievable,
        stages=report,
    )


def optimize_program(
    program: Any,
    tolerance_mm: float,
    limits: MachineLimits = MachineLimits(),  # noqa: B008  (frozen, immutable)
    model: Any = None,
    time_limit_s: float | None = None,
    *,
    margin_mm: float | None = None,
    programmed_feed: bool = False,
    join: bool = False,
    path_tolerance_mm: float | None = None,
    corner_deg: float | None = None,
    progress: Callable[[float], None] | None = None,
    planner: str = PLANNER_DEFAULT,
    solver: str = "ipopt",
    settings: PlannerSettings = DEFAULT_SETTINGS,
    ocp_options: Any = None,
) -> ProgramResult:
    """Optimize every cutting segment of ``program`` (rest to rest) within ``tolerance_mm``.

    Parameters
    ----------
    program : optimizer.toolpath.program.Program
    tolerance_mm : float
        Contour tolerance, mm.
    limits : MachineLimits
    model : models.narx.MachineModel, optional
        Default: the shipped default model.
    time_limit_s : float, optional
        Wall-clock budget for the whole program: each segment gets the time left
        in proportion to its share of the length left, so what a segment leaves
        unused goes to the ones after it.
    programmed_feed : bool
        Cap each segment's feed at its programmed feed (``Segment.feed_mm_min``, the
        ``F`` word in effect), where it has one, as well as at ``limits.feed_max_mm_s``.
        Off by default: the optimizer's feed is limited by the machine and the
        tolerance, not by a feed chosen without them.
    join : bool
        Plan every cutting run (blocks joined end to start, no rapid between) as one
        path (:func:`optimizer.planning.chains.join_program`): one result segment per run,
        its ``path`` the planned curve, planned within ``tolerance_mm`` minus its
        certified deviation from the program as written.
    path_tolerance_mm, corner_deg : float, optional
        With ``join``: the path's share of the tolerance (default chosen per run)
        and the sharpest turn that is not a corner (default
        :data:`optimizer.planning.chains.CORNER_DEG`).
    progress : callable, optional
        Called with the fraction (0..1) of the program's length planned so far.
    planner, solver : str
        See :func:`optimize_segment`.
    settings : PlannerSettings
        The planner's tuning constants.
    ocp_options : optimizer.planning.ocp.OcpOptions, optional
        See :func:`optimize_segment`.
    """
    t0 = time.perf_counter()
    model = load_default_model() if model is None else model
    fits: tuple[Any, ...] = ()
    if join:
        from optimizer.planning import chains

        margin = model_margin_mm(model) if margin_mm is None else float(margin_mm)
        joined = chains.join_program(
            program, ContourBound(tolerance_mm, margin).target_mm,
            path_tolerance_mm=path_tolerance_mm,
            corner_deg=chains.CORNER_DEG if corner_deg is None else corner_deg)
        program, fits = joined.program, joined.fits
    segments = tuple(program.segments)
    lengths = np.array([seg.curve.length for seg in segments], dtype=float)
    length_left = float(lengths.sum())
    results = []
    for i, seg in enumerate(segments):
        budget = None
        if time_limit_s is not None:
            time_left = max(0.0, time_limit_s - (time.perf_counter() - t0))
            budget = time_left * float(lengths[i]) / max(length_left, 1e-12)
        length_left -= float(lengths[i])
        seg_limits = limits
        if programmed_feed and seg.feed_mm_min is not None and seg.feed_mm_min > 0:
            cap = seg.feed_mm_min / 60.0
            if limits.feed_max_mm_s is not None:
                cap = min(cap, limits.feed_max_mm_s)
            seg_limits = dataclasses.replace(limits, feed_max_mm_s=cap)
        fit = fits[i] if fits else None

        def plan(curve: Path, tol: float, budget: float | None = budget,
                 seg_limits: MachineLimits = seg_limits, i: int = i,
                 line: int | None = seg.source_line, planner: str = planner
                 ) -> SegmentResult:
            return optimize_segment(curve, tol, seg_limits, model, margin_mm=margin_mm,
                                    time_limit_s=budget, index=i, source_line=line,
                                    planner=planner, solver=solver, settings=settings,
                                    ocp_options=ocp_options)

        if fit is None:
            result = plan(seg.curve, tolerance_mm)
        else:
            from optimizer.planning.chains import plan_joined

            compare, final = _fit_planners(plan) if planner == "nlp" else (plan, None)
            result = plan_joined(joined, i, tolerance_mm, compare,
                                 chosen=path_tolerance_mm is not None, time_limit_s=budget,
                                 final=final)
        results.append(result)
        if progress is not None:
            progress(1.0 - length_left / max(float(lengths.sum()), 1e-12))
    return ProgramResult(tuple(results), float(tolerance_mm), getattr(program, "source", None))


def _fit_planners(plan: Callable[..., SegmentResult]
                  ) -> tuple[Callable[..., SegmentResult], Callable[..., SegmentResult]]:
    """The planners of a joined run's fits with the NLP (``plan``: the segment's planner,
    ``planner`` a keyword): the fits are compared by the heuristic, and the NLP plans
    them after (:func:`optimizer.planning.chains.plan_joined`'s ``final``), answering
    with the heuristic's plan and the reason when no time is left."""

    def compare(curve: Path, tol: float, budget: float | None) -> SegmentResult:
        return plan(curve, tol, budget, planner="heuristic")

    def final(curve: Path, tol: float, budget: float | None,
              compared: SegmentResult | None) -> SegmentResult:
        if compared is not None and budget is not None and budget <= 0.0:
            return _with_planner_reason(
                compared, PlannerCode.NLP_FAILED,
                "the NLP time_limit: the run's time went to comparing its fits")
        return plan(curve, tol, budget)

    return compare, final


def predict_program(
    program: Any, profiles: list[TimedProfile] | tuple[TimedProfile, ...], model: Any = None
) -> list[PredictedErrors]:
    """Predicted errors of one profile per cutting segment of ``program``."""
    segments = tuple(program.segments)
    if len(profiles) != len(segments):
        raise ProfileError(
            f"{len(profiles)} profile(s) for {len(segments)} cutting segment(s)",
            field="profiles",
        )
    model = load_default_model() if model is None else model
    return [predict_errors(seg.curve, prof, model) for seg, prof in zip(segments, profiles,
                                                                         strict=True)]


# Re-exported for callers that time profiles at the command period.
SAMPLE_PERIOD_S = COMMAND_PERIOD_S
