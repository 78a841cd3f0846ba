"""The time warp that plays a checked profile faster where its limits leave room."""

from __future__ import annotations

import time

import numpy as np
import pytest

from optimizer.geometry.examples import random_nurbs
from optimizer.planning.baseline import kinematic_baseline
from optimizer.planning.constraints import ContourBound
from optimizer.planning.evaluation import check_profile
from optimizer.planning.limits import MachineLimits
from optimizer.planning.pipeline import first_pass, load_default_model
from optimizer.planning.profile import TimedProfile
from optimizer.planning.retime import _whole_samples, speed_up, warped

from .test_pipeline import assert_within_limits

LIMITS = MachineLimits()
T = 250e-6


@pytest.fixture(scope="module")
def curve():
    return random_nurbs(6, seed=7, area_mm=(300.0, 600.0))


@pytest.fixture(scope="module")
def jerk_limited(curve) -> TimedProfile:
    profile = first_pass(curve, LIMITS, kinematic_baseline(curve, LIMITS)).profile
    assert profile is not None
    return profile


def test_speed_up_shortens_the_first_pass_within_every_limit(curve, jerk_limited):
    out = speed_up(curve, jerk_limited, LIMITS)
    p = out.profile
    assert out.rounds >= 1 and out.checks > out.rounds
    assert p.duration_s < 0.97 * jerk_limited.duration_s
    assert out.before_s == jerk_limited.duration_s
    # the same path, from rest to rest, every limit on the sampled setpoints (finite
    # differences, the transitions from and to rest included)
    assert p.s_mm[0] == 0.0 and p.s_mm[-1] == jerk_limited.s_mm[-1]
    assert np.all(np.diff(p.s_mm) >= 0.0)
    assert_within_limits(curve, p, LIMITS)
    # the work is counted: every check's samples
    assert out.samples_checked >= p.s_mm.size + jerk_limited.s_mm.size


def test_speed_up_keeps_the_predicted_contour_error_within_the_target(curve, jerk_limited):
    model = load_default_model()
    before = check_profile(curve, jerk_limited, LIMITS, model).max_contour_error_mm
    # a target the profile just holds: slack only where its error is lower
    out = speed_up(curve, jerk_limited, LIMITS, model=model, bound=ContourBound(before))
    after = check_profile(curve, out.profile, LIMITS, model)
    assert after.max_contour_error_mm <= before
    assert after.worst <= 1.0 + 1e-9
    assert out.profile.duration_s <= jerk_limited.duration_s
    # without the tolerance the same profile gets faster still
    free = speed_up(curve, jerk_limited, LIMITS)
    assert free.profile.duration_s < out.profile.duration_s


def test_a_profile_without_room_comes_back_unchanged(curve, jerk_limited):
    once = speed_up(curve, jerk_limited, LIMITS).profile
    # the same profile at its limits everywhere it moves: a uniform speed-up to the first
    # limit, then asked again
    room = check_profile(curve, once, LIMITS, room=True).room
    assert room is not None and np.nanmin(room) == pytest.approx(1.0, abs=0.01)
    again = speed_up(curve, once, LIMITS, model=load_default_model(), bound=ContourBound(1e-9))
    # a target nothing holds: no try can pass, the input stands
    assert again.profile is once and again.rounds == 0


def test_a_deadline_in_the_past_returns_the_input(curve, jerk_limited):
    out = speed_up(curve, jerk_limited, LIMITS, deadline=time.perf_counter() - 1.0)
    assert out.profile is jerk_limited and out.checks == 0 and out.rounds == 0


def test_each_warped_stretch_saves_whole_samples():
    """Between the warped stretches the output is the input's samples shifted by a whole
    number of samples: the sampled jerk there does not move (it depends on where the
    samples fall)."""
    n = 4000
    t = np.arange(n) * T
    s = 100.0 * (1.0 - np.cos(np.pi * t / t[-1]))  # rest to rest
    profile = TimedProfile(T, s)
    k = np.arange(n)
    r = 1.0 + 0.3 * np.exp(-(((k - 800) / 150.0) ** 2)) + 0.2 * np.exp(-(((k - 3000) / 100.0) ** 2))
    r[(k > 1500) & (k < 2300)] = 1.0
    r[:300] = 1.0
    r[0] = 1.0
    q = _whole_samples(r)
    assert np.all(q >= 1.0) and np.all(q <= r + 1e-12)
    first = q[300:1500]
    saved = np.sum(1.0 - 1.0 / first)
    assert saved == pytest.approx(round(saved), abs=1e-9) and round(saved) >= 1
    out = warped(profile, q)
    shift = int(round(np.sum(1.0 - 1.0 / q[1:1600])))
    np.testing.assert_allclose(out.s_mm[1600 - shift:2300 - shift], s[1600:2300], atol=1e-9)
    # where r = 1 before any warp, the samples are the input's
    np.testing.assert_allclose(out.s_mm[:300], s[:300], atol=1e-12)
    assert out.s_mm[-1] == s[-1] and out.n_samples < n
