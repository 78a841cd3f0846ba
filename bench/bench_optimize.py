"""The optimizer's table (issue 5): cycle times and contour errors, proven on the twin.

Paths: the butterfly (optimizer.geometry.examples.butterfly_curve, 1000 mm in the work
area) and LinuxCNC programs from tests/data/linuxcnc/, each
program scaled by one factor so its bounding box is 1000 mm wide, centred in
the 0..1200 mm work area (the files are 6..130 mm across). Every cutting
segment is planned rest to rest; cycle times are summed over the segments
(rapids are not timed).

Columns, per path and tolerance:

- ``kin``: toppra under axis velocity/acceleration limits (unbounded jerk);
- ``jerk``: the jerk-limited kinematic profile (``stages.jerk_limited_method``:
  the first pass without the contour check, retimed);
- ``override``: the jerk-limited profile (``jerk_limited_segment``: interior
  corners planned as stops, as the optimizer does) with all limits scaled by
  one factor (a feed override), bisection on the factor until the twin's actual max
  contour error is within the tolerance (12 steps);
- ``ours``: :func:`optimizer.planning.pipeline.optimize_program`; predicted max contour
  error, actual (twin, exact projection) max contour error, solve time,
  real-time factor (solve / motion time), ``ours / override``.

Then solve time against path length (butterfly with 1, 2, 4 turns, run in
interleaved rounds, best and median of ``--scaling-repeats`` rounds; the 4-turn fit has
two tangent discontinuities, planned as stops), and the work free of the machine's
drift: the samples checked (``stages.samples_checked``: every evaluation of the curve,
the differences and the NARX), in all and per sample of motion.

Every twin figure is the worst of ``--days`` days of the twin (seeds 0..N-1, default
10: payload, friction and timing differ per day, models.twin.params); ``holds`` counts
the days within the tolerance, ``m/tol`` is the margin over the tolerance.

Run: .venv/bin/python bench/bench_optimize.py [--model DIR] [--files a.ngc ...]
     [--tolerances 0.02 0.05 0.1] [--no-override] [--no-scaling] [--only-scaling]
     [--scaling-repeats 5] [--days 10]

Without ``--files``, every program in the shared folder (the README's table: most of the
time is the feed-override bisection on the twin; split over two processes it took 5 min
on this 2-core machine, and the 5 scaling rounds at two tolerances 3 min more).
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from models.constants import COMMAND_PERIOD_S, WORK_AREA_MM  # noqa: E402
from optimizer.geometry.examples import butterfly_curve  # noqa: E402
from optimizer.planning.baseline import kinematic_baseline  # noqa: E402
from optimizer.planning.limits import MachineLimits  # noqa: E402
from optimizer.planning.pipeline import (  # noqa: E402
    jerk_limited_segment,
    load_default_model,
    optimize_program,
)
from optimizer.toolpath.formats import load_toolpath  # noqa: E402
from optimizer.toolpath.program import Program, Segment  # noqa: E402
from optimizer.verify import verify_on_twin  # noqa: E402

LINUXCNC = Path(__file__).resolve().parents[1] / "tests" / "data" / "linuxcnc"
#: Every shared LinuxCNC program (the README's table).
DEFAULT_FILES = sorted(p.name for p in LINUXCNC.glob("*.ngc"))


def scaled_program(program: Program, extent_mm: float = 1000.0) -> Program:
    centre = 0.5 * sum(WORK_AREA_MM)
    return program.fitted(extent_mm, (centre, centre))


#: Days (seeds) of the twin every twin figure is the worst of (``--days``).
DAYS = 10


def twin_days(curves, profiles, days: int = DAYS) -> list[float]:
    """The twin's max contour error of the program on each of ``days`` days (seeds 0..)."""
    return [max(verify_on_twin(c, p, seed=day).max_contour_error_mm
                for c, p in zip(curves, profiles, strict=True)) for day in range(days)]


def twin_max(curves, profiles, days: int = DAYS) -> float:
    """Worst of ``days`` days of the twin (payload, friction and timing vary per day)."""
    return max(twin_days(curves, profiles, days))


def feed_override(curves, limits: MachineLimits, tol: float, steps: int = 12,
                  days: int = DAYS):
    """Largest one-factor override whose jerk-limited profiles hold ``tol`` on the twin
    (on every one of ``days`` days)."""
    def run(f: float):
        lim = limits.scaled(f)
        profs = [jerk_limited_segment(c, lim) for c in curves]
        return twin_max(curves, profs, days), profs

    err, profs = run(1.0)
    if err <= tol:
        return 1.0, sum(p.duration_s for p in profs), err
    lo, hi = 0.0, 1.0
    best = None
    for _ in range(steps):
        mid = 0.5 * (lo + hi) if lo > 0 else hi / 2.0
        e, p = run(mid)
        if e <= tol:
            lo, best = mid, (mid, sum(q.duration_s for q in p), e)
        else:
            hi = mid
        if lo > 0 and (hi - lo) / hi < 0.02:
            break
    if best is None:
        return math.nan, math.nan, math.nan
    return best


def arx_stand_in():
    """Linear ARX per axis on a twin identification run (first half fits, second validates)."""
    from models.fit import fit_arx_model
    from optimizer.excitation import identification_run
    from optimizer.verify import run_identification

    model = fit_arx_model(run_identification(identification_run(120_000, seed=5)),
                          name="arx-stand-in")
    print(f"stand-in ARX: validation free-run MSE {model.validation_mse_mm2}", flush=True)
    return model


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", type=Path, default=None)
    ap.add_argument("--files", nargs="*", default=DEFAULT_FILES)
    ap.add_argument("--tolerances", nargs="*", type=float, default=[0.02, 0.05, 0.1])
    ap.add_argument("--arx", action="store_true",
                    help="stand-in model: linear ARX fitted on a 120k-sample identification run")
    ap.add_argument("--no-butterfly", action="store_true")
    ap.add_argument("--no-scaling", action="store_true")
    ap.add_argument("--only-scaling", action="store_true")
    ap.add_argument("--no-override", action="store_true", help="skip the feed-override bisection")
    ap.add_argument("--scaling-tolerances", nargs="*", type=float, default=[0.05, 0.02])
    ap.add_argument("--scaling-repeats", type=int, default=5)
    ap.add_argument("--days", type=int, default=DAYS,
                    help="days (seeds) of the twin: every twin figure is the worst of them, "
                    "'holds' counts the days within the tolerance")
    args = ap.parse_args()
    if args.arx:
        model = arx_stand_in()
    elif args.model is None:
        model = load_default_model()
    else:
        from models.artifacts import MachineModel

        model = MachineModel.load(args.model)
    limits = MachineLimits()
    cases = []
    if not args.no_butterfly:
        cases.append(("butterfly", Program((Segment(butterfly_curve()),), source="butterfly")))
    for name in args.files:
        cases.append((name, scaled_program(load_toolpath(LINUXCNC / name))))
    head = (f"{'path':28s} {'tol':>5s} {'kin s':>7s} {'jerk s':>7s} {'ovr s':>7s} {'ovr f':>5s} "
            f"{'ours s':>7s} {'pred mm':>8s} {'twin mm':>8s} {'holds':>5s} {'solve s':>7s} "
            f"{'RTF':>5s} {'o/ovr':>5s} {'status':>10s} {'margin':>7s} {'m/tol':>5s} "
            f"{'cover':>5s} {'jl by':>10s}")
    print(f"(twin mm: worst of {args.days} days of the twin; holds: days within the "
          "tolerance; margin: the model's, m/tol: margin / tolerance; cover: its coverage)",
          flush=True)
    from models.artifacts import model_margin

    calibrated = model_margin(getattr(model, "card", {}) or {})
    cover = "-" if calibrated is None else f"{calibrated[1]:g}"
    print(head, flush=True)
    for name, program in [] if args.only_scaling else cases:
        curves = [s.curve for s in program.segments]
        kin = sum(kinematic_baseline(c, limits).cycle_time_s for c in curves)
        for tol in args.tolerances:
            t0 = time.perf_counter()
            res = optimize_program(program, tol, limits, model)
            solve = time.perf_counter() - t0
            per_day = twin_days(curves, [s.profile.timed for s in res.segments], args.days)
            twin = max(per_day)
            holding = sum(e <= tol for e in per_day)
            f, t_ovr, _ = ((math.nan, math.nan, math.nan) if args.no_override
                           else feed_override(curves, limits, tol, days=args.days))
            jl = res.jerk_limited_cycle_time_s
            print(f"{name[:28]:28s} {tol:5.2f} {kin:7.3f} {jl:7.3f} {t_ovr:7.3f} {f:5.3f} "
                  f"{res.cycle_time_s:7.3f} {res.max_contour_error_mm:8.5f} {twin:8.5f} "
                  f"{f'{holding}/{args.days}':>5s} "
                  f"{solve:7.2f} {solve / res.cycle_time_s:5.2f} "
                  f"{res.cycle_time_s / t_ovr:5.2f} {res.status.value:>10s} "
                  f"{res.segments[0].margin_mm:7.4f} "
                  f"{res.segments[0].margin_mm / tol:5.3f} {cover:>5s} "
                  f"{res.segments[0].stages.get('jerk_limited_method', '?'):>10s}", flush=True)
    if args.no_scaling:
        return
    turns_list = (1, 2, 4)
    curves = {turns: butterfly_curve(t_max=2 * math.pi * turns) for turns in turns_list}
    for tol in args.scaling_tolerances:
        print(f"\nsolve time vs path length (butterfly turns, tolerance {tol} mm; "
              f"{args.scaling_repeats} interleaved rounds of 1x, 2x, 4x)")
        # The machine is shared and its speed drifts by tens of percent over minutes:
        # the paths are run in rounds (1x, 2x, 4x, 1x, ...) so that drift falls on all
        # of them alike, and both the best and the median of the rounds are printed.
        solves: dict[int, list[float]] = {turns: [] for turns in turns_list}
        results = {}
        for _ in range(args.scaling_repeats):
            for turns in turns_list:
                t0 = time.perf_counter()
                results[turns] = optimize_program(Program((Segment(curves[turns]),)), tol,
                                                  limits, model)
                solves[turns].append(time.perf_counter() - t0)
        best = {turns: min(v) for turns, v in solves.items()}
        median = {turns: statistics.median(v) for turns, v in solves.items()}
        # The work, free of the machine's drift: samples of every check (one curve
        # evaluation, the differences, the NARX) of the segment, per sample of motion.
        checked = {turns: sum(s.stages["samples_checked"] for s in res.segments)
                   for turns, res in results.items()}
        for turns in turns_list:
            res = results[turns]
            print(f"  {turns}x  L={curves[turns].length:8.1f} mm  "
                  f"motion {res.cycle_time_s:7.3f} s  "
                  f"solve best {best[turns]:6.2f} s  median {median[turns]:6.2f} s  "
                  f"best/motion {best[turns] / res.cycle_time_s:5.2f}  "
                  f"corners {len(res.segments[0].stages['corners_mm'])} "
                  f"({res.status.value})  checked {checked[turns] / 1e6:6.2f} M samples "
                  f"= {checked[turns] * COMMAND_PERIOD_S / res.cycle_time_s:5.1f} per "
                  f"motion sample", flush=True)
        for label, d in (("best", best), ("median", median), ("checked", checked)):
            print(f"  {label:6s} 2x/1x {d[2] / d[1]:.2f}  4x/2x {d[4] / d[2]:.2f}  "
                  f"4x/1x {d[4] / d[1]:.2f}", flush=True)


if __name__ == "__main__":
    main()
