"""Timed profiles: validation, JSON forms, feed tables, setpoint differences."""

from __future__ import annotations

import json

import numpy as np
import pytest

from optimizer.errors import ProfileError
from optimizer.geometry.examples import circle
from optimizer.planning.profile import (
    TimedProfile,
    axis_setpoints,
    backward_difference,
    load_profile,
    profile_from_feed_table,
)

T = 250e-6


def test_backward_difference_starts_at_rest_and_matches_polynomial():
    t = np.arange(200) * T
    x = 3.0 * t**3  # jerk 18 mm/s^3 everywhere
    j = backward_difference(x, T, 3)
    assert j[:3].tolist() != [18.0] * 3  # the first samples see the rest before k=0
    np.testing.assert_allclose(j[3:], 18.0, rtol=1e-6)
    v = backward_difference(x, T, 1)
    assert v[0] == 0.0
    np.testing.assert_allclose(v[1:], np.diff(x) / T, rtol=1e-12)


@pytest.mark.parametrize(
    ("s", "message"),
    [
        ([0.0], "at least 2"),
        ([0.0, np.nan, 1.0], "s_mm[1] is not finite"),
        ([0.0, 2.0, 1.0], "non-decreasing (s_mm[2]=1.0 < s_mm[1]=2.0)"),
    ],
)
def test_profile_validation_messages(s, message):
    with pytest.raises(ProfileError) as err:
        TimedProfile(T, np.array(s))
    assert message in str(err.value)
    assert err.value.field == "s_mm"


def test_bad_period():
    with pytest.raises(ProfileError, match="sample_period_s"):
        TimedProfile(0.0, np.array([0.0, 1.0]))


def test_feed_table_rest_to_rest_triangle():
    # accelerate to 100 mm/s over 10 mm and brake over 10 mm: a = 500 mm/s^2, 0.4 s
    prof = profile_from_feed_table(np.array([0.0, 10.0, 20.0]), np.array([0.0, 100.0, 0.0]))
    assert prof.duration_s == pytest.approx(0.4, abs=T)
    assert prof.s_mm[-1] == 20.0
    assert prof.feed_mm_s.max() == pytest.approx(100.0, rel=2e-3)
    acc = backward_difference(prof.s_mm, T, 2)
    assert np.abs(acc[2:-2]).max() == pytest.approx(500.0, rel=1e-6)


def test_feed_table_errors():
    with pytest.raises(ProfileError, match="both have zero feed"):
        profile_from_feed_table(np.array([0.0, 1.0, 2.0]), np.array([0.0, 0.0, 1.0]))
    with pytest.raises(ProfileError, match="strictly increasing"):
        profile_from_feed_table(np.array([0.0, 1.0, 1.0]), np.array([0.0, 1.0, 0.0]))
    with pytest.raises(ProfileError, match=">= 0"):
        profile_from_feed_table(np.array([0.0, 1.0]), np.array([1.0, -1.0]))


def test_json_round_trip_and_result_files(tmp_path):
    prof = profile_from_feed_table(np.array([0.0, 5.0, 10.0]), np.array([0.0, 50.0, 0.0]))
    bare = tmp_path / "p.json"
    bare.write_text(json.dumps(prof.to_dict()))
    np.testing.assert_array_equal(load_profile(bare).s_mm, prof.s_mm)
    whole = tmp_path / "r.json"
    whole.write_text(json.dumps({"status": "ok", "profile": prof.to_dict()}))
    np.testing.assert_array_equal(load_profile(whole).s_mm, prof.s_mm)
    multi = tmp_path / "m.json"
    other = TimedProfile(T, np.linspace(0.0, 1.0, 11))
    multi.write_text(json.dumps({"segments": [{"profile": prof.to_dict()},
                                              {"profile": other.to_dict()}]}))
    np.testing.assert_array_equal(load_profile(multi, segment=1).s_mm, other.s_mm)
    with pytest.raises(ProfileError, match="segment 2 does not exist"):
        load_profile(multi, segment=2)
    table = tmp_path / "t.json"
    table.write_text(json.dumps({"feed_table": {"s_mm": [0, 5, 10], "feed_mm_s": [0, 50, 0]}}))
    np.testing.assert_allclose(load_profile(table).s_mm, prof.s_mm)


def test_bad_json_names_file_and_line(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"s_mm": [0, 1,\n ]}')
    with pytest.raises(ProfileError) as err:
        load_profile(bad)
    assert str(bad) in str(err.value) and err.value.line == 2
    missing = tmp_path / "missing.json"
    missing.write_text('{"t_s": [0, 1]}')
    with pytest.raises(ProfileError, match="missing 's_mm'"):
        load_profile(missing)
    words = tmp_path / "words.json"
    words.write_text('{"s_mm": ["a", "b"]}')
    with pytest.raises(ProfileError, match="list of numbers"):
        load_profile(words)


def test_setpoints_on_a_circle_at_constant_feed():
    c = circle(100.0, (500.0, 500.0))
    feed = 200.0
    n = int(c.length / feed / T)
    prof = TimedProfile(T, np.arange(n) * feed * T)
    sp = axis_setpoints(c, prof)
    speed = np.linalg.norm(sp.velocity_mm_s[1:], axis=1)
    np.testing.assert_allclose(speed, feed, rtol=1e-6)
    # centripetal acceleration v^2 / R away from the start-up samples
    acc = np.linalg.norm(sp.acceleration_mm_s2[3:], axis=1)
    np.testing.assert_allclose(acc, feed**2 / 100.0, rtol=1e-3)
    radius = np.linalg.norm(sp.position_mm - 500.0, axis=1)
    np.testing.assert_allclose(radius, 100.0, atol=1e-9)


def test_setpoints_refuse_profiles_past_the_end():
    c = circle(10.0)
    with pytest.raises(ProfileError, match="segment is"):
        axis_setpoints(c, TimedProfile(T, np.array([0.0, c.length + 1.0])))


def test_unknown_keys_are_refused_naming_key_and_file(tmp_path):
    from optimizer.planning.profile import load_profiles

    for text, key in (('{"s_mm": [0, 1, 2], "extra": 1}', "extra"),
                      ('{"feed_table": {"s_mm": [0, 1], "feed_mm_s": [1, 0], "v": 2}}',
                       "feed_table.v"),
                      ('{"feed_table": {"s_mm": [0, 1], "feed_mm_s": [1, 0]}, "s_mm": [0]}',
                       "s_mm")):
        path = tmp_path / "p.json"
        path.write_text(text)
        with pytest.raises(ProfileError) as err:
            load_profiles(path)
        assert err.value.file == str(path) and err.value.field == key, str(err.value)
        assert "unknown key" in err.value.message
    # a result's profile carries t_s, feed_mm_s, x_mm, y_mm: accepted there
    prof = TimedProfile(T, np.linspace(0.0, 1.0, 5))
    full = {**prof.to_dict(), "t_s": prof.t_s.tolist(), "feed_mm_s": [0.0] * 5,
            "x_mm": [0.0] * 5, "y_mm": [0.0] * 5}
    path.write_text(json.dumps({"segments": [{"profile": full}, {"profile": full}]}))
    assert load_profiles(path).n_profiles == 2
    path.write_text(json.dumps({"status": "ok", "profile": full}))
    assert load_profiles(path).profiles[0].n_samples == 5


def test_a_profile_at_another_period_is_refused_naming_both(tmp_path):
    """The model and the twin work at 250 us: a profile sampled every 10 ms was run as if
    its samples were 250 us apart (0.1757 instead of 0.0324 mm predicted)."""
    from optimizer.planning.profile import load_profiles

    path = tmp_path / "p.json"
    path.write_text('{"sample_period_s": 0.01, "s_mm": [0, 1, 2]}')
    with pytest.raises(ProfileError) as err:
        load_profiles(path, sample_period_s=T, period_of="the model 'default'")
    assert err.value.field == "sample_period_s" and err.value.file == str(path)
    assert "0.01 s" in err.value.message and "0.00025 s" in err.value.message
    assert "the model 'default'" in err.value.message
    path.write_text('{"sample_period_s": 0.01, "feed_table": {"s_mm": [0, 5, 10], '
                    '"feed_mm_s": [0, 50, 0]}}')
    with pytest.raises(ProfileError, match="0.01 s, but the twin works at 0.00025 s"):
        load_profiles(path, sample_period_s=T, period_of="the twin")
    # a feed table without a period is timed at the one it is used at
    path.write_text('{"feed_table": {"s_mm": [0, 5, 10], "feed_mm_s": [0, 50, 0]}}')
    slow = load_profiles(path, sample_period_s=1e-3).profiles[0]
    assert slow.sample_period_s == 1e-3
    assert slow.duration_s == pytest.approx(0.4, abs=1e-3)
    assert load_profiles(path).profiles[0].sample_period_s == T


def test_load_profile_of_a_multi_segment_result_needs_the_segment(tmp_path):
    from optimizer.planning.profile import load_profiles

    prof = TimedProfile(T, np.linspace(0.0, 1.0, 11))
    path = tmp_path / "m.json"
    path.write_text(json.dumps({"segments": [{"profile": prof.to_dict()}] * 3}))
    with pytest.raises(ProfileError, match="the result has 3 segments: choose one"):
        load_profile(path)
    found = load_profiles(path)
    assert found.from_result and found.n_profiles == 3
    path.write_text(json.dumps({"segments": [{"profile": prof.to_dict()}]}))
    assert load_profile(path).n_samples == 11
