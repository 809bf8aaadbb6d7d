"""The settings of GP-PTO (:class:`GPPTOSettings`, docs/method.md §3) and their validation."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from aippms_opt.errors import PlannerError
from aippms_opt.optim import PTOSettings
from aippms_opt.optim.pto import LINE_SEARCHES
from aippms_opt.planners.gp_pto_selection import SENSOR_SELECTIONS
from aippms_opt.planners.grid_common import check_descent, check_int_range, check_positive

__all__ = [
    "GPPTOSettings",
    "DRILL_PAYMENTS",
    "SENSOR_SELECTIONS",
    "VARIANCE_OBJECTIVES",
    "TRACE_UPDATES",
    "DRILL_TESTS",
    "INITS",
    "check_horizon",
]

DRILL_PAYMENTS = ("end", "slack")
VARIANCE_OBJECTIVES = ("lattice", "integrated")
TRACE_UPDATES = ("rebuild", "incremental")
DRILL_TESTS = ("variance", "objective")
INITS = ("line", "coverage")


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
        ``"sqp"``: the constrained descent with the terms' Gauss-Newton curvature in its QP.
        ``"lbfgs"``: L-BFGS-B on the controls, the speed limit as bounds
        (:mod:`aippms_opt.optim.quasi_newton`); its budget per plan is ``max_evals``
        evaluations (``first_evals`` for a plan from a cold start), not ``max_iters``.
    max_evals, first_evals : int, int or None
        ``descent="lbfgs"``: evaluations of value and gradient per plan (200) and per plan from a
        cold start (None: ``max_evals``). A warm start from the last plan needs few.
    coarse_steps, coarse_evals : int
        ``descent="lbfgs"``, a plan from a cold start: the first ``coarse_evals`` evaluations
        optimise controls held for ``coarse_steps`` steps each (``PTOSettings``; 1 and 0: none).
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
    drill_test : str
        What a proposed drill of ``sensor_selection="perturbation"`` is judged by: ``"variance"``
        (the authors' code, the default: kept when the variance term alone, ``q`` times the
        summed lattice variance, drops; the goal, control and boundary terms are not part of
        the test) or ``"objective"`` (kept when the whole objective drops).
    init : str
        Where a plan starts: ``"line"`` (the paper: the straight line to the goal, or the rest
        of the last plan) or ``"coverage"`` (the global start, docs/method.md §3: that start,
        the straight line and every coverage pattern that fits the horizon are valued on the
        objective, the best ``init_keep`` descended and the best plan kept;
        :mod:`aippms_opt.planners.global_start`). The global start runs at every plan without a
        last plan to warm-start from, and with ``init_every = k > 0`` also at every k-th step.
    init_keep : int
        Candidates of the global start that are descended (3).
    init_every : int
        Steps between global starts after the first plan (0: the first plan only).
    variance_objective : str
        ``"lattice"`` (the paper: the trace at the lattice points) or ``"integrated"`` (the
        posterior variance integrated over the domain in closed form, weighted
        ``q * 121 / |domain|``: the lattice trace's weight at the paper's n = 11).
    selection_every : int
        Optimiser iterations between selection rounds, at most (25; a round also follows
        convergence). Under ``descent="lbfgs"`` evaluations, as are ``selection_iters``.
    selection_iters : int
        Re-optimisation iterations of a proposed drill set before it is judged (5).
    max_subsets : int
        ``"exact"``: enumerate when a round has at most this many drill sets (2000), else greedy.
    horizon : int or None
        Receding horizon (docs/method.md §3, "Receding horizon"): plan the next ``horizon`` steps
        in detail and the rest of the affordable steps as ``tail_points`` macro-steps to the goal
        (:mod:`aippms_opt.planners.gp_pto_receding`); the budget rule is unchanged and with at most
        ``horizon`` steps left the planner is the full-horizon one. None (the default): always the
        full horizon. Needs ``descent="unconstrained"`` or ``"lbfgs"`` (and, with
        ``sensor_selection="perturbation"``, ``drill_payment="end"``); the selection rounds of
        the other drill strategies value the coarse plan.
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
    max_evals: int = 200
    first_evals: int | None = None
    coarse_steps: int = 1
    coarse_evals: int = 0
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
    drill_test: str = "variance"
    init: str = "line"
    init_keep: int = 3
    init_every: int = 0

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
        if self.drill_test not in DRILL_TESTS:
            raise PlannerError(f"drill_test must be one of {DRILL_TESTS}, got {self.drill_test!r}.")
        if self.init not in INITS:
            raise PlannerError(f"init must be one of {INITS}, got {self.init!r}.")
        put(self, "init_keep", check_int_range("init_keep", self.init_keep, 1))
        put(self, "init_every", check_int_range("init_every", self.init_every, 0))
        if self.drill_payment not in DRILL_PAYMENTS:
            raise PlannerError(
                f"drill_payment must be one of {DRILL_PAYMENTS}, got {self.drill_payment!r}."
            )
        for name in ("max_iters", "refine_evals", "max_halvings", "stall_iters", "coarse_evals"):
            put(self, name, check_int_range(name, getattr(self, name), 0))
        for name in ("max_evals", "coarse_steps"):
            put(self, name, check_int_range(name, getattr(self, name), 1))
        if self.first_evals is not None:
            put(self, "first_evals", check_int_range("first_evals", self.first_evals, 1))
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
            fr = tuple(self.drill_fractions)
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

    def pto(self, max_iters: int | None = None, *, cold: bool = False) -> PTOSettings:
        """The optimiser settings these imply (``max_iters`` overrides the plan's; ``cold``: of
        a plan from a cold start, with ``first_evals`` and the coarse stage).

        Under ``descent="lbfgs"`` the budget is the evaluations (``max_iters`` overrides them):
        the iteration cap is the evaluation count (an iteration takes at least one evaluation,
        so it never binds first).
        """
        iters, evals = self.max_iters, PTOSettings.max_evals
        if self.descent == "lbfgs":
            evals = self.first_evals if cold and self.first_evals is not None else self.max_evals
            iters = evals = evals if max_iters is None else max_iters
        elif max_iters is not None:
            iters = max_iters
        return PTOSettings(
            max_iters=iters,
            max_evals=evals,
            coarse_steps=self.coarse_steps if cold else 1,
            coarse_evals=self.coarse_evals if cold else 0,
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


def check_horizon(settings: Any) -> None:
    """Validate ``horizon`` / ``tail_points`` of :class:`GPPTOSettings` (PlannerError)."""
    H, P = settings.horizon, settings.tail_points
    if H is not None and (isinstance(H, bool) or not isinstance(H, (int, np.integer)) or H < 1):
        raise PlannerError(
            f"horizon must be None (the full horizon) or a whole number of steps >= 1, got {H!r}."
        )
    if isinstance(P, bool) or not isinstance(P, (int, np.integer)) or P < 1:
        raise PlannerError(f"tail_points must be a whole number >= 1, got {P!r}.")
    if H is None:
        return
    if settings.descent not in ("unconstrained", "lbfgs"):
        raise PlannerError(
            f"horizon={H} needs descent='unconstrained' or 'lbfgs' (got {settings.descent!r}); "
            "the constrained descents know the unit-step integrator only."
        )
    if settings.sensor_selection == "perturbation" and settings.drill_payment != "end":
        raise PlannerError(
            f"horizon={H} pays drills from the tail's end: use drill_payment='end' (got "
            f"{settings.drill_payment!r})."
        )
