"""A model that does not fit the machine is caught (issue 18): each case ends in a refusal,
a warning or a judged exit code, through the real command line and the REST engine."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from models.calibration import calibrate, trace_residual
from models.fit import fit_arx_model
from models.traces import Trace, write_trace
from models.twin import MachineParams, simulate_machine
from service.cli import app

TOOLPATHS = Path(__file__).resolve().parents[1] / "data" / "linuxcnc"
runner = CliRunner()
#: The heavy machine of the issue: 6 kg on the table, 0.8 A breakaway, 150 Hz velocity loop.
HEAVY = {"payload_kg": 6.0,
         "x": {"static_friction_a": 0.8, "velocity_loop_bandwidth_hz": 150.0},
         "y": {"static_friction_a": 0.8, "velocity_loop_bandwidth_hz": 150.0}}


def _run(args: list[str], code: int) -> tuple[dict, str]:
    result = runner.invoke(app, args)
    assert result.exit_code == code, result.output + repr(result.exception)
    assert "Traceback" not in result.output and "np.float64" not in result.output
    return (json.loads(result.stdout) if result.stdout.strip() else {}), result.stderr


@pytest.fixture(scope="module")
def commands() -> tuple[np.ndarray, np.ndarray]:
    from optimizer.excitation import identification_run

    sp = identification_run(60_000, seed=3).setpoints
    return sp.x_mm, sp.y_mm


def _trace(commands, params: MachineParams, seed: int) -> Trace:
    xr, yr = commands
    return Trace.from_run(xr, yr, simulate_machine(params, xr, yr, seed=seed))


@pytest.fixture(scope="module")
def calibrated_dir(commands, tmp_path_factory) -> Path:
    """ARX fitted on day 0 of the default machine, calibrated on days 1 and 2."""
    base = MachineParams.default()
    model = fit_arx_model(_trace(commands, base, 0), name="arx-cal")
    model.card["training_data"]["machine_fingerprint"] = base.fingerprint()
    scores, rms = [], []
    for seed in (1, 2):
        t = _trace(commands, base, seed)
        res = trace_residual(model, t.x_ref_mm, t.y_ref_mm, t.x_mm, t.y_mm, t.sample_period_s)
        scores.append(res.window_scores_mm)
        rms.append(res.rms_mm)
    model.card["calibration"] = calibrate(scores, residual_rms_mm=float(np.mean(rms)),
                                          sources=["days 1, 2"]).to_dict()
    return model.save(tmp_path_factory.mktemp("m") / "arx-cal")


@pytest.fixture(scope="module")
def model_1ms(commands, tmp_path_factory) -> tuple[Path, Path]:
    """A model trained on a 1 ms trace (every 4th command): a common CNC export rate."""
    t = _trace(commands, MachineParams.default(), 0)
    slow = Trace(t.t_s[::4], t.x_ref_mm[::4], t.y_ref_mm[::4], t.x_mm[::4], t.y_mm[::4])
    folder = tmp_path_factory.mktemp("m1ms")
    trace_path = write_trace(slow, folder / "trace_1ms.parquet")
    return fit_arx_model(slow, name="arx-1ms").save(folder / "arx-1ms"), trace_path


def test_a_1ms_model_is_refused_by_optimize_predict_and_rest(model_1ms, tmp_path):
    from models.errors import ContourfeedError
    from service import engine

    model_dir, _ = model_1ms
    path = TOOLPATHS / "g5_leto-xy.ngc"
    _, err = _run(["optimize", str(path), "--tolerance", "0.05", "--out",
                   str(tmp_path / "r.json"), "--model", str(model_dir)], 2)
    assert "1 ms" in err and "250 us" in err and "sample_period_s" in err
    assert not (tmp_path / "r.json").exists()
    prof = tmp_path / "p.json"
    prof.write_text('{"sample_period_s": 0.001, "s_mm": [0, 0.1, 0.2]}')
    _, err = _run(["predict", str(path), "--profile", str(prof), "--model", str(model_dir)], 2)
    assert "1 ms" in err and "250 us" in err
    toolpath = {"format": "gcode", "text": "G21 G17\nG0 X0 Y0\nG1 X100 Y0 F3000\nM2\n"}
    models_dir = model_dir.parent
    with pytest.raises(ContourfeedError, match="1 ms.*250 us") as exc:
        engine.optimize({"toolpath": toolpath, "tolerance_mm": 0.05, "model": "arx-1ms"},
                        models_dir)
    assert exc.value.field == "sample_period_s"
    with pytest.raises(ContourfeedError, match="1 ms.*250 us"):
        engine.predict({"toolpath": toolpath, "model": "arx-1ms", "profiles": [
            {"sample_period_s": 0.001, "s_mm": [0, 0.1, 0.2]}]}, models_dir)


def test_train_says_which_period_it_found(model_1ms, tmp_path):
    _, trace_path = model_1ms
    # 15,000 samples at 1 ms is also too short: the period is said first
    _, err = _run(["train", str(trace_path), "--out", str(tmp_path / "m"), "--no-progress"], 2)
    first = err.splitlines()[0]
    assert first.startswith("warning: trace") and "1000 us" in first
    assert "not the command period 250 us" in first and "refuse" in first
    assert "too short to train" in err


def test_simulate_tolerance_judges_the_run(tmp_path):
    path = TOOLPATHS / "g5_nurbs-xy.ngc"
    from optimizer.toolpath.formats import load_toolpath

    length = load_toolpath(path).segments[0].curve.length
    prof = tmp_path / "profile.json"
    prof.write_text(json.dumps({"feed_table": {"s_mm": [0.0, length / 2, length],
                                               "feed_mm_s": [0.0, 20.0, 0.0]}}))
    out, _ = _run(["simulate", str(path), "--profile", str(prof), "--tolerance", "1"], 0)
    assert out["within_tolerance"] is True and out["worst"]["excess_mm"] < 0
    worst = out["max_contour_error_mm"]
    tight = worst / 2
    out, err = _run(["simulate", str(path), "--profile", str(prof), "--tolerance",
                     f"{tight:.9f}"], 1)
    assert out["within_tolerance"] is False
    w = out["worst"]
    assert w["contour_error_mm"] == pytest.approx(worst)
    assert w["ratio"] == pytest.approx(worst / float(f"{tight:.9f}"))
    assert f"s = {w['at_s_mm']:.6g} mm" in err and "um over" in err
    _run(["simulate", str(path), "--profile", str(prof), "--tolerance", "-1"], 2)


def test_optimize_warns_when_the_machine_is_not_the_models(calibrated_dir, tmp_path):
    path = TOOLPATHS / "g5_leto-xy.ngc"
    heavy = tmp_path / "heavy.json"
    heavy.write_text(json.dumps(HEAVY))
    args = ["optimize", str(path), "--tolerance", "0.05", "--model", str(calibrated_dir)]
    out, err = _run(args + ["--out", str(tmp_path / "r.json"), "--machine", str(heavy)], 0)
    assert len(out["warnings"]) == 1 and "was trained on machine" in out["warnings"][0]
    assert err.strip().startswith("warning: ") and str(heavy) in err
    assert json.loads((tmp_path / "r.json").read_text())["warnings"] == out["warnings"]
    # the margin is the card's calibrated one, with its coverage
    card = json.loads((calibrated_dir / "card.json").read_text())
    assert out["margin"] == {"method": "split-conformal",
                             "margin_mm": card["calibration"]["margin_mm"], "coverage": 0.99}
    result = json.loads((tmp_path / "r.json").read_text())
    assert result["segments"] and all(
        s["margin_mm"] == card["calibration"]["margin_mm"] for s in result["segments"])
    same = tmp_path / "same.json"
    same.write_text("{}")
    out, err = _run(args + ["--out", str(tmp_path / "r2.json"), "--machine", str(same)], 0)
    assert "warnings" not in out and "warning" not in err


def test_check_model_accepts_another_day_and_refuses_a_changed_machine(
        calibrated_dir, commands, tmp_path):
    base = MachineParams.default()
    same = write_trace(_trace(commands, base, 7), tmp_path / "day7.parquet")
    out, err = _run(["check-model", str(same), "--model", str(calibrated_dir)], 0)
    assert out["verdict"] == "fits" and out["fits"] is True
    assert out["n_windows"] == 60 and out["n_exceeding"] <= out["allowed_exceeding"]
    assert err.startswith("the model fits")
    retuned = {"x": {"velocity_loop_bandwidth_hz": 150.0},
               "y": {"velocity_loop_bandwidth_hz": 150.0}}
    # (a payload alone moves this linear stand-in's residual by about 10 %: too little to
    # tell from another day; with the retuned loop it is refused)
    for change in (HEAVY, {"payload_kg": 6.0, **retuned}, retuned):
        changed = MachineParams.from_json(change)
        trace = write_trace(_trace(commands, changed, 7), tmp_path / "changed.parquet")
        out, err = _run(["check-model", str(trace), "--model", str(calibrated_dir)], 1)
        assert out["verdict"] == "does_not_fit", change
        assert out["trace_fingerprint"] == changed.fingerprint() != out["card_fingerprint"]
        assert "does not fit" in err and "um" in err


def test_rest_check_route_and_predict_judges_a_tolerance(calibrated_dir, commands, tmp_path,
                                                        settings):
    import shutil

    from fastapi.testclient import TestClient

    from service.app import create_app

    shutil.copytree(calibrated_dir, settings.models_dir / "arx-cal")
    day = write_trace(_trace(commands, MachineParams.default(), 8), tmp_path / "d8.parquet")
    retuned = {"x": {"velocity_loop_bandwidth_hz": 150.0},
               "y": {"velocity_loop_bandwidth_hz": 150.0}}
    heavy = write_trace(_trace(commands, MachineParams.from_json(retuned), 8),
                        tmp_path / "heavy.parquet")
    headers: dict[str, str] = {}
    with TestClient(create_app(settings)) as client:
        r = client.post("/v1/models/arx-cal/check", headers=headers,
                        files={"trace": ("d8.parquet", day.read_bytes())})
        assert r.status_code == 200, r.text
        assert r.json()["fits"] is True
        r = client.post("/v1/models/arx-cal/check", headers=headers,
                        files={"trace": ("heavy.parquet", heavy.read_bytes())})
        assert r.status_code == 200 and r.json()["verdict"] == "does_not_fit"
        r = client.post("/v1/models/arx-cal/check", headers=headers,
                        files={"trace": ("t.csv", b"t_s,x_ref_mm\n0,0\n")})
        assert r.status_code == 422 and "y_ref_mm" in r.text
        r = client.post("/v1/models/nope/check", headers=headers,
                        files={"trace": ("d8.parquet", day.read_bytes())})
        assert r.status_code == 404
        body = {"toolpath": {"format": "gcode",
                             "text": "G21 G17\nG0 X0 Y0\nG1 X100 Y60 F3000\nM2\n"},
                "model": "arx-cal", "tolerance_mm": 1e-4,
                "profiles": [{"feed_table": {"s_mm": [0.0, 58.0, 116.0],
                                             "feed_mm_s": [0.0, 500.0, 0.0]}}]}
        r = client.post("/v1/predict", headers=headers, json=body)
        assert r.status_code == 200, r.text
        answer = r.json()
        assert answer["within_tolerance"] is False
        assert answer["worst"]["contour_error_mm"] == pytest.approx(
            answer["max_contour_error_mm"])
        assert answer["worst"]["excess_mm"] > 0
