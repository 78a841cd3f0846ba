"""Fast NARX simulation with numba: free run, one-step, batched, sensitivities.

The network evaluated by every kernel here is the one of :mod:`models.narx`,

.. math::

    \\hat y[k] = w_2^\\top \\tanh(W_1 \\varphi[k] + b_1) + b_2, \\qquad
    \\varphi[k] = (u[k - d_1], \\dots, u[k - d_{n_u}],\\;
                   y[k - f_1], \\dots, y[k - f_{n_y}])

with input delays ``d`` and feedback delays ``f``. In free run (parallel mode)
``y`` in the regressor is the model's own output; in one-step mode
(series-parallel) it is the measured output.

Two sets of weights are used:

- :class:`FastNarx` holds weights with the input/output normalization folded
  in, so that the kernels work directly in physical units (mm/s in, mm out).
  This is what inference (:meth:`models.narx.NarxRegressor.simulate`, the
  optimizer's screening pass) uses.
- The training kernels (:func:`closed_loop_windows`,
  :func:`closed_loop_jacobian`) work on the raw normalized weights and data,
  with the parameter vector ordered as torch orders the parameters of
  ``Sequential(Linear, Tanh, Linear)``: ``W1`` row-major, ``b1``, ``W2``, ``b2``.

History before the first sample: inputs before ``k = 0`` are taken as zero
(a run starts at rest, see ``models.traces.velocity_demand``); the output
history is given explicitly (``y_init_mm``) or zero.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import NDArray

__all__ = [
    "FastNarx",
    "closed_loop_jacobian",
    "closed_loop_windows",
    "free_run_kernel",
    "free_run_batch_kernel",
    "n_params",
    "one_step_kernel",
    "unpack_params",
]

FloatArray = NDArray[np.float64]


def n_params(n_regressors: int, hidden_size: int) -> int:
    """Number of weights of a one-hidden-layer NARX, ``H (n_reg + 2) + 1``."""
    return hidden_size * (n_regressors + 2) + 1


def unpack_params(
    theta: FloatArray, n_regressors: int, hidden_size: int
) -> tuple[FloatArray, FloatArray, FloatArray, float]:
    """Split the flat parameter vector into ``W1 (H, n_reg), b1 (H,), w2 (H,), b2``."""
    h, n = hidden_size, n_regressors
    w1 = np.ascontiguousarray(theta[: h * n].reshape(h, n))
    b1 = np.ascontiguousarray(theta[h * n : h * n + h])
    w2 = np.ascontiguousarray(theta[h * n + h : h * n + 2 * h])
    b2 = float(theta[h * n + 2 * h])
    return w1, b1, w2, b2


# --------------------------------------------------------------------------- kernels


@numba.njit(cache=True, inline="always")
def _tanh(z: float) -> float:
    """``tanh`` as ``1 - 2 / (exp(2 z) + 1)``: within a few 1e-16 of ``np.tanh``.

    About 2.5x faster than libm's ``tanh`` in the recursion; saturates cleanly to
    +-1 (``exp`` overflowing to ``inf`` gives exactly 1).
    """
    e2z: float = np.exp(2.0 * z)
    return 1.0 - 2.0 / (e2z + 1.0)


@numba.njit(cache=True, fastmath=False, nogil=True)
def free_run_kernel(
    w1: FloatArray,
    b1: FloatArray,
    w2: FloatArray,
    b2: float,
    in_delays: NDArray[np.int64],
    fb_delays: NDArray[np.int64],
    u_ext: FloatArray,
    y_ext: FloatArray,
    n_u_hist: int,
    n_y_hist: int,
) -> None:
    """Closed-loop recursion in place.

    ``u_ext`` holds ``n_u_hist`` history samples followed by the ``N`` inputs;
    ``y_ext`` holds ``n_y_hist`` history samples followed by ``N`` slots that
    are overwritten with the free-run outputs.
    """
    hidden = w1.shape[0]
    n_in = in_delays.shape[0]
    n_fb = fb_delays.shape[0]
    n = u_ext.shape[0] - n_u_hist
    # regressor-major weights: the hidden loop is innermost and contiguous (vectorizes)
    wt = np.ascontiguousarray(w1.T)
    z = np.empty(hidden)
    for k in range(n):
        ku = k + n_u_hist
        ky = k + n_y_hist
        z[:] = b1
        for j in range(n_in):
            x = u_ext[ku - in_delays[j]]
            for h in range(hidden):
                z[h] += wt[j, h] * x
        for j in range(n_fb):
            x = y_ext[ky - fb_delays[j]]
            for h in range(hidden):
                z[h] += wt[n_in + j, h] * x
        acc = b2
        for h in range(hidden):
            acc += w2[h] * _tanh(z[h])
        y_ext[ky] = acc


@numba.njit(cache=True, parallel=False, nogil=True)
def free_run_batch_kernel(
    w1: FloatArray,
    b1: FloatArray,
    w2: FloatArray,
    b2: float,
    in_delays: NDArray[np.int64],
    fb_delays: NDArray[np.int64],
    u_ext: FloatArray,
    y_ext: FloatArray,
    n_u_hist: int,
    n_y_hist: int,
) -> None:
    """Batched closed-loop recursion; ``u_ext (B, n_u_hist + N)``, ``y_ext (B, n_y_hist + N)``.

    The batch is the inner loop so that the ``B`` independent recursions of one
    time step vectorize.
    """
    hidden = w1.shape[0]
    n_in = in_delays.shape[0]
    n_fb = fb_delays.shape[0]
    batch = u_ext.shape[0]
    n = u_ext.shape[1] - n_u_hist
    z = np.empty(batch)
    acc = np.empty(batch)
    for k in range(n):
        ku = k + n_u_hist
        ky = k + n_y_hist
        acc[:] = b2
        for h in range(hidden):
            z[:] = b1[h]
            for j in range(n_in):
                wj = w1[h, j]
                c = ku - in_delays[j]
                for b in range(batch):
                    z[b] += wj * u_ext[b, c]
            for j in range(n_fb):
                wj = w1[h, n_in + j]
                c = ky - fb_delays[j]
                for b in range(batch):
                    z[b] += wj * y_ext[b, c]
            wh = w2[h]
            for b in range(batch):
                acc[b] += wh * _tanh(z[b])
        for b in range(batch):
            y_ext[b, ky] = acc[b]


@numba.njit(cache=True, nogil=True)
def one_step_kernel(
    w1: FloatArray,
    b1: FloatArray,
    w2: FloatArray,
    b2: float,
    in_delays: NDArray[np.int64],
    fb_delays: NDArray[np.int64],
    u_ext: FloatArray,
    y_ext: FloatArray,
    n_u_hist: int,
    n_y_hist: int,
    out: FloatArray,
) -> None:
    """One-step-ahead (series-parallel) prediction with measured outputs ``y_ext``."""
    hidden = w1.shape[0]
    n_in = in_delays.shape[0]
    n_fb = fb_delays.shape[0]
    n = out.shape[0]
    for k in range(n):
        ku = k + n_u_hist
        ky = k + n_y_hist
        acc = b2
        for h in range(hidden):
            z = b1[h]
            for j in range(n_in):
                z += w1[h, j] * u_ext[ku - in_delays[j]]
            for j in range(n_fb):
                z += w1[h, n_in + j] * y_ext[ky - fb_delays[j]]
            acc += w2[h] * _tanh(z)
        out[k] = acc


@numba.njit(cache=True, nogil=True)
def closed_loop_windows(
    w1: FloatArray,
    b1: FloatArray,
    w2: FloatArray,
    b2: float,
    in_delays: NDArray[np.int64],
    fb_delays: NDArray[np.int64],
    u: FloatArray,
    y: FloatArray,
    starts: NDArray[np.int64],
    length: int,
    out: FloatArray,
) -> None:
    """Free runs over windows ``[s, s + length)`` started from the true history of ``y``.

    Every ``s`` must be at least the largest delay. ``out`` has
    ``len(starts) * length`` entries, window after window (windows that would
    pass the end of the data are clipped by the caller).
    """
    hidden = w1.shape[0]
    n_in = in_delays.shape[0]
    n_fb = fb_delays.shape[0]
    max_fb = 0
    for j in range(n_fb):
        max_fb = max(max_fb, fb_delays[j])
    buf = np.empty(max_fb + length)
    row = 0
    for w in range(starts.shape[0]):
        s = starts[w]
        for i in range(max_fb):
            buf[i] = y[s - max_fb + i]
        for k in range(length):
            t = s + k
            acc = b2
            for h in range(hidden):
                z = b1[h]
                for j in range(n_in):
                    z += w1[h, j] * u[t - in_delays[j]]
                for j in range(n_fb):
                    z += w1[h, n_in + j] * buf[max_fb + k - fb_delays[j]]
                acc += w2[h] * _tanh(z)
            buf[max_fb + k] = acc
            out[row] = acc
            row += 1


@numba.njit(cache=True, nogil=True)
def closed_loop_jacobian(
    w1: FloatArray,
    b1: FloatArray,
    w2: FloatArray,
    b2: float,
    in_delays: NDArray[np.int64],
    fb_delays: NDArray[np.int64],
    u: FloatArray,
    y: FloatArray,
    starts: NDArray[np.int64],
    length: int,
    out: FloatArray,
    jac: FloatArray,
) -> None:
    """Windowed free runs and their exact parameter Jacobian (forward sensitivities).

    For each output, ``jac[row] = d yhat[t] / d theta`` is the direct partial
    derivative plus the recursion through the fed-back outputs,

    .. math::

        S[t] = \\partial_\\theta f + \\sum_j \\frac{\\partial f}{\\partial y[t - f_j]}
               S[t - f_j],

    with ``S = 0`` for the true history at the start of each window.
    ``jac`` has shape ``(len(starts) * length, P)``.
    """
    hidden = w1.shape[0]
    n_reg = w1.shape[1]
    n_in = in_delays.shape[0]
    n_fb = fb_delays.shape[0]
    n_par = jac.shape[1]
    max_fb = 0
    for j in range(n_fb):
        max_fb = max(max_fb, fb_delays[j])
    buf = np.empty(max_fb + length)
    phi = np.empty(n_reg)
    th = np.empty(hidden)
    g = np.empty(hidden)
    dfdy = np.empty(n_fb)
    off_b1 = hidden * n_reg
    off_w2 = off_b1 + hidden
    off_b2 = off_w2 + hidden
    row = 0
    for w in range(starts.shape[0]):
        s = starts[w]
        row0 = row
        for i in range(max_fb):
            buf[i] = y[s - max_fb + i]
        for k in range(length):
            t = s + k
            for j in range(n_in):
                phi[j] = u[t - in_delays[j]]
            for j in range(n_fb):
                phi[n_in + j] = buf[max_fb + k - fb_delays[j]]
            acc = b2
            for h in range(hidden):
                z = b1[h]
                for j in range(n_reg):
                    z += w1[h, j] * phi[j]
                th[h] = _tanh(z)
                g[h] = w2[h] * (1.0 - th[h] * th[h])
                acc += w2[h] * th[h]
            buf[max_fb + k] = acc
            out[row] = acc
            # direct partial derivatives
            for h in range(hidden):
                base = h * n_reg
                for j in range(n_reg):
                    jac[row, base + j] = g[h] * phi[j]
                jac[row, off_b1 + h] = g[h]
                jac[row, off_w2 + h] = th[h]
            jac[row, off_b2] = 1.0
            # recursion through the fed-back outputs
            for j in range(n_fb):
                sdy = 0.0
                for h in range(hidden):
                    sdy += g[h] * w1[h, n_in + j]
                dfdy[j] = sdy
            for j in range(n_fb):
                prev = row - fb_delays[j]
                if prev >= row0:
                    c = dfdy[j]
                    for p in range(n_par):
                        jac[row, p] += c * jac[prev, p]
            row += 1


# --------------------------------------------------------------------------- wrapper


@dataclass(frozen=True)
class FastNarx:
    """A NARX network ready for fast simulation in physical units.

    Normalization is folded into the weights: with ``u_n = (u - u_mean) / u_std``
    and ``y = y_std * y_n + y_mean`` the physical-unit network has
    ``W1_u / u_std``, ``W1_y / y_std``, a shifted ``b1`` and ``w2 * y_std``,
    ``b2 * y_std + y_mean``. Build it with :meth:`from_normalized`.

    Attributes
    ----------
    w1 : ndarray, shape (H, n_u + n_y)
    b1, w2 : ndarray, shape (H,)
    b2 : float
    input_delays, feedback_delays : ndarray of int64
    """

    w1: FloatArray
    b1: FloatArray
    w2: FloatArray
    b2: float
    input_delays: NDArray[np.int64]
    feedback_delays: NDArray[np.int64]

    @classmethod
    def from_normalized(
        cls,
        theta: FloatArray,
        input_delays: tuple[int, ...],
        feedback_delays: tuple[int, ...],
        hidden_size: int,
        u_mean: float,
        u_std: float,
        y_mean: float,
        y_std: float,
    ) -> FastNarx:
        """Fold the normalization ``(u_mean, u_std, y_mean, y_std)`` into the weights."""
        n_in, n_fb = len(input_delays), len(feedback_delays)
        w1, b1, w2, b2 = unpack_params(np.asarray(theta, dtype=np.float64), n_in + n_fb,
                                       hidden_size)
        scale = np.concatenate([np.full(n_in, 1.0 / u_std), np.full(n_fb, 1.0 / y_std)])
        shift = np.concatenate([np.full(n_in, u_mean), np.full(n_fb, y_mean)])
        w1p = w1 * scale[None, :]
        b1p = b1 - w1p @ shift
        return cls(
            w1=np.ascontiguousarray(w1p),
            b1=np.ascontiguousarray(b1p),
            w2=np.ascontiguousarray(w2 * y_std),
            b2=float(b2 * y_std + y_mean),
            input_delays=np.asarray(input_delays, dtype=np.int64),
            feedback_delays=np.asarray(feedback_delays, dtype=np.int64),
        )

    @property
    def max_input_delay(self) -> int:
        return int(self.input_delays.max()) if self.input_delays.size else 0

    @property
    def max_feedback_delay(self) -> int:
        return int(self.feedback_delays.max()) if self.feedback_delays.size else 0

    def _extend(self, u_mm_s: FloatArray, y_init_mm: FloatArray | None,
                n_out: int) -> tuple[FloatArray, FloatArray, int, int]:
        nu, ny = self.max_input_delay, self.max_feedback_delay
        u_ext = np.zeros(nu + u_mm_s.shape[-1])
        u_ext[nu:] = u_mm_s
        y_ext = np.zeros(ny + n_out)
        if y_init_mm is not None:
            y_ext[:ny] = y_init_mm
        return u_ext, y_ext, nu, ny

    def simulate(self, u_mm_s: FloatArray, y_hist_mm: FloatArray | None = None) -> FloatArray:
        """Free run over ``u_mm_s (N,)``.

        Parameters
        ----------
        u_mm_s : ndarray, shape (N,)
            Velocity demand, mm/s. Inputs before ``k = 0`` are zero.
        y_hist_mm : ndarray, shape (max_feedback_delay,), optional
            Errors at ``k = -max_fb .. -1``, mm; zero when omitted.

        Returns
        -------
        ndarray, shape (N,)
            Free-run following error, mm.
        """
        u = np.ascontiguousarray(u_mm_s, dtype=np.float64)
        ny = self.max_feedback_delay
        hist = None
        if y_hist_mm is not None:
            hist = np.asarray(y_hist_mm, dtype=np.float64).reshape(ny)
        u_ext, y_ext, nu, ny = self._extend(u, hist, u.shape[0])
        free_run_kernel(self.w1, self.b1, self.w2, self.b2, self.input_delays,
                        self.feedback_delays, u_ext, y_ext, nu, ny)
        return y_ext[ny:]

    def simulate_from(self, u_mm_s: FloatArray, y_init_mm: FloatArray) -> FloatArray:
        """Free run started from known errors at ``k = 0 .. max_fb - 1``.

        Parameters
        ----------
        u_mm_s : ndarray, shape (N,)
            Velocity demand, mm/s (zero before ``k = 0``).
        y_init_mm : ndarray, shape (max_feedback_delay,)
            Measured errors of the first ``max_fb`` samples, mm, copied to the
            output; the recursion runs from ``k = max_fb``.

        Returns
        -------
        ndarray, shape (N,)
        """
        u = np.ascontiguousarray(u_mm_s, dtype=np.float64)
        nu, ny = self.max_input_delay, self.max_feedback_delay
        n = u.shape[0]
        k0 = min(ny, n)
        u_ext = np.zeros(nu + n)
        u_ext[nu:] = u
        y_ext = np.zeros(ny + n)
        y_ext[ny : ny + k0] = np.asarray(y_init_mm, dtype=np.float64)[:k0]
        free_run_kernel(self.w1, self.b1, self.w2, self.b2, self.input_delays,
                        self.feedback_delays, u_ext, y_ext, nu + k0, ny + k0)
        return y_ext[ny:]

    def simulate_batch(self, u_mm_s: FloatArray,
                       y_hist_mm: FloatArray | None = None) -> FloatArray:
        """Free runs of ``B`` input sequences at once, ``u_mm_s (B, N) -> (B, N)`` mm."""
        u = np.atleast_2d(np.asarray(u_mm_s, dtype=np.float64))
        batch, n = u.shape
        nu, ny = self.max_input_delay, self.max_feedback_delay
        u_ext = np.zeros((batch, nu + n))
        u_ext[:, nu:] = u
        y_ext = np.zeros((batch, ny + n))
        if y_hist_mm is not None:
            y_ext[:, :ny] = np.asarray(y_hist_mm, dtype=np.float64).reshape(batch, ny)
        free_run_batch_kernel(self.w1, self.b1, self.w2, self.b2, self.input_delays,
                              self.feedback_delays, u_ext, y_ext, nu, ny)
        return y_ext[:, ny:]

    def one_step(self, u_mm_s: FloatArray, y_mm: FloatArray) -> FloatArray:
        """One-step-ahead prediction from measured errors ``y_mm (N,)``; history zero."""
        u = np.ascontiguousarray(u_mm_s, dtype=np.float64)
        y = np.ascontiguousarray(y_mm, dtype=np.float64)
        nu, ny = self.max_input_delay, self.max_feedback_delay
        u_ext = np.zeros(nu + u.shape[0])
        u_ext[nu:] = u
        y_ext = np.zeros(ny + y.shape[0])
        y_ext[ny:] = y
        out = np.empty(u.shape[0])
        one_step_kernel(self.w1, self.b1, self.w2, self.b2, self.input_delays,
                        self.feedback_delays, u_ext, y_ext, nu, ny, out)
        return out
