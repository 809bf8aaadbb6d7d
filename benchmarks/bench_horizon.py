"""Scaling of GP-PTO with the budget: full horizon against the receding horizon (``horizon``).

Runs GP-PTO episodes (sigma_s = 0.5) and appends one JSON line per episode to ``--out`` as soon as
it ends (nothing is lost when a long run is stopped): budget, seed, settings, every plan time,
episode time, steps, status, and the final ``variance_reduction``. ``--max-steps`` stops an
episode early (the full horizon at b = 1000 takes hours: its per-step times are measured on the
first steps only, and such rows have no variance reduction). ``--report`` turns the JSON lines of
one or more files into the Markdown scaling table (``benchmarks/results/performance_horizon.md``).

Usage::

    nice -n 10 .venv/bin/python benchmarks/bench_horizon.py --out runs.jsonl \\
        --budgets 60 100 --seeds 1 2 3 [--horizon 20 --tail-points 8] \\
        [--trace-update incremental] [--max-steps 15] [--method gp-pto-joint]
    .venv/bin/python benchmarks/bench_horizon.py --report runs.jsonl [more.jsonl ...]
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
from machine import describe_machine

from aippms_opt.problems import RoverProblem
from aippms_opt.simulate import run_episode


def run(args: argparse.Namespace) -> None:
    settings: dict = {}
    if args.horizon is not None:
        settings = {"horizon": args.horizon, "tail_points": args.tail_points}
    if args.trace_update != "rebuild":
        settings["trace_update"] = args.trace_update
    out = Path(args.out)
    for budget in args.budgets:
        for seed in args.seeds:
            problem = RoverProblem(budget=float(budget), sigma_s=args.sigma, seed=seed)
            t0, c0 = time.perf_counter(), time.process_time()
            record = run_episode(
                problem,
                args.method,
                planner_settings=dict(settings),
                max_steps=args.max_steps,
                evaluate=args.max_steps is None,
            )
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            row = {
                "method": args.method,
                "budget": budget,
                "seed": seed,
                "sigma_s": args.sigma,
                "horizon": args.horizon,
                "tail_points": args.tail_points if args.horizon is not None else None,
                "max_steps": args.max_steps,
                "trace_update": args.trace_update,
                "plan_times": [float(t) for t in record.plan_times],
                "episode_time": wall,
                "episode_cpu": cpu,
                "machine": describe_machine(),
                "status": record.status,
                "goal_reached": bool(record.goal_reached),
                "variance_reduction": (
                    float(record.metrics["variance_reduction"]) if args.max_steps is None else None
                ),
            }
            with out.open("a") as fh:
                fh.write(json.dumps(row) + "\n")
            vr = row["variance_reduction"]
            print(
                f"b={budget} seed={seed} H={args.horizon} steps={len(row['plan_times'])} "
                f"time={wall:.1f}s cpu={cpu:.1f}s vr={vr} status={record.status}",
                flush=True,
            )


def micro(ks: list[int], m: int, repeats: int = 20) -> str:
    """Time of the trace objective's pieces against the belief's size ``k`` (``m`` candidates):
    a rebuild, the bordered update by one reading, one value, one value with gradient."""
    from threadpoolctl import threadpool_limits

    from aippms_opt.gp_objective import TraceObjective
    from aippms_opt.problems import lattice_points
    from aippms_opt.simulate import make_belief

    rng = np.random.default_rng(0)
    Xq = lattice_points(11)
    lines = [
        f"| k | rebuild | bordered update (+1 reading) | ratio | value (m = {m}) | "
        f"value and gradient (m = {m}) |",
        "|---:|---:|---:|---:|---:|---:|",
    ]

    def best(fn) -> float:
        out = math.inf
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn()
            out = min(out, time.perf_counter() - t0)
        return out

    with threadpool_limits(1):
        for k in ks:
            belief = make_belief()
            belief.add_many(rng.uniform(0, 1, (k, 2)), rng.normal(size=k), np.full(k, 0.25))
            old = TraceObjective(belief, Xq)
            belief.add(rng.uniform(0, 1, 2), 0.0, 0.25)
            t_build = best(lambda b=belief: TraceObjective(b, Xq))
            t_upd = best(lambda b=belief, o=old: o.extended(b))
            obj = old.extended(belief)
            Xc = rng.uniform(0, 1, (m, 2))
            noise = np.full(m, 0.25)
            shift = iter(np.arange(1, 10**6) * 1e-12)  # new inputs: no reused forward pass
            t_val = best(lambda o=obj, X=Xc, n=noise, s=shift: o.value(X + next(s), n))
            t_grad = best(lambda o=obj, X=Xc, n=noise, s=shift: o.value_and_grad(X + next(s), n))
            lines.append(
                f"| {k} | {1e3 * t_build:.1f} ms | {1e3 * t_upd:.2f} ms | "
                f"{t_build / t_upd:.0f}x | {1e3 * t_val:.2f} ms | {1e3 * t_grad:.2f} ms |"
            )
    return "\n".join(lines)


def _label(r: dict) -> str:
    upd = ", incremental trace" if r.get("trace_update", "rebuild") == "incremental" else ""
    method = "" if r.get("method", "gp-pto") == "gp-pto" else f"{r['method']}, "
    if r["horizon"] is None:
        return method + "full horizon" + upd
    return f"{method}H = {r['horizon']}, {r['tail_points']} tail points{upd}"


def report(paths: list[str]) -> str:
    rows = [json.loads(line) for p in paths for line in Path(p).read_text().splitlines() if line]
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for r in rows:
        groups[(r["budget"], r["horizon"] or 0, _label(r), r["max_steps"])].append(r)
    machines = sorted({r.get("machine", "machine not recorded") for r in rows})
    lines = [*(f"Measured on: {m}" for m in machines), ""]
    lines += [
        "| budget | planner | seeds | steps timed | per-step median | per-step mean | "
        "episode time | episode CPU | variance reduction | goal reached |",
        "|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for key in sorted(groups, key=lambda k: (k[0], k[1], k[3] or 0)):
        rs = groups[key]
        times = np.concatenate([r["plan_times"] for r in rs])
        vr = [r["variance_reduction"] for r in rs if r["variance_reduction"] is not None]
        partial = key[3] is not None
        ep = (
            f"(first {key[3]} steps only)"
            if partial
            else f"{np.mean([r['episode_time'] for r in rs]):.1f} s"
        )
        vr_s = f"{np.mean(vr):.4f}" if vr else "-"
        cpus = [r["episode_cpu"] for r in rs if "episode_cpu" in r]
        cpu = f"{np.mean(cpus):.1f} s" if cpus and not partial else "-"
        goal = "-" if partial else f"{sum(r['goal_reached'] for r in rs)}/{len(rs)}"
        lines.append(
            f"| {key[0]} | {key[2]} | {len(rs)} | {len(times)} | "
            f"{1e3 * np.median(times):.0f} ms | {1e3 * np.mean(times):.0f} ms | {ep} | {cpu} | "
            f"{vr_s} | "
            f"{goal} |"
        )
    # paired comparison at equal (budget, seed): full horizon against each receding horizon
    full = {
        (r["budget"], r["seed"]): r
        for r in rows
        if r["horizon"] is None and r["variance_reduction"] is not None
    }
    pairs: dict[tuple, list[float]] = defaultdict(list)
    for r in rows:
        f = full.get((r["budget"], r["seed"]))
        if r["horizon"] is not None and f is not None and r["variance_reduction"] is not None:
            pairs[(r["budget"], _label(r))].append(
                100 * (r["variance_reduction"] - f["variance_reduction"])
            )
    if pairs:
        lines += [
            "",
            "Paired difference in variance reduction (receding minus full horizon, same worlds, "
            "percentage points):",
            "",
            "| budget | planner | pairs | mean | min | max |",
            "|---:|---|---:|---:|---:|---:|",
        ]
        for (b, label), d in sorted(pairs.items()):
            lines.append(
                f"| {b} | {label} | {len(d)} | {np.mean(d):+.2f} | {min(d):+.2f} | {max(d):+.2f} |"
            )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", help="JSON-lines file the episodes are appended to")
    ap.add_argument("--budgets", type=int, nargs="+", default=[60, 100])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--sigma", type=float, default=0.5)
    ap.add_argument("--method", default="gp-pto", help="gp-pto, gp-pto-joint or gp-pto-offline")
    ap.add_argument("--horizon", type=int, default=None)
    ap.add_argument("--tail-points", type=int, default=8)
    ap.add_argument("--max-steps", type=int, default=None)
    ap.add_argument("--trace-update", default="rebuild", choices=["rebuild", "incremental"])
    ap.add_argument("--report", nargs="+", help="JSON-lines files to tabulate")
    ap.add_argument(
        "--micro", type=int, nargs="+", help="time the trace objective's pieces at these k"
    )
    ap.add_argument("--candidates", type=int, default=28, help="m of --micro")
    args = ap.parse_args()
    if args.micro:
        print(describe_machine() + "\n")
        print(micro(args.micro, args.candidates))
    elif args.report:
        print(report(args.report))
    elif args.out:
        run(args)
    else:
        ap.error("give --out (run episodes) or --report (tabulate)")


if __name__ == "__main__":
    main()
