"""DXF toolpaths: SPLINE (rational, closed), LINE, ARC, CIRCLE, LWPOLYLINE (via ezdxf).

Every path entity of the modelspace becomes one cutting segment, in drawing
order; nothing is reordered or reversed. Where one entity does not start
where the previous one ended, a rapid move is recorded between them. Units
come from the header variable ``$INSUNITS`` (0 = unitless is read as mm).

Entities that carry no path (TEXT, MTEXT, DIMENSION, POINT, HATCH, ...) are
skipped with a log note; path entities this reader does not convert (ELLIPSE,
POLYLINE, INSERT blocks, ...) are errors naming the entity and its handle, so
nothing in the drawing is silently left out.
"""

from __future__ import annotations

import io
import logging
import math
from typing import Any

import numpy as np

from optimizer.errors import ToolpathError
from optimizer.geometry.examples import arc_nurbs, line_nurbs
from optimizer.geometry.nurbs import Nurbs
from optimizer.toolpath.formats.bounds import (
    coordinate_problem,
    discontinuity_problem,
    weight_ratio_problem,
    zero_length_problem,
)
from optimizer.toolpath.program import Program, RapidMove, Segment

__all__ = ["read_dxf"]

logger = logging.getLogger(__name__)

#: Gap between consecutive entities below which no rapid is recorded, mm.
JOIN_TOLERANCE_MM = 1e-6
_IGNORED = {"TEXT", "MTEXT", "DIMENSION", "POINT", "HATCH", "ATTDEF", "ATTRIB", "LEADER",
            "MLEADER", "MULTILEADER", "IMAGE", "VIEWPORT", "SOLID", "TRACE", "WIPEOUT",
            "ACAD_TABLE", "TOLERANCE", "XLINE", "RAY"}
#: $INSUNITS codes -> mm per drawing unit (ezdxf.units numbering).
_INSUNITS_MM = {0: 1.0, 1: 25.4, 2: 304.8, 4: 1.0, 5: 10.0, 6: 1000.0, 8: 25.4e-6,
                9: 25.4e-3, 10: 914.4, 12: 1e-6, 13: 1e-3, 14: 100.0}


class _Reader:
    def __init__(self, name: str) -> None:
        self.name = name
        self.scale = 1.0
        self.segments: list[Segment] = []
        self.rapids: list[RapidMove] = []
        self.last_end: np.ndarray | None = None

    def fail(self, message: str, entity: Any = None,
             field: str | None = None) -> ToolpathError:
        if entity is not None:
            message = f"{entity.dxftype()} (handle {entity.dxf.handle}): {message}"
        return ToolpathError(message, file=self.name, field=field)

    # -- geometry helpers
    def xy(self, entity: Any, points: Any) -> np.ndarray:
        """WCS points (n, 3) -> XY (n, 2) in mm; all must share one Z."""
        pts = np.asarray(points, dtype=float).reshape(-1, 3)
        if not np.all(np.isfinite(pts)):
            raise self.fail("non-finite coordinates", entity)
        if np.ptp(pts[:, 2]) > 1e-9 * max(1.0, float(np.max(np.abs(pts)))):
            raise self.fail("leaves the XY plane (Z varies); only planar XY paths are "
                            "supported", entity)
        xy = pts[:, :2] * self.scale
        i, j = np.unravel_index(int(np.argmax(np.abs(xy))), xy.shape)
        problem = coordinate_problem(float(xy[i, j]))
        if problem:
            raise self.fail(f"point {i}: {problem}", entity)
        return xy

    def check_extrusion(self, entity: Any) -> float:
        """+1 for the normal OCS (0, 0, 1), -1 for a mirrored one (0, 0, -1)."""
        ex = np.asarray(entity.dxf.get("extrusion", (0.0, 0.0, 1.0)), dtype=float)
        ex = ex / np.linalg.norm(ex)
        if abs(ex[0]) > 1e-9 or abs(ex[1]) > 1e-9:
            raise self.fail("is not parallel to the XY plane (extrusion "
                            f"{ex.round(6).tolist()})", entity)
        return 1.0 if ex[2] > 0 else -1.0

    def add(self, curve: Nurbs, kind: str, entity: Any) -> None:
        problem = (zero_length_problem(curve, len(self.segments))
                   or discontinuity_problem(curve, len(self.segments)))
        if problem:
            raise self.fail(problem, entity)
        u0, u1 = curve.domain
        start, end = curve(u0), curve(u1)
        if self.last_end is not None and np.hypot(*(start - self.last_end)) > JOIN_TOLERANCE_MM:
            self.rapids.append(RapidMove((*self.last_end, 0.0), (*start, 0.0), None,
                                         before_segment=len(self.segments), kind="rapid"))
        self.segments.append(Segment(curve, kind=kind, feed_mm_min=None, source_line=None))
        self.last_end = end

    def nurbs(self, entity: Any, *args: Any, **kwargs: Any) -> Nurbs:
        try:
            return Nurbs(*args, **kwargs)
        except ToolpathError as err:
            raise self.fail(err.message, entity, err.field) from None

    def arc(self, entity: Any, start: np.ndarray, end: np.ndarray, center: np.ndarray,
            clockwise: bool) -> None:
        try:
            curve = arc_nurbs(start, end, center, clockwise,
                              radius_tolerance_mm=1e-6 * max(1.0, float(np.max(np.abs(center)))))
        except ToolpathError as err:
            raise self.fail(err.message, entity, err.field) from None
        self.add(curve, "arc", entity)

    # -- entities
    def spline(self, e: Any) -> None:
        self.check_extrusion(e)
        if e.control_point_count() == 0:
            if e.fit_point_count() < 2:
                raise self.fail("has neither control points nor fit points", e)
            logger.info("%s: SPLINE %s has only fit points; ezdxf's interpolation "
                        "(which may differ slightly from the CAD program's) is used",
                        self.name, e.dxf.handle)
        try:
            tool = e.construction_tool()
            cp = np.asarray(tool.control_points, dtype=float)
            degree = int(tool.degree)
            knots = np.asarray(tool.knots(), dtype=float)
            weights = np.asarray(tool.weights(), dtype=float) if tool.is_rational else None
        except ToolpathError:
            raise
        except Exception as exc:  # ezdxf raises several types for broken splines
            raise self.fail(f"cannot be read ({exc})", e) from None
        if weights is not None and weights.size == 0:
            weights = None
        if weights is not None and weights.size == cp.shape[0] and np.all(weights > 0):
            spread = weight_ratio_problem(weights)
            if spread:
                raise self.fail(spread[1], e, f"weights[{spread[0]}]")
        xy = self.xy(e, cp)
        curve = self.nurbs(e, xy, degree, weights=weights, knots=knots)
        if e.closed:
            u0, u1 = curve.domain
            gap = float(np.hypot(*(curve(u0) - curve(u1))))
            if gap > JOIN_TOLERANCE_MM * max(1.0, float(np.max(np.abs(xy)))):
                raise self.fail(f"is flagged closed but its control points and knots do not "
                                f"close the curve (gap {gap:.3g} mm)", e)
        self.add(curve, "nurbs", e)

    def line(self, e: Any) -> None:
        pts = self.xy(e, [e.dxf.start, e.dxf.end])
        if np.array_equal(pts[0], pts[1]):
            logger.info("%s: LINE %s has zero length, skipped", self.name, e.dxf.handle)
            return
        self.add(line_nurbs(pts[0], pts[1]), "line", e)

    def arc_entity(self, e: Any) -> None:
        sign = self.check_extrusion(e)
        ocs = e.ocs()
        c = e.dxf.center
        r = float(e.dxf.radius)
        if not r > 0:
            raise self.fail(f"radius must be > 0, got {r:g}", e)
        a0, a1 = math.radians(e.dxf.start_angle), math.radians(e.dxf.end_angle)
        on_arc = [(c[0] + r * math.cos(a), c[1] + r * math.sin(a), c[2]) for a in (a0, a1)]
        pts = self.xy(e, [ocs.to_wcs(p) for p in (*on_arc, c)])
        if np.hypot(*(pts[0] - pts[1])) <= JOIN_TOLERANCE_MM:
            pts[1] = pts[0]  # start angle = end angle (mod 360): a full circle
        self.arc(e, pts[0], pts[1], pts[2], clockwise=sign < 0)

    def circle(self, e: Any) -> None:
        sign = self.check_extrusion(e)
        ocs = e.ocs()
        c = e.dxf.center
        r = float(e.dxf.radius)
        if not r > 0:
            raise self.fail(f"radius must be > 0, got {r:g}", e)
        start = ocs.to_wcs((c[0] + r, c[1], c[2]))
        pts = self.xy(e, [start, ocs.to_wcs(c)])
        self.arc(e, pts[0], pts[0], pts[1], clockwise=sign < 0)

    def lwpolyline(self, e: Any) -> None:
        sign = self.check_extrusion(e)
        from ezdxf.math import bulge_to_arc

        pts = list(e.get_points("xyb"))
        if e.closed and len(pts) > 1:
            pts.append(pts[0])
        if len(pts) < 2:
            raise self.fail("needs at least two vertices", e)
        ocs = e.ocs()
        z = float(e.dxf.get("elevation", 0.0))
        for (x0, y0, bulge), (x1, y1, _) in zip(pts[:-1], pts[1:], strict=True):
            if (x0, y0) == (x1, y1):
                continue
            p = self.xy(e, [ocs.to_wcs((x0, y0, z)), ocs.to_wcs((x1, y1, z))])
            if bulge == 0:
                self.add(line_nurbs(p[0], p[1]), "line", e)
                continue
            center_ocs, _, _, _ = bulge_to_arc((x0, y0), (x1, y1), bulge)
            c = self.xy(e, [ocs.to_wcs((center_ocs[0], center_ocs[1], z))])[0]
            # bulge > 0 is counterclockwise in the OCS; a mirrored OCS flips it
            self.arc(e, p[0], p[1], c, clockwise=(bulge < 0) == (sign > 0))

    def read(self, doc: Any) -> Program:
        insunits = int(doc.header.get("$INSUNITS", 0) or 0)
        if insunits not in _INSUNITS_MM:
            raise ToolpathError(f"$INSUNITS {insunits} is not a length unit this reader "
                                "knows", file=self.name, field="$INSUNITS")
        if insunits == 0:
            logger.info("%s: $INSUNITS is 0 (unitless); reading the drawing as mm", self.name)
        self.scale = _INSUNITS_MM[insunits]
        handlers = {"SPLINE": self.spline, "LINE": self.line, "ARC": self.arc_entity,
                    "CIRCLE": self.circle, "LWPOLYLINE": self.lwpolyline}
        skipped: dict[str, int] = {}
        for e in doc.modelspace():
            kind = e.dxftype()
            if kind in handlers:
                handlers[kind](e)
            elif kind in _IGNORED:
                skipped[kind] = skipped.get(kind, 0) + 1
            else:
                raise self.fail("entity type is not supported (convert it to SPLINE, LINE, "
                                "ARC or LWPOLYLINE)", e)
        if skipped:
            logger.info("%s: skipped entities without a toolpath: %s", self.name,
                        ", ".join(f"{n} {k}" for k, n in sorted(skipped.items())))
        if not self.segments:
            raise ToolpathError("no SPLINE, LINE, ARC, CIRCLE or LWPOLYLINE entity in the "
                                "modelspace", file=self.name)
        return Program(tuple(self.segments), tuple(self.rapids), "mm", self.name)


def read_dxf(data: str | bytes, name: str = "<request>") -> Program:
    """Read a DXF drawing's path entities into a :class:`Program` (mm).

    Parameters
    ----------
    data : str or bytes
        The DXF file content (ASCII DXF; bytes are decoded by ezdxf using the
        drawing's own code page).
    name : str
        File name used in error messages and as ``Program.source``.

    Returns
    -------
    Program
        One segment per path entity; rapids where consecutive entities do not
        meet.

    Raises
    ------
    ToolpathError
        Not a readable DXF, unsupported entities, non-planar geometry.
    """
    import ezdxf
    from ezdxf import recover

    try:
        if isinstance(data, str):
            doc = ezdxf.read(io.StringIO(data))  # type: ignore[attr-defined]
        else:
            doc, auditor = recover.read(io.BytesIO(bytes(data)))
            if auditor.has_errors:
                first = auditor.errors[0]
                raise ToolpathError(f"damaged DXF file: {first.message}", file=name)
    except ToolpathError:
        raise
    except Exception as exc:  # ezdxf signals broken files with many exception types
        raise ToolpathError(f"not a readable DXF file ({type(exc).__name__}: {exc})",
                            file=name) from None
    try:
        return _Reader(name).read(doc)
    except ToolpathError:
        raise
    except (ValueError, TypeError, AttributeError, IndexError, KeyError,
            ArithmeticError) as exc:
        raise ToolpathError(f"malformed DXF entity data ({type(exc).__name__}: {exc})",
                            file=name) from None
