"""Decimated profiles in result JSON: every feed and error peak kept, refused where every
sample is needed."""

from __future__ import annotations

import json

import numpy as np
import pytest

from optimizer.errors import ProfileError
from optimizer.planning.pipeline import optimize_program
from optimizer.planning.result import decimate_result
from optimizer.toolpath.formats.gcode import read_gcode


@pytest.fixture(scope="module")
def full():
    """A real result of three separate cuts (a line, an arc, a line) at 0.05 mm."""
    text = ("G21 G90 G17\nG0 Z5\nG0 X0 Y0\nG1 Z-1 F300\nG1 X40 Y0 F3000\nG0 Z5\n"
            "G0 X0 Y10\nG1 Z-1 F300\nG2 X20 Y10 I10 J0 F3000\nG0 Z5\n"
            "G0 X0 Y30\nG1 Z-1 F300\nG1 X30 Y45 F3000\nG0 Z5\nM2\n")
    result = optimize_program(read_gcode(text, "three.ngc"), 0.05, join=True)
    assert result.status.value == "ok" and len(result.segments) == 3
    return result.to_dict()


def test_decimation_keeps_every_peak_and_the_values_at_the_kept_samples(full):
    n_full = sum(len(s["profile"]["s_mm"]) for s in full["segments"])
    small = decimate_result(full, max_samples=n_full // 20)
    info = small["profiles"]
    assert info["decimated"] and info["n_samples"] == n_full
    assert info["kept"] < n_full / 8 and info["factor"] == pytest.approx(n_full / info["kept"])
    assert len(json.dumps(small)) < len(json.dumps(full)) / 5
    for seg, dec in zip(full["segments"], small["segments"], strict=True):
        idx = np.asarray(dec["profile"]["sample_index"])
        n = len(seg["profile"]["s_mm"])
        assert dec["profile"]["decimated"]["n_samples"] == n
        assert idx[0] == 0 and idx[-1] == n - 1 and np.all(np.diff(idx) > 0)
        for part, key in (("profile", "feed_mm_s"), ("profile", "s_mm"), ("profile", "x_mm"),
                          ("profile", "t_s"), ("predicted", "contour_mm"),
                          ("predicted", "ex_mm"), ("predicted", "ey_mm")):
            a = np.asarray(seg[part][key])
            b = np.asarray(dec[part][key])
            np.testing.assert_array_equal(b, a[idx])  # the kept samples exactly
            if key in ("feed_mm_s", "contour_mm", "ex_mm", "ey_mm"):
                assert b.max() == a.max() and b.min() == a.min()  # no peak lost
        assert dec["predicted"]["max_contour_error_mm"] == seg["predicted"][
            "max_contour_error_mm"]
        # not every k-th sample: the kept samples follow the peaks
        assert len(set(np.diff(idx).tolist())) > 1


def test_a_small_result_is_not_decimated(full):
    assert decimate_result(full) is full
    assert "profiles" not in decimate_result(full)


def test_a_decimated_profile_is_refused_where_every_sample_is_needed(full, tmp_path):
    from optimizer.export import export_csv, export_gcode
    from optimizer.planning.profile import load_profiles
    from optimizer.planning.result import ProgramResult

    small = decimate_result(full, max_samples=200)
    with pytest.raises(ProfileError, match="decimated.*full-profiles"):
        export_csv(small)
    with pytest.raises(ProfileError, match="decimated.*full-profiles"):
        export_gcode(small)
    with pytest.raises(ProfileError, match="decimated.*full-profiles"):
        ProgramResult.from_dict(small)
    path = tmp_path / "RESULT.json"
    path.write_text(json.dumps(small))
    with pytest.raises(ProfileError, match="decimated") as err:
        load_profiles(path)
    assert "segments[0].profile" in str(err.value)
