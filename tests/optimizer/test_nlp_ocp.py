"""The receding-horizon OCP (optimizer.planning.ocp) and the pipeline's ``planner="nlp"``.

Real solves with the shipped NARX models on short paths; every profile is checked
independently here (backward differences on the true curve, the free-run
prediction) against the limits and tolerance minus margin.
"""

from __future__ import annotations

import math
import shutil

import numpy as np
import pytest

from optimizer.geometry.examples import line_nurbs
from optimizer.planning.evaluation import check_profile
from optimizer.planning.limits import MachineLimits
from optimizer.planning.ocp import stage_geometry
from optimizer.planning.pipeline import load_default_model, optimize_segment
from optimizer.planning.result import ResultStatus

LIMITS = MachineLimits()


@pytest.fixture(scope="module")
def narx():
    return load_default_model()


def test_stage_geometry_matches_the_curve_between_breakpoints_and_keeps_knots():
    from optimizer.geometry.examples import butterfly_curve
    from optimizer.planning.nlp_geometry import DEGREE
    from optimizer.planning.ocp import knot_arc_lengths

    curve = butterfly_curve()
    knots = knot_arc_lengths(curve)
    assert knots.size > 10 and np.all(np.diff(knots) > 0)
    a = np.array([10.0, 500.0, 2000.0, knots[7] - 0.3])
    b = a + np.array([0.8, 2.0, 4.0, 1.0])
    Q = 4
    geo = stage_geometry(curve, a, b, Q, 0.0, knots)
    n = Q * (DEGREE + 1)
    starts, lens = geo[:, 2 * n:2 * n + Q], geo[:, 2 * n + Q:]
    np.testing.assert_allclose(starts[:, 0], a)
    np.testing.assert_allclose(starts[:, -1] + lens[:, -1], b)
    assert np.any(np.isclose(starts[3, 1:], knots[7], atol=1e-12))  # a breakpoint on the knot
    for k in range(a.size):
        s = np.linspace(a[k], b[k], 41)[:-1]
        idx = np.searchsorted(starts[k], s, side="right") - 1
        tau = (s - starts[k, idx]) / lens[k, idx]
        ref = np.asarray(curve(curve.arc_length.u_of_s(s)))[:, :2]
        ref -= np.asarray(curve(curve.arc_length.u_of_s(np.array([a[k]]))))[0, :2]
        for axis in range(2):
            c = geo[k, axis * n:(axis + 1) * n].reshape(Q, DEGREE + 1)[idx]
            val = np.polynomial.polynomial.polyval(tau, c.T, tensor=False)
            np.testing.assert_allclose(val, ref[:, axis], atol=1e-6)


@pytest.fixture(scope="module")
def line_result(narx):
    """A 30 mm diagonal at 0.05 mm (the model predicts a lag-mismatch error near the target
    at full feed) planned with ``planner="nlp"``: one OCP run for the tests below."""
    curve = line_nurbs((100.0, 100.0), (121.0, 121.0))
    return curve, optimize_segment(curve, 0.05, LIMITS, narx, planner="nlp")


def test_planner_nlp_reports_what_planned_the_segment(line_result):
    _, res = line_result
    rep = res.stages["planner"]
    assert rep["planner"] in ("nlp", "heuristic")
    assert rep["solver"] == "ipopt" and rep["iterations"] > 0 and rep["cpu_s"] > 0
    split = rep["solver_cpu_s"]  # the solver's CPU time by part, within the OCP's
    assert 0 < split["total"] <= rep["cpu_s"]
    assert 0 < split["nlp_hess_l"] < split["total"]
    assert 0 <= rep["windows_guarded"] <= rep["windows"]
    if rep["planner"] == "heuristic":
        assert rep["reason"]
    else:
        assert res.cycle_time_s < rep["heuristic_cycle_time_s"]
        assert rep["nlp_cycle_time_s"] == pytest.approx(res.cycle_time_s)
    assert res.status is ResultStatus.OK


def test_the_planned_profile_is_rest_to_rest_within_limits_and_tolerance(line_result, narx):
    from optimizer.planning.profile import TimedProfile

    curve, res = line_result
    prof = TimedProfile(res.profile.sample_period_s, np.asarray(res.profile.s_mm))
    assert prof.s_mm[0] == 0.0 and prof.s_mm[-1] == pytest.approx(curve.length, abs=1e-9)
    assert np.all(np.diff(prof.s_mm) >= -1e-12)
    # the axis setpoints' backward differences, computed here, within every limit
    pos = np.asarray(curve(curve.arc_length.u_of_s(prof.s_mm)))[:, :2]
    T = prof.sample_period_s
    v = np.diff(pos, axis=0) / T
    a = np.diff(v, axis=0) / T
    j = np.diff(a, axis=0) / T
    for k, ax in enumerate(LIMITS.axes):
        assert np.abs(v[:, k]).max() <= ax.v_max_mm_s * (1 + 1e-9)
        assert np.abs(a[:, k]).max() <= ax.a_max_mm_s2 * (1 + 1e-9)
        assert np.abs(j[:, k]).max() <= ax.jerk_max_mm_s3 * (1 + 1e-9)
    check = check_profile(curve, prof, LIMITS, narx)
    assert check.max_contour_error_mm <= (0.05 - res.margin_mm) * (1 + 1e-9)


def test_an_arx_model_keeps_the_heuristic_with_the_reason():
    from models.linear_arx import ArxRegressor  # noqa: F401  (the test pipeline's model type)

    class Arx:
        class _R:
            def simulate(self, u, y0=None):
                return 1e-4 * np.asarray(u)
        x = _R()
        y = _R()
        card = None

    curve = line_nurbs((0.0, 0.0), (30.0, 0.0))
    res = optimize_segment(curve, 0.05, LIMITS, Arx(), margin_mm=0.004, planner="nlp")
    rep = res.stages["planner"]
    assert rep["planner"] == "heuristic"
    assert "NARX" in rep["reason"] or "heuristic ended" in rep["reason"]


def test_an_unknown_planner_is_refused():
    from models.errors import ContourfeedError

    with pytest.raises(ContourfeedError, match="planner"):
        optimize_segment(line_nurbs((0.0, 0.0), (10.0, 0.0)), 0.05, LIMITS, object(),
                         margin_mm=0.004, planner="fast")


def test_the_rest_request_takes_the_planner_and_refuses_others():
    from pydantic import ValidationError

    from service.schemas import OptimizeRequest

    body = {"toolpath": {"units": "mm", "segments": [
        {"degree": 1, "control_points": [[0.0, 0.0], [10.0, 0.0]]}]}, "tolerance_mm": 0.05}
    assert OptimizeRequest.model_validate(body).planner == "heuristic"
    req = OptimizeRequest.model_validate({**body, "planner": "nlp", "solver": "fatrop"})
    assert (req.planner, req.solver) == ("nlp", "fatrop")
    with pytest.raises(ValidationError, match="planner"):
        OptimizeRequest.model_validate({**body, "planner": "fast"})


def test_the_window_guess_from_rest_follows_the_warm_starts_launch():
    """From rest the guessed stage jerks launch the motion as the warm start does (a rule
    that tracks the warm start's feed as a function of arc length stays near rest where
    that feed is 0 at s = 0), and the guess obeys the exact triple integrator."""
    from optimizer.planning.ocp import _Feed, _track
    from optimizer.planning.profile import TimedProfile

    T, j_max, L = 250e-6, 5e5, 20.0
    t = np.arange(0, 0.3, T)
    # a jerk-limited launch to 100 mm/s (jerk 2e5 mm/s^3 for 22.4 ms each way), then cruise
    tj = math.sqrt(100.0 / 2e5)
    v = np.where(t < tj, 0.5 * 2e5 * t**2,
                 np.where(t < 2 * tj, 100.0 - 0.5 * 2e5 * (2 * tj - t) ** 2, 100.0))
    s = np.minimum(np.r_[0.0, np.cumsum(0.5 * (v[1:] + v[:-1]) * T)], L)
    prof = TimedProfile(T, s)
    h, n = 8 * T, 40
    zs, js = _track(np.zeros(4), _Feed(prof), n, h, j_max, L)
    ref = np.interp(h * np.arange(n + 1), prof.t_s, prof.s_mm)
    assert zs[-1, 0] == pytest.approx(ref[-1], rel=0.02)
    assert np.abs(zs[:, 0] - ref).max() <= 0.02 * ref[-1]
    assert np.abs(js).max() <= 0.9 * j_max
    # exact propagation: s, sd, sdd of node k + 1 from node k and the stage jerk
    for k in range(n):
        s0, v0, a0 = zs[k, :3]
        assert zs[k + 1, 1] == pytest.approx(v0 + a0 * h + js[k] * h**2 / 2, abs=1e-9)
        assert zs[k + 1, 0] == pytest.approx(s0 + v0 * h + a0 * h**2 / 2 + js[k] * h**3 / 6,
                                             abs=1e-9)


def test_the_terminal_table_is_at_rest_at_the_path_end():
    """The warm start's sampled feed is not 0 at the end (its last step to ``L``); the
    terminal table the OCP uses is, in feed and acceleration, and elsewhere unchanged."""
    from optimizer.planning.ocp import _Feed, _terminal
    from optimizer.planning.profile import TimedProfile

    T, L = 250e-6, 5.0
    t = np.arange(0, 0.2, T)
    # a cosine stop: feed 0 at both ends of 0.1 s, then at rest
    tt = np.minimum(t, 0.1)
    s = L * (0.5 - 0.5 * np.cos(np.pi * tt / 0.1))
    s[-1] = L
    feed = _Feed(TimedProfile(T, s))
    grid = np.linspace(L - 1.0, L, 9)
    v_raw, a_raw = feed.terminal(grid)
    assert v_raw[-1] > 0.0  # the sampled table's last step
    v, a = _terminal(feed, L - 1.0, 1.0, 9, L)
    assert v[-1] == 0.0 and a[-1] == 0.0
    np.testing.assert_array_equal(v[:-1], v_raw[:-1])
    np.testing.assert_array_equal(a[:-1], a_raw[:-1])


def test_the_hessian_option_is_checked_and_keys_the_solver():
    from optimizer.planning.ocp import OcpOptions, _key, _solver_options

    with pytest.raises(ValueError, match="hessian must be one of"):
        OcpOptions(hessian="bfgs")
    with pytest.raises(ValueError, match="needs solver 'ipopt'"):
        OcpOptions(solver="fatrop", hessian="limited-memory")
    with pytest.raises(ValueError, match="lbfgs_history"):
        OcpOptions(hessian="limited-memory", lbfgs_history=0)
    exact = _key(OcpOptions(), "m")
    lbfgs = _key(OcpOptions(hessian="limited-memory"), "m")
    assert exact != lbfgs
    assert lbfgs != _key(OcpOptions(hessian="limited-memory", lbfgs_history=20), "m")
    assert exact == _key(OcpOptions(lbfgs_history=20), "m")  # unused with the exact one
    bounds = np.zeros(1), np.zeros(1)
    assert "hessian_approximation" not in _solver_options(exact, *bounds)["ipopt"]
    ipopt = _solver_options(lbfgs, *bounds)["ipopt"]
    assert ipopt["hessian_approximation"] == "limited-memory"
    assert ipopt["limited_memory_max_history"] == 6


def test_the_jit_option_keys_the_solver_and_its_disk_cache(tmp_path, monkeypatch):
    import casadi as ca

    from optimizer.planning.ocp import OcpOptions, _JitCache, _key

    plain, jit = _key(OcpOptions(), "m"), _key(OcpOptions(jit=True), "m")
    assert plain != jit
    monkeypatch.setenv("CONTOURFEED_OCP_CACHE", str(tmp_path))
    x, p = ca.MX.sym("x"), ca.MX.sym("p")
    nlp = {"x": x, "p": p, "f": (x - p) ** 2, "g": x}

    def path(key, problem=nlp, opts=None):
        return _JitCache(key, problem, opts or {"a": 1}).path

    a = path(jit)
    assert a.parent == tmp_path and a == path(_key(OcpOptions(jit=True), "m"))
    assert a != path(_key(OcpOptions(jit=True, solver="fatrop"), "m"))
    assert a != path(_key(OcpOptions(jit=True), "other model"))
    assert a != path(jit, opts={"a": 2})
    assert a != path(jit, problem={**nlp, "f": (x - 2 * p) ** 2})  # another formulation
    cache = _JitCache(jit, nlp, {"a": 1})
    with cache.locked():
        assert cache.load() is None  # nothing cached: built
    a.write_bytes(b"not a serialized solver")
    with cache.locked():
        assert cache.load() is None  # a broken file is built again, not trusted


def test_the_jit_cache_keeps_the_most_recently_used_solvers(tmp_path, monkeypatch):
    """A save prunes the cache to ``JIT_CACHE_KEEP`` solvers, the most recently used (a
    load marks its file used); other files stay. A real (tiny) solver is saved and loaded."""
    import os

    import casadi as ca

    from optimizer.planning import ocp
    from optimizer.planning.ocp import OcpOptions, _JitCache, _key

    monkeypatch.setenv("CONTOURFEED_OCP_CACHE", str(tmp_path))
    monkeypatch.setattr(ocp, "JIT_CACHE_KEEP", 3)
    old = [tmp_path / f"window-ipopt-{i:020d}.casadi" for i in range(5)]
    for i, f in enumerate(old):
        f.write_bytes(b"x")
        os.utime(f, (1e9 + i, 1e9 + i))
    other = tmp_path / "notes.txt"
    other.write_text("kept")
    x, p = ca.MX.sym("x"), ca.MX.sym("p")
    nlp = {"x": x, "p": p, "f": (x - p) ** 2, "g": x}
    cache = _JitCache(_key(OcpOptions(jit=True), "m"), nlp, {})
    solver = ca.nlpsol("s", "ipopt", nlp, {"ipopt": {"print_level": 0}, "print_time": False})
    with cache.locked():
        cache.save(solver)
    assert sorted(tmp_path.glob("window-*.casadi")) == sorted([cache.path, old[4], old[3]])
    assert other.read_text() == "kept"
    os.utime(cache.path, (1e9, 1e9))  # the oldest now, until it is loaded
    with cache.locked():
        assert cache.load() is not None
    assert cache.path.stat().st_mtime > old[4].stat().st_mtime
    assert _JitCache.prune(tmp_path, keep=1) == [old[4], old[3]]
    assert sorted(tmp_path.glob("window-*.casadi")) == [cache.path]


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("gcc") is None, reason="jit needs gcc")
def test_the_jit_compiled_ocp_plans_the_same_profile(line_result, narx, tmp_path, monkeypatch):
    """The compiled, call-structured problem is the same problem: the same planner and
    cycle time, and the same samples within 50 um. Its derivatives round differently, so
    the iterates differ; where no bound is active the window's optimum is flat in the
    nodes (the objective is the terminal progress), and the two runs end at different
    points of it (7..17 um apart on this 30 mm line). Both without the reversal guard (its
    re-solve is a second problem, compiled too with ``jit``). It compiles into a fresh
    cache folder (about 100 CPU s; the user's cache is not touched)."""
    from optimizer.planning.ocp import OcpOptions

    monkeypatch.setenv("CONTOURFEED_OCP_CACHE", str(tmp_path))

    curve, _ = line_result
    res = optimize_segment(curve, 0.05, LIMITS, narx, planner="nlp",
                           ocp_options=OcpOptions(guard_reversal=False))
    jit = optimize_segment(curve, 0.05, LIMITS, narx, planner="nlp",
                           ocp_options=OcpOptions(jit=True, guard_reversal=False))
    assert jit.stages["planner"]["planner"] == res.stages["planner"]["planner"]
    assert jit.cycle_time_s == pytest.approx(res.cycle_time_s, abs=1e-12)
    np.testing.assert_allclose(jit.profile.s_mm, res.profile.s_mm, atol=0.05)


def test_stage_geometry_is_finite_where_the_parametrisation_stops():
    """A doubled control point at the start: the speed |C'| vanishes there and the curve's
    curvature is infinite at u = 0. The pieces take the frame from just inside and still
    follow the curve."""
    from optimizer.geometry.nurbs import Nurbs
    from optimizer.planning.nlp_geometry import DEGREE

    curve = Nurbs(np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 2.0], [3.0, 3.0], [5.0, 3.0]]), 3)
    assert not np.isfinite(curve.geometry(np.array([0.0])).curvature_1_mm[0])
    Q = 4
    a, b = np.array([0.0]), np.array([0.1])
    geo = stage_geometry(curve, a, b, Q, 0.0, None)
    assert np.isfinite(geo).all()
    n = Q * (DEGREE + 1)
    starts, lens = geo[0, 2 * n:2 * n + Q], geo[0, 2 * n + Q:]
    s = np.linspace(0.0, 0.1, 41)[:-1]
    idx = np.searchsorted(starts, s, side="right") - 1
    tau = (s - starts[idx]) / lens[idx]
    ref = np.asarray(curve(curve.arc_length.u_of_s(s)))[:, :2]
    ref -= ref[0]
    for axis in range(2):
        c = geo[0, axis * n:(axis + 1) * n].reshape(Q, DEGREE + 1)[idx]
        val = np.polynomial.polynomial.polyval(tau, c.T, tensor=False)
        np.testing.assert_allclose(val, ref[:, axis], atol=1e-4)


def test_a_plan_stopped_by_its_deadline_reports_no_infeasibility_figures(narx):
    """Stopped before any window committed, the OCP has no solver figures to report: None,
    not 0.0 (which would read as converged)."""
    import time

    from optimizer.planning.ocp import OcpStatus, plan_ocp

    curve = line_nurbs((0.0, 0.0), (5.0, 0.0))
    warm = optimize_segment(curve, 0.05, LIMITS, narx, planner="heuristic").profile.timed
    res = plan_ocp(curve, LIMITS, narx, 0.04, warm, deadline=time.perf_counter() - 1.0)
    assert res.status is OcpStatus.TIME_LIMIT and res.profile is None
    assert res.max_dual_infeasibility is None and res.max_constraint_violation is None


def test_the_last_windows_arrival_holds_one_node_and_frees_the_rest(narx):
    """Node n at (L, 0, 0), the jerks from n on at 0; the later nodes unbounded (the
    dynamics keep them at rest); the rows rest makes active dropped from stage n on, the
    stage into the stop and every contour row kept."""
    from optimizer.planning.ocp import PIN, OcpOptions, _arrival_bounds, window_solver

    ws, _ = window_solver(narx, OcpOptions())
    N, M, nz, rows = ws.N, ws.M, ws.nz, ws.nz + ws.n_rows
    lbx, ubx = np.full(ws.n_w, -5.0), np.full(ws.n_w, 5.0)
    n, s_end = 25, 0.7
    lb, ub, lg, ug = _arrival_bounds(ws, n, s_end, lbx, ubx)
    i = ws.z_slice(n).start
    assert (lb[i], ub[i]) == (s_end - PIN, s_end)
    assert np.all(lb[i + 1:i + 3] == -PIN) and np.all(ub[i + 1:i + 3] == PIN)
    np.testing.assert_array_equal(lb[i + 3:i + nz], lbx[i + 3:i + nz])  # j_prev, NARX
    for k in range(n + 1, N + 1):
        assert np.all(np.isinf(lb[ws.z_slice(k)])) and np.all(np.isinf(ub[ws.z_slice(k)]))
    for k in range(N):
        held = k >= n
        assert bool(lb[ws.u_index(k)] == -PIN) == held == bool(ub[ws.u_index(k)] == PIN)
        r0 = k * rows + nz
        np.testing.assert_array_equal(np.isinf(lg[r0:r0 + M]), np.full(M, held)
                                      | np.isinf(ws.lbg[r0:r0 + M]))
        assert bool(np.isinf(lg[r0 + ws.n_rows - 1])) == held  # feed >= 0
        # the axis and contour rows between them untouched
        np.testing.assert_array_equal(lg[r0 + M:r0 + ws.n_rows - 1],
                                      ws.lbg[r0 + M:r0 + ws.n_rows - 1])
        np.testing.assert_array_equal(ug[r0:r0 + ws.n_rows], ws.ubg[r0:r0 + ws.n_rows])
    # the terminal set is dropped: the stop holds it
    assert np.all(ws.ubg[-2:] == 0.0) and np.all(np.isinf(ug[-2:]))
    # with the no-reversal row (before the terminal set), that row too
    wr, _ = window_solver(narx, OcpOptions(no_reversal=True))
    assert wr.lbg.size == ws.lbg.size + 1
    lb, ub, lg, ug = _arrival_bounds(wr, n, s_end, lbx, ubx)
    assert wr.lbg[-3] == 0.0 and np.isinf(wr.ubg[-3]) and np.isinf(lg[-3])
    assert np.all(np.isinf(ug[-2:]))
    np.testing.assert_array_equal(lg[:n * rows], ws.lbg[:n * rows])


def test_a_second_pass_from_the_first_answer_is_not_longer_and_is_reported(narx):
    """``OcpOptions.passes``: pass 2 starts from pass 1's answer (warm start and terminal
    feed table); the answer is the last pass that held and was shorter, the report lists
    every pass, and the cost figures are summed over them."""
    from optimizer.planning.ocp import OcpOptions
    from optimizer.planning.reports import PASS_OUTCOMES, PlannerReport

    curve = line_nurbs((0.0, 0.0), (5.0, 3.0))
    opts = OcpOptions(passes=3, pass_gain=0.0)
    res = optimize_segment(curve, 0.05, LIMITS, narx, planner="nlp", ocp_options=opts)
    rep = res.stages["planner"]
    assert res.status is ResultStatus.OK and rep["planner"] == "nlp"
    passes = rep["passes"]
    assert 2 <= len(passes) <= 3 and passes[0]["outcome"] == "shorter"
    assert all(p["outcome"] in PASS_OUTCOMES for p in passes)
    shorter = [p["cycle_time_s"] for p in passes if p["outcome"] == "shorter"]
    assert [p["outcome"] for p in passes[:len(shorter)]] == ["shorter"] * len(shorter)
    assert all(b < a for a, b in zip(shorter, shorter[1:], strict=False))
    assert shorter[0] < rep["heuristic_cycle_time_s"]
    # the answer is the last shorter pass, never longer than the first
    assert res.cycle_time_s == pytest.approx(shorter[-1])
    assert res.cycle_time_s <= shorter[0]
    assert rep["nlp_cycle_time_s"] == pytest.approx(res.cycle_time_s)
    if len(passes) > len(shorter):  # the pass after the kept one was refused
        assert passes[-1]["cycle_time_s"] is None or passes[-1]["cycle_time_s"] >= shorter[-1]
    assert rep["cpu_s"] == pytest.approx(sum(p["cpu_s"] for p in passes))
    assert rep["iterations"] == sum(p["iterations"] for p in passes)
    prof = res.profile.timed
    check = check_profile(curve, prof, LIMITS, narx)
    assert check.worst <= 1.0 + 1e-6
    assert check.max_contour_error_mm <= (0.05 - res.margin_mm) * (1 + 1e-9)
    back = PlannerReport.from_dict(rep)
    assert back.to_dict() == rep and len(back.passes) == len(passes)


def test_the_passes_options_are_checked():
    from optimizer.planning.ocp import OcpOptions

    with pytest.raises(ValueError, match="passes"):
        OcpOptions(passes=0)
    with pytest.raises(ValueError, match="pass_gain"):
        OcpOptions(pass_gain=1.0)
    with pytest.raises(ValueError, match="pass_speed"):
        OcpOptions(pass_speed=0.0)
    assert OcpOptions().passes == 1


def test_every_guess_of_the_last_window_keeps_the_dynamics_and_arrives_at_rest(narx,
                                                                               monkeypatch):
    """Each solve of the last window (every stopping node the bisection tries) starts from a
    point that satisfies the stage dynamics rows (triple integrator and NARX recurrence)
    and sits exactly at rest at the path end from its arrival node on: a guess clipped at
    the nodes while its feed and NARX states are not breaks the dynamics in its last
    stages, and IPOPT then spends its iterations repairing them."""
    import optimizer.planning.ocp as ocp

    curve = line_nurbs((0.0, 0.0), (12.0, 5.0))
    warm = optimize_segment(curve, 0.05, LIMITS, narx, planner="heuristic").profile.timed
    starts = []
    real = ocp._call

    def spy(ws, split, **kw):
        lbx = kw["lbx"]
        held = [k for k in range(ws.N + 1) if lbx[ws.z_slice(k).start + 1] == -ocp.PIN]
        if held:
            g = np.asarray(ws.solver.get_function("nlp_g")(kw["x0"], kw["p"])).ravel()
            starts.append((ws, held[0], np.asarray(kw["x0"]).ravel(), g, kw["lbx"],
                           kw["ubx"]))
        return real(ws, split, **kw)

    monkeypatch.setattr(ocp, "_call", spy)
    res = ocp.plan_ocp(curve, LIMITS, narx, 0.04, warm)
    assert starts, "no solve of the last window"
    for ws, n, x0, g, lbx, ubx in starts:
        rows = ws.nz + ws.n_rows
        dyn = np.abs(g[:ws.N * rows].reshape(ws.N, rows)[:, :ws.nz])
        worst = np.unravel_index(int(np.argmax(dyn)), dyn.shape)
        assert dyn.max() <= 1e-6, (n, worst, float(dyn.max()))
        assert np.all(x0 >= lbx) and np.all(x0 <= ubx)
        for k in range(n, ws.N + 1):
            z = x0[ws.z_slice(k)]
            assert abs(z[1]) <= ocp.PIN and abs(z[2]) <= ocp.PIN
    assert res.iterations > 0


def _failing_windows(narx):
    """A 30 mm line planned with windows stopped at 3 IPOPT iterations (they fail): the
    curve, the contour target, the result and the planner for other options."""
    from optimizer.planning.ocp import OcpOptions, plan_ocp

    curve = line_nurbs((100.0, 100.0), (121.0, 121.0))
    heur = optimize_segment(curve, 0.05, LIMITS, narx, planner="heuristic")
    target = 0.05 - heur.margin_mm

    def plan(options):
        return plan_ocp(curve, LIMITS, narx, target, heur.profile.timed, options=options)

    return curve, target, plan(OcpOptions(max_iter=3)), plan


def _assert_rest_to_rest_within(curve, prof, target, narx):
    """Rest to rest over the whole curve, never running back, within every axis limit on
    the true curve and the contour target (the pipeline's independent check)."""
    assert prof.s_mm[0] == 0.0 and prof.s_mm[-1] == pytest.approx(curve.length, abs=1e-9)
    assert np.all(np.diff(prof.s_mm) >= -1e-12)
    check = check_profile(curve, prof, LIMITS, narx)
    assert check.worst <= 1.0 + 1e-9
    assert check.max_contour_error_mm <= target * (1 + 1e-9)


def test_a_failed_window_follows_the_warm_start_and_the_run_goes_on(narx):
    """Windows stopped at 3 IPOPT iterations fail; with ``follows`` their stretches follow
    the warm start and the run ends at rest at the end, within every limit and the contour
    bound (checked here, independently); without, the first failure ends the run."""
    from optimizer.planning.ocp import OcpOptions, OcpStatus

    curve, target, res, plan = _failing_windows(narx)
    assert res.status is OcpStatus.OK and res.extra["followed_windows"] >= 1
    assert not res.converged and "followed the warm start" in res.message
    assert any(w.return_status.endswith("the warm start") for w in res.windows)
    _assert_rest_to_rest_within(curve, res.profile, target, narx)
    none = plan(OcpOptions(max_iter=3, follows=0))
    assert none.status is OcpStatus.FAILED and none.profile is None
    with pytest.raises(ValueError, match="follows"):
        OcpOptions(follows=-1)


def test_a_failed_run_is_planned_again_with_the_no_reversal_row(narx):
    """A piece whose OCP run fails (3 iterations per solve, no follows) is planned once more
    with the no-reversal row; the report sums both runs and says so. Without the rescue,
    one run."""
    import dataclasses

    from optimizer.planning.ocp import OcpOptions

    curve = line_nurbs((100.0, 100.0), (121.0, 121.0))
    opt = OcpOptions(max_iter=3, follows=0)
    res = optimize_segment(curve, 0.05, LIMITS, narx, planner="nlp", ocp_options=opt)
    rep = res.stages["planner"]
    assert rep["planner"] == "heuristic" and rep["reason"].startswith("the NLP failed")
    assert "planned again with the no-reversal row after: window at s = " in rep["reason"]
    once = optimize_segment(curve, 0.05, LIMITS, narx, planner="nlp",
                            ocp_options=dataclasses.replace(opt, rescue_no_reversal=False))
    one = once.stages["planner"]
    assert "no-reversal" not in one["reason"]
    assert rep["iterations"] > one["iterations"] and rep["cpu_s"] > one["cpu_s"]
    assert res.cycle_time_s == once.cycle_time_s  # the heuristic's profile stands


def test_a_node_guess_behind_the_committed_state_gives_no_empty_trust_region():
    """Node guesses further behind ``s0`` (or past ``L``) than their region is wide gave
    ``lo > hi`` (IPOPT and DAQP then refuse the problem as ill-posed); regions that were
    not empty stay as they were."""
    from optimizer.planning.ocp import _trust

    s0, L, T = 10.0, 12.0, 250e-6
    c = np.array([10.0, 9.0, 9.5, 10.2, 11.0, 14.0])
    v = np.full(c.size, 100.0)
    lo, hi, _ = _trust(c, v, s0, T, L, 0)
    assert np.all(lo <= hi) and np.all(lo >= s0) and np.all(hi <= L)
    ok = np.array([10.0, 10.1, 10.3, 10.6, 11.0, 11.5])
    lo2, hi2, _ = _trust(ok, v, s0, T, L, 0)
    step = np.r_[np.diff(ok), np.diff(ok)[-1:]]
    delta = (0.1 + 0.5 * np.abs(step) + 0.1 * (ok - s0)) * (np.arange(ok.size) > 0)
    np.testing.assert_array_equal(lo2, np.maximum(ok - delta, s0))
    np.testing.assert_array_equal(hi2, np.minimum(ok + delta, L))


def test_the_state_after_joined_samples_extends_back_onto_them():
    """The next window after a join starts from the cubic through the last four samples:
    the stage function's history (``s0 - v t + a t^2/2 - j t^3/6`` at 1..3 samples back)
    is then those samples, and on a cubic the state is its own."""
    from optimizer.planning.ocp import HISTORY, _cubic_state

    T = 250e-6
    t = np.arange(-3, 1) * T
    s0, v, a, j = 12.5, 310.0, -4200.0, 3.1e5
    s = s0 + v * t + a * t**2 / 2 + j * t**3 / 6
    np.testing.assert_allclose(_cubic_state(s, T), [s0, v, a, j], rtol=1e-6)
    rough = s + np.array([2e-7, -1e-7, 3e-7, 0.0])  # samples of no single cubic
    z = _cubic_state(rough, T)
    back = np.arange(HISTORY, 0, -1) * T
    hist = z[0] - z[1] * back + z[2] * back**2 / 2 - z[3] * back**3 / 6
    np.testing.assert_allclose(np.r_[hist, z[0]], rough, rtol=0, atol=1e-12)


def test_the_reversal_test_is_the_no_reversal_row_at_the_windows_end():
    """``_reverses``: ``sd_N >= min(sdd_N, 0)^2 / (2 J)`` broken by more than the tolerance
    (scaled by the feed scale); ``_lam_for`` moves multipliers between the two row layouts
    (the no-reversal row third from the end)."""
    from types import SimpleNamespace

    from optimizer.planning.ocp import REVERSAL_TOL, _lam_for, _reverses

    ws = SimpleNamespace(N=2, z_slice=lambda k: slice(3 * k, 3 * k + 3),
                         lbg=np.zeros(5))
    scale = np.array([10.0, 100.0, 1000.0, 1e5])  # s, feed, acceleration, jerk J

    def win(sd: float, sdd: float) -> SimpleNamespace:
        w = np.zeros(9)
        w[6:9] = [0.0, sd / scale[1], sdd / scale[2]]
        return SimpleNamespace(w=w, scale=scale)

    # from sdd = -1000 the feed falls by 1000^2 / (2e5) = 5 mm/s before the braking ends
    assert _reverses(ws, win(0.0, -1000.0))
    assert not _reverses(ws, win(5.0, -1000.0))
    assert not _reverses(ws, win(5.0 - 0.5 * REVERSAL_TOL * scale[1], -1000.0))
    assert _reverses(ws, win(5.0 - 2.0 * REVERSAL_TOL * scale[1], -1000.0))
    assert not _reverses(ws, win(0.0, 500.0))  # accelerating: nothing to brake
    lam_x = np.arange(3.0)
    longer = _lam_for(SimpleNamespace(lbg=np.zeros(6)), (lam_x, np.arange(1.0, 6.0)))
    np.testing.assert_array_equal(longer[1], [1.0, 2.0, 3.0, 0.0, 4.0, 5.0])
    back = _lam_for(ws, longer)
    np.testing.assert_array_equal(back[1], np.arange(1.0, 6.0))
    assert back[0] is lam_x and _lam_for(ws, None) is None


def test_a_window_that_ends_running_back_is_solved_again_with_the_no_reversal_row(
        narx, monkeypatch):
    """With the reversal tolerance at -inf every ordinary window counts as running back;
    those that end near the path end (on this short line: all) are solved again on the
    no-reversal solver from their own solution: the run goes on
    with its own solver between them (the multipliers moved between the layouts), ends at
    rest at the end, and its profile keeps every limit and the contour bound (checked here,
    independently)."""
    from optimizer.planning import ocp

    curve = line_nurbs((100.0, 100.0), (121.0, 121.0))
    heur = optimize_segment(curve, 0.05, LIMITS, narx, planner="heuristic")
    target = 0.05 - heur.margin_mm
    monkeypatch.setattr(ocp, "REVERSAL_TOL", -np.inf)
    res = ocp.plan_ocp(curve, LIMITS, narx, target, heur.profile.timed)
    assert res.status is ocp.OcpStatus.OK
    ordinary = sum(1 for w in res.windows if w.end_bisection == 0)
    assert 1 <= res.extra["reversal_guards"] <= ordinary
    assert res.extra["reversal_guards_kept"] >= 1
    assert "solved again with the no-reversal row" in res.message
    prof = res.profile
    assert prof.s_mm[-1] == pytest.approx(curve.length, abs=1e-9)
    assert np.all(np.diff(prof.s_mm) >= -1e-12)
    check = check_profile(curve, prof, LIMITS, narx)
    assert check.worst <= 1.0 + 1e-9
    assert check.max_contour_error_mm <= target * (1 + 1e-9)


def test_the_tracking_programme_with_axis_rows_keeps_the_axes_jerk_on_a_curve():
    """Round a 5 mm circle at a steady feed the path jerk is 0 but the axes' is
    ``v^3 / R^2``: from a feed where that is 0.8x their limit towards targets where it is
    1.5x, the path-limited programme tracks the targets and breaks it; with the axis rows
    (linearised differences of the true curve, re-linearised) the motion keeps every axis
    limit of the check, stays behind and never runs back. The rows are the check's own
    values at the samples they are linearised at."""
    from optimizer.geometry.examples import circle
    from optimizer.planning.ocp import (
        AXIS_MARGIN,
        _AxisRows,
        _guess_jerks,
        _rollout,
        _stage_samples,
        _true_ratios,
    )

    curve = circle(5.0)
    T, M = 250e-6, 8
    h = M * T
    lims = np.array([2500.0, 2500.0, 2.5e4, 2.5e4, 5e5, 5e5])
    v0, v = ((f * lims[4] * 5.0**2) ** (1 / 3) for f in (0.8, 1.5))
    s0, n = 2.0, 20
    state = np.array([s0, v0, 0.0, 0.0])
    s_t, v_t = s0 + v * h * np.arange(1, n + 1), np.full(n, v)
    axes = _AxisRows(curve, s0 - v0 * T * np.arange(2, -1, -1), T, 1.0 / lims)
    args = (state[:3], s_t, v_t, h, M, lims[4], lims[2], v, None, float(curve.length))

    def samples(js):
        return _stage_samples(_rollout(state, js, h), js, h, M)

    plain, _ = _guess_jerks(*args)
    assert axes.ratios(samples(plain)) > 1.4
    held, ok = _guess_jerks(*args, axes=axes)
    s = samples(held)
    assert ok and axes.ratios(s) <= 1.0
    assert np.all(np.diff(np.r_[s0, s]) >= 0.0) and s[-1] < samples(plain)[-1]
    S = np.eye(s.size)  # the samples themselves as the unknowns
    A, lo, hi = axes.rows(s, S, np.zeros(s.size))
    r = _true_ratios(curve, np.r_[axes.s_hist, s], T, axes.inv_lim)
    np.testing.assert_allclose(np.abs((1.0 - AXIS_MARGIN) - hi + A @ s), r.T.ravel(),
                               rtol=1e-6, atol=1e-9)


def test_a_failed_window_follows_with_the_axis_rows_alone(narx, monkeypatch):
    """With no path-limited follow to try (``FOLLOW_JERKS`` empty) the windows stopped at 3
    IPOPT iterations follow through the tracking programme with the axis rows, and the run
    ends at rest at the end within every limit and the contour bound (checked here)."""
    from optimizer.planning import ocp
    from optimizer.planning.ocp import OcpStatus

    monkeypatch.setattr(ocp, "FOLLOW_JERKS", ())
    curve, target, res, _ = _failing_windows(narx)
    assert res.status is OcpStatus.OK and res.extra["followed_windows"] >= 1
    _assert_rest_to_rest_within(curve, res.profile, target, narx)
