"""Axis limits: defaults, subsets from JSON, clear errors."""

from __future__ import annotations

import pytest

from optimizer.errors import ProfileError
from optimizer.limits import AxisLimits, MachineLimits


def test_defaults_are_the_papers():
    lim = MachineLimits()
    for ax in lim.axes:
        assert (ax.v_max_mm_s, ax.a_max_mm_s2, ax.jerk_max_mm_s3) == (2500.0, 25_000.0, 500_000.0)
    assert lim.feed_max_mm_s is None


def test_subset_override_and_scaling():
    lim = MachineLimits.from_dict({"all": {"jerk_max_mm_s3": 1e5}, "y": {"v_max_mm_s": 1000.0},
                                   "feed_max_mm_s": 800.0})
    assert lim.x.jerk_max_mm_s3 == 1e5 and lim.y.jerk_max_mm_s3 == 1e5
    assert lim.y.v_max_mm_s == 1000.0 and lim.x.v_max_mm_s == 2500.0
    half = lim.scaled(0.5)
    assert half.y.v_max_mm_s == 500.0 and half.feed_max_mm_s == 400.0


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"z": {}}, "unknown key(s) ['z']"),
        ({"x": {"v_max": 1}}, "unknown key(s) ['v_max']"),
        ({"x": {"v_max_mm_s": -1}}, "x.v_max_mm_s: must be a finite number > 0"),
        ({"x": 3}, "x: must be an object"),
        ({"feed_max_mm_s": float("inf")}, "feed_max_mm_s"),
    ],
)
def test_errors_name_the_field(data, message):
    with pytest.raises(ProfileError) as err:
        MachineLimits.from_dict(data)
    assert message in str(err.value)


def test_from_json_file(tmp_path):
    good = tmp_path / "limits.json"
    good.write_text('{"x": {"a_max_mm_s2": 10000}}')
    assert MachineLimits.from_json(good).x.a_max_mm_s2 == 10_000.0
    bad = tmp_path / "bad.json"
    bad.write_text('{"x": {"a_max_mm_s2": }}')
    with pytest.raises(ProfileError) as err:
        MachineLimits.from_json(bad)
    assert str(bad) in str(err.value) and err.value.line == 1
    latin = tmp_path / "latin1.json"  # a comment typed in another encoding: not a traceback
    latin.write_bytes('{"x": {"v_max_mm_s": 100}} # r\xe9glage'.encode("latin-1"))
    with pytest.raises(ProfileError, match="not a UTF-8 text .JSON. file: byte 30 is 0xe9"):
        MachineLimits.from_json(latin)
    with pytest.raises(ProfileError):
        AxisLimits(v_max_mm_s=float("nan"))
