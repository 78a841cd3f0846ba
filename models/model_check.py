r"""Does a model still fit the machine? The verdict of ``contourfeed check-model``.

The model runs free on a trace recorded on the machine (the identification
excitation or any normal program); its contour-error residual is scored per
window as in the card's calibration (:mod:`models.calibration`). If the
machine is still the one the calibration saw, each window exceeds the card's
margin with probability at most ``alpha = 1 - coverage`` (split-conformal
guarantee), so the count ``k`` of exceeding windows out of ``n`` is at most
Binomial(n, alpha). The model *does not fit* when ``k`` is above the
99.9 % quantile of that binomial (a one-sided test at level 0.001: a machine
that still fits is refused once in a thousand checks), or when the residual's
RMS is more than :data:`RMS_RATIO_LIMIT` times the calibration's (a change
that moves the typical error before it moves the worst windows).

A card without a calibration is checked against its validation figures:
``free_run_max_abs_error_mm`` as the margin and coverage 0.99.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from typing import Any

import numpy as np

from models.calibration import DEFAULT_WINDOW_S, card_calibration, trace_residual
from models.errors import TraceError

__all__ = ["FitVerdict", "ModelCheck", "RMS_RATIO_LIMIT", "check_model"]

#: The residual's RMS may grow this much over the calibration's before the model is refused.
RMS_RATIO_LIMIT = 2.0
#: Level of the binomial test on the count of windows over the margin.
TEST_LEVEL = 1e-3


class FitVerdict(Enum):
    """Whether the model fits the machine the trace was recorded on."""

    FITS = "fits"
    DOES_NOT_FIT = "does_not_fit"


@dataclass(frozen=True)
class ModelCheck:
    """A model checked against a trace (``contourfeed check-model``).

    Attributes
    ----------
    verdict : FitVerdict
    reason : str
        One line: why.
    margin_mm, coverage : float
        The card's calibrated margin and its per-window coverage.
    n_windows, n_exceeding : int
        Windows of the trace, and how many have a residual above the margin.
    allowed_exceeding : int
        Most exceeding windows a fitting machine shows (binomial 99.9 % quantile).
    worst_window_mm : float
        Largest window score, mm.
    rms_mm, calibration_rms_mm : float
        RMS of the contour residual on the trace, and in the calibration, mm.
    following_mse_mm2, following_max_mm : dict
        Free-run following-error residual per axis.
    trace_fingerprint, card_fingerprint : str or None
        Machine fingerprints of the trace and of the model's training trace.
    """

    verdict: FitVerdict
    reason: str
    margin_mm: float
    coverage: float
    n_windows: int
    n_exceeding: int
    allowed_exceeding: int
    worst_window_mm: float
    worst_window_at_s: float
    rms_mm: float
    calibration_rms_mm: float
    following_mse_mm2: dict[str, float]
    following_max_mm: dict[str, float]
    trace_fingerprint: str | None
    card_fingerprint: str | None

    @property
    def fits(self) -> bool:
        return self.verdict is FitVerdict.FITS

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (the CLI's and the REST route's answer)."""
        out = {k: getattr(self, k) for k in self.__dataclass_fields__}
        out["verdict"] = self.verdict.value
        out["fits"] = self.fits
        return out


def _binomial_upper(n: int, p: float, level: float) -> int:
    """Smallest k with P(Binomial(n, p) > k) <= level."""
    from scipy.stats import binom

    return int(binom.isf(level, n, p)) if n > 0 else 0


def check_model(model: Any, trace: Any, *, source: str | None = None) -> ModelCheck:
    """Run ``model`` free on ``trace`` and judge whether it still fits the machine.

    Raises
    ------
    TraceError
        The trace's period is not the model's, or it is shorter than a few windows.
    """
    card = getattr(model, "card", {}) or {}
    period = float(getattr(model, "sample_period_s", trace.sample_period_s))
    if abs(trace.sample_period_s - period) > 1e-6 * period:
        raise TraceError(
            f"the trace's sample period is {trace.sample_period_s * 1e6:.6g} us, the model "
            f"works at {period * 1e6:.6g} us: record the trace at the model's period",
            file=source, field="t_s")
    cal = card_calibration(card)
    if cal is not None:
        margin, coverage = float(cal["margin_mm"]), float(cal["coverage"])
        window_s = float(cal.get("window_s", DEFAULT_WINDOW_S))
        cal_rms = float(cal.get("residual_rms_mm", math.nan))
    else:
        axes = card.get("axes", {})
        worst = [axes.get(ax, {}).get("metrics", {}).get("free_run_max_abs_error_mm")
                 for ax in ("x", "y")]
        if any(w is None for w in worst):
            raise TraceError("the model card has neither a calibration nor validation "
                             "figures: nothing to check against")
        margin, coverage, window_s = math.hypot(*worst), 0.99, DEFAULT_WINDOW_S
        mse = [axes[ax]["metrics"].get("free_run_mse_mm2", math.nan) for ax in ("x", "y")]
        cal_rms = math.sqrt(float(np.nanmean(mse)))
    res = trace_residual(model, trace.x_ref_mm, trace.y_ref_mm, trace.x_mm, trace.y_mm,
                         trace.sample_period_s, window_s=window_s)
    n = int(res.window_scores_mm.size)
    if n < 20:
        raise TraceError(
            f"the trace holds {n} windows of {window_s:g} s, at least 20 are needed "
            f"({20 * window_s:g} s of motion)", file=source)
    k = int(np.count_nonzero(res.window_scores_mm > margin))
    allowed = _binomial_upper(n, 1.0 - coverage, TEST_LEVEL)
    ratio = res.rms_mm / cal_rms if cal_rms > 0 and math.isfinite(cal_rms) else 0.0
    j = int(np.argmax(res.window_scores_mm))
    worst_at = float(trace.t_s[0] + (j * res.window
                                     + np.argmax(res.contour_residual_mm[j * res.window:
                                                                         (j + 1) * res.window]))
                     * trace.sample_period_s)
    if k > allowed:
        verdict = FitVerdict.DOES_NOT_FIT
        reason = (f"{k} of {n} windows exceed the calibrated margin {margin * 1e3:.3g} um "
                  f"(a fitting machine shows at most {allowed} at coverage {coverage:g}); "
                  f"worst {res.window_scores_mm[j] * 1e3:.3g} um at t = {worst_at:.4g} s")
    elif ratio > RMS_RATIO_LIMIT:
        verdict = FitVerdict.DOES_NOT_FIT
        reason = (f"the residual's RMS is {ratio:.2f} times the calibration's "
                  f"({res.rms_mm * 1e3:.3g} um vs {cal_rms * 1e3:.3g} um; limit "
                  f"{RMS_RATIO_LIMIT:g}x)")
    else:
        verdict = FitVerdict.FITS
        reason = (f"{k} of {n} windows exceed the calibrated margin {margin * 1e3:.3g} um "
                  f"(at most {allowed} allowed at coverage {coverage:g}); residual RMS "
                  f"{ratio:.2f} x the calibration's")
    return ModelCheck(
        verdict=verdict, reason=reason, margin_mm=margin, coverage=coverage, n_windows=n,
        n_exceeding=k, allowed_exceeding=allowed,
        worst_window_mm=float(res.window_scores_mm[j]), worst_window_at_s=worst_at,
        rms_mm=res.rms_mm, calibration_rms_mm=cal_rms,
        following_mse_mm2=res.following_mse_mm2, following_max_mm=res.following_max_mm,
        trace_fingerprint=getattr(trace, "machine_fingerprint", None),
        card_fingerprint=(card.get("training_data") or {}).get("machine_fingerprint"))
