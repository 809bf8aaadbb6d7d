"""What runs inside a worker: one task to one episode record (as a plain dictionary).

:func:`execute_task` never raises for a failing run: an exception inside the planner or the
simulator becomes an *error record* (``status = "error"``, the message and traceback in ``error``),
so the sweep goes on and the failure is on disk for inspection. Only ``KeyboardInterrupt`` and
``SystemExit`` pass through. The parent process writes the returned dictionary (so a Dask worker on
another machine needs no shared disk).
"""

from __future__ import annotations

import os
import time
import traceback
from typing import Any

import numpy as np

from aippms_opt.experiments.spec import Task
from aippms_opt.record import EpisodeRecord

__all__ = ["execute_task", "error_record", "init_worker", "BLAS_ENV"]

#: Environment variables that pin BLAS / OpenMP pools to one thread in worker processes.
BLAS_ENV = {
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "BLIS_NUM_THREADS": "1",
    "VECLIB_MAXIMUM_THREADS": "1",
    "NUMEXPR_NUM_THREADS": "1",
}


def init_worker() -> None:
    """Process-pool initializer: single-threaded BLAS (parallelism is across runs, docs/method.md
    §7)."""
    os.environ.update(BLAS_ENV)
    from threadpoolctl import threadpool_limits

    # a plain call (not a context manager) keeps the limit for the life of the process
    threadpool_limits(1)


def _ensure_registered(task: Task) -> None:
    from aippms_opt.planners import PLANNERS, register_planner

    if PLANNERS.get(task.method) != task.target:
        register_planner(task.method, task.target)


def execute_task(task: Task) -> dict[str, Any]:
    """Run ``task`` and return its episode record as a dictionary (an error record on failure)."""
    from aippms_opt.simulate import run_episode

    t0 = time.perf_counter()
    try:
        _ensure_registered(task)
        problem = task.problem()
        record = run_episode(problem, task.method, planner_settings=dict(task.options))
        # the record is filed under the name the sweep asked for, which for a planner registered
        # under another name differs from the class's own ``name``
        record.method = task.method
        return record.to_dict()
    except Exception as exc:  # noqa: BLE001 - a failing run is data, the sweep goes on
        message = f"{type(exc).__name__}: {exc}"
        return error_record(task, message, traceback.format_exc(), time.perf_counter() - t0)


def error_record(
    task: Task, message: str, trace: str = "", wall_time: float | None = None
) -> dict[str, Any]:
    """The record of a run that failed: its world, ``status = "error"`` and the error text.

    ``error`` holds the one-line message, a blank line, then the traceback (when there is one).
    """
    case: dict[str, Any] = {"budget": task.budget, "sigma_s": task.sigma_s, "seed": task.seed}
    true_map = None
    try:
        problem = task.problem()
        case.update({k: v for k, v in problem.to_dict().items() if k not in case})
        true_map = problem.make_map()
    except Exception:  # noqa: BLE001 - the world itself may be what failed
        n = int(dict(task.world).get("n", 11))
        true_map = np.zeros((max(n, 2), max(n, 2)))
    record = EpisodeRecord(
        method=task.method,
        case=case,
        true_map=true_map,
        status="error",
        settings=dict(task.options),
        wall_time=wall_time,
        error=message + (f"\n\n{trace}" if trace else ""),
    )
    return record.to_dict()
