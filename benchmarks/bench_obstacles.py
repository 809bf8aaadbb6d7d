"""Obstacles that scale: building a world with many discs, and one GP-PTO plan round 10 discs
against the same plan without them.

1. World building (``RoverProblem(...)``, which checks the start and goal and finds the shortest
   path round the obstacles) with 10, 100 and 1000 random discs of radius 0.008-0.02 in the unit
   square, none within 0.06 of the start or the goal; median of ``--repeats`` builds, each on a
   fresh copy of the discs (nothing cached between builds).
2. One GP-PTO plan (the first plan of an episode, default settings, b = 30, sigma_s = 0.5) on a
   world with 10 discs of radius 0.04 and on the same world without them, timed interleaved,
   ``--repeats`` times; the median ratio.

Times are the process's CPU time (``time.process_time``), which a shared, loaded machine
inflates far less than wall time; run with ``OPENBLAS_NUM_THREADS=1`` so that it is one thread.

Run::

    .venv/bin/python benchmarks/bench_obstacles.py
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from machine import describe_machine

from aippms_opt.gp import GPBelief
from aippms_opt.planners import make_planner
from aippms_opt.planners.base import RoverState
from aippms_opt.problems import Disc, RoverProblem


def random_discs(n: int, seed: int, rmin: float, rmax: float, start, goal) -> list[tuple]:
    rng = np.random.default_rng(seed)
    discs: list[tuple] = []
    while len(discs) < n:
        c, r = rng.uniform(0.0, 1.0, 2), float(rng.uniform(rmin, rmax))
        if min(np.linalg.norm(c - start), np.linalg.norm(c - goal)) > r + 0.06:
            discs.append((tuple(c), r))
    return discs


def build(n: int, seed: int) -> tuple[float, float]:
    start, goal = np.array([0.05, 0.05]), np.array([1.0, 1.0])
    spec = random_discs(n, seed, 0.008, 0.02, start, goal)
    obstacles = [Disc(c, r) for c, r in spec]
    t0 = time.process_time()
    problem = RoverProblem(budget=60, start=tuple(start), obstacles=obstacles)
    return time.process_time() - t0, problem.min_budget


def plan_time(problem: RoverProblem) -> float:
    facts = problem.make_world().facts
    planner = make_planner("gp-pto")
    planner.reset(facts, problem.planner_rng())
    pos = np.asarray(facts.start, dtype=float)
    t0 = time.process_time()
    planner.plan(RoverState(pos, 0.0, facts.budget, 0, pos[None]), GPBelief())
    return time.process_time() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--counts", default="10,100,1000")
    args = parser.parse_args()
    print(describe_machine())
    for n in (int(v) for v in args.counts.split(",")):
        times = []
        for r in range(args.repeats):
            t, min_budget = build(n, seed=r)
            times.append(t)
        print(
            f"build with {n:5d} discs: CPU median {statistics.median(times):.3f} s, "
            f"max {max(times):.3f} s over {args.repeats} worlds (last min_budget {min_budget:g})"
        )
    start, goal = np.array([0.05, 0.05]), np.array([1.0, 1.0])
    discs = [Disc(c, r) for c, r in random_discs(10, 7, 0.04, 0.04, start, goal)]
    worlds = {
        "no discs": RoverProblem(budget=30, sigma_s=0.5, seed=1, start=(0.05, 0.05)),
        "10 discs": RoverProblem(
            budget=30, sigma_s=0.5, seed=1, start=(0.05, 0.05), obstacles=discs
        ),
    }
    times: dict[str, list[float]] = {k: [] for k in worlds}
    for _ in range(args.repeats):
        for name, problem in worlds.items():
            times[name].append(plan_time(problem))
    ratios = [a / b for a, b in zip(times["10 discs"], times["no discs"], strict=True)]
    for name, ts in times.items():
        print(f"GP-PTO first plan, {name}: CPU median {statistics.median(ts):.3f} s")
    print(
        f"ratio 10 discs / none: median {statistics.median(ratios):.2f} "
        f"(min {min(ratios):.2f}, max {max(ratios):.2f}, {args.repeats} interleaved pairs)"
    )


if __name__ == "__main__":
    main()
