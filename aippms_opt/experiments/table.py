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
import tempfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from aippms_opt.experiments.spec import case_name
from aippms_opt.experiments.store import SweepFolderError, load_manifest

__all__ = [
    "RUN_COLUMNS",
    "TIMING_COLUMNS",
    "SweepTables",
    "iter_records",
    "build_tables",
    "write_tables",
    "load_tables",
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


def iter_records(out: str | Path) -> Iterator[tuple[Path, dict[str, Any]]]:
    """``(path, record dict)`` of every record under ``out/records``, in path order.

    Files that do not parse are skipped (they count as missing and a rerun redoes them).
    """
    root = Path(out) / "records"
    for path in sorted(root.glob("*/*/seed*.json")):
        try:
            data = json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError, OSError):
            continue
        if isinstance(data, dict) and "method" in data and "case" in data:
            yield path, data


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


def build_tables(out: str | Path) -> SweepTables:
    """Read every record of the sweep folder ``out`` into :class:`SweepTables`."""
    out = Path(out)
    if not (out / "records").is_dir():
        raise SweepFolderError(
            f"{out} has no records/ folder; run 'aippms bench --out {out}' first."
        )
    runs, hist, times, drills = [], [], [], []
    for path, d in iter_records(out):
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


def _atomic(path: Path, write: Callable[[str], None]) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_tables(out: str | Path) -> SweepTables:
    """Rebuild the tables of ``out`` from its records and write them (atomically)."""
    out = Path(out)
    tables = build_tables(out)
    _atomic(out / "table.csv", lambda p: tables.runs.to_csv(p, index=False))
    for name in ("runs", "histories", "plan_times", "drills"):
        target = out / ("table.parquet" if name == "runs" else f"{name}.parquet")
        frame = getattr(tables, name)
        _atomic(target, lambda p, f=frame: f.to_parquet(p, index=False, engine="pyarrow"))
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
