"""The settings of GP-PTO (:class:`GPPTOSettings`, docs/method.md §3 and §8)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from aippms_opt.optim import PTOSettings
from aippms_opt.planners.gp_pto_selection import SENSOR_SELECTIONS
from aippms_opt.planners.grid_common import check_descent_solver
from aippms_opt.settings import (
    Choice,
    Flag,
    Fractions,
    Integer,
    Number,
    Optional,
    compose,
    nested,
    nested_attribute,
    require,
    setting,
    validate,
)

__all__ = [
    "GPPTOSettings",
    "DRILL_PAYMENTS",
    "SENSOR_SELECTIONS",
    "VARIANCE_OBJECTIVES",
    "TRACE_UPDATES",
    "DRILL_TESTS",
    "INITS",
]

DRILL_PAYMENTS = ("end", "slack")
VARIANCE_OBJECTIVES = ("lattice", "integrated")
TRACE_UPDATES = ("rebuild", "incremental")
DRILL_TESTS = ("variance", "objective")
INITS = ("line", "coverage")
TAIL_ROUTES = ("straight", "kept")


@dataclass(frozen=True, init=False)
class GPPTOSettings:
    """Settings of GP-PTO; defaults are docs/method.md §3 (online: 50 iterations per plan).

    The optimiser's settings are a :class:`~aippms_opt.optim.PTOSettings` held in ``optimiser``
    (each validated there, once). They are also taken and read by their own names:
    ``GPPTOSettings(max_iters=20, min_move=1e-6)`` is ``GPPTOSettings(optimiser=PTOSettings(
    max_iters=20, min_move=1e-6))`` and ``settings.min_move`` is ``settings.optimiser.min_move``;
    ``optimiser`` also takes a mapping of them. GP-PTO's defaults are ``PTOSettings``' own
    (``stall_term="variance"``); the offline planner's ``max_iters`` is 5000.

    Attributes
    ----------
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
    drill_payment : str
        How a proposed drill pays its ``drill_cost / step_cost`` steps. ``"end"`` (docs/method.md
        §3, the default): the last steps go, which moves the end away from the goal, so with
        Q_f = 1000 the proposal is almost never kept. ``"slack"``: steps are paid where the path
        has slack: two consecutive steps whose sum still respects the speed limit merge into one
        (every other state stays where it was), the slowest pairs first; whatever cannot be paid
        so comes off the end. See :func:`pay_steps`. (Used by
        ``sensor_selection="perturbation"``; the other selections pay by resampling the route,
        see :mod:`aippms_opt.planners.gp_pto_selection`.)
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
    reselect : float or None
        Selection rules other than ``"perturbation"``: a plan whose budget ends before a selection
        round (a later plan of ``descent="lbfgs"``) still gets one when the planning belief's
        model has moved since the last round by more than this relative change of its length
        scale or of its noise-to-signal variance ratio (a refit of a learned belief). None (the
        default): never; gp-pto-joint: 0.1. With the paper's fixed belief nothing changes.
    reselect_after : int
        With ``reselect``: the readings the belief needs before a moved model gives a round (10;
        a fit to the first few readings, close together, underestimates the signal's variance).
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
    tail_readings : int
        With ``horizon``: the readings of a tail macro-step of ``n_j`` unit steps are valued at
        ``min(n_j, tail_readings)`` points spread evenly along its segment (1: one reading of
        ``sigma^2 / n_j`` at its end).
    tail_route : str
        With ``horizon``: how a tail macro-step's route is drawn. ``"straight"``: the segment at
        its mean control (each plan re-draws the tail as ``tail_points`` straight segments);
        ``"kept"``: the route within each macro-step keeps the shape of the plan it came from
        (the optimiser moves the macro-steps' ends; readings are valued where that route runs).
    trace_update : str
        How the lattice-variance objective's precomputation follows the belief from one plan to
        the next: ``"rebuild"`` (the default: from scratch, ``O(k^3 + k^2 q)`` with ``k`` past
        readings) or ``"incremental"`` (a bordered update by the new readings,
        :meth:`~aippms_opt.gp_objective.TraceObjective.extended`, ``O(k^2 + k q)`` per reading;
        the same numbers to round-off). Lattice objective only.
    first_evals : int or None
        ``descent="lbfgs"``: evaluations of value and gradient of a plan from a cold start (None:
        ``max_evals``, the budget of every other plan). Under ``descent="lbfgs"`` a plan's budget
        is evaluations: ``max_iters`` is set to them (an iteration takes at least one), and the
        optimiser's coarse stage (``coarse_steps``, ``coarse_evals``) runs in cold-start plans
        only (:meth:`pto`).
    optimiser : PTOSettings
        The optimiser's settings (``max_iters``, ``solver``, ``solver_options``, ``descent``,
        ``domain``, ``line_search``, ``min_move``, ``max_evals``, ...; see
        :class:`~aippms_opt.optim.PTOSettings`). Under GP-PTO a constrained descent
        (``"constrained"``, ``"sqp"``) also puts the speed limit and, with obstacles, the discs
        into the descent QP, so it needs a ``solver`` that takes a norm ball, e.g. "osqp",
        "piqp". ``"lbfgs"`` (L-BFGS-B on the controls, the speed limit as bounds,
        :mod:`aippms_opt.optim.quasi_newton`) also takes the receding horizon.
    """

    q: float = setting(1.0, Number(0.0, strict_min=True))
    Q_f: float = setting(1000.0, Number(0.0, strict_min=True))
    R: float = setting(0.1, Number(0.0, strict_min=True))
    boundary_c: float = setting(1e5, Number(0.0))
    drill_fractions: tuple[float, ...] = setting((0.25, 0.5, 0.75), Fractions())
    drill_probability: float = setting(0.1, Number(0.0, 1.0))
    refine_evals: int = setting(20, Integer(0))
    warm_start: bool = setting(True, Flag())
    drill_payment: str = setting("end", Choice(DRILL_PAYMENTS))
    sensor_selection: str = setting("perturbation", Choice(SENSOR_SELECTIONS))
    variance_objective: str = setting("lattice", Choice(VARIANCE_OBJECTIVES))
    selection_every: int = setting(25, Integer(1))
    selection_iters: int = setting(5, Integer(0))
    reselect: float | None = setting(None, Optional(Number(0.0), "never"))
    reselect_after: int = setting(10, Integer(0))
    max_subsets: int = setting(2000, Integer(1))
    horizon: int | None = setting(None, Optional(Integer(1), "the full horizon"))
    tail_points: int = setting(8, Integer(1))
    tail_readings: int = setting(1, Integer(1))
    tail_route: str = setting("straight", Choice(TAIL_ROUTES))
    trace_update: str = setting("rebuild", Choice(TRACE_UPDATES))
    drill_test: str = setting("variance", Choice(DRILL_TESTS))
    init: str = setting("line", Choice(INITS))
    init_keep: int = setting(3, Integer(1))
    init_every: int = setting(0, Integer(0))
    first_evals: int | None = setting(None, Optional(Integer(1), "max_evals"))
    optimiser: PTOSettings = nested(PTOSettings)

    def __init__(self, **values: Any) -> None:
        compose(self, values)

    def __getattr__(self, name: str) -> Any:  # the optimiser's settings by their own names
        return nested_attribute(self, name)

    def __post_init__(self) -> None:
        validate(self)
        check_descent_solver(self.descent, self.solver, self.domain)
        H = self.horizon
        if H is not None:
            require(
                self.descent in ("unconstrained", "lbfgs"),
                f"horizon={H} needs descent='unconstrained' or 'lbfgs' (got {self.descent!r}); "
                "the constrained descents know the unit-step integrator only.",
            )
            require(
                self.sensor_selection != "perturbation" or self.drill_payment == "end",
                f"horizon={H} pays drills from the tail's end: use drill_payment='end' (got "
                f"{self.drill_payment!r}).",
            )
        require(
            self.trace_update == "rebuild" or self.variance_objective == "lattice",
            "trace_update='incremental' updates the lattice objective only; use "
            f"variance_objective='lattice' (got {self.variance_objective!r}) or "
            "trace_update='rebuild'.",
        )

    def pto(self, max_iters: int | None = None, *, cold: bool = False) -> PTOSettings:
        """The optimiser settings of a plan (``max_iters`` overrides the plan's; ``cold``: a
        plan from a cold start).

        Under ``descent="lbfgs"`` the budget is evaluations: ``max_evals`` (``first_evals`` when
        ``cold``; ``max_iters`` overrides it), with the iteration cap set to it, and the coarse
        stage in cold plans only. Other descents: the optimiser's settings as they are.
        """
        opt = self.optimiser
        if opt.descent != "lbfgs":
            return opt if max_iters is None else dataclasses.replace(opt, max_iters=max_iters)
        evals = self.first_evals if cold and self.first_evals is not None else opt.max_evals
        evals = evals if max_iters is None else max_iters
        out = dataclasses.replace(opt, max_iters=evals, max_evals=evals)
        return out if cold else dataclasses.replace(out, coarse_steps=1, coarse_evals=0)
