"""Planning time of GP-PTO (online and offline) on the rover benchmark; prints a Markdown table.

Online: full episodes for b in {30, 60, 100}; every replanning call is timed (``record.plan_times``)
and the median / 90th percentile / max over all calls of all seeds are reported, for the paper's
line search ("halving": every search starts at step 100) and for "expand" (starts at twice the
last accepted step). Offline: one 5000-iteration optimisation from the start (the stop rules of
docs/method.md §3 may end it earlier; the iterations actually run are reported).

The paper's implementation: ~10 s per online call, ~30 s offline (docs/method.md §5). Aim: < 0.1 s
per online call at b = 100 on the machine the script prints (on a machine shared with other jobs,
compare the rows of one run).

Usage::

    .venv/bin/python benchmarks/bench_gp_pto.py [--seeds 3] [--sigma 0.5] [--quick]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from machine import describe_machine
from threadpoolctl import threadpool_limits

from aippms_opt.gp import GPBelief
from aippms_opt.planners.base import RoverState
from aippms_opt.planners.gp_pto import GPPTOOfflinePlanner, GPPTOPlanner
from aippms_opt.problems import RoverProblem
from aippms_opt.simulate import run_episode


def online_rows(budgets, seeds, sigma, line_searches):
    rows = []
    for b in budgets:
        for ls in line_searches:
            times, first, vr, goal, drills, calls_50 = [], [], [], [], [], 0
            for seed in range(seeds):
                problem = RoverProblem(budget=b, sigma_s=sigma, seed=seed)
                planner = GPPTOPlanner(line_search=ls)
                calls = []  # (seconds, iterations) of every call that returned steps
                orig = planner.plan

                def spy(state, belief, _orig=orig, _calls=calls):
                    plan = _orig(state, belief)
                    if len(plan):
                        _calls.append((plan.info["plan_time"], plan.info["iterations"]))
                    return plan

                planner.plan = spy
                rec = run_episode(problem, planner, evaluate=True)
                times += [c[0] for c in calls]
                calls_50 += sum(c[1] >= 50 for c in calls)
                first.append(calls[0][0])
                vr.append(rec.metrics["variance_reduction"])
                goal.append(rec.goal_reached)
                drills.append(len(rec.drills))
            t = np.array(times)
            rows.append(
                (
                    b,
                    ls,
                    len(t),
                    calls_50,
                    1e3 * np.median(t),
                    1e3 * np.quantile(t, 0.9),
                    1e3 * t.max(),
                    1e3 * np.mean(first),
                    np.mean(vr),
                    np.mean(goal),
                    np.mean(drills),
                )
            )
    return rows


def offline_rows(budgets, sigma, max_iters):
    rows = []
    for b in budgets:
        problem = RoverProblem(budget=b, sigma_s=sigma, seed=0)
        facts = problem.make_world().facts
        planner = GPPTOOfflinePlanner(max_iters=max_iters)
        planner.reset(facts, problem.planner_rng())
        state = RoverState(facts.start, 0.0, facts.budget, 0, facts.start[None])
        t0 = time.perf_counter()
        with threadpool_limits(1):
            plan = planner.plan(state, GPBelief())
        dt = time.perf_counter() - t0
        it = plan.info["iterations"]
        rows.append((b, it, plan.info["status"], dt, 1e3 * dt / max(it, 1)))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--sigma", type=float, default=0.5)
    ap.add_argument("--quick", action="store_true", help="b = 30 only, 1 seed, 500 offline iters")
    args = ap.parse_args()
    budgets = [30.0] if args.quick else [30.0, 60.0, 100.0]
    seeds = 1 if args.quick else args.seeds
    off_iters = 500 if args.quick else 5000

    print(f"{describe_machine()} BLAS single-threaded in plan(); sigma_s = {args.sigma}, "
          f"seeds 0..{seeds - 1}.\n")  # fmt: skip
    print("### GP-PTO online: time per replanning call\n")
    print("| b | line search | calls | calls at 50 iters | median ms | p90 ms | max ms "
          "| first call ms | variance reduction | goal reached | drills |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in online_rows(budgets, seeds, args.sigma, ("halving", "expand")):
        print("| {:.0f} | {} | {} | {} | {:.1f} | {:.1f} | {:.1f} | {:.1f} | {:.3f} | {:.2f} "
              "| {:.1f} |".format(*r))  # fmt: skip
    print(f"\n### GP-PTO offline: one optimisation of up to {off_iters} iterations (seed 0)\n")
    print("| b | iterations run | status | time s | ms per iteration |")
    print("|---|---|---|---|---|")
    for r in offline_rows(budgets, args.sigma, off_iters):
        print("| {:.0f} | {} | {} | {:.2f} | {:.2f} |".format(*r))


if __name__ == "__main__":
    main()
