"""Time every LQ backend on GP-PTO descent problems and print Markdown tables.

The problems have the shape the optimiser solves every iteration (docs/method.md §3): n = m = 2,
A_t = I, B_t = h I (h = 1), Q_t = R_t = I, z0 = 0, random gradients q_t = a_t, r_t = b_t. For each
horizon a sequence of problems with the same A, B, Q, R and fresh gradients is solved, as in the
optimiser's loop; every backend is warmed up once (setup and caches built), then the backends are
interleaved call by call so that load from other processes on the shared cores hits all of them
alike. Times are medians per call of ``solve_lq`` (problem construction excluded and reported
separately); ratios are medians of paired ratios to a Riccati solve of the same problem timed just
before; agreement is the largest deviation of (z, v) from the first backend of the table relative
to max(1, |reference|).

Usage::

    .venv/bin/python benchmarks/bench_solvers.py [--reps 200] \\
        [--output benchmarks/results/solvers.md]
"""

from __future__ import annotations

import argparse
import sys
import time
from importlib import metadata

import numpy as np
from machine import describe_machine
from threadpoolctl import threadpool_limits

from aippms_opt.solvers import LQProblem, available_solvers, descent_problem, solve_lq
from aippms_opt.solvers import riccati as riccati_module

HORIZONS = (21, 51, 91, 500)
H_STEP = 1.0
V_BOX = 0.1  # the rover's |u| <= 0.1 as a box on the direction, for the bounded table


NOTES = """
Notes:
- The whole measurement is repeated `--rounds` times; each cell keeps the best round (other
  processes on the shared cores can only add time).
- Each cell is the median time of one `solve_lq` call over the run's problems, in microseconds, and
  in brackets the median of the paired ratios to a Riccati solve of the same problem timed in the
  same round (for the bounded table, of the same gradients without bounds). In a round each call
  follows a call of another backend. The cores are shared, so absolute times move between runs;
  the paired ratios much less.
- `riccati` finds the gains of (A, B, Q, R) in its content-keyed cache, as in the optimiser's loop
  where only the gradients change; `riccati (no gain cache)` clears the cache before every call, so
  it pays the full backward sweep (this is also the cost of `riccati_gains`).
- The QP backends reuse their setup (same shape) and get the gains from the Riccati cache. cvxpy
  spends about 2 ms per call in its own parameter application and result unpacking, whatever the
  inner solver (Clarabel here).
- Deviation: max |(z, v) - reference| / max(1, |reference|) over all problems and horizons. With
  bounds Clarabel, an interior-point method, stops just inside active bounds: its objective agrees
  to about 1e-11 relative, the controls to about 1e-5 at worst.
"""


def _problems(T: int, count: int, rng: np.random.Generator, box: float | None) -> list[LQProblem]:
    eye = np.broadcast_to(np.eye(2), (T, 2, 2))
    out = []
    for _ in range(count):
        a = rng.standard_normal((T + 1, 2))
        a[-1] *= 100.0  # the terminal term Q_f = 1000 I dominates the gradient at x_T
        b = 0.1 * rng.standard_normal((T, 2))
        bounds = (
            {} if box is None else {"v_min": np.full((T, 2), -box), "v_max": np.full((T, 2), box)}
        )
        out.append(descent_problem(a, b, eye, H_STEP * eye, **bounds))
    return out


def _timed(problem: LQProblem, name: str) -> tuple[float, object]:
    if name == "riccati (no gain cache)":
        riccati_module._cache.clear()
        name = "riccati"
    t0 = time.perf_counter()
    sol = solve_lq(problem, solver=name)
    return time.perf_counter() - t0, sol


def _agreement(sol, ref) -> float:
    scale = max(1.0, float(np.abs(ref.z).max()), float(np.abs(ref.v).max()))
    return max(float(np.abs(sol.z - ref.z).max()), float(np.abs(sol.v - ref.v).max())) / scale


def run(T: int, reps: int, names: list[str], box: float | None, seed: int) -> dict[str, dict]:
    """Median time and median paired ratio to Riccati per backend.

    Each round times Riccati first (on the problem, or on its unbounded twin when there are bounds)
    and then every backend once, so that each call follows a call of another backend.
    """
    problems = _problems(T, reps, np.random.default_rng(seed), box)
    twins = problems if box is None else _problems(T, reps, np.random.default_rng(seed), None)
    ref = "riccati" if box is None else "riccati (unbounded twin)"
    _timed(twins[0], "riccati")
    for name in names:  # warm-up: setups, caches, imports
        _timed(problems[0], name)
    times = {name: [] for name in [ref, *names]}
    ratios = {name: [] for name in [ref, *names]}
    worst = {name: 0.0 for name in [ref, *names]}
    for p, twin in zip(problems, twins, strict=True):
        t_ref, ref_sol = _timed(twin, "riccati")
        times[ref].append(t_ref)
        ratios[ref].append(1.0)
        sols = {}
        for name in names:
            dt, sols[name] = _timed(p, name)
            times[name].append(dt)
            ratios[name].append(dt / t_ref)
        agree_with = ref_sol if box is None else sols[names[0]]
        for name in names:
            worst[name] = max(worst[name], _agreement(sols[name], agree_with))
    return {
        name: {
            "median": float(np.median(times[name])),
            "ratio": float(np.median(ratios[name])),
            "agree": worst[name] if name != ref or box is None else float("nan"),
        }
        for name in times
    }


def best_of(rounds: list[dict[str, dict]]) -> dict[str, dict]:
    """Per backend, the smallest median time and paired ratio over rounds (load only adds)."""
    out = {}
    for name in rounds[0]:
        cells = [r[name] for r in rounds]
        out[name] = {
            "median": min(c["median"] for c in cells),
            "ratio": min(c["ratio"] for c in cells),
            "agree": max(c["agree"] for c in cells),
        }
    return out


def _construction_time(T: int, reps: int, rng: np.random.Generator) -> float:
    eye = np.broadcast_to(np.eye(2), (T, 2, 2))
    a, b = rng.standard_normal((T + 1, 2)), rng.standard_normal((T, 2))
    t0 = time.perf_counter()
    for _ in range(reps):
        descent_problem(a, b, eye, eye)
    return (time.perf_counter() - t0) / reps


def _fmt_us(seconds: float) -> str:
    us = seconds * 1e6
    return f"{us:,.0f}" if us >= 100 else f"{us:.1f}"


def table(results: dict[int, dict[str, dict]], ratio_to: str, agree_with: str) -> str:
    horizons = list(results)
    names = list(results[horizons[0]])
    head = "| backend | " + " | ".join(f"T = {T}: us (x {ratio_to})" for T in horizons)
    lines = [
        head + f" | max rel. deviation from {agree_with} |",
        "|" + " --- |" * (len(horizons) + 2),
    ]
    for name in names:
        cells = []
        for T in horizons:
            cell = results[T][name]
            cells.append(f"{_fmt_us(cell['median'])} ({cell['ratio']:.1f}x)")
        agree = max(results[T][name]["agree"] for T in horizons)
        shown = "n/a" if np.isnan(agree) else f"{agree:.1e}"
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {shown} |")
    return "\n".join(lines)


def _machine() -> str:
    pkgs = ("osqp", "clarabel", "cvxpy", "casadi")
    versions = ", ".join(f"{p} {metadata.version(p)}" for p in pkgs)
    return f"{describe_machine()} BLAS single-threaded in the timings; {versions}"


def main(argv: list[str] | None = None) -> str:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=200, help="problems per horizon (default 200)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--rounds", type=int, default=3, help="repeat and keep the best (default 3)"
    )
    parser.add_argument("--output", help="also write the report (Markdown) to this file")
    args = parser.parse_args(argv)
    qp_backends = [n for n in available_solvers() if n != "riccati"]
    names = ["riccati (no gain cache)", *qp_backends]
    out = []
    with threadpool_limits(1):
        res = {}
        for T in HORIZONS:
            reps = args.reps if T < 500 else max(20, args.reps // 4)
            res[T] = best_of([run(T, reps, names, None, args.seed) for _ in range(args.rounds)])
        out.append("### Unconstrained descent problems (median time per `solve_lq` call)\n")
        out.append(table(res, "riccati", "riccati"))
        rng = np.random.default_rng(args.seed)
        cons = ", ".join(
            f"T = {T}: {_fmt_us(_construction_time(T, 200, rng))} us" for T in HORIZONS
        )
        out.append(f"\n`descent_problem` construction (validation included): {cons}.\n")
        bounded = {}
        for T in (21, 91):
            reps = max(20, args.reps // 4)
            rounds = [run(T, reps, qp_backends, V_BOX, args.seed) for _ in range(args.rounds)]
            bounded[T] = best_of(rounds)
        out.append(
            f"### Box-bounded descent problems (|v| <= {V_BOX}); Riccati cannot solve these\n"
        )
        out.append(table(bounded, "riccati", qp_backends[0]))
    out.append(NOTES)
    report = "\n".join(out)
    print(report)
    if args.output:
        header = (
            "# LQ solver backends: timing and agreement\n\n"
            f"Command (from the repository root): `.venv/bin/python {' '.join(sys.argv)}`\n\n"
            f"{_machine()}; {time.strftime('%Y-%m-%d')}.\n\n"
        )
        with open(args.output, "w") as fh:
            fh.write(header + report + "\n")
    return report


if __name__ == "__main__":
    main()
