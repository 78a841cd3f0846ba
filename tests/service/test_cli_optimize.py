"""``contourfeed optimize``: exit codes and exports of results that must not run, the bounds
it shares with the REST service, G-code with the source's Z moves, ``--programmed-feed``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from optimizer.toolpath.formats import load_toolpath

runner = CliRunner()

#: Two short cuts with a retract, a rapid and a plunge between them (as the LinuxCNC samples).
TWO_CUTS = """G21 G90 G17
G0 Z10
G0 X100 Y100
Z1
G1 Z-1 F100
G1 X130 Y110 F1200
G1 Z1 F300
G0 Z10
G0 X150 Y110
G1 Z-2 F150
G1 X170 Y120 F900
G0 Z15
M5
M2
"""


def _run(args: list[str]):
    from service.cli import app

    return runner.invoke(app, [str(a) for a in args])


def _usage_error(args: list[str], *needles: str) -> str:
    result = _run(args)
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output
    for needle in needles:
        assert needle in result.stderr, result.stderr
    return result.stderr


@pytest.fixture
def two_cuts(tmp_path: Path) -> Path:
    path = tmp_path / "two.ngc"
    path.write_text(TWO_CUTS)
    return path


def test_gcode_export_keeps_the_z_moves_and_is_the_services(two_cuts, tmp_path):
    """The export dropped every retract and plunge (every cut at the depth of the last);
    it now has the source's non-cutting moves in order with their own feeds, and the
    service writes the same text for the same result (GET /v1/jobs/{id}/result?format=gcode)."""
    from service import engine

    out, export = tmp_path / "r.json", tmp_path / "r.ngc"
    result = _run(["optimize", two_cuts, "--tolerance", "0.1", "--out", out,
                   "--format", "gcode", "--export", export])
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["export"] == str(export)
    source, back = load_toolpath(two_cuts), load_toolpath(export)
    assert [(r.kind, r.end, r.feed_mm_min) for r in back.rapids] == [
        (r.kind, r.end, r.feed_mm_min) for r in source.rapids]
    text = export.read_text()
    for line in ("G0 Z10.00000", "G1 Z-1.00000 F100.000", "G1 Z1.00000 F300.000",
                 "G1 Z-2.00000 F150.000", "G0 Z15.00000"):
        assert line in text.splitlines()
    assert "M, S and T words - spindle, coolant, tool changes - in place" in text
    assert text.splitlines()[-3:] == ["G0 Z15.00000", "M5", "M2"]  # the source's M5 in place
    request = {"toolpath": {"format": "gcode", "text": TWO_CUTS, "name": two_cuts.name}}
    data = json.loads(out.read_text())
    assert engine.export_result(request, data, "gcode") == text
    csv = tmp_path / "r.csv"
    assert _run(["optimize", two_cuts, "--tolerance", "0.1", "--out", out, "--format", "csv",
                 "--export", csv]).exit_code == 0
    assert engine.export_result(request, json.loads(out.read_text()), "csv") == csv.read_text()


def test_a_result_that_must_not_run_exits_1_and_is_not_exported(two_cuts, tmp_path):
    """0.0001 mm is below the model's margin: infeasible. It exited 1 with nothing on
    stderr and wrote the export; a time_limit or solver_failed result exited 0."""
    out, export = tmp_path / "r.json", tmp_path / "r.ngc"
    args = ["optimize", two_cuts, "--tolerance", "0.0001", "--out", out, "--format", "gcode",
            "--export", export]
    result = _run(args)
    assert result.exit_code == 1, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("error: result status infeasible: segment 0: ")
    assert "model margin" in lines[0] and "not written (--export-anyway" in lines[0]
    assert json.loads(out.read_text())["status"] == "infeasible"  # nothing is lost
    assert not export.exists()
    assert json.loads(result.stdout)["export"] is None
    result = _run([*args, "--export-anyway"])
    assert result.exit_code == 1 and "written anyway" in result.stderr
    text = export.read_text()
    assert text.startswith("(WARNING: THIS RESULT IS NOT OK, DO NOT RUN IT UNCHECKED: status "
                           "infeasible")
    assert load_toolpath(export).n_segments >= 2


@pytest.mark.parametrize(("code", "expected"), [(0, True), (1, False)])
def test_exit_code_follows_the_status(monkeypatch, two_cuts, tmp_path, code, expected):
    """time_limit and solver_failed (do not run) exit 1 like infeasible; ok exits 0."""
    import optimizer.planning.pipeline as pipeline
    from optimizer.planning.result import ProgramResult, ResultStatus

    real = pipeline.optimize_program

    def fake(*args, **kwargs):
        res = real(*args, **kwargs)
        if expected:
            return res
        seg = res.segments[1]
        bad = type(seg)(**{**seg.__dict__, "status": ResultStatus.SOLVER_FAILED,
                           "message": "the profile violates the limits, do not run it"})
        return ProgramResult((res.segments[0], bad), res.tolerance_mm, res.source)

    monkeypatch.setattr(pipeline, "optimize_program", fake)
    export = tmp_path / "r.csv"
    result = _run(["optimize", two_cuts, "--tolerance", "0.1", "--out", tmp_path / "r.json",
                   "--format", "csv", "--export", export])
    assert result.exit_code == code, result.output
    assert export.exists() is expected
    if not expected:
        assert result.stderr.startswith("error: result status solver_failed: segment 1: the "
                                        "profile violates the limits, do not run it;")


def test_bounds_are_the_rest_services(two_cuts, tmp_path):
    """Limits and tolerance within the REST request's ranges (one definition), the motion
    bounded before planning (a 1e-6 mm/s feed limit ended in a 175 GiB allocation)."""
    out = tmp_path / "r.json"
    base = ["optimize", two_cuts, "--out", out]
    _usage_error([*base, "--tolerance", "1e-9"], "--tolerance", "[0.0001, 10]")
    stderr = _usage_error([*base, "--tolerance", "inf"], "error: --tolerance: ")
    assert "tolerance_mm" not in stderr
    limits = tmp_path / "lim.json"
    for text, field in (('{"feed_max_mm_s": 1e-6}', "feed_max_mm_s"),
                        ('{"feed_max_mm_s": NaN}', "feed_max_mm_s"),
                        ('{"all": {"a_max_mm_s2": 1e-3}}', "all.a_max_mm_s2")):
        limits.write_text(text)
        _usage_error([*base, "--tolerance", "0.1", "--machine-limits", limits],
                     f"error: {limits}: {field}: ")
    limits.write_text('{"feed_max_mm_s": 0.01}')  # 54 mm at 0.01 mm/s: 5398 s of motion
    _usage_error([*base, "--tolerance", "0.1", "--machine-limits", limits],
                 "5398 s of motion", "--max-motion")
    _usage_error([*base, "--tolerance", "0.1", "--max-motion", "0.001"], "--max-motion")
    _usage_error([*base, "--tolerance", "0.1", "--export-anyway"], "--export-anyway")
    assert not out.exists()


def test_programmed_feed_caps_each_segment_at_its_f_word(tmp_path):
    path = tmp_path / "slow.ngc"
    path.write_text("G21 G17\nG0 X100 Y100\nG1 X130 Y110 F600\nM2\n")  # 10 mm/s
    out = tmp_path / "r.json"
    for extra in ([], ["--programmed-feed"]):
        result = _run(["optimize", path, "--tolerance", "0.05", "--out", out, *extra])
        assert result.exit_code == 0, result.output
        seg = json.loads(out.read_text())["segments"][0]
        feed = np.asarray(seg["profile"]["feed_mm_s"])
        if not extra:
            assert feed.max() > 20.0 and seg["limits"]["feed_max_mm_s"] is None
    assert feed.max() <= 600.0 / 60.0 + 1e-6
    assert feed.max() >= 0.99 * 10.0
    assert seg["limits"]["feed_max_mm_s"] == pytest.approx(10.0)
    _usage_error(["optimize", path, "--tolerance", "0.05", "--out", out, "--programmed-feed",
                  "--max-motion", "1"], "--max-motion")  # 31.6 mm at 10 mm/s: 3.2 s


#: A slot of lines and tangent G3 arcs, cut after a plunge, retracted after.
SLOT = (Path(__file__).resolve().parents[1] / "data" / "slot.ngc").read_text()


def test_a_cutting_run_is_one_path_and_simulate_measures_the_program_as_written(tmp_path):
    """optimize joins the run (one result segment standing for the 4 blocks, with the budget
    split), simulate runs the planned path on the twin and measures the distance to the
    lines and arcs as written; predict leaves no file it was not asked for; --no-join
    plans the blocks from rest."""
    src = tmp_path / "slot.ngc"
    src.write_text(SLOT)
    out = tmp_path / "r.json"
    result = _run(["optimize", src, "--tolerance", "0.05", "--out", out,
                   "--plot", tmp_path / "plots"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["n_segments"] == 1 and "segments" not in summary
    assert Path(summary["plot"]).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert summary["path_deviation_mm"] > 0
    assert summary["max_budget_used_mm"] <= 0.05
    seg = json.loads(out.read_text())["segments"][0]
    assert seg["path"]["source_segments"] == [0, 4]
    sim = _run(["simulate", src, "--profile", out])
    assert sim.exit_code == 0, sim.output
    twin = json.loads(sim.stdout)
    assert 0 < twin["max_contour_error_mm"] <= 0.05
    assert "max_contour_error_to_planned_path_mm" in twin
    before = set(tmp_path.rglob("*"))
    pred = _run(["predict", src, "--profile", out])
    assert pred.exit_code == 0, pred.output
    assert json.loads(pred.stdout)["out"] is None and set(tmp_path.rglob("*")) == before
    blocks = _run(["optimize", src, "--tolerance", "0.05", "--out", out, "--no-join"])
    assert blocks.exit_code == 0, blocks.output
    assert json.loads(blocks.stdout)["n_segments"] == 4
    assert json.loads(blocks.stdout)["cycle_time_s"] > summary["cycle_time_s"]
    _usage_error(["optimize", src, "--tolerance", "0.05", "--out", out, "--no-join",
                  "--path-tolerance", "0.01"], "--path-tolerance goes with --join")
    _usage_error(["optimize", src, "--tolerance", "0.05", "--out", out,
                  "--path-tolerance", "0.05"], "path tolerance must be")


def test_g52_export_from_the_cli_is_the_services_and_g93_with_it_is_refused(two_cuts, tmp_path):
    """--motion-mode g5.2 writes the cuts as G5.2 NURBS blocks (re-read: as many cuts' worth
    of NURBS segments, the source's Z moves kept); GET ...?format=gcode&motion_mode=g5.2
    writes the same text; with --feed-mode g93 it is a usage error naming the option."""
    from service import engine

    out, export = tmp_path / "r.json", tmp_path / "r.ngc"
    result = _run(["optimize", two_cuts, "--tolerance", "0.1", "--out", out,
                   "--format", "gcode", "--export", export, "--motion-mode", "g5.2"])
    assert result.exit_code == 0, result.output
    text = export.read_text()
    assert "G5.2" in text and "G5.3" in text and "G64 P0.001" in text
    back = load_toolpath(export)
    assert back.n_segments >= 2 and all(s.kind == "nurbs" for s in back.segments)
    source = load_toolpath(two_cuts)
    assert [(r.kind, r.end) for r in back.rapids] == [(r.kind, r.end) for r in source.rapids]
    request = {"toolpath": {"format": "gcode", "text": TWO_CUTS, "name": two_cuts.name}}
    assert engine.export_result(request, json.loads(out.read_text()), "gcode",
                                motion_mode="g5.2") == text
    _usage_error(["optimize", two_cuts, "--tolerance", "0.1", "--out", out, "--format",
                  "gcode", "--export", export, "--motion-mode", "g5.2", "--feed-mode", "g93"],
                 "--motion-mode", "G93")
