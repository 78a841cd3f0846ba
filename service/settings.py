"""Settings of the REST service and the job workers (pydantic-settings).

Every field can be set by an environment variable named ``CONTOURFEED_`` plus
the field name in capitals, e.g. ``CONTOURFEED_DATABASE_URL`` or
``CONTOURFEED_API_KEYS='["key-1", "key-2"]'`` (lists are JSON; a plain
comma-separated string is accepted too). :func:`get_settings` caches one
instance per process; tests build their own :class:`Settings` and pass it to
:func:`service.app.create_app`.
"""

from __future__ import annotations

import os
from functools import lru_cache
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

__all__ = ["Settings", "default_sync_slots", "get_settings"]


def _cores() -> int:
    """CPU cores this process may run on (its affinity mask where the OS has one)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def default_sync_slots() -> int:
    """Default of ``max_sync_requests``: one per core, at least 2."""
    return max(2, _cores())


def _split_list(value: Any) -> Any:
    """Accept ``'a,b'`` and ``'["a", "b"]'`` for list settings."""
    if isinstance(value, str):
        text = value.strip()
        if text.startswith("["):
            import json

            return json.loads(text)
        return [item.strip() for item in text.split(",") if item.strip()]
    return value


class Settings(BaseSettings):
    """Configuration of the service, read from ``CONTOURFEED_*`` variables."""

    model_config = SettingsConfigDict(env_prefix="CONTOURFEED_", extra="ignore")

    # --- where things live -------------------------------------------------
    data_dir: Path = Field(
        default=Path("var"),
        description="Directory for the embedded job database, uploaded traces and trained "
        "models (created on start).",
    )
    database_url: str | None = Field(
        default=None,
        description="SQLAlchemy URL of the job store; default: SQLite file "
        "`<data_dir>/jobs.sqlite3` in WAL mode. PostgreSQL: "
        "`postgresql+psycopg://user@host:5432/db`.",
    )

    # --- HTTP ----------------------------------------------------------------
    host: str = "127.0.0.1"
    port: int = Field(default=8000, ge=1, le=65535)
    api_keys: Annotated[list[str], NoDecode] = Field(
        default_factory=list,
        description="API keys; when not empty every /v1 route and /metrics need `X-API-Key` "
        "(or `Authorization: Bearer <key>`). Jobs belong to the key that submitted them.",
    )
    admin_api_keys: Annotated[list[str], NoDecode] = Field(
        default_factory=list,
        description="API keys that may list, read and cancel every key's jobs (they are "
        "valid keys as well; with only admin keys set, auth is on).",
    )
    cors_origins: Annotated[list[str], NoDecode] = Field(
        default_factory=list, description="Origins allowed by CORS (browser frontends)."
    )
    max_body_bytes: int = Field(default=16 * 1024 * 1024, gt=0, description="Request body cap.")
    max_upload_bytes: int = Field(
        default=256 * 1024 * 1024, gt=0, description="Body cap of trace uploads (POST /v1/models)."
    )

    # --- synchronous solves ----------------------------------------------------
    sync_time_limit_s: float = Field(
        default=30.0, gt=0, description="Solver time limit of synchronous /v1/optimize calls."
    )
    sync_max_length_mm: float = Field(
        default=20_000.0,
        gt=0,
        description="Total cutting length above which /v1/optimize does not solve synchronously.",
    )
    sync_max_motion_s: float = Field(
        default=60.0,
        gt=0,
        description="Lower bound of the motion time (length over the fastest allowed feed) "
        "above which /v1/optimize does not solve synchronously.",
    )
    max_motion_s: float = Field(
        default=600.0,
        gt=0,
        description="Lower bound of the motion time above which an optimize request is "
        "refused outright (413; `CONTOURFEED_MAX_MOTION_S` raises it): the "
        "profile would exceed the sample caps. `contourfeed optimize` has its own, larger "
        "bound (`--max-motion`, 3600 s).",
    )
    oversize_policy: Literal["refuse", "job"] = Field(
        default="refuse",
        description="What /v1/optimize does with a request above the synchronous size: "
        "`refuse` (413 with a pointer to /v1/jobs) or `job` (202, runs it as a job).",
    )
    max_sync_requests: int = Field(
        default_factory=default_sync_slots, ge=1,
        description="Synchronous optimize/predict calls running at once (also the number "
        "of solver processes); default one per CPU core, at least 2.",
    )
    sync_queue_s: float = Field(
        default=10.0, ge=0,
        description="How long a synchronous call waits for a free slot before it is "
        "answered 503 with `Retry-After` (0: answer 503 at once).",
    )
    max_sync_queue: int | None = Field(
        default=None, ge=0,
        description="Synchronous calls that may wait for a slot at once; beyond them the "
        "answer is 503 at once. Default 4 per slot.",
    )
    solver_grace_s: float = Field(
        default=15.0, gt=0,
        description="A solver process still running this long after its item's time limit "
        "(synchronous or job) is killed; the request answers 504 and the job item ends "
        "with error kind `time_limit`.",
    )
    max_answer_values: int = Field(
        default=2_000_000, ge=1000,
        description="Numbers a synchronous optimize answer may hold (all per-sample arrays "
        "together; about 20 bytes each as JSON): a result above it is answered 413 with a "
        "pointer to /v1/jobs, whose results are stored and exported as CSV.",
    )
    sync_max_segments: int = Field(
        default=200, ge=1,
        description="Cutting segments above which /v1/optimize does not solve synchronously "
        "(413 or a job, as for the length); every segment adds its own rest-to-rest profile "
        "to the answer.",
    )
    sync_solver: Literal["processes", "threads"] = Field(
        default="processes",
        description="Where synchronous optimize calls run: a pool of `max_sync_requests` "
        "solver processes (a native solver crash cannot take the API down; CasADi "
        "functions are not shared between threads) or threads of the API process.",
    )
    retry_after_s: int = Field(default=5, ge=1, description="Retry-After of 503 answers.")
    warm_up: bool = Field(
        default=True,
        description="At start, load the default model and run one small optimization in "
        "every synchronous solver (process or thread pool), so that the first request does "
        "not wait for the imports and the model (about 6 s per process).",
    )

    # --- jobs ------------------------------------------------------------------
    executor: Literal["threads", "processes", "dask"] = Field(
        default="processes",
        description="Where job items run: a thread pool or a process pool inside the "
        "service, or a Dask distributed cluster at `dask_address`.",
    )
    dask_address: str | None = Field(default=None, description="Dask scheduler address.")
    workers: int = Field(default=2, ge=1, le=256, description="Pool size of the local executor.")
    run_worker: bool = Field(
        default=True, description="Run the job worker loop inside the API process."
    )
    max_queued_jobs: int = Field(
        default=1000, ge=1, description="Queued jobs beyond which POST /v1/jobs answers 503."
    )
    max_running_jobs: int = Field(default=4, ge=1, description="Jobs one worker runs at once.")
    lease_s: float = Field(
        default=60.0, gt=0, description="A job whose lease is not renewed for this long is "
        "taken over by another worker."
    )
    heartbeat_s: float = Field(default=5.0, gt=0, description="Lease renewal period.")
    poll_s: float = Field(default=0.2, gt=0, description="Idle polling period of the worker.")
    max_attempts: int = Field(
        default=3, ge=1, description="Attempts (lease takeovers included) before a job fails."
    )
    job_time_limit_s: float = Field(
        default=600.0, gt=0, description="Solver time limit of each optimize item of a job."
    )

    # --- models ----------------------------------------------------------------
    default_model: str = Field(default="default", description="Model id used when none given.")
    train_series_parallel_epochs: int = Field(
        default=200, ge=1, le=10_000, description="Epochs of the one-step training stage."
    )
    train_parallel_epochs: int = Field(
        default=200, ge=0, le=10_000, description="Epochs of the free-run training stage."
    )

    max_trace_rows: int = Field(
        default=4_000_000, ge=2,
        description="Rows an uploaded trace may have (4e6 rows: 1000 s at 250 us); a "
        "Parquet file is refused from its metadata, before any data is read.",
    )
    trace_check_memory_bytes: int = Field(
        default=2 * 1024**3, ge=256 * 1024**2,
        description="Address-space limit of the process that reads and checks an uploaded "
        "trace (the API process never parses uploads itself).",
    )
    trace_check_timeout_s: float = Field(
        default=120.0, gt=0, description="Time limit of the upload check process."
    )

    @field_validator("api_keys", "admin_api_keys", "cors_origins", mode="before")
    @classmethod
    def _lists(cls, value: Any) -> Any:
        return _split_list(value)

    @property
    def resolved_database_url(self) -> str:
        """The job-store URL, the embedded SQLite file unless one is configured."""
        if self.database_url:
            return self.database_url
        return f"sqlite:///{(self.data_dir / 'jobs.sqlite3').resolve()}"

    @property
    def sync_queue_limit(self) -> int:
        """Synchronous calls that may wait for a slot (``max_sync_queue`` or 4 per slot)."""
        if self.max_sync_queue is not None:
            return self.max_sync_queue
        return 4 * self.max_sync_requests

    @property
    def auth_enabled(self) -> bool:
        """True when any API key is configured."""
        return bool(self.api_keys or self.admin_api_keys)

    @property
    def models_dir(self) -> Path:
        """Directory of models trained by the service (one sub-directory per model)."""
        return self.data_dir / "models"

    @property
    def uploads_dir(self) -> Path:
        """Directory of uploaded trace files (named by content hash)."""
        return self.data_dir / "uploads"


@lru_cache
def get_settings() -> Settings:
    """The process-wide settings (read once from the environment)."""
    return Settings()
