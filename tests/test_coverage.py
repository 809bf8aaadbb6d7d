"""The coverage baselines (``lawnmower``, ``spiral``): budget, speed, goal, obstacles, and the
pattern choice against a brute-force search valued by an independent dense posterior."""

from __future__ import annotations

import math

import numpy as np
import pytest

from aippms_opt.errors import PlannerError
from aippms_opt.gp import GPBelief
from aippms_opt.kernels import SquaredExponential
from aippms_opt.planners import make_planner
from aippms_opt.planners.base import RoverState
from aippms_opt.planners.coverage import (
    CoverageSettings,
    best_coverage,
    place_drills,
    variance_score,
)
from aippms_opt.planners.coverage_paths import (
    coverage_paths,
    lawnmower_waypoints,
    pattern_path,
    resample,
    spiral_waypoints,
)
from aippms_opt.problems import Disc, Field, Polygon, RoverProblem, generate_gp_map
from aippms_opt.problems.obstacles import path_length
from aippms_opt.simulate import make_belief, run_episode

PATTERNS = ("lawnmower", "spiral")
RECT = Field(generate_gp_map(11, 4), ((0.0, 3.0), (0.0, 2.0)))
WORLDS = {
    "unit b30": RoverProblem(budget=30, sigma_s=0.5, seed=1),
    "unit b60": RoverProblem(budget=60.5, sigma_s=0.1, seed=2),
    "3x2 rectangle": RoverProblem(
        budget=45, sigma_s=0.5, seed=3, field=RECT, max_speed=0.3, goal=None, start=(0.1, 0.05)
    ),
    "disc": RoverProblem(budget=40, sigma_s=0.5, seed=4, obstacles=(Disc((0.5, 0.5), 0.18),)),
}


def _check_episode(problem: RoverProblem, record) -> None:
    facts = problem.make_facts()
    assert record.status == "completed" and record.goal_reached
    np.testing.assert_allclose(record.trajectory[-1], facts.goal, atol=1e-12)
    # the budget: every affordable step taken, never more than b
    assert record.budget_spent <= facts.budget + 1e-9
    assert facts.budget - record.budget_spent < facts.step_cost - 1e-9
    steps = np.linalg.norm(np.diff(record.trajectory, axis=0), axis=1)
    n_drills = len(record.drills)
    assert len(steps) == math.floor(
        (facts.budget - n_drills * facts.drill_cost) / facts.step_cost + 1e-9
    )
    assert steps.max() <= facts.max_speed * (1 + 1e-9)
    lo, hi = facts.lower, facts.upper
    assert np.all(record.trajectory >= lo - 1e-12) and np.all(record.trajectory <= hi + 1e-12)
    for a, b in zip(record.trajectory[:-1], record.trajectory[1:], strict=True):
        assert not any(ob.crosses(a, b) for ob in facts.obstacles)


@pytest.mark.parametrize("pattern", PATTERNS)
@pytest.mark.parametrize("world", sorted(WORLDS))
def test_reaches_the_goal_with_the_budget_exact_and_the_speed_held(pattern, world):
    problem = WORLDS[world]
    record = run_episode(problem, pattern)
    _check_episode(problem, record)
    assert record.drills == []


def test_legs_are_tried_along_both_sides_of_a_rectangle():
    problem = WORLDS["3x2 rectangle"]
    facts = problem.make_facts()
    cands = coverage_paths("lawnmower", facts, facts.start, facts.goal, 45)
    assert {c.axis for c in cands} == {0, 1}
    legs_x = lawnmower_waypoints(facts.domain, 0, 4, 0.5)
    # legs along x: constant y per leg, cell-centred on [0, 2]
    np.testing.assert_allclose(legs_x[::2, 1], [0.25, 0.75, 1.25, 1.75])
    np.testing.assert_allclose(legs_x[::2, 1], legs_x[1::2, 1])
    legs_y = lawnmower_waypoints(facts.domain, 1, 3, 0.5)
    np.testing.assert_allclose(legs_y[::2, 0], [0.5, 1.5, 2.5])


def test_spiral_waypoints_turn_inwards_without_crossing_themselves():
    pts = spiral_waypoints(((0.0, 1.0), (0.0, 1.0)), 1, 3, 0.5)
    seg = np.diff(pts, axis=0)
    assert np.all((np.abs(seg[:, 0]) < 1e-15) | (np.abs(seg[:, 1]) < 1e-15))  # axis-parallel
    lengths = np.abs(seg).sum(axis=1)
    assert np.all(np.diff(lengths[1:]) <= 1e-12)  # each side no longer than the one before
    # no two segments meet except consecutive ones at their shared corner
    for i in range(len(seg)):
        for j in range(i + 2, len(seg)):
            assert not _segments_meet(pts[i], pts[i + 1], pts[j], pts[j + 1]), (i, j)
    # the innermost ring's sides are one spacing (1 / 6) from each other
    assert lengths[-1] == pytest.approx(1 / 6, rel=1e-12)


def _segments_meet(a, b, c, d) -> bool:
    """Whether two axis-parallel segments share a point (their bounding boxes overlap)."""
    lo1, hi1 = np.minimum(a, b), np.maximum(a, b)
    lo2, hi2 = np.minimum(c, d), np.maximum(c, d)
    return bool(np.all(lo1 <= hi2 + 1e-12) and np.all(lo2 <= hi1 + 1e-12))


def _dense_score(belief: GPBelief, facts, points: np.ndarray) -> float:
    """Summed posterior variance at the lattice after readings at ``points`` (a dense solve)."""
    post = belief.conditioned(points, np.zeros(len(points)), facts.spectrometer.noise_var)
    _, cov = post.predict(facts.lattice, full_cov=True)
    return float(np.trace(cov))


@pytest.mark.parametrize("pattern", PATTERNS)
def test_pattern_choice_equals_a_brute_force_search(pattern):
    """Every leg count and orientation (and inset) valued by a dense posterior: the planner's
    choice is the minimum."""
    problem = RoverProblem(budget=36, sigma_s=0.5, seed=5)
    facts = problem.make_facts()
    belief = make_belief(0.1, 1.0)
    belief.add([0.3, 0.7], 0.2, 0.25)  # some data, so the objective is not the prior's
    settings = CoverageSettings(variance_objective="lattice", refine=0)
    T = 36
    best, scored = best_coverage(pattern, facts, belief, facts.start, T, settings)
    # brute force: every (axis, legs, inset) the geometry allows, plus the direct line
    brute = {}
    corners = lawnmower_waypoints if pattern == "lawnmower" else spiral_waypoints
    for axis in (0, 1):
        for inset in settings.insets:
            for legs in range(1, settings.max_legs + 1):
                path = pattern_path(
                    corners(facts.domain, axis, legs, inset), facts.start, facts.goal, facts
                )
                if path_length(path) <= T * facts.max_speed:
                    brute[(axis, legs, inset)] = _dense_score(belief, facts, resample(path, T))
    assert {k[1] for k in brute} >= {1, 2} and {k[0] for k in brute} == {0, 1}
    direct = np.linspace(facts.start, facts.goal, T + 1)[1:]
    brute[("direct",)] = _dense_score(belief, facts, direct)
    key = min(brute, key=brute.get)
    chosen = (
        ("direct",)
        if best.path.pattern == "direct"
        else (best.path.axis, best.path.legs, best.path.inset)
    )
    assert chosen == key
    assert best.value == pytest.approx(brute[key], rel=1e-9)
    assert len(scored) == len(brute)


def test_inset_refinement_never_loses_to_the_grid_and_still_fits():
    facts = RoverProblem(budget=30, sigma_s=0.1, seed=1).make_facts()
    belief = make_belief(0.1, 1.0)
    grid, _ = best_coverage("lawnmower", facts, belief, facts.start, 30, CoverageSettings(refine=0))
    fine, scored = best_coverage("lawnmower", facts, belief, facts.start, 30, CoverageSettings())
    assert fine.value <= grid.value
    assert fine.path.length <= 30 * facts.max_speed
    steps = np.linalg.norm(np.diff(np.vstack([facts.start, fine.points]), axis=0), axis=1)
    assert steps.max() <= facts.max_speed * (1 + 1e-12)
    # the refined value is the score of its own points, valued afresh
    noise = np.full(30, facts.spectrometer.noise_var)
    assert fine.value == pytest.approx(variance_score(facts, belief)(fine.points, noise), rel=1e-9)
    # the refinement searched off the grid (the grid's insets are multiples of 0.25)
    assert fine.path.inset * 4 != round(fine.path.inset * 4)


def test_integrated_objective_matches_a_fine_quadrature():
    facts = RoverProblem(budget=30, sigma_s=0.5, seed=1).make_facts()
    belief = make_belief(0.1, 1.0)
    best, _ = best_coverage("lawnmower", facts, belief, facts.start, 30, CoverageSettings())
    post = belief.conditioned(best.points, np.zeros(30), facts.spectrometer.noise_var)
    g = (np.arange(400) + 0.5) / 400  # midpoint rule, 400 x 400
    X = np.column_stack([np.repeat(g, 400), np.tile(g, 400)])
    _, var = post.predict(X)
    assert best.value == pytest.approx(var.mean(), rel=1e-4)


@pytest.mark.parametrize("pattern", PATTERNS)
def test_never_crosses_obstacles(pattern):
    obstacles = (
        Disc((0.35, 0.55), 0.12),
        Polygon(np.array([[0.6, 0.2], [0.85, 0.25], [0.75, 0.45]])),
    )
    problem = RoverProblem(budget=50, sigma_s=0.5, seed=6, obstacles=obstacles)
    record = run_episode(problem, pattern)
    _check_episode(problem, record)


def test_drills_are_placed_greedily_and_paid_for():
    problem = RoverProblem(budget=40, sigma_s=1.0, seed=7)
    record = run_episode(problem, "lawnmower", planner_settings={"drills": 2})
    _check_episode(problem, record)
    assert len(record.drills) == 2
    sensors = [o.sensor for o in record.observations]
    assert sensors.count("drill") == 2
    assert len(record.trajectory) - 1 == 40 - 2 * 3
    # the first drill is the best single drill (a dense solve over every point)
    facts = problem.make_facts()
    belief = make_belief(0.1, 1.0)
    pts = np.linspace(facts.start, facts.goal, 13)[1:]
    one = place_drills(facts, belief, pts, 1)
    values = []
    for i in range(len(pts)):
        noise = np.full(len(pts), facts.spectrometer.noise_var)
        noise[i] = facts.drill.noise_var
        post = belief.conditioned(pts, np.zeros(len(pts)), noise)
        values.append(float(np.trace(post.predict(facts.lattice, full_cov=True)[1])))
    assert one == (int(np.argmin(values)) + 1,)


def test_non_se_belief_is_valued_on_the_lattice():
    facts = RoverProblem(budget=30, sigma_s=0.5, seed=1).make_facts()
    from aippms_opt.kernels import Matern

    belief = GPBelief(Matern(length_scale=0.1, nu=2.5))
    best, _ = best_coverage("lawnmower", facts, belief, facts.start, 30, CoverageSettings())
    assert best.value == pytest.approx(_dense_score(belief, facts, best.points), rel=1e-9)
    assert isinstance(make_belief(0.1, 1.0).kernel, SquaredExponential)


def test_plan_is_open_loop_and_then_empty():
    problem = RoverProblem(budget=30, sigma_s=0.5, seed=1)
    facts = problem.make_facts()
    planner = make_planner("lawnmower")
    planner.reset(facts, np.random.default_rng(0))
    state = RoverState(facts.start, 0.0, facts.budget, 0, facts.start[None])
    plan = planner.plan(state, make_belief(0.1, 1.0))
    assert plan.open_loop and len(plan) == 30 and plan.cost == 30.0
    assert plan.info["pattern"] in ("lawnmower", "direct") and plan.info["legs"] >= 0
    assert len(planner.plan(state, make_belief(0.1, 1.0))) == 0


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        ({"axes": ("z",)}, "axes must be"),
        ({"axes": ()}, "axes must be"),
        ({"insets": (-1.0,)}, "insets must be"),
        ({"insets": ()}, "insets must be"),
        ({"max_legs": 0}, "max_legs"),
        ({"drills": -1}, "drills"),
        ({"variance_objective": "ergodic"}, "variance_objective must be"),
        ({"legs": 3}, "unknown CoverageSettings setting"),
    ],
)
def test_bad_settings_are_refused(overrides, match):
    with pytest.raises(PlannerError, match=match):
        make_planner("lawnmower", **overrides)


def test_too_many_drills_for_the_budget_is_a_clear_error():
    problem = RoverProblem(budget=20, sigma_s=0.5, seed=1)
    with pytest.raises(PlannerError, match="no path from"):
        run_episode(problem, "lawnmower", planner_settings={"drills": 6})
