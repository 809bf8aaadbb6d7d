"""The sweep folder: its description (``sweep.json``), the records and what is already done.

Layout of a sweep folder ``DIR``::

    DIR/sweep.json                               what was asked (methods, cases, options, world)
                                                 and what it ran on (``inputs``: the field
                                                 file's SHA-256, the obstacles, the code version)
    DIR/.lock                                    held by the process running a sweep here
    DIR/records/<method>/<case>/seed<k>.json     one episode record per run (the source of truth)
    DIR/table.csv, DIR/table.parquet             one row per run, rebuilt from the records
    DIR/histories.parquet, DIR/plan_times.parquet, DIR/drills.parquet

Every file is written atomically (temporary file + rename), so an interrupted sweep leaves only
whole files. A rerun with the same settings skips the runs whose record exists and passes the record
checks (:func:`record_status`; a corrupt file is named and run again); a rerun with
*different* planner options or world settings for a method already in the folder is refused, because
it would mix two experiments in one table; so is a rerun after the ``--field`` file changed content
(its SHA-256 is pinned in ``sweep.json``).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import platform
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from aippms_opt.errors import AippmsError, RecordError
from aippms_opt.experiments.spec import SweepSpec, Task, record_path
from aippms_opt.record import (
    MAX_RECORD_BYTES,
    atomic_write_text,
    load_record_dict,
    read_bounded,
)

__all__ = [
    "SWEEP_FILE",
    "LOCK_FILE",
    "SweepFolderError",
    "folder_lock",
    "load_manifest",
    "prepare_folder",
    "check_folder",
    "add_session",
    "record_state",
    "record_status",
    "RecordState",
    "sweep_running",
    "sweep_inputs",
    "file_digest",
    "remove_stale_temporaries",
]

SWEEP_FILE = "sweep.json"
#: Held (``flock``) by the process running a sweep in the folder; holds that process's id.
LOCK_FILE = ".lock"
MANIFEST_VERSION = 1


class SweepFolderError(AippmsError, ValueError):
    """A sweep folder holds something inconsistent with the command (or is not a sweep folder)."""


@contextlib.contextmanager
def folder_lock(out: str | Path) -> Iterator[None]:
    """Hold the sweep folder ``out`` (created if needed) for one ``aippms bench`` at a time.

    Two sweeps in one folder would run the same tasks twice and race on ``sweep.json`` (each
    rewrites it with its own session). The lock is an advisory ``flock`` on ``out/.lock``, freed
    when the holder ends, however it ends. Without ``fcntl`` (Windows) there is no lock.

    Raises
    ------
    SweepFolderError
        When another process holds the folder.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    try:
        import fcntl
    except ImportError:  # pragma: no cover - no advisory locks on this platform
        yield
        return
    with open(out / LOCK_FILE, "a+") as fh:
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            fh.seek(0)
            owner = fh.read().strip() or "unknown"
            raise SweepFolderError(
                f"another 'aippms bench' (process {owner}) is running in {out}; wait for it to "
                "finish (rerunning the same command then resumes) or use another --out folder."
            ) from None
        fh.seek(0)
        fh.truncate()
        fh.write(f"{os.getpid()}\n")
        fh.flush()
        yield


def load_manifest(out: str | Path) -> dict[str, Any] | None:
    """The parsed ``sweep.json`` of ``out``, or ``None`` when there is none."""
    path = Path(out) / SWEEP_FILE
    if not path.exists():
        return None
    try:
        raw = read_bounded(path, MAX_RECORD_BYTES, what="sweep description")
    except RecordError as exc:
        raise SweepFolderError(str(exc)) from None
    try:
        data = json.loads(raw.decode("utf-8"))
    except (RecursionError, ValueError) as exc:
        if isinstance(exc, UnicodeDecodeError):
            raise SweepFolderError(
                f"{path} is not text (binary bytes at offset {exc.start}): the file is damaged; "
                "restore it from a copy or start a new --out folder."
            ) from None
        if isinstance(exc, json.JSONDecodeError):
            raise SweepFolderError(
                f"{path} is not valid JSON ({exc}); restore it or start a new --out folder."
            ) from None
        raise SweepFolderError(
            f"{path} is damaged ({type(exc).__name__}: {str(exc)[:200]}); restore it or start a "
            "new --out folder."
        ) from None
    if not isinstance(data, dict) or "spec" not in data:
        raise SweepFolderError(f"{path} is not an aippms sweep description.")
    _check_spec(path, data["spec"])
    targets, sessions = data.get("targets", {}), data.get("sessions", [])
    if not isinstance(targets, dict) or not all(
        isinstance(k, str) and isinstance(v, str) for k, v in targets.items()
    ):
        raise SweepFolderError(
            f"{path} is damaged: targets should map method names to 'module:Class', got "
            f"{targets!r}; restore the file from a copy or start a new --out folder."
        )
    if not isinstance(sessions, list) or not all(isinstance(x, dict) for x in sessions):
        raise SweepFolderError(
            f"{path} is damaged: sessions should be a list of objects, got {sessions!r}; restore "
            "the file from a copy or start a new --out folder."
        )
    return data


def _check_spec(path: Path, spec: Any) -> None:
    """Refuse a ``sweep.json`` whose ``spec`` fields are damaged (the readers index them)."""

    def damaged(field: str, want: str) -> SweepFolderError:
        got = spec.get(field) if isinstance(spec, dict) else spec
        return SweepFolderError(
            f"{path} is damaged: spec.{field} should be {want}, got {got!r}; restore the file "
            "from a copy or start a new --out folder."
        )

    if not isinstance(spec, dict):
        raise damaged("", "an object")

    def number(x: Any) -> bool:
        return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)

    methods = spec.get("methods")
    if not isinstance(methods, list) or not all(isinstance(m, str) for m in methods):
        raise damaged("methods", "a list of method names")
    for field in ("budgets", "sigmas"):
        values = spec.get(field)
        if not isinstance(values, list) or not all(number(x) for x in values):
            raise damaged(field, "a list of finite numbers")
    trials = spec.get("trials")
    if isinstance(trials, bool) or not isinstance(trials, int) or trials < 0:
        raise damaged("trials", "an integer >= 0")
    for field in ("options", "world"):
        if not isinstance(spec.get(field, {}), dict):
            raise damaged(field, "an object")
    seeds = spec.get("seeds")
    if seeds is not None and not (
        isinstance(seeds, list)
        and all(isinstance(k, int) and not isinstance(k, bool) and k >= 0 for k in seeds)
    ):
        raise damaged("seeds", "a list of integers >= 0")


def _write_manifest(out: Path, data: dict[str, Any]) -> None:
    atomic_write_text(out / SWEEP_FILE, json.dumps(data, indent=2, allow_nan=False))


def prepare_folder(out: str | Path, spec: SweepSpec, targets: dict[str, str]) -> SweepSpec:
    """Create or extend the sweep folder ``out`` for ``spec``; returns the merged description.

    Extending is allowed (more methods, cases or trials); changing the options, the planner class
    or the world settings of what is already there is not.

    Raises
    ------
    SweepFolderError
        When ``out`` was made with other settings for a method of ``spec`` or other world settings.
    """
    data, merged = check_folder(Path(out), spec, targets)
    remove_stale_temporaries(out)
    _write_manifest(Path(out), data)
    (Path(out) / "records").mkdir(exist_ok=True)
    return merged


def remove_stale_temporaries(out: str | Path) -> list[Path]:
    """Delete the temporary files a killed writer left in ``out`` (``.sweep.json.*.tmp``, and
    ``.seed<k>.json.*.tmp`` under ``records``); call it only while holding :func:`folder_lock`
    (no other writer can then be mid-write). Returns what was removed."""
    out = Path(out)
    found = list(out.glob(f".{SWEEP_FILE}.*.tmp"))
    if (out / "records").is_dir():
        found += list((out / "records").glob("*/*/.seed*.json.*.tmp"))
    removed = []
    for path in found:
        try:
            if path.is_file() and not path.is_symlink():
                path.unlink()
                removed.append(path)
        except OSError:
            pass
    return removed


def check_folder(
    out: str | Path, spec: SweepSpec, targets: dict[str, str]
) -> tuple[dict[str, Any], SweepSpec]:
    """What :func:`prepare_folder` would write (the manifest and the merged description), with the
    same errors, writing nothing (``aippms bench --dry-run``)."""
    out = Path(out)
    old = load_manifest(out)
    if old is None:
        if out.exists() and (out / "records").exists():
            raise SweepFolderError(
                f"{out} holds records but no {SWEEP_FILE}; it was not made by 'aippms bench' "
                "(or the file was deleted). Use a new --out folder."
            )
        merged = spec
        stored_targets: dict[str, str] = {}
        sessions: list[dict[str, Any]] = []
    else:
        stored_targets = dict(old.get("targets", {}))
        sessions = list(old.get("sessions", []))
        raw = old["spec"]
        if _as_json(raw.get("world", {})) != _as_json(spec.world):
            raise SweepFolderError(
                f"{out} was run with world settings {raw.get('world', {})}, this command asks for "
                f"{dict(spec.world)}; use a new --out folder to compare worlds."
            )
        for m in spec.methods:
            stored = raw.get("options", {})
            if m in stored and _as_json(stored[m]) != _as_json(spec.options[m]):
                raise SweepFolderError(
                    f"{out} holds runs of {m!r} with options {raw['options'][m]}, this command "
                    f"asks for {dict(spec.options[m])}; use a new --out folder (or delete "
                    f"{out / 'records' / m}) to run other settings."
                )
            if m in stored_targets and stored_targets[m] != targets[m]:
                raise SweepFolderError(
                    f"{out} holds runs of {m!r} made by {stored_targets[m]}, but {m!r} is now "
                    f"{targets[m]}; use a new --out folder."
                )
        merged = _merge(raw, spec)
    inputs = sweep_inputs(spec)
    if old is not None:
        old_inputs = old.get("inputs")
        if old_inputs is not None and not isinstance(old_inputs, dict):
            raise SweepFolderError(
                f"{out / SWEEP_FILE} is damaged: inputs should be an object, got "
                f"{old_inputs!r}; restore the file from a copy or start a new --out folder."
            )
        if old_inputs:
            _check_inputs(out, old_inputs, inputs)
            inputs = {**inputs, "code_version": old_inputs.get("code_version")}
    data = {
        "version": MANIFEST_VERSION,
        "spec": merged.to_dict(),
        "targets": {**stored_targets, **targets},
        "inputs": inputs,
        "sessions": sessions,
    }
    return data, merged


def file_digest(path: str | Path) -> str:
    """The SHA-256 of the file at ``path`` (hex), read in chunks."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(2**20), b""):
            h.update(chunk)
    return h.hexdigest()


def sweep_inputs(spec: SweepSpec) -> dict[str, Any]:
    """What the runs of ``spec`` are made from beyond its settings: the content of a ``--field``
    file (``{"path", "sha256", "bytes"}``), the obstacles and the code version."""
    from aippms_opt import __version__

    field = spec.world.get("field")
    pinned: dict[str, Any] = {"code_version": __version__, "field": None}
    if isinstance(field, str):
        path = Path(field.partition("::")[0])
        try:
            pinned["field"] = {
                "path": str(path),
                "sha256": file_digest(path),
                "bytes": path.stat().st_size,
            }
        except OSError as exc:
            raise SweepFolderError(f"cannot read the field file {path} ({exc}).") from None
    pinned["obstacles"] = spec.world.get("obstacles", [])
    return pinned


def _check_inputs(out: Path, old: dict[str, Any], new: dict[str, Any]) -> None:
    """Refuse to extend a sweep whose field file changed content since its runs were made."""
    was, now = old.get("field"), new.get("field")
    if not isinstance(was, dict) or not isinstance(now, dict):
        return
    if was.get("sha256") != now.get("sha256"):
        raise SweepFolderError(
            f"the field file {now['path']} has changed since the runs in {out} were made "
            f"(sha256 {str(was.get('sha256'))[:12]}..., {was.get('bytes')} bytes then; "
            f"{now['sha256'][:12]}..., {now['bytes']} bytes now): its runs would mix two maps. "
            f"Restore the original file to finish the sweep, or run the new map in a new --out "
            "folder."
        )


def _as_json(settings: Any) -> Any:
    """``settings`` as ``sweep.json`` stores them (tuples become lists), for comparisons."""
    return json.loads(json.dumps(dict(settings), allow_nan=False))


def _merge(raw: dict[str, Any], spec: SweepSpec) -> SweepSpec:
    if not raw.get("methods"):
        return spec
    methods = list(raw["methods"]) + [m for m in spec.methods if m not in raw["methods"]]
    options = {m: dict(raw.get("options", {}).get(m, {})) for m in raw["methods"]}
    options.update({m: dict(spec.options[m]) for m in spec.methods})
    return SweepSpec(
        methods=tuple(methods),
        budgets=tuple(sorted(set(raw["budgets"]) | set(spec.budgets))),
        sigmas=tuple(sorted(set(raw["sigmas"]) | set(spec.sigmas))),
        options=options,
        world=dict(spec.world),
        **_merged_seeds(raw, spec),
    )


def _merged_seeds(raw: dict[str, Any], spec: SweepSpec) -> dict[str, Any]:
    """``{"trials": k}`` or ``{"seeds": [...]}``: the union of the folder's seeds and ``spec``'s."""
    old = raw.get("seeds")
    if old is None and spec.seeds is None:
        return {"trials": max(int(raw["trials"]), spec.trials)}
    seeds = set(range(int(raw["trials"])) if old is None else old) | set(spec.seed_list)
    return {"seeds": tuple(sorted(seeds)), "trials": len(seeds)}


def add_session(out: str | Path, session: dict[str, Any]) -> None:
    """Append one invocation's summary (elapsed time, runs, workers, machine) to ``sweep.json``."""
    out = Path(out)
    data = load_manifest(out)
    if data is None:
        return
    session = {**session, "machine": machine_info()}
    data.setdefault("sessions", []).append(session)
    _write_manifest(out, data)


def machine_info() -> dict[str, Any]:
    """Where the sweep ran: platform, CPU count, Python and numpy versions."""
    import os

    import numpy as np

    return {
        "platform": platform.platform(),
        "processor": _cpu_model(),
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": np.__version__,
    }


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


@dataclass(frozen=True)
class RecordState:
    """What the file at a task's record path holds.

    Attributes
    ----------
    state
        ``"missing"`` (no file), ``"done"`` (a valid record of a finished run), ``"failed"`` (a
        valid error record) or ``"corrupt"`` (a file that does not parse or fails
        :func:`~aippms_opt.record.check_record`; it is rerun).
    reason
        Why a ``"corrupt"`` file is corrupt (empty otherwise).
    record
        The parsed record of a ``"done"`` or ``"failed"`` file.
    """

    state: str
    reason: str = ""
    record: dict[str, Any] | None = None


def record_status(out: str | Path, task: Task) -> RecordState:
    """The :class:`RecordState` of ``task`` in ``out``, checked by the one record validator.

    Raises
    ------
    SweepFolderError
        When the file at the task's path is a valid record of another run (another method, case
        or seed: a file copied or moved by hand).
    """
    path = record_path(out, task)
    if not path.exists():
        return RecordState("missing")
    try:
        data = load_record_dict(path)
    except RecordError as exc:
        return RecordState("corrupt", str(exc).removeprefix(f"{path}: "))
    if data.get("status") == "interrupted":
        return RecordState("corrupt", "the partial record of an interrupted run")
    case = data["case"]
    same = (
        data["method"] == task.method
        and _close(case["budget"], task.budget)
        and _close(case["sigma_s"], task.sigma_s)
        and case["seed"] == task.seed
    )
    if not same:
        raise SweepFolderError(
            f"{path} is the record of {data['method']!r} on {case}, not of {task.key}; the "
            "folder was edited by hand. Move the file away and rerun."
        )
    return RecordState("failed" if data.get("status") == "error" else "done", record=data)


def record_state(out: str | Path, task: Task) -> str:
    """``"missing"``, ``"done"``, ``"failed"`` or ``"corrupt"`` for ``task`` in ``out``.

    The state of :func:`record_status`; a corrupt file (cut off, not JSON, a stub, a metric out of
    range) will be rerun by the next ``aippms bench``.
    """
    return record_status(out, task).state


def sweep_running(out: str | Path) -> str | None:
    """The process id (as text) of an ``aippms bench`` running in ``out`` now, else ``None``.

    Reads the lock of :func:`folder_lock` without taking it (works on a read-only folder).
    """
    path = Path(out) / LOCK_FILE
    try:
        import fcntl
    except ImportError:  # pragma: no cover - no advisory locks on this platform
        return None
    try:
        fh = open(path)
    except OSError:
        return None
    with fh:
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_SH | fcntl.LOCK_NB)
        except OSError:
            return fh.read().strip() or "unknown"
        fcntl.flock(fh.fileno(), fcntl.LOCK_UN)
    return None


def _close(a: object, b: float) -> bool:
    return isinstance(a, (int, float)) and abs(float(a) - b) <= 1e-12 * max(1.0, abs(b))
