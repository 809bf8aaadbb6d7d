"""Dynamics models: steps, clamps, Jacobians (finite differences, CasADi AD), projection."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from aippms_opt.errors import ProblemError
from aippms_opt.optim import (
    CasadiDynamics,
    DoubleIntegrator,
    Dynamics,
    SingleIntegrator,
    Unicycle,
    norm_clamp,
    project,
)


def _fd_jacobians(dyn: Dynamics, x: np.ndarray, u: np.ndarray, eps: float = 1e-6):
    """Central differences of the unclamped transition, one state at a time."""
    T = x.shape[0]
    A = np.zeros((T, dyn.n, dyn.n))
    B = np.zeros((T, dyn.n, dyn.m))
    for t in range(T):
        for j in range(dyn.n):
            e = np.zeros(dyn.n)
            e[j] = eps
            A[t, :, j] = (dyn.transition(x[t] + e, u[t]) - dyn.transition(x[t] - e, u[t])) / (
                2 * eps
            )
        for j in range(dyn.m):
            e = np.zeros(dyn.m)
            e[j] = eps
            B[t, :, j] = (dyn.transition(x[t], u[t] + e) - dyn.transition(x[t], u[t] - e)) / (
                2 * eps
            )
    return A, B


def _car_builder(x, u):
    return ca.vertcat(u[0] * ca.cos(x[2]), u[0] * ca.sin(x[2]), u[1])


MODELS = {
    "single": lambda: SingleIntegrator(),
    "single3d": lambda: SingleIntegrator(h=0.5, max_speed=None, dim=3),
    "double": lambda: DoubleIntegrator(h=0.5, max_accel=0.2),
    "unicycle": lambda: Unicycle(h=0.5, max_speed=None),
    "casadi-car": lambda: CasadiDynamics(_car_builder, n=3, m=2, h=0.5, continuous=True),
}


@pytest.mark.parametrize("name", sorted(MODELS))
def test_jacobians_match_finite_differences(name):
    dyn = MODELS[name]()
    rng = np.random.default_rng(0)
    x = rng.normal(size=(6, dyn.n))
    u = 0.05 * rng.normal(size=(6, dyn.m))  # inside every clamp
    A, B = dyn.jacobians(x, u)
    A_fd, B_fd = _fd_jacobians(dyn, x, u)
    assert A.shape == (6, dyn.n, dyn.n) and B.shape == (6, dyn.n, dyn.m)
    np.testing.assert_allclose(A, A_fd, atol=1e-8)
    np.testing.assert_allclose(B, B_fd, atol=1e-8)


@pytest.mark.parametrize("name", ["double", "unicycle", "single"])
def test_analytic_jacobians_equal_casadi_ad(name):
    dyn = MODELS[name]()
    rng = np.random.default_rng(1)
    x = rng.normal(size=(5, dyn.n))
    u = 0.05 * rng.normal(size=(5, dyn.m))
    A, B = dyn.jacobians(x, u)
    A_ad, B_ad = Dynamics.jacobians(dyn, x, u)  # the base class: AD of symbolic()
    np.testing.assert_allclose(A, A_ad, atol=1e-14)
    np.testing.assert_allclose(B, B_ad, atol=1e-14)


class _Pendulum(Dynamics):
    """A user model with a numpy step and a CasADi expression but no Jacobians."""

    n, m, h = 2, 1, 0.1

    def transition(self, x, u):
        x, u = np.asarray(x, float), np.asarray(u, float)
        th, om = x[..., 0], x[..., 1]
        return np.stack([th + self.h * om, om + self.h * (-np.sin(th) + u[..., 0])], axis=-1)

    def symbolic(self, x, u):
        return ca.vertcat(x[0] + self.h * x[1], x[1] + self.h * (-ca.sin(x[0]) + u[0]))


def test_user_dynamics_get_jacobians_by_ad():
    dyn = _Pendulum()
    rng = np.random.default_rng(2)
    x, u = rng.normal(size=(4, 2)), rng.normal(size=(4, 1))
    A, B = dyn.jacobians(x, u)
    A_fd, B_fd = _fd_jacobians(dyn, x, u)
    np.testing.assert_allclose(A, A_fd, atol=1e-8)
    np.testing.assert_allclose(B, B_fd, atol=1e-8)
    np.testing.assert_allclose(A[:, 1, 0], -0.1 * np.cos(x[:, 0]))  # closed form


def test_dynamics_without_jacobians_or_symbolic_says_what_to_do():
    class Bare(Dynamics):
        n, m, h = 1, 1, 1.0

        def transition(self, x, u):
            return x + u

    with pytest.raises(NotImplementedError, match="symbolic"):
        Bare().jacobians(np.zeros((2, 1)), np.zeros((2, 1)))


def test_single_integrator_clamps_norm_and_keeps_direction():
    dyn = SingleIntegrator(max_speed=0.1)
    u = np.array([[0.3, 0.4], [0.03, 0.04], [0.0, 0.0]])
    c = dyn.clamp_control(u)
    np.testing.assert_allclose(c[0], [0.06, 0.08])
    np.testing.assert_array_equal(c[1:], u[1:])
    np.testing.assert_allclose(dyn.step([1.0, 1.0], [1.0, 0.0]), [1.1, 1.0])
    np.testing.assert_allclose(norm_clamp(np.array([3.0, 4.0]), 1.0), [0.6, 0.8])


@pytest.mark.parametrize("name", sorted(MODELS))
def test_rollout_is_the_stepwise_clamped_map(name):
    dyn = MODELS[name]()
    rng = np.random.default_rng(3)
    u = 0.3 * rng.normal(size=(7, dyn.m))
    x0 = rng.normal(size=dyn.n)
    x = dyn.rollout(x0, u)
    ref = [x0]
    for t in range(7):
        ref.append(dyn.step(ref[-1], u[t]))
    np.testing.assert_allclose(x, np.array(ref), atol=1e-14)


def test_unicycle_clamps_box_and_moves_along_heading():
    dyn = Unicycle(h=1.0, max_speed=0.1, max_turn_rate=0.5)
    np.testing.assert_allclose(dyn.clamp_control([1.0, -2.0]), [0.1, -0.5])
    np.testing.assert_allclose(
        dyn.step([0.0, 0.0, np.pi / 2], [1.0, 0.0]), [0.0, 0.1, np.pi / 2], atol=1e-15
    )


def test_double_integrator_is_exact_for_constant_acceleration():
    dyn = DoubleIntegrator(h=0.5)
    x = dyn.rollout(np.zeros(4), np.tile([1.0, 2.0], (4, 1)))
    t = 2.0
    np.testing.assert_allclose(x[-1], [0.5 * t**2, t**2, t, 2 * t])


def test_casadi_dynamics_batched_transition_matches_single():
    dyn = MODELS["casadi-car"]()
    rng = np.random.default_rng(4)
    x, u = rng.normal(size=(5, 3)), rng.normal(size=(5, 2))
    batched = dyn.transition(x, u)
    single = np.array([dyn.transition(x[t], u[t]) for t in range(5)])
    np.testing.assert_allclose(batched, single)
    np.testing.assert_allclose(single, Unicycle(h=0.5, max_speed=None).transition(x, u))


@pytest.mark.parametrize("name", sorted(MODELS))
def test_projection_is_feasible_and_clamped(name):
    dyn = MODELS[name]()
    rng = np.random.default_rng(5)
    T = 9
    x0 = rng.normal(size=dyn.n)
    alpha = rng.normal(size=(T + 1, dyn.n))
    mu = rng.normal(size=(T, dyn.m))
    K = 0.3 * rng.normal(size=(T, dyn.m, dyn.n))
    x, u = project(dyn, x0, alpha, mu, K)
    np.testing.assert_array_equal(x[0], x0)
    np.testing.assert_allclose(x, dyn.rollout(x0, u), atol=1e-13)
    np.testing.assert_allclose(dyn.clamp_control(u), u, atol=0)
    # the feedback law itself, step by step
    xt = x0
    for t in range(T):
        ut = dyn.clamp_control(mu[t] + K[t] @ (xt - alpha[t]))
        np.testing.assert_allclose(u[t], ut, atol=1e-12)
        xt = dyn.step(xt, ut)


def test_planar_single_integrator_fast_projection_equals_generic_loop():
    dyn = SingleIntegrator(max_speed=0.1)
    rng = np.random.default_rng(6)
    for trial in range(60):
        T = int(rng.integers(1, 25))
        x0 = rng.uniform(size=2)
        mu = rng.normal(scale=[0.01, 0.05, 0.3][trial % 3], size=(T, 2))
        alpha = dyn.rollout(x0, mu)
        if trial % 2:  # an infeasible candidate: feedback acts from t = 0
            alpha = alpha + rng.normal(scale=0.01, size=alpha.shape)
        K = rng.normal(scale=0.5, size=(T, 2, 2))
        fast = dyn.project(x0, alpha, mu, K)
        slow = Dynamics.project(dyn, x0, alpha, mu, K)
        np.testing.assert_allclose(fast[0], slow[0], atol=1e-12)
        np.testing.assert_allclose(fast[1], slow[1], atol=1e-12)
        assert np.all(np.linalg.norm(fast[1], axis=1) <= 0.1 * (1 + 1e-15))


def test_projection_of_a_feasible_candidate_returns_it():
    dyn = SingleIntegrator(max_speed=0.1)
    rng = np.random.default_rng(7)
    u = norm_clamp(rng.normal(scale=0.1, size=(20, 2)), 0.1)
    x = dyn.rollout(np.array([0.2, 0.3]), u)
    xp, up = project(dyn, x[0], x, u, rng.normal(size=(20, 2, 2)))
    np.testing.assert_allclose(xp, x, atol=1e-14)
    np.testing.assert_allclose(up, u, atol=1e-14)


@pytest.mark.parametrize(
    "make",
    [
        lambda: SingleIntegrator(h=0.0),
        lambda: SingleIntegrator(max_speed=-1.0),
        lambda: SingleIntegrator(dim=0),
        lambda: DoubleIntegrator(h=np.nan),
        lambda: DoubleIntegrator(dim=1.5),
        lambda: Unicycle(max_turn_rate=0.0),
        lambda: CasadiDynamics("not callable", 2, 2),
        lambda: CasadiDynamics(lambda x, u: x, 0, 2),
        lambda: CasadiDynamics(lambda x, u: ca.vertcat(x, u), 2, 2),  # 4 outputs, n = 2
        lambda: CasadiDynamics(lambda x, u: x @ np.ones((3, 3)), 2, 2),  # builder raises
    ],
)
def test_invalid_models_raise_problem_error(make):
    with pytest.raises(ProblemError):
        make()


def test_invalid_shapes_raise_problem_error():
    dyn = SingleIntegrator()
    with pytest.raises(ProblemError, match="x0"):
        dyn.rollout(np.zeros(3), np.zeros((2, 2)))
    with pytest.raises(ProblemError, match="controls"):
        dyn.rollout(np.zeros(2), np.zeros((2, 3)))
    with pytest.raises(ProblemError, match="controls"):
        dyn.rollout(np.zeros(2), np.full((2, 2), np.nan))
    with pytest.raises(ProblemError, match="x\\[:-1\\]"):
        dyn.jacobians(np.zeros((3, 2)), np.zeros((2, 2)))
