"""The shared LinuxCNC programs as they are (not scaled), at tight tolerances, on the twin.

For every program in tests/data/linuxcnc and every tolerance: the
jerk-limited and our cycle time (summed over cutting segments), our predicted
and the twin's actual max contour error, the solve time, and the status; one
Markdown row per program (the README's table).

    .venv/bin/python bench/bench_programs.py                        # 0.01 and 0.02 mm
    .venv/bin/python bench/bench_programs.py --tolerances 0.005 0.01 --days 10

The twin figure is the worst of ``--days`` days of the twin (seeds 0..N-1, default 10),
with the count of days within the tolerance; the margin is reported over the tolerance.

The programs are 6..130 mm across, so feeds are low and the friction the model
has learnt weighs more than on the scaled table of ``bench_optimize.py``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from optimizer.planning.limits import MachineLimits
from optimizer.planning.pipeline import load_default_model, optimize_program
from optimizer.toolpath.formats import load_toolpath
from optimizer.verify import verify_on_twin

LINUXCNC = Path(__file__).resolve().parents[1] / "tests" / "data" / "linuxcnc"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tolerances", nargs="*", type=float, default=[0.01, 0.02])
    ap.add_argument("--files", nargs="*", default=None, help="file names in the folder")
    ap.add_argument("--days", type=int, default=10,
                    help="days (seeds) of the twin; the twin figure is the worst of them")
    args = ap.parse_args()
    model = load_default_model()
    files = (sorted(LINUXCNC.glob("*.ngc")) if args.files is None
             else [LINUXCNC / f for f in args.files])
    tols = " | ".join(f"ours {t:g} mm s | predicted / twin um | days held | margin / tol"
                      for t in args.tolerances)
    print(f"| program | segments | jerk-limited s | {tols} | solve s "
          + " / ".join(f"{t:g}" for t in args.tolerances) + " | status |")
    print("|---" * (5 + 4 * len(args.tolerances)) + "|")
    for path in files:
        program = load_toolpath(path)
        cells, solves, statuses, jerk = [], [], [], float("nan")
        for tol in args.tolerances:
            t0 = time.perf_counter()
            result = optimize_program(program, tol, MachineLimits(), model)
            solves.append(time.perf_counter() - t0)
            per_day = [max(float(np.abs(verify_on_twin(seg.curve, res.profile.timed, seed=day)
                                        .contour_error_mm).max())
                           for seg, res in zip(program.segments, result.segments, strict=True))
                       for day in range(args.days)]
            twin = max(per_day)
            held = sum(e <= tol for e in per_day)
            margin = result.segments[0].margin_mm if result.segments else float("nan")
            jerk = result.jerk_limited_cycle_time_s
            cells.append(f"{result.cycle_time_s:.3f} | {result.max_contour_error_mm * 1e3:.2f} / "
                         f"{twin * 1e3:.2f} | {held}/{args.days} | {margin / tol:.3f}")
            statuses.append(result.status.value)
        print(f"| {path.stem} | {len(program.segments)} | {jerk:.3f} | " + " | ".join(cells)
              + " | " + " / ".join(f"{s:.2f}" for s in solves) + " | "
              + " / ".join(statuses) + " |", flush=True)


if __name__ == "__main__":
    main()
