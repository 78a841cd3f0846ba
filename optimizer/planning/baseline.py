"""Kinematic time-optimal baseline: toppra under axis velocity and acceleration limits.

The path handed to toppra is the NURBS parametrized by normalized arc length
``sigma = s / L`` in [0, 1], with exact derivatives (no spline fit):

.. math::

    q(\\sigma) = C(u(\\sigma L)), \\quad
    q'(\\sigma) = L\\,t, \\quad q''(\\sigma) = L^2 \\kappa\\, n,

and time is rescaled by ``T0 = L / v_ref`` (``v_ref`` the largest axis
velocity limit times sqrt 2), so that ``sigma' = s_dot / v_ref <= 1``. Both
scalings keep toppra's numbers of order one: toppra clips feasible sets at
``sigma'^2 = 1e4`` (``MAXX``) and proposes a grid for unit-scale paths, so an
explicit grid in ``sigma`` is always passed. Results are scaled back to mm and s.

The time-optimal ``s_dot(s)`` on the grid is timed with constant tangential
acceleration between grid points (toppra's own ``ParametrizeConstAccel``
rule, via :func:`optimizer.planning.profile.profile_from_feed_table`) and sampled at
the command period. Acceleration jumps at grid points, so the axis jerk of
this profile is unbounded: toppra has no jerk limits (toppra issue #133).
It is a lower bound on the cycle time, not a profile for the machine; the
jerk-limited profiles come from the first pass (:mod:`optimizer.planning.pipeline`) and the
OCP (:mod:`optimizer.planning.ocp`).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np
import toppra
import toppra.algorithm
import toppra.constraint
from toppra.constraint.linear_constraint import LinearConstraint

from models.constants import COMMAND_PERIOD_S
from optimizer.errors import ProfileError
from optimizer.geometry.path import Path
from optimizer.planning.limits import MachineLimits
from optimizer.planning.profile import TimedProfile, profile_from_feed_table
from optimizer.planning.settings import DEFAULT_SETTINGS, PlannerSettings

__all__ = [
    "BaselineFailed",
    "KinematicBaseline",
    "PathDerivatives",
    "baseline_grid",
    "fast_time_optimal",
    "kinematic_baseline",
]

logger = logging.getLogger(__name__)


class BaselineFailed(RuntimeError):
    """toppra found no parameterization (uncontrollable or numerically failed)."""


@dataclass(frozen=True, eq=False)
class KinematicBaseline:
    """Time-optimal kinematic profile and the sets the NLP needs.

    Parameters
    ----------
    profile : TimedProfile
        Rest-to-rest time-optimal profile sampled at ``profile.sample_period_s``.
    cycle_time_s : float
        Its motion time (exact, before sampling), s.
    s_grid_mm : ndarray, shape (M,)
        Arc-length grid, mm (0 .. L).
    feed_mm_s : ndarray, shape (M,)
        Time-optimal path feed on the grid, mm/s (0 at both ends).
    max_velocity_mm_s : ndarray, shape (M,)
        Maximum velocity curve: the largest feed at which the limits can hold
        at each grid point (upper bound of toppra's feasible set), mm/s.
    controllable_mm_s : ndarray, shape (M,)
        Upper bound of the controllable set for stopping at the end: from
        any feed <= this at ``s_grid_mm[i]`` the rest of the path can still be
        followed to rest within the limits, mm/s. The NLP's terminal condition.
    feed_cap_mm_s : ndarray, shape (M,) or None
        The per-grid velocity cap this baseline was computed with.
    solve_time_s : float
        Wall-clock time of toppra, s.
    """

    profile: TimedProfile
    cycle_time_s: float
    s_grid_mm: np.ndarray
    feed_mm_s: np.ndarray
    max_velocity_mm_s: np.ndarray
    controllable_mm_s: np.ndarray
    feed_cap_mm_s: np.ndarray | None
    solve_time_s: float

    def feed_at(self, s_mm: np.ndarray) -> np.ndarray:
        """Time-optimal feed interpolated at ``s_mm`` (``v^2`` linear between grid points)."""
        feed: np.ndarray = np.sqrt(np.interp(s_mm, self.s_grid_mm, self.feed_mm_s**2))
        return feed

    def controllable_at(self, s_mm: np.ndarray) -> np.ndarray:
        """Upper bound of the controllable set at ``s_mm``, mm/s (``v^2`` interpolated)."""
        cap: np.ndarray = np.sqrt(np.interp(s_mm, self.s_grid_mm, self.controllable_mm_s**2))
        return cap


def baseline_grid(length_mm: float, step_mm: float = DEFAULT_SETTINGS.grid_step_mm,
                  min_intervals: int = DEFAULT_SETTINGS.min_grid_intervals) -> np.ndarray:
    """Uniform arc-length grid of a segment: ``max(min_intervals, L / step)`` intervals."""
    if not length_mm > 0:
        raise ProfileError(f"segment length must be > 0, got {length_mm!r}", field="length_mm")
    n = max(min_intervals, int(math.ceil(length_mm / step_mm)))
    return np.linspace(0.0, length_mm, n + 1)


# toppra ships no type information: its classes are Any to mypy (subclassing Any)
class _NurbsArcLengthPath(toppra.interpolator.AbstractGeometricPath):  # type: ignore[misc]
    """A NURBS as a toppra path in normalized arc length ``sigma`` in [0, 1]."""

    def __init__(self, curve: Path) -> None:
        self._curve = curve
        self._length = float(curve.length)

    @property
    def dof(self) -> int:
        return 2

    @property
    def path_interval(self) -> np.ndarray:
        return np.array([0.0, 1.0])

    def __call__(self, path_positions: Any, order: int = 0) -> np.ndarray:
        sig = np.asarray(path_positions, dtype=float)
        scalar = sig.ndim == 0
        s = np.clip(np.atleast_1d(sig) * self._length, 0.0, self._length)
        u = self._curve.arc_length.u_of_s(s)
        L = self._length
        if order == 0:
            out = np.asarray(self._curve(u), dtype=float)[:, :2]
        elif order == 1:
            out = L * np.asarray(self._curve.tangent(u), dtype=float)[:, :2]
        elif order == 2:
            # a zero-speed cusp has infinite curvature: a large finite value stops there
            kappa = np.nan_to_num(np.asarray(self._curve.curvature(u), dtype=float), nan=0.0,
                                  posinf=1e6, neginf=-1e6)
            out = L**2 * kappa[:, None] * np.asarray(self._curve.normal(u), dtype=float)[:, :2]
        else:
            raise ValueError(f"order {order} not supported (0, 1, 2)")
        return out[0] if scalar else out


# an untyped toppra base class again (Any to mypy)
class _PathVelocityCap(LinearConstraint):  # type: ignore[misc]
    """Per-grid-point bound ``sigma_dot <= cap[i]`` (toppra's ``xbound`` form)."""

    def __init__(self, sd_cap: np.ndarray, dof: int = 2) -> None:
        super().__init__()
        self.dof = dof
        self._x_cap = np.asarray(sd_cap, dtype=float) ** 2
        self._format_string = "    Path velocity cap (per grid point)\n"

    def compute_constraint_params(self, path: Any, gridpoints: np.ndarray) -> tuple[Any, ...]:
        if self._x_cap.size != len(gridpoints):
            raise ValueError("cap and grid sizes differ")
        xbound = np.column_stack([np.zeros_like(self._x_cap), self._x_cap])
        return None, None, None, None, None, None, xbound



def kinematic_baseline(
    curve: Path,
    limits: MachineLimits = MachineLimits(),  # noqa: B008  (frozen, immutable default)
    *,
    s_grid_mm: np.ndarray | None = None,
    grid_step_mm: float | None = None,
    feed_cap_mm_s: np.ndarray | None = None,
    sample_period_s: float = COMMAND_PERIOD_S,
    settings: PlannerSettings = DEFAULT_SETTINGS,
) -> KinematicBaseline:
    """Rest-to-rest time-optimal profile under axis velocity/acceleration limits.

    Parameters
    ----------
    curve : optimizer.geometry.path.Path
        2-D cutting segment.
    limits : MachineLimits
        Axis velocity and acceleration limits (jerk limits are ignored: toppra
        cannot impose them) and the optional tangential ``feed_max_mm_s``.
    s_grid_mm : ndarray, shape (M,), optional
        Arc-length grid from 0 to ``curve.length``; default :func:`baseline_grid`.
    grid_step_mm : float, optional
        Grid spacing when ``s_grid_mm`` is not given, mm; default
        ``settings.grid_step_mm`` (with at least ``settings.min_grid_intervals``).
    feed_cap_mm_s : ndarray, shape (M,), optional
        Extra per-grid-point upper bound on the path feed, mm/s, > 0 (the
        optimizer's first pass lowers it where the predicted contour error is
        too large).
    sample_period_s : float
        Sample period of the returned profile, s.

    Raises
    ------
    BaselineFailed
        toppra found no parameterization.
    """
    t0 = time.perf_counter()
    L = float(curve.length)
    step = settings.grid_step_mm if grid_step_mm is None else grid_step_mm
    grid = (baseline_grid(L, step, settings.min_grid_intervals) if s_grid_mm is None
            else np.asarray(s_grid_mm, float))
    if grid.ndim != 1 or grid.size < 2 or abs(grid[0]) > 1e-9 or abs(grid[-1] - L) > 1e-6 * L:
        raise ProfileError(f"s_grid_mm must run from 0 to the segment length {L:.6g} mm",
                           field="s_grid_mm")
    if np.any(np.diff(grid) <= 0):
        raise ProfileError("s_grid_mm must be strictly increasing", field="s_grid_mm")

    v_ax = np.array([limits.x.v_max_mm_s, limits.y.v_max_mm_s])
    a_ax = np.array([limits.x.a_max_mm_s2, limits.y.a_max_mm_s2])
    v_ref = float(v_ax.max()) * math.sqrt(2.0)
    sigma = grid / L
    sigma[0], sigma[-1] = 0.0, 1.0
    path = _NurbsArcLengthPath(curve)
    cap = np.full(grid.size, np.inf)
    if limits.feed_max_mm_s is not None:
        cap = np.minimum(cap, limits.feed_max_mm_s)
    if feed_cap_mm_s is not None:
        fc = np.asarray(feed_cap_mm_s, dtype=float)
        if fc.shape != grid.shape:
            raise ProfileError(
                f"feed_cap_mm_s has {fc.size} values, the grid has {grid.size}",
                field="feed_cap_mm_s",
            )
        if not np.all(fc > 0):
            raise ProfileError("feed_cap_mm_s must be > 0 everywhere", field="feed_cap_mm_s")
        cap = np.minimum(cap, fc)
    # sqrt(2) * v_max bounds the feed anyway (both axes at their limit).
    cap = np.minimum(cap, v_ref)

    for time_scale in settings.toppra_time_scales:
        # Time unit T0 (s): sigma = s / L, sigma_dot = s_dot * T0 / L, so one unit of
        # sigma_dot is `speed_unit` mm/s.
        T0 = time_scale * L / v_ref
        speed_unit = L / T0
        constraints: list[Any] = [
            toppra.constraint.JointVelocityConstraint(v_ax * T0),
            toppra.constraint.JointAccelerationConstraint(
                a_ax * T0**2,
                discretization_scheme=toppra.constraint.DiscretizationType.Interpolation,
            ),
        ]
        if np.any(cap < v_ref):
            constraints.append(_PathVelocityCap(cap / speed_unit))
        algo = toppra.algorithm.TOPPRA(constraints, path, gridpoints=sigma,
                                       solver_wrapper="seidel")
        _, sd, _, K = algo.compute_parameterization(0.0, 0.0, return_data=True)
        if sd is not None and np.all(np.isfinite(sd)):
            break
        logger.debug("toppra failed with time unit %.3g s (%s), retrying", T0,
                     algo.problem_data.return_code)
    if sd is None or np.any(~np.isfinite(sd)):
        raise BaselineFailed(f"toppra failed: {algo.problem_data.return_code}")
    X = algo.compute_feasible_sets()

    feed = np.maximum(np.asarray(sd, dtype=float), 0.0) * speed_unit
    feed[0] = feed[-1] = 0.0
    mvc = np.sqrt(np.maximum(np.asarray(X, dtype=float)[:, 1], 0.0)) * speed_unit
    ctrl = np.sqrt(np.maximum(np.asarray(K, dtype=float)[:, 1], 0.0)) * speed_unit
    # Exact motion time of the constant-acceleration timing between grid points.
    dv = feed[:-1] + feed[1:]
    cycle_time_s = float(np.sum(2.0 * np.diff(grid) / dv))
    profile = profile_from_feed_table(grid, feed, sample_period_s=sample_period_s)
    solve = time.perf_counter() - t0
    logger.debug("toppra baseline: L=%.1f mm, %d grid points, T=%.4f s, %.3f s",
                 L, grid.size, cycle_time_s, solve)
    return KinematicBaseline(
        profile=profile,
        cycle_time_s=cycle_time_s,
        s_grid_mm=grid,
        feed_mm_s=feed,
        max_velocity_mm_s=mvc,
        controllable_mm_s=ctrl,
        feed_cap_mm_s=None if feed_cap_mm_s is None else np.asarray(feed_cap_mm_s, float),
        solve_time_s=solve,
    )


# ---------------------------------------------------------------------------
# A fast re-solve for the optimizer's first pass
# ---------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class PathDerivatives:
    """``q'(s) = t`` and ``q''(s) = kappa n`` on an arc-length grid, for the fast re-solve."""

    s_grid_mm: np.ndarray
    d1: np.ndarray  # (M, 2), unitless
    d2: np.ndarray  # (M, 2), 1/mm

    @classmethod
    def of(cls, curve: Path, s_grid_mm: np.ndarray) -> PathDerivatives:
        u = curve.arc_length.u_of_s(np.asarray(s_grid_mm, dtype=float))
        g = curve.geometry(u)
        t = np.asarray(g.tangent, dtype=float)[:, :2]
        kappa = np.nan_to_num(np.asarray(g.curvature_1_mm, dtype=float), nan=0.0,
                              posinf=1e6, neginf=-1e6)
        n = np.asarray(g.normal, dtype=float)[:, :2]
        return cls(np.asarray(s_grid_mm, dtype=float), t, kappa[:, None] * n)


@numba.njit(cache=True)
def _accel_bounds(d1: np.ndarray, d2: np.ndarray, a: np.ndarray, x: float) -> tuple[float, float]:
    """Range of s_ddot allowed by the axis accelerations at s_dot^2 = x (lo > hi: none)."""
    lo, hi = -1e300, 1e300
    for j in range(d1.size):
        c = d1[j]
        r_lo = -a[j] - d2[j] * x
        r_hi = a[j] - d2[j] * x
        if abs(c) < 1e-12:
            if r_lo > 0.0 or r_hi < 0.0:
                return 1.0, -1.0
            continue
        if c > 0:
            lo = max(lo, r_lo / c)
            hi = min(hi, r_hi / c)
        else:
            lo = max(lo, r_hi / c)
            hi = min(hi, r_lo / c)
    return lo, hi


@numba.njit(cache=True)
def _fast_topp(s: np.ndarray, d1: np.ndarray, d2: np.ndarray, v: np.ndarray, a: np.ndarray,
               cap: np.ndarray) -> np.ndarray:
    m = s.size
    xmax = np.empty(m)
    for i in range(m):
        x = cap[i] * cap[i]
        for j in range(d1.shape[1]):
            if abs(d1[i, j]) > 1e-12:
                x = min(x, (v[j] / abs(d1[i, j])) ** 2)
        # largest x with a non-empty acceleration range (bisection; the set is an interval)
        lo, hi = _accel_bounds(d1[i], d2[i], a, x)
        if lo > hi:
            x_ok, x_bad = 0.0, x
            for _ in range(60):
                mid = 0.5 * (x_ok + x_bad)
                lo, hi = _accel_bounds(d1[i], d2[i], a, mid)
                if lo <= hi:
                    x_ok = mid
                else:
                    x_bad = mid
            x = x_ok
        xmax[i] = x
    # backward pass: controllable set for stopping at the end (collocation at s_i)
    K = np.empty(m)
    K[m - 1] = 0.0
    for i in range(m - 2, -1, -1):
        ds = s[i + 1] - s[i]
        x_hi = xmax[i]
        lo, hi = _accel_bounds(d1[i], d2[i], a, x_hi)
        if x_hi + 2.0 * ds * lo <= K[i + 1]:
            K[i] = x_hi
            continue
        x_ok, x_bad = 0.0, x_hi
        for _ in range(60):
            mid = 0.5 * (x_ok + x_bad)
            lo, hi = _accel_bounds(d1[i], d2[i], a, mid)
            if lo <= hi and mid + 2.0 * ds * lo <= K[i + 1]:
                x_ok = mid
            else:
                x_bad = mid
        K[i] = x_ok
    # forward pass: greedy largest acceleration inside the controllable set
    X = np.empty(m)
    X[0] = 0.0
    for i in range(m - 1):
        ds = s[i + 1] - s[i]
        lo, hi = _accel_bounds(d1[i], d2[i], a, X[i])
        X[i + 1] = min(K[i + 1], max(0.0, X[i] + 2.0 * ds * hi))
    return np.sqrt(np.maximum(X, 0.0))


def fast_time_optimal(
    derivs: PathDerivatives, limits: MachineLimits, feed_cap_mm_s: np.ndarray | None = None
) -> np.ndarray:
    """Time-optimal feed on ``derivs.s_grid_mm`` (mm/s), rest to rest, without toppra.

    The same reachability recursion as toppra for axis velocity and
    acceleration limits (backward controllable sets, then the greedy forward
    pass), with the constraints collocated at each grid point and each 1-D
    set found by bisection, compiled with numba: milliseconds instead of
    seconds, for the first pass that re-solves with a new feed cap many
    times. Agrees with :func:`kinematic_baseline` to the grid discretization.
    """
    s = derivs.s_grid_mm
    v = np.array([ax.v_max_mm_s for ax in limits.axes])
    a = np.array([ax.a_max_mm_s2 for ax in limits.axes])
    cap = np.full(s.size, 1e12) if feed_cap_mm_s is None else np.asarray(feed_cap_mm_s, float)
    if limits.feed_max_mm_s is not None:
        cap = np.minimum(cap, limits.feed_max_mm_s)
    feed = _fast_topp(s, np.ascontiguousarray(derivs.d1), np.ascontiguousarray(derivs.d2), v, a,
                      np.ascontiguousarray(cap, dtype=float))
    feed[0] = feed[-1] = 0.0
    return feed
