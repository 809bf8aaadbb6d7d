"""GP-PTO's drill acceptance (``drill_test``): the authors' test judges a proposed drill by the
variance term alone, so a drill that lowers it is kept even when paying for it moves the end
away from the goal; ``drill_test="objective"`` judges it by the whole objective."""

from __future__ import annotations

import numpy as np
import pytest

from aippms_opt.planners import make_planner
from aippms_opt.planners.base import RoverState
from aippms_opt.planners.gp_pto_drills import PerturbationDrills, drill_strategy
from aippms_opt.planners.gp_pto_pipeline import build_world
from aippms_opt.problems import RoverProblem
from aippms_opt.simulate import make_belief


def _controls(x0, goal, T, max_speed):
    """A plan of ``T`` steps: the line to the goal at full speed, a wait there, then 3 steps back
    along the line and 3 steps to the goal again (the last 3 readings repeat readings taken)."""
    d = goal - x0
    n = int(np.ceil(np.linalg.norm(d) / max_speed))
    back = -d / np.linalg.norm(d) * max_speed / 3
    u = np.zeros((T, 2))
    u[:n] = d / n
    u[T - 6 : T - 3] = back
    u[T - 3 :] = -back
    return u


def _proposal(test, seed):
    """One forced drill proposal on the plan of :func:`_controls` without drills (sigma_s = 1,
    so a drill is worth more than three repeated readings)."""
    facts = RoverProblem(budget=40, sigma_s=1.0, seed=2).make_facts()
    planner = make_planner("gp-pto", drill_probability=1.0, drill_test=test)
    rng = np.random.default_rng(seed)
    planner.reset(facts, rng)
    belief = make_belief()
    x0 = np.asarray(facts.start, dtype=float)
    state = RoverState(x0, 0.0, facts.budget, 0, x0[None])
    world = build_world(
        facts,
        belief,
        state,
        planner.settings,
        dynamics=planner._dyn,
        objective=lambda d: planner.build_objective(facts, belief, d),
        rng=rng,
    )
    u = _controls(x0, world.goal, world.horizon(0), facts.max_speed)
    x = world.dynamics.rollout(x0, u)
    np.testing.assert_allclose(x[-1], world.goal, atol=1e-12)
    objective = world.objective(())
    strategy = drill_strategy("perturbation", test)
    perturb, counts = strategy.proposals(world)
    return perturb(0, x, u, objective), (x, u, objective), counts


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_drill_that_lowers_the_variance_is_kept_even_when_the_goal_term_rises(seed):
    accepted, (x, u, objective), counts = _proposal("variance", seed)
    assert counts == {"proposed": 1, "accepted": 1}
    x_new, u_new, obj_new = accepted
    assert len(u_new) == len(u) - 3 and len(obj_new["variance"].drills) == 1
    old, new = objective.term_values(x, u), obj_new.term_values(x_new, u_new)
    # the case the test is about: the variance falls, the goal term and the total rise
    assert new["variance"] < old["variance"]
    assert new["goal"] > old["goal"] + 1.0
    assert sum(new.values()) > sum(old.values())
    # the whole-objective test rejects the same proposal (same random draws)
    rejected, _, counts = _proposal("objective", seed)
    assert rejected is None and counts == {"proposed": 1, "accepted": 0}


def test_the_scores_are_the_variance_term_or_the_objective():
    _, (x, u, objective), _ = _proposal("variance", 0)
    assert PerturbationDrills("variance").score(objective, x, u) == objective["variance"].value(
        x, u
    )
    assert PerturbationDrills("objective").score(objective, x, u) == objective.value(x, u)
    assert PerturbationDrills().test == "variance"
    assert make_planner("gp-pto").settings.drill_test == "variance"
    assert make_planner("gp-pto-offline").settings.drill_test == "variance"
