"""A bounded view of one optimize result, for drawing it (the page at ``/``).

A stored result holds every command sample (4000 per second of motion at
250 us): tens of megabytes for a long program. The preview keeps at most
``max_points`` samples over the whole program, shared among the segments in
proportion to their sample counts, chosen so that a drawing of the contour
error misses no peak: each segment is cut into buckets of consecutive
samples, and each bucket gives its first sample and its sample of largest
|contour error|. The segment's last sample and its worst one are always kept.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["DEFAULT_POINTS", "MAX_POINTS", "MIN_POINTS", "SEGMENT_MIN_POINTS", "preview"]

#: Samples kept by default (enough for a drawing a screen wide, with room to zoom).
DEFAULT_POINTS = 4000
#: Bounds of ``max_points``: the answer stays under about 1.5 MB of JSON.
MIN_POINTS = 100
MAX_POINTS = 20_000
#: Samples a segment keeps at least (or all it has), so that a short one is drawn as a curve.
SEGMENT_MIN_POINTS = 16

_SEGMENT_KEYS = ("index", "source_line", "status", "message", "cycle_time_s", "tolerance_mm",
                 "margin_mm", "min_achievable_contour_error_mm", "baseline")


def _kept(contour: np.ndarray, budget: int) -> np.ndarray:
    """Indices of the samples kept out of ``contour.size`` (sorted, at most ``budget + 2``)."""
    n = contour.size
    if n <= budget:
        return np.arange(n)
    n_buckets = max(1, budget // 2)
    edges = np.linspace(0, n, n_buckets + 1).astype(int)
    starts = edges[:-1]
    # the sample of largest |contour| in each bucket [edges[k], edges[k + 1])
    peaks = np.array([lo + int(np.argmax(np.abs(contour[lo:hi])))
                      for lo, hi in zip(starts, edges[1:], strict=True)], dtype=int)
    worst = int(np.argmax(np.abs(contour)))
    return np.unique(np.concatenate([starts, peaks, [worst, n - 1]]))


def _round(values: np.ndarray, digits: int) -> list[float]:
    return [float(v) for v in np.round(values, digits)]


def preview(result: dict[str, Any], max_points: int = DEFAULT_POINTS) -> dict[str, Any]:
    """The drawing data of an optimize result (``ProgramResult.to_dict()``).

    Parameters
    ----------
    result : dict
        One optimize item's result, as stored and answered by
        ``GET /v1/jobs/{id}/result``.
    max_points : int
        Samples kept over all segments together, shared in proportion to the
        segments' samples; each segment keeps at least
        :data:`SEGMENT_MIN_POINTS` (or all it has) and its last and worst
        sample, so a program of many short segments may give up to
        ``SEGMENT_MIN_POINTS + 2`` per segment more.

    Returns
    -------
    dict
        ``status``, ``tolerance_mm`` and ``totals`` of the result; per segment
        its outcome (status, message, cycle time, margin, baselines, smallest
        achievable error), ``n_samples``, ``length_mm``, ``max_contour_error_mm``,
        ``worst`` (the sample of largest |contour error|: ``sample``, ``t_s``,
        ``s_mm``, ``x_mm``, ``y_mm``, ``feed_mm_s``, ``contour_mm``) and ``points``
        (``sample``, ``t_s``, ``s_mm``, ``x_mm``, ``y_mm``, ``feed_mm_s``,
        ``contour_mm`` of the kept samples; lengths in mm to 1e-6, feeds in
        mm/s to 1e-4, errors in mm to 1e-7).
    """
    segments = result.get("segments") or []
    sizes = [len(seg["profile"]["s_mm"]) for seg in segments]
    total = max(1, sum(sizes))
    out_segments = []
    for seg, n in zip(segments, sizes, strict=True):
        profile, predicted = seg["profile"], seg["predicted"]
        period_s = float(profile["sample_period_s"])
        s_mm = np.asarray(profile["s_mm"], dtype=float)
        x_mm = np.asarray(profile.get("x_mm") or [], dtype=float)
        y_mm = np.asarray(profile.get("y_mm") or [], dtype=float)
        feed = profile.get("feed_mm_s")
        feed_mm_s = (np.asarray(feed, dtype=float) if feed is not None
                     else np.concatenate([[0.0], np.diff(s_mm) / period_s]))
        contour = np.asarray(predicted.get("contour_mm") or np.zeros(n), dtype=float)
        budget = max(SEGMENT_MIN_POINTS, math.floor(max_points * n / total))
        keep = _kept(contour, budget) if n else np.arange(0)
        worst = int(np.argmax(np.abs(contour))) if n else 0
        entry = {key: seg.get(key) for key in _SEGMENT_KEYS}
        entry.update({
            "n_samples": n,
            "sample_period_s": period_s,
            "length_mm": float(s_mm[-1] - s_mm[0]) if n else 0.0,
            "max_contour_error_mm": float(predicted["max_contour_error_mm"]),
            "worst": None if not n else {
                "sample": worst, "t_s": worst * period_s, "s_mm": float(s_mm[worst]),
                "x_mm": float(x_mm[worst]), "y_mm": float(y_mm[worst]),
                "feed_mm_s": float(feed_mm_s[worst]), "contour_mm": float(contour[worst]),
            },
            "points": {
                "sample": [int(k) for k in keep],
                "t_s": _round(keep * period_s, 6),
                "s_mm": _round(s_mm[keep], 6),
                "x_mm": _round(x_mm[keep], 6),
                "y_mm": _round(y_mm[keep], 6),
                "feed_mm_s": _round(feed_mm_s[keep], 4),
                "contour_mm": _round(contour[keep], 7),
            },
        })
        out_segments.append(entry)
    return {
        "status": result.get("status"),
        "tolerance_mm": result.get("tolerance_mm"),
        "source": result.get("source"),
        "totals": result.get("totals"),
        "max_points": max_points,
        "segments": out_segments,
    }
