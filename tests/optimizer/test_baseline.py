"""toppra baseline: closed-form cases, caps, limits at the grid and on the samples."""

from __future__ import annotations

import numpy as np
import pytest

from optimizer.geometry.examples import circle, line_nurbs
from optimizer.planning.baseline import kinematic_baseline
from optimizer.planning.limits import AxisLimits, MachineLimits
from optimizer.planning.pipeline import check_limits


def test_straight_line_is_bang_bang_with_cruise():
    # 500 mm along X, v 2500 mm/s, a 25000 mm/s^2: T = L/v + v/a = 0.3 s
    c = line_nurbs((0.0, 0.0), (500.0, 0.0))
    b = kinematic_baseline(c, MachineLimits())
    assert b.cycle_time_s == pytest.approx(0.3, rel=2e-3)
    assert b.profile.duration_s == pytest.approx(b.cycle_time_s, abs=2.5e-4)
    assert b.feed_mm_s.max() == pytest.approx(2500.0, rel=1e-6)


def test_diagonal_line_uses_both_axes_and_the_feed_limit():
    c = line_nurbs((0.0, 0.0), (400.0, 400.0))
    L = c.length
    v, a = 2500 * np.sqrt(2), 25000 * np.sqrt(2)
    b = kinematic_baseline(c, MachineLimits())
    assert b.cycle_time_s == pytest.approx(L / v + v / a, rel=2e-3)
    capped = kinematic_baseline(c, MachineLimits(feed_max_mm_s=1000.0))
    assert capped.cycle_time_s == pytest.approx(L / 1000 + 1000 / a, rel=2e-3)
    assert capped.feed_mm_s.max() <= 1000.0 * (1 + 1e-9)


def test_feed_cap_array_and_sets():
    c = circle(50.0)
    b = kinematic_baseline(c)
    cap = np.full(b.s_grid_mm.size, 300.0)
    slow = kinematic_baseline(c, s_grid_mm=b.s_grid_mm, feed_cap_mm_s=cap)
    assert slow.feed_mm_s.max() <= 300.0 * (1 + 1e-9)
    assert slow.cycle_time_s > b.cycle_time_s
    # the optimum lies below the maximum velocity curve and in the controllable set
    assert np.all(b.feed_mm_s <= b.max_velocity_mm_s * (1 + 1e-6) + 1e-9)
    assert np.all(b.feed_mm_s <= b.controllable_mm_s * (1 + 1e-6) + 1e-9)
    assert b.controllable_mm_s[-1] == pytest.approx(0.0, abs=1e-6)
    # centripetal limit of a circle: v^2 / R <= a on the axis that carries it
    assert b.max_velocity_mm_s[len(b.max_velocity_mm_s) // 2] <= np.sqrt(25000 * 50) * 1.5


def test_axis_limits_hold_at_the_grid_and_on_samples():
    c = circle(80.0)
    lim = MachineLimits(AxisLimits(2000, 20000, 1e6), AxisLimits(1500, 15000, 1e6))
    b = kinematic_baseline(c, lim)
    # sampled setpoints (finite differences): velocity within 0.5 %, acceleration
    # within 5 % (constraint only at grid points, constant-acceleration timing);
    # jerk is unbounded (toppra has no jerk limits), not checked.
    lc = check_limits(c, b.profile, lim)
    v = np.array(lc.reached["v_max_mm_s"])
    a = np.array(lc.reached["a_max_mm_s2"])
    assert np.all(v <= np.array([2000, 1500]) * 1.005)
    assert np.all(a <= np.array([20000, 15000]) * 1.05)


def test_bad_cap_is_refused():
    from optimizer.errors import ProfileError

    c = circle(10.0)
    b = kinematic_baseline(c)
    with pytest.raises(ProfileError, match="feed_cap_mm_s"):
        kinematic_baseline(c, s_grid_mm=b.s_grid_mm, feed_cap_mm_s=np.zeros(3))


def test_a_gear_under_a_low_override_solves_and_keeps_the_limits():
    """g6_ruota_dentata scaled to 1000 mm, limits at 6.2 %: toppra reports the instance
    "not controllable" with the time unit that makes the path speed O(1); the baseline
    retries with shorter time units and gets the same kind of profile."""
    from pathlib import Path

    from optimizer.toolpath.formats import load_toolpath

    files = Path(__file__).resolve().parents[1] / "data" / "linuxcnc"
    program = load_toolpath(files / "g6_ruota_dentata_v1.ngc").fitted(1000.0, (600.0, 600.0))
    c = program.segments[0].curve
    lim = MachineLimits().scaled(0.06159)
    b = kinematic_baseline(c, lim)
    full = kinematic_baseline(c, MachineLimits())
    assert full.cycle_time_s < b.cycle_time_s < full.cycle_time_s / 0.06159
    lc = check_limits(c, b.profile, lim)
    assert np.all(np.array(lc.reached["v_max_mm_s"]) <= 2500 * 0.06159 * 1.005)
    assert np.all(b.feed_mm_s <= b.max_velocity_mm_s * (1 + 1e-6) + 1e-9)
