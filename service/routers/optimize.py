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
from service.deps import ServicesDep
from service.errors import ServiceBusy, SolverFailed, TooLarge, outcome_or_raise, responses
from service.routers.jobs import submit_job
from service.schemas import JobStatus, OptimizeRequest, OptimizeResult

__all__ = ["router"]

logger = logging.getLogger(__name__)

router = APIRouter(prefix="/v1/optimize", tags=["optimize"])


@router.post(
    "",
    response_model=OptimizeResult,
    responses={
        202: {"model": JobStatus, "description": "Too large to answer now: queued as a job."},
        **responses(400, 401, 404, 413, 422, 500, 501, 503),
    },
    summary="Optimize the feedrate of a toolpath",
)
def optimize(body: OptimizeRequest, services: ServicesDep, response: Response) -> Any:
    """The fastest profile whose predicted contour error stays within ``tolerance_mm``.

    Solved here within the server's synchronous time limit (a result with
    status ``time_limit`` when it runs out). A toolpath longer than the
    synchronous size is refused with 413 and a pointer to ``POST /v1/jobs``,
    or queued as a job (202) when ``oversize`` (or the server) says ``job``.
    A plain ``def`` route: the solve runs in a pool of solver processes (or
    threads, by setting), never on the event loop; at most
    ``max_sync_requests`` run at once (503 beyond).
    """
    settings = services.settings
    item = body.model_dump(mode="json", exclude_none=True, exclude={"oversize"})
    item["model"] = body.model or settings.default_model
    length_mm = engine.program_length_mm(item["toolpath"])  # 422 on a bad toolpath
    engine.get_model(item["model"], settings.models_dir)  # 404 before any solver work
    motion_s = engine.min_motion_time_s(length_mm, item.get("limits"))
    if motion_s > settings.max_motion_s:
        raise TooLarge(
            f"the toolpath needs at least {motion_s:.0f} s of motion at these limits "
            f"({length_mm:.0f} mm); at most {settings.max_motion_s:.0f} s are accepted "
            f"(the server setting CONTOURFEED_MAX_MOTION_S raises it)"
        )
    if length_mm > settings.sync_max_length_mm or motion_s > settings.sync_max_motion_s:
        policy = body.oversize or settings.oversize_policy
        if policy == "job":
            status = submit_job(services, "optimize", [item], response)
            return JSONResponse(status_code=202, content=status.model_dump(mode="json"),
                                headers={"Location": response.headers["Location"]})
        raise TooLarge(
            f"the toolpath is {length_mm:.0f} mm long (at least {motion_s:.1f} s of motion); "
            f"synchronous optimization takes at most {settings.sync_max_length_mm:.0f} mm and "
            f"{settings.sync_max_motion_s:.0f} s: submit it to POST /v1/jobs "
            '({"kind": "optimize", "items": [<this body>]}) or send "oversize": "job"',
            jobs_url="/v1/jobs",
        )
    limit_s = settings.sync_time_limit_s
    item["time_limit_s"] = min(body.time_limit_s or limit_s, limit_s)
    if not services.sync_slots.acquire(blocking=False):
        raise ServiceBusy("all synchronous solver slots are busy; retry later or use /v1/jobs",
                          retry_after_s=settings.retry_after_s)
    t0 = time.perf_counter()
    status_label = "error"
    options = {"models_dir": str(settings.models_dir.resolve())}
    try:
        future = services.solver.submit_item("optimize", item, options)
        try:
            outcome = future.result(timeout=2 * limit_s + 120.0)
        except FuturesTimeout:
            raise ServiceBusy(f"the solver did not answer within {2 * limit_s + 120.0:.0f} s",
                              retry_after_s=settings.retry_after_s) from None
        except BrokenProcessPool:
            raise SolverFailed("the solver process died") from None
        result = outcome_or_raise(outcome)
        status_label = str(result.get("status", "ok"))
        return result
    finally:
        services.sync_slots.release()
        services.metrics.solve_time.labels("optimize", status_label).observe(
            time.perf_counter() - t0
        )
