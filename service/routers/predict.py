"""``/v1/predict``: the model's following and contour errors of a given profile."""

from __future__ import annotations

import time
from typing import Any

from fastapi import APIRouter

from service import engine
from service.deps import ServicesDep
from service.errors import ServiceBusy, responses
from service.schemas import PredictRequest, PredictResult

__all__ = ["router"]

router = APIRouter(prefix="/v1/predict", tags=["predict"])


@router.post(
    "",
    response_model=PredictResult,
    responses=responses(400, 401, 404, 413, 422, 501, 503),
    summary="Predict the errors of a feedrate profile",
)
def predict(body: PredictRequest, services: ServicesDep) -> Any:
    """Predicted following errors (x, y) and contour error at every sample.

    ``profiles`` holds one profile per cutting segment: a timed profile
    ``{"sample_period_s", "s_mm"}`` or a feed table ``{"feed_table": {"s_mm",
    "feed_mm_s"}}``, so a CAM can check its own feedrates. Profiles are read at
    the model's sample period (250 us for the shipped one): a profile stating
    another period is refused (422, naming both); a feed table is timed at it.
    Each segment's answer says whether its profile keeps within the axis limits
    (``limits``: the largest limit ratio, which limit and where); beyond them
    the prediction is outside anything the model knows (``within_limits``,
    ``warnings``).
    """
    settings = services.settings
    request = body.model_dump(mode="json", exclude_none=True)
    request["model"] = body.model or settings.default_model
    engine.load_program(request["toolpath"])  # 422 on a bad toolpath
    engine.get_model(request["model"], settings.models_dir)  # 404 before any work
    if not services.sync_slots.acquire(blocking=False):
        raise ServiceBusy("all synchronous slots are busy; retry later",
                          retry_after_s=settings.retry_after_s)
    t0 = time.perf_counter()
    status_label = "error"
    try:
        result = engine.predict(request, settings.models_dir)
        status_label = "ok"
        return result
    finally:
        services.sync_slots.release()
        services.metrics.solve_time.labels("predict", status_label).observe(
            time.perf_counter() - t0
        )
