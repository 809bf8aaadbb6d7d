"""Tables of REPRODUCTION.md "Multimodal sensing, optimised" from the sensing sweep's records.

Reads every ``records/<method>/<case>/seed<i>.json`` under the given sweep folders, pairs runs by
(case, seed) and prints Markdown: variance reduction, integrated-variance reduction, final RMSE,
drills per run and plan time per step (mean +- std over seeds), the paired Wilcoxon signed-rank
tests (two-sided, scipy) of a method against the others, drills per run by sigma_s, and the plan
time ratio to gp-pto.

Run: ``.venv/bin/python reproduction/sensing_tables.py runs/sweep runs/sensing-selection`` (the
main sweep holds gp-pto, gp-pto-joint and mcts-dpw; ``--common-seeds`` for the seeds every listed
method has).
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path

import numpy as np
from scipy.stats import wilcoxon

CASES = [(b, s) for b in (30, 60, 100) for s in (0.1, 0.5, 1.0)]


def case_label(b: int, s: float) -> str:
    return f"b = {b}, sigma_s = {s:g}"


def load(folders: list[str]) -> dict[str, dict[tuple[int, float], dict[int, dict]]]:
    runs: dict = defaultdict(lambda: defaultdict(dict))
    for folder in folders:
        for path in Path(folder, "records").glob("*/*/seed*.json"):
            rec = json.loads(path.read_text())
            if rec.get("status") == "error" or not rec.get("metrics"):
                continue
            m = rec["metrics"]
            case = (int(rec["case"]["budget"]), float(rec["case"]["sigma_s"]))
            seed = int(rec["case"]["seed"])
            runs[rec["method"]][case][seed] = {
                "vr": 100 * m["variance_reduction"],
                "ivr": 100 * m["integrated_variance_reduction"],
                "rmse": m["final_rmse"],
                "drills": m["n_drills"],
                "plan": 1000 * m["plan_time_mean"],
                "goal": bool(m["goal_reached"]),
                "spent": m["budget_spent"],
            }
    return runs


def paired(runs, a: str, b: str, case, key: str = "vr"):
    seeds = sorted(set(runs[a][case]) & set(runs[b][case]))
    x = np.array([runs[a][case][s][key] for s in seeds])
    y = np.array([runs[b][case][s][key] for s in seeds])
    if len(seeds) < 2 or np.allclose(x, y):
        return len(seeds), float(np.mean(x - y)) if seeds else float("nan"), 1.0
    return len(seeds), float(np.mean(x - y)), float(wilcoxon(x, y).pvalue)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("folders", nargs="+")
    parser.add_argument(
        "--methods", default="gp-pto,gp-pto-joint,gp-pto-relaxed,gp-pto-exact,mcts-dpw"
    )
    parser.add_argument("--n", type=int, default=50, help="seeds per case (other counts are shown)")
    parser.add_argument(
        "--common-seeds",
        action="store_true",
        help="keep, per case, only the seeds every listed method has (a partial sweep)",
    )
    args = parser.parse_args()
    runs = load(args.folders)
    methods = [m for m in args.methods.split(",") if m in runs]
    if args.common_seeds:
        for case in CASES:
            common = set.intersection(*(set(runs[m][case]) for m in methods))
            for m in methods:
                runs[m][case] = {k: v for k, v in runs[m][case].items() if k in common}
    for key, title, fmt in [
        ("vr", "Variance reduction (%), 101 x 101 grid", "{:.1f} ± {:.1f}"),
        ("ivr", "Integrated-variance reduction (%), closed form", "{:.1f} ± {:.1f}"),
        ("rmse", "Final RMSE", "{:.3f} ± {:.3f}"),
        ("drills", "Drills per run", "{:.2f} ± {:.2f}"),
        ("plan", "Plan time per step (ms, mean over the run's calls)", "{:.0f} ± {:.0f}"),
    ]:
        print(f"\n### {title}\n")
        print("| case | " + " | ".join(methods) + " |")
        print("| --- |" + " --- |" * len(methods))
        for case in CASES:
            cells = []
            for m in methods:
                vals = [r[key] for r in runs[m][case].values()]
                cell = fmt.format(np.mean(vals), np.std(vals)) if vals else "-"
                cells.append(f"{cell} (n={len(vals)})" if vals and len(vals) != args.n else cell)
            print(f"| {case_label(*case)} | " + " | ".join(cells) + " |")
    print("\n### Paired Wilcoxon tests of the variance reduction (two-sided)\n")
    pairs = [(a, b) for a, b in [("gp-pto-joint", "mcts-dpw"), ("gp-pto-joint", "gp-pto")]]
    pairs += [(m, "gp-pto-joint") for m in ("gp-pto-relaxed", "gp-pto-exact") if m in runs]
    print("| case | " + " | ".join(f"{a} - {b}" for a, b in pairs) + " |")
    print("| --- |" + " --- |" * len(pairs))
    wins = 0
    for case in CASES:
        cells = []
        for i, (a, b) in enumerate(pairs):
            if a not in runs or b not in runs:
                cells.append("-")
                continue
            n, d, p = paired(runs, a, b, case)
            mark = "**" if p < 0.05 and d > 0 else ""
            cells.append(f"{mark}{d:+.2f} (p = {p:.2g}, n = {n}){mark}")
            if i == 0 and p < 0.05 and d > 0:
                wins += 1
        print(f"| {case_label(*case)} | " + " | ".join(cells) + " |")
    print(f"\ngp-pto-joint ahead of mcts-dpw at 5 %: {wins} of 9 cases")
    print("\n### Paired Wilcoxon tests of the final RMSE (two-sided; bold: lower at 5 %)\n")
    print("| case | " + " | ".join(f"{a} - {b}" for a, b in pairs) + " |")
    print("| --- |" + " --- |" * len(pairs))
    for case in CASES:
        cells = []
        for a, b in pairs:
            if a not in runs or b not in runs:
                cells.append("-")
                continue
            n, d, p = paired(runs, a, b, case, "rmse")
            mark = "**" if p < 0.05 and d < 0 else ""
            cells.append(f"{mark}{d:+.3f} (p = {p:.2g}){mark}")
        print(f"| {case_label(*case)} | " + " | ".join(cells) + " |")
    print("\n### Drills per run by sigma_s (all budgets)\n")
    print("| method | " + " | ".join(f"sigma_s = {s:g}" for s in (0.1, 0.5, 1.0)) + " |")
    print("| --- | --- | --- | --- |")
    for m in methods:
        row = []
        for s in (0.1, 0.5, 1.0):
            vals = [r["drills"] for (b, ss), d in runs[m].items() if ss == s for r in d.values()]
            row.append(f"{np.mean(vals):.2f}" if vals else "-")
        print(f"| {m} | " + " | ".join(row) + " |")
    print("\n### Plan time per step relative to gp-pto (ratio of the case means)\n")
    print("| case | " + " | ".join(m for m in methods if m != "gp-pto") + " |")
    print("| --- |" + " --- |" * (len(methods) - 1))
    for case in CASES:
        base = [r["plan"] for r in runs["gp-pto"][case].values()]
        cells = []
        for m in methods:
            if m == "gp-pto":
                continue
            vals = [r["plan"] for r in runs[m][case].values()]
            cells.append(f"{np.mean(vals) / np.mean(base):.2f}" if vals and base else "-")
        print(f"| {case_label(*case)} | " + " | ".join(cells) + " |")
    if "gp-pto" not in runs:
        return
    base_all = [r["plan"] for d in runs["gp-pto"].values() for r in d.values()]
    for m in methods:
        if m == "gp-pto":
            continue
        vals = [r["plan"] for d in runs[m].values() for r in d.values()]
        if vals:
            print(
                f"\nAll cases: {m} {np.mean(vals):.0f} ms per step against gp-pto "
                f"{np.mean(base_all):.0f} ms ({np.mean(vals) / np.mean(base_all):.2f}x)"
            )
    for m in methods:
        missed = sum(not r["goal"] for d in runs[m].values() for r in d.values())
        over = sum(r["spent"] > c[0] + 1e-9 for c, d in runs[m].items() for r in d.values())
        total = sum(len(d) for d in runs[m].values())
        print(f"\n{m}: {total} runs, goal missed in {missed}, budget exceeded in {over}")


if __name__ == "__main__":
    main()
