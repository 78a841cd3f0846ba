"""The OCP pass by pass on the first segment of a program: each pass warm-started from
the last one's answer (``plan_ocp`` directly, as ``OcpOptions.passes`` chains them in the
pipeline, but continuing past a refused pass is not done here either).

For every pass: the OCP's status and message, its cycle time, the pipeline's check
(limit ratio, predicted contour error against the target), CPU time
(``time.process_time``) and the feed at the arc lengths given by ``--at``.

    .venv/bin/python bench/probe_passes.py --file g5_nurbs-xy.ngc --tolerance 0.05 --passes 3
    .venv/bin/python bench/probe_passes.py ... --slow 0.97   # passes 2.. from a slowed answer
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from optimizer.planning.constraints import ContourBound
from optimizer.planning.evaluation import check_profile
from optimizer.planning.limits import MachineLimits
from optimizer.planning.ocp import OcpOptions, OcpStatus, plan_ocp
from optimizer.planning.pipeline import load_default_model, optimize_segment, time_scaled
from optimizer.toolpath.formats import load_toolpath

LINUXCNC = Path(__file__).resolve().parents[1] / "tests" / "data" / "linuxcnc"


def _feed_at(profile: object, at: list[float]) -> str:
    s = np.asarray(profile.s_mm)  # type: ignore[attr-defined]
    v = np.gradient(s, profile.sample_period_s)  # type: ignore[attr-defined]
    return ", ".join(f"{x:g} mm: {np.interp(x, s, v):.1f}" for x in at)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--file", default="g5_nurbs-xy.ngc")
    ap.add_argument("--tolerance", type=float, default=0.05)
    ap.add_argument("--passes", type=int, default=3)
    ap.add_argument("--at", nargs="*", type=float, default=[1.0, 2.0, 3.0],
                    help="arc lengths, mm, where the feed is printed")
    ap.add_argument("--slow", type=float, default=1.0,
                    help="warm start passes 2.. from the last answer run at this factor of "
                         "its speed (time_scaled; < 1 is slower)")
    args = ap.parse_args()
    model, limits = load_default_model(), MachineLimits()
    curve = load_toolpath(LINUXCNC / args.file).segments[0].curve
    heur = optimize_segment(curve, args.tolerance, limits, model, planner="heuristic")
    bound = ContourBound(args.tolerance, heur.margin_mm)
    warm = heur.profile.timed
    print(f"{args.file} {args.tolerance} mm, L {curve.length:.3f} mm, target "
          f"{bound.target_mm:.4f} mm; CPU times time.process_time, shared machine")
    print(f"heuristic: {warm.duration_s:.5f} s; feed mm/s at {_feed_at(warm, args.at)}")
    for k in range(1, args.passes + 1):
        c0 = time.process_time()
        res = plan_ocp(curve, limits, model, bound.target_mm, warm, options=OcpOptions())
        cpu = time.process_time() - c0
        if res.status is not OcpStatus.OK or res.profile is None:
            print(f"pass {k}: {res.status}: {res.message} ({cpu:.1f} CPU s, "
                  f"{len(res.windows)} windows)")
            break
        chk = check_profile(curve, res.profile, limits, model)
        print(f"pass {k}: {res.profile.duration_s:.5f} s, limit ratio {chk.worst:.5f}, "
              f"predicted {chk.max_contour_error_mm:.4f} mm, {cpu:.1f} CPU s, "
              f"{len(res.windows)} windows, converged {res.converged}; feed mm/s at "
              f"{_feed_at(res.profile, args.at)}", flush=True)
        if res.profile.duration_s >= warm.duration_s:
            break
        warm = res.profile if args.slow == 1.0 else time_scaled(res.profile, args.slow)


if __name__ == "__main__":
    main()
