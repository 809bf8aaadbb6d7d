"""Tables of REPRODUCTION.md's main comparison from a sweep folder's ``table.csv``.

Prints Markdown: variance reduction and final RMSE per case and method (mean +- std over the
seeds, best in bold), GP-PTO and gp-pto-joint against MCTS-DPW on the same worlds (two-sided
Wilcoxon signed-rank test of the variance reduction at 5 %), the planning time per call (median /
90th percentile of every call, from ``plan_times.parquet``), the wall time by method, and, with
``--previous OLD.csv``, how the faithful methods' metrics compare with an earlier sweep of the
same worlds (run by run); with ``--slack DIR``, GP-PTO with ``drill_payment="slack"`` against the
same seeds of the main sweep.

Run: ``.venv/bin/python reproduction/main_tables.py runs/sweep [--previous old_table.csv]``
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.stats import wilcoxon

from aippms_opt.planners import BUILTIN_PLANNERS

#: every built-in method, the coverage baselines last
METHODS = list(BUILTIN_PLANNERS)
FAITHFUL = ["gp-pto", "gp-pto-offline", "mcts-dpw", "ergodic", "ergodic-gp", "random"]
CASES = [(b, s) for b in (30.0, 60.0, 100.0) for s in (0.1, 0.5, 1.0)]
COMPARED = ["final_trace", "final_rmse", "final_ei", "variance_reduction", "n_drills",
            "budget_spent", "goal_distance"]  # fmt: skip


def label(b: float, s: float) -> str:
    return f"b = {b:g}, sigma_s = {s:g}"


def cell_table(runs: pd.DataFrame, methods: list[str], key: str, scale: float, digits: int,
               best: str) -> str:  # fmt: skip
    lines = ["| case | " + " | ".join(methods) + " |", "| --- |" + " --- |" * len(methods)]
    for b, s in CASES:
        stats = {}
        for m in methods:
            v = scale * runs[(runs.method == m) & (runs.budget == b) & (runs.sigma_s == s)][key]
            stats[m] = (v.mean(), v.std(ddof=1), len(v))
        pick = (max if best == "max" else min)(stats, key=lambda m: stats[m][0])
        cells = []
        for m in methods:
            mean, std, n = stats[m]
            text = f"{mean:.{digits}f} ± {std:.{digits}f}"
            cells.append(f"**{text}**" if m == pick else text)
        lines.append(f"| {label(b, s)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def versus(runs: pd.DataFrame, a: str, b_: str) -> str:
    lines = ["| | sigma_s = 0.1 | sigma_s = 0.5 | sigma_s = 1.0 |", "| --- | --- | --- | --- |"]
    tally = {"win": 0, "tie": 0, "loss": 0}
    for b in (30.0, 60.0, 100.0):
        cells = []
        for s in (0.1, 0.5, 1.0):
            sel = runs[(runs.budget == b) & (runs.sigma_s == s)]
            x = sel[sel.method == a].set_index("seed").variance_reduction
            y = sel[sel.method == b_].set_index("seed").variance_reduction
            seeds = x.index.intersection(y.index)
            d = 100 * (x[seeds] - y[seeds])
            p = float(wilcoxon(d).pvalue) if np.any(d != 0) else 1.0
            word = "tie" if p >= 0.05 else ("win" if d.mean() > 0 else "loss")
            tally[word] += 1
            extra = f", p = {p:.2g}" if word == "tie" else ""
            cells.append(f"{word} ({d.mean():+.1f} pts{extra})")
        lines.append(f"| b = {b:g} | " + " | ".join(cells) + " |")
    lines.append("")
    lines.append(f"{a} against {b_}: {tally['win']} wins, {tally['tie']} ties, "
                 f"{tally['loss']} losses (n = {len(seeds)} paired worlds per case).")  # fmt: skip
    return "\n".join(lines)


def _ms(t: float) -> str:
    if t >= 1.0:
        return f"{t:.1f} s"
    ms = 1e3 * t
    return f"{ms:.0f} ms" if ms >= 10 else (f"{ms:.1f} ms" if ms >= 1 else f"{ms:.2f} ms")


def plan_times(folder: Path, methods: list[str]) -> str:
    pt = pd.read_parquet(folder / "plan_times.parquet")
    tcol = next(c for c in ("plan_time", "seconds", "time") if c in pt.columns)
    lines = ["| method | b = 30 | b = 60 | b = 100 |", "| --- | --- | --- | --- |"]
    for m in methods:
        cells = []
        for b in (30.0, 60.0, 100.0):
            t = pt[(pt.method == m) & (pt.budget == b)][tcol].dropna()
            cells.append(f"{_ms(t.median())} / {_ms(t.quantile(0.9))}" if len(t) else "-")
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def wall_times(runs: pd.DataFrame, methods: list[str]) -> str:
    total = runs.wall_time.sum()
    lines = ["| method | runs | wall time per run (mean) | total | share |",
             "| --- | --- | --- | --- | --- |"]  # fmt: skip
    for m in sorted(methods, key=lambda m: -runs[runs.method == m].wall_time.sum()):
        w = runs[runs.method == m].wall_time
        lines.append(f"| {m} | {len(w)} | {w.mean():.2f} s | {w.sum():.0f} s | "
                     f"{100 * w.sum() / total:.1f} % |")  # fmt: skip
    lines.append(f"| all | {len(runs)} | | {total:.0f} s | |")
    return "\n".join(lines)


def against_previous(runs: pd.DataFrame, old: pd.DataFrame) -> str:
    """The faithful methods run by run against an earlier sweep of the same worlds.

    A metric's difference is relative to the larger of the two values, and none below 1e-12
    absolute (a goal distance of 0 against 1e-14 is the same run); a metric that became or stopped
    being NaN is an infinite difference.
    """
    key = ["method", "budget", "sigma_s", "seed"]
    both = runs.merge(old, on=key, suffixes=("", "_old"))
    lines = ["| method | runs compared | runs with every metric equal (1e-9 relative) | "
             "largest relative difference | largest variance-reduction difference (points) | "
             "runs with another drill count |",
             "| --- | --- | --- | --- | --- | --- |"]  # fmt: skip
    for m in FAITHFUL:
        sel = both[both.method == m]
        if sel.empty:
            continue
        worst, equal = 0.0, 0
        for _, row in sel.iterrows():
            ok = True
            for c in COMPARED:
                a, b = float(row[c]), float(row[c + "_old"])
                if math.isnan(a) and math.isnan(b):
                    continue
                if math.isnan(a) or math.isnan(b):
                    rel = math.inf
                elif abs(a - b) <= 1e-12:
                    rel = 0.0
                else:
                    rel = abs(a - b) / max(abs(a), abs(b))
                worst = max(worst, rel)
                ok &= rel <= 1e-9
            equal += ok
        vr = 100 * (sel.variance_reduction - sel.variance_reduction_old).abs().max()
        drills = int((sel.n_drills != sel.n_drills_old).sum())
        lines.append(f"| {m} | {len(sel)} | {equal} | {worst:.2g} | {vr:.2g} | {drills} |")
    return "\n".join(lines)


def slack_table(runs: pd.DataFrame, slack: pd.DataFrame) -> str:
    """GP-PTO with ``drill_payment="slack"`` against the same seeds of the main sweep."""
    lines = ["| case | VR end | VR slack | RMSE end | RMSE slack | drills end | drills slack |",
             "| --- | --- | --- | --- | --- | --- | --- |"]  # fmt: skip
    for b, s in CASES:
        new = slack[(slack.budget == b) & (slack.sigma_s == s) & (slack.method == "gp-pto")]
        old = runs[(runs.budget == b) & (runs.sigma_s == s) & (runs.method == "gp-pto")]
        old = old[old.seed.isin(new.seed)]
        cells = [100 * old.variance_reduction.mean(), 100 * new.variance_reduction.mean(),
                 old.final_rmse.mean(), new.final_rmse.mean(), old.n_drills.mean(),
                 new.n_drills.mean()]  # fmt: skip
        lines.append(f"| {label(b, s)} | {cells[0]:.1f} | {cells[1]:.1f} | {cells[2]:.3f} | "
                     f"{cells[3]:.3f} | {cells[4]:.1f} | {cells[5]:.1f} |")  # fmt: skip
    return "\n".join(lines)


def read_table(folder: Path) -> pd.DataFrame:
    """A sweep folder's ``table.csv``, or a one-line error naming what is missing."""
    path = Path(folder) / "table.csv"
    if not path.is_file():
        raise SystemExit(
            f"main_tables: {path} does not exist; pass the --out folder of a finished "
            "'aippms bench' run (the table is written when the sweep ends)."
        )
    return pd.read_csv(path)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("folder")
    ap.add_argument("--previous", help="table.csv of an earlier sweep of the same worlds")
    ap.add_argument("--slack", help="sweep folder of gp-pto with drill_payment=slack")
    args = ap.parse_args()
    folder = Path(args.folder)
    runs = read_table(folder)
    runs = runs[runs.status != "error"]
    methods = [m for m in METHODS if m in set(runs.method)]
    print("### Variance reduction (%)\n")
    print(cell_table(runs, methods, "variance_reduction", 100.0, 1, "max"))
    print("\n### Final RMSE\n")
    print(cell_table(runs, methods, "final_rmse", 1.0, 3, "min"))
    for a in ("gp-pto", "gp-pto-joint"):
        if a in methods and "mcts-dpw" in methods:
            print(f"\n### {a} against mcts-dpw\n")
            print(versus(runs, a, "mcts-dpw"))
    print("\n### Planning time per call (median / 90th percentile)\n")
    print(plan_times(folder, methods))
    print("\n### Wall time by method\n")
    print(wall_times(runs, methods))
    if args.slack:
        print("\n### GP-PTO with drill_payment=slack, same seeds\n")
        print(slack_table(runs, read_table(Path(args.slack))))
    if args.previous:
        print("\n### The faithful methods against the earlier sweep\n")
        if not Path(args.previous).is_file():
            raise SystemExit(f"main_tables: --previous {args.previous} is not a table.csv file.")
        print(against_previous(runs, pd.read_csv(args.previous)))


if __name__ == "__main__":
    main()
