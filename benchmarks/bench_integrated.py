"""Benchmark of the closed-form integrated variance against the 121-point lattice trace.

For m candidates (a noisy path, noise 0.25, one in ten drilled) with 0 and 40 prior observations:
the median time of ``value_and_grad`` and of ``value`` of
:class:`~aippms_opt.gp_integrated.IntegratedVarianceObjective` (the unit square) and of
:class:`~aippms_opt.gp_objective.TraceObjective` (the 11 x 11 lattice), interleaved in the same run
under ``threadpool_limits(1)``, and their ratio; plus the relative difference between each
objective and the integral on the 101 x 101 evaluation grid (its trace / 101^2).

Run: ``.venv/bin/python benchmarks/bench_integrated.py`` (about 20 s; prints Markdown).
"""

from __future__ import annotations

import argparse
from functools import partial

import numpy as np
from machine import describe_machine
from threadpoolctl import threadpool_limits

from aippms_opt.gp import GPBelief, SquaredExponential, TraceObjective
from aippms_opt.gp_integrated import IntegratedVarianceObjective
from aippms_opt.metrics import evaluation_grid

try:  # run as a script from the repository root
    from bench_gp import interleaved_medians, lattice
except ImportError:  # pragma: no cover - imported as benchmarks.bench_integrated
    from benchmarks.bench_gp import interleaved_medians, lattice

KERNEL = SquaredExponential()


def case(m: int, k: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    belief = GPBelief(KERNEL)
    if k:
        belief.add_many(rng.uniform(size=(k, 2)), rng.normal(size=k), 0.25)
    t = np.linspace(0.05, 0.95, m)
    Xc = np.clip(np.c_[t, 0.5 + 0.3 * np.sin(6 * t)] + 0.01 * rng.normal(size=(m, 2)), 0, 1)
    nc = np.full(m, 0.25)
    nc[::10] = 1e-9
    return belief, Xc, nc


def _fresh(obj, grad: bool, *, Xc: np.ndarray, nc: np.ndarray, shift: list[float]):
    """A call at a new point every time (as the optimiser's linearisation after a line search
    would, without the forward-pass reuse)."""

    def run():
        shift[0] = 1e-9 - shift[0]
        X = Xc + shift[0]
        return obj.value_and_grad(X, nc) if grad else obj.value(X, nc)

    return run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--sizes", default="31,61,91")
    parser.add_argument("--obs", default="0,40")
    parser.add_argument("--repeats", type=int, default=15)
    args = parser.parse_args()
    Xq = lattice(11)
    grid = evaluation_grid(101)
    print(describe_machine() + "\n")
    print(
        "| m | prior obs | integrated v+g (ms) | trace-121 v+g (ms) | ratio v+g | ratio value |"
        " integrated vs grid | trace/121 vs grid |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    with threadpool_limits(1):
        for k in [int(v) for v in args.obs.split(",")]:
            for m in [int(v) for v in args.sizes.split(",")]:
                belief, Xc, nc = case(m, k)
                iv = IntegratedVarianceObjective(belief, (0.0, 1.0))
                tr = TraceObjective(belief, Xq)
                fresh = partial(_fresh, Xc=Xc, nc=nc, shift=[0.0])

                t = interleaved_medians(
                    {
                        "iv_vg": (fresh(iv, True), 1),
                        "tr_vg": (fresh(tr, True), 1),
                        "iv_v": (fresh(iv, False), 1),
                        "tr_v": (fresh(tr, False), 1),
                    },
                    repeats=args.repeats,
                )
                post = belief.conditioned(Xc, np.zeros(m), nc)
                grid_iv = float(post.predict(grid)[1].sum()) / len(grid)
                lat = float(post.predict(Xq)[1].sum()) / len(Xq)
                exact = iv.value(Xc, nc)
                print(
                    f"| {m} | {k} | {1e3 * t['iv_vg']:.3f} | {1e3 * t['tr_vg']:.3f} | "
                    f"{t['iv_vg'] / t['tr_vg']:.2f} | {t['iv_v'] / t['tr_v']:.2f} | "
                    f"{100 * (grid_iv - exact) / exact:+.2f} % | "
                    f"{100 * (lat - exact) / exact:+.2f} % |"
                )


if __name__ == "__main__":
    main()
