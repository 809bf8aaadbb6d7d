"""The benchmark sweep: resumable, parallel (processes or a Dask cluster), with a progress bar.

:func:`run_sweep` expands a :class:`~aippms_opt.experiments.spec.SweepSpec` into tasks, skips those
whose record is already in the folder, runs the rest and rebuilds the tables from the records.

Guarantees
----------
* **One sweep per folder.** A second ``run_sweep`` on a folder in use is refused
  (:func:`~aippms_opt.experiments.store.folder_lock`) instead of repeating its runs.
* **Nothing finished is lost.** Each record is written (atomically) by this process as soon as its
  run returns. Ctrl-C cancels what is pending, stops the workers and re-raises ``KeyboardInterrupt``
  after writing the tables of what is done; rerunning the same command completes the rest.
* **SIGTERM is Ctrl-C.** ``run_sweep`` (in the main thread) turns SIGTERM into
  ``KeyboardInterrupt`` while it runs, so ``kill PID`` stops a sweep the same way.
* **No orphaned workers.** Each worker process exits when the sweep's process dies, however it
  dies (SIGKILL included): ``PR_SET_PDEATHSIG`` on Linux plus a watchdog thread polling the
  parent's process id (:func:`~aippms_opt.experiments.worker.exit_with_parent`).
* **A failing run does not stop the sweep.** An exception inside a run becomes an error record
  (``status = "error"``); every run runs in a worker process (one with ``workers=1``), and a worker
  process that dies (killed, out of memory, a crash in native
  code) is replaced, the runs it took down are retried one at a time (with a warning naming them),
  and a run that kills its worker again is recorded as an error. Reruns skip error records unless
  ``retry_failed=True`` and say how many there are.
* **Damaged records are redone, and said so.** A record file that does not pass the record checks
  (:func:`~aippms_opt.record.check_record`: cut off, not JSON, a stub, a metric out of range) is
  listed in :attr:`SweepSummary.corrupt` and run again.
* **Same results serially, with processes or on Dask.** A run's randomness comes only from its seed
  (the world's streams), every worker runs BLAS single-threaded, and the tables are sorted, so only
  the timing columns differ between executions.
"""

from __future__ import annotations

import contextlib
import json
import multiprocessing
import os
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from aippms_opt.errors import AippmsError
from aippms_opt.experiments.spec import SweepSpec, Task, record_path
from aippms_opt.experiments.store import add_session, folder_lock, prepare_folder, record_status
from aippms_opt.experiments.worker import error_record, execute_task, init_worker
from aippms_opt.record import atomic_write_text

__all__ = [
    "SweepSummary",
    "run_sweep",
    "DaskNotAvailableError",
    "WORKER_DIED",
    "DASK_WORKER_TIMEOUT",
]

#: The error message of a run whose worker process died twice while running it.
WORKER_DIED = (
    "WorkerDied: the worker process running this run died twice (killed, out of memory, or a "
    "crash in native code); the run was recorded as failed. Fix the cause, then rerun with "
    "--retry-failed."
)

ResultHandler = Callable[[Task, dict[str, Any]], None]


class DaskNotAvailableError(AippmsError, ImportError):
    """``--scheduler`` was given but dask.distributed is not installed."""


@dataclass
class SweepSummary:
    """What one call of :func:`run_sweep` did.

    Attributes
    ----------
    out
        The sweep folder.
    total
        Tasks in the sweep.
    skipped
        Tasks whose record was already there.
    ran
        Tasks run by this call (including failures).
    failed
        Keys (``method/case/seedK``) of the runs of this call that ended in an error record.
    elapsed
        Seconds this call took.
    interrupted
        Whether Ctrl-C or SIGTERM stopped the call.
    skipped_failed
        Of ``skipped``, the runs kept as error records (rerun them with ``retry_failed=True``).
    corrupt
        ``(key, reason)`` of the record files found corrupt and run again.
    worker_deaths
        Keys of the runs in flight when a worker process died (they were retried one at a time).
    errors
        ``{key: first line of the error}`` of every error record of the sweep (kept or new).
    """

    out: Path
    total: int
    skipped: int
    ran: int = 0
    failed: list[str] = field(default_factory=list)
    elapsed: float = 0.0
    interrupted: bool = False
    skipped_failed: int = 0
    corrupt: list[tuple[str, str]] = field(default_factory=list)
    worker_deaths: list[str] = field(default_factory=list)
    errors: dict[str, str] = field(default_factory=dict)

    @property
    def succeeded(self) -> int:
        """Runs of the sweep with a successful record (kept or new)."""
        return self.skipped - self.skipped_failed + self.ran - len(self.failed)


def run_sweep(
    spec: SweepSpec,
    out: str | Path,
    *,
    workers: int = 1,
    scheduler: Any = None,
    retry_failed: bool = False,
    progress: bool = True,
    write_tables: bool = True,
    on_result: ResultHandler | None = None,
    mp_context: str | None = None,
    in_process: bool = False,
) -> SweepSummary:
    """Run every task of ``spec`` whose record is not yet in ``out``.

    Parameters
    ----------
    spec
        What to run.
    out
        The sweep folder (created if needed; see :mod:`aippms_opt.experiments.store`).
    workers
        Worker processes on this machine (1 = one worker process, so that a run that crashes
        its process, in native code or by ``os._exit``, is recorded as failed like any worker's
        and the sweep goes on).
    scheduler
        A Dask scheduler address (``"tcp://host:8786"``) or a ``dask.distributed.Client``; when
        given, ``workers`` is ignored and the cluster runs the tasks.
    retry_failed
        Rerun the runs that ended in an error record (default: keep them).
    progress
        Show a progress bar with an ETA (tqdm, on stderr).
    write_tables
        Rebuild ``table.csv`` / ``table.parquet`` and the long tables at the end.
    on_result
        Called in this process after each record is written, with the task and the record dict.
    mp_context
        Multiprocessing start method for ``workers > 1`` (default ``"forkserver"`` where available,
        else ``"spawn"``; never ``"fork"``, which is unsafe with threads).
    in_process
        Run every task in this process instead (no worker start-up; for debugging a planner
        under a debugger). A run that crashes the process then ends the sweep.

    Raises
    ------
    KeyboardInterrupt
        After Ctrl-C, once the finished records are safe and the tables written.
    """
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise AippmsError(f"workers must be an integer >= 1, got {workers!r}.")
    out = Path(out)
    targets = spec.check_planners()
    client, own_client = _connect(scheduler) if scheduler is not None else (None, False)
    try:
        with folder_lock(out), _sigterm_as_interrupt():  # one sweep per folder
            return _sweep(
                spec,
                out,
                targets,
                workers=workers,
                client=client,
                retry_failed=retry_failed,
                progress=progress,
                write_tables=write_tables,
                on_result=on_result,
                mp_context=mp_context,
                in_process=in_process,
            )
    finally:
        if own_client and client is not None:
            client.close()


def _sweep(
    spec: SweepSpec,
    out: Path,
    targets: dict[str, str],
    *,
    workers: int,
    client: Any,
    retry_failed: bool,
    progress: bool,
    write_tables: bool,
    on_result: ResultHandler | None,
    mp_context: str | None,
    in_process: bool = False,
) -> SweepSummary:
    prepare_folder(out, spec, targets)
    started = time.perf_counter()
    todo: list[Task] = []
    summary = SweepSummary(out=out, total=spec.n_tasks, skipped=0)
    for task in spec.tasks(targets):
        st = record_status(out, task)
        if st.state == "corrupt":
            summary.corrupt.append((task.key, st.reason))
        if st.state in ("missing", "corrupt") or (st.state == "failed" and retry_failed):
            todo.append(task)
            continue
        summary.skipped += 1
        if st.state == "failed":
            summary.skipped_failed += 1
            summary.errors[task.key] = _first_line((st.record or {}).get("error"))
    if summary.corrupt:
        shown = "; ".join(f"{k}: {r}" for k, r in summary.corrupt[:5])
        more = f"; ... and {len(summary.corrupt) - 5} more" if len(summary.corrupt) > 5 else ""
        _warn(
            f"{len(summary.corrupt)} record(s) in {out} are corrupt and will be run again: "
            f"{shown}{more}"
        )
    bar = _progress_bar(summary, enabled=progress and bool(todo))

    def handle(task: Task, record: dict[str, Any]) -> None:
        atomic_write_text(record_path(out, task), json.dumps(record, allow_nan=False))
        summary.ran += 1
        if record.get("status") == "error":
            summary.failed.append(task.key)
            summary.errors[task.key] = _first_line(record.get("error"))
        if bar is not None:
            if record.get("status") == "error":
                bar.set_postfix_str(f"failed {len(summary.failed)}", refresh=False)
            bar.update(1)
        if on_result is not None:
            on_result(task, record)

    def finish(tables: bool) -> None:
        if bar is not None:
            bar.close()
        summary.elapsed = time.perf_counter() - started
        add_session(out, _session(summary, workers, client))
        if tables:
            from aippms_opt.experiments.table import write_tables as _write

            _write(out)

    try:
        if client is not None:
            _run_dask(todo, client, handle)
        elif in_process:
            for task in todo:
                handle(task, execute_task(task))
        elif todo:

            def died(tasks: list[Task]) -> None:
                summary.worker_deaths.extend(t.key for t in tasks)
                _warn(
                    f"a worker process died while running {', '.join(t.key for t in tasks)}; "
                    "running them again one at a time (a run that kills its worker again is "
                    "recorded as failed)",
                    bar,
                )

            _run_processes(todo, workers, handle, mp_context, died)
    except KeyboardInterrupt:
        summary.interrupted = True
        finish(write_tables)  # the tables of what is done
        raise
    except BaseException:
        finish(False)
        raise
    finish(write_tables)
    return summary


def _first_line(text: object) -> str:
    lines = str(text or "").strip().splitlines()
    return lines[0] if lines else "(no message)"


def _warn(message: str, bar: Any = None) -> None:
    """A warning on stderr that does not break the progress bar."""
    text = f"aippms: warning: {message}"
    if bar is not None:
        bar.write(text, file=sys.stderr)
    else:
        print(text, file=sys.stderr)


def _raise_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


@contextlib.contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
    """SIGTERM raises ``KeyboardInterrupt`` while the block runs (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _session(summary: SweepSummary, workers: int, scheduler: Any) -> dict[str, Any]:
    from aippms_opt import __version__

    return {
        "code_version": __version__,
        "finished_at": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "elapsed": summary.elapsed,
        "ran": summary.ran,
        "skipped": summary.skipped,
        "failed": len(summary.failed),
        "interrupted": summary.interrupted,
        "workers": workers if scheduler is None else None,
        "scheduler": None
        if scheduler is None
        else str(getattr(scheduler.scheduler, "address", "")),
    }


def _progress_bar(summary: SweepSummary, enabled: bool) -> Any:
    if not enabled:
        return None
    from tqdm.auto import tqdm

    return tqdm(
        total=summary.total,
        initial=summary.skipped,
        desc="runs",
        unit="run",
        dynamic_ncols=True,
        smoothing=0.05,
    )


# ------------------------------------------------------------------------------------ processes
def _context(name: str | None) -> Any:  # a multiprocessing context
    if name is None:
        methods = multiprocessing.get_all_start_methods()
        name = "forkserver" if "forkserver" in methods else "spawn"
    if name == "fork":
        raise AippmsError(
            "the 'fork' start method is unsafe with threads; use spawn or forkserver."
        )
    return multiprocessing.get_context(name)


def _run_processes(
    tasks: Iterable[Task],
    workers: int,
    handle: ResultHandler,
    mp_context: str | None,
    on_death: Callable[[list[Task]], None] | None = None,
) -> None:
    """Run ``tasks`` on ``workers`` processes, surviving worker deaths (see module docstring).

    At most ``workers`` tasks are in flight, so a dying worker takes down at most that many; those
    become suspects and are rerun alone, and a suspect that kills its worker alone is recorded.
    """
    ctx = _context(mp_context)
    queue: deque[Task] = deque(tasks)
    suspects: deque[Task] = deque()
    while queue or suspects:
        pool = ProcessPoolExecutor(
            max_workers=workers, mp_context=ctx, initializer=init_worker, initargs=(os.getpid(),)
        )
        inflight: dict[Future, Task] = {}
        isolated = False
        died: list[Task] = []
        # set when submit() finds the pool broken: a worker died while another run finished, and
        # the executor noticed before wait() reported the dead run; the inflight runs are suspects
        broken = False
        try:
            while (queue or suspects or inflight) and not died and not broken:
                if suspects:
                    if not inflight:
                        task = suspects.popleft()
                        try:
                            inflight[pool.submit(execute_task, task)] = task
                        except BrokenProcessPool:
                            suspects.appendleft(task)  # never started: run it on a fresh pool
                            broken = True
                            break
                        isolated = True
                else:
                    while queue and len(inflight) < workers:
                        task = queue.popleft()
                        try:
                            inflight[pool.submit(execute_task, task)] = task
                        except BrokenProcessPool:
                            queue.appendleft(task)  # never started: run it on a fresh pool
                            broken = True
                            break
                        isolated = False
                if broken or not inflight:
                    break
                done, _ = wait(inflight, return_when=FIRST_COMPLETED)
                for fut in done:
                    task = inflight.pop(fut)
                    try:
                        result = fut.result()
                    except BrokenProcessPool:
                        died.append(task)
                        continue
                    handle(task, result)
            if died or broken:
                died.extend(inflight.values())
                inflight.clear()
        except BaseException:
            for fut in inflight:
                fut.cancel()
            _terminate(pool)
            raise
        finally:
            pool.shutdown(wait=True, cancel_futures=True)
        if died and isolated and len(died) == 1:
            handle(died[0], error_record(died[0], WORKER_DIED))
        else:
            if died and on_death is not None:
                on_death(died)
            suspects.extend(died)


def _terminate(pool: ProcessPoolExecutor) -> None:
    """Stop the pool's workers now (Ctrl-C must not wait for long runs to finish)."""
    terminate = getattr(pool, "terminate_workers", None)  # Python >= 3.14
    if terminate is not None:
        terminate()
        return
    for proc in list((getattr(pool, "_processes", None) or {}).values()):
        if proc.is_alive():
            proc.terminate()


# ----------------------------------------------------------------------------------------- dask
def _import_dask() -> Any:
    try:
        import dask.distributed as dd
    except ImportError as exc:
        raise DaskNotAvailableError(
            f"--scheduler needs dask.distributed, which is not installed ({exc}); install it with "
            'pip install "aippms_opt[dask]".'
        ) from exc
    return dd


def _connect(scheduler: Any, timeout: float = 10.0) -> tuple[Any, bool]:
    """``(client, owned)`` for a scheduler address or an existing ``Client``."""
    dd = _import_dask()
    if isinstance(scheduler, dd.Client):
        return scheduler, False
    try:
        return dd.Client(scheduler, set_as_default=False, timeout=timeout), True
    except (OSError, TimeoutError, ValueError) as exc:
        raise AippmsError(
            f"could not connect to the Dask scheduler at {scheduler!r} ({exc}); check the address "
            "(tcp://HOST:PORT) and that the scheduler is running."
        ) from exc


#: Seconds a sweep waits for a Dask cluster without workers to get one before giving up.
DASK_WORKER_TIMEOUT = 60.0


def _wait_for_workers(client: Any) -> None:
    """Return once the cluster has a worker; say that it is waiting, and give up with a message
    after :data:`DASK_WORKER_TIMEOUT` seconds."""
    try:
        if client.scheduler_info().get("workers"):
            return
    except Exception:  # noqa: BLE001 - the wait below reports a dead scheduler as well
        pass
    address = getattr(getattr(client, "scheduler", None), "address", "the scheduler")
    _warn(f"the Dask cluster at {address} has no workers yet; waiting up to "
          f"{DASK_WORKER_TIMEOUT:g} s for one")  # fmt: skip
    try:
        client.wait_for_workers(1, timeout=DASK_WORKER_TIMEOUT)
    except Exception as exc:  # noqa: BLE001 - dask raises TimeoutError (or its own) here
        raise AippmsError(
            f"the Dask cluster at {address} has no workers (waited {DASK_WORKER_TIMEOUT:g} s; "
            f"{type(exc).__name__}); start some with 'dask worker {address}' and rerun."
        ) from None


def _run_dask(tasks: list[Task], client: Any, handle: ResultHandler) -> None:
    """Run ``tasks`` on a Dask cluster (its workers need aippms_opt and any custom planner)."""
    dd = _import_dask()
    if tasks:
        _wait_for_workers(client)
    futures: dict[Any, Task] = {}
    try:
        stamp = f"{time.time_ns():x}"
        for task in tasks:
            key = f"aippms-{task.key.replace('/', '-')}-{stamp}"
            futures[client.submit(execute_task, task, key=key, pure=False, retries=1)] = task
        for fut in dd.as_completed(list(futures), loop=client.loop):
            task = futures.pop(fut)
            try:
                result = fut.result()
            except Exception as exc:  # noqa: BLE001 - e.g. KilledWorker: record, go on
                result = error_record(task, f"{type(exc).__name__} on the Dask cluster: {exc}")
            handle(task, result)
    except BaseException:
        if futures:
            client.cancel(list(futures))
        raise
