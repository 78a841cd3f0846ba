"""Parameters of the digital twin: one frozen, typed, documented structure.

:class:`AxisParams` describes one linear-motor axis (mechanics, friction,
cogging, drive and its cascade tuning, encoder); :class:`MachineParams` holds
the two axes and the drive timing. Every field carries its unit in its name.
Values are checked on construction (also through :func:`dataclasses.replace`),
so a bad value never reaches the numba kernels; a user's JSON file overriding
any subset is read with :meth:`MachineParams.from_json`.

The friction model, in amps of motor current (force = ``force_constant_n_per_a``
times current), for a sliding velocity ``v`` in mm/s and direction
``s = sign(v)``::

    I_f(v) = (1 + s*a) * [ I_c + (I_s - I_c) * exp(-(|v|/v_s)**delta)
                           + b * |v| / (1 + (|v|/v_k)**n)**(1/n) ] * s

with ``a = friction_asymmetry``, ``I_s = static_friction_a``, ``I_c =
coulomb_friction_a``, ``v_s = stribeck_velocity_mm_s``, ``delta =
stribeck_exponent``, ``b = viscous_friction_a_per_m_s / 1000`` (A per mm/s),
``v_k = viscous_knee_mm_s`` and ``n = viscous_knee_exponent``. The viscous part
is linear well below ``v_k`` and droops above it. At rest the friction is
set-valued: it holds any applied force in ``[-(1-a) I_s, (1+a) I_s]``.

What varies from run to run ("another day")
-------------------------------------------
A real machine is not the same machine every day, and a model that sees only
the velocity demand cannot see why. :meth:`MachineParams.day` draws, from the
run's seed, the state of the machine on that day; the ranges are parameters
of the machine JSON (zero turns a variation off):

* ``payload_max_kg`` (default 1.0 kg): the workpiece on the table, drawn
  uniform in ``[0, payload_max_kg]`` on top of the fixed ``payload_kg``
  (default 0: a fixture that stays), added to the moving mass
  of both axes (the table rides on Y, which rides on X). The drives keep the
  gains tuned for the empty carriage. 1 kg on the 3.61 kg carriage is a
  vise or fixture plate with a small aluminium part (28 % of the moving
  mass; the heavy machine of the tests, 6 kg, is far outside).
* ``friction_day_variation`` and ``viscous_day_variation`` (default 0.20):
  the breakaway/Coulomb level and the viscous slope of each axis are
  multiplied by factors drawn uniform in ``1 +/- 0.20``. Temperature and
  lubrication change guideway friction by tens of percent (Armstrong-
  Helouvry, Dupont, Canudas de Wit, "A survey of models, analysis tools and
  compensation methods for the control of machines with friction",
  Automatica 30(7), 1994); grease viscosity roughly halves per 15..20 K.
* ``friction_stroke_variation`` (per axis, default 0.10,
  ``friction_stroke_wavelength_mm`` 400): the friction level varies along
  the stroke as rail straightness and preload vary along a mounted rail
  (THK and HIWIN catalogues give the running-parallelism tolerance that
  causes it); the phase is drawn per day. Ours: 10 %.
* ``cable_force_n`` (per axis, default 2 N): the cable carrier (energy chain)
  pulls back towards mid-stroke, linearly in the distance, with this force at
  the ends of the travel; igus states push/pull forces of a few newton for
  small plastic chains. Not varied per day.
* ``stacked_friction_coefficient`` (default 0.003): Y rides on X, so Y's
  inertial force ``(m_y + payload) a_y`` loads X's guideways across their
  rails; with the rolling-friction coefficient of profile rail guides
  (0.002..0.003 in THK's LM Guide catalogue) it adds
  ``mu |F_y| / Kf_x`` of friction to X.
* ``frame_mode_hz``, ``frame_mass_kg``, ``frame_damping_ratio`` (per axis,
  defaults 45 Hz, 300 kg, 3 %): the motor's reaction force acts on the frame
  that carries the magnet track and the linear scale; its first mode moves
  the scale and shakes the carriage (machine-base modes of 20..100 Hz,
  Altintas, "Manufacturing Automation", ch. 3). Not varied per day.
* ``timing_jitter_s`` (default 1 us, standard deviation): the instant at
  which the drive takes over each position command moves against the
  interpolator's clock; EtherCAT distributed clocks keep it below 1 us
  (Beckhoff), a setup without them has tens of microseconds. Drawn per
  command.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from models.constants import COMMAND_PERIOD_S
from models.errors import MachineParamsError, not_utf8_message

__all__ = ["AxisParams", "INTERPOLATION_MODES", "MachineDay", "MachineParams"]

#: How the drive turns the 250 us position commands into its fast reference:
#: ``"linear"`` interpolates from the previous to the newest command over one
#: command period (CiA402 cyclic synchronous position with linear
#: interpolation, one period of delay); ``"hold"`` applies each command at once
#: and holds it.
INTERPOLATION_MODES: tuple[str, ...] = ("linear", "hold")


def _num(default: float, doc: str, lo: float | None = None, hi: float | None = None,
         lo_open: bool = False) -> Any:
    """A float field with its documentation and allowed range in the metadata."""
    return field(default=default, metadata={"doc": doc, "lo": lo, "hi": hi, "lo_open": lo_open})


def _check_number(name: str, value: Any, meta: Mapping[str, Any], where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise MachineParamsError(
            f"must be a number, got {type(value).__name__} {value!r}", field=where + name
        )
    number = float(value)
    if not math.isfinite(number):
        raise MachineParamsError(f"must be finite, got {number!r}", field=where + name)
    lo, hi = meta.get("lo"), meta.get("hi")
    if lo is not None:
        if meta.get("lo_open") and number <= lo:
            raise MachineParamsError(f"must be > {lo:g}, got {number:g}", field=where + name)
        if number < lo:
            raise MachineParamsError(f"must be >= {lo:g}, got {number:g}", field=where + name)
    if hi is not None and number > hi:
        raise MachineParamsError(f"must be <= {hi:g}, got {number:g}", field=where + name)
    return number


@dataclass(frozen=True)
class AxisParams:
    """One linear-motor axis: mechanics, friction, cogging, drive, encoder.

    Defaults are the paper's X axis as this project models it (MACHINE.md);
    :meth:`MachineParams.default` gives Y its own, slightly different values.
    Currents are motor-current equivalents: a force ``F`` in newton is
    ``F / force_constant_n_per_a`` amps.
    """

    # --- mechanics -------------------------------------------------------------------
    moving_mass_kg: float = _num(3.61, "Moving mass, motor coil plus carriage.", 0.0, None, True)
    force_constant_n_per_a: float = _num(39.0, "Motor force constant Kf.", 0.0, None, True)
    # --- friction (amps of motor current) ---------------------------------------------
    static_friction_a: float = _num(
        0.50, "Breakaway (static) friction: current needed to start moving from rest.", 0.0)
    coulomb_friction_a: float = _num(
        0.34, "Coulomb (kinetic) friction level reached past the Stribeck dip.", 0.0)
    stribeck_velocity_mm_s: float = _num(
        8.0, "Stribeck velocity: the dip from static to Coulomb friction happens over it.",
        0.0, None, True)
    stribeck_exponent: float = _num(2.0, "Shape exponent of the Stribeck dip.", 0.1, 10.0)
    viscous_friction_a_per_m_s: float = _num(
        0.42, "Viscous friction slope at low and moderate speed (A per m/s).", 0.0)
    viscous_knee_mm_s: float = _num(
        1550.0, "Speed above which the viscous part turns sub-linear.", 0.0, None, True)
    viscous_knee_exponent: float = _num(
        4.0, "Sharpness of the viscous knee (larger: linear for longer).", 0.5, 20.0)
    friction_asymmetry: float = _num(
        0.0, "Relative +/- asymmetry a: friction is (1+a)x moving +, (1-a)x moving -.",
        -0.5, 0.5)
    bias_force_a: float = _num(
        0.0, "Constant external force along +axis (inclined unit), in amps.", -2.0, 2.0)
    # --- cogging ----------------------------------------------------------------------
    cogging_period_mm: float = _num(
        12.0, "Period of the cogging ripple (magnet pole pitch).", 0.0, None, True)
    cogging_amplitude_a: float = _num(
        0.15, "Amplitude of the fundamental cogging ripple, before compensation.", 0.0)
    cogging_phase_rad: float = _num(0.0, "Phase of the fundamental cogging ripple.")
    cogging_harmonic2_a: float = _num(
        0.01, "Amplitude of the second cogging harmonic (half the period).", 0.0)
    cogging_harmonic2_phase_rad: float = _num(0.7, "Phase of the second cogging harmonic.")
    cogging_comp_gain: float = _num(
        0.9, "Amplitude of the drive's static cogging table relative to the true "
        "fundamental (1 = exact, 0 = no compensation).", 0.0, 2.0)
    cogging_comp_phase_error_rad: float = _num(
        0.08, "Phase error of the drive's cogging table.", -math.pi, math.pi)
    # --- current loop -----------------------------------------------------------------
    current_limit_a: float = _num(9.0, "Peak current limit of the drive.", 0.0, None, True)
    current_loop_bandwidth_hz: float = _num(
        1500.0, "Bandwidth of the closed current loop (first-order lag).", 1.0, None)
    # --- cascade tuning ---------------------------------------------------------------
    position_gain_1_s: float = _num(
        1000.0, "Position loop proportional gain Kv (velocity command per mm of error).",
        0.0, None, True)
    velocity_loop_bandwidth_hz: float = _num(
        300.0, "Velocity loop crossover; P gain = 2 pi f m / Kf.", 0.0, None, True)
    velocity_integral_time_s: float = _num(
        0.003, "Velocity loop integral time Ti (PI: Kp (1 + 1/(Ti s))).", 0.0, None, True)
    velocity_feedforward: float = _num(
        0.25, "Fraction of the commanded velocity fed forward to the velocity loop.", 0.0, 1.0)
    acceleration_feedforward: float = _num(
        0.5, "Fraction of the commanded acceleration fed forward as current m a / Kf.",
        0.0, 1.0)
    velocity_filter_hz: float = _num(
        2500.0, "First-order low-pass on the measured velocity (0 = off).", 0.0)
    # --- encoder and noise ------------------------------------------------------------
    encoder_resolution_mm: float = _num(1e-5, "Linear scale resolution (0.01 um).", 0.0,
                                        None, True)
    measurement_noise_mm: float = _num(
        1e-5, "Standard deviation of the position measurement noise before quantization.",
        0.0)
    current_noise_a: float = _num(
        0.003, "Std. dev. of a white force disturbance, in amps, held per command period.",
        0.0)
    # --- along the stroke, and the frame (see the module docstring for sources) ------
    friction_stroke_variation: float = _num(
        0.10, "Relative amplitude of the friction level's variation along the stroke "
        "(rail straightness and preload): level x (1 + A sin(2 pi x / L + phase)).", 0.0, 0.9)
    friction_stroke_wavelength_mm: float = _num(
        400.0, "Wavelength L of the friction variation along the stroke.", 1.0)
    cable_force_n: float = _num(
        2.0, "Cable-carrier force at the ends of the travel, linear in the distance "
        "from mid-stroke (600 mm), pulling back towards it.", 0.0, 100.0)
    frame_mode_hz: float = _num(
        45.0, "First mode of the machine frame along this axis, excited by the motor's "
        "reaction force (0 = rigid frame).", 0.0, 2000.0)
    frame_mass_kg: float = _num(
        300.0, "Modal mass of that frame mode.", 1.0)
    frame_damping_ratio: float = _num(
        0.03, "Damping ratio of the frame mode.", 0.0, 1.0)

    def __post_init__(self) -> None:
        self._validate("")

    def _validate(self, where: str) -> None:
        for f in dataclasses.fields(self):
            _check_number(f.name, getattr(self, f.name), f.metadata, where)
        if self.coulomb_friction_a > self.static_friction_a:
            raise MachineParamsError(
                f"must not exceed static_friction_a ({self.static_friction_a:g} A), "
                f"got {self.coulomb_friction_a:g}", field=where + "coulomb_friction_a")
        if self.current_limit_a <= self.static_friction_a + abs(self.bias_force_a):
            raise MachineParamsError(
                "must exceed static friction plus bias, or the axis can never move",
                field=where + "current_limit_a")

    # --- derived quantities -----------------------------------------------------------
    @property
    def velocity_p_gain_a_per_mm_s(self) -> float:
        """Velocity loop P gain, A per mm/s: ``2 pi f_v m / Kf / 1000``."""
        return (2.0 * math.pi * self.velocity_loop_bandwidth_hz * self.moving_mass_kg
                / self.force_constant_n_per_a / 1000.0)

    @property
    def accel_per_a_mm_s2(self) -> float:
        """Acceleration of the free moving mass per amp, mm/s^2 per A."""
        return 1000.0 * self.force_constant_n_per_a / self.moving_mass_kg

    def friction_current_a(self, velocity_mm_s: Any) -> Any:
        """Sliding friction current of the model at a velocity (the fig. 5 curve).

        Parameters
        ----------
        velocity_mm_s : float or ndarray
            Sliding velocity, mm/s (nonzero; at exactly 0 the friction is set-valued
            and this returns 0).

        Returns
        -------
        float or ndarray
            Friction current in amps, signed like the velocity, not counting
            ``bias_force_a``.
        """
        import numpy as np

        v = np.asarray(velocity_mm_s, dtype=float)
        s = np.sign(v)
        av = np.abs(v)
        strib = self.coulomb_friction_a + (self.static_friction_a - self.coulomb_friction_a) * (
            np.exp(-((av / self.stribeck_velocity_mm_s) ** self.stribeck_exponent)))
        n = self.viscous_knee_exponent
        visc = (self.viscous_friction_a_per_m_s / 1000.0 * av
                / (1.0 + (av / self.viscous_knee_mm_s) ** n) ** (1.0 / n))
        out = s * (1.0 + s * self.friction_asymmetry) * (strib + visc)
        return out if out.ndim else float(out)

    def to_dict(self) -> dict[str, float]:
        """All fields as a JSON-ready dict."""
        return {f.name: float(getattr(self, f.name)) for f in dataclasses.fields(self)}

    @classmethod
    def field_docs(cls) -> dict[str, str]:
        """Field name -> one-line documentation (units are in the names)."""
        return {f.name: f.metadata["doc"] for f in dataclasses.fields(cls)}


_MACHINE_SCALARS: dict[str, str] = {
    "command_period_s": "float",
    "servo_substeps": "int",
    "physics_substeps": "int",
    "interpolation": "str",
    "payload_kg": "float",
    "payload_max_kg": "float",
    "friction_day_variation": "float",
    "viscous_day_variation": "float",
    "stacked_friction_coefficient": "float",
    "timing_jitter_s": "float",
}
#: Allowed ranges of the float machine scalars.
_MACHINE_RANGES: dict[str, dict[str, float]] = {
    "command_period_s": {"lo": 1e-6, "hi": 0.1},
    "payload_kg": {"lo": 0.0, "hi": 1000.0},
    "payload_max_kg": {"lo": 0.0, "hi": 1000.0},
    "friction_day_variation": {"lo": 0.0, "hi": 0.9},
    "viscous_day_variation": {"lo": 0.0, "hi": 0.9},
    "stacked_friction_coefficient": {"lo": 0.0, "hi": 0.5},
    "timing_jitter_s": {"lo": 0.0, "hi": 1e-4},
}


@dataclass(frozen=True)
class MachineDay:
    """The state of the machine on one run, drawn from the seed by :meth:`MachineParams.day`.

    Attributes
    ----------
    payload_kg : float
        Mass on the table (moves with both axes), kg.
    friction_factor : tuple[float, float]
        Multiplier of the static and Coulomb friction of X and Y.
    viscous_factor : tuple[float, float]
        Multiplier of the viscous slope of X and Y.
    stroke_phase_rad : tuple[float, float]
        Phase of the friction variation along the stroke of X and Y.
    """

    payload_kg: float = 0.0
    friction_factor: tuple[float, float] = (1.0, 1.0)
    viscous_factor: tuple[float, float] = (1.0, 1.0)
    stroke_phase_rad: tuple[float, float] = (0.0, 0.0)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        return {"payload_kg": self.payload_kg, "friction_factor": list(self.friction_factor),
                "viscous_factor": list(self.viscous_factor),
                "stroke_phase_rad": list(self.stroke_phase_rad)}


@dataclass(frozen=True)
class MachineParams:
    """The bi-axial stand: two axes and the drive timing.

    Parameters
    ----------
    x, y : AxisParams
        The two axes (independent, each with its own friction and tuning).
    command_period_s : float
        Period of the position commands from the CNC interpolator (250 us).
    servo_substeps : int
        Servo cycles per command period: the position/velocity loops run at
        ``servo_substeps / command_period_s`` (4 -> 16 kHz, as the AKD's
        velocity loop).
    physics_substeps : int
        Integration steps of the mechanics per servo cycle (2 -> 31.25 us).
    interpolation : str
        ``"linear"`` or ``"hold"``, see :data:`INTERPOLATION_MODES`.
    payload_kg : float
        Mass always on the table (a fixture), kg; the day's payload adds to it.
    payload_max_kg, friction_day_variation, viscous_day_variation : float
        Ranges of the per-day draws, see the module docstring.
    stacked_friction_coefficient : float
        Friction on X per newton of Y's inertial force (Y rides on X).
    timing_jitter_s : float
        Standard deviation of the instant the drive takes over a command, s.
    """

    x: AxisParams = field(default_factory=AxisParams)
    y: AxisParams = field(default_factory=AxisParams)
    command_period_s: float = COMMAND_PERIOD_S
    servo_substeps: int = 4
    physics_substeps: int = 2
    interpolation: str = "linear"
    payload_kg: float = 0.0
    payload_max_kg: float = 1.0
    friction_day_variation: float = 0.20
    viscous_day_variation: float = 0.20
    stacked_friction_coefficient: float = 0.003
    timing_jitter_s: float = 1e-6

    def __post_init__(self) -> None:
        for name, ax in (("x", self.x), ("y", self.y)):
            if not isinstance(ax, AxisParams):
                raise MachineParamsError("must be an AxisParams", field=name)
        for name, bounds in _MACHINE_RANGES.items():
            _check_number(name, getattr(self, name), bounds, "")
        for name in ("servo_substeps", "physics_substeps"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 64:
                raise MachineParamsError(f"must be an integer in 1..64, got {value!r}",
                                         field=name)
        if self.interpolation not in INTERPOLATION_MODES:
            raise MachineParamsError(
                f"must be one of {', '.join(INTERPOLATION_MODES)}, got {self.interpolation!r}",
                field="interpolation")

    @property
    def servo_period_s(self) -> float:
        """Period of the position and velocity loops, s."""
        return self.command_period_s / self.servo_substeps

    def day(self, seed: int) -> MachineDay:
        """The machine's state on the run of ``seed`` (payload, friction, phases).

        Drawn from the third child of ``SeedSequence(seed)`` (the first two seed
        the axes' noise) with ``Generator.random`` only, and scaled in Python:
        the same bits on every platform.
        """
        import numpy as np

        child = np.random.SeedSequence(seed).spawn(3)[2]
        u = np.random.default_rng(child).random(7).tolist()
        fv, vv = self.friction_day_variation, self.viscous_day_variation
        return MachineDay(
            payload_kg=self.payload_kg + self.payload_max_kg * u[0],
            friction_factor=(1.0 + fv * (2.0 * u[1] - 1.0), 1.0 + fv * (2.0 * u[2] - 1.0)),
            viscous_factor=(1.0 + vv * (2.0 * u[3] - 1.0), 1.0 + vv * (2.0 * u[4] - 1.0)),
            stroke_phase_rad=(2.0 * math.pi * u[5], 2.0 * math.pi * u[6]),
        )

    @classmethod
    def default(cls) -> MachineParams:
        """The paper's stand as this project models it; X and Y differ.

        X: symmetric friction, stiffer loops. Y: a slightly inclined unit
        (bias force and +/- asymmetry), more Coulomb friction, a softer
        position and velocity loop and less velocity feedforward, tuned on its
        own as two separately autotuned drives are. Their steady lags differ:
        X lags ``(1 - 0.25) / 1000 s = 0.75 ms`` behind its command, Y
        ``(1 - 0.15) / 850 s = 1.0 ms``. That lag mismatch is the classic source
        of contour error on a two-axis machine (Koren): the tool cuts off
        diagonals and curves by about ``0.25 ms * v * |sin 2 theta| / 2`` (0.3 mm
        at 2500 mm/s) while staying inside 10 um on a 100 mm circle at 50 mm/s.
        With matched lags (Y ``velocity_feedforward`` 0.35) full-speed contour
        errors stay below 0.035 mm on every bundled path, and contour tolerances
        of 0.05..0.1 mm would never bind.
        """
        x = AxisParams()
        y = AxisParams(
            static_friction_a=0.50,
            coulomb_friction_a=0.36,
            stribeck_velocity_mm_s=5.0,
            stribeck_exponent=1.6,
            viscous_friction_a_per_m_s=0.36,
            viscous_knee_mm_s=1500.0,
            friction_asymmetry=0.04,
            bias_force_a=0.015,
            cogging_amplitude_a=0.17,
            cogging_phase_rad=1.1,
            cogging_harmonic2_a=0.012,
            cogging_harmonic2_phase_rad=-0.4,
            cogging_comp_gain=0.88,
            cogging_comp_phase_error_rad=-0.1,
            current_loop_bandwidth_hz=1300.0,
            position_gain_1_s=850.0,
            velocity_loop_bandwidth_hz=260.0,
            velocity_integral_time_s=0.0035,
            velocity_feedforward=0.15,
            acceleration_feedforward=0.4,
            velocity_filter_hz=2000.0,
        )
        return cls(x=x, y=y)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready nested dict; :meth:`from_json` reads it back exactly."""
        return {
            "x": self.x.to_dict(),
            "y": self.y.to_dict(),
            "command_period_s": float(self.command_period_s),
            "servo_substeps": int(self.servo_substeps),
            "physics_substeps": int(self.physics_substeps),
            "interpolation": self.interpolation,
            **{name: float(getattr(self, name)) for name in _MACHINE_RANGES
               if name != "command_period_s"},
        }

    def to_json(self, path: str | Path | None = None) -> str:
        """Serialize (sorted keys, full float precision); also write ``path`` if given."""
        text = json.dumps(self.to_dict(), indent=2, sort_keys=True)
        if path is not None:
            Path(path).write_text(text + "\n", encoding="utf-8")
        return text

    def fingerprint(self) -> str:
        """Short stable hash of every parameter (detects a model trained on another twin).

        Returns
        -------
        str
            First 16 hex digits of the SHA-256 of the canonical JSON.
        """
        canon = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(canon.encode("utf-8")).hexdigest()[:16]

    @classmethod
    def from_json(cls, source: str | Path | Mapping[str, Any],
                  base: MachineParams | None = None) -> MachineParams:
        """Read a machine description, overriding any subset of ``base``.

        Parameters
        ----------
        source : str, Path or mapping
            A JSON file path, or the already-parsed dict. Nested like
            :meth:`to_dict`: ``{"x": {"static_friction_a": 0.6}, "servo_substeps": 8}``.
        base : MachineParams, optional
            The parameters to start from; :meth:`default` when omitted.

        Raises
        ------
        MachineParamsError
            Unreadable file, invalid JSON, unknown key or bad value; the error
            names the file and the dotted field (``x.static_friction_a``).
        """
        file: str | None = None
        if isinstance(source, Mapping):
            data: Any = source
        else:
            file = str(source)
            try:
                text = Path(source).read_text(encoding="utf-8")
            except OSError as exc:
                raise MachineParamsError(f"cannot read machine file: {exc.strerror or exc}",
                                         file=file) from exc
            except UnicodeDecodeError as exc:
                raise MachineParamsError(not_utf8_message(exc), file=file) from exc
            try:
                data = json.loads(text)
            except json.JSONDecodeError as exc:
                raise MachineParamsError(f"invalid JSON: {exc.msg}", file=file,
                                         line=exc.lineno) from exc
        if not isinstance(data, Mapping):
            raise MachineParamsError("the machine description must be a JSON object", file=file)
        base = cls.default() if base is None else base
        try:
            return _merge(base, data)
        except MachineParamsError as exc:
            if file is not None and exc.file is None:
                raise MachineParamsError(exc.message, file=file, field=exc.field) from None
            raise


_AXIS_FIELDS = frozenset(f.name for f in dataclasses.fields(AxisParams))


def _merge(base: MachineParams, data: Mapping[str, Any]) -> MachineParams:
    changes: dict[str, Any] = {}
    for key, value in data.items():
        if key in ("x", "y"):
            if not isinstance(value, Mapping):
                raise MachineParamsError("must be an object of axis parameters", field=key)
            axis_changes = {}
            for name, v in value.items():
                if name not in _AXIS_FIELDS:
                    raise MachineParamsError("unknown axis parameter", field=f"{key}.{name}")
                f = AxisParams.__dataclass_fields__[name]
                axis_changes[name] = _check_number(name, v, f.metadata, key + ".")
            old: AxisParams = getattr(base, key)
            try:
                changes[key] = dataclasses.replace(old, **axis_changes)
            except MachineParamsError as exc:
                raise MachineParamsError(exc.message, field=f"{key}.{exc.field}") from None
        elif key in _MACHINE_SCALARS:
            kind = _MACHINE_SCALARS[key]
            if kind == "float":
                value = _check_number(key, value, _MACHINE_RANGES[key], "")
            elif kind == "int" and (isinstance(value, bool) or not isinstance(value, int)):
                raise MachineParamsError(f"must be an integer, got {value!r}", field=key)
            elif kind == "str" and not isinstance(value, str):
                raise MachineParamsError(f"must be a string, got {value!r}", field=key)
            changes[key] = value
        else:
            raise MachineParamsError("unknown machine parameter", field=key)
    return dataclasses.replace(base, **changes)
