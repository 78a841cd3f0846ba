"""Child processes that end with their parent, however the parent ends.

A ``kill -9`` of the service runs no clean-up: without this, its solver and
checker processes would live on as orphans (holding memory and CPU), and a
restart would add more.
"""

from __future__ import annotations

import os
import signal
import threading
import time

__all__ = ["PARENT_CHECK_S", "watch_parent"]

#: How often a child checks that its parent is alive, s.
PARENT_CHECK_S = 0.5
_PR_SET_PDEATHSIG = 1


def watch_parent(parent_pid: int) -> None:
    """Make this process exit when ``parent_pid`` (its parent) dies, however it dies.

    ``prctl(PR_SET_PDEATHSIG, SIGKILL)`` where the C library has it (Linux),
    and a daemon thread that exits the process once its parent pid changes
    (the orphan is re-parented to init or a sub-reaper).
    """
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    except (OSError, AttributeError):  # not Linux: the watchdog thread alone
        pass
    if os.getppid() != parent_pid:  # the parent died before the prctl took effect
        os._exit(1)

    def _watch() -> None:
        while True:
            time.sleep(PARENT_CHECK_S)
            if os.getppid() != parent_pid:
                os._exit(1)

    threading.Thread(target=_watch, name="parent-watch", daemon=True).start()
