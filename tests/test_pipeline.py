"""GP-PTO's planning pipeline: every registered method on a scaled domain and round an obstacle.

The scaled problem of a plan is built once (domain scaling of the descent metric, obstacles as a
penalty or as hard constraints) and every optimisation goes through it, whichever drill strategy
or horizon runs. Checked here end to end: the episode on a domain four times the unit square is
the unit-square one scaled, for every registered method and every drill strategy; no method
crosses a disc, under both descents for the GP-PTO family, and under the constrained descent
the optimiser itself keeps the plans off the disc (the guard's fallback route is never needed).
"""

from __future__ import annotations

import numpy as np
import pytest

from aippms_opt.planners import PLANNERS, make_planner
from aippms_opt.planners.gp_pto_pipeline import obstacle_parts, scaled_pto
from aippms_opt.planners.gp_pto_settings import GPPTOSettings
from aippms_opt.problems import RoverProblem
from aippms_opt.problems.fields import Field
from aippms_opt.problems.obstacles import Disc, first_crossing
from aippms_opt.problems.rover import generate_gp_map
from aippms_opt.simulate import run_episode

#: Few iterations per method: the comparisons need the code paths, not converged plans (and short
#: runs keep the round-off of the scaling from being amplified by many near-tied line searches).
FAST = {
    "gp-pto": {"max_iters": 10},
    "gp-pto-offline": {"max_iters": 30},
    "gp-pto-joint": {"max_iters": 15},
    "mcts-dpw": {"n_iterations": 30},
    "ergodic": {"max_iters": 20},
    "ergodic-gp": {"max_iters": 5},
    "random": {},
    "lawnmower": {},
    "spiral": {},
}
GP_PTO = ("gp-pto", "gp-pto-offline", "gp-pto-joint")


def test_every_registered_method_has_a_fast_setting():
    assert set(FAST) == set(PLANNERS)


def _pair(L: float, budget: float = 20, sigma_s: float = 0.5, map_seed: int | None = None):
    """The same world on the unit square and on [0, L]^2 (the default map, or that of the
    benchmark world of ``map_seed``)."""
    if map_seed is None:
        values = generate_gp_map(11, 5)
    else:
        values = RoverProblem(seed=map_seed).make_world().true_map
    unit = RoverProblem(
        budget=budget, seed=2, sigma_s=sigma_s, field=Field(values), start=(0.05, 0.1)
    )
    big = RoverProblem(
        budget=budget,
        seed=2,
        sigma_s=sigma_s,
        field=Field(values, ((0.0, L), (0.0, L))),
        start=(0.05 * L, 0.1 * L),
        max_speed=0.1 * L,
        goal=None,
    )
    return unit, big


#: ``(method, settings, L, world)``. Every case runs on a domain four times the unit square: a
#: power of two scales positions, length scales and the descent metric exactly in binary, so the
#: two episodes take the same near-tied decisions on any CPU (at L = 3 the round-off of the scaling
#: flips a drill decision of gp-pto-joint on some machines). A missing scaling shows as a factor 4.
PAPER = {"budget": 30, "sigma_s": 1.0, "map_seed": 1}  # a world where gp-pto-joint drills
CASES = [
    ("gp-pto", {"max_iters": 10}, 4.0, {}),
    ("gp-pto", {"max_iters": 10, "warm_start": False}, 4.0, {}),
    ("gp-pto-offline", FAST["gp-pto-offline"], 4.0, {}),
    ("gp-pto-joint", FAST["gp-pto-joint"], 4.0, {}),
    ("mcts-dpw", FAST["mcts-dpw"], 4.0, {}),
    ("ergodic", FAST["ergodic"], 4.0, {}),
    ("ergodic-gp", FAST["ergodic-gp"], 4.0, {}),
    ("random", FAST["random"], 4.0, {}),
    ("lawnmower", FAST["lawnmower"], 4.0, {}),
    ("spiral", FAST["spiral"], 4.0, {}),
    # the drill strategies: in-loop selection rounds (greedy, relaxed, exact) and the paper's
    # perturbation paid by slack, on a world where they drill (from the straight start: from
    # gp-pto-joint's global start they do not drill there)
    ("gp-pto-joint", {"max_iters": 30, "selection_every": 10, "init": "line"}, 4.0, PAPER),
    ("gp-pto-joint", {"max_iters": 30, "selection_every": 10, "sensor_selection": "relaxed",
                      "init": "line"}, 4.0, PAPER),
    ("gp-pto-joint", {"max_iters": 30, "selection_every": 10, "sensor_selection": "exact",
                      "max_subsets": 300, "init": "line"}, 4.0, PAPER),
    ("gp-pto", {"max_iters": 5, "drill_payment": "slack", "drill_probability": 0.5,
                "warm_start": False}, 4.0, PAPER),
    # the receding horizon
    ("gp-pto", {"max_iters": 10, "horizon": 5, "warm_start": False}, 4.0, PAPER),
]  # fmt: skip


def test_every_registered_method_runs_on_a_scaled_domain():
    assert {c[0] for c in CASES} == set(PLANNERS)


@pytest.mark.parametrize(("method", "settings", "L", "world"), CASES)
def test_the_scaled_domain_gives_the_scaled_episode(method, settings, L, world):
    """On [0, L]^2 with speed and lattice scaled by L the episode is the unit square's times L
    (drills, statuses exactly; positions and metrics to round-off)."""
    unit, big = _pair(L, **world)
    ra = run_episode(unit, method, planner_settings=settings)
    rb = run_episode(big, method, planner_settings=settings)
    assert ra.trajectory.shape == rb.trajectory.shape and len(ra.trajectory) > 5
    # measured on one machine: at most 1.2e-8 (relaxed selection), most cases below 1e-10
    np.testing.assert_allclose(rb.trajectory / L, ra.trajectory, rtol=0, atol=1e-6)
    assert ra.drills == rb.drills
    assert ra.status == rb.status
    for key in ("final_rmse", "variance_reduction"):
        assert rb.metrics[key] == pytest.approx(ra.metrics[key], rel=1e-6, abs=1e-9)
    if world:
        assert ra.drills  # the drill strategy's path was taken


def test_the_scaled_metric_and_the_obstacle_parts_are_decided_once():
    s = GPPTOSettings()
    pto = s.pto()
    assert scaled_pto(pto, 1.0) is pto
    big = scaled_pto(pto, 3.0)
    assert big.Qn == pytest.approx(1 / 9, rel=1e-15) and big.Rn == pytest.approx(1 / 9, rel=1e-15)
    facts = RoverProblem(budget=30, obstacles=[Disc((0.5, 0.5), 0.15)]).make_facts()
    term, hard = obstacle_parts(facts, s)
    assert term is not None and hard == ()
    term, hard = obstacle_parts(facts, GPPTOSettings(descent="constrained", solver="piqp"))
    assert term is None and len(hard) == 1 and hard[0].name == "obstacles"
    plain = RoverProblem(budget=30).make_facts()
    assert obstacle_parts(plain, s) == (None, ())


def _disc_problem(seed: int) -> RoverProblem:
    return RoverProblem(budget=30, seed=seed, obstacles=[Disc((0.5, 0.5), 0.15)], map_family="gp")


class _Spy:
    """Wraps a planner and keeps its plans."""

    def __init__(self, planner):
        self.inner, self.plans = planner, []
        self.name = planner.name
        self.settings = planner.settings

    def reset(self, facts, rng):
        self.inner.reset(facts, rng)

    def plan(self, state, belief):
        plan = self.inner.plan(state, belief)
        self.plans.append(plan)
        return plan

    def settings_dict(self):
        return self.inner.settings_dict()


DISC_CASES = [(m, s) for m, s in FAST.items()] + [
    (m, {**FAST[m], "descent": "constrained", "solver": solver})
    for m in GP_PTO
    for solver in ("piqp", "clarabel")
] + [
    ("gp-pto-joint", {"max_iters": 15, "sensor_selection": "relaxed"}),
    ("gp-pto-joint", {"max_iters": 15, "sensor_selection": "exact", "descent": "constrained",
                      "solver": "piqp", "max_subsets": 50}),
]  # fmt: skip


@pytest.mark.parametrize(("method", "settings"), DISC_CASES)
def test_no_method_crosses_a_disc(method, settings):
    disc = Disc((0.5, 0.5), 0.15)
    for seed in (1, 2):
        spy = _Spy(make_planner(method, **settings))
        r = run_episode(_disc_problem(seed), spy)
        assert r.status != "obstacle_stop", r.error
        for a, b in zip(r.trajectory[:-1], r.trajectory[1:], strict=True):
            assert first_crossing(a, b, (disc,)) is None
        if settings.get("descent") == "constrained":
            # the obstacles are constraints of every optimisation: no plan needs the guard
            fallbacks = [p.info.get("fallback") for p in spy.plans]
            assert "obstacle_route" not in fallbacks
            for p in spy.plans:
                if "trajectory" in p.info:
                    x = np.asarray(p.info["trajectory"])
                    assert np.all(np.linalg.norm(x - disc.center, axis=1) > disc.radius)
