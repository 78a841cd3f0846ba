"""The job store: the database record of a job is the source of truth.

One table, ``jobs``. A job is a *kind* (``optimize``, ``path_info``, ``train``)
and a list of items; its id is the SHA-256 of the canonical JSON of both, so the
same request always names the same job (idempotent submission).

Each item's outcome is stored as it completes (:meth:`JobStore.record_item`,
one transaction with the progress counter, fenced by the lease), so a job taken
over after a crash resumes where it stopped and never stores an item twice.

State machine::

    queued --claim--> running --complete--> succeeded | failed
       \\                 |  \\--lease expires--> (claimed again, attempts + 1)
        \\--cancel--> cancelled <--cancel--/

Workers *claim* a job with a compare-and-swap ``UPDATE ... WHERE`` that only
matches a queued job or a running job whose lease expired, and write the
result with one ``UPDATE`` guarded by their lease token: a worker that lost
its lease (it stalled, the job was cancelled or taken over) can never
overwrite anything, and the result, the state and the finish time land in a
single transaction. The same statements work on SQLite (WAL mode, busy
timeout) and PostgreSQL.
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
import uuid
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path
from typing import Any, cast

from sqlalchemy import (
    Float,
    Integer,
    String,
    Text,
    Update,
    create_engine,
    delete,
    event,
    func,
    select,
    update,
)
from sqlalchemy.engine import CursorResult, Engine
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import DeclarativeBase, Mapped, Session, mapped_column, sessionmaker

__all__ = ["JobState", "JobRecord", "JobStore", "job_id_for", "canonical_json"]

logger = logging.getLogger(__name__)


class JobState(StrEnum):
    """Life-cycle states of a job."""

    QUEUED = "queued"
    RUNNING = "running"
    SUCCEEDED = "succeeded"
    FAILED = "failed"
    CANCELLED = "cancelled"

    @property
    def is_final(self) -> bool:
        """True for states a job never leaves by itself."""
        return self in (JobState.SUCCEEDED, JobState.FAILED, JobState.CANCELLED)


class _Base(DeclarativeBase):
    pass


class _JobRow(_Base):
    __tablename__ = "jobs"

    id: Mapped[str] = mapped_column(String(64), primary_key=True)
    kind: Mapped[str] = mapped_column(String(32))
    state: Mapped[str] = mapped_column(String(16), index=True)
    request_json: Mapped[str] = mapped_column(Text)
    n_items: Mapped[int] = mapped_column(Integer)
    items_done: Mapped[int] = mapped_column(Integer, default=0)
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    max_attempts: Mapped[int] = mapped_column(Integer)
    lease_owner: Mapped[str | None] = mapped_column(String(64), nullable=True)
    lease_token: Mapped[str | None] = mapped_column(String(64), nullable=True)
    lease_expires_s: Mapped[float | None] = mapped_column(Float, nullable=True, index=True)
    heartbeat_s: Mapped[float | None] = mapped_column(Float, nullable=True)
    created_s: Mapped[float] = mapped_column(Float, index=True)
    updated_s: Mapped[float] = mapped_column(Float)
    started_s: Mapped[float | None] = mapped_column(Float, nullable=True)
    finished_s: Mapped[float | None] = mapped_column(Float, nullable=True)
    result_json: Mapped[str | None] = mapped_column(Text, nullable=True)
    error: Mapped[str | None] = mapped_column(Text, nullable=True)
    #: Fingerprint of the API key that submitted the job (None: auth off).
    owner: Mapped[str | None] = mapped_column(String(32), nullable=True, index=True)


class _ItemRow(_Base):
    __tablename__ = "job_items"

    job_id: Mapped[str] = mapped_column(String(64), primary_key=True)
    index: Mapped[int] = mapped_column(Integer, primary_key=True)
    status: Mapped[str] = mapped_column(String(8))
    attempt: Mapped[int] = mapped_column(Integer)
    run_time_s: Mapped[float | None] = mapped_column(Float, nullable=True)
    error_json: Mapped[str | None] = mapped_column(Text, nullable=True)
    result_json: Mapped[str | None] = mapped_column(Text, nullable=True)
    created_s: Mapped[float] = mapped_column(Float)


def canonical_json(obj: Any) -> str:
    """Deterministic JSON (sorted keys, no whitespace, no NaN) used for hashing."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False)


def job_id_for(kind: str, items: Sequence[Any], owner: str | None = None) -> str:
    """Content hash naming a job: the same kind, items and owner give the same id.

    ``owner`` (the submitting key's fingerprint) is part of the hash, so two
    keys submitting the same batch get two jobs with unrelated ids: an id
    never tells one tenant what another submitted.

    Returns
    -------
    str
        32 hex digits (128 bits of SHA-256 of the canonical JSON).
    """
    scope: dict[str, Any] = {"kind": kind, "items": list(items)}
    if owner is not None:
        scope["owner"] = owner
    digest = hashlib.sha256(canonical_json(scope).encode())
    return digest.hexdigest()[:32]


@dataclass(frozen=True)
class JobRecord:
    """A snapshot of one job row (times are Unix epoch seconds)."""

    id: str
    kind: str
    state: JobState
    items: list[Any]
    n_items: int
    items_done: int
    attempts: int
    max_attempts: int
    lease_owner: str | None
    lease_token: str | None
    lease_expires_s: float | None
    heartbeat_s: float | None
    created_s: float
    updated_s: float
    started_s: float | None
    finished_s: float | None
    result: dict[str, Any] | None
    error: str | None
    owner: str | None = None

    @property
    def progress(self) -> float:
        """Fraction of the job's items done, 0..1 (1 once it finished)."""
        if self.finished_s is not None or self.n_items == 0:
            return 1.0
        return min(1.0, self.items_done / self.n_items)

    @classmethod
    def _from_row(cls, row: _JobRow) -> JobRecord:
        return cls(
            id=row.id,
            kind=row.kind,
            state=JobState(row.state),
            items=json.loads(row.request_json),
            n_items=row.n_items,
            items_done=row.items_done,
            attempts=row.attempts,
            max_attempts=row.max_attempts,
            lease_owner=row.lease_owner,
            lease_token=row.lease_token,
            lease_expires_s=row.lease_expires_s,
            heartbeat_s=row.heartbeat_s,
            created_s=row.created_s,
            updated_s=row.updated_s,
            started_s=row.started_s,
            finished_s=row.finished_s,
            result=json.loads(row.result_json) if row.result_json is not None else None,
            error=row.error,
            owner=row.owner,
        )


def _sqlite_pragmas(dbapi_connection: Any, _record: Any) -> None:
    cursor = dbapi_connection.cursor()
    cursor.execute("PRAGMA journal_mode=WAL")
    cursor.execute("PRAGMA synchronous=NORMAL")
    cursor.execute("PRAGMA busy_timeout=30000")
    cursor.close()


def _leased(job_id: str, token: str) -> Update:
    """An UPDATE of the job's row that matches only while ``token`` holds its running lease.

    Every write of a worker goes through it: a worker whose lease was taken over
    (or whose job was cancelled) matches no row and writes nothing.
    """
    return update(_JobRow).where(
        _JobRow.id == job_id,
        _JobRow.lease_token == token,
        _JobRow.state == JobState.RUNNING.value,
    )


def _count(result: Any) -> int:
    """Rows matched by an UPDATE (the compare-and-swap outcome)."""
    return int(cast("CursorResult[Any]", result).rowcount)


def make_engine(url: str) -> Engine:
    """A SQLAlchemy engine for ``url``; SQLite files get WAL mode and a busy timeout."""
    if url.startswith("sqlite"):
        path = url.split("///", 1)[-1]
        if path and path != ":memory:":
            Path(path).parent.mkdir(parents=True, exist_ok=True)
        engine = create_engine(url, connect_args={"timeout": 30, "check_same_thread": False})
        event.listen(engine, "connect", _sqlite_pragmas)
        return engine
    return create_engine(url, pool_pre_ping=True, pool_size=5, max_overflow=10)


class JobStore:
    """Durable job records in a SQL database (SQLite or PostgreSQL).

    Parameters
    ----------
    url : str
        SQLAlchemy database URL.
    clock : callable, optional
        Returns the current time, s (epoch); tests pass their own.
    """

    def __init__(self, url: str, clock: Any = time.time) -> None:
        self.url = url
        self.engine = make_engine(url)
        self._sessions = sessionmaker(self.engine, expire_on_commit=False)
        self._clock = clock
        _Base.metadata.create_all(self.engine)
        self._add_owner_column()

    def _add_owner_column(self) -> None:
        """Give a job table made before jobs had owners its ``owner`` column."""
        from sqlalchemy import inspect, text

        columns = {column["name"] for column in inspect(self.engine).get_columns("jobs")}
        if "owner" not in columns:
            with self.engine.begin() as connection:
                connection.execute(text("ALTER TABLE jobs ADD COLUMN owner VARCHAR(32)"))
                connection.execute(text("CREATE INDEX IF NOT EXISTS ix_jobs_owner ON jobs (owner)"))
            logger.info("job store: added the owner column")

    def close(self) -> None:
        """Release the connection pool."""
        self.engine.dispose()

    @contextmanager
    def _session(self) -> Iterator[Session]:
        with self._sessions() as session, session.begin():
            yield session

    # --- submission and queries -----------------------------------------------
    def submit(
        self, kind: str, items: Sequence[Any], max_attempts: int = 3, owner: str | None = None
    ) -> tuple[JobRecord, bool]:
        """Create the job for ``kind`` and ``items`` (of ``owner``) unless it exists.

        A job that exists and failed or was cancelled is queued again (fresh
        attempts); any other existing job is returned as it is.

        Returns
        -------
        (JobRecord, bool)
            The job and whether this call created or re-queued it.
        """
        job_id = job_id_for(kind, items, owner)
        now = self._clock()
        try:
            with self._session() as session:
                session.add(
                    _JobRow(
                        id=job_id,
                        kind=kind,
                        state=JobState.QUEUED.value,
                        request_json=canonical_json(list(items)),
                        n_items=len(items),
                        items_done=0,
                        attempts=0,
                        max_attempts=max_attempts,
                        created_s=now,
                        updated_s=now,
                        owner=owner,
                    )
                )
            created = True
        except IntegrityError:
            created = False
            with self._session() as session:
                requeued = session.execute(
                    update(_JobRow)
                    .where(
                        _JobRow.id == job_id,
                        _JobRow.state.in_([JobState.FAILED.value, JobState.CANCELLED.value]),
                    )
                    .values(
                        state=JobState.QUEUED.value,
                        attempts=0,
                        items_done=0,
                        error=None,
                        result_json=None,
                        lease_owner=None,
                        lease_token=None,
                        lease_expires_s=None,
                        finished_s=None,
                        started_s=None,
                        updated_s=now,
                    )
                )
                created = _count(requeued) == 1
                if created:  # a fresh run: the old attempt's item results go
                    session.execute(delete(_ItemRow).where(_ItemRow.job_id == job_id))
        record = self.get(job_id)
        assert record is not None
        return record, created

    def get(self, job_id: str) -> JobRecord | None:
        """The job with ``job_id``, or None."""
        with self._session() as session:
            row = session.get(_JobRow, job_id)
            return JobRecord._from_row(row) if row is not None else None

    def list_jobs(
        self, state: JobState | None = None, limit: int = 100, offset: int = 0,
        owner: str | None = None,
    ) -> list[JobRecord]:
        """Jobs, newest first, optionally of one state and of one ``owner``."""
        query = select(_JobRow).order_by(_JobRow.created_s.desc(), _JobRow.id)
        if state is not None:
            query = query.where(_JobRow.state == state.value)
        if owner is not None:
            query = query.where(_JobRow.owner == owner)
        with self._session() as session:
            rows = session.scalars(query.limit(limit).offset(offset)).all()
            return [JobRecord._from_row(row) for row in rows]

    def counts(self) -> dict[JobState, int]:
        """Number of jobs in each state."""
        with self._session() as session:
            rows = session.execute(select(_JobRow.state, func.count()).group_by(_JobRow.state))
            found = {JobState(state): int(n) for state, n in rows}
        return {state: found.get(state, 0) for state in JobState}

    def ping(self) -> None:
        """Raise if the database cannot be reached."""
        with self._session() as session:
            session.execute(select(1))

    # --- worker side ------------------------------------------------------------
    def claim(self, owner: str, lease_s: float, limit_scan: int = 8) -> JobRecord | None:
        """Take the oldest job that is queued or whose lease expired.

        Each claim counts one attempt. A job whose lease expired after its
        last allowed attempt is marked failed instead of being run again.

        Returns
        -------
        JobRecord or None
            The claimed job, carrying the new ``lease_token``.
        """
        now = self._clock()
        claimable = (_JobRow.state == JobState.QUEUED.value) | (
            (_JobRow.state == JobState.RUNNING.value) & (_JobRow.lease_expires_s < now)
        )
        with self._session() as session:
            candidates = session.execute(
                select(_JobRow.id, _JobRow.attempts, _JobRow.max_attempts, _JobRow.state)
                .where(claimable)
                .order_by(_JobRow.created_s, _JobRow.id)
                .limit(limit_scan)
            ).all()
        for job_id, attempts, max_attempts, state in candidates:
            with self._session() as session:
                if state == JobState.RUNNING.value and attempts >= max_attempts:
                    session.execute(
                        update(_JobRow)
                        .where(_JobRow.id == job_id, _JobRow.attempts == attempts, claimable)
                        .values(
                            state=JobState.FAILED.value,
                            error=f"the worker running this job stopped {attempts} times "
                            "(lease expired); giving up",
                            lease_owner=None,
                            lease_token=None,
                            lease_expires_s=None,
                            finished_s=now,
                            updated_s=now,
                        )
                    )
                    logger.warning("job %s failed after %d lost leases", job_id, attempts)
                    continue
                token = uuid.uuid4().hex
                result = session.execute(
                    update(_JobRow)
                    .where(_JobRow.id == job_id, _JobRow.attempts == attempts, claimable)
                    .values(
                        state=JobState.RUNNING.value,
                        attempts=attempts + 1,
                        lease_owner=owner,
                        lease_token=token,
                        lease_expires_s=now + lease_s,
                        heartbeat_s=now,
                        started_s=now,
                        items_done=select(func.count())
                        .select_from(_ItemRow)
                        .where(_ItemRow.job_id == job_id)
                        .scalar_subquery(),
                        updated_s=now,
                    )
                )
                if _count(result) != 1:
                    continue  # another worker was faster
            if state == JobState.RUNNING.value:
                logger.warning("job %s: lease expired, taken over by %s", job_id, owner)
            return self.get(job_id)
        return None

    def heartbeat(self, job_id: str, token: str, lease_s: float,
                  items_done: int | None = None) -> bool:
        """Renew the lease; False if the lease was lost (progress is counted by
        :meth:`record_item`; ``items_done`` is accepted for callers that track it)."""
        now = self._clock()
        with self._session() as session:
            result = session.execute(
                _leased(job_id, token).values(
                    lease_expires_s=now + lease_s, heartbeat_s=now, updated_s=now
                )
            )
            return _count(result) == 1

    def complete(
        self,
        job_id: str,
        token: str,
        result: dict[str, Any] | None,
        state: JobState = JobState.SUCCEEDED,
        error: str | None = None,
    ) -> bool:
        """Write the final state and result in one transaction, guarded by the lease.

        Returns
        -------
        bool
            False when the caller no longer holds the lease (cancelled or taken
            over): nothing was written.
        """
        now = self._clock()
        payload = canonical_json(result) if result is not None else None
        with self._session() as session:
            row_count = session.execute(
                _leased(job_id, token).values(
                    state=state.value,
                    result_json=payload,
                    error=error,
                    items_done=_JobRow.n_items,
                    lease_owner=None,
                    lease_token=None,
                    lease_expires_s=None,
                    finished_s=now,
                    updated_s=now,
                )
            )
        return _count(row_count) == 1

    def record_item(self, job_id: str, token: str, index: int, outcome: dict[str, Any]) -> bool:
        """Store one item's outcome, guarded by the lease, in one transaction.

        The progress counter and the item row are written together; the
        primary key ``(job_id, index)`` makes a second copy of an item
        impossible. A retried job keeps the items of earlier attempts.

        Returns
        -------
        bool
            False when the caller no longer holds the lease (nothing written).
        """
        now = self._clock()
        error = outcome.get("error")
        result = outcome.get("result")
        row = _ItemRow(
            job_id=job_id,
            index=index,
            status=str(outcome["status"]),
            attempt=0,
            run_time_s=outcome.get("run_time_s"),
            error_json=canonical_json(error) if error is not None else None,
            result_json=canonical_json(result) if result is not None else None,
            created_s=now,
        )
        try:
            with self._session() as session:
                fenced = session.execute(
                    _leased(job_id, token).values(items_done=_JobRow.items_done + 1, updated_s=now)
                    .returning(_JobRow.attempts)
                ).scalar_one_or_none()
                if fenced is None:
                    return False
                row.attempt = int(fenced)
                session.add(row)
        except IntegrityError:  # stored already (cannot happen under the lease; be safe)
            logger.warning("job %s: item %d was stored already", job_id, index)
            return True
        return True

    def done_indices(self, job_id: str) -> set[int]:
        """Indices of the items of ``job_id`` whose outcome is stored."""
        with self._session() as session:
            rows = session.execute(select(_ItemRow.index).where(_ItemRow.job_id == job_id))
            return {int(index) for (index,) in rows}

    def item_counts(self, job_id: str) -> tuple[int, int]:
        """``(n_ok, n_error)`` over the stored items of ``job_id``."""
        with self._session() as session:
            rows = session.execute(
                select(_ItemRow.status, func.count())
                .where(_ItemRow.job_id == job_id)
                .group_by(_ItemRow.status)
            )
            found = {status: int(n) for status, n in rows}
        return found.get("ok", 0), found.get("error", 0)

    def item_statuses(self, job_id: str) -> list[dict[str, Any]]:
        """Per stored item: ``index``, ``status``, ``error`` (no result bodies), by index."""
        with self._session() as session:
            rows = session.execute(
                select(_ItemRow.index, _ItemRow.status, _ItemRow.error_json)
                .where(_ItemRow.job_id == job_id)
                .order_by(_ItemRow.index)
            )
            return [
                {"index": int(index), "status": status,
                 "error": json.loads(error) if error is not None else None}
                for index, status, error in rows
            ]

    def items(self, job_id: str, index: int | None = None) -> list[dict[str, Any]]:
        """Stored item outcomes (all, or the one at ``index``), by index."""
        query = select(_ItemRow).where(_ItemRow.job_id == job_id).order_by(_ItemRow.index)
        if index is not None:
            query = query.where(_ItemRow.index == index)
        with self._session() as session:
            return [
                {
                    "index": row.index,
                    "status": row.status,
                    "attempt": row.attempt,
                    "run_time_s": row.run_time_s,
                    "result": json.loads(row.result_json) if row.result_json else None,
                    "error": json.loads(row.error_json) if row.error_json else None,
                }
                for row in session.scalars(query)
            ]

    def result(self, job_id: str) -> dict[str, Any] | None:
        """The whole result of a finished job: its summary plus every item, or None."""
        record = self.get(job_id)
        if record is None or record.result is None:
            return None
        return {**record.result, "items": self.items(job_id)}

    def release(self, job_id: str, token: str) -> bool:
        """Give a running job back to the queue (a worker shutting down cleanly).

        The attempt stays counted; the job is claimable at once instead of
        after its lease expires.
        """
        now = self._clock()
        with self._session() as session:
            row_count = session.execute(
                _leased(job_id, token).values(
                    state=JobState.QUEUED.value,
                    lease_owner=None,
                    lease_token=None,
                    lease_expires_s=None,
                    updated_s=now,
                )
            )
        return _count(row_count) == 1

    def cancel(self, job_id: str) -> JobRecord | None:
        """Cancel a queued or running job (a running one stops at its next heartbeat).

        Returns the job after the call (unchanged if it had already finished),
        or None if there is no such job.
        """
        now = self._clock()
        with self._session() as session:
            session.execute(
                update(_JobRow)
                .where(
                    _JobRow.id == job_id,
                    _JobRow.state.in_([JobState.QUEUED.value, JobState.RUNNING.value]),
                )
                .values(
                    state=JobState.CANCELLED.value,
                    lease_owner=None,
                    lease_token=None,
                    lease_expires_s=None,
                    finished_s=now,
                    updated_s=now,
                )
            )
        return self.get(job_id)
