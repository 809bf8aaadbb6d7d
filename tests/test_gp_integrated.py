"""The closed-form integrated posterior variance against dense quadrature and central differences,
on boxes other than the unit square."""

import numpy as np
import pytest

from aippms_opt.errors import BeliefError, ProblemError
from aippms_opt.gp import GPBelief, SquaredExponential
from aippms_opt.gp_integrated import (
    GaussLegendreVarianceObjective,
    IntegratedVarianceObjective,
    box_product_integral,
    integrated_variance,
)
from aippms_opt.metrics import prefix_integrated_variance, prefix_posteriors
from aippms_opt.optim import GPIntegratedVarianceTerm

BOXES = [((-0.3, 0.2), (0.9, 0.7)), ((0.0, 0.0), (2.0, 1.5))]


def _gauss(lo, hi, n=160):
    """Tensor Gauss-Legendre nodes and weights on the box (exact for the smooth integrands here to
    far below 1e-10 at n = 160 and these length scales)."""
    g, w = np.polynomial.legendre.leggauss(n)
    xs = lo[0] + (g + 1) / 2 * (hi[0] - lo[0])
    ys = lo[1] + (g + 1) / 2 * (hi[1] - lo[1])
    P = np.column_stack([np.repeat(xs, n), np.tile(ys, n)])
    W = np.outer(w, w).ravel() * (hi[0] - lo[0]) * (hi[1] - lo[1]) / 4
    return P, W


KERNEL = SquaredExponential(0.15, 1.7)


def _belief(lo, hi, k=5, seed=0, kernel=KERNEL):
    rng = np.random.default_rng(seed)
    b = GPBelief(kernel)
    if k:
        b.add_many(rng.uniform(lo, hi, size=(k, 2)), rng.normal(size=k), 0.05)
    return b


@pytest.mark.parametrize("box", BOXES)
def test_box_product_integral_equals_quadrature(box):
    lo, hi = np.array(box[0]), np.array(box[1])
    kern = SquaredExponential(0.2, 1.3)
    rng = np.random.default_rng(1)
    A, B = rng.uniform(lo - 0.1, hi + 0.1, (3, 2)), rng.uniform(lo, hi, (4, 2))
    P, w = _gauss(lo, hi)
    ref = (kern(A, P) * w) @ kern(B, P).T
    np.testing.assert_allclose(box_product_integral(kern, A, B, (lo, hi)), ref, rtol=1e-10)


@pytest.mark.parametrize("box", BOXES)
@pytest.mark.parametrize("k", [0, 5])
def test_integrated_variance_equals_dense_quadrature(box, k):
    lo, hi = np.array(box[0]), np.array(box[1])
    belief = _belief(lo, hi, k)
    rng = np.random.default_rng(2)
    Xc = rng.uniform(lo - 0.05, hi + 0.05, size=(4, 2))  # one may lie outside the box
    nc = np.array([0.1, 1e-9, 0.3, 0.2])
    P, w = _gauss(lo, hi)
    ref0 = float(belief.predict(P)[1] @ w)
    ref = float(belief.conditioned(Xc, np.zeros(4), nc).predict(P)[1] @ w)
    obj = IntegratedVarianceObjective(belief, (lo, hi))
    assert obj.base_value == pytest.approx(ref0, rel=1e-5)
    assert obj.value(Xc, nc) == pytest.approx(ref, rel=1e-5)
    assert integrated_variance(belief, (lo, hi), Xc, nc) == pytest.approx(ref, rel=1e-5)
    assert obj.value(np.zeros((0, 2)), np.zeros(0)) == obj.base_value


@pytest.mark.parametrize("cls", [IntegratedVarianceObjective, GaussLegendreVarianceObjective])
@pytest.mark.parametrize("box", BOXES)
def test_integrated_variance_gradients_equal_central_differences(box, cls):
    lo, hi = np.array(box[0]), np.array(box[1])
    belief = _belief(lo, hi, 6, seed=3)
    rng = np.random.default_rng(4)
    Xc = rng.uniform(lo, hi, size=(5, 2))
    Xc[0] = lo + 0.01  # near a corner, where the erf terms matter
    nc = np.array([0.2, 1e-3, 0.3, 0.5, 0.05])
    obj = cls(belief, (lo, hi))
    res = obj.value_and_grad(Xc, nc)
    assert res.value == pytest.approx(obj.value(Xc, nc), rel=1e-14)
    h = 1e-6
    num = np.zeros_like(Xc)
    for i in range(5):
        for d in range(2):
            e = np.zeros_like(Xc)
            e[i, d] = h
            num[i, d] = (obj.value(Xc + e, nc) - obj.value(Xc - e, nc)) / (2 * h)
    np.testing.assert_allclose(res.d_x, num, rtol=1e-5, atol=1e-8)
    dn = np.array(
        [
            (obj.value(Xc, nc + h * np.eye(5)[i]) - obj.value(Xc, nc - h * np.eye(5)[i])) / (2 * h)
            for i in range(5)
        ]
    )
    np.testing.assert_allclose(res.d_noise, dn, rtol=1e-5, atol=1e-9)
    assert np.all(res.d_noise >= 0)  # more noise, more variance left


def test_term_maps_trajectory_and_drills_and_its_gradient():
    lo, hi = (0.0, 0.0), (1.0, 1.0)
    belief = _belief(np.array(lo), np.array(hi), 3, kernel=SquaredExponential())
    x = np.column_stack([np.linspace(0.1, 0.8, 8), 0.2 + 0.05 * np.arange(8)])
    u = np.diff(x, axis=0)
    term = GPIntegratedVarianceTerm(belief, (0.0, 1.0), q=2.0, noise_var=0.25, drills=(3,))
    obj = IntegratedVarianceObjective(belief, (0.0, 1.0))
    noise = np.full(7, 0.25)
    noise[2] = 1e-9
    assert term.value(x, u) == pytest.approx(2.0 * obj.value(x[1:], noise), rel=1e-12)
    v, gx, gu = term.value_and_gradient(x, u)
    assert np.all(gx[0] == 0) and np.all(gu == 0)
    h = 1e-6
    for t in (1, 3, 7):
        for d in range(2):
            e = np.zeros_like(x)
            e[t, d] = h
            num = (term.value(x + e, u) - term.value(x - e, u)) / (2 * h)
            assert gx[t, d] == pytest.approx(num, rel=1e-5, abs=1e-7)
    other = term.with_drills((5,))
    assert other.integral is term.integral and other.drills == (5,)
    with pytest.raises(ProblemError, match="q must be"):
        GPIntegratedVarianceTerm(belief, (0.0, 1.0), q=0.0, noise_var=0.25)


def test_prefix_integrated_variance_equals_quadrature_of_each_prefix():
    rng = np.random.default_rng(5)
    X = rng.uniform(size=(6, 2))
    noise = np.array([0.25, 1e-9, 0.25, 0.01, 0.25, 1e-9])
    P, w = _gauss(np.zeros(2), np.ones(2), n=120)
    _, var = prefix_posteriors(X, np.zeros(6), noise, P)
    np.testing.assert_allclose(prefix_integrated_variance(X, noise), var @ w, rtol=1e-5)


def test_clear_errors():
    belief = GPBelief()
    with pytest.raises(BeliefError, match="lo < hi"):
        IntegratedVarianceObjective(belief, (1.0, 0.0))
    with pytest.raises(BeliefError, match="bounds must be"):
        IntegratedVarianceObjective(belief, 3.0)
    with pytest.raises(BeliefError, match="GPBelief"):
        IntegratedVarianceObjective(object(), (0.0, 1.0))
    with pytest.raises(BeliefError, match="together"):
        integrated_variance(belief, (0.0, 1.0), np.zeros((1, 2)))


def test_kernels_without_a_closed_form_here_are_refused_by_name():
    from aippms_opt.kernels import Matern

    ard = GPBelief(kernel=SquaredExponential(length_scale=(0.1, 0.2)))
    with pytest.raises(BeliefError, match="per-axis length scales"):
        IntegratedVarianceObjective(ard, (0.0, 1.0))
    with pytest.raises(BeliefError, match="squared-exponential kernel only"):
        IntegratedVarianceObjective(GPBelief(kernel=Matern(nu=1.5)), (0.0, 1.0))


def _belief_with_readings(kernel, rng):
    belief = GPBelief(kernel=kernel)
    for x in rng.uniform(0.0, 1.0, (15, 2)):
        belief.add(x, float(rng.normal()), 0.25)
    return belief


def test_quadrature_objective_converges_to_the_closed_form_for_se():
    from aippms_opt.gp_integrated import QuadratureVarianceObjective

    rng = np.random.default_rng(4)
    belief = _belief_with_readings(SquaredExponential(), rng)
    Xc, nc = rng.uniform(0.0, 1.0, (10, 2)), np.full(10, 0.25)
    exact = IntegratedVarianceObjective(belief, (0.0, 1.0)).value(Xc, nc)
    err = [
        abs(QuadratureVarianceObjective(belief, (0.0, 1.0), n).value(Xc, nc) - exact) / exact
        for n in (8, 16, 32)
    ]
    assert err[0] > err[1] > err[2] and err[1] < 1e-3 and err[2] < 1e-10


@pytest.mark.parametrize("nu", [0.5, 1.5, 2.5])
def test_quadrature_objective_for_matern_matches_dense_midpoint_sum_and_differences(nu):
    from aippms_opt.gp_integrated import QuadratureVarianceObjective
    from aippms_opt.kernels import Matern

    rng = np.random.default_rng(5)
    belief = _belief_with_readings(Matern(nu=nu, length_scale=0.2), rng)
    box = ((0.0, -0.5), (2.0, 1.0))
    Xc, nc = rng.uniform(0.0, 1.0, (6, 2)), np.full(6, 0.1)
    obj = QuadratureVarianceObjective(belief, box, 64)
    # independent reference: the midpoint rule on a 400 x 300 grid of the joint posterior
    gx = (np.arange(400) + 0.5) * 2.0 / 400
    gy = -0.5 + (np.arange(300) + 0.5) * 1.5 / 300
    G = np.column_stack([a.ravel() for a in np.meshgrid(gx, gy, indexing="ij")])
    joint = belief.copy()
    for x, n in zip(Xc, nc, strict=True):
        joint.add(x, 0.0, float(n))
    midpoint = joint.predict(G)[1].sum() * (2.0 / 400) * (1.5 / 300)
    assert obj.value(Xc, nc) == pytest.approx(midpoint, rel=2e-3)
    res = obj.value_and_grad(Xc, nc)
    h = 1e-6
    for i, d in [(0, 0), (3, 1), (5, 0)]:
        Xp, Xm = Xc.copy(), Xc.copy()
        Xp[i, d] += h
        Xm[i, d] -= h
        fd = (obj.value(Xp, nc) - obj.value(Xm, nc)) / (2 * h)
        assert res.d_x[i, d] == pytest.approx(fd, rel=1e-5, abs=1e-8)


def test_integrated_term_takes_a_matern_belief_by_quadrature():
    from aippms_opt.gp_integrated import QuadratureVarianceObjective
    from aippms_opt.kernels import Matern

    belief = GPBelief(kernel=Matern(nu=2.5))
    term = GPIntegratedVarianceTerm(belief, (0.0, 1.0), noise_var=0.25, quadrature_nodes=24)
    assert isinstance(term.integral, QuadratureVarianceObjective)
    x = np.column_stack([np.linspace(0.05, 0.9, 8), np.linspace(0.1, 0.8, 8)])
    value, d_x, _ = term.value_and_gradient(x, np.zeros((7, 2)))
    assert 0.0 < value < 1.0 and np.all(np.isfinite(d_x))
    with pytest.raises(BeliefError, match="nodes must be an integer"):
        QuadratureVarianceObjective(belief, (0.0, 1.0), 1)


GL_BOXES = [((-0.3, 0.2), (0.9, 0.7)), ((0.0, 0.0), (2.0, 1.5)), ((-1.0, 2.0), (1.0, 3.0))]


@pytest.mark.parametrize("box", GL_BOXES)
@pytest.mark.parametrize("k", [0, 12])
def test_gauss_legendre_rule_equals_the_closed_form(box, k):
    """The 40-node (at least) Gauss-Legendre box integrals against the erf closed form: value,
    location and noise gradients, with candidates inside and just outside the box."""
    lo, hi = np.array(box[0]), np.array(box[1])
    belief = _belief(lo, hi, k, seed=4)
    rng = np.random.default_rng(5)
    Xc = rng.uniform(lo - 0.05, hi + 0.05, size=(25, 2))
    nc = np.full(25, 0.25)
    nc[[2, 7]] = 1e-9  # two drills
    exact = IntegratedVarianceObjective(belief, (lo, hi)).value_and_grad(Xc, nc)
    gl_obj = GaussLegendreVarianceObjective(belief, (lo, hi))
    assert min(gl_obj.nodes_per_axis) >= 40
    gl = gl_obj.value_and_grad(Xc, nc)
    assert abs(gl.value - exact.value) <= 1e-10 * abs(exact.value)
    scale = np.abs(exact.d_x).max()
    np.testing.assert_allclose(gl.d_x, exact.d_x, rtol=0, atol=1e-10 * scale)
    np.testing.assert_allclose(
        gl.d_noise, exact.d_noise, rtol=0, atol=1e-10 * np.abs(exact.d_noise).max()
    )
    assert gl_obj.value(Xc, nc) == gl.value


def test_gauss_legendre_nodes_grow_with_the_box_and_bad_nodes_are_refused():
    belief = _belief(np.zeros(2), np.ones(2), 3)
    wide = GaussLegendreVarianceObjective(belief, ((0.0, 0.0), (3.0, 1.0)))
    assert wide.nodes_per_axis == (80, 40)  # 4 per length scale 0.15 on a side of 3
    with pytest.raises(BeliefError, match="nodes"):
        GaussLegendreVarianceObjective(belief, (0.0, 1.0), nodes=1)
