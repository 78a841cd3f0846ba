"""NARX commands: ``train`` a model from recorded traces, ``predict`` a profile's errors."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import numpy as np
import typer

from service.cli._app import ProfileOpt, ToolpathArg, app, echo_json, user_errors

if TYPE_CHECKING:
    from optimizer.contour import PredictedErrors

logger = logging.getLogger(__name__)


@app.command()
@user_errors
def train(
    traces: Annotated[Path, typer.Argument(help="Trace file (.parquet or .csv) of the machine.")],
    out: Annotated[Path, typer.Option("--out", help="Model folder to write.")],
    epochs: Annotated[
        int, typer.Option(min=1, help="Max epochs of each training stage (early stopping).")
    ] = 200,
    name: Annotated[str | None, typer.Option(help="Model name in its card.")] = None,
    seed: Annotated[int, typer.Option(help="Seed of the initial weights.")] = 0,
    progress: Annotated[bool, typer.Option(help="Progress bars on stderr.")] = True,
) -> None:
    """Train one NARX per axis on the first half of TRACES, validate on the second half."""
    from models.fit import fit_machine_model
    from models.traces import read_trace

    trace = read_trace(traces)
    model, report = fit_machine_model(
        trace,
        name=name or out.name,
        series_parallel_epochs=epochs,
        parallel_epochs=epochs,
        random_state=seed,
        progress=progress,
        source=str(traces),
    )
    model.save(out)
    echo_json({"out": str(out), **report.to_dict()})


@app.command()
@user_errors
def predict(
    path: ToolpathArg,
    profile: ProfileOpt,
    model: Annotated[
        Path | None, typer.Option("--model", help="Model folder (default: the shipped model).")
    ] = None,
    segment: Annotated[
        int | None,
        typer.Option(help="Cutting segment the profile belongs to (a whole result: predict "
                     "only this one; default every segment)."),
    ] = None,
    machine_limits: Annotated[
        Path | None,
        typer.Option("--machine-limits", help="limits.json the profile is checked against "
                     "(default 2500 mm/s, 25000 mm/s^2, 500000 mm/s^3 per axis)."),
    ] = None,
    out: Annotated[
        Path | None,
        typer.Option("--out", help="Also write the per-sample errors here (.csv or "
                     ".parquet; several segments: a first column 'segment'); no file "
                     "without it."),
    ] = None,
) -> None:
    """Predict the following and contour errors of a timed profile with a NARX model.

    A whole optimization result predicts every segment, each on its own curve (one
    entry per segment and the totals), unless --segment picks one. Profiles are
    read at the model's sample period. Each profile is checked against the axis
    limits (--machine-limits): beyond them the prediction is outside anything the
    model was trained on, which is said in the output and on stderr.
    """
    from models.artifacts import get_model, load_model
    from optimizer.contour import predict_errors
    from optimizer.formats import load_toolpath
    from optimizer.limits import MachineLimits
    from service.cli._profiles import segment_runs, totals
    from service.engine import limit_report, limit_warning

    limits = MachineLimits() if machine_limits is None else MachineLimits.from_json(machine_limits)
    mdl = get_model() if model is None else load_model(model)
    program = load_toolpath(path)
    runs = segment_runs(program, path, profile, segment,
                        sample_period_s=float(mdl.sample_period_s),
                        period_of=f"the model {mdl.card.get('name')!r}")
    summaries: list[dict[str, Any]] = []
    predictions = []
    warnings = []
    for run in runs:
        prof = run.profile
        pred = predict_errors(run.curve, prof, mdl)
        predictions.append((run.index, prof.t_s, pred))
        report = limit_report(run.curve, prof, limits)
        warning = limit_warning(run.index, report)
        if warning is not None:
            warnings.append(warning)
        k = pred.argmax_sample
        summaries.append({
            "segment": run.index,
            "samples": int(prof.n_samples),
            "duration_s": float(prof.duration_s),
            "max_contour_error_mm": pred.max_contour_error_mm,
            "rms_contour_error_mm": float(np.sqrt(np.mean(pred.contour_mm**2))),
            "max_contour_error_at_s": float(prof.t_s[k]),
            "max_following_error_mm": {
                "x": float(np.abs(pred.ex_mm).max()),
                "y": float(np.abs(pred.ey_mm).max()),
            },
            "limits": report,
        })
    if out is not None:
        _write_errors(out, predictions)
    if len(summaries) == 1:
        summary: dict[str, Any] = summaries[0]
    else:
        summary = totals(summaries)
    summary = {"model": mdl.card.get("name"), **summary, "within_limits": not warnings,
               "warnings": warnings, "out": None if out is None else str(out)}
    echo_json(summary)
    for warning in warnings:
        typer.echo(f"warning: {warning}", err=True)


def _write_errors(out: Path, predictions: list[tuple[int, np.ndarray, PredictedErrors]]) -> None:
    """Per-sample errors; a first ``segment`` column when there are several segments."""
    import pyarrow as pa

    columns: dict[str, Any] = {}
    if len(predictions) > 1:
        columns["segment"] = np.concatenate(
            [np.full(t.size, index, dtype=np.int64) for index, t, _ in predictions])
    columns["t_s"] = np.concatenate([t for _, t, _ in predictions])
    for name in ("ex_mm", "ey_mm", "contour_mm"):
        columns[name] = np.concatenate([getattr(pred, name) for _, _, pred in predictions])
    table = pa.table(columns)
    if out.suffix == ".parquet":
        import pyarrow.parquet as pq

        pq.write_table(table, out)
    else:
        import pyarrow.csv as pcsv

        pcsv.write_csv(table, out)
