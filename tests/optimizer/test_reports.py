"""The typed planner reports: their JSON form is the ``stages`` the service and the page
read (same keys, same values), it reads back, and the return codes follow the reasons;
the planner settings reject values outside their range."""

from __future__ import annotations

import dataclasses
import json

import pytest

from optimizer.planning.reports import (
    CreepReport,
    JoinedPlannerReport,
    PassReport,
    PathTried,
    PieceReport,
    PlannerCode,
    PlannerReport,
    RetimeReport,
    SegmentReport,
)
from optimizer.planning.settings import DEFAULT_SETTINGS, PlannerSettings

# one piece's stages in the form the planner wrote them as a dict (g5_trident-xy at
# 0.02 mm, first piece, with a probe and a creep restart added)
PIECE = {
    "toppra_solve_time_s": 0.05, "grid_points": 201, "jerk_limited_method": "first_pass",
    "limit_pass_iterations": [1, 1, 1], "samples_checked": 26245,
    "retime": {"jerk_limited": {"rounds": 4, "checks": 15, "cycle_time_before_s": 0.14175},
               "contour": {"rounds": 3, "checks": 7, "cycle_time_before_s": 0.1755}},
    "jerk_limited_predicted_max_mm": 0.026, "slow_motion_probe_mm": {"0.25": 0.03},
    "creep_restart": {"contour_repairs": 9, "crept_cycle_time_s": 0.2, "cycle_time_s": None},
    "contour_pass_iterations": [5, 1, 10], "first_pass_iterations": 5,
    "jerk_window_fraction": 0.6, "first_pass_cycle_time_s": 0.1755,
    "planner": {"planner": "heuristic", "reason": "asked for"},
}
OCP = {"heuristic_cycle_time_s": 0.52025, "solver": "ipopt", "iterations": 120,
       "converged": True, "max_dual_infeasibility": 1e-9, "max_constraint_violation": 0.0,
       "cpu_s": 9.5, "build_cpu_s": 3.1, "windows": 4, "nlp_cycle_time_s": 0.44025,
       "planner": "nlp"}


def test_a_piece_reads_back_to_the_same_json():
    rep = PieceReport.from_dict(PIECE)
    assert rep.retime_contour == RetimeReport(3, 7, 0.1755)
    assert rep.creep_restart == CreepReport(9, 0.2, None)
    assert rep.planner is not None and rep.planner.code is PlannerCode.ASKED_FOR
    assert rep.to_dict() == PIECE
    assert json.loads(json.dumps(rep.to_dict())) == PIECE


def test_segments_of_one_and_of_several_pieces():
    one = {**PIECE, "samples_checked": 30000, "margin_source": "card", "corners_mm": []}
    rep = SegmentReport.from_dict(one)
    assert rep.piece is not None and rep.pieces is None
    assert rep.to_dict() == one
    several = {"pieces": [PIECE, {**PIECE, "planner": OCP}],
               "planner": {"planner": "heuristic", "pieces_nlp": 1, "reason": "asked for"},
               "samples_checked": 5, "unretimed_pieces": [1], "margin_source": "given",
               "corners_mm": [15.5],
               "paths_tried": [{"path_tolerance_mm": 0.01, "minimax": False,
                                "cycle_time_s": 1.5, "status": "ok"}]}
    rep = SegmentReport.from_dict(several)
    assert rep.paths_tried == (PathTried(0.01, False, 1.5, "ok"),)
    assert rep.to_dict() == several
    # read access answers with the JSON values
    assert rep["samples_checked"] == 5 and rep.get("nothing", 3) == 3 and "pieces" in rep
    # the aggregate is what the pieces say
    assert rep.pieces is not None
    assert JoinedPlannerReport.of([p.planner for p in rep.pieces]) == rep.planner
    assert SegmentReport().to_dict() == {}


@pytest.mark.parametrize(("planner", "reason", "code"), [
    ("heuristic", "asked for", PlannerCode.ASKED_FOR),
    ("heuristic", "no warm start: the heuristic ended infeasible", PlannerCode.NO_WARM_START),
    ("heuristic", "the NLP needs NARX networks with a CasADi export",
     PlannerCode.NO_CASADI_EXPORT),
    ("heuristic", "the NLP failed: window at s = 2.878 mm", PlannerCode.NLP_FAILED),
    ("heuristic", "the NLP's profile fails the check (limit ratio 1.2)",
     PlannerCode.CHECK_FAILED),
    ("heuristic", "the NLP did not beat its warm start", PlannerCode.NOT_FASTER),
    ("nlp", None, PlannerCode.NLP),
])
def test_the_return_code_follows_the_reason(planner, reason, code):
    data = {"planner": planner} if reason is None else {"planner": planner, "reason": reason}
    rep = PlannerReport.from_dict(data)
    assert rep.code is code and rep.planner == planner
    assert rep.to_dict() == data


def test_the_ocp_report_keeps_its_figures():
    rep = PlannerReport.from_dict(OCP)
    assert rep.code is PlannerCode.NLP and rep.iterations == 120 and rep.converged
    assert rep.to_dict() == OCP
    failed = dataclasses.replace(rep, code=PlannerCode.NLP_FAILED, reason="the NLP failed: x",
                                 nlp_cycle_time_s=None)
    assert failed.to_dict()["planner"] == "heuristic"
    assert "nlp_cycle_time_s" not in failed.to_dict()
    assert "passes" not in rep.to_dict()  # one pass: the JSON as before


def test_the_passes_read_back_through_json():
    passes = (PassReport(0.14825, "shorter", 34.2, 600),
              PassReport(None, "failed", 24.7, 240, "the NLP failed: window at s = 1.5 mm"))
    rep = dataclasses.replace(PlannerReport.from_dict(OCP), passes=passes)
    data = json.loads(json.dumps(rep.to_dict()))
    assert data["passes"][0] == {"cycle_time_s": 0.14825, "outcome": "shorter",
                                 "cpu_s": 34.2, "iterations": 600}
    assert data["passes"][1]["cycle_time_s"] is None and "window" in data["passes"][1]["reason"]
    back = PlannerReport.from_dict(data)
    assert back.passes == passes and back == rep


def test_settings_are_checked_and_frozen():
    with pytest.raises(ValueError, match="warp_tight"):
        PlannerSettings(warp_tight=1.5)
    with pytest.raises(ValueError, match="must not be empty"):
        PlannerSettings(probe_factors=())
    with pytest.raises(dataclasses.FrozenInstanceError):
        DEFAULT_SETTINGS.raise_max = 2.0  # type: ignore[misc]


def test_the_contour_bound_is_tolerance_minus_margin():
    from optimizer.planning.constraints import ContourBound

    bound = ContourBound(0.05, 0.004)
    assert bound.target_mm == 0.05 - 0.004
    assert bound.holds(0.046) and not bound.holds(0.0461)
    assert ContourBound(0.003, 0.004).target_mm < 0  # nothing can hold
