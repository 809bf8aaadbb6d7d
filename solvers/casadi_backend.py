"""CasADi backend: the sparse QP of :mod:`.qp` through ``casadi.conic`` with a selectable plugin.

``plugin="hpipm"`` (HPIPM, a structure-exploiting interior-point OCP solver) gets the stage-wise
layout it needs: variables ``[z_0, v_0, ..., z_T]``, per stage the dynamics rows then the linear
rows, ``z_0`` fixed by its bounds (options ``N, nx, nu, ng`` are derived); its residual tolerances
default to 1e-6 (tighter ones hit its iteration limit on some instances).

A ``conic`` Function is built once per (thread, shape, plugin, options) from the fixed sparsity
patterns of the Hessian and of the dynamics rows (then the linear rows of ``E`` and ``F``); the
bounds go in ``lbx``/``ubx``, and a norm ball arrives as its inscribed polygon (``ball_sides``).
Converting numpy data to CasADi ``DM``s costs about 0.1 us per entry, so the matrix inputs are
converted only when their values change (in the optimiser's loop only ``g`` and the bounds change).
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from aippms_opt.errors import CapabilityError, SolverNotAvailableError

from . import qp
from .cache import SetupCache
from .options import merge_options
from .problem import LQProblem
from .solution import LQSolution, LQStatus

__all__ = ["DEFAULTS", "PLUGIN_DEFAULTS", "check_options", "solve", "status_from_casadi"]

#: ``plugin``: a CasADi conic plugin; ``plugin_options``: merged over PLUGIN_DEFAULTS[plugin].
DEFAULTS: dict[str, Any] = {"plugin": "osqp", "plugin_options": None}
#: Quiet, tight settings for the plugins tried here (others run with CasADi's defaults).
PLUGIN_DEFAULTS: dict[str, dict[str, Any]] = {
    "osqp": {
        "osqp": {"verbose": False, "eps_abs": 1e-9, "eps_rel": 1e-9, "polish": True,
                 "max_iter": 20000},
    },
    "qrqp": {"print_iter": False, "print_header": False, "print_info": False},
    "qpoases": {"printLevel": "none"},
    "proxqp": {"proxqp": {"eps_abs": 1e-9}},
    "highs": {"highs": {"output_flag": False}},
    "daqp": {},
    # HPIPM (this CasADi build) stalls at its iteration limit on some instances below ~1e-7
    "hpipm": {"hpipm": {"iter_max": 200, "res_g_max": 1e-6, "res_b_max": 1e-6,
                        "res_d_max": 1e-6, "res_m_max": 1e-6}},
}  # fmt: skip
#: Plugins that need the stage-wise layout (structure-exploiting OCP solvers).
STAGE_PLUGINS = frozenset({"hpipm"})
_COMMON = {"error_on_fail": False, "print_time": False}
CACHE_SIZE = 16


def status_from_casadi(stats: dict[str, Any]) -> LQStatus:
    """Map a conic Function's ``stats()`` to the shared vocabulary."""
    text = str(stats.get("return_status", "")).lower()
    if "infeasib" in text:
        return LQStatus.INFEASIBLE
    if "inaccurate" in text:
        return LQStatus.INACCURATE
    if stats.get("success", False):
        return LQStatus.OPTIMAL
    if any(word in text for word in ("iter", "time", "limit")):
        return LQStatus.MAX_ITERATIONS
    return LQStatus.SOLVER_ERROR


def check_options(options: dict[str, Any]) -> dict[str, Any]:
    """Check the plugin (installed in this CasADi) and merge its options."""
    merged = merge_options("casadi", options, DEFAULTS)
    plugin = str(merged["plugin"]).lower()
    if not _has_plugin(plugin):
        known = ", ".join(p for p in PLUGIN_DEFAULTS if _has_plugin(p))
        raise SolverNotAvailableError(
            f"CasADi conic plugin {merged['plugin']!r} is not available; plugins that load "
            f"here: {known}"
        )
    extra = merged["plugin_options"] or {}
    if not isinstance(extra, dict):
        raise CapabilityError(f"casadi plugin_options must be a dict; got {type(extra).__name__}")
    opts = {**_COMMON, **PLUGIN_DEFAULTS.get(plugin, {})}
    for k, v in extra.items():  # merge one level deep, so {"osqp": {"eps_abs": ..}} keeps ours
        opts[k] = {**opts[k], **v} if isinstance(v, dict) and isinstance(opts.get(k), dict) else v
    merged["plugin"], merged["plugin_options"] = plugin, opts
    return merged


_plugins: dict[str, bool] = {}


def _has_plugin(plugin: str) -> bool:
    if plugin not in _plugins:
        try:
            _plugins[plugin] = bool(ca.has_conic(plugin))
        except RuntimeError:
            _plugins[plugin] = False
    return _plugins[plugin]


def _sparsity(p: qp.Pattern) -> ca.Sparsity:
    return ca.Sparsity(p.shape[0], p.shape[1], p.indptr.tolist(), p.indices.tolist())


@dataclass
class _Entry:
    function: ca.Function
    h_sp: ca.Sparsity
    a_sp: ca.Sparsity
    h_data: np.ndarray | None = None
    a_data: np.ndarray | None = None
    h: ca.DM | None = None
    a: ca.DM | None = None


_cache: SetupCache[_Entry] = SetupCache(CACHE_SIZE)


@functools.lru_cache(maxsize=32)
def _stage_layout(
    T: int, n: int, m: int, p: int, r: int
) -> tuple[qp.Pattern, qp.Pattern, np.ndarray]:
    """HPIPM's layout: variables ``[z_0, v_0, ..., z_T]``, and per stage ``k`` the dynamics rows
    of ``z_{k+1}`` then the ``p + r`` rows of ``E_k v_k``, ``F_k z_k`` (then ``F_T z_T``).

    Returns the Hessian and constraint patterns and ``row_map`` (new row of each row of
    :func:`qp.constraint_pattern`; -1 for the ``z_0 = z0`` rows, which become bounds on ``z_0``).
    """
    nz, N = qp.sizes(T, n, m)
    pos = qp.stage_order(T, n, m)
    H = qp.cost_pattern(T, n, m, False).remapped(pos, pos, (N, N))
    full = qp.constraint_pattern(T, n, m, b"", b"", p, r)
    block = n + p + r
    row_map = np.full(full.shape[0], -1, dtype=np.int64)
    t, i = np.divmod(np.arange(T * n), n)
    row_map[n + np.arange(T * n)] = t * block + i
    t, i = np.divmod(np.arange(T * p), max(p, 1))
    row_map[nz + np.arange(T * p)] = t * block + n + i
    t, i = np.divmod(np.arange((T + 1) * r), max(r, 1))
    row_map[nz + T * p + np.arange((T + 1) * r)] = np.where(
        t < T, t * block + n + p + i, T * block + i
    )
    A = full.remapped(row_map, pos, (T * block + r, N))
    return H, A, row_map


def _layout_opts(T: int, n: int, m: int, p: int, r: int) -> dict[str, Any]:
    return {"N": T, "nx": [n] * (T + 1), "nu": [m] * T + [0], "ng": [p + r] * T + [r]}


def _patterns(T: int, n: int, m: int, p: int, r: int, stage: bool) -> tuple[qp.Pattern, ...]:
    if stage:
        return _stage_layout(T, n, m, p, r)[:2]
    return qp.cost_pattern(T, n, m, False), qp.constraint_pattern(T, n, m, b"", b"", p, r)


def _entry(T: int, n: int, m: int, p: int, r: int, settings: dict[str, Any]) -> _Entry:
    opts = settings["plugin_options"]
    key = SetupCache.key(T, n, m, p, r, settings["plugin"], repr(sorted(opts.items())))
    entry = _cache.get(key)
    if entry is not None:
        return entry
    stage = settings["plugin"] in STAGE_PLUGINS
    h_pat, a_pat = _patterns(T, n, m, p, r, stage)
    h_sp, a_sp = _sparsity(h_pat), _sparsity(a_pat)
    if stage:
        opts = {**opts, **_layout_opts(T, n, m, p, r)}
    try:
        function = ca.conic("lq", settings["plugin"], {"h": h_sp, "a": a_sp}, opts)
    except RuntimeError as exc:
        raise CapabilityError(
            f"CasADi could not build a {settings['plugin']!r} QP solver with options {opts}: "
            f"{str(exc).strip().splitlines()[-1]}"
        ) from exc
    return _cache.put(key, _Entry(function, h_sp, a_sp))


def solve(
    problem: LQProblem,
    warm_start: tuple[np.ndarray, np.ndarray] | None,
    settings: dict[str, Any],
) -> LQSolution:
    """Solve through CasADi (see :func:`aippms_opt.solvers.solve_lq`)."""
    t0 = time.perf_counter()
    T, n, m = problem.T, problem.n, problem.m
    nz, N = qp.sizes(T, n, m)
    p, r, _ = qp.row_shape(problem)  # a ball arrives here as polygon rows (registry)
    stage = settings["plugin"] in STAGE_PLUGINS
    entry = _entry(T, n, m, p, r, settings)
    h_pat, a_pat = _patterns(T, n, m, p, r, stage)
    values = qp.constraint_values(problem)
    rhs = qp.dynamics_rhs(problem)
    lin = qp.linear_rhs(problem)
    lba = np.concatenate((rhs, np.full(lin.size, -np.inf)))
    uba = np.concatenate((rhs, lin))
    lo, hi = qp.flat_bounds(problem)
    free = np.full(nz, np.inf)
    lbx, ubx = np.concatenate((-free, lo)), np.concatenate((free, hi))
    g = qp.linear_cost(problem)
    if stage:  # HPIPM: rows A z_k + B v_k - z_{k+1} = 0, z_0 fixed by its bounds
        values = values.copy()
        values[:2] = -1.0, 1.0
        values[2 : 2 + T * n * (n + m)] *= -1.0
        row_map = _stage_layout(T, n, m, p, r)[2]
        keep = row_map >= 0
        lba_s, uba_s = np.empty(a_pat.shape[0]), np.empty(a_pat.shape[0])
        lba_s[row_map[keep]], uba_s[row_map[keep]] = lba[keep], uba[keep]
        lba, uba = lba_s, uba_s
        lbx[:n] = ubx[:n] = problem.z0
        pos = qp.stage_order(T, n, m)
        perm = np.empty(N, dtype=np.int64)
        perm[pos] = np.arange(N)  # ours[j] = stage[pos[j]]; stage[i] = ours[perm[i]]
        g, lbx, ubx = g[perm], lbx[perm], ubx[perm]
    h_data = h_pat.data(qp.cost_values(problem))
    a_data = a_pat.data(values)
    if entry.h is None or entry.h_data is None or not np.array_equal(h_data, entry.h_data):
        entry.h, entry.h_data = ca.DM(entry.h_sp, h_data), h_data
    if entry.a is None or entry.a_data is None or not np.array_equal(a_data, entry.a_data):
        entry.a, entry.a_data = ca.DM(entry.a_sp, a_data), a_data
    args: dict[str, Any] = {"h": entry.h, "g": g, "a": entry.a, "lba": lba, "uba": uba}
    if problem.has_bounds or stage:
        args["lbx"], args["ubx"] = lbx, ubx
    if warm_start is not None:
        x0 = qp.stack(*warm_start)
        args["x0"] = x0[perm] if stage else x0
    try:
        out = entry.function(**args)
        stats = entry.function.stats()
    except RuntimeError as exc:
        return qp.finish(
            problem, None, LQStatus.SOLVER_ERROR, solver="casadi", iterations=0, t0=t0, raw=exc
        )
    status = status_from_casadi(stats)
    x = None
    if status not in (LQStatus.INFEASIBLE, LQStatus.SOLVER_ERROR):
        x = np.asarray(out["x"]).ravel()
        if stage:
            x = x[qp.stage_order(T, n, m)]
    iters = stats.get("iter_count", 0)
    return qp.finish(
        problem, x, status, solver="casadi", iterations=max(int(iters or 0), 0), t0=t0, raw=stats
    )
