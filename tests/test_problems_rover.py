"""RoverProblem, WorldFacts, RoverWorld: start rule, readings, seeding, serialisation, errors."""

from __future__ import annotations

import dataclasses
import json
import math
import pickle

import numpy as np
import pytest
from scipy import stats

from aippms_opt.errors import ProblemError
from aippms_opt.problems import (
    DRILL,
    SPECTROMETER,
    RoverProblem,
    RoverWorld,
    Sensor,
    WorldFacts,
    jittered_start,
    lattice_points,
    stream_seed,
)


def test_defaults_follow_the_paper():
    p = RoverProblem()
    assert (p.budget, p.sigma_s, p.seed, p.n, p.beta, p.p_g) == (60.0, 0.5, 0, 11, 10, 0.95)
    assert (p.step_cost, p.drill_cost, p.max_speed, p.drill_noise_var) == (1.0, 3.0, 0.1, 1e-9)
    facts = p.make_facts()
    assert facts.spectrometer == Sensor(SPECTROMETER, 0.25, 0.0)
    assert facts.drill == Sensor(DRILL, 1e-9, 3.0)
    np.testing.assert_array_equal(facts.goal, [1.0, 1.0])
    np.testing.assert_array_equal(facts.lattice, lattice_points(11))
    assert facts.bounds == (0.0, 1.0)


def test_start_jitter_is_half_normal_above_base():
    starts = np.array([jittered_start(s) for s in range(4000)])
    excess = starts - np.array([0.003, 0.01])
    assert np.all(excess >= 0)
    # |N(0, s^2)| has mean s sqrt(2/pi) and second moment s^2
    np.testing.assert_allclose(excess.mean(axis=0), 0.01 * math.sqrt(2 / math.pi), rtol=0.05)
    np.testing.assert_allclose(np.mean(excess**2, axis=0), 1e-4, rtol=0.07)
    np.testing.assert_array_equal(RoverProblem(seed=7).start_point, jittered_start(7))
    assert RoverProblem(seed=7).start_cell == (0, 0)


def test_explicit_start_is_used_and_its_cell_is_zero():
    p = RoverProblem(start=(0.5, 0.31), seed=3)
    world = p.make_world()
    np.testing.assert_array_equal(world.start, [0.5, 0.31])
    assert p.start_cell == (5, 3) and world.true_map[5, 3] == 0.0


def test_hot_cell_orientation():
    n, (i, j) = 11, (7, 2)
    hot = np.zeros((n, n))
    hot[i, j] = 1.0
    world = RoverProblem().make_world(true_map=hot)
    assert world.true_value([0.7, 0.2]) == 1.0
    assert world.true_value([0.2, 0.7]) == 0.0
    for dx, dy in [(0.049, 0.0), (-0.049, 0.049), (0.0, -0.0499)]:
        assert world.true_value([0.7 + dx, 0.2 + dy]) == 1.0
    assert world.true_value([0.751, 0.2]) == 0.0
    assert world.true_value([0.65, 0.2]) == 1.0  # tie rounds up: 6.5 -> 7
    assert world.true_value([0.75, 0.2]) == 0.0  # 7.5 -> 8
    rng = np.random.default_rng(0)
    pts = rng.uniform(-0.2, 1.2, size=(500, 2))
    clamped = np.clip(pts, 0, 1)
    dist = np.linalg.norm(clamped[:, None, :] - world.lattice[None, :, :], axis=-1)
    nearest = world.true_map.ravel()[dist.argmin(axis=1)]  # brute-force nearest lattice point
    np.testing.assert_array_equal(world.true_value(pts), nearest)


def test_true_value_matches_lattice_everywhere():
    world = RoverProblem(seed=2).make_world()
    np.testing.assert_array_equal(world.true_value(world.lattice), world.true_map.ravel())
    assert isinstance(world.true_value(np.array([0.3, 0.3])), float)


@pytest.mark.parametrize("sigma", [0.1, 0.5, 1.0])
def test_spectrometer_noise_statistics(sigma):
    world = RoverProblem(sigma_s=sigma, seed=1).make_world()
    rng = world.noise_rng()
    x = np.array([0.42, 0.77])
    reads = [world.read(x, SPECTROMETER, rng) for _ in range(20000)]
    resid = np.array([v for v, _ in reads]) - world.true_value(x)
    assert all(var == pytest.approx(sigma**2) for _, var in reads)
    assert resid.std() == pytest.approx(sigma, rel=0.03)
    assert abs(resid.mean()) < 4 * sigma / math.sqrt(len(resid))
    assert stats.kstest(resid, "norm", args=(0.0, sigma)).pvalue > 1e-3


def test_drill_is_exact_and_draws_nothing():
    world = RoverProblem(seed=3).make_world()
    rng = world.noise_rng()
    before = rng.bit_generator.state
    for x in world.lattice[::7]:
        value, var = world.read(x, DRILL, rng)
        assert value == world.true_value(x) and var == 1e-9
    assert rng.bit_generator.state == before
    assert RoverProblem(drill_noise_var=1e-6).make_world().read([0, 0], DRILL, rng)[1] == 1e-6


def test_noise_rng_is_fresh_and_streams_are_independent():
    world = RoverProblem(seed=9).make_world()
    a, b = world.noise_rng().random(5), world.noise_rng().random(5)
    np.testing.assert_array_equal(a, b)
    p = world.problem
    np.testing.assert_array_equal(
        p.planner_rng().random(5), RoverProblem(seed=9).planner_rng().random(5)
    )
    streams = [
        np.random.default_rng(stream_seed(9, s)).random(5)
        for s in ("map", "start", "noise", "planner")
    ]
    assert len({tuple(s) for s in streams}) == 4
    # the streams are exactly the children SeedSequence(seed).spawn(4) would give
    children = np.random.SeedSequence(9).spawn(4)
    for k, name in enumerate(("map", "start", "noise", "planner")):
        np.testing.assert_array_equal(
            np.random.default_rng(children[k]).random(3),
            np.random.default_rng(stream_seed(9, name)).random(3),
        )
    assert not np.array_equal(
        RoverProblem(seed=1).make_world().noise_rng().random(5), world.noise_rng().random(5)
    )


def test_pinned_seed_zero_world():
    """Regression pin: benchmark worlds must not change silently between versions."""
    world = RoverProblem(seed=0).make_world()
    np.testing.assert_array_equal(
        world.true_map[0], [0.0, 0.6, 0.4, 0.0, 0.6, 0.4, 0.3, 0.6, 0.4, 0.7, 0.6]
    )
    np.testing.assert_allclose(world.start, [0.0111, 0.0291], atol=5e-5)


def test_serialisation_round_trip():
    for p in (RoverProblem(), RoverProblem(budget=30, sigma_s=1.0, seed=4, start=(0.2, 0.3))):
        data = json.loads(json.dumps(p.to_dict()))
        assert RoverProblem.from_dict(data) == p
        facts = p.make_facts()
        back = WorldFacts.from_dict(json.loads(json.dumps(facts.to_dict())))
        assert back.to_dict() == facts.to_dict()
        np.testing.assert_array_equal(back.lattice, facts.lattice)
    text = repr(RoverProblem().make_facts())
    assert "budget=60" in text and "sigma_s=0.5" in text and len(text) < 300
    assert "RoverProblem(budget=60.0" in repr(RoverProblem().make_world())


def test_pickles_for_parallel_workers():
    world = RoverProblem(seed=3, map_family="gp").make_world()
    back = pickle.loads(pickle.dumps(world))
    assert back.problem == world.problem
    np.testing.assert_array_equal(back.true_map, world.true_map)
    np.testing.assert_array_equal(back.noise_rng().random(3), world.noise_rng().random(3))


def test_frozen_and_read_only():
    world = RoverProblem().make_world()
    with pytest.raises(dataclasses.FrozenInstanceError):
        world.problem.budget = 10  # type: ignore[misc]
    with pytest.raises(ValueError, match="read-only"):
        world.true_map[0, 0] = 1.0
    with pytest.raises(ValueError, match="read-only"):
        world.facts.start[0] = 0.5
    assert hash(RoverProblem(seed=1)) == hash(RoverProblem(seed=1))


def test_budget_check_uses_whole_steps():
    p = RoverProblem(start=(0.0, 0.0))  # distance sqrt(2): 15 steps of 0.1
    assert p.min_steps == 15 and p.min_budget == 15.0
    RoverProblem(start=(0.0, 0.0), budget=15.0)
    with pytest.raises(ProblemError, match=r"budget 14.5 .* must be >= 15"):
        RoverProblem(start=(0.0, 0.0), budget=14.5)
    with pytest.raises(ProblemError, match=r"must be >= 30"):
        RoverProblem(start=(0.0, 0.0), budget=20.0, step_cost=2.0)
    with pytest.raises(ProblemError, match=r"budget 10 is too small .* must be >= 14"):
        RoverProblem(budget=10.0)
    RoverProblem(start=(0.5, 0.5), goal=(0.5, 0.5), budget=0.5)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"budget": 0.0}, "budget must be a finite number > 0, got 0.0"),
        ({"budget": float("inf")}, "budget must be a finite number > 0, got inf"),
        ({"budget": "60"}, "budget must be a finite number"),
        ({"sigma_s": -0.1}, "sigma_s must be a finite number >= 0, got -0.1"),
        ({"sigma_s": float("nan")}, "sigma_s must be a finite number >= 0, got nan"),
        ({"sigma_s": float("inf")}, "sigma_s must be a finite number >= 0, got inf"),
        ({"seed": -1}, "seed must be an integer >= 0, got -1"),
        ({"seed": 1.5}, "seed must be an integer"),
        ({"n": 1}, "n must be an integer >= 2, got 1"),
        ({"beta": 0}, "beta must be an integer >= 1, got 0"),
        ({"p_g": -0.5}, "p_g must be a finite number >= 0 and <= 1, got -0.5"),
        (
            {"map_family": "perlin"},
            r"unknown map_family 'perlin'; choose one of \('paper', 'gp', 'jacksboro'\)",
        ),
        ({"step_cost": 0.0}, "step_cost must be a finite number > 0, got 0.0"),
        ({"drill_cost": -3.0}, "drill_cost must be a finite number > 0, got -3.0"),
        ({"max_speed": 0.0}, "max_speed must be a finite number > 0, got 0.0"),
        ({"drill_noise_var": -1e-9}, "drill_noise_var must be a finite number >= 0"),
        ({"gp_length_scale": 0.0}, "gp_length_scale must be a finite number > 0"),
        ({"goal": (1.2, 0.5)}, r"goal = \(1.2, 0.5\) lies outside the domain \[0, 1\]\^2"),
        ({"goal": (1.0,)}, r"goal must be a point \(x, y\) of two numbers, got shape \(1,\)"),
        ({"goal": ("a", 1)}, r"goal must be a point \(x, y\) of two numbers"),
        ({"start": (-0.1, 0.0)}, r"start = \(-0.1, 0\) lies outside the domain"),
        ({"start": (float("nan"), 0.0)}, "start must have finite coordinates"),
    ],
)
def test_problem_errors(kwargs, match):
    with pytest.raises(ProblemError, match=match):
        RoverProblem(**kwargs)


def test_from_dict_rejects_unknown_keys():
    with pytest.raises(ProblemError, match=r"unknown RoverProblem keys \['colour'\]"):
        RoverProblem.from_dict({"budget": 60, "colour": "red"})


def test_world_and_facts_errors():
    p = RoverProblem()
    with pytest.raises(ProblemError, match=r"true_map must be a finite 2-D grid"):
        p.make_world(true_map=np.zeros(11))
    with pytest.raises(ProblemError, match="true_map must be a finite"):
        p.make_world(true_map=np.full((11, 11), np.nan))
    world = p.make_world()
    rng = world.noise_rng()
    with pytest.raises(ProblemError, match=r"unknown sensor 'camera'; known sensors are"):
        world.read([0.5, 0.5], "camera", rng)
    with pytest.raises(ProblemError, match="rng must be a numpy.random.Generator, got int"):
        world.read([0.5, 0.5], SPECTROMETER, 0)
    with pytest.raises(ProblemError, match=r"read takes one point x of shape \[2\]"):
        world.read([[0.5, 0.5]], SPECTROMETER, rng)
    with pytest.raises(ProblemError, match="x must be a finite point"):
        world.true_value([np.nan, 0.5])
    with pytest.raises(ProblemError, match="x must be a finite point"):
        world.true_value([0.1, 0.2, 0.3])
    facts = p.make_facts()
    with pytest.raises(ProblemError, match=r"WorldFacts.lattice must have shape \[121, 2\]"):
        dataclasses.replace(facts, lattice=lattice_points(5))
    with pytest.raises(ProblemError, match="WorldFacts.drill must be a Sensor named 'drill'"):
        dataclasses.replace(facts, drill=facts.spectrometer)
    with pytest.raises(ProblemError, match="bounds must be finite with x_min < x_max"):
        dataclasses.replace(facts, bounds=(1.0, 0.0))
    with pytest.raises(ProblemError, match=r"goal = \(1, 1\) lies outside the domain"):
        dataclasses.replace(facts, bounds=((0.0, 0.5), (0.0, 0.5)))
    with pytest.raises(ProblemError, match="malformed WorldFacts dictionary"):
        WorldFacts.from_dict({"n": 11})
    with pytest.raises(ProblemError, match=r"facts.n = 5 does not match problem.n = 11"):
        RoverWorld(p, np.zeros((11, 11)), facts.start, facts.goal, RoverProblem(n=5).make_facts())


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (("", 0.1, 0.0), "Sensor name must be a non-empty string"),
        (("s", -1.0, 0.0), "Sensor noise_var must be a finite number >= 0, got -1.0"),
        (("s", float("nan"), 0.0), "Sensor noise_var must be a finite number >= 0, got nan"),
        (("s", 0.1, -2.0), "Sensor cost must be a finite number >= 0, got -2.0"),
    ],
)
def test_sensor_errors(args, match):
    with pytest.raises(ProblemError, match=match):
        Sensor(*args)


def test_sensor_dict_and_stream_errors():
    s = Sensor("x", 0.1, 2.0)
    assert Sensor.from_dict(s.to_dict()) == s
    with pytest.raises(ProblemError, match="needs keys name, noise_var and cost; missing 'cost'"):
        Sensor.from_dict({"name": "x", "noise_var": 0.1})
    with pytest.raises(ProblemError, match="unknown random stream 'weather'"):
        stream_seed(0, "weather")
