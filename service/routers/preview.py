"""Views of one optimize item for the page at ``/``: its drawing data and the feed override.

``GET /v1/jobs/{job_id}/preview``: a bounded subset of the samples (what the
page draws). ``GET /v1/jobs/{job_id}/override``: the uniform feed override of
the jerk-limited plan that holds the same tolerance (what the optimized cycle
time is set against).
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, HTTPException, Query

from service import engine
from service.deps import Services, ServicesDep
from service.errors import ServiceBusy, TooLarge, responses
from service.jobs.store import JobState
from service.override import feed_override
from service.preview import DEFAULT_POINTS, MAX_POINTS, MIN_POINTS, preview

__all__ = ["router"]

router = APIRouter(prefix="/v1/jobs", tags=["jobs"])


def _item(services: Services, job_id: str, item: int) -> tuple[dict[str, Any], dict[str, Any]]:
    """The request and the stored outcome of item ``item`` of a finished optimize job."""
    record = services.store.get(job_id)
    if record is None:
        raise HTTPException(status_code=404, detail=f"no job {job_id}")
    if record.kind != "optimize":
        raise HTTPException(status_code=409, detail=f"a {record.kind} job has no plan to view")
    if record.state not in (JobState.SUCCEEDED, JobState.FAILED) or record.result is None:
        raise HTTPException(status_code=409, detail=f"job {job_id} is {record.state.value}, "
                            "results exist once it succeeded or failed")
    if item >= record.n_items:
        raise HTTPException(status_code=404, detail=f"the job has no item {item}")
    entry = services.store.items(job_id, index=item)[0]
    if entry["status"] != "ok":
        raise HTTPException(status_code=409, detail=f"item {item} failed: "
                            f"{entry['error'].get('detail') or entry['error'].get('message')}")
    return record.items[item], entry


@router.get("/{job_id}/preview", responses=responses(401, 404, 409, 422),
            summary="Drawing data of one optimize item")
def get_preview(
    job_id: str,
    services: ServicesDep,
    item: Annotated[int, Query(ge=0, le=1_000_000)] = 0,
    max_points: Annotated[int, Query(ge=MIN_POINTS, le=MAX_POINTS)] = DEFAULT_POINTS,
) -> dict[str, Any]:
    """Totals, each segment's outcome and at most about ``max_points`` samples.

    The samples (arc length, axis setpoints, feed, predicted contour error)
    are a subset of the stored result's, chosen so that no peak of the contour
    error is lost: what the page at ``/`` draws. The full result is
    ``GET /v1/jobs/{job_id}/result``.
    """
    _, entry = _item(services, job_id, item)
    return {"id": job_id, "item": item, **preview(entry["result"], max_points)}


@router.get("/{job_id}/override", responses=responses(401, 404, 409, 413, 422, 503),
            summary="The feed override that holds the same tolerance")
def get_override(
    job_id: str,
    services: ServicesDep,
    item: Annotated[int, Query(ge=0, le=1_000_000)] = 0,
) -> dict[str, Any]:
    """The largest uniform feed override of the jerk-limited plan that holds the tolerance.

    The same model and target as the optimizer (predicted contour error within
    tolerance minus margin, every axis limit held), one factor for the whole
    program: ``factor``, ``cycle_time_s``, ``jerk_limited_cycle_time_s`` (at
    100 %), ``max_contour_error_mm``; ``factor`` is null when no override down
    to 5 % holds. Plans the jerk-limited profiles again (a fraction of the
    optimization's time), under one of the synchronous solver slots.
    """
    request, entry = _item(services, job_id, item)
    settings = services.settings
    motion_s = float(entry["result"].get("totals", {}).get("cycle_time_s") or 0.0)
    if motion_s > settings.sync_max_motion_s:
        raise TooLarge(f"item {item} has {motion_s:.0f} s of motion; the override is planned "
                       f"for at most {settings.sync_max_motion_s:g} s")
    if not services.sync_slots.acquire(blocking=False):
        raise ServiceBusy("all synchronous solver slots are busy; retry later",
                          retry_after_s=settings.retry_after_s)
    try:
        answer = feed_override(request, entry["result"], settings.models_dir)
    except engine.ResultMismatch as err:
        raise HTTPException(status_code=409, detail=f"item {item}: {err}") from None
    finally:
        services.sync_slots.release()
    return {"id": job_id, "item": item, **answer}
