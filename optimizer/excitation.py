"""The identification excitation: a random NURBS run with a feed that shakes every axis.

The paper identifies its NARX models on data from one long run along a random
cubic NURBS with control points anywhere in the 0..1200 mm square, with a
feedrate profile that forces large and varied velocity, acceleration and jerk
on each axis within the machine limits (v 2500 mm/s, a 25000 mm/s^2,
j 500000 mm/s^3). This module builds that run.

How the feed is built (all seeded, deterministic):

1. A random feed target along the path: stretches of random length (20..1500 mm)
   at random levels (log-uniform 2..2500 mm/s, with extra weight on the top
   speed), a few full stops, and a random tangential acceleration per stretch.
2. A curvature cap: at constant feed the axis accelerations are
   ``x''(s) v**2`` and the jerks ``x'''(s) v**3``; the cap keeps them at half
   the limits so the tangential part has room.
3. A forward-backward pass on ``v**2`` (constant tangential acceleration between
   grid points) gives an acceleration-limited feed along ``s``; it is timed at
   the command period (:func:`optimizer.planning.profile.profile_from_feed_table`).
4. ``s(t)`` is smoothed by two moving averages in time, which bounds the jerk
   (a box of width ``Tb`` turns an acceleration step ``da`` into a ramp of jerk
   ``da / Tb``) and keeps the run rest-to-rest.
5. The sampled setpoints are checked against the limits with the same backward
   differences the drives see; where a sample exceeds 98 % of a limit, the cap
   is lowered around that place and steps 3..5 repeat.

The run covers as much of the path as fits into ``n_samples`` and ends at rest;
any samples left over are held at rest (real data: the machine standing still).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from models.constants import COMMAND_PERIOD_S, IDENTIFICATION_SAMPLES
from optimizer.planning.limits import MachineLimits
from optimizer.planning.profile import (
    Setpoints,
    TimedProfile,
    axis_setpoints,
    profile_from_feed_table,
)

if TYPE_CHECKING:
    from optimizer.geometry.nurbs import Nurbs

__all__ = ["ExcitationReport", "IdentificationRun", "identification_run", "range_coverage"]

logger = logging.getLogger(__name__)

#: Fraction of a limit the check in step 5 allows a sample to reach.
_CHECK_FRACTION = 0.98


@dataclass(frozen=True)
class ExcitationReport:
    """What the excitation reached, per axis (index 0 = X, 1 = Y).

    ``coverage_*`` is the fraction of 20 equal bins of ``[0, limit]`` of the
    magnitude that hold at least 0.1 % of the samples; ``reached_*`` the maxima
    of the sampled setpoints; ``limit_*`` the limits they were checked against.
    """

    reached_v_mm_s: tuple[float, float]
    reached_a_mm_s2: tuple[float, float]
    reached_jerk_mm_s3: tuple[float, float]
    limit_v_mm_s: tuple[float, float]
    limit_a_mm_s2: tuple[float, float]
    limit_jerk_mm_s3: tuple[float, float]
    coverage_v: tuple[float, float]
    coverage_a: tuple[float, float]
    coverage_jerk: tuple[float, float]
    path_length_used_mm: float
    moving_time_s: float
    repair_iterations: int

    def to_dict(self) -> dict[str, object]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


@dataclass(frozen=True)
class IdentificationRun:
    """The identification run: path, timed profile, its setpoints and a report."""

    curve: object
    profile: TimedProfile
    setpoints: Setpoints
    report: ExcitationReport
    seed: int = field(default=0)


def range_coverage(values: np.ndarray, limit: float, *, bins: int = 20,
                   min_fraction: float = 1e-3) -> float:
    """Fraction of ``bins`` equal bins of ``[0, limit]`` holding >= ``min_fraction`` of samples."""
    hist, _ = np.histogram(np.abs(values), bins=bins, range=(0.0, limit))
    return float(np.mean(hist >= min_fraction * values.size))


@njit(cache=True)
def _forward_backward(v_cap: np.ndarray, a_t: np.ndarray, ds: float) -> np.ndarray:
    """Acceleration-limited feed on a uniform grid: v**2 changes by at most 2 a ds per step."""
    n = v_cap.size
    v = v_cap.copy()
    v[0] = 0.0
    v[n - 1] = 0.0
    for i in range(1, n):
        lim = math.sqrt(v[i - 1] * v[i - 1] + 2.0 * a_t[i - 1] * ds)
        if v[i] > lim:
            v[i] = lim
    for i in range(n - 2, -1, -1):
        lim = math.sqrt(v[i + 1] * v[i + 1] + 2.0 * a_t[i] * ds)
        if v[i] > lim:
            v[i] = lim
    return v


def _quantize(v_mm_s: np.ndarray) -> np.ndarray:
    """Round feeds to 1e-6 mm/s (see :func:`_build`)."""
    return np.round(v_mm_s, 6)


def _smooth_rest_to_rest(s: np.ndarray, width: int) -> np.ndarray:
    """Two moving averages of ``width`` samples; pads with the rest positions at both ends."""
    out = s
    kernel = np.full(width, 1.0 / width)
    for _ in range(2):
        padded = np.concatenate([np.full(width - 1, out[0]), out, np.full(width - 1, out[-1])])
        out = np.convolve(padded, kernel, mode="valid")
    return out


def _arc_derivatives(curve: Nurbs,
                     s_grid: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """|x'(s)|, |x''(s)|, |x'''(s)| per axis on ``s_grid`` (arc-length derivatives)."""
    u = curve.arc_length.u_of_s(s_grid)
    d = curve.derivatives(u, order=3)
    c1, c2, c3 = d[1], d[2], d[3]
    speed = np.linalg.norm(c1, axis=1)[:, None]
    speed = np.maximum(speed, 1e-12)
    t = c1 / speed
    # dt/du etc. by the chain rule: x_s = C'/|C'|, x_ss, x_sss from u-derivatives.
    sd = np.sum(c1 * c2, axis=1)[:, None] / speed  # d|C'|/du
    x1 = t
    x2 = (c2 - t * sd) / speed**2
    sdd = (np.sum(c2 * c2, axis=1)[:, None] + np.sum(c1 * c3, axis=1)[:, None] - sd**2) / speed
    x3 = (c3 - 3.0 * x2 * speed * sd - t * sdd) / speed**3
    return np.abs(x1), np.abs(x2), np.abs(x3)


def _random_target(rng: np.random.Generator, s_grid: np.ndarray, v_top: float,
                   a_top: float) -> tuple[np.ndarray, np.ndarray]:
    """Random piecewise-constant feed target and tangential acceleration along ``s_grid``.

    Each stretch lasts a random time (log-uniform 0.05..1.5 s, slow ones at most
    0.5 s) at a random level (30 % at the top speed, 45 % log-uniform
    100..``v_top`` mm/s, 25 % log-uniform 2..100 mm/s; 4 % of the stretches
    start with a full stop), so slow and fast motion share the run fairly.
    """
    n = s_grid.size
    target = np.empty(n)
    a_t = np.empty(n)
    length = s_grid[-1]
    i0 = 0
    s0 = 0.0
    while i0 < n:
        r = rng.uniform()
        stop = r >= 0.96
        if r < 0.30:
            level = v_top
        elif r < 0.75:
            level = float(np.exp(rng.uniform(np.log(100.0), np.log(v_top))))
        else:
            level = float(np.exp(rng.uniform(np.log(2.0), np.log(100.0))))
        longest = 1.5 if level >= 100.0 else 0.5
        duration = float(np.exp(rng.uniform(np.log(0.05), np.log(longest))))
        s1 = min(length, s0 + max(2.0, level * duration))
        i1 = max(i0 + 1, int(np.searchsorted(s_grid, s1, side="right")))
        target[i0:i1] = level
        if stop:
            target[i0] = 0.0
        a_t[i0:i1] = a_top * rng.uniform(0.15, 1.0)
        i0, s0 = i1, s1
    return target, a_t


def _build(curve: Nurbs, s_end: float, rng_seed: int, limits: MachineLimits, T: float,
           max_repairs: int, *, check: bool = True) -> tuple[TimedProfile, Setpoints | None, int]:
    ds = 0.25
    n_grid = max(3, int(math.ceil(s_end / ds)) + 1)
    s_grid = np.linspace(0.0, s_end, n_grid)
    ds = float(s_grid[1] - s_grid[0])
    ax = limits.axes
    v_lim = np.array([a.v_max_mm_s for a in ax])
    a_lim = np.array([a.a_max_mm_s2 for a in ax])
    j_lim = np.array([a.jerk_max_mm_s3 for a in ax])
    v_top = float(v_lim.min()) if limits.feed_max_mm_s is None else min(
        float(v_lim.min()), limits.feed_max_mm_s)
    rng = np.random.default_rng(rng_seed)
    target, a_t = _random_target(rng, s_grid, v_top, 0.5 * float(a_lim.min()))
    d1, d2, d3 = _arc_derivatives(curve, s_grid)
    cap = np.concatenate(
        [
            v_lim / np.maximum(d1, 1e-12),
            np.sqrt(0.5 * a_lim / np.maximum(d2, 1e-12)),
            np.cbrt(0.5 * j_lim / np.maximum(d3, 1e-12)),
        ],
        axis=1,
    ).min(axis=1)
    # Quantized, so that float noise from the geometry kernels (1e-15 between
    # builds of the same code) cannot flip a repair decision below and change
    # the whole run: the run, and the hash of the data a model is trained on,
    # are the same on every machine.
    cap = _quantize(np.minimum(cap, target))
    # Jerk smoothing width: a step of the tangential acceleration a_t becomes a
    # ramp over the two boxes; keep the tangential jerk at half the limit.
    width = max(2, int(round(2.0 * float(a_t.max()) / (0.5 * float(j_lim.min())) / T)))
    for repair in range(max_repairs + 1):
        v = _forward_backward(cap, a_t, ds)
        # keep every grid feed strictly positive between stops for the timing
        v[1:-1] = np.maximum(v[1:-1], 1e-3)
        raw = profile_from_feed_table(s_grid, v, sample_period_s=T)
        s_t = _smooth_rest_to_rest(raw.s_mm, width)
        profile = TimedProfile(T, np.clip(s_t, 0.0, curve.length))
        if not check:
            return profile, None, 0
        sp = axis_setpoints(curve, profile)
        ratios = np.stack(
            [
                np.abs(sp.velocity_mm_s).max(axis=1) / v_lim.min(),
                np.abs(sp.acceleration_mm_s2).max(axis=1) / a_lim.min(),
                np.abs(sp.jerk_mm_s3).max(axis=1) / j_lim.min(),
            ]
        )
        bad = (ratios > _CHECK_FRACTION).any(axis=0)
        if not bad.any():
            return profile, sp, repair
        # Lower the cap around every offending place (by position along s) by
        # the factor that would bring it back at constant feed, where velocity,
        # acceleration and jerk scale with feed, feed**2 and feed**3.
        s_bad = profile.s_mm[bad]
        feed_bad = np.maximum(profile.feed_mm_s[bad], 1e-3)
        powers = np.array([1.0, 0.5, 1.0 / 3.0])[:, None]
        factor = np.min((0.95 * _CHECK_FRACTION / np.maximum(ratios[:, bad], 1e-12)) ** powers,
                        axis=0)
        factor = np.clip(factor, 0.02, 0.9)
        reach = feed_bad * width * T + 2.0
        lo = np.searchsorted(s_grid, s_bad - reach)
        hi = np.searchsorted(s_grid, s_bad + reach, side="right")
        scale = np.ones(s_grid.size)
        for a, b, f in zip(lo, hi, factor, strict=True):
            scale[a:b] = np.minimum(scale[a:b], f)
        cap = _quantize(cap * scale)
        logger.debug(
            "excitation repair %d: %d samples over a limit, at feeds %.1f..%.1f mm/s",
            repair, int(bad.sum()), float(feed_bad.min()), float(feed_bad.max()),
        )
    raise RuntimeError(f"excitation still violates the limits after {max_repairs} repairs")


def identification_run(
    n_samples: int = IDENTIFICATION_SAMPLES,
    *,
    seed: int = 0,
    limits: MachineLimits | None = None,
    sample_period_s: float = COMMAND_PERIOD_S,
    n_control_points: int | None = None,
    max_repairs: int = 40,
) -> IdentificationRun:
    """The paper's identification run on a random cubic NURBS over the work area.

    Parameters
    ----------
    n_samples : int
        Length of the run in command samples (default 455,559 = 113.9 s at 250 us).
    seed : int
        Seeds the random path and the random feed target.
    limits : MachineLimits, optional
        Axis limits the sampled setpoints must respect (default: the paper's).
    n_control_points : int, optional
        Control points of the random path; by default enough for the run.

    Returns
    -------
    IdentificationRun
        ``profile.n_samples == n_samples``; the run starts and ends at rest.
    """
    from optimizer.geometry.examples import random_nurbs  # geometry lives beside this module

    limits = MachineLimits() if limits is None else limits
    T = sample_period_s
    duration = (n_samples - 1) * T
    if n_samples < 1000:
        raise ValueError(f"n_samples must be >= 1000, got {n_samples}")
    if n_control_points is None:
        # about 0.35 m of path per control point, under 1 m/s on average
        n_control_points = max(8, int(duration * 1000.0 / 350.0) + 8)
    curve = random_nurbs(n_control_points, seed=seed)
    # First build over a generous stretch of the path, then cut it where the
    # run's time is nearly used up and build again (the random target is a
    # function of s, so the second build is the first one with a stop at the cut).
    rough, _, _ = _build(curve, curve.length, seed + 1, limits, T, 0, check=False)
    s_end = curve.length
    if rough.n_samples > n_samples:
        s_end = float(rough.s_mm[int(0.97 * (n_samples - 1))])
    profile, sp, repairs = _build(curve, s_end, seed + 1, limits, T, max_repairs)
    for _attempt in range(6):
        if profile.n_samples <= n_samples:
            break
        s_end = float(profile.s_mm[int(0.985 * (n_samples - 1)) - (_attempt * n_samples) // 50])
        profile, sp, repairs = _build(curve, s_end, seed + 1, limits, T, max_repairs)
    else:
        raise RuntimeError("could not fit the identification run into n_samples")
    if profile.n_samples > n_samples:
        raise RuntimeError("identification profile longer than n_samples")
    moving = profile.duration_s
    rest = np.full(n_samples - profile.n_samples, profile.s_mm[-1])
    s_full = np.concatenate([profile.s_mm, rest])
    profile = TimedProfile(T, s_full)
    sp = axis_setpoints(curve, profile)
    ax_x, ax_y = limits.axes
    lim_v = (ax_x.v_max_mm_s, ax_y.v_max_mm_s)
    lim_a = (ax_x.a_max_mm_s2, ax_y.a_max_mm_s2)
    lim_j = (ax_x.jerk_max_mm_s3, ax_y.jerk_max_mm_s3)

    def coverage(values: np.ndarray, limit: tuple[float, float]) -> tuple[float, float]:
        return range_coverage(values[:, 0], limit[0]), range_coverage(values[:, 1], limit[1])

    report = ExcitationReport(
        reached_v_mm_s=tuple(np.abs(sp.velocity_mm_s).max(axis=0).tolist()),
        reached_a_mm_s2=tuple(np.abs(sp.acceleration_mm_s2).max(axis=0).tolist()),
        reached_jerk_mm_s3=tuple(np.abs(sp.jerk_mm_s3).max(axis=0).tolist()),
        limit_v_mm_s=lim_v,
        limit_a_mm_s2=lim_a,
        limit_jerk_mm_s3=lim_j,
        coverage_v=coverage(sp.velocity_mm_s, lim_v),
        coverage_a=coverage(sp.acceleration_mm_s2, lim_a),
        coverage_jerk=coverage(sp.jerk_mm_s3, lim_j),
        path_length_used_mm=float(profile.s_mm[-1]),
        moving_time_s=float(moving),
        repair_iterations=repairs,
    )
    return IdentificationRun(curve=curve, profile=profile, setpoints=sp, report=report, seed=seed)
