"""Fixtures of the service tests: settings in a temp dir, SQLite and PostgreSQL stores.

PostgreSQL: ``python3 dev.py test`` starts a throwaway server and exports
``CONTOURFEED_TEST_POSTGRES_URL``; run directly with pytest, the first test that
needs it starts one the same way (``dev.start_postgres``). Each test gets a
fresh database on that server.
"""

from __future__ import annotations

import importlib.util
import os
import socket
import subprocess
import sys
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from service.settings import Settings

ROOT = Path(__file__).resolve().parents[2]
VENV_BIN = Path(sys.executable).parent
TOOLPATHS = Path(__file__).resolve().parents[1] / "data" / "linuxcnc"


def _load_dev() -> object:
    spec = importlib.util.spec_from_file_location("contourfeed_dev", ROOT / "dev.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="session")
def postgres_server() -> Iterator[str]:
    """URL of a PostgreSQL server (the runner's, or one started for this session)."""
    url = os.environ.get("CONTOURFEED_TEST_POSTGRES_URL")
    if url:
        yield url
        return
    dev = _load_dev()
    pg_bin = dev.find_pg_bin()  # type: ignore[attr-defined]
    if pg_bin is None:
        pytest.fail("PostgreSQL binaries not found (python3 dev.py test installs them)")
    url, stop = dev.start_postgres(pg_bin)  # type: ignore[attr-defined]
    try:
        yield url
    finally:
        stop()


def _fresh_pg_database(server_url: str) -> str:
    import psycopg

    name = f"cf_{uuid.uuid4().hex[:12]}"
    plain = server_url.replace("postgresql+psycopg://", "postgresql://")
    with psycopg.connect(plain, autocommit=True) as conn:
        conn.execute(f'CREATE DATABASE "{name}"')
    return server_url.rsplit("/", 1)[0] + f"/{name}"


@pytest.fixture(params=["sqlite", "postgres"])
def db_url(request: pytest.FixtureRequest, tmp_path: Path) -> str:
    """A fresh, empty job database: SQLite file (WAL) and PostgreSQL."""
    if request.param == "sqlite":
        return f"sqlite:///{tmp_path / 'jobs.sqlite3'}"
    return _fresh_pg_database(request.getfixturevalue("postgres_server"))


@pytest.fixture
def settings(tmp_path: Path) -> Settings:
    """Settings with everything under a temp dir and a fast worker."""
    return Settings(
        data_dir=tmp_path / "data",
        lease_s=2.0,
        heartbeat_s=0.2,
        poll_s=0.05,
        workers=2,
        executor="threads",
        sync_solver="threads",
        warm_up=False,  # tests/service/test_solver_routes.py tests it
        sync_queue_s=0.2,  # a busy slot answers 503 quickly in tests
    )


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def wait_http(
    url: str, timeout_s: float = 60.0, proc: subprocess.Popen[bytes] | None = None
) -> None:
    """Wait until ``url`` answers 200 (or fail, showing the process output)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"process exited with {proc.returncode}")
        try:
            if httpx.get(url, timeout=2.0).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    raise AssertionError(f"{url} did not answer within {timeout_s} s")


def service_env(settings_env: dict[str, str]) -> dict[str, str]:
    """Environment of a service/worker subprocess: ours plus CONTOURFEED_* settings."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("CONTOURFEED_")}
    env.update(settings_env)
    env["PYTHONPATH"] = str(ROOT)
    return env


def _gcode_items(n: int) -> list[dict[str, Any]]:
    files = sorted(TOOLPATHS.glob("*.ngc"))
    assert files, f"no toolpaths in {TOOLPATHS}"
    return [
        {"toolpath": {"format": "gcode", "text": files[k % len(files)].read_text(),
                      "name": files[k % len(files)].name}}
        for k in range(n)
    ]


@pytest.fixture
def gcode_items() -> Callable[[int], list[dict[str, Any]]]:
    """``n`` path_info items cycling over the shared LinuxCNC G-code files (sorted)."""
    return _gcode_items


def results_by_index(result: dict[str, Any]) -> list[Any]:
    """Item results in order (errors as their message) for comparisons."""
    return [item.get("result") if item["status"] == "ok" else item["error"]["detail"]
            for item in result["items"]]


@pytest.fixture
def item_results() -> Callable[[dict[str, Any]], list[Any]]:
    """Item results of a stored job result, in item order."""
    return results_by_index


class Processes:
    """Starts real subprocesses for a test and stops exactly those at the end."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        self.started: list[subprocess.Popen[bytes]] = []

    def start(self, args: list[str], env: dict[str, str], name: str) -> subprocess.Popen[bytes]:
        log = open(self.log_dir / f"{name}-{len(self.started)}.log", "wb")  # noqa: SIM115
        proc = subprocess.Popen(args, env=service_env(env), stdout=log, stderr=subprocess.STDOUT,
                                cwd=ROOT)
        self.started.append(proc)
        return proc

    def worker(self, env: dict[str, str]) -> subprocess.Popen[bytes]:
        return self.start([sys.executable, "-m", "service.jobs.worker"], env, "worker")

    def serve(self, env: dict[str, str], port: int) -> subprocess.Popen[bytes]:
        # the solver warm-up (seconds of CPU per process) only where a test asks for it
        env = {"CONTOURFEED_WARM_UP": "false", **env}
        proc = self.start([str(VENV_BIN / "contourfeed"), "serve", "--port", str(port),
                           "--log-level", "warning"], env, "serve")
        wait_http(f"http://127.0.0.1:{port}/health", proc=proc)
        return proc

    def stop(self, proc: subprocess.Popen[bytes], sig: int = 15, timeout_s: float = 20) -> None:
        if proc.poll() is None:
            proc.send_signal(sig)
            try:
                proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(10)

    def logs(self) -> str:
        return "\n".join(f"--- {p.name}\n{p.read_text()[-3000:]}"
                         for p in sorted(self.log_dir.glob("*.log")))

    def close(self) -> None:
        for proc in self.started:
            self.stop(proc, timeout_s=10)


@pytest.fixture
def processes(tmp_path: Path) -> Iterator[Processes]:
    """Subprocess helper; prints the processes' logs when a test fails."""
    log_dir = tmp_path / "logs"
    log_dir.mkdir()
    procs = Processes(log_dir)
    try:
        yield procs
    finally:
        procs.close()
        sys.stdout.write(procs.logs()[-6000:] + "\n")


@pytest.fixture
def port() -> int:
    """A free loopback TCP port."""
    return free_port()


@pytest.fixture(scope="session")
def arx_model_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real (linear ARX) machine model fitted on a twin identification run, saved.

    Not the shipped default NARX: a quick stand-in with the same artifact
    format, so the optimize/predict routes run end to end in a few seconds.
    """
    from models.fit import fit_arx_model
    from optimizer.excitation import identification_run
    from optimizer.verify import run_identification

    trace = run_identification(identification_run(60_000, seed=5))
    model = fit_arx_model(trace, name="arx-test")
    out = tmp_path_factory.mktemp("models") / "arx-test"
    model.save(out)
    return out


@pytest.fixture
def model_settings(settings: Settings, arx_model_dir: Path) -> Settings:
    """Settings whose data dir holds the ARX test model (id ``arx-test``)."""
    import shutil

    shutil.copytree(arx_model_dir, settings.models_dir / "arx-test")
    return settings


def _heavy_items(n: int, control_points: int = 3000) -> list[dict[str, Any]]:
    import numpy as np

    items = []
    for seed in range(n):
        rng = np.random.default_rng(seed)
        points = np.cumsum(rng.uniform(-1.0, 1.0, (control_points, 2)), axis=0) + 600.0
        items.append({"toolpath": {"units": "mm", "segments": [
            {"degree": 3, "control_points": points.round(6).tolist()}]}})
    return items


@pytest.fixture
def heavy_items() -> Callable[[int], list[dict[str, Any]]]:
    """``n`` path_info items, seeded random cubic NURBS of 3000 control points each
    (about 0.08 s of geometry work per item: long enough to stop a job midway)."""
    return _heavy_items
