"""Read and check an uploaded trace in a child process with a memory limit.

``POST /v1/models`` never parses an upload in the API process: a compressed
file of a few hundred kilobytes can expand to gigabytes (a Parquet
decompression bomb), and memory a CPython process took is rarely given back.
:func:`check_trace` runs ``python -m service.trace_check`` with an
address-space limit (``RLIMIT_AS``) and a time limit; the child reads the
Parquet metadata first (:func:`models.traces.parquet_size_problem`), then the
data one row group at a time (:func:`models.traces.read_trace`), and prints
one JSON line: the trace's size and period, or the :class:`TraceError`.
"""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

from models.errors import TraceError

__all__ = ["check_trace", "main"]

logger = logging.getLogger(__name__)


def check_trace(path: str | Path, *, name: str, max_rows: int, memory_bytes: int,
                timeout_s: float) -> dict[str, Any]:
    """``{"n_samples", "sample_period_s"}`` of the trace at ``path``, checked in a child.

    Parameters
    ----------
    path : str or Path
        The stored upload.
    name : str
        The file name the user sent (the only name any message shows).
    max_rows : int
        Most rows accepted.
    memory_bytes : int
        Address-space limit of the child, bytes.
    timeout_s : float
        Time limit of the child, s.

    Raises
    ------
    TraceError
        The trace's own problem (column, row), or that it needs more memory or
        time than the limits to read.
    """
    args = [sys.executable, "-m", "service.trace_check", str(path), str(max_rows),
            str(memory_bytes), str(os.getpid())]
    try:
        done = subprocess.run(args, capture_output=True, timeout=timeout_s, check=False,
                              stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired:
        raise TraceError(f"reading the trace took longer than {timeout_s:g} s",
                         file=name) from None
    lines = done.stdout.decode("utf-8", "replace").strip().splitlines()
    try:
        answer = json.loads(lines[-1]) if lines else None
    except ValueError:
        answer = None
    if not isinstance(answer, dict):
        logger.warning("trace check exited with %s: %s", done.returncode,
                       done.stderr.decode("utf-8", "replace")[-500:])
        raise TraceError(f"the trace could not be read within {memory_bytes / 2**20:.0f} MiB "
                         f"of memory (exit code {done.returncode})", file=name)
    if "error" in answer:
        error = answer["error"]
        raise TraceError(str(error.get("message", "unreadable trace")), file=name,
                         line=error.get("line"), field=error.get("field"))
    ok: dict[str, Any] = answer["ok"]
    return ok


def _limit_memory(memory_bytes: int) -> None:
    import resource

    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    limit = memory_bytes if hard == resource.RLIM_INFINITY else min(memory_bytes, hard)
    resource.setrlimit(resource.RLIMIT_AS, (limit, hard))


def _too_big(memory_bytes: str) -> str:
    return (f"the trace needs more than {int(memory_bytes) / 2**20:.0f} MiB of memory to read "
            "(server setting CONTOURFEED_TRACE_CHECK_MEMORY_BYTES)")


def main(argv: list[str] | None = None) -> int:
    """Child entry point: ``path max_rows memory_bytes parent_pid``; prints one JSON line."""
    path, max_rows, memory_bytes, parent_pid = (argv or sys.argv[1:])[:4]
    from service.lifeline import watch_parent

    watch_parent(int(parent_pid))
    _limit_memory(int(memory_bytes))
    try:
        from models.traces import read_trace

        trace = read_trace(Path(path), max_rows=int(max_rows))
        answer: dict[str, Any] = {"ok": {"n_samples": int(len(trace.t_s)),
                                         "sample_period_s": float(trace.sample_period_s)}}
    except TraceError as err:
        answer = {"error": err.to_dict()}
        if isinstance(err.__context__, MemoryError):  # pyarrow's ArrowMemoryError
            answer = {"error": {"message": _too_big(memory_bytes)}}
    except MemoryError:
        answer = {"error": {"message": _too_big(memory_bytes)}}
    sys.stdout.write(json.dumps(answer) + "\n")
    sys.stdout.flush()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
