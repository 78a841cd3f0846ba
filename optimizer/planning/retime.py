"""Shorten a checked profile by a smooth time warp where its limits leave room.

The first pass (:func:`optimizer.planning.pipeline.first_pass`) shapes a profile through
its feed cap: the time-optimal feed under the cap, then a moving average that
bounds the jerk. The moving average has one width for the whole path, set by
the largest acceleration swing (``+a -> -a``), so every other transition, the
ramps from and to rest above all, comes out slower than the jerk limit
allows; raising the cap cannot help there, the feed is below it.

:func:`speed_up` plays the profile faster where it has room: sample ``k``
lasts ``T / r_k`` instead of ``T``, with ``r >= 1`` a smooth lower envelope of
the speed-up each sample's limits leave (``Check.room``: a uniform speed-up by
``r`` scales velocity, acceleration and jerk by ``r``, ``r^2``, ``r^3``), and,
with a model, of the slack of the predicted contour error (taken as
proportional to the feed); the warped ``s(t)`` is resampled at the command
period by a cubic spline through the samples. A varying ``r`` adds terms in
``dr/dt`` and ``d2r/dt2`` (the jerk gets ``v r^2 d2r/dt2``), so the envelope
is smoothed over ``PlannerSettings.warp_span_s`` on each side, and the whole profile is
checked again: where it breaks a limit or the tolerance the warp is cut back
around that place (``warp_cut``) and tried again. Only a profile that passed
every check is returned.

The sampled jerk of the first pass's profiles depends on where the samples fall
(the moving average turns each acceleration step of its feed table into a
one-sample spike): shifting a profile by a fraction of a sample changed its
sampled jerk by a few percent of the limit. Places within ``warp_tight`` of a
limit (or of the target) are therefore left unwarped, and each stretch between
them saves a whole number of samples (:func:`_whole_samples`): there the warped
profile is the input's samples, shifted.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.ndimage import maximum_filter1d, minimum_filter1d

from optimizer.geometry.path import Path
from optimizer.planning.constraints import ContourBound
from optimizer.planning.contour import ErrorModel
from optimizer.planning.evaluation import check_profile
from optimizer.planning.limits import MachineLimits
from optimizer.planning.profile import TimedProfile
from optimizer.planning.settings import DEFAULT_SETTINGS, PlannerSettings

__all__ = ["Retimed", "speed_up", "warped"]

@dataclass(frozen=True)
class Retimed:
    """Outcome of :func:`speed_up`: the profile (the input if nothing passed), the
    checks made and their samples, the rounds that shortened it, and the input
    (``original``)."""

    profile: TimedProfile
    checks: int
    samples_checked: int
    rounds: int
    original: TimedProfile

    @property
    def before_s(self) -> float:
        """Duration of the input profile, s."""
        return self.original.duration_s


def _box(x: np.ndarray, n: int) -> np.ndarray:
    """Centred moving average over ``n`` samples, the ends held."""
    if n <= 1:
        return x
    padded = np.concatenate([np.full(n, x[0]), x, np.full(n, x[-1])])
    c = np.concatenate([[0.0], np.cumsum(padded)])
    idx = np.arange(x.size) + n - n // 2
    out: np.ndarray = (c[idx + n] - c[idx]) / n
    return out


def _smooth(x: np.ndarray, half: int) -> np.ndarray:
    """Three moving averages of ``2 half / 3`` samples (a quadratic spline kernel of
    ``2 half`` samples): continuous slope."""
    for _ in range(3):
        x = _box(x, max(1, (2 * half) // 3))
    return x


def _lower_envelope(q: np.ndarray, half: int) -> np.ndarray:
    """Smooth and below ``q`` (up to rounding): the minimum over ``+-half``, smoothed over
    a kernel no wider."""
    return _smooth(minimum_filter1d(q, size=2 * half + 1, mode="nearest"), half)


def _whole_samples(r: np.ndarray) -> np.ndarray:
    """``r`` with ``r - 1`` scaled down on each stretch where ``r > 1`` so that the stretch
    saves a whole number of sample periods (none: ``r = 1`` there)."""
    free = r > 1.0
    edges = np.flatnonzero(np.diff(np.concatenate([[0], free.astype(np.int8), [0]])))
    if not edges.size:
        return r
    lo, hi = edges[::2], edges[1::2]
    excess = r - 1.0
    which = np.full(r.size, -1)
    for i, (a, b) in enumerate(zip(lo.tolist(), hi.tolist(), strict=True)):
        which[a:b] = i
    inside = which >= 0

    def saving(c: np.ndarray) -> np.ndarray:
        # saved samples per stretch with r - 1 scaled by c (per stretch)
        rr = 1.0 + c[which[inside]] * excess[inside]
        return np.bincount(which[inside], weights=1.0 - 1.0 / rr, minlength=lo.size)

    want = np.floor(saving(np.ones(lo.size)) + 1e-9)
    a = np.zeros(lo.size)
    b = np.ones(lo.size)
    for _ in range(60):  # bisection on every stretch at once (saving rises with c)
        mid = 0.5 * (a + b)
        short = saving(mid) < want
        a = np.where(short, mid, a)
        b = np.where(short, b, mid)
    out = r.copy()
    c = np.where(want > 0, b, 0.0)
    out[inside] = 1.0 + c[which[inside]] * excess[inside]
    return out


def warped(profile: TimedProfile, speed_up_by: np.ndarray) -> TimedProfile:
    """``profile`` with sample ``k`` lasting ``T / speed_up_by[k]`` (``k >= 1``), resampled
    every ``T`` by a cubic spline through the samples (slope 0 at both ends: at rest)."""
    T = profile.sample_period_s
    s = profile.s_mm
    tau = np.concatenate([[0.0], np.cumsum(T / speed_up_by[1:])])
    n = int(np.ceil(tau[-1] / T - 1e-9)) + 1
    spline = CubicSpline(tau, s, bc_type="clamped")
    out = spline(np.minimum(np.arange(n) * T, tau[-1]))
    out = np.minimum(np.maximum.accumulate(np.maximum(out, s[0])), s[-1])
    out[0] = s[0]
    out[-1] = s[-1]
    return TimedProfile(T, out)


def _room(check: Any, target_mm: float | None, memory: int,
          settings: PlannerSettings) -> tuple[np.ndarray, np.ndarray]:
    """The speed-up each sample leaves (at most ``room_max``), and where the profile is
    within ``warp_tight`` of a bound."""
    room_max = settings.room_max
    q = np.minimum(np.nan_to_num(check.room, nan=1.0, posinf=room_max), room_max)
    tight = check.ratio >= settings.warp_tight
    if target_mm is not None:
        # the error at k answers to the feed up to error_memory_s before it
        e = maximum_filter1d(np.abs(check.contour_mm), size=memory + 1, origin=-(memory // 2))
        e = maximum_filter1d(e, size=2 * memory + 1, mode="nearest")
        q = np.minimum(q, target_mm / np.maximum(e, 1e-12))
        tight = tight | (e >= settings.warp_tight * target_mm)
    return q, maximum_filter1d(tight.astype(np.int8), size=9) > 0


def _one_round(curve: Path, profile: TimedProfile, limits: MachineLimits,
               model: ErrorModel | None, target_mm: float | None,
               deadline: float | None,
               settings: PlannerSettings) -> tuple[TimedProfile | None, int, int]:
    """One round of warps of ``profile``: up to ``warp_tries`` tries, each checked, the
    warp cut back around what broke; the first that passes (``None``: none), and the
    checks and samples checked."""
    T = profile.sample_period_s
    half = max(1, int(round(settings.warp_span_s / T)))
    memory = max(1, int(round(settings.error_memory_s / T)))
    check = check_profile(curve, profile, limits, model, room=True)
    checks, samples = 1, profile.s_mm.size
    q, tight = _room(check, target_mm, memory, settings)
    # no warp where tight, rising smoothly away from it
    taper = _smooth(minimum_filter1d((~tight).astype(float), size=2 * half + 1), half)
    taper[tight] = 0.0
    excess = np.maximum(_lower_envelope(q, half) - 1.0, 0.0) * taper
    share = np.full(q.size, settings.warp_share)
    cut_memory = settings.cut_memory
    for _ in range(settings.warp_tries):
        if deadline is not None and time.perf_counter() > deadline:
            break
        r = 1.0 + excess * share
        r[0] = 1.0
        r = _whole_samples(r)
        if not (r > 1.0).any():
            break
        trial = warped(profile, r)
        c = check_profile(curve, trial, limits, model)
        checks += 1
        samples += trial.s_mm.size
        bad = c.ratio > 1.0 + 1e-9
        bad_error = np.zeros(bad.shape, dtype=bool)
        if target_mm is not None:
            assert c.contour_mm is not None
            bad_error = np.abs(c.contour_mm) > target_mm
        if not (bad.any() or bad_error.any()):
            return trial, checks, samples
        # back to the input's samples (by arc length), cut the warp around them (and,
        # for an error, over the feed it answers to: up to cut_memory before)
        n = profile.s_mm.size
        mask = np.zeros(n)
        mask[np.clip(np.searchsorted(profile.s_mm, trial.s_mm[bad | bad_error]), 0, n - 1)] = 1.0
        bump = maximum_filter1d(mask, size=2 * half + 1)
        if bad_error.any():
            k = np.clip(np.searchsorted(profile.s_mm, trial.s_mm[bad_error]), 0, n - 1)
            back = np.zeros(n)
            back[k] = 1.0
            bump = np.maximum(bump, maximum_filter1d(back, size=cut_memory * memory + 1,
                                                     origin=-((cut_memory * memory) // 2)))
        for _ in range(3):
            bump = _box(bump, 2 * half)
        share = share * (1.0 - settings.warp_cut * np.clip(bump / bump.max(), 0.0, 1.0))
    return None, checks, samples


def speed_up(
    curve: Path,
    profile: TimedProfile,
    limits: MachineLimits,
    *,
    model: ErrorModel | None = None,
    bound: ContourBound | None = None,
    deadline: float | None = None,
    settings: PlannerSettings = DEFAULT_SETTINGS,
) -> Retimed:
    """The shortest profile of up to ``settings.warp_rounds`` warps of ``profile`` that keeps
    every axis limit (and, with ``model`` and ``bound``, the predicted |contour
    error| within ``bound.target_mm``); ``profile`` itself if none does.

    ``profile`` should pass those checks itself (the warp only speeds up where they
    leave room). ``deadline`` (a ``time.perf_counter()`` value) ends the rounds; they
    also end when one shortens the profile by less than ``settings.warp_min_gain``.
    """
    target_mm = None if bound is None or model is None else bound.target_mm
    if target_mm is None:
        model = None
    best = profile
    checks = samples = rounds = 0
    for _ in range(settings.warp_rounds):
        if best.s_mm.size < 4 or (deadline is not None and time.perf_counter() > deadline):
            break
        trial, n_checks, n_samples = _one_round(curve, best, limits, model, target_mm, deadline,
                                                settings)
        checks += n_checks
        samples += n_samples
        if trial is None or trial.duration_s >= best.duration_s:
            break
        gain = 1.0 - trial.duration_s / best.duration_s
        best = trial
        rounds += 1
        if gain < settings.warp_min_gain:
            break
    return Retimed(best, checks, samples, rounds, profile)
