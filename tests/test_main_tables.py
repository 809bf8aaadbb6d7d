"""reproduction/main_tables.py: the comparison with an earlier sweep (a script, loaded by path)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pandas as pd
import pytest

pytest.importorskip("scipy")


def _module():
    path = Path(__file__).resolve().parents[1] / "reproduction" / "main_tables.py"
    spec = importlib.util.spec_from_file_location("main_tables", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _runs(value):
    row = {"method": "gp-pto", "budget": 30.0, "sigma_s": 0.5, "seed": 1}
    row.update(dict.fromkeys(_module().COMPARED, 1.0))
    row["final_rmse"] = value
    return pd.DataFrame([row])


@pytest.mark.parametrize(("new", "old"), [(0.3, float("nan")), (float("nan"), 0.3)])
def test_a_metric_that_became_or_stopped_being_nan_is_reported_as_a_difference(new, old):
    table = _module().against_previous(_runs(new), _runs(old))
    row = table.splitlines()[-1].split("|")
    assert row[1].strip() == "gp-pto" and row[3].strip() == "0"  # not equal
    assert row[4].strip() == "inf"  # and the largest difference says so (not 0)


def test_equal_runs_and_runs_both_nan_are_equal():
    mt = _module()
    table = mt.against_previous(_runs(float("nan")), _runs(float("nan")))
    row = table.splitlines()[-1].split("|")
    assert row[3].strip() == "1" and row[4].strip() == "0"
    row = mt.against_previous(_runs(0.3), _runs(0.3 * (1 + 1e-3))).splitlines()[-1].split("|")
    assert row[3].strip() == "0" and float(row[4]) == pytest.approx(1e-3, rel=1e-2)
