"""``/v1/optimize``: synchronous feedrate optimization of small toolpaths."""

from __future__ import annotations

import logging
import time
from concurrent.futures import TimeoutError as FuturesTimeout
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from fastapi import APIRouter, Response
from fastapi.responses import JSONResponse

from service import engine
from service.auth import CallerDep
from service.deps import ServicesDep
from service.errors import (
    ServiceBusy,
    SolverFailed,
    SolverTimeLimit,
    TooLarge,
    outcome_or_raise,
    responses,
)
from service.routers.jobs import submit_job
from service.schemas import JobStatus, OptimizeRequest, OptimizeResult

__all__ = ["router"]

logger = logging.getLogger(__name__)

router = APIRouter(prefix="/v1/optimize", tags=["optimize"])


def count_values(value: Any) -> int:
    """Numbers in the lists of a JSON-ready result (its per-sample arrays), recursively."""
    if isinstance(value, dict):
        return sum(count_values(item) for item in value.values())
    if isinstance(value, list):
        if value and not isinstance(value[0], (dict, list)):
            return len(value)
        return sum(count_values(item) for item in value)
    return 0


@router.post(
    "",
    response_model=OptimizeResult,
    responses={
        202: {"model": JobStatus, "description": "Too large to answer now: queued as a job."},
        **responses(400, 401, 404, 413, 422, 500, 503, 504),
    },
    summary="Optimize the feedrate of a toolpath",
)
def optimize(body: OptimizeRequest, services: ServicesDep, response: Response,
             caller: CallerDep) -> Any:
    """The fastest profile whose predicted contour error stays within ``tolerance_mm``.

    Solved here within the server's synchronous time limit (a result with
    status ``time_limit`` when it runs out). A toolpath longer than the
    synchronous size is refused with 413 and a pointer to ``POST /v1/jobs``,
    or queued as a job (202) when ``oversize`` (or the server) says ``job``.
    A plain ``def`` route: the solve runs in a pool of solver processes (or
    threads, by setting), never on the event loop; at most
    ``max_sync_requests`` run at once; a call waits up to ``sync_queue_s`` for a
    slot (503 with ``Retry-After`` after that, or at once when ``max_sync_queue``
    calls wait already). A solve still running ``solver_grace_s`` after its time
    limit has its process killed and answers 504 (``status``: ``time_limit``).
    """
    settings = services.settings
    item = body.model_dump(mode="json", exclude_none=True, exclude={"oversize"})
    item["model"] = body.model or settings.default_model
    # 422 on a bad toolpath, 413 beyond the caps
    size = engine.program_size(item["toolpath"], join=body.join)
    length_mm, n_segments = size["length_mm"], size["n_segments"]
    engine.get_model(item["model"], settings.models_dir)  # 404 before any solver work
    motion_s = engine.min_motion_time_s(length_mm, item.get("limits"))
    if motion_s > settings.max_motion_s:
        raise TooLarge(
            f"the toolpath needs at least {motion_s:.0f} s of motion at these limits "
            f"({length_mm:.0f} mm); at most {settings.max_motion_s:.0f} s are accepted "
            f"(the server setting CONTOURFEED_MAX_MOTION_S raises it)"
        )
    if (length_mm > settings.sync_max_length_mm or motion_s > settings.sync_max_motion_s
            or n_segments > settings.sync_max_segments):
        policy = body.oversize or settings.oversize_policy
        if policy == "job":
            status = submit_job(services, "optimize", [item], response, caller)
            return JSONResponse(status_code=202, content=status.model_dump(mode="json"),
                                headers={"Location": response.headers["Location"]})
        raise TooLarge(
            f"the toolpath is {length_mm:.0f} mm long in {n_segments} segments (at least "
            f"{motion_s:.1f} s of motion); synchronous optimization takes at most "
            f"{settings.sync_max_length_mm:.0f} mm, {settings.sync_max_motion_s:.0f} s and "
            f"{settings.sync_max_segments} segments (CONTOURFEED_SYNC_MAX_SEGMENTS): submit it "
            "to POST /v1/jobs "
            '({"kind": "optimize", "items": [<this body>]}) or send "oversize": "job"',
            jobs_url="/v1/jobs",
        )
    limit_s = settings.sync_time_limit_s
    item["time_limit_s"] = min(body.time_limit_s or limit_s, limit_s)
    if not services.sync_slots.take(settings.sync_queue_s):
        raise ServiceBusy("all synchronous solver slots are busy; retry later or use /v1/jobs",
                          retry_after_s=settings.retry_after_s)
    t0 = time.perf_counter()
    status_label = "error"
    options = {"models_dir": str(settings.models_dir.resolve())}
    # the solver process is killed at time limit + grace; beyond that the route gives up too
    # (a process that does not even start), and cancelling the future stops the solve
    route_timeout_s = item["time_limit_s"] + settings.solver_grace_s + 60.0
    try:
        future = services.solver.submit_item("optimize", item, options)
        try:
            outcome = future.result(timeout=route_timeout_s)
        except FuturesTimeout:
            future.cancel()
            status_label = "time_limit"
            raise SolverTimeLimit(f"time_limit: the solver did not answer within "
                                  f"{route_timeout_s:.0f} s and was stopped") from None
        except BrokenProcessPool:
            raise SolverFailed("the solver process died") from None
        if outcome.get("error_kind") == "time_limit":
            status_label = "time_limit"
        result = engine.answer_result(item, outcome_or_raise(outcome))
        status_label = str(result.get("status", "ok"))
        values = count_values(result)
        if values > settings.max_answer_values:
            status_label = "too_large"
            raise TooLarge(
                f"the result holds {values} numbers (about {values * 20 / 2**20:.0f} MB of "
                f"JSON); synchronous answers hold at most {settings.max_answer_values} "
                "(CONTOURFEED_MAX_ANSWER_VALUES): submit it to POST /v1/jobs and fetch the "
                "result as CSV", jobs_url="/v1/jobs")
        return result
    finally:
        services.sync_slots.release()
        services.metrics.solve_time.labels("optimize", status_label).observe(
            time.perf_counter() - t0
        )
