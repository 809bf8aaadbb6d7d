"""What the parts of one GP-PTO plan report: :class:`PlanDiagnostics`, one typed record.

Every drill strategy and horizon of the pipeline (:mod:`aippms_opt.planners.gp_pto_pipeline`)
returns its plan with a :class:`PlanDiagnostics`: the optimiser's run (status, iterations,
objective history, term values), the start it came from and the drill counts, plus the parts a
strategy adds (:class:`SelectionDiagnostics` of the in-loop selection, :class:`RecedingDiagnostics`
of the receding horizon, :class:`GlobalStartDiagnostics` of the global start). The finish writes
it into ``Plan.info`` with :meth:`PlanDiagnostics.to_dict`, under the keys the plan info has
always had (a part that does not apply adds no key); :meth:`PlanDiagnostics.from_info` reads
them back, typed.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from aippms_opt.errors import PlannerError
from aippms_opt.optim.pto import PTOResult, PTOStatus

if TYPE_CHECKING:  # pragma: no cover
    import numpy as np

__all__ = [
    "PlanDiagnostics",
    "SelectionDiagnostics",
    "RecedingDiagnostics",
    "GlobalStartDiagnostics",
    "START_KEPT",
    "points",
]

#: The status of a plan that is a global-start candidate kept without descending from it.
START_KEPT = "start_kept"


@dataclass(frozen=True)
class SelectionDiagnostics:
    """The in-loop drill selection of a plan (``sensor_selection`` other than "perturbation").

    Attributes
    ----------
    sensor_selection : str
        ``"greedy"``, ``"relaxed"`` or ``"exact"``.
    rounds, changes, evaluations : int
        Selection rounds, the rounds whose drill change was kept, and the objective evaluations
        of the rounds.
    relaxed : mapping
        The last round's extras: ``relaxed_bound``, ``relaxed_trace``, ``relaxed_drills``,
        ``relaxed_points`` (``"relaxed"``) and ``exact`` (``"exact"``: whether it enumerated).
    """

    sensor_selection: str
    rounds: int = 0
    changes: int = 0
    evaluations: int = 0
    relaxed: Mapping[str, Any] = field(default_factory=dict)

    #: keys of a selection round's info kept in the plan's diagnostics
    EXTRAS = ("relaxed_bound", "relaxed_trace", "relaxed_drills", "relaxed_points", "exact")


@dataclass(frozen=True)
class RecedingDiagnostics:
    """The receding horizon of a plan: the detailed ``horizon`` steps, the tail's macro-step
    sizes and the optimised coarse states ``[horizon + len(tail) + 1, 2]``."""

    horizon: int
    tail: tuple[int, ...]
    coarse_trajectory: tuple[tuple[float, float], ...]


@dataclass(frozen=True)
class GlobalStartDiagnostics:
    """The global start of a plan: how many candidates were valued, the ones descended from
    with their start values (best first), the label of the kept one and its objective."""

    candidates: int
    descended: tuple[str, ...]
    start_values: tuple[float, ...]
    kept: str
    value: float


@dataclass(frozen=True)
class PlanDiagnostics:
    """What made one GP-PTO plan (one schema for every strategy and horizon).

    Attributes
    ----------
    start : str
        Where the optimisation started: ``"warm"`` (the rest of the last plan), ``"initial"``
        (the cold start) or a global-start candidate's label.
    status : str
        The optimiser's :class:`~aippms_opt.optim.PTOStatus` (the last run's), or
        :data:`START_KEPT` for a global-start candidate kept as it was.
    iterations : int
        Optimiser iterations of the plan (all runs of the selection rounds together).
    history : tuple of float
        The objective per iteration (iteration 0 the start).
    terms : mapping of str to float
        The objective's terms at the returned plan.
    drill_proposals, drills_accepted : int
        Drill proposals made and kept (the selection: rounds and kept changes).
    best_iteration : int or None
        Iteration of the returned plan (one optimiser run; None for the selection rounds).
    variance : tuple of float or None
        The variance term per iteration (one optimiser run).
    refine_evaluations : int or None
        Evaluations of the drill refinement (the perturbation strategy).
    selection, receding, global_start
        The parts' own records, or None where the part did not run.
    """

    start: str
    status: str
    iterations: int
    history: tuple[float, ...]
    terms: Mapping[str, float]
    drill_proposals: int = 0
    drills_accepted: int = 0
    best_iteration: int | None = None
    variance: tuple[float, ...] | None = None
    refine_evaluations: int | None = None
    selection: SelectionDiagnostics | None = None
    receding: RecedingDiagnostics | None = None
    global_start: GlobalStartDiagnostics | None = None

    def __post_init__(self) -> None:
        if self.status != START_KEPT:
            try:
                object.__setattr__(self, "status", PTOStatus(self.status))
            except ValueError:
                raise PlannerError(
                    f"PlanDiagnostics.status must be a PTOStatus or {START_KEPT!r}, got "
                    f"{self.status!r}."
                ) from None
        object.__setattr__(self, "history", tuple(float(v) for v in self.history))
        object.__setattr__(self, "terms", {k: float(v) for k, v in self.terms.items()})
        if self.variance is not None:
            object.__setattr__(self, "variance", tuple(float(v) for v in self.variance))

    @classmethod
    def from_result(
        cls,
        res: PTOResult,
        *,
        start: str,
        terms: Mapping[str, float] | None = None,
        **parts: Any,
    ) -> PlanDiagnostics:
        """The diagnostics of one optimiser run ``res`` (``terms``: the term values at the
        returned plan when they are not ``res.terms``); ``parts`` are further fields."""
        return cls(
            start=start,
            status=res.status,
            iterations=res.iterations,
            history=tuple(r.value for r in res.history),
            terms=dict(res.terms if terms is None else terms),
            best_iteration=res.best_iteration,
            variance=tuple(r.terms.get("variance", math.nan) for r in res.history),
            **parts,
        )

    def replace(self, **changes: Any) -> PlanDiagnostics:
        """These diagnostics with some fields changed (``dataclasses.replace``)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """The plan-info keys of these diagnostics (as ``Plan.info`` has always held them)."""
        out: dict[str, Any] = {"history": list(self.history)}
        if self.variance is not None:
            out["variance"] = list(self.variance)
        out["status"] = self.status
        out["iterations"] = self.iterations
        if self.best_iteration is not None:
            out["best_iteration"] = self.best_iteration
        out["terms"] = dict(self.terms)
        out["start"] = self.start
        if self.selection is not None:
            sel = self.selection
            out["sensor_selection"] = sel.sensor_selection
            out["selection_rounds"] = sel.rounds
            out["selection_changes"] = sel.changes
            out["selection_evaluations"] = sel.evaluations
        out["drill_proposals"] = self.drill_proposals
        out["drills_accepted"] = self.drills_accepted
        if self.refine_evaluations is not None:
            out["refine_evaluations"] = self.refine_evaluations
        if self.selection is not None:
            out.update(self.selection.relaxed)
        if self.receding is not None:
            rec = self.receding
            out["horizon"] = rec.horizon
            out["tail"] = list(rec.tail)
            out["coarse_trajectory"] = [list(p) for p in rec.coarse_trajectory]
        if self.global_start is not None:
            g = self.global_start
            out["global_start"] = {
                "candidates": g.candidates,
                "descended": list(g.descended),
                "start_values": list(g.start_values),
                "kept": g.kept,
                "value": g.value,
            }
        return out

    @classmethod
    def from_info(cls, info: Mapping[str, Any]) -> PlanDiagnostics:
        """The diagnostics a GP-PTO plan's ``info`` holds (the inverse of :meth:`to_dict`).

        Raises
        ------
        PlannerError
            When ``info`` is not a GP-PTO plan's (a key of the record is missing).
        """
        try:
            selection = receding = global_start = None
            if "sensor_selection" in info:
                selection = SelectionDiagnostics(
                    info["sensor_selection"],
                    info["selection_rounds"],
                    info["selection_changes"],
                    info["selection_evaluations"],
                    {k: info[k] for k in SelectionDiagnostics.EXTRAS if k in info},
                )
            if "horizon" in info:
                receding = RecedingDiagnostics(
                    info["horizon"],
                    tuple(info["tail"]),
                    tuple(tuple(p) for p in info["coarse_trajectory"]),
                )
            if "global_start" in info:
                g = info["global_start"]
                global_start = GlobalStartDiagnostics(
                    g["candidates"],
                    tuple(g["descended"]),
                    tuple(g["start_values"]),
                    g["kept"],
                    g["value"],
                )
            return cls(
                start=info["start"],
                status=info["status"],
                iterations=info["iterations"],
                history=tuple(info["history"]),
                terms=info["terms"],
                drill_proposals=info["drill_proposals"],
                drills_accepted=info["drills_accepted"],
                best_iteration=info.get("best_iteration"),
                variance=None if info.get("variance") is None else tuple(info["variance"]),
                refine_evaluations=info.get("refine_evaluations"),
                selection=selection,
                receding=receding,
                global_start=global_start,
            )
        except KeyError as exc:
            raise PlannerError(
                f"this plan info holds no GP-PTO diagnostics (no {exc.args[0]!r}); read it from a "
                "plan of gp-pto, gp-pto-offline or gp-pto-joint."
            ) from None


def points(x: Sequence[Sequence[float]] | np.ndarray) -> tuple[tuple[float, float], ...]:
    """States ``[k, 2]`` (an array or nested lists) as a tuple of ``(x, y)`` float pairs."""
    return tuple((float(p[0]), float(p[1])) for p in x)
