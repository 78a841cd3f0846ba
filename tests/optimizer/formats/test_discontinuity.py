"""A NURBS with an interior knot of multiplicity degree + 1 and two different control points
around it jumps in position there: every reader that can express one (JSON, DXF) refuses it
naming the knot. (A G-code G6.2 block ends at its first run of P equal knots, so G-code
cannot express an interior one.)"""

from __future__ import annotations

import json

import ezdxf
import numpy as np
import pytest

from optimizer.errors import ToolpathError
from optimizer.geometry.nurbs import Nurbs
from optimizer.toolpath.formats import parse_toolpath
from optimizer.toolpath.formats.bounds import discontinuity_problem

# degree 2, knot 0.5 three times (= degree + 1): the curve ends at P2 = (20, 0) and restarts
# at P3 = (20, 15), 15 mm away
JUMP = {"degree": 2, "control_points": [[0, 0], [10, 5], [20, 0], [20, 15], [30, 20], [40, 15]],
        "knots": [0, 0, 0, 0.5, 0.5, 0.5, 1, 1, 1]}


def test_the_curve_really_jumps_there():
    curve = Nurbs(JUMP["control_points"], 2, knots=JUMP["knots"])
    left, right = curve(0.5 - 1e-12), curve(0.5)
    assert np.hypot(*(right - left)) == pytest.approx(15.0, abs=1e-6)
    problem = discontinuity_problem(curve, 0)
    assert problem is not None
    assert "knot 0.5 (knots[3..5], multiplicity 3 = degree + 1)" in problem
    assert "control point 2" in problem and "control point 3, 15 mm away" in problem


def test_a_corner_at_a_full_knot_is_not_a_jump():
    corner = dict(JUMP, control_points=[[0, 0], [10, 5], [20, 0], [20, 0], [30, 20], [40, 15]])
    curve = Nurbs(corner["control_points"], 2, knots=corner["knots"])
    assert discontinuity_problem(curve, 0) is None
    # nor an interior knot of multiplicity degree (position-continuous)
    smooth = Nurbs([[0, 0], [10, 5], [20, 0], [30, 20], [40, 15]], 2,
                   knots=[0, 0, 0, 0.5, 0.5, 1, 1, 1])
    assert discontinuity_problem(smooth, 0) is None


@pytest.mark.parametrize("wrapped", [True, False])
def test_json_refuses_the_jump_naming_the_knot(wrapped):
    doc = {"segments": [{"degree": 1, "control_points": [[-10, 0], [0, 0]]}, JUMP]} if wrapped \
        else JUMP
    with pytest.raises(ToolpathError) as info:
        parse_toolpath(json.dumps(doc), "json", "jump.json")
    err = info.value
    assert err.file == "jump.json"
    assert err.field == ("segments[1].knots" if wrapped else "knots")
    assert f"cutting segment {2 if wrapped else 1} jumps at knot 0.5" in err.message


def test_dxf_refuses_the_jump_naming_the_entity(tmp_path):
    doc = ezdxf.new("R2010")
    doc.modelspace().add_open_spline([(x, y, 0) for x, y in JUMP["control_points"]], degree=2,
                                     knots=JUMP["knots"])
    path = tmp_path / "jump.dxf"
    doc.saveas(path)
    with pytest.raises(ToolpathError) as info:
        parse_toolpath(path.read_bytes(), "dxf", "jump.dxf")
    assert "SPLINE (handle" in info.value.message and "jumps at knot 0.5" in info.value.message
