"""The grid baselines: Random and MCTS-DPW (docs/method.md §4), and their shared grid steps."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from aippms_opt.errors import PlannerError
from aippms_opt.gp import GPBelief
from aippms_opt.planners import RoverState, make_planner
from aippms_opt.planners.grid_common import GridWorld, build_settings
from aippms_opt.planners.mcts import MCTSDPWPlanner, MCTSSettings, rank_one_update
from aippms_opt.planners.random_walk import RandomPlanner, RandomSettings
from aippms_opt.problems import GRID_ACTIONS, RoverProblem, RoverWorld, lattice_points
from aippms_opt.simulate import run_episode

LATTICE = lattice_points(11)


def lattice_trace(record) -> float:
    """Summed posterior variance over the 121 lattice points after replaying the readings."""
    belief = GPBelief()
    for o in record.observations:
        belief.add(np.array(o.x), o.value, o.noise_var)
    return belief.posterior_trace(LATTICE)


def state_at(position, spent=0.0, budget=60.0, step=0) -> RoverState:
    p = np.asarray(position, dtype=float)
    return RoverState(p, spent, budget, step, p[None, :])


def check_episode(record, budget: float, facts) -> None:
    """Budget never exceeded, every step within the speed limit, ends at the goal."""
    spent = [o.budget_spent for o in record.observations]
    assert spent[-1] <= budget + 1e-9
    assert np.all(np.diff(spent) > 0)
    costs = np.diff(np.r_[0.0, spent])
    moves = np.linalg.norm(np.diff(record.trajectory, axis=0), axis=1)
    assert np.all(moves <= facts.max_speed * costs / facts.step_cost * (1 + 1e-9))
    assert record.goal_reached
    assert np.linalg.norm(record.trajectory[-1] - facts.goal) <= 1e-12


# ---------------------------------------------------------------------------------------------
# grid steps and settings


def test_first_move_from_jittered_start_is_stretched_to_the_speed_limit():
    facts = RoverProblem(budget=30, start=(0.003, 0.045)).make_facts()
    grid = GridWorld(facts)
    cell = grid.model.cell_of(facts.start)
    assert cell == (0, 0)
    east = grid.resolve(facts.start, cell, "E")
    dist = math.dist(facts.start, (0.1, 0.0))
    assert dist > 0.1
    assert east.step.cost == pytest.approx(dist / facts.max_speed)
    assert np.array_equal(east.step.position, [0.1, 0.0]) and east.cell == (1, 0)
    north = grid.resolve(facts.start, cell, "N")  # shorter than 0.1: the grid cost
    assert north.step.cost == 1.0
    wait, drill = grid.resolve(facts.start, cell, "wait"), grid.resolve(facts.start, cell, "drill")
    assert np.array_equal(wait.step.position, facts.start) and wait.step.cost == 1.0
    assert drill.step.sensor == "drill" and drill.step.cost == 3.0 and drill.cell == (0, 0)


def test_on_lattice_moves_cost_their_grid_cost():
    facts = RoverProblem(budget=30).make_facts()
    grid = GridWorld(facts)
    gs = grid.resolve(np.array([0.3, 0.4]), (3, 4), "NE")
    assert gs.step.cost == math.sqrt(2) and gs.cell == (4, 5)


def test_feasible_steps_keep_the_goal_reachable():
    facts = RoverProblem(budget=30).make_facts()
    grid = GridWorld(facts)
    # from (8, 8) the goal is 2 sqrt(2) away; with 3 units left only moves towards it (or
    # sideways on the diagonal-first path) survive
    left = 2 * math.sqrt(2) + 0.5
    actions = {gs.action for gs in grid.feasible(np.array([0.8, 0.8]), (8, 8), left)}
    assert actions == {"NE"}
    assert grid.feasible(np.array([1.0, 1.0]), (10, 10), 0.9) == []


def test_grid_planners_reject_lattices_coarser_than_the_speed_limit():
    facts = RoverProblem(budget=30, n=6).make_facts()
    with pytest.raises(PlannerError, match="lattice spacing"):
        GridWorld(facts)
    with pytest.raises(PlannerError, match="max_speed"):
        RandomPlanner().reset(facts, np.random.default_rng(0))


def test_build_settings_rejects_unknown_names_and_wrong_types():
    with pytest.raises(PlannerError, match="valid settings are"):
        build_settings(MCTSSettings, None, {"depht": 3})
    with pytest.raises(PlannerError, match="must be a MCTSSettings"):
        MCTSDPWPlanner(settings={"depth": 3})
    assert MCTSDPWPlanner(depth=3).settings.depth == 3
    assert MCTSDPWPlanner(MCTSSettings(depth=2), n_iterations=7).settings == MCTSSettings(2, 7)


@pytest.mark.parametrize(
    "bad",
    [
        {"depth": 0},
        {"depth": 2.5},
        {"n_iterations": True},
        {"exploration_constant": -1.0},
        {"k_state": 0.0},
        {"alpha_state": 1.5},
        {"alpha_action": -0.1},
        {"discount": 0.0},
        {"discount": 1.2},
        {"final_action": "best"},
    ],
)
def test_mcts_settings_are_validated(bad):
    with pytest.raises(PlannerError):
        MCTSSettings(**bad)


def test_random_settings_are_validated():
    with pytest.raises(PlannerError, match="allow_drill"):
        RandomSettings(allow_drill="yes")


@pytest.mark.parametrize("name", ["random", "mcts-dpw"])
def test_planners_need_reset_and_a_generator(name):
    planner = make_planner(name)
    assert planner.name == name
    with pytest.raises(PlannerError, match="reset"):
        planner.plan(state_at((0.0, 0.0)), GPBelief())
    facts = RoverProblem(budget=30).make_facts()
    with pytest.raises(PlannerError, match="Generator"):
        planner.reset(facts, 0)


# ---------------------------------------------------------------------------------------------
# Random


@pytest.mark.parametrize("budget", [30, 60, 100])
@pytest.mark.parametrize("seed", [0, 1])
def test_random_stays_within_budget_and_reaches_goal(budget, seed):
    problem = RoverProblem(budget=budget, sigma_s=0.5, seed=seed)
    record = run_episode(problem, "random", evaluate=False)
    check_episode(record, budget, problem.make_facts())
    # the walk stops only when not even a wait fits
    assert budget - record.observations[-1].budget_spent < 1.0


def test_random_is_deterministic_for_a_seed():
    problem = RoverProblem(budget=60, seed=3)
    a = run_episode(problem, "random", evaluate=False)
    b = run_episode(problem, "random", evaluate=False)
    np.testing.assert_array_equal(a.trajectory, b.trajectory)
    assert a.drills == b.drills
    other = run_episode(RoverProblem(budget=60, seed=4), "random", evaluate=False)
    assert len(other.trajectory) != len(a.trajectory) or not np.array_equal(
        other.trajectory[1:], a.trajectory[1:]
    )


def test_random_chooses_uniformly_among_feasible_actions():
    facts = RoverProblem(budget=60).make_facts()
    planner = RandomPlanner()
    planner.reset(facts, np.random.default_rng(7))
    state = state_at((0.5, 0.5))
    counts = dict.fromkeys(GRID_ACTIONS, 0)
    for _ in range(3000):
        counts[planner.plan(state, GPBelief()).info["action"]] += 1
    assert stats.chisquare(list(counts.values())).pvalue > 1e-3


def test_random_without_drill_or_wait():
    facts = RoverProblem(budget=60).make_facts()
    planner = RandomPlanner(allow_drill=False, allow_wait=False)
    planner.reset(facts, np.random.default_rng(0))
    seen = {planner.plan(state_at((0.5, 0.5)), GPBelief()).info["action"] for _ in range(300)}
    assert seen == set(GRID_ACTIONS) - {"drill", "wait"}


def test_too_small_budget_is_refused_and_a_short_state_heads_for_the_goal():
    problem = RoverProblem(budget=14.0, seed=0)  # the grid path needs 10 sqrt(2) > 14
    with pytest.raises(PlannerError, match=r"costs 14\.14 energy units at n = 11"):
        RandomPlanner().reset(problem.make_facts(), np.random.default_rng(0))
    # a state with less energy left than the path needs (handed in by hand): head for the goal
    facts = RoverProblem(budget=60.0, seed=0).make_facts()
    planner = RandomPlanner()
    planner.reset(facts, np.random.default_rng(0))
    plan = planner.plan(state_at(facts.start, budget=14.0), GPBelief())
    assert plan.info["goal_reachable"] is False and plan.info["action"] == "NE"


# ---------------------------------------------------------------------------------------------
# MCTS-DPW: the belief algebra


def test_rank_one_update_matches_gp_conditioning():
    rng = np.random.default_rng(0)
    belief = GPBelief()
    belief.add(np.array([0.33, 0.71]), 0.4, 0.25)
    mean, cov = belief.predict(LATTICE, full_cov=True)
    reference = belief.copy()
    for k, noise in zip(rng.integers(0, 121, 6), [0.25, 1e-9, 0.01, 1.0, 1e-9, 0.25], strict=True):
        y = float(rng.normal())
        mean, cov, drop = rank_one_update(mean, cov, int(k), y, noise)
        before = reference.posterior_trace(LATTICE)
        reference.add(LATTICE[k], y, noise)
        m_ref, c_ref = reference.predict(LATTICE, full_cov=True)
        np.testing.assert_allclose(mean, m_ref, atol=1e-7)
        np.testing.assert_allclose(cov, c_ref, atol=1e-7)
        assert drop == pytest.approx(before - reference.posterior_trace(LATTICE), abs=1e-7)


def test_tree_nodes_hold_the_posterior_of_their_sampled_readings():
    problem = RoverProblem(budget=60, sigma_s=0.5, seed=1)
    facts = problem.make_facts()
    planner = MCTSDPWPlanner()
    planner.reset(facts, np.random.default_rng(3))
    belief = GPBelief()
    belief.add(np.array([0.2, 0.2]), 0.5, 0.25)
    planner.plan(state_at((0.2, 0.2)), belief)
    node, path = planner.last_root, []
    while node.children and node.children[0].outcomes:
        node = max(node.children, key=lambda a: a.n).outcomes[0][0]
        path.append(node.reading)
    assert len(path) >= 2
    ref = belief.copy()
    for k, y, noise in path:
        ref.add(LATTICE[k], y, noise)
    m_ref, c_ref = ref.predict(LATTICE, full_cov=True)
    mean, cov = belief.predict(LATTICE, full_cov=True)
    np.testing.assert_allclose(node.mean, m_ref, atol=1e-7)
    np.testing.assert_allclose(cov - node.V @ node.V.T, c_ref, atol=1e-7)


# ---------------------------------------------------------------------------------------------
# MCTS-DPW: the search


def test_depth_one_search_picks_the_greedy_variance_reduction():
    facts = RoverProblem(budget=60, sigma_s=0.5).make_facts()
    belief = GPBelief()
    for x, y in (([0.4, 0.5], 0.3), ([0.6, 0.4], 0.1), ([0.5, 0.7], 0.8)):
        belief.add(np.array(x), y, 0.25)
    state = state_at((0.5, 0.5), spent=10.0)
    planner = MCTSDPWPlanner(depth=1, n_iterations=30, final_action="q")
    planner.reset(facts, np.random.default_rng(0))
    plan = planner.plan(state, belief)
    before = belief.posterior_trace(LATTICE)
    grid = GridWorld(facts)
    drops = {}
    for gs in grid.feasible(state.position, (5, 5), state.budget_left):
        noise = facts.sensor(gs.step.sensor).noise_var
        after = belief.conditioned(gs.step.position[None], [0.0], [noise]).posterior_trace(LATTICE)
        drops[gs.action] = before - after
    assert set(plan.info["q"]) == set(drops)  # every feasible action was tried
    for a, q in plan.info["q"].items():
        assert q == pytest.approx(drops[a], abs=1e-7)
    assert plan.info["action"] == max(drops, key=drops.get)


def test_progressive_widening_bounds_the_outcomes():
    facts = RoverProblem(budget=60, sigma_s=0.5).make_facts()
    for k_state, exact in ((0.5, False), (1e6, True)):
        planner = MCTSDPWPlanner(k_state=k_state)
        planner.reset(facts, np.random.default_rng(1))
        planner.plan(state_at((0.5, 0.5)), GPBelief())
        root = planner.last_root
        assert sum(a.n for a in root.children) == 100 == root.total_n
        assert len(root.children) == len(GRID_ACTIONS)  # k_action = 10000 tries every action
        for a in root.children:
            if exact:  # a new reading on every visit
                assert len(a.outcomes) == a.n
            else:  # a new reading only while #outcomes <= 0.5 n^0.5
                assert 1 <= len(a.outcomes) <= 1 + math.floor(0.5 * max(a.n - 1, 0) ** 0.5)


def test_final_action_rule():
    facts = RoverProblem(budget=60, sigma_s=0.5).make_facts()
    for rule, key in (("visits", "visits"), ("q", "q")):
        planner = MCTSDPWPlanner(final_action=rule)
        planner.reset(facts, np.random.default_rng(2))
        plan = planner.plan(state_at((0.5, 0.5)), GPBelief())
        scores = plan.info[key]
        assert scores[plan.info["action"]] == max(scores.values())


def test_mcts_plan_does_not_depend_on_the_true_map():
    problem = RoverProblem(budget=60, sigma_s=0.5, seed=2)
    world_a = problem.make_world()
    world_b = problem.make_world(true_map=np.random.default_rng(9).uniform(0, 1, (11, 11)))
    assert not np.array_equal(world_a.true_map, world_b.true_map)
    assert not hasattr(world_a.facts, "true_map")
    belief = GPBelief()
    belief.add(np.array([0.1, 0.0]), 0.2, 0.25)
    plans = []
    for world in (world_a, world_b):
        planner = MCTSDPWPlanner()
        planner.reset(world.facts, np.random.default_rng(5))
        plans.append(planner.plan(state_at((0.1, 0.0), spent=1.0), belief))
    (a,), (b,) = plans[0].steps, plans[1].steps
    assert np.array_equal(a.position, b.position) and (a.sensor, a.cost) == (b.sensor, b.cost)
    assert plans[0].info == plans[1].info


def test_mcts_never_reads_the_world_while_planning(monkeypatch):
    planning = {"now": False}
    original = RoverWorld.true_value

    def guarded(self, x):
        if planning["now"]:
            raise AssertionError("the planner read the true map")
        return original(self, x)

    monkeypatch.setattr(RoverWorld, "true_value", guarded)
    planner = MCTSDPWPlanner(n_iterations=20)
    inner = planner.plan

    def plan(state, belief):
        planning["now"] = True
        try:
            return inner(state, belief)
        finally:
            planning["now"] = False

    planner.plan = plan
    record = run_episode(RoverProblem(budget=20, seed=0), planner, evaluate=False)
    assert len(record.observations) > 5


@pytest.mark.parametrize(("budget", "seed"), [(30, 0), (30, 1), (60, 2)])
def test_mcts_stays_within_budget_and_reaches_goal(budget, seed):
    problem = RoverProblem(budget=budget, sigma_s=0.5, seed=seed)
    record = run_episode(problem, "mcts-dpw", evaluate=False)
    check_episode(record, budget, problem.make_facts())


def test_mcts_is_deterministic_for_a_seed():
    problem = RoverProblem(budget=30, sigma_s=0.1, seed=5)
    a = run_episode(problem, "mcts-dpw", evaluate=False)
    b = run_episode(problem, "mcts-dpw", evaluate=False)
    np.testing.assert_array_equal(a.trajectory, b.trajectory)
    assert [o.value for o in a.observations] == [o.value for o in b.observations]
    assert a.settings == b.settings == {**MCTSSettings().__dict__}


def test_mcts_reduces_variance_more_than_random():
    seeds = range(4)
    mcts = [lattice_trace(run_episode(RoverProblem(30, 0.5, s), "mcts-dpw", evaluate=False))
            for s in seeds]  # fmt: skip
    rand = [lattice_trace(run_episode(RoverProblem(30, 0.5, s), "random", evaluate=False))
            for s in seeds]  # fmt: skip
    assert np.mean(mcts) < np.mean(rand) - 3.0
