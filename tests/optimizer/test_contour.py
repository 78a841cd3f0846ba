"""The second-order contour-error estimate against exact geometry.

Reference for the exact contour error here is an independent brute force:
nearest of dense arc-length samples (0.02 mm apart), then Newton on
``|C(u) - p|^2``; signed positive on the normal side.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from models.constants import WORK_AREA_MM
from optimizer.geometry.examples import circle
from optimizer.geometry.nurbs import Nurbs
from optimizer.planning.contour import (
    PredictedErrors,
    contour_error_estimate,
    estimate_along,
    predict_errors,
)
from optimizer.planning.profile import profile_from_feed_table
from optimizer.toolpath.formats import load_toolpath

LINUXCNC = Path(__file__).resolve().parents[1] / "data" / "linuxcnc"
FILES = ["g6_curva_farfalla_v1.ngc", "g6_curva_stella_v1.ngc", "g6_curva_chitarra_v1.ngc",
         "g5_butterfly-xy.ngc"]


def exact_signed_distance(curve: Nurbs, points: np.ndarray, step_mm: float = 0.02):
    s = np.linspace(0.0, curve.length, int(curve.length / step_mm) + 2)
    u_s = curve.arc_length.u_of_s(s)
    tree = cKDTree(curve(u_s))
    _, i = tree.query(points)
    u = u_s[i]
    u0, u1 = curve.domain
    for _ in range(12):
        d = curve.derivatives(u, order=2)
        r = d[0] - points
        g = np.einsum("ij,ij->i", r, d[1])
        h = np.einsum("ij,ij->i", d[1], d[1]) + np.einsum("ij,ij->i", r, d[2])
        u = np.clip(u - g / np.where(h > 0, h, np.inf), u0, u1)
    foot = curve(u)
    dist = np.linalg.norm(points - foot, axis=1)
    side = np.sign(np.einsum("ij,ij->i", points - foot, curve.normal(u)))
    return side * dist


def test_exact_on_a_circle_for_any_error():
    # The osculating circle of a circle is the circle: the estimate is exact.
    rng = np.random.default_rng(1)
    c = circle(40.0)
    u = rng.uniform(*c.domain, 500)
    r = c(u)
    e = rng.uniform(-3, 3, (500, 2))
    p = r - e
    exact = 40.0 - np.linalg.norm(p, axis=1)  # circle is CCW: inside = normal side
    np.testing.assert_allclose(estimate_along(c, u, e), exact, atol=1e-9)


def test_rationalized_form_matches_the_textbook_form_and_the_line_limit():
    rng = np.random.default_rng(2)
    n = 1000
    phi = rng.uniform(0, 2 * np.pi, n)
    t = np.column_stack([np.cos(phi), np.sin(phi)])
    nrm = np.column_stack([-t[:, 1], t[:, 0]])
    e = rng.uniform(-3, 3, (n, 2))
    k = rng.uniform(-0.2, 0.2, n)
    e_t = np.einsum("ij,ij->i", e, t)
    e_n = np.einsum("ij,ij->i", e, nrm)
    textbook = (1 - np.sqrt((1 + k * e_n) ** 2 + (k * e_t) ** 2)) / k
    est = contour_error_estimate(e, t, nrm, k)
    np.testing.assert_allclose(est, textbook, rtol=1e-9, atol=1e-9)  # textbook cancels
    # kappa -> 0: distance to the tangent line, no cancellation
    tiny = contour_error_estimate(e, t, nrm, np.full(n, 1e-14))
    np.testing.assert_allclose(tiny, -e_n, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(contour_error_estimate(e, t, nrm, np.zeros(n)), -e_n)


@pytest.mark.parametrize("name", FILES)
def test_estimate_against_exact_on_linuxcnc_paths(name):
    """Following errors up to 3 mm on the LinuxCNC paths scaled to a 1000 mm box.

    Errors are mostly tangential (lag) as on a servo axis: 0..3 mm along -t plus
    up to 0.3 mm normal. Bound: the median relative error of the estimate is
    below 1 %, and 95 % of samples are within 5 % or 2 um.
    """
    rng = np.random.default_rng(3)
    program = load_toolpath(LINUXCNC / name)
    rel, absd = [], []
    for seg in program.segments:
        c = _scale_like(program, seg.curve)  # the whole program by one factor
        s = rng.uniform(0.02, 0.98, 400) * c.length
        u = c.arc_length.u_of_s(s)
        t = c.tangent(u)
        nrm = c.normal(u)
        e = t * rng.uniform(0, 3, (400, 1)) + nrm * rng.uniform(-0.3, 0.3, (400, 1))
        p = c(u) - e
        est = estimate_along(c, u, e)
        exact = exact_signed_distance(c, p)
        absd.append(np.abs(est - exact))
        rel.append(np.abs(est - exact) / np.maximum(np.abs(exact), 1e-3))
    absd_a, rel_a = np.concatenate(absd), np.concatenate(rel)
    assert np.median(rel_a) < 0.01
    assert np.mean((rel_a < 0.05) | (absd_a < 2e-3)) >= 0.95


def _scale_like(program, curve: Nurbs, extent_mm: float = 1000.0) -> Nurbs:
    pts = np.vstack([s.curve(np.linspace(*s.curve.domain, 2000)) for s in program.segments])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    k = extent_mm / float((hi - lo).max())
    centre = np.full(2, 0.5 * sum(WORK_AREA_MM))
    cp = (curve.control_points[:, :2] - 0.5 * (lo + hi)) * k + centre
    return Nurbs(cp, curve.degree, curve.weights, curve.knots)


class _LagModel:
    """A first-order servo lag ``e[k] = a e[k-1] + b v[k]`` per axis (a real, tiny model)."""

    def __init__(self, a: float, b: float) -> None:
        self.a, self.b = a, b

    def simulate(self, u, y_init=None):
        from scipy.signal import lfilter

        return lfilter([self.b], [1.0, -self.a], np.asarray(u, dtype=float))


class _Machine:
    def __init__(self) -> None:
        self.x = _LagModel(0.99, 2.5e-6)
        self.y = _LagModel(0.98, 5e-6)


def test_predict_errors_uses_the_velocity_demand_and_the_estimate():
    c = circle(100.0)
    prof = profile_from_feed_table(np.array([0, 50, c.length - 50, c.length]),
                                   np.array([0, 500, 500, 0.0]))
    pred = predict_errors(c, prof, _Machine())
    assert isinstance(pred, PredictedErrors)
    assert pred.contour_mm.shape == (prof.n_samples,)
    # on a circle the estimate is exact: |p| = 100 - contour
    from optimizer.planning.profile import axis_setpoints

    sp = axis_setpoints(c, prof)
    p = sp.position_mm - np.column_stack([pred.ex_mm, pred.ey_mm])
    np.testing.assert_allclose(pred.contour_mm, 100.0 - np.linalg.norm(p, axis=1), atol=1e-9)
    assert pred.max_contour_error_mm == pytest.approx(np.abs(pred.contour_mm).max())
    back = PredictedErrors.from_dict(pred.to_dict())
    np.testing.assert_array_equal(back.contour_mm, pred.contour_mm)


def test_actual_errors_on_the_twin_are_exact():
    from models.twin import MachineParams, simulate_machine
    from optimizer.planning.contour import actual_errors
    from optimizer.planning.profile import axis_setpoints

    c = circle(40.0)
    prof = profile_from_feed_table(np.array([0, 40, c.length - 40, c.length]),
                                   np.array([0, 800, 800, 0.0]))
    sp = axis_setpoints(c, prof)
    run = simulate_machine(MachineParams.default(), sp.x_mm, sp.y_mm, seed=0)
    act = actual_errors(c, prof, run.x_mm, run.y_mm)
    p = np.column_stack([run.x_mm, run.y_mm])
    np.testing.assert_allclose(act.contour_mm, 40.0 - np.linalg.norm(p, axis=1), atol=1e-9)
    np.testing.assert_allclose(act.ex_mm, sp.x_mm - run.x_mm, atol=0)
    assert act.max_contour_error_mm > 0


def test_actual_errors_stay_on_the_reference_branch_where_the_butterfly_crosses_itself():
    """At full limits the butterfly's contour error reaches 0.35 mm; next to its
    self-crossings the actual point can be nearer the other branch. The exact error is
    measured on the reference's branch, so it follows the closed-form estimate from the
    true following errors there instead of jumping sign for a sample."""
    from models.twin import MachineParams, simulate_machine
    from optimizer.geometry.examples import butterfly_curve
    from optimizer.planning.contour import actual_errors
    from optimizer.planning.limits import MachineLimits
    from optimizer.planning.pipeline import jerk_limited_profile
    from optimizer.planning.profile import axis_setpoints

    c = butterfly_curve()
    prof = jerk_limited_profile(c, MachineLimits()).profile
    sp = axis_setpoints(c, prof)
    run = simulate_machine(MachineParams.default(), sp.x_mm, sp.y_mm, seed=0)
    act = actual_errors(c, prof, run.x_mm, run.y_mm)
    e = np.column_stack([act.ex_mm, act.ey_mm])
    est = estimate_along(c, sp.u, e)
    whole = c.project(np.column_stack([run.x_mm, run.y_mm]), u_ref=sp.u).distance
    assert act.max_contour_error_mm > 0.2
    jumps = np.abs(np.abs(whole) - np.abs(act.contour_mm))
    assert jumps.max() > 0.05              # the whole-curve distance does jump
    assert np.max(np.abs(est - act.contour_mm)) < 0.001   # measured 0.11 um


def test_zero_speed_cusp_limit():
    e = np.array([[0.3, -0.4], [0.3, -0.4]])
    t = np.array([[1.0, 0.0], [1.0, 0.0]])
    n = np.array([[0.0, 1.0], [0.0, 1.0]])
    est = contour_error_estimate(e, t, n, np.array([np.inf, -np.inf]))
    np.testing.assert_allclose(est, [-0.5, 0.5])
    big = contour_error_estimate(e, t, n, np.array([1e12, -1e12]))
    np.testing.assert_allclose(big, est, atol=1e-9)


def test_actual_errors_follow_a_tool_lagging_along_a_hairpin():
    """A 0.4 mm hairpin run with the actual point = the reference 30 ms earlier: the tool is
    on the path, 3 mm of arc behind; the branch window reaches back in time to find it."""
    from optimizer.planning.contour import actual_errors
    from optimizer.planning.profile import TimedProfile, axis_setpoints

    cp = np.array([(0, 0), (5, 0), (10, 0), (10.4, 0.2), (10, 0.4), (5, 0.4), (0, 0.4)], float)
    knots = np.concatenate([[0.0] * 4, np.linspace(0, 1, 5)[1:-1], [1.0] * 4])
    c = Nurbs(cp, 3, None, knots)
    T = 250e-6
    prof = TimedProfile(T, np.minimum(100.0 * np.arange(0, c.length / 100.0 + 0.05, T), c.length))
    sp = axis_setpoints(c, prof)
    d = int(round(0.03 / T))
    act = np.vstack([np.repeat(sp.position_mm[:1], d, 0), sp.position_mm[:-d]])
    ae = actual_errors(c, prof, act[:, 0], act[:, 1])
    assert np.max(np.hypot(ae.ex_mm, ae.ey_mm)) > 2.9
    assert np.max(np.abs(ae.contour_mm)) < 1e-9
