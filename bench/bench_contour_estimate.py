"""Accuracy of the second-order contour-error estimate against the exact projection.

For the butterfly (optimizer.geometry.examples.butterfly_curve, in the work area) and
every shared LinuxCNC path (each program scaled uniformly so that its
bounding box is 1000 mm wide, centred in the 0..1200 mm work area: the
files are 6..130 mm across, too small for following errors of mm size):

- "lag": following errors 0..3 mm along the path tangent (a servo lag) plus
  up to +-0.3 mm across it, at 2000 random points per program;
- "disk": following errors uniform in a 3 mm disk (any direction);

the estimate ``optimizer.planning.contour.estimate_along`` is compared with the exact
signed distance ``Nurbs.project`` (seeded at the reference point). Printed:
median and 95th percentile of |estimate - exact| in um, and of the relative
error |estimate - exact| / max(|exact|, 1 um), and the share of samples
within 1 % (or 1 um).

- "twin": the twin's following errors along the jerk-limited profile at full
  limits (every sample; errors up to about 2.5 mm, mostly lag).

Run: .venv/bin/python bench/bench_contour_estimate.py
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from models.constants import WORK_AREA_MM  # noqa: E402
from optimizer.geometry.examples import butterfly_curve  # noqa: E402
from optimizer.geometry.nurbs import Nurbs  # noqa: E402
from optimizer.planning.contour import estimate_along  # noqa: E402
from optimizer.toolpath.formats import load_toolpath  # noqa: E402

LINUXCNC = Path(__file__).resolve().parents[1] / "tests" / "data" / "linuxcnc"


def scale_program_curves(program, extent_mm: float = 1000.0) -> list[Nurbs]:
    """All cutting segments scaled by one factor into a centred ``extent_mm`` box."""
    pts = np.vstack([s.curve(np.linspace(*s.curve.domain, 2000)) for s in program.segments])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    k = extent_mm / float((hi - lo).max())
    centre = np.full(2, 0.5 * sum(WORK_AREA_MM))
    return [
        Nurbs((s.curve.control_points[:, :2] - 0.5 * (lo + hi)) * k + centre, s.curve.degree,
              s.curve.weights, s.curve.knots)
        for s in program.segments
    ]


def errors_for(curves: list[Nurbs], kind: str, n: int, rng: np.random.Generator):
    lengths = np.array([c.length for c in curves])
    counts = np.maximum(1, np.round(n * lengths / lengths.sum()).astype(int))
    est_all, exact_all = [], []
    for c, m in zip(curves, counts, strict=True):
        s = rng.uniform(0.01, 0.99, m) * c.length
        u = c.arc_length.u_of_s(s)
        t, nrm = c.tangent(u), c.normal(u)
        if kind == "lag":
            e = t * rng.uniform(0, 3, (m, 1)) + nrm * rng.uniform(-0.3, 0.3, (m, 1))
        else:
            r = 3 * np.sqrt(rng.uniform(0, 1, m))
            a = rng.uniform(0, 2 * np.pi, m)
            e = np.column_stack([r * np.cos(a), r * np.sin(a)])
        p = c(u) - e
        est_all.append(estimate_along(c, u, e))
        exact_all.append(np.asarray(c.project(p, u_ref=u).distance))
    return np.concatenate(est_all), np.concatenate(exact_all)


def main() -> None:
    rng = np.random.default_rng(2026)
    cases: list[tuple[str, list[Nurbs]]] = [("butterfly (examples, 1000 mm)", [butterfly_curve()])]
    for f in sorted(LINUXCNC.glob("*.ngc")):
        cases.append((f.name + " (scaled)", scale_program_curves(load_toolpath(f))))
    print(f"{'path':42s} {'errors':5s} {'med um':>8s} {'p95 um':>8s} {'max um':>9s} "
          f"{'med rel':>8s} {'p95 rel':>8s} {'<=1%':>6s}")
    t0 = time.perf_counter()
    tot = {"lag": ([], []), "disk": ([], [])}
    for name, curves in cases:
        for kind in ("lag", "disk"):
            est, exact = errors_for(curves, kind, 2000, rng)
            tot[kind][0].append(est)
            tot[kind][1].append(exact)
            _row(name, kind, est, exact)
    for kind in ("lag", "disk"):
        _row("ALL", kind, np.concatenate(tot[kind][0]), np.concatenate(tot[kind][1]))
    print(f"({time.perf_counter() - t0:.1f} s)")
    print("\ntwin: following errors of the jerk-limited profile at full limits "
          "(every 250 us sample)")
    est_t, ex_t = [], []
    for name, curves in cases:
        est, exact = twin_errors(curves)
        est_t.append(est)
        ex_t.append(exact)
        _row(name, "twin", est, exact)
    _row("ALL", "twin", np.concatenate(est_t), np.concatenate(ex_t))


def twin_errors(curves: list[Nurbs]) -> tuple[np.ndarray, np.ndarray]:
    """Estimate from the twin's following errors vs the exact contour error."""
    from optimizer.planning.limits import MachineLimits
    from optimizer.planning.pipeline import JerkLimitFailed, jerk_limited_profile
    from optimizer.verify import verify_on_twin

    est_all, exact_all = [], []
    for c in curves:
        try:
            prof = jerk_limited_profile(c, MachineLimits()).profile
        except JerkLimitFailed as err:  # a sub-grid hook: its last try still moves the twin
            prof = err.profile
        chk = verify_on_twin(c, prof)
        est_all.append(estimate_along(c, chk.setpoints.u, chk.following_error_mm))
        exact_all.append(chk.contour_error_mm)
    return np.concatenate(est_all), np.concatenate(exact_all)


def _row(name: str, kind: str, est: np.ndarray, exact: np.ndarray) -> None:
    d = np.abs(est - exact)
    rel = d / np.maximum(np.abs(exact), 1e-3)
    ok = np.mean((rel <= 0.01) | (d <= 1e-3))
    print(f"{name:42s} {kind:5s} {1e3 * np.median(d):8.3f} {1e3 * np.percentile(d, 95):8.3f} "
          f"{1e3 * d.max():9.1f} {np.median(rel):8.2e} {np.percentile(rel, 95):8.2e} "
          f"{100 * ok:5.1f}%")


if __name__ == "__main__":
    main()
