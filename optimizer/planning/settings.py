"""The planner's tuning constants, in one frozen dataclass.

Every number the heuristic planner (:mod:`optimizer.planning.pipeline`,
:mod:`optimizer.planning.retime`,
the grid of :mod:`optimizer.planning.baseline`) chooses rather than derives lives in
:class:`PlannerSettings`; each field's docstring
says what it bounds and why it has that value. Physics (limits, the sample period, the
model) is not here: it comes with the machine (:class:`optimizer.planning.limits.MachineLimits`)
and the model card. Every planning function takes ``settings`` (default
:data:`DEFAULT_SETTINGS`), so a caller can change one constant for one call without
touching module state.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["DEFAULT_SETTINGS", "PlannerSettings"]


@dataclass(frozen=True)
class PlannerSettings:
    """Tuning constants of the baseline grid, the first pass, the retime and the segment
    logic.

    Units are in the names (``_mm``, ``_s``, ``_mm_s``); unitless fields are factors or
    counts.
    """

    # -- the kinematic baseline (optimizer.planning.baseline) ----------------------------------
    grid_step_mm: float = 0.5
    """Largest spacing of the toppra grid (and of the first pass's feed cap), mm."""
    min_grid_intervals: int = 200
    """Smallest number of grid intervals per segment (short segments get a finer grid)."""
    toppra_time_scales: tuple[float, ...] = (1.0, 0.3, 0.1, 0.03)
    """Time units toppra is tried with, as multiples of ``L / (sqrt(2) v_max)``: the first
    makes the path speed O(1); toppra's feasibility tests have absolute tolerances, and
    under low limits (a 6 % override of the defaults) a path with near-cusps can come out
    "not controllable" at one scale and solve at a smaller one."""

    # -- limit check and repair ---------------------------------------------------
    limit_rtol: float = 1e-9
    """Relative slack of the finite-difference limit check: rounding only."""
    limit_repair_factor: float = 0.995
    """A sample over an axis limit by ``ratio`` gets its cap lowered to
    ``limit_repair_factor * ratio**(-1/p)`` times its feed (p = 1, 2, 3 for v, a, j):
    just below the limit, so one repair clears it."""
    min_feed_cap_mm_s: float = 1.0
    """Floor of the first pass's feed cap at the default limits, mm/s: a feature that
    needs less is reported, not crept towards."""
    min_feed_cap_per_v_max: float = 1e-3
    """... scaled with the smallest velocity limit when that is smaller (a feature that
    needs 1.4 mm/s at full limits needs less under a 6 % override)."""
    cap_slope_fraction: float = 0.5
    """The cap is entered and left at this fraction of the smallest axis acceleration
    (:func:`optimizer.planning.pipeline.sloped_cap`): steep enough to follow the cap, shallow
    enough that a repair does not make an acceleration pulse."""

    # -- the jerk filter --------------------------------------------------------------
    jerk_window_fractions: tuple[float, ...] = (1.0, 0.8, 0.6)
    """Widths of the moving average tried, as fractions of ``2 a_max / j_max`` (the
    width that bounds the jerk of any bang-bang profile); narrower follows small feed
    changes faster but breaks the jerk limit where the acceleration swings fully; below
    0.5 the repairs stall. Each segment gets the fastest."""

    # -- contour repairs -----------------------------------------------------------
    flag_spacing_mm: float = 2.0
    """Along a run of flagged samples the cap is lowered around one sample per this
    many mm (and the run's worst): a long run is repaired in one iteration."""
    contour_repair_exponent: float = 1.0
    """The cap goes to ``(target / e) ** exponent`` times the feed where the predicted
    error ``e`` exceeds the target: 1 is right for a servo lag (error proportional to
    the feed)."""
    contour_repair_min: float = 0.25
    """Smallest factor of one contour repair: a profile 10..20x over the target gets
    there in 2..3 cuts."""
    contour_repair_max: float = 0.95
    """Largest factor of one contour repair: every repair cuts at least 5 %."""
    stall_history: int = 6
    """Iterations before a pass that has not held may be declared stalled ..."""
    stall_recent: int = 4
    """... when the best predicted error of the last this many iterations ..."""
    stall_gain: float = 0.98
    """... is above this fraction of the best before them (slowing down no longer
    lowers the error: friction glitches the feed cannot remove)."""
    max_iterations: int = 40
    """Iterations of one first pass before a profile holds."""

    # -- refinement after a profile holds -------------------------------------------
    refine_iterations: int = 12
    """Refinement iterations after the first profile that holds: bounds the count as
    the path grows (somewhere along a longer path a raise still gains a little)."""
    refine_patience: int = 3
    """Refinement iterations in a row without progress that end it."""
    refine_min_gain: float = 1e-3
    """A refinement iteration is progress when it shortens the profile by this
    fraction (the last 0.1 % costs many iterations)."""
    raise_max: float = 1.25
    """Largest raise of the cap per refinement iteration."""
    raise_below: float = 0.995
    """A grid point's cap is raised only where its error (or limit ratio) is below
    this fraction of the bound."""
    error_memory_s: float = 0.03
    """How long after the feed changes the contour error still answers to it, s (the
    servo lag of the model, with room)."""

    # -- slow-motion probe and uniform override --------------------------------------
    probe_factors: tuple[float, ...] = (0.05, 0.1, 0.25)
    """Feed overrides of the slow-motion probe (what even slow motion achieves)."""
    probe_hopeless: float = 1.5
    """A pass still above this multiple of the target after ``probe_iterations`` asks
    the probe; a probe above it at every override ends the pass."""
    probe_iterations: int = 4
    """Iterations of a pass before it may ask the probe."""
    override_bisections: int = 6
    """Bisection steps (log factor) of the uniform override between a factor that
    holds and one that fails."""
    creep_iterations: int = 8
    """Contour repairs before a pass held after which it is run again with repairs
    aimed at ``creep_target_fraction`` of the target (it crept through a band of feeds
    where friction keeps the error up)."""
    creep_target_fraction: float = 0.5
    """Fraction of the target the restart after a creep aims its repairs at."""

    # -- segments --------------------------------------------------------------------
    corner_dwell_s: float = 0.02
    """Rest between the pieces of a segment split at a corner, s (the servo settles)."""

    # -- retime (optimizer.planning.retime) ---------------------------------------------------
    warp_span_s: float = 0.015
    """Half-width of the envelope of the room and of its smoothing, s: wide enough
    that the warp's own derivatives stay small against the limits."""
    warp_share: float = 0.9
    """Share of the room the first try of a round takes (the whole room breaks more
    places and ends slower)."""
    warp_cut: float = 0.5
    """Fraction of the warp taken back around a place that broke a limit or the
    tolerance."""
    warp_tries: int = 8
    """Tries per round (a round ends with the first that passes)."""
    warp_rounds: int = 4
    """Rounds, each from the last round's profile and its room."""
    warp_tight: float = 0.97
    """Samples within this fraction of a limit (or of the target) are not warped: the
    sampled jerk moves by a few percent when the samples shift."""
    warp_min_gain: float = 2e-3
    """Rounds stop when one shortens the profile by less than this fraction."""
    room_max: float = 4.0
    """Largest speed-up considered per round (the room is infinite at rest)."""
    cut_memory: int = 4
    """Where a try breaks the tolerance the warp is cut back over this many times
    ``error_memory_s`` before the place too."""

    def __post_init__(self) -> None:
        for name in ("limit_repair_factor", "raise_below", "warp_tight", "warp_share",
                     "contour_repair_max", "stall_gain"):
            value = getattr(self, name)
            if not 0.0 < value <= 1.0:
                raise ValueError(f"PlannerSettings.{name} must be in (0, 1], got {value!r}")
        if not self.jerk_window_fractions or not self.probe_factors \
                or not self.toppra_time_scales:
            raise ValueError("PlannerSettings: jerk_window_fractions, probe_factors and "
                             "toppra_time_scales must not be empty")


#: The settings every planning function uses unless given others.
DEFAULT_SETTINGS = PlannerSettings()
