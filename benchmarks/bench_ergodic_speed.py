"""Speed of the Ergodic and Ergodic-GP baselines: plan time and episode CPU.

Episodes of ``ergodic`` and ``ergodic-gp`` (paper settings) at b = 30, 60, 100, sigma_s = 0.5,
seeds 1-3, run through ``aippms_opt.simulate.run_episode`` (single-threaded BLAS). Reported per
method and budget: planning calls, the mean and median seconds per call (Ergodic plans once per
episode, open-loop, so its per-call time is the whole plan: R-doubling re-solves and goal retries
included), and the mean CPU seconds of a whole episode (``time.process_time``: planning, the
simulator, the metrics). Every episode's record (trajectory, drills, metrics without the plan
times) is also hashed, so two runs of different code can be checked for bit-identical episodes.

Before/after across two checkouts: the script imports whichever ``aippms_opt`` the interpreter
finds, so run it with the old checkout's interpreter and with the new one alternately (here the
old commit is checked out with its own environment in ``../old``, e.g. by
``git worktree add ../old COMMIT``)::

    nice -n 10 ../old/.venv/bin/python benchmarks/bench_ergodic_speed.py --json old1.json
    nice -n 10 .venv/bin/python benchmarks/bench_ergodic_speed.py --json new1.json
    ... (3 repeats each, interleaved)
    .venv/bin/python benchmarks/bench_ergodic_speed.py --compare old*.json -- new*.json

(``--compare`` prints the Markdown table of ratios old/new from the medians over the repeats and
says whether every episode hash agrees.)
"""

from __future__ import annotations

import argparse
import hashlib
import json
import statistics
import sys
import time

from machine import describe_machine

METHODS = ("ergodic", "ergodic-gp")
BUDGETS = (30.0, 60.0, 100.0)
SEEDS = (1, 2, 3)
SIGMA = 0.5


def episode_hash(record) -> str:
    """SHA-256 of the comparable part of an episode (plan times left out)."""
    metrics = {k: v for k, v in record.metrics.items() if not k.startswith("plan_time")}
    blob = json.dumps(
        {
            "status": record.status,
            "drills": list(record.drills),
            "trajectory": record.trajectory.tolist(),
            "readings": [o.value for o in record.observations],
            "metrics": metrics,
        },
        default=float,
        sort_keys=True,
    )
    return hashlib.sha256(blob.encode()).hexdigest()


def measure(methods=METHODS, budgets=BUDGETS, seeds=SEEDS) -> dict:
    from aippms_opt.problems import RoverProblem
    from aippms_opt.simulate import run_episode

    out: dict = {}
    for m in methods:
        for b in budgets:
            calls: list[float] = []
            cpu: list[float] = []
            hashes: list[str] = []
            for k in seeds:
                t0 = time.process_time()
                record = run_episode(RoverProblem(budget=b, sigma_s=SIGMA, seed=k), m)
                cpu.append(time.process_time() - t0)
                calls.extend(record.plan_times)
                hashes.append(episode_hash(record))
            out[f"{m}|{b:g}"] = {
                "calls": len(calls),
                "mean": statistics.fmean(calls),
                "median": statistics.median(calls),
                "episode_cpu": statistics.fmean(cpu),
                "hashes": hashes,
            }
            print(m, b, f"{out[f'{m}|{b:g}']['episode_cpu']:.2f} s/episode", file=sys.stderr)
    return out


def compare(old_files: list[str], new_files: list[str]) -> str:
    """Markdown table: medians over the repeats of each figure, old / new ratios."""
    old = [json.load(open(f)) for f in old_files]
    new = [json.load(open(f)) for f in new_files]
    rows = [
        f"Old: {old[0].get('machine', 'machine not recorded')}",
        "",
        f"New: {new[0].get('machine', 'machine not recorded')}",
        "",
        "| method | b | calls | per call mean old / new (ratio) | per call median old / new "
        "(ratio) | episode CPU old / new (ratio) | episodes identical |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for key in (k for k in old[0] if k != "machine"):
        m, b = key.split("|")

        def med(runs, fig, key=key):
            return statistics.median(r[key][fig] for r in runs)

        same = all(r[key]["hashes"] == old[0][key]["hashes"] for r in old + new)
        cells = [m, b, str(old[0][key]["calls"])]
        for fig, unit in (("mean", 1e3), ("median", 1e3), ("episode_cpu", 1.0)):
            o, n = med(old, fig), med(new, fig)
            fmt = "{:.1f} ms" if unit == 1e3 else "{:.2f} s"
            cells.append(f"{fmt.format(o * unit)} / {fmt.format(n * unit)} ({o / n:.2f}x)")
        cells.append("yes" if same else "**no**")
        rows.append("| " + " | ".join(cells) + " |")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--json", help="write the measured figures (and episode hashes) here")
    p.add_argument("--compare", nargs="+", metavar="FILE", help="old JSON files, then -- new")
    args, rest = p.parse_known_args(argv)
    if args.compare:
        new = [f for f in rest if f != "--"]
        print(compare(args.compare, new))
        return
    out = measure()
    out["machine"] = describe_machine()
    text = json.dumps(out, indent=1)
    if args.json:
        with open(args.json, "w") as fh:
            fh.write(text)
    else:
        print(text)


if __name__ == "__main__":
    main()
