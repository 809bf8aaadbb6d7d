"""GP-PTO's sensor selection inside the loop: enumeration oracle, zero drills, energy, drills
added and removed mid-episode, gp-pto-joint through the registry and the CLI."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from aippms_opt.errors import PlannerError
from aippms_opt.gp import GPBelief
from aippms_opt.optim import CallableTerm, SingleIntegrator
from aippms_opt.planners import make_planner
from aippms_opt.planners.base import RoverState
from aippms_opt.planners.gp_pto import (
    GPPTOJointPlanner,
    GPPTOPlanner,
    GPPTOSettings,
    gp_pto_horizon,
    straight_controls,
)
from aippms_opt.planners.gp_pto_selection import (
    SelectionContext,
    resample_controls,
    select_in_loop,
)
from aippms_opt.problems import RoverProblem
from aippms_opt.simulate import run_episode

FAST = {"max_iters": 12, "selection_every": 4, "selection_iters": 2}


def _context(left, sigma_s, seed, objective_kind="lattice"):
    problem = RoverProblem(budget=30.0, sigma_s=sigma_s, seed=seed)
    facts = problem.make_world().facts
    rng = np.random.default_rng(seed)
    belief = GPBelief()
    belief.add_many(rng.uniform(size=(4, 2)), rng.normal(size=4), sigma_s**2)
    planner = GPPTOPlanner(variance_objective=objective_kind)
    planner.reset(facts, problem.planner_rng())
    x0 = np.array([0.6, 0.55])
    objective = planner.build_objective(facts, belief, ())
    dyn = SingleIntegrator(h=1.0, max_speed=facts.max_speed)

    def horizon(k):
        return gp_pto_horizon(left, k, facts.step_cost, facts.drill_cost)

    route = dyn.rollout(x0, straight_controls(x0, np.asarray(facts.goal), horizon(0), 0.1))
    ctx = SelectionContext(
        x0=x0, goal=np.asarray(facts.goal), left=left, step_cost=1.0, drill_cost=3.0,
        max_speed=0.1, dynamics=dyn, objective=objective, route=route, horizon=horizon,
        lattice=np.asarray(facts.lattice), spec_var=sigma_s**2, drill_var=1e-9,
    )  # fmt: skip
    return ctx, belief, facts, objective


def _brute_force(ctx, belief, facts, objective):
    """Independent oracle: every drill set of every affordable count, the variance from a belief
    conditioned on the path's readings (GPBelief.predict, not the trace objective), the other
    terms of the objective as they are."""
    best = None
    others = [t for t in objective.terms if t.name != "variance"]
    k = 0
    while ctx.reachable(k) and ctx.horizon(k) >= k:
        T = ctx.horizon(k)
        u = resample_controls(ctx.route, T, ctx.max_speed)
        x = ctx.dynamics.rollout(ctx.x0, u)
        for S in itertools.combinations(range(1, T + 1), k):
            noise = np.full(T, ctx.spec_var)
            noise[[s - 1 for s in S]] = ctx.drill_var
            post = belief.conditioned(x[1:], np.zeros(T), noise)
            value = float(post.predict(facts.lattice)[1].sum()) + sum(t.value(x, u) for t in others)
            if best is None or value < best[0] - 1e-12:
                best = (value, S)
        k += 1
    return best


@pytest.mark.parametrize(
    ("left", "sigma_s", "seed"), [(9.0, 1.0, 0), (10.0, 1.0, 1), (9.0, 0.5, 2)]
)
def test_selection_equals_enumeration_on_small_instances(left, sigma_s, seed):
    ctx, belief, facts, objective = _context(left, sigma_s, seed)
    value, S = _brute_force(ctx, belief, facts, objective)
    exact = select_in_loop(ctx, "exact")
    assert exact.info["exact"] is True
    assert exact.drills == S and exact.value == pytest.approx(value, rel=1e-9)
    for method in ("greedy", "relaxed"):
        ctx2, *_ = _context(left, sigma_s, seed)
        sel = select_in_loop(ctx2, method, belief)
        assert sel.drills == S, method
        assert sel.value == pytest.approx(value, rel=1e-9)


def test_relaxed_selection_keeps_a_certified_bound():
    ctx, belief, *_ = _context(10.0, 1.0, 1)
    sel = select_in_loop(ctx, "relaxed", belief)
    # a lower bound on the lattice-trace selection problem of the longest path
    assert sel.info["relaxed_bound"] <= sel.info["relaxed_trace"] + 1e-9


@pytest.mark.parametrize("method", ["greedy", "relaxed", "exact"])
def test_selection_can_return_zero_drills(method):
    # sigma_s = 0.1: a spectrometer reading is almost exact; a drill's 3 energy units buy nothing
    ctx, belief, facts, objective = _context(9.0, 0.1, 3)
    assert _brute_force(ctx, belief, facts, objective)[1] == ()
    sel = select_in_loop(ctx, method, belief)
    assert sel.drills == () and len(sel.u) == ctx.horizon(0)


@pytest.mark.parametrize("method", ["greedy", "relaxed", "exact"])
def test_plans_never_exceed_the_energy_left_and_episodes_reach_the_goal(method):
    problem = RoverProblem(budget=20.0, sigma_s=1.0, seed=1)
    planner = GPPTOPlanner(sensor_selection=method, **FAST)
    facts = problem.make_world().facts
    costs = []
    original = planner.plan

    def plan(state, belief):
        p = original(state, belief)
        if p.steps:
            costs.append((p.info["planned_cost"], state.budget_left))
        return p

    planner.plan = plan
    rec = run_episode(problem, planner, evaluate=False)
    assert costs and all(c <= left + 1e-9 for c, left in costs)
    assert all(c > left - facts.step_cost for c, left in costs)  # the horizon uses what is left
    assert rec.budget_spent <= 20.0 + 1e-9 and rec.goal_reached


def test_drills_added_and_removed_mid_episode_keep_the_budget_exact_and_reach_the_goal():
    # An extra term that rewards long horizons (no drills) for three steps, then short ones (more
    # drills) for three, then long ones again: the selection adds drills mid-episode and removes
    # the ones not yet executed.
    def extra(facts, belief):
        w = 2.0 if 3 <= belief.n_obs < 6 else -2.0
        return CallableTerm(
            lambda x, u: w * len(u),
            grad=lambda x, u: (np.zeros_like(x), np.zeros_like(u)),
            name="horizon",
        )

    problem = RoverProblem(budget=30.0, sigma_s=0.5, seed=2)
    planner = GPPTOPlanner(sensor_selection="greedy", extra_terms=extra, **FAST)
    log = []
    original = planner.plan

    def plan(state, belief):
        p = original(state, belief)
        if p.steps:
            log.append((len(p.info["drills"]), p.info["planned_cost"], state.budget_left))
        return p

    planner.plan = plan
    rec = run_episode(problem, planner, evaluate=False)
    counts = [k for k, _, _ in log]
    assert counts[0] == 0, counts
    assert any(b > a for a, b in itertools.pairwise(counts)), counts  # drills added
    assert len(rec.drills) < max(counts), (counts, rec.drills)  # some removed before executed
    assert all(c <= left + 1e-9 and c > left - 1.0 for _, c, left in log)
    assert rec.budget_spent <= 30.0 + 1e-9 and rec.budget_spent > 29.0
    assert rec.goal_reached


def test_joint_method_registered_with_its_settings_and_overridable():
    joint = make_planner("gp-pto-joint")
    assert joint.settings.sensor_selection == "greedy"
    assert joint.settings.variance_objective == "integrated"
    assert joint.settings.line_search == "expand"
    assert make_planner("gp-pto").settings.sensor_selection == "perturbation"
    other = make_planner("gp-pto-joint", sensor_selection="exact", max_subsets=50)
    assert other.settings.sensor_selection == "exact" and other.settings.max_subsets == 50
    with pytest.raises(PlannerError, match="sensor_selection must be one of"):
        make_planner("gp-pto", sensor_selection="random")
    with pytest.raises(PlannerError, match="variance_objective must be one of"):
        make_planner("gp-pto-joint", variance_objective="grid")


def test_joint_runs_from_the_cli(tmp_path, capsys):
    from aippms_opt.cli import main

    code = main(["run", "--method", "gp-pto-joint", "--budget", "16", "--sigma", "1.0",
                 "--seed", "0", "--out", str(tmp_path), "--no-plot",
                 "-O", "max_iters=8", "-O", "selection_every=4"])  # fmt: skip
    assert code in (0, None)
    assert any(tmp_path.iterdir())


def test_resample_controls_keeps_start_end_and_speed():
    x = np.array([[0.0, 0.0], [0.3, 0.0], [0.3, 0.4]])
    u = resample_controls(x, 10, 0.1)
    assert u.shape == (10, 2)
    np.testing.assert_allclose(u.sum(axis=0), [0.3, 0.4], atol=1e-12)
    assert np.all(np.linalg.norm(u, axis=1) <= 0.1 + 1e-12)
    # 0.7 long, 0.6 affordable: drawn towards the line (0.5 long) until it fits, the end kept
    short = resample_controls(x, 6, 0.1)
    assert np.all(np.linalg.norm(short, axis=1) <= 0.1 + 1e-12)
    np.testing.assert_allclose(short.sum(axis=0), [0.3, 0.4], atol=1e-12)
    # the smallest blend that fits: steps at the speed limit (but the one that cuts the
    # corner), the corner still off the straight line
    steps = np.linalg.norm(short, axis=1)
    assert np.sum(np.isclose(steps, 0.1, rtol=1e-9)) == 5
    path = np.cumsum(short, axis=0)
    off_line = np.abs(path[:, 0] * 0.4 - path[:, 1] * 0.3) / 0.5
    assert off_line.max() > 0.05
    # the straight line itself too long (0.5 against 0.4 affordable): clamped, as far as it goes
    far = resample_controls(x, 4, 0.1)
    assert np.all(np.linalg.norm(far, axis=1) <= 0.1 + 1e-12)
    np.testing.assert_allclose(far.sum(axis=0), [0.24, 0.32], atol=1e-12)


def test_perturbation_default_is_the_paper_rule():
    problem = RoverProblem(budget=20.0, sigma_s=0.5, seed=0)
    a = run_episode(problem, GPPTOPlanner(max_iters=10), evaluate=False)
    same = GPPTOPlanner(max_iters=10, sensor_selection="perturbation", variance_objective="lattice")
    b = run_episode(problem, same, evaluate=False)
    np.testing.assert_array_equal(a.trajectory, b.trajectory)
    assert a.drills == b.drills and len(a.drills) >= 1


def test_rover_state_helper_is_consistent():
    # the plan's first state is the rover's position (no hidden reading at x0)
    problem = RoverProblem(budget=20.0, sigma_s=0.5, seed=0)
    facts = problem.make_world().facts
    planner = GPPTOPlanner(sensor_selection="greedy", **FAST)
    planner.reset(facts, problem.planner_rng())
    pos = np.asarray(facts.start, dtype=float)
    plan = planner.plan(RoverState(pos, 0.0, facts.budget, 0, pos[None]), GPBelief())
    np.testing.assert_allclose(plan.info["trajectory"][0], pos)


def test_quasi_newton_budgets_of_the_settings_and_the_bent_cold_start():
    from aippms_opt.planners.budget import bend

    s = GPPTOSettings(descent="lbfgs", max_evals=8, first_evals=400, coarse_steps=3,
                      coarse_evals=150)  # fmt: skip
    warm, cold = s.pto(), s.pto(cold=True)
    assert (warm.max_evals, warm.max_iters, warm.coarse_steps, warm.coarse_evals) == (8, 8, 1, 0)
    assert (cold.max_evals, cold.max_iters, cold.coarse_steps, cold.coarse_evals) == (
        400, 400, 3, 150,
    )  # fmt: skip
    assert GPPTOSettings(descent="lbfgs", max_evals=7).pto(cold=True).max_evals == 7
    assert GPPTOSettings(max_iters=30).pto(cold=True).max_iters == 30  # paper's descent: iterations
    for bad in ({"max_evals": 0}, {"first_evals": 0}, {"coarse_steps": 0}, {"coarse_evals": -1}):
        with pytest.raises(PlannerError, match=next(iter(bad))):
            GPPTOSettings(**bad)
    # the bend keeps every speed and moves the end by O(angle^2): closed form for a straight line
    u = np.tile([0.06, 0.08], (10, 1))
    b = bend(u, 0.02)
    np.testing.assert_allclose(np.linalg.norm(b, axis=1), 0.1, rtol=1e-15)
    np.testing.assert_allclose(b.sum(axis=0), np.cos(0.02) * u.sum(axis=0), rtol=1e-14)
    mid = b[:5].sum(axis=0)  # the first half leaves the line by 5 steps of 0.1 sin(0.02)
    lateral = abs(mid[0] * u[0, 1] - mid[1] * u[0, 0]) / 0.1
    assert lateral == pytest.approx(5 * 0.1 * np.sin(0.02), rel=1e-12)


def test_a_joint_plan_keeps_its_evaluation_budget():
    """Under descent="lbfgs" a plan's optimisations (selection rounds' re-optimisations
    included) take at most ``first_evals`` evaluations from a cold start, ``max_evals`` after."""
    from aippms_opt.planners import gp_pto_pipeline

    spent: list[int] = []
    step = gp_pto_pipeline.optimiser_step

    def counting(settings):
        run = step(settings)

        def wrapped(*args, **kwargs):
            res = run(*args, **kwargs)
            spent.append(res.evaluations)
            return res

        return wrapped

    gp_pto_pipeline.optimiser_step = counting
    try:
        planner = make_planner("gp-pto-joint", init="line", first_evals=60, max_evals=5,
                               selection_every=25)  # fmt: skip
        per_plan = []
        orig = planner._plan

        def plan(state, belief):
            spent.clear()
            out = orig(state, belief)
            per_plan.append(sum(spent))
            return out

        planner._plan = plan
        record = run_episode(RoverProblem(budget=25.0, sigma_s=0.5, seed=3), planner)
    finally:
        gp_pto_pipeline.optimiser_step = step
    assert record.goal_reached
    assert 0 < per_plan[0] <= 60 and per_plan[0] > 5
    assert all(0 < n <= 5 for n in per_plan[1:-1] if n)


def test_reselect_gives_a_later_plan_a_round_when_the_learned_model_moves():
    """gp-pto-joint's later plans (3 evaluations, below its 30 between rounds) run no selection
    round with the paper's fixed belief, so ``reselect`` changes nothing there; with a learned
    belief a refit moves the model and the next plan gets a round (the drills follow the model:
    at sigma_s = 1 the first plan's prior sees precise readings and drills nothing)."""
    from aippms_opt.belief import BeliefSettings
    from aippms_opt.planners.gp_pto_drills import model_moved

    assert not model_moved(None, (0.1, 0.01), 0.1)  # no round yet: nothing to compare
    last = (0.1, 0.01)
    assert not model_moved(last, (0.105, 0.0105), 0.1)
    assert model_moved(last, (0.1, 0.02), 0.1) and model_moved(last, (0.2, 0.01), 0.1)
    assert not model_moved(last, (0.2, 0.02), None)

    rounds: dict[str, list[int]] = {}

    class Counting(GPPTOJointPlanner):
        def plan(self, state, belief):
            plan = super().plan(state, belief)
            rounds.setdefault(self.label, []).append(int(plan.info.get("selection_rounds", 0)))
            return plan

    def run(label, belief=None, **settings):
        planner = Counting(**settings)
        planner.label = label
        return run_episode(
            RoverProblem(budget=40.0, sigma_s=1.0, seed=3), planner, belief_settings=belief
        )

    fixed = run("fixed")
    never = run("fixed, never", reselect=None)
    np.testing.assert_array_equal(fixed.trajectory, never.trajectory)
    assert fixed.drills == never.drills and sum(rounds["fixed"][1:]) == 0
    learn = BeliefSettings(hyperparameters="learn", mean="constant")
    run("learn", learn)
    run("learn, never", learn, reselect=None)
    assert sum(rounds["learn, never"][1:]) == 0
    assert sum(rounds["learn"][1:]) >= 2  # refits every 5 readings moved the model
    run("learn, late", learn, reselect_after=1000)  # never 1000 readings: no later round
    assert sum(rounds["learn, late"][1:]) == 0
    with pytest.raises(PlannerError, match="reselect"):
        GPPTOJointPlanner(reselect=-1.0)
