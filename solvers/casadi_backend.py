"""CasADi backend: the sparse QP of :mod:`.qp` through ``casadi.conic`` with a selectable plugin.

A ``conic`` Function is built once per (thread, shape, plugin, options) from the fixed sparsity
patterns of the Hessian and of the dynamics rows; the bounds go in ``lbx``/``ubx``. Converting
numpy data to CasADi ``DM``s costs about 0.1 us per entry, so the matrix inputs are converted only
when their values change (in the optimiser's loop only ``g`` and the bounds change).
"""

from __future__ import annotations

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
}  # fmt: skip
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


def _entry(T: int, n: int, m: int, settings: dict[str, Any]) -> _Entry:
    opts = settings["plugin_options"]
    key = SetupCache.key(T, n, m, settings["plugin"], repr(sorted(opts.items())))
    entry = _cache.get(key)
    if entry is not None:
        return entry
    h_sp = _sparsity(qp.cost_pattern(T, n, m, False))
    a_sp = _sparsity(qp.constraint_pattern(T, n, m, b"", b""))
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
    entry = _entry(T, n, m, settings)
    h_data = qp.cost_pattern(T, n, m, False).data(qp.cost_values(problem))
    a_data = qp.constraint_pattern(T, n, m, b"", b"").data(qp.constraint_values(problem))
    if entry.h is None or not np.array_equal(h_data, entry.h_data):
        entry.h, entry.h_data = ca.DM(entry.h_sp, h_data), h_data
    if entry.a is None or not np.array_equal(a_data, entry.a_data):
        entry.a, entry.a_data = ca.DM(entry.a_sp, a_data), a_data
    rhs = qp.dynamics_rhs(problem)
    args: dict[str, Any] = {
        "h": entry.h, "g": qp.linear_cost(problem), "a": entry.a, "lba": rhs, "uba": rhs,
    }  # fmt: skip
    if problem.has_bounds:
        lo, hi = qp.flat_bounds(problem)
        free = np.full((T + 1) * n, np.inf)
        args["lbx"], args["ubx"] = np.concatenate((-free, lo)), np.concatenate((free, hi))
    if warm_start is not None:
        args["x0"] = qp.stack(*warm_start)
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
    iters = stats.get("iter_count", 0)
    return qp.finish(
        problem, x, status, solver="casadi", iterations=max(int(iters or 0), 0), t0=t0, raw=stats
    )
