"""Programs as CAM systems post them: G1 chords, lines and tangent arcs (LinuxCNC G-code).

    .venv/bin/python bench/chain_programs.py --out DIR

writes, into DIR:

- ``ellipse_chords.ngc``: the ellipse 120 x 80 mm as G1 chords within 0.005 mm of it
  (219 chords), ``ellipse_fine.ngc``: as chords of at most 0.1 mm (3174 chords);
- ``ellipse_10k.ngc``: the same ellipse as 10,010 chords of at most 0.0317 mm;
- ``many_cuts.ngc``: 2000 separate 2 mm G1 cuts, a retract and a plunge between each two;
- ``star_chords.ngc``: a 5-lobed star ``r = 40 + 12 cos 5 theta`` mm within 0.005 mm
  (371 chords);
- ``slot.ngc``: a slot 60 x 20 mm (two lines, two G3 half circles, tangent joins);
- ``rounded_rectangle.ngc``: 80 x 50 mm with 8 mm corner radii (four lines, four G3
  quarter circles, tangent joins);
- ``<program>_chords.ngc`` for each ``--repost`` LinuxCNC program of tests/data/linuxcnc:
  its cutting segments re-posted as G1 chords within 0.005 mm, its rapids and plunges kept.

Every program is a closed contour cut at Z-1 after a plunge, F3000 (the feed the
optimizer replaces), with a retract at the end. The exact curves the chords come
from are :func:`ellipse_nurbs`, :func:`star_nurbs` (the bench's "one exact NURBS").
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np

from optimizer.geometry.examples import arc_nurbs
from optimizer.geometry.nurbs import Nurbs
from optimizer.toolpath.formats import load_toolpath
from optimizer.toolpath.program import Program

LINUXCNC = Path(__file__).resolve().parents[1] / "tests" / "data" / "linuxcnc"
CHORD_TOLERANCE_MM = 0.005


def ellipse_nurbs(a_mm: float = 60.0, b_mm: float = 40.0) -> Nurbs:
    """The ellipse ``(a cos t, b sin t)`` as an exact rational quadratic NURBS (9 points),
    starting at ``(a, 0)``, counter-clockwise."""
    circle = arc_nurbs([1.0, 0.0], [1.0, 0.0], [0.0, 0.0], clockwise=False)
    cp = np.asarray(circle.control_points) * [a_mm, b_mm]
    return Nurbs(cp, circle.degree, circle.weights, circle.knots)


def star_point(theta: np.ndarray) -> np.ndarray:
    r = 40.0 + 12.0 * np.cos(5.0 * theta)
    return np.column_stack([r * np.cos(theta), r * np.sin(theta)])


def star_nurbs(n_points: int = 2000) -> Nurbs:
    """The star as a cubic NURBS interpolating ``n_points`` + 1 points of it (one per
    0.18 deg; within about 1e-7 mm of it), starting at theta = 0."""
    from scipy.interpolate import make_interp_spline

    th = np.linspace(0.0, 2 * math.pi, n_points + 1)
    p = star_point(th)
    d = np.r_[0.0, np.cumsum(np.hypot(*np.diff(p, axis=0).T))]
    spl = make_interp_spline(d, p, k=3)
    return Nurbs(spl.c, 3, np.ones(len(spl.c)), spl.t)


def chord_vertices(point: Callable[[np.ndarray], np.ndarray], t0: float, t1: float,
                   tol_mm: float, *, n_dense: int = 400_000) -> np.ndarray:
    """Vertices (M, 2) on the curve ``point(t)``, ``t`` in [t0, t1], greedily as far apart as
    the chord deviation ``tol_mm`` allows (checked at ``n_dense`` samples)."""
    t = np.linspace(t0, t1, n_dense)
    p = point(t)
    keep = [0]
    i = 0
    n = len(p)
    while i < n - 1:
        lo, hi = i + 1, n - 1
        while lo < hi:  # largest j whose chord stays within tol of p[i..j]
            mid = (lo + hi + 1) // 2
            a, b = p[i], p[mid]
            ab = b - a
            lab = math.hypot(*ab)
            q = p[i + 1:mid]
            dev = (np.abs(ab[0] * (q[:, 1] - a[1]) - ab[1] * (q[:, 0] - a[0])) / lab
                   if q.size and lab > 0 else np.zeros(1))
            if dev.max() <= tol_mm:
                lo = mid
            else:
                hi = mid - 1
        keep.append(lo)
        i = lo
    return p[keep]


def _header(name: str) -> list[str]:
    return [f"({name})", "G21 G90 G17 G94", "G0 Z5"]


def chords_gcode(name: str, vertices: np.ndarray, *, feed_mm_min: float = 3000.0) -> str:
    v = vertices
    lines = _header(name) + [f"G0 X{v[0, 0]:.5f} Y{v[0, 1]:.5f}", "G1 Z-1 F300",
                             f"F{feed_mm_min:g}"]
    lines += [f"G1 X{x:.5f} Y{y:.5f}" for x, y in v[1:]]
    lines += ["G0 Z5", "M2"]
    return "\n".join(lines) + "\n"


def ellipse_gcode(*, max_chord_mm: float | None = None) -> str:
    """The ellipse as chords: within ``CHORD_TOLERANCE_MM``, or of at most ``max_chord_mm``."""
    if max_chord_mm is None:
        v = chord_vertices(lambda t: np.column_stack([60 * np.cos(t), 40 * np.sin(t)]),
                           0.0, 2 * math.pi, CHORD_TOLERANCE_MM)
        return chords_gcode(f"ellipse 120 x 80 as {len(v) - 1} G1 chords within "
                            f"{CHORD_TOLERANCE_MM} mm", v)
    curve = ellipse_nurbs()
    n = int(math.ceil(curve.length / max_chord_mm))
    v = np.asarray(curve(curve.arc_length.u_of_s(np.linspace(0.0, curve.length, n + 1))))
    return chords_gcode(f"ellipse 120 x 80 as {n} G1 chords of at most {max_chord_mm} mm", v)


def star_gcode() -> str:
    v = chord_vertices(star_point, 0.0, 2 * math.pi, CHORD_TOLERANCE_MM)
    return chords_gcode(f"5-lobed star as {len(v) - 1} G1 chords within "
                        f"{CHORD_TOLERANCE_MM} mm", v)


def many_cuts_gcode(n: int = 2000, length_mm: float = 2.0, pitch_mm: float = 4.0) -> str:
    """``n`` separate short ``G1`` cuts (``length_mm`` along X, rows of 50 every
    ``pitch_mm``), each after a rapid, a plunge to Z-1 and before a retract to Z1: a
    program of many rest-to-rest segments (engraving, drilling-like dashes)."""
    lines = [f"(many_cuts: {n} separate G1 cuts of {length_mm:g} mm with retracts)",
             "G21 G90 G17 G94", "G0 Z5"]
    for k in range(n):
        x, y = (k % 50) * pitch_mm, (k // 50) * pitch_mm
        lines += [f"G0 X{x:.3f} Y{y:.3f}", "G1 Z-1 F300", f"G1 X{x + length_mm:.3f} F3000",
                  "G0 Z1"]
    lines += ["G0 Z5", "M2"]
    return "\n".join(lines) + "\n"


def slot_gcode(length_mm: float = 60.0, width_mm: float = 20.0) -> str:
    """A slot: bottom line, G3 half circle, top line, G3 half circle (tangent joins)."""
    r = width_mm / 2
    a = (length_mm - width_mm) / 2
    lines = _header(f"slot {length_mm:g} x {width_mm:g}") + [
        f"G0 X{-a:.4f} Y{-r:.4f}", "G1 Z-1 F300", "F3000",
        f"G1 X{a:.4f} Y{-r:.4f}",
        f"G3 X{a:.4f} Y{r:.4f} I0 J{r:.4f}",
        f"G1 X{-a:.4f} Y{r:.4f}",
        f"G3 X{-a:.4f} Y{-r:.4f} I0 J{-r:.4f}",
        "G0 Z5", "M2"]
    return "\n".join(lines) + "\n"


def rounded_rectangle_gcode(w_mm: float = 80.0, h_mm: float = 50.0, r_mm: float = 8.0) -> str:
    """Four lines and four G3 quarter circles, counter-clockwise, tangent joins."""
    x, y, r = w_mm / 2, h_mm / 2, r_mm
    lines = _header(f"rounded rectangle {w_mm:g} x {h_mm:g} R{r_mm:g}") + [
        f"G0 X{-x + r:.4f} Y{-y:.4f}", "G1 Z-1 F300", "F3000",
        f"G1 X{x - r:.4f} Y{-y:.4f}",
        f"G3 X{x:.4f} Y{-y + r:.4f} I0 J{r:.4f}",
        f"G1 X{x:.4f} Y{y - r:.4f}",
        f"G3 X{x - r:.4f} Y{y:.4f} I{-r:.4f} J0",
        f"G1 X{-x + r:.4f} Y{y:.4f}",
        f"G3 X{-x:.4f} Y{y - r:.4f} I0 J{-r:.4f}",
        f"G1 X{-x:.4f} Y{-y + r:.4f}",
        f"G3 X{-x + r:.4f} Y{-y:.4f} I{r:.4f} J0",
        "G0 Z5", "M2"]
    return "\n".join(lines) + "\n"


def repost_as_chords(program: Program, tol_mm: float = CHORD_TOLERANCE_MM) -> str:
    """``program`` with every cutting segment re-posted as G1 chords within ``tol_mm``;
    its rapids and plunges written in their places."""
    out = [f"({program.source}: cutting segments as G1 chords within {tol_mm} mm)",
           "G21 G90 G17 G94"]

    def move(r: object) -> str:
        end = r.end  # type: ignore[attr-defined]
        code = "G0" if r.kind == "rapid" else "G1"  # type: ignore[attr-defined]
        feed = "" if r.kind == "rapid" else f" F{r.feed_mm_min:g}"  # type: ignore[attr-defined]
        return f"{code} X{end[0]:.5f} Y{end[1]:.5f} Z{end[2]:.5f}{feed}"

    for i, seg in enumerate(program.segments):
        out += [move(r) for r in program.rapids_before(i)]
        c = seg.curve
        v = chord_vertices(lambda t, c=c: np.asarray(c(t))[:, :2], *c.domain, tol_mm)
        out.append(f"F{seg.feed_mm_min or 3000:g}")
        out += [f"G1 X{x:.5f} Y{y:.5f}" for x, y in v[1:]]
    out += [move(r) for r in program.rapids_before(program.n_segments)]
    out.append("M2")
    return "\n".join(out) + "\n"


def write_all(out_dir: Path, repost: list[str]) -> list[Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    texts = {
        "ellipse_chords": ellipse_gcode(),
        "ellipse_fine": ellipse_gcode(max_chord_mm=0.1),
        "ellipse_10k": ellipse_gcode(max_chord_mm=0.0317),
        "many_cuts": many_cuts_gcode(),
        "star_chords": star_gcode(),
        "slot": slot_gcode(),
        "rounded_rectangle": rounded_rectangle_gcode(),
    }
    for name in repost:
        texts[f"{name}_chords"] = repost_as_chords(load_toolpath(LINUXCNC / f"{name}.ngc"))
    paths = []
    for name, text in texts.items():
        path = out_dir / f"{name}.ngc"
        path.write_text(text)
        paths.append(path)
    return paths


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--repost", nargs="*", default=["g6_curva_delfino_v1"])
    args = ap.parse_args()
    for path in write_all(args.out, args.repost):
        prog = load_toolpath(path)
        print(f"{path}: {prog.n_segments} cutting segments")


if __name__ == "__main__":
    main()
