"""How far the replay guard's episodes move when the BLAS kernels change.

Every registered method's episode of ``tests/test_replay_guard.py`` (b = 30, sigma_s = 0.5,
seed 1) is run in a fresh process under each OpenBLAS kernel selection this machine can execute
(``OPENBLAS_CORETYPE``) and thread count (``OPENBLAS_NUM_THREADS`` 1 and 2). numpy and scipy each
load their own bundled OpenBLAS; the environment variables reach both, and the table reports the
kernel each library actually loaded (from ``threadpoolctl``). For every run it reports whether
the exact parts (status, drills, step and observation counts, sensors) equal the stored episode,
and the largest relative and absolute deviation of the floats (trajectory, readings, metrics)
from the stored episode (written on an Intel Xeon) and from this machine's default run.

Run::

    .venv/bin/python benchmarks/bench_blas_spread.py            # all kernels, 1 and 2 threads
    .venv/bin/python benchmarks/bench_blas_spread.py --quick    # default and one other kernel
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
from pathlib import Path

from machine import describe_machine

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data" / "replay_episodes.json"
CORETYPES = ("", "Haswell", "Zen", "SkylakeX", "Sandybridge", "Nehalem", "Prescott")
EXACT = ("status", "goal_reached", "drills", "sensors", "n_steps", "n_observations")


def _worker() -> None:
    """Print the replays of every stored method and the loaded BLAS kernels as JSON."""
    import threadpoolctl

    sys.path.insert(0, str(ROOT / "tests"))
    from test_replay_guard import replay

    methods = sorted(json.loads(DATA.read_text())["methods"])
    out = {"episodes": {m: replay(m) for m in methods}}
    out["blas"] = [
        f"{Path(i['filepath']).parent.name.split('.')[0]}: {i.get('architecture')}, "
        f"{i['num_threads']} threads"
        for i in threadpoolctl.threadpool_info()
        if i["user_api"] == "blas"
    ]
    print(json.dumps(out))


def _run(coretype: str, threads: int) -> dict:
    env = dict(os.environ, OPENBLAS_NUM_THREADS=str(threads))
    env.pop("OPENBLAS_CORETYPE", None)
    if coretype:
        env["OPENBLAS_CORETYPE"] = coretype
    proc = subprocess.run(
        [sys.executable, __file__, "--worker"], env=env, capture_output=True, text=True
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


def _exact(episode: dict) -> tuple:
    derived = {
        "n_steps": len(episode["trajectory"]),
        "n_observations": len(episode["readings"]),
    }
    return tuple(episode.get(k, derived.get(k)) for k in EXACT)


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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--save", help="also write every run's episodes to this JSON file")
    args = parser.parse_args()
    if args.worker:
        _worker()
        return
    stored = json.loads(DATA.read_text())["methods"]
    runs = (
        [("", 1), ("Sandybridge", 1)] if args.quick else [(c, t) for c in CORETYPES for t in (1, 2)]
    )
    print("# BLAS kernels and the replay guard\n")
    print(describe_machine())
    print(
        "\nCommand: `.venv/bin/python benchmarks/bench_blas_spread.py"
        + (" --quick`" if args.quick else "`")
        + "\n"
    )
    print(
        "| OPENBLAS_CORETYPE | threads | kernels loaded | exact parts as stored | max rel. dev. "
        "from stored | max abs. dev. from stored | max rel. dev. from default run |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- |")
    results = {}
    worst = {"stored": 0.0, "default": 0.0}
    for coretype, threads in runs:
        run = _run(coretype, threads)
        if "failed" in run:
            print(f"| {coretype} | {threads} | cannot run here ({run['failed']}) | | | | |")
            continue
        results[coretype, threads] = run
        eps = run["episodes"]
        base = results[runs[0]]["episodes"]
        exact = all(_exact(eps[m]) == _exact(stored[m]) for m in stored)
        vs_stored = [_deviation(eps[m], stored[m]) for m in stored]
        vs_default = [_deviation(eps[m], base[m])[0] for m in stored]
        rel = max(r for r, _ in vs_stored)
        ab = max(a for _, a in vs_stored)
        worst["stored"] = max(worst["stored"], rel)
        worst["default"] = max(worst["default"], max(vs_default))
        print(
            f"| {coretype or '(default)'} | {threads} | "
            f"{'; '.join(results[coretype, threads]['blas'])} | {'yes' if exact else 'NO'} | "
            f"{rel:.2e} | {ab:.2e} | {max(vs_default):.2e} |",
            flush=True,
        )
    if args.save:
        Path(args.save).write_text(json.dumps({f"{c}|{t}": r for (c, t), r in results.items()}))
    per_method = {
        m: max(_deviation(r["episodes"][m], stored[m])[0] for r in results.values()) for m in stored
    }
    print("\nLargest relative deviation from the stored episode, by method, over all runs:\n")
    print("| method | max rel. dev. |")
    print("| --- | --- |")
    for m, v in per_method.items():
        print(f"| {m} | {v:.2e} |")
    print(
        f"\nOver all runs: {worst['stored']:.2e} from the stored (Intel) episodes, "
        f"{worst['default']:.2e} between kernels on this machine."
    )


if __name__ == "__main__":
    main()
