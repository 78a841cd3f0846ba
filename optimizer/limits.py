"""Kinematic limits of the machine axes."""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from models.errors import not_utf8_message
from optimizer.errors import ProfileError

__all__ = ["AxisLimits", "MachineLimits"]


@dataclass(frozen=True)
class AxisLimits:
    """Velocity, acceleration and jerk limits of one axis (defaults: the paper's stand)."""

    v_max_mm_s: float = 2500.0
    a_max_mm_s2: float = 25_000.0
    jerk_max_mm_s3: float = 500_000.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not isinstance(value, int | float) or not math.isfinite(value) or value <= 0:
                raise ProfileError(f"must be a finite number > 0, got {value!r}", field=f.name)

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
        if self.feed_max_mm_s is not None and (
            not math.isfinite(self.feed_max_mm_s) or self.feed_max_mm_s <= 0
        ):
            raise ProfileError(
                f"must be a finite number > 0, got {self.feed_max_mm_s!r}", field="feed_max_mm_s"
            )

    @property
    def axes(self) -> tuple[AxisLimits, AxisLimits]:
        return (self.x, self.y)

    def scaled(self, factor: float) -> MachineLimits:
        """Every limit (and the feed limit) multiplied by ``factor``."""
        feed = None if self.feed_max_mm_s is None else self.feed_max_mm_s * factor
        return MachineLimits(self.x.scaled(factor), self.y.scaled(factor), feed)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any], *, source: str = "limits") -> MachineLimits:
        """Build from a dict; a subset overrides the defaults.

        Accepted keys: ``x`` and ``y`` (each a subset of :class:`AxisLimits`),
        ``all`` (applied to both axes before ``x``/``y``), ``feed_max_mm_s``.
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
                else:
                    axes[name] = replace(base, **sub)
            except ProfileError as err:
                raise ProfileError(err.message, file=source, field=f"{name}.{err.field}") from None
        return cls(axes["x"], axes["y"], data.get("feed_max_mm_s"))

    @classmethod
    def from_json(cls, path: str | Path) -> MachineLimits:
        path = Path(path)
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except json.JSONDecodeError as err:
            raise ProfileError(
                f"invalid JSON: {err.msg}", file=str(path), line=err.lineno
            ) from None
        except UnicodeDecodeError as err:
            raise ProfileError(not_utf8_message(err), file=str(path)) from None
        return cls.from_dict(data, source=str(path))
