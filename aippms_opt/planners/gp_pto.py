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

Planning runs with single-threaded BLAS (:func:`~aippms_opt.optim.pto.single_threaded_blas`, a
cached ``threadpoolctl`` limit; docs/method.md §7).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, cast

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
    PTOSettings,
    SingleIntegrator,
    optimize,
)
from aippms_opt.optim.pto import LINE_SEARCHES, single_threaded_blas
from aippms_opt.planners.base import Plan, Planner, RoverState, check_rng
from aippms_opt.planners.gp_pto_horizon import check_horizon, plan_receding
from aippms_opt.planners.gp_pto_selection import (
    SENSOR_SELECTIONS,
    SelectionContext,
    select_in_loop,
)
from aippms_opt.planners.grid_common import (
    build_settings,
    check_descent,
    check_int_range,
    check_positive,
)
from aippms_opt.planners.obstacle_support import (
    guarded,
    obstacle_constraints,
    obstacle_term,
    route,
    route_controls,
)
from aippms_opt.problems.obstacles import path_length
from aippms_opt.sensing import propose_drill, refine_drills, snap_drills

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
    "DRILL_PAYMENTS",
    "SENSOR_SELECTIONS",
    "VARIANCE_OBJECTIVES",
    "TRACE_UPDATES",
]

_TOL = 1e-9
DRILL_PAYMENTS = ("end", "slack")
VARIANCE_OBJECTIVES = ("lattice", "integrated")
TRACE_UPDATES = ("rebuild", "incremental")


@dataclass(frozen=True)
class GPPTOSettings:
    """Settings of GP-PTO; defaults are docs/method.md §3 (online: 50 iterations per plan).

    Attributes
    ----------
    max_iters : int
        Optimiser iterations per plan (50 online; the offline planner's default is 5000).
    q, Q_f, R : float
        Variance weight (1), goal weight (1000, times I), control weight (0.1, times I). The
        variance term is ``q * 121 / N * Tr`` over the N lattice points
        (:func:`variance_weight`): a mean over the lattice in the units of the paper's 11 x 11
        lattice, so its balance against Q_f does not depend on n (at n = 11 it is exactly q).
    boundary_c : float
        Weight of the squared distance outside the domain per state and axis (1e5).
    drill_fractions : tuple of float
        Drills of the initial plan as fractions of its horizon, each in (0, 1) (0.25, 0.5, 0.75).
    drill_probability : float
        Chance of a drill proposal per accepted iteration, in [0, 1] (0.1).
    refine_evals : int
        Evaluation cap of the drill refinement after each optimisation (20; 0 switches it off).
    warm_start : bool
        Online: start each plan from the rest of the last one (True) or from a fresh straight line.
    solver : str
        ``solve_lq`` backend of the descent directions ("riccati").
    descent : str
        ``"unconstrained"`` (docs/method.md §3, the default) or ``"constrained"``: the speed limit
        (and, with ``domain="constraint"``, the unit box) inside the descent QP
        (``PTOSettings.descent``); needs a ``solver`` that takes them, e.g. "osqp", "piqp".
    domain : str
        ``"penalty"`` (the boundary term, the default) or ``"constraint"`` (constrained descent).
    line_search : str
        Step-size search of the optimiser: "halving" (paper: from 100, halving), "warm" or "expand"
        (start near the last accepted step; fewer evaluations, see ``PTOSettings``).
    step0, armijo_c, max_halvings : float, float, int
        Armijo search: initial step (100), sufficient decrease (1e-6), halvings (50).
    min_move : float
        Steps that move no planned state or control by this much (domain units) are not tried
        (0: every step of the grid, as the paper; ``PTOSettings.min_move``). A failing search
        then stops early instead of valuing every tiny step.
    dd_tol, stall_tol, stall_iters : float, float, int
        Stop rules: directional derivative below 1e-6; variance unchanged by 1e-7 for 50
        iterations.
    time_limit : float or None
        Wall-clock seconds per plan after which the best plan so far is used (None: no limit).
    drill_payment : str
        How a proposed drill pays its ``drill_cost / step_cost`` steps. ``"end"`` (docs/method.md
        §3, the
        default): the last steps go, which moves the end away from the goal, so with Q_f = 1000 the
        proposal is almost never kept. ``"slack"``: steps are paid where the path has slack: two
        consecutive steps whose sum still respects the speed limit merge into one (every other
        state stays where it was), the slowest pairs first; whatever cannot be paid so comes off
        the end. See :func:`pay_steps`. (Used by ``sensor_selection="perturbation"``; the other
        selections pay by resampling the route, see :mod:`aippms_opt.planners.gp_pto_selection`.)
    sensor_selection : str
        How the drills are chosen: ``"perturbation"`` (the paper's rule above, the default),
        ``"greedy"``, ``"relaxed"`` or ``"exact"`` (selection rounds inside the loop, from zero
        drills upward under the budget coupling, each change judged after ``selection_iters``
        re-optimisation iterations; the initial plan's drills are chosen the same way, and
        ``drill_fractions``, ``drill_probability`` and ``refine_evals`` are not used).
    variance_objective : str
        ``"lattice"`` (the paper: the trace at the lattice points) or ``"integrated"`` (the
        posterior variance integrated over the domain in closed form, weighted
        ``q * 121 / |domain|``: the lattice trace's weight at the paper's n = 11).
    selection_every : int
        Optimiser iterations between selection rounds, at most (25; a round also follows
        convergence).
    selection_iters : int
        Re-optimisation iterations of a proposed drill set before it is judged (5).
    max_subsets : int
        ``"exact"``: enumerate when a round has at most this many drill sets (2000), else greedy.
    horizon : int or None
        Receding horizon (docs/method.md §3, "Receding horizon"): plan the next ``horizon`` steps
        in detail and the rest of the affordable steps as ``tail_points`` macro-steps to the goal
        (:mod:`aippms_opt.planners.gp_pto_horizon`); the budget rule is unchanged and with at most
        ``horizon`` steps left the planner is the full-horizon one. None (the default): always the
        full horizon. Needs ``sensor_selection="perturbation"``, ``descent="unconstrained"`` and
        ``drill_payment="end"``.
    tail_points : int
        Macro-steps of the tail with ``horizon`` (8).
    trace_update : str
        How the lattice-variance objective's precomputation follows the belief from one plan to
        the next: ``"rebuild"`` (the default: from scratch, ``O(k^3 + k^2 q)`` with ``k`` past
        readings) or ``"incremental"`` (a bordered update by the new readings,
        :meth:`~aippms_opt.gp_objective.TraceObjective.extended`, ``O(k^2 + k q)`` per reading;
        the same numbers to round-off). Lattice objective only.
    """

    max_iters: int = 50
    q: float = 1.0
    Q_f: float = 1000.0
    R: float = 0.1
    boundary_c: float = 1e5
    drill_fractions: tuple[float, ...] = (0.25, 0.5, 0.75)
    drill_probability: float = 0.1
    refine_evals: int = 20
    warm_start: bool = True
    solver: str = "riccati"
    descent: str = "unconstrained"
    domain: str = "penalty"
    line_search: str = "halving"
    step0: float = 100.0
    armijo_c: float = 1e-6
    max_halvings: int = 50
    min_move: float = 0.0
    dd_tol: float = 1e-6
    stall_tol: float = 1e-7
    stall_iters: int = 50
    time_limit: float | None = None
    drill_payment: str = "end"
    sensor_selection: str = "perturbation"
    variance_objective: str = "lattice"
    selection_every: int = 25
    selection_iters: int = 5
    max_subsets: int = 2000
    horizon: int | None = None
    tail_points: int = 8
    trace_update: str = "rebuild"

    def __post_init__(self) -> None:
        put = object.__setattr__
        if self.sensor_selection not in SENSOR_SELECTIONS:
            raise PlannerError(
                f"sensor_selection must be one of {SENSOR_SELECTIONS}, got "
                f"{self.sensor_selection!r}."
            )
        if self.variance_objective not in VARIANCE_OBJECTIVES:
            raise PlannerError(
                f"variance_objective must be one of {VARIANCE_OBJECTIVES}, got "
                f"{self.variance_objective!r}."
            )
        put(self, "selection_every", check_int_range("selection_every", self.selection_every, 1))
        put(self, "selection_iters", check_int_range("selection_iters", self.selection_iters, 0))
        put(self, "max_subsets", check_int_range("max_subsets", self.max_subsets, 1))
        if self.drill_payment not in DRILL_PAYMENTS:
            raise PlannerError(
                f"drill_payment must be one of {DRILL_PAYMENTS}, got {self.drill_payment!r}."
            )
        for name in ("max_iters", "refine_evals", "max_halvings", "stall_iters"):
            put(self, name, check_int_range(name, getattr(self, name), 0))
        for name in ("q", "Q_f", "R", "step0"):
            put(self, name, check_positive(name, getattr(self, name)))
        for name in ("boundary_c", "dd_tol", "stall_tol", "armijo_c", "min_move"):
            put(self, name, check_positive(name, getattr(self, name), allow_zero=True))
        if self.armijo_c >= 1:
            raise PlannerError(f"armijo_c must lie in [0, 1), got {self.armijo_c!r}.")
        p = check_positive("drill_probability", self.drill_probability, allow_zero=True)
        if p > 1:
            raise PlannerError(f"drill_probability must lie in [0, 1], got {p!r}.")
        put(self, "drill_probability", p)
        try:
            fr: tuple[Any, ...] = tuple(self.drill_fractions)
        except TypeError:
            fr = (None,)
        if any(isinstance(f, bool) or not isinstance(f, (int, float)) or not 0 < f < 1 for f in fr):
            raise PlannerError(
                f"drill_fractions must be numbers in (0, 1), got {self.drill_fractions!r}."
            )
        put(self, "drill_fractions", tuple(float(f) for f in fr))
        if not isinstance(self.warm_start, bool):
            raise PlannerError(f"warm_start must be True or False, got {self.warm_start!r}.")
        if not isinstance(self.solver, str) or not self.solver:
            raise PlannerError(f"solver must be a solve_lq backend name, got {self.solver!r}.")
        if self.line_search not in LINE_SEARCHES:
            raise PlannerError(
                f"line_search must be one of {LINE_SEARCHES}, got {self.line_search!r}."
            )
        if self.time_limit is not None:
            put(self, "time_limit", check_positive("time_limit", self.time_limit))
        check_descent(self.descent, self.solver, self.domain)
        check_horizon(self)
        if self.trace_update not in TRACE_UPDATES:
            raise PlannerError(
                f"trace_update must be one of {TRACE_UPDATES}, got {self.trace_update!r}."
            )
        if self.trace_update == "incremental" and self.variance_objective != "lattice":
            raise PlannerError(
                "trace_update='incremental' updates the lattice objective only; use "
                f"variance_objective='lattice' (got {self.variance_objective!r}) or "
                "trace_update='rebuild'."
            )

    def pto(self, max_iters: int | None = None) -> PTOSettings:
        """The optimiser settings these imply (``max_iters`` overrides the plan's)."""
        return PTOSettings(
            max_iters=self.max_iters if max_iters is None else max_iters,
            solver=self.solver,
            step0=self.step0,
            armijo_c=self.armijo_c,
            max_halvings=self.max_halvings,
            min_move=self.min_move,
            dd_tol=self.dd_tol,
            stall_tol=self.stall_tol,
            stall_iters=self.stall_iters,
            stall_term="variance",
            time_limit=self.time_limit,
            line_search=self.line_search,
            descent=self.descent,
            domain=self.domain,
        )


# ----------------------------------------------------------------------------------------------
# pure helpers


#: Lattice points of the paper's world (n = 11): the variance weight q is per this many points.
PAPER_LATTICE_POINTS = 121


#: Weight factor of the integrated variance: the paper's 11 x 11 lattice has 121 points on the
#: unit square, so ``q * 121 * integral / |domain|`` weighs the variance as ``q * trace`` does
#: there (independent of the lattice size, like :func:`variance_weight`).
INTEGRATED_WEIGHT = float(PAPER_LATTICE_POINTS)


def variance_weight(q: float, n_points: int) -> float:
    """The weight of the lattice-variance term: ``q * 121 / n_points``.

    Without the factor the term grows with the number of lattice points (4x at n = 21) while the
    goal weight Q_f stays 1000, and GP-PTO misses the goal beyond n = 11. The factor is exactly 1.0
    at n = 11, so the paper's episodes are unchanged bit for bit.
    """
    return q * (PAPER_LATTICE_POINTS / n_points)


def gp_pto_horizon(left: float, n_drills: int, step_cost: float, drill_cost: float) -> int:
    """Steps affordable with ``n_drills`` drills: ``floor((left - n drill_cost) / step_cost)``."""
    return max(0, math.floor((left - n_drills * drill_cost) / step_cost + _TOL))


def straight_controls(x0: np.ndarray, goal: np.ndarray, T: int, max_speed: float) -> np.ndarray:
    """Constant controls ``(goal - x0) / T`` (clamped to ``max_speed``), ``[T, 2]``."""
    u = (np.asarray(goal, dtype=float) - x0) / T
    norm = float(np.linalg.norm(u))
    if norm > max_speed:
        u *= max_speed / norm
    return np.tile(u, (T, 1))


def pay_steps(
    u: np.ndarray, drills: tuple[int, ...], n_steps: int, max_speed: float, *, mode: str = "end"
) -> tuple[np.ndarray, tuple[int, ...]]:
    """Remove ``n_steps`` controls from ``u`` [T, m] to pay for a drill; re-index ``drills``.

    ``mode="end"`` drops the last ``n_steps`` controls (drills beyond the new end are dropped by
    the caller's snapping). ``mode="slack"`` first merges consecutive controls ``u_i + u_{i+1}``
    whose sum respects ``max_speed`` (the slowest pair first, never removing a drilled state), so
    that every remaining state of the single integrator stays exactly where it was, and drops from
    the end only what cannot be paid so. Drill indices are state indices (1..T).
    """
    u = np.array(u, dtype=float)
    drills = tuple(int(d) for d in drills)
    left = int(n_steps)
    if mode == "slack":
        while left > 0 and len(u) >= 2:
            pair = np.linalg.norm(u[:-1] + u[1:], axis=1)  # pair i merges u_i and u_{i+1}
            blocked = [d - 1 for d in drills if 1 <= d <= len(u) - 1]  # state i+1 is drilled
            pair[blocked] = np.inf
            i = int(np.argmin(pair))
            if pair[i] > max_speed * (1 + 1e-9):
                break
            u[i] = u[i] + u[i + 1]
            u = np.delete(u, i + 1, axis=0)
            drills = tuple(d - 1 if d > i + 1 else d for d in drills)
            left -= 1
    if left > 0:
        u = u[: max(len(u) - left, 0)]
    return u, drills


def _reachable(T: int, dist: float, max_speed: float) -> bool:
    return T >= 1 and T * max_speed >= dist - _TOL


def initial_plan(
    x0: np.ndarray,
    goal: np.ndarray,
    left: float,
    fractions: tuple[float, ...],
    *,
    step_cost: float,
    drill_cost: float,
    max_speed: float,
) -> tuple[np.ndarray, tuple[int, ...]]:
    """docs/method.md §3's initial plan: controls ``[T, 2]`` of the constant-speed line to the
    goal and drills.

    Uses as many of the ``fractions`` drills as keep the goal reachable at full speed (all three
    when the budget allows: ``T = left - 9``); drill ``f`` sits at state ``round(f T)`` in
    ``1..T`` (coincident ones merged, giving their steps back). Empty when no step is affordable.
    """
    dist = float(np.linalg.norm(goal - x0))
    k = len(fractions)
    while k > 0 and not _reachable(gp_pto_horizon(left, k, step_cost, drill_cost), dist, max_speed):
        k -= 1
    while True:
        T = gp_pto_horizon(left, k, step_cost, drill_cost)
        if T < 1:
            return np.zeros((0, 2)), ()
        drills = snap_drills([round(f * T) for f in fractions[:k]], range(1, T + 1))
        if len(drills) == k:
            break
        k = len(drills)  # merged drills give their steps back
    return straight_controls(x0, goal, T, max_speed), drills


# ----------------------------------------------------------------------------------------------
# planners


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
        self._u: np.ndarray | None = None  # controls of the last plan
        self._drills: tuple[int, ...] = ()
        self._last_step = -1
        self._done = False
        # the lattice objective of the last plan (trace_update)
        self._trace: TraceObjective | None = None

    # -- the two starting points --------------------------------------------------------------

    def _start(self, state: RoverState, x0: np.ndarray) -> tuple[np.ndarray, tuple[int, ...], str]:
        """Controls ``[T, 2]`` and drills to start from, and which start it is."""
        f, s = cast("WorldFacts", self._facts), self.settings  # set by reset()
        left = state.budget_left
        warm = (
            s.warm_start
            and self._u is not None
            and state.step == self._last_step + 1
            and len(self._u) >= 2
        )
        if not warm:
            fractions = s.drill_fractions
            while True:
                u, drills = initial_plan(
                    x0,
                    self._goal,
                    left,
                    fractions,
                    step_cost=f.step_cost,
                    drill_cost=f.drill_cost,
                    max_speed=f.max_speed,
                )
                if not f.obstacles or len(u) == 0:
                    break
                # round the obstacles: fewer drills until the detour fits, then bend the line
                detour = path_length(route(x0, self._goal, f))
                if not fractions or len(u) * f.max_speed >= detour - _TOL:
                    u = route_controls(x0, self._goal, len(u), f)
                    break
                fractions = fractions[:-1]
            return u, drills, "initial"
        u = self._u[1:]  # type: ignore[index]
        drills = tuple(d - 1 for d in self._drills if d >= 2)  # a drill at 1 was just executed
        dist = float(np.linalg.norm(self._goal - x0))
        T = gp_pto_horizon(left, len(drills), f.step_cost, f.drill_cost)
        while drills and not _reachable(T, dist, f.max_speed):
            drills = drills[:-1]  # too tight: give drills back until the goal is reachable
            T = gp_pto_horizon(left, len(drills), f.step_cost, f.drill_cost)
        if T < 1:
            return np.zeros((0, 2)), (), "warm"
        u = u[:T] if T <= len(u) else np.vstack([u, np.zeros((T - len(u), 2))])
        drills = snap_drills(drills, range(1, T + 1))
        # snapping may merge drills: their energy buys steps back
        T2 = gp_pto_horizon(left, len(drills), f.step_cost, f.drill_cost)
        if T2 > T:
            u = np.vstack([u, np.zeros((T2 - T, 2))])
        return u, drills, "warm"

    # -- planning -----------------------------------------------------------------------------

    def plan(self, state: RoverState, belief: GPBelief) -> Plan:
        if self._facts is None or self._rng is None:
            raise PlannerError("call reset(facts, rng) before plan(); the planner has no world.")
        t0 = time.perf_counter()
        with single_threaded_blas():
            plan = self._plan(state, belief)
        if self._facts.obstacles:
            plan = guarded(state.position, plan, self._facts, state.budget_left)
            if plan.info.get("fallback") == "obstacle_route":
                self._u = None  # the next plan starts afresh from the route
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
        variance: ObjectiveTerm
        if s.variance_objective == "integrated":
            # the integral grows with the box's area: divided by it, the term is the mean
            # variance times INTEGRATED_WEIGHT whatever the domain (exactly 1 on the unit square)
            box_area = float(np.prod(facts.upper - facts.lower))
            variance = GPIntegratedVarianceTerm(
                belief,
                (facts.lower, facts.upper),
                q=s.q * INTEGRATED_WEIGHT / box_area,
                noise_var=facts.spectrometer.noise_var,
                drills=drills,
                drill_var=facts.drill.noise_var,
            )
        else:
            variance = GPVarianceTerm(
                belief,
                facts.lattice,
                q=variance_weight(s.q, len(facts.lattice)),
                noise_var=facts.spectrometer.noise_var,
                drills=drills,
                drill_var=facts.drill.noise_var,
                _trace=self._trace_for(belief, facts.lattice),
            )
        objective = (
            variance
            + GoalTerm(self._goal, Q_f=s.Q_f / area)
            + ControlTerm(R=s.R / area, h=1.0)
            + BoundaryTerm(lo, hi, c=s.boundary_c / area)
        )
        # with the constrained descent the obstacles are constraints of the optimiser instead
        obstacles = (
            None if s.descent == "constrained" else obstacle_term(facts, c=s.boundary_c / area)
        )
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
        f, s, rng = self._facts, self.settings, self._rng
        assert f is not None and rng is not None  # checked in plan()
        x0 = np.asarray(state.position, dtype=float)
        left = state.budget_left
        if self._done or left < f.step_cost - _TOL:
            return Plan((), open_loop=self.open_loop, info={"reason": "budget spent"})
        if s.sensor_selection != "perturbation":
            return self._plan_selection(state, belief, x0, left)
        u_init, drills, start = self._start(state, x0)
        if len(u_init) == 0:
            self._u = None
            return Plan((), open_loop=self.open_loop, info={"reason": "no affordable step"})
        if s.horizon is not None and len(u_init) > s.horizon:
            return plan_receding(self, state, belief, x0, left, u_init, drills, start)
        objective = self.build_objective(f, belief, drills)
        dyn = self._dyn
        proposals = {"proposed": 0, "accepted": 0}

        def perturb(it, x, u, obj):
            if s.drill_probability == 0.0 or rng.random() >= s.drill_probability:
                return None
            d = obj["variance"].drills
            T_new = gp_pto_horizon(left, len(d) + 1, f.step_cost, f.drill_cost)
            if T_new < 1:
                return None
            proposals["proposed"] += 1
            if s.drill_payment == "end":
                allowed = range(1, min(T_new, len(u)) + 1)
                trial = snap_drills((*d, propose_drill(allowed, rng)), allowed)
                u_new = u[:T_new]
            else:
                allowed = range(1, len(u) + 1)
                trial = snap_drills((*d, propose_drill(allowed, rng)), allowed)
                n_pay = len(u) - T_new
                u_new, trial = pay_steps(u, trial, n_pay, f.max_speed, mode="slack")
                trial = snap_drills(trial, range(1, len(u_new) + 1))
            if len(trial) != len(d) + 1:
                return None  # merged into an existing drill: nothing changes
            x_new = dyn.rollout(x0, u_new)
            obj_new = obj.replace("variance", obj["variance"].with_drills(trial))
            if obj_new.value(x_new, u_new) < obj.value(x, u):
                proposals["accepted"] += 1
                return x_new, u_new, obj_new
            return None

        pto = self._pto_settings()
        # under the constrained descent the obstacles are hard constraints (else a penalty term)
        hard = obstacle_constraints(f) if s.descent == "constrained" else ()
        res = optimize(dyn, objective, x0, u_init, pto, perturb=perturb, constraints=hard)
        x, u, obj = res.x, res.u, res.objective
        drills = cast(Any, obj["variance"]).drills
        refined = 0
        if s.refine_evals and drills:
            term = cast(Any, obj["variance"])
            drills, _, refined = refine_drills(
                drills,
                res.terms["variance"],  # the term's value at the returned (x, u)
                range(1, len(u) + 1),
                lambda d: term.with_drills(d).value(x, u),
                max_evals=s.refine_evals,
            )
        info = {
            "history": [r.value for r in res.history],
            "variance": [r.terms.get("variance", math.nan) for r in res.history],
            "status": res.status,
            "iterations": res.iterations,
            "best_iteration": res.best_iteration,
            "terms": dict(res.terms),
            "start": start,
            "drill_proposals": proposals["proposed"],
            "drills_accepted": proposals["accepted"],
            "refine_evaluations": refined,
        }
        return self._finish(state, x, u, drills, left, info)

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

    def _pto_settings(self) -> PTOSettings:
        """The optimiser settings of one plan on this world."""
        f, pto = self._facts, self.settings.pto()
        assert f is not None
        if f.scale != 1.0:
            # on a domain L times the unit square the descent metric is 1 / L^2, so that the
            # iterates are the unit square's, scaled
            pto = dataclasses.replace(pto, Qn=pto.Qn / f.scale**2, Rn=pto.Rn / f.scale**2)
        return pto

    def _finish(
        self,
        state: RoverState,
        x: np.ndarray,
        u: np.ndarray,
        drills: tuple[int, ...],
        left: float,
        info: dict[str, Any],
    ) -> Plan:
        """Check the plan's cost, remember it for the warm start and build the :class:`Plan`."""
        f = self._facts
        assert f is not None
        cost = len(u) * f.step_cost + len(drills) * f.drill_cost
        if cost > left + _TOL:  # pragma: no cover - guaranteed by the horizon rule
            raise PlannerError(f"internal error: plan costs {cost} > energy left {left}.")
        self._u, self._drills, self._last_step = u, drills, state.step
        if self.open_loop:
            self._done = True
        info = {
            "trajectory": x.tolist(),
            "drills": list(drills),
            **info,
            "planned_cost": cost,
            "planned_goal_distance": float(np.linalg.norm(x[-1] - self._goal)),
        }
        return Plan.from_trajectory(
            x,
            drills,
            step_cost=f.step_cost,
            drill_cost=f.drill_cost,
            open_loop=self.open_loop,
            info=info,
        )

    # -- sensor selection inside the loop ------------------------------------------------------

    def _plan_selection(
        self, state: RoverState, belief: GPBelief, x0: np.ndarray, left: float
    ) -> Plan:
        """Alternate trajectory optimisation and selection rounds (``sensor_selection`` other
        than ``"perturbation"``; :mod:`aippms_opt.planners.gp_pto_selection`)."""
        f, s, dyn = self._facts, self.settings, self._dyn
        assert f is not None
        method = s.sensor_selection

        def horizon(k: int) -> int:
            return gp_pto_horizon(left, k, f.step_cost, f.drill_cost)

        warm = (
            s.warm_start
            and self._u is not None
            and state.step == self._last_step + 1
            and len(self._u) >= 2
        )
        if warm:
            u, drills, start = self._start(state, x0)
        else:
            T0 = horizon(0)
            u = straight_controls(x0, self._goal, T0, f.max_speed) if T0 >= 1 else np.zeros((0, 2))
            drills, start = (), "initial"
        if len(u) == 0:
            self._u = None
            return Plan((), open_loop=self.open_loop, info={"reason": "no affordable step"})
        objective = self.build_objective(f, belief, drills)
        x = dyn.rollout(x0, u)

        def context(route: np.ndarray, obj: Objective) -> SelectionContext:
            return SelectionContext(
                x0=x0,
                goal=self._goal,
                left=left,
                step_cost=f.step_cost,
                drill_cost=f.drill_cost,
                max_speed=f.max_speed,
                dynamics=dyn,
                objective=obj,
                route=route,
                horizon=horizon,
                max_subsets=s.max_subsets,
                lattice=np.asarray(f.lattice),
                spec_var=f.spectrometer.noise_var,
                drill_var=f.drill.noise_var,
            )

        rounds = changes = evaluations = 0
        selection_info: dict[str, Any] = {}

        def select(route: np.ndarray, obj: Objective):
            nonlocal rounds, evaluations, selection_info
            sel = select_in_loop(context(route, obj), method, belief)
            rounds += 1
            evaluations += sel.info.get("evaluations", 0)
            selection_info = sel.info
            return sel

        # The initial plan starts without drills on the longest horizon; its drill count comes
        # from the same selection rounds, after a first optimisation has spread the route (on the
        # straight line every reading is redundant with its neighbours and drills look too good).
        J = objective.value(x, u)
        used, history, statuses = 0, [J], []
        while used < s.max_iters:
            res = optimize(dyn, objective, x0, u, s.pto(min(s.selection_every, s.max_iters - used)))
            used += max(res.iterations, 1)
            history.extend(r.value for r in res.history[1:])
            statuses.append(res.status)
            improved = res.value < J - _TOL
            x, u, objective, J = res.x, res.u, res.objective, min(res.value, J)
            if used >= s.max_iters:
                break
            sel = select(x, objective)
            changed = False
            if sel.drills != cast(Any, objective["variance"]).drills:
                trial = objective.replace("variance", cast(Any, objective["variance"]).with_drills(sel.drills))
                n = min(s.selection_iters, s.max_iters - used)
                if n >= 1:
                    res2 = optimize(dyn, trial, x0, sel.u, s.pto(n))
                    used += max(res2.iterations, 1)
                    cand = (res2.value, res2.x, res2.u, res2.objective)
                else:
                    cand = (sel.value, sel.x, sel.u, trial)
                if cand[0] < J - _TOL:
                    J, x, u, objective = cand
                    changed = True
                    changes += 1
                    history.append(J)
            if not improved and not changed:
                break  # neither the trajectory nor the drills improve
        drills = cast(Any, objective["variance"]).drills
        info = {
            "history": history,
            "status": statuses[-1] if statuses else "max_iters",
            "iterations": used,
            "terms": objective.term_values(x, u),
            "start": start,
            "sensor_selection": method,
            "selection_rounds": rounds,
            "selection_changes": changes,
            "selection_evaluations": evaluations,
            "drill_proposals": rounds,
            "drills_accepted": changes,
        }
        for key in ("relaxed_bound", "relaxed_trace", "relaxed_drills", "relaxed_points", "exact"):
            if key in selection_info:
                info[key] = selection_info[key]
        return self._finish(state, x, u, drills, left, info)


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
    approximates) and ``line_search="expand"`` (each Armijo search starts near the last accepted
    step: fewer evaluations of the costlier integrated objective) and ``min_move=1e-6`` (a search
    does not try steps that move no planned state or control by 1e-6: a failing search otherwise
    values all its tiny steps, and a fifth of the accepted steps moved the plan by less than
    1e-9; same variance reduction, 1.2-1.5x less plan time, BENCHMARKS.md "Performance"). Drills
    are paid by resampling the route (``drill_payment`` is not used). Every setting can be
    overridden (``-O``).
    """

    name = "gp-pto-joint"
    default_settings = GPPTOSettings(
        sensor_selection="greedy",
        variance_objective="integrated",
        line_search="expand",
        min_move=1e-6,
    )
