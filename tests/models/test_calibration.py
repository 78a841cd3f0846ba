"""Split-conformal margins (models.calibration) and the days of the twin."""

from __future__ import annotations

import math

import numpy as np
import pytest

from models.calibration import (
    CalibrationError,
    calibrate,
    conformal_quantile,
    margin_at,
    motion_normal,
    window_scores,
)
from models.errors import ModelFileError
from models.twin import MachineParams


def test_conformal_quantile_is_the_ceil_n_plus_1_coverage_order_statistic() -> None:
    scores = np.arange(1.0, 200.0)  # 199 scores 1..199
    # ceil(200 * 0.99) = 198 -> the 198th smallest
    assert conformal_quantile(scores, 0.99) == 198.0
    assert conformal_quantile(scores, 0.5) == 100.0
    assert conformal_quantile(np.arange(50.0), 0.99) == math.inf   # 51 * 0.99 > 50
    with pytest.raises(CalibrationError, match="coverage"):
        conformal_quantile(scores, 1.0)


def test_coverage_holds_on_fresh_draws() -> None:
    # exchangeable heavy-tailed scores: the quantile covers >= 99 % of new windows
    rng = np.random.default_rng(0)
    hits = []
    for _ in range(200):
        cal = np.abs(rng.standard_t(2, 300))
        q = conformal_quantile(cal, 0.99)
        hits.append(np.mean(np.abs(rng.standard_t(2, 2000)) <= q))
    assert np.mean(hits) >= 0.99 - 0.002   # the guarantee is marginal, +- Monte Carlo
    assert np.mean(hits) < 0.997           # and not grossly conservative (n = 300)


def test_calibrate_refuses_too_few_windows_and_the_card_gives_other_coverages() -> None:
    with pytest.raises(CalibrationError, match="50 calibration windows are too few for "
                       "coverage 0.99: need at least 99"):
        calibrate([np.ones(50)])
    cal = calibrate([np.arange(1.0, 101.0) * 1e-3, np.arange(101.0, 200.0) * 1e-3],
                    sources=["a", "b"])
    card = {"calibration": cal.to_dict()}
    assert card["calibration"]["n_calibration"] == 199
    assert margin_at(card) == (pytest.approx(0.198), 0.99)
    assert margin_at(card, 0.9)[0] == pytest.approx(0.180)
    with pytest.raises(CalibrationError, match="too few"):
        margin_at(card, 0.999)
    from models.calibration import card_calibration

    with pytest.raises(ModelFileError, match="calibration.margin_mm"):
        card_calibration({"calibration": {"coverage": 0.99, "margin_mm": "x",
                                          "n_calibration": 3}})


def test_window_scores_use_the_normal_component() -> None:
    pred = np.zeros((8, 2))
    true = np.zeros((8, 2))
    true[2] = [3e-3, 4e-3]
    assert window_scores(pred, true, window=4).tolist() == pytest.approx([5e-3, 0.0])
    normal = np.tile([0.0, 1.0], (8, 1))
    assert window_scores(pred, true, window=4, normal=normal).tolist() == pytest.approx(
        [4e-3, 0.0])
    n, moving = motion_normal(np.array([10.0, 0.0, 0.1]), np.array([0.0, 5.0, 0.0]))
    assert n.tolist() == [[0.0, 1.0], [-1.0, 0.0], [0.0, 0.0]]
    assert moving.tolist() == [True, True, False]


def test_the_twin_is_another_machine_every_day() -> None:
    from models.twin import simulate_machine

    params = MachineParams.default()
    days = [params.day(seed) for seed in range(10)]
    payloads = [d.payload_kg for d in days]
    assert 0.0 <= min(payloads) and max(payloads) <= params.payload_max_kg
    assert max(payloads) - min(payloads) > 0.3
    factors = np.array([d.friction_factor for d in days])
    assert factors.min() >= 0.8 and factors.max() <= 1.2 and np.ptp(factors) > 0.15
    assert params.day(3) == params.day(3)
    # the same slow reversal on two days: the friction change shows in the error
    t = np.arange(8000) * 250e-6
    ref = 600.0 + 2.0 * np.sin(2 * np.pi * 0.5 * t)
    err = [np.abs(ref - simulate_machine(params, ref, ref, seed=s).x_mm).max()
           for s in range(4)]
    assert np.ptp(err) > 1e-4   # > 0.1 um between days (was <= 0.07 um with noise only)
    # a machine without variation is the same machine every day (up to the noise)
    fixed = MachineParams.from_json({"payload_max_kg": 0.0, "friction_day_variation": 0.0,
                                     "viscous_day_variation": 0.0})
    assert fixed.day(1).payload_kg == 0.0 and fixed.day(1).friction_factor == (1.0, 1.0)


def test_check_model_refuses_a_trace_at_another_period_or_too_short() -> None:
    from pathlib import Path

    from models.artifacts import load_model
    from models.errors import TraceError
    from models.model_check import check_model
    from models.traces import Trace

    model = load_model(Path(__file__).resolve().parents[1] / "data" / "models" / "narx-2026-12")
    t = np.arange(4000) * 1e-3
    slow = Trace(t, 600 + t, 600 + t, 600 + t, 600 + t)
    with pytest.raises(TraceError, match="sample period is 1000 us, the model works at 250 us"):
        check_model(model, slow, source="slow.parquet")
    t = np.arange(4000) * 250e-6
    short = Trace(t, 600 + t, 600 + t, 600 + t, 600 + t)
    with pytest.raises(TraceError, match="4 windows of 0.25 s, at least 20 are needed"):
        check_model(model, short)
