"""What the grid planners (MCTS-DPW, Random) share: settings handling and grid steps.

Grid actions (:data:`aippms_opt.problems.GRID_ACTIONS`) become :class:`~aippms_opt.planners.Step` s:

* a move goes to the lattice point of the next cell and reads there with the spectrometer;
* ``"wait"`` stays at the current position and reads again with the spectrometer (cost 1);
* ``"drill"`` stays at the current position and reads with the drill (cost 3, no motion).

The jittered start (docs/method.md §1: about 0.003-0.05 from the corner, not on the lattice) is
treated as the cell nearest to it. A move's energy is its grid cost (1 or sqrt(2)) unless the
straight line from the actual position to the target point is longer than that cost allows at
``max_speed``; then the move costs ``distance / max_speed * step_cost`` (e.g. 1.05 instead of 1
for the first move east from a start at (0.003, 0.045)). Only the first move of an episode can be
stretched so, by at most a few hundredths, and the speed rule
``|dx| <= max_speed * cost / step_cost`` holds exactly for every step. Feasibility uses the
actual cost: an action is allowed only if ``cost + cost_to_goal(next cell) <= budget left``, so
the walk can always reach the goal cell.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np

from aippms_opt.errors import PlannerError, SettingsError
from aippms_opt.planners.base import Plan, Step
from aippms_opt.problems import MOVES, GridModel, WorldFacts
from aippms_opt.settings import flat_names
from aippms_opt.solvers import check_capabilities

__all__ = ["build_settings", "check_descent_solver", "GridStep", "GridWorld"]

S = TypeVar("S")
_TOL = 1e-9


def build_settings(cls: type[S], settings: S | None, overrides: dict[str, Any]) -> S:
    """``settings`` (or the defaults of ``cls``) with ``overrides`` applied; names are checked
    (a class with nested settings also takes theirs by their own names, see
    :func:`aippms_opt.settings.compose`)."""
    if settings is None:
        settings = cls()
    elif not isinstance(settings, cls):
        raise PlannerError(
            f"settings must be a {cls.__name__}, got {type(settings).__name__}; pass keyword "
            "overrides instead of a dict."
        )
    if not overrides:
        return settings
    valid = list(flat_names(cls))
    unknown = sorted(set(overrides) - set(valid))
    if unknown:
        raise SettingsError(
            f"unknown {cls.__name__} setting(s) {unknown}; valid settings are {valid}."
        )
    try:
        return dataclasses.replace(settings, **overrides)  # type: ignore[type-var]
    except TypeError as exc:  # a value of the wrong kind that the class did not check itself
        raise SettingsError(
            f"bad {cls.__name__} setting in {overrides!r}: {exc}; check the value types."
        ) from exc


@dataclass(frozen=True)
class GridStep:
    """A grid action resolved from an actual position: the step, the cell after it, the read cell.

    Attributes
    ----------
    action
        The grid action name.
    step
        The :class:`Step` to execute (position, sensor, actual cost).
    cell
        The rover's cell after the step.
    """

    action: str
    step: Step
    cell: tuple[int, int]


class GridWorld:
    """The grid model of one world plus the conversion of grid actions into steps.

    Parameters
    ----------
    facts
        The world's public facts.

    Raises
    ------
    PlannerError
        If a lattice move is longer than ``max_speed`` (lattice spacing ``1/(n-1)`` > max_speed,
        e.g. n < 11 at the default speed): grid moves would then break the speed limit. And if
        the budget cannot pay the cheapest lattice path from the start to the goal cell
        (:meth:`min_budget`; one cell per move, so at n = 51 the corner-to-corner path costs
        50 sqrt(2) = 70.7, not the 14.14 of n = 11), as the continuous planners' worlds refuse a
        budget below the straight-line distance.
    """

    def __init__(self, facts: WorldFacts) -> None:
        spacing = facts.scale / (facts.n - 1)  # the longer axis' spacing (1/(n-1) on the square)
        if spacing > facts.max_speed * (1 + 1e-9):
            raise PlannerError(
                f"grid planners move one lattice cell per step, but the lattice spacing "
                f"{spacing:.4g} (n = {facts.n}) exceeds the speed limit max_speed = "
                f"{facts.max_speed:g}; use n >= "
                f"{math.ceil(facts.scale / facts.max_speed) + 1} or a continuous planner."
            )
        self.facts = facts
        self.model = GridModel.from_facts(facts)
        self.n = facts.n
        self.lattice = np.asarray(facts.lattice, dtype=float)
        need = self.min_budget()
        if need > facts.budget + _TOL:
            start = np.asarray(facts.start, dtype=float)
            raise PlannerError(
                f"the goal is out of reach for a grid planner: the cheapest lattice path from the "
                f"start ({start[0]:.4f}, {start[1]:.4f}) to the goal cell {self.model.goal_cell} "
                f"costs {need:.2f} energy units at n = {self.n} (one cell of 1/{self.n - 1} per "
                f"move, 1 per straight and sqrt(2) per diagonal move), more than the budget "
                f"{facts.budget:g}. Raise the budget to at least {math.ceil(need * 100) / 100:g}, "
                "use a smaller n, or use a continuous planner (gp-pto, ergodic)."
            )

    def min_budget(self) -> float:
        """The least energy that takes the rover from the world's start to the goal cell on the
        lattice (the first move priced from the actual start, see the module docstring)."""
        start = np.asarray(self.facts.start, dtype=float)
        cell = self.model.cell_of(start)
        if cell == self.model.goal_cell:
            return 0.0
        best = math.inf
        for action in MOVES:
            if action in ("wait", "drill"):
                continue
            nxt = self.model.apply(cell, action)
            if self.model.in_bounds(nxt):
                gs = self.resolve(start, cell, action)
                best = min(best, gs.step.cost + self.model.cost_to_goal(gs.cell))
        return best

    def index(self, cell: tuple[int, int]) -> int:
        """Row of ``cell`` in ``facts.lattice`` (``i * n + j``)."""
        return cell[0] * self.n + cell[1]

    def move_cost(self, position: np.ndarray, target: np.ndarray, nominal: float) -> float:
        """``nominal`` unless reaching ``target`` from ``position`` needs more at ``max_speed``."""
        f = self.facts
        dist = float(np.linalg.norm(np.asarray(target) - position))
        if dist <= f.max_speed * nominal / f.step_cost * (1 + 1e-12):
            return nominal
        return dist / f.max_speed * f.step_cost

    def resolve(self, position: np.ndarray, cell: tuple[int, int], action: str) -> GridStep:
        """The step of ``action`` taken at ``position`` (in ``cell``)."""
        model = self.model
        if action == "drill":
            return GridStep(action, Step(position, "drill", model.cost(action)), cell)
        if action == "wait":
            return GridStep(action, Step(position, "spectrometer", model.cost(action)), cell)
        nxt = model.apply(cell, action)
        target = model.point_of(nxt)
        cost = self.move_cost(position, target, model.cost(action))
        return GridStep(action, Step(target, "spectrometer", cost), nxt)

    def feasible(
        self, position: np.ndarray, cell: tuple[int, int], budget_left: float
    ) -> list[GridStep]:
        """Resolved actions (in :data:`GRID_ACTIONS` order) that keep the goal reachable."""
        out = []
        for action in self.model.feasible_actions(cell, budget_left):
            gs = self.resolve(position, cell, action)
            if gs.step.cost + self.model.cost_to_goal(gs.cell) <= budget_left + _TOL:
                out.append(gs)
        return out

    def towards_goal(
        self, position: np.ndarray, cell: tuple[int, int], budget_left: float
    ) -> GridStep | None:
        """The first move of a shortest path to the goal if it fits ``budget_left``, else None.

        The fallback when the goal is out of reach (budget below the grid distance): the rover
        still heads for the goal as far as the energy allows.
        """
        gi, gj = self.model.goal_cell
        di, dj = int(np.sign(gi - cell[0])), int(np.sign(gj - cell[1]))
        if di == 0 and dj == 0:
            return None
        action = next(a for a, d in MOVES.items() if d == (di, dj) and a not in ("wait", "drill"))
        if (cell[0], cell[1], action) in self.model.blocked:
            return None  # an obstacle is in the way: stop rather than cross it
        gs = self.resolve(position, cell, action)
        return gs if gs.step.cost <= budget_left + _TOL else None

    def stop_or_head_home(
        self, position: np.ndarray, cell: tuple[int, int], budget_left: float
    ) -> Plan:
        """The plan when no action is feasible: stop in the goal cell, else head for the goal.

        Away from the goal this happens only when the budget is below the grid distance; the plan
        then takes the next shortest-path move if it is affordable and says
        ``info["goal_reachable"] = False`` (the episode record's ``goal_reached`` will be False).
        """
        if cell == self.model.goal_cell:
            return Plan((), info={"goal_reachable": True})
        fallback = self.towards_goal(position, cell, budget_left)
        if fallback is None:
            return Plan((), info={"goal_reachable": False})
        return Plan((fallback.step,), info={"action": fallback.action, "goal_reachable": False})


def check_descent_solver(descent: str, solver: str, domain: str = "penalty") -> None:
    """A constrained descent (``"constrained"``, ``"sqp"``) puts the rover's speed limit, a norm
    ball, into the descent QP (with ``domain="constraint"`` also linear rows): ``solver`` must
    take them (SettingsError naming the backends that do)."""
    if descent not in ("constrained", "sqp"):
        return
    kinds = {"soc", "linear"} if domain == "constraint" else {"soc"}
    try:
        check_capabilities(solver, kinds)
    except (ValueError, ImportError) as exc:
        raise SettingsError(f"descent={descent!r}: {exc}; pass -O solver=...") from exc
