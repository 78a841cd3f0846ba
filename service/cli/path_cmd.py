"""``contourfeed path ...``: look at toolpath files (JSON, LinuxCNC G-code, DXF)."""

from __future__ import annotations

from typing import Annotated, Any

import numpy as np
import typer

from optimizer.toolpath.formats import load_toolpath
from optimizer.toolpath.program import Program, Segment
from service.cli._app import ToolpathArg, app, echo_json, user_errors

__all__ = ["path_app", "program_info", "segment_info"]

path_app = typer.Typer(
    name="path",
    help="Inspect toolpaths: JSON, LinuxCNC G-code (.ngc/.nc/.gcode/.tap) and DXF.",
    no_args_is_help=True,
)
app.add_typer(path_app, name="path")

#: Parameter samples per control point (at least MIN_SAMPLES) for curvature and bounds.
SAMPLES_PER_CONTROL_POINT = 200
MIN_SAMPLES = 4001


def segment_info(index: int, segment: Segment) -> dict[str, Any]:
    """JSON-ready summary of one cutting segment.

    ``max_curvature_1_mm`` is the largest finite ``|curvature|`` over a dense,
    uniform parameter sampling (``SAMPLES_PER_CONTROL_POINT`` per control
    point, at least ``MIN_SAMPLES``); points where the curve has zero speed
    (coincident control points) have no curvature and are left out.
    ``bounding_box_mm`` is ``[[x_min, y_min], [x_max, y_max]]`` of the same
    samples.
    """
    curve = segment.curve
    u0, u1 = curve.domain
    n = max(MIN_SAMPLES, SAMPLES_PER_CONTROL_POINT * curve.n_control_points)
    u = np.linspace(u0, u1, n)
    with np.errstate(all="ignore"):
        kappa = np.abs(np.asarray(curve.curvature(u), dtype=float))
    finite = kappa[np.isfinite(kappa)]
    points = np.asarray(curve(u), dtype=float)[:, :2]
    return {
        "index": index,
        "kind": segment.kind,
        "degree": int(curve.degree),
        "n_control_points": int(curve.n_control_points),
        "rational": bool(curve.is_rational),
        "length_mm": float(curve.length),
        "max_curvature_1_mm": float(finite.max()) if finite.size else None,
        "bounding_box_mm": [points.min(axis=0).tolist(), points.max(axis=0).tolist()],
        "source_line": segment.source_line,
        "feed_mm_min": segment.feed_mm_min,
    }


def program_info(program: Program) -> dict[str, Any]:
    """JSON-ready summary of a program: counts, total length and per-segment figures."""
    segments = [segment_info(i, s) for i, s in enumerate(program.segments)]
    return {
        "source": program.source,
        "units": program.units,
        "n_segments": program.n_segments,
        "n_rapids": sum(r.kind == "rapid" for r in program.rapids),
        "n_plunges": sum(r.kind == "plunge" for r in program.rapids),
        "cutting_length_mm": float(sum(s["length_mm"] for s in segments)),
        "segments": segments,
    }


@path_app.command("info")
@user_errors
def info(
    file: ToolpathArg,
    fmt: Annotated[
        str | None,
        typer.Option("--format", help="json, gcode or dxf (default: from the file suffix)."),
    ] = None,
) -> None:
    """Print a JSON summary of a toolpath: segments, degrees, lengths, curvature, bounds."""
    program = load_toolpath(file, fmt)
    echo_json(program_info(program))
