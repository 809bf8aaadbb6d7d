"""cvxpy backend: the LQ problem built once per shape from ``cp.Parameter``s (DPP-compliant).

Time-varying matrices enter entry by entry: each is a column of a ``[T, n*n]`` parameter that
multiplies a column of the state or control trajectory, so every constraint and cost term is
vectorised over the horizon and the problem is DPP-compliant (cvxpy canonicalises it once and
afterwards only re-applies the parameter map):

    z[1:, i] == sum_j A[:, i, j] * z[:-1, j] + sum_k B[:, i, k] * v[:, k]
    1/2 z_t' Q_t z_t = 1/2 |F_t z_t|^2  with  F_t' F_t = Q_t  (F from an eigendecomposition)

A quadratic form with a parameter matrix is not DPP; the square-root factor is. The linear rows
``E_t v_t <= e_t`` and ``F_t z_t <= f_t`` enter the same way, and the norm ball natively as
``cp.norm(v - c, 2, axis=1) <= rho`` (a second-order cone for the inner solver).
"""

from __future__ import annotations

import functools
import time
import warnings
from dataclasses import dataclass
from typing import Any, cast

import cvxpy as cp
import numpy as np

from aippms_opt.errors import CapabilityError, SolverNotAvailableError

from . import qp
from .cache import SetupCache
from .options import merge_options
from .problem import LQProblem
from .solution import LQSolution, LQStatus

__all__ = ["DEFAULTS", "INNER_DEFAULTS", "check_options", "solve", "status_from_cvxpy"]

#: ``inner``: the cvxpy solver name; ``solver_options``: passed to it (over INNER_DEFAULTS).
DEFAULTS: dict[str, Any] = {"inner": "CLARABEL", "solver_options": None, "verbose": False}
#: Tight tolerances per inner solver (others run with their own defaults).
INNER_DEFAULTS: dict[str, dict[str, Any]] = {
    "CLARABEL": {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10},
    "OSQP": {"eps_abs": 1e-9, "eps_rel": 1e-9, "polishing": True, "max_iter": 20000},
    "SCS": {"eps_abs": 1e-9, "eps_rel": 1e-9, "max_iters": 100000},
}
CACHE_SIZE = 16

_STATUS: dict[str | None, LQStatus] = {
    cp.OPTIMAL: LQStatus.OPTIMAL,
    cp.OPTIMAL_INACCURATE: LQStatus.INACCURATE,
    cp.INFEASIBLE: LQStatus.INFEASIBLE,
    cp.INFEASIBLE_INACCURATE: LQStatus.INFEASIBLE,
    cp.UNBOUNDED: LQStatus.INFEASIBLE,
    cp.UNBOUNDED_INACCURATE: LQStatus.INFEASIBLE,
    cp.USER_LIMIT: LQStatus.MAX_ITERATIONS,
}


def status_from_cvxpy(status: str | None) -> LQStatus:
    """Map a cvxpy problem status to the shared vocabulary."""
    return _STATUS.get(status, LQStatus.SOLVER_ERROR)


def check_options(options: dict[str, Any]) -> dict[str, Any]:
    """Check ``inner`` (an installed cvxpy solver) and ``solver_options`` (a mapping)."""
    merged = merge_options("cvxpy", options, DEFAULTS)
    inner = str(merged["inner"]).upper()
    installed = _installed()
    if inner not in installed:
        raise SolverNotAvailableError(
            f"cvxpy inner solver {merged['inner']!r} is not installed; installed: "
            f"{', '.join(installed)}"
        )
    extra = merged["solver_options"] or {}
    if not isinstance(extra, dict):
        raise CapabilityError(f"cvxpy solver_options must be a dict; got {type(extra).__name__}")
    merged["inner"] = inner
    merged["solver_options"] = {**INNER_DEFAULTS.get(inner, {}), **extra}
    return merged


@functools.lru_cache(maxsize=1)
def _installed() -> tuple[str, ...]:
    """cvxpy's installed solvers (the query costs milliseconds, so it is asked once)."""
    return tuple(cp.installed_solvers())


@dataclass
class _Built:
    prob: cp.Problem
    z: cp.Variable
    v: cp.Variable
    A: cp.Parameter  # [T, n*n], row-major entries of A_t
    B: cp.Parameter  # [T, n*m]
    FQ: cp.Parameter  # [T+1, n*n], square-root factors of Q_t
    FR: cp.Parameter  # [T, m*m]
    q: cp.Parameter
    r: cp.Parameter
    z0: cp.Parameter
    hi: cp.Parameter | None
    lo: cp.Parameter | None
    E: cp.Parameter | None = None  # [T, p*m]
    e: cp.Parameter | None = None  # [T, p]
    F: cp.Parameter | None = None  # [T+1, r*n]
    f: cp.Parameter | None = None  # [T+1, r]
    center: cp.Parameter | None = None  # [T, m]
    radius: cp.Parameter | None = None  # [T]


def _apply(F: cp.Parameter, x: cp.Expression, rows: int, cols: int) -> list[cp.Expression]:
    """Row i of ``F_t x_t`` for every t at once: ``sum_j F[:, i cols + j] * x[:, j]``."""
    return [
        cast(cp.Expression, sum(cp.multiply(F[:, i * cols + j], x[:, j]) for j in range(cols)))
        for i in range(rows)
    ]


def _build(
    T: int, n: int, m: int, upper: np.ndarray, lower: np.ndarray, p: int, r: int, ball: bool
) -> _Built:
    z, v = cp.Variable((T + 1, n)), cp.Variable((T, m))
    A, B = cp.Parameter((T, n * n)), cp.Parameter((T, n * m))
    FQ, FR = cp.Parameter((T + 1, n * n)), cp.Parameter((T, m * m))
    q, rr, z0 = cp.Parameter((T + 1, n)), cp.Parameter((T, m)), cp.Parameter(n)
    Az, Bv = _apply(A, z[:-1], n, n), _apply(B, v, n, m)
    cons = [z[0] == z0] + [z[1:, i] == Az[i] + Bv[i] for i in range(n)]
    hi = lo = None
    v_flat = cp.reshape(v, (T * m,), order="C")
    if upper.size:
        hi = cp.Parameter(upper.size)
        cons.append(v_flat[upper] <= hi)
    if lower.size:
        lo = cp.Parameter(lower.size)
        cons.append(v_flat[lower] >= lo)
    rows: dict[str, cp.Parameter] = {}
    if p:
        rows["E"], rows["e"] = cp.Parameter((T, p * m)), cp.Parameter((T, p))
        Ev = _apply(rows["E"], v, p, m)
        cons += [Ev[i] <= rows["e"][:, i] for i in range(p)]
    if r:
        rows["F"], rows["f"] = cp.Parameter((T + 1, r * n)), cp.Parameter((T + 1, r))
        Fz = _apply(rows["F"], z, r, n)
        cons += [Fz[i] <= rows["f"][:, i] for i in range(r)]
    if ball:
        rows["center"], rows["radius"] = cp.Parameter((T, m)), cp.Parameter(T, nonneg=True)
        cons.append(cp.norm(v - rows["center"], 2, axis=1) <= rows["radius"])
    quad = sum(cp.sum_squares(w) for w in _apply(FQ, z, n, n) + _apply(FR, v, m, m))
    cost = 0.5 * quad + cp.sum(cp.multiply(q, z)) + cp.sum(cp.multiply(rr, v))
    prob = cp.Problem(cp.Minimize(cost), cons)
    if not prob.is_dpp():  # pragma: no cover - guarded by construction
        raise CapabilityError("internal: the cvxpy LQ problem is not DPP")
    return _Built(prob, z, v, A, B, FQ, FR, q, rr, z0, hi, lo, **rows)


def _sqrt_factor(M: np.ndarray) -> np.ndarray:
    """``F`` with ``F_t' F_t = M_t`` for symmetric PSD ``M [T, k, k]`` (tiny negatives clipped)."""
    w, V = np.linalg.eigh(M)
    return np.sqrt(np.clip(w, 0.0, None))[:, :, None] * np.swapaxes(V, 1, 2)


_cache: SetupCache[_Built] = SetupCache(CACHE_SIZE)


def solve(
    problem: LQProblem,
    warm_start: tuple[np.ndarray, np.ndarray] | None,
    settings: dict[str, Any],
) -> LQSolution:
    """Solve through cvxpy (see :func:`aippms_opt.solvers.solve_lq`)."""
    t0 = time.perf_counter()
    T, n, m = problem.T, problem.n, problem.m
    lo, hi = qp.flat_bounds(problem)
    upper, lower = np.flatnonzero(np.isfinite(hi)), np.flatnonzero(np.isfinite(lo))
    p, r, ball = qp.row_shape(problem)
    key = SetupCache.key(T, n, m, upper.tobytes(), lower.tobytes(), p, r, ball)
    built, _ = _cache.get_or_build(key, lambda: _build(T, n, m, upper, lower, p, r, ball))
    built.A.value = problem.A.reshape(T, n * n)
    built.B.value = problem.B.reshape(T, n * m)
    built.FQ.value = _sqrt_factor(problem.Q).reshape(T + 1, n * n)
    built.FR.value = _sqrt_factor(problem.R).reshape(T, m * m)
    built.q.value, built.r.value, built.z0.value = problem.q, problem.r, problem.z0
    if built.hi is not None:
        built.hi.value = hi[upper]
    if built.lo is not None:
        built.lo.value = lo[lower]
    if p:  # the cache key holds p, r and ball: built has these parameters exactly when present
        assert built.E is not None and built.e is not None and problem.E is not None
        built.E.value, built.e.value = problem.E.reshape(T, p * m), problem.e
    if r:
        assert built.F is not None and built.f is not None and problem.F is not None
        built.F.value, built.f.value = problem.F.reshape(T + 1, r * n), problem.f
    if ball:
        assert built.center is not None and built.radius is not None
        built.center.value, built.radius.value = problem.ball_center, problem.ball_radius
    if warm_start is not None:
        built.z.value, built.v.value = warm_start
    try:
        with warnings.catch_warnings():  # an inaccurate solve is reported by its status instead
            warnings.filterwarnings("ignore", message="Solution may be inaccurate")
            built.prob.solve(
                solver=settings["inner"],
                warm_start=True,
                verbose=settings["verbose"],
                **settings["solver_options"],
            )
    except TypeError as exc:  # cvxpy's inner interfaces reject unknown settings this way
        raise CapabilityError(
            f"cvxpy inner solver {settings['inner']} rejected solver_options "
            f"{settings['solver_options']}: {exc}"
        ) from exc
    except (cp.error.SolverError, ValueError, ArithmeticError) as exc:
        return qp.finish(
            problem, None, LQStatus.SOLVER_ERROR, solver="cvxpy", iterations=0, t0=t0, raw=exc
        )
    status = status_from_cvxpy(built.prob.status)
    x = None
    if status.ok or status is LQStatus.MAX_ITERATIONS:
        if built.z.value is not None and built.v.value is not None:
            x = qp.stack(built.z.value, built.v.value)
    iters = built.prob.solver_stats.num_iters if built.prob.solver_stats else None
    return qp.finish(
        problem,
        x,
        status,
        solver="cvxpy",
        iterations=iters or 0,
        t0=t0,
        raw={"status": built.prob.status, "solver_stats": built.prob.solver_stats},
    )
