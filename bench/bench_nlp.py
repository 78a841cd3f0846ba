"""The receding-horizon OCP (``planner="nlp"``) beside the heuristic, on the twin.

For every path and tolerance: the heuristic's cycle time (first pass + retime), the
NLP planner's (the OCP warm-started from it; the heuristic's where the OCP does not
beat it), their ratio, who planned each segment and why, the OCP's CPU time
(``time.process_time``: the shared machine's load does not inflate it) and its
real-time factor (CPU time / motion time), solver iterations, whether every window
converged, and the twin's actual max contour error of the NLP planner's answer.

    .venv/bin/python bench/bench_nlp.py                                  # programs as they are
    .venv/bin/python bench/bench_nlp.py --files g6_curva_mazatrol_v1-xy.ngc --tolerances 0.05
    .venv/bin/python bench/bench_nlp.py --scaled --tolerances 0.02 0.05 0.1   # 1000 mm table
    .venv/bin/python bench/bench_nlp.py --butterfly 1 2 4 --tolerances 0.05   # scaling
    .venv/bin/python bench/bench_nlp.py --files ... --solver fatrop
    .venv/bin/python bench/bench_nlp.py --files ... --hessian limited-memory   # L-BFGS
    .venv/bin/python bench/bench_nlp.py --files ... --jit      # compiled stage functions
    .venv/bin/python bench/bench_nlp.py --arcs --tolerances 0.05   # slot, rounded rectangle
    .venv/bin/python bench/bench_nlp.py --files ... --passes 3   # OcpOptions.passes

``--passes K``: up to K OCP passes per piece, each from the last one's answer; the
"passes" column lists each piece's passes as cycle time (s) and outcome.

``--arcs``: the lines-and-arcs programs of ``bench/chain_programs.py`` (a slot, a rounded
rectangle) joined into one path per cutting run, with the heuristic block by block from
rest as a further column ("vs blocks": 1 - joined / block by block).

The last line is the geometric mean of NLP / heuristic over the rows.
"""

from __future__ import annotations

import argparse
import math
import os
import time
from pathlib import Path

import numpy as np

from optimizer.geometry.examples import butterfly_curve
from optimizer.planning.limits import MachineLimits
from optimizer.planning.pipeline import load_default_model, optimize_program
from optimizer.toolpath.formats import load_toolpath
from optimizer.toolpath.program import Program, Segment
from optimizer.verify import verify_on_twin

LINUXCNC = Path(__file__).resolve().parents[1] / "tests" / "data" / "linuxcnc"


def _reports(result: object) -> list[list[dict]]:
    """Each segment's planner reports (one per piece of a joined run)."""
    out = []
    for seg in result.segments:  # type: ignore[attr-defined]
        pieces = seg.stages.get("pieces")
        out.append([r.get("planner", {}) for r in pieces] if pieces else [
            seg.stages.get("planner", {})])
    return out


def _planners(result: object) -> tuple[str, str, float, int, bool, dict[str, float]]:
    """Who planned the segments, the reasons, the OCP CPU time, iterations, converged, and
    the solver's CPU time by part (``build``: building the solver, with its compiler)."""
    who, reasons, cpu, iters, conv = [], set(), 0.0, 0, True
    split: dict[str, float] = {}
    for reports in _reports(result):
        for rep in reports:
            who.append(rep.get("planner", "?"))
            if rep.get("planner") != "nlp" and rep.get("reason"):
                reasons.add(str(rep["reason"])[:90])
            cpu += float(rep.get("cpu_s", 0.0))
            iters += int(rep.get("iterations", 0))
            conv = conv and bool(rep.get("converged", False))
            for k, v in rep.get("solver_cpu_s", {}).items():
                split[k] = split.get(k, 0.0) + v
            split["build"] = split.get("build", 0.0) + float(rep.get("build_cpu_s", 0.0))
    n_nlp = sum(w == "nlp" for w in who)
    return f"nlp {n_nlp}/{len(who)}", "; ".join(sorted(reasons)), cpu, iters, conv, split


def _followed(result: object) -> int:
    """Failed windows whose stretch followed the warm start, over the NLP-planned pieces."""
    n = 0
    for reports in _reports(result):
        n += sum(int(r.get("windows_followed") or 0) for r in reports
                 if r.get("planner") == "nlp")
    return n


def _passes(result: object) -> str:
    """Each piece's OCP passes: cycle time (s, ``-`` without a profile) and outcome."""
    rows = []
    for seg in result.segments:  # type: ignore[attr-defined]
        reports = seg.stages.get("pieces")
        reports = [r.get("planner", {}) for r in reports] if reports else [
            seg.stages.get("planner", {})]
        for rep in reports:
            ps = rep.get("passes")
            if ps:
                rows.append(", ".join(
                    ("-" if p["cycle_time_s"] is None else f"{p['cycle_time_s']:.5f}")
                    + f" {p['outcome']} ({p['cpu_s']:.1f} CPU s"
                    + (f": {p['reason'][:120]}" if p.get("reason") else "") + ")"
                    for p in ps))
    return "; ".join(rows) or "-"


def _split(split: dict[str, float]) -> str:
    """The solver's CPU time and the shares of the Hessian, the constraint Jacobian and the
    constraints in it."""
    tot = split.get("total", 0.0)
    if tot <= 0.0:
        return "- | -"
    parts = (split.get(k, 0.0) / tot for k in ("nlp_hess_l", "nlp_jac_g", "nlp_g"))
    return f"{tot:.2f} | " + " / ".join(f"{100 * x:.0f} %" for x in parts)


def _cpu() -> float:
    """CPU time of this process and its finished children (the ``jit`` compiler), s."""
    t = os.times()
    return time.process_time() + t.children_user + t.children_system


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tolerances", nargs="*", type=float, default=[0.01, 0.02])
    ap.add_argument("--files", nargs="*", default=None, help="file names in the folder")
    ap.add_argument("--scaled", action="store_true", help="fit each program to 1000 mm")
    ap.add_argument("--butterfly", nargs="*", type=int, default=None,
                    help="butterfly paths with these numbers of turns (no programs)")
    ap.add_argument("--solver", default="ipopt", choices=("ipopt", "fatrop"))
    ap.add_argument("--hessian", default="exact", choices=("exact", "limited-memory"),
                    help="IPOPT's Hessian of the Lagrangian (OcpOptions.hessian)")
    ap.add_argument("--lbfgs-history", type=int, default=6,
                    help="L-BFGS pairs with --hessian limited-memory")
    ap.add_argument("--jit", action="store_true",
                    help="compile the stage function and its derivatives (OcpOptions.jit)")
    ap.add_argument("--passes", type=int, default=1,
                    help="OCP passes per piece (OcpOptions.passes)")
    ap.add_argument("--pass-speed", type=float, default=None,
                    help="OcpOptions.pass_speed (default: the option's)")
    ap.add_argument("--max-iter", type=int, default=None,
                    help="iteration limit per window solve (OcpOptions.max_iter)")
    ap.add_argument("--no-reversal", action="store_true",
                    help="the no-reversal terminal row (OcpOptions.no_reversal)")
    ap.add_argument("--follows", type=int, default=None,
                    help="failed windows per run that may follow the warm start "
                         "(OcpOptions.follows; 0: a failed window fails the piece)")
    ap.add_argument("--no-rescue", action="store_true",
                    help="no second run with the no-reversal row after a failed one "
                         "(OcpOptions.rescue_no_reversal=False)")
    ap.add_argument("--commit-stages", type=int, default=None,
                    help="stages a window commits (OcpOptions.commit_stages)")
    ap.add_argument("--no-twin", action="store_true")
    ap.add_argument("--arcs", action="store_true",
                    help="the slot and the rounded rectangle, joined (no other paths)")
    args = ap.parse_args()
    model = load_default_model()
    limits = MachineLimits()
    if args.arcs and (args.hessian != "exact" or args.jit):
        ap.error("--arcs plans with the default OcpOptions (--hessian, --jit are not passed)")
    if args.arcs:
        _arcs(args.tolerances, limits, model, args.solver)
        return
    cases: list[tuple[str, Program]] = []
    if args.butterfly:
        for turns in args.butterfly:
            curve = butterfly_curve(t_max=2 * math.pi * turns)
            cases.append((f"butterfly x{turns}", Program((Segment(curve),))))
    else:
        files = (sorted(LINUXCNC.glob("*.ngc")) if args.files is None
                 else [LINUXCNC / f for f in args.files])
        for path in files:
            prog = load_toolpath(path)
            if args.scaled:
                prog = prog.fitted(1000.0, (600.0, 600.0))
            cases.append((path.stem, prog))
    ocp_options = None
    if (args.hessian != "exact" or args.jit or args.passes != 1
            or args.pass_speed is not None or args.max_iter is not None
            or args.no_reversal or args.follows is not None or args.no_rescue
            or args.commit_stages is not None):
        from optimizer.planning.ocp import OcpOptions

        speed = {} if args.pass_speed is None else {"pass_speed": args.pass_speed}
        if args.max_iter is not None:
            speed["max_iter"] = args.max_iter
        if args.follows is not None:
            speed["follows"] = args.follows
        if args.no_rescue:
            speed["rescue_no_reversal"] = False
        if args.commit_stages is not None:
            speed["commit_stages"] = args.commit_stages
        ocp_options = OcpOptions(solver=args.solver, hessian=args.hessian,
                                 lbfgs_history=args.lbfgs_history, jit=args.jit,
                                 passes=args.passes, no_reversal=args.no_reversal,
                                 **speed)
    hess = (args.hessian if args.hessian == "exact"
            else f"{args.hessian} ({args.lbfgs_history} pairs)")
    print(f"solver {args.solver}, Hessian {hess}, jit {args.jit}, passes {args.passes}, "
          f"max_iter {args.max_iter or 'default'}, no reversal {args.no_reversal}, "
          f"follows {'default' if args.follows is None else args.follows}, "
          f"rescue {not args.no_rescue}, "
          f"commit stages {args.commit_stages or 'default'}; "
          "CPU times (time.process_time, with the compiler's), shared machine")
    print("| path | tol mm | heuristic s | nlp s | nlp/heuristic | planned | nlp CPU s | RTF "
          "| iterations | converged | twin mm | solver CPU s | of it Hessian / Jacobian / g "
          "| ms per iteration | build CPU s | passes | followed | reason |")
    print("|---" * 18 + "|")
    ratios = []
    solve_cpu: dict[tuple[str, float], float] = {}
    for name, prog in cases:
        for tol in args.tolerances:
            heur = optimize_program(prog, tol, limits, model, planner="heuristic")
            c0 = _cpu()
            nlp = optimize_program(prog, tol, limits, model, planner="nlp", solver=args.solver,
                                   ocp_options=ocp_options)
            cpu_all = _cpu() - c0
            who, why, cpu, iters, conv, split = _planners(nlp)
            followed = _followed(nlp)
            twin = float("nan")
            if not args.no_twin:
                twin = max(float(np.abs(verify_on_twin(seg.curve, res.profile.timed)
                                        .contour_error_mm).max())
                           for seg, res in zip(prog.segments, nlp.segments, strict=True))
            r = nlp.cycle_time_s / heur.cycle_time_s
            ratios.append(r)
            solve_cpu[(name, tol)] = cpu
            print(f"| {name} | {tol:g} | {heur.cycle_time_s:.4f} | {nlp.cycle_time_s:.4f} | "
                  f"{r:.4f} | {who} | {cpu:.2f} ({cpu_all:.2f}) | "
                  f"{cpu / nlp.cycle_time_s:.2f} | {iters} | {conv} | {twin:.5f} | "
                  f"{_split(split)} | {1e3 * split.get('total', 0.0) / max(iters, 1):.1f} | "
                  f"{split.get('build', 0.0):.2f} | {_passes(nlp)} | {followed} | {why} |",
                  flush=True)
    if ratios:
        print(f"geometric mean nlp/heuristic: {math.exp(np.mean(np.log(ratios))):.4f} "
              f"over {len(ratios)} rows; longest {max(ratios):.4f}")
    if args.butterfly and len(args.butterfly) > 1:
        first = args.butterfly[0]
        for tol in args.tolerances:
            for turns in args.butterfly[1:]:
                ratio = (solve_cpu[(f"butterfly x{turns}", tol)]
                         / solve_cpu[(f"butterfly x{first}", tol)])
                print(f"{tol:g} mm: NLP CPU x{turns} / x{first} = {ratio:.3f} "
                      f"(path {turns / first:g}x as long)")


def _arcs(tols: list[float], limits: MachineLimits, model: object, solver: str) -> None:
    """Slot and rounded rectangle: block by block (heuristic) against joined (heuristic,
    nlp); cycle times, the NLP's share, who planned the runs, CPU, twin to the program."""
    import sys
    import tempfile

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import chain_programs as cp

    from optimizer.planning.chains import source_segments_of, twin_error_to_program

    folder = Path(tempfile.mkdtemp(prefix="arcs_"))
    cp.write_all(folder, [])
    print(f"solver {solver}; CPU times (time.process_time), shared machine")
    print("| program | tol mm | block by block s | joined heuristic s | joined nlp s | "
          "nlp/heuristic | nlp vs blocks | planned | nlp CPU s | iterations | twin mm | "
          "reason |")
    print("|---" * 12 + "|")
    for name in ("slot", "rounded_rectangle"):
        prog = load_toolpath(folder / f"{name}.ngc")
        for tol in tols:
            blk = optimize_program(prog, tol, limits, model, planner="heuristic")
            heur = optimize_program(prog, tol, limits, model, planner="heuristic", join=True)
            nlp = optimize_program(prog, tol, limits, model, planner="nlp", join=True,
                                   solver=solver)
            who, why, cpu, iters, _, _ = _planners(nlp)
            twin = 0.0
            for seg, (a, b) in zip(nlp.segments, source_segments_of(nlp, prog), strict=True):
                curve = seg.path.curve if seg.path is not None else prog.segments[a].curve
                twin = max(twin, float(twin_error_to_program(
                    curve, seg.profile.timed, list(prog.segments[a:b])).max()))
            print(f"| {name} | {tol:g} | {blk.cycle_time_s:.4f} | {heur.cycle_time_s:.4f} | "
                  f"{nlp.cycle_time_s:.4f} | {nlp.cycle_time_s / heur.cycle_time_s:.4f} | "
                  f"{1 - nlp.cycle_time_s / blk.cycle_time_s:.1%} | {who} | {cpu:.2f} | "
                  f"{iters} | {twin:.5f} | {why} |", flush=True)


if __name__ == "__main__":
    main()
