"""Example curves: butterfly fit quality, random NURBS, exact circles, arcs and lines."""

from __future__ import annotations

import math

import numpy as np
import pytest

from optimizer.errors import ToolpathError
from optimizer.geometry.examples import (
    arc_nurbs,
    butterfly_curve,
    butterfly_points,
    butterfly_radius,
    circle,
    line_nurbs,
    polyline_nurbs,
    random_nurbs,
)


def test_butterfly_radius_is_temple_fays_formula():
    t = np.linspace(0, 12 * math.pi, 7)
    ref = np.exp(np.sin(t)) - 2 * np.cos(4 * t) + np.sin((2 * t - math.pi) / 24) ** 5
    np.testing.assert_allclose(butterfly_radius(t), ref)


@pytest.mark.parametrize("t_max", [2 * math.pi, 4 * math.pi])
def test_butterfly_fit_deviates_less_than_0_01_mm_both_ways(t_max):
    curve = butterfly_curve(t_max)
    assert curve.degree == 3 and not curve.is_rational and curve.domain == (0.0, 1.0)
    # analytic points that were not fitted (midpoints of the fitting grid) -> curve
    n = int(20_000 * t_max / (2 * math.pi))
    analytic = butterfly_points((np.arange(n) + 0.5) / n * t_max, t_max)
    to_curve = np.max(np.abs(curve.project(analytic).distance))
    # curve samples -> the analytic curve (a polyline with chord sagitta < 2e-4 mm)
    poly = polyline_nurbs(butterfly_points(np.linspace(0, t_max, 100_001), t_max))
    to_analytic = np.max(np.abs(poly.project(curve(np.linspace(0, 1, 20_001))).distance))
    assert to_curve < 0.01 and to_analytic < 0.01 + 2e-4
    # measured 1.24e-3 / 1.31e-3 mm (see the docstring): keep the margin honest
    assert max(to_curve, to_analytic) < 0.002


def test_butterfly_fills_the_work_area_with_margin():
    curve = butterfly_curve()
    pts = curve(np.linspace(0, 1, 50_001))
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    assert np.all(lo >= 100 - 0.01) and np.all(hi <= 1100 + 0.01)
    assert max(hi - lo) == pytest.approx(1000.0, abs=0.01)
    assert np.all(curve.control_points >= 0) and np.all(curve.control_points <= 1200)
    np.testing.assert_allclose(0.5 * (lo + hi), [600, 600], atol=0.01)
    # the start is the analytic t = 0 point, and the fit is cached
    np.testing.assert_allclose(curve(0.0), butterfly_points([0.0])[0], atol=1e-3)
    assert butterfly_curve() is curve
    with pytest.raises(ValueError, match="12 pi"):
        butterfly_curve(13 * math.pi)


def test_random_nurbs_is_seeded_and_inside_the_square():
    a = random_nurbs(30, seed=7)
    b = random_nurbs(30, seed=7)
    c = random_nurbs(30, seed=8)
    np.testing.assert_array_equal(a.control_points, b.control_points)
    assert not np.array_equal(a.control_points, c.control_points)
    assert a.degree == 3 and a.n_control_points == 30 and not a.is_rational
    pts = a(np.linspace(0, 1, 10_001))
    assert np.all(pts >= 0) and np.all(pts <= 1200)
    r = random_nurbs(12, seed=1, degree=5, area_mm=(100, 200), weight_range=(0.5, 2.0))
    assert r.degree == 5 and r.is_rational
    assert np.all(r.control_points >= 100) and np.all(r.control_points <= 200)
    assert np.all((r.weights >= 0.5) & (r.weights <= 2.0))


def test_circle_is_the_nine_point_rational_quadratic():
    c = circle(25.0, (100.0, 50.0))
    assert c.degree == 2 and c.n_control_points == 9
    np.testing.assert_allclose(c.weights[1::2], math.sqrt(2) / 2)
    u = np.linspace(0, 1, 1001)
    np.testing.assert_allclose(np.hypot(*(c(u) - [100.0, 50.0]).T), 25.0, rtol=1e-14)
    np.testing.assert_allclose(c([0.0, 0.25, 0.5, 0.75]),
                               [[125, 50], [100, 75], [75, 50], [100, 25]], atol=1e-12)
    with pytest.raises(ToolpathError):
        circle(0.0)


@pytest.mark.parametrize(
    ("start", "end", "center", "clockwise", "sweep_deg"),
    [
        ((10, 0), (0, 10), (0, 0), False, 90),
        ((10, 0), (0, 10), (0, 0), True, 270),
        ((10, 0), (-10, 0), (0, 0), False, 180),
        ((10, 0), (10, 0), (0, 0), True, 360),
        ((3, 4), (5, 0), (0, 0), True, math.degrees(math.atan2(4, 3))),
        ((110, 100), (100 + 10 * math.cos(2.0), 100 + 10 * math.sin(2.0)), (100, 100), False,
         math.degrees(2.0)),
    ],
)
def test_arc_nurbs_is_exact(start, end, center, clockwise, sweep_deg):
    arc = arc_nurbs(start, end, center, clockwise)
    radius = math.dist(start, center)
    assert arc.degree == 2
    assert (arc.n_control_points - 1) // 2 == max(1, math.ceil(sweep_deg / 90 - 1e-9))
    np.testing.assert_allclose(arc(0.0), start, atol=1e-12)
    np.testing.assert_allclose(arc(1.0), end, atol=1e-12)
    u = np.linspace(0, 1, 501)
    np.testing.assert_allclose(np.hypot(*(arc(u) - np.asarray(center)).T), radius, rtol=1e-13)
    kappa = arc.curvature(u)
    np.testing.assert_allclose(kappa, (-1 if clockwise else 1) / radius, rtol=1e-9)
    assert arc.length == pytest.approx(radius * math.radians(sweep_deg), rel=1e-9)


def test_arc_extra_turns_and_errors():
    arc = arc_nurbs((10, 0), (0, 10), (0, 0), False, extra_turns=1)
    assert arc.length == pytest.approx(10 * (2 * math.pi + math.pi / 2), rel=1e-9)
    with pytest.raises(ToolpathError, match="differs from start radius"):
        arc_nurbs((10, 0), (0, 10.5), (0, 0), False)
    with pytest.raises(ToolpathError, match="zero radius"):
        arc_nurbs((0, 0), (1, 0), (0, 0), False)


def test_line_and_polyline():
    line = line_nurbs((1, 2), (4, 6))
    assert line.degree == 1 and line.length == pytest.approx(5.0, rel=1e-12)
    np.testing.assert_allclose(line(0.5), [2.5, 4.0])
    np.testing.assert_allclose(line.curvature(np.linspace(0, 1, 5)), 0.0, atol=0)
    with pytest.raises(ToolpathError, match="zero length"):
        line_nurbs((1, 2), (1, 2))
    poly = polyline_nurbs([[0, 0], [3, 4], [3, 4], [3, 10]])
    assert poly.n_control_points == 3  # the duplicate vertex is dropped
    assert poly.length == pytest.approx(11.0, rel=1e-12)
    np.testing.assert_allclose(poly.arc_length.s_of_u([0.0, 5 / 11, 1.0]), [0, 5, 11],
                               atol=1e-12)
    with pytest.raises(ToolpathError):
        polyline_nurbs([[0, 0], [0, 0]])
