"""PIQP backend: the sparse QP of :mod:`.qp` through PIQP, a proximal interior-point QP solver.

PIQP's form is ``min 1/2 x'Px + c'x`` s.t. ``Ax = b``, ``h_l <= Gx <= h_u``, ``x_l <= x <= x_u``:
the dynamics rows are ``A``, the linear rows of ``E`` and ``F`` are ``G`` (one-sided), the box
bounds are ``x_l, x_u``, and a norm ball arrives as its inscribed polygon (``ball_sides``). The
variables are put in the stage-wise order ``[z_0, v_0, z_1, v_1, ..., z_T]``, so the KKT matrix is
block-banded: PIQP's ``sparse_multistage`` KKT solver (``kkt_solver="sparse_multistage"``) exploits
the horizon structure, and the default general sparse factorisation (``"sparse_ldlt"``) profits from
the narrow band too; on the rover's small stages (n = m = 2) the latter measured faster. One solver
is set up per (thread, shape, bound mask, rows, settings) and later calls ``update`` its data. An
interior-point method gains nothing from a warm start, so none is taken.
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import piqp

from aippms_opt.errors import CapabilityError

from . import qp
from .cache import SetupCache, settings_key
from .options import merge_options
from .problem import LQProblem
from .solution import LQSolution, LQStatus

__all__ = ["DEFAULTS", "check_options", "solve", "status_from_piqp"]

#: Our defaults: tight tolerances; the general sparse LDL' KKT solver, which measured faster than
#: ``sparse_multistage`` on the rover's descent QPs (n = m = 2, T <= 91; BENCHMARKS.md).
DEFAULTS: dict[str, Any] = {
    "eps_abs": 1e-9,
    "eps_rel": 1e-10,
    # the duality gap is what stops PIQP first at its defaults (1e-8): about 1e-5 off
    "eps_duality_gap_abs": 1e-10,
    "eps_duality_gap_rel": 1e-10,
    "max_iter": 250,
    "verbose": False,
    "kkt_solver": "sparse_ldlt",
}
PIQP_SETTINGS = tuple(k for k in dir(piqp.SparseSolver().settings) if not k.startswith("_"))
CACHE_SIZE = 16

_S = piqp.Status
_STATUS = {
    _S.PIQP_SOLVED: LQStatus.OPTIMAL,
    _S.PIQP_MAX_ITER_REACHED: LQStatus.MAX_ITERATIONS,
    _S.PIQP_PRIMAL_INFEASIBLE: LQStatus.INFEASIBLE,
    _S.PIQP_DUAL_INFEASIBLE: LQStatus.INFEASIBLE,
}


def status_from_piqp(status: object) -> LQStatus:
    """Map a PIQP status to the shared vocabulary (numerics, unsolved: solver errors)."""
    return _STATUS.get(status, LQStatus.SOLVER_ERROR)


def check_options(options: dict[str, Any]) -> dict[str, Any]:
    """Our defaults updated with the caller's PIQP settings (any ``SparseSolver().settings`` name;
    ``kkt_solver`` by name, e.g. ``"sparse_ldlt"``)."""
    merged = merge_options("piqp", options, DEFAULTS, PIQP_SETTINGS)
    kkt = merged["kkt_solver"]
    if isinstance(kkt, str):
        if kkt not in piqp.KKTSolver.__members__:
            raise CapabilityError(
                f"piqp kkt_solver {kkt!r} is unknown; choose one of "
                f"{', '.join(piqp.KKTSolver.__members__)}"
            )
    return merged


@functools.lru_cache(maxsize=64)
def _patterns(T: int, n: int, m: int, p: int, r: int) -> tuple[qp.Pattern, qp.Pattern, qp.Pattern]:
    """``P`` (upper), ``A`` (dynamics rows), ``G`` (linear rows), in stage-wise variable order."""
    nz, N = qp.sizes(T, n, m)
    pos = qp.stage_order(T, n, m)
    P = qp.cost_pattern(T, n, m, True).remapped(pos, pos, (N, N))
    full = qp.constraint_pattern(T, n, m, b"", b"", p, r)
    rows = full.shape[0]
    eq_rows = np.where(np.arange(rows) < nz, np.arange(rows), -1)
    A = full.remapped(eq_rows, pos, (nz, N))
    g_rows = np.arange(rows) - nz  # negative for the dynamics rows: dropped
    G = full.remapped(np.where(g_rows >= 0, g_rows, -1), pos, (rows - nz, N))
    return P, A, G


def _settings(solver: Any, settings: dict[str, Any]) -> None:
    for k, v in settings.items():
        if k == "kkt_solver" and isinstance(v, str):
            v = piqp.KKTSolver.__members__[v]
        setattr(solver.settings, k, v)


def solve(
    problem: LQProblem,
    warm_start: tuple[np.ndarray, np.ndarray] | None,
    settings: dict[str, Any],
) -> LQSolution:
    """Solve with PIQP (see :func:`aippms_opt.solvers.solve_lq`); ``warm_start`` is ignored."""
    t0 = time.perf_counter()
    T, n, m = problem.T, problem.n, problem.m
    nz, N = qp.sizes(T, n, m)
    p, r, _ = qp.row_shape(problem)  # a ball arrives here as polygon rows (registry)
    P_pat, A_pat, G_pat = _patterns(T, n, m, p, r)
    pos = qp.stage_order(T, n, m)
    P_data = P_pat.data(qp.cost_values(problem))
    values = qp.constraint_values(problem)
    A_data, G_data = A_pat.data(values), G_pat.data(values)
    c = np.empty(N)
    c[pos] = qp.linear_cost(problem)
    b = qp.dynamics_rhs(problem)
    h_u = qp.linear_rhs(problem)
    h_l = np.full(h_u.size, -np.inf)
    lo, hi = qp.flat_bounds(problem)
    x_l, x_u = np.full(N, -np.inf), np.full(N, np.inf)
    x_l[pos[nz:]], x_u[pos[nz:]] = lo, hi
    has_g = h_u.size > 0
    key = SetupCache.key(T, n, m, p, r, settings_key(settings))
    entry = _cache.get(key)
    if entry is None:
        solver = piqp.SparseSolver()
        try:
            _settings(solver, settings)
            solver.setup(
                P_pat.csc(P_data),
                c,
                A_pat.csc(A_data),
                b,
                G_pat.csc(G_data) if has_g else None,
                h_l if has_g else None,
                h_u if has_g else None,
                x_l,
                x_u,
            )
        except Exception as exc:  # noqa: BLE001 - PIQP raises its own types for bad settings
            raise CapabilityError(
                f"PIQP rejected the problem or settings {settings}: {type(exc).__name__} {exc}"
            ) from exc
        entry = _cache.put(key, _Entry(solver, P_data, A_data, G_data))
    else:
        solver = entry.solver
        update: dict[str, Any] = {"c": c, "b": b, "x_l": x_l, "x_u": x_u}
        if has_g:
            update.update(h_l=h_l, h_u=h_u)
        # matrices only when their values changed (each costs a refactorisation's setup)
        if not np.array_equal(P_data, entry.P_data):
            update["P"], entry.P_data = P_pat.csc(P_data), P_data
        if not np.array_equal(A_data, entry.A_data):
            update["A"], entry.A_data = A_pat.csc(A_data), A_data
        if has_g and not np.array_equal(G_data, entry.G_data):
            update["G"], entry.G_data = G_pat.csc(G_data), G_data
        solver.update(**update)
    try:
        status = status_from_piqp(solver.solve())
    except Exception as exc:  # noqa: BLE001 - any native failure becomes a status
        _cache.pop(key)
        return qp.finish(
            problem, None, LQStatus.SOLVER_ERROR, solver="piqp", iterations=0, t0=t0, raw=exc
        )
    result = solver.result
    x = None
    if status not in (LQStatus.INFEASIBLE, LQStatus.SOLVER_ERROR):
        x = np.asarray(result.x)[pos]
    return qp.finish(
        problem, x, status, solver="piqp", iterations=int(result.info.iter), t0=t0, raw=result
    )


@dataclass
class _Entry:
    solver: Any
    P_data: np.ndarray
    A_data: np.ndarray
    G_data: np.ndarray


_cache: SetupCache[_Entry] = SetupCache(CACHE_SIZE)
