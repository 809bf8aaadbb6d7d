"""The record validator on real records: every method's episode passes ``check_record``, and the
meaning checks (positions, drills, domain, speed, goal, budget) cost little next to the schema
checks.

Records of every registered paper method on b = 30 and b = 100 worlds (sigma_s = 0.5; GP-PTO with
``max_iters = 10`` so the episodes are quick), on the unit square, on a 400 m x 300 m rectangle
and round a disc. Then ``check_record`` of the code before the meaning checks (loaded from
``git show REV:aippms_opt/record.py``) and of the current code are timed interleaved, 7 repeats
of 200 checks of each record, median per check.

Run::

    .venv/bin/python benchmarks/bench_record_check.py    # before = 61d66dc, the last commit
                                                         # without the meaning checks
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from machine import describe_machine

from aippms_opt.planners import BUILTIN_PLANNERS
from aippms_opt.problems import Disc, RoverProblem
from aippms_opt.record import check_record
from aippms_opt.simulate import run_episode

#: every built-in method but the coverage baselines
METHODS = tuple(m for m in BUILTIN_PLANNERS if m not in ("lawnmower", "spiral"))
FAST = {
    "gp-pto": {"max_iters": 10},
    "gp-pto-offline": {"max_iters": 10},
    "gp-pto-joint": {"max_iters": 10},
    "mcts-dpw": {"n_iterations": 50},
}


def worlds() -> dict[str, RoverProblem]:
    return {
        "unit b30": RoverProblem(budget=30, sigma_s=0.5, seed=1),
        "unit b100": RoverProblem(budget=100, sigma_s=0.5, seed=2),
        "metres b30": RoverProblem(
            budget=30,
            sigma_s=0.5,
            seed=1,
            bounds=((0, 400), (0, 300)),
            start=(10, 10),
            goal=(390, 290),
            max_speed=40.0,
        ),
        "disc b30": RoverProblem(
            budget=30, sigma_s=0.5, seed=1, obstacles=(Disc((0.5, 0.5), 0.15),)
        ),
    }


def old_checker(rev: str):
    source = subprocess.run(
        ["git", "show", f"{rev}:aippms_opt/record.py"], capture_output=True, text=True, check=True
    ).stdout
    path = Path(tempfile.mkdtemp()) / "record_old.py"
    path.write_text(source)
    spec = importlib.util.spec_from_file_location("record_old", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules["record_old"] = module
    spec.loader.exec_module(module)
    return module.check_record


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rev", default="61d66dc")
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--number", type=int, default=200)
    args = parser.parse_args()
    print(describe_machine() + "\n")
    records = []
    for wname, problem in worlds().items():
        for m in METHODS:
            rec = run_episode(problem, m, planner_settings=FAST.get(m, {}))
            data = json.loads(json.dumps(rec.to_dict()))
            check_record(data)  # raises if a real record fails the checks
            records.append(data)
            print(f"{wname:11s} {m:15s} {rec.status:12s} passes ({len(rec.observations)} readings)")
    old = old_checker(args.rev)
    times: dict[str, list[float]] = {"before": [], "after": []}
    for _ in range(args.repeats):
        for label, fn in (("before", old), ("after", check_record)):
            t0 = time.perf_counter()
            for _ in range(args.number):
                for d in records:
                    fn(d)
            times[label].append((time.perf_counter() - t0) / (args.number * len(records)))
    before, after = (statistics.median(times[k]) for k in ("before", "after"))
    print(
        f"check_record per record (median of {args.repeats} x {args.number} x {len(records)}): "
        f"before {before * 1e6:.0f} us, after {after * 1e6:.0f} us, ratio {after / before:.2f}"
    )


if __name__ == "__main__":
    main()
