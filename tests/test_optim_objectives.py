"""Objective terms: values against closed forms / dense GP algebra, gradients against central
finite differences, composition, validation."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from scipy.stats import norm

from aippms_opt.errors import BeliefError, ProblemError
from aippms_opt.gp import GPBelief, SquaredExponential
from aippms_opt.optim import (
    BoundaryTerm,
    CallableTerm,
    CasadiTerm,
    ControlTerm,
    ExpectedImprovementTerm,
    GoalTerm,
    GPVarianceTerm,
    Objective,
    ObjectiveTerm,
    WeightedTerm,
    central_difference,
)

GRID = np.array([(a, b) for a in np.linspace(0, 1, 6) for b in np.linspace(0, 1, 6)])


def _belief(n_obs: int, seed: int = 0) -> GPBelief:
    rng = np.random.default_rng(seed)
    b = GPBelief(SquaredExponential(length_scale=0.2))
    if n_obs:
        b.add_many(rng.uniform(size=(n_obs, 2)), rng.uniform(size=n_obs), 0.1)
    return b


def _trajectory(T: int = 8, n: int = 2, m: int = 2, seed: int = 1):
    rng = np.random.default_rng(seed)
    x = np.clip(0.5 + 0.3 * rng.normal(size=(T + 1, n)), -0.2, 1.2)
    return x, 0.1 * rng.normal(size=(T, m))


def _dense_posterior_var(belief: GPBelief, Xc: np.ndarray, nc: np.ndarray, Xq: np.ndarray):
    """Independent oracle: joint conditioning on old data and candidates, dense solve."""
    kern = belief.kernel
    X = np.vstack([np.asarray(belief.X), Xc])
    noise = np.concatenate([np.asarray(belief.noise_var), nc]) + belief.jitter
    Kxx = kern(X, X) + np.diag(noise)
    Kxq = kern(X, Xq)
    return kern.variance - np.einsum("iq,iq->q", Kxq, np.linalg.solve(Kxx, Kxq))


def _hazard_builder(center=(0.5, 0.5), radius=0.2, weight=50.0):
    def builder(x, u):
        d2 = (x[:, 0] - center[0]) ** 2 + (x[:, 1] - center[1]) ** 2
        return weight * ca.sumsqr(ca.fmax(0, radius**2 - d2))

    return builder


def _terms():
    bel3 = _belief(3)
    return {
        "goal-scalar": GoalTerm((1.0, 1.0)),
        "goal-matrix": GoalTerm((0.9, 0.2), Q_f=np.array([[3.0, 1.0], [1.0, 2.0]])),
        "control-scalar": ControlTerm(),
        "control-matrix": ControlTerm(R=np.array([[0.2, 0.05], [0.05, 0.1]]), h=0.5),
        "boundary": BoundaryTerm(c=10.0),
        "boundary-box": BoundaryTerm(lo=0.2, hi=0.7, c=3.0, dims=(1,)),
        "variance-prior": GPVarianceTerm(_belief(0), GRID, noise_var=0.25),
        "variance-obs-drills": GPVarianceTerm(bel3, GRID, q=2.0, noise_var=0.25, drills=(2, 5)),
        "variance-x0": GPVarianceTerm(bel3, GRID, noise_var=0.3, include_x0=True, drills=(0,)),
        "ei": ExpectedImprovementTerm(bel3, GRID, noise_var=0.25, drills=(3,)),
        "ei-prior-ymin": ExpectedImprovementTerm(_belief(0), GRID, noise_var=0.1, y_min=0.0),
        "casadi-hazard": CasadiTerm(_hazard_builder(radius=0.4), name="hazard"),
        "casadi-uses-u": CasadiTerm(lambda x, u: ca.sum1(ca.sum2(u**4)) + ca.sumsqr(x), name="q"),
        "callable-fd": CallableTerm(lambda x, u: float(np.sum(np.sin(x)) + np.sum(u**3))),
        "weighted": 3.0 * GoalTerm((0.0, 1.0)),
        "sum": GoalTerm((1.0, 0.0)) + ControlTerm(R=0.3) + BoundaryTerm(c=5.0),
    }


TERMS = _terms()


@pytest.mark.parametrize("name", sorted(TERMS))
def test_gradient_equals_central_differences(name):
    term = TERMS[name]
    x, u = _trajectory()
    if name.startswith("boundary"):
        x[2] = [-0.1, 1.15]  # outside on both sides
    gx, gu = term.gradient(x, u)
    fx, fu = central_difference(term.value, x, u, eps=1e-6)
    scale = max(1.0, np.abs(fx).max(), np.abs(fu).max())
    np.testing.assert_allclose(gx, fx, atol=1e-6 * scale)
    np.testing.assert_allclose(gu, fu, atol=1e-6 * scale)
    v, gx2, gu2 = term.value_and_gradient(x, u)
    assert v == pytest.approx(term.value(x, u), rel=1e-12)
    np.testing.assert_allclose(gx2, gx, atol=1e-12)
    np.testing.assert_allclose(gu2, gu, atol=1e-12)


def test_closed_form_values():
    x, u = _trajectory()
    e = x[-1] - np.array([0.9, 0.2])
    Qf = np.array([[3.0, 1.0], [1.0, 2.0]])
    assert TERMS["goal-matrix"].value(x, u) == pytest.approx(e @ Qf @ e)
    assert GoalTerm((1, 1)).value(x, u) == pytest.approx(1000 * np.sum((x[-1] - 1) ** 2))
    R = np.array([[0.2, 0.05], [0.05, 0.1]])
    assert TERMS["control-matrix"].value(x, u) == pytest.approx(
        0.5 * 0.5 * sum(ut @ R @ ut for ut in u)
    )
    xb = np.array([[0.5, 0.5], [-0.1, 1.2], [1.3, 0.0]])
    assert BoundaryTerm().value(xb, np.zeros((2, 2))) == pytest.approx(1e5 * (0.01 + 0.04 + 0.09))


@pytest.mark.parametrize("n_obs", [0, 4])
def test_variance_term_equals_dense_joint_conditioning(n_obs):
    bel = _belief(n_obs, seed=3)
    x, u = _trajectory(T=6, seed=4)
    term = GPVarianceTerm(bel, GRID, q=1.5, noise_var=0.25, drills=(2, 6))
    nc = np.full(6, 0.25)
    nc[[1, 5]] = 1e-9
    expected = 1.5 * _dense_posterior_var(bel, x[1:], nc, GRID).sum()
    assert term.value(x, u) == pytest.approx(expected, rel=1e-7)
    # include_x0 observes x[0] too; a per-state noise array is honoured
    noise = np.linspace(0.1, 0.7, 7)
    t0 = GPVarianceTerm(bel, GRID, noise_var=noise, include_x0=True)
    assert t0.value(x, u) == pytest.approx(
        _dense_posterior_var(bel, x, noise, GRID).sum(), rel=1e-7
    )


def test_ei_term_equals_formula_on_dense_posterior():
    bel = _belief(5, seed=5)
    x, u = _trajectory(T=5, seed=6)
    term = ExpectedImprovementTerm(bel, GRID, weight=2.0, noise_var=0.2)
    var = _dense_posterior_var(bel, x[1:], np.full(5, 0.2), GRID)
    mean = bel.predict(GRID)[0]
    s = np.sqrt(var)
    z = (bel.y_min - mean) / s
    expected = 2.0 * np.sum((bel.y_min - mean) * norm.cdf(z) + s * norm.pdf(z))
    assert term.value(x, u) == pytest.approx(expected, rel=1e-7)


def test_with_drills_shares_the_precomputation_and_changes_the_value():
    bel = _belief(2)
    x, u = _trajectory()
    base = GPVarianceTerm(bel, GRID, noise_var=0.5)
    drilled = base.with_drills((4,))
    assert drilled.trace is base.trace and drilled.drills == (4,)
    assert drilled.value(x, u) < base.value(x, u)  # an exact reading reduces more variance
    weighted = 2.0 * base
    # the builder keeps the weight: swapping drills never changes what the term means
    assert weighted.with_drills((4,)).value(x, u) == pytest.approx(2.0 * drilled.value(x, u))


def test_composition_sum_weight_replace_and_lookup():
    g, c, b = GoalTerm((1, 1)), ControlTerm(), BoundaryTerm()
    J = g + c + b
    assert isinstance(J, Objective) and J.names == ("goal", "control", "boundary")
    assert sum([g, c, b]).names == J.names
    x, u = _trajectory()
    vals = J.term_values(x, u)
    assert J.value(x, u) == pytest.approx(g.value(x, u) + c.value(x, u) + b.value(x, u))
    assert vals["control"] == pytest.approx(c.value(x, u))
    J2 = J.replace("goal", 0.5 * GoalTerm((0, 0)))
    assert J2["goal"].value(x, u) == pytest.approx(0.5 * GoalTerm((0, 0)).value(x, u))
    assert "goal" in J2 and "hazard" not in J2
    assert (J + (GoalTerm((0, 0)) * 1.0).__class__(ControlTerm(), 1.0, name="c2")).names[-1] == "c2"
    with pytest.raises(KeyError, match="goal"):
        J["nope"]
    with pytest.raises(KeyError):
        J.replace("nope", g)
    with pytest.raises(ProblemError, match="unique"):
        J + GoalTerm((0, 0))


@pytest.mark.parametrize("seed", range(5))
def test_term_values_below_decides_like_the_full_value(seed):
    rng = np.random.default_rng(seed)
    J = GoalTerm((1, 1)) + GPVarianceTerm(_belief(2), GRID, noise_var=0.25) + BoundaryTerm()
    J = J + CasadiTerm(lambda x, u: -ca.sumsqr(u), name="unbounded")  # lower bound -inf
    x, u = _trajectory(seed=seed)
    total = J.value(x, u)
    for limit in total + rng.normal(scale=abs(total) + 1, size=10):
        out = J.term_values_below(x, u, limit)
        assert (out is not None) == (total <= limit)
        if out is not None:
            assert list(out) == list(J.names) and sum(out.values()) == pytest.approx(total)


def test_callable_term_with_gradient_and_shape_check():
    def fn(x, u):
        return float(np.sum(x**2))

    good = CallableTerm(fn, lambda x, u: (2 * x, np.zeros_like(u)), name="sq")
    x, u = _trajectory()
    np.testing.assert_allclose(good.gradient(x, u)[0], 2 * x)
    bad = CallableTerm(fn, lambda x, u: (2 * x[1:], u), name="bad")
    with pytest.raises(ProblemError, match="shaped like"):
        bad.gradient(x, u)


def test_casadi_term_rebuilds_for_a_new_horizon():
    term = CasadiTerm(lambda x, u: ca.sumsqr(x) + ca.sumsqr(u), name="q")
    for T in (3, 5, 3):
        x, u = _trajectory(T=T)
        assert term.value(x, u) == pytest.approx(np.sum(x**2) + np.sum(u**2))
    assert len(term._fns) == 2


class _Custom(ObjectiveTerm):
    name = "custom"

    def value(self, x, u):
        return float(np.sum(x[:, 0]))

    def gradient(self, x, u):
        g = np.zeros_like(x)
        g[:, 0] = 1.0
        return g, np.zeros_like(u)


def test_subclassed_term_default_value_and_gradient():
    x, u = _trajectory()
    v, gx, gu = _Custom().value_and_gradient(x, u)
    assert v == pytest.approx(np.sum(x[:, 0])) and gx[:, 0].sum() == x.shape[0]
    assert (_Custom() + GoalTerm((0, 0))).value(x, u) == pytest.approx(
        v + GoalTerm((0, 0)).value(x, u)
    )


@pytest.mark.parametrize(
    "make, error",
    [
        (lambda: GoalTerm((1, 1, 1)), ProblemError),
        (lambda: GoalTerm((1, 1), Q_f=np.ones((3, 3))), ProblemError),
        (lambda: GoalTerm((1, 1), Q_f=np.array([[1.0, 2.0], [0.0, 1.0]])), ProblemError),
        (lambda: GoalTerm((1, 1), dims=(0, 0)), ProblemError),
        (lambda: ControlTerm(h=0.0), ProblemError),
        (lambda: BoundaryTerm(lo=1.0, hi=0.0), ProblemError),
        (lambda: BoundaryTerm(c=-1.0), ProblemError),
        (lambda: CallableTerm("f"), ProblemError),
        (lambda: CallableTerm(len, fd_step=0.0), ProblemError),
        (lambda: CasadiTerm(3), ProblemError),
        (lambda: WeightedTerm(GoalTerm((1, 1)), np.inf), ProblemError),
        (lambda: WeightedTerm("goal", 1.0), ProblemError),
        (lambda: Objective(()), ProblemError),
        (lambda: Objective((GoalTerm((1, 1)), "x")), ProblemError),
        (lambda: GPVarianceTerm("belief", GRID, noise_var=0.1), ProblemError),
        (lambda: GPVarianceTerm(_belief(0), GRID, q=0.0, noise_var=0.1), ProblemError),
        (lambda: GPVarianceTerm(_belief(0), GRID, noise_var=-0.1), ProblemError),
        (lambda: GPVarianceTerm(_belief(0), GRID, noise_var=0.1, drill_var=-1), ProblemError),
        (lambda: GPVarianceTerm(_belief(0), GRID, noise_var=0.1, drills=(0,)), ProblemError),
        (lambda: GPVarianceTerm(_belief(0), GRID, noise_var=0.1, drills=(2, 2)), ProblemError),
        (lambda: GPVarianceTerm(_belief(0), GRID, noise_var=0.1, drills=(1.5,)), ProblemError),
        (lambda: GPVarianceTerm(_belief(0), GRID, noise_var=0.1, position_dims=(0,)), ProblemError),
        (lambda: ExpectedImprovementTerm(_belief(0), GRID, noise_var=0.1), BeliefError),
        (lambda: ExpectedImprovementTerm(_belief(2), GRID, weight=-1, noise_var=0.1), ProblemError),
        (lambda: ExpectedImprovementTerm(None, GRID, noise_var=0.1), ProblemError),
    ],
)
def test_invalid_terms_raise(make, error):
    with pytest.raises(error):
        make()


def test_evaluation_errors_name_the_problem():
    x, u = _trajectory(T=4)
    with pytest.raises(ProblemError, match="beyond"):
        GPVarianceTerm(_belief(0), GRID, noise_var=0.1, drills=(7,)).value(x, u)
    with pytest.raises(ProblemError, match="entries"):
        GPVarianceTerm(_belief(0), GRID, noise_var=np.ones(9)).value(x, u)
    with pytest.raises(ProblemError, match="scalar"):
        CasadiTerm(lambda x, u: x, name="vec").value(x, u)
    with pytest.raises(ProblemError, match="builder failed"):
        CasadiTerm(lambda x, u: x @ np.ones((5, 5)), name="bad").value(x, u)
    with pytest.raises(ProblemError, match="T\\+1"):
        (GoalTerm((1, 1)) + ControlTerm()).value(x, u[:-1])


def test_fused_value_and_gradient_of_the_cheap_terms_equal_value_and_gradient_to_the_bit():
    """One pass (GoalTerm, ControlTerm, BoundaryTerm) gives exactly what value() and gradient()
    give, so the paper's runs keep their numbers."""
    rng = np.random.default_rng(8)
    x = rng.uniform(-0.2, 1.2, (12, 2))  # some states outside the box
    u = rng.normal(size=(11, 2))
    for term in (GoalTerm((0.9, 0.8), Q_f=[[1000.0, 3.0], [3.0, 500.0]]), ControlTerm(0.1),
                 BoundaryTerm(c=1e5), BoundaryTerm(lo=(0.1, 0.0), hi=(0.9, 1.1))):  # fmt: skip
        v, gx, gu = term.value_and_gradient(x, u)
        ref_gx, ref_gu = term.gradient(x, u)
        assert v == term.value(x, u)
        np.testing.assert_array_equal(gx, ref_gx)
        np.testing.assert_array_equal(gu, ref_gu)
