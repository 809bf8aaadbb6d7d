"""The paper's random perturbation of the sensor choice (paper section "Sample Selection").

Each iteration, with probability ``p``, a drill is proposed at a uniformly random fraction of the
trajectory and snapped to the nearest candidate point. Paying for it may shorten the trajectory
(``shorten=True``: the last ``drill_cost / step_cost`` points go); drills left beyond the new end
snap back to its last point, and two drills on one point merge (giving their steps back). The
proposal is kept only if the objective drops. An optional short, bounded refinement then moves each
drill to a neighbouring point while that lowers the objective (the discrete counterpart of the
original's bounded L-BFGS on drill fractions: drills sit on trajectory points, docs/method.md §3).

The helpers :func:`snap_drills` and :func:`propose_drill` are pure and shared with the GP-PTO
planner, which runs the same rule inside its trajectory optimiser.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Sequence
from typing import Any

import numpy as np

from aippms_opt.errors import ProblemError
from aippms_opt.sensing.problem import (
    DrillProblem,
    DrillSelection,
    finish_selection,
    single_threaded,
    trace_given_noise,
)

__all__ = ["snap_drills", "propose_drill", "refine_drills", "select_perturbation"]


def snap_drills(drills: Iterable[int], allowed: Sequence[int]) -> tuple[int, ...]:
    """Move every drill to the nearest index in ``allowed`` (sorted), merge duplicates.

    Ties go to the lower index. Returns the sorted, distinct drills (empty if ``allowed`` is).
    """
    idx = np.asarray(allowed, dtype=int)
    if idx.size == 0:
        return ()
    out = set()
    for d in drills:
        pos = int(np.searchsorted(idx, d))
        if pos == 0:
            out.add(int(idx[0]))
        elif pos == idx.size:
            out.add(int(idx[-1]))
        else:
            lo, hi = int(idx[pos - 1]), int(idx[pos])
            out.add(lo if d - lo <= hi - d else hi)
    return tuple(sorted(out))


def propose_drill(allowed: Sequence[int], rng: np.random.Generator) -> int:
    """A drill at a uniformly random fraction of the span of ``allowed``, snapped to it."""
    if len(allowed) == 0:
        raise ProblemError("propose_drill needs at least one allowed index; got none.")
    if not isinstance(rng, np.random.Generator):
        raise ProblemError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}.")
    lo, hi = int(allowed[0]), int(allowed[-1])
    target = lo + rng.random() * (hi - lo)
    return snap_drills([int(round(target))], allowed)[0]


def refine_drills(
    drills: tuple[int, ...],
    value: float,
    allowed: Sequence[int],
    evaluate: Callable[[tuple[int, ...]], float],
    *,
    max_evals: int = 20,
) -> tuple[tuple[int, ...], float, int]:
    """Bounded coordinate search: move single drills to neighbouring allowed points.

    Sweeps over the drills, trying the previous and the next free allowed index of each, and keeps
    a move when ``evaluate`` drops; stops after a sweep without improvement or ``max_evals``
    evaluations. Returns ``(drills, value, evaluations)``.
    """
    allowed = [int(a) for a in allowed]
    pos = {a: i for i, a in enumerate(allowed)}
    current, evals, improved = list(drills), 0, True
    while improved and evals < max_evals:
        improved = False
        for j in range(len(current)):
            for step in (-1, 1):
                if evals >= max_evals:
                    break
                i = pos.get(current[j])
                if i is None or not 0 <= i + step < len(allowed):
                    continue
                cand = allowed[i + step]
                if cand in current:
                    continue
                trial = tuple(sorted(current[:j] + [cand] + current[j + 1 :]))
                evals += 1
                v = evaluate(trial)
                if v < value:
                    current, value, improved = list(trial), v, True
                    break
    return tuple(sorted(current)), value, evals


def cached_trace(
    problem: DrillProblem,
) -> tuple[Callable[[tuple[int, ...]], float], dict[tuple[int, ...], float]]:
    """``F`` of a drill tuple, memoised: returns ``(evaluate, cache)``; ``len(cache)`` counts the
    distinct selections evaluated."""
    cache: dict[tuple[int, ...], float] = {}

    def evaluate(d: tuple[int, ...]) -> float:
        if d not in cache:
            noise = np.full(problem.n_keep(len(d)), problem.noise_var)
            noise[list(d)] = problem.drill_var
            cache[d] = trace_given_noise(problem, noise)
        return cache[d]

    return evaluate, cache


def refine_selection(
    problem: DrillProblem,
    drills: tuple[int, ...],
    value: float,
    evaluate: Callable[[tuple[int, ...]], float],
    refine_evals: int,
) -> tuple[tuple[int, ...], float, int]:
    """:func:`refine_drills` over the points a selection of this size keeps (nothing to do without
    drills or with ``refine_evals = 0``). Returns ``(drills, value, evaluations)``."""
    if not (refine_evals and drills):
        return drills, value, 0
    allowed = [c for c in problem.candidates if c < problem.n_keep(len(drills))]
    return refine_drills(drills, value, allowed, evaluate, max_evals=refine_evals)


def finish_local_search(
    problem: DrillProblem,
    drills: tuple[int, ...],
    value: float,
    evaluator: tuple[Callable[[tuple[int, ...]], float], dict[tuple[int, ...], float]],
    *,
    refine_evals: int,
    method: str,
    t0: float,
    info: dict[str, Any],
) -> DrillSelection:
    """The selection of a local search without a bound: ``drills`` refined
    (:func:`refine_selection`) with the :func:`cached_trace` ``evaluator``; ``info`` gains
    ``refine_evaluations`` and ``evaluations`` (distinct selections evaluated)."""
    evaluate, cache = evaluator
    drills, value, used = refine_selection(problem, drills, value, evaluate, refine_evals)
    info = {**info, "refine_evaluations": used, "evaluations": len(cache)}
    return finish_selection(problem, drills, value, bound=None, method=method, t0=t0, info=info)


@single_threaded
def select_perturbation(
    problem: DrillProblem,
    *,
    rng: np.random.Generator | None = None,
    iterations: int = 100,
    p: float = 1.0,
    initial: Iterable[int] = (),
    refine_evals: int = 20,
) -> DrillSelection:
    """The paper's random perturbation on a fixed trajectory (``select_drills(problem,
    "perturbation")``).

    Parameters
    ----------
    problem
        The selection problem.
    rng
        Source of every random choice (default ``numpy.random.default_rng(0)``).
    iterations
        Perturbation iterations, >= 0.
    p
        Probability of a proposal per iteration, in [0, 1]. The paper uses 0.1 per *optimiser*
        iteration; standing alone there is no optimiser step in between, so the default proposes
        every iteration.
    initial
        Feasible starting drills (default none).
    refine_evals
        Evaluation cap of the final neighbour refinement, >= 0 (0 switches it off).
    """
    for name, count in (("iterations", iterations), ("refine_evals", refine_evals)):
        if isinstance(count, bool) or not isinstance(count, int) or count < 0:
            raise ProblemError(f"{name} must be an integer >= 0, got {count!r}.")
    try:
        p = float(p)
    except (TypeError, ValueError) as exc:
        raise ProblemError(f"p must be a probability in [0, 1], got {p!r}.") from exc
    if not 0.0 <= p <= 1.0:
        raise ProblemError(f"p must be a probability in [0, 1], got {p!r}.")
    if rng is None:
        rng = np.random.default_rng(0)
    elif not isinstance(rng, np.random.Generator):
        raise ProblemError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}.")
    t0 = time.perf_counter()
    evaluate, cache = cached_trace(problem)

    drills = problem.check(initial)
    value = evaluate(drills)
    proposals = accepted = 0
    for _ in range(iterations):
        if rng.random() >= p:
            continue
        keep = problem.n_keep(len(drills) + 1)
        allowed = [c for c in problem.candidates if c < keep] if keep > 0 else []
        if not allowed:
            continue
        proposals += 1
        trial = snap_drills((*drills, propose_drill(allowed, rng)), allowed)
        if trial == drills or not problem.is_feasible(trial):
            continue
        v = evaluate(trial)
        if v < value:
            drills, value, accepted = trial, v, accepted + 1
    return finish_local_search(
        problem,
        drills,
        value,
        (evaluate, cache),
        refine_evals=refine_evals,
        method="perturbation",
        t0=t0,
        info={"proposals": proposals, "accepted": accepted},
    )
