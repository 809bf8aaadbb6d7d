"""GP-PTO at lattice sizes beyond the paper's 11 x 11: goal reached with and without the variance
weight per 121 lattice points (``aippms_opt.planners.gp_pto.variance_weight``).

"unscaled" runs the same episodes with the weight forced back to ``q`` (no per-point scaling),
interleaved with the scaled ones, so both columns come from one run on the same machine state.

Run::

    .venv/bin/python benchmarks/bench_reliability.py            # n = 21, 31, 51; b = 30, 60
    .venv/bin/python benchmarks/bench_reliability.py --quick    # n = 21 only, b = 30
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from machine import describe_machine

import aippms_opt.planners.gp_pto as gp_pto
from aippms_opt.planners import BUILTIN_PLANNERS
from aippms_opt.problems import Disc, RoverProblem
from aippms_opt.simulate import run_episode


def episode(n: int, budget: float, seed: int, scaled: bool) -> tuple[float, str, float]:
    original = gp_pto.variance_weight
    if not scaled:
        gp_pto.variance_weight = lambda q, n_points: q  # the unscaled weight
    try:
        t0 = time.perf_counter()
        rec = run_episode(
            RoverProblem(budget=budget, sigma_s=0.5, seed=seed, n=n), "gp-pto", evaluate=False
        )
        seconds = time.perf_counter() - t0
    finally:
        gp_pto.variance_weight = original
    return (
        float(np.linalg.norm(rec.trajectory[-1] - np.asarray(rec.case["goal"]))),
        rec.status,
        seconds,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--goal", action="store_true", help="goal misses of every method")
    parser.add_argument("--seeds", default="101-150")
    parser.add_argument("--methods", default="all")
    parser.add_argument("--worlds", default="all", help=f"of {', '.join(WORLDS)}")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--save", default="goal_runs.jsonl", help="episodes (JSON lines)")
    args = parser.parse_args()
    if args.goal:
        goal_sweep(args)
        return
    sizes, budgets = ((21,), (30,)) if args.quick else ((21, 31, 51), (30, 60))
    print(describe_machine() + "\n")
    print(
        "| n | b | seeds at the goal (unscaled) | distance (unscaled) | seeds at the goal "
        "(q 121/N) | distance (q 121/N) | s per episode (q 121/N) |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for n in sizes:
        for b in budgets:
            rows = {True: [], False: []}
            for seed in (0, 1, 2):
                for scaled in (False, True):
                    rows[scaled].append(episode(n, b, seed, scaled))
            cells = []
            for scaled in (False, True):
                dist = [d for d, _, _ in rows[scaled]]
                hit = sum(d <= 0.05 for d in dist)
                cells += [f"{hit}/3", f"{min(dist):.3f}-{max(dist):.3f}"]
            secs = np.mean([s for _, _, s in rows[True]])
            print(f"| {n} | {b} | {' | '.join(cells)} | {secs:.1f} |", flush=True)


# ---------------------------------------------------------------------------------- the goal
METHODS = BUILTIN_PLANNERS
WORLDS = {
    "unit square": {},
    "one disc": {"obstacles": [Disc((0.5, 0.5), 0.1)]},
    "5000 x 4000 m": {"bounds": ((0.0, 5000.0), (0.0, 4000.0)), "max_speed": 500.0},
}


def goal_episode(job: tuple[str, str, float, float, int]) -> dict:
    """One guarded episode; how it ended and where the goal guard stepped in."""
    method, world, budget, sigma, seed = job
    problem = RoverProblem(budget=budget, sigma_s=sigma, seed=seed, **WORLDS[world])
    t0 = time.perf_counter()
    rec = run_episode(problem, method, evaluate=False)
    scale = problem.make_facts().scale
    # where the guard stepped in, the planner by itself: elsewhere the two episodes are the same
    alone = rec
    if rec.goal_guard:
        alone = run_episode(problem, method, evaluate=False, goal_guard=False)
    return {
        "method": method,
        "world": world,
        "budget": budget,
        "sigma_s": sigma,
        "seed": seed,
        "status": rec.status,
        "goal_reached": bool(rec.goal_reached),
        "distance": float(np.linalg.norm(rec.trajectory[-1] - problem.goal)) / scale,
        "guard": [g["action"] for g in rec.goal_guard],
        "alone_reached": bool(alone.goal_reached),
        "seconds": time.perf_counter() - t0,
    }


def parse_seeds(text: str) -> list[int]:
    """``101-150`` or ``1,2,5`` (ranges inclusive)."""
    out: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        out += list(range(int(lo), int(hi or lo) + 1))
    return out


def goal_sweep(args: argparse.Namespace) -> None:
    """Every method on every world, case and seed; rows appended to ``--save`` (a JSON line each,
    so an interrupted run resumes), then the table."""
    methods = METHODS if args.methods == "all" else tuple(args.methods.split(","))
    worlds = tuple(WORLDS) if args.worlds == "all" else tuple(args.worlds.split(","))
    save = Path(args.save)
    done = [json.loads(line) for line in save.read_text().splitlines()] if save.exists() else []
    have = {(r["method"], r["world"], r["budget"], r["sigma_s"], r["seed"]) for r in done}
    jobs = [
        (m, w, b, s, seed)
        for w in worlds
        for b in (30.0, 60.0)
        for s in (0.1, 0.5)
        for seed in parse_seeds(args.seeds)
        for m in methods
        if (m, w, b, s, seed) not in have
    ]
    print(f"{len(done)} episodes saved, {len(jobs)} to run", file=sys.stderr, flush=True)
    with ProcessPoolExecutor(args.workers) as pool, save.open("a") as fh:
        for row in pool.map(goal_episode, jobs, chunksize=1):
            fh.write(json.dumps(row) + "\n")
            fh.flush()
            done.append(row)
    print(describe_machine() + "\n")
    print(
        "| world | method | episodes | goal misses | guard stepped in | misses without the guard "
        "| largest distance |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for w in worlds:
        for m in methods:
            rows = [r for r in done if r["world"] == w and r["method"] == m]
            if not rows:
                continue
            misses = sum(not r["goal_reached"] for r in rows)
            acted = sum(bool(r["guard"]) for r in rows)
            # rows saved before the column: without obstacles the guard steps in only where the
            # planner by itself misses
            alone = sum(bool(r["guard"]) and not r.get("alone_reached", False) for r in rows)
            far = max(r["distance"] for r in rows)
            print(f"| {w} | {m} | {len(rows)} | {misses} | {acted} | {alone} | {far:.3f} |")


if __name__ == "__main__":
    main()
