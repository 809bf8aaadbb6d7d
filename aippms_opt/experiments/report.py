"""The Markdown report of a sweep: result tables, paired comparisons, planning times, figures.

:func:`write_report` writes ``DIR/report.md`` (or any path, e.g. the repository's REPRODUCTION.md,
with the figure links made relative to it). The tables are computed by pure functions on the run
table (:func:`summary_table`, :func:`paired_comparison`, :func:`plan_time_table`) so notebooks can
use them as DataFrames.

Statistics: mean +- sample standard deviation over the successful seeds of a case; the paired
comparison uses that every method ran on the same worlds (seed k is world k) and tests the per-seed
differences with the Wilcoxon signed-rank test (two-sided, 5 %).
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from aippms_opt.experiments.store import load_manifest
from aippms_opt.experiments.table import FolderAudit, SweepTables, checked_tables

__all__ = [
    "REPORT_MARKER",
    "markdown_table",
    "summary_table",
    "paired_comparison",
    "plan_time_table",
    "runs_overview",
    "render_report",
    "write_report",
]

#: The last line of every report written here: how ``aippms report``/``plot`` know a file is theirs
#: to overwrite (any other existing file is refused without ``--force``).
REPORT_MARKER = "<!-- written by aippms report; rerunning the command overwrites this file -->"

_CASE = ["budget", "sigma_s"]


def markdown_table(df: pd.DataFrame) -> str:
    """A GitHub Markdown table of ``df`` (index ignored; cells as ``str``, never reformatted):
    ``DataFrame.to_markdown`` (tabulate), columns padded to their widest cell."""
    return df.astype(str).to_markdown(index=False, tablefmt="github", disable_numparse=True)


def _ok(runs: pd.DataFrame) -> pd.DataFrame:
    return runs[runs["status"] != "error"]


def _methods(runs: pd.DataFrame) -> list[str]:
    return list(dict.fromkeys(runs["method"]))


def _case_label(b: float, s: float) -> str:
    return f"b = {b:g}, σ_s = {s:g}"


def summary_table(
    runs: pd.DataFrame,
    column: str,
    *,
    scale: float = 1.0,
    digits: int = 1,
    higher_is_better: bool = True,
) -> pd.DataFrame:
    """``mean ± std`` of ``column`` per case (rows) and method (columns); the best mean in bold.

    Cells are empty for a method with no successful run in a case; ``n`` is the number of
    successful seeds of the row's cells (``"2-3"`` when they differ; a cell with fewer seeds than
    the most in its row then says ``(n = 2)``), so a partial sweep shows the n it has.
    """
    ok = _ok(runs)
    methods = _methods(runs)
    rows = []
    for (b, s), grp in ok.groupby(_CASE, sort=True):
        stats = grp.groupby("method")[column].agg(["mean", "std", "count"])
        means = {m: stats.loc[m, "mean"] * scale for m in methods if m in stats.index}
        finite = {m: v for m, v in means.items() if np.isfinite(v)}
        best = (
            (max if higher_is_better else min)(finite, key=lambda m: finite[m]) if finite else None
        )
        counts = {m: int(stats.loc[m, "count"]) for m in methods if m in stats.index}
        lo, hi = min(counts.values()), max(counts.values())
        row: dict[str, Any] = {"case": _case_label(b, s), "n": hi if lo == hi else f"{lo}-{hi}"}
        for m in methods:
            if m not in stats.index:
                row[m] = ""
                continue
            mean, std = stats.loc[m, "mean"] * scale, stats.loc[m, "std"] * scale
            cell = f"{mean:.{digits}f}" + (f" ± {std:.{digits}f}" if np.isfinite(std) else "")
            cell = f"**{cell}**" if m == best and len(finite) > 1 else cell
            row[m] = cell + (f" (n = {counts[m]})" if counts[m] < hi else "")
        rows.append(row)
    return pd.DataFrame(rows, columns=["case", "n", *methods])


def paired_comparison(
    runs: pd.DataFrame,
    reference: str,
    column: str = "variance_reduction",
    *,
    alpha: float = 0.05,
    higher_is_better: bool = True,
) -> pd.DataFrame:
    """``reference`` against every other method, per case, on the seeds both finished.

    Columns: case, method, n (paired seeds), mean difference (reference - method, in the units of
    ``column``), p (Wilcoxon signed-rank, two-sided) and verdict ("win", "tie" or "loss" for the
    reference at level ``alpha``; with n < 6 pairs the test cannot reach 5 %, p is NaN and the
    verdict "tie").
    """
    from scipy.stats import wilcoxon

    ok = _ok(runs)
    wide = ok.pivot_table(index=[*_CASE, "seed"], columns="method", values=column)
    rows = []
    for m in _methods(runs):
        if m == reference or reference not in wide or m not in wide:
            continue
        for (b, s), grp in wide.groupby(level=_CASE, sort=True):
            pair = grp[[reference, m]].dropna()
            diff = (pair[reference] - pair[m]).to_numpy()
            n = len(diff)
            if n == 0:
                continue
            p = math.nan  # fewer than 6 pairs: the signed-rank test cannot reach 5 %
            if n >= 6:
                p = float(wilcoxon(diff).pvalue) if np.any(diff != 0) else 1.0
            sign = np.sign(diff.mean()) * (1 if higher_is_better else -1)
            significant = np.isfinite(p) and p < alpha
            verdict = (
                "win" if significant and sign > 0 else "loss" if significant and sign < 0 else "tie"
            )
            rows.append(
                {
                    "case": _case_label(b, s),
                    "method": m,
                    "n": n,
                    "mean difference": float(diff.mean()),
                    "p": p,
                    "verdict": verdict,
                }
            )
    return pd.DataFrame(rows, columns=["case", "method", "n", "mean difference", "p", "verdict"])


def _seconds(t: float) -> str:
    if not np.isfinite(t):
        return ""
    if t < 1e-3:
        return f"{t * 1e6:.0f} µs"
    if t < 1.0:
        return f"{t * 1e3:.1f} ms"
    return f"{t:.2f} s"


def plan_time_table(plan_times: pd.DataFrame, methods: Sequence[str]) -> pd.DataFrame:
    """Seconds per planning call per method and budget (all sigma_s and seeds pooled):
    mean, median and 90th percentile, and the number of calls."""
    rows = []
    for m in methods:
        for b, grp in plan_times[plan_times["method"] == m].groupby("budget", sort=True):
            t = grp["seconds"].to_numpy()
            rows.append(
                {
                    "method": m,
                    "budget": f"{b:g}",
                    "calls": len(t),
                    "mean": _seconds(t.mean()),
                    "median": _seconds(np.median(t)),
                    "p90": _seconds(np.percentile(t, 90)),
                }
            )
    return pd.DataFrame(rows, columns=["method", "budget", "calls", "mean", "median", "p90"])


def runs_overview(runs: pd.DataFrame) -> pd.DataFrame:
    """Per method: successful and failed runs, goal reached, wall time per run and in total."""
    rows = []
    for m in _methods(runs):
        r = runs[runs["method"] == m]
        ok = _ok(r)
        goal = ok["goal_reached"].astype(float).mean() if len(ok) else math.nan
        rows.append(
            {
                "method": m,
                "runs": len(ok),
                "failed": int((r["status"] == "error").sum()),
                "goal reached": f"{100 * goal:.0f}%" if np.isfinite(goal) else "",
                "drills per run": f"{ok['n_drills'].astype(float).mean():.1f}",
                "wall time per run": _seconds(float(r["wall_time"].mean())),
                "total wall time": _seconds(float(r["wall_time"].sum())),
            }
        )
    return pd.DataFrame(rows)


def _nums(values: Sequence[float]) -> str:
    return ", ".join(f"{v:g}" for v in values)


def _fmt_pairs(df: pd.DataFrame) -> pd.DataFrame:
    df = df.copy()
    df["mean difference"] = [f"{100 * v:+.1f} pts" for v in df["mean difference"]]
    df["p"] = [f"{v:.3f}" if np.isfinite(v) else "n < 6" for v in df["p"]]
    return df


def _seed_text(spec: dict[str, Any]) -> str:
    """``"0..49"`` or the runs of ``spec["seeds"]`` as ranges (``"1..3, 7, 101..150"``)."""
    seeds = spec.get("seeds")
    if seeds is None:
        return f"0..{int(spec['trials']) - 1}"
    runs: list[list[int]] = []
    for k in sorted(seeds):
        if runs and k == runs[-1][1] + 1:
            runs[-1][1] = k
        else:
            runs.append([k, k])
    return ", ".join(f"{a}..{b}" if b > a else f"{a}" for a, b in runs)


def render_report(
    tables: SweepTables,
    *,
    manifest: dict[str, Any] | None = None,
    figures: dict[str, str] | None = None,
    reference: str | None = None,
    title: str = "Benchmark sweep",
    max_errors: int = 20,
    audit: FolderAudit | None = None,
) -> str:
    """The report as Markdown text; ``figures`` maps names to (relative) image paths.

    With the ``audit`` of an incomplete folder (a report made with ``allow_partial``) the report
    opens with what is missing, corrupt, duplicated or foreign, and how many runs it is based on.
    """
    runs = tables.runs
    methods = _methods(runs)
    if reference is None:
        reference = "gp-pto" if "gp-pto" in methods else (methods[0] if methods else "")
    parts = [f"# {title}", ""]
    if audit is not None and not audit.complete:
        asked = f" of the {audit.expected} the sweep asks for" if audit.expected else ""
        parts += [
            f"**Incomplete sweep: this report is based on {len(audit.records)} runs{asked}.** "
            "Every table states the n it has.",
            "",
            *[f"- {line}" for line in audit.problems()],
            "",
        ]
    if manifest:
        spec = manifest["spec"]
        sessions = manifest.get("sessions", [])
        elapsed = sum(float(s.get("elapsed") or 0.0) for s in sessions)
        parts += [
            f"Methods: {', '.join(spec['methods'])}. Budgets: {_nums(spec['budgets'])}. "
            f"σ_s: {_nums(spec['sigmas'])}. {spec['trials']} trials "
            f"(seeds {_seed_text(spec)}) per case asked; {len(runs)} runs recorded; seed k "
            "is the same world for every method.",
            "",
        ]
        inputs = manifest.get("inputs") or {}
        if isinstance(inputs, dict) and isinstance(inputs.get("field"), dict):
            f = inputs["field"]
            parts += [
                f"Field: {f.get('path')} (sha256 {str(f.get('sha256'))[:16]}..., "
                f"{f.get('bytes')} bytes).",
                "",
            ]
        opts = {m: o for m, o in spec.get("options", {}).items() if o}
        if opts:
            parts += [
                "Planner options: " + "; ".join(f"{m}: {o}" for m, o in opts.items()) + ".",
                "",
            ]
        if spec.get("world"):
            parts += [f"World settings: {spec['world']}.", ""]
        if sessions:
            last = sessions[-1]
            mach = last.get("machine", {})
            parts += [
                f"Sweep wall time: {_seconds(elapsed)} over {len(sessions)} invocation(s) "
                f"(last: {last.get('workers') or last.get('scheduler')} worker(s)); machine: "
                f"{mach.get('processor', '?')}, {mach.get('cpus', '?')} CPUs, Python "
                f"{mach.get('python', '?')}, numpy {mach.get('numpy', '?')}.",
                "",
            ]
    parts += ["## Runs", "", markdown_table(runs_overview(runs)), ""]
    parts += [
        "## Variance reduction (%)",
        "",
        "(max - min) / max of the Tr(Σ) history of a run; mean ± std over seeds, best in bold.",
        "",
        markdown_table(summary_table(runs, "variance_reduction", scale=100.0)),
        "",
    ]
    parts += [
        "## Final RMSE",
        "",
        "RMSE of the final posterior mean against the true map on the "
        "101 x 101 grid; mean ± std, lowest in bold.",
        "",
        markdown_table(summary_table(runs, "final_rmse", digits=3, higher_is_better=False)),
        "",
    ]
    parts += [
        "## Final Tr(Σ)",
        "",
        markdown_table(summary_table(runs, "final_trace", digits=0, higher_is_better=False)),
        "",
    ]
    pairs = paired_comparison(runs, reference) if len(methods) > 1 else pd.DataFrame()
    if len(pairs):
        tally = pairs.groupby("method", sort=False)["verdict"].value_counts().unstack(fill_value=0)
        lines = [
            f"- against {m}: {int(tally.loc[m].get('win', 0))} wins, "
            f"{int(tally.loc[m].get('tie', 0))} ties, {int(tally.loc[m].get('loss', 0))} losses"
            for m in tally.index
        ]
        parts += [
            f"## Paired comparison: {reference} against each method",
            "",
            "Variance reduction of the reference minus the other method on the same worlds "
            "(percentage points); Wilcoxon signed-rank test, two-sided, 5 %.",
            "",
            *lines,
            "",
            markdown_table(_fmt_pairs(pairs)),
            "",
        ]
    parts += [
        "## Planning time per call",
        "",
        markdown_table(plan_time_table(tables.plan_times, methods)),
        "",
    ]
    captions = {
        "trace": "Tr(Σ) against budget spent, mean ± 1 std per method",
        "rmse": "RMSE against budget spent",
        "ei": "Expected improvement against budget spent",
        "drill_fractions": "Drill placements along the trajectory",
        "drill_positions": "Drill sites in the domain",
        "examples": "One example trajectory per method on the same world",
    }
    if figures:
        parts += ["## Figures", ""]
        for name, rel in figures.items():
            caption = captions.get(name, name)
            parts += [f"### {caption}", "", f"![{caption}]({rel})", ""]
    errors = runs[runs["status"] == "error"]
    if len(errors):
        parts += [
            f"## Failed runs ({len(errors)})",
            "",
            "Rerun with `--retry-failed` after fixing the cause; the full traceback is in "
            "each record's `error` field.",
            "",
        ]
        shown = errors.head(max_errors)
        parts += [markdown_table(shown[["method", "case", "seed", "error", "record"]]), ""]
        if len(errors) > max_errors:
            parts += [f"... and {len(errors) - max_errors} more (see table.csv).", ""]
    return "\n".join(parts).rstrip() + "\n\n" + REPORT_MARKER + "\n"


def write_report(
    out: str | os.PathLike[str],
    path: str | os.PathLike[str] | None = None,
    *,
    tables: SweepTables | None = None,
    figures: dict[str, Path] | None = None,
    reference: str | None = None,
    title: str = "Benchmark sweep",
    allow_partial: bool = False,
    audit: FolderAudit | None = None,
) -> Path:
    """Write the report of the sweep in ``out`` to ``path`` (default ``out/report.md``).

    ``figures`` (name -> PNG path, as :func:`~aippms_opt.experiments.figures.plot_sweep` returns)
    are linked relative to the report; by default the PNGs found in ``out/figures`` are used.
    Without ``tables`` they are built in memory from the valid records (nothing but ``path`` is
    written); a folder with missing, corrupt, duplicated or foreign runs, or one a sweep is still
    writing into, is refused unless ``allow_partial``, and the report then says what is missing.

    Raises
    ------
    IncompleteSweepError
        See above.
    """
    from aippms_opt.record import atomic_write_text

    out = Path(out)
    path = out / "report.md" if path is None else Path(path)
    if tables is None:
        tables, audit = checked_tables(out, allow_partial=allow_partial)
    if figures is None:
        found = sorted((out / "figures").glob("*.png"))
        order = ["trace", "rmse", "ei", "drill_fractions", "drill_positions", "examples"]
        by_name = {p.stem.replace("_vs_budget", ""): p for p in found}
        figures = {k: by_name[k] for k in order if k in by_name}
    rel = {
        k: Path(os.path.relpath(Path(p).resolve(), path.parent.resolve())).as_posix()
        for k, p in figures.items()
    }
    text = render_report(
        tables,
        manifest=load_manifest(out),
        figures=rel,
        reference=reference,
        title=title,
        audit=audit,
    )
    atomic_write_text(path, text)
    return path
