"""Stage-wise minimum-time feedrate OCP with the NARX contour constraint, receding horizon.

The path progress ``s(t)`` is planned at the command period ``T`` (250 us) by a
sequence of windows, each one optimal control problem of ``N`` stages of ``M``
samples (stage duration ``M T``, 2 ms by default), solved by IPOPT (or fatrop)
from a solver built once per model and horizon (:func:`window_solver`).

Stage ``k`` (acados/fatrop layout: no global variables)
-------------------------------------------------------
* state ``z_k = (s, sd, sdd, j_prev, X_x, X_y)``: path progress (mm, relative
  to the window's origin), its first two time derivatives, the path jerk of
  the previous stage (which gives the three samples before the stage exactly:
  the backward differences of the axis positions need them), and both axes'
  NARX delay lines (past velocity demands, mm/s, and past predicted following
  errors, mm; :func:`models.casadi_export.narx_step_function`);
* control ``j_k``: the path jerk, constant over the stage;
* dynamics ``z_{k+1} = F(z_k, j_k)``: exact triple-integrator propagation of
  the ``M`` samples ``s_i = s + sd (iT) + sdd (iT)^2/2 + j (iT)^3/6``, the axis
  positions ``x(s_i), y(s_i)`` from a smooth piecewise-quintic fit of the
  curve in arc length (:mod:`optimizer.planning.nlp_geometry`: position, tangent and
  ``kappa n`` exact at the breakpoints, C2; the breakpoints placed on the curve's knots
  and where the pieces' third derivative, the planned jerk per ``v^3``, is furthest from
  the curve's, :func:`stage_geometry`), the velocity demand
  ``u_i = (x_i - x_{i-1}) / T`` and the NARX recurrence rolled over the
  stage's samples inside ``F`` (so NARX states exist only at stage boundaries);
* path constraints: per-axis backward-difference acceleration and jerk at every
  sample of the stage, velocity at its middle and last sample, within
  ``(1 - limit_margin)`` of the limits, the feed limit, ``sd >= 0`` at the nodes and
  ``s_i >= s_{i-1}`` at every sample, and at every
  other sample the contour-error estimate (Zhu et al. 2013, :func:`optimizer.planning.nlp_contour.
  contour_estimate_sx`) within ``|eps| <= tolerance - margin``.

Objective and horizon
---------------------
A window of fixed duration ``N M T`` maximizes its terminal progress ``s_N``
(the dual of minimum time: the largest distance reachable in a given time is
the inverse function of the least time to reach a given distance), plus
``PROGRESS_WEIGHT`` times the mean node progress as a tie-breaker, with the
terminal set ``sd_N <= v_ref(s_N)``, ``v_ref`` the warm-start profile's feed
as a function of arc length (piecewise linear): from there on the warm start,
which is feasible, is slower than the state reached, so the rest of the path
stays followable in the sense of toppra's controllable set (Pham & Pham 2018)
restricted to the contour-feasible feeds the warm start found; optionally
(``OcpOptions.no_reversal``) no reversal, ``sd_N >= min(sdd_N, 0)^2 / (2 J)`` (``J``
the reference jerk: a state braking harder than its feed can stop within the jerk
limit runs back whatever follows, and the terminal set alone, bounding ``sd_N`` and
``sdd_N`` from above, admits it at the path end). The stages a
window adds beyond the previous window's plan follow the warm start in time
(:func:`_track`). Only the first
``C`` stages are committed; the next window starts from the committed state
(its NARX states run on the true curve's demands).

The last window is minimum time exactly: node ``n`` is held at rest at the path
end (``s = L``, ``sd = sdd = 0``, and the jerks from ``n`` on 0, by bounds: the
same solver; the exact dynamics hold the later nodes there, and the rows that
rest makes identically active are dropped, :func:`_arrival_bounds`), and the
least feasible ``n`` is found by bisection, each solve warm started from the
last feasible one.

Acceptance
----------
Every committed stretch is checked sample by sample on the true curve (axis
limits by backward differences; the contour error by the NARX on the true
demands): a window whose samples between the nodes break a limit is solved
again with that limit tightened by the excess. The pipeline checks the whole
profile once more (:func:`optimizer.planning.evaluation.check_profile`) and keeps its
heuristic profile when the OCP's answer does not hold or is not shorter.

References: J. Verscheure et al., "Time-optimal path tracking for robots: a
convex optimization approach", IEEE TAC 54 (2009); H. Pham, Q.-C. Pham, "A new
approach to time-optimal path parameterization based on reachability
analysis", IEEE T-RO 34 (2018); L. Vanroye et al., "FATROP: a fast constrained
optimal control problem solver for robot trajectory optimization and control",
IROS 2023.
"""

from __future__ import annotations

import contextlib
import dataclasses
import enum
import hashlib
import logging
import math
import os
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from optimizer.planning.limits import MachineLimits
from optimizer.planning.nlp_contour import contour_estimate_sx
from optimizer.planning.nlp_geometry import DEGREE, horner_derivatives
from optimizer.planning.profile import TimedProfile

__all__ = [
    "OcpOptions",
    "OcpResult",
    "OcpStatus",
    "SOLVERS",
    "plan_ocp",
    "window_solver",
]

logger = logging.getLogger(__name__)

#: Solvers the OCP can be built for (``nlpsol`` plugin names).
SOLVERS = ("ipopt", "fatrop")
HESSIANS = ("exact", "limited-memory")
#: Samples before a stage that the third backward difference reaches.
HISTORY = 3
#: Scale of the NARX demand states (mm/s) and error states (mm) in the decision vector.
U_SCALE = 1000.0
Y_SCALE = 0.1
#: Cost of a unit of contour slack per stage (the bound is elastic: a window is always
#: feasible; the acceptance check on the true curve decides), against a terminal progress
#: of order 1.
SLACK_WEIGHT = 1e4
#: The last window starts where the warm start has this fraction of a horizon left.
END_FRACTION = 0.9
#: Distance (mm) from the path end within which an ordinary window's node counts as
#: arrived: that window is solved again as the last one.
END_REACH_MM = 1e-3
#: Distance (mm) from the path end within which the motion counts as at rest there.
END_ARRIVED_MM = 1e-6
#: Last windows (arriving at rest at the path end) that may be solved as ordinary windows
#: when no stop fits: each commits its first stages and the stop is planned again.
MAX_END_FALLBACKS = 3
#: Commits that a failed window's follow of the warm start (:func:`_follow`) may go back over.
FOLLOW_BACK = 2
#: Path-jerk scales (of the reference axis jerk) :func:`_follow` tries, in order, and
#: whether the first stage goes on with the committed jerk.
FOLLOW_JERKS = ((1.0, False), (0.5, False), (0.5, True), (0.25, False), (0.25, True))
#: Compiled window solvers kept on disk (:class:`_JitCache`), the most recently used.
JIT_CACHE_KEEP = 8
#: Re-linearisations of the axis rows of :func:`_guess_jerks` (``axes``), and the margin
#: of those rows below each axis limit (a fraction of it).
AXIS_PASSES = 8
AXIS_MARGIN = 2e-3
#: Scaled violation of the no-reversal row at a window's end above which the window is
#: solved again with the row (``OcpOptions.guard_reversal``).
REVERSAL_TOL = 1e-3
#: Width of the (scaled) bounds that hold the last window's arrival node at rest.
PIN = 1e-9
#: Status of a stop of the last window that no motion within the jerk bound makes (the
#: window NLP is not solved).
NO_STOP = "No_Stop_Within_Jerk_Bound"
#: Distance (mm) inside the curve at which a geometry piece takes the tangent and
#: curvature of a breakpoint where the parametrisation's speed vanishes.
FRAME_NUDGE_MM = 1e-4
#: Trust-region exponent of the final solve of a window (regions 2**NARROW as wide).
NARROW = -2
#: Weight of the mean node progress beside the terminal progress: where the terminal set
#: fixes ``s_N`` (a slow point of the warm start inside the window) the committed stages
#: are otherwise free to dawdle; the time-optimal motion is the furthest along at every
#: node (it dominates), so this only selects it among the motions of largest ``s_N``.
PROGRESS_WEIGHT = 0.05
#: Weight of the squared jerk change between stages (relative to the progress objective):
#: removes the flat directions of bang-bang jerk without moving the optimum measurably.
JERK_SMOOTHING = 1e-6
#: Directions per call of a compiled derivative of the stage function (``jit``).
JIT_DIRECTIONS = 4


class OcpStatus(enum.StrEnum):
    """Outcome of :func:`plan_ocp`.

    ``OK``: a rest-to-rest profile that passed the per-window acceptance checks.
    ``FAILED``: a window's solve did not end at a feasible point (``message``
    says where); no profile. ``TIME_LIMIT``: the deadline passed; no profile.
    """

    OK = "ok"
    FAILED = "failed"
    TIME_LIMIT = "time_limit"


@dataclass(frozen=True)
class OcpOptions:
    """Shape and solver settings of the receding-horizon OCP.

    Parameters
    ----------
    stage_samples : int
        ``M``: samples per stage (constant jerk), 8 = 2 ms at 250 us.
    horizon_stages : int
        ``N``: stages per window.
    commit_stages : int
        ``C``: stages kept from each window.
    geometry_pieces_per_stage : int
        ``Q``: quintic geometry pieces over each stage's trust region.
    limit_margin : float
        Relative margin kept below every axis limit at the nodes (samples between
        nodes are checked on the true curve).
    contour_margin : float
        Relative margin kept below ``target_mm`` by the contour rows (the samples
        between them and the true curve's NARX run are checked).
    solver : str
        ``"ipopt"`` (default) or ``"fatrop"``.
    max_iter : int
        Iteration limit per window solve.
    tol : float
        Solver tolerance (IPOPT ``tol``, fatrop ``tol``).
    jit : bool
        Build the window NLP from calls of the stage function and compile the stage
        function and its derivatives with gcc (CasADi ``jit``); the built solver is
        cached on disk (:class:`_JitCache`), so the compiler runs once per problem on a
        machine. Off by default: the compiled derivatives round differently, the
        iterates differ and the Hessian is only slightly cheaper.
    hessian : str
        ``"exact"`` (default): the Hessian of the Lagrangian, the NARX network rolled
        through every stage; ``"limited-memory"``: IPOPT's L-BFGS approximation of it
        (``hessian_approximation``, ``limited_memory_max_history`` pairs), which skips
        the second derivatives of the network (IPOPT only).
    lbfgs_history : int
        Correction pairs kept by ``"limited-memory"`` (IPOPT
        ``limited_memory_max_history``).
    recentres : int
        Re-solves of a window whose solution ends on its geometry trust region
        (the pieces are centred on that solution and widened 2x each time).
    retries : int
        Re-solves of a window whose committed samples break a limit or the contour
        bound between nodes (each tightens the broken bound by the excess).
    no_reversal : bool
        Add the no-reversal row ``sd_N >= min(sdd_N, 0)^2 / (2 J)`` to every ordinary
        window (``J`` the reference jerk): a window may not end braking harder than its
        feed can stop within the jerk limit. Off by default: it lets windows near the path
        end keep a stop but changes the path through the windows elsewhere (measured in
        docs/BENCHMARKS.md).
    guard_reversal : bool
        An accepted ordinary window that ends where the last window starts (the warm
        start has ``END_FRACTION`` of a horizon left there) in a state that breaks the
        no-reversal row (it must run back whatever follows, e.g. 1.7 mm before the end
        at 126 mm/s braking at 23 m/s^2) is solved once more with the row (the
        no-reversal solver, built once), from its own solution; that solution replaces
        it when it passes the same check, else the first one stands. Every other window
        is solved as before.
    rescue_no_reversal : bool
        Where a run without the no-reversal row fails, the pipeline
        (:func:`~optimizer.planning.pipeline.optimize_segment`) plans the piece once more
        with it (a solver of its own, built once); the figures are then both runs' sums.
    follows : int
        Windows per run that may follow the warm start when their solve fails
        (:func:`_follow`): the motion from the committed state that tracks the warm
        start in time (stopping at the end where the warm start does), else a transition
        onto the warm start's own samples, is committed over the failed window's stages
        when it passes the check on the true curve, else from the state before the last
        one or two commits (over as many more stages); the next window is solved from
        where it ends. 0: a failed window ends the run without a profile.
    passes : int
        Runs of the whole receding-horizon plan over a piece (the pipeline's
        :func:`~optimizer.planning.pipeline.optimize_segment`, not :func:`plan_ocp`
        itself). Pass 1 starts from the heuristic; pass ``k + 1`` starts from pass
        ``k``'s profile (run at ``pass_speed``) when that holds the pipeline's check
        and is shorter than the answer before it. The warm start is also the terminal
        feed table of every window (``sd_N <= v_ref(s_N)``,
        ``sdd_N <= min(0, a_ref(s_N))``), so a faster feasible warm start loosens the
        terminal set where the heuristic's profile held the horizon back. A pass that
        fails, breaks the check or is not shorter leaves the previous answer; every
        pass counts against the deadline.
    pass_speed : float
        Passes 2.. start from the last answer run at this factor of its speed
        (``s(pass_speed t)``, in (0, 1]): the answer lies on the edge of its own terminal table
        (the smallest feed and acceleration over each node's cell), the slowed one
        inside it.
    pass_gain : float
        Relative shortening below which no further pass is run: after a pass with
        ``1 - T_k / T_{k-1} <= pass_gain`` (``T_0`` the heuristic's cycle time) the
        passes stop.
    """

    stage_samples: int = 8
    horizon_stages: int = 40
    commit_stages: int = 16
    geometry_pieces_per_stage: int = 4
    limit_margin: float = 2e-3
    contour_margin: float = 3e-3
    solver: str = "ipopt"
    max_iter: int = 80
    tol: float = 1e-6
    jit: bool = False
    hessian: str = "exact"
    lbfgs_history: int = 6
    retries: int = 3
    recentres: int = 4
    no_reversal: bool = False
    guard_reversal: bool = True
    rescue_no_reversal: bool = True
    follows: int = 6
    passes: int = 1
    pass_gain: float = 5e-3
    pass_speed: float = 0.97

    def __post_init__(self) -> None:
        if self.follows < 0:
            raise ValueError(f"follows must be >= 0, got {self.follows}")
        if self.passes < 1:
            raise ValueError(f"passes must be >= 1, got {self.passes}")
        if not 0.0 <= self.pass_gain < 1.0:
            raise ValueError(f"pass_gain must be in [0, 1), got {self.pass_gain}")
        if not 0.0 < self.pass_speed <= 1.0:
            raise ValueError(f"pass_speed must be in (0, 1], got {self.pass_speed}")
        if self.solver not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS}, got {self.solver!r}")
        if self.hessian not in HESSIANS:
            raise ValueError(f"hessian must be one of {HESSIANS}, got {self.hessian!r}")
        if self.hessian != "exact" and self.solver != "ipopt":
            raise ValueError(f"hessian {self.hessian!r} needs solver 'ipopt' "
                             f"(fatrop uses the exact Hessian), got {self.solver!r}")
        if self.lbfgs_history < 1:
            raise ValueError(f"lbfgs_history must be >= 1, got {self.lbfgs_history}")
        if not 0 < self.commit_stages < self.horizon_stages:
            raise ValueError("need 0 < commit_stages < horizon_stages")
        if self.stage_samples < 4 or self.stage_samples % 2:
            raise ValueError("stage_samples must be even and >= 4")


@dataclass(frozen=True)
class WindowStats:
    """One window solve: where it started, how many stages it kept, what the solver did."""

    s_start_mm: float
    committed_stages: int
    iterations: int
    cpu_s: float
    return_status: str
    retries: int = 0
    end_bisection: int = 0


@dataclass(frozen=True)
class OcpResult:
    """Result of :func:`plan_ocp`.

    Parameters
    ----------
    status : OcpStatus
    profile : TimedProfile or None
        ``s(t)`` rest to rest at the command period (``None`` unless ``OK``).
    solver : str
    iterations : int
        Solver iterations summed over every solve.
    cpu_s : float
        CPU time of the whole plan (``time.process_time``), s.
    build_cpu_s : float
        CPU time spent building the cached solver in this call, s (0 when cached).
    windows : tuple of WindowStats
    max_dual_infeasibility, max_constraint_violation : float or None
        Largest final ``inf_du`` / ``inf_pr`` (scaled) of the committed solves and, when
        planning stops at a failed window, of that window's last solve; ``None`` when no
        such solve reported them (the time limit before the first commit).
    converged : bool
        Every committed solve ended ``Solve_Succeeded`` (or fatrop's success).
    message : str
    extra : dict
        ``shifted_windows``; ``solver_cpu_s``: the solver's CPU time by part summed over
        every solve (``total``, ``nlp_hess_l``, ``nlp_jac_g``, ``nlp_g``, ...), s.
    """

    status: OcpStatus
    profile: TimedProfile | None
    solver: str
    iterations: int
    cpu_s: float
    build_cpu_s: float
    windows: tuple[WindowStats, ...] = ()
    max_dual_infeasibility: float | None = None
    max_constraint_violation: float | None = None
    converged: bool = False
    message: str = ""
    extra: dict[str, Any] = field(default_factory=dict)


# -- the symbolic problem ------------------------------------------------------------


@dataclass(frozen=True)
class _Key:
    n: int
    m: int
    pieces: int
    solver: str
    jit: bool
    model_key: str
    max_iter: int
    tol: float
    hessian: str = "exact"
    lbfgs_history: int = 0
    no_reversal: bool = False


class WindowSolver:
    """One built window OCP: the ``nlpsol`` and its layout.

    Decision vector (scaled): ``[z_0, j_0, z_1, j_1, ..., z_{N-1}, j_{N-1}, z_N]``;
    parameters: per stage its geometry (``Q`` quintic pieces of both axes over the
    stage's trust region ``[a_k, a_k + Q h_k]``, relative to the curve at ``a_k``),
    then the inverse limits, the contour bound, the terminal feed table, the span
    and the scales. ``solver_options`` replaces the ``nlpsol`` options of
    :func:`_solver_options` (e.g. tighter tolerances).
    """

    N_TERM = 33  # points of the terminal feed table over the window's span

    def __init__(self, key: _Key, steps: tuple[Any, Any], n_state: tuple[int, int],
                 n_u: tuple[int, int], solver_options: dict[str, Any] | None = None) -> None:
        self.key = key
        N, M, Q = key.n, key.m, key.pieces
        self.N, self.M, self.Q = N, M, Q
        self.n_state = n_state
        self.n_u = n_u
        nxa, nxb = n_state
        nz = 4 + nxa + nxb
        self.nz = nz
        n_coef = Q * (DEGREE + 1)
        self.n_geo = 2 * n_coef + 2 * Q  # cx, cy, piece starts, piece lengths
        self._p_sizes = {"geo": N * self.n_geo, "lim": 7, "bound": 1, "vterm": self.N_TERM,
                         "aterm": self.N_TERM, "span": 1, "scale": 4}
        self._p_off: dict[str, slice] = {}
        off = 0
        for k, n in self._p_sizes.items():
            self._p_off[k] = slice(off, off + n)
            off += n
        self.n_p = off
        self._T = 250e-6
        n_mono = self._build_stage(steps)
        nlp = self._build_nlp(n_mono)
        sopts = (solver_options if solver_options is not None
                 else _solver_options(key, self.lbg, self.ubg))
        if not key.jit:
            self.solver = ca.nlpsol("window", key.solver, nlp, sopts)
        else:
            cache = _JitCache(key, nlp, sopts)
            with cache.locked():
                self.solver = cache.load()
                if self.solver is None:
                    nlp = self._build_nlp(n_mono, compile_stage=True)
                    self.solver = ca.nlpsol("window", key.solver, nlp, sopts)
                    cache.save(self.solver)
        self._idx_z = [k * (nz + 2) for k in range(N + 1)]

    def _build_stage(self, steps: tuple[Any, Any]) -> int:
        """The stage function ``stage(z, j, slack, geo, glob) -> (z_next, g)`` (SX, physical
        units): the exact triple integrator over the stage's ``M`` samples at constant jerk
        ``j``, the NARX recurrences of both axes rolled over them (``steps``), and the rows
        ``g``: progress non-decreasing at every sample, the axis acceleration and jerk
        (backward differences) at every sample and the axis velocity at two, the contour
        estimate against the bound with the elastic ``slack`` at ``contour_samples``, and
        the feed. Sets ``stage``, ``n_rows``, ``contour_samples``; returns the number of
        monotonicity rows (the first rows of ``g``)."""
        M, Q, T, nz, n_state = self.M, self.Q, self._T, self.nz, self.n_state
        n_coef = Q * (DEGREE + 1)
        zs = ca.SX.sym("z", nz)
        us = ca.SX.sym("j")
        pgeo = ca.SX.sym("geo", self.n_geo)
        pglob = ca.SX.sym("glob", 8)  # lim (7), bound
        cx, cy = pgeo[:n_coef], pgeo[n_coef:2 * n_coef]
        starts, lens = pgeo[2 * n_coef:2 * n_coef + Q], pgeo[2 * n_coef + Q:]
        lim, bound = pglob[:7], pglob[7]
        s0, v0, a0, jp = zs[0], zs[1], zs[2], zs[3]
        i_fw = np.arange(1, M + 1) * T
        i_bw = np.arange(HISTORY, 0, -1) * T  # samples -3, -2, -1
        s_list = [s0 - v0 * t + a0 * t**2 / 2 - jp * t**3 / 6 for t in i_bw] + [s0]
        s_list += [s0 + v0 * t + a0 * t**2 / 2 + us * t**3 / 6 for t in i_fw]
        geo_x = [_local_poly(cx, s, starts, lens, Q) for s in s_list]
        geo_y = [_local_poly(cy, s, starts, lens, Q) for s in s_list]
        pos = [[g[0] for g in geo_x], [g[0] for g in geo_y]]
        # progress non-decreasing at every sample (s_dot >= 0 at the nodes does not keep
        # the cubic between them from running back where the motion creeps)
        rows = [(s_list[HISTORY + 1 + i] - s_list[HISTORY + i]) / T * 1e-3 for i in range(M)]
        n_mono = len(rows)
        errs = []
        narx_next = []
        x_off = 4
        for a in range(2):
            q = pos[a]
            X = zs[x_off:x_off + n_state[a]]
            x_off += n_state[a]
            ys = []
            vel = []
            for i in range(M):
                k = HISTORY + 1 + i
                vel.append((q[k] - q[k - 1]) / T)
                y, X = steps[a](vel[-1], X)
                ys.append(y)
            narx_next.append(X)
            errs.append(ys)
            for i in range(M):
                k = HISTORY + 1 + i
                acc = (q[k] - 2 * q[k - 1] + q[k - 2]) / T**2
                jer = (q[k] - 3 * q[k - 1] + 3 * q[k - 2] - q[k - 3]) / T**3
                rows += [acc * lim[2 + a], jer * lim[4 + a]]
                if i in (M // 2 - 1, M - 1):
                    rows.append(vel[i] * lim[a])
        slack = ca.SX.sym("slack")
        self.contour_samples = tuple(range(1, M, 2))
        for i in self.contour_samples:
            k = HISTORY + 1 + i
            dx, ddx = geo_x[k][1], geo_x[k][2]
            dy, ddy = geo_y[k][1], geo_y[k][2]
            kap = dx * ddy - dy * ddx
            eps = contour_estimate_sx((errs[0][i], errs[1][i]), (dx, dy), (-dy, dx), kap)
            rows += [eps / bound - slack, eps / bound + slack]
        feed = (s_list[HISTORY + M // 2] - s_list[HISTORY + M // 2 - 1]) / T
        rows.append(feed * lim[6])
        z_next = ca.vertcat(s_list[-1], v0 + a0 * M * T + us * (M * T) ** 2 / 2,
                            a0 + us * M * T, us, narx_next[0], narx_next[1])
        self._stage_sx = ([zs, us, slack, pgeo, pglob], [z_next, ca.vertcat(*rows)])
        self.stage = ca.Function("stage", *self._stage_sx,
                                 ["z", "j", "slack", "geo", "glob"], ["z_next", "g"])
        self.n_rows = len(rows)
        return n_mono

    def _build_nlp(self, n_mono: int, compile_stage: bool = False) -> dict[str, Any]:
        """The window NLP over ``w = [z_0, j_0, slack_0, ..., z_N]`` (scaled): the stage
        function chained over ``N`` stages (equality rows ``z_{k+1} = stage(z_k, j_k)``),
        the no-reversal row ``sd_N >= min(sdd_N, 0)^2 / (2 J)`` (with
        ``no_reversal``), the terminal set
        ``sd_N <= v_ref(s_N)``, ``sdd_N <= a_ref(s_N)`` (tables piecewise linear over the
        span; these three rows last), and the objective
        ``-s_N - PROGRESS_WEIGHT mean_k s_k + SLACK_WEIGHT sum_k slack_k +
        JERK_SMOOTHING sum_k (j_k - j_{k-1})^2``. Sets ``w``, ``n_w``, ``lbg``, ``ubg``;
        returns the ``nlpsol`` problem.

        Without ``jit`` the problem is one SX expression (the stage function inlined
        ``N`` times: its derivatives are those of the whole chain). With ``jit`` it is an
        MX graph of ``N`` calls of the stage function, so the solver's derivatives are
        calls of the stage function's own derivatives (forward over adjoint for the
        Hessian of the Lagrangian, one dense block per stage), each compiled once (when
        ``compile_stage``)."""
        N, nz = self.N, self.nz
        sym = ca.MX if self.key.jit else ca.SX
        stage = self.stage
        if compile_stage:
            stage = ca.Function("stage", *self._stage_sx, ["z", "j", "slack", "geo", "glob"],
                                ["z_next", "g"], _jit_options(_JitCache.so_dir()))
        p = sym.sym("p", self.n_p)
        geo_all = p[self._p_off["geo"]]
        glob = ca.vertcat(p[self._p_off["lim"]], p[self._p_off["bound"]])
        vterm, span = p[self._p_off["vterm"]], p[self._p_off["span"]]
        sc = p[self._p_off["scale"]]
        z_scale = ca.vertcat(sc[0], sc[1], sc[2], sc[3],
                             ca.DM(self._narx_scale(0)), ca.DM(self._narx_scale(1)))
        w_parts = []
        g_parts = []
        lbg: list[np.ndarray] = []
        ubg: list[np.ndarray] = []
        Z = [sym.sym(f"z{k}", nz) for k in range(N + 1)]
        U = [sym.sym(f"j{k}") for k in range(N)]
        S = [sym.sym(f"slack{k}") for k in range(N)]
        f = 0
        one = np.ones(self.n_rows)
        lo = -one.copy()
        lo[-1] = 0.0  # feed >= 0
        lo[:n_mono], one[:n_mono] = 0.0, np.inf
        # contour rows eps/bound - slack <= 1, eps/bound + slack >= -1 (before the feed row)
        n_c = len(self.contour_samples)
        for r in range(n_c):
            lo[-1 - 2 * n_c + 2 * r] = -np.inf
            one[-2 * n_c + 2 * r] = np.inf
        for k in range(N):
            w_parts += [Z[k], U[k], S[k]]
            f += SLACK_WEIGHT * S[k]
            gk_geo = geo_all[k * self.n_geo:(k + 1) * self.n_geo]
            zn, gk = stage(Z[k] * z_scale, U[k] * sc[3], S[k], gk_geo, glob)
            g_parts += [Z[k + 1] - zn / z_scale, gk]
            lbg += [np.zeros(nz), lo]
            ubg += [np.zeros(nz), one]
            if k:
                f += JERK_SMOOTHING * (U[k] - U[k - 1]) ** 2
        w_parts.append(Z[N])
        # terminal set: sd_N <= v_ref(s_N), piecewise linear over the span
        grid = np.linspace(0.0, 1.0, self.N_TERM)
        x_n = ca.fmin(ca.fmax(Z[N][0] * sc[0] / span, 0.0), 1.0) * (self.N_TERM - 1)
        aterm = p[self._p_off["aterm"]]
        v_ref = vterm[0]
        a_ref = aterm[0]
        for i in range(1, self.N_TERM):
            ramp = ca.fmin(ca.fmax(x_n - (i - 1), 0.0), 1.0)
            v_ref += (vterm[i] - vterm[i - 1]) * ramp
            a_ref += (aterm[i] - aterm[i - 1]) * ramp
        del grid
        # no reversal after s_N: from (sd_N, sdd_N < 0) under a path jerk of at most J
        # (the reference jerk) the feed falls by sdd_N^2 / (2 J) before the acceleration
        # is back at 0, so a continuation that never runs back needs
        # sd_N >= min(sdd_N, 0)^2 / (2 J)
        # (OcpOptions.no_reversal)
        if self.key.no_reversal:
            sd_n, sdd_n = Z[N][1] * sc[1], Z[N][2] * sc[2]
            g_parts.append((sd_n - ca.fmin(sdd_n, 0.0) ** 2 / (2.0 * sc[3])) / sc[1])
            lbg.append(np.array([0.0]))
            ubg.append(np.array([np.inf]))
        # the terminal set: not faster than the warm start there, and not accelerating
        # more (or decelerating less) than it does
        g_parts.append((Z[N][1] * sc[1] - v_ref) / sc[1])
        g_parts.append((Z[N][2] * sc[2] - a_ref) / sc[2])
        lbg.append(np.array([-np.inf, -np.inf]))
        ubg.append(np.array([0.0, 0.0]))
        f += -Z[N][0] - PROGRESS_WEIGHT * sum(Z[k][0] for k in range(1, N + 1)) / N
        self.w = ca.vertcat(*w_parts)
        self.n_w = self.w.shape[0]
        self.lbg = np.concatenate(lbg)
        self.ubg = np.concatenate(ubg)
        # stage 0 is fixed by the committed state but for its jerk: its contour rows are
        # left to the acceptance check (the committed NARX state is the true curve's, not
        # the model geometry's, so the bound may be unreachable there by rounding)
        i0 = nz + self.n_rows - 1 - 2 * n_c
        self.lbg[i0:i0 + 2 * n_c] = -np.inf
        self.ubg[i0:i0 + 2 * n_c] = np.inf
        nlp = {"x": self.w, "p": p, "f": f, "g": ca.vertcat(*g_parts)}
        return nlp

    def _narx_scale(self, a: int) -> np.ndarray:
        nx, du = self.n_state[a], self.n_u[a]
        return np.r_[np.full(du, U_SCALE), np.full(nx - du, Y_SCALE)]

    def pack(self, values: dict[str, Any]) -> np.ndarray:
        p = np.zeros(self.n_p)
        for k, sl in self._p_off.items():
            p[sl] = np.asarray(values[k], dtype=float).ravel()
        return p

    def z_slice(self, k: int) -> slice:
        return slice(self._idx_z[k], self._idx_z[k] + self.nz)

    def u_index(self, k: int) -> int:
        return self._idx_z[k] + self.nz

    def slack_index(self, k: int) -> int:
        return self._idx_z[k] + self.nz + 1


def _solver_options(key: _Key, lbg: np.ndarray, ubg: np.ndarray) -> dict[str, Any]:
    """``nlpsol`` options for ``key.solver`` (IPOPT: adaptive barrier, warm start from the
    shifted solution and its multipliers, no scaling; fatrop: the structure detected and
    its equality rows marked), with ``jit`` compilation if asked for."""
    if key.solver == "ipopt":
        sopts: dict[str, Any] = {
            "ipopt": {"print_level": 0, "sb": "yes", "linear_solver": "mumps",
                      "mu_strategy": "adaptive", "max_iter": key.max_iter,
                      "tol": key.tol, "acceptable_tol": 1e-3, "acceptable_iter": 2,
                      "acceptable_constr_viol_tol": 1e-6, "constr_viol_tol": 1e-8,
                      "warm_start_init_point": "yes",
                      "warm_start_bound_push": 1e-6, "warm_start_mult_bound_push": 1e-6,
                      "mu_init": 1e-3, "nlp_scaling_method": "none"},
            "print_time": False}
        if key.hessian == "limited-memory":
            sopts["ipopt"].update({"hessian_approximation": "limited-memory",
                                   "limited_memory_max_history": key.lbfgs_history})
    else:
        sopts = {"structure_detection": "auto", "print_time": False, "debug": False,
                 "equality": [bool(lo == hi) for lo, hi in zip(lbg, ubg, strict=True)],
                 "fatrop": {"print_level": 0, "max_iter": key.max_iter, "tol": key.tol,
                            "mu_init": 1e-2}}
    return sopts


def _jit_options(directory: Path) -> dict[str, Any]:
    """CasADi ``Function`` options that compile a function and every derivative of it
    with the system C compiler (``jit``, the ``shell`` compiler plugin, ``-O1``), its
    sources and libraries in ``directory``, the binaries embedded when serialized.

    Derivatives take at most ``JIT_DIRECTIONS`` directions per call (``max_num_dir``):
    the Hessian block of a stage (about 20 forward directions over the adjoint) in one
    function is C that the compiler needs gigabytes for; in batches of a few directions
    it is called a few times more, each call compiled small."""
    jit = {"jit": True, "compiler": "shell", "jit_serialize": "embed", "jit_cleanup": False,
           "max_num_dir": JIT_DIRECTIONS,
           "jit_options": {"flags": ["-O1"], "verbose": False, "cleanup": False,
                           "directory": f"{directory}{os.sep}"}}
    return {**jit, "der_options": dict(jit)}


class _JitCache:
    """The compiled window solver of one :class:`_Key` on disk (CasADi serialization with
    the compiled derivatives embedded), so the compiler runs once per model, horizon and
    solver settings on a machine, not once per process.

    Directory: ``$CONTOURFEED_OCP_CACHE``, else ``$XDG_CACHE_HOME/contourfeed/ocp``, else
    ``~/.cache/contourfeed/ocp``. The file name hashes the key, the CasADi version, the
    solver options and the problem itself (the serialized expression graph of ``f`` and
    ``g`` with the stage function in it), so a changed formulation or model never loads a
    stale solver, and an edit that leaves the problem as it was keeps the cache. A file
    that does not load is built again.
    Loading and building hold a lock on the directory (processes that need the same
    solver wait for one compile and load its result). A load marks its file used (its
    modification time); a save keeps the ``JIT_CACHE_KEEP`` most recently used solvers
    and deletes the rest, so formulations and models that are gone do not fill the disk.
    """

    def __init__(self, key: _Key, nlp: dict[str, Any], solver_options: dict[str, Any]
                 ) -> None:
        h = hashlib.sha1(repr(key).encode())
        h.update(ca.__version__.encode())
        h.update(repr(sorted(solver_options.items())).encode())
        problem = ca.Function("problem", [nlp["x"], nlp["p"]], [nlp["f"], nlp["g"]])
        h.update(problem.serialize().encode())
        self.path = self.root() / f"window-{key.solver}-{h.hexdigest()[:20]}.casadi"

    @staticmethod
    def root() -> Path:
        env = os.environ.get("CONTOURFEED_OCP_CACHE")
        if env:
            return Path(env)
        xdg = os.environ.get("XDG_CACHE_HOME")
        return (Path(xdg) if xdg else Path.home() / ".cache") / "contourfeed" / "ocp"

    @classmethod
    def so_dir(cls) -> Path:
        """Where the compiler's files and the loaded libraries live."""
        d = cls.root() / "lib"
        d.mkdir(parents=True, exist_ok=True)
        return d

    @contextlib.contextmanager
    def locked(self) -> Iterator[None]:
        """Hold the directory's lock (``flock``) while loading or building; the files the
        compiler wrote and the libraries a load unpacked are unlinked on release (the
        process keeps its mappings)."""
        import fcntl

        with open(self.so_dir() / ".lock", "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            before = set(self.so_dir().iterdir())
            try:
                yield
            finally:
                for f in set(self.so_dir().iterdir()) - before:
                    f.unlink(missing_ok=True)

    def load(self) -> Any | None:
        """The cached solver, or ``None`` (call under :meth:`locked`)."""
        if not self.path.is_file():
            return None
        try:
            solver = ca.Function.load(str(self.path))
        except RuntimeError as exc:
            logger.warning("OCP solver cache %s does not load (%s): building it",
                           self.path, exc)
            return None
        with contextlib.suppress(OSError):  # a read-only cache still loads
            self.path.touch()
        return solver

    def save(self, solver: Any) -> None:
        """Write ``solver`` (atomically: a temporary file renamed)."""
        tmp = self.path.with_suffix(f".{os.getpid()}.tmp")
        try:
            solver.save(str(tmp))
            os.replace(tmp, self.path)
        except (OSError, RuntimeError) as exc:
            logger.warning("OCP solver cache %s not written: %s", self.path, exc)
            tmp.unlink(missing_ok=True)
        self.prune(self.path.parent)

    @staticmethod
    def prune(directory: Path, keep: int | None = None) -> list[Path]:
        """Delete all but the ``keep`` (``JIT_CACHE_KEEP``) most recently used solvers in
        ``directory``; returns the deleted files."""
        keep = JIT_CACHE_KEEP if keep is None else keep

        def used(f: Path) -> float:
            try:
                return f.stat().st_mtime
            except OSError:
                return -math.inf

        files = sorted(directory.glob("window-*.casadi"), key=used, reverse=True)
        for f in files[keep:]:
            with contextlib.suppress(OSError):
                f.unlink()
        return files[keep:]


def _local_poly(coef: Any, s: Any, starts: Any, lens: Any, Q: int) -> tuple[Any, Any, Any]:
    """Value and first two arc-length derivatives at ``s`` of ``Q`` quintic pieces (SX).

    Piece ``q`` covers ``[starts[q], starts[q] + lens[q]]`` in ``tau = (s - starts[q]) /
    lens[q]``; the piece is selected by comparisons (``if_else``), the end pieces
    extrapolate.
    """
    idx = 0
    for q in range(1, Q):
        idx += s >= starts[q]
    vals, d1s, d2s = [], [], []
    for q in range(Q):
        h = lens[q]
        tau = (s - starts[q]) / h
        val, d1, d2 = horner_derivatives(
            [coef[q * (DEGREE + 1) + j] for j in range(DEGREE + 1)], tau)
        vals.append(val)
        d1s.append(d1 / h)
        d2s.append(d2 / h**2)
    if Q == 1:
        return vals[0], d1s[0], d2s[0]
    return (ca.conditional(idx, vals[:-1], vals[-1]), ca.conditional(idx, d1s[:-1], d1s[-1]),
            ca.conditional(idx, d2s[:-1], d2s[-1]))


def knot_arc_lengths(curve: Any) -> np.ndarray:
    """Arc lengths of the curve's interior knots inside ``[0, length]`` (where its third
    derivative may jump), mm; empty for a curve without ``knots``."""
    base = getattr(curve, "_curve", curve)
    knots = getattr(base, "knots", None)
    if knots is None:
        return np.empty(0)
    t = np.unique(np.asarray(knots, dtype=float))
    if t.size <= 2:
        return np.empty(0)
    s = np.asarray(curve.arc_length.s_of_u(t[1:-1]), dtype=float)
    out: np.ndarray = s[(s > 0.0) & (s < float(curve.length))]
    return out


def _frames(curve: Any, s_mm: np.ndarray) -> tuple[np.ndarray, ...]:
    """Position and one-sided frames of ``curve`` at arc lengths ``s_mm`` (flat).

    Returns ``(p, t_l, kn_l, t_r, kn_r)``, each ``(n, 2)``: the point, and the unit
    tangent and ``kappa n`` just before and just after it (a knot where the curvature
    jumps: each piece takes its side's). Where the parametrisation's speed vanishes
    (repeated control points at an end: the curvature formula gives inf or nan) the
    frame is the limit from inside, taken ``FRAME_NUDGE_MM`` along the curve (its change
    there, ``kappa * FRAME_NUDGE_MM``, is far below the pieces' error).
    """
    length = float(curve.length)
    s = np.clip(np.asarray(s_mm, dtype=float), 0.0, length)
    u = curve.arc_length.u_of_s(s)
    pt = np.asarray(curve(u), dtype=float)[:, :2]
    u_in = u.copy()
    g0 = curve.geometry(u)
    bad = ~(np.isfinite(np.asarray(g0.curvature_1_mm, dtype=float))
            & np.isfinite(np.asarray(g0.tangent, dtype=float)[:, :2]).all(axis=1)
            & np.isfinite(np.asarray(g0.normal, dtype=float)[:, :2]).all(axis=1))
    if bad.any():
        s_bad = s[bad]
        s_in = np.where(s_bad < 0.5 * length, s_bad + FRAME_NUDGE_MM, s_bad - FRAME_NUDGE_MM)
        u_in[bad] = curve.arc_length.u_of_s(np.clip(s_in, 0.0, length))

    def frame(uu: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        g = curve.geometry(uu)
        kap = np.nan_to_num(np.asarray(g.curvature_1_mm, dtype=float), nan=0.0,
                            posinf=0.0, neginf=0.0)
        tan = np.nan_to_num(np.asarray(g.tangent, dtype=float)[:, :2])
        return tan, kap[:, None] * np.nan_to_num(np.asarray(g.normal, dtype=float)[:, :2])

    du = 1e-9 * max(1.0, float(np.max(np.abs(u)))) if u.size else 0.0
    t_l, kn_l = frame(np.where(bad, u_in, u - du))
    t_r, kn_r = frame(np.where(bad, u_in, u + du))
    return pt, t_l, kn_l, t_r, kn_r


def _hermite(p0: np.ndarray, p1: np.ndarray, t0: np.ndarray, t1: np.ndarray,
             k0: np.ndarray, k1: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Quintic Hermite coefficients in ``tau = (s - s0) / h`` of pieces ``(..., 2)`` with
    position ``p``, unit tangent ``t`` and ``kappa n`` ``k`` given at both ends; shape
    ``(..., DEGREE + 1, 2)``, ``c[..., 0, :] = p0``."""
    hh = h[..., None]
    v0, v1 = hh * t0, hh * t1
    a0, a1 = hh**2 * k0, hh**2 * k1
    dp = p1 - p0
    c = np.empty(p0.shape[:-1] + (DEGREE + 1, 2))
    c[..., 0, :], c[..., 1, :], c[..., 2, :] = p0, v0, a0 / 2.0
    c[..., 3, :] = 10 * dp - 6 * v0 - 4 * v1 - (3 * a0 - a1) / 2.0
    c[..., 4, :] = -15 * dp + 8 * v0 + 7 * v1 + (3 * a0 - 2 * a1) / 2.0
    c[..., 5, :] = 6 * dp - 3 * v0 - 3 * v1 - (a0 - a1) / 2.0
    return c


#: Interior points (in ``tau``) where a candidate piece's third derivative is compared
#: with the curve's.
_PROBE_TAU = np.array([0.1, 0.3, 0.5, 0.7, 0.9])


def piece_jerk_error(curve: Any, s0: np.ndarray, s1: np.ndarray) -> np.ndarray:
    """Largest error of the quintic Hermite piece over ``[s0, s1]`` in the curve's third
    arc-length derivative (``(kappa n)'``, 1/mm^2, both axes), at ``_PROBE_TAU``.

    The axis jerk the stage rows bound is ``q''' v^3 + 3 q'' v a + q' j`` (``q`` the axis
    position in arc length): a piece's error in ``q'''`` is its error in the planned jerk
    per ``v^3``. The curve's ``(kappa n)'`` is the central difference of its ``kappa n``
    over ``1e-3`` of the piece.
    """
    s0 = np.asarray(s0, dtype=float)
    s1 = np.asarray(s1, dtype=float)
    h = np.maximum(s1 - s0, 1e-9)
    p, _, _, t_r, kn_r = _frames(curve, s0)
    q, t_l, kn_l, _, _ = _frames(curve, s1)
    c = _hermite(np.zeros_like(p), q - p, t_r, t_l, kn_r, kn_l, h)
    tau = _PROBE_TAU[None, :]
    # third derivative of the quintic in tau, then per mm^3
    d3 = (6 * c[:, None, 3] + 24 * c[:, None, 4] * tau[..., None]
          + 60 * c[:, None, 5] * tau[..., None] ** 2) / (h**3)[:, None, None]
    s = s0[:, None] + h[:, None] * tau
    ds = 1e-3 * h[:, None] * np.ones_like(tau)
    _, _, _, _, kn_p = _frames(curve, (s + ds).ravel())
    _, _, kn_m, _, _ = _frames(curve, (s - ds).ravel())
    true = ((kn_p - kn_m) / (2 * ds.ravel()[:, None])).reshape(d3.shape)
    err: np.ndarray = np.abs(d3 - true).max(axis=(1, 2))
    return err


def _breakpoints(curve: Any, a: np.ndarray, b: np.ndarray, Q: int,
                 knots_mm: np.ndarray | None) -> np.ndarray:
    """Breakpoints ``(K, Q + 1)`` of the stages' pieces over ``[a_k, b_k]``, by bisection.

    Each stage starts from one piece and splits, ``Q - 1`` times, the piece whose third
    derivative is furthest from the curve's (:func:`piece_jerk_error`): at the curve's
    knot nearest to the piece's middle when the piece holds one (there the curve's third
    derivative jumps, a real jerk jump of the sampled setpoints the pieces must carry),
    else at its middle. A region of a straight line or an arc ends with uniform pieces;
    one with a curvature ramp or knots gets short pieces there.
    """
    K = a.size
    knots = np.empty(0) if knots_mm is None else np.asarray(knots_mm, dtype=float)
    bps = [[float(a[k]), float(b[k])] for k in range(K)]
    errs = [[np.inf] for _ in range(K)]
    for _ in range(Q - 1):
        # error of every piece not yet measured, all stages in one batch
        todo = [(k, j) for k in range(K) for j in range(len(errs[k])) if errs[k][j] == np.inf]
        if todo:
            e = piece_jerk_error(curve, np.array([bps[k][j] for k, j in todo]),
                                 np.array([bps[k][j + 1] for k, j in todo]))
            for (k, j), ej in zip(todo, e, strict=True):
                errs[k][j] = float(ej) if np.isfinite(ej) else 1e300
        for k in range(K):
            # the largest error, the longest piece among equal errors
            lens = np.diff(bps[k])
            j = int(np.argmax(np.asarray(errs[k]) + 1e-12 * lens))
            lo, hi = bps[k][j], bps[k][j + 1]
            mid = 0.5 * (lo + hi)
            inner = knots[(knots > lo + 0.02 * (hi - lo)) & (knots < hi - 0.02 * (hi - lo))]
            cut = float(inner[np.argmin(np.abs(inner - mid))]) if inner.size else mid
            bps[k].insert(j + 1, cut)
            errs[k][j:j + 1] = [np.inf, np.inf]
    return np.array(bps)


def stage_geometry(curve: Any, a_mm: np.ndarray, b_mm: np.ndarray, Q: int,
                   s_origin_mm: float, knots_mm: np.ndarray | None = None,
                   breakpoints: np.ndarray | None = None) -> np.ndarray:
    """Per-stage geometry parameters: ``Q`` quintic Hermite pieces over ``[a_k, b_k]``.

    Position, unit tangent and ``kappa n`` are exact at the breakpoints (C2 across
    pieces; :mod:`optimizer.planning.nlp_geometry`); the breakpoints are placed where the
    pieces' third derivative is furthest from the curve's, on its knots where it has them
    (:func:`_breakpoints`), unless ``breakpoints`` ``(K, Q + 1)`` are given (from
    ``a_k`` to ``b_k``). Returns shape ``(K, 2 Q (DEGREE + 1) + 2 Q)``: x coefficients,
    y coefficients (piece-major, relative to the curve at ``a_k``), piece starts
    (relative to ``s_origin_mm``) and piece lengths, mm.
    """
    length = float(curve.length)
    a = np.clip(np.asarray(a_mm, dtype=float), 0.0, length)
    b = np.clip(np.asarray(b_mm, dtype=float), 0.0, length)
    b = np.maximum(b, a + 1e-6)
    K = a.size
    sb = (_breakpoints(curve, a, b, Q, knots_mm) if breakpoints is None
          else np.asarray(breakpoints, dtype=float))
    h = np.diff(sb, axis=1)  # (K, Q)
    pt, t_l, kn_l, t_r, kn_r = (x.reshape(K, Q + 1, 2) for x in _frames(curve, sb.ravel()))
    p = pt - pt[:, :1]
    c = _hermite(p[:, :-1], p[:, 1:], t_r[:, :-1], t_l[:, 1:], kn_r[:, :-1], kn_l[:, 1:], h)
    n = Q * (DEGREE + 1)
    out = np.empty((K, 2 * n + 2 * Q))
    out[:, :n] = c[..., 0].reshape(K, n)
    out[:, n:2 * n] = c[..., 1].reshape(K, n)
    out[:, 2 * n:2 * n + Q] = sb[:, :-1] - s_origin_mm
    out[:, 2 * n + Q:] = h
    return out


_CACHE: dict[_Key, WindowSolver] = {}
_LOCK = threading.Lock()


def _model_key(model: Any) -> str:
    h = hashlib.sha1()
    for reg in (model.x, model.y):
        for name, value in sorted(reg.module_.state_dict().items()):
            h.update(name.encode())
            h.update(value.detach().double().numpy().tobytes())
        h.update(repr((tuple(reg.input_delays), tuple(reg.feedback_delays), reg.u_mean_,
                       reg.u_std_, reg.y_mean_, reg.y_std_)).encode())
    return h.hexdigest()[:16]


def _key(options: OcpOptions, model_key: str) -> _Key:
    """The cache key of ``options`` for the model hashed to ``model_key``: every field the
    built solver depends on."""
    lbfgs = options.lbfgs_history if options.hessian == "limited-memory" else 0
    return _Key(options.horizon_stages, options.stage_samples,
                options.geometry_pieces_per_stage, options.solver, options.jit, model_key,
                options.max_iter, options.tol, options.hessian, lbfgs, options.no_reversal)


def window_solver(model: Any, options: OcpOptions) -> tuple[WindowSolver, float]:
    """The cached :class:`WindowSolver` of ``model`` and ``options`` and the CPU time built.

    Built once per model (hash of both networks) and horizon; every window and
    path reuses it with its data as parameters.
    """
    from models.casadi_export import narx_step_function, state_size

    mkey = getattr(model, "_ocp_key", None)
    if mkey is None:
        mkey = _model_key(model)
        try:
            model._ocp_key = mkey
        except AttributeError:  # pragma: no cover - frozen model objects
            pass
    key = _key(options, mkey)
    with _LOCK:
        hit = _CACHE.get(key)
        if hit is not None:
            return hit, 0.0
        t0 = time.process_time() + _children_cpu()
        regs = (model.x, model.y)
        steps = tuple(narx_step_function(r, name=f"narx_{a}") for a, r in zip("xy", regs,
                                                                             strict=True))
        ws = WindowSolver(key, steps, (state_size(regs[0]), state_size(regs[1])),  # type: ignore[arg-type]
                          (regs[0].max_input_delay, regs[1].max_input_delay))
        _CACHE[key] = ws
        return ws, time.process_time() + _children_cpu() - t0


def _children_cpu() -> float:
    """CPU time of this process's finished child processes (the C compiler of ``jit``), s."""
    t = os.times()
    return t.children_user + t.children_system


# -- the receding horizon ------------------------------------------------------------


class _Feed:
    """The warm start's feed as a function of arc length, and its remaining time."""

    def __init__(self, profile: TimedProfile) -> None:
        s = np.maximum.accumulate(np.asarray(profile.s_mm, dtype=float))
        keep = np.r_[True, np.diff(s) > 1e-12]
        self.s = s[keep]
        self.t = profile.t_s[keep]
        f = np.r_[0.0, np.diff(profile.s_mm) / profile.sample_period_s]
        # the feed at s: the larger of the two samples around it (the table is a bound)
        f = np.maximum(f, np.r_[f[1:], 0.0])
        self.f = f[keep]
        acc = np.r_[0.0, np.diff(f)] / profile.sample_period_s
        self.a = acc[keep]
        self.duration_s = profile.duration_s
        # the warm start in time: progress, feed (central differences)
        self.t_all = np.asarray(profile.t_s, dtype=float)
        self.s_all = np.asarray(profile.s_mm, dtype=float)
        self.v_all = np.gradient(self.s_all, profile.sample_period_s)

    def terminal(self, s_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The terminal table at ``s_mm`` (increasing): the warm start's feed and
        ``min(0, its acceleration)``, each the smallest over the cell around the point."""
        s_c = np.r_[s_mm[0], 0.5 * (s_mm[1:] + s_mm[:-1]), s_mm[-1]]
        lo = np.searchsorted(self.s, s_c[:-1], side="left")
        hi = np.searchsorted(self.s, s_c[1:], side="right")
        f_at = np.interp(s_mm, self.s, self.f)
        a_at = np.interp(s_mm, self.s, self.a)
        v = f_at.copy()
        a = np.minimum(a_at, 0.0)
        for i in range(s_mm.size):
            if hi[i] > lo[i]:
                v[i] = min(v[i], float(self.f[lo[i]:hi[i]].min()))
                a[i] = min(a[i], float(self.a[lo[i]:hi[i]].min()))
        return v, a

    def feed(self, s_mm: np.ndarray) -> np.ndarray:
        return np.interp(s_mm, self.s, self.f)

    def time_left(self, s_mm: float) -> float:
        return float(self.duration_s - np.interp(s_mm, self.s, self.t))


def _terminal(feed: _Feed, s_lo: float, span: float, n: int, L: float
              ) -> tuple[np.ndarray, np.ndarray]:
    """The terminal table (:meth:`_Feed.terminal`) at ``n`` points over ``[s_lo, s_lo +
    span]``, with feed and acceleration 0 at the path end ``L`` (the warm start is at rest
    there; its sampled feed table is not: the last sample's step)."""
    grid = s_lo + np.linspace(0.0, span, n)
    v, a = feed.terminal(grid)
    end = grid >= L - END_ARRIVED_MM
    v[end] = 0.0
    a[end] = 0.0
    return v, a


def _true_ratios(curve: Any, s_mm: np.ndarray, T: float, inv_lim: np.ndarray) -> np.ndarray:
    """Per-sample ``|value| * inv_lim`` of the backward-difference setpoints of a run,
    columns ``vx vy ax ay jx jy``, for samples ``3..`` of ``s_mm`` (its first three
    are history)."""
    s = np.clip(s_mm, 0.0, float(curve.length))
    pos = np.asarray(curve(curve.arc_length.u_of_s(s)), dtype=float)[:, :2]
    v = np.diff(pos, axis=0) / T
    a = np.diff(v, axis=0) / T
    j = np.diff(a, axis=0) / T
    out = np.column_stack([v[2:], a[1:], j])
    return np.abs(out) * inv_lim[:6]


class _Narx:
    """Both axes' NARX run numerically from a state (the true curve's demands)."""

    def __init__(self, model: Any) -> None:
        from models.casadi_export import narx_step_function

        self.steps = [narx_step_function(r) for r in (model.x, model.y)]
        self._rolls: dict[int, list[Any]] = {}

    def run(self, states: list[np.ndarray], u: np.ndarray) -> tuple[list[np.ndarray],
                                                                    np.ndarray]:
        n = u.shape[0]
        rolls = self._rolls.get(n)
        if rolls is None:
            rolls = [s.mapaccum("roll", n, [1], [1]) for s in self.steps]
            self._rolls[n] = rolls
        out, errs = [], np.zeros((n, 2))
        for a in range(2):
            y, xs = rolls[a](u[:, a].reshape(1, -1), states[a])
            errs[:, a] = np.asarray(y).ravel()
            out.append(np.asarray(xs)[:, -1].copy())
        return out, errs


def _contour(curve: Any, s_mm: np.ndarray, e: np.ndarray) -> np.ndarray:
    from optimizer.planning.contour import estimate_along

    u = curve.arc_length.u_of_s(np.clip(s_mm, 0.0, float(curve.length)))
    out: np.ndarray = estimate_along(curve, u, e)
    return out


_OK = {"Solve_Succeeded", "Solved_To_Acceptable_Level"}


def _solved(ws: WindowSolver, stats: dict[str, Any]) -> bool:
    if ws.key.solver == "ipopt":
        return str(stats.get("return_status")) in _OK
    return bool(stats.get("success"))


@dataclass(frozen=True)
class _Mark:
    """The committed motion of a run before one commit (what :func:`_follow` goes back to)."""

    n_run: int
    state: np.ndarray
    narx_state: list[np.ndarray]
    prev: tuple[np.ndarray, float, np.ndarray] | None
    lam: tuple[Any, Any] | None
    n_windows: int


@dataclass
class _Run:
    """State of one planning run that the windows share.

    The constants (curve, limits, solver, feed table) are set once; the committed
    motion (``s_run``: global arc length per sample, mm, with ``HISTORY`` samples at
    rest before the start; ``state``: ``(s, s_dot, s_ddot, jerk_prev)`` at the
    committed end; the NARX states) and the counters grow window by window.
    """

    curve: Any
    opt: OcpOptions
    ws: WindowSolver
    model: Any
    build: float
    cpu0: float
    target_mm: float
    T: float
    L: float
    feed: _Feed
    narx: _Narx
    knots: np.ndarray
    lims: np.ndarray
    inv_lim: np.ndarray
    a_ref: float
    j_ref: float
    stage_t: float
    sd_scale: float
    s_run: list[float]
    state: np.ndarray
    narx_state: list[np.ndarray]
    windows: list[WindowStats] = field(default_factory=list)
    iters: int = 0
    max_du: float | None = None  # None until a solve reports its final inf_du
    max_pr: float | None = None
    converged: bool = True
    prev: tuple[np.ndarray, float, np.ndarray] | None = None  # solution, origin, scales
    lam: tuple[Any, Any] | None = None
    shifted: int = 0
    n_shifted: int = 0
    end_fallbacks: int = 0  # last windows solved as ordinary ones
    split: dict[str, float] = field(default_factory=dict)  # solver CPU time by part
    marks: list[_Mark] = field(default_factory=list)  # before each of the last commits
    followed: list[float] = field(default_factory=list)  # s0 of each failed window followed
    guards: list[tuple[float, bool]] = field(default_factory=list)  # (s0, kept) per guard

    def fail(self, status: OcpStatus, message: str,
             last: dict[str, Any] | None = None) -> OcpResult:
        """The run's result when planning stops with ``status`` (``last``: the statistics
        of the failed window's last solve, whose infeasibilities count too)."""
        if last is not None:
            self.record(last)
        return _fail(status, message, self.ws, self.iters, self.cpu0, self.build,
                     self.windows, self.split, (self.max_du, self.max_pr))

    def record(self, st: dict[str, Any]) -> None:
        """Take a solve's final ``inf_du`` and ``inf_pr`` into the run's largest."""
        it = st.get("iterations")
        if not isinstance(it, dict):
            return
        for key, attr in (("inf_du", "max_du"), ("inf_pr", "max_pr")):
            seq = it.get(key)
            if seq is None or not len(seq):
                continue
            old = getattr(self, attr)
            val = float(seq[-1])
            setattr(self, attr, val if old is None else max(old, val))


@dataclass
class _Window:
    """Locals of one receding-horizon window, shared by its solve / check steps.

    ``c``, ``v`` are the node guesses (global ``s`` in mm, ``s_dot`` in mm/s) the trust
    regions are centred on; ``s_lo`` the window's origin and ``scale`` / ``zsc`` the
    scaling of its state; ``tighten`` and ``bound_factor`` scale the limits and the
    contour bound after a check on the true curve fails.
    """

    s0: float
    end_mode: bool
    kin: np.ndarray
    jerks: np.ndarray
    c: np.ndarray
    v: np.ndarray
    s_lo: float
    span: float
    scale: np.ndarray
    zsc: np.ndarray
    z0: np.ndarray
    vterm: np.ndarray
    aterm: np.ndarray
    cpu_w: float
    warm_prev: tuple[np.ndarray, float, np.ndarray] | None
    w0: np.ndarray | None = None
    tighten: np.ndarray = field(default_factory=lambda: np.ones(7))
    bound_factor: float = 1.0
    tries: int = 0
    recentres: int = 0
    narrow: bool = False
    bis: int = 0
    n_end: int | None = None
    w_shift: np.ndarray | None = None
    last_good: tuple[dict[str, Any], dict[str, Any], int, np.ndarray, np.ndarray] | None = None
    # trust regions of the last solve that succeeded, once a re-solve failed: the
    # tightened re-solves keep those (the failed regions would fail again)
    fixed: tuple[int, np.ndarray, np.ndarray] | None = None
    cold: bool = False
    # an ordinary window's accepted solution that arrives at the end (then solved again
    # as the last window), and the stage of its arrival
    promoted: tuple[Any, Any] | None = None
    n_reach: int | None = None
    # the current solve
    widen: int = 0
    trust: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
    sol: dict[str, Any] | None = None
    st: dict[str, Any] = field(default_factory=dict)
    ok: bool = False
    w: np.ndarray | None = None
    s_nodes: np.ndarray | None = None
    # the motion the accepted solution commits
    whole: bool = False
    n_keep: int | None = None
    s_new: np.ndarray | None = None
    state_new: np.ndarray | None = None
    nxt_look: list[np.ndarray] | None = None


def plan_ocp(
    curve: Any,
    limits: MachineLimits,
    model: Any,
    target_mm: float,
    warm_start: TimedProfile,
    *,
    options: OcpOptions | None = None,
    deadline: float | None = None,
) -> OcpResult:
    """Plan ``s(t)`` along ``curve`` rest to rest by the receding-horizon OCP.

    Each window is solved (:func:`_solve_window`: trust regions recentred on the
    solution, a recovery chain when a solve fails, the check on the true curve) and
    its first stages committed (:func:`_commit`) until the last window stops at the end.

    Parameters
    ----------
    curve : optimizer.geometry.nurbs.Nurbs or optimizer.planning.pipeline.CurveSpan
        Planar curve with ``length``, ``geometry`` and ``arc_length.u_of_s``.
    limits : MachineLimits
    model : models.narx.MachineModel
        Both axes' NARX regressors (``model.x``, ``model.y``).
    target_mm : float
        Bound on the predicted contour error (tolerance minus margin), mm, > 0.
    warm_start : TimedProfile
        A feasible profile (the heuristic's): warm start of every window's new
        stages and the terminal feed table.
    options : OcpOptions, optional
    deadline : float, optional
        ``time.perf_counter()`` value after which planning stops (``TIME_LIMIT``).
    """
    opt = options or OcpOptions()
    compilers = _children_cpu()
    cpu0 = time.process_time()
    ws, build = window_solver(model, opt)
    cpu0 -= _children_cpu() - compilers  # a compiler's CPU time counts as the plan's
    T = float(warm_start.sample_period_s)
    if abs(T - ws._T) > 1e-12:
        raise ValueError(f"the OCP is built for a {ws._T} s sample period, got {T}")
    feed = _Feed(warm_start)
    lims = np.array([limits.x.v_max_mm_s, limits.y.v_max_mm_s, limits.x.a_max_mm_s2,
                     limits.y.a_max_mm_s2, limits.x.jerk_max_mm_s3, limits.y.jerk_max_mm_s3,
                     limits.feed_max_mm_s or math.inf])
    pl = _Run(curve=curve, opt=opt, ws=ws, model=model, build=build, cpu0=cpu0,
              target_mm=target_mm, T=T, L=float(curve.length), feed=feed, narx=_Narx(model),
              knots=knot_arc_lengths(curve), lims=lims, inv_lim=1.0 / lims,
              a_ref=float(max(lims[2:4])), j_ref=float(max(lims[4:6])), stage_t=ws.M * T,
              sd_scale=max(float(feed.f.max()), 1.0), s_run=[0.0] * (HISTORY + 1),
              state=np.zeros(4),
              narx_state=[np.zeros(ws.n_state[0]), np.zeros(ws.n_state[1])])
    done = False
    while not done:
        if deadline is not None and time.perf_counter() > deadline:
            return pl.fail(OcpStatus.TIME_LIMIT, "time limit")
        win = _open_window(pl)
        failed = _solve_window(pl, win)
        if failed is None:
            done = _commit(pl, win)
            continue
        follow = _follow(pl, win) if len(pl.followed) < opt.follows else None
        if follow is None:
            return failed
        done = follow
    L = pl.L
    # progress never runs backwards: the triple integrator between nodes can dip by
    # rounding (1e-9 mm) where the solver leaves s_dot at its bound 0
    s_all = np.clip(np.maximum.accumulate(np.asarray(pl.s_run[HISTORY:])), 0.0, L)
    s_all[-1] = L
    profile = TimedProfile(T, np.r_[s_all, L])
    n_shifted = pl.n_shifted
    notes = [f"{n_shifted} window(s) kept the previous window's plan"] if n_shifted else []
    if pl.followed:
        notes.append(f"{len(pl.followed)} failed window(s) followed the warm start (at s = "
                     + ", ".join(f"{x:.3f}" for x in pl.followed) + " mm)")
    kept = [s0 for s0, ok in pl.guards if ok]
    if kept:
        notes.append(f"{len(kept)} window(s) solved again with the no-reversal row (at s = "
                     + ", ".join(f"{x:.3f}" for x in kept) + " mm)")
    return OcpResult(OcpStatus.OK, profile, ws.key.solver, pl.iters,
                     time.process_time() - cpu0, pl.build, tuple(pl.windows), pl.max_du,
                     pl.max_pr, pl.converged and not pl.followed, "; ".join(notes),
                     {"shifted_windows": n_shifted, "followed_windows": len(pl.followed),
                      "reversal_guards": len(pl.guards), "reversal_guards_kept": len(kept),
                      "solver_cpu_s": pl.split})


def _open_window(pl: _Run) -> _Window:
    """The next window from the committed state: node guesses, origin, scales, terminal set.

    The node guesses (global ``s``, feed) are the last solution shifted by ``C`` stages,
    then the warm start's motion tracked from where it ends. The window's origin
    ``s_lo`` sits a few samples behind the committed ``s`` and its span reaches past
    the last guess; the last window (``END_FRACTION`` of a horizon from the end) holds
    its stop by bounds, with no terminal deceleration, and its guess is one motion from
    the committed state that tracks those node guesses and arrives at rest at ``L``
    (:func:`_stop`; its arrival node is the bisection's first try).
    """
    ws, state, feed, prev = pl.ws, pl.state, pl.feed, pl.prev
    N, C, T, L = ws.N, pl.opt.commit_stages, pl.T, pl.L
    s0 = float(state[0])
    end_mode = feed.time_left(s0) <= END_FRACTION * N * pl.stage_t
    k0 = 0 if prev is None else N - C
    if prev is None:
        start = state
    else:
        zp = prev[0][prev[0].size - ws.nz:] * prev[2]
        start = np.r_[prev[1] + zp[0], zp[1:4]]
    n_reach = None
    if end_mode:
        # the stop: one motion from the committed state that tracks the node guesses
        # (the previous plan, then the warm start) with the arrival at rest at L a hard
        # end condition: dynamically consistent to the end, nothing clipped
        c, v = _node_guess(ws, prev, state, feed, C, pl.stage_t, L)
        v = np.where(c >= L - END_ARRIVED_MM, 0.0, v)
        stop = _stop(state, c[1:], v[1:], pl.stage_t, ws.M, pl.j_ref, pl.a_ref,
                     pl.sd_scale, L)
        if stop is None:  # no stop fits the horizon: the warm start followed (the
            # bisection finds no stop either, and the window is solved as an ordinary one)
            kin, jerks = _track(state, feed, N, pl.stage_t, pl.j_ref, L, consistent=True)
        else:
            kin, jerks, n_reach = stop
        c, v = kin[:, 0].copy(), kin[:, 1].copy()
        prev = None
    else:
        kin, jerks = _track(start, feed, N - k0, pl.stage_t, pl.j_ref, L)
        c, v = _node_guess(ws, prev, state, feed, C, pl.stage_t, L)
        c[k0:] = kin[:, 0]
        v[k0:] = kin[:, 1]
        c = np.minimum(np.maximum.accumulate(c), L)
    s_lo = max(0.0, s0 - 4.0 * T * max(state[1], 1.0) - 1e-6)
    span = max(float(min(L, c[-1] + 1.0 + 0.2 * (c[-1] - s0))) - s_lo, 1e-6)
    scale = np.array([max(span, 1e-3), pl.sd_scale, pl.a_ref, pl.j_ref])
    zsc = np.r_[scale, ws._narx_scale(0), ws._narx_scale(1)]
    z0 = np.r_[s0 - s_lo, state[1:4], pl.narx_state[0], pl.narx_state[1]] / zsc
    vterm, aterm = _terminal(feed, s_lo, span, ws.N_TERM, L)
    if end_mode:
        aterm = np.zeros_like(aterm)  # the stop is held by bounds
    return _Window(s0=s0, end_mode=end_mode, kin=kin, jerks=jerks, c=c, v=v, s_lo=s_lo,
                   span=span, scale=scale, zsc=zsc, z0=z0, vterm=vterm, aterm=aterm,
                   cpu_w=time.process_time(), warm_prev=prev, n_reach=n_reach)


def _solve_window(pl: _Run, win: _Window) -> OcpResult | None:
    """Solve one window (:func:`_solve_checked`); an accepted ordinary window that ends
    where the last window starts (the warm start has ``END_FRACTION`` of a horizon left
    there) in a state that must run back is solved again with the no-reversal row
    (:func:`_guard`): the last window has to stop from what the windows before it
    commit, and a plan whose tail at the end cannot stop is a poor one to commit from.
    Earlier on the path such an end is left to the next window (at a slow point of the
    warm start the terminal set itself asks for it, and the next window's set lies
    beyond). Returns the run's failure, or None once ``win`` holds the motion to
    commit."""
    failed = _solve_checked(pl, win)
    if (failed is None and pl.opt.guard_reversal and not pl.ws.key.no_reversal
            and not win.end_mode and win.recentres < 99 and win.s_nodes is not None
            and pl.feed.time_left(float(win.s_nodes[-1])) <= END_FRACTION * pl.ws.N
            * pl.stage_t and _reverses(pl.ws, win)):
        _guard(pl, win)
    return failed


def _reverses(ws: WindowSolver, win: _Window) -> bool:
    """Whether the solution's end state breaks the no-reversal row
    ``sd_N >= min(sdd_N, 0)^2 / (2 J)`` by more than ``REVERSAL_TOL`` (scaled)."""
    assert win.w is not None
    z = win.w[ws.z_slice(ws.N)]
    sd, sdd = float(z[1] * win.scale[1]), float(z[2] * win.scale[2])
    row = (sd - min(sdd, 0.0) ** 2 / (2.0 * float(win.scale[3]))) / float(win.scale[1])
    return row < -REVERSAL_TOL


def _node_feeds(ws: WindowSolver, w: np.ndarray, feed_scale: float) -> np.ndarray:
    """The feed ``s_dot`` at the nodes ``0..N`` of the window solution ``w``, mm/s."""
    return np.array([w[ws.z_slice(k).start + 1] for k in range(ws.N + 1)]) * feed_scale


def _lam_for(ws: WindowSolver, lam: tuple[Any, Any] | None) -> tuple[Any, Any] | None:
    """Multipliers of the other solver's window NLP in ``ws``'s row layout (the two
    differ by the no-reversal row, third from the end: dropped, or inserted at 0)."""
    if lam is None:
        return None
    lam_g = np.asarray(lam[1], dtype=float).ravel()
    n = ws.lbg.size
    if lam_g.size == n + 1:
        lam_g = np.delete(lam_g, lam_g.size - 3)
    elif lam_g.size == n - 1:
        lam_g = np.insert(lam_g, lam_g.size - 2, 0.0)
    return lam[0], lam_g


def _guard(pl: _Run, win: _Window) -> None:
    """Solve the accepted ``win`` again with the no-reversal row, from its solution.

    The re-solve runs the same chain (trust regions, recentres, check) on the
    no-reversal solver, without the cold restart and the previous plan's commit; its
    solution replaces ``win``'s when it passes, else ``win`` and the run stay as they
    were. The run goes on with its own solver either way.
    """
    main = pl.ws
    saved = (pl.lam, pl.shifted, pl.n_shifted, pl.end_fallbacks, pl.max_du, pl.max_pr)
    guard_ws, build = window_solver(pl.model, dataclasses.replace(pl.opt, no_reversal=True))
    pl.build += build
    assert win.w is not None and win.s_nodes is not None
    v = _node_feeds(main, win.w, win.scale[1])
    trial = dataclasses.replace(
        win, w0=win.w, c=win.s_nodes, v=v, tries=0, recentres=0, narrow=False, fixed=None,
        last_good=None, cold=True, promoted=None, n_reach=None, sol=None, st={}, ok=False,
        tighten=win.tighten.copy())
    pl.ws, pl.lam = guard_ws, _lam_for(guard_ws, pl.lam)
    try:
        failed = _solve_checked(pl, trial)
    finally:
        pl.ws = main
    kept = failed is None and trial.recentres < 99
    if logger.isEnabledFor(logging.DEBUG):
        z = win.w[main.z_slice(main.N)][:4] * win.zsc[:4]
        logger.debug("window at %.3f mm: ends at s %.3f of %.3f mm, feed %.1f mm/s, "
                     "acceleration %.0f mm/s^2, running back; solved again with the "
                     "no-reversal row: %s", win.s0, z[0] + win.s_lo, pl.L, z[1], z[2],
                     "kept" if kept else "first solution stands")
    if kept:
        pl.lam = _lam_for(main, pl.lam)
        for f in dataclasses.fields(_Window):
            setattr(win, f.name, getattr(trial, f.name))
    else:
        pl.lam, pl.shifted, pl.n_shifted, pl.end_fallbacks, pl.max_du, pl.max_pr = saved
    pl.guards.append((win.s0, kept))


def _solve_checked(pl: _Run, win: _Window) -> OcpResult | None:
    """Solve one window until its solution passes the check on the true curve.

    One pass: solve in the trust regions (:func:`_solve_once`); on failure the recovery
    chain (:func:`_recover`); recentre the regions on the solution while they bind,
    then once narrow around it (:func:`_recentre`); check the committed motion with
    the true curve and the NARX model (:func:`_check`), tightening the limits and the
    contour bound when it fails. Returns the run's failure, or None once ``win``
    holds the motion to commit.
    """
    ws = pl.ws
    while True:
        _solve_once(pl, win)
        if _recover(pl, win):
            continue
        if not win.ok:
            status = str(win.st.get("return_status", win.st.get("success")))
            return pl.fail(OcpStatus.FAILED,
                           f"window at s = {win.s0:.3f} mm: {ws.key.solver} {status}", win.st)
        if _recentre(pl, win):
            continue
        worst, eps, r, s_hist = _check(pl, win)
        over_lim = worst.max() > 1.0 + 1e-9
        over_eps = eps.size > 0 and eps.max() > pl.target_mm * (1 + 1e-9)
        if not (over_lim or over_eps):
            if _promote(pl, win):
                continue
            return None
        if logger.isEnabledFor(logging.DEBUG):
            kk, cc = np.unravel_index(int(np.argmax(r)), r.shape)
            logger.debug("window at %.3f mm: sample %d (s %.4f mm) column %d ratio %.5f; "
                         "contour %.4g", win.s0, kk, float(s_hist[kk + HISTORY]), cc,
                         float(r.max()), float(eps.max()))
        if win.tries >= pl.opt.retries:
            return pl.fail(OcpStatus.FAILED,
                           f"window at s = {win.s0:.3f} mm breaks a bound between nodes "
                           f"after {win.tries} tightenings (limit ratio {worst.max():.4f}, "
                           f"contour {eps.max():.4g} mm)", win.st)
        win.tries += 1
        win.tighten = win.tighten.copy()
        win.tighten[:6] *= np.maximum(worst * (1 + 2e-3), 1.0)
        if over_eps:
            win.bound_factor *= min((pl.target_mm / eps.max()) ** 2 * 0.995, 0.995)
        win.w0 = win.w


def _solve_once(pl: _Run, win: _Window) -> None:
    """Solve the window once in its trust regions; sets ``win.sol``, ``win.st``, ``win.ok``.

    The regions are centred on ``win.c``, ``win.v`` (``NARROW`` once narrow, else as
    wide as the recentres so far); the last window's reach the end. The node ``s`` is
    bounded by its region, ``s_dot >= 0``, the jerk inputs by ``[-2, 2]`` (scaled), the
    slacks by 0 and the terminal acceleration by 0. The last window is solved by
    :func:`_end_bisection` on its stopping stage, an ordinary one by one solve that
    counts as solved when the solver succeeds or its point is feasible.
    """
    ws, opt, L, N = pl.ws, pl.opt, pl.L, pl.ws.N
    win.widen = NARROW if win.narrow else win.recentres
    if win.fixed is not None:
        win.widen, win.c, win.v = win.fixed
    trust = _trust(win.c, win.v, win.s0, pl.T, L, win.widen)
    if win.end_mode and win.promoted is None:
        # the last window may stop anywhere up to the end: the regions reach it
        # (not when it starts from an ordinary window's arrival: regions around
        # that solution keep the geometry pieces short)
        trust = (trust[0], np.where(np.arange(N + 1) > 0, L, trust[1]), trust[2])
    win.trust = trust
    glob = np.r_[win.tighten / (pl.lims * (1.0 - opt.limit_margin)),
                 pl.target_mm * (1.0 - opt.contour_margin) * win.bound_factor]
    scale = win.scale

    def params(n_rest: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Geometry and parameters; with ``n_rest``, node ``n_rest`` on is at rest at
        ``L``: the regions of the stages into and after it end there (a stop before
        the guess arrives is planned on pieces that reach ``L``, those after it on
        pieces around ``L``; every other region stays short)."""
        lo, hi = trust[0], trust[1]
        if n_rest is not None:
            lo, hi = lo.copy(), hi.copy()
            hi[n_rest:] = L
            lo[n_rest:] = L
        g = stage_geometry(pl.curve, lo[:-1] - trust[2][:-1], hi[1:], ws.Q, win.s_lo,
                           pl.knots)
        return g, ws.pack({"geo": g, "lim": glob[:7], "bound": glob[7],
                           "vterm": win.vterm, "aterm": win.aterm, "span": win.span,
                           "scale": scale})

    geo, p = params()
    lbx = np.full(ws.n_w, -np.inf)
    ubx = np.full(ws.n_w, np.inf)
    lbx[ws.z_slice(0)] = ubx[ws.z_slice(0)] = win.z0
    for k in range(1, N + 1):
        i = ws.z_slice(k).start
        lbx[i] = (max(trust[0][k], win.s0) - win.s_lo) / scale[0]
        ubx[i] = (min(trust[1][k], L) - win.s_lo) / scale[0]
        lbx[i + 1] = 0.0
    for k in range(N):
        lbx[ws.u_index(k)], ubx[ws.u_index(k)] = -2.0, 2.0
        lbx[ws.slack_index(k)] = 0.0
    ubx[ws.z_slice(N).start + 2] = 0.0  # the terminal set: not accelerating
    if win.w0 is None:
        win.w0 = _warm(ws, win.warm_prev, win.z0, win.zsc, win.kin, win.jerks, win.s_lo,
                       opt.commit_stages, geo, glob)
    win.w0 = np.clip(win.w0, lbx, ubx)
    if win.w_shift is None:
        win.w_shift = win.w0.copy()
    if win.end_mode:
        sol, n_end, it, st, b = _end_bisection(ws, win.w0, lambda n: params(n)[1], lbx,
                                               ubx, win.s_lo, L, scale[0], pl.feed,
                                               win.s0, pl.stage_t, pl.lam, pl.split,
                                               win.n_reach)
        if sol is not None:
            # a failed re-solve keeps the stop of the last one that succeeded (the
            # recovery falls back on that solution)
            win.n_end = n_end
        win.bis += b
        pl.iters += it
        ok = sol is not None
    else:
        lam = pl.lam
        kw = {} if lam is None else {"lam_x0": lam[0], "lam_g0": lam[1]}
        sol, st = _call(ws, pl.split, x0=win.w0, p=p, lbx=lbx, ubx=ubx, lbg=ws.lbg,
                        ubg=ws.ubg, **kw)
        pl.iters += int(st.get("iter_count", 0))
        ok = _solved(ws, st) or _feasible(ws, sol, lbx, ubx)
    win.sol, win.st, win.ok = sol, st, ok
    logger.debug("window at %.3f mm: end %s, ok %s, %s, %d it, recentres %d, "
                 "narrow %s, cold %s", win.s0, win.end_mode, ok, st.get("return_status"),
                 int(st.get("iter_count", 0)), win.recentres, win.narrow, win.cold)


def _recover(pl: _Run, win: _Window) -> bool:
    """The recovery chain after a solve; True when the window is to be solved again.

    In order: a failed re-solve falls back on the last solve that succeeded (its
    regions then fixed); a failed stop from an ordinary window's arrival falls back on
    that window; a failed last window is solved as an ordinary one (at most
    ``MAX_END_FALLBACKS`` per run); once per window a cold start from the committed
    state; else the previous window's plan is committed for ``C`` more stages.
    ``win.ok`` stays False when nothing recovers.
    """
    ws, opt, N, C = pl.ws, pl.opt, pl.ws.N, pl.opt.commit_stages
    if not win.ok and win.last_good is not None:
        # a re-solve (wider or narrower regions, tighter bounds) that fails: the
        # last solution that succeeded stands, checked like any other
        win.sol, win.st = win.last_good[0], win.last_good[1]
        win.fixed = win.last_good[2:]
        win.last_good = None
        win.narrow = True
        win.recentres = max(win.recentres, opt.recentres)
        win.ok = True
    elif win.ok:
        assert win.sol is not None
        win.last_good = (win.sol, win.st, win.widen, win.c.copy(), win.v.copy())
    if not win.ok and win.end_mode and win.promoted is not None \
            and win.promoted[0] is not None:
        # the stop from the ordinary window's arrival fails: that window stands
        win.sol, win.st = win.promoted
        win.promoted = (None, win.st)
        win.end_mode = False
        win.narrow = True
        win.ok = True
    if not win.ok and win.end_mode and pl.end_fallbacks < MAX_END_FALLBACKS:
        # no stop at the end fits the horizon from here (or the solver does not
        # find one): an ordinary window, whose terminal set (no faster than the
        # warm start at s_N, decelerating at least as hard) keeps its braking
        # tail followable; the stop is planned again from its committed state
        win.end_mode = False
        pl.end_fallbacks += 1
        win.vterm, win.aterm = _terminal(pl.feed, win.s_lo, win.span, ws.N_TERM, pl.L)
        win.recentres, win.narrow, win.fixed, win.last_good, win.w0 = 0, False, None, None, None
        win.tighten = np.ones(7)
        win.bound_factor = 1.0
        return True
    if not win.ok and not win.cold and pl.prev is not None and win.recentres < 99:
        # once per window: a fresh start that follows the warm start from the
        # committed state (no shifted plan, no multipliers)
        win.cold = True
        win.kin, win.jerks = _track(pl.state, pl.feed, N, pl.stage_t, pl.j_ref, pl.L,
                                    consistent=True)
        win.c, win.v = win.kin[:, 0].copy(), win.kin[:, 1].copy()
        win.recentres, win.narrow, win.fixed = 0, False, None
        pl.lam, win.warm_prev, win.w0 = None, None, None
        win.tighten = np.ones(7)
        win.bound_factor = 1.0
        return True
    if not win.ok and pl.prev is not None and win.recentres < 99 \
            and pl.shifted < (N - C) // C:
        # the previous window's plan goes on for C more stages: commit those (in
        # the last window too: the stop is planned again from there)
        pl.shifted += 1
        pl.n_shifted += 1
        win.sol = {"x": win.w_shift, "lam_x": None, "lam_g": None}
        win.recentres = 99
        win.end_mode = False
        win.ok = True
    return False


def _recentre(pl: _Run, win: _Window) -> bool:
    """Take the solution; True when the regions are recentred on it to solve again.

    Wide regions while a trust region binds (up to ``opt.recentres`` times), then once
    narrow ones around the solution (accurate pieces: the sampled jerk is the pieces'
    third derivative); the last window is not narrowed when no region binds.
    """
    ws, N = pl.ws, pl.ws.N
    sol = win.sol
    assert sol is not None and win.trust is not None
    w = np.asarray(sol["x"]).ravel()
    win.w = w
    pl.lam = None if sol["lam_x"] is None else (sol["lam_x"], sol["lam_g"])
    scale = win.scale
    s_nodes = np.array([w[ws.z_slice(k).start] for k in range(N + 1)]) * scale[0] + win.s_lo
    win.s_nodes = s_nodes
    active = _trust_active(s_nodes, win.trust, win.s0, pl.L)
    if win.recentres < 99 and not win.narrow and (active and win.recentres < pl.opt.recentres
                                                  or not win.end_mode):
        if active and win.recentres < pl.opt.recentres:
            win.recentres += 1
        else:
            win.narrow = True
        win.c = s_nodes
        win.v = _node_feeds(ws, w, scale[1])
        win.w0 = w
        return True
    return False


def _check(pl: _Run, win: _Window) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The motion to commit and its check on the true curve.

    Sets the committed stages (``n_keep``: ``C``, the last window's stop, or an ordinary
    window that arrives at rest at the end after its re-solve as the last window failed:
    up to its arrival node), their samples and end state, and the NARX states after
    them. The checked samples are the committed ones and (not at the end) one more
    stage: the next window cannot change its first stage's error.

    Returns
    -------
    worst : ndarray, shape (6,)
        Largest ratio of each axis' velocity, acceleration and jerk to its limit.
    eps : ndarray
        |contour error| predicted by the NARX model at the checked samples, mm.
    r : ndarray, shape (n, 6)
        The ratios per sample.
    s_hist : ndarray
        ``HISTORY`` committed samples, then the checked ones (global s, mm).
    """
    ws, L, T, N = pl.ws, pl.L, pl.T, pl.ws.N
    w, s_nodes = win.w, win.s_nodes
    assert w is not None and s_nodes is not None
    at_end = np.flatnonzero(s_nodes[1:] >= L - END_ARRIVED_MM) + 1
    whole = (win.promoted is not None and win.promoted[0] is None and not win.end_mode
             and at_end.size > 0)
    if whole and at_end[0] == N:
        # arriving at the horizon's last node: at rest only if standing still
        # after it keeps every limit
        s_stop, _ = _samples(ws, w, N, win.s_lo, win.zsc, T)
        s_stop[-1] = L
        stop = np.r_[np.asarray(pl.s_run[-HISTORY:]), s_stop, np.full(HISTORY, L)]
        whole = bool(_true_ratios(pl.curve, stop, T, pl.inv_lim).max() <= 1.0)
    win.whole = whole
    n_keep = win.n_end if win.end_mode else (int(at_end[0]) if whole else
                                             pl.opt.commit_stages)
    assert n_keep is not None
    win.n_keep = n_keep
    n_look = n_keep if win.end_mode or whole else n_keep + 1
    s_look, _ = _samples(ws, w, n_look, win.s_lo, win.zsc, T)
    s_new, win.state_new = _samples(ws, w, n_keep, win.s_lo, win.zsc, T)
    if win.end_mode or whole:
        s_new[-1] = L
        s_look = s_new
    win.s_new = s_new
    worst, eps, r, s_hist, win.nxt_look = _assess(pl, s_look)
    return worst, eps, r, s_hist


def _promote(pl: _Run, win: _Window) -> bool:
    """An accepted ordinary window that arrives at rest at the end becomes the last one.

    True when it is to be solved again as the last window, warm-started from this
    solution (its stages from the arrival on are those the bisection holds at rest);
    False when the accepted solution is committed as it is.
    """
    ws = pl.ws
    s_nodes, w = win.s_nodes, win.w
    assert s_nodes is not None and w is not None
    reach = np.flatnonzero(s_nodes >= pl.L - END_REACH_MM)
    if win.end_mode or win.promoted is not None or win.recentres >= 99 or not reach.size:
        return False
    win.promoted = (win.sol, win.st)
    win.n_reach = int(max(reach[0], 1))
    win.end_mode = True
    win.aterm = np.zeros_like(win.aterm)
    win.recentres, win.narrow, win.fixed, win.last_good = 0, False, None, None
    win.c = s_nodes
    win.v = _node_feeds(ws, w, win.scale[1])
    win.w0 = w
    return True


def _commit(pl: _Run, win: _Window) -> bool:
    """Commit the window's checked stages to the run; True after the last window.

    Appends the samples, advances the state and the NARX states (those of the check
    at the end, else run over the committed samples only), records the window's
    statistics and keeps its solution as the next window's warm start.
    """
    st, s_new = win.st, win.s_new
    assert s_new is not None and win.state_new is not None and win.n_keep is not None
    _mark(pl)
    pl.record(st)
    if win.recentres < 99:
        pl.shifted = 0
    pl.converged = pl.converged and _solved(pl.ws, st) and win.recentres < 99
    pl.s_run.extend(s_new.tolist())
    if win.end_mode:
        assert win.nxt_look is not None
        pl.narx_state = win.nxt_look
    else:
        pl.narx_state = pl.narx.run(
            pl.narx_state, _demands(pl.curve, np.r_[pl.s_run[-s_new.size - 1:]], pl.T))[0]
    pl.state = win.state_new
    pl.windows.append(WindowStats(win.s0, win.n_keep, int(st.get("iter_count", 0)),
                                  time.process_time() - win.cpu_w,
                                  str(st.get("return_status", st.get("success"))), win.tries,
                                  win.bis))
    logger.debug("window at %.3f mm: %d it, %d tighten, %d recentre, %.3f s CPU", win.s0,
                 pl.windows[-1].iterations, win.tries, win.recentres, pl.windows[-1].cpu_s)
    assert win.w is not None
    pl.prev = (win.w, win.s_lo, win.zsc)
    return win.end_mode or win.whole


def _snapshot(pl: _Run) -> _Mark:
    """The run's committed motion as it is now."""
    return _Mark(len(pl.s_run), pl.state.copy(), list(pl.narx_state), pl.prev, pl.lam,
                 len(pl.windows))


def _mark(pl: _Run) -> None:
    """Keep the run's committed motion before a commit (the last ``FOLLOW_BACK``)."""
    pl.marks.append(_snapshot(pl))
    del pl.marks[:-FOLLOW_BACK]


def _restore(pl: _Run, mark: _Mark, s_run: list[float], windows: list[WindowStats]) -> None:
    """The run as it was at ``mark``, its samples and window records taken from those of a
    later state (``s_run``, ``windows``): the commits after ``mark`` undone (their solves
    still count in the run's figures)."""
    pl.s_run = s_run[:mark.n_run]
    pl.windows = windows[:mark.n_windows]
    pl.state, pl.narx_state, pl.prev, pl.lam = (mark.state, list(mark.narx_state),
                                                mark.prev, mark.lam)


def _assess(pl: _Run, s_look: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, list[np.ndarray]]:
    """The check of the samples ``s_look`` (global s, mm) after the committed motion:
    the largest ratio to each axis limit on the true curve, the NARX model's |contour
    error| at each sample, the ratios per sample, the samples with ``HISTORY``
    committed ones before them, and the NARX states after them."""
    s_hist = np.r_[np.asarray(pl.s_run[-HISTORY:]), s_look]
    r = _true_ratios(pl.curve, s_hist, pl.T, pl.inv_lim)
    worst = r.max(axis=0) if r.size else np.zeros(6)
    u_dem = _demands(pl.curve, np.r_[pl.s_run[-1], s_look], pl.T)
    nxt, e = pl.narx.run(pl.narx_state, u_dem)
    eps = np.abs(_contour(pl.curve, s_look, e))
    return worst, eps, r, s_hist, nxt


def _follow(pl: _Run, win: _Window) -> bool | None:
    """After ``win``'s solve failed: commit the warm start's motion instead; True when
    that motion stops at the end, None when no such motion passes the check.

    First the motion of :func:`_follow_motion` (tracking the warm start in time; the
    next window is solved from where it ends, with no previous plan), from the
    committed state, else from the state before the last commit, then before the one
    before (the commits in between undone), committed over ``C`` stages more for each
    commit gone back over: the run moves at least ``C`` stages past the state it failed
    from. Else, from the same states, the transition of :func:`_join_motion` onto the
    warm start's own samples and those over as many stages (to the path end where the
    warm start ends within them; else the next window is solved from where they end).
    Each is tried with the path-jerk scales of ``FOLLOW_JERKS`` (the tracking programme
    bounds the path jerk, not the axes': on a curve the axes' jerk has terms in the feed
    and acceleration too), some with the first stage going on with the committed jerk;
    where none passes, each once more with the axes' limits of the check as rows of the
    tracking programme (:class:`_AxisRows`). A window that fails where an earlier failed
    window started (the follow led up to the same stretch, e.g. where the warm start
    creeps) is followed over ``2^k C`` stages per commit gone back over, ``k`` the
    failures there before it.
    A motion is
    accepted as a window's solution is: the committed samples and one stage more within
    every axis limit on the true curve and the NARX model's contour error within
    ``target_mm``.
    """
    C, M = pl.opt.commit_stages, pl.ws.M
    cpu = time.process_time()
    marks = list(pl.marks)
    here = _snapshot(pl)
    s_run, windows = list(pl.s_run), list(pl.windows)
    # a window failing where an earlier failed one started (the follow led up to the same
    # stretch again) is followed over twice the stages for each such failure before it
    span = C * 2 ** sum(abs(s - win.s0) <= 1e-9 for s in pl.followed)
    tries = [(kind, back, jerk, keep, False) for kind in ("follow", "join")
             for back in range(len(marks) + 1) for jerk, keep in FOLLOW_JERKS]
    tries += [(kind, back, 1.0, keep, True) for kind in ("follow", "join")
              for back in range(len(marks) + 1) for keep in (False, True)]
    for kind, back, jerk, keep, axes in tries:
        _restore(pl, marks[-back] if back else here, s_run, windows)
        motion = (_follow_motion(pl, (back + 1) * span, jerk, keep, axes)
                  if kind == "follow" else _join_motion(pl, jerk, keep, (back + 1) * span, axes))
        if motion is None:
            logger.debug("%s%s from %.3f mm: no motion", kind, " (axes)" if axes else "",
                         float(pl.state[0]))
            continue
        s_look, n_keep, zs, done = motion
        worst, eps, r, _, nxt = _assess(pl, s_look)
        if worst.max() > 1.0 + 1e-9 or (eps.size
                                        and eps.max() > pl.target_mm * (1 + 1e-9)):
            logger.debug("%s%s from %.3f mm (feed %.1f mm/s): limit ratio %.4f (column %d "
                         "at sample %d of %d), contour %.4g mm", kind,
                         " (axes)" if axes else "",
                         float(pl.state[0]), float(pl.state[1]), float(worst.max()),
                         int(np.argmax(worst)), int(np.argmax(r.max(axis=1))),
                         r.shape[0], float(eps.max()) if eps.size else 0.0)
            continue
        pl.marks = marks[:len(marks) - back]
        _mark(pl)
        s_new = s_look if done else s_look[:n_keep * M]
        pl.s_run.extend(s_new.tolist())
        pl.narx_state = nxt if done else pl.narx.run(
            pl.narx_state, _demands(pl.curve, np.r_[pl.s_run[-s_new.size - 1:]],
                                    pl.T))[0]
        pl.state = zs[min(n_keep, zs.shape[0] - 1)].copy()
        pl.prev, pl.lam, pl.shifted = None, None, 0
        pl.followed.append(win.s0)
        pl.windows.append(WindowStats(float(zs[0, 0]), n_keep, 0,
                                      time.process_time() - cpu,
                                      f"{'followed' if kind == 'follow' else 'joined'} "
                                      "the warm start", back))
        logger.debug("window at %.3f mm failed: %s the warm start from %.3f mm", win.s0,
                     kind, float(zs[0, 0]))
        return done
    return None


def _join_motion(pl: _Run, jerk: float, keep: bool, n: int, axes: bool = False
                 ) -> tuple[np.ndarray, int, np.ndarray, bool] | None:
    """The transition from the committed state onto the warm start's samples, then those:
    the samples to check, the stages to commit (``max(n, m)``), the node states (the start
    and the committed end) and whether they run to the end at rest; None when no
    transition of up to ``N`` stages is found. ``jerk`` scales the reference path jerk
    of the transition; with ``keep`` its first stage goes on with the committed jerk;
    with ``axes`` it keeps the axes' limits of the check (:class:`_AxisRows`).

    The transition of ``m`` stages (the least ``m >= 3`` whose motion keeps the path
    limits, else the first feasible) is :func:`_guess_jerks`' motion pinned to three
    warm-start samples ending at ``i_m``, so the backward differences across the join
    are the warm start's own. ``i_m`` is first where the warm start has come as far as
    the committed feed would carry it in ``m`` stages (the run keeps the time it gained),
    then ``m`` stages after the warm start passes the committed state (time-aligned).
    The warm start's samples follow up to the end of the committed stages (and one stage
    more, checked), or to the path end where it ends within those; the state after them
    is the cubic through the last four committed samples, so the next window's backward
    differences into them (the stage function's history) are the samples' own.
    """
    feed, h, M, L, state = pl.feed, pl.stage_t, pl.ws.M, pl.L, pl.state
    s_w, v_w = feed.s_all, feed.v_all
    x0 = np.asarray(state[:3], dtype=float)
    i0 = max(int(np.searchsorted(s_w, x0[0], side="right")) - 1, 0)
    rows = _axis_rows(pl) if axes else None

    def joined(js: np.ndarray, i_m: int) -> tuple[np.ndarray, int, np.ndarray, bool]:
        m = js.size
        zs = _rollout(state, js, h)
        trans = _stage_samples(zs, js, h, M)
        n_keep = max(n, m)
        i_e = i_m + (n_keep - m) * M
        if i_e + M + 1 >= s_w.size:
            return np.r_[trans, s_w[i_m + 1:]], m, zs, True
        s_look = np.r_[trans, s_w[i_m + 1:i_e + M + 1]]
        kept = np.r_[np.asarray(pl.s_run[-HISTORY:]), s_look[:n_keep * M]]
        return s_look, n_keep, np.vstack([state, _cubic_state(kept[-4:], pl.T)]), False

    feasible: tuple[np.ndarray, int] | None = None
    for m in range(3, pl.ws.N + 1):
        ahead = int(np.searchsorted(s_w, x0[0] + x0[1] * m * h))
        for i_m in dict.fromkeys((max(ahead, i0 + m * M), i0 + m * M)):
            if i_m + 1 >= s_w.size:
                continue
            idx = i_m - m * M + np.arange(1, m + 1) * M
            found = _guess_jerks(x0, s_w[idx], v_w[idx], h, M, pl.j_ref * jerk, pl.a_ref,
                                 pl.sd_scale, m, L, pin=s_w[i_m - 2:i_m + 1],
                                 first=float(state[3]) if keep else None,
                                 axes=rows)
            if found is not None and found[1]:
                return joined(found[0][:m], i_m)
            if found is not None and feasible is None:
                feasible = (found[0][:m], i_m)
    return None if feasible is None else joined(*feasible)


def _cubic_state(s4: np.ndarray, T: float) -> np.ndarray:
    """``(s, sd, sdd, j)`` at the last of four samples ``s4`` (period ``T``) of the cubic
    through them."""
    t = np.arange(-3, 1) * T
    return np.linalg.solve(np.column_stack([np.ones(4), t, t**2 / 2, t**3 / 6]),
                           np.asarray(s4, dtype=float))


def _axis_rows(pl: _Run) -> _AxisRows:
    """The axis rows of the check after the committed samples."""
    return _AxisRows(pl.curve, np.asarray(pl.s_run[-HISTORY:], dtype=float), pl.T,
                     pl.inv_lim)


def _follow_motion(pl: _Run, n: int, jerk: float, keep: bool, axes: bool = False
                   ) -> tuple[np.ndarray, int, np.ndarray, bool] | None:
    """The warm start's motion from the committed state: the samples to check (``n``
    stages and one more, or up to its stop at the end), the stages to commit, the node
    states ``(s, sd, sdd, j_prev)`` and whether it stops at the end; None when no
    motion keeps the progress non-decreasing within ``[s, L]``.

    Where the warm start reaches the end within a horizon (or ``n + 1`` stages) the
    motion is the stop of :func:`_stop` (tracking it in time, at rest at ``L``
    exactly): a motion that ends near ``L`` may leave no stop to the next window. Else
    the tracking programme of :func:`_guess_jerks` with no arrival. Both keep the path
    jerk within ``jerk`` times the reference (0.9 of it, and the path acceleration
    within 0.9 of the reference) and progress non-decreasing and at most ``L`` at every
    sample; with ``keep`` the first stage goes on with the committed jerk; with ``axes``
    the motion keeps the axes' limits of the check too (:class:`_AxisRows`).
    """
    h, M, L, state = pl.stage_t, pl.ws.M, pl.L, pl.state
    rows = _axis_rows(pl) if axes else None
    j_max = pl.j_ref * jerk
    first = float(state[3]) if keep else None
    s_t, v_t, _, _ = _targets(float(state[0]), pl.feed, max(n + 1, pl.ws.N), h, L)
    if s_t[-1] >= L - END_REACH_MM:
        stop = _stop(state, s_t, v_t, h, M, j_max, pl.a_ref, pl.sd_scale, L, first, rows)
        if stop is not None:
            zs, js, m = stop
            s = _stage_samples(zs[:m + 1], js[:m], h, M)
            s[-1] = L
            return s, m, zs, True
    s_t, v_t = s_t[:n + 1], v_t[:n + 1]
    found = _guess_jerks(np.asarray(state[:3], dtype=float), s_t, v_t, h, M, j_max,
                         pl.a_ref, pl.sd_scale, None, L, first=first, axes=rows)
    if found is None:
        return None
    zs = _rollout(state, found[0], h)
    return _stage_samples(zs, found[0], h, M), n, zs, False


def _node_guess(ws: WindowSolver, prev: tuple[np.ndarray, float, np.ndarray] | None,
                state: np.ndarray, feed: _Feed, C: int, stage_t: float, L: float
                ) -> tuple[np.ndarray, np.ndarray]:
    """Guessed node positions (global, mm) and feeds (mm/s) ``0..N`` of the next window:
    the last solution shifted by ``C`` stages, then the warm start's motion."""
    N = ws.N
    c = np.empty(N + 1)
    v = np.empty(N + 1)
    k0 = 0
    if prev is not None:
        w, s_lo, zsc = prev
        for k in range(N - C + 1):
            z = w[ws.z_slice(k + C)]
            c[k] = s_lo + z[0] * zsc[0]
            v[k] = z[1] * zsc[1]
        k0 = N - C
    t = float(np.interp(state[0] if k0 == 0 else c[k0], feed.s, feed.t))
    for k in range(k0 + 1, N + 1):
        t += stage_t
        c[k] = float(np.interp(t, feed.t, feed.s))
        v[k] = float(np.interp(c[k], feed.s, feed.f))
    c[0], v[0] = state[0], state[1]
    c = np.minimum(np.maximum.accumulate(c), L)
    return c, v


def _trust(c: np.ndarray, v: np.ndarray, s0: float, T: float, L: float, widen: int
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Trust region ``[lo_k, hi_k]`` of every node and the backward reach of its stage
    (a region that would be empty, a guess further behind the committed state or past
    the end than its width, is centred on the guess taken within ``[s0, L]``)."""
    N = c.size - 1
    k = np.arange(N + 1)
    step = np.r_[np.diff(c), np.diff(c)[-1:]] if N else np.zeros(1)
    delta = np.abs(0.1 + 0.5 * np.abs(step) + 0.1 * (c - s0)) * (2.0 ** widen) * (k > 0)
    lo = np.maximum(c - delta, s0)
    hi = np.minimum(c + delta, L)
    empty = lo > hi
    if empty.any():
        cc = np.clip(c, s0, L)
        lo = np.where(empty, np.maximum(cc - delta, s0), lo)
        hi = np.where(empty, np.minimum(cc + delta, L), hi)
    back = 3.0 * T * 1.5 * np.maximum(np.r_[v[0], hi[1:] - lo[:-1]] / (8 * T) + v, 10.0) + 0.01
    back[0] = 3.0 * T * v[0] * 1.2 + 1e-6
    return lo, hi, back


def _trust_active(s: np.ndarray, trust: tuple[np.ndarray, np.ndarray, np.ndarray], s0: float,
                  L: float) -> bool:
    lo, hi, _ = trust
    tol = 1e-7 * max(L, 1.0)
    at_lo = (s[1:] <= lo[1:] + tol) & (lo[1:] > s0 + tol)
    at_hi = (s[1:] >= hi[1:] - tol) & (hi[1:] < L - tol)
    return bool(at_lo.any() or at_hi.any())


def _fail(status: OcpStatus, message: str, ws: WindowSolver, iters: int, cpu0: float,
          build: float, windows: list[WindowStats], split: dict[str, float],
          infeas: tuple[float | None, float | None] = (None, None)) -> OcpResult:
    logger.info("OCP: %s", message)
    return OcpResult(status, None, ws.key.solver, iters, time.process_time() - cpu0, build,
                     tuple(windows), max_dual_infeasibility=infeas[0],
                     max_constraint_violation=infeas[1], message=message,
                     extra={"solver_cpu_s": dict(split)})


def _call(ws: WindowSolver, split: dict[str, float], **kw: Any
          ) -> tuple[dict[str, Any], dict[str, Any]]:
    """One solve of the window NLP; adds its CPU times to ``split``, s: ``total`` (the
    call, ``time.process_time``) and by part (the solver's ``t_proc_*`` statistics:
    ``nlp_f``, ``nlp_g``, ``nlp_grad_f``, ``nlp_jac_g``, ``nlp_hess_l``; the rest of
    ``total`` is the solver's own linear algebra and bookkeeping)."""
    t0 = time.process_time()
    sol = ws.solver(**kw)
    split["total"] = split.get("total", 0.0) + time.process_time() - t0
    st = ws.solver.stats()
    for k, v in st.items():
        if k.startswith("t_proc_") and isinstance(v, float):
            split[k[7:]] = split.get(k[7:], 0.0) + v
    return sol, st


def _feasible(ws: WindowSolver, sol: dict[str, Any], lbx: np.ndarray, ubx: np.ndarray,
              lbg: np.ndarray | None = None, ubg: np.ndarray | None = None) -> bool:
    """Whether the solver's point keeps every bound and row within 1e-7 (scaled)."""
    lbg = ws.lbg if lbg is None else lbg
    ubg = ws.ubg if ubg is None else ubg
    w = np.asarray(sol["x"]).ravel()
    g = np.asarray(sol["g"]).ravel()
    viol = max(float(np.max(np.r_[lbg - g, g - ubg, 0.0])),
               float(np.max(np.r_[lbx - w, w - ubx, 0.0])))
    return viol <= 1e-7


def _arrival_bounds(ws: WindowSolver, n: int, s_end: float, lbx: np.ndarray,
                    ubx: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Bounds and row bounds of the last window that arrives at rest at node ``n``.

    Node ``n`` is held at ``(s, sd, sdd) = (s_end, 0, 0)`` (scaled ``s_end``) and the jerks
    of stages ``n..N-1`` at 0, each by bounds of width ``PIN`` (not equal bounds: a
    variable IPOPT takes out leaves its rows with fewer unknowns). The exact dynamics
    then hold every node after ``n`` at rest, so those nodes keep no bounds of their own,
    and the rows that rest makes identically active are dropped: the progress rows
    ``s_i >= s_{i-1}`` and the feed row ``feed >= 0`` of stages ``n..N-1``, the terminal
    set (implied by the rest at ``n``) and, for ``n < N``, the terminal ``sdd_N <= 0``.
    Left in, those rows are a degenerate active set (many rows, gradients in the same
    few directions) that interior-point steps do not resolve. The axis rows of stage
    ``n`` (whose backward differences reach into the stop) and the contour rows after
    arrival (the following error settles at rest) stay.
    """
    N, M, nz = ws.N, ws.M, ws.nz
    lb, ub = lbx.copy(), ubx.copy()
    lg, ug = ws.lbg.copy(), ws.ubg.copy()
    sl = ws.z_slice(n)
    lb[sl.start], ub[sl.start] = s_end - PIN, s_end
    for i in (1, 2):
        lb[sl.start + i], ub[sl.start + i] = -PIN, PIN
    for k in range(n + 1, N + 1):
        lb[ws.z_slice(k)], ub[ws.z_slice(k)] = -np.inf, np.inf
    rows = nz + ws.n_rows
    for k in range(n, N):
        lb[ws.u_index(k)], ub[ws.u_index(k)] = -PIN, PIN
        r0 = k * rows + nz
        lg[r0:r0 + M] = -np.inf  # progress rows (the first M path rows of a stage)
        lg[r0 + ws.n_rows - 1] = -np.inf  # the feed row (the last)
    ug[-2:] = np.inf  # the terminal set
    if ws.key.no_reversal:
        lg[-3] = -np.inf  # no reversal (identically active at rest)
    return lb, ub, lg, ug


def _demands(curve: Any, s_mm: np.ndarray, T: float) -> np.ndarray:
    s = np.clip(s_mm, 0.0, float(curve.length))
    pos = np.asarray(curve(curve.arc_length.u_of_s(s)), dtype=float)[:, :2]
    return np.diff(pos, axis=0) / T


def _samples(ws: WindowSolver, w: np.ndarray, n_stages: int, s_lo: float, zsc: np.ndarray,
             T: float) -> tuple[np.ndarray, np.ndarray]:
    """Global ``s`` of the samples of the first ``n_stages`` stages, and the kinematic state
    ``(s, sd, sdd, j_prev)`` after them."""
    M = ws.M
    t = np.arange(1, M + 1) * T
    out = []
    for k in range(n_stages):
        z = w[ws.z_slice(k)] * zsc
        j = w[ws.u_index(k)] * zsc[3]
        out.append(s_lo + z[0] + z[1] * t + z[2] * t**2 / 2 + j * t**3 / 6)
    z = w[ws.z_slice(n_stages)] * zsc
    return np.concatenate(out) if out else np.empty(0), np.r_[s_lo + z[0], z[1:4]]


def _integrator(h: float, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The exact triple integrator ``x_{k+1} = A x_k + B j_k`` (``x = (s, sd, sdd)``, stage
    duration ``h``) and its prediction matrices over ``n`` stages,
    ``x_k = P_k x_0 + G_k j`` (``P``: shape ``(n + 1, 3, 3)``, ``G``: ``(n + 1, 3, n)``)."""
    A = np.array([[1.0, h, h * h / 2], [0.0, 1.0, h], [0.0, 0.0, 1.0]])
    B = np.array([h**3 / 6, h * h / 2, h])
    P = np.empty((n + 1, 3, 3))
    P[0] = np.eye(3)
    G = np.zeros((n + 1, 3, n))
    for k in range(n):
        P[k + 1] = A @ P[k]
        G[k + 1] = A @ G[k]
        G[k + 1, :, k] = B
    return A, B, P, G


def _jerk_lsq(x0: np.ndarray, s_t: np.ndarray, v_t: np.ndarray, h: float, j_max: float,
              v_sc: float) -> np.ndarray:
    """Stage jerks ``j`` (shape ``(n,)``) of the triple integrator from ``x0 = (s, sd, sdd)``
    that track the node targets ``s_t``, ``v_t`` (nodes ``1..n``) by linear least squares,

    ``min_j sum_k ((s_k - s_t,k) / (v_sc h))^2 + ((sd_k - v_t,k) / v_sc)^2 + (1e-2 j_k / j_max)^2``.
    """
    H, r = _tracking_rows(x0, s_t, v_t, h, j_max, v_sc, s_t.size)
    js: np.ndarray = np.linalg.lstsq(H, r, rcond=None)[0]
    return js


def _tracking_rows(x0: np.ndarray, s_t: np.ndarray, v_t: np.ndarray, h: float,
                   j_max: float, v_sc: float, m: int) -> tuple[np.ndarray, np.ndarray]:
    """The weighted least-squares rows ``H j ~ r`` of :func:`_jerk_lsq` over the first
    ``m`` stages (unknowns ``j_0..j_{m-1}``)."""
    _, _, P, G = _integrator(h, m)
    free = P[1:] @ x0  # (m, 3)
    w_s, w_v = 1.0 / (v_sc * h), 1.0 / v_sc
    H = np.vstack([w_s * G[1:, 0, :], w_v * G[1:, 1, :], 1e-2 / j_max * np.eye(m)])
    r = np.concatenate([w_s * (s_t[:m] - free[:, 0]), w_v * (v_t[:m] - free[:, 1]),
                        np.zeros(m)])
    return H, r


#: Bound of the path jerk, in units of the reference jerk (the window NLP's bound on its
#: scaled jerk inputs).
GUESS_JERK = 2.0
#: The guessed path jerk and acceleration within this fraction of the reference axis jerk
#: and acceleration: on a straight stretch the axis limits then hold.
GUESS_LIMIT = 0.9


@dataclass(frozen=True)
class _AxisRows:
    """The axes' limits of the window check on the true curve, as rows of the tracking
    programme of :func:`_guess_jerks` (``axes``).

    The check (:func:`_true_ratios`) takes the backward differences of the axis
    positions ``x(s_i)`` at the samples, ``HISTORY`` committed ones (``s_hist``) before
    them. Linearised at reference samples ``s_ref``, ``x(s_i) ~ x(s_ref,i) + t(s_ref,i)
    (s_i - s_ref,i)`` (``t`` the unit tangent), each difference is affine in the samples
    and so in the programme's jerks: ``|D^k x / T^k| inv_lim <= 1 - AXIS_MARGIN`` for
    ``k = 1, 2, 3`` (velocity, acceleration and jerk of both axes) at every sample. On a
    curve these carry the terms the path limits miss: the axis jerk is
    ``x_sss sd^3 + 3 x_ss sd sdd + x_s j``, not ``x_s j``.
    """

    curve: Any
    s_hist: np.ndarray
    T: float
    inv_lim: np.ndarray

    def ratios(self, s: np.ndarray) -> float:
        """The check's largest ratio to an axis limit over the samples ``s``."""
        r = _true_ratios(self.curve, np.r_[self.s_hist, s], self.T, self.inv_lim)
        return float(r.max()) if r.size else 0.0

    def rows(self, s_ref: np.ndarray, S: np.ndarray, s_free: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Rows ``A u`` and bounds ``lo <= A u <= hi`` at the samples ``s = S u + s_free``,
        linearised at ``s_ref``."""
        n_h, n = self.s_hist.size, s_ref.size
        s_all = np.clip(np.r_[self.s_hist, s_ref], 0.0, float(self.curve.length))
        uu = self.curve.arc_length.u_of_s(s_all)
        pos = np.asarray(self.curve(uu), dtype=float)[:, :2]
        tan = np.nan_to_num(np.asarray(self.curve.geometry(uu).tangent, dtype=float)[:, :2])
        x0 = pos.copy()
        x0[n_h:] += tan[n_h:] * (s_free - s_all[n_h:])[:, None]
        dx = np.zeros((s_all.size, 2, S.shape[1]))
        dx[n_h:] = tan[n_h:, :, None] * S[:, None, :]
        A, lo, hi = [], [], []
        for k in (1, 2, 3):
            scale = self.inv_lim[2 * (k - 1):2 * k] / self.T**k  # x and y
            v0 = np.diff(x0, n=k, axis=0)[-n:] * scale
            dv = np.diff(dx, n=k, axis=0)[-n:] * scale[None, :, None]
            for a in range(2):
                A.append(dv[:, a, :])
                lo.append(-(1.0 - AXIS_MARGIN) - v0[:, a])
                hi.append((1.0 - AXIS_MARGIN) - v0[:, a])
        return np.vstack(A), np.concatenate(lo), np.concatenate(hi)


def _guess_jerks(x0: np.ndarray, s_t: np.ndarray, v_t: np.ndarray, h: float, M: int,
                 j_max: float, a_max: float, v_sc: float, m: int | None, s_end: float,
                 nodes: tuple[np.ndarray, np.ndarray] | None = None,
                 pin: np.ndarray | None = None, first: float | None = None,
                 axes: _AxisRows | None = None) -> tuple[np.ndarray, bool] | None:
    """Stage jerks (shape ``(n,)``) of the motion from ``x0 = (s, sd, sdd)`` that tracks the
    node targets ``s_t``, ``v_t`` (nodes ``1..n``), with ``m`` arriving at rest at ``s_end``
    at node ``m`` (the jerks 0 from stage ``m`` on), and whether it keeps the path limits
    (below); None when no such motion exists.

    The quadratic programme (``u = j / j_max``; ``H``, ``r`` the tracking rows of
    :func:`_jerk_lsq` over the first ``m`` stages (``n`` without an arrival), ``G_m``,
    ``P_m`` the integrator's prediction matrices, ``s_i(u)``, ``sdd_i(u)`` the progress
    and its acceleration at the samples of those stages, sample period ``h / M``, each
    affine in ``u``):

    ``min_u |H j_max u - r|^2``  subject to
    ``G_m j_max u = (s_end, 0, 0) - P_m x0`` (the arrival, a hard end condition; with
    ``m`` only), ``s_{i-1}(u) <= s_i(u) <= s_end`` at every sample (progress never runs
    back and never passes the end), ``lo_k <= s_k(u) <= hi_k`` at the nodes ``1..q``
    (``nodes = (lo, hi)``, optional: the window's trust regions) and ``|u| <= u_max``,
    ``|sdd_i(u)| <= a_lim``. With ``pin`` (three values, and ``m``) the arrival is
    instead ``s_i(u) = pin`` at the last three samples of stage ``m - 1``: the motion
    then joins a sampled one whose samples ``pin`` are, with the same backward
    differences across the join. With ``first`` the first stage's jerk is that value
    (the motion goes on as it was going).

    First with the path limits ``u_max = GUESS_LIMIT``, ``a_lim = GUESS_LIMIT a_max`` (the
    reference axis limits: on a straight stretch they are the axes' own), else with
    the window NLP's own jerk bound ``u_max = GUESS_JERK`` (less 1e-4 of it) and no
    acceleration row: these are rows and bounds of the window NLP arriving at ``m`` too,
    so where that programme is infeasible, so is that NLP (to that 1e-4). Solved by DAQP
    (dense dual active set, in the CasADi wheel); ``m >= 3`` (the integrator is
    controllable in 3 stages).

    With ``axes`` the axis limits of the check hold too: where the motion found breaks
    one on the true curve, the programme is solved again with the rows of
    :class:`_AxisRows` linearised at its samples (the window NLP's jerk bound, no path
    acceleration row), up to ``AXIS_PASSES`` times, each at the last solution's samples;
    the flag then says whether the check's axis ratios are within 1.
    """
    n = s_t.size
    q = n if m is None else m
    H, r = _tracking_rows(x0, s_t, v_t, h, j_max, v_sc, q)
    Hu = H * j_max
    _, _, P, G = _integrator(h, q)
    T = h / M
    tau = np.arange(1, M + 1) * T
    c = np.column_stack([np.ones(M), tau, tau**2 / 2])  # (M, 3)
    S = np.zeros((q * M, q))
    D = np.zeros((q * M, q))
    s_free = np.zeros(q * M)
    a_free = np.zeros(q * M)
    for k in range(q):
        rows = slice(k * M, (k + 1) * M)
        S[rows] = c @ G[k]
        S[rows, k] += tau**3 / 6
        s_free[rows] = c @ (P[k] @ x0)
        D[rows] = np.outer(np.ones(M), G[k][2])
        D[rows, k] += tau
        a_free[rows] = (P[k] @ x0)[2]
    S *= j_max
    D *= j_max
    prev_S = np.vstack([np.zeros((1, q)), S[:-1]])
    prev_free = np.r_[x0[0], s_free[:-1]]
    E = G[q] * j_max
    d = np.array([s_end, 0.0, 0.0]) - P[q] @ x0
    if pin is not None:
        E, d = S[q * M - 3:], np.asarray(pin, dtype=float) - s_free[q * M - 3:]
    n_eq = 0 if m is None else 3
    at_node = np.arange(q) * M + M - 1  # the last sample of a stage is the next node
    node_lo = np.full(q, -np.inf) if nodes is None else nodes[0][:q] - s_free[at_node]
    node_hi = np.full(q, np.inf) if nodes is None else nodes[1][:q] - s_free[at_node]
    if np.any(node_lo > node_hi):
        return None
    A = np.vstack([E[:n_eq], S, S - prev_S, D, S[at_node]])
    qp = ca.conic("stop", "daqp", {"h": ca.Sparsity.dense(q, q),
                                   "a": ca.Sparsity.dense(*A.shape)},
                  {"error_on_fail": False, "daqp": {"primal_tol": 1e-12}})
    # the NLP's jerk bound less 1e-4 of it: the correction onto the arrival below stays
    # inside, so the NLP's bounds never clip the guess
    def bounds(u_max: float, a_lim: float) -> tuple[np.ndarray, ...]:
        lba = np.r_[d[:n_eq], np.full(q * M, -np.inf), prev_free - s_free, -a_lim - a_free,
                    node_lo]
        uba = np.r_[d[:n_eq], s_end - s_free, np.full(q * M, np.inf), a_lim - a_free,
                    node_hi]
        lbx, ubx = np.full(q, -u_max), np.full(q, u_max)
        if first is not None:
            lbx[0] = ubx[0] = first / j_max
        return lba, uba, lbx, ubx

    tiers = ((GUESS_LIMIT, GUESS_LIMIT * a_max), (GUESS_JERK * (1.0 - 1e-4), np.inf))
    for u_max, a_lim in tiers:
        lba, uba, lbx, ubx = bounds(u_max, a_lim)
        sol = qp(h=2.0 * Hu.T @ Hu, g=-2.0 * Hu.T @ r, a=A, lba=lba, uba=uba,
                 lbx=lbx, ubx=ubx)
        if qp.stats().get("success", False):
            u = np.asarray(sol["x"]).ravel()
            ok = u_max == GUESS_LIMIT
            if axes is not None:
                held, ok = _axis_passes(axes, u, 2.0 * Hu.T @ Hu, -2.0 * Hu.T @ r, A,
                                        bounds(*tiers[1]), S, s_free)
                if held is None:
                    return None
                u = held
            if m is not None:
                # the arrival to rounding: the least-norm correction onto G_m j_max u = d
                u += np.linalg.lstsq(E, d - E @ u, rcond=None)[0]
            js = np.zeros(n)
            js[:q] = u * j_max
            return js, ok
    return None


def _axis_passes(axes: _AxisRows, u: np.ndarray, Hq: np.ndarray, g: np.ndarray,
                 A: np.ndarray, wide: tuple[np.ndarray, ...], S: np.ndarray,
                 s_free: np.ndarray) -> tuple[np.ndarray | None, bool]:
    """The solves of :func:`_guess_jerks`' programme (Hessian ``Hq``, gradient ``g``, rows
    ``A``, bounds ``wide``: its second tier) with the axis rows re-linearised at each
    solution's samples ``S u + s_free``, from ``u``: the last solution (None when a solve
    fails) and whether the check's axis ratios hold at it."""
    lba, uba, lbx, ubx = wide
    qp = ca.conic("axes", "daqp", {"h": ca.Sparsity.dense(u.size, u.size),
                                   "a": ca.Sparsity.dense(A.shape[0] + 6 * S.shape[0],
                                                          u.size)},
                  {"error_on_fail": False, "daqp": {"primal_tol": 1e-12}})
    for _ in range(AXIS_PASSES):
        s_smp = S @ u + s_free
        if axes.ratios(s_smp) <= 1.0:
            return u, True
        A_ax, lo_ax, hi_ax = axes.rows(s_smp, S, s_free)
        A2 = np.vstack([A, A_ax])
        sol = qp(h=Hq, g=g, a=A2, lba=np.r_[lba, lo_ax], uba=np.r_[uba, hi_ax],
                 lbx=lbx, ubx=ubx)
        if not qp.stats().get("success", False):
            return None, False
        u = np.asarray(sol["x"]).ravel()
    return u, axes.ratios(S @ u + s_free) <= 1.0


def _rollout(state: np.ndarray, js: np.ndarray, h: float) -> np.ndarray:
    """Kinematic states ``(s, sd, sdd, j_prev)`` at the ``n + 1`` nodes of the jerks ``js``
    from ``state`` (exact triple integrator)."""
    A, B, _, _ = _integrator(h, 0)
    zs = np.empty((js.size + 1, 4))
    zs[0] = state
    x = np.asarray(state[:3], dtype=float).copy()
    for k in range(js.size):
        x = A @ x + B * js[k]
        zs[k + 1, :3] = x
        zs[k + 1, 3] = js[k]
    return zs


def _track(state: np.ndarray, feed: _Feed, n: int, stage_t: float, j_max: float,
           L: float, consistent: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Kinematic states ``(s, sd, sdd, j_prev)`` at ``n + 1`` nodes and ``n`` stage jerks of a
    motion from ``state`` that follows the warm start in time.

    The warm start is aligned at the time ``t*`` where it passes ``state``'s progress;
    the stage jerks are the least squares of :func:`_jerk_lsq` against the warm start's
    progress ``s_w(t* + k h)`` and feed ``sd_w(t* + k h)`` at the node times
    (``v_sc = max(sd_w)``), clipped to ``GUESS_LIMIT j_max``, and the nodes their exact
    rollout. From rest this is the warm start's own launch (a feed-tracking rule in arc
    length would stay near rest where the warm start's feed at ``s = 0`` is 0); a
    motion ahead of the warm start is brought back to it. The progress is then kept
    within ``[s, L]`` and non-decreasing at the nodes.

    With ``consistent``, where that motion runs back or passes ``L`` at a sample (the
    warm start creeps or stops), the jerks solve the tracking programme of
    :func:`_guess_jerks` instead (no arrival): progress non-decreasing and at most ``L``
    at every sample and the jerk bound are its constraints, and nothing is clipped
    after the rollout (nodes clipped while the feed and NARX states are not break the
    dynamics rows of the guess).
    """
    h = stage_t
    x0 = np.asarray(state[:3], dtype=float)
    s_t, v_t, v_sc, M = _targets(x0[0], feed, n, h, L)
    js = np.clip(_jerk_lsq(x0, s_t, v_t, h, j_max, v_sc), -GUESS_LIMIT * j_max,
                 GUESS_LIMIT * j_max)
    zs = _rollout(state, js, h)
    if not consistent:
        zs[:, 0] = np.minimum(np.maximum.accumulate(zs[:, 0]), L)
        return zs, js
    if _progress_ok(zs, js, h, M, L):
        return zs, js
    found = _guess_jerks(x0, s_t, v_t, h, M, j_max, math.inf, v_sc, None, L)
    if found is not None:
        js = found[0]
        zs = _rollout(state, js, h)
    return zs, js


def _targets(s0: float, feed: _Feed, n: int, h: float, L: float
             ) -> tuple[np.ndarray, np.ndarray, float, int]:
    """The warm start's progress and feed at the ``n`` node times after the time ``t*`` it
    passes ``s0`` (stage duration ``h``; after its end at rest at ``L``), the feed scale
    ``max(sd_w, 1)`` and its samples per stage."""
    t_star = float(np.interp(s0, feed.s, feed.t))
    t_k = t_star + h * np.arange(1, n + 1)
    s_t = np.interp(t_k, feed.t_all, feed.s_all, right=L)
    v_t = np.interp(t_k, feed.t_all, feed.v_all, right=0.0)
    v_sc = max(float(feed.v_all.max()), 1.0)
    M = max(1, int(round(h / float(feed.t_all[1] - feed.t_all[0]))))
    return s_t, v_t, v_sc, M


def _stage_samples(zs: np.ndarray, js: np.ndarray, h: float, M: int) -> np.ndarray:
    """Progress at the ``M`` samples of each stage (duration ``h``) of the motion of nodes
    ``zs`` and stage jerks ``js``: shape ``(len(js) * M,)``, a stage's last sample its
    next node."""
    tau = np.arange(1, M + 1) * (h / M)
    return (zs[:-1, :1] + zs[:-1, 1:2] * tau + zs[:-1, 2:3] * tau**2 / 2
            + js[:, None] * tau**3 / 6).ravel()


def _progress_ok(zs: np.ndarray, js: np.ndarray, h: float, M: int, L: float) -> bool:
    """Whether the motion of nodes ``zs`` and stage jerks ``js`` is non-decreasing and at
    most ``L`` at every one of its ``M`` samples per stage (duration ``h``)."""
    s = np.r_[zs[0, 0], _stage_samples(zs, js, h, M)]
    return bool(np.all(np.diff(s) >= 0.0) and s.max() <= L)


def _stop(state: np.ndarray, s_t: np.ndarray, v_t: np.ndarray, stage_t: float, M: int,
          j_max: float, a_max: float, v_sc: float, L: float, first: float | None = None,
          axes: _AxisRows | None = None) -> tuple[np.ndarray, np.ndarray, int] | None:
    """A motion from ``state`` that tracks the node targets ``s_t``, ``v_t`` (nodes ``1..n``)
    and stops at the path end: kinematic states ``(s, sd, sdd, j_prev)`` at ``n + 1`` nodes,
    ``n`` stage jerks and the arrival node ``m``; None when no stop fits the ``n`` stages.

    The jerks are those of :func:`_guess_jerks` with the arrival ``(s, sd, sdd) = (L, 0, 0)``
    at node ``m``: the first node from ``m0`` on where that programme keeps the path
    limits (else the first where it is feasible at all), ``m0 >= 3`` the first node whose
    target is within ``END_REACH_MM`` of ``L`` (else ``n``). The motion is the
    integrator's own (nothing clipped), at rest from node ``m`` on. ``axes``: the
    programme keeps the axes' limits of the check too (:class:`_AxisRows`).
    """
    n = s_t.size
    near = np.flatnonzero(s_t >= L - END_REACH_MM) + 1
    m0 = min(n, max(3, int(near[0]) if near.size else n))
    x0 = np.asarray(state[:3], dtype=float)
    best: tuple[np.ndarray, int] | None = None
    for m in range(m0, n + 1):
        found = _guess_jerks(x0, s_t, v_t, stage_t, M, j_max, a_max, v_sc, m, L,
                             first=first, axes=axes)
        if found is None:
            continue
        if best is None:
            best = (found[0], m)
        if found[1]:
            best = (found[0], m)
            break
    if best is None:
        return None
    js, m = best
    zs = _rollout(state, js, stage_t)
    zs[m:, :3] = (L, 0.0, 0.0)  # the integrator's own rounding at the arrival
    return zs, js, m


def _arrival_guess(ws: WindowSolver, w: np.ndarray, n: int, p: np.ndarray, s_end: float,
                   stage_t: float, stretch: float = 1.0,
                   bounds: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray | None:
    """The guess of the last window arriving at rest at node ``n``, dynamically consistent;
    None when no motion within the window's jerk bound stops there (the NLP arriving at
    ``n`` is then infeasible too).

    ``s_end`` is the path end from the window's origin (mm, unscaled). The kinematics
    track the nodes of ``w`` (scaled decision vector; progress capped at ``s_end``, feed
    at 0 from below), read at node ``k * stretch`` and the feed scaled by ``stretch``
    (``stretch > 1`` plays ``w`` faster: the bisection's shorter tries from a solution
    arriving at ``n * stretch``), by the quadratic programme of :func:`_guess_jerks`
    with the arrival ``(s, sd, sdd) = (s_end, 0, 0)`` at node ``n`` as a hard end
    condition and the jerks after it 0, the nodes' progress within the decision bounds
    ``bounds = (lbx, ubx)`` (scaled; the trust regions) where given. Every stage's NARX
    states are then rolled by
    the stage function over the geometry of the parameter vector ``p`` (that of the
    window arriving at ``n``), so the guess satisfies the dynamics rows exactly, and
    each contour slack is the least that holds its stage's contour rows.
    """
    N, M = ws.N, ws.M
    off = ws._p_off
    zsc = np.r_[p[off["scale"]], ws._narx_scale(0), ws._narx_scale(1)]
    geo = p[off["geo"]].reshape(N, ws.n_geo)
    glob = np.r_[p[off["lim"]], p[off["bound"]]]
    nodes = np.array([w[ws.z_slice(k)][:2] * zsc[:2] for k in range(N + 1)])
    z0 = w[ws.z_slice(0)] * zsc
    at = np.arange(1, N + 1) * stretch
    s_t = np.minimum(np.interp(at, np.arange(N + 1), nodes[:, 0]), s_end)
    v_t = np.maximum(np.interp(at, np.arange(N + 1), nodes[:, 1]), 0.0) * stretch
    if n < 3:
        return None
    nodes = None
    if bounds is not None:
        idx = [ws.z_slice(k).start for k in range(1, N + 1)]
        nodes = (bounds[0][idx] * zsc[0], bounds[1][idx] * zsc[0])
    found = _guess_jerks(z0[:3], s_t, v_t, stage_t, M, zsc[3], zsc[2], zsc[1], n, s_end,
                         nodes)
    if found is None:
        return None
    js = found[0]
    n_c = len(ws.contour_samples)
    out = w.copy()
    out[ws.z_slice(0)] = z0 / zsc
    z = z0
    for k in range(N):
        zn, g = ws.stage(z, js[k], 0.0, geo[k], glob)
        zn, g = np.asarray(zn).ravel(), np.asarray(g).ravel()
        if k + 1 >= n:
            zn[:3] = (s_end, 0.0, 0.0)  # the integrator's own rounding at the arrival
        eps = g[-1 - 2 * n_c:-1:2] if k else np.zeros(1)
        out[ws.u_index(k)] = js[k] / zsc[3]
        out[ws.slack_index(k)] = max(0.0, float(np.abs(eps).max()) - 1.0)
        out[ws.z_slice(k + 1)] = zn / zsc
        z = zn
    return out


def _warm(ws: WindowSolver, prev: tuple[np.ndarray, float, np.ndarray] | None,
          z0: np.ndarray, zsc: np.ndarray, kin: np.ndarray, jerks: np.ndarray, s_lo: float,
          C: int, geo: np.ndarray, glob: np.ndarray) -> np.ndarray:
    """Warm start: the previous solution shifted by ``C`` stages, then the rollout ``kin``
    (global s) with its NARX states from the stage function (dynamically consistent)."""
    N = ws.N
    w = np.zeros(ws.n_w)
    k0 = 0
    if prev is not None:
        wp, s_lo_p, zsc_p = prev
        for k in range(N - C + 1):
            z = wp[ws.z_slice(k + C)] * zsc_p
            z[0] += s_lo_p - s_lo
            w[ws.z_slice(k)] = z / zsc
            if k < N - C:
                w[ws.u_index(k)] = wp[ws.u_index(k + C)] * zsc_p[3] / zsc[3]
        k0 = N - C
    w[ws.z_slice(0)] = z0
    z = w[ws.z_slice(k0)] * zsc
    for k in range(k0, N):
        j = float(jerks[k - k0])
        w[ws.u_index(k)] = j / zsc[3]
        zn, _ = ws.stage(z, j, 0.0, geo[k], glob)
        zn = np.asarray(zn).ravel()
        zn[:4] = kin[k - k0 + 1] - np.r_[s_lo, 0.0, 0.0, 0.0]
        w[ws.z_slice(k + 1)] = zn / zsc
        z = zn
    return w


def _end_bisection(ws: WindowSolver, w0: np.ndarray, p_of: Any, lbx: np.ndarray,
                   ubx: np.ndarray, s_lo: float, L: float, s_scale: float, feed: _Feed,
                   s0: float, stage_t: float, lam: tuple[Any, Any] | None,
                   split: dict[str, float], n_first: int | None = None
                   ) -> tuple[dict[str, Any] | None, int | None, int, dict[str, Any], int]:
    """Least number of stages ``n`` that reaches rest at ``L``: stages ``n..N`` held there.

    The first try is ``n_first`` (the stage where the warm start ``w0`` arrives at the
    end), else the warm start's remaining time; then ``N``. ``p_of(n)`` is the parameter
    vector of the window arriving at rest at node ``n`` (its geometry reaches ``L`` there).

    Returns ``(solution, n, iterations, stats, solves)``; ``solution`` is ``None`` when
    not even ``N`` stages reach the end.
    """
    N = ws.N
    L_loc = (L - s_lo) / s_scale

    def solve(n: int, x0: np.ndarray, lam0: tuple[Any, Any] | None, stretch: float = 1.0
              ) -> tuple[dict[str, Any], dict[str, Any], bool]:
        lb, ub, lg, ug = _arrival_bounds(ws, n, L_loc, lbx, ubx)
        p = p_of(n)
        guess = _arrival_guess(ws, x0, n, p, L - s_lo, stage_t, stretch, (lb, ub))
        if guess is None:  # no stop at n within the jerk bound: that NLP is infeasible
            return {}, {"return_status": NO_STOP, "iter_count": 0}, False
        x0 = np.clip(guess, lb, ub)
        kw = {} if lam0 is None else {"lam_x0": lam0[0], "lam_g0": lam0[1]}
        sol, st = _call(ws, split, x0=x0, p=p, lbx=lb, ubx=ub, lbg=lg, ubg=ug, **kw)
        ok = _solved(ws, st) or _feasible(ws, sol, lb, ub, lg, ug)
        return sol, st, ok

    # upper guess: the warm start's time left, then every stage
    n_hi = min(N, max(2, int(math.ceil(feed.time_left(s0) / stage_t)) + 1))
    if n_first is not None:
        n_hi = min(N, n_first)
    iters = 0
    solves = 0
    best: tuple[dict[str, Any], int, dict[str, Any]] | None = None
    for n in dict.fromkeys((n_hi, N)):
        sol, st, ok = solve(n, w0, lam)
        iters += int(st.get("iter_count", 0))
        solves += 1
        if ok:
            best = (sol, n, st)
            break
    if best is None:
        return None, None, iters, st, solves
    lo = max(1, int(math.floor(0.5 * best[1])))
    hi = best[1]
    while hi - lo > 1:
        mid = (lo + hi) // 2
        sol, st, ok = solve(mid, np.asarray(best[0]["x"]).ravel(),
                            (best[0]["lam_x"], best[0]["lam_g"]), best[1] / mid)
        iters += int(st.get("iter_count", 0))
        solves += 1
        if ok:
            best = (sol, mid, st)
            hi = mid
        else:
            lo = mid
    return best[0], best[1], iters, best[2], solves
