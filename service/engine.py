"""The service's one door to the optimizer and the models.

Routes and job items call these functions with plain JSON-ready dicts (the
validated request bodies) and get plain dicts back; everything numerical lives
in :mod:`optimizer` and :mod:`models`. Errors a user caused propagate as
:class:`models.errors.ContourfeedError` subclasses (the service answers 422).
"""

from __future__ import annotations

import functools
import json
import logging
import re
import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from models.artifacts import REGISTRY_DIR, MachineModel, check_model_period
from models.constants import COMMAND_PERIOD_S
from models.errors import ContourfeedError, ModelFileError
from models.fit import fit_machine_model
from models.model_check import check_model as check_model_on_trace
from models.traces import read_trace
from optimizer.errors import ToolpathError
from optimizer.export import export_csv, export_gcode
from optimizer.planning.chains import count_pieces
from optimizer.planning.limits import MachineLimits, check_tolerance_mm
from optimizer.planning.pipeline import check_limits, optimize_program, predict_program
from optimizer.planning.profile import TimedProfile
from optimizer.planning.result import ProgramResult, decimate_result
from optimizer.plots import plot_optimization
from optimizer.toolpath.formats import parse_toolpath
from optimizer.toolpath.formats.bounds import discontinuity_problem, zero_length_problem

__all__ = [
    "ResultMismatch",
    "ToolpathTooLarge",
    "check_program_caps",
    "toolpath_source",
    "load_program",
    "program_length_mm",
    "program_size",
    "min_motion_time_s",
    "path_info",
    "optimize",
    "predict",
    "limit_report",
    "limit_warning",
    "warm_up_routes",
    "answer_result",
    "export_result",
    "validate_trace",
    "train_model",
    "check_model",
    "list_models",
    "get_model",
    "UnknownModel",
]

logger = logging.getLogger(__name__)


class UnknownModel(ContourfeedError):
    """No model with the requested id (the service answers 404)."""


class ToolpathTooLarge(ContourfeedError):
    """A parsed toolpath beyond the service's caps (segments, control points; 413)."""


class ResultMismatch(RuntimeError):
    """A stored result does not belong to its stored toolpath (the service answers 409)."""


# --- toolpaths -------------------------------------------------------------------
def toolpath_source(toolpath: dict[str, Any]) -> tuple[str, str, str]:
    """The text, format and name of a request's ``toolpath`` member.

    ``toolpath`` is either the JSON toolpath document itself (``units`` and
    ``segments``) or ``{"format": "gcode"|"dxf"|"json", "text": ..., "name": ...}``.
    """
    if "text" in toolpath:
        name = toolpath.get("name") or f"request.{toolpath['format']}"
        return str(toolpath["text"]), str(toolpath["format"]), str(name)
    document = {key: value for key, value in toolpath.items() if value is not None}
    for segment in document.get("segments", [document]):
        for key in ("weights", "knots", "feed_mm_min"):
            if segment.get(key) is None:
                segment.pop(key, None)
    return json.dumps(document), "json", "toolpath"


def check_program_caps(program: Any, name: str, *, join: bool = False) -> None:
    """Refuse a parsed program beyond the service's caps, whatever format it came in.

    The caps are :data:`service.schemas.MAX_SEGMENTS` planned segments (cutting
    segments; with ``join``, cutting runs, each planned as one path, of at most
    :data:`service.schemas.MAX_BLOCKS` blocks in all) and
    :data:`service.schemas.MAX_CONTROL_POINTS` control points over all
    segments (every G-code line or arc is one segment). The
    JSON object form is checked by the request schema already; a file's text
    (G-code, DXF, JSON) only once it is read, here, before any planning.

    Raises
    ------
    ToolpathTooLarge
        Naming the cap and the count.
    """
    from service.schemas import MAX_BLOCKS, MAX_CONTROL_POINTS, MAX_SEGMENTS

    n_blocks = len(program.segments)
    if join and n_blocks > MAX_BLOCKS:
        raise ToolpathTooLarge(
            f"the toolpath has {n_blocks} cutting blocks, at most {MAX_BLOCKS} are "
            "accepted (cap MAX_BLOCKS)", file=name)
    n_segments = count_pieces(program) if join else n_blocks
    if n_segments > MAX_SEGMENTS:
        what = "rest-to-rest pieces (cutting runs and corners)" if join else "cutting segments"
        raise ToolpathTooLarge(
            f"the toolpath has {n_segments} {what}, at most {MAX_SEGMENTS} are "
            "accepted (cap MAX_SEGMENTS)", file=name)
    n_points = sum(int(len(segment.curve.control_points)) for segment in program.segments)
    if n_points > MAX_CONTROL_POINTS:
        raise ToolpathTooLarge(
            f"the toolpath has {n_points} control points, at most {MAX_CONTROL_POINTS} are "
            "accepted (cap MAX_CONTROL_POINTS)", file=name)


def load_program(toolpath: dict[str, Any], *, join: bool = False) -> Any:
    """Parse a request's toolpath into an :class:`optimizer.toolpath.program.Program`.

    Raises
    ------
    optimizer.errors.ToolpathError
        Malformed or invalid toolpath (with file/line/field where known).
    ToolpathTooLarge
        More segments or control points than the caps (:func:`check_program_caps`).
    """
    text, fmt, name = toolpath_source(toolpath)
    program = parse_toolpath(text, fmt, name)
    if not program.segments:
        raise ToolpathError("no cutting segments", file=name)
    check_program_caps(program, name, join=join)
    for index, segment in enumerate(program.segments):
        # the readers refuse these already; the request's program is checked once more
        problem = (zero_length_problem(segment.curve, index)
                   or discontinuity_problem(segment.curve, index))
        if problem is not None:
            raise ToolpathError(problem, file=name, line=segment.source_line,
                                 field=f"segments[{index}]")
    return program


def program_size(toolpath: dict[str, Any], *, join: bool = False) -> dict[str, Any]:
    """``n_segments`` (planned segments: with ``join``, cutting runs) and ``length_mm``
    (cutting length, rapids excluded) of a request's toolpath, parsed and checked by
    :func:`load_program`."""
    program = load_program(toolpath, join=join)
    return {"n_segments": count_pieces(program) if join else len(program.segments),
            "length_mm": float(sum(segment.curve.length for segment in program.segments))}


def program_length_mm(toolpath: dict[str, Any]) -> float:
    """Total cutting length of a request's toolpath, mm (rapids excluded)."""
    return float(program_size(toolpath)["length_mm"])


def min_motion_time_s(length_mm: float, limits: dict[str, Any] | None) -> float:
    """Lower bound of the motion time of a path, s: length over the fastest allowed feed.

    The path feed cannot exceed the tangential limit nor ``sqrt(vx^2 + vy^2)``
    with both axes at their velocity limits (defaults 2500 mm/s per axis):
    :attr:`optimizer.planning.limits.MachineLimits.fastest_feed_mm_s`, the bound
    ``contourfeed optimize`` checks too.
    """
    parsed = MachineLimits.from_dict(limits or {}, source="limits")
    return float(length_mm) / float(parsed.fastest_feed_mm_s)


def _segment_info(segment: Any, samples: int = 2001) -> dict[str, Any]:
    curve = segment.curve
    u0, u1 = curve.domain
    u = np.linspace(u0, u1, samples)
    points = np.asarray(curve(u))
    curvature = np.abs(np.asarray(curve.curvature(u)))
    finite = curvature[np.isfinite(curvature)]  # a cusp (zero speed) has no finite curvature
    lo = points.min(axis=0)
    hi = points.max(axis=0)
    return {
        "kind": segment.kind,
        "degree": int(curve.degree),
        "n_control_points": int(len(curve.control_points)),
        "length_mm": float(curve.length),
        "max_curvature_1_mm": float(np.max(finite)) if finite.size else None,
        "has_singular_points": bool(finite.size < curvature.size),
        "bounding_box_mm": [lo.tolist(), hi.tolist()],
        "source_line": segment.source_line,
    }


def path_info(toolpath: dict[str, Any]) -> dict[str, Any]:
    """Geometry summary of a toolpath: per-segment degree, length, curvature, box.

    The curvature maximum and the box come from 2001 samples per segment
    (uniform in the curve parameter), so they are lower bounds of the exact
    values; samples where the curve's speed vanishes (cusps, where curvature
    is undefined) are left out and flagged by ``has_singular_points``. The
    length is the curve's arc length.
    """
    program = load_program(toolpath)
    segments = [_segment_info(segment) for segment in program.segments]
    return {
        "n_segments": len(segments),
        "n_rapids": len(program.rapids),
        "total_length_mm": float(sum(s["length_mm"] for s in segments)),
        "segments": segments,
    }


# --- models ------------------------------------------------------------------------
def _model_roots(models_dir: Path | None = None) -> list[Path]:
    """The shipped registry (``models/registry/``), then the service's trained models.

    ``models_dir`` defaults to the process settings' ``<data_dir>/models``.
    """
    from service.settings import get_settings

    roots = [Path(REGISTRY_DIR)]
    roots.append(Path(models_dir) if models_dir is not None else get_settings().models_dir)
    return roots


_MODEL_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")


def _model_dir(model_id: str, models_dir: Path | None = None) -> Path:
    if not _MODEL_ID.match(model_id):  # never a path outside the model roots
        raise UnknownModel(f"no model {model_id!r}", field="model")
    for root in _model_roots(models_dir):
        candidate = root / model_id
        if (candidate / "card.json").is_file():
            return candidate
    raise UnknownModel(f"no model {model_id!r}", field="model")


def _read_card(model_dir: Path) -> dict[str, Any]:
    try:
        card = json.loads((model_dir / "card.json").read_text())
    except (OSError, ValueError) as err:
        reason = getattr(err, "strerror", None) or type(err).__name__  # no server path
        raise ModelFileError(f"unreadable model card: {reason}",
                             file=f"{model_dir.name}/card.json") from err
    if not isinstance(card, dict):
        raise ModelFileError("model card is not a JSON object",
                             file=f"{model_dir.name}/card.json")
    return card


def list_models(models_dir: Path | None = None) -> list[dict[str, Any]]:
    """Every model the service can use: ``{"id", "card"}`` per model, sorted by id."""
    found: dict[str, dict[str, Any]] = {}
    for root in _model_roots(models_dir):
        if not root.is_dir():
            continue
        for card_path in sorted(root.glob("*/card.json")):
            model_id = card_path.parent.name
            if model_id in found:
                continue
            try:
                found[model_id] = {"id": model_id, "card": _read_card(card_path.parent)}
            except ModelFileError as err:
                logger.warning("skipping model %s: %s", model_id, err)
    return [found[key] for key in sorted(found)]


def get_model(model_id: str, models_dir: Path | None = None) -> dict[str, Any]:
    """The card of one model; :class:`UnknownModel` if there is none."""
    return {"id": model_id, "card": _read_card(_model_dir(model_id, models_dir))}


@functools.lru_cache(maxsize=8)
def _load_model_cached(model_dir: str, card_mtime_ns: int) -> Any:
    logger.info("loading model %s", model_dir)
    return MachineModel.load(Path(model_dir))


def _load_model(model_id: str, models_dir: Path | None = None) -> Any:
    """The model with ``model_id``, loaded once per process (reloaded if its card changes)."""
    model_dir = _model_dir(model_id, models_dir)
    return _load_model_cached(str(model_dir), (model_dir / "card.json").stat().st_mtime_ns)


# --- optimization and prediction ---------------------------------------------------------
def optimize(request: dict[str, Any], models_dir: Path | None = None) -> dict[str, Any]:
    """Optimize the feedrate of a request's toolpath.

    Parameters
    ----------
    request : dict
        A validated ``OptimizeRequest``: ``toolpath``, ``tolerance_mm``,
        optional ``limits`` (``{"all"|"x"|"y": {...}, "feed_max_mm_s"}``, within
        :data:`optimizer.planning.limits.LIMIT_RANGES`), ``model``, ``time_limit_s`` and
        ``programmed_feed`` (cap each segment's feed at its F word).

    Returns
    -------
    dict
        :meth:`optimizer.planning.result.ProgramResult.to_dict`: ``status``, ``totals``
        and one result per cutting segment (profile at every 250 us sample).
    """
    program = load_program(request["toolpath"], join=bool(request.get("join", True)))
    limits = MachineLimits.from_dict(request.get("limits") or {}, source="limits", checked=True)
    tolerance_mm = check_tolerance_mm(request["tolerance_mm"])
    model = _load_model(request.get("model") or "default", models_dir)
    check_model_period(model, name=request.get("model") or "default")
    result = optimize_program(
        program,
        tolerance_mm,
        limits,
        model,
        request.get("time_limit_s"),
        programmed_feed=bool(request.get("programmed_feed", False)),
        join=bool(request.get("join", True)),
        path_tolerance_mm=request.get("path_tolerance_mm"),
        corner_deg=request.get("corner_angle_deg"),
        planner=request.get("planner") or "heuristic",
        solver=request.get("solver") or "ipopt",
    )
    out: dict[str, Any] = result.to_dict()
    return out


#: What the service's warm-up (:func:`service.jobs.kinds.warm_up`) optimizes: a 60 mm
#: diagonal, whose lag-mismatch error breaks 0.05 mm at full feed, so that the contour
#: pass (every compiled kernel) runs too.
WARM_UP_TOOLPATH = {"units": "mm", "segments": [
    {"degree": 1, "control_points": [[100.0, 100.0], [142.5, 142.5]]}]}


def warm_up_routes(model_id: str, models_dir: Path | None = None) -> None:
    """What the API process itself does before it hands a request to a solver: parse and
    measure a toolpath, read the model's card (imports worth about 2 s on the reference
    machine). Run at service start in a background thread; never raises."""
    try:
        min_motion_time_s(program_length_mm(WARM_UP_TOOLPATH), None)
        get_model(model_id, models_dir)
    except Exception as err:  # noqa: BLE001 - a warm-up failure must not stop the service
        logger.warning("route warm-up with model %r failed: %s", model_id, err)


def _model_period_s(model: Any) -> float:
    """The sample period a model works at, s (its card's; 250 us if it says none)."""
    return float(getattr(model, "sample_period_s", COMMAND_PERIOD_S))


def limit_report(curve: Any, profile: Any, limits: Any) -> dict[str, Any]:
    """Whether ``profile`` keeps within ``limits`` along ``curve``: the largest limit ratio
    and where (:func:`optimizer.planning.pipeline.check_limits`).

    A profile above the limits (a jump of the arc length, a feed no machine
    reaches) drives the model far outside its training data: its prediction
    means nothing. ``which`` is the limit of the largest ratio (``velocity``
    includes the tangential ``feed_max_mm_s``).
    """
    check = check_limits(curve, profile, limits)
    k = int(np.argmax(check.ratio))
    which = {1: "velocity", 2: "acceleration", 3: "jerk"}[int(check.order[k])]
    return {
        "within_limits": bool(check.ok),
        "max_limit_ratio": float(check.worst),
        "limit": which,
        "at_sample": k,
        "at_t_s": float(profile.t_s[k]),
        "at_s_mm": float(profile.s_mm[k]),
        "reached": check.reached,
    }


def limit_warning(index: int, report: dict[str, Any]) -> str | None:
    """One line for a segment whose profile breaks the limits (None when it does not)."""
    if report["within_limits"]:
        return None
    return (f"segment {index}: the profile reaches {report['max_limit_ratio']:.3g} times the "
            f"{report['limit']} limit at t = {report['at_t_s']:.6g} s (s = "
            f"{report['at_s_mm']:.6g} mm): the prediction is outside anything the model "
            "was trained on")


def predict(request: dict[str, Any], models_dir: Path | None = None) -> dict[str, Any]:
    """Predicted following and contour errors of one profile per cutting segment.

    Profiles are read at the model's sample period (a profile stating another
    one is refused, naming both) and checked against the axis limits (the
    request's ``limits`` if it has them, else the defaults): a profile beyond
    them is outside anything the model knows.

    Returns
    -------
    dict
        ``max_contour_error_mm`` over the program, ``within_limits`` (every
        segment), ``warnings`` and, per segment, the predicted ``ex_mm``,
        ``ey_mm``, ``contour_mm`` (one value per sample), their maximum and
        ``limits`` (:func:`limit_report`).
    """
    program = load_program(request["toolpath"])
    limits = MachineLimits.from_dict(request.get("limits") or {}, source="limits", checked=True)
    model = _load_model(request.get("model") or "default", models_dir)
    check_model_period(model, name=request.get("model") or "default")
    profiles = [
        TimedProfile.from_dict(profile, source=f"profiles[{index}]",
                                sample_period_s=_model_period_s(model),
                                period_of=f"the model {request.get('model') or 'default'!r}")
        for index, profile in enumerate(request["profiles"])
    ]
    for index, (segment, profile) in enumerate(zip(program.segments, profiles, strict=False)):
        try:
            profile.check_within(float(segment.curve.length))
        except ContourfeedError as err:
            raise type(err)(err.message, file=f"profiles[{index}]", field=err.field) from None
    predicted = predict_program(program, profiles, model)
    segments = []
    warnings = []
    for index, (errors, profile, segment) in enumerate(
            zip(predicted, profiles, program.segments, strict=True)):
        report = limit_report(segment.curve, profile, limits)
        warning = limit_warning(index, report)
        if warning is not None:
            warnings.append(warning)
        segments.append({
            "index": index,
            "sample_period_s": float(profile.sample_period_s),
            "n_samples": int(profile.n_samples),
            "duration_s": float(profile.duration_s),
            **errors.to_dict(),
            "limits": report,
        })
    judged: dict[str, Any] = {}
    tolerance_mm = request.get("tolerance_mm")
    if tolerance_mm is not None:
        worst = max(({"segment": s["index"], "sample": int(np.argmax(np.abs(s["contour_mm"])))}
                     for s in segments),
                    key=lambda w: abs(segments[w["segment"]]["contour_mm"][w["sample"]]))
        seg, k = segments[worst["segment"]], worst["sample"]
        value = float(abs(seg["contour_mm"][k]))
        profile = profiles[worst["segment"]]
        judged = {"within_tolerance": value <= tolerance_mm, "worst": {
            "segment": seg["index"], "at_sample": k, "at_t_s": float(profile.t_s[k]),
            "at_s_mm": float(profile.s_mm[k]), "contour_error_mm": value,
            "excess_mm": value - float(tolerance_mm), "ratio": value / float(tolerance_mm)}}
    return {
        "max_contour_error_mm": max((s["max_contour_error_mm"] for s in segments), default=0.0),
        "within_limits": not warnings,
        "warnings": warnings,
        **judged,
        "segments": segments,
    }


def _program_of(request: dict[str, Any], result: dict[str, Any]) -> Any:
    """The request's program, checked to be the one ``result`` answers: as many segments,
    or, for a joined result (segments carrying a planned ``path``), source segments that
    cover the program's cutting segments in order."""
    program = load_program(request["toolpath"], join=bool(request.get("join", True)))
    segments = result["segments"]
    if segments and all(s.get("path") for s in segments):
        covered = [tuple(s["path"]["source_segments"]) for s in segments]
        expected = [(a, b) for a, b in zip([0] + [c[1] for c in covered[:-1]],
                                           [c[1] for c in covered], strict=True)]
        if covered != expected or covered[-1][1] != len(program.segments):
            raise ResultMismatch("the result's planned paths do not cover the toolpath's "
                                 "cutting segments")
    elif len(segments) != len(program.segments):
        raise ResultMismatch("result and toolpath disagree on the number of segments")
    return program


def answer_result(request: dict[str, Any], result: dict[str, Any]) -> dict[str, Any]:
    """An optimize result as the JSON answer gives it: its profiles decimated
    (:func:`optimizer.planning.result.decimate_result`, every feed and error peak kept) unless the
    request asked for ``full_profiles``; the stored result, which the exports use, stays
    whole."""
    if request.get("full_profiles"):
        return result
    out: dict[str, Any] = decimate_result(result)
    return out


def export_result(request: dict[str, Any], result: dict[str, Any], fmt: str, *,
                  feed_mode: str = "g94", motion_mode: str = "g1") -> str:
    """A finished optimize result as setpoints CSV or G-code (what a CNC runs).

    The same text as ``contourfeed optimize --format csv|gcode`` writes for the
    same result (:func:`optimizer.export.export_csv`, :func:`optimizer.export.export_gcode`
    with the request's program: its retracts, plunges and rapids between the
    cutting segments). A result that is not ``ok`` starts with a WARNING comment.

    Parameters
    ----------
    request : dict
        The optimize request the result answers (its toolpath gives the curves
        and the non-cutting moves).
    result : dict
        :meth:`ProgramResult.to_dict` output.
    fmt : {"csv", "gcode"}
        ``csv``: :func:`optimizer.export.export_csv` (with the cut height) at every
        sample of every cutting segment; ``gcode``: one program ending in ``M2``.
    feed_mode, motion_mode : str
        ``gcode``: ``g94``/``g93`` feeds and ``g1`` chords or ``g5.2`` NURBS blocks
        (:func:`optimizer.export.export_gcode`'s ``inverse_time`` and ``motion_mode``).
    """
    program = _program_of(request, result)
    if fmt == "csv":
        text: str = export_csv(result, program)
    else:
        text = export_gcode(result, program, inverse_time=feed_mode == "g93",
                            motion_mode=motion_mode)
    return text


def plot_result(request: dict[str, Any], result: dict[str, Any]) -> bytes:
    """A finished optimize result as the PNG ``contourfeed optimize --plot`` writes.

    :func:`optimizer.plots.plot_optimization`: every segment run on the twin (its
    default machine) and the baselines planned again under the request's limits,
    so it takes about as long as the optimization did (in the API process, on a
    worker thread).
    """
    program = _program_of(request, result)
    parsed = ProgramResult.from_dict(result)
    limits = MachineLimits.from_dict(request.get("limits") or {}, source="limits")
    with tempfile.TemporaryDirectory() as tmp:
        png: Path = plot_optimization(program=program, result=parsed, limits=limits,
                                      out_dir=Path(tmp), name="result.png")
        return png.read_bytes()


# --- training ----------------------------------------------------------------------------
def validate_trace(trace_path: str | Path) -> dict[str, Any]:
    """Read a trace file (raises :class:`models.errors.TraceError`); its size and period."""
    trace = read_trace(Path(trace_path))
    return {"n_samples": int(len(trace.t_s)), "sample_period_s": float(trace.sample_period_s)}


def check_model(model_id: str, trace_path: str | Path, models_dir: Path | None = None,
                *, source: str | None = None) -> dict[str, Any]:
    """Whether model ``model_id`` still fits the machine ``trace_path`` was recorded on
    (:func:`models.model_check.check_model`)."""
    model = _load_model(model_id, models_dir)
    trace = read_trace(Path(trace_path))
    out: dict[str, Any] = check_model_on_trace(model, trace, source=source).to_dict()
    return out


def train_model(
    trace_path: str | Path, out_dir: str | Path, fit: dict[str, Any] | None = None
) -> dict[str, Any]:
    """Fit the NARX models of both axes on a trace and store them in ``out_dir``.

    The model is written to a temporary sibling folder and renamed into place,
    so a half-written model never appears in ``list_models``. ``fit`` holds
    keyword arguments of :func:`models.fit.fit_machine_model` (epochs, ...).
    """
    trace_file = Path(trace_path)
    trace = read_trace(trace_file)
    out = Path(out_dir)
    model, report = fit_machine_model(trace, name=out.name, progress=False,
                                      source=trace_file.name, **(fit or {}))
    staging = out.with_name(f".{out.name}.partial")
    if staging.exists():
        shutil.rmtree(staging)
    model.save(staging)
    if out.exists():
        shutil.rmtree(out)
    staging.rename(out)
    return {"model_id": out.name, "report": report.to_dict(), "card": _read_card(out)}
