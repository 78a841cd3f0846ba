"""Command line: identify, simulate, plot, train, predict (real files, real twin)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from models.traces import read_trace
from service.cli import app

TOOLPATHS = Path(__file__).resolve().parents[1] / "data" / "linuxcnc"
runner = CliRunner()


def _ok(args: list[str]) -> dict:
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output + repr(result.exception)
    return json.loads(result.stdout)


def _fails(args: list[str], *needles: str) -> str:
    result = runner.invoke(app, args)
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output
    for needle in needles:
        assert needle in result.stderr, result.stderr
    return result.stderr


@pytest.fixture(scope="module")
def short_trace(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("id") / "trace.parquet"
    summary = _ok(["identify", "--out", str(out), "--samples", "24000", "--seed", "2"])
    assert summary["samples"] == 24000
    return out


def test_identify_writes_a_readable_trace(short_trace):
    trace = read_trace(short_trace)
    assert trace.n_samples == 24000
    assert trace.sample_period_s == pytest.approx(250e-6)
    assert np.abs(trace.ex_mm).max() > 0.05  # the run really moved the axes


def test_identify_with_machine_override(tmp_path):
    machine = tmp_path / "machine.json"
    machine.write_text(json.dumps({"x": {"not_a_parameter": 1}}))
    _fails(["identify", "--out", str(tmp_path / "t.parquet"), "--samples", "2000",
            "--machine", str(machine)], "not_a_parameter")


def _triangle_feed_profile(path: Path, tmp_path: Path, peak_mm_s: float) -> Path:
    """A feed table rising to ``peak_mm_s`` at mid-length of the first segment, saved."""
    from optimizer.toolpath.formats import load_toolpath

    length = load_toolpath(path).segments[0].curve.length
    prof = tmp_path / "profile.json"
    prof.write_text(json.dumps({"feed_table": {"s_mm": [0.0, length / 2, length],
                                               "feed_mm_s": [0.0, peak_mm_s, 0.0]}}))
    return prof


def test_simulate_feed_table_profile_and_write_trace(tmp_path):
    path = TOOLPATHS / "g5_nurbs-xy.ngc"
    prof = _triangle_feed_profile(path, tmp_path, 20.0)
    out = tmp_path / "run.parquet"
    summary = _ok(["simulate", str(path), "--profile", str(prof), "--out", str(out)])
    assert 0.0 < summary["max_contour_error_mm"] < 0.05
    assert summary["rms_contour_error_mm"] <= summary["max_contour_error_mm"]
    assert set(summary["max_following_error_mm"]) == {"x", "y"}
    assert read_trace(out).n_samples == summary["samples"]


def test_simulate_bad_inputs(tmp_path):
    path = TOOLPATHS / "g5_nurbs-xy.ngc"
    prof = tmp_path / "p.json"
    prof.write_text('{"sample_period_s": 0.00025, "s_mm": [0, 1, 1e9]}')
    _fails(["simulate", str(path), "--profile", str(prof)], "segment is")
    _fails(["simulate", str(path), "--profile", str(prof), "--segment", "7"],
           "segment 7 does not exist")
    _fails(["simulate", str(path), "--profile", str(tmp_path / "nope.json")], "not found")


def test_plot_from_trace(short_trace, tmp_path):
    written = _ok(["plot", "all", "--trace", str(short_trace), "--out", str(tmp_path)])["written"]
    names = sorted(Path(p).name for p in written)
    assert names == ["fig05_friction_map.png", "fig06_cogging.png",
                     "fig09_identification_path.png", "fig10_velocity_demand.png",
                     "fig11_following_errors.png"]
    for p in written:
        assert Path(p).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert Path(p).stat().st_size > 10_000


def test_train_rejects_a_bad_trace(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("t_s,x_ref_mm,y_ref_mm,x_mm\n0,0,0,0\n")
    _fails(["train", str(bad), "--out", str(tmp_path / "m")], "y_mm")


def test_train_rejects_a_too_short_trace(tmp_path):
    from models.traces import Trace, write_trace

    t = np.arange(5000) * 250e-6
    trace = Trace(t_s=t, x_ref_mm=np.sin(t), y_ref_mm=np.cos(t), x_mm=np.sin(t), y_mm=np.cos(t))
    path = write_trace(trace, tmp_path / "short.parquet")
    _fails(["train", str(path), "--out", str(tmp_path / "m")], "too short to train")


def test_predict_with_the_shipped_model_and_bad_model_dirs(tmp_path):
    path = TOOLPATHS / "g5_nurbs-xy.ngc"
    prof = _triangle_feed_profile(path, tmp_path, 30.0)
    out = tmp_path / "errors.csv"
    summary = _ok(["predict", str(path), "--profile", str(prof), "--out", str(out)])
    assert summary["model"] == "default"
    assert 0.0 < summary["max_contour_error_mm"] < 0.05
    rows = out.read_text().splitlines()
    assert rows[0].replace('"', "") == "t_s,ex_mm,ey_mm,contour_mm"
    assert len(rows) == summary["samples"] + 1
    _fails(["predict", str(path), "--profile", str(prof), "--model", str(tmp_path / "none")],
           "none")
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "card.json").write_text("{not json")
    _fails(["predict", str(path), "--profile", str(prof), "--model", str(broken)], "card.json")


def test_train_writes_a_loadable_model(short_trace, tmp_path):
    from models.artifacts import load_model

    out = tmp_path / "mymachine"
    report = _ok(["train", str(short_trace), "--out", str(out), "--epochs", "3",
                  "--no-progress"])
    assert report["n_train"] == 12000 and report["n_validation"] == 12000
    for axis in ("x", "y"):
        assert report["narx_free_run_mse_mm2"][axis] < 1e-3
        assert report["arx_free_run_mse_mm2"][axis] > 0.0
    model = load_model(out)
    assert model.card["name"] == "mymachine"
    assert model.card["axes"]["x"]["metrics"]["free_run_max_abs_error_mm"] > 0.0
    # identify's Parquet carries the machine; the card records it, and a calibrated margin
    from models.twin import MachineParams

    fingerprint = MachineParams.default().fingerprint()
    assert read_trace(short_trace).machine_fingerprint == fingerprint
    assert model.card["training_data"]["machine_fingerprint"] == fingerprint
    assert report["machine_fingerprint"] == fingerprint
    # 12 windows of 0.25 s are too few for coverage 0.99 (99 needed): said, no calibration
    assert "calibration" not in model.card and report["calibration"]["margin_mm"] is None
    result = runner.invoke(app, ["train", str(short_trace), "--out", str(tmp_path / "m2"),
                                 "--epochs", "1", "--no-progress", "--coverage", "0.9"])
    assert result.exit_code == 0, result.output
    cal = load_model(tmp_path / "m2").card["calibration"]
    assert cal["method"] == "split-conformal" and cal["coverage"] == 0.9
    assert cal["n_calibration"] == 12 and cal["margin_mm"] > 0
    assert "no calibrated margin" not in result.stderr


def test_optimize_writes_a_plot_of_the_result(tmp_path):
    """``optimize --plot``: one PNG of the result, the profile run on the twin for it."""
    from matplotlib.image import imread

    path = TOOLPATHS / "g5_leto-xy.ngc"
    summary = _ok(["optimize", str(path), "--tolerance", "0.05", "--out",
                   str(tmp_path / "r.json"), "--plot", str(tmp_path / "plots")])
    png = Path(summary["plot"])
    assert png == tmp_path / "plots" / "g5_leto-xy_0.05mm.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert imread(png).shape[:2] == (1320, 1440)
    assert png.stat().st_size > 50_000


def test_optimize_plot_runs_the_twin_of_the_machine_given(tmp_path):
    """``--machine`` is the twin of the figure: twice the static friction of X draws another
    twin curve (the same result, another PNG); without ``--plot`` it only warns that the
    model was trained on another machine; a bad file is a usage error naming the field,
    before any solve."""
    path = TOOLPATHS / "g5_leto-xy.ngc"
    machine = tmp_path / "m.json"
    machine.write_text(json.dumps({"x": {"static_friction_a": 1.2}}))
    pngs = []
    for extra, folder in (([], "default"), (["--machine", str(machine)], "heavier")):
        summary = _ok(["optimize", str(path), "--tolerance", "0.1", "--out",
                       str(tmp_path / f"{folder}.json"), "--plot", str(tmp_path / folder),
                       *extra])
        pngs.append(Path(summary["plot"]).read_bytes())
    profiles = [json.loads((tmp_path / f"{f}.json").read_text())["segments"][0]["profile"]
                for f in ("default", "heavier")]
    assert profiles[0] == profiles[1]
    assert pngs[0] != pngs[1]
    # without --plot, --machine is the machine the program is for: a warning, no figure
    result = runner.invoke(app, ["optimize", str(path), "--tolerance", "0.1", "--out",
                                 str(tmp_path / "w.json"), "--machine", str(machine)])
    assert result.exit_code == 0, result.output
    assert "warning: the model 'default' was trained on machine" in result.stderr
    assert "plot" not in json.loads(result.stdout)
    machine.write_text(json.dumps({"x": {"static_friction_a": -1}}))
    _fails(["optimize", str(path), "--tolerance", "0.1", "--out", str(tmp_path / "r.json"),
            "--plot", str(tmp_path / "bad"), "--machine", str(machine)],
           "x.static_friction_a")
    assert not (tmp_path / "r.json").exists()


#: Three short cutting segments (two lines and an arc) with retracts between them.
THREE_CUTS = ("G21 G90 G17\nG0 Z5\nG0 X100 Y100\nG1 Z-1 F100\nG1 X130 Y110 F1200\n"
              "G0 Z5\nG0 X150 Y110\nG1 Z-1 F100\nG1 X170 Y120\nG2 X190 Y120 I10 J0\nG0 Z5\nM2\n")


@pytest.fixture
def three_cuts(tmp_path) -> tuple[Path, Path]:
    """The toolpath and a whole result file of it: a feed table per segment."""
    from optimizer.planning.profile import profile_from_feed_table
    from optimizer.toolpath.formats import load_toolpath

    path = tmp_path / "three.ngc"
    path.write_text(THREE_CUTS)
    segments = []
    for k, seg in enumerate(load_toolpath(path).segments):
        L = seg.curve.length
        prof = profile_from_feed_table(np.array([0.0, L / 2, L]),
                                       np.array([0.0, 10.0 + 5.0 * k, 0.0]))
        segments.append({"index": k, "profile": prof.to_dict()})
    result = tmp_path / "result.json"
    result.write_text(json.dumps({"status": "ok", "segments": segments}))
    return path, result


def test_simulate_a_whole_result_runs_every_segment(three_cuts, tmp_path):
    """A multi-segment result ran segment 0 only, and did not say so."""
    path, result = three_cuts
    whole = _ok(["simulate", str(path), "--profile", str(result), "--out",
                 str(tmp_path / "t.parquet")])
    assert whole["n_segments"] == 3 and [s["segment"] for s in whole["segments"]] == [0, 1, 2]
    singles = [_ok(["simulate", str(path), "--profile", str(result), "--segment", str(k)])
               for k in range(3)]
    for one, entry in zip(singles, whole["segments"], strict=True):
        assert one["max_contour_error_mm"] == entry["max_contour_error_mm"]
        assert one["samples"] == entry["samples"]
    assert whole["max_contour_error_mm"] == max(s["max_contour_error_mm"] for s in singles)
    assert whole["duration_s"] == pytest.approx(sum(s["duration_s"] for s in singles))
    assert whole["samples"] == sum(s["samples"] for s in singles)
    for k in range(3):
        assert read_trace(tmp_path / f"t.seg{k}.parquet").n_samples == singles[k]["samples"]


def test_a_bare_profile_on_several_segments_needs_the_segment(three_cuts, tmp_path):
    path, result = three_cuts
    bare = tmp_path / "bare.json"
    bare.write_text(json.dumps(json.loads(result.read_text())["segments"][1]["profile"]))
    for command in ("simulate", "predict"):
        _fails([command, str(path), "--profile", str(bare)], "--segment", "3 cutting segments")
        _fails([command, str(path), "--profile", str(result), "--segment", "5"], "segment 5")
    assert _ok(["simulate", str(path), "--profile", str(bare), "--segment", "1"])["segment"] == 1
    other = tmp_path / "other.ngc"
    other.write_text("G21\nG0 X0 Y0\nG1 X10 Y0 F600\nG1 X10 Y10\nM2\n")
    _fails(["simulate", str(other), "--profile", str(result)],
           "the result has 3 segment(s) but", "--segment")


def test_predict_a_whole_result_and_its_limits(three_cuts, tmp_path):
    path, result = three_cuts
    out = tmp_path / "e.csv"
    whole = _ok(["predict", str(path), "--profile", str(result), "--out", str(out)])
    assert whole["n_segments"] == 3 and len(whole["segments"]) == 3
    assert whole["within_limits"] is True and whole["warnings"] == []
    assert whole["max_contour_error_mm"] == max(
        s["max_contour_error_mm"] for s in whole["segments"])
    report = whole["segments"][2]["limits"]
    assert report["within_limits"] and 0.0 < report["max_limit_ratio"] <= 1.0
    assert report["limit"] in ("velocity", "acceleration", "jerk")
    rows = out.read_text().splitlines()
    assert rows[0].replace('"', "") == "segment,t_s,ex_mm,ey_mm,contour_mm"
    assert len(rows) == 1 + whole["samples"]


def test_predict_says_when_a_profile_is_beyond_the_limits(tmp_path):
    """100 mm in one sample (ex -650 mm predicted) was reported without a word."""
    path = tmp_path / "line.ngc"
    path.write_text("G21 G17\nG0 X0 Y0\nG1 X100 Y0 F3000\nM2\n")
    prof = tmp_path / "jump.json"
    prof.write_text('{"s_mm": [0, 0, 100, 100]}')
    result = runner.invoke(app, ["predict", str(path), "--profile", str(prof), "--out",
                                 str(tmp_path / "e.csv")])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["within_limits"] is False
    report = summary["limits"]
    assert report["max_limit_ratio"] > 1e6 and report["at_s_mm"] == 100.0
    assert report["reached"]["v_max_mm_s"][0] == pytest.approx(100.0 / 250e-6)
    assert "outside anything the model was trained on" in result.stderr
    assert summary["warnings"] == [result.stderr.strip().removeprefix("warning: ")]


@pytest.mark.parametrize("command", ["predict", "simulate"])
def test_profiles_at_another_period_or_with_unknown_keys_are_refused(tmp_path, command):
    """The model and the twin work at 250 us: a 10 ms feed table gave 0.1757 mm predicted
    instead of 0.0324 mm (the twin 9.455 mm)."""
    path = TOOLPATHS / "g5_nurbs-xy.ngc"
    prof = tmp_path / "p.json"
    prof.write_text(json.dumps({"sample_period_s": 0.01, "feed_table": {
        "s_mm": [0.0, 2.0, 4.0], "feed_mm_s": [0.0, 10.0, 0.0]}}))
    _fails([command, str(path), "--profile", str(prof)],
           f"{prof}: sample_period_s: is 0.01 s, but the ", "works at 0.00025 s")
    prof.write_text('{"sample_period_s": 0.01, "s_mm": [0, 1, 2]}')
    _fails([command, str(path), "--profile", str(prof)], "sample_period_s", "0.01 s",
           "0.00025 s")
    prof.write_text('{"s_mm": [0, 1, 2], "extra": 1}')
    _fails([command, str(path), "--profile", str(prof)], f"{prof}: extra: unknown key")
    prof.write_text(json.dumps({"sample_period_s": 0.00025, "feed_table": {
        "s_mm": [0.0, 2.0, 4.0], "feed_mm_s": [0.0, 10.0, 0.0]}}))
    _ok([command, str(path), "--profile", str(prof)] + (
        ["--out", str(tmp_path / "e.csv")] if command == "predict" else []))
    prof.write_text('{"s_mm": [0, 1, 20]}')
    _fails([command, str(path), "--profile", str(prof)],
           f"{prof}: segment 0: s_mm spans [0, 20] mm but the segment is")


def test_rest_predict_reads_at_the_models_period_and_reports_the_limits():
    """``POST /v1/predict`` goes through service.engine.predict: the same checks."""
    from models.errors import ContourfeedError
    from service import engine

    toolpath = {"format": "gcode", "text": "G21 G17\nG0 X0 Y0\nG1 X100 Y0 F3000\nM2\n"}
    with pytest.raises(ContourfeedError) as err:
        engine.predict({"toolpath": toolpath, "profiles": [
            {"sample_period_s": 0.01, "feed_table": {"s_mm": [0, 50, 100],
                                                     "feed_mm_s": [0, 200, 0]}}]})
    assert err.value.field == "sample_period_s" and err.value.file == "profiles[0]"
    assert "0.01 s" in err.value.message and "0.00025 s" in err.value.message
    answer = engine.predict({"toolpath": toolpath, "profiles": [
        {"sample_period_s": 0.00025, "s_mm": [0, 0, 100, 100]}]})
    assert answer["within_limits"] is False and len(answer["warnings"]) == 1
    assert answer["segments"][0]["limits"]["max_limit_ratio"] > 1e6
