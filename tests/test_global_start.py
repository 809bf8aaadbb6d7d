"""GP-PTO's global start (planners/global_start.py): the candidate family fits the horizon, the
speed limit and the obstacles, and the chosen start never loses to the best candidate."""

from __future__ import annotations

import math

import numpy as np
import pytest

from aippms_opt.errors import PlannerError
from aippms_opt.optim import PTOSettings, SingleIntegrator, optimize
from aippms_opt.planners import make_planner
from aippms_opt.planners.base import RoverState
from aippms_opt.planners.coverage_paths import coverage_paths
from aippms_opt.planners.global_start import (
    START_INSETS,
    StartCandidate,
    choose_start,
    rank_starts,
    start_candidates,
)
from aippms_opt.planners.gp_pto import straight_controls
from aippms_opt.problems import Disc, RoverProblem
from aippms_opt.simulate import make_belief


def _world(obstacles=()):
    facts = RoverProblem(budget=40, sigma_s=0.5, seed=4, obstacles=obstacles).make_facts()
    x0 = np.asarray(facts.start, dtype=float)
    return facts, x0


def _straight(facts, x0, T):
    return straight_controls(x0, np.asarray(facts.goal, dtype=float), T, facts.max_speed)


def _line(facts, x0, T):
    return [StartCandidate("straight", _straight(facts, x0, T))]


def test_candidates_fit_the_horizon_the_speed_limit_and_end_at_the_goal():
    facts, x0 = _world()
    T = 31
    prev = np.full((T + 3, 2), 0.01)
    starts = [*_line(facts, x0, T), StartCandidate("previous", prev, (4,))]
    cands = start_candidates(facts, x0, T, starts=starts, drills=(5, 9))
    assert [c.label for c in cands[:2]] == ["straight", "previous"]
    np.testing.assert_array_equal(cands[1].u, prev)
    assert cands[1].drills == (4,)  # a start keeps its own horizon and drills
    # one candidate per coverage path that fits (both patterns, both axes, every inset)
    n_cov = sum(
        len(coverage_paths(p, facts, x0, facts.goal, T, insets=START_INSETS))
        for p in ("lawnmower", "spiral")
    )
    assert n_cov >= 12 and len(cands) == 2 + n_cov
    labels = {c.label.split()[0] for c in cands[2:]}
    assert labels == {"lawnmower", "spiral"}
    for c in cands[2:]:
        assert c.u.shape == (T, 2) and c.drills == (5, 9)
        assert np.linalg.norm(c.u, axis=1).max() <= facts.max_speed * (1 + 1e-9)
        np.testing.assert_allclose(x0 + c.u.sum(axis=0), facts.goal, atol=1e-9)


def test_candidates_go_round_a_disc():
    disc = Disc((0.5, 0.5), 0.18)
    facts, x0 = _world((disc,))
    T = 31
    cands = start_candidates(facts, x0, T, starts=_line(facts, x0, T))
    assert len(cands) > 10
    for c in cands[1:]:
        x = np.vstack([x0[None], x0 + np.cumsum(c.u, axis=0)])
        assert not any(disc.crosses(a, b) for a, b in zip(x[:-1], x[1:], strict=True)), c.label


def test_a_one_step_horizon_has_no_patterns():
    facts, x0 = _world()
    cands = start_candidates(facts, x0, 1, starts=_line(facts, x0, 1))
    assert [c.label for c in cands] == ["straight"]


def _objective(facts, x0):
    planner = make_planner("gp-pto-joint")
    planner.reset(facts, np.random.default_rng(0))
    belief = make_belief()
    belief.add([0.4, 0.6], 0.3, facts.spectrometer.noise_var)
    obj = planner.build_objective(facts, belief, ())
    dyn = SingleIntegrator(h=1.0, max_speed=facts.max_speed)

    def value(c):
        return obj.value(dyn.rollout(x0, c.u), c.u)

    def descend(c, iters=8):
        res = optimize(dyn, obj, x0, c.u, PTOSettings(max_iters=iters, stall_term="variance"))
        return res.value, res.u, res

    return value, descend


def _valued_family(T=31):
    facts, x0 = _world()
    cands = start_candidates(facts, x0, T, starts=_line(facts, x0, T))
    value, descend = _objective(facts, x0)
    return cands, value, descend, [value(c) for c in cands]


def test_the_chosen_start_never_loses_to_the_best_candidate():
    cands, value, descend, values = _valued_family()
    choice = choose_start(cands, value, descend, keep=3)
    assert choice.candidates == len(cands)
    assert choice.value <= min(values)
    # the value reported is the objective's value of the controls returned
    assert choice.value == pytest.approx(value(StartCandidate("kept", choice.u)), rel=1e-9)
    # the descended ones are the three best by value, best first
    best3 = sorted(range(len(values)), key=lambda i: (values[i], i))[:3]
    assert [lab for lab, _ in choice.ranked] == [cands[i].label for i in best3]
    assert choice.descended and choice.value < min(values)
    # on the prior-like belief the best pattern beats the straight line by a wide margin
    assert min(values[1:]) < 0.9 * values[0]


def test_a_descent_that_makes_things_worse_is_not_kept():
    cands, value, _, values = _valued_family()
    calls = []

    def worse(c):
        calls.append(c)
        return value(c) + 1.0, c.u * 0.5, "worse"

    choice = choose_start(cands, value, worse, keep=4)
    i = int(np.argmin(values))
    assert len(calls) == 4
    assert not choice.descended and choice.result is None
    assert choice.label == cands[i].label and choice.value == values[i]
    assert choice.start is cands[i]
    np.testing.assert_array_equal(choice.u, cands[i].u)

    def nan(c):
        return math.nan, c.u, None

    assert not choose_start(cands, value, nan, keep=2).descended


def test_rank_puts_values_that_are_not_finite_last():
    u = np.zeros((2, 2))
    cands = [StartCandidate(str(i), u + i) for i in range(4)]
    vals = {0: math.nan, 1: 3.0, 2: math.inf, 3: 1.0}
    ranked = rank_starts(cands, lambda c: vals[int(c.u[0, 0])], keep=4)
    assert [c.label for _, c in ranked] == ["3", "1", "0", "2"]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"keep": 0}, "keep"),
        ({"keep": True}, "keep"),
    ],
)
def test_bad_keep_is_refused(kwargs, match):
    cands = [StartCandidate("straight", np.zeros((2, 2)))]
    with pytest.raises(PlannerError, match=match):
        choose_start(cands, lambda c: 0.0, lambda c: (0.0, c.u, None), **kwargs)


def test_bad_inputs_are_refused():
    facts, x0 = _world()
    with pytest.raises(PlannerError, match="at least one candidate"):
        choose_start([], lambda c: 0.0, lambda c: (0.0, c.u, None))
    with pytest.raises(PlannerError, match="at least one start"):
        start_candidates(facts, x0, 5, starts=[])
    with pytest.raises(PlannerError, match=r"shape \(T, 2\)"):
        start_candidates(facts, x0, 5, starts=[StartCandidate("straight", np.zeros((4, 3)))])
    with pytest.raises(PlannerError, match=r"drills must be states in 1\.\.4"):
        start_candidates(facts, x0, 5, starts=[StartCandidate("s", np.zeros((4, 2)), (5,))])
    with pytest.raises(PlannerError, match=r"drills must be states in 1\.\.5"):
        start_candidates(facts, x0, 5, starts=_line(facts, x0, 5), drills=(0,))


# -- the global start inside GP-PTO's pipeline --------------------------------------------------


def _first_plan(method, obstacles=(), **settings):
    facts = RoverProblem(budget=40, sigma_s=0.5, seed=4, obstacles=obstacles).make_facts()
    planner = make_planner(method, **settings)
    planner.reset(facts, np.random.default_rng(0))
    belief = make_belief()
    start = np.asarray(facts.start, dtype=float)
    plan = planner.plan(RoverState(start, 0.0, facts.budget, 0, start[None]), belief)
    return facts, planner, belief, start, plan


def _plan_value(facts, planner, belief, plan):
    x = np.asarray(plan.info["trajectory"])
    u = np.diff(x, axis=0)
    return planner.build_objective(facts, belief, tuple(plan.info["drills"])).value(x, u)


@pytest.mark.parametrize("obstacles", [(), (Disc((0.5, 0.5), 0.18),)], ids=["free", "disc"])
def test_the_planner_never_loses_to_the_best_candidate_it_was_given(obstacles):
    facts, planner, belief, x0, plan = _first_plan("gp-pto-joint", obstacles)
    info = plan.info["global_start"]
    # the family valued afresh: the straight line (bent round the disc) and every pattern
    T = len(plan.info["trajectory"]) - 1
    obj = planner.build_objective(facts, belief, ())
    dyn = SingleIntegrator(h=1.0, max_speed=facts.max_speed)
    line = straight_controls(x0, np.asarray(facts.goal, dtype=float), T, facts.max_speed)
    family = [c.u for c in start_candidates(facts, x0, T, starts=_line(facts, x0, T))]
    if obstacles:
        family = family[1:]  # the planner bends its line round the disc; the patterns are its own
    values = [obj.value(dyn.rollout(x0, u), u) for u in family]
    assert info["candidates"] >= len(family) >= 10
    assert info["start_values"][0] <= min(values) * (1 + 1e-12)
    kept = _plan_value(facts, planner, belief, plan)
    assert kept <= min(values)
    assert kept == pytest.approx(info["value"], rel=1e-9)
    # a coverage start beats the straight line by far on the prior belief
    assert min(values) < 0.9 * obj.value(dyn.rollout(x0, line), line)
    assert info["kept"].split()[0] in ("lawnmower", "spiral")
    if obstacles:
        xs = np.asarray(plan.info["trajectory"])
        assert not any(obstacles[0].crosses(a, b) for a, b in zip(xs[:-1], xs[1:], strict=True))


def test_the_paper_gp_pto_keeps_the_straight_start_and_joint_takes_the_global_one():
    assert make_planner("gp-pto").settings.init == "line"
    assert make_planner("gp-pto-joint").settings.init == "coverage"
    *_, plan = _first_plan("gp-pto")
    assert "global_start" not in plan.info and plan.info["start"] == "initial"
    *_, plan = _first_plan("gp-pto-joint", init="line")
    assert "global_start" not in plan.info


def test_the_perturbation_strategy_takes_the_global_start_with_its_drills():
    facts, planner, belief, x0, plan = _first_plan("gp-pto", init="coverage", max_iters=10)
    info = plan.info["global_start"]
    assert len(info["descended"]) == 3 and info["candidates"] > 10
    assert _plan_value(facts, planner, belief, plan) <= info["start_values"][0]
    cost = (len(plan.info["trajectory"]) - 1) * facts.step_cost
    assert cost + len(plan.info["drills"]) * facts.drill_cost <= facts.budget + 1e-9


def test_init_every_repeats_the_global_start_on_its_steps():
    facts = RoverProblem(budget=30, sigma_s=0.5, seed=4).make_facts()
    planner = make_planner("gp-pto-joint", init_every=2, max_iters=5, init_keep=1)
    planner.reset(facts, np.random.default_rng(0))
    belief = make_belief()
    x = np.asarray(facts.start, dtype=float)
    trail, starts = [x], []
    for step in range(4):
        plan = planner.plan(RoverState(x, float(step), facts.budget, step, np.array(trail)), belief)
        starts.append("global_start" in plan.info)
        x = np.asarray(plan.info["trajectory"][1])
        belief.add(x, 0.0, facts.spectrometer.noise_var)
        trail.append(x)
    assert starts == [True, False, True, False]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"init": "spiral"}, "init must be one of"),
        ({"init_keep": 0}, "init_keep"),
        ({"init_every": -1}, "init_every"),
        ({"drill_test": "goal"}, "drill_test must be one of"),
    ],
)
def test_bad_global_start_settings_are_refused(kwargs, match):
    with pytest.raises(PlannerError, match=match):
        make_planner("gp-pto-joint", **kwargs)
