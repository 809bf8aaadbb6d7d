"""The goal as a hard requirement: a guard that keeps the goal region within reach of every plan
(docs/method.md §1, the goal region).

An episode must end inside the goal region, the disc of radius ``goal_tolerance * scale`` round
the goal (0.05 of the domain's longer side, the evaluation's ``goal_tolerance``). The planners aim
for it (GP-PTO and Ergodic through a goal term, the grid and coverage planners through their
budget rules), but a soft term traded against variance can miss it. :class:`GoalGuard` makes it a
requirement, whatever the planner: the simulator passes every plan through :meth:`GoalGuard.guard`
(:func:`aippms_opt.simulate.run_episode`, ``goal_guard=True``), which

* keeps a step when the goal region stays within reach after it: a walk into it
  (:meth:`GoalGuard.walk`) from the step's end costs at most the energy left then;
* replaces a step that would put it out of reach by the walk from where the rover is (for an
  open-loop plan: the steps from that one on);
* finishes a plan that stops outside the goal region (an empty plan, or an open-loop plan whose
  last step ends outside it) with the walk into it, executed open-loop.

A step into an obstacle is left alone: the simulator refuses it and ends the episode with
``status = "obstacle_stop"`` naming the planner (a planner's fault is not hidden).

The walk moves with the spectrometer in steps of ``max_speed`` (the last one shorter) and pays
what the speed rule asks for the distance, ``step_cost`` per ``max_speed`` moved: the least
energy any planner spends on that distance (a grid planner's diagonal move too). It follows the
straight line to the goal, or with obstacles in the way the shortest path round them grown by a
margin (a quarter, a tenth or 0.03 of a step, or none; of the walks the energy pays, the one
with the fewest steps); a step that would cut a corner of the path into an obstacle stops at the
path's last vertex before it. Without obstacles the straight walk costs the least any planner
can spend on reaching the goal region, so the guard never changes an episode that ends there: a
step it replaces is one after which no planner could reach the goal region any more. With
obstacles the walk along the exact shortest path costs no more than that path's length, so the
same holds up to the difference between that path and a plan's own way round.

A world whose goal region no walk from the start reaches on the budget is refused before the
episode starts (:meth:`GoalGuard.check_world`). :class:`~aippms_opt.problems.RoverProblem`
already refuses a budget below the shortest path's steps and a world whose obstacles close the
way, and the walk along that path costs no more, so every world it accepts passes.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from aippms_opt.errors import ProblemError
from aippms_opt.planners.base import Plan, RoverState, Step
from aippms_opt.problems.obstacles import (
    first_crossing,
    inflated,
    inside_any,
    shortest_path,
)

__all__ = ["GoalGuard"]

_TOL = 1e-9
_ETOL = 1e-6  # energy: the walk ends a millionth of the radius inside the goal region
#: The margins, in steps of ``max_speed``, the walk keeps off the obstacles (the first that of
#: :func:`~aippms_opt.planners.obstacle_support.route`): a wide one cuts corners of the path
#: freely, a narrow one passes where a wide one closes the way.
_MARGINS = (0.25, 0.1, 0.03, 0.0)


@dataclass(frozen=True)
class GoalGuard:
    """The goal region of a world and the walk into it (module docstring).

    Parameters
    ----------
    facts
        The world's public facts (:class:`~aippms_opt.problems.WorldFacts`).
    tolerance
        The goal region's radius relative to the domain's longer side (the evaluation's
        ``goal_tolerance``, 0.05); in the domain's units it is ``tolerance * facts.scale``.
    """

    facts: Any
    tolerance: float = 0.05
    radius: float = field(init=False)
    _goal: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if not (isinstance(self.tolerance, (int, float)) and 0 < self.tolerance < math.inf):
            raise ProblemError(f"goal tolerance must be a number > 0, got {self.tolerance!r}.")
        # a hair inside the region, so that rounding never puts the walk's end just outside it
        object.__setattr__(self, "radius", self.tolerance * self.facts.scale * (1 - 1e-9))
        object.__setattr__(self, "_goal", np.asarray(self.facts.goal, dtype=float))

    # ----------------------------------------------------------------------------- queries
    def inside(self, p: np.ndarray) -> bool:
        """Whether ``p [2]`` lies inside the goal region."""
        return float(np.linalg.norm(np.asarray(p, dtype=float) - self._goal)) <= self.radius

    def cost(self, p: np.ndarray, walk: np.ndarray) -> float:
        """The energy of ``walk [k, 2]`` from ``p``: ``step_cost`` per ``max_speed`` moved."""
        moved = np.linalg.norm(
            np.diff(np.vstack([np.asarray(p, dtype=float), walk]), axis=0), axis=1
        )
        return float(moved.sum()) * self.facts.step_cost / self.facts.max_speed

    def walk(self, p: np.ndarray, energy: float | None = None) -> np.ndarray:
        """The walk ``[k, 2]`` from ``p`` into the goal region (``k = 0`` inside it): steps of at
        most ``max_speed``, none entering an obstacle; of the walks ``energy`` pays the one with
        the fewest steps, the cheapest when it pays none (or ``energy`` is None)."""
        walks = list(self._walks(np.asarray(p, dtype=float)))
        if not walks:
            return np.zeros((0, 2))
        paid = [w for w in walks if energy is not None and self.cost(p, w) <= energy + _ETOL]
        if paid:
            return min(paid, key=len)
        return min(walks, key=lambda w: self.cost(p, w))

    def energy_needed(self, p: np.ndarray) -> float:
        """The energy of the cheapest walk from ``p`` into the goal region (``inf``: none)."""
        p = np.asarray(p, dtype=float)
        return min((self.cost(p, w) for w in self._walks(p)), default=math.inf)

    def reachable(self, p: np.ndarray, energy: float) -> bool:
        """Whether a walk from ``p`` into the goal region costs at most ``energy``."""
        p = np.asarray(p, dtype=float)
        f = self.facts
        if self.inside(p):
            return True
        gap = float(np.linalg.norm(self._goal - p)) - self.radius
        if gap * f.step_cost / f.max_speed > energy + _ETOL:
            return False  # not even the straight line
        return any(self.cost(p, w) <= energy + _ETOL for w in self._walks(p))

    def _walks(self, p: np.ndarray) -> Iterator[np.ndarray]:
        """The walks from ``p`` into the goal region: the straight one when it meets no
        obstacle, otherwise those along the shortest paths round the obstacles grown by each of
        :data:`_MARGINS` times ``max_speed``, largest first (a margin whose grown obstacles hold
        ``p`` or the goal, or close the way, is skipped)."""
        if self.inside(p):
            yield np.zeros((0, 2))
            return
        f = self.facts
        if not f.obstacles or first_crossing(p, self._goal, f.obstacles) is None:
            yield self._walk_along(p, np.array([p, self._goal]))
            return
        for margin in _MARGINS:
            grown = tuple(inflated(ob, margin * f.max_speed) for ob in f.obstacles)
            if margin > 0 and (inside_any(p, grown) is not None or inside_any(self._goal, grown)
                               is not None):  # fmt: skip
                continue
            path = shortest_path(p, self._goal, grown, f.domain)
            if path is not None:
                yield self._walk_along(p, path)

    def _walk_along(self, p: np.ndarray, path: np.ndarray) -> np.ndarray:
        """The walk along the polyline ``path`` (from ``p`` to the goal) to just inside the goal
        region: steps of ``max_speed``, the last one shorter; a step that would cut a corner
        of the path into an obstacle stops at the path's last vertex before it."""
        obstacles, v = self.facts.obstacles, self.facts.max_speed
        cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
        deep = self.radius * (1 - 1e-6)  # where the walk ends: this far from the goal
        last = cum[-1] - cum[-2]
        end = cum[-1] - deep if last >= deep else cum[-1]  # the last leg ends at the goal
        out, pos, s = [], p, 0.0
        while s < end - _TOL * max(1.0, end):
            target = min(s + v * (1 - 1e-12), end)
            q = _point_at(path, cum, target)
            if obstacles and first_crossing(pos, q, obstacles) is not None:
                ahead = np.flatnonzero((cum > s + _TOL) & (cum <= target))
                target = float(cum[ahead[0]]) if len(ahead) else target
                for k in ahead[::-1]:
                    if first_crossing(pos, path[k], obstacles) is None:
                        target = float(cum[k])
                        break
                q = _point_at(path, cum, target)
            out.append(q)
            pos, s = q, target
        return np.array(out).reshape(-1, 2)

    def check_world(self, budget: float | None = None) -> None:
        """Refuse (:class:`~aippms_opt.errors.ProblemError`) a world whose goal region no walk
        from the start reaches on the budget."""
        f = self.facts
        budget = f.budget if budget is None else budget
        start = np.asarray(f.start, dtype=float)
        need = self.energy_needed(start)
        if need > budget + _ETOL:
            raise ProblemError(
                f"the goal region (within {self.tolerance * f.scale:g} of the goal "
                f"({self._goal[0]:g}, {self._goal[1]:g})) cannot be reached from the start "
                f"({start[0]:.4g}, {start[1]:.4g}) on the budget {budget:g}: the walk into it "
                f"round the obstacles costs {need:.4g} ({f.step_cost:g} per {f.max_speed:g} "
                "moved). Raise the budget or move the start, the goal or the obstacles."
            )

    # ------------------------------------------------------------------------------ guard
    def guard(self, state: RoverState, plan: Plan) -> Plan:
        """``plan`` with the goal region kept within reach (module docstring); the plan itself
        when it needs no change, or when the goal region is already out of reach."""
        left = state.budget_left
        pos = np.asarray(state.position, dtype=float)
        if not plan.steps:
            return plan if self.inside(pos) else self._finish(pos, left, (), plan, "stopped")
        f = self.facts
        steps = plan.steps if plan.open_loop else plan.steps[:1]
        spent = 0.0
        for k, step in enumerate(steps):
            after = left - spent - step.cost
            if after < -_ETOL:
                return plan  # overspending: the simulator ends the episode there
            nxt = np.clip(step.position, f.lower, f.upper)
            if f.obstacles and first_crossing(pos, nxt, f.obstacles) is not None:
                return plan  # a step into an obstacle: the simulator refuses it and says so
            if not self.reachable(nxt, after):
                if not plan.open_loop:
                    return self._replace(pos, left, plan)
                return self._finish(pos, left - spent, steps[:k], plan, "replaced")
            pos, spent = nxt, spent + step.cost
        if plan.open_loop and not self.inside(pos):
            return self._finish(pos, left - spent, steps, plan, "extended")
        return plan

    def _steps(self, p: np.ndarray, energy: float) -> tuple[Step, ...] | None:
        """The walk from ``p`` as spectrometer steps (``step_cost`` per ``max_speed`` moved),
        or None when ``energy`` does not pay it."""
        pts = self.walk(p, energy)
        if self.cost(p, pts) > energy + _ETOL:
            return None
        moved = np.linalg.norm(np.diff(np.vstack([p, pts]), axis=0), axis=1)
        costs = np.maximum(moved / self.facts.max_speed, 1e-12) * self.facts.step_cost
        return tuple(Step(q, "spectrometer", c) for q, c in zip(pts, costs.tolist(), strict=True))

    def _replace(self, pos: np.ndarray, left: float, plan: Plan) -> Plan:
        walk = self._steps(pos, left)
        if not walk:
            return plan
        return Plan(walk[:1], open_loop=False, info=dict(plan.info, goal_guard="replaced"))

    def _finish(
        self, pos: np.ndarray, energy: float, kept: tuple[Step, ...], plan: Plan, how: str
    ) -> Plan:
        walk = self._steps(pos, energy)
        if not walk:
            return plan
        return Plan(tuple(kept) + walk, open_loop=True, info=dict(plan.info, goal_guard=how))


def _point_at(path: np.ndarray, cum: np.ndarray, s: float) -> np.ndarray:
    """The point at arc length ``s`` along the polyline ``path`` (``cum``: its arc lengths)."""
    k = int(np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(path) - 2))
    seg = cum[k + 1] - cum[k]
    frac = 0.0 if seg <= 0 else min(max((s - cum[k]) / seg, 0.0), 1.0)
    return path[k] + frac * (path[k + 1] - path[k])
