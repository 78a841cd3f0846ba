"""The contour-error block of a window NLP: NARX recurrences and the elastic bound.

Inside one window of a receding-horizon feedrate NLP the block adds, per axis ``a``:

* the NARX delay-line state ``X_b`` (``Du + Dy`` values: past demands in mm/s
  and past errors in mm) as decision variables at the start of blocks
  ``1..B-1`` only (shooting nodes); the state at block 0 is a parameter, the
  committed history's state;
* inside each block the one-step function of
  :func:`models.casadi_export.narx_step_function` (weights and normalization
  baked in) rolled over its ``M`` samples, with the velocity demand
  ``u_k = (x(s_k) - x(s_{k-1})) / T`` (the backward difference of the axis
  reference position, the window's own velocity expression), and continuity
  ``X_{b+1} = roll(X_b, u_block)``;
* at every sample the second-order contour estimate of
  :func:`optimizer.planning.contour.contour_error_estimate`, written symbolically
  (:func:`contour_estimate_sx`) with the tangent, normal and curvature of the
  window's geometry pieces at ``s_k``;
* ``|eps_k| <= bound + gamma`` with one elastic slack ``gamma >= 0`` per
  window and the cost ``W gamma / bound``: the window stays feasible whatever
  the tolerance; ``gamma > 0`` at the solution means the bound is not
  achievable there, and ``bound + gamma`` is the smallest the window reached.

The pipeline re-predicts the whole output profile with the free-run model and
keeps its own profile when the bound is exceeded (the symbolic estimate
:func:`contour_estimate_sx` is also the stage constraint of :mod:`optimizer.planning.ocp`).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from optimizer.planning.nlp_geometry import piecewise_poly_derivatives

__all__ = ["ContourBlock", "ContourSpec", "contour_estimate_sx", "contour_spec_for"]

#: Weight of the elastic slack (relative to the progress cost, per unit of bound).
SLACK_WEIGHT = 10.0


def contour_estimate_sx(e: Any, tangent: Any, normal: Any, kappa: Any) -> Any:
    """Symbolic :func:`optimizer.planning.contour.contour_error_estimate` (same formula).

    Parameters
    ----------
    e, tangent, normal : casadi expressions, shape (2, 1) or (N, 2) columns
        ``(e_x, e_y)``, unit tangent and unit normal; given as pairs of columns
        ``(x, y)`` of equal length.
    kappa : casadi expression
        Signed curvature, 1/mm.

    Returns
    -------
    casadi expression
        ``-(2 e_n + kappa (e_t^2 + e_n^2)) / (1 + sqrt((1 + kappa e_n)^2 + (kappa e_t)^2))``, mm.
    """
    ex, ey = e
    tx, ty = tangent
    nx, ny = normal
    e_t = ex * tx + ey * ty
    e_n = ex * nx + ey * ny
    root = ca.sqrt((1.0 + kappa * e_n) ** 2 + (kappa * e_t) ** 2)
    return -(2.0 * e_n + kappa * (e_t**2 + e_n**2)) / (1.0 + root)


def _regressor_key(reg: Any) -> str:
    h = hashlib.sha1()
    for name, value in sorted(reg.module_.state_dict().items()):
        h.update(name.encode())
        h.update(value.detach().double().numpy().tobytes())
    h.update(repr((tuple(reg.input_delays), tuple(reg.feedback_delays), reg.u_mean_, reg.u_std_,
                   reg.y_mean_, reg.y_std_)).encode())
    return h.hexdigest()[:16]


@dataclass(frozen=True)
class ContourSpec:
    """The hashable part of the contour block (a key of the solver cache).

    ``steps`` (the two CasADi step functions) are carried along but not
    compared: ``key`` (a hash of both networks' weights, delays and
    normalization) identifies them.
    """

    key: str
    n_state: tuple[int, int]
    n_u_state: tuple[int, int]
    node_samples: int
    steps: tuple[Any, Any] = field(compare=False, hash=False, repr=False)


def contour_spec_for(model: Any, node_samples: int, block_samples: int) -> ContourSpec:
    """The :class:`ContourSpec` of a machine model (``model.x``, ``model.y`` NARX regressors)."""
    from models.casadi_export import narx_step_function, state_size

    if node_samples != block_samples:
        raise ValueError("the NARX shooting nodes are the block starts: node_samples must "
                         f"equal block_samples ({node_samples} != {block_samples})")
    regs = (model.x, model.y)
    steps = tuple(narx_step_function(r, name=f"narx_{a}") for a, r in zip("xy", regs,
                                                                         strict=True))
    key = "-".join(_regressor_key(r) for r in regs)
    return ContourSpec(key, (state_size(regs[0]), state_size(regs[1])),
                       (regs[0].max_input_delay, regs[1].max_input_delay), node_samples,
                       steps)  # type: ignore[arg-type]


class ContourBlock:
    """Symbolic contour block of one window plus the numeric helpers the driver uses.

    Decision variables (after the kinematic ones): per axis the node states
    ``X_1..X_{B-1}`` (scaled: demands by ``U_SCALE``, errors by ``Y_SCALE``),
    then ``gamma`` (mm). Parameters: the block-0 states of both axes, then the
    bound (mm).
    """

    U_SCALE = 1000.0
    Y_SCALE = 1.0

    @staticmethod
    def sizes(spec: ContourSpec, n_samples: int) -> tuple[int, int]:
        B = n_samples // spec.node_samples
        nx = sum(spec.n_state)
        return nx * (B - 1) + 1, nx + 1

    def __init__(self, spec: ContourSpec, n_samples: int, sample_period_s: float, w: Any,
                 p: Any, xn: Any, p_cx: Any, p_cy: Any, p_h: Any, n_intervals: int,
                 vel_axes: list[Any]) -> None:
        self.spec = spec
        M = spec.node_samples
        B = n_samples // M
        self.B, self.M, self.N = B, M, n_samples
        self.n_w, self.n_p = self.sizes(spec, n_samples)
        self._cons: list[tuple[Any, Any, Any, str]] = []
        outs = []
        off = 0
        poff = 0
        self._state_slices: list[slice] = []
        for a in range(2):
            nx = spec.n_state[a]
            step = spec.steps[a]
            scale = self._state_scale(a)
            x_nodes = ca.reshape(w[off:off + nx * (B - 1)], nx, B - 1) * ca.DM(scale)
            self._state_slices.append(slice(off, off + nx * (B - 1)))
            off += nx * (B - 1)
            x0 = p[poff:poff + nx]
            poff += nx
            X = ca.horzcat(x0, x_nodes)  # (nx, B)
            roll = _roll_fn(step, nx, M)
            U = ca.reshape(vel_axes[a], M, B)  # column b: demands of block b's samples
            Y, X_end = roll.map(B)(U, X)
            cont = (x_nodes - X_end[:, :-1]) / ca.DM(scale)
            self._cons.append((ca.vec(cont), 0.0, 0.0, f"narx_{'xy'[a]}"))
            outs.append(ca.vec(Y))  # (N, 1), samples 1..N
        self.gamma = w[off]
        bound = p[poff]
        # geometry at the reference points s_k
        h = p_h
        _, dx, ddx = piecewise_poly_derivatives(p_cx, xn, n_intervals)
        _, dy, ddy = piecewise_poly_derivatives(p_cy, xn, n_intervals)
        tx, ty = dx / h, dy / h
        kappa = (tx * ddy - ty * ddx) / h**2
        eps = contour_estimate_sx((outs[0], outs[1]), (tx, ty), (-ty, tx), kappa)
        self._outputs = ca.horzcat(outs[0], outs[1], eps)
        self._cons.append(((eps - self.gamma - bound) / bound, -np.inf, 0.0, "contour_hi"))
        self._cons.append(((eps + self.gamma + bound) / bound, 0.0, np.inf, "contour_lo"))
        self._cost = SLACK_WEIGHT * self.gamma / bound

    # -- symbolic --------------------------------------------------------
    def _state_scale(self, a: int) -> np.ndarray:
        nx, du = self.spec.n_state[a], self.spec.n_u_state[a]
        scale: np.ndarray = np.r_[np.full(du, self.U_SCALE), np.full(nx - du, self.Y_SCALE)]
        return scale

    def constraints(self) -> list[tuple[Any, Any, Any, str]]:
        return self._cons

    def cost(self) -> Any:
        return self._cost

    def sample_outputs(self) -> Any:
        """``(e_x, e_y, eps)`` at samples 1..N, shape (N, 3)."""
        return self._outputs

    # -- numeric ---------------------------------------------------------
    def initial_state(self) -> list[np.ndarray]:
        """Both axes at rest."""
        return [np.zeros(n) for n in self.spec.n_state]

    def advance(self, state: list[np.ndarray], u_mm_s: np.ndarray) -> tuple[list[np.ndarray],
                                                                           np.ndarray]:
        """Run both NARX steps over demands ``u_mm_s`` (n, 2): new states and errors (n, 2)."""
        out = []
        errs = np.zeros((u_mm_s.shape[0], 2))
        for a in range(2):
            x = np.asarray(state[a], dtype=float)
            step = self.spec.steps[a]
            for k, uk in enumerate(u_mm_s[:, a]):
                y, x = step(float(uk), x)
                errs[k, a] = float(y)
                x = np.asarray(x).ravel()
            out.append(x)
        return out, errs

    def window_data(self, state: list[np.ndarray], bound_mm: float, u_guess: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Warm start, bounds and parameters of the block for one window.

        ``u_guess`` (N, 2): the warm start's velocity demands at samples 1..N.
        """
        B, M = self.B, self.M
        parts: list[np.ndarray | list[float]] = []
        for a in range(2):
            x = np.asarray(state[a], dtype=float)
            nodes = []
            step = self.spec.steps[a]
            for k in range(M * (B - 1)):
                _, x = step(float(u_guess[k, a]), x)
                x = np.asarray(x).ravel()
                if (k + 1) % M == 0:
                    nodes.append(x / self._state_scale(a))
            parts.append(np.concatenate(nodes))
        parts.append([0.0])
        w0 = np.concatenate(parts)
        lb = np.full(w0.size, -np.inf)
        ub = np.full(w0.size, np.inf)
        lb[-1] = 0.0
        par: np.ndarray = np.r_[state[0], state[1], bound_mm]
        return w0, lb, ub, par

    def slack(self, w: np.ndarray) -> float:
        """``gamma`` of a window solution (the full decision vector), mm."""
        return float(w[-1])


def _roll_fn(step: Any, nx: int, M: int) -> Any:
    """``(u (M,), x0 (nx,)) -> (y (M,), x_M (nx,))``: one block of NARX steps (SX)."""
    u = ca.SX.sym("u", M)
    x0 = ca.SX.sym("x0", nx)
    x = x0
    ys = []
    for i in range(M):
        y, x = step(u[i], x)
        ys.append(y)
    return ca.Function("narx_block", [u, x0], [ca.vertcat(*ys), x])
