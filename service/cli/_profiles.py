"""The profiles ``simulate`` and ``predict`` run: one segment's, or every segment's."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from optimizer.errors import ProfileError
from optimizer.planning.profile import TimedProfile, load_profiles
from optimizer.verify import pick_segment

__all__ = ["SegmentRun", "segment_runs", "totals"]


@dataclass(frozen=True)
class SegmentRun:
    """One cutting segment to run: its index in the toolpath (in the result, for a joined
    result), the curve its profile runs along, the profile, and the program's segments
    as written that the curve stands for (``None``: the curve is the program's own)."""

    index: int
    curve: Any
    profile: TimedProfile
    written: tuple[Any, ...] | None = None


def segment_runs(
    program: Any,
    path: Path,
    profile_path: Path,
    segment: int | None,
    *,
    sample_period_s: float,
    period_of: str,
) -> list[SegmentRun]:
    """The segments a ``--profile`` file runs on PATH.

    A whole result (``{"segments": [...]}``) runs every segment, each on its
    own curve, unless ``segment`` picks one; a bare profile (or feed table)
    belongs to one segment: ``segment``, which may be left out only when PATH
    has a single cutting segment. Profiles are read at ``sample_period_s``
    (the model's or the twin's; another stated period is refused).

    Raises
    ------
    ProfileError, ToolpathError
        A usage error naming the file and the option.
    """
    runs = _runs(program, path, profile_path, segment, sample_period_s, period_of)
    for run in runs:
        try:
            run.profile.check_within(float(run.curve.length))
        except ProfileError as err:
            raise ProfileError(f"segment {run.index}: {err.message}",
                               file=str(profile_path)) from None
    return runs


def _runs(program: Any, path: Path, profile_path: Path, segment: int | None,
          sample_period_s: float, period_of: str) -> list[SegmentRun]:
    found = load_profiles(profile_path, sample_period_s=sample_period_s, period_of=period_of)
    n_path = len(program.segments)
    planned = _planned_paths(profile_path) if found.from_result else None
    if planned is not None:
        picked = range(found.n_profiles) if segment is None else [segment]
        if segment is not None and not 0 <= segment < found.n_profiles:
            raise ProfileError(f"segment {segment} does not exist (the result has "
                               f"{found.n_profiles})", file=found.path, field="--segment")
        runs = []
        for k in picked:
            first, stop = planned[k].source_segments
            if not 0 <= first < stop <= n_path:
                raise ProfileError(
                    f"the result's segment {k} stands for segments {first}..{stop - 1} but "
                    f"{path} has {n_path}: is it the result of this toolpath?",
                    file=found.path)
            runs.append(SegmentRun(k, planned[k].curve, found.profiles[k],
                                   tuple(program.segments[first:stop])))
        return runs
    if found.from_result:
        if segment is not None:
            pick_segment(program, segment, source=str(path))
            if not 0 <= segment < found.n_profiles:
                raise ProfileError(f"segment {segment} does not exist (the file has "
                                   f"{found.n_profiles})", file=found.path, field="--segment")
            return [SegmentRun(segment, program.segments[segment].curve,
                               found.profiles[segment])]
        if found.n_profiles != n_path:
            raise ProfileError(
                f"the result has {found.n_profiles} segment(s) but {path} has {n_path}: is it "
                "the result of this toolpath? (--segment K runs one)", file=found.path)
        return [SegmentRun(k, seg.curve, prof)
                for k, (seg, prof) in enumerate(zip(program.segments, found.profiles,
                                                    strict=True))]
    if segment is None:
        if n_path != 1:
            raise ProfileError(
                f"{path} has {n_path} cutting segments and the file holds one profile: say "
                f"which segment it belongs to with --segment K (0..{n_path - 1})",
                file=found.path, field="--segment")
        segment = 0
    curve = pick_segment(program, segment, source=str(path))
    return [SegmentRun(segment, curve, found.profiles[0])]


def totals(summaries: list[dict[str, Any]]) -> dict[str, Any]:
    """Every segment's summary under ``segments``, and the totals over them."""
    worst = max(summaries, key=lambda s: s["max_contour_error_mm"])
    return {
        "n_segments": len(summaries),
        "samples": sum(s["samples"] for s in summaries),
        "duration_s": sum(s["duration_s"] for s in summaries),
        "max_contour_error_mm": worst["max_contour_error_mm"],
        "max_contour_error_segment": worst["segment"],
        "max_following_error_mm": {
            axis: max(s["max_following_error_mm"][axis] for s in summaries) for axis in "xy"},
        "segments": summaries,
    }


def _planned_paths(profile_path: Path) -> list[Any] | None:
    """The planned paths of a joined result (``segments[k]["path"]``), None for a result
    planned on the program's own segments."""
    import json

    from optimizer.planning.result import PlannedPath

    try:
        data = json.loads(Path(profile_path).read_text())
        segs = data["segments"]
        if not any(isinstance(s, dict) and s.get("path") for s in segs):
            return None
        return [PlannedPath.from_dict(s["path"]) for s in segs]
    except (KeyError, TypeError, ValueError) as err:
        raise ProfileError(f"a joined result's path is malformed ({err})",
                           file=str(profile_path)) from None
