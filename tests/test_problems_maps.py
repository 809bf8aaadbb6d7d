"""Map generation, lattice and GP map family, checked against independent reimplementations."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

from aippms_opt.errors import ProblemError
from aippms_opt.problems import (
    RoverProblem,
    generate_gp_map,
    generate_map,
    gp_sample,
    lattice_points,
    nearest_cells,
    stream_rng,
)


def reference_map(drawn: np.ndarray, coin: np.ndarray, p_g: float, start: tuple[int, int]):
    """docs/method.md §1 written out cell by cell with exact fractions (Python's round: ties to
    even)."""
    n = drawn.shape[0]
    out = np.zeros((n, n))
    for i in range(n):
        for j in range(n):
            if (i, j) == start or coin[i, j] >= p_g:
                continue
            nbrs = [
                Fraction(int(drawn[a, b]), 10)
                for a, b in ((i - 1, j), (i + 1, j), (i, j - 1), (i, j + 1))
                if 0 <= a < n and 0 <= b < n
            ]
            mean = sum(nbrs) / len(nbrs)
            out[i, j] = round(mean * 10) / 10
    return out


@pytest.mark.parametrize(
    ("n", "beta", "p_g", "start"),
    [(2, 10, 0.95, (0, 0)), (3, 10, 0.95, (0, 0)), (5, 4, 0.7, (2, 3)), (11, 10, 0.95, (0, 0))],
)
def test_map_matches_reference_rule(n, beta, p_g, start):
    for seed in range(40):
        rng = np.random.default_rng(seed)
        got = generate_map(n, beta, p_g, rng, start)
        replay = np.random.default_rng(seed)  # the documented draw order
        drawn = replay.integers(0, beta, size=(n, n))
        coin = replay.random((n, n))
        np.testing.assert_array_equal(got, reference_map(drawn, coin, p_g, start))
        assert got[start] == 0.0
        levels = np.round(got * 10)
        np.testing.assert_allclose(got, levels / 10, atol=0)
        assert levels.min() >= 0 and levels.max() <= beta - 1


def _sum_pmf(count: int, beta: int) -> np.ndarray:
    pmf = np.array([1.0])
    for _ in range(count):
        pmf = np.convolve(pmf, np.full(beta, 1.0 / beta))
    return pmf


def test_zero_fraction_matches_closed_form():
    """P(cell = 0) = (1 - p_g) + p_g P(rounded neighbour mean = 0), by exact convolution."""
    n, beta, p_g, seeds = 11, 10, 0.95, 300
    counts = np.full((n, n), 4)
    counts[0, :] -= 1
    counts[-1, :] -= 1
    counts[:, 0] -= 1
    counts[:, -1] -= 1
    # rint(s / c) == 0 (ties to even) <=> s <= c // 2
    p_mean_zero = {c: _sum_pmf(c, beta)[: c // 2 + 1].sum() for c in (2, 3, 4)}
    mask = np.ones((n, n), bool)
    mask[0, 0] = False
    expected = np.mean([(1 - p_g) + p_g * p_mean_zero[c] for c in counts[mask]])
    zeros = np.array([generate_map(rng=s)[mask] == 0.0 for s in range(seeds)])
    got = zeros.mean()
    sd = np.sqrt(expected * (1 - expected) / zeros.size)
    assert abs(got - expected) < 5 * sd
    assert 0.05 < expected < 0.06  # "about 0.05": the coin plus a few all-low neighbourhoods
    assert all(generate_map(rng=s)[0, 0] == 0.0 for s in range(seeds))


def test_coin_failure_rate_is_one_minus_p_g():
    """Among cells whose neighbour mean is not 0, the fraction of zeros estimates 1 - p_g."""
    n, beta, p_g = 11, 10, 0.8
    zero_hits, total = 0, 0
    for seed in range(200):
        replay = np.random.default_rng(seed)
        drawn = replay.integers(0, beta, size=(n, n))
        smooth = reference_map(drawn, np.zeros((n, n)), 1.0, (0, 0))
        got = generate_map(n, beta, p_g, np.random.default_rng(seed))
        sel = smooth != 0.0
        sel[0, 0] = False
        zero_hits += int(np.sum(got[sel] == 0.0))
        total += int(sel.sum())
    rate = zero_hits / total
    assert abs(rate - (1 - p_g)) < 5 * np.sqrt(p_g * (1 - p_g) / total)


def test_p_g_extremes():
    assert np.all(generate_map(6, 10, 0.0, 3) == 0.0)
    m = generate_map(6, 10, 1.0, 3)
    replay = stream_rng(3, "map")
    drawn = replay.integers(0, 10, size=(6, 6))
    np.testing.assert_array_equal(m, reference_map(drawn, np.zeros((6, 6)), 1.0, (0, 0)))


def test_integer_seed_uses_the_map_stream_of_that_seed():
    for seed in (0, 1, 17):
        np.testing.assert_array_equal(
            generate_map(rng=seed), RoverProblem(seed=seed).make_world().true_map
        )
        np.testing.assert_array_equal(generate_map(rng=seed), generate_map(rng=seed))
    assert not np.array_equal(generate_map(rng=0), generate_map(rng=1))


def test_map_depends_only_on_seed_and_map_parameters():
    base = RoverProblem(seed=4).make_world().true_map
    for other in (
        RoverProblem(seed=4, budget=100.0, sigma_s=1.0),
        RoverProblem(seed=4, drill_cost=5.0, max_speed=0.2, goal=(0.9, 0.8)),
    ):
        np.testing.assert_array_equal(other.make_world().true_map, base)
    world = RoverProblem(seed=4).make_world()
    rng = world.noise_rng()
    for _ in range(50):
        world.read([0.3, 0.4], "spectrometer", rng)
    RoverProblem(seed=4).planner_rng().random(1000)
    np.testing.assert_array_equal(RoverProblem(seed=4).make_world().true_map, base)


def test_lattice_points_orientation():
    pts = lattice_points(4)
    assert pts.shape == (16, 2)
    for i in range(4):
        for j in range(4):
            np.testing.assert_allclose(pts[i * 4 + j], [i / 3, j / 3])


def test_nearest_cells_ties_round_up_and_clamp():
    x = np.array([[0.05, 0.149], [0.151, 0.95], [-0.3, 1.7], [1.0, 0.0]])
    np.testing.assert_array_equal(nearest_cells(x, 11), [[1, 1], [2, 10], [0, 10], [10, 0]])
    lat = lattice_points(7)
    np.testing.assert_array_equal(nearest_cells(lat, 7), np.argwhere(np.ones((7, 7))))


def test_gp_sample_covariance_matches_kernel():
    n, ls, draws = 4, 0.3, 20000
    rng = np.random.default_rng(0)
    samples = np.array(
        [gp_sample(n, rng, length_scale=ls, signal_var=2.0).ravel() for _ in range(draws)]
    )
    pts = lattice_points(n)
    d2 = np.sum((pts[:, None, :] - pts[None, :, :]) ** 2, axis=-1)
    kernel = 2.0 * np.exp(-0.5 * d2 / ls**2)
    np.testing.assert_allclose(np.cov(samples.T), kernel, atol=0.08)
    np.testing.assert_allclose(samples.mean(axis=0), 0.0, atol=0.05)


def test_gp_map_family():
    m = generate_gp_map(11, 5)
    assert m.shape == (11, 11)
    assert m.min() == pytest.approx(0.0, abs=1e-15) and m.max() == pytest.approx(0.9)
    np.testing.assert_array_equal(m, generate_gp_map(11, 5))
    assert not np.array_equal(m, generate_gp_map(11, 6))
    world = RoverProblem(seed=5, map_family="gp").make_world()
    np.testing.assert_array_equal(world.true_map, m)
    # smooth: neighbour differences are smaller than on the paper's map family
    gp_jump = np.mean(
        [np.abs(np.diff(generate_gp_map(21, s, 0.2), axis=0)).mean() for s in range(20)]
    )
    paper_jump = np.mean(
        [np.abs(np.diff(generate_map(21, rng=s), axis=0)).mean() for s in range(20)]
    )
    assert gp_jump < 0.5 * paper_jump
    big = generate_gp_map(101, 0)
    assert big.shape == (101, 101) and np.all(np.isfinite(big))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"n": 1}, "n must be an integer >= 2, got 1"),
        ({"n": 2.5}, "n must be an integer"),
        ({"n": True}, "n must be an integer"),
        ({"beta": 0}, "beta must be an integer >= 1, got 0"),
        ({"p_g": 1.5}, r"p_g must be a finite number >= 0 and <= 1, got 1.5"),
        ({"p_g": float("nan")}, "p_g must be a finite number"),
        ({"start_cell": (11, 0)}, r"start_cell = \(11, 0\) lies outside the 11 x 11 lattice"),
        ({"start_cell": (0.5, 0)}, "start_cell must be a cell"),
        ({"start_cell": 3}, "start_cell must be a cell"),
        ({"rng": "abc"}, "rng must be a numpy.random.Generator or a non-negative integer"),
        ({"rng": -1}, "seed must be an integer >= 0, got -1"),
    ],
)
def test_generate_map_errors(kwargs, match):
    with pytest.raises(ProblemError, match=match):
        generate_map(**kwargs)


def test_gp_errors():
    with pytest.raises(ProblemError, match="length_scale must be a finite number > 0, got 0.0"):
        generate_gp_map(5, 0, length_scale=0.0)
    with pytest.raises(ProblemError, match="vmax must be a finite number > 0"):
        generate_gp_map(5, 0, vmax=-1.0)
    with pytest.raises(ProblemError, match="rng must be a numpy.random.Generator"):
        gp_sample(5, 3)
    with pytest.raises(ProblemError, match="n must be an integer >= 2, got 1"):
        lattice_points(1)
