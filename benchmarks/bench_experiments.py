"""Cost of the sweep machinery: overhead per run, process-pool speed-up, table and figure times.

Runs the same tasks (the Random baseline on every case of the paper, ``--trials`` seeds) three ways,
in one process run so the ratios share the machine's load:

* a plain loop of :func:`aippms_opt.simulate.run_episode` (no records written),
* :func:`aippms_opt.experiments.run_sweep` serially (records, resume checks, tables),
* :func:`run_sweep` with ``--workers`` processes;

then times :func:`build_tables` and :func:`plot_sweep` on the result. Prints a Markdown table.

    .venv/bin/python benchmarks/bench_experiments.py --trials 10 --workers 2
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import pandas as pd
from machine import describe_machine

from aippms_opt.experiments import SweepSpec, build_tables, plot_sweep, run_sweep
from aippms_opt.problems import RoverProblem
from aippms_opt.simulate import run_episode


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--method", default="random")
    args = ap.parse_args()
    spec = SweepSpec(methods=(args.method,), trials=args.trials)
    n = spec.n_tasks
    root = Path(tempfile.mkdtemp(prefix="bench_experiments_"))
    rows = []
    try:
        t0 = time.perf_counter()
        for task in spec.tasks():
            run_episode(
                RoverProblem(budget=task.budget, sigma_s=task.sigma_s, seed=task.seed), args.method
            )
        loop = time.perf_counter() - t0
        rows.append(("plain run_episode loop", loop, n / loop, 1.0))

        t0 = time.perf_counter()
        run_sweep(spec, root / "serial", progress=False)
        serial = time.perf_counter() - t0
        rows.append(("run_sweep, serial", serial, n / serial, loop / serial))

        t0 = time.perf_counter()
        run_sweep(spec, root / "pool", workers=args.workers, progress=False)
        pool = time.perf_counter() - t0
        rows.append((f"run_sweep, {args.workers} processes", pool, n / pool, loop / pool))

        t0 = time.perf_counter()
        run_sweep(spec, root / "serial", progress=False)  # everything done: the resume scan
        resume = time.perf_counter() - t0
        rows.append(("rerun with all done (resume scan + tables)", resume, n / resume, None))

        t0 = time.perf_counter()
        build_tables(root / "serial")
        tables = time.perf_counter() - t0
        rows.append(("build_tables (read every record)", tables, n / tables, None))

        t0 = time.perf_counter()
        plot_sweep(root / "serial")
        figures = time.perf_counter() - t0
        rows.append(("plot_sweep (6 PNGs)", figures, None, None))

        a = pd.read_csv(root / "serial" / "table.csv").drop(columns=["wall_time"])
        b = pd.read_csv(root / "pool" / "table.csv").drop(columns=["wall_time"])
        same = a.filter(regex="^(?!plan_time)").equals(b.filter(regex="^(?!plan_time)"))
    finally:
        shutil.rmtree(root, ignore_errors=True)

    print(describe_machine() + "\n")
    print(f"{n} runs of {args.method} (9 cases x {args.trials} seeds)\n")
    print("| what | seconds | runs / s | speed vs plain loop |")
    print("| --- | --- | --- | --- |")
    for name, sec, rate, ratio in rows:
        r = f"{rate:.1f}" if rate is not None else ""
        q = f"{ratio:.2f}x" if ratio is not None else ""
        print(f"| {name} | {sec:.2f} | {r} | {q} |")
    print(f"\nserial and process-pool tables identical (timing columns excluded): {same}")


if __name__ == "__main__":
    main()
