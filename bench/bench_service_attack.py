"""The attack run again, bounded, on loopback: peak RSS of the API under two bombs, and load.

Starts ``contourfeed serve`` (default settings: solver processes, slots from
the cores, the shipped default model, warm-up on) on a free 127.0.0.1 port
with a temporary data dir, then

1. **Parquet bomb**: ``POST /v1/models`` with 30M rows x 5 zero columns
   (zstd, about 0.7 MiB on disk, 1.2 GB as float64 columns);
2. **text toolpaths over the caps**: ``POST /v1/optimize`` with a G-code text
   of 3,000 ``G1`` lines (72 KB) and a JSON text of 1e5 control points;
3. **load at concurrency 8**: a fixed number of ``/v1/predict`` and
   ``/v1/optimize`` requests (bench_service.py's bodies) with 8 in flight.

For 1 and 2 it prints the answer, its size and time, and the API process's
RSS before, at its peak (sampled every 20 ms) and after; the target is a peak
under 500 MB. For 3: requests/s, p50/p95 latency and the error count by
status, per route. Nothing leaves the machine.

    .venv/bin/python bench/bench_service_attack.py
    .venv/bin/python bench/bench_service_attack.py --predict 200 --optimize 60 --concurrency 8
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx
import numpy as np
import psutil

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_service import CUBIC, free_port, percentile_ms, run  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
MB = 2**20


class PeakRss:
    """Samples one process's RSS every ``period_s`` in a thread; ``peak_mb`` since start."""

    def __init__(self, pid: int, period_s: float = 0.02) -> None:
        self.process = psutil.Process(pid)
        self.period_s = period_s
        self.peak_mb = self.now_mb()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def now_mb(self) -> float:
        return self.process.memory_info().rss / MB

    def _run(self) -> None:
        while not self._stop.is_set():
            self.peak_mb = max(self.peak_mb, self.now_mb())
            self._stop.wait(self.period_s)

    def __enter__(self) -> PeakRss:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()
        self.peak_mb = max(self.peak_mb, self.now_mb())


def write_parquet_bomb(path: Path, rows: int = 30_000_000, group_rows: int = 1_000_000) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    zeros = pa.array(np.zeros(group_rows))
    block = pa.table(dict.fromkeys(("t_s", "x_ref_mm", "y_ref_mm", "x_mm", "y_mm"), zeros))
    with pq.ParquetWriter(path, block.schema, compression="zstd") as writer:
        for _ in range(rows // group_rows):
            writer.write_table(block)


def gcode_lines(n: int) -> str:
    moves = "\n".join(f"G1 X{(k % 2) * 5 + 1:.3f} Y{k * 0.01:.3f}" for k in range(n))
    return f"G21 G17 G90\nG0 X0 Y0\nF3000\n{moves}\nM2\n"


def bomb(base: str, pid: int, name: str, send: object) -> None:
    with PeakRss(pid) as rss:
        before = rss.now_mb()
        t0 = time.perf_counter()
        response = send()  # type: ignore[operator]
        seconds = time.perf_counter() - t0
        time.sleep(0.5)
    detail = ""
    try:
        detail = str(response.json().get("detail"))[:110]
    except ValueError:
        pass
    print(f"{name:<34} {response.status_code:>4} {len(response.content):>9} {seconds:>7.2f} "
          f"{before:>8.0f} {rss.peak_mb:>8.0f} {rss.now_mb():>8.0f}  {detail}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--predict", type=int, default=200, help="predict requests")
    ap.add_argument("--optimize", type=int, default=60, help="optimize requests")
    ap.add_argument("--concurrency", type=int, default=8, help="requests in flight")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    from service import engine
    from service.settings import Settings

    defaults = Settings()
    data = Path(tempfile.mkdtemp(prefix="contourfeed-attack-"))
    port = free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("CONTOURFEED_")}
    env.update(CONTOURFEED_DATA_DIR=str(data / "var"))
    server = subprocess.Popen([str(Path(sys.executable).parent / "contourfeed"), "serve",
                               "--port", str(port), "--log-level", "warning"], env=env, cwd=ROOT)
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 180
        while True:
            try:
                health = httpx.get(f"{base}/health", timeout=2)
                if health.status_code == 200 and health.json().get("solver_warm") is not False:
                    break
            except httpx.HTTPError:
                pass
            if time.monotonic() > deadline or server.poll() is not None:
                sys.exit("the server did not start")
            time.sleep(0.2)
        print(f"server on loopback, default settings: {defaults.max_sync_requests} synchronous "
              f"slots ({len(os.sched_getaffinity(0))} cores), queue {defaults.sync_queue_s:g} s / "
              f"{defaults.sync_queue_limit} waiting, solver grace {defaults.solver_grace_s:g} s; "
              "machine shared with other work")
        bomb_path = data / "bomb.parquet"
        write_parquet_bomb(bomb_path)
        print(f"\nbombs (RSS of the API process, MB; target: peak < 500)  bomb file "
              f"{bomb_path.stat().st_size / MB:.2f} MiB")
        print(f"{'request':<34} {'code':>4} {'bytes':>9} {'s':>7} {'before':>8} {'peak':>8} "
              f"{'after':>8}  detail")
        with httpx.Client(timeout=300) as client:
            def parquet() -> httpx.Response:
                with bomb_path.open("rb") as fh:
                    return client.post(f"{base}/v1/models",
                                       files={"trace": ("bomb.parquet", fh)})

            bomb(base, server.pid, "Parquet bomb 30M rows (0.7 MiB)", parquet)
            gcode = gcode_lines(3000)
            bomb(base, server.pid, f"G-code 3000 G1 ({len(gcode) // 1000} KB)",
                 lambda: client.post(f"{base}/v1/optimize", json={
                     "toolpath": {"format": "gcode", "text": gcode}, "tolerance_mm": 0.05}))
            points = np.column_stack([np.arange(100_000) * 0.01,
                                      np.zeros(100_000)]).round(3).tolist()
            text = json.dumps({"units": "mm", "segments": [
                {"degree": 1, "control_points": points}]})
            bomb(base, server.pid, f"JSON text 1e5 points ({len(text) // 1000} KB)",
                 lambda: client.post(f"{base}/v1/optimize", json={
                     "toolpath": {"format": "json", "text": text}, "tolerance_mm": 0.05}))

            length_mm = engine.program_length_mm(CUBIC)
            predict_body = {"toolpath": CUBIC, "profiles": [{"feed_table": {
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
                    "tolerance_mm": 0.05, "time_limit_s": 10.0})
            client.post(f"{base}/v1/predict", json=predict_body)  # first calls not measured
            client.post(f"{base}/v1/optimize", json=optimize_bodies[0])
            work = [("/v1/predict", predict_body)] * args.predict
            work += [("/v1/optimize", body) for body in optimize_bodies]
            order = rng.permutation(len(work))
            with PeakRss(server.pid) as rss:
                stats = run(client, [(base + work[k][0], work[k][1]) for k in order],
                            args.concurrency)
        print(f"\nload: {args.predict} predict + {args.optimize} optimize requests, "
              f"{args.concurrency} in flight, wall {stats['wall_s']:.1f} s, API peak RSS "
              f"{rss.peak_mb:.0f} MB")
        print(f"{'route':<14} {'n':>5} {'req/s':>7} {'p50 ms':>9} {'p95 ms':>9} {'errors':>7}")
        for path in ("/v1/predict", "/v1/optimize"):
            values = stats["latencies"].get(base + path, [])
            errs = stats["errors"].get(base + path, [])
            print(f"{path:<14} {len(values):>5} {len(values) / stats['wall_s']:>7.1f} "
                  f"{percentile_ms(values, 50):>9.1f} {percentile_ms(values, 95):>9.1f} "
                  f"{len(errs):>7}" + (f"  statuses {sorted(set(errs))}" if errs else ""))
    finally:
        server.terminate()
        server.wait(30)
        shutil.rmtree(data, ignore_errors=True)


if __name__ == "__main__":
    main()
