"""The constrained descent: QP backends on constrained descent QPs, and GP-PTO replans.

Part ``qp``: every backend on the same descent QPs of the rover (T = 30, 60, 91; ``A = I``,
``B = h I``, ``Q = R = I``), with three kinds of constraints: a box (``|u_t + v_t|_inf <= cap``, the
unicycle's), linear rows (the unit box on the positions as ``F`` rows plus the box), and the speed
ball ``|u_t + v_t| <= cap`` (the rover's). Time per solve with the setup cached (same structure,
new data each call, as in the optimiser) and cold (every cache cleared before each call), and the
error against a reference solve (cvxpy + Clarabel at tolerance 1e-10, formulated here with the
polygon for the polygon backends); each round solves one problem with every backend in turn, and
ratios to OSQP are medians of the per-round ratios.

Part ``planner``: GP-PTO episodes (b = 60 and 100, sigma_s = 0.5, 10 seeds) with the paper's
unconstrained descent (Riccati) and with ``descent="constrained"`` per backend, and MCTS-DPW in the
same run (interleaved per seed): share of replans ending in ``line_search_failed``, variance
reduction, and plan time per call (median, mean, p90; ``record.plan_times``).

Usage (2 shared cores: run niced, single process)::

    nice -n 10 .venv/bin/python benchmarks/bench_constrained.py qp [--reps 15]
    nice -n 10 .venv/bin/python benchmarks/bench_constrained.py planner [--seeds 10]
    nice -n 10 .venv/bin/python benchmarks/bench_constrained.py profile --budgets 60 --seed 1

Part ``profile``: one episode per GP-PTO variant, the optimiser's per-iteration work (value
evaluations of the line search, and the seconds of gradient, descent QP, line search, projection).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections import Counter

import cvxpy as cp
import numpy as np
from machine import describe_machine
from threadpoolctl import threadpool_limits

from aippms_opt.solvers import LQProblem, descent_problem, solve_lq
from aippms_opt.solvers import cache as cache_mod
from aippms_opt.solvers.problem import polygon_rows
from aippms_opt.solvers.registry import _REGISTRY, _load

CAP, H = 0.1, 1.0
BACKENDS = [
    ("osqp", {}),
    ("clarabel", {}),
    ("piqp", {}),
    ("piqp", {"kkt_solver": "sparse_multistage"}),
    ("casadi", {"plugin": "hpipm"}),
    ("cvxpy", {}),
    ("casadi", {}),
]


def label(name: str, opts: dict) -> str:
    return name + "".join(f" {k}={v}" for k, v in opts.items())


def qp_problem(T: int, kind: str, rng: np.random.Generator) -> LQProblem:
    """A constrained descent QP in step units (gradient scaled by the step, as ``optimize``)."""
    eye = np.broadcast_to(np.eye(2), (T, 2, 2))
    u = rng.standard_normal((T, 2))
    u *= CAP * rng.uniform(0.7, 1.0, (T, 1)) / np.linalg.norm(u, axis=1, keepdims=True)
    x = 0.5 + np.vstack([np.zeros(2), np.cumsum(H * u, axis=0)]) * 0.3
    a = 0.05 * rng.standard_normal((T + 1, 2))
    a[-1] = 2.0 * rng.standard_normal(2)  # the goal term dominates at x_T
    b = 0.01 * rng.standard_normal((T, 2))
    kw: dict = {}
    if kind in ("box", "linear"):
        kw.update(v_min=-CAP - u, v_max=CAP - u)
    if kind == "linear":
        F = np.zeros((T + 1, 4, 2))
        F[:, 0, 0], F[:, 1, 1], F[:, 2, 0], F[:, 3, 1] = 1, 1, -1, -1
        f = np.concatenate((1 - x, x), axis=1)
        f[0] = np.maximum(f[0], 0)
        kw.update(F=F, f=np.maximum(f, 0.0))
    if kind == "ball":
        kw.update(ball_center=-u, ball_radius=np.full(T, CAP))
    return descent_problem(a, b, eye, H * eye, **kw)


def reference(p: LQProblem, polygon: bool) -> tuple[np.ndarray, np.ndarray]:
    T = p.T
    z, v = cp.Variable((T + 1, 2)), cp.Variable((T, 2))
    cons = [z[0] == p.z0, z[1:] == z[:-1] + H * v]
    if p.has_bounds:
        cons += [v <= p.v_max, v >= p.v_min]
    if p.F is not None:
        cons += [z[:, 0] <= p.f[:, 0], z[:, 1] <= p.f[:, 1], -z[:, 0] <= p.f[:, 2],
                 -z[:, 1] <= p.f[:, 3]]  # fmt: skip
    if p.has_ball:
        if polygon:
            a, inner = polygon_rows(16)
            cons.append((v - p.ball_center) @ a.T <= inner * p.ball_radius[:, None])
        else:
            cons.append(cp.norm(v - p.ball_center, 2, axis=1) <= p.ball_radius)
    cost = 0.5 * cp.sum_squares(z) + 0.5 * cp.sum_squares(v) + cp.sum(cp.multiply(p.q, z))
    cost += cp.sum(cp.multiply(p.r, v))
    prob = cp.Problem(cp.Minimize(cost), cons)
    prob.solve(solver="CLARABEL", tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10)
    return z.value, v.value


def clear_caches() -> None:
    for name in _REGISTRY:
        mod = _load(name)
        for attr in vars(mod).values():
            if isinstance(attr, cache_mod.SetupCache):
                attr.clear()
    from aippms_opt.solvers import cvxpy_backend, piqp_backend, qp

    for fn in (qp.cost_pattern, qp.constraint_pattern, piqp_backend._patterns):
        fn.cache_clear()
    del cvxpy_backend


def run_qp(reps: int, seed: int) -> str:
    rng = np.random.default_rng(seed)
    lines = [
        "| T | kind | backend | cached ms/solve | cold ms/solve | cached / OSQP | cold / OSQP "
        "| max error vs reference | iterations |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for T in (30, 60, 91):
        for kind in ("box", "linear", "ball"):
            probs = [qp_problem(T, kind, rng) for _ in range(reps)]
            refs = {pol: [reference(p, pol) for p in probs] for pol in (False, True)}
            cached = {label(*b): [] for b in BACKENDS}
            cold = {label(*b): [] for b in BACKENDS}
            err = {label(*b): 0.0 for b in BACKENDS}
            iters = {label(*b): [] for b in BACKENDS}
            for name, opts in BACKENDS:  # warm-up: imports, setups
                solve_lq(probs[0], solver=name, **opts)
            for i, p in enumerate(probs):
                for name, opts in BACKENDS:
                    key = label(name, opts)
                    t0 = time.perf_counter()
                    sol = solve_lq(p, solver=name, **opts)
                    cached[key].append(time.perf_counter() - t0)
                    polygon = p.has_ball and _REGISTRY[name].soc == "polygon"
                    z_ref, v_ref = refs[polygon][i]
                    scale = max(1.0, np.abs(z_ref).max())
                    e = max(np.abs(sol.z - z_ref).max(), np.abs(sol.v - v_ref).max()) / scale
                    err[key] = max(err[key], float(e))
                    iters[key].append(sol.iterations)
                for name, opts in BACKENDS:
                    clear_caches()
                    t0 = time.perf_counter()
                    solve_lq(p, solver=name, **opts)
                    cold[label(name, opts)].append(time.perf_counter() - t0)
            base_c, base_k = np.array(cached["osqp"]), np.array(cold["osqp"])
            for name, opts in BACKENDS:
                key = label(name, opts)
                c, k = np.array(cached[key]), np.array(cold[key])
                lines.append(
                    f"| {T} | {kind} | {key} | {1e3 * np.median(c):.3f} | {1e3 * np.median(k):.3f} "
                    f"| {np.median(c / base_c):.2f} | {np.median(k / base_k):.2f} | {err[key]:.1e} "
                    f"| {statistics.median(iters[key]):.0f} |"
                )
            print(f"  T={T} {kind} done", file=sys.stderr, flush=True)
    return "\n".join(lines)


PLANNERS = [
    ("gp-pto (unconstrained, riccati)", {}),
    ("gp-pto constrained osqp", {"descent": "constrained", "solver": "osqp"}),
    ("gp-pto constrained clarabel", {"descent": "constrained", "solver": "clarabel"}),
    ("gp-pto constrained piqp", {"descent": "constrained", "solver": "piqp"}),
    ("mcts-dpw", None),
]


def run_planner(budgets: list[int], seeds: int, sigma: float) -> str:
    from aippms_opt.planners.gp_pto import GPPTOPlanner
    from aippms_opt.problems import RoverProblem
    from aippms_opt.simulate import run_episode

    lines = [
        "| b | method | replans | line_search_failed | statuses | VR mean | median ms | mean ms "
        "| p90 ms | mean / MCTS-DPW mean |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for b in budgets:
        times = {name: [] for name, _ in PLANNERS}
        stats: dict[str, Counter] = {name: Counter() for name, _ in PLANNERS}
        vr = {name: [] for name, _ in PLANNERS}
        for seed in range(1, seeds + 1):
            for name, kw in PLANNERS:
                problem = RoverProblem(budget=b, sigma_s=sigma, seed=seed)
                if kw is None:
                    planner = "mcts-dpw"
                else:
                    planner = GPPTOPlanner(**kw)
                    orig = planner.plan

                    def spy(state, belief, _orig=orig, _c=stats[name]):
                        plan = _orig(state, belief)
                        if len(plan):
                            _c[str(plan.info["status"])] += 1
                        return plan

                    planner.plan = spy
                t0 = time.perf_counter()
                rec = run_episode(problem, planner, evaluate=True)
                times[name] += rec.plan_times
                vr[name].append(rec.metrics["variance_reduction"])
                print(f"  b={b} seed={seed} {name}: {time.perf_counter() - t0:.1f} s",
                      file=sys.stderr, flush=True)  # fmt: skip
        mcts_mean = statistics.fmean(times["mcts-dpw"])
        for name, _ in PLANNERS:
            t = np.array(times[name])
            c = stats[name]
            total = sum(c.values())
            failed = c["line_search_failed"]
            lsf = f"{failed}/{total} ({100 * failed / total:.0f} %)" if total else "-"
            st = ", ".join(f"{k} {v}" for k, v in c.most_common()) or "-"
            med, mean, p90 = 1e3 * np.median(t), 1e3 * t.mean(), 1e3 * np.quantile(t, 0.9)
            lines.append(
                f"| {b} | {name} | {len(t)} | {lsf} | {st} | {np.mean(vr[name]):.3f} "
                f"| {med:.1f} | {mean:.1f} | {p90:.1f} | {t.mean() / mcts_mean:.2f} |"
            )
    return "\n".join(lines)


def run_profile(budget: int, seed: int, sigma: float) -> str:
    """Per-iteration work of one episode's optimisations (from the optimiser's history)."""
    from aippms_opt.planners import gp_pto
    from aippms_opt.problems import RoverProblem
    from aippms_opt.simulate import run_episode

    lines = [
        "| method | replans | iterations / replan | value evaluations / iteration "
        "| gradient ms | descent ms | line search ms | projection ms |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    original = gp_pto.optimize
    for name, kw in PLANNERS[:-1]:
        results = []

        def spy(*args, _results=results, **kwargs):
            res = original(*args, **kwargs)
            _results.append(res)
            return res

        gp_pto.optimize = spy
        try:
            run_episode(RoverProblem(budget=budget, sigma_s=sigma, seed=seed),
                        gp_pto.GPPTOPlanner(**kw), evaluate=False)  # fmt: skip
        finally:
            gp_pto.optimize = original
        its = [r for res in results for r in res.history[1:]]
        ms = {k: 1e3 * np.mean([getattr(r, k) for r in its]) for k in
              ("t_gradient", "t_descent", "t_linesearch", "t_projection")}  # fmt: skip
        lines.append(
            f"| {name} | {len(results)} | {len(its) / len(results):.1f} "
            f"| {np.mean([r.n_evals for r in its]):.1f} | {ms['t_gradient']:.2f} "
            f"| {ms['t_descent']:.2f} | {ms['t_linesearch']:.2f} | {ms['t_projection']:.2f} |"
        )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("part", choices=("qp", "planner", "profile"))
    ap.add_argument("--reps", type=int, default=15)
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--budgets", type=int, nargs="+", default=[60, 100])
    ap.add_argument("--sigma", type=float, default=0.5)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    print(describe_machine() + "\n")
    with threadpool_limits(1):
        if args.part == "qp":
            print(run_qp(args.reps, args.seed))
        elif args.part == "profile":
            print(run_profile(args.budgets[0], max(args.seed, 1), args.sigma))
        else:
            print(run_planner(args.budgets, args.seeds, args.sigma))


if __name__ == "__main__":
    main()
