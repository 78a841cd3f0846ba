"""Proof on the machine twin: run a profile, measure the exact contour error.

This is the ground truth of every benchmark: the setpoints of a timed profile
go to the twin (:func:`models.twin.simulate_machine`), and the contour error is
the exact signed distance from each measured position to the path
(:func:`optimizer.planning.contour.actual_errors`: Newton projection seeded at the
reference parameter), not an estimate.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from models.traces import Trace
from optimizer.errors import ToolpathError
from optimizer.planning.contour import actual_errors
from optimizer.planning.profile import Setpoints, TimedProfile, axis_setpoints

__all__ = ["TwinCheck", "pick_segment", "run_identification", "verify_on_twin"]


@dataclass(frozen=True)
class TwinCheck:
    """A profile run on the twin.

    Attributes
    ----------
    contour_error_mm : ndarray, shape (N,)
        Exact signed contour error at each command sample, mm.
    following_error_mm : ndarray, shape (N, 2)
        Reference minus measured position, mm.
    trace : Trace
        The recorded run in the trace format.
    """

    contour_error_mm: np.ndarray
    following_error_mm: np.ndarray
    setpoints: Setpoints
    trace: Trace

    @property
    def max_contour_error_mm(self) -> float:
        return float(np.abs(self.contour_error_mm).max())

    @property
    def rms_contour_error_mm(self) -> float:
        return float(np.sqrt(np.mean(self.contour_error_mm**2)))

    def summary(self) -> dict[str, Any]:
        """The JSON summary printed by ``contourfeed simulate``."""
        fe = np.abs(self.following_error_mm).max(axis=0)
        return {
            "samples": int(self.contour_error_mm.size),
            "duration_s": float(self.trace.t_s[-1]),
            "max_contour_error_mm": self.max_contour_error_mm,
            "rms_contour_error_mm": self.rms_contour_error_mm,
            "max_following_error_mm": {"x": float(fe[0]), "y": float(fe[1])},
            "reached": self.setpoints.max_abs(),
        }


def pick_segment(program: Any, index: int, *, source: str | None = None) -> Any:
    """The curve of cutting segment ``index`` of ``program`` (clear error if absent)."""
    n = len(program.segments)
    if not 0 <= index < n:
        raise ToolpathError(
            f"segment {index} does not exist: the program has {n} cutting segment(s)",
            file=source,
            field="segment",
        )
    return program.segments[index].curve


def verify_on_twin(
    curve: Any, profile: TimedProfile, machine: Any = None, *, seed: int = 0
) -> TwinCheck:
    """Run ``profile`` along ``curve`` on the twin and measure the exact errors.

    Parameters
    ----------
    curve : optimizer.geometry.nurbs.Nurbs
    profile : TimedProfile
        Sampled at the twin's command period.
    machine : models.twin.MachineParams, optional
        Default: :meth:`MachineParams.default`.
    seed : int
        Seed of the twin's measurement noise.
    """
    from models.twin import MachineParams, simulate_machine

    machine = MachineParams.default() if machine is None else machine
    sp = axis_setpoints(curve, profile)
    run = simulate_machine(machine, sp.x_mm, sp.y_mm, seed=seed)
    errors = actual_errors(curve, profile, run.x_mm, run.y_mm, setpoints=sp)
    trace = Trace(
        t_s=sp.t_s, x_ref_mm=sp.x_mm, y_ref_mm=sp.y_mm, x_mm=run.x_mm, y_mm=run.y_mm
    )
    return TwinCheck(
        contour_error_mm=errors.contour_mm,
        following_error_mm=np.column_stack([errors.ex_mm, errors.ey_mm]),
        setpoints=sp,
        trace=trace,
    )


def run_identification(run: Any, machine: Any = None, *, seed: int = 0) -> Trace:
    """Record an identification run (from :func:`~optimizer.excitation.identification_run`)."""
    from models.twin import MachineParams, simulate_machine

    machine = MachineParams.default() if machine is None else machine
    sp = run.setpoints
    twin = simulate_machine(machine, sp.x_mm, sp.y_mm, seed=seed)
    return Trace(t_s=sp.t_s, x_ref_mm=sp.x_mm, y_ref_mm=sp.y_mm, x_mm=twin.x_mm, y_mm=twin.y_mm)
