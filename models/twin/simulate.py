r"""Time-domain simulation of the twin: numba kernels and the array API.

One axis, per servo cycle ``h_c = T / servo_substeps`` (T = command period):

1. The linear scale is read: ``x_m = q(x + n_x)``, ``q`` rounding to
   ``encoder_resolution_mm``, ``n_x`` Gaussian (``measurement_noise_mm``).
   At the first servo cycle of each command period this is the recorded
   actual position.
2. The drive's fast reference ``r_i`` is the newest command held, or
   (``"linear"``) interpolated from ``r[k-1]`` to ``r[k]`` across the period.
   Feedforward signals: ``v_r = (r[k] - r[k-1]) / T``,
   ``a_r = (v_r[k] - v_r[k-1]) / T``.
3. Cascade: ``v_c = Kv (r_i - x_m) + k_vff v_r``;
   measured velocity ``v_m`` = backward difference of ``x_m`` over ``h_c``,
   optionally first-order filtered; velocity PI
   ``i_c = Kp (v_c - v_m) + I + k_aff m a_r / Kf + i_cog,table(x_m)``,
   ``I += Kp h_c / Ti (v_c - v_m)`` (no integration while saturated in the same
   direction), ``i_c`` clipped to the peak current.

Then ``physics_substeps`` mechanics steps of ``h = h_c / physics_substeps``,
the current command held:

* current loop, exact first-order lag: ``i(t+h) = i_c + (i - i_c) e^{-h/tau}``;
  the force uses the exact mean current over the step;
* applied current ``i_a = i_mean + i_bias - i_cog(x) + w`` (``w`` the white
  force disturbance, held per command period);
* friction by time stepping with set-valued stiction (exact force balance):
  the current that would stop the mass within the step is
  ``i_req = i_a + v / (h g)`` with ``g = 1000 Kf / m`` (mm/s^2 per A). If
  ``-(1-a) I_s <= i_req <= (1+a) I_s`` the mass sticks, ``v = 0`` exactly and
  the position does not change (no creep). Otherwise it slips in direction
  ``s = sign(i_req)``: ``v' = (v + h g (i_a - s (1+s a) I_sc(|v|))) /
  (1 + h g (1+s a) b_eff(|v|))`` (Stribeck-Coulomb part explicit, viscous part
  implicit; ``I_sc = I_s`` when starting from rest or reversing). This is
  Karnopp's stick/slip switch with the dead band ``|v| < h g (I_s - |i_a|)``
  that the step implies, and is unconditionally stable for the dissipative
  friction terms;
* position: ``x += h (v + v') / 2`` (exact for constant acceleration).

Beyond the cascade and the rigid mechanics (parameters and their sources:
:mod:`models.twin.params`): the friction levels are multiplied by
``1 + A_s sin(2 pi x / L + phase)`` along the stroke and raised by
``mu (m_y + payload) |a_y| / Kf`` on X (Y rides on X); a cable carrier adds
``-F_c (x - 600) / 600 / Kf``; a frame mode (``omega_f``, ``zeta_f``, modal
mass ``M_f``) moves with ``a_f = -m/(M_f + m) a_rel - omega_f^2 x_f -
2 zeta_f omega_f v_f`` and adds ``-a_f / g`` to the carriage (the scale sits on
the frame: the positions are relative to it); the drive takes over command
``k`` late by a Gaussian ``d_k`` (``timing_jitter_s``), so its linear
interpolation reads ``r[k-1] + (r[k] - r[k-1]) (j / n - d_k / T)``. The
payload adds to the moving mass; the drive's gains stay those of the empty
carriage.

Every transcendental function of the kernel comes from :mod:`models.twin.detmath`
(IEEE-exact operations only, no libm): a run gives the same bits on x86-64
and arm64.

Cogging ``i_cog(x) = A1 sin(2 pi x / P + phi1) + A2 sin(4 pi x / P + phi2)`` is
the current that balances the magnet-track force (evaluated once per servo
cycle); the drive's table adds ``c A1 sin(2 pi x_m / P + phi1 + dphi)`` so a
residual remains.
"""

from __future__ import annotations

import logging
import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit

from models.constants import WORK_AREA_MM
from models.twin.detmath import det_exp, det_pow, det_sin, fill_standard_normal
from models.twin.params import AxisParams, MachineDay, MachineParams

__all__ = [
    "AxisRun",
    "stacked_friction_a",
    "TwinRun",
    "simulate_axis",
    "simulate_axis_current",
    "simulate_machine",
]

logger = logging.getLogger(__name__)

# Index of each packed (derived) parameter in the float64 vector the kernel reads.
_G, _IS_POS, _IS_NEG, _IC, _DI, _INV_VS, _DELTA, _STRIB_CUT, _B, _INV_VK, _NK, _ASYM = range(12)
_BIAS, _KC, _A1, _PHI1, _A2, _PHI2, _CA, _CPHI, _ILIM, _EI, _CAVG = range(12, 23)
_KV, _KP, _KIH, _KVFF, _KAFF, _AVF, _RES, _HC, _HP, _T = range(23, 33)
_FSV, _KFS, _PHIFS, _CABLE, _STROKE_MID, _FW2, _FZW, _FMU = range(33, 41)
_NPARAM = 41
#: Runs at least this long simulate the two axes in two threads.
_PARALLEL_MIN_SAMPLES = 20_000
#: Middle of the travel, mm: where the cable carrier's force is zero.
_STROKE_MID_MM = 0.5 * (WORK_AREA_MM[0] + WORK_AREA_MM[1])
_HALF_STROKE_MM = 0.5 * (WORK_AREA_MM[1] - WORK_AREA_MM[0])


def _pack(ax: AxisParams, command_period_s: float, servo_substeps: int,
          physics_substeps: int, *, payload_kg: float = 0.0, friction_factor: float = 1.0,
          viscous_factor: float = 1.0, stroke_phase_rad: float = 0.0) -> np.ndarray:
    """The kernel's parameter vector (the drive's gains use the nominal, empty mass)."""
    h_c = command_period_s / servo_substeps
    h_p = h_c / physics_substeps
    tau = 1.0 / (2.0 * math.pi * ax.current_loop_bandwidth_hz)
    e_i = det_exp(-h_p / tau)
    mass_kg = ax.moving_mass_kg + payload_kg
    p = np.zeros(_NPARAM)
    p[_G] = 1000.0 * ax.force_constant_n_per_a / mass_kg
    p[_IS_POS] = (1.0 + ax.friction_asymmetry) * ax.static_friction_a * friction_factor
    p[_IS_NEG] = (1.0 - ax.friction_asymmetry) * ax.static_friction_a * friction_factor
    p[_IC] = ax.coulomb_friction_a * friction_factor
    p[_DI] = (ax.static_friction_a - ax.coulomb_friction_a) * friction_factor
    p[_INV_VS] = 1.0 / ax.stribeck_velocity_mm_s
    p[_DELTA] = ax.stribeck_exponent
    # beyond this |v|/v_s the Stribeck term exp(-(.)^delta) is below 1e-16
    p[_STRIB_CUT] = det_pow(37.0, 1.0 / ax.stribeck_exponent)
    p[_B] = ax.viscous_friction_a_per_m_s / 1000.0 * viscous_factor
    p[_INV_VK] = 1.0 / ax.viscous_knee_mm_s
    p[_NK] = ax.viscous_knee_exponent
    p[_ASYM] = ax.friction_asymmetry
    p[_BIAS] = ax.bias_force_a
    p[_KC] = 2.0 * math.pi / ax.cogging_period_mm
    p[_A1] = ax.cogging_amplitude_a
    p[_PHI1] = ax.cogging_phase_rad
    p[_A2] = ax.cogging_harmonic2_a
    p[_PHI2] = ax.cogging_harmonic2_phase_rad
    p[_CA] = ax.cogging_comp_gain * ax.cogging_amplitude_a
    p[_CPHI] = ax.cogging_phase_rad + ax.cogging_comp_phase_error_rad
    p[_ILIM] = ax.current_limit_a
    p[_EI] = e_i
    p[_CAVG] = tau / h_p * (1.0 - e_i)
    p[_KV] = ax.position_gain_1_s
    p[_KP] = ax.velocity_p_gain_a_per_mm_s
    p[_KIH] = ax.velocity_p_gain_a_per_mm_s * h_c / ax.velocity_integral_time_s
    p[_KVFF] = ax.velocity_feedforward
    p[_KAFF] = ax.acceleration_feedforward / ax.accel_per_a_mm_s2
    p[_AVF] = (1.0 - det_exp(-2.0 * math.pi * ax.velocity_filter_hz * h_c)
               if ax.velocity_filter_hz > 0.0 else 1.0)
    p[_RES] = ax.encoder_resolution_mm
    p[_HC] = h_c
    p[_HP] = h_p
    p[_T] = command_period_s
    p[_FSV] = ax.friction_stroke_variation
    p[_KFS] = 2.0 * math.pi / ax.friction_stroke_wavelength_mm
    p[_PHIFS] = stroke_phase_rad
    p[_CABLE] = ax.cable_force_n / ax.force_constant_n_per_a / _HALF_STROKE_MM
    p[_STROKE_MID] = _STROKE_MID_MM
    w_f = 2.0 * math.pi * ax.frame_mode_hz
    p[_FW2] = w_f * w_f
    p[_FZW] = 2.0 * ax.frame_damping_ratio * w_f
    p[_FMU] = mass_kg / (ax.frame_mass_kg + mass_kg) if ax.frame_mode_hz > 0.0 else 0.0
    return p


@njit(cache=True, nogil=True, inline="always")
def _servo_current(ri: float, meas: float, vr: float, ar: float, vf: float, comp: float,
                   integ: float, kv: float, kvff: float, kp: float, kih: float, kaff: float,
                   ilim: float) -> tuple[float, float]:  # pragma: no cover - compiled
    """Current command of the cascaded position/velocity loop, A, and the new integrator.

    Position loop ``v_c = kv (r - meas) + kvff v_r``, velocity PI on
    ``e_v = v_c - v_f`` with acceleration feed-forward and the cogging table,
    ``i = kp e_v + I + kih e_v + kaff a_r + comp``, clamped to ``+-ilim``; the
    integrator ``I += kih e_v`` stops where it would wind further into the clamp
    (conditional integration).
    """
    vc = kv * (ri - meas) + kvff * vr
    ev = vc - vf
    raw = kp * ev + integ + kih * ev + kaff * ar + comp
    if raw > ilim:
        if ev < 0.0:
            integ += kih * ev
        return ilim, integ
    if raw < -ilim:
        if ev > 0.0:
            integ += kih * ev
        return -ilim, integ
    return raw, integ + kih * ev


@njit(cache=True, nogil=True, inline="always")
def _sliding_velocity(v: float, ia: float, s: float, hg: float, asym: float, ic_k: float,
                      di_k: float, inv_vs: float, strib_cut: float, delta_is_2: bool,
                      delta: float, b: float, inv_vk: float, nk_is_4: bool, nk: float,
                      inv_nk: float) -> float:  # pragma: no cover - compiled
    """Velocity after one implicit-friction substep of a sliding carriage, mm/s.

    ``s`` is the sign of the requested current (the direction of sliding) and
    ``fac = 1 + s asym`` the direction asymmetry. Moving in that direction, the
    Stribeck level ``ic + di exp(-(|v| / v_s)^delta)`` (left out past
    ``strib_cut``) and the viscous slope ``b / (1 + (|v| / v_k)^nk)^(1 / nk)``
    (plain ``b`` below ``|v| / v_k = 0.05``); from rest or against it, the
    breakaway level ``ic + di`` and ``b``. The friction is implicit in ``v``:
    ``v' = (v + hg (i_a - s fac strib)) / (1 + hg fac b_eff)``.
    """
    fac = 1.0 + s * asym
    av = abs(v)
    if v * s > 0.0:
        z = av * inv_vs
        if z < strib_cut:
            zd = z * z if delta_is_2 else det_pow(z, delta)
            strib = ic_k + di_k * det_exp(-zd)
        else:
            strib = ic_k
        zk = av * inv_vk
        if zk > 0.05:
            if nk_is_4:
                zk2 = zk * zk
                b_eff = b / math.sqrt(math.sqrt(1.0 + zk2 * zk2))
            else:
                b_eff = b / det_pow(1.0 + det_pow(zk, nk), inv_nk)
        else:
            b_eff = b
    else:
        strib = ic_k + di_k
        b_eff = b
    return (v + hg * (ia - s * fac * strib)) / (1.0 + hg * fac * b_eff)


@njit(cache=True, nogil=True)
def _axis_kernel(ref: np.ndarray, current_mode: bool, p: np.ndarray, n_servo: int, n_phys: int,
                 interp_linear: bool, meas_noise: np.ndarray, force_noise: np.ndarray,
                 x0: float, extra_friction: np.ndarray,
                 jitter: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                     np.ndarray]:  # pragma: no cover - compiled
    n = ref.shape[0]
    out_meas = np.empty(n)
    out_true = np.empty(n)
    out_vel = np.empty(n)
    out_cur = np.empty(n)
    out_cmd = np.empty(n)
    g, is_pos, is_neg, i_c0 = p[_G], p[_IS_POS], p[_IS_NEG], p[_IC]
    d_i, inv_vs, delta, strib_cut = p[_DI], p[_INV_VS], p[_DELTA], p[_STRIB_CUT]
    b, inv_vk, nk, asym = p[_B], p[_INV_VK], p[_NK], p[_ASYM]
    bias, kc, a1, phi1 = p[_BIAS], p[_KC], p[_A1], p[_PHI1]
    a2, phi2, ca, cphi = p[_A2], p[_PHI2], p[_CA], p[_CPHI]
    ilim, e_i, c_avg, kv = p[_ILIM], p[_EI], p[_CAVG], p[_KV]
    kp, kih, kvff, kaff = p[_KP], p[_KIH], p[_KVFF], p[_KAFF]
    avf, res, h_c, h = p[_AVF], p[_RES], p[_HC], p[_HP]
    period = p[_T]
    hg = h * g
    inv_hg = 1.0 / hg
    inv_g = 1.0 / g
    inv_nk = 1.0 / nk
    delta_is_2 = delta == 2.0
    nk_is_4 = nk == 4.0
    has_mnoise = meas_noise.shape[0] > 0
    has_fnoise = force_noise.shape[0] > 0
    has_extra = extra_friction.shape[0] > 0
    has_jitter = jitter.shape[0] > 0
    fsv, kfs, phifs, cable = p[_FSV], p[_KFS], p[_PHIFS], p[_CABLE]
    stroke_mid, fw2, fzw, fmu = p[_STROKE_MID], p[_FW2], p[_FZW], p[_FMU]
    has_frame = fmu > 0.0
    xf = 0.0   # frame displacement, mm
    vfr = 0.0  # frame velocity, mm/s
    af = 0.0   # frame acceleration, mm/s^2

    x = x0
    v = 0.0
    cur = 0.0
    integ = 0.0
    vf = 0.0
    meas_prev = math.floor(x0 / res + 0.5) * res
    r_prev = ref[0]
    vr_prev = 0.0
    ic = 0.0
    idx = 0
    for k in range(n):
        rk = ref[k]
        vr = (rk - r_prev) / period
        ar = (vr - vr_prev) / period
        w = bias
        if has_fnoise:
            w += force_noise[k]
        extra = extra_friction[k] if has_extra else 0.0
        lag = jitter[k] / period if has_jitter else 0.0
        for j in range(n_servo):
            # --- servo cycle: measure, control ---
            xn = x
            if has_mnoise:
                xn += meas_noise[idx]
            meas = math.floor(xn / res + 0.5) * res
            if j == 0:
                out_meas[k] = meas
                out_true[k] = x
                out_vel[k] = v
                out_cur[k] = cur
            vm = (meas - meas_prev) / h_c
            meas_prev = meas
            vf += avf * (vm - vf)
            comp = ca * det_sin(kc * meas + cphi)
            if current_mode:
                ic = rk + comp
                if ic > ilim:
                    ic = ilim
                elif ic < -ilim:
                    ic = -ilim
            else:
                ri = r_prev + (rk - r_prev) * (j / n_servo - lag) if interp_linear else rk
                ic, integ = _servo_current(ri, meas, vr, ar, vf, comp, integ, kv, kvff, kp,
                                           kih, kaff, ilim)
            if j == 0:
                out_cmd[k] = ic
            idx += 1
            cog = a1 * det_sin(kc * x + phi1) + a2 * det_sin(2.0 * kc * x + phi2)
            # friction level along the stroke, the stacked axis' load, the cable carrier
            sf = 1.0 + fsv * det_sin(kfs * x + phifs) if fsv > 0.0 else 1.0
            is_pos_k = is_pos * sf + (1.0 + asym) * extra
            is_neg_k = is_neg * sf + (1.0 - asym) * extra
            ic_k = i_c0 * sf + extra
            di_k = d_i * sf
            ext = w - cog - cable * (x - stroke_mid)
            # --- mechanics substeps ---
            for _ in range(n_phys):
                dc = cur - ic
                i_mean = ic + dc * c_avg
                cur = ic + dc * e_i
                ia = i_mean + ext - af * inv_g
                i_req = ia + v * inv_hg
                if i_req <= is_pos_k and i_req >= -is_neg_k:
                    v_new = 0.0
                else:
                    v_new = _sliding_velocity(v, ia, 1.0 if i_req > 0.0 else -1.0, hg, asym,
                                              ic_k, di_k, inv_vs, strib_cut, delta_is_2, delta,
                                              b, inv_vk, nk_is_4, nk, inv_nk)
                x += 0.5 * h * (v + v_new)
                if has_frame:
                    # frame mode driven by the carriage's reaction (explicit coupling:
                    # the frame is slow against the 31 us step)
                    af = -fmu * (v_new - v) / h - fw2 * xf - fzw * vfr
                    vfr += h * af
                    xf += h * vfr
                v = v_new
        r_prev = rk
        vr_prev = vr
    return out_meas, out_true, out_vel, out_cur, out_cmd


@dataclass(frozen=True, eq=False)
class AxisRun:
    """One axis simulated at the command samples (all arrays shape ``(N,)``).

    Attributes
    ----------
    position_mm : ndarray
        Measured position (noise, 0.01 um quantization) latched at each
        command instant ``k T``, before command ``k`` acts: what the CNC reads.
    position_true_mm : ndarray
        True carriage position at the same instants.
    velocity_mm_s : ndarray
        True carriage velocity.
    current_a : ndarray
        Actual motor current (output of the current loop).
    current_command_a : ndarray
        Current command of the first servo cycle of each period (after the limit).
    command_period_s : float
        Sample period of all arrays, s.
    """

    position_mm: np.ndarray
    position_true_mm: np.ndarray
    velocity_mm_s: np.ndarray
    current_a: np.ndarray
    current_command_a: np.ndarray
    command_period_s: float

    @property
    def n_samples(self) -> int:
        """Number of command samples."""
        return int(self.position_mm.shape[0])


@dataclass(frozen=True, eq=False)
class TwinRun:
    """Both axes of one run of the twin.

    Attributes
    ----------
    x, y : AxisRun
        The axes' runs.
    command_period_s : float
        Sample period, s.
    seed : int
        Seed of the noise.
    machine_fingerprint : str
        :meth:`MachineParams.fingerprint` of the parameters used.
    day : MachineDay
        The machine's state on this run (payload, friction factors), drawn from the seed.
    """

    x: AxisRun
    y: AxisRun
    command_period_s: float
    seed: int
    machine_fingerprint: str
    day: MachineDay = MachineDay()

    @property
    def x_mm(self) -> np.ndarray:
        """Measured X position at the command samples, mm, shape (N,)."""
        return self.x.position_mm

    @property
    def y_mm(self) -> np.ndarray:
        """Measured Y position at the command samples, mm, shape (N,)."""
        return self.y.position_mm

    @property
    def current_x_a(self) -> np.ndarray:
        """X motor current, A, shape (N,)."""
        return self.x.current_a

    @property
    def current_y_a(self) -> np.ndarray:
        """Y motor current, A, shape (N,)."""
        return self.y.current_a

    @property
    def t_s(self) -> np.ndarray:
        """Sample times ``k T`` starting at 0, s, shape (N,)."""
        return np.arange(self.x.n_samples) * self.command_period_s


def _as_1d(name: str, values: object) -> np.ndarray:
    arr = np.ascontiguousarray(values, dtype=np.float64)
    if arr.ndim != 1 or arr.shape[0] < 1:
        raise ValueError(f"{name} must be a non-empty 1-D array, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or inf")
    return arr


def _noise(rng: np.random.Generator, std: float, size: int) -> np.ndarray:
    if std <= 0.0:
        return np.empty(0)
    noise: np.ndarray = fill_standard_normal(rng, size) * std
    return noise


def _run_axis(ax: AxisParams, drive: np.ndarray, current_mode: bool, command_period_s: float,
              servo_substeps: int, physics_substeps: int, interpolation: str,
              rng: np.random.Generator, x0_mm: float, *, day_axis: int = 0,
              day: MachineDay | None = None, extra_friction_a: np.ndarray | None = None,
              timing_jitter_s: float = 0.0) -> AxisRun:
    day = MachineDay() if day is None else day
    p = _pack(ax, command_period_s, servo_substeps, physics_substeps,
              payload_kg=day.payload_kg, friction_factor=day.friction_factor[day_axis],
              viscous_factor=day.viscous_factor[day_axis],
              stroke_phase_rad=day.stroke_phase_rad[day_axis])
    m = drive.shape[0] * servo_substeps
    mnoise = _noise(rng, ax.measurement_noise_mm, m)
    fnoise = _noise(rng, ax.current_noise_a, drive.shape[0])
    jitter = _noise(rng, timing_jitter_s, drive.shape[0])
    extra = np.empty(0) if extra_friction_a is None else extra_friction_a
    out = _axis_kernel(drive, current_mode, p, servo_substeps, physics_substeps,
                       interpolation == "linear", mnoise, fnoise, float(x0_mm), extra, jitter)
    return AxisRun(*out, command_period_s=command_period_s)


def stacked_friction_a(params: MachineParams, day: MachineDay, y_ref_mm: np.ndarray) -> np.ndarray:
    """Friction added to X by Y's inertial force across X's rails (Y rides on X), A.

    ``mu (m_y + payload) |a_y| / Kf_x`` with ``a_y`` the commanded acceleration
    (second backward difference of the Y commands; what Y's drive pushes), shape (N,).
    """
    mu = params.stacked_friction_coefficient
    if mu <= 0.0:
        return np.empty(0)
    T = params.command_period_s
    a_y = np.zeros_like(y_ref_mm)
    a_y[2:] = ((y_ref_mm[2:] - y_ref_mm[1:-1]) - (y_ref_mm[1:-1] - y_ref_mm[:-2])) / (T * T)
    force_n = (params.y.moving_mass_kg + day.payload_kg) * np.abs(a_y) / 1000.0
    current_a: np.ndarray = mu * force_n / params.x.force_constant_n_per_a
    return current_a


def simulate_axis(axis_params: AxisParams, ref_mm: object,
                  command_period_s: float | None = None, seed: int = 0, *,
                  servo_substeps: int = 4, physics_substeps: int = 2,
                  interpolation: str = "linear") -> AxisRun:
    """Run one axis in position mode on a reference sampled at the command period.

    Parameters
    ----------
    axis_params : AxisParams
        The axis.
    ref_mm : array_like, shape (N,)
        Position commands, mm, one per command period; the axis starts at rest
        at ``ref_mm[0]``.
    command_period_s : float, optional
        Command period, s (default 250 us).
    seed : int
        Seed of the measurement and force noise.
    servo_substeps, physics_substeps, interpolation
        Drive timing, see :class:`MachineParams`.

    Returns
    -------
    AxisRun
    """
    mp = MachineParams(x=axis_params, y=axis_params,
                       command_period_s=(MachineParams().command_period_s
                                         if command_period_s is None else command_period_s),
                       servo_substeps=servo_substeps, physics_substeps=physics_substeps,
                       interpolation=interpolation)
    ref = _as_1d("ref_mm", ref_mm)
    rng = np.random.default_rng(seed)
    return _run_axis(axis_params, ref, False, mp.command_period_s, mp.servo_substeps,
                     mp.physics_substeps, mp.interpolation, rng, ref[0])


def simulate_axis_current(axis_params: AxisParams, current_command_a: object,
                          command_period_s: float | None = None, seed: int = 0, *,
                          x0_mm: float = 0.0, servo_substeps: int = 4,
                          physics_substeps: int = 2) -> AxisRun:
    """Run one axis open loop in force (current) mode.

    The drive adds its cogging table to the command, applies the peak-current
    limit and the current-loop lag; no position or velocity loop.

    Parameters
    ----------
    axis_params : AxisParams
        The axis.
    current_command_a : array_like, shape (N,)
        Current command, A, one per command period (held).
    command_period_s : float, optional
        Command period, s (default 250 us).
    seed : int
        Seed of the noise.
    x0_mm : float
        Start position (at rest), mm.

    Returns
    -------
    AxisRun
    """
    period = MachineParams().command_period_s if command_period_s is None else command_period_s
    mp = MachineParams(x=axis_params, y=axis_params, command_period_s=period,
                       servo_substeps=servo_substeps, physics_substeps=physics_substeps)
    cmd = _as_1d("current_command_a", current_command_a)
    rng = np.random.default_rng(seed)
    return _run_axis(axis_params, cmd, True, mp.command_period_s, mp.servo_substeps,
                     mp.physics_substeps, "hold", rng, x0_mm)


def simulate_machine(params: MachineParams, x_ref_mm: object, y_ref_mm: object,
                     seed: int = 0) -> TwinRun:
    """Run both axes of the stand on position commands.

    Parameters
    ----------
    params : MachineParams
        The machine.
    x_ref_mm, y_ref_mm : array_like, shape (N,)
        Position commands, mm, sampled at ``params.command_period_s``; each
        axis starts at rest at its first command.
    seed : int
        Seed of the noise and of the day (:meth:`MachineParams.day`: payload,
        friction factors, phase of the friction along the stroke). The same seed
        gives bit-identical runs on every IEEE-754 machine (:mod:`models.twin.detmath`);
        another seed is the same machine on another day.

    Returns
    -------
    TwinRun
        Measured positions ``x_mm``, ``y_mm`` and currents at the command samples.

    Examples
    --------
    >>> import numpy as np
    >>> from models.twin import MachineParams, simulate_machine
    >>> t = np.arange(4000) * 250e-6
    >>> run = simulate_machine(MachineParams.default(), 10 * t, 0 * t)
    >>> run.x_mm.shape
    (4000,)
    """
    xr = _as_1d("x_ref_mm", x_ref_mm)
    yr = _as_1d("y_ref_mm", y_ref_mm)
    if xr.shape != yr.shape:
        raise ValueError(f"x_ref_mm and y_ref_mm differ in length: {xr.shape} vs {yr.shape}")
    rng_x, rng_y = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(2))
    day = params.day(seed)
    common = (params.command_period_s, params.servo_substeps, params.physics_substeps,
              params.interpolation)
    kw_x: dict[str, Any] = {"day_axis": 0, "day": day, "timing_jitter_s": params.timing_jitter_s,
            "extra_friction_a": stacked_friction_a(params, day, yr)}
    kw_y: dict[str, Any] = {"day_axis": 1, "day": day, "timing_jitter_s": params.timing_jitter_s}
    if xr.shape[0] >= _PARALLEL_MIN_SAMPLES:
        # the axes are independent given the commands and the kernel releases the GIL
        with ThreadPoolExecutor(max_workers=2) as pool:
            fut_x = pool.submit(_run_axis, params.x, xr, False, *common, rng_x, xr[0], **kw_x)
            fut_y = pool.submit(_run_axis, params.y, yr, False, *common, rng_y, yr[0], **kw_y)
            run_x, run_y = fut_x.result(), fut_y.result()
    else:
        run_x = _run_axis(params.x, xr, False, *common, rng_x, xr[0], **kw_x)
        run_y = _run_axis(params.y, yr, False, *common, rng_y, yr[0], **kw_y)
    return TwinRun(x=run_x, y=run_y, command_period_s=params.command_period_s, seed=int(seed),
                   machine_fingerprint=params.fingerprint(), day=day)
