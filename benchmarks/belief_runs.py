"""Episodes for benchmarks/results/belief.md: the learned belief on the paper's cases, on worlds the
prior does not know, and on a map in metres against the same map rescaled.

Usage::

    python benchmarks/belief_runs.py paper   OUT --seeds 101-105 [--methods a,b]
    python benchmarks/belief_runs.py unknown OUT --seeds 101-105 [--methods a,b]
    python benchmarks/belief_runs.py units   OUT --seeds 101-103 [--methods a,b]

Every run is one JSON line in ``OUT/<part>.jsonl`` (method, case, seed, belief, metrics and the
belief's learned length scale after half the budget); finished runs are skipped on a rerun. The
same seeds are used for every method and belief (paired). ``gp-pto-joint-offline`` is
``gp-pto-joint`` planned once before the mission (``gp-pto-offline`` with gp-pto-joint's settings).
Summaries: ``python benchmarks/belief_summary.py OUT``.
"""

from __future__ import annotations

import argparse
import json
import time
import warnings
from dataclasses import fields, replace
from pathlib import Path

import numpy as np
from machine import describe_machine

from aippms_opt.belief import LEGACY_KEYS, BeliefSettings
from aippms_opt.experiments.spec import PAPER_METHODS
from aippms_opt.metrics import belief_metrics
from aippms_opt.planners.gp_pto import GPPTOJointPlanner
from aippms_opt.planners.gp_pto_settings import GPPTOSettings
from aippms_opt.problems import BENCHMARK_CASES, UNKNOWN_CASES, RoverProblem
from aippms_opt.problems.fields import _jacksboro_elevation
from aippms_opt.simulate import run_episode

METHODS = (*PAPER_METHODS, "gp-pto-joint")
#: Methods of this script that are a registered planner with other settings: gp-pto-joint
#: planned once before the mission, with its own settings (every field that differs from
#: GP-PTO's defaults) and ten times its cold-start evaluation budget for that one plan (under
#: descent="lbfgs" the budget is evaluations; the iteration cap is set to it).
_JOINT = GPPTOJointPlanner.default_settings
_JOINT_OWN = {
    f.name: getattr(_JOINT, f.name)
    for f in fields(GPPTOSettings)
    if getattr(_JOINT, f.name) != getattr(GPPTOSettings(), f.name)
}
ALIASES = {
    "gp-pto-joint-offline": (
        "gp-pto-offline",
        {
            **_JOINT_OWN,
            "first_evals": 10 * _JOINT.first_evals,
        },
    ),
}
LEARN = BeliefSettings(hyperparameters="learn", mean="constant")
BELIEFS = {"fixed": BeliefSettings(), "learn": LEARN}


def _seeds(text: str) -> list[int]:
    lo, _, hi = text.partition("-")
    return list(range(int(lo), int(hi or lo) + 1))


def _half_budget_length_scale(record) -> float | None:
    """The belief's length scale at the first planning call with half the budget spent."""
    spent = {0: 0.0}
    for i, o in enumerate(record.observations):
        spent[i + 1] = o.budget_spent
    for e in record.hyperparameters:
        if spent.get(e["n_obs"], 0.0) >= 0.5 * record.budget:
            ls = e["length_scale"]
            return float(np.mean(ls)) if isinstance(ls, list) else float(ls)
    return None


def learned_metrics(record) -> dict[str, float]:
    """Final RMSE and variance reduction under the constant-mean GP learned from all the run's
    readings (:func:`~aippms_opt.metrics.belief_metrics` with ``LEARN``), whatever belief the run
    planned with: one evaluator for every run, so the places read are compared, not the models."""
    settings = {
        k: v
        for k, v in record.settings.items()
        if k not in LEGACY_KEYS and not k.startswith("belief_")
    }
    view = replace(record, settings={**settings, **LEARN.to_options()})
    out = belief_metrics(view)
    return {
        "learned_final_rmse": out["belief_final_rmse"],
        "learned_variance_reduction": out["belief_variance_reduction"],
    }


def _row(record, part, case, seed, belief, **extra) -> dict:
    m = record.metrics
    return {
        "part": part,
        "method": record.method,
        "case": case,
        "seed": seed,
        "belief": belief,
        "status": record.status,
        "final_rmse": m["final_rmse"],
        "variance_reduction": m["variance_reduction"],
        "belief_final_rmse": m.get("belief_final_rmse"),
        "belief_variance_reduction": m.get("belief_variance_reduction"),
        **learned_metrics(record),
        "n_drills": m["n_drills"],
        "half_budget_length_scale": _half_budget_length_scale(record),
        "final_length_scale": record.hyperparameters[-1]["length_scale"]
        if record.hyperparameters
        else None,
        "wall_time": record.wall_time,
        "trajectory": record.trajectory.tolist(),
        **extra,
    }


def _runs(methods: list[str], beliefs: list[str]) -> list[tuple[str, str]]:
    """(method, belief) pairs: ``method:belief`` as given, a bare method with every belief."""
    out = []
    for m in methods:
        if ":" in m:
            out.append(tuple(m.split(":", 1)))
        else:
            out.extend((m, b) for b in beliefs)
    return out


def _jobs(part: str, seeds: list[int], methods: list[str], out: Path, beliefs=("fixed", "learn")):
    if part == "paper":
        for seed in seeds:  # seeds outermost: a stopped run leaves every case paired
            for case in BENCHMARK_CASES:
                for m in methods:
                    problem = RoverProblem(budget=case.budget, sigma_s=case.sigma_s, seed=seed)
                    yield (m, case.name, seed, "learn"), problem, LEARN, {}
    elif part == "unknown":
        for seed in seeds:
            for case in UNKNOWN_CASES:
                truth = dict(case.world).get("gp_length_scale")
                for m, name in _runs(methods, beliefs):
                    if name == "oracle":  # learned from the true length scale (the lawnmower
                        if truth is None:  # chooses its legs with it)
                            continue
                        belief = replace(LEARN, length_scale=truth)
                    else:
                        belief = BELIEFS[name]
                    yield (m, case.name, seed, name), case.problem(seed), belief, {}
    elif part == "units":
        elevation = _jacksboro_elevation()
        lo, hi = float(elevation.min()), float(elevation.max())
        metres, unit = out / "jacksboro_m.npy", out / "jacksboro_unit.npy"
        np.save(metres, elevation)
        np.save(unit, (elevation - lo) / (hi - lo))
        # the DEM's footprint: 344 x 403 pixels of about 90 m
        bounds = [[0.0, 403 * 90.0], [0.0, 344 * 90.0]]
        for seed in seeds:
            for m in methods:
                for label, path, sigma in (
                    ("metres", metres, 0.1 * (hi - lo)),
                    ("unit", unit, 0.1),
                ):
                    problem = RoverProblem(
                        budget=30,
                        sigma_s=sigma,
                        seed=seed,
                        field=str(path),
                        bounds=bounds,
                        goal=None,
                        max_speed=0.1 * 403 * 90.0,
                    )
                    yield (m, label, seed, "learn"), problem, LEARN, {"range": hi - lo}
    else:
        raise SystemExit(f"unknown part {part!r}: paper, unknown or units")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("part", choices=("paper", "unknown", "units"))
    p.add_argument("out")
    p.add_argument("--seeds", default="101-105")
    p.add_argument("--methods", default=",".join(METHODS))
    p.add_argument(
        "--beliefs",
        default="fixed,learn",
        help="unknown part: fixed, learn and/or oracle (fixed at the true length scale)",
    )
    p.add_argument("--cases", default=None, help="only these cases (comma-separated)")
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{args.part}.jsonl"
    done = set()
    if path.exists():
        for line in path.read_text().splitlines():
            r = json.loads(line)
            done.add((r["method"], r["case"], r["seed"], r["belief"]))
    print(describe_machine())
    t0 = time.time()
    with path.open("a") as f:
        jobs = _jobs(
            args.part, _seeds(args.seeds), args.methods.split(","), out, args.beliefs.split(",")
        )
        cases = None if args.cases is None else set(args.cases.split(","))
        for key, problem, belief, extra in jobs:
            if key in done or (cases is not None and key[1] not in cases):
                continue
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                planner, settings = ALIASES.get(key[0], (key[0], {}))
                record = run_episode(
                    problem, planner, planner_settings=settings, belief_settings=belief
                )
                record.method = key[0]
            f.write(json.dumps(_row(record, args.part, key[1], key[2], key[3], **extra)) + "\n")
            f.flush()
            print(f"{time.time() - t0:7.1f}s {key} {record.metrics['final_rmse']:.4f}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
