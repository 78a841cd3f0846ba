"""PNG figures a person looks at, in the manner of the paper's figures 5, 6, 9, 10, 11, 13.

Every function takes keyword arguments, writes one PNG into ``out_dir`` and
returns its path. Figures are :class:`matplotlib.figure.Figure` objects of their own
(not pyplot's global state), so they draw on any thread and this module leaves the
process's Matplotlib backend alone.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.cm import ScalarMappable
from matplotlib.collections import LineCollection
from matplotlib.colors import Normalize
from matplotlib.figure import Figure

from models.twin.characterize import breakaway_current, cogging_map, friction_map
from optimizer.planning.baseline import BaselineFailed, kinematic_baseline
from optimizer.planning.pipeline import (
    check_limits,
    corner_arc_lengths,
    jerk_limited_profile,
    jerk_limited_segment,
)
from optimizer.verify import verify_on_twin

__all__ = ["PLOTTERS", "plot_optimization", "plot_prediction"]

_AXES = ("X", "Y")


def _save(fig: Any, out_dir: Path, name: str) -> Path:
    path = Path(out_dir) / name
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    return path


def plot_friction(*, params: Any, out_dir: Path, **_: Any) -> Path:
    """Fig. 5: steady-state friction current vs velocity, both directions, log velocity axis."""
    fig = Figure(figsize=(11, 4.2))
    axes = fig.subplots(1, 2, sharey=True)
    for ax, name in zip(axes, ("x", "y"), strict=True):
        axis_params = getattr(params, name)
        fm = friction_map(axis_params)
        v = np.asarray(fm.velocity_mm_s)
        i = np.asarray(fm.current_a)
        pos, neg = v > 0, v < 0
        ax.semilogx(v[pos], i[pos], "o-", ms=3, label="+ direction")
        ax.semilogx(-v[neg], -i[neg], "s-", ms=3, label="- direction (|I|)")
        lin = pos & (v >= 100) & (v <= 500)
        if lin.sum() >= 2:
            slope, icpt = np.polyfit(v[lin], i[lin], 1)
            vv = np.geomspace(100, v[pos].max(), 30)
            ax.semilogx(vv, icpt + slope * vv, "k:", lw=1, label="linear fit 100..500 mm/s")
        brk = breakaway_current(axis_params, 1)
        ax.axhline(brk, color="gray", lw=0.8, ls="--", label=f"breakaway {brk:.2f} A")
        ax.set_xlabel("velocity |v| [mm/s]")
        ax.set_title(f"{name.upper()} axis friction current")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    axes[0].set_ylabel("friction current [A]")
    return _save(fig, out_dir, "fig05_friction_map.png")


def plot_cogging(*, params: Any, out_dir: Path, **_: Any) -> Path:
    """Fig. 6: motor current vs position at 5 mm/s (cogging, 12 mm period, and its residual)."""
    fig = Figure(figsize=(10, 5.5))
    axes = fig.subplots(2, 1, sharex=False)
    for ax, name in zip(axes, ("x", "y"), strict=True):
        cm = cogging_map(getattr(params, name))
        ax.plot(cm.position_mm, cm.current_a, lw=0.7, label="motor current")
        ax.plot(cm.position_mm, cm.loop_current_a, lw=0.7, label="loop current (residual)")
        ax.plot(cm.position_mm, cm.table_current_a, lw=0.7, ls="--", label="compensation table")
        ax.set_ylabel(f"{name.upper()} current [A]")
        ax.set_xlabel("position [mm]")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8, loc="upper right")
        ax.set_title(f"{name.upper()} axis at {cm.velocity_mm_s:g} mm/s")
    return _save(fig, out_dir, "fig06_cogging.png")


def plot_identification(*, trace: Any, out_dir: Path, **_: Any) -> Path:
    """Fig. 9: the identification path in the XY plane."""
    fig = Figure(figsize=(6.5, 6.5))
    ax = fig.subplots()
    ax.plot(trace.x_ref_mm, trace.y_ref_mm, lw=0.4)
    ax.set_xlim(0, 1200)
    ax.set_ylim(0, 1200)
    ax.set_aspect("equal")
    ax.set_xlabel("X [mm]")
    ax.set_ylabel("Y [mm]")
    ax.set_title(f"identification path ({trace.n_samples} samples, {trace.t_s[-1]:.1f} s)")
    ax.grid(True, alpha=0.3)
    return _save(fig, out_dir, "fig09_identification_path.png")


def _two_axis_time_plot(trace: Any, series: tuple[np.ndarray, np.ndarray], ylabel: str,
                        title: str, out_dir: Path, name: str) -> Path:
    fig = Figure(figsize=(11, 5.5))
    axes = fig.subplots(2, 1, sharex=True)
    for ax, values, axis in zip(axes, series, _AXES, strict=True):
        ax.plot(trace.t_s, values, lw=0.3)
        ax.set_ylabel(ylabel.format(axis=axis.lower()))
        ax.grid(True, alpha=0.3)
    axes[0].set_title(title)
    axes[-1].set_xlabel("time [s]")
    return _save(fig, out_dir, name)


def plot_velocity(*, trace: Any, out_dir: Path, **_: Any) -> Path:
    """Fig. 10: velocity demand of both axes over time."""
    return _two_axis_time_plot(trace, (trace.vx_ref_mm_s, trace.vy_ref_mm_s),
                               "v{axis} demand [mm/s]", "velocity demand (NARX input)",
                               out_dir, "fig10_velocity_demand.png")


def plot_following(*, trace: Any, out_dir: Path, **_: Any) -> Path:
    """Fig. 11: following errors of both axes over time."""
    return _two_axis_time_plot(trace, (trace.ex_mm, trace.ey_mm), "e{axis} [mm]",
                               "following errors (NARX target)", out_dir,
                               "fig11_following_errors.png")


def plot_prediction(
    *,
    t_s: np.ndarray,
    actual: dict[str, np.ndarray],
    predicted: dict[str, np.ndarray],
    out_dir: Path,
    name: str = "fig13_prediction.png",
    title: str = "",
) -> Path:
    """Fig. 13: predicted vs actual following errors (X, Y) and contour error."""
    keys = list(actual)
    fig = Figure(figsize=(11, 2.4 * len(keys)))
    axes = fig.subplots(len(keys), 1, sharex=True)
    axes = np.atleast_1d(axes)
    for ax, key in zip(axes, keys, strict=True):
        ax.plot(t_s, actual[key] * 1e3, lw=0.6, label="actual (twin)")
        ax.plot(t_s, predicted[key] * 1e3, lw=0.6, ls="--", label="predicted (NARX)")
        ax.set_ylabel(f"{key} [um]")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right")
    if title:
        axes[0].set_title(title)
    axes[-1].set_xlabel("time [s]")
    return _save(fig, out_dir, name)


def _joined(parts: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """Concatenate per-segment (x, y) series with a NaN between them (separate lines)."""
    if not parts:
        return np.empty(0), np.empty(0)
    xs: list[np.ndarray] = []
    ys: list[np.ndarray] = []
    for x, y in parts:
        xs += [np.asarray(x, dtype=float), np.array([np.nan])]
        ys += [np.asarray(y, dtype=float), np.array([np.nan])]
    return np.concatenate(xs[:-1]), np.concatenate(ys[:-1])


@dataclass
class _Series:
    """Per-segment series of a whole-program figure, over the cumulative arc length, mm.

    Each list holds one ``(s_mm, values)`` pair per segment (or per planned one);
    :func:`_joined` draws them as separate lines.
    """

    feed: dict[str, list[tuple[np.ndarray, np.ndarray]]] = field(
        default_factory=lambda: {"ours": [], "jerk": [], "kin": []})
    contour: dict[str, list[tuple[np.ndarray, np.ndarray]]] = field(
        default_factory=lambda: {"pred": [], "twin": []})
    ratios: dict[int, list[tuple[np.ndarray, np.ndarray]]] = field(
        default_factory=lambda: {1: [], 2: [], 3: []})
    xy: list[np.ndarray] = field(default_factory=list)
    xy_feed: list[np.ndarray] = field(default_factory=list)
    boundaries: list[float] = field(default_factory=list)
    twin_max_mm: float = 0.0
    jerk_total_s: float = 0.0
    unplanned: int = 0  # segments whose baselines cannot be planned


def _limit_envelope(s: np.ndarray, ratio: np.ndarray, order: np.ndarray,
                    ratios: dict[int, list[tuple[np.ndarray, np.ndarray]]]) -> None:
    """Append the envelope of the binding-limit ratio, per limit order, to ``ratios``.

    The envelope is the largest ``ratio`` in each of ``min(N // 20, 1000)`` (at
    least 2) equal bins of ``s``, placed at the first sample reaching it and
    marked by that sample's limit ``order`` (1 velocity, 2 acceleration, 3 jerk);
    the sampled jerk flips from sample to sample, the envelope does not.
    """
    edges = np.linspace(s[0], s[-1], max(2, min(s.size // 20, 1000)) + 1)
    b = np.clip(np.searchsorted(edges, s, side="right") - 1, 0, edges.size - 2)
    top = np.full(edges.size - 1, -1.0)
    np.maximum.at(top, b, ratio)
    first = np.full(edges.size - 1, s.size)
    np.minimum.at(first, b, np.where(ratio == top[b], np.arange(s.size), s.size))
    has = first < s.size
    for k in ratios:
        pick = has & (order[np.minimum(first, s.size - 1)] == k)
        ratios[k].append((s[first[pick]], top[pick]))


def _collect(program: Any, result: Any, limits: Any, twin: bool, machine: Any) -> _Series:
    """The series of :func:`plot_optimization`, segment by segment.

    The result holds our profile, the predicted contour error and the baselines'
    cycle times; the baselines' feeds (toppra's time-optimal feed and the
    jerk-limited profile) and the twin's contour error are computed here.
    """
    out = _Series()
    offset = 0.0
    for seg_result, seg in zip(result.segments, program.segments, strict=True):
        curve = seg.curve
        prof = seg_result.profile.timed
        s = prof.s_mm + offset
        f = prof.feed_mm_s
        out.feed["ours"].append((s, f))
        try:
            kin = kinematic_baseline(curve, limits)
            # without corners the segment is one piece: toppra's solve serves both
            jerk = (jerk_limited_profile(curve, limits, kin).profile
                    if corner_arc_lengths(curve).size == 0
                    else jerk_limited_segment(curve, limits))
        except BaselineFailed:
            out.unplanned += 1
        else:
            out.feed["kin"].append((kin.s_grid_mm + offset, kin.feed_mm_s))
            out.jerk_total_s += jerk.duration_s
            out.feed["jerk"].append((jerk.s_mm + offset, jerk.feed_mm_s))
        out.contour["pred"].append((s, seg_result.predicted.contour_mm))
        if twin:
            actual = verify_on_twin(curve, prof, machine).contour_error_mm
            out.twin_max_mm = max(out.twin_max_mm, float(np.abs(actual).max()))
            out.contour["twin"].append((s, actual))
        lc = check_limits(curve, prof, limits)
        _limit_envelope(s, lc.ratio, lc.order, out.ratios)
        pts = np.column_stack([seg_result.profile.x_mm, seg_result.profile.y_mm])
        step = max(1, pts.shape[0] // 20000)  # the colour line needs no more points
        out.xy.append(pts[::step])
        out.xy_feed.append(f[::step])
        offset += float(curve.length)
        out.boundaries.append(offset)
    return out


def _draw_path(fig: Figure, ax: Any, series: _Series) -> None:
    """The path in the XY plane, coloured by our feed (mm/s), with a colour bar."""
    f_all = np.concatenate(series.xy_feed) if series.xy_feed else np.zeros(1)
    norm = Normalize(0.0, max(float(np.nanmax(f_all)), 1e-9))
    for pts, f in zip(series.xy, series.xy_feed, strict=True):
        if pts.shape[0] < 2:
            continue
        seg_lines = np.stack([pts[:-1], pts[1:]], axis=1)
        lines = LineCollection(list(seg_lines), cmap="viridis", norm=norm, linewidths=1.6)
        lines.set_array(f[1:])
        ax.add_collection(lines)
    ax.autoscale()
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("X [mm]")
    ax.set_ylabel("Y [mm]")
    ax.set_title("path, coloured by our feed")
    fig.colorbar(ScalarMappable(norm=norm, cmap="viridis"), ax=ax,
                 orientation="horizontal", label="feed [mm/s]", pad=0.08)


def _draw_feed(ax: Any, series: _Series, result: Any) -> None:
    """Our feed against toppra's (no jerk limit) and the jerk-limited profile, mm/s."""
    n = len(result.segments)
    kin_t = result.kinematic_cycle_time_s
    unplanned, jerk_total = series.unplanned, series.jerk_total_s
    jerk_label = ("jerk-limited (cannot be planned)" if unplanned == n
                  else f"jerk-limited ({jerk_total:.3f} s, {unplanned} segment(s) not planned)"
                  if unplanned else f"jerk-limited ({jerk_total:.3f} s)")
    styles: tuple[tuple[str, dict[str, Any], str], ...] = (
        ("kin", {"color": "0.6", "lw": 0.8}, f"toppra, no jerk limit ({kin_t:.3f} s)"),
        ("jerk", {"color": "tab:orange", "lw": 2.2, "alpha": 0.55}, jerk_label),
        ("ours", {"color": "tab:blue", "lw": 1.1}, f"ours ({result.cycle_time_s:.3f} s)"),
    )
    for key, style, label in styles:
        ax.plot(*_joined(series.feed[key]), label=label, **style)
    ax.set_ylabel("feed [mm/s]")
    ax.legend(loc="upper right", fontsize=8)
    status = "" if result.status.value == "ok" else f", status {result.status.value}"
    ax.set_title(f"{result.source or 'toolpath'}: tolerance {result.tolerance_mm:g} mm{status}")


def _draw_contour(ax: Any, series: _Series, result: Any, margin: float, twin: bool) -> None:
    """Predicted (and the twin's) contour error, um, against tolerance and tolerance - margin."""
    tol = result.tolerance_mm
    if twin:
        ax.plot(*_joined([(s, c * 1e3) for s, c in series.contour["twin"]]), lw=2.2,
                color="tab:green", alpha=0.45,
                label=f"twin, actual (max {series.twin_max_mm * 1e3:.2f} um)")
    ax.plot(*_joined([(s, c * 1e3) for s, c in series.contour["pred"]]), lw=0.7,
            color="tab:blue",
            label=f"predicted (max {result.max_contour_error_mm * 1e3:.2f} um)")
    for sign in (1, -1):
        ax.axhline(sign * tol * 1e3, color="tab:red", lw=0.9,
                   label="tolerance" if sign > 0 else None)
        ax.axhline(sign * (tol - margin) * 1e3, color="tab:red", lw=0.7, ls=":",
                   label=f"tolerance - margin ({margin * 1e3:.1f} um)" if sign > 0 else None)
    ax.set_ylabel("contour error [um]")
    ax.legend(loc="upper right", fontsize=8, ncol=2)


def _draw_difference(ax: Any, series: _Series, margin: float) -> None:
    """The twin's minus the predicted contour error, um, against +-margin."""
    pred, actual = series.contour["pred"], series.contour["twin"]
    diff = [(s, (a - p) * 1e3) for (s, p), (_, a) in zip(pred, actual, strict=True)]
    ax.plot(*_joined(diff), lw=0.6, color="tab:green")
    ax.axhline(margin * 1e3, color="tab:red", lw=0.7, ls=":", label="margin")
    ax.axhline(-margin * 1e3, color="tab:red", lw=0.7, ls=":")
    ax.set_ylabel("twin - predicted [um]")
    ax.set_xlabel("arc length [mm]")
    ax.set_title("prediction error of the contour error", fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)


def _draw_ratios(ax: Any, series: _Series) -> None:
    """Envelope of the binding limit ratio, coloured by velocity / acceleration / jerk."""
    for order, color, label in ((1, "tab:blue", "velocity / feed"),
                                (2, "tab:orange", "acceleration"),
                                (3, "tab:purple", "jerk")):
        x, y = _joined(series.ratios[order])
        ax.plot(x, y, ".", ms=2.0, color=color, label=label)
    ax.axhline(1.0, color="tab:red", lw=0.9)
    tops = [float(np.nanmax(y)) for parts in series.ratios.values() for _, y in parts if y.size]
    worst = max(tops) if tops else 0.0
    ax.set_ylim(0.0, max(1.1, 1.05 * worst))  # a violation (solver_failed) stays in view
    ax.set_ylabel("binding limit ratio (envelope)")
    ax.set_xlabel("arc length along the cutting segments [mm]")
    ax.legend(loc="lower right", fontsize=8, markerscale=4, ncol=3)


def plot_optimization(
    *,
    program: Any,
    result: Any,
    limits: Any,
    out_dir: Path,
    twin: bool = True,
    name: str = "optimization.png",
    machine: Any = None,
) -> Path:
    """An optimization result along the whole program, as a motion-control engineer reads it.

    Five panels, all but the first over the cumulative arc length of the
    cutting segments (rapids left out): the path in the XY plane coloured by
    our feed; the feed of ours against the two lower bounds (toppra's
    time-optimal feed without jerk limit and the jerk-limited kinematic
    profile; the result holds only their cycle times, so their feeds are
    planned here, and left out for a segment where they cannot be planned);
    the contour error, predicted and (``twin``) actual on the machine twin,
    against the tolerance and the tolerance minus the model margin; the twin's
    minus the predicted contour error against the margin (``twin``); the
    binding axis limit (the largest of |v|/v_max, |a|/a_max, |j|/j_max over
    both axes, by finite differences of the setpoints; the envelope over bins
    of about 0.1 % of a segment), coloured by which.

    Parameters
    ----------
    program : optimizer.toolpath.program.Program
        The toolpath the result was computed for (segment ``i`` of the result
        is ``program.segments[i]``).
    result : optimizer.planning.result.ProgramResult
    limits : optimizer.planning.limits.MachineLimits
        The limits of the run (the baselines are planned under them).
    out_dir : Path
        Existing folder for the PNG.
    twin : bool
        Run every segment's profile on the twin and plot the actual contour
        error too.
    name : str
        File name of the PNG.
    machine : models.twin.MachineParams, optional
        The twin's machine (default: the paper's, the default model's).

    Returns
    -------
    Path
        The PNG written.

    Raises
    ------
    ValueError
        ``result`` has another number of segments than ``program``.
    """
    segments = list(result.segments)
    if len(segments) != len(program.segments):
        raise ValueError(f"the result has {len(segments)} segments, the toolpath "
                         f"{len(program.segments)}: not the result of this toolpath")
    series = _collect(program, result, limits, twin, machine)

    # a Figure of its own, not pyplot's: the service draws from several threads
    fig = Figure(figsize=(12, 11))
    grid = fig.add_gridspec(3, 2, width_ratios=(1, 2.2), height_ratios=(1, 1, 1))
    ax_xy = fig.add_subplot(grid[0:2, 0])
    ax_d = fig.add_subplot(grid[2, 0])
    ax_f = fig.add_subplot(grid[0, 1])
    ax_c = fig.add_subplot(grid[1, 1], sharex=ax_f)
    ax_r = fig.add_subplot(grid[2, 1], sharex=ax_f)
    margin = max((s.margin_mm for s in segments), default=0.0)
    _draw_path(fig, ax_xy, series)
    _draw_feed(ax_f, series, result)
    _draw_contour(ax_c, series, result, margin, twin)
    if twin:
        _draw_difference(ax_d, series, margin)
    else:
        ax_d.set_axis_off()
    _draw_ratios(ax_r, series)
    for ax in (ax_f, ax_c, ax_r):
        ax.grid(True, alpha=0.3)
        if len(series.boundaries) <= 40:
            for b in series.boundaries[:-1]:
                ax.axvline(b, color="0.8", lw=0.6)
    path = Path(out_dir) / name
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    return path


PLOTTERS: dict[str, Callable[..., Path]] = {
    "friction": plot_friction,
    "cogging": plot_cogging,
    "identification": plot_identification,
    "velocity": plot_velocity,
    "following": plot_following,
}
