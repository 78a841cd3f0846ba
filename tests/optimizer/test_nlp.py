"""The windowed feedrate NLP (kinematic form): geometry pieces, exact integration,
the reference pin and its repair, the fallback, the stop at the end, and limits
of every output profile checked by backward differences on the true curve
(axis_setpoints)."""

from __future__ import annotations

from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from optimizer.baseline import kinematic_baseline
from optimizer.examples import circle, random_nurbs
from optimizer.formats import load_toolpath
from optimizer.limits import AxisLimits, MachineLimits
from optimizer.nlp import (
    NlpOptions,
    NlpStatus,
    _Reference,
    _repair,
    _septic_stop,
    limit_ratios,
    solve_feedrate,
)
from optimizer.nlp_geometry import fit_window_geometry, piecewise_poly
from optimizer.nlp_window import block_matrices, integrate_samples
from optimizer.pipeline import check_limits, first_pass

LINUXCNC_FILES = Path(__file__).resolve().parents[1] / "data" / "linuxcnc"

#: Output profiles must respect every limit to this relative tolerance.
LIMIT_RTOL = 1e-6
T = 250e-6


def test_window_pieces_follow_the_curve():
    curve = random_nurbs(12, seed=3)
    lo, hi = 0.2 * curve.length, 0.3 * curve.length
    geo = fit_window_geometry(curve, lo, hi, 256)
    s = np.random.default_rng(0).uniform(lo, hi, 500)
    exact = curve(curve.arc_length.u_of_s(s))
    # 256 quintic pieces of 1.5 mm over 10 % of the path: positions to 1e-6 mm
    # (measured 2.7e-7 mm)
    assert np.abs(geo(s) - exact).max() < 1e-6
    # the first derivative is the unit tangent (arc-length parametrization)
    assert np.abs(np.linalg.norm(geo(s, nu=1), axis=1) - 1.0).max() < 1e-6


def test_casadi_pieces_match_numpy_and_derivatives():
    curve = circle(30.0)
    geo = fit_window_geometry(curve, 5.0, 60.0, 64)
    s = np.linspace(5.0, 60.0, 301)
    xn = ca.MX.sym("xn", s.size)
    c = ca.MX.sym("c", geo.flat(0).size)
    y = piecewise_poly(c, xn, geo.n_intervals)
    f = ca.Function("f", [xn, c], [y, ca.jacobian(y, xn)])
    val, jac = f((s - geo.s_lo_mm) / geo.h_mm, geo.flat(0))
    np.testing.assert_allclose(np.asarray(val).ravel() + geo.origin_mm[0], geo(s)[:, 0],
                               rtol=0, atol=1e-12)
    # d/dxn = h * dx/ds; the Jacobian is diagonal (one piece per sample)
    jac = np.asarray(ca.DM(jac))
    assert np.count_nonzero(jac - np.diag(np.diag(jac))) == 0
    np.testing.assert_allclose(np.diag(jac) / geo.h_mm, geo(s, nu=1)[:, 0], atol=1e-10)


def test_triple_integrator_is_exact():
    rng = np.random.default_rng(1)
    z0 = np.array([1.0, 20.0, -300.0])
    jerk = rng.uniform(-1e5, 1e5, 5)
    rows = integrate_samples(z0, jerk, 8, T)
    phi, gam = block_matrices(8, T)
    z = z0.copy()
    for b, j in enumerate(jerk):
        z = phi @ z + gam * j
        np.testing.assert_allclose(rows[8 * b + 7], z, rtol=1e-13, atol=1e-9)
    # third backward difference of s is the jerk inside a block
    d3 = np.diff(rows[:8, 0], 3) / T**3
    np.testing.assert_allclose(d3, jerk[0], rtol=1e-6)


def test_septic_stop_lands_at_rest():
    # 0.02 mm left at 0.3 mm/s, braking gently: a monotone 0.1 s stop exists
    seg = _septic_stop(0.02, 0.3, -5.0, 10.0, 400 * T, 400, T)
    assert seg[-1] == pytest.approx(0.02, abs=1e-14)  # the caller then sets s = L exactly
    assert np.diff(np.r_[0.0, seg]).min() >= -1e-15  # monotone up to rounding
    # zero feed and acceleration at the end: the last differences vanish
    assert abs(seg[-1] - seg[-2]) / T < 1e-6


def test_options_validate_block_multiples():
    with pytest.raises(ValueError, match="multiples"):
        NlpOptions(block_samples=16, horizon_samples=1000)
    with pytest.raises(ValueError, match="commit"):
        NlpOptions(horizon_samples=512, commit_samples=1024)


@pytest.fixture(scope="module")
def circle_solution():
    curve = circle(60.0)
    limits = MachineLimits(AxisLimits(2500.0, 25_000.0, 500_000.0),
                           AxisLimits(2000.0, 20_000.0, 400_000.0))
    base = kinematic_baseline(curve, limits)
    fp = first_pass(curve, limits, base).profile
    sol = solve_feedrate(curve, limits, warm_start=fp, controllable=base,
                         options=NlpOptions(horizon_samples=1024, commit_samples=512))
    return curve, limits, base, fp, sol


def test_kinematic_nlp_respects_limits_on_true_setpoints(circle_solution):
    curve, limits, _, _, sol = circle_solution
    assert sol.status is NlpStatus.OK, sol.message
    ratios = limit_ratios(curve, sol.profile, limits)
    assert max(ratios.values()) <= 1.0 + LIMIT_RTOL, ratios
    # and it uses them: the binding limit is reached within the 1e-3 NLP margin
    assert max(ratios.values()) > 0.99


def test_kinematic_nlp_is_rest_to_rest_over_the_whole_segment(circle_solution):
    curve, _, _, _, sol = circle_solution
    s = sol.profile.s_mm
    assert s[0] == 0.0 and s[-1] == curve.length
    assert np.all(np.diff(s) >= -1e-9)
    f = sol.profile.feed_mm_s
    assert f[0] == 0.0 and f[-1] == 0.0
    assert sol.n_windows >= 2 and sol.iterations > 0


def test_kinematic_nlp_between_toppra_and_the_reference(circle_solution):
    _, _, base, fp, sol = circle_solution
    # toppra (no jerk limit) is a lower bound on any jerk-limited profile; the
    # windows end on the reference, and the last one keeps the reference's stop when
    # the solver's is slower (the interior point creeps the last 0.01 mm), so the NLP
    # is never slower than the reference
    assert sol.cycle_time_s >= base.cycle_time_s - 2 * T
    assert sol.cycle_time_s < fp.duration_s
    assert sol.extra["fallback_windows"] <= 1


def test_reference_cubic_reproduces_a_cubic_exactly():
    # samples of a cubic in time: the cubic through any 4 consecutive samples is it
    c = np.array([5.0, 120.0, -3000.0, 2.0e5])  # s, sd, sdd, j at t = 0
    t = T * np.arange(40)

    def s_of(tt):
        return c[0] + c[1] * tt + c[2] * tt**2 / 2 + c[3] * tt**3 / 6

    ref = _Reference.__new__(_Reference)
    ref.T, ref.L, ref.s, ref.n = T, 1e9, s_of(t), t.size
    for m, back in ((10, 0.0), (25, -8 * T)):
        got = ref.states(np.array([m]), back)[0]
        tt = t[m] + back
        want = [s_of(tt), c[1] + c[2] * tt + c[3] * tt**2 / 2, c[2] + c[3] * tt, c[3]]
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)


def test_repair_lands_exactly_with_a_small_jerk_change():
    rng = np.random.default_rng(7)
    z0 = np.array([0.0, 100.0, 500.0])
    jerk = rng.uniform(-1e4, 1e4, 40)
    rows = integrate_samples(z0, jerk, 8, T)
    target = rows[30 * 8 - 1] + np.array([1e-5, 1e-4, 1e-3])  # solver-size residuals
    fixed = _repair(z0, jerk, 30, target, 16, 8, T)
    got = integrate_samples(z0, fixed, 8, T)[30 * 8 - 1]
    np.testing.assert_allclose(got, target, rtol=0, atol=1e-9)
    assert np.array_equal(fixed[:14], jerk[:14])  # only the last 16 blocks change
    assert np.abs(fixed - jerk).max() < 50.0  # mm/s^3, vs limits of 5e5


def test_failed_windows_commit_the_reference():
    # one IPOPT iteration per window never converges: every window falls back,
    # and the output is the reference itself, sample for sample
    curve = circle(20.0)
    limits = MachineLimits()
    base = kinematic_baseline(curve, limits)
    fp = first_pass(curve, limits, base).profile
    sol = solve_feedrate(curve, limits, warm_start=fp, controllable=base,
                         options=NlpOptions(horizon_samples=512, commit_samples=256, max_iter=1))
    assert sol.status is NlpStatus.OK
    assert sol.extra["fallback_windows"] == sol.n_windows
    n = fp.n_samples
    np.testing.assert_array_equal(sol.profile.s_mm[:n], fp.s_mm)
    assert np.all(sol.profile.s_mm[n:] == curve.length)
    assert max(limit_ratios(curve, sol.profile, limits).values()) <= 1.0 + LIMIT_RTOL


def test_sharp_linuxcnc_path_respects_limits():
    # LinuxCNC's G5.2 docs example (nc_files/nurbs): 5.8 mm, curvature up to 2.9 1/mm
    # (the 248 mm star g6_curva_stella_v1 passes the same asserts in about 90 s on
    # the loaded machine: too slow for a unit test)
    path = str(LINUXCNC_FILES / "g5_nurbs-xy.ngc")
    curve = load_toolpath(path).segments[0].curve
    limits = MachineLimits()
    base = kinematic_baseline(curve, limits)
    fp = first_pass(curve, limits, base).profile
    sol = solve_feedrate(curve, limits, warm_start=fp, controllable=base,
                         options=NlpOptions(horizon_samples=1024, commit_samples=512))
    assert sol.status is NlpStatus.OK, sol.message
    assert sol.profile.s_mm[-1] == curve.length and sol.profile.feed_mm_s[-1] == 0.0
    assert max(limit_ratios(curve, sol.profile, limits).values()) <= 1.0 + LIMIT_RTOL
    assert sol.cycle_time_s <= fp.duration_s + (2 + 3) * T  # + the three rest samples


def test_time_limit_returns_a_complete_feasible_profile(circle_solution):
    # out of time before the first window: the rest of the path is the reference,
    # so the pipeline still gets a complete profile within the limits
    curve, limits, base, fp, _ = circle_solution
    sol = solve_feedrate(curve, limits, warm_start=fp, controllable=base, time_limit_s=1e-9,
                         options=NlpOptions(horizon_samples=1024, commit_samples=512))
    assert sol.status is NlpStatus.TIME_LIMIT
    np.testing.assert_array_equal(sol.profile.s_mm[:fp.n_samples], fp.s_mm)
    assert check_limits(curve, sol.profile, limits).ok  # the pipeline's own check
