"""Sensor selection inside GP-PTO's loop: how many drills, and where (docs/method.md §3).

The paper's rule (``sensor_selection="perturbation"``) proposes one random drill now and then and
keeps it only if the objective drops right after the end steps are cut, which with ``Q_f = 1000``
almost never happens, so a plan keeps the initial plan's drills. The rules here decide the drill
set from zero drills upward under the budget coupling and judge a change after the trajectory has
re-optimised for its new horizon.

Budget coupling. With ``left`` the energy left, ``k`` drills leave ``T(k) = floor((left - k
drill_cost) / step_cost)`` steps (:func:`~aippms_opt.planners.gp_pto.gp_pto_horizon`), so every
selection is affordable by construction. The path that a ``k``-drill plan would follow is the
current plan's route *resampled* to ``T(k)`` steps at equal arc length (same start, same end,
faster or slower; a route too long for ``T(k)`` steps at the speed limit drawn towards the
straight line until it fits): paying for a drill this way keeps the route and the goal, as the
re-optimised trajectory does, where cutting the end steps would not.

Selection methods (each evaluates the planner's own objective, every term included, on the
resampled path of each drill count):

* ``"greedy"``: lazy marginal-gain greedy from no drills over at most ``max_candidates`` (24)
  evenly spread states, adding the best drill while the objective after paying for it falls,
  then single swaps (a drill moved to a neighbouring state or to one of the best-ranked free
  candidates) while they improve (Joshi & Boyd 2009 style local search);
* ``"exact"``: enumeration of every drill set on every affordable drill count when there are at
  most ``max_subsets`` of them (the greedy result otherwise, flagged in the plan info);
* ``"relaxed"``: the convex relaxation of :func:`aippms_opt.sensing.select_relaxed` on the
  lattice-trace selection problem of the longest path (the drills shorten it from its end),
  rounded under the planner's objective (for every affordable count ``k``, the ``k`` largest
  relaxed weights moved to the nearest states of the ``k``-drill path; the best count, zero
  included) and repaired by moving single drills to neighbouring states; its certified lower
  bound on that selection problem is kept in the plan info.

The planner alternates: a few optimiser iterations on the trajectory, a selection round whose
proposal (if it differs from the current drills) is re-optimised for ``selection_iters``
iterations from the paid path and kept only if the objective is then lower; until neither step
improves or the plan's iteration budget is spent.
"""

from __future__ import annotations

import heapq
import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np

from aippms_opt.optim import Objective, SingleIntegrator
from aippms_opt.sensing import DrillProblem, select_relaxed, snap_drills

__all__ = [
    "LOOP_RELAXED_OPTIONS",
    "SENSOR_SELECTIONS",
    "SelectionContext",
    "SelectionResult",
    "resample_controls",
    "select_in_loop",
]

#: ``GPPTOPlanner(sensor_selection=...)`` values.
SENSOR_SELECTIONS = ("perturbation", "greedy", "relaxed", "exact")
#: :func:`~aippms_opt.sensing.select_relaxed` options inside the loop: Frank-Wolfe steps only (an
#: interior-point solve of the cone takes 1-2 s at 20 points, Frank-Wolfe 30-80 ms at 20-60 points
#: for the same certified bound there), no refinement (the loop repairs under its own objective).
LOOP_RELAXED_OPTIONS = {"solver": "frank-wolfe", "fw_iters": 5, "refine_evals": 0}
_TOL = 1e-9


def resample_controls(x: np.ndarray, T: int, max_speed: float) -> np.ndarray:
    """Controls ``[T, d]`` that follow the polyline ``x`` (``[N+1, d]``) at equal arc length.

    Same start and same end. A path longer than ``T`` steps at ``max_speed`` is first drawn
    towards the straight line from its start to its end, ``(1 - l) x + l line`` with the line at
    the same arc-length fractions, by the smallest ``l`` (bisection) whose length fits: the
    ``k``-drill path keeps the goal and as much of the route's shape as the budget allows,
    where following the route as far as it goes would stop short of the goal. Only when the
    straight line itself is too long are the steps clamped at the speed limit (as far as it
    goes).
    """
    x = np.asarray(x, dtype=float)
    if T < 1:
        return np.zeros((0, x.shape[1]))
    seg = np.linalg.norm(np.diff(x, axis=0), axis=1)
    total = float(seg.sum())
    if total <= 1e-12:
        return np.zeros((T, x.shape[1]))
    reach = T * max_speed
    if total > reach:
        frac = np.concatenate([[0.0], np.cumsum(seg)]) / total
        line = x[0] + frac[:, None] * (x[-1] - x[0])

        def length(lam: float) -> float:
            y = (1.0 - lam) * x + lam * line
            return float(np.linalg.norm(np.diff(y, axis=0), axis=1).sum())

        if length(1.0) < reach:
            lo, hi = 0.0, 1.0
            for _ in range(50):  # the length is convex in lam: bisection on "fits"
                mid = 0.5 * (lo + hi)
                lo, hi = (lo, mid) if length(mid) <= reach * (1.0 - 1e-12) else (mid, hi)
            x = (1.0 - hi) * x + hi * line
        else:
            x = line
        seg = np.linalg.norm(np.diff(x, axis=0), axis=1)
        total = float(seg.sum())
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    s = total * np.arange(T + 1) / T
    pts = np.column_stack([np.interp(s, cum, x[:, j]) for j in range(x.shape[1])])
    u = np.diff(pts, axis=0)
    norm = np.linalg.norm(u, axis=1)
    fast = norm > max_speed
    u[fast] *= (max_speed / norm[fast])[:, None]
    return u


@dataclass
class SelectionContext:
    """What a selection round needs: the world's costs, the current objective and route."""

    x0: np.ndarray
    goal: np.ndarray
    left: float
    step_cost: float
    drill_cost: float
    max_speed: float
    dynamics: SingleIntegrator
    objective: Objective
    route: np.ndarray  # states [T+1, 2] of the current plan (the route every horizon follows)
    horizon: Callable[[int], int]
    max_subsets: int = 2000
    max_candidates: int = 24
    swap_candidates: int = 8
    max_swap_evals: int = 24
    relaxed_options: dict[str, Any] = field(default_factory=lambda: dict(LOOP_RELAXED_OPTIONS))
    lattice: np.ndarray | None = None
    spec_var: float = 0.25
    drill_var: float = 1e-9
    #: ``evaluate(objective, x, u)``: how a plan is valued (None: ``objective.value(x, u)``; the
    #: receding horizon values its coarse view)
    evaluate: Callable[[Objective, np.ndarray, np.ndarray], float] | None = None
    evaluations: int = 0
    _paths: dict[int, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    _cache: dict[tuple[int, ...], float] = field(default_factory=dict)

    def reachable(self, k: int) -> bool:
        T = self.horizon(k)
        dist = float(np.linalg.norm(self.goal - self.x0))
        return T >= 1 and T * self.max_speed >= dist - _TOL

    def path(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """The ``k``-drill plan's states and controls (the route resampled to ``T(k)`` steps)."""
        if k not in self._paths:
            u = resample_controls(self.route, self.horizon(k), self.max_speed)
            self._paths[k] = (self.dynamics.rollout(self.x0, u), u)
        return self._paths[k]

    def value(self, drills: tuple[int, ...]) -> float:
        """The planner's objective of ``drills`` on the path of ``len(drills)`` drills."""
        drills = tuple(sorted(drills))
        if drills not in self._cache:
            x, u = self.path(len(drills))
            term = cast(Any, self.objective["variance"]).with_drills(drills)
            objective = self.objective.replace("variance", term)
            if self.evaluate is None:
                self._cache[drills] = objective.value(x, u)
            else:
                self._cache[drills] = self.evaluate(objective, x, u)
            self.evaluations += 1
        return self._cache[drills]

    def max_drills(self) -> int:
        k = 0
        while self.reachable(k + 1) and self.horizon(k + 1) >= k + 1:
            k += 1
        return k


@dataclass(frozen=True)
class SelectionResult:
    """A selection round's proposal: drills on the path of their count, and diagnostics."""

    drills: tuple[int, ...]
    x: np.ndarray
    u: np.ndarray
    value: float
    info: dict[str, Any]


def _map_drills(drills: tuple[int, ...], T_from: int, T_to: int) -> tuple[int, ...]:
    """Drills at the same fraction of a path of ``T_to`` steps (merged when they meet)."""
    if T_to < 1:
        return ()
    return snap_drills([round(d * T_to / max(T_from, 1)) for d in drills], range(1, T_to + 1))


def _spread(T: int, n: int) -> list[int]:
    """At most ``n`` states of ``1..T``, evenly spread (all of them when ``T <= n``)."""
    if T <= n:
        return list(range(1, T + 1))
    return sorted({int(round(v)) for v in np.linspace(1, T, n)})


def _greedy(ctx: SelectionContext) -> tuple[tuple[int, ...], dict[str, Any]]:
    """Lazy greedy from zero drills upward, then single swaps."""
    S: tuple[int, ...] = ()
    F = ctx.value(S)
    kmax = ctx.max_drills()
    stale: dict[float, float] = {}  # last gain per path fraction (lazy upper bounds)
    ranking: list[int] = []
    while len(S) < kmax:
        k = len(S)
        T1 = ctx.horizon(k + 1)
        base = _map_drills(S, ctx.horizon(k), T1)
        if len(base) < k:
            break
        cands = [j for j in _spread(T1, ctx.max_candidates) if j not in base]
        heap = [(-stale.get(round(j / T1, 2), math.inf), j) for j in cands]
        heapq.heapify(heap)
        best_v, best_j, fresh = math.inf, -1, 0
        while heap:
            neg, j = heapq.heappop(heap)
            if best_j >= 0 and -neg <= F - best_v:
                break  # no stale bound can beat the best fresh gain (lazy evaluation)
            v = ctx.value((*base, j))
            fresh += 1
            stale[round(j / T1, 2)] = F - v
            if v < best_v:
                best_v, best_j = v, j
        ranking = sorted(cands, key=lambda j: -stale.get(round(j / T1, 2), -math.inf))
        if best_j < 0 or best_v >= F:
            break  # the objective after paying for one more drill does not fall
        S, F = tuple(sorted((*base, best_j))), best_v
    swaps = evals = 0
    improved = True
    while S and improved and evals < ctx.max_swap_evals:
        improved = False
        T = ctx.horizon(len(S))
        near = sorted({j for d in S for j in (d - 1, d + 1) if 1 <= j <= T} - set(S))
        top = [j for j in ranking if j <= T and j not in S][: ctx.swap_candidates]
        top = near + [j for j in top if j not in near]
        for i, j in itertools.product(range(len(S)), top):
            if evals >= ctx.max_swap_evals:
                break
            trial = tuple(sorted(S[:i] + S[i + 1 :] + (j,)))
            if len(set(trial)) < len(S):
                continue
            evals += 1
            v = ctx.value(trial)
            if v < F - _TOL:
                S, F, improved, swaps = trial, v, True, swaps + 1
                break
    return S, {"swaps": swaps}


def _exact(ctx: SelectionContext) -> tuple[tuple[int, ...], dict[str, Any]] | None:
    """Enumeration over every affordable drill count, or None when too many subsets."""
    kmax = ctx.max_drills()
    total = sum(math.comb(ctx.horizon(k), k) for k in range(kmax + 1))
    if total > ctx.max_subsets:
        return None
    best: tuple[float, tuple[int, ...]] = (ctx.value(()), ())
    for k in range(1, kmax + 1):
        for subset in itertools.combinations(range(1, ctx.horizon(k) + 1), k):
            best = min(best, (ctx.value(subset), subset))
    return best[1], {"subsets": total}


def _relaxed(ctx: SelectionContext, belief: Any) -> tuple[tuple[int, ...], dict[str, Any]]:
    """The relaxation on the longest path's lattice-trace problem, rounded under the planner's
    objective, then single drills moved to neighbouring states."""
    x_full, _ = ctx.path(0)
    assert ctx.lattice is not None  # the relaxed rule runs on the lattice-trace problem
    problem = DrillProblem(
        points=x_full[1:],
        query=ctx.lattice,
        noise_var=ctx.spec_var,
        budget=ctx.left,
        belief=belief,
        drill_var=ctx.drill_var,
        step_cost=ctx.step_cost,
        drill_cost=ctx.drill_cost,
        shorten=True,
    )
    sel = select_relaxed(problem, **ctx.relaxed_options)
    info = {
        "relaxed_bound": sel.bound,
        "relaxed_trace": sel.trace,
        "relaxed_drills": [d + 1 for d in sel.drills],
        "relaxed_solver": sel.info.get("solver"),
        "relaxed_points": x_full[1:].tolist(),  # the selection problem's path, to check the bound
    }
    # rounding: for every affordable count k, the k points of the largest relaxed weights moved
    # to the nearest states of the k-drill path, repaired by moving single drills to neighbouring
    # states while the objective falls; the best count (zero included)
    order = np.argsort(-np.asarray(sel.info["weights"]), kind="stable")
    best: tuple[float, tuple[int, ...]] = (ctx.value(()), ())
    for k in range(1, ctx.max_drills() + 1):
        xk, _ = ctx.path(k)
        pos = x_full[1 + order[:k]]
        nearest = [1 + int(np.argmin(np.linalg.norm(xk[1:] - p, axis=1))) for p in pos]
        S_k = snap_drills(nearest, range(1, ctx.horizon(k) + 1))
        best = min(best, _neighbour_repair(ctx, S_k))
    return best[1], info


def _neighbour_repair(ctx: SelectionContext, S: tuple[int, ...]) -> tuple[float, tuple[int, ...]]:
    """Move single drills to a neighbouring state while the objective falls (bounded)."""
    F = ctx.value(S)
    T = ctx.horizon(len(S))
    evals, improved = 0, True
    while S and improved and evals < ctx.max_swap_evals:
        improved = False
        for i, d in enumerate(S):
            for j in (d - 1, d + 1):
                if not 1 <= j <= T or j in S or evals >= ctx.max_swap_evals:
                    continue
                evals += 1
                trial = tuple(sorted(S[:i] + S[i + 1 :] + (j,)))
                v = ctx.value(trial)
                if v < F - _TOL:
                    S, F, improved = trial, v, True
                    break
            if improved:
                break
    return F, S


def select_in_loop(ctx: SelectionContext, method: str, belief: Any = None) -> SelectionResult:
    """One selection round of ``method`` on the current route (module docstring)."""
    info: dict[str, Any] = {}
    if method == "exact":
        out = _exact(ctx)
        if out is None:
            info["exact"] = False  # too many subsets: the greedy result instead
            drills, extra = _greedy(ctx)
        else:
            info["exact"] = True
            drills, extra = out
    elif method == "relaxed":
        drills, extra = _relaxed(ctx, belief)
    else:
        drills, extra = _greedy(ctx)
    info.update(extra)
    info["evaluations"] = ctx.evaluations
    x, u = ctx.path(len(drills))
    return SelectionResult(drills, x, u, ctx.value(drills), info)
