"""Where the OCP fails on the joined slot / rounded rectangle: the window plans on the true curve.

For every window solve of the OCP on a joined lines-and-arcs program (the kept fit of
``optimize_program(..., join=True)``, warm-started from its heuristic profile), the stages
of the window's whole plan (not only the committed ones) whose per-axis jerk or
acceleration on the *true* curve (backward differences of the setpoints) exceeds the
limit, beside the same rows of the window NLP on its geometry pieces, and the
committed state of each window (``s``, feed) against the heuristic's feed there.

``--geometry`` prints instead, without the OCP, the stage geometry's largest position
error against the curve over regions of growing width around a line-to-arc ramp: the
error of pieces that span knots of the fitted cubic.

    .venv/bin/python bench/probe_ocp_arcs.py --program slot
    .venv/bin/python bench/probe_ocp_arcs.py --program rounded_rectangle
    .venv/bin/python bench/probe_ocp_arcs.py --program slot --geometry
    .venv/bin/python bench/probe_ocp_arcs.py --program slot --pieces 8   # finer pieces
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import chain_programs as cp  # noqa: E402

from optimizer.planning import ocp  # noqa: E402
from optimizer.planning.limits import MachineLimits  # noqa: E402
from optimizer.planning.nlp_geometry import DEGREE  # noqa: E402
from optimizer.planning.pipeline import load_default_model, optimize_program  # noqa: E402
from optimizer.toolpath.formats import load_toolpath  # noqa: E402


def _captured(name: str, tol: float, model: Any) -> tuple[Any, float, Any]:
    """The curve, target and warm start the pipeline hands the OCP for the kept fit."""
    folder = Path(tempfile.mkdtemp(prefix="probe_arcs_"))
    cp.write_all(folder, [])
    prog = load_toolpath(folder / f"{name}.ngc")
    caught: list[tuple[Any, float, Any]] = []
    real = ocp.plan_ocp

    def capture(curve: Any, limits: Any, model: Any, target_mm: float, warm_start: Any,
                **kw: Any) -> ocp.OcpResult:
        caught.append((curve, target_mm, warm_start))
        return ocp.OcpResult(ocp.OcpStatus.FAILED, None, "ipopt", 0, 0.0, 0.0,
                             message="captured")

    ocp.plan_ocp = capture  # type: ignore[assignment]
    try:
        heur = optimize_program(prog, tol, MachineLimits(), model, planner="nlp", join=True)
    finally:
        ocp.plan_ocp = real  # type: ignore[assignment]
    kept = min(range(len(caught)),
               key=lambda i: abs(caught[i][2].duration_s - heur.cycle_time_s))
    print(f"{name} {tol:g} mm: {len(caught)} fits tried, heuristic {heur.cycle_time_s:.4f} s, "
          f"kept fit {kept} ({caught[kept][0].length:.3f} mm)")
    return caught[kept]


def _geometry(curve: Any) -> None:
    knots = ocp.knot_arc_lengths(curve)
    centre = float(knots[np.searchsorted(knots, 37.0)]) if knots.size else 37.0
    print(f"knots near {centre:.3f} mm: {np.round(knots[np.abs(knots - centre) < 8], 3)}")
    print("| region mm | knots inside | breakpoints | max position error um |")
    print("|---|---|---|---|")
    Q = 4
    n = Q * (DEGREE + 1)
    for width in (2.0, 4.5, 8.5, 13.0, 17.0):
        a = np.array([centre - 0.7 * width])
        b = a + width
        geo = ocp.stage_geometry(curve, a, b, Q, 0.0, knots)[0]
        starts, lens = geo[2 * n:2 * n + Q], geo[2 * n + Q:]
        s = np.linspace(a[0], b[0], 2001)[:-1]
        idx = np.searchsorted(starts, s, side="right") - 1
        tau = (s - starts[idx]) / lens[idx]
        ref = np.asarray(curve(curve.arc_length.u_of_s(s)))[:, :2]
        ref -= np.asarray(curve(curve.arc_length.u_of_s(a)))[0, :2]
        err = 0.0
        for axis in range(2):
            c = geo[axis * n:(axis + 1) * n].reshape(Q, DEGREE + 1)[idx]
            val = np.polynomial.polynomial.polyval(tau, c.T, tensor=False)
            err = max(err, float(np.abs(val - ref[:, axis]).max()))
        inside = int(((knots > a[0]) & (knots < b[0])).sum())
        print(f"| {a[0]:.2f}..{b[0]:.2f} | {inside} | {np.round(starts[1:], 3)} | "
              f"{1e3 * err:.4f} |")


def _jerk_rows(ws: Any, g: np.ndarray) -> np.ndarray:
    """The largest |axis jerk| / limit of one stage's rows (x, y)."""
    M = ws.M
    per_axis = 2 * M + 2
    out = np.zeros(2)
    for a in range(2):
        rows = g[M + a * per_axis:M + (a + 1) * per_axis]
        i, js = 0, []
        for smp in range(M):
            js.append(rows[i + 1])
            i += 2
            if smp in (M // 2 - 1, M - 1):
                i += 1
        out[a] = float(np.abs(js).max())
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--program", default="slot", choices=("slot", "rounded_rectangle"))
    ap.add_argument("--tolerance", type=float, default=0.05)
    ap.add_argument("--geometry", action="store_true")
    ap.add_argument("--pieces", type=int, default=None,
                    help="OcpOptions.geometry_pieces_per_stage (default: the default)")
    args = ap.parse_args()
    model = load_default_model()
    curve, target, warm = _captured(args.program, args.tolerance, model)
    if args.geometry:
        _geometry(curve)
        return
    limits = MachineLimits()
    keep: dict[str, Any] = {}
    real_geo = ocp.stage_geometry

    def geometry(*a: Any, **kw: Any) -> np.ndarray:
        keep["geo"] = real_geo(*a, **kw)
        return keep["geo"]

    real_once = ocp._solve_once

    def solve_once(pl: Any, win: Any) -> None:
        real_once(pl, win)
        if win.sol is None or win.end_mode:
            return
        ws, N, T = pl.ws, pl.ws.N, pl.T
        w = np.asarray(win.sol["x"]).ravel()
        s_all, _ = ocp._samples(ws, w, N, win.s_lo, win.zsc, T)
        hist = np.r_[np.asarray(pl.s_run[-ocp.HISTORY:]), s_all]
        true = ocp._true_ratios(pl.curve, hist, T, pl.inv_lim).reshape(N, ws.M, 6).max(axis=1)
        glob = np.r_[win.tighten / (pl.lims * (1.0 - pl.opt.limit_margin)),
                     pl.target_mm * (1.0 - pl.opt.contour_margin) * win.bound_factor]
        nodes = [win.s_lo + w[ws.z_slice(k)][0] * win.zsc[0] for k in range(N + 1)]
        feed0 = w[ws.z_slice(0)][1] * win.zsc[1]
        print(f"window at {win.s0:.3f} mm (feed {feed0:.1f} mm/s, heuristic "
              f"{float(pl.feed.feed(np.array([win.s0]))[0]):.1f}): {win.st.get('return_status')}"
              f", trust widening 2^{win.widen}, s_N {nodes[-1]:.3f} mm", flush=True)
        for k in range(1, N):
            if true[k, 2:6].max() <= 1.01:
                continue
            z = w[ws.z_slice(k)] * win.zsc
            j = w[ws.u_index(k)] * win.zsc[3]
            _, g = ws.stage(z, j, 0.0, keep["geo"][k], glob)
            model_j = _jerk_rows(ws, np.asarray(g).ravel())
            print(f"    stage {k:2d} s {nodes[k]:7.3f}..{nodes[k + 1]:7.3f} mm: true jerk "
                  f"x {true[k, 4]:.3f} y {true[k, 5]:.3f}, NLP rows x {model_j[0]:.3f} "
                  f"y {model_j[1]:.3f} (of the limit)", flush=True)

    ocp.stage_geometry = geometry  # type: ignore[assignment]
    ocp._solve_once = solve_once  # type: ignore[assignment]
    c0 = time.process_time()
    options = (ocp.OcpOptions() if args.pieces is None
               else ocp.OcpOptions(geometry_pieces_per_stage=args.pieces))
    res = ocp.plan_ocp(curve, limits, model, target, warm, options=options)
    print(f"OCP {res.status}: {res.message or '-'}; {time.process_time() - c0:.1f} CPU s; "
          f"cycle {res.profile.duration_s if res.profile is not None else float('nan'):.4f} s "
          f"(heuristic {warm.duration_s:.4f} s)")


if __name__ == "__main__":
    main()
