"""The goal as a hard requirement: the goal guard's walk, its repairs of plans, the refusal of a
world whose goal region cannot be reached, and every method ending inside the goal region on the
unit square, round a disc and on a rectangle in physical units."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from aippms_opt.cli import main
from aippms_opt.errors import ProblemError, RecordError
from aippms_opt.planners import BUILTIN_PLANNERS, Plan, Planner, RoverState, Step
from aippms_opt.planners.goal import GoalGuard
from aippms_opt.problems import Disc, RoverProblem, path_length
from aippms_opt.record import EpisodeRecord
from aippms_opt.simulate import run_episode

METHODS = BUILTIN_PLANNERS
RECTANGLE = {"bounds": ((0.0, 5000.0), (0.0, 4000.0)), "max_speed": 500.0}


def _facts(**world):
    return RoverProblem(**world).make_world().facts


def _state(p, spent, budget, step=0):
    p = np.asarray(p, dtype=float)
    return RoverState(p, float(spent), float(budget), step, p[None])


def _segment_enters(a, b, disc, samples=2001):
    """Whether the segment a -> b comes closer than the radius to the disc's centre, on a dense
    sample of its points (independent of the library's crossing test)."""
    t = np.linspace(0.0, 1.0, samples)[:, None]
    pts = a + t * (b - a)
    return bool((np.linalg.norm(pts - disc.center, axis=1) < disc.radius * (1 - 1e-6)).any())


def _count_steps_towards(p, goal, speed, radius):
    """Brute force: steps of at most ``speed`` straight at the goal until within ``radius``."""
    k = 0
    while np.linalg.norm(goal - p) > radius:
        d = goal - p
        p = p + d * min(1.0, speed / np.linalg.norm(d))
        k += 1
    return k


@pytest.mark.parametrize("world", [{}, RECTANGLE], ids=["unit", "rectangle"])
def test_the_walk_without_obstacles_costs_the_least_any_planner_spends(world):
    facts = _facts(**world)
    guard = GoalGuard(facts)
    rng = np.random.default_rng(0)
    radius = 0.05 * facts.scale
    for p in rng.uniform(facts.lower, facts.upper, (50, 2)):
        walk = guard.walk(p)
        gap = max(np.linalg.norm(p - facts.goal) - radius, 0.0)
        # the speed rule: no planner moves gap on less than gap / max_speed * step_cost
        assert guard.energy_needed(p) == pytest.approx(gap / facts.max_speed, rel=1e-5, abs=1e-5)
        assert len(walk) == _count_steps_towards(p, facts.goal, facts.max_speed, radius)
        if len(walk):
            moves = np.linalg.norm(np.diff(np.vstack([p, walk]), axis=0), axis=1)
            assert moves.max() <= facts.max_speed * (1 + 1e-12)
            assert np.linalg.norm(walk[-1] - facts.goal) <= radius


@pytest.mark.parametrize("seed", range(4))
def test_the_walk_round_discs_never_enters_one_and_ends_in_the_goal_region(seed):
    rng = np.random.default_rng(seed)
    discs = []
    while len(discs) < 3:
        c, r = rng.uniform(0.2, 0.8, 2), float(rng.uniform(0.03, 0.15))
        if min(np.linalg.norm(c - 0.05), np.linalg.norm(c - 1.0)) > r + 0.1:
            discs.append(Disc(c, r))
    facts = _facts(budget=60, start=(0.05, 0.05), obstacles=discs)
    guard = GoalGuard(facts)
    for p in [np.array([0.05, 0.05]), *rng.uniform(0.0, 1.0, (10, 2))]:
        if any(np.linalg.norm(p - d.center) < d.radius + 0.01 for d in discs):
            continue
        if np.linalg.norm(p - facts.goal) <= 0.05:
            assert len(guard.walk(p)) == 0
            continue
        walk = np.vstack([p, guard.walk(p)])
        moves = np.linalg.norm(np.diff(walk, axis=0), axis=1)
        assert moves.max() <= facts.max_speed * (1 + 1e-12)
        for a, b in zip(walk[:-1], walk[1:], strict=True):
            assert not any(_segment_enters(a, b, d) for d in discs)
        assert np.linalg.norm(walk[-1] - facts.goal) <= 0.05


def test_a_step_that_puts_the_goal_out_of_reach_is_replaced():
    facts = _facts(budget=30)
    guard = GoalGuard(facts)
    # at (0.5, 0.5) with 6.6 energy units left: the goal region is 0.657 away, 6.6 units
    # move the rover 0.66
    state = _state([0.5, 0.5], 23.4, 30, step=23)
    away = Plan((Step([0.45, 0.45], "spectrometer", 1.0),))
    fixed = guard.guard(state, away)
    assert fixed.info["goal_guard"] == "replaced" and len(fixed.steps) == 1
    assert np.allclose(fixed.steps[0].position, 0.5 + 0.1 / math.sqrt(2))
    # a drill there costs 4: 2.6 units would be left, not enough either
    drill = Plan((Step([0.55, 0.55], "drill", 4.0),))
    assert guard.guard(state, drill).info["goal_guard"] == "replaced"
    # a step that keeps the goal region in reach is kept as it is
    towards = Plan((Step([0.57, 0.57], "spectrometer", 1.0),))  # 5.58 of 5.6 units left
    assert guard.guard(state, towards) is towards


def test_a_plan_that_stops_outside_the_goal_region_is_finished_with_the_walk():
    facts = _facts(budget=30)
    guard = GoalGuard(facts)
    state = _state([0.8, 0.7], 20, 30, step=20)
    plan = guard.guard(state, Plan(()))
    assert plan.open_loop and plan.info["goal_guard"] == "stopped"
    assert np.linalg.norm(plan.steps[-1].position - facts.goal) <= 0.05
    assert plan.cost == pytest.approx((np.linalg.norm([0.2, 0.3]) - 0.05) / 0.1, rel=1e-5)
    # inside the goal region an empty plan stays empty
    assert guard.guard(_state([0.97, 0.98], 20, 30), Plan(())).steps == ()


def test_an_open_loop_plan_ending_outside_is_extended_and_one_going_astray_cut():
    facts = _facts(budget=30)
    guard = GoalGuard(facts)
    state = _state([0.6, 0.6], 20, 30, step=20)
    short = Plan(tuple(Step([0.6 + 0.05 * k, 0.6], "spectrometer", 1.0) for k in (1, 2)), True)
    plan = guard.guard(state, short)
    assert plan.info["goal_guard"] == "extended" and plan.steps[:2] == short.steps
    assert np.linalg.norm(plan.steps[-1].position - facts.goal) <= 0.05 and plan.cost <= 10
    astray = Plan(tuple(Step([0.6 - 0.1 * k, 0.6], "spectrometer", 1.0) for k in (1, 2, 3)), True)
    plan = guard.guard(state, astray)
    assert plan.info["goal_guard"] == "replaced" and plan.steps[0] == astray.steps[0]
    assert np.linalg.norm(plan.steps[-1].position - facts.goal) <= 0.05 and plan.cost <= 10


def test_a_world_whose_goal_region_no_walk_reaches_is_refused():
    # the shortest path (1.42) squeezes between two discs; the walks cost at most its length
    discs = [
        Disc((0.7854, 0.346891), 0.238315),
        Disc((0.353666, 0.445111), 0.0702163),
        Disc((0.766977, 0.803507), 0.199694),
    ]
    problem = RoverProblem(budget=15, start=(0.05, 0.05), obstacles=discs)
    guard = GoalGuard(problem.make_world().facts)
    need = guard.energy_needed(np.array([0.05, 0.05]))
    assert need <= (path_length(problem.shortest_path) - 0.05) / 0.1 + 1e-6 <= problem.min_budget
    guard.check_world()  # every world RoverProblem accepts passes
    with pytest.raises(ProblemError, match=r"cannot be reached from the start .* costs 13\.\d+"):
        guard.check_world(budget=13)
    # and run_episode refuses a world built from such facts before any step
    world = problem.make_world()
    tight = dataclasses.replace(world, facts=dataclasses.replace(world.facts, budget=13.0))
    with pytest.raises(ProblemError, match="cannot be reached"):
        run_episode(tight, "gp-pto-offline")


def test_the_guard_changes_no_episode_that_reaches_the_goal_by_itself():
    """Without obstacles a step the guard replaces is one after which the goal region is out of
    reach: a guarded episode equals the unguarded one whenever that ends in the goal region."""
    for method in ("gp-pto", "ergodic", "mcts-dpw", "lawnmower"):
        problem = RoverProblem(budget=30, sigma_s=0.5, seed=101)
        free = run_episode(problem, method, goal_guard=False, evaluate=False)
        guarded = run_episode(problem, method, evaluate=False)
        assert free.goal_reached
        assert guarded.goal_guard == []
        np.testing.assert_array_equal(guarded.trajectory, free.trajectory)
        assert guarded.drills == free.drills


@pytest.mark.parametrize("world", [{}, RECTANGLE], ids=["unit", "rectangle"])
def test_an_open_loop_plan_that_ends_short_is_finished_by_the_guard(world):
    problem = RoverProblem(budget=30, sigma_s=0.5, seed=101, **world)
    free = run_episode(problem, "gp-pto-offline", goal_guard=False, evaluate=False)
    guarded = run_episode(problem, "gp-pto-offline", evaluate=False)
    assert guarded.goal_reached and guarded.status == "completed"
    if not free.goal_reached:  # the planner alone misses: the guard stepped in
        assert guarded.goal_guard


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize(
    "world",
    [{}, {"obstacles": [Disc((0.5, 0.5), 0.1)]}, RECTANGLE],
    ids=["unit", "disc", "rectangle"],
)
def test_every_method_ends_in_the_goal_region(method, world):
    problem = RoverProblem(budget=30, sigma_s=0.5, seed=102, **world)
    record = run_episode(problem, method, evaluate=False)
    scale = problem.make_facts().scale
    assert record.status == "completed", record.error
    assert np.linalg.norm(record.trajectory[-1] - problem.goal) <= 0.05 * scale


def test_the_record_keeps_where_the_guard_stepped_in():
    record = run_episode(RoverProblem(budget=15, seed=3), "random")
    data = record.to_dict()
    assert record.goal_guard == [] and "goal_guard" not in data  # saved only when not empty
    data["goal_guard"] = [{"step": 4, "action": "stopped"}]
    assert EpisodeRecord.from_dict(data).to_dict()["goal_guard"] == data["goal_guard"]
    data["goal_guard"] = [{"step": 0, "action": "teleported"}]
    with pytest.raises(RecordError, match="goal_guard must be a list"):
        EpisodeRecord.from_dict(data)


def test_drilling_in_place_until_the_goal_is_lost_is_cut_by_the_guard():
    class Driller(Planner):
        name = "driller"

        def reset(self, facts, rng):
            pass

        def plan(self, state, belief):
            return Plan((Step(state.position, "drill", 4.0),) * 50, open_loop=True)

    record = run_episode(RoverProblem(budget=22, seed=0), Driller())
    # 22 units: two drills (8) leave 14, enough for the walk (about 13.4); a third would not
    assert record.goal_guard == [{"step": 0, "action": "replaced"}]
    assert record.n_drills == 2 and record.status == "completed" and record.goal_reached


def test_the_own_map_command_on_a_field_in_metres_ends_in_the_goal_region(tmp_path, capsys):
    """The command line's own-map example (a 4000 x 4000 m field, hyperparameters learned) once
    ended 282 m from its goal; the goal region is 0.05 of the longer side, 200 m."""
    xx, yy = np.meshgrid(np.linspace(0, 1, 40), np.linspace(0, 1, 40), indexing="ij")
    np.save(tmp_path / "dem.npy", 1200 + 300 * np.sin(3 * xx) * np.cos(2 * yy) + 50 * xx)
    argv = ["run", "--field", str(tmp_path / "dem.npy"), "--bounds", "0,4000,0,4000"]
    argv += ["--start", "200,200", "--goal", "3800,3800", "--hyperparameters", "learn"]
    argv += ["--belief-mean", "constant", "--out", str(tmp_path / "run"), "--no-plot"]
    assert main(argv) == 0, capsys.readouterr().err
    record = EpisodeRecord.load(tmp_path / "run" / "episode.json")
    assert record.status == "completed" and record.goal_reached
    assert np.linalg.norm(record.trajectory[-1] - np.array([3800.0, 3800.0])) <= 200.0
