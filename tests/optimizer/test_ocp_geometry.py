"""The OCP's stage geometry (optimizer.planning.ocp.stage_geometry) against the true curve.

The planned axis jerk is the pieces' third arc-length derivative times ``v^3`` (plus lower
terms), so the pieces are checked here on that derivative, computed independently from the
curve's positions by a central finite difference, on a joined lines-and-arcs contour whose
line-to-arc transitions are curvature ramps across the fitted cubic's knots.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from optimizer.planning.nlp_geometry import DEGREE
from optimizer.planning.ocp import knot_arc_lengths, stage_geometry

SLOT_GCODE = (Path(__file__).resolve().parents[1] / "data" / "slot.ngc").read_text()
Q = 4
J_MAX = 500_000.0  # mm/s^3
FEED = 300.0  # mm/s: about the feed the joined slot is cut at near its transitions


@pytest.fixture(scope="module")
def joined_slot(tmp_path_factory):
    """A slot 60 x 20 of lines and tangent G3 arcs, fitted into one C2 cubic (14 um)."""
    from optimizer.planning.chains import join_run
    from optimizer.toolpath.formats import load_toolpath

    path = tmp_path_factory.mktemp("slot") / "slot.ngc"
    path.write_text(SLOT_GCODE)
    curve, _, _ = join_run(list(load_toolpath(path).segments), 0.014)
    return curve


def _third_derivatives(geo: np.ndarray, s: np.ndarray) -> np.ndarray:
    """``(x''', y''')`` of a stage's pieces at ``s`` (mm), ``(len(s), 2)``."""
    n = Q * (DEGREE + 1)
    starts, lens = geo[2 * n:2 * n + Q], geo[2 * n + Q:]
    idx = np.clip(np.searchsorted(starts, s, side="right") - 1, 0, Q - 1)
    tau = (s - starts[idx]) / lens[idx]
    out = []
    for axis in range(2):
        c = geo[axis * n:(axis + 1) * n].reshape(Q, DEGREE + 1)[idx]
        out.append((6 * c[:, 3] + 24 * c[:, 4] * tau + 60 * c[:, 5] * tau**2) / lens[idx] ** 3)
    return np.stack(out, axis=1)


def _curve_third_derivatives(curve, s: np.ndarray, d: float = 0.01) -> np.ndarray:
    """The curve's third arc-length derivative by the central difference of its positions
    over ``s - 2d .. s + 2d`` (error ``d^2 q^(5) / 4``)."""
    def pos(x):
        return np.asarray(curve(curve.arc_length.u_of_s(x)), dtype=float)[:, :2]

    return (pos(s + 2 * d) - 2 * pos(s + d) + 2 * pos(s - d) - pos(s - 2 * d)) / (2 * d**3)


def _jerk_error(curve, knots, a: float, b: float, breakpoints=None) -> tuple[float, np.ndarray]:
    """Largest error of the pieces over ``[a, b]`` in the planned jerk at ``FEED``, as a
    fraction of the limit (away from the knots, where the third derivative jumps), and the
    pieces' breakpoints (``breakpoints``: given ones instead of the placed ones)."""
    geo = stage_geometry(curve, np.array([a]), np.array([b]), Q, 0.0, knots,
                         breakpoints=breakpoints)[0]
    s = np.linspace(a, b, 801)[1:-1]
    s = s[np.min(np.abs(s[:, None] - knots[None, :]), axis=1) > 0.05]
    err = np.abs(_third_derivatives(geo, s) - _curve_third_derivatives(curve, s)).max()
    n = Q * (DEGREE + 1)
    breaks = np.r_[geo[2 * n:2 * n + Q], geo[2 * n + Q - 1] + geo[-1]]
    return float(err * FEED**3 / J_MAX), breaks


def test_pieces_carry_the_curves_jerk_across_a_line_to_arc_ramp(joined_slot):
    """Over regions up to three knot spans wide around the first line-to-arc transition,
    the pieces' third derivative is the curve's within 2 % of the jerk limit at 300 mm/s,
    and every knot inside is a breakpoint."""
    knots = knot_arc_lengths(joined_slot)
    kappa = np.asarray(joined_slot.geometry(joined_slot.arc_length.u_of_s(knots)).curvature_1_mm)
    ramp = float(knots[np.argmax(kappa > 0.02)])  # first knot into the arc
    spacing = float(np.median(np.diff(knots)))
    for width in (0.5, 1.0, 2.0, 3.0):
        a, b = ramp - 0.4 * width * spacing, ramp + 0.6 * width * spacing
        err, breaks = _jerk_error(joined_slot, knots, a, b)
        assert err < 0.02, (width, err)
        inside = knots[(knots > a + 1e-9) & (knots < b - 1e-9)]
        assert inside.size <= Q - 1
        for kn in inside:
            assert np.min(np.abs(breaks - kn)) < 1e-9, (width, kn, breaks)


def test_uniform_pieces_miss_the_knot_that_the_placed_ones_keep(joined_slot):
    """A region whose uniform breakpoints straddle a knot: the third derivative of uniform
    pieces there is off by more than the placed pieces' (the placement is what makes the
    jerk rows right), measured with the same independent difference."""
    knots = knot_arc_lengths(joined_slot)
    kappa = np.asarray(joined_slot.geometry(joined_slot.arc_length.u_of_s(knots)).curvature_1_mm)
    ramp = float(knots[np.argmax(kappa > 0.02)])
    spacing = float(np.median(np.diff(knots)))
    a, b = ramp - 0.37 * Q * spacing / 2, ramp + 0.63 * Q * spacing / 2
    placed, _ = _jerk_error(joined_slot, knots, a, b)
    uniform = a + (b - a) / Q * np.arange(Q + 1)
    plain, _ = _jerk_error(joined_slot, knots, a, b, breakpoints=uniform[None, :])
    assert placed < 0.01 < plain, (placed, plain)
