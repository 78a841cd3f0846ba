"""Stored machine models: two axis regressors + a JSON card, never pickles.

A model directory holds

- ``x.safetensors``, ``y.safetensors``: the network weights of each axis, float64,
  named as torch names them (``net.0.weight (H, n_reg)``, ``net.0.bias (H,)``,
  ``net.2.weight (1, H)``, ``net.2.bias (1,)``); for ``kind = "linear_arx"``:
  ``a``, ``b``, ``c``.
- ``card.json``: model kind, delays, hidden size, normalization, sample period,
  sha256 of each weights file, sha256 of the training data, training settings
  (algorithm, epochs, seeds, time), validation metrics and library versions.

:meth:`MachineModel.load` checks all of it and raises
:class:`models.errors.ModelFileError` naming the file and field of the first
problem (unknown kind, missing file, hash mismatch, wrong shapes, NaN weights).

The registry is a folder of such directories; the shipped default model is
``models/registry/default/`` (:data:`DEFAULT_MODEL_DIR`).

Examples
--------
>>> from models.artifacts import get_model, list_models
>>> "default" in list_models()  # doctest: +SKIP
True
>>> model = get_model("default")  # doctest: +SKIP
>>> ex_mm, ey_mm = model.simulate(vx_mm_s, vy_mm_s)  # doctest: +SKIP
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import logging
import math
import platform
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from models.calibration import card_calibration, margin_at
from models.constants import COMMAND_PERIOD_S
from models.errors import ModelFileError
from models.linear_arx import ArxRegressor
from models.narx import NarxRegressor
from models.traces import axis_signals

__all__ = [
    "CARD_FORMAT",
    "CARD_VERSION",
    "DEFAULT_MODEL_DIR",
    "REGISTRY_DIR",
    "MachineModel",
    "get_model",
    "library_versions",
    "list_models",
    "load_model",
    "axis_signals",
    "check_model_period",
    "machine_mismatch_warning",
    "model_margin",
    "training_data_sha256",
]

logger = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
Regressor = NarxRegressor | ArxRegressor

#: Folder of the model registry (one sub-folder per model).
REGISTRY_DIR: Path = Path(__file__).resolve().parent / "registry"
#: The shipped default model, trained on the default twin's identification run.
DEFAULT_MODEL_DIR: Path = REGISTRY_DIR / "default"
CARD_FORMAT = "contourfeed-machine-model"
CARD_VERSION = 1
CARD_FILE = "card.json"
AXES = ("x", "y")
_KINDS: dict[str, type] = {"narx": NarxRegressor, "linear_arx": ArxRegressor}


def library_versions() -> dict[str, str]:
    """Versions of Python and the libraries that train and load a model."""
    out = {"python": platform.python_version()}
    for name in ("contourfeed", "numpy", "torch", "numba", "safetensors", "casadi"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "absent"
    return out


#: Quanta of the training-data hash: velocity demand 0.1 mm/s, following error 1e-4 mm.
HASH_QUANTUM_MM_S: float = 0.1
HASH_QUANTUM_MM: float = 1e-4


def training_data_sha256(u_x_mm_s: FloatArray, e_x_mm: FloatArray, u_y_mm_s: FloatArray,
                         e_y_mm: FloatArray) -> str:
    """sha256 of the training signals of both axes, blind to floating-point noise.

    Velocity demands are rounded to :data:`HASH_QUANTUM_MM_S` and errors to
    :data:`HASH_QUANTUM_MM` (as int64, with the lengths) before hashing.
    Floating-point changes of the reference (1e-13 mm, 4e-10 mm/s after the
    difference) flip one of the ~1.8 million rounded values with a probability
    of about 1 %, while any real change of the twin or the excitation (errors
    move by micrometres) changes the hash. So a fresh default identification
    run reproduces the hash of the shipped model's card.

    Parameters
    ----------
    u_x_mm_s, e_x_mm, u_y_mm_s, e_y_mm : ndarray, shape (N,)
        Velocity demand (mm/s) and following error (mm) of X and Y.
    """
    h = hashlib.sha256()
    for a, q in ((u_x_mm_s, HASH_QUANTUM_MM_S), (e_x_mm, HASH_QUANTUM_MM),
                 (u_y_mm_s, HASH_QUANTUM_MM_S), (e_y_mm, HASH_QUANTUM_MM)):
        v = np.rint(np.asarray(a, dtype=np.float64) / q).astype("<i8")
        h.update(np.int64(v.size).tobytes())
        h.update(v.tobytes())
    return h.hexdigest()


def _file_sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


# ----------------------------------------------------------------- (de)serialization


def _tensors_of(reg: Regressor) -> dict[str, FloatArray]:
    if isinstance(reg, NarxRegressor):
        return {k: v.detach().numpy().astype(np.float64).copy()
                for k, v in reg.module_.state_dict().items()}
    return {"a": reg.a_.astype(np.float64), "b": reg.b_.astype(np.float64),
            "c": np.array([reg.c_], dtype=np.float64)}


def _expected_shapes(kind: str, n_in: int, n_fb: int, hidden: int) -> dict[str, tuple[int, ...]]:
    if kind == "narx":
        return {"net.0.weight": (hidden, n_in + n_fb), "net.0.bias": (hidden,),
                "net.2.weight": (1, hidden), "net.2.bias": (1,)}
    return {"a": (n_fb,), "b": (n_in,), "c": (1,)}


def _axis_card(reg: Regressor) -> dict[str, Any]:
    card: dict[str, Any] = {
        "input_delays": [int(d) for d in reg.input_delays],
        "feedback_delays": [int(d) for d in reg.feedback_delays],
    }
    if isinstance(reg, NarxRegressor):
        card["hidden_size"] = int(reg.hidden_size)
        card["n_params"] = int(reg.n_params)
        card["normalization"] = {"u_mean_mm_s": reg.u_mean_, "u_std_mm_s": reg.u_std_,
                                 "y_mean_mm": reg.y_mean_, "y_std_mm": reg.y_std_}
        card["hyperparameters"] = reg.get_params()
        stages = getattr(reg, "stages_", {})
        card["training"] = {
            name: {"algorithm": st.algorithm, "epochs_run": st.epochs_run,
                   "best_epoch": st.best_epoch, "stopped": st.stopped,
                   "time_s": round(st.time_s, 3), "gamma": st.gamma}
            for name, st in stages.items()
        }
        if hasattr(reg, "training_time_s_"):
            card["training_time_s"] = round(float(reg.training_time_s_), 3)
        if hasattr(reg, "parallel_init_scores_"):
            card["parallel_init_scores_mm2"] = dict(reg.parallel_init_scores_)
    else:
        card["hyperparameters"] = reg.get_params()
    card["metrics"] = dict(getattr(reg, "metrics_", {}))
    return card


@dataclass(frozen=True)
class MachineModel:
    """Following-error models of both axes with their card.

    Attributes
    ----------
    x, y : NarxRegressor or ArxRegressor
        Fitted regressors of the X and Y axis (velocity demand mm/s -> error mm).
    card : dict
        The metadata written to ``card.json`` (see module docstring).
    """

    x: Regressor
    y: Regressor
    card: dict[str, Any] = field(default_factory=dict)

    @property
    def kind(self) -> str:
        return str(self.card.get("kind", self.x.kind))

    @property
    def sample_period_s(self) -> float:
        return float(self.card.get("sample_period_s", COMMAND_PERIOD_S))

    @property
    def axes(self) -> dict[str, Regressor]:
        return {"x": self.x, "y": self.y}

    @property
    def validation_mse_mm2(self) -> dict[str, float]:
        """Free-run validation MSE per axis from the card, mm^2 (empty if unknown)."""
        out = {}
        for ax in AXES:
            m = self.card.get("axes", {}).get(ax, {}).get("metrics", {})
            if "free_run_mse_mm2" in m:
                out[ax] = float(m["free_run_mse_mm2"])
        return out

    @classmethod
    def from_regressors(
        cls,
        x: Regressor,
        y: Regressor,
        *,
        name: str = "model",
        training_data_sha256: str | None = None,
        training_data: Mapping[str, Any] | None = None,
        sample_period_s: float = COMMAND_PERIOD_S,
        notes: str | None = None,
    ) -> MachineModel:
        """Assemble a model and its card from two fitted regressors.

        Parameters
        ----------
        x, y : fitted regressors of the same kind
        name : str
            Registry name written to the card.
        training_data_sha256 : str, optional
            :func:`training_data_sha256` of the data the regressors were fitted on.
        training_data : mapping, optional
            Further description of the data (source, sample counts, seed, ...).
        sample_period_s : float
            Sample period of the data, s.
        """
        if x.kind != y.kind:
            raise ValueError(f"axes of different kinds: {x.kind} and {y.kind}")
        data = dict(training_data or {})
        if training_data_sha256 is not None:
            data["sha256"] = training_data_sha256
        card: dict[str, Any] = {
            "format": CARD_FORMAT,
            "format_version": CARD_VERSION,
            "kind": x.kind,
            "name": name,
            "created_utc": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
            "sample_period_s": float(sample_period_s),
            "input": "axis velocity demand, mm/s (backward difference of the reference)",
            "output": "axis following error e = reference - actual, mm",
            "training_data": data,
            "axes": {"x": _axis_card(x), "y": _axis_card(y)},
            "versions": library_versions(),
        }
        if notes:
            card["notes"] = notes
        return cls(x=x, y=y, card=card)

    def simulate(self, u_x_mm_s: FloatArray, u_y_mm_s: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Free-run following errors of both axes from rest, mm, ``(N,), (N,)``."""
        return self.x.simulate(u_x_mm_s), self.y.simulate(u_y_mm_s)

    # ------------------------------------------------------------------ save
    def save(self, directory: str | Path) -> Path:
        """Write ``x.safetensors``, ``y.safetensors`` and ``card.json``; returns the directory."""
        from safetensors.numpy import save_file

        out = Path(directory)
        out.mkdir(parents=True, exist_ok=True)
        card = json.loads(json.dumps(self.card, default=_json_default))
        card.setdefault("format", CARD_FORMAT)
        card.setdefault("format_version", CARD_VERSION)
        card.setdefault("kind", self.x.kind)
        card.setdefault("sample_period_s", COMMAND_PERIOD_S)
        axes = card.setdefault("axes", {})
        for ax, reg in self.axes.items():
            fname = f"{ax}.safetensors"
            save_file(_tensors_of(reg), str(out / fname),
                      metadata={"kind": reg.kind, "axis": ax, "format": CARD_FORMAT})
            entry = axes.setdefault(ax, _axis_card(reg))
            entry["file"] = fname
            entry["sha256"] = _file_sha256(out / fname)
        (out / CARD_FILE).write_text(json.dumps(card, indent=2, sort_keys=False) + "\n")
        object.__setattr__(self, "card", card)
        logger.info("saved %s model to %s", card["kind"], out)
        return out

    # ------------------------------------------------------------------ load
    @classmethod
    def load(cls, directory: str | Path) -> MachineModel:
        """Read and validate a model directory.

        Raises
        ------
        ModelFileError
            Missing directory or file, invalid JSON, unknown format or kind,
            weights whose sha256 differs from the card, missing tensors, wrong
            shapes, non-finite weights or normalization, bad delays.
        """
        d = Path(directory)
        card_path = d / CARD_FILE
        if not d.is_dir():
            raise ModelFileError("model directory not found", file=str(d))
        if not card_path.is_file():
            raise ModelFileError("card.json is missing", file=str(card_path))
        try:
            card = json.loads(card_path.read_text())
        except json.JSONDecodeError as exc:
            raise ModelFileError(f"invalid JSON: {exc.msg}", file=str(card_path),
                                 line=exc.lineno) from None
        except UnicodeDecodeError:
            raise ModelFileError("not a text file", file=str(card_path)) from None
        if not isinstance(card, dict):
            raise ModelFileError("card must be a JSON object", file=str(card_path))
        cp = str(card_path)
        if card.get("format") != CARD_FORMAT:
            raise ModelFileError(f"not a contourfeed model card (expected {CARD_FORMAT!r})",
                                 file=cp, field="format")
        if card.get("format_version") != CARD_VERSION:
            raise ModelFileError(f"unsupported format_version {card.get('format_version')!r}, "
                                 f"this version reads {CARD_VERSION}", file=cp,
                                 field="format_version")
        kind = card.get("kind")
        if kind not in _KINDS:
            raise ModelFileError(f"unknown model kind {kind!r}; known: {sorted(_KINDS)}",
                                 file=cp, field="kind")
        period = card.get("sample_period_s")
        if not _is_pos_number(period):
            raise ModelFileError("must be a positive number", file=cp, field="sample_period_s")
        axes = card.get("axes")
        if not isinstance(axes, dict):
            raise ModelFileError("missing", file=cp, field="axes")
        regs = {ax: _load_axis(d, cp, kind, ax, axes.get(ax)) for ax in AXES}
        return cls(x=regs["x"], y=regs["y"], card=card)


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, tuple):
        return list(obj)
    raise TypeError(f"not JSON serializable: {type(obj).__name__}")


def _is_pos_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) and v > 0


def _delays(cp: str, where: str, value: Any, minimum: int) -> tuple[int, ...]:
    if (not isinstance(value, list) or not value
            or not all(isinstance(v, int) and not isinstance(v, bool) for v in value)
            or min(value) < minimum or len(set(value)) != len(value)):
        raise ModelFileError(f"must be a non-empty list of distinct integers >= {minimum}",
                             file=cp, field=where)
    return tuple(value)


def _load_axis(d: Path, cp: str, kind: str, ax: str, entry: Any) -> Regressor:
    from safetensors import SafetensorError
    from safetensors.numpy import load_file

    base = f"axes.{ax}"
    if not isinstance(entry, dict):
        raise ModelFileError("missing", file=cp, field=base)
    ind = _delays(cp, f"{base}.input_delays", entry.get("input_delays"), 0)
    fbd = _delays(cp, f"{base}.feedback_delays", entry.get("feedback_delays"), 1)
    hidden = 0
    if kind == "narx":
        size = entry.get("hidden_size")
        if not isinstance(size, int) or isinstance(size, bool) or size < 1:
            raise ModelFileError("must be a positive integer", file=cp,
                                 field=f"{base}.hidden_size")
        hidden = size
    fname = entry.get("file", f"{ax}.safetensors")
    if not isinstance(fname, str) or "/" in fname or "\\" in fname or fname.startswith("."):
        raise ModelFileError("must be a plain file name", file=cp, field=f"{base}.file")
    wpath = d / fname
    if not wpath.is_file():
        raise ModelFileError("weights file is missing", file=str(wpath))
    digest = entry.get("sha256")
    if not isinstance(digest, str):
        raise ModelFileError("missing", file=cp, field=f"{base}.sha256")
    if _file_sha256(wpath) != digest:
        raise ModelFileError(f"sha256 of the weights does not match the card ({base}.sha256): "
                             "the file was changed or corrupted", file=str(wpath),
                             field="sha256")
    try:
        tensors = load_file(str(wpath))
    except (SafetensorError, OSError, ValueError) as exc:
        raise ModelFileError(f"not a readable safetensors file: {exc}", file=str(wpath)) from None
    expected = _expected_shapes(kind, len(ind), len(fbd), hidden)
    for name, shape in expected.items():
        if name not in tensors:
            raise ModelFileError("tensor missing", file=str(wpath), field=name)
        t = tensors[name]
        if tuple(t.shape) != shape:
            raise ModelFileError(f"shape {tuple(t.shape)}, expected {shape}", file=str(wpath),
                                 field=name)
        if not np.all(np.isfinite(t)):
            raise ModelFileError("contains NaN or infinite weights", file=str(wpath), field=name)
    extra = sorted(set(tensors) - set(expected))
    if extra:
        raise ModelFileError(f"unexpected tensors {extra}", file=str(wpath), field=extra[0])
    hyper = entry.get("hyperparameters", {})
    reg: Regressor
    if kind == "narx":
        norm = entry.get("normalization")
        if not isinstance(norm, dict):
            raise ModelFileError("missing", file=cp, field=f"{base}.normalization")
        vals = {}
        for key in ("u_mean_mm_s", "u_std_mm_s", "y_mean_mm", "y_std_mm"):
            v = norm.get(key)
            if (not isinstance(v, int | float) or isinstance(v, bool) or not math.isfinite(v)
                    or (key.endswith("std_mm_s") or key.endswith("std_mm")) and v <= 0):
                raise ModelFileError("must be a finite number (std > 0)", file=cp,
                                     field=f"{base}.normalization.{key}")
            vals[key] = float(v)
        reg = NarxRegressor(ind, fbd, hidden, progress=False,
                            random_state=hyper.get("random_state"))
        theta = np.concatenate([tensors[k].ravel() for k in expected])
        reg.set_weights(theta, vals["u_mean_mm_s"], vals["u_std_mm_s"], vals["y_mean_mm"],
                        vals["y_std_mm"])
    else:
        reg = ArxRegressor(ind, fbd)
        reg.a_ = tensors["a"].astype(np.float64)
        reg.b_ = tensors["b"].astype(np.float64)
        reg.c_ = float(tensors["c"][0])
    reg.metrics_ = dict(entry.get("metrics", {}))
    return reg


# ----------------------------------------------------------------- registry


def load_model(directory: str | Path) -> MachineModel:
    """Load the model stored in ``directory`` (see :meth:`MachineModel.load`)."""
    return MachineModel.load(directory)


def list_models(registry_dir: str | Path = REGISTRY_DIR) -> list[str]:
    """Names of the models in a registry folder (sub-folders holding ``card.json``)."""
    root = Path(registry_dir)
    if not root.is_dir():
        return []
    return sorted(p.name for p in root.iterdir() if (p / CARD_FILE).is_file())


def get_model(name: str = "default", registry_dir: str | Path = REGISTRY_DIR) -> MachineModel:
    """Load a model of the registry by name.

    Raises
    ------
    ModelFileError
        No such model (the message lists the known ones), or an invalid model.
    """
    root = Path(registry_dir)
    if name not in list_models(root):
        raise ModelFileError(f"no model named {name!r} in the registry; known: "
                             f"{list_models(root)}", file=str(root / name))
    return MachineModel.load(root / name)


def _period_text(period_s: float) -> str:
    return f"{period_s * 1e3:g} ms" if period_s >= 1e-3 else f"{period_s * 1e6:g} us"


def check_model_period(model: Any, command_period_s: float = COMMAND_PERIOD_S, *,
                       name: str | None = None) -> None:
    """Refuse a model whose sample period is not the command period.

    A NARX's delays are samples: a model trained on a 1 ms trace maps the
    velocity of the last 5 ms to the error, and fed 250 us samples it answers
    for another machine. It is refused wherever it would plan or predict
    (``optimize``, ``predict``, the REST routes).

    Raises
    ------
    ModelFileError
        Naming both periods and what to do.
    """
    period = float(getattr(model, "sample_period_s", COMMAND_PERIOD_S))
    if abs(period - command_period_s) <= 1e-9 * command_period_s:
        return
    card = getattr(model, "card", {}) or {}
    label = name if name is not None else card.get("name", "model")
    raise ModelFileError(
        f"the model {label!r} was trained at a sample period of {_period_text(period)}, "
        f"the command period is {_period_text(command_period_s)}: its delays would mean "
        f"other times; train it on a trace recorded at every command "
        f"({_period_text(command_period_s)})", field="sample_period_s")


def machine_mismatch_warning(card: dict[str, Any], machine_fingerprint: str,
                             machine_source: str | None = None) -> str | None:
    """One line when the card's training machine is not ``machine_fingerprint`` (else None).

    The card's ``training_data.machine_fingerprint`` is the fingerprint of the
    machine its training trace was recorded on (the trace's Parquet metadata);
    a card without one is reported too: nothing can tell whether it fits.
    """
    trained = (card.get("training_data") or {}).get("machine_fingerprint")
    where = f" ({machine_source})" if machine_source else ""
    if trained is None:
        return (f"the model {card.get('name', 'model')!r} does not record the machine it was "
                f"trained on; the machine{where} is {machine_fingerprint}: run "
                "`contourfeed check-model` on a trace of this machine")
    if trained != machine_fingerprint:
        return (f"the model {card.get('name', 'model')!r} was trained on machine {trained}, "
                f"the machine{where} is {machine_fingerprint}: the prediction may not hold; "
                "run `contourfeed check-model` on a trace of this machine or retrain")
    return None


def model_margin(card: dict[str, Any], coverage: float | None = None) -> tuple[float, float] | None:
    """The card's calibrated margin and its coverage, ``None`` without a calibration.

    See :mod:`models.calibration` (split-conformal quantile of the contour-error
    residual over held-out windows).
    """
    if card_calibration(card) is None:
        return None
    return margin_at(card, coverage)
