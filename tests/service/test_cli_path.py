"""``contourfeed path info``: JSON summary of toolpaths, exit 2 with one line on bad files."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from service.cli import app

TOOLPATHS = Path(__file__).resolve().parents[1] / "data" / "linuxcnc"
CONTOURFEED = Path(sys.executable).parent / "contourfeed"
SEGMENT_KEYS = {"index", "kind", "degree", "n_control_points", "rational", "length_mm",
                "max_curvature_1_mm", "bounding_box_mm", "source_line", "feed_mm_min"}

runner = CliRunner()


def test_info_on_a_linuxcnc_file():
    result = runner.invoke(app, ["path", "info", str(TOOLPATHS / "g6_homer_v1.ngc")])
    assert result.exit_code == 0, result.output
    info = json.loads(result.stdout)
    assert info["n_segments"] == 16
    assert info["units"] == "mm"
    assert len(info["segments"]) == 16
    first = info["segments"][0]
    assert set(first) == SEGMENT_KEYS
    assert first["degree"] == 3 and first["n_control_points"] == 20
    assert first["kind"] == "nurbs" and first["source_line"] == 15
    assert first["feed_mm_min"] == 290.0
    assert first["length_mm"] > 0 and math.isfinite(first["max_curvature_1_mm"])
    (x0, y0), (x1, y1) = first["bounding_box_mm"]
    assert x0 <= -90.2237 + 1e-9 and x1 >= -53.3644 - 1e-9 and y0 < y1


def test_info_figures_on_an_exact_circle(tmp_path):
    # a full G2 circle of radius 4: length 8*pi, curvature 1/4, box +-4
    path = tmp_path / "circle.ngc"
    path.write_text("G21 G0 X4 Y0\nG2 I-4 J0 F500\n")
    info = json.loads(runner.invoke(app, ["path", "info", str(path)]).stdout)
    seg = info["segments"][0]
    assert seg["kind"] == "arc" and seg["rational"] is True
    assert seg["length_mm"] == pytest.approx(8 * math.pi, rel=1e-9)
    assert seg["max_curvature_1_mm"] == pytest.approx(0.25, rel=1e-9)
    for got, want in zip(sum(seg["bounding_box_mm"], []), [-4, -4, 4, 4], strict=True):
        assert got == pytest.approx(want, abs=1e-6)
    assert seg["feed_mm_min"] == 500.0 and seg["source_line"] == 2


def test_info_json_and_format_option(tmp_path):
    path = tmp_path / "p.txt"
    path.write_text(json.dumps({"degree": 1, "control_points": [[0, 0], [3, 4]]}))
    result = runner.invoke(app, ["path", "info", str(path), "--format", "json"])
    assert result.exit_code == 0, result.output
    seg = json.loads(result.stdout)["segments"][0]
    assert seg["length_mm"] == pytest.approx(5.0, rel=1e-12)
    assert seg["max_curvature_1_mm"] == 0.0
    assert seg["source_line"] is None and seg["feed_mm_min"] is None


@pytest.mark.parametrize(
    ("content", "name", "message"),
    [
        ("G0 X0 Y0\nG18\nG1 X1 F100\n", "bad.ngc",
         "error: bad.ngc:2: G18 plane (XZ) is not supported, only G17 (XY)"),
        ('{"degree": 1, "control_points": [[0, 0]]}', "bad.json",
         "error: bad.json: control_points: degree 1 needs at least 2 control points, got 1"),
        ("not a drawing", "bad.dxf", "error: bad.dxf: not a readable DXF file"),
    ],
)
def test_bad_files_exit_2_with_one_line(tmp_path, content, name, message):
    path = tmp_path / name
    path.write_text(content)
    result = runner.invoke(app, ["path", "info", str(path)])
    assert result.exit_code == 2
    assert result.stdout == ""
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1
    assert lines[0].startswith(message)


def test_missing_file_exits_2(tmp_path):
    result = runner.invoke(app, ["path", "info", str(tmp_path / "nope.ngc")])
    assert result.exit_code == 2
    assert "file not found" in result.stderr


def test_real_console_script():
    ok = subprocess.run([str(CONTOURFEED), "path", "info", str(TOOLPATHS / "g5_nurbs-xy.ngc")],
                        capture_output=True, text=True, timeout=120, check=False)
    assert ok.returncode == 0, ok.stderr
    info = json.loads(ok.stdout)
    assert info["n_segments"] == 1
    assert info["segments"][0]["n_control_points"] == 5
    bad = subprocess.run([str(CONTOURFEED), "path", "info", "/no/such/file.ngc"],
                         capture_output=True, text=True, timeout=120, check=False)
    assert bad.returncode == 2
    assert bad.stdout == ""
    assert bad.stderr.strip() == "error: /no/such/file.ngc: file not found"
