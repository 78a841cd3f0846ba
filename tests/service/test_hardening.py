"""Regression tests of the attack run on a live server (issue: service hardening).

Each test reproduces one finding: a Parquet bomb, text toolpaths past the caps, a solver
past its time limit, abandoned solves, orphans after ``kill -9``, server paths in messages,
503 at concurrency 8, discontinuous NURBS, ``"degree": 14.0`` and jobs visible to every key.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import psutil
import pytest
from fastapi.testclient import TestClient

from service.app import create_app
from service.jobs.executor import PoolExecutor
from service.schemas import MAX_CONTROL_POINTS, MAX_SEGMENTS
from service.settings import Settings, default_sync_slots
from service.slots import SyncSlots

LINE = {"units": "mm", "segments": [{"degree": 1, "control_points": [[0.0, 0.0], [60.0, 0.0]]}]}


def _rss_mb(pid: int | None = None) -> float:
    return psutil.Process(pid or os.getpid()).memory_info().rss / 2**20


def write_parquet_bomb(path: Path, rows: int = 30_000_000, group_rows: int = 1_000_000) -> None:
    """``rows`` rows of five zero columns, zstd: about 0.7 MiB on disk, 1.2 GB as columns.
    Written group by group from one zero block, so writing it costs a few MB."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    zeros = pa.array(np.zeros(group_rows))
    block = pa.table(dict.fromkeys(("t_s", "x_ref_mm", "y_ref_mm", "x_mm", "y_mm"), zeros))
    with pq.ParquetWriter(path, block.schema, compression="zstd") as writer:
        for _ in range(rows // group_rows):
            writer.write_table(block)


# --- 1. Parquet bomb ---------------------------------------------------------------------------
def test_a_parquet_bomb_is_refused_from_its_metadata_without_growing_the_api(
        settings: Settings, tmp_path: Path) -> None:
    # the attack: 0.63 MiB, 30M rows; the API went from 1.3 to 4.2 GB and answered after 11 s
    bomb = tmp_path / "bomb.parquet"
    write_parquet_bomb(bomb)
    assert bomb.stat().st_size < 2 * 2**20
    with TestClient(create_app(settings.model_copy(update={"run_worker": False}))) as client:
        before_mb = _rss_mb()
        t0 = time.monotonic()
        with bomb.open("rb") as fh:
            answer = client.post("/v1/models", files={"trace": ("bomb.parquet", fh)})
        elapsed_s = time.monotonic() - t0
        grown_mb = _rss_mb() - before_mb
    assert answer.status_code == 422, answer.text
    detail = answer.json()["detail"]
    assert "30000000 rows, at most 4000000 are accepted" in detail and "bomb.parquet" in detail
    assert grown_mb < 100, f"the API process grew by {grown_mb:.0f} MB"
    assert elapsed_s < 30
    assert not list(settings.uploads_dir.glob("*.parquet"))  # the refused upload is not kept


def test_parquet_metadata_bounds_rows_and_uncompressed_size(tmp_path: Path) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    from models.traces import parquet_size_problem

    bomb = tmp_path / "bomb.parquet"
    write_parquet_bomb(bomb, rows=3_000_000)
    metadata = pq.ParquetFile(bomb).metadata
    assert parquet_size_problem(metadata, max_rows=4_000_000) is None
    assert "3000000 rows, at most 2000000" in str(parquet_size_problem(metadata, 2_000_000))
    # few rows but huge cells (a 20 MB string column): refused by the uncompressed size
    wide = tmp_path / "wide.parquet"
    pq.write_table(pa.table({"t_s": [0.0, 1.0], "blob": ["x" * 20_000_000] * 2}), wide,
                   compression="zstd")
    problem = parquet_size_problem(pq.ParquetFile(wide).metadata, 4_000_000)
    assert problem is not None and "MiB uncompressed for 2 rows" in problem


def test_the_upload_check_runs_in_a_memory_limited_child(settings: Settings,
                                                         tmp_path: Path) -> None:
    """A trace within the row cap that needs more memory than the checker may take: the
    child fails, the API answers 422 naming the limit and stays small."""
    bomb = tmp_path / "big.parquet"
    write_parquet_bomb(bomb, rows=30_000_000)
    tight = settings.model_copy(update={"run_worker": False, "max_trace_rows": 40_000_000,
                                        "trace_check_memory_bytes": 768 * 2**20})
    with TestClient(create_app(tight)) as client:
        before_mb = _rss_mb()
        with bomb.open("rb") as fh:
            answer = client.post("/v1/models", files={"trace": ("big.parquet", fh)})
        grown_mb = _rss_mb() - before_mb
    assert answer.status_code == 422, answer.text
    assert "within 768 MiB of memory" in answer.json()["detail"] or \
        "more than 768 MiB" in answer.json()["detail"]
    assert grown_mb < 100


# --- 2. caps after parsing, every format --------------------------------------------------
def _gcode_lines(n: int) -> str:
    moves = "\n".join(f"G1 X{(k % 2) * 5 + 1:.3f} Y{k * 0.01:.3f}" for k in range(n))
    return f"G21 G17 G90\nG0 X0 Y0\nF3000\n{moves}\nM2\n"


@pytest.mark.parametrize("n_lines, status, words", [
    # the attack: 3,000 G1 lines (72 KB) answered 200 after 62 s with a 196 MB body
    # (a zigzag: every join a corner, so every chord its own rest-to-rest piece)
    (3000, 413, f"2999 rest-to-rest pieces (cutting runs and corners), at most {MAX_SEGMENTS} "
                "are accepted (cap MAX_SEGMENTS)"),
    # under the cap but above the synchronous size: a pointer to the jobs
    (300, 413, "at most 20000 mm, 60 s and 200 segments (CONTOURFEED_SYNC_MAX_SEGMENTS)"),
])
def test_gcode_text_is_held_to_the_segment_caps(settings: Settings, n_lines: int, status: int,
                                                words: str) -> None:
    body = {"toolpath": {"format": "gcode", "text": _gcode_lines(n_lines), "name": "many.ngc"},
            "tolerance_mm": 0.05}
    with TestClient(create_app(settings.model_copy(update={"run_worker": False}))) as client:
        t0 = time.monotonic()
        answer = client.post("/v1/optimize", json=body)
        assert time.monotonic() - t0 < 30
    assert answer.status_code == status, answer.text
    assert words in answer.json()["detail"]
    assert len(answer.content) < 2000


def test_json_text_is_held_to_the_control_point_cap(settings: Settings) -> None:
    # the attack: {"format": "json", "text": ...} with 1e5 control points passed the 50,000 cap
    points = np.column_stack([np.arange(100_000) * 0.01, np.zeros(100_000)]).round(3).tolist()
    text = json.dumps({"units": "mm", "segments": [{"degree": 1, "control_points": points}]})
    body = {"toolpath": {"format": "json", "text": text}, "tolerance_mm": 0.05}
    with TestClient(create_app(settings.model_copy(update={"run_worker": False}))) as client:
        answer = client.post("/v1/optimize", json=body)
        batch = client.post("/v1/jobs", json={"kind": "optimize", "items": [body]})
    assert answer.status_code == 413, answer.text
    expected = f"100000 control points, at most {MAX_CONTROL_POINTS} are accepted"
    assert expected in answer.json()["detail"]
    assert batch.status_code == 413 and expected in batch.json()["detail"]


def test_dxf_text_is_held_to_the_segment_cap(settings: Settings, tmp_path: Path) -> None:
    import ezdxf

    doc = ezdxf.new("R2010", units=ezdxf.units.MM)
    for k in range(MAX_SEGMENTS + 5):
        doc.modelspace().add_line((k, 0), (k + 1, 0))
    path = tmp_path / "lines.dxf"
    doc.saveas(path)
    body = {"toolpath": {"format": "dxf", "text": path.read_text(), "name": "lines.dxf"},
            "tolerance_mm": 0.05, "join": False}
    with TestClient(create_app(settings.model_copy(update={"run_worker": False}))) as client:
        answer = client.post("/v1/optimize", json=body)
    assert answer.status_code == 413, answer.text
    assert f"{MAX_SEGMENTS + 5} cutting segments" in answer.json()["detail"]


def test_an_answer_beyond_the_value_cap_is_refused(model_settings: Settings) -> None:
    """The size of a synchronous answer is bounded whatever the profile's length: the attack's
    3,000 G1 lines gave a 196 MB body (2,700 times the request)."""
    settings = model_settings.model_copy(update={"run_worker": False,
                                                 "max_answer_values": 1000})
    body = {"toolpath": {"format": "gcode", "text": _gcode_lines(20)}, "tolerance_mm": 0.05,
            "model": "arx-test", "time_limit_s": 10.0}
    with TestClient(create_app(settings)) as client:
        answer = client.post("/v1/optimize", json=body)
    assert answer.status_code == 413, answer.text[:300]
    detail = answer.json()["detail"]
    assert "synchronous answers hold at most 1000 (CONTOURFEED_MAX_ANSWER_VALUES)" in detail
    assert answer.json()["jobs_url"] == "/v1/jobs" and len(answer.content) < 1000


# --- 3, 4. solvers that overrun their time limit, abandoned solves ------------------------
def _wiggle(control_points: int) -> dict[str, Any]:
    rng = np.random.default_rng(0)
    points = np.cumsum(rng.uniform(-0.2, 0.2, (control_points, 2)), axis=0) + 600.0
    return {"units": "mm", "segments": [{"degree": 3, "control_points": points.round(6).tolist()}]}


def test_a_solver_past_its_time_limit_is_killed(model_settings: Settings) -> None:
    # the attack: one segment of 50,000 control points, time_limit_s 1, >128 s at 100 % CPU;
    # 10,000 control points run for more than 40 s on the reference machine
    settings = model_settings.model_copy(update={
        "sync_solver": "processes", "run_worker": False, "max_sync_requests": 1,
        "solver_grace_s": 2.0})
    body = {"toolpath": _wiggle(10_000), "tolerance_mm": 0.05, "model": "arx-test",
            "time_limit_s": 1.0}
    with TestClient(create_app(settings)) as client:
        t0 = time.monotonic()
        answer = client.post("/v1/optimize", json=body)
        elapsed_s = time.monotonic() - t0
        assert answer.status_code == 504, answer.text
        assert answer.json()["status"] == "time_limit"
        assert "time limit of 1 s plus 2 s grace and was stopped" in answer.json()["detail"]
        assert elapsed_s < 35, elapsed_s  # parse (API) + spawn + parse (solver) + 1 s + 2 s
        line = {"toolpath": LINE, "tolerance_mm": 0.05, "model": "arx-test", "time_limit_s": 5.0}
        assert client.post("/v1/optimize", json=line).status_code == 200  # a fresh process


def test_a_job_item_past_its_time_limit_ends_time_limit(model_settings: Settings) -> None:
    settings = model_settings.model_copy(update={
        "executor": "processes", "workers": 1, "job_time_limit_s": 1.0, "solver_grace_s": 2.0})
    item = {"toolpath": _wiggle(10_000), "tolerance_mm": 0.05, "model": "arx-test"}
    with TestClient(create_app(settings)) as client:
        job = client.post("/v1/jobs", json={"kind": "optimize", "items": [item]}).json()
        deadline = time.monotonic() + 60
        while (status := client.get(f"/v1/jobs/{job['id']}").json())["state"] not in (
                "succeeded", "failed"):
            assert time.monotonic() < deadline, status
            time.sleep(0.2)
    (outcome,) = status["items"]
    assert outcome["status"] == "error"
    assert outcome["error"]["message"].startswith("time_limit: the solver did not finish")


def test_cancelling_a_running_item_kills_its_process() -> None:
    """What the route does when its wait runs out, and the worker when a job is cancelled."""
    pool = PoolExecutor(1, processes=True, grace_s=60.0)
    try:
        future = pool.submit_item("path_info", {"toolpath": _wiggle(40_000)}, {})
        deadline = time.monotonic() + 60
        while not pool.pids:
            assert time.monotonic() < deadline
            time.sleep(0.05)
        (pid,) = pool.pids
        time.sleep(1.0)  # imports done, inside the arc-length work
        assert not future.done()
        future.cancel()
        outcome = future.result(timeout=10)
        assert outcome["error_kind"] == "cancelled"
        assert not psutil.pid_exists(pid) or psutil.Process(pid).status() == psutil.STATUS_ZOMBIE
        again = pool.submit_item("path_info", {"toolpath": LINE}, {})
        assert again.result(timeout=60)["status"] == "ok"  # a fresh process took the slot
    finally:
        pool.shutdown(wait=False)


# --- 5. orphans after kill -9 -------------------------------------------------------------
def test_children_exit_when_the_api_is_killed(processes: Any, port: int, tmp_path: Path,
                                              heavy_items: Any) -> None:
    # the attack: kill -9 of the API left its 5 children (about 1 GB) running
    env = {"CONTOURFEED_DATA_DIR": str(tmp_path / "data"), "CONTOURFEED_EXECUTOR": "processes",
           "CONTOURFEED_WORKERS": "2", "CONTOURFEED_MAX_SYNC_REQUESTS": "1",
           "CONTOURFEED_WARM_UP": "true", "CONTOURFEED_DEFAULT_MODEL": "absent"}
    api = processes.serve(env, port)
    base = f"http://127.0.0.1:{port}"
    job = httpx.post(f"{base}/v1/jobs", json={"kind": "path_info", "items": heavy_items(150)},
                     timeout=30).json()
    deadline = time.monotonic() + 120
    while True:  # both job processes and the solver process are past their start-up
        status = httpx.get(f"{base}/v1/jobs/{job['id']}", timeout=10).json()
        warm = httpx.get(f"{base}/health", timeout=10).json()["solver_warm"]
        if status["items_done"] >= 4 and warm is not None:
            break
        assert time.monotonic() < deadline and status["state"] != "succeeded", status
        time.sleep(0.2)
    children = psutil.Process(api.pid).children(recursive=True)
    assert len(children) >= 3, children  # a solver, two job processes (and the tracker)
    os.kill(api.pid, signal.SIGKILL)
    api.wait(10)
    gone, alive = psutil.wait_procs(children, timeout=5)
    alive = [p for p in alive if p.status() != psutil.STATUS_ZOMBIE]
    assert not alive, f"orphans left: {[(p.pid, p.cmdline()) for p in alive]}"


# --- 6. no server path in a message ----------------------------------------------------------
def test_a_garbage_parquet_upload_names_no_server_path(settings: Settings) -> None:
    with TestClient(create_app(settings.model_copy(update={"run_worker": False}))) as client:
        answer = client.post("/v1/models", files={"trace": ("mine.parquet", b"not parquet" * 10)})
    assert answer.status_code == 422, answer.text
    text = answer.text
    assert "mine.parquet" in text and "Parquet magic bytes not found" in text
    for place in (str(settings.data_dir.resolve()), "uploads", str(Path.home()), "/tmp"):
        assert place not in text, place


def test_messages_lose_server_directories() -> None:
    from service.errors import scrub_paths

    message = ("Could not open Parquet input source '/srv/cf/var/uploads/ab12.parquet': x; "
               "submit it to POST /v1/jobs (25000 mm/s^2)")
    assert scrub_paths(message, roots=["/srv/cf"]) == (
        "Could not open Parquet input source 'ab12.parquet': x; submit it to POST /v1/jobs "
        "(25000 mm/s^2)")


# --- 7. concurrency: slots from the cores, a short queue ------------------------------------
def test_slots_default_to_the_cores_and_queue_briefly() -> None:
    assert Settings().max_sync_requests == default_sync_slots() >= 2
    assert default_sync_slots() == max(2, len(os.sched_getaffinity(0)))
    slots = SyncSlots(1, max_waiting=1)
    assert slots.take(0.0)
    threading.Timer(0.3, slots.release).start()
    t0 = time.monotonic()
    assert slots.take(5.0)  # waited for the slot instead of failing at once
    assert 0.2 < time.monotonic() - t0 < 3.0
    waiter = threading.Thread(target=slots.take, args=(2.0,))
    waiter.start()
    time.sleep(0.2)
    t0 = time.monotonic()
    assert not slots.take(2.0)  # the queue (one waiter) is full: refused at once
    assert time.monotonic() - t0 < 0.1
    slots.release()
    waiter.join(5)
    slots.release()


def test_a_burst_beyond_the_slots_is_served_not_refused(model_settings: Settings) -> None:
    # the attack: 2 slots, concurrency 8: 76 % of the requests got 503
    settings = model_settings.model_copy(update={"run_worker": False, "max_sync_requests": 2,
                                                 "sync_queue_s": 30.0})
    body = {"toolpath": LINE, "tolerance_mm": 0.05, "model": "arx-test", "time_limit_s": 5.0}
    with TestClient(create_app(settings)) as client:
        codes: list[int] = []
        threads = [threading.Thread(target=lambda: codes.append(
            client.post("/v1/optimize", json=body).status_code)) for _ in range(8)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(120)
    assert codes == [200] * 8


def test_a_full_queue_answers_503_with_retry_after(model_settings: Settings) -> None:
    settings = model_settings.model_copy(update={"run_worker": False, "max_sync_requests": 1,
                                                 "max_sync_queue": 0, "sync_queue_s": 5.0})
    with TestClient(create_app(settings)) as client:
        slots = client.app.state.services.sync_slots
        assert slots.acquire(blocking=False)
        try:
            t0 = time.monotonic()
            answer = client.post("/v1/optimize", json={"toolpath": LINE, "tolerance_mm": 0.05,
                                                       "model": "arx-test"})
            assert time.monotonic() - t0 < 3.0
        finally:
            slots.release()
    assert answer.status_code == 503
    assert answer.headers["Retry-After"] == str(settings.retry_after_s)


# --- 8. discontinuous NURBS ------------------------------------------------------------------
def test_a_nurbs_that_jumps_is_a_422_naming_the_knot(settings: Settings) -> None:
    # the attack: an interior knot of multiplicity p + 1 got 200 solver_failed after 15 s
    jump = {"degree": 2, "control_points": [[0, 0], [10, 5], [20, 0], [20, 15], [30, 20],
                                            [40, 15]],
            "knots": [0, 0, 0, 0.5, 0.5, 0.5, 1, 1, 1]}
    with TestClient(create_app(settings.model_copy(update={"run_worker": False}))) as client:
        for toolpath in ({"units": "mm", "segments": [jump]},
                         {"format": "json", "text": json.dumps(jump), "name": "jump.json"}):
            answer = client.post("/v1/optimize", json={"toolpath": toolpath,
                                                       "tolerance_mm": 0.05})
            assert answer.status_code == 422, answer.text
            assert "jumps at knot 0.5 (knots[3..5], multiplicity 3 = degree + 1)" in \
                answer.json()["detail"]


# --- 9. integer-valued floats -------------------------------------------------------------
def test_an_integer_valued_float_is_an_integer(settings: Settings) -> None:
    segment = {"degree": 2.0, "control_points": [[0, 0], [50, 100], [100, 0]]}
    with TestClient(create_app(settings.model_copy(update={"run_worker": False}))) as client:
        accepted = client.post("/v1/jobs", json={"kind": "path_info", "items": [
            {"toolpath": {"segments": [segment]}}]})
        same = client.post("/v1/jobs", json={"kind": "path_info", "items": [
            {"toolpath": {"segments": [{**segment, "degree": 2}]}}]})
        refused = client.post("/v1/jobs", json={"kind": "path_info", "items": [
            {"toolpath": {"segments": [{**segment, "degree": 2.5}]}}]})
    assert accepted.status_code == 201, accepted.text
    # read as the integer 2: the same job as "degree": 2
    assert same.status_code == 200 and same.json()["id"] == accepted.json()["id"]
    assert refused.status_code == 422


# --- 10. tenancy -------------------------------------------------------------------------------
def test_jobs_belong_to_the_key_that_submitted_them(settings: Settings) -> None:
    keyed = settings.model_copy(update={"api_keys": ["key-a", "key-b"],
                                        "admin_api_keys": ["key-admin"], "run_worker": False})
    a, b, admin = ({"X-API-Key": k} for k in ("key-a", "key-b", "key-admin"))
    batch = {"kind": "path_info", "items": [{"toolpath": LINE}]}
    with TestClient(create_app(keyed)) as client:
        job_a = client.post("/v1/jobs", json=batch, headers=a)
        assert job_a.status_code == 201
        job_id = job_a.json()["id"]
        assert client.get(f"/v1/jobs/{job_id}", headers=a).status_code == 200
        # another key neither sees, reads, nor cancels it
        assert client.get(f"/v1/jobs/{job_id}", headers=b).status_code == 404
        assert client.get(f"/v1/jobs/{job_id}/result", headers=b).status_code == 404
        assert client.delete(f"/v1/jobs/{job_id}", headers=b).status_code == 404
        assert client.get("/v1/jobs", headers=b).json() == []
        # the same batch from another key is another job, whose id tells nothing
        job_b = client.post("/v1/jobs", json=batch, headers=b)
        assert job_b.status_code == 201 and job_b.json()["id"] != job_id
        assert [j["id"] for j in client.get("/v1/jobs", headers=a).json()] == [job_id]
        # an admin key sees and may cancel every job
        assert {j["id"] for j in client.get("/v1/jobs", headers=admin).json()} == {
            job_id, job_b.json()["id"]}
        assert client.delete(f"/v1/jobs/{job_id}", headers=admin).status_code == 200
        # /metrics needs a key as well; /health does not
        assert client.get("/metrics").status_code == 401
        assert client.get("/metrics", headers=a).status_code == 200
        assert client.get("/health").status_code == 200


def test_a_store_from_before_owners_gets_the_column(tmp_path: Path) -> None:
    import sqlite3

    from service.jobs.store import JobStore

    url = f"sqlite:///{tmp_path / 'old.sqlite3'}"
    old = JobStore(url)
    record, _ = old.submit("path_info", [{"toolpath": LINE}])
    old.close()
    with sqlite3.connect(tmp_path / "old.sqlite3") as db:
        db.execute("DROP INDEX ix_jobs_owner")
        db.execute("ALTER TABLE jobs DROP COLUMN owner")
    store = JobStore(url)
    assert store.get(record.id) is not None and store.get(record.id).owner is None  # type: ignore[union-attr]
    mine, created = store.submit("path_info", [{"toolpath": LINE}], owner="0123456789abcdef")
    assert created and mine.id != record.id and mine.owner == "0123456789abcdef"
    store.close()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(pytest.main([__file__, "-q"]))
