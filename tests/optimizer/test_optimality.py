"""The whole-path minimum-time reference (optimizer.planning.optimality) on a very short path."""

from __future__ import annotations

import math

import numpy as np
import pytest

from optimizer.geometry.examples import arc_nurbs
from optimizer.planning.constraints import ContourBound
from optimizer.planning.evaluation import check_profile
from optimizer.planning.limits import MachineLimits
from optimizer.planning.ocp import OcpOptions
from optimizer.planning.optimality import reference_plan
from optimizer.planning.pipeline import load_default_model, optimize_segment

TOL_MM = 0.05


@pytest.fixture(scope="module")
def case():
    model = load_default_model()
    limits = MachineLimits()
    # a quarter circle of radius 0.8 mm (1.26 mm): one window of the production OCP
    curve = arc_nurbs((0.8, 0.0), (0.0, 0.8), (0.0, 0.0), clockwise=False)
    prod = optimize_segment(curve, TOL_MM, limits, model, planner="nlp")
    target = ContourBound(TOL_MM, prod.margin_mm).target_mm
    ref = reference_plan(curve, limits, model, target, prod.profile.timed)
    return curve, limits, model, prod, target, ref


def test_reference_no_longer_than_production(case):
    curve, limits, model, prod, target, ref = case
    assert ref.profile is not None
    stage_s = OcpOptions().stage_samples * ref.profile.sample_period_s
    # the production answer is the search's first guess: the reference may only be
    # shorter, or one stage longer where the check between nodes tightened a limit
    assert ref.cycle_time_s <= prod.cycle_time_s + stage_s * (max(ref.tightened) > 1) + 1e-12
    s = ref.profile.s_mm
    assert s[0] == 0.0 and s[-1] == pytest.approx(curve.length, abs=1e-9)
    assert np.all(np.diff(s) >= 0.0)
    assert ref.profile.s_mm.size == ref.stages * 8 + 2


def test_kkt_figures_reported_and_converged(case):
    *_, ref = case
    k = ref.kkt
    assert k is not None
    assert k.status == "Solve_Succeeded"
    for v in (k.dual_infeasibility, k.constraint_violation, k.complementarity,
              k.stationarity, k.violation):
        assert math.isfinite(v) and 0.0 <= v <= 1e-6
    assert k.iterations > 0
    assert ref.max_slack <= 1e-6
    assert not ref.trust_active


def test_least_stage_count_is_local(case):
    *_, ref = case
    # one stage fewer was tried and is not feasible (the search stops there)
    assert any(s.stages == ref.stages - 1 and not s.feasible for s in ref.solves)
    assert any(s.stages == ref.stages and s.feasible for s in ref.solves)


def test_reference_holds_the_pipeline_check(case):
    curve, limits, model, prod, target, ref = case
    chk = check_profile(curve, ref.profile, limits, model)
    assert chk.worst <= 1.0 + 1e-9
    assert chk.max_contour_error_mm <= target


def test_bad_target_is_a_clear_error(case):
    curve, limits, model, prod, target, ref = case
    with pytest.raises(ValueError, match="target_mm"):
        reference_plan(curve, limits, model, 0.0, prod.profile.timed)
