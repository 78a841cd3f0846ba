"""The 14 LinuxCNC sample programs parse to what LinuxCNC's interpreter would cut.

Each file's expectations below were read off the file by hand (and by a
throwaway regex count outside the project), following LinuxCNC's rules:

- G5.2 (``Interp::convert_nurbs``, interp_convert.cc): the first control
  point is the current position (weight 1, or P when the G5.2 line has no
  X/Y); X/Y on the G5.2 line is the *second* control point; order 3 unless
  L > 3; knots from ``knot_vector_creator`` (nurbs_additional_functions.cc):
  ``order`` zeros, 1..n-order+1, then n-order+1 repeated ``order`` times.
- G6.2 (the ``G_6_2`` branch of ``Interp::convert_nurbs``, ``NURBS_G6_FEED``,
  ``nurbs_g6_knot_vector_creator``): the block is fed when its last P knots are
  equal; the first (lines - P) lines are the control points, weights their R,
  the knot vector is every K of the block in order, degree = P - 1.

Beyond the pinned numbers, every curve is compared with an independent
evaluation of LinuxCNC's own basis recursion (``Nmix``: Cox-de Boor with the
order-1 basis on closed intervals, ``Rden``, ``nurbs_point``) written here.
The files are in tests/data/linuxcnc (see tests/data/NOTICE).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from optimizer.toolpath.formats import load_toolpath
from optimizer.toolpath.formats.gcode import linuxcnc_g5_knots

TOOLPATHS = Path(__file__).resolve().parents[2] / "data" / "linuxcnc"

# file -> list of blocks: (source line, n control points, order, first cp, last cp,
#                          {index: weight} for weights != 1, feed mm/min)
EXPECTED: dict[str, list[tuple]] = {
    "g5_butterfly-xy.ngc": [
        (12, 5, 3, (0.0, 0.0), (0.0, -29.56), {1: 2.0}, 300.0),
        (18, 5, 3, (0.0, -29.56), (0.0, 0.0), {3: 2.0}, 300.0),
        (30, 13, 3, (-4.3, -5.0), (-2.94, -23.5), {9: 2.0, 11: 2.0}, 300.0),
        (50, 13, 3, (2.94, -23.5), (4.3, -5.0), {1: 2.0, 3: 2.0}, 300.0),
        (70, 12, 3, (2.0, -1.0), (12.03, 13.0), {3: 2.0}, 300.0),
        (89, 12, 3, (-12.03, 13.0), (-2.0, -1.0), {8: 2.0}, 300.0),
    ],
    # G5.2 X60.851 Y97.918 on the current position: the point appears twice
    "g5_curva_delfino_v1_g5.ngc": [
        (12, 34, 3, (60.851, 97.918), (60.851, 97.918), {}, 100.0),
    ],
    # G5.2 P1 L3 with no X/Y: the current position X2 Y-1 is the first point
    "g5_leto-xy.ngc": [(14, 12, 3, (2.0, -1.0), (12.03, 13.0), {3: 2.0}, 100.0)],
    "g5_nurbs-xy.ngc": [(11, 5, 3, (0.0, 0.0), (0.0, 0.0), {4: 2.0}, 100.0)],
    "g5_trident-xy.ngc": [(17, 8, 4, (10.0, 0.0), (10.0, 0.0), {}, 100.0)],
    "g6_curva_chitarra_v1.ngc": [
        (12, 27, 5, (59.171, 23.693), (59.171, 23.693),
         {0: 46.5833333333333, 1: 59.1666666666667, 2: 76.5, 3: 6.0, 6: 0.75, 8: 1.2,
          10: 0.75, 11: 0.75, 14: 0.9, 16: 0.75, 18: 0.2, 21: 10.0, 22: 100.0,
          23: 1.00247499999999, 24: 1.0000000825, 25: 33.9950502475, 26: 46.5782997650487},
         290.0),
    ],
    "g6_curva_delfino_v1.ngc": [
        (13, 33, 5, (60.851, 97.918), (60.851, 97.918),
         {0: 46.375, 1: 34.0, 30: 75.2450500825, 31: 58.7524745050124,
          32: 46.3799497524505}, 290.0),
    ],
    "g6_curva_farfalla_v1.ngc": [
        (13, 51, 5, (54.493, 52.139), (54.492, 52.139),
         {3: 1.2, 11: 2.0, 14: 5.0, 15: 3.0, 35: 3.0, 36: 5.0, 39: 2.0}, 290.0),
    ],
    "g6_curva_mazatrol_v1-xy.ngc": [(23, 10, 4, (0.0, 100.0), (100.0, 0.012), {}, 290.0)],
    "g6_curva_scrool_f_v1.ngc": [
        (14, 666, 6, (-78.2522, 65.3784), (-78.2521, 65.3785), {}, 290.0),
    ],
    "g6_curva_stella_v1.ngc": [(12, 16, 3, (63.562, 106.12), (63.562, 106.12), {}, 290.0)],
    # F#10 with #10=290
    "g6_homer_v1.ngc": [
        (15, 20, 4, (-90.2237, 34.3617), (-53.3644, 76.6317), {}, 290.0),
        (46, 17, 4, (-69.2934, 79.9005), (-68.9516, 70.6828), {}, 290.0),
        (74, 15, 4, (-83.8978, 80.4758), (-83.9079, 80.4601), {}, 290.0),
        (100, 9, 4, (-57.7742, 68.8747), (-75.0171, 63.5988), {}, 290.0),
        (120, 14, 4, (-54.9841, 47.0058), (-69.0738, 63.3719), {}, 290.0),
        (145, 13, 4, (-59.7372, 64.2199), (-56.2572, 49.1258), {}, 290.0),
        (169, 16, 4, (-51.3572, 54.7581), (-51.4099, 54.7054), {}, 290.0),
        (196, 11, 4, (-57.8398, 73.9619), (-57.8398, 73.962), {}, 290.0),
        (218, 11, 4, (-80.4525, 73.0053), (-80.4525, 73.0053), {}, 290.0),
        (240, 9, 4, (-89.3596, 60.2344), (-88.3411, 53.5353), {}, 290.0),
        (260, 12, 4, (-92.9245, 55.0617), (-92.2454, 57.6056), {}, 290.0),
        (283, 14, 4, (-62.8757, 39.2681), (-91.6361, 36.3138), {}, 290.0),
        (308, 7, 4, (-96.6264, 62.3541), (-87.3324, 64.6938), {}, 290.0),
        (326, 8, 4, (-92.0789, 95.5669), (-77.3045, 103.2378), {}, 290.0),
        (345, 9, 4, (-86.3785, 96.9616), (-69.51, 103.7027), {}, 290.0),
        (365, 7, 4, (-96.6264, 62.3541), (-87.3324, 64.6938), {}, 290.0),
    ],
    "g6_ruota_dentata_v1.ngc": [
        (12, 589, 6, (-73.6009, 95.0495), (-73.5985, 95.0492), {}, 290.0),
    ],
    "g6_unipa_v1.ngc": [
        (15, 4, 4, (3.065, 104.213), (19.55, 119.323), {}, 290.0),
        (30, 4, 4, (38.715, 107.894), (51.15, 143.427),
         {1: 2.1019057984, 2: 1.00022038115968, 3: 1.00000003305717}, 290.0),
        (45, 2, 2, (66.65, 122.061), (68.846, 145.629), {}, 290.0),
        (56, 6, 4, (69.058, 147.472), (69.058, 147.472), {}, 290.0),
        (73, 7, 4, (77.303, 119.564), (79.431, 131.556), {}, 290.0),
        (91, 4, 4, (97.559, 103.575), (124.703, 87.512), {}, 290.0),
        (106, 2, 2, (103.139, 113.276), (131.27, 103.021), {}, 290.0),
    ],
}


def integer_clamped_knots(n: int, order: int) -> np.ndarray:
    """order zeros, 1 .. n-order, then n-order+1 repeated order times."""
    m = n - order + 1
    return np.concatenate([np.zeros(order), np.arange(1, m), np.full(order, m)]).astype(float)


def linuxcnc_nmix(i: int, k: int, u: float, t: np.ndarray) -> float:
    """LinuxCNC's basis recursion, order k (the order-1 basis is 1 on [t_i, t_i+1])."""
    if k == 1:
        return 1.0 if t[i] <= u <= t[i + 1] else 0.0
    a = t[i + k - 1] - t[i]
    b = t[i + k] - t[i + 1]
    if a == 0 and b != 0:
        return (t[i + k] - u) * linuxcnc_nmix(i + 1, k - 1, u, t) / b
    if b == 0 and a != 0:
        return (u - t[i]) * linuxcnc_nmix(i, k - 1, u, t) / a
    if a == 0 and b == 0:
        return 0.0
    return ((u - t[i]) * linuxcnc_nmix(i, k - 1, u, t) / a
            + (t[i + k] - u) * linuxcnc_nmix(i + 1, k - 1, u, t) / b)


def linuxcnc_point(u: float, order: int, cp: np.ndarray, w: np.ndarray, t: np.ndarray):
    """``nurbs_point``: sum N_i w_i P_i / sum N_i w_i (only the non-zero N_i visited)."""
    span = int(np.searchsorted(t, u, side="right")) - 1
    idx = range(max(0, span - order), min(len(cp), span + 2))
    n = np.array([linuxcnc_nmix(i, order, u, t) for i in idx])
    ww = n * w[list(idx)]
    return (ww[:, None] * cp[list(idx)]).sum(axis=0) / ww.sum()


def test_all_fourteen_files_are_covered():
    assert sorted(p.name for p in TOOLPATHS.glob("*.ngc")) == sorted(EXPECTED)


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_linuxcnc_file_parses_to_what_linuxcnc_cuts(name):
    program = load_toolpath(TOOLPATHS / name)
    blocks = EXPECTED[name]
    assert program.source == name
    assert program.units == "mm"
    assert program.n_segments == len(blocks)
    rng = np.random.default_rng(20240614)
    for seg, block in zip(program.segments, blocks, strict=True):
        line, n, order, first, last, odd_weights, feed = block
        curve = seg.curve
        assert seg.kind == "nurbs"
        assert seg.source_line == line
        assert seg.feed_mm_min == feed
        assert curve.n_control_points == n
        assert curve.degree == order - 1
        np.testing.assert_allclose(curve.control_points[0], first, rtol=0, atol=1e-12)
        np.testing.assert_allclose(curve.control_points[-1], last, rtol=0, atol=1e-12)
        # knots: LinuxCNC's integer clamped vector (G5.2 builds it, the G6.2 files give it)
        np.testing.assert_array_equal(curve.knots, integer_clamped_knots(n, order))
        if name.startswith("g5_"):
            np.testing.assert_array_equal(curve.knots, linuxcnc_g5_knots(n, order))
        # all weights: the listed ones, 1 elsewhere
        expected_w = np.ones(n)
        expected_w[list(odd_weights)] = list(odd_weights.values())
        np.testing.assert_array_equal(curve.weights, expected_w)
        # the curve is LinuxCNC's: same points as its own basis recursion (1e-9 mm)
        u0, u1 = curve.domain
        u = rng.uniform(u0, u1, 12)
        ours = curve(u)
        ref = np.array([linuxcnc_point(x, order, curve.control_points, curve.weights,
                                       curve.knots) for x in u])
        np.testing.assert_allclose(ours, ref, rtol=0, atol=1e-9)
        # clamped: it starts and ends on the first and last control points
        np.testing.assert_allclose(curve(u0), first, atol=1e-9)
        np.testing.assert_allclose(curve(u1), last, atol=1e-9)


def test_g5_knot_vector_matches_linuxcnc_examples():
    # knot_vector_creator(n=4, k=3) and (n=7, k=4)
    assert linuxcnc_g5_knots(5, 3).tolist() == [0, 0, 0, 1, 2, 3, 3, 3]
    assert linuxcnc_g5_knots(8, 4).tolist() == [0, 0, 0, 0, 1, 2, 3, 4, 5, 5, 5, 5]


def test_butterfly_rapids_sit_between_the_blocks():
    program = load_toolpath(TOOLPATHS / "g5_butterfly-xy.ngc")
    # before block 0: G0 Z10, G0 X0 Y0 (no motion from the assumed X0 Y0), G0 Z1, G1 Z0
    first = program.rapids_before(0)
    assert [r.kind for r in first] == ["rapid", "rapid", "plunge"]
    assert first[-1].end == (0.0, 0.0, 0.0)
    assert first[-1].feed_mm_min == 100.0
    # blocks 0 and 1 are joined directly; a lift, move, plunge precedes block 2
    assert program.rapids_before(1) == ()
    before2 = program.rapids_before(2)
    assert [r.kind for r in before2] == ["rapid", "rapid", "rapid", "plunge"]
    assert before2[1].end[:2] == (-4.3, -5.0)
    # every segment starts where the tool is
    for i, seg in enumerate(program.segments):
        moves = program.rapids_before(i)
        if moves:
            np.testing.assert_allclose(seg.start_mm, moves[-1].end[:2], atol=1e-12)


def test_delfino_rapid_polygon_after_the_block_is_metadata():
    program = load_toolpath(TOOLPATHS / "g5_curva_delfino_v1_g5.ngc")
    after = program.rapids_before(1)
    # 33 G0 lines retrace the control polygon (the first goes nowhere: the block
    # ended there), then G1 ... Z1 (a feed move up, a "plunge") and G0 ... Z50
    assert [r.kind for r in after].count("rapid") == 32 + 1
    assert after[-2].kind == "plunge" and after[-2].end[2] == 1.0
    assert after[-1].end == (60.851, 97.918, 50.0)
