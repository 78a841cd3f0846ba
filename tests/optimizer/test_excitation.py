"""The identification excitation: limits, rest to rest, determinism, coverage, twin errors."""

from __future__ import annotations

import numpy as np
import pytest

from models.constants import IDENTIFICATION_SAMPLES
from optimizer.excitation import identification_run, range_coverage
from optimizer.planning.limits import AxisLimits, MachineLimits
from optimizer.planning.profile import axis_setpoints


@pytest.fixture(scope="module")
def default_run():
    return identification_run()


def _assert_within(sp, limits: MachineLimits) -> None:
    for i, ax in enumerate(limits.axes):
        assert np.abs(sp.velocity_mm_s[:, i]).max() <= ax.v_max_mm_s
        assert np.abs(sp.acceleration_mm_s2[:, i]).max() <= ax.a_max_mm_s2
        assert np.abs(sp.jerk_mm_s3[:, i]).max() <= ax.jerk_max_mm_s3


def test_default_run_length_limits_and_rest(default_run):
    run = default_run
    assert run.profile.n_samples == IDENTIFICATION_SAMPLES
    # recomputed from the profile, independent of what the report says
    sp = axis_setpoints(run.curve, run.profile)
    _assert_within(sp, MachineLimits())
    assert run.profile.feed_mm_s[1] < 1.0 and run.profile.feed_mm_s[-1] == 0.0
    inside = (sp.position_mm >= 0.0) & (sp.position_mm <= 1200.0)
    assert inside.all()


def test_default_run_covers_the_ranges(default_run):
    rep = default_run.report
    for i in range(2):
        assert rep.reached_v_mm_s[i] > 0.8 * 2500.0
        assert rep.reached_a_mm_s2[i] > 0.6 * 25_000.0
        assert rep.reached_jerk_mm_s3[i] > 0.8 * 500_000.0
        assert rep.coverage_v[i] >= 0.75
        assert rep.coverage_a[i] >= 0.5
        assert rep.coverage_jerk[i] >= 0.5
    # the machine keeps moving most of the time (slow stretches are short)
    feed = default_run.profile.feed_mm_s
    assert np.mean(feed > 20.0) > 0.7


def test_default_run_gives_the_paper_scale_of_following_error(default_run):
    from models.twin import MachineParams, simulate_machine

    sp = default_run.setpoints
    run = simulate_machine(MachineParams.default(), sp.x_mm, sp.y_mm, seed=0)
    peak = np.abs(sp.position_mm - np.column_stack([run.x_mm, run.y_mm])).max(axis=0)
    assert np.all(peak >= 0.5) and np.all(peak <= 3.0), peak


def test_seeded_and_deterministic():
    a = identification_run(20_000, seed=3)
    b = identification_run(20_000, seed=3)
    c = identification_run(20_000, seed=4)
    np.testing.assert_array_equal(a.profile.s_mm, b.profile.s_mm)
    assert not np.array_equal(a.profile.s_mm[:5000], c.profile.s_mm[:5000])


def test_respects_custom_lower_limits():
    slow = MachineLimits(AxisLimits(800.0, 8000.0, 100_000.0), AxisLimits(600.0, 5000.0, 80_000.0))
    run = identification_run(30_000, seed=1, limits=slow)
    _assert_within(axis_setpoints(run.curve, run.profile), slow)


def test_range_coverage_counts_bins():
    values = np.concatenate([np.full(1000, 5.0), np.full(1000, 95.0)])
    assert range_coverage(values, 100.0, bins=10) == pytest.approx(0.2)
    with pytest.raises(ValueError):
        identification_run(10)
