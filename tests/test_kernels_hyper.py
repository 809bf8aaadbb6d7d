"""Kernels against scikit-learn, exact gradients, and type-II ML against scikit-learn's optimum."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as C
from sklearn.gaussian_process.kernels import Matern as SkMatern

from aippms_opt.errors import BeliefError, PlannerError
from aippms_opt.gp import GPBelief, TraceObjective
from aippms_opt.hyper import log_marginal_likelihood
from aippms_opt.kernels import Matern, SquaredExponential, make_kernel
from aippms_opt.problems import RoverProblem
from aippms_opt.simulate import run_episode

KERNELS = [
    (SquaredExponential(0.2, 1.7), C(1.7) * RBF(0.2)),
    (SquaredExponential((0.1, 0.3), 0.6), C(0.6) * RBF([0.1, 0.3])),
    (Matern(0.5, 0.15, 1.3), C(1.3) * SkMatern(0.15, nu=0.5)),
    (Matern(1.5, (0.2, 0.1), 0.8), C(0.8) * SkMatern([0.2, 0.1], nu=1.5)),
    (Matern(2.5, 0.25, 2.0), C(2.0) * SkMatern(0.25, nu=2.5)),
    (Matern(2.5, (0.05, 0.4), 1.0), C(1.0) * SkMatern([0.05, 0.4], nu=2.5)),
]


@pytest.mark.parametrize(("ours", "theirs"), KERNELS)
def test_kernels_equal_scikit_learn(ours, theirs):
    rng = np.random.default_rng(0)
    X, Y = rng.uniform(0, 1, (30, 2)), rng.uniform(0, 1, (20, 2))
    np.testing.assert_allclose(ours(X, Y), theirs(X, Y), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(ours.diag(X), theirs.diag(X), rtol=1e-12)
    # hyperparameter gradients (d/d log l and d/d log variance) against scikit-learn's
    K, grads = ours.parameter_gradients(X)
    K_sk, G_sk = theirs(X, eval_gradient=True)
    np.testing.assert_allclose(K, K_sk, rtol=1e-12, atol=1e-14)
    # scikit-learn orders theta as (log constant, log length scales)
    np.testing.assert_allclose(K, G_sk[..., 0], rtol=1e-10, atol=1e-12)
    for d, g in enumerate(grads):
        np.testing.assert_allclose(g, G_sk[..., 1 + d], rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize(("ours", "_"), KERNELS)
def test_point_gradient_by_finite_differences(ours, _):
    """grad_first is the gradient of sum_ij G_ij k(x_i, y_j) in the x_i."""
    rng = np.random.default_rng(1)
    X, Y = rng.uniform(0, 1, (6, 2)), rng.uniform(0, 1, (9, 2))
    G = rng.standard_normal((6, 9))
    g = ours.grad_first(X, [(G.copy(), ours.matrix(X, Y), Y)], scale=2.0)
    h = 1e-6
    fd = np.zeros_like(X)
    for i in range(6):
        for k in range(2):
            e = np.zeros_like(X)
            e[i, k] = h
            fd[i, k] = 2.0 * (np.sum(G * ours(X + e, Y)) - np.sum(G * ours(X - e, Y))) / (2 * h)
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize(("kernel", "_"), KERNELS)
def test_trace_objective_works_with_every_kernel(kernel, _):
    """The trace objective's value against a dense posterior, its gradient by differences."""
    rng = np.random.default_rng(2)
    belief = GPBelief(kernel)
    belief.add_many(rng.uniform(0, 1, (5, 2)), rng.standard_normal(5), 0.01)
    Xq = rng.uniform(0, 1, (40, 2))
    obj = TraceObjective(belief, Xq)
    Xc = rng.uniform(0.1, 0.9, (3, 2))
    noise = np.full(3, 0.05)
    value = obj.value(Xc, noise)
    dense = belief.conditioned(Xc, np.zeros(3), noise).predict(Xq)[1].sum()
    assert value == pytest.approx(dense, rel=1e-9)
    grad = obj.value_and_grad(Xc, noise).d_x
    h = 1e-6
    for i in range(3):
        for k in range(2):
            e = np.zeros_like(Xc)
            e[i, k] = h
            fd = (obj.value(Xc + e, noise) - obj.value(Xc - e, noise)) / (2 * h)
            assert grad[i, k] == pytest.approx(fd, rel=1e-4, abs=1e-6)


def test_bad_kernels():
    with pytest.raises(BeliefError, match="nu must be 0.5, 1.5 or 2.5"):
        Matern(nu=1.0)
    with pytest.raises(BeliefError, match="length_scale must be > 0"):
        SquaredExponential((0.1, -0.2))
    with pytest.raises(BeliefError, match="unknown kernel 'rq'"):
        make_kernel("rq")
    with pytest.raises(BeliefError, match="2 length scales"):
        SquaredExponential((0.1, 0.2))(np.zeros((2, 3)), np.zeros((2, 3)))


# ------------------------------------------------------------------------------- type-II ML


def _data(k=25, noise=0.01, seed=1):
    rng = np.random.default_rng(seed)
    X = rng.uniform(0, 1, (k, 2))
    y = np.sin(6 * X[:, 0]) + np.cos(4 * X[:, 1]) + np.sqrt(noise) * rng.standard_normal(k)
    return X, y


FITS = [
    (SquaredExponential(0.1, 1.0), C(1.0, (1e-2, 1e2)) * RBF(0.1, (1e-2, 1e1))),
    (
        SquaredExponential((0.1, 0.1), 1.0),
        C(1.0, (1e-2, 1e2)) * RBF([0.1, 0.1], (1e-2, 1e1)),
    ),
    (Matern(1.5, 0.1, 1.0), C(1.0, (1e-2, 1e2)) * SkMatern(0.1, (1e-2, 1e1), nu=1.5)),
    (Matern(2.5, (0.1, 0.1)), C(1.0, (1e-2, 1e2)) * SkMatern([0.1, 0.1], (1e-2, 1e1), nu=2.5)),
]


@pytest.mark.parametrize(("kernel", "sk_kernel"), FITS)
def test_fit_equals_scikit_learn_optimum(kernel, sk_kernel):
    X, y = _data()
    belief = GPBelief(kernel)
    belief.add_many(X, y, 0.01)
    fit = belief.fit_hyperparameters(restarts=2, rng=0)
    gpr = GaussianProcessRegressor(
        sk_kernel, alpha=0.01 + belief.jitter, n_restarts_optimizer=2, random_state=0
    ).fit(X, y)
    assert fit.log_marginal_likelihood == pytest.approx(
        gpr.log_marginal_likelihood_value_, abs=1e-5
    )
    theta_sk = np.exp(gpr.kernel_.theta)  # (variance, length scales...)
    assert fit.variance == pytest.approx(theta_sk[0], rel=2e-3)
    np.testing.assert_allclose(np.atleast_1d(fit.length_scale), theta_sk[1:], rtol=2e-3)
    # the belief now holds the fitted kernel: its posterior is scikit-learn's
    mean, var = belief.predict(X[:5])
    m_sk, s_sk = gpr.predict(X[:5], return_std=True)
    np.testing.assert_allclose(mean, m_sk, atol=1e-5)
    np.testing.assert_allclose(var, s_sk**2, atol=1e-5)


def test_learning_the_noise_equals_a_white_kernel():
    X, y = _data(noise=0.02)
    belief = GPBelief(SquaredExponential(0.1, 1.0))
    belief.add_many(X, y, 0.5)  # a wrong noise, learned back
    fit = belief.fit_hyperparameters(restarts=3, learn_noise=True)
    sk = C(1.0, (1e-2, 1e2)) * RBF(0.1, (1e-2, 1e1)) + WhiteKernel(0.5, (1e-6, 1e1))
    gpr = GaussianProcessRegressor(sk, alpha=belief.jitter, n_restarts_optimizer=3, random_state=0)
    gpr.fit(X, y)
    assert fit.log_marginal_likelihood == pytest.approx(
        gpr.log_marginal_likelihood_value_, abs=1e-5
    )
    assert fit.noise_var == pytest.approx(gpr.kernel_.k2.noise_level, rel=5e-3)
    np.testing.assert_allclose(belief.noise_var, fit.noise_var)


def test_drill_readings_keep_their_noise_when_the_noise_is_learned():
    X, y = _data()
    belief = GPBelief(SquaredExponential(0.2, 1.0))
    belief.add_many(X[:30], y[:30], 0.01)
    belief.add_many(X[30:], y[30:], 1e-9)
    belief.fit_hyperparameters(learn_noise=True, restarts=0)
    assert np.all(belief.noise_var[30:] == 1e-9) and np.all(belief.noise_var[:30] > 1e-6)


def test_gradient_of_the_likelihood_by_finite_differences():
    X, y = _data(k=15)
    noise = np.full(15, 0.01)
    noisy = np.ones(15, dtype=bool)
    for kernel in (SquaredExponential((0.2, 0.3), 0.7), Matern(0.5, 0.2, 1.1)):
        theta = np.log([*np.atleast_1d(kernel.length_scale), kernel.variance, 0.02])
        _, g = log_marginal_likelihood(theta, X, y, noise, 1e-10, noisy, kernel)
        for p in range(len(theta)):
            e = np.zeros_like(theta)
            e[p] = 1e-6
            fp = log_marginal_likelihood(theta + e, X, y, noise, 1e-10, noisy, kernel)[0]
            fm = log_marginal_likelihood(theta - e, X, y, noise, 1e-10, noisy, kernel)[0]
            assert g[p] == pytest.approx((fp - fm) / 2e-6, rel=1e-5, abs=1e-6)


def test_priors_pull_towards_their_mean():
    X, y = _data(k=10)
    free = GPBelief(SquaredExponential(0.1, 1.0))
    free.add_many(X, y, 0.01)
    tight = free.copy()
    f0 = free.fit_hyperparameters(restarts=2)
    f1 = tight.fit_hyperparameters(restarts=2, priors={"length_scale": (np.log(0.05), 1e-3)})
    assert f1.length_scale == pytest.approx(0.05, rel=1e-2)
    assert f0.length_scale > 0.1
    with pytest.raises(BeliefError, match="unknown prior 'noise_var'"):
        free.fit_hyperparameters(priors={"noise_var": (0.0, 1.0)})
    with pytest.raises(BeliefError, match="at least 2 readings"):
        GPBelief().fit_hyperparameters()


def test_simulator_learns_for_every_planner_and_records_the_values():
    p = RoverProblem(budget=25, sigma_s=0.1, seed=1, map_family="gp", gp_length_scale=0.2)
    for method in ("gp-pto", "mcts-dpw", "random"):
        settings = {"hyperparameters": "learn", "refit_every": 4}
        if method == "gp-pto":
            settings["max_iters"] = 5
        r = run_episode(p, method, planner_settings=settings)
        entries = r.hyperparameters
        assert len(entries) == len(r.plan_times)
        assert entries[0]["length_scale"] == 0.1 and not entries[0]["refit"]
        refits = [e for e in entries if e["refit"]]
        assert refits and all(e["n_obs"] >= 3 for e in refits)
        assert entries[-1]["length_scale"] != 0.1
        assert r.settings["hyperparameters"] == "learn"
        # the same seed learns the same values
        again = run_episode(p, method, planner_settings=settings)
        assert again.hyperparameters == entries
    fixed = run_episode(p, "random")
    assert {e["length_scale"] for e in fixed.hyperparameters} == {0.1}
    assert "hyperparameters" not in fixed.settings
    with pytest.raises(PlannerError, match="'fixed' or 'learn'"):
        run_episode(p, "random", planner_settings={"hyperparameters": "sometimes"})
