"""Nurbs: evaluation against independent implementations, differential geometry, validation.

References used only here: geomdl (rational derivatives, Piegl & Tiller A4.2 in
pure Python), ezdxf.math.BSpline (points) and scipy.interpolate.BSpline over
homogeneous coordinates (unclamped knots).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from ezdxf.math import BSpline as EzBSpline
from geomdl import NURBS as GeomdlNurbs
from scipy.interpolate import BSpline

from optimizer.errors import ToolpathError
from optimizer.geometry.examples import circle
from optimizer.geometry.nurbs import Nurbs


def random_curve(rng, degree, n=12, dim=2, domain=(0.0, 1.0), rational=True):
    cp = rng.uniform(0.0, 1200.0, (n, dim))
    w = rng.uniform(0.2, 5.0, n) if rational else np.ones(n)
    inner = np.sort(rng.uniform(*domain, n - degree - 1))
    knots = np.concatenate([[domain[0]] * (degree + 1), inner, [domain[1]] * (degree + 1)])
    return cp, w, knots


def geomdl_derivatives(cp, w, knots, degree, us, order):
    g = GeomdlNurbs.Curve(normalize_kv=False)
    g.degree = degree
    g.ctrlpts = cp.tolist()
    g.weights = w.tolist()
    g.knotvector = knots.tolist()
    return np.array([g.derivatives(float(u), order=order) for u in us]).transpose(1, 0, 2)


@pytest.mark.parametrize("degree", [1, 2, 3, 4, 5])
def test_points_and_derivatives_match_geomdl_to_1e9_mm(degree):
    # parameter ~ mm (domain [0, 1000]): derivatives are O(1) mm/u^k, so 1e-9 mm
    # absolute is a meaningful bound for every order 0..3
    rng = np.random.default_rng(100 + degree)
    for _ in range(3):
        cp, w, knots = random_curve(rng, degree, domain=(0.0, 1000.0))
        curve = Nurbs(cp, degree, w, knots)
        us = np.concatenate([rng.uniform(0.0, 1000.0, 40), knots[degree:-degree]])
        ref = geomdl_derivatives(cp, w, knots, degree, us, 3)
        mine = curve.derivatives(us, order=3)
        np.testing.assert_allclose(mine, ref, rtol=0, atol=1e-9)


@pytest.mark.parametrize("degree", [1, 2, 3, 5])
def test_derivatives_match_geomdl_relative_on_unit_domain(degree):
    # on [0, 1] with random knots derivatives reach 1e9 mm/u^3: relative 1e-12
    rng = np.random.default_rng(7 + degree)
    cp, w, knots = random_curve(rng, degree)
    curve = Nurbs(cp, degree, w, knots)
    us = rng.uniform(0.0, 1.0, 60)
    ref = geomdl_derivatives(cp, w, knots, degree, us, 3)
    mine = curve.derivatives(us, order=3)
    scale = np.linalg.norm(ref, axis=2, keepdims=True)
    assert np.all(np.abs(mine - ref) <= 1e-12 * scale + 1e-9)


def test_points_match_ezdxf():
    rng = np.random.default_rng(3)
    cp, w, knots = random_curve(rng, 3, n=15)
    curve = Nurbs(cp, 3, w, knots)
    ez = EzBSpline(cp.tolist(), order=4, knots=knots.tolist(), weights=w.tolist())
    us = rng.uniform(0.0, 1.0, 100)
    ref = np.array([list(ez.point(float(u)))[:2] for u in us])
    np.testing.assert_allclose(curve(us), ref, rtol=0, atol=1e-9)


def test_three_d_curve_matches_geomdl():
    rng = np.random.default_rng(4)
    cp, w, knots = random_curve(rng, 3, dim=3, domain=(0.0, 1000.0))
    curve = Nurbs(cp, 3, w, knots)
    us = rng.uniform(0.0, 1000.0, 30)
    ref = geomdl_derivatives(cp, w, knots, 3, us, 3)
    np.testing.assert_allclose(curve.derivatives(us, 3), ref, rtol=0, atol=1e-9)
    assert curve.dim == 3 and np.all(curve.curvature(us) >= 0)


def rational_derivatives_from_homogeneous(hom):
    """Quotient rule written out for orders 0..3 (independent of the Leibniz loop)."""
    a, w = hom[..., :-1], hom[..., -1:]
    c0 = a[0] / w[0]
    c1 = (a[1] - w[1] * c0) / w[0]
    c2 = (a[2] - 2 * w[1] * c1 - w[2] * c0) / w[0]
    c3 = (a[3] - 3 * w[1] * c2 - 3 * w[2] * c1 - w[3] * c0) / w[0]
    return np.stack([c0, c1, c2, c3])


@pytest.mark.parametrize("degree", [2, 3, 4])
def test_unclamped_knots_match_scipy_homogeneous_bspline(degree):
    rng = np.random.default_rng(20 + degree)
    n = 10
    cp = rng.uniform(0, 1000, (n, 2))
    w = rng.uniform(0.5, 2.0, n)
    knots = np.arange(n + degree + 1, dtype=float) * 100.0  # uniform, unclamped
    curve = Nurbs(cp, degree, w, knots)
    u0, u1 = curve.domain
    assert (u0, u1) == (knots[degree], knots[n])
    spl = BSpline(knots, np.column_stack([cp * w[:, None], w]), degree)
    us = np.concatenate([rng.uniform(u0, u1, 50), [u0, u1]])
    hom = np.stack([spl(us, nu=k) for k in range(4)])
    ref = rational_derivatives_from_homogeneous(hom)
    np.testing.assert_allclose(curve.derivatives(us, 3), ref, rtol=0, atol=1e-9)
    np.testing.assert_allclose(curve.homogeneous_derivatives(us, 3), hom, rtol=0, atol=1e-9)


def test_shapes_scalar_and_array():
    curve = Nurbs([[0, 0], [1, 2], [3, 2], [4, 0]], degree=3)
    assert curve(0.5).shape == (2,)
    assert curve(np.array([0.1, 0.5])).shape == (2, 2)
    assert curve(0.5, nu=2).shape == (2,)
    assert curve.derivatives(0.5, 3).shape == (4, 2)
    assert curve.derivatives(np.linspace(0, 1, 7), 2).shape == (3, 7, 2)
    assert np.shape(curve.curvature(0.3)) == ()
    assert curve.tangent(np.zeros(4)).shape == (4, 2)
    np.testing.assert_allclose(curve(0.0), [0, 0], atol=1e-15)
    np.testing.assert_allclose(curve(1.0), [4, 0], atol=1e-15)


def test_circle_curvature_tangent_and_normal_exact():
    rng = np.random.default_rng(5)
    for radius in (0.1, 7.5, 600.0):
        center = rng.uniform(0, 1200, 2)
        c = circle(radius, center)
        u = rng.uniform(0, 1, 500)
        g = c.geometry(u)
        np.testing.assert_allclose(g.curvature_1_mm * radius, 1.0, rtol=0, atol=1e-9)
        np.testing.assert_allclose(np.linalg.norm(g.point - center, axis=1), radius, atol=1e-11)
        np.testing.assert_allclose(np.linalg.norm(g.tangent, axis=1), 1.0, atol=1e-14)
        # counterclockwise: the +90 deg normal points to the center
        np.testing.assert_allclose(g.normal, (center - g.point) / radius, atol=1e-9)
        np.testing.assert_allclose(g.dcurvature_ds_1_mm2 * radius**2, 0.0, atol=1e-8)


def test_curvature_derivatives_match_finite_differences():
    rng = np.random.default_rng(6)
    cp, w, knots = random_curve(rng, 4, domain=(0.0, 1000.0))
    curve = Nurbs(cp, 4, w, knots)
    # stay away from knots (curvature derivative jumps there for low continuity)
    spans = curve.spans
    mids = 0.5 * (spans[:-1] + spans[1:])
    h = 1e-4
    g = curve.geometry(mids)
    k_plus, k_minus = curve.curvature(mids + h), curve.curvature(mids - h)
    fd = (k_plus - k_minus) / (2 * h)
    np.testing.assert_allclose(g.dcurvature_du_1_mm, fd, rtol=1e-5,
                               atol=1e-7 * np.max(np.abs(fd)))
    np.testing.assert_allclose(g.dcurvature_ds_1_mm2, g.dcurvature_du_1_mm / g.speed_mm)
    # dT/ds = kappa N against a finite difference along the arc
    t_plus, t_minus = curve.tangent(mids + h), curve.tangent(mids - h)
    fd_t = (t_plus - t_minus) / (2 * h) / g.speed_mm[:, None]
    np.testing.assert_allclose(g.dtangent_ds_1_mm, fd_t, rtol=1e-5,
                               atol=1e-7 * np.max(np.abs(fd_t)))
    np.testing.assert_allclose(g.dspeed_du_mm,
                               (curve.speed(mids + h) - curve.speed(mids - h)) / (2 * h),
                               rtol=1e-6, atol=1e-9)


def test_signed_curvature_formula_on_random_curve():
    rng = np.random.default_rng(8)
    cp, w, knots = random_curve(rng, 3)
    curve = Nurbs(cp, 3, w, knots)
    u = rng.uniform(0, 1, 200)
    d = curve.derivatives(u, 2)
    ref = (d[1, :, 0] * d[2, :, 1] - d[1, :, 1] * d[2, :, 0]) / np.linalg.norm(d[1], axis=1) ** 3
    np.testing.assert_allclose(curve.curvature(u), ref, rtol=1e-12)
    np.testing.assert_allclose(curve.normal(u), curve.tangent(u) @ np.array([[0, 1], [-1, 0]]))


def test_zero_speed_end_gives_finite_tangent():
    # doubled first control point: C'(0) = 0, the curve leaves along P2 - P0
    curve = Nurbs([[0, 0], [0, 0], [10, 0], [10, 10], [20, 10]], degree=3)
    assert curve.speed(0.0) == 0.0
    np.testing.assert_allclose(curve.tangent(0.0), [1.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(curve.tangent(1e-7), [1.0, 0.0], atol=1e-6)
    g = curve.geometry(np.array([0.0, 0.5]))
    assert np.all(np.isfinite(g.tangent)) and np.all(np.isfinite(g.normal))
    assert np.isinf(g.curvature_1_mm[0]) or g.curvature_1_mm[0] == 0.0
    assert np.isfinite(g.curvature_1_mm[1])
    # doubled last control point: the limit from the left
    back = Nurbs([[20, 10], [10, 10], [10, 0], [0, 0], [0, 0]], degree=3)
    np.testing.assert_allclose(back.tangent(1.0), [-1.0, 0.0], atol=1e-15)


def test_from_trusted_equals_validated_and_is_read_only():
    rng = np.random.default_rng(9)
    cp, w, knots = random_curve(rng, 3)
    a = Nurbs(cp, 3, w, knots)
    b = Nurbs.from_trusted(cp, 3, w, knots)
    u = rng.uniform(0, 1, 50)
    np.testing.assert_array_equal(a.derivatives(u), b.derivatives(u))
    with pytest.raises(ValueError):
        a.control_points[0, 0] = 1.0
    assert a.arc_length is a.arc_length
    assert a.is_rational and not Nurbs(cp, 3).is_rational
    assert a.domain == (0.0, 1.0) and a.degree == 3 and a.dim == 2
    assert "degree=3" in repr(a)


def test_default_knots_are_clamped_uniform():
    c = Nurbs(np.zeros((6, 2)) + np.arange(6)[:, None], degree=2)
    np.testing.assert_allclose(c.knots, [0, 0, 0, 0.25, 0.5, 0.75, 1, 1, 1])


def _msg(excinfo) -> str:
    return str(excinfo.value)


def ctor(control_points, degree, weights=None, knots=None):
    """Constructor arguments of one validation case."""
    return {"control_points": control_points, "degree": degree, "weights": weights,
            "knots": knots}


@pytest.mark.parametrize(
    ("kwargs", "field", "message"),
    [
        (ctor(control_points=np.zeros((8, 2)), degree=3, knots=np.linspace(0, 1, 11)),
         "knots", "knots: knot count must be n_control_points + degree + 1 = 12, got 11"),
        (ctor(control_points=np.zeros((8, 2)), degree=3,
              knots=[0, 0, 0, 0, 0.2, 0.1, 0.5, 0.6, 1, 1, 1, 1]),
         "knots", "knots: knots must be non-decreasing (knots[4]=0.2 > knots[5]=0.1)"),
        (ctor(control_points=np.zeros((5, 2)), degree=3, weights=[1, 1, 1, -1, 1]),
         "weights", "weights: weights must be > 0 (weights[3]=-1)"),
        (ctor(control_points=[[0, 0], [1, 1], [2, np.nan], [3, 0]], degree=3),
         "control_points", "control_points: all values must be finite "
                           "(control_points[2, 1] is nan)"),
        (ctor(control_points=np.zeros((3, 2)), degree=3),
         "control_points", "control_points: at least degree+1 = 4 control points needed, got 3"),
        (ctor(control_points=np.zeros((5, 2)), degree=0),
         "degree", "degree: degree must be >= 1, got 0"),
        (ctor(control_points=np.zeros((5, 2)), degree=2.5),
         "degree", "degree: degree must be an integer >= 1, got 2.5"),
        (ctor(control_points=np.zeros((5, 4)), degree=2),
         "control_points", "control_points: control_points must have shape (n, 2) or (n, 3), "
                           "got (5, 4)"),
        (ctor(control_points=np.zeros((5, 2)), degree=2, weights=[1, 1, 1]),
         "weights", "weights: weights must have shape (n_control_points,) = (5,), got (3,)"),
        (ctor(control_points=np.zeros((5, 2)), degree=2, weights=[1, 1, np.inf, 1, 1]),
         "weights", "weights: all values must be finite (weights[2] is inf)"),
        (ctor(control_points=np.zeros((4, 2)), degree=1, knots=[0, 0.5, 0.5, 0.5, 1, 1]),
         "knots", "knots: knot 0.5 has multiplicity 3 (knots[1..3]), at most degree+1 = 2"),
        (ctor(control_points=np.zeros((4, 2)), degree=1, knots=[0, 1, 1, 2, 2, 3]),
         "knots", None),
        (ctor(control_points=np.zeros((2, 2)), degree=1, knots=[0, 1, 1, 2]),
         "knots", "knots: empty parameter domain (knots[1]=1 must be < knots[2]=1)"),
        (ctor(control_points=[["a", 0], [1, 1]], degree=1),
         "control_points", None),
    ],
)
def test_validation_messages(kwargs, field, message):
    if message is None and field == "knots":
        Nurbs(**kwargs)  # multiplicity degree+1 inside the domain is allowed
        return
    with pytest.raises(ToolpathError) as excinfo:
        Nurbs(**kwargs)
    assert excinfo.value.field == field
    if message is not None:
        assert _msg(excinfo) == message


def test_evaluation_outside_domain_extends_end_polynomials():
    curve = Nurbs([[0, 0], [1, 2], [3, 2], [4, 0]], degree=3)
    # Bezier cubic: the polynomial formula holds beyond [0, 1]
    u = np.array([-0.1, 1.1])
    b = np.array([[0, 0], [1, 2], [3, 2], [4, 0]], dtype=float)
    ref = np.array([sum(math.comb(3, i) * t**i * (1 - t) ** (3 - i) * b[i] for i in range(4))
                    for t in u])
    np.testing.assert_allclose(curve(u), ref, atol=1e-12)


def test_higher_orders_use_the_general_kernel_and_match_geomdl():
    rng = np.random.default_rng(31)
    cp, w, knots = random_curve(rng, 5, domain=(0.0, 1000.0))
    curve = Nurbs(cp, 5, w, knots)
    us = rng.uniform(0.0, 1000.0, 20)
    ref = geomdl_derivatives(cp, w, knots, 5, us, 5)
    mine = curve.derivatives(us, order=5)
    scale = np.linalg.norm(ref, axis=2, keepdims=True)
    assert np.all(np.abs(mine - ref) <= 1e-11 * scale + 1e-9)
    np.testing.assert_allclose(curve.derivatives(us, 3), mine[:4], rtol=1e-12, atol=1e-12)


# --- the largest degree: accurate up to it, refused above ---------------------------------
def _de_casteljau(points: np.ndarray, t: float) -> np.ndarray:
    pts = np.array(points, dtype=float)
    while len(pts) > 1:
        pts = (1.0 - t) * pts[:-1] + t * pts[1:]
    return pts[0]


def test_max_degree_matches_exact_bezier_evaluation():
    """Degree MAX_DEGREE (15) against de Casteljau on homogeneous points: the point within
    1e-9 of the coordinate magnitude, C' within 1e-6 relative (rational, 1 m work area)."""
    from optimizer.geometry.nurbs import MAX_DEGREE

    rng = np.random.default_rng(2)
    p = MAX_DEGREE
    u = np.linspace(0.0, 1.0, 101)
    for _ in range(5):
        cp = rng.uniform(0.0, 1000.0, (p + 1, 2))
        w = rng.uniform(0.5, 2.0, p + 1)
        hom = np.column_stack([cp * w[:, None], w])
        ref = np.array([_de_casteljau(hom, t) for t in u])
        point = ref[:, :2] / ref[:, 2:]
        dref = np.array([_de_casteljau(p * np.diff(hom, axis=0), t) for t in u])
        deriv = (dref[:, :2] - dref[:, 2:] * point) / ref[:, 2:]
        curve = Nurbs(cp, p, w)
        assert np.abs(curve(u) - point).max() <= 1e-9 * 1000.0
        assert np.abs(curve(u, 1) - deriv).max() <= 1e-6 * np.abs(deriv).max()


def test_degree_above_the_maximum_is_refused():
    from optimizer.geometry.nurbs import MAX_DEGREE

    cp = [[float(i), float(i % 2)] for i in range(MAX_DEGREE + 10)]
    with pytest.raises(ToolpathError, match=f"degree must be <= {MAX_DEGREE}") as info:
        Nurbs(cp, MAX_DEGREE + 1)
    assert info.value.field == "degree"


def test_basis_derivatives_do_not_overflow_at_high_degree():
    """A2.3's factor p!/(p-k)! was an int64 and overflowed from p = 21 on (length 1.6e10
    mm instead of 24.23 mm at degree 24): the p-th derivative of a Bezier is p! D^p P."""
    from optimizer.geometry._nurbs_kernels import _eval_homogeneous_many

    p = 24
    cp = np.array([[float(i), float(i % 2)] for i in range(p + 1)])
    cw = np.ascontiguousarray(np.column_stack([cp, np.ones(p + 1)]))
    knots = np.concatenate([np.zeros(p + 1), np.ones(p + 1)])
    out = np.empty((p + 1, 1, 3))
    _eval_homogeneous_many(knots, cw, p, p, p, np.array([0.3]), p, out)
    exact = math.factorial(p) * np.diff(cp, n=p, axis=0)[0]
    np.testing.assert_allclose(out[p, 0, :2], exact, rtol=1e-12, atol=1e-12 * np.abs(exact).max())
    np.testing.assert_allclose(out[0, 0, :2], _de_casteljau(cp, 0.3), rtol=1e-12)


@pytest.mark.parametrize("knots", [[0, 0, 0, 1e-300, 1e-300, 1e-300],
                                   [0, 0, 0, 1e200, 1e200, 1e200]])
def test_knot_spans_that_under_or_overflow_are_refused(knots):
    # used to crash with ZeroDivisionError (or give NaN) in the evaluation
    with pytest.raises(ToolpathError, match="cannot be evaluated in floating point") as info:
        Nurbs([[0, 0], [1, 1], [2, 0]], 2, knots=knots)
    assert info.value.field == "knots"
