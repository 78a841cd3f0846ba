"""NarxRegressor on a synthetic nonlinear servo: conventions, training, gain over ARX."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from models.linear_arx import ArxRegressor
from models.narx import NarxRegressor
from models.narx_training import (
    build_regressors,
    levenberg_marquardt_br,
    series_parallel_jacobian,
    series_parallel_residual_fns,
)


def servo_run(n: int, seed: int, period_s: float = 250e-6) -> tuple[np.ndarray, np.ndarray]:
    """Second-order position loop with velocity feedforward and Coulomb friction.

    ``a = wn^2 (r - p) + 2 zeta wn (u - v) - fc tanh(v / 2 mm/s)``, semi-implicit
    Euler at the command period; the velocity demand is smoothed white noise
    (about 150 mm/s rms, many reversals). Returns (u mm/s, e = r - p mm).
    """
    rng = np.random.default_rng(seed)
    kernel = np.hanning(800)
    u = np.convolve(rng.normal(size=n + 2000), kernel / kernel.sum(), mode="same")[1000:1000 + n]
    u = u / u.std() * 150.0
    wn, zeta, fc_mm_s2 = 2 * np.pi * 30.0, 0.7, 3000.0
    p = v = r = 0.0
    e = np.empty(n)
    for i in range(n):
        r += u[i] * period_s
        a = wn * wn * (r - p) + 2 * zeta * wn * (u[i] - v) - fc_mm_s2 * np.tanh(v / 2.0)
        v += a * period_s
        p += v * period_s
        e[i] = r - p
    return u, e


@pytest.fixture(scope="module")
def servo_data():
    u, e = servo_run(40_000, seed=1)
    return u[:20_000], e[:20_000], u[20_000:], e[20_000:]


@pytest.fixture(scope="module")
def fitted(servo_data):
    u, e, uv, ev = servo_data
    m = NarxRegressor(series_parallel_epochs=40, parallel_epochs=25, window_lengths=(800,),
                      random_state=0, progress=False)
    return m.fit(u, e, uv, ev)


def test_init_stores_hyperparameters_only() -> None:
    m = NarxRegressor(hidden_size=4, random_state=3)
    assert m.get_params()["hidden_size"] == 4
    assert not [k for k in vars(m) if k.endswith("_")]
    with pytest.raises(RuntimeError, match="not fitted"):
        m.simulate(np.zeros(10))


def test_default_architecture_is_the_papers() -> None:
    m = NarxRegressor()
    assert (len(m.input_delays), len(m.feedback_delays), m.hidden_size) == (5, 4, 6)
    assert m.n_params == 67


def test_fit_returns_self_and_beats_linear_arx(fitted, servo_data) -> None:
    u, e, uv, ev = servo_data
    assert isinstance(fitted, NarxRegressor)
    arx = ArxRegressor().fit(u, e)
    narx_mse = fitted.score(uv, ev)
    arx_mse = arx.score(uv, ev)
    # measured: NARX ~3e-5 mm^2, ARX ~2e-3 mm^2 (error variance ~8e-3 mm^2)
    assert narx_mse < 0.1 * arx_mse
    assert narx_mse < 0.01 * np.var(ev)
    assert fitted.metrics_["free_run_mse_mm2"] == pytest.approx(narx_mse, rel=1e-12)


def test_parallel_stage_improves_free_run(fitted) -> None:
    m = fitted.metrics_
    assert m["free_run_mse_mm2"] < 0.2 * m["series_parallel_free_run_mse_mm2"]
    assert list(fitted.stages_) == ["series_parallel", "parallel_800"]
    par = fitted.stages_["parallel_800"]
    # early stopping keeps the best validation epoch
    assert par.extra["best_val"] == pytest.approx(m["free_run_mse_mm2"], rel=1e-12)
    if par.val_score:
        assert par.extra["best_val"] <= min(par.val_score) + 1e-18
    assert 1.0 <= par.gamma <= fitted.n_params


def test_random_state_repeats(servo_data) -> None:
    u, e, uv, ev = servo_data
    # the paper's path (closed loop started from the teacher-forced weights) depends
    # on the seed; the linear start is deterministic
    kw = {"series_parallel_epochs": 5, "parallel_epochs": 2, "window_lengths": (500,),
          "progress": False, "parallel_init": "series_parallel"}
    a = NarxRegressor(random_state=7, **kw).fit(u[:5000], e[:5000], uv[:3000], ev[:3000])
    b = NarxRegressor(random_state=7, **kw).fit(u[:5000], e[:5000], uv[:3000], ev[:3000])
    c = NarxRegressor(random_state=8, **kw).fit(u[:5000], e[:5000], uv[:3000], ev[:3000])
    np.testing.assert_array_equal(a.module_.get_flat(), b.module_.get_flat())
    assert not np.array_equal(a.module_.get_flat(), c.module_.get_flat())


def test_fit_without_validation_and_torch_threads(servo_data) -> None:
    u, e, _, _ = servo_data
    before = torch.get_num_threads()
    m = NarxRegressor(series_parallel_epochs=5, parallel_epochs=2, window_lengths=(500,),
                      progress=False, random_state=0, n_threads=1).fit(u[:4000], e[:4000])
    assert torch.get_num_threads() == before
    assert m.metrics_ == {}
    assert np.all(np.isfinite(m.simulate(u)))


def test_input_validation() -> None:
    m = NarxRegressor(progress=False)
    with pytest.raises(ValueError, match="same length"):
        m.fit(np.zeros(2000), np.zeros(1999))
    with pytest.raises(ValueError, match="NaN"):
        m.fit(np.full(2000, np.nan), np.zeros(2000))
    with pytest.raises(ValueError, match="feedback_delays"):
        NarxRegressor(feedback_delays=(0, 1), progress=False).fit(np.zeros(2000), np.zeros(2000))


def test_series_parallel_jacobian_matches_jacrev() -> None:
    rng = np.random.default_rng(11)
    m = NarxRegressor()
    theta = rng.normal(size=m.n_params)
    phi = rng.normal(size=(50, m.n_regressors))
    yhat, jac = series_parallel_jacobian(theta, phi, m.hidden_size)

    from models.narx import NarxNet

    net = NarxNet(m.n_regressors, m.hidden_size)
    names = [n for n, _ in net.named_parameters()]
    shapes = [p.shape for p in net.parameters()]
    sizes = [p.numel() for p in net.parameters()]

    def f(flat: torch.Tensor) -> torch.Tensor:
        parts = torch.split(flat, sizes)
        params = {n: p.reshape(s) for n, p, s in zip(names, parts, shapes, strict=True)}
        return torch.func.functional_call(net, params, (torch.as_tensor(phi),))

    ref = torch.func.jacrev(f)(torch.as_tensor(theta)).numpy()
    with torch.no_grad():
        np.testing.assert_allclose(yhat, f(torch.as_tensor(theta)).numpy(), atol=1e-13, rtol=0)
    np.testing.assert_allclose(jac, ref, atol=1e-12, rtol=0)


def test_lm_br_fits_a_static_network_exactly() -> None:
    """LM-BR recovers a noise-free tanh network to tiny residuals; gamma <= P."""
    rng = np.random.default_rng(12)
    u = rng.normal(size=3000)
    y = rng.normal(size=3000)
    phi, _ = build_regressors(u, y, (0, 1), (1,), 1)
    theta_true = rng.normal(size=3 * 5 + 1)
    target, _ = series_parallel_jacobian(theta_true, phi, 3)
    rj, r_only = series_parallel_residual_fns(phi, target, 3)
    res = levenberg_marquardt_br(rj, r_only, theta_true + 0.3 * rng.normal(size=16),
                                 epochs=200, bayesian=True)
    r = r_only(res.theta)
    assert float(np.mean(r * r)) < 1e-10 * float(np.var(target))
    assert 1.0 <= res.gamma <= 16.0


def test_linear_start_reproduces_the_least_squares_arx(servo_data) -> None:
    """The closed-loop stage's linear start is the ARX written into one tanh neuron."""
    u, e, uv, ev = servo_data
    m = NarxRegressor(progress=False)
    m.set_weights(np.zeros(m.n_params), float(u.mean()), float(u.std()), float(e.mean()),
                  float(e.std()))
    theta = m._linear_theta(u, e)
    m.set_weights(theta, m.u_mean_, m.u_std_, m.y_mean_, m.y_std_)
    arx = ArxRegressor().fit(u, e)
    y_arx = arx.simulate(uv, ev[:4])
    # tanh(eps z) / eps = z (1 - (eps z)^2 / 3): relative 1e-7 per step, integrated by
    # the near-unit-root loop; measured max difference 3e-7 mm = 4e-6 of max |e|
    np.testing.assert_allclose(m.simulate(uv, ev[:4]), y_arx, rtol=0,
                               atol=3e-5 * np.abs(ev).max())


def test_pickle_carries_the_weights_not_the_torch_module(fitted, servo_data) -> None:
    """A fitted regressor whose torch module was built pickles as ``theta_`` (edits through
    the module kept, no torch needed to unpickle); a pickle from before the module was built
    lazily (``module_`` in its state, no ``theta_``) still loads and predicts the same."""
    import copy
    import pickle

    u, y = servo_data[2], servo_data[3]
    reference = fitted.simulate(u[:3000], y[:4])
    assert fitted.module_ is not None  # built
    blob = pickle.dumps(fitted)
    assert b"torch" not in blob
    again = pickle.loads(blob)
    np.testing.assert_array_equal(again.simulate(u[:3000], y[:4]), reference)
    np.testing.assert_array_equal(again.module_.get_flat(), fitted.module_.get_flat())
    old_state = copy.copy(fitted.__getstate__())
    old_state["module_"] = fitted.module_
    del old_state["theta_"]
    old = NarxRegressor.__new__(NarxRegressor)
    old.__setstate__(old_state)
    np.testing.assert_array_equal(old.simulate(u[:3000], y[:4]), reference)
