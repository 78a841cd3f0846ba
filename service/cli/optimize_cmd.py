"""``contourfeed optimize``: the fastest feedrate within a contour tolerance."""

from __future__ import annotations

import json
from enum import Enum
from pathlib import Path
from typing import Annotated, Any

import typer

from service.cli._app import ToolpathArg, app, echo_json, user_errors
from service.cli.twin_cmd import machine_params

__all__ = ["optimize"]


class ExportFormat(str, Enum):  # noqa: UP042  (typer needs a str mixin)
    csv = "csv"
    gcode = "gcode"


def _load_model(model_dir: Path | None) -> Any:
    from optimizer.pipeline import load_default_model

    if model_dir is None:
        return load_default_model()
    from models.artifacts import MachineModel

    return MachineModel.load(model_dir)


@app.command("optimize")
@user_errors
def optimize(
    path: ToolpathArg,
    tolerance: Annotated[float, typer.Option("--tolerance", help="Contour tolerance, mm.")],
    out: Annotated[Path, typer.Option("--out", help="Where to write RESULT.json.")],
    model: Annotated[
        Path | None, typer.Option("--model", help="Model directory (default: shipped model).")
    ] = None,
    machine_limits: Annotated[
        Path | None,
        typer.Option("--machine-limits", help="limits.json (default 2500 mm/s, 25000 mm/s^2, "
                     "500000 mm/s^3 per axis)."),
    ] = None,
    export_format: Annotated[
        ExportFormat | None, typer.Option("--format", help="Also export as csv or gcode.")
    ] = None,
    export: Annotated[
        Path | None, typer.Option("--export", help="File for the --format export.")
    ] = None,
    time_limit: Annotated[
        float | None, typer.Option("--time-limit", help="Wall-clock budget, s.")
    ] = None,
    nlp: Annotated[
        bool, typer.Option("--nlp/--no-nlp", help="Also run the NLP (jerk-limited optimum "
                           "and polish); off by default while optimizer.nlp is in progress.")
    ] = False,
    plot: Annotated[
        Path | None,
        typer.Option("--plot", help="Folder for a PNG of the result: path coloured by feed, "
                     "feed against toppra's and the jerk-limited profile, predicted and twin "
                     "contour error against the tolerance, twin minus predicted, the binding "
                     "axis limit."),
    ] = None,
    machine: Annotated[
        Path | None,
        typer.Option("--machine", help="With --plot: JSON file overriding any subset of the "
                     "twin's parameters (the machine the model was trained for; default the "
                     "paper's)."),
    ] = None,
) -> None:
    """Optimize the feedrate of every cutting segment of PATH; print the totals as JSON.

    With --plot the result is also run on the machine twin (--machine, default the
    paper's machine) for the figure's actual contour error.
    """
    from optimizer.errors import ProfileError
    from optimizer.export import export_csv, export_gcode
    from optimizer.formats import load_toolpath
    from optimizer.limits import MachineLimits
    from optimizer.pipeline import optimize_program

    if (export_format is None) != (export is None):
        raise ProfileError("--format and --export go together", field="--export")
    if not tolerance > 0:
        raise ProfileError(f"must be > 0, got {tolerance}", field="--tolerance")
    if machine is not None and plot is None:
        raise ProfileError("the twin's machine is only used for the figure: add --plot DIR",
                           field="--machine")
    params = None if machine is None else machine_params(machine)  # fails before the solve
    program = load_toolpath(path)
    limits = MachineLimits() if machine_limits is None else MachineLimits.from_json(machine_limits)
    result = optimize_program(program, tolerance, limits, _load_model(model), time_limit,
                              use_nlp=nlp)
    data = result.to_dict()
    out.write_text(json.dumps(data, allow_nan=False))
    if export_format is not None and export is not None:
        text = export_csv(data) if export_format is ExportFormat.csv else export_gcode(data)
        export.write_text(text)
    summary = dict(data["totals"])
    summary["out"] = str(out)
    if plot is not None:
        from service.plots import plot_optimization

        plot.mkdir(parents=True, exist_ok=True)
        summary["plot"] = str(plot_optimization(
            program=program, result=result, limits=limits, out_dir=plot,
            name=f"{Path(path).stem}_{tolerance:g}mm.png", machine=params))
    summary["segments"] = [
        {k: s[k] for k in ("index", "status", "cycle_time_s", "solve_time_s", "margin_mm",
                           "min_achievable_contour_error_mm", "message")}
        | {"max_contour_error_mm": s["predicted"]["max_contour_error_mm"]}
        for s in data["segments"]
    ]
    echo_json(summary)
    if result.status.value == "infeasible":
        raise typer.Exit(code=1)
