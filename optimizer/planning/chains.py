"""Cutting runs planned as one smooth path: G1 chains, lines and arcs, NURBS blocks joined.

CAM systems post most contours as thousands of ``G1`` chords, or as lines joined
to ``G2``/``G3`` arcs, or as NURBS blocks joined to each other. Planned block by
block every join is a stop; passed exactly, a tangent line-to-arc join still has
a curvature jump that the per-sample jerk limit answers with a crawl. Here every
*cutting run* (consecutive cutting segments with no rapid or plunge between them,
each starting where the last ended) becomes one path:

1. **Corners.** A turn sharper than ``corner_deg`` between two blocks (or a
   tangent discontinuity inside a NURBS block, :func:`optimizer.geometry.corners.
   corner_arc_lengths`) is a real corner: the path is split there and the
   planner stops at it, as before.
2. **Fit.** Each piece between corners is replaced by a cubic B-spline with
   simple interior knots (C2: curvature-continuous), least squares against
   dense samples of the program *as written* (the chords, arcs and NURBS
   themselves), parametrized by the programmed arc length, through the run's
   ends. Knots are inserted (span halving) wherever the fit is not within the
   share ``delta`` of the budget; local P-spline penalties (third differences
   of the control points, Eilers & Marx 1996) then make it as smooth as the
   share allows. For chord chains a *minimax* fit is the alternative: equal
   weight on the vertices and the chord midpoints and Lawson's reweighting
   (Lawson 1961) put the curve near half of the chords' sagitta both ways,
   where plain least squares stays at two thirds at the vertices (closer, but
   with more curvature ripple). This is the confined-error B-spline fitting of
   G1 toolpath smoothing (the "compressor" of industrial controls) done with
   :func:`scipy.interpolate.make_lsq_spline` and
   :meth:`scipy.interpolate.BSpline.design_matrix`; line/arc curvature jumps
   and small turns get a curvature-continuous transition within ``delta`` from
   the same fit.
3. **Certificate.** The deviation is bounded both ways, not only at samples:
   with the programmed path sampled every ``h`` of its arc length ``s`` and the
   fit ``F`` evaluated at the same parameters, every point of either curve is
   within ``max_i |F(s_i) - P(s_i)| + h (1 + max |F'|) / 2`` of the other (both
   are Lipschitz in ``s``: ``|P'| = 1``, ``|F'|`` bounded by its samples plus
   ``h max |F''|``), an upper bound on the Hausdorff distance.
   :attr:`PathFit.deviation_mm` is that bound, and the planner gets
   ``tolerance - deviation`` for the dynamic error and the model margin.

A run of one segment is kept exact (nothing to join). Unless the user sets the
share, :func:`plan_joined` plans a fitted run on up to four fits (the default
share; for chord chains the minimax fit at it and at ``MINIMAX_WIDER`` times it;
plain fits at ``ALTERNATIVE_SHARES`` of the budget)
and keeps the fastest plan that is ``ok``. The budget is split as
``deviation + predicted dynamic contour error + model margin <= tolerance``: by
the triangle inequality the machine's distance to the program as written is at
most its distance to the planned path plus the planned path's distance to the
program.

References: C. L. Lawson, *Contributions to the theory of linear least maximum
approximation*, PhD thesis, UCLA 1961; P. H. C. Eilers and B. D. Marx, *Flexible
smoothing with B-splines and penalties*, Statistical Science 11 (1996); L. Piegl and
W. Tiller, *The NURBS Book*, section 9.4 (least-squares curve approximation with
error bound).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy import sparse
from scipy.interpolate import BSpline, make_lsq_spline
from scipy.sparse.linalg import spsolve

from optimizer.errors import ToolpathError
from optimizer.geometry.nurbs import Nurbs
from optimizer.planning.profile import TimedProfile
from optimizer.planning.reports import PathTried
from optimizer.planning.result import PlannedPath, ResultStatus, SegmentResult
from optimizer.toolpath.program import Program, RapidMove, Segment

__all__ = [
    "CORNER_DEG",
    "JoinedProgram",
    "PathFit",
    "cutting_runs",
    "default_path_tolerance_mm",
    "fit_piece",
    "join_program",
    "plan_joined",
    "planned_path",
    "polyline_sagitta_mm",
    "programmed_distance_mm",
]

logger = logging.getLogger(__name__)

#: A turn sharper than this between two blocks is a corner (a stop), deg.
CORNER_DEG = 30.0
#: Two blocks join when the second starts within this of the first's end, mm.
JOIN_GAP_MM = 1e-6
#: Default path share of the budget: this fraction of ``tolerance - margin`` ...
DELTA_SHARE = 0.1
#: ... or, for chord runs, this multiple of the chords' estimated sagitta (the
#: minimax smooth curve through a chord chain sits at half the sagitta), if larger,
DELTA_SAGITTA = 0.62
#: ... but never more than this fraction of ``tolerance - margin``.
DELTA_MAX_SHARE = 0.5
#: Certificate samples of the program per ``delta`` of arc length (its ``h``).
SAMPLES_PER_DELTA = 20
#: Most certificate samples per run (a coarser ``h`` beyond; the certificate accounts
#: for it).
MAX_SAMPLES = 2_000_000
#: Fit samples per programmed block, at least one per ``delta``, at most this many:
FIT_SAMPLES_PER_BLOCK = 8
MAX_FIT_SAMPLES = 200_000
#: Least-squares weight of chord samples other than vertices and midpoints.
OFF_NODE_WEIGHT = 0.05
#: The fit aims at this fraction of ``delta`` at the samples, less the certificate's ``h``.
FIT_AIM = 0.97
#: Knots are inserted until the least-squares fit is within this fraction of the aim,
#: then the P-spline penalty takes what is left. Below 1 the fit gets more knots and,
#: on the benchmark chains, more curvature ripple than the penalty takes back (slower).
REFINE_AIM = 1.0
#: Rounds of knot insertion, and Lawson reweightings per knot vector.
MAX_ROUNDS = 14
LAWSON_STEPS = 6
#: The local P-spline penalties (relative to the data weight per control point): from
#: ``LAM_MAX`` down by ``LAM_STEP`` where the fit is over its aim, to ``LAM_MIN``.
LAM_MIN = 1e-9
LAM_MAX = 1e3
LAM_STEP = 10.0
LAM_ITERATIONS = 16
#: Initial interior knot spacing: this many programmed blocks (chords) per span.
BLOCKS_PER_SPAN = 2.0
#: ... and at least this, mm (knot insertion refines where the fit needs it).
MIN_SPACING_MM = 4.0


@dataclass(frozen=True)
class PathFit:
    """How one planned path relates to the program as written.

    Parameters
    ----------
    first_segment, stop_segment : int
        The run's cutting segments of the source program, ``[first, stop)``.
    deviation_mm : float
        Certified bound on the distance between the planned path and the
        program as written, both ways (0 for a run kept exact), mm.
    delta_mm : float
        The share of the tolerance the fit was allowed, mm.
    corners_mm : tuple of float
        Arc lengths of the corners kept (stops), mm along the planned path.
    n_control_points : int
        Of the planned path.
    exact : bool
        True when the run is one source segment, kept as it is.
    minimax : bool
        The fit weighted towards the minimax deviation (chord vertices and
        midpoints, Lawson's reweighting) rather than plain least squares.
    fit_time_s : float
        Wall-clock time of the fit, s.
    """

    first_segment: int
    stop_segment: int
    deviation_mm: float
    delta_mm: float
    corners_mm: tuple[float, ...] = ()
    n_control_points: int = 0
    exact: bool = False
    minimax: bool = False
    fit_time_s: float = 0.0

    def to_dict(self) -> dict[str, object]:
        return {
            "source_segments": [self.first_segment, self.stop_segment],
            "path_deviation_mm": self.deviation_mm,
            "path_tolerance_mm": self.delta_mm,
            "corners_mm": list(self.corners_mm),
            "n_control_points": self.n_control_points,
            "exact": self.exact,
        }


@dataclass(frozen=True)
class JoinedProgram:
    """The program to plan (one segment per cutting run) and how it was made."""

    program: Program
    fits: tuple[PathFit, ...]
    source: Program
    corner_deg: float = 30.0


def cutting_runs(program: Program) -> list[tuple[int, int]]:
    """``[first, stop)`` of each run of consecutive cutting segments of ``program``.

    Segment ``k`` continues the run of ``k - 1`` when no rapid or plunge lies
    between them and it starts within ``JOIN_GAP_MM`` of where ``k - 1`` ended.
    """
    runs: list[tuple[int, int]] = []
    first = 0
    for k in range(1, program.n_segments + 1):
        if k == program.n_segments or program.rapids_before(k) or math.dist(
                program.segments[k - 1].end_mm[:2], program.segments[k].start_mm[:2]) \
                > JOIN_GAP_MM:
            runs.append((first, k))
            first = k
    return runs


def count_pieces(program: Program, corner_deg: float = CORNER_DEG) -> int:
    """How many rest-to-rest pieces a joined plan of ``program`` has at least: one per
    cutting run, plus one per join between blocks that turns by more than ``corner_deg``
    (corners inside a block are not counted). Cheap: one tangent per block end."""
    n = 0
    for first, stop in cutting_runs(program):
        n += 1 + sum(_turn_deg(program.segments[k - 1].curve, program.segments[k].curve)
                     > corner_deg for k in range(first + 1, stop))
    return n


def _turn_deg(a: Nurbs, b: Nurbs) -> float:
    ta = np.asarray(a.tangent(a.domain[1]), dtype=float)[:2]
    tb = np.asarray(b.tangent(b.domain[0]), dtype=float)[:2]
    return math.degrees(math.acos(max(-1.0, min(1.0, float(ta @ tb)))))


def polyline_sagitta_mm(points: np.ndarray) -> float:
    """Largest sagitta the chords of ``points`` (M, 2) cut off a smooth curve through
    their vertices, estimated from the turn at each vertex, mm.

    A curve of curvature ``kappa`` through two vertices ``l`` apart deviates
    ``kappa l^2 / 8`` from the chord; with ``kappa`` about the turn angle over
    the mean of the two chords at a vertex, that is ``l * turn / 8``. The 95th
    percentile (a few sharp vertices are blended, not averaged).
    """
    d = np.diff(points, axis=0)
    lengths = np.hypot(d[:, 0], d[:, 1])
    if lengths.size < 2:
        return 0.0
    ang = np.arctan2(d[:, 1], d[:, 0])
    turn = np.abs((np.diff(ang) + np.pi) % (2 * np.pi) - np.pi)
    l_mid = 0.5 * (lengths[:-1] + lengths[1:])
    return float(np.percentile(l_mid * turn / 8.0, 95))


def default_path_tolerance_mm(target_mm: float, sagitta_mm: float) -> float:
    """The path share ``delta`` of a run when the user does not set one, mm.

    ``target_mm`` is ``tolerance - margin``. The dynamic error takes most of
    it (the feed a contour error allows is about proportional to it), the path
    the smaller of ``DELTA_MAX_SHARE`` of it and the larger of ``DELTA_SHARE``
    of it and ``DELTA_SAGITTA`` chord sagittas (below about half a sagitta a
    smooth curve cannot follow chords without a kink at every vertex).
    """
    return min(DELTA_MAX_SHARE * target_mm, max(DELTA_SHARE * target_mm,
                                               DELTA_SAGITTA * sagitta_mm))


def _sample_segments(segments: list[Segment], h_mm: float) -> tuple[np.ndarray, np.ndarray,
                                                                     np.ndarray]:
    """Points (N, 2) every at most ``h_mm`` of arc length along ``segments`` (their ends
    included), the arc length of each (N,), and the arc lengths of the segment ends."""
    pts, s_all, ends = [], [], [0.0]
    s0 = 0.0
    for k, seg in enumerate(segments):
        c = seg.curve
        L = float(c.length)
        n = max(2, int(math.ceil(L / h_mm)) + 1)
        s = np.linspace(0.0, L, n)
        if seg.kind == "line":
            p0, p1 = np.asarray(c(c.domain[0]))[:2], np.asarray(c(c.domain[1]))[:2]
            p = p0 + (s / L)[:, None] * (p1 - p0)
        else:
            p = np.asarray(c(c.arc_length.u_of_s(s)), dtype=float)[:, :2]
        if k:
            p, s = p[1:], s[1:]
        pts.append(p)
        s_all.append(s + s0)
        s0 += L
        ends.append(s0)
    return np.vstack(pts), np.concatenate(s_all), np.asarray(ends)


def _initial_knots(s0: float, s1: float, spacing_mm: float) -> np.ndarray:
    n = max(0, int(round((s1 - s0) / spacing_mm)) - 1)
    inner = np.linspace(s0, s1, n + 2)[1:-1]
    return np.concatenate([[s0] * 4, inner, [s1] * 4])


def _lsq(s: np.ndarray, p: np.ndarray, t: np.ndarray, w: np.ndarray,
         lam: np.ndarray | None = None) -> BSpline:
    """Weighted least-squares cubic on knots ``t`` through the end samples; with ``lam``
    (one weight per third difference of the control points, relative to the data's
    weight per control point) a P-spline (Eilers & Marx 1996) whose penalty is the
    squared third differences: what makes curvature ripple, and the feed it costs
    under the jerk limit."""
    if lam is None:
        spl = make_lsq_spline(s, p, t, k=3, w=w)
        c = np.array(spl.c)
    else:
        B = BSpline.design_matrix(s, t, 3)
        n = B.shape[1]
        D = sparse.diags([-1.0, 3.0, -3.0, 1.0], [0, 1, 2, 3], shape=(n - 3, n))
        scale = float(w.sum()) / n
        A = (B.T @ sparse.diags(w) @ B + D.T @ sparse.diags(lam * scale) @ D).tocsc()
        c = spsolve(A, B.T @ (w[:, None] * p))
    c[0], c[-1] = p[0], p[-1]  # clamped: the ends interpolated exactly
    return BSpline(t, c, 3)


def _smoothest(s: np.ndarray, p: np.ndarray, t: np.ndarray, w: np.ndarray, aim: float
               ) -> BSpline | None:
    """The P-spline with the largest local penalties whose residual at the samples stays
    within ``aim``: every penalty starts at ``LAM_MAX`` and is divided by ``LAM_STEP``
    where a sample it acts on is over the aim (and next to it), until none is; None when
    that does not happen within ``LAM_ITERATIONS``."""
    n = len(t) - 4
    lam = np.full(n - 3, LAM_MAX)
    # the control points a sample acts on: i - 3 .. i for the knot span t[i] <= s < t[i+1]
    span = np.clip(np.searchsorted(t, s, side="right") - 1, 3, n - 1)
    for _ in range(LAM_ITERATIONS):
        spl = _lsq(s, p, t, w, lam)
        r = np.hypot(*(spl(s) - p).T)
        over = r > aim
        if not over.any():
            return spl
        rows = np.zeros(n - 3 + 6, dtype=bool)
        for k in range(-6, 4):  # penalty rows touching those control points, and the next
            idx = np.clip(span[over] + k, 0, n - 4)
            rows[idx] = True
        rows = rows[:n - 3]
        lam[rows] = np.maximum(lam[rows] / LAM_STEP, LAM_MIN)
    return None


def _certify(spl: BSpline, s: np.ndarray, p: np.ndarray) -> tuple[float, np.ndarray]:
    """The certified two-way deviation bound of ``spl`` from the curve ``p(s)`` sampled
    every at most ``h`` of its arc length, and the residual at each sample (see the module
    docstring)."""
    r = np.hypot(*(spl(s) - p).T)
    h = float(np.max(np.diff(s)))
    d1 = spl.derivative(1)(s)
    d2 = spl.derivative(2)(s)
    speed = float(np.max(np.hypot(d1[:, 0], d1[:, 1])) + h * np.max(np.hypot(d2[:, 0],
                                                                              d2[:, 1])))
    return float(r.max() + 0.5 * h * (1.0 + speed)), r


def _bad_spans(t: np.ndarray, s: np.ndarray, bad_samples: np.ndarray, min_width: float
               ) -> np.ndarray:
    """Midpoints of the knot spans holding ``bad_samples`` (and their neighbours: a fit's
    error spreads one span either way), wider than ``min_width``."""
    spans = np.unique(t)
    idx = np.clip(np.searchsorted(spans, s[bad_samples], side="right") - 1, 0,
                  spans.size - 2)
    bad = np.zeros(spans.size - 1, dtype=bool)
    bad[idx] = True
    bad = bad | np.r_[bad[1:], False] | np.r_[False, bad[:-1]]
    widths = np.diff(spans)
    bad &= widths > min_width
    return np.asarray(spans[:-1][bad] + 0.5 * widths[bad])


def fit_piece(s_fit: np.ndarray, p_fit: np.ndarray, w_fit: np.ndarray, s_cert: np.ndarray,
              p_cert: np.ndarray, delta_mm: float, *, spacing_mm: float,
              lawson_steps: int = LAWSON_STEPS
              ) -> tuple[BSpline, float]:
    """Cubic C2 B-spline within ``delta_mm`` of a programmed path.

    Parameters
    ----------
    s_fit, p_fit, w_fit : ndarray, shapes (N,), (N, 2), (N,)
        Fit samples: increasing arc lengths along the programmed path (mm), the
        points there (mm) and their least-squares weights.
    s_cert, p_cert : ndarray, shapes (M,), (M, 2)
        Certificate samples: the programmed path every at most ``h`` of arc length,
        ends included (``s_cert[0] == s_fit[0]``, ``s_cert[-1] == s_fit[-1]``).
    delta_mm : float
        Allowed deviation, mm.
    spacing_mm : float
        Initial interior knot spacing, mm.

    Returns
    -------
    spline, deviation_mm
        A clamped cubic :class:`scipy.interpolate.BSpline` on ``[s[0], s[-1]]``
        through the end points, and its certified deviation bound (at most
        ``delta_mm``, or the best reached when the knot spans reach the fit
        samples' spacing: the caller checks).
    """
    h_fit = float(np.max(np.diff(s_fit)))
    h_cert = float(np.max(np.diff(s_cert)))
    aim = FIT_AIM * delta_mm - h_cert
    refine_aim = REFINE_AIM * aim  # knots until here, then the smoothest fit within ``aim``
    t = _initial_knots(float(s_fit[0]), float(s_fit[-1]), max(spacing_mm, 6 * h_fit))
    best: tuple[BSpline, float] | None = None
    for _ in range(MAX_ROUNDS):
        w = w_fit.copy()
        for _step in range(max(1, lawson_steps)):
            spl = _lsq(s_fit, p_fit, t, w)
            r = np.hypot(*(spl(s_fit) - p_fit).T)
            rmax = float(r.max())
            if rmax <= refine_aim:
                break
            # Lawson's step, damped (square root): weight where the residual is large
            w = w * np.sqrt(np.maximum(r / rmax, 1e-4))
            w *= w_fit.sum() / w.sum()
        if rmax <= refine_aim:
            smooth = _smoothest(s_fit, p_fit, t, w, aim)
            if smooth is not None:
                spl = smooth
            dev, rc = _certify(spl, s_cert, p_cert)
            if best is None or dev < best[1]:
                best = (spl, dev)
            if dev <= delta_mm:
                return spl, dev
            new = _bad_spans(t, s_cert, rc > aim, 6 * h_fit)
        else:
            new = _bad_spans(t, s_fit, r > refine_aim, 6 * h_fit)
        if new.size == 0:
            break
        t = np.sort(np.concatenate([t, new]))
    if best is None:
        best = (spl, _certify(spl, s_cert, p_cert)[0])
    return best


def _as_nurbs(pieces: list[BSpline]) -> Nurbs:
    """One cubic NURBS from clamped cubic pieces meeting end to start (C0 knots, multiplicity
    3, at the joins: the planner's corners)."""
    knots = [np.asarray(pieces[0].t[:-1])]
    cps = [np.asarray(pieces[0].c)]
    for spl in pieces[1:]:
        knots.append(np.asarray(spl.t[4:-1]))
        cps.append(np.asarray(spl.c)[1:])
    t = np.concatenate(knots + [np.asarray(pieces[-1].t[-1:])])
    cp = np.vstack(cps)
    return Nurbs(cp, 3, np.ones(len(cp)), t)


def _corners_within(seg: Segment) -> np.ndarray:
    from optimizer.geometry.corners import corner_arc_lengths

    if seg.kind != "nurbs":
        return np.zeros(0)
    return corner_arc_lengths(seg.curve)


def _chord_weights(s: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """Fit weights along a chord chain: 1 at the samples nearest each vertex and each chord
    midpoint, ``OFF_NODE_WEIGHT`` elsewhere. Least squares on vertices and midpoints alike
    puts a smooth curve half way between them: near half the sagitta both ways, the
    minimax deviation, where uniform weights give two thirds of it at the vertices."""
    w = np.full(s.size, OFF_NODE_WEIGHT)
    nodes = np.concatenate([ends, 0.5 * (ends[:-1] + ends[1:])])
    idx = np.clip(np.searchsorted(s, nodes), 0, s.size - 1)
    left = np.clip(idx - 1, 0, s.size - 1)
    idx = np.where(np.abs(s[left] - nodes) < np.abs(s[idx] - nodes), left, idx)
    w[idx] = 1.0
    return w


def join_run(segments: list[Segment], delta_mm: float, *, corner_deg: float = CORNER_DEG,
             minimax: bool = True
             ) -> tuple[Nurbs, float, tuple[float, ...]]:
    """The planned path of one cutting run: one C2 cubic between corners, C0 at corners.

    Returns the curve, its certified deviation from ``segments`` (mm) and the arc
    lengths of the corners along the programmed run (mm).
    """
    lengths = np.array([float(seg.curve.length) for seg in segments])
    ends = np.concatenate([[0.0], np.cumsum(lengths)])
    L = float(ends[-1])
    chords = all(seg.kind == "line" for seg in segments)
    block = float(np.median(lengths))
    h_cert = max(delta_mm / SAMPLES_PER_DELTA, L / MAX_SAMPLES)
    h_fit = max(min(block / FIT_SAMPLES_PER_BLOCK, delta_mm), L / MAX_FIT_SAMPLES)
    p_cert, s_cert, _ = _sample_segments(segments, h_cert)
    p_fit, s_fit, _ = _sample_segments(segments, h_fit)
    minimax = minimax and chords
    w_fit = _chord_weights(s_fit, ends) if minimax else np.ones(s_fit.size)
    corners = []
    for k in range(1, len(segments)):
        if _turn_deg(segments[k - 1].curve, segments[k].curve) > corner_deg:
            corners.append(float(ends[k]))
    for k, seg in enumerate(segments):
        corners.extend(float(ends[k] + c) for c in _corners_within(seg))
    corners = sorted(corners)
    spacing = max(BLOCKS_PER_SPAN * block if chords else min(block, L / 4), MIN_SPACING_MM,
                  8 * h_fit)
    bounds = [0.0, *corners, L]
    pieces = []
    worst = 0.0
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        i0, i1 = int(np.argmin(np.abs(s_fit - a))), int(np.argmin(np.abs(s_fit - b)))
        j0, j1 = int(np.argmin(np.abs(s_cert - a))), int(np.argmin(np.abs(s_cert - b)))
        # both sample sets share the piece's end points (the corners)
        sf, pf = s_fit[i0:i1 + 1].copy(), p_fit[i0:i1 + 1].copy()
        sc, pc = s_cert[j0:j1 + 1], p_cert[j0:j1 + 1]
        sf[0], sf[-1], pf[0], pf[-1] = sc[0], sc[-1], pc[0], pc[-1]
        wf = w_fit[i0:i1 + 1]
        if sf.size < 12:  # a short piece between corners: fit the certificate's samples
            sf, pf, wf = sc, pc, np.ones(sc.size)
        if sf.size < 12:  # shorter still: the straight cubic between its ends
            c = pc[0] + np.linspace(0.0, 1.0, 4)[:, None] * (pc[-1] - pc[0])
            spl = BSpline(np.r_[[sc[0]] * 4, [sc[-1]] * 4], c, 3)
            dev = _certify(spl, sc, pc)[0]
        else:
            spl, dev = fit_piece(sf, pf, wf, sc, pc, delta_mm, spacing_mm=spacing,
                                 lawson_steps=LAWSON_STEPS if minimax else 1)
        pieces.append(spl)
        worst = max(worst, dev)
    return _as_nurbs(pieces), worst, tuple(corners)


def join_program(program: Program, target_mm: float, *, path_tolerance_mm: float | None = None,
                 corner_deg: float = CORNER_DEG,
                 progress: Callable[[float], None] | None = None) -> JoinedProgram:
    """Every cutting run of ``program`` as one planned segment (see the module docstring).

    Parameters
    ----------
    program : Program
    target_mm : float
        ``tolerance - margin``: what the path deviation and the dynamic error share, mm.
    path_tolerance_mm : float, optional
        The path share ``delta`` of every run, mm; default
        :func:`default_path_tolerance_mm` per run.
    corner_deg : float
        Turns sharper than this between blocks are corners (stops), deg.
    progress : callable, optional
        Called with the fraction of runs done (0..1).

    Raises
    ------
    ToolpathError
        ``path_tolerance_mm`` is not below ``target_mm``, or a run cannot be fitted
        within its share (a feature finer than the share allows).
    """
    if not (math.isfinite(corner_deg) and 0 < corner_deg <= 180):
        raise ToolpathError(f"corner angle must be in (0, 180] deg, got {corner_deg!r}",
                            field="corner_deg")
    if path_tolerance_mm is not None and not (
            math.isfinite(path_tolerance_mm) and 0 < path_tolerance_mm < target_mm):
        raise ToolpathError(
            f"path tolerance must be > 0 and below the tolerance minus the model margin "
            f"({target_mm:.4g} mm), got {path_tolerance_mm!r}", field="path_tolerance_mm")
    runs = cutting_runs(program)
    segments: list[Segment] = []
    fits: list[PathFit] = []
    new_index: dict[int, int] = {}
    for j, (first, stop) in enumerate(runs):
        for k in range(first, stop):
            new_index[k] = j
        run = list(program.segments[first:stop])
        if stop - first == 1:
            segments.append(run[0])
            fits.append(PathFit(first, stop, 0.0, 0.0, (), run[0].curve.n_control_points,
                                exact=True))
        else:
            if path_tolerance_mm is None:
                sag = polyline_sagitta_mm(np.array(
                    [run[0].start_mm[:2]] + [seg.end_mm[:2] for seg in run])) if all(
                    seg.kind == "line" for seg in run) else 0.0
                delta = default_path_tolerance_mm(target_mm, sag)
            else:
                delta = float(path_tolerance_mm)
            t_fit = time.perf_counter()
            # plain least squares first (the smoother fit), the minimax fit where it cannot
            # reach the share (a share near half the chords' sagitta)
            curve, dev, corners = join_run(run, delta, corner_deg=corner_deg, minimax=False)
            minimax = False
            if dev > delta * (1 + 1e-9) and all(seg.kind == "line" for seg in run):
                curve, dev, corners = join_run(run, delta, corner_deg=corner_deg)
                minimax = True
            if dev > delta * (1 + 1e-9):
                raise ToolpathError(
                    f"cutting run of segments {first}..{stop - 1} cannot be fitted within the "
                    f"path tolerance {delta:.4g} mm (best {dev:.4g} mm): set a larger "
                    "--path-tolerance or a smaller corner angle", file=program.source,
                    line=run[0].source_line, field="path_tolerance_mm")
            feeds = [seg.feed_mm_min for seg in run if seg.feed_mm_min is not None]
            segments.append(Segment(curve, kind="nurbs",
                                    feed_mm_min=min(feeds) if feeds else None,
                                    source_line=run[0].source_line))
            fits.append(PathFit(first, stop, dev, delta, corners, curve.n_control_points,
                                minimax=minimax, fit_time_s=time.perf_counter() - t_fit))
            logger.info("run %d..%d: %d blocks -> %d control points, deviation %.4g mm "
                        "(share %.4g), %d corners", first, stop - 1, stop - first,
                        curve.n_control_points, dev, delta, len(corners))
        if progress is not None:
            progress((j + 1) / len(runs))
    rapids: list[RapidMove] = []
    n_runs = len(runs)
    for r in program.rapids:
        before = new_index.get(r.before_segment, n_runs)
        rapids.append(dataclasses.replace(r, before_segment=before))
    starts = {first for first, _ in runs}
    words = []
    for w in program.words:
        if w.before_segment < program.n_segments and w.before_segment not in starts:
            raise ToolpathError(
                f"{w.text} between two blocks of a cutting run cannot be kept in place "
                "when the run is planned as one path: plan it block by block (--no-join) or "
                "move the words to before the run", file=program.source, line=w.source_line)
        words.append(dataclasses.replace(w, before_segment=new_index.get(w.before_segment,
                                                                        n_runs)))
    joined = dataclasses.replace(program, segments=tuple(segments), rapids=tuple(rapids),
                                 words=tuple(words))
    return JoinedProgram(joined, tuple(fits), program, corner_deg)


def planned_path(curve: Nurbs, fit: PathFit) -> PlannedPath:
    """The result's record of a joined run (:class:`optimizer.planning.result.PlannedPath`)."""
    return PlannedPath(curve, (fit.first_segment, fit.stop_segment), fit.deviation_mm,
                       fit.delta_mm, fit.corners_mm)


def programmed_distance_mm(points: np.ndarray, u_ref: np.ndarray, segments: list[Segment],
                           reach_mm: np.ndarray) -> np.ndarray:
    """Distance of each point to the program as written, near its reference, mm.

    Parameters
    ----------
    points : ndarray, shape (N, 2)
        Where the machine is (the twin's measured positions), mm.
    u_ref : ndarray, shape (N,)
        Parameter of each sample's reference point on the planned path: the
        programmed arc length (the planned path of a joined run is parametrized by it).
    segments : list of Segment
        The run's segments as written.
    reach_mm : ndarray, shape (N,)
        Only the programmed path within this much arc length of ``u_ref`` counts
        (the reference point's branch: a self-crossing path's other branch does not
        hide an error).

    Lines are measured exactly (point to segment), arcs and NURBS by the curve's
    certified projection (:meth:`optimizer.geometry.nurbs.Nurbs.project`).
    """
    pts = np.asarray(points, dtype=float)
    lengths = np.array([float(seg.curve.length) for seg in segments])
    ends = np.concatenate([[0.0], np.cumsum(lengths)])
    best = np.full(len(pts), np.inf)
    lo, hi = u_ref - reach_mm, u_ref + reach_mm
    for k, seg in enumerate(segments):
        near = np.flatnonzero((hi >= ends[k]) & (lo <= ends[k + 1]))
        if near.size == 0:
            continue
        q = pts[near]
        c = seg.curve
        if seg.kind == "line":
            a = np.asarray(c(c.domain[0]), dtype=float)[:2]
            b = np.asarray(c(c.domain[1]), dtype=float)[:2]
            ab = b - a
            t = np.clip(((q - a) @ ab) / float(ab @ ab), 0.0, 1.0)
            d = np.hypot(*(q - (a + t[:, None] * ab)).T)
        else:
            d = np.abs(np.asarray(c.project(q).distance, dtype=float))
        best[near] = np.minimum(best[near], d)
    return best


def source_segments_of(result: object, program: Program) -> list[tuple[int, int]]:
    """``[first, stop)`` of the program's segments behind each result segment (a result
    without planned paths: one each)."""
    segs = result.segments  # type: ignore[attr-defined]
    if all(getattr(s, "path", None) is None for s in segs):
        if len(segs) != program.n_segments:
            raise ToolpathError(f"the result has {len(segs)} segments, the toolpath "
                                f"{program.n_segments}: is it the result of this toolpath?",
                                file=program.source)
        return [(k, k + 1) for k in range(len(segs))]
    out = []
    for s in segs:
        if s.path is None:
            raise ToolpathError("the result mixes planned paths and plain segments",
                                file=program.source)
        first, stop = s.path.source_segments
        if not 0 <= first < stop <= program.n_segments:
            raise ToolpathError(f"the result's segment {s.index} replaces segments "
                                f"{first}..{stop - 1}, the toolpath has {program.n_segments}:"
                                " is it the result of this toolpath?", file=program.source)
        out.append((first, stop))
    return out


def twin_error_to_program(curve: Nurbs, profile: TimedProfile, segments: list[Segment],
                          machine: object = None, *, seed: int = 0) -> np.ndarray:
    """Run ``profile`` along ``curve`` on the twin; |distance| of every measured position
    to the program ``segments`` as written (near its reference), mm, shape (N,).

    What every benchmark of a joined run reports: not the distance to the smoothed
    path, the distance to the chords, arcs and blocks the program has.
    """
    from optimizer.planning.contour import BRANCH_REACH, BRANCH_REACH_MM
    from optimizer.verify import verify_on_twin

    check = verify_on_twin(curve, profile, machine, seed=seed)
    sp = check.setpoints
    actual = np.column_stack([check.trace.x_mm, check.trace.y_mm])
    e = check.following_error_mm
    reach = BRANCH_REACH * np.hypot(e[:, 0], e[:, 1]) + BRANCH_REACH_MM
    if len(segments) == 1:  # a run of one block is planned on the block itself
        return np.asarray(np.abs(check.contour_error_mm), dtype=float)
    return programmed_distance_mm(actual, np.asarray(sp.u, dtype=float), segments, reach)


#: When the user sets no path tolerance, a fitted run is also planned with these shares
#: of ``tolerance - margin`` (smoother paths where the jerk limit, not the contour
#: error, binds: at a line-to-arc join the feed the jerk limit allows grows with the
#: transition's length, about the sixth root of its deviation), a chord chain with the
#: first of them only, and the fastest ``ok`` plan is kept.
ALTERNATIVE_SHARES = (0.3, 0.45)
#: ... and a chord chain also with the minimax fit at this multiple of its default share
#: (a little further from the chords than the default, with less curvature ripple).
MINIMAX_WIDER = 1.25


def plan_joined(joined: JoinedProgram, index: int, tolerance_mm: float,
                plan: Callable[..., SegmentResult], *, chosen: bool = False,
                time_limit_s: float | None = None,
                final: Callable[..., SegmentResult] | None = None) -> SegmentResult:
    """Plan run ``index`` of ``joined`` within ``tolerance_mm`` minus its path deviation.

    ``plan(curve, tolerance, time_limit_s)`` is the planner of one segment
    (:func:`optimizer.planning.pipeline.optimize_segment` with the program's settings). Unless
    the path share was ``chosen`` by the user, a fitted run is planned again on other
    fits, and the fastest of the plans that are ``ok`` is kept, so that the share goes
    where it buys the most feed: a chord chain fitted by plain least squares is also
    tried with the minimax fit at the same share (closer to the chords: more room for
    the dynamic error) and at ``MINIMAX_WIDER`` times it, and every run with plain fits
    at ``ALTERNATIVE_SHARES`` of the budget (smoother: more feed where the jerk limit
    binds; a chord chain at the first of them). ``stages`` records the shares and cycle
    times tried.

    ``time_limit_s`` is the run's wall-clock budget, s: every plan gets what is left of
    it, and another fit is tried only while what is left is at least what the first
    fit and plan took (an alternative is about as costly); one that is not is recorded
    in ``stages`` as skipped. A first plan stopped by the limit is not planned again.

    ``final(curve, tolerance, time_limit_s, compared)``, when given, plans the fits once
    more: they are compared by ``plan`` (the heuristic, seconds each), and ``final`` (the
    NLP, minutes) plans them in the order of those cycle times until its answer on one
    is shorter than ``plan``'s there (the NLP planned it; where it fails, the heuristic's
    profile stands and the next fit is tried while time is left); the shortest answer is
    the run's (``compared``: ``plan``'s result on that fit, what ``final`` answers with
    when no time is left). With a single fit (``chosen``, or a run of one block)
    ``final`` plans it directly (``compared`` None).
    """
    t0 = time.perf_counter()
    deadline = None if time_limit_s is None else t0 + max(0.0, float(time_limit_s))

    def left() -> float | None:
        return None if deadline is None else max(0.0, deadline - time.perf_counter())

    fit = joined.fits[index]
    curve = joined.program.segments[index].curve
    single = chosen or fit.exact
    if single and final is not None:
        best = final(curve, tolerance_mm - fit.deviation_mm, left(), None)
    else:
        best = plan(curve, tolerance_mm - fit.deviation_mm, left())
    best = dataclasses.replace(best, tolerance_mm=float(tolerance_mm),
                               path=planned_path(curve, fit))
    if single:
        return dataclasses.replace(best, solve_time_s=fit.fit_time_s + time.perf_counter() - t0)
    first_cost = fit.fit_time_s + time.perf_counter() - t0
    run = list(joined.source.segments[fit.first_segment:fit.stop_segment])
    target = tolerance_mm - best.margin_mm
    chords = all(seg.kind == "line" for seg in run)
    others = []
    if chords:
        if not fit.minimax:
            others.append((fit.delta_mm, True))
        if MINIMAX_WIDER * fit.delta_mm < target:
            others.append((MINIMAX_WIDER * fit.delta_mm, True))
    for share in ALTERNATIVE_SHARES[:1] if chords else ALTERNATIVE_SHARES:
        if share * target > max([fit.delta_mm] + [d for d, _ in others]) * 1.2:
            others.append((share * target, False))
    tried: list[dict[str, object]] = [
        {"path_tolerance_mm": fit.delta_mm, "minimax": fit.minimax,
         "cycle_time_s": best.cycle_time_s, "status": best.status.value}]
    compared = [(best, curve, fit.deviation_mm, 0)]  # (plan's result, curve, deviation, row)
    for delta, minimax in others:
        remaining = left()
        if best.status is ResultStatus.TIME_LIMIT or (remaining is not None
                                                      and remaining < first_cost):
            tried.append({"path_tolerance_mm": delta, "minimax": minimax,
                          "cycle_time_s": None, "status": "skipped: time limit"})
            continue
        curve2, dev2, corners2 = join_run(run, delta, corner_deg=joined.corner_deg,
                                          minimax=minimax)
        if dev2 > delta * (1 + 1e-9):
            continue
        other = plan(curve2, tolerance_mm - dev2, left())
        tried.append({"path_tolerance_mm": delta, "minimax": minimax,
                      "cycle_time_s": other.cycle_time_s, "status": other.status.value})
        fit2 = dataclasses.replace(fit, deviation_mm=dev2, delta_mm=delta,
                                   corners_mm=corners2, minimax=minimax,
                                   n_control_points=curve2.n_control_points)
        compared.append((dataclasses.replace(other, tolerance_mm=float(tolerance_mm),
                                             path=planned_path(curve2, fit2)),
                         curve2, dev2, len(tried) - 1))
        if other.status is ResultStatus.OK and (best.status is not ResultStatus.OK
                                                or other.cycle_time_s < best.cycle_time_s):
            best = compared[-1][0]
    if final is not None:
        ok = sorted((c for c in compared if c[0].status is ResultStatus.OK),
                    key=lambda c: c[0].cycle_time_s)
        answer = None
        for res, crv, dev, row in ok or [next(c for c in compared if c[0] is best)]:
            if answer is not None and deadline is not None and left() == 0.0:
                break
            out = dataclasses.replace(final(crv, tolerance_mm - dev, left(), res),
                                      tolerance_mm=float(tolerance_mm), path=res.path)
            tried[row]["nlp_cycle_time_s"] = out.cycle_time_s
            if answer is None or (out.status is ResultStatus.OK
                                  and out.cycle_time_s < answer.cycle_time_s):
                answer = out
            if out.cycle_time_s < res.cycle_time_s:
                break  # the NLP planned this fit
        assert answer is not None
        best = answer
    stages = dataclasses.replace(best.stages, paths_tried=tuple(
        PathTried(**t) for t in tried))  # type: ignore[arg-type]
    # the run's whole work: its fits and every plan tried
    return dataclasses.replace(best, stages=stages,
                               solve_time_s=fit.fit_time_s + time.perf_counter() - t0)
