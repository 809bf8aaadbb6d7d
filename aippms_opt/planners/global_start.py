"""GP-PTO's global start (docs/method.md §3, "Global start"): candidate initial plans.

The trajectory optimiser descends to the local optimum nearest its start; with fixed
hyperparameters the variance objective is a deterministic path-design problem, and the structure
of a coverage pattern (parallel legs, rings) is one the descent from a straight line does not
reach. :func:`start_candidates` lists the controls of the candidate starts for a horizon of ``T``
steps: the straight line (bent round the obstacles), the previous plan shifted by the executed
step, and every coverage pattern (:mod:`aippms_opt.planners.coverage_paths`: each pattern, leg
orientation, leg count and inset) that fits the ``T`` steps, resampled to them and routed round
the obstacles; :func:`rank_starts` values them on the planner's own objective and keeps the best
few, from which the planner descends.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from aippms_opt.planners.coverage_paths import PATTERNS, Routes, coverage_paths, crosses, resample

__all__ = ["StartCandidate", "start_candidates", "rank_starts", "START_INSETS"]

#: Insets of the coverage candidates (in leg spacings; docs/method.md §4 "Coverage").
START_INSETS = (0.25, 0.5, 0.75)


@dataclass(frozen=True, eq=False)
class StartCandidate:
    """One candidate start: controls ``u [T, 2]`` from the current position and a label."""

    label: str
    u: np.ndarray


def start_candidates(
    facts: Any,
    x0: np.ndarray,
    n_steps: int,
    *,
    straight: np.ndarray,
    previous: np.ndarray | None = None,
    patterns: tuple[str, ...] = PATTERNS,
    insets: tuple[float, ...] = START_INSETS,
    max_legs: int = 40,
) -> list[StartCandidate]:
    """The candidate starts of an ``n_steps``-step plan from ``x0`` (module docstring).

    ``straight`` and ``previous`` are the controls ``[n_steps, 2]`` of the straight-line start
    and of the warm start (None: there is none); every coverage pattern that fits is resampled
    to ``n_steps`` equal steps ending at the goal, and left out when a step would enter an
    obstacle.
    """
    x0 = np.asarray(x0, dtype=float)
    out = [StartCandidate("straight", np.asarray(straight, dtype=float))]
    if previous is not None and len(previous) == n_steps:
        out.append(StartCandidate("previous", np.asarray(previous, dtype=float)))
    if n_steps < 2:
        return out
    goal = np.asarray(facts.goal, dtype=float)
    routes = Routes(facts)
    for pattern in patterns:
        for c in coverage_paths(
            pattern, facts, x0, goal, n_steps, insets=insets, max_legs=max_legs, routes=routes
        ):
            pts = resample(c.path, n_steps)
            if facts.obstacles and crosses(x0, pts, facts.obstacles):
                continue
            u = np.diff(np.vstack([x0[None], pts]), axis=0)
            label = f"{pattern} {'xy'[c.axis]} legs={c.legs} inset={c.inset:g}"
            out.append(StartCandidate(label, u))
    return out


def rank_starts(
    candidates: list[StartCandidate], value: Callable[[np.ndarray], float], keep: int
) -> list[tuple[float, StartCandidate]]:
    """The ``keep`` candidates of lowest ``value(u)``, best first (ties: the earlier one)."""
    scored = [(float(value(c.u)), i, c) for i, c in enumerate(candidates)]
    scored.sort(key=lambda t: (t[0], t[1]))
    return [(v, c) for v, _, c in scored[: max(keep, 1)]]
