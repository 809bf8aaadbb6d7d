"""The 9 benchmark cases as data: names, trials, seeds, overrides and errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from aippms_opt.errors import ProblemError
from aippms_opt.problems import (
    BENCHMARK_CASES,
    BenchmarkCase,
    RoverProblem,
    case_names,
    get_case,
    parse_case,
)


def test_the_nine_cases():
    assert len(BENCHMARK_CASES) == 9
    grid = {(c.budget, c.sigma_s) for c in BENCHMARK_CASES}
    assert grid == {(b, s) for b in (30.0, 60.0, 100.0) for s in (0.1, 0.5, 1.0)}
    assert all(c.trials == 50 for c in BENCHMARK_CASES)
    assert case_names() == (
        "b30_s0.1", "b30_s0.5", "b30_s1.0",
        "b60_s0.1", "b60_s0.5", "b60_s1.0",
        "b100_s0.1", "b100_s0.5", "b100_s1.0",
    )  # fmt: skip
    for case in BENCHMARK_CASES:
        assert get_case(case.name) is case
        assert parse_case(case.budget, case.sigma_s) is case
        assert parse_case(str(case.budget), str(case.sigma_s)) is case


def test_trial_i_uses_seed_i_and_identical_worlds():
    case = get_case("b60_s0.5")
    p = case.problem(7)
    assert p == RoverProblem(budget=60.0, sigma_s=0.5, seed=7)
    assert list(case.seeds) == list(range(50))
    assert [q.seed for q in case.problems()] == list(range(50))
    # every budget x sigma case of trial i runs on the same map and start
    worlds = [c.problem(3).make_world() for c in BENCHMARK_CASES]
    for w in worlds[1:]:
        np.testing.assert_array_equal(w.true_map, worlds[0].true_map)
        np.testing.assert_array_equal(w.start, worlds[0].start)
    # every trial of every case is a valid world (the budget always reaches the goal)
    for c in BENCHMARK_CASES:
        for q in c.problems():
            assert q.budget >= q.min_budget


def test_overrides_and_custom_cases():
    case = get_case("b100_s1.0")
    assert case.problem(0, map_family="gp", n=21).n == 21
    assert get_case(" b60_s0.50 ") is get_case("b60_s0.5")
    custom = parse_case("45", "0.3")
    assert custom == BenchmarkCase(45.0, 0.3) and custom.name == "b45_s0.3"
    assert BenchmarkCase(42.5, 1.0, trials=3).name == "b42.5_s1.0"
    assert json.loads(json.dumps(custom.to_dict())) == {
        "name": "b45_s0.3",
        "budget": 45.0,
        "sigma_s": 0.3,
        "trials": 50,
    }


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: get_case("b45_s0.3"), r"unknown benchmark case 'b45_s0.3'; known cases are \["),
        (lambda: get_case("hard"), r"unknown benchmark case 'hard'.*'b30_s0.1'"),
        (lambda: get_case(None), "unknown benchmark case None"),
        (lambda: parse_case("lots", 0.5), "budget must be a number, got 'lots'"),
        (lambda: parse_case(60, "x"), "sigma_s must be a number, got 'x'"),
        (lambda: parse_case(60, -1.0), "sigma_s must be a finite number >= 0, got -1.0"),
        (lambda: BenchmarkCase(-5.0, 0.5), "budget must be a finite number > 0, got -5.0"),
        (lambda: BenchmarkCase(60.0, float("nan")), "sigma_s must be a finite number >= 0"),
        (lambda: BenchmarkCase(60.0, 0.5, trials=0), "trials must be an integer >= 1, got 0"),
        (lambda: get_case("b30_s0.1").problem(50), r"trial 50 is out of range .* 0 \.\. 49"),
        (lambda: get_case("b30_s0.1").problem(-1), "trial must be an integer >= 0, got -1"),
        (lambda: get_case("b30_s0.1").problem(0, budget=99), r"fixes \['budget'\]"),
        (lambda: get_case("b30_s0.1").problem(0, seed=3), r"fixes \['seed'\]"),
        (lambda: get_case("b30_s0.1").problem(0, colour=1), r"unknown RoverProblem settings"),
        (lambda: BenchmarkCase(5.0, 0.5).problem(0), r"budget 5 is too small .* >= 14"),
    ],
)
def test_case_errors(call, match):
    with pytest.raises(ProblemError, match=match):
        call()
