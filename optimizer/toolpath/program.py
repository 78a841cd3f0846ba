"""A toolpath program: the cutting segments and the non-cutting moves between them.

Every reader in :mod:`optimizer.toolpath.formats` returns a :class:`Program`. Its
``segments`` are the cutting moves, each one curve the feedrate optimizer
plans from rest to rest; its ``rapids`` are everything else the machine does
in between (``G0`` rapids and feed moves that do not move X or Y, such as
``G1 Z-1`` plunges), kept as metadata so a program can be written back or
timed end to end.

All lengths are millimetres, whatever the units of the source file.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import KW_ONLY, dataclass
from typing import TYPE_CHECKING

from optimizer.errors import ToolpathError

if TYPE_CHECKING:
    from optimizer.geometry.nurbs import Nurbs

__all__ = ["MachineWord", "Program", "RapidMove", "Segment", "SEGMENT_KINDS", "MOVE_KINDS"]

#: What a cutting segment was in its source file.
SEGMENT_KINDS = ("nurbs", "line", "arc")
#: What a non-cutting move is: a ``G0`` rapid, or a feed move along Z only.
MOVE_KINDS = ("rapid", "plunge")


@dataclass(frozen=True)
class Segment:
    """One cutting segment: a curve the tool follows at feed, from rest to rest.

    Parameters
    ----------
    curve : Nurbs
        The path in the XY plane, mm. Lines and arcs are exact NURBS too
        (degree 1, and rational quadratic).
    kind : {"nurbs", "line", "arc"}
        What the segment was in the source file.
    feed_mm_min : float or None
        Programmed feed rate (``F`` word) in effect for the segment, mm/min;
        None when the format carries none (DXF) or none was given.
    source_line : int or None
        1-based line of the source file the segment comes from (for G-code
        NURBS blocks: the ``G5.2``/``G6.2`` line that opens the block), None
        when the format has no lines (JSON, DXF).
    """

    curve: Nurbs
    _: KW_ONLY
    kind: str = "nurbs"
    feed_mm_min: float | None = None
    source_line: int | None = None

    def __post_init__(self) -> None:
        if self.kind not in SEGMENT_KINDS:
            raise ToolpathError(
                f"segment kind must be one of {', '.join(SEGMENT_KINDS)}, got {self.kind!r}",
                field="kind",
            )
        if self.feed_mm_min is not None and not (
            math.isfinite(self.feed_mm_min) and self.feed_mm_min > 0
        ):
            raise ToolpathError(
                f"feed must be a positive finite number, got {self.feed_mm_min!r}",
                field="feed_mm_min",
                line=self.source_line,
            )

    @property
    def start_mm(self) -> tuple[float, ...]:
        """First point of the curve, mm."""
        return tuple(float(v) for v in self.curve(self.curve.domain[0]))

    @property
    def end_mm(self) -> tuple[float, ...]:
        """Last point of the curve, mm."""
        return tuple(float(v) for v in self.curve(self.curve.domain[1]))


@dataclass(frozen=True)
class RapidMove:
    """A non-cutting straight move between cutting segments.

    Parameters
    ----------
    start, end : tuple of float, shape (3,)
        X, Y, Z of the move's ends, mm. Formats without Z (JSON, DXF) use 0.
    source_line : int or None
        1-based source line of the move.
    before_segment : int
        Index in :attr:`Program.segments` of the cutting segment this move
        precedes; ``len(program.segments)`` for moves after the last cut.
    kind : {"rapid", "plunge"}
        ``"rapid"`` for ``G0`` (and the gaps between DXF entities),
        ``"plunge"`` for feed moves (``G1``) that change only Z.
    feed_mm_min : float or None
        Feed of a plunge, mm/min; None for rapids.
    """

    start: tuple[float, ...]
    end: tuple[float, ...]
    source_line: int | None
    _: KW_ONLY
    before_segment: int = 0
    kind: str = "rapid"
    feed_mm_min: float | None = None

    def __post_init__(self) -> None:
        if self.kind not in MOVE_KINDS:
            raise ToolpathError(
                f"move kind must be one of {', '.join(MOVE_KINDS)}, got {self.kind!r}",
                field="kind",
            )
        object.__setattr__(self, "start", tuple(float(v) for v in self.start))
        object.__setattr__(self, "end", tuple(float(v) for v in self.end))

    @property
    def length_mm(self) -> float:
        """Straight-line length of the move, mm."""
        return math.dist(self.start, self.end)


@dataclass(frozen=True)
class MachineWord:
    """Spindle, tool and other machine words of the source (``M3 S12000``, ``T2 M6``), kept
    so an export can write them back in place.

    Parameters
    ----------
    text : str
        The words as the export writes them (``"S12000 M3"``), in LinuxCNC's order of
        execution on a line (S, T, M).
    source_line : int or None
        1-based line of the source.
    before_segment : int
        Index of the cutting segment the words precede (``len(segments)``: after the
        last cut).
    after_rapids : int
        How many of :attr:`Program.rapids` precede the words.
    """

    text: str
    source_line: int | None
    _: KW_ONLY
    before_segment: int = 0
    after_rapids: int = 0


@dataclass(frozen=True)
class Program:
    """An ordered toolpath: cutting segments plus the moves between them.

    Parameters
    ----------
    segments : tuple of Segment
        Cutting segments in machining order.
    rapids : tuple of RapidMove
        Non-cutting moves in machining order; ``RapidMove.before_segment``
        says which cutting segment each one precedes.
    units : str
        Always ``"mm"``: readers convert inches on the way in.
    source : str or None
        File name (or ``"<request>"``) the program was read from.
    words : tuple of MachineWord
        M, S and T words of the source in order (G-code only).
    """

    segments: tuple[Segment, ...]
    rapids: tuple[RapidMove, ...] = ()
    units: str = "mm"
    source: str | None = None
    words: tuple[MachineWord, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "segments", tuple(self.segments))
        object.__setattr__(self, "rapids", tuple(self.rapids))
        object.__setattr__(self, "words", tuple(self.words))
        if self.units != "mm":
            raise ToolpathError(
                f"a Program is always in mm, got units {self.units!r}",
                file=self.source,
                field="units",
            )
        n = len(self.segments)
        for rapid in self.rapids:
            if not 0 <= rapid.before_segment <= n:
                raise ToolpathError(
                    f"rapid move precedes segment {rapid.before_segment}, "
                    f"but the program has {n} segments",
                    file=self.source,
                    line=rapid.source_line,
                )

    @property
    def n_segments(self) -> int:
        """Number of cutting segments."""
        return len(self.segments)

    def words_before(self, index: int) -> tuple[MachineWord, ...]:
        """The machine words between segment ``index - 1`` and segment ``index``."""
        return tuple(w for w in self.words if w.before_segment == index)

    def rapids_before(self, index: int) -> tuple[RapidMove, ...]:
        """The non-cutting moves between segment ``index - 1`` and segment ``index``."""
        return tuple(r for r in self.rapids if r.before_segment == index)

    def fitted(self, extent_mm: float, centre_mm: tuple[float, float]) -> Program:
        """The same program scaled by one factor and moved in X/Y.

        The cutting segments' bounding box (sampled, 2000 points per segment)
        becomes ``extent_mm`` wide along its longer side, centred on
        ``centre_mm``; Z, weights, knots and degrees are kept, and rapids move
        with the segments. How the benchmarks put the 6..130 mm LinuxCNC test
        pieces into a 1200 mm work area.
        """
        import numpy as np

        from optimizer.geometry.nurbs import Nurbs

        if not self.segments:
            raise ToolpathError("the program has no cutting segments to fit", file=self.source)
        if not (math.isfinite(extent_mm) and extent_mm > 0):
            raise ToolpathError(f"extent must be > 0 mm, got {extent_mm!r}", field="extent_mm")
        pts = np.vstack([np.asarray(seg.curve(np.linspace(*seg.curve.domain, 2000)))[:, :2]
                         for seg in self.segments])
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        size = float((hi - lo).max())
        if size <= 0:
            raise ToolpathError("the program's cutting segments have no extent",
                                file=self.source)
        k = extent_mm / size
        mid, centre = 0.5 * (lo + hi), np.asarray(centre_mm, dtype=float)

        def move(xy: np.ndarray) -> np.ndarray:
            moved: np.ndarray = (xy - mid) * k + centre
            return moved

        segments = []
        for seg in self.segments:
            cp = np.array(seg.curve.control_points, dtype=float)
            cp[:, :2] = move(cp[:, :2])
            curve = Nurbs(cp, seg.curve.degree, seg.curve.weights, seg.curve.knots)
            segments.append(dataclasses.replace(seg, curve=curve))
        rapids = []
        for r in self.rapids:
            ends = [(*move(np.asarray(p[:2])), *p[2:]) for p in (r.start, r.end)]
            rapids.append(dataclasses.replace(r, start=ends[0], end=ends[1]))
        return dataclasses.replace(self, segments=tuple(segments), rapids=tuple(rapids))

