"""Paying for a drill with steps: the paper's rule (end) and the slack rule."""

from __future__ import annotations

import numpy as np
import pytest

from aippms_opt.errors import PlannerError
from aippms_opt.optim import SingleIntegrator
from aippms_opt.planners.gp_pto import GPPTOSettings, pay_steps
from aippms_opt.problems import RoverProblem
from aippms_opt.simulate import run_episode


def test_end_payment_drops_the_last_steps():
    u = np.arange(20, dtype=float).reshape(10, 2) / 1000
    u_new, drills = pay_steps(u, (2, 5), 3, 0.1, mode="end")
    np.testing.assert_array_equal(u_new, u[:7])
    assert drills == (2, 5)


def test_slack_payment_keeps_every_other_state_in_place():
    rng = np.random.default_rng(0)
    u = rng.normal(size=(12, 2))
    u *= 0.1 / np.linalg.norm(u, axis=1, keepdims=True)  # full speed everywhere...
    u[3] *= 0.0  # ...but three stops, each pairable with a neighbour
    u[7] *= 0.0
    u[10] *= 0.0
    dyn = SingleIntegrator(h=1.0, max_speed=0.1)
    x0 = np.array([0.2, 0.3])
    x = dyn.rollout(x0, u)
    drills = (2, 9)
    u_new, d_new = pay_steps(u, drills, 3, 0.1, mode="slack")
    assert len(u_new) == 9
    assert np.all(np.linalg.norm(u_new, axis=1) <= 0.1 + 1e-12)
    x_new = dyn.rollout(x0, u_new)
    # every new state is one of the old states, in order, and the end is unchanged
    idx = [int(np.argmin(np.linalg.norm(x - p, axis=1))) for p in x_new]
    assert np.allclose(x[idx], x_new)
    assert idx == sorted(idx) and idx[-1] == 12
    # the drilled states survive and are re-indexed onto the same positions
    for d_old, d in zip(drills, d_new, strict=True):
        np.testing.assert_allclose(x_new[d], x[d_old])


def test_slack_payment_falls_back_to_the_end_when_there_is_no_slack():
    u = np.tile([0.1, 0.0], (6, 1))  # straight at full speed: no pair fits the limit
    u_new, d = pay_steps(u, (3,), 2, 0.1, mode="slack")
    np.testing.assert_array_equal(u_new, u[:4])
    assert d == (3,)


def test_unknown_payment_is_refused():
    with pytest.raises(PlannerError, match="drill_payment must be one of"):
        GPPTOSettings(drill_payment="later")


def test_slack_episode_pays_for_every_drill():
    rec = run_episode(
        RoverProblem(budget=40, sigma_s=1.0, seed=1),
        "gp-pto",
        planner_settings={"drill_payment": "slack", "drill_probability": 0.5, "max_iters": 15},
    )
    n_drill = rec.n_drills
    assert rec.budget_spent <= 40 + 1e-9
    np.testing.assert_allclose(rec.budget_spent, len(rec.observations) + 3 * n_drill)
    assert rec.goal_reached
