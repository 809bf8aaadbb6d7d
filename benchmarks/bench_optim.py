"""Per-iteration cost of the projection-based optimiser on GP-PTO-shaped problems.

The problem is docs/method.md §3's online replan: horizon T (b - 9 steps), straight-line initial
plan from near (0, 0) to (1, 1), 3 drills at 0.25/0.5/0.75, variance over the 121 lattice points
(sigma_s^2 = 0.25), goal, control and boundary terms, 50 iterations. The belief already holds
``--obs`` spectrometer readings (a replan mid-episode).

Usage::

    .venv/bin/python benchmarks/bench_optim.py [--repeats 5] [--obs 10] [--solvers]

Prints Markdown tables:

1. milliseconds per 50-iteration call for the reference line-search trials
   (``PTOSettings(fast_line_search=False)``) and the fast ones (the default), split into gradient
   (value and gradient at the linearisation point), descent (Jacobians and LQ solve), line search
   values (objective values of the trials) and projection (rollouts); the two paths run
   alternately, so both see the same machine load; "same iterates" checks the final x, u bitwise;
2. microseconds per trial of one GP-PTO line search at T = 91 (a real descent direction): the
   reference projection, the fast trial with and without early rejection, and a rollout
   vectorised over G step sizes at once (the batching alternative, kept here as a measurement);
3. the variance term's cost, and (``--solvers``) every LQ backend at T = 51;
4. with ``--planner``: GP-PTO online episodes (b = 30 / 60 / 100, ``--seeds`` seeds, paper
   "halving" search) timed per replanning call on the reference path ("before": reference trials
   and a fresh ``threadpool_limits(1)`` in every ``plan`` and ``optimize``) and on the default
   fast path ("after"), episode by episode alternately; "same episodes" checks trajectories,
   drills and readings bitwise.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import statistics
import time

import numpy as np
from machine import describe_machine
from threadpoolctl import threadpool_limits

import aippms_opt.planners.gp_pto as gp_pto
from aippms_opt.gp import GPBelief
from aippms_opt.optim import (
    BoundaryTerm,
    ControlTerm,
    GoalTerm,
    GPVarianceTerm,
    PTOSettings,
    SingleIntegrator,
    optimize,
    pto,
)
from aippms_opt.optim.linesearch import PlanarTrial, ReferenceTrial
from aippms_opt.optim.pto import single_threaded_blas
from aippms_opt.problems import RoverProblem
from aippms_opt.simulate import run_episode
from aippms_opt.solvers import available_solvers

LATTICE = np.array([(a, b) for a in np.linspace(0, 1, 11) for b in np.linspace(0, 1, 11)])
FIELDS = ("total", "gradient", "descent", "linesearch", "projection")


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


def _one(dyn, J, x0, u0, settings: PTOSettings) -> tuple[dict[str, float], object]:
    t0 = time.perf_counter()
    res = optimize(dyn, J, x0, u0, settings)
    total = time.perf_counter() - t0
    h = res.history
    row = {
        "total": total,
        "gradient": sum(r.t_gradient for r in h),
        "descent": sum(r.t_descent for r in h),
        "linesearch": sum(r.t_linesearch for r in h),
        "projection": sum(r.t_projection for r in h),
        "trials": sum(r.n_evals for r in h[1:]) / max(1, res.iterations),
        "value": res.value,
    }
    return row, res


def run_pair(T: int, n_obs: int, line_search: str, repeats: int):
    """Medians for the reference and the fast trials, run alternately; and whether they agree."""
    dyn, J, x0, u0 = problem(T, n_obs)
    settings = {f: PTOSettings(line_search=line_search, fast_line_search=f) for f in (False, True)}
    rows: dict[bool, list] = {False: [], True: []}
    results = {f: _one(dyn, J, x0, u0, s)[1] for f, s in settings.items()}  # warm caches
    for _ in range(repeats):
        for f, s in settings.items():
            rows[f].append(_one(dyn, J, x0, u0, s)[0])
    med = {f: {k: statistics.median(r[k] for r in rows[f]) for k in rows[f][0]} for f in rows}
    a, b = results[False], results[True]
    same = (
        np.array_equal(a.x, b.x)
        and np.array_equal(a.u, b.u)
        and [r.step for r in a.history] == [r.step for r in b.history]
    )
    return med, same


def batched_rollout(x0, alpha, mu, K, h, cap):
    """Projection of G candidates at once, vectorised over G (``alpha [G, T+1, 2]``, ``mu [G, T,
    2]``): the alternative to per-trial float rollouts, measured here. Feedback from t = 0 (no
    open-loop prefix), so it matches the reference only where the prefix is empty."""
    G, T = mu.shape[0], mu.shape[1]
    alT = np.ascontiguousarray(alpha.transpose(1, 2, 0))  # [T+1, 2, G]
    muT = np.ascontiguousarray(mu.transpose(1, 2, 0))
    Kc0, Kc1 = np.ascontiguousarray(K[:, :, 0:1]), np.ascontiguousarray(K[:, :, 1:2])
    X = np.empty((T + 1, 2, G))
    U = np.empty((T, 2, G))
    P = np.repeat(np.asarray(x0, dtype=float)[:, None], G, axis=1)
    X[0] = P
    cap2 = cap * cap
    with np.errstate(divide="ignore"):
        for t in range(T):
            E = P - alT[t]
            Ut = muT[t] + Kc0[t] * E[0] + Kc1[t] * E[1]
            s2 = Ut[0] * Ut[0] + Ut[1] * Ut[1]
            over = s2 > cap2
            if over.any():  # float_power is libm pow, like the reference's s2**0.5
                Ut *= np.where(over, cap / np.float_power(s2, 0.5), 1.0)
            P = P + h * Ut
            X[t + 1] = P
            U[t] = Ut
    return X.transpose(2, 0, 1), U.transpose(2, 0, 1)


def _timeit(fn, n: int) -> float:
    fn()
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t0) / n


def trial_table(n_obs: int, n: int = 50) -> list[str]:
    """Microseconds per trial of one line search at T = 91, iteration 20 of the bench problem."""
    dyn, J, x0, u0 = problem(91, n_obs)
    seen = []
    orig = pto.make_trial
    pto.make_trial = lambda *a, **k: seen.append(a) or orig(*a, **k)
    try:
        res = optimize(dyn, J, x0, u0, PTOSettings(max_iters=20))
    finally:
        pto.make_trial = orig
    _, obj, x0, x, u, z, v, K = seen[-1]
    k_acc = round(np.log2(100.0 / res.history[-1].step))
    Jx = obj.value(x, u)
    _, gx, gu = obj.term_values_and_gradient(x, u)
    dd = float(np.vdot(gx, z) + np.vdot(gu, v))
    steps = [100.0 * 0.5**k for k in range(k_acc + 1)]  # the trials of this search
    ref, fast = ReferenceTrial(dyn, x0, x, u, z, v, K), PlanarTrial(dyn, obj, x0, x, u, z, v, K)
    ms = 1e6
    with single_threaded_blas():
        t_ref = sum(_timeit(lambda g=g: ref(g, np.inf), n) for g in steps)
        t_fast = sum(_timeit(lambda g=g: fast(g, np.inf), n) for g in steps)
        t_early = sum(_timeit(lambda g=g: fast(g, Jx + 1e-6 * g * dd), n) for g in steps)
        early = sum(fast(g, Jx + 1e-6 * g * dd) is None for g in steps)
        lines = [
            f"One search at T = 91 (iteration 20): {len(steps)} trials up to the accepted "
            f"step 100 * 2^-{k_acc}; {early} of them rejected early by the boundary penalty.\n",
            "| trial evaluator | us per trial (mean over the search) | whole search ms |",
            "| --- | ---: | ---: |",
            f"| reference (Dynamics.project) | {t_ref / len(steps) * ms:.0f} | {t_ref * 1e3:.2f} |",
            f"| fast float rollout, no early rejection | {t_fast / len(steps) * ms:.0f} "
            f"| {t_fast * 1e3:.2f} |",
            f"| fast, with early rejection (default) | {t_early / len(steps) * ms:.0f} "
            f"| {t_early * 1e3:.2f} |",
        ]
        for G in (1, 8, 20, 51):
            gs = np.array([100.0 * 0.5**k for k in range(G)])
            alpha = x[None] + gs[:, None, None] * z[None]
            mu = u[None] + gs[:, None, None] * v[None]
            t_b = _timeit(lambda a=alpha, m=mu: batched_rollout(x0, a, m, K, 1.0, 0.1), n // 5)
            lines.append(
                f"| batched over G = {G} steps (vectorised numpy) | {t_b / G * ms:.0f} "
                f"| {t_b * 1e3:.2f} (G trials) |"
            )
    return lines


@contextlib.contextmanager
def code_before():
    """The reference path ("before" in the table): reference trials and a fresh
    ``threadpool_limits(1)`` (a library scan) in every ``plan`` and ``optimize`` call."""
    orig_pto, orig_blas = gp_pto.GPPTOSettings.pto, pto.single_threaded_blas
    gp_pto.GPPTOSettings.pto = lambda self: dataclasses.replace(
        orig_pto(self), fast_line_search=False
    )
    gp_pto.single_threaded_blas = pto.single_threaded_blas = lambda: threadpool_limits(1)
    try:
        yield
    finally:
        gp_pto.GPPTOSettings.pto = orig_pto
        gp_pto.single_threaded_blas = pto.single_threaded_blas = orig_blas


def _episode(b: float, seed: int, sigma: float):
    planner = gp_pto.GPPTOPlanner(line_search="halving")
    calls = []  # (seconds, iterations) of every call that returned steps
    orig = planner.plan

    def spy(state, belief):
        plan = orig(state, belief)
        if len(plan):
            calls.append((plan.info["plan_time"], plan.info["iterations"]))
        return plan

    planner.plan = spy
    rec = run_episode(RoverProblem(budget=b, sigma_s=sigma, seed=seed), planner, evaluate=False)
    return rec, calls


def planner_table(seeds: int, sigma: float) -> list[str]:
    """Per-call planning time of GP-PTO online, reference and fast paths, episodes alternating."""
    lines = [
        "| b | code | calls | calls at 50 iters | median ms | p90 ms | max ms | same episodes |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | --- |",
    ]
    for b in (30.0, 60.0, 100.0):
        calls: dict[str, list] = {"before": [], "after": []}
        same = True
        for seed in range(seeds):
            with code_before():
                rec_b, c_b = _episode(b, seed, sigma)
            rec_a, c_a = _episode(b, seed, sigma)
            calls["before"] += c_b
            calls["after"] += c_a
            same &= np.array_equal(rec_b.trajectory, rec_a.trajectory) and rec_b.drills == (
                rec_a.drills
            )
            same &= [o.value for o in rec_b.observations] == [o.value for o in rec_a.observations]
        for code in ("before", "after"):
            t = 1e3 * np.array([c[0] for c in calls[code]])
            n50 = sum(c[1] >= 50 for c in calls[code])
            lines.append(
                f"| {b:.0f} | {code} | {len(t)} | {n50} | {np.median(t):.1f} "
                f"| {np.quantile(t, 0.9):.1f} | {t.max():.1f} | {'yes' if same else 'NO'} |"
            )
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--obs", type=int, default=10)
    ap.add_argument("--solvers", action="store_true", help="also time every LQ backend at T=51")
    ap.add_argument("--planner", action="store_true", help="also time GP-PTO online calls")
    ap.add_argument("--seeds", type=int, default=3, help="episodes per budget (--planner)")
    ap.add_argument("--sigma", type=float, default=0.5, help="sigma_s of the episodes (--planner)")
    ap.add_argument("--only-planner", action="store_true", help="skip tables 1-3")
    args = ap.parse_args()
    print(describe_machine() + "\n")
    if args.only_planner:
        print("\n".join(planner_table(args.seeds, args.sigma)))
        return
    ms = 1e3
    print(f"50 iterations, belief with {args.obs} observations, median of {args.repeats} runs\n")
    print(
        "| T | line search | trials | total ms | gradient | descent | line search values "
        "| projection | trials/iter | final J | same iterates |"
    )
    print("| --- | --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |")
    for T in (21, 51, 91):
        for ls in ("halving", "expand", "warm"):
            med, same = run_pair(T, args.obs, ls, args.repeats)
            for f, name in ((False, "reference"), (True, "fast")):
                r = med[f]
                cells = " | ".join(f"{r[k] * ms:.1f}" for k in FIELDS)
                print(
                    f"| {T} | {ls} | {name} | {cells} | {r['trials']:.1f} | {r['value']:.3f} "
                    f"| {'yes' if same else 'NO'} |"
                )
            speed = med[False]["total"] / med[True]["total"]
            print(f"| {T} | {ls} | ratio | {speed:.2f}x | | | | | | | |")
    print()
    print("\n".join(trial_table(args.obs)))
    dyn, J, x0, u0 = problem(91, args.obs)
    x = dyn.rollout(x0, u0)
    term = J["variance"]
    # alternate two trajectories so that no call finds its forward pass cached
    xs = [x, x + 1e-3]
    flip = iter(range(10**9))
    with single_threaded_blas():
        tv = _timeit(lambda: term.value(xs[next(flip) % 2], u0), 200)
        tg = _timeit(lambda: term.value_and_gradient(xs[next(flip) % 2], u0), 200)

        def value_then_gradient():
            xi = xs[next(flip) % 2]
            term.value(xi, u0)
            term.value_and_gradient(xi, u0)

        tc = _timeit(value_then_gradient, 200)
    print(
        f"\nvariance term at T = 91: value {tv * ms:.3f} ms, value and gradient {tg * ms:.3f} ms, "
        f"value then gradient of the same plan (forward pass reused) {tc * ms:.3f} ms"
    )
    if args.solvers:
        print("\n| solver (T = 51, halving) | total ms | descent ms | final J |")
        print("| --- | ---: | ---: | ---: |")
        dyn, J, x0, u0 = problem(51, args.obs)
        for solver in available_solvers():
            s = PTOSettings(solver=solver)
            _one(dyn, J, x0, u0, s)
            rows = [_one(dyn, J, x0, u0, s)[0] for _ in range(max(1, args.repeats // 2))]
            r = {k: statistics.median(row[k] for row in rows) for k in rows[0]}
            print(
                f"| {solver} | {r['total'] * ms:.1f} | {r['descent'] * ms:.1f} | {r['value']:.6f} |"
            )
    if args.planner:
        print(f"\nGP-PTO online, sigma_s = {args.sigma}, seeds 0..{args.seeds - 1}, halving\n")
        print("\n".join(planner_table(args.seeds, args.sigma)))


if __name__ == "__main__":
    main()
