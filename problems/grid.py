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
from .fields import UNIT_BOUNDS, Bounds, check_bounds, domain_points, grid_indices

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
    bounds
        The domain the lattice spans (default the unit square).
    blocked
        Moves ``(i, j, action)`` that enter or cross an obstacle (from :meth:`from_facts`); they
        are never feasible, and the cost to the goal is then the shortest path round them
        (Dijkstra) instead of the octile distance.
    """

    n: int = 11
    goal_cell: tuple[int, int] = (10, 10)
    step_cost: float = 1.0
    drill_cost: float = 3.0
    bounds: Bounds = UNIT_BOUNDS
    blocked: frozenset[tuple[int, int, str]] = frozenset()
    # Precomputed in __post_init__: (action, di, dj, cost) rows and the cost-to-goal table [n, n].
    _table: tuple[tuple[str, int, int, float], ...] = field(init=False, repr=False, compare=False)
    _ctg: tuple[tuple[float, ...], ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "n", check_int("n", self.n, minimum=2))
        object.__setattr__(self, "goal_cell", check_cell("goal_cell", self.goal_cell, self.n))
        for name in ("step_cost", "drill_cost"):
            value = check_float(name, getattr(self, name), minimum=0.0, strict_min=True)
            object.__setattr__(self, name, value)
        object.__setattr__(self, "bounds", check_bounds(self.bounds))
        object.__setattr__(self, "blocked", frozenset(self.blocked))
        table = tuple((a, *MOVES[a], self.cost(a)) for a in GRID_ACTIONS)
        if self.blocked:
            ctg = self._dijkstra(table)
        else:
            ctg = tuple(tuple(self._octile(i, j) for j in range(self.n)) for i in range(self.n))
        object.__setattr__(self, "_table", table)
        object.__setattr__(self, "_ctg", ctg)

    def _octile(self, i: int, j: int) -> float:
        di, dj = abs(self.goal_cell[0] - i), abs(self.goal_cell[1] - j)
        lo, hi = min(di, dj), max(di, dj)
        return (_SQRT2 * lo + (hi - lo)) * self.step_cost

    def _dijkstra(self, table: tuple) -> tuple[tuple[float, ...], ...]:
        """Cost to the goal of every cell over the unblocked moves (inf if cut off)."""
        import heapq

        n = self.n
        dist = [[math.inf] * n for _ in range(n)]
        gi, gj = self.goal_cell
        dist[gi][gj] = 0.0
        heap = [(0.0, gi, gj)]
        moves = [(a, di, dj, c) for a, di, dj, c in table if (di, dj) != (0, 0)]
        while heap:
            d, i, j = heapq.heappop(heap)
            if d > dist[i][j]:
                continue
            for action, di, dj, cost in moves:
                # the move (i - di, j - dj) --action--> (i, j), looked at from its start
                pi, pj = i - di, j - dj
                if 0 <= pi < n and 0 <= pj < n and (pi, pj, action) not in self.blocked:
                    nd = d + cost
                    if nd < dist[pi][pj]:
                        dist[pi][pj] = nd
                        heapq.heappush(heap, (nd, pi, pj))
        return tuple(tuple(row) for row in dist)

    @classmethod
    def from_facts(cls, facts: object) -> GridModel:
        """The grid model of a world: its lattice size, the goal's nearest cell, its costs, its
        domain, and the moves its obstacles block."""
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
        bounds = check_bounds(getattr(facts, "domain", UNIT_BOUNDS))
        obstacles = tuple(getattr(facts, "obstacles", ()))
        i, j = grid_indices(np.asarray(goal, dtype=float), (n, n), bounds)
        blocked = blocked_moves(n, bounds, obstacles) if obstacles else frozenset()
        return cls(
            n=n,
            goal_cell=(int(i), int(j)),
            step_cost=step_cost,
            drill_cost=drill_cost,
            bounds=bounds,
            blocked=blocked,
        )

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
        n, ctg, limit, blocked = self.n, self._ctg, budget_left + _TOL, self.blocked
        return tuple(
            action
            for action, di, dj, cost in self._table
            if 0 <= i + di < n
            and 0 <= j + dj < n
            and cost + ctg[i + di][j + dj] <= limit
            and (not blocked or (i, j, action) not in blocked)
        )

    def cell_of(self, x: np.ndarray) -> tuple[int, int]:
        """Nearest cell of point ``x`` [2] (clamped to the domain, ties round up)."""
        x = np.asarray(x, dtype=float)
        if x.shape != (2,) or not np.all(np.isfinite(x)):
            raise ProblemError(f"x must be a finite point [2], got {x!r}.")
        i, j = grid_indices(x, (self.n, self.n), self.bounds)
        return (int(i), int(j))

    def point_of(self, cell: tuple[int, int]) -> np.ndarray:
        """The point ``[i/(n-1), j/(n-1)]`` of an in-bounds cell (on the domain: its lattice
        point)."""
        i, j = check_cell("cell", cell, self.n)
        if self.bounds == UNIT_BOUNDS:
            return np.array([i, j], dtype=float) / (self.n - 1)
        (x0, x1), (y0, y1) = self.bounds
        return np.array([x0 + (i / (self.n - 1)) * (x1 - x0), y0 + (j / (self.n - 1)) * (y1 - y0)])


def blocked_moves(n: int, bounds: Bounds, obstacles: tuple) -> frozenset[tuple[int, int, str]]:
    """Moves ``(i, j, action)`` of the ``n x n`` lattice over ``bounds`` that cross an obstacle
    (a "wait" or "drill" in a cell inside one is blocked too)."""
    from .obstacles import first_crossing, inside_any

    pts = domain_points((n, n), bounds).reshape(n, n, 2)
    out: set[tuple[int, int, str]] = set()
    for i in range(n):
        for j in range(n):
            a = pts[i, j]
            if inside_any(a, obstacles) is not None:
                out.update((i, j, act) for act in GRID_ACTIONS)
                continue
            for action in GRID_ACTIONS:
                di, dj = MOVES[action]
                if (di, dj) == (0, 0) or not (0 <= i + di < n and 0 <= j + dj < n):
                    continue
                if first_crossing(a, pts[i + di, j + dj], obstacles) is not None:
                    out.add((i, j, action))
    return frozenset(out)
