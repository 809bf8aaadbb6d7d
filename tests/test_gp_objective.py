"""The trace objective and its gradient against scikit-learn, a 40-digit reference and central
finite differences; expected improvement against numerical integration; error paths."""

from __future__ import annotations

import math
from decimal import Decimal, localcontext

import numpy as np
import pytest
from scipy import integrate, stats
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel

from aippms_opt import gp as gp_module
from aippms_opt.errors import BeliefError
from aippms_opt.gp import (
    GPBelief,
    SquaredExponential,
    TraceGradient,
    TraceObjective,
    expected_improvement,
    posterior_trace,
    trace_and_grad,
)

FD_STEP = 1e-6
FD_RTOL = 1e-6  # central differences: error O(h^2) plus round-off O(eps / h)


def lattice(n: int) -> np.ndarray:
    g = np.linspace(0.0, 1.0, n)
    return np.array([[x, y] for x in g for y in g])


def make_belief(k: int, rng: np.random.Generator, d: int = 2, **kw) -> GPBelief:
    belief = GPBelief(dim=d, **kw)
    if k:
        belief.add_many(rng.random((k, d)), rng.normal(size=k), rng.choice([1e-9, 0.01, 0.25], k))
    return belief


def trajectory(m: int, rng: np.random.Generator) -> np.ndarray:
    t = np.linspace(0.0, 1.0, m)[:, None]
    return np.hstack([t, t**2]) + 0.02 * rng.normal(size=(m, 2))


def central_differences(obj: TraceObjective, Xc: np.ndarray, nc: np.ndarray, step: float = FD_STEP):
    """Central differences in the locations; second-order forward differences in the noises
    (f'(s) ~ (-3 f(s) + 4 f(s + h) - f(s + 2h)) / 2h), as a noise of 1e-9 leaves no room below."""
    d_x = np.zeros_like(Xc)
    for i, j in np.ndindex(*Xc.shape):
        E = np.zeros_like(Xc)
        E[i, j] = step
        d_x[i, j] = (obj.value(Xc + E, nc) - obj.value(Xc - E, nc)) / (2 * step)
    d_noise = np.zeros_like(nc)
    f0 = obj.value(Xc, nc)
    for i in range(nc.size):
        e = np.zeros_like(nc)
        e[i] = FD_STEP
        f1, f2 = obj.value(Xc, nc + e), obj.value(Xc, nc + 2 * e)
        d_noise[i] = (-3 * f0 + 4 * f1 - f2) / (2 * FD_STEP)
    return d_x, d_noise


# -- value ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("k", [0, 15])
def test_trace_equals_sklearn_joint_fit(k):
    rng = np.random.default_rng(k)
    belief = make_belief(k, rng)
    Xq, Xc = lattice(11), trajectory(25, rng)
    nc = rng.choice([1e-9, 0.25], 25)
    kern = ConstantKernel(1.0, "fixed") * RBF(0.1, "fixed")
    X_all = np.vstack([belief.X, Xc])
    alpha = np.r_[belief.noise_var, nc] + belief.jitter
    gp = GaussianProcessRegressor(kern, alpha=alpha, optimizer=None, normalize_y=False)
    gp.fit(X_all, np.zeros(len(X_all)))  # the posterior covariance ignores the values
    ref = np.diag(gp.predict(Xq, return_cov=True)[1]).sum()
    obj = TraceObjective(belief, Xq)
    assert obj.value(Xc, nc) == pytest.approx(ref, abs=1e-8)
    assert posterior_trace(belief, Xq, Xc, nc) == pytest.approx(ref, abs=1e-8)
    assert obj.value_and_grad(Xc, nc).value == pytest.approx(obj.value(Xc, nc), abs=1e-12)
    cond = belief.conditioned(Xc, np.zeros(25), nc)
    assert cond.posterior_trace(Xq) == pytest.approx(ref, abs=1e-8)


def test_trace_without_candidates_is_the_current_trace():
    rng = np.random.default_rng(5)
    belief = make_belief(12, rng)
    Xq = lattice(11)
    current = belief.posterior_trace(Xq)
    obj = TraceObjective(belief, Xq)
    assert obj.prior_trace == pytest.approx(current, abs=1e-12)
    assert posterior_trace(belief, Xq) == current
    empty = obj.value_and_grad(np.zeros((0, 2)), np.zeros(0))
    assert empty.value == obj.prior_trace and empty.d_x.shape == (0, 2)
    assert TraceObjective(GPBelief(), Xq).value(np.zeros((0, 2)), 0.1) == pytest.approx(121.0)


def _decimal_trace(X: np.ndarray, noise: np.ndarray, Xq: np.ndarray, jitter: float) -> Decimal:
    """Summed posterior variance by Cholesky and forward substitution in 40-digit decimals."""

    def k(a, b):
        sq = sum((Decimal(float(u)) - Decimal(float(v))) ** 2 for u, v in zip(a, b, strict=True))
        return (-sq / Decimal("0.02")).exp()  # l = 0.1, variance 1

    n = len(X)
    A = [[k(X[i], X[j]) for j in range(n)] for i in range(n)]
    for i in range(n):
        A[i][i] += Decimal(float(noise[i])) + Decimal(jitter)
    L = [[Decimal(0)] * n for _ in range(n)]
    for i in range(n):
        for j in range(i + 1):
            s = A[i][j] - sum(L[i][p] * L[j][p] for p in range(j))
            L[i][j] = s.sqrt() if i == j else s / L[j][j]
    total = Decimal(0)
    for xq in Xq:
        v: list[Decimal] = []
        for i in range(n):
            v.append((k(X[i], xq) - sum(L[i][j] * v[j] for j in range(i))) / L[i][i])
        total += 1 - sum(x * x for x in v)
    return total


@pytest.mark.filterwarnings("ignore::aippms_opt.gp.InconsistentReadingsWarning")  # on purpose
def test_ill_conditioned_trace_matches_40_digit_reference():
    """Drills (1e-9) on a stationary rover, coincident candidates and near-duplicates."""
    rng = np.random.default_rng(1)
    Xd = np.vstack([rng.random((8, 2)), np.repeat([[0.3, 0.3]], 4, 0), [[0.5, 0.5]] * 2])
    nd = np.r_[np.full(8, 0.25), np.full(4, 0.01), 1e-9, 1e-9]
    belief = GPBelief()
    belief.add_many(Xd, rng.normal(size=len(Xd)), nd)
    Xc = trajectory(12, rng)
    Xc = np.vstack([Xc, Xc[[3, 7]], [[0.5, 0.5], [0.3, 0.3]], Xc[[5]] + 1e-7])
    nc = np.r_[np.full(12, 0.01), np.full(5, 1e-9)]
    Xq = lattice(5)
    with localcontext() as ctx:
        ctx.prec = 40
        ref = _decimal_trace(np.vstack([Xd, Xc]), np.r_[nd, nc], Xq, belief.jitter)
        value = TraceObjective(belief, Xq).value(Xc, nc)
        assert abs(Decimal(value) - ref) < Decimal("1e-11")


# -- gradient -----------------------------------------------------------------------------------


@pytest.mark.parametrize(("k", "d"), [(0, 2), (20, 2), (10, 3)])
def test_gradient_equals_central_differences(k, d):
    rng = np.random.default_rng(10 + k + d)
    belief = make_belief(k, rng, d=d)
    Xq = rng.random((30, d))
    Xc = rng.random((9, d))
    nc = rng.choice([1e-9, 0.01, 0.25, 1.0], 9)
    obj = TraceObjective(belief, Xq)
    g = obj.value_and_grad(Xc, nc)
    fd_x, fd_noise = central_differences(obj, Xc, nc)
    np.testing.assert_allclose(g.d_x, fd_x, rtol=FD_RTOL, atol=FD_RTOL * np.abs(fd_x).max())
    np.testing.assert_allclose(g.d_noise, fd_noise, rtol=1e-5, atol=1e-6 * fd_noise.max())
    assert np.all(g.d_noise >= 0.0)  # more noise never lowers the variance


def test_gradient_with_coincident_candidates_and_drills():
    """A trajectory with drills at its own points and at an observed drill point."""
    rng = np.random.default_rng(7)
    belief = GPBelief()
    belief.add_many([[0.4, 0.4], [0.4, 0.4], [0.6, 0.2]], [0.1, 0.1, 0.3], [1e-9, 0.25, 0.25])
    traj = trajectory(10, rng)
    Xc = np.vstack([traj, traj[[2, 6]], [[0.4, 0.4]]])
    nc = np.r_[np.full(10, 0.25), 1e-9, 1e-9, 1e-9]
    obj = TraceObjective(belief, lattice(11))
    g = obj.value_and_grad(Xc, nc)
    assert np.all(np.isfinite(g.d_x)) and np.all(np.isfinite(g.d_noise))
    # Next to a drilled point J bends on the scale l * sqrt(1e-9) ~ 3e-6: h = 1e-6 is too coarse
    # there (FD gives 2.61 for an exact 2.51 at candidate 12; 2.5128 at 1e-7, 2.51178 at 1e-8).
    fd_x, fd_noise = central_differences(obj, Xc, nc, step=1e-8)
    np.testing.assert_allclose(g.d_x, fd_x, rtol=1e-5, atol=1e-5 * np.abs(fd_x).max())
    np.testing.assert_allclose(g.d_noise[:10], fd_noise[:10], rtol=1e-5, atol=1e-7)


def test_trace_and_grad_wrapper_and_module_reexports():
    rng = np.random.default_rng(8)
    belief = make_belief(5, rng)
    Xq, Xc = lattice(6), rng.random((4, 2))
    a = trace_and_grad(belief, Xq, Xc, 0.25)
    b = TraceObjective(belief, Xq).value_and_grad(Xc, np.full(4, 0.25))
    assert isinstance(a, TraceGradient) and a.value == b.value
    np.testing.assert_array_equal(a.d_x, b.d_x)
    assert gp_module.TraceObjective is TraceObjective
    with pytest.raises(AttributeError):
        _ = gp_module.no_such_name


def test_reused_workspaces_do_not_leak_between_calls():
    rng = np.random.default_rng(9)
    belief = make_belief(10, rng)
    Xq = lattice(11)
    obj = TraceObjective(belief, Xq)
    cases = [(rng.random((m, 2)), rng.uniform(0.01, 1, m)) for m in (5, 8, 5, 3, 12, 7, 8)]
    results = [obj.value_and_grad(X, n) for X, n in cases]
    for (X, n), r in zip(cases, results, strict=True):  # earlier results were not overwritten
        fresh = TraceObjective(belief, Xq).value_and_grad(X, n)
        assert r.value == pytest.approx(fresh.value, abs=1e-12)
        np.testing.assert_allclose(r.d_x, fresh.d_x, atol=1e-12)
        np.testing.assert_allclose(r.d_noise, fresh.d_noise, atol=1e-12)


def test_objective_is_a_snapshot_and_more_candidates_help():
    rng = np.random.default_rng(11)
    belief = make_belief(6, rng)
    Xq, Xc = lattice(11), trajectory(20, rng)
    obj = TraceObjective(belief, Xq)
    before = obj.value(Xc, 0.25)
    belief.add([0.5, 0.5], 0.0, 1e-9)
    assert obj.value(Xc, 0.25) == before
    assert obj.value(Xc[:10], 0.25) > before > obj.value(np.vstack([Xc, [[0.9, 0.1]]]), 0.25)


def test_coincident_zero_noise_candidates_escalate_jitter():
    obj = TraceObjective(GPBelief(jitter=0.0), lattice(5))
    g = obj.value_and_grad(np.full((4, 2), 0.5), 0.0)
    assert np.isfinite(g.value) and np.all(np.isfinite(g.d_x)) and np.all(np.isfinite(g.d_noise))
    assert 0.0 < g.value < 25.0


# -- expected improvement -------------------------------------------------------------------------


@pytest.mark.parametrize(("mu", "var", "y_min"), [(0.2, 0.04, 0.1), (-1.0, 0.5, 0.3), (2, 1, -1)])
def test_expected_improvement_equals_integral(mu, var, y_min):
    s = math.sqrt(var)
    ref, _ = integrate.quad(
        lambda f: (y_min - f) * stats.norm.pdf(f, mu, s), -np.inf, y_min, epsabs=1e-13
    )
    assert expected_improvement([mu], [var], y_min)[0] == pytest.approx(ref, rel=1e-8, abs=1e-13)


def test_expected_improvement_limits():
    ei = expected_improvement([0.0, 1.0, 0.5, 0.5, 0.5], [0.0, 0.0, 1e-300, -1e-12, 0.0], 0.5)
    np.testing.assert_allclose(ei, [0.5, 0.0, 0.0, 0.0, 0.0], atol=1e-150)
    assert np.all(np.isfinite(ei)) and np.all(ei >= 0)
    far = expected_improvement([40.0], [1.0], 0.0)
    assert far[0] >= 0.0 and far[0] < 1e-300
    assert np.all(expected_improvement([0.0, 1.0], [1.0, 1.0], math.inf) == math.inf)
    assert np.all(expected_improvement([0.0], [1.0], -math.inf) == 0.0)


# -- error paths ---------------------------------------------------------------------------------


def test_objective_rejects_bad_input():
    obj = TraceObjective(GPBelief(), lattice(3))
    with pytest.raises(BeliefError, match="Xc has points of dimension 3"):
        obj.value(np.zeros((2, 3)), 0.1)
    with pytest.raises(BeliefError, match="noise_c must be >= 0"):
        obj.value_and_grad(np.zeros((2, 2)), [0.1, -0.1])
    with pytest.raises(BeliefError, match=r"noise_c must have shape \[2\]"):
        obj.value(np.zeros((2, 2)), [0.1, 0.1, 0.1])
    with pytest.raises(BeliefError, match="Xc must be finite"):
        obj.value([[np.nan, 0.0]], 0.1)
    with pytest.raises(BeliefError, match="Xq"):
        TraceObjective(GPBelief(), np.zeros((3, 3)))
    with pytest.raises(BeliefError, match="belief must be a GPBelief"):
        TraceObjective("belief", lattice(3))  # type: ignore[arg-type]


def test_posterior_trace_rejects_half_given_candidates():
    with pytest.raises(BeliefError, match="noise_c was given without Xc"):
        posterior_trace(GPBelief(), lattice(3), noise_c=0.1)
    with pytest.raises(BeliefError, match="Xc was given without noise_c"):
        posterior_trace(GPBelief(), lattice(3), np.zeros((1, 2)))
    with pytest.raises(BeliefError, match="belief must be a GPBelief"):
        posterior_trace(None, lattice(3))  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (([0.0, 1.0], [1.0], 0.0), "same shape"),
        (([np.nan], [1.0], 0.0), "finite"),
        (([0.0], [-0.1], 0.0), "var must be >= 0"),
        (([0.0], [1.0], float("nan")), "y_min"),
        (([0.0], [1.0], "low"), "y_min"),
        ((["a"], [1.0], 0.0), "arrays of numbers"),
    ],
)
def test_expected_improvement_rejects_bad_input(args, match):
    with pytest.raises(BeliefError, match=match):
        expected_improvement(*args)


def test_kernel_used_by_objective_is_the_beliefs():
    """A non-default kernel: the objective must use the belief's hyperparameters."""
    rng = np.random.default_rng(12)
    belief = GPBelief(SquaredExponential(0.3, 2.0))
    belief.add_many(rng.random((5, 2)), rng.normal(size=5), 0.1)
    Xq, Xc = lattice(6), rng.random((4, 2))
    ref = belief.conditioned(Xc, np.zeros(4), 0.2).posterior_trace(Xq)
    obj = TraceObjective(belief, Xq)
    assert obj.value(Xc, 0.2) == pytest.approx(ref, abs=1e-10)
    g = obj.value_and_grad(Xc, np.full(4, 0.2))
    fd_x, fd_n = central_differences(obj, Xc, np.full(4, 0.2))
    np.testing.assert_allclose(g.d_x, fd_x, rtol=FD_RTOL, atol=FD_RTOL * np.abs(fd_x).max())
    np.testing.assert_allclose(g.d_noise, fd_n, rtol=1e-5, atol=1e-6 * fd_n.max())
