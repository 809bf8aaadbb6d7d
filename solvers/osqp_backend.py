"""OSQP backend: the sparse QP of :mod:`.qp` through OSQP's own API.

The box bounds are two-sided rows, the linear rows of ``E`` and ``F`` one-sided rows; a norm ball
arrives as its inscribed polygon (``ball_sides``, see :func:`~aippms_opt.solvers.solve_lq`). One
``osqp.OSQP`` object is set up per (thread, shape, bound mask, rows, settings) and kept in a small
LRU cache; later calls only ``update`` the vectors (and the matrices when their values changed,
which costs a numerical refactorisation), so the optimiser's repeated descent problems reuse the
symbolic factorisation and warm-start from the previous solution.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import osqp

from aippms_opt.errors import CapabilityError

from . import qp
from .cache import SetupCache, settings_key
from .options import merge_options
from .problem import LQProblem
from .solution import LQSolution, LQStatus

__all__ = ["DEFAULTS", "check_options", "solve", "status_from_osqp"]

#: Our defaults: tight tolerances with polishing (an exact KKT solve on the detected active set).
DEFAULTS: dict[str, Any] = {
    "eps_abs": 1e-9,
    "eps_rel": 1e-9,
    "polishing": True,
    "polish_refine_iter": 10,
    "max_iter": 20000,
    "verbose": False,
    "warm_starting": True,
}
#: Every OSQP setting may also be passed through by name.
OSQP_SETTINGS = tuple(k for k in vars(osqp.OSQP().ext.OSQPSettings) if not k.startswith("_"))
CACHE_SIZE = 16

_S = osqp.SolverStatus
_STATUS = {
    _S.OSQP_SOLVED: LQStatus.OPTIMAL,
    _S.OSQP_SOLVED_INACCURATE: LQStatus.INACCURATE,
    _S.OSQP_PRIMAL_INFEASIBLE: LQStatus.INFEASIBLE,
    _S.OSQP_PRIMAL_INFEASIBLE_INACCURATE: LQStatus.INFEASIBLE,
    _S.OSQP_DUAL_INFEASIBLE: LQStatus.INFEASIBLE,
    _S.OSQP_DUAL_INFEASIBLE_INACCURATE: LQStatus.INFEASIBLE,
    _S.OSQP_MAX_ITER_REACHED: LQStatus.MAX_ITERATIONS,
    _S.OSQP_TIME_LIMIT_REACHED: LQStatus.MAX_ITERATIONS,
}


def status_from_osqp(status_val: int) -> LQStatus:
    """Map OSQP's status value to the shared vocabulary (unknown values are solver errors)."""
    try:
        return _STATUS.get(_S(status_val), LQStatus.SOLVER_ERROR)
    except ValueError:
        return LQStatus.SOLVER_ERROR


def check_options(options: dict[str, Any]) -> dict[str, Any]:
    """Our defaults updated with the caller's OSQP settings (any OSQP setting name)."""
    return merge_options("osqp", options, DEFAULTS, OSQP_SETTINGS)


@dataclass
class _Entry:
    solver: osqp.OSQP
    P_data: np.ndarray
    A_data: np.ndarray


_cache: SetupCache[_Entry] = SetupCache(CACHE_SIZE)


def solve(
    problem: LQProblem,
    warm_start: tuple[np.ndarray, np.ndarray] | None,
    settings: dict[str, Any],
) -> LQSolution:
    """Solve with OSQP (see :func:`aippms_opt.solvers.solve_lq`)."""
    t0 = time.perf_counter()
    T, n, m = problem.T, problem.n, problem.m
    lo, hi = qp.flat_bounds(problem)
    bounded = np.isfinite(lo) | np.isfinite(hi)
    bkey = qp.index_key(bounded)
    p, r, _ = qp.row_shape(problem)  # a ball arrives here as polygon rows (registry)
    P_pat = qp.cost_pattern(T, n, m, True)
    A_pat = qp.constraint_pattern(T, n, m, bkey, b"", p, r)
    P_data = P_pat.data(qp.cost_values(problem))
    A_data = A_pat.data(qp.constraint_values(problem))
    c = qp.linear_cost(problem)
    rhs = qp.dynamics_rhs(problem)
    lin = qp.linear_rhs(problem)
    lower = np.concatenate((rhs, lo[bounded], np.full(lin.size, -np.inf)))
    upper = np.concatenate((rhs, hi[bounded], lin))

    key = SetupCache.key(T, n, m, bkey, p, r, settings_key(settings))
    entry = _cache.get(key)
    if entry is None:
        solver = osqp.OSQP()
        try:
            solver.setup(P_pat.csc(P_data), c, A_pat.csc(A_data), lower, upper, **settings)
        except Exception as exc:  # noqa: BLE001 - OSQP raises its own types for bad settings
            raise CapabilityError(
                f"OSQP rejected the settings {settings}: {type(exc).__name__} {exc}; see OSQP's "
                "solver-settings documentation for the valid values"
            ) from exc
        entry = _Entry(solver, P_data, A_data)
        _cache.put(key, entry)
    else:
        update: dict[str, Any] = {"q": c, "l": lower, "u": upper}
        if not np.array_equal(P_data, entry.P_data):
            update["Px"] = P_data
            entry.P_data = P_data
        if not np.array_equal(A_data, entry.A_data):
            update["Ax"] = A_data
            entry.A_data = A_data
        entry.solver.update(**update)
    if warm_start is not None:  # primal and the duals that make it stationary
        y, mu = qp.dual_estimate(problem, *warm_start)
        duals = np.concatenate((y, mu.ravel()[bounded], np.zeros(lin.size)))
        entry.solver.warm_start(x=qp.stack(*warm_start), y=duals)
    try:
        result = entry.solver.solve(raise_error=False)
    except Exception as exc:  # noqa: BLE001 - any native failure becomes a status
        _cache.pop(key)
        return qp.finish(
            problem, None, LQStatus.SOLVER_ERROR, solver="osqp", iterations=0, t0=t0, raw=exc
        )
    status = status_from_osqp(result.info.status_val)
    # At max iterations the last iterate is returned (flagged); an infeasibility certificate is not.
    x = None if status in (LQStatus.INFEASIBLE, LQStatus.SOLVER_ERROR) else result.x
    return qp.finish(
        problem, x, status, solver="osqp", iterations=result.info.iter, t0=t0, raw=result
    )
