"""Train a machine model (one NARX per axis) from a recorded trace.

This is the paper's selling point: data from normal machine operation is
enough. The trace (:mod:`models.traces`) is split in time: the first half
trains, the second half validates (early stopping and the metrics in the card).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np

from models.artifacts import MachineModel, axis_signals, training_data_sha256
from models.calibration import DEFAULT_COVERAGE, CalibrationError, calibrate, trace_residual
from models.errors import TraceError
from models.linear_arx import ArxRegressor
from models.narx import NarxRegressor
from models.traces import Trace

__all__ = ["FitReport", "fit_arx_model", "fit_machine_model", "trace_sha256"]

logger = logging.getLogger(__name__)

#: Fewest samples a trace must have to train on (both halves together).
MIN_TRAINING_SAMPLES = 20_000


@dataclass(frozen=True)
class FitReport:
    """Validation figures of a fitted machine model (free-run MSE, mm^2, per axis)."""

    narx_free_run_mse_mm2: dict[str, float]
    series_parallel_free_run_mse_mm2: dict[str, float]
    arx_free_run_mse_mm2: dict[str, float]
    training_time_s: dict[str, float]
    n_train: int
    n_validation: int

    def to_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def trace_sha256(trace: Trace) -> str:
    """Hash of a trace's commanded and measured positions (the card's training-data hash)."""
    return training_data_sha256(trace.x_ref_mm, trace.y_ref_mm, trace.x_mm, trace.y_mm)


def fit_machine_model(
    trace: Trace,
    *,
    name: str = "model",
    series_parallel_epochs: int = 200,
    parallel_epochs: int = 200,
    random_state: int = 0,
    progress: bool = True,
    source: str | None = None,
    coverage: float = DEFAULT_COVERAGE,
    machine_fingerprint: str | None = None,
    **narx_params: Any,
) -> tuple[MachineModel, FitReport]:
    """Fit X and Y NARX models on the first half of ``trace``, validate on the second.

    Parameters
    ----------
    trace : Trace
        Commanded and measured positions at a fixed period.
    name : str
        Name written to the model card.
    series_parallel_epochs, parallel_epochs : int
        Maximum epochs of the two training stages (early stopping applies).
    random_state : int
        Seed of the initial weights.
    source : str, optional
        Where the trace came from (file name), for the card.
    coverage : float
        Coverage of the calibrated margin (:mod:`models.calibration`), computed on
        windows of the validation half (the model runs free over the whole trace;
        the second half only chose when to stop training).
    machine_fingerprint : str, optional
        The machine the trace was recorded on, when the trace does not carry it.
    **narx_params
        Further :class:`NarxRegressor` hyperparameters (delays, hidden size, ...).

    Returns
    -------
    (MachineModel, FitReport)
    """
    n = trace.n_samples
    if n < MIN_TRAINING_SAMPLES:
        raise TraceError(
            f"{n} samples is too short to train on: need at least {MIN_TRAINING_SAMPLES} "
            f"({MIN_TRAINING_SAMPLES * trace.sample_period_s:.1f} s at this period)",
            file=source,
        )
    half = n // 2
    ux, ex, uy, ey = axis_signals(
        trace.x_ref_mm, trace.y_ref_mm, trace.x_mm, trace.y_mm, trace.sample_period_s
    )
    for label, e in (("ex_mm", ex), ("ey_mm", ey)):
        if float(np.std(e[:half])) == 0.0:
            raise TraceError(
                "the following error is constant in the training half: nothing to learn",
                file=source,
                field=label,
            )
    regs: dict[str, NarxRegressor] = {}
    fr, sp, arx, times = {}, {}, {}, {}
    for axis, u, e in (("x", ux, ex), ("y", uy, ey)):
        logger.info("training %s axis on %d samples", axis, half)
        reg = NarxRegressor(
            series_parallel_epochs=series_parallel_epochs,
            parallel_epochs=parallel_epochs,
            progress=progress,
            random_state=random_state,
            **narx_params,
        ).fit(u[:half], e[:half], u[half:], e[half:])
        regs[axis] = reg
        fr[axis] = float(reg.metrics_["free_run_mse_mm2"])
        sp[axis] = float(reg.metrics_["series_parallel_free_run_mse_mm2"])
        lin = ArxRegressor(
            input_delays=reg.input_delays, feedback_delays=reg.feedback_delays
        ).fit(u[:half], e[:half])
        arx[axis] = lin.score(u[half:], e[half:])
        times[axis] = float(reg.training_time_s_)
    model = MachineModel.from_regressors(
        regs["x"],
        regs["y"],
        name=name,
        training_data_sha256=trace_sha256(trace),
        training_data={
            "source": source,
            "n_samples": n,
            "n_train": half,
            "n_validation": n - half,
            "split": "first half trains, second half validates",
            "machine_fingerprint": trace.machine_fingerprint or machine_fingerprint,
            "arx_free_run_mse_mm2": arx,
        },
        sample_period_s=trace.sample_period_s,
    )
    res = trace_residual(model, trace.x_ref_mm, trace.y_ref_mm, trace.x_mm, trace.y_mm,
                         trace.sample_period_s, score_from=half)
    try:
        cal = calibrate([res.window_scores_mm], coverage=coverage,
                        window_s=res.window * trace.sample_period_s,
                        sources=[f"validation half of the training trace ({source or 'trace'})"],
                        residual_rms_mm=res.rms_mm)
        model.card["calibration"] = cal.to_dict()
    except CalibrationError as err:
        logger.warning("no calibrated margin: %s", err)
    report = FitReport(fr, sp, arx, times, half, n - half)
    return model, report


def fit_arx_model(trace: Trace, *, name: str = "arx") -> MachineModel:
    """A least-squares linear ARX per axis: first half of ``trace`` fits, second validates.

    Fitted in about a second (no training loop): the stand-in model of tests and
    benchmarks that must not depend on the shipped NARX, and a linear baseline to
    compare a trained model with. Validation metrics go into the model card.
    """
    half = len(trace.t_s) // 2
    ux, ex, uy, ey = axis_signals(
        trace.x_ref_mm, trace.y_ref_mm, trace.x_mm, trace.y_mm, trace.sample_period_s
    )
    regs = [ArxRegressor().fit(u[:half], e[:half], u[half:], e[half:])
            for u, e in ((ux, ex), (uy, ey))]
    return MachineModel.from_regressors(
        *regs, name=name, training_data_sha256=trace_sha256(trace),
        sample_period_s=trace.sample_period_s,
    )

