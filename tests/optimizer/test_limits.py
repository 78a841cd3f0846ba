"""Axis limits: defaults, subsets from JSON, clear errors."""

from __future__ import annotations

import pytest

from optimizer.errors import ProfileError
from optimizer.planning.limits import AxisLimits, MachineLimits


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


@pytest.mark.parametrize(
    ("data", "field"),
    [
        ({"feed_max_mm_s": 1e-6}, "feed_max_mm_s"),
        ({"all": {"a_max_mm_s2": 1e-3}}, "all.a_max_mm_s2"),
        ({"x": {"v_max_mm_s": 1e9}}, "x.v_max_mm_s"),
        ({"y": {"jerk_max_mm_s3": 0.5}}, "y.jerk_max_mm_s3"),
    ],
)
def test_a_limits_file_keeps_within_the_rest_ranges(tmp_path, data, field):
    """The ranges of LIMIT_RANGES (the REST schema's) apply to limits files, naming file
    and field; a feed limit of 1e-6 mm/s planned days of 250 us samples (175 GiB)."""
    import json

    from optimizer.planning.limits import LIMIT_RANGES

    path = tmp_path / "lim.json"
    path.write_text(json.dumps(data))
    with pytest.raises(ProfileError) as err:
        MachineLimits.from_json(path)
    assert err.value.file == str(path) and err.value.field == field
    lo, hi = LIMIT_RANGES[field.rsplit(".", 1)[-1]]
    assert f"[{lo:g}, {hi:g}]" in str(err.value)
    MachineLimits.from_dict(data)  # not a user's input (a stored result's scaled limits)


@pytest.mark.parametrize("text", ['{"feed_max_mm_s": NaN}', '{"feed_max_mm_s": "fast"}',
                                  '{"feed_max_mm_s": true}', '{"all": {"v_max_mm_s": NaN}}'])
def test_bad_feed_limits_name_the_file(tmp_path, text):
    path = tmp_path / "lim.json"
    path.write_text(text)
    with pytest.raises(ProfileError) as err:
        MachineLimits.from_json(path)
    assert str(err.value).startswith(f"{path}: ")
    assert "feed_max_mm_s" in str(err.value) or "v_max_mm_s" in str(err.value)


def test_fastest_feed_bounds_the_motion_time():
    assert MachineLimits().fastest_feed_mm_s == pytest.approx(2500.0 * 2**0.5)
    lim = MachineLimits.from_dict({"x": {"v_max_mm_s": 30.0}, "y": {"v_max_mm_s": 40.0}})
    assert lim.fastest_feed_mm_s == pytest.approx(50.0)
    assert MachineLimits(feed_max_mm_s=7.0).fastest_feed_mm_s == 7.0


@pytest.mark.parametrize("value", [1e-9, 0.0, -1.0, 11.0, float("inf"), float("nan"), "0.1"])
def test_tolerance_range_is_one_definition(value):
    from optimizer.planning.limits import TOLERANCE_RANGE_MM, check_tolerance_mm

    assert TOLERANCE_RANGE_MM == (1e-4, 10.0)
    with pytest.raises(ProfileError) as err:
        check_tolerance_mm(value, field="--tolerance")
    assert err.value.field == "--tolerance" and "[0.0001, 10]" in err.value.message
    assert check_tolerance_mm(1e-4) == 1e-4 and check_tolerance_mm(10) == 10.0
