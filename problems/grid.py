"""The grid action model of the grid planners (MCTS-DPW, Random), docs/method.md §1.

The rover moves on the ``n x n`` lattice. Cells are ``(i, j)`` with the point
``(i/(n-1), j/(n-1))``: "E" is +x (i+1), "N" is +y (j+1). Costs: the 4 cardinal moves and "wait"
cost ``step_cost`` (1), the 4 diagonal moves ``sqrt(2) * step_cost``, "drill" ``drill_cost`` (3,
no motion). An action is feasible only if the goal stays reachable within the remaining budget along
the diagonal-first shortest path (octile distance; ``10 sqrt(2)`` from corner to corner on 11 x 11).

Invariant: if ``cost_to_goal(cell) <= budget_left``, the first move of a shortest path is feasible,
so a walk that only takes feasible actions can never get stranded away from the goal.

Grid moves and the continuous motion model agree when the lattice spacing ``1/(n-1)`` equals
``max_speed`` (n = 11, 0.1); on other lattices a grid move still costs one step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from aippms_opt.errors import ProblemError

from ._checks import check_cell, check_float, check_int
from .maps import nearest_cells

__all__ = ["GRID_ACTIONS", "MOVES", "GridModel"]

#: Every grid action, in a fixed order (planners iterate in this order).
GRID_ACTIONS: tuple[str, ...] = ("N", "S", "E", "W", "NE", "NW", "SE", "SW", "wait", "drill")

#: Cell offset (di, dj) of every action.
MOVES: dict[str, tuple[int, int]] = {
    "N": (0, 1),
    "S": (0, -1),
    "E": (1, 0),
    "W": (-1, 0),
    "NE": (1, 1),
    "NW": (-1, 1),
    "SE": (1, -1),
    "SW": (-1, -1),
    "wait": (0, 0),
    "drill": (0, 0),
}

_SQRT2 = math.sqrt(2.0)
_TOL = 1e-9


@dataclass(frozen=True)
class GridModel:
    """Costs, motion and feasibility of grid actions.

    Parameters
    ----------
    n
        Lattice size (>= 2).
    goal_cell
        The goal's cell, inside the lattice.
    step_cost, drill_cost
        Energy of a cardinal move or wait (> 0; diagonals cost sqrt(2) times it) and of a drill
        (> 0).
    """

    n: int = 11
    goal_cell: tuple[int, int] = (10, 10)
    step_cost: float = 1.0
    drill_cost: float = 3.0
    # Precomputed in __post_init__: (action, di, dj, cost) rows and the cost-to-goal table [n, n].
    _table: tuple[tuple[str, int, int, float], ...] = field(init=False, repr=False, compare=False)
    _ctg: tuple[tuple[float, ...], ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "n", check_int("n", self.n, minimum=2))
        object.__setattr__(self, "goal_cell", check_cell("goal_cell", self.goal_cell, self.n))
        for name in ("step_cost", "drill_cost"):
            value = check_float(name, getattr(self, name), minimum=0.0, strict_min=True)
            object.__setattr__(self, name, value)
        table = tuple((a, *MOVES[a], self.cost(a)) for a in GRID_ACTIONS)
        ctg = tuple(tuple(self._octile(i, j) for j in range(self.n)) for i in range(self.n))
        object.__setattr__(self, "_table", table)
        object.__setattr__(self, "_ctg", ctg)

    def _octile(self, i: int, j: int) -> float:
        di, dj = abs(self.goal_cell[0] - i), abs(self.goal_cell[1] - j)
        lo, hi = min(di, dj), max(di, dj)
        return (_SQRT2 * lo + (hi - lo)) * self.step_cost

    @classmethod
    def from_facts(cls, facts: object) -> GridModel:
        """The grid model of a world: its lattice size, the goal's nearest cell and its costs."""
        try:
            n, goal, step_cost, drill_cost = (
                facts.n,  # type: ignore[attr-defined]
                facts.goal,  # type: ignore[attr-defined]
                facts.step_cost,  # type: ignore[attr-defined]
                facts.drill_cost,  # type: ignore[attr-defined]
            )
        except AttributeError as exc:
            raise ProblemError(
                f"from_facts needs a WorldFacts, got {type(facts).__name__}."
            ) from exc
        i, j = nearest_cells(np.asarray(goal, dtype=float), n)
        return cls(n=n, goal_cell=(int(i), int(j)), step_cost=step_cost, drill_cost=drill_cost)

    def cost(self, action: str) -> float:
        """Energy of ``action``: cardinal/wait ``step_cost``, diagonal ``sqrt(2) step_cost``, drill
        ``drill_cost``."""
        if action not in MOVES:
            raise ProblemError(f"unknown grid action {action!r}; known actions are {GRID_ACTIONS}.")
        if action == "drill":
            return self.drill_cost
        di, dj = MOVES[action]
        return _SQRT2 * self.step_cost if di and dj else self.step_cost

    def apply(self, cell: tuple[int, int], action: str) -> tuple[int, int]:
        """The cell after ``action`` (may lie outside the lattice; check with :meth:`in_bounds`)."""
        if action not in MOVES:
            raise ProblemError(f"unknown grid action {action!r}; known actions are {GRID_ACTIONS}.")
        i, j = check_cell("cell", cell)
        di, dj = MOVES[action]
        return (i + di, j + dj)

    def in_bounds(self, cell: tuple[int, int]) -> bool:
        """Whether ``cell`` lies inside the ``n x n`` lattice."""
        i, j = check_cell("cell", cell)
        return 0 <= i < self.n and 0 <= j < self.n

    def cost_to_goal(self, cell: tuple[int, int]) -> float:
        """Cheapest energy from ``cell`` to the goal: ``sqrt(2) min(|di|, |dj|) + (max - min)``,
        times ``step_cost`` (diagonal moves first)."""
        i, j = check_cell("cell", cell, self.n)
        return self._ctg[i][j]

    def feasible_actions(self, cell: tuple[int, int], budget_left: float) -> tuple[str, ...]:
        """Actions that keep the goal reachable: the next cell is in the lattice and
        ``cost(a) + cost_to_goal(next) <= budget_left`` (up to 1e-9). Empty when none is."""
        i, j = check_cell("cell", cell, self.n)
        budget_left = check_float("budget_left", budget_left)
        n, ctg, limit = self.n, self._ctg, budget_left + _TOL
        return tuple(
            action
            for action, di, dj, cost in self._table
            if 0 <= i + di < n and 0 <= j + dj < n and cost + ctg[i + di][j + dj] <= limit
        )

    def cell_of(self, x: np.ndarray) -> tuple[int, int]:
        """Nearest cell of point ``x`` [2] (clamped to the domain, ties round up)."""
        x = np.asarray(x, dtype=float)
        if x.shape != (2,) or not np.all(np.isfinite(x)):
            raise ProblemError(f"x must be a finite point [2], got {x!r}.")
        i, j = nearest_cells(x, self.n)
        return (int(i), int(j))

    def point_of(self, cell: tuple[int, int]) -> np.ndarray:
        """The point ``[i/(n-1), j/(n-1)]`` of an in-bounds cell."""
        i, j = check_cell("cell", cell, self.n)
        return np.array([i, j], dtype=float) / (self.n - 1)
