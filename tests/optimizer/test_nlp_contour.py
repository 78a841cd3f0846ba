"""The OCP's symbolic contour estimate equals the numpy one, and the CasADi NARX step
rolled sample by sample equals the free run (the OCP's bound: test_nlp_ocp)."""

from __future__ import annotations

import casadi as ca
import numpy as np

from models.casadi_export import narx_step_function, state_size
from models.narx import NarxRegressor
from optimizer.planning.contour import contour_error_estimate
from optimizer.planning.nlp_contour import contour_estimate_sx


class _Model:
    """The two axis regressors, as models.artifacts.MachineModel exposes them."""

    def __init__(self, x: NarxRegressor, y: NarxRegressor) -> None:
        self.x, self.y = x, y


def lag_regressor(gain_s: float = 5e-4, pole: float = 0.95, bias_mm: float = 0.0
                  ) -> NarxRegressor:
    """A servo-lag-like NARX: ``e_k ~ pole e_{k-1} + (1 - pole) gain u_k + bias``.

    One tanh unit in its linear range (the weights are set, not trained: the
    contour NLP needs a model, not a good one).
    """
    reg = NarxRegressor(input_delays=(0, 1, 2, 3, 4), feedback_delays=(1, 2, 3, 4),
                        hidden_size=6, progress=False)
    u_std, y_std, c = 300.0, 0.4, 3.75
    w1 = np.zeros((6, 9))
    w1[0, 5] = pole / c  # y[k-1]
    w1[0, 0] = (1 - pole) * gain_s * u_std / (y_std * c)  # u[k]
    w2 = np.zeros((1, 6))
    w2[0, 0] = c
    theta = np.r_[w1.ravel(), np.zeros(6), w2.ravel(), 0.0]
    return reg.set_weights(theta, 0.0, u_std, bias_mm, y_std)


def test_symbolic_estimate_equals_numpy():
    rng = np.random.default_rng(11)
    n = 200
    e = rng.normal(scale=0.5, size=(n, 2))
    phi = rng.uniform(0, 2 * np.pi, n)
    t = np.column_stack([np.cos(phi), np.sin(phi)])
    nrm = np.column_stack([-t[:, 1], t[:, 0]])
    kappa = np.r_[0.0, rng.normal(scale=2.0, size=n - 1)]  # includes kappa = 0 and 14-ish
    kappa[1] = 14.0
    sym = [ca.SX.sym(k, n) for k in ("ex", "ey", "tx", "ty", "nx", "ny", "k")]
    f = ca.Function("eps", sym, [contour_estimate_sx(sym[0:2], sym[2:4], sym[4:6], sym[6])])
    got = np.asarray(f(e[:, 0], e[:, 1], t[:, 0], t[:, 1], nrm[:, 0], nrm[:, 1], kappa)).ravel()
    want = contour_error_estimate(e, t, nrm, kappa)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)


def test_block_roll_equals_free_run():
    # the CasADi step the OCP rolls over a stage's samples is the free run
    reg = lag_regressor(pole=0.9)
    rng = np.random.default_rng(5)
    u = np.r_[0.0, np.cumsum(rng.normal(size=63)) * 50.0]
    ref = reg.simulate(u)
    step = narx_step_function(reg)
    x = np.zeros(state_size(reg))
    out = []
    for uk in u:
        y, x = step(uk, x)
        out.append(float(y))
        x = np.asarray(x).ravel()
    np.testing.assert_allclose(out, ref, rtol=0, atol=1e-9)
