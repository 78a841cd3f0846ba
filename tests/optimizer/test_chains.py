"""Cutting runs as one path: fit within the share, corners kept, exports that keep the plan."""

from __future__ import annotations

import math

import numpy as np
import pytest

from optimizer.errors import ToolpathError
from optimizer.planning.chains import cutting_runs, join_program, programmed_distance_mm
from optimizer.toolpath.formats.gcode import read_gcode


def _chords_gcode(vertices: np.ndarray, *, retract_after: int | None = None) -> str:
    lines = ["G21 G90 G17", "G0 Z5", f"G0 X{vertices[0, 0]:.6f} Y{vertices[0, 1]:.6f}",
             "G1 Z-1 F300", "F3000"]
    for k, (x, y) in enumerate(vertices[1:], start=1):
        lines.append(f"G1 X{x:.6f} Y{y:.6f}")
        if k == retract_after:
            lines += ["G0 Z5", "G1 Z-1 F300", "F3000"]
    return "\n".join(lines + ["G0 Z5", "M2"]) + "\n"


def _circle_chords(r_mm: float, n: int, rng: np.random.Generator) -> np.ndarray:
    th = np.linspace(0.0, 2 * math.pi, n + 1) + rng.uniform(-0.2, 0.2, n + 1) * 2 * math.pi / n
    th[0], th[-1] = 0.0, 2 * math.pi
    return np.column_stack([r_mm * np.cos(th), r_mm * np.sin(th)])


def _point_to_polyline_mm(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Exact distance of each point (N, 2) to the polyline with vertices v (M, 2)."""
    best = np.full(len(q), np.inf)
    for a, b in zip(v[:-1], v[1:], strict=True):
        ab = b - a
        t = np.clip(((q - a) @ ab) / float(ab @ ab), 0.0, 1.0)
        best = np.minimum(best, np.hypot(*(q - (a + t[:, None] * ab)).T))
    return best


def test_fitted_chain_is_within_its_share_of_the_polyline_both_ways():
    """Independent of the fit's own certificate: the fitted curve densely sampled against
    the chords exactly (point to segment), and the chords densely sampled projected onto the
    curve (Newton, certified); both maxima within the reported deviation <= delta."""
    rng = np.random.default_rng(7)
    v = _circle_chords(20.0, 120, rng)
    program = read_gcode(_chords_gcode(v))
    delta = 0.004
    joined = join_program(program, 0.04, path_tolerance_mm=delta)
    (fit,) = joined.fits
    assert (fit.first_segment, fit.stop_segment) == (0, 120) and not fit.exact
    assert fit.deviation_mm <= delta
    curve = joined.program.segments[0].curve
    u0, u1 = curve.domain
    q = np.asarray(curve(np.linspace(u0, u1, 200_001)))
    curve_to_chords = _point_to_polyline_mm(q, v).max()
    d = np.diff(v, axis=0)
    lengths = np.hypot(*d.T)
    pts = np.vstack([a + np.linspace(0.0, 1.0, max(2, int(ell / 1e-3)))[:, None] * (b - a)
                     for a, b, ell in zip(v[:-1], v[1:], lengths, strict=True)])
    chords_to_curve = np.abs(curve.project(pts).distance).max()
    # point sampling of 1e-3 mm along the chords: the maxima are within 1e-3 / 2 of the true
    assert max(curve_to_chords, chords_to_curve) <= fit.deviation_mm + 1e-9
    assert max(curve_to_chords, chords_to_curve) >= 0.3 * fit.deviation_mm  # not vacuous
    # the ends are where the program starts and ends (rapids and plunges attach there)
    assert np.allclose(curve(u0), v[0], atol=1e-9) and np.allclose(curve(u1), v[-1], atol=1e-9)
    # curvature-continuous: |kappa| jumps less than 2 % across interior knots
    knots = np.unique(curve.knots)[1:-1]
    eps = 1e-7
    k_lo, k_hi = curve.curvature(knots - eps), curve.curvature(knots + eps)
    assert np.abs(k_hi - k_lo).max() <= 0.02 * np.abs(k_lo).max()


def test_runs_split_at_retracts_and_a_turn_sharper_than_the_corner_angle_is_a_stop():
    # a square (90 deg corners) of 5 chords a side, with a 20 deg kink on its first side
    side = np.linspace(0.0, 20.0, 6)
    sq = np.vstack([np.column_stack([side, 0 * side]),
                    np.column_stack([20 + 0 * side, side])[1:],
                    np.column_stack([side[::-1], 20 + 0 * side])[1:],
                    np.column_stack([0 * side, side[::-1]])[1:]])
    sq[2, 1] = 4.0 * math.tan(math.radians(10.0))  # vertex 2 raised: turns 10, 20, 10 deg
    program = read_gcode(_chords_gcode(sq, retract_after=15))
    assert cutting_runs(program) == [(0, 15), (15, 20)]
    joined = join_program(program, 0.04, path_tolerance_mm=0.01)
    assert [(f.first_segment, f.stop_segment) for f in joined.fits] == [(0, 15), (15, 20)]
    np.testing.assert_allclose(joined.fits[0].corners_mm,
                               [float(sum(np.hypot(*np.diff(sq[:k + 1], axis=0).T)))
                                for k in (5, 10)], atol=1e-9)
    assert joined.fits[1].corners_mm == ()
    # the planner stops at them: they are C0 knots of the planned curve
    from optimizer.geometry.corners import corner_arc_lengths

    assert corner_arc_lengths(joined.program.segments[0].curve).size == 2
    assert len(joined.program.rapids) == len(program.rapids)
    # a smaller corner angle makes the 20 deg kink a corner too, then the 10 deg ones
    for corner_deg, n in ((15.0, 3), (5.0, 5)):
        tight = join_program(program, 0.04, path_tolerance_mm=0.01, corner_deg=corner_deg)
        assert len(tight.fits[0].corners_mm) == n
    with pytest.raises(ToolpathError, match="path tolerance"):
        join_program(program, 0.04, path_tolerance_mm=0.05)


def test_distance_to_the_program_as_written_is_exact_on_chords_and_arcs():
    program = read_gcode("G21 G90 G17\nG0 X0 Y0\nG1 X10 Y0 F600\nG3 X10 Y10 I0 J5\nM2\n")
    segs = list(program.segments)
    pts = np.array([[5.0, 0.3], [15.0, 5.0], [10.0, 11.0]])
    u = np.array([5.0, 10 + 5 * math.pi / 2, 10 + 5 * math.pi])
    d = programmed_distance_mm(pts, u, segs, np.full(3, 1.0))
    np.testing.assert_allclose(d, [0.3, 0.0, 1.0], atol=1e-9)


@pytest.fixture(scope="module")
def joined_rounded_rectangle(tmp_path_factory):
    """A rounded rectangle of lines and tangent G3 arcs between a plunge and a retract, as a
    file, and its joined plan at 0.1 mm (planned once for the export tests)."""
    from optimizer.planning.pipeline import optimize_program
    from optimizer.toolpath.formats import load_toolpath

    src = tmp_path_factory.mktemp("rr") / "rr.ngc"
    src.write_text("G21 G90 G17\nG0 Z5\nG0 X-12 Y-10\nG1 Z-1 F300\nF3000\nG1 X12 Y-10\n"
                   "G3 X20 Y-2 I0 J8\nG1 X20 Y2\nG3 X12 Y10 I-8 J0\nG1 X-12 Y10\nG0 Z5\nM2\n")
    program = load_toolpath(src)
    return program, optimize_program(program, 0.1, join=True)


def test_export_of_a_joined_result_rereads_as_the_planned_path_and_feed(
        tmp_path, joined_rounded_rectangle):
    """G93 and G94 exports read back by the project's reader: every piece end within 1 um
    (plus the 5-decimal rounding) of the planned path, every piece's feed the plan's mean
    feed over it; the rapids and plunges of the source kept, Z included."""
    from optimizer.export import export_gcode
    from optimizer.toolpath.formats import load_toolpath

    program, result = joined_rounded_rectangle
    assert result.status.value == "ok" and len(result.segments) == 1
    seg = result.segments[0]
    assert seg.path is not None and seg.path.source_segments == (0, 5)
    assert seg.path_deviation_mm + seg.dynamic_error_mm + seg.margin_mm <= 0.1
    curve, prof = seg.path.curve, seg.profile.timed
    for inverse in (True, False):
        out = tmp_path / f"out{int(inverse)}.ngc"
        out.write_text(export_gcode(result, program, inverse_time=inverse))
        back = load_toolpath(out)
        assert [(r.kind, r.end) for r in back.rapids] == [(r.kind, r.end)
                                                         for r in program.rapids]
        ends = np.array([s.end_mm[:2] for s in back.segments])
        assert np.abs(curve.project(ends).distance).max() <= 1e-3 + 1e-5
        # the plan's time at each piece end, by projection onto the planned path
        s_end = curve.arc_length.s_of_u(curve.project(ends).u)
        s0 = np.r_[0.0, s_end[:-1]]
        keep = np.r_[True, np.diff(prof.s_mm) > 0]
        t = np.interp(np.r_[0.0, s_end], prof.s_mm[keep], prof.t_s[keep])
        t[-1] = prof.duration_s
        feeds = np.array([s.feed_mm_min for s in back.segments])
        if inverse:  # the reader's feed is chord / the move's time: the time is the plan's
            chord = np.array([s.curve.length for s in back.segments])
            # (piece ends rounded to 1e-5 mm move the projected arc length: 2e-6 s at the
            # slowest pieces)
            np.testing.assert_allclose(chord / feeds * 60.0, np.diff(t), rtol=2e-6, atol=2e-6)
        else:  # F: the plan's mean feed over the piece, 3 decimals
            np.testing.assert_allclose(feeds, (s_end - s0) / np.diff(t) * 60.0, rtol=2e-4,
                                       atol=1e-3)


def test_spindle_and_tool_words_stay_in_place_or_a_joined_run_is_refused(tmp_path):
    from optimizer.export import export_gcode
    from optimizer.planning.pipeline import optimize_program

    text = ("G21 G90 G17\nT2 M6\nG0 Z5\nG0 X0 Y0\nS12000 M3\nG1 Z-1 F300\nG1 X10 Y0 F3000\n"
            "G1 X20 Y1\nG1 X30 Y3\nG0 Z5\nM5\nM2\n")
    program = read_gcode(text)
    assert [(w.text, w.before_segment) for w in program.words] == [
        ("T2 M6", 0), ("S12000 M3", 0), ("M5", 3)]
    result = optimize_program(program, 0.1, join=True)
    lines = [ln for ln in export_gcode(result, program).splitlines() if not ln.startswith("(")]
    moves = [ln.split(" (")[0] for ln in lines]
    assert moves[1:6] == ["T2 M6", "G0 Z5.00000", "G0 X0.00000 Y0.00000", "S12000 M3",
                          "G1 Z-1.00000 F300.000"]
    assert moves[-3:] == ["G0 Z5.00000", "M5", "M2"]
    mid_run = text.replace("G1 X20 Y1\n", "G1 X20 Y1\nS8000\n")
    with pytest.raises(ToolpathError, match="S8000 between two blocks of a cutting run"):
        join_program(read_gcode(mid_run), 0.05)


def _dense_distance_mm(a: np.ndarray, b: np.ndarray) -> float:
    """Largest distance of the points ``a`` (N, 2) to the polyline through ``b`` (M, 2):
    the segments next to each point's two nearest vertices (b dense: those hold the
    nearest point)."""
    from scipy.spatial import cKDTree

    _, idx = cKDTree(b).query(a, k=2)
    best = np.full(len(a), np.inf)
    for col in range(2):
        for shift in (-1, 0):
            i = np.clip(idx[:, col] + shift, 0, len(b) - 2)
            p, q = b[i], b[i + 1]
            pq = q - p
            t = np.clip(np.einsum("ij,ij->i", a - p, pq)
                        / np.maximum(np.einsum("ij,ij->i", pq, pq), 1e-30), 0.0, 1.0)
            best = np.minimum(best, np.hypot(*(a - (p + t[:, None] * pq)).T))
    return float(best.max())


def test_g52_export_of_a_joined_result_rereads_as_the_planned_path_and_feed(
        tmp_path, joined_rounded_rectangle):
    """G5.2 NURBS blocks read back by the project's reader: the blocks together are the
    planned path within 1 um both ways (dense samples of each against the other, point to
    polyline), each block's F the plan's mean feed over it (3 decimals), the rapids and
    plunges of the source kept; G93 with G5.2 is refused."""
    from optimizer.export import export_gcode
    from optimizer.toolpath.formats import load_toolpath

    program, result = joined_rounded_rectangle
    assert result.status.value == "ok" and len(result.segments) == 1
    seg = result.segments[0]
    curve, prof = seg.path.curve, seg.profile.timed
    out = tmp_path / "out.ngc"
    text = export_gcode(result, program, motion_mode="g5.2")
    out.write_text(text)
    assert "G64 P0.001" in text and "G5.2" in text
    back = load_toolpath(out)
    assert all(s.kind == "nurbs" for s in back.segments)
    assert len(back.segments) > curve.n_control_points // 3  # cut at knots (and feed changes)
    assert [(r.kind, r.end) for r in back.rapids] == [(r.kind, r.end) for r in program.rapids]
    # dense samples (about 2 um apart) of the planned path and of the blocks read back
    s = np.linspace(0.0, curve.length, int(curve.length / 0.002) + 1)
    planned = np.asarray(curve(curve.arc_length.u_of_s(s)))[:, :2]
    blocks = []
    for b in back.segments:
        c = b.curve
        sb = np.linspace(0.0, c.length, max(2, int(c.length / 0.002) + 1))
        blocks.append(np.asarray(c(c.arc_length.u_of_s(sb)))[:, :2])
    reread = np.vstack(blocks)
    assert _dense_distance_mm(planned, reread) <= 1e-3
    assert _dense_distance_mm(reread, planned) <= 1e-3
    # the plan's mean feed over each block: its length over the plan's time for it
    lengths = np.array([b.curve.length for b in back.segments])
    s_end = np.cumsum(lengths)
    assert s_end[-1] == pytest.approx(curve.length, abs=1e-4)
    keep = np.r_[True, np.diff(prof.s_mm) > 0]
    t = np.interp(np.r_[0.0, s_end], prof.s_mm[keep], prof.t_s[keep])
    t[-1] = prof.duration_s
    feeds = np.array([b.feed_mm_min for b in back.segments])
    np.testing.assert_allclose(feeds, lengths / np.diff(t) * 60.0, rtol=1e-4, atol=2e-3)
    # feed changes inside a piece are split: no block's feed varies by much more than 10 %
    v = np.r_[0.0, np.diff(prof.s_mm)] / prof.sample_period_s
    s0 = np.r_[0.0, s_end[:-1]]
    spread = [np.ptp(v[(prof.s_mm >= a) & (prof.s_mm <= b)]) / f * 60.0
              for a, b, f in zip(s0, s_end, feeds, strict=True) if b - a > 0.6]
    assert max(spread) < 0.3
    with pytest.raises(ValueError, match="G93"):
        export_gcode(result, program, motion_mode="g5.2", inverse_time=True)


def test_the_fits_and_the_alternative_plans_count_against_the_time_limit():
    """A 200-chord ellipse at 0.05 mm, planned without a limit (three fits tried), then with
    half of that time: the whole call (fits, first plan, alternatives) stays within the limit
    plus a planner's overrun, and what was not tried says so. (Every plan used to get the
    whole budget: about three times the limit.)"""
    import time

    from optimizer.planning.pipeline import load_default_model, optimize_program

    th = np.linspace(0.0, 2 * math.pi, 201)
    program = read_gcode(_chords_gcode(np.column_stack([60 * np.cos(th), 40 * np.sin(th)])),
                         "ellipse.ngc")
    model = load_default_model()
    t0 = time.perf_counter()
    free = optimize_program(program, 0.05, model=model, join=True)
    full_s = time.perf_counter() - t0
    assert len(free.segments[0].stages["paths_tried"]) >= 3
    limit = 0.5 * full_s
    t0 = time.perf_counter()
    limited = optimize_program(program, 0.05, model=model, join=True, time_limit_s=limit)
    took = time.perf_counter() - t0
    assert took <= limit * 1.15 + 0.3, (took, limit)
    assert limited.segments[0].solve_time_s <= took
    tried = limited.segments[0].stages.get("paths_tried", [])
    assert any(t["status"] == "skipped: time limit" for t in tried) or limited.status.value \
        == "time_limit", tried


def test_with_the_nlp_the_fits_are_compared_by_the_heuristic_and_one_is_planned(monkeypatch):
    """A 3 mm line and a tangent quarter arc of radius 2 mm at 0.05 mm, joined, planner
    "nlp": every fit is planned by the heuristic; the OCP plans the fits in the order of
    those cycle times, from the shortest, until its answer on one is shorter (where it
    fails, the next fit), and the answer is the shortest of its answers."""
    from optimizer.planning import ocp
    from optimizer.planning.pipeline import load_default_model, optimize_program

    runs: list[float] = []
    real = ocp.plan_ocp

    def counted(curve, *args, **kwargs):
        runs.append(float(curve.length))
        return real(curve, *args, **kwargs)

    monkeypatch.setattr(ocp, "plan_ocp", counted)
    program = read_gcode("G21 G90 G17\nG0 X0 Y0\nG1 Z-1 F300\nF3000\nG1 X3 Y0\n"
                         "G3 X5 Y2 I0 J2\nM2\n", "line_arc.ngc")
    res = optimize_program(program, 0.05, model=load_default_model(), join=True,
                           planner="nlp").segments[0]
    tried = res.stages["paths_tried"]
    ok = sorted((t for t in tried if t["status"] == "ok"), key=lambda t: t["cycle_time_s"])
    assert len(tried) >= 2 and ok
    by_nlp = [t for t in ok if "nlp_cycle_time_s" in t]
    assert by_nlp and by_nlp == ok[:len(by_nlp)]  # from the heuristic's shortest on
    for t in by_nlp[:-1]:  # planned again only where the NLP did not shorten the fit
        assert t["nlp_cycle_time_s"] == t["cycle_time_s"]
    assert len(set(runs)) == len(by_nlp) and len(runs) <= 2 * len(by_nlp)  # (the rescue)
    assert res.cycle_time_s == min(t["nlp_cycle_time_s"] for t in by_nlp)
    assert res.cycle_time_s <= ok[0]["cycle_time_s"] + 1e-12
    kept = next(t for t in by_nlp if t["nlp_cycle_time_s"] == res.cycle_time_s)
    assert res.path is not None and res.path.path_tolerance_mm == kept["path_tolerance_mm"]
    assert res.status.value == "ok" and res.stages["planner"]["planner"] in ("nlp", "heuristic")


def test_a_result_keeps_its_profile_and_says_why_the_nlp_did_not_plan_it():
    """What a run answers when its time went to comparing its fits: the heuristic's plan,
    every piece's planner report (and their aggregate) saying why."""
    from optimizer.planning.pipeline import _with_planner_reason, load_default_model
    from optimizer.planning.reports import PlannerCode

    program = read_gcode("G21 G90 G17\nG0 X0 Y0\nG1 Z-1 F300\nG1 X10 Y0 F3000\n"
                         "G1 X10 Y10\nM2\n", "corner.ngc")
    from optimizer.planning.pipeline import optimize_program

    res = optimize_program(program, 0.05, model=load_default_model(), join=True,
                           planner="heuristic").segments[0]
    why = "the NLP time_limit: the run's time went to comparing its fits"
    out = _with_planner_reason(res, PlannerCode.NLP_FAILED, why)
    assert out.profile is res.profile and out.cycle_time_s == res.cycle_time_s
    pieces = out.stages.get("pieces")
    reports = [p["planner"] for p in pieces] if pieces else [out.stages["planner"]]
    assert reports and all(r["planner"] == "heuristic" and r["reason"] == why
                           for r in reports)
    if pieces:
        assert out.stages["planner"]["reason"] == why
    assert res.stages["planner"].get("reason") != why  # the original is unchanged
