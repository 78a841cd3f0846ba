"""Constraints a plan must hold, as objects shared by the check, the retime and the NLP.

:class:`ContourBound` is the contour-error bound: the model predicts the contour error
``eps_c`` of a profile, and a plan holds the tolerance when ``|eps_c| <= tolerance -
margin`` at every sample, the margin covering the model's own prediction error
(:func:`models.margin.model_margin_mm`). The kinematic limits are
:class:`optimizer.planning.limits.MachineLimits`.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["ContourBound"]


@dataclass(frozen=True)
class ContourBound:
    """``|eps_c| <= tolerance_mm - margin_mm`` at every sample.

    Parameters
    ----------
    tolerance_mm : float
        The contour tolerance asked for, mm.
    margin_mm : float
        Kept inside it for the model's prediction error, mm.
    """

    tolerance_mm: float
    margin_mm: float = 0.0

    @property
    def target_mm(self) -> float:
        """The bound on the predicted |contour error|, mm (``<= 0``: nothing can hold)."""
        return self.tolerance_mm - self.margin_mm

    def holds(self, max_abs_contour_mm: float) -> bool:
        """Whether a predicted max |contour error| (mm) is within the bound."""
        return max_abs_contour_mm <= self.target_mm
