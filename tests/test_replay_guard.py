"""Guard: every registered method replays its stored episode (b = 30, sigma_s = 0.5, seed 1).

``tests/data/replay_episodes.json`` holds one episode per method (the paper's methods written on
an Intel Xeon, gp-pto-joint and the coverage baselines on an AMD EPYC). A
change to the code must leave every faithful method's episode as stored: what is exact on any
machine is compared exactly (status, goal reached, drill indices, the number of steps and of
observations, each observation's sensor, integer metrics such as ``n_drills``), the floats
(trajectory, readings, metrics) to :data:`RTOL` relative (and :data:`ATOL` absolute, for values
that are zero). Plan times are not compared.

Episodes are bit for bit the same on the same machine and BLAS, not across CPUs: the floats went
through OpenBLAS in iterative loops (Cholesky updates, the optimiser's descent), whose kernels round
differently by CPU and build. Measured with ``benchmarks/bench_blas_spread.py`` (every method's
episode under each OpenBLAS kernel an AMD EPYC runs, ``OPENBLAS_CORETYPE`` SkylakeX (its
default), Haswell, Zen, Sandybridge, Nehalem and Prescott, 1 and 2 threads; results in
``benchmarks/results/blas_spread.md``): the exact parts equal the stored ones in every run; the
floats differ from the stored episodes by at most 1.65e-10 relative, and between kernels on one
machine by as much. :data:`RTOL` = 1e-8 keeps a margin of about 60 over the largest of them.

A newly registered method gets its entry with ``python tests/test_replay_guard.py --add NAME``
(existing entries are never rewritten unless ``--force`` is given: a changed number is a behaviour
change, to be documented in the commit that makes it).
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from aippms_opt.planners import PLANNERS
from aippms_opt.problems import RoverProblem
from aippms_opt.simulate import run_episode

DATA = Path(__file__).resolve().parent / "data" / "replay_episodes.json"
CASE = {"budget": 30.0, "sigma_s": 0.5, "seed": 1}
RTOL = 1e-8
ATOL = 1e-12
# the registry as the package ships it, taken when the tests are collected (before any test
# registers a planner of its own)
BUILTIN = dict(PLANNERS)


def replay(method: str) -> dict:
    """The comparable part of one episode of ``method`` on :data:`CASE`."""
    record = run_episode(RoverProblem(**CASE), method)
    metrics = {k: v for k, v in record.metrics.items() if not k.startswith("plan_time")}
    return {
        "status": record.status,
        "goal_reached": record.goal_reached,
        "drills": list(record.drills),
        "trajectory": record.trajectory.tolist(),
        "readings": [o.value for o in record.observations],
        "sensors": [o.sensor for o in record.observations],
        "metrics": json.loads(json.dumps(metrics, default=float)),
    }


def _close(actual, expected, where: str) -> None:
    """Assert ``actual`` equals ``expected``: floats to :data:`RTOL`, everything else exactly.

    Lists must have the same length (the number of steps, observations, drills) and dicts the
    same keys; strings, booleans and integers (statuses, sensors, drill indices, counts) are
    compared exactly.
    """
    if isinstance(expected, dict):
        assert isinstance(actual, dict) and set(actual) == set(expected), f"{where}: keys differ"
        for k in expected:
            _close(actual[k], expected[k], f"{where}.{k}")
    elif isinstance(expected, list):
        assert isinstance(actual, list) and len(actual) == len(expected), f"{where}: length"
        for i, (a, e) in enumerate(zip(actual, expected, strict=True)):
            _close(a, e, f"{where}[{i}]")
    elif isinstance(expected, float):
        assert isinstance(actual, float) and not isinstance(actual, bool), f"{where}: type"
        assert math.isclose(actual, expected, rel_tol=RTOL, abs_tol=ATOL), (
            f"{where}: {actual!r} != stored {expected!r}"
        )
    else:
        assert type(actual) is type(expected) and actual == expected, (
            f"{where}: {actual!r} != stored {expected!r}"
        )


def _stored() -> dict:
    return json.loads(DATA.read_text())


def test_every_registered_method_has_a_stored_episode():
    missing = sorted(set(BUILTIN) - set(_stored()["methods"]))
    assert missing == [], (
        f"no stored replay for {missing}; add it: python tests/test_replay_guard.py --add NAME"
    )


@pytest.mark.parametrize("method", sorted(_stored()["methods"]))
def test_method_replays_its_stored_episode(method):
    if method not in BUILTIN:
        pytest.skip(f"{method} is not registered")
    _close(replay(method), _stored()["methods"][method], method)


def test_stored_episodes_hold_the_exact_parts():
    # every stored episode has the exact parts the guard compares, consistent with each other:
    # one observation per step, the drill's readings at the drilled steps
    for method, episode in _stored()["methods"].items():
        assert isinstance(episode["status"], str) and isinstance(episode["goal_reached"], bool)
        assert len(episode["sensors"]) == len(episode["readings"]) == len(episode["trajectory"]) - 1
        drilled = {i + 1 for i, s in enumerate(episode["sensors"]) if s == "drill"}
        assert drilled == set(episode["drills"]), method
        assert episode["metrics"]["n_drills"] == len(episode["drills"]), method


def test_comparison_tolerates_rounding_and_notices_changes():
    stored = _stored()["methods"]["gp-pto"]
    changed = json.loads(json.dumps(stored))
    changed["trajectory"][3][0] *= 1 + 1e-10  # rounding of another CPU's kernels: tolerated
    changed["metrics"]["final_trace"] = float(np.nextafter(changed["metrics"]["final_trace"], 0))
    _close(changed, stored, "gp-pto")
    for edit, match in [
        (lambda e: e["trajectory"][3].__setitem__(0, e["trajectory"][3][0] * (1 + 1e-6)),
         r"trajectory\[3\]"),
        (lambda e: e["metrics"].__setitem__("final_trace", e["metrics"]["final_trace"] * 1.001),
         "final_trace"),
        (lambda e: e["drills"].append(0), "drills"),
        (lambda e: e["drills"].__setitem__(0, e["drills"][0] + 1), r"drills\[0\]"),
        (lambda e: e["sensors"].__setitem__(0, "drill"), r"sensors\[0\]"),
        (lambda e: e.__setitem__("status", "budget_exhausted"), "status"),
        (lambda e: e["trajectory"].pop(), "trajectory: length"),
        (lambda e: e["metrics"].__setitem__("n_drills", float(e["metrics"]["n_drills"])),
         "n_drills"),
    ]:  # fmt: skip
        changed = json.loads(json.dumps(stored))
        edit(changed)
        with pytest.raises(AssertionError, match=match):
            _close(changed, stored, "gp-pto")


def main(argv: list[str]) -> int:
    import argparse

    parser = argparse.ArgumentParser(description="add stored replays of registered methods")
    parser.add_argument("--add", nargs="*", default=None, help="methods (default: the missing)")
    parser.add_argument("--force", action="store_true", help="rewrite existing entries")
    args = parser.parse_args(argv)
    data = _stored() if DATA.exists() else {"case": CASE, "methods": {}}
    names = args.add or sorted(set(PLANNERS) - set(data["methods"]))
    for name in names:
        if name in data["methods"] and not args.force:
            print(f"{name}: stored already (pass --force to rewrite)")
            continue
        data["methods"][name] = replay(name)
        print(f"{name}: stored")
    DATA.write_text(json.dumps(data, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
