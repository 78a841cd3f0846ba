"""Speed and scaling of the windowed feedrate NLP (optimizer.nlp), kinematic (no model).

Prints, for the butterfly path with 1, 2 and 4 turns (``butterfly_curve(t_max)``
with ``t_max = 2 pi, 4 pi, 8 pi``; path length roughly doubles per row): path
length, toppra cycle time, first-pass cycle time, NLP cycle time, NLP solve time,
real-time factor (wall solve time / NLP cycle time, and the same with CPU
time, ``time.process_time``, which the shared machine's load does not inflate),
number of windows, mean and max
per-window solve time and IPOPT iterations, and the largest limit ratio of the
output profile's backward-difference setpoints (axis_setpoints; <= 1 respects
the limits), and the number of windows that fell back to the reference.

    .venv/bin/python bench/bench_nlp.py            # 1x, 2x, 4x
    .venv/bin/python bench/bench_nlp.py --turns 1  # butterfly only
    .venv/bin/python bench/bench_nlp.py --block 16 --horizon 1024 --commit 512
    .venv/bin/python bench/bench_nlp.py --turns --toolpath g6_curva_farfalla_v1.ngc
        # first cutting segment of tests/data/linuxcnc/<file>, unscaled
"""

from __future__ import annotations

import argparse
import math
import os
import time
from pathlib import Path

import numpy as np

from optimizer.baseline import kinematic_baseline
from optimizer.examples import butterfly_curve
from optimizer.formats import load_toolpath
from optimizer.limits import MachineLimits
from optimizer.nlp import NlpOptions, limit_ratios, solve_feedrate
from optimizer.pipeline import first_pass

TOOLPATHS = str(Path(__file__).resolve().parents[1] / "tests" / "data" / "linuxcnc")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--turns", type=int, nargs="*", default=[1, 2, 4])
    ap.add_argument("--block", type=int, default=NlpOptions.block_samples)
    ap.add_argument("--horizon", type=int, default=NlpOptions.horizon_samples)
    ap.add_argument("--commit", type=int, default=NlpOptions.commit_samples)
    ap.add_argument("--max-iter", type=int, default=NlpOptions.max_iter)
    ap.add_argument("--jit", action="store_true")
    ap.add_argument("--toolpath", nargs="*", default=[],
                    help="LinuxCNC files (first segment) under tests/data/linuxcnc/")
    args = ap.parse_args()
    opt = NlpOptions(block_samples=args.block, horizon_samples=args.horizon,
                     commit_samples=args.commit, max_iter=args.max_iter, jit=args.jit)
    lim = MachineLimits()
    print(f"options: {opt}")
    print(f"load average: {os.getloadavg()}")
    hdr = ("path", "L_mm", "toppra_s", "first_pass_s", "nlp_s", "solve_s", "cpu_s", "rtf",
           "rtf_cpu",
           "windows", "win_mean_s", "win_max_s", "iters_mean", "max_limit_ratio", "fallbacks")
    print(" ".join(f"{h:>12}" for h in hdr))
    cases = [(str(turns), lambda t=turns: butterfly_curve(t_max=2 * math.pi * t))
             for turns in args.turns]
    cases += [(name[:12], lambda n=name: load_toolpath(f"{TOOLPATHS}/{n}").segments[0].curve)
              for name in args.toolpath]
    for turns, make in cases:
        curve = make()
        base = kinematic_baseline(curve, lim)
        fp = first_pass(curve, lim, base).profile
        c0 = time.process_time()
        sol = solve_feedrate(curve, lim, warm_start=fp, controllable=base, options=opt)
        cpu = time.process_time() - c0
        if sol.profile is None:
            print(f"{turns:>12} {curve.length:12.1f} {sol.status.value}: {sol.message}")
            continue
        ratios = limit_ratios(curve, sol.profile, lim)
        wt = np.array([w.solve_time_s for w in sol.windows])
        it = np.array([w.iterations for w in sol.windows])
        row = (turns, curve.length, base.cycle_time_s, fp.duration_s, sol.cycle_time_s,
               sol.solve_time_s, cpu, sol.solve_time_s / sol.cycle_time_s,
               cpu / sol.cycle_time_s, sol.n_windows,
               wt.mean(), wt.max(), it.mean(), max(ratios.values()),
               sol.extra.get("fallback_windows", 0))
        print(" ".join(f"{v:12.4g}" if isinstance(v, float) else f"{v:>12}" for v in row),
              flush=True)


if __name__ == "__main__":
    main()
