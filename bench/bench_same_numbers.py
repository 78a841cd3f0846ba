"""Print every number a plan gives, to diff two versions of the planner (a refactor must
not change a digit).

For each ``file:tolerance:planner[:join]`` row (files from tests/data/linuxcnc): the
program's cycle time, max predicted contour error and jerk-limited cycle time with
``repr`` (all digits), then per segment its status, cycle time, error and message, and
the sha256 of its profile's ``s_mm`` samples (every sample, bit for bit), and its
``stages`` JSON with sorted keys; timings (solve times, CPU seconds) are masked, the
CPU time of the row is printed on the ``==`` line (drop it before diffing).

    .venv/bin/python bench/bench_same_numbers.py g5_trident-xy.ngc:0.02:heuristic \\
        g6_curva_stella_v1.ngc:0.01:heuristic g5_nurbs-xy.ngc:0.02:nlp \\
        g6_unipa_v1.ngc:0.005:heuristic g6_curva_delfino_v1.ngc:0.02:heuristic:join \\
        g6_curva_mazatrol_v1-xy.ngc:0.05:nlp > after.txt
    diff <(sed 's/cpu=[0-9.]*s//' before.txt) <(sed 's/cpu=[0-9.]*s//' after.txt)
"""

from __future__ import annotations

import hashlib
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from optimizer.planning.limits import MachineLimits
from optimizer.planning.pipeline import load_default_model, optimize_program
from optimizer.toolpath.formats import load_toolpath

LINUXCNC = Path(__file__).resolve().parents[1] / "tests" / "data" / "linuxcnc"
TIMINGS = {"toppra_solve_time_s", "cpu_s", "build_cpu_s", "solver_cpu_s"}


def masked(obj: Any) -> Any:
    """``obj`` with every timing replaced by ``"<t>"``."""
    if isinstance(obj, dict):
        return {k: ("<t>" if k in TIMINGS else masked(v)) for k, v in obj.items()}
    if isinstance(obj, list):
        return [masked(v) for v in obj]
    return obj


def main() -> None:
    if len(sys.argv) < 2 or "-h" in sys.argv or "--help" in sys.argv:
        print(__doc__)
        return
    model = load_default_model()
    for row in sys.argv[1:]:
        name, tol, planner, *rest = row.split(":")
        t0 = time.process_time()
        res = optimize_program(load_toolpath(LINUXCNC / name), float(tol), MachineLimits(),
                               model, planner=planner, join=rest == ["join"])
        print(f"== {name} tol={float(tol)} planner={planner} cpu={time.process_time() - t0:.1f}s")
        print(f"cycle {res.cycle_time_s!r} err {res.max_contour_error_mm!r} "
              f"jl {res.jerk_limited_cycle_time_s!r}")
        for seg in res.segments:
            data = seg.to_dict()
            digest = hashlib.sha256(np.ascontiguousarray(seg.profile.s_mm).tobytes()).hexdigest()
            print(f" seg {seg.index} {seg.status.value} {seg.cycle_time_s!r} "
                  f"{seg.predicted.max_contour_error_mm!r} {seg.message!r} s_mm {digest[:16]}")
            print("  stages", json.dumps(masked(data["stages"]), sort_keys=True))
            print("  keys", sorted(data))


if __name__ == "__main__":
    main()
