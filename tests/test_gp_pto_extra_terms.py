"""GP-PTO with a user's objective term: a hazard disc the rover must keep out of."""

from __future__ import annotations

import numpy as np
import pytest

from aippms_opt.errors import PlannerError
from aippms_opt.optim import CallableTerm
from aippms_opt.planners.gp_pto import GPPTOPlanner
from aippms_opt.problems import RoverProblem
from aippms_opt.simulate import run_episode

CENTER, RADIUS, WEIGHT = np.array([0.5, 0.5]), 0.2, 1e4


def _hazard(x, u):
    return WEIGHT * np.sum(np.maximum(0.0, RADIUS - np.linalg.norm(x - CENTER, axis=1)) ** 2)


def _hazard_grad(x, u):
    d = np.linalg.norm(x - CENTER, axis=1)
    pen = np.maximum(0.0, RADIUS - d)
    gx = (-2 * WEIGHT * pen / np.maximum(d, 1e-12))[:, None] * (x - CENTER)
    return gx, np.zeros_like(u)


def test_extra_term_keeps_the_rover_out_of_the_hazard():
    problem = RoverProblem(budget=40, sigma_s=0.5, seed=2)
    calls = []

    def extra(facts, belief):
        calls.append(belief.n_obs)
        return CallableTerm(_hazard, _hazard_grad, name="hazard")

    settings = {"max_iters": 20}
    plain = run_episode(problem, GPPTOPlanner(**settings))
    safe = run_episode(problem, GPPTOPlanner(extra_terms=extra, **settings))
    d_plain = np.linalg.norm(plain.trajectory - CENTER, axis=1).min()
    d_safe = np.linalg.norm(safe.trajectory - CENTER, axis=1).min()
    assert d_plain < RADIUS  # without the term, GP-PTO explores the middle of the map
    assert d_safe > RADIUS - 0.02
    assert safe.goal_reached and safe.budget_spent <= 40 + 1e-9
    assert calls == sorted(calls) and len(calls) == len(safe.plan_times)  # called every plan


def test_extra_terms_must_be_a_function_returning_terms():
    with pytest.raises(PlannerError, match="extra_terms must be a function"):
        GPPTOPlanner(extra_terms=3)
    bad = GPPTOPlanner(extra_terms=lambda facts, belief: "hazard", max_iters=2)
    with pytest.raises(PlannerError, match="ObjectiveTerm"):
        run_episode(RoverProblem(budget=20, seed=0), bad)
