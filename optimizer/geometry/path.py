"""The path interface the planners take, and the sub-path of a curve between two arc lengths.

Every planning algorithm (:mod:`optimizer.planning.baseline`, :mod:`optimizer.planning.pipeline`,
:mod:`optimizer.planning.retime`, :mod:`optimizer.planning.evaluation`,
:mod:`optimizer.planning.ocp`) reads a
path through :class:`Path` only: positions and parametric derivatives in the curve's
own parameter ``u``, the differential geometry, the projection of measured points, and
the arc-length map ``s <-> u`` with ``s`` from 0 to ``length`` (as toppra's algorithms
take an ``AbstractGeometricPath``). :class:`optimizer.geometry.nurbs.Nurbs` is one;
:class:`SubPath` is the part of one between two arc lengths.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike

if TYPE_CHECKING:
    from optimizer.geometry.nurbs import DifferentialGeometry

__all__ = ["ArcLengthMap", "Path", "SubPath"]


class ArcLengthMap(Protocol):
    """Arc length ``s(u)`` and its inverse ``u(s)`` of a path, mm."""

    @property
    def length_mm(self) -> float:
        """Total arc length, mm."""
        ...

    def u_of_s(self, s_mm: ArrayLike) -> np.ndarray:
        """Parameter at arc lengths ``s_mm`` (0 .. ``length_mm``)."""
        ...

    def s_of_u(self, u: ArrayLike) -> np.ndarray:
        """Arc length at parameters ``u``, mm."""
        ...


@runtime_checkable
class Path(Protocol):
    """What a planner needs of a path in the XY plane (positions in mm).

    ``u`` is the path's own parameter; every planner works in arc length ``s`` and goes
    to ``u`` through :attr:`arc_length`.
    """

    @property
    def length(self) -> float:
        """Arc length of the path, mm."""
        ...

    @property
    def arc_length(self) -> ArcLengthMap:
        """The map ``s <-> u`` (``s`` from 0 at the path's start)."""
        ...

    def __call__(self, u: ArrayLike, nu: int = 0) -> np.ndarray:
        """Position (``nu = 0``) or ``nu``-th parametric derivative at ``u``, shape (N, d)."""
        ...

    def derivatives(self, u: ArrayLike, order: int = 3) -> np.ndarray:
        """Position and parametric derivatives up to ``order``, shape (order + 1, N, d)."""
        ...

    def geometry(self, u: ArrayLike) -> DifferentialGeometry:
        """Unit tangent, unit normal, curvature and its arc-length derivative at ``u``."""
        ...

    def tangent(self, u: ArrayLike) -> np.ndarray:
        """Unit tangent at ``u``, shape (N, d)."""
        ...

    def normal(self, u: ArrayLike) -> np.ndarray:
        """Unit normal at ``u`` (tangent turned +90 deg), shape (N, d)."""
        ...

    def curvature(self, u: ArrayLike) -> np.ndarray:
        """Signed curvature at ``u``, 1/mm, shape (N,)."""
        ...

    def project(self, points: ArrayLike, u_ref: ArrayLike | None = None,
                **kwargs: Any) -> Any:
        """Signed minimum distance of ``points`` to the path and the foot points
        (:class:`optimizer.geometry.projection.Projection`)."""
        ...


class _ShiftedArcLength:
    """The arc-length map of a curve with ``s`` measured from ``s0``."""

    def __init__(self, table: ArcLengthMap, s0_mm: float, length_mm: float) -> None:
        self._table, self._s0 = table, s0_mm
        self._length = length_mm

    @property
    def length_mm(self) -> float:
        return self._length

    def u_of_s(self, s_mm: ArrayLike) -> np.ndarray:
        return np.asarray(self._table.u_of_s(np.asarray(s_mm, dtype=float) + self._s0))

    def s_of_u(self, u: ArrayLike) -> np.ndarray:
        s: np.ndarray = np.asarray(self._table.s_of_u(u)) - self._s0
        return s


class SubPath:
    """The part ``s0 <= s <= s1`` of a path, with arc length measured from ``s0``.

    Evaluation (``path(u)``, ``geometry``, ``tangent``, ``project``, ...) is the
    whole path's, in its own parameter ``u`` (the planners reach ``u`` only through
    :attr:`arc_length`, whose ``u_of_s`` maps ``0 .. length`` into the span); only
    :attr:`length` and :attr:`arc_length` are the span's. Used to plan a segment with
    interior corners as rest-to-rest pieces.

    Parameters
    ----------
    path : Path
        The whole path.
    s0_mm, s1_mm : float
        Arc lengths of the span's ends on ``path``, mm, ``s0 < s1``.
    """

    def __init__(self, path: Path, s0_mm: float, s1_mm: float) -> None:
        self.path = path
        self.s0_mm, self.s1_mm = float(s0_mm), float(s1_mm)
        self._arc_length = _ShiftedArcLength(path.arc_length, self.s0_mm,
                                             self.s1_mm - self.s0_mm)

    @property
    def length(self) -> float:
        return self.s1_mm - self.s0_mm

    @property
    def arc_length(self) -> ArcLengthMap:
        return self._arc_length

    def __call__(self, u: ArrayLike, nu: int = 0) -> np.ndarray:
        return self.path(u, nu)

    def derivatives(self, u: ArrayLike, order: int = 3) -> np.ndarray:
        return self.path.derivatives(u, order=order)

    def geometry(self, u: ArrayLike) -> DifferentialGeometry:
        return self.path.geometry(u)

    def tangent(self, u: ArrayLike) -> np.ndarray:
        return self.path.tangent(u)

    def normal(self, u: ArrayLike) -> np.ndarray:
        return self.path.normal(u)

    def curvature(self, u: ArrayLike) -> np.ndarray:
        return self.path.curvature(u)

    def project(self, points: ArrayLike, u_ref: ArrayLike | None = None,
                **kwargs: Any) -> Any:
        return self.path.project(points, u_ref=u_ref, **kwargs)
