"""The optimization pipeline end to end, with a real model of the twin.

The model here is a least-squares linear ARX per axis (models.linear_arx),
fitted in a second on twin runs, so these tests do not depend on the shipped
NARX; the properties checked hold for any model: every output profile
respects the axis limits on its sampled setpoints (finite differences,
computed here independently), starts and ends at rest, covers the path, and
its predicted contour error is within tolerance - margin.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from models.linear_arx import ArxRegressor
from models.twin import MachineParams, simulate_machine
from optimizer.geometry.examples import arc_nurbs, line_nurbs, random_nurbs
from optimizer.planning.baseline import PathDerivatives, fast_time_optimal, kinematic_baseline
from optimizer.planning.evaluation import check_profile
from optimizer.planning.limits import MachineLimits
from optimizer.planning.pipeline import (
    first_pass,
    jerk_limited_profile,
    optimize_program,
    optimize_segment,
    predict_program,
    sloped_cap,
    smooth_profile,
    time_scaled,
)
from optimizer.planning.profile import axis_setpoints
from optimizer.planning.result import ProgramResult, ResultStatus
from optimizer.planning.settings import DEFAULT_SETTINGS, PlannerSettings
from optimizer.toolpath.program import Program, Segment

PROBE_ITERATIONS = DEFAULT_SETTINGS.probe_iterations

LINUXCNC_FILES = Path(__file__).resolve().parents[1] / "data" / "linuxcnc"

LIMITS = MachineLimits()
T = 250e-6


@dataclass
class ArxMachine:
    x: Any
    y: Any
    card: Any = None


#: A NARX trained on an earlier twin (the shipped model's format): at slow reversals it
#: predicts friction glitches of 15..20 um that lowering the feed there does not remove.
#: The planner's fallbacks (uniform override, creep restart, going back over a retimed
#: corner) exist for such models; these tests keep one that triggers them.
GLITCH_MODEL_DIR = Path(__file__).resolve().parents[1] / "data" / "models" / "narx-2026-12"


def glitch_model():
    from models.artifacts import load_model

    return load_model(GLITCH_MODEL_DIR)


@pytest.fixture(scope="module")
def model() -> ArxMachine:
    us: dict[str, list[np.ndarray]] = {"x": [], "y": []}
    es: dict[str, list[np.ndarray]] = {"x": [], "y": []}
    for seed, f in [(1, 1.0), (2, 0.5), (3, 0.25)]:
        c = random_nurbs(8, seed=seed, area_mm=(100.0, 1100.0))
        lim = LIMITS.scaled(f)
        prof = first_pass(c, lim, kinematic_baseline(c, lim)).profile
        sp = axis_setpoints(c, prof)
        run = simulate_machine(MachineParams.default(), sp.x_mm, sp.y_mm, seed=seed)
        for i, (ax, act) in enumerate((("x", run.x_mm), ("y", run.y_mm))):
            us[ax].append(sp.velocity_mm_s[:, i])
            es[ax].append(sp.position_mm[:, i] - act)
    return ArxMachine(*(ArxRegressor().fit(np.concatenate(us[a]), np.concatenate(es[a]))
                        for a in "xy"))


def assert_within_limits(curve, profile, limits: MachineLimits, rtol: float = 1e-9) -> None:
    """Backward differences of the sampled setpoints, both axes, against every limit."""
    sp = axis_setpoints(curve, profile)
    p = sp.position_mm
    v = np.diff(p, axis=0) / T
    a = np.diff(v, axis=0) / T
    j = np.diff(a, axis=0) / T
    # the run starts and ends at rest: pad with the rest state on both sides
    vv = np.vstack([np.zeros(2), v, np.zeros(2)])
    aa = np.diff(vv, axis=0) / T
    jj = np.diff(np.vstack([np.zeros(2), aa, np.zeros(2)]), axis=0) / T
    for k, ax in enumerate(limits.axes):
        assert np.abs(v[:, k]).max() <= ax.v_max_mm_s * (1 + rtol)
        assert np.abs(a[:, k]).max() <= ax.a_max_mm_s2 * (1 + rtol)
        assert np.abs(j[:, k]).max() <= ax.jerk_max_mm_s3 * (1 + rtol)
        # including the transitions from and to rest
        assert np.abs(aa[:, k]).max() <= ax.a_max_mm_s2 * (1 + rtol)
        assert np.abs(jj[:, k]).max() <= ax.jerk_max_mm_s3 * (1 + rtol)


@pytest.mark.parametrize("tol", [0.1, 0.02, 0.005])
def test_segment_within_limits_and_tolerance(model, tol):
    c = random_nurbs(6, seed=7, area_mm=(300.0, 600.0))
    res = optimize_segment(c, tol, LIMITS, model, margin_mm=0.001)
    assert res.status is ResultStatus.OK
    prof = res.profile.timed
    assert prof.s_mm[0] == 0.0 and prof.s_mm[-1] == pytest.approx(c.length, abs=1e-9)
    assert prof.feed_mm_s[1] < 1.0 and prof.feed_mm_s[-1] < 1.0
    assert_within_limits(c, prof, LIMITS)
    assert res.predicted.max_contour_error_mm <= tol - 0.001 + 1e-12
    assert res.cycle_time_s >= res.baseline.kinematic_cycle_time_s
    assert res.baseline.jerk_limited_cycle_time_s <= res.cycle_time_s + 1e-12
    assert res.margin_mm == 0.001


@pytest.mark.parametrize("tol", [0.05, 1e-6])
def test_samples_checked_counts_every_check(model, tol, monkeypatch):
    """``stages["samples_checked"]`` (the work measure bench_optimize prints) is the
    number of samples of every check_profile call of the segment, probes included
    (1e-6 mm asks the slow-motion probe, 0.05 mm does not)."""
    import optimizer.planning.pipeline as pipeline
    import optimizer.planning.retime as retime

    counted = []
    real = pipeline.check_profile

    def counting(curve, profile, limits, model_=None, **kwargs):
        counted.append(profile.s_mm.size)
        return real(curve, profile, limits, model_, **kwargs)

    monkeypatch.setattr(pipeline, "check_profile", counting)
    monkeypatch.setattr(retime, "check_profile", counting)
    c = random_nurbs(6, seed=7, area_mm=(300.0, 600.0))
    res = optimize_segment(c, tol, LIMITS, model, margin_mm=0.0)
    assert ("slow_motion_probe_mm" in res.stages) == (tol < 1e-3)
    assert res.stages["samples_checked"] == sum(counted)
    assert len(res.stages["limit_pass_iterations"]) == 3
    # one check per iteration, the jerk-limited profile's and the joined profile's; at
    # 1e-6 mm the first width's pass asks the probe (three slowed copies of the jerk-limited
    # profile), the other two take its verdict and stop as early
    probes = 3 if tol < 1e-3 else 0
    if probes:
        assert res.stages["contour_pass_iterations"] == [PROBE_ITERATIONS] * 3
    retime_checks = sum(r["checks"] for r in res.stages["retime"].values())
    assert retime_checks >= 1
    assert len(counted) == (sum(res.stages["limit_pass_iterations"])
                            + sum(res.stages["contour_pass_iterations"]) + 2 + probes
                            + retime_checks)


def test_tolerance_below_the_margin_reports_what_slow_motion_achieves(model):
    """A tolerance not above the model margin is infeasible before any pass; the smallest
    error reported is that of the slowest probe, not the jerk-limited profile's (a user
    read 9 um there, and then got 0.8 um at a 5 um tolerance)."""
    c = random_nurbs(6, seed=7, area_mm=(300.0, 600.0))
    res = optimize_segment(c, 0.001, LIMITS, model, margin_mm=0.002)
    assert res.status is ResultStatus.INFEASIBLE
    assert "not larger than the model margin" in res.message
    probe = res.stages["slow_motion_probe_mm"]
    assert set(probe) == {"0.25", "0.1", "0.05"}
    jl_error = check_profile(c, res.profile.timed, LIMITS, model).max_contour_error_mm
    assert res.min_achievable_contour_error_mm == min(*probe.values(), jl_error)
    assert res.min_achievable_contour_error_mm < jl_error


def test_tolerance_below_what_slow_motion_holds_is_infeasible(model):
    c = random_nurbs(6, seed=7, area_mm=(300.0, 600.0))
    res = optimize_segment(c, 1e-6, LIMITS, model, margin_mm=0.0)
    assert res.status is ResultStatus.INFEASIBLE
    assert res.min_achievable_contour_error_mm > 1e-6
    assert "predicts at best" in res.message
    assert_within_limits(c, res.profile.timed, LIMITS)
    # the pass that did not hold asked the slow-motion probe, and gave up after it
    probe = res.stages["slow_motion_probe_mm"]
    assert set(probe) == {"0.25", "0.1", "0.05"}
    assert res.min_achievable_contour_error_mm <= min(probe.values())
    assert res.stages["first_pass_iterations"] == PROBE_ITERATIONS


def test_a_pass_that_holds_early_does_not_ask_the_slow_motion_probe(model):
    """The probe (three slowed copies of the profile, 4x..20x its samples) is for
    tolerances the pass is slow to hold; one that binds and holds at once goes without."""
    c = random_nurbs(6, seed=7, area_mm=(300.0, 600.0))
    easy = optimize_segment(c, 0.1, LIMITS, model, margin_mm=0.001)
    assert easy.status is ResultStatus.OK
    assert easy.stages["jerk_limited_predicted_max_mm"] > 0.1 - 0.001  # the tolerance binds
    assert "slow_motion_probe_mm" not in easy.stages


@pytest.mark.parametrize(("target_mm", "asks"), [(0.004, False), (0.001, True)])
def test_the_probe_is_asked_only_while_no_try_came_near_the_target(model, target_mm, asks):
    """After PROBE_ITERATIONS tries without a hold, the pass asks ``hopeless`` only
    if no try within the limits came within PROBE_HOPELESS x the target (such a try
    shows the target is within reach; the probe would cost 10..30 iterations). At
    0.004 mm the tries get near at once, at 0.001 mm not: both hold in the end."""
    c = random_nurbs(6, seed=7, area_mm=(300.0, 600.0))
    base = kinematic_baseline(c, LIMITS)
    jl = jerk_limited_profile(c, LIMITS, base)
    asked: list[int] = []

    def hopeless() -> bool:
        asked.append(1)
        return False

    fp = first_pass(c, LIMITS, base, model=model, target_mm=target_mm,
                    initial_cap_mm_s=jl.feed_cap_mm_s, window_fraction=jl.window_fraction,
                    hopeless=hopeless)
    assert fp.profile is not None and fp.iterations > PROBE_ITERATIONS
    assert fp.best_max_contour_mm <= target_mm
    assert asked == ([1] if asks else [])


def test_program_result_round_trip_and_predict_program(model, tmp_path):
    line = line_nurbs((100.0, 100.0), (400.0, 250.0))
    arc = arc_nurbs((400.0, 250.0), (500.0, 350.0), (500.0, 250.0), clockwise=False)
    program = Program((Segment(line, kind="line", source_line=3),
                       Segment(arc, kind="arc", source_line=4)), source="two.ngc")
    lim = MachineLimits(feed_max_mm_s=1500.0)
    res = optimize_program(program, 0.05, lim, model, margin_mm=0.002)
    assert len(res.segments) == 2 and res.status is ResultStatus.OK
    assert res.cycle_time_s == pytest.approx(sum(s.cycle_time_s for s in res.segments))
    for seg, prog_seg in zip(res.segments, program.segments, strict=True):
        assert_within_limits(prog_seg.curve, seg.profile.timed, lim)
        assert seg.profile.feed_mm_s.max() <= 1500.0 * (1 + 1e-9)
    path = tmp_path / "RESULT.json"
    res.write_json(path)
    back = ProgramResult.from_dict(json.loads(path.read_text()))
    assert back.to_dict() == res.to_dict()
    pred = predict_program(program, [s.profile.timed for s in res.segments], model)
    for p, seg in zip(pred, res.segments, strict=True):
        np.testing.assert_allclose(p.contour_mm, seg.predicted.contour_mm, atol=1e-12)


def test_box_filter_bounds_the_jerk_of_a_bang_bang_profile():
    c = line_nurbs((0.0, 0.0), (500.0, 0.0))
    b = kinematic_baseline(c)
    m = int(np.ceil(2 * 25000 / 500000 / T))
    sm = smooth_profile(b.profile, m)
    assert sm.n_samples == b.profile.n_samples + m - 1
    assert np.all(np.diff(sm.s_mm) >= 0)
    assert_within_limits(c, sm, LIMITS, rtol=1e-6)


def test_time_scaling_scales_the_derivatives():
    c = line_nurbs((0.0, 0.0), (200.0, 0.0))
    sm = smooth_profile(kinematic_baseline(c).profile, 400)
    slow = time_scaled(sm, 0.5)
    assert slow.duration_s == pytest.approx(2 * sm.duration_s, abs=2 * T)
    assert slow.feed_mm_s.max() == pytest.approx(0.5 * sm.feed_mm_s.max(), rel=1e-3)


def test_fast_resolve_agrees_with_toppra():
    c = random_nurbs(6, seed=7, area_mm=(300.0, 600.0))
    b = kinematic_baseline(c)
    feed = fast_time_optimal(PathDerivatives.of(c, b.s_grid_mm), LIMITS)
    t_fast = np.sum(2 * np.diff(b.s_grid_mm) / (feed[1:] + feed[:-1]))
    assert t_fast == pytest.approx(b.cycle_time_s, rel=1e-2)


def test_cli_optimize_writes_result_and_export(model, tmp_path):
    from typer.testing import CliRunner

    from models.artifacts import MachineModel
    from optimizer.planning.profile import load_profile
    from service.cli import app

    model_dir = MachineModel.from_regressors(model.x, model.y, name="arx-test").save(
        tmp_path / "model")
    out = tmp_path / "RESULT.json"
    gcode = tmp_path / "out.ngc"
    src = str(LINUXCNC_FILES / "g5_leto-xy.ngc")
    r = CliRunner().invoke(app, ["optimize", src, "--tolerance", "0.05", "--model",
                                 str(model_dir), "--out", str(out), "--format", "gcode",
                                 "--export", str(gcode)])
    assert r.exit_code == 0, r.output
    summary = json.loads(r.stdout)
    assert summary["status"] == "ok" and summary["n_segments"] == 1
    prof = load_profile(out)
    from optimizer.toolpath.formats import load_toolpath

    curve = load_toolpath(src).segments[0].curve
    assert_within_limits(curve, prof, LIMITS)
    assert load_toolpath(gcode).n_segments > 10
    bad = CliRunner().invoke(app, ["optimize", str(tmp_path / "missing.ngc"), "--tolerance",
                                   "0.05", "--model", str(model_dir), "--out", str(out)])
    assert bad.exit_code == 2


def test_interior_corner_is_a_stop_and_limits_hold(model):
    """g5_trident-xy.ngc has a cusp inside its NURBS: planned as two pieces with a stop."""
    from optimizer.geometry.corners import corner_arc_lengths
    from optimizer.toolpath.formats import load_toolpath

    curve = load_toolpath(str(LINUXCNC_FILES / "g5_trident-xy.ngc")).segments[0].curve
    corners = corner_arc_lengths(curve)
    assert corners.size == 1
    res = optimize_segment(curve, 0.05, LIMITS, model, margin_mm=0.001)
    assert res.status is ResultStatus.OK
    prof = res.profile.timed
    assert_within_limits(curve, prof, LIMITS)
    at_corner = np.abs(prof.s_mm - corners[0]) < 1e-9
    assert at_corner.sum() >= 80  # at rest at the corner for the 20 ms dwell
    assert np.all(np.isfinite(res.predicted.contour_mm))
    json.dumps(res.to_dict(), allow_nan=False)
    # the jerk-limited baseline of the whole segment stops at the corner too
    from optimizer.planning.pipeline import jerk_limited_segment

    jl = jerk_limited_segment(curve, LIMITS)
    assert jl.duration_s == pytest.approx(res.baseline.jerk_limited_cycle_time_s, abs=1e-9)
    assert_within_limits(curve, jl, LIMITS)
    assert (np.abs(jl.s_mm - corners[0]) < 1e-9).sum() >= 80


def test_a_feature_finer_than_the_grid_is_reported_not_hidden(model, monkeypatch):
    """g5_curva_delfino_v1_g5.ngc ends in a 0.021 mm hook (a cusp) the 0.5 mm grid cannot
    resolve. Planned as a corner it is fine (next test); taken as part of the end (as corners
    within 0.05 mm of the ends once were) no feed passes it within the limits, and the
    result says so instead of hiding it."""
    import optimizer.geometry.corners as corners
    from optimizer.toolpath.formats import load_toolpath

    monkeypatch.setattr(corners, "CORNER_END_MM", 0.05)
    curve = load_toolpath(
        str(LINUXCNC_FILES / "g5_curva_delfino_v1_g5.ngc")).segments[0].curve
    res = optimize_segment(curve, 0.05, LIMITS, model, margin_mm=0.001)
    assert res.status is ResultStatus.SOLVER_FAILED
    assert "do not run it" in res.message
    json.dumps(res.to_dict(), allow_nan=False)


def test_margin_covers_the_worst_validation_error():
    from types import SimpleNamespace

    from optimizer.planning.pipeline import model_margin_mm

    def card(mse, worst):
        metrics = {"free_run_mse_mm2": mse}
        if worst is not None:
            metrics["free_run_max_abs_error_mm"] = worst
        return SimpleNamespace(card={"axes": {"x": {"metrics": metrics},
                                              "y": {"metrics": dict(metrics)}}})

    # RMS 1e-4 mm: 3 sigma is 3e-4 mm, but the worst case 3e-3 mm per axis dominates
    assert model_margin_mm(card(1e-8, 3e-3)) == pytest.approx(np.hypot(3e-3, 3e-3))
    # without a worst case in the card, the RMS rule alone
    assert model_margin_mm(card(1e-8, None)) == pytest.approx(3e-4)
    # a worst case below 3 sigma does not lower the margin
    assert model_margin_mm(card(1e-6, 1e-4)) == pytest.approx(3e-3)


def test_time_limit_gives_status_time_limit_and_a_profile_within_the_limits(model):
    c = random_nurbs(6, seed=7, area_mm=(300.0, 600.0))
    res = optimize_segment(c, 0.02, LIMITS, model, margin_mm=0.001, time_limit_s=1e-6)
    assert res.status is ResultStatus.TIME_LIMIT
    assert "time limit" in res.message
    assert_within_limits(c, res.profile.timed, LIMITS)
    # with room to finish, the same request is solved
    ok = optimize_segment(c, 0.02, LIMITS, model, margin_mm=0.001, time_limit_s=600.0)
    assert ok.status is ResultStatus.OK


def test_long_stretches_at_the_velocity_limit_are_repaired_in_a_few_iterations():
    """At a 3 % override the velocity limit binds over most of the path; each run of
    flagged samples is repaired along its whole length, not one place per iteration."""
    c = random_nurbs(8, seed=11, area_mm=(100.0, 1100.0))
    lim = LIMITS.scaled(0.03)
    fp = first_pass(c, lim, kinematic_baseline(c, lim), max_iterations=8)
    assert fp.profile is not None
    assert 0 < fp.held_after <= 8  # (iterations counts the refinement after it)
    assert_within_limits(c, fp.profile, lim)


def test_sloped_cap_is_the_largest_cap_below_with_the_slope():
    rng = np.random.default_rng(3)
    grid = np.concatenate([[0.0], np.cumsum(rng.uniform(0.01, 2.0, 400))])
    cap = rng.uniform(5.0, 800.0, grid.size)
    cap[::37] = 1e9  # "no cap" (the toppra maximum-velocity curve where nothing binds)
    a = 12_500.0
    out = sloped_cap(grid, cap, a)
    c2 = np.minimum(cap, 1e7) ** 2
    brute = np.sqrt((c2[None, :] + 2 * a * np.abs(grid[:, None] - grid[None, :])).min(axis=1))
    np.testing.assert_allclose(out, brute, rtol=1e-9)
    assert np.all(out <= np.minimum(cap, 1e7) * (1 + 1e-9))
    assert np.all(np.abs(np.diff(out**2)) <= 2 * a * np.diff(grid) * (1 + 1e-9))
    holed = cap.copy()
    holed[100] = np.nan  # no cap there: bounded by its neighbours' slopes, not NaN everywhere
    keep = np.arange(grid.size) != 100
    gap = np.abs(grid[:, None] - grid[None, keep])
    expect = np.sqrt((c2[None, keep] + 2 * a * gap).min(axis=1))
    np.testing.assert_allclose(sloped_cap(grid, holed, a), expect, rtol=1e-9)
    np.testing.assert_array_equal(sloped_cap(grid, cap, 0.0), cap)


@pytest.mark.parametrize("seed", [1, 4])
def test_limit_only_pass_refines_towards_the_limits(seed):
    """The jerk-limited profile: its refinement raises the cap where every limit has slack
    (seed 4, width 1.0: 2.849 -> 2.220 s), and the sloped cap and the refinement together
    beat the pass with a plain cap and no refinement at every width."""
    c = random_nurbs(8, seed=seed, area_mm=(100.0, 1100.0))
    base = kinematic_baseline(c, LIMITS)
    for fraction in DEFAULT_SETTINGS.jerk_window_fractions:
        refined = first_pass(c, LIMITS, base, window_fraction=fraction)
        plain = first_pass(c, LIMITS, base, window_fraction=fraction, refine_iterations=0)
        assert refined.profile is not None and plain.profile is not None
        assert refined.profile.duration_s < plain.profile.duration_s
        assert_within_limits(c, refined.profile, LIMITS)
        before = first_pass(c, LIMITS, base, window_fraction=fraction, refine_iterations=0,
                            settings=PlannerSettings(cap_slope_fraction=0.0))
        assert before.profile is not None
        assert refined.profile.duration_s < before.profile.duration_s


def test_refinement_raises_the_cap_where_the_prediction_has_slack(model):
    c = random_nurbs(8, seed=4, area_mm=(200.0, 1000.0))
    base = kinematic_baseline(c, LIMITS)
    target = 0.02
    plain = first_pass(c, LIMITS, base, model=model, target_mm=target, refine_iterations=0)
    refined = first_pass(c, LIMITS, base, model=model, target_mm=target)
    assert plain.profile is not None and refined.profile is not None
    # the error of a profile the refinement accepted is still within the target ...
    assert refined.predicted.max_contour_error_mm <= target
    assert_within_limits(c, refined.profile, LIMITS)
    # ... and it is faster than the first profile that held
    assert refined.profile.duration_s < 0.99 * plain.profile.duration_s
    assert refined.iterations > plain.iterations


def test_a_near_cusp_passes_under_a_low_override():
    """A spot of g6_curva_delfino (scaled to 1000 mm) needs 1.4 mm/s at full limits and
    less under a 6 % override: the cap's floor scales with the limits."""
    from optimizer.toolpath.formats import load_toolpath

    program = load_toolpath(LINUXCNC_FILES / "g6_curva_delfino_v1.ngc").fitted(1000.0,
                                                                               (600.0, 600.0))
    lim = LIMITS.scaled(0.0625)
    for seg in program.segments:
        fp = first_pass(seg.curve, lim, kinematic_baseline(seg.curve, lim))
        assert fp.profile is not None
        assert_within_limits(seg.curve, fp.profile, lim)


def test_a_knot_corner_is_kept_exact_when_the_turn_samples_see_it_early():
    """Speed still rising into a corner at a triple knot: the least-speed search over the
    turn samples lands 0.1 mm early; the knot's own arc length must win (found in review)."""
    from optimizer.geometry.corners import corner_arc_lengths
    from optimizer.geometry.nurbs import Nurbs
    from optimizer.planning.pipeline import jerk_limited_segment

    c = Nurbs([[0, 0], [1, 0], [1.1, 0], [5, 0], [5, 10], [5, 11], [5, 12]], 3, None,
              [0, 0, 0, 0, 1, 1, 1, 2, 2, 2, 2])
    corners = corner_arc_lengths(c)
    np.testing.assert_allclose(corners, [5.0], atol=1e-9)
    prof = jerk_limited_segment(c, LIMITS)
    assert_within_limits(c, prof, LIMITS)


def test_a_segment_no_local_slow_down_holds_gets_a_uniform_override():
    """g6_homer_v1.ngc as it is (not scaled), segment 8 at 0.02 mm, glitch model (glitch_model): the
    model predicts an 18 um Y glitch at a slow Y reversal that lowering the cap there does not
    remove, so every first pass stalls; the jerk-limited profile slowed as a whole holds (the
    fallback bisects the factor). It used to end ``infeasible`` with a message saying the model
    predicts at best 1.5 um, below the target."""
    from optimizer.toolpath.formats import load_toolpath
    PROBE_FACTORS = DEFAULT_SETTINGS.probe_factors  # noqa: N806

    curve = load_toolpath(str(LINUXCNC_FILES / "g6_homer_v1.ngc")).segments[8].curve
    model = glitch_model()
    res = optimize_segment(curve, 0.02, LIMITS, model)
    assert res.status is ResultStatus.OK
    factor = res.stages["uniform_override"]
    assert max(PROBE_FACTORS) < factor < 1.0  # bisected above the fastest probe factor
    assert f"{factor:.3g} of its speed" in res.message
    assert res.predicted.max_contour_error_mm <= 0.02 - res.margin_mm
    assert_within_limits(curve, res.profile.timed, LIMITS)
    jl = res.baseline.jerk_limited_cycle_time_s
    assert res.cycle_time_s == pytest.approx(jl / factor, rel=0.02)


def test_a_cusp_just_before_the_end_is_a_corner(model):
    """g5_curva_delfino_v1_g5.ngc as it is: its NURBS turns back on itself 0.021 mm before
    its end. That cusp used to be dropped as "at the end" (corners within 0.05 mm were), so
    no feed >= the 1 mm/s floor passed it within the limits: solver_failed. Now it is a stop
    and the 0.021 mm after it a piece of its own."""
    from optimizer.geometry.corners import CORNER_END_MM, corner_arc_lengths
    from optimizer.toolpath.formats import load_toolpath

    curve = load_toolpath(str(LINUXCNC_FILES / "g5_curva_delfino_v1_g5.ngc")).segments[0].curve
    corners = corner_arc_lengths(curve)
    assert corners.size == 1
    assert CORNER_END_MM < curve.length - corners[0] < 0.05
    res = optimize_segment(curve, 0.05, LIMITS, model, margin_mm=0.001)
    assert res.status is ResultStatus.OK, res.message
    assert res.stages["corners_mm"] == pytest.approx(corners.tolist())
    assert_within_limits(curve, res.profile.timed, LIMITS)


def test_a_pass_that_creeps_to_its_hold_is_run_again_with_harder_cuts(monkeypatch):
    """g6_ruota_dentata_v1.ngc as it is, 0.02 mm, glitch model (glitch_model):
    at s ~ 112 mm and ~ 381
    mm the model predicts 16..19 um at 3..6 mm/s (friction) but < 6 um at 8..12 mm/s, so the
    pass cut the feed there 12 times by a few percent each and held at 24.4 s (23.5 s after its
    refinement), slower than its own result at 0.01 mm (20.1 s). The restart aims its repairs at
    half the target, cuts past that band of feeds, and is kept: faster (with the sloped cap the
    pass still creeps, to 18.0 s, and the restart gives 17.7 s). With the retime the
    jerk-limited profile holds 0.02 mm there (10.0 s): the first pass is tested here without
    the retime."""
    import optimizer.planning.pipeline as pipeline
    from optimizer.toolpath.formats import load_toolpath
    CREEP_ITERATIONS = DEFAULT_SETTINGS.creep_iterations  # noqa: N806
    from optimizer.planning.retime import Retimed

    def unchanged(curve, profile, limits, **kwargs):
        return Retimed(profile, 0, 0, 0, profile)

    monkeypatch.setattr(pipeline, "speed_up", unchanged)
    curve = load_toolpath(str(LINUXCNC_FILES / "g6_ruota_dentata_v1.ngc")).segments[0].curve
    res = optimize_segment(curve, 0.02, LIMITS, glitch_model())
    assert res.status is ResultStatus.OK
    creep = res.stages["creep_restart"]
    assert creep["contour_repairs"] >= CREEP_ITERATIONS
    assert res.cycle_time_s == creep["cycle_time_s"] < 0.99 * creep["crept_cycle_time_s"]
    assert res.predicted.max_contour_error_mm <= 0.02 - res.margin_mm
    assert_within_limits(curve, res.profile.timed, LIMITS)


@pytest.mark.parametrize(("points", "corners"), [
    ([(100, 100), (150, 100), (150, 100.0008)], [50.0]),  # a turn 0.8 um before the end
    ([(100, 100), (100, 100.0008), (150, 100.0008)], [0.0008]),  # ... after the start
    ([(100, 100), (150, 100), (150, 100.31), (150.3, 100.31)], [50.0, 50.31]),  # two, close
])
def test_corners_next_to_each_other_or_to_an_end_are_all_stops(model, points, corners):
    """Corners close to an end or to each other are stops too: dropping those within 0.05 mm
    of an end and merging those within 0.5 mm of each other made each of these end
    solver_failed or crawl at the feed floor."""
    from optimizer.geometry.corners import corner_arc_lengths
    from optimizer.geometry.examples import polyline_nurbs

    curve = polyline_nurbs(points)
    assert corner_arc_lengths(curve) == pytest.approx(corners, abs=1e-9)
    res = optimize_segment(curve, 0.05, LIMITS, model, margin_mm=0.001)
    assert res.status is ResultStatus.OK, res.message
    assert res.cycle_time_s < 0.4  # 50 mm rest to rest plus short pieces (a crawl: > 1 s)
    assert_within_limits(curve, res.profile.timed, LIMITS)


def test_a_fallback_cut_short_is_a_time_limit_not_infeasible(monkeypatch):
    """Where the model predicts the target reachable by slowing the whole segment (its
    probe says so) but the uniform-override search ran out of time, the status is
    time_limit, never an infeasible whose message says the target is reachable. The deadline
    hitting inside the search is not reproducible in a test: the search is made to return
    what it returns then (None)."""
    import optimizer.planning.pipeline as pipeline
    from optimizer.toolpath.formats import load_toolpath

    monkeypatch.setattr(pipeline, "_slowed_that_holds", lambda *a, **k: None)
    curve = load_toolpath(str(LINUXCNC_FILES / "g6_homer_v1.ngc")).segments[8].curve
    res = optimize_segment(curve, 0.02, LIMITS, glitch_model())
    assert res.status is ResultStatus.TIME_LIMIT
    assert res.min_achievable_contour_error_mm <= 0.02 - res.margin_mm
    assert "reachable by slowing the whole segment" in res.message


def test_a_program_time_limit_passes_unused_time_on(monkeypatch):
    """Each segment gets the time left in proportion to its share of the length left: the
    first two lines of three equal ones finish well inside their thirds, so the last gets
    more than a third of the whole budget (g6_homer_v1 at 0.02 mm with 3 s: 16 / 16 ok; with
    fixed shares one segment ended time_limit after 0.98 s of solving)."""
    import optimizer.planning.pipeline as pipeline

    budgets: list[float | None] = []
    real = pipeline.optimize_segment

    def recording(*args: Any, **kwargs: Any) -> Any:
        budgets.append(kwargs["time_limit_s"])
        return real(*args, **kwargs)

    monkeypatch.setattr(pipeline, "optimize_segment", recording)
    lines = [line_nurbs((0.0, 100.0 * k), (300.0, 100.0 * k + 50.0)) for k in range(3)]
    program = Program(tuple(Segment(c, kind="line") for c in lines))
    result = pipeline.optimize_program(program, 0.05, LIMITS, time_limit_s=60.0)
    assert result.status is ResultStatus.OK
    assert budgets[0] == pytest.approx(20.0, rel=0.05)  # (the model load comes first)
    assert budgets[1] > 20.0 and budgets[2] > budgets[1] > budgets[0]
    assert budgets[2] < 60.0 - sum(s.solve_time_s for s in result.segments[:2]) + 1e-6


def test_programmed_feed_caps_each_segment_at_its_f_word(model):
    """``programmed_feed=True``: a segment with an F word runs no faster than it, one
    without runs at the machine's limits; off (the default) the F word is ignored."""
    line = line_nurbs((100.0, 100.0), (160.0, 130.0))
    program = Program((Segment(line, feed_mm_min=600.0), Segment(line)))
    capped = optimize_program(program, 0.05, LIMITS, model, programmed_feed=True)
    free = optimize_program(program, 0.05, LIMITS, model)
    first, second = capped.segments
    assert first.limits.feed_max_mm_s == 10.0 and second.limits.feed_max_mm_s is None
    assert first.profile.timed.feed_mm_s.max() <= 10.0 * (1 + 1e-9)
    assert_within_limits(line, first.profile.timed, first.limits)
    assert second.cycle_time_s == free.segments[1].cycle_time_s
    assert free.segments[0].profile.timed.feed_mm_s.max() > 100.0
    assert first.cycle_time_s > 5.0 * free.segments[0].cycle_time_s


def test_a_feed_limit_below_the_cap_floor_is_held(model):
    """The first pass's floor on the cap (1 mm/s at the default limits) follows a feed
    limit below it: at 0.02 mm/s g5_nurbs-xy ended solver_failed ("exceeds a limit 1x")."""
    line = line_nurbs((100.0, 100.0), (100.5, 100.2))
    limits = MachineLimits(feed_max_mm_s=0.05)
    res = optimize_segment(line, 0.05, limits, model, margin_mm=0.001)
    assert res.status is ResultStatus.OK, res.message
    assert res.profile.timed.feed_mm_s.max() <= 0.05 * (1 + 1e-9)
    assert res.cycle_time_s >= line.length / 0.05


def test_a_retimed_piece_that_carries_error_across_a_corner_goes_back():
    """g6_curva_farfalla_v1.ngc as it is, 0.02 mm, glitch model (glitch_model): every piece holds on
    its own, but with the retimed stop of the piece before the corner at s = 195.8 mm the model
    predicted 0.12 mm just after it (the following error at rest enters the next piece, whatever
    the dwell): that piece goes back to its first pass, and the segment holds."""
    from optimizer.toolpath.formats import load_toolpath

    curve = load_toolpath(str(LINUXCNC_FILES / "g6_curva_farfalla_v1.ngc")).segments[0].curve
    res = optimize_segment(curve, 0.02, LIMITS, glitch_model())
    assert res.status is ResultStatus.OK, res.message
    assert res.stages["unretimed_pieces"] == [2]
    assert res.predicted.max_contour_error_mm <= 0.02 - res.margin_mm
    assert_within_limits(curve, res.profile.timed, LIMITS)
