"""One receding-horizon window of the feedrate NLP, built once and solved many times.

Formulation (sample period ``T``, ``B`` blocks of ``M`` samples, ``N = B M``):

* decision variables (scaled): the path state ``z_b = (s, sd, sdd)`` at the
  start of blocks ``1..B`` and the path jerk ``j_b`` of blocks ``0..B-1``
  (piecewise constant); ``z_0`` is the committed state (a parameter);
* exact triple-integrator propagation per sample inside a block,
  ``s(t_b + iT) = s_b + iT sd_b + (iT)^2/2 sdd_b + (iT)^3/6 j_b``, and the
  continuity ``z_{b+1} = Phi_M z_b + Gamma_M j_b`` as linear equalities;
* per-axis positions ``x(s_k), y(s_k)`` from the window's piecewise quintics
  (:mod:`optimizer.nlp_geometry`), and their backward differences
  (velocity, acceleration, jerk, as :func:`optimizer.profile.axis_setpoints`)
  bounded at every sample, including the three committed samples before the
  window, so limits hold across window seams;
* ``0 <= (s_k - s_{k-1}) / T <= feed_max`` at every sample (monotone progress);
* terminal pin: the last block's start state and jerk equal those of the cubic
  through four consecutive samples ``m-3..m`` of a feasible reference profile,
  interpolated linearly in a continuous index ``mu`` (one more variable) over a
  table of consecutive ``m``; the driver rounds ``mu`` down and makes the end
  exact, so the window ends *on* the reference and the reference's later
  samples are a feasible continuation (the argument is in :mod:`optimizer.nlp`);
* optionally the NARX error recurrences of both axes and the contour-error
  bound (:mod:`optimizer.nlp_contour`), with one elastic slack ``gamma >= 0``
  so an unreachable tolerance yields the smallest achievable bound instead of
  an infeasible solve;
* cost: ``-mean_k(s_k) / s_scale`` (progress) ``+ rho mean(j^2)`` (+ ``W gamma``).

Everything that changes between windows and paths (geometry coefficients,
history, initial state, limits, terminal pin, scales, tolerance) is a
parameter of one ``nlpsol``; :func:`window_nlp` caches the built solver per
:class:`WindowSpec`.
"""

from __future__ import annotations

import collections
import hashlib
import logging
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike

from optimizer.nlp_geometry import DEGREE, piecewise_poly

__all__ = ["WindowNlp", "WindowSpec", "window_nlp"]

logger = logging.getLogger(__name__)

#: Number of committed samples before the window that the differences reach back to.
HISTORY = 3
#: Number of limit entries in the parameter vector (1/v, 1/a, 1/j per axis and 1/feed).
_N_LIM = 7


@dataclass(frozen=True)
class WindowSpec:
    """Everything that fixes the shape of one window NLP (the cache key).

    Parameters
    ----------
    n_blocks : int
        Jerk blocks per window ``B``.
    block_samples : int
        Samples per block ``M``.
    n_intervals : int
        Geometry pieces per window.
    n_pin : int
        Intervals of the terminal pin table (consecutive reference samples).
    sample_period_s : float
        ``T``, s.
    contour : object, optional
        A hashable :class:`optimizer.nlp_contour.ContourSpec` (NARX steps,
        shooting interval); ``None`` for the kinematic NLP.
    jit : bool
        Compile the NLP functions with gcc (cached under ``cache_dir``).
    cache_dir : str, optional
        Where compiled solvers are kept (``jit`` only).
    """

    n_blocks: int
    block_samples: int
    n_intervals: int
    n_pin: int
    sample_period_s: float
    contour: Any = None
    jit: bool = False
    cache_dir: str | None = None

    @property
    def n_samples(self) -> int:
        return self.n_blocks * self.block_samples


class WindowNlp:
    """The built window NLP: symbolic layout, ``nlpsol`` and the parameter packing.

    Use :func:`window_nlp` (cached) rather than the constructor.
    """

    def __init__(self, spec: WindowSpec, ipopt_options: tuple[tuple[str, Any], ...]) -> None:
        t0 = time.perf_counter()
        self.spec = spec
        B, M, T = spec.n_blocks, spec.block_samples, spec.sample_period_s
        N = B * M
        nc = spec.n_intervals * (DEGREE + 1)
        contour_cls = None
        n_cvar = n_cpar = 0
        if spec.contour is not None:
            from optimizer.nlp_contour import ContourBlock

            contour_cls = ContourBlock
            n_cvar, n_cpar = ContourBlock.sizes(spec.contour, N)
        layout = [("hist", HISTORY + 1), ("z0", 2), ("cx", nc), ("cy", nc), ("h", 1),
                  ("lim", _N_LIM), ("pin", 4 * (spec.n_pin + 1)), ("scale", 4),
                  ("contour", n_cpar)]
        self._p_parts: dict[str, tuple[int, int]] = {}
        off = 0
        for name, n in layout:
            self._p_parts[name] = (off, n)
            off += n
        self.n_params = off
        p = ca.MX.sym("p", self.n_params)

        def par(name: str) -> ca.MX:
            start, n = self._p_parts[name]
            return p[start:start + n]

        p_hist, p_z0, p_cx, p_cy = par("hist"), par("z0"), par("cx"), par("cy")
        p_h, p_lim, p_pin, p_scale = par("h"), par("lim"), par("pin"), par("scale")
        # decision variables, scaled; layout: [s_1..s_B, sd_1..sd_B, sdd_1..sdd_B, j_0..j_{B-1}]
        self.n_kin = 4 * B + 1  # ... and the pin index mu (last)
        self.n_w = self.n_kin + n_cvar
        w = ca.MX.sym("w", self.n_w)
        wz = ca.reshape(w[:3 * B], B, 3).T
        wj = w[3 * B:4 * B].T
        s_sc, sd_sc, sdd_sc, j_sc = p_scale[0], p_scale[1], p_scale[2], p_scale[3]
        s_n = s_sc * wz[0, :]
        sd_n = sd_sc * wz[1, :]
        sdd_n = sdd_sc * wz[2, :]
        jb = j_sc * wj
        s_b = ca.horzcat(p_hist[HISTORY], s_n[:, :-1])
        sd_b = ca.horzcat(p_z0[0], sd_n[:, :-1])
        sdd_b = ca.horzcat(p_z0[1], sdd_n[:, :-1])
        j_prev = ca.horzcat(ca.MX(1, 1), jb[:, :-1])

        # Each block's stencil: samples i = -3..M from its own node (z_b, j_b, j_{b-1}),
        # so every backward difference depends on one node only (well conditioned).
        def poly(t: np.ndarray, jerk: ca.MX) -> ca.MX:
            t = t[:, None]
            return (ca.repmat(s_b, t.size, 1) + ca.mtimes(t, sd_b) + ca.mtimes(t**2 / 2, sdd_b)
                    + ca.mtimes(t**3 / 6, jerk))

        t_pos = T * np.arange(0, M + 1, dtype=float)
        t_neg = T * np.arange(-HISTORY, 0, dtype=float)
        s_pos = poly(t_pos, jb)  # (M + 1, B)
        s_neg = poly(t_neg, j_prev)  # (3, B)
        col0 = ca.vertcat(p_hist, s_pos[1:, 0])
        s_st = ca.horzcat(col0, ca.vertcat(s_neg, s_pos)[:, 1:])  # (M + 4, B)
        tm = t_pos[-1]
        sd_end = sd_b + tm * sdd_b + tm**2 / 2 * jb
        sdd_end = sdd_b + tm * jb
        s_k = ca.vec(s_pos[1:, :])  # samples 1..N
        ti = t_pos[1:, None]
        sd_mat = ca.repmat(sd_b, M, 1) + ca.mtimes(ti, sdd_b) + ca.mtimes(ti**2 / 2, jb)
        sdd_mat = ca.repmat(sdd_b, M, 1) + ca.mtimes(ti, jb)

        g_parts: list[ca.MX] = []
        lbg: list[np.ndarray] = []
        ubg: list[np.ndarray] = []

        def con(expr: ca.MX, lo: float | np.ndarray, hi: float | np.ndarray, name: str) -> None:
            n = expr.numel()
            g_parts.append(ca.vec(expr))
            lbg.append(np.broadcast_to(np.asarray(lo, dtype=float), (n,)).copy())
            ubg.append(np.broadcast_to(np.asarray(hi, dtype=float), (n,)).copy())
            self._g_names.append((name, n))

        self._g_names: list[tuple[str, int]] = []
        # continuity (scaled)
        con((s_n - s_pos[M, :]) / s_sc, 0.0, 0.0, "cont_s")
        con((sd_n - sd_end) / sd_sc, 0.0, 0.0, "cont_sd")
        con((sdd_n - sdd_end) / sdd_sc, 0.0, 0.0, "cont_sdd")

        ds = s_st[HISTORY + 1:, :] - s_st[HISTORY:-1, :]
        con(ds / (T * sd_sc), -1e-9, np.inf, "monotone")
        con(ds * (p_lim[6] / T), -np.inf, 1.0, "feed")
        n_st = M + HISTORY + 1
        xn = ca.vec(s_st) / p_h
        pos = [ca.reshape(piecewise_poly(c, xn, spec.n_intervals), n_st, B) for c in (p_cx, p_cy)]
        self._pos_fn = ca.Function("pos", [w, p], [ca.horzcat(*[ca.vec(x) for x in pos])])
        vel_axes = []
        for a, x in enumerate(pos):
            v = (x[1:, :] - x[:-1, :]) / T  # i = -2..M
            acc = (v[1:, :] - v[:-1, :]) / T  # i = -1..M
            jerk = (acc[1:, :] - acc[:-1, :]) / T  # i = 0..M
            vel_axes.append(ca.vec(v[HISTORY:, :]))  # samples 1..N
            con(v[HISTORY:, :] * p_lim[a], -1.0, 1.0, f"v{'xy'[a]}")
            con(acc[HISTORY - 1:, :] * p_lim[2 + a], -1.0, 1.0, f"a{'xy'[a]}")
            con(jerk[HISTORY - 2:, :] * p_lim[4 + a], -1.0, 1.0, f"j{'xy'[a]}")

        # terminal pin: the last block is the reference's cubic through its samples
        # m-3..m (block-start state and jerk, relative to s_lo), linearly interpolated in a
        # continuous index mu in [0, n_pin] over a table of consecutive m; the driver
        # rounds mu down to an integer and makes the end exact (module docstring of
        # optimizer.nlp).
        mu = w[4 * B]
        i_mu = ca.fmin(ca.fmax(ca.floor(mu), 0), spec.n_pin - 1)
        f_mu = mu - i_mu
        end_state = [s_b[0, B - 1], sd_b[0, B - 1], sdd_b[0, B - 1], jb[0, B - 1]]
        for c, (name, sc) in enumerate(zip(("s", "sd", "sdd", "j"), (s_sc, sd_sc, sdd_sc, j_sc),
                                           strict=True)):
            lo_v = p_pin.get_nz(False, 4 * i_mu + c)
            hi_v = p_pin.get_nz(False, 4 * i_mu + 4 + c)
            con((end_state[c] - lo_v - f_mu * (hi_v - lo_v)) / sc, 0.0, 0.0, f"pin_{name}")

        progress = ca.sum1(s_k) / (N * s_sc)
        cost = -progress + 1e-6 * ca.sumsqr(wj) / B

        self.contour = None
        if contour_cls is not None:
            blk = contour_cls(spec.contour, N, T, w[self.n_kin:], par("contour"), s_k / p_h,
                              p_cx, p_cy, p_h, spec.n_intervals, vel_axes)
            self.contour = blk
            for expr, lo, hi, name in blk.constraints():
                con(expr, lo, hi, name)
            cost = cost + blk.cost()
            self._err_fn = ca.Function("errors", [w, p], [blk.sample_outputs()])

        g = ca.vertcat(*g_parts)
        self.lbg = np.concatenate(lbg)
        self.ubg = np.concatenate(ubg)
        self._g_offsets = {}
        off = 0
        for name, n in self._g_names:
            self._g_offsets[name] = (off, n)
            off += n
        opts: dict[str, Any] = {"ipopt": dict(ipopt_options), "print_time": False,
                                "error_on_fail": False}
        nlp = {"x": w, "p": p, "f": cost, "g": g}
        self.solver = self._make_solver(nlp, opts)
        #: ``g(w, p)`` without the solver (to screen rows from a warm start)
        self.g_function = ca.Function("g", [w, p], [g])
        self._sample_fn = ca.Function("samples", [w, p], [s_k, ca.vec(sd_mat), ca.vec(sdd_mat)])
        self.build_time_s = time.perf_counter() - t0
        logger.info("built window NLP %s: %d variables, %d constraints in %.2f s",
                    spec, self.n_w, g.numel(), self.build_time_s)

    def _make_solver(self, nlp: dict[str, ca.MX], opts: dict[str, Any]) -> ca.Function:
        spec = self.spec
        if not spec.jit:
            return ca.nlpsol("window", "ipopt", nlp, opts)
        # Generate C for the NLP's functions once and keep the shared library.
        cache = Path(spec.cache_dir or Path.home() / ".cache" / "contourfeed" / "nlp")
        cache.mkdir(parents=True, exist_ok=True)
        key = hashlib.sha1(repr((spec, _FORMULATION_VERSION)).encode()).hexdigest()[:16]
        lib = cache / f"window_{key}.so"
        if not lib.exists():
            t0 = time.perf_counter()
            base = ca.nlpsol("window_gen", "ipopt", nlp, opts)
            src = cache / f"window_{key}.c"
            cwd = Path.cwd()
            import os
            import subprocess

            os.chdir(cache)
            try:
                base.generate_dependencies(src.name)
            finally:
                os.chdir(cwd)
            tmp = cache / f"window_{key}.{os.getpid()}.so"
            subprocess.run(["gcc", "-O1", "-fPIC", "-shared", str(src), "-o", str(tmp)],
                           check=True, capture_output=True)
            tmp.replace(lib)
            logger.info("compiled window NLP in %.1f s -> %s", time.perf_counter() - t0, lib)
        return ca.nlpsol("window", "ipopt", str(lib), opts)

    # -- parameter packing -------------------------------------------------
    def pack(self, values: Mapping[str, ArrayLike]) -> np.ndarray:
        p = np.zeros(self.n_params)
        for name, (start, n) in self._p_parts.items():
            if n == 0:
                continue
            v = np.asarray(values[name], dtype=float).ravel()
            if v.size != n:
                raise ValueError(f"parameter {name}: expected {n} values, got {v.size}")
            p[start:start + n] = v
        return p

    def g_slice(self, name: str) -> slice:
        off, n = self._g_offsets[name]
        return slice(off, off + n)

    def samples(self, w: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, ...]:
        """Local ``s, sd, sdd`` at samples ``1..N`` of a solution."""
        out = self._sample_fn(w, p)
        return tuple(np.asarray(o).ravel() for o in out)

    def positions(self, w: np.ndarray, p: np.ndarray) -> np.ndarray:
        """Window-piece positions of every block stencil (samples -3..M of each block), relative
        to the origin, shape ((M + 4) * B, 2)."""
        return np.asarray(self._pos_fn(w, p))

    def errors(self, w: np.ndarray, p: np.ndarray) -> np.ndarray:
        """Predicted ``(ex, ey, eps)`` at samples ``1..N``, shape (N, 3) (contour NLP only)."""
        return np.asarray(self._err_fn(w, p))


_FORMULATION_VERSION = 2


_THREAD_CACHE = threading.local()
_CACHE_SIZE = 8
#: Key of the per-thread solver cache: the spec and the IPOPT options.
_SolverKey = tuple[WindowSpec, tuple[tuple[str, Any], ...]]


def window_nlp(spec: WindowSpec, ipopt_options: tuple[tuple[str, Any], ...]) -> WindowNlp:
    """The built window NLP for ``spec`` (one per spec, option set and thread, cached).

    CasADi functions keep their work memory in the object, so one solver must
    not be called from two threads at once (it crashes the process): each
    thread of a pool gets its own solvers, built once and reused.
    """
    cache: collections.OrderedDict[_SolverKey, WindowNlp] | None = getattr(
        _THREAD_CACHE, "solvers", None)
    if cache is None:
        cache = _THREAD_CACHE.solvers = collections.OrderedDict()
    key = (spec, ipopt_options)
    nlp = cache.get(key)
    if nlp is None:
        nlp = cache[key] = WindowNlp(spec, ipopt_options)
        while len(cache) > _CACHE_SIZE:
            cache.popitem(last=False)
    else:
        cache.move_to_end(key)
    return nlp


def block_matrices(block_samples: int, sample_period_s: float) -> tuple[np.ndarray, np.ndarray]:
    """``Phi, Gamma`` of the exact triple integrator over one block (``z' = Phi z + Gamma j``)."""
    tau = block_samples * sample_period_s
    phi = np.array([[1.0, tau, tau**2 / 2], [0.0, 1.0, tau], [0.0, 0.0, 1.0]])
    gam = np.array([tau**3 / 6, tau**2 / 2, tau])
    return phi, gam


def integrate_samples(
    z0: np.ndarray, jerk: np.ndarray, block_samples: int, sample_period_s: float
) -> np.ndarray:
    """Exact per-sample states of piecewise-constant jerk, shape (len(jerk) * M, 3).

    Row ``k`` is the state after ``k + 1`` samples from ``z0 = (s, sd, sdd)``.
    Each block restarts from the exact block-end state (float64 closed form).
    """
    M, T = block_samples, sample_period_s
    ti = T * np.arange(1, M + 1, dtype=float)
    out = np.empty((len(jerk) * M, 3))
    s, sd, sdd = (float(v) for v in z0)
    for b, j in enumerate(np.asarray(jerk, dtype=float)):
        rows = out[b * M:(b + 1) * M]
        rows[:, 0] = s + ti * sd + ti**2 / 2 * sdd + ti**3 / 6 * j
        rows[:, 1] = sd + ti * sdd + ti**2 / 2 * j
        rows[:, 2] = sdd + ti * j
        s, sd, sdd = rows[-1]
    return out
