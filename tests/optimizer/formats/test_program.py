"""Program, Segment, RapidMove: frozen containers with validated fields."""

from __future__ import annotations

import dataclasses

import pytest

from optimizer.errors import ToolpathError
from optimizer.geometry.examples import line_nurbs
from optimizer.toolpath.program import Program, RapidMove, Segment


def test_segment_fields_and_validation():
    seg = Segment(line_nurbs((0, 0), (3, 4)), kind="line", feed_mm_min=600.0, source_line=7)
    assert seg.start_mm == (0.0, 0.0) and seg.end_mm == (3.0, 4.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        seg.kind = "arc"  # type: ignore[misc]
    with pytest.raises(ToolpathError, match="segment kind"):
        Segment(seg.curve, kind="spline")
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ToolpathError, match="feed"):
            Segment(seg.curve, feed_mm_min=bad)


def test_rapids_are_ordered_metadata():
    seg = Segment(line_nurbs((0, 0), (1, 0)))
    up = RapidMove((1, 0, 0), (1, 0, 5), 3, before_segment=1, kind="plunge", feed_mm_min=100)
    over = RapidMove((1, 0, 5), (9, 0, 5), 4, before_segment=1)
    p = Program((seg,), (up, over), source="x.ngc")
    assert p.n_segments == 1
    assert p.rapids_before(0) == () and p.rapids_before(1) == (up, over)
    assert over.length_mm == pytest.approx(8.0)
    assert isinstance(over.start[0], float)
    with pytest.raises(ToolpathError, match="precedes segment 2"):
        Program((seg,), (RapidMove((0, 0, 0), (1, 1, 1), 1, before_segment=2),))
    with pytest.raises(ToolpathError, match="move kind"):
        RapidMove((0, 0, 0), (1, 1, 1), 1, kind="jump")
    with pytest.raises(ToolpathError, match="always in mm"):
        Program((seg,), units="inch")
