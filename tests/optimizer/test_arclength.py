"""Arc-length table: exact lengths, agreement with adaptive quadrature, inverse round trips."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import quad

from optimizer.geometry.arclength import ArcLengthTable
from optimizer.geometry.examples import arc_nurbs, butterfly_curve, circle, line_nurbs, random_nurbs
from optimizer.geometry.nurbs import Nurbs


def quad_length(curve: Nurbs, u_end: float) -> float:
    """Reference s(u_end) by QUADPACK with the knots as break points."""
    u0 = curve.domain[0]
    spans = curve.spans
    edges = np.concatenate([[u0], spans[(spans > u0) & (spans < u_end)], [u_end]])
    return sum(
        quad(lambda u: float(np.linalg.norm(curve(u, 1))), a, b, epsabs=0.0, epsrel=1e-13,
             limit=200)[0]
        for a, b in zip(edges[:-1], edges[1:], strict=True)
    )


@pytest.mark.parametrize("radius", [0.05, 1.0, 37.5, 600.0])
def test_circle_length_is_two_pi_r_to_1e9_relative(radius):
    c = circle(radius, (600.0, 600.0))
    assert abs(c.length / (2 * math.pi * radius) - 1) < 1e-9
    # each quarter (knot span) is a quarter of the circumference
    np.testing.assert_allclose(c.arc_length.s_of_u([0.25, 0.5, 0.75]),
                               np.array([0.5, 1.0, 1.5]) * math.pi * radius, rtol=1e-9)
    # arc length is proportional to the angle everywhere
    u = np.random.default_rng(0).uniform(0, 1, 200)
    p = c(u) - 600.0
    angle = np.mod(np.arctan2(p[:, 1], p[:, 0]), 2 * math.pi)
    np.testing.assert_allclose(c.arc_length.s_of_u(u), radius * angle, rtol=1e-9, atol=1e-9)


def test_line_and_arc_lengths_are_exact():
    assert abs(line_nurbs((0, 0), (300, 400)).length - 500.0) < 1e-9
    arc = arc_nurbs((110, 10), (10, 110), (10, 10), clockwise=False)  # quarter, R = 100
    assert abs(arc.length / (50 * math.pi) - 1) < 1e-9
    arc_cw = arc_nurbs((110, 10), (10, 110), (10, 10), clockwise=True)  # three quarters
    assert abs(arc_cw.length / (150 * math.pi) - 1) < 1e-9


@pytest.mark.parametrize("seed", range(5))
def test_s_of_u_matches_quadpack_on_random_rational_curves(seed):
    rng = np.random.default_rng(seed)
    degree = int(rng.integers(1, 6))
    curve = random_nurbs(int(rng.integers(degree + 1, 25)), seed=seed, degree=degree,
                         weight_range=(0.2, 5.0))
    table = curve.arc_length
    us = np.sort(rng.uniform(0, 1, 6))
    ref = np.array([quad_length(curve, u) for u in us])
    np.testing.assert_allclose(table.s_of_u(us), ref, rtol=1e-9, atol=1e-9 * table.length_mm)
    assert abs(table.length_mm - quad_length(curve, 1.0)) <= 1e-9 * table.length_mm


def test_zero_speed_end_is_still_accurate():
    # doubled control point: |C'| -> 0 at u = 0 (sqrt-type speed), refinement needed
    curve = Nurbs([[0, 0], [0, 0], [100, 0], [100, 100], [200, 100]], degree=3,
                  weights=[1, 2, 1, 0.5, 1])
    us = np.array([1e-6, 1e-3, 0.1, 0.5, 1.0])
    ref = np.array([quad_length(curve, u) for u in us])
    np.testing.assert_allclose(curve.arc_length.s_of_u(us), ref, rtol=1e-9,
                               atol=1e-9 * curve.length)


@pytest.mark.parametrize("curve_factory", [
    lambda: random_nurbs(40, seed=11, weight_range=(0.3, 3.0)),
    lambda: random_nurbs(9, seed=12, degree=5),
    lambda: butterfly_curve(),
    lambda: circle(3.0),
])
def test_inverse_round_trips_to_1e9_relative(curve_factory):
    curve = curve_factory()
    table = curve.arc_length
    rng = np.random.default_rng(1)
    u0, u1 = curve.domain
    u = rng.uniform(u0, u1, 5000)
    s = rng.uniform(0, table.length_mm, 5000)
    assert np.max(np.abs(table.u_of_s(table.s_of_u(u)) - u)) <= 1e-9 * (u1 - u0)
    assert np.max(np.abs(table.s_of_u(table.u_of_s(s)) - s)) <= 1e-9 * table.length_mm
    # ends, clipping, monotonicity, scalar in -> float out
    assert table.u_of_s(0.0) == u0 and table.u_of_s(table.length_mm) == pytest.approx(u1)
    assert table.u_of_s(-5.0) == u0 and table.u_of_s(table.length_mm + 5.0) == u1
    assert table.s_of_u(u0) == 0.0
    assert isinstance(table.s_of_u(0.5 * (u0 + u1)), float)
    grid = table.s_of_u(np.linspace(u0, u1, 20001))
    assert np.all(np.diff(grid) >= 0)


def test_table_attributes_and_unclamped_domain():
    curve = Nurbs(np.array([[0, 0], [100, 0], [100, 100], [0, 100], [0, 200]], float), 2,
                  knots=np.arange(8, dtype=float))
    table = ArcLengthTable(curve)
    assert table.u_breaks[0] == 2.0 and table.u_breaks[-1] == 5.0
    assert table.s_breaks_mm[0] == 0.0 and table.s_breaks_mm[-1] == table.length_mm
    assert table.n_pieces >= 3
    assert abs(table.length_mm - quad_length(curve, 5.0)) <= 1e-9 * table.length_mm
    np.testing.assert_allclose(table.ds_du(np.array([2.5, 3.5])), curve.speed([2.5, 3.5]))
    assert "length_mm" in repr(table)


# --- bounded refinement: rounding noise is not refined, and nothing runs away --------------
@pytest.mark.parametrize(("cp", "weights"), [
    ([[0, 0], [10, 5], [20, 5], [30, 0]], [1, 1e12, 1, 1]),   # G5.2 ... P1000000000000
    ([[0, 0], [1e300, 1], [2, 0]], None),                     # a coordinate of 1e300
    ([[0, 0], [10, 5], [20, 0]], [1, 1e-12, 1]),
])
def test_degenerate_curves_terminate_with_bounded_pieces(cp, weights):
    """Used to loop for ever (capacity *= 8 without bound): now the table is built, or a
    ToolpathError says the curve cannot be resolved; never more than 2048 pieces a span."""
    from optimizer.errors import ToolpathError
    from optimizer.geometry.arclength import _MAX_SPAN_PIECES

    curve = Nurbs(cp, len(cp) - 1, weights)
    try:
        table = ArcLengthTable(curve)
    except ToolpathError as err:
        assert "cannot be resolved" in str(err)
        return
    assert table.n_pieces <= _MAX_SPAN_PIECES * (curve.spans.size - 1)


def test_extreme_but_legal_weights_are_accurate_with_few_pieces():
    """Weight ratio 1e6 (the readers' bound): 11.8 million pieces and a minute before,
    now < 200 pieces; the reference is mpmath quadrature at 30 digits."""
    curve = Nurbs([[0, 0], [10, 5], [20, 5], [30, 0]], 3, [1, 1e6, 1, 1])
    table = ArcLengthTable(curve)
    assert table.n_pieces < 200
    assert table.length_mm == pytest.approx(31.795869048724651745, rel=1e-9)


@pytest.mark.parametrize("offset_mm", [1e3, 1e5, 1e6])
def test_far_from_the_origin_the_length_is_translation_invariant(offset_mm):
    """At 1e6 mm a 4 mm curve took 171,340 pieces (rounding noise refined to depth 40)."""
    cp = np.array([[0.0, 0.0], [1.0, 2.0], [3.0, 2.0], [4.0, 0.0]])
    w = [1.0, 2.0, 0.5, 1.0]
    near = ArcLengthTable(Nurbs(cp, 3, w))
    far = ArcLengthTable(Nurbs(cp + offset_mm, 3, w))
    assert far.n_pieces <= 2 * near.n_pieces + 8
    assert far.length_mm == pytest.approx(near.length_mm, rel=1e-9)
