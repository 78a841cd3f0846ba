"""Measurements on the twin, the way they are made on the real stand.

Arrays out, no plotting: the data of the paper's friction map (fig. 5,
steady-state current vs velocity) and cogging plot (fig. 6, current vs
position at 5 mm/s), and the breakaway current found by a slow open-loop
current ramp. Every figure comes from running the twin, not from evaluating
the friction formula.

The measurements are of the guideway's friction law and the motor's cogging,
as the paper's figures are: the position-dependent disturbances of a mounted
axis (the cable carrier, the friction variation along the stroke) and the
frame mode are switched off for them (:func:`bare_axis`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from models.constants import COMMAND_PERIOD_S
from models.twin.params import AxisParams
from models.twin.simulate import simulate_axis, simulate_axis_current


def bare_axis(axis_params: AxisParams) -> AxisParams:
    """The axis without cable carrier, friction variation along the stroke and frame mode."""
    return dataclasses.replace(axis_params, cable_force_n=0.0, friction_stroke_variation=0.0,
                               frame_mode_hz=0.0)

__all__ = [
    "CoggingMap",
    "FrictionMap",
    "breakaway_current",
    "cogging_map",
    "constant_velocity_reference",
    "friction_map",
]


@dataclass(frozen=True)
class FrictionMap:
    """Steady-state motor current vs constant velocity (paper fig. 5).

    Attributes
    ----------
    velocity_mm_s : ndarray, shape (M,)
        Commanded constant velocities, negative ones first, ascending.
    current_a : ndarray, shape (M,)
        Mean motor current over the constant-velocity window, A (friction plus
        any bias force; cogging averages out over whole periods where the
        window allows).
    current_std_a : ndarray, shape (M,)
        Standard deviation of the current over the window, A.
    """

    velocity_mm_s: np.ndarray
    current_a: np.ndarray
    current_std_a: np.ndarray


@dataclass(frozen=True)
class CoggingMap:
    """Motor current vs position at a slow constant velocity (paper fig. 6).

    Attributes
    ----------
    position_mm : ndarray, shape (K,)
        Measured position over the constant-velocity window.
    current_a : ndarray, shape (K,)
        Motor current, A: friction plus the whole cogging force (the drive's
        table included).
    table_current_a : ndarray, shape (K,)
        The drive's static cogging-compensation current at those positions, A.
    loop_current_a : ndarray, shape (K,)
        ``current_a - table_current_a``: what the servo loops deliver, i.e.
        friction plus the residual cogging the table misses, A.
    velocity_mm_s : float
        The commanded velocity.
    """

    position_mm: np.ndarray
    current_a: np.ndarray
    table_current_a: np.ndarray
    loop_current_a: np.ndarray
    velocity_mm_s: float


def constant_velocity_reference(velocity_mm_s: float, hold_s: float,
                                accel_mm_s2: float = 20000.0, start_mm: float = 0.0,
                                command_period_s: float = COMMAND_PERIOD_S
                                ) -> tuple[np.ndarray, int]:
    """Position commands: rest, a smooth ramp to a velocity, then constant velocity.

    The ramp has a raised-cosine acceleration (jerk-bounded) of peak
    ``accel_mm_s2``.

    Parameters
    ----------
    velocity_mm_s : float
        Target velocity (signed), mm/s.
    hold_s : float
        Duration of the constant-velocity part, s.
    accel_mm_s2 : float
        Peak acceleration of the ramp, mm/s^2.
    start_mm : float
        Start position, mm.
    command_period_s : float
        Sample period, s.

    Returns
    -------
    ref_mm : ndarray, shape (N,)
        Position commands.
    k_const : int
        First sample index of the constant-velocity part.
    """
    t_ramp = max(2.0 * abs(velocity_mm_s) / accel_mm_s2, 20 * command_period_s)
    n_pre = 40
    n_ramp = int(math.ceil(t_ramp / command_period_s))
    n_hold = int(math.ceil(hold_s / command_period_s))
    t = np.arange(n_ramp) * command_period_s
    v_ramp = velocity_mm_s * 0.5 * (1.0 - np.cos(np.pi * t / (n_ramp * command_period_s)))
    vel = np.concatenate([np.zeros(n_pre), v_ramp, np.full(n_hold, velocity_mm_s)])
    ref = start_mm + np.cumsum(vel) * command_period_s
    return ref, n_pre + n_ramp


def friction_map(axis_params: AxisParams, velocities_mm_s: np.ndarray | None = None, *,
                 settle_s: float = 0.15, min_window_s: float = 0.4, seed: int = 0,
                 command_period_s: float = COMMAND_PERIOD_S) -> FrictionMap:
    """Measure steady-state friction current at constant velocities, closed loop.

    For each velocity the axis runs in position mode on a ramp-then-constant
    reference; after ``settle_s`` of constant velocity the motor current is
    averaged over a window that spans whole cogging periods when that fits in
    2.5 s; slower (below about 5 mm/s) it is averaged over ``min_window_s`` in
    three runs started a third of a cogging period apart, so the position
    ripple cancels.

    Parameters
    ----------
    axis_params : AxisParams
        The axis.
    velocities_mm_s : ndarray, optional
        Velocities to measure (signed, nonzero). Default: 25 log-spaced speeds
        0.1..2000 mm/s in both directions.
    settle_s, min_window_s : float
        Settling time and minimum averaging window, s.
    seed : int
        Noise seed.
    command_period_s : float
        Command period, s.

    Returns
    -------
    FrictionMap
    """
    if velocities_mm_s is None:
        speeds = np.logspace(-1.0, math.log10(2000.0), 25)
        velocities_mm_s = np.concatenate([-speeds[::-1], speeds])
    vels = np.asarray(velocities_mm_s, dtype=float)
    if np.any(vels == 0.0):
        raise ValueError("velocities_mm_s must be nonzero")
    period_mm = axis_params.cogging_period_mm
    means = np.empty(vels.shape[0])
    stds = np.empty(vels.shape[0])
    for n, v in enumerate(vels):
        speed = abs(v)
        window = max(min_window_s, period_mm / speed * math.ceil(min_window_s * speed / period_mm))
        starts: tuple[float, ...] = (0.0,)
        if window > 2.5:
            # too slow to span a cogging period: average three runs started a
            # third of a period apart, which cancels the 12 mm and 6 mm ripple
            window = min_window_s
            starts = (0.0, period_mm / 3.0, 2.0 * period_mm / 3.0)
        parts = []
        for m, x0 in enumerate(starts):
            ref, k0 = constant_velocity_reference(v, settle_s + window, start_mm=x0,
                                                  command_period_s=command_period_s)
            run = simulate_axis(bare_axis(axis_params), ref, command_period_s,
                                seed=seed + 3 * n + m)
            k1 = k0 + int(round(settle_s / command_period_s))
            k2 = k1 + int(round(window / command_period_s))
            parts.append(run.current_a[k1:k2])
        means[n] = float(np.mean([c.mean() for c in parts]))
        stds[n] = float(np.mean([c.std() for c in parts]))
    return FrictionMap(velocity_mm_s=vels, current_a=means, current_std_a=stds)


def _table_current(ax: AxisParams, x_mm: np.ndarray) -> np.ndarray:
    current_a: np.ndarray = ax.cogging_comp_gain * ax.cogging_amplitude_a * np.sin(
        2.0 * np.pi * x_mm / ax.cogging_period_mm + ax.cogging_phase_rad
        + ax.cogging_comp_phase_error_rad)
    return current_a


def cogging_map(axis_params: AxisParams, velocity_mm_s: float = 5.0, length_mm: float = 36.0,
                *, settle_s: float = 0.3, seed: int = 0,
                command_period_s: float = COMMAND_PERIOD_S) -> CoggingMap:
    """Measure motor current vs position at a slow constant velocity (paper fig. 6).

    Parameters
    ----------
    axis_params : AxisParams
        The axis.
    velocity_mm_s : float
        Constant velocity, mm/s (the paper: 5 mm/s).
    length_mm : float
        Travel recorded at constant velocity, mm (default 3 cogging periods).
    settle_s : float
        Constant-velocity time discarded before recording, s.
    seed : int
        Noise seed.
    command_period_s : float
        Command period, s.

    Returns
    -------
    CoggingMap
    """
    hold_s = settle_s + length_mm / abs(velocity_mm_s)
    ref, k0 = constant_velocity_reference(velocity_mm_s, hold_s,
                                          command_period_s=command_period_s)
    run = simulate_axis(bare_axis(axis_params), ref, command_period_s, seed=seed)
    k1 = k0 + int(round(settle_s / command_period_s))
    x = run.position_mm[k1:]
    cur = run.current_a[k1:]
    table = _table_current(axis_params, x)
    return CoggingMap(position_mm=x, current_a=cur, table_current_a=table,
                      loop_current_a=cur - table, velocity_mm_s=float(velocity_mm_s))


def breakaway_current(axis_params: AxisParams, direction: int = 1, *,
                      ramp_a_per_s: float = 0.25, x0_mm: float = 0.0,
                      max_current_a: float | None = None, seed: int = 0,
                      command_period_s: float = COMMAND_PERIOD_S) -> float:
    """Current command at which the axis starts to move, by a slow open-loop ramp.

    The axis starts at rest; the current command (force mode, the drive's
    cogging table still active) ramps from 0 in ``direction`` at
    ``ramp_a_per_s``. The result is the command at the first sample where the
    carriage has moved, so it includes the bias force and the residual cogging
    at ``x0_mm``, as a measurement on the stand would.

    Parameters
    ----------
    axis_params : AxisParams
        The axis.
    direction : {1, -1}
        Direction of the ramp.
    ramp_a_per_s : float
        Ramp rate, A/s (slow against the current loop).
    x0_mm : float
        Start position, mm.
    max_current_a : float, optional
        Ramp end, A (default: 3 x static friction).
    seed : int
        Noise seed.
    command_period_s : float
        Command period, s.

    Returns
    -------
    float
        Breakaway current magnitude, A.

    Raises
    ------
    RuntimeError
        If the axis never moved during the ramp.
    """
    if direction not in (1, -1):
        raise ValueError("direction must be 1 or -1")
    i_end = 3.0 * axis_params.static_friction_a if max_current_a is None else max_current_a
    n = int(math.ceil(i_end / ramp_a_per_s / command_period_s))
    cmd = direction * ramp_a_per_s * command_period_s * np.arange(n)
    run = simulate_axis_current(bare_axis(axis_params), cmd, command_period_s, seed=seed,
                                x0_mm=x0_mm)
    moved = np.flatnonzero(np.abs(run.position_true_mm - x0_mm) > 0.0)
    if moved.size == 0:
        raise RuntimeError(f"axis did not move up to {i_end:g} A")
    k = int(moved[0])
    return float(abs(cmd[max(k - 1, 0)]))
