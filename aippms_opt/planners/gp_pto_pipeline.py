"""GP-PTO's planning pipeline: one scaled problem per plan, then composable parts
(docs/method.md §3 and §6).

Every plan of :class:`~aippms_opt.planners.gp_pto.GPPTOPlanner` runs the same pipeline:

1. **The world's scaled problem**, built once (:func:`build_world` -> :class:`PlanWorld`): the
   position and energy left, the budget rule (:meth:`PlanWorld.horizon`), the optimiser settings
   with the descent metric scaled to the domain (:func:`scaled_pto`: ``1 / L^2`` on a domain ``L``
   times the unit square), the obstacles as a penalty term of the objective or as hard
   constraints of the constrained descent (:func:`obstacle_parts`, one decision), and the noise
   variances of the objective (:func:`noise_variances`). Every optimisation of a plan goes through
   :meth:`PlanWorld.optimize`, which always passes the scaled settings and the constraints, so no
   part can skip the domain scaling or leave the obstacles out.
2. **The initial plan** (:func:`start_plan`): the rest of the last plan (warm start,
   :func:`~aippms_opt.planners.budget.warm_start_plan`) or a cold start (:func:`cold_start`: the
   line to the goal with the strategy's initial drills, bent round the obstacles). With
   ``init="coverage"`` (:func:`uses_global_start`) that start is one candidate of the global
   start (:func:`plan_from_candidates`, :mod:`aippms_opt.planners.global_start`): with the
   straight line and the coverage patterns that fit, valued on the objective, the best
   ``init_keep`` run through parts 3-5 and the best plan kept.
3. **A horizon** (:mod:`aippms_opt.planners.gp_pto_receding`: ``FullHorizon`` or
   ``RecedingHorizon``) that runs
4. **a drill strategy** (:mod:`aippms_opt.planners.gp_pto_drills`: ``perturbation``, ``greedy``,
   ``relaxed``, ``exact``, one interface) around
5. **the optimiser step** (:class:`OptimiserStep`; today :func:`~aippms_opt.optim.optimize`,
   projection-based trajectory optimisation with the PTO settings);
6. **a final step** after optimisation (:func:`after_optimisation`) and **the finish**
   (:func:`finish_plan`: the cost check and the :class:`~aippms_opt.planners.base.Plan` with its
   diagnostics).

Extension points:

* where the initial plan comes from: :func:`cold_start`, :func:`start_plan` (warm or cold) and
  the candidate family of the global start (:func:`start_family`);
* the drill acceptance test of the perturbation strategy:
  ``PerturbationDrills.score`` / ``PerturbationDrills.accept`` in
  :mod:`~aippms_opt.planners.gp_pto_drills` (``drill_test``: the variance term must drop, as
  the authors' code, or the total objective);
* the optimiser step: :func:`optimiser_step` returns the :class:`OptimiserStep` of the settings
  (today always :func:`~aippms_opt.optim.optimize`);
* a final step after optimisation: :func:`after_optimisation` (today the identity);
* the noise variances the objective uses: :func:`~aippms_opt.planners.base.noise_variances`
  (the belief's learned spectrometer noise when it learns one, else the world's sensors').
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol, cast

import numpy as np

from aippms_opt.errors import PlannerError
from aippms_opt.optim import ObjectiveTerm, PTOSettings, SingleIntegrator, optimize
from aippms_opt.optim.constraints import ConstraintTerm
from aippms_opt.optim.pto import PTOResult
from aippms_opt.planners.base import Plan, RoverState, noise_variances
from aippms_opt.planners.budget import bend, gp_pto_horizon, initial_plan, warm_start_plan
from aippms_opt.planners.global_start import StartCandidate, choose_start, start_candidates
from aippms_opt.planners.gp_pto_diagnostics import (
    START_KEPT,
    GlobalStartDiagnostics,
    PlanDiagnostics,
)
from aippms_opt.planners.gp_pto_settings import GPPTOSettings
from aippms_opt.planners.obstacle_support import (
    obstacle_constraints,
    obstacle_term,
    route,
    route_controls,
)
from aippms_opt.problems.obstacles import path_length

if TYPE_CHECKING:  # pragma: no cover
    from aippms_opt.gp import GPBelief
    from aippms_opt.optim import Dynamics, GPIntegratedVarianceTerm, GPVarianceTerm, Objective
    from aippms_opt.problems import WorldFacts

__all__ = [
    "OptimiserStep",
    "PlanWorld",
    "PlanMemory",
    "PlanOutcome",
    "build_world",
    "scaled_pto",
    "obstacle_parts",
    "noise_variances",
    "variance_term",
    "optimiser_step",
    "start_plan",
    "cold_start",
    "uses_global_start",
    "start_family",
    "plan_from_candidates",
    "after_optimisation",
    "finish_plan",
]

_TOL = 1e-9


class OptimiserStep(Protocol):
    """The optimiser of a plan: :func:`~aippms_opt.optim.optimize`'s signature and result.

    Minimises ``objective`` over trajectories of ``dynamics`` from ``x0``, starting from the
    controls ``u``, under ``settings``; ``perturb`` is the drill strategy's hook between
    iterations (may be None), ``constraints`` the hard constraints of the constrained descent.
    """

    def __call__(
        self,
        dynamics: Dynamics,
        objective: Objective,
        x0: np.ndarray,
        u_init: np.ndarray,
        settings: PTOSettings,
        *,
        perturb: Any = None,
        constraints: Sequence[ConstraintTerm] = (),
    ) -> PTOResult: ...


def optimiser_step(settings: GPPTOSettings) -> OptimiserStep:
    """The optimiser step of ``settings`` (extension point; today
    :func:`~aippms_opt.optim.optimize`, projection-based trajectory optimisation)."""
    return optimize


def variance_term(objective: Objective) -> GPVarianceTerm | GPIntegratedVarianceTerm:
    """The plan objective's ``"variance"`` term, the one the drill strategies move drills in
    (the planner's ``build_objective`` names it so: the lattice or the integrated variance)."""
    return cast("GPVarianceTerm | GPIntegratedVarianceTerm", objective["variance"])


def scaled_pto(pto: PTOSettings, scale: float) -> PTOSettings:
    """``pto`` with the descent metric of a domain ``scale`` times the unit square (``1 /
    scale^2``), so the iterates are the unit square's, scaled; ``pto`` itself at scale 1."""
    if scale != 1.0:
        return dataclasses.replace(pto, Qn=pto.Qn / scale**2, Rn=pto.Rn / scale**2)
    return pto


def obstacle_parts(
    facts: WorldFacts, settings: GPPTOSettings
) -> tuple[ObjectiveTerm | None, tuple[ConstraintTerm, ...]]:
    """The obstacles of a plan: ``(penalty term, ())`` under the unconstrained descent,
    ``(None, hard constraints)`` under the constrained one (``(None, ())`` without obstacles).

    The penalty weighs like the boundary term of the unit square (``boundary_c / L^2``).
    """
    if settings.descent == "constrained":
        return None, tuple(obstacle_constraints(facts))
    return obstacle_term(facts, c=settings.boundary_c / facts.scale**2), ()


@dataclass(frozen=True)
class PlanWorld:
    """The world's scaled problem of one plan (built once by :func:`build_world`).

    Attributes
    ----------
    facts, belief, state
        The world's public facts, the belief and the rover's state at planning time.
    settings
        The planner's settings.
    x0, goal : array [2]
        The current position and the goal.
    left : float
        Energy left.
    dynamics : SingleIntegrator
        The rover's unit-step model.
    pto : PTOSettings
        The optimiser settings of the plan, descent metric scaled to the domain.
    constraints : tuple of ConstraintTerm
        The hard constraints of the constrained descent (the obstacles; empty otherwise).
    noise : (float, float)
        Spectrometer and drill noise variances (:func:`noise_variances`).
    objective : callable
        ``objective(drills) -> Objective``: the plan's objective with these drills (the
        planner's ``build_objective``); build it once per plan.
    step : OptimiserStep
        The optimiser.
    rng : numpy.random.Generator
        The planner's random source.
    reselect : bool
        Whether a selection round is due even if the plan's budget ends before one
        (``GPPTOSettings.reselect``: the belief's model moved since the last round).
    """

    facts: WorldFacts
    belief: GPBelief
    state: RoverState
    settings: GPPTOSettings
    x0: np.ndarray
    goal: np.ndarray
    left: float
    dynamics: SingleIntegrator
    pto: PTOSettings
    constraints: tuple[ConstraintTerm, ...]
    noise: tuple[float, float]
    objective: Callable[[tuple[int, ...]], Objective]
    step: OptimiserStep
    rng: np.random.Generator
    reselect: bool = False

    def horizon(self, n_drills: int) -> int:
        """Steps affordable with ``n_drills`` drills from the energy left."""
        return gp_pto_horizon(self.left, n_drills, self.facts.step_cost, self.facts.drill_cost)

    def cold(self) -> PlanWorld:
        """This world for a plan from a cold start: the optimiser settings of
        ``GPPTOSettings.pto(cold=True)`` (``first_evals`` and the coarse stage of
        ``descent="lbfgs"``; the same settings otherwise)."""
        return dataclasses.replace(
            self, pto=scaled_pto(self.settings.pto(cold=True), self.facts.scale)
        )

    @property
    def budget(self) -> int:
        """The plan's optimiser budget: evaluations under ``descent="lbfgs"``, else
        iterations."""
        return self.pto.max_evals if self.pto.descent == "lbfgs" else self.pto.max_iters

    def spent(self, result: PTOResult) -> int:
        """What an optimiser run took of :attr:`budget` (at least 1)."""
        used = result.evaluations if self.pto.descent == "lbfgs" else result.iterations
        return max(used, 1)

    def term_values(self, objective: Objective, x: np.ndarray, u: np.ndarray) -> dict[str, float]:
        """The terms of ``objective`` at the unit-step plan ``(x, u)`` as the plan's optimiser
        sees them (here the objective's own; the receding horizon's coarse view overrides it)."""
        return objective.term_values(x, u)

    def value(self, objective: Objective, x: np.ndarray, u: np.ndarray) -> float:
        """The sum of :meth:`term_values` (what the drill strategies compare)."""
        return objective.value(x, u)

    def optimize(
        self,
        objective: Objective,
        u: np.ndarray,
        *,
        max_iters: int | None = None,
        budget: int | None = None,
        perturb: Any = None,
        dynamics: Dynamics | None = None,
    ) -> PTOResult:
        """Run the optimiser step from ``u`` with the plan's scaled settings and constraints
        (``max_iters`` overrides the plan's iteration cap, ``budget`` its :attr:`budget`,
        ``dynamics`` the unit-step model)."""
        pto = self.pto
        if budget is not None and pto.descent == "lbfgs":
            pto = dataclasses.replace(pto, max_iters=budget, max_evals=budget)
        elif budget is not None:
            max_iters = budget
        if max_iters is not None:
            pto = dataclasses.replace(pto, max_iters=max_iters)
        return self.step(
            self.dynamics if dynamics is None else dynamics,
            objective,
            self.x0,
            u,
            pto,
            perturb=perturb,
            constraints=self.constraints,
        )


def build_world(
    facts: WorldFacts,
    belief: GPBelief,
    state: RoverState,
    settings: GPPTOSettings,
    *,
    dynamics: SingleIntegrator,
    objective: Callable[[tuple[int, ...]], Objective],
    rng: np.random.Generator,
) -> PlanWorld:
    """The scaled problem of one plan (module docstring, part 1)."""
    return PlanWorld(
        facts=facts,
        belief=belief,
        state=state,
        settings=settings,
        x0=np.asarray(state.position, dtype=float),
        goal=np.asarray(facts.goal, dtype=float),
        left=state.budget_left,
        dynamics=dynamics,
        pto=scaled_pto(settings.pto(), facts.scale),
        constraints=obstacle_parts(facts, settings)[1],
        noise=noise_variances(facts, belief),
        objective=objective,
        step=optimiser_step(settings),
        rng=rng,
    )


@dataclass
class PlanMemory:
    """What a planner keeps from its last plan: controls, drills, the step it was made at."""

    u: np.ndarray | None = None
    drills: tuple[int, ...] = ()
    last_step: int = -1
    done: bool = False
    #: the planning belief's model at the last selection round
    #: (:func:`~aippms_opt.planners.gp_pto_drills.belief_model`)
    model: tuple[float, float] | None = None

    def can_warm_start(self, settings: GPPTOSettings, step: int) -> bool:
        """Whether the plan made one step ago can warm-start this one."""
        return (
            settings.warm_start
            and self.u is not None
            and step == self.last_step + 1
            and len(self.u) >= 2
        )


@dataclass(frozen=True)
class PlanOutcome:
    """An optimised plan on unit steps: states ``x [T+1, 2]``, controls ``u [T, 2]``, drilled
    states (1..T) and the diagnostics of the parts that made it
    (:class:`~aippms_opt.planners.gp_pto_diagnostics.PlanDiagnostics`)."""

    x: np.ndarray
    u: np.ndarray
    drills: tuple[int, ...]
    diagnostics: PlanDiagnostics


def cold_start(
    world: PlanWorld, fractions: tuple[float, ...], *, route_obstacles: bool = True
) -> tuple[np.ndarray, tuple[int, ...]]:
    """The initial plan without a last plan (extension point): the constant-speed line to the
    goal with drills at ``fractions`` of it (:func:`~aippms_opt.planners.budget.initial_plan`);
    with obstacles (and ``route_obstacles``) fewer drills until the detour round them fits, and
    the line bent round them. Under ``descent="lbfgs"`` the line is slightly bent
    (:func:`bend`)."""
    f, x0, goal = world.facts, world.x0, world.goal
    while True:
        u, drills = initial_plan(
            x0,
            goal,
            world.left,
            fractions,
            step_cost=f.step_cost,
            drill_cost=f.drill_cost,
            max_speed=f.max_speed,
        )
        if not route_obstacles or not f.obstacles or len(u) == 0:
            return (bend(u) if world.settings.descent == "lbfgs" else u), drills
        # round the obstacles: fewer drills until the detour fits, then bend the line
        detour = path_length(route(x0, goal, f))
        if not fractions or len(u) * f.max_speed >= detour - _TOL:
            return route_controls(x0, goal, len(u), f), drills
        fractions = fractions[:-1]


def start_plan(
    world: PlanWorld,
    memory: PlanMemory,
    fractions: tuple[float, ...],
    *,
    route_obstacles: bool = True,
) -> tuple[np.ndarray, tuple[int, ...], str]:
    """Controls ``[T, 2]`` and drills to start from, and which start it is (``"warm"``: the rest
    of the last plan, :func:`~aippms_opt.planners.budget.warm_start_plan`; ``"initial"``:
    :func:`cold_start`)."""
    if not memory.can_warm_start(world.settings, world.state.step):
        u, drills = cold_start(world, fractions, route_obstacles=route_obstacles)
        return u, drills, "initial"
    f = world.facts
    assert memory.u is not None  # can_warm_start
    u, drills = warm_start_plan(
        memory.u,
        memory.drills,
        world.x0,
        world.goal,
        world.left,
        step_cost=f.step_cost,
        drill_cost=f.drill_cost,
        max_speed=f.max_speed,
    )
    return u, drills, "warm"


#: ``run(u, drills, start) -> PlanOutcome``: parts 3-5 (the horizon around the drill strategy
#: around the optimiser step) from the start ``(u, drills)`` named ``start``.
RunPlan = Callable[[np.ndarray, tuple[int, ...], str], PlanOutcome]


def uses_global_start(world: PlanWorld, start: str) -> bool:
    """Whether this plan takes the global start: ``init="coverage"`` and a cold start, or every
    ``init_every``-th step (``start`` is :func:`start_plan`'s name of the start)."""
    s = world.settings
    if s.init != "coverage":
        return False
    return start == "initial" or (s.init_every > 0 and world.state.step % s.init_every == 0)


def start_family(
    world: PlanWorld,
    u: np.ndarray,
    drills: tuple[int, ...],
    start: str,
    fractions: tuple[float, ...],
    *,
    route_obstacles: bool = True,
) -> list[StartCandidate]:
    """The candidates of the global start (extension point): the plan's start ``(u, drills)``
    named ``start``; after a warm start also the cold start (:func:`cold_start`); then every
    coverage pattern that fits the cold start's horizon, with its drills
    (:func:`~aippms_opt.planners.global_start.start_candidates`)."""
    starts = [StartCandidate(start, u, drills)]
    if start == "initial":
        cold_u, cold_drills = u, drills
    else:
        cold_u, cold_drills = cold_start(world, fractions, route_obstacles=route_obstacles)
        if len(cold_u):
            starts.append(StartCandidate("initial", cold_u, cold_drills))
    return start_candidates(world.facts, world.x0, len(cold_u), starts=starts, drills=cold_drills)


def plan_from_candidates(
    world: PlanWorld, candidates: Sequence[StartCandidate], run: RunPlan
) -> PlanOutcome:
    """The global start (:func:`~aippms_opt.planners.global_start.choose_start`): every
    candidate valued on the plan's objective with its drills (``world.value``: the horizon's
    view of the world, :meth:`PlanWorld.value`), ``run`` from the best
    ``init_keep``, the plan of lowest objective kept (the best candidate itself when no run
    improves on it). Its diagnostics' ``global_start`` says what was chosen."""
    objectives: dict[tuple[int, ...], Objective] = {}

    def objective(drills: tuple[int, ...]) -> Objective:
        if drills not in objectives:
            objectives[drills] = world.objective(drills)
        return objectives[drills]

    def value(c: StartCandidate) -> float:
        return world.value(objective(c.drills), world.dynamics.rollout(world.x0, c.u), c.u)

    def descend(c: StartCandidate) -> tuple[float, np.ndarray, PlanOutcome]:
        outcome = run(c.u, c.drills, c.label)
        return world.value(objective(outcome.drills), outcome.x, outcome.u), outcome.u, outcome

    choice = choose_start(candidates, value, descend, keep=world.settings.init_keep)
    if choice.descended:
        outcome = choice.result
    else:
        c = choice.start
        x = world.dynamics.rollout(world.x0, c.u)
        terms = world.term_values(objective(c.drills), x, c.u)
        kept = PlanDiagnostics(c.label, START_KEPT, 0, (choice.value,), terms)
        outcome = PlanOutcome(x, c.u, c.drills, kept)
    chosen = GlobalStartDiagnostics(
        candidates=choice.candidates,
        descended=tuple(label for label, _ in choice.ranked),
        start_values=tuple(v for _, v in choice.ranked),
        kept=choice.label,
        value=choice.value,
    )
    return dataclasses.replace(
        outcome, diagnostics=outcome.diagnostics.replace(global_start=chosen)
    )


def after_optimisation(world: PlanWorld, outcome: PlanOutcome) -> PlanOutcome:
    """The final step after the optimisation, before the finish (extension point; today the
    identity). It may change the trajectory and drills but must keep the plan affordable."""
    return outcome


def finish_plan(world: PlanWorld, outcome: PlanOutcome, *, open_loop: bool) -> Plan:
    """Check the plan's cost and build the :class:`~aippms_opt.planners.base.Plan` (its
    ``info`` starts with the planned ``trajectory`` and ``drills``)."""
    f, x, u, drills = world.facts, outcome.x, outcome.u, outcome.drills
    cost = len(u) * f.step_cost + len(drills) * f.drill_cost
    if cost > world.left + _TOL:
        raise PlannerError(
            f"internal error: the plan costs {cost} > energy left {world.left}; a part of the "
            "pipeline broke the budget rule."
        )
    info = {
        "trajectory": x.tolist(),
        "drills": list(drills),
        **outcome.diagnostics.to_dict(),
        "planned_cost": cost,
        "planned_goal_distance": float(np.linalg.norm(x[-1] - world.goal)),
    }
    return Plan.from_trajectory(
        x,
        drills,
        step_cost=f.step_cost,
        drill_cost=f.drill_cost,
        open_loop=open_loop,
        info=info,
    )
