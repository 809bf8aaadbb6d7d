"""reproduction/coverage_tables.py on a tiny sweep table whose figures are computed by hand."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pandas as pd
import pytest

pytest.importorskip("scipy")

#: five worlds of one case: gp-pto-joint's residual variance (100 - VR, %) 50, 40, 30, 20, 10
#: against the lawnmower's 100, 50, 40, 25, 9.8, so the ratios are 0.5, 0.8, 0.75, 0.8, 1.0204
JOINT_RESIDUAL = [50.0, 40.0, 30.0, 20.0, 10.0]
LAWN_RESIDUAL = [100.0, 50.0, 40.0, 25.0, 9.8]
#: the joint's final RMSE above the lawnmower's on every world, by 0.01 to 0.05
LAWN_RMSE = [0.29, 0.30, 0.31, 0.32, 0.33]
JOINT_RMSE = [0.30, 0.32, 0.34, 0.36, 0.38]


def _module():
    path = Path(__file__).resolve().parents[1] / "reproduction" / "coverage_tables.py"
    spec = importlib.util.spec_from_file_location("coverage_tables", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _sweep(folder: Path, methods=("gp-pto-joint", "lawnmower", "spiral")) -> Path:
    """A sweep folder: table.csv and one record per run (30 readings each)."""
    rows = []
    for method in methods:
        for seed in range(5):
            joint = method == "gp-pto-joint"
            residual = (JOINT_RESIDUAL if joint else LAWN_RESIDUAL)[seed]
            record = Path("records", method, "b30_s0.1", f"seed{seed}.json")
            (folder / record).parent.mkdir(parents=True, exist_ok=True)
            (folder / record).write_text(json.dumps({"observations": [[0.0, 0.0, 0.0]] * 30}))
            rows.append({
                "method": method, "case": "b30_s0.1", "budget": 30.0, "sigma_s": 0.1,
                "seed": seed, "status": "completed", "variance_reduction": 1 - residual / 100,
                "final_rmse": (JOINT_RMSE if joint else LAWN_RMSE)[seed],
                # online: one 20 ms plan per step; a pattern: one 0.3 s plan for 30 steps
                "n_plans": 30 if joint else 1, "plan_time_mean": 0.02 if joint else 0.3,
                "record": record.as_posix(),
            })  # fmt: skip
    pd.DataFrame(rows).to_csv(folder / "table.csv", index=False)
    return folder


def test_paired_figures_match_the_hand_computed_ones(tmp_path):
    mod = _module()
    runs = mod.read_runs(_sweep(tmp_path))
    r = mod.paired(runs, "gp-pto-joint", "lawnmower", 30.0, 0.1)
    assert r["n"] == 5
    assert r["ratio_mean"] == pytest.approx((0.5 + 0.8 + 0.75 + 0.8 + 10 / 9.8) / 5, rel=1e-12)
    assert r["ratio_max"] == pytest.approx(10 / 9.8, rel=1e-12)
    assert r["above"] == 1
    # residual_joint - 0.95 residual_lawnmower = -45, -7.5, -8, -3.75, +0.69: the one positive
    # difference has rank 1, so W+ = 1 and the exact one-sided p is P(W+ <= 1) = 2 / 2**5
    assert r["p_residual"] == pytest.approx(2 / 32, rel=1e-9)
    # every RMSE difference positive: W- = 0, p = 1 / 2**5; the mean difference is 0.03
    assert r["p_rmse_worse"] == pytest.approx(1 / 32, rel=1e-9)
    assert r["rmse_diff"] == pytest.approx(0.03, rel=1e-9)
    assert r["ms_a"] == pytest.approx(20.0, rel=1e-12)
    assert r["ms_b"] == pytest.approx(10.0, rel=1e-12)  # 0.3 s over 30 steps


def test_tables_and_summary_print_those_figures(tmp_path):
    mod = _module()
    runs = mod.read_runs(_sweep(tmp_path))
    rows = mod.pair_table(runs, "lawnmower").splitlines()
    assert len(rows) == 3  # header, rule, the one case the table holds
    cells = [c.strip() for c in rows[2].split("|")[1:-1]]
    assert cells == ["b = 30, sigma_s = 0.1", "5", "0.774", "1.020", "1", "0.062", "+0.030",
                     "0.031", "20.0", "10.0"]  # fmt: skip
    level = mod.level_table(runs).splitlines()[2]
    assert "70.0 ± 15.8" in level and "0.340 ± 0.032" in level  # mean ± sample std by hand
    text = mod.summary(runs, "lawnmower")
    assert "in 0 of 1 cases" in text and "1.020" in text and "1 of 5 worlds above 1.01" in text
    assert "final RMSE worse at 5 % in 1 of 1 cases" in text


def test_a_missing_table_or_method_is_a_one_line_error(tmp_path):
    mod = _module()
    with pytest.raises(SystemExit, match="does not exist"):
        mod.read_runs(tmp_path)
    with pytest.raises(SystemExit, match="no runs of spiral"):
        mod.read_runs(_sweep(tmp_path, methods=("gp-pto-joint", "lawnmower")))
