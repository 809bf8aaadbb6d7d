"""The episode loop: budget accounting, speed limit, determinism, record consistency."""

from __future__ import annotations

import numpy as np
import pytest

from aippms_opt.errors import PlannerError
from aippms_opt.planners import Plan, Planner, Step
from aippms_opt.problems import RoverProblem
from aippms_opt.simulate import run_episode


class StraightLine(Planner):
    """Heads for the goal at full speed; drills every ``drill_every`` steps; open-loop optional."""

    name = "straight-test"

    def __init__(self, drill_every: int = 0, open_loop: bool = False, overspeed: float = 1.0):
        self.drill_every = drill_every
        self.open_loop = open_loop
        self.overspeed = overspeed

    def reset(self, facts, rng):
        self.facts = facts
        self.calls = 0

    def plan(self, state, belief):
        self.calls += 1
        f = self.facts
        pos, steps, left = state.position.copy(), [], state.budget_left
        k = state.step
        while True:
            k += 1
            drill = self.drill_every and k % self.drill_every == 0
            cost = f.step_cost + (f.drill_cost if drill else 0.0)
            if cost > left + 1e-9:
                break
            d = f.goal - pos
            dist = np.linalg.norm(d)
            move = d if dist <= f.max_speed else d / dist * f.max_speed * self.overspeed
            pos = pos + move
            steps.append(Step(pos, "drill" if drill else "spectrometer", cost))
            left -= cost
            if not self.open_loop:
                break
        return Plan(tuple(steps), open_loop=self.open_loop)


@pytest.mark.parametrize("open_loop", [False, True])
def test_budget_and_record_consistency(open_loop):
    problem = RoverProblem(budget=30, sigma_s=0.5, seed=2)
    rec = run_episode(problem, StraightLine(drill_every=5, open_loop=open_loop))
    spent = [o.budget_spent for o in rec.observations]
    assert spent[-1] <= 30 + 1e-9
    assert np.all(np.diff(spent) > 0)
    # every step costs 1, a drill step 1 + 3
    n_drill = sum(o.sensor == "drill" for o in rec.observations)
    np.testing.assert_allclose(spent[-1], len(rec.observations) + 3 * n_drill)
    assert len(rec.trajectory) == len(rec.observations) + 1
    assert rec.drills == [k for k, o in enumerate(rec.observations, 1) if o.sensor == "drill"]
    for k, o in enumerate(rec.observations, 1):
        np.testing.assert_allclose(o.x, rec.trajectory[k])
        assert (o.noise_var == 1e-9) == (o.sensor == "drill")
        if o.sensor == "drill":  # the drill reads the true map exactly
            tv = problem.make_world().true_value(np.array(o.x))
            assert o.value == pytest.approx(float(tv))
    assert rec.goal_reached
    assert len(rec.plan_times) == (1 if open_loop else len(rec.observations) + 1)
    assert rec.metrics["trace"][0] == pytest.approx(10201.0)
    assert len(rec.metrics["trace"]) == 31


def test_same_seed_same_numbers_other_seed_other_numbers():
    a = run_episode(RoverProblem(budget=20, sigma_s=0.5, seed=4), StraightLine())
    b = run_episode(RoverProblem(budget=20, sigma_s=0.5, seed=4), StraightLine())
    c = run_episode(RoverProblem(budget=20, sigma_s=0.5, seed=5), StraightLine())
    assert a.to_dict()["observations"] == b.to_dict()["observations"]
    assert a.metrics["trace"] == b.metrics["trace"]
    assert a.to_dict()["observations"] != c.to_dict()["observations"]


def test_overspeeding_planner_is_refused():
    with pytest.raises(PlannerError, match="speed limit"):
        run_episode(RoverProblem(budget=20, seed=0), StraightLine(overspeed=1.5))


def test_overspending_plan_stops_before_the_budget():
    class Greedy(StraightLine):
        def plan(self, state, belief):
            return Plan((Step(state.position, "drill", 4.0),) * 50, open_loop=True)

    # without the goal guard, which would replace the drill that leaves the goal out of reach
    rec = run_episode(RoverProblem(budget=22, seed=0), Greedy(), goal_guard=False)
    assert rec.status == "budget_stop"
    assert rec.budget_spent == pytest.approx(20.0)
    assert rec.n_drills == 5


def test_planner_settings_only_with_a_name():
    with pytest.raises(PlannerError, match="by name"):
        run_episode(RoverProblem(budget=20), StraightLine(), planner_settings={"x": 1})


def test_unknown_method_lists_known_ones():
    with pytest.raises(PlannerError, match="known methods: .*gp-pto"):
        run_episode(RoverProblem(budget=20), "no-such-method")


@pytest.mark.parametrize("method", ["gp-pto", "gp-pto-offline", "mcts-dpw", "ergodic", "random"])
def test_every_planner_refuses_a_non_generator_rng(method):
    from aippms_opt.planners import make_planner

    facts = RoverProblem(budget=20, seed=0).make_world().facts
    with pytest.raises(PlannerError, match="numpy.random.Generator"):
        make_planner(method).reset(facts, 42)
