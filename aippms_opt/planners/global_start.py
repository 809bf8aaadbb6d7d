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
from collections.abc import Callable, Sequence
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

#: ``descend(candidate) -> (value, u_new, result)``: a descent from a candidate start returning
#: the value and controls of its best plan and whatever the caller wants back with them.
Descend = Callable[["StartCandidate"], tuple[float, np.ndarray, Any]]

#: ``value(candidate) -> float``: the objective of a candidate start as it is.
Value = Callable[["StartCandidate"], float]


@dataclass(frozen=True, eq=False)
class StartCandidate:
    """One candidate start: controls ``u [T, 2]`` from the current position, the planned drills
    (states in ``1..T``) and a label."""

    label: str
    u: np.ndarray
    drills: tuple[int, ...] = ()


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
    start : StartCandidate
        The candidate the kept plan started from (its drills are the kept plan's when it was
        not descended).
    """

    label: str
    u: np.ndarray
    value: float
    start_value: float
    descended: bool
    result: Any
    ranked: tuple[tuple[str, float], ...]
    candidates: int
    start: StartCandidate


def _checked(start: StartCandidate) -> StartCandidate:
    u = np.asarray(start.u, dtype=float)
    if u.ndim != 2 or u.shape[1] != 2 or len(u) < 1:
        raise PlannerError(
            f"start {start.label!r} must hold controls of shape (T, 2) with T >= 1, got shape "
            f"{u.shape}."
        )
    drills = tuple(int(d) for d in start.drills)
    if any(not 1 <= d <= len(u) for d in drills):
        raise PlannerError(
            f"start {start.label!r}: drills must be states in 1..{len(u)}, got {start.drills!r}."
        )
    return StartCandidate(start.label, u, drills)


def start_candidates(
    facts: Any,
    x0: np.ndarray,
    n_steps: int,
    *,
    starts: Sequence[StartCandidate],
    drills: tuple[int, ...] = (),
    patterns: tuple[str, ...] = PATTERNS,
    insets: tuple[float, ...] = START_INSETS,
    max_legs: int = 40,
    routes: Routes | None = None,
) -> list[StartCandidate]:
    """The candidate starts of an ``n_steps``-step plan from ``x0`` (module docstring).

    ``starts`` come first, as given (e.g. the straight line and the warm start, each with its
    own horizon and drills); then every coverage pattern that fits ``n_steps`` steps of
    ``facts.max_speed``, resampled to ``n_steps`` equal steps ending at the goal, with
    ``drills``, and left out when a step would enter an obstacle. ``routes`` (optional) reuses
    the world's obstacle routers from one call to the next.
    """
    x0 = np.asarray(x0, dtype=float)
    out = [_checked(s) for s in starts]
    if not out:
        raise PlannerError("start_candidates needs at least one start (the straight line).")
    if n_steps < 2:
        return out
    if any(not 1 <= d <= n_steps for d in drills):
        raise PlannerError(f"drills must be states in 1..{n_steps}, got {drills!r}.")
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
            out.append(StartCandidate(label, u, tuple(drills)))
    return out


def _finite(v: float) -> float:
    return v if math.isfinite(v) else math.inf


def rank_starts(
    candidates: Sequence[StartCandidate], value: Value, keep: int
) -> list[tuple[float, StartCandidate]]:
    """The ``keep`` candidates of lowest ``value(candidate)``, best first (ties: the earlier
    one; a value that is not finite ranks last)."""
    scored = [(_finite(float(value(c))), i, c) for i, c in enumerate(candidates)]
    scored.sort(key=lambda t: (t[0], t[1]))
    return [(v, c) for v, _, c in scored[: max(keep, 1)]]


def choose_start(
    candidates: Sequence[StartCandidate],
    value: Value,
    descend: Descend,
    keep: int = 3,
) -> StartChoice:
    """Value every candidate by ``value(candidate)``, descend from the best ``keep`` and keep
    the best.

    The kept plan is the lowest value among the best candidate itself and the descents' results
    (ties: the candidate, then the earlier descent), so its value is never above the best
    candidate's. A descent whose value is not finite is ignored.
    """
    if not candidates:
        raise PlannerError("choose_start needs at least one candidate (the straight line).")
    if isinstance(keep, bool) or not isinstance(keep, int) or keep < 1:
        raise PlannerError(f"keep must be an integer >= 1, got {keep!r}.")
    ranked = rank_starts(candidates, value, keep)
    v0, c0 = ranked[0]
    kept, kept_value, kept_u, kept_result = c0, v0, c0.u, None
    start_value, descended = v0, False
    for v, c in ranked:
        if not math.isfinite(v):
            break  # the rest cannot be valued either
        value_d, u_d, result = descend(c)
        value_d = _finite(float(value_d))
        if value_d < kept_value:
            kept, kept_value, kept_u, kept_result = c, value_d, np.asarray(u_d), result
            start_value, descended = v, True
    return StartChoice(
        label=kept.label,
        u=kept_u,
        value=kept_value,
        start_value=start_value,
        descended=descended,
        result=kept_result,
        ranked=tuple((c.label, v) for v, c in ranked),
        candidates=len(candidates),
        start=kept,
    )
