"""The toolpath bounds (optimizer.toolpath.formats.bounds), applied alike by the G-code, JSON and
DXF
readers, each error naming the file and the line (G-code), field (JSON) or entity (DXF)."""

from __future__ import annotations

import json

import ezdxf
import pytest

from optimizer.errors import ToolpathError
from optimizer.toolpath.formats import parse_toolpath
from optimizer.toolpath.formats.bounds import MAX_DEGREE

G5_HEAVY = ("G21 G17 G90\nF1000\nG0 X0 Y0\nG5.2 X10 Y5 P1\nX20 Y5 P1000000000000\n"
            "X30 Y0 P1\nG5.3\nM2\n")


def refused(text: str, fmt: str, name: str = "t") -> ToolpathError:
    with pytest.raises(ToolpathError) as info:
        parse_toolpath(text, fmt, name)
    assert info.value.file == name and str(info.value).startswith(name)
    return info.value


# --- weights ------------------------------------------------------------------------------
def test_gcode_weight_ratio_names_the_line_of_the_weight():
    # used to hang `contourfeed path info` (the arc-length setup grew memory without bound)
    err = refused(G5_HEAVY, "gcode", "gw.ngc")
    assert (err.line, err.field) == (5, "P")
    assert "ratio of the largest to the smallest weight may be at most 1e+06" in str(err)


def test_g6_weight_ratio_names_the_line_and_r():
    text = ("G21\nF100\nG0 X0 Y0\nG6.2 P3 Q1 X0 Y0 R1 K0\nG6.2 X10 Y5 R0.000000001 K0\n"
            "G6.2 X20 Y0 R1 K0\nG6.2 K1\nG6.2 K1\nG6.2 K1\nG1 X20 Y0 Z1\nM2\n")
    err = refused(text, "gcode")
    assert (err.line, err.field) == (5, "R")
    assert "1e-09" in err.message


@pytest.mark.parametrize(("weights", "field"), [([1, 1e12, 1], "weights[1]"),
                                                ([1, 1, 1e-7], "weights[2]")])
def test_json_weight_ratio_names_the_weight(weights, field):
    doc = {"segments": [{"degree": 2, "control_points": [[0, 0], [10, 5], [20, 0]],
                         "weights": weights}]}
    err = refused(json.dumps(doc), "json")
    assert err.field == f"segments[0].{field}"


def test_weight_ratio_at_the_bound_is_accepted():
    doc = {"degree": 2, "control_points": [[0, 0], [10, 5], [20, 0]], "weights": [1, 1e6, 1]}
    program = parse_toolpath(json.dumps(doc), "json")
    assert program.segments[0].curve.length == pytest.approx(22.360676167425, rel=1e-9)


# --- coordinates --------------------------------------------------------------------------
def test_json_coordinate_beyond_the_work_area():
    doc = {"degree": 2, "control_points": [[0, 0], [1e300, 1], [2, 0]]}
    err = refused(json.dumps(doc), "json")
    assert err.field == "control_points[1][0]" and "1e+06 mm" in err.message


def test_json_inch_coordinates_are_bounded_in_mm():
    doc = {"units": "inch", "segments": [{"degree": 1, "control_points": [[0, 0], [50000, 0]]}]}
    assert refused(json.dumps(doc), "json").field == "segments[0].control_points[1][0]"


@pytest.mark.parametrize(("text", "line", "field"), [
    ("G21\nF100\nG0 X0 Y0\nG5.2 X[10**7] Y0 P1\nX2 Y0 P1\nG5.3\n", 4, "X"),
    ("G21\nF100\nG1 X[10**7]\n", 3, "X"),
    ("G21\nG91\nF100\nG1 X900000\nG1 X900000\n", 5, "X"),
    ("G21\nF100\nG2 X1 Y0 I0 J[10**7]\n", 3, "J"),
])
def test_gcode_coordinate_beyond_the_work_area(text, line, field):
    err = refused(text, "gcode")
    assert (err.line, err.field) == (line, field)


# --- degree -------------------------------------------------------------------------------
def test_json_degree_above_the_maximum():
    # degree 24 used to report a length of 1.565e10 mm (true 24.23 mm)
    doc = {"degree": 24, "control_points": [[i, i % 2] for i in range(25)]}
    err = refused(json.dumps(doc), "json")
    assert err.field == "degree" and f"between 1 and {MAX_DEGREE}" in err.message
    ok = {"degree": MAX_DEGREE, "control_points": [[i, i % 2] for i in range(MAX_DEGREE + 1)]}
    assert parse_toolpath(json.dumps(ok), "json").segments[0].curve.degree == MAX_DEGREE


def test_gcode_order_above_the_maximum_is_refused_at_once():
    points = "".join(f"X{i} Y{i % 2} P1\n" for i in range(1, 25))
    err = refused(f"G21\nF100\nG0 X0 Y0\nG5.2 L22\n{points}G5.3\n", "gcode")
    assert (err.line, err.field) == (4, "L")
    g6 = "G21\nF100\nG0 X0 Y0\nG6.2 P17 Q1 X0 Y0 R1 K0\n"
    assert refused(g6, "gcode").field == "P"


def test_dxf_degree_above_the_maximum(tmp_path):
    doc = ezdxf.new("R2010")
    doc.modelspace().add_open_spline([(i, i % 2, 0) for i in range(20)], degree=16)
    path = tmp_path / "deg.dxf"
    doc.saveas(path)
    # ezdxf itself reads no order above 16 ("invalid order"); either way a clear refusal
    assert "SPLINE (handle" in refused(path.read_bytes(), "dxf", "deg.dxf").message


# --- zero-length cutting segments ---------------------------------------------------------
@pytest.mark.parametrize("segment", [
    {"degree": 3, "control_points": [[5, 5], [5, 5], [5, 5], [5, 5]]},
    {"degree": 1, "control_points": [[0, 0], [1e-12, 0]]},
])
def test_json_zero_length_segment(segment):
    # `optimize` used to fail with "length_mm: segment length must be > 0" / "s_mm: ..."
    err = refused(json.dumps({"segments": [{"degree": 1, "control_points": [[0, 0], [1, 0]]},
                                           segment]}), "json")
    assert err.field == "segments[1]"
    assert err.message.startswith("cutting segment 2 has zero length")
    assert str(refused(json.dumps(segment), "json")).startswith("t: cutting segment 1 has zero")


def test_gcode_zero_length_nurbs_block_names_its_line():
    text = "G21\nF100\nG0 X5 Y5\nG1 X6 Y5\nG5.2 X6 Y5 P1\nX6 Y5 P1\nG5.3\nM2\n"
    err = refused(text, "gcode")
    assert err.line == 5 and err.message.startswith("cutting segment 2 has zero length")


def test_gcode_tiny_line_is_refused():
    err = refused("G21\nF100\nG0 X0 Y0\nG1 X0.0000001\n", "gcode")
    assert err.line == 4 and "zero length (1e-07 mm" in err.message


def test_dxf_zero_length_spline(tmp_path):
    doc = ezdxf.new("R2010")
    msp = doc.modelspace()
    msp.add_line((0, 0), (10, 0))
    msp.add_open_spline([(5, 5, 0)] * 4, degree=3)
    path = tmp_path / "z.dxf"
    doc.saveas(path)
    err = refused(path.read_bytes(), "dxf", "z.dxf")
    assert "SPLINE" in err.message and "cutting segment 2 has zero length" in err.message


def test_dxf_weight_ratio_and_coordinates(tmp_path):
    doc = ezdxf.new("R2010")
    doc.modelspace().add_rational_spline([(0, 0, 0), (10, 5, 0), (20, 5, 0), (30, 0, 0)],
                                         weights=[1, 1e9, 1, 1], degree=3)
    path = tmp_path / "w.dxf"
    doc.saveas(path)
    assert refused(path.read_bytes(), "dxf", "w.dxf").field == "weights[1]"
    doc = ezdxf.new("R2010")
    doc.modelspace().add_line((0, 0), (2e6, 0))
    doc.saveas(path)
    assert "1e+06 mm" in refused(path.read_bytes(), "dxf", "w.dxf").message
