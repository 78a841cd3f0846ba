"""The REST schema's ranges of limits and tolerance are the optimizer's (one definition:
the schema keeps literal numbers so that importing it does not load the optimizer)."""

from __future__ import annotations

from optimizer.planning.limits import LIMIT_RANGES, TOLERANCE_RANGE_MM
from service import schemas


def _range(model: type, field: str) -> tuple[float, float]:
    meta = {type(m).__name__: m for m in model.model_fields[field].metadata}
    return meta["Ge"].ge, meta["Le"].le


def test_axis_limit_ranges_are_the_optimizers() -> None:
    for field in ("v_max_mm_s", "a_max_mm_s2", "jerk_max_mm_s3"):
        assert _range(schemas.AxisLimits, field) == LIMIT_RANGES[field]


def test_feed_and_tolerance_ranges_are_the_optimizers() -> None:
    assert _range(schemas.MachineLimits, "feed_max_mm_s") == LIMIT_RANGES["feed_max_mm_s"]
    assert _range(schemas.OptimizeRequest, "tolerance_mm") == TOLERANCE_RANGE_MM
