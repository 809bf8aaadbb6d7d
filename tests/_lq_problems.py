"""LQ problems shared by the tests of the second-order descents: a tracking term with its exact
curvature, a reference path and the cvxpy oracle (Clarabel at tight tolerance)."""

from __future__ import annotations

from types import SimpleNamespace

import cvxpy as cp
import numpy as np

from aippms_opt.optim import ControlTerm, GoalTerm, ObjectiveTerm, SingleIntegrator


class Tracking(ObjectiveTerm):
    """``w sum_t |x_t[dims] - r_t|^2`` over the states ``x_1..x_T``, with its exact curvature."""

    name = "tracking"
    lower_bound = 0.0

    def __init__(self, ref: np.ndarray, w: float, dims=(0, 1)) -> None:
        self.ref, self.w, self.dims = ref, w, list(dims)

    def value(self, x, u):
        e = x[1:, self.dims] - self.ref
        return float(self.w * np.sum(e * e))

    def gradient(self, x, u):
        gx = np.zeros_like(x)
        gx[1:, self.dims] = 2.0 * self.w * (x[1:, self.dims] - self.ref)
        return gx, np.zeros_like(u)

    def stage_hessian(self, x, u):
        Hx = np.zeros((x.shape[0], x.shape[1], x.shape[1]))
        for d in self.dims:
            Hx[1:, d, d] = 2.0 * self.w
        return Hx, None


def reference(T: int, d: int = 2, seed: int = 3) -> np.ndarray:
    """A wavy path ``[T, d]`` with a little noise."""
    t = np.linspace(0.0, 1.0, T)[:, None]
    rng = np.random.default_rng(seed)
    return np.hstack([1.4 * t, 0.3 * np.sin(4.0 * t)])[:, :d] + 0.02 * rng.normal(size=(T, d))


def lq_oracle(A, B, x0, T, ref, w, goal, Qf, R, dims, limit):
    """cvxpy: min w sum |x_t[dims] - r_t|^2 + Qf |x_T[dims] - g|^2 + 1/2 R sum |u_t|^2 subject
    to ``limit(U)``; returns the optimal value and controls."""
    m = B.shape[1]
    U = cp.Variable((T, m))
    xs, cost = [x0], 0
    for t in range(T):
        xs.append(A @ xs[-1] + B @ U[t])
        cost += w * cp.sum_squares(xs[-1][dims] - ref[t])
    cost += Qf * cp.sum_squares(xs[-1][dims] - goal) + 0.5 * R * cp.sum_squares(U)
    prob = cp.Problem(cp.Minimize(cost), [limit(U)])
    prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10)
    return prob.value, U.value


def speed_ball_case(seed: int = 3, T: int = 20, cap: float = 0.1) -> SimpleNamespace:
    """Tracking a wavy path to a goal beyond it with a speed ball of radius ``cap`` that binds:
    ``dyn, obj, x0, T, cap`` and the oracle's ``best`` value and controls ``U``."""
    dyn = SingleIntegrator(max_speed=cap)
    ref, goal = reference(T, seed=seed), np.array([1.6, 0.2])
    obj = Tracking(ref, 2.0) + GoalTerm(goal, Q_f=50.0) + ControlTerm(0.1)
    x0 = np.zeros(2)
    best, U = lq_oracle(
        np.eye(2), np.eye(2), x0, T, ref, 2.0, goal, 50.0, 0.1, [0, 1],
        lambda U: cp.norm(U, 2, axis=1) <= cap,
    )  # fmt: skip
    return SimpleNamespace(dyn=dyn, obj=obj, x0=x0, T=T, cap=cap, best=best, U=U)


def assert_ball_optimum(res, case: SimpleNamespace, atol: float) -> None:
    """The plan is inside the ball, the ball binds, and plan and value are the oracle's."""
    speed = np.linalg.norm(res.u, axis=1)
    assert (speed <= case.cap * (1 + 1e-12)).all()
    assert (speed > case.cap * (1 - 1e-6)).sum() >= 5  # the limit binds: the test is not vacuous
    assert abs(res.value - case.best) <= 1e-6 * abs(case.best)
    np.testing.assert_allclose(res.u, case.U, atol=atol)
    np.testing.assert_array_equal(res.x, case.dyn.rollout(case.x0, res.u))
