"""Geometry benchmark: evaluation, arc-length tables, projections. Prints the figures.

Run from the repository root::

    .venv/bin/python bench/bench_geometry.py

Each figure is the best of ``--repeat`` runs after a warm-up call (numba
compilation and the lazily built per-curve data are excluded and timed
separately). Wall time and the process CPU time of the best run are printed,
together with the load average, because the machine is shared.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
from scipy.interpolate import BSpline

from optimizer.geometry.examples import butterfly_curve, random_nurbs
from optimizer.geometry.nurbs import Nurbs


def best_of(fn, repeat: int) -> tuple[float, float]:
    """(wall s, cpu s) of the fastest of ``repeat`` calls."""
    best = (np.inf, np.inf)
    for _ in range(repeat):
        w0, c0 = time.perf_counter(), time.process_time()
        fn()
        w, c = time.perf_counter() - w0, time.process_time() - c0
        if w < best[0]:
            best = (w, c)
    return best


def line(label: str, wall: float, cpu: float, unit: str = "s", scale: float = 1.0) -> None:
    print(f"  {label:<58s} {wall * scale:9.3f} {unit} wall  {cpu * scale:9.3f} {unit} cpu")


def scipy_homogeneous(curve: Nurbs, u: np.ndarray) -> np.ndarray:
    """C, C', C'' via scipy's BSpline over (wP, w) and the quotient rule (comparison)."""
    spl = BSpline(curve.knots, curve.homogeneous_coefficients, curve.degree)
    h0, h1, h2 = spl(u), spl(u, nu=1), spl(u, nu=2)
    w0, w1, w2 = h0[:, -1:], h1[:, -1:], h2[:, -1:]
    c0 = h0[:, :-1] / w0
    c1 = (h1[:, :-1] - w1 * c0) / w0
    c2 = (h2[:, :-1] - 2 * w1 * c1 - w2 * c0) / w0
    return np.stack([c0, c1, c2])


def bench_evaluation(repeat: int) -> None:
    print("evaluation: 1,000,000 parameters, C, C', C'' in one call (curve.derivatives(u, 2))")
    rng = np.random.default_rng(0)
    u = rng.uniform(0.0, 1.0, 1_000_000)
    curves = {
        "random rational cubic, 50 control points": random_nurbs(50, seed=1,
                                                                  weight_range=(0.3, 3.0)),
        "random rational quintic, 50 control points": random_nurbs(50, seed=2, degree=5,
                                                                    weight_range=(0.3, 3.0)),
        "butterfly (cubic, 604 control points)": butterfly_curve(),
    }
    for name, curve in curves.items():
        curve.derivatives(u[:10], 2)  # compile + per-span polynomials
        wall, cpu = best_of(lambda c=curve: c.derivatives(u, 2), repeat)
        line(name, wall, cpu)
    curve = curves["random rational cubic, 50 control points"]
    ref = scipy_homogeneous(curve, u[:1000])
    err = np.max(np.abs(curve.derivatives(u[:1000], 2) - ref) / (1 + np.abs(ref)))
    wall, cpu = best_of(lambda: scipy_homogeneous(curve, u), max(1, repeat // 2))
    line("(comparison) scipy BSpline x3 + quotient, rational cubic", wall, cpu)
    print(f"  max |difference| / (1 + |value|) to the scipy route, per component: {err:.1e}")
    wall, cpu = best_of(lambda: curve.geometry(u), max(1, repeat // 2))
    line("geometry(u): frame, curvature, d kappa/du (order 3)", wall, cpu)


def fifty_segment_path() -> list[Nurbs]:
    """50 random rational cubic segments of 12 control points each (fresh objects)."""
    return [random_nurbs(12, seed=100 + i, area_mm=(0.0, 300.0), weight_range=(0.5, 2.0))
            for i in range(50)]


def bench_arclength(repeat: int) -> None:
    print("arc-length tables: 50-segment path (50 rational cubics, 12 control points each)")
    _ = fifty_segment_path()[0].arc_length  # compile
    best_wall, best_cpu, pieces, length = np.inf, np.inf, 0, 0.0
    for _ in range(repeat):
        path = fifty_segment_path()
        w0, c0 = time.perf_counter(), time.process_time()
        tables = [seg.arc_length for seg in path]
        w, c = time.perf_counter() - w0, time.process_time() - c0
        if w < best_wall:
            best_wall, best_cpu = w, c
            pieces = sum(t.n_pieces for t in tables)
            length = sum(t.length_mm for t in tables)
    line("build all 50 tables", best_wall, best_cpu, "ms", 1e3)
    print(f"  {pieces} Legendre pieces, total length {length:.3f} mm")
    table = butterfly_curve().arc_length
    s = np.random.default_rng(1).uniform(0, table.length_mm, 1_000_000)
    table.u_of_s(s[:10])
    wall, cpu = best_of(lambda: table.u_of_s(s), repeat)
    line("u_of_s, 1,000,000 values (butterfly)", wall, cpu)
    uu = table.u_of_s(s)
    wall, cpu = best_of(lambda: table.s_of_u(uu), repeat)
    line("s_of_u, 1,000,000 values (butterfly)", wall, cpu)
    err = np.max(np.abs(table.s_of_u(uu) - s)) / table.length_mm
    print(f"  round trip max |s(u(s)) - s| / L = {err:.1e}")


def bench_projection(repeat: int) -> None:
    print("projection: 100,000 points, normal offsets N(0, 0.5 mm) (+ 1 % at N(0, 20 mm))")
    rng = np.random.default_rng(2)
    for name, curve in {
        "butterfly": butterfly_curve(),
        "random rational cubic, 50 control points": random_nurbs(50, seed=1,
                                                                  weight_range=(0.3, 3.0)),
    }.items():
        w0 = time.perf_counter()
        projector = curve.projector
        build = time.perf_counter() - w0
        u = rng.uniform(*curve.domain, 100_000)
        offset = rng.normal(0, 0.5, 100_000)
        far = rng.random(100_000) < 0.01
        offset[far] = rng.normal(0, 20.0, np.count_nonzero(far))
        pts = curve(u) + curve.normal(u) * offset[:, None]
        curve.project(pts[:10], u_ref=u[:10])
        curve.project(pts[:10])
        print(f"  {name}: {projector.n_pieces} pieces, index built in {build * 1e3:.1f} ms")
        wall, cpu = best_of(lambda c=curve, p=pts, uu=u: c.project(p, u_ref=uu), repeat)
        line("with u_ref (local Newton + certificate)", wall, cpu)
        wall, cpu = best_of(lambda c=curve, p=pts: c.project(p), repeat)
        line("without u_ref (global search)", wall, cpu)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    print(f"load average at start: {os.getloadavg()[0]:.2f} (cpus: {os.cpu_count()})")
    bench_evaluation(args.repeat)
    bench_arclength(args.repeat)
    bench_projection(args.repeat)
    print(f"load average at end: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
