"""``/health`` (compose's healthcheck) and ``/metrics`` (Prometheus)."""

from __future__ import annotations

import logging
from importlib.metadata import PackageNotFoundError, version

from fastapi import APIRouter, Depends
from fastapi.responses import JSONResponse, Response

from service.auth import require_api_key
from service.deps import Services, ServicesDep
from service.errors import ERROR_RESPONSES
from service.jobs.store import JobState
from service.metrics import CONTENT_TYPE
from service.schemas import Health

__all__ = ["router"]

logger = logging.getLogger(__name__)

router = APIRouter(tags=["health"])

try:
    _VERSION = version("contourfeed")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    _VERSION = "0+unknown"


@router.get(
    "/health",
    response_model=Health,
    responses={503: {"model": Health, "description": "The job store does not answer.",
                     "headers": ERROR_RESPONSES[503]["headers"]}},
    summary="Liveness and readiness",
)
def health(services: ServicesDep) -> Health | JSONResponse:
    """``ok`` when the job store answers; 503 (``degraded``) when it does not."""
    worker = services.worker is not None and services.worker.is_alive
    try:
        counts = services.store.counts()
    except Exception as err:
        logger.warning("health: job store unreachable: %s", err)
        body = Health(status="degraded", database=f"error: {type(err).__name__}",
                      executor=services.executor.name, worker=worker, version=_VERSION)
        return JSONResponse(status_code=503, content=body.model_dump(),
                            headers={"Retry-After": str(services.settings.retry_after_s)})
    return Health(
        status="ok",
        database="ok",
        executor=services.executor.name,
        worker=worker,
        queued_jobs=counts[JobState.QUEUED],
        running_jobs=counts[JobState.RUNNING],
        solver_warm=_solver_warm(services),
        version=_VERSION,
    )


def _solver_warm(services: Services) -> bool | None:
    """``True`` once every solver's warm-up has run and succeeded; ``None`` without one."""
    if not services.warm_ups:
        return None
    return all(f.done() and not f.cancelled() and f.exception() is None
               and f.result().get("status") == "ok" for f in services.warm_ups)


@router.get(
    "/metrics",
    dependencies=[Depends(require_api_key)],
    response_class=Response,
    responses={200: {"content": {CONTENT_TYPE.split(";")[0]: {"schema": {"type": "string"}}},
                     "description": "Prometheus text exposition."},
               401: ERROR_RESPONSES[401]},
    summary="Prometheus metrics",
)
def metrics(services: ServicesDep) -> Response:
    """Requests by route and status, latency, solve times, jobs by state (queue depth).

    Needs an API key when the server has keys (the counts tell what the service
    is used for); ``/health`` stays open for load balancers and compose."""
    return Response(services.metrics.render(), media_type=CONTENT_TYPE)
