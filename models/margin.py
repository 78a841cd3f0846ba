"""The shipped default model, and the margin the planner keeps for a model's error.

:func:`model_margin_mm` reads a model card (:mod:`models.artifacts`): the calibrated
split-conformal margin when the card has one, else a figure from the validation
metrics. The planner (:mod:`optimizer.planning.pipeline`) plans within ``tolerance - margin``.
"""

from __future__ import annotations

import logging
import math
from typing import Any

import numpy as np

from models.artifacts import DEFAULT_MODEL_DIR, MachineModel, model_margin

__all__ = ["MARGIN_SIGMAS", "load_default_model", "model_card", "model_margin_mm"]

logger = logging.getLogger(__name__)

#: Margin in RMS validation errors: the twin's actual max contour error lies 0.5..2 RMS
#: above the predicted one.
MARGIN_SIGMAS = 3.0


def load_default_model() -> MachineModel:
    """The shipped default model (``models/registry/default/``)."""
    return MachineModel.load(DEFAULT_MODEL_DIR)


def model_card(model: Any) -> dict[str, Any]:
    """``model.card`` when it is a dict (a loaded :class:`MachineModel`), else ``{}``."""
    card = getattr(model, "card", None)
    return card if isinstance(card, dict) else {}


def model_margin_mm(model: Any, *, n_sigma: float = MARGIN_SIGMAS) -> float:
    """Margin kept inside the tolerance for the model's prediction error, mm.

    A card with a ``calibration`` entry gives its calibrated margin: the
    split-conformal quantile, at the card's coverage, of the contour-error
    residual over held-out windows (:func:`models.artifacts.model_margin`).
    Otherwise the larger of two figures from the model card:

    * ``n_sigma`` times the RMS validation error: the contour-error prediction
      MSE when the card has one (``card["metrics"]["contour_mse_mm2"]``), else
      the mean of the X and Y free-run following-error MSEs on the validation
      half (``card["axes"][ax]["metrics"]["free_run_mse_mm2"]``);
    * the worst case seen on the validation half,
      ``hypot(max|e_x - e_x,pred|, max|e_y - e_y,pred|)``
      (``card["axes"][ax]["metrics"]["free_run_max_abs_error_mm"]``): the contour
      error is the normal component of the following-error vector, so its
      prediction error is at most the length of the vector of axis errors.

    The prediction error has heavy tails (friction glitches at axis reversals:
    on the default model the worst case is about 20 RMS), so an RMS margin
    alone lets the twin exceed very tight tolerances at reversals while the
    prediction holds them; the worst-case term closes that gap. 0 (with a
    warning) when the card has no metrics.
    """
    card = model_card(model)
    calibrated = model_margin(card)
    if calibrated is not None:
        # split-conformal quantile of the contour-error residual (models.calibration)
        return calibrated[0]
    axes = card.get("axes", {}) if isinstance(card.get("axes"), dict) else {}

    def axis_metric(ax: str, key: str) -> float | None:
        value = axes.get(ax, {}).get("metrics", {}).get(key)
        return float(value) if isinstance(value, int | float) and math.isfinite(value) else None

    raw_metrics = card.get("metrics")
    metrics: dict[str, Any] = raw_metrics if isinstance(raw_metrics, dict) else {}
    contour = metrics.get("contour_mse_mm2")
    if isinstance(contour, int | float) and math.isfinite(contour):
        rms_margin = float(n_sigma * math.sqrt(contour))
    else:
        per_axis = getattr(model, "validation_mse_mm2", None)
        if not isinstance(per_axis, dict):
            per_axis = {ax: axis_metric(ax, "free_run_mse_mm2") for ax in ("x", "y")}
        vals = [float(v) for v in per_axis.values() if isinstance(v, int | float)]
        rms_margin = float(n_sigma * math.sqrt(float(np.mean(vals)))) if vals else 0.0
    wx, wy = (axis_metric(ax, "free_run_max_abs_error_mm") for ax in ("x", "y"))
    worst_margin = math.hypot(wx, wy) if wx is not None and wy is not None else 0.0
    if rms_margin == 0.0 and worst_margin == 0.0:
        logger.warning("model card has no validation metrics: margin 0")
    return max(rms_margin, worst_margin)
