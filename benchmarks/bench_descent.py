"""Speed of the optimiser's descent step: the LQ construction and the Riccati solve.

Two measurements, both on the rover's single integrator (h = 1, max speed 0.1):

* ``descent``: microseconds per call of :func:`aippms_opt.optim.pto.descent_direction` (the
  public function, returning an ``LQSolution``) and of the step :func:`optimize` itself takes
  (``pto._direction`` where it exists, else ``descent_direction``), on random gradients at
  horizons T = 30, 60, 100, 300 (the same inputs in every checkout).
* ``episodes``: whole episodes of ``ergodic`` and ``gp-pto`` at b = 60, 100, sigma_s = 0.5,
  seed 1 through ``aippms_opt.simulate.run_episode``; every ``optimize`` call is wrapped to add
  up its CPU seconds (``time.process_time``) and the descent seconds it records
  (``IterationRecord.t_descent``: Jacobians and LQ solve). Each episode's record is hashed, so
  two checkouts can be checked for bit-identical episodes.

Before/after across two checkouts: the script imports whichever ``aippms_opt`` the interpreter
finds, so run it with each checkout's interpreter alternately (3 repeats, interleaved; here the
old commit is checked out with its own environment in ``../old``, e.g. by
``git worktree add ../old COMMIT``)::

    nice -n 10 ../old/.venv/bin/python benchmarks/bench_descent.py --json old1.json
    nice -n 10 .venv/bin/python benchmarks/bench_descent.py --json new1.json
    ...
    .venv/bin/python benchmarks/bench_descent.py --compare old*.json -- new*.json

(``--compare`` prints the Markdown table of ratios old/new from the medians over the repeats and
whether every episode hash agrees.)
"""

from __future__ import annotations

import argparse
import hashlib
import json
import statistics
import sys
import time

from machine import describe_machine

HORIZONS = (30, 60, 100, 300)
CALLS = 300
EPISODES = (("ergodic", 60.0), ("ergodic", 100.0), ("gp-pto", 60.0), ("gp-pto", 100.0))
SIGMA, SEED = 0.5, 1


def _per_call(fn, args, calls: int) -> float:
    """Median over 5 blocks of the microseconds per call of ``fn(*args)``."""
    fn(*args)
    blocks = []
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(calls // 5):
            fn(*args)
        blocks.append((time.perf_counter() - t0) / (calls // 5) * 1e6)
    return statistics.median(blocks)


def measure_descent() -> dict:
    import numpy as np

    from aippms_opt.optim import pto
    from aippms_opt.optim.dynamics import SingleIntegrator

    dyn = SingleIntegrator(h=1.0, max_speed=0.1)
    s = pto.PTOSettings()
    step = getattr(pto, "_direction", None)
    out = {}
    for T in HORIZONS:
        rng = np.random.default_rng(T)
        u = 0.05 * rng.standard_normal((T, 2))
        x = dyn.rollout(np.array([0.5, 0.5]), u)
        gx, gu = rng.standard_normal((T + 1, 2)), rng.standard_normal((T, 2))
        args = (dyn, x, u, gx, gu, s)
        out[f"descent_direction T={T}"] = _per_call(pto.descent_direction, args, CALLS)
        out[f"optimiser step T={T}"] = _per_call(step or pto.descent_direction, args, CALLS)
    return out


def _wrap_optimize(totals: dict) -> None:
    """Wrap ``optimize`` wherever a loaded aippms_opt module holds it, adding up its times."""
    from aippms_opt.optim import pto

    original = pto.optimize

    def timed(*args, **kwargs):
        t0 = time.process_time()
        res = original(*args, **kwargs)
        totals["optimize"] += time.process_time() - t0
        totals["descent"] += sum(r.t_descent for r in res.history)
        totals["iterations"] += res.iterations
        return res

    for name, mod in list(sys.modules.items()):
        if name.startswith("aippms_opt") and getattr(mod, "optimize", None) is original:
            mod.optimize = timed


def measure_episodes() -> dict:
    from aippms_opt.planners import make_planner
    from aippms_opt.problems import RoverProblem
    from aippms_opt.simulate import run_episode

    totals = {"optimize": 0.0, "descent": 0.0, "iterations": 0}
    _wrap_optimize(totals)
    out = {}
    for method, b in EPISODES:
        for k in totals:
            totals[k] = 0
        t0 = time.process_time()
        rec = run_episode(RoverProblem(budget=b, sigma_s=SIGMA, seed=SEED), make_planner(method))
        cpu = time.process_time() - t0
        metrics = {k: v for k, v in rec.metrics.items() if not k.startswith("plan_time")}
        blob = json.dumps(
            {"drills": list(rec.drills), "trajectory": rec.trajectory.tolist(), "m": metrics},
            default=float,
            sort_keys=True,
        )
        out[f"{method} b={b:g}"] = {
            "episode_s": cpu,
            "optimize_s": totals["optimize"],
            "descent_s": totals["descent"],
            "iterations": totals["iterations"],
            "hash": hashlib.sha256(blob.encode()).hexdigest()[:16],
        }
    return out


def compare(old_paths: list[str], new_paths: list[str]) -> str:
    """Markdown tables of the medians over the repeats, before/after ratios, hash agreement."""
    old = [json.load(open(p)) for p in old_paths]
    new = [json.load(open(p)) for p in new_paths]

    def med(runs, part, key, field=None):
        vals = [r[part][key] if field is None else r[part][key][field] for r in runs]
        return statistics.median(vals)

    lines = [f"Before: {old[0].get('machine', 'machine not recorded')}", ""]
    lines += [f"After: {new[0].get('machine', 'machine not recorded')}", ""]
    lines += ["| descent call | before (us) | after (us) | before/after |", "|---|---|---|---|"]
    for key in old[0]["descent"]:
        a, b = med(old, "descent", key), med(new, "descent", key)
        lines.append(f"| {key} | {a:.0f} | {b:.0f} | {a / b:.2f}x |")
    lines += [
        "",
        "| episode | iterations | descent s before / after (ratio) | optimize s before / after "
        "(ratio) | episode CPU s before / after (ratio) |",
        "|---|---|---|---|---|",
    ]
    same = True
    for key in old[0]["episodes"]:
        hashes = {r["episodes"][key]["hash"] for r in old + new}
        same &= len(hashes) == 1
        cells = []
        for field in ("descent_s", "optimize_s", "episode_s"):
            a, b = med(old, "episodes", key, field), med(new, "episodes", key, field)
            cells.append(f"{a:.3f} / {b:.3f} ({a / b:.2f}x)")
        its = old[0]["episodes"][key]["iterations"]
        lines.append(f"| {key} | {its} | " + " | ".join(cells) + " |")
    lines.append("")
    lines.append(f"Episode hashes equal before and after: {'yes' if same else 'NO'}.")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", help="write the measurement here")
    p.add_argument("--compare", nargs="+", metavar="FILE", help="old JSON files, then -- new")
    args, rest = p.parse_known_args(argv)
    if args.compare:
        print(compare(args.compare, [f for f in rest if f != "--"]))
        return
    from aippms_opt.optim.pto import single_threaded_blas

    with single_threaded_blas():
        out = {"descent": measure_descent(), "episodes": measure_episodes()}
    out["machine"] = describe_machine()
    print(json.dumps(out, indent=1))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
