"""The kernel interface, the one-way import order of the GP layer and TraceObjective's weighted
mode, against finite differences and dense algebra."""

import subprocess
import sys

import numpy as np
import pytest

from aippms_opt.gp import GPBelief, TraceObjective
from aippms_opt.kernels import Kernel, SquaredExponential


def test_gp_layer_imports_flow_one_way():
    code = (
        "import sys, aippms_opt.kernels, aippms_opt.gp_objective; "
        "print('aippms_opt.gp' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_squared_exponential_is_a_kernel_with_the_interface():
    k = SquaredExponential(0.3, 2.0)
    assert isinstance(k, Kernel)
    X = np.random.default_rng(0).uniform(size=(4, 2))
    np.testing.assert_allclose(k(X, X), k.matrix(X, X))
    np.testing.assert_allclose(np.diag(k(X, X)), k.diag(X))


@pytest.mark.parametrize("length_scale", [0.1, 0.4])
def test_grad_first_equals_central_differences(length_scale):
    rng = np.random.default_rng(1)
    k = SquaredExponential(length_scale, 1.7)
    X, Y1, Y2 = rng.uniform(size=(3, 2)), rng.uniform(size=(5, 2)), rng.uniform(size=(2, 2))
    G1, G2 = rng.normal(size=(3, 5)), rng.normal(size=(3, 2))

    def f(Xp):
        return 3.0 * (np.sum(G1 * k(Xp, Y1)) + np.sum(G2 * k(Xp, Y2)))

    g = k.grad_first(X, ((G1.copy(), k(X, Y1), Y1), (G2.copy(), k(X, Y2), Y2)), scale=3.0)
    num = np.zeros_like(X)
    h = 1e-6
    for i in range(3):
        for d in range(2):
            e = np.zeros_like(X)
            e[i, d] = h
            num[i, d] = (f(X + e) - f(X - e)) / (2 * h)
    np.testing.assert_allclose(g, num, rtol=1e-6, atol=1e-8)


def test_trace_objective_weighted_mode_against_dense_posterior_and_differences():
    rng = np.random.default_rng(2)
    belief = GPBelief(SquaredExponential(0.2, 1.3))
    belief.add_many(rng.uniform(size=(4, 2)), rng.normal(size=4), 0.1)
    Xq = rng.uniform(size=(7, 2))
    Xc, nc = rng.uniform(size=(3, 2)), np.array([0.2, 1e-3, 0.5])
    w = rng.uniform(0.5, 2.0, size=7)
    obj = TraceObjective(belief, Xq)
    var = obj.variances(Xc, nc)
    # oracle: condition a copy of the belief on the candidates (values do not matter)
    ref = belief.conditioned(Xc, np.zeros(3), nc).predict(Xq)[1]
    np.testing.assert_allclose(var, ref, rtol=1e-9, atol=1e-12)
    res = obj.value_and_grad(Xc, nc, weights=w)
    assert res.value == pytest.approx(float(w @ ref), rel=1e-10)
    h = 1e-6
    for i in range(3):
        for d in range(2):
            e = np.zeros_like(Xc)
            e[i, d] = h
            up = w @ obj.variances(Xc + e, nc)
            dn = w @ obj.variances(Xc - e, nc)
            assert res.d_x[i, d] == pytest.approx((up - dn) / (2 * h), rel=1e-5, abs=1e-8)
        e = np.zeros(3)
        e[i] = h
        up, dn = w @ obj.variances(Xc, nc + e), w @ obj.variances(Xc, nc - e)
        assert res.d_noise[i] == pytest.approx((up - dn) / (2 * h), rel=1e-5, abs=1e-8)
    # unit weights are the trace itself
    unit = obj.value_and_grad(Xc, nc, weights=np.ones(7))
    plain = obj.value_and_grad(Xc, nc)
    assert unit.value == pytest.approx(plain.value, rel=1e-12)
    np.testing.assert_allclose(unit.d_x, plain.d_x, rtol=1e-10, atol=1e-12)
