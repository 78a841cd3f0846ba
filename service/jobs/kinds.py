"""Job kinds: what one item of a job does, by name.

:func:`run_item` is the function an executor runs (in a thread, a spawned
process or on a Dask worker), so it takes and returns plain JSON-ready data
and never raises for an item's own problem: a user error becomes
``{"status": "error", "error": err.to_dict()}`` next to the other items'
results. Only a crash of the worker itself loses an attempt.
"""

from __future__ import annotations

import json
import logging
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from models.errors import ContourfeedError
from service import engine

__all__ = ["JOB_KINDS", "item_time_limit_s", "run_item", "warm_up"]

logger = logging.getLogger(__name__)


def _models_dir(options: dict[str, Any]) -> Path | None:
    value = options.get("models_dir")
    return Path(value) if value else None


def _optimize(item: dict[str, Any], options: dict[str, Any]) -> dict[str, Any]:
    request = dict(item)
    limit_s = options.get("time_limit_s")
    if request.get("time_limit_s") is None and limit_s is not None:
        request["time_limit_s"] = limit_s
    return engine.optimize(request, _models_dir(options))


def _path_info(item: dict[str, Any], options: dict[str, Any]) -> dict[str, Any]:
    return engine.path_info(item["toolpath"])


def _predict(item: dict[str, Any], options: dict[str, Any]) -> dict[str, Any]:
    return engine.predict(item, _models_dir(options))


def _train(item: dict[str, Any], options: dict[str, Any]) -> dict[str, Any]:
    return engine.train_model(item["trace_path"], item["out_dir"], item.get("fit"))


#: Registered job kinds: name -> function(item, options) -> result dict.
JOB_KINDS: dict[str, Callable[[dict[str, Any], dict[str, Any]], dict[str, Any]]] = {
    "optimize": _optimize,
    "path_info": _path_info,
    "predict": _predict,
    "train": _train,
}


def item_time_limit_s(kind: str, item: dict[str, Any], options: dict[str, Any]) -> float | None:
    """The time limit of one item, s, after which (plus a grace period) its process is
    killed: an optimize item's own ``time_limit_s`` (else the options'), the options'
    ``time_limit_s`` for predict and path-info items, ``train_time_limit_s`` for training
    (None: no limit)."""
    value: Any
    if kind == "optimize":
        value = item.get("time_limit_s")
        if value is None:
            value = options.get("time_limit_s")
    elif kind == "train":
        value = options.get("train_time_limit_s")
    else:
        value = options.get("time_limit_s")
    return None if value is None else float(value)


def run_item(kind: str, item: dict[str, Any], options: dict[str, Any]) -> dict[str, Any]:
    """Run one item of a job of ``kind``.

    Returns
    -------
    dict
        ``{"status": "ok", "result": ..., "run_time_s": ...}`` or
        ``{"status": "error", "error": {...}, "error_kind": "user"|"internal",
        "run_time_s": ...}``.
    """
    func = JOB_KINDS[kind]
    t0 = time.perf_counter()
    try:
        result = func(item, options)
    except ContourfeedError as err:
        return {"status": "error", "error": err.to_dict(), "error_kind": "user",
                "run_time_s": time.perf_counter() - t0}
    except Exception as err:  # an item's crash must not take the batch down
        logger.exception("job item of kind %s crashed", kind)
        return {
            "status": "error",
            "error": {"message": f"internal error: {type(err).__name__}: {err}",
                      "detail": "internal error"},
            "error_kind": "internal",
            "run_time_s": time.perf_counter() - t0,
        }
    try:
        json.dumps(result, allow_nan=False)
    except (TypeError, ValueError) as err:  # NaN/inf or a non-JSON object: a bug, say so
        logger.error("job item of kind %s returned a result that is not JSON: %s", kind, err)
        return {
            "status": "error",
            "error": {"message": f"internal error: result is not valid JSON ({err})",
                      "detail": "internal error"},
            "error_kind": "internal",
            "run_time_s": time.perf_counter() - t0,
        }
    return {"status": "ok", "result": result, "run_time_s": time.perf_counter() - t0}


def warm_up(model_id: str, models_dir: Path | None = None) -> dict[str, Any]:
    """Run one small optimize item with ``model_id`` in this process, as a request would.

    What a fresh solver process pays once (the imports, the model, loading the
    compiled kernels: several seconds per process); the
    service runs it in each solver process at start so that the first request
    does not. Like :func:`run_item` it never raises: a failure (e.g. no such
    model) is logged and returned with ``status`` ``error``, and requests then
    pay the cost (or get the same error) as without the warm-up.
    """
    options = {"models_dir": None if models_dir is None else str(Path(models_dir).resolve())}
    item = {"toolpath": engine.WARM_UP_TOOLPATH, "tolerance_mm": 0.05, "model": model_id}
    out = run_item("optimize", item, options)
    report: dict[str, Any] = {"status": out["status"], "pid": os.getpid(), "model": model_id,
                              "seconds": out["run_time_s"]}
    if out["status"] == "ok":
        logger.info("solver process %d warm (model %r) after %.1f s", os.getpid(), model_id,
                    out["run_time_s"])
    else:
        report["error"] = out["error"]["message"]
        logger.warning("warm-up with model %r failed: %s", model_id, report["error"])
    return report
