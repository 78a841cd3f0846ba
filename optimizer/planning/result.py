"""Results of a feedrate optimization, and their JSON form.

One :class:`SegmentResult` per cutting segment, gathered in a
:class:`ProgramResult` with totals. The JSON written by the command line
(``RESULT.json``) and answered by the service is :meth:`ProgramResult.to_dict`;
:func:`optimizer.planning.profile.load_profile` reads a profile back out of it
(``{"segments": [{"profile": {"sample_period_s": ..., "s_mm": [...]}}]}``).

JSON shape of one segment::

    {"index": 0, "source_line": 12, "status": "ok", "message": "",
     "cycle_time_s": 1.23, "solve_time_s": 0.4,
     "tolerance_mm": 0.05, "margin_mm": 0.004,
     "min_achievable_contour_error_mm": null,
     "baseline": {"kinematic_cycle_time_s": 1.0, "jerk_limited_cycle_time_s": 1.1},
     "predicted": {"max_contour_error_mm": 0.045,
                   "ex_mm": [...], "ey_mm": [...], "contour_mm": [...]},
     "profile": {"sample_period_s": 0.00025, "t_s": [...], "s_mm": [...],
                 "feed_mm_s": [...], "x_mm": [...], "y_mm": [...]},
     "limits": {"x": {...}, "y": {...}, "feed_max_mm_s": null},
     "stages": {"first_pass_iterations": 3, ...},
     "path_deviation_mm": 0.0, "dynamic_error_mm": 0.045, "path": null}

``path`` is set when the segment is a joined cutting run (:class:`PlannedPath`: the
planned curve, which source segments it replaces, its certified deviation).
"""

from __future__ import annotations

import enum
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from optimizer.errors import ProfileError
from optimizer.planning.contour import PredictedErrors
from optimizer.planning.limits import MachineLimits
from optimizer.planning.profile import TimedProfile, axis_setpoints
from optimizer.planning.reports import SegmentReport

__all__ = [
    "BaselineTimes",
    "PlannedPath",
    "ProgramResult",
    "ResultProfile",
    "ResultStatus",
    "SegmentResult",
    "check_full_profile",
    "decimate_result",
    "load_result",
]


class ResultStatus(enum.StrEnum):
    """Outcome of one segment's optimization.

    ``OK``: the profile's predicted contour error is within ``tolerance - margin``
    everywhere. ``INFEASIBLE``: even slow motion cannot hold the tolerance
    according to the model; the result carries the smallest achievable error.
    ``TIME_LIMIT``: the time limit stopped the solver; the profile is the best
    feasible one found so far. ``SOLVER_FAILED``: no profile within the axis
    limits was found (a path feature finer than the planning grid); the
    profile is the last try, it violates a limit (see ``message``): do not run it.
    (A failing NLP polish is not a failure: the first-pass profile stands.)
    """

    OK = "ok"
    INFEASIBLE = "infeasible"
    TIME_LIMIT = "time_limit"
    SOLVER_FAILED = "solver_failed"

    @property
    def severity(self) -> int:
        return _SEVERITY[self]


_SEVERITY = {
    ResultStatus.OK: 0,
    ResultStatus.TIME_LIMIT: 1,
    ResultStatus.SOLVER_FAILED: 2,
    ResultStatus.INFEASIBLE: 3,
}


@dataclass(frozen=True)
class BaselineTimes:
    """Lower bounds on the cycle time of a segment, s.

    ``kinematic_cycle_time_s``: toppra under axis velocity and acceleration
    limits (unbounded jerk). ``jerk_limited_cycle_time_s``: the NLP without the
    contour constraint; ``None`` when it was not computed.
    """

    kinematic_cycle_time_s: float
    jerk_limited_cycle_time_s: float | None = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "kinematic_cycle_time_s": self.kinematic_cycle_time_s,
            "jerk_limited_cycle_time_s": _finite_or_none(self.jerk_limited_cycle_time_s),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> BaselineTimes:
        jl = data.get("jerk_limited_cycle_time_s")
        return cls(float(data["kinematic_cycle_time_s"]), None if jl is None else float(jl))


def _frozen(values: Any) -> np.ndarray:
    arr = np.array(values, dtype=float)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class ResultProfile:
    """The output profile at every command sample.

    Parameters
    ----------
    sample_period_s : float
        Command period, s.
    s_mm, x_mm, y_mm : ndarray, shape (N,)
        Arc length and the axis setpoints (what the interpolator sends), mm.

    ``t_s`` and ``feed_mm_s`` (backward difference of ``s_mm``) are derived.
    """

    sample_period_s: float
    s_mm: np.ndarray
    x_mm: np.ndarray
    y_mm: np.ndarray

    def __post_init__(self) -> None:
        for name in ("s_mm", "x_mm", "y_mm"):
            object.__setattr__(self, name, _frozen(getattr(self, name)))
        if not self.s_mm.shape == self.x_mm.shape == self.y_mm.shape:
            raise ProfileError("s_mm, x_mm and y_mm must have the same length", field="profile")

    @classmethod
    def from_profile(cls, curve: Any, profile: TimedProfile) -> ResultProfile:
        """Sample ``profile`` along ``curve`` (an :class:`optimizer.geometry.nurbs.Nurbs`)."""
        sp = axis_setpoints(curve, profile)
        return cls(profile.sample_period_s, profile.s_mm, sp.x_mm, sp.y_mm)

    @property
    def timed(self) -> TimedProfile:
        return TimedProfile(self.sample_period_s, self.s_mm)

    @property
    def t_s(self) -> np.ndarray:
        return np.arange(self.s_mm.size) * self.sample_period_s

    @property
    def feed_mm_s(self) -> np.ndarray:
        return self.timed.feed_mm_s

    @property
    def duration_s(self) -> float:
        return (self.s_mm.size - 1) * self.sample_period_s

    def to_dict(self) -> dict[str, Any]:
        return {
            "sample_period_s": self.sample_period_s,
            "t_s": self.t_s.tolist(),
            "s_mm": self.s_mm.tolist(),
            "feed_mm_s": self.feed_mm_s.tolist(),
            "x_mm": self.x_mm.tolist(),
            "y_mm": self.y_mm.tolist(),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ResultProfile:
        check_full_profile(data, "profile")
        return cls(float(data["sample_period_s"]), data["s_mm"], data["x_mm"], data["y_mm"])


def _finite_or_none(x: float | None) -> float | None:
    if x is None or not math.isfinite(x):
        return None
    return float(x)


@dataclass(frozen=True, eq=False)
class PlannedPath:
    """The path a segment's profile runs along when it is not the program's own segment.

    A cutting run of several blocks (:mod:`optimizer.planning.chains`) is planned as one
    curve within ``deviation_mm`` of the program as written.

    Parameters
    ----------
    curve : optimizer.geometry.nurbs.Nurbs
        The planned path; the profile's ``s_mm`` is arc length along it.
    source_segments : tuple of int
        ``(first, stop)``: the program's cutting segments ``[first, stop)`` it replaces.
    deviation_mm : float
        Certified two-way distance bound between the planned path and those
        segments, mm.
    path_tolerance_mm : float
        The share of the tolerance the path was allowed, mm.
    corners_mm : tuple of float
        Corners kept as stops, mm of programmed arc length (the curve's parameter).
    """

    curve: Any
    source_segments: tuple[int, int]
    deviation_mm: float
    path_tolerance_mm: float
    corners_mm: tuple[float, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        c = self.curve
        return {
            "source_segments": list(self.source_segments),
            "path_deviation_mm": self.deviation_mm,
            "path_tolerance_mm": self.path_tolerance_mm,
            "corners_mm": list(self.corners_mm),
            "curve": {"degree": int(c.degree),
                      "control_points": np.asarray(c.control_points).tolist(),
                      "weights": np.asarray(c.weights).tolist(),
                      "knots": np.asarray(c.knots).tolist()},
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> PlannedPath:
        from optimizer.geometry.nurbs import Nurbs

        c = data["curve"]
        first, stop = data["source_segments"]
        return cls(Nurbs(c["control_points"], int(c["degree"]), c["weights"], c["knots"]),
                   (int(first), int(stop)), float(data["path_deviation_mm"]),
                   float(data["path_tolerance_mm"]),
                   tuple(float(x) for x in data.get("corners_mm", ())))


@dataclass(frozen=True, eq=False)
class SegmentResult:
    """Optimization result of one cutting segment (rest to rest).

    Parameters
    ----------
    index : int
        Position of the segment among the program's cutting segments.
    status : ResultStatus
    cycle_time_s : float
        Motion time of ``profile``, s.
    solve_time_s : float
        Wall-clock time spent on this segment (baseline, first pass, NLP; a joined
        cutting run: its fits and every plan tried), s.
    tolerance_mm, margin_mm : float
        Requested contour tolerance and the model-error margin kept inside it;
        the profile is planned so that the predicted ``|contour| <= tolerance - margin``.
    baseline : BaselineTimes
    predicted : PredictedErrors
        Model prediction along ``profile``.
    profile : ResultProfile
    limits : MachineLimits
    source_line : int or None
        Line of the segment in the toolpath file.
    message : str
        Human-readable detail on the status.
    min_achievable_contour_error_mm : float or None
        For ``INFEASIBLE``: the smallest max |contour error| the model predicts
        for any profile tried (the slowest screened one included).
    stages : optimizer.planning.reports.SegmentReport
        What planned the segment and the work done (first-pass iterations, retimes,
        the planner of each piece, ...); JSON: :meth:`SegmentReport.to_dict`.
    path : PlannedPath or None
        The planned path when it is not the program's segment ``index`` (a joined
        cutting run); the profile then runs along ``path.curve``, and the budget is
        ``path_deviation_mm + predicted + margin <= tolerance_mm``.
    """

    index: int
    status: ResultStatus
    cycle_time_s: float
    solve_time_s: float
    tolerance_mm: float
    margin_mm: float
    baseline: BaselineTimes
    predicted: PredictedErrors
    profile: ResultProfile
    limits: MachineLimits
    source_line: int | None = None
    message: str = ""
    min_achievable_contour_error_mm: float | None = None
    stages: SegmentReport = field(default_factory=SegmentReport)
    path: PlannedPath | None = None

    @property
    def path_deviation_mm(self) -> float:
        """Certified distance of the planned path from the program as written, mm."""
        return 0.0 if self.path is None else self.path.deviation_mm

    @property
    def dynamic_error_mm(self) -> float:
        """Largest predicted |contour error| from the planned path, mm."""
        return float(self.predicted.max_contour_error_mm)

    def to_dict(self) -> dict[str, Any]:
        return {
            "index": self.index,
            "source_line": self.source_line,
            "status": self.status.value,
            "message": self.message,
            "cycle_time_s": self.cycle_time_s,
            "solve_time_s": self.solve_time_s,
            "tolerance_mm": self.tolerance_mm,
            "margin_mm": self.margin_mm,
            "min_achievable_contour_error_mm": _finite_or_none(
                self.min_achievable_contour_error_mm
            ),
            "baseline": self.baseline.to_dict(),
            "predicted": self.predicted.to_dict(),
            "profile": self.profile.to_dict(),
            "limits": self.limits.to_dict(),
            "stages": self.stages.to_dict(),
            "path_deviation_mm": self.path_deviation_mm,
            "dynamic_error_mm": self.dynamic_error_mm,
            "path": None if self.path is None else self.path.to_dict(),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> SegmentResult:
        mace = data.get("min_achievable_contour_error_mm")
        return cls(
            index=int(data["index"]),
            status=ResultStatus(data["status"]),
            cycle_time_s=float(data["cycle_time_s"]),
            solve_time_s=float(data["solve_time_s"]),
            tolerance_mm=float(data["tolerance_mm"]),
            margin_mm=float(data["margin_mm"]),
            baseline=BaselineTimes.from_dict(data["baseline"]),
            predicted=PredictedErrors.from_dict(data["predicted"]),
            profile=ResultProfile.from_dict(data["profile"]),
            limits=MachineLimits.from_dict(data["limits"]),
            source_line=data.get("source_line"),
            message=str(data.get("message", "")),
            min_achievable_contour_error_mm=None if mace is None else float(mace),
            stages=SegmentReport.from_dict(data.get("stages") or {}),
            path=None if data.get("path") is None else PlannedPath.from_dict(data["path"]),
        )


@dataclass(frozen=True, eq=False)
class ProgramResult:
    """One :class:`SegmentResult` per cutting segment, plus totals.

    Totals cover the cutting segments only; rapid moves between them are not
    timed by the optimizer (the CNC runs them with its own rapid settings).
    """

    segments: tuple[SegmentResult, ...]
    tolerance_mm: float
    source: str | None = None

    @property
    def status(self) -> ResultStatus:
        """The worst segment status (``OK`` for an empty program)."""
        if not self.segments:
            return ResultStatus.OK
        return max((s.status for s in self.segments), key=lambda st: st.severity)

    @property
    def cycle_time_s(self) -> float:
        return float(sum(s.cycle_time_s for s in self.segments))

    @property
    def solve_time_s(self) -> float:
        return float(sum(s.solve_time_s for s in self.segments))

    @property
    def kinematic_cycle_time_s(self) -> float:
        return float(sum(s.baseline.kinematic_cycle_time_s for s in self.segments))

    @property
    def jerk_limited_cycle_time_s(self) -> float | None:
        times = [s.baseline.jerk_limited_cycle_time_s for s in self.segments]
        if any(t is None for t in times):
            return None
        return float(sum(t for t in times if t is not None))

    @property
    def max_contour_error_mm(self) -> float:
        """Largest predicted |contour error| over all segments, mm."""
        if not self.segments:
            return 0.0
        return float(max(s.predicted.max_contour_error_mm for s in self.segments))

    @property
    def path_deviation_mm(self) -> float:
        """Largest certified distance of a planned path from the program as written, mm."""
        return float(max((s.path_deviation_mm for s in self.segments), default=0.0))

    def totals(self) -> dict[str, Any]:
        return {
            "status": self.status.value,
            "n_segments": len(self.segments),
            "cycle_time_s": self.cycle_time_s,
            "solve_time_s": self.solve_time_s,
            "kinematic_cycle_time_s": self.kinematic_cycle_time_s,
            "jerk_limited_cycle_time_s": self.jerk_limited_cycle_time_s,
            "max_contour_error_mm": self.max_contour_error_mm,
            "path_deviation_mm": self.path_deviation_mm,
            "dynamic_error_mm": self.max_contour_error_mm,
            "margin_mm": max((s.margin_mm for s in self.segments), default=0.0),
            "max_budget_used_mm": max((s.path_deviation_mm + s.dynamic_error_mm + s.margin_mm
                                       for s in self.segments), default=0.0),
        }

    def to_dict(self) -> dict[str, Any]:
        return {
            "source": self.source,
            "tolerance_mm": self.tolerance_mm,
            "status": self.status.value,
            "totals": self.totals(),
            "segments": [s.to_dict() for s in self.segments],
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ProgramResult:
        if not isinstance(data, dict) or "segments" not in data:
            raise ProfileError("a result must be a JSON object with 'segments'")
        return cls(
            segments=tuple(SegmentResult.from_dict(s) for s in data["segments"]),
            tolerance_mm=float(data["tolerance_mm"]),
            source=data.get("source"),
        )

    def write_json(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), allow_nan=False))


def load_result(path: str | Path) -> ProgramResult:
    """Read a :class:`ProgramResult` written by :meth:`ProgramResult.write_json`."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ProfileError(f"invalid JSON: {err.msg}", file=str(path), line=err.lineno) from None
    try:
        return ProgramResult.from_dict(data)
    except (KeyError, TypeError, ValueError) as err:
        raise ProfileError(f"not a result file ({err})", file=str(path)) from None


#: A result's JSON keeps at most about this many samples of all its profiles together
#: (:func:`decimate_result`) unless full profiles are asked for: 10 s of motion at 250 us.
MAX_RESULT_SAMPLES = 40_000
#: ... and at least the first, the last and the peaks of this many buckets per segment.
MIN_SEGMENT_BUCKETS = 1
#: The per-sample channels whose smallest and largest value in every bucket are kept.
PEAK_CHANNELS = (("profile", "feed_mm_s"), ("predicted", "contour_mm"),
                 ("predicted", "ex_mm"), ("predicted", "ey_mm"))


def _peak_indices(channels: list[np.ndarray], n: int, buckets: int) -> np.ndarray:
    """The samples a min/max decimation keeps: the first and the last, and in each of
    ``buckets`` runs of consecutive samples, where each channel is smallest and largest.

    Every channel's extremes over the whole profile are extremes of their bucket, so
    they are kept exactly (a peak of feed or error is never lost, unlike keeping every
    k-th sample)."""
    edges = np.linspace(0, n, buckets + 1).astype(int)
    keep = [np.array([0, n - 1])]
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        if b <= a:
            continue
        for ch in channels:
            seg = ch[a:b]
            keep.append(np.array([a + int(np.argmin(seg)), a + int(np.argmax(seg))]))
    return np.unique(np.concatenate(keep))


def decimate_result(data: dict[str, Any], max_samples: int = MAX_RESULT_SAMPLES
                    ) -> dict[str, Any]:
    """``data`` (:meth:`ProgramResult.to_dict`) with its profiles decimated to about
    ``max_samples`` samples in all, or ``data`` itself when it holds no more than that.

    Each segment gets a share of ``max_samples`` in proportion to its samples; its
    samples are cut into buckets of consecutive samples, and in every bucket the
    samples where the feed and the predicted errors (``contour_mm``, ``ex_mm``,
    ``ey_mm``) are smallest and largest are kept (:func:`_peak_indices`), with the
    first and the last: every kept sample carries all its values exactly (``t_s``,
    ``s_mm``, ``feed_mm_s``, ``x_mm``, ``y_mm`` and the errors), and every peak of
    the full profile is among them. A decimated profile has ``sample_index`` (the kept
    samples' numbers) and ``decimated`` (``n_samples``, ``kept``, ``factor``,
    ``method``); the result has ``profiles`` saying the same for the whole. A
    decimated profile is for reading and plotting: it cannot be run, simulated or
    exported (those refuse it, naming the option for full profiles).
    """
    segments = data.get("segments", [])
    sizes = [len(seg["profile"]["s_mm"]) for seg in segments]
    total = int(sum(sizes))
    if total <= max_samples or any("decimated" in seg["profile"] for seg in segments):
        return data
    out = dict(data)
    new_segments = []
    kept_total = 0
    for seg, n in zip(segments, sizes, strict=True):
        share = max_samples * n / total
        # each bucket keeps up to two samples per channel
        buckets = max(MIN_SEGMENT_BUCKETS, int(share // (2 * len(PEAK_CHANNELS))))
        if n <= 2 * len(PEAK_CHANNELS) * buckets:
            new_segments.append(seg)
            kept_total += n
            continue
        channels = [np.asarray(seg[part][name], dtype=float) for part, name in PEAK_CHANNELS
                    if len(seg.get(part, {}).get(name, ())) == n]
        idx = _peak_indices(channels, n, buckets)
        prof = dict(seg["profile"])
        for key, values in seg["profile"].items():
            if isinstance(values, list) and len(values) == n:
                prof[key] = np.asarray(values, dtype=float)[idx].tolist()
        prof["sample_index"] = idx.tolist()
        prof["decimated"] = {"n_samples": n, "kept": int(idx.size),
                             "factor": n / idx.size, "method": "min/max per bucket"}
        pred = dict(seg.get("predicted", {}))
        for key, values in seg.get("predicted", {}).items():
            if isinstance(values, list) and len(values) == n:
                pred[key] = np.asarray(values, dtype=float)[idx].tolist()
        new_segments.append({**seg, "profile": prof, "predicted": pred})
        kept_total += int(idx.size)
    out["segments"] = new_segments
    out["profiles"] = {"decimated": True, "n_samples": total, "kept": kept_total,
                       "factor": total / max(kept_total, 1), "method": "min/max per bucket",
                       "full_profiles": "contourfeed optimize --full-profiles, or "
                       "full_profiles in the request"}
    return out


def check_full_profile(profile: dict[str, Any], where: str) -> None:
    """Refuse a decimated profile (:func:`decimate_result`) where every sample is needed."""
    if isinstance(profile, dict) and "decimated" in profile:
        d = profile["decimated"]
        raise ProfileError(
            f"{where} is decimated (kept {d.get('kept')} of {d.get('n_samples')} samples, "
            "for reading and plotting): it cannot be run, simulated or exported; write the "
            "result with full profiles (contourfeed optimize --full-profiles, or "
            "full_profiles in the request)", field=where)
