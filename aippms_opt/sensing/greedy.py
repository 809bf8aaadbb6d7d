"""Marginal-gain greedy selection of the drilled points (``select_drills(problem, "greedy")``).

From the starting drills (default none), each round adds the drill whose selection has the lowest
summed posterior variance among every candidate the budget allows with one drill more (under the
GP-PTO coupling the trajectory shortens by the drill's cost, and drills beyond the new end snap
back to it, as in the paper's perturbation), and stops when no drill lowers it. A bounded
neighbour refinement (:func:`~aippms_opt.sensing.perturbation.refine_drills`) follows. The same
rule, lazily evaluated and judged on the planner's whole objective after re-optimisation, is
GP-PTO's ``sensor_selection="greedy"`` (:mod:`aippms_opt.planners.gp_pto_selection`); the
paper's random proposals are ``"perturbation"``.
"""

from __future__ import annotations

import time
from collections.abc import Iterable

from aippms_opt.errors import ProblemError
from aippms_opt.sensing.perturbation import cached_trace, finish_local_search, snap_drills
from aippms_opt.sensing.problem import (
    DrillProblem,
    DrillSelection,
    single_threaded,
)

__all__ = ["select_greedy"]


@single_threaded
def select_greedy(
    problem: DrillProblem,
    *,
    initial: Iterable[int] = (),
    refine_evals: int = 20,
) -> DrillSelection:
    """Marginal-gain greedy on a fixed trajectory (module docstring); deterministic.

    Parameters
    ----------
    problem
        The selection problem.
    initial
        Feasible starting drills (default none).
    refine_evals
        Evaluation cap of the final neighbour refinement, >= 0 (0 switches it off).
    """
    if isinstance(refine_evals, bool) or not isinstance(refine_evals, int) or refine_evals < 0:
        raise ProblemError(f"refine_evals must be an integer >= 0, got {refine_evals!r}.")
    t0 = time.perf_counter()
    evaluate, cache = cached_trace(problem)

    drills = problem.check(initial)
    value = evaluate(drills)
    rounds = 0
    while len(drills) < problem.max_drills:
        keep = problem.n_keep(len(drills) + 1)
        allowed = [c for c in problem.candidates if c < keep]
        best: tuple[float, tuple[int, ...]] | None = None
        for c in allowed:
            if c in drills:
                continue
            trial = snap_drills((*drills, c), allowed)
            if len(trial) != len(drills) + 1 or not problem.is_feasible(trial):
                continue
            v = evaluate(trial)
            if best is None or v < best[0]:
                best = (v, trial)
        rounds += 1
        if best is None or not best[0] < value:
            break
        value, drills = best
    return finish_local_search(
        problem,
        drills,
        value,
        (evaluate, cache),
        refine_evals=refine_evals,
        method="greedy",
        t0=t0,
        info={"rounds": rounds},
    )
