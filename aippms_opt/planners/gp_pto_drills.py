"""GP-PTO's drill strategies: which trajectory states get the drill (docs/method.md §3).

One interface (:class:`DrillStrategy`) for the values of ``GPPTOSettings.sensor_selection``:

* ``"perturbation"`` (:class:`PerturbationDrills`, the paper's "Sample Selection"): the initial
  plan's drills at ``drill_fractions``; with probability ``drill_probability`` per accepted
  optimiser iteration a drill is proposed at a uniformly random state, paid for by steps
  (``drill_payment``), and kept when its score drops (:meth:`PerturbationDrills.score`,
  :meth:`PerturbationDrills.accept`; ``drill_test``: the variance term alone, as the authors'
  code, or the whole objective); after the optimisation a bounded refinement moves single
  drills to neighbouring states while the variance drops;
* ``"greedy"``, ``"relaxed"``, ``"exact"`` (:class:`SelectionDrills`): selection rounds inside the
  loop from zero drills upward (:mod:`aippms_opt.planners.gp_pto_selection`), each change judged
  after re-optimisation.

A strategy optimises a full-horizon plan (:meth:`DrillStrategy.optimise`) through the plan's
:class:`~aippms_opt.planners.gp_pto_pipeline.PlanWorld`, whose
:meth:`~aippms_opt.planners.gp_pto_pipeline.PlanWorld.optimize` always applies the domain scaling
and the obstacle constraints. The words follow :mod:`aippms_opt.sensing`: "perturbation" is the
paper's random proposals, "greedy" the marginal-gain greedy selection.
"""

from __future__ import annotations

import abc
import math
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np

from aippms_opt.optim.pto import PTOStatus
from aippms_opt.planners.budget import pay_steps
from aippms_opt.planners.gp_pto_diagnostics import PlanDiagnostics, SelectionDiagnostics
from aippms_opt.planners.gp_pto_pipeline import PlanOutcome, PlanWorld, variance_term
from aippms_opt.planners.gp_pto_selection import SelectionContext, select_in_loop
from aippms_opt.sensing import propose_drill, refine_drills, snap_drills

if TYPE_CHECKING:  # pragma: no cover
    from aippms_opt.optim import Objective
    from aippms_opt.optim.pto import PTOResult

__all__ = ["DrillStrategy", "PerturbationDrills", "SelectionDrills", "drill_strategy"]

_TOL = 1e-9


class DrillStrategy(abc.ABC):
    """How a GP-PTO plan chooses its drills.

    Attributes
    ----------
    name : str
        The ``sensor_selection`` value.
    """

    name: str = ""

    def routes_start(self, world: PlanWorld) -> bool:
        """Whether the cold start bends round the obstacles
        (:func:`~aippms_opt.planners.gp_pto_pipeline.cold_start`)."""
        return True

    @abc.abstractmethod
    def initial_fractions(self, world: PlanWorld) -> tuple[float, ...]:
        """Drills of the cold start as fractions of its horizon."""

    @abc.abstractmethod
    def optimise(
        self, world: PlanWorld, u: np.ndarray, drills: tuple[int, ...], start: str
    ) -> PlanOutcome:
        """Optimise the full-horizon plan from controls ``u`` and ``drills``; ``start`` names
        the start (``"initial"`` or ``"warm"``) for the diagnostics."""


class PerturbationDrills(DrillStrategy):
    """The paper's random drill proposals (module docstring).

    Parameters
    ----------
    test : str
        ``GPPTOSettings.drill_test``: ``"variance"`` (the default) judges a proposal by the
        variance term alone, ``"objective"`` by the whole objective.
    """

    name = "perturbation"

    def __init__(self, test: str = "variance") -> None:
        self.test = test

    def initial_fractions(self, world: PlanWorld) -> tuple[float, ...]:
        return world.settings.drill_fractions

    # -- the acceptance test (extension point) --------------------------------------------------

    def score(self, objective: Objective, x: np.ndarray, u: np.ndarray) -> float:
        """What a proposal is judged by: the variance term of the plan (``test="variance"``: the
        authors' ``add_sample`` compares ``gps_actual``, ``q`` times the summed lattice
        variance) or its total objective (``test="objective"``)."""
        if self.test == "variance":
            return objective["variance"].value(x, u)
        return objective.value(x, u)

    def result_score(self, result: PTOResult) -> float:
        """:meth:`score` of an optimiser result's best iterate."""
        if self.test == "variance":
            return result.terms["variance"]
        return result.value

    def accept(self, new: float, old: float) -> bool:
        """Keep a proposed drill when its :meth:`score` is below the current one's (the
        authors' ``100 (new - old) / old < sample_addition_threshold`` with the threshold 0)."""
        return new < old

    # -- the parts --------------------------------------------------------------------------

    def proposals(self, world: PlanWorld) -> tuple[Any, dict[str, int]]:
        """The optimiser's ``perturb`` hook of one plan and its counters (proposed, accepted)."""
        s, f, rng, dyn, x0 = world.settings, world.facts, world.rng, world.dynamics, world.x0
        counts = {"proposed": 0, "accepted": 0}

        def perturb(
            it: int, x: np.ndarray, u: np.ndarray, obj: Objective
        ) -> tuple[np.ndarray, np.ndarray, Objective] | None:
            if s.drill_probability == 0.0 or rng.random() >= s.drill_probability:
                return None
            d = variance_term(obj).drills
            T_new = world.horizon(len(d) + 1)
            if T_new < 1:
                return None
            counts["proposed"] += 1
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
            obj_new = obj.replace("variance", variance_term(obj).with_drills(trial))
            if self.accept(self.score(obj_new, x_new, u_new), self.score(obj, x, u)):
                counts["accepted"] += 1
                return x_new, u_new, obj_new
            return None

        return perturb, counts

    def refine(
        self,
        world: PlanWorld,
        objective: Objective,
        x: np.ndarray,
        u: np.ndarray,
        drills: tuple[int, ...],
        value: float,
        allowed: range,
    ) -> tuple[tuple[int, ...], int]:
        """The bounded refinement after the optimisation (``refine_evals``): single drills moved
        to neighbouring states of ``allowed`` while the variance term (``value`` now) drops."""
        s = world.settings
        if not s.refine_evals or not drills:
            return drills, 0
        term = variance_term(objective)
        drills, _, evals = refine_drills(
            drills,
            value,
            allowed,
            lambda d: term.with_drills(d).value(x, u),
            max_evals=s.refine_evals,
        )
        return drills, evals

    def optimise(
        self, world: PlanWorld, u: np.ndarray, drills: tuple[int, ...], start: str
    ) -> PlanOutcome:
        objective = world.objective(drills)
        perturb, counts = self.proposals(world)
        res = world.optimize(objective, u, perturb=perturb)
        x, u, obj = res.x, res.u, res.objective
        drills, refined = self.refine(
            world,
            obj,
            x,
            u,
            variance_term(obj).drills,
            res.terms.get("variance", math.nan),  # the term's value at the returned (x, u)
            range(1, len(u) + 1),
        )
        diagnostics = PlanDiagnostics.from_result(
            res,
            start=start,
            drill_proposals=counts["proposed"],
            drills_accepted=counts["accepted"],
            refine_evaluations=refined,
        )
        return PlanOutcome(x, u, drills, diagnostics)


class SelectionDrills(DrillStrategy):
    """Selection rounds inside the loop: ``"greedy"``, ``"relaxed"`` or ``"exact"``
    (:mod:`aippms_opt.planners.gp_pto_selection`).

    The cold start has no drills (the rounds choose them) and, under the penalty descent, is the
    straight line to the goal; under the constrained descent it bends round the obstacles like
    the perturbation strategy's (the obstacles are hard constraints there).
    """

    def __init__(self, method: str) -> None:
        self.name = method

    def initial_fractions(self, world: PlanWorld) -> tuple[float, ...]:
        return ()

    def routes_start(self, world: PlanWorld) -> bool:
        return world.settings.descent == "constrained"

    def optimise(
        self, world: PlanWorld, u: np.ndarray, drills: tuple[int, ...], start: str
    ) -> PlanOutcome:
        s, f, dyn, x0, belief = world.settings, world.facts, world.dynamics, world.x0, world.belief
        method = self.name
        objective = world.objective(drills)
        x = dyn.rollout(x0, u)

        def context(route: np.ndarray, obj: Objective) -> SelectionContext:
            return SelectionContext(
                x0=x0,
                goal=world.goal,
                left=world.left,
                step_cost=f.step_cost,
                drill_cost=f.drill_cost,
                max_speed=f.max_speed,
                dynamics=dyn,
                objective=obj,
                route=route,
                horizon=world.horizon,
                max_subsets=s.max_subsets,
                lattice=np.asarray(f.lattice),
                spec_var=world.noise[0],
                drill_var=world.noise[1],
                evaluate=world.value,
            )

        rounds = changes = evaluations = 0
        selection_info: dict[str, Any] = {}

        # The initial plan starts without drills on the longest horizon; its drill count comes
        # from the same selection rounds, after a first optimisation has spread the route (on the
        # straight line every reading is redundant with its neighbours and drills look too good).
        # the start's value is the first optimisation's first record (no evaluation of its own)
        J: float = math.inf
        terms: Mapping[str, float] | None = None
        used, history, statuses = 0, list[float](), list[PTOStatus]()
        budget = world.budget  # iterations (evaluations under descent="lbfgs")
        while used < budget:
            res = world.optimize(objective, u, budget=min(s.selection_every, budget - used))
            used += world.spent(res)
            if not history:
                J = res.history[0].value
                history.append(J)
            history.extend(r.value for r in res.history[1:])
            statuses.append(res.status)
            improved = res.value < J - _TOL
            x, u, objective, terms, J = res.x, res.u, res.objective, res.terms, min(res.value, J)
            due = world.reselect and rounds == 0  # the model moved: one round whatever the budget
            if used >= budget and not due:
                break
            sel = select_in_loop(context(x, objective), method, belief)
            rounds += 1
            evaluations += sel.info.get("evaluations", 0)
            selection_info = sel.info
            changed = False
            if sel.drills != variance_term(objective).drills:
                trial = objective.replace(
                    "variance", variance_term(objective).with_drills(sel.drills)
                )
                n = s.selection_iters if used >= budget else min(s.selection_iters, budget - used)
                if n >= 1:
                    res2 = world.optimize(trial, sel.u, budget=n)
                    used += world.spent(res2)
                    cand: tuple[Any, ...] = (res2.value, res2.x, res2.u, res2.objective, res2.terms)
                else:
                    cand = (sel.value, sel.x, sel.u, trial, None)
                if cand[0] < J - _TOL:
                    J, x, u, objective, terms = cand
                    changed = True
                    changes += 1
                    history.append(J)
            if not improved and not changed:
                break  # neither the trajectory nor the drills improve
        selection = SelectionDiagnostics(
            method,
            rounds,
            changes,
            evaluations,
            {k: selection_info[k] for k in SelectionDiagnostics.EXTRAS if k in selection_info},
        )
        diagnostics = PlanDiagnostics(
            start=start,
            status=statuses[-1] if statuses else PTOStatus.MAX_ITERATIONS,
            iterations=used,
            history=tuple(history),
            terms=dict(terms) if terms is not None else world.term_values(objective, x, u),
            drill_proposals=rounds,
            drills_accepted=changes,
            selection=selection,
        )
        return PlanOutcome(x, u, variance_term(objective).drills, diagnostics)


def belief_model(world: PlanWorld) -> tuple[float, float]:
    """The planning belief's model as the drill selection sees it: its mean length scale and
    its spectrometer noise-to-signal variance ratio (``GPPTOSettings.reselect``)."""
    kernel = world.belief.kernel
    length = float(np.mean(np.atleast_1d(getattr(kernel, "length_scale", 1.0))))
    signal = float(getattr(kernel, "variance", 1.0))
    return length, float(world.noise[0]) / signal


def model_moved(
    last: tuple[float, float] | None, model: tuple[float, float], tol: float | None
) -> bool:
    """Whether ``model`` differs from ``last`` (the model at the last selection round) by more
    than ``tol``, relative, in either part (never with ``tol=None`` or no last round)."""
    if tol is None or last is None:
        return False
    return any(abs(a - b) > tol * abs(b) for a, b in zip(model, last, strict=True))


def drill_strategy(name: str, drill_test: str = "variance") -> DrillStrategy:
    """The strategy of a ``sensor_selection`` value (validated by the settings); ``drill_test``
    is the perturbation strategy's acceptance test."""
    return PerturbationDrills(drill_test) if name == "perturbation" else SelectionDrills(name)
