"""Sensor selection: which trajectory points get the drill (perturbation, greedy, relaxed MIP,
exact).

One problem type (:class:`DrillProblem`: a fixed trajectory, spectrometer noise everywhere, an
energy budget, optionally the GP-PTO coupling in which each drill shortens the trajectory) and one
result type (:class:`DrillSelection`). :func:`select_drills` dispatches to

* ``"perturbation"``: the paper's random proposals, each kept when the variance drops
  (:func:`select_perturbation`);
* ``"greedy"``: marginal-gain greedy, the best drill added while the variance drops
  (:func:`select_greedy`);
* ``"relaxed"``: the convex relaxation with a certified lower bound, rounded and repaired
  (:func:`select_relaxed`);
* ``"exact"``: enumeration of every feasible subset, for small instances (:func:`select_exact`).

The same words name GP-PTO's drill strategies (``GPPTOSettings.sensor_selection``), where each
rule judges the planner's whole objective inside the trajectory optimisation.

Example
-------
>>> import numpy as np
>>> from aippms_opt.sensing import DrillProblem, select_drills
>>> t = np.linspace(0.05, 0.95, 10)
>>> problem = DrillProblem(np.c_[t, t], np.c_[t, 1 - t], noise_var=0.25, budget=16.0)
>>> best = select_drills(problem, "exact")
>>> relaxed = select_drills(problem, "relaxed")
>>> relaxed.bound <= best.trace <= relaxed.trace
True
"""

from __future__ import annotations

from typing import Any

import numpy as np

from aippms_opt.errors import ProblemError
from aippms_opt.sensing.exact import count_selections, select_exact
from aippms_opt.sensing.greedy import select_greedy
from aippms_opt.sensing.perturbation import (
    propose_drill,
    refine_drills,
    select_perturbation,
    snap_drills,
)
from aippms_opt.sensing.problem import DrillProblem, DrillSelection, selection_trace
from aippms_opt.sensing.relaxed import (
    RELAXED_SOLVERS,
    relaxed_value_and_grad,
    select_relaxed,
    spectral_bound,
    whitened_form,
)

__all__ = [
    "METHODS",
    "DrillProblem",
    "DrillSelection",
    "select_drills",
    "selection_trace",
    "select_perturbation",
    "select_greedy",
    "select_relaxed",
    "select_exact",
    "count_selections",
    "snap_drills",
    "propose_drill",
    "refine_drills",
    "spectral_bound",
    "relaxed_value_and_grad",
    "whitened_form",
    "RELAXED_SOLVERS",
]

#: Selection methods accepted by :func:`select_drills`.
METHODS = ("perturbation", "greedy", "relaxed", "exact")


def select_drills(
    problem: DrillProblem,
    method: str = "greedy",
    *,
    rng: np.random.Generator | None = None,
    **options: Any,
) -> DrillSelection:
    """Choose the drilled points of ``problem`` with ``method``.

    Parameters
    ----------
    problem
        The selection problem.
    method
        ``"perturbation"``, ``"greedy"``, ``"relaxed"`` or ``"exact"``.
    rng
        Random source of ``"perturbation"`` (the others are deterministic and reject it).
    **options
        Method options: perturbation ``iterations, p, initial, refine_evals``; greedy
        ``initial, refine_evals``; relaxed ``solver,
        fw_iters, refine_evals``; exact ``max_subsets``. Unknown names raise
        :class:`~aippms_opt.errors.ProblemError`.

    Raises
    ------
    ProblemError
        For an unknown method or option, or a budget below one step (nothing can be visited).
    """
    if not isinstance(problem, DrillProblem):
        raise ProblemError(f"problem must be a DrillProblem, got {type(problem).__name__}.")
    if problem.n_points and problem.n_keep(0) < 1:
        raise ProblemError(
            f"the budget {problem.budget:g} is below one step ({problem.step_cost:g}): no point of "
            "the trajectory can be visited, so there is nothing to drill. Raise the budget to at "
            f"least {problem.step_cost:g}."
        )
    allowed = {
        "perturbation": ("iterations", "p", "initial", "refine_evals"),
        "greedy": ("initial", "refine_evals"),
        "relaxed": ("solver", "fw_iters", "refine_evals"),
        "exact": ("max_subsets",),
    }
    if method not in allowed:
        raise ProblemError(f"unknown method {method!r}; choose one of {METHODS}.")
    unknown = sorted(set(options) - set(allowed[method]))
    if unknown:
        raise ProblemError(
            f"unknown options {unknown} for method {method!r}; valid: {list(allowed[method])}."
        )
    if method == "perturbation":
        return select_perturbation(problem, rng=rng, **options)
    if rng is not None:
        raise ProblemError(
            f"method {method!r} is deterministic; do not pass rng (the random proposals of the "
            "paper are method 'perturbation')."
        )
    if method == "greedy":
        return select_greedy(problem, **options)
    if method == "relaxed":
        return select_relaxed(problem, **options)
    return select_exact(problem, **options)
