"""GP-PTO, the paper's method (docs/method.md §3): online (replan every step) and offline (open
loop).

Objective (paper eq. objective) over a trajectory ``x [T+1, 2]``, ``u [T, 2]`` from the current
position: ``J = q Tr(Sigma_post) + (x_T - x_f)^T Q_f (x_T - x_f) + 1/2 h sum u^T R u + boundary``,
where ``Sigma_post`` is the posterior at the 121 lattice points given the belief's data so far and
the planned readings (every ``x_1..x_T`` a spectrometer reading, the drilled ones a drill reading
with variance 1e-9). Minimised by the projection-based optimiser :func:`aippms_opt.optim.optimize`
(Riccati descent directions, Armijo search from step 100, Riccati-gain projection, clamp
``|u| <= 0.1``), keeping the best iterate.

Budget accounting (exact). With ``left`` the energy left and ``k`` planned drills, the horizon is
``T(k) = floor((left - k drill_cost) / step_cost)``, so a plan never costs more than ``left``:

* initial plan: ``T(3)`` steps (``b - 9`` at the start) on the straight line to the goal at constant
  speed, drills at fractions 0.25 / 0.5 / 0.75 of it (fewer drills when the goal would otherwise
  be out of reach);
* drills (paper "Sample Selection"): with probability ``p`` per accepted iteration a drill is
  proposed at a uniformly random point, paid for by the last steps (the horizon becomes
  ``T(k + 1)``), and kept only if the total objective drops
  (:func:`~aippms_opt.sensing.propose_drill`, :func:`~aippms_opt.sensing.snap_drills`); after the
  optimisation a short bounded refinement moves single drills to neighbouring points while the
  variance drops (:func:`~aippms_opt.sensing.refine_drills`; the original ran ~20 bounded L-BFGS
  iterations on drill fractions, ours is the discrete counterpart as drills sit on trajectory
  points);
* online loop: after a step the rest of the plan warm-starts the next optimisation with horizon
  ``T(remaining drills)`` from the *actual* energy left (``b - 3 (remaining drills) - steps taken``
  when nothing else changed); drills are given back (last first) while the goal would be out of
  reach at full speed. With less than one step of energy left the plan is empty.

Offline: one optimisation of ``max_iters = 5000`` iterations, executed open-loop.

The planner composes the parts of :mod:`aippms_opt.planners.gp_pto_pipeline` (the scaled problem
of a plan, the start, a horizon, a drill strategy, the optimiser step, a final step, the finish;
its docstring names the extension points); the budget rule is :mod:`aippms_opt.planners.budget`.

Planning runs with single-threaded BLAS (:func:`~aippms_opt.optim.pto.single_threaded_blas`, a
cached ``threadpoolctl`` limit; docs/method.md §7).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from aippms_opt.errors import PlannerError
from aippms_opt.gp_objective import TraceObjective
from aippms_opt.optim import (
    BoundaryTerm,
    ControlTerm,
    GoalTerm,
    GPIntegratedVarianceTerm,
    GPVarianceTerm,
    Objective,
    ObjectiveTerm,
    SingleIntegrator,
)
from aippms_opt.optim.pto import single_threaded_blas
from aippms_opt.planners.base import Plan, Planner, RoverState, check_rng
from aippms_opt.planners.budget import (
    INTEGRATED_WEIGHT,
    PAPER_LATTICE_POINTS,
    gp_pto_horizon,
    initial_plan,
    pay_steps,
    straight_controls,
    variance_weight,
)
from aippms_opt.planners.gp_pto_drills import belief_model, drill_strategy, model_moved
from aippms_opt.planners.gp_pto_pipeline import (
    PlanMemory,
    PlanOutcome,
    after_optimisation,
    build_world,
    finish_plan,
    noise_variances,
    obstacle_parts,
    plan_from_candidates,
    start_family,
    start_plan,
    uses_global_start,
)
from aippms_opt.planners.gp_pto_receding import horizon_part
from aippms_opt.planners.gp_pto_settings import (
    DRILL_PAYMENTS,
    SENSOR_SELECTIONS,
    TRACE_UPDATES,
    VARIANCE_OBJECTIVES,
    GPPTOSettings,
)
from aippms_opt.planners.grid_common import build_settings
from aippms_opt.planners.obstacle_support import guarded

if TYPE_CHECKING:  # pragma: no cover
    from aippms_opt.gp import GPBelief
    from aippms_opt.problems import WorldFacts

__all__ = [
    "GPPTOSettings",
    "GPPTOPlanner",
    "GPPTOOfflinePlanner",
    "GPPTOJointPlanner",
    "gp_pto_horizon",
    "initial_plan",
    "pay_steps",
    "straight_controls",
    "variance_weight",
    "PAPER_LATTICE_POINTS",
    "INTEGRATED_WEIGHT",
    "DRILL_PAYMENTS",
    "SENSOR_SELECTIONS",
    "VARIANCE_OBJECTIVES",
    "TRACE_UPDATES",
]


_TOL = 1e-9


class GPPTOPlanner(Planner):
    """GP-PTO online: replan after every step (50 iterations, warm start from the last plan).

    Parameters
    ----------
    settings
        A :class:`GPPTOSettings` (default: docs/method.md §3).
    extra_terms
        Optional ``extra_terms(facts, belief) -> ObjectiveTerm | list[ObjectiveTerm]``, called at
        every plan; its terms are added to docs/method.md §3's objective (e.g. a hazard region to
        avoid, see
        ``notebooks/custom_objectives.ipynb``). For deeper changes override
        :meth:`build_objective`.
    **overrides
        Individual settings, e.g. ``GPPTOPlanner(max_iters=20)``; unknown names raise
        :class:`~aippms_opt.errors.PlannerError` listing the valid ones.
    """

    name = "gp-pto"
    open_loop = False
    default_settings = GPPTOSettings()

    def __init__(
        self,
        settings: GPPTOSettings | None = None,
        *,
        extra_terms: Callable[[WorldFacts, GPBelief], Any] | None = None,
        **overrides: Any,
    ) -> None:
        if extra_terms is not None and not callable(extra_terms):
            raise PlannerError(
                "extra_terms must be a function (facts, belief) -> ObjectiveTerm or a list of "
                f"them, got {type(extra_terms).__name__}."
            )
        self.extra_terms = extra_terms
        base = self.default_settings if settings is None else settings
        self.settings: GPPTOSettings = build_settings(GPPTOSettings, base, overrides)
        self._facts: WorldFacts | None = None
        self._rng: np.random.Generator | None = None

    def reset(self, facts: WorldFacts, rng: np.random.Generator) -> None:
        check_rng(rng)
        self._facts, self._rng = facts, rng
        self._goal = np.asarray(facts.goal, dtype=float)
        self._dyn = SingleIntegrator(h=1.0, max_speed=facts.max_speed)
        self._memory = PlanMemory()  # the last plan (warm start)
        self._trace: TraceObjective | None = None  # the last plan's lattice objective

    def plan(self, state: RoverState, belief: GPBelief) -> Plan:
        if self._facts is None or self._rng is None:
            raise PlannerError("call reset(facts, rng) before plan(); the planner has no world.")
        t0 = time.perf_counter()
        with single_threaded_blas():
            plan = self._plan(state, belief)
        if self._facts.obstacles:
            plan = guarded(state.position, plan, self._facts, state.budget_left)
            if plan.info.get("fallback") == "obstacle_route":
                self._memory.u = None  # the next plan starts afresh from the route
        plan.info["plan_time"] = time.perf_counter() - t0
        return plan

    def build_objective(
        self, facts: WorldFacts, belief: GPBelief, drills: tuple[int, ...]
    ) -> Objective:
        """The objective of one plan (docs/method.md §3): q * lattice variance + goal + control +
        boundary.

        Plus the terms of ``extra_terms``. The variance term must stay named ``"variance"`` (sensor
        selection swaps its drills); every other term is free.
        """
        s = self.settings
        lo, hi = facts.box
        # the weights are those of the unit square: on a domain L times larger the squared
        # distances grow by L^2 and the weights shrink by it (exactly 1 on the unit square)
        area = facts.scale**2
        spec_var, drill_var = noise_variances(facts, belief)
        variance: ObjectiveTerm
        if s.variance_objective == "integrated":
            # the integral grows with the box's area: divided by it, the term is the mean
            # variance times INTEGRATED_WEIGHT whatever the domain (exactly 1 on the unit square)
            box_area = float(np.prod(facts.upper - facts.lower))
            variance = GPIntegratedVarianceTerm(
                belief,
                (facts.lower, facts.upper),
                q=s.q * INTEGRATED_WEIGHT / box_area,
                noise_var=spec_var,
                drills=drills,
                drill_var=drill_var,
            )
        else:
            variance = GPVarianceTerm(
                belief,
                facts.lattice,
                q=variance_weight(s.q, len(facts.lattice)),
                noise_var=spec_var,
                drills=drills,
                drill_var=drill_var,
                _trace=self._trace_for(belief, facts.lattice),
            )
        objective = (
            variance
            + GoalTerm(self._goal, Q_f=s.Q_f / area)
            + ControlTerm(R=s.R / area, h=1.0)
            + BoundaryTerm(lo, hi, c=s.boundary_c / area)
        )
        # with the constrained descent the obstacles are constraints of the optimiser instead
        obstacles = obstacle_parts(facts, s)[0]
        if obstacles is not None:
            objective = objective + obstacles
        if self.extra_terms is not None:
            extra = self.extra_terms(facts, belief)
            for term in extra if isinstance(extra, (list, tuple)) else (extra,):
                if not isinstance(term, ObjectiveTerm):
                    raise PlannerError(
                        "extra_terms must return ObjectiveTerm objects (e.g. CallableTerm, "
                        f"CasadiTerm), got {type(term).__name__}."
                    )
                objective = objective + term
        return objective

    def _plan(self, state: RoverState, belief: GPBelief) -> Plan:
        f, s, rng, memory = self._facts, self.settings, self._rng, self._memory
        assert f is not None and rng is not None  # checked in plan()
        if memory.done or state.budget_left < f.step_cost - _TOL:
            return Plan((), open_loop=self.open_loop, info={"reason": "budget spent"})
        world = build_world(
            f,
            belief,
            state,
            s,
            dynamics=self._dyn,
            objective=lambda drills: self.build_objective(f, belief, drills),
            rng=rng,
        )
        model = belief_model(world)
        if belief.n_obs >= s.reselect_after and model_moved(memory.model, model, s.reselect):
            world = dataclasses.replace(world, reselect=True)
        strategy = drill_strategy(s.sensor_selection, s.drill_test)
        fractions, routes = strategy.initial_fractions(world), strategy.routes_start(world)
        u, drills, start = start_plan(world, memory, fractions, route_obstacles=routes)
        if len(u) == 0:
            memory.u = None
            return Plan((), open_loop=self.open_loop, info={"reason": "no affordable step"})
        if start == "initial":
            world = world.cold()
        horizon = horizon_part(s)

        def run(u: np.ndarray, drills: tuple[int, ...], start: str) -> PlanOutcome:
            return horizon.plan(world, strategy, u, drills, start)

        if uses_global_start(world, start):
            family = start_family(world, u, drills, start, fractions, route_obstacles=routes)
            outcome = plan_from_candidates(horizon.view(world, len(u)), family, run)
        else:
            outcome = run(u, drills, start)
        outcome = after_optimisation(world, outcome)
        plan = finish_plan(world, outcome, open_loop=self.open_loop)
        memory.u, memory.drills, memory.last_step = outcome.u, outcome.drills, state.step
        selection = outcome.diagnostics.selection
        if memory.model is None or (selection is not None and selection.rounds > 0):
            memory.model = model
        if self.open_loop:
            memory.done = True
        return plan

    def _trace_for(self, belief: GPBelief, lattice: np.ndarray) -> TraceObjective | None:
        """The lattice objective updated from the last plan's (``trace_update="incremental"``),
        or None (the term builds its own)."""
        if self.settings.trace_update != "incremental":
            return None
        last = getattr(self, "_trace", None)
        if last is None or not np.array_equal(last.Xq, lattice):
            trace = TraceObjective(belief, lattice)
        else:
            trace = last.extended(belief)
        self._trace = trace
        return trace


class GPPTOOfflinePlanner(GPPTOPlanner):
    """GP-PTO offline: one optimisation of 5000 iterations, the best plan executed open-loop.

    Same settings as :class:`GPPTOPlanner` (``max_iters`` defaults to 5000 here).
    """

    name = "gp-pto-offline"
    open_loop = True
    default_settings = GPPTOSettings(max_iters=5000)


class GPPTOJointPlanner(GPPTOPlanner):
    """GP-PTO deciding how many drills and where (``gp-pto-joint``).

    :class:`GPPTOPlanner` with the best combination measured in REPRODUCTION.md ("Multimodal
    sensing, optimised"): ``sensor_selection="greedy"`` (lazy greedy from zero drills plus swaps,
    inside the loop, changes judged after re-optimisation), ``variance_objective="integrated"``
    (the closed-form integral of the posterior variance, the quantity the evaluation grid
    approximates), the quasi-Newton descent (``descent="lbfgs"``: L-BFGS-B on the controls, the
    speed limit as bounds, docs/method.md §3) with a budget in evaluations, ``first_evals = 50``
    for a plan from a cold start (each descent of the global start) and ``max_evals = 3`` for
    every later plan, which starts from the rest of the last one, ``selection_every = 30``
    evaluations between selection rounds (so the first plan chooses the drills once its route
    has spread, and the later plans keep them, shifted), and the global start (``init =
    "coverage"``). The boundary penalty weighs ``boundary_c = 1000`` (the paper's 1e5 is too
    stiff for the curvature pairs; the plans still stay in the domain). With a receding
    ``horizon`` the tail keeps the shape of the route it came from and each macro-step is
    valued by up to 16 readings along it (``tail_route = "kept"``, ``tail_readings = 16``).
    With a learned belief a later plan gets a selection round whenever a refit has moved the
    model by more than 10 % and the belief has 10 readings (``reselect = 0.1``,
    ``reselect_after = 10``).
    Chosen on the development worlds 1-8; BENCHMARKS.md ("Real-time GP-PTO") measures it
    against the paper's descent (``-O descent=unconstrained -O selection_every=25 -O
    boundary_c=1e5``) on others.
    Drills are paid by resampling the route (``drill_payment`` is not used). Every setting can
    be overridden (``-O``).
    """

    name = "gp-pto-joint"
    default_settings = GPPTOSettings(
        sensor_selection="greedy",
        variance_objective="integrated",
        descent="lbfgs",
        max_evals=3,
        first_evals=50,
        selection_every=30,
        boundary_c=1000.0,
        line_search="expand",
        min_move=1e-6,
        init="coverage",
        tail_readings=16,
        tail_route="kept",
        reselect=0.1,
    )
