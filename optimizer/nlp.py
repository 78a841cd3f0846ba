"""Time-domain feedrate NLP: jerk-limited, windowed, always feasible.

:func:`solve_feedrate` plans the path progress ``s(t)`` at the command period
(250 us) over a sequence of receding-horizon windows. Each window is one
IPOPT solve of the same cached ``nlpsol`` (:mod:`optimizer.nlp_window`):
jerk piecewise constant over blocks of ``M`` samples, exact triple-integrator
propagation per sample, the per-axis backward-difference velocity,
acceleration and jerk bounded at every sample (with ``limit_margin``), and a
terminal *pin* on a feasible reference profile ``r`` (the pipeline's first
pass, whose sampled setpoints respect every limit).

Why every window has a feasible continuation (recursive feasibility)
--------------------------------------------------------------------
Backward differences of order <= 3 at sample ``k`` use samples ``k-3..k``
only. Let a window end with its last four samples *equal* to reference samples
``r_{m-3..m}`` (the pin: the last block is the cubic through them, and the
driver overwrites those four samples with the reference's exact values). Then
the sequence "window samples, then ``r_{m+1}, r_{m+2}, ...``" is feasible:
every stencil lies either within the window (bounded by the NLP and re-checked
on the true curve) or within ``r_{m-3..}`` (feasible because ``r`` is). So
after each window the driver holds a *continuation*: the window's uncommitted
tail followed by the reference from ``m + 1`` to the end, verified sample by
sample (the a-posteriori check below). The invariant "committed samples +
continuation is a feasible rest-to-rest profile" holds from the start
(committed = rest at 0, continuation = ``r``) and after every window:

* a window that solves and passes the check replaces the continuation by its
  own tail plus ``r`` from its new pin;
* a window that fails (IPOPT status, iteration limit, or the a-posteriori
  check on the true curve) commits the next ``commit_samples`` of the current
  continuation instead, which is feasible by the invariant. The whole path
  never fails; ``extra["fallback_windows"]`` counts these windows.

The continuation is not in general representable by the NLP's block-jerk
parametrization (the reference is not piecewise cubic), so the invariant, not
the NLP's feasible set, is what is proven; in practice the pinned NLP,
warm-started from the continuation, solves.

Where the window ends
---------------------
The pin index is continuous inside the NLP (``mu``, the state and jerk of the
cubic through ``r_{m-3..m}`` interpolated linearly between consecutive ``m``
over a table from a quarter window behind the continuation's own end up to
toppra's reach, which no profile can beat), so the solver chooses how far it
gets. The driver rounds ``mu`` down to an integer ``m`` where the reference has
``pin_slack`` below every limit, re-solves warm with the pin fixed (a few
iterations), puts the tail exactly on the reference by a minimum-norm jerk
correction of its last ``repair_blocks`` blocks (float64, residuals of the
solver's tolerance), and checks the committed samples, the tail and the seam
onto the reference with :func:`optimizer.profile.axis_setpoints`-style
backward differences on the true curve. The last window pins rest at ``L``;
its stop is cut short by a septic landing where possible, and the
continuation's stop is kept when the solver's is slower.

With a model and a tolerance, each window also carries the NARX recurrences of
both axes and the elastic contour bound ``|eps_c| <= tolerance - margin``
(:mod:`optimizer.nlp_contour`); the NARX state of each window comes from the
committed samples. The continuation argument is exact for the axis limits and
approximate for the contour bound (see that module). A positive elastic slack
means the bound is not achievable there: the result is ``INFEASIBLE`` with
``min_achievable_contour_error_mm`` (the smallest bound the windows reached),
and its profile is still complete and within the axis limits.
"""


from __future__ import annotations

import enum
import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from optimizer.limits import MachineLimits
from optimizer.nlp_geometry import fit_window_geometry
from optimizer.nlp_window import (
    HISTORY,
    WindowNlp,
    WindowSpec,
    block_matrices,
    integrate_samples,
    window_nlp,
)
from optimizer.profile import TimedProfile, axis_setpoints

__all__ = [
    "NlpOptions",
    "NlpSolution",
    "NlpStatus",
    "WindowStats",
    "limit_ratios",
    "solve_feedrate",
]

logger = logging.getLogger(__name__)


class NlpStatus(enum.StrEnum):
    """Outcome of :func:`solve_feedrate`.

    ``OK``: every window solved (or stopped at a feasible point); the profile
    respects the limits (and the contour bound, with a model). ``INFEASIBLE``:
    the contour tolerance is below what the model predicts achievable; the
    profile is the one that minimizes the bound. ``TIME_LIMIT``: the time limit
    stopped the windows before the end of the path; no profile. ``SOLVER_FAILED``:
    a window ended at an infeasible point; no profile.
    """

    OK = "ok"
    INFEASIBLE = "infeasible"
    TIME_LIMIT = "time_limit"
    SOLVER_FAILED = "solver_failed"


@dataclass(frozen=True)
class NlpOptions:
    """Shape and solver settings of the windowed NLP.

    Parameters
    ----------
    block_samples : int
        ``M``: samples per constant-jerk block (8 = 2 ms at 250 us).
    horizon_samples : int
        Samples per window (a multiple of ``block_samples``).
    commit_samples : int
        Samples kept from each window (a multiple of ``block_samples``); the
        rest is the overlap that the next window re-plans.
    geometry_intervals : int, optional
        Quintic pieces per window; default ``4 * horizon_samples`` (the sampled jerk
        at a tight turn of a few mm radius needs pieces of about 0.05 mm).
    node_samples : int
        Samples between NARX shooting nodes (contour NLP only).
    limit_margin : float
        Relative safety margin on every axis limit inside the NLP (absorbs the
        window-piece approximation of the path), e.g. ``1e-3``.
    pin_slack : float
        A window may end on the reference at sample ``m`` only where the
        reference stays this far (relative) below every limit over the pinned
        block (the NLP's limits there are ``1 - limit_margin``).
    repair_blocks : int
        Blocks whose jerks absorb (minimum norm) the solver's residual so the
        window ends exactly on the reference in float64.
    pin_table : int, optional
        Consecutive reference samples the window may end on (default
        ``horizon_samples``), from a quarter window behind the continuation's own
        end up to toppra's reach.
    check_rtol : float
        Relative slack of the a-posteriori limit check of each window (rounding).
    screen_ratio : float
        Limit rows the warm start keeps below this fraction of their limit are left
        out of a solve (and monotonicity rows above this scaled feed); a solution
        that violates (or comes within 2 % of) a left-out row re-solves with it,
        warm. 0 (default) keeps every row: rows re-added late make IPOPT re-converge,
        which costs more than the rows save.
    end_tolerance_mm, end_feed_mm_s : float
        In the last window, the first sample this close to the path end and this
        slow may end the motion with a short septic stop (exactly at rest at
        ``L``) instead of the solver's slow creep; the window's check decides.
    max_iter : int
        IPOPT iteration limit per solve; a window that does not converge follows the
        reference.
    tol : float
        IPOPT tolerance.
    jit : bool
        Compile the NLP with gcc (cached under ``cache_dir``).
    cache_dir : str, optional
        Directory for compiled solvers.
    """

    block_samples: int = 8
    horizon_samples: int = 1024
    commit_samples: int = 512
    geometry_intervals: int | None = None
    node_samples: int = 8
    limit_margin: float = 5e-3
    pin_slack: float = 1e-2
    repair_blocks: int = 32
    pin_table: int | None = None
    check_rtol: float = 1e-9
    screen_ratio: float = 0.0
    end_tolerance_mm: float = 0.5
    end_feed_mm_s: float = 5.0
    max_iter: int = 60
    tol: float = 1e-6
    jit: bool = False
    cache_dir: str | None = None

    def __post_init__(self) -> None:
        M = self.block_samples
        if M < 1 or self.horizon_samples % M or self.commit_samples % M:
            raise ValueError("horizon_samples and commit_samples must be multiples of "
                             f"block_samples={M}")
        if not 0 < self.commit_samples <= self.horizon_samples:
            raise ValueError("need 0 < commit_samples <= horizon_samples")


@dataclass(frozen=True)
class WindowStats:
    """One window's solve: where it started, what it kept, what IPOPT did."""

    index: int
    s_start_mm: float
    committed_samples: int
    iterations: int
    solve_time_s: float
    return_status: str
    slack_mm: float = 0.0


@dataclass(frozen=True)
class NlpSolution:
    """Result of :func:`solve_feedrate`.

    Parameters
    ----------
    status : NlpStatus
    profile : TimedProfile or None
        ``s(t)`` over the whole segment, rest to rest (``None`` on
        ``TIME_LIMIT`` / ``SOLVER_FAILED``).
    solve_time_s : float
        Wall-clock time of the windows (IPOPT and the per-window data), s.
    n_windows : int
    iterations : int
        IPOPT iterations summed over the windows.
    windows : tuple of WindowStats
    build_time_s : float
        Time spent building (or loading) the cached solver in this call, s.
    predicted_ex_mm, predicted_ey_mm, predicted_contour_mm : ndarray or None
        The NLP's own predicted following errors and contour-error estimate at
        every sample of ``profile`` (with a model), mm.
    max_contour_error_mm : float or None
        ``max |predicted_contour_mm|``.
    min_achievable_contour_error_mm : float or None
        With ``INFEASIBLE``: the smallest contour bound the windows could hold, mm.
    message : str
    """

    status: NlpStatus
    profile: TimedProfile | None
    solve_time_s: float
    n_windows: int
    iterations: int
    windows: tuple[WindowStats, ...] = ()
    build_time_s: float = 0.0
    predicted_ex_mm: np.ndarray | None = None
    predicted_ey_mm: np.ndarray | None = None
    predicted_contour_mm: np.ndarray | None = None
    max_contour_error_mm: float | None = None
    min_achievable_contour_error_mm: float | None = None
    message: str = ""
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def cycle_time_s(self) -> float | None:
        return None if self.profile is None else self.profile.duration_s


def limit_ratios(curve: Any, profile: TimedProfile, limits: MachineLimits) -> dict[str, float]:
    """Largest ``|value| / limit`` of the sampled setpoints, per quantity and axis.

    Keys ``vx, vy, ax, ay, jx, jy`` (and ``feed`` with a feed limit); a profile
    respects the limits when every ratio is <= 1.
    """
    sp = axis_setpoints(curve, profile)
    out = {}
    for a, lim in enumerate(limits.axes):
        n = "xy"[a]
        out[f"v{n}"] = float(np.abs(sp.velocity_mm_s[:, a]).max() / lim.v_max_mm_s)
        out[f"a{n}"] = float(np.abs(sp.acceleration_mm_s2[:, a]).max() / lim.a_max_mm_s2)
        out[f"j{n}"] = float(np.abs(sp.jerk_mm_s3[:, a]).max() / lim.jerk_max_mm_s3)
    if limits.feed_max_mm_s is not None:
        out["feed"] = float(profile.feed_mm_s.max() / limits.feed_max_mm_s)
    return out


_OK_STATUSES = {"Solve_Succeeded", "Solved_To_Acceptable_Level"}
_TIME_STATUSES = {"Maximum_CpuTime_Exceeded", "Maximum_WallTime_Exceeded"}


def _ipopt_options(opt: NlpOptions) -> tuple[tuple[str, Any], ...]:
    return (
        ("print_level", 0),
        ("sb", "yes"),
        ("linear_solver", "mumps"),
        ("mu_strategy", "adaptive"),
        # fewer iterative-refinement back solves (cheaper iterations, as many)
        ("min_refinement_steps", 0),
        ("max_refinement_steps", 3),
        ("max_iter", opt.max_iter),
        ("tol", opt.tol),
        ("constr_viol_tol", 1e-9),
        ("acceptable_tol", 1e-4),
        ("acceptable_constr_viol_tol", 1e-9),
        ("acceptable_iter", 5),
        ("bound_relax_factor", 0.0),
        ("warm_start_init_point", "yes"),
        ("warm_start_bound_push", 1e-6),
        ("warm_start_mult_bound_push", 1e-6),
        ("mu_init", 1e-3),
        ("nlp_scaling_method", "none"),
        ("max_wall_time", 1e6),
    )


class _Timing:
    """Toppra's timing: no feasible profile gets further from ``s_a`` in ``tau`` than toppra.

    (The time-optimal feed is the pointwise largest feed of any profile under the
    velocity and acceleration limits, so its traversal time is a lower bound.)
    """

    def __init__(self, profile: TimedProfile) -> None:
        s = np.maximum.accumulate(np.asarray(profile.s_mm, dtype=float))
        keep = np.r_[True, np.diff(s) > 0]
        self.s = s[keep]
        self.t = profile.t_s[keep]

    def reach(self, s_a: float, tau_s: float) -> float:
        t_a = float(np.interp(s_a, self.s, self.t))
        return float(np.interp(t_a + tau_s, self.t, self.s))


class _Reference:
    """The feasible reference ``r_k``: ``r_k = r_0`` for ``k < 0``, ``= L`` after its end.

    ``ratio[k]`` is the largest ``|value| / limit`` of its backward-difference
    setpoints at sample ``k`` (both axes, v, a, j); a pin at ``m`` is allowed
    where the reference keeps ``pin_slack`` below every limit over the pinned
    block, so the NLP's margin-reduced limits hold there too.
    """

    def __init__(self, curve: Any, profile: TimedProfile, limits: MachineLimits, M: int,
                 pin_slack: float) -> None:
        self.T = float(profile.sample_period_s)
        self.L = float(curve.length)
        s = np.minimum(np.asarray(profile.s_mm, dtype=float), self.L)
        s = np.r_[s, np.full(HISTORY + 1, self.L)]
        self.s = s
        self.n = s.size
        sp = axis_setpoints(curve, TimedProfile(self.T, s))
        lim = np.array([[a.v_max_mm_s, a.a_max_mm_s2, a.jerk_max_mm_s3] for a in limits.axes])
        r = np.maximum.reduce([np.abs(sp.velocity_mm_s) / lim[:, 0],
                               np.abs(sp.acceleration_mm_s2) / lim[:, 1],
                               np.abs(sp.jerk_mm_s3) / lim[:, 2]]).max(axis=1)
        if limits.feed_max_mm_s is not None:
            r = np.maximum(r, TimedProfile(self.T, s).feed_mm_s / limits.feed_max_mm_s)
        self.ratio = r
        self.max_ratio = float(r.max())
        # pin at m fixes samples m-M..m (the cubic through m-3..m); require slack on
        # the reference over m-M-3..m
        bad = (r > 1.0 - pin_slack).astype(float)
        w = M + HISTORY + 1
        c = np.r_[0.0, np.cumsum(bad)]
        hi = np.arange(self.n) + 1
        lo = np.maximum(hi - w, 0)
        self.pin_ok = (c[hi] - c[lo]) == 0

    def at(self, idx: np.ndarray) -> np.ndarray:
        s_at: np.ndarray = self.s[np.clip(idx, 0, self.n - 1)]
        return s_at

    def ok(self, m: int) -> bool:
        return m >= self.n or bool(self.pin_ok[m])

    def states(self, idx: np.ndarray, t_s: float = 0.0) -> np.ndarray:
        """``(s, sd, sdd, j)`` at ``t_s`` after sample ``m`` of the cubic through
        ``r_{m-3..m}`` (Newton's backward form), shape (len(idx), 4)."""
        idx = np.atleast_1d(np.asarray(idx, dtype=int))
        r = [self.at(idx - i) for i in range(4)]
        d1 = r[0] - r[1]
        d2 = r[0] - 2 * r[1] + r[2]
        d3 = r[0] - 3 * r[1] + 3 * r[2] - r[3]
        T = self.T
        u = t_s / T
        s = r[0] + d1 * u + d2 * u * (u + 1) / 2 + d3 * u * (u + 1) * (u + 2) / 6
        sd = (d1 + d2 * (u + 0.5) + d3 * (3 * u**2 + 6 * u + 2) / 6) / T
        sdd = (d2 + d3 * (u + 1)) / T**2
        return np.column_stack([s, sd, sdd, d3 / T**3])

    def index_below(self, s_mm: float) -> int:
        """Largest ``k`` with ``r_k <= s_mm``."""
        return int(np.searchsorted(self.s, s_mm, side="right")) - 1


def _node_matrix(n_blocks: int, M: int, T: float) -> tuple[np.ndarray, np.ndarray]:
    """``A (3, n)`` with the effect of each block's jerk on the state after ``n`` blocks."""
    phi, gam = block_matrices(M, T)
    cols = []
    acc = np.eye(3)
    for _ in range(n_blocks):
        cols.append(acc @ gam)
        acc = acc @ phi
    return np.array(cols[::-1]).T, phi


def _repair(z0: np.ndarray, jerk: np.ndarray, node: int, target: np.ndarray, K: int, M: int,
            T: float) -> np.ndarray:
    """Jerks with the minimum-norm change of blocks ``node-K .. node-1`` that puts the
    exact (float64) state after block ``node - 1`` on ``target = (s, sd, sdd)``."""
    jerk = np.array(jerk, dtype=float)
    K = min(K, node)
    rows = integrate_samples(z0, jerk[:node], M, T)
    resid = np.asarray(target, dtype=float) - rows[node * M - 1]
    A, _ = _node_matrix(K, M, T)
    sc = np.array([1.0, M * T, (M * T) ** 2])  # rows of equal weight
    dj = np.linalg.lstsq(A / sc[:, None], resid / sc, rcond=None)[0]
    jerk[node - K:node] += dj
    return jerk


def _landing(
    rows: np.ndarray, j_path: np.ndarray, L: float, opt: NlpOptions, T: float, *,
    j_ref: float, a_ref: float,
) -> np.ndarray | None:
    """Rows up to a cut near the end, then a septic stop exactly at ``L``; ``None`` if no cut.

    The stop matches ``s, sd, sdd`` and the path jerk at the cut and ends at
    ``(L, 0, 0, 0)``; its duration is the shortest (multiple of ``T``) whose
    samples keep ``sd >= 0`` and ``|sdd|``, ``|sddd|`` within the larger of their
    values at the cut and half the smallest axis limit (path level; the stop is
    slow, so curvature terms are negligible).
    """
    cand = np.flatnonzero((rows[:, 0] >= L - opt.end_tolerance_mm)
                          & (rows[:, 1] <= opt.end_feed_mm_s))
    if cand.size == 0:
        return None
    start = int(np.searchsorted(rows[:, 0], L - 50.0 * opt.end_tolerance_mm))
    best: tuple[int, int, np.ndarray] | None = None
    for k in np.unique(np.linspace(max(start, 3), int(cand[0]), 16).astype(int)):
        s_c, sd_c, sdd_c = rows[k]
        d = L - s_c
        if d <= 0.0:
            continue
        n0 = max(8, int(2.0 * d / max(sd_c, 1e-9) / T))
        for n in np.unique(np.geomspace(4, max(n0 * 8, 16), 24).astype(int)):
            if best is not None and k + n >= best[0] + best[1]:
                break
            seg = _septic_stop(d, sd_c, sdd_c, float(j_path[k]), n * T, n, T)
            # backward differences of the sampled sequence across the cut
            full = np.r_[rows[max(k - 3, 0):k + 1, 0] - s_c, seg]
            sd = np.diff(full) / T
            acc = np.diff(sd)[-n:] / T
            jerk = np.diff(sd, 2)[-n:] / T**2
            sd = sd[-n:]
            if (sd.min() >= -1e-12
                    and np.abs(acc).max() <= max(abs(sdd_c), a_ref / 2)
                    and np.abs(jerk).max() <= max(abs(float(j_path[k])), j_ref / 2)):
                best = (int(k), int(n), s_c + seg)
                break
    if best is None:
        return None
    k, n, seg_s = best
    out = np.empty((n, 3))
    out[:, 0] = seg_s
    out[-1, 0] = L
    out[:, 1] = np.diff(np.r_[rows[k, 0], seg_s]) / T
    out[:, 2] = np.diff(np.r_[rows[k, 1], out[:, 1]]) / T
    return np.vstack([rows[: k + 1], out])


def _septic_stop(d: float, v0: float, a0: float, j0: float, tau: float, n: int,
                 T: float) -> np.ndarray:
    """Samples ``1..n`` of the degree-7 stop over ``tau``, displacement from the cut, mm.

    Starts with ``(0, v0, a0, j0)`` and ends at ``(d, 0, 0, 0)``.
    """
    c = np.zeros(8)
    c[1], c[2], c[3] = v0, a0 / 2.0, j0 / 6.0
    A = np.empty((4, 4))
    rhs = np.empty(4)
    for r in range(4):
        coef = np.array([math.perm(i, r) * tau ** (i - r) if i >= r else 0.0 for i in range(8)])
        A[r] = coef[4:]
        rhs[r] = (d if r == 0 else 0.0) - coef[:4] @ c[:4]
    c[4:] = np.linalg.solve(A, rhs)
    return np.polyval(c[::-1], T * np.arange(1, n + 1))


def _ratios(curve: Any, s_mm: np.ndarray, T: float, limits: MachineLimits) -> np.ndarray:
    """Largest ``|value| / limit`` per sample of the backward-difference setpoints of ``s_mm``
    (a run that starts at ``s_mm[0]``; the first three samples are not meaningful)."""
    s = np.clip(s_mm, 0.0, float(curve.length))
    pos = np.asarray(curve(curve.arc_length.u_of_s(s)), dtype=float)[:, :2]
    lim = np.array([[a.v_max_mm_s, a.a_max_mm_s2, a.jerk_max_mm_s3] for a in limits.axes])
    r = np.zeros(s.size)
    d = pos
    for order in range(3):
        d = np.r_[np.zeros((1, 2)), np.diff(d, axis=0) / T]
        r = np.maximum(r, (np.abs(d) / lim[:, order]).max(axis=1))
    r[:HISTORY] = 0.0
    if limits.feed_max_mm_s is not None:
        f = np.r_[0.0, np.diff(s) / T]
        r = np.maximum(r, f / limits.feed_max_mm_s)
    return r


#: Rows screened out of a solve (bounds set to +-inf) when the warm start uses less
#: than this fraction of their limit; re-added when the solution violates them.
_SCREENED = ("vx", "vy", "ax", "ay", "jx", "jy", "monotone", "feed")


def _screen(nlp: WindowNlp, w0: np.ndarray, p: np.ndarray, opt: NlpOptions,
            has_feed_limit: bool) -> np.ndarray:
    """Rows of ``g`` to keep in a solve: the limits the warm start comes near."""
    keep = np.ones(nlp.lbg.size, dtype=bool)
    if opt.screen_ratio <= 0:
        return keep
    g0 = np.asarray(nlp.g_function(w0, p)).ravel()
    for name in _SCREENED:
        sl = nlp.g_slice(name)
        if name == "monotone":
            keep[sl] = g0[sl] < opt.screen_ratio  # slow samples only
        elif name == "feed" and not has_feed_limit:
            keep[sl] = False
        else:
            keep[sl] = np.abs(g0[sl]) > opt.screen_ratio
    return keep


def _solve_screened(nlp: WindowNlp, x0: np.ndarray, p: np.ndarray, lbx: np.ndarray,
                    ubx: np.ndarray, keep: np.ndarray, lam: tuple[Any, Any] | None = None,
                    rounds: int = 3) -> tuple[dict[str, Any], str, int, float, np.ndarray]:
    """IPOPT on the kept rows; rows the solution violates are added and it re-solves (warm).

    Returns the solution, status, iterations, the violation over *all* rows and
    the final row mask.
    """
    it = 0
    keep = keep.copy()
    for _ in range(rounds):
        lbg = np.where(keep, nlp.lbg, -np.inf)
        ubg = np.where(keep, nlp.ubg, np.inf)
        kw: dict[str, Any] = {}
        if lam is not None:
            kw = {"lam_x0": lam[0], "lam_g0": lam[1]}
        sol = nlp.solver(x0=x0, p=p, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg, **kw)
        st = nlp.solver.stats()
        ret = str(st.get("return_status", "unknown"))
        it += int(st.get("iter_count", 0))
        g = np.asarray(sol["g"]).ravel()
        over = np.maximum(nlp.lbg - g, g - nlp.ubg)
        viol = float(max(over.max(), 0.0))
        missed = (~keep) & (over > -0.02 * (nlp.ubg - nlp.lbg).clip(max=2.0))
        if not missed.any():
            return sol, ret, it, viol, keep
        keep |= missed
        x0 = np.asarray(sol["x"]).ravel()
        lam = (sol["lam_x"], sol["lam_g"])
    return sol, ret, it, viol, keep


def _demands(curve: Any, s_mm: np.ndarray, T: float) -> np.ndarray:
    """Axis velocity demands (backward differences on the true curve) at ``s_mm[1:]``, (n, 2)."""
    s = np.clip(s_mm, 0.0, float(curve.length))
    pos = np.asarray(curve(curve.arc_length.u_of_s(s)), dtype=float)[:, :2]
    return np.diff(pos, axis=0) / T


def solve_feedrate(
    curve: Any,
    limits: MachineLimits,
    *,
    warm_start: TimedProfile,
    controllable: Any = None,
    model: Any = None,
    tolerance_mm: float | None = None,
    margin_mm: float = 0.0,
    time_limit_s: float | None = None,
    options: NlpOptions = NlpOptions(),  # noqa: B008  (frozen, immutable default)
) -> NlpSolution:
    """Fastest rest-to-rest profile along ``curve`` under the limits (and contour bound).

    Parameters
    ----------
    curve : optimizer.nurbs.Nurbs
        2-D cutting segment.
    limits : MachineLimits
        Per-axis velocity, acceleration, jerk limits and an optional feed limit.
    warm_start : TimedProfile
        The feasible reference (the pipeline's first pass): its sampled setpoints
        must respect ``limits`` (and, with a model, the contour bound); it is the
        warm start, the terminal pin of every window and the fallback. Its
        sample period is the NLP's.
    controllable : KinematicBaseline, optional
        toppra's baseline; its profile bounds how far a window can get (and so
        how ambitious a pin is tried). Computed when omitted.
    model : MachineModel, optional
        NARX models (``.x``, ``.y``); with ``tolerance_mm`` adds the contour bound.
    tolerance_mm : float, optional
        Contour tolerance, mm.
    margin_mm : float
        Kept below the tolerance (model prediction error), mm.
    time_limit_s : float, optional
        Wall-clock budget, s. When it runs out the rest of the path follows the
        reference (status ``TIME_LIMIT``, with a complete feasible profile).
    options : NlpOptions

    Returns
    -------
    NlpSolution
    """
    t_start = time.perf_counter()
    deadline = None if time_limit_s is None else t_start + float(time_limit_s)
    T = float(warm_start.sample_period_s)
    L = float(curve.length)
    if controllable is None:
        from optimizer.baseline import kinematic_baseline

        controllable = kinematic_baseline(curve, limits, sample_period_s=T)
    timing = _Timing(controllable.profile)
    opt = options
    M = opt.block_samples
    B = opt.horizon_samples // M
    N = B * M
    C = opt.commit_samples
    n_int = opt.geometry_intervals or max(256, 4 * opt.horizon_samples)
    contour_spec = None
    bound_mm = None
    if model is not None and tolerance_mm is not None:
        bound_mm = float(tolerance_mm) - float(margin_mm)
        if bound_mm <= 0:
            raise ValueError(f"tolerance_mm - margin_mm must be > 0, got {bound_mm}")
        try:
            from optimizer.nlp_contour import contour_spec_for
        except ImportError:
            return NlpSolution(
                NlpStatus.SOLVER_FAILED, None, time.perf_counter() - t_start, 0, 0,
                message="the contour-constrained NLP (optimizer.nlp_contour) is not "
                        "implemented yet; only the kinematic (model=None) NLP is available")
        contour_spec = contour_spec_for(model, opt.node_samples, M)
    n_pin = opt.pin_table or N
    spec = WindowSpec(B, M, n_int, n_pin, T, contour_spec, opt.jit, opt.cache_dir)
    t_build = time.perf_counter()
    nlp: WindowNlp = window_nlp(spec, _ipopt_options(opt))
    build_time = time.perf_counter() - t_build

    margin = 1.0 - opt.limit_margin
    lim = np.array([
        1.0 / (limits.x.v_max_mm_s * margin), 1.0 / (limits.y.v_max_mm_s * margin),
        1.0 / (limits.x.a_max_mm_s2 * margin), 1.0 / (limits.y.a_max_mm_s2 * margin),
        1.0 / (limits.x.jerk_max_mm_s3 * margin), 1.0 / (limits.y.jerk_max_mm_s3 * margin),
        0.0 if limits.feed_max_mm_s is None else 1.0 / (limits.feed_max_mm_s * margin),
    ])
    a_ref = max(a.a_max_mm_s2 for a in limits.axes)
    j_ref = max(a.jerk_max_mm_s3 for a in limits.axes)
    ref = _Reference(curve, warm_start, limits, M, opt.pin_slack)
    if ref.max_ratio > 1.0 + 1e-6:
        logger.warning("reference profile exceeds a limit (ratio %.6f): the fallback "
                       "inherits it", ref.max_ratio)
    K = max(1, min(opt.repair_blocks, B - 1 - C // M))

    hist = np.zeros(HISTORY + 1)  # global s of samples -3..0
    state = np.zeros(3)  # s, sd, sdd at sample 0 of the window
    committed: list[np.ndarray] = [np.zeros(1)]
    # the continuation: tail rows (exact states after each sample), block jerks of the
    # tail, then the reference from index m_tail + 1 on
    tail = np.empty((0, 3))
    tail_j = np.empty(0)
    m_tail = 0
    contour_state: list[np.ndarray] | None = None
    if contour_spec is not None:
        # the window NLP has the contour block and bound_mm is set whenever contour_spec is
        assert nlp.contour is not None
        # a run starts at rest with v[0] = 0 at sample 0 (predict_errors steps it too)
        contour_state, _ = nlp.contour.advance(nlp.contour.initial_state(), np.zeros((1, 2)))
    stats: list[WindowStats] = []
    status = NlpStatus.OK
    message = ""
    worst_slack = 0.0
    n_fallback = 0

    def commit_continuation(n: int) -> None:
        """Commit the next ``n`` samples of the continuation (tail, then reference)."""
        nonlocal tail, tail_j, m_tail, state
        k = min(n, tail.shape[0])
        parts = [tail[:k, 0]]
        if k:
            state = tail[k - 1].copy()
        tail, tail_j = tail[k:], tail_j[k // M:]
        if n > k:
            idx = np.arange(m_tail + 1, m_tail + 1 + n - k)
            parts.append(ref.at(idx))
            m_tail = int(idx[-1])
            state = ref.states(np.array([m_tail]))[0, :3]
        committed.append(np.concatenate(parts))

    while True:
        if tail.shape[0] == 0 and m_tail >= ref.n - 1:
            break  # at rest at the end
        if deadline is not None and time.perf_counter() > deadline:
            status, message = NlpStatus.TIME_LIMIT, ("time limit: the rest of the path "
                                                     "follows the reference")
            commit_continuation(tail.shape[0] + max(0, ref.n - 1 - m_tail))
            break
        t_win = time.perf_counter()
        s0 = float(state[0])
        s_lo = float(hist[0])
        n_t = tail.shape[0]
        m_cand = m_tail + (N - n_t)
        reach = 1.01 * (timing.reach(s0, N * T) - s0) + s0 + 1e-6
        m_hi = max(m_cand, ref.index_below(reach) + 1 if reach < L else ref.n + HISTORY)
        q0 = max(m_tail + M + HISTORY, m_cand - N // 4)
        q_hi = min(q0 + n_pin, m_hi)
        s_hi = float(ref.at(np.array([q_hi]))[0])
        span = max(s_hi - s_lo, 1e-6)
        geo = fit_window_geometry(curve, s_lo, s_lo + span * (1 + 1.0 / n_int), n_int)
        q = np.arange(q0, q0 + n_pin + 1)
        table = ref.states(q, -M * T)
        table[:, 0] -= s_lo
        s_scale = max(s_hi - s0, 1e-3)
        sd_scale = max(s_scale / (N * T), 1.0)
        params: dict[str, ArrayLike] = {
            "hist": hist - s_lo, "z0": state[1:], "cx": geo.flat(0), "cy": geo.flat(1),
            "h": geo.h_mm, "lim": lim, "pin": table.ravel(),
            "scale": [s_scale, sd_scale, a_ref, j_ref]}
        # warm start: the continuation (its own end is pin m_cand)
        st = ref.states(np.arange(m_tail + 1, m_cand + 1))
        rows = np.vstack([tail, st[:, :3]]) if n_t else st[:, :3]
        nodes = rows[M - 1::M].T  # (3, B)
        j_guess = np.diff(np.r_[state[2], nodes[2]]) / (M * T)
        if n_t:
            j_guess[: tail_j.size] = tail_j
        w0 = np.r_[(np.minimum(nodes[0], s_hi) - s_lo) / s_scale, nodes[1] / sd_scale,
                   nodes[2] / a_ref, j_guess / j_ref, float(m_cand - q0)]
        lbx = np.full(nlp.n_w, -np.inf)
        ubx = np.full(nlp.n_w, np.inf)
        lbx[:B] = (s0 - s_lo) / s_scale - 1e-9
        ubx[:B] = (s_hi - s_lo + 0.01 * span) / s_scale  # loose: a barrier at L makes a crawl
        lbx[B:2 * B] = 0.0
        lbx[4 * B], ubx[4 * B] = 0.0, float(q_hi - q0)
        if contour_spec is not None:
            assert nlp.contour is not None and contour_state is not None and bound_mm is not None
            u_guess = _demands(curve, np.r_[hist[-1], rows[:, 0]], T)
            cw0, clb, cub, cpar = nlp.contour.window_data(contour_state, bound_mm, u_guess)
            w0 = np.r_[w0, cw0]
            lbx[nlp.n_kin:] = clb
            ubx[nlp.n_kin:] = cub
            params["contour"] = cpar
        p = nlp.pack(params)
        cpu0 = time.process_time()
        keep = _screen(nlp, w0, p, opt, limits.feed_max_mm_s is not None)
        sol, ret, it, viol, keep = _solve_screened(nlp, w0, p, lbx, ubx, keep)
        cpu_solve = time.process_time() - cpu0
        st_ = nlp.solver.stats()
        w = np.asarray(sol["x"]).ravel()
        viol_x = float(np.max(np.r_[lbx - w, w - ubx, 0.0]))
        ok = ret in _OK_STATUSES or (viol <= 1e-7 and viol_x <= 1e-7)
        at_end = False
        mu = q0 + float(w[4 * B]) if ok else float("nan")
        if logger.isEnabledFor(logging.DEBUG):
            logger.debug("window %d: IPOPT CPU %.3f s, %d of %d rows, in functions %s",
                         len(stats), cpu_solve, int(keep.sum()), keep.size, {
                k: round(float(v), 3) for k, v in st_.items()
                if k.startswith(("t_proc_", "t_wall_")) and isinstance(v, float)})
        logger.debug("window %d: mu %.2f (cand %d, table %d..%d): %s, %d it, viol %.1e",
                     len(stats), mu, m_cand, q0, q_hi, ret, it, max(viol, viol_x))
        accepted = False
        if ok:
            jerk = w[3 * B:4 * B] * j_ref
            at_end = mu >= ref.n - 1 + HISTORY - 1e-6
            if at_end:
                jerk[B - 1] = 0.0
                jerk = _repair(state, jerk, B - 1, np.array([L, 0.0, 0.0]), K, M, T)
                rows = integrate_samples(state, jerk, M, T)
                # the interior point creeps towards rest at L: cut where it is near and
                # slow, and land with a short septic (jerk-continuous) stop
                landing = _landing(rows, np.repeat(jerk, M), L, opt, T,
                                   j_ref=min(a.jerk_max_mm_s3 for a in limits.axes),
                                   a_ref=min(a.a_max_mm_s2 for a in limits.axes))
                logger.debug("window %d: landing %s", len(stats),
                             None if landing is None else landing.shape[0])
                if landing is not None:
                    rows = landing
                k_end = int(np.flatnonzero(rows[:, 0] >= L - 1e-10)[0])
                rows = rows[: k_end + 1]
                rows[:, 0] = np.minimum(rows[:, 0], L)
                rows[-1] = (L, 0.0, 0.0)
                seg = rows[:, 0]
                n_commit = rows.shape[0]
                new_tail, new_tail_j, new_m = np.empty((0, 3)), np.empty(0), ref.n + HISTORY
            else:
                m = int(np.floor(mu + 1e-9))
                while m > m_tail + M + HISTORY and not ref.ok(m):
                    m -= 1
                if m != mu:
                    # re-solve with the pin on the integer sample m, warm (primal and dual)
                    lbx[4 * B] = ubx[4 * B] = float(m - q0)
                    w[4 * B] = float(m - q0)
                    sol, ret, it2, viol, keep = _solve_screened(
                        nlp, w, p, lbx, ubx, keep, lam=(sol["lam_x"], sol["lam_g"]))
                    it += it2
                    w = np.asarray(sol["x"]).ravel()
                    ok = ret in _OK_STATUSES or viol <= 1e-7
                    logger.debug("window %d: pinned at %d: %s, %d it", len(stats), m, ret, it2)
                    jerk = w[3 * B:4 * B] * j_ref
                pin = ref.states(np.array([m]), -M * T)[0]
                jerk[B - 1] = pin[3]
                jerk = _repair(state, jerk, B - 1, pin[:3], K, M, T)
                rows = integrate_samples(state, jerk, M, T)
                rows[N - 4:, 0] = ref.at(np.arange(m - 3, m + 1))  # exactly on the reference
                seg = rows[:C, 0]
                n_commit = C
                new_tail, new_tail_j, new_m = rows[C:], jerk[C // M:], m
            # a-posteriori check on the true curve: the committed samples, the new tail
            # and the seam onto the reference
            cont = np.r_[hist, rows[:, 0], ref.at(np.arange(new_m + 1, new_m + 1 + HISTORY))]
            rr = _ratios(curve, cont, T, limits)[HISTORY + 1:]
            worst = float(rr.max())
            if logger.isEnabledFor(logging.DEBUG):
                bad = np.flatnonzero(rr > 1.0 + opt.check_rtol)
                logger.debug("window %d: check worst %.4f at samples %s of %d (commit %d)",
                             len(stats), worst, bad[:5], rows.shape[0], n_commit)
                if bad.size:
                    k = int(np.argmax(rr)) + HISTORY + 1
                    logger.debug("  worst at s = %.4f mm, feed %.2f mm/s", cont[k],
                                 (cont[k] - cont[k - 1]) / T)
            accepted = ok and worst <= 1.0 + opt.check_rtol
            if at_end and accepted and rows.shape[0] >= n_t + ref.n - 1 - m_tail:
                # the solver's stop is slower than the continuation's: keep that
                logger.debug("window %d: end slower than the continuation", len(stats))
                accepted = False
                ret = "end slower than the reference"
            if not accepted:
                logger.info("window %d: a-posteriori limit ratio %.6f, rejected", len(stats),
                            worst)
        if not accepted:
            # The fallback: the continuation is feasible by the last window's check (or
            # is the reference itself): commit its next C samples.
            n_fallback += 1
            logger.info("window %d at s = %.3f mm: IPOPT %s, committing the continuation",
                        len(stats), s0, ret)
            n_fb = C if m_hi < ref.n - 1 else n_t + max(0, ref.n - 1 - m_tail)
            commit_continuation(n_fb)
            stats.append(WindowStats(len(stats), s0, n_fb, it, time.perf_counter() - t_win,
                                     f"fallback ({ret})"))
        else:
            committed.append(seg)
            state = rows[n_commit - 1].copy()
            tail, tail_j, m_tail = new_tail, new_tail_j, new_m
            slack = 0.0
            if contour_spec is not None:
                assert nlp.contour is not None
                slack = nlp.contour.slack(w)
                worst_slack = max(worst_slack, slack)
            stats.append(WindowStats(len(stats), s0, n_commit, it,
                                     time.perf_counter() - t_win, ret, slack))
        if contour_spec is not None:
            assert nlp.contour is not None and contour_state is not None
            # the NARX state after the committed samples (their true-curve demands)
            u_c = _demands(curve, np.r_[hist[-1], committed[-1]], T)
            contour_state, _ = nlp.contour.advance(contour_state, u_c)
        tail_s = np.concatenate(committed[-(HISTORY + 1):])[-(HISTORY + 1):]
        hist = np.r_[np.full(HISTORY + 1 - tail_s.size, tail_s[0]), tail_s]
        if state[0] >= L and tail.shape[0] == 0 and m_tail >= ref.n - 1:
            break

    solve_time = time.perf_counter() - t_start
    iters = sum(s.iterations for s in stats)
    s_all = np.concatenate(committed)
    s_all = np.r_[s_all, np.full(HISTORY, L)]
    # drop the trailing rest samples beyond HISTORY
    last_move = int(np.flatnonzero(s_all < L)[-1]) if np.any(s_all < L) else 0
    s_all = s_all[: last_move + 2 + HISTORY]
    profile = TimedProfile(T, np.minimum(s_all, L))
    out: dict[str, Any] = {"extra": {"fallback_windows": n_fallback,
                                     "reference_max_ratio": ref.max_ratio}}
    if n_fallback:
        message = (message + "; " if message else "") + \
            f"{n_fallback} window(s) followed the reference"
    if contour_spec is not None:
        from optimizer.contour import predict_errors

        assert bound_mm is not None
        pred = predict_errors(curve, profile, model)
        out.update({"predicted_ex_mm": pred.ex_mm, "predicted_ey_mm": pred.ey_mm,
                    "predicted_contour_mm": pred.contour_mm,
                    "max_contour_error_mm": pred.max_contour_error_mm})
        if worst_slack > 1e-4 * max(bound_mm, 1e-3):
            status = NlpStatus.INFEASIBLE
            out["min_achievable_contour_error_mm"] = bound_mm + worst_slack
            message = (f"contour tolerance {tolerance_mm} mm (bound {bound_mm} mm) not "
                       f"achievable: the model predicts at best {bound_mm + worst_slack:.4g} mm")
    return NlpSolution(status, profile, solve_time, len(stats), iters, tuple(stats),
                       build_time, message=message, **out)
