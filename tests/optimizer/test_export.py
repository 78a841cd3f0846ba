"""Exports: setpoints CSV, feed table CSV and G-code re-read by optimizer.toolpath.formats."""

from __future__ import annotations

import numpy as np
import pytest

from optimizer.export import (
    export_csv,
    export_gcode,
    write_feed_table_csv,
    write_gcode,
    write_setpoints_csv,
)
from optimizer.geometry.examples import circle, random_nurbs
from optimizer.planning.baseline import kinematic_baseline
from optimizer.planning.profile import axis_setpoints, profile_from_feed_table
from optimizer.toolpath.formats import load_toolpath


@pytest.fixture(scope="module")
def case():
    c = random_nurbs(8, seed=5, area_mm=(100.0, 400.0))
    return c, kinematic_baseline(c).profile


def test_setpoints_csv_is_the_profile(case, tmp_path):
    c, prof = case
    write_setpoints_csv(tmp_path / "sp.csv", c, prof)
    data = np.loadtxt(tmp_path / "sp.csv", delimiter=",", skiprows=1)
    sp = axis_setpoints(c, prof)
    np.testing.assert_allclose(data[:, 0], sp.t_s, atol=1e-9)
    np.testing.assert_allclose(data[:, 1:], sp.position_mm, atol=1e-8)


def test_feed_table_times_back(case, tmp_path):
    c, prof = case
    write_feed_table_csv(tmp_path / "ft.csv", prof)
    data = np.loadtxt(tmp_path / "ft.csv", delimiter=",", skiprows=1)
    back = profile_from_feed_table(data[:, 0], data[:, 1])
    assert back.duration_s == pytest.approx(prof.duration_s, abs=2 * prof.sample_period_s)


def _max_dist_to_polyline(points: np.ndarray, poly: np.ndarray) -> float:
    a, b = poly[:-1], poly[1:]
    ab = b - a
    worst = 0.0
    for p in points:
        t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.einsum("ij,ij->i", ab, ab), 0, 1)
        worst = max(worst, float(np.min(np.linalg.norm(a + t[:, None] * ab - p, axis=1))))
    return worst


def test_gcode_reread_gives_the_same_path(case, tmp_path):
    """Chord tolerance 1 um + 5-decimal rounding: re-read path within 1.5 um of the curve."""
    c, prof = case
    write_gcode(tmp_path / "out.ngc", c, prof, chord_tolerance_mm=1e-3)
    program = load_toolpath(tmp_path / "out.ngc")
    assert all(seg.kind == "line" for seg in program.segments)
    poly = np.vstack([program.segments[0].start_mm[:2]]
                     + [seg.end_mm[:2] for seg in program.segments])
    # polyline vertices lie on the curve, the curve lies near the polyline
    vert = c.project(poly).distance if hasattr(c, "projector") else None
    dense = c(c.arc_length.u_of_s(np.linspace(0, c.length, 3000)))
    assert _max_dist_to_polyline(dense, poly) <= 1.5e-3
    if vert is not None:
        assert np.abs(vert).max() <= 1e-5
    feeds = np.array([seg.feed_mm_min for seg in program.segments])
    assert np.all(feeds > 0)
    # F words carry the profile's timing: sum of piece times = cycle time
    lengths = np.array([seg.curve.length for seg in program.segments])
    assert np.sum(lengths / (feeds / 60.0)) == pytest.approx(prof.duration_s, rel=0.02)


def test_result_exports(tmp_path):
    from optimizer.planning.contour import PredictedErrors
    from optimizer.planning.limits import MachineLimits
    from optimizer.planning.result import (
        BaselineTimes,
        ProgramResult,
        ResultProfile,
        ResultStatus,
        SegmentResult,
    )

    c = circle(20.0)
    prof = profile_from_feed_table(np.array([0.0, 10.0, c.length]), np.array([0, 200.0, 0]))
    z = np.zeros(prof.n_samples)
    seg = SegmentResult(0, ResultStatus.OK, prof.duration_s, 0.1, 0.05, 0.0,
                        BaselineTimes(0.1), PredictedErrors(z, z, z),
                        ResultProfile.from_profile(c, prof), MachineLimits())
    res = ProgramResult((seg,), 0.05)
    csv = export_csv(res).splitlines()
    assert csv[0] == "segment,t_s,time_s,x_mm,y_mm,feed_mm_s,predicted_contour_mm"
    assert len(csv) == 1 + res.segments[0].profile.s_mm.size
    g = tmp_path / "r.ngc"
    g.write_text(export_gcode(res))
    program = load_toolpath(g)
    c = circle(20.0)
    poly = np.vstack([program.segments[0].start_mm[:2]]
                     + [seg.end_mm[:2] for seg in program.segments])
    r = np.linalg.norm(poly, axis=1)
    assert np.abs(r - 20.0).max() <= 1e-5 + 1e-9
    assert c.length > 0


#: Two cuts with a retract, a rapid and a plunge between them (as the LinuxCNC samples).
TWO_CUTS = """G21 G90 G17
G0 Z10
G0 X10 Y10
Z1
G1 Z-1 F100
G1 X40 Y10 F1200
G1 X40 Y30
G1 Z1 F300
G0 Z10
G0 X60 Y30
G1 Z-2 F150
G2 X80 Y30 I10 J0 F900
G0 Z15
M5
M2
"""


def _fake_result(program, status="ok", message=""):
    """A result of ``program``: a triangular feed table per segment (no optimization)."""
    from optimizer.planning.contour import PredictedErrors
    from optimizer.planning.limits import MachineLimits
    from optimizer.planning.result import (
        BaselineTimes,
        ProgramResult,
        ResultProfile,
        ResultStatus,
        SegmentResult,
    )

    segments = []
    for i, seg in enumerate(program.segments):
        L = seg.curve.length
        prof = profile_from_feed_table(np.array([0.0, L / 2, L]), np.array([0.0, 50.0, 0.0]))
        z = np.zeros(prof.n_samples)
        st = ResultStatus(status) if i == len(program.segments) - 1 else ResultStatus.OK
        segments.append(SegmentResult(i, st, prof.duration_s, 0.1, 0.05, 0.0,
                                      BaselineTimes(0.1), PredictedErrors(z, z, z),
                                      ResultProfile.from_profile(seg.curve, prof),
                                      MachineLimits(), message=message if st != "ok" else ""))
    return ProgramResult(tuple(segments), 0.05, program.source)


def test_gcode_of_a_program_keeps_its_retracts_plunges_and_rapids(tmp_path):
    """The export of a whole result once dropped every Z move: each cut followed the last
    at cutting depth. Re-read, it has the source's non-cutting moves, in order, with their
    own feeds, and cuts along the same curves."""
    src = tmp_path / "two.ngc"
    src.write_text(TWO_CUTS)
    program = load_toolpath(src)
    assert program.n_segments == 3 and len(program.rapids) == 9
    text = export_gcode(_fake_result(program), program)
    out = tmp_path / "out.ngc"
    out.write_text(text)
    back = load_toolpath(out)
    assert [(r.kind, r.end, r.feed_mm_min) for r in back.rapids] == [
        (r.kind, r.end, r.feed_mm_min) for r in program.rapids]
    # each move before the same cut: the first G1 piece of the source's cutting segment
    first = [_first_piece(back, program, i) for i in range(program.n_segments + 1)]
    assert [r.before_segment for r in back.rapids] == [
        first[r.before_segment] for r in program.rapids]
    lines = text.splitlines()
    assert "G0 Z10.00000" in lines and "G1 Z-1.00000 F100.000" in lines
    assert "G1 Z1.00000 F300.000" in lines and lines[-3:] == ["G0 Z15.00000", "M5", "M2"]
    assert lines.index("G1 Z-2.00000 F150.000") < next(
        k for k, line in enumerate(lines) if line.startswith("(segment 2"))
    header = " ".join(line for line in lines if line.startswith("("))
    assert "M, S and T words" in header and "WARNING" not in header
    # pieces lie on the curves: the arc's end, radius 10 about (70, 30)
    arc = [s for s in back.segments if s.start_mm[0] >= 60.0 - 1e-9]
    ends = np.array([s.end_mm for s in arc])
    np.testing.assert_allclose(np.hypot(ends[:, 0] - 70.0, ends[:, 1] - 30.0), 10.0,
                               atol=1e-5)


def _first_piece(back, program, i):
    """Index in ``back`` of the first piece of ``program``'s segment ``i``."""
    if i == program.n_segments:
        return back.n_segments
    start = np.array(program.segments[i].start_mm)
    return next(k for k, s in enumerate(back.segments)
                if np.allclose(s.start_mm, start, atol=1e-5))


def test_the_first_cut_starts_from_a_known_place(tmp_path):
    """A G0 X0 Y0 the reader took for its start position is not lost: before the first
    cut, at the highest Z before it."""
    src = tmp_path / "origin.ngc"
    src.write_text("G21\nG0 X0 Y0 Z5\nG1 Z-1 F100\nG1 X20 Y0 F600\nG0 Z5\nM2\n")
    program = load_toolpath(src)
    lines = export_gcode(_fake_result(program), program).splitlines()
    moves = [line.split(" (")[0] for line in lines if line[:1] == "G" and "G21" not in line]
    assert moves[:3] == ["G0 Z5.00000", "G0 X0.00000 Y0.00000", "G1 Z-1.00000 F100.000"]


def test_exports_of_a_result_that_is_not_ok_carry_a_warning(tmp_path):
    from optimizer.export import not_ok_reason

    src = tmp_path / "two.ngc"
    src.write_text(TWO_CUTS)
    program = load_toolpath(src)
    assert not_ok_reason(_fake_result(program)) is None
    bad = _fake_result(program, "solver_failed", "exceeds a limit 1.1x (a fine feature?)")
    reason = not_ok_reason(bad)
    assert reason == "solver_failed: segment 2: exceeds a limit 1.1x (a fine feature?)"
    gcode = export_gcode(bad, program)
    assert gcode.startswith("(WARNING: THIS RESULT IS NOT OK, DO NOT RUN IT UNCHECKED: status "
                            "solver_failed: segment 2: exceeds a limit 1.1x [a fine feature?])")
    out = tmp_path / "bad.ngc"
    out.write_text(gcode)
    assert load_toolpath(out).n_segments > 3  # still a program the reader takes
    csv = export_csv(bad).splitlines()
    assert csv[0].startswith("# WARNING")
    assert csv[2] == "segment,t_s,time_s,x_mm,y_mm,feed_mm_s,predicted_contour_mm"
    with pytest.raises(ValueError, match="the result has 3 segments, the toolpath 1"):
        export_gcode(bad, load_toolpath(_one_line(tmp_path)))


def _one_line(tmp_path):
    path = tmp_path / "one.ngc"
    path.write_text("G21\nG0 X0 Y0\nG1 X10 Y0 F600\nM2\n")
    return path


def test_g52_blocks_of_arcs_and_lines_block_by_block_are_the_program(tmp_path):
    """Planned block by block (no join), a G2 arc (rational quadratic) and lines written as
    G5.2 blocks read back on the program's own curves: every block's control points on
    its block (dense samples within 1 um of the arc's circle and of the lines), the arc's
    blocks rational (weights other than 1)."""
    from optimizer.planning.pipeline import optimize_program

    src = tmp_path / "arc.ngc"
    src.write_text("G21 G90 G17\nG0 Z5\nG0 X0 Y0\nG1 Z-1 F300\nG1 X10 Y0 F3000\n"
                   "G2 X30 Y0 I10 J0\nG1 X40 Y0\nG0 Z5\nM2\n")
    program = load_toolpath(src)
    result = optimize_program(program, 0.1)
    assert len(result.segments) == 3
    out = tmp_path / "out.ngc"
    text = export_gcode(result, program, motion_mode="g5.2")
    out.write_text(text)
    back = load_toolpath(out)
    assert all(s.kind == "nurbs" for s in back.segments)
    weights = [w for line in text.splitlines() if line.startswith(("G5.2", "X"))
               for w in [float(line.split(" P")[1].split()[0])]]
    assert any(abs(w - 1.0) > 1e-3 for w in weights)
    for seg in back.segments:
        c = seg.curve
        p = np.asarray(c(np.linspace(*c.domain, 200)))[:, :2]
        on_line = np.abs(p[:, 1])
        on_arc = np.abs(np.hypot(p[:, 0] - 20.0, p[:, 1]) - 10.0)
        assert np.minimum(on_line, on_arc).max() <= 1e-3
        assert p[:, 1].min() >= -1e-3  # G2 from X10 to X30 about X20: the upper half
    assert back.segments[-1].end_mm[0] == pytest.approx(40.0, abs=1e-5)
