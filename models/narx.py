"""NARX following-error model of one axis: torch module and estimator.

The model predicts the following error ``y`` (mm) of one axis from its velocity
demand ``u`` (mm/s), both sampled at the command period (250 us):

.. math::

    y[k] = W_2 \\tanh\\big(W_1 \\varphi[k] + b_1\\big) + b_2,\\qquad
    \\varphi[k] = \\big(u[k - d]\\big)_{d \\in D_u} \\cup \\big(y[k - f]\\big)_{f \\in D_y},

in normalized units ``u_n = (u - u_mean) / u_std``, ``y_n = (y - y_mean) / y_std``.
The defaults are the paper's architecture (5 input delays, 4 feedback delays,
6 tanh neurons, linear output: 67 weights). We use input delays ``0..4``
(the demand at ``k`` is known when ``e[k]`` is predicted: the interpolator
sends it before the axis moves); ``1..5`` is compared in docs/BENCHMARKS.md ("NARX models").

History conventions (shared with :mod:`models.narx_fast` and
:mod:`models.linear_arx`): inputs before ``k = 0`` are zero (a run starts at
rest); in :meth:`NarxRegressor.simulate`, ``y_init`` are the known errors at
``k = 0 .. max_fb - 1`` and the free run starts at ``k = max_fb``; without it
the past is at rest and the free run starts at ``k = 0``.

Examples
--------
>>> import numpy as np
>>> from models.narx import NarxRegressor
>>> rng = np.random.default_rng(0)
>>> u = np.convolve(rng.normal(size=3000), np.ones(50) / 50, mode="same") * 100
>>> y = np.convolve(u, np.full(20, 5e-4), mode="full")[:3000]
>>> m = NarxRegressor(series_parallel_epochs=30, parallel_epochs=10, random_state=0,
...                   progress=False).fit(u[:2000], y[:2000], u[2000:], y[2000:])
>>> m.simulate(u[2000:], y[2000:2004]).shape
(1000,)
"""

from __future__ import annotations

import logging
import time
from typing import Any

import numpy as np
from numpy.typing import NDArray
from threadpoolctl import threadpool_limits

from models.narx_fast import FastNarx, n_params
from models.narx_training import (
    StageResult,
    build_regressors,
    closed_loop_residual_fns,
    levenberg_marquardt_br,
    series_parallel_residual_fns,
    window_starts,
)

__all__ = ["NarxRegressor", "free_run_mse"]  # (NarxNet, simulate_torch: models.narx_torch)


def __getattr__(name: str) -> Any:
    # torch (about 1 s to import) is needed to train, export or save a model, not to
    # predict with one: its module is imported on first use (PEP 562).
    if name in ("NarxNet", "simulate_torch"):
        from models import narx_torch

        return getattr(narx_torch, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

logger = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]


#: Initial velocity features (center, width), mm/s, of the hidden neurons past
#: the first in the linear start: a sharp and a soft reversal step, the
#: Stribeck region on both sides, and a high-speed droop.
_FRICTION_FEATURES: tuple[tuple[float, float], ...] = (
    (0.0, 2.0), (0.0, 20.0), (15.0, 10.0), (-15.0, 10.0), (0.0, 800.0))


def _as_series(a: Any, name: str) -> FloatArray:
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim != 1:
        raise ValueError(f"{name} must be one-dimensional, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or infinite values")
    return arr


def free_run_mse(y_true_mm: FloatArray, y_sim_mm: FloatArray, n_skip: int) -> float:
    """Mean squared free-run error, mm^2, over samples ``n_skip ..`` (the given history)."""
    d = np.asarray(y_sim_mm)[n_skip:] - np.asarray(y_true_mm)[n_skip:]
    return float(np.mean(d * d))


class NarxRegressor:
    """NARX following-error model of one axis, trained as the paper does it, faster.

    Parameters
    ----------
    input_delays : tuple of int
        Delays ``d >= 0`` of the velocity demand in the regressor, samples.
    feedback_delays : tuple of int
        Delays ``f >= 1`` of the fed-back following error, samples.
    hidden_size : int
        Number of tanh neurons.
    series_parallel_epochs : int
        Maximum Levenberg-Marquardt iterations of the teacher-forced stage
        (the paper: 2000 ``trainbr`` epochs).
    parallel_epochs : int
        Maximum iterations of the closed-loop stage (the paper: 4000).
    window_lengths : tuple of int
        Curriculum of the closed-loop stage: free-run window lengths, samples,
        trained one after the other (short windows first, where the
        teacher-forced weights are still accurate, then longer ones), each for
        at most ``parallel_epochs`` epochs.
    window_overlap : int
        Each training sample lies in this many windows (stride
        ``length // window_overlap``).
    parallel_init : {"best", "series_parallel", "linear"}
        Start of the closed-loop stage: the teacher-forced weights (the
        paper), the least-squares ARX embedded in the network (one neuron in
        its linear range), or whichever of the two has the lower validation
        free-run MSE.
    bayesian : bool
        Bayesian regularization of both stages (``trainbr``); else plain LM.
    patience : int
        Early stopping: epochs without a better validation score.
    n_threads : int
        ``torch.set_num_threads`` while fitting; BLAS
        runs single-threaded while fitting and the numba kernels are serial.
    progress : bool
        tqdm progress bars on stderr.
    random_state : int, optional
        Seed of the initial weights.

    Attributes
    ----------
    theta_ : ndarray
        The trained weights (normalized units), torch's parameter order.
    module_ : models.narx_torch.NarxNet
        The same weights as a torch module, built on first use (torch is imported
        only then: prediction runs on ``fast_``).
    u_mean_, u_std_, y_mean_, y_std_ : float
        Normalization, mm/s and mm.
    fast_ : FastNarx
        The network with normalization folded in, for numba simulation.
    stages_ : dict of str to StageResult
        ``"series_parallel"`` and ``"parallel"`` training records.
    metrics_ : dict of str to float
        Validation MSEs, mm^2 (``free_run_mse``, ``series_parallel_free_run_mse``,
        ``one_step_mse``) when validation data was given.
    series_parallel_theta_ : ndarray
        Weights after the teacher-forced stage alone.
    training_time_s_ : float
    """

    kind = "narx"

    def __init__(
        self,
        input_delays: tuple[int, ...] = (0, 1, 2, 3, 4),
        feedback_delays: tuple[int, ...] = (1, 2, 3, 4),
        hidden_size: int = 6,
        *,
        series_parallel_epochs: int = 200,
        parallel_epochs: int = 200,
        window_lengths: tuple[int, ...] = (2000,),
        window_overlap: int = 2,
        parallel_init: str = "best",
        bayesian: bool = True,
        patience: int = 15,
        n_threads: int = 2,
        progress: bool = True,
        random_state: int | None = None,
    ) -> None:
        self.input_delays = input_delays
        self.feedback_delays = feedback_delays
        self.hidden_size = hidden_size
        self.series_parallel_epochs = series_parallel_epochs
        self.parallel_epochs = parallel_epochs
        self.window_lengths = window_lengths
        self.window_overlap = window_overlap
        self.parallel_init = parallel_init
        self.bayesian = bayesian
        self.patience = patience
        self.n_threads = n_threads
        self.progress = progress
        self.random_state = random_state

    # ------------------------------------------------------------------ helpers
    def get_params(self) -> dict[str, Any]:
        """Hyperparameters as given to ``__init__`` (JSON-ready)."""
        return {
            "input_delays": list(self.input_delays),
            "feedback_delays": list(self.feedback_delays),
            "hidden_size": self.hidden_size,
            "series_parallel_epochs": self.series_parallel_epochs,
            "parallel_epochs": self.parallel_epochs,
            "window_lengths": list(self.window_lengths),
            "window_overlap": self.window_overlap,
            "parallel_init": self.parallel_init,
            "bayesian": self.bayesian,
            "patience": self.patience,
            "n_threads": self.n_threads,
            "progress": self.progress,
            "random_state": self.random_state,
        }

    @property
    def max_input_delay(self) -> int:
        return max(self.input_delays) if self.input_delays else 0

    @property
    def max_feedback_delay(self) -> int:
        return max(self.feedback_delays) if self.feedback_delays else 0

    @property
    def max_delay(self) -> int:
        return max(self.max_input_delay, self.max_feedback_delay)

    @property
    def n_regressors(self) -> int:
        return len(self.input_delays) + len(self.feedback_delays)

    @property
    def n_params(self) -> int:
        """Number of weights (67 for the defaults)."""
        return n_params(self.n_regressors, self.hidden_size)

    def _check_hyper(self) -> None:
        if len(self.feedback_delays) == 0 or min(self.feedback_delays) < 1:
            raise ValueError("feedback_delays must be non-empty and all >= 1")
        if len(self.input_delays) == 0 or min(self.input_delays) < 0:
            raise ValueError("input_delays must be non-empty and all >= 0")
        if len(set(self.input_delays)) != len(self.input_delays) or len(
            set(self.feedback_delays)
        ) != len(self.feedback_delays):
            raise ValueError("delays must be distinct")
        if self.hidden_size < 1:
            raise ValueError("hidden_size must be >= 1")

    def _check_fitted(self) -> None:
        if not hasattr(self, "theta_"):
            raise RuntimeError("NarxRegressor is not fitted; call fit() or load a model")

    def _theta(self) -> FloatArray:
        module = self.__dict__.get("_module")
        return self.theta_ if module is None else module.get_flat()

    def __getstate__(self) -> dict[str, Any]:
        # the weights as ``theta_`` (edits made through ``module_`` kept), no torch module:
        # unpickling needs no torch
        state = self.__dict__.copy()
        module = state.pop("_module", None)
        if module is not None:
            state["theta_"] = module.get_flat()
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        old = state.pop("module_", None)  # a pickle from before ``module_`` was built lazily
        if old is not None and "theta_" not in state:
            state["theta_"] = old.get_flat()
        self.__dict__.update(state)

    def _set_theta(self, theta: FloatArray) -> None:
        self.theta_ = np.array(theta, dtype=np.float64)
        self.__dict__.pop("_module", None)
        self._refresh_fast()

    @property
    def module_(self) -> Any:
        """The weights as a torch module (:class:`models.narx_torch.NarxNet`), built on
        first use: prediction runs on :attr:`fast_` and needs no torch."""
        module = self.__dict__.get("_module")
        if module is None:
            if not hasattr(self, "theta_"):
                raise AttributeError("module_")
            from models.narx_torch import NarxNet

            module = NarxNet(self.n_regressors, self.hidden_size)
            module.set_flat(self.theta_)
            self.__dict__["_module"] = module
        return module

    def _initial_theta(self, rng: np.random.Generator) -> FloatArray:
        # Nguyen-Widrow-like: hidden units spread over the normalized input range,
        # small output weights so the start is a gentle, stable map.
        n_reg, h = self.n_regressors, self.hidden_size
        w1 = rng.normal(size=(h, n_reg)) / np.sqrt(n_reg)
        b1 = rng.uniform(-1.0, 1.0, size=h)
        w2 = rng.normal(size=h) * 0.1
        return np.concatenate([w1.ravel(), b1, w2, [0.0]])

    def set_weights(
        self,
        theta: FloatArray,
        u_mean: float,
        u_std: float,
        y_mean: float,
        y_std: float,
    ) -> NarxRegressor:
        """Install weights and normalization (used by :mod:`models.artifacts`); returns self."""
        self._check_hyper()
        theta = np.asarray(theta, dtype=np.float64)
        if theta.shape != (self.n_params,):
            raise ValueError(f"theta must have shape ({self.n_params},), got {theta.shape}")
        self.u_mean_, self.u_std_ = float(u_mean), float(u_std)
        self.y_mean_, self.y_std_ = float(y_mean), float(y_std)
        self._set_theta(theta)
        return self

    def _refresh_fast(self) -> None:
        self.fast_ = FastNarx.from_normalized(
            self._theta(), tuple(self.input_delays), tuple(self.feedback_delays),
            self.hidden_size, self.u_mean_, self.u_std_, self.y_mean_, self.y_std_,
        )

    def _fast_for(self, theta: FloatArray) -> FastNarx:
        return FastNarx.from_normalized(
            theta, tuple(self.input_delays), tuple(self.feedback_delays), self.hidden_size,
            self.u_mean_, self.u_std_, self.y_mean_, self.y_std_,
        )

    # ------------------------------------------------------------------ API
    def fit(
        self,
        u: FloatArray,
        y: FloatArray,
        u_val: FloatArray | None = None,
        y_val: FloatArray | None = None,
    ) -> NarxRegressor:
        """Train on one axis: series-parallel LM-BR, then closed-loop LM-BR.

        Parameters
        ----------
        u : ndarray, shape (N,)
            Velocity demand of the training data, mm/s.
        y : ndarray, shape (N,)
            Measured following error, mm.
        u_val, y_val : ndarray, shape (M,), optional
            Validation data (the paper: the second half of the identification
            run). Both stages stop early on it; the closed-loop stage scores
            the free-run MSE over the whole validation sequence.

        Returns
        -------
        NarxRegressor
            ``self``.
        """
        self._check_hyper()
        u = _as_series(u, "u")
        y = _as_series(y, "y")
        if u.shape != y.shape:
            raise ValueError(f"u and y must have the same length, got {u.size} and {y.size}")
        has_val = u_val is not None and y_val is not None
        if has_val:
            u_val = _as_series(u_val, "u_val")
            y_val = _as_series(y_val, "y_val")
            if u_val.shape != y_val.shape:
                raise ValueError("u_val and y_val must have the same length")
        md = self.max_delay
        if u.size < max(10 * self.n_params, md + 10):
            raise ValueError(f"need at least {max(10 * self.n_params, md + 10)} training samples")
        rng = np.random.default_rng(self.random_state)
        t_start = time.perf_counter()
        import torch

        old_threads = torch.get_num_threads()
        torch.set_num_threads(max(1, int(self.n_threads)))
        try:
            # The normal matrices are (67, 67) reductions: one BLAS thread is as fast,
            # and OpenBLAS threads spin-wait (10-50x slower) on a loaded machine.
            with threadpool_limits(limits=1, user_api="blas"):
                self._fit(u, y, u_val if has_val else None, y_val if has_val else None, rng)
        finally:
            torch.set_num_threads(old_threads)
        self.training_time_s_ = time.perf_counter() - t_start
        return self

    def _fit(self, u: FloatArray, y: FloatArray, u_val: FloatArray | None,
             y_val: FloatArray | None, rng: np.random.Generator) -> None:
        self.u_mean_, self.u_std_ = float(u.mean()), float(u.std()) or 1.0
        self.y_mean_, self.y_std_ = float(y.mean()), float(y.std()) or 1.0
        un = (u - self.u_mean_) / self.u_std_
        yn = (y - self.y_mean_) / self.y_std_
        md, n_fb = self.max_delay, self.max_feedback_delay
        ind, fbd, h = tuple(self.input_delays), tuple(self.feedback_delays), self.hidden_size

        # validation scores (mm^2): one-step for stage 1, free run for stage 2
        sp_val_fn = fr_val_fn = None
        if u_val is not None and y_val is not None:
            uvn = (u_val - self.u_mean_) / self.u_std_
            yvn = (y_val - self.y_mean_) / self.y_std_
            phi_v, tgt_v = build_regressors(uvn, yvn, ind, fbd, md)
            _, r_only_v = series_parallel_residual_fns(phi_v, tgt_v, h)
            y_std2 = self.y_std_**2

            def sp_val_fn(theta: FloatArray) -> float:
                r = r_only_v(theta)
                return float(np.mean(r * r)) * y_std2

            def fr_val_fn(theta: FloatArray) -> float:
                sim = self._fast_for(theta)
                return free_run_mse(y_val, _simulate_fast(sim, u_val, y_val[:n_fb]), n_fb)

        # stage 1: series-parallel
        phi, tgt = build_regressors(un, yn, ind, fbd, md)
        rj, r_only = series_parallel_residual_fns(phi, tgt, h)
        theta0 = self._initial_theta(rng)
        sp = levenberg_marquardt_br(
            rj, r_only, theta0, epochs=self.series_parallel_epochs, bayesian=self.bayesian,
            val_fn=sp_val_fn, patience=self.patience, progress=self.progress,
            desc="series-parallel",
        )
        self.series_parallel_theta_ = sp.theta.copy()
        stages: dict[str, StageResult] = {"series_parallel": sp}
        theta = sp.theta

        # stage 2: parallel (closed loop) on overlapping windows, short to long
        if self.parallel_epochs > 0 and self.window_lengths:
            theta = self._parallel_start(u, y, sp.theta, fr_val_fn)
            for length in self.window_lengths:
                length = int(min(length, un.size - md))
                stride = max(1, length // max(1, int(self.window_overlap)))
                starts = window_starts(un.size, md, length, stride)
                rj2, r_only2 = closed_loop_residual_fns(un, yn, ind, fbd, h, starts, length)
                par = levenberg_marquardt_br(
                    rj2, r_only2, theta, epochs=self.parallel_epochs, bayesian=self.bayesian,
                    val_fn=fr_val_fn, patience=self.patience, progress=self.progress,
                    desc=f"parallel L={length}",
                )
                stages[f"parallel_{length}"] = par
                theta = par.theta
        self.stages_ = stages
        self._set_theta(theta)
        self.metrics_: dict[str, float] = {}
        if u_val is not None and y_val is not None and sp_val_fn is not None:
            assert fr_val_fn is not None
            self.metrics_ = {
                "free_run_mse_mm2": fr_val_fn(theta),
                "series_parallel_free_run_mse_mm2": fr_val_fn(self.series_parallel_theta_),
                "one_step_mse_mm2": sp_val_fn(theta),
                "series_parallel_one_step_mse_mm2": sp_val_fn(self.series_parallel_theta_),
            }
            # The worst case of the same free run (started from the measured
            # history): prediction errors have heavy tails at axis reversals, and
            # the optimizer's margin must cover them, not only the RMS.
            free = self.simulate(u_val, y_val[:n_fb])
            self.metrics_["free_run_max_abs_error_mm"] = float(np.abs(free - y_val).max())
        logger.info("NARX fitted: %s", self.metrics_)

    def _linear_theta(self, u: FloatArray, y: FloatArray) -> FloatArray:
        """The least-squares ARX written into the network: neuron 0 in its linear range.

        With ``u = u_std u_n + u_mean`` and ``y = y_std y_n + y_mean`` the ARX is
        ``y_n[k] = sum a_f y_n[k-f] + sum b_d (u_std / y_std) u_n[k-d] + c_n``;
        neuron 0 gets ``eps`` times these weights and output weight ``1 / eps``
        (``tanh(eps z) / eps = z + O(eps^2 z^3)``), the others output weight 0.
        """
        from models.linear_arx import ArxRegressor

        arx = ArxRegressor(tuple(self.input_delays), tuple(self.feedback_delays)).fit(u, y)
        ys, us, ym, um = self.y_std_, self.u_std_, self.y_mean_, self.u_mean_
        c_n = (ym * arx.a_.sum() + um * arx.b_.sum() + arx.c_ - ym) / ys
        lin = np.concatenate([arx.b_ * us / ys, arx.a_])
        rng = np.random.default_rng(0 if self.random_state is None else self.random_state + 1)
        base = self._initial_theta(rng)
        n_reg, h = self.n_regressors, self.hidden_size
        w1 = base[: h * n_reg].reshape(h, n_reg)
        b1 = base[h * n_reg : h * n_reg + h]
        # the other neurons start switched off (w2 = 0): any offset they added would
        # be integrated by the near-unit-root feedback of a 4 kHz error model. They
        # start as sigmoid features of the newest velocity demand at the speeds
        # where friction changes (Stribeck dip, Coulomb step at reversals), so the
        # first Gauss-Newton steps can weigh them in.
        w2 = np.zeros(h)
        j0 = int(np.argmin(self.input_delays))
        for i in range(1, h):
            center_mm_s, width_mm_s = _FRICTION_FEATURES[(i - 1) % len(_FRICTION_FEATURES)]
            w1[i] = 0.0
            w1[i, j0] = us / width_mm_s
            b1[i] = -(center_mm_s - um) / width_mm_s
        eps = 1e-4 / max(1.0, float(np.abs(lin).sum()))
        w1[0] = eps * lin
        b1[0] = 0.0
        w2[0] = 1.0 / eps
        return np.concatenate([w1.ravel(), b1, w2, [c_n]])

    def _parallel_start(self, u: FloatArray, y: FloatArray, theta_sp: FloatArray,
                        val_fn: Any) -> FloatArray:
        if self.parallel_init == "series_parallel":
            return theta_sp
        theta_lin = self._linear_theta(u, y)
        if self.parallel_init == "linear":
            return theta_lin
        if self.parallel_init != "best":
            raise ValueError("parallel_init must be 'best', 'series_parallel' or 'linear'")
        if val_fn is None:
            n_fb = self.max_feedback_delay

            def val_fn(theta: FloatArray) -> float:
                sim = self._fast_for(theta)
                return free_run_mse(y, _simulate_fast(sim, u, y[:n_fb]), n_fb)

        scores = {"series_parallel": val_fn(theta_sp), "linear": val_fn(theta_lin)}
        self.parallel_init_scores_ = scores
        logger.info("closed-loop start candidates (free-run MSE mm^2): %s", scores)
        return theta_sp if scores["series_parallel"] <= scores["linear"] else theta_lin

    def predict(self, u: FloatArray, y: FloatArray) -> FloatArray:
        """One-step-ahead (series-parallel) prediction from measured errors.

        Parameters
        ----------
        u : ndarray, shape (N,)
            Velocity demand, mm/s.
        y : ndarray, shape (N,)
            Measured following error, mm (history before ``k = 0`` is zero).

        Returns
        -------
        ndarray, shape (N,)
            ``yhat[k]`` from ``u[k - d]`` and the measured ``y[k - f]``, mm.
        """
        self._check_fitted()
        u = _as_series(u, "u")
        y = _as_series(y, "y")
        if u.shape != y.shape:
            raise ValueError("u and y must have the same length")
        return self.fast_.one_step(u, y)

    def simulate(self, u: FloatArray, y_init: FloatArray | None = None) -> FloatArray:
        """Free-run (parallel) simulation: the model's own outputs are fed back.

        Parameters
        ----------
        u : ndarray, shape (N,)
            Velocity demand, mm/s (zero before ``k = 0``).
        y_init : ndarray, shape (max(feedback_delays),), optional
            Known errors at ``k = 0 .. max_fb - 1``, mm, copied to the output;
            the free run starts after them. Without it the past is at rest.

        Returns
        -------
        ndarray, shape (N,)
            Predicted following error, mm.
        """
        self._check_fitted()
        u = _as_series(u, "u")
        return _simulate_fast(self.fast_, u, y_init)

    def simulate_batch(self, u: FloatArray) -> FloatArray:
        """Free runs from rest of many demands at once, ``u (B, N) -> (B, N)`` mm."""
        self._check_fitted()
        return self.fast_.simulate_batch(np.asarray(u, dtype=np.float64))

    def score(self, u: FloatArray, y: FloatArray) -> float:
        """Free-run MSE, mm^2, started from the first ``max_fb`` measured errors."""
        n_fb = self.max_feedback_delay
        return free_run_mse(y, self.simulate(u, np.asarray(y)[:n_fb]), n_fb)

    def __repr__(self) -> str:
        return (f"NarxRegressor(input_delays={tuple(self.input_delays)}, "
                f"feedback_delays={tuple(self.feedback_delays)}, hidden_size={self.hidden_size})")


def _simulate_fast(sim: FastNarx, u: FloatArray, y_init: FloatArray | None) -> FloatArray:
    if y_init is None:
        return sim.simulate(u)
    y_init = np.asarray(y_init, dtype=np.float64)
    n_fb = sim.max_feedback_delay
    if y_init.shape != (n_fb,):
        raise ValueError(f"y_init must have shape ({n_fb},), got {y_init.shape}")
    return sim.simulate_from(u, y_init)
