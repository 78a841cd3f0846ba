"""Local optimality of the production answer: the whole-path OCP run to convergence.

For three short paths (g5_nurbs-xy as it is; a 6 mm slice of g6_curva_mazatrol_v1-xy
from 20 mm on, refitted as a cubic through 241 points of the program's curve; a 3 mm
line joined to a tangent quarter arc of radius 2 mm by ``optimizer.planning.chains.
join_run``; with ``--paths slot`` also the slot 60 x 20 of ``bench/chain_programs.py`` joined
within a path share of 12.6 um, planned at the tolerance minus that share) and each tolerance:

* the heuristic's cycle time and the production answer's (``optimize_segment`` with
  ``planner="nlp"``: the receding-horizon OCP, or the heuristic where it fails; the
  report says which, with its windows and shifted windows);
* the reference (:func:`optimizer.planning.optimality.reference_plan`): one whole-path
  minimum-time problem of the same stage function, warm-started from the production
  answer, IPOPT to ``tol = 1e-8`` (no acceptable-level stop), the least number of
  stages by descent and bisection; its final KKT figures (IPOPT's ``inf_du``,
  ``inf_pr``; the complementarity recomputed from its primal-dual point), the pipeline's
  check (``check_profile``: limit ratio, predicted contour error against the tolerance
  minus margin) and the twin's contour error.

CPU times are ``time.process_time`` (the machine is shared: wall time is inflated).

    .venv/bin/python bench/bench_optimality.py                       # 3 paths x 0.05, 0.02
    .venv/bin/python bench/bench_optimality.py --paths nurbs --tolerances 0.05
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from scipy.interpolate import make_interp_spline

from optimizer.geometry.nurbs import Nurbs
from optimizer.planning.chains import join_run
from optimizer.planning.constraints import ContourBound
from optimizer.planning.evaluation import check_profile
from optimizer.planning.limits import MachineLimits
from optimizer.planning.optimality import reference_plan
from optimizer.planning.pipeline import load_default_model, optimize_segment
from optimizer.toolpath.formats import load_toolpath
from optimizer.verify import verify_on_twin

LINUXCNC = Path(__file__).resolve().parents[1] / "tests" / "data" / "linuxcnc"


def slice_curve(curve: Any, s0_mm: float, s1_mm: float, points: int = 241) -> Nurbs:
    """The part ``s0 <= s <= s1`` of ``curve`` as a cubic interpolating ``points`` points
    of it, uniform in arc length (non-rational, clamped knots)."""
    s = np.linspace(s0_mm, s1_mm, points)
    xy = np.asarray(curve(curve.arc_length.u_of_s(s)), dtype=float)[:, :2]
    spl = make_interp_spline(s - s0_mm, xy, k=3)
    return Nurbs(np.asarray(spl.c), 3, np.ones(len(spl.c)), np.asarray(spl.t))


def line_arc_curve() -> Nurbs:
    """A 3 mm line joined to a tangent G3 quarter arc of radius 2 mm, one C2 cubic."""
    text = "G21 G90 G17\nG0 X0 Y0\nG1 Z-1 F300\nF3000\nG1 X3 Y0\nG3 X5 Y2 I0 J2\nM2\n"
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "line_arc.ngc"
        path.write_text(text)
        prog = load_toolpath(path)
    curve, _, corners = join_run(list(prog.segments), 1e-3)
    if corners:
        raise RuntimeError(f"the line-arc join has corners at {corners}")
    return curve


#: Path share of the joined slot: the deviation the joined plan of ``slot.ngc`` at 0.05 mm
#: keeps (``bench/bench_chains.py --tables arcs``: 12.63 um); the pieces are planned at
#: ``tolerance - share``, the budget the joined run leaves the dynamic error.
SLOT_SHARE_MM = 0.0126


def slot_curve() -> Nurbs:
    """The slot 60 x 20 of ``bench/chain_programs.py`` (lines and tangent G3 half circles)
    joined into one C2 cubic within ``SLOT_SHARE_MM``."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import chain_programs

    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "slot.ngc"
        path.write_text(chain_programs.slot_gcode())
        prog = load_toolpath(path)
    curve, _, corners = join_run(list(prog.segments), SLOT_SHARE_MM)
    if corners:
        raise RuntimeError(f"the slot has corners at {corners}")
    return curve


def paths(names: list[str]) -> list[tuple[str, Any, float]]:
    """``(name, curve, path share mm)`` for each name."""
    out: list[tuple[str, Any, float]] = []
    for name in names:
        if name == "nurbs":
            out.append(("g5_nurbs-xy", load_toolpath(LINUXCNC / "g5_nurbs-xy.ngc")
                        .segments[0].curve, 0.0))
        elif name == "mazatrol":
            full = load_toolpath(LINUXCNC / "g6_curva_mazatrol_v1-xy.ngc").segments[0].curve
            out.append(("mazatrol 20..26 mm", slice_curve(full, 20.0, 26.0), 0.0))
        elif name == "line-arc":
            out.append(("line + arc R2", line_arc_curve(), 0.0))
        elif name == "slot":
            out.append((f"slot 60 x 20 joined (share {SLOT_SHARE_MM * 1e3:g} um)", slot_curve(),
                        SLOT_SHARE_MM))
        else:
            raise SystemExit(f"unknown path {name!r} (nurbs, mazatrol, line-arc, slot)")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--paths", nargs="*", default=["nurbs", "mazatrol", "line-arc"])
    ap.add_argument("--tolerances", nargs="*", type=float, default=[0.05, 0.02])
    ap.add_argument("--tol", type=float, default=1e-8, help="IPOPT tolerance of the reference")
    args = ap.parse_args()
    model = load_default_model()
    limits = MachineLimits()
    print("CPU times: time.process_time, shared 2-core machine; reference: IPOPT tol "
          f"{args.tol:g}, stage 2 ms")
    print("| path | L mm | tol mm | heuristic s | production s | planned | reference s "
          "| stages | production/reference | IPOPT status, it | inf_du | inf_pr | compl "
          "| tightened | trust binds | check ratio / contour mm (target) | twin mm "
          "(production) | CPU production s | CPU reference s (build) |")
    print("|---" * 19 + "|")
    for name, curve, share in paths(args.paths):
        for tol_program in args.tolerances:
            tol = tol_program - share  # what the joined run leaves the dynamic error
            c0 = time.process_time()
            prod = optimize_segment(curve, tol, limits, model, planner="nlp")
            cpu_p = time.process_time() - c0
            if prod.stages.piece is None:
                raise SystemExit(f"{name} has interior corners: not one rest-to-rest piece")
            rep = prod.stages.piece.planner
            planned = rep.code.value if rep.reason is None else f"{rep.code.value}: {rep.reason}"
            if rep.windows:
                planned += f" ({rep.windows} windows, converged {rep.converged})"
            heur = rep.heuristic_cycle_time_s
            target = ContourBound(tol, prod.margin_mm).target_mm
            ref = reference_plan(curve, limits, model, target, prod.profile.timed,
                                 tol=args.tol)
            twin_p = float(np.abs(verify_on_twin(curve, prod.profile.timed)
                                  .contour_error_mm).max())
            if ref.profile is None or ref.kkt is None:
                print(f"| {name} | {curve.length:.2f} | {tol_program:g} | {heur:.5f} | "
                      f"{prod.cycle_time_s:.5f} | {planned} | no feasible reference "
                      f"({ref.solves[-1].status}) |" + " - |" * 12, flush=True)
                continue
            chk = check_profile(curve, ref.profile, limits, model)
            twin_r = float(np.abs(verify_on_twin(curve, ref.profile).contour_error_mm).max())
            k = ref.kkt
            tight = max(ref.tightened)
            print(f"| {name} | {curve.length:.2f} | {tol_program:g} | {heur:.5f} | "
                  f"{prod.cycle_time_s:.5f} | {planned} | {ref.cycle_time_s:.5f} | "
                  f"{ref.stages} of {ref.horizon} | "
                  f"{prod.cycle_time_s / ref.cycle_time_s:.4f} | {k.status}, {k.iterations} | "
                  f"{k.dual_infeasibility:.1e} | {k.constraint_violation:.1e} | "
                  f"{k.complementarity:.1e} | {tight:.4f} | {ref.trust_active} | "
                  f"{chk.worst:.6f} / {chk.max_contour_error_mm:.4f} ({target:.4f}) | "
                  f"{twin_r:.4f} ({twin_p:.4f}) | {cpu_p:.1f} | "
                  f"{ref.cpu_s:.1f} ({ref.build_cpu_s:.1f}) |", flush=True)
            print("    solves: " + ", ".join(
                f"{s.stages}{'' if s.feasible else ' x'}" for s in ref.solves), flush=True)


if __name__ == "__main__":
    main()
