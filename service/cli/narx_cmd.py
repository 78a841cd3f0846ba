"""NARX commands: ``train`` a model from recorded traces, ``predict`` a profile's errors."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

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
    segment: Annotated[int, typer.Option(help="Cutting segment the profile belongs to.")] = 0,
    out: Annotated[
        Path | None,
        typer.Option("--out", help="Per-sample errors (.csv or .parquet); default PATH.errors.csv"),
    ] = None,
) -> None:
    """Predict the following and contour errors of a timed profile with a NARX model."""
    from models.artifacts import get_model, load_model
    from optimizer.contour import predict_errors
    from optimizer.formats import load_toolpath
    from optimizer.profile import load_profile
    from optimizer.verify import pick_segment

    program = load_toolpath(path)
    curve = pick_segment(program, segment, source=str(path))
    prof = load_profile(profile, segment=segment)
    mdl = get_model() if model is None else load_model(model)
    pred = predict_errors(curve, prof, mdl)
    out = out or path.with_suffix(".errors.csv")
    _write_errors(out, prof.t_s, pred)
    k = pred.argmax_sample
    echo_json(
        {
            "model": mdl.card.get("name"),
            "samples": int(prof.n_samples),
            "max_contour_error_mm": pred.max_contour_error_mm,
            "rms_contour_error_mm": float(np.sqrt(np.mean(pred.contour_mm**2))),
            "max_contour_error_at_s": float(prof.t_s[k]),
            "max_following_error_mm": {
                "x": float(np.abs(pred.ex_mm).max()),
                "y": float(np.abs(pred.ey_mm).max()),
            },
            "out": str(out),
        }
    )


def _write_errors(out: Path, t_s: np.ndarray, pred: PredictedErrors) -> None:
    import pyarrow as pa

    table = pa.table(
        {"t_s": t_s, "ex_mm": pred.ex_mm, "ey_mm": pred.ey_mm, "contour_mm": pred.contour_mm}
    )
    if out.suffix == ".parquet":
        import pyarrow.parquet as pq

        pq.write_table(table, out)
    else:
        import pyarrow.csv as pcsv

        pcsv.write_csv(table, out)
