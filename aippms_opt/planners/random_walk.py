"""The Random baseline (docs/method.md §4): uniform among the feasible grid actions.

At every step the rover picks uniformly among the grid actions (8 moves, wait, drill) that keep the
goal reachable within the budget left (:class:`~aippms_opt.planners.grid_common.GridWorld`). Since
the first move of a shortest path is always feasible while the goal is reachable, the walk ends in
the goal cell: the episode stops when no action is feasible, which happens only there (with less
than one unit of energy left). A world whose budget is too small for the lattice path from the start
is refused at ``reset`` (:class:`~aippms_opt.planners.grid_common.GridWorld`); handed a state with
too little energy left, the rover heads straight for the goal as far as it can and
``Plan.info["goal_reachable"]`` is False.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from aippms_opt.errors import PlannerError
from aippms_opt.planners.base import Plan, Planner, RoverState, check_rng
from aippms_opt.planners.grid_common import GridWorld, build_settings
from aippms_opt.settings import Flag, setting, validate

if TYPE_CHECKING:  # pragma: no cover
    from aippms_opt.gp import GPBelief
    from aippms_opt.problems import WorldFacts

__all__ = ["RandomSettings", "RandomPlanner"]


@dataclass(frozen=True)
class RandomSettings:
    """Settings of the Random baseline.

    Attributes
    ----------
    allow_drill
        Include "drill" among the choices (paper: True).
    allow_wait
        Include "wait" among the choices (paper: True).
    """

    allow_drill: bool = setting(True, Flag())
    allow_wait: bool = setting(True, Flag())

    def __post_init__(self) -> None:
        validate(self)


class RandomPlanner(Planner):
    """Uniformly random feasible grid actions; always reaches the goal when the budget allows.

    Parameters
    ----------
    settings
        A :class:`RandomSettings` (default: the paper's).
    **overrides
        Individual settings, e.g. ``RandomPlanner(allow_drill=False)``.
    """

    name = "random"

    def __init__(self, settings: RandomSettings | None = None, **overrides: object) -> None:
        self.settings = build_settings(RandomSettings, settings, overrides)
        self._grid: GridWorld | None = None
        self._rng: np.random.Generator | None = None

    def reset(self, facts: WorldFacts, rng: np.random.Generator) -> None:
        check_rng(rng)
        self._grid = GridWorld(facts)
        self._rng = rng

    def plan(self, state: RoverState, belief: GPBelief) -> Plan:
        if self._grid is None or self._rng is None:
            raise PlannerError("call reset(facts, rng) before plan(); the planner has no world.")
        grid = self._grid
        cell = grid.model.cell_of(state.position)
        options = [
            gs
            for gs in grid.feasible(state.position, cell, state.budget_left)
            if (self.settings.allow_drill or gs.action != "drill")
            and (self.settings.allow_wait or gs.action != "wait")
        ]
        if not options:
            return grid.stop_or_head_home(state.position, cell, state.budget_left)
        choice = options[int(self._rng.integers(len(options)))]
        return Plan(
            (choice.step,),
            info={"action": choice.action, "n_feasible": len(options), "goal_reachable": True},
        )
