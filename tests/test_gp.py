"""The GP belief against scikit-learn, closed forms and its own batch form; numerics; errors."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel

from aippms_opt.errors import BeliefError
from aippms_opt.gp import GPBelief, SquaredExponential, cholesky_escalating

TOL = {"mean": 1e-9, "var": 1e-10, "chol": 1e-11}  # one tolerance table for the suite


def lattice(n: int) -> np.ndarray:
    g = np.linspace(0.0, 1.0, n)
    return np.array([[x, y] for x in g for y in g])


def sklearn_gp(kernel: SquaredExponential, X, y, noise, jitter, prior_mean=0.0):
    sk_kernel = ConstantKernel(kernel.variance, "fixed") * RBF(kernel.length_scale, "fixed")
    gp = GaussianProcessRegressor(
        sk_kernel, alpha=np.asarray(noise) + jitter, optimizer=None, normalize_y=False
    )
    return gp.fit(X, np.asarray(y) - prior_mean)


# -- kernel ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("d", [1, 2, 3])
def test_kernel_equals_sklearn(d):
    rng = np.random.default_rng(d)
    X1, X2 = rng.random((7, d)), rng.random((5, d))
    k = SquaredExponential(length_scale=0.3, variance=2.5)
    ref = (ConstantKernel(2.5) * RBF(0.3))(X1, X2)
    np.testing.assert_allclose(k(X1, X2), ref, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(k.diag(X1), np.full(7, 2.5))


def test_kernel_defaults_are_the_papers():
    k = SquaredExponential()
    assert (k.length_scale, k.variance) == (0.1, 1.0)


@pytest.mark.parametrize("field", ["length_scale", "variance"])
@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf"), "a", None])
def test_kernel_rejects_bad_hyperparameters(field, bad):
    with pytest.raises(BeliefError, match=field):
        SquaredExponential(**{field: bad})


def test_kernel_rejects_bad_points():
    k = SquaredExponential()
    with pytest.raises(BeliefError, match="X2"):
        k(np.zeros((2, 2)), np.zeros((2, 3)))
    with pytest.raises(BeliefError, match="X1"):
        k(np.zeros(3), np.zeros((2, 3)))
    with pytest.raises(BeliefError, match="finite"):
        k(np.array([[np.nan, 0.0]]), np.zeros((1, 2)))


# -- posterior against scikit-learn ------------------------------------------------------------


@pytest.mark.parametrize(
    ("length_scale", "variance", "prior_mean"), [(0.1, 1.0, 0.0), (0.25, 2.0, 0.4), (0.05, 0.5, -1)]
)
def test_posterior_equals_sklearn(length_scale, variance, prior_mean):
    rng = np.random.default_rng(0)
    kernel = SquaredExponential(length_scale, variance)
    X, y = rng.random((40, 2)), rng.normal(size=40)
    noise = rng.choice([1e-9, 0.01, 0.25, 1.0], size=40)
    belief = GPBelief(kernel, prior_mean=prior_mean)
    belief.add_many(X, y, noise)
    Xq = lattice(11)
    mean, var = belief.predict(Xq)
    gp = sklearn_gp(kernel, X, y, noise, belief.jitter, prior_mean)
    ref_mean, ref_cov = gp.predict(Xq, return_cov=True)
    np.testing.assert_allclose(mean, ref_mean + prior_mean, atol=TOL["mean"])
    np.testing.assert_allclose(var, np.diag(ref_cov), atol=TOL["var"])
    mean_f, cov = belief.predict(Xq, full_cov=True)
    np.testing.assert_allclose(mean_f, mean)
    np.testing.assert_allclose(cov, ref_cov, atol=TOL["var"])
    np.testing.assert_allclose(np.diag(cov), var, atol=1e-14)
    assert belief.posterior_trace(Xq) == pytest.approx(np.diag(ref_cov).sum(), abs=1e-8)


def test_empty_belief_is_the_prior():
    belief = GPBelief(SquaredExponential(variance=2.0), prior_mean=0.3)
    mean, var = belief.predict(lattice(5))
    np.testing.assert_array_equal(mean, np.full(25, 0.3))
    np.testing.assert_array_equal(var, np.full(25, 2.0))
    assert belief.n_obs == 0 and belief.y_min == np.inf
    assert belief.X.shape == (0, 2) and belief.y.shape == (0,)
    assert GPBelief().posterior_trace(lattice(101)) == pytest.approx(10201.0)  # docs/method.md §2


# -- incremental conditioning ------------------------------------------------------------------


def test_incremental_equals_batch_and_dense_cholesky():
    rng = np.random.default_rng(1)
    X, y = rng.random((70, 2)), rng.normal(size=70)  # 70 > the initial capacity of 16
    noise = rng.choice([1e-9, 0.25], size=70)
    one = GPBelief()
    for i in range(70):
        one.add(X[i], y[i], noise[i])
    batch = GPBelief()
    batch.add_many(X, y, noise)
    blocks = GPBelief()
    for a, b in [(0, 5), (5, 6), (6, 40), (40, 70)]:
        blocks.add_many(X[a:b], y[a:b], noise[a:b])
    A = SquaredExponential()(X, X) + np.diag(noise + 1e-10)
    dense = np.linalg.cholesky(A)
    Xq = lattice(11)
    for belief in (one, batch, blocks):
        np.testing.assert_allclose(belief.cholesky, dense, atol=TOL["chol"])
        np.testing.assert_allclose(belief.predict(Xq)[0], batch.predict(Xq)[0], atol=1e-10)
        np.testing.assert_allclose(belief.predict(Xq)[1], batch.predict(Xq)[1], atol=1e-12)
        np.testing.assert_array_equal(belief.X, X)
        np.testing.assert_array_equal(belief.noise_var, noise)
        assert belief.n_obs == 70 and belief.y_min == y.min()


def test_add_keeps_existing_factor_rows():
    """Appending never rewrites the old factor (the O(k^2) append, not a refit)."""
    rng = np.random.default_rng(2)
    belief = GPBelief()
    belief.add_many(rng.random((20, 2)), rng.normal(size=20), 0.25)
    before = np.array(belief.cholesky)
    belief.add(rng.random(2), 0.5, 0.25)
    np.testing.assert_array_equal(belief.cholesky[:20, :20], before)


def test_copy_and_conditioned_are_independent():
    rng = np.random.default_rng(3)
    belief = GPBelief(prior_mean=0.1)
    belief.add_many(rng.random((10, 2)), rng.normal(size=10), 0.1)
    Xq = lattice(6)
    mean0, var0 = belief.predict(Xq)
    twin = belief.copy()
    twin.add([0.5, 0.5], 3.0, 1e-9)
    child = belief.conditioned(rng.random((30, 2)), rng.normal(size=30), 0.01)
    np.testing.assert_array_equal(belief.predict(Xq)[0], mean0)
    np.testing.assert_array_equal(belief.predict(Xq)[1], var0)
    assert (belief.n_obs, twin.n_obs, child.n_obs) == (10, 11, 40)
    assert twin.prior_mean == 0.1 and twin.kernel == belief.kernel
    assert twin.predict([[0.5, 0.5]])[0][0] == pytest.approx(3.0, abs=1e-6)


def test_copy_grows_past_its_headroom():
    rng = np.random.default_rng(13)
    X, y = rng.random((60, 2)), rng.normal(size=60)
    belief = GPBelief()
    belief.add_many(X[:30], y[:30], 0.1)
    twin = belief.copy()
    for i in range(30, 60):  # 30 > the 16 rows of headroom a copy gets
        twin.add(X[i], y[i], 0.1)
    batch = GPBelief()
    batch.add_many(X, y, 0.1)
    np.testing.assert_allclose(twin.cholesky, batch.cholesky, atol=TOL["chol"])
    np.testing.assert_allclose(twin.predict(X)[0], batch.predict(X)[0], atol=1e-10)
    assert belief.n_obs == 30


def test_views_are_read_only():
    belief = GPBelief()
    belief.add([0.2, 0.3], 1.0, 0.1)
    for arr in (belief.X, belief.y, belief.noise_var, belief.cholesky, belief.jitter_used):
        with pytest.raises(ValueError):
            arr[0] = 0.0


# -- numerics: drill noise, a rover that stands still -------------------------------------------


def test_repeated_point_matches_closed_form():
    """n readings at one point with noise s: posterior variance there is 1 / (1/v + n/s)."""
    belief = GPBelief(SquaredExponential(variance=1.0), jitter=0.0)
    n, s = 200, 0.25
    for _ in range(n):
        belief.add([0.4, 0.6], 0.7, s)
    mean, var = belief.predict([[0.4, 0.6]])
    assert var[0] == pytest.approx(1.0 / (1.0 + n / s), rel=1e-9)
    assert mean[0] == pytest.approx(0.7 * n / s / (1.0 + n / s), rel=1e-9)


def test_drills_and_stationary_rover_stay_finite_and_nonnegative():
    rng = np.random.default_rng(4)
    belief = GPBelief()
    p = np.array([0.3, 0.3])
    for i in range(60):  # stands still: spectrometer readings and drills at one point
        belief.add(p + (1e-13 * i if i % 2 else 0.0), 0.5 + 0.1 * rng.normal(), 0.25)
        if i % 10 == 0:
            belief.add(p, 0.5, 1e-9)
    belief.add_many(np.repeat(p[None], 5, axis=0), np.full(5, 0.5), 1e-9)
    Xq = np.vstack([lattice(21), p, p + 1e-9])
    mean, var = belief.predict(Xq)
    _, cov = belief.predict(Xq, full_cov=True)
    assert np.all(np.isfinite(mean)) and np.all(np.isfinite(cov))
    assert np.all(var >= 0.0) and np.all(np.diag(cov) >= 0.0)
    assert var[-2] < 1e-9 and mean[-2] == pytest.approx(0.5, abs=1e-6)
    assert np.all(np.isfinite(belief.cholesky)) and np.all(np.diag(belief.cholesky) > 0)


def test_exact_duplicates_without_noise_escalate_jitter():
    belief = GPBelief(jitter=0.0)
    belief.add_many(np.full((3, 2), 0.5), np.ones(3), 0.0)  # singular without jitter
    assert np.all(belief.jitter_used > 0.0)  # the whole block needed more than jitter=0
    mean, var = belief.predict([[0.5, 0.5], [0.9, 0.1]])
    assert np.all(np.isfinite(mean)) and np.all(var >= 0.0)
    assert mean[0] == pytest.approx(1.0, abs=1e-5)
    A = SquaredExponential()(belief.X, belief.X) + np.diag(belief.noise_var + belief.jitter_used)
    np.testing.assert_allclose(belief.cholesky @ belief.cholesky.T, A, atol=1e-14)


def test_cholesky_escalating_raises_with_advice_when_indefinite():
    with pytest.raises(BeliefError, match="noise variance of at least 1e-9"):
        cholesky_escalating(np.array([[1.0, 2.0], [2.0, 1.0]]), 1e-10, 1.0)
    L, extra = cholesky_escalating(np.ones((2, 2)), 1e-10, 1.0)
    assert extra > 0 and np.allclose(L @ L.T, np.ones((2, 2)) + extra * np.eye(2))


def test_expected_improvement_method_uses_y_min():
    belief = GPBelief()
    belief.add([0.1, 0.1], -0.5, 0.01)
    belief.add([0.9, 0.9], 0.5, 0.01)
    assert belief.y_min == -0.5
    ei = belief.expected_improvement(lattice(5))
    assert ei.shape == (25,) and np.all(ei >= 0) and np.all(np.isfinite(ei))


# -- error paths --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"kernel": "rbf"}, "kernel"),
        ({"prior_mean": float("nan")}, "prior_mean"),
        ({"jitter": -1e-3}, "jitter"),
        ({"jitter": float("inf")}, "jitter"),
        ({"dim": 0}, "dim"),
        ({"dim": 2.0}, "dim"),
    ],
)
def test_belief_rejects_bad_settings(kwargs, match):
    with pytest.raises(BeliefError, match=match):
        GPBelief(**kwargs)


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (([0.1, 0.2, 0.3], 1.0, 0.1), "dimension 3"),
        (([[0.1, 0.2], [0.3, 0.4]], 1.0, 0.1), "one point"),
        (([np.nan, 0.2], 1.0, 0.1), "x must be finite"),
        (([0.1, 0.2], np.inf, 0.1), "y must be a finite"),
        (([0.1, 0.2], 1.0, -0.1), "noise_var must be >= 0"),
        (([0.1, 0.2], 1.0, np.nan), "noise_var must be a finite"),
        (([0.1, 0.2], "a", 0.1), "y must be a finite"),
    ],
)
def test_add_rejects_bad_input(args, match):
    belief = GPBelief()
    with pytest.raises(BeliefError, match=match):
        belief.add(*args)
    assert belief.n_obs == 0  # nothing half-added


@pytest.mark.parametrize(
    ("args", "match"),
    [
        ((np.zeros((3, 2)), np.zeros(2), 0.1), r"y must have shape \[3\]"),
        ((np.zeros((3, 2)), np.zeros(3), np.zeros(4)), r"noise_var must have shape \[3\]"),
        ((np.zeros((3, 2)), np.zeros(3), [0.1, -1, 0.1]), "noise_var must be >= 0"),
        ((np.zeros((3, 1)), np.zeros(3), 0.1), "dimension 1"),
        ((np.zeros((2, 2, 2)), np.zeros(2), 0.1), r"shape \[k, d\]"),
        (([["a", "b"]], [1.0], 0.1), "X must be an array"),
    ],
)
def test_add_many_rejects_bad_input(args, match):
    belief = GPBelief()
    with pytest.raises(BeliefError, match=match):
        belief.add_many(*args)
    assert belief.n_obs == 0


def test_predict_rejects_bad_queries():
    belief = GPBelief()
    with pytest.raises(BeliefError, match="Xq"):
        belief.predict(np.zeros((4, 3)))
    with pytest.raises(BeliefError, match="Xq must be finite"):
        belief.predict([[0.0, np.inf]])


# random values at coincident exact points on purpose: the InconsistentReadingsWarning is expected
@pytest.mark.filterwarnings("ignore::aippms_opt.gp.InconsistentReadingsWarning")
@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), jitter=st.sampled_from([0.0, 1e-10]))
def test_property_clustered_points_stay_sound(seed, jitter):
    """Clustered, duplicated points with zero, drill or spectrometer noise, added one by one."""
    rng = np.random.default_rng(seed)
    centres = rng.random((3, 2))
    offsets = rng.choice([0.0, 1e-12, 1e-3], (25, 1)) * rng.random((25, 2))
    X = centres[rng.integers(0, 3, 25)] + offsets
    noise = rng.choice([0.0, 1e-9, 0.25], 25)
    one = GPBelief(jitter=jitter)
    for x, n in zip(X, noise, strict=True):
        one.add(x, float(rng.normal()), float(n))
    Xq = np.vstack([lattice(6), X])
    mean, var = one.predict(Xq)
    assert np.all(np.isfinite(mean)) and np.all(var >= 0.0) and np.all(var <= 1.0 + 1e-12)
    L = one.cholesky
    A = SquaredExponential()(X, X) + np.diag(noise + one.jitter_used)
    np.testing.assert_allclose(L @ L.T, A, atol=1e-12)  # the factor is of the recorded matrix
