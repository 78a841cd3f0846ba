"""``GET /v1/jobs/{id}/preview`` and ``/override``: what the page at ``/`` draws and compares."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from service.app import create_app
from service.preview import MAX_POINTS, SEGMENT_MIN_POINTS, preview
from service.settings import Settings

TOOLPATHS = Path(__file__).resolve().parents[1] / "data" / "linuxcnc"
#: Its jerk-limited plan breaks 0.05 mm on the shipped model (the contour constraint binds).
PROGRAM = TOOLPATHS / "g6_curva_mazatrol_v1-xy.ngc"


def _segment(n: int, rng: np.random.Generator, index: int) -> dict[str, Any]:
    s = np.cumsum(rng.uniform(0.0, 0.5, n))
    contour = rng.normal(0.0, 0.01, n)
    contour[rng.integers(n)] = 0.2  # one sharp peak
    return {"index": index, "status": "ok", "message": "", "cycle_time_s": n * 250e-6,
            "tolerance_mm": 0.25, "margin_mm": 0.01, "baseline": {"kinematic_cycle_time_s": 0.1},
            "predicted": {"max_contour_error_mm": float(np.abs(contour).max()),
                          "contour_mm": contour.tolist()},
            "profile": {"sample_period_s": 250e-6, "s_mm": s.tolist(), "x_mm": s.tolist(),
                        "y_mm": (2 * s).tolist(), "feed_mm_s": (rng.uniform(0, 9, n)).tolist()}}


def test_preview_is_bounded_and_keeps_every_peak() -> None:
    rng = np.random.default_rng(7)
    result = {"status": "ok", "tolerance_mm": 0.25, "totals": {"cycle_time_s": 1.0},
              "segments": [_segment(30_000, rng, 0), _segment(10_000, rng, 1),
                           _segment(50, rng, 2)]}
    view = preview(result, max_points=1000)
    sizes = [len(seg["points"]["s_mm"]) for seg in view["segments"]]
    # the budget, plus each segment's last and worst sample (and a short one's minimum)
    assert sum(sizes) <= 1000 + 3 * 2 + SEGMENT_MIN_POINTS
    assert SEGMENT_MIN_POINTS // 2 < sizes[2] <= SEGMENT_MIN_POINTS + 2
    assert sizes[0] > 2 * sizes[1] > 0  # shared in proportion to the samples
    for seg, data in zip(view["segments"], result["segments"], strict=True):
        contour = np.abs(np.asarray(data["predicted"]["contour_mm"]))
        kept = np.asarray(seg["points"]["sample"])
        assert kept[0] == 0 and kept[-1] == contour.size - 1 and np.all(np.diff(kept) > 0)
        # between two kept samples no error is more than one bucket away from a kept peak:
        # the largest |error| of every bucket is kept, so the drawing's envelope is exact
        assert np.abs(seg["points"]["contour_mm"]).max() == pytest.approx(contour.max(),
                                                                          abs=1e-7)
        assert seg["worst"]["sample"] == int(np.argmax(contour))
        assert seg["worst"]["contour_mm"] == pytest.approx(0.2)
        for key in ("s_mm", "x_mm", "y_mm", "feed_mm_s"):
            assert seg["points"][key] == pytest.approx(
                np.asarray(data["profile"][key])[kept].tolist(), abs=1e-4)
    size = len(json.dumps(preview(result, max_points=MAX_POINTS)))
    assert size < 1_500_000


def _finished(client: TestClient, body: dict[str, Any]) -> str:
    job = client.post("/v1/jobs", json=body)
    assert job.status_code in (200, 201), job.text
    job_id = job.json()["id"]
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        if client.get(f"/v1/jobs/{job_id}").json()["state"] in ("succeeded", "failed"):
            return str(job_id)
        time.sleep(0.05)
    raise AssertionError("the job did not finish")


def test_preview_and_override_routes(settings: Settings) -> None:
    from optimizer.planning.evaluation import check_profile
    from optimizer.planning.limits import MachineLimits
    from optimizer.planning.pipeline import jerk_limited_segment, time_scaled
    from service import engine

    item = {"toolpath": {"format": "gcode", "text": PROGRAM.read_text(), "name": PROGRAM.name},
            "tolerance_mm": 0.05}
    with TestClient(create_app(settings)) as client:
        job_id = _finished(client, {"kind": "optimize", "items": [item]})
        result = client.get(f"/v1/jobs/{job_id}/result").json()["items"][0]["result"]
        view = client.get(f"/v1/jobs/{job_id}/preview", params={"max_points": 500})
        assert view.status_code == 200, view.text
        body = view.json()
        assert body["totals"] == result["totals"] and body["status"] == result["status"]
        assert len(body["segments"][0]["points"]["s_mm"]) <= 502
        assert body["segments"][0]["n_samples"] == len(result["segments"][0]["profile"]["s_mm"])
        assert client.get(f"/v1/jobs/{job_id}/preview",
                          params={"max_points": MAX_POINTS + 1}).status_code == 422
        assert client.get(f"/v1/jobs/{job_id}/preview", params={"item": 1}).status_code == 404
        assert client.get(f"/v1/jobs/{'0' * 32}/preview").status_code == 404

        override = client.get(f"/v1/jobs/{job_id}/override")
        assert override.status_code == 200, override.text
        answer = override.json()
        # the jerk-limited plan breaks the tolerance here: the knob must come down, and
        # the optimized plan is faster than the knob
        assert 0.05 <= answer["factor"] < 1.0
        assert answer["jerk_limited_cycle_time_s"] == pytest.approx(
            result["totals"]["jerk_limited_cycle_time_s"], abs=1e-9)
        assert result["totals"]["cycle_time_s"] < answer["cycle_time_s"]
        # at the factor found, the slowed jerk-limited plan holds the same target
        curve = engine.load_program(item["toolpath"]).segments[0].curve
        slowed = time_scaled(jerk_limited_segment(curve, MachineLimits()), answer["factor"])
        model = engine._load_model("default", settings.models_dir)
        check = check_profile(curve, slowed, None, model)
        target = 0.05 - result["segments"][0]["margin_mm"]
        assert check.max_contour_error_mm <= target
        assert check.max_contour_error_mm == pytest.approx(answer["max_contour_error_mm"],
                                                           abs=1e-9)
        assert slowed.duration_s == pytest.approx(answer["cycle_time_s"], abs=1e-9)

        paths = client.post("/v1/jobs", json={"kind": "path_info", "items": [
            {"toolpath": item["toolpath"]}]}).json()["id"]
        _finished(client, {"kind": "path_info", "items": [{"toolpath": item["toolpath"]}]})
        assert client.get(f"/v1/jobs/{paths}/preview").status_code == 409
        assert client.get(f"/v1/jobs/{paths}/override").status_code == 409


def test_preview_and_override_need_the_key(settings: Settings) -> None:
    keyed = settings.model_copy(update={"api_keys": ["k"], "run_worker": False})
    with TestClient(create_app(keyed)) as client:
        for route in ("preview", "override"):
            assert client.get(f"/v1/jobs/{'0' * 32}/{route}").status_code == 401
            assert client.get(f"/v1/jobs/{'0' * 32}/{route}",
                              headers={"X-API-Key": "k"}).status_code == 404


def test_the_page_and_its_files_are_served(settings: Settings) -> None:
    with TestClient(create_app(settings.model_copy(update={"run_worker": False}))) as client:
        page = client.get("/")
        assert page.status_code == 200 and "text/html" in page.headers["content-type"]
        assert 'id="toolpath"' in page.text and "/page/app.js" in page.text
        for name, media in (("app.js", "text/javascript"), ("style.css", "text/css")):
            got = client.get(f"/page/{name}")
            assert got.status_code == 200 and got.headers["content-type"].startswith(media)
        assert client.get("/page/index.html").status_code == 404
        assert client.get("/page/..%2Fswagger%2FLICENSE").status_code == 404
        assert "/" not in client.get("/openapi.json").json()["paths"]


def test_the_new_routes_are_plain_functions() -> None:
    """No solver or database call on the event loop (as every other route)."""
    import inspect

    from service.routers import page, preview

    endpoints = [route.endpoint for module in (page, preview) for route in module.router.routes]
    assert len(endpoints) == 4
    assert not [e.__name__ for e in endpoints if inspect.iscoroutinefunction(e)]
