"""Cost of the world layer: drawing worlds, true-map lookups, readings and grid feasibility.

Prints a Markdown table. Usage::

    .venv/bin/python benchmarks/bench_problems.py
"""

from __future__ import annotations

import time

import numpy as np
from machine import describe_machine
from threadpoolctl import threadpool_limits

from aippms_opt.problems import BENCHMARK_CASES, GridModel, RoverProblem, generate_gp_map


def per_call(fn, repeats: int) -> float:
    """Best of 3 mean seconds per call over ``repeats`` calls."""
    best = float("inf")
    for _ in range(3):
        t0 = time.perf_counter()
        for _ in range(repeats):
            fn()
        best = min(best, (time.perf_counter() - t0) / repeats)
    return best


def main() -> None:
    world = RoverProblem().make_world()
    rng = world.noise_rng()
    grid = GridModel.from_facts(world.facts)
    eval_pts = np.stack(np.meshgrid(np.linspace(0, 1, 101), np.linspace(0, 1, 101)), -1).reshape(
        -1, 2
    )
    rows = [
        ("RoverProblem(seed) (validation + start jitter)", lambda: RoverProblem(seed=3), 2000),
        ("make_world, paper map, n = 11", lambda: RoverProblem(seed=3).make_world(), 1000),
        (
            "make_world, gp map, n = 11",
            lambda: RoverProblem(seed=3, map_family="gp").make_world(),
            500,
        ),
        ("generate_gp_map, n = 101", lambda: generate_gp_map(101, 3), 20),
        (
            "all 450 benchmark worlds (9 cases x 50)",
            lambda: [q.make_world() for c in BENCHMARK_CASES for q in c.problems()],
            2,
        ),
        ("true_value at 101 x 101 evaluation points", lambda: world.true_value(eval_pts), 200),
        (
            "read, spectrometer (one point)",
            lambda: world.read((0.3, 0.4), "spectrometer", rng),
            5000,
        ),
        (
            "GridModel.feasible_actions (one cell)",
            lambda: grid.feasible_actions((4, 5), 20.0),
            5000,
        ),
    ]
    print(describe_machine() + "\n")
    print("| operation | time per call |")
    print("| --- | --- |")
    with threadpool_limits(1):
        for label, fn, repeats in rows:
            sec = per_call(fn, repeats)
            shown = f"{sec * 1e3:.3f} ms" if sec >= 1e-3 else f"{sec * 1e6:.1f} us"
            print(f"| {label} | {shown} |")


if __name__ == "__main__":
    main()
