"""Obstacles: geometry against brute force, the refused world, grid blocking, no method crosses."""

from __future__ import annotations

import math

import numpy as np
import pytest

from aippms_opt.errors import ProblemError
from aippms_opt.optim.obstacle_terms import ObstacleTerm
from aippms_opt.planners import Plan, Planner, Step
from aippms_opt.problems import (
    Disc,
    GridModel,
    Polygon,
    RoverProblem,
    first_crossing,
    obstacle_from_dict,
    path_length,
    shortest_path,
)
from aippms_opt.simulate import run_episode

SQUARE = Polygon([[0.4, 0.3], [0.7, 0.3], [0.7, 0.6], [0.4, 0.6]])
L_SHAPE = Polygon([[0.2, 0.2], [0.6, 0.2], [0.6, 0.35], [0.35, 0.35], [0.35, 0.7], [0.2, 0.7]])


def _dense_crosses(ob, a, b, k=4001):
    """Brute force: some of k points on the segment lies inside the obstacle (by 1e-7)."""
    t = np.linspace(0.0, 1.0, k)[:, None]
    d, _ = ob.signed_distance(a + t * (b - a))
    return bool(np.any(d < -1e-7))


@pytest.mark.parametrize("ob", [Disc((0.5, 0.5), 0.2), SQUARE, L_SHAPE])
def test_crossing_and_signed_distance_against_brute_force(ob):
    rng = np.random.default_rng(1)
    for _ in range(300):
        a, b = rng.uniform(0, 1, 2), rng.uniform(0, 1, 2)
        if ob.crosses(a, b) != _dense_crosses(ob, a, b):
            # only segments grazing the boundary within the sampling resolution may disagree
            t = np.linspace(0, 1, 4001)[:, None]
            assert abs(ob.signed_distance(a + t * (b - a))[0].min()) < 1e-3
    # gradient of the signed distance by central differences (away from kinks)
    x = rng.uniform(0, 1, (50, 2))
    d, g = ob.signed_distance(x)
    h = 1e-6
    for k in range(2):
        e = np.zeros(2)
        e[k] = h
        fd = (ob.signed_distance(x + e)[0] - ob.signed_distance(x - e)[0]) / (2 * h)
        ok = np.abs(fd - g[:, k]) < 1e-4
        assert ok.mean() > 0.9  # a few points sit on a medial axis where the distance kinks


def test_polygon_distance_matches_dense_boundary():
    rng = np.random.default_rng(2)
    x = rng.uniform(0, 1, (200, 2))
    v = L_SHAPE.vertices
    t = np.linspace(0, 1, 2001)[:, None]
    boundary = np.vstack([v[i] + t * (v[(i + 1) % len(v)] - v[i]) for i in range(len(v))])
    dense = np.min(np.linalg.norm(x[:, None] - boundary[None], axis=-1), axis=1)
    d, _ = L_SHAPE.signed_distance(x)
    np.testing.assert_allclose(np.abs(d), dense, atol=1e-3)


def test_shortest_path_round_a_disc_in_closed_form():
    r = 0.2
    disc = Disc((0.5, 0.5), r)
    s, g = np.array([0.5, 0.0]), np.array([0.5, 1.0])
    path = shortest_path(s, g, (disc,), ((0, 1), (0, 1)))
    # two tangents of length sqrt(0.5^2 - r^2) and the arc between the tangent points
    tangent = math.sqrt(0.25 - r * r)
    arc = r * (math.pi - 2 * math.acos(r / 0.5))
    exact = 2 * tangent + arc
    assert exact <= path_length(path) <= exact * 1.0013  # the circumscribed 64-gon
    for a, b in zip(path[:-1], path[1:], strict=True):
        assert first_crossing(a, b, (disc,)) is None


def test_shortest_path_round_a_square_is_exact():
    s, g = np.array([0.55, 0.1]), np.array([0.55, 0.8])
    path = shortest_path(s, g, (SQUARE,), ((0, 1), (0, 1)))
    exact = 2 * math.hypot(0.15, 0.2) + 0.3  # via the corners (0.4, 0.3) and (0.4, 0.6)
    assert path_length(path) == pytest.approx(exact, rel=1e-6)


def test_world_refused_when_the_budget_cannot_go_round():
    disc = Disc((0.5, 0.5), 0.3)
    with pytest.raises(
        ProblemError, match=r"shortest feasible path around the obstacles, of length"
    ):
        RoverProblem(budget=15, obstacles=[disc])
    p = RoverProblem(budget=17, obstacles=[disc])
    assert p.min_budget > 14.0  # the straight line would need 14
    with pytest.raises(ProblemError, match="lies inside obstacle 0"):
        RoverProblem(obstacles=[Disc((1.0, 1.0), 0.1)])
    wall = Polygon([[0.0, 0.5], [1.0, 0.5], [1.0, 0.55], [0.0, 0.55]])
    with pytest.raises(ProblemError, match="no feasible path exists"):
        RoverProblem(obstacles=[wall])


@pytest.mark.parametrize(
    ("data", "match"),
    [
        ({"kind": "disc", "center": [0.5, 0.5], "radius": -1}, "Disc radius must be"),
        ({"kind": "disc", "center": [0.5], "radius": 0.1}, "Disc center must be a finite point"),
        ({"kind": "disc", "radius": 0.1}, "missing the key 'center'"),
        ({"kind": "polygon", "vertices": [[0, 0], [1, 1]]}, "at least 3 finite points"),
        ({"kind": "polygon", "vertices": [[0, 0], [1, 1], [2, 2]]}, "zero area"),
        ({"kind": "star"}, "an obstacle is a Disc, a Polygon or a dict"),
        ("disc", "an obstacle is a Disc"),
    ],
)
def test_bad_obstacles_get_clear_errors(data, match):
    with pytest.raises(ProblemError, match=match):
        obstacle_from_dict(data)


def test_obstacle_outside_the_domain_is_refused():
    with pytest.raises(ProblemError, match="wholly outside the domain"):
        RoverProblem(obstacles=[Disc((3.0, 3.0), 0.5)])


def test_grid_model_blocks_cells_and_edges_and_routes_round():
    p = RoverProblem(budget=40, obstacles=[SQUARE])
    model = GridModel.from_facts(p.make_facts())
    # the cell (5, 4) = (0.5, 0.4) is inside: nothing may start there; no move enters it
    assert all((5, 4, a) in model.blocked for a in ("N", "wait", "drill"))
    assert (5, 3, "N") in model.blocked and (4, 3, "NE") in model.blocked
    free = GridModel(n=11, goal_cell=(10, 10))
    assert model.cost_to_goal((5, 2)) > free.cost_to_goal((5, 2))
    # the Dijkstra costs against a brute-force Bellman-Ford over the same moves
    n, ctg = 11, {(i, j): math.inf for i in range(11) for j in range(11)}
    ctg[(10, 10)] = 0.0
    for _ in range(200):
        for (i, j), _c in list(ctg.items()):
            for a in ("N", "S", "E", "W", "NE", "NW", "SE", "SW"):
                nxt = model.apply((i, j), a)
                if model.in_bounds(nxt) and (i, j, a) not in model.blocked:
                    ctg[(i, j)] = min(ctg[(i, j)], model.cost(a) + ctg[nxt])
    for (i, j), c in ctg.items():
        assert model.cost_to_goal((i, j)) == pytest.approx(c) or (
            math.isinf(c) and math.isinf(model.cost_to_goal((i, j)))
        )
    assert n == model.n


def test_obstacle_term_gradient_by_finite_differences():
    term = ObstacleTerm([Disc((0.5, 0.5), 0.2), SQUARE], c=10.0, margin=0.05)
    rng = np.random.default_rng(3)
    x = rng.uniform(0.2, 0.8, (20, 2))
    u = np.zeros((19, 2))
    gx, _ = term.gradient(x, u)
    h = 1e-7
    fd = np.zeros_like(x)
    for t in range(len(x)):
        for k in range(2):
            e = np.zeros_like(x)
            e[t, k] = h
            fd[t, k] = (term.value(x + e, u) - term.value(x - e, u)) / (2 * h)
    np.testing.assert_allclose(gx, fd, atol=1e-4 * max(1.0, np.abs(fd).max()))


class _Straight(Planner):
    """Walks straight at the goal: the planner the simulator must stop at an obstacle."""

    name = "straight"

    def reset(self, facts, rng):
        self.f = facts

    def plan(self, state, belief):
        d = self.f.goal - state.position
        dist = float(np.linalg.norm(d))
        if dist < 1e-9:
            return Plan(())
        step = d if dist <= self.f.max_speed else d * (self.f.max_speed / dist)
        return Plan((Step(state.position + step, "spectrometer", 1.0),))


def test_simulator_refuses_a_crossing_step_and_keeps_the_readings():
    p = RoverProblem(budget=30, obstacles=[Disc((0.5, 0.5), 0.15)], start=(0.05, 0.05))
    r = run_episode(p, _Straight())
    assert r.status == "obstacle_stop"
    assert "planner 'straight'" in r.error and "across obstacle 0" in r.error
    assert len(r.observations) == len(r.trajectory) - 1 > 0
    assert r.metrics["final_rmse"] > 0  # the record is complete and scored


@pytest.mark.parametrize(
    ("method", "settings"),
    [
        ("gp-pto", {"max_iters": 15}),
        # the obstacles as constraints of the constrained descent instead of a penalty
        ("gp-pto", {"max_iters": 10, "descent": "constrained", "solver": "osqp"}),
        ("gp-pto-offline", {"max_iters": 200}),
        ("gp-pto-joint", {"max_iters": 15}),
        ("mcts-dpw", {"n_iterations": 50}),
        ("random", {}),
        ("ergodic", {"max_iters": 50}),
        ("ergodic-gp", {"max_iters": 10}),
        ("ergodic-gp", {"max_iters": 5, "descent": "constrained", "solver": "osqp"}),
    ],
)
def test_no_method_ever_crosses_an_obstacle(method, settings):
    obstacles = [Disc((0.5, 0.5), 0.15), Polygon([[0.15, 0.55], [0.35, 0.55], [0.35, 0.8]])]
    for seed in (0, 1):
        p = RoverProblem(budget=30, seed=seed, obstacles=obstacles, map_family="gp")
        r = run_episode(p, method, planner_settings=settings)
        assert r.status != "obstacle_stop", r.error
        for a, b in zip(r.trajectory[:-1], r.trajectory[1:], strict=True):
            assert first_crossing(a, b, p.obstacles) is None
        assert r.case["obstacles"][0]["kind"] == "disc"
