"""The synchronous slots: at most ``max_sync_requests`` solves at once, a short queue.

A synchronous call takes a slot for the whole solve (or prediction). When all
are taken it waits up to ``sync_queue_s`` for one, unless ``max_sync_queue``
calls are waiting already; then, or when the wait runs out, the service
answers 503 with ``Retry-After``. Short bursts (a CAM checking a handful of
paths at once) are served in turn instead of being refused.
"""

from __future__ import annotations

import threading

__all__ = ["SyncSlots"]


class SyncSlots:
    """A counting semaphore with a bounded number of waiters.

    Parameters
    ----------
    slots : int
        Calls running at once.
    max_waiting : int
        Calls that may wait for a slot at once.
    """

    def __init__(self, slots: int, max_waiting: int) -> None:
        self.slots = slots
        self.max_waiting = max_waiting
        self._semaphore = threading.BoundedSemaphore(slots)
        self._lock = threading.Lock()
        self._waiting = 0

    @property
    def waiting(self) -> int:
        """Calls waiting for a slot now."""
        return self._waiting

    def acquire(self, blocking: bool = True, timeout: float | None = None) -> bool:
        """Take a slot (the :class:`threading.Semaphore` signature, no queue bound)."""
        return self._semaphore.acquire(blocking, timeout)

    def take(self, wait_s: float) -> bool:
        """Take a slot, waiting up to ``wait_s`` in the bounded queue; False if none."""
        if self._semaphore.acquire(blocking=False):
            return True
        if wait_s <= 0:
            return False
        with self._lock:
            if self._waiting >= self.max_waiting:
                return False
            self._waiting += 1
        try:
            return self._semaphore.acquire(timeout=wait_s)
        finally:
            with self._lock:
                self._waiting -= 1

    def release(self) -> None:
        """Give a slot back."""
        self._semaphore.release()
