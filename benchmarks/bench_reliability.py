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
import time

import numpy as np
from machine import describe_machine

import aippms_opt.planners.gp_pto as gp_pto
from aippms_opt.problems import RoverProblem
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
    args = parser.parse_args()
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


if __name__ == "__main__":
    main()
