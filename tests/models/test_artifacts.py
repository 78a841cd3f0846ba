"""Model artifacts: safetensors + card round trip, validation on load, registry, shipped default."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from safetensors.numpy import load_file, save_file

from models.artifacts import (
    DEFAULT_MODEL_DIR,
    MachineModel,
    get_model,
    list_models,
    load_model,
    training_data_sha256,
)
from models.errors import ModelFileError
from models.linear_arx import ArxRegressor
from models.narx import NarxRegressor
from models.twin import MachineParams


def narx(seed: int, arch=((0, 1, 2, 3, 4), (1, 2, 3, 4), 6)) -> NarxRegressor:
    rng = np.random.default_rng(seed)
    reg = NarxRegressor(*arch, progress=False, random_state=seed)
    reg.set_weights(rng.normal(size=reg.n_params) * 0.5, 3.0, 400.0, 0.01, 0.5)
    reg.metrics_ = {"free_run_mse_mm2": 1e-4 * (seed + 1)}
    return reg


@pytest.fixture()
def saved(tmp_path: Path) -> Path:
    model = MachineModel.from_regressors(narx(1), narx(2, ((1, 2, 3), (1, 2), 4)), name="t",
                                         training_data_sha256="ab" * 32,
                                         training_data={"n_samples": 100})
    return model.save(tmp_path / "m")


def test_round_trip_is_exact(saved: Path) -> None:
    m = load_model(saved)
    assert sorted(p.name for p in saved.iterdir()) == ["card.json", "x.safetensors",
                                                       "y.safetensors"]
    x0, y0 = narx(1), narx(2, ((1, 2, 3), (1, 2), 4))
    u = np.random.default_rng(0).normal(size=2000).cumsum()
    np.testing.assert_array_equal(m.x.simulate(u), x0.simulate(u))
    np.testing.assert_array_equal(m.y.simulate(u), y0.simulate(u))
    assert m.y.input_delays == (1, 2, 3) and m.y.hidden_size == 4
    card = m.card
    assert card["kind"] == "narx" and card["sample_period_s"] == 250e-6
    assert card["training_data"]["sha256"] == "ab" * 32
    assert card["axes"]["x"]["normalization"]["u_std_mm_s"] == 400.0
    assert {"numpy", "torch", "safetensors", "python"} <= set(card["versions"])
    assert m.validation_mse_mm2 == pytest.approx({"x": 2e-4, "y": 3e-4})


def test_weights_are_safetensors_not_pickle(saved: Path) -> None:
    raw = (saved / "x.safetensors").read_bytes()
    header_len = int.from_bytes(raw[:8], "little")
    header = json.loads(raw[8 : 8 + header_len])
    assert header["net.0.weight"]["dtype"] == "F64"
    assert b"\x80\x04" not in raw[:2]  # no pickle protocol marker
    assert set(load_file(str(saved / "x.safetensors"))) == {"net.0.weight", "net.0.bias",
                                                            "net.2.weight", "net.2.bias"}


def _edit_card(path: Path, fn) -> None:
    card = json.loads((path / "card.json").read_text())
    fn(card)
    (path / "card.json").write_text(json.dumps(card))


def _rewrite_weights(path: Path, axis: str, fn) -> None:
    """Change a weights file and re-sign it in the card, so the content checks are reached."""
    f = path / f"{axis}.safetensors"
    tensors = load_file(str(f))
    fn(tensors)
    save_file(tensors, str(f))
    import hashlib

    digest = hashlib.sha256(f.read_bytes()).hexdigest()
    _edit_card(path, lambda c: c["axes"][axis].__setitem__("sha256", digest))


def test_unknown_kind(saved: Path) -> None:
    _edit_card(saved, lambda c: c.__setitem__("kind", "lstm"))
    with pytest.raises(ModelFileError, match="unknown model kind 'lstm'") as exc:
        load_model(saved)
    assert exc.value.field == "kind" and exc.value.file.endswith("card.json")


def test_missing_files(saved: Path, tmp_path: Path) -> None:
    (saved / "y.safetensors").unlink()
    with pytest.raises(ModelFileError, match="weights file is missing") as exc:
        load_model(saved)
    assert exc.value.file.endswith("y.safetensors")
    with pytest.raises(ModelFileError, match="directory not found"):
        load_model(tmp_path / "nope")
    (saved / "card.json").unlink()
    with pytest.raises(ModelFileError, match="card.json is missing"):
        load_model(saved)


def test_hash_mismatch(saved: Path) -> None:
    f = saved / "x.safetensors"
    raw = bytearray(f.read_bytes())
    raw[-1] ^= 0x01  # flip one bit of the last weight
    f.write_bytes(bytes(raw))
    with pytest.raises(ModelFileError, match="sha256 of the weights does not match") as exc:
        load_model(saved)
    assert exc.value.file.endswith("x.safetensors") and exc.value.field == "sha256"


def test_wrong_shape_and_nan(saved: Path) -> None:
    _rewrite_weights(saved, "x", lambda t: t.__setitem__("net.0.weight", np.zeros((6, 8))))
    with pytest.raises(ModelFileError, match=r"shape \(6, 8\), expected \(6, 9\)") as exc:
        load_model(saved)
    assert exc.value.field == "net.0.weight"
    _rewrite_weights(saved, "x", lambda t: t.__setitem__("net.0.weight", np.full((6, 9), np.nan)))
    with pytest.raises(ModelFileError, match="NaN") as exc:
        load_model(saved)
    assert exc.value.field == "net.0.weight"
    def drop_bias(t: dict) -> None:
        t["net.0.weight"] = np.zeros((6, 9))
        del t["net.2.bias"]

    _rewrite_weights(saved, "x", drop_bias)
    with pytest.raises(ModelFileError, match="tensor missing") as exc:
        load_model(saved)
    assert exc.value.field == "net.2.bias"


def test_bad_card_fields(saved: Path) -> None:
    good = (saved / "card.json").read_text()
    (saved / "card.json").write_text(good[:-40])
    with pytest.raises(ModelFileError, match="invalid JSON") as exc:
        load_model(saved)
    assert exc.value.line is not None
    (saved / "card.json").write_text(good)
    _edit_card(saved, lambda c: c["axes"]["y"]["normalization"].__setitem__("y_std_mm", 0.0))
    with pytest.raises(ModelFileError, match="std > 0") as exc:
        load_model(saved)
    assert exc.value.field == "axes.y.normalization.y_std_mm"
    (saved / "card.json").write_text(good)
    _edit_card(saved, lambda c: c["axes"]["x"].__setitem__("feedback_delays", [0, 1]))
    with pytest.raises(ModelFileError) as exc:
        load_model(saved)
    assert exc.value.field == "axes.x.feedback_delays"
    (saved / "card.json").write_text(good)
    _edit_card(saved, lambda c: c.__setitem__("format", "something-else"))
    with pytest.raises(ModelFileError, match="not a contourfeed model card"):
        load_model(saved)


def test_linear_arx_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(4)
    u = rng.normal(size=3000).cumsum()
    y = np.convolve(u, np.full(8, 1e-3))[:3000] + 1e-4 * rng.normal(size=3000)
    a = ArxRegressor().fit(u, y)
    m = MachineModel.from_regressors(a, ArxRegressor().fit(u, 2 * y)).save(tmp_path / "arx")
    back = load_model(m)
    assert back.kind == "linear_arx"
    np.testing.assert_array_equal(back.x.simulate(u), a.simulate(u))


def test_registry(tmp_path: Path, saved: Path) -> None:
    reg = tmp_path / "registry"
    reg.mkdir()
    shutil.copytree(saved, reg / "alpha")
    (reg / "not_a_model").mkdir()
    assert list_models(reg) == ["alpha"]
    assert get_model("alpha", reg).card["name"] == "t"
    with pytest.raises(ModelFileError, match="no model named 'beta'.*alpha"):
        get_model("beta", reg)


def test_training_data_hash_ignores_last_bits_only() -> None:
    rng = np.random.default_rng(5)
    u, e = rng.normal(size=1000) * 500, rng.normal(size=1000) * 0.5
    h = training_data_sha256(u, e, u, e)
    assert training_data_sha256(u * (1 + 1e-13), e + 1e-13, u, e) == h
    assert training_data_sha256(u, e + 1e-3, u, e) != h
    assert training_data_sha256(u, e, u + 1.0, e) != h
    assert training_data_sha256(u, e, u[:-1], e[:-1]) != h
    assert len(h) == 64


def test_shipped_default_model_loads() -> None:
    assert "default" in list_models()
    m = get_model("default")
    assert m.card["kind"] == "narx"
    assert m.card["training_data"]["n_samples"] == 455_559
    for ax in "xy":
        reg = m.axes[ax]
        assert reg.n_params == 67
        assert m.card["axes"][ax]["metrics"]["free_run_mse_mm2"] < {"x": 6.59e-4,
                                                                     "y": 4.75e-4}[ax]
    assert DEFAULT_MODEL_DIR.name == "default"


def test_shipped_excitation_reference_is_the_one_the_model_was_trained_on() -> None:
    """The default model's commands are a shipped file (models.excitation_reference), not
    recomputed: its hash, over the integer nanometre columns, is the same on every machine."""
    from models.excitation_reference import read_reference

    ref = read_reference()
    card = get_model("default").card
    assert ref.n_samples == card["training_data"]["n_samples"] == 455_559
    assert ref.sample_period_s == 250e-6
    assert card["training_data"]["excitation_sha256"] == ref.sha256
    assert card["training_data"]["machine_fingerprint"] == MachineParams.default().fingerprint()


@pytest.mark.slow
def test_shipped_default_model_matches_default_twin() -> None:
    """Fails when the twin or the shipped excitation changed since the default model was trained.

    What is compared, and why it holds on any x86-64 or arm64 machine: the
    commands are the shipped reference (integers, exact); the twin's answer to
    them is bit-reproducible, because its kernel uses no libm function and no
    fastmath (models.twin.detmath: exp, log, pow, sin from IEEE-exact operations
    in a fixed order; Gaussian noise by Box-Muller on the PCG64 stream) and the
    two axes run independently (no threaded reduction). The velocity demand and
    following error are elementwise differences, exact too. So the card's
    training-data hash (velocity to 0.1 mm/s, error to 1e-4 mm) must match
    exactly; tests/models/test_twin_reproducible.py checks the same bits with
    the kernel compiled for a generic CPU and run as plain Python. The trained
    weights are not compared: torch training is not bit-reproducible across CPUs.

    Regenerating costs about 6 s of CPU. On failure: retrain with
    ``python bench/bench_narx.py --save models/registry/default``.
    """
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
    from narx_data import default_identification_signals

    sig = default_identification_signals()
    card = get_model("default").card
    assert card["training_data"]["excitation_sha256"] == sig.excitation_sha256
    assert card["training_data"]["sha256"] == sig.sha256, (
        "the shipped model was trained on other data than the default twin produces now: "
        "retrain it with `python bench/bench_narx.py --save models/registry/default`")
    cal = card["calibration"]
    assert cal["method"] == "split-conformal" and cal["coverage"] == 0.99
    assert cal["n_calibration"] >= 99 and 0.0 < cal["margin_mm"] < 0.01
