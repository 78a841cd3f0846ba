"""Exact projection against brute force: dense sampling plus local refinement.

The reference samples every curve at arc-length steps of at most 0.05 mm (or
20,000+ samples), takes *every* sample within (nearest-sample distance + largest
sample spacing) of the point (a KD-tree ball query, so no branch within reach
is skipped), refines each of them by golden-section search on the bracket of its
two neighbours, and keeps the best (domain ends included). Distances must agree
to 1e-9 mm.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from optimizer.geometry.examples import butterfly_curve, circle, random_nurbs
from optimizer.geometry.nurbs import Nurbs
from optimizer.geometry.projection import Projection, project
from optimizer.toolpath.formats import load_toolpath

LINUXCNC_DIR = Path(__file__).resolve().parents[1] / "data" / "linuxcnc"

TOL_MM = 1e-9
_GOLDEN = (np.sqrt(5.0) - 1.0) / 2.0


def brute_force(curve: Nurbs, points: np.ndarray, spacing_mm: float = 0.05):
    """Global minimum distance |q - C(u)| by dense sampling + golden-section refinement."""
    table = curve.arc_length
    n = int(min(400_000, max(20_000, table.length_mm / spacing_mm)))
    us = np.unique(np.concatenate([table.u_of_s(np.linspace(0, table.length_mm, n)),
                                   curve.spans]))
    xs = curve(us)
    h = float(np.max(np.linalg.norm(np.diff(xs, axis=0), axis=1)))
    tree = cKDTree(xs)
    nearest, _ = tree.query(points)
    groups = tree.query_ball_point(points, nearest + h)
    rows = np.repeat(np.arange(points.shape[0]), [len(g) for g in groups])
    idx = np.concatenate([np.asarray(g, dtype=int) for g in groups])
    lo = us[np.maximum(idx - 1, 0)]
    hi = us[np.minimum(idx + 1, us.size - 1)]
    q = points[rows]

    def f(u):
        return np.sum((curve(u) - q) ** 2, axis=1)

    a, b = lo.copy(), hi.copy()
    c, d = b - _GOLDEN * (b - a), a + _GOLDEN * (b - a)
    fc, fd = f(c), f(d)
    for _ in range(70):
        left = fc < fd
        b = np.where(left, d, b)
        a = np.where(left, a, c)
        c_new = np.where(left, b - _GOLDEN * (b - a), d)
        d_new = np.where(left, c, a + _GOLDEN * (b - a))
        f_new = f(np.where(left, c_new, d_new))
        fc, fd = np.where(left, f_new, fd), np.where(left, fc, f_new)
        c, d = c_new, d_new
    cand_u = np.stack([0.5 * (a + b), lo, hi], axis=1)
    cand_d = np.stack([np.sqrt(f(cand_u[:, k])) for k in range(3)], axis=1)
    best = np.full(points.shape[0], np.inf)
    np.minimum.at(best, rows, cand_d.min(axis=1))
    return best


def points_near(curve: Nurbs, rng, n: int, sigma_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """Points scattered normal to the curve and around both ends; also their parameters."""
    u0, u1 = curve.domain
    u = curve.arc_length.u_of_s(rng.uniform(0, curve.length, n))
    pts = curve(u) + curve.normal(u) * rng.normal(0, sigma_mm, (n, 1)) \
        + rng.normal(0, 0.1 * sigma_mm, (n, 2))
    m = max(20, n // 10)
    ends = []
    for ue, sign in ((u0, -1.0), (u1, 1.0)):
        beyond = curve(ue) + sign * curve.tangent(ue) * rng.uniform(0, 3 * sigma_mm, (m, 1))
        ends.append(beyond + rng.normal(0, sigma_mm, (m, 2)))
    u_ends = np.concatenate([np.full(m, u0), np.full(m, u1)])
    return np.vstack([pts, *ends]), np.concatenate([u, u_ends])


def crossing_points(curve: Nurbs, min_gap_mm: float = 5.0) -> np.ndarray:
    """Approximate self-intersections: samples close in space but far apart along the curve."""
    table = curve.arc_length
    s = np.linspace(0, table.length_mm, int(table.length_mm / 0.5) + 2)
    xs = curve(table.u_of_s(s))
    pairs = cKDTree(xs).query_pairs(0.5, output_type="ndarray")
    far = np.abs(s[pairs[:, 0]] - s[pairs[:, 1]]) > min_gap_mm
    return xs[pairs[far, 0]]


def assert_matches_brute_force(curve, pts, u_ref=None):
    pr = curve.project(pts, u_ref=u_ref)
    ref = brute_force(curve, pts)
    err = np.abs(np.abs(pr.distance) - ref)
    assert np.max(err) <= TOL_MM, f"worst {np.max(err):.3e} mm at {pts[np.argmax(err)]}"
    # the reported foot and distance are consistent
    np.testing.assert_allclose(curve(pr.u), pr.foot, rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(pts - pr.foot, axis=1), np.abs(pr.distance),
                               atol=1e-12)
    return pr


@pytest.mark.parametrize("seed", range(6))
def test_random_rational_curves_match_brute_force(seed):
    rng = np.random.default_rng(seed)
    degree = [1, 2, 3, 3, 4, 5][seed]
    curve = random_nurbs(int(rng.integers(degree + 2, 16)), seed=seed, degree=degree,
                         weight_range=(0.2, 5.0) if seed % 2 else None)
    pts, u = points_near(curve, rng, 1000, sigma_mm=5.0)
    pr_global = assert_matches_brute_force(curve, pts)
    pr_local = assert_matches_brute_force(curve, pts, u_ref=u)
    np.testing.assert_allclose(np.abs(pr_local.distance), np.abs(pr_global.distance),
                               atol=TOL_MM)
    # a wrong reference parameter (the opposite end of the curve) changes nothing
    u0, u1 = curve.domain
    pr_wrong = curve.project(pts, u_ref=u1 + u0 - u)
    np.testing.assert_allclose(np.abs(pr_wrong.distance), np.abs(pr_global.distance),
                               atol=TOL_MM)


def test_points_near_self_intersections_of_the_butterfly():
    curve = butterfly_curve()
    rng = np.random.default_rng(21)
    crossings = crossing_points(curve)
    assert crossings.shape[0] > 10
    pick = crossings[rng.integers(0, crossings.shape[0], 1500)]
    pts = pick + rng.normal(0, 0.3, pick.shape)
    # seed with the parameter of the *other* branch half of the time
    u_ref = curve.project(pick).u
    assert_matches_brute_force(curve, pts, u_ref=u_ref)
    assert_matches_brute_force(curve, pts)


def test_self_intersections_of_random_curves():
    rng = np.random.default_rng(22)
    checked = 0
    for seed in range(40, 46):
        curve = random_nurbs(14, seed=seed, weight_range=(0.3, 3.0))
        crossings = crossing_points(curve)
        if crossings.shape[0] == 0:
            continue
        pick = crossings[rng.integers(0, crossings.shape[0], 300)]
        pts = pick + rng.normal(0, 0.5, pick.shape)
        assert_matches_brute_force(curve, pts)
        checked += pts.shape[0]
    assert checked >= 900


def test_end_points_project_onto_clamped_ends():
    curve = Nurbs([[0, 0], [100, 0], [200, 100], [300, 100]], degree=3)
    pts = np.array([[-10.0, 0.0], [-10.0, 5.0], [-10.0, -5.0], [310.0, 100.0], [305, 90]])
    pr = assert_matches_brute_force(curve, pts)
    np.testing.assert_array_equal(pr.u, [0.0, 0.0, 0.0, 1.0, 1.0])
    np.testing.assert_allclose(np.abs(pr.distance[:3]), [10.0, np.hypot(10, 5), np.hypot(10, 5)])
    # left of the start (+y) is the +normal side of a curve leaving along +x
    assert pr.distance[1] > 0 > pr.distance[2]


def test_sign_follows_the_normal_and_single_point_shapes():
    c = circle(10.0, (50.0, 50.0))  # counterclockwise: the normal points inwards
    inside, outside = c.project(np.array([52.0, 50.0])), c.project(np.array([65.0, 50.0]))
    assert isinstance(inside, Projection) and isinstance(inside.u, float)
    assert inside.foot.shape == (2,)
    assert inside.distance == pytest.approx(8.0, abs=1e-12)
    assert outside.distance == pytest.approx(-5.0, abs=1e-12)
    assert outside.u == pytest.approx(0.0, abs=1e-12) or outside.u == pytest.approx(1.0)
    rng = np.random.default_rng(3)
    u = rng.uniform(0, 1, 2000)
    offset = rng.uniform(-5, 5, 2000)
    pts = c(u) + c.normal(u) * offset[:, None]
    pr = project(c, pts, u_ref=u)
    np.testing.assert_allclose(pr.distance, offset, atol=1e-9)
    np.testing.assert_allclose(c(pr.u), c(u), atol=1e-9)


def test_points_on_the_curve_have_zero_distance():
    curve = random_nurbs(10, seed=5, weight_range=(0.5, 2.0))
    u = np.random.default_rng(5).uniform(0, 1, 1000)
    pr = curve.project(curve(u), u_ref=u)
    assert np.max(np.abs(pr.distance)) < 1e-9


def linuxcnc_segments():
    files = sorted(LINUXCNC_DIR.glob("*.ngc"))
    assert len(files) == 14, f"expected the 14 shared LinuxCNC files in {LINUXCNC_DIR}"
    for path in files:
        program = load_toolpath(path)
        for i, segment in enumerate(program.segments):
            yield f"{path.name}[{i}]", segment.curve


def test_every_segment_of_every_linuxcnc_file_matches_brute_force():
    rng = np.random.default_rng(2026)
    total = 0
    for name, curve in linuxcnc_segments():
        sigma = max(0.01 * curve.length, 0.01)
        pts, u = points_near(curve, rng, 150, sigma_mm=sigma)
        pr = curve.project(pts, u_ref=u)
        ref = brute_force(curve, pts)
        err = np.max(np.abs(np.abs(pr.distance) - ref))
        assert err <= TOL_MM, f"{name}: worst {err:.3e} mm"
        total += pts.shape[0]
    assert total >= 5000


def test_three_d_curve_distance_is_unsigned_and_exact():
    rng = np.random.default_rng(30)
    cp = rng.uniform(0, 300, (10, 3))
    curve = Nurbs(cp, 3, rng.uniform(0.5, 2.0, 10))
    u = rng.uniform(0, 1, 800)
    pts = curve(u) + rng.normal(0, 3.0, (800, 3))
    pr = curve.project(pts, u_ref=u)
    assert np.all(pr.distance >= 0)
    np.testing.assert_allclose(pr.distance, brute_force(curve, pts), rtol=0, atol=TOL_MM)


def test_curves_and_their_indexes_pickle():
    import pickle

    curve = random_nurbs(10, seed=3, weight_range=(0.5, 2.0))
    pts = curve(np.linspace(0, 1, 50)) + 1.0
    before = curve.project(pts).distance
    clone = pickle.loads(pickle.dumps(curve))
    np.testing.assert_array_equal(clone.project(pts).distance, before)
    assert clone.length == curve.length


def test_points_near_centers_of_curvature():
    # the distance is nearly flat along the curve there: the hardest case for a leaf search
    rng = np.random.default_rng(31)
    for curve in (butterfly_curve(), random_nurbs(14, seed=3, weight_range=(0.2, 5.0))):
        u = rng.uniform(0, 1, 20_000)
        g = curve.geometry(u)
        radius = 1 / np.abs(g.curvature_1_mm)
        sel = np.flatnonzero(radius < 60)[:800]
        centers = g.point[sel] + g.normal[sel] / g.curvature_1_mm[sel, None]
        pts = centers + rng.normal(0, 0.05, centers.shape) * radius[sel, None]
        assert_matches_brute_force(curve, pts, u_ref=u[sel])


def test_zero_speed_point_and_window_option():
    curve = Nurbs([[0, 0], [0, 0], [100, 0], [100, 100], [200, 100]], degree=3)
    rng = np.random.default_rng(32)
    pts = rng.uniform(-20, 220, (1000, 2))
    pr = assert_matches_brute_force(curve, pts)
    narrow = curve.project(pts, u_ref=np.full(1000, 0.5), window_u=1e-6)
    np.testing.assert_allclose(narrow.distance, pr.distance, atol=TOL_MM)
    # left of the start (which leaves along +x) is the +normal side
    assert curve.project(np.array([-1.0, 1.0])).distance > 0


def test_points_just_after_a_zero_speed_start_of_a_closed_curve():
    """g5_trident starts on a doubled control point (C' = 0) and ends where it starts.
    Newton seeded at the start had no derivative to follow and the search settled on
    the end branch, 0.36 mm away instead of 2 um (found through bench_optimize)."""
    curve = load_toolpath(LINUXCNC_DIR / "g5_trident-xy.ngc").segments[0].curve
    assert np.allclose(curve(curve.domain[0]), curve(curve.domain[1]))
    s = np.linspace(1e-4, 0.02, 200) * curve.length
    u = curve.arc_length.u_of_s(s)
    g = curve.geometry(u)
    offsets = np.linspace(-3e-3, 3e-3, s.size)[:, None] * curve.length
    pts = np.asarray(curve(u))[:, :2] + offsets * np.asarray(g.normal)[:, :2]
    pr = assert_matches_brute_force(curve, pts, u_ref=u)
    assert np.all(pr.u < 0.5 * (curve.domain[0] + curve.domain[1]))   # the start branch


def _brute_force_on(curve: Nurbs, q: np.ndarray, lo: float, hi: float) -> float:
    """Minimum distance from q to C([lo, hi]): dense samples, then golden section."""
    us = np.linspace(lo, hi, 20_001)
    d = np.linalg.norm(curve(us) - q, axis=1)
    k = int(np.argmin(d))
    a, b = us[max(k - 1, 0)], us[min(k + 1, us.size - 1)]
    for _ in range(80):
        c, e = b - _GOLDEN * (b - a), a + _GOLDEN * (b - a)
        if np.linalg.norm(curve(c) - q) < np.linalg.norm(curve(e) - q):
            b = e
        else:
            a = c
    return float(min(np.linalg.norm(curve(0.5 * (a + b)) - q), d[0], d[-1]))


def test_within_u_keeps_the_reference_branch_at_self_intersections():
    """Near a crossing of the butterfly a point 0.3 mm off one branch can be nearer the
    other; within_u measures the distance to the reference's own branch."""
    curve = butterfly_curve()
    table = curve.arc_length
    rng = np.random.default_rng(23)
    s = np.linspace(0, table.length_mm, int(table.length_mm / 0.5) + 2)
    xs = curve(table.u_of_s(s))
    pairs = cKDTree(xs).query_pairs(0.5, output_type="ndarray")
    pairs = pairs[np.abs(s[pairs[:, 0]] - s[pairs[:, 1]]) > 5.0]
    pick = pairs[rng.integers(0, pairs.shape[0], 120), 0]
    s_ref = s[pick]
    pts = xs[pick] + rng.normal(0, 0.3, (pick.size, 2))
    lo = table.u_of_s(np.clip(s_ref - 2.0, 0, table.length_mm))
    hi = table.u_of_s(np.clip(s_ref + 2.0, 0, table.length_mm))
    u_ref = table.u_of_s(s_ref)
    branch = curve.project(pts, u_ref=u_ref, within_u=(lo, hi))
    whole = curve.project(pts, u_ref=u_ref)
    assert np.all((branch.u >= lo) & (branch.u <= hi))
    assert np.all(np.abs(branch.distance) >= np.abs(whole.distance) - 1e-12)
    assert np.sum(np.abs(branch.distance) > np.abs(whole.distance) + 1e-3) >= 10
    ref = np.array([_brute_force_on(curve, q, a, b) for q, a, b in zip(pts, lo, hi,
                                                                        strict=True)])
    np.testing.assert_allclose(np.abs(branch.distance), ref, atol=1e-9)
    with pytest.raises(ValueError, match="within_u"):
        curve.project(pts[:2], within_u=(hi[:2], lo[:2]))


def test_within_u_outside_the_domain_or_not_finite_is_refused():
    curve = circle(10.0)
    q = np.array([[0.0, 12.0]])
    with pytest.raises(ValueError, match="outside the domain"):
        curve.project(q, u_ref=0.25, within_u=([2.0], [3.0]))
    with pytest.raises(ValueError, match="finite"):
        curve.project(q, within_u=([np.nan], [0.5]))
    # bounds reaching past the ends are clipped to the domain
    pr = curve.project(q, u_ref=0.25, within_u=([-1.0], [0.5]))
    assert 0.0 <= pr.u[0] <= 0.5 and pr.distance[0] == pytest.approx(-2.0)
