"""How far the replay guard's episodes move when the BLAS kernels change.

Every registered method's episode of ``tests/test_replay_guard.py`` (b = 30, sigma_s = 0.5,
seed 1) is run in a fresh process under each OpenBLAS kernel selection this machine can execute
(``OPENBLAS_CORETYPE``) and thread count (``OPENBLAS_NUM_THREADS`` 1 and 2). numpy and scipy each
load their own bundled OpenBLAS; the environment variables reach both, and the table reports the
kernel each library actually loaded (from ``threadpoolctl``). For every run it reports whether
the exact parts (status, drills, step and observation counts, sensors) equal the stored episode,
and the largest relative and absolute deviation of the floats (trajectory, readings, metrics)
from the stored episode (written on an Intel Xeon) and from this machine's default run.

With ``--tests`` it runs test files instead, one pytest process per kernel and thread count
(by default the numeric files, :data:`NUMERIC_TESTS`; ``--tests tests`` is the whole suite), and
tabulates the kernels loaded, the counts pytest reports and the tests that failed.

Run::

    .venv/bin/python benchmarks/bench_blas_spread.py            # all kernels, 1 and 2 threads
    .venv/bin/python benchmarks/bench_blas_spread.py --quick    # default and one other kernel
    .venv/bin/python benchmarks/bench_blas_spread.py --tests --coretypes default,Haswell
    .venv/bin/python benchmarks/bench_blas_spread.py --tests tests \
        --coretypes Sandybridge --threads 1

(``default`` is OpenBLAS's own choice for this CPU: the variable unset.)
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import subprocess
import sys
import time
from pathlib import Path

from machine import describe_machine

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data" / "replay_episodes.json"
CORETYPES = ("", "Haswell", "Zen", "SkylakeX", "Sandybridge", "Nehalem", "Prescott")
EXACT = ("status", "goal_reached", "drills", "sensors", "n_steps", "n_observations")
#: The test files whose numbers go through BLAS: GP algebra, kernels, objectives, optimiser,
#: solvers, sensor selection, the GP-PTO planners, the replay guard and the simulator.
NUMERIC_TESTS = tuple(
    f"tests/test_{name}.py"
    for name in (
        "gp", "kernels", "kernels_hyper", "gp_objective", "gp_objective_cache", "gp_integrated",
        "optim_constrained", "optim_dynamics", "optim_linesearch", "optim_objectives",
        "optim_pto", "optim_warm_start", "quasi_newton", "quasi_newton_sqp",
        "solvers_constrained", "solvers_oracles", "solvers_problem", "solvers_registry",
        "solvers_user_backend", "sensing", "sensing_auto", "gp_pto", "gp_pto_extra_terms",
        "gp_pto_horizon", "gp_pto_payment", "gp_pto_selection", "pipeline", "replay_guard",
        "simulate",
    )
)  # fmt: skip


def _loaded_kernels() -> list[str]:
    """``"numpy: Haswell, 1 threads"``: the kernel of every BLAS numpy and scipy loaded."""
    import numpy  # noqa: F401  (load the libraries threadpoolctl is to report)
    import scipy.linalg  # noqa: F401
    import threadpoolctl

    return [
        f"{Path(i['filepath']).parent.name.split('.')[0]}: {i.get('architecture')}, "
        f"{i['num_threads']} threads"
        for i in threadpoolctl.threadpool_info()
        if i["user_api"] == "blas"
    ]


def _worker() -> None:
    """Print the replays of every stored method and the loaded BLAS kernels as JSON."""
    sys.path.insert(0, str(ROOT / "tests"))
    from test_replay_guard import replay

    methods = sorted(json.loads(DATA.read_text())["methods"])
    out = {"episodes": {m: replay(m) for m in methods}}
    out["blas"] = _loaded_kernels()
    print(json.dumps(out))


def _env(coretype: str, threads: int) -> dict[str, str]:
    """This process's environment with the kernel (``""``: OpenBLAS's choice) and threads."""
    env = dict(os.environ, OPENBLAS_NUM_THREADS=str(threads))
    env.pop("OPENBLAS_CORETYPE", None)
    if coretype:
        env["OPENBLAS_CORETYPE"] = coretype
    return env


def _run(coretype: str, threads: int) -> dict:
    proc = subprocess.run(
        [sys.executable, __file__, "--worker"],
        env=_env(coretype, threads),
        capture_output=True,
        text=True,
    )
    if proc.returncode != 0:  # e.g. SIGILL: a kernel for instructions this CPU lacks
        return {"failed": f"exit {proc.returncode}"}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _floats(episode: dict) -> list[float]:
    metrics = [
        x
        for _, v in sorted(episode["metrics"].items())
        if isinstance(v, (float, list)) and not isinstance(v, bool)
        for x in _flatten(v)
    ]
    return [*_flatten(episode["trajectory"]), *episode["readings"], *metrics]


def _flatten(value) -> list[float]:
    if isinstance(value, list):
        return [x for item in value for x in _flatten(item)]
    return [float(value)]


def _exact(episode: dict, keys: tuple[str, ...] = EXACT) -> tuple:
    derived = {
        "n_steps": len(episode["trajectory"]),
        "n_observations": len(episode["readings"]),
    }
    return tuple(episode[k] if k in episode else derived[k] for k in keys)


def _same_exact_parts(actual: dict, expected: dict) -> bool:
    """The exact parts both episodes hold are equal (a run saved without ``sensors`` skips it)."""
    keys = tuple(k for k in EXACT if k.startswith("n_") or (k in actual and k in expected))
    return _exact(actual, keys) == _exact(expected, keys)


def _deviation(actual: dict, expected: dict) -> tuple[float, float]:
    """Largest relative and absolute deviation of the floats of two episodes."""
    rel = ab = 0.0
    for a, e in zip(_floats(actual), _floats(expected), strict=True):
        if math.isnan(e) and math.isnan(a):
            continue
        d = abs(a - e)
        ab = max(ab, d)
        if e != 0.0:
            rel = max(rel, d / abs(e))
        elif d != 0.0:
            rel = math.inf
    return rel, ab


def _table(results: dict, failed: list, stored: dict) -> list[str]:
    """Markdown rows, one per kernel selection (the largest figures over its thread counts),
    against the stored episodes and the first (default) run."""
    lines = [
        "| OPENBLAS_CORETYPE | threads | kernels loaded (numpy; scipy) | exact parts as stored | "
        "max rel. dev. from stored | max abs. dev. from stored | max rel. dev. from default run |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    base = next(iter(results.values()))["episodes"]
    worst = {"stored": 0.0, "default": 0.0}
    rows: dict[str, dict] = {}
    for (coretype, threads), run in results.items():
        eps = run["episodes"]
        vs_stored = [_deviation(eps[m], stored[m]) for m in stored]
        kernels = sorted(b.split(",")[0] for b in run["blas"])
        row = rows.setdefault(
            coretype, {"threads": [], "kernels": kernels, "exact": True, "rel": 0.0, "abs": 0.0}
        )
        row["threads"].append(str(threads))
        row["exact"] &= all(_same_exact_parts(eps[m], stored[m]) for m in stored)
        row["rel"] = max(row["rel"], *(r for r, _ in vs_stored))
        row["abs"] = max(row["abs"], *(a for _, a in vs_stored))
        row["default"] = max(
            row.get("default", 0.0), *(_deviation(eps[m], base[m])[0] for m in stored)
        )
        worst["stored"] = max(worst["stored"], row["rel"])
        worst["default"] = max(worst["default"], row["default"])
    for coretype, row in rows.items():
        lines.append(
            f"| {coretype or '(default)'} | {', '.join(row['threads'])} | "
            f"{'; '.join(row['kernels'])} | {'yes' if row['exact'] else 'NO'} | "
            f"{row['rel']:.2e} | {row['abs']:.2e} | {row['default']:.2e} |"
        )
    for coretype, threads, why in failed:
        lines.append(f"| {coretype} | {threads} | cannot run here ({why}) | | | | |")
    by_method = [
        f"{m} {max(_deviation(r['episodes'][m], stored[m])[0] for r in results.values()):.1e}"
        for m in stored
    ]
    lines += ["", "Largest relative deviation from the stored episode by method: "]
    lines[-1] += ", ".join(by_method) + "."
    lines += [
        "",
        f"Over all runs: {worst['stored']:.2e} from the stored (Intel) episodes, "
        f"{worst['default']:.2e} between kernels on this machine.",
    ]
    return lines


def _run_tests(coretype: str, threads: int, files: list[str], timeout: float) -> dict:
    """One pytest process on ``files`` under a kernel and thread count: the kernels it loads,
    pytest's counts (``{"passed": 650, "failed": 0, ...}``), the failed test ids, the seconds."""
    env = _env(coretype, threads)
    probe = subprocess.run(
        [sys.executable, __file__, "--kernels"], env=env, capture_output=True, text=True
    )
    if probe.returncode != 0:  # e.g. SIGILL: a kernel for instructions this CPU lacks
        return {"failed_to_start": f"exit {probe.returncode}"}
    start = time.perf_counter()
    try:
        proc = subprocess.run(
            [sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "-rfE", *files],
            env=env,
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=timeout,
        )
    except subprocess.TimeoutExpired:
        return {"failed_to_start": f"timed out after {timeout:.0f} s"}
    lines = proc.stdout.strip().splitlines()
    summary = lines[-1] if lines else ""
    return {
        "blas": json.loads(probe.stdout),
        "counts": {k: int(n) for n, k in re.findall(r"(\d+) (\w+)", summary)},
        "failures": [line.split()[1] for line in lines if line.startswith(("FAILED", "ERROR"))],
        "seconds": time.perf_counter() - start,
        "returncode": proc.returncode,
    }


def _tests_table(runs: dict) -> list[str]:
    """Markdown rows, one per kernel and thread count."""
    lines = [
        "| OPENBLAS_CORETYPE | threads | kernels loaded (numpy; scipy) | result | failed | s |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for (coretype, threads), run in runs.items():
        name = coretype or "(default)"
        if "failed_to_start" in run:
            lines.append(f"| {name} | {threads} | cannot run here ({run['failed_to_start']}) |||")
            continue
        kernels = "; ".join(sorted(b.split(",")[0] for b in run["blas"]))
        counts = ", ".join(f"{n} {k}" for k, n in run["counts"].items())
        failed = ", ".join(run["failures"]) or "none"
        lines.append(
            f"| {name} | {threads} | {kernels} | {counts} | {failed} | {run['seconds']:.0f} |"
        )
    return lines


def _settings(args: argparse.Namespace) -> list[tuple[str, int]]:
    """The (kernel, threads) pairs asked for, the default kernel as ``""``."""
    if args.coretypes:
        names = [c.strip() for c in args.coretypes.split(",") if c.strip()]
        coretypes = ["" if c == "default" else c for c in names]
    else:
        coretypes = list(CORETYPES)
    threads = [int(n) for n in args.threads.split(",")]
    return [(c, n) for c in coretypes for n in threads]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument(
        "--tests",
        nargs="*",
        metavar="PATH",
        help="run these test files or folders (none given: the numeric files) per setting",
    )
    parser.add_argument("--coretypes", help="comma-separated kernels ('default': unset)")
    parser.add_argument("--threads", default="1,2", help="comma-separated thread counts")
    parser.add_argument("--timeout", type=float, default=3600.0, help="seconds per test run")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--kernels", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--save", help="also write every run's episodes to this JSON file")
    parser.add_argument("--load", help="tabulate the runs of a --save file instead of running")
    args = parser.parse_args()
    if args.worker:
        _worker()
        return
    if args.kernels:
        print(json.dumps(_loaded_kernels()))
        return
    command = " ".join(["benchmarks/bench_blas_spread.py", *sys.argv[1:]])
    if args.tests is not None:
        files = args.tests or list(NUMERIC_TESTS)
        runs = {}
        for coretype, threads in _settings(args):
            print(f"OPENBLAS_CORETYPE={coretype} threads={threads}", file=sys.stderr, flush=True)
            runs[coretype, threads] = _run_tests(coretype, threads, files, args.timeout)
        print("# The test suite under other BLAS kernels\n")
        print(describe_machine() + "\n")
        print(f"Command: `.venv/bin/python {command}`\n")
        print("\n".join(_tests_table(runs)))
        return
    stored = json.loads(DATA.read_text())["methods"]
    results, failed = {}, []
    if args.load:
        saved = json.loads(Path(args.load).read_text())
        machine = saved.pop("machine", None) or (
            describe_machine() + " (the machine tabulating: the file does not say where it ran)"
        )
        for key, run in saved.items():
            coretype, threads = key.split("|")
            results[coretype, int(threads)] = run
    else:
        machine = describe_machine()
        runs = [("", 1), ("Sandybridge", 1)] if args.quick else _settings(args)
        for coretype, threads in runs:
            print(f"OPENBLAS_CORETYPE={coretype} threads={threads}", file=sys.stderr, flush=True)
            run = _run(coretype, threads)
            if "failed" in run:
                failed.append((coretype, threads, run["failed"]))
            else:
                results[coretype, threads] = run
        if args.save:
            out = {f"{c}|{t}": r for (c, t), r in results.items()}
            Path(args.save).write_text(json.dumps({**out, "machine": machine}))
    print("# BLAS kernels and the replay guard\n")
    print(machine + "\n")
    print(f"Command: `.venv/bin/python {command}`\n")
    print("\n".join(_table(results, failed, stored)))


if __name__ == "__main__":
    main()
