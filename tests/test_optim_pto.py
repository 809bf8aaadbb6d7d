"""The projection-based optimiser: LQR optimum in one step (dense KKT oracle), monotone descent,
feasibility, backend agreement, stopping rules, best-iterate tracking, perturbation, errors."""

from __future__ import annotations

import dataclasses
import time

import casadi as ca
import numpy as np
import pytest
from _problems import gp_problem as _gp_problem

from aippms_opt.errors import PlannerError, ProblemError, SolverNotAvailableError
from aippms_opt.optim import (
    CallableTerm,
    CasadiTerm,
    ControlTerm,
    DoubleIntegrator,
    GoalTerm,
    ObjectiveTerm,
    PTOSettings,
    SingleIntegrator,
    Unicycle,
    descent_direction,
    optimize,
)
from aippms_opt.solvers import available_solvers

BACKENDS = [s for s in available_solvers()]


class Tracking(ObjectiveTerm):
    """``1/2 qw sum_{t>=1} |x_t - r_t|^2 + 1/2 rw sum_t |u_t - s_t|^2``: Hessian qw I, rw I."""

    name = "tracking"
    lower_bound = 0.0

    def __init__(self, r, s, qw=1.0, rw=1.0):
        self.r, self.s, self.qw, self.rw = np.asarray(r), np.asarray(s), qw, rw

    def value(self, x, u):
        return 0.5 * self.qw * np.sum((x[1:] - self.r[1:]) ** 2) + 0.5 * self.rw * np.sum(
            (u - self.s) ** 2
        )

    def gradient(self, x, u):
        gx = self.qw * (x - self.r)
        gx[0] = 0.0
        return gx, self.rw * (u - self.s)


def _kkt_optimum(A, B, x0, r, s, qw, rw):
    """Independent dense oracle: min over (x_1..x_T, u) of the tracking cost s.t. the dynamics."""
    T, n, m = B.shape
    nx, nu = T * n, T * m
    H = np.diag(np.r_[np.full(nx, qw), np.full(nu, rw)])
    f = -np.r_[qw * r[1:].ravel(), rw * s.ravel()]
    E = np.zeros((nx, nx + nu))
    d = np.zeros(nx)
    for t in range(T):
        E[t * n : (t + 1) * n, t * n : (t + 1) * n] = np.eye(n)  # x_{t+1}
        E[t * n : (t + 1) * n, nx + t * m : nx + (t + 1) * m] = -B[t]
        if t == 0:
            d[:n] = A[0] @ x0
        else:
            E[t * n : (t + 1) * n, (t - 1) * n : t * n] = -A[t]
    kkt = np.block([[H, E.T], [E, np.zeros((nx, nx))]])
    sol = np.linalg.solve(kkt, np.r_[-f, d])
    return np.vstack([x0, sol[:nx].reshape(T, n)]), sol[nx : nx + nu].reshape(T, m)


@pytest.mark.parametrize("solver", BACKENDS)
@pytest.mark.parametrize(
    "dyn, qw, rw",
    [
        (SingleIntegrator(h=1.0, max_speed=None), 1.0, 1.0),
        (DoubleIntegrator(h=0.5), 2.0, 0.5),
    ],
    ids=["single", "double"],
)
def test_one_full_step_lands_on_the_lqr_optimum(solver, dyn, qw, rw):
    rng = np.random.default_rng(0)
    T = 12
    x0 = rng.normal(size=dyn.n)
    r = rng.normal(size=(T + 1, dyn.n))
    s = rng.normal(size=(T, dyn.m))
    term = Tracking(r, s, qw, rw)
    u_init = rng.normal(size=(T, dyn.m))
    settings = PTOSettings(max_iters=1, step0=1.0, Qn=qw, Rn=rw, solver=solver)
    res = optimize(dyn, term, x0, u_init, settings)
    A, B = dyn.jacobians(np.zeros((T, dyn.n)), np.zeros((T, dyn.m)))
    x_opt, u_opt = _kkt_optimum(A, B, x0, r, s, qw, rw)
    assert res.history[1].step == 1.0 and res.history[1].accepted
    np.testing.assert_allclose(res.u, u_opt, atol=1e-6)
    np.testing.assert_allclose(res.x, x_opt, atol=1e-6)
    # the optimum is stationary: the next iteration stops on the directional derivative
    again = optimize(dyn, term, x0, res.u, PTOSettings(solver=solver, Qn=qw, Rn=rw))
    assert again.status == "converged" and again.iterations == 1


@pytest.mark.parametrize("line_search", ["halving", "warm", "expand"])
def test_objective_never_increases_and_iterates_are_feasible(line_search):
    dyn, J, x0, u0 = _gp_problem(T=21, n_obs=3)
    seen = []

    def check(it, x, u, objective):
        seen.append(it)
        np.testing.assert_allclose(x, dyn.rollout(x0, u), atol=1e-12)
        assert np.all(np.linalg.norm(u, axis=1) <= 0.1 * (1 + 1e-12))
        return None

    res = optimize(
        dyn, J, x0, u0, PTOSettings(max_iters=25, line_search=line_search), perturb=check
    )
    values = [r.value for r in res.history if r.accepted or r.iteration == 0]
    assert len(values) > 10 and np.all(np.diff(values) <= 0)
    for r in res.history[1:]:
        if r.accepted:  # Armijo condition, as recorded
            prev = res.history[r.iteration - 1].value
            assert r.value <= prev + 1e-6 * r.step * r.directional_derivative
    assert seen == list(range(1, res.iterations + 1))
    assert res.value == min(values) and res.value == pytest.approx(J.value(res.x, res.u))
    assert res.terms == pytest.approx(J.term_values(res.x, res.u))
    assert res.value < res.history[0].value - 0.5  # real progress, not just tiny steps


def test_expand_search_reproduces_the_halving_iterates_here():
    dyn, J, x0, u0 = _gp_problem(T=21, n_obs=2, seed=3)
    a = optimize(dyn, J, x0, u0, PTOSettings(max_iters=15))
    b = optimize(dyn, J, x0, u0, PTOSettings(max_iters=15, line_search="expand"))
    assert [r.step for r in a.history] == [r.step for r in b.history]
    np.testing.assert_allclose(a.x, b.x, atol=1e-12)
    assert sum(r.n_evals for r in b.history) < 0.5 * sum(r.n_evals for r in a.history)


@pytest.mark.parametrize("solver", [s for s in BACKENDS if s != "riccati"])
def test_backends_give_the_riccati_trajectory(solver):
    dyn, J, x0, u0 = _gp_problem(T=15, n_obs=2, seed=1)
    ref = optimize(dyn, J, x0, u0, PTOSettings(max_iters=8))
    res = optimize(dyn, J, x0, u0, PTOSettings(max_iters=8, solver=solver))
    assert [r.step for r in res.history] == [r.step for r in ref.history]
    np.testing.assert_allclose(res.x, ref.x, atol=1e-6)
    assert res.value == pytest.approx(ref.value, rel=1e-7)


def test_descent_direction_is_feasible_and_its_derivative_is_minus_its_norm():
    dyn, J, x0, u0 = _gp_problem(T=10, n_obs=2)
    x = dyn.rollout(x0, u0)
    _, gx, gu = J.value_and_gradient(x, u0)
    sol = descent_direction(dyn, x, u0, gx, gu, PTOSettings(Qn=2.0, Rn=0.5))
    z, v = sol.z, sol.v
    np.testing.assert_array_equal(z[0], 0.0)
    np.testing.assert_allclose(z[1:], z[:-1] + v, atol=1e-12)  # A = I, B = h I
    dd = np.vdot(gx, z) + np.vdot(gu, v)
    # first-order optimality of the LQ problem: a'z + b'v = -(z'Q_n z + v'R_n v)
    assert dd == pytest.approx(-(2.0 * np.sum(z**2) + 0.5 * np.sum(v**2)), rel=1e-9)
    assert sol.K.shape == (10, 2, 2)


@pytest.mark.parametrize(
    "dyn, x0",
    [
        (DoubleIntegrator(h=1.0, max_accel=None), np.array([0.1, 0.1, 0.0, 0.0])),
        (Unicycle(h=1.0, max_speed=0.1, max_turn_rate=0.5), np.array([0.1, 0.1, 0.0])),
    ],
    ids=["double", "unicycle"],
)
def test_other_robots_reach_a_goal(dyn, x0):
    T = 30
    J = GoalTerm((0.8, 0.6), Q_f=100.0) + ControlTerm(R=0.1)
    u_init = np.zeros((T, dyn.m)) + 0.001
    res = optimize(dyn, J, x0, u_init, PTOSettings(max_iters=200, step0=1.0))
    np.testing.assert_allclose(res.x, dyn.rollout(x0, res.u), atol=1e-12)
    assert np.linalg.norm(res.x[-1, :2] - [0.8, 0.6]) < 0.05
    assert np.all(np.abs(dyn.clamp_control(res.u) - res.u) == 0)


def test_custom_hazard_objective_end_to_end():
    """Documented example: reach the goal while staying out of a disc (CasADi term).

    The linearisation ignores the speed clamp (docs/method.md §3: B = h I), so the plan needs some
    speed slack (T = 30 for a 1.1 path at 0.1 per step) and a moderate first step; with a saturated
    plan the line search can fail at a point that is stationary only through the clamp.
    """
    c, rad = np.array([0.5, 0.5]), 0.2

    def hazard(x, u):  # squared penetration depth into the disc, summed over states
        d = ca.sqrt((x[:, 0] - c[0]) ** 2 + (x[:, 1] - c[1]) ** 2 + 1e-12)
        return 100.0 * ca.sumsqr(ca.fmax(0, rad - d))

    dyn = SingleIntegrator(max_speed=0.1)
    x0, T = np.array([0.1, 0.12]), 30
    u0 = np.tile((np.array([0.9, 0.9]) - x0) / T, (T, 1))  # straight through the hazard
    J = GoalTerm((0.9, 0.9), Q_f=100.0) + ControlTerm() + CasadiTerm(hazard, name="hazard")
    assert np.linalg.norm(dyn.rollout(x0, u0) - c, axis=1).min() < 0.05
    settings = PTOSettings(max_iters=300, step0=0.1)
    res = optimize(dyn, J, x0, u0, settings)
    dist = np.linalg.norm(res.x - c, axis=1)
    assert dist.min() > rad - 0.01
    assert np.linalg.norm(res.x[-1] - [0.9, 0.9]) < 0.03
    assert res.terms["hazard"] < 1e-6

    # the same objective as a Python callable with its gradient gives the same plan
    def f(x, u):
        return 100.0 * np.sum(np.maximum(0, rad - np.linalg.norm(x - c, axis=1)) ** 2)

    def g(x, u):
        d = np.linalg.norm(x - c, axis=1)
        pen = np.maximum(0, rad - d)
        return (-200.0 * pen / np.maximum(d, 1e-12))[:, None] * (x - c), np.zeros_like(u)

    J2 = J.replace("hazard", CallableTerm(f, g, name="hazard"))
    res2 = optimize(dyn, J2, x0, u0, settings)
    np.testing.assert_allclose(res2.x, res.x, atol=1e-6)


def test_stopping_rules():
    dyn, J, x0, u0 = _gp_problem(T=15)
    stalled = optimize(dyn, J, x0, u0, PTOSettings(stall_tol=1e9, stall_iters=3))
    assert stalled.status == "stalled" and stalled.iterations == 3
    none = optimize(dyn, J, x0, u0, PTOSettings(max_iters=0))
    assert none.status == "max_iterations" and none.iterations == 0 and none.best_iteration == 0
    np.testing.assert_allclose(none.x, dyn.rollout(x0, u0))
    cb = optimize(dyn, J, x0, u0, callback=lambda rec: rec.iteration == 2)
    assert cb.status == "callback" and cb.iterations == 2
    watched_total = optimize(dyn, J, x0, u0, PTOSettings(stall_term="missing", max_iters=3))
    assert watched_total.status == "max_iterations"


def test_line_search_fails_on_an_ascent_gradient():
    wrong = CallableTerm(
        lambda x, u: float(np.sum(x**2)), lambda x, u: (-2 * x, np.zeros_like(u)), name="bad"
    )
    dyn = SingleIntegrator()
    res = optimize(
        dyn, wrong, np.array([0.5, 0.5]), np.full((5, 2), 0.05), PTOSettings(max_halvings=5)
    )
    assert res.status == "line_search_failed" and res.history[1].n_evals == 6
    assert res.best_iteration == 0


def test_min_move_tries_only_the_steps_that_move_the_plan():
    # every step fails (ascent gradient), so a search tries exactly the grid steps g with
    # g * max(|z|, |v|) >= min_move: all 51 without min_move, fewer as it grows, none at last
    wrong = CallableTerm(
        lambda x, u: float(np.sum(x**2)), lambda x, u: (-2 * x, np.zeros_like(u)), name="bad"
    )
    dyn, x0, u = SingleIntegrator(), np.array([0.5, 0.5]), np.full((5, 2), 0.05)
    x = dyn.rollout(x0, u)
    gx, gu = wrong.gradient(x, u)
    sol = descent_direction(dyn, x, u, gx, gu, PTOSettings())
    reach = max(np.abs(sol.z).max(), np.abs(sol.v).max())
    grid = [100.0 * 0.5**k for k in range(51)]
    tried = []
    for m in (0.0, 1e-6, 1e-2, 1.0, 1e3 * reach):
        res = optimize(dyn, wrong, x0, u, PTOSettings(min_move=m))
        assert res.status == "line_search_failed" and res.best_iteration == 0
        assert res.history[1].n_evals == sum(g * reach >= m for g in grid)
        tried.append(res.history[1].n_evals)
    assert tried[0] == 51 and tried[-1] == 0 and tried == sorted(tried, reverse=True)
    assert len(set(tried)) == len(tried)  # each threshold cuts more steps


def test_min_move_keeps_the_iterates_whose_steps_move_the_plan():
    dyn, J, x0, u0 = _gp_problem(T=21, n_obs=3)
    a = optimize(dyn, J, x0, u0, PTOSettings(max_iters=20))
    b = optimize(dyn, J, x0, u0, PTOSettings(max_iters=20, min_move=1e-9))
    moved = [r for r in a.history[1:] if r.accepted]
    assert len(moved) == 20  # no search failed, so the cut steps were never reached
    assert [r.step for r in a.history] == [r.step for r in b.history]
    np.testing.assert_array_equal(a.u, b.u)
    assert sum(r.n_evals for r in b.history) <= sum(r.n_evals for r in a.history)


def test_time_limit_returns_the_best_plan_so_far():
    dyn, J, x0, u0 = _gp_problem(T=15)

    def slow(x, u):
        time.sleep(0.002)
        return 0.0

    Js = J + CallableTerm(slow, lambda x, u: (np.zeros_like(x), np.zeros_like(u)), name="slow")
    res = optimize(dyn, Js, x0, u0, PTOSettings(max_iters=10_000, time_limit=0.15))
    assert res.status == "time_limit" and 0 < res.iterations < 10_000
    assert res.value == min(r.value for r in res.history)
    t0 = time.perf_counter()
    immediate = optimize(dyn, J, x0, u0, PTOSettings(time_limit=1e-9))
    assert immediate.status == "time_limit" and immediate.best_iteration == 0
    assert time.perf_counter() - t0 < 1.0


def test_perturbation_shortens_the_horizon_and_changes_drills():
    dyn, J, x0, u0 = _gp_problem(T=21, n_obs=2)

    def drill_once(it, x, u, objective):
        if it != 3:
            return None
        u2 = u[:-3]
        var = objective["variance"].with_drills((5, 10))
        return dyn.rollout(x0, u2), u2, objective.replace("variance", var)

    res = optimize(dyn, J, x0, u0, PTOSettings(max_iters=10), perturb=drill_once)
    assert res.history[3].perturbed and res.u.shape == (18, 2) and res.x.shape == (19, 2)
    assert res.objective["variance"].drills == (5, 10)
    assert res.value == pytest.approx(res.objective.value(res.x, res.u))


def test_best_iterate_survives_a_worse_perturbation():
    dyn, J, x0, u0 = _gp_problem(T=15)
    penalty = CallableTerm(lambda x, u: 1e3, lambda x, u: (0 * x, 0 * u), name="penalty")

    def worsen(it, x, u, objective):
        return (x, u, objective + penalty) if it == 4 else None

    res = optimize(dyn, J, x0, u0, PTOSettings(max_iters=8), perturb=worsen)
    assert res.best_iteration == 4 and "penalty" not in res.objective
    assert res.value == pytest.approx(J.value(res.x, res.u))
    assert res.history[4].value > res.value + 900


@pytest.mark.parametrize(
    "field, value",
    [
        ("max_iters", -1),
        ("max_iters", 2.5),
        ("max_halvings", True),
        ("Qn", 0.0),
        ("Rn", np.nan),
        ("step0", -1.0),
        ("armijo_c", 1.0),
        ("dd_tol", -1.0),
        ("min_move", -1e-6),
        ("min_move", np.nan),
        ("stall_tol", np.inf),
        ("stall_iters", -2),
        ("time_limit", 0.0),
        ("solver", ""),
        ("solver_options", [("a", 1)]),
        ("line_search", "golden"),
    ],
)
def test_invalid_settings_raise(field, value):
    with pytest.raises(ProblemError, match=field):
        PTOSettings(**{field: value})


def test_settings_are_frozen_and_options_immutable():
    s = PTOSettings(solver="osqp", solver_options={"eps_abs": 1e-9})
    with pytest.raises(AttributeError):
        s.max_iters = 3
    with pytest.raises(TypeError):
        s.solver_options["eps_abs"] = 1.0


def test_optimize_input_errors():
    dyn, J, x0, u0 = _gp_problem(T=15)
    with pytest.raises(ProblemError, match="Dynamics"):
        optimize("rover", J, x0, u0)
    with pytest.raises(ProblemError, match="Objective"):
        optimize(dyn, lambda x, u: 0.0, x0, u0)
    with pytest.raises(ProblemError, match="PTOSettings"):
        optimize(dyn, J, x0, u0, {"max_iters": 3})
    with pytest.raises(ProblemError, match="x0"):
        optimize(dyn, J, np.zeros(3), u0)
    with pytest.raises(ProblemError, match="at least one"):
        optimize(dyn, J, x0, np.zeros((0, 2)))
    bad = CallableTerm(lambda x, u: np.nan, lambda x, u: (0 * x, 0 * u), name="nan")
    with pytest.raises(ProblemError, match="non-finite"):
        optimize(dyn, J + bad, x0, u0)
    with pytest.raises(SolverNotAvailableError):
        optimize(dyn, J, x0, u0, PTOSettings(solver="gurobi-lq"))


def test_perturb_must_return_a_consistent_triple():
    dyn, J, x0, u0 = _gp_problem(T=15)
    with pytest.raises(PlannerError, match="tuple"):
        optimize(dyn, J, x0, u0, perturb=lambda it, x, u, o: "drill")
    with pytest.raises(PlannerError, match="rollout"):
        optimize(dyn, J, x0, u0, perturb=lambda it, x, u, o: (x + 0.01, u, o))


def test_history_arrays_for_plots():
    dyn, J, x0, u0 = _gp_problem(T=15)
    res = optimize(dyn, J, x0, u0, PTOSettings(max_iters=5))
    var = res.history_array("variance")
    np.testing.assert_array_equal(var, [r.terms["variance"] for r in res.history])
    assert res.history_array("value").shape == (6,) and res.status == "max_iterations"
    assert np.all(res.history_array("t_gradient") >= 0)


def _checked_direction(dyn, x, u, gx, gu, s):
    """The descent direction through the public, fully checked path (LQProblem, solve_lq)."""
    from aippms_opt.solvers import descent_problem, solve_lq

    A, B = dyn.jacobians(x[:-1], u)
    return solve_lq(descent_problem(gx, gu, A, B, Q_n=s.Qn, R_n=s.Rn), solver="riccati")


@pytest.mark.parametrize(
    "dyn, x0",
    [
        (SingleIntegrator(h=1.0, max_speed=0.1), np.array([0.5, 0.5])),
        (SingleIntegrator(h=0.5, max_speed=None, dim=3), np.zeros(3)),
        (DoubleIntegrator(h=0.5), np.zeros(4)),
        (Unicycle(h=0.5), np.array([0.1, 0.2, 0.3])),
    ],
)
def test_fast_descent_step_is_bit_identical_to_the_checked_path(dyn, x0):
    from aippms_opt.optim import pto

    rng = np.random.default_rng(3)
    s = PTOSettings(Qn=0.7, Rn=1.3)
    for T in (5, 17, 5):  # a horizon seen again comes from the per-horizon arrays
        u = 0.05 * rng.standard_normal((T, dyn.m))
        x = dyn.rollout(x0, u)
        gx, gu = rng.standard_normal((T + 1, dyn.n)), rng.standard_normal((T, dyn.m))
        assert pto._riccati_descent(dyn, x, u, gx, gu, s) is not None  # the fast path is taken
        ref = _checked_direction(dyn, x, u, gx, gu, s)
        sol = descent_direction(dyn, x, u, gx, gu, s)
        z, v, K = pto._direction(dyn, x, u, gx, gu, s)
        for got in ((sol.z, sol.v, sol.K), (z, v, K)):
            for a, b in zip(got, (ref.z, ref.v, ref.K), strict=True):
                assert a.tobytes() == b.tobytes()
        assert sol.objective == ref.objective and sol.k.tobytes() == ref.k.tobytes()


def test_fast_descent_step_keeps_the_checked_errors():
    dyn = SingleIntegrator()
    u = np.zeros((4, 2))
    x = dyn.rollout(np.zeros(2), u)
    gx, gu = np.ones((5, 2)), np.ones((4, 2))
    gx[2, 1] = np.nan
    with pytest.raises(ProblemError, match=r"LQProblem.q has a non-finite entry at index \(2, 1\)"):
        descent_direction(dyn, x, u, gx, gu)
    with pytest.raises(ProblemError, match="x must have shape"):
        descent_direction(dyn, x[:-1], u, np.ones((4, 2)), gu)
    bad = u.copy()
    bad[1, 0] = np.inf
    with pytest.raises(ProblemError, match="controls must be finite"):
        descent_direction(dyn, x, bad, np.ones((5, 2)), gu)


@pytest.mark.parametrize("line_search", ["warm", "expand"])
def test_min_move_search_starting_below_the_cut_tries_the_smallest_step_that_moves(line_search):
    # the first search accepts a tiny step (a steep gradient); the next direction is 1000x
    # shorter, so the warm start (twice the last step) moves the plan by less than min_move:
    # the search must still try the steps that move it by min_move, not fail untried
    calls, rho, min_move = [], 1.0, 0.01

    def fn(x, u):
        return -x[-1, 0] + (1e6 if abs(x[-1, 0]) > rho else 0.0)

    def grad(x, u):
        calls.append(1)
        gx = np.zeros_like(x)
        gx[-1, 0] = -1e4 if len(calls) == 1 else -10.0
        return gx, np.zeros_like(u)

    dyn, x0, u0 = SingleIntegrator(max_speed=None), np.zeros(2), np.zeros((1, 2))
    s = PTOSettings(max_iters=2, line_search=line_search, min_move=min_move, stall_iters=0)
    res = optimize(dyn, CallableTerm(fn, grad), x0, u0, s)
    first, second = res.history[1], res.history[2]
    assert first.accepted and first.step < 1e-3
    assert second.n_evals >= 1 and second.accepted, res.status
    calls.clear()
    after_first = optimize(dyn, CallableTerm(fn, grad), x0, u0, dataclasses.replace(s, max_iters=1))
    assert np.abs(res.x - after_first.x).max() >= min_move  # the second step moved the plan
