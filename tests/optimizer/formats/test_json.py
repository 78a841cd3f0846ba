"""The JSON toolpath format: reader, error paths, and agreement with the JSON schema."""

from __future__ import annotations

import json
import math

import jsonschema_rs
import numpy as np
import pytest

from optimizer.errors import ToolpathError
from optimizer.toolpath.formats import parse_toolpath, program_to_json
from optimizer.toolpath.formats.json_format import read_json, toolpath_schema


def schema_validator():
    schema = toolpath_schema()
    assert schema["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    return jsonschema_rs.Draft202012Validator(schema)


CUBIC = {"degree": 3, "control_points": [[0, 0], [10, 5], [20, 5], [30, 0]]}

# documents both the reader and the schema accept
VALID = [
    CUBIC,
    {"units": "mm", "segments": [CUBIC]},
    {"segments": [CUBIC, {"degree": 1, "control_points": [[30, 0], [40, 0]]}]},
    {"units": "inch", **CUBIC},
    {"degree": 2, "control_points": [[1, 0], [1, 1], [0, 1]], "weights": [1, 0.5**0.5, 1],
     "knots": [0, 0, 0, 1, 1, 1], "feed_mm_min": 1500},
    {"degree": 1, "control_points": [[0, 0], [1, 0], [1, 1]], "knots": [0, 0, 0.3, 1, 1]},
    {"degree": 3.0, "control_points": [[0, 0], [1, 1], [2, 1], [3, 0]]},  # 3.0 is an integer
    {"degree": 2, "control_points": [[0, 0], [1, 1], [2, 1], [3, 0]],
     "knots": [0, 1, 2, 3, 4, 5, 6]},  # unclamped
]
# documents both reject (each error also names the field)
INVALID = [
    ([], None),
    ({"segments": []}, "segments"),
    ({"segments": [CUBIC], "extra": 1}, "extra"),
    ({"units": "cm", **CUBIC}, "units"),
    ({"degree": 0, "control_points": [[0, 0], [1, 1]]}, "degree"),
    ({"degree": 1.5, "control_points": [[0, 0], [1, 1]]}, "degree"),
    ({"degree": True, "control_points": [[0, 0], [1, 1]]}, "degree"),
    ({"degree": 1, "control_points": [[0, 0]]}, "control_points"),
    ({"degree": 1, "control_points": [[0, 0], [1, 1, 1]]}, "control_points[1]"),
    ({"degree": 1, "control_points": [[0, 0], [1, "a"]]}, "control_points[1][1]"),
    ({"degree": 1, "control_points": [[0, 0], [1, 1]], "weights": [1, 0]}, "weights[1]"),
    ({"degree": 1, "control_points": [[0, 0], [1, 1]], "wieghts": [1, 1]}, "wieghts"),
    ({"degree": 1, "control_points": [[0, 0], [1, 1]], "feed_mm_min": -5}, "feed_mm_min"),
    ({"control_points": [[0, 0], [1, 1]]}, "degree"),
    ({"segments": [{"degree": 1}]}, "segments[0].control_points"),
    ({"segments": [CUBIC, {"degree": 1, "units": "mm", "control_points": [[0, 0], [1, 1]]}]},
     "segments[1].units"),
]
# documents the schema accepts but only the reader can reject (what a schema cannot say)
READER_ONLY = [
    ({"degree": 3, "control_points": [[0, 0], [1, 1], [2, 2]]}, "control_points"),
    ({"degree": 1, "control_points": [[0, 0], [1, 1]], "weights": [1]}, "weights"),
    ({"degree": 1, "control_points": [[0, 0], [1, 1]], "knots": [0, 0, 1, 1, 1]}, "knots"),
    ({"degree": 1, "control_points": [[0, 0], [1, 1], [2, 0]], "knots": [0, 0, 2, 1, 1]},
     "knots[3]"),
]


@pytest.mark.parametrize("doc", VALID)
def test_reader_and_schema_accept(doc):
    assert schema_validator().is_valid(doc)
    program = read_json(json.dumps(doc))
    assert program.n_segments == len(doc.get("segments", [doc]))


@pytest.mark.parametrize(("doc", "field"), INVALID)
def test_reader_and_schema_reject(doc, field):
    assert not schema_validator().is_valid(doc)
    with pytest.raises(ToolpathError) as info:
        read_json(json.dumps(doc), "req.json")
    assert info.value.file == "req.json"
    assert info.value.field == field


@pytest.mark.parametrize(("doc", "field"), READER_ONLY)
def test_reader_checks_beyond_the_schema(doc, field):
    assert schema_validator().is_valid(doc)
    with pytest.raises(ToolpathError) as info:
        read_json(json.dumps(doc))
    assert info.value.field == field


def test_field_paths_name_the_segment_and_the_element():
    good = {"degree": 1, "control_points": [[0, 0], [1, 0]]}
    bad = {"degree": 2, "control_points": [[0, 0], [1, 1], [2, 0]],
           "knots": [0, 0, 0, 1, 1, 0.5]}
    with pytest.raises(ToolpathError) as info:
        read_json(json.dumps({"segments": [good, good, bad]}), "p.json")
    err = info.value
    assert err.field == "segments[2].knots[5]"
    assert str(err) == "p.json: segments[2].knots[5]: knots must be non-decreasing, 0.5 < 1"


def test_syntax_errors_give_line_and_column():
    text = '{\n  "degree": 1,\n  "control_points": [[0, 0], [1, 1]\n}\n'
    with pytest.raises(ToolpathError) as info:
        read_json(text, "broken.json")
    err = info.value
    assert err.line == 4
    assert str(err).startswith("broken.json:4: invalid JSON: ")
    assert "column 1" in str(err)


@pytest.mark.parametrize("text", ["NaN", '{"degree": 1, "control_points": [[0, 0], [Infinity, 1]]}',
                                  '{"degree": 1, "control_points": [[0, 0], [1e400, 1]]}',
                                  "", "\ufeff", '{"degree": 1' + "0" * 5000 + "}",
                                  "[" * 100_000])
def test_non_finite_and_degenerate_documents_are_clear_errors(text):
    with pytest.raises(ToolpathError):
        read_json(text)


def test_defaults_and_inch_conversion():
    p = read_json(json.dumps({"units": "inch", **CUBIC, "feed_mm_min": 100}))
    c = p.segments[0].curve
    np.testing.assert_array_equal(c.weights, np.ones(4))
    np.testing.assert_array_equal(c.knots, [0, 0, 0, 0, 1, 1, 1, 1])
    np.testing.assert_allclose(c.control_points[1], (254.0, 127.0), rtol=1e-15)
    assert p.segments[0].feed_mm_min == pytest.approx(2540.0)
    assert p.units == "mm"


def test_rational_circle_quarter_is_exact():
    p = read_json(json.dumps(VALID[4]))
    c = p.segments[0].curve
    u = np.linspace(0, 1, 33)
    np.testing.assert_allclose(np.hypot(*c(u).T), 1.0, rtol=1e-14)
    assert c.length == pytest.approx(math.pi / 2, rel=1e-9)


def test_round_trip_through_program_to_json():
    doc = {"units": "mm", "segments": [VALID[4], CUBIC]}
    p = parse_toolpath(json.dumps(doc).encode(), "json")
    again = read_json(json.dumps(program_to_json(p)))
    for a, b in zip(p.segments, again.segments, strict=True):
        np.testing.assert_array_equal(a.curve.control_points, b.curve.control_points)
        np.testing.assert_array_equal(a.curve.weights, b.curve.weights)
        np.testing.assert_array_equal(a.curve.knots, b.curve.knots)
        assert a.feed_mm_min == b.feed_mm_min
    assert schema_validator().is_valid(program_to_json(p))
