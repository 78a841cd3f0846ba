"""DXF reading: files are built with ezdxf in tmp_path and read back.

Curves are compared with ezdxf's own B-spline evaluation (``construction_tool``),
an implementation independent of ``optimizer.geometry.nurbs``.
"""

from __future__ import annotations

import math

import ezdxf
import numpy as np
import pytest

from optimizer.errors import ToolpathError
from optimizer.toolpath.formats import load_toolpath, parse_toolpath

RNG_SEED = 7


def new_doc(insunits: int = 4):
    doc = ezdxf.new("R2010")
    doc.header["$INSUNITS"] = insunits
    return doc, doc.modelspace()


def ezdxf_points(entity, u):
    tool = entity.construction_tool()
    return np.array([tuple(tool.point(float(x)))[:2] for x in u])


def test_open_and_rational_splines_match_ezdxf(tmp_path):
    rng = np.random.default_rng(RNG_SEED)
    doc, msp = new_doc()
    cp = rng.uniform(0, 100, (8, 2))
    plain = msp.add_open_spline(cp.tolist(), degree=3)
    w = rng.uniform(0.5, 2.0, 8)
    rational = msp.add_rational_spline((cp + [100, 0]).tolist(), weights=w.tolist(), degree=3)
    path = tmp_path / "splines.dxf"
    doc.saveas(path)
    program = load_toolpath(path)
    assert program.n_segments == 2
    assert [s.kind for s in program.segments] == ["nurbs", "nurbs"]
    assert not program.segments[0].curve.is_rational
    np.testing.assert_allclose(program.segments[1].curve.weights, w, rtol=1e-15)
    for seg, entity in zip(program.segments, (plain, rational), strict=True):
        u = np.linspace(*seg.curve.domain, 41)
        np.testing.assert_allclose(seg.curve(u), ezdxf_points(entity, u), rtol=0, atol=1e-9)
    # the two splines do not meet: one rapid between them
    assert len(program.rapids) == 1 and program.rapids[0].before_segment == 1


def test_closed_periodic_spline(tmp_path):
    doc, msp = new_doc()
    square = [(0, 0), (10, 0), (10, 10), (0, 10)]
    spline = msp.add_rational_spline(square + square[:3], weights=[1, 2, 1, 2, 1, 2, 1],
                                     degree=3, knots=list(range(11)))
    spline.closed = True
    doc.saveas(tmp_path / "closed.dxf")
    curve = load_toolpath(tmp_path / "closed.dxf").segments[0].curve
    assert curve.domain == (3.0, 7.0)
    np.testing.assert_allclose(curve(3.0), curve(7.0), atol=1e-12)
    u = np.linspace(3, 7, 21)
    np.testing.assert_allclose(curve(u), ezdxf_points(spline, u), atol=1e-9)


def test_closed_flag_that_does_not_close_is_an_error(tmp_path):
    doc, msp = new_doc()
    spline = msp.add_open_spline([(0, 0), (10, 0), (10, 10), (0, 10)], degree=3)
    spline.closed = True
    doc.saveas(tmp_path / "bad.dxf")
    with pytest.raises(ToolpathError, match="flagged closed"):
        load_toolpath(tmp_path / "bad.dxf")


def test_fit_point_spline_uses_ezdxf_interpolation(tmp_path):
    doc, msp = new_doc()
    fit = [(0, 0), (5, 5), (10, 0), (15, -5)]
    msp.add_spline(fit_points=fit)
    doc.saveas(tmp_path / "fit.dxf")
    curve = load_toolpath(tmp_path / "fit.dxf").segments[0].curve
    u0, u1 = curve.domain
    np.testing.assert_allclose(curve(u0), fit[0], atol=1e-9)
    np.testing.assert_allclose(curve(u1), fit[-1], atol=1e-9)


def test_lines_arcs_circles_and_polylines(tmp_path):
    doc, msp = new_doc()
    msp.add_line((0, 0), (10, 0))
    msp.add_arc(center=(10, 5), radius=5, start_angle=-90, end_angle=90)  # CCW
    msp.add_circle(center=(50, 50), radius=2)
    # square with one bulged side: bulge 1 = half circle, CCW
    msp.add_lwpolyline([(0, 20, 0), (10, 20, 1), (10, 30, 0), (0, 30, 0)], format="xyb",
                       close=True)
    doc.saveas(tmp_path / "mixed.dxf")
    p = load_toolpath(tmp_path / "mixed.dxf")
    kinds = [s.kind for s in p.segments]
    assert kinds == ["line", "arc", "arc", "line", "arc", "line", "line"]
    line, arc, circle, l1, bulge, l2, l3 = p.segments
    assert line.curve.length == pytest.approx(10.0, rel=1e-12)
    assert arc.curve.length == pytest.approx(5 * math.pi, rel=1e-9)
    np.testing.assert_allclose(arc.start_mm, (10, 0), atol=1e-12)
    np.testing.assert_allclose(arc.end_mm, (10, 10), atol=1e-12)
    mid = arc.curve(np.mean(arc.curve.domain))
    np.testing.assert_allclose(mid, (15, 5), atol=1e-12)  # CCW from bottom passes x=15
    assert circle.curve.length == pytest.approx(4 * math.pi, rel=1e-9)
    assert bulge.curve.length == pytest.approx(5 * math.pi, rel=1e-9)
    mid = bulge.curve(np.mean(bulge.curve.domain))
    np.testing.assert_allclose(mid, (15, 25), atol=1e-12)  # bulge > 0 turns left (CCW)
    np.testing.assert_allclose(l3.end_mm, (0, 20), atol=1e-12)  # closed polyline
    # rapids: line end (10,0) = arc start; arc end (10,10) -> circle; circle -> polyline
    assert [r.before_segment for r in p.rapids] == [2, 3]


def test_mirrored_ocs_arc_runs_clockwise(tmp_path):
    doc, msp = new_doc()
    # extrusion (0, 0, -1): OCS x points along -X; a CCW OCS arc is CW in WCS
    msp.add_arc(center=(0, 0), radius=1, start_angle=0, end_angle=90,
                dxfattribs={"extrusion": (0, 0, -1)})
    doc.saveas(tmp_path / "mirror.dxf")
    seg = load_toolpath(tmp_path / "mirror.dxf").segments[0]
    np.testing.assert_allclose(seg.start_mm, (-1, 0), atol=1e-12)
    np.testing.assert_allclose(seg.end_mm, (0, 1), atol=1e-12)
    u = np.linspace(*seg.curve.domain, 11)
    assert np.all(seg.curve.curvature(u) < 0)  # clockwise


@pytest.mark.parametrize(("insunits", "scale"), [(1, 25.4), (4, 1.0), (5, 10.0), (6, 1000.0),
                                                 (0, 1.0)])
def test_insunits(tmp_path, insunits, scale):
    doc, msp = new_doc(insunits)
    msp.add_line((0, 0), (1, 0))
    doc.saveas(tmp_path / "u.dxf")
    assert load_toolpath(tmp_path / "u.dxf").segments[0].curve.length == pytest.approx(scale)


def test_text_is_skipped_unsupported_entities_are_errors(tmp_path):
    doc, msp = new_doc()
    msp.add_text("label")
    msp.add_line((0, 0), (1, 0))
    doc.saveas(tmp_path / "t.dxf")
    assert load_toolpath(tmp_path / "t.dxf").n_segments == 1
    msp.add_ellipse((0, 0), major_axis=(2, 0), ratio=0.5)
    doc.saveas(tmp_path / "e.dxf")
    with pytest.raises(ToolpathError, match=r"e\.dxf: ELLIPSE \(handle \w+\): entity type"):
        load_toolpath(tmp_path / "e.dxf")


def test_non_planar_spline_is_an_error(tmp_path):
    doc, msp = new_doc()
    msp.add_open_spline([(0, 0, 0), (1, 1, 1), (2, 0, 0), (3, 1, 0)], degree=3)
    doc.saveas(tmp_path / "z.dxf")
    with pytest.raises(ToolpathError, match="leaves the XY plane"):
        load_toolpath(tmp_path / "z.dxf")


@pytest.mark.parametrize("content", [b"", b"not a dxf at all\n", b"0\nSECTION\n2\nENTITIES\n",
                                     bytes(range(256)) * 4, "0\nEOF\n"])
def test_garbage_is_a_clear_error(content):
    with pytest.raises(ToolpathError) as info:
        parse_toolpath(content, "dxf", "junk.dxf")
    assert info.value.file == "junk.dxf"


def test_empty_drawing_is_an_error(tmp_path):
    doc, _ = new_doc()
    doc.saveas(tmp_path / "empty.dxf")
    with pytest.raises(ToolpathError, match="no SPLINE"):
        load_toolpath(tmp_path / "empty.dxf")


def test_text_and_bytes_give_the_same_program(tmp_path):
    doc, msp = new_doc()
    msp.add_open_spline([(0, 0), (1, 2), (3, 2), (4, 0)], degree=3)
    doc.saveas(tmp_path / "s.dxf")
    raw = (tmp_path / "s.dxf").read_bytes()
    a = parse_toolpath(raw, "dxf", "s.dxf").segments[0].curve
    b = parse_toolpath(raw.decode("ascii"), "dxf", "s.dxf").segments[0].curve
    np.testing.assert_array_equal(a.control_points, b.control_points)
    np.testing.assert_array_equal(a.knots, b.knots)
