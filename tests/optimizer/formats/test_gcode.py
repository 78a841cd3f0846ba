"""The LinuxCNC G-code reader on small programs: dialect features and clear errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from optimizer.errors import ToolpathError
from optimizer.toolpath.formats import parse_toolpath
from optimizer.toolpath.formats.gcode import read_gcode


def gcode(text: str, name: str = "t.ngc"):
    return read_gcode(text, name)


def error_of(text: str, name: str = "t.ngc") -> ToolpathError:
    with pytest.raises(ToolpathError) as info:
        read_gcode(text, name)
    return info.value


# ---------------------------------------------------------------- lines, units, modes


def test_g1_lines_feed_and_modal_motion():
    p = gcode("G21 G90\nG0 X0 Y0\nF600\nG1 X10\nY5 F1200\nG0 X0 Y0\n")
    assert [s.kind for s in p.segments] == ["line", "line"]
    assert [s.source_line for s in p.segments] == [4, 5]
    assert [s.feed_mm_min for s in p.segments] == [600.0, 1200.0]
    np.testing.assert_allclose(p.segments[0].end_mm, (10, 0), atol=1e-15)
    np.testing.assert_allclose(p.segments[1].end_mm, (10, 5), atol=1e-15)
    assert p.segments[1].curve.length == pytest.approx(5.0, rel=1e-12)
    assert p.rapids[-1].before_segment == 2  # the G0 after the last cut


def test_inches_are_converted_to_mm_feed_included():
    p = gcode("G20\nG0 X1 Y1\nG1 X2 F10\n")
    seg = p.segments[0]
    np.testing.assert_allclose(seg.start_mm, (25.4, 25.4), rtol=1e-15)
    np.testing.assert_allclose(seg.end_mm, (50.8, 25.4), rtol=1e-15)
    assert seg.feed_mm_min == pytest.approx(254.0, rel=1e-15)


def test_feed_given_before_a_unit_switch_keeps_its_physical_value():
    # F is executed before G20 on the same line and LinuxCNC converts the
    # feed in effect when units change
    p = gcode("G21\nG0 X0 Y0\nG20 F100 G1 X1\n")
    assert p.segments[0].feed_mm_min == pytest.approx(100.0, rel=1e-15)


def test_incremental_distance_mode():
    p = gcode("G90 G0 X1 Y1\nG91 G1 X2 Y0 F100\nX0 Y3\nG90 G1 X0 Y0\n")
    ends = [s.end_mm for s in p.segments]
    np.testing.assert_allclose(ends, [(3, 1), (3, 4), (0, 0)], atol=1e-15)


def test_z_only_feed_moves_are_plunges_not_segments():
    p = gcode("G0 X5 Y5 Z10\nG1 Z-1 F50\nG1 X6 F100\nG1 Z5\n")
    assert p.n_segments == 1
    kinds = [(r.kind, r.before_segment, r.feed_mm_min) for r in p.rapids]
    assert kinds == [("rapid", 0, None), ("plunge", 0, 50.0), ("plunge", 1, 100.0)]
    assert p.rapids[1].end == (5.0, 5.0, -1.0)


def test_comments_line_numbers_and_skipped_codes():
    text = """%
(header comment) G0 X0 Y0 ; trailing comment
N10 G17 G21 G40 G49 G54 G64 P0.01 Q0.01 G80 G90 G94 G97 G98
N20 M6 T1 (tool) M3 S12000 G43 H1
N30 G1 x 1 0 y0 f100 (spaces inside numbers are ignored, as in LinuxCNC)
N40 G4 P0.5
N50 M5 M9
M2
G1 X99 (after M2 nothing runs)
%
"""
    p = gcode(text)
    assert p.n_segments == 1
    np.testing.assert_allclose(p.segments[0].end_mm, (10, 0), atol=1e-15)


def test_parameters_and_expressions():
    text = """#1 = 10
#<side> = [#1 * 2]
#3 = [ATAN[1]/[1] + SQRT[16] - ABS[-2] + 7 MOD 4 + 2 ** 3]
G0 X0 Y0
F[#1 * 30]
G1 X#<side> Y[#3 - 53]
G1 X[COS[60] * 4] Y[SIN[30] * 4]
G1 X[FIX[2.7] + FUP[0.2] + ROUND[0.5]] Y[1 GT 0 AND 2 LE 2]
"""
    p = gcode(text)
    assert p.segments[0].feed_mm_min == 300.0
    np.testing.assert_allclose(p.segments[0].end_mm, (20.0, 45 + 4 - 2 + 3 + 8 - 53), atol=1e-12)
    np.testing.assert_allclose(p.segments[1].end_mm, (2.0, 2.0), atol=1e-12)
    np.testing.assert_allclose(p.segments[2].end_mm, (4.0, 1.0), atol=1e-12)


def test_assignments_take_effect_after_the_line():
    # LinuxCNC: parameter values used on a line are those from before it
    p = gcode("#1=1\nG0 X0 Y0\n#1=5 G1 X#1 F100\nG1 Y#1\n")
    np.testing.assert_allclose(p.segments[0].end_mm, (1, 0))
    np.testing.assert_allclose(p.segments[1].end_mm, (1, 5))


def test_unset_numbered_parameter_reads_zero_named_one_is_an_error():
    p = gcode("G0 X1 Y1\nG1 X#7 F100\n")
    np.testing.assert_allclose(p.segments[0].end_mm, (0, 1))
    err = error_of("G0 X1 Y1\nG1 X#<nope> F100\n")
    assert err.line == 2 and "#<nope>" in str(err)


# ---------------------------------------------------------------- arcs


def test_g2_g3_ij_arcs_are_exact_circles():
    p = gcode("G0 X10 Y0\nF100\nG3 X0 Y10 I-10 J0\nG2 X-10 Y0 I-10 J0\n")
    a, b = p.segments
    assert a.kind == b.kind == "arc"
    assert a.curve.length == pytest.approx(10 * math.pi / 2, rel=1e-9)
    u = np.linspace(*a.curve.domain, 50)
    np.testing.assert_allclose(np.hypot(*a.curve(u).T), 10.0, rtol=1e-12)
    np.testing.assert_allclose(a.curve.curvature(u), 0.1, rtol=1e-9)   # CCW: +1/R
    ub = np.linspace(*b.curve.domain, 50)
    np.testing.assert_allclose(np.hypot(*(b.curve(ub) - [-10, 10]).T), 10.0, rtol=1e-12)
    np.testing.assert_allclose(b.curve.curvature(ub), -0.1, rtol=1e-9)  # CW: -1/R


def test_full_circle_and_absolute_centers():
    p = gcode("G0 X5 Y0\nF100\nG2 I-5 J0\nG90.1 G3 X5 Y0 I0 J0\n")
    assert p.n_segments == 2
    for seg in p.segments:
        assert seg.curve.length == pytest.approx(10 * math.pi, rel=1e-9)
        np.testing.assert_allclose(seg.end_mm, (5, 0), atol=1e-12)


def test_r_format_arcs_short_and_long_way():
    p = gcode("G0 X0 Y0\nF100\nG2 X10 Y0 R5\nG3 X20 Y0 R-5.0000001\n")
    short, long_ = p.segments
    assert short.curve.length == pytest.approx(5 * math.pi, rel=1e-6)
    # G2 from (0,0) to (10,0) with R5: a half circle above the chord (clockwise)
    assert short.curve(np.mean(short.curve.domain))[1] == pytest.approx(5.0, rel=1e-6)
    r = 5.0000001
    assert long_.curve.length == pytest.approx(r * (2 * math.pi - 2 * math.asin(5 / r)),
                                               rel=1e-9)


def test_r_format_long_arc_is_more_than_half():
    p = gcode("G0 X0 Y0\nF100\nG2 X6 Y0 R-5\n")
    sweep = p.segments[0].curve.length / 5.0
    assert sweep == pytest.approx(2 * math.pi - 2 * math.asin(0.6), rel=1e-9)


def test_arc_turns_p():
    p = gcode("G0 X5 Y0\nF100\nG3 X-5 Y0 I-5 J0 P2\n")
    assert p.segments[0].curve.length == pytest.approx(3 * 5 * math.pi, rel=1e-9)


def test_arc_end_radius_mismatch_beyond_linuxcnc_tolerance_is_an_error():
    err = error_of("G0 X0 Y0\nF100\nG2 X10 Y1 I5 J0\n")
    assert err.line == 3 and "radius to end of arc differs" in err.message
    # within LinuxCNC's tolerance: the arc is cut and ends exactly on the end point
    p = gcode("G0 X0 Y0\nF100\nG2 X10 Y0.00001 I5 J0\n")
    np.testing.assert_allclose(p.segments[0].end_mm, (10, 0.00001), atol=1e-12)


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("G0 X0 Y0\nF100\nG2 X1 Y0\n", "I/J"),
        ("G0 X0 Y0\nF100\nG2 X1 Y0 R1 I1\n", "both R and I/J"),
        ("G0 X0 Y0\nF100\nG2 X10 Y0 R2\n", "too small"),
        ("G0 X0 Y0\nF100\nG2 X0 Y0 R2\n", "full circle needs I/J"),
        ("G0 X0 Y0\nF100\nG2 X1 Y0 Z1 I0.5\n", "helical"),
        ("G0 X0 Y0\nF100\nG2 X1 Y0 I0.5 K0\n", "K"),
        ("G0 X0 Y0\nF100\nG90.1 G2 X1 Y0 I0.5\n", "absolute center"),
        ("G0 X0 Y0\nF100\nG2 X1 Y0 I0.5 P1.5\n", "turns"),
    ],
)
def test_bad_arcs(text, needle):
    err = error_of(text)
    assert err.line == 3
    assert needle in str(err)


# ---------------------------------------------------------------- G5.2 / G6.2 blocks


def test_g5_current_position_is_the_first_control_point():
    # X/Y on the G5.2 line is the second control point (Interp::convert_nurbs)
    p = gcode("G0 X1 Y2\nF100\nG5.2 X3 Y4 P2\nX5 Y2 P1\nG5.3\n")
    c = p.segments[0].curve
    np.testing.assert_array_equal(c.control_points, [[1, 2], [3, 4], [5, 2]])
    np.testing.assert_array_equal(c.weights, [1, 2, 1])
    assert c.degree == 2
    np.testing.assert_array_equal(c.knots, [0, 0, 0, 1, 1, 1])
    assert p.segments[0].source_line == 3


def test_g5_first_point_weight_from_p_without_xy_and_small_l_means_order_3():
    p = gcode("G0 X0 Y0\nF100\nG5.2 P3 L2\nX1 Y1 P1\nX2 Y0 P1\nG5.3\n")
    c = p.segments[0].curve
    np.testing.assert_array_equal(c.weights, [3, 1, 1])
    assert c.degree == 2  # L <= 3 leaves LinuxCNC's default order 3


def test_g5_in_inches():
    p = gcode("G20 G0 X0 Y0\nF10\nG5.2 P1 L3\nX1 Y1 P1\nX2 Y0 P1\nG5.3\n")
    np.testing.assert_allclose(p.segments[0].curve.control_points[-1], (50.8, 0), rtol=1e-15)
    assert p.segments[0].feed_mm_min == pytest.approx(254.0)


def test_after_g53_axis_words_need_a_motion_code():
    err = error_of("G0 X0 Y0\nF100\nG5.2 P1\nX1 Y1 P1\nX2 Y0 P1\nG5.3\nX5 Y5\n")
    assert err.line == 7 and "motion mode" in err.message


@pytest.mark.parametrize(
    ("text", "line", "needle"),
    [
        ("G0 X0 Y0\nF100\nG5.2 P1\nX1 Y1\nG5.3\n", 4, "positive weight P"),
        ("G0 X0 Y0\nF100\nG5.2 P1\nX1 P1\nG5.3\n", 4, "both X and Y"),
        ("G0 X0 Y0\nF100\nG5.2 P1\nG5.2 P2\nX1 Y1 P1\nG5.3\n", 4, "only for the first"),
        ("G0 X0 Y0\nF100\nG5.2 P1 L4\nX1 Y1 P1\nX2 Y1 P1\nG5.3\n", 6, "at least equal"),
        ("G0 X0 Y0\nF100\nG5.2 P1\nX1 Y1 P1\nG1 X3\n", 5, "close it with G5.3"),
        ("G0 X0 Y0\nF100\nG5.2 P1\nX1 Y1 P1\n", 3, "not closed by G5.3"),
        ("G0 X0 Y0\nF100\nG5.3\n", 3, "without an open G5.2"),
        ("G0 X0 Y0\nG5.2 P1\nX1 Y1 P1\nX2 Y0 P1\nG5.3\n", 2, "zero feed"),
        ("G0 X0 Y0\nF100\nG5.2 P1\nX1 Y1 Z1 P1\nX2 Y0 P1\nG5.3\n", 4, "Z word"),
        ("G91 G0 X0 Y0\nF100\nG5.2 P1\nX1 Y1 P1\nX2 Y0 P1\nG5.3\n", 3, "G91"),
    ],
)
def test_bad_g5_blocks(text, line, needle):
    err = error_of(text)
    assert err.line == line
    assert needle in str(err)
    assert str(err).startswith(f"t.ngc:{line}: ")


def test_g6_block_knots_weights_and_order():
    text = """G0 X0 Y0
F200
G6.2 X0 Y0 R1 K0 P3 Q1
  X1 Y2 R2 K0
  X2 Y2 R1 K0
  X3 Y0 R1 K1
G6.2 K4
F300 (a feed change inside the block does not end it)
G6.2 K4
G6.2 K4
G1 X3 Y0 Z1
"""
    p = gcode(text)
    c = p.segments[0].curve
    assert c.degree == 2
    np.testing.assert_array_equal(c.control_points, [[0, 0], [1, 2], [2, 2], [3, 0]])
    np.testing.assert_array_equal(c.weights, [1, 2, 1, 1])
    np.testing.assert_array_equal(c.knots, [0, 0, 0, 1, 4, 4, 4])
    assert p.segments[0].feed_mm_min == 300.0  # the feed in effect when the block completes
    assert p.segments[0].source_line == 3
    assert p.rapids[-1].kind == "plunge"


def test_g6_block_completes_on_its_last_order_equal_knots():
    # LinuxCNC feeds the block at the line where the last P knots become equal; a
    # control point inside that closing run is not used (a warning is logged)
    text = """G0 X0 Y0
F100
G6.2 X0 Y0 R1 K0 P2 Q1
X1 Y1 R1 K0
X2 Y0 R1 K1
G6.2 K1
G0 X9 Y9
"""
    c = gcode(text).segments[0].curve
    np.testing.assert_array_equal(c.control_points, [[0, 0], [1, 1]])
    np.testing.assert_array_equal(c.knots, [0, 0, 1, 1])


def test_g6_order_may_change_inside_the_block():
    # nurbs_order = p_number on any line of the block
    text = "G0 X0 Y0\nF100\nG6.2 X0 Y0 R1 K0 P2 Q1\nX1 Y1 R1 K0 P3\nX2 Y0 R1 K0\n" \
           "G6.2 K1\nG6.2 K1\nG6.2 K1\n"
    c = gcode(text).segments[0].curve
    assert c.degree == 2
    np.testing.assert_array_equal(c.knots, [0, 0, 0, 1, 1, 1])


def test_after_g6_a_move_must_give_absolute_x_and_y():
    # LinuxCNC keeps the X/Y of the block's last (knot-only) line, i.e. the position
    # before the block, as current position; the tool is at the curve's end
    text = "G0 X0 Y0\nF100\nG6.2 X0 Y0 R1 K0 P2 Q1\nX5 Y0 R1 K0\nG6.2 K1\nG6.2 K1\n"
    for follow in ("G1 Z1\n", "G2 X6 Y1 I0 J1\n", "G91 G1 X1 Y1\n", "G5.2 P1\nX9 Y9 P1\n"):
        err = error_of(text + follow)
        assert err.line == 7 and "current position" in err.message
    p = gcode(text + "G1 X5 Y0 Z1\nG1 X6 Y1\n")
    assert p.rapids[0].kind == "plunge" and p.segments[1].kind == "line"
    np.testing.assert_allclose(p.segments[1].start_mm, (5, 0), atol=1e-12)


@pytest.mark.parametrize(
    ("text", "line", "needle"),
    [
        ("G0 X0 Y0\nF1\nG6.2 X0 Y0 R1 K0 Q1\n", 3, "order P"),
        ("G0 X0 Y0\nF1\nG6.2 X0 Y0 R1 K0 P3\n", 3, "Q value"),
        ("G0 X0 Y0\nF1\nG6.2 X0 Y0 R1 K0 P3 Q7\n", 3, "Q value"),
        ("G0 X0 Y0\nF1\nG6.2 X0 Y0 R1 K0 P1.5 Q1\n", 3, "order P"),
        ("G0 X0 Y0\nF1\nG6.2 X0 Y0 R1 K0 P2 Q1\nX1 Y0 R1\n", 4, "knot K"),
        ("G0 X0 Y0\nF1\nG6.2 X0 Y0 R1 K0 P2 Q1\nX1 Y0 R1 K0.5\n", 4, "integer"),
        ("G0 X0 Y0\nF1\nG6.2 X0 Y0 R1 K0 P2 Q1\nX1 Y0 R0 K0\n", 4, "positive NURBS weight R"),
        ("G0 X0 Y0\nF1\nG6.2 X0 Y0 R1 K0 P2 Q1\nX1 Y0 R1 K0\nK1\n", 5, "must repeat G6.2"),
        ("G0 X0 Y0\nF1\nG6.2 X0 Y0 R1 K0 P2 Q1\nX1 Y0 R1 K0\nG6.2 K1\nG1 X2\n", 6,
         "completes a block only when"),
        ("G0 X0 Y0\nF1\nG6.2 X0 Y0 R1 K0 P2 Q1\nX1 Y0 R1 K0\nG6.2 K1\n", 6,
         "program ends inside the G6.2 block"),
        ("G0 X0 Y0\nF1\nG6.2 X0 Y0 R1 K0 P3 Q1\nX1 Y0 R1 K0\nG6.2 K0\nG6.2 K5\n"
         "X2 Y0 R1 K6\nX2 Y2 R1 K7\nG6.2 K7\nG6.2 K7\n", 3, "knot-only line 5 would be"),
        ("G0 X0 Y0\nF1\nG6.2 X0 Y0 R1 K0 P2 Q1\nX1 Y0 R1 K2\nG6.2 K1\nG6.2 K1\n", 3,
         "non-decreasing"),
        ("G0 X0 Y0\nF1\nG6.2 X5 Y0 R1 K0 P2 Q1\nX1 Y0 R1 K0\nG6.2 K1\nG6.2 K1\n", 3,
         "away from the current position"),
    ],
)
def test_bad_g6_blocks(text, line, needle):
    err = error_of(text)
    assert err.line == line
    assert needle in str(err)


# ---------------------------------------------------------------- refusals


@pytest.mark.parametrize(
    ("line_text", "needle"),
    [
        ("G18", "G18 plane (XZ) is not supported, only G17 (XY)"),
        ("G19", "G19 plane"),
        ("G41 D1", "cutter radius compensation"),
        ("G81 X1 Y1 Z-1 R1", "canned cycle"),
        ("G92 X0", "coordinate offset"),
        ("G93 G1 X1 Y1", "inverse time mode (G93) needs an F word"),
        ("G1 A10 F100", "axis A"),
        ("G1 X1 Y1 Z1 F100", "ramp"),
        ("O100 sub", "O-word"),
        ("/G1 X1", "block delete"),
        ("G1 X1 (open comment", "not closed"),
        ("G1 X[1 + ] F100", "number expected"),
        ("G1 X[1/0] F100", "arithmetic"),
        ("G1 X[SQRT[-1]] F100", "arithmetic"),
        ("G1 X[[-8] ** 0.5] F100", "arithmetic"),
        ("G1 X1.2.3 F100", "bad number"),
        ("G1 X1 X2 F100", "twice"),
        ("G0 G1 X1 F100", "two motion codes"),
        ("G12 X1", "G12 is not supported"),
        ("G1 X1 @", "unexpected character"),
        ("G1 X#99999 F100", "parameter number"),
        ("G1 X1 E5 F100", "E word"),
        ("M98 P100", "M98"),
    ],
)
def test_unsupported_or_malformed_lines_name_file_line_and_problem(line_text, needle):
    err = error_of(f"G0 X0 Y0\n{line_text}\nG1 X5 F100\n", "part.ngc")
    assert err.file == "part.ngc"
    assert err.line == 2
    assert needle in str(err)
    assert str(err).startswith("part.ngc:2: ")


def test_axis_words_without_any_motion_mode():
    err = error_of("X1 Y1\n")
    assert err.line == 1 and "motion mode" in err.message


def test_program_without_cuts_is_an_error():
    err = error_of("G0 X1 Y1\nG0 X2\n")
    assert "no cutting moves" in err.message


def test_zero_feed_g1_is_an_error():
    err = error_of("G0 X0 Y0\nG1 X1\n")
    assert err.line == 2 and "zero feed" in err.message


def test_line_numbers_count_newlines_only():
    # \x0c (form feed) and \x85 (Latin-1 NEL) are not line breaks
    err = error_of("G0 X0 Y0 (\x0c\x85)\r\nG18\r\n")
    assert err.line == 2


def test_parse_toolpath_decodes_latin1_gcode():
    text = "(pièce à usiner)\nG0 X0 Y0\nG1 X1 F100\n"
    p = parse_toolpath(text.encode("latin-1"), "gcode", "a.ngc")
    assert p.n_segments == 1 and p.source == "a.ngc"


def test_inverse_time_feed_is_length_times_f():
    # G93: F is 1 / minutes of the move; G94 afterwards needs a new F
    prog = read_gcode("G21 G90 G17\nG0 X0 Y0\nG93 G1 X30 Y40 F120\nG1 X30 Y50 F600\n"
                      "G2 X40 Y60 I10 J0 F60\nG94 G1 X0 Y0 F900\nM2\n")
    feeds = [s.feed_mm_min for s in prog.segments]
    assert feeds[0] == pytest.approx(50.0 * 120)
    assert feeds[1] == pytest.approx(10.0 * 600)
    assert feeds[2] == pytest.approx(prog.segments[2].curve.length * 60, rel=1e-12)
    assert feeds[3] == 900.0
    with pytest.raises(ToolpathError, match="G93"):
        read_gcode("G93\nG1 X1 Y1 F10\nG1 X2 Y2\nM2\n")
