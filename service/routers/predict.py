"""``/v1/predict``: the model's following and contour errors of a given profile."""

from __future__ import annotations

import time
from concurrent.futures import TimeoutError as FuturesTimeout
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from fastapi import APIRouter

from service import engine
from service.deps import ServicesDep
from service.errors import (
    ServiceBusy,
    SolverFailed,
    SolverTimeLimit,
    outcome_or_raise,
    responses,
)
from service.schemas import PredictRequest, PredictResult

__all__ = ["router"]

router = APIRouter(prefix="/v1/predict", tags=["predict"])


@router.post(
    "",
    response_model=PredictResult,
    responses=responses(400, 401, 404, 413, 422, 500, 503, 504),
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
    ``warnings``). Runs in the solver processes (or threads, by setting) under
    the synchronous slots and time limit, like ``/v1/optimize``.
    """
    settings = services.settings
    request = body.model_dump(mode="json", exclude_none=True)
    request["model"] = body.model or settings.default_model
    engine.load_program(request["toolpath"])  # 422 on a bad toolpath
    engine.get_model(request["model"], settings.models_dir)  # 404 before any work
    if not services.sync_slots.take(settings.sync_queue_s):
        raise ServiceBusy("all synchronous slots are busy; retry later",
                          retry_after_s=settings.retry_after_s)
    t0 = time.perf_counter()
    status_label = "error"
    options = {"models_dir": str(settings.models_dir.resolve()),
               "time_limit_s": settings.sync_time_limit_s}
    route_timeout_s = settings.sync_time_limit_s + settings.solver_grace_s + 60.0
    try:
        future = services.solver.submit_item("predict", request, options)
        try:
            outcome = future.result(timeout=route_timeout_s)
        except FuturesTimeout:
            future.cancel()
            raise SolverTimeLimit(f"time_limit: the prediction did not answer within "
                                  f"{route_timeout_s:.0f} s and was stopped") from None
        except BrokenProcessPool:
            raise SolverFailed("the solver process died") from None
        result = outcome_or_raise(outcome)
        status_label = "ok"
        return result
    finally:
        services.sync_slots.release()
        services.metrics.solve_time.labels("predict", status_label).observe(
            time.perf_counter() - t0
        )
