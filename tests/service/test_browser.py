"""The pages in a real browser: headless Chromium (Debian's ``chromium``, installed by
``python3 dev.py test``) driven by Playwright, against a real uvicorn on loopback.

One server and one browser for the module; every test opens its own context (a
fresh profile: no storage, no cache). Every request the pages make is checked to
stay on the server (no CDN, no online validator): the pages must work offline.
"""

from __future__ import annotations

import os
import re
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from playwright import sync_api

ROOT = Path(__file__).resolve().parents[2]
TOOLPATHS = Path(__file__).resolve().parents[1] / "data" / "linuxcnc"
CHROMIUM = Path("/usr/bin/chromium")
#: A small program whose contour constraint binds at 0.02 mm (the optimized plan is slower
#: than the jerk-limited one, faster than the feed override): about 2 s of CPU to optimize
#: with the shipped model.
PROGRAM = TOOLPATHS / "g6_curva_stella_v1.ngc"
TOLERANCE_MM = 0.02
#: Screenshots of the page, for the README (written when CONTOURFEED_SCREENSHOTS is set).
SCREENSHOTS = os.environ.get("CONTOURFEED_SCREENSHOTS")
LAUNCH_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
               "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def _start(tmp: Path, extra_env: dict[str, str]) -> tuple[subprocess.Popen[bytes], str, Path]:
    """``contourfeed serve`` on a free loopback port (not waited for: see :func:`_wait`)."""
    port = _free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("CONTOURFEED_")}
    env.update({"CONTOURFEED_DATA_DIR": str(tmp / f"data-{port}"), "CONTOURFEED_POLL_S": "0.05",
                "CONTOURFEED_HEARTBEAT_S": "0.2", "CONTOURFEED_WARM_UP": "false",
                "CONTOURFEED_EXECUTOR": "threads", "PYTHONPATH": str(ROOT), **extra_env})
    log = tmp / f"serve-{port}.log"
    with open(log, "wb") as out:
        proc = subprocess.Popen(
            [str(Path(sys.executable).parent / "contourfeed"), "serve", "--port", str(port),
             "--log-level", "warning"], env=env, stdout=out, stderr=subprocess.STDOUT, cwd=ROOT)
    return proc, f"http://127.0.0.1:{port}", log


def _wait(proc: subprocess.Popen[bytes], url: str, log: Path) -> None:
    """Until ``/health`` answers (or fail with the service's log)."""
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise AssertionError(f"the service exited: {log.read_text()[-3000:]}")
        try:
            if httpx.get(f"{url}/health", timeout=2).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    proc.kill()
    raise AssertionError(f"the service did not answer: {log.read_text()[-3000:]}")


def _stop(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)


#: The key of the second server (``CONTOURFEED_API_KEYS``).
API_KEY = "shop-key"


@pytest.fixture(scope="module")
def servers(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, str]]:
    """Two services started side by side: ``open`` (no keys) and ``keyed`` (:data:`API_KEY`)."""
    tmp = tmp_path_factory.mktemp("service")
    started = {"open": _start(tmp, {}), "keyed": _start(tmp, {"CONTOURFEED_API_KEYS": API_KEY})}
    try:
        for proc, url, log in started.values():
            _wait(proc, url, log)
        yield {name: url for name, (_, url, _) in started.items()}
    finally:
        for proc, _, log in started.values():
            _stop(proc)
            sys.stdout.write(log.read_text()[-3000:])


@pytest.fixture(scope="module")
def server(servers: dict[str, str]) -> str:
    return servers["open"]


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    if not CHROMIUM.exists():
        pytest.fail(f"{CHROMIUM} is missing (python3 dev.py test installs Debian's chromium)")
    profile = tempfile.mkdtemp(prefix="contourfeed-chromium-")
    with sync_api.sync_playwright() as pw:
        # a persistent context gives the fresh user-data dir; tests open pages in it
        context = pw.chromium.launch_persistent_context(
            profile, executable_path=str(CHROMIUM), args=LAUNCH_ARGS, headless=True,
            viewport={"width": 1440, "height": 900}, accept_downloads=True)
        try:
            yield context
        finally:
            context.close()
            shutil.rmtree(profile, ignore_errors=True)


class Page:
    """A page of the shared browser that records every URL it requests."""

    def __init__(self, context: Any, server: str) -> None:
        self.server = server
        self.page = context.new_page()
        self.requests: list[str] = []
        self.page.on("request", lambda request: self.requests.append(request.url))
        self.console_errors: list[str] = []
        self.page.on("console", lambda msg: msg.type == "error" and self.console_errors.append(
            msg.text))
        self.page.on("pageerror", lambda err: self.console_errors.append(str(err)))

    def off_server(self) -> list[str]:
        return [u for u in self.requests
                if not (u.startswith(self.server) or u.startswith(("blob:", "data:")))]

    def close(self) -> None:
        self.page.close()


@pytest.fixture
def page(browser: Any, server: str) -> Iterator[Page]:
    p = Page(browser, server)
    try:
        yield p
    finally:
        p.close()


def _screenshot(page: Any, name: str) -> None:
    if SCREENSHOTS:
        Path(SCREENSHOTS).mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(Path(SCREENSHOTS) / name))


# --- /docs --------------------------------------------------------------------------------
def test_docs_render_the_openapi_document_offline(page: Page, server: str) -> None:
    """Swagger UI 5 reads the service's OpenAPI 3.1 and shows its operations, with no
    request leaving the server."""
    spec = httpx.get(f"{server}/openapi.json").json()
    assert spec["openapi"].startswith("3.1")
    p = page.page
    p.goto(f"{server}/docs")
    block = p.locator("#operations-optimize-optimize_v1_optimize_post")
    block.wait_for(state="visible", timeout=20_000)
    assert "POST" in block.inner_text() and "/v1/optimize" in block.inner_text()
    assert p.locator(".opblock").count() >= len([m for path in spec["paths"].values()
                                                 for m in path])
    assert p.get_by_text("Unable to render this definition").count() == 0
    version = p.locator(".info .title").inner_text()
    assert "contourfeed" in version and "OAS 3.1" in version
    _screenshot(p, "docs_page.png")
    assert page.off_server() == []
    assert page.console_errors == []


# --- the page at / ----------------------------------------------------------------------------
def _job_json(server: str, job_id: str) -> dict[str, Any]:
    return httpx.get(f"{server}/v1/jobs/{job_id}/result").json()


def _shown_number(p: Any, element_id: str) -> float:
    text = p.locator(f"#{element_id}").inner_text()
    match = re.match(r"\s*([0-9.]+)", text)
    assert match, (element_id, text)
    return float(match.group(1))


def test_page_optimizes_a_program_and_offers_the_job_files(page: Page, server: str) -> None:
    p = page.page
    p.goto(f"{server}/")
    p.get_by_label("Model").select_option("default")
    p.get_by_label("Toolpath", exact=True).set_input_files(str(PROGRAM))
    p.get_by_label("Tolerance (mm)").fill(str(TOLERANCE_MM))
    p.get_by_role("button", name="Optimize").click()
    p.locator("#result:not([hidden])").wait_for(timeout=120_000)
    job_id = p.locator("#job-id").inner_text()
    assert re.fullmatch(r"[0-9a-f]{16,64}", job_id)
    assert f"job={job_id}" in p.url

    result = _job_json(server, job_id)
    assert result["state"] == "succeeded" and result["n_ok"] == 1
    plan = result["items"][0]["result"]
    totals = plan["totals"]

    # the status in words and the numbers, as the job's JSON has them (to the digits shown)
    assert p.locator("#verdict").get_attribute("data-status") == plan["status"] == "ok"
    assert p.locator("#verdict").inner_text().startswith("OK")
    for element_id, value in [("cycle-time", totals["cycle_time_s"]),
                              ("kinematic-time", totals["kinematic_cycle_time_s"]),
                              ("jerk-time", totals["jerk_limited_cycle_time_s"]),
                              ("max-error", totals["max_contour_error_mm"]),
                              ("tolerance-out", plan["tolerance_mm"]),
                              ("margin", plan["segments"][0]["margin_mm"])]:
        assert _shown_number(p, element_id) == pytest.approx(value, abs=0.6e-4), element_id
        assert float(p.locator(f"#{element_id}").get_attribute("data-value")) == value
    assert int(p.locator("#segments").inner_text()) == totals["n_segments"]

    # the feed override that holds the same tolerance: the route's answer, slower than ours
    p.locator("#override-time[data-value]").wait_for(timeout=60_000)
    override = httpx.get(f"{server}/v1/jobs/{job_id}/override", timeout=60).json()
    assert _shown_number(p, "override-time") == pytest.approx(override["cycle_time_s"], abs=0.6e-4)
    assert f"{round(override['factor'] * 100)} % feed" in p.locator("#override-time").inner_text()
    assert totals["cycle_time_s"] < override["cycle_time_s"]
    assert float(p.locator("#saved").get_attribute("data-value")) == pytest.approx(
        override["cycle_time_s"] - totals["cycle_time_s"], abs=1e-12)

    # the drawing: one stroke per kept sample pair, coloured by feed, the worst place marked
    n_points = len(httpx.get(f"{server}/v1/jobs/{job_id}/preview").json()
                   ["segments"][0]["points"]["s_mm"])
    assert n_points > 100
    assert p.locator("#path-lines line").count() == n_points - 1
    assert len({p.locator("#path-lines line").nth(k).get_attribute("stroke")
                for k in range(0, n_points - 1, max(1, n_points // 20))}) > 3
    assert "worst predicted error" in p.locator("#worst-marker").text_content()
    worst = max(abs(e) for e in plan["segments"][0]["predicted"]["contour_mm"])
    assert f"{worst:.4f}" in p.locator("#worst-marker").text_content()
    assert p.locator("#feed-line").get_attribute("d").count("L") == n_points - 1
    assert p.locator("#error-line").get_attribute("d").count("L") == n_points - 1

    # hovering the error chart: arc length, feed and error of a real sample of the result
    box = p.locator("#error-svg").bounding_box()
    p.mouse.move(box["x"] + 0.6 * box["width"], box["y"] + 0.5 * box["height"])
    readout = p.locator("#readout")
    s_mm, feed = float(readout.get_attribute("data-s")), float(readout.get_attribute("data-feed"))
    profile = plan["segments"][0]["profile"]
    k = min(range(len(profile["s_mm"])), key=lambda i: abs(profile["s_mm"][i] - s_mm))
    assert profile["s_mm"][k] == pytest.approx(s_mm, abs=1e-6)
    assert profile["feed_mm_s"][k] == pytest.approx(feed, abs=1e-4)
    contour = plan["segments"][0]["predicted"]["contour_mm"][k]
    assert float(readout.get_attribute("data-err")) == pytest.approx(contour, abs=1e-7)
    text = readout.inner_text()
    assert f"Arc length {s_mm:.3f} mm" in text and f"feed {round(feed * 60):,} mm/min" in text
    assert f"predicted error {abs(contour):.4f} mm" in text
    # the keyboard moves the cursor too, and zooms the drawing
    p.locator("#error-svg").focus()
    p.keyboard.press("Home")
    assert float(readout.get_attribute("data-s")) == pytest.approx(0.0, abs=1e-9)
    def first_x() -> float:
        return float(p.locator("#path-lines line").nth(n_points // 3).get_attribute("x2"))

    before = first_x()
    p.locator("#path-svg").focus()
    p.keyboard.press("+")
    assert abs(first_x() - before) > 5.0  # px
    zoomed = first_x()
    area = p.locator("#path-svg").bounding_box()
    p.mouse.move(area["x"] + 40, area["y"] + 40)
    p.mouse.down()
    p.mouse.move(area["x"] + 140, area["y"] + 60, steps=4)
    p.mouse.up()
    assert first_x() == pytest.approx(zoomed + 100.0, abs=1.0)  # dragged 100 px right
    p.get_by_role("button", name="Fit").click()
    assert first_x() == pytest.approx(before, abs=1.0)
    p.mouse.move(box["x"] + 0.6 * box["width"], box["y"] + 0.5 * box["height"])
    _screenshot(p, "page.png")

    # each download is the job's file, byte for byte
    for name, query in [("Download G-code", "format=gcode&item=0"),
                        ("Download CSV", "format=csv&item=0"), ("Download JSON", "format=json")]:
        with p.expect_download() as info:
            p.get_by_role("link", name=name).click()
        got = Path(info.value.path()).read_bytes()
        want = httpx.get(f"{server}/v1/jobs/{job_id}/result?{query}").content
        assert got == want, name
    assert b"G1" in httpx.get(f"{server}/v1/jobs/{job_id}/result?format=gcode&item=0").content

    # the job id in the address reopens the result
    p.goto(f"{server}/?job={job_id}")
    p.locator("#result:not([hidden])").wait_for(timeout=30_000)
    assert _shown_number(p, "cycle-time") == pytest.approx(totals["cycle_time_s"], abs=0.6e-4)
    assert page.off_server() == []
    assert page.console_errors == []


def test_page_shows_a_bad_file_s_message_and_stays_usable(page: Page, server: str,
                                                          tmp_path: Path) -> None:
    bad = tmp_path / "broken.ngc"
    bad.write_text("G21 G17\nG0 X0 Y0\nG1 X10 Y0 F1000\nG5.2 P1 L3\nX0 Y1 P1\nG1 X5 Q\nM2\n")
    p = page.page
    p.goto(f"{server}/")
    p.get_by_label("Toolpath", exact=True).set_input_files(str(bad))
    p.get_by_role("button", name="Optimize").click()
    alert = p.get_by_role("alert")
    alert.wait_for(state="visible", timeout=60_000)
    message = alert.inner_text()
    job_id = p.locator("#job-id").inner_text()
    error = httpx.get(f"{server}/v1/jobs/{job_id}").json()["items"][0]["error"]
    assert message == f"broken.ngc:{error['line']}: {error['message']}"
    assert error["line"] == 6 and "\n" not in message.strip()
    assert "Traceback" not in message
    assert p.locator("#result").is_hidden()
    # a wrong tolerance is refused with the field named; the form still works afterwards
    p.get_by_label("Tolerance (mm)").fill("50")
    p.get_by_role("button", name="Optimize").click()
    p.wait_for_function("document.getElementById('error').textContent.includes('tolerance_mm')")
    assert p.get_by_role("alert").inner_text() == (
        "Tolerance (mm), items.0.tolerance_mm: Input should be less than or equal to 10")
    assert p.get_by_role("button", name="Optimize").is_enabled()
    p.get_by_label("Toolpath", exact=True).set_input_files(str(TOOLPATHS / "g5_nurbs-xy.ngc"))
    p.get_by_label("Tolerance (mm)").fill("0.05")
    p.get_by_role("button", name="Optimize").click()
    p.locator("#result:not([hidden])").wait_for(timeout=120_000)
    assert p.get_by_role("alert").is_hidden()
    assert page.off_server() == []


@pytest.fixture
def keyed_page(browser: Any, servers: dict[str, str]) -> Iterator[Page]:
    p = Page(browser, servers["keyed"])
    try:
        yield p
    finally:
        p.close()


def test_page_asks_for_the_api_key_once(keyed_page: Page) -> None:
    """With keys set, the page asks once (per tab), sends ``X-API-Key`` on every call,
    and its downloads (fetched with the key) are the job's files."""
    page, url = keyed_page, keyed_page.server
    p = page.page
    sent: list[str | None] = []
    p.on("request", lambda r: "/v1/" in r.url and sent.append(r.headers.get("x-api-key")))
    p.goto(f"{url}/")
    p.get_by_role("textbox", name="API key").wait_for(state="visible", timeout=10_000)
    p.get_by_role("textbox", name="API key").fill(API_KEY)
    p.get_by_role("button", name="Use this key").click()
    p.wait_for_function("document.querySelectorAll('#model option[value=default]').length")
    p.reload()
    p.wait_for_function("document.querySelectorAll('#model option[value=default]').length")
    assert p.locator("#key-dialog").is_hidden()
    p.get_by_label("Toolpath", exact=True).set_input_files(str(TOOLPATHS / "g5_trident-xy.ngc"))
    p.get_by_role("button", name="Optimize").click()
    p.locator("#result:not([hidden])").wait_for(timeout=120_000)
    job_id = p.locator("#job-id").inner_text()
    with p.expect_download() as info:
        p.get_by_role("link", name="Download JSON").click()
    want = httpx.get(f"{url}/v1/jobs/{job_id}/result", headers={"X-API-Key": API_KEY})
    assert want.status_code == 200
    assert Path(info.value.path()).read_bytes() == want.content
    assert p.locator("#key-dialog").is_hidden()
    assert sent[0] is None and len(sent) >= 5
    assert all(key == API_KEY for key in sent[1:])
    assert page.off_server() == []
    # the one answer without the key (Chromium logs every 4xx resource)
    assert len(page.console_errors) == 1 and "401" in page.console_errors[0]


def test_page_assets_are_package_data() -> None:
    """The page and Swagger UI ship in the package (pyproject's package-data), with the
    vendored Swagger UI's licence and origin beside it."""
    import tomllib

    from service.app import SWAGGER_DIR
    from service.routers.page import PAGE_DIR

    data = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert "static/**/*" in data["tool"]["setuptools"]["package-data"]["service"]
    for name in ("index.html", "app.js", "style.css"):
        assert (PAGE_DIR / name).is_file()
        assert "://" not in re.sub(r"http://www\.w3\.org/2000/svg", "",
                                   (PAGE_DIR / name).read_text()), name
    for name in ("swagger-ui-bundle.js", "swagger-ui.css", "favicon-32x32.png", "LICENSE",
                 "NOTICE"):
        assert (SWAGGER_DIR / name).is_file()
    notice = (SWAGGER_DIR / "NOTICE").read_text()
    assert "swagger-ui-dist 5." in notice and "Apache-2.0" in notice
