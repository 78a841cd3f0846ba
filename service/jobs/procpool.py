"""A pool of solver processes whose running items can be stopped.

:class:`concurrent.futures.ProcessPoolExecutor` cannot stop one running call:
killing a worker breaks the whole pool, and a cancelled future whose call has
started runs on. The service needs both: a solve that overruns its time limit
(a loop that never reaches a deadline check) must end, and so must the solve
of a request that was abandoned or a job that was cancelled. Here each
process has its own pipe; the pool knows which item every process runs and
since when, and kills that one process (``SIGKILL``) when the item's time
limit plus a grace period has passed or its future is cancelled. A fresh
process takes the slot.

Processes exit when the service dies, even by ``kill -9``: each child asks the
kernel for ``SIGKILL`` on its parent's death (``prctl(PR_SET_PDEATHSIG)``,
Linux) and a watchdog thread checks its parent's pid twice a second
(everywhere). Every process is started from the pool's own dispatcher thread,
which lives as long as the pool (``PR_SET_PDEATHSIG`` fires when the *thread*
that started the child ends).
"""

from __future__ import annotations

import collections
import contextlib
import logging
import multiprocessing
import os
import signal
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from multiprocessing.connection import Connection, wait
from typing import Any

from service.lifeline import watch_parent

__all__ = ["ProcessPool", "time_limit_outcome"]

logger = logging.getLogger(__name__)

def _functions() -> dict[str, Callable[..., Any]]:
    from service.jobs.kinds import run_item, warm_up

    return {"run_item": run_item, "warm_up": warm_up}


def _child_main(conn: Connection, parent_pid: int, warm: tuple[Any, ...] | None) -> None:
    """The loop of one pool process: receive a call, say it started, send its outcome."""
    watch_parent(parent_pid)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C stops the service, which stops us
    functions = _functions()
    if warm is not None:  # a replacement process warms up before its first item
        functions["warm_up"](*warm)
    while True:
        try:
            message = conn.recv()
        except (EOFError, OSError):
            return
        if message is None:
            return
        task_id, name, args = message
        conn.send(("started", task_id, None))
        try:
            result = functions[name](*args)
        except BaseException as err:  # noqa: BLE001 - reported to the parent's future
            conn.send(("raised", task_id, f"{type(err).__name__}: {err}"))
            continue
        conn.send(("done", task_id, result))


def time_limit_outcome(limit_s: float, grace_s: float, run_time_s: float) -> dict[str, Any]:
    """The item outcome of a solve stopped at its time limit plus the grace period."""
    message = (f"time_limit: the solver did not finish within its time limit of {limit_s:g} s "
               f"plus {grace_s:g} s grace and was stopped")
    return {"status": "error", "error_kind": "time_limit",
            "error": {"message": message, "detail": message}, "run_time_s": run_time_s}


class _PoolFuture(Future[Any]):
    """A future whose ``cancel()`` also stops the call when it is running (kills its process)."""

    def __init__(self, pool: ProcessPool) -> None:
        super().__init__()
        self._pool = pool

    def cancel(self) -> bool:
        if super().cancel():
            return True
        if not self.done():
            self._pool._request_stop(self)
        return False


@dataclass
class _Task:
    future: _PoolFuture
    name: str
    args: tuple[Any, ...]
    limit_s: float | None
    task_id: int


@dataclass
class _Slot:
    process: Any = None
    conn: Connection | None = None
    task: _Task | None = None
    started_s: float | None = None
    deadline_s: float | None = None
    stop: bool = False
    extra: dict[str, Any] = field(default_factory=dict)


class ProcessPool:
    """``size`` spawned processes; each item runs in one and can be stopped alone.

    Parameters
    ----------
    size : int
        Processes (started on first use, replaced when one dies or is killed).
    grace_s : float
        Extra time after an item's time limit before its process is killed, s.
    """

    def __init__(self, size: int, grace_s: float = 15.0) -> None:
        self.size = size
        self.grace_s = grace_s
        self._context = multiprocessing.get_context("spawn")
        self._lock = threading.Lock()
        self._pending: collections.deque[_Task] = collections.deque()
        self._slots = [_Slot() for _ in range(size)]
        self._wake_r, self._wake_w = self._context.Pipe(duplex=False)
        self._closed = False
        self._next_id = 0
        self._warm: tuple[Any, ...] | None = None
        self._thread = threading.Thread(target=self._run, name="solver-pool", daemon=True)
        self._thread.start()

    # --- public ---------------------------------------------------------------------
    def submit(self, name: str, args: tuple[Any, ...], limit_s: float | None = None) -> Future[Any]:
        """Run ``name(*args)`` (``run_item`` or ``warm_up``) in a pool process.

        ``limit_s``: the call's time limit, s, counted from when its process
        starts it; the process is killed ``grace_s`` after it and the future
        gets :func:`time_limit_outcome`. None: no limit.
        """
        future = _PoolFuture(self)
        with self._lock:
            if self._closed:
                raise RuntimeError("the solver pool is shut down")
            self._next_id += 1
            self._pending.append(_Task(future, name, args, limit_s, self._next_id))
        self._wake()
        return future

    def set_warm_up(self, args: tuple[Any, ...]) -> None:
        """Arguments of ``warm_up`` that every replacement process runs before its first item."""
        self._warm = args

    @property
    def pids(self) -> list[int]:
        """Pids of the live pool processes."""
        with self._lock:
            return [s.process.pid for s in self._slots
                    if s.process is not None and s.process.is_alive()]

    def shutdown(self, wait: bool = False, timeout_s: float = 30.0) -> None:
        """Stop: queued calls are cancelled; ``wait`` lets running ones finish (up to
        ``timeout_s``), else their processes are killed."""
        with self._lock:
            self._closed = True
            pending, self._pending = list(self._pending), collections.deque()
        for task in pending:
            task.future.cancel()
        self._wake()
        self._thread.join(timeout_s if wait else 5.0)
        for slot in self._slots:
            self._end_process(slot, kill=True)
            if slot.task is not None:
                self._settle(slot, exception=BrokenProcessPool("the solver pool was shut down"))

    # --- dispatcher thread ---------------------------------------------------------------
    def _wake(self) -> None:
        with contextlib.suppress(OSError):
            self._wake_w.send_bytes(b"x")

    def _request_stop(self, future: _PoolFuture) -> None:
        with self._lock:
            for slot in self._slots:
                if slot.task is not None and slot.task.future is future:
                    slot.stop = True
        self._wake()

    def _start_process(self, slot: _Slot) -> None:
        parent_conn, child_conn = self._context.Pipe()
        warm = self._warm if slot.extra.get("replaced") else None
        process = self._context.Process(target=_child_main, name="contourfeed-solver",
                                        args=(child_conn, os.getpid(), warm), daemon=True)
        process.start()
        child_conn.close()
        slot.process, slot.conn = process, parent_conn

    def _end_process(self, slot: _Slot, kill: bool) -> None:
        process, conn = slot.process, slot.conn
        slot.process, slot.conn = None, None
        if conn is not None:
            if not kill:
                with contextlib.suppress(OSError):
                    conn.send(None)
            conn.close()
        if process is not None:
            if kill and process.is_alive():
                process.kill()
            process.join(5.0)
            if process.is_alive():
                process.kill()
                process.join(1.0)
        slot.extra["replaced"] = True

    def _settle(self, slot: _Slot, result: Any = None,
                exception: BaseException | None = None) -> None:
        task = slot.task
        slot.task, slot.started_s, slot.deadline_s, slot.stop = None, None, None, False
        if task is None or task.future.done():
            return
        if exception is not None:
            task.future.set_exception(exception)
        else:
            task.future.set_result(result)

    def _dispatch(self) -> None:
        with self._lock:
            for slot in self._slots:
                if slot.task is not None or self._closed:
                    continue
                while self._pending:
                    task = self._pending.popleft()
                    if task.future.set_running_or_notify_cancel():
                        break
                else:
                    return
                slot.task = task
                if slot.process is None or not slot.process.is_alive():
                    if slot.process is not None:
                        self._end_process(slot, kill=True)
                    try:
                        self._start_process(slot)
                    except Exception as err:  # noqa: BLE001 - the item fails, the pool goes on
                        logger.exception("could not start a solver process")
                        self._settle(slot, exception=BrokenProcessPool(
                            f"could not start a solver process: {err}"))
                        continue
                assert slot.conn is not None
                try:
                    slot.conn.send((task.task_id, task.name, task.args))
                except (OSError, ValueError) as err:
                    self._end_process(slot, kill=True)
                    self._settle(slot, exception=BrokenProcessPool(f"solver process lost: {err}"))

    def _receive(self, slot: _Slot) -> None:
        assert slot.conn is not None
        try:
            kind, task_id, payload = slot.conn.recv()
        except (EOFError, OSError):
            code = slot.process.exitcode if slot.process is not None else None
            if slot.process is not None:
                slot.process.join(1.0)
                code = slot.process.exitcode
            self._end_process(slot, kill=True)
            if slot.task is not None:
                logger.error("solver process died (exit code %s) running an item", code)
                self._settle(slot, exception=BrokenProcessPool(
                    f"the solver process died (exit code {code})"))
            return
        if slot.task is None or task_id != slot.task.task_id:
            return
        if kind == "started":
            slot.started_s = time.monotonic()
            if slot.task.limit_s is not None:
                slot.deadline_s = slot.started_s + slot.task.limit_s + self.grace_s
        elif kind == "done":
            self._settle(slot, result=payload)
        else:
            self._settle(slot, exception=RuntimeError(str(payload)))

    def _enforce(self, now: float) -> None:
        for slot in self._slots:
            task = slot.task
            if task is None:
                continue
            if slot.stop or task.future.cancelled():
                logger.info("stopping a cancelled solve (pid %s)",
                            getattr(slot.process, "pid", None))
                self._end_process(slot, kill=True)
                self._settle(slot, result={"status": "error", "error_kind": "cancelled",
                                           "error": {"message": "cancelled", "detail": "cancelled"},
                                           "run_time_s": now - (slot.started_s or now)})
            elif slot.deadline_s is not None and now > slot.deadline_s:
                assert task.limit_s is not None
                logger.warning("solver pid %s overran its %g s time limit by %g s: killed",
                               getattr(slot.process, "pid", None), task.limit_s, self.grace_s)
                run_time_s = now - (slot.started_s or now)
                self._end_process(slot, kill=True)
                self._settle(slot, result=time_limit_outcome(task.limit_s, self.grace_s,
                                                             run_time_s))

    def _run(self) -> None:
        while True:
            with self._lock:
                closed = self._closed
            if closed and all(slot.task is None for slot in self._slots):
                break
            self._dispatch()
            now = time.monotonic()
            deadlines = [s.deadline_s for s in self._slots if s.deadline_s is not None]
            timeout = min([0.5] + [max(0.0, d - now) for d in deadlines])
            by_conn = {slot.conn: slot for slot in self._slots
                       if slot.conn is not None and slot.task is not None}
            try:
                ready = wait([self._wake_r, *by_conn], timeout=timeout)
            except OSError:
                ready = []
            for conn in ready:
                if conn is self._wake_r:
                    with contextlib.suppress(OSError, EOFError):
                        while self._wake_r.poll():
                            self._wake_r.recv_bytes()
                    continue
                slot = by_conn[conn]  # type: ignore[index]
                if slot.conn is conn:
                    self._receive(slot)
            self._enforce(time.monotonic())
        for slot in self._slots:
            self._end_process(slot, kill=False)
