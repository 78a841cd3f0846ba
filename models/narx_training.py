"""Training algorithms for the NARX following-error model.

Two stages, as in the paper (MATLAB ``trainbr``: Levenberg-Marquardt with
Bayesian regularization, series-parallel first, then parallel), done with
exact Jacobians instead of 2000 + 4000 epochs of generic training:

1. **Series-parallel** (teacher forced): the regressors hold the measured
   errors, so the model is a static map ``phi -> y`` and its Jacobian is
   analytic (:func:`series_parallel_jacobian`).
2. **Parallel** (closed loop): the model's own outputs are fed back. The
   residuals are free-run errors over overlapping windows of the training half,
   each window started from the true error history; the Jacobian is the exact
   forward-sensitivity recursion of :func:`models.narx_fast.closed_loop_jacobian`
   (real-time recurrent learning, affordable for 67 parameters).

Both stages use :func:`levenberg_marquardt_br`, which minimizes
``F = beta * E_D + alpha * E_W`` (sum of squared residuals and of squared
weights) and re-estimates ``alpha``, ``beta`` after every accepted step from the
effective number of parameters ``gamma`` (MacKay 1992; Foresee and Hagan 1997):

.. math::

    \\gamma = P - \\alpha\\,\\mathrm{tr}\\big((\\beta J^\\top J + \\alpha I)^{-1}\\big),\\quad
    \\alpha = \\frac{\\gamma}{2 E_W},\\quad \\beta = \\frac{N - \\gamma}{2 E_D}.

Early stopping keeps the parameters with the best validation score (the
callable passed in; :class:`models.narx.NarxRegressor` passes the free-run MSE
on the whole validation half, from the fast simulator).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from tqdm.auto import tqdm

from models.narx_fast import closed_loop_jacobian, closed_loop_windows, unpack_params

__all__ = [
    "StageResult",
    "build_regressors",
    "closed_loop_residual_fns",
    "levenberg_marquardt_br",
    "series_parallel_jacobian",
    "series_parallel_residual_fns",
    "window_starts",
]

logger = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
ResidualJacobianFn = Callable[[FloatArray], tuple[FloatArray, FloatArray, FloatArray]]
ResidualFn = Callable[[FloatArray], FloatArray]


@dataclass(frozen=True)
class StageResult:
    """Outcome of one training stage.

    Attributes
    ----------
    theta : ndarray, shape (P,)
        Best parameters (lowest validation score, or lowest training loss
        without validation).
    algorithm : str
        ``"lm_br"`` or ``"lm"`` (without Bayesian regularization).
    epochs_run : int
        Accepted + rejected LM iterations performed.
    best_epoch : int
        Epoch of ``theta`` (0 = the initial parameters).
    train_mse : tuple of float
        Mean squared residual (normalized units) after each epoch.
    val_score : tuple of float
        Validation score after each epoch (empty without validation).
    alpha, beta, gamma : float
        Final regularization hyperparameters and effective number of parameters.
    stopped : str
        Why the stage ended: ``"epochs"``, ``"patience"``, ``"mu_max"``, ``"min_grad"``.
    time_s : float
        Wall time of the stage, s.
    """

    theta: FloatArray
    algorithm: str
    epochs_run: int
    best_epoch: int
    train_mse: tuple[float, ...]
    val_score: tuple[float, ...]
    alpha: float
    beta: float
    gamma: float
    stopped: str
    time_s: float
    extra: dict[str, float] = field(default_factory=dict)


# --------------------------------------------------------------------------- regressors


def build_regressors(
    u: FloatArray,
    y: FloatArray,
    input_delays: tuple[int, ...],
    feedback_delays: tuple[int, ...],
    start: int,
) -> tuple[FloatArray, FloatArray]:
    """Series-parallel regressor matrix and targets for ``k = start .. N - 1``.

    Parameters
    ----------
    u, y : ndarray, shape (N,)
        Normalized input and measured output.
    input_delays, feedback_delays : tuple of int
    start : int
        First predicted sample; at least the largest delay.

    Returns
    -------
    phi : ndarray, shape (N - start, n_u + n_y)
        ``[u[k - d] for d in input_delays] + [y[k - f] for f in feedback_delays]``.
    target : ndarray, shape (N - start,)
        ``y[start:]``.
    """
    n = u.shape[0]
    cols = [u[start - d : n - d] for d in input_delays]
    cols += [y[start - f : n - f] for f in feedback_delays]
    return np.ascontiguousarray(np.stack(cols, axis=1)), y[start:]


def series_parallel_jacobian(
    theta: FloatArray, phi: FloatArray, hidden_size: int
) -> tuple[FloatArray, FloatArray]:
    """Outputs and analytic Jacobian of ``w2 . tanh(W1 phi + b1) + b2``.

    Returns ``yhat (R,)`` and ``J (R, P)`` with columns ordered as
    :func:`models.narx_fast.unpack_params` (torch's parameter order).
    """
    n_reg = phi.shape[1]
    w1, b1, w2, b2 = unpack_params(theta, n_reg, hidden_size)
    t = np.tanh(phi @ w1.T + b1)
    yhat = t @ w2 + b2
    g = (1.0 - t * t) * w2
    rows = phi.shape[0]
    jac = np.empty((rows, theta.shape[0]))
    jac[:, : hidden_size * n_reg] = (g[:, :, None] * phi[:, None, :]).reshape(rows, -1)
    jac[:, hidden_size * n_reg : hidden_size * (n_reg + 1)] = g
    jac[:, hidden_size * (n_reg + 1) : hidden_size * (n_reg + 2)] = t
    jac[:, -1] = 1.0
    return yhat, jac


def series_parallel_residual_fns(
    phi: FloatArray, target: FloatArray, hidden_size: int
) -> tuple[ResidualJacobianFn, ResidualFn]:
    """Residual/normal-equation and residual-only callables for the teacher-forced stage."""
    n_reg = phi.shape[1]

    def rj(theta: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        yhat, jac = series_parallel_jacobian(theta, phi, hidden_size)
        r = yhat - target
        return r, jac.T @ jac, jac.T @ r

    def r_only(theta: FloatArray) -> FloatArray:
        w1, b1, w2, b2 = unpack_params(theta, n_reg, hidden_size)
        return np.tanh(phi @ w1.T + b1) @ w2 + b2 - target

    return rj, r_only


def window_starts(n: int, first: int, length: int, stride: int) -> NDArray[np.int64]:
    """Start indices of windows of ``length`` samples every ``stride``, inside ``[first, n)``."""
    if n - first < length:
        return np.array([first], dtype=np.int64)
    last = n - length
    starts = np.arange(first, last + 1, stride, dtype=np.int64)
    if starts[-1] != last:
        starts = np.append(starts, np.int64(last))
    return starts


def closed_loop_residual_fns(
    u: FloatArray,
    y: FloatArray,
    input_delays: tuple[int, ...],
    feedback_delays: tuple[int, ...],
    hidden_size: int,
    starts: NDArray[np.int64],
    length: int,
    chunk_windows: int = 64,
) -> tuple[ResidualJacobianFn, ResidualFn]:
    """Callables for the parallel stage: windowed free-run residuals and ``J^T J``, ``J^T r``.

    The Jacobian is built window chunk by window chunk and reduced at once to
    the ``(P, P)`` normal matrix, so memory stays at ``chunk_windows * length * P``.
    """
    in_d = np.asarray(input_delays, dtype=np.int64)
    fb_d = np.asarray(feedback_delays, dtype=np.int64)
    n_reg = in_d.size + fb_d.size
    target: FloatArray = np.concatenate([y[s : s + length] for s in starts])
    n_par = hidden_size * (n_reg + 2) + 1

    def rj(theta: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        w1, b1, w2, b2 = unpack_params(theta, n_reg, hidden_size)
        r = np.empty(starts.size * length)
        jtj = np.zeros((n_par, n_par))
        jtr = np.zeros(n_par)
        for c0 in range(0, starts.size, chunk_windows):
            st = starts[c0 : c0 + chunk_windows]
            out = np.empty(st.size * length)
            jac = np.empty((st.size * length, n_par))
            closed_loop_jacobian(w1, b1, w2, b2, in_d, fb_d, u, y, st, length, out, jac)
            sl = slice(c0 * length, c0 * length + out.size)
            r[sl] = out - target[sl]
            jtj += jac.T @ jac
            jtr += jac.T @ r[sl]
        return r, jtj, jtr

    def r_only(theta: FloatArray) -> FloatArray:
        w1, b1, w2, b2 = unpack_params(theta, n_reg, hidden_size)
        out = np.empty(starts.size * length)
        closed_loop_windows(w1, b1, w2, b2, in_d, fb_d, u, y, starts, length, out)
        return out - target

    return rj, r_only


# --------------------------------------------------------------------------- LM + BR


def _damped_step(r_only: ResidualFn, theta: FloatArray, jtj: FloatArray, grad: FloatArray,
                 f_old: float, alpha: float, beta: float, mu: float, *, mu_dec: float,
                 mu_inc: float, mu_max: float) -> tuple[FloatArray | None, float]:
    """One accepted Levenberg-Marquardt step of ``F = beta E_D + alpha E_W``, or none.

    Solves :math:`(\\beta J^T J + \\alpha I + \\mu\\, \\mathrm{diag}(d))\\, \\delta = -g`
    with :math:`g = \\beta J^T r + \\alpha \\theta` (``grad``) and Marquardt's scaling
    :math:`d = \\beta (\\mathrm{diag}(J^T J) + 10^{-12} \\mathrm{tr}(J^T J) / P)`, so the
    range of ``mu`` does not depend on the data size or on ``beta``; ``mu`` grows by
    ``mu_inc`` until ``F`` decreases (then shrinks by ``mu_dec``) or passes ``mu_max``.

    Returns
    -------
    theta_new : ndarray, shape (P,), or None
        The accepted parameters; None when ``mu`` passed ``mu_max`` first.
    mu : float
        The damping for the next epoch.
    """
    n_par = theta.size
    eye = np.eye(n_par)
    damp = beta * (np.diag(jtj) + 1e-12 * float(np.trace(jtj)) / n_par + 1e-300)
    while mu <= mu_max:
        a_mat = beta * jtj + alpha * eye + mu * np.diag(damp)
        try:
            step = np.linalg.solve(a_mat, -grad)
        except np.linalg.LinAlgError:
            mu *= mu_inc
            continue
        theta_new = theta + step
        r_new = r_only(theta_new)
        ed_new = float(r_new @ r_new)
        f_new = beta * ed_new + alpha * float(theta_new @ theta_new)
        if np.isfinite(f_new) and f_new < f_old:
            return theta_new, max(mu * mu_dec, 1e-20)
        mu *= mu_inc
    return None, mu


def _bayes_hyperparameters(theta: FloatArray, jtj: FloatArray, ed: float, alpha: float,
                           beta: float, n_obs: int) -> tuple[float, float, float]:
    """MacKay's re-estimate of ``alpha, beta`` and the effective parameter count ``gamma``.

    :math:`\\gamma = P - \\alpha\\, \\mathrm{tr}((\\beta J^T J + \\alpha I)^{-1})` (clipped
    to ``[1, P]``; ``P`` when the Hessian is singular),
    :math:`\\alpha = \\gamma / (2 E_W)`, :math:`\\beta = (N - \\gamma) / (2 E_D)` with
    :math:`E_W = \\theta^T\\theta`, :math:`E_D = r^T r` (``ed``) over ``N`` residuals
    (Foresee & Hagan 1997, as MATLAB's ``trainbr``).
    """
    n_par = theta.size
    ew = float(theta @ theta)
    try:
        h_inv = np.linalg.inv(beta * jtj + alpha * np.eye(n_par))
        gamma = float(np.clip(n_par - alpha * np.trace(h_inv), 1.0, n_par))
    except np.linalg.LinAlgError:
        gamma = float(n_par)
    return gamma / (2.0 * max(ew, 1e-300)), (n_obs - gamma) / (2.0 * max(ed, 1e-300)), gamma


def levenberg_marquardt_br(
    rj: ResidualJacobianFn,
    r_only: ResidualFn,
    theta0: FloatArray,
    *,
    epochs: int,
    bayesian: bool = True,
    val_fn: Callable[[FloatArray], float] | None = None,
    patience: int = 20,
    mu0: float = 5e-3,
    mu_dec: float = 0.1,
    mu_inc: float = 10.0,
    mu_max: float = 1e10,
    min_grad: float = 1e-12,
    progress: bool = False,
    desc: str = "LM",
) -> StageResult:
    """Levenberg-Marquardt with (optional) Bayesian regularization, ``trainbr``-style.

    Parameters
    ----------
    rj : callable
        ``theta -> (r, J^T J, J^T r)``, residuals ``r (R,)`` at ``theta`` and the
        Gauss-Newton normal matrix / gradient half.
    r_only : callable
        ``theta -> r``, the residuals alone (used to test trial steps).
    theta0 : ndarray, shape (P,)
    epochs : int
        Maximum number of LM iterations.
    bayesian : bool
        Re-estimate ``alpha, beta`` (``trainbr``); otherwise ``alpha = 0``.
    val_fn : callable, optional
        Validation score of ``theta`` (lower is better) for early stopping.
    patience : int
        Stop after this many epochs without a better validation score.
    mu0, mu_dec, mu_inc, mu_max : float
        Damping schedule (MATLAB's defaults).
    min_grad : float
        Stop when the gradient norm of ``F`` falls below this.
    progress : bool
        Show a tqdm bar on stderr.
    desc : str
        Label of the bar.

    Returns
    -------
    StageResult
    """
    t0 = time.perf_counter()
    theta = np.array(theta0, dtype=np.float64)
    n_par = theta.size
    r, jtj, jtr = rj(theta)
    n_obs = r.size
    alpha, beta, gamma = 0.0, 1.0, float(n_par)
    ed = float(r @ r)
    if bayesian:
        ew = float(theta @ theta)
        beta = (n_obs - gamma) / (2.0 * max(ed, 1e-300))
        alpha = gamma / (2.0 * max(ew, 1e-300)) * 1e-12  # start nearly unregularized
    mu = mu0
    train_mse: list[float] = []
    val_score: list[float] = []
    best_theta = theta.copy()
    best_epoch = 0
    best_val = val_fn(theta) if val_fn is not None else ed
    stopped = "epochs"
    bar = tqdm(total=epochs, desc=desc, disable=not progress, leave=False, mininterval=0.5)
    epoch = 0
    try:
        for epoch in range(1, epochs + 1):
            ew = float(theta @ theta)
            f_old = beta * ed + alpha * ew
            grad = beta * jtr + alpha * theta
            if float(np.linalg.norm(grad)) < min_grad * max(1.0, beta):
                stopped = "min_grad"
                break
            theta_new, mu = _damped_step(r_only, theta, jtj, grad, f_old, alpha, beta, mu,
                                         mu_dec=mu_dec, mu_inc=mu_inc, mu_max=mu_max)
            if theta_new is None:
                stopped = "mu_max"
                break
            theta = theta_new
            r, jtj, jtr = rj(theta)
            ed = float(r @ r)
            if bayesian:
                alpha, beta, gamma = _bayes_hyperparameters(theta, jtj, ed, alpha, beta, n_obs)
            train_mse.append(ed / n_obs)
            if val_fn is not None:
                v = float(val_fn(theta))
                val_score.append(v)
                if v < best_val:
                    best_val, best_theta, best_epoch = v, theta.copy(), epoch
                elif epoch - best_epoch >= patience:
                    stopped = "patience"
                    bar.update(1)
                    break
            elif ed < best_val:
                best_val, best_theta, best_epoch = ed, theta.copy(), epoch
            bar.update(1)
            bar.set_postfix(mse=f"{ed / n_obs:.3e}",
                            val=f"{val_score[-1]:.3e}" if val_score else "-", refresh=False)
    finally:
        bar.close()
    elapsed = time.perf_counter() - t0
    logger.info("%s: %d epochs, best %d (%s), train mse %.3e, %.1f s", desc, epoch,
                best_epoch, stopped, train_mse[-1] if train_mse else ed / n_obs, elapsed)
    return StageResult(
        theta=best_theta,
        algorithm="lm_br" if bayesian else "lm",
        epochs_run=epoch,
        best_epoch=best_epoch,
        train_mse=tuple(train_mse),
        val_score=tuple(val_score),
        alpha=float(alpha),
        beta=float(beta),
        gamma=float(gamma),
        stopped=stopped,
        time_s=elapsed,
        extra={"best_val": float(best_val)},
    )
