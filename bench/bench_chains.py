"""Programs as CAM systems post them, planned as one path per cutting run
(optimizer.planning.chains).

    .venv/bin/python bench/bench_chains.py                       # every table
    .venv/bin/python bench/bench_chains.py --tables chains --tolerances 0.05

Tables (one Markdown row per program and tolerance):

- ``chains``: G1 chord chains of smooth contours (the ellipse 120 x 80 and the
  5-lobed star at 0.005 mm chord tolerance, the fine ellipse of 3174 chords,
  g6_curva_delfino_v1 re-posted as chords by ``bench/chain_programs.py``): the
  cycle time of the joined plan against the same contour as one exact NURBS, the
  path deviation (certified), predicted error, margin, and the twin's max contour
  error against the chords as written; solve CPU time and RESULT.json size.
- ``arcs``: lines and tangent arcs (a slot, a rounded rectangle): joined against
  block by block from rest, the twin against the program as written.
- ``linuxcnc``: the shared multi-segment LinuxCNC programs as they are
  (g5_butterfly-xy, g6_homer_v1, g6_unipa_v1), block by block against joined.
- ``time_limit`` (not in the default run): the 219-chord ellipse at 0.05 mm without
  and with time limits of 1, 2, 4 s: wall and CPU time of the call, what each fit became.
- ``transitions`` (not in the default run): the slot and the rounded rectangle at a
  tolerance of 5 mm with path shares 0.0137 .. 1 mm: the cycle time the jerk limit leaves
  at the transitions' allowed deviation.
- ``sizes``: the ellipse as 10,010 chords and 2000 separate 2 mm cuts at 0.05 mm:
  RESULT.json with full profiles against decimated (the default above 40,000
  samples), whether the decimated JSON keeps the largest feed and error exactly,
  and the G-code export as G1 pieces against G5.2 blocks (lines, kB).

Every twin figure is the distance from the twin's measured position to the
program as written (chords, arcs, blocks), near the reference point.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import chain_programs as cp  # noqa: E402

from optimizer.planning.chains import source_segments_of, twin_error_to_program  # noqa: E402
from optimizer.planning.limits import MachineLimits  # noqa: E402
from optimizer.planning.pipeline import load_default_model, optimize_program  # noqa: E402
from optimizer.toolpath.formats import load_toolpath  # noqa: E402
from optimizer.toolpath.program import Program, Segment  # noqa: E402


def _twin_mm(result, program: Program) -> float:
    worst = 0.0
    for seg, (first, stop) in zip(result.segments, source_segments_of(result, program),
                                  strict=True):
        curve = seg.path.curve if seg.path is not None else program.segments[first].curve
        err = twin_error_to_program(curve, seg.profile.timed,
                                    list(program.segments[first:stop]))
        worst = max(worst, float(err.max()))
    return worst


def _plan(program: Program, tol: float, model, **kw):
    t0 = time.process_time()
    result = optimize_program(program, tol, MachineLimits(), model, **kw)
    cpu = time.process_time() - t0
    size = len(json.dumps(result.to_dict(), allow_nan=False))
    return result, cpu, size


def chains_table(folder: Path, tols: list[float], model) -> None:
    exact = {"ellipse_chords": cp.ellipse_nurbs(), "ellipse_fine": cp.ellipse_nurbs(),
             "star_chords": cp.star_nurbs()}
    print("| program | chords | tol mm | exact NURBS s | joined s | ratio | path dev um | "
          "predicted um | margin um | twin vs chords um | holds | solve CPU s | JSON MB |")
    print("|---" * 13 + "|")
    for name in ["ellipse_chords", "star_chords", "g6_curva_delfino_v1_chords",
                 "ellipse_fine"]:
        program = load_toolpath(folder / f"{name}.ngc")
        if name in exact:
            ref = Program((Segment(exact[name]),), source=name)
        else:
            ref = load_toolpath(cp.LINUXCNC / "g6_curva_delfino_v1.ngc")
        for tol in tols:
            ex, _, _ = _plan(ref, tol, model)
            res, cpu, size = _plan(program, tol, model, join=True)
            twin = _twin_mm(res, program)
            print(f"| {name} | {program.n_segments} | {tol:g} | {ex.cycle_time_s:.3f} | "
                  f"{res.cycle_time_s:.3f} | {res.cycle_time_s / ex.cycle_time_s:.3f} | "
                  f"{res.path_deviation_mm * 1e3:.2f} | {res.max_contour_error_mm * 1e3:.2f} | "
                  f"{res.segments[0].margin_mm * 1e3:.2f} | {twin * 1e3:.2f} | "
                  f"{'yes' if twin <= tol else 'NO'} ({res.status.value}) | {cpu:.2f} | "
                  f"{size / 1e6:.2f} |", flush=True)


def blocks_table(programs: list[tuple[str, Program]], tols: list[float], model) -> None:
    print("| program | blocks | runs | tol mm | block by block s | joined s | shorter | "
          "path dev um | twin vs program um (blocks / joined) | solve CPU s (blocks / joined) |")
    print("|---" * 10 + "|")
    for name, program in programs:
        for tol in tols:
            blk, cpu_b, _ = _plan(program, tol, model)
            res, cpu_j, _ = _plan(program, tol, model, join=True)
            tb, tj = _twin_mm(blk, program), _twin_mm(res, program)
            print(f"| {name} | {program.n_segments} | {len(res.segments)} | {tol:g} | "
                  f"{blk.cycle_time_s:.3f} | {res.cycle_time_s:.3f} | "
                  f"{1 - res.cycle_time_s / blk.cycle_time_s:.1%} | "
                  f"{res.path_deviation_mm * 1e3:.2f} | {tb * 1e3:.2f} / {tj * 1e3:.2f} | "
                  f"{cpu_b:.2f} / {cpu_j:.2f} |", flush=True)


def sizes_table(folder: Path, tol: float, model) -> None:
    from optimizer.export import export_gcode
    from optimizer.planning.result import decimate_result

    print("| program | cutting segments | runs | tol mm | status | cycle s | solve CPU s | "
          "samples | kept | JSON full MB | JSON decimated MB | peaks kept | "
          "G-code G1 lines / kB | G-code G5.2 lines / kB |")
    print("|---" * 14 + "|")
    for name in ("ellipse_10k", "many_cuts"):
        program = load_toolpath(folder / f"{name}.ngc")
        res, cpu, size = _plan(program, tol, model, join=True)
        full = res.to_dict()
        dec = decimate_result(full)
        info = dec.get("profiles", {"n_samples": sum(len(s["profile"]["s_mm"])
                                                     for s in full["segments"]),
                                    "kept": None})

        def peaks(d):
            return (max(max(s["profile"]["feed_mm_s"]) for s in d["segments"]),
                    max(max(abs(x) for x in s["predicted"]["contour_mm"])
                        for s in d["segments"]))

        g1 = export_gcode(full, program)
        g5 = export_gcode(full, program, motion_mode="g5.2")
        print(f"| {name} | {program.n_segments} | {len(res.segments)} | {tol:g} | "
              f"{res.status.value} | {res.cycle_time_s:.3f} | {cpu:.2f} | "
              f"{info['n_samples']} | {info['kept']} | {size / 1e6:.2f} | "
              f"{len(json.dumps(dec, allow_nan=False)) / 1e6:.2f} | "
              f"{'yes' if peaks(dec) == peaks(full) else 'NO'} | "
              f"{len(g1.splitlines())} / {len(g1) / 1e3:.0f} | "
              f"{len(g5.splitlines())} / {len(g5) / 1e3:.0f} |", flush=True)


def time_limit_table(folder: Path, tol: float, model, limits_s: list[float]) -> None:
    """The 219-chord ellipse without and with time limits: wall time of the whole call
    (fits, first plan, alternatives), status, and what each fit tried became."""
    program = load_toolpath(folder / "ellipse_chords.ngc")
    print("| program | tol mm | time limit s | wall s | CPU s | status | cycle s | fits tried |")
    print("|---" * 8 + "|")
    for limit in [None, *limits_s]:
        t0, c0 = time.perf_counter(), time.process_time()
        res = optimize_program(program, tol, MachineLimits(), model, join=True,
                               time_limit_s=limit)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        tried = "; ".join(
            f"{t['path_tolerance_mm'] * 1e3:.2f} um{' minimax' if t['minimax'] else ''}: "
            f"{t['status']}" for t in res.segments[0].stages["paths_tried"])
        print(f"| ellipse_chords | {tol:g} | {'-' if limit is None else f'{limit:g}'} | "
              f"{wall:.2f} | {cpu:.2f} | {res.status.value} | {res.cycle_time_s:.3f} | "
              f"{tried} |", flush=True)


def transitions_table(folder: Path, model, shares_mm: list[float]) -> None:
    """Lines and tangent arcs at a tolerance of 5 mm (the contour error does not bind) with
    the path share set: how the cycle time follows the transitions' allowed deviation."""
    print("| program | block by block s | path share mm | joined s | shorter | path dev um | "
          "heuristic jerk-limited pass s | peak feed mm/s |")
    print("|---" * 8 + "|")
    for name in ("slot", "rounded_rectangle"):
        program = load_toolpath(folder / f"{name}.ngc")
        blk = optimize_program(program, 0.05, MachineLimits(), model)
        for d in shares_mm:
            res = optimize_program(program, 5.0, MachineLimits(), model, join=True,
                                   path_tolerance_mm=d)
            seg = res.segments[0]
            print(f"| {name} | {blk.cycle_time_s:.3f} | {d:g} | {res.cycle_time_s:.4f} | "
                  f"{1 - res.cycle_time_s / blk.cycle_time_s:.1%} | "
                  f"{seg.path_deviation_mm * 1e3:.2f} | "
                  f"{res.jerk_limited_cycle_time_s:.4f} | "
                  f"{max(seg.profile.feed_mm_s):.0f} |", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tables", nargs="*", default=["chains", "arcs", "linuxcnc", "sizes"])
    ap.add_argument("--tolerances", nargs="*", type=float, default=[0.02, 0.05, 0.1])
    ap.add_argument("--programs", type=Path, default=None,
                    help="folder of bench/chain_programs.py's output (default: a fresh one)")
    args = ap.parse_args()
    model = load_default_model()
    folder = args.programs
    if folder is None:
        folder = Path(tempfile.mkdtemp(prefix="chains_"))
        cp.write_all(folder, ["g6_curva_delfino_v1"])
    if "chains" in args.tables:
        chains_table(folder, args.tolerances, model)
    if "arcs" in args.tables:
        blocks_table([(n, load_toolpath(folder / f"{n}.ngc"))
                      for n in ("slot", "rounded_rectangle")], [0.05], model)
    if "sizes" in args.tables:
        sizes_table(folder, 0.05, model)
    if "time_limit" in args.tables:
        time_limit_table(folder, 0.05, model, [1.0, 2.0, 4.0])
    if "transitions" in args.tables:
        transitions_table(folder, model, [0.0137, 0.05, 0.2, 1.0])
    if "linuxcnc" in args.tables:
        blocks_table([(n, load_toolpath(cp.LINUXCNC / f"{n}.ngc"))
                      for n in ("g5_butterfly-xy", "g6_homer_v1", "g6_unipa_v1")],
                     args.tolerances, model)


if __name__ == "__main__":
    main()
