"""Summarise the FIELDS.md sweep: one ``aippms bench`` folder per (field, hyperparameters) setting.

Usage::

    .venv/bin/python benchmarks/fields_summary.py SWEEP_ROOT > table.md

``SWEEP_ROOT/<field>-<mode>/records/<method>/<case>/seed<k>.json`` as written by the commands in
FIELDS.md. Per folder and method: the mean (and standard error over seeds) of the final RMSE of the
evaluation GP (docs/method.md §2: SE, length scale 0.1, replaying the readings), the RMSE of the
planner's own final belief (its hyperparameters at the last planning call), the RMSE of a
belief refitted to all the episode's readings, the variance reduction and the mean plan time;
then the paired online-versus-offline comparison (gp-pto against gp-pto-offline, same seeds).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from aippms_opt.metrics import (
    EvaluationSettings,
    evaluation_grid,
    lattice_value,
    prefix_posteriors,
    record_bounds,
)
from aippms_opt.record import EpisodeRecord

METHODS = ("gp-pto", "gp-pto-offline", "mcts-dpw", "random")


def belief_rmse(record: EpisodeRecord) -> float:
    """Final RMSE of the posterior mean under the hyperparameters of the last planning call."""
    hp = record.hyperparameters[-1] if record.hyperparameters else {}
    ls = hp.get("length_scale", 0.1)
    settings = EvaluationSettings(
        length_scale=float(np.mean(ls)), signal_variance=float(hp.get("variance", 1.0))
    )
    bounds = record_bounds(record)
    grid = evaluation_grid(settings.grid, bounds)
    X, y, s, _ = record.observation_arrays()
    mean, _ = prefix_posteriors(X, y, s, grid, settings)
    truth = lattice_value(record.true_map, grid, bounds)
    return float(np.sqrt(np.mean((mean[-1] - truth) ** 2)))


def refit_rmse(record: EpisodeRecord) -> float:
    """Final RMSE of a belief whose SE hyperparameters are fitted to all the episode's readings
    (the simulator's bounds and restarts): how good the readings are under a learned model,
    whatever the planner believed."""
    from aippms_opt.gp import GPBelief

    X, y, s, _ = record.observation_arrays()
    belief = GPBelief()
    belief.add_many(X, y, s)
    belief.fit_hyperparameters(length_scale_bounds=(0.02, 2.0), variance_bounds=(0.01, 10.0))
    bounds = record_bounds(record)
    grid = evaluation_grid(101, bounds)
    truth = lattice_value(record.true_map, grid, bounds)
    return float(np.sqrt(np.mean((belief.predict(grid)[0] - truth) ** 2)))


def load(folder: Path) -> dict[str, list[EpisodeRecord]]:
    out: dict[str, list[EpisodeRecord]] = {}
    for method in METHODS:
        paths = sorted((folder / "records" / method).glob("*/seed*.json"))
        out[method] = [EpisodeRecord.from_dict(json.loads(p.read_text())) for p in paths]
    return out


def _ms(values: list[float], digits: int = 3) -> str:
    a = np.asarray(values, dtype=float)
    if a.size == 0:
        return "-"
    se = a.std(ddof=1) / np.sqrt(a.size) if a.size > 1 else 0.0
    return f"{a.mean():.{digits}f} ± {se:.{digits}f}"


def main(root: str) -> int:
    root_path = Path(root)
    folders = sorted(p for p in root_path.iterdir() if (p / "records").is_dir())
    print(
        "| field | hyperparameters | method | seeds | final RMSE (eval GP) | final RMSE (own "
        "belief) | final RMSE (refit) | variance reduction | plan time mean (s) | final length "
        "scale |"
    )
    print("| --- | --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    paired = []
    for folder in folders:
        field, _, mode = folder.name.rpartition("-")
        recs = load(folder)
        for method in METHODS:
            rs = recs[method]
            if not rs:
                continue
            rmse = [r.metrics["final_rmse"] for r in rs]
            own = [belief_rmse(r) for r in rs]
            refit = [refit_rmse(r) for r in rs]
            vr = [r.metrics["variance_reduction"] for r in rs]
            pt = [r.metrics["plan_time_mean"] for r in rs]
            ls = [float(np.mean(r.hyperparameters[-1]["length_scale"])) for r in rs]
            print(
                f"| {field} | {mode} | {method} | {len(rs)} | {_ms(rmse)} | {_ms(own)} | "
                f"{_ms(refit)} | "
                f"{_ms(vr)} | {_ms(pt, 4)} | {np.mean(ls):.3f} |"
            )
        on = {r.case["seed"]: r for r in recs["gp-pto"]}
        off = {r.case["seed"]: r for r in recs["gp-pto-offline"]}
        seeds = sorted(set(on) & set(off))
        if seeds:
            d_eval = [on[s].metrics["final_rmse"] - off[s].metrics["final_rmse"] for s in seeds]
            d_own = [belief_rmse(on[s]) - belief_rmse(off[s]) for s in seeds]
            d_refit = [refit_rmse(on[s]) - refit_rmse(off[s]) for s in seeds]
            d_vr = [
                on[s].metrics["variance_reduction"] - off[s].metrics["variance_reduction"]
                for s in seeds
            ]
            wins = sum(d < 0 for d in d_refit)
            paired.append((field, mode, len(seeds), d_eval, d_own, d_refit, d_vr, wins))
    print()
    print(
        "| field | hyperparameters | seeds | online - offline RMSE (eval GP) | online - offline "
        "RMSE (own belief) | online - offline RMSE (refit) | online - offline variance "
        "reduction | online better (refit) |"
    )
    print("| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    for field, mode, n, d_eval, d_own, d_refit, d_vr, wins in paired:
        print(
            f"| {field} | {mode} | {n} | {_ms(d_eval)} | {_ms(d_own)} | {_ms(d_refit)} | "
            f"{_ms(d_vr)} | {wins}/{n} |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1] if len(sys.argv) > 1 else ".fields_sweep"))
