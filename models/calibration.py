r"""Calibrated margins: split-conformal bounds on the model's contour-error residual.

The optimizer plans a profile so that the *predicted* contour error stays
inside ``tolerance - margin``; the margin must cover what the prediction gets
wrong. Split conformal prediction (Angelopoulos and Bates, "A Gentle
Introduction to Conformal Prediction and Distribution-Free Uncertainty
Quantification", 2021, section 1) gives it without assumptions on the
residual's distribution: on ``n`` calibration windows the model never trained
on, score each window by its worst residual

.. math:: s_i = \max_{k \in W_i} |\hat\varepsilon_k - \varepsilon_k|

(predicted minus actual contour error, mm; where the path normal is unknown,
the length of the following-error residual vector, which bounds it), and take

.. math:: \hat q = s_{(\lceil (n+1)(1-\alpha) \rceil)}

the ``ceil((n+1) coverage)``-th smallest score. For a new window exchangeable
with the calibration windows, ``P(s_new <= q) >= coverage``: the coverage is
per window of ``window_s`` seconds (a program of ``M`` windows holds with at
least ``1 - M (1 - coverage)`` by the union bound, usually far more since the
worst windows are the rare reversals). With too few windows for the asked
coverage (``ceil((n+1) coverage) > n``) the quantile is infinite and this
module refuses.

Windows come from data the model never saw: another identification run on
another day of the machine, and runs of realistic programs; the card records
which, as ``calibration: {method, coverage, margin_mm, n_calibration, ...}``
with the sorted scores, so a margin at another coverage is read off the card
(:func:`margin_at`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from models.errors import ContourfeedError, ModelFileError
from models.traces import axis_signals

__all__ = [
    "CALIBRATION_METHOD",
    "DEFAULT_COVERAGE",
    "DEFAULT_WINDOW_S",
    "Calibration",
    "calibrate",
    "card_calibration",
    "conformal_quantile",
    "margin_at",
    "window_scores",
]

#: Method name stored on the card.
CALIBRATION_METHOD = "split-conformal"
#: Default coverage of the calibrated margin (per window).
DEFAULT_COVERAGE = 0.99
#: Length of one calibration window, s (a corner, a reversal and what follows).
DEFAULT_WINDOW_S = 0.25
#: What a window's score is (stored on the card).
SCORE = ("max over the window of |(e_pred - e) . n|, the residual of the first-order contour "
         "error (n: normal of the commanded motion; |e_pred - e| at a stop), mm")


class CalibrationError(ContourfeedError):
    """Not enough calibration data for the asked coverage, or bad arrays."""


def conformal_quantile(scores: Sequence[float] | np.ndarray, coverage: float) -> float:
    """The split-conformal quantile ``s_(ceil((n+1) coverage))`` of ``scores``.

    Parameters
    ----------
    scores : array_like, shape (n,)
        Nonconformity scores of the calibration windows, mm.
    coverage : float
        Wanted coverage ``1 - alpha`` in (0, 1).

    Returns
    -------
    float
        The quantile, mm; ``inf`` when ``n`` is too small for the coverage.

    Examples
    --------
    >>> conformal_quantile([0.1, 0.4, 0.2, 0.3], 0.5)
    0.3
    """
    if not 0.0 < coverage < 1.0:
        raise CalibrationError(f"coverage must be in (0, 1), got {coverage:g}")
    s = np.sort(np.asarray(scores, dtype=np.float64))
    n = s.size
    rank = math.ceil((n + 1) * coverage)
    if n == 0 or rank > n:
        return math.inf
    return float(s[rank - 1])


def window_scores(e_pred_mm: np.ndarray, e_true_mm: np.ndarray, *, window: int,
                  normal: np.ndarray | None = None, skip: int = 0) -> np.ndarray:
    """Worst residual per window: ``max |(e_pred - e_true) . n|`` or ``max |e_pred - e_true|``.

    Parameters
    ----------
    e_pred_mm, e_true_mm : ndarray, shape (N, 2)
        Predicted and actual following-error vectors (X, Y), mm.
    window : int
        Samples per window (windows that do not fill up are dropped).
    normal : ndarray, shape (N, 2), optional
        Unit path normal at each sample: the score is then the residual of the
        first-order contour error ``e . n``; without it the length of the
        residual vector (an upper bound).
    skip : int
        Leading samples left out (the feedback delays of a free run).

    Returns
    -------
    ndarray, shape (N // window,)
    """
    d = np.asarray(e_pred_mm, dtype=np.float64) - np.asarray(e_true_mm, dtype=np.float64)
    if d.ndim != 2 or d.shape[1] != 2:
        raise CalibrationError(f"following errors must have shape (N, 2), got {d.shape}")
    if normal is None:
        r = np.hypot(d[:, 0], d[:, 1])
    else:
        r = np.abs(np.sum(d * np.asarray(normal, dtype=np.float64), axis=1))
    r = r[skip:]
    m = r.size // window
    if m == 0:
        return np.empty(0)
    scores: np.ndarray = r[: m * window].reshape(m, window).max(axis=1)
    return scores


@dataclass(frozen=True)
class Calibration:
    """A calibrated margin, as stored on the model card under ``calibration``.

    Attributes
    ----------
    coverage : float
        Per-window coverage of ``margin_mm``.
    margin_mm : float
        Split-conformal quantile of the window scores, mm.
    n_calibration : int
        Number of calibration windows.
    window_s : float
        Window length, s.
    score : str
        What a window's score is.
    sources : tuple of str
        Where the calibration windows come from.
    scores_mm : tuple of float
        The sorted scores (rounded to 1 nm), for margins at other coverages.
    residual_rms_mm : float
        RMS of the per-sample residual over all windows, mm.
    """

    coverage: float
    margin_mm: float
    n_calibration: int
    window_s: float
    score: str
    sources: tuple[str, ...]
    scores_mm: tuple[float, ...]
    residual_rms_mm: float
    method: str = CALIBRATION_METHOD

    def to_dict(self) -> dict[str, Any]:
        """The card's ``calibration`` entry."""
        return {
            "method": self.method,
            "reference": "Angelopoulos and Bates, A Gentle Introduction to Conformal "
                         "Prediction (2021), split conformal",
            "coverage": self.coverage,
            "margin_mm": self.margin_mm,
            "n_calibration": self.n_calibration,
            "window_s": self.window_s,
            "score": self.score,
            "sources": list(self.sources),
            "residual_rms_mm": self.residual_rms_mm,
            "scores_mm": list(self.scores_mm),
        }


def calibrate(scores: Sequence[np.ndarray], *, coverage: float = DEFAULT_COVERAGE,
              window_s: float = DEFAULT_WINDOW_S, sources: Sequence[str] = (),
              residual_rms_mm: float = math.nan,
              score: str = SCORE) -> Calibration:
    """Pool the window scores of several calibration runs into a :class:`Calibration`.

    Raises
    ------
    CalibrationError
        Fewer windows than ``coverage`` needs (``ceil((n+1) coverage) > n``).
    """
    pooled = np.sort(np.concatenate([np.asarray(s, dtype=np.float64) for s in scores])
                     if scores else np.empty(0))
    q = conformal_quantile(pooled, coverage)
    if not math.isfinite(q):
        need = math.ceil(coverage / (1.0 - coverage))
        raise CalibrationError(
            f"{pooled.size} calibration windows are too few for coverage {coverage:g}: "
            f"need at least {need}")
    return Calibration(coverage=float(coverage), margin_mm=q, n_calibration=int(pooled.size),
                       window_s=float(window_s), score=score, sources=tuple(sources),
                       scores_mm=tuple(float(round(v, 6)) for v in pooled),
                       residual_rms_mm=float(residual_rms_mm))


def card_calibration(card: Mapping[str, Any]) -> dict[str, Any] | None:
    """The card's ``calibration`` entry, checked; ``None`` when the card has none.

    Raises
    ------
    ModelFileError
        The entry is there but malformed.
    """
    cal = card.get("calibration")
    if cal is None:
        return None
    if not isinstance(cal, Mapping):
        raise ModelFileError("must be an object", field="calibration")
    for key in ("coverage", "margin_mm", "n_calibration"):
        v = cal.get(key)
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) \
                or v < 0:
            raise ModelFileError("must be a finite number >= 0", field=f"calibration.{key}")
    return dict(cal)


def margin_at(card: Mapping[str, Any], coverage: float | None = None) -> tuple[float, float]:
    """Calibrated margin and its coverage from a card (``coverage=None``: the stored one).

    Returns
    -------
    (margin_mm, coverage)

    Raises
    ------
    CalibrationError
        The card has no calibration, or too few scores for ``coverage``.
    """
    cal = card_calibration(card)
    if cal is None:
        raise CalibrationError("the model card has no calibration")
    if coverage is None or coverage == cal["coverage"]:
        return float(cal["margin_mm"]), float(cal["coverage"])
    q = conformal_quantile(cal.get("scores_mm", []), coverage)
    if not math.isfinite(q):
        raise CalibrationError(
            f"the card's {cal['n_calibration']} calibration windows are too few for "
            f"coverage {coverage:g}")
    return q, float(coverage)


#: Below this commanded speed, mm/s, the motion has no direction: the whole residual
#: vector counts (a point-to-point error at a stop).
STANDSTILL_MM_S = 1.0


def motion_normal(vx_mm_s: np.ndarray, vy_mm_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit normal of the commanded motion (velocity demand rotated +90 deg), and moving mask.

    Returns
    -------
    normal : ndarray, shape (N, 2)
        ``(-vy, vx) / |v|`` where moving, 0 elsewhere.
    moving : ndarray of bool, shape (N,)
        ``|v| >= STANDSTILL_MM_S``.
    """
    speed = np.hypot(vx_mm_s, vy_mm_s)
    moving = speed >= STANDSTILL_MM_S
    inv = np.where(moving, 1.0 / np.maximum(speed, STANDSTILL_MM_S), 0.0)
    return np.column_stack([-vy_mm_s * inv, vx_mm_s * inv]), moving


@dataclass(frozen=True)
class TraceResidual:
    """The free-run residual of a model on a trace, per sample and per window.

    Attributes
    ----------
    contour_residual_mm : ndarray, shape (N,)
        ``|(e_pred - e) . n|`` while moving (``n`` the normal of the commanded
        motion: the residual of the first-order contour error), ``|e_pred - e|``
        at a standstill.
    window_scores_mm : ndarray, shape (N // window,)
        Worst ``contour_residual_mm`` per window.
    following_mse_mm2 : dict
        Free-run MSE of the following error per axis (``x``, ``y``), mm^2.
    following_max_mm : dict
        Largest absolute following-error residual per axis, mm.
    window : int
        Samples per window.
    """

    contour_residual_mm: np.ndarray
    window_scores_mm: np.ndarray
    following_mse_mm2: dict[str, float]
    following_max_mm: dict[str, float]
    window: int

    @property
    def rms_mm(self) -> float:
        """RMS of the contour residual, mm."""
        return float(np.sqrt(np.mean(self.contour_residual_mm**2)))


def trace_residual(model: Any, x_ref_mm: np.ndarray, y_ref_mm: np.ndarray, x_mm: np.ndarray,
                   y_mm: np.ndarray, sample_period_s: float, *,
                   window_s: float = DEFAULT_WINDOW_S, score_from: int = 0) -> TraceResidual:
    """Run ``model`` free on a recorded run and score its residual per window.

    Parameters
    ----------
    model : models.artifacts.MachineModel
        Anything with ``simulate(u_x_mm_s, u_y_mm_s) -> (ex_mm, ey_mm)``.
    x_ref_mm, y_ref_mm, x_mm, y_mm : ndarray, shape (N,)
        Commanded and measured positions, mm (the run starts at rest).
    sample_period_s : float
        Sample period, s.
    window_s : float
        Window length, s.
    score_from : int
        First sample scored (the model runs free from sample 0, so a held-out
        second half is scored with the history of the first).
    """
    ux, ex, uy, ey = axis_signals(x_ref_mm, y_ref_mm, x_mm, y_mm, sample_period_s)
    px, py = model.simulate(ux, uy)
    d = np.column_stack([px - ex, py - ey])[score_from:]
    normal, moving = motion_normal(ux[score_from:], uy[score_from:])
    residual = np.where(moving, np.abs(np.sum(d * normal, axis=1)), np.hypot(d[:, 0], d[:, 1]))
    window = max(1, int(round(window_s / sample_period_s)))
    m = residual.size // window
    scores = residual[: m * window].reshape(m, window).max(axis=1) if m else np.empty(0)
    return TraceResidual(
        contour_residual_mm=residual, window_scores_mm=scores,
        following_mse_mm2={"x": float(np.mean(d[:, 0] ** 2)), "y": float(np.mean(d[:, 1] ** 2))},
        following_max_mm={"x": float(np.abs(d[:, 0]).max()), "y": float(np.abs(d[:, 1]).max())},
        window=window)
