"""GP-PTO planners: initial plan, budget accounting, determinism, goal, variance, open loop."""

from __future__ import annotations

import numpy as np
import pytest

from aippms_opt.errors import PlannerError
from aippms_opt.gp import GPBelief
from aippms_opt.planners import make_planner
from aippms_opt.planners.base import RoverState
from aippms_opt.planners.gp_pto import (
    GPPTOOfflinePlanner,
    GPPTOPlanner,
    GPPTOSettings,
    gp_pto_horizon,
    initial_plan,
)
from aippms_opt.problems import RoverProblem
from aippms_opt.simulate import run_episode

FAST = {"max_iters": 15}


def _episode(budget=20.0, sigma_s=0.5, seed=0, planner=None, **settings):
    planner = planner or GPPTOPlanner(**{**FAST, **settings})
    return run_episode(RoverProblem(budget=budget, sigma_s=sigma_s, seed=seed), planner,
                       evaluate=False)  # fmt: skip


def _state(facts, spent=0.0, step=0, position=None):
    pos = np.asarray(facts.start if position is None else position, dtype=float)
    return RoverState(pos, spent, facts.budget, step, pos[None])


def _facts(budget=30.0, sigma_s=0.5, seed=0):
    problem = RoverProblem(budget=budget, sigma_s=sigma_s, seed=seed)
    return problem, problem.make_world().facts


# ---------------------------------------------------------------- pure helpers


def test_horizon_closed_form():
    assert gp_pto_horizon(30.0, 3, 1.0, 3.0) == 21  # paper: b - 9
    assert gp_pto_horizon(29.999999999999, 0, 1.0, 3.0) == 30  # float slack
    assert gp_pto_horizon(2.5, 1, 1.0, 3.0) == 0


def test_initial_plan_is_the_papers_straight_line_with_three_drills():
    x0, goal = np.array([0.01, 0.02]), np.array([1.0, 1.0])
    u, drills = initial_plan(x0, goal, 30.0, (0.25, 0.5, 0.75),
                             step_cost=1.0, drill_cost=3.0, max_speed=0.1)  # fmt: skip
    assert u.shape == (21, 2) and np.allclose(u, (goal - x0) / 21)
    assert drills == (round(0.25 * 21), round(0.5 * 21), round(0.75 * 21))
    assert np.allclose(x0 + u.sum(axis=0), goal)


def test_initial_plan_gives_drills_back_when_the_goal_is_out_of_reach():
    x0, goal = np.zeros(2), np.ones(2)  # 1.414 away: needs 15 steps at full speed
    u, drills = initial_plan(x0, goal, 20.0, (0.25, 0.5, 0.75),
                             step_cost=1.0, drill_cost=3.0, max_speed=0.1)  # fmt: skip
    assert len(drills) == 1 and len(u) == 17  # 3 drills: 11 steps, 2: 14, 1: 17 >= 15
    u0, d0 = initial_plan(x0, goal, 0.5, (0.5,), step_cost=1.0, drill_cost=3.0, max_speed=0.1)
    assert u0.shape == (0, 2) and d0 == ()


# ---------------------------------------------------------------- settings


def test_settings_and_overrides():
    p = GPPTOPlanner(max_iters=7, Q_f=10.0)
    assert p.settings.max_iters == 7 and p.settings.Q_f == 10.0 and p.settings.R == 0.1
    assert GPPTOOfflinePlanner().settings.max_iters == 5000
    assert isinstance(make_planner("gp-pto"), GPPTOPlanner)
    assert make_planner("gp-pto-offline").settings.max_iters == 5000
    with pytest.raises(PlannerError, match="valid settings"):
        GPPTOPlanner(iterations=3)
    with pytest.raises(PlannerError, match="GPPTOSettings"):
        GPPTOPlanner(settings={"max_iters": 3})


@pytest.mark.parametrize(
    ("name", "value"),
    [
        ("max_iters", -1),
        ("max_iters", 2.5),
        ("Q_f", 0.0),
        ("R", -1.0),
        ("drill_probability", 1.5),
        ("drill_fractions", (0.0, 0.5)),
        ("drill_fractions", 3),
        ("warm_start", "yes"),
        ("solver", ""),
        ("line_search", "bisect"),
        ("armijo_c", 1.0),
        ("time_limit", 0.0),
        ("min_move", -1e-6),
    ],
)
def test_settings_validation(name, value):
    with pytest.raises(PlannerError, match=name):
        GPPTOSettings(**{name: value})


def test_plan_requires_reset_and_a_generator():
    _, facts = _facts()
    with pytest.raises(PlannerError, match="reset"):
        GPPTOPlanner().plan(_state(facts), GPBelief())
    with pytest.raises(PlannerError, match="Generator"):
        GPPTOPlanner().reset(facts, 0)


# ---------------------------------------------------------------- single plans


def test_first_plan_spends_the_budget_exactly_and_reports_history():
    problem, facts = _facts(budget=30.0)
    planner = GPPTOPlanner(**FAST)
    planner.reset(facts, problem.planner_rng())
    plan = planner.plan(_state(facts), GPBelief())
    drills = plan.info["drills"]
    assert len(plan) + 3 * len(drills) == 30 and plan.cost == 30.0
    assert [s.sensor for s in plan.steps].count("drill") == len(drills)
    x = np.asarray(plan.info["trajectory"])
    assert (
        np.allclose(x[0], facts.start)
        and np.linalg.norm(np.diff(x, axis=0), axis=1).max() <= 0.1 + 1e-12
    )
    hist = plan.info["history"]
    assert len(hist) == plan.info["iterations"] + 1 and min(hist) <= hist[0]
    assert plan.info["plan_time"] > 0 and not plan.open_loop


def test_empty_plan_when_less_than_a_step_is_left():
    problem, facts = _facts(budget=30.0)
    planner = GPPTOPlanner(**FAST)
    planner.reset(facts, problem.planner_rng())
    assert len(planner.plan(_state(facts, spent=29.5, step=20), GPBelief())) == 0


# ---------------------------------------------------------------- episodes


@pytest.mark.parametrize(("budget", "sigma_s"), [(20.0, 0.5), (24.0, 1.0)])
def test_episode_budget_never_exceeded_and_drills_paid(budget, sigma_s):
    costs = []

    class Spy(GPPTOPlanner):
        def plan(self, state, belief):
            plan = super().plan(state, belief)
            if len(plan):  # every plan fits the energy left and uses all of it
                assert state.budget_left - 1 < plan.cost <= state.budget_left + 1e-9
            costs.append(plan.cost)
            return plan

    rec = _episode(budget, sigma_s, planner=Spy(max_iters=10, drill_probability=1.0))
    n_steps, n_drills = len(rec.trajectory) - 1, len(rec.drills)
    spent = rec.observations[-1].budget_spent
    assert spent <= budget + 1e-9
    assert spent == pytest.approx(n_steps * 1.0 + n_drills * 3.0)  # energy = steps + 3 drills
    assert spent > budget - 1.0  # and nothing useful was left unspent
    drilled = [i for i, o in enumerate(rec.observations, start=1) if o.sensor == "drill"]
    assert drilled == list(rec.drills)
    assert rec.status == "completed"


def test_episode_is_deterministic_for_a_seed():
    a, b = _episode(seed=4), _episode(seed=4)
    assert np.array_equal(a.trajectory, b.trajectory) and list(a.drills) == list(b.drills)
    c = _episode(seed=5)
    assert not np.array_equal(a.trajectory[:5], c.trajectory[:5])  # the start jitter differs


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_reaches_the_goal(seed):
    rec = _episode(budget=30.0, seed=seed, max_iters=20)
    assert np.linalg.norm(rec.trajectory[-1] - np.ones(2)) <= 0.05


def test_variance_lower_than_straight_line_with_even_drills():
    budget, sigma_s = 30.0, 0.5
    rec = _episode(budget, sigma_s, max_iters=30)
    facts = RoverProblem(budget=budget, sigma_s=sigma_s, seed=0).make_world().facts
    obs = rec.observations
    executed = GPBelief().conditioned([o.x for o in obs], np.zeros(len(obs)),
                                      [o.noise_var for o in obs])  # fmt: skip
    u, drills = initial_plan(facts.start, facts.goal, budget, (0.25, 0.5, 0.75),
                             step_cost=1.0, drill_cost=3.0, max_speed=0.1)  # fmt: skip
    line = facts.start + np.cumsum(u, axis=0)
    noise = np.full(len(line), sigma_s**2)
    noise[[d - 1 for d in drills]] = 1e-9
    straight = GPBelief().conditioned(line, np.zeros(len(line)), noise)
    ours, theirs = executed.posterior_trace(facts.lattice), straight.posterior_trace(facts.lattice)
    assert ours < theirs - 2.0  # a clear margin on the 121-point trace (prior 121)


def test_offline_plans_once_and_executes_open_loop():
    planner = GPPTOOfflinePlanner(max_iters=40)
    rec = _episode(budget=20.0, planner=planner)
    assert len(rec.plan_times) == 1
    assert rec.observations[-1].budget_spent <= 20.0 + 1e-9
    problem, facts = _facts(budget=20.0)
    planner.reset(facts, problem.planner_rng())
    plan = planner.plan(_state(facts), GPBelief())
    assert plan.open_loop and plan.cost == 20.0
    assert len(planner.plan(_state(facts, spent=1.0, step=1), GPBelief())) == 0  # done


@pytest.mark.slow
def test_full_online_episode_b100():
    rec = run_episode(RoverProblem(budget=100.0, sigma_s=1.0, seed=0), "gp-pto", evaluate=True)
    assert rec.goal_reached and rec.observations[-1].budget_spent <= 100.0 + 1e-9
    assert rec.metrics["variance_reduction"] > 0.3
