"""Paths and profiles: NURBS geometry, toolpath formats, feedrate profiles,
the toppra baseline, contour error and the feedrate NLP."""

from optimizer.errors import ProfileError, ToolpathError
from optimizer.export import export_csv, export_gcode
from optimizer.geometry.arclength import ArcLengthTable
from optimizer.geometry.examples import (
    arc_nurbs,
    butterfly_curve,
    circle,
    line_nurbs,
    polyline_nurbs,
    random_nurbs,
)
from optimizer.geometry.nurbs import DifferentialGeometry, Nurbs
from optimizer.geometry.projection import Projection, Projector, project
from optimizer.planning.contour import (
    ActualErrors,
    PredictedErrors,
    actual_errors,
    contour_error_estimate,
    predict_errors,
)
from optimizer.planning.result import ProgramResult, ResultStatus, SegmentResult, load_result
from optimizer.toolpath.formats import load_toolpath, parse_toolpath
from optimizer.toolpath.program import Program, RapidMove, Segment

__all__ = [
    "ActualErrors",
    "ArcLengthTable",
    "DifferentialGeometry",
    "Nurbs",
    "PredictedErrors",
    "ProfileError",
    "Program",
    "ProgramResult",
    "Projection",
    "Projector",
    "RapidMove",
    "ResultStatus",
    "Segment",
    "SegmentResult",
    "ToolpathError",
    "actual_errors",
    "arc_nurbs",
    "butterfly_curve",
    "circle",
    "contour_error_estimate",
    "export_csv",
    "export_gcode",
    "line_nurbs",
    "load_result",
    "load_toolpath",
    "parse_toolpath",
    "polyline_nurbs",
    "predict_errors",
    "project",
    "random_nurbs",
]
