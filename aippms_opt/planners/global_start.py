"""GP-PTO's global start (docs/method.md §3, "Global start"): candidate plans, valued, the best
few descended, the best result kept.

The trajectory optimiser descends to the local optimum nearest its start; with fixed
hyperparameters the variance objective is a deterministic path-design problem, and the structure
of a coverage pattern (parallel legs, rings) is one the descent from a straight line does not
reach. :func:`start_candidates` lists the controls of the candidate starts of a horizon of ``T``
steps: the straight line (bent round the obstacles), the previous plan shifted by the executed
step, and every coverage pattern (:mod:`aippms_opt.planners.coverage_paths`: each pattern, leg
orientation, leg count and inset) that fits the ``T`` steps, resampled to them and routed round
the obstacles. :func:`choose_start` values them on the planner's own objective, descends from the
best ``keep`` and returns the best plan seen: a descended one, or the best candidate itself when
no descent improves on it, so the start never loses to the best candidate it was given.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from aippms_opt.errors import PlannerError
from aippms_opt.planners.coverage_paths import PATTERNS, Routes, coverage_paths, crosses, resample

__all__ = [
    "StartCandidate",
    "StartChoice",
    "start_candidates",
    "rank_starts",
    "choose_start",
    "START_INSETS",
]

#: Insets of the coverage candidates (in leg spacings; docs/method.md §4 "Coverage").
START_INSETS = (0.25, 0.5, 0.75)

#: ``descend(u) -> (value, u_new, result)``: a descent from controls ``u`` returning the value
#: and controls of its best plan and whatever the caller wants back with them.
Descend = Callable[[np.ndarray], tuple[float, np.ndarray, Any]]


@dataclass(frozen=True, eq=False)
class StartCandidate:
    """One candidate start: controls ``u [T, 2]`` from the current position and a label."""

    label: str
    u: np.ndarray


@dataclass(frozen=True, eq=False)
class StartChoice:
    """What :func:`choose_start` keeps.

    Attributes
    ----------
    label : str
        The candidate the kept plan started from.
    u : ndarray
        Controls ``[T, 2]`` of the kept plan.
    value : float
        Its objective value (the caller's ``value`` or the descent's).
    start_value : float
        The value of the candidate it started from.
    descended : bool
        Whether ``u`` is a descent result (False: the best candidate itself).
    result : Any
        What the descent returned with it (None when not descended).
    ranked : tuple of (str, float)
        The descended candidates' labels and start values, best first.
    candidates : int
        How many candidates were valued.
    """

    label: str
    u: np.ndarray
    value: float
    start_value: float
    descended: bool
    result: Any
    ranked: tuple[tuple[str, float], ...]
    candidates: int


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
    routes: Routes | None = None,
) -> list[StartCandidate]:
    """The candidate starts of an ``n_steps``-step plan from ``x0`` (module docstring).

    ``straight`` and ``previous`` are the controls ``[n_steps, 2]`` of the straight-line start
    and of the warm start (None: there is none); every coverage pattern that fits is resampled
    to ``n_steps`` equal steps ending at the goal (each at most ``facts.max_speed``), and left
    out when a step would enter an obstacle. ``routes`` (optional) reuses the world's obstacle
    routers from one call to the next.
    """
    x0 = np.asarray(x0, dtype=float)
    straight = np.asarray(straight, dtype=float)
    if straight.shape != (n_steps, 2):
        raise PlannerError(
            f"straight must hold {n_steps} controls of shape (2,), got shape {straight.shape}."
        )
    out = [StartCandidate("straight", straight)]
    if previous is not None:
        previous = np.asarray(previous, dtype=float)
        if previous.shape != (n_steps, 2):
            raise PlannerError(
                f"previous must hold {n_steps} controls of shape (2,), got shape {previous.shape}."
            )
        out.append(StartCandidate("previous", previous))
    if n_steps < 2:
        return out
    goal = np.asarray(facts.goal, dtype=float)
    routes = routes or Routes(facts)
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


def _finite(v: float) -> float:
    return v if math.isfinite(v) else math.inf


def rank_starts(
    candidates: list[StartCandidate], value: Callable[[np.ndarray], float], keep: int
) -> list[tuple[float, StartCandidate]]:
    """The ``keep`` candidates of lowest ``value(u)``, best first (ties: the earlier one; a
    value that is not finite ranks last)."""
    scored = [(_finite(float(value(c.u))), i, c) for i, c in enumerate(candidates)]
    scored.sort(key=lambda t: (t[0], t[1]))
    return [(v, c) for v, _, c in scored[: max(keep, 1)]]


def choose_start(
    candidates: list[StartCandidate],
    value: Callable[[np.ndarray], float],
    descend: Descend,
    keep: int = 3,
) -> StartChoice:
    """Value every candidate by ``value(u)``, descend from the best ``keep`` and keep the best.

    The kept plan is the lowest value among the descents' results and the best candidate itself
    (ties: the earlier descent, then the candidate), so its value is never above the best
    candidate's. A descent whose value is not finite is ignored.
    """
    if not candidates:
        raise PlannerError("choose_start needs at least one candidate (the straight line).")
    if isinstance(keep, bool) or not isinstance(keep, int) or keep < 1:
        raise PlannerError(f"keep must be an integer >= 1, got {keep!r}.")
    ranked = rank_starts(candidates, value, keep)
    v0, c0 = ranked[0]
    best = StartChoice(c0.label, c0.u, v0, v0, False, None, (), len(candidates))
    for v, c in ranked:
        if not math.isfinite(v):
            break  # the rest cannot be valued either
        value_d, u_d, result = descend(c.u)
        value_d = _finite(float(value_d))
        if value_d < best.value:
            best = StartChoice(c.label, np.asarray(u_d), value_d, v, True, result, (), 0)
    return StartChoice(
        best.label,
        best.u,
        best.value,
        best.start_value,
        best.descended,
        best.result,
        tuple((c.label, v) for v, c in ranked),
        len(candidates),
    )
