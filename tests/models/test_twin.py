"""The twin's physics, pinned by measurements made the way they are made on the stand.

Figures (issue 3 "Done when"): breakaway 0.5 A +/- 10 %, viscous droop at
2000 mm/s 15..25 % below the 100..500 mm/s line, a 12 mm residual cogging
period at 5 mm/s, no creep at rest, the 9 A current limit, X != Y, seed
determinism, and a 100 mm circle at 50 mm/s below 10 um with visible quadrant
glitches.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from models.constants import COMMAND_PERIOD_S
from models.traces import following_error
from models.twin import MachineParams, simulate_axis, simulate_axis_current, simulate_machine
from models.twin.characterize import (
    breakaway_current,
    cogging_map,
    constant_velocity_reference,
    friction_map,
)

T = COMMAND_PERIOD_S
PARAMS = MachineParams.default()
AXES = {"x": PARAMS.x, "y": PARAMS.y}


@pytest.mark.parametrize("axis", ["x", "y"])
@pytest.mark.parametrize("direction", [1, -1])
@pytest.mark.parametrize("x0_mm", [0.0, 4.0, 8.0])
def test_breakaway_current_is_half_an_amp(axis: str, direction: int, x0_mm: float) -> None:
    # slow open-loop current ramp from rest; tolerance 10 % (issue 3)
    i_break = breakaway_current(AXES[axis], direction, x0_mm=x0_mm)
    assert 0.45 <= i_break <= 0.55


@pytest.mark.parametrize("axis", ["x", "y"])
@pytest.mark.parametrize("direction", [1, -1])
def test_friction_at_2000_mm_s_droops_20_percent_below_linear(axis: str, direction: int) -> None:
    ax = AXES[axis]
    v_lin = direction * np.linspace(100.0, 500.0, 6)
    fm = friction_map(ax, np.concatenate([v_lin, [direction * 2000.0]]))
    slope, offset = np.polyfit(v_lin, fm.current_a[:-1], 1)
    # the 100..500 range is linear: residual of the fit below 2 mA
    assert np.max(np.abs(np.polyval([slope, offset], v_lin) - fm.current_a[:-1])) < 2e-3
    linear_2000 = np.polyval([slope, offset], direction * 2000.0)
    droop = 1.0 - fm.current_a[-1] / linear_2000
    assert 0.15 <= droop <= 0.25


@pytest.mark.parametrize("axis", ["x", "y"])
def test_friction_map_has_breakaway_level_stribeck_dip_and_matches_model(axis: str) -> None:
    ax = AXES[axis]
    fm = friction_map(ax)
    v, cur = fm.velocity_mm_s, fm.current_a
    assert v.shape == (50,)
    assert v.min() == pytest.approx(-2000.0) and v.max() == pytest.approx(2000.0)
    # measured on the running twin, equal to the friction curve plus the bias force (5 mA)
    model = ax.friction_current_a(v) - ax.bias_force_a
    assert np.max(np.abs(cur - model)) < 5e-3
    for s in (1, -1):
        side = np.sign(v) == s
        vs, cs = np.abs(v[side]), np.abs(cur[side])
        slow = cs[np.argmin(vs)]           # 0.1 mm/s: about the static level
        dip = cs[(vs > 5) & (vs < 60)].min()
        assert 0.45 < slow < 0.55
        assert dip < slow - 0.08           # Stribeck dip
        assert cs[np.argmax(vs)] > slow    # viscous rise at 2000 mm/s


@pytest.mark.parametrize("axis", ["x", "y"])
def test_constant_velocity_at_5_mm_s_shows_12_mm_residual_cogging(axis: str) -> None:
    ax = AXES[axis]
    cm = cogging_map(ax, velocity_mm_s=5.0, length_mm=36.0)
    x = cm.position_mm
    assert np.all(np.diff(x) >= -2e-5)     # smooth forward motion, no stick-slip
    grid = np.linspace(x.min(), x.min() + 36.0, 4096, endpoint=False)

    def spectrum(current: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        c = np.interp(grid, x, current)
        amp = np.abs(np.fft.rfft(c - c.mean())) * 2.0 / grid.size
        return np.fft.rfftfreq(grid.size, grid[1] - grid[0]), amp

    freq, amp = spectrum(cm.loop_current_a)
    k = int(np.argmax(amp))
    assert 1.0 / freq[k] == pytest.approx(12.0, rel=0.02)
    # residual: mostly compensated (well below the raw amplitude) but clearly present
    assert 0.05 * ax.cogging_amplitude_a < amp[k] < 0.3 * ax.cogging_amplitude_a
    # the motor current itself carries the whole 12 mm cogging
    freq, amp_total = spectrum(cm.current_a)
    k = int(np.argmax(amp_total))
    assert 1.0 / freq[k] == pytest.approx(12.0, rel=0.02)
    assert amp_total[k] == pytest.approx(ax.cogging_amplitude_a, rel=0.1)


@pytest.mark.parametrize("axis", ["x", "y"])
@pytest.mark.parametrize("fraction", [0.8, -0.8, 0.3])
def test_no_creep_at_rest_under_force_below_breakaway(axis: str, fraction: float) -> None:
    ax = AXES[axis]
    n = int(3.0 / T)                       # 3 s at a constant force
    run = simulate_axis_current(ax, np.full(n, fraction * ax.static_friction_a), x0_mm=6.0)
    assert np.max(np.abs(run.position_true_mm - 6.0)) < 1e-5      # < 0.01 um
    assert np.all(run.velocity_mm_s == 0.0)


@pytest.mark.parametrize("axis", ["x", "y"])
def test_closed_loop_holds_position_without_hunting(axis: str) -> None:
    run = simulate_axis(AXES[axis], np.full(int(2.0 / T), 100.0))
    assert np.max(np.abs(run.position_true_mm - 100.0)) < 1e-5
    # measured position only shows encoder noise: a few counts
    assert np.max(np.abs(run.position_mm - 100.0)) < 6e-5


def test_soft_drive_shows_stick_slip_and_stiff_drive_does_not() -> None:
    # a weak P-only velocity loop is a spring pulling the carriage: on the
    # Stribeck curve it must stick (v exactly 0) and slip in bursts
    soft = dataclasses.replace(
        PARAMS.x, velocity_loop_bandwidth_hz=3.0, velocity_integral_time_s=1e3,
        position_gain_1_s=300.0, velocity_feedforward=0.0, acceleration_feedforward=0.0,
        cogging_amplitude_a=0.0, cogging_harmonic2_a=0.0)
    ref, k0 = constant_velocity_reference(4.0, 8.0)
    v = simulate_axis(soft, ref).velocity_mm_s[k0 + int(2.0 / T):]
    assert 0.2 < np.mean(v == 0.0) < 0.9
    assert v.max() > 3.0 * 4.0
    v = simulate_axis(PARAMS.x, ref).velocity_mm_s[k0 + int(1.0 / T):]
    assert np.mean(v == 0.0) == 0.0
    assert np.max(np.abs(v - 4.0)) < 0.5


@pytest.mark.parametrize("command_a", [12.0, -15.0])
def test_current_saturates_at_9_a(command_a: float) -> None:
    run = simulate_axis_current(PARAMS.x, np.full(400, command_a))
    assert np.max(np.abs(run.current_a)) <= 9.0 + 1e-12
    assert np.abs(run.current_a[-1]) == pytest.approx(9.0, abs=1e-6)
    assert np.all(np.abs(run.current_command_a) <= 9.0)


def test_current_loop_is_a_first_order_lag() -> None:
    ax = dataclasses.replace(PARAMS.x, cogging_amplitude_a=0.0, cogging_harmonic2_a=0.0,
                             current_noise_a=0.0)
    cmd = np.zeros(40)
    cmd[10:] = 1.0
    cur = simulate_axis_current(ax, cmd).current_a
    tau = 1.0 / (2.0 * np.pi * ax.current_loop_bandwidth_hz)
    k = np.arange(1, 6)
    np.testing.assert_allclose(cur[10 + k], 1.0 - np.exp(-k * T / tau), rtol=1e-9)


def _circle(radius_mm: float = 100.0, speed_mm_s: float = 50.0, ramp_s: float = 0.5):
    revolutions = 1.1
    n = int((revolutions * 2 * np.pi * radius_mm / speed_mm_s + ramp_s) / T)
    t = np.arange(n) * T
    v = np.where(t < ramp_s, speed_mm_s * 0.5 * (1 - np.cos(np.pi * np.minimum(t, ramp_s)
                                                            / ramp_s)), speed_mm_s)
    s = np.concatenate([[0.0], np.cumsum(v[1:]) * T])
    theta = s / radius_mm - np.pi / 2 + 0.3
    return (600 + radius_mm * np.cos(theta), 600 + radius_mm * np.sin(theta), t > ramp_s + 0.2)


def test_circle_100_mm_at_50_mm_s_stays_below_10_um_with_quadrant_glitches() -> None:
    """The ballbar picture: a lag-mismatch ellipse plus friction glitches at reversals."""
    x_ref, y_ref, steady = _circle()
    run = simulate_machine(PARAMS, x_ref, y_ref, seed=3)
    # exact contour error of a circle: | |p - c| - R |
    radial = (np.hypot(run.x_mm - 600.0, run.y_mm - 600.0) - 100.0)[steady]
    assert np.abs(radial).max() < 10e-3
    theta = np.arctan2(y_ref - 600.0, x_ref - 600.0)[steady]
    # smooth part: harmonics 0..4 of the angle; the ellipse is the sin(2 theta) term,
    # of amplitude (lag_y - lag_x) v / 2 with lag = (1 - k_vff) / Kv
    basis = np.column_stack([np.ones_like(theta)] + [f(k * theta) for k in range(1, 5)
                                                     for f in (np.cos, np.sin)])
    coef = np.linalg.lstsq(basis, radial, rcond=None)[0]
    lag = [(1 - a.velocity_feedforward) / a.position_gain_1_s for a in (PARAMS.x, PARAMS.y)]
    assert abs(coef[4]) == pytest.approx((lag[1] - lag[0]) * 50.0 / 2, rel=0.15)
    residual = radial - basis @ coef
    near_any = np.zeros(theta.size, dtype=bool)
    for reversal in (0.0, np.pi / 2, np.pi, -np.pi / 2):   # one axis reverses there
        near = np.abs(np.angle(np.exp(1j * (theta - reversal)))) < 0.05
        assert near.any()
        near_any |= near
        assert residual[near].max() > 1e-3                  # a glitch of over 1 um
    assert np.abs(residual[~near_any]).max() < 0.3e-3        # and smooth elsewhere


def test_following_error_at_2500_mm_s_is_a_velocity_lag_of_a_few_mm() -> None:
    ref, k0 = constant_velocity_reference(2500.0, 0.1, accel_mm_s2=25000.0)
    run = simulate_machine(PARAMS, ref, ref)
    ex = following_error(ref, run.x_mm)[k0 + 200:]
    ey = following_error(ref, run.y_mm)[k0 + 200:]
    for e in (ex, ey):
        assert 0.5 < e.mean() < 3.5
        assert np.ptp(e) < 0.05           # steady: lag, not oscillation
    # the steady lag is (1 - k_vff) / Kv plus one command period of interpolation delay;
    # X and Y are tuned apart (0.75 vs 1.0 ms)
    for e, a in ((ex, PARAMS.x), (ey, PARAMS.y)):
        lag_s = (1 - a.velocity_feedforward) / a.position_gain_1_s + COMMAND_PERIOD_S
        assert e.mean() == pytest.approx(lag_s * 2500.0, rel=0.02)
    assert 0.4 < ey.mean() - ex.mean() < 0.8


def test_x_and_y_axes_differ() -> None:
    assert PARAMS.x != PARAMS.y
    differ = {f.name for f in dataclasses.fields(PARAMS.x)
              if getattr(PARAMS.x, f.name) != getattr(PARAMS.y, f.name)}
    assert {"friction_asymmetry", "coulomb_friction_a", "position_gain_1_s",
            "velocity_loop_bandwidth_hz"} <= differ
    t = np.arange(4000) * T
    ref = 300.0 * (1 - np.cos(2 * np.pi * 2.0 * t))
    run = simulate_machine(PARAMS, ref, ref)
    assert np.max(np.abs(run.x_mm - run.y_mm)) > 0.05


def test_runs_are_deterministic_for_a_seed() -> None:
    rng = np.random.default_rng(7)
    t = np.arange(6000) * T
    xr = 50 * np.sin(2 * np.pi * 1.5 * t) ** 2 + rng.uniform(0, 1)
    yr = 80 * np.sin(2 * np.pi * 1.0 * t) ** 2
    a = simulate_machine(PARAMS, xr, yr, seed=11)
    b = simulate_machine(PARAMS, xr, yr, seed=11)
    c = simulate_machine(PARAMS, xr, yr, seed=12)
    for name in ("x_mm", "y_mm", "current_x_a", "current_y_a"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert not np.array_equal(a.x_mm, c.x_mm)
    assert a.machine_fingerprint == PARAMS.fingerprint()


def test_measured_position_is_quantized_to_the_encoder_resolution() -> None:
    t = np.arange(2000) * T
    run = simulate_axis(PARAMS.x, 5.0 * t ** 2)
    counts = run.position_mm / PARAMS.x.encoder_resolution_mm
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-6)
    assert np.max(np.abs(run.position_mm - run.position_true_mm)) < 1e-4


def test_linear_interpolation_delays_the_commands_by_one_period() -> None:
    # linear: the servo sees r[k-1] + j/n (r[k] - r[k-1]) at cycle j, a delay of T;
    # hold: r[k] at once, a mean delay (n - 1) / (2 n) T over the n servo cycles
    n = PARAMS.servo_substeps
    ref, k0 = constant_velocity_reference(1000.0, 0.1)
    lin = simulate_machine(PARAMS, ref, ref)
    hold = simulate_machine(dataclasses.replace(PARAMS, interpolation="hold"), ref, ref)
    d = following_error(ref, lin.x_mm)[-100:].mean() - following_error(ref, hold.x_mm)[-100:].mean()
    assert d == pytest.approx(1000.0 * T * (1.0 - (n - 1) / (2 * n)), rel=0.02)


def test_bad_reference_arrays_are_rejected() -> None:
    with pytest.raises(ValueError, match="differ in length"):
        simulate_machine(PARAMS, np.zeros(10), np.zeros(11))
    with pytest.raises(ValueError, match="NaN"):
        simulate_machine(PARAMS, np.full(10, np.nan), np.zeros(10))
