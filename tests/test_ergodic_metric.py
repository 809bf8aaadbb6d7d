"""The Fourier ergodic metric: basis, coefficients and gradient against independent oracles."""

from __future__ import annotations

import math

import numpy as np
import pytest

from aippms_opt.errors import ProblemError
from aippms_opt.optim import ControlTerm, GoalTerm, central_difference
from aippms_opt.optim.ergodic import (
    ErgodicTerm,
    basis_norms,
    basis_values,
    basis_weights,
    ergodic_metric,
    ergodic_metric_and_gradient,
    lattice_coefficients,
    trajectory_coefficients,
    uniform_coefficients,
)

K = 5


def midpoint_grid(lo: float, hi: float, m: int) -> np.ndarray:
    """Midpoints of ``m`` equal cells per axis, flattened to ``[m*m, 2]``."""
    s = lo + (np.arange(m) + 0.5) * (hi - lo) / m
    xx, yy = np.meshgrid(s, s, indexing="ij")
    return np.column_stack([xx.ravel(), yy.ravel()])


@pytest.mark.parametrize("bounds", [(0.0, 1.0), (-1.0, 2.0)])
def test_basis_is_orthonormal_on_the_domain(bounds):
    m = 400
    pts = midpoint_grid(*bounds, m)
    F = basis_values(pts, K, bounds).reshape(len(pts), -1)
    gram = F.T @ F * ((bounds[1] - bounds[0]) / m) ** 2
    np.testing.assert_allclose(gram, np.eye((K + 1) ** 2), atol=2e-4)


def test_weights_and_norms_closed_form():
    lam = basis_weights(K)
    assert lam[0, 0] == 1.0 and lam[3, 4] == pytest.approx(26.0**-1.5)
    h = basis_norms(K)
    assert (
        h[0, 0] == 1.0
        and h[0, 2] == pytest.approx(math.sqrt(0.5))
        and h[1, 1] == pytest.approx(0.5)
    )


def test_trajectory_coefficients_match_a_direct_loop():
    rng = np.random.default_rng(0)
    x = rng.uniform(0, 1, (17, 2))
    c = trajectory_coefficients(x, K)
    ref = np.zeros((K + 1, K + 1))
    for k1 in range(K + 1):
        for k2 in range(K + 1):
            hk = math.sqrt(
                (1.0 if k1 == 0 else 0.5) * (1.0 if k2 == 0 else 0.5)
            )  # int cos^2 over [0, 1]
            s = sum(math.cos(k1 * math.pi * p[0]) * math.cos(k2 * math.pi * p[1]) for p in x)
            ref[k1, k2] = s / (hk * len(x))
    np.testing.assert_allclose(c, ref, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("n", [11, 6])
def test_lattice_coefficients_match_a_brute_force_integral(n):
    """phi_k of the nearest-lattice-point density vs a fine midpoint-rule integral."""
    rng = np.random.default_rng(n)
    phi = rng.uniform(0, 1, (n, n))
    m = 200 * (n - 1)  # cell edges fall on grid lines, so only the cosine quadrature errs
    s = (np.arange(m) + 0.5) / m
    cells = np.floor(s * (n - 1) + 0.5).astype(int)
    density = phi[np.ix_(cells, cells)]  # the density at every grid point [m, m]
    density /= density.sum() / m**2
    cos = np.cos(np.outer(np.arange(K + 1), np.pi * s))  # [K+1, m]
    h = np.sqrt(np.where(np.arange(K + 1) == 0, 1.0, 0.5))
    brute = cos @ density @ cos.T / m**2 / np.outer(h, h)
    np.testing.assert_allclose(lattice_coefficients(phi, K), brute, atol=2e-5)


def test_uniform_lattice_target_is_the_uniform_density():
    for scale in (1.0, 3.7):
        np.testing.assert_allclose(
            lattice_coefficients(np.full((11, 11), scale), K), uniform_coefficients(K), atol=1e-14
        )
    u = uniform_coefficients(K, (0.0, 2.0))
    assert u[0, 0] == 0.5 and np.count_nonzero(u) == 1


def test_metric_prefers_spread_trajectories():
    raster = midpoint_grid(0.0, 1.0, 12)  # covers the square evenly
    corner = np.tile([[0.1, 0.1]], (144, 1))
    line = np.column_stack([np.linspace(0, 1, 144)] * 2)
    target = uniform_coefficients(K)
    e_raster, e_line, e_corner = (ergodic_metric(p, target) for p in (raster, line, corner))
    assert 0 <= e_raster < 1e-3 < e_line < e_corner
    # a trajectory that follows a concentrated target scores well on it only
    phi = np.zeros((11, 11))
    phi[1, 1] = 1.0
    assert ergodic_metric(corner, lattice_coefficients(phi)) < ergodic_metric(
        raster, lattice_coefficients(phi)
    )


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_gradient_matches_finite_differences(seed):
    rng = np.random.default_rng(seed)
    x = rng.uniform(-0.1, 1.1, (12, 2))  # also outside the square, where the basis continues
    target = lattice_coefficients(rng.uniform(0, 1, (11, 11)), K)
    value, g = ergodic_metric_and_gradient(x, target, K)
    assert value == pytest.approx(ergodic_metric(x, target, K), rel=1e-13)
    fd, _ = central_difference(lambda xx, uu: ergodic_metric(xx, target, K), x, np.zeros((11, 2)))
    np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-9)


def test_gradient_on_another_domain():
    rng = np.random.default_rng(4)
    bounds = (-1.0, 2.0)
    x = rng.uniform(-1, 2, (9, 2))
    target = lattice_coefficients(rng.uniform(0, 1, (7, 7)), 3, bounds)
    _, g = ergodic_metric_and_gradient(x, target, 3, bounds)
    fd, _ = central_difference(
        lambda xx, uu: ergodic_metric(xx, target, 3, bounds), x, np.zeros((8, 2))
    )
    np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-9)


def test_ergodic_term_in_an_objective():
    rng = np.random.default_rng(5)
    x = np.column_stack([rng.uniform(0, 1, 11), rng.normal(size=11), rng.uniform(0, 1, 11)])
    u = rng.normal(size=(10, 2))
    phi = rng.uniform(0, 1, (11, 11))
    term = ErgodicTerm.from_lattice(phi, q=2.5, dims=(0, 2))
    assert term.value(x, u) == pytest.approx(
        2.5 * ergodic_metric(x[:, [0, 2]], lattice_coefficients(phi))
    )
    v, gx, gu = term.value_and_gradient(x, u)
    fx, fu = central_difference(term.value, x, u)
    np.testing.assert_allclose(gx, fx, rtol=1e-6, atol=1e-9)
    assert np.all(gx[:, 1] == 0) and np.all(gu == 0) and np.all(fu == 0)
    J = term + GoalTerm((1, 1), dims=(0, 2)) + ControlTerm()
    assert J.names == ("ergodic", "goal", "control")
    assert ErgodicTerm().value(x[:, :2], u) == pytest.approx(
        ergodic_metric(x[:, :2], uniform_coefficients())
    )


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: basis_weights(-1), "K"),
        (lambda: basis_weights(True), "K"),
        (lambda: basis_norms(5, (1.0, 1.0)), "hi > lo"),
        (lambda: basis_norms(5, "ab"), "bounds"),
        (lambda: trajectory_coefficients(np.zeros((3, 3))), r"\[T\+1, 2\]"),
        (lambda: trajectory_coefficients(np.full((3, 2), np.nan)), "finite"),
        (lambda: lattice_coefficients(-np.ones((11, 11))), ">= 0"),
        (lambda: lattice_coefficients(np.zeros((11, 11))), "zero everywhere"),
        (lambda: lattice_coefficients(np.ones((11, 5))), "square"),
        (lambda: ergodic_metric(np.zeros((3, 2)), np.zeros((3, 3))), r"\[6, 6\]"),
        (lambda: ErgodicTerm(q=0.0), "q"),
        (lambda: ErgodicTerm(dims=(1, 1)), "dims"),
        (lambda: ErgodicTerm().value(np.zeros((3, 1)), np.zeros((2, 1))), "states"),
    ],
)
def test_errors_name_the_bad_value(call, match):
    with pytest.raises(ProblemError, match=match):
        call()


# ----------------------------------------------------------------------------------------------
# the term's fast evaluation: the module functions' numbers, bit for bit


@pytest.mark.parametrize(
    ("bounds", "Kk"),
    [((0.0, 1.0), 5), ((-1.0, 2.0), 3), (((0.0, 2.0), (-1.0, 0.5)), 4)],
)
def test_term_fast_path_is_bit_identical_to_the_module_functions(bounds, Kk):
    rng = np.random.default_rng(11)
    (x0, x1), (y0, y1) = (bounds, bounds) if np.ndim(bounds) == 1 else bounds
    target = lattice_coefficients(rng.uniform(0, 1, (9, 9)), Kk, bounds)
    term = ErgodicTerm(target, K=Kk, q=1.7, bounds=bounds)
    for T in (0, 1, 30, 101):
        x = np.column_stack([rng.uniform(x0 - 0.1, x1 + 0.1, T + 1), rng.uniform(y0, y1, T + 1)])
        u = np.zeros((T, 2))
        assert term.value(x, u) == 1.7 * ergodic_metric(x, target, Kk, bounds)
        v, gx, gu = term.value_and_gradient(x, u)
        ref_v, ref_g = ergodic_metric_and_gradient(x, target, Kk, bounds)
        assert v == 1.7 * ref_v
        assert np.array_equal(gx, 1.7 * ref_g) and np.array_equal(gu, u)
        # a Fortran-ordered input (fast path) and an integer one (checked copy): the same numbers
        assert term.value(np.asfortranarray(x), u) == term.value(x, u)
    xi = np.array([[0, 1], [1, 0], [1, 1]])
    assert term.value(xi, np.zeros((2, 2))) == term.value(xi.astype(float), np.zeros((2, 2)))


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_term_rejects_non_finite_states(bad):
    x = np.array([[0.1, 0.2], [bad, 0.3]])
    with pytest.raises(ProblemError, match="finite"):
        ErgodicTerm().value(x, np.zeros((1, 2)))
    with pytest.raises(ProblemError, match="finite"):
        ErgodicTerm().value_and_gradient(x, np.zeros((1, 2)))


def test_term_lower_bound_holds_and_keeps_the_line_search_decisions():
    from aippms_opt.optim import BoundaryTerm, PTOSettings, SingleIntegrator, optimize

    term = ErgodicTerm(q=2.0)
    assert term.lower_bound == 0.0
    rng = np.random.default_rng(3)
    for _ in range(20):  # even a trajectory that matches the target leaves E >= 0
        assert term.value(rng.uniform(-1, 2, (rng.integers(1, 40), 2)), None) >= 0.0
    # the planar trial evaluator's early rejections (enabled by the bound) change no iterate:
    # the reference evaluator on the same problem gives the same result bit for bit
    J = term + GoalTerm((0.9, 0.9), Q_f=1.0) + ControlTerm(R=0.1) + BoundaryTerm(0.0, 1.0, c=1e3)
    dyn = SingleIntegrator(h=1.0, max_speed=0.15)
    u0 = np.full((25, 2), 0.9 / 25)
    out = [
        optimize(dyn, J, np.zeros(2), u0, PTOSettings(max_iters=60, fast_line_search=fast))
        for fast in (True, False)
    ]
    assert np.array_equal(out[0].u, out[1].u) and out[0].value == out[1].value
    assert out[0].iterations == out[1].iterations and out[0].iterations > 10


def test_term_settings_changed_after_construction_are_not_served_from_stale_constants():
    # the fast path's constants (k pi / L, h_k, Lambda_k) follow K, bounds and dims when they
    # are reassigned: the numbers stay the module functions' for the term's current settings
    rng = np.random.default_rng(4)
    x = rng.uniform(0.0, 2.0, (31, 2))
    u = np.zeros((30, 2))
    term = ErgodicTerm(K=4)
    term.value(x, u)  # the constants of the first settings are in use
    term.bounds, term.target = (0.0, 2.0), uniform_coefficients(4, (0.0, 2.0))
    assert term.value(x, u) == ergodic_metric(x, term.target, 4, (0.0, 2.0))
    term.K, term.target = 3, uniform_coefficients(3, (0.0, 2.0))
    v, gx, _ = term.value_and_gradient(x, u)
    ref_v, ref_g = ergodic_metric_and_gradient(x, term.target, 3, (0.0, 2.0))
    assert v == ref_v and np.array_equal(gx, ref_g)
    term.dims = (1, 0)
    assert term.value(x, u) == ergodic_metric(x[:, [1, 0]], term.target, 3, (0.0, 2.0))
    term.dims, term.bounds = (0, 1), np.array([0.0, 2.0])  # an array: checked as when built
    assert term.value(x, u) == ergodic_metric(x, term.target, 3, (0.0, 2.0))
