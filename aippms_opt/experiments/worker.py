"""What runs inside a worker: one task to one episode record (as a plain dictionary).

:func:`execute_task` never raises for a failing run: an exception inside the planner or the
simulator, or a finished run whose record fails :func:`~aippms_opt.record.check_record` (a metric
that overflowed to inf, say), becomes an *error record* (``status = "error"``, the message and
traceback in ``error``), so the sweep goes on and the failure is on disk for inspection. Only
``KeyboardInterrupt`` and ``SystemExit`` pass through. The parent process writes the returned
dictionary (so a Dask worker on another machine needs no shared disk).
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
import traceback
from typing import Any

import numpy as np

from aippms_opt.errors import RecordError
from aippms_opt.experiments.spec import Task
from aippms_opt.record import EpisodeRecord, check_record

__all__ = ["execute_task", "error_record", "init_worker", "exit_with_parent", "BLAS_ENV"]

#: Environment variables that pin BLAS / OpenMP pools to one thread in worker processes.
BLAS_ENV = {
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "BLIS_NUM_THREADS": "1",
    "VECLIB_MAXIMUM_THREADS": "1",
    "NUMEXPR_NUM_THREADS": "1",
}


def init_worker(parent_pid: int | None = None) -> None:
    """Process-pool initializer: single-threaded BLAS (parallelism is across runs, docs/method.md
    §7), and, given the sweep's process id, exit when that process dies
    (:func:`exit_with_parent`)."""
    os.environ.update(BLAS_ENV)
    from threadpoolctl import threadpool_limits

    # a plain call (not a context manager) keeps the limit for the life of the process
    threadpool_limits(1)
    if parent_pid is not None:
        exit_with_parent(parent_pid)


def _alive(pid: int) -> bool:
    """Whether process ``pid`` runs (a zombie, dead but not yet reaped, counts as dead)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # pragma: no cover - someone else's process: it exists
        return True
    try:
        with open(f"/proc/{pid}/stat") as fh:
            state = fh.read().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):  # no /proc (macOS): the kill above is all we know
        return True
    return state not in ("Z", "X")


def _set_parent_death_signal(sig: int = signal.SIGKILL) -> bool:
    """Linux ``prctl(PR_SET_PDEATHSIG, sig)``: the kernel sends ``sig`` when our parent exits."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(1, int(sig), 0, 0, 0) == 0  # PR_SET_PDEATHSIG = 1
    except (OSError, AttributeError):  # pragma: no cover - no libc prctl
        return False


def exit_with_parent(pid: int, interval: float = 0.5) -> None:
    """Make this process exit soon after process ``pid`` (the sweep) dies, however it dies.

    Two mechanisms: on Linux ``PR_SET_PDEATHSIG`` (SIGKILL as soon as this process's own parent,
    the sweep or its forkserver, exits), and everywhere a daemon thread that checks every
    ``interval`` seconds that ``pid`` is alive and ends the process with ``os._exit`` when not
    (the forkserver may outlive the sweep for a while, and pid 1 adopts orphans).
    """
    _set_parent_death_signal()
    if not _alive(pid):
        os._exit(1)

    def watch() -> None:
        while True:
            time.sleep(interval)
            if not _alive(pid):
                os._exit(1)

    threading.Thread(target=watch, name="aippms-parent-watchdog", daemon=True).start()


def _ensure_registered(task: Task) -> None:
    from aippms_opt.planners import PLANNERS, register_planner

    if PLANNERS.get(task.method) != task.target:  # the parent's registry decides
        register_planner(task.method, task.target, replace=True)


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
        data = record.to_dict()
        try:
            check_record(data)
        except RecordError as exc:  # e.g. a metric that overflowed to inf: a failure, not data
            return error_record(
                task,
                f"InvalidRecord: the run finished but its record fails the record checks ({exc})",
                wall_time=time.perf_counter() - t0,
            )
        return data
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
