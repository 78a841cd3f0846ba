"""models.fit.fit_arx_model: the linear stand-in model, fitted on a twin run."""

from __future__ import annotations

import numpy as np

from models.artifacts import MachineModel
from models.fit import fit_arx_model, trace_sha256
from models.traces import Trace, following_error
from models.twin import MachineParams, simulate_machine

T = 250e-6


def _twin_trace(n: int = 40_000) -> Trace:
    t = np.arange(n) * T
    # below the viscous knee (1000 mm/s at most), where the twin is nearly linear
    x = 600 + 100 * np.sin(2 * np.pi * 0.7 * t) + 20 * np.sin(2 * np.pi * 3.1 * t)
    y = 600 + 80 * np.sin(2 * np.pi * 1.3 * t + 0.4) + 15 * np.sin(2 * np.pi * 4.3 * t)
    run = simulate_machine(MachineParams.default(), x, y, seed=1)
    return Trace(t_s=t, x_ref_mm=x, y_ref_mm=y, x_mm=run.x_mm, y_mm=run.y_mm)


def test_arx_model_validates_on_the_second_half_and_round_trips(tmp_path):
    trace = _twin_trace()
    model = fit_arx_model(trace, name="arx-unit")
    assert model.card["name"] == "arx-unit"
    assert model.card["training_data"]["sha256"] == trace_sha256(trace)
    mse = model.validation_mse_mm2
    for axis, ref, act in (("x", trace.x_ref_mm, trace.x_mm), ("y", trace.y_ref_mm, trace.y_mm)):
        e = following_error(ref, act)
        # far below the following error's own spread: the twin is nearly linear
        assert 0 < mse[axis] < 1e-2 * float(np.var(e[e.size // 2:]))
    back = MachineModel.load(model.save(tmp_path / "arx"))
    assert back.validation_mse_mm2 == mse
