"""load_toolpath / parse_toolpath: format from suffix, file errors as ToolpathError."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from optimizer.errors import ToolpathError
from optimizer.toolpath.formats import SUFFIXES, load_toolpath, parse_toolpath

TOOLPATHS = Path(__file__).resolve().parents[2] / "data" / "linuxcnc"
GCODE = "G21\nG0 X0 Y0\nG1 X10 F100\n"


@pytest.mark.parametrize("suffix", [".ngc", ".nc", ".gcode", ".tap", ".NGC"])
def test_gcode_suffixes(tmp_path, suffix):
    path = tmp_path / f"part{suffix}"
    path.write_text(GCODE)
    program = load_toolpath(path)
    assert program.n_segments == 1 and program.source == path.name


def test_json_suffix_and_explicit_format(tmp_path):
    doc = {"degree": 1, "control_points": [[0, 0], [3, 4]]}
    (tmp_path / "p.json").write_text(json.dumps(doc))
    assert load_toolpath(tmp_path / "p.json").segments[0].curve.length == pytest.approx(5.0)
    (tmp_path / "p.txt").write_text(GCODE)
    assert load_toolpath(tmp_path / "p.txt", fmt="gcode").n_segments == 1
    assert set(SUFFIXES.values()) == {"json", "gcode", "dxf"}


def test_unknown_suffix_and_format(tmp_path):
    (tmp_path / "p.step").write_text("x")
    with pytest.raises(ToolpathError, match="suffix '.step'"):
        load_toolpath(tmp_path / "p.step")
    with pytest.raises(ToolpathError, match="unknown toolpath format 'step'"):
        parse_toolpath("x", "step")


def test_missing_file_directory_and_permissions(tmp_path):
    with pytest.raises(ToolpathError, match="file not found"):
        load_toolpath(tmp_path / "nope.ngc")
    (tmp_path / "d.ngc").mkdir()
    with pytest.raises(ToolpathError, match="is a directory"):
        load_toolpath(tmp_path / "d.ngc")
    locked = tmp_path / "locked.ngc"
    locked.write_text(GCODE)
    locked.chmod(0)
    try:
        if os.access(locked, os.R_OK):  # root: permissions do not apply, the file reads
            assert load_toolpath(locked).n_segments == 1
        else:
            with pytest.raises(ToolpathError, match="permission denied"):
                load_toolpath(locked)
    finally:
        locked.chmod(0o644)


def test_error_messages_name_the_file(tmp_path):
    path = tmp_path / "bad.ngc"
    path.write_text("G0 X0 Y0\nG18\n")
    with pytest.raises(ToolpathError) as info:
        load_toolpath(path)
    assert str(info.value) == "bad.ngc:2: G18 plane (XZ) is not supported, only G17 (XY)"


def test_parse_toolpath_rejects_non_text():
    with pytest.raises(ToolpathError, match="text or bytes"):
        parse_toolpath(123, "gcode")  # type: ignore[arg-type]


def test_shared_files_load_by_suffix():
    program = load_toolpath(TOOLPATHS / "g6_curva_stella_v1.ngc")
    assert program.n_segments == 1
