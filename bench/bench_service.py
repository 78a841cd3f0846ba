"""Bounded load test of the REST service on loopback: p50/p95 latency of predict and optimize.

Starts ``contourfeed serve`` on a free 127.0.0.1 port with a temporary data
dir, sends a fixed number of requests with a handful in flight, prints the
latency percentiles and the error count (any non-2xx answer), then stops the
server. Nothing leaves the machine.

    .venv/bin/python bench/bench_service.py                  # the shipped default model
    .venv/bin/python bench/bench_service.py --arx            # a linear ARX stand-in model
    .venv/bin/python bench/bench_service.py --predict 300 --optimize 40 --concurrency 4

Requests: ``/v1/predict`` of a feed-table profile on a cubic NURBS (about
1 s of motion, ~4000 samples); ``/v1/optimize`` of short seeded random lines
(30..90 mm) at 0.05 mm tolerance with a 10 s solver limit. The requests start once
``/health`` says the solver processes are warm (``solver_warm``: each has loaded the
default model and optimized once at start, as a deployed service does).
"""

from __future__ import annotations

import argparse
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CUBIC = {"units": "mm", "segments": [{"degree": 3, "control_points": [
    [100.0, 100.0], [300.0, 500.0], [700.0, 500.0], [900.0, 100.0]]}]}


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def fit_arx(out_dir: Path) -> None:
    """A linear ARX model per axis on a 120k-sample twin identification run."""
    from models.fit import fit_arx_model
    from optimizer.excitation import identification_run
    from optimizer.verify import run_identification

    trace = run_identification(identification_run(120_000, seed=5))
    fit_arx_model(trace, name="arx-bench").save(out_dir)


def percentile_ms(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values) * 1e3, q)) if values else float("nan")


def run(client: httpx.Client, jobs: list[tuple[str, dict]], concurrency: int) -> dict:
    latencies: dict[str, list[float]] = {}
    errors: dict[str, list[int]] = {}

    def one(job: tuple[str, dict]) -> tuple[str, float, int]:
        path, body = job
        t0 = time.perf_counter()
        try:
            status = client.post(path, json=body).status_code
        except httpx.HTTPError:
            status = -1
        return path, time.perf_counter() - t0, status

    t0 = time.perf_counter()
    with ThreadPoolExecutor(concurrency) as pool:
        for path, seconds, status in pool.map(one, jobs):
            latencies.setdefault(path, []).append(seconds)
            if not 200 <= status < 300:
                errors.setdefault(path, []).append(status)
    return {"latencies": latencies, "errors": errors, "wall_s": time.perf_counter() - t0}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--predict", type=int, default=300, help="predict requests")
    ap.add_argument("--optimize", type=int, default=40, help="optimize requests")
    ap.add_argument("--concurrency", type=int, default=4, help="requests in flight")
    ap.add_argument("--model", default="default", help="model id (default: the shipped one)")
    ap.add_argument("--arx", action="store_true", help="fit and use a linear ARX stand-in")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    from service import engine

    data = Path(tempfile.mkdtemp(prefix="contourfeed-bench-"))
    model = args.model
    if args.arx:
        model = "arx-bench"
        fit_arx(data / "models" / model)
    port = free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("CONTOURFEED_")}
    env.update(CONTOURFEED_DATA_DIR=str(data), CONTOURFEED_MAX_SYNC_REQUESTS=str(args.concurrency),
               CONTOURFEED_SYNC_TIME_LIMIT_S="10")
    server = subprocess.Popen([str(Path(sys.executable).parent / "contourfeed"), "serve",
                               "--port", str(port), "--log-level", "warning"], env=env, cwd=ROOT)
    base = f"http://127.0.0.1:{port}"
    try:
        t_start = time.monotonic()
        deadline = t_start + 120
        up_s = None
        while True:  # up, then every solver process warm (the service's start-up warm-up)
            try:
                health = httpx.get(f"{base}/health", timeout=2)
                if health.status_code == 200:
                    up_s = up_s or time.monotonic() - t_start
                    if health.json().get("solver_warm") is not False:
                        break
            except httpx.HTTPError:
                pass
            if time.monotonic() > deadline or server.poll() is not None:
                sys.exit("the server did not start")
            time.sleep(0.2)
        print(f"server up after {up_s:.1f} s, its {args.concurrency} solver processes warm "
              f"after {time.monotonic() - t_start:.1f} s")
        if httpx.get(f"{base}/v1/models/{model}").status_code != 200:
            sys.exit(f"model {model!r} is not available (use --arx for a stand-in)")

        length_mm = engine.program_length_mm(CUBIC)
        predict_body = {"toolpath": CUBIC, "model": model, "profiles": [{"feed_table": {
            "s_mm": [0.0, 0.3 * length_mm, 0.7 * length_mm, length_mm],
            "feed_mm_s": [0.0, 1200.0, 1200.0, 0.0]}}]}
        rng = np.random.default_rng(args.seed)
        optimize_bodies = []
        for _ in range(args.optimize):
            start = rng.uniform(100.0, 1000.0, 2)
            angle = rng.uniform(0.0, 2 * np.pi)
            end = start + rng.uniform(30.0, 90.0) * np.array([np.cos(angle), np.sin(angle)])
            optimize_bodies.append({
                "toolpath": {"units": "mm", "segments": [
                    {"degree": 1, "control_points": [start.tolist(), end.tolist()]}]},
                "tolerance_mm": 0.05, "model": model, "time_limit_s": 10.0})
        with httpx.Client(timeout=300) as client:
            # warm-up (JIT compilation, model load) is not measured
            client.post(f"{base}/v1/predict", json=predict_body)
            client.post(f"{base}/v1/optimize", json=optimize_bodies[0])
            work = [("/v1/predict", predict_body)] * args.predict
            work += [("/v1/optimize", body) for body in optimize_bodies]
            order = rng.permutation(len(work))
            stats = run(client, [(base + work[k][0], work[k][1]) for k in order],
                        args.concurrency)
        print(f"load test: {args.predict} predict + {args.optimize} optimize requests, "
              f"{args.concurrency} in flight, loopback, model {model!r}, "
              f"wall {stats['wall_s']:.1f} s")
        print(f"{'route':<14} {'n':>5} {'p50 ms':>9} {'p95 ms':>9} {'max ms':>9} {'errors':>7}")
        for path in ("/v1/predict", "/v1/optimize"):
            values = stats["latencies"].get(base + path, [])
            errs = stats["errors"].get(base + path, [])
            print(f"{path:<14} {len(values):>5} {percentile_ms(values, 50):>9.1f} "
                  f"{percentile_ms(values, 95):>9.1f} {max(values, default=0) * 1e3:>9.1f} "
                  f"{len(errs):>7}" + (f"  statuses {sorted(set(errs))}" if errs else ""))
    finally:
        server.terminate()
        server.wait(30)
        shutil.rmtree(data, ignore_errors=True)


if __name__ == "__main__":
    main()
