"""Value and gradient of the variance objectives at m = 91 candidates, in one interleaved run.

Compares, on the same belief and candidates, the lattice trace (121 query points,
``TraceObjective``), the integrated variance in closed form (``IntegratedVarianceObjective``, two
``erf`` per pair and axis) and by the Gauss-Legendre rule (``GaussLegendreVarianceObjective``, 40
nodes per axis). Each repeat times every objective in turn (``value_and_grad`` on fresh
candidates, so no forward pass is reused); the table gives the median time per call and the ratio
to the lattice trace, and the largest relative difference of the Gauss-Legendre value from the
closed form. Single-threaded BLAS, as the planners run.

Usage::

    .venv/bin/python benchmarks/bench_realtime.py [--m 91] [--k 30] [--repeats 200]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from machine import describe_machine

from aippms_opt.gp import GPBelief, SquaredExponential
from aippms_opt.gp_integrated import GaussLegendreVarianceObjective, IntegratedVarianceObjective
from aippms_opt.gp_objective import TraceObjective
from aippms_opt.optim import single_threaded_blas


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--m", type=int, default=91, help="candidates (the plan's readings)")
    ap.add_argument("--k", type=int, default=30, help="readings already in the belief")
    ap.add_argument("--repeats", type=int, default=200)
    ap.add_argument("--length-scale", type=float, default=0.1)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    belief = GPBelief(SquaredExponential(args.length_scale, 1.0))
    belief.add_many(rng.uniform(0, 1, (args.k, 2)), rng.normal(size=args.k), 0.25)
    g = np.linspace(0.0, 1.0, 11)
    lattice = np.column_stack([np.repeat(g, 11), np.tile(g, 11)])
    objs = {
        "lattice trace (121 points)": TraceObjective(belief, lattice),
        "integrated, closed form (erf)": IntegratedVarianceObjective(belief, (0.0, 1.0)),
        "integrated, Gauss-Legendre 40/axis": GaussLegendreVarianceObjective(belief, (0.0, 1.0)),
    }
    times: dict[str, list[float]] = {name: [] for name in objs}
    worst = 0.0
    noise = np.full(args.m, 0.25)
    noise[::10] = 1e-9
    with single_threaded_blas():
        for _ in range(args.repeats):
            Xc = rng.uniform(0.0, 1.0, (args.m, 2))
            values = {}
            for name, obj in objs.items():
                t0 = time.perf_counter()
                values[name] = obj.value_and_grad(Xc, noise).value
                times[name].append(time.perf_counter() - t0)
            exact = values["integrated, closed form (erf)"]
            worst = max(worst, abs(values["integrated, Gauss-Legendre 40/axis"] - exact) / exact)
    base = statistics.median(times["lattice trace (121 points)"])
    print(describe_machine() + "\n")
    print(
        f"m = {args.m} candidates, k = {args.k} readings, length scale {args.length_scale}, "
        f"{args.repeats} interleaved repeats (value and gradient, single-threaded BLAS)\n"
    )
    print("| objective | median ms per call | / lattice trace |")
    print("|---|---:|---:|")
    for name, ts in times.items():
        med = statistics.median(ts)
        print(f"| {name} | {1e3 * med:.3f} | {med / base:.2f}x |")
    print(f"\nGauss-Legendre against the closed form: largest relative difference {worst:.1e}")


if __name__ == "__main__":
    main()
