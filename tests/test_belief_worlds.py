"""The family of worlds the prior does not know: named cases, map offset and scale, the CLI."""

from __future__ import annotations

import numpy as np
import pytest

from aippms_opt.cli import main
from aippms_opt.errors import ProblemError
from aippms_opt.problems import FAMILIES, UNKNOWN_CASES, RoverProblem, family_cases


def test_unknown_family_cases_differ_from_the_prior_as_named():
    names = [c.name for c in UNKNOWN_CASES]
    assert names == ["ls0.05", "ls0.1", "ls0.2", "mean5", "var25", "jacksboro"]
    by = {c.name: c for c in UNKNOWN_CASES}
    assert dict(by["ls0.05"].world)["gp_length_scale"] == 0.05
    base = by["ls0.1"].problem(3).make_map()
    shifted = by["mean5"].problem(3).make_map()
    wide = by["var25"].problem(3).make_map()
    np.testing.assert_allclose(shifted, base + 5.0, rtol=1e-12)
    np.testing.assert_allclose(wide, 5.0 * base, rtol=1e-12)
    assert by["jacksboro"].problem(0).map_family == "jacksboro"
    assert len(FAMILIES["paper"]) == 9
    assert [c.name for c in family_cases("unknown:ls0.2,jacksboro")] == ["ls0.2", "jacksboro"]
    with pytest.raises(ProblemError, match="unknown case family 'moon'"):
        family_cases("moon")
    with pytest.raises(ProblemError, match="unknown case 'ls9'"):
        family_cases("unknown:ls9")


def test_map_offset_and_scale_stay_out_of_the_default_dictionary():
    plain = RoverProblem(budget=30, seed=1)
    assert "map_offset" not in plain.to_dict() and "map_scale" not in plain.to_dict()
    moved = RoverProblem(budget=30, seed=1, map_offset=-2.0, map_scale=3.0)
    assert RoverProblem.from_dict(moved.to_dict()) == moved
    np.testing.assert_allclose(moved.make_map(), -2.0 + 3.0 * plain.make_map(), rtol=1e-12)
    with pytest.raises(ProblemError, match="map_scale"):
        RoverProblem(map_scale=0.0)


def test_bench_runs_a_family_case_per_folder(tmp_path, capsys):
    code = main(
        ["bench", "--family", "unknown:mean5", "--methods", "random", "--trials", "1"]
        + ["--out", str(tmp_path), "--no-progress", "--hyperparameters", "learn"]
        + ["--belief-mean", "constant"]
    )
    assert code == 0
    assert "case mean5" in capsys.readouterr().out
    assert (tmp_path / "mean5" / "table.csv").exists()


def test_bench_runs_a_family_case_on_chosen_seeds(tmp_path, capsys):
    import csv

    code = main(
        ["bench", "--family", "unknown:ls0.2", "--methods", "random", "--seeds", "101-102"]
        + ["--out", str(tmp_path), "--no-progress"]
    )
    assert code == 0
    with open(tmp_path / "ls0.2" / "table.csv") as f:
        rows = list(csv.DictReader(f))
    seeds = sorted({int(r["seed"]) for r in rows if "seed" in r})
    assert seeds == [101, 102], rows[:1]
