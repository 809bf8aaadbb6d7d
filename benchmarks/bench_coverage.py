"""GP-PTO against the tuned coverage baseline, paired over the same worlds.

Runs each method spec (``NAME`` or ``NAME:key=value,key=value``) on every case (``b x sigma_s``)
and world seed, one episode at a time in this process (single-threaded BLAS, as the sweep), and
appends one CSV row per episode to ``--csv`` (a run that stops can be resumed: episodes already
in the file are skipped). Then prints a Markdown table per comparison of ``--against`` with every
other spec: per case the mean variance reduction (VR, % of the prior's integrated variance on the
evaluation grid) and final RMSE of both, the residual variance ratio ``(100 - VR_a) / (100 -
VR_b)`` (mean, largest over the worlds, worlds where it exceeds 1.01), the paired Wilcoxon test
of ``residual_a < 0.95 residual_b`` and of the RMSE (``rmse_a > rmse_b``, one-sided: a small p
says A's RMSE is worse), the mean plan time per executed step, and the drills per run; last a
summary per spec and case (VR, RMSE, drills per run and their range, plan time, goal reached).

Run (development worlds, then the report worlds)::

    .venv/bin/python benchmarks/bench_coverage.py --seeds 1-10 --csv /tmp/dev.csv
    .venv/bin/python benchmarks/bench_coverage.py --seeds 301-320 --csv /tmp/report.csv

Options: ``--budgets 30,60,100``, ``--sigmas 0.1,0.5,1``, ``--methods lawnmower gp-pto-joint``,
``--against gp-pto-joint``, ``--out FILE`` (also write the Markdown there), ``--report-only``.
"""

from __future__ import annotations

import argparse
import csv
import statistics
import sys
import time
from pathlib import Path

import numpy as np
from machine import describe_machine
from scipy.stats import wilcoxon

from aippms_opt.problems import RoverProblem
from aippms_opt.simulate import run_episode

FIELDS = ("spec", "budget", "sigma_s", "seed", "vr", "rmse", "drills", "goal", "plan_s_per_step")


def parse_spec(spec: str) -> tuple[str, dict[str, object]]:
    """``NAME:key=value,...`` -> (NAME, settings); values as Python literals where they parse."""
    name, _, rest = spec.partition(":")
    settings: dict[str, object] = {}
    for item in filter(None, rest.split(",")):
        key, _, raw = item.partition("=")
        try:
            value: object = int(raw)
        except ValueError:
            try:
                value = float(raw)
            except ValueError:
                value = raw
        settings[key] = value
    return name, settings


def parse_range(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        out.extend(range(int(lo), int(hi or lo) + 1))
    return out


def episode(spec: str, budget: float, sigma_s: float, seed: int) -> dict[str, object]:
    name, settings = parse_spec(spec)
    rec = run_episode(
        RoverProblem(budget=budget, sigma_s=sigma_s, seed=seed), name, planner_settings=settings
    )
    m = rec.metrics
    steps = max(len(rec.observations), 1)
    return {
        "spec": spec,
        "budget": budget,
        "sigma_s": sigma_s,
        "seed": seed,
        "vr": 100 * m["variance_reduction"],
        "rmse": m["final_rmse"],
        "drills": rec.n_drills,
        "goal": int(rec.goal_reached),
        "plan_s_per_step": sum(rec.plan_times) / steps,
    }


def key(row: dict[str, object]) -> tuple[str, float, float, int]:
    return (str(row["spec"]), float(row["budget"]), float(row["sigma_s"]), int(row["seed"]))


def load(path: Path) -> dict[tuple[str, float, float, int], dict[str, object]]:
    if not path.exists():
        return {}
    with path.open(newline="") as f:
        return {key(r): r for r in csv.DictReader(f)}


def run(args: argparse.Namespace, path: Path) -> None:
    done = load(path)
    new = not path.exists()
    with path.open("a", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=FIELDS)
        if new:
            writer.writeheader()
        for b in args.budgets:
            for s in args.sigmas:
                for seed in args.seeds:
                    # the specs of one world one after the other: a slow spell of the machine
                    # then hits every method of that world alike
                    for spec in args.methods:
                        if (spec, b, s, seed) in done:
                            continue
                        t0 = time.perf_counter()
                        row = episode(spec, b, s, seed)
                        writer.writerow(row)
                        f.flush()
                        print(
                            f"  {spec} b={b:g} s={s:g} seed={seed}: VR {row['vr']:.2f} "
                            f"({time.perf_counter() - t0:.1f} s)",
                            file=sys.stderr,
                        )


def _p(x: np.ndarray, y: np.ndarray, alternative: str) -> float:
    d = x - y
    if np.all(d == 0):
        return 1.0
    return float(wilcoxon(x, y, alternative=alternative).pvalue)


def table(rows: dict, a: str, b: str, budgets, sigmas, seeds) -> str:
    head = (
        "case", "worlds", "VR A", "VR B", "residual A / B: mean", "max", "worlds > 1.01",
        "p (A < 0.95 B)", "RMSE A", "RMSE B", "p (RMSE A > B)", "s/step A", "s/step B",
        "drills A", "drills B",
    )  # fmt: skip
    out = [
        f"A = `{a}`, B = `{b}`.",
        "",
        "| " + " | ".join(head) + " |",
        "|" + " --- |" * len(head),
    ]
    for bb in budgets:
        for s in sigmas:
            pairs = [
                (rows[(a, bb, s, k)], rows[(b, bb, s, k)])
                for k in seeds
                if (a, bb, s, k) in rows and (b, bb, s, k) in rows
            ]
            if not pairs:
                continue

            def col(i: int, field: str, pairs=pairs) -> np.ndarray:
                return np.array([float(p[i][field]) for p in pairs])

            ra, rb = 100 - col(0, "vr"), 100 - col(1, "vr")
            ratio = ra / rb
            out.append(
                f"| b = {bb:g}, sigma_s = {s:g} | {len(pairs)} | {col(0, 'vr').mean():.2f} | "
                f"{col(1, 'vr').mean():.2f} | {ratio.mean():.3f} | {ratio.max():.3f} | "
                f"{int((ratio > 1.01).sum())} | {_p(ra, 0.95 * rb, 'less'):.3g} | "
                f"{col(0, 'rmse').mean():.3f} | {col(1, 'rmse').mean():.3f} | "
                f"{_p(col(0, 'rmse'), col(1, 'rmse'), 'greater'):.3g} | "
                f"{statistics.fmean(col(0, 'plan_s_per_step')):.4f} | "
                f"{statistics.fmean(col(1, 'plan_s_per_step')):.4f} | "
                f"{col(0, 'drills').mean():.2f} | {col(1, 'drills').mean():.2f} |"
            )
    return "\n".join(out)


def summary(rows: dict, specs, budgets, sigmas, seeds) -> str:
    """Per spec and case: worlds, mean VR, RMSE, drills per run (mean, range), s/step, goal."""
    head = ("spec", "case", "worlds", "VR", "RMSE", "drills per run", "range", "s/step", "goal")
    out = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for spec in specs:
        for bb in budgets:
            for s in sigmas:
                got = [rows[(spec, bb, s, k)] for k in seeds if (spec, bb, s, k) in rows]
                if not got:
                    continue

                def col(field: str, got=got) -> np.ndarray:
                    return np.array([float(r[field]) for r in got])

                d = col("drills")
                out.append(
                    f"| `{spec}` | b = {bb:g}, sigma_s = {s:g} | {len(got)} | "
                    f"{col('vr').mean():.2f} | {col('rmse').mean():.3f} | {d.mean():.2f} | "
                    f"{d.min():g}-{d.max():g} | {col('plan_s_per_step').mean():.4f} | "
                    f"{int(col('goal').sum())}/{len(got)} |"
                )
    return "\n".join(out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--budgets", default="30,60,100")
    parser.add_argument("--sigmas", default="0.1,0.5,1")
    parser.add_argument("--seeds", default="1-10")
    parser.add_argument("--methods", nargs="+", default=["lawnmower", "gp-pto-joint"])
    parser.add_argument("--against", default=None, help="spec compared with every other one")
    parser.add_argument("--csv", required=True, help="episode rows (appended, resumable)")
    parser.add_argument("--out", default=None, help="also write the Markdown to this file")
    parser.add_argument("--report-only", action="store_true")
    args = parser.parse_args()
    args.budgets = [float(x) for x in args.budgets.split(",")]
    args.sigmas = [float(x) for x in args.sigmas.split(",")]
    args.seeds = parse_range(args.seeds)
    path = Path(args.csv)
    if not args.report_only:
        run(args, path)
    rows = load(path)
    against = args.against or args.methods[-1]
    parts = [
        table(rows, against, other, args.budgets, args.sigmas, args.seeds)
        for other in args.methods
        if other != against
    ]
    parts.append(summary(rows, args.methods, args.budgets, args.sigmas, args.seeds))
    command = " ".join([".venv/bin/python", *sys.argv])
    text = f"Command: `{command}`\n\n{describe_machine()}\n\n" + "\n\n".join(parts) + "\n"
    print(text)
    if args.out:
        Path(args.out).write_text(text)


if __name__ == "__main__":
    main()
