"""Where job items run: one interface, a local pool or a Dask cluster.

An :class:`Executor` runs :func:`service.jobs.kinds.run_item` calls and hands
back futures with ``done()``, ``result()`` and ``cancel()`` — the methods
:class:`concurrent.futures.Future` and :class:`distributed.Future` share. The
worker loop (:mod:`service.jobs.worker`) only talks to this interface, so the
same code runs items in the service's own thread or process pool, or on Dask
workers on other hosts (``dask.distributed.Client(address)``).
"""

from __future__ import annotations

import logging
import threading
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any, Protocol

from service.jobs.kinds import item_time_limit_s, run_item, warm_up
from service.jobs.procpool import ProcessPool

__all__ = ["ItemFuture", "Executor", "PoolExecutor", "DaskExecutor", "make_executor"]

logger = logging.getLogger(__name__)


class ItemFuture(Protocol):
    """The part of a future the worker uses."""

    def done(self) -> bool: ...

    def result(self, timeout: float | None = None) -> Any: ...

    def cancel(self) -> Any: ...


class Executor(Protocol):
    """Runs job items somewhere; ``capacity`` is how many run at once."""

    name: str
    capacity: int

    def submit_item(self, kind: str, item: dict[str, Any], options: dict[str, Any]) -> ItemFuture:
        """Start ``run_item(kind, item, options)``; returns its future."""
        ...

    def shutdown(self) -> None:
        """Stop accepting work and release workers (running items are abandoned)."""
        ...


class PoolExecutor:
    """A thread or process pool inside the service process (nothing else to start).

    Parameters
    ----------
    workers : int
        Pool size.
    processes : bool
        Use a process pool (spawned interpreters: true parallelism for
        CPU-bound solves, isolation from the API process) instead of threads.
    grace_s : float
        Processes only: an item still running ``grace_s`` after its time limit
        (:func:`service.jobs.kinds.item_time_limit_s`) has its process killed
        and ends with error kind ``time_limit``; cancelling its future kills it
        too (:class:`service.jobs.procpool.ProcessPool`). Threads cannot be
        stopped: a thread item runs to its end.
    """

    def __init__(self, workers: int = 2, processes: bool = False, grace_s: float = 15.0) -> None:
        self.capacity = workers
        self.processes = processes
        self.grace_s = grace_s
        self.name = "processes" if processes else "threads"
        self._lock = threading.Lock()
        self._closed = False
        self._pool = self._new_pool()

    def _new_pool(self) -> ProcessPool | ThreadPoolExecutor:
        if self.processes:
            return ProcessPool(self.capacity, grace_s=self.grace_s)
        return ThreadPoolExecutor(max_workers=self.capacity, thread_name_prefix="job-item")

    def _reopen(self) -> None:
        if self._closed:  # shut down by an earlier app lifespan: open again
            self._pool = self._new_pool()
            self._closed = False

    def submit_item(self, kind: str, item: dict[str, Any], options: dict[str, Any]) -> ItemFuture:
        with self._lock:
            self._reopen()
            if isinstance(self._pool, ProcessPool):
                return self._pool.submit("run_item", (kind, item, options),
                                         limit_s=item_time_limit_s(kind, item, options))
            return self._pool.submit(run_item, kind, item, options)

    def warm_up(self, model_id: str, models_dir: Path | None = None) -> list[Future[Any]]:
        """Run :func:`service.jobs.kinds.warm_up` in every worker (once for threads: they
        share the process). Returns the futures; nothing waits for them. A process that
        replaces a killed one warms up the same way before its first item."""
        with self._lock:
            self._reopen()
            if isinstance(self._pool, ProcessPool):
                self._pool.set_warm_up((model_id, models_dir))
                # the pool hands each call to an idle process: one per process
                return [self._pool.submit("warm_up", (model_id, models_dir))
                        for _ in range(self.capacity)]
            return [self._pool.submit(warm_up, model_id, models_dir)]

    @property
    def pids(self) -> list[int]:
        """Pids of the live solver processes (none for threads)."""
        return self._pool.pids if isinstance(self._pool, ProcessPool) else []

    def shutdown(self, wait: bool = False) -> None:
        """Stop the pool; ``wait`` for the running items (and the workers to exit) or
        abandon them (processes are killed)."""
        with self._lock:
            self._closed = True
            if isinstance(self._pool, ProcessPool):
                self._pool.shutdown(wait=wait)
            else:
                self._pool.shutdown(wait=wait, cancel_futures=True)


class DaskExecutor:
    """Items run on a Dask distributed cluster.

    Parameters
    ----------
    address : str
        Scheduler address, e.g. ``tcp://10.0.0.5:8786``. The workers need the
        ``contourfeed`` package installed (same version as the service).
    """

    def __init__(self, address: str) -> None:
        from distributed import Client

        self.name = "dask"
        self._client = Client(address, set_as_default=False, timeout=30)  # type: ignore[no-untyped-call]
        threads = self._client.nthreads()  # type: ignore[no-untyped-call]
        self.capacity = max(1, sum(threads.values()))
        logger.info("dask executor at %s: %d worker threads", address, self.capacity)

    def submit_item(self, kind: str, item: dict[str, Any], options: dict[str, Any]) -> ItemFuture:
        # pure=False: a resubmitted item (after a lost lease) really runs again.
        future: ItemFuture = self._client.submit(run_item, kind, item, options, pure=False)
        return future

    def shutdown(self) -> None:
        self._client.close()  # type: ignore[no-untyped-call]


def make_executor(kind: str, workers: int = 2, dask_address: str | None = None,
                  grace_s: float = 15.0) -> Executor:
    """The executor named by the settings (``threads``, ``processes`` or ``dask``)."""
    if kind == "dask":
        if not dask_address:
            raise ValueError("executor 'dask' needs CONTOURFEED_DASK_ADDRESS")
        return DaskExecutor(dask_address)
    return PoolExecutor(workers=workers, processes=kind == "processes", grace_s=grace_s)
