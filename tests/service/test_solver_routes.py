"""/v1/optimize, /v1/predict and optimize jobs with a real (linear ARX) model, end to end."""

from __future__ import annotations

import os
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from service.app import create_app
from service.schemas import OptimizeResult, PredictResult
from service.settings import Settings

CUBIC = {"units": "mm", "segments": [{"degree": 3, "control_points": [
    [100.0, 100.0], [300.0, 500.0], [700.0, 500.0], [900.0, 100.0]]}]}
LINE = {"units": "mm", "segments": [{"degree": 1, "control_points": [[0.0, 0.0], [60.0, 0.0]]}]}
LIMITS = {"all": {"v_max_mm_s": 2500.0, "a_max_mm_s2": 25000.0, "jerk_max_mm_s3": 500000.0}}


@pytest.fixture
def client(model_settings: Settings) -> Iterator[TestClient]:
    """The production layout: sync solves and job items in spawned solver processes."""
    settings = model_settings.model_copy(update={"sync_solver": "processes",
                                                 "executor": "processes"})
    with TestClient(create_app(settings)) as client:
        yield client


def test_models_list_and_card(client: TestClient) -> None:
    ids = [m["id"] for m in client.get("/v1/models").json()["models"]]
    assert "arx-test" in ids
    card = client.get("/v1/models/arx-test").json()["card"]
    assert card["kind"] == "linear_arx" and card["sample_period_s"] == 0.00025


def test_optimize_returns_a_profile_within_the_limits(client: TestClient) -> None:
    body = {"toolpath": LINE, "tolerance_mm": 0.05, "model": "arx-test", "limits": LIMITS,
            "time_limit_s": 2.0}
    response = client.post("/v1/optimize", json=body)
    assert response.status_code == 200, response.text
    result = OptimizeResult.model_validate(response.json())
    assert result.status in ("ok", "time_limit", "infeasible")
    segment = response.json()["segments"][0]
    profile = segment["profile"]
    period_s = profile["sample_period_s"]
    assert period_s == 0.00025
    s_mm = np.asarray(profile["s_mm"])
    assert s_mm[0] == 0.0 and abs(s_mm[-1] - 60.0) < 1e-6  # rest to rest along the whole line
    x_mm = np.asarray(profile["x_mm"])
    v = np.diff(x_mm) / period_s  # finite differences of the sampled setpoints
    a = np.diff(v) / period_s
    assert np.max(np.abs(v)) <= 2500.0 * (1 + 1e-6)
    assert np.max(np.abs(a)) <= 25000.0 * (1 + 1e-6)
    if result.status == "ok":
        assert segment["predicted"]["max_contour_error_mm"] <= 0.05
    totals = response.json()["totals"]
    assert totals["cycle_time_s"] >= totals["kinematic_cycle_time_s"] - 1e-9
    assert abs(totals["cycle_time_s"] - (s_mm.size - 1) * period_s) < 1e-9


def test_predict_own_profile(client: TestClient) -> None:
    body = {"toolpath": CUBIC, "model": "arx-test", "profiles": [
        {"feed_table": {"s_mm": [0.0, 300.0, 600.0, 1000.0], "feed_mm_s": [0.0, 200.0, 200.0,
                                                                          0.0]}}]}
    length_mm = None
    response = client.post("/v1/predict", json=body)
    if response.status_code == 422:  # the table is longer than the curve: use its length
        length_mm = float(response.json()["detail"].split("segment is ")[1].split(" mm")[0])
        body["profiles"][0]["feed_table"]["s_mm"][-1] = length_mm
        body["profiles"][0]["feed_table"]["s_mm"][-2] = length_mm * 0.6
        response = client.post("/v1/predict", json=body)
    assert response.status_code == 200, response.text
    result = PredictResult.model_validate(response.json())
    segment = response.json()["segments"][0]
    n = segment["n_samples"]
    assert len(segment["ex_mm"]) == len(segment["ey_mm"]) == len(segment["contour_mm"]) == n
    assert result.max_contour_error_mm == pytest.approx(np.max(np.abs(segment["contour_mm"])))
    assert np.all(np.isfinite(segment["ex_mm"]))
    wrong_count = dict(body, profiles=body["profiles"] * 2)
    mismatch = client.post("/v1/predict", json=wrong_count)
    assert mismatch.status_code == 422 and mismatch.json()["error"]["field"] == "profiles"
    beyond = {"toolpath": LINE, "model": "arx-test",
              "profiles": [{"sample_period_s": 0.00025, "s_mm": [0.0, 30.0, 90.0]}]}
    too_far = client.post("/v1/predict", json=beyond)
    assert too_far.status_code == 422 and too_far.json()["error"]["file"] == "profiles[0]"


def test_predict_says_when_a_profile_breaks_the_axis_limits(client: TestClient) -> None:
    """100 mm in one 250 us sample: a prediction outside anything the model knows, said so."""
    body = {"toolpath": {"degree": 1, "control_points": [[0.0, 0.0], [100.0, 0.0]]},
            "model": "arx-test",
            "profiles": [{"sample_period_s": 0.00025, "s_mm": [0.0, 0.0, 100.0, 100.0]}]}
    response = client.post("/v1/predict", json=body)
    assert response.status_code == 200, response.text
    result = response.json()
    assert result["within_limits"] is False and len(result["warnings"]) == 1
    assert result["segments"][0]["limits"]["max_limit_ratio"] > 100.0
    gentle = dict(body, profiles=[{"feed_table": {"s_mm": [0.0, 50.0, 100.0],
                                                 "feed_mm_s": [0.0, 100.0, 0.0]}}])
    calm = client.post("/v1/predict", json=gentle).json()
    assert calm["within_limits"] is True and calm["warnings"] == []


def test_optimize_with_the_programmed_feed(client: TestClient) -> None:
    """``programmed_feed``: the F word (600 mm/min = 10 mm/s) caps the feed."""
    body = {"toolpath": {"format": "gcode", "text": "G21 G17\nG0 X0 Y0\nG1 X20 Y0 F600\nM2\n"},
            "tolerance_mm": 0.05, "model": "arx-test"}
    capped = client.post("/v1/optimize", json={**body, "programmed_feed": True}).json()
    free = client.post("/v1/optimize", json=body).json()
    feed = np.diff(capped["segments"][0]["profile"]["s_mm"]) / 0.00025
    assert feed.max() <= 10.0 * (1 + 1e-9)
    assert capped["segments"][0]["limits"]["feed_max_mm_s"] == 10.0
    assert free["totals"]["cycle_time_s"] < 0.2 * capped["totals"]["cycle_time_s"]


def test_busy_solver_slots_answer_503(client: TestClient, model_settings: Settings) -> None:
    slots = client.app.state.services.sync_slots
    for _ in range(model_settings.max_sync_requests):
        assert slots.acquire(blocking=False)
    try:
        body = {"toolpath": LINE, "tolerance_mm": 0.05, "model": "arx-test"}
        response = client.post("/v1/optimize", json=body)
        assert response.status_code == 503
        assert response.headers["Retry-After"] == str(model_settings.retry_after_s)
    finally:
        for _ in range(model_settings.max_sync_requests):
            slots.release()


def test_oversize_is_refused_or_queued(model_settings: Settings) -> None:
    small = model_settings.model_copy(update={"sync_max_length_mm": 100.0, "run_worker": False})
    with TestClient(create_app(small)) as client:
        body = {"toolpath": CUBIC, "tolerance_mm": 0.05, "model": "arx-test"}
        refused = client.post("/v1/optimize", json=body)
        assert refused.status_code == 413
        assert refused.json()["jobs_url"] == "/v1/jobs" and "POST /v1/jobs" in refused.json()[
            "detail"]
        queued = client.post("/v1/optimize", json={**body, "oversize": "job"})
        assert queued.status_code == 202 and queued.json()["state"] == "queued"
        assert queued.headers["Location"] == f"/v1/jobs/{queued.json()['id']}"
        # the same work through /v1/jobs is the same job (content hash)
        same = client.post("/v1/jobs", json={"kind": "optimize", "items": [body]})
        assert same.status_code == 200 and same.json()["id"] == queued.json()["id"]


def _wait(client: TestClient, job_id: str) -> dict[str, Any]:
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        status = client.get(f"/v1/jobs/{job_id}").json()
        if status["state"] in ("succeeded", "failed"):
            return status
        time.sleep(0.1)
    raise AssertionError("optimize job did not finish")


def test_optimize_job_with_csv_and_gcode_exports(client: TestClient) -> None:
    items = [{"toolpath": {"format": "gcode", "text": "G21\nG0 X0 Y0\nG1 X40 Y30 F3000\nM2\n",
                           "name": "diag.ngc"}, "tolerance_mm": 0.1, "model": "arx-test",
              "time_limit_s": 2.0},
             {"toolpath": {"format": "gcode", "text": "G21\nG19\n", "name": "bad.ngc"},
              "tolerance_mm": 0.1, "model": "arx-test"}]
    job = client.post("/v1/jobs", json={"kind": "optimize", "items": items}).json()
    status = _wait(client, job["id"])
    assert status["state"] == "succeeded" and status["n_ok"] == 1, status
    assert status["items"][1]["error"]["line"] == 2  # the bad item's error, next to the result
    result = client.get(f"/v1/jobs/{job['id']}/result").json()
    profile = result["items"][0]["result"]["segments"][0]["profile"]
    csv = client.get(f"/v1/jobs/{job['id']}/result", params={"format": "csv", "item": 0})
    assert csv.status_code == 200 and csv.headers["content-type"].startswith("text/csv")
    rows = csv.text.strip().splitlines()
    assert rows[0] == "segment,t_s,time_s,x_mm,y_mm,z_mm,feed_mm_s,predicted_contour_mm"
    assert len(rows) - 1 == len(profile["s_mm"])
    last = [float(v) for v in rows[-1].split(",")]
    assert last[3] == pytest.approx(40.0, abs=1e-6) and last[4] == pytest.approx(30.0, abs=1e-6)
    gcode = client.get(f"/v1/jobs/{job['id']}/result", params={"format": "gcode", "item": 0})
    assert gcode.status_code == 200 and "G1 X40.00000 Y30.00000 F" in gcode.text
    assert gcode.text.rstrip().endswith("M2")
    png = client.get(f"/v1/jobs/{job['id']}/result", params={"format": "png", "item": 0})
    assert png.status_code == 200 and png.headers["content-type"] == "image/png"
    assert png.content[:8] == b"\x89PNG\r\n\x1a\n" and len(png.content) > 50_000
    assert f'{job["id"]}-0.png' in png.headers["content-disposition"]
    failed_item = client.get(f"/v1/jobs/{job['id']}/result", params={"format": "csv", "item": 1})
    assert failed_item.status_code == 409 and "item 1 failed" in failed_item.json()["detail"]
    ambiguous = client.get(f"/v1/jobs/{job['id']}/result", params={"format": "csv"})
    assert ambiguous.status_code == 409 and "?item=" in ambiguous.json()["detail"]
    unknown_model = client.post("/v1/jobs", json={"kind": "optimize", "items": [
        dict(items[0], model="nope")]})
    assert unknown_model.status_code == 404


def test_png_of_a_long_result_is_refused_and_of_a_short_one_drawn(model_settings: Settings) -> None:
    """Drawing runs the twin and the baselines again: results above sync_max_motion_s of
    motion get a 413 naming the limit; below it, a PNG (threads here: a small server)."""
    item = {"toolpath": {"format": "gcode", "text": "G21\nG0 X0 Y0\nG1 X40 Y30 F3000\nM2\n"},
            "tolerance_mm": 0.1, "model": "arx-test"}
    for limit_s, expected in ((0.01, 413), (60.0, 200)):
        settings = model_settings.model_copy(update={"sync_max_motion_s": limit_s})
        with TestClient(create_app(settings)) as client:
            job = client.post("/v1/jobs", json={"kind": "optimize", "items": [item]}).json()
            assert _wait(client, job["id"])["state"] == "succeeded"
            png = client.get(f"/v1/jobs/{job['id']}/result", params={"format": "png"})
            assert png.status_code == expected, png.text[:300]
            if expected == 413:
                assert "figures are drawn for at most 0.01 s" in png.json()["detail"]
            else:
                assert png.content[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_killed_solver_process_is_a_500_and_the_service_recovers(
    model_settings: Settings,
) -> None:
    import multiprocessing
    import os
    import signal
    import threading

    settings = model_settings.model_copy(update={"sync_solver": "processes",
                                                 "run_worker": False, "max_sync_requests": 1})
    body = {"toolpath": CUBIC, "tolerance_mm": 0.05, "model": "arx-test", "time_limit_s": 20.0}
    with TestClient(create_app(settings)) as client:
        before = set(multiprocessing.active_children())
        answer: dict[str, Any] = {}
        thread = threading.Thread(
            target=lambda: answer.update(response=client.post("/v1/optimize", json=body)))
        thread.start()
        deadline = time.monotonic() + 60
        while not (set(multiprocessing.active_children()) - before):
            assert time.monotonic() < deadline, "no solver process started"
            time.sleep(0.05)
        time.sleep(1.0)  # let it get into the solve
        for child in set(multiprocessing.active_children()) - before:
            os.kill(child.pid, signal.SIGKILL)
        thread.join(120)
        crashed = answer["response"]
        assert crashed.status_code == 500, crashed.text
        assert "solver" in crashed.json()["detail"]
        assert client.get("/health").status_code == 200  # the API itself is fine
        line = {"toolpath": LINE, "tolerance_mm": 0.05, "model": "arx-test", "time_limit_s": 2.0}
        assert client.post("/v1/optimize", json=line).status_code == 200  # a fresh pool


def test_upload_a_trace_trains_a_model_as_a_job(settings: Settings, tmp_path) -> None:
    from models.traces import write_trace
    from optimizer.excitation import identification_run
    from optimizer.verify import run_identification

    trace_path = tmp_path / "stand.csv"
    write_trace(run_identification(identification_run(24_000, seed=3)), trace_path)
    quick = settings.model_copy(update={"train_series_parallel_epochs": 3,
                                        "train_parallel_epochs": 2})
    with TestClient(create_app(quick)) as client:
        def upload():  # type: ignore[no-untyped-def]
            with trace_path.open("rb") as fh:
                return client.post("/v1/models", data={"name": "my-stand"},
                                   files={"trace": ("stand.csv", fh, "text/csv")})

        accepted = upload()
        assert accepted.status_code == 202, accepted.text
        job = accepted.json()
        assert job["kind"] == "train" and accepted.headers["Location"] == f"/v1/jobs/{job['id']}"
        again = upload()
        assert again.status_code == 200 and again.json()["id"] == job["id"]  # same trace, job
        status = _wait(client, job["id"])
        assert status["state"] == "succeeded", status
        card = client.get("/v1/models/my-stand").json()["card"]
        assert card["name"] == "my-stand" and card["sample_period_s"] == 0.00025
        assert "my-stand" in [m["id"] for m in client.get("/v1/models").json()["models"]]
        # the same upload is the same job, also once it is done (an idempotent submission)
        repeat = upload()
        assert repeat.status_code == 200 and repeat.json()["id"] == job["id"]
        # another trace under an existing model's name is refused
        other_path = tmp_path / "other.csv"
        write_trace(run_identification(identification_run(24_000, seed=4)), other_path)
        with other_path.open("rb") as fh:
            other = client.post("/v1/models", data={"name": "my-stand"},
                                files={"trace": ("other.csv", fh, "text/csv")})
        assert other.status_code == 409 and "exists already" in other.text
        predicted = client.post("/v1/predict", json={
            "toolpath": LINE, "model": "my-stand",
            "profiles": [{"feed_table": {"s_mm": [0.0, 30.0, 60.0],
                                         "feed_mm_s": [0.0, 100.0, 0.0]}}]})
        assert predicted.status_code == 200
        assert np.isfinite(predicted.json()["max_contour_error_mm"])


def test_a_single_segment_without_the_wrapper_is_accepted(client: TestClient) -> None:
    bare = {"degree": 2, "control_points": [[0.0, 0.0], [50.0, 100.0], [100.0, 0.0]]}
    body = {"toolpath": bare, "tolerance_mm": 0.05, "model": "arx-test"}
    response = client.post("/v1/optimize", json=body)
    assert response.status_code == 200, response.text
    wrapped = client.post("/v1/optimize", json={**body, "toolpath": {"segments": [bare]}})
    assert response.json()["segments"][0]["profile"]["s_mm"] == \
        wrapped.json()["segments"][0]["profile"]["s_mm"]
    short = {"toolpath": {"degree": 2, "control_points": [[0.0, 0.0], [1.0, 1.0]]},
             "tolerance_mm": 0.05, "model": "arx-test"}
    error = client.post("/v1/optimize", json=short)
    assert error.status_code == 422
    assert "degree 2 needs at least 3 control points" in error.json()["detail"]


@pytest.mark.parametrize("solver", ["processes", "threads"])
def test_the_solvers_are_warmed_up_at_start(model_settings: Settings, solver: str) -> None:
    """Each solver process loads the default model and optimizes once at start (threads:
    once, in the API process), so the first request does not pay for it."""
    settings = model_settings.model_copy(update={"sync_solver": solver, "warm_up": True,
                                                 "default_model": "arx-test"})
    app = create_app(settings)
    with TestClient(app) as client:
        results = [f.result(timeout=180) for f in app.state.services.warm_ups]
        assert len(results) == (settings.max_sync_requests if solver == "processes" else 1)
        assert all(r["status"] == "ok" and r["model"] == "arx-test" for r in results), results
        pids = {r["pid"] for r in results}
        assert (os.getpid() not in pids) if solver == "processes" else (pids == {os.getpid()})
        assert client.get("/health").json()["solver_warm"] is True
        body = {"toolpath": LINE, "tolerance_mm": 0.05, "time_limit_s": 5.0}
        assert client.post("/v1/optimize", json=body).status_code == 200


def test_a_failed_warm_up_leaves_the_service_up(model_settings: Settings) -> None:
    """No default model: the warm-up says so in the log and its result; the service runs."""
    settings = model_settings.model_copy(update={"warm_up": True, "default_model": "absent"})
    app = create_app(settings)
    with TestClient(app) as client:
        (result,) = [f.result(timeout=60) for f in app.state.services.warm_ups]
        assert result["status"] == "error" and "absent" in result["error"]
        health = client.get("/health")
        assert health.status_code == 200 and health.json()["solver_warm"] is False
        body = {"toolpath": LINE, "tolerance_mm": 0.05, "model": "arx-test", "time_limit_s": 5.0}
        assert client.post("/v1/optimize", json=body).status_code == 200
