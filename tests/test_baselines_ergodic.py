"""The ergodic baselines: Ergodic (open-loop) and Ergodic-GP (docs/method.md §4)."""

from __future__ import annotations

import numpy as np
import pytest

import aippms_opt.planners.ergodic as ergodic_module
from aippms_opt.errors import PlannerError
from aippms_opt.gp import GPBelief
from aippms_opt.optim.ergodic import ErgodicTerm, ergodic_metric, uniform_coefficients
from aippms_opt.planners import RoverState, make_planner
from aippms_opt.planners.ergodic import (
    ErgodicGPPlanner,
    ErgodicGPSettings,
    ErgodicPlanner,
    ErgodicSettings,
    drill_indices,
    goal_line,
    horizon,
    straight_controls,
)
from aippms_opt.problems import RoverProblem
from aippms_opt.simulate import run_episode


def first_plan(planner, budget, belief=None, seed=0):
    facts = RoverProblem(budget=budget, sigma_s=0.5, seed=seed).make_facts()
    planner.reset(facts, np.random.default_rng(seed))
    state = RoverState(facts.start, 0.0, float(budget), 0, facts.start[None])
    return facts, planner.plan(state, GPBelief() if belief is None else belief)


def check_plan(plan, facts, budget):
    """Within budget, every step within the speed limit for its cost, ends in the goal region."""
    assert plan.cost <= budget + 1e-9
    pos = np.vstack([facts.start] + [s.position for s in plan.steps])
    costs = np.array([s.cost for s in plan.steps])
    moves = np.linalg.norm(np.diff(pos, axis=0), axis=1)
    assert np.all(moves <= facts.max_speed * costs / facts.step_cost * (1 + 1e-9))
    assert np.all((pos >= 0) & (pos <= 1))
    assert np.linalg.norm(pos[-1] - facts.goal) <= 0.05


# ---------------------------------------------------------------------------------------------
# pure helpers


def test_helpers():
    assert horizon(60.0, 3, 1.0, 3.0) == 51 and horizon(2.0, 1, 1.0, 3.0) == 0
    assert drill_indices((0.25, 0.5, 0.75), 91) == (23, 46, 68)
    assert drill_indices((0.25, 0.26), 4) == (1,) and drill_indices((0.5,), 0) == ()
    u = straight_controls(np.zeros(2), np.ones(2), 20, 0.1)
    assert np.allclose(u, 0.05)
    assert np.allclose(
        np.linalg.norm(straight_controls(np.zeros(2), np.ones(2), 5, 0.1), axis=1), 0.1
    )
    x = goal_line(np.zeros(2), np.ones(2), 20, 0.1)
    assert np.allclose(x[-1], 1.0) and np.all(
        np.linalg.norm(np.diff(x, axis=0), axis=1) <= 0.1 + 1e-12
    )


@pytest.mark.parametrize(
    ("cls", "bad"),
    [
        (ErgodicSettings, {"K": -1}),
        (ErgodicSettings, {"Q_f": 0.0}),
        (ErgodicSettings, {"R": -0.1}),
        (ErgodicSettings, {"max_iters": 1.5}),
        (ErgodicSettings, {"drill_fractions": (0.5, 1.0)}),
        (ErgodicSettings, {"goal_retries": -1}),
        (ErgodicSettings, {"solver": ""}),
        (ErgodicGPSettings, {"drill_probability": 1.5}),
        (ErgodicGPSettings, {"pin_goal_cell": 1}),
        (ErgodicGPSettings, {"boundary_c": -1.0}),
    ],
)
def test_settings_are_validated(cls, bad):
    with pytest.raises(PlannerError):
        cls(**bad)


@pytest.mark.parametrize("name", ["ergodic", "ergodic-gp"])
def test_registry_reset_and_overrides(name):
    planner = make_planner(name, max_iters=3)
    assert planner.name == name and planner.settings.max_iters == 3
    with pytest.raises(PlannerError, match="valid settings"):
        make_planner(name, iterations=3)
    with pytest.raises(PlannerError, match="reset"):
        planner.plan(RoverState(np.zeros(2), 0.0, 30.0, 0, np.zeros((1, 2))), GPBelief())
    with pytest.raises(PlannerError, match="Generator"):
        planner.reset(RoverProblem(budget=30).make_facts(), 1)


# ---------------------------------------------------------------------------------------------
# Ergodic


def test_ergodic_plan_is_open_loop_with_even_drills_and_beats_the_straight_line():
    facts, plan = first_plan(ErgodicPlanner(), 100)
    assert plan.open_loop and len(plan.steps) == 91  # horizon b - 9
    drills = [t for t, s in enumerate(plan.steps, start=1) if s.sensor == "drill"]
    assert drills == [23, 46, 68] == plan.info["drills"]
    assert plan.cost == pytest.approx(100.0)
    check_plan(plan, facts, 100)
    x = np.array(plan.info["trajectory"])
    line = np.linspace(facts.start, facts.goal, 92)
    target = uniform_coefficients()
    assert ergodic_metric(x, target) == pytest.approx(plan.info["ergodic"])
    assert ergodic_metric(x, target) < 0.1 * ergodic_metric(line, target)
    assert plan.info["fallback"] is None


def test_ergodic_doubles_R_until_the_speed_limit_holds():
    # b = 30 is tight: the unclamped optimum is too fast at R = 0.1, and with the paper's Q_f = 1
    # it ends ~0.17 short of the goal, so the goal line takes over (goal_retries=0)
    facts, plan = first_plan(ErgodicPlanner(goal_retries=0, max_iters=200), 30)
    assert plan.info["R"] >= 0.2 and plan.info["solves"] >= 2 and plan.info["Q_f"] == 1.0
    assert plan.info["fallback"] == "goal_line"
    check_plan(plan, facts, 30)
    # with the goal retries (default) a larger Q_f reaches the goal without the fallback
    facts, plan = first_plan(ErgodicPlanner(max_iters=200), 30)
    assert plan.info["fallback"] is None and plan.info["Q_f"] > 1.0
    check_plan(plan, facts, 30)


def test_ergodic_episode_is_deterministic_and_reaches_the_goal():
    problem = RoverProblem(budget=100, sigma_s=0.5, seed=1)
    a = run_episode(problem, "ergodic", evaluate=False)
    b = run_episode(problem, "ergodic", evaluate=False)
    assert a.goal_reached and a.status == "completed" and len(a.plan_times) == 1
    assert a.observations[-1].budget_spent <= 100 + 1e-9
    np.testing.assert_array_equal(a.trajectory, b.trajectory)
    assert a.drills == [23, 46, 68]


# ---------------------------------------------------------------------------------------------
# Ergodic-GP


def test_ergodic_gp_first_plan_beats_the_straight_line_on_its_target():
    facts, plan = first_plan(ErgodicGPPlanner(), 60)
    assert not plan.open_loop
    check_plan(plan, facts, 60)
    x = np.array(plan.info["trajectory"])
    line = np.linspace(facts.start, facts.goal, len(x))
    term = ErgodicTerm()  # the prior variance is uniform (the pinned goal cell included)
    u0 = np.zeros((len(x) - 1, 2))
    assert plan.info["ergodic"] == pytest.approx(term.value(x, u0))
    assert term.value(x, u0) < term.value(line, u0)


def test_ergodic_gp_follows_the_posterior_variance():
    """With the left part of the map drilled, the plan spends more time on the right."""
    facts = RoverProblem(budget=60).make_facts()
    belief = GPBelief()
    for p in facts.lattice[facts.lattice[:, 0] <= 0.4]:
        belief.add(p, 0.0, 1e-9)
    right = {}
    for cls in (ErgodicPlanner, ErgodicGPPlanner):
        _, plan = first_plan(cls(max_iters=50), 60, belief)
        right[cls.name] = np.mean(np.array(plan.info["trajectory"])[:, 0] > 0.5)
    assert right["ergodic-gp"] > right["ergodic"] + 0.1


def test_ergodic_gp_drills_follow_the_gp_rule(monkeypatch):
    """Proposals are kept exactly when the GP objective says so."""

    class FakeVariance:
        sign = 1.0

        def __init__(self, *args, drills=(), **kwargs):
            self.drills = tuple(drills)

        def with_drills(self, drills):
            return FakeVariance(drills=drills)

        def value(self, x, u):
            return FakeVariance.sign * len(self.drills)

    monkeypatch.setattr(ergodic_module, "GPVarianceTerm", FakeVariance)
    counts = {}
    for sign in (1.0, -1.0):  # more drills look worse / better to the GP objective
        FakeVariance.sign = sign
        _, plan = first_plan(ErgodicGPPlanner(drill_probability=1.0), 60)
        counts[sign] = len(plan.info["drills"])
    assert counts[1.0] == 3 and counts[-1.0] > 3


def test_ergodic_gp_episode_within_budget_deterministic():
    problem = RoverProblem(budget=30, sigma_s=0.5, seed=0)
    a = run_episode(problem, "ergodic-gp", evaluate=False)
    b = run_episode(problem, "ergodic-gp", evaluate=False)
    assert a.goal_reached and a.status == "completed"
    spent = [o.budget_spent for o in a.observations]
    assert spent[-1] <= 30 + 1e-9 and len(a.plan_times) == len(a.observations)
    np.testing.assert_array_equal(a.trajectory, b.trajectory)
    assert a.drills == b.drills


def test_ergodic_gp_without_proposals_keeps_the_initial_drills():
    problem = RoverProblem(budget=30, sigma_s=0.5, seed=2)
    planner = ErgodicGPPlanner(drill_probability=0.0)
    record = run_episode(problem, planner, evaluate=False)
    assert len(record.drills) == 3 and record.goal_reached
