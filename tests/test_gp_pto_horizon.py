"""Receding-horizon GP-PTO (``horizon``, ``tail_points``) and the incremental trace objective
(``trace_update``): budget exactness, equivalence with the full horizon, the tail's accounting
against the unit-step plan it stands for, the bordered update against a rebuild and scikit-learn.
"""

from __future__ import annotations

import numpy as np
import pytest

from aippms_opt.cli_options import parse_options
from aippms_opt.errors import PlannerError, ProblemError
from aippms_opt.gp import GPBelief, TraceObjective
from aippms_opt.kernels import SquaredExponential
from aippms_opt.optim import ControlTerm, SingleIntegrator
from aippms_opt.optim.gp_terms import GPIntegratedVarianceTerm, GPVarianceTerm
from aippms_opt.planners.gp_pto import GPPTOJointPlanner, GPPTOPlanner, GPPTOSettings
from aippms_opt.planners.gp_pto_receding import (
    Coarse,
    StepwiseIntegrator,
    coarsen,
    expand,
    tail_sizes,
)
from aippms_opt.problems import RoverProblem, lattice_points
from aippms_opt.simulate import run_episode

# -- the tail's accounting ------------------------------------------------------------------


@pytest.mark.parametrize(
    ("n", "p", "cuts"), [(10, 3, ()), (7, 4, (2,)), (3, 5, ()), (25, 4, (1, 25, 13)), (0, 4, ())]
)
def test_tail_sizes_sum_and_cuts(n, p, cuts):
    sizes = tail_sizes(n, p, cuts)
    assert sizes.sum() == n and np.all(sizes >= 1)
    ends = set(np.cumsum(sizes).tolist())
    assert all(c in ends for c in cuts)  # a drilled unit state closes its macro-step
    assert len(sizes) <= min(p, n) + len(cuts)


def _unit_plan(rng, T):
    u = rng.normal(size=(T, 2))
    return u * (0.1 * rng.uniform(0.2, 1.0, (T, 1)) / np.linalg.norm(u, axis=1, keepdims=True))


@pytest.mark.parametrize(("T", "H", "P", "drills"), [(40, 8, 4, (3, 20, 33)), (12, 8, 3, (9,))])
def test_coarse_plan_is_the_unit_plan(T, H, P, drills):
    rng = np.random.default_rng(T)
    u = _unit_plan(rng, T)
    x0 = np.array([0.1, 0.2])
    c = coarsen(u, drills, H, P)
    assert c.h.sum() == T and np.all(c.h[:H] == 1) and len(c.h) <= H + P + len(drills)
    dyn = StepwiseIntegrator(c.h, 0.1)
    xc = dyn.rollout(x0, dyn.controls(c.u))
    xu = SingleIntegrator(1.0, 0.1).rollout(x0, u)
    # every coarse state is the unit plan's state at the end of its macro-step
    np.testing.assert_allclose(xc[1:], xu[c.ends], atol=1e-13)
    assert all(c.ends[d - 1] == du for d, du in zip(c.drills, drills, strict=True))
    # the macro-controls respect the speed limit; expanding moves no state
    assert np.all(np.linalg.norm(c.u, axis=1) <= 0.1 + 1e-15)
    u2, d2 = expand(c)
    assert d2 == drills and len(u2) == T
    np.testing.assert_allclose(SingleIntegrator(1.0, 0.1).rollout(x0, u2)[c.ends], xc[1:])
    # noise: one reading of sigma^2 / n per macro-step, sigma^2 in the window
    np.testing.assert_allclose(c.noise(0.25), 0.25 / c.h)
    np.testing.assert_array_equal(c.noise(0.25)[:H], 0.25)


def test_n_readings_at_a_point_are_one_reading_of_a_nth_the_variance():
    # the tail model's premise, against scikit-learn-free closed form: the trace objective
    rng = np.random.default_rng(1)
    belief = GPBelief()
    belief.add_many(rng.uniform(0, 1, (6, 2)), rng.normal(size=6), np.full(6, 0.25))
    obj = TraceObjective(belief, lattice_points(11))
    p = np.array([[0.4, 0.6]])
    assert obj.value(np.repeat(p, 5, axis=0), np.full(5, 0.25)) == pytest.approx(
        obj.value(p, [0.05]), rel=1e-9
    )


def test_stepwise_integrator_against_single_integrator_and_a_loop():
    rng = np.random.default_rng(2)
    T = 9
    x0, mu = rng.uniform(0, 1, 2), rng.normal(scale=0.2, size=(T, 2))
    alpha = np.cumsum(rng.normal(scale=0.05, size=(T + 1, 2)), axis=0)
    K = rng.normal(scale=0.3, size=(T, 2, 2))
    ones = StepwiseIntegrator(np.ones(T), 0.1)
    a = ones.project(x0, alpha, mu, K)
    b = SingleIntegrator(1.0, 0.1).project(x0, alpha, mu, K)
    np.testing.assert_allclose(a[0], b[0], atol=1e-14)
    np.testing.assert_allclose(a[1], b[1], atol=1e-14)
    h = rng.integers(1, 6, T).astype(float)
    dyn = StepwiseIntegrator(h, 0.1)
    x, w = dyn.project(x0, alpha, mu, K)
    xr = [x0]
    for t in range(T):  # the projection written out, in velocities: |u_t| <= 0.1
        v = (mu[t] + K[t] @ (xr[-1] - alpha[t])) / np.sqrt(h[t])
        v = v * min(1.0, 0.1 / np.linalg.norm(v))
        np.testing.assert_allclose(dyn.velocities(w)[t], v, atol=1e-14)
        xr.append(xr[-1] + h[t] * v)
    np.testing.assert_allclose(x, np.array(xr), atol=1e-14)
    np.testing.assert_allclose(dyn.rollout(x0, w), x, atol=1e-14)
    np.testing.assert_allclose(dyn.clamp_control(w), w, atol=1e-15)
    # a candidate feasible up to a clamped step: the vectorised prefix, then the loop
    mu2 = rng.normal(scale=0.03, size=(T, 2)) * np.sqrt(h)[:, None]
    mu2[5] *= 20.0  # clamped
    alpha2 = StepwiseIntegrator(h, 1e9).rollout(x0, mu2)
    x2, w2 = dyn.project(x0, alpha2, mu2, K)
    xr = [x0]
    for t in range(T):
        v = (mu2[t] + K[t] @ (xr[-1] - alpha2[t])) / np.sqrt(h[t])
        v = v * min(1.0, 0.1 / np.linalg.norm(v))
        xr.append(xr[-1] + h[t] * v)
    np.testing.assert_allclose(x2, np.array(xr), atol=1e-12)
    np.testing.assert_allclose(dyn.rollout(x0, w2), x2, atol=1e-14)
    np.testing.assert_allclose(x2[:6], alpha2[:6], atol=1e-15)  # the free prefix
    A, B = dyn.jacobians(x[:-1], w)
    np.testing.assert_array_equal(A, np.broadcast_to(np.eye(2), (T, 2, 2)))
    np.testing.assert_allclose(B, np.sqrt(h)[:, None, None] * np.eye(2))
    with pytest.raises(ProblemError, match="durations"):
        dyn.rollout(x0, w[:-1])
    with pytest.raises(ProblemError, match="durations > 0"):
        StepwiseIntegrator([1.0, 0.0], 0.1)


@pytest.mark.parametrize("seed, K_kind", [(0, "riccati"), (1, "random"), (2, "random")])
def test_stepwise_line_search_trials_equal_the_reference_projection(seed, K_kind):
    """make_trial's fast evaluator of the stepwise integrator gives the reference projection's
    arrays bit for bit over the whole step grid (free prefix, clamped steps), and rejects early
    only candidates the full objective rejects too."""
    from aippms_opt.optim import BoundaryTerm, GoalTerm, descent_direction
    from aippms_opt.optim.linesearch import ReferenceTrial, make_trial
    from aippms_opt.planners.gp_pto_receding import StepwiseTrial

    rng = np.random.default_rng(seed)
    h = np.concatenate([np.ones(12), rng.integers(2, 9, 5).astype(float)])
    T = len(h)
    dyn = StepwiseIntegrator(h, 0.1)
    x0 = rng.uniform(0.1, 0.9, 2)
    w = dyn.clamp_control(dyn.controls(rng.normal(scale=0.06, size=(T, 2))))
    x = dyn.rollout(x0, w)
    J = GoalTerm((1.0, 1.0), Q_f=1000.0) + ControlTerm(R=0.1) + BoundaryTerm(c=1e5)
    _, gx, gu = J.term_values_and_gradient(x, w)
    if K_kind == "riccati":
        sol = descent_direction(dyn, x, w, gx, gu)
        z, v, K = sol.z, sol.v, sol.K
    else:  # a direction that does not satisfy the dynamics and full gains
        z, v = rng.normal(scale=0.3, size=(T + 1, 2)), rng.normal(scale=0.3, size=(T, 2))
        z[0] = 0.0
        K = rng.normal(scale=0.4, size=(T, 2, 2))
    fast = make_trial(dyn, J, x0, x, w, z, v, K)
    ref = ReferenceTrial(dyn, x0, x, w, z, v, K)
    assert isinstance(fast, StepwiseTrial)
    Jx = J.value(x, w)
    kinds = set()
    for k in range(51):
        g = 100.0 * 0.5**k
        limit = Jx - 1e-6 * g
        got, want = fast(g, limit), ref(g, limit)
        if got is None:
            assert J.term_values_below(want[0], want[1], limit) is None
            kinds.add("early")
            continue
        np.testing.assert_array_equal(got[0], want[0])
        np.testing.assert_array_equal(got[1], want[1])
        speed = np.linalg.norm(dyn.velocities(got[1]), axis=1)
        kinds.add("clamped" if (speed >= 0.1 * (1 - 1e-12)).any() else "free")
    assert "clamped" in kinds and len(kinds) >= 2


def test_scaled_controls_carry_the_unit_steps_control_cost_and_metric():
    rng = np.random.default_rng(3)
    h = np.array([1.0, 1.0, 4.0, 3.0])
    u = rng.normal(size=(4, 2))
    dyn = StepwiseIntegrator(h, 0.1)
    w = dyn.controls(u)
    unit = np.repeat(u, h.astype(int), axis=0)
    term = ControlTerm(R=0.1)
    # 1/2 sum h_t u_t^T R u_t of the macro-steps is the unit plan's control cost
    assert term.value(None, w) == pytest.approx(term.value(None, unit), rel=1e-14)
    # a change dw moves the states as the repeated change du = dw / sqrt(h) of the unit plan, and
    # |dw|^2 is the unit plan's |du|^2
    dw = rng.normal(size=(4, 2))
    du = np.repeat(dyn.velocities(dw), h.astype(int), axis=0)
    assert np.sum(dw**2) == pytest.approx(np.sum(du**2), rel=1e-14)


# -- the planner -----------------------------------------------------------------------------


class _Checked(GPPTOPlanner):
    """GP-PTO that checks every plan's budget and the goal's reachability."""

    def plan(self, state, belief):
        plan = super().plan(state, belief)
        info = plan.info
        if "planned_cost" in info:
            assert info["planned_cost"] <= state.budget_left + 1e-9
            steps = len(info["trajectory"]) - 1
            x = np.asarray(info["trajectory"])
            assert np.all(np.linalg.norm(np.diff(x, axis=0), axis=1) <= 0.1 + 1e-12)
            if "tail" in info:
                # the goal is reachable in the steps the coarse plan stands for; with the kept
                # tail (the joint's) the soft goal term lets the plans' ends drift a few
                # hundredths, so there the goal region (0.05 round the goal) is
                slack = 0.05 if self.settings.tail_route == "kept" else 1e-9
                assert steps * 0.1 >= np.linalg.norm(x[0] - self._goal) - slack
                assert sum(info["tail"]) + info["horizon"] == steps
                self.coarse_plans += 1
        return plan

    coarse_plans = 0


@pytest.mark.parametrize(("budget", "seed"), [(45.0, 1), (60.0, 2), (45.0, 3)])
def test_receding_horizon_keeps_the_budget_and_reaches_the_goal(budget, seed):
    planner = _Checked(horizon=8, tail_points=3, max_iters=15)
    record = run_episode(RoverProblem(budget=budget, sigma_s=0.5, seed=seed), planner)
    assert record.status == "completed" and record.goal_reached
    assert planner.coarse_plans > 10


def test_horizon_at_least_the_steps_left_is_the_full_planner():
    problem = RoverProblem(budget=30.0, sigma_s=0.5, seed=1)
    full = run_episode(problem, "gp-pto")
    long = run_episode(problem, "gp-pto", planner_settings={"horizon": 30})
    assert long.drills == full.drills
    np.testing.assert_array_equal(long.trajectory, full.trajectory)
    assert long.metrics["variance_reduction"] == full.metrics["variance_reduction"]


class _CheckedJoint(_Checked, GPPTOJointPlanner):
    """gp-pto-joint (integrated objective) with the same checks."""


def test_joint_and_offline_planners_take_the_receding_horizon():
    problem = RoverProblem(budget=35.0, sigma_s=0.5, seed=4)
    joint = _CheckedJoint(sensor_selection="perturbation", horizon=8, max_iters=5)
    record = run_episode(problem, joint)
    assert record.status in ("completed", "goal_missed") and joint.coarse_plans > 10
    offline = run_episode(
        problem, "gp-pto-offline", planner_settings={"horizon": 8, "max_iters": 30}
    )
    assert offline.goal_reached


@pytest.mark.parametrize("descent", ["unconstrained", "lbfgs"])
def test_joint_planner_with_its_selection_rounds_on_the_receding_horizon(descent):
    """The selection rounds on the coarse view: every plan affordable (the checks of _Checked),
    the goal reached, coarse plans made; with the horizon at least the steps left the episode is
    the full planner's."""
    fast = {"max_iters": 10, "max_evals": 15, "first_evals": 60, "descent": descent}
    problem = RoverProblem(budget=40.0, sigma_s=0.5, seed=2)
    joint = _CheckedJoint(horizon=8, tail_points=3, **fast)
    record = run_episode(problem, joint)
    assert record.status == "completed" and record.goal_reached
    assert joint.coarse_plans >= 5, record.drills
    full = run_episode(problem, "gp-pto-joint", planner_settings=fast)
    long = run_episode(problem, "gp-pto-joint", planner_settings={**fast, "horizon": 40})
    assert long.drills == full.drills
    np.testing.assert_array_equal(long.trajectory, full.trajectory)


def test_options_from_the_command_line_and_bad_settings():
    opts = parse_options(["horizon=30", "tail_points=3", "trace_update=incremental"])
    s = GPPTOPlanner(**opts).settings
    assert (s.horizon, s.tail_points, s.trace_update) == (30, 3, "incremental")
    assert GPPTOSettings().horizon is None  # the default is the full horizon
    assert GPPTOPlanner(**parse_options(["horizon=none"])).settings.horizon is None
    for bad in (0, -3, 2.5, True, "20"):
        with pytest.raises(PlannerError, match="horizon must be"):
            GPPTOSettings(horizon=bad)
    for bad in (0, 1.5, False):
        with pytest.raises(PlannerError, match="tail_points must be"):
            GPPTOSettings(tail_points=bad)
    with pytest.raises(PlannerError, match="descent='unconstrained' or 'lbfgs'"):
        GPPTOSettings(horizon=20, descent="sqp", solver="clarabel")
    with pytest.raises(PlannerError, match="drill_payment='end'"):
        GPPTOSettings(horizon=20, drill_payment="slack")
    with pytest.raises(PlannerError, match="trace_update must be one of"):
        GPPTOSettings(trace_update="rank-one")
    with pytest.raises(PlannerError, match="lattice objective only"):
        GPPTOSettings(trace_update="incremental", variance_objective="integrated")


# -- the incremental trace objective ---------------------------------------------------------


def _belief(rng, k, kernel=None):
    belief = GPBelief() if kernel is None else GPBelief(kernel)
    if k:
        noise = np.where(rng.uniform(size=k) < 0.2, 1e-9, 0.25)
        belief.add_many(rng.uniform(0, 1, (k, 2)), rng.normal(size=k), noise)
    return belief


@pytest.mark.parametrize(("k", "j"), [(0, 1), (0, 4), (1, 1), (30, 1), (30, 3), (120, 2)])
def test_extended_trace_objective_equals_a_rebuild(k, j):
    rng = np.random.default_rng(k + 7 * j)
    belief = _belief(rng, k)
    Xq = lattice_points(11)
    old = TraceObjective(belief, Xq)
    noise = np.r_[1e-9, np.full(j - 1, 0.25)]
    belief.add_many(rng.uniform(0, 1, (j, 2)), rng.normal(size=j), noise)
    new, ref = old.extended(belief), TraceObjective(belief, Xq)
    assert new.n_obs == k + j
    Xc = rng.uniform(0, 1, (15, 2))
    noise = np.full(15, 0.25)
    noise[4] = 1e-9
    a, b = new.value_and_grad(Xc, noise), ref.value_and_grad(Xc, noise)
    assert a.value == pytest.approx(b.value, rel=1e-10, abs=1e-10)
    np.testing.assert_allclose(a.d_x, b.d_x, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(a.d_noise, b.d_noise, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(new.variances(Xc, noise), ref.variances(Xc, noise), atol=1e-10)
    assert new.prior_trace == pytest.approx(ref.prior_trace, rel=1e-12, abs=1e-12)


def test_extended_trace_objective_against_scikit_learn():
    sk = pytest.importorskip("sklearn.gaussian_process")
    from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

    rng = np.random.default_rng(11)
    belief = _belief(rng, 0)
    X = rng.uniform(0, 1, (25, 2))
    belief.add_many(X[:20], np.zeros(20), np.full(20, 0.25))
    obj = TraceObjective(belief, lattice_points(11))
    belief.add_many(X[20:], np.zeros(5), np.full(5, 0.25))
    obj = obj.extended(belief)
    Xc = rng.uniform(0, 1, (6, 2))
    allX = np.vstack([X, Xc])
    gp = sk.GaussianProcessRegressor(
        ConstantKernel(1.0, "fixed") * RBF(0.1, "fixed") + WhiteKernel(0.25, "fixed"),
        optimizer=None,
        alpha=1e-10,
    ).fit(allX, np.zeros(len(allX)))
    Xq = lattice_points(11)
    # scikit-learn's predictive std includes the white noise: take it out
    _, std = gp.predict(Xq, return_std=True)
    assert obj.value(Xc, np.full(6, 0.25)) == pytest.approx(float(np.sum(std**2 - 0.25)), rel=1e-8)


def test_extended_falls_back_to_a_rebuild_for_another_belief():
    rng = np.random.default_rng(5)
    belief = _belief(rng, 10)
    obj = TraceObjective(belief, lattice_points(5))
    assert obj.extended(belief) is obj
    other = _belief(np.random.default_rng(6), 12)  # other first observations
    Xc = rng.uniform(0, 1, (4, 2))
    ref = TraceObjective(other, lattice_points(5)).value(Xc, 0.25)
    assert obj.extended(other).value(Xc, 0.25) == ref
    wider = _belief(np.random.default_rng(5), 10, SquaredExponential(0.2, 1.0))
    ref = TraceObjective(wider, lattice_points(5)).value(Xc, 0.25)
    assert obj.extended(wider).value(Xc, 0.25) == ref


def test_incremental_trace_update_gives_the_same_episode():
    problem = RoverProblem(budget=30.0, sigma_s=0.5, seed=2)
    a = run_episode(problem, "gp-pto")
    b = run_episode(problem, "gp-pto", planner_settings={"trace_update": "incremental"})
    assert a.drills == b.drills
    np.testing.assert_allclose(a.trajectory, b.trajectory, atol=1e-8)
    assert b.metrics["variance_reduction"] == pytest.approx(
        a.metrics["variance_reduction"], rel=1e-8
    )


# -- the quasi-Newton descent on the receding horizon's macro-steps --------------------------


def test_lbfgs_on_macro_steps_reaches_the_socp_optimum_inside_each_steps_ball():
    """``StepwiseIntegrator.ball_radii`` are the bounds: |w_t| <= sqrt(h_t) max_speed, against
    cvxpy's second-order cone solve of the same LQ problem."""
    import cvxpy as cp

    from aippms_opt.optim import GoalTerm, PTOSettings, PTOStatus, optimize

    h = np.array([1.0, 1.0, 1.0, 4.0, 3.0, 5.0])
    cap, goal, Qf, R = 0.1, np.array([1.6, 0.6]), 30.0, 0.2
    dyn = StepwiseIntegrator(h, cap)
    obj = GoalTerm(goal, Q_f=Qf) + ControlTerm(R)
    settings = PTOSettings(descent="lbfgs", max_iters=5000, max_evals=5000, kkt_tol=1e-9)
    res = optimize(dyn, obj, np.zeros(2), np.zeros((len(h), 2)), settings)
    W = cp.Variable((len(h), 2))
    end = cp.sum(cp.multiply(np.sqrt(h)[:, None], W), axis=0)
    prob = cp.Problem(
        cp.Minimize(Qf * cp.sum_squares(end - goal) + 0.5 * R * cp.sum_squares(W)),
        [cp.norm(W, 2, axis=1) <= np.sqrt(h) * cap],
    )
    prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10)
    radius = np.linalg.norm(res.u, axis=1)
    assert (radius <= np.sqrt(h) * cap * (1 + 1e-12)).all()
    assert (radius >= np.sqrt(h) * cap * (1 - 1e-6)).all()  # every ball binds: goal out of reach
    assert res.status in (PTOStatus.CONVERGED, PTOStatus.STALLED)
    assert abs(res.value - prob.value) <= 1e-6 * abs(prob.value)
    np.testing.assert_allclose(res.u, W.value, atol=1e-5)
    np.testing.assert_array_equal(dyn.ball_radii(len(h)), np.sqrt(h) * cap)


def _spread_terms():
    belief = GPBelief()
    belief.add_many(np.array([[0.2, 0.3], [0.7, 0.6]]), np.zeros(2), np.full(2, 0.25))
    lattice = lattice_points(11)
    return (
        GPIntegratedVarianceTerm(belief, bounds=([0.0, 0.0], [2.0, 1.0]), noise_var=0.25),
        GPVarianceTerm(belief, lattice, noise_var=0.25),
    )


@pytest.mark.parametrize("which", [0, 1])
def test_spread_readings_gradient_against_finite_differences(which):
    rng = np.random.default_rng(3)
    x = 0.5 + np.cumsum(rng.uniform(-0.1, 0.1, (7, 2)), axis=0)
    u = np.zeros((6, 2))
    noise = 0.25 / np.array([1.0, 1.0, 3.0, 5.0, 2.0, 4.0])
    term = _spread_terms()[which].with_noise(noise, (3,), spread=np.array([1, 1, 3, 4, 2, 2]))
    _, gx, gu = term.value_and_gradient(x, u)
    fd = np.zeros_like(x)
    for i in range(1, 7):
        for j in range(2):
            e = np.zeros_like(x)
            e[i, j] = 1e-6
            fd[i, j] = (term.value(x + e, u) - term.value(x - e, u)) / 2e-6
    np.testing.assert_allclose(gx, fd, rtol=1e-5, atol=1e-7 * np.abs(gx).max())
    assert np.all(gx[0] == 0.0) and np.all(gu == 0.0)  # x[0] is the fixed start


@pytest.mark.parametrize("which", [0, 1])
def test_spread_readings_on_a_point_are_one_reading_and_ones_change_nothing(which):
    rng = np.random.default_rng(4)
    x = rng.uniform(0.1, 0.9, (7, 2))
    u = np.zeros((6, 2))
    base = _spread_terms()[which]
    plain = base.with_noise(np.full(6, 0.25), (2,))
    ones = base.with_noise(np.full(6, 0.25), (2,), spread=np.ones(6))
    assert ones.value(x, u) == plain.value(x, u)
    x[4] = x[3]  # state 4's segment is a point: 3 readings of 3 x the noise are one reading
    three = base.with_noise(np.full(6, 0.25), (2,), spread=np.array([1, 1, 1, 3, 1, 1]))
    assert three.value(x, u) == pytest.approx(plain.value(x, u), rel=1e-9)
    # a drilled state keeps its drill at its own place, the end of its segment
    Xc, noise = base.with_noise(
        np.full(6, 0.25), (4,), spread=np.array([1, 1, 1, 3, 1, 1])
    )._candidates(x)
    assert noise[5] == base.drill_var and np.all(Xc[5] == x[4]) and noise[3] == 0.75


def test_spread_readings_bad_input():
    base = _spread_terms()[0]
    x, u = np.full((4, 2), 0.5), np.zeros((3, 2))
    for bad in ([0, 1, 1], [1.5, 1, 1], [[1, 1, 1]], ["a", 1, 1], [True, 2, 1]):
        with pytest.raises(ProblemError, match="spread"):
            base.with_noise(0.25, (), spread=bad)
    with pytest.raises(ProblemError, match="spread has 2 entries"):
        base.with_noise(0.25, (), spread=np.array([1, 2])).value(x, u)
    with pytest.raises(ProblemError, match="spread has 2 entries"):  # all ones: still checked
        base.with_noise(0.25, (), spread=np.ones(2)).value(x, u)
    with pytest.raises(ProblemError, match="offsets"):
        base.with_noise(0.25, (), spread=np.array([1, 2, 1]), offsets=[[0.0, 0.0], [0.0]])
    with pytest.raises(ProblemError, match="offsets has 2 rows but spread gives 4"):
        base.with_noise(0.25, (), spread=np.array([1, 2, 1]), offsets=np.zeros((2, 2)))
    # offsets with every spread 1 move the readings at the states themselves
    moved = base.with_noise(0.25, (), spread=np.ones(3), offsets=np.full((3, 2), 0.1))
    assert moved.value(x, u) == pytest.approx(base.with_noise(0.25).value(x + 0.1, u), rel=1e-12)


def test_coarse_spread_and_tail_readings_setting():
    c = coarsen(np.zeros((30, 2)), (), window=5, points=4)
    np.testing.assert_array_equal(c.spread(3), np.minimum(c.h, 3))
    assert c.spread(3)[:5].tolist() == [1] * 5 and c.spread(1).max() == 1
    s = GPPTOPlanner(**parse_options(["horizon=5", "tail_readings=4"])).settings
    assert s.tail_readings == 4
    with pytest.raises(PlannerError, match="tail_readings"):
        GPPTOPlanner(tail_readings=0)
    problem = RoverProblem(budget=40.0, sigma_s=0.5, seed=2)
    fast = {"horizon": 8, "tail_points": 3, "max_evals": 10, "first_evals": 40}
    one = run_episode(problem, "gp-pto-joint", planner_settings=fast)
    four = run_episode(problem, "gp-pto-joint", planner_settings={**fast, "tail_readings": 4})
    assert one.goal_reached and four.goal_reached
    assert not np.array_equal(one.trajectory, four.trajectory)  # the tail is valued otherwise


def _wiggly_plan(T, seed):
    rng = np.random.default_rng(seed)
    ang = np.cumsum(rng.normal(0.0, 0.6, T))
    return 0.03 * np.column_stack([np.cos(ang), np.sin(ang)])


@pytest.mark.parametrize(("H", "P", "drills"), [(4, 3, ()), (5, 4, (2, 17, 26))])
def test_kept_route_with_a_reading_per_unit_step_is_the_unit_plans_objective(H, P, drills):
    """tail_route="kept" with as many readings as unit steps values the coarse plan exactly as
    the full planner values the unit plan it came from (same readings, same places, same
    drills), for the integrated and the lattice objectives."""
    from aippms_opt.optim import Objective
    from aippms_opt.planners.gp_pto_receding import _objective

    u = _wiggly_plan(30, 5)
    x0 = np.array([0.6, 0.5])
    x_unit = SingleIntegrator(1.0, 0.1).rollout(x0, u)
    c = coarsen(u, drills, window=H, points=P)
    dyn = StepwiseIntegrator(c.h, 0.1)
    w = dyn.controls(c.u)
    xc = dyn.rollout(x0, w)
    for term in _spread_terms():
        base = Objective([term.with_drills(drills)])
        coarse = _objective(base, c, 0.25, readings=30, x_unit=x_unit)
        assert coarse.value(xc, w) == pytest.approx(base.value(x_unit, u), rel=1e-9)
        straight = _objective(base, c, 0.25, readings=30)  # the chords: another value
        assert straight.value(xc, w) != pytest.approx(base.value(x_unit, u), rel=1e-3)


def test_route_offsets_and_kept_expansion():
    from aippms_opt.planners.gp_pto_receding import expand_kept, route_offsets

    x0 = np.array([0.2, 0.3])
    straight = np.tile([0.03, -0.02], (25, 1))
    c = coarsen(straight, (), window=5, points=4)
    x_line = SingleIntegrator(1.0, 0.1).rollout(x0, straight)
    np.testing.assert_allclose(route_offsets(c, x_line, 3), 0.0, atol=1e-15)
    u = _wiggly_plan(25, 6)
    c = coarsen(u, (), window=5, points=4)
    out, _ = expand_kept(c, u, 0.1)  # the macro-controls unchanged: the plan itself
    np.testing.assert_allclose(out, u, atol=1e-15)
    shift = np.where(np.arange(len(c.h))[:, None] < c.window, 0.0, 0.004)  # the tail moved
    moved = Coarse(c.u + shift, c.h, c.drills, c.window)
    out, _ = expand_kept(moved, u, 1.0)  # no speed limit met: each macro-step moves h_j w_j
    ends = np.concatenate([[0], c.ends])
    disp = [out[a:b].sum(axis=0) for a, b in zip(ends[:-1], ends[1:], strict=True)]
    np.testing.assert_allclose(disp, moved.u * c.h[:, None], atol=1e-12)
    w_max = np.linalg.norm(moved.u, axis=1).max()
    a_max = np.linalg.norm(u[c.window :] + 0.004, axis=1).max()  # the moved reference's speed
    assert a_max > w_max
    for limit in (w_max, 0.5 * (w_max + a_max)):  # held to the limit, the same displacement
        out, _ = expand_kept(moved, u, limit)
        assert np.linalg.norm(out, axis=1).max() <= limit * (1 + 1e-12)
        disp = [out[a:b].sum(axis=0) for a, b in zip(ends[:-1], ends[1:], strict=True)]
        np.testing.assert_allclose(disp, moved.u * c.h[:, None], atol=1e-12)


def test_kept_tail_route_episode():
    problem = RoverProblem(budget=40.0, sigma_s=0.5, seed=2)
    fast = {"horizon": 8, "tail_points": 3, "tail_readings": 4, "max_evals": 10}
    kept = run_episode(problem, "gp-pto-joint", planner_settings={**fast, "tail_route": "kept"})
    assert kept.status == "completed" and kept.goal_reached
    straight = run_episode(
        problem, "gp-pto-joint", planner_settings={**fast, "tail_route": "straight"}
    )
    assert not np.array_equal(kept.trajectory, straight.trajectory)  # the setting is used
    gp = run_episode(problem, "gp-pto", planner_settings={**fast, "tail_route": "kept"})
    assert gp.status == "completed" and gp.goal_reached
    with pytest.raises(PlannerError, match="tail_route"):
        GPPTOPlanner(tail_route="curved")
