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
    """Run the paper's identification excitation on the twin and record the trace.

    A Parquet trace carries the machine's fingerprint in its metadata; a model
    trained on it records the fingerprint on its card.
    """
    import dataclasses

    from models.traces import write_trace
    from optimizer.excitation import identification_run
    from optimizer.verify import run_identification

    params = machine_params(machine)
    run = identification_run(samples, seed=seed)
    trace = dataclasses.replace(run_identification(run, params, seed=seed),
                                machine_fingerprint=params.fingerprint())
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
    seed: Annotated[int, typer.Option(help="Seed of the measurement noise and of the "
                                     "machine's day (payload, friction).")] = 0,
    tolerance: Annotated[
        float | None,
        typer.Option("--tolerance", help="Contour tolerance, mm: judge the run (exit 1 with "
                     "the place and size of the worst excess when the twin exceeds it)."),
    ] = None,
) -> None:
    """Run a timed profile on the twin; print the exact contour and following errors.

    A whole optimization result runs every segment, each on its own curve (one
    entry per segment, and the totals: the largest contour error, the total
    duration), unless --segment picks one. Profiles are sampled at the twin's
    command period. A joined result (cutting runs planned as one path) runs along
    its planned paths, and its contour error is the distance to the program as
    written (the chords, arcs and blocks of PATH). With --tolerance: exit 0 when
    every sample is within it, 1 (the worst excess on stderr) when not.
    """
    from models.traces import write_trace
    from optimizer.planning.chains import twin_error_to_program
    from optimizer.toolpath.formats import load_toolpath
    from optimizer.verify import verify_on_twin
    from service.cli._profiles import segment_runs, totals

    if tolerance is not None:
        from optimizer.planning.limits import check_tolerance_mm

        check_tolerance_mm(tolerance, field="--tolerance")
    params = machine_params(machine)
    program = load_toolpath(path)
    runs = segment_runs(program, path, profile, segment,
                        sample_period_s=float(params.command_period_s),
                        period_of="the twin")
    summaries = []
    worst: dict[str, float | int] | None = None
    for run in runs:
        check = verify_on_twin(run.curve, run.profile, params, seed=seed)
        summary = {"segment": run.index, **check.summary()}
        contour_mm = check.contour_error_mm
        if run.written is not None and len(run.written) > 1:
            # a joined run: the error that counts is to the program as written
            contour_mm = twin_error_to_program(run.curve, run.profile, list(run.written),
                                               params, seed=seed)
            summary["max_contour_error_to_planned_path_mm"] = summary["max_contour_error_mm"]
            summary["max_contour_error_mm"] = float(contour_mm.max())
            summary["rms_contour_error_mm"] = float(np.sqrt(np.mean(contour_mm**2)))
        if tolerance is not None:
            judged = judge_contour(contour_mm, run.profile, tolerance, run.index)
            summary["within_tolerance"] = judged["within_tolerance"]
            if worst is None or judged["excess_mm"] > worst["excess_mm"]:
                worst = judged
        if out is not None:
            target = out if len(runs) == 1 else out.with_name(
                f"{out.stem}.seg{run.index}{out.suffix}")
            write_trace(check.trace, target)
            summary["out"] = str(target)
        summaries.append(summary)
    result = summaries[0] if len(summaries) == 1 else totals(summaries)
    if worst is not None:
        result = {**result, "tolerance_mm": tolerance,
                  "within_tolerance": bool(worst["within_tolerance"]), "worst": worst}
    echo_json(result)
    if worst is not None and not worst["within_tolerance"]:
        typer.echo(
            f"the twin exceeds the tolerance {tolerance:g} mm: segment {worst['segment']}, "
            f"t = {worst['at_t_s']:.6g} s, s = {worst['at_s_mm']:.6g} mm: contour error "
            f"{worst['contour_error_mm']:.6g} mm, {worst['excess_mm'] * 1e3:.4g} um over "
            f"({worst['ratio']:.3f} x the tolerance)", err=True)
        raise typer.Exit(code=1)


def judge_contour(contour_mm: np.ndarray, profile: object, tolerance_mm: float,
                  segment: int) -> dict[str, float | int | bool]:
    """The worst sample of a run against a tolerance: where, how large, by how much over."""
    k = int(np.argmax(np.abs(contour_mm)))
    worst = float(abs(contour_mm[k]))
    return {
        "segment": segment,
        "within_tolerance": worst <= tolerance_mm,
        "contour_error_mm": worst,
        "excess_mm": worst - tolerance_mm,
        "ratio": worst / tolerance_mm,
        "at_sample": k,
        "at_t_s": float(profile.t_s[k]),  # type: ignore[attr-defined]
        "at_s_mm": float(profile.s_mm[k]),  # type: ignore[attr-defined]
    }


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
    from optimizer import plots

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
