"""Per-iteration cost of the projection-based optimiser on GP-PTO-shaped problems.

The problem is SPEC 3's online replan: horizon T (b - 9 steps), straight-line initial plan from near
(0, 0) to (1, 1), 3 drills at 0.25/0.5/0.75, variance over the 121 lattice points (sigma_s^2 =
0.25), goal, control and boundary terms, 50 iterations. The belief already holds ``--obs``
spectrometer readings (a replan mid-episode).

Usage::

    .venv/bin/python benchmarks/bench_optim.py [--repeats 5] [--obs 10] [--solvers]

Prints Markdown tables: milliseconds per 50-iteration call split into gradient (value and
gradient at the linearisation point), descent (Jacobians and LQ solve), line search (objective
values) and projection (rollouts), with line-search trials per iteration; the median of
``--repeats`` runs.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from threadpoolctl import threadpool_limits

from aippms_opt.gp import GPBelief
from aippms_opt.optim import (
    BoundaryTerm,
    ControlTerm,
    GoalTerm,
    GPVarianceTerm,
    PTOSettings,
    SingleIntegrator,
    optimize,
)
from aippms_opt.solvers import available_solvers

LATTICE = np.array([(a, b) for a in np.linspace(0, 1, 11) for b in np.linspace(0, 1, 11)])


def problem(T: int, n_obs: int, seed: int = 0):
    """The GP-PTO objective, start and straight-line initial controls for horizon T."""
    rng = np.random.default_rng(seed)
    belief = GPBelief()
    if n_obs:
        belief.add_many(rng.uniform(0, 0.4, size=(n_obs, 2)), rng.uniform(size=n_obs), 0.25)
    x0 = np.array([0.003, 0.01]) + np.abs(rng.normal(scale=0.01, size=2))
    xf = np.array([1.0, 1.0])
    u0 = np.tile((xf - x0) / T, (T, 1))
    drills = [round(f * T) for f in (0.25, 0.5, 0.75)]
    J = (
        GPVarianceTerm(belief, LATTICE, noise_var=0.25, drills=drills)
        + GoalTerm(xf)
        + ControlTerm()
        + BoundaryTerm()
    )
    return SingleIntegrator(), J, x0, u0


def run(T: int, n_obs: int, settings: PTOSettings, repeats: int) -> dict[str, float]:
    dyn, J, x0, u0 = problem(T, n_obs)
    optimize(dyn, J, x0, u0, settings)  # warm caches (gains, CasADi, BLAS)
    rows = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        res = optimize(dyn, J, x0, u0, settings)
        total = time.perf_counter() - t0
        h = res.history
        rows.append(
            {
                "total": total,
                "gradient": sum(r.t_gradient for r in h),
                "descent": sum(r.t_descent for r in h),
                "linesearch": sum(r.t_linesearch for r in h),
                "projection": sum(r.t_projection for r in h),
                "trials": sum(r.n_evals for r in h[1:]) / max(1, res.iterations),
                "iters": res.iterations,
                "value": res.value,
            }
        )
    return {k: statistics.median(r[k] for r in rows) for k in rows[0]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--obs", type=int, default=10)
    ap.add_argument("--solvers", action="store_true", help="also time every LQ backend at T=51")
    args = ap.parse_args()
    ms = 1e3
    print(f"50 iterations, belief with {args.obs} observations, median of {args.repeats} runs\n")
    print(
        "| T | line search | total ms | gradient | descent | line search values | projection "
        "| trials/iter | final J |"
    )
    print("| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for T in (21, 51, 91):
        for ls in ("halving", "expand", "warm"):
            r = run(T, args.obs, PTOSettings(line_search=ls), args.repeats)
            print(
                f"| {T} | {ls} | {r['total'] * ms:.1f} | {r['gradient'] * ms:.1f} | "
                f"{r['descent'] * ms:.1f} | {r['linesearch'] * ms:.1f} | "
                f"{r['projection'] * ms:.1f} | {r['trials']:.1f} | {r['value']:.3f} |"
            )
    dyn, J, x0, u0 = problem(91, args.obs)
    x = dyn.rollout(x0, u0)
    term = J["variance"]
    with threadpool_limits(1):
        n = 200
        t0 = time.perf_counter()
        for _ in range(n):
            term.value(x, u0)
        tv = (time.perf_counter() - t0) / n
        t0 = time.perf_counter()
        for _ in range(n):
            term.value_and_gradient(x, u0)
        tg = (time.perf_counter() - t0) / n
    print(f"\nvariance term at T = 91: value {tv * ms:.3f} ms, value and gradient {tg * ms:.3f} ms")
    if args.solvers:
        print("\n| solver (T = 51, halving) | total ms | descent ms | final J |")
        print("| --- | ---: | ---: | ---: |")
        for solver in available_solvers():
            r = run(51, args.obs, PTOSettings(solver=solver), max(1, args.repeats // 2))
            print(
                f"| {solver} | {r['total'] * ms:.1f} | {r['descent'] * ms:.1f} | {r['value']:.6f} |"
            )


if __name__ == "__main__":
    main()
