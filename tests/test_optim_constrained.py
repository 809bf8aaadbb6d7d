"""The constrained descent of ``optimize`` (``PTOSettings(descent="constrained")``).

Oracles: closed-form optima (a speed-limited dash to a far goal; a box-limited goal), the
geometry of a keep-out disc, the dynamics' limits checked on the returned trajectories, central
finite differences for a ConstraintTerm's Jacobian, and the unconstrained path left bit-identical.
"""

from __future__ import annotations

import numpy as np
import pytest

from aippms_opt.errors import CapabilityError, PlannerError, ProblemError
from aippms_opt.optim import (
    BoundaryTerm,
    ConstraintTerm,
    ControlTerm,
    DoubleIntegrator,
    GoalTerm,
    PTOSettings,
    PTOStatus,
    SingleIntegrator,
    Unicycle,
    optimize,
)
from aippms_opt.optim.constraints import linearise

BACKENDS = ["osqp", "clarabel", "piqp", "cvxpy", "casadi"]
CENTER, RADIUS = np.array([0.5, 0.5]), 0.15


def _disc() -> ConstraintTerm:
    return ConstraintTerm(
        lambda x: RADIUS**2 - (x[0] - CENTER[0]) ** 2 - (x[1] - CENTER[1]) ** 2, name="keep_out"
    )


def _unicycle_case():
    dyn = Unicycle(h=1.0, max_speed=0.08, max_turn_rate=0.3)
    x0 = np.array([0.1, 0.1, np.pi / 4 + 0.05])
    u0 = np.tile([0.04, 0.0], (30, 1))
    obj = GoalTerm((0.9, 0.9), Q_f=100.0, dims=(0, 1)) + ControlTerm(0.1)
    return dyn, x0, u0, obj


@pytest.mark.parametrize("solver", ["clarabel", "osqp"])
def test_unicycle_goes_round_a_keep_out_disc_within_its_limits(solver):
    dyn, x0, u0, obj = _unicycle_case()
    start = dyn.rollout(x0, u0)
    assert np.linalg.norm(start[:, :2] - CENTER, axis=1).min() < RADIUS - 0.05  # starts inside
    s = PTOSettings(max_iters=60, solver=solver, descent="constrained", stall_term=None)
    res = optimize(dyn, obj, x0, u0, s, constraints=[_disc()])
    dist = np.linalg.norm(res.x[:, :2] - CENTER, axis=1)
    assert dist.min() >= RADIUS - 1e-6  # every state outside the disc
    assert np.abs(res.u[:, 0]).max() <= 0.08 + 1e-12 and np.abs(res.u[:, 1]).max() <= 0.3 + 1e-12
    assert np.linalg.norm(res.x[-1, :2] - [0.9, 0.9]) < 0.02
    assert res.violation <= 1e-6 and set(res.active_constraints) == {"speed", "turn_rate",
                                                                       "keep_out"}  # fmt: skip
    assert np.isfinite(res.stationarity) and res.stationarity < res.history[1].stationarity
    # without the constraint the same start drives straight through the disc
    free = optimize(dyn, obj, x0, u0, PTOSettings(max_iters=60, stall_term=None))
    assert np.linalg.norm(free.x[:, :2] - CENTER, axis=1).min() < RADIUS


def test_speed_limited_dash_to_a_far_goal_is_the_closed_form():
    """Goal far beyond reach, tiny control weight: the optimum runs at full speed on the straight
    line, every speed constraint active, ending at T * h * max_speed along the ray."""
    T, cap = 6, 0.1
    dyn = SingleIntegrator(h=1.0, max_speed=cap)
    goal = np.array([3.0, 4.0])
    obj = GoalTerm(goal, Q_f=10.0) + ControlTerm(1e-6)
    s = PTOSettings(max_iters=200, solver="clarabel", descent="constrained", stall_term=None)
    res = optimize(dyn, obj, np.zeros(2), np.zeros((T, 2)), s)
    assert np.allclose(res.x[-1], T * cap * goal / 5.0, atol=1e-5)
    assert np.allclose(np.linalg.norm(res.u, axis=1), cap, atol=1e-6)
    assert res.active_constraints == {"speed": T}
    assert res.status in (PTOStatus.CONVERGED, PTOStatus.STALLED, PTOStatus.MAX_ITERATIONS)


@pytest.mark.parametrize("solver", BACKENDS)
def test_every_backend_gives_the_same_constrained_plan(solver):
    """A rover leg with the speed ball and the domain as a constraint: each backend (polygon or
    native cone) plans the same path to within the polygon's conservatism."""
    dyn = SingleIntegrator(h=1.0, max_speed=0.1)
    obj = GoalTerm((1.2, 0.5), Q_f=100.0) + ControlTerm(0.1) + BoundaryTerm()
    s = PTOSettings(
        max_iters=60, solver=solver, descent="constrained", domain="constraint", stall_term=None
    )
    res = optimize(dyn, obj, np.array([0.2, 0.5]), np.zeros((12, 2)), s)
    ref = optimize(dyn, obj, np.array([0.2, 0.5]), np.zeros((12, 2)),
                   PTOSettings(**{**s.__dict__, "solver": "clarabel"}))  # fmt: skip
    assert "boundary" not in res.terms  # the domain is a constraint, not a penalty
    assert res.x[:, 0].max() <= 1.0 + 1e-6 and res.active_constraints["domain"] >= 1
    assert np.linalg.norm(res.u, axis=1).max() <= 0.1 + 1e-12
    # the same optimum (the first-order method may not have converged in 60 iterations)
    assert res.value == pytest.approx(ref.value, rel=1e-4)
    assert np.abs(res.x[-1] - ref.x[-1]).max() < 1e-3 and ref.status == "converged"


def test_domain_constraint_keeps_a_far_goal_plan_in_the_box():
    dyn = SingleIntegrator(h=1.0, max_speed=0.1)
    obj = GoalTerm((1.5, 1.5), Q_f=100.0) + ControlTerm(0.01) + BoundaryTerm()
    s = PTOSettings(
        max_iters=200, solver="clarabel", descent="constrained", domain="constraint",
        stall_term=None,
    )  # fmt: skip
    res = optimize(dyn, obj, np.array([0.8, 0.8]), np.zeros((8, 2)), s)
    assert np.allclose(res.x[-1], [1.0, 1.0], atol=1e-4)  # the corner nearest the goal
    assert res.x.max() <= 1.0 + 1e-6 and res.violation <= 1e-6


def test_double_integrator_speed_and_accel_limits_hold():
    dyn = DoubleIntegrator(h=1.0, max_accel=0.01, max_speed=0.05)
    obj = GoalTerm((0.9, 0.9), Q_f=100.0) + ControlTerm(0.1)
    s = PTOSettings(max_iters=80, solver="clarabel", descent="constrained", stall_term=None)
    x0 = np.array([0.1, 0.1, 0.0, 0.0])
    res = optimize(dyn, obj, x0, np.zeros((40, 2)), s)
    assert np.linalg.norm(res.u, axis=1).max() <= 0.01 + 1e-12
    assert np.linalg.norm(res.x[:, 2:], axis=1).max() <= 0.05 + 1e-6
    assert np.linalg.norm(res.x[-1, :2] - [0.9, 0.9]) < 0.05
    loose = DoubleIntegrator(h=1.0, max_accel=0.01)
    free = optimize(loose, obj, x0, np.zeros((40, 2)), PTOSettings(max_iters=80, stall_term=None))
    assert np.linalg.norm(free.x[:, 2:], axis=1).max() > 0.05  # the limit matters here
    with pytest.raises(ProblemError, match="limit on a state \\(speed\\)"):
        optimize(dyn, obj, x0, np.zeros((40, 2)), PTOSettings(max_iters=2))


def test_infeasible_constraints_stop_with_status_infeasible():
    """x_t[0] >= 1 for every t >= 1 from x_0 = 0 at speed <= 0.1: no direction can satisfy it."""
    dyn = SingleIntegrator(h=1.0, max_speed=0.1)
    far = ConstraintTerm(lambda x: 1.0 - x[0], name="far")
    s = PTOSettings(max_iters=50, solver="osqp", descent="constrained")
    res = optimize(dyn, GoalTerm((0.5, 0.5)), np.zeros(2), np.zeros((5, 2)), s, constraints=[far])
    assert res.status is PTOStatus.INFEASIBLE and res.status == "infeasible"
    assert res.violation > 0.5 and res.active_constraints["far"] == 5


def test_riccati_refuses_the_constrained_descent_by_name():
    dyn, x0, u0, obj = _unicycle_case()
    with pytest.raises(CapabilityError, match="'riccati' cannot take.*use one of osqp, clarabel"):
        optimize(dyn, obj, x0, u0, PTOSettings(descent="constrained"), constraints=[_disc()])
    with pytest.raises(ProblemError, match='needs PTOSettings\\(descent="constrained"\\)'):
        optimize(dyn, obj, x0, u0, PTOSettings(), constraints=[_disc()])
    with pytest.raises(ProblemError, match="domain must be"):
        PTOSettings(domain="constraint")
    with pytest.raises(ProblemError, match="descent must be one of"):
        PTOSettings(descent="newton")
    with pytest.raises(ProblemError, match="has none"):
        optimize(dyn, obj, x0, u0, PTOSettings(descent="constrained", domain="constraint",
                                                solver="osqp"))  # fmt: skip


def test_constraint_term_numpy_jacobian_matches_casadi_and_finite_differences():
    rng = np.random.default_rng(0)
    x = rng.uniform(0, 1, (7, 3))
    u = rng.uniform(-0.1, 0.1, (6, 2))

    def g_np(X):
        return np.stack((RADIUS**2 - ((X[:, :2] - CENTER) ** 2).sum(axis=1), X[:, 2] - 1), axis=1)

    def jac_np(X):
        J = np.zeros((X.shape[0], 2, 3))
        J[:, 0, :2] = -2 * (X[:, :2] - CENTER)
        J[:, 1, 2] = 1.0
        return J

    import casadi as ca

    cas = ConstraintTerm(
        lambda s: ca.vertcat(RADIUS**2 - (s[0] - 0.5) ** 2 - (s[1] - 0.5) ** 2, s[2] - 1)
    )
    num = ConstraintTerm(g_np, jacobian=jac_np)
    (g1, J1), (g2, J2) = cas.evaluate(x, u), num.evaluate(x, u)
    assert np.allclose(g1, g2, atol=1e-14) and np.allclose(J1, J2, atol=1e-14)
    eps = 1e-6
    for d in range(3):
        step = np.zeros(3)
        step[d] = eps
        fd = (g_np(x[1:] + step) - g_np(x[1:] - step)) / (2 * eps)
        assert np.allclose(J1[:, :, d], fd, atol=1e-8)
    bad = ConstraintTerm(g_np, jacobian=lambda X: np.zeros((X.shape[0], 3, 3)))
    with pytest.raises(ProblemError, match="jacobian must return shape"):
        bad.evaluate(x, u)
    with pytest.raises(ProblemError, match='on must be "state" or "control"'):
        ConstraintTerm(g_np, on="both")


def test_control_constraint_term_and_the_linearised_speed_ball():
    dyn = SingleIntegrator(h=1.0, max_speed=0.1)
    x = dyn.rollout(np.zeros(2), np.full((4, 2), 0.05))
    u = np.full((4, 2), 0.05)
    lower = ConstraintTerm(lambda w: 0.02 - w[1], on="control", name="vy_min")
    lin = linearise(dyn, x, u, limits=(), domain=None, terms=[lower], sides=16)
    assert np.allclose(lin.lq["E"], [[[0.0, -1.0]]] * 4) and np.allclose(lin.lq["e"], 0.03)
    from aippms_opt.optim.constraints import dynamics_limits

    lin = linearise(dyn, x, u, limits=dynamics_limits(dyn), domain=None, terms=[], sides=16)
    assert np.allclose(lin.lq["ball_center"], -u) and np.allclose(lin.lq["ball_radius"], 0.1)
    s = PTOSettings(max_iters=30, solver="osqp", descent="constrained", stall_term=None)
    res = optimize(dyn, GoalTerm((0.6, 0.0)) + ControlTerm(0.1), np.zeros(2), u, s,
                   constraints=[lower])  # fmt: skip
    assert res.u[:, 1].min() >= 0.02 - 1e-6 and res.active_constraints["vy_min"] >= 1


def test_default_descent_is_unchanged():
    """The default settings take the unconstrained path: bit-identical to an explicit
    descent="unconstrained", and no constraint report."""
    dyn, x0, u0, obj = _unicycle_case()
    a = optimize(dyn, obj, x0, u0, PTOSettings(max_iters=10))
    b = optimize(dyn, obj, x0, u0, PTOSettings(max_iters=10, descent="unconstrained"))
    assert np.array_equal(a.x, b.x) and a.value == b.value and a.active_constraints == {}
    assert PTOSettings().descent == "unconstrained" and PTOSettings().domain == "penalty"


def test_planners_take_descent_through_their_settings():
    from aippms_opt.planners.ergodic import ErgodicGPSettings
    from aippms_opt.planners.gp_pto import GPPTOPlanner, GPPTOSettings
    from aippms_opt.problems import RoverProblem
    from aippms_opt.simulate import run_episode

    with pytest.raises(PlannerError, match="'riccati' cannot take a norm ball.*osqp"):
        GPPTOSettings(descent="constrained")
    with pytest.raises(PlannerError, match="descent must be one of"):
        ErgodicGPSettings(descent="x", solver="osqp")
    assert ErgodicGPSettings(descent="constrained", solver="osqp").descent == "constrained"
    planner = GPPTOPlanner(max_iters=8, descent="constrained", solver="piqp")
    assert planner.settings.pto().descent == "constrained"
    rec = run_episode(RoverProblem(budget=20.0, seed=0), planner, evaluate=False)
    steps = np.diff(np.asarray(rec.trajectory), axis=0)
    assert np.linalg.norm(steps, axis=1).max() <= 0.1 + 1e-9


def test_domain_constraint_on_a_rectangle_keeps_the_plan_in_it():
    """A per-axis box (a field on [0, 3] x [0, 2]) as a constraint: a goal beyond the top edge is
    met at the edge (closed form: the box's corner nearest it), not a crash."""
    dyn = SingleIntegrator(h=1.0, max_speed=0.3)
    obj = GoalTerm((2.5, 2.6), Q_f=100.0) + ControlTerm(0.01) + BoundaryTerm((0.0, 0.0), (3.0, 2.0))
    s = PTOSettings(
        max_iters=200, solver="clarabel", descent="constrained", domain="constraint",
        stall_term=None,
    )  # fmt: skip
    res = optimize(dyn, obj, np.array([0.5, 0.5]), np.zeros((15, 2)), s)
    assert res.x[:, 1].max() <= 2.0 + 1e-6 and res.active_constraints["domain"] >= 1
    assert np.abs(res.x[-1] - [2.5, 2.0]).max() < 1e-2
