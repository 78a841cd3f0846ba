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
from optimizer.baseline import kinematic_baseline
from optimizer.contour import predict_errors
from optimizer.evaluation import check_profile
from optimizer.examples import butterfly_curve
from optimizer.limits import MachineLimits
from optimizer.nurbs import Nurbs
from optimizer.pipeline import check_limits, first_pass, time_scaled
from optimizer.profile import axis_setpoints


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
    if feed_max is not None:
        assert got.worst > 1.0 and set(np.unique(got.order)) >= {1}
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
    assert axis_setpoints(curve, kinked).jerk_mm_s3.shape == (s.size, 2)
