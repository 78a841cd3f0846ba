"""``/v1/jobs``: durable batch jobs (submit, status, result and exports, cancel)."""

from __future__ import annotations

import logging
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Body, HTTPException, Query, Response
from fastapi.responses import PlainTextResponse

from models.errors import ContourfeedError
from service import engine
from service.auth import Caller, CallerDep
from service.deps import Services, ServicesDep
from service.errors import ServiceBusy, TooLarge, responses
from service.jobs.store import JobRecord, JobState, JobStore
from service.schemas import JobResult, JobStatus, JobSubmit

__all__ = ["router", "submit_job", "job_status"]

logger = logging.getLogger(__name__)

router = APIRouter(prefix="/v1/jobs", tags=["jobs"])

def job_status(record: JobRecord, store: JobStore | None = None) -> JobStatus:
    """The API view of a job record (with each item's outcome when ``store`` is given)."""
    base = f"/v1/jobs/{record.id}"
    status: dict[str, Any] = {
        "id": record.id,
        "kind": record.kind,
        "state": record.state.value,
        "n_items": record.n_items,
        "items_done": record.items_done,
        "progress": record.progress,
        "attempts": record.attempts,
        "max_attempts": record.max_attempts,
        "created_at": record.created_s,
        "started_at": record.started_s,
        "finished_at": record.finished_s,
        "error": record.error,
        "links": {"self": base, "result": f"{base}/result"},
    }
    if record.result is not None:
        status["n_ok"] = record.result["n_ok"]
        status["n_error"] = record.result["n_error"]
        if store is not None:
            status["items"] = store.item_statuses(record.id)
    return JobStatus.model_validate(status)


def submit_job(
    services: Services, kind: str, items: list[dict[str, Any]], response: Response,
    caller: Caller | None = None,
) -> JobStatus:
    """Queue a job (or find the same one of the same caller) and set status 201/200 and
    ``Location``."""
    settings = services.settings
    queued = services.store.counts()[JobState.QUEUED]
    if queued >= settings.max_queued_jobs:
        raise ServiceBusy(
            f"the job queue is full ({queued} queued jobs); retry later",
            retry_after_s=settings.retry_after_s,
        )
    owner = caller.owner if caller is not None else None
    record, created = services.store.submit(kind, items, max_attempts=settings.max_attempts,
                                            owner=owner)
    response.status_code = 201 if created else 200
    response.headers["Location"] = f"/v1/jobs/{record.id}"
    return job_status(record)


def _get(services: Services, job_id: str, caller: Caller) -> JobRecord:
    """The job, if ``caller`` may see it (another key's job is 404, as if there were none)."""
    record = services.store.get(job_id)
    if record is None or not caller.may_see(record.owner):
        raise HTTPException(status_code=404, detail=f"no job {job_id}")
    return record


@router.post(
    "",
    status_code=201,
    response_model=JobStatus,
    responses={200: {"model": JobStatus, "description": "The same job already exists."},
               **responses(400, 401, 404, 413, 422, 503)},
    summary="Submit a batch job",
)
def submit(
    batch: Annotated[JobSubmit, Body()], services: ServicesDep, response: Response,
    caller: CallerDep,
) -> JobStatus:
    """Queue a batch (many optimize, predict or path-info items).

    The job id is the content hash of the batch (and of the submitting key,
    when the server has keys): submitting the same batch again returns the
    same job (200) instead of creating one (201); a failed or cancelled job
    is queued again. A job belongs to the key that submitted it.
    """
    settings = services.settings
    items: list[dict[str, Any]] = []
    for entry in batch.items:
        data = entry.model_dump(mode="json", exclude_none=True, exclude={"oversize"})
        if batch.kind in ("optimize", "predict"):
            data["model"] = data.get("model") or settings.default_model
        items.append(data)
    for model_id in sorted({item["model"] for item in items if "model" in item}):
        engine.get_model(model_id, settings.models_dir)  # 404 now, not a failed job later
    if batch.kind == "optimize":
        for index, data in enumerate(items):
            try:
                length_mm = engine.program_length_mm(data["toolpath"])
            except engine.ToolpathTooLarge as err:
                raise TooLarge(f"item {index}: {err.message}") from None
            except ContourfeedError:
                continue  # a bad toolpath fails its own item, with its message
            motion_s = engine.min_motion_time_s(length_mm, data.get("limits"))
            if motion_s > settings.max_motion_s:
                raise TooLarge(f"item {index}: the toolpath needs at least {motion_s:.0f} s of "
                               f"motion; at most {settings.max_motion_s:.0f} s are accepted (the "
                               f"server setting CONTOURFEED_MAX_MOTION_S raises it)")
    return submit_job(services, batch.kind, items, response, caller)


@router.get("", response_model=list[JobStatus], responses=responses(401, 422),
            summary="List jobs")
def list_jobs(
    services: ServicesDep,
    caller: CallerDep,
    state: Annotated[
        Literal["queued", "running", "succeeded", "failed", "cancelled"] | None, Query()
    ] = None,
    limit: Annotated[int, Query(ge=1, le=500)] = 50,
    offset: Annotated[int, Query(ge=0, le=1_000_000)] = 0,
) -> list[JobStatus]:
    """Jobs of the calling key, newest first (every job for an admin key)."""
    owner = None if caller.admin else caller.owner
    records = services.store.list_jobs(JobState(state) if state else None, limit=limit,
                                        offset=offset, owner=owner)
    return [job_status(record) for record in records]


@router.get("/{job_id}", response_model=JobStatus, responses=responses(401, 404, 422),
            summary="State and progress of a job")
def get_job(job_id: str, services: ServicesDep, caller: CallerDep) -> JobStatus:
    """State, attempts, progress and, once finished, each item's outcome."""
    return job_status(_get(services, job_id, caller), services.store)


@router.get(
    "/{job_id}/result",
    response_model=JobResult,
    responses={
        200: {
            "description": "The results (JSON), or an export of one optimize item.",
            "content": {"text/csv": {"schema": {"type": "string"}},
                        "text/plain": {"schema": {"type": "string"}},
                        "image/png": {"schema": {"type": "string", "format": "binary"}}},
        },
        **responses(401, 404, 409, 413, 422, 503),
    },
    summary="Results of a finished job",
)
def get_result(
    job_id: str,
    services: ServicesDep,
    caller: CallerDep,
    format: Annotated[Literal["json", "csv", "gcode", "png"], Query()] = "json",
    item: Annotated[int | None, Query(ge=0, le=1_000_000)] = None,
    feed_mode: Annotated[Literal["g94", "g93"], Query(
        description="format=gcode: g94 (mm/min, each piece's mean feed) or g93 (inverse "
        "time, each G1 piece's F is 1 / its minutes in the plan)")] = "g94",
    motion_mode: Annotated[Literal["g1", "g5.2"], Query(
        description="format=gcode: g1 (the path as G1 chords within 1 um) or g5.2 (the "
        "planned path itself as LinuxCNC G5.2 NURBS blocks with the plan's mean feed per "
        "block; needs feed_mode=g94)")] = "g1",
) -> Any:
    """Every item's result or error; ``format=csv|gcode|png`` exports one optimize item.

    ``csv`` is the setpoint table at the sample period (what the CNC
    interpolator sends every 250 us), ``gcode`` the path with F words, ``png``
    the figure of ``contourfeed optimize --plot`` (the profile run on the twin
    for it: about as long as the optimization took).
    """
    record = _get(services, job_id, caller)
    if record.state not in (JobState.SUCCEEDED, JobState.FAILED) or record.result is None:
        raise HTTPException(status_code=409, detail=f"job {job_id} is {record.state.value}, "
                            "results exist once it succeeded or failed")
    if format == "json":
        result = services.store.result(job_id) or {}
        if record.kind == "optimize":  # profiles decimated unless the item asked for full ones
            result["items"] = [
                {**entry, "result": engine.answer_result(record.items[k], entry["result"])}
                if entry.get("status") == "ok" and isinstance(entry.get("result"), dict)
                else entry for k, entry in enumerate(result.get("items", []))]
        return JobResult.model_validate({"id": record.id, "state": record.state.value, **result})
    if record.kind != "optimize":
        raise HTTPException(status_code=409, detail=f"a {record.kind} job has no {format} export")
    if format == "gcode" and motion_mode == "g5.2" and feed_mode == "g93":
        raise HTTPException(status_code=422, detail="motion_mode=g5.2 carries G94 feeds "
                            "(mm/min): LinuxCNC has no inverse-time (G93) NURBS; use feed_mode=g94")
    if item is None:
        if record.n_items != 1:
            raise HTTPException(status_code=409, detail=f"the job has {record.n_items} items: "
                                "choose one with ?item=")
        item = 0
    if item >= record.n_items:
        raise HTTPException(status_code=404, detail=f"the job has no item {item}")
    entry = services.store.items(job_id, index=item)[0]
    if entry["status"] != "ok":
        raise HTTPException(status_code=409, detail=f"item {item} failed: "
                            f"{entry['error'].get('detail') or entry['error'].get('message')}")
    if format == "png":
        return _plot(services, job_id, item, record.items[item], entry["result"])
    try:
        text = engine.export_result(record.items[item], entry["result"], format,
                                    feed_mode=feed_mode, motion_mode=motion_mode)
    except engine.ResultMismatch as err:
        raise HTTPException(status_code=409, detail=f"item {item}: {err}") from None
    media = "text/csv" if format == "csv" else "text/plain"
    suffix = "csv" if format == "csv" else "ngc"
    return PlainTextResponse(
        text, media_type=media,
        headers={"Content-Disposition": f'attachment; filename="{job_id}-{item}.{suffix}"'},
    )


def _plot(services: Services, job_id: str, item: int, request: dict[str, Any],
          result: dict[str, Any]) -> Response:
    """The PNG of one optimize item, drawn here under the synchronous slots.

    Drawing runs the profile on the twin and plans the baselines again (about
    as long as the optimization took): results above ``sync_max_motion_s`` of
    motion are refused (413), and a draw takes one of the ``max_sync_requests``
    slots (503 when none is free).
    """
    settings = services.settings
    motion_s = float(result.get("totals", {}).get("cycle_time_s") or 0.0)
    if motion_s > settings.sync_max_motion_s:
        raise TooLarge(f"item {item} has {motion_s:.0f} s of motion; figures are drawn for "
                       f"at most {settings.sync_max_motion_s:g} s (use format=json or csv)")
    if not services.sync_slots.take(settings.sync_queue_s):
        raise ServiceBusy("all synchronous solver slots are busy; retry later",
                          retry_after_s=settings.retry_after_s)
    try:
        png = engine.plot_result(request, result)
    except engine.ResultMismatch as err:
        raise HTTPException(status_code=409, detail=f"item {item}: {err}") from None
    finally:
        services.sync_slots.release()
    return Response(png, media_type="image/png", headers={
        "Content-Disposition": f'attachment; filename="{job_id}-{item}.png"'})


@router.delete("/{job_id}", response_model=JobStatus, responses=responses(401, 404, 409),
               summary="Cancel a job")
def cancel_job(job_id: str, services: ServicesDep, caller: CallerDep) -> JobStatus:
    """Cancel a queued or running job (a running one stops at its worker's next heartbeat;
    its items' solver processes are stopped)."""
    before = _get(services, job_id, caller)
    if before.state.is_final and before.state != JobState.CANCELLED:
        raise HTTPException(status_code=409, detail=f"job {job_id} already {before.state.value}")
    after = services.store.cancel(job_id)
    assert after is not None
    return job_status(after)
