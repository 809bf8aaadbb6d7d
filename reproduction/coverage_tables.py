"""Tables of REPRODUCTION.md "Coverage baselines" from a sweep folder's ``table.csv``.

Prints Markdown: per case, the variance reduction and final RMSE of ``gp-pto-joint``,
``lawnmower`` and ``spiral`` (mean +- std over the seeds), then ``gp-pto-joint`` against each
coverage baseline on the same worlds (paired by seed): the residual ratio (100 - VR_joint) /
(100 - VR_baseline) (mean, largest over the worlds, worlds where it exceeds 1.01), the one-sided
paired Wilcoxon signed-rank test of ``residual_joint < 0.95 residual_baseline``, the one-sided
test of "joint's final RMSE is worse" (``rmse_joint > rmse_baseline``: a small p says it is),
and the mean plan time per executed step of both (the run's planning time summed, over its
steps; a coverage pattern plans once, an online method every step). The lines after the tables
sum the figures up over all cases.

Run: ``.venv/bin/python reproduction/coverage_tables.py runs/sweep``
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.stats import wilcoxon

METHOD = "gp-pto-joint"
BASELINES = ["lawnmower", "spiral"]
CASES = [(b, s) for b in (30.0, 60.0, 100.0) for s in (0.1, 0.5, 1.0)]


def label(b: float, s: float) -> str:
    return f"b = {b:g}, sigma_s = {s:g}"


def read_runs(folder: Path) -> pd.DataFrame:
    """The sweep's runs of gp-pto-joint and the baselines, with their plan time per step.

    The step count of a run is the number of readings its record holds (one per executed step);
    the record's path is the table's ``record`` column, relative to the sweep folder.
    """
    path = Path(folder) / "table.csv"
    if not path.is_file():
        raise SystemExit(
            f"coverage_tables: {path} does not exist; pass the --out folder of a finished "
            "'aippms bench' run (the table is written when the sweep ends)."
        )
    runs = pd.read_csv(path)
    runs = runs[(runs.status != "error") & runs.method.isin([METHOD, *BASELINES])].copy()
    missing = {METHOD, *BASELINES} - set(runs.method)
    if missing:
        raise SystemExit(
            f"coverage_tables: {path} has no runs of {', '.join(sorted(missing))}; run the sweep "
            f"with --methods {METHOD},{','.join(BASELINES)} (among others)."
        )
    steps = [len(json.loads((Path(folder) / r).read_text())["observations"]) for r in runs.record]
    runs["plan_per_step"] = runs.plan_time_mean * runs.n_plans / np.maximum(steps, 1)
    return runs


def one_sided_p(x: np.ndarray, y: np.ndarray, alternative: str) -> float:
    """Paired Wilcoxon signed-rank p of ``x < y`` ("less") or ``x > y`` ("greater")."""
    if np.all(x == y):
        return 1.0
    return float(wilcoxon(x, y, alternative=alternative).pvalue)


def paired(runs: pd.DataFrame, a: str, b: str, budget: float, sigma_s: float) -> dict[str, float]:
    """``a`` against ``b`` on the seeds both ran in one case (``{"n": 0}`` if none)."""
    sel = runs[(runs.budget == budget) & (runs.sigma_s == sigma_s)]
    x = sel[sel.method == a].set_index("seed")
    y = sel[sel.method == b].set_index("seed")
    seeds = x.index.intersection(y.index).sort_values()
    if seeds.empty:
        return {"n": 0}
    x, y = x.loc[seeds], y.loc[seeds]
    ra = 100.0 - 100.0 * x.variance_reduction.to_numpy()
    rb = 100.0 - 100.0 * y.variance_reduction.to_numpy()
    ratio = ra / rb
    return {
        "n": len(seeds),
        "ratio_mean": float(ratio.mean()),
        "ratio_max": float(ratio.max()),
        "above": int((ratio > 1.01).sum()),
        "p_residual": one_sided_p(ra, 0.95 * rb, "less"),
        "rmse_diff": float((x.final_rmse - y.final_rmse).mean()),
        "p_rmse_worse": one_sided_p(x.final_rmse.to_numpy(), y.final_rmse.to_numpy(), "greater"),
        "ms_a": 1e3 * float(x.plan_per_step.mean()),
        "ms_b": 1e3 * float(y.plan_per_step.mean()),
    }


def level_table(runs: pd.DataFrame) -> str:
    methods = [METHOD, *BASELINES]
    head = [f"VR {m}" for m in methods] + [f"RMSE {m}" for m in methods]
    lines = ["| case | " + " | ".join(head) + " |", "| --- |" + " --- |" * len(head)]
    for b, s in CASES:
        sel = runs[(runs.budget == b) & (runs.sigma_s == s)]
        if sel.empty:
            continue
        vr = [100 * sel[sel.method == m].variance_reduction for m in methods]
        rmse = [sel[sel.method == m].final_rmse for m in methods]
        cells = [f"{v.mean():.1f} ± {v.std(ddof=1):.1f}" for v in vr]
        cells += [f"{v.mean():.3f} ± {v.std(ddof=1):.3f}" for v in rmse]
        lines.append(f"| {label(b, s)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def pair_table(runs: pd.DataFrame, baseline: str) -> str:
    head = ["case", "worlds", "residual ratio: mean", "max", "worlds > 1.01",
            "p (residual < 0.95x)", "RMSE difference", "p (RMSE worse)",
            f"ms/step {METHOD}", f"ms/step {baseline}"]  # fmt: skip
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for b, s in CASES:
        r = paired(runs, METHOD, baseline, b, s)
        if not r["n"]:
            continue
        lines.append(
            f"| {label(b, s)} | {r['n']} | {r['ratio_mean']:.3f} | {r['ratio_max']:.3f} | "
            f"{r['above']} | {r['p_residual']:.2g} | {r['rmse_diff']:+.3f} | "
            f"{r['p_rmse_worse']:.2g} | {r['ms_a']:.1f} | {r['ms_b']:.1f} |"
        )
    return "\n".join(lines)


def summary(runs: pd.DataFrame, baseline: str) -> str:
    """How many cases meet each target against ``baseline``, over all cases."""
    rows = [r for b, s in CASES if (r := paired(runs, METHOD, baseline, b, s))["n"]]
    met = sum(r["p_residual"] < 0.05 for r in rows)
    worse = sum(r["p_rmse_worse"] < 0.05 for r in rows)
    return (
        f"{METHOD} against {baseline}: residual at most 0.95x at 5 % in {met} of {len(rows)} "
        f"cases; largest per-world ratio {max(r['ratio_max'] for r in rows):.3f}, "
        f"{sum(r['above'] for r in rows)} of {sum(r['n'] for r in rows)} worlds above 1.01; "
        f"final RMSE worse at 5 % in {worse} of {len(rows)} cases."
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("folder", help="sweep folder (the --out of 'aippms bench')")
    runs = read_runs(Path(ap.parse_args().folder))
    print("### Variance reduction (%) and final RMSE\n")
    print(level_table(runs))
    for baseline in BASELINES:
        print(f"\n### {METHOD} against {baseline} (paired by world)\n")
        print(pair_table(runs, baseline))
        print()
        print(summary(runs, baseline))
    joint = runs[runs.method == METHOD].plan_per_step
    print(
        f"\n{METHOD}: mean plan time per step {1e3 * joint.mean():.1f} ms over {len(joint)} runs."
    )


if __name__ == "__main__":
    main()
