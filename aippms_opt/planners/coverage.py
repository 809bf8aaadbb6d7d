"""Coverage baselines (docs/method.md §4, "Coverage"): ``lawnmower`` and ``spiral``.

A data-free pattern chosen before the mission and executed open loop. On the first call to
:meth:`~CoveragePlanner.plan` the planner lists every pattern of its family that fits the budget
(:func:`~aippms_opt.planners.coverage_paths.coverage_paths`: both leg orientations, every leg
count and inset, round the obstacles, plus the direct path), resamples each to the affordable
number of steps ``T = floor((b - drills * drill_cost) / step_cost)`` at equal spacing (at most
``max_speed``; the last point is the goal), values each by the posterior variance the belief would
have after the readings along it (the same kernel and noise the belief has; with fixed
hyperparameters the posterior variance does not depend on the values read, so the choice needs no
data), and executes the best. Optionally ``drills`` of the points get the drill, placed greedily
by the summed variance at the lattice points (:mod:`aippms_opt.sensing`).

Every step costs ``step_cost`` (``+ drill_cost`` drilled), so the plan costs
``T step_cost + drills drill_cost <= b`` and leaves less than one step of energy unused.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from aippms_opt.errors import PlannerError
from aippms_opt.gp_integrated import IntegratedVarianceObjective
from aippms_opt.gp_objective import TraceObjective
from aippms_opt.kernels import SquaredExponential
from aippms_opt.planners.base import Plan, Planner, RoverState, check_rng, noise_variances
from aippms_opt.planners.coverage_paths import (
    CoveragePath,
    Routes,
    coverage_paths,
    crosses,
    direct_path,
    pattern_candidate,
    resample,
)
from aippms_opt.planners.grid_common import build_settings
from aippms_opt.problems.obstacles import path_length
from aippms_opt.sensing import DrillProblem, selection_trace
from aippms_opt.settings import Choice, Integer, Items, Number, setting, validate

if TYPE_CHECKING:  # pragma: no cover
    from aippms_opt.gp import GPBelief
    from aippms_opt.problems import WorldFacts

__all__ = [
    "CoverageSettings",
    "CoveragePlanner",
    "LawnmowerPlanner",
    "SpiralPlanner",
    "ScoredPath",
    "best_coverage",
    "noise_variances",
    "variance_score",
]

_TOL = 1e-9
COVERAGE_OBJECTIVES = ("integrated", "lattice")


@dataclass(frozen=True)
class CoverageSettings:
    """Settings of the coverage baselines.

    Attributes
    ----------
    axes : tuple of str
        Leg orientations tried: ``"x"`` (legs along x) and/or ``"y"`` (("x", "y"): both, so
        along the longer and the shorter side of any rectangle).
    insets : tuple of float
        Insets of the pattern tried, in units of the leg spacing (0: outer legs on the boundary,
        0.5: cell-centred, larger: a smaller pattern; docs/method.md §4).
    max_legs : int
        Most legs (lawnmower) or rings (spiral) tried (40).
    refine : int
        The best this many (orientation, leg count) pairs of the grid get their inset refined by
        a golden-section search within a quarter spacing of their best grid inset (2; 0: the
        grid only).
    variance_objective : str
        What a candidate is valued by: ``"integrated"`` (the posterior variance integrated over
        the domain in closed form, the default; squared-exponential beliefs) or ``"lattice"`` (the
        summed variance at the lattice points). A belief with another kernel is valued on the
        lattice.
    drills : int
        Drill readings to place on the chosen path (0); each costs ``drill_cost`` and shortens the
        path by the steps it pays for.
    """

    axes: tuple[str, ...] = setting(
        ("x", "y"),
        Items(
            Choice(("x", "y")), text="distinct values of ('x', 'y')", nonempty=True, distinct=True
        ),
    )
    insets: tuple[float, ...] = setting(
        (0.0, 0.25, 0.5, 0.75, 1.0, 1.5),
        Items(Number(0.0, 10.0), text="a non-empty tuple of numbers in [0, 10]", nonempty=True),
    )
    max_legs: int = setting(40, Integer(1))
    refine: int = setting(2, Integer(0))
    variance_objective: str = setting("integrated", Choice(COVERAGE_OBJECTIVES))
    drills: int = setting(0, Integer(0))

    def __post_init__(self) -> None:
        validate(self)


# ----------------------------------------------------------------------------------------------
# valuing candidates


def variance_score(
    facts: WorldFacts, belief: GPBelief, objective: str = "integrated"
) -> Callable[[np.ndarray, np.ndarray], float]:
    """A function ``score(points [T, 2], noise [T]) -> float``: the posterior variance after the
    readings, integrated over the domain (``"integrated"``, squared-exponential kernels; other
    kernels fall back to the lattice) or summed at the lattice points (``"lattice"``)."""
    if objective == "integrated" and isinstance(belief.kernel, SquaredExponential):
        iv = IntegratedVarianceObjective(belief, (facts.lower, facts.upper))
        return iv.value
    tr = TraceObjective(belief, facts.lattice)
    return tr.value


@dataclass(frozen=True, eq=False)
class ScoredPath:
    """A candidate path resampled to ``points [T, 2]`` and its variance score ``value``."""

    path: CoveragePath
    points: np.ndarray
    value: float


def _direct(
    facts: WorldFacts, x0: np.ndarray, goal: np.ndarray, routes: Routes | None = None
) -> CoveragePath | None:
    path = direct_path(x0, goal, facts, routes)
    if path is None:
        return None
    return CoveragePath("direct", 0, 0, 0.0, path, path_length(path))


def best_coverage(
    pattern: str,
    facts: WorldFacts,
    belief: GPBelief,
    x0: np.ndarray,
    n_steps: int,
    settings: CoverageSettings,
    *,
    score: Any = None,
) -> tuple[ScoredPath | None, list[ScoredPath]]:
    """Every candidate of ``pattern`` (and the direct path) that fits ``n_steps`` steps, scored;
    the best one first. ``(None, [])`` when not even the direct path fits."""
    goal = np.asarray(facts.goal, dtype=float)
    axes = tuple(0 if a == "x" else 1 for a in settings.axes)
    routes = Routes(facts)
    cands = coverage_paths(
        pattern,
        facts,
        x0,
        goal,
        n_steps,
        axes=axes,
        insets=settings.insets,
        max_legs=settings.max_legs,
        routes=routes,
    )
    direct = _direct(facts, x0, goal, routes)
    if direct is not None and direct.length <= n_steps * facts.max_speed * (1 - 1e-12):
        cands.insert(0, direct)
    if score is None:
        score = variance_score(facts, belief, settings.variance_objective)
    spec, _ = noise_variances(facts, belief)
    noise = np.full(n_steps, spec)
    scored = []
    for c in cands:
        pts = resample(c.path, n_steps)
        if facts.obstacles and crosses(x0, pts, facts.obstacles):
            continue  # a step cuts a corner into an obstacle: not this one
        scored.append(ScoredPath(c, pts, float(score(pts, noise))))
    if not scored:
        return None, []
    if settings.refine:
        scored += _refined(
            pattern, facts, x0, goal, n_steps, scored, settings.refine, score, noise, routes
        )
    best = min(range(len(scored)), key=lambda i: scored[i].value)  # first of equal values
    return scored[best], scored


_GOLDEN = (math.sqrt(5) - 1) / 2
_REFINE_STEPS = 8


def _refined(
    pattern: str,
    facts: WorldFacts,
    x0: np.ndarray,
    goal: np.ndarray,
    n_steps: int,
    scored: list[ScoredPath],
    count: int,
    score: Any,
    noise: np.ndarray,
    routes: Routes,
) -> list[ScoredPath]:
    """Golden-section refinement of the inset of the best ``count`` (axis, legs) pairs; an
    inset whose path does not fit scores +inf. Returns the refined candidates found."""
    reach = n_steps * facts.max_speed * (1 - 1e-12)
    best: dict[tuple[int, int], ScoredPath] = {}
    for c in scored:
        key = (c.path.axis, c.path.legs)
        if c.path.pattern != "direct" and (key not in best or c.value < best[key].value):
            best[key] = c
    out: list[ScoredPath] = []
    for c in sorted(best.values(), key=lambda c: c.value)[:count]:
        axis, legs = c.path.axis, c.path.legs

        def value(a: float, axis: int = axis, legs: int = legs) -> tuple[float, Any]:
            cand = pattern_candidate(pattern, facts, x0, goal, axis, legs, a, routes)
            if cand is None or cand.length > reach:
                return math.inf, None
            pts = resample(cand.path, n_steps)
            if facts.obstacles and crosses(x0, pts, facts.obstacles):
                return math.inf, None
            v = float(score(pts, noise))
            return v, ScoredPath(cand, pts, v)

        lo, hi = max(0.0, c.path.inset - 0.25), c.path.inset + 0.25
        m1, m2 = hi - _GOLDEN * (hi - lo), lo + _GOLDEN * (hi - lo)
        (v1, s1), (v2, s2) = value(m1), value(m2)
        for _ in range(_REFINE_STEPS):
            if v1 <= v2:
                hi, m2, v2, s2 = m2, m1, v1, s1
                m1 = hi - _GOLDEN * (hi - lo)
                v1, s1 = value(m1)
            else:
                lo, m1, v1, s1 = m1, m2, v2, s2
                m2 = lo + _GOLDEN * (hi - lo)
                v2, s2 = value(m2)
        found = s1 if v1 <= v2 else s2
        if found is not None:
            out.append(found)
    return out


def place_drills(
    facts: WorldFacts, belief: GPBelief, points: np.ndarray, count: int
) -> tuple[int, ...]:
    """``count`` drilled indices (1-based state indices) among ``points``, chosen greedily one at
    a time by the summed lattice variance (:func:`~aippms_opt.sensing.selection_trace`)."""
    if count <= 0:
        return ()
    spec, drill = noise_variances(facts, belief)
    problem = DrillProblem(
        points,
        facts.lattice,
        noise_var=spec,
        budget=len(points) * facts.step_cost + count * facts.drill_cost,
        belief=belief,
        drill_var=min(drill, spec),
        step_cost=facts.step_cost,
        drill_cost=facts.drill_cost,
    )
    chosen: tuple[int, ...] = ()
    for _ in range(min(count, len(points))):
        trials = [(*chosen, i) for i in range(len(points)) if i not in chosen]
        values = [selection_trace(problem, t) for t in trials]
        chosen = trials[int(np.argmin(values))]
    return tuple(sorted(i + 1 for i in chosen))


# ----------------------------------------------------------------------------------------------
# planners


class CoveragePlanner(Planner):
    """A coverage pattern chosen by the posterior variance before the mission, open loop.

    Parameters
    ----------
    settings
        A :class:`CoverageSettings` (default: both orientations, six insets, no drills).
    **overrides
        Individual settings, e.g. ``LawnmowerPlanner(drills=3)``.
    """

    name = "coverage"
    pattern = "lawnmower"
    open_loop = True

    def __init__(self, settings: CoverageSettings | None = None, **overrides: Any) -> None:
        self.settings: CoverageSettings = build_settings(CoverageSettings, settings, overrides)
        self._facts: WorldFacts | None = None

    def reset(self, facts: WorldFacts, rng: np.random.Generator) -> None:
        check_rng(rng)
        self._facts = facts
        self._done = False
        x0, goal = np.asarray(facts.start, dtype=float), np.asarray(facts.goal, dtype=float)
        if facts.obstacles and direct_path(x0, goal, facts) is None:
            raise PlannerError(
                f"{self.name}: the obstacles close every way from the start to the goal; move "
                "the start, the goal or the obstacles."
            )

    def _horizon(self, left: float) -> int:
        f = self._facts
        assert f is not None
        k = self.settings.drills
        return max(0, math.floor((left - k * f.drill_cost) / f.step_cost + _TOL))

    def plan(self, state: RoverState, belief: GPBelief) -> Plan:
        f = self._facts
        if f is None:
            raise PlannerError("call reset(facts, rng) before plan(); the planner has no world.")
        if self._done:
            return Plan((), open_loop=True, info={"reason": "pattern executed"})
        t0 = time.perf_counter()
        x0 = np.asarray(state.position, dtype=float)
        T = self._horizon(state.budget_left)
        best, scored = (None, []) if T < 1 else self._choose(belief, x0, T)
        if best is None:
            raise PlannerError(
                f"{self.name}: no path from {x0.tolist()} to the goal fits {T} steps of "
                f"{f.max_speed:g} (energy left {state.budget_left:g}); raise the budget or use "
                "fewer drills."
            )
        drills = place_drills(f, belief, best.points, self.settings.drills)
        x = np.vstack([x0[None], best.points])
        self._done = True
        info = {
            "trajectory": x.tolist(),
            "drills": list(drills),
            **best.path.describe(),
            "variance_score": best.value,
            "candidates": len(scored),
            "planned_cost": T * f.step_cost + len(drills) * f.drill_cost,
            "plan_time": time.perf_counter() - t0,
        }
        return Plan.from_trajectory(
            x,
            drills,
            step_cost=f.step_cost,
            drill_cost=f.drill_cost,
            open_loop=True,
            info=info,
        )

    def _choose(
        self, belief: GPBelief, x0: np.ndarray, T: int
    ) -> tuple[ScoredPath | None, list[ScoredPath]]:
        assert self._facts is not None
        return best_coverage(self.pattern, self._facts, belief, x0, T, self.settings)


class LawnmowerPlanner(CoveragePlanner):
    """The boustrophedon (``lawnmower``): parallel legs across the domain, the leg count,
    orientation and inset chosen by the posterior variance (docs/method.md §4)."""

    name = "lawnmower"
    pattern = "lawnmower"


class SpiralPlanner(CoveragePlanner):
    """A rectangular spiral (``spiral``) inwards from a corner, the ring count, first side and
    inset chosen by the posterior variance (docs/method.md §4)."""

    name = "spiral"
    pattern = "spiral"
