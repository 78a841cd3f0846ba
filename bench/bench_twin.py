"""Speed of the machine twin: 455,559 command samples on both axes.

Usage::

    .venv/bin/python bench/bench_twin.py [--samples 455559] [--repeat 5] [--excitation]
    .venv/bin/python bench/bench_twin.py --days 10      # the spread between days only

Prints the first-call time (numba compile, or load from its on-disk cache)
separately from the steady run time (best and median of ``--repeat`` runs), and
the peak following errors on the reference used. The default reference is a
stand-in excitation (random jerk-limited moves within 2500 mm/s, 25000 mm/s^2,
500000 mm/s^3 per axis); ``--excitation`` uses the project's identification run
(optimizer.excitation.identification_run) instead.

``--days N`` prints how much the twin varies from day to day (seeds 0..N-1 draw the
payload, friction factors and stroke phase, models.twin.params): the jerk-limited
profile of the scaled g5_leto-xy program run on each day, its max contour error and the
free-run residual of the shipped model, against the same with every variation off
(noise only).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np

from models.constants import COMMAND_PERIOD_S, IDENTIFICATION_SAMPLES
from models.traces import following_error, velocity_demand
from models.twin import MachineParams, simulate_machine
from models.twin.simulate import _axis_kernel

T = COMMAND_PERIOD_S


def stand_in_reference(n: int, seed: int) -> np.ndarray:
    """Random velocity levels (|v| <= 2500 mm/s), box-filtered to bound a and jerk."""
    rng = np.random.default_rng(seed)
    v = np.zeros(n)
    k = int(0.3 / T)
    while k < n:
        d = int(rng.uniform(0.26, 0.8) / T)  # longer than the 0.25 s filter: no overlap
        v[k:k + d] = rng.uniform(-1.0, 1.0) * 2500.0 * rng.choice([0.3, 0.7, 1.0])
        k += d

    def box(x: np.ndarray, width: int) -> np.ndarray:
        c = np.cumsum(np.concatenate([np.zeros(width), x]))
        return (c[width:] - c[:-width]) / width

    # a velocity step of at most 5000 mm/s over 0.2 s then 0.05 s: a <= 25000, j <= 500000
    vf = box(box(v, int(0.2 / T)), int(0.05 / T))
    return 600.0 + np.cumsum(vf) * T


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=IDENTIFICATION_SAMPLES)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--physics", action="store_true",
                    help="also print the physics figures (breakaway, droop, cogging, circle)")
    ap.add_argument("--excitation", action="store_true",
                    help="use optimizer.excitation.identification_run as the reference")
    args = ap.parse_args()
    params = MachineParams.default()

    if args.excitation:
        from optimizer.excitation import identification_run

        run_ref = identification_run(args.samples, seed=args.seed)
        x_ref = np.asarray(run_ref.setpoints.x_mm)
        y_ref = np.asarray(run_ref.setpoints.y_mm)
        source = f"identification_run(seed={args.seed})"
    else:
        x_ref = stand_in_reference(args.samples, args.seed + 1)
        y_ref = stand_in_reference(args.samples, args.seed + 2)
        source = "stand-in random jerk-limited moves"

    t0 = time.perf_counter()
    simulate_machine(params, x_ref[:1000], y_ref[:1000])
    first = time.perf_counter() - t0
    stats = _axis_kernel.stats
    print(f"first call (numba compile or cache load): {first:.3f} s "
          f"(cache hits {sum(stats.cache_hits.values())}, "
          f"misses {sum(stats.cache_misses.values())})")

    times, cpu = [], []
    for _ in range(args.repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        run = simulate_machine(params, x_ref, y_ref, seed=args.seed)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    n = x_ref.shape[0]
    print(f"simulate_machine, {n:,} command samples x 2 axes "
          f"({params.servo_substeps} servo cycles, "
          f"{params.servo_substeps * params.physics_substeps} mechanics steps per sample): "
          f"wall best {min(times):.3f} s, median {statistics.median(times):.3f} s; "
          f"CPU (both threads) best {min(cpu):.3f} s, over {args.repeat} runs")
    print(f"load average while measuring: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    print(f"reference: {source}")
    for name, ref, actual, cur in (("X", x_ref, run.x_mm, run.current_x_a),
                                   ("Y", y_ref, run.y_mm, run.current_y_a)):
        v = velocity_demand(ref, T)
        a = np.diff(v) / T
        j = np.diff(a) / T
        e = following_error(ref, actual)
        k = int(np.argmax(np.abs(e)))
        fast = np.abs(v) > 0.95 * np.abs(v).max()
        print(f"  {name}: max |v| {np.abs(v).max():7.1f} mm/s, |a| {np.abs(a[1:]).max():8.0f} "
              f"mm/s^2, |j| {np.abs(j[2:]).max():9.0f} mm/s^3 | peak |e| {abs(e[k]):.3f} mm "
              f"at v = {v[k]:7.1f} mm/s; |e| at the top 5 % of |v|: "
              f"{np.abs(e[fast]).min():.3f}..{np.abs(e[fast]).max():.3f} mm; "
              f"peak |i| {np.abs(cur).max():.2f} A")
    if args.physics:
        print("physics:")
        physics(params)


def physics(params: MachineParams) -> None:
    """The twin's figures of issue 3, measured on the running twin."""
    from models.twin.characterize import breakaway_current, cogging_map, friction_map

    for name, ax in (("X", params.x), ("Y", params.y)):
        brk = [breakaway_current(ax, s, x0_mm=x0) for s in (1, -1) for x0 in (0.0, 4.0, 8.0)]
        print(f"  {name}: breakaway current (+ at 0/4/8 mm, - at 0/4/8 mm): "
              + " ".join(f"{b:.3f}" for b in brk) + " A")
        for s in (1, -1):
            v_lin = s * np.linspace(100.0, 500.0, 6)
            fm = friction_map(ax, np.concatenate([v_lin, [s * 2000.0]]))
            line = np.polyfit(v_lin, fm.current_a[:-1], 1)
            lin = np.polyval(line, s * 2000.0)
            print(f"  {name}: {'+' if s > 0 else '-'}2000 mm/s friction current "
                  f"{fm.current_a[-1]:+.3f} A vs linear {lin:+.3f} A: "
                  f"{100 * (1 - fm.current_a[-1] / lin):.1f} % below")
        cm = cogging_map(ax)
        grid = np.linspace(cm.position_mm.min(), cm.position_mm.min() + 36.0, 4096,
                           endpoint=False)
        c = np.interp(grid, cm.position_mm, cm.loop_current_a)
        amp = np.abs(np.fft.rfft(c - c.mean())) * 2 / grid.size
        f = np.fft.rfftfreq(grid.size, grid[1] - grid[0])
        k = int(np.argmax(amp))
        print(f"  {name}: 5 mm/s loop current: FFT peak at {1 / f[k]:.2f} mm, residual "
              f"{amp[k]:.4f} A of raw {ax.cogging_amplitude_a:.3f} A")
    # 100 mm circle at 50 mm/s, smooth start, one revolution measured
    radius, speed, ramp = 100.0, 50.0, 0.5
    n = int((1.1 * 2 * np.pi * radius / speed + ramp) / T)
    t = np.arange(n) * T
    vel = np.where(t < ramp, speed * 0.5 * (1 - np.cos(np.pi * np.minimum(t, ramp) / ramp)),
                   speed)
    th = np.concatenate([[0.0], np.cumsum(vel[1:]) * T]) / radius - np.pi / 2 + 0.3
    xr, yr = 600 + radius * np.cos(th), 600 + radius * np.sin(th)
    run = simulate_machine(params, xr, yr)
    err = np.abs(np.hypot(run.x_mm - 600, run.y_mm - 600) - radius)[t > ramp + 0.2]
    print(f"  circle R 100 mm at 50 mm/s: max contour error {err.max() * 1e3:.2f} um, "
          f"mean {err.mean() * 1e3:.2f} um")


def days(n_days: int) -> None:
    """Spread of the twin over ``n_days`` days, against noise only."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench_optimize import LINUXCNC, scaled_program

    from models.artifacts import get_model
    from models.calibration import trace_residual
    from optimizer.planning.limits import MachineLimits
    from optimizer.planning.pipeline import jerk_limited_segment
    from optimizer.toolpath.formats import load_toolpath
    from optimizer.verify import verify_on_twin

    model = get_model()
    curve = scaled_program(load_toolpath(LINUXCNC / "g5_leto-xy.ngc")).segments[0].curve
    profile = jerk_limited_segment(curve, MachineLimits().scaled(0.5))
    fixed = MachineParams.from_json({"payload_max_kg": 0.0, "friction_day_variation": 0.0,
                                     "viscous_day_variation": 0.0})
    print(f"g5_leto-xy scaled to 1000 mm, jerk-limited at override 0.5 "
          f"({profile.duration_s:.3f} s), {n_days} days:")
    for label, params in (("noise only", fixed), ("another day", MachineParams.default())):
        errs, rms = [], []
        for day in range(n_days):
            check = verify_on_twin(curve, profile, params, seed=day)
            tr = check.trace
            errs.append(check.max_contour_error_mm)
            rms.append(trace_residual(model, tr.x_ref_mm, tr.y_ref_mm, tr.x_mm, tr.y_mm,
                                      tr.sample_period_s).rms_mm)
        print(f"  {label:11s}: twin max contour error {min(errs) * 1e3:.3f}..{max(errs) * 1e3:.3f}"
              f" um (spread {(max(errs) - min(errs)) * 1e3:.3f} um); default model's residual "
              f"RMS {min(rms) * 1e3:.3f}..{max(rms) * 1e3:.3f} um")


if __name__ == "__main__":
    import sys as _sys

    if "--days" in _sys.argv:
        days(int(_sys.argv[_sys.argv.index("--days") + 1]))
    else:
        main()
