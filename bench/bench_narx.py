"""NARX following-error predictor: accuracy, training time, free-run speed, peer comparison.

Runs the default identification excitation on the default twin (455,559 samples
per axis at 250 us; first half trains, second half validates), trains the
default NARX of each axis and prints

- free-run (closed-loop) MSE on the validation half, mm^2, against the paper's
  6.59e-4 (X) and 4.75e-4 (Y);
- the same for the series-parallel weights alone and for a least-squares
  linear ARX with the same delays;
- training time of both axes (wall clock, this machine);
- free-run speed of the numba simulator, samples/s (single run and batched);
- optionally (``--sysidentpy``) SysIdentPy's NARXNN on the same data.

Usage::

    .venv/bin/python bench/bench_narx.py                        # train + figures
    .venv/bin/python bench/bench_narx.py --save models/registry/default
    .venv/bin/python bench/bench_narx.py --model models/registry/default  # no training
    .venv/bin/python bench/bench_narx.py --calibrate models/registry/default --coverage 0.99
    .venv/bin/python bench/bench_narx.py --sysidentpy --sysidentpy-epochs 20

``--save`` writes the model with its card (training-data hash of the default
run) and calibrates its margin (``calibrate_model``: split-conformal over
windows of another identification run and of jerk-limited runs of the shared
LinuxCNC programs, each on another day of the twin), which is how the shipped
default model is made; ``--calibrate DIR`` redoes only the calibration.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from narx_data import IdentSignals, default_identification_signals, describe  # noqa: E402

from models.artifacts import MachineModel, load_model  # noqa: E402
from models.linear_arx import ArxRegressor  # noqa: E402
from models.narx import NarxRegressor, free_run_mse  # noqa: E402

PAPER_MSE_MM2 = {"x": 6.59e-4, "y": 4.75e-4}
PAPER_SP_ONLY_MM2 = 5e-1
DEFAULT_SETTINGS = {"series_parallel_epochs": 100, "parallel_epochs": 400, "patience": 15,
                    "window_lengths": (2000,), "parallel_init": "best", "random_state": 0}


def train_axis(sig: IdentSignals, ax: str, progress: bool, **settings) -> NarxRegressor:
    u, e, uv, ev = sig.split(ax)
    kw = {**DEFAULT_SETTINGS, **settings}
    return NarxRegressor(progress=progress, **kw).fit(u, e, uv, ev)


def speed(reg: NarxRegressor, u: np.ndarray, e0: np.ndarray, repeats: int = 7) -> dict:
    reg.simulate(u[:100], e0)  # compiled already; warm caches
    best = cpu = np.inf
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.thread_time()
        reg.simulate(u, e0)
        best = min(best, time.perf_counter() - t0)
        cpu = min(cpu, time.thread_time() - c0)
    batch = np.tile(u[: 20_000], (64, 1))
    reg.simulate_batch(batch[:, :100])
    bbest = np.inf
    for _ in range(3):
        t0 = time.perf_counter()
        reg.simulate_batch(batch)
        bbest = min(bbest, time.perf_counter() - t0)
    return {"free_run_s": best, "samples_per_s": u.size / best,
            "cpu_samples_per_s": u.size / cpu,
            "batch_samples_per_s": batch.size / bbest}


def sysidentpy_axis(sig: IdentSignals, ax: str, epochs: int, norm: tuple[float, ...]) -> dict:
    """SysIdentPy NARXNN with the paper's lags (y 1..4, u 1..5) and a 6-tanh net.

    SysIdentPy trains one-step-ahead (series-parallel) with Adam and mini-batches;
    its network sees the same normalized signals as ours (its tanh would
    saturate on raw mm/s). Free-run prediction is its own ``predict``.
    """
    import torch
    from sysidentpy.basis_function import Polynomial
    from sysidentpy.neural_network import NARXNN
    from torch import nn

    torch.set_num_threads(2)
    um, us, ym, ys = norm
    u, e, uv, ev = sig.split(ax)
    x_n = ((u - um) / us).reshape(-1, 1)
    y_n = ((e - ym) / ys).reshape(-1, 1)
    model = NARXNN(ylag=4, xlag=5, basis_function=Polynomial(degree=1), epochs=epochs,
                   batch_size=512, learning_rate=3e-3, train_percentage=100, random_state=0)
    model.net = nn.Sequential(nn.Linear(9, 6), nn.Tanh(), nn.Linear(6, 1))
    t0 = time.perf_counter()
    model.fit(X=x_n, y=y_n)
    t_fit = time.perf_counter() - t0
    xv = ((uv - um) / us).reshape(-1, 1)
    yv = ((ev - ym) / ys).reshape(-1, 1)
    t0 = time.perf_counter()
    yhat = model.predict(X=xv, y=yv[:5]).ravel() * ys + ym
    t_pred = time.perf_counter() - t0
    return {"epochs": epochs, "train_s": t_fit, "free_run_s": t_pred,
            "samples_per_s": uv.size / t_pred, "free_run_mse_mm2": free_run_mse(ev, yhat, 5)}


#: Calibration data of the default model: another identification run on another day,
#: and the jerk-limited profiles of every other shared LinuxCNC program (scaled to
#: 1000 mm) at three feed overrides, each on its own day of the twin.
CALIBRATION_IDENT_SEED = 1
CALIBRATION_OVERRIDES = (1.0, 0.5, 0.2)
CALIBRATION_DAY0 = 101


def calibration_traces(progress: bool = True):
    """(label, Trace) pairs the model never trained on, for its split-conformal margin."""
    from models.traces import Trace
    from models.twin import MachineParams, simulate_machine
    from optimizer.excitation import identification_run
    from optimizer.planning.limits import MachineLimits
    from optimizer.planning.pipeline import jerk_limited_segment
    from optimizer.verify import verify_on_twin

    params = MachineParams.default()
    sp = identification_run(seed=CALIBRATION_IDENT_SEED).setpoints
    run = simulate_machine(params, sp.x_mm, sp.y_mm, seed=CALIBRATION_IDENT_SEED)
    yield (f"identification run seed {CALIBRATION_IDENT_SEED}, day {CALIBRATION_IDENT_SEED}",
           Trace.from_run(sp.x_mm, sp.y_mm, run))
    from bench_optimize import DEFAULT_FILES, LINUXCNC, scaled_program

    from optimizer.toolpath.formats import load_toolpath

    day = CALIBRATION_DAY0
    for name in DEFAULT_FILES[::2]:
        program = scaled_program(load_toolpath(LINUXCNC / name))
        for factor in CALIBRATION_OVERRIDES:
            limits = MachineLimits().scaled(factor)
            for k, seg in enumerate(program.segments):
                profile = jerk_limited_segment(seg.curve, limits)
                check = verify_on_twin(seg.curve, profile, params, seed=day)
                yield f"{name} segment {k} override {factor:g} day {day}", check.trace
                day += 1
        if progress:
            print(f"  calibration: {name} done", flush=True)


def calibrate_model(model: MachineModel, coverage: float, progress: bool = True) -> dict:
    """The card's ``calibration`` entry for ``model`` from :func:`calibration_traces`."""
    from models.calibration import calibrate, trace_residual

    scores, sources, sq, n = [], [], 0.0, 0
    for label, tr in calibration_traces(progress):
        res = trace_residual(model, tr.x_ref_mm, tr.y_ref_mm, tr.x_mm, tr.y_mm,
                             tr.sample_period_s)
        scores.append(res.window_scores_mm)
        sources.append(label)
        sq += float(np.sum(res.contour_residual_mm ** 2))
        n += res.contour_residual_mm.size
    cal = calibrate(scores, coverage=coverage, sources=sources,
                    residual_rms_mm=float(np.sqrt(sq / n)))
    return cal.to_dict()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", type=Path, help="evaluate this model directory, no training")
    ap.add_argument("--save", type=Path, help="write the trained model (card + safetensors)")
    ap.add_argument("--calibrate", type=Path, help="only (re)calibrate the margin of this "
                    "model directory (writes its card's calibration) and exit")
    ap.add_argument("--coverage", type=float, default=0.99,
                    help="coverage of the calibrated margin (per 0.25 s window)")
    ap.add_argument("--sysidentpy", action="store_true", help="also run SysIdentPy NARXNN")
    ap.add_argument("--sysidentpy-epochs", type=int, default=20)
    ap.add_argument("--no-progress", action="store_true")
    ap.add_argument("--json", type=Path, help="also write the figures to this JSON file")
    ap.add_argument("--parallel-epochs", type=int, default=DEFAULT_SETTINGS["parallel_epochs"],
                    help="closed-loop LM epochs per axis (early stopping may end sooner)")
    args = ap.parse_args()
    DEFAULT_SETTINGS["parallel_epochs"] = args.parallel_epochs
    if args.calibrate is not None:
        write_calibration(args.calibrate, args.coverage)
        return

    sig = default_identification_signals()
    print(f"identification data: {sig.n} samples/axis, {sig.n_train} train, "
          f"{sig.n - sig.n_train} validate; generated in {sig.generation_time_s:.1f} s; "
          f"sha256 {sig.sha256[:16]}...")
    results: dict[str, dict] = {}
    regs: dict[str, NarxRegressor] = {}
    t_train = 0.0
    loaded = load_model(args.model) if args.model else None
    for ax in "xy":
        u, e, uv, ev = sig.split(ax)
        arx = ArxRegressor().fit(u, e)
        r: dict[str, float] = {"arx_free_run_mse_mm2": arx.score(uv, ev)}
        if loaded is not None:
            reg = loaded.axes[ax]
            card_m = loaded.card["axes"][ax].get("metrics", {})
            r["series_parallel_free_run_mse_mm2"] = card_m.get(
                "series_parallel_free_run_mse_mm2", float("nan"))
        else:
            t0 = time.perf_counter()
            reg = train_axis(sig, ax, progress=not args.no_progress)
            r["train_s"] = time.perf_counter() - t0
            t_train += r["train_s"]
            r["series_parallel_free_run_mse_mm2"] = reg.metrics_[
                "series_parallel_free_run_mse_mm2"]
            r["stages"] = {k: (s.epochs_run, s.best_epoch, s.stopped, round(s.time_s, 1))
                           for k, s in reg.stages_.items()}
            r["parallel_init_scores_mm2"] = getattr(reg, "parallel_init_scores_", {})
        regs[ax] = reg
        r["free_run_mse_mm2"] = reg.score(uv, ev)
        r["one_step_mse_mm2"] = float(np.mean((reg.predict(uv, ev) - ev)[5:] ** 2))
        r.update(speed(reg, uv, ev[: reg.max_feedback_delay]))
        r["error_var_mm2"] = float(np.var(ev))
        results[ax] = r

    print("\n| axis | NARX free run MSE mm^2 | paper | ratio | series-parallel only | "
          "linear ARX | one-step | train s | free run ms (samples/s) | per CPU-s | "
          "batch samples/s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for ax, r in results.items():
        print(f"| {ax.upper()} | {r['free_run_mse_mm2']:.3e} | {PAPER_MSE_MM2[ax]:.2e} | "
              f"{r['free_run_mse_mm2'] / PAPER_MSE_MM2[ax]:.1e} | "
              f"{r['series_parallel_free_run_mse_mm2']:.3e} | {r['arx_free_run_mse_mm2']:.3e} | "
              f"{r['one_step_mse_mm2']:.2e} | {r.get('train_s', float('nan')):.1f} | "
              f"{r['free_run_s'] * 1e3:.1f} ({r['samples_per_s'] / 1e6:.1f} M) | "
              f"{r['cpu_samples_per_s'] / 1e6:.1f} M | "
              f"{r['batch_samples_per_s'] / 1e6:.1f} M |")
    if loaded is None:
        print(f"\ntraining time, both axes: {t_train:.1f} s (limit 600 s)")
        for ax, r in results.items():
            print(f"  {ax}: stages {r['stages']}, closed-loop start candidates "
                  f"{r['parallel_init_scores_mm2']}")
    print(f"machine load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores "
          "(wall-clock rates are shared; per CPU-s counts this thread's CPU time only)")
    print("validation error variance (mm^2): "
          + ", ".join(f"{ax} {r['error_var_mm2']:.3e}" for ax, r in results.items()))

    if args.save and loaded is None:
        model = MachineModel.from_regressors(
            regs["x"], regs["y"], name=args.save.name, training_data_sha256=sig.sha256,
            training_data={**describe(), "n_samples": sig.n, "n_train": sig.n_train,
                           "n_validate": sig.n - sig.n_train,
                           "machine_fingerprint": sig.machine_fingerprint,
                           "excitation_sha256": sig.excitation_sha256},
            notes="trained by bench/bench_narx.py --save")
        model.card["training_settings"] = {k: list(v) if isinstance(v, tuple) else v
                                           for k, v in DEFAULT_SETTINGS.items()}
        model.card["training_time_s"] = round(t_train, 1)
        for ax in "xy":
            model.card["axes"][ax]["metrics"]["arx_free_run_mse_mm2"] = results[ax][
                "arx_free_run_mse_mm2"]
        out = model.save(args.save)
        print(f"saved to {out}")
        write_calibration(out, args.coverage)

    if args.sysidentpy:
        print(f"\nSysIdentPy NARXNN, {args.sysidentpy_epochs} Adam epochs (limited so the run "
              "takes minutes), series-parallel training, same lags and 6 tanh neurons:")
        print("| axis | free run MSE mm^2 | train s | free run s (samples/s) | ours: MSE, "
              "train s, free run s |")
        print("|---|---|---|---|---|")
        for ax in "xy":
            reg = regs[ax]
            s = sysidentpy_axis(sig, ax, args.sysidentpy_epochs,
                                (reg.u_mean_, reg.u_std_, reg.y_mean_, reg.y_std_))
            r = results[ax]
            print(f"| {ax.upper()} | {s['free_run_mse_mm2']:.3e} | {s['train_s']:.1f} | "
                  f"{s['free_run_s']:.2f} ({s['samples_per_s'] / 1e3:.0f} k) | "
                  f"{r['free_run_mse_mm2']:.3e}, {r.get('train_s', float('nan')):.1f}, "
                  f"{r['free_run_s']:.4f} |")
            results[ax]["sysidentpy"] = s
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=1, default=str))


def write_calibration(directory: Path, coverage: float) -> None:
    """Calibrate the model in ``directory`` and write the entry into its card."""
    t0 = time.process_time()
    model = load_model(directory)
    cal = calibrate_model(model, coverage)
    card_path = directory / "card.json"
    card = json.loads(card_path.read_text())
    card["calibration"] = cal
    card_path.write_text(json.dumps(card, indent=2) + "\n")
    print(f"calibration ({time.process_time() - t0:.0f} s CPU): margin "
          f"{cal['margin_mm'] * 1e3:.2f} um at coverage {cal['coverage']:g} over "
          f"{cal['n_calibration']} windows of {cal['window_s']:g} s; residual RMS "
          f"{cal['residual_rms_mm'] * 1e3:.3f} um; largest window "
          f"{cal['scores_mm'][-1] * 1e3:.2f} um")


if __name__ == "__main__":
    main()
