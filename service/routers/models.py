"""``/v1/models``: the stored NARX models, and training one from an uploaded trace."""

from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
from pathlib import Path
from typing import Annotated

from fastapi import APIRouter, File, Form, HTTPException, Response, UploadFile

from models.errors import TraceError
from service import engine
from service.auth import CallerDep
from service.deps import ServicesDep
from service.errors import responses
from service.jobs.store import job_id_for
from service.routers.jobs import submit_job
from service.schemas import JobStatus, ModelCheckResult, ModelInfo, ModelList
from service.settings import Settings
from service.trace_check import check_trace

__all__ = ["router"]

router = APIRouter(prefix="/v1/models", tags=["models"])

_TRACE_SUFFIXES = (".parquet", ".csv")
_CHUNK_BYTES = 1 << 20


@router.get("", response_model=ModelList, responses=responses(401), summary="List models")
def list_models(services: ServicesDep) -> ModelList:
    """Every model the service can use (the shipped default and trained ones)."""
    models_dir = services.settings.models_dir
    return ModelList.model_validate({"models": engine.list_models(models_dir)})


@router.get("/{model_id}", response_model=ModelInfo, responses=responses(401, 404, 422),
            summary="One model's card")
def get_model(model_id: str, services: ServicesDep) -> ModelInfo:
    """The model card: delays, sample period, training data hash, validation metrics."""
    return ModelInfo.model_validate(engine.get_model(model_id, services.settings.models_dir))


@router.post(
    "",
    status_code=202,
    response_model=JobStatus,
    responses={200: {"model": JobStatus, "description": "The same training job exists."},
               **responses(400, 401, 409, 413, 422, 503)},
    summary="Train a model from an uploaded trace (as a job)",
)
def train_model(
    services: ServicesDep,
    response: Response,
    caller: CallerDep,
    trace: Annotated[UploadFile, File(description="Trace file (.parquet or .csv).")],
    name: Annotated[
        str | None,
        Form(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$", description="Model id to create."),
    ] = None,
) -> JobStatus:
    """Store the trace, check it, and queue a training job; the model appears under its id.

    The trace format is the twin's (columns ``t_s, x_ref_mm, y_ref_mm, x_mm,
    y_mm``); a malformed one answers 422 naming the column or row, one beyond
    ``max_trace_rows`` rows 422 naming the cap (a Parquet file from its
    metadata, before any data is read). The upload is read and checked in a
    child process with a memory limit (``trace_check_memory_bytes``).
    """
    settings = services.settings
    filename = trace.filename or "trace"
    suffix = Path(filename).suffix.lower()
    if suffix not in _TRACE_SUFFIXES:
        raise TraceError(f"expected a .parquet or .csv trace, got {suffix or 'no extension'!r}",
                         file=filename)
    stored, sha = _store_upload(trace, settings.uploads_dir, suffix)
    try:  # in a child process with a memory limit: an upload never grows the API process
        _check_upload(stored, filename, settings)
    except TraceError:
        stored.unlink(missing_ok=True)
        raise
    model_id = name or f"trace-{sha[:12]}"
    item = {
        "trace_path": str(stored.resolve()),
        "trace_sha256": sha,
        "out_dir": str((settings.models_dir / model_id).resolve()),
        "model_id": model_id,
        "fit": {"series_parallel_epochs": settings.train_series_parallel_epochs,
                "parallel_epochs": settings.train_parallel_epochs},
    }
    existing = {model["id"] for model in engine.list_models(settings.models_dir)}
    owner = caller.owner if caller is not None else None
    if model_id in existing and services.store.get(job_id_for("train", [item], owner)) is None:
        # the model exists and is not this very training job's (which answers 200 below)
        raise HTTPException(status_code=409, detail=f"a model {model_id!r} exists already")
    status = submit_job(services, "train", [item], response, caller)
    if response.status_code == 201:
        response.status_code = 202
    return status




@router.post("/{model_id}/check", response_model=ModelCheckResult,
             responses=responses(400, 401, 404, 413, 422),
             summary="Does the model still fit the machine a trace was recorded on?")
def check_model(
    model_id: str,
    services: ServicesDep,
    trace: Annotated[UploadFile, File(description="Trace recorded on the machine "
                                      "(.parquet or .csv).")],
) -> ModelCheckResult:
    """Run the model free on the trace and compare its contour-error residual, per window,
    with the card's calibrated margin: ``fits`` true or false, with the figures (the
    answer of ``contourfeed check-model``). A bad trace answers 422."""
    settings = services.settings
    engine.get_model(model_id, settings.models_dir)  # 404 before any work
    filename = trace.filename or "trace"
    suffix = Path(filename).suffix.lower()
    if suffix not in _TRACE_SUFFIXES:
        raise TraceError(f"expected a .parquet or .csv trace, got {suffix or 'no extension'!r}",
                         file=filename)
    stored, _ = _store_upload(trace, settings.uploads_dir, suffix, by_digest=False)
    try:
        _check_upload(stored, filename, settings)
        try:
            result = engine.check_model(model_id, str(stored), settings.models_dir,
                                        source=filename)
        except TraceError as err:
            raise TraceError(err.message, file=filename, line=err.line,
                             field=err.field) from None
    finally:
        stored.unlink(missing_ok=True)
    return ModelCheckResult.model_validate(result)


def _store_upload(upload: UploadFile, uploads_dir: Path, suffix: str, *,
                  by_digest: bool = True) -> tuple[Path, str]:
    """Stream an upload to ``uploads_dir/<sha256><suffix>`` (or, ``by_digest=False``, to a
    file of its own that the caller removes); return the path and the digest."""
    uploads_dir.mkdir(parents=True, exist_ok=True)
    digest = hashlib.sha256()
    fd, tmp_name = tempfile.mkstemp(dir=uploads_dir, suffix=suffix)
    try:
        with os.fdopen(fd, "wb") as out:
            while chunk := upload.file.read(_CHUNK_BYTES):
                digest.update(chunk)
                out.write(chunk)
        sha = digest.hexdigest()
        if not by_digest:
            return Path(tmp_name), sha
        stored = uploads_dir / f"{sha}{suffix}"
        shutil.move(tmp_name, stored)
    except BaseException:
        Path(tmp_name).unlink(missing_ok=True)
        raise
    finally:
        if by_digest and os.path.exists(tmp_name):
            os.unlink(tmp_name)
    return stored, sha


def _check_upload(stored: Path, filename: str, settings: Settings) -> None:
    """Read and check a trace in a memory-limited child process; errors name ``filename``."""
    try:
        check_trace(stored, name=filename, max_rows=settings.max_trace_rows,
                    memory_bytes=settings.trace_check_memory_bytes,
                    timeout_s=settings.trace_check_timeout_s)
    except TraceError as err:
        raise TraceError(err.message, file=filename, line=err.line, field=err.field) from None
