"""MachineParams: defaults, JSON round trip, subset overrides, errors naming the field."""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import numpy as np
import pytest

from models.errors import MachineParamsError
from models.twin import AxisParams, MachineParams

DEFAULT = MachineParams.default()


def test_default_axes_differ_and_params_are_frozen() -> None:
    assert DEFAULT.x != DEFAULT.y
    assert DEFAULT.x.moving_mass_kg == 3.61 and DEFAULT.x.force_constant_n_per_a == 39.0
    assert DEFAULT.command_period_s == 250e-6
    assert DEFAULT.servo_period_s == pytest.approx(62.5e-6)
    with pytest.raises(dataclasses.FrozenInstanceError):
        DEFAULT.x.static_friction_a = 1.0  # type: ignore[misc]


def test_every_axis_field_is_documented_and_names_a_unit_or_is_dimensionless() -> None:
    units = ("_kg", "_a", "_n", "_n_per_a", "_mm_s", "_a_per_m_s", "_mm", "_rad", "_hz", "_1_s",
             "_s")
    dimensionless = {"stribeck_exponent", "viscous_knee_exponent", "friction_asymmetry",
                     "cogging_comp_gain", "velocity_feedforward", "acceleration_feedforward",
                     "friction_stroke_variation", "frame_damping_ratio"}
    for name, doc in AxisParams.field_docs().items():
        assert doc and doc[0].isupper(), name
        assert name in dimensionless or name.endswith(units), name


def test_json_round_trip_is_exact(tmp_path: Path) -> None:
    path = tmp_path / "machine.json"
    DEFAULT.to_json(path)
    assert MachineParams.from_json(path) == DEFAULT
    assert MachineParams.from_json(json.loads(path.read_text())) == DEFAULT
    assert MachineParams.from_json(DEFAULT.to_dict(), base=MachineParams()) == DEFAULT


def test_subset_override_keeps_everything_else() -> None:
    p = MachineParams.from_json({"x": {"static_friction_a": 0.6}, "servo_substeps": 8})
    assert p.x.static_friction_a == 0.6
    assert p.servo_substeps == 8
    assert p.y == DEFAULT.y
    assert dataclasses.replace(p.x, static_friction_a=DEFAULT.x.static_friction_a) == DEFAULT.x
    # on a custom base
    base = MachineParams.from_json({"y": {"coulomb_friction_a": 0.2}})
    q = MachineParams.from_json({"x": {"cogging_amplitude_a": 0.0}}, base=base)
    assert q.y.coulomb_friction_a == 0.2 and q.x.cogging_amplitude_a == 0.0


def test_fingerprint_is_stable_and_tracks_every_value() -> None:
    fp = DEFAULT.fingerprint()
    assert re.fullmatch(r"[0-9a-f]{16}", fp)
    assert MachineParams.default().fingerprint() == fp
    assert MachineParams.from_json(DEFAULT.to_dict()).fingerprint() == fp
    changed = MachineParams.from_json({"y": {"cogging_phase_rad": 1.1000001}})
    assert changed.fingerprint() != fp
    assert dataclasses.replace(DEFAULT, interpolation="hold").fingerprint() != fp


@pytest.mark.parametrize(
    ("data", "field", "message"),
    [
        ({"x": {"static_friction": 0.5}}, "x.static_friction", "unknown"),
        ({"z": {}}, "z", "unknown"),
        ({"gain": 1}, "gain", "unknown"),
        ({"x": {"moving_mass_kg": -1.0}}, "x.moving_mass_kg", "> 0"),
        ({"x": {"moving_mass_kg": "heavy"}}, "x.moving_mass_kg", "number"),
        ({"y": {"current_limit_a": True}}, "y.current_limit_a", "number"),
        ({"y": {"velocity_feedforward": 1.5}}, "y.velocity_feedforward", "<= 1"),
        ({"x": {"coulomb_friction_a": 0.9}}, "x.coulomb_friction_a", "static_friction_a"),
        ({"x": {"current_limit_a": 0.4}}, "x.current_limit_a", "never move"),
        ({"x": 3}, "x", "object"),
        ({"servo_substeps": 0}, "servo_substeps", "1..64"),
        ({"servo_substeps": 2.5}, "servo_substeps", "integer"),
        ({"command_period_s": -1.0}, "command_period_s", ">="),
        ({"interpolation": "cubic"}, "interpolation", "linear"),
    ],
)
def test_bad_values_name_the_field(data: dict, field: str, message: str) -> None:
    with pytest.raises(MachineParamsError) as info:
        MachineParams.from_json(data)
    assert info.value.field == field
    assert message in str(info.value)
    assert str(info.value).startswith(f"{field}: ")


def test_nan_is_rejected_by_the_constructor_too() -> None:
    with pytest.raises(MachineParamsError, match="finite") as info:
        AxisParams(stribeck_velocity_mm_s=float("nan"))
    assert info.value.field == "stribeck_velocity_mm_s"
    with pytest.raises(MachineParamsError):
        dataclasses.replace(DEFAULT.x, moving_mass_kg=0.0)


def test_file_errors_name_the_file_and_line(tmp_path: Path) -> None:
    missing = tmp_path / "nope.json"
    with pytest.raises(MachineParamsError, match="cannot read") as info:
        MachineParams.from_json(missing)
    assert info.value.file == str(missing)
    bad = tmp_path / "bad.json"
    bad.write_text('{\n  "x": {\n    "static_friction_a": 0.5,\n  }\n}\n')
    with pytest.raises(MachineParamsError, match="invalid JSON") as info:
        MachineParams.from_json(bad)
    assert info.value.file == str(bad) and info.value.line == 4
    wrong = tmp_path / "wrong.json"
    wrong.write_text('{"x": {"viscous_knee_mm_s": 0}}')
    with pytest.raises(MachineParamsError) as info:
        MachineParams.from_json(wrong)
    assert str(info.value).startswith(f"{wrong}: x.viscous_knee_mm_s: ")
    top = tmp_path / "list.json"
    top.write_text("[1, 2]")
    with pytest.raises(MachineParamsError, match="object"):
        MachineParams.from_json(top)
    binary = tmp_path / "latin1.json"
    binary.write_bytes('{"x": {"static_friction_a": 0.5}} # r\xe9glage'.encode("latin-1"))
    with pytest.raises(MachineParamsError, match="not a UTF-8 text .JSON. file: byte 37 is 0xe9"):
        MachineParams.from_json(binary)


def test_friction_curve_of_the_model() -> None:
    ax = DEFAULT.x
    v = np.array([-2000.0, -0.01, 0.01, 2000.0])
    f = ax.friction_current_a(v)
    np.testing.assert_allclose(f[1:3], [-ax.static_friction_a, ax.static_friction_a], rtol=1e-3)
    assert f[0] == -f[3]                          # X is symmetric
    y = DEFAULT.y
    assert y.friction_current_a(100.0) > -y.friction_current_a(-100.0)   # Y is not
    assert ax.friction_current_a(0.0) == 0.0
    assert ax.velocity_p_gain_a_per_mm_s == pytest.approx(
        2 * np.pi * 300.0 * 3.61 / 39.0 / 1000.0)
