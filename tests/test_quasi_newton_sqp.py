"""The SQP descent of ``optimize`` (``PTOSettings(descent="sqp")``) and the constrained descent's
stopping and escape rules.

Oracles: convex LQ problems with a speed ball or a box on the controls solved by cvxpy (Clarabel at
tight tolerance); central finite differences of the gradients for the stage curvatures; the
geometry of a keep-out disc; the constrained descent itself for ``hessian="identity"``.
"""

from __future__ import annotations

import cvxpy as cp
import numpy as np
import pytest
from _lq_problems import Tracking, assert_ball_optimum, lq_oracle, reference, speed_ball_case

from aippms_opt.optim import (
    BoundaryTerm,
    ConstraintTerm,
    ControlTerm,
    DoubleIntegrator,
    GoalTerm,
    Objective,
    ObjectiveTerm,
    PTOSettings,
    PTOStatus,
    SingleIntegrator,
    optimize,
)
from aippms_opt.optim.constraints import dynamics_limits, linearise
from aippms_opt.optim.kkt import kkt_residual

QP_BACKENDS = ["clarabel", "piqp"]


def _sqp(solver: str, **kw) -> PTOSettings:
    kw.setdefault("max_iters", 100)
    return PTOSettings(descent="sqp", solver=solver, stall_term=None, **kw)


@pytest.mark.parametrize("solver", ["clarabel", "cvxpy"])
def test_sqp_speed_ball_lq_reaches_the_socp_optimum_and_stops_on_stationarity(solver):
    case = speed_ball_case(seed=11)
    # dd_tol = 0: only the KKT test can stop it before the cap
    s = _sqp(solver, kkt_tol=1e-7, dd_tol=0.0)
    res = optimize(case.dyn, case.obj, case.x0, np.zeros((case.T, 2)), s)
    # stopped by the stationarity test, well before the iteration cap
    assert res.status == PTOStatus.CONVERGED and res.iterations < 40
    assert_ball_optimum(res, case, atol=1e-4)


def test_sqp_with_a_polygon_ball_stays_in_it_and_ends_near_the_optimum():
    """PIQP takes the speed ball as the inscribed 16-gon with the current control as a vertex:
    the SQP's model of the ball is then a polygon, and it stops near, not at, the optimum."""
    case = speed_ball_case(seed=11)
    res = optimize(case.dyn, case.obj, case.x0, np.zeros((case.T, 2)), _sqp("piqp"))
    assert (np.linalg.norm(res.u, axis=1) <= case.cap * (1 + 1e-12)).all()
    assert case.best * (1 - 1e-9) <= res.value <= 1.02 * case.best
    assert res.iterations < 40


@pytest.mark.parametrize("solver", QP_BACKENDS)
def test_sqp_box_lq_reaches_the_qp_optimum_within_the_box(solver):
    T, cap = 20, 0.05
    dyn = DoubleIntegrator(h=0.7, max_accel=cap, dim=1)
    ref = 0.8 * np.sin(np.linspace(0.0, 3.0, T))[:, None]
    obj = Tracking(ref, 1.0, dims=(0,)) + GoalTerm((0.0,), Q_f=10.0, dims=(0,)) + ControlTerm(0.2)
    x0 = np.array([0.0, 0.0])
    res = optimize(dyn, obj, x0, np.zeros((T, 1)), _sqp(solver, kkt_tol=1e-8, dd_tol=0.0))
    best, U = lq_oracle(
        dyn._A, dyn._B, x0, T, ref, 1.0, np.zeros(1), 10.0, 0.2, [0], lambda U: cp.abs(U) <= cap
    )
    assert (np.abs(res.u) <= cap * (1 + 1e-12)).all()
    assert (np.abs(res.u) >= cap * (1 - 1e-6)).sum() >= 3  # the box binds
    assert res.status == PTOStatus.CONVERGED and res.iterations < 40
    assert abs(res.value - best) <= 1e-6 * abs(best)
    np.testing.assert_allclose(res.u, U, atol=1e-4)


def test_sqp_with_the_identity_hessian_is_the_constrained_descent():
    T = 25
    dyn = SingleIntegrator(max_speed=0.08)
    obj = Tracking(reference(T, seed=11), 0.5) + GoalTerm((1.2, 0.3), Q_f=100.0) + ControlTerm(0.1)
    kw = dict(solver="clarabel", max_iters=15, stall_term=None)
    a = optimize(dyn, obj, np.zeros(2), np.zeros((T, 2)), PTOSettings(descent="constrained", **kw))
    b = optimize(
        dyn,
        obj,
        np.zeros(2),
        np.zeros((T, 2)),
        PTOSettings(descent="sqp", hessian="identity", **kw),
    )
    np.testing.assert_array_equal(a.u, b.u)
    assert a.status == b.status and a.iterations == b.iterations


def _disc_case():
    centre, radius = np.array([0.5, 0.5]), 0.15
    disc = ConstraintTerm(
        lambda x: radius**2 - (x[0] - centre[0]) ** 2 - (x[1] - centre[1]) ** 2, name="keep_out"
    )
    dyn = SingleIntegrator(h=1.0, max_speed=0.08)
    x0, goal, T = np.array([0.1, 0.1]), np.array([0.9, 0.9]), 30
    u0 = np.tile((goal - x0) / T, (T, 1))  # a straight line through the disc's exact centre
    obj = GoalTerm(goal, Q_f=100.0) + ControlTerm(0.1)
    return dyn, x0, u0, obj, disc, centre, radius, goal


@pytest.mark.parametrize("descent", ["constrained", "sqp"])
def test_a_start_through_the_exact_centre_of_a_disc_escapes_it(descent):
    dyn, x0, u0, obj, disc, centre, radius, goal = _disc_case()
    start = dyn.rollout(x0, u0)
    assert np.linalg.norm(start - centre, axis=1).min() < 1e-12  # the gradient vanishes there
    s = PTOSettings(descent=descent, solver="clarabel", max_iters=200, stall_term=None)
    res = optimize(dyn, obj, x0, u0, s, constraints=[disc])
    assert np.linalg.norm(res.x - centre, axis=1).min() >= radius - 1e-6
    assert res.violation <= 1e-6 and np.linalg.norm(res.x[-1] - goal) < 1e-3
    if descent == "sqp":
        assert res.status == PTOStatus.CONVERGED and res.iterations < 50


def test_the_constrained_descent_says_converged_at_a_stationary_plan_round_a_disc():
    """Started at the SQP's KKT point, the first-order descent stops on the KKT test at once
    (it used to spend its 200 iterations and end "max_iterations")."""
    dyn, x0, u0, obj, disc, centre, radius, _ = _disc_case()
    opt = optimize(dyn, obj, x0, u0, _sqp("clarabel", kkt_tol=1e-9), constraints=[disc])
    assert opt.status == PTOStatus.CONVERGED
    s = PTOSettings(descent="constrained", solver="clarabel", max_iters=200, stall_term=None,
                    kkt_tol=1e-5)  # fmt: skip
    res = optimize(dyn, obj, x0, opt.u, s, constraints=[disc])
    assert res.status == PTOStatus.CONVERGED and res.iterations <= 3
    # the residual is an honest test: the straight line (no disc) is far from stationary
    x = dyn.rollout(x0, u0)
    _, gx, gu = obj.term_values_and_gradient(x, u0)
    lin = linearise(dyn, x, u0, limits=dynamics_limits(dyn), domain=None, terms=[], sides=16)
    r, g_norm = kkt_residual(dyn, x, u0, gx, gu, lin.lq)
    assert r > 1e-2 * g_norm


def _gradient_column(term, x, u, which, t, i, eps=1e-6):
    """Central difference of the term's gradient (``which`` 0: in x, 1: in u) along entry
    ``[t, i]`` of ``x`` or ``u``."""
    plus, minus = [x.copy(), u.copy()], [x.copy(), u.copy()]
    plus[which][t, i] += eps
    minus[which][t, i] -= eps
    return (term.gradient(*plus)[which] - term.gradient(*minus)[which]) / (2 * eps)


def test_stage_hessians_match_finite_differences_of_the_gradients():
    rng = np.random.default_rng(2)
    T = 6
    x = rng.uniform(-0.3, 1.3, (T + 1, 2))  # some states outside the unit box
    u = rng.normal(size=(T, 2))
    terms = [GoalTerm((0.4, 0.7), Q_f=[[30.0, 5.0], [5.0, 10.0]]), ControlTerm(0.3, h=0.5),
             BoundaryTerm(c=1e3), 2.5 * GoalTerm((0.1, 0.2), Q_f=4.0)]  # fmt: skip
    for term in terms:
        H = Objective((term,)).stage_hessian(x, u)
        for which, arr in ((0, x), (1, u)):
            for t, i in np.ndindex(arr.shape):
                col = _gradient_column(term, x, u, which, t, i)
                np.testing.assert_allclose(H[which][t, :, i], col[t], rtol=1e-6, atol=1e-6)
                # the curvature is per step: no coupling to other steps
                assert np.abs(np.delete(col, t, axis=0)).max(initial=0.0) <= 1e-6
    assert Tracking(reference(T, seed=11), 1.0).stage_hessian(x, u)[0][1, 0, 0] == 2.0
    assert ObjectiveTerm.stage_hessian(BoundaryTerm(), x, u) is None  # no curvature known
