"""GP-PTO's global start (planners/global_start.py): the candidate family fits the horizon, the
speed limit and the obstacles, and the chosen start never loses to the best candidate."""

from __future__ import annotations

import math

import numpy as np
import pytest

from aippms_opt.errors import PlannerError
from aippms_opt.optim import PTOSettings, SingleIntegrator, optimize
from aippms_opt.planners import make_planner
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


def test_candidates_fit_the_horizon_the_speed_limit_and_end_at_the_goal():
    facts, x0 = _world()
    T = 31
    prev = np.full((T, 2), 0.01)
    cands = start_candidates(facts, x0, T, straight=_straight(facts, x0, T), previous=prev)
    assert [c.label for c in cands[:2]] == ["straight", "previous"]
    np.testing.assert_array_equal(cands[1].u, prev)
    # one candidate per coverage path that fits (both patterns, both axes, every inset)
    n_cov = sum(
        len(coverage_paths(p, facts, x0, facts.goal, T, insets=START_INSETS))
        for p in ("lawnmower", "spiral")
    )
    assert n_cov >= 12 and len(cands) == 2 + n_cov
    labels = {c.label.split()[0] for c in cands[2:]}
    assert labels == {"lawnmower", "spiral"}
    for c in cands[2:]:
        assert c.u.shape == (T, 2)
        assert np.linalg.norm(c.u, axis=1).max() <= facts.max_speed * (1 + 1e-9)
        np.testing.assert_allclose(x0 + c.u.sum(axis=0), facts.goal, atol=1e-9)


def test_candidates_go_round_a_disc():
    disc = Disc((0.5, 0.5), 0.18)
    facts, x0 = _world((disc,))
    T = 31
    cands = start_candidates(facts, x0, T, straight=_straight(facts, x0, T))
    assert len(cands) > 10
    for c in cands[1:]:
        x = np.vstack([x0[None], x0 + np.cumsum(c.u, axis=0)])
        assert not any(disc.crosses(a, b) for a, b in zip(x[:-1], x[1:], strict=True)), c.label


def test_a_one_step_horizon_has_no_patterns():
    facts, x0 = _world()
    cands = start_candidates(facts, x0, 1, straight=_straight(facts, x0, 1))
    assert [c.label for c in cands] == ["straight"]


def _objective(facts, x0):
    planner = make_planner("gp-pto-joint")
    planner.reset(facts, np.random.default_rng(0))
    belief = make_belief()
    belief.add([0.4, 0.6], 0.3, facts.spectrometer.noise_var)
    obj = planner.build_objective(facts, belief, ())
    dyn = SingleIntegrator(h=1.0, max_speed=facts.max_speed)

    def value(u):
        return obj.value(dyn.rollout(x0, u), u)

    def descend(u, iters=8):
        res = optimize(dyn, obj, x0, u, PTOSettings(max_iters=iters, stall_term="variance"))
        return res.value, res.u, res

    return value, descend


def test_the_chosen_start_never_loses_to_the_best_candidate():
    facts, x0 = _world()
    T = 31
    cands = start_candidates(facts, x0, T, straight=_straight(facts, x0, T))
    value, descend = _objective(facts, x0)
    values = [value(c.u) for c in cands]
    choice = choose_start(cands, value, descend, keep=3)
    assert choice.candidates == len(cands)
    assert choice.value <= min(values)
    # the value reported is the objective's value of the controls returned
    assert choice.value == pytest.approx(value(choice.u), rel=1e-9)
    # the descended ones are the three best by value, best first
    best3 = sorted(range(len(values)), key=lambda i: (values[i], i))[:3]
    assert [lab for lab, _ in choice.ranked] == [cands[i].label for i in best3]
    assert choice.descended and choice.value < min(values)
    # on the prior-like belief the best pattern beats the straight line by a wide margin
    assert min(values[1:]) < 0.9 * values[0]


def test_a_descent_that_makes_things_worse_is_not_kept():
    facts, x0 = _world()
    T = 31
    cands = start_candidates(facts, x0, T, straight=_straight(facts, x0, T))
    value, _ = _objective(facts, x0)
    values = [value(c.u) for c in cands]
    calls = []

    def worse(u):
        calls.append(u)
        return value(u) + 1.0, u * 0.5, "worse"

    choice = choose_start(cands, value, worse, keep=4)
    i = int(np.argmin(values))
    assert len(calls) == 4
    assert not choice.descended and choice.result is None
    assert choice.label == cands[i].label and choice.value == values[i]
    np.testing.assert_array_equal(choice.u, cands[i].u)

    def nan(u):
        return math.nan, u, None

    assert not choose_start(cands, value, nan, keep=2).descended


def test_rank_puts_values_that_are_not_finite_last():
    u = np.zeros((2, 2))
    cands = [StartCandidate(str(i), u + i) for i in range(4)]
    vals = {0: math.nan, 1: 3.0, 2: math.inf, 3: 1.0}
    ranked = rank_starts(cands, lambda v: vals[int(v[0, 0])], keep=4)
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
        choose_start(cands, lambda u: 0.0, lambda u: (0.0, u, None), **kwargs)


def test_bad_inputs_are_refused():
    facts, x0 = _world()
    with pytest.raises(PlannerError, match="at least one candidate"):
        choose_start([], lambda u: 0.0, lambda u: (0.0, u, None))
    with pytest.raises(PlannerError, match="straight must hold 5"):
        start_candidates(facts, x0, 5, straight=np.zeros((4, 2)))
    with pytest.raises(PlannerError, match="previous must hold 5"):
        start_candidates(facts, x0, 5, straight=np.zeros((5, 2)), previous=np.zeros((3, 2)))
