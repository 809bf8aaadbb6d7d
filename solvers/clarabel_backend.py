"""Clarabel backend: the sparse QP of :mod:`.qp` through Clarabel's interior-point method.

Clarabel's form is ``min 1/2 x'Px + q'x`` s.t. ``Ax + s = b``, ``s`` in a product of cones: the
dynamics rows go in the zero cone, and each finite bound becomes one nonnegative-cone row (``v_i + s
= v_max_i`` or ``-v_i + s = -v_min_i``), as does each linear row of ``E`` and ``F``; a norm ball is
one second-order cone per stage, taken natively. One solver is built per (thread, shape, bound mask,
settings) and later calls ``update`` its data (presolve is off so that updates are allowed). An
interior-point method cannot use a warm start, so none is taken.
"""

from __future__ import annotations

import time
from typing import Any

import clarabel
import numpy as np

from aippms_opt.errors import CapabilityError

from . import qp
from .cache import SetupCache, settings_key
from .options import merge_options
from .problem import LQProblem
from .solution import LQSolution, LQStatus

__all__ = ["DEFAULTS", "check_options", "solve", "status_from_clarabel"]

#: Our defaults: tolerances two orders tighter than Clarabel's 1e-8.
DEFAULTS: dict[str, Any] = {
    "tol_gap_abs": 1e-10,
    "tol_gap_rel": 1e-10,
    "tol_feas": 1e-10,
    "max_iter": 200,
    "verbose": False,
}
_FIXED = {"presolve_enable": False, "input_sparse_dropzeros": False}
CLARABEL_SETTINGS = tuple(
    k for k in dir(clarabel.DefaultSettings()) if not k.startswith("_") and k not in _FIXED
)
CACHE_SIZE = 16

_STATUS = {
    "Solved": LQStatus.OPTIMAL,
    "AlmostSolved": LQStatus.INACCURATE,
    "PrimalInfeasible": LQStatus.INFEASIBLE,
    "DualInfeasible": LQStatus.INFEASIBLE,
    "AlmostPrimalInfeasible": LQStatus.INFEASIBLE,
    "AlmostDualInfeasible": LQStatus.INFEASIBLE,
    "MaxIterations": LQStatus.MAX_ITERATIONS,
    "MaxTime": LQStatus.MAX_ITERATIONS,
}


def status_from_clarabel(status: object) -> LQStatus:
    """Map a Clarabel status (enum or its name) to the shared vocabulary."""
    name = str(status).split(".")[-1]
    return _STATUS.get(name, LQStatus.SOLVER_ERROR)


def check_options(options: dict[str, Any]) -> dict[str, Any]:
    """Our defaults updated with the caller's Clarabel settings (any ``DefaultSettings`` field)."""
    return merge_options("clarabel", options, DEFAULTS, CLARABEL_SETTINGS)


def _settings(settings: dict[str, Any]) -> clarabel.DefaultSettings:
    s = clarabel.DefaultSettings()
    for k, v in {**settings, **_FIXED}.items():
        setattr(s, k, v)
    return s


_cache: SetupCache[clarabel.DefaultSolver] = SetupCache(CACHE_SIZE)


def solve(
    problem: LQProblem,
    warm_start: tuple[np.ndarray, np.ndarray] | None,
    settings: dict[str, Any],
) -> LQSolution:
    """Solve with Clarabel (see :func:`aippms_opt.solvers.solve_lq`); ``warm_start`` is ignored."""
    t0 = time.perf_counter()
    T, n, m = problem.T, problem.n, problem.m
    lo, hi = qp.flat_bounds(problem)
    upper, lower = np.isfinite(hi), np.isfinite(lo)
    ukey, lkey = qp.index_key(upper), qp.index_key(lower)
    p, r, ball = qp.row_shape(problem)
    P_pat = qp.cost_pattern(T, n, m, True)
    A_pat = qp.constraint_pattern(T, n, m, ukey, lkey, p, r, ball)
    P_data = P_pat.data(qp.cost_values(problem))
    A_data = A_pat.data(qp.constraint_values(problem))
    c = qp.linear_cost(problem)
    rhs = qp.dynamics_rhs(problem)
    b = np.concatenate((rhs, hi[upper], -lo[lower], qp.linear_rhs(problem), qp.ball_rhs(problem)))
    cones = [clarabel.ZeroConeT(rhs.size)]
    n_nonneg = b.size - rhs.size - (T * (m + 1) if ball else 0)
    if n_nonneg:
        cones.append(clarabel.NonnegativeConeT(n_nonneg))
    if ball:
        cones += [clarabel.SecondOrderConeT(m + 1)] * T

    key = SetupCache.key(T, n, m, ukey, lkey, p, r, ball, settings_key(settings))
    solver = _cache.get(key)
    if solver is None:
        try:
            solver = clarabel.DefaultSolver(
                P_pat.csc(P_data), c, A_pat.csc(A_data), b, cones, _settings(settings)
            )
        except BaseException as exc:  # noqa: BLE001 - Rust panics surface as BaseException
            if isinstance(exc, KeyboardInterrupt | SystemExit):
                raise
            raise CapabilityError(
                f"Clarabel rejected the settings {settings}: {type(exc).__name__} {exc}"
            ) from exc
        _cache.put(key, solver)
    else:
        solver.update(P=P_data, q=c, A=A_data, b=b)
    try:
        result = solver.solve()
    except BaseException as exc:  # noqa: BLE001 - Rust panics surface as BaseException
        if isinstance(exc, KeyboardInterrupt | SystemExit):
            raise
        _cache.pop(key)
        return qp.finish(
            problem, None, LQStatus.SOLVER_ERROR, solver="clarabel", iterations=0, t0=t0, raw=exc
        )
    status = status_from_clarabel(result.status)
    x = None if status in (LQStatus.INFEASIBLE, LQStatus.SOLVER_ERROR) else np.asarray(result.x)
    return qp.finish(
        problem, x, status, solver="clarabel", iterations=result.iterations, t0=t0, raw=result
    )
