"""The feed override that holds the tolerance: what a machinist would do without the optimizer.

Without a contour-error-aware plan, the way to hold a tolerance is the feed
override knob: run the CNC's own jerk-limited plan (every cutting segment's
jerk-limited kinematic profile, :func:`optimizer.planning.pipeline.jerk_limited_segment`)
and turn the whole program down by one factor until the contour error fits.
This module finds that factor on the same model and against the same target
as the optimizer (predicted ``|contour| <= tolerance - margin`` and every axis
limit), so the page can set the optimized cycle time against it.

Slowing ``s(t)`` by ``f`` scales velocity, acceleration and jerk by ``f``,
``f**2``, ``f**3``: the limits still hold. The contour error is not monotonic in
speed, so the search is the knob's: from 100 % down through
:data:`OVERRIDE_STEPS` to the first factor that holds, then
:data:`BISECTIONS` bisections (in log factor) between it and the faster one
that did not.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

__all__ = ["BISECTIONS", "OVERRIDE_STEPS", "feed_override"]

#: Overrides tried from the top, as fractions of the programmed plan's speed.
OVERRIDE_STEPS = (1.0, 0.5, 0.25, 0.1, 0.05)
#: Bisections between the first step that holds and the faster one (a factor to about 2 %).
BISECTIONS = 6


def feed_override(request: dict[str, Any], result: dict[str, Any],
                  models_dir: Path | None = None) -> dict[str, Any]:
    """The largest uniform feed override of the jerk-limited plan that holds the tolerance.

    Parameters
    ----------
    request : dict
        The optimize request (toolpath, tolerance, limits, model, programmed_feed).
    result : dict
        Its result (``ProgramResult.to_dict()``): each segment's margin gives the target.
    models_dir : Path, optional
        Where the service's models are.

    Returns
    -------
    dict
        ``factor`` (0..1] and ``cycle_time_s`` (the slowed plan's motion time,
        s), ``jerk_limited_cycle_time_s`` (at 100 %) and
        ``max_contour_error_mm`` (predicted, at ``factor``); ``factor`` and
        ``cycle_time_s`` are ``None`` when no override down to the smallest step
        holds (``message`` says why).
    """
    from optimizer.planning.evaluation import check_profile
    from optimizer.planning.limits import MachineLimits
    from optimizer.planning.pipeline import jerk_limited_segment, time_scaled
    from optimizer.planning.settings import DEFAULT_SETTINGS
    from service import engine

    program = engine.load_program(request["toolpath"])
    segments = list(program.segments)
    if len(segments) != len(result["segments"]):
        raise engine.ResultMismatch("result and toolpath disagree on the number of segments")
    limits = MachineLimits.from_dict(request.get("limits") or {}, source="limits")
    model = engine._load_model(request.get("model") or "default", models_dir)
    tolerance_mm = float(request["tolerance_mm"])
    plans = []
    for seg, seg_result in zip(segments, result["segments"], strict=True):
        seg_limits = limits
        if request.get("programmed_feed") and seg.feed_mm_min:
            cap = seg.feed_mm_min / 60.0
            if limits.feed_max_mm_s is not None:
                cap = min(cap, limits.feed_max_mm_s)
            seg_limits = dataclasses.replace(limits, feed_max_mm_s=cap)
        try:
            profile = jerk_limited_segment(seg.curve, seg_limits)
        except Exception as err:  # JerkLimitFailed: no jerk-limited plan to turn down
            return _none(f"segment {seg_result['index'] + 1}: no jerk-limited plan ({err})")
        target_mm = tolerance_mm - float(seg_result.get("margin_mm") or 0.0)
        plans.append((seg.curve, profile, seg_limits, target_mm))
    full_s = sum(p.duration_s for _, p, _, _ in plans)

    def run(factor: float) -> float | None:
        """Largest predicted |contour error| at ``factor``, or None if it does not hold."""
        worst = 0.0
        for curve, profile, seg_limits, target_mm in plans:
            slowed = profile if factor == 1.0 else time_scaled(profile, factor)
            check = check_profile(curve, slowed, seg_limits, model)
            if check.worst > 1.0 + DEFAULT_SETTINGS.limit_rtol \
                    or check.max_contour_error_mm > target_mm:
                return None
            worst = max(worst, check.max_contour_error_mm)
        return worst

    faster = None
    best: tuple[float, float] | None = None
    for factor in OVERRIDE_STEPS:
        held_mm = run(factor)
        if held_mm is not None:
            best = (factor, held_mm)
            break
        faster = factor
    if best is None:
        return _none(f"no override down to {OVERRIDE_STEPS[-1]:.0%} holds the tolerance",
                     full_s)
    if faster is not None:
        lo, hi = math.log(best[0]), math.log(faster)
        for _ in range(BISECTIONS):
            mid = 0.5 * (lo + hi)
            held_mm = run(math.exp(mid))
            if held_mm is not None:
                lo, best = mid, (math.exp(mid), held_mm)
            else:
                hi = mid
    factor, held_mm = best
    cycle_s = (full_s if factor == 1.0
               else sum(time_scaled(p, factor).duration_s for _, p, _, _ in plans))
    return {"factor": factor, "cycle_time_s": cycle_s, "jerk_limited_cycle_time_s": full_s,
            "max_contour_error_mm": held_mm, "message": ""}


def _none(message: str, full_s: float | None = None) -> dict[str, Any]:
    return {"factor": None, "cycle_time_s": None, "jerk_limited_cycle_time_s": full_s,
            "max_contour_error_mm": None, "message": message}
