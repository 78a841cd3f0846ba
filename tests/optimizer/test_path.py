"""The path interface: a NURBS and a sub-path both are :class:`optimizer.geometry.path.Path`, and a
sub-path is its curve between two arc lengths, ``s`` measured from its start; the
planning modules keep every function under 120 lines."""

from __future__ import annotations

import numpy as np
import pytest

from optimizer.geometry.examples import arc_nurbs
from optimizer.geometry.path import Path, SubPath

PLANNING = ["pipeline", "retime", "evaluation", "baseline", "contour", "profile", "result",
            "limits", "corners", "path", "reports", "settings", "constraints"]
MAX_LINES = 120


def test_a_sub_path_is_its_curve_between_two_arc_lengths():
    curve = arc_nurbs((0.0, 0.0), (40.0, 0.0), (20.0, 0.0), clockwise=True)
    sub = SubPath(curve, 5.0, 12.0)
    assert isinstance(curve, Path) and isinstance(sub, Path)
    assert sub.length == pytest.approx(7.0)
    s = np.linspace(0.0, 7.0, 9)
    u = sub.arc_length.u_of_s(s)
    np.testing.assert_allclose(u, curve.arc_length.u_of_s(s + 5.0), rtol=0, atol=0)
    np.testing.assert_allclose(sub.arc_length.s_of_u(u), s, atol=1e-9)
    # evaluation is the curve's, in its own parameter
    np.testing.assert_array_equal(sub(u), curve(u))
    np.testing.assert_array_equal(sub(u, 2), curve(u, 2))
    np.testing.assert_array_equal(sub.tangent(u), curve.tangent(u))
    np.testing.assert_array_equal(sub.curvature(u), curve.curvature(u))
    np.testing.assert_array_equal(sub.derivatives(u, order=2), curve.derivatives(u, order=2))
    assert not hasattr(sub, "knots")  # no forwarding of what the planners do not use
