"""Typed reports of the planners: what planned each piece of a segment, and the work done.

The planner of one cutting segment (:func:`optimizer.planning.pipeline.optimize_segment`)
returns, with its profile, a :class:`SegmentReport`: one :class:`PieceReport` per
rest-to-rest piece (a segment with interior corners has several), each with its
:class:`PlannerReport` (which algorithm's profile is the answer and why, with a
:class:`PlannerCode` as toppra's ``ParameterizationData`` carries a ``ReturnCode``).

The JSON form (``stages`` in ``RESULT.json`` and the service's answers) is
:meth:`SegmentReport.to_dict`: only the entries a run produced appear, under the keys
below, and :meth:`SegmentReport.from_dict` reads it back. For reading, a report also
answers ``report[key]`` and ``report.get(key)`` with the JSON values.

JSON keys of one piece (all optional)::

    toppra_solve_time_s, grid_points, samples_checked, jerk_limited_method,
    limit_pass_iterations, retime: {jerk_limited, contour: {rounds, checks,
    cycle_time_before_s}}, slow_motion_probe_mm: {override: mm},
    jerk_limited_predicted_max_mm, contour_constraint, creep_restart:
    {contour_repairs, crept_cycle_time_s, cycle_time_s}, contour_pass_iterations,
    first_pass_iterations, jerk_window_fraction, uniform_override,
    first_pass_cycle_time_s, planner: {planner, reason, solver, iterations, ...,
    passes: [{cycle_time_s, outcome, cpu_s, iterations, reason}, ...]}

and of the segment: the piece's keys (one piece) or ``pieces: [...]`` with an
aggregated ``planner: {planner, pieces_nlp, reason}``; then ``samples_checked`` (the
whole segment's), ``unretimed_pieces``, ``margin_source``, ``corners_mm`` and, for a
joined cutting run, ``paths_tried``.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

__all__ = [
    "CreepReport",
    "JoinedPlannerReport",
    "PASS_OUTCOMES",
    "PassReport",
    "PathTried",
    "PieceReport",
    "PlannerCode",
    "PlannerReport",
    "RetimeReport",
    "SegmentReport",
]


class PlannerCode(enum.Enum):
    """Why a piece's profile is the one it is (the value is the JSON ``reason`` prefix).

    ``NLP``: the OCP's profile (:mod:`optimizer.planning.ocp`) is the answer. The others leave
    the heuristic's (first pass + retime): ``ASKED_FOR`` (planner ``"heuristic"``),
    ``NO_WARM_START`` (the heuristic did not end ``ok``), ``NO_CASADI_EXPORT`` (the
    model's networks have no CasADi form), ``NLP_FAILED`` (the OCP ended without a
    profile), ``CHECK_FAILED`` (its profile fails the sample-by-sample check),
    ``NOT_FASTER`` (it did not beat its warm start).
    """

    NLP = "nlp"
    ASKED_FOR = "asked for"
    NO_WARM_START = "no warm start"
    NO_CASADI_EXPORT = "the NLP needs"
    NLP_FAILED = "the NLP "
    CHECK_FAILED = "the NLP's profile fails the check"
    NOT_FASTER = "the NLP did not beat its warm start"

    @classmethod
    def of_reason(cls, planner: str, reason: str | None) -> PlannerCode:
        """The code a JSON ``planner``/``reason`` pair was written for."""
        if planner == "nlp":
            return cls.NLP
        text = reason or ""
        for code in (cls.ASKED_FOR, cls.NO_WARM_START, cls.NO_CASADI_EXPORT,
                     cls.CHECK_FAILED, cls.NOT_FASTER):
            if text.startswith(code.value):
                return code
        return cls.NLP_FAILED


def _drop_none(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    return {k: v for k, v in pairs if v is not None}


@dataclass(frozen=True)
class PassReport:
    """One pass of the OCP over a piece.

    ``cycle_time_s`` is the pass's profile's (``None`` when the OCP returned none);
    ``outcome`` one of :data:`PASS_OUTCOMES`: ``"shorter"`` (it holds the check and is
    shorter than its warm start: the next pass starts from it), ``"failed"`` (no
    profile: solver failure or time limit), ``"check failed"`` (the pipeline's check
    refused it), ``"not faster"`` (it holds but is not shorter); ``cpu_s`` the CPU time
    of its solves, s; ``iterations`` the solver's over its windows; ``reason`` why it
    was refused (``None`` for ``"shorter"``).
    """

    cycle_time_s: float | None
    outcome: str
    cpu_s: float
    iterations: int
    reason: str | None = None

    def to_dict(self) -> dict[str, Any]:
        out = {"cycle_time_s": self.cycle_time_s, "outcome": self.outcome,
               "cpu_s": self.cpu_s, "iterations": self.iterations}
        if self.reason is not None:
            out["reason"] = self.reason
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> PassReport:
        ct, why = data.get("cycle_time_s"), data.get("reason")
        return cls(None if ct is None else float(ct), str(data["outcome"]),
                   float(data["cpu_s"]), int(data["iterations"]),
                   None if why is None else str(why))


#: Outcomes of one OCP pass (:attr:`PassReport.outcome`).
PASS_OUTCOMES = ("shorter", "failed", "check failed", "not faster")


@dataclass(frozen=True)
class PlannerReport:
    """What planned one piece.

    ``reason`` is the human-readable detail (``None`` for :attr:`PlannerCode.NLP`);
    the OCP's figures (``solver`` .. ``windows``, ``nlp_cycle_time_s``) are set only
    when it ran: IPOPT/fatrop iterations over all windows, whether every window
    converged, the largest dual infeasibility and constraint violation, CPU s of the
    solves and of building the solver, windows solved, and the OCP profile's cycle
    time; ``heuristic_cycle_time_s`` is the warm start's; ``solver_cpu_s`` the solver's
    CPU time, s, ``total`` and by part (``nlp_hess_l``, ``nlp_jac_g``, ``nlp_g``, ...),
    summed over the solves; ``windows_followed`` the windows whose solve failed and
    whose stretch follows the warm start's motion instead
    (:attr:`~optimizer.planning.ocp.OcpOptions.follows`; ``converged`` is then False);
    ``windows_guarded`` the windows near the path end whose solution was replaced by one
    with the no-reversal row (:attr:`~optimizer.planning.ocp.OcpOptions.guard_reversal`).

    When the OCP ran more than once (``OcpOptions.passes``; each pass warm-started from
    the last pass that held and was shorter), ``passes`` lists every pass
    (:class:`PassReport`); ``iterations``, ``cpu_s``, ``build_cpu_s``, ``windows`` and
    ``solver_cpu_s`` are then summed over the passes, while ``converged``, the
    infeasibility figures, ``windows_followed``, ``windows_guarded`` and
    ``nlp_cycle_time_s`` are those of the pass whose profile is the answer (the first
    pass's when none is).
    """

    code: PlannerCode
    reason: str | None = None
    heuristic_cycle_time_s: float | None = None
    solver: str | None = None
    iterations: int | None = None
    converged: bool | None = None
    max_dual_infeasibility: float | None = None
    max_constraint_violation: float | None = None
    cpu_s: float | None = None
    build_cpu_s: float | None = None
    windows: int | None = None
    nlp_cycle_time_s: float | None = None
    solver_cpu_s: dict[str, float] | None = None
    passes: tuple[PassReport, ...] | None = None
    windows_followed: int | None = None
    windows_guarded: int | None = None

    @property
    def planner(self) -> str:
        """``"nlp"`` or ``"heuristic"``."""
        return "nlp" if self.code is PlannerCode.NLP else "heuristic"

    def to_dict(self) -> dict[str, Any]:
        out = _drop_none([("heuristic_cycle_time_s", self.heuristic_cycle_time_s)])
        if self.solver is not None:
            out.update(solver=self.solver, iterations=self.iterations,
                       converged=self.converged,
                       max_dual_infeasibility=self.max_dual_infeasibility,
                       max_constraint_violation=self.max_constraint_violation,
                       cpu_s=self.cpu_s, build_cpu_s=self.build_cpu_s, windows=self.windows)
            if self.windows_followed is not None:
                out["windows_followed"] = self.windows_followed
            if self.windows_guarded is not None:
                out["windows_guarded"] = self.windows_guarded
            if self.solver_cpu_s is not None:
                out["solver_cpu_s"] = dict(self.solver_cpu_s)
        if self.nlp_cycle_time_s is not None:
            out["nlp_cycle_time_s"] = self.nlp_cycle_time_s
        if self.passes is not None:
            out["passes"] = [p.to_dict() for p in self.passes]
        out["planner"] = self.planner
        if self.code is not PlannerCode.NLP:
            out["reason"] = self.reason
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> PlannerReport:
        names = {f.name for f in fields(cls)} - {"code", "passes"}
        passes = data.get("passes")
        return cls(code=PlannerCode.of_reason(str(data.get("planner")), data.get("reason")),
                   passes=None if passes is None else tuple(
                       PassReport.from_dict(p) for p in passes),
                   **{k: v for k, v in data.items() if k in names})


@dataclass(frozen=True)
class JoinedPlannerReport:
    """What planned a segment of several pieces: ``"nlp"`` when the OCP planned every
    piece, how many it planned, and the distinct reasons of the others (``"; "``)."""

    planner: str
    pieces_nlp: int
    reason: str

    def to_dict(self) -> dict[str, Any]:
        return {"planner": self.planner, "pieces_nlp": self.pieces_nlp, "reason": self.reason}

    @classmethod
    def of(cls, reports: list[PlannerReport | None]) -> JoinedPlannerReport:
        """The aggregate of the pieces' reports (a piece without one counts as not NLP)."""
        nlp = sum(r is not None and r.code is PlannerCode.NLP for r in reports)
        reasons = sorted({str(None if r is None else r.reason) for r in reports
                          if r is None or r.code is not PlannerCode.NLP})
        return cls("nlp" if nlp == len(reports) else "heuristic", nlp, "; ".join(reasons))


@dataclass(frozen=True)
class RetimeReport:
    """One retime (:func:`optimizer.planning.retime.speed_up`): rounds that shortened the
    profile, checks made, and the input's cycle time, s."""

    rounds: int
    checks: int
    cycle_time_before_s: float

    def to_dict(self) -> dict[str, Any]:
        return {"rounds": self.rounds, "checks": self.checks,
                "cycle_time_before_s": self.cycle_time_before_s}


@dataclass(frozen=True)
class CreepReport:
    """The restart of a contour pass that crept: its contour repairs, its cycle time,
    and the restart's (``None``: the restart found no profile), s."""

    contour_repairs: int
    crept_cycle_time_s: float
    cycle_time_s: float | None

    def to_dict(self) -> dict[str, Any]:
        return {"contour_repairs": self.contour_repairs,
                "crept_cycle_time_s": self.crept_cycle_time_s, "cycle_time_s": self.cycle_time_s}


@dataclass(frozen=True)
class PathTried:
    """One fit of a joined cutting run that was tried: its path tolerance, mm, whether
    the fit was minimax, the plan's cycle time, s (``None``: not planned, ``status``
    says why), and status; with the NLP planner, ``nlp_cycle_time_s`` the NLP's answer
    on that fit where it planned it (the fits are compared by the heuristic's plans)."""

    path_tolerance_mm: float
    minimax: bool
    cycle_time_s: float | None
    status: str
    nlp_cycle_time_s: float | None = None

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"path_tolerance_mm": self.path_tolerance_mm,
                               "minimax": self.minimax, "cycle_time_s": self.cycle_time_s,
                               "status": self.status}
        if self.nlp_cycle_time_s is not None:
            out["nlp_cycle_time_s"] = self.nlp_cycle_time_s
        return out


class _JsonView:
    """Read access to a report's JSON form: ``report[key]``, ``report.get(key)``."""

    def to_dict(self) -> dict[str, Any]:
        raise NotImplementedError

    def __getitem__(self, key: str) -> Any:
        return self.to_dict()[key]

    def __contains__(self, key: object) -> bool:
        return key in self.to_dict()

    def get(self, key: str, default: Any = None) -> Any:
        return self.to_dict().get(key, default)


@dataclass(frozen=True)
class PieceReport(_JsonView):
    """The heuristic planner's work on one rest-to-rest piece (``None``: not reached).

    ``toppra_solve_time_s`` and ``grid_points``: the kinematic baseline;
    ``samples_checked``: samples of every check of this piece; ``jerk_limited_method``
    and ``limit_pass_iterations``: the limit-only first passes (one per filter width);
    ``retime_jerk_limited`` / ``retime_contour``: the retimes; ``slow_motion_probe_mm``:
    the predicted max error at each probed feed override; ``jerk_limited_predicted_max_mm``;
    ``contour_constraint`` (``"inactive"``: the jerk-limited profile holds);
    ``creep_restart``; ``contour_pass_iterations`` (one per width) and
    ``first_pass_iterations``, ``jerk_window_fraction`` of the chosen pass;
    ``uniform_override`` (the factor, when the answer is a slowed copy);
    ``first_pass_cycle_time_s``; ``planner``.
    """

    toppra_solve_time_s: float | None = None
    grid_points: int | None = None
    samples_checked: int | None = None
    jerk_limited_method: str | None = None
    limit_pass_iterations: tuple[int, ...] | None = None
    retime_jerk_limited: RetimeReport | None = None
    retime_contour: RetimeReport | None = None
    slow_motion_probe_mm: Mapping[str, float] | None = None
    jerk_limited_predicted_max_mm: float | None = None
    contour_constraint: str | None = None
    creep_restart: CreepReport | None = None
    contour_pass_iterations: tuple[int, ...] | None = None
    first_pass_iterations: int | None = None
    jerk_window_fraction: float | None = None
    uniform_override: float | None = None
    first_pass_cycle_time_s: float | None = None
    planner: PlannerReport | None = None

    def to_dict(self) -> dict[str, Any]:
        retime = _drop_none([
            ("jerk_limited", None if self.retime_jerk_limited is None
             else self.retime_jerk_limited.to_dict()),
            ("contour", None if self.retime_contour is None else self.retime_contour.to_dict())])
        return _drop_none([
            ("toppra_solve_time_s", self.toppra_solve_time_s),
            ("grid_points", self.grid_points),
            ("samples_checked", self.samples_checked),
            ("jerk_limited_method", self.jerk_limited_method),
            ("limit_pass_iterations", None if self.limit_pass_iterations is None
             else list(self.limit_pass_iterations)),
            ("retime", retime or None),
            ("slow_motion_probe_mm", None if self.slow_motion_probe_mm is None
             else dict(self.slow_motion_probe_mm)),
            ("jerk_limited_predicted_max_mm", self.jerk_limited_predicted_max_mm),
            ("contour_constraint", self.contour_constraint),
            ("creep_restart", None if self.creep_restart is None
             else self.creep_restart.to_dict()),
            ("contour_pass_iterations", None if self.contour_pass_iterations is None
             else list(self.contour_pass_iterations)),
            ("first_pass_iterations", self.first_pass_iterations),
            ("jerk_window_fraction", self.jerk_window_fraction),
            ("uniform_override", self.uniform_override),
            ("first_pass_cycle_time_s", self.first_pass_cycle_time_s),
            ("planner", None if self.planner is None else self.planner.to_dict()),
        ])

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> PieceReport:
        simple = {"toppra_solve_time_s", "grid_points", "samples_checked",
                  "jerk_limited_method", "jerk_limited_predicted_max_mm", "contour_constraint",
                  "first_pass_iterations", "jerk_window_fraction", "uniform_override",
                  "first_pass_cycle_time_s", "slow_motion_probe_mm"}
        kw: dict[str, Any] = {k: data[k] for k in simple if k in data}
        for k in ("limit_pass_iterations", "contour_pass_iterations"):
            if k in data:
                kw[k] = tuple(data[k])
        retime = data.get("retime") or {}
        if "jerk_limited" in retime:
            kw["retime_jerk_limited"] = RetimeReport(**retime["jerk_limited"])
        if "contour" in retime:
            kw["retime_contour"] = RetimeReport(**retime["contour"])
        if "creep_restart" in data:
            kw["creep_restart"] = CreepReport(**data["creep_restart"])
        if "planner" in data:
            kw["planner"] = PlannerReport.from_dict(data["planner"])
        return cls(**kw)


@dataclass(frozen=True)
class SegmentReport(_JsonView):
    """The planner's report on one segment.

    ``piece`` (a segment without interior corners) or ``pieces`` (one per rest-to-rest
    piece, with ``planner`` their aggregate); ``samples_checked`` the segment's whole
    work (its pieces' checks and the checks of the joined profile);
    ``unretimed_pieces`` the pieces put back to their profile before the retime (an
    error carried across a corner stop); ``margin_source`` ``"card"`` or ``"given"``;
    ``corners_mm`` the interior corners; ``paths_tried`` the fits of a joined run.
    """

    piece: PieceReport | None = None
    pieces: tuple[PieceReport, ...] | None = None
    planner: JoinedPlannerReport | None = None
    samples_checked: int | None = None
    unretimed_pieces: tuple[int, ...] | None = None
    margin_source: str | None = None
    corners_mm: tuple[float, ...] | None = None
    paths_tried: tuple[PathTried, ...] | None = None

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {} if self.piece is None else self.piece.to_dict()
        if self.pieces is not None:
            out["pieces"] = [p.to_dict() for p in self.pieces]
        if self.planner is not None:
            out["planner"] = self.planner.to_dict()
        out.update(_drop_none([
            ("samples_checked", self.samples_checked),
            ("unretimed_pieces", None if self.unretimed_pieces is None
             else list(self.unretimed_pieces)),
            ("margin_source", self.margin_source),
            ("corners_mm", None if self.corners_mm is None else list(self.corners_mm)),
            ("paths_tried", None if self.paths_tried is None
             else [p.to_dict() for p in self.paths_tried]),
        ]))
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> SegmentReport:
        own = {"pieces", "samples_checked", "unretimed_pieces", "margin_source", "corners_mm",
               "paths_tried"}
        kw: dict[str, Any] = {}
        if "pieces" in data:
            kw["pieces"] = tuple(PieceReport.from_dict(p) for p in data["pieces"])
            if "planner" in data:
                kw["planner"] = JoinedPlannerReport(**data["planner"])
        else:
            rest = {k: v for k, v in data.items() if k not in own}
            if rest:
                kw["piece"] = PieceReport.from_dict(rest)
        for k in ("samples_checked", "margin_source"):
            if k in data:
                kw[k] = data[k]
        for k in ("unretimed_pieces", "corners_mm"):
            if k in data:
                kw[k] = tuple(data[k])
        if "paths_tried" in data:
            kw["paths_tried"] = tuple(PathTried(**p) for p in data["paths_tried"])
        return cls(**kw)
