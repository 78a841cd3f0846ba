"""Kinematic limits of the machine axes, and the ranges a user may give.

:data:`LIMIT_RANGES` and :data:`TOLERANCE_RANGE_MM` are the one definition of
what a limits file (``contourfeed optimize --machine-limits``) and a REST
request (``limits``, ``tolerance_mm``) accept: physical values, from a creeping
0.01 mm/s to far beyond any machine tool. The dataclasses themselves accept
any finite positive value (scaled limits, a programmed feed cap).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from models.errors import not_utf8_message
from optimizer.errors import ProfileError

__all__ = [
    "LIMIT_RANGES",
    "TOLERANCE_RANGE_MM",
    "AxisLimits",
    "MachineLimits",
    "check_tolerance_mm",
]

#: Inclusive range of each limit a user may give (limits file, REST request).
LIMIT_RANGES: dict[str, tuple[float, float]] = {
    "v_max_mm_s": (0.01, 1e5),
    "a_max_mm_s2": (0.1, 1e8),
    "jerk_max_mm_s3": (1.0, 1e11),
    "feed_max_mm_s": (0.01, 1e5),
}
#: Inclusive range of the contour tolerance a user may ask for, mm.
TOLERANCE_RANGE_MM: tuple[float, float] = (1e-4, 10.0)


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _in_range(value: Any, bounds: tuple[float, float], field: str, what: str = "a number"
              ) -> float:
    """``value`` as a float if it is a finite number within ``bounds`` (inclusive), else
    :class:`ProfileError` naming ``field`` and the range."""
    lo, hi = bounds
    if not (_is_number(value) and math.isfinite(value) and lo <= value <= hi):
        raise ProfileError(f"must be {what} in [{lo:g}, {hi:g}], got {value!r}", field=field)
    return float(value)


def _check_range(name: str, value: Any) -> None:
    """Raise :class:`ProfileError` unless ``value`` is a number within ``LIMIT_RANGES[name]``."""
    _in_range(value, LIMIT_RANGES[name], name)


def check_tolerance_mm(value: Any, *, field: str = "tolerance_mm") -> float:
    """``value`` as a float if it is a tolerance within :data:`TOLERANCE_RANGE_MM`.

    Raises
    ------
    ProfileError
        Naming ``field`` (``--tolerance`` on the command line) and the range.
    """
    return _in_range(value, TOLERANCE_RANGE_MM, field, "a number of mm")


@dataclass(frozen=True)
class AxisLimits:
    """Velocity, acceleration and jerk limits of one axis (defaults: the paper's stand)."""

    v_max_mm_s: float = 2500.0
    a_max_mm_s2: float = 25_000.0
    jerk_max_mm_s3: float = 500_000.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not _is_number(value) or not math.isfinite(value) or value <= 0:
                raise ProfileError(f"must be a finite number > 0, got {value!r}", field=f.name)

    def check_ranges(self) -> None:
        """Raise :class:`ProfileError` unless every limit is within :data:`LIMIT_RANGES`."""
        for f in fields(self):
            _check_range(f.name, getattr(self, f.name))

    def scaled(self, factor: float) -> AxisLimits:
        """All three limits multiplied by ``factor`` (a feed override)."""
        return AxisLimits(
            self.v_max_mm_s * factor, self.a_max_mm_s2 * factor, self.jerk_max_mm_s3 * factor
        )


@dataclass(frozen=True)
class MachineLimits:
    """Per-axis limits plus an optional tangential (path) feed limit."""

    x: AxisLimits = field(default_factory=AxisLimits)
    y: AxisLimits = field(default_factory=AxisLimits)
    feed_max_mm_s: float | None = None

    def __post_init__(self) -> None:
        feed = self.feed_max_mm_s
        if feed is not None and (not _is_number(feed) or not math.isfinite(feed) or feed <= 0):
            raise ProfileError(
                f"must be a finite number > 0, got {self.feed_max_mm_s!r}", field="feed_max_mm_s"
            )

    @property
    def axes(self) -> tuple[AxisLimits, AxisLimits]:
        return (self.x, self.y)

    @property
    def fastest_feed_mm_s(self) -> float:
        """Fastest path feed these limits allow, mm/s.

        Neither above the tangential limit nor above ``hypot(vx, vy)``, both
        axes at their velocity limits: ``length / fastest_feed_mm_s`` is a lower
        bound of a path's motion time.
        """
        fastest = math.hypot(self.x.v_max_mm_s, self.y.v_max_mm_s)
        if self.feed_max_mm_s is not None:
            fastest = min(fastest, float(self.feed_max_mm_s))
        return fastest

    def check_ranges(self) -> None:
        """Raise :class:`ProfileError` unless every limit is within :data:`LIMIT_RANGES`.

        What a user may give (a limits file, a REST request); the field names the
        axis (``x.v_max_mm_s``).
        """
        for name, axis in (("x", self.x), ("y", self.y)):
            try:
                axis.check_ranges()
            except ProfileError as err:
                raise ProfileError(err.message, field=f"{name}.{err.field}") from None
        if self.feed_max_mm_s is not None:
            _check_range("feed_max_mm_s", self.feed_max_mm_s)

    def scaled(self, factor: float) -> MachineLimits:
        """Every limit (and the feed limit) multiplied by ``factor``."""
        feed = None if self.feed_max_mm_s is None else self.feed_max_mm_s * factor
        return MachineLimits(self.x.scaled(factor), self.y.scaled(factor), feed)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(
        cls, data: dict[str, Any], *, source: str = "limits", checked: bool = False
    ) -> MachineLimits:
        """Build from a dict; a subset overrides the defaults.

        Accepted keys: ``x`` and ``y`` (each a subset of :class:`AxisLimits`),
        ``all`` (applied to both axes before ``x``/``y``), ``feed_max_mm_s``.

        Parameters
        ----------
        data : dict
        source : str
            File (or request part) named in errors.
        checked : bool
            Also refuse values outside :data:`LIMIT_RANGES` (what a user gives;
            limits stored in a result may be scaled below them).

        Raises
        ------
        ProfileError
            Naming ``source`` and the field (``all.a_max_mm_s2``).
        """
        if not isinstance(data, dict):
            raise ProfileError("limits must be a JSON object", file=source)
        known = {"x", "y", "all", "feed_max_mm_s"}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ProfileError(f"unknown key(s) {unknown}, expected {sorted(known)}", file=source)
        axis_keys = {f.name for f in fields(AxisLimits)}
        base = AxisLimits()
        axes = {}
        for name in ("all", "x", "y"):
            sub = data.get(name, {})
            if not isinstance(sub, dict):
                raise ProfileError("must be an object", file=source, field=name)
            bad = sorted(set(sub) - axis_keys)
            if bad:
                raise ProfileError(
                    f"unknown key(s) {bad}, expected {sorted(axis_keys)}", file=source, field=name
                )
            try:
                if name == "all":
                    base = replace(base, **sub)
                    if checked:
                        for key, value in sub.items():
                            _check_range(key, value)
                else:
                    axes[name] = replace(base, **sub)
            except ProfileError as err:
                raise ProfileError(err.message, file=source, field=f"{name}.{err.field}") from None
        try:
            limits = cls(axes["x"], axes["y"], data.get("feed_max_mm_s"))
            if checked:
                limits.check_ranges()
        except ProfileError as err:
            raise ProfileError(err.message, file=source, field=err.field) from None
        return limits

    @classmethod
    def from_json(cls, path: str | Path) -> MachineLimits:
        """Read a limits file (:meth:`from_dict` form), values within :data:`LIMIT_RANGES`."""
        path = Path(path)
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except json.JSONDecodeError as err:
            raise ProfileError(
                f"invalid JSON: {err.msg}", file=str(path), line=err.lineno
            ) from None
        except UnicodeDecodeError as err:
            raise ProfileError(not_utf8_message(err), file=str(path)) from None
        return cls.from_dict(data, source=str(path), checked=True)
