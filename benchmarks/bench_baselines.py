"""Planning time per call of the baselines (MCTS-DPW, Ergodic, Ergodic-GP, Random).

One episode per planner and budget (seed 0, sigma_s = 0.5, paper settings), run through
``aippms_opt.simulate.run_episode`` (single-threaded BLAS). Reported per planner: the number of
planning calls, the mean / median / max seconds per call, the planning time per executed step (total
planning time / steps, the paper's "per step" figure: 0.5 s MCTS-DPW, 0.001 s Ergodic, 3 s
Ergodic-GP on the authors' machine), whether the episode ended in the goal region, and the summed
posterior variance over the 121 lattice points at the end (prior 121). Ergodic plans once
(open-loop), so its per-call time is the whole plan.

Run: ``.venv/bin/python benchmarks/bench_baselines.py`` (about a minute; prints Markdown; with
``--out FILE`` also writes it there).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import numpy as np
from machine import describe_machine

from aippms_opt.gp import GPBelief
from aippms_opt.problems import RoverProblem, lattice_points
from aippms_opt.simulate import run_episode

METHODS = ("mcts-dpw", "ergodic", "ergodic-gp", "random")
PAPER_PER_STEP = {"mcts-dpw": "0.5", "ergodic": "0.001", "ergodic-gp": "3.0", "random": "-"}


def lattice_trace(record) -> float:
    belief = GPBelief()
    for o in record.observations:
        belief.add(np.array(o.x), o.value, o.noise_var)
    return belief.posterior_trace(lattice_points(11))


def run(budgets: tuple[int, ...], seed: int, sigma_s: float) -> str:
    rows = [
        "| b | method | calls | mean s/call | median s/call | max s/call | s/step | paper s/step "
        "| goal | lattice Tr(Sigma) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for b in budgets:
        for method in METHODS:
            t0 = time.perf_counter()
            rec = run_episode(RoverProblem(budget=b, sigma_s=sigma_s, seed=seed), method,
                              evaluate=False)  # fmt: skip
            wall = time.perf_counter() - t0
            pt = rec.plan_times
            steps = len(rec.observations)
            rows.append(
                f"| {b} | {method} | {len(pt)} | {statistics.fmean(pt):.4f} | "
                f"{statistics.median(pt):.4f} | {max(pt):.4f} | {sum(pt) / steps:.4f} | "
                f"{PAPER_PER_STEP[method]} | {'yes' if rec.goal_reached else 'no'} | "
                f"{lattice_trace(rec):.1f} |"
            )
            print(f"  {method} b={b}: {wall:.1f} s wall", file=sys.stderr)
    return "\n".join(rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--budgets", type=int, nargs="+", default=[60, 100])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--sigma-s", type=float, default=0.5)
    parser.add_argument("--out", default=None, help="also write the Markdown to this file")
    args = parser.parse_args()
    table = run(tuple(args.budgets), args.seed, args.sigma_s)
    command = " ".join([".venv/bin/python", *sys.argv])
    text = (
        "# Baseline planning times\n\n"
        f"Command: `{command}`\n\n"
        f"{describe_machine()} Numbers from one run; compare planners within the table rather "
        "than with other tables.\n\n"
        f"One episode each, seed {args.seed}, sigma_s = {args.sigma_s}, paper settings.\n\n"
        f"{table}\n\n"
        "Notes. MCTS-DPW keeps every tree node's lattice covariance as a low-rank update of the "
        "root's (O(N depth) per simulated reading instead of a GP refit), hence milliseconds "
        "for 100 iterations of depth 5. Ergodic plans once: 500 optimiser iterations per solve, "
        "re-solved while R is doubled (and, when the end misses the goal region, with a 10x "
        "larger Q_f), so its time per executed step is the one plan spread over b - 9 steps. "
        "Ergodic-GP runs 50 iterations per step, but its line search often stops early once the "
        "speed clamp is active (status line_search_failed).\n"
    )
    print(text)
    if args.out:
        with open(args.out, "w", encoding="utf-8") as fh:
            fh.write(text)


if __name__ == "__main__":
    main()
