"""What the continuous planners do about obstacles (docs/method.md §1 world, obstacles).

* :func:`obstacle_term`: the :class:`~aippms_opt.optim.obstacle_terms.ObstacleTerm` of a world
  (weight: the boundary weight, margin ``max_speed / 2``), or None without obstacles; with the
  constrained descent (``descent="constrained"``) :func:`obstacle_constraints` instead: one hard
  constraint ``margin - d_o(x_t) <= 0`` per obstacle and state, linearised in the descent QP;
* :func:`route_controls`: the straight-line start of GP-PTO and Ergodic bent round the obstacles
  (the shortest path round them grown by a quarter step, walked at constant speed);
* :func:`guarded`: a plan whose steps cross an obstacle is replaced by the walk along that route
  (``info["fallback"] = "obstacle_route"``), so no planner asks the simulator for a refused step.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from aippms_opt.optim.constraints import ConstraintTerm
from aippms_opt.optim.obstacle_terms import ObstacleTerm
from aippms_opt.planners.base import Plan, Step
from aippms_opt.problems.obstacles import (
    first_crossing,
    inflated,
    inside_any,
    path_length,
    route_points,
    shortest_path,
)

__all__ = [
    "obstacle_term",
    "obstacle_constraints",
    "route",
    "route_controls",
    "guarded",
    "crossing_index",
]


def obstacle_term(facts: Any, c: float) -> ObstacleTerm | None:
    """The penalty of ``facts.obstacles`` (None when there are none)."""
    if not facts.obstacles:
        return None
    return ObstacleTerm(facts.obstacles, c=c, margin=0.5 * facts.max_speed)


def obstacle_constraints(facts: Any) -> tuple:
    """The obstacles as one :class:`~aippms_opt.optim.ConstraintTerm` (``()`` without any):
    ``margin - d_o(x_t) <= 0`` on the positions, margin a quarter step, exact Jacobian."""
    if not facts.obstacles:
        return ()
    obstacles, margin = tuple(facts.obstacles), 0.25 * facts.max_speed

    def g(S: np.ndarray) -> np.ndarray:
        return np.column_stack([margin - ob.signed_distance(S[:, :2])[0] for ob in obstacles])

    def jacobian(S: np.ndarray) -> np.ndarray:
        J = np.zeros((len(S), len(obstacles), S.shape[1]))
        for k, ob in enumerate(obstacles):
            J[:, k, :2] = -ob.signed_distance(S[:, :2])[1]
        return J

    return (ConstraintTerm(g, jacobian=jacobian, on="state", name="obstacles"),)


def route(x0: np.ndarray, goal: np.ndarray, facts: Any) -> np.ndarray:
    """Shortest path ``[m, 2]`` from ``x0`` to ``goal`` round the obstacles grown by a quarter step
    (round the obstacles themselves where the grown ones close the way)."""
    grown = tuple(inflated(ob, 0.25 * facts.max_speed) for ob in facts.obstacles)
    if inside_any(np.asarray(x0, dtype=float), grown) is None and inside_any(goal, grown) is None:
        path = shortest_path(x0, goal, grown, facts.domain)
        if path is not None:
            return path
    path = shortest_path(x0, goal, facts.obstacles, facts.domain)
    return np.array([x0, goal]) if path is None else path


def route_controls(x0: np.ndarray, goal: np.ndarray, T: int, facts: Any) -> np.ndarray:
    """Controls ``[T, 2]`` walking :func:`route` at constant speed (at most ``max_speed``)."""
    path = route(x0, goal, facts)
    step = min(facts.max_speed, path_length(path) / max(T, 1))
    pts = np.vstack([np.asarray(x0, dtype=float)[None], route_points(path, step, T)])
    return np.diff(pts, axis=0)


def crossing_index(x0: np.ndarray, plan: Plan, obstacles: tuple) -> int | None:
    """Index of the first step of ``plan`` whose segment enters an obstacle, or None."""
    prev = np.asarray(x0, dtype=float)
    for k, step in enumerate(plan.steps):
        if first_crossing(prev, step.position, obstacles) is not None:
            return k
        prev = step.position
    return None


def guarded(x0: np.ndarray, plan: Plan, facts: Any, budget_left: float) -> Plan:
    """``plan`` if none of its steps (the first one for a closed-loop plan) crosses an obstacle;
    otherwise the walk along :func:`route` to the goal at ``max_speed`` with the spectrometer, as
    far as ``budget_left`` pays (``info["fallback"] = "obstacle_route"``)."""
    if not facts.obstacles or not plan.steps:
        return plan
    checked = plan if plan.open_loop else Plan(plan.steps[:1], plan.open_loop, plan.info)
    if crossing_index(x0, checked, facts.obstacles) is None:
        return plan
    path = route(np.asarray(x0, dtype=float), np.asarray(facts.goal, dtype=float), facts)
    n = int(np.ceil(path_length(path) / facts.max_speed - 1e-9))
    n = min(n, int(np.floor(budget_left / facts.step_cost + 1e-9)))
    if n < 1:
        return Plan((), open_loop=plan.open_loop, info=dict(plan.info, fallback="obstacle_route"))
    pts = route_points(path, facts.max_speed, n)
    steps = tuple(Step(p, "spectrometer", facts.step_cost) for p in pts)
    if not plan.open_loop:
        steps = steps[:1]
    return Plan(steps, open_loop=plan.open_loop, info=dict(plan.info, fallback="obstacle_route"))
