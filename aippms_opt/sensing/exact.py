"""Exact drill selection by enumeration: every feasible subset, for small instances (test oracle).

For ``k = 0 .. max_drills`` drills, every ``k``-subset of the candidates inside the kept prefix
``n_keep(k)`` is evaluated with :func:`~aippms_opt.sensing.problem.selection_trace`'s formula; the
smallest trace wins (ties: the lexicographically first selection with the fewest drills). The
result's ``bound`` is its own trace: it is the optimum.
"""

from __future__ import annotations

import itertools
import math
import time

import numpy as np

from aippms_opt.errors import ProblemError
from aippms_opt.sensing.problem import (
    DrillProblem,
    DrillSelection,
    finish_selection,
    single_threaded,
    trace_given_noise,
)

__all__ = ["count_selections", "select_exact"]

#: Default cap on the number of evaluated subsets.
MAX_SUBSETS = 200_000


def count_selections(problem: DrillProblem) -> int:
    """Number of feasible selections (the empty one included)."""
    total = 0
    for k in range(problem.max_drills + 1):
        keep = problem.n_keep(k)
        total += math.comb(sum(c < keep for c in problem.candidates), k)
    return total


@single_threaded
def select_exact(problem: DrillProblem, *, max_subsets: int = MAX_SUBSETS) -> DrillSelection:
    """The best feasible selection by enumeration.

    Parameters
    ----------
    problem
        The selection problem.
    max_subsets
        Refuse instances with more feasible subsets than this (>= 1).

    Raises
    ------
    ProblemError
        If the instance has more than ``max_subsets`` feasible selections.
    """
    if isinstance(max_subsets, bool) or not isinstance(max_subsets, int) or max_subsets < 1:
        raise ProblemError(f"max_subsets must be an integer >= 1, got {max_subsets!r}.")
    total = count_selections(problem)
    if total > max_subsets:
        raise ProblemError(
            f"exact enumeration of this instance needs {total} evaluations > max_subsets "
            f"{max_subsets}; use method='relaxed' or 'greedy', fewer candidates, or raise "
            "max_subsets."
        )
    t0 = time.perf_counter()
    best: tuple[float, tuple[int, ...]] | None = None
    for k in range(problem.max_drills + 1):
        keep = problem.n_keep(k)
        base = np.full(keep, problem.noise_var)
        for subset in itertools.combinations([c for c in problem.candidates if c < keep], k):
            noise = base.copy()
            noise[list(subset)] = problem.drill_var
            value = trace_given_noise(problem, noise)
            if best is None or value < best[0]:
                best = (value, subset)
    assert best is not None  # k = 0 is always feasible
    value, drills = best
    return finish_selection(
        problem, drills, value, bound=value, method="exact", t0=t0, info={"evaluations": total}
    )
