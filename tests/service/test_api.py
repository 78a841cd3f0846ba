"""Every route and error code through TestClient (the app in process, real store and worker)."""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from service.app import create_app
from service.schemas import MAX_BATCH_ITEMS
from service.settings import Settings

LINE = {"units": "mm", "segments": [{"degree": 1, "control_points": [[0.0, 0.0], [10.0, 0.0]]}]}
CUBIC = {"units": "mm", "segments": [{"degree": 3, "control_points": [
    [100.0, 100.0], [300.0, 500.0], [700.0, 500.0], [900.0, 100.0]]}]}


def make_client(settings: Settings) -> TestClient:
    return TestClient(create_app(settings))


@pytest.fixture
def client(settings: Settings) -> Iterator[TestClient]:
    with make_client(settings) as client:  # runs the lifespan: the worker is on
        yield client


@pytest.fixture
def idle_client(settings: Settings) -> Iterator[TestClient]:
    """No worker: jobs stay queued."""
    with make_client(settings.model_copy(update={"run_worker": False})) as client:
        yield client


def wait_done(client: TestClient, job_id: str, timeout_s: float = 60.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        status = client.get(f"/v1/jobs/{job_id}").json()
        if status["state"] in ("succeeded", "failed", "cancelled"):
            return status
        time.sleep(0.05)
    raise AssertionError(f"job {job_id} not finished")


# --- health, metrics, OpenAPI ---------------------------------------------------------------
def test_health(client: TestClient) -> None:
    response = client.get("/health")
    assert response.status_code == 200
    body = response.json()
    assert body["status"] == "ok" and body["database"] == "ok" and body["worker"] is True
    assert body["executor"] == "threads" and body["queued_jobs"] == 0
    assert body["solver_warm"] is None  # the warm-up is off in these settings


def test_health_503_when_the_database_is_gone(settings: Settings, postgres_server: str) -> None:
    import psycopg

    name = f"cf_health_{int(time.time() * 1000)}"
    admin = postgres_server.replace("postgresql+psycopg://", "postgresql://")
    with psycopg.connect(admin, autocommit=True) as conn:
        conn.execute(f'CREATE DATABASE "{name}"')
    url = postgres_server.rsplit("/", 1)[0] + f"/{name}"
    with make_client(settings.model_copy(update={"database_url": url,
                                                 "run_worker": False})) as client:
        assert client.get("/health").status_code == 200
        client.app.state.services.store.engine.dispose()
        with psycopg.connect(admin, autocommit=True) as conn:
            conn.execute(f'DROP DATABASE "{name}" WITH (FORCE)')
        response = client.get("/health")
        assert response.status_code == 503
        assert response.json()["status"] == "degraded"
        assert int(response.headers["Retry-After"]) >= 1


def test_metrics_counts_requests_and_queue(idle_client: TestClient) -> None:
    idle_client.get("/health")
    idle_client.post("/v1/jobs", json={"kind": "path_info", "items": [{"toolpath": LINE}]})
    text = idle_client.get("/metrics").text
    assert 'contourfeed_http_requests_total{method="GET",route="/health",status="200"} 1.0' in text
    assert 'contourfeed_jobs{state="queued"} 1.0' in text
    assert "contourfeed_http_request_duration_seconds_bucket" in text
    assert "contourfeed_solve_seconds" in text


def test_openapi_has_every_route_with_examples(client: TestClient) -> None:
    spec = client.get("/openapi.json").json()
    assert set(spec["paths"]) == {
        "/v1/optimize", "/v1/predict", "/v1/models", "/v1/models/{model_id}",
        "/v1/models/{model_id}/check", "/v1/jobs", "/v1/jobs/{job_id}",
        "/v1/jobs/{job_id}/result", "/v1/jobs/{job_id}/preview",
        "/v1/jobs/{job_id}/override", "/health", "/metrics"}
    schemas = spec["components"]["schemas"]
    for name in ("OptimizeRequest", "PredictRequest", "ToolpathDocument", "JobStatus"):
        assert schemas[name].get("examples"), name
    assert "413" in spec["paths"]["/v1/optimize"]["post"]["responses"]
    assert schemas["OptimizeRequest"]["properties"]["tolerance_mm"]["minimum"] == 1e-4


# --- auth and CORS ------------------------------------------------------------------------------
def test_docs_are_served_without_the_internet(client: TestClient) -> None:
    """/docs loads Swagger UI from the service itself (FastAPI's default page takes it
    from cdn.jsdelivr.net: blank on a machine without internet)."""
    page = client.get("/docs")
    assert page.status_code == 200 and "text/html" in page.headers["content-type"]
    assert "cdn.jsdelivr.net" not in page.text and "://" not in page.text
    for asset in ("swagger-ui-bundle.js", "swagger-ui.css"):
        assert f"/docs/static/{asset}" in page.text
        got = client.get(f"/docs/static/{asset}")
        assert got.status_code == 200 and len(got.content) > 10_000
    assert "/openapi.json" in page.text
    assert client.get("/docs/oauth2-redirect").status_code == 200


def test_api_keys_guard_every_v1_route(settings: Settings) -> None:
    keyed = settings.model_copy(update={"api_keys": ["s3cret", "other"], "run_worker": False})
    with make_client(keyed) as client:
        for method, path in [("GET", "/v1/models"), ("GET", "/v1/jobs"),
                             ("GET", "/v1/jobs/" + "0" * 32), ("DELETE", "/v1/jobs/" + "0" * 32),
                             ("POST", "/v1/optimize"), ("POST", "/v1/predict"),
                             ("POST", "/v1/jobs"), ("POST", "/v1/models/default/check")]:
            response = client.request(method, path, json={})
            assert response.status_code == 401, (method, path)
            assert response.headers["WWW-Authenticate"] == "Bearer"
        assert client.get("/v1/models", headers={"X-API-Key": "wrong"}).status_code == 401
        assert client.get("/v1/models", headers={"X-API-Key": "s3cret"}).status_code == 200
        assert client.get("/v1/models", headers={"Authorization": "Bearer other"}
                          ).status_code == 200
        assert client.get("/health").status_code == 200  # probes need no key
        assert client.get("/metrics").status_code == 401  # the counts tell what is run here
        assert client.get("/metrics", headers={"X-API-Key": "other"}).status_code == 200


def test_cors_allows_the_configured_origin(settings: Settings) -> None:
    cors = settings.model_copy(update={"cors_origins": ["https://cam.example"],
                                       "run_worker": False})
    with make_client(cors) as client:
        preflight = client.options("/v1/optimize", headers={
            "Origin": "https://cam.example", "Access-Control-Request-Method": "POST",
            "Access-Control-Request-Headers": "content-type,x-api-key"})
        assert preflight.status_code == 200
        assert preflight.headers["access-control-allow-origin"] == "https://cam.example"
        other = client.get("/health", headers={"Origin": "https://evil.example"})
        assert "access-control-allow-origin" not in other.headers


def test_settings_from_environment(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("CONTOURFEED_API_KEYS", "a,b")
    monkeypatch.setenv("CONTOURFEED_CORS_ORIGINS", '["https://x.example"]')
    monkeypatch.setenv("CONTOURFEED_DATA_DIR", str(tmp_path))
    monkeypatch.setenv("CONTOURFEED_SYNC_TIME_LIMIT_S", "7.5")
    s = Settings()
    assert s.api_keys == ["a", "b"] and s.cors_origins == ["https://x.example"]
    assert s.sync_time_limit_s == 7.5
    assert s.resolved_database_url == f"sqlite:///{(tmp_path / 'jobs.sqlite3').resolve()}"


# --- jobs ---------------------------------------------------------------------------------------
def test_job_lifecycle_and_idempotency(client: TestClient, gcode_items) -> None:
    body = {"kind": "path_info", "items": gcode_items(3)}
    created = client.post("/v1/jobs", json=body)
    assert created.status_code == 201
    job = created.json()
    assert created.headers["Location"] == f"/v1/jobs/{job['id']}"
    same = client.post("/v1/jobs", json=body)
    assert same.status_code == 200 and same.json()["id"] == job["id"]
    status = wait_done(client, job["id"])
    assert status["state"] == "succeeded" and status["n_ok"] == 3 and status["items_done"] == 3
    assert status["progress"] == 1.0
    assert [item["status"] for item in status["items"]] == ["ok"] * 3
    result = client.get(f"/v1/jobs/{job['id']}/result").json()
    assert result["n_items"] == 3 and result["items"][0]["result"]["n_segments"] == 6
    assert result["items"][0]["result"]["segments"][0]["degree"] >= 1
    listed = client.get("/v1/jobs", params={"state": "succeeded"}).json()
    assert [j["id"] for j in listed] == [job["id"]]
    assert client.delete(f"/v1/jobs/{job['id']}").status_code == 409  # already finished
    export = client.get(f"/v1/jobs/{job['id']}/result", params={"format": "csv"})
    assert export.status_code == 409  # geometry summaries have no CSV


def test_job_item_errors_carry_file_and_line(client: TestClient) -> None:
    bad = {"toolpath": {"format": "gcode", "name": "bad.ngc", "text": "G21\nG1 X1 Y1 Q\n"}}
    job = client.post("/v1/jobs", json={"kind": "path_info", "items": [bad]}).json()
    status = wait_done(client, job["id"])
    assert status["state"] == "failed"
    error = status["items"][0]["error"]
    assert error["file"] == "bad.ngc" and error["line"] == 2


def test_cancel_a_queued_job_and_resubmit(idle_client: TestClient) -> None:
    body = {"kind": "path_info", "items": [{"toolpath": LINE}]}
    job = idle_client.post("/v1/jobs", json=body).json()
    assert idle_client.get(f"/v1/jobs/{job['id']}/result").status_code == 409
    cancelled = idle_client.delete(f"/v1/jobs/{job['id']}")
    assert cancelled.status_code == 200 and cancelled.json()["state"] == "cancelled"
    again = idle_client.post("/v1/jobs", json=body)
    assert again.status_code == 201 and again.json()["state"] == "queued"


def test_unknown_job_is_404(client: TestClient) -> None:
    for method, path in [("GET", "/v1/jobs/nope"), ("GET", "/v1/jobs/nope/result"),
                         ("DELETE", "/v1/jobs/nope")]:
        response = client.request(method, path)
        assert response.status_code == 404 and "no job" in response.json()["detail"]


def test_full_queue_answers_503_with_retry_after(settings: Settings) -> None:
    full = settings.model_copy(update={"max_queued_jobs": 1, "run_worker": False,
                                       "retry_after_s": 7})
    with make_client(full) as client:
        first = client.post("/v1/jobs", json={"kind": "path_info", "items": [{"toolpath": LINE}]})
        assert first.status_code == 201
        second = client.post("/v1/jobs", json={"kind": "path_info",
                                               "items": [{"toolpath": CUBIC}]})
        assert second.status_code == 503 and second.headers["Retry-After"] == "7"
        assert "queue is full" in second.json()["detail"]


def test_batch_validation(idle_client: TestClient) -> None:
    assert idle_client.post("/v1/jobs", json={"kind": "sleep", "items": [{}]}).status_code == 422
    assert idle_client.post("/v1/jobs", json={"kind": "path_info", "items": []}
                            ).status_code == 422
    many = {"kind": "path_info", "items": [{"toolpath": LINE}] * (MAX_BATCH_ITEMS + 1)}
    response = idle_client.post("/v1/jobs", json=many)
    assert response.status_code == 413 and response.json()["detail"][0]["type"] == "too_long"


# --- input errors are 4xx with a precise message ----------------------------------------------
def _optimize(client: TestClient, toolpath: Any, **extra: Any) -> Any:
    return client.post("/v1/optimize", json={"toolpath": toolpath, "tolerance_mm": 0.05, **extra})


def test_invalid_nurbs_is_422_with_the_geometry_message(client: TestClient) -> None:
    bad_knots = {"segments": [{"degree": 2, "control_points": [[0, 0], [1, 1], [2, 0]],
                               "knots": [0, 0, 1, 1]}]}
    response = _optimize(client, bad_knots)
    assert response.status_code == 422
    body = response.json()
    assert "knot" in body["detail"] and body["error"]["message"]
    decreasing = {"segments": [{"degree": 1, "control_points": [[0, 0], [1, 1]],
                                "knots": [0, 1, 0.5, 1]}]}
    assert "non-decreasing" in _optimize(client, decreasing).json()["detail"]


def test_malformed_gcode_is_422_with_the_line(client: TestClient) -> None:
    text = "G21 G17\nG0 X0 Y0\nG18\nG1 X10 Y0\n"
    response = _optimize(client, {"format": "gcode", "text": text, "name": "part.ngc"})
    assert response.status_code == 422
    error = response.json()["error"]
    assert error["file"] == "part.ngc" and error["line"] == 3
    assert response.json()["detail"].startswith("part.ngc:3:")


@pytest.mark.parametrize(("toolpath", "loc", "message"), [
    ({"degree": 2, "control_points": [[0, 0], [50, "x"], [100, 0]]},
     ["body", "toolpath", "segment", "control_points", 1, 1], "valid number"),
    ({"segments": [{"degree": 1, "control_points": [[0, 0], [1, 1]]}], "degree": 3},
     ["body", "toolpath", "document", "degree"], "Extra inputs"),
    ({"format": "svg", "text": "<svg/>"}, ["body", "toolpath", "text", "format"], "'gcode'"),
    (5, ["body", "toolpath"], "a toolpath is an object"),
])
def test_a_bad_toolpath_gets_the_errors_of_its_own_shape(
    client: TestClient, toolpath: Any, loc: list[Any], message: str
) -> None:
    """The shape is chosen by its keys (segments / text, format / a bare segment), so the
    errors are that shape's only, not the other two shapes' complaints as well."""
    response = _optimize(client, toolpath)
    assert response.status_code == 422
    detail = response.json()["detail"]
    assert [d["loc"] for d in detail] == [loc] and message in detail[0]["msg"]


def test_malformed_dxf_is_422(client: TestClient) -> None:
    response = _optimize(client, {"format": "dxf", "text": "0\nSECTION\n2\nBROKEN\n"})
    assert response.status_code == 422 and response.json()["error"]["message"]


@pytest.mark.parametrize("patch", [
    {"tolerance_mm": 0}, {"tolerance_mm": -1}, {"tolerance_mm": "x"},
    {"limits": {"all": {"v_max_mm_s": 0}}}, {"limits": {"x": {"a_max_mm_s2": -5}}},
    {"limits": {"z": {}}}, {"time_limit_s": 0}, {"model": "../etc"}, {"unexpected": 1},
])
def test_out_of_range_fields_are_422(client: TestClient, patch: dict[str, Any]) -> None:
    body = {"toolpath": LINE, "tolerance_mm": 0.05, **patch}
    response = client.post("/v1/optimize", json=body)
    assert response.status_code == 422, response.text
    assert isinstance(response.json()["detail"], list)


def test_non_finite_numbers_are_422(client: TestClient) -> None:
    raw = json.dumps({"toolpath": LINE, "tolerance_mm": 0.05}).replace(
        '[10.0, 0.0]', '[NaN, 0.0]')
    response = client.post("/v1/optimize", content=raw,
                           headers={"Content-Type": "application/json"})
    assert response.status_code == 422
    raw = json.dumps({"toolpath": LINE, "tolerance_mm": 0.05}).replace("0.05", "Infinity")
    assert client.post("/v1/optimize", content=raw,
                       headers={"Content-Type": "application/json"}).status_code == 422


def test_body_size_cap_is_413(settings: Settings) -> None:
    small = settings.model_copy(update={"max_body_bytes": 2000, "run_worker": False})
    with make_client(small) as client:
        big = {"toolpath": {"format": "gcode", "text": "G1 X1\n" * 1000}, "tolerance_mm": 0.1}
        response = client.post("/v1/optimize", json=big)
        assert response.status_code == 413 and "2000 bytes" in response.json()["detail"]

        def chunks() -> Iterator[bytes]:  # no Content-Length: counted while streaming
            payload = json.dumps(big).encode()
            for k in range(0, len(payload), 500):
                yield payload[k:k + 500]

        streamed = client.post("/v1/optimize", content=chunks(),
                               headers={"Content-Type": "application/json"})
        assert streamed.status_code == 413


def test_control_point_cap_is_413(client: TestClient) -> None:
    from service.schemas import MAX_CONTROL_POINTS

    n = MAX_CONTROL_POINTS // 2 + 1
    segment = {"degree": 1, "control_points": [[float(k), 0.0] for k in range(n)]}
    response = _optimize(client, {"segments": [segment, segment]})
    assert response.status_code == 413
    assert "control points" in response.json()["detail"][0]["msg"]


def test_unknown_model_is_404(client: TestClient) -> None:
    response = _optimize(client, LINE, model="no-such-model")
    assert response.status_code == 404 and "no-such-model" in response.json()["detail"]
    assert client.get("/v1/models/no-such-model").status_code == 404
    predict = client.post("/v1/predict", json={
        "toolpath": LINE, "model": "no-such-model",
        "profiles": [{"sample_period_s": 0.00025, "s_mm": [0.0, 0.001, 0.002]}]})
    assert predict.status_code == 404


def test_predict_validation(client: TestClient) -> None:
    no_profiles = client.post("/v1/predict", json={"toolpath": LINE, "profiles": []})
    assert no_profiles.status_code == 422
    negative_feed = client.post("/v1/predict", json={"toolpath": LINE, "profiles": [
        {"feed_table": {"s_mm": [0, 10], "feed_mm_s": [-1, 0]}}]})
    assert negative_feed.status_code == 422
    bad_path = client.post("/v1/predict", json={
        "toolpath": {"format": "gcode", "text": "G18\n", "name": "p.ngc"},
        "profiles": [{"s_mm": [0.0, 1.0]}]})
    assert bad_path.status_code == 422 and bad_path.json()["error"]["line"] == 1


def test_models_list(client: TestClient) -> None:
    response = client.get("/v1/models")
    assert response.status_code == 200
    assert isinstance(response.json()["models"], list)


def test_model_upload_rejects_bad_traces(client: TestClient) -> None:
    wrong_type = client.post("/v1/models", files={"trace": ("trace.txt", b"hello", "text/plain")})
    assert wrong_type.status_code == 422 and "parquet or .csv" in wrong_type.json()["detail"]
    bad_csv = client.post("/v1/models", files={"trace": ("run.csv", b"a,b\n1,2\n", "text/csv")})
    assert bad_csv.status_code == 422
    assert bad_csv.json()["error"]["file"] == "run.csv"
    no_file = client.post("/v1/models", data={"name": "m1"})
    assert no_file.status_code == 422


def test_no_route_is_a_coroutine(client: TestClient) -> None:
    """Solver and database calls never run on the event loop: every endpoint is a plain def."""
    import inspect

    from service.routers import health, jobs, models, optimize, predict

    endpoints = [route.endpoint for module in (optimize, predict, models, jobs, health)
                 for route in module.router.routes]
    assert len(endpoints) == 13  # 10 paths, 13 operations
    assert not [e.__name__ for e in endpoints if inspect.iscoroutinefunction(e)]


def test_motion_time_caps(settings: Settings) -> None:
    """A creeping feed limit would mean millions of samples: refused before any solver work."""
    import shutil

    from models.artifacts import DEFAULT_MODEL_DIR

    shutil.copytree(DEFAULT_MODEL_DIR, settings.models_dir / "probe")
    with make_client(settings.model_copy(update={"run_worker": False})) as client:
        body = {"toolpath": LINE, "tolerance_mm": 0.05, "model": "probe",
                "limits": {"feed_max_mm_s": 0.01}}  # 10 mm at 0.01 mm/s: 1000 s
        refused = client.post("/v1/optimize", json=body)
        assert refused.status_code == 413 and "1000 s of motion" in refused.json()["detail"]
        batch = client.post("/v1/jobs", json={"kind": "optimize", "items": [body]})
        assert batch.status_code == 413 and "item 0" in batch.json()["detail"]
        slow = dict(body, limits={"feed_max_mm_s": 0.1})  # 100 s: a job, not a sync call
        pointed = client.post("/v1/optimize", json=slow)
        assert pointed.status_code == 413 and pointed.json()["jobs_url"] == "/v1/jobs"
        assert client.post("/v1/jobs", json={"kind": "optimize", "items": [slow]}
                           ).status_code == 201
        bad_item = {"toolpath": {"format": "gcode", "text": "G18\n"}, "tolerance_mm": 0.05,
                    "model": "probe"}
        assert client.post("/v1/jobs", json={"kind": "optimize", "items": [bad_item]}
                           ).status_code == 201  # fails as its own item, with its message


def test_app_survives_several_lifespans(settings: Settings) -> None:
    app = create_app(settings)
    for k in range(2):
        with TestClient(app) as client:
            job = client.post("/v1/jobs", json={"kind": "path_info", "items": [
                {"toolpath": {"segments": [{"degree": 1,
                                            "control_points": [[0, 0], [1, k + 1]]}]}}]})
            assert wait_done(client, job.json()["id"])["state"] == "succeeded"
            assert client.get("/health").json()["worker"] is True


def test_optimize_job_exports_g52_blocks_and_answers_decimated_or_full_profiles(
        client: TestClient, monkeypatch) -> None:
    """An optimize job's G-code with ``motion_mode=g5.2`` is G5.2 blocks (G93 with it: 422);
    its JSON answer is decimated when the result holds more samples than the answer keeps
    (``profiles`` says so), whole with ``full_profiles``; the exports use the whole result."""
    from optimizer.planning import result as result_module

    text = "G21 G90 G17\nG0 Z5\nG0 X0 Y0\nG1 Z-1 F300\nF3000\nG1 X20 Y0\nG3 X20 Y10 I0 J5\n" \
        "G1 X0 Y10\nG0 Z5\nM2\n"
    item = {"toolpath": {"format": "gcode", "text": text, "name": "u.ngc"}, "tolerance_mm": 0.1}
    jobs = {}
    for full in (False, True):
        job = client.post("/v1/jobs", json={"kind": "optimize",
                                            "items": [{**item, "full_profiles": full}]}).json()
        assert wait_done(client, job["id"])["state"] == "succeeded"
        jobs[full] = job["id"]
    g5 = client.get(f"/v1/jobs/{jobs[False]}/result",
                    params={"format": "gcode", "motion_mode": "g5.2"})
    assert g5.status_code == 200 and "G5.2" in g5.text and "G5.3" in g5.text
    bad = client.get(f"/v1/jobs/{jobs[False]}/result",
                     params={"format": "gcode", "motion_mode": "g5.2", "feed_mode": "g93"})
    assert bad.status_code == 422 and "G93" in bad.text
    g93 = client.get(f"/v1/jobs/{jobs[False]}/result",
                     params={"format": "gcode", "feed_mode": "g93"})
    assert g93.status_code == 200 and "G93" in g93.text
    whole = client.get(f"/v1/jobs/{jobs[True]}/result").json()["items"][0]["result"]
    n = len(whole["segments"][0]["profile"]["s_mm"])
    default = result_module.decimate_result.__defaults__
    monkeypatch.setattr(result_module.decimate_result, "__defaults__", (n // 4,))
    try:
        small = client.get(f"/v1/jobs/{jobs[False]}/result").json()["items"][0]["result"]
        again = client.get(f"/v1/jobs/{jobs[True]}/result").json()["items"][0]["result"]
    finally:
        monkeypatch.setattr(result_module.decimate_result, "__defaults__", default)
    assert small["profiles"]["decimated"] and small["profiles"]["n_samples"] == n
    assert len(small["segments"][0]["profile"]["s_mm"]) < n / 2
    assert "profiles" not in again and len(again["segments"][0]["profile"]["s_mm"]) == n
    csv = client.get(f"/v1/jobs/{jobs[False]}/result", params={"format": "csv"})
    assert csv.status_code == 200 and len(csv.text.splitlines()) == n + 1
