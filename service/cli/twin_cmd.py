"""Machine-twin commands: ``identify``, ``simulate`` and ``plot``."""

from __future__ import annotations

import logging
from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import numpy as np
import typer

from models.constants import IDENTIFICATION_SAMPLES
from service.cli._app import ProfileOpt, ToolpathArg, app, echo_json, user_errors

if TYPE_CHECKING:
    from models.twin import MachineParams

logger = logging.getLogger(__name__)

MachineOpt = Annotated[
    Path | None,
    typer.Option("--machine", help="JSON file overriding any subset of the twin's parameters."),
]


def machine_params(path: Path | None) -> MachineParams:
    from models.twin import MachineParams

    base = MachineParams.default()
    return base if path is None else MachineParams.from_json(path, base=base)


@app.command()
@user_errors
def identify(
    out: Annotated[Path, typer.Option("--out", help="Trace file to write (.parquet or .csv).")],
    samples: Annotated[int, typer.Option(min=1000, help="Command samples (250 us).")] = (
        IDENTIFICATION_SAMPLES
    ),
    seed: Annotated[int, typer.Option(help="Seed of the random path, feed and noise.")] = 0,
    machine: MachineOpt = None,
) -> None:
    """Run the paper's identification excitation on the twin and record the trace."""
    from models.traces import write_trace
    from optimizer.excitation import identification_run
    from optimizer.verify import run_identification

    params = machine_params(machine)
    run = identification_run(samples, seed=seed)
    trace = run_identification(run, params, seed=seed)
    write_trace(trace, out)
    echo_json(
        {
            "out": str(out),
            "samples": trace.n_samples,
            "sample_period_s": trace.sample_period_s,
            "duration_s": float(trace.t_s[-1]),
            "max_following_error_mm": {
                "x": float(np.abs(trace.ex_mm).max()),
                "y": float(np.abs(trace.ey_mm).max()),
            },
            "excitation": run.report.to_dict(),
            "machine_fingerprint": params.fingerprint(),
        }
    )


@app.command()
@user_errors
def simulate(
    path: ToolpathArg,
    profile: ProfileOpt,
    segment: Annotated[
        int | None,
        typer.Option(help="Cutting segment the profile belongs to (a whole result: run only "
                     "this one; default every segment)."),
    ] = None,
    machine: MachineOpt = None,
    out: Annotated[
        Path | None,
        typer.Option("--out", help="Write the trace here (several segments: one file per "
                     "segment, OUT's name + .segK)."),
    ] = None,
    seed: Annotated[int, typer.Option(help="Seed of the measurement noise.")] = 0,
) -> None:
    """Run a timed profile on the twin; print the exact contour and following errors.

    A whole optimization result runs every segment, each on its own curve (one
    entry per segment, and the totals: the largest contour error, the total
    duration), unless --segment picks one. Profiles are sampled at the twin's
    command period. A joined result (cutting runs planned as one path) runs along
    its planned paths, and its contour error is the distance to the program as
    written (the chords, arcs and blocks of PATH).
    """
    from models.traces import write_trace
    from optimizer.chains import twin_error_to_program
    from optimizer.formats import load_toolpath
    from optimizer.verify import verify_on_twin
    from service.cli._profiles import segment_runs, totals

    params = machine_params(machine)
    program = load_toolpath(path)
    runs = segment_runs(program, path, profile, segment,
                        sample_period_s=float(params.command_period_s),
                        period_of="the twin")
    summaries = []
    for run in runs:
        check = verify_on_twin(run.curve, run.profile, params, seed=seed)
        summary = {"segment": run.index, **check.summary()}
        if run.written is not None and len(run.written) > 1:
            # a joined run: the error that counts is to the program as written
            err = twin_error_to_program(run.curve, run.profile, list(run.written), params,
                                        seed=seed)
            summary["max_contour_error_to_planned_path_mm"] = summary["max_contour_error_mm"]
            summary["max_contour_error_mm"] = float(err.max())
            summary["rms_contour_error_mm"] = float(np.sqrt(np.mean(err**2)))
        if out is not None:
            target = out if len(runs) == 1 else out.with_name(
                f"{out.stem}.seg{run.index}{out.suffix}")
            write_trace(check.trace, target)
            summary["out"] = str(target)
        summaries.append(summary)
    echo_json(summaries[0] if len(summaries) == 1 else totals(summaries))


class PlotKind(StrEnum):
    friction = "friction"
    cogging = "cogging"
    identification = "identification"
    velocity = "velocity"
    following = "following"
    all = "all"


@app.command()
@user_errors
def plot(
    kind: Annotated[PlotKind, typer.Argument(help="Which figure (all: every one).")],
    out: Annotated[Path, typer.Option("--out", help="Folder for the PNG files.")] = Path("plots"),
    trace: Annotated[
        Path | None,
        typer.Option("--trace", help="Identification trace (else a fresh default run)."),
    ] = None,
    machine: MachineOpt = None,
) -> None:
    """Write the paper's figures as PNGs: friction map (fig. 5), cogging (fig. 6),
    identification path (fig. 9), velocity demand (fig. 10), following errors (fig. 11)."""
    from service import plots

    params = machine_params(machine)
    out.mkdir(parents=True, exist_ok=True)
    written: list[str] = []
    kinds = [k for k in PlotKind if k is not PlotKind.all] if kind is PlotKind.all else [kind]
    needs_trace = {PlotKind.identification, PlotKind.velocity, PlotKind.following}
    tr = None
    if needs_trace & set(kinds):
        if trace is not None:
            from models.traces import read_trace

            tr = read_trace(trace)
        else:
            from optimizer.excitation import identification_run
            from optimizer.verify import run_identification

            tr = run_identification(identification_run(), params, seed=0)
    for k in kinds:
        written.append(str(plots.PLOTTERS[k.value](params=params, trace=tr, out_dir=out)))
    echo_json({"written": written})
