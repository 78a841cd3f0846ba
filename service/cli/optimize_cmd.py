"""``contourfeed optimize``: the fastest feedrate within a contour tolerance."""

from __future__ import annotations

import contextlib
import json
import math
import sys
from collections.abc import Callable, Iterator
from enum import Enum
from pathlib import Path
from typing import Annotated, Any

import typer

from service.cli._app import ToolpathArg, app, echo_json, user_errors
from service.cli.twin_cmd import machine_params

__all__ = ["MAX_MOTION_S", "optimize"]

#: Longest motion (at the fastest feed the limits allow) ``optimize`` plans by default,
#: s: generous (the service refuses above 600 s), but not hours of 250 us samples.
MAX_MOTION_S = 3600.0


class ExportFormat(str, Enum):  # noqa: UP042  (typer needs a str mixin)
    csv = "csv"
    gcode = "gcode"


class FeedMode(str, Enum):  # noqa: UP042  (typer needs a str mixin)
    g93 = "g93"
    g94 = "g94"


class MotionMode(str, Enum):  # noqa: UP042  (typer needs a str mixin)
    g1 = "g1"
    g5_2 = "g5.2"


def _load_model(model_dir: Path | None) -> Any:
    """The model, refused (exit 2) when its sample period is not the command period."""
    from models.artifacts import MachineModel, check_model_period
    from optimizer.planning.pipeline import load_default_model

    model = load_default_model() if model_dir is None else MachineModel.load(model_dir)
    check_model_period(model, name=None if model_dir is None else str(model_dir))
    return model


ToleranceOpt = Annotated[float, typer.Option("--tolerance", help="Contour tolerance, mm.")]
OutOpt = Annotated[Path, typer.Option("--out", help="Where to write RESULT.json.")]
ModelOpt = Annotated[
    Path | None, typer.Option("--model", help="Model directory (default: shipped model).")]
MachineLimitsOpt = Annotated[
    Path | None,
    typer.Option("--machine-limits", help="limits.json (default 2500 mm/s, 25000 mm/s^2, "
                 "500000 mm/s^3 per axis).")]
ExportFormatOpt = Annotated[
    ExportFormat | None, typer.Option("--format", help="Also export as csv or gcode.")]
ExportOpt = Annotated[Path | None, typer.Option("--export", help="File for the --format export.")]
TimeLimitOpt = Annotated[float | None, typer.Option("--time-limit", help="Wall-clock budget, s.")]
PlannerOpt = Annotated[
    str, typer.Option("--planner", help="heuristic (first pass + retime) or nlp (the "
                      "receding-horizon OCP from the heuristic's profile, kept where "
                      "shorter and it holds).")]
SolverOpt = Annotated[str, typer.Option("--solver", help="The NLP's solver: ipopt or fatrop.")]
PlotOpt = Annotated[
    Path | None,
    typer.Option("--plot", help="Folder for a PNG of the result: path coloured by feed, "
                 "feed against toppra's and the jerk-limited profile, predicted and twin "
                 "contour error against the tolerance, twin minus predicted, the binding "
                 "axis limit.")]
MachineOpt = Annotated[
    Path | None,
    typer.Option("--machine", help="The machine the program is for (JSON overriding any "
                 "subset of the twin's parameters): warns when the model was trained on "
                 "another machine; with --plot, the twin of the figure (default the "
                 "paper's).")]
ProgrammedFeedOpt = Annotated[
    bool, typer.Option("--programmed-feed/--no-programmed-feed",
                       help="Cap each segment's feed at its programmed F word (where it "
                       "has one) as well as at the limits.")]
ExportAnywayOpt = Annotated[
    bool, typer.Option("--export-anyway", help="Write the --export file even when the "
                       "result is not ok (it then starts with a WARNING comment).")]
MaxMotionOpt = Annotated[
    float, typer.Option("--max-motion", help="Refuse, before planning, a toolpath whose "
                        "motion at the fastest allowed feed is longer than this, s.")]
JoinOpt = Annotated[
    bool, typer.Option("--join/--no-join",
                       help="Plan every cutting run (blocks joined end to start, no rapid "
                       "or plunge between) as one smooth path within the tolerance; "
                       "--no-join plans every block from rest to rest.")]
PathToleranceOpt = Annotated[
    float | None,
    typer.Option("--path-tolerance", help="With --join: the share of the tolerance the "
                 "planned path may deviate from the program as written, mm (default: "
                 "chosen per run, about a tenth of tolerance minus margin, or 0.62 chord "
                 "sagittas for G1 chains).")]
CornerOpt = Annotated[
    float, typer.Option("--corner-angle", help="With --join: a turn sharper than this "
                        "between blocks is a corner, planned as a stop, deg.")]
ProgressOpt = Annotated[
    bool, typer.Option("--progress/--no-progress", help="Progress bar on stderr.")]
FeedModeOpt = Annotated[
    FeedMode, typer.Option("--feed-mode", help="G-code export: g93 (inverse time, each "
                           "G1 piece's F is 1 / its minutes in the plan: the controller "
                           "keeps the plan's timing) or g94 (mm/min, the piece's mean "
                           "feed).")]
MotionModeOpt = Annotated[
    MotionMode, typer.Option("--motion-mode", help="G-code export: g1 (the path as G1 "
                             "chords within 1 um) or g5.2 (the planned path itself as "
                             "LinuxCNC G5.2 NURBS blocks, one polynomial piece each, with the "
                             "plan's mean feed per block; needs --feed-mode g94).")]
FullProfilesOpt = Annotated[
    bool, typer.Option("--full-profiles/--decimated-profiles",
                       help="RESULT.json with every 250 us sample of every profile; by "
                       "default a result of more samples than the JSON keeps is decimated "
                       "keeping every feed and error peak (the result says so; simulate "
                       "and exports need the full profiles).")]


def _check_options(*, tolerance: float, export_format: ExportFormat | None,
                   export: Path | None, export_anyway: bool, planner: str, solver: str,
                   time_limit: float | None, max_motion: float, join: bool,
                   path_tolerance: float | None, feed_mode: FeedMode = FeedMode.g94,
                   motion_mode: MotionMode = MotionMode.g1) -> None:
    """Refuse inconsistent or out-of-range options, naming the option (exit 2)."""
    from optimizer.errors import ProfileError
    from optimizer.planning.limits import check_tolerance_mm

    if motion_mode is MotionMode.g5_2 and feed_mode is FeedMode.g93:
        raise ProfileError("G5.2 NURBS blocks carry G94 feeds (mm/min): LinuxCNC has no "
                           "inverse-time (G93) NURBS; use --feed-mode g94 with --motion-mode "
                           "g5.2", field="--motion-mode")
    if (export_format is None) != (export is None):
        raise ProfileError("--format and --export go together", field="--export")
    if export_anyway and export is None:
        raise ProfileError("--export-anyway goes with --format and --export",
                           field="--export-anyway")
    check_tolerance_mm(tolerance, field="--tolerance")
    if planner not in ("heuristic", "nlp"):
        raise ProfileError(f"must be heuristic or nlp, got {planner!r}", field="--planner")
    if solver not in ("ipopt", "fatrop"):
        raise ProfileError(f"must be ipopt or fatrop, got {solver!r}", field="--solver")
    if time_limit is not None and not (math.isfinite(time_limit) and time_limit > 0):
        raise ProfileError(f"must be a number of seconds > 0, got {time_limit}",
                           field="--time-limit")
    if not (math.isfinite(max_motion) and max_motion > 0):
        raise ProfileError(f"must be a number of seconds > 0, got {max_motion}",
                           field="--max-motion")
    if path_tolerance is not None and not join:
        raise ProfileError("--path-tolerance goes with --join", field="--path-tolerance")


def _write_export(data: dict[str, Any], program: Any, reason: str | None,
                  export_format: ExportFormat | None, export: Path | None,
                  export_anyway: bool, feed_mode: FeedMode,
                  motion_mode: MotionMode = MotionMode.g1) -> str:
    """Write the --format export (unless the result is not ok without --export-anyway).

    Returns the note the error line of a not-ok result ends with ("" otherwise).
    """
    from optimizer.export import export_csv, export_gcode

    if export_format is None or export is None:
        return ""
    kind = "CSV" if export_format is ExportFormat.csv else "G-code"
    if reason is not None and not export_anyway:
        return f"; the {kind} export {export} was not written (--export-anyway writes it)"
    text = (export_csv(data, program) if export_format is ExportFormat.csv else
            export_gcode(data, program, inverse_time=feed_mode is FeedMode.g93,
                         motion_mode=motion_mode.value))
    export.write_text(text)
    if reason is None:
        return ""
    return (f"; the {kind} export {export} was written anyway "
            "(--export-anyway), with a WARNING header")


def _margin_entry(card: dict[str, Any]) -> dict[str, Any]:
    """RESULT.json's ``margin``: the card's calibrated (split-conformal) margin, if any."""
    from models.artifacts import model_margin

    calibrated = model_margin(card)
    return ({"method": "split-conformal", "margin_mm": calibrated[0],
             "coverage": calibrated[1]} if calibrated is not None
            else {"method": "validation worst case", "coverage": None})


def _not_ok_summary(data: dict[str, Any]) -> dict[str, Any]:
    """The first :data:`MAX_LISTED` segments that are not ok, and how many were left off."""
    bad = [s for s in data["segments"] if s["status"] != "ok"]
    out: dict[str, Any] = {"segments_not_ok": [
        {k: s[k] for k in ("index", "source_line", "status", "message")}
        for s in bad[:MAX_LISTED]]}
    if len(bad) > MAX_LISTED:
        out["segments_not_ok_left_off"] = len(bad) - MAX_LISTED
    return out


@app.command("optimize")
@user_errors
def optimize(
    path: ToolpathArg,
    tolerance: ToleranceOpt,
    out: OutOpt,
    model: ModelOpt = None,
    machine_limits: MachineLimitsOpt = None,
    export_format: ExportFormatOpt = None,
    export: ExportOpt = None,
    time_limit: TimeLimitOpt = None,
    planner: PlannerOpt = "heuristic",
    solver: SolverOpt = "ipopt",
    plot: PlotOpt = None,
    machine: MachineOpt = None,
    programmed_feed: ProgrammedFeedOpt = False,
    export_anyway: ExportAnywayOpt = False,
    max_motion: MaxMotionOpt = MAX_MOTION_S,
    join: JoinOpt = True,
    path_tolerance: PathToleranceOpt = None,
    corner_deg: CornerOpt = 30.0,
    progress: ProgressOpt = True,
    feed_mode: FeedModeOpt = FeedMode.g94,
    motion_mode: MotionModeOpt = MotionMode.g1,
    full_profiles: FullProfilesOpt = False,
) -> None:
    """Optimize the feedrate of PATH; print the totals as JSON.

    By default every cutting run (blocks joined end to start) is planned as one
    smooth path within the tolerance: the planned path's certified deviation from
    the program as written, the predicted contour error and the model margin
    together stay within --tolerance (RESULT.json: path_deviation_mm,
    dynamic_error_mm, margin_mm).

    RESULT.json is always written; above 40,000 samples of profiles in all (10 s of
    motion) they are decimated in it, every feed and error peak kept ("profiles" says
    by how much), unless --full-profiles (what simulate needs). A result that is not
    ok (infeasible, time_limit, solver_failed: do not run it) exits 1 with its status
    and reason on stderr, and the --export file is not written unless --export-anyway
    is given. Bad input exits 2. With --plot the result is also run on the machine twin
    (--machine, default the paper's machine) for the figure's actual contour error.
    """
    from models.artifacts import machine_mismatch_warning
    from optimizer.export import not_ok_reason
    from optimizer.planning.limits import MachineLimits
    from optimizer.planning.pipeline import optimize_program
    from optimizer.planning.result import decimate_result
    from optimizer.toolpath.formats import load_toolpath

    _check_options(tolerance=tolerance, export_format=export_format, export=export,
                   export_anyway=export_anyway, planner=planner, solver=solver,
                   time_limit=time_limit, max_motion=max_motion, join=join,
                   path_tolerance=path_tolerance, feed_mode=feed_mode,
                   motion_mode=motion_mode)
    params = None if machine is None else machine_params(machine)  # fails before the solve
    program = load_toolpath(path)
    limits = MachineLimits() if machine_limits is None else MachineLimits.from_json(machine_limits)
    _check_motion(program, limits, programmed_feed, max_motion, str(path))
    mdl = _load_model(model)
    warnings: list[str] = []
    if params is not None:
        mismatch = machine_mismatch_warning(mdl.card, params.fingerprint(), str(machine))
        if mismatch is not None:
            warnings.append(mismatch)
    with _progress_bar(progress, float(sum(s.curve.length for s in program.segments))) as bar:
        result = optimize_program(program, tolerance, limits, mdl, time_limit,
                                  programmed_feed=programmed_feed, join=join,
                                  path_tolerance_mm=path_tolerance, corner_deg=corner_deg,
                                  progress=bar, planner=planner, solver=solver)
    data = result.to_dict()
    if warnings:
        data["warnings"] = list(data.get("warnings", [])) + warnings
    data["margin"] = _margin_entry(mdl.card)
    written = data if full_profiles else decimate_result(data)
    out.write_text(json.dumps(written, allow_nan=False))
    reason = not_ok_reason(data)
    export_note = _write_export(data, program, reason, export_format, export, export_anyway,
                                feed_mode, motion_mode)
    summary = dict(data["totals"])
    summary["out"] = str(out)
    summary["margin"] = data["margin"]
    if "profiles" in written:
        summary["profiles"] = written["profiles"]
    if warnings:
        summary["warnings"] = warnings
    if export is not None:
        summary["export"] = str(export) if reason is None or export_anyway else None
    if plot is not None:
        from optimizer.plots import plot_optimization

        plot.mkdir(parents=True, exist_ok=True)
        summary["plot"] = str(plot_optimization(
            program=_planned_program(program, result), result=result, limits=limits,
            out_dir=plot,
            name=f"{Path(path).stem}_{tolerance:g}mm.png", machine=params))
    summary.update(_not_ok_summary(data))
    echo_json(summary)
    for warning in warnings:
        typer.echo(f"warning: {warning}", err=True)
    if reason is not None:
        typer.echo(f"error: result status {reason}; the result is in {out}{export_note}",
                   err=True)
        raise typer.Exit(code=1)


def _planned_program(program: Any, result: Any) -> Any:
    """The program the result's profiles run along: a joined result's planned paths (the
    figure's twin error is then to the planned path; ``simulate`` measures the program as
    written)."""
    from optimizer.toolpath.program import Program, Segment

    if all(s.path is None for s in result.segments):
        return program
    return Program(tuple(Segment(s.path.curve, source_line=s.source_line)
                         for s in result.segments), source=program.source)


#: Segments that are not ok listed in the printed summary (the rest: a count; every
#: segment is in RESULT.json).
MAX_LISTED = 10


@contextlib.contextmanager
def _progress_bar(enabled: bool, length_mm: float) -> Iterator[Callable[[float], None] | None]:
    """A tqdm bar on stderr over the program's length, or None (no bar)."""
    if not enabled:
        yield None
        return
    from tqdm import tqdm

    with tqdm(total=round(length_mm, 1), unit="mm", file=sys.stderr, leave=False,
              desc="optimize", disable=None) as bar:

        def update(fraction: float) -> None:
            bar.update(round(fraction * length_mm, 1) - bar.n)

        yield update


def _check_motion(program: Any, limits: Any, programmed_feed: bool, max_motion_s: float,
                  source: str) -> None:
    """Refuse a program whose motion at the fastest allowed feed exceeds ``max_motion_s``.

    The planner samples every 250 us: a program that needs hours of motion
    (a feed limit of micrometres per second) would exhaust the memory.
    """
    from optimizer.errors import ProfileError

    fastest = limits.fastest_feed_mm_s
    motion_s = 0.0
    for seg in program.segments:
        feed = fastest
        if programmed_feed and seg.feed_mm_min is not None:
            feed = min(feed, seg.feed_mm_min / 60.0)
        motion_s += float(seg.curve.length) / feed
    if motion_s > max_motion_s:
        raise ProfileError(
            f"the toolpath needs at least {motion_s:.4g} s of motion at these limits "
            f"(fastest feed {fastest:.4g} mm/s); at most {max_motion_s:g} s are planned "
            "(--max-motion raises it)", file=source)
