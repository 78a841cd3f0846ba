"""check_profile: the first pass's one-evaluation check gives the reference numbers.

The reference is check_limits (axis_setpoints + finite differences) and
predict_errors (curve.geometry for the frame); check_profile evaluates the curve
once and takes the differences in a compiled loop. They must agree on every
sample, including where the curve's parametric speed is zero (its frame then
comes from the one-sided limits of curve.geometry) and with a feed limit.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from models.linear_arx import ArxRegressor
from optimizer.geometry.examples import butterfly_curve, random_nurbs
from optimizer.geometry.nurbs import Nurbs
from optimizer.planning.baseline import kinematic_baseline
from optimizer.planning.contour import predict_errors
from optimizer.planning.evaluation import check_profile
from optimizer.planning.limits import MachineLimits
from optimizer.planning.pipeline import check_limits, first_pass, jerk_limited_profile, time_scaled
from optimizer.planning.profile import TimedProfile, axis_setpoints


@pytest.fixture(scope="module")
def arx():
    """A stable linear ARX per axis, fitted to a lag-like response (any model will do)."""
    rng = np.random.default_rng(5)
    u = np.cumsum(rng.normal(size=20_000)) * 5.0
    y = np.zeros_like(u)
    for k in range(2, u.size):  # a second-order lag of the velocity demand
        y[k] = 1.6 * y[k - 1] - 0.64 * y[k - 2] + 1e-4 * u[k]

    return SimpleNamespace(x=ArxRegressor().fit(u, y), y=ArxRegressor().fit(u, 0.8 * y))


def _profile(curve, limits):
    return first_pass(curve, limits, kinematic_baseline(curve, limits)).profile


CURVES = {
    "butterfly": lambda: butterfly_curve(),
    # doubled control point: |C'| = 0 at u = 0, the profile starts on it
    "zero_speed_start": lambda: Nurbs([[0, 0], [0, 0], [100, 0], [100, 100], [200, 100]],
                                      degree=3, weights=[1, 2, 1, 0.5, 1]),
}


@pytest.mark.parametrize("name", sorted(CURVES))
@pytest.mark.parametrize("feed_max", [None, 300.0])
def test_check_profile_matches_the_reference_checks(name, feed_max, arx):
    curve = CURVES[name]()
    limits = MachineLimits(feed_max_mm_s=feed_max)
    prof = time_scaled(_profile(curve, MachineLimits()), 0.5)  # over the feed limit, if any
    ref_limits = check_limits(curve, prof, limits)
    ref_errors = predict_errors(curve, prof, arx)
    got = check_profile(curve, prof, limits, arx)
    np.testing.assert_array_equal(got.ratio, ref_limits.ratio)
    np.testing.assert_array_equal(got.order, ref_limits.order)
    np.testing.assert_allclose(got.errors_mm[:, 0], ref_errors.ex_mm, rtol=0, atol=1e-15)
    np.testing.assert_allclose(got.errors_mm[:, 1], ref_errors.ey_mm, rtol=0, atol=1e-15)
    np.testing.assert_allclose(got.contour_mm, ref_errors.contour_mm, rtol=1e-12, atol=1e-15)
    assert got.max_contour_error_mm == pytest.approx(ref_errors.max_contour_error_mm, rel=1e-12)
    assert got.worst == ref_limits.worst
    if feed_max is not None:  # the feed limit is what breaks
        assert got.worst > 1.0 and np.all(got.order[got.ratio > 1.0] == 1)
    # without a model: the same limit ratios and no errors
    bare = check_profile(curve, prof, limits)
    np.testing.assert_array_equal(bare.ratio, ref_limits.ratio)
    assert bare.errors_mm is None and bare.max_contour_error_mm == 0.0
    with pytest.raises(ValueError, match="without a model"):
        bare.predicted()
    # without limits: the same errors, every ratio 0
    errors_only = check_profile(curve, prof, None, arx)
    assert not errors_only.ratio.any()
    np.testing.assert_array_equal(errors_only.contour_mm, got.contour_mm)


def test_check_profile_sees_a_jerk_spike_on_one_sample():
    """A one-sample kink of s(t) must show in the ratio at that sample, as a jerk."""
    curve = butterfly_curve()
    prof = _profile(curve, MachineLimits())
    s = prof.s_mm.copy()
    k = s.size // 3
    s[k] += 1e-4  # 0.1 um: jerk 1e-4 / T^3 = 6.4e6 mm/s^3 along the path
    kinked = type(prof)(prof.sample_period_s, s)
    got = check_profile(curve, kinked, MachineLimits())
    ref = check_limits(curve, kinked, MachineLimits())
    np.testing.assert_array_equal(got.ratio, ref.ratio)
    assert got.order[k] == 3 and got.ratio[k] > 1.0
    assert np.abs(axis_setpoints(curve, kinked).jerk_mm_s3[k]).max() > 500_000.0


def test_at_a_zero_speed_cusp_the_frame_comes_from_the_curves_one_sided_limits(arx):
    """A triple control point stops the curve (|C'| = 0) inside it; a profile that dwells
    there while the servo still lags has a non-zero error at the stopped samples."""
    cp = [[0, 0], [10, 0], [20, 0], [30, 0], [30, 0], [30, 0], [30, 10], [30, 20], [30, 30]]
    curve = Nurbs(cp, degree=3, knots=[0, 0, 0, 0, 1, 2, 3, 4, 5, 6, 6, 6, 6])
    s_cusp = float(curve.arc_length.s_of_u(3.0))
    assert np.linalg.norm(curve.derivatives(np.array([3.0]), 1)[1][0]) == 0.0
    s = np.concatenate([np.linspace(0.0, s_cusp, 400), np.full(50, s_cusp)])
    prof = TimedProfile(2.5e-4, s)
    got = check_profile(curve, prof, MachineLimits(), arx)
    ref = predict_errors(curve, prof, arx)
    u = curve.arc_length.u_of_s(s)
    stopped = np.flatnonzero(np.linalg.norm(curve.derivatives(u, 1)[1], axis=-1) == 0.0)
    assert stopped.size > 10
    assert np.abs(got.errors_mm[stopped]).max() > 1e-4  # the servo still lags there
    np.testing.assert_allclose(got.contour_mm, ref.contour_mm, rtol=1e-12, atol=1e-15)
    assert np.abs(got.contour_mm[stopped]).max() > 1e-4


def test_a_non_planar_curve_is_refused_by_the_contour_estimate(arx):
    curve = Nurbs([[0, 0, 0], [10, 5, 1], [20, 0, 2], [30, 5, 3]], degree=3)
    prof = TimedProfile(2.5e-4, np.linspace(0.0, curve.length, 200))
    with pytest.raises(ValueError, match="planar"):
        check_profile(curve, prof, None, arx)


def test_a_nan_setpoint_fails_the_limit_check():
    """As np.max does for the reference check: a NaN never passes as within the limits."""
    from optimizer.planning.evaluation import _difference_kernel

    pos = np.column_stack([np.linspace(0.0, 1.0, 8), np.zeros(8)])
    pos[4, 1] = np.nan
    lim = np.array([[2500.0, 25_000.0, 500_000.0]] * 2)
    velocity, ratio = np.empty((8, 2)), np.empty(8)
    order, room = np.empty(8, dtype=np.int64), np.empty(8)
    _difference_kernel(pos, np.linspace(0.0, 1.0, 8), 2.5e-4, lim, 0.0, velocity, ratio, order,
                       room)
    assert np.isnan(ratio[4:]).all() and not np.isnan(ratio[:4]).any()
    assert not (ratio.max() <= 1.0)
    assert np.isnan(room[4:]).all() and room[0] == np.inf


def test_room_is_the_speed_up_to_the_first_limit():
    """``Check.room``: time-scaling a profile by its smallest room brings it to its limits."""
    c = random_nurbs(6, seed=2, area_mm=(100.0, 600.0))
    prof = jerk_limited_profile(c, MachineLimits().scaled(0.3)).profile
    assert check_profile(c, prof, MachineLimits(), None).room is None  # only when asked
    chk = check_profile(c, prof, MachineLimits(), None, room=True)
    assert chk.room is not None and chk.worst < 1.0
    q = float(np.min(chk.room))
    sped = check_profile(c, time_scaled(prof, q), MachineLimits(), None)
    assert 0.97 < sped.worst < 1.03  # (resampled at the new speed)

