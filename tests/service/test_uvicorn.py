"""A real uvicorn process on loopback (``contourfeed serve``), driven over HTTP and by the CLI."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import httpx
import pytest

from service import engine

CLI = str(Path(sys.executable).parent / "contourfeed")
TOOLPATHS = Path(__file__).resolve().parents[1] / "data" / "linuxcnc"


@pytest.fixture
def server(processes, port: int, tmp_path: Path) -> str:
    env = {"CONTOURFEED_DATA_DIR": str(tmp_path / "data"), "CONTOURFEED_POLL_S": "0.05",
           "CONTOURFEED_HEARTBEAT_S": "0.2", "CONTOURFEED_WARM_UP": "true"}  # as deployed
    processes.serve(env, port)
    return f"http://127.0.0.1:{port}"


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    """The console script in its own process."""
    return subprocess.run([CLI, *args], capture_output=True, text=True, timeout=120)


def _cli_in_process(*args: str):  # type: ignore[no-untyped-def]
    """The same typer app, in this process (faster)."""
    from typer.testing import CliRunner

    from service.cli import app

    return CliRunner().invoke(app, list(args))


def test_uvicorn_answers_and_the_cli_runs_a_job(server: str) -> None:
    health = httpx.get(f"{server}/health").json()
    assert health["status"] == "ok" and health["worker"] is True
    assert "/v1/optimize" in httpx.get(f"{server}/openapi.json").json()["paths"]
    files = [TOOLPATHS / "g6_curva_farfalla_v1.ngc", TOOLPATHS / "g5_butterfly-xy.ngc"]
    submitted = _cli("jobs", "submit", *map(str, files), "--kind", "path_info", "--wait",
                     "--url", server)
    assert submitted.returncode == 0, submitted.stderr
    job = json.loads(submitted.stdout)
    assert job["state"] == "succeeded" and job["n_ok"] == 2
    status = json.loads(_cli_in_process("jobs", "status", job["id"], "--url", server).stdout)
    assert status["id"] == job["id"] and status["items_done"] == 2
    result = json.loads(_cli_in_process("jobs", "result", job["id"], "--url", server).stdout)
    direct = engine.path_info({"format": "gcode", "text": files[1].read_text(),
                               "name": files[1].name})
    assert result["items"][1]["result"] == direct
    assert result["items"][1]["result"]["n_segments"] == 6
    missing = _cli_in_process("jobs", "status", "f" * 32, "--url", server)
    assert missing.exit_code == 2 and "HTTP 404" in missing.stderr
    metrics = httpx.get(f"{server}/metrics").text
    assert 'contourfeed_solve_seconds_count{kind="path_info",status="ok"} 2.0' in metrics


def test_cli_optimize_job_and_csv_export(server: str, tmp_path: Path) -> None:
    part = tmp_path / "slot.ngc"
    part.write_text("G21 G17\nG0 X10 Y10\nG1 X70 Y10 F3000\nM2\n")
    submitted = _cli_in_process("jobs", "submit", str(part), "--tolerance", "0.05", "--wait",
                                "--url", server)
    assert submitted.exit_code == 0, submitted.stderr
    job = json.loads(submitted.stdout)
    assert job["state"] == "succeeded", job
    out = tmp_path / "slot.csv"
    exported = _cli_in_process("jobs", "result", job["id"], "--format", "csv", "--out", str(out),
                               "--url", server)
    assert exported.exit_code == 0, exported.stderr
    rows = out.read_text().strip().splitlines()
    assert rows[0] == "segment,t_s,time_s,x_mm,y_mm,z_mm,feed_mm_s,predicted_contour_mm"
    first, last = rows[1].split(","), rows[-1].split(",")
    assert float(first[3]) == pytest.approx(10.0, abs=1e-6)
    assert float(last[3]) == pytest.approx(70.0, abs=1e-6)
    assert float(last[4]) == pytest.approx(10.0, abs=1e-6)


def test_cli_reports_an_unreachable_service() -> None:
    gone = _cli_in_process("jobs", "status", "0" * 32, "--url", "http://127.0.0.1:9")
    assert gone.exit_code == 2 and "cannot reach the service" in gone.stderr


def test_uvicorn_optimizes_the_butterfly_with_the_shipped_default_model(server: str) -> None:
    import numpy as np

    from optimizer.geometry.examples import butterfly_curve

    curve = butterfly_curve()
    toolpath = {"units": "mm", "segments": [{
        "degree": int(curve.degree), "control_points": curve.control_points[:, :2].tolist(),
        "weights": curve.weights.tolist(), "knots": curve.knots.tolist()}]}
    card = httpx.get(f"{server}/v1/models/default")
    assert card.status_code == 200, "the shipped default model (models/registry/default) is missing"
    response = httpx.post(f"{server}/v1/optimize", timeout=300, json={
        "toolpath": toolpath, "tolerance_mm": 0.05, "time_limit_s": 10.0})
    assert response.status_code == 200, response.text
    result = response.json()
    assert result["status"] in ("ok", "time_limit")
    segment = result["segments"][0]
    profile = segment["profile"]
    s_mm = np.asarray(profile["s_mm"])
    assert abs(s_mm[-1] - curve.length) < 1e-6 and np.all(np.diff(s_mm) >= -1e-12)
    assert result["totals"]["cycle_time_s"] >= result["totals"]["kinematic_cycle_time_s"] - 1e-9
    if result["status"] == "ok":
        assert segment["predicted"]["max_contour_error_mm"] <= 0.05
    totals = result["totals"]
    print(f"butterfly over uvicorn: status {result['status']}, cycle {totals['cycle_time_s']:.3f} s"
          f" (toppra {totals['kinematic_cycle_time_s']:.3f} s), solve {totals['solve_time_s']:.1f}"
          f" s, predicted max contour error {totals['max_contour_error_mm']:.4f} mm")


def test_a_warm_service_stops_cleanly_on_sigterm(processes, port: int, tmp_path: Path) -> None:
    """``contourfeed serve`` as deployed: the solvers warm up (``/health``), a request is
    answered, and SIGTERM (``docker stop``, systemd) ends the process gracefully, without
    multiprocessing's leaked-semaphore warning (the solver pool is joined, not abandoned)."""
    import signal
    import time

    env = {"CONTOURFEED_DATA_DIR": str(tmp_path / "data"), "CONTOURFEED_WARM_UP": "true"}
    proc = processes.serve(env, port)
    base = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 120
    while httpx.get(f"{base}/health").json()["solver_warm"] is not True:
        assert time.monotonic() < deadline, "the solvers did not warm up"
        time.sleep(0.2)
    body = {"toolpath": {"degree": 1, "control_points": [[0, 0], [60, 60]]}, "tolerance_mm": 0.05}
    assert httpx.post(f"{base}/v1/optimize", json=body, timeout=60).status_code == 200
    proc.send_signal(signal.SIGTERM)
    # uvicorn shuts down gracefully, then re-raises the signal: the exit status says SIGTERM
    assert proc.wait(60) in (0, -signal.SIGTERM)
    time.sleep(5.0)  # abandoned workers and the resource tracker outlive the server by seconds
    log = next((tmp_path / "logs").glob("serve-*.log")).read_text()
    assert "leaked semaphore" not in log, log[-2000:]
