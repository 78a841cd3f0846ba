"""Optimize a whole program: toppra baseline -> first pass -> retime -> NLP polish, per segment.

For each cutting segment, rest to rest:

1. **Kinematic baseline** (:func:`optimizer.baseline.kinematic_baseline`):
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
   error builds up in, around one place every ``FLAG_SPACING_MM`` of each
   flagged run) and the pass repeats. Contour error is not monotonic
   in speed (friction glitches at axis reversals), so the pass never assumes
   that slower is safer: it only accepts a profile the model has checked, and
   declares the tolerance infeasible when lowering the cap no longer helps.
   Once a profile holds, a refinement raises the cap wherever the predicted
   error (without a model: every axis-limit ratio) over the grid point's
   window of influence has slack, puts it back (and leaves it) wherever a raise
   broke a limit or the tolerance, repairs below the cap that held where that
   changes nothing, and keeps the fastest profile that holds
   (``REFINE_ITERATIONS``): lowering alone overshoots by its step, and the
   refinement takes that back. Each try is timed under :func:`sloped_cap` of the cap, so that
   a lowered stretch is braked into and left at half the axis acceleration.
3. **Retime** (:func:`optimizer.retime.speed_up`): the moving average has one
   width for the whole path, set by the largest acceleration swing, so every
   smaller transition (the ramps from and to rest above all) is slower than
   the jerk limit allows, and no cap raise helps there. The profile that held
   is played faster by a smooth time warp wherever its limits and its
   predicted error leave room, checked again like every try. The
   jerk-limited profile (the limit-only pass) gets the same.
4. **NLP polish** (:func:`optimizer.nlp.solve_feedrate`, when that module is
   available): warm-started from the first pass, with the toppra controllable
   set as terminal condition and the contour constraint. Its answer is
   accepted only if it passes the same checks (axis limits by finite
   differences, predicted contour error) and is faster.

The jerk-limited baseline is the NLP without the model; without the NLP it is
the first pass without the contour check (an upper bound on the jerk-limited
optimum), and ``stages["jerk_limited_method"]`` says which. When the
jerk-limited profile already holds the tolerance it is the answer (nothing
is faster).

Details:

- The first pass re-solves the time-optimal feed under each new cap with
  :func:`optimizer.baseline.fast_time_optimal` (toppra's recursion, compiled),
  so an iteration costs milliseconds plus one check of every sample
  (:func:`optimizer.evaluation.check_profile`: one curve evaluation, the
  finite differences, the NARX free runs, the contour estimate; about 310 ns
  per sample): linear in the number of samples.
- A tolerance below what the model predicts even for slow motion (a uniform
  feed override of the jerk-limited profile, :func:`slow_motion_probe`, asked
  by a pass that has not held after ``PROBE_ITERATIONS`` tries and has not come
  within ``PROBE_HOPELESS`` times the target either) ends the pass early (the
  other filter widths' passes take its verdict), ``infeasible`` with the
  smallest predicted error seen (``min_achievable_contour_error_mm``).
- A segment where every pass stalls (lowering the cap around a predicted
  glitch does not remove it) but the jerk-limited profile slowed as a whole
  holds gets that uniform feed override, bisected on the model
  (:func:`_slowed_that_holds`, ``stages["uniform_override"]``), status ``ok``.
- The margin is :func:`model_margin_mm`: ``MARGIN_SIGMAS`` RMS validation
  errors from the model card; the result reports it.
- Interior corners (tangent discontinuities, :func:`corner_arc_lengths`)
  cannot be passed at a non-zero feed under finite jerk: the segment is
  planned as rest-to-rest pieces joined by a short dwell.
- A path feature finer than the planning grid that no feed >= 1 mm/s can pass
  within the limits ends ``solver_failed`` with the place in the message; the
  profile is never silently out of limits.
- The NLP is opt-in for now (``USE_NLP_DEFAULT``, ``use_nlp=True``). Without a
  time limit each NLP call gets a real-time budget (:func:`nlp_budget_s`);
  when it runs out the first pass stands.
"""

from __future__ import annotations

import dataclasses
import importlib
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.ndimage import maximum_filter1d, minimum_filter1d

from models.constants import COMMAND_PERIOD_S
from optimizer.baseline import (
    BaselineFailed,
    KinematicBaseline,
    PathDerivatives,
    fast_time_optimal,
    kinematic_baseline,
)
from optimizer.contour import ErrorModel, PredictedErrors, predict_errors
from optimizer.errors import ProfileError
from optimizer.evaluation import Check, check_profile, limit_ratios
from optimizer.limits import MachineLimits
from optimizer.profile import TimedProfile, axis_setpoints, profile_from_feed_table
from optimizer.result import (
    BaselineTimes,
    ProgramResult,
    ResultProfile,
    ResultStatus,
    SegmentResult,
)
from optimizer.retime import Retimed, speed_up

__all__ = [
    "CurveSpan",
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
    "nlp_budget_s",
    "optimize_program",
    "optimize_segment",
    "predict_program",
    "slow_motion_probe",
    "smooth_profile",
    "time_scaled",
]

logger = logging.getLogger(__name__)

#: Whether the pipeline calls the windowed polish of :mod:`optimizer.nlp` unless told
#: otherwise: off, it is slower than real time (the planner ``"nlp"`` is the OCP).
USE_NLP_DEFAULT = False

#: Planners of a cutting segment: ``"heuristic"`` (first pass + retime) or ``"nlp"`` (the
#: receding-horizon OCP of :mod:`optimizer.ocp`, warm-started from the heuristic, which
#: stays the answer when the OCP does not beat it).
PLANNERS = ("heuristic", "nlp")
#: The default planner: the heuristic until the OCP beats it on every benchmark row.
PLANNER_DEFAULT = "heuristic"

#: Smallest feed cap the first pass goes down to, mm/s, at the default limits; under
#: lower limits it scales with the smallest axis velocity limit (``1e-3 v_max`` when
#: that is smaller): a path feature that needs 1.4 mm/s at full limits needs less under
#: a 6 % override.
MIN_FEED_CAP_MM_S = 1.0
MIN_FEED_CAP_PER_V_MAX = 1e-3


def min_feed_cap_mm_s(limits: MachineLimits) -> float:
    """The first pass's floor on the feed cap under ``limits``, mm/s (a feed limit counts
    as a velocity limit: under 0.02 mm/s a 1 mm/s floor could never hold it)."""
    v = min(ax.v_max_mm_s for ax in limits.axes)
    if limits.feed_max_mm_s is not None:
        v = min(v, limits.feed_max_mm_s)
    return min(MIN_FEED_CAP_MM_S, MIN_FEED_CAP_PER_V_MAX * v)
#: Relative slack of the finite-difference limit check (rounding only).
LIMIT_RTOL = 1e-9
#: A sample over an axis limit by ``ratio`` gets its cap lowered to
#: ``LIMIT_REPAIR_FACTOR * ratio**(-1/p)`` times its feed (p = 1, 2, 3 for v, a, j).
LIMIT_REPAIR_FACTOR = 0.995


# ---------------------------------------------------------------------------
# models
# ---------------------------------------------------------------------------


def load_default_model() -> Any:
    """The shipped default model (``models/registry/default/``)."""
    artifacts = importlib.import_module("models.artifacts")
    return artifacts.MachineModel.load(artifacts.DEFAULT_MODEL_DIR)


def _card(model: Any) -> dict[str, Any]:
    card = getattr(model, "card", None)
    return card if isinstance(card, dict) else {}


#: Margin in RMS validation errors: the twin's actual max contour error lies 0.5..2 RMS
#: above the predicted one.
MARGIN_SIGMAS = 3.0


def model_margin_mm(model: Any, *, n_sigma: float = MARGIN_SIGMAS) -> float:
    """Margin kept inside the tolerance for the model's prediction error, mm.

    A card with a ``calibration`` entry gives its calibrated margin: the
    split-conformal quantile, at the card's coverage, of the contour-error
    residual over held-out windows (:func:`models.artifacts.model_margin`).
    Otherwise the larger of two figures from the model card:

    * ``n_sigma`` times the RMS validation error: the contour-error prediction
      MSE when the card has one (``card["metrics"]["contour_mse_mm2"]``), else
      the mean of the X and Y free-run following-error MSEs on the validation
      half (``card["axes"][ax]["metrics"]["free_run_mse_mm2"]``);
    * the worst case seen on the validation half,
      ``hypot(max|e_x - e_x,pred|, max|e_y - e_y,pred|)``
      (``card["axes"][ax]["metrics"]["free_run_max_abs_error_mm"]``): the contour
      error is the normal component of the following-error vector, so its
      prediction error is at most the length of the vector of axis errors.

    The prediction error has heavy tails (friction glitches at axis reversals:
    on the default model the worst case is about 20 RMS), so an RMS margin
    alone lets the twin exceed very tight tolerances at reversals while the
    prediction holds them; the worst-case term closes that gap. 0 (with a
    warning) when the card has no metrics.
    """
    card = _card(model)
    from models.artifacts import model_margin

    calibrated = model_margin(card)
    if calibrated is not None:
        # split-conformal quantile of the contour-error residual (models.calibration)
        return calibrated[0]
    axes = card.get("axes", {}) if isinstance(card.get("axes"), dict) else {}

    def axis_metric(ax: str, key: str) -> float | None:
        value = axes.get(ax, {}).get("metrics", {}).get(key)
        return float(value) if isinstance(value, int | float) and math.isfinite(value) else None

    raw_metrics = card.get("metrics")
    metrics: dict[str, Any] = raw_metrics if isinstance(raw_metrics, dict) else {}
    contour = metrics.get("contour_mse_mm2")
    if isinstance(contour, int | float) and math.isfinite(contour):
        rms_margin = float(n_sigma * math.sqrt(contour))
    else:
        per_axis = getattr(model, "validation_mse_mm2", None)
        if not isinstance(per_axis, dict):
            per_axis = {ax: axis_metric(ax, "free_run_mse_mm2") for ax in ("x", "y")}
        vals = [float(v) for v in per_axis.values() if isinstance(v, int | float)]
        rms_margin = float(n_sigma * math.sqrt(float(np.mean(vals)))) if vals else 0.0
    wx, wy = (axis_metric(ax, "free_run_max_abs_error_mm") for ax in ("x", "y"))
    worst_margin = math.hypot(wx, wy) if wx is not None and wy is not None else 0.0
    if rms_margin == 0.0 and worst_margin == 0.0:
        logger.warning("model card has no validation metrics: margin 0")
    return max(rms_margin, worst_margin)


# ---------------------------------------------------------------------------
# profile checks and the jerk-limiting filter
# ---------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class LimitCheck:
    """Finite-difference check of sampled setpoints against the axis limits.

    ``ratio`` (N,) is the largest of |v|/v_max, |a|/a_max, |j|/j_max over both
    axes at each sample; ``order`` (N,) says which (1 velocity, 2 acceleration,
    3 jerk); ``ok`` is ``ratio <= 1`` everywhere.
    """

    ratio: np.ndarray
    order: np.ndarray
    reached: dict[str, list[float]]

    @property
    def ok(self) -> bool:
        return bool(self.ratio.max() <= 1.0 + LIMIT_RTOL) if self.ratio.size else True

    @property
    def worst(self) -> float:
        return float(self.ratio.max()) if self.ratio.size else 0.0


def check_limits(curve: Any, profile: TimedProfile, limits: MachineLimits) -> LimitCheck:
    """Check every sample's backward-difference v, a, j (both axes) and the feed limit."""
    sp = axis_setpoints(curve, profile)
    ratio, order = limit_ratios(sp.velocity_mm_s, sp.acceleration_mm_s2, sp.jerk_mm_s3,
                                profile.feed_mm_s, limits)
    return LimitCheck(ratio=ratio, order=order, reached=sp.max_abs())


def _holds(check: Check, target_mm: float) -> bool:
    """Within every axis limit and the predicted contour target."""
    return check.worst <= 1.0 + LIMIT_RTOL and check.max_contour_error_mm <= target_mm


#: The feed cap of the first pass is entered and left at no more than this fraction of the
#: smallest axis acceleration limit (:func:`sloped_cap`): steep enough to follow the
#: cap, shallow enough that a repair does not make an acceleration pulse.
CAP_SLOPE_FRACTION = 0.5


def sloped_cap(grid_mm: np.ndarray, cap_mm_s: np.ndarray, accel_mm_s2: float) -> np.ndarray:
    """The largest cap below ``cap_mm_s`` whose ``v**2`` changes by at most ``2 a`` per mm.

    ``v(s)**2 = min_j (cap_j**2 + 2 a |s - s_j|)``, from two running minima. The
    time-optimal feed under a cap lowered on a stretch (a repair) brakes into it
    and accelerates out of it at the full axis acceleration, so a short lowered
    stretch gives an acceleration pulse much shorter than the jerk filter, whose two
    edges, a full ``+a -> -a`` swing within the filter window, break the jerk limit
    again; each repair made the next. Under the sloped cap the feed follows the
    slopes at ``a`` instead (``a`` half the axis limit, :data:`CAP_SLOPE_FRACTION`).
    """
    if not accel_mm_s2 > 0:
        return cap_mm_s
    c2 = np.minimum(np.asarray(cap_mm_s, dtype=float), 1e7) ** 2  # 10 m/s: no cap
    slope = 2.0 * accel_mm_s2 * np.asarray(grid_mm, dtype=float)
    ahead = slope + np.fmin.accumulate(c2 - slope)  # fmin: a NaN stays where it is
    behind = -slope + np.fmin.accumulate((c2 + slope)[::-1])[::-1]
    # The differences round by ulp(2 a s): off by ~1e-7 of the cap at the default limits
    # (a cap below sqrt(ulp(2 a s)) would round to 0: 0.02 mm/s at 1e6 mm and 1e6 mm/s^2).
    # Left unclipped: the iterations' path is sensitive to perturbations of that size.
    return np.sqrt(np.fmin(ahead, behind))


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


#: Feed overrides of the slow-motion probe.
PROBE_FACTORS = (0.05, 0.1, 0.25)
#: Above this multiple of the target at every probe, the first pass gets only a few tries.
PROBE_HOPELESS = 1.5
PROBE_ITERATIONS = 4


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
    curve: Any, profile: TimedProfile, model: Any, stop_below_mm: float = 0.0
) -> dict[str, float]:
    """Predicted max |contour error| of ``profile`` under uniform feed overrides, mm.

    What "even slow motion" achieves according to the model. Overrides are
    tried from the fastest of :data:`PROBE_FACTORS` down, stopping at the first
    one whose error is below ``stop_below_mm`` (contour error is not monotonic
    in speed, so a miss at one override does not rule out the others).
    """
    out: dict[str, float] = {}
    for f in sorted(PROBE_FACTORS, reverse=True):
        err = check_profile(curve, time_scaled(profile, f), None, model).max_contour_error_mm
        out[f"{f:g}"] = err
        if err <= stop_below_mm:
            break
    return out


#: Widths of the first pass's jerk filter tried, as fractions of ``2 a_max / j_max``
#: (the width that bounds the jerk of any bang-bang profile). The full width is slow
#: to follow small feed changes (a change of dv needs only ``2 sqrt(dv / j_max)``);
#: a narrower filter breaks the jerk limit where the acceleration swings fully and
#: the pass lowers the cap there. Which is faster depends on the path; below 0.5 the
#: repairs stall. Each segment gets the fastest, and the contour pass runs from each.
JERK_WINDOW_FRACTIONS = (1.0, 0.8, 0.6)


def _window_samples(limits: MachineLimits, period_s: float, fraction: float = 1.0) -> int:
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
    floor_mm_s: float = MIN_FEED_CAP_MM_S,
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


#: Refinement of the first pass (see :func:`first_pass`): iterations after the first
#: profile that holds, and how many in a row without a faster profile end it. The
#: bound keeps the iteration count from growing with the path (somewhere along a longer
#: path a raise still gains a little).
REFINE_ITERATIONS = 12
REFINE_PATIENCE = 3
#: A refinement iteration counts as progress when it shortens the profile by this
#: fraction (a faster profile is kept either way); REFINE_PATIENCE iterations in a row
#: without progress end the refinement (the last 0.1 % costs many iterations).
REFINE_MIN_GAIN = 1e-3
#: Largest raise of the cap per refinement iteration, and the slack needed for one.
RAISE_MAX = 1.25
RAISE_BELOW = 0.995
#: How long after the feed changes the contour error still answers to it, s (servo lags).
ERROR_MEMORY_S = 0.03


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
) -> np.ndarray:
    """Raise the cap where every error the grid point influences has slack.

    The feed at grid point ``s_g`` shapes the filtered profile over the filter
    window around the time the profile passes ``s_g``, and the error answers
    :data:`ERROR_MEMORY_S` later still; the largest |error| over that span,
    ``e``, sets the raise ``min(RAISE_MAX, sqrt(target / e))`` where ``e <
    RAISE_BELOW * target``, never above ``ceiling`` (the limit-only cap) and not
    where ``frozen`` (a raise there broke a limit or the tolerance before).
    """
    behind = window_samples // 2 + 1
    ahead = window_samples // 2 + int(round(ERROR_MEMORY_S / period_s)) + 1
    size = behind + ahead + 1
    centred = maximum_filter1d(abs_contour_mm, size=size, mode="nearest")
    shift = (ahead - behind) // 2
    local = centred[np.clip(np.arange(centred.size) + shift, 0, centred.size - 1)]
    with np.errstate(divide="ignore"):
        factor = np.where(local < RAISE_BELOW * target_mm,
                          np.minimum(RAISE_MAX, np.sqrt(target_mm / np.maximum(local, 1e-12))),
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
) -> np.ndarray:
    """Raise the cap where every sample the grid point shapes is below its axis limits.

    The refinement of a limit-only pass (the jerk-limited profile): the feed at
    grid point ``s_g`` shapes the filtered profile over the filter window around
    the time the profile passes ``s_g``; over that span the smallest ``room``
    (:class:`optimizer.evaluation.Check`: the speed-up that would bring a sample
    to its first limit if velocity, acceleration and jerk scaled with it to the
    powers 1, 2, 3), ``q``, sets the raise ``min(RAISE_MAX, q)`` where every
    ratio there is below ``RAISE_BELOW``; never above ``ceiling``, not where
    ``frozen``.
    """
    q = np.where(ratio < RAISE_BELOW, np.minimum(RAISE_MAX, np.nan_to_num(room, nan=1.0)), 1.0)
    half = window_samples // 2 + 1
    local = minimum_filter1d(q, size=2 * half + 1, mode="nearest")
    return _raised(cap, ceiling, frozen, grid, s_mm, local)


#: Along a run of flagged samples, the first pass lowers the cap around one sample per this
#: many mm of arc length (and around the run's worst sample), each by its own factor.
FLAG_SPACING_MM = 2.0
#: Where the predicted |contour error| ``e`` exceeds the target, the cap goes to
#: ``(target / e) ** CONTOUR_REPAIR_EXPONENT`` times the feed there (within
#: CONTOUR_REPAIR_MIN .. 0.95).
#: 1 is right for the error of a servo lag, proportional to the feed; the refinement
#: takes back what it overshoots where friction makes the error less than proportional.
CONTOUR_REPAIR_EXPONENT = 1.0
#: ... but never below this (a profile 10..20x over the target gets there in 2..3 cuts).
CONTOUR_REPAIR_MIN = 0.25


def _flag_runs(mask: np.ndarray, value: np.ndarray, s_mm: np.ndarray) -> np.ndarray:
    """Samples at which to lower the cap, for each run of consecutive ``True`` in ``mask``.

    The worst sample of each run, plus one sample every :data:`FLAG_SPACING_MM`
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
            cells = np.floor((s_mm[run] - s_mm[run[0]]) / FLAG_SPACING_MM)
            firsts = np.flatnonzero(np.diff(cells, prepend=-1.0) > 0)
            out.extend(run[firsts].tolist())
    return np.unique(np.asarray(out, dtype=int))


def geometric_jerk_cap_mm_s(curve: Any, s_mm: np.ndarray, limits: MachineLimits) -> np.ndarray:
    """Feed at which the path geometry alone reaches an axis jerk limit, mm/s.

    At constant feed ``v`` the axis jerk is ``v**3 q3(s)`` with the third
    arc-length derivative of the path ``q3 = d(kappa n)/ds = kappa' n - kappa**2 t``;
    the cap is ``min_i (j_max_i / |q3_i|)**(1/3)``.
    """
    g = curve.geometry(curve.arc_length.u_of_s(np.asarray(s_mm, dtype=float)))
    dk = np.nan_to_num(np.asarray(g.dcurvature_ds_1_mm2, dtype=float), nan=0.0)
    k = np.nan_to_num(np.asarray(g.curvature_1_mm, dtype=float), nan=0.0, posinf=1e6,
                      neginf=-1e6)
    q3 = dk[:, None] * g.normal[:, :2] - (k**2)[:, None] * g.tangent[:, :2]
    j = np.array([ax.jerk_max_mm_s3 for ax in limits.axes])
    with np.errstate(divide="ignore"):
        cap = np.cbrt(j[None, :] / np.abs(q3))
    out: np.ndarray = np.minimum(cap.min(axis=1), 1e9)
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
    curve: Any,
    limits: MachineLimits,
    baseline: KinematicBaseline,
    *,
    model: ErrorModel | None = None,
    target_mm: float | None = None,
    max_iterations: int = 40,
    deadline: float | None = None,
    initial_cap_mm_s: np.ndarray | None = None,
    refine_iterations: int | None = None,
    window_fraction: float = 1.0,
    hopeless: Callable[[], bool] | None = None,
) -> FirstPass:
    """Lower the toppra feed cap until the filtered profile passes every check.

    Parameters
    ----------
    curve : optimizer.nurbs.Nurbs
    limits : MachineLimits
    baseline : KinematicBaseline
        Its grid is reused; its ``feed_cap_mm_s`` (if any) is the starting cap.
    model : optional
        NARX model; without it (or without ``target_mm``) only the limits are checked.
    target_mm : float, optional
        Bound on the predicted |contour error| (tolerance minus margin), mm.
    max_iterations : int
    deadline : float, optional
        ``time.perf_counter()`` value after which the pass stops.
    initial_cap_mm_s : ndarray, shape (M,), optional
        Start from this cap (e.g. the limit-only pass's final cap).
    refine_iterations : int, optional
        Default :data:`REFINE_ITERATIONS`. Once a profile holds, up to this many
        more iterations raise the cap where the predicted error has slack
        (:func:`_raise_cap`; without a model or target, where the axis-limit
        ratios have slack, :func:`_raise_cap_for_limits`); where a raise breaks
        a limit or the tolerance, the cap goes back to the one that held and
        stays there (:func:`_revert_cap`), or, if that changes nothing, is
        repaired below it. The fastest profile that holds is kept; they stop
        after :data:`REFINE_PATIENCE` iterations without progress
        (:data:`REFINE_MIN_GAIN`). Each profile is timed under
        :func:`sloped_cap` of the cap.
    window_fraction : float
        Width of the jerk filter as a fraction of ``2 a_max / j_max``
        (:data:`JERK_WINDOW_FRACTIONS`).
    hopeless : callable, optional
        Asked once, after :data:`PROBE_ITERATIONS` iterations without a profile
        that holds; ``True`` ends the pass (stalled). Not asked when a profile
        tried within the limits already came within :data:`PROBE_HOPELESS` times
        the target: that profile shows the tolerance is within reach, and the
        probe (slowed copies of 4x..20x the samples) would cost 10..30
        iterations.

    Each iteration re-solves the time-optimal feed under the new cap with
    :func:`optimizer.baseline.fast_time_optimal` (the toppra recursion,
    compiled), not toppra itself: the pass solves tens of times.
    """
    T = baseline.profile.sample_period_s
    m = _window_samples(limits, T, window_fraction)
    lag_s = 0.5 * m * T  # the filter shifts s(t) by half its width
    grid = baseline.s_grid_mm
    floor = min_feed_cap_mm_s(limits)
    cap = (
        np.minimum(baseline.max_velocity_mm_s, 1e9)
        if baseline.feed_cap_mm_s is None
        else baseline.feed_cap_mm_s.copy()
    )
    if initial_cap_mm_s is not None:
        cap = np.minimum(cap, initial_cap_mm_s)
    cap = np.maximum(np.minimum(cap, geometric_jerk_cap_mm_s(curve, grid, limits)),
                     floor)
    derivs = PathDerivatives.of(curve, grid)

    a_soft = CAP_SLOPE_FRACTION * min(ax.a_max_mm_s2 for ax in limits.axes)

    def timed(cap_mm_s: np.ndarray) -> TimedProfile:
        feed_grid = fast_time_optimal(derivs, limits, sloped_cap(grid, cap_mm_s, a_soft))
        return profile_from_feed_table(grid, feed_grid, sample_period_s=T)

    ceiling = cap.copy()
    refine_iterations = REFINE_ITERATIONS if refine_iterations is None else refine_iterations
    frozen = np.zeros(cap.shape, dtype=bool)
    limits_only = model is None or target_mm is None
    refine = refine_iterations > 0
    base_profile = timed(cap)
    best: tuple[float, TimedProfile | None, Check | None] = (math.inf, None, None)
    accepted: tuple[TimedProfile | None, Check | None] = (None, None)
    accepted_cap = cap
    stalled = False
    history: list[float] = []
    refined = 0
    no_gain = 0
    checked = 0
    held_after = 0
    contour_repairs = 0
    it = 0
    for it in range(1, max_iterations + refine_iterations + 1):
        prof = smooth_profile(base_profile, m)
        lc = check_profile(curve, prof, limits, model, room=limits_only)
        checked += prof.s_mm.size
        limits_ok = lc.worst <= 1.0 + LIMIT_RTOL
        pred = lc if model is not None else None
        s = prof.s_mm
        feed = prof.feed_mm_s
        flagged_s: list[np.ndarray] = []
        flagged_f: list[np.ndarray] = []
        factors: list[np.ndarray] = []
        backs: list[np.ndarray] = []
        aheads: list[np.ndarray] = []
        if not limits_ok:
            k = _flag_runs(lc.ratio > 1.0, lc.ratio, s)
            p = lc.order[k].astype(float)
            flagged_s.append(s[k])
            flagged_f.append(feed[k])
            factors.append(LIMIT_REPAIR_FACTOR * lc.ratio[k] ** (-1.0 / p))
            span = feed[k] * lag_s + 1.0
            backs.append(span)
            aheads.append(span)
        contour_ok = True
        ac = None
        if pred is not None and target_mm is not None:
            assert pred.contour_mm is not None  # checked with a model
            ac = np.abs(pred.contour_mm)
            if limits_ok:
                if pred.max_contour_error_mm < best[0]:
                    best = (pred.max_contour_error_mm, prof, pred)
                history.append(pred.max_contour_error_mm)
            bad = ac > target_mm
            contour_ok = not bool(bad.any())
            if not contour_ok:
                if not limits_ok:
                    # The errors next to a limit violation say little about a legal
                    # profile: there the limits are repaired first; elsewhere both at once
                    # (each contour repair used to wait for 2..3 limit-only rounds).
                    near = maximum_filter1d((lc.ratio > 1.0).astype(np.int8),
                                            size=2 * m + 1) > 0
                    bad = bad & ~near
                k = _flag_runs(bad, ac, s)
                flagged_s.append(s[k])
                flagged_f.append(feed[k])
                factors.append(np.clip((target_mm / ac[k]) ** CONTOUR_REPAIR_EXPONENT,
                                       CONTOUR_REPAIR_MIN, 0.95))
                backs.append(feed[k] * (lag_s + 0.03) + 2.0)
                aheads.append(feed[k] * lag_s + 1.0)  # the filter averages ahead too
        if accepted[0] is not None:
            refined += 1
        if limits_ok and contour_ok:
            if accepted[0] is None or prof.duration_s < accepted[0].duration_s:
                gain = (1.0 if accepted[0] is None
                        else 1.0 - prof.duration_s / accepted[0].duration_s)
                if accepted[0] is None:
                    logger.debug("first pass holds after %d iterations, T=%.4f s",
                                 it, prof.duration_s)
                    held_after = it
                accepted = (prof, pred)
                accepted_cap = cap
                no_gain = 0 if gain >= REFINE_MIN_GAIN else no_gain + 1
            else:
                no_gain += 1
            if not refine:
                break
        # (a refinement try that broke a limit or the tolerance is reverted and frozen
        # there: not progress, but not a sign of convergence either)
        if accepted[0] is not None and (refined >= refine_iterations
                                        or no_gain >= REFINE_PATIENCE):
            break
        if accepted[0] is None and it >= max_iterations:
            break
        if accepted[0] is None and it == PROBE_ITERATIONS and hopeless is not None \
                and target_mm is not None and best[0] > PROBE_HOPELESS * target_mm \
                and hopeless():
            stalled = True
            break
        new_cap = cap
        if accepted[0] is not None and flagged_s:
            # Refinement: a raise broke something; put the cap back to the one that
            # held around those places and stop raising there.
            new_cap, frozen = _revert_cap(
                cap, accepted_cap, frozen, grid, np.concatenate(flagged_s),
                2.0 * np.concatenate(backs), 2.0 * np.concatenate(aheads))
            if np.array_equal(new_cap, cap):
                # The raise that did it lies outside the revert windows (it changed the
                # feed further away, through a braking or an acceleration): repair those
                # places as before the profile held, below the cap that held there.
                new_cap = _lower_cap(
                    cap, grid, np.concatenate(flagged_s), np.concatenate(flagged_f),
                    np.concatenate(factors), np.concatenate(backs), np.concatenate(aheads),
                    floor)
                if np.array_equal(new_cap, cap):
                    break
        elif accepted[0] is not None and ac is not None and target_mm is not None:
            new_cap = _raise_cap(cap, ceiling, frozen, grid, s, ac, target_mm, m, T)
        elif accepted[0] is not None and limits_only:
            assert lc.room is not None
            new_cap = _raise_cap_for_limits(cap, ceiling, frozen, grid, s, lc.ratio, lc.room, m)
        elif flagged_s:
            contour_repairs += not contour_ok
            new_cap = _lower_cap(
                new_cap, grid, np.concatenate(flagged_s), np.concatenate(flagged_f),
                np.concatenate(factors), np.concatenate(backs), np.concatenate(aheads),
                floor,
            )
        if np.array_equal(new_cap, cap):
            # before a profile holds: every flagged place is at the smallest cap already;
            # after: nothing left to trim
            stalled = accepted[0] is None
            break
        if accepted[0] is None and len(history) >= 6 \
                and min(history[-4:]) > 0.98 * min(history[:-4]):
            # Slowing down no longer lowers the predicted error: friction
            # glitches the feed cannot remove. Stop, report what is achievable.
            stalled = True
            break
        cap = new_cap
        if deadline is not None and time.perf_counter() > deadline:
            break
        base_profile = timed(cap)
    return FirstPass(
        profile=accepted[0],
        predicted=None if accepted[1] is None or model is None else accepted[1].predicted(),
        feed_cap_mm_s=accepted_cap if accepted[0] is not None else cap,
        iterations=it,
        best_max_contour_mm=best[0],
        best_profile=best[1],
        best_predicted=None if best[2] is None else best[2].predicted(),
        stalled=stalled,
        samples_checked=checked,
        held_after=held_after,
        contour_repairs=contour_repairs,
        last_profile=prof,
        last_limit_ratio=lc.worst,
        last_limit_s_mm=float(prof.s_mm[int(np.argmax(lc.ratio))]),
    )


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
    pass (:data:`JERK_WINDOW_FRACTIONS` order) and ``samples_checked`` their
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
    curve: Any,
    limits: MachineLimits,
    baseline: KinematicBaseline | None = None,
    *,
    use_nlp: bool = USE_NLP_DEFAULT,
    time_limit_s: float | None = None,
) -> JerkLimited:
    """The jerk-limited kinematic profile (no contour constraint).

    The NLP without the model when :mod:`optimizer.nlp` is available and
    ``use_nlp`` (method ``"nlp"``), accepted if it passes :func:`check_limits`
    and beats the first pass; otherwise the fastest limit-only first pass over
    :data:`JERK_WINDOW_FRACTIONS` (method ``"first_pass"``, an upper bound on the
    jerk-limited optimum). ``time_limit_s`` bounds the widths after the first
    that holds (their refinement stops, later widths are skipped) and the NLP.
    """
    if baseline is None:
        baseline = kinematic_baseline(curve, limits)
    passes: list[tuple[float, TimedProfile, np.ndarray]] = []
    failed: FirstPass | None = None
    iterations = []
    checked = 0
    deadline = None if time_limit_s is None else time.perf_counter() + time_limit_s
    for fraction in JERK_WINDOW_FRACTIONS:
        if passes and _past(deadline):
            break
        # the first width that holds is the profile the rest needs: no deadline before it
        fp = first_pass(curve, limits, baseline, window_fraction=fraction,
                        deadline=deadline if passes else None)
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
    # by less than the most: play it faster there (optimizer.retime)
    retimed = speed_up(curve, best, limits, deadline=deadline)
    checked += retimed.samples_checked
    passes = [(f, retimed.profile if p is best else p, c) for f, p, c in passes]
    best = retimed.profile
    nlp = _nlp_module() if use_nlp else None
    if nlp is not None:
        budget = (nlp_budget_s(best) if deadline is None
                  else max(0.0, deadline - time.perf_counter()))
        sol = _solve_nlp(nlp, curve, limits, best, baseline, None, None, 0.0, budget)
        if sol is not None and check_limits(curve, sol, limits).ok \
                and sol.duration_s < best.duration_s:
            return JerkLimited(sol, "nlp", cap, fraction, tuple(passes), tuple(iterations),
                               checked, retimed)
    return JerkLimited(best, "first_pass", cap, fraction, tuple(passes), tuple(iterations),
                       checked, retimed)


# ---------------------------------------------------------------------------
# the NLP
# ---------------------------------------------------------------------------


#: Without a time limit, each NLP call gets this multiple of the first pass's motion time ...
NLP_BUDGET_PER_MOTION_S = 1.0
#: ... but at least this many seconds.
NLP_MIN_BUDGET_S = 5.0


def nlp_budget_s(profile: TimedProfile) -> float:
    """Wall-clock budget of one NLP call when the caller set no time limit, s.

    The NLP only polishes a profile the first pass has already made safe, so
    it gets a real-time budget (``NLP_BUDGET_PER_MOTION_S`` times the motion
    time, at least ``NLP_MIN_BUDGET_S``); when it runs out, the first pass stands.
    """
    return max(NLP_MIN_BUDGET_S, NLP_BUDGET_PER_MOTION_S * profile.duration_s)


def _nlp_module() -> Any:
    try:
        return importlib.import_module("optimizer.nlp")
    except ImportError:
        logger.info("optimizer.nlp not available: first-pass profiles are final")
        return None


def _solve_nlp(
    nlp: Any,
    curve: Any,
    limits: MachineLimits,
    warm_start: TimedProfile,
    baseline: KinematicBaseline,
    model: Any,
    tolerance_mm: float | None,
    margin_mm: float,
    time_limit_s: float | None,
) -> TimedProfile | None:
    try:
        sol = nlp.solve_feedrate(
            curve, limits, warm_start=warm_start, controllable=baseline, model=model,
            tolerance_mm=tolerance_mm, margin_mm=margin_mm, time_limit_s=time_limit_s,
        )
    except (BaselineFailed, ProfileError, RuntimeError, ValueError, ImportError) as err:
        logger.warning("NLP failed: %s", err)
        return None
    status = getattr(getattr(sol, "status", None), "value", getattr(sol, "status", None))
    prof = getattr(sol, "profile", None)
    if not isinstance(prof, TimedProfile) or str(status) not in {"ok", "time_limit"}:
        logger.info("NLP status %s: keeping the first pass", status)
        return None
    return prof


# ---------------------------------------------------------------------------
# segments and programs
# ---------------------------------------------------------------------------


class _ArcLengthView:
    """``s`` shifted by ``s0`` on an arc-length table."""

    def __init__(self, table: Any, s0: float, length: float) -> None:
        self._table, self._s0, self.length_mm = table, s0, length

    def u_of_s(self, s_mm: Any) -> Any:
        return self._table.u_of_s(np.asarray(s_mm, dtype=float) + self._s0)

    def s_of_u(self, u: Any) -> Any:
        return np.asarray(self._table.s_of_u(u)) - self._s0


class CurveSpan:
    """The part ``s0 <= s <= s1`` of a curve, with arc length measured from ``s0``.

    Evaluation (``curve(u)``, ``geometry``, ``tangent``, ``project``, ...) is the
    whole curve's, in its own parameter ``u``; only ``length`` and
    ``arc_length`` are those of the span. Used to plan a segment with interior
    corners as rest-to-rest pieces.
    """

    def __init__(self, curve: Any, s0_mm: float, s1_mm: float) -> None:
        self._curve = curve
        self.s0_mm, self.s1_mm = float(s0_mm), float(s1_mm)
        self.arc_length = _ArcLengthView(curve.arc_length, self.s0_mm, self.s1_mm - self.s0_mm)

    @property
    def length(self) -> float:
        return self.s1_mm - self.s0_mm

    def __call__(self, u: Any, nu: int = 0) -> Any:
        return self._curve(u, nu)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._curve, name)


def _least_speed_u(curve: Any, lo: float, hi: float, iterations: int = 80) -> float:
    """Parameter of the smallest parametric speed ``|C'(u)|`` on ``[lo, hi]`` (golden section).

    A cusp inside a knot span (``C' = 0``, the tangent reverses) found between two
    samples 0.05 mm apart is placed where the curve stops, so the pieces planned on
    either side end exactly there.
    """
    golden = (math.sqrt(5.0) - 1.0) / 2.0

    def speed(u: float) -> float:
        return float(np.linalg.norm(np.asarray(curve(np.array([u]), 1))[0]))

    a, b = float(lo), float(hi)
    c, d = b - golden * (b - a), a + golden * (b - a)
    fc, fd = speed(c), speed(d)
    for _ in range(iterations):
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - golden * (b - a)
            fc = speed(c)
        else:
            a, c, fc = c, d, fd
            d = a + golden * (b - a)
            fd = speed(d)
    return 0.5 * (a + b)


#: A corner closer than this to an end of the segment is that end (float noise of the arc
#: length; any longer piece after a corner is planned rest to rest, however short), mm.
CORNER_END_MM = 1e-6
#: A sampled sharp turn within this of a corner found at a knot is that corner (the
#: samples are ``step_mm`` apart), mm.
CORNER_SKIP_MM = 0.1
#: Corners closer than this are one (the same cusp found from two samples), mm.
CORNER_MERGE_MM = 1e-3


def corner_arc_lengths(curve: Any, *, angle_deg: float = 2.0, step_mm: float = 0.05) -> np.ndarray:
    """Arc lengths of the interior corners (tangent discontinuities) of ``curve``, mm.

    A corner cannot be passed at a non-zero feed under finite acceleration and
    jerk, so the optimizer stops there. Found at interior knots of
    multiplicity >= degree (one-sided tangents more than ``angle_deg`` apart)
    and where the tangent turns more than 30 deg within ``step_mm``
    (zero-speed cusps inside a span).
    """
    L = float(curve.length)
    u0, u1 = curve.domain
    out: list[float] = []
    knots = np.asarray(curve.knots, dtype=float)
    vals, counts = np.unique(knots, return_counts=True)
    eps = 1e-9 * (u1 - u0)
    for u_k, c in zip(vals, counts, strict=True):
        if c >= curve.degree and u0 + eps < u_k < u1 - eps:
            t = np.asarray(curve.tangent(np.array([u_k - eps, u_k + eps])), dtype=float)
            if np.degrees(np.arccos(np.clip(np.dot(t[0], t[1]), -1.0, 1.0))) > angle_deg:
                out.append(float(curve.arc_length.s_of_u(u_k)))
    n = max(3, int(math.ceil(L / step_mm)) + 1)
    s = np.linspace(0.0, L, n)
    g = curve.geometry(curve.arc_length.u_of_s(s))
    t = np.asarray(g.tangent, dtype=float)[:, :2]
    turn = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", t[:-1], t[1:]), -1.0, 1.0)))
    at_knots = np.asarray(out)
    for k in np.flatnonzero(turn > 30.0):
        if at_knots.size and np.min(np.abs(at_knots - s[k])) <= CORNER_SKIP_MM:
            continue  # a corner at a knot is exact; the samples only saw it
        # refine to the parameter of least speed |C'(u)| between the neighbours
        lo_u, hi_u = curve.arc_length.u_of_s(np.array([s[max(int(k) - 1, 0)],
                                                       s[min(int(k) + 2, n - 1)]]))
        out.append(float(curve.arc_length.s_of_u(_least_speed_u(curve, lo_u, hi_u))))
    out = sorted(x for x in out if CORNER_END_MM < x < L - CORNER_END_MM)
    merged: list[float] = []
    for x in out:
        if not merged or x - merged[-1] > CORNER_MERGE_MM:
            merged.append(x)
    return np.asarray(merged)


#: Rest between the pieces of a segment split at a corner, s (lets the servo settle).
CORNER_DWELL_S = 0.02


@dataclass(frozen=True, eq=False)
class _SpanOutcome:
    profile: TimedProfile
    status: ResultStatus
    message: str
    min_achievable: float | None
    kinematic_s: float
    jerk_limited_s: float
    stages: dict[str, Any]
    unretimed: TimedProfile | None = None  # ``profile`` before optimizer.retime, if it was


def _past(deadline: float | None) -> bool:
    return deadline is not None and time.perf_counter() > deadline


#: A contour pass that lowered its cap for the contour error in this many iterations before
#: it held (it crept there: small cuts whose error barely fell, where friction keeps the
#: error up over a band of feeds) is run once more with repairs aimed at
#: ``CREEP_TARGET_FRACTION`` of the target. Iterations that repaired only axis limits do
#: not count (small jerk repairs are no sign of a creep).
CREEP_ITERATIONS = 8
CREEP_TARGET_FRACTION = 0.5

#: Bisection steps of :func:`_slowed_that_holds` between a factor that holds and one that fails.
OVERRIDE_BISECTIONS = 6


def _slowed_that_holds(
    curve: Any, profile: TimedProfile, limits: MachineLimits, model: Any, target_mm: float,
    stages: dict[str, Any], *, known: dict[str, float] | None = None,
    deadline: float | None = None,
) -> tuple[float, TimedProfile] | None:
    """The fastest uniform slow-down of ``profile`` found to hold, ``(factor, profile)``.

    The fallback of a segment whose first passes all stalled: lowering the cap
    where the error is too large did not help (a glitch the model predicts
    however slowly that place is passed), but slowing the whole motion may (the
    model's errors are neither monotonic in speed nor local). :data:`PROBE_FACTORS`
    from the fastest down, then :data:`OVERRIDE_BISECTIONS` bisections (in log
    factor) between the first that holds and the faster one that did not (1 for
    the fastest: ``profile`` itself fails). Slowing ``s(t)`` by ``f`` scales
    velocity, acceleration and jerk by ``f``, ``f**2``, ``f**3``: the limits
    still hold, and are checked again. ``None`` if no factor holds (or the
    ``deadline`` passed before one did; the bisection stops at it). Factors that
    ``known`` (:func:`slow_motion_probe` of this same ``profile``) found above
    the target are not tried again; each check adds its samples to
    ``stages["samples_checked"]``.
    """
    known = {} if known is None else known

    def holds(f: float) -> TimedProfile | None:
        if known.get(f"{f:g}", 0.0) > target_mm:
            return None
        slowed = time_scaled(profile, f)
        stages["samples_checked"] += slowed.s_mm.size
        return slowed if _holds(check_profile(curve, slowed, limits, model), target_mm) else None

    fails = 1.0
    for f in sorted(PROBE_FACTORS, reverse=True):
        if _past(deadline):
            return None
        slowed = holds(f)
        if slowed is None:
            fails = f
            continue
        best = (f, slowed)
        lo, hi = math.log(f), math.log(fails)
        for _ in range(OVERRIDE_BISECTIONS):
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


def _retime_stage(retimed: Retimed) -> dict[str, Any]:
    return {"rounds": retimed.rounds, "checks": retimed.checks,
            "cycle_time_before_s": retimed.before_s}


def _optimize_span(
    curve: Any, tolerance_mm: float, limits: MachineLimits, model: Any, margin: float,
    deadline: float | None, use_nlp: bool, planner: str = PLANNER_DEFAULT,
    solver: str = "ipopt",
) -> _SpanOutcome:
    out = _heuristic_span(curve, tolerance_mm, limits, model, margin, deadline, use_nlp)
    if planner != "nlp":
        out.stages["planner"] = {"planner": "heuristic", "reason": "asked for"}
        return out
    if out.status is not ResultStatus.OK:
        out.stages["planner"] = {"planner": "heuristic",
                                 "reason": f"no warm start: the heuristic ended {out.status}"}
        return out
    return _ocp_span(curve, tolerance_mm - margin, limits, model, out, deadline, solver)


def _ocp_span(curve: Any, target: float, limits: MachineLimits, model: Any,
              out: _SpanOutcome, deadline: float | None, solver: str) -> _SpanOutcome:
    """The heuristic's outcome, or the OCP's profile where it is shorter and holds.

    ``stages["planner"]`` reports what planned the piece: ``planner`` (``"nlp"`` or
    ``"heuristic"``, the latter with ``reason``), ``solver``, ``iterations``,
    ``converged``, ``max_dual_infeasibility``, ``max_constraint_violation``,
    ``cpu_s`` and ``heuristic_cycle_time_s``.
    """
    from optimizer.ocp import OcpOptions, OcpStatus, plan_ocp

    report: dict[str, Any] = {"heuristic_cycle_time_s": out.profile.duration_s}
    if not all(hasattr(reg, "module_") for reg in (model.x, model.y)):
        report.update(planner="heuristic",
                      reason="the NLP needs NARX networks with a CasADi export (model.x/y "
                             "have no module_)")
        out.stages["planner"] = report
        return out
    res = plan_ocp(curve, limits, model, target, out.profile,
                   options=OcpOptions(solver=solver), deadline=deadline)
    report.update({"solver": res.solver, "iterations": res.iterations,
                   "converged": res.converged,
                   "max_dual_infeasibility": res.max_dual_infeasibility,
                   "max_constraint_violation": res.max_constraint_violation,
                   "cpu_s": res.cpu_s, "build_cpu_s": res.build_cpu_s,
                   "windows": len(res.windows)})
    if res.status is not OcpStatus.OK or res.profile is None:
        report.update(planner="heuristic", reason=f"the NLP {res.status}: {res.message}")
    else:
        check = check_profile(curve, res.profile, limits, model)
        out.stages["samples_checked"] = out.stages.get("samples_checked", 0) + \
            res.profile.s_mm.size
        report["nlp_cycle_time_s"] = res.profile.duration_s
        if not _holds(check, target):
            report.update(planner="heuristic", reason=(
                f"the NLP's profile fails the check (limit ratio {check.worst:.4f}, "
                f"predicted {check.max_contour_error_mm:.4g} mm)"))
        elif res.profile.duration_s >= out.profile.duration_s:
            report.update(planner="heuristic", reason="the NLP did not beat its warm start")
        else:
            report["planner"] = "nlp"
            out.stages["planner"] = report
            return dataclasses.replace(out, profile=res.profile, unretimed=None)
    out.stages["planner"] = report
    return out


def _heuristic_span(
    curve: Any, tolerance_mm: float, limits: MachineLimits, model: Any, margin: float,
    deadline: float | None, use_nlp: bool,
) -> _SpanOutcome:
    target = tolerance_mm - margin
    stages: dict[str, Any] = {}
    base = kinematic_baseline(curve, limits)
    stages["toppra_solve_time_s"] = base.solve_time_s
    stages["grid_points"] = int(base.s_grid_mm.size)
    remaining = None if deadline is None else max(0.0, deadline - time.perf_counter())
    try:
        jl = jerk_limited_profile(curve, limits, base, use_nlp=use_nlp, time_limit_s=remaining)
    except JerkLimitFailed as err:
        # Never a silent violation: the profile is returned only with this status.
        assert err.profile is not None
        stages["samples_checked"] = err.samples_checked
        return _SpanOutcome(err.profile, ResultStatus.SOLVER_FAILED,
                            f"{err}; the profile violates the limits, do not run it", None,
                            base.cycle_time_s, math.nan, stages)
    jl_profile = jl.profile
    stages["jerk_limited_method"] = jl.method
    stages["limit_pass_iterations"] = list(jl.pass_iterations)
    stages["samples_checked"] = jl.samples_checked
    if jl.retimed is not None:
        stages["retime"] = {"jerk_limited": _retime_stage(jl.retimed)}
    status = ResultStatus.OK
    message = ""
    min_achievable: float | None = None
    if _past(deadline):
        # The budget went into the baselines: the jerk-limited profile respects
        # every axis limit, but its contour error was not checked.
        return _SpanOutcome(jl_profile, ResultStatus.TIME_LIMIT,
                            "time limit reached after the jerk-limited kinematic profile; "
                            "its contour error was not checked against the tolerance",
                            None, base.cycle_time_s, jl_profile.duration_s, stages)
    if target <= 0:
        status = ResultStatus.INFEASIBLE
        message = (f"tolerance {tolerance_mm} mm is not larger than the model margin "
                   f"{margin:.4g} mm")
        profile = jl_profile
        # what the model predicts slow motion achieves (the jerk-limited profile and its
        # slowed copies): the smallest of them, not a lower bound
        probe = slow_motion_probe(curve, profile, model)
        stages["slow_motion_probe_mm"] = probe
        min_achievable = min(check_profile(curve, profile, None, model).max_contour_error_mm,
                             *probe.values())
        stages["samples_checked"] += profile.s_mm.size + sum(
            scaled_samples(profile, float(f)) for f in probe)
        return _SpanOutcome(profile, status, message, min_achievable, base.cycle_time_s,
                            jl_profile.duration_s, stages)
    jl_pred = check_profile(curve, jl_profile, limits, model)
    stages["samples_checked"] += jl_profile.s_mm.size
    stages["jerk_limited_predicted_max_mm"] = jl_pred.max_contour_error_mm
    jl_holds = _holds(jl_pred, target)
    if jl_holds:
        # The jerk-limited optimum already holds the tolerance: nothing is faster.
        stages["contour_constraint"] = "inactive"
        return _SpanOutcome(jl_profile, status, message, None, base.cycle_time_s,
                            jl_profile.duration_s, stages,
                            None if jl.method != "first_pass" or jl.retimed is None
                            else jl.retimed.original)
    # One contour pass per filter width, each from its own limit-only cap, the
    # jerk-limited profile's first. A pass that has not held after PROBE_ITERATIONS
    # and has not come within PROBE_HOPELESS x the target asks the slow-motion probe,
    # and ends if even slow motion stays far above the target (once a pass held, the
    # tolerance is not hopeless: no probe).
    candidates = sorted(jl.first_passes
                        or ((jl.window_fraction, jl_profile, jl.feed_cap_mm_s),),
                        key=lambda c: c[0] != jl.window_fraction)
    runs: list[tuple[float, FirstPass]] = []
    probed: list[tuple[TimedProfile, dict[str, float]]] = []  # (start, its probe)
    verdicts: list[bool] = []  # the probes' "hopeless" so far
    for fraction, start, cap0 in candidates:
        if runs and _past(deadline):
            break

        def probe_hopeless(start: TimedProfile = start, fraction: float = fraction) -> bool:
            """The slow-motion probe of this width's start, only if its pass is slow to hold.

            A width after one whose probe found the tolerance hopeless takes that verdict
            without a probe of its own (slowed down 4..20x, the widths' starts are alike).
            """
            if any(verdicts):
                return True
            start_max = (jl_pred if start is jl_profile
                         else check_profile(curve, start, None, model)).max_contour_error_mm
            probe = ({} if start_max <= target
                     else slow_motion_probe(curve, start, model, PROBE_HOPELESS * target))
            stages["samples_checked"] += (0 if start is jl_profile else start.s_mm.size) + sum(
                scaled_samples(start, float(f)) for f in probe)
            if fraction == jl.window_fraction:
                stages["slow_motion_probe_mm"] = probe
            probed.append((start, probe))
            verdicts.append(bool(probe) and min(probe.values()) > PROBE_HOPELESS * target)
            return verdicts[-1]

        runs.append((fraction, first_pass(
            curve, limits, base, model=model, target_mm=target, deadline=deadline,
            initial_cap_mm_s=cap0, window_fraction=fraction,
            hopeless=None if any(r.profile is not None for _, r in runs) else probe_hopeless)))
    held = [(f, r) for f, r in runs if r.profile is not None]
    if held and not _past(deadline):
        fraction, fp = min(held, key=lambda fr: fr[1].profile.duration_s)  # type: ignore[union-attr]
        if fp.contour_repairs >= CREEP_ITERATIONS:
            # The pass cut for the contour error many times before it held: a sign that
            # feed cut after feed cut the error barely fell (a band of feeds where friction
            # keeps it up; the trigger is the count alone). Repairs
            # aimed at a fraction of the target cut past such a band; the refinement raises
            # back where there is slack. Its profile holds the real target a fortiori; the
            # faster one is kept.
            cap0 = next(c for f, _, c in candidates if f == fraction)
            harder = first_pass(curve, limits, base, model=model,
                                target_mm=CREEP_TARGET_FRACTION * target, deadline=deadline,
                                initial_cap_mm_s=cap0, window_fraction=fraction)
            stages["creep_restart"] = {
                "contour_repairs": fp.contour_repairs,
                "crept_cycle_time_s": fp.profile.duration_s,  # type: ignore[union-attr]
                "cycle_time_s": None if harder.profile is None else harder.profile.duration_s}
            runs.append((fraction, harder))
            if harder.profile is not None:
                held.append((fraction, harder))
    if not held and not probed and not _past(deadline):
        # every pass ended (stalled) before it asked: what slow motion achieves still
        # belongs in the report
        probe_hopeless(jl_profile, jl.window_fraction)
    probe_values = [v for _, probe in probed for v in probe.values()]
    stages["contour_pass_iterations"] = [r.iterations for _, r in runs]
    stages["samples_checked"] += sum(r.samples_checked for _, r in runs)
    fraction, fp = (min(held, key=lambda fr: fr[1].profile.duration_s) if held  # type: ignore[union-attr]
                    else min(runs, key=lambda fr: fr[1].best_max_contour_mm))
    stages["first_pass_iterations"] = fp.iterations
    stages["jerk_window_fraction"] = fraction
    if fp.profile is None and not _past(deadline):
        # Slowed as a whole: the jerk-limited profile, then any other width's start whose
        # probe found a factor within the target (a probe checks no limits, but a slowed
        # copy keeps them).
        known = {id(s): p for s, p in probed}
        starts = [jl_profile, *(s for s, p in probed if s is not jl_profile
                                and p and min(p.values()) <= target)]
        for start in starts:
            slowed = _slowed_that_holds(curve, start, limits, model, target, stages,
                                        known=known.get(id(start)), deadline=deadline)
            if slowed is None:
                continue
            factor, profile = slowed
            stages["uniform_override"] = factor
            stages["first_pass_cycle_time_s"] = profile.duration_s
            what = ("the jerk-limited profile" if start is jl_profile
                    else "a jerk-limited profile of another filter width")
            message = (f"no local slow-down held the tolerance; {what} at {factor:.3g} of "
                       f"its speed does (a uniform feed override)")
            return _SpanOutcome(profile, status, message, None, base.cycle_time_s,
                                jl_profile.duration_s, stages)
    if fp.profile is None:
        timed_out = deadline is not None and time.perf_counter() > deadline
        stalled = all(r.stalled for _, r in runs)
        min_achievable = min([*(r.best_max_contour_mm for _, r in runs), *probe_values])
        # Infeasible only on the model's word: a probe within the target means a slowed
        # copy holds, and the fallback above finds it unless the deadline cut it short.
        reachable = min_achievable <= target
        status = ResultStatus.TIME_LIMIT if (timed_out and not stalled) or reachable \
            else ResultStatus.INFEASIBLE
        profile = fp.best_profile if fp.best_profile is not None else jl_profile
        message = (
            f"the model predicts at best {min_achievable:.4g} mm max contour error on "
            f"this segment; the tolerance minus margin is {target:.4g} mm"
            if status is ResultStatus.INFEASIBLE
            else "time limit reached before the first pass held the tolerance"
            + (f" (the model predicts {min_achievable:.4g} mm reachable by slowing the "
               f"whole segment)" if reachable else "")
        )
        return _SpanOutcome(profile, status, message, min_achievable, base.cycle_time_s,
                            jl_profile.duration_s, stages)
    profile = fp.profile
    stages["first_pass_cycle_time_s"] = profile.duration_s
    retimed = speed_up(curve, profile, limits, model=model, target_mm=target, deadline=deadline)
    stages["samples_checked"] += retimed.samples_checked
    stages.setdefault("retime", {})["contour"] = _retime_stage(retimed)
    profile = retimed.profile
    nlp = _nlp_module() if use_nlp else None
    stages["nlp"] = "unavailable" if nlp is None else "rejected"
    if nlp is not None:
        remaining = (nlp_budget_s(profile) if deadline is None
                     else max(0.0, deadline - time.perf_counter()))
        sol = _solve_nlp(nlp, curve, limits, profile, base, model, tolerance_mm, margin,
                         remaining)
        if sol is not None and sol.duration_s < profile.duration_s:
            stages["samples_checked"] += sol.s_mm.size
        if sol is not None and sol.duration_s < profile.duration_s \
                and _holds(check_profile(curve, sol, limits, model), target):
            profile = sol
            stages["nlp"] = "accepted"
    return _SpanOutcome(profile, status, message, None, base.cycle_time_s,
                        jl_profile.duration_s, stages,
                        retimed.original if profile is retimed.profile else None)


def _pieces(curve: Any, corners: np.ndarray) -> list[tuple[float, Any]]:
    """``(s0, piece)`` of the rest-to-rest pieces between interior ``corners`` (the curve itself
    when there are none)."""
    bounds = np.concatenate([[0.0], corners, [float(curve.length)]])
    if bounds.size == 2:
        return [(0.0, curve)]
    return [(float(s0), CurveSpan(curve, s0, s1))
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


def jerk_limited_segment(
    curve: Any, limits: MachineLimits, *, use_nlp: bool = USE_NLP_DEFAULT
) -> TimedProfile:
    """The jerk-limited kinematic profile of a whole segment, interior corners as stops.

    What :func:`optimize_segment` reports as the jerk-limited baseline: each
    rest-to-rest piece between corners (:func:`corner_arc_lengths`) gets
    :func:`jerk_limited_profile`, joined by a dwell of ``CORNER_DWELL_S``.

    Raises
    ------
    JerkLimitFailed
        A piece has no profile within the limits.
    """
    pieces = [(s0, jerk_limited_profile(span, limits, use_nlp=use_nlp).profile)
              for s0, span in _pieces(curve, corner_arc_lengths(curve))]
    T = pieces[0][1].sample_period_s
    return _join(pieces, int(round(CORNER_DWELL_S / T)))


def optimize_segment(
    curve: Any,
    tolerance_mm: float,
    limits: MachineLimits = MachineLimits(),  # noqa: B008  (frozen, immutable)
    model: Any = None,
    *,
    margin_mm: float | None = None,
    time_limit_s: float | None = None,
    index: int = 0,
    source_line: int | None = None,
    use_nlp: bool = USE_NLP_DEFAULT,
    planner: str = PLANNER_DEFAULT,
    solver: str = "ipopt",
) -> SegmentResult:
    """Fastest profile along one segment (rest to rest) within the contour tolerance.

    A segment with interior corners (:func:`corner_arc_lengths`) is planned as
    rest-to-rest pieces joined by a dwell of ``CORNER_DWELL_S``; the
    prediction of the joined profile is checked as a whole.

    Parameters
    ----------
    curve : optimizer.nurbs.Nurbs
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
        ``"nlp"``: each piece is planned again by :func:`optimizer.ocp.plan_ocp` from
        the heuristic's profile, kept where shorter and it holds
        (``stages["planner"]`` says which planned it and why).
    solver : {"ipopt", "fatrop"}
        The NLP's solver.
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
    target = tolerance_mm - margin
    corners = corner_arc_lengths(curve)
    outcomes = [(s0, _optimize_span(span, tolerance_mm, limits, model, margin, deadline,
                                    use_nlp, planner, solver))
                for s0, span in _pieces(curve, corners)]
    T = outcomes[0][1].profile.sample_period_s
    dwell = int(round(CORNER_DWELL_S / T))
    chosen = [o.profile for _, o in outcomes]
    profile = _join([(s0, p) for (s0, _), p in zip(outcomes, chosen, strict=True)], dwell)
    predicted = check_profile(curve, profile, None, model).predicted()
    joins_checked = profile.s_mm.size
    worst = max((o for _, o in outcomes), key=lambda o: o.status.severity)
    status, message = worst.status, worst.message
    mins = [o.min_achievable for _, o in outcomes if o.min_achievable is not None]
    min_achievable = max(mins) if mins else None
    fallbacks = []
    while status is ResultStatus.OK and len(outcomes) > 1 \
            and predicted.max_contour_error_mm > target * (1 + 1e-9):
        # An error carried across a corner stop: the model's state at the end of a
        # piece enters the next. A retimed piece stops harder than its first pass did:
        # the piece before the place (then the piece itself) goes back to its profile
        # before the retime.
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
        joins_checked += profile.s_mm.size
    if status is ResultStatus.OK and predicted.max_contour_error_mm > target * (1 + 1e-9):
        # Only possible across a corner stop (errors carried over the dwell).
        status = ResultStatus.INFEASIBLE
        min_achievable = predicted.max_contour_error_mm
        message = (f"predicted {predicted.max_contour_error_mm:.4g} mm across a corner stop "
                   f"exceeds the tolerance minus margin {target:.4g} mm")
    stages: dict[str, Any] = dict(outcomes[0][1].stages) if len(outcomes) == 1 else {
        "pieces": [o.stages for _, o in outcomes]}
    if len(outcomes) > 1:
        reports = [o.stages.get("planner", {}) for _, o in outcomes]
        nlp_pieces = sum(r.get("planner") == "nlp" for r in reports)
        stages["planner"] = {
            "planner": "nlp" if nlp_pieces == len(reports) else "heuristic",
            "pieces_nlp": nlp_pieces,
            "reason": "; ".join(sorted({str(r.get("reason")) for r in reports
                                        if r.get("planner") != "nlp"}))}
    # the segment's work: its pieces' checks and the check of the joined profile
    stages["samples_checked"] = joins_checked + sum(
        o.stages.get("samples_checked", 0) for _, o in outcomes)
    if fallbacks:
        stages["unretimed_pieces"] = fallbacks
    stages["margin_source"] = "card" if margin_mm is None else "given"
    stages["corners_mm"] = corners.tolist()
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
        stages=stages,
    )


def optimize_program(
    program: Any,
    tolerance_mm: float,
    limits: MachineLimits = MachineLimits(),  # noqa: B008  (frozen, immutable)
    model: Any = None,
    time_limit_s: float | None = None,
    *,
    margin_mm: float | None = None,
    use_nlp: bool = USE_NLP_DEFAULT,
    programmed_feed: bool = False,
    join: bool = False,
    path_tolerance_mm: float | None = None,
    corner_deg: float | None = None,
    progress: Callable[[float], None] | None = None,
    planner: str = PLANNER_DEFAULT,
    solver: str = "ipopt",
) -> ProgramResult:
    """Optimize every cutting segment of ``program`` (rest to rest) within ``tolerance_mm``.

    Parameters
    ----------
    program : optimizer.program.Program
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
        path (:func:`optimizer.chains.join_program`): one result segment per run,
        its ``path`` the planned curve, planned within ``tolerance_mm`` minus its
        certified deviation from the program as written.
    path_tolerance_mm, corner_deg : float, optional
        With ``join``: the path's share of the tolerance (default chosen per run)
        and the sharpest turn that is not a corner (default
        :data:`optimizer.chains.CORNER_DEG`).
    progress : callable, optional
        Called with the fraction (0..1) of the program's length planned so far.
    planner, solver : str
        See :func:`optimize_segment`.
    """
    t0 = time.perf_counter()
    model = load_default_model() if model is None else model
    fits: tuple[Any, ...] = ()
    if join:
        from optimizer import chains

        margin = model_margin_mm(model) if margin_mm is None else float(margin_mm)
        joined = chains.join_program(
            program, tolerance_mm - margin, path_tolerance_mm=path_tolerance_mm,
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

        def plan(curve: Any, tol: float, budget: float | None = budget,
                 seg_limits: MachineLimits = seg_limits, i: int = i,
                 line: int | None = seg.source_line) -> SegmentResult:
            return optimize_segment(curve, tol, seg_limits, model, margin_mm=margin_mm,
                                    time_limit_s=budget, index=i, source_line=line,
                                    use_nlp=use_nlp, planner=planner, solver=solver)

        if fit is None:
            result = plan(seg.curve, tolerance_mm)
        else:
            from optimizer.chains import plan_joined

            result = plan_joined(joined, i, tolerance_mm, plan,
                                 chosen=path_tolerance_mm is not None, time_limit_s=budget)
        results.append(result)
        if progress is not None:
            progress(1.0 - length_left / max(float(lengths.sum()), 1e-12))
    return ProgramResult(tuple(results), float(tolerance_mm), getattr(program, "source", None))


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
