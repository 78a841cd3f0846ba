"""Request and response bodies of the REST API (pydantic v2).

Constraints live in ``Field(...)`` so they show in the OpenAPI document:
finite numbers only, positive tolerance and limits, caps on segments, control
points, profile samples and batch items. What JSON Schema cannot say (a knot
vector's length, G-code syntax) is checked by the optimizer's own readers,
whose :class:`~optimizer.errors.ToolpathError` the service answers with 422.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Discriminator,
    Field,
    Tag,
    model_validator,
)
from pydantic_core import PydanticCustomError

__all__ = [
    "MAX_BLOCKS",
    "MAX_SEGMENTS",
    "MAX_CONTROL_POINTS",
    "MAX_PROFILE_SAMPLES",
    "MAX_BATCH_ITEMS",
    "MAX_TEXT_CHARS",
    "NurbsSegment",
    "SingleSegmentToolpath",
    "ToolpathDocument",
    "ToolpathText",
    "Toolpath",
    "AxisLimits",
    "MachineLimits",
    "OptimizeRequest",
    "OptimizeResult",
    "TimedProfile",
    "FeedTableProfile",
    "PredictRequest",
    "PredictResult",
    "PathInfoRequest",
    "JobSubmit",
    "JobStatus",
    "JobItemStatus",
    "JobResult",
    "ModelInfo",
    "ModelList",
    "ErrorInfo",
    "ErrorBody",
    "Health",
]

#: Cutting segments per toolpath.
MAX_SEGMENTS = 1000
#: Cutting blocks (G1 chords, arcs, NURBS blocks) of a program planned with ``join``: they
#: are fitted into few smooth paths, so many more are accepted than planned segments.
MAX_BLOCKS = 20_000
#: Control points per toolpath (all segments together).
MAX_CONTROL_POINTS = 50_000
#: Samples per timed profile (200 s at 250 us).
MAX_PROFILE_SAMPLES = 800_000
#: Items per batch job.
MAX_BATCH_ITEMS = 500
#: Characters of a G-code/DXF/JSON toolpath text.
MAX_TEXT_CHARS = 8_000_000

# The toolpath bounds are optimizer.toolpath.formats.bounds' (the readers apply them to every
# format, this object form included); restated here so the OpenAPI document shows
# them without the service importing the optimizer at start-up.
# tests/service/test_toolpath_limits.py checks that the two agree.
#: Largest |coordinate| of a control point, mm (a 2 km work area is plenty).
MAX_COORDINATE_MM = 1e6
#: Largest NURBS degree (higher degrees cannot be evaluated accurately).
MAX_DEGREE = 15
#: Largest weight (with weights > 0; the readers also bound largest / smallest by it).
MAX_WEIGHT = 1e6

def _integral_float(value: Any) -> Any:
    """``14.0`` as ``14``: JSON Schema's ``integer`` is any number with a zero fraction."""
    if isinstance(value, float) and value.is_integer():
        return int(value)
    return value


#: An integer as JSON Schema means it: ``14`` and ``14.0`` (the bodies are strict otherwise).
JsonInt = Annotated[int, BeforeValidator(_integral_float)]
FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
PositiveFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]
Coordinate = Annotated[
    float, Field(ge=-MAX_COORDINATE_MM, le=MAX_COORDINATE_MM, allow_inf_nan=False)
]
Point = Annotated[list[Coordinate], Field(min_length=2, max_length=3)]
ModelId = Annotated[
    str,
    Field(
        pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$",
        description="Model id as listed by GET /v1/models.",
        examples=["default"],
    ),
]

_SEGMENT_EXAMPLE: dict[str, Any] = {
    "degree": 3,
    "control_points": [[100.0, 100.0], [300.0, 500.0], [700.0, 500.0], [900.0, 100.0]],
}


class _Body(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


JobStateName = Literal["queued", "running", "succeeded", "failed", "cancelled"]
ResultStatusName = Literal["ok", "infeasible", "time_limit", "solver_failed"]


# --- toolpaths -----------------------------------------------------------------------
class NurbsSegment(_Body):
    """One cutting segment: a NURBS curve in the XY plane (mm)."""

    model_config = ConfigDict(
        extra="forbid", strict=True, json_schema_extra={"examples": [_SEGMENT_EXAMPLE]}
    )

    degree: JsonInt = Field(ge=1, le=MAX_DEGREE, description="Polynomial degree (order - 1).")
    control_points: list[Point] = Field(
        min_length=2, max_length=MAX_CONTROL_POINTS, description="Control points [x, y], mm."
    )
    weights: list[Annotated[float, Field(gt=0, le=MAX_WEIGHT, allow_inf_nan=False)]] | None = Field(
        default=None, max_length=MAX_CONTROL_POINTS,
        description=f"Weights > 0; default all 1. Largest / smallest at most {MAX_WEIGHT:g}.",
    )
    knots: list[Annotated[float, Field(ge=-1e9, le=1e9, allow_inf_nan=False)]] | None = Field(
        default=None,
        max_length=MAX_CONTROL_POINTS + 16,
        description="Non-decreasing knot vector of n + degree + 1 values; default clamped "
        "uniform on [0, 1].",
    )
    feed_mm_min: float | None = Field(
        default=None, gt=0, le=1e7, allow_inf_nan=False,
        description="Programmed feed of the segment, mm/min (informational).",
    )


def _check_total(total: int, cap: int, message: str) -> None:
    """Refuse a request whose summed size exceeds ``cap`` (a ``too_long`` error, 413/422)."""
    if total > cap:
        raise PydanticCustomError("too_long", message, {"total": total, "cap": cap})


class ToolpathDocument(_Body):
    """The JSON toolpath format (README): units and cutting segments."""

    model_config = ConfigDict(
        extra="forbid",
        strict=True,
        json_schema_extra={"examples": [{"units": "mm", "segments": [_SEGMENT_EXAMPLE]}]},
    )

    units: Literal["mm", "inch"] = Field(default="mm", description="Units of the coordinates.")
    segments: list[NurbsSegment] = Field(min_length=1, max_length=MAX_SEGMENTS)

    @model_validator(mode="after")
    def _total_control_points(self) -> ToolpathDocument:
        _check_total(sum(len(s.control_points) for s in self.segments), MAX_CONTROL_POINTS,
                     "the toolpath has {total} control points, at most {cap} are accepted")
        return self


class ToolpathText(_Body):
    """A toolpath as the text of a file: LinuxCNC G-code, DXF, or the JSON format."""

    model_config = ConfigDict(
        extra="forbid",
        strict=True,
        json_schema_extra={
            "examples": [
                {
                    "format": "gcode",
                    "name": "part.ngc",
                    "text": "G21 G17\nG0 X0 Y0\nF3000\nG1 X100 Y0\nG1 X100 Y50\nM2\n",
                }
            ]
        },
    )

    format: Literal["gcode", "dxf", "json"] = Field(description="Format of `text`.")
    text: str = Field(min_length=1, max_length=MAX_TEXT_CHARS, description="The file content.")
    name: str | None = Field(
        default=None,
        max_length=200,
        description="File name used in error messages (e.g. `part.ngc:12: ...`).",
    )


class SingleSegmentToolpath(NurbsSegment):
    """One segment without the ``segments`` wrapper (the JSON format accepts it too)."""

    model_config = ConfigDict(
        extra="forbid",
        strict=True,
        json_schema_extra={"examples": [{"units": "mm", **_SEGMENT_EXAMPLE}]},
    )

    units: Literal["mm", "inch"] = Field(default="mm", description="Units of the coordinates.")


def _toolpath_kind(value: Any) -> str | None:
    """Which toolpath shape a request body holds, so that errors name only that shape's fields.

    ``segments``: the JSON document; ``text`` or ``format``: a file's text; any other
    object: one bare segment (missing fields are that shape's); not an object: none.
    """
    if isinstance(value, dict):
        if "segments" in value:
            return "document"
        if "text" in value or "format" in value:
            return "text"
        return "segment"
    for kind, model in (("document", ToolpathDocument), ("text", ToolpathText),
                        ("segment", SingleSegmentToolpath)):
        if isinstance(value, model):
            return kind
    return None


Toolpath = Annotated[
    Annotated[ToolpathDocument, Tag("document")]
    | Annotated[SingleSegmentToolpath, Tag("segment")]
    | Annotated[ToolpathText, Tag("text")],
    Discriminator(
        _toolpath_kind,
        custom_error_type="toolpath_shape",
        custom_error_message="a toolpath is an object: {units, segments: [...]}, one segment "
        "{degree, control_points, ...} or a file's text {format, text}",
    ),
]


class PathInfoRequest(_Body):
    """A toolpath whose geometry summary is wanted (job kind `path_info`)."""

    toolpath: Toolpath


# --- limits ------------------------------------------------------------------------------
class AxisLimits(_Body):
    """Limits of one axis; a missing value keeps the machine default.

    The ranges are physical: from a creeping 0.01 mm/s (0.6 mm/min) to far
    beyond any machine tool.
    """

    v_max_mm_s: float | None = Field(default=None, ge=0.01, le=1e5, allow_inf_nan=False,
                                     examples=[2500.0])
    a_max_mm_s2: float | None = Field(default=None, ge=0.1, le=1e8, allow_inf_nan=False,
                                      examples=[25000.0])
    jerk_max_mm_s3: float | None = Field(default=None, ge=1.0, le=1e11, allow_inf_nan=False,
                                         examples=[500000.0])


class MachineLimits(_Body):
    """Axis limits (defaults 2500 mm/s, 25000 mm/s^2, 500000 mm/s^3 on each axis)."""

    model_config = ConfigDict(
        extra="forbid",
        strict=True,
        json_schema_extra={"examples": [{"all": {"v_max_mm_s": 1500.0}, "feed_max_mm_s": 1000.0}]},
    )

    all: AxisLimits | None = Field(default=None, description="Applied to both axes first.")
    x: AxisLimits | None = None
    y: AxisLimits | None = None
    feed_max_mm_s: float | None = Field(
        default=None, ge=0.01, le=1e5, allow_inf_nan=False, description="Tangential feed limit."
    )


# --- optimize ---------------------------------------------------------------------------
class OptimizeRequest(_Body):
    """Fastest feedrate profile whose predicted contour error stays within the tolerance."""

    model_config = ConfigDict(
        extra="forbid",
        strict=True,
        json_schema_extra={
            "examples": [
                {
                    "toolpath": {"units": "mm", "segments": [_SEGMENT_EXAMPLE]},
                    "tolerance_mm": 0.05,
                    "limits": {"all": {"v_max_mm_s": 2500.0}},
                    "model": "default",
                },
                {
                    "toolpath": {"format": "gcode", "name": "slot.ngc",
                                 "text": "G21 G17\nG0 X0 Y0\nG1 X60 Y0 F3000\nM2\n"},
                    "tolerance_mm": 0.05,
                    "time_limit_s": 10.0,
                },
            ]
        },
    )

    toolpath: Toolpath
    tolerance_mm: float = Field(
        ge=1e-4, le=10.0, allow_inf_nan=False, description="Contour tolerance, mm."
    )
    limits: MachineLimits | None = None
    model: ModelId | None = Field(default=None, description="Model id; default the shipped one.")
    time_limit_s: float | None = Field(
        default=None,
        ge=0.01,
        le=3600.0,
        allow_inf_nan=False,
        description="Solver time limit, s (capped by the server's synchronous limit); when "
        "reached the result has status `time_limit`.",
    )
    planner: Literal["heuristic", "nlp"] = Field(
        default="heuristic",
        description="`heuristic` (first pass + retime) or `nlp` (the receding-horizon OCP "
        "warm-started from the heuristic, kept where shorter and it holds); each segment's "
        "`stages.planner` says which planned it and why.",
    )
    solver: Literal["ipopt", "fatrop"] = Field(
        default="ipopt", description="The NLP's solver (with `planner: nlp`).")
    oversize: Literal["refuse", "job"] | None = Field(
        default=None,
        description="A request too large to solve synchronously: `refuse` (413 with a "
        "pointer to /v1/jobs) or `job` (202, queued as a job). Default: server setting.",
    )
    programmed_feed: bool = Field(
        default=False,
        description="Cap each segment's feed at its programmed F word (where it has one) as "
        "well as at the limits. Off by default: the feed is set by the machine and the "
        "tolerance.",
    )
    join: bool = Field(
        default=True,
        description="Plan each cutting run (the blocks between rapids and plunges) as one "
        "smooth path: G1 chords, arcs and NURBS blocks fitted within a share of the tolerance, "
        "tangent joins passed at speed, corners sharper than `corner_angle_deg` kept as stops. "
        "`false`: every block from rest to rest.",
    )
    path_tolerance_mm: float | None = Field(
        default=None, ge=1e-5, le=10.0, allow_inf_nan=False,
        description="With `join`: the share of the tolerance the smoothed path may deviate "
        "from the program as written (default: chosen by the optimizer).",
    )
    corner_angle_deg: float | None = Field(
        default=None, gt=0, lt=180,
        description="With `join`: a turn sharper than this is a corner (a stop).",
    )
    full_profiles: bool = Field(
        default=False,
        description="The JSON result with every 250 us sample of every profile. By default "
        "a result of more than 40,000 samples in all is answered decimated (in every bucket "
        "of samples the smallest and largest feed and errors kept, so no peak is lost; "
        "`profiles` and each profile's `decimated` say by how much). Exports (csv, gcode) "
        "always use the full profiles.",
    )


class _Open(BaseModel):
    model_config = ConfigDict(extra="allow")


class ResultTotals(_Open):
    """Totals over the cutting segments (rapid moves are not timed)."""

    status: ResultStatusName
    n_segments: int = Field(ge=0)
    cycle_time_s: float
    solve_time_s: float
    kinematic_cycle_time_s: float
    jerk_limited_cycle_time_s: float | None = None
    max_contour_error_mm: float


class SegmentBaseline(_Open):
    """Lower bounds: toppra (velocity/acceleration) and the jerk-limited kinematic optimum."""

    kinematic_cycle_time_s: float
    jerk_limited_cycle_time_s: float | None = None


class SegmentPredicted(_Open):
    """Model prediction along the profile, one value per sample."""

    max_contour_error_mm: float
    ex_mm: list[float]
    ey_mm: list[float]
    contour_mm: list[float]


class SegmentProfile(_Open):
    """The profile at every sample: time, arc length, feed, axis setpoints."""

    sample_period_s: float
    t_s: list[float] | None = None
    s_mm: list[float]
    feed_mm_s: list[float] | None = None
    x_mm: list[float] | None = None
    y_mm: list[float] | None = None


class SegmentResult(_Open):
    """Result of one cutting segment, rest to rest."""

    index: int
    status: ResultStatusName
    cycle_time_s: float
    solve_time_s: float
    tolerance_mm: float
    margin_mm: float | None = None
    baseline: SegmentBaseline
    predicted: SegmentPredicted
    profile: SegmentProfile


class OptimizeResult(_Open):
    """The optimization result (same shape as the command line's RESULT.json)."""

    status: ResultStatusName = Field(description="Worst status over the segments.")
    tolerance_mm: float
    source: str | None = None
    totals: ResultTotals
    segments: list[SegmentResult]


# --- predict ------------------------------------------------------------------------------
class TimedProfile(_Body):
    """Arc length s(t) sampled every ``sample_period_s`` (the CNC command period)."""

    sample_period_s: float = Field(
        default=250e-6, gt=0, le=1.0, allow_inf_nan=False, description="Sample period, s."
    )
    s_mm: list[FiniteFloat] = Field(
        min_length=2, max_length=MAX_PROFILE_SAMPLES, description="Arc length at each sample, mm."
    )


class FeedTable(_Body):
    """Feed versus arc length (timed as a CNC interpolator would)."""

    s_mm: list[FiniteFloat] = Field(min_length=2, max_length=MAX_PROFILE_SAMPLES)
    feed_mm_s: list[Annotated[float, Field(ge=0, allow_inf_nan=False)]] = Field(
        min_length=2, max_length=MAX_PROFILE_SAMPLES
    )


class FeedTableProfile(_Body):
    """A profile given as a feed table."""

    sample_period_s: float = Field(default=250e-6, gt=0, le=1.0, allow_inf_nan=False)
    feed_table: FeedTable


class PredictRequest(_Body):
    """A toolpath and one profile per cutting segment: the errors the model predicts."""

    model_config = ConfigDict(
        extra="forbid",
        strict=True,
        json_schema_extra={
            "examples": [
                {
                    "toolpath": {"units": "mm", "segments": [_SEGMENT_EXAMPLE]},
                    "profiles": [
                        {
                            "sample_period_s": 0.00025,
                            "feed_table": {"s_mm": [0.0, 100.0, 200.0],
                                           "feed_mm_s": [0.0, 200.0, 0.0]},
                        }
                    ],
                    "model": "default",
                }
            ]
        },
    )

    toolpath: Toolpath
    profiles: list[TimedProfile | FeedTableProfile] = Field(
        min_length=1, max_length=MAX_SEGMENTS, description="One profile per cutting segment."
    )
    model: ModelId | None = None
    limits: MachineLimits | None = Field(
        default=None, description="Axis limits the profiles are checked against (the "
        "response's `limits`); default the machine's."
    )
    tolerance_mm: float | None = Field(
        default=None, ge=1e-4, le=10.0, allow_inf_nan=False,
        description="Contour tolerance, mm: the answer then "
        "judges the predicted contour error against it (`within_tolerance`, `worst`).")

    @model_validator(mode="after")
    def _total_samples(self) -> PredictRequest:
        total = 0
        for profile in self.profiles:
            total += (
                len(profile.s_mm) if isinstance(profile, TimedProfile)
                else len(profile.feed_table.s_mm)
            )
        _check_total(total, MAX_PROFILE_SAMPLES,
                     "the profiles hold {total} samples, at most {cap} are accepted")
        return self


class PredictedSegment(_Open):
    """Predicted errors of one segment's profile, one value per sample."""

    index: int
    sample_period_s: float
    n_samples: int
    duration_s: float
    max_contour_error_mm: float
    ex_mm: list[float]
    ey_mm: list[float]
    contour_mm: list[float]
    limits: dict[str, Any] | None = Field(
        default=None, description="The profile against the axis limits: the largest "
        "ratio to a limit, which limit, and where (sample, t, s).")


class PredictResult(_Open):
    """Predicted following (x, y) and contour errors of the given profiles."""

    max_contour_error_mm: float
    within_limits: bool | None = Field(
        default=None, description="Every profile within the axis limits (a profile beyond "
        "them is outside anything the model was trained on: see `warnings`).")
    warnings: list[str] = Field(default_factory=list)
    within_tolerance: bool | None = Field(
        default=None, description="With `tolerance_mm`: every predicted sample within it.")
    worst: dict[str, Any] | None = Field(
        default=None, description="With `tolerance_mm`: the worst sample (segment, t, s, "
        "contour error, excess over the tolerance, ratio).")
    segments: list[PredictedSegment]


class ModelCheckResult(_Open):
    """Whether a model still fits the machine a trace was recorded on."""

    verdict: Literal["fits", "does_not_fit"]
    fits: bool
    reason: str
    margin_mm: float
    coverage: float
    n_windows: int
    n_exceeding: int
    allowed_exceeding: int
    worst_window_mm: float
    rms_mm: float


# --- jobs -----------------------------------------------------------------------------------
class OptimizeBatch(_Body):
    """A batch of optimize requests."""

    kind: Literal["optimize"]
    items: list[OptimizeRequest] = Field(min_length=1, max_length=MAX_BATCH_ITEMS)


class PathInfoBatch(_Body):
    """A batch of geometry summaries (cheap; useful to check files before optimizing)."""

    kind: Literal["path_info"]
    items: list[PathInfoRequest] = Field(min_length=1, max_length=MAX_BATCH_ITEMS)


class PredictBatch(_Body):
    """A batch of predict requests."""

    kind: Literal["predict"]
    items: list[PredictRequest] = Field(min_length=1, max_length=MAX_BATCH_ITEMS)


JobSubmit = Annotated[OptimizeBatch | PathInfoBatch | PredictBatch, Field(discriminator="kind")]



class JobItemStatus(BaseModel):
    """Outcome of one item of a finished job."""

    index: int
    status: Literal["ok", "error"]
    error: ErrorInfo | None = None


class JobStatus(BaseModel):
    """State and progress of a job."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "id": "3f5e0c1d9a8b7c6d5e4f3a2b1c0d9e8f",
                    "kind": "optimize",
                    "state": "running",
                    "n_items": 10,
                    "items_done": 4,
                    "progress": 0.4,
                    "attempts": 1,
                    "max_attempts": 3,
                    "created_at": 1765688400.0,
                    "links": {"self": "/v1/jobs/3f5e0c1d9a8b7c6d5e4f3a2b1c0d9e8f",
                              "result": "/v1/jobs/3f5e0c1d9a8b7c6d5e4f3a2b1c0d9e8f/result"},
                }
            ]
        }
    )

    id: str = Field(description="Content hash of the request: the same request, the same id.")
    kind: str
    state: JobStateName
    n_items: int = Field(ge=0)
    items_done: int = Field(ge=0)
    progress: float = Field(default=0.0, ge=0.0, le=1.0,
                            description="Fraction of the items done, 0..1.")
    attempts: int = Field(ge=0, description="Claims by a worker (a lost worker costs one).")
    max_attempts: int = Field(ge=1)
    created_at: float = Field(description="Unix time, s.")
    started_at: float | None = None
    finished_at: float | None = None
    error: str | None = None
    n_ok: int | None = None
    n_error: int | None = None
    items: list[JobItemStatus] | None = Field(
        default=None, description="Per-item outcome once the job finished."
    )
    links: dict[str, str]


class JobItemResult(BaseModel):
    """Result or error of one item."""

    index: int
    status: Literal["ok", "error"]
    result: dict[str, Any] | None = None
    error: ErrorInfo | None = None
    attempt: int | None = Field(default=None, description="The attempt that computed it.")
    run_time_s: float | None = None


class JobResult(BaseModel):
    """All item results of a finished job."""

    id: str
    kind: str
    state: JobStateName
    n_items: int
    n_ok: int
    n_error: int
    items: list[JobItemResult]


# --- models -------------------------------------------------------------------------------
class ModelInfo(BaseModel):
    """A stored NARX model: its id and card (delays, sample period, metrics, data hash)."""

    id: str
    card: dict[str, Any]


class ModelList(BaseModel):
    """Every model the service can use."""

    models: list[ModelInfo]


# --- errors and health ---------------------------------------------------------------------
class ErrorInfo(BaseModel):
    """Where an input error is: file (or request part), line, field."""

    message: str
    file: str | None = None
    line: int | None = None
    field: str | None = None
    detail: str | None = None


class ErrorBody(BaseModel):
    """Body of every 4xx/5xx answer: ``detail`` is the message (or pydantic's error list)."""

    detail: str | list[dict[str, Any]]
    error: ErrorInfo | None = None
    jobs_url: str | None = Field(default=None, description="Where to submit it as a job (413).")


class Health(BaseModel):
    """Liveness and readiness: the job store answers and the worker runs."""

    status: Literal["ok", "degraded"]
    database: str
    executor: str
    worker: bool
    queued_jobs: int | None = None
    running_jobs: int | None = None
    solver_warm: bool | None = Field(
        default=None,
        description="Whether every synchronous solver has run its start-up warm-up "
        "successfully (the first request does not wait for imports and the model): false "
        "while it runs or if it failed (see the log), null when the warm-up is off.",
    )
    version: str


JobItemStatus.model_rebuild()
JobItemResult.model_rebuild()
