"""The grid action model: costs, motion, Dijkstra oracle for cost_to_goal, walks, errors."""

from __future__ import annotations

import heapq
import math

import numpy as np
import pytest

from aippms_opt.errors import ProblemError
from aippms_opt.problems import GRID_ACTIONS, GridModel, RoverProblem

OFFSETS = [(di, dj) for di in (-1, 0, 1) for dj in (-1, 0, 1) if (di, dj) != (0, 0)]


def dijkstra_from(goal: tuple[int, int], n: int, step: float = 1.0) -> np.ndarray:
    """Cheapest 8-connected path cost from every cell to ``goal`` (moves 1 and sqrt 2)."""
    dist = np.full((n, n), np.inf)
    dist[goal] = 0.0
    heap = [(0.0, goal)]
    while heap:
        d, (i, j) = heapq.heappop(heap)
        if d > dist[i, j]:
            continue
        for di, dj in OFFSETS:
            a, b = i + di, j + dj
            if 0 <= a < n and 0 <= b < n:
                nd = d + step * (math.sqrt(2) if di and dj else 1.0)
                if nd < dist[a, b] - 1e-12:
                    dist[a, b] = nd
                    heapq.heappush(heap, (nd, (a, b)))
    return dist


def test_costs_and_motion():
    g = GridModel()
    assert [g.cost(a) for a in GRID_ACTIONS] == pytest.approx(
        [1, 1, 1, 1] + [math.sqrt(2)] * 4 + [1, 3]
    )
    assert g.apply((3, 4), "N") == (3, 5) and g.apply((3, 4), "S") == (3, 3)
    assert g.apply((3, 4), "E") == (4, 4) and g.apply((3, 4), "W") == (2, 4)
    assert g.apply((3, 4), "NE") == (4, 5) and g.apply((3, 4), "SW") == (2, 3)
    assert g.apply((3, 4), "NW") == (2, 5) and g.apply((3, 4), "SE") == (4, 3)
    assert g.apply((3, 4), "wait") == (3, 4) == g.apply((3, 4), "drill")
    assert g.apply((0, 0), "W") == (-1, 0) and not g.in_bounds((-1, 0))
    assert g.in_bounds((10, 10)) and not g.in_bounds((11, 10))
    # "E" moves +x and "N" moves +y in point coordinates
    np.testing.assert_allclose(g.point_of(g.apply((3, 4), "E")) - g.point_of((3, 4)), [0.1, 0.0])
    np.testing.assert_allclose(g.point_of(g.apply((3, 4), "N")) - g.point_of((3, 4)), [0.0, 0.1])
    assert g.cell_of(np.array([0.31, 0.66])) == (3, 7) and g.cell_of(np.array([1.3, -0.1])) == (
        10,
        0,
    )
    doubled = GridModel(step_cost=2.0, drill_cost=5.0)
    assert doubled.cost("NE") == pytest.approx(2 * math.sqrt(2)) and doubled.cost("drill") == 5.0
    assert doubled.cost_to_goal((0, 0)) == pytest.approx(20 * math.sqrt(2))


@pytest.mark.parametrize(("n", "goal"), [(11, (10, 10)), (7, (3, 5)), (2, (0, 1))])
def test_cost_to_goal_matches_dijkstra(n, goal):
    g = GridModel(n=n, goal_cell=goal)
    dist = dijkstra_from(goal, n)
    got = np.array([[g.cost_to_goal((i, j)) for j in range(n)] for i in range(n)])
    np.testing.assert_allclose(got, dist, atol=1e-12)
    if n == 11:
        assert g.cost_to_goal((0, 0)) == pytest.approx(10 * math.sqrt(2))


def test_feasible_actions_match_brute_force_definition():
    g = GridModel(n=7, goal_cell=(5, 2))
    dist = dijkstra_from((5, 2), 7)
    rng = np.random.default_rng(0)
    for _ in range(400):
        cell = (int(rng.integers(7)), int(rng.integers(7)))
        budget = float(rng.uniform(0, 12))
        want = tuple(
            a
            for a in GRID_ACTIONS
            if g.in_bounds(g.apply(cell, a)) and g.cost(a) + dist[g.apply(cell, a)] <= budget + 1e-9
        )
        assert g.feasible_actions(cell, budget) == want
    assert g.feasible_actions((0, 0), -1.0) == ()


def test_random_feasible_walks_always_reach_the_goal():
    g = GridModel()
    rng = np.random.default_rng(1)
    for _ in range(150):
        cell = (int(rng.integers(11)), int(rng.integers(11)))
        left = g.cost_to_goal(cell) + float(rng.uniform(0, 25))
        while actions := g.feasible_actions(cell, left):
            a = actions[rng.integers(len(actions))]
            left -= g.cost(a)
            cell = g.apply(cell, a)
            assert g.in_bounds(cell) and g.cost_to_goal(cell) <= left + 1e-9
        assert cell == g.goal_cell
        assert -1e-9 <= left < 1.0  # the walk stops only when not even "wait" fits


def test_exact_budget_path_is_feasible():
    g = GridModel()
    left = 10 * math.sqrt(2)  # exactly the diagonal, as floats accumulate
    cell = (0, 0)
    for _ in range(10):
        assert g.feasible_actions(cell, left) == ("NE",)
        left -= g.cost("NE")
        cell = g.apply(cell, "NE")
    assert cell == (10, 10) and g.feasible_actions(cell, left) == ()


def test_from_facts():
    facts = RoverProblem(goal=(0.62, 0.97), drill_cost=4.0).make_facts()
    g = GridModel.from_facts(facts)
    assert g == GridModel(n=11, goal_cell=(6, 10), step_cost=1.0, drill_cost=4.0)
    assert GridModel.from_facts(RoverProblem(n=21, budget=60).make_facts()).goal_cell == (20, 20)


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: GridModel(n=1), "n must be an integer >= 2, got 1"),
        (lambda: GridModel(goal_cell=(11, 3)), r"goal_cell = \(11, 3\) lies outside the 11 x 11"),
        (lambda: GridModel(step_cost=0.0), "step_cost must be a finite number > 0, got 0.0"),
        (lambda: GridModel(drill_cost=float("nan")), "drill_cost must be a finite number > 0"),
        (lambda: GridModel().cost("jump"), r"unknown grid action 'jump'; known actions are"),
        (lambda: GridModel().apply((0, 0), "up"), r"unknown grid action 'up'"),
        (lambda: GridModel().apply((0.5, 0), "N"), r"cell must be a cell \(i, j\) of two integers"),
        (lambda: GridModel().cost_to_goal((-1, 0)), r"cell = \(-1, 0\) lies outside the 11 x 11"),
        (lambda: GridModel().feasible_actions((12, 0), 5.0), r"cell = \(12, 0\) lies outside"),
        (
            lambda: GridModel().feasible_actions((0, 0), float("nan")),
            "budget_left must be a finite",
        ),
        (lambda: GridModel().cell_of(np.array([np.nan, 0.0])), r"x must be a finite point \[2\]"),
        (lambda: GridModel().point_of((0, 11)), r"cell = \(0, 11\) lies outside"),
        (lambda: GridModel.from_facts(object()), "from_facts needs a WorldFacts, got object"),
    ],
)
def test_grid_errors(call, match):
    with pytest.raises(ProblemError, match=match):
        call()
