"""The warm start of online GP-PTO: the previous plan shifted by the executed step, its drills
re-indexed, the horizon recomputed when drills are executed, kept or given back.

Oracle: the shift written out by hand from the budget rule ``T = floor((left - k c_d) / c_s)``.
"""

from __future__ import annotations

import numpy as np

from aippms_opt.gp import GPBelief
from aippms_opt.planners.base import RoverState
from aippms_opt.planners.gp_pto import GPPTOPlanner, gp_pto_horizon
from aippms_opt.planners.gp_pto_pipeline import PlanMemory, build_world, start_plan
from aippms_opt.problems import RoverProblem


def _planner_after_a_plan(u_prev, drills_prev):
    problem = RoverProblem(budget=30.0, sigma_s=0.5, seed=0)
    facts = problem.make_world().facts
    planner = GPPTOPlanner(max_iters=2)
    planner.reset(facts, problem.planner_rng())
    # as after plan() at step 0 (what the finish remembers)
    planner._memory = PlanMemory(u=u_prev, drills=tuple(drills_prev), last_step=0)
    return planner, facts


def _start(planner, state):
    """The start part of the planner's next plan (its pipeline, as ``plan`` builds it)."""
    belief = GPBelief()
    world = build_world(
        planner._facts,
        belief,
        state,
        planner.settings,
        dynamics=planner._dyn,
        objective=lambda drills: planner.build_objective(planner._facts, belief, drills),
        rng=planner._rng,
    )
    return start_plan(world, planner._memory, planner.settings.drill_fractions)


def _state(facts, position, spent):
    pos = np.asarray(position, dtype=float)
    return RoverState(pos, spent, facts.budget, 1, pos[None])


def _prev_plan(facts, n_drills):
    T = gp_pto_horizon(facts.budget, n_drills, facts.step_cost, facts.drill_cost)
    rng = np.random.default_rng(0)
    return 0.01 * rng.uniform(0.5, 1.0, (T, 2)), T  # distinct rows: a shift is visible


def test_a_drill_executed_at_the_first_state_is_removed_and_the_rest_shift():
    problem = RoverProblem(budget=30.0, sigma_s=0.5, seed=0)
    facts = problem.make_world().facts
    u_prev, T = _prev_plan(facts, 3)
    planner, facts = _planner_after_a_plan(u_prev, (1, 4, 9))
    x1 = facts.start + u_prev[0]
    spent = facts.step_cost + facts.drill_cost  # the step to state 1 and its drill
    u, drills, start = _start(planner, _state(facts, x1, spent))
    T_new = gp_pto_horizon(facts.budget - spent, 2, facts.step_cost, facts.drill_cost)
    assert start == "warm" and drills == (3, 8) and T_new == T - 1
    np.testing.assert_array_equal(u, u_prev[1:])


def test_without_a_drill_the_plan_shifts_and_keeps_every_drill():
    problem = RoverProblem(budget=30.0, sigma_s=0.5, seed=0)
    facts = problem.make_world().facts
    u_prev, T = _prev_plan(facts, 2)
    planner, facts = _planner_after_a_plan(u_prev, (4, 9))
    x1 = facts.start + u_prev[0]
    u, drills, _ = _start(planner, _state(facts, x1, facts.step_cost))
    assert drills == (3, 8) and len(u) == T - 1
    np.testing.assert_array_equal(u, u_prev[1:])


def test_drills_given_back_when_the_goal_gets_out_of_reach_lengthen_the_plan():
    """Far from the goal the shifted plan cannot reach it with its drills: the last drills are
    given back and their energy becomes steps, appended as zero controls after the shift."""
    problem = RoverProblem(budget=30.0, sigma_s=0.5, seed=0)
    facts = problem.make_world().facts
    u_prev, T = _prev_plan(facts, 3)
    planner, facts = _planner_after_a_plan(u_prev, (4, 9, 12))
    left_steps = T - 1  # after one step without a drill
    spent = facts.step_cost
    # a position from which the goal needs more than T - 1 but at most T - 1 + drill_cost steps
    need = (left_steps + 0.5 * facts.drill_cost / facts.step_cost) * facts.max_speed
    direction = (facts.start - facts.goal) / np.linalg.norm(facts.start - facts.goal)
    x1 = facts.goal + need * direction
    u, drills, _ = _start(planner, _state(facts, x1, spent))
    assert len(drills) < 3 and drills == (3, 8, 11)[: len(drills)]
    T_new = gp_pto_horizon(facts.budget - spent, len(drills), facts.step_cost, facts.drill_cost)
    assert len(u) == T_new > T - 1 and T_new * facts.max_speed >= need - 1e-9
    np.testing.assert_array_equal(u[: T - 1], u_prev[1:])
    assert not u[T - 1 :].any()
