"""The ergodic baselines (docs/method.md §4): Ergodic (open-loop) and Ergodic-GP (replanning).

Both optimise ``q E(x) + (x_T - x_f)^T Q_f (x_T - x_f) + 1/2 h sum u^T R u + boundary`` with the
projection-based optimiser of :mod:`aippms_opt.optim` (:func:`~aippms_opt.optim.optimize`), where
``E`` is the Fourier ergodic metric (:class:`~aippms_opt.optim.ergodic.ErgodicTerm`, wave numbers
0..5 per axis). Both start from the straight line to the goal at constant speed (the authors'
``CornerInitializer`` always picks the goal corner).

Ergodic (Miller; Dressel's ErgodicControl.jl as run by the authors)
    Target: the uniform density (the prior variance). Horizon ``b - 9`` with 3 drills at fractions
    0.25 / 0.5 / 0.75 of it (the metric knows nothing of sensors). ``Q_f = I``, ``R = 0.1 I``,
    boundary weight 1000, 500 iterations, dynamics *without* the speed clamp; when the optimum
    moves faster than ``max_speed`` anywhere, ``R`` is doubled and the problem re-solved from the
    straight line (the original's rule). Executed open-loop.

Ergodic-GP
    Target: the current posterior variance on the lattice, re-decomposed at every step (the
    original also pins the goal cell's target to the prior variance, ``pin_goal_cell``). Drills
    by the GP perturbation rule: with probability 0.1 per accepted iteration a drill is proposed at
    a uniformly random point of the trajectory, paid for by its last 3 steps, and kept only if the
    GP objective (summed lattice variance after the planned readings) drops. ``Q_f = 20 I``, 50
    iterations per step, the clamped single integrator, warm start from the rest of the last plan.

Goal guarantee (our addition; the paper does not say what happens otherwise)
    A plan must end within ``goal_tolerance`` (0.05, the evaluation's goal region) of the goal.
    Ergodic re-solves with ``Q_f`` ten times larger up to ``goal_retries`` times (with the paper's
    ``Q_f = 1`` the b = 30 optimum ends about 0.17 short). If a plan still misses, it is replaced
    by the straight line to the goal at full speed (then resting there), which keeps the goal
    reachable at every step; ``Plan.info["fallback"]`` says so. Plans are clipped into the domain
    (1-Lipschitz, so the speed limit still holds); the boundary penalty is soft.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from aippms_opt.errors import PlannerError
from aippms_opt.optim import (
    BoundaryTerm,
    ControlTerm,
    GoalTerm,
    GPVarianceTerm,
    PTOSettings,
    SingleIntegrator,
    optimize,
)
from aippms_opt.optim.ergodic import DEFAULT_K, ErgodicTerm, lattice_coefficients
from aippms_opt.planners.base import Plan, Planner, RoverState, check_rng, noise_variances
from aippms_opt.planners.budget import gp_pto_horizon, straight_controls
from aippms_opt.planners.grid_common import build_settings, check_descent_solver
from aippms_opt.planners.obstacle_support import (
    guarded,
    obstacle_constraints,
    obstacle_term,
    route_controls,
)
from aippms_opt.problems import grid_indices
from aippms_opt.sensing import propose_drill, snap_drills
from aippms_opt.settings import Flag, Fractions, Integer, Number, rule_of, setting, validate

if TYPE_CHECKING:  # pragma: no cover
    from aippms_opt.gp import GPBelief
    from aippms_opt.optim import Objective
    from aippms_opt.problems import WorldFacts

__all__ = ["ErgodicSettings", "ErgodicGPSettings", "ErgodicPlanner", "ErgodicGPPlanner"]

_TOL = 1e-9


_POSITIVE = Number(0.0, strict_min=True)


@dataclass(frozen=True)
class _ErgodicCommon:
    """The settings both Ergodic baselines have (documented by each); ``max_iters``, ``solver``
    are the optimiser's (:class:`~aippms_opt.optim.PTOSettings`) and take its rules."""

    K: int = setting(DEFAULT_K, Integer(0, 50))
    Q_f: float = setting(1.0, _POSITIVE)
    R: float = setting(0.1, _POSITIVE)
    boundary_c: float = setting(1000.0, Number(0.0))
    max_iters: int = setting(500, rule_of(PTOSettings, "max_iters"))
    drill_fractions: tuple[float, ...] = setting((0.25, 0.5, 0.75), Fractions())
    goal_tolerance: float = setting(0.05, _POSITIVE)
    solver: str = setting("riccati", rule_of(PTOSettings, "solver"))

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True)
class ErgodicSettings(_ErgodicCommon):
    """Settings of the open-loop Ergodic baseline (docs/method.md §4 defaults).

    Attributes
    ----------
    K : int
        Largest wave number per axis (5).
    Q_f, R : float
        Goal weight (1) and initial control weight (0.1), times the identity.
    boundary_c : float
        Weight of the squared distance outside the domain (1000, the authors' ``barrier_cost``).
    max_iters : int
        Optimiser iterations per solve (500).
    drill_fractions : tuple of float
        Drill positions as fractions of the horizon (0.25, 0.5, 0.75).
    max_R_doublings : int
        Re-solves with doubled ``R`` before the controls are clamped instead (20).
    goal_tolerance : float
        Largest planned distance of the end from the goal (0.05).
    goal_retries : int
        Re-solves with 10x ``Q_f`` when the end misses the goal region (3; 0 is the paper's rule).
    solver : str
        ``solve_lq`` backend of the descent directions ("riccati").
    """

    max_R_doublings: int = setting(20, Integer(0))
    goal_retries: int = setting(3, Integer(0))


@dataclass(frozen=True)
class ErgodicGPSettings(_ErgodicCommon):
    """Settings of the Ergodic-GP baseline (docs/method.md §4 defaults).

    Attributes
    ----------
    K, Q_f, R, boundary_c, max_iters, drill_fractions, goal_tolerance, solver
        As in :class:`ErgodicSettings`, with ``Q_f = 20`` and 50 iterations per step; the
        fractions place the initial drills of the first plan.
    drill_probability : float
        Chance of a drill proposal per accepted iteration, in [0, 1] (0.1).
    pin_goal_cell : bool
        Set the target at the goal cell to the prior variance, as the original does (True).
    descent : str
        ``"unconstrained"`` (the default) or ``"constrained"``: the speed limit inside the descent
        QP (``PTOSettings.descent``); needs a ``solver`` that takes a norm ball, e.g. "osqp".
    """

    Q_f: float = setting(20.0, _POSITIVE)
    max_iters: int = setting(50, rule_of(PTOSettings, "max_iters"))
    drill_probability: float = setting(0.1, Number(0.0, 1.0))
    pin_goal_cell: bool = setting(True, Flag())
    descent: str = setting("unconstrained", rule_of(PTOSettings, "descent"))

    def __post_init__(self) -> None:
        super().__post_init__()
        check_descent_solver(self.descent, self.solver)


# ----------------------------------------------------------------------------------------------
# pure helpers


#: Steps affordable with ``n`` drills (the rule GP-PTO uses too).
horizon = gp_pto_horizon


def goal_line(x0: np.ndarray, goal: np.ndarray, T: int, max_speed: float) -> np.ndarray:
    """States ``[T+1, 2]`` of the full-speed line to ``goal``, resting there once reached."""
    x = np.empty((T + 1, 2))
    x[0] = x0
    for t in range(T):
        d = goal - x[t]
        dist = float(np.linalg.norm(d))
        x[t + 1] = goal if dist <= max_speed else x[t] + d * (max_speed / dist)
    return x


def drill_indices(fractions: tuple[float, ...], T: int) -> tuple[int, ...]:
    """State indices ``round(f T)`` in ``1..T`` of drills at fractions ``f`` (duplicates merged)."""
    return tuple(sorted({min(T, max(1, round(f * T))) for f in fractions})) if T >= 1 else ()


def _fit_drills(
    x0: np.ndarray, goal: np.ndarray, left: float, n_drills: int, facts: WorldFacts
) -> tuple[int, int]:
    """Largest drill count <= ``n_drills`` whose horizon still reaches the goal; (count, T)."""
    dist = float(np.linalg.norm(goal - x0))
    for k in range(n_drills, -1, -1):
        T = horizon(left, k, facts.step_cost, facts.drill_cost)
        if T >= 1 and T * facts.max_speed >= dist - _TOL:
            return k, T
    return 0, horizon(left, 0, facts.step_cost, facts.drill_cost)


class _ErgodicBase(Planner):
    settings: Any

    def __init__(self, settings_cls: type, settings: Any, overrides: dict[str, Any]) -> None:
        self.settings = build_settings(settings_cls, settings, overrides)
        self._facts: WorldFacts | None = None
        self._rng: np.random.Generator | None = None

    def reset(self, facts: WorldFacts, rng: np.random.Generator) -> None:
        check_rng(rng)
        self._facts, self._rng = facts, rng
        self._goal = np.asarray(facts.goal, dtype=float)
        self._goal_tol = self.settings.goal_tolerance * facts.scale  # relative to the domain
        self._goal_cell = tuple(
            int(v) for v in grid_indices(self._goal, (facts.n, facts.n), facts.domain)
        )

    def _facts_or_raise(self) -> WorldFacts:
        if self._facts is None or self._rng is None:
            raise PlannerError("call reset(facts, rng) before plan(); the planner has no world.")
        return self._facts

    def _objective(self, term: ErgodicTerm, Q_f: float, R: float) -> Objective:
        s = self.settings
        lo, hi = self._facts.box  # type: ignore[union-attr]
        # weights of the unit square: squared distances grow by L^2 on a domain L times larger,
        # the ergodic metric shrinks by L^2 (its term is built with q = L^2); 1 on the unit square
        area = self._facts.scale**2  # type: ignore[union-attr]
        objective = (
            term
            + GoalTerm(self._goal, Q_f=Q_f / area)
            + ControlTerm(R=R / area)
            + BoundaryTerm(lo, hi, c=s.boundary_c / area)
        )
        # with the constrained descent (Ergodic-GP) the obstacles are constraints instead
        constrained = getattr(s, "descent", "unconstrained") == "constrained"
        obstacles = None if constrained else obstacle_term(self._facts, c=s.boundary_c / area)
        return objective if obstacles is None else objective + obstacles

    def _initial_controls(self, x0: np.ndarray, T: int) -> np.ndarray:
        """The straight line to the goal, bent round the obstacles."""
        f = self._facts_or_raise()
        if f.obstacles:
            return route_controls(x0, self._goal, T, f)
        return straight_controls(x0, self._goal, T, f.max_speed)

    def _finish(
        self,
        x: np.ndarray,
        drills: tuple[int, ...],
        x0: np.ndarray,
        term: ErgodicTerm,
        *,
        open_loop: bool,
        info: dict[str, Any],
    ) -> tuple[np.ndarray, Plan]:
        """Clip into the domain; fall back to the goal line when the end misses the goal.

        ``info["ergodic"]`` is the metric of the returned plan's states (after any fallback).
        """
        f = self._facts_or_raise()
        x = np.clip(x, f.lower, f.upper)
        miss = float(np.linalg.norm(x[-1] - self._goal))
        info = dict(info, planned_goal_distance=miss, fallback=None)
        if miss > self._goal_tol:
            x = goal_line(x0, self._goal, len(x) - 1, f.max_speed)
            info.update(
                fallback="goal_line",
                planned_goal_distance=float(np.linalg.norm(x[-1] - self._goal)),
            )
        info["goal_reachable"] = info["planned_goal_distance"] <= self._goal_tol
        info["ergodic"] = term.value(x, np.zeros((len(x) - 1, 2)))
        info["trajectory"] = x.tolist()
        info["drills"] = list(drills)
        plan = Plan.from_trajectory(
            x,
            drills,
            step_cost=f.step_cost,
            drill_cost=f.drill_cost,
            open_loop=open_loop,
            info=info,
        )
        return x, plan


# ----------------------------------------------------------------------------------------------
# the planners


class ErgodicPlanner(_ErgodicBase):
    """The open-loop Ergodic baseline: an ergodic trajectory for the uniform target, 3 drills.

    Parameters
    ----------
    settings
        An :class:`ErgodicSettings` (default: the paper's).
    **overrides
        Individual settings, e.g. ``ErgodicPlanner(max_iters=100)``.
    """

    name = "ergodic"

    def __init__(self, settings: ErgodicSettings | None = None, **overrides: Any) -> None:
        super().__init__(ErgodicSettings, settings, overrides)

    def plan(self, state: RoverState, belief: GPBelief) -> Plan:
        f, s = self._facts_or_raise(), self.settings
        x0 = np.asarray(state.position, dtype=float)
        n_drills, T = _fit_drills(x0, self._goal, state.budget_left, len(s.drill_fractions), f)
        if T < 1:
            return Plan((), info={"goal_reachable": False})
        drills = drill_indices(s.drill_fractions[:n_drills], T)
        term = ErgodicTerm(K=s.K, bounds=f.domain, q=f.scale**2)
        dyn = SingleIntegrator(h=1.0, max_speed=None)  # the original optimises unclamped
        u_init = self._initial_controls(x0, T)
        pto = PTOSettings(
            max_iters=s.max_iters,
            solver=s.solver,
            stall_term=term.name,
            Qn=1.0 / f.scale**2,
            Rn=1.0 / f.scale**2,
        )
        Q_f, R, solves, res = s.Q_f, s.R, 0, None
        clamped = SingleIntegrator(h=1.0, max_speed=f.max_speed)
        for retry in range(s.goal_retries + 1):
            if retry:
                Q_f *= 10.0  # the end missed the goal region: weigh the goal more (R is kept)
            for _ in range(s.max_R_doublings + 1):
                res = optimize(dyn, self._objective(term, Q_f, R), x0, u_init, pto)
                solves += 1
                if np.linalg.norm(res.u, axis=1).max() <= f.max_speed * (1 + 1e-9):
                    break
                R *= 2.0  # the original's rule: double the control penalty and re-solve
            assert res is not None  # at least one solve
            x = clamped.rollout(x0, res.u)  # the clamp only acts if the doublings ran out
            if np.linalg.norm(x[-1] - self._goal) <= self._goal_tol:
                break
        info = {"R": R, "Q_f": Q_f, "solves": solves, "status": res.status}  # type: ignore
        plan = self._finish(x, drills, x0, term, open_loop=True, info=info)[1]
        return guarded(x0, plan, f, state.budget_left)


class ErgodicGPPlanner(_ErgodicBase):
    """Ergodic-GP: an ergodic trajectory towards the posterior variance, GP-chosen drills, replanned
    every step.

    Parameters
    ----------
    settings
        An :class:`ErgodicGPSettings` (default: the paper's).
    **overrides
        Individual settings, e.g. ``ErgodicGPPlanner(max_iters=20)``.
    """

    name = "ergodic-gp"

    def __init__(self, settings: ErgodicGPSettings | None = None, **overrides: Any) -> None:
        super().__init__(ErgodicGPSettings, settings, overrides)

    def reset(self, facts: WorldFacts, rng: np.random.Generator) -> None:
        super().reset(facts, rng)
        self._u: np.ndarray | None = None  # the rest of the last plan (warm start)
        self._drills: tuple[int, ...] = ()
        self._last_step = -1

    def _warm_start(self, state: RoverState, x0: np.ndarray) -> tuple[np.ndarray, tuple[int, ...]]:
        """Controls and drills to start from: the rest of the last plan, or the initial plan."""
        f, s = self._facts_or_raise(), self.settings
        if self._u is None or state.step != self._last_step + 1 or len(self._u) < 2:
            k, T = _fit_drills(x0, self._goal, state.budget_left, len(s.drill_fractions), f)
            if T < 1:
                return np.zeros((0, 2)), ()
            return self._initial_controls(x0, T), drill_indices(s.drill_fractions[:k], T)
        u = self._u[1:]
        drills = tuple(d - 1 for d in self._drills if d >= 2)  # a drill at 1 was just executed
        T = horizon(state.budget_left, len(drills), f.step_cost, f.drill_cost)
        while drills and T * f.max_speed < np.linalg.norm(self._goal - x0) - _TOL:
            drills = drills[:-1]  # too tight: give drills back until the goal is reachable
            T = horizon(state.budget_left, len(drills), f.step_cost, f.drill_cost)
        if T < len(u):
            u = u[:T]
        elif T > len(u):
            u = np.vstack([u, np.zeros((T - len(u), 2))])
        return u, snap_drills(drills, range(1, T + 1)) if T >= 1 else ()

    def plan(self, state: RoverState, belief: GPBelief) -> Plan:
        f, s = self._facts_or_raise(), self.settings
        rng = self._rng
        assert rng is not None  # set by reset() (_facts_or_raise checked it was called)
        x0 = np.asarray(state.position, dtype=float)
        u_init, drills = self._warm_start(state, x0)
        if len(u_init) == 0:
            self._u = None
            return Plan(
                (),
                info={"goal_reachable": bool(np.linalg.norm(x0 - self._goal) <= self._goal_tol)},
            )
        # target: the posterior variance over the lattice (re-decomposed at every step)
        var = belief.predict(f.lattice)[1].reshape(f.n, f.n)
        if s.pin_goal_cell:
            var[self._goal_cell] = belief.kernel.variance
        box = f.domain
        term = ErgodicTerm(lattice_coefficients(var, s.K, box), K=s.K, bounds=box, q=f.scale**2)
        dyn = SingleIntegrator(h=1.0, max_speed=f.max_speed)
        spec_var, drill_var = noise_variances(f, belief)
        gp = GPVarianceTerm(belief, f.lattice, noise_var=spec_var, drill_var=drill_var)
        ratio = max(1, math.ceil(f.drill_cost / f.step_cost - _TOL))  # steps that pay a drill
        # drills are only ever added during one optimisation, each shortening the plan by `ratio`
        # steps, so the horizon identifies the drill set of any iterate the optimiser returns
        drills_by_T: dict[int, tuple[int, ...]] = {len(u_init): drills}
        reach = float(np.linalg.norm(self._goal - x0)) + self._goal_tol
        current = {"drills": drills}

        def perturb(
            it: int, x: np.ndarray, u: np.ndarray, objective: Objective
        ) -> tuple[np.ndarray, np.ndarray, Objective] | None:
            d = current["drills"]
            keep = len(u) - ratio  # a new drill is paid for by the last steps ...
            if rng.random() < s.drill_probability and keep * f.max_speed >= reach:
                # ... and only proposed while the shorter plan can still reach the goal
                allowed = range(1, keep + 1)
                trial = snap_drills((*d, propose_drill(allowed, rng)), allowed)
                if len(trial) == len(d) + 1:
                    u_new = u[:keep]
                    x_new = dyn.rollout(x0, u_new)
                    if gp.with_drills(trial).value(x_new, u_new) < gp.with_drills(d).value(x, u):
                        current["drills"] = drills_by_T[keep] = trial
                        return x_new, u_new, objective
            return None

        pto = PTOSettings(
            max_iters=s.max_iters,
            solver=s.solver,
            stall_term=term.name,
            descent=s.descent,
            Qn=1.0 / f.scale**2,
            Rn=1.0 / f.scale**2,
        )
        objective = self._objective(term, s.Q_f, s.R)
        # under the constrained descent the obstacles are hard constraints (else a penalty term)
        hard = obstacle_constraints(f) if s.descent == "constrained" else ()
        res = optimize(dyn, objective, x0, u_init, pto, perturb=perturb, constraints=hard)
        drills = drills_by_T[len(res.u)]
        info = {"status": res.status, "iterations": res.iterations}
        x, plan = self._finish(res.x, drills, x0, term, open_loop=False, info=info)
        self._u = np.diff(x, axis=0)
        self._drills = drills
        self._last_step = state.step
        guard = guarded(x0, plan, f, state.budget_left)
        if guard is not plan:
            self._u = None  # the next plan starts afresh from the route
        return guard
