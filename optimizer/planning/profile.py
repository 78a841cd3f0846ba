"""Timed feedrate profiles: what the CNC interpolator sends every 250 us.

A :class:`TimedProfile` is the arc length ``s(t)`` sampled at a fixed command
period along one cutting segment. :func:`axis_setpoints` turns it into the
per-axis reference positions and their finite-difference velocity,
acceleration and jerk, exactly as the drives see them.

Finite differences are backward differences (``v[k] = (x[k] - x[k-1]) / T``,
``v[0] = 0``), the definition of the velocity demand used by the NARX models
(:func:`models.traces.velocity_demand`): a profile starts at rest.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from models.constants import COMMAND_PERIOD_S
from models.errors import not_utf8_message
from optimizer.errors import ProfileError
from optimizer.geometry.path import Path as CurvePath

__all__ = [
    "ProfileFile",
    "Setpoints",
    "TimedProfile",
    "axis_setpoints",
    "backward_difference",
    "load_profile",
    "load_profiles",
    "profile_from_feed_table",
]


def backward_difference(x: np.ndarray, period_s: float, order: int = 1) -> np.ndarray:
    """``order``-th backward difference of ``x`` along axis 0, divided by ``T**order``.

    The first ``order`` samples are computed as if the signal had been at rest
    before sample 0 (``x[-1] = x[-2] = ... = x[0]``), so a profile that starts
    at rest has zero velocity, acceleration and jerk at ``k = 0``.
    """
    x = np.asarray(x, dtype=float)
    out = x
    for _ in range(order):
        d = np.empty_like(out)
        d[0] = 0.0
        d[1:] = out[1:] - out[:-1]
        out = d / period_s
    return out


@dataclass(frozen=True)
class TimedProfile:
    """Arc length ``s(t)`` along one cutting segment, sampled every ``sample_period_s``.

    Parameters
    ----------
    sample_period_s : float
        Command period, s (250 us on the reference machine).
    s_mm : ndarray, shape (N,)
        Arc length at ``t = k * sample_period_s``, mm, non-decreasing.
    """

    sample_period_s: float
    s_mm: np.ndarray

    def __post_init__(self) -> None:
        T = self.sample_period_s
        if not isinstance(T, int | float) or not math.isfinite(T) or T <= 0:
            raise ProfileError(f"must be a finite number > 0, got {T!r}", field="sample_period_s")
        s = np.asarray(self.s_mm, dtype=float)
        if s.ndim != 1 or s.size < 2:
            raise ProfileError("must be a list of at least 2 numbers", field="s_mm")
        bad = np.flatnonzero(~np.isfinite(s))
        if bad.size:
            raise ProfileError(f"s_mm[{bad[0]}] is not finite", field="s_mm")
        back = np.flatnonzero(np.diff(s) < -1e-9 * max(1.0, float(np.abs(s).max())))
        if back.size:
            k = int(back[0]) + 1
            here, before = float(s[k]), float(s[k - 1])
            raise ProfileError(
                f"must be non-decreasing (s_mm[{k}]={here!r} < s_mm[{k - 1}]={before!r})",
                field="s_mm",
            )
        s.setflags(write=False)
        object.__setattr__(self, "s_mm", s)

    @property
    def n_samples(self) -> int:
        return int(self.s_mm.size)

    @property
    def t_s(self) -> np.ndarray:
        """Sample times, s, shape (N,)."""
        return np.arange(self.n_samples) * self.sample_period_s

    @property
    def duration_s(self) -> float:
        """Time from the first to the last sample, s."""
        return (self.n_samples - 1) * self.sample_period_s

    @property
    def feed_mm_s(self) -> np.ndarray:
        """Path feed (backward difference of ``s``), mm/s, shape (N,)."""
        return backward_difference(self.s_mm, self.sample_period_s)

    def check_within(self, length_mm: float, *, tol_mm: float = 1e-6) -> None:
        """Raise :class:`ProfileError` unless ``0 <= s <= length_mm`` (within ``tol_mm``)."""
        lo, hi = float(self.s_mm.min()), float(self.s_mm.max())
        if lo < -tol_mm or hi > length_mm + tol_mm:
            raise ProfileError(
                f"s_mm spans [{lo:.6g}, {hi:.6g}] mm but the segment is {length_mm:.6g} mm long",
                field="s_mm",
            )

    def to_dict(self) -> dict[str, Any]:
        """The JSON form ``{"sample_period_s": T, "s_mm": [...]}``."""
        return {"sample_period_s": self.sample_period_s, "s_mm": self.s_mm.tolist()}

    @classmethod
    def from_dict(
        cls,
        data: Any,
        *,
        source: str = "profile",
        sample_period_s: float | None = None,
        period_of: str = "the machine",
        strict: bool = True,
    ) -> TimedProfile:
        """Read the JSON form (see :meth:`to_dict`); ``feed_table`` forms are accepted too.

        Accepted shapes: ``{"sample_period_s": T, "s_mm": [...]}``; or a
        feed-vs-arc-length table ``{"feed_table": {"s_mm": [...], "feed_mm_s":
        [...]}, "sample_period_s": T}`` (converted by :func:`profile_from_feed_table`).
        ``sample_period_s`` may be left out: the command period (250 us).

        Parameters
        ----------
        data : dict
        source : str
            File (or request part) named in errors.
        sample_period_s : float, optional
            The period the profile is used at (a model's or the twin's). A
            profile stating another period is refused, naming both: a feed table
            is timed at this period, the samples of ``s_mm`` are not resampled.
        period_of : str
            What works at ``sample_period_s``, for the message ("the model").
        strict : bool
            Refuse keys other than those above (False: the profile of a result
            file, which also carries ``t_s``, ``feed_mm_s``, ``x_mm``, ``y_mm``).
        """
        if not isinstance(data, dict):
            raise ProfileError("a profile must be a JSON object", file=source)
        if "decimated" in data:  # optimizer.planning.result.decimate_result: not every sample
            raise ProfileError(
                "is a decimated profile (some of its samples, for reading and plotting): it "
                "cannot be run; write the result with full profiles (contourfeed optimize "
                "--full-profiles, or full_profiles in the request)", file=source,
                field="decimated")
        shape = "feed_table" if "feed_table" in data else "s_mm"
        if shape not in data:
            raise ProfileError(
                "missing 's_mm' (or 'feed_table'); a profile is "
                '{"sample_period_s": 0.00025, "s_mm": [...]}',
                file=source,
            )
        if strict:
            unknown = sorted(set(data) - {"sample_period_s", shape})
            if unknown:
                raise ProfileError(
                    f"unknown key(s) {unknown}, a profile has {sorted({'sample_period_s', shape})}",
                    file=source, field=unknown[0],
                )
        default = COMMAND_PERIOD_S if sample_period_s is None else sample_period_s
        T = data.get("sample_period_s", default)
        if isinstance(T, bool) or not isinstance(T, int | float):
            raise ProfileError(f"must be a number, got {T!r}", file=source,
                               field="sample_period_s")
        if sample_period_s is not None and not math.isclose(T, sample_period_s, rel_tol=1e-9):
            P = sample_period_s
            hint = (f"leave sample_period_s out (the table is timed every {P:g} s)"
                    if shape == "feed_table" else
                    f"resample it every {P:g} s (or give a feed table)")
            raise ProfileError(f"is {T:g} s, but {period_of} works at {P:g} s: {hint}",
                               file=source, field="sample_period_s")
        if shape == "feed_table":
            table = data["feed_table"]
            if not isinstance(table, dict) or "s_mm" not in table or "feed_mm_s" not in table:
                raise ProfileError(
                    "feed_table needs 's_mm' and 'feed_mm_s' lists", file=source, field="feed_table"
                )
            extra = sorted(set(table) - {"s_mm", "feed_mm_s"})
            if strict and extra:
                raise ProfileError(f"unknown key(s) {extra}, a feed table has "
                                   "['feed_mm_s', 's_mm']", file=source,
                                   field=f"feed_table.{extra[0]}")
            try:
                return profile_from_feed_table(
                    _float_array(table["s_mm"], "feed_table.s_mm", source),
                    _float_array(table["feed_mm_s"], "feed_table.feed_mm_s", source),
                    sample_period_s=float(T),
                )
            except ProfileError as err:
                if err.file is not None:
                    raise
                raise ProfileError(err.message, file=source, field=err.field) from None
        try:
            return cls(float(T), _float_array(data["s_mm"], "s_mm", source))
        except ProfileError as err:
            if err.file is not None:
                raise
            raise ProfileError(err.message, file=source, field=err.field) from None


def _float_array(values: Any, field: str, source: str) -> np.ndarray:
    if not isinstance(values, list | tuple | np.ndarray):
        raise ProfileError("must be a list of numbers", file=source, field=field)
    try:
        arr = np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        raise ProfileError("must be a list of numbers", file=source, field=field) from None
    if arr.ndim != 1:
        raise ProfileError("must be a flat list of numbers", file=source, field=field)
    return arr


def profile_from_feed_table(
    s_mm: np.ndarray, feed_mm_s: np.ndarray, *, sample_period_s: float = COMMAND_PERIOD_S
) -> TimedProfile:
    """Time a feed-vs-arc-length table, as a CNC interpolator would.

    Between table rows the tangential acceleration is constant
    (``v**2`` linear in ``s``), so a row with zero feed (start, end, a stop) is
    reached in finite time. The result is sampled every ``sample_period_s``
    and ends exactly at ``s_mm[-1]``.

    Parameters
    ----------
    s_mm : ndarray, shape (M,)
        Strictly increasing arc lengths, mm.
    feed_mm_s : ndarray, shape (M,)
        Feed at each ``s_mm``, mm/s, >= 0; two consecutive zeros are not allowed.
    """
    s = np.asarray(s_mm, dtype=float)
    v = np.asarray(feed_mm_s, dtype=float)
    if s.shape != v.shape or s.ndim != 1 or s.size < 2:
        raise ProfileError("s_mm and feed_mm_s must be lists of the same length >= 2",
                           field="feed_table")
    if not (np.all(np.isfinite(s)) and np.all(np.isfinite(v))):
        raise ProfileError("all values must be finite", field="feed_table")
    if np.any(np.diff(s) <= 0):
        k = int(np.flatnonzero(np.diff(s) <= 0)[0]) + 1
        raise ProfileError(f"s_mm must be strictly increasing (row {k})", field="feed_table.s_mm")
    if np.any(v < 0):
        k = int(np.flatnonzero(v < 0)[0])
        raise ProfileError(f"feed must be >= 0 (row {k})", field="feed_table.feed_mm_s")
    dv = v[:-1] + v[1:]
    if np.any(dv <= 0):
        k = int(np.flatnonzero(dv <= 0)[0])
        raise ProfileError(
            f"rows {k} and {k + 1} both have zero feed: the table never moves between them",
            field="feed_table.feed_mm_s",
        )
    ds = np.diff(s)
    dt = 2.0 * ds / dv
    t_knots = np.concatenate([[0.0], np.cumsum(dt)])
    acc = (v[1:] ** 2 - v[:-1] ** 2) / (2.0 * ds)
    n = int(math.ceil(t_knots[-1] / sample_period_s - 1e-9)) + 1
    t = np.minimum(np.arange(n) * sample_period_s, t_knots[-1])
    i = np.clip(np.searchsorted(t_knots, t, side="right") - 1, 0, ds.size - 1)
    tau = t - t_knots[i]
    s_t = s[i] + v[i] * tau + 0.5 * acc[i] * tau**2
    s_t = np.minimum(np.maximum.accumulate(s_t), s[-1])
    s_t[-1] = s[-1]
    return TimedProfile(sample_period_s, s_t)


@dataclass(frozen=True)
class ProfileFile:
    """The profiles of a profile file (:func:`load_profiles`).

    Attributes
    ----------
    path : str
    profiles : tuple of TimedProfile
        One per cutting segment of a result file (``{"segments": [...]}``),
        else the one profile the file holds.
    from_result : bool
        Whether the file is a whole (multi-segment) result, whose profiles
        belong to the segments in order; else a bare profile, a feed table, or
        one segment's result ``{"profile": {...}}``.
    """

    path: str
    profiles: tuple[TimedProfile, ...]
    from_result: bool

    @property
    def n_profiles(self) -> int:
        return len(self.profiles)


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as err:
        raise ProfileError(
            f"invalid JSON: {err.msg} (column {err.colno})", file=str(path), line=err.lineno
        ) from None
    except UnicodeDecodeError as err:
        raise ProfileError(not_utf8_message(err), file=str(path)) from None


def load_profiles(
    path: str | Path, *, sample_period_s: float | None = None, period_of: str = "the machine"
) -> ProfileFile:
    """Read every profile of a JSON file (see :class:`ProfileFile`).

    The file may hold a bare profile (:meth:`TimedProfile.to_dict`, unknown keys
    refused), a feed table, one segment's result (``{"profile": {...}}``) or a
    whole optimization result (``{"segments": [{"profile": {...}}, ...]}``).
    ``sample_period_s`` and ``period_of``: as in :meth:`TimedProfile.from_dict`.
    """
    path = Path(path)
    data = _read_json(path)
    name = str(path)
    if isinstance(data, dict) and "segments" in data and "s_mm" not in data:
        segments = data["segments"]
        if not isinstance(segments, list) or not segments:
            raise ProfileError("'segments' must be a non-empty list", file=name)
        profiles = []
        for k, seg in enumerate(segments):
            if not isinstance(seg, dict) or not isinstance(seg.get("profile"), dict):
                raise ProfileError("must be an object with a 'profile'", file=name,
                                   field=f"segments[{k}]")
            profiles.append(TimedProfile.from_dict(
                seg["profile"], source=f"{name}: segments[{k}].profile",
                sample_period_s=sample_period_s, period_of=period_of, strict=False))
        return ProfileFile(name, tuple(profiles), True)
    in_result = isinstance(data, dict) and "profile" in data and "s_mm" not in data
    profile = TimedProfile.from_dict(data["profile"] if in_result else data, source=name,
                                     sample_period_s=sample_period_s, period_of=period_of,
                                     strict=not in_result)
    return ProfileFile(name, (profile,), False)


def load_profile(path: str | Path, *, segment: int | None = None) -> TimedProfile:
    """Read one profile from a JSON file (the forms of :func:`load_profiles`).

    ``segment`` chooses the profile of a multi-segment result; it must be
    given when the result has more than one segment.
    """
    found = load_profiles(path)
    if not found.from_result:
        return found.profiles[0]
    n = found.n_profiles
    if segment is None:
        if n == 1:
            return found.profiles[0]
        raise ProfileError(f"the result has {n} segments: choose one (segment=0..{n - 1})",
                           file=found.path, field="segment")
    if not 0 <= segment < n:
        raise ProfileError(f"segment {segment} does not exist (the file has {n})",
                           file=found.path, field="segment")
    return found.profiles[segment]


@dataclass(frozen=True)
class Setpoints:
    """Per-axis reference positions and their backward-difference derivatives.

    All arrays have shape (N, d) (d = 2 for X, Y) except ``t_s`` (N,).
    Units: mm, mm/s, mm/s^2, mm/s^3.
    """

    t_s: np.ndarray
    position_mm: np.ndarray
    velocity_mm_s: np.ndarray
    acceleration_mm_s2: np.ndarray
    jerk_mm_s3: np.ndarray
    u: np.ndarray

    @property
    def x_mm(self) -> np.ndarray:
        return self.position_mm[:, 0]

    @property
    def y_mm(self) -> np.ndarray:
        return self.position_mm[:, 1]

    def max_abs(self) -> dict[str, list[float]]:
        """Per-axis maxima of |v|, |a|, |j| (the reached maxima of a profile)."""
        return {
            "v_max_mm_s": np.abs(self.velocity_mm_s).max(axis=0).tolist(),
            "a_max_mm_s2": np.abs(self.acceleration_mm_s2).max(axis=0).tolist(),
            "jerk_max_mm_s3": np.abs(self.jerk_mm_s3).max(axis=0).tolist(),
        }


def axis_setpoints(curve: CurvePath, profile: TimedProfile) -> Setpoints:
    """Sample the per-axis setpoints of ``profile`` along ``curve``.

    Parameters
    ----------
    curve : optimizer.geometry.path.Path
        The cutting segment; its arc-length table maps ``s`` to ``u``.
    profile : TimedProfile
        ``s(t)`` along ``curve``; must stay within ``[0, curve.length]``.
    """
    profile.check_within(curve.length)
    s = np.clip(profile.s_mm, 0.0, curve.length)
    u = curve.arc_length.u_of_s(s)
    pos = np.asarray(curve(u), dtype=float)
    T = profile.sample_period_s
    # chained: the same values as backward_difference(pos, T, k) for k = 1, 2, 3
    vel = backward_difference(pos, T, 1)
    acc = backward_difference(vel, T, 1)
    return Setpoints(
        t_s=profile.t_s,
        position_mm=pos,
        velocity_mm_s=vel,
        acceleration_mm_s2=acc,
        jerk_mm_s3=backward_difference(acc, T, 1),
        u=u,
    )
