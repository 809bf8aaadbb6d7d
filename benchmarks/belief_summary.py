"""Tables of benchmarks/results/belief.md from the runs of ``belief_runs.py``.

Usage::

    python benchmarks/belief_summary.py OUT      # reads OUT/paper.jsonl, unknown.jsonl, units.jsonl

Only worlds every compared run finished count (paired); a line that does not parse, repeats a run
or lacks a metric is reported by name and left out. Paired tests are two-sided Wilcoxon
signed-rank tests (scipy); with fewer than 6 worlds no difference can reach the 5 % level, and the
tables say so.
"""

from __future__ import annotations

import argparse
import json
import math
from collections import defaultdict
from pathlib import Path

import numpy as np
from scipy.stats import wilcoxon

KEY = ("method", "case", "seed", "belief")
METRICS = ("final_rmse", "variance_reduction", "belief_variance_reduction")
TRUE_LENGTH_SCALE = {"ls0.05": 0.05, "ls0.1": 0.1, "ls0.2": 0.2, "mean5": 0.1, "var25": 0.1}


def read_runs(path: Path) -> list[dict]:
    """The rows of one ``.jsonl``; bad, repeated or incomplete lines reported and left out."""
    if not path.exists():
        return []
    rows, seen = [], set()
    for i, line in enumerate(path.read_text().splitlines(), 1):
        try:
            row = json.loads(line)
            key = tuple(row[k] for k in KEY)
            if not all(isinstance(row.get(m), (int, float)) for m in METRICS[:2]):
                raise ValueError("a metric is missing")
        except (ValueError, KeyError, TypeError) as exc:
            print(f"{path.name}:{i}: left out ({exc})")
            continue
        if key in seen:
            print(f"{path.name}:{i}: left out (run {key} repeated)")
            continue
        seen.add(key)
        rows.append(row)
    return rows


def _paired(rows: list[dict], runs: list[tuple[str, str]], case: str) -> dict[tuple, dict]:
    """``{(method, belief): {seed: row}}`` on the seeds where every run of ``runs`` finished."""
    by = defaultdict(dict)
    for r in rows:
        if r["case"] == case and (r["method"], r["belief"]) in runs:
            by[(r["method"], r["belief"])][r["seed"]] = r
    if len(by) < len(runs):
        return {}
    seeds = set.intersection(*(set(v) for v in by.values()))
    return {k: {s: v[s] for s in sorted(seeds)} for k, v in by.items()}


def _p(a: list[float], b: list[float]) -> float:
    d = np.asarray(a) - np.asarray(b)
    if len(d) < 2 or np.all(d == 0):
        return 1.0
    return float(wilcoxon(a, b).pvalue)


def learned_rmse(row: dict) -> float | None:
    """Final RMSE under the constant-mean GP learned from all the run's readings (the same
    evaluator for every run; for a run that planned with that belief, its own model's)."""
    if isinstance(row.get("learned_final_rmse"), (int, float)):
        return row["learned_final_rmse"]
    return row.get("belief_final_rmse") if row["belief"] == "learn" else None


def learned_vr(row: dict) -> float | None:
    if isinstance(row.get("learned_variance_reduction"), (int, float)):
        return row["learned_variance_reduction"]
    return row.get("belief_variance_reduction") if row["belief"] == "learn" else None


def fixed_rmse(row: dict) -> float:
    """Final RMSE under the paper's evaluation GP (docs/method.md §2), whatever the belief."""
    return row["final_rmse"]


RMSE = {
    "learned": (learned_rmse, "under the constant-mean GP learned from each run's readings"),
    "fixed": (
        fixed_rmse,
        "under the paper's evaluation GP (zero mean, length scale 0.1, variance 1)",
    ),
}


def _fmt(x: float | None, digits: int = 3) -> str:
    return "-" if x is None or not math.isfinite(x) else f"{x:.{digits}f}"


def paper_tables(rows: list[dict]) -> list[str]:
    return [line for kind in RMSE for line in paper_table(rows, kind)]


def paper_table(rows: list[dict], kind: str) -> list[str]:
    metric, what = RMSE[kind]
    rows = [r for r in rows if metric(r) is not None]
    methods = sorted({r["method"] for r in rows})
    cases = list(dict.fromkeys(r["case"] for r in rows))
    runs = [(m, "learn") for m in methods]
    out = [
        f"### Paper's cases, every method with the learned constant-mean belief: final RMSE {what}",
        "",
        "Final RMSE (mean over the worlds), the lowest in bold; `joint/best`: gp-pto-joint's "
        "mean over the lowest mean; VR: variance reduction (%) under the model learned from the "
        "run's readings (`belief_variance_reduction`), gp-pto-joint's and the highest.",
        "",
        "| case | worlds | " + " | ".join(methods) + " | joint/best | p (joint vs best) | "
        "VR joint | VR highest |",
        "| --- | --- | " + " | ".join("---" for _ in methods) + " | --- | --- | --- | --- |",
    ]
    met, vr_top, counted = 0, 0, 0
    for case in cases:
        paired = _paired(rows, runs, case)
        if not paired:
            continue
        seeds = list(next(iter(paired.values())))
        rmse = {m: [metric(paired[(m, "learn")][s]) for s in seeds] for m in methods}
        vr = {m: [learned_vr(paired[(m, "learn")][s]) or math.nan for s in seeds] for m in methods}
        mean = {m: float(np.mean(v)) for m, v in rmse.items()}
        best = min(mean, key=mean.get)
        ratio = mean["gp-pto-joint"] / mean[best]
        p = 1.0 if best == "gp-pto-joint" else _p(rmse["gp-pto-joint"], rmse[best])
        vr_mean = {m: 100 * float(np.nanmean(v)) for m, v in vr.items()}
        top = max(vr_mean, key=vr_mean.get)
        counted += 1
        met += ratio <= 1.05
        vr_top += top == "gp-pto-joint"
        cells = [f"**{_fmt(mean[m])}**" if m == best else _fmt(mean[m]) for m in methods]
        out.append(
            f"| {case} | {len(seeds)} | " + " | ".join(cells) + f" | {ratio:.3f} | {p:.2f} | "
            f"{vr_mean['gp-pto-joint']:.1f} | {vr_mean[top]:.1f} ({top}) |"
        )
    out += [
        "",
        f"gp-pto-joint's mean final RMSE is the lowest or within 5 % of the lowest in {met} of "
        f"{counted} cases; its variance reduction under the learned model is the highest in "
        f"{vr_top} of {counted}.",
        "",
    ]
    return out


def unknown_tables(rows: list[dict]) -> list[str]:
    out = [line for kind in RMSE for line in unknown_table(rows, kind)]
    return out + [*length_scale_table(rows), ""]


def unknown_table(rows: list[dict], kind: str) -> list[str]:
    metric, what = RMSE[kind]
    rows = [r for r in rows if metric(r) is not None]
    compare = [
        ("gp-pto-joint", "learn"),
        ("gp-pto-joint", "fixed"),
        ("gp-pto-joint-offline", "learn"),
        ("lawnmower", "fixed"),
        ("lawnmower", "oracle"),
    ]
    cases = list(dict.fromkeys(r["case"] for r in rows))
    head = [f"{m} ({b})" for m, b in compare]
    out = [
        f"### Worlds the prior does not know: final RMSE {what}",
        "",
        "Final RMSE (mean over the worlds every run finished). `lawnmower (fixed)` is tuned to the "
        "prior's length scale 0.1, `lawnmower (oracle)` to the true one; the ratios are "
        "gp-pto-joint (learn) over each, the p-values paired two-sided Wilcoxon tests.",
        "",
        "| case | worlds | " + " | ".join(head) + " | vs lawnmower 0.1 | vs oracle | "
        "online/offline (p) |",
        "| --- | --- | " + " | ".join("---" for _ in head) + " | --- | --- | --- |",
    ]
    for case in cases:
        have = {(r["method"], r["belief"]) for r in rows if r["case"] == case}
        runs = [c for c in compare if c in have]
        paired = _paired(rows, runs, case)
        if ("gp-pto-joint", "learn") not in paired:
            continue
        seeds = list(next(iter(paired.values())))
        val = {c: [metric(paired[c][s]) for s in seeds] for c in runs}
        mean = {c: float(np.mean(v)) for c, v in val.items()}
        j = ("gp-pto-joint", "learn")

        def ratio(c, j=j, mean=mean, val=val):
            if c not in mean:
                return "-"
            return f"{mean[j] / mean[c]:.3f} (p {_p(val[j], val[c]):.2f})"

        cells = [_fmt(mean.get(c)) for c in compare]
        out.append(
            f"| {case} | {len(seeds)} | "
            + " | ".join(cells)
            + f" | {ratio(('lawnmower', 'fixed'))}"
            f" | {ratio(('lawnmower', 'oracle'))} | {ratio(('gp-pto-joint-offline', 'learn'))} |"
        )
    out.append("")
    return out


def length_scale_table(rows: list[dict]) -> list[str]:
    out = [
        "Learned length scale after half the budget against the true one (learned runs on the GP "
        "worlds): median of learned/true and the share of worlds within 25 %.",
        "",
        "| method | case | worlds | median learned/true | within 25 % |",
        "| --- | --- | --- | --- | --- |",
    ]
    ratios_all = []
    groups = defaultdict(list)
    for r in rows:
        truth = TRUE_LENGTH_SCALE.get(r["case"])
        ls = r.get("half_budget_length_scale")
        if r["belief"] == "learn" and truth and isinstance(ls, (int, float)):
            groups[(r["method"], r["case"])].append(ls / truth)
    for (m, case), v in sorted(groups.items()):
        v = np.asarray(v)
        ratios_all.extend(v.tolist())
        out.append(
            f"| {m} | {case} | {len(v)} | {np.median(v):.2f} | "
            f"{int(np.sum(np.abs(v - 1) <= 0.25))}/{len(v)} |"
        )
    if ratios_all:
        v = np.asarray(ratios_all)
        out.append(
            f"| all | all | {len(v)} | {np.median(v):.2f} | "
            f"{int(np.sum(np.abs(v - 1) <= 0.25))}/{len(v)} |"
        )
    return out


def units_tables(rows: list[dict]) -> list[str]:
    methods = list(dict.fromkeys(r["method"] for r in rows))
    out = [
        "### The Jacksboro terrain in metres against the same map rescaled to [0, 1]",
        "",
        "Variance reduction (%) under the model learned from the run's readings "
        "(`belief_variance_reduction`) and under the fixed evaluation GP (`variance_reduction`), "
        "mean over the worlds; the largest difference between the two maps over the worlds; the "
        "largest distance between the two runs' reading places, relative to the domain's side.",
        "",
        "| method | worlds | VR learned, m | VR learned, [0, 1] | max diff (points) | "
        "VR fixed, m | VR fixed, [0, 1] | max place difference |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    side = 403 * 90.0
    for m in methods:
        by = defaultdict(dict)
        for r in rows:
            if r["method"] == m:
                by[r["seed"]][r["case"]] = r
        pairs = [(v["metres"], v["unit"]) for v in by.values() if {"metres", "unit"} <= set(v)]
        if not pairs:
            continue
        bm = [100 * (a.get("belief_variance_reduction") or math.nan) for a, _ in pairs]
        bu = [100 * (b.get("belief_variance_reduction") or math.nan) for _, b in pairs]
        fm = [100 * a["variance_reduction"] for a, _ in pairs]
        fu = [100 * b["variance_reduction"] for _, b in pairs]
        place = 0.0
        for a, b in pairs:
            ta, tb = np.asarray(a["trajectory"]), np.asarray(b["trajectory"])
            if ta.shape != tb.shape:
                place = math.inf
                break
            place = max(place, float(np.max(np.linalg.norm(ta - tb, axis=1))) / side)
        diff = float(np.nanmax(np.abs(np.asarray(bm) - np.asarray(bu))))
        out.append(
            f"| {m} | {len(pairs)} | {np.nanmean(bm):.1f} | {np.nanmean(bu):.1f} | {diff:.2f} | "
            f"{np.mean(fm):.1f} | {np.mean(fu):.1f} | "
            + ("different length" if math.isinf(place) else f"{place:.1e}")
            + " |"
        )
    out.append("")
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out")
    args = p.parse_args(argv)
    out = Path(args.out)
    lines: list[str] = []
    for part, table in (
        ("paper", paper_tables),
        ("unknown", unknown_tables),
        ("units", units_tables),
    ):
        rows = read_runs(out / f"{part}.jsonl")
        if rows:
            lines += table(rows)
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
