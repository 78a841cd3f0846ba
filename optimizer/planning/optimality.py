"""Whole-path minimum-time reference of the feedrate OCP, solved to convergence.

The receding-horizon planner (:func:`optimizer.planning.ocp.plan_ocp`) solves windows of
``N`` stages, each with a terminal set from its warm start, and commits their first
stages: its answer is feasible but not, in general, a local minimum of the cycle time
over the whole path. :func:`reference_plan` solves the same formulation once over the
whole path:

* the same stage function (exact triple integrator over ``M`` samples at constant path
  jerk, both axes' NARX rolled over the samples, axis velocity / acceleration / jerk
  rows within ``(1 - limit_margin)`` of the limits, the contour estimate within
  ``(tolerance - margin)(1 - contour_margin)``, elastic with slack ``sigma_k >= 0``), the
  same objective and scaling (:class:`optimizer.planning.ocp.WindowSolver`);
* ``N`` stages from rest at ``s = 0`` (NARX states zero), no receding horizon and no
  terminal set from a heuristic (the terminal-feed rows are given bounds that never
  bind); stages ``n .. N`` are held at rest at the path end ``L`` by bounds;
* minimum time as the least ``n`` whose problem converges with zero slack (bisection,
  each solve warm-started from the last feasible one, compressed in time to ``n``
  stages); the cycle time is quantised to a stage, ``M T``;
* IPOPT with tight tolerances (``tol``, no acceptable-level termination) and a high
  iteration limit. The per-stage geometry (quintic pieces over a trust region of each
  node) is centred on the guess and recentred while a region binds, then solved once
  more over narrow regions around the solution (as the receding-horizon planner does).

The result reports IPOPT's final KKT figures of the least feasible solve and the same
figures recomputed from its primal-dual point (:class:`Kkt`): a local minimum of the
discretised problem at that ``n`` in the sense of the first-order conditions.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from optimizer.planning import ocp
from optimizer.planning.limits import MachineLimits
from optimizer.planning.profile import TimedProfile

__all__ = ["Kkt", "Reference", "ReferenceSolve", "reference_plan", "reference_solver"]

#: Largest contour slack (relative to the bound) of a solve that counts as feasible.
SLACK_FEASIBLE = 1e-6
#: Largest constraint violation (scaled rows and bounds) of a feasible solve.
VIOLATION_FEASIBLE = 1e-7
#: Recentres of the trust regions per solve while a node lies on its region.
RECENTRES = 8
#: Feasible one-stage steps in a row after which the descent's step doubles.
GALLOP = 3
#: Tightenings of the axis limits after the check between nodes.
TIGHTENINGS = 3
#: Solves per call at most (search; the tightenings come on top).
MAX_SOLVES = 24


@dataclass(frozen=True)
class Kkt:
    """First-order optimality figures of one IPOPT solve (scaled NLP, ``nlp_scaling``
    none: the figures are those of the problem as built).

    Parameters
    ----------
    status : str
        IPOPT's ``return_status``.
    iterations : int
    dual_infeasibility, constraint_violation : float
        IPOPT's final ``inf_du`` and ``inf_pr``.
    barrier : float
        IPOPT's final barrier parameter ``mu``.
    stationarity : float
        ``|grad f + J_g^T lam_g + lam_x|_inf`` at the returned primal-dual point.
    complementarity : float
        Largest ``z_i d_i`` over the bounds and constraint rows: ``z_i`` the multiplier of
        a bound (``max(-lam, 0)`` for a lower, ``max(lam, 0)`` for an upper bound),
        ``d_i >= 0`` the distance to it.
    violation : float
        Largest bound or row violation at the returned point.
    objective : float
    """

    status: str
    iterations: int
    dual_infeasibility: float
    constraint_violation: float
    barrier: float
    stationarity: float
    complementarity: float
    violation: float
    objective: float


@dataclass(frozen=True)
class ReferenceSolve:
    """One solve of the bisection: ``stages`` to the stop, whether it counted feasible."""

    stages: int
    feasible: bool
    status: str
    iterations: int
    max_slack: float
    violation: float
    cpu_s: float


@dataclass(frozen=True)
class Reference:
    """Result of :func:`reference_plan`.

    Parameters
    ----------
    profile : TimedProfile or None
        ``s(t)`` rest to rest at the command period, laid out as the receding-horizon
        planner's (``n M + 2`` samples); ``None`` when not even the warm start's number
        of stages was feasible.
    stages : int
        Least feasible number of stages ``n`` (0 when none was).
    cycle_time_s : float
        ``profile.duration_s`` (``inf`` without a profile).
    kkt : Kkt or None
        Of the final solve at ``stages``.
    solves : tuple of ReferenceSolve
    trust_active : bool
        A node of the final solve lies on its geometry trust region.
    max_slack : float
        Largest contour slack of the final solve (relative to the bound).
    horizon : int
        ``N``: stages of the built problem.
    tightened : tuple of float
        Factors (>= 1) on the inverse axis limits ``vx vy ax ay jx jy`` after the check of
        the samples between nodes on the true curve (:func:`optimizer.planning.ocp.
        _true_ratios`): a broken limit is tightened by its excess and the problem solved
        again (up to ``TIGHTENINGS`` times), as the receding-horizon planner's windows are.
    cpu_s, build_cpu_s : float
        CPU time of the whole call and of building its solver in it, s.
    """

    profile: TimedProfile | None
    stages: int
    cycle_time_s: float
    kkt: Kkt | None
    solves: tuple[ReferenceSolve, ...]
    trust_active: bool
    max_slack: float
    horizon: int
    tightened: tuple[float, ...]
    cpu_s: float
    build_cpu_s: float


_SOLVERS: dict[Any, ocp.WindowSolver] = {}


def _tight_options(tol: float, max_iter: int) -> dict[str, Any]:
    """IPOPT options of the reference: the receding-horizon solver's, with overall,
    constraint and complementarity tolerance ``tol``, acceptable-level termination
    off and ``max_iter`` iterations."""
    return {"ipopt": {"print_level": 0, "sb": "yes", "linear_solver": "mumps",
                      "mu_strategy": "adaptive", "max_iter": max_iter, "tol": tol,
                      "constr_viol_tol": tol, "compl_inf_tol": tol, "dual_inf_tol": 1e-6,
                      "acceptable_iter": 0, "warm_start_init_point": "yes",
                      "warm_start_bound_push": 1e-6, "warm_start_mult_bound_push": 1e-6,
                      "mu_init": 1e-3, "nlp_scaling_method": "none"},
            "print_time": False}


def reference_solver(model: Any, options: ocp.OcpOptions, stages: int, tol: float,
                     max_iter: int) -> tuple[ocp.WindowSolver, float]:
    """The whole-path problem of ``stages`` stages (built once per model, shape and
    tolerances) and the CPU time spent building it, s."""
    from models.casadi_export import narx_step_function, state_size

    opt = dataclasses.replace(options, horizon_stages=stages, commit_stages=1,
                              max_iter=max_iter, tol=tol, solver="ipopt", hessian="exact")
    key = ocp._key(opt, ocp._model_key(model))
    hit = _SOLVERS.get(key)
    if hit is not None:
        return hit, 0.0
    t0 = time.process_time()
    regs = (model.x, model.y)
    steps = tuple(narx_step_function(r, name=f"narx_{a}")
                  for a, r in zip("xy", regs, strict=True))
    ws = ocp.WindowSolver(key, steps, (state_size(regs[0]), state_size(regs[1])),  # type: ignore[arg-type]
                          (regs[0].max_input_delay, regs[1].max_input_delay),
                          solver_options=_tight_options(tol, max_iter))
    _SOLVERS[key] = ws
    return ws, time.process_time() - t0


@dataclass
class _Problem:
    """The constants of one reference run."""

    curve: Any
    ws: ocp.WindowSolver
    opt: ocp.OcpOptions
    L: float
    T: float
    lims: np.ndarray
    knots: np.ndarray
    glob: np.ndarray
    scale: np.ndarray
    zsc: np.ndarray
    j_ref: float


def _profile_of(pb: _Problem, w: np.ndarray, n: int) -> TimedProfile:
    """The samples of the first ``n`` stages of ``w`` as a rest-to-rest profile (the
    receding-horizon planner's layout: ``0``, the samples, ``L`` twice)."""
    s, _ = ocp._samples(pb.ws, w, n, 0.0, pb.zsc, pb.T)
    s_all = np.clip(np.maximum.accumulate(np.r_[0.0, s]), 0.0, pb.L)
    s_all[-1] = pb.L
    return TimedProfile(pb.T, np.r_[s_all, pb.L])


def _compressed(profile: TimedProfile, n: int, stage_t: float) -> TimedProfile:
    """``profile`` resampled in time to arrive within ``n`` stages (``t -> t / c``,
    ``c = duration / (n stage_t)``; rest at the end afterwards)."""
    T = profile.sample_period_s
    t = np.asarray(profile.t_s, dtype=float)
    c = max(profile.duration_s / (n * stage_t), 1.0)
    t_new = np.arange(0.0, t[-1] / c + T / 2, T)
    s = np.interp(t_new * c, t, profile.s_mm)
    s[-1] = profile.s_mm[-1]
    return TimedProfile(T, np.r_[s, s[-1]])


def _stage_fit(profile: TimedProfile, n: int, M: int, L: float
               ) -> tuple[np.ndarray, np.ndarray]:
    """Kinematic node states ``(s, sd, sdd, j_prev)`` (shape ``(n + 1, 4)``) and stage
    jerks (``(n,)``) of ``profile`` cut into stages of ``M`` samples (at rest at ``L``
    after its end).

    Per stage ``k``, with ``s_k`` the sample at its node, ``(sd_k, sdd_k, j_k)`` is the
    least-squares fit of ``s_{kM+i} = s_k + sd_k iT + sdd_k (iT)^2/2 + j_k (iT)^3/6``,
    ``i = 1..M``: exact for a profile of constant-jerk stages (the receding-horizon
    planner's), a stage-local fit otherwise (no open-loop propagation over the path,
    which would drift).
    """
    T = profile.sample_period_s
    s = np.asarray(profile.s_mm, dtype=float)
    need = n * M + 1
    s = np.r_[s, np.full(max(need - s.size, 0), L)][:need]
    t = np.arange(1, M + 1) * T
    A = np.column_stack([t, t**2 / 2, t**3 / 6])
    rhs = (s[M * np.arange(n)[:, None] + np.arange(1, M + 1)[None, :]]
           - s[M * np.arange(n)][:, None])
    coef = np.linalg.lstsq(A, rhs.T, rcond=None)[0].T  # (n, 3): sd, sdd, j
    at_rest = s[M * np.arange(n)] >= L - ocp.END_ARRIVED_MM
    coef[at_rest] = 0.0
    kin = np.zeros((n + 1, 4))
    kin[:n, 0] = s[M * np.arange(n)]
    kin[:n, 1:3] = coef[:, :2]
    kin[1:, 3] = coef[:, 2]
    kin[n, 0] = s[n * M]
    h = M * T
    last = coef[-1]
    kin[n, 1:3] = [last[0] + last[1] * h + last[2] * h * h / 2, last[1] + last[2] * h]
    if kin[n, 0] >= L - ocp.END_ARRIVED_MM:
        kin[n, 1:3] = 0.0
    kin[:, 1] = np.maximum(kin[:, 1], 0.0)
    return kin, coef[:, 2].copy()


def _guess(pb: _Problem, profile: TimedProfile, widen: int
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Decision vector, node progress and node feed of ``profile`` cut into the problem's
    stages (:func:`_stage_fit`), NARX states rolled through the stage function over the
    geometry of trust regions of exponent ``widen`` around it."""
    ws = pb.ws
    kin, jerks = _stage_fit(profile, ws.N, ws.M, pb.L)
    jerks = np.clip(jerks, -2.0 * pb.j_ref, 2.0 * pb.j_ref)
    c, v = kin[:, 0].copy(), kin[:, 1].copy()
    geo = _geometry(pb, c, v, widen)[0]
    z0 = np.zeros(ws.nz)
    w = ocp._warm(ws, None, z0, pb.zsc, kin, jerks, 0.0, 1, geo, pb.glob)
    return w, c, v


def _geometry(pb: _Problem, c: np.ndarray, v: np.ndarray, widen: int
              ) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    trust = ocp._trust(c, v, 0.0, pb.T, pb.L, widen)
    geo = ocp.stage_geometry(pb.curve, trust[0][:-1] - trust[2][:-1], trust[1][1:],
                             pb.ws.Q, 0.0, pb.knots)
    return geo, trust


def _bounds(pb: _Problem, trust: tuple[np.ndarray, np.ndarray, np.ndarray], n: int
            ) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of the decision vector: rest at 0, the nodes within their trust regions and
    ``sd >= 0``, the jerk within ``[-2, 2]`` (scaled), slacks ``>= 0``; stages ``n .. N``
    at rest at ``L`` (half-width ``ocp.PIN``)."""
    ws, N = pb.ws, pb.ws.N
    lbx = np.full(ws.n_w, -np.inf)
    ubx = np.full(ws.n_w, np.inf)
    lbx[ws.z_slice(0)] = ubx[ws.z_slice(0)] = 0.0
    for k in range(1, N + 1):
        i = ws.z_slice(k).start
        lbx[i] = max(trust[0][k], 0.0) / pb.scale[0]
        ubx[i] = min(trust[1][k], pb.L) / pb.scale[0]
        lbx[i + 1] = 0.0
    for k in range(N):
        lbx[ws.u_index(k)], ubx[ws.u_index(k)] = -2.0, 2.0
        lbx[ws.slack_index(k)] = 0.0
    ubx[ws.z_slice(N).start + 2] = 0.0
    L_loc = pb.L / pb.scale[0]
    for k in range(n, N + 1):
        i = ws.z_slice(k).start
        lbx[i], ubx[i] = L_loc - ocp.PIN, L_loc
        for d in (1, 2):
            lbx[i + d], ubx[i + d] = -ocp.PIN, ocp.PIN
        if k > n:
            lbx[i + 3], ubx[i + 3] = -ocp.PIN, ocp.PIN
        if k < N:
            lbx[ws.u_index(k)], ubx[ws.u_index(k)] = -ocp.PIN, ocp.PIN
    return lbx, ubx


def _violation(ws: ocp.WindowSolver, x: np.ndarray, g: np.ndarray, lbx: np.ndarray,
               ubx: np.ndarray) -> float:
    """Largest violation of the rows (``lbg <= g <= ubg``) and bounds at ``x`` (0 inside)."""
    return max(float(np.max(np.r_[ws.lbg - g, g - ws.ubg, 0.0])),
               float(np.max(np.r_[lbx - x, x - ubx, 0.0])))


def _kkt(ws: ocp.WindowSolver, sol: dict[str, Any], st: dict[str, Any], p: np.ndarray,
         lbx: np.ndarray, ubx: np.ndarray) -> Kkt:
    """IPOPT's final figures and the first-order conditions recomputed at ``sol``."""
    x = np.asarray(sol["x"]).ravel()
    g = np.asarray(sol["g"]).ravel()
    lam_x = np.asarray(sol["lam_x"]).ravel()
    lam_g = np.asarray(sol["lam_g"]).ravel()
    grad_f = np.asarray(ws.solver.get_function("nlp_grad_f")(x, p)[1]).ravel()
    jac = ws.solver.get_function("nlp_jac_g")(x, p)[1]
    stat = grad_f + np.asarray(jac.T @ lam_g).ravel() + lam_x

    def compl(v: np.ndarray, lo: np.ndarray, hi: np.ndarray, lam: np.ndarray) -> float:
        out = 0.0
        fin = np.isfinite(lo) & (hi - lo > 0)
        if fin.any():
            out = max(out, float(np.max(np.maximum(-lam[fin], 0.0) * np.maximum(
                v[fin] - lo[fin], 0.0))))
        fin = np.isfinite(hi) & (hi - lo > 0)
        if fin.any():
            out = max(out, float(np.max(np.maximum(lam[fin], 0.0) * np.maximum(
                hi[fin] - v[fin], 0.0))))
        return out

    it = st.get("iterations", {})
    viol = _violation(ws, x, g, lbx, ubx)
    return Kkt(status=str(st.get("return_status")), iterations=int(st.get("iter_count", 0)),
               dual_infeasibility=float(it.get("inf_du", [math.nan])[-1]),
               constraint_violation=float(it.get("inf_pr", [math.nan])[-1]),
               barrier=float(it.get("mu", [math.nan])[-1]),
               stationarity=float(np.max(np.abs(stat))),
               complementarity=max(compl(x, lbx, ubx, lam_x), compl(g, ws.lbg, ws.ubg, lam_g)),
               violation=viol, objective=float(sol["f"]))


_Best = tuple[int, dict[str, Any], tuple[Any, ...], dict[str, Any]]
"""A feasible solve: stage count, IPOPT's solution, ``(p, lbx, ubx, trust)``, its stats."""


class _Search:
    """The solves of one reference run: the least feasible stage count, then tightening."""

    def __init__(self, pb: _Problem, sd_scale: float) -> None:
        self.pb = pb
        ws = pb.ws
        # terminal-feed rows that never bind: the stop is held by bounds
        self.p_base: dict[str, Any] = {
            "lim": pb.glob[:7], "bound": pb.glob[7], "vterm": np.full(ws.N_TERM, 1e3 * sd_scale),
            "aterm": np.full(ws.N_TERM, 1e3 * pb.scale[2]), "span": pb.scale[0],
            "scale": pb.scale}
        self.solves: list[ReferenceSolve] = []
        self.stage_t = pb.opt.stage_samples * pb.T

    def solve(self, n: int, w0: np.ndarray, c: np.ndarray, v: np.ndarray, widen: int,
              lam: tuple[Any, Any] | None
              ) -> tuple[dict[str, Any], dict[str, Any], bool, tuple[Any, ...]]:
        """One IPOPT solve at ``n`` stages over the trust regions around ``c``, ``v``."""
        pb, ws = self.pb, self.pb.ws
        c0 = time.process_time()
        geo, trust = _geometry(pb, c, v, widen)
        p = ws.pack({"geo": geo, **self.p_base})
        lbx, ubx = _bounds(pb, trust, n)
        kw = {} if lam is None else {"lam_x0": lam[0], "lam_g0": lam[1]}
        sol = ws.solver(x0=np.clip(w0, lbx, ubx), p=p, lbx=lbx, ubx=ubx, lbg=ws.lbg,
                        ubg=ws.ubg, **kw)
        st = ws.solver.stats()
        x = np.asarray(sol["x"]).ravel()
        g = np.asarray(sol["g"]).ravel()
        slack = float(max(x[ws.slack_index(k)] for k in range(ws.N)))
        viol = _violation(ws, x, g, lbx, ubx)
        ok = (str(st.get("return_status")) == "Solve_Succeeded"
              and slack <= SLACK_FEASIBLE and viol <= VIOLATION_FEASIBLE)
        self.solves.append(ReferenceSolve(n, ok, str(st.get("return_status")),
                                          int(st.get("iter_count", 0)), slack, viol,
                                          time.process_time() - c0))
        return sol, st, ok, (p, lbx, ubx, trust)

    def nodes(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Node progress (mm) and feed (mm/s) of the decision vector ``w``."""
        ws, scale = self.pb.ws, self.pb.scale
        s = np.array([w[ws.z_slice(k).start] for k in range(ws.N + 1)]) * scale[0]
        v = np.array([w[ws.z_slice(k).start + 1] for k in range(ws.N + 1)]) * scale[1]
        return s, v

    def attempt(self, n: int, guess: TimedProfile | np.ndarray,
                lam: tuple[Any, Any] | None = None
                ) -> tuple[dict[str, Any], bool, tuple[Any, ...], dict[str, Any]]:
        """Solve at ``n`` from ``guess`` (a profile, or a decision vector with its
        multipliers ``lam``) over narrow trust regions (exponent ``ocp.NARROW``),
        recentred on the solution while one binds."""
        if isinstance(guess, np.ndarray):
            w0 = guess
            c, v = self.nodes(w0)
        else:
            w0, c, v = _guess(self.pb, guess, ocp.NARROW)
        for _ in range(RECENTRES + 1):
            sol, st, ok, extra = self.solve(n, w0, c, v, ocp.NARROW, lam)
            w = np.asarray(sol["x"]).ravel()
            c, v = self.nodes(w)
            if not (ok and ocp._trust_active(c, extra[3], 0.0, self.pb.L)):
                break
            w0, lam = w, (sol["lam_x"], sol["lam_g"])
        return sol, ok, extra, st

    def first(self, n_w: int, warm_start: TimedProfile) -> _Best | None:
        """The warm start's stage count, else the whole horizon: the first feasible."""
        for n in dict.fromkeys((n_w, self.pb.ws.N)):
            sol, ok, extra, st = self.attempt(n, warm_start)
            if ok:
                return (n, sol, extra, st)
        return None

    def _from(self, best: _Best, n: int) -> tuple[bool, _Best]:
        """A solve at ``n`` from ``best`` compressed in time."""
        guess = _compressed(_profile_of(self.pb, np.asarray(best[1]["x"]).ravel(), best[0]),
                            n, self.stage_t)
        sol, ok, extra, st = self.attempt(n, guess)
        return ok, (n, sol, extra, st)

    def descend(self, best: _Best) -> _Best:
        """Descend one stage at a time (the step doubles after ``GALLOP`` feasible steps in
        a row) until a solve is not feasible, then bisect between it and the least
        feasible one."""
        step, run, lo = 1, 0, 0
        while best[0] - step >= 1 and len(self.solves) < MAX_SOLVES:
            ok, cand = self._from(best, best[0] - step)
            if not ok:
                lo = cand[0]
                break
            best = cand
            run += 1
            if run >= GALLOP:
                step *= 2
        while best[0] - lo > 1 and lo > 0 and len(self.solves) < MAX_SOLVES:
            ok, cand = self._from(best, (lo + best[0]) // 2)
            if ok:
                best = cand
            else:
                lo = cand[0]
        return best

    def tighten(self, best: _Best) -> tuple[_Best, np.ndarray]:
        """The samples between nodes on the true curve: tighten a broken limit by its
        excess and solve again at the least stage count that stays feasible."""
        pb = self.pb
        tightened = np.ones(6)
        inv_lim = 1.0 / pb.lims
        for _ in range(TIGHTENINGS):
            prof = _profile_of(pb, np.asarray(best[1]["x"]).ravel(), best[0])
            worst = ocp._true_ratios(pb.curve, np.r_[np.zeros(ocp.HISTORY), prof.s_mm], pb.T,
                                     inv_lim).max(axis=0)
            if worst.max() <= 1.0 + 1e-9:
                break
            tightened *= np.maximum(worst * (1.0 + 2e-3), 1.0)
            pb.glob = pb.glob.copy()
            pb.glob[:6] = 1.0 / (pb.lims[:6] * (1.0 - pb.opt.limit_margin)) * tightened
            self.p_base["lim"] = pb.glob[:7]
            w_b, lam_b = np.asarray(best[1]["x"]).ravel(), (best[1]["lam_x"], best[1]["lam_g"])
            for n in range(best[0], pb.ws.N + 1):
                sol, ok, extra, st = self.attempt(n, w_b, lam_b)
                if ok:
                    best = (n, sol, extra, st)
                    break
            else:
                break
        return best, tightened


def reference_plan(
    curve: Any,
    limits: MachineLimits,
    model: Any,
    target_mm: float,
    warm_start: TimedProfile,
    *,
    options: ocp.OcpOptions | None = None,
    tol: float = 1e-8,
    max_iter: int = 3000,
    spare_stages: int = 1,
) -> Reference:
    """Minimum-time profile along ``curve`` by one whole-path OCP, run to convergence.

    Parameters
    ----------
    curve : optimizer.geometry.path.Path
        One rest-to-rest piece (no interior corner stop).
    limits : MachineLimits
    model : models.narx.MachineModel
        Both axes' NARX regressors with a CasADi export.
    target_mm : float
        Bound on the predicted contour error (tolerance minus margin), mm, > 0.
    warm_start : TimedProfile
        A profile along ``curve`` (the production answer): the first guess, and its
        number of stages ``n_w = ceil((samples - 2) / M)`` the upper end of the search.
    options : optimizer.planning.ocp.OcpOptions, optional
        Stage shape, margins and trust-region recentres (the receding-horizon
        planner's); ``horizon_stages`` becomes ``n_w + spare_stages``.
    tol, max_iter : float, int
        IPOPT's tolerances (overall, constraint violation, complementarity) and
        iteration limit per solve.
    spare_stages : int
        Stages beyond ``n_w`` in the built problem (tried when ``n_w`` is not feasible).

    Returns
    -------
    Reference
    """
    if not (math.isfinite(target_mm) and target_mm > 0):
        raise ValueError(f"target_mm must be a number > 0, got {target_mm!r}")
    opt = options or ocp.OcpOptions()
    cpu0 = time.process_time()
    M = opt.stage_samples
    T = float(warm_start.sample_period_s)
    n_w = max(2, int(math.ceil((warm_start.s_mm.size - 2) / M)))
    ws, build = reference_solver(model, opt, n_w + spare_stages, tol, max_iter)
    if abs(T - ws._T) > 1e-12:
        raise ValueError(f"the OCP is built for a {ws._T} s sample period, got {T}")
    L = float(curve.length)
    lims = np.array([limits.x.v_max_mm_s, limits.y.v_max_mm_s, limits.x.a_max_mm_s2,
                     limits.y.a_max_mm_s2, limits.x.jerk_max_mm_s3, limits.y.jerk_max_mm_s3,
                     limits.feed_max_mm_s or math.inf])
    sd_scale = max(float(np.max(np.diff(warm_start.s_mm))) / T, 1.0)
    scale = np.array([max(L, 1e-3), sd_scale, float(max(lims[2:4])), float(max(lims[4:6]))])
    pb = _Problem(curve=curve, ws=ws, opt=opt, L=L, T=T, lims=lims,
                  knots=ocp.knot_arc_lengths(curve),
                  glob=np.r_[1.0 / (lims * (1.0 - opt.limit_margin)),
                             target_mm * (1.0 - opt.contour_margin)],
                  scale=scale, zsc=np.r_[scale, ws._narx_scale(0), ws._narx_scale(1)],
                  j_ref=float(max(lims[4:6])))
    search = _Search(pb, sd_scale)
    best = search.first(n_w, warm_start)
    if best is None:
        return Reference(None, 0, math.inf, None, tuple(search.solves), False, math.nan,
                         ws.N, (1.0,) * 6, time.process_time() - cpu0, build)
    best = search.descend(best)
    best, tightened = search.tighten(best)
    n, sol, (p, lbx, ubx, trust), st = best
    x = np.asarray(sol["x"]).ravel()
    profile = _profile_of(pb, x, n)
    kkt = _kkt(ws, sol, st, p, lbx, ubx)
    return Reference(profile=profile, stages=n, cycle_time_s=profile.duration_s, kkt=kkt,
                     solves=tuple(search.solves),
                     trust_active=ocp._trust_active(search.nodes(x)[0], trust, 0.0, L),
                     max_slack=float(max(x[ws.slack_index(k)] for k in range(ws.N))),
                     horizon=ws.N, tightened=tuple(float(f) for f in tightened),
                     cpu_s=time.process_time() - cpu0, build_cpu_s=build)
