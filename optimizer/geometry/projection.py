"""Exact contour error: signed minimum distance from points to a NURBS curve, and the foot.

For a point :math:`q` the foot parameter minimizes
:math:`g(u) = \\tfrac12 |C(u) - q|^2` over the whole domain; interior minima
satisfy :math:`g' = C' \\cdot (C - q) = 0` with
:math:`g'' = |C'|^2 + C'' \\cdot (C - q) > 0`, and the domain ends are candidates
too (a point beyond a clamped end projects onto the end point).

Method (per point, compiled with numba):

1. **Local search.** With a reference parameter ``u_ref`` (e.g. the commanded
   position of the same sample) the best of 3 samples (ends and middle) of the
   window ``[u_ref - w, u_ref + w]`` (clipped to the domain) seeds a
   safeguarded Newton iteration on :math:`g` (Newton step when
   :math:`g'' > 0`, Gauss-Newton step otherwise,
   step halving until :math:`g` decreases, clamped to the window).
2. **Global certificate and fallback.** The curve is cut once into small
   rational Bezier pieces (each knot span converted to Bezier form and halved
   until its control polygon turns by at most ``max_turn_deg`` and fits in a
   circle of radius ``max_piece_radius_mm``). By the convex hull property
   (positive weights) each piece lies inside the circle around its control
   points and inside the capsule around its end-point chord (radius: the
   largest control-point distance from the chord), so :math:`|q - c| - r` and
   the capsule distance are lower bounds of the distance to that piece. A
   binary tree of circles over consecutive pieces is walked nearest-first;
   every subtree whose bound is not below the best distance found so far is
   skipped, every remaining piece gets its own Newton minimization seeded from
   the best of 4 samples (ends included). The local result is thus only
   accepted when no other piece can be closer; the search cannot lock onto a
   wrong branch (self-intersections, a window that misses the foot, domain
   ends), as long as each flat piece's own search finds its minimum (a piece
   turns by at most 30 deg, so its distance has one minimum except for points
   close to its centers of curvature, where the distance is nearly constant
   along the piece). On a tie (within 1e-12 mm) the local result is kept,
   so feet stay on the branch of ``u_ref``.

Sign (2-D): positive when the point lies on the side of the unit normal
(:math:`N` = :math:`T` rotated +90 deg, left of the direction of travel), i.e.
the sign of :math:`C'(u) \\times (q - C(u))`; where :math:`C' = 0` the first
non-zero higher derivative gives the direction. In 3-D distances are unsigned.

Examples
--------
>>> import numpy as np
>>> from optimizer.geometry.examples import circle
>>> c = circle(10.0)
>>> pr = c.project(np.array([[0.0, 9.0], [0.0, 12.0]]))
>>> np.round(pr.distance, 12).tolist()   # inside the ccw circle = left = + normal side
[1.0, -2.0]
>>> np.round(pr.u, 12).tolist()
[0.25, 0.25]
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numba import njit
from numpy.typing import ArrayLike

from optimizer.geometry._nurbs_kernels import _binomials, _eval_point, _eval_point_on, _find_piece

if TYPE_CHECKING:
    from optimizer.geometry.nurbs import Nurbs

__all__ = ["Projection", "Projector", "project"]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class Projection:
    """Closest points of a curve to given points.

    Attributes
    ----------
    u : numpy.ndarray, shape (N,) (float for a single point)
        Foot parameters in the curve's domain.
    foot : numpy.ndarray, shape (N, d) ((d,) for a single point)
        Foot points C(u), mm.
    distance : numpy.ndarray, shape (N,) (float for a single point)
        Signed distance, mm: ``|q - C(u)|``, positive on the +normal side
        (2-D); unsigned in 3-D.
    """

    u: np.ndarray | float
    foot: np.ndarray
    distance: np.ndarray | float


# --------------------------------------------------------------------------
# compiled kernels
# --------------------------------------------------------------------------


@njit(cache=True, nogil=True)
def _dist2(q: np.ndarray, brk: np.ndarray, coef: np.ndarray, j: int, u: float, hom: np.ndarray,
           binom: np.ndarray, out: np.ndarray) -> float:  # pragma: no cover - compiled
    if j < 0:
        _eval_point(brk, coef, u, 0, hom, binom, out)
    else:
        _eval_point_on(brk, coef, j, u, 0, hom, binom, out)
    g = 0.0
    for c in range(q.shape[0]):
        r = out[0, c] - q[c]
        g += r * r
    return g


@njit(cache=True, nogil=True)
def _newton_terms(q: np.ndarray, brk: np.ndarray, coef: np.ndarray, j: int, u: float,
                  hom: np.ndarray, binom: np.ndarray,
                  out: np.ndarray) -> tuple[float, float, float, float]:  # pragma: no cover
    """g = |C - q|^2 and the derivatives g'/2 = C'.(C - q), g''/2 = |C'|^2 + C''.(C - q).

    ``j >= 0`` evaluates polynomial piece j (one-sided derivatives at its ends),
    ``j < 0`` looks the piece up.
    """
    if j < 0:
        _eval_point(brk, coef, u, 2, hom, binom, out)
    else:
        _eval_point_on(brk, coef, j, u, 2, hom, binom, out)
    g = 0.0
    g1 = 0.0
    g2 = 0.0
    sp2 = 0.0
    for c in range(q.shape[0]):
        r = out[0, c] - q[c]
        g += r * r
        g1 += out[1, c] * r
        g2 += out[2, c] * r
        sp2 += out[1, c] * out[1, c]
    return g, g1, g2 + sp2, sp2


@njit(cache=True, nogil=True)
def _minimize_on(q: np.ndarray, a: float, b: float, nseed: int, brk: np.ndarray,
                 coef: np.ndarray, span: int, hom: np.ndarray, binom: np.ndarray,
                 out: np.ndarray) -> tuple[float, float, bool]:  # pragma: no cover
    """Local minimum of |C(u) - q|^2 on [a, b] from the best of ``nseed`` samples.

    ``span`` >= 0 pins the polynomial piece (for a leaf inside one knot span, so
    derivatives at its ends are the one-sided ones of the leaf); -1 looks up.

    Returns ``(u, g, interior)`` where ``interior`` says the iteration stopped at
    a stationary point with g'' > 0 strictly inside (a, b).
    """
    best_u = a
    best_g = np.inf
    for k in range(nseed):
        t = a + (b - a) * k / (nseed - 1) if nseed > 1 else a
        g = _dist2(q, brk, coef, span, t, hom, binom, out)
        if g < best_g:
            best_g = g
            best_u = t
    u = best_u
    width = b - a
    scale_u = max(abs(a), abs(b), width)
    g, g1, g2, sp2 = _newton_terms(q, brk, coef, span, u, hom, binom, out)
    converged = False
    for _ in range(60):
        if g2 > 0.0:
            step = -g1 / g2
        elif sp2 > 0.0:
            step = -g1 / sp2
        else:
            # C' = 0 here (a doubled control point) and g concave: no derivative
            # says where to go. Step into the interior on whichever side g drops.
            moved = False
            for direction in (1.0, -1.0):
                u_try = min(max(u + direction * 1e-3 * width, a), b)
                if u_try != u:
                    gt, g1t, g2t, sp2t = _newton_terms(q, brk, coef, span, u_try, hom,
                                                       binom, out)
                    if gt < g:
                        u, g, g1, g2, sp2 = u_try, gt, g1t, g2t, sp2t
                        moved = True
                        break
            if not moved:
                break
            continue
        u_new = min(max(u + step, a), b)
        if u_new == u:
            converged = True
            break
        gn, g1n, g2n, sp2n = _newton_terms(q, brk, coef, span, u_new, hom, binom, out)
        halvings = 0
        while gn > g and abs(u_new - u) > 1e-9 * width and halvings < 40:
            step *= 0.5
            u_new = min(max(u + step, a), b)
            gn, g1n, g2n, sp2n = _newton_terms(q, brk, coef, span, u_new, hom, binom, out)
            halvings += 1
        if gn > g and abs(u_new - u) > 1e-9 * width:
            break
        du = abs(u_new - u)
        u = u_new
        g, g1, g2, sp2 = gn, g1n, g2n, sp2n
        if du <= 1e-15 * scale_u:
            converged = True
            break
    interior = converged and g2 > 0.0 and a < u < b
    return u, g, interior


@njit(cache=True, nogil=True)
def _capsule_lower_bound(q: np.ndarray, p0: np.ndarray, p1: np.ndarray,
                         rad: float) -> float:  # pragma: no cover - compiled
    """dist(q, segment p0-p1) - rad: a lower bound of the distance to a capsule's content."""
    dim = q.shape[0]
    ee = 0.0
    eq = 0.0
    for c in range(dim):
        e = p1[c] - p0[c]
        ee += e * e
        eq += e * (q[c] - p0[c])
    t = 0.0
    if ee > 0.0:
        t = min(max(eq / ee, 0.0), 1.0)
    d2 = 0.0
    for c in range(dim):
        r = q[c] - (p0[c] + t * (p1[c] - p0[c]))
        d2 += r * r
    return math.sqrt(d2) - rad


@njit(cache=True, nogil=True)
def _signed_foot(q: np.ndarray, u: float, brk: np.ndarray, coef: np.ndarray, u_end: float,
                 hom: np.ndarray, binom: np.ndarray, out: np.ndarray, foot: np.ndarray,
                 row: int) -> float:  # pragma: no cover - compiled
    """Foot point C(u) of ``q`` (into ``foot[row]``) and the signed distance ``|q - C(u)|``.

    In 2-D the sign is that of :math:`T \\times (q - C)` (positive on the left of
    the direction of travel); where :math:`C'(u) = 0` the tangent direction is
    the first non-zero derivative: the second one (pointing backwards at the
    domain end ``u_end``, where the curve arrives), else the third.
    """
    dim = q.shape[0]
    _eval_point(brk, coef, u, 3, hom, binom, out)
    d2 = 0.0
    for c in range(dim):
        r = q[c] - out[0, c]
        foot[row, c] = out[0, c]
        d2 += r * r
    dist = math.sqrt(d2)
    if dim == 2:
        tx = out[1, 0]
        ty = out[1, 1]
        side = 1.0
        if tx == 0.0 and ty == 0.0:
            tx = out[2, 0]
            ty = out[2, 1]
            if u >= u_end:
                side = -1.0
            if tx == 0.0 and ty == 0.0:
                tx = out[3, 0]
                ty = out[3, 1]
                side = 1.0
        cross = side * (tx * (q[1] - out[0, 1]) - ty * (q[0] - out[0, 0]))
        if cross < 0.0:
            dist = -dist
    return dist


@njit(cache=True, nogil=True)
def _project_kernel(points: np.ndarray, u_ref: np.ndarray, has_ref: bool, window: float,
                    brk: np.ndarray, coef: np.ndarray, leaf_lo: np.ndarray,
                    leaf_hi: np.ndarray, leaf_p0: np.ndarray, leaf_p1: np.ndarray,
                    leaf_rad: np.ndarray, node_center: np.ndarray, node_radius: np.ndarray,
                    level_offset: np.ndarray, level_size: np.ndarray, out_u: np.ndarray,
                    out_foot: np.ndarray, out_dist: np.ndarray, bound_lo: np.ndarray,
                    bound_hi: np.ndarray,
                    has_bounds: bool) -> None:  # pragma: no cover - compiled
    dim = points.shape[1]
    d_u0 = brk[0]
    d_u1 = brk[brk.shape[0] - 1]
    hom = np.empty((4, dim + 1))
    out = np.empty((4, dim))
    binom = _binomials(3)
    n_levels = level_offset.shape[0]
    stack_level = np.empty(2 * n_levels + 4, dtype=np.int64)
    stack_index = np.empty(2 * n_levels + 4, dtype=np.int64)
    q = np.empty(dim)
    for i in range(points.shape[0]):
        for c in range(dim):
            q[c] = points[i, c]
        u0 = d_u0
        u1 = d_u1
        if has_bounds:
            # only the part [bound_lo, bound_hi] of the curve is searched
            u0 = max(d_u0, bound_lo[i])
            u1 = min(d_u1, bound_hi[i])
        best_u = u0
        best_d = np.inf
        skip_leaf: int | np.integer[Any] = -1
        if has_ref or has_bounds:
            ur = min(max(u_ref[i], u0), u1) if has_ref else 0.5 * (u0 + u1)
            a = max(u0, ur - window) if has_ref else u0
            b = min(u1, ur + window) if has_ref else u1
            uu, gg, local_min = _minimize_on(q, a, b, 3, brk, coef, -1, hom, binom, out)
            best_u = uu
            best_d = math.sqrt(gg)
            skip_leaf = -1
            if local_min:
                # the leaf holding an interior local minimum would only find it again
                j = np.searchsorted(leaf_hi, uu)
                if j < leaf_lo.shape[0] and leaf_lo[j] < uu < leaf_hi[j]:
                    skip_leaf = j
        # nearest-first walk of the bounding-circle tree
        stack_level[0] = n_levels - 1
        stack_index[0] = 0
        sp = 1
        while sp > 0:
            sp -= 1
            lev = stack_level[sp]
            idx = stack_index[sp]
            node = level_offset[lev] + idx
            dc = 0.0
            for c in range(dim):
                r = q[c] - node_center[node, c]
                dc += r * r
            lower = math.sqrt(dc) - node_radius[node]
            if lower >= best_d:
                continue
            if lev == 0:
                if idx == skip_leaf:
                    continue
                if leaf_hi[idx] < u0 or leaf_lo[idx] > u1:
                    continue  # outside within_u
                if _capsule_lower_bound(q, leaf_p0[idx], leaf_p1[idx], leaf_rad[idx]) >= best_d:
                    continue
                span = _find_piece(brk, 0.5 * (leaf_lo[idx] + leaf_hi[idx]))
                lo_i = max(leaf_lo[idx], u0)
                hi_i = min(leaf_hi[idx], u1)
                uu, gg, _ = _minimize_on(q, lo_i, hi_i, 4, brk, coef, span, hom, binom, out)
                dd = math.sqrt(gg)
                if dd < best_d - 1e-12 * (1.0 + best_d) or best_d == np.inf:
                    best_d = dd
                    best_u = uu
                continue
            child = 2 * idx
            n_child = level_size[lev - 1]
            if child + 1 < n_child:
                # push the farther child first so the nearer one is walked first
                ca = level_offset[lev - 1] + child
                cb = ca + 1
                da = 0.0
                db = 0.0
                for c in range(dim):
                    ra = q[c] - node_center[ca, c]
                    rb = q[c] - node_center[cb, c]
                    da += ra * ra
                    db += rb * rb
                la = math.sqrt(da) - node_radius[ca]
                lb = math.sqrt(db) - node_radius[cb]
                if la <= lb:
                    stack_level[sp] = lev - 1
                    stack_index[sp] = child + 1
                    stack_level[sp + 1] = lev - 1
                    stack_index[sp + 1] = child
                else:
                    stack_level[sp] = lev - 1
                    stack_index[sp] = child
                    stack_level[sp + 1] = lev - 1
                    stack_index[sp + 1] = child + 1
                sp += 2
            else:
                stack_level[sp] = lev - 1
                stack_index[sp] = child
                sp += 1
        out_u[i] = best_u
        out_dist[i] = _signed_foot(q, best_u, brk, coef, d_u1, hom, binom, out, out_foot, i)


# --------------------------------------------------------------------------
# build: Bezier pieces and the circle tree
# --------------------------------------------------------------------------


def _power_to_bezier(coef: np.ndarray) -> np.ndarray:
    """Power-basis coefficients on x in [0, 1] (K, p+1, D) -> Bernstein coefficients."""
    p = coef.shape[1] - 1
    conv = np.zeros((p + 1, p + 1))
    for j in range(p + 1):
        for i in range(j + 1):
            conv[j, i] = math.comb(j, i) / math.comb(p, i)
    bez: np.ndarray = np.einsum("ji,kid->kjd", conv, coef)
    return bez


def _split_half(bez: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """de Casteljau at t = 1/2 of homogeneous Bezier pieces (K, p+1, D)."""
    p = bez.shape[1] - 1
    left = np.empty_like(bez)
    right = np.empty_like(bez)
    work = bez.copy()
    left[:, 0] = work[:, 0]
    right[:, p] = work[:, p]
    for r in range(1, p + 1):
        work = 0.5 * (work[:, :-1] + work[:, 1:])
        left[:, r] = work[:, 0]
        right[:, p - r] = work[:, -1]
    return left, right


def _turning_rad(pts: np.ndarray) -> np.ndarray:
    """Total turning angle of control polygons (K, p+1, d), zero-length edges skipped."""
    edges = np.diff(pts, axis=1)
    norms = np.linalg.norm(edges, axis=2)
    total = np.zeros(pts.shape[0])
    for k in range(edges.shape[1] - 1):
        a, b = edges[:, k], edges[:, k + 1]
        na, nb = norms[:, k], norms[:, k + 1]
        cos = np.sum(a * b, axis=1) / np.where(na * nb > 0, na * nb, 1.0)
        ang = np.arccos(np.clip(cos, -1.0, 1.0))
        total += np.where(na * nb > 0, ang, 0.0)
    # a zero edge between two others hides their angle; add the bridged angle as bound
    if edges.shape[1] >= 3:
        for k in range(edges.shape[1] - 2):
            a, b = edges[:, k], edges[:, k + 2]
            na, nb = norms[:, k], norms[:, k + 2]
            hidden = (norms[:, k + 1] == 0) & (na * nb > 0)
            cos = np.sum(a * b, axis=1) / np.where(na * nb > 0, na * nb, 1.0)
            total += np.where(hidden, np.arccos(np.clip(cos, -1.0, 1.0)), 0.0)
    return total


def _enclosing(pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Circle (bounding-box center, max distance) around each point set (K, m, d)."""
    center = 0.5 * (pts.min(axis=1) + pts.max(axis=1))
    radius = np.max(np.linalg.norm(pts - center[:, None, :], axis=2), axis=1)
    return center, radius


def _capsules(pts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Capsule (chord P0-Pp, radius) containing each control polygon (K, p+1, d).

    The radius is the largest distance of a control point from the chord
    segment, so the convex hull, and with it the curve piece, lies inside.
    """
    p0 = np.ascontiguousarray(pts[:, 0])
    p1 = np.ascontiguousarray(pts[:, -1])
    e = p1 - p0
    ee = np.sum(e * e, axis=1)
    rel = pts - p0[:, None, :]
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.where(ee[:, None] > 0, np.sum(rel * e[:, None, :], axis=2) / ee[:, None], 0.0)
    t = np.clip(t, 0.0, 1.0)
    foot = p0[:, None, :] + t[:, :, None] * e[:, None, :]
    radius = np.max(np.linalg.norm(pts - foot, axis=2), axis=1)
    return p0, p1, radius


def _merge_circles(c1: np.ndarray, r1: np.ndarray, c2: np.ndarray,
                   r2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Smallest circle containing two circles (vectorized)."""
    d = np.linalg.norm(c2 - c1, axis=1)
    r = 0.5 * (d + r1 + r2)
    with np.errstate(invalid="ignore", divide="ignore"):
        frac = np.where(d > 0, (r - r1) / d, 0.0)
    c = c1 + (c2 - c1) * frac[:, None]
    one_in_two = d + r1 <= r2
    two_in_one = d + r2 <= r1
    c = np.where(one_in_two[:, None], c2, np.where(two_in_one[:, None], c1, c))
    r = np.where(one_in_two, r2, np.where(two_in_one, r1, r))
    return c, r * (1 + 1e-12) + 1e-12


class Projector:
    """Projection index of one curve (reached as ``curve.projector``, built lazily).

    Parameters
    ----------
    curve : Nurbs
    max_piece_radius_mm : float, optional
        Largest bounding-circle radius of a leaf piece; default 1/256 of the
        control polygon's bounding-box diagonal.
    max_turn_deg : float, default 30
        Largest turning of a leaf piece's control polygon (bounds the turning
        of the curve piece, which keeps the distance unimodal on it except
        very near its centers of curvature).
    max_depth : int, default 24
        Largest number of halvings of a knot span (cusps never get flat).

    Attributes
    ----------
    n_pieces : int
        Number of leaf Bezier pieces.
    """

    def __init__(self, curve: Nurbs, *, max_piece_radius_mm: float | None = None,
                 max_turn_deg: float = 30.0, max_depth: int = 24) -> None:
        self._curve = curve
        brk, coef = curve._poly
        self._brk, self._coef = brk, coef
        dim = curve.dim
        cp = curve.control_points
        if max_piece_radius_mm is None:
            diag = float(np.linalg.norm(cp.max(axis=0) - cp.min(axis=0)))
            max_piece_radius_mm = max(diag / 256.0, 1e-9)
        max_turn = math.radians(max_turn_deg)

        bez = _power_to_bezier(np.asarray(coef))
        lo, hi = brk[:-1].copy(), brk[1:].copy()
        leaves_lo, leaves_hi, leaves_c, leaves_r, leaves_cap = [], [], [], [], []
        for depth in range(max_depth + 1):
            pts = bez[:, :, :dim] / bez[:, :, dim:]
            center, radius = _enclosing(pts)
            ok = (radius <= max_piece_radius_mm) & (_turning_rad(pts) <= max_turn)
            if depth == max_depth:
                ok[:] = True
            leaves_lo.append(lo[ok])
            leaves_hi.append(hi[ok])
            leaves_c.append(center[ok])
            leaves_r.append(radius[ok])
            leaves_cap.append(pts[ok])
            if np.all(ok):
                break
            left, right = _split_half(bez[~ok])
            mid = 0.5 * (lo[~ok] + hi[~ok])
            bez = np.concatenate([left, right])
            lo = np.concatenate([lo[~ok], mid])
            hi = np.concatenate([mid, hi[~ok]])
        lo = np.concatenate(leaves_lo)
        hi = np.concatenate(leaves_hi)
        order = np.argsort(lo, kind="stable")
        self._leaf_lo = np.ascontiguousarray(lo[order])
        self._leaf_hi = np.ascontiguousarray(hi[order])
        centers = np.concatenate(leaves_c)[order]
        radii = np.concatenate(leaves_r)[order] * (1 + 1e-12) + 1e-12
        p0, p1, cap_r = _capsules(np.concatenate(leaves_cap)[order])
        self._leaf_p0, self._leaf_p1 = p0, p1
        self._leaf_rad = cap_r * (1 + 1e-12) + 1e-12

        level_c, level_r = [centers], [radii]
        while level_c[-1].shape[0] > 1:
            c, r = level_c[-1], level_r[-1]
            n_pairs = c.shape[0] // 2
            mc, mr = _merge_circles(c[0:2 * n_pairs:2], r[0:2 * n_pairs:2],
                                    c[1:2 * n_pairs:2], r[1:2 * n_pairs:2])
            if c.shape[0] % 2:
                mc = np.concatenate([mc, c[-1:]])
                mr = np.concatenate([mr, r[-1:]])
            level_c.append(mc)
            level_r.append(mr)
        sizes = np.array([c.shape[0] for c in level_c], dtype=np.int64)
        self._level_size = sizes
        self._level_offset = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
        self._node_center = np.ascontiguousarray(np.concatenate(level_c))
        self._node_radius = np.ascontiguousarray(np.concatenate(level_r))
        self.n_pieces = int(self._leaf_lo.size)
        u0, u1 = curve.domain
        self._default_window = (u1 - u0) / max(1, brk.size - 1)
        logger.debug("projector: %d pieces, %d tree levels", self.n_pieces, sizes.size)

    def project(self, points: ArrayLike, u_ref: ArrayLike | None = None, *,
                window_u: float | None = None,
                within_u: tuple[ArrayLike, ArrayLike] | None = None) -> Projection:
        """Signed minimum distance and foot point for each point.

        Parameters
        ----------
        points : array_like, shape (N, d) or (d,)
            Points, mm (d = curve.dim).
        u_ref : float or array_like, shape (N,), optional
            Reference parameters seeding the local search (see module notes).
        window_u : float, optional
            Half-width of the local search window, parameter units; default
            the mean knot-span width.
        within_u : tuple of (array_like, array_like), optional
            ``(lo, hi)``, shape (N,) each: search only the part of the curve with
            parameter in ``[lo, hi]`` for each point (the distance to that part,
            e.g. the branch of the reference point where the curve crosses
            itself; :func:`optimizer.planning.contour.actual_errors`). The certificate
            holds within the bounds.

        Returns
        -------
        Projection
            Arrays for (N, d) input; float / (d,) fields for one (d,) point.
        """
        pts = np.asarray(points, dtype=float)
        single = pts.ndim == 1
        pts2 = np.ascontiguousarray(np.atleast_2d(pts))
        dim = self._curve.dim
        if pts2.ndim != 2 or pts2.shape[1] != dim:
            raise ValueError(f"points must have shape (N, {dim}) or ({dim},), got {pts.shape}")
        n = pts2.shape[0]
        if u_ref is None:
            ref = np.zeros(1)
            has_ref = False
        else:
            ref = np.ascontiguousarray(np.broadcast_to(np.asarray(u_ref, dtype=float), (n,)))
            has_ref = True
        window = self._default_window if window_u is None else float(window_u)
        if within_u is None:
            lo_b = hi_b = np.zeros(1)
            has_bounds = False
        else:
            lo_b = np.broadcast_to(np.asarray(within_u[0], float), (n,))
            hi_b = np.broadcast_to(np.asarray(within_u[1], float), (n,))
            d0, d1 = self._curve.domain
            if not (np.all(np.isfinite(lo_b)) and np.all(np.isfinite(hi_b))):
                raise ValueError("within_u: bounds must be finite")
            if np.any(hi_b < lo_b):
                raise ValueError("within_u: every lo must be <= its hi")
            if np.any(hi_b < d0) or np.any(lo_b > d1):
                raise ValueError(f"within_u: bounds outside the domain [{d0:g}, {d1:g}]")
            lo_b = np.ascontiguousarray(np.clip(lo_b, d0, d1))
            hi_b = np.ascontiguousarray(np.clip(hi_b, d0, d1))
            has_bounds = True
        out_u = np.empty(n)
        out_foot = np.empty((n, dim))
        out_dist = np.empty(n)
        _project_kernel(pts2, ref, has_ref, window, self._brk, self._coef, self._leaf_lo,
                        self._leaf_hi, self._leaf_p0, self._leaf_p1, self._leaf_rad,
                        self._node_center, self._node_radius,
                        self._level_offset, self._level_size, out_u, out_foot, out_dist,
                        lo_b, hi_b, has_bounds)
        if dim != 2:
            out_dist = np.abs(out_dist)
        if single:
            return Projection(u=float(out_u[0]), foot=out_foot[0], distance=float(out_dist[0]))
        return Projection(u=out_u, foot=out_foot, distance=out_dist)


def project(curve: Nurbs, points: ArrayLike, u_ref: ArrayLike | None = None,
            **kwargs: Any) -> Projection:
    """Function form of :meth:`Projector.project` (uses the curve's cached projector)."""
    return curve.projector.project(points, u_ref=u_ref, **kwargs)
