"""Exports a CNC can run: setpoints CSV, feed table CSV and G-code.

- **Setpoints CSV** (:func:`write_setpoints_csv`): ``t_s, x_mm, y_mm`` at every
  command sample (250 us), what the paper's TwinCAT interpolator sends to
  the drives. This is the profile exactly; nothing is re-planned.
- **Feed table CSV** (:func:`write_feed_table_csv`): ``s_mm, feed_mm_s`` per
  sample; :func:`optimizer.planning.profile.profile_from_feed_table` times it back
  (constant tangential acceleration between rows).
- **G-code** (:func:`gcode_lines`, :func:`write_gcode`): the path split into
  short ``G1`` pieces, each with an ``F`` word (mm/min, ``G94``) equal to the
  mean feed of the profile over that piece (piece length over the time the
  profile takes for it). Pieces are chosen so that the chord deviates at most
  ``chord_tolerance_mm`` from the curve (sagitta ``kappa l^2 / 8``) and are at
  most ``max_piece_mm`` long. ``G93`` inverse time would fix the timing of
  each piece more tightly, but LinuxCNC-style planners blend and
  re-accelerate either way, and ``G94`` F words are what every control and
  :mod:`optimizer.toolpath.formats` reads. The G-code is therefore an approximation of
  the profile: the path within ``chord_tolerance_mm`` plus the coordinate
  rounding (``decimals``), the feed per piece, the accelerations up to the
  CNC's own planner. Use the setpoints CSV for the exact profile.
- **G-code as NURBS blocks** (:func:`nurbs_blocks`, ``export_gcode(...,
  motion_mode="g5.2")``): the planned path itself, one LinuxCNC ``G5.2``/``G5.3``
  block per rational Bézier piece (the curve cut at its knots, and where the
  plan's feed changes by more than ``FEED_STEP``; :func:`bezier_pieces` by
  Boehm's knot insertion, exact), each with the plan's mean feed over it as its
  ``F``. The path is then exact up to the coordinate rounding, the feed per block.
- **Whole results** (:func:`export_csv`, :func:`export_gcode`): what the
  command line (``contourfeed optimize --format csv|gcode``) and the service
  (``GET /v1/jobs/{id}/result?format=csv|gcode``) write. Given the program,
  the G-code reproduces its non-cutting moves (:attr:`Program.rapids`: ``G0``
  rapids and ``G1`` Z moves with their own ``F``) and its M, S and T words
  (spindle, coolant, tool changes: :attr:`Program.words`) in order between the
  optimized cutting segments; what the readers do not keep (dwells, work and
  tool offsets) is named in the header. A result whose status is not ``ok`` gets a warning header in
  both exports (:func:`not_ok_reason`).
"""

from __future__ import annotations

import io
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from optimizer.planning.profile import TimedProfile, axis_setpoints
from optimizer.planning.result import check_full_profile

if TYPE_CHECKING:
    from optimizer.toolpath.program import MachineWord, Program, RapidMove

__all__ = [
    "export_csv",
    "export_gcode",
    "gcode_lines",
    "bezier_pieces",
    "gcode_piece_breaks",
    "not_ok_reason",
    "nurbs_blocks",
    "write_feed_table_csv",
    "write_gcode",
    "write_setpoints_csv",
]

#: Default chord deviation of the G1 pieces from the curve, mm.
CHORD_TOLERANCE_MM = 0.001
#: Default longest G1 piece, mm.
MAX_PIECE_MM = 5.0
#: ``G5.2`` export: a polynomial piece of the path is split into blocks of equal length
#: where the plan's feed over it varies by more than this fraction of its mean ...
FEED_STEP = 0.1
#: ... into blocks no shorter than this, mm.
MIN_BLOCK_MM = 0.25
#: The motion modes of the G-code export: ``G1`` pieces or ``G5.2`` NURBS blocks.
MOTION_MODES = ("g1", "g5.2")


def _write_csv(path: str | Path, header: str, columns: list[np.ndarray], fmt: str) -> None:
    data = np.column_stack(columns)
    buf = io.StringIO()
    np.savetxt(buf, data, delimiter=",", header=header, comments="", fmt=fmt)
    Path(path).write_text(buf.getvalue())


def write_setpoints_csv(path: str | Path, curve: Any, profile: TimedProfile) -> None:
    """Write ``t_s,x_mm,y_mm`` at every command sample of ``profile`` (positions to 1e-9 mm)."""
    sp = axis_setpoints(curve, profile)
    _write_csv(path, "t_s,x_mm,y_mm", [sp.t_s, sp.x_mm, sp.y_mm], "%.9f")


def write_feed_table_csv(path: str | Path, profile: TimedProfile) -> None:
    """Write ``s_mm,feed_mm_s`` per sample (rows with no progress are dropped).

    Read back with :func:`optimizer.planning.profile.profile_from_feed_table`; the
    timing agrees with ``profile`` to within a sample period per stop.
    """
    s = profile.s_mm
    v = profile.feed_mm_s
    keep = np.concatenate([[True], np.diff(s) > 1e-12])
    s_k, v_k = s[keep], v[keep]
    v_k[0] = 0.0
    v_k[-1] = 0.0
    _write_csv(path, "s_mm,feed_mm_s", [s_k, v_k], "%.9f")


def gcode_piece_breaks(
    curve: Any,
    *,
    chord_tolerance_mm: float = CHORD_TOLERANCE_MM,
    max_piece_mm: float = MAX_PIECE_MM,
) -> np.ndarray:
    """Arc lengths of the G1 piece ends, shape (M,), from 0 to ``curve.length``, mm.

    A piece of length ``l`` where the largest |curvature| is ``kappa`` deviates
    by about ``kappa l**2 / 8`` from its chord; pieces are made short enough
    for ``chord_tolerance_mm`` using the curvature sampled every 0.05 mm
    (and checked at the chord midpoints by :func:`gcode_lines`' tests).
    """
    L = float(curve.length)
    n = max(2, int(math.ceil(L / 0.05)) + 1)
    s_fine = np.linspace(0.0, L, n)
    kappa = np.abs(np.asarray(curve.curvature(curve.arc_length.u_of_s(s_fine)), dtype=float))
    kappa = np.nan_to_num(kappa, nan=0.0, posinf=1e6)
    # Running max over a neighbourhood so a piece never straddles a sharper spot.
    k_loc = np.maximum(kappa, np.maximum(np.roll(kappa, 1), np.roll(kappa, -1)))
    l_allowed = np.minimum(max_piece_mm, np.sqrt(8.0 * chord_tolerance_mm / np.maximum(k_loc,
                                                                                      1e-12)))
    breaks = [0.0]
    i = 0
    while breaks[-1] < L - 1e-9:
        s0 = breaks[-1]
        # largest s1 such that the allowed length over [s0, s1] stays >= s1 - s0
        j = i
        run_min = l_allowed[i]
        while j + 1 < n:
            run_min = min(run_min, l_allowed[j + 1])
            if s_fine[j + 1] - s0 > run_min:
                break
            j += 1
        s1 = s_fine[j] if j > i else min(L, s0 + float(l_allowed[i]))
        if s1 <= s0 + 1e-12:
            s1 = min(L, s0 + 0.05)
        breaks.append(float(s1))
        i = int(np.searchsorted(s_fine, s1 - 1e-12))
    breaks[-1] = L
    return np.asarray(breaks)


def _cut_pieces(
    curve: Any, profile: TimedProfile, chord_tolerance_mm: float, max_piece_mm: float
) -> tuple[np.ndarray, np.ndarray]:
    """Piece ends (M, 2) along ``curve`` (the first is the start) and the F word of
    each piece (M - 1,), mm/min: piece length over the time the profile takes for it."""
    breaks = gcode_piece_breaks(curve, chord_tolerance_mm=chord_tolerance_mm,
                                max_piece_mm=max_piece_mm)
    pts = np.asarray(curve(curve.arc_length.u_of_s(breaks)), dtype=float)
    # time at each break from the profile (s(t) is monotone; interpolate t(s))
    s = profile.s_mm
    t = profile.t_s
    keep = np.concatenate([[True], np.diff(s) > 0])
    t_b = np.interp(breaks, s[keep], t[keep])
    t_b[-1] = max(t_b[-1], profile.duration_s)
    dt = np.maximum(np.diff(t_b), 1e-9)
    return pts, np.maximum(np.diff(breaks) / dt * 60.0, 1e-3)


def _piece_minutes(curve: Any, profile: TimedProfile, chord_tolerance_mm: float,
                   max_piece_mm: float) -> np.ndarray:
    """Minutes the profile takes for each piece of :func:`_cut_pieces` (its ``G93`` 1 / F)."""
    breaks = gcode_piece_breaks(curve, chord_tolerance_mm=chord_tolerance_mm,
                                max_piece_mm=max_piece_mm)
    s = profile.s_mm
    keep = np.concatenate([[True], np.diff(s) > 0])
    t_b = np.interp(breaks, s[keep], profile.t_s[keep])
    t_b[-1] = max(t_b[-1], profile.duration_s)
    minutes: np.ndarray = np.maximum(np.diff(t_b), 1e-9) / 60.0
    return minutes


def _insert_knot(t: np.ndarray, pw: np.ndarray, p: int, u: float
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Boehm's knot insertion, once: knots ``t`` and homogeneous control points ``pw``
    (n, d + 1) of a degree ``p`` curve with ``u`` inserted, the curve unchanged
    (Piegl & Tiller, *The NURBS Book*, algorithm A5.1, with ``r = 1``)."""
    k = int(np.searchsorted(t, u, side="right")) - 1  # t[k] <= u < t[k + 1]
    out = np.empty((pw.shape[0] + 1, pw.shape[1]))
    out[:k - p + 1] = pw[:k - p + 1]
    out[k + 1:] = pw[k:]
    for i in range(k - p + 1, k + 1):
        a = (u - t[i]) / (t[i + p] - t[i])
        out[i] = a * pw[i] + (1.0 - a) * pw[i - 1]
    return np.insert(t, k + 1, u), out


def bezier_pieces(curve: Any, u_breaks: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """The rational Bézier pieces of ``curve`` between consecutive ``u_breaks``.

    Every interior break (the curve's own interior knots must be among them) is
    inserted to multiplicity ``p`` (:func:`_insert_knot`); the curve on
    ``[u_j, u_{j+1}]`` is then the Bézier curve of ``p + 1`` consecutive
    homogeneous control points, exactly. Degree-1 pieces are raised to degree 2
    (the middle point half way, also exact): ``G5.2`` has no order below 3.

    Parameters
    ----------
    curve : optimizer.geometry.nurbs.Nurbs
        Clamped (its ends are its first and last control points).
    u_breaks : ndarray, shape (M,)
        Increasing parameters from ``curve.domain[0]`` to ``curve.domain[1]``.

    Returns
    -------
    list of (control_points (p + 1, 2), weights (p + 1,))
        One per interval, the weights scaled so that the first is 1 (a rational
        Bézier curve is unchanged when all its weights are scaled alike).

    Raises
    ------
    ValueError
        The curve is not clamped.
    """
    p = int(curve.degree)
    t = np.asarray(curve.knots, dtype=float)
    w = np.asarray(curve.weights, dtype=float)
    cp = np.asarray(curve.control_points, dtype=float)[:, :2]
    if np.any(t[:p + 1] != t[0]) or np.any(t[-p - 1:] != t[-1]):
        raise ValueError("only clamped curves (ends on their first and last control "
                         "points) can be written as G5.2 blocks")
    pw = np.column_stack([cp * w[:, None], w])
    for u in np.asarray(u_breaks, dtype=float)[1:-1]:
        mult = int(np.count_nonzero(t == u))
        for _ in range(p - mult):
            t, pw = _insert_knot(t, pw, p, float(u))
    pieces = []
    for u0 in np.asarray(u_breaks, dtype=float)[:-1]:
        i = int(np.searchsorted(t, u0, side="right")) - 1  # the span [u0, next break)
        hom = pw[i - p:i + 1]
        if p == 1:
            hom = np.vstack([hom[0], 0.5 * (hom[0] + hom[1]), hom[1]])
        hom = hom / hom[0, 2]
        pieces.append((hom[:, :2] / hom[:, 2:3], hom[:, 2].copy()))
    return pieces


def nurbs_blocks(curve: Any, profile: TimedProfile, *, feed_step: float = FEED_STEP,
                 min_block_mm: float = MIN_BLOCK_MM
                 ) -> tuple[list[tuple[np.ndarray, np.ndarray]], np.ndarray, np.ndarray]:
    """The ``G5.2`` blocks of ``profile`` along ``curve``: Bézier pieces and their feeds.

    The curve is cut at its knots (the pieces of :func:`bezier_pieces`), and a
    piece over which the plan's feed varies by more than ``feed_step`` of its
    mean is cut further into ``ceil(variation / feed_step)`` blocks of equal
    arc length (none shorter than ``min_block_mm``). The F word of a block is
    the plan's mean feed over it: its arc length over the time the profile takes
    for it, mm/min.

    Returns
    -------
    pieces : list of (control_points, weights)
        See :func:`bezier_pieces`.
    s_breaks : ndarray, shape (M + 1,)
        Arc length at the block ends, mm.
    feed_mm_min : ndarray, shape (M,)
    """
    a, b = curve.domain
    t = np.asarray(curve.knots, dtype=float)
    u_knots = np.unique(np.concatenate([[a, b], t[(t > a) & (t < b)]]))
    s_knots = np.asarray(curve.arc_length.s_of_u(u_knots), dtype=float)
    s_knots[0], s_knots[-1] = 0.0, float(curve.length)
    s = profile.s_mm
    keep = np.concatenate([[True], np.diff(s) > 0])
    s_k, t_k = s[keep], profile.t_s[keep]
    v = np.concatenate([[0.0], np.diff(s)]) / profile.sample_period_s
    u_all, s_all = [float(a)], [0.0]
    for j in range(len(u_knots) - 1):
        s0, s1 = float(s_knots[j]), float(s_knots[j + 1])
        inside = (s >= s0) & (s <= s1)
        n = 1
        if np.any(inside) and s1 - s0 > 2 * min_block_mm:
            vj = v[inside]
            mean = (s1 - s0) / max(float(np.interp(s1, s_k, t_k) - np.interp(s0, s_k, t_k)),
                                   1e-12)
            n = int(math.ceil((float(vj.max()) - float(vj.min())) / (feed_step * mean)))
            n = max(1, min(n, int((s1 - s0) // min_block_mm)))
        if n > 1:
            s_mid = s0 + (s1 - s0) * np.arange(1, n) / n
            u_all.extend(np.asarray(curve.arc_length.u_of_s(s_mid), dtype=float).tolist())
            s_all.extend(s_mid.tolist())
        u_all.append(float(u_knots[j + 1]))
        s_all.append(s1)
    u_breaks, s_breaks = np.asarray(u_all), np.asarray(s_all)
    t_b = np.interp(s_breaks, s_k, t_k)
    t_b[-1] = max(t_b[-1], profile.duration_s)
    feed = np.maximum(np.diff(s_breaks) / np.maximum(np.diff(t_b), 1e-9) * 60.0, 1e-3)
    return bezier_pieces(curve, u_breaks), s_breaks, feed


def gcode_lines(
    curve: Any,
    profile: TimedProfile,
    *,
    chord_tolerance_mm: float = CHORD_TOLERANCE_MM,
    max_piece_mm: float = MAX_PIECE_MM,
    decimals: int = 5,
    program_name: str = "contourfeed",
) -> list[str]:
    """The G-code of ``profile`` along ``curve`` as lines (see the module docstring).

    Starts with ``G21 G90 G17 G94``, a ``G0`` to the first point, then one
    ``G1 X.. Y.. F..`` per piece (F in mm/min, at least 0.001).
    """
    pts, feed_mm_min = _cut_pieces(curve, profile, chord_tolerance_mm, max_piece_mm)
    fmt = f"{{:.{decimals}f}}"
    lines = [
        f"({program_name}: {len(pts) - 1} G1 pieces, chord tolerance "
        f"{chord_tolerance_mm} mm, cycle time {profile.duration_s:.4f} s)",
        "G21 G90 G17 G94",
        f"G0 X{fmt.format(pts[0, 0])} Y{fmt.format(pts[0, 1])}",
    ]
    for p, f in zip(pts[1:], feed_mm_min, strict=True):
        lines.append(f"G1 X{fmt.format(p[0])} Y{fmt.format(p[1])} F{f:.3f}")
    lines.append("M2")
    return lines


def write_gcode(path: str | Path, curve: Any, profile: TimedProfile, **kwargs: Any) -> None:
    """Write :func:`gcode_lines` to ``path`` (``.ngc``)."""
    Path(path).write_text("\n".join(gcode_lines(curve, profile, **kwargs)) + "\n")


def _as_result_dict(result: Any) -> dict[str, Any]:
    return result if isinstance(result, dict) else result.to_dict()


def not_ok_reason(result: Any) -> str | None:
    """Why a result must not be run as it is, in one line; ``None`` for an ``ok`` result.

    The status and the message of the first segment with the worst status
    (``"time_limit: segment 2: time limit reached ..."``), and how many other
    segments are not ``ok``.
    """
    data = _as_result_dict(result)
    status = str(data.get("status") or data.get("totals", {}).get("status", "ok"))
    if status == "ok":
        return None
    bad = [seg for seg in data.get("segments", []) if seg.get("status", "ok") != "ok"]
    worst = next((seg for seg in bad if seg.get("status") == status), bad[0] if bad else None)
    reason = status
    if worst is not None:
        message = " ".join(str(worst.get("message") or "no message").split())
        reason += f": segment {worst.get('index', 0)}: {message}"
    if len(bad) > 1:
        reason += f" (and {len(bad) - 1} more segment(s) not ok)"
    return reason


def _warning_lines(result: dict[str, Any]) -> list[str]:
    """The loud header of an export of a result that is not ``ok`` (no parentheses)."""
    reason = not_ok_reason(result)
    if reason is None:
        return []
    reason = reason.replace("(", "[").replace(")", "]")
    return [f"WARNING: THIS RESULT IS NOT OK, DO NOT RUN IT UNCHECKED: status {reason}",
            "WARNING: the optimizer did not accept this result; it was exported on request, "
            "check it on the twin before it goes near a machine"]


def export_csv(result: Any, program: Program | None = None) -> str:
    """Setpoints of a whole result (``ProgramResult`` or its dict) as CSV text.

    Columns ``segment,t_s,time_s,x_mm,y_mm,feed_mm_s,predicted_contour_mm``, one row per
    command sample of each cutting segment: ``t_s`` from the segment's start,
    ``time_s`` the cutting time from the program's start (the non-cutting moves
    between segments are not timed: the controller runs them), ``feed_mm_s`` the
    backward difference of the arc length, ``predicted_contour_mm`` the model's
    contour error there. With ``program`` a ``z_mm`` column after ``y_mm``: the
    height of the cut (where the moves before it left Z; 0 before any Z move).
    A result that is not ``ok`` starts with ``# WARNING`` comment lines
    (:func:`not_ok_reason`).
    """
    data = _as_result_dict(result)
    buf = io.StringIO()
    for line in _warning_lines(data):
        buf.write(f"# {line}\n")
    segments = data["segments"]
    planned = _planned_curves(segments)
    with_z = program is not None
    buf.write("segment,t_s,time_s,x_mm,y_mm," + ("z_mm," if with_z else "")
              + "feed_mm_s,predicted_contour_mm\n")
    t0 = 0.0
    z = 0.0
    for i, seg in enumerate(segments):
        prof = seg["profile"]
        check_full_profile(prof, f"segments[{i}].profile")
        T = float(prof["sample_period_s"])
        x = np.asarray(prof["x_mm"], dtype=float)
        y = np.asarray(prof["y_mm"], dtype=float)
        s = np.asarray(prof["s_mm"], dtype=float)
        t = np.arange(x.size) * T
        feed = np.concatenate([[0.0], np.diff(s) / T])
        contour = np.asarray(seg.get("predicted", {}).get("contour_mm", np.zeros(x.size)),
                             dtype=float)
        if contour.size != x.size:
            contour = np.full(x.size, np.nan)
        idx = np.full(x.size, float(seg.get("index", i)))
        cols = [idx, t, t + t0, x, y]
        fmt = ["%d", "%.6f", "%.6f", "%.9f", "%.9f"]
        if program is not None:
            first = planned[i].source_segments[0] if planned is not None else i
            for r in program.rapids_before(first):
                if len(r.end) > 2:
                    z = float(r.end[2])
            cols.append(np.full(x.size, z))
            fmt.append("%.6f")
        cols += [feed, contour]
        fmt += ["%.6f", "%.9f"]
        np.savetxt(buf, np.column_stack(cols), delimiter=",", fmt=fmt)
        t0 += float(t[-1]) if t.size else 0.0
    return buf.getvalue()


def _polyline_breaks(pts: np.ndarray, tol_mm: float, max_piece_mm: float) -> np.ndarray:
    """Greedy: indices of sampled points kept so every skipped point is within ``tol_mm``."""
    n = len(pts)
    keep = [0]
    i = 0
    while i < n - 1:
        j = i + 1
        step = 1
        # grow the piece while all skipped samples stay within tol of the chord
        while True:
            cand = min(n - 1, j + step)
            a, b = pts[i], pts[cand]
            ab = b - a
            lab = float(np.hypot(*ab))
            if lab > max_piece_mm:
                break
            mid = pts[i + 1:cand]
            if mid.size and lab > 0:
                dev = np.abs(ab[0] * (mid[:, 1] - a[1]) - ab[1] * (mid[:, 0] - a[0])) / lab
                if dev.max() > tol_mm:
                    break
            j = cand
            if cand == n - 1:
                break
            step *= 2
        keep.append(j)
        i = j
    return np.asarray(keep)


def _planned_curves(segments: list[dict[str, Any]]) -> list[Any] | None:
    """The planned path of each segment of a joined result, None for a plain result."""
    if not any(seg.get("path") for seg in segments):
        return None
    from optimizer.planning.result import PlannedPath

    return [PlannedPath.from_dict(seg["path"]) for seg in segments]


def _export_header(data: dict[str, Any], program: Program | None, *, nurbs: bool,
                   chord_tolerance_mm: float, inverse_time: bool) -> list[str]:
    """The comment lines and the modal line that open an export (:func:`export_gcode`)."""
    segments = data["segments"]
    lines = [f"({line})" for line in _warning_lines(data)]
    cycle = sum(float(seg.get("cycle_time_s", 0.0)) for seg in segments)
    if nurbs:
        lines.append(f"(contourfeed: {len(segments)} cutting segments as G5.2 NURBS blocks, "
                     f"cutting time {cycle:.4f} s)")
    else:
        lines.append(f"(contourfeed: {len(segments)} cutting segments, chord tolerance "
                     f"{chord_tolerance_mm} mm, cutting time {cycle:.4f} s)")
    if program is None:
        lines.append("(no toolpath given: no retracts, plunges or rapids between the "
                     "segments, each starts with a G0 at the current Z)")
    else:
        name = str(program.source or "the toolpath").replace("(", "[").replace(")", "]")
        lines.append(f"(non-cutting moves of {name} kept: "
                     f"{len(program.rapids)} G0 rapids and G1 Z moves, and its "
                     f"{len(program.words)} lines of M, S and T words - spindle, coolant, "
                     "tool changes - in place; not reproduced: dwells, work and tool "
                     "length offsets: add them before running)")
    if nurbs:
        lines.append("(each G5.2 block is one polynomial piece of the planned path, its F the "
                     "plan's mean feed over it; blocks of a run join with the same tangent - "
                     "curvature-continuous inside a fitted run - so blending has nothing to "
                     "round there; a stop of the plan is a block end where the tangent turns)")
        lines.append(f"(set path blending to G64 P{chord_tolerance_mm:g} or tighter: it bounds "
                     "how far the controller's own NURBS approximation and its blending at "
                     "the plan's stops may leave the planned path - wider cuts into the "
                     "contour budget; G61 exact stop would stop at every block end)")
    else:
        lines.append(f"(set path blending to G64 P{chord_tolerance_mm:g} or tighter: the G1 "
                     "pieces are the planned path within that; wider blending cuts into the "
                     "contour budget and changes the timing)")
    if inverse_time:
        lines.append("(G93 inverse time: each cutting piece's F is 1 / its minutes in the plan)")
    lines.append(f"G21 G90 G17 G94 G64 P{chord_tolerance_mm:g}")
    return lines


def _curve_pieces(curve: Any, timed: TimedProfile, nurbs: bool, chord_tolerance_mm: float,
                  max_piece_mm: float) -> tuple[np.ndarray, np.ndarray, Any]:
    """Piece ends, feeds (mm/min) and, for ``G5.2``, the Bézier pieces of one planned curve."""
    if nurbs:
        pieces, _, feeds = nurbs_blocks(curve, timed)
        return np.array([pc[0][0] for pc in pieces] + [pieces[-1][0][-1]]), feeds, pieces
    ends, feeds = _cut_pieces(curve, timed, chord_tolerance_mm, max_piece_mm)
    return ends, feeds, None


def _segment_lines(writer: _GcodeWriter, i: int, seg: dict[str, Any], program: Program | None,
                   planned: Any, *, nurbs: bool, inverse_time: bool, chord_tolerance_mm: float,
                   max_piece_mm: float) -> list[str]:
    """Lines of cutting segment (or joined run) ``i``: the moves before it, then its pieces."""
    out: list[str] = []
    prof = seg["profile"]
    check_full_profile(prof, f"segments[{i}].profile")
    if program is not None:
        if planned is not None:
            curve, first, stop = planned[i].curve, *planned[i].source_segments
            what = f"cutting run {i}: segments {first}..{stop - 1} as one path"
            unit = "blocks" if nurbs else "pieces"
        else:
            curve, first = program.segments[i].curve, i
            what, unit = f"segment {seg.get('index', i)}", "pieces"
        timed = TimedProfile.from_dict(prof, source=f"segments[{i}].profile", strict=False)
        ends, feeds, pieces = _curve_pieces(curve, timed, nurbs, chord_tolerance_mm,
                                            max_piece_mm)
        out.extend(writer.moves_before(program.rapids_before(first), first=i == 0,
                                       start=(float(ends[0, 0]), float(ends[0, 1])),
                                       words=program.words_before(first),
                                       rapid_offset=_rapids_until(program, first)))
        sep = ", " if planned is not None else ": "
        out.append(f"({what}{sep}{len(ends) - 1} {unit}, "
                   f"{float(seg.get('cycle_time_s', timed.duration_s)):.4f} s)")
        start = writer.move("G0", (float(ends[0, 0]), float(ends[0, 1]), None))
        if start:
            out.append(start)
    else:
        pts = np.column_stack([prof["x_mm"], prof["y_mm"]]).astype(float)
        T = float(prof["sample_period_s"])
        moving = np.concatenate([[True], np.hypot(*np.diff(pts, axis=0).T) > 1e-9])
        idx_all = np.flatnonzero(moving)
        if idx_all[-1] != len(pts) - 1:
            idx_all = np.append(idx_all, len(pts) - 1)
        kept = idx_all[_polyline_breaks(pts[idx_all], chord_tolerance_mm, max_piece_mm)]
        ends = pts[kept]
        lengths = np.hypot(*np.diff(ends, axis=0).T)
        feeds = np.maximum(lengths / np.maximum(np.diff(kept) * T, 1e-9) * 60.0, 1e-3)
        out.append(f"(segment {seg.get('index', i)}: {len(kept) - 1} pieces)")
        out.append(writer.move("G0", (float(ends[0, 0]), float(ends[0, 1]), None)))
    if nurbs:
        out.extend(_g5_lines(writer, pieces, feeds))
    elif inverse_time and program is not None:
        minutes = _piece_minutes(curve, timed, chord_tolerance_mm, max_piece_mm)
        out.append("G93")
        for p, m in zip(ends[1:], minutes, strict=True):
            out.append(writer.move("G1", (float(p[0]), float(p[1]), None),
                                   inverse_per_min=1.0 / m, always=True))
        out.append("G94")
    else:
        for p, f in zip(ends[1:], feeds, strict=True):
            out.append(writer.move("G1", (float(p[0]), float(p[1]), None),
                                   feed_mm_min=f, always=True))
    return out


def export_gcode(result: Any, program: Program | None = None, *,
                 chord_tolerance_mm: float = CHORD_TOLERANCE_MM,
                 max_piece_mm: float = MAX_PIECE_MM, decimals: int = 5,
                 inverse_time: bool = False, motion_mode: str = "g1") -> str:
    """G-code of a whole result (``G21 G90 G17 G94``, ``G1`` pieces with F words, ``M2``).

    Parameters
    ----------
    result : ProgramResult or dict
    program : Program, optional
        The toolpath the result answers. With it, the cutting pieces are chords
        of the curves (as :func:`gcode_lines`) and the program's non-cutting
        moves are written in order between the cutting segments: each ``G0``
        rapid and each ``G1`` Z move (with its own ``F``) with the axes it
        moves, so the retracts and plunges of the source are kept. What the
        readers do not keep (M, S, T words, dwells, offsets) is named in a
        header comment. Without it, the pieces are chords between kept setpoint
        samples (every skipped sample within ``chord_tolerance_mm`` of its
        chord) and each cutting segment starts with a ``G0`` to its first point
        at whatever Z the machine is: no retracts.
    chord_tolerance_mm, max_piece_mm, decimals
        Piece deviation and length, digits of the coordinates.
    inverse_time : bool
        ``G93``: each piece's F is 1 / the minutes the plan takes for it (the
        controller then keeps the plan's timing piece by piece, whatever its
        own acceleration planning would make of a feed), ``G94`` again for the
        non-cutting moves. Default ``G94`` F words (the piece's mean feed).
    motion_mode : {"g1", "g5.2"}
        ``g1``: the cutting path as ``G1`` chords (above). ``g5.2``: the path
        itself as LinuxCNC ``G5.2``/``G5.3`` NURBS blocks, one rational Bézier
        piece per block (:func:`nurbs_blocks`: cut at the curve's knots and
        where the plan's feed changes), ``L`` the order, ``P`` the weights, an
        ``F`` word (mm/min, the plan's mean feed over the block) on each
        ``G5.2`` line. Exact but for the coordinate rounding: the blocks are
        the planned curve's own polynomial pieces. Needs ``program`` and
        ``G94`` (LinuxCNC's NURBS blocks have no inverse-time form).

    A joined result (its segments carry planned paths, :mod:`optimizer.planning.chains`)
    is written along its planned paths, each cutting run's non-cutting moves
    before it. The header says which path blending the controller must use:
    ``G64 P`` no larger than the chord tolerance (the pieces are already the
    plan: a controller blending wider would cut the corners the budget does not
    have).

    A result that is not ``ok`` starts with ``WARNING`` comments (:func:`not_ok_reason`).

    Raises
    ------
    ValueError
        ``program`` has another number of cutting segments than ``result``;
        ``motion_mode`` is not one of :data:`MOTION_MODES`, or ``g5.2`` without
        ``program`` or with ``inverse_time``.
    """
    if motion_mode not in MOTION_MODES:
        raise ValueError(f"motion mode must be one of {', '.join(MOTION_MODES)}, "
                         f"got {motion_mode!r}")
    nurbs = motion_mode == "g5.2"
    if nurbs and inverse_time:
        raise ValueError("G5.2 NURBS blocks are written with G94 feeds (mm/min): LinuxCNC "
                         "has no inverse-time (G93) NURBS; use feed mode g94 or motion g1")
    if nurbs and program is None:
        raise ValueError("G5.2 NURBS blocks need the toolpath the result answers")
    data = _as_result_dict(result)
    segments = data["segments"]
    planned = _planned_curves(segments)
    if planned is None and program is not None and len(program.segments) != len(segments):
        raise ValueError(f"the result has {len(segments)} segments, the toolpath "
                         f"{len(program.segments)}")
    if planned is not None and program is not None and any(
            p.source_segments[1] > len(program.segments) for p in planned):
        raise ValueError(f"the result's planned paths stand for more segments than the "
                         f"toolpath's {len(program.segments)}")
    writer = _GcodeWriter(decimals)
    lines = _export_header(data, program, nurbs=nurbs, chord_tolerance_mm=chord_tolerance_mm,
                           inverse_time=inverse_time)
    for i, seg in enumerate(segments):
        lines.extend(_segment_lines(writer, i, seg, program, planned, nurbs=nurbs,
                                    inverse_time=inverse_time,
                                    chord_tolerance_mm=chord_tolerance_mm,
                                    max_piece_mm=max_piece_mm))
    if program is not None:
        end = program.n_segments
        lines.extend(writer.moves_before(program.rapids_before(end), first=False, start=None,
                                         words=program.words_before(end),
                                         rapid_offset=_rapids_until(program, end)))
    lines.append("M2")
    return "\n".join(line for line in lines if line) + "\n"


def _g5_lines(writer: _GcodeWriter, pieces: list[tuple[np.ndarray, np.ndarray]],
              feeds: np.ndarray) -> list[str]:
    """``G5.2`` ... ``G5.3`` per Bézier piece: its first control point is where the tool
    is (LinuxCNC's rule), the ``G5.2`` line carries the second with ``L`` (the order)
    and the block's ``F``, one line per further control point."""
    lines = []
    for (cp, w), f in zip(pieces, feeds, strict=True):
        order = max(3, len(cp))
        for k in range(1, len(cp)):
            x, y = writer.fmt.format(cp[k, 0]), writer.fmt.format(cp[k, 1])
            words = f"X{x} Y{y} P{w[k]:.12g}"
            if k == 1:
                words = f"G5.2 {words} L{order} F{f:.3f}"
            lines.append(words)
        writer.pos[0], writer.pos[1] = x, y
        lines.append("G5.3")
    return lines


def _rapids_until(program: Program, index: int) -> int:
    """How many of the program's non-cutting moves precede the gap before segment ``index``."""
    return sum(1 for r in program.rapids if r.before_segment < index)


class _GcodeWriter:
    """Absolute ``G0``/``G1`` words with the axes a move changes, from a tracked position.

    An axis the program has not set yet is unknown (``None``): a move writes it
    only when the source's move changed it (the readers start at 0, 0, 0 and
    do not say which words a line had).
    """

    def __init__(self, decimals: int) -> None:
        self.fmt = f"{{:.{decimals}f}}"
        self.pos: list[str | None] = [None, None, None]

    def move(self, code: str, end: tuple[float | None, ...], *, feed_mm_min: float | None = None,
             changed: tuple[bool, ...] = (True, True, True), always: bool = False,
             inverse_per_min: float | None = None) -> str:
        words = []
        for k, (axis, value) in enumerate(zip("XYZ", end, strict=False)):
            if value is None:
                continue
            text = self.fmt.format(value)
            if text == self.pos[k] or (self.pos[k] is None and not changed[k]):
                continue
            words.append(f"{axis}{text}")
            self.pos[k] = text
        if not words and not always:
            return ""
        if not words:  # a piece shorter than the rounding: keep its time with the last point
            words = [f"X{self.pos[0]}", f"Y{self.pos[1]}"]
        feed = "" if feed_mm_min is None else f" F{feed_mm_min:.3f}"
        if inverse_per_min is not None:
            feed = f" F{inverse_per_min:.6g}"
        return f"{code} {' '.join(words)}{feed}"

    def rapid(self, r: RapidMove) -> str:
        code = "G0" if r.kind == "rapid" else "G1"
        end = tuple(r.end) + (0.0,) * (3 - len(r.end))
        start = tuple(r.start) + (0.0,) * (3 - len(r.start))
        changed = tuple(abs(a - b) > 1e-12 for a, b in zip(start, end, strict=True))
        feed = r.feed_mm_min if r.kind == "plunge" else None
        return self.move(code, end, feed_mm_min=feed, changed=changed)

    def moves_before(self, rapids: tuple[RapidMove, ...], *, first: bool,
                     start: tuple[float, float] | None,
                     words: tuple[MachineWord, ...] = (), rapid_offset: int = 0) -> list[str]:
        """The lines of ``rapids``, with the source's machine ``words`` in their places
        (``rapid_offset``: how many of the program's rapids precede these); before the
        first cut, a ``G0`` to ``start`` if the program never set X/Y, placed after the
        move to the highest Z (a safe height)."""
        keyed = [((k, 1), self.rapid(r)) for k, r in enumerate(rapids)]
        keyed += [((w.after_rapids - rapid_offset, 0), w.text) for w in words]
        if first and start is not None and None in self.pos[:2]:
            zs = [r.end[2] if len(r.end) > 2 else 0.0 for r in rapids]
            at = int(np.argmax(zs)) + 1 if zs else 0
            xy = self.move("G0", (*start, None), changed=(True, True, False))
            keyed.append(((at, -1), f"{xy} (start of the first cut: the toolpath does not say "
                          "where the tool is before it)"))
        keyed.sort(key=lambda item: item[0])  # stable: words in their order
        lines = [text for _, text in keyed]
        return lines
