"""Tidy tables of a sweep, rebuilt from its records (the records are the source of truth).

``runs`` (``table.csv`` and ``table.parquet``): one row per run, sorted by method (sweep order),
budget, sigma_s and seed, with the columns of :data:`RUN_COLUMNS`. The long tables behind the
figures (Parquet): ``histories`` (one row per run and budget unit: trace, rmse, ei), ``plan_times``
(one row per planning call) and ``drills`` (one row per drill: index, fraction of the trajectory,
position).

Error records appear in ``runs`` with ``status = "error"``, the first line of the error in ``error``
and empty metrics; they are left out of the long tables.
"""

from __future__ import annotations

import json
import os
import re
import tempfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from aippms_opt.errors import RecordError
from aippms_opt.experiments.spec import case_name
from aippms_opt.experiments.store import SweepFolderError, load_manifest, sweep_running
from aippms_opt.record import FILE_MODE, load_record_dict

__all__ = [
    "RUN_COLUMNS",
    "TIMING_COLUMNS",
    "SweepTables",
    "FolderAudit",
    "IncompleteSweepError",
    "audit_folder",
    "iter_records",
    "build_tables",
    "write_tables",
    "load_tables",
    "checked_tables",
]

#: Columns of the per-run table, in order.
RUN_COLUMNS: tuple[str, ...] = (
    "method",
    "case",
    "budget",
    "sigma_s",
    "seed",
    "status",
    "final_trace",
    "final_rmse",
    "final_ei",
    "variance_reduction",
    "n_drills",
    "budget_spent",
    "goal_reached",
    "goal_distance",
    "n_plans",
    "plan_time_mean",
    "plan_time_median",
    "plan_time_p90",
    "plan_time_max",
    "wall_time",
    "error",
    "record",
)

#: Columns that measure time and so differ between otherwise identical executions.
TIMING_COLUMNS: tuple[str, ...] = (
    "plan_time_mean",
    "plan_time_median",
    "plan_time_p90",
    "plan_time_max",
    "wall_time",
)

_METRICS = (
    "final_trace",
    "final_rmse",
    "final_ei",
    "variance_reduction",
    "budget_spent",
    "goal_distance",
    "plan_time_mean",
    "plan_time_median",
    "plan_time_p90",
    "plan_time_max",
)
_KEYS = ["method", "budget", "sigma_s", "seed"]


@dataclass(frozen=True)
class SweepTables:
    """The four tables of a sweep (see the module docstring)."""

    runs: pd.DataFrame
    histories: pd.DataFrame
    plan_times: pd.DataFrame
    drills: pd.DataFrame


class IncompleteSweepError(SweepFolderError):
    """A report or figures were asked of a sweep folder with missing, corrupt, duplicated or
    foreign runs (pass ``allow_partial`` to make them from the valid runs anyway)."""


@dataclass(frozen=True)
class FolderAudit:
    """What the records of a sweep folder hold, against what its ``sweep.json`` asked for.

    Attributes
    ----------
    records
        ``(path, record)`` of every valid record filed at its own path and belonging to the sweep.
    expected
        Runs ``sweep.json`` asks for (``None`` without one).
    missing
        Keys ``method/case/seedK`` of asked-for runs with no file.
    corrupt
        ``(file, reason)`` of files that do not parse or fail the record checks.
    duplicated
        ``(file, reason)`` of valid records filed under another run's path (a copy of that run).
    foreign
        ``(file, reason)`` of valid records that are not part of the sweep (other cases, seeds or
        methods than ``sweep.json`` lists, or other world or planner settings): mixing them would
        make a mixed report.
    running
        The process id of an ``aippms bench`` still writing into the folder, else ``None``.
    """

    out: Path
    records: list[tuple[Path, dict[str, Any]]] = field(default_factory=list)
    expected: int | None = None
    missing: list[str] = field(default_factory=list)
    corrupt: list[tuple[str, str]] = field(default_factory=list)
    duplicated: list[tuple[str, str]] = field(default_factory=list)
    foreign: list[tuple[str, str]] = field(default_factory=list)
    running: str | None = None

    @property
    def complete(self) -> bool:
        """True when every asked-for run has a valid record and nothing else is there."""
        bad = self.missing or self.corrupt or self.duplicated or self.foreign
        return not bad and self.running is None and self.expected is not None

    def problems(self, limit: int = 10) -> list[str]:
        """One line per kind of problem, naming up to ``limit`` files or runs."""

        def show(items: list[str]) -> str:
            more = f"; ... and {len(items) - limit} more" if len(items) > limit else ""
            return "; ".join(items[:limit]) + more

        lines = []
        if self.expected is None:
            lines.append(
                "no sweep.json: which runs the sweep asked for is unknown, so a missing run "
                "cannot be detected (restore sweep.json from a copy)"
            )
        if self.running is not None:
            lines.append(
                f"the sweep is still running (aippms bench, process {self.running}): the folder "
                "is incomplete"
            )
        if self.missing:
            lines.append(f"{len(self.missing)} missing run(s): {show(self.missing)}")
        for label, items in (
            ("corrupt", self.corrupt),
            ("duplicated", self.duplicated),
            ("foreign (not of this sweep)", self.foreign),
        ):
            if items:
                lines.append(
                    f"{len(items)} {label} record(s): " + show([f"{f} ({r})" for f, r in items])
                )
        return lines

    def check(self, allow_partial: bool = False) -> None:
        """Raise :class:`IncompleteSweepError` unless complete (or ``allow_partial``)."""
        if self.complete or allow_partial:
            return
        have = f" of {self.expected}" if self.expected is not None else ""
        raise IncompleteSweepError(
            f"{self.out} is not a complete sweep ({len(self.records)} valid{have} runs):\n  - "
            + "\n  - ".join(self.problems())
            + "\nRerun 'aippms bench' with the same settings to redo what is missing or corrupt "
            "(move duplicated and foreign files away first), or pass --allow-partial to report on "
            "the valid runs only (every table then states its n)."
        )


_SEED_FILE = re.compile(r"^seed(\d+)\.json$")


def _plain(value: Any) -> Any:
    return json.loads(json.dumps(value, allow_nan=False))


def audit_folder(out: str | Path) -> FolderAudit:
    """Check every record of sweep folder ``out`` (:func:`aippms_opt.record.check_record`, its
    path, its sweep) and list what is missing, corrupt, duplicated or foreign."""
    out = Path(out)
    root = out / "records"
    if not root.is_dir():
        raise SweepFolderError(
            f"{out} has no records/ folder; run 'aippms bench --out {out}' first."
        )
    manifest = load_manifest(out)
    expected: dict[str, tuple[str, float, float, int]] | None = None
    world: dict[str, Any] = {}
    options: dict[str, dict[str, Any]] = {}
    if manifest is not None:
        spec = manifest["spec"]
        world, options = dict(spec.get("world", {})), dict(spec.get("options", {}))
        expected = {
            f"{m}/{case_name(float(b), float(s))}/seed{k}": (m, float(b), float(s), k)
            for k in (
                spec["seeds"] if spec.get("seeds") is not None else range(int(spec["trials"]))
            )
            for b in spec["budgets"]
            for s in spec["sigmas"]
            for m in spec["methods"]
        }
    audit = FolderAudit(
        out, expected=None if expected is None else len(expected), running=sweep_running(out)
    )
    seen: set[str] = set()
    for path in sorted(root.glob("*/*/*.json")):
        rel = path.relative_to(out).as_posix()
        seed_match = _SEED_FILE.match(path.name)
        if seed_match is None:
            audit.foreign.append((rel, "not named seed<k>.json"))
            continue
        key = f"{path.parent.parent.name}/{path.parent.name}/seed{int(seed_match[1])}"
        try:
            data = load_record_dict(path)
        except RecordError as exc:
            audit.corrupt.append((rel, str(exc).removeprefix(f"{path}: ")))
            continue
        if data.get("status") == "interrupted":
            audit.corrupt.append((rel, "the partial record of an interrupted run"))
            continue
        case = data["case"]
        own = f"{data['method']}/{case_name(float(case['budget']), float(case['sigma_s']))}"
        own += f"/seed{case['seed']}"
        if own != key:
            audit.duplicated.append((rel, f"a copy of the record of {own}"))
            continue
        if expected is not None and key not in expected:
            audit.foreign.append((rel, "a run sweep.json does not list"))
            continue
        why = _mismatch(data, world, options.get(data["method"], {}))
        if why:
            audit.foreign.append((rel, why))
            continue
        seen.add(key)
        audit.records.append((path, data))
    _split_mixed_settings(audit)
    if expected is not None:
        audit.missing.extend(k for k in expected if k not in seen and not _has_file(out, k))
    return audit


def _split_mixed_settings(audit: FolderAudit) -> None:
    """Records of one method whose planner settings differ from the method's other runs are
    foreign (a run copied in from another experiment); the most common settings stay.

    Only the settings every record of the method has are compared: one that some records lack
    was added by a later version (a record written before it cannot hold it)."""
    runs: dict[str, list[tuple[int, dict[str, Any]]]] = {}
    for i, (_, data) in enumerate(audit.records):
        if data.get("status") != "error":
            runs.setdefault(data["method"], []).append((i, _plain(data.get("settings") or {})))
    groups: dict[str, dict[str, list[int]]] = {}
    for method, rows in runs.items():
        shared = set.intersection(*(set(settings) for _, settings in rows))
        for i, settings in rows:
            key = json.dumps({k: settings[k] for k in shared}, sort_keys=True)
            groups.setdefault(method, {}).setdefault(key, []).append(i)
    drop: dict[int, str] = {}
    for method, by_settings in groups.items():
        if len(by_settings) < 2:
            continue
        keep = max(by_settings, key=lambda k: len(by_settings[k]))  # ties: the first in path order
        common = json.loads(keep)
        for key, indices in by_settings.items():
            if key == keep:
                continue
            other = json.loads(key)
            diff = sorted(k for k in set(common) | set(other) if common.get(k) != other.get(k))
            text = ", ".join(f"{k} = {other.get(k)!r} (others: {common.get(k)!r})" for k in diff)
            for i in indices:
                drop[i] = f"planner settings differ from the other runs of {method}: {text}"
    if drop:
        for i, (path, _) in enumerate(audit.records):
            if i in drop:
                audit.foreign.append((path.relative_to(audit.out).as_posix(), drop[i]))
        audit.records[:] = [r for i, r in enumerate(audit.records) if i not in drop]


def _has_file(out: Path, key: str) -> bool:
    return (out / "records" / f"{key}.json").exists()


def _mismatch(data: dict[str, Any], world: dict[str, Any], options: dict[str, Any]) -> str:
    """Why a record was made with other world or planner settings than the sweep's ("" if not)."""
    case, settings = data["case"], data.get("settings") or {}
    for k, v in world.items():
        # None is "the world's default" (e.g. --field without --goal: the domain's top-right
        # corner); the record holds the point it resolved to
        if v is not None and k in case and _plain(case[k]) != _plain(v):
            return f"world {k} = {case[k]!r}, the sweep's is {v!r}"
    if data.get("status") == "error":
        return ""
    for k, v in options.items():
        if k in settings and _plain(settings[k]) != _plain(v):
            return f"setting {k} = {settings[k]!r}, the sweep's is {v!r}"
    return ""


def iter_records(out: str | Path) -> Iterator[tuple[Path, dict[str, Any]]]:
    """``(path, record dict)`` of every valid record of the sweep in ``out``, in path order.

    Only records that pass :func:`audit_folder` (valid, at their own path, of this sweep); use
    :func:`audit_folder` to see what was left out and why.
    """
    yield from audit_folder(out).records


def _first_line(text: str | None) -> str | None:
    return None if text is None else text.strip().splitlines()[0] if text.strip() else ""


def _run_row(path: Path, out: Path, d: dict[str, Any]) -> dict[str, Any]:
    case = d["case"]
    m = d.get("metrics") or {}
    ok = d.get("status") != "error"
    row: dict[str, Any] = {
        "method": d["method"],
        "case": case_name(float(case["budget"]), float(case["sigma_s"])),
        "budget": float(case["budget"]),
        "sigma_s": float(case["sigma_s"]),
        "seed": int(case["seed"]),
        "status": d.get("status", "completed"),
    }
    for key in _METRICS:
        value = m.get(key) if ok else None
        row[key] = np.nan if value is None else float(value)
    row["n_drills"] = m.get("n_drills") if ok else None
    row["goal_reached"] = d.get("goal_reached") if ok else None
    row["n_plans"] = len(d.get("plan_times") or []) if ok else None
    row["wall_time"] = np.nan if d.get("wall_time") is None else float(d["wall_time"])
    row["error"] = _first_line(d.get("error"))
    row["record"] = path.relative_to(out).as_posix()
    return row


def _method_order(out: Path, methods: list[str]) -> list[str]:
    manifest = load_manifest(out)
    first = list(manifest["spec"]["methods"]) if manifest else []
    return first + sorted(set(methods) - set(first))


def build_tables(out: str | Path, audit: FolderAudit | None = None) -> SweepTables:
    """Read every valid record of the sweep folder ``out`` into :class:`SweepTables`.

    ``audit`` (from :func:`audit_folder`) saves reading the folder twice.
    """
    out = Path(out)
    audit = audit_folder(out) if audit is None else audit
    runs, hist, times, drills = [], [], [], []
    for path, d in audit.records:
        row = _run_row(path, out, d)
        runs.append(row)
        if row["status"] == "error":
            continue
        key = {k: row[k] for k in _KEYS}
        m = d.get("metrics") or {}
        for u, (tr, rm, ei) in enumerate(
            zip(m.get("trace", []), m.get("rmse", []), m.get("ei", []), strict=False)
        ):
            hist.append({**key, "spent": float(u), "trace": tr, "rmse": rm, "ei": ei})
        for call, t in enumerate(d.get("plan_times") or []):
            times.append({**key, "call": call, "seconds": float(t)})
        traj = d.get("trajectory") or []
        steps = max(len(traj) - 1, 1)
        for idx in d.get("drills") or []:
            x, y = traj[idx] if idx < len(traj) else (np.nan, np.nan)
            drills.append({**key, "index": int(idx), "fraction": idx / steps, "x": x, "y": y})
    runs_df = pd.DataFrame(runs, columns=list(RUN_COLUMNS))
    runs_df["n_drills"] = runs_df["n_drills"].astype("Int64")
    runs_df["n_plans"] = runs_df["n_plans"].astype("Int64")
    runs_df["goal_reached"] = runs_df["goal_reached"].astype("boolean")
    runs_df["seed"] = runs_df["seed"].astype("int64")
    order = _method_order(out, runs_df["method"].unique().tolist())
    frames = [
        runs_df,
        pd.DataFrame(hist, columns=[*_KEYS, "spent", "trace", "rmse", "ei"]),
        pd.DataFrame(times, columns=[*_KEYS, "call", "seconds"]),
        pd.DataFrame(drills, columns=[*_KEYS, "index", "fraction", "x", "y"]),
    ]
    extra = [[], ["spent"], ["call"], ["index"]]
    sorted_frames = [_sort(f, order, e) for f, e in zip(frames, extra, strict=True)]
    return SweepTables(*sorted_frames)


def _sort(df: pd.DataFrame, order: list[str], extra: list[str]) -> pd.DataFrame:
    rank = {m: i for i, m in enumerate(order)}
    df = df.assign(_rank=df["method"].map(rank))
    df = df.sort_values(["_rank", "budget", "sigma_s", "seed", *extra], kind="stable")
    return df.drop(columns="_rank").reset_index(drop=True)


def _parquet_writer(frame: pd.DataFrame) -> Callable[[str], None]:
    """What writes ``frame`` to a path (for :func:`_atomic`)."""
    return lambda p: frame.to_parquet(p, index=False, engine="pyarrow")


def _atomic(path: Path, write: Callable[[str], None]) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, FILE_MODE)  # mkstemp makes 0600; the tables get the records' usual mode
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_tables(out: str | Path, tables: SweepTables | None = None) -> SweepTables:
    """Write the tables of ``out`` (atomically, mode 0666 less the umask), rebuilt from its
    records unless ``tables`` are given."""
    out = Path(out)
    tables = build_tables(out) if tables is None else tables
    _atomic(out / "table.csv", lambda p: tables.runs.to_csv(p, index=False))
    for name in ("runs", "histories", "plan_times", "drills"):
        target = out / ("table.parquet" if name == "runs" else f"{name}.parquet")
        frame = getattr(tables, name)
        _atomic(target, _parquet_writer(frame))
    return tables


def load_tables(out: str | Path, *, rebuild: bool = True) -> SweepTables:
    """The tables of ``out``: rebuilt from the records (default) or read from the Parquet files."""
    out = Path(out)
    if rebuild:
        return write_tables(out)
    try:
        return SweepTables(
            pd.read_parquet(out / "table.parquet"),
            pd.read_parquet(out / "histories.parquet"),
            pd.read_parquet(out / "plan_times.parquet"),
            pd.read_parquet(out / "drills.parquet"),
        )
    except FileNotFoundError as exc:
        raise SweepFolderError(
            f"{out} has no tables yet ({exc}); run 'aippms plot {out}'."
        ) from exc


def checked_tables(
    out: str | Path, *, allow_partial: bool = False
) -> tuple[SweepTables, FolderAudit]:
    """The tables of ``out`` built in memory (nothing is written) and the folder's audit.

    Raises
    ------
    IncompleteSweepError
        When the folder has missing, corrupt, duplicated or foreign runs or a sweep is still
        running there, unless ``allow_partial`` (then the tables hold the valid runs only).
    """
    audit = audit_folder(out)
    audit.check(allow_partial)
    return build_tables(out, audit), audit
