"""NARX commands: ``train`` a model from recorded traces, ``predict`` a profile's errors."""

from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import numpy as np
import typer

from service.cli._app import ProfileOpt, ToolpathArg, app, echo_json, user_errors

if TYPE_CHECKING:
    from optimizer.planning.contour import PredictedErrors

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
    coverage: Annotated[
        float, typer.Option(min=0.5, max=0.9999, help="Coverage of the calibrated margin, "
                            "per 0.25 s window of the validation half.")
    ] = 0.99,
    machine: Annotated[
        Path | None,
        typer.Option("--machine", help="Machine JSON the trace was recorded on, when the "
                     "trace does not carry its fingerprint (a CSV; identify's Parquet does)."),
    ] = None,
) -> None:
    """Train one NARX per axis on the first half of TRACES, validate on the second half.

    Says first (stderr) at which sample period the trace is: the model works at
    that period only, and optimize/predict refuse a model whose period is not the
    command period (250 us). The second half also calibrates the margin
    (split-conformal, --coverage).
    """
    from models.constants import COMMAND_PERIOD_S
    from models.fit import fit_machine_model
    from models.traces import read_trace

    trace = read_trace(traces)
    fingerprint = None
    if machine is not None:
        from service.cli.twin_cmd import machine_params

        fingerprint = machine_params(machine).fingerprint()
    period = trace.sample_period_s
    seconds = trace.n_samples * period
    if abs(period - COMMAND_PERIOD_S) <= 1e-6 * COMMAND_PERIOD_S:
        typer.echo(f"trace {traces}: {trace.n_samples} samples at {period * 1e6:.6g} us "
                   f"({seconds:.1f} s), the command period: the model will plan and "
                   "predict at it", err=True)
    else:
        typer.echo(f"warning: trace {traces}: {trace.n_samples} samples at "
                   f"{period * 1e6:.6g} us ({seconds:.1f} s), not the command period "
                   f"{COMMAND_PERIOD_S * 1e6:g} us: the model's delays will mean "
                   f"{period * 1e6:.6g} us steps and optimize/predict will refuse it; record "
                   "every command for a model they can use", err=True)
    model, report = fit_machine_model(
        trace,
        name=name or out.name,
        series_parallel_epochs=epochs,
        parallel_epochs=epochs,
        random_state=seed,
        progress=progress,
        source=str(traces),
        coverage=coverage,
        machine_fingerprint=fingerprint,
    )
    model.save(out)
    cal = model.card.get("calibration") or {}
    if not cal:
        typer.echo(f"warning: no calibrated margin: the validation half holds "
                   f"{(trace.n_samples - trace.n_samples // 2) * period / 0.25:.0f} windows of "
                   f"0.25 s, coverage {coverage:g} needs at least "
                   f"{math.ceil(coverage / (1.0 - coverage))}; the optimizer keeps the "
                   "validation worst case as its margin", err=True)
    echo_json({"out": str(out), "sample_period_s": period, **report.to_dict(),
               "machine_fingerprint": model.card["training_data"].get("machine_fingerprint"),
               "calibration": {k: cal.get(k) for k in ("method", "coverage", "margin_mm",
                                                       "n_calibration")}})


@app.command("check-model")
@user_errors
def check_model_cmd(
    trace: Annotated[Path, typer.Argument(help="Trace recorded on the machine (.parquet or "
                                          ".csv): the identification run or any program.")],
    model: Annotated[
        Path | None, typer.Option("--model", help="Model folder (default: the shipped model).")
    ] = None,
) -> None:
    """Does the model still fit the machine? Exit 0 fits, 1 does not fit, 2 bad input.

    Runs the model free on TRACE and compares its contour-error residual, per 0.25 s
    window, with the card's calibrated margin (models.model_check): run it after a
    maintenance, a new fixture, a season.
    """
    from models.artifacts import get_model, load_model
    from models.model_check import check_model
    from models.traces import read_trace

    mdl = get_model() if model is None else load_model(model)
    tr = read_trace(trace)
    result = check_model(mdl, tr, source=str(trace))
    echo_json({"model": mdl.card.get("name"), "trace": str(trace), **result.to_dict()})
    if not result.fits:
        typer.echo(f"the model does not fit this machine: {result.reason}", err=True)
        raise typer.Exit(code=1)
    typer.echo(f"the model fits: {result.reason}", err=True)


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
    from models.artifacts import check_model_period, get_model, load_model
    from optimizer.planning.contour import predict_errors
    from optimizer.planning.limits import MachineLimits
    from optimizer.toolpath.formats import load_toolpath
    from service.cli._profiles import segment_runs, totals
    from service.engine import limit_report, limit_warning

    limits = MachineLimits() if machine_limits is None else MachineLimits.from_json(machine_limits)
    mdl = get_model() if model is None else load_model(model)
    check_model_period(mdl, name=None if model is None else str(model))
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
