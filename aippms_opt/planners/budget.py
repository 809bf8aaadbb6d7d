"""The budget rule of the continuous planners (docs/method.md §3, "Budget accounting").

With ``left`` the energy left and ``k`` planned drills, the horizon is ``T(k) = floor((left - k
drill_cost) / step_cost)`` (:func:`gp_pto_horizon`), so a plan never costs more than ``left``. The
helpers here build a plan's controls under that rule: the straight line to the goal
(:func:`straight_controls`), the initial plan with its drills (:func:`initial_plan`), the warm start
from the rest of the last plan (:func:`warm_start_plan`) and the payment of a drill by steps
(:func:`pay_steps`); and the variance weight that keeps the objective's balance on any lattice
(:func:`variance_weight`).

This module sits below every planner (GP-PTO and Ergodic both import it; it imports no planner).
"""

from __future__ import annotations

import math

import numpy as np

from aippms_opt.sensing import snap_drills

__all__ = [
    "PAPER_LATTICE_POINTS",
    "INTEGRATED_WEIGHT",
    "variance_weight",
    "gp_pto_horizon",
    "straight_controls",
    "pay_steps",
    "reachable",
    "initial_plan",
    "warm_start_plan",
    "bend",
    "BEND",
]

_TOL = 1e-9

#: Lattice points of the paper's world (n = 11): the variance weight q is per this many points.
PAPER_LATTICE_POINTS = 121

#: Weight factor of the integrated variance: the paper's 11 x 11 lattice has 121 points on the
#: unit square, so ``q * 121 * integral / |domain|`` weighs the variance as ``q * trace`` does
#: there (independent of the lattice size, like :func:`variance_weight`).
INTEGRATED_WEIGHT = float(PAPER_LATTICE_POINTS)


def variance_weight(q: float, n_points: int) -> float:
    """The weight of the lattice-variance term: ``q * 121 / n_points``.

    Without the factor the term grows with the number of lattice points (4x at n = 21) while the
    goal weight Q_f stays 1000, and GP-PTO misses the goal beyond n = 11. The factor is exactly 1.0
    at n = 11, so the paper's episodes are unchanged bit for bit.
    """
    return q * (PAPER_LATTICE_POINTS / n_points)


def gp_pto_horizon(left: float, n_drills: int, step_cost: float, drill_cost: float) -> int:
    """Steps affordable with ``n_drills`` drills: ``floor((left - n drill_cost) / step_cost)``."""
    return max(0, math.floor((left - n_drills * drill_cost) / step_cost + _TOL))


def straight_controls(x0: np.ndarray, goal: np.ndarray, T: int, max_speed: float) -> np.ndarray:
    """Constant controls ``(goal - x0) / T`` (clamped to ``max_speed``), ``[T, 2]``."""
    u = (np.asarray(goal, dtype=float) - x0) / T
    norm = float(np.linalg.norm(u))
    if norm > max_speed:
        u *= max_speed / norm
    return np.tile(u, (T, 1))


def pay_steps(
    u: np.ndarray, drills: tuple[int, ...], n_steps: int, max_speed: float, *, mode: str = "end"
) -> tuple[np.ndarray, tuple[int, ...]]:
    """Remove ``n_steps`` controls from ``u`` [T, m] to pay for a drill; re-index ``drills``.

    ``mode="end"`` drops the last ``n_steps`` controls (drills beyond the new end are dropped by
    the caller's snapping). ``mode="slack"`` first merges consecutive controls ``u_i + u_{i+1}``
    whose sum respects ``max_speed`` (the slowest pair first, never removing a drilled state), so
    that every remaining state of the single integrator stays exactly where it was, and drops from
    the end only what cannot be paid so. Drill indices are state indices (1..T).
    """
    u = np.array(u, dtype=float)
    drills = tuple(int(d) for d in drills)
    left = int(n_steps)
    if mode == "slack":
        while left > 0 and len(u) >= 2:
            pair = np.linalg.norm(u[:-1] + u[1:], axis=1)  # pair i merges u_i and u_{i+1}
            blocked = [d - 1 for d in drills if 1 <= d <= len(u) - 1]  # state i+1 is drilled
            pair[blocked] = np.inf
            i = int(np.argmin(pair))
            if pair[i] > max_speed * (1 + 1e-9):
                break
            u[i] = u[i] + u[i + 1]
            u = np.delete(u, i + 1, axis=0)
            drills = tuple(d - 1 if d > i + 1 else d for d in drills)
            left -= 1
    if left > 0:
        u = u[: max(len(u) - left, 0)]
    return u, drills


def reachable(T: int, dist: float, max_speed: float) -> bool:
    """Whether ``T`` steps at ``max_speed`` cover ``dist`` (and ``T >= 1``)."""
    return T >= 1 and T * max_speed >= dist - _TOL


def initial_plan(
    x0: np.ndarray,
    goal: np.ndarray,
    left: float,
    fractions: tuple[float, ...],
    *,
    step_cost: float,
    drill_cost: float,
    max_speed: float,
) -> tuple[np.ndarray, tuple[int, ...]]:
    """docs/method.md §3's initial plan: controls ``[T, 2]`` of the constant-speed line to the
    goal and drills.

    Uses as many of the ``fractions`` drills as keep the goal reachable at full speed (all three
    when the budget allows: ``T = left - 9``); drill ``f`` sits at state ``round(f T)`` in
    ``1..T`` (coincident ones merged, giving their steps back). Empty when no step is affordable.
    """
    dist = float(np.linalg.norm(goal - x0))
    k = len(fractions)
    while k > 0 and not reachable(gp_pto_horizon(left, k, step_cost, drill_cost), dist, max_speed):
        k -= 1
    while True:
        T = gp_pto_horizon(left, k, step_cost, drill_cost)
        if T < 1:
            return np.zeros((0, 2)), ()
        drills = snap_drills([round(f * T) for f in fractions[:k]], range(1, T + 1))
        if len(drills) == k:
            break
        k = len(drills)  # merged drills give their steps back
    return straight_controls(x0, goal, T, max_speed), drills


def warm_start_plan(
    u_last: np.ndarray,
    drills_last: tuple[int, ...],
    x0: np.ndarray,
    goal: np.ndarray,
    left: float,
    *,
    step_cost: float,
    drill_cost: float,
    max_speed: float,
) -> tuple[np.ndarray, tuple[int, ...]]:
    """The rest of the last plan after one executed step, on the horizon of the energy left.

    The first control and a drill at state 1 were executed; the horizon is ``T(remaining
    drills)`` (zero controls appended or the end cut); drills are given back, last first, while
    the goal would be out of reach at full speed. Empty controls when no step is affordable.
    """
    u = u_last[1:]
    drills = tuple(d - 1 for d in drills_last if d >= 2)  # a drill at 1 was just executed
    dist = float(np.linalg.norm(goal - x0))
    T = gp_pto_horizon(left, len(drills), step_cost, drill_cost)
    while drills and not reachable(T, dist, max_speed):
        drills = drills[:-1]  # too tight: give drills back until the goal is reachable
        T = gp_pto_horizon(left, len(drills), step_cost, drill_cost)
    if T < 1:
        return np.zeros((0, 2)), ()
    u = u[:T] if T <= len(u) else np.vstack([u, np.zeros((T - len(u), 2))])
    drills = snap_drills(drills, range(1, T + 1))
    # snapping may merge drills: their energy buys steps back
    T2 = gp_pto_horizon(left, len(drills), step_cost, drill_cost)
    if T2 > T:
        u = np.vstack([u, np.zeros((T2 - T, 2))])
    return u, drills


#: Heading change (radians) of the cold start's controls under ``descent="lbfgs"``
#: (:func:`bend`).
BEND = 0.02


def bend(u: np.ndarray, angle: float = BEND) -> np.ndarray:
    """Planar controls ``u [T, 2]`` turned by ``+angle`` in the first half and ``-angle`` in the
    second: the same speeds (limits kept), the end moved by ``O(angle^2)``.

    The straight line to the goal is often a symmetric saddle of the variance (the line from a
    corner to the opposite one is the unit square's axis of symmetry): its gradient has no
    component across the line, and a quasi-Newton descent from it stays on it. A small bend
    breaks the symmetry.
    """
    T = len(u)
    a = np.where(np.arange(T) < T // 2, angle, -angle)
    c, s = np.cos(a), np.sin(a)
    return np.column_stack((c * u[:, 0] - s * u[:, 1], s * u[:, 0] + c * u[:, 1]))
