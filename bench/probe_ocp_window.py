"""One receding-horizon window of the OCP, examined: its guess, its geometry, its solves.

Plans piece ``--piece`` of a program with ``planner="nlp"`` up to the first window that
starts at or beyond ``--at`` mm, then prints, for that window:

* the committed state and whether it is the last window;
* per stage (every ``--every``-th): the largest |contour estimate| / bound and the largest
  axis ratio (velocity, acceleration, jerk rows) of the guess, the guess's dynamics
  residual (scaled), and the largest distance (mm) between the stage's geometry pieces
  and the true curve over the stage's region;
* every solver call of one solve of the window (``_solve_once``: for the last window,
  each bisection try with the node held at rest; with ``--window`` every solve of the
  window, ``_solve_window``), with the initial point's largest violation per row class
  (dynamics, progress, axis, contour, feed, terminal), IPOPT's first and final primal
  and dual infeasibility and its status.

    .venv/bin/python bench/probe_ocp_window.py g5_trident-xy.ngc 0.02 --piece 0 --at 0
    .venv/bin/python bench/probe_ocp_window.py g5_trident-xy.ngc 0.02 --piece 0 --at 12
    .venv/bin/python bench/probe_ocp_window.py g6_curva_mazatrol_v1-xy.ngc 0.02 --at 150
    .venv/bin/python bench/probe_ocp_window.py g6_curva_mazatrol_v1-xy.ngc 0.02 --at 139 --window
    .venv/bin/python bench/probe_ocp_window.py g6_curva_mazatrol_v1-xy.ngc 0.02 --at 154 \
        --plan --window
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

import optimizer.planning.ocp as ocp
from optimizer.planning.limits import MachineLimits
from optimizer.planning.nlp_geometry import DEGREE
from optimizer.planning.pipeline import load_default_model, optimize_program
from optimizer.toolpath.formats import load_toolpath

LINUXCNC = Path(__file__).resolve().parents[1] / "tests" / "data" / "linuxcnc"


class _Reached(Exception):
    pass


def _inputs(name: str, tol: float) -> list[tuple[tuple[Any, ...], dict[str, Any]]]:
    """The arguments the pipeline passes to ``plan_ocp`` for every piece of the program."""
    calls: list[tuple[tuple[Any, ...], dict[str, Any]]] = []
    real = ocp.plan_ocp

    def record(*a: Any, **k: Any) -> ocp.OcpResult:
        calls.append((a, k))
        return ocp.OcpResult(ocp.OcpStatus.FAILED, None, "ipopt", 0, 0.0, 0.0)

    ocp.plan_ocp = record
    try:
        optimize_program(load_toolpath(LINUXCNC / name), tol, MachineLimits(),
                         load_default_model(), planner="nlp")
    finally:
        ocp.plan_ocp = real
    return calls


def _run_to(args: tuple[Any, ...], kw: dict[str, Any], at: float) -> Any:
    """The run's shared state when the first window at ``s >= at`` opens."""
    held: dict[str, Any] = {}
    real = ocp._solve_window

    def stop(pl: Any, win: Any) -> Any:
        if win.s0 >= at:
            held["pl"] = pl
            raise _Reached
        return real(pl, win)

    ocp._solve_window = stop
    try:
        ocp.plan_ocp(*args, **kw)
    except _Reached:
        pass
    finally:
        ocp._solve_window = real
    if "pl" not in held:
        raise SystemExit(f"no window starts at or beyond {at} mm")
    return held["pl"]


def _geometry_error(pl: Any, geo: np.ndarray, a: np.ndarray, b: np.ndarray, s_lo: float,
                    k: int) -> float:
    Q = pl.ws.Q
    n = Q * (DEGREE + 1)
    starts, lens = geo[k, 2 * n:2 * n + Q] + s_lo, geo[k, 2 * n + Q:]
    lo = max(float(a[k]), 0.0)
    s = np.linspace(lo, float(b[k]), 200)
    q = np.clip(np.searchsorted(starts, s, side="right") - 1, 0, Q - 1)
    tau = (s - starts[q]) / lens[q]
    curve = pl.curve
    ref = np.asarray(curve(curve.arc_length.u_of_s(s)))[:, :2]
    ref -= np.asarray(curve(curve.arc_length.u_of_s(np.array([lo]))))[0, :2]
    err = 0.0
    for axis in range(2):
        c = geo[k, axis * n:(axis + 1) * n].reshape(Q, DEGREE + 1)[q]
        val = np.polynomial.polynomial.polyval(tau, c.T, tensor=False)
        err = max(err, float(np.abs(val - ref[:, axis]).max()))
    return err


def _row_classes(ws: Any, viol: np.ndarray) -> None:
    """Largest violation of the initial point per row class, and the stages where the
    dynamics rows are violated by more than 1e-6 (scaled)."""
    N, nz, M = ws.N, ws.nz, ws.M
    rows = nz + ws.n_rows
    n_c = len(ws.contour_samples)
    per = viol[:N * rows].reshape(N, rows)
    dyn = per[:, :nz].max(axis=1)
    parts = {"dynamics": dyn, "progress": per[:, nz:nz + M].max(axis=1),
             "axis": per[:, nz + M:rows - 1 - 2 * n_c].max(axis=1),
             "contour": per[:, rows - 1 - 2 * n_c:rows - 1].max(axis=1),
             "feed": per[:, rows - 1]}
    print("    " + ", ".join(f"{k} {float(v.max()):.3g} (stage {int(np.argmax(v))})"
                             for k, v in parts.items())
          + f", terminal {float(viol[N * rows:].max()):.3g}")
    bad = np.flatnonzero(dyn > 1e-6)
    if bad.size:
        print(f"    dynamics rows violated at stages {bad.tolist()}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("file")
    ap.add_argument("tol", type=float)
    ap.add_argument("--piece", type=int, default=0)
    ap.add_argument("--at", type=float, default=0.0, help="window start, mm")
    ap.add_argument("--every", type=int, default=4)
    ap.add_argument("--plan", action="store_true",
                    help="the previous window's plan at its last 12 nodes (s, feed, "
                         "acceleration): the state it leaves the next window")
    ap.add_argument("--window", action="store_true",
                    help="every solve of the window (recentres, the last window's "
                         "bisection, the recovery chain), not one solve in its regions")
    args = ap.parse_args()
    calls = _inputs(args.file, args.tol)
    a, kw = calls[args.piece]
    pl = _run_to(a, kw, args.at)
    ws, N, opt = pl.ws, pl.ws.N, pl.opt
    if args.plan and pl.prev is not None:
        wp, s_lo_p, zsc_p = pl.prev
        print("previous plan: node | s mm | feed mm/s | acceleration mm/s^2")
        for k in range(max(0, N - 11), N + 1):
            z = wp[ws.z_slice(k)] * zsc_p
            print(f"  {k} | {s_lo_p + z[0]:.5f} | {z[1]:.3f} | {z[2]:.1f}")
    win = ocp._open_window(pl)
    print(f"{args.file} {args.tol:g} mm, piece {args.piece} of {len(calls)}, L "
          f"{pl.L:.4f} mm; window at {win.s0:.4f} mm (state s sd sdd j: "
          f"{np.array2string(pl.state, precision=4)}), last window {win.end_mode}, "
          f"warm start's time left {pl.feed.time_left(win.s0) * 1e3:.2f} ms")
    trust = ocp._trust(win.c, win.v, win.s0, pl.T, pl.L, 0)
    if win.end_mode:
        trust = (trust[0], np.where(np.arange(N + 1) > 0, pl.L, trust[1]), trust[2])
    lo, hi = trust[0][:-1] - trust[2][:-1], trust[1][1:]
    geo = ocp.stage_geometry(pl.curve, lo, hi, ws.Q, win.s_lo, pl.knots)
    glob = np.r_[1.0 / (pl.lims * (1.0 - opt.limit_margin)),
                 pl.target_mm * (1.0 - opt.contour_margin)]
    w0 = ocp._warm(ws, win.warm_prev, win.z0, win.zsc, win.kin, win.jerks, win.s_lo,
                   opt.commit_stages, geo, glob)
    nc = len(ws.contour_samples)
    print("| stage | region mm | guess s mm | |eps|/bound | axis ratio | dynamics residual "
          "| geometry error mm |")
    print("|---" * 7 + "|")
    for k in range(0, N, args.every):
        z = w0[ws.z_slice(k)] * win.zsc
        zn, g = ws.stage(z, w0[ws.u_index(k)] * win.zsc[3], 0.0, geo[k], glob)
        zn, g = np.asarray(zn).ravel(), np.asarray(g).ravel()
        res = float(np.abs(w0[ws.z_slice(k + 1)] - zn / win.zsc).max())
        print(f"| {k} | {lo[k]:.4f}..{hi[k]:.4f} | {win.s_lo + z[0]:.4f} | "
              f"{np.abs(g[-1 - 2 * nc:-1]).max():.3g} | {np.abs(g[ws.M:-1 - 2 * nc]).max():.3g} "
              f"| {res:.3g} | {_geometry_error(pl, geo, lo, hi, win.s_lo, k):.3g} |")
    solves: list[dict[str, Any]] = []
    real = ocp._call

    def record(ws_: Any, split: dict[str, float], **kw_: Any) -> Any:
        sol, st = real(ws_, split, **kw_)
        lb = kw_["lbx"]
        try:
            g0 = np.asarray(ws_.solver.get_function("nlp_g")(kw_["x0"], kw_["p"])).ravel()
            viol = np.maximum(kw_["lbg"] - g0, g0 - kw_["ubg"])
            worst = int(np.argmax(viol))
            rows = ws_.nz + ws_.n_rows
            print(f"  initial point: worst row {worst} (stage {worst // rows}, row "
                  f"{worst % rows} of {rows}: nz {ws_.nz}), violation {viol[worst]:.3g}; "
                  f"bounds {float(np.max(np.r_[lb - kw_['x0'], kw_['x0'] - kw_['ubx']])):.3g}")
            _row_classes(ws_, viol)
        except Exception as exc:  # noqa: BLE001
            print("  (no nlp_g:", exc, ")")
        held = [k for k in range(N + 1)
                if abs(lb[ws.z_slice(k).start + 1] + ocp.PIN) < 1e-15]
        solves.append({"rest": held[0] if held else None, **st})
        return sol, st

    ocp._call = record
    try:
        if args.window:
            failed = ocp._solve_window(pl, win)
            if failed is not None:
                print(f"window failed: {failed.message}")
        else:
            ocp._solve_once(pl, win)
    finally:
        ocp._call = real
    print(f"solved: {win.ok}, stop at node {win.n_end}")
    for st in solves:
        it = st.get("iterations", {})
        pr, du = it.get("inf_pr", [np.nan]), it.get("inf_du", [np.nan])
        print(f"  node at rest {st['rest']}: {st.get('return_status')} in "
              f"{st.get('iter_count')} iterations; inf_pr {pr[0]:.3g} -> {pr[-1]:.3g}, "
              f"inf_du {du[0]:.3g} -> {du[-1]:.3g}")


if __name__ == "__main__":
    main()
