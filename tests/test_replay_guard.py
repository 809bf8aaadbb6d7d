"""Guard: every registered method replays its stored episode (b = 30, sigma_s = 0.5, seed 1).

The expected numbers in ``tests/data/replay_episodes.json`` were written by the code on main before
the refactors of issue 13 (and its sibling issues); refactors must leave every faithful method's
episode bit-identical: status, drills, trajectory and readings to 1e-12 relative. The metrics are
compared to 1e-9 relative: they are evaluated after the episode, and the one escalating Cholesky the
metrics share with the belief (issue 13's fold, documented in its commit) moved their last digits by
at most 1.6e-11 relative. Plan times are not compared.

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
RTOL = 1e-12
RTOL_METRICS = 1e-9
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
        "metrics": json.loads(json.dumps(metrics, default=float)),
    }


def _close(actual, expected, where: str, rtol: float = RTOL) -> None:
    if isinstance(expected, dict):
        assert isinstance(actual, dict) and set(actual) == set(expected), f"{where}: keys differ"
        for k in expected:
            tol = RTOL_METRICS if k == "metrics" else rtol
            _close(actual[k], expected[k], f"{where}.{k}", tol)
    elif isinstance(expected, list):
        assert isinstance(actual, list) and len(actual) == len(expected), f"{where}: length"
        for i, (a, e) in enumerate(zip(actual, expected, strict=True)):
            _close(a, e, f"{where}[{i}]", rtol)
    elif isinstance(expected, float) and not isinstance(expected, bool):
        assert math.isclose(actual, expected, rel_tol=rtol, abs_tol=1e-300), (
            f"{where}: {actual!r} != stored {expected!r}"
        )
    else:
        assert actual == expected, f"{where}: {actual!r} != stored {expected!r}"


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


def test_comparison_notices_a_last_digit_change():
    stored = _stored()["methods"]["random"]
    changed = json.loads(json.dumps(stored))
    changed["metrics"]["final_trace"] = float(np.nextafter(changed["metrics"]["final_trace"], 0))
    _close(changed, stored, "random")  # one ulp is within tolerance
    changed["metrics"]["final_trace"] *= 1 + 1e-7
    with pytest.raises(AssertionError, match="final_trace"):
        _close(changed, stored, "random")
    changed = json.loads(json.dumps(stored))
    changed["trajectory"][3][0] *= 1 + 1e-10  # positions are held to 1e-12
    with pytest.raises(AssertionError, match=r"trajectory\[3\]"):
        _close(changed, stored, "random")
    changed = json.loads(json.dumps(stored))
    changed["drills"] = changed["drills"] + [0]
    with pytest.raises(AssertionError, match="drills"):
        _close(changed, stored, "random")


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
