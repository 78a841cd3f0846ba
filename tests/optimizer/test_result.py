"""Result dataclasses: JSON round trip, totals, and load_profile on a result file."""

from __future__ import annotations

import json

import numpy as np
import pytest

from optimizer.geometry.examples import circle
from optimizer.planning.contour import PredictedErrors
from optimizer.planning.limits import MachineLimits
from optimizer.planning.profile import load_profile, profile_from_feed_table
from optimizer.planning.reports import PieceReport, SegmentReport
from optimizer.planning.result import (
    BaselineTimes,
    ProgramResult,
    ResultProfile,
    ResultStatus,
    SegmentResult,
    load_result,
)


def _segment(index: int, status: ResultStatus, feed: float) -> SegmentResult:
    c = circle(20.0 + index)
    prof = profile_from_feed_table(np.array([0.0, 10.0, c.length]), np.array([0.0, feed, 0.0]))
    rng = np.random.default_rng(index)
    n = prof.n_samples
    pred = PredictedErrors(rng.normal(0, 0.1, n), rng.normal(0, 0.1, n), rng.normal(0, 0.01, n))
    return SegmentResult(
        index=index, status=status, cycle_time_s=prof.duration_s, solve_time_s=0.5,
        tolerance_mm=0.05, margin_mm=0.004, baseline=BaselineTimes(0.1, None if index else 0.2),
        predicted=pred, profile=ResultProfile.from_profile(c, prof), limits=MachineLimits(),
        source_line=3 + index, message="m", min_achievable_contour_error_mm=None,
        stages=SegmentReport(piece=PieceReport(first_pass_iterations=2)),
    )


def test_round_trip_and_totals(tmp_path):
    res = ProgramResult((_segment(0, ResultStatus.OK, 200.0),
                         _segment(1, ResultStatus.INFEASIBLE, 300.0)), 0.05, "x.ngc")
    assert res.status is ResultStatus.INFEASIBLE
    assert res.cycle_time_s == pytest.approx(sum(s.cycle_time_s for s in res.segments))
    assert res.jerk_limited_cycle_time_s is None
    path = tmp_path / "RESULT.json"
    res.write_json(path)
    data = json.loads(path.read_text())
    assert set(data["segments"][0]) >= {
        "status", "cycle_time_s", "solve_time_s", "tolerance_mm", "margin_mm", "baseline",
        "predicted", "profile", "limits"}
    assert set(data["segments"][0]["profile"]) == {
        "sample_period_s", "t_s", "s_mm", "feed_mm_s", "x_mm", "y_mm"}
    back = load_result(path)
    assert back.to_dict() == res.to_dict()
    # optimizer.planning.profile.load_profile accepts the whole result file
    prof = load_profile(path, segment=1)
    np.testing.assert_array_equal(prof.s_mm, res.segments[1].profile.s_mm)


def test_status_values_are_the_documented_strings():
    assert [s.value for s in ResultStatus] == ["ok", "infeasible", "time_limit", "solver_failed"]
