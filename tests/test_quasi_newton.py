"""The quasi-Newton descent of ``optimize`` (``PTOSettings(descent="lbfgs")``).

Oracles: convex LQ problems (linear dynamics, quadratic objective) with a speed ball or a box on
the controls, solved by cvxpy (Clarabel at tight tolerance); central finite differences for the
adjoint gradient; the dynamics' limits checked on every returned plan.
"""

from __future__ import annotations

import cvxpy as cp
import numpy as np
import pytest
from _lq_problems import Tracking, assert_ball_optimum, lq_oracle, reference, speed_ball_case

from aippms_opt.errors import ProblemError
from aippms_opt.optim import (
    CasadiDynamics,
    ControlTerm,
    DoubleIntegrator,
    GoalTerm,
    PTOSettings,
    PTOStatus,
    SingleIntegrator,
    Unicycle,
    optimize,
)
from aippms_opt.optim.quasi_newton import adjoint_gradient


def _settings(**kw):
    kw.setdefault("kkt_tol", 1e-7)
    return PTOSettings(descent="lbfgs", max_iters=5000, max_evals=20000, **kw)


def test_speed_ball_lq_reaches_the_socp_optimum_and_stays_in_the_ball():
    case = speed_ball_case()
    res = optimize(case.dyn, case.obj, case.x0, np.zeros((case.T, 2)), _settings())
    assert res.status == PTOStatus.CONVERGED
    assert res.stationarity <= 1e-7 * np.abs(res.history[0].value) + 1e-5
    assert_ball_optimum(res, case, atol=1e-5)


def test_box_lq_reaches_the_qp_optimum_and_stays_in_the_box():
    T, cap = 20, 0.05
    dyn = DoubleIntegrator(h=0.7, max_accel=cap, dim=1)
    ref = 0.8 * np.sin(np.linspace(0.0, 3.0, T))[:, None]
    obj = Tracking(ref, 1.0, dims=(0,)) + GoalTerm((0.0,), Q_f=10.0, dims=(0,)) + ControlTerm(0.2)
    x0 = np.array([0.0, 0.0])
    res = optimize(dyn, obj, x0, np.zeros((T, 1)), _settings(kkt_tol=1e-9))
    best, U = lq_oracle(
        dyn._A, dyn._B, x0, T, ref, 1.0, np.zeros(1), 10.0, 0.2, [0],
        lambda U: cp.abs(U) <= cap,
    )  # fmt: skip
    assert (np.abs(res.u) <= cap).all()
    assert (np.abs(res.u) >= cap * (1 - 1e-9)).sum() >= 3  # the box binds
    assert res.status == PTOStatus.CONVERGED
    assert abs(res.value - best) <= 1e-6 * abs(best)
    np.testing.assert_allclose(res.u, U, atol=1e-5)


def test_unconstrained_lq_equals_the_dense_kkt_solve():
    """No limit: the optimum is one linear solve of the normal equations."""
    T = 15
    dyn = SingleIntegrator(max_speed=None)
    ref, goal = reference(T), np.array([1.0, 0.5])
    obj = Tracking(ref, 1.0) + GoalTerm(goal, Q_f=5.0) + ControlTerm(0.3)
    x0 = np.array([0.1, -0.1])
    res = optimize(dyn, obj, x0, np.zeros((T, 2)), _settings(kkt_tol=1e-8))
    # x_t = x0 + S u with S the lower-triangular cumulative sum (per axis)
    S = np.tril(np.ones((T, T)))
    H = 2.0 * S.T @ S + 2.0 * 5.0 * np.outer(S[-1], S[-1]) + 0.3 * np.eye(T)
    u_star = np.empty((T, 2))
    for d in range(2):
        rhs = 2.0 * S.T @ (ref[:, d] - x0[d]) + 2.0 * 5.0 * S[-1] * (goal[d] - x0[d])
        u_star[:, d] = np.linalg.solve(H, rhs)
    assert res.status == PTOStatus.CONVERGED
    np.testing.assert_allclose(res.u, u_star, atol=1e-6)


@pytest.mark.parametrize("model", ["single", "double", "unicycle"])
def test_adjoint_gradient_matches_central_differences(model):
    rng = np.random.default_rng(7)
    T = 8
    if model == "single":
        dyn, x0 = SingleIntegrator(max_speed=None), np.zeros(2)
    elif model == "double":
        dyn, x0 = DoubleIntegrator(dim=2), np.zeros(4)
    else:
        dyn, x0 = Unicycle(max_speed=None), np.array([0.1, 0.2, 0.3])
    u = 0.05 * rng.normal(size=(T, dyn.m))
    obj = Tracking(reference(T), 1.0) + GoalTerm((0.4, 0.6), Q_f=3.0) + ControlTerm(0.1)

    def f(uu):
        return obj.value(dyn.rollout(x0, uu), uu)

    x = dyn.rollout(x0, u)
    _, gx, gu = obj.term_values_and_gradient(x, u)
    g = adjoint_gradient(dyn, x, u, gx, gu)
    num = np.zeros_like(u)
    eps = 1e-6
    for idx in np.ndindex(u.shape):
        up, um = u.copy(), u.copy()
        up[idx] += eps
        um[idx] -= eps
        num[idx] = (f(up) - f(um)) / (2 * eps)
    np.testing.assert_allclose(g, num, rtol=1e-6, atol=1e-7)


def test_unicycle_box_limits_hold():
    dyn = Unicycle(max_speed=0.08, max_turn_rate=0.3)
    x0 = np.array([0.1, 0.1, 0.0])
    obj = GoalTerm((0.3, 0.9), Q_f=100.0) + ControlTerm(0.1)
    res = optimize(dyn, obj, x0, np.tile([0.04, 0.0], (30, 1)), _settings())
    assert (np.abs(res.u[:, 0]) <= 0.08).all() and (np.abs(res.u[:, 1]) <= 0.3).all()
    assert res.terms["goal"] < 1e-3
    assert res.status in (PTOStatus.CONVERGED, PTOStatus.STALLED)


def test_evaluation_budget_and_best_iterate():
    T = 30
    dyn = SingleIntegrator()
    obj = Tracking(reference(T), 1.0) + GoalTerm((1.5, 0.5), Q_f=1000.0) + ControlTerm(0.1)
    u0 = np.zeros((T, 2))
    res = optimize(dyn, obj, np.zeros(2), u0, PTOSettings(descent="lbfgs", max_evals=7))
    assert res.status == PTOStatus.MAX_ITERATIONS
    assert sum(r.n_evals for r in res.history[1:]) <= 7
    first = obj.value(dyn.rollout(np.zeros(2), u0), u0)
    assert res.value < first
    # the returned plan is the best of the run's iterates
    assert res.value <= min(r.value for r in res.history) + 1e-12
    np.testing.assert_array_equal(res.x, dyn.rollout(np.zeros(2), res.u))


def test_coarse_to_fine_first_solve_uses_both_stages_and_ends_at_the_optimum():
    T, cap = 40, 0.1
    dyn = SingleIntegrator(max_speed=cap)
    ref, goal = reference(T), np.array([1.6, 0.2])
    obj = Tracking(ref, 0.5) + GoalTerm(goal, Q_f=50.0) + ControlTerm(0.1)
    fine = optimize(dyn, obj, np.zeros(2), np.zeros((T, 2)), _settings())
    both = optimize(
        dyn, obj, np.zeros(2), np.zeros((T, 2)), _settings(coarse_steps=4, coarse_evals=30)
    )
    assert both.status in (PTOStatus.CONVERGED, PTOStatus.STALLED)
    assert abs(both.value - fine.value) <= 1e-7 * abs(fine.value)
    # a budget spent in the coarse stage alone gives controls held for 4 steps each
    only = optimize(
        dyn, obj, np.zeros(2), np.zeros((T, 2)),
        PTOSettings(descent="lbfgs", max_evals=30, coarse_steps=4, coarse_evals=30),
    )  # fmt: skip
    blocks = only.u.reshape(T // 4, 4, 2)
    np.testing.assert_array_equal(blocks, np.repeat(blocks[:, :1], 4, axis=1))
    assert only.value < only.history[0].value


def test_perturbation_restarts_on_the_new_objective():
    T = 20
    dyn = SingleIntegrator()
    obj1 = GoalTerm((1.0, 0.5), Q_f=100.0) + ControlTerm(0.1)
    obj2 = GoalTerm((0.5, 1.0), Q_f=100.0) + ControlTerm(0.1)
    calls = []

    def perturb(it, x, u, objective):
        calls.append(it)
        if it == 2:
            return x, u, obj2
        return None

    res = optimize(dyn, obj1, np.zeros(2), np.zeros((T, 2)), _settings(), perturb=perturb)
    assert 2 in calls and any(r.perturbed for r in res.history)
    assert res.objective is obj2
    assert np.linalg.norm(res.x[-1] - [0.5, 1.0]) < 0.02


def test_callback_stops_and_settings_are_checked():
    dyn = SingleIntegrator()
    obj = GoalTerm((1.0, 0.5)) + ControlTerm()
    res = optimize(
        dyn, obj, np.zeros(2), np.zeros((20, 2)), PTOSettings(descent="lbfgs"),
        callback=lambda rec: rec.iteration >= 2,
    )  # fmt: skip
    assert res.status == PTOStatus.CALLBACK and res.iterations == 2
    for bad in (dict(max_evals=0), dict(memory=0), dict(coarse_steps=0), dict(kkt_tol=-1.0)):
        with pytest.raises(ProblemError, match=next(iter(bad))):
            PTOSettings(descent="lbfgs", **bad)


def test_a_user_clamp_is_refused_with_advice():
    dyn = CasadiDynamics(lambda x, u: x + u, n=2, m=2, clamp=lambda u: np.clip(u, -0.1, 0.1))
    with pytest.raises(ProblemError, match="clamp_control"):
        optimize(dyn, GoalTerm((1, 1)), np.zeros(2), np.zeros((5, 2)), _settings())


def test_projected_lbfgs_on_a_box_qp_and_rosenbrock():
    """The minimiser itself: a convex quadratic on a box against cvxpy (several bounds bind),
    and the Rosenbrock valley without bounds."""
    from aippms_opt.optim.quasi_newton import projected_lbfgs

    rng = np.random.default_rng(5)
    n = 25
    M = rng.normal(size=(n, n))
    H, c = M @ M.T + 0.5 * np.eye(n), 3.0 * rng.normal(size=n)
    box = [(-0.5, 0.5)] * 20 + [(None, None)] * 5
    res = projected_lbfgs(
        lambda x: (0.5 * x @ H @ x + c @ x, H @ x + c), np.zeros(n), box, gtol=1e-10,
        ftol=0.0, max_iters=5000,
    )  # fmt: skip
    X = cp.Variable(n)
    cp.Problem(cp.Minimize(0.5 * cp.quad_form(X, H) + c @ X), [cp.abs(X[:20]) <= 0.5]).solve(
        solver=cp.CLARABEL, tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12
    )
    assert "PROJECTED GRADIENT" in res.message or "REDUCTION" in res.message  # no decrease left
    assert (np.abs(res.x[:20]) <= 0.5).all() and (np.abs(res.x[:20]) == 0.5).sum() >= 3
    np.testing.assert_allclose(res.x, X.value, atol=1e-6)

    def rosen(x):
        a, b = x
        return (1 - a) ** 2 + 100 * (b - a * a) ** 2, np.array(
            [-2 * (1 - a) - 400 * a * (b - a * a), 200 * (b - a * a)]
        )

    res = projected_lbfgs(rosen, np.array([-1.2, 1.0]), None, gtol=1e-10, ftol=0.0, max_iters=500)
    np.testing.assert_allclose(res.x, [1.0, 1.0], atol=1e-6)
