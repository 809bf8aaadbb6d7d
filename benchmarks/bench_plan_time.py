"""Planning time per call at b = 100: GP-PTO variants against MCTS-DPW in one run.

Every method (or variant, given as ``name`` or ``name:key=value,key=value``; separate methods by
``;`` when a variant has several settings) plays the same
worlds (seeds), the methods interleaved seed by seed so that machine noise falls on all of them
alike. For every call that returned steps the planner's own ``plan_time`` is kept; the table gives
the median, mean and 90th percentile over all calls, the mean as a ratio to MCTS-DPW's mean in the
same run, and each variant's mean variance reduction and goal rate over the seeds. ``--profile``
adds, for the GP-PTO variants, where an optimiser iteration's time goes (gradient, descent
direction, projection trials, objective values), how the searches end, the forward passes of the
variance objective per call by where they are asked for, and how far accepted steps move the plan.

Usage::

    .venv/bin/python benchmarks/bench_plan_time.py [--budget 100] [--sigma 0.5] [--seeds 1,2,3]
        [--methods gp-pto,gp-pto-joint,mcts-dpw] [--repeats 1] [--profile]
"""

from __future__ import annotations

import argparse
import time
from collections import Counter

import numpy as np
from machine import describe_machine

import aippms_opt.optim.pto as pto_module
import aippms_opt.planners.gp_pto_drills as gp_pto_drills_module
from aippms_opt.gp_integrated import IntegratedVarianceObjective
from aippms_opt.gp_objective import TraceObjective
from aippms_opt.optim import Objective
from aippms_opt.planners import make_planner
from aippms_opt.problems import RoverProblem
from aippms_opt.simulate import run_episode


def parse_method(text: str) -> tuple[str, str, dict]:
    name, _, opts = text.partition(":")
    settings = {}
    for item in filter(None, opts.split(",")):
        key, _, value = item.partition("=")
        for cast in (int, float):
            try:
                value = cast(value)
                break
            except ValueError:
                continue
        if value in ("True", "False"):
            value = value == "True"
        settings[key] = value
    return text, name, settings


class Spy:
    """Keeps every optimiser result of one episode and counts the forward passes of the variance
    objectives (full: kernels and factorisation; noise only: the factorisation; cached: nothing)
    by where they were asked for: the line search, a gradient, the drill refinement, anything
    else (drill proposals, selection rounds)."""

    def __init__(self) -> None:
        self.results: list = []
        self.forwards: Counter = Counter()
        self.moves: Counter = Counter()
        self._where = ["other"]
        self._saved: list = []

    def _patch(self, owner, name, wrapper) -> None:
        orig = getattr(owner, name)
        self._saved.append((owner, name, orig))
        setattr(owner, name, wrapper(orig))

    def _context(self, label):
        def wrapper(orig):
            def wrapped(*args, **kwargs):
                self._where.append(label)
                try:
                    return orig(*args, **kwargs)
                finally:
                    self._where.pop()

            return wrapped

        return wrapper

    def _count(self, orig):
        """Classifies each forward pass by what the objective's cache held before it."""

        def wrapped(obj, Xc, nc, *rest):
            if rest:  # TraceObjective: the scratch arrays of this candidate count
                ws = rest[0]
                same_x = ws.key_X is not None and np.array_equal(ws.key_X, Xc)
                reusable = same_x and ws.has_B
                same_n = same_x and np.array_equal(ws.key_n, nc)
            else:  # IntegratedVarianceObjective
                key = obj._key
                same_x = key is not None and np.array_equal(key[0], Xc)
                reusable, same_n = same_x, same_x and np.array_equal(key[1], nc)
            kind = "cached" if same_n else ("noise only" if reusable else "full")
            self.forwards[f"{kind} ({self._where[-1]})"] += 1
            return orig(obj, Xc, nc, *rest)

        return wrapped

    def _moves(self, orig):
        """Counts accepted steps by how far they move the plan (max over states)."""

        def wrapped(trial, *args, **kwargs):
            res = orig(trial, *args, **kwargs)
            if res.k is not None:
                move = float(np.abs(res.x - trial.x).max())
                bucket = next((b for b in (1e-9, 1e-6, 1e-3) if move < b), None)
                self.moves[f"< {bucket:g}" if bucket else ">= 0.001"] += 1
            return res

        return wrapped

    def __enter__(self):
        def keep(orig):
            def wrapped(*args, **kwargs):
                res = orig(*args, **kwargs)
                self.results.append(res)
                return res

            return wrapped

        self._patch(pto_module, "_optimize", keep)
        self._patch(pto_module, "armijo_search", self._context("search"))
        self._patch(pto_module, "armijo_search", self._moves)
        self._patch(gp_pto_drills_module, "refine_drills", self._context("refine"))
        self._patch(Objective, "term_values_and_gradient", self._context("gradient"))
        for cls in (TraceObjective, IntegratedVarianceObjective):
            self._patch(cls, "_ensure_forward", self._count)
        return self

    def __exit__(self, *exc):
        for owner, name, orig in reversed(self._saved):
            setattr(owner, name, orig)


def episode(label, name, settings, budget, sigma, seed, profile):
    planner = make_planner(name, **settings)
    spy = Spy()
    t0 = time.perf_counter()
    if profile:
        with spy:
            rec = run_episode(RoverProblem(budget=budget, sigma_s=sigma, seed=seed), planner)
    else:
        rec = run_episode(RoverProblem(budget=budget, sigma_s=sigma, seed=seed), planner)
    wall = time.perf_counter() - t0
    times = [t for t in rec.plan_times if t is not None]
    return times, rec.metrics["variance_reduction"], rec.goal_reached, wall, spy


def profile_rows(results) -> dict:
    it = [h for r in results for h in r.history[1:]]
    acc = [h for h in it if h.accepted]

    def seconds(h):
        return h.t_gradient + h.t_descent + h.t_linesearch + h.t_projection

    total = sum(seconds(h) for h in it)
    full = sum(seconds(h) for r in results if str(r.status) == "max_iterations" for h in r.history)
    return {
        "optimiser calls": len(results),
        "iterations": len(it),
        "status": dict(Counter(str(r.status) for r in results)),
        "trials per accepted search": np.mean([h.n_evals for h in acc]) if acc else 0.0,
        "trials per failed search": np.mean([h.n_evals for h in it if not h.accepted] or [0]),
        "share of time in calls that ran every iteration": full / total,
        "share gradient": sum(h.t_gradient for h in it) / total,
        "share descent": sum(h.t_descent for h in it) / total,
        "share projection": sum(h.t_projection for h in it) / total,
        "share values": sum(h.t_linesearch for h in it) / total,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--budget", type=float, default=100.0)
    ap.add_argument("--sigma", type=float, default=0.5)
    ap.add_argument("--seeds", default="1,2,3")
    ap.add_argument("--methods", default="gp-pto,gp-pto-joint,mcts-dpw")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--profile", action="store_true")
    args = ap.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    methods = [parse_method(m) for m in args.methods.split(";" if ";" in args.methods else ",")]
    keys = ("t", "vr", "goal", "wall", "res")
    data = {m[0]: {**{k: [] for k in keys}, "fw": Counter(), "moves": Counter()} for m in methods}
    for _ in range(args.repeats):
        for seed in seeds:
            for label, name, settings in methods:
                t, vr, goal, wall, res = episode(
                    label, name, settings, args.budget, args.sigma, seed, args.profile
                )
                d = data[label]
                d["t"] += t
                d["vr"].append(vr)
                d["goal"].append(goal)
                d["wall"].append(wall)
                d["res"] += res.results
                d["fw"].update(res.forwards)
                d["moves"].update(res.moves)
    ref = next((np.mean(d["t"]) for k, d in data.items() if k.startswith("mcts-dpw")), None)
    print(
        f"b = {args.budget:g}, sigma_s = {args.sigma:g}, seeds {args.seeds}, "
        f"{args.repeats} repeat(s).\n\n{describe_machine()}\n"
    )
    print("| method | calls | median ms | mean ms | p90 ms | mean / MCTS-DPW mean "
          "| p90 / MCTS-DPW mean | episode s | variance reduction | goal |")  # fmt: skip
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for label, d in data.items():
        t = 1e3 * np.array(d["t"])
        r = "" if ref is None else f"{t.mean() / (1e3 * ref):.2f}"
        r90 = "" if ref is None else f"{np.quantile(t, 0.9) / (1e3 * ref):.2f}"
        print(f"| `{label}` | {len(t)} | {np.median(t):.1f} | {t.mean():.1f} | "
              f"{np.quantile(t, 0.9):.1f} | {r} | {r90} | {np.mean(d['wall']):.2f} | "
              f"{np.mean(d['vr']):.4f} | {np.mean(d['goal']):.2f} |")  # fmt: skip
    if args.profile:
        for label, d in data.items():
            if d["res"]:
                print(f"\n`{label}`: " + "; ".join(
                    f"{k} {v:.2f}" if isinstance(v, float) else f"{k} {v}"
                    for k, v in profile_rows(d["res"]).items()))  # fmt: skip
                calls = len(d["t"])
                print("  variance forward passes per call: " + ", ".join(
                    f"{k} {v / calls:.1f}" for k, v in sorted(d["fw"].items())))  # fmt: skip
                print("  accepted steps by how far they move the plan: " + ", ".join(
                    f"{k}: {v}" for k, v in sorted(d["moves"].items())))  # fmt: skip


if __name__ == "__main__":
    main()
