"""Every LQ backend against independent oracles.

Oracles: the scalar finite-horizon Riccati recursion in closed form (a Moebius map, powered by
Sylvester's formula; Fibonacci ratios in the GP-PTO case), a rotated decoupled 2-D problem,
``scipy.linalg.solve_discrete_are`` for long horizons, the dense KKT solve of random problems, a
hand-checked active set, and scipy's exact bounded least squares (BVLS) for random boxed problems.
One tolerance table; each backend is its own test id.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla
from scipy.optimize import lsq_linear

from aippms_opt.solvers import (
    LQProblem,
    available_solvers,
    descent_problem,
    riccati_gains,
    solve_lq,
)
from aippms_opt.solvers.registry import _REGISTRY

# Relative tolerances, one place: "x" for z, v, K, k (scaled by max(1, |reference|)), "f" for the
# objective. Riccati is exact up to round-off; the QP backends run with tight defaults (OSQP and
# CasADi's OSQP polish to an exact KKT solve; Clarabel stops at gap 1e-10).
TOL = {
    "riccati": {"x": 1e-9, "f": 1e-10},
    "osqp": {"x": 1e-6, "f": 1e-8},
    "clarabel": {"x": 1e-6, "f": 1e-8},
    "cvxpy": {"x": 1e-6, "f": 1e-8},
    "casadi": {"x": 1e-6, "f": 1e-8},
    "piqp": {"x": 1e-6, "f": 1e-8},
}
ALL = list(_REGISTRY)
QP = [name for name in ALL if _REGISTRY[name].bounds]


def _require(name: str) -> None:
    if name not in available_solvers():
        pytest.skip(f"{name} is not installed")


def assert_close(actual, expected, name: str, kind: str = "x") -> None:
    expected = np.asarray(expected, dtype=float)
    scale = max(1.0, float(np.abs(expected).max(initial=0.0)))
    err = float(np.abs(np.asarray(actual) - expected).max(initial=0.0)) / scale
    assert err <= TOL[name][kind], f"{name}: relative error {err:.3g} > {TOL[name][kind]}"


# --- oracles ------------------------------------------------------------------------------------
def scalar_riccati_closed_form(a, b, q, r, qf, T):
    """P_t and K_t of the scalar problem with constant a, b, q, r and terminal qf, no recursion.

    P_t = ((q b^2 + a^2 r) P + q r) / (b^2 P + r) with P = P_{t+1} is the Moebius map of
    M = [[q b^2 + a^2 r, q r], [b^2, r]]; P_{T-k} is M^k applied to qf, and M^k comes from
    Sylvester's formula with the two (distinct, positive) eigenvalues of M.
    """
    M = np.array([[q * b * b + a * a * r, q * r], [b * b, r]])
    tr, det = np.trace(M), a * a * r * r
    lp, lm = (tr + np.sqrt(tr * tr - 4 * det)) / 2, (tr - np.sqrt(tr * tr - 4 * det)) / 2
    eye = np.eye(2)
    P = np.empty(T + 1)
    for k in range(T + 1):  # M^k / lp^k, which leaves the Moebius map unchanged
        N = ((M - lm * eye) - (lm / lp) ** k * (M - lp * eye)) / (lp - lm)
        P[T - k] = (N[0, 0] * qf + N[0, 1]) / (N[1, 0] * qf + N[1, 1])
    K = -(b * P[1:] * a) / (r + b * b * P[1:])
    return P, K


def dense_kkt(problem: LQProblem):
    """z, v of the equality-constrained QP by one dense KKT solve, built from scratch."""
    T, n, m = problem.T, problem.n, problem.m
    nz, N = (T + 1) * n, (T + 1) * n + T * m
    H = sla.block_diag(*problem.Q, *problem.R)
    c = np.concatenate((problem.q.ravel(), problem.r.ravel()))
    E = np.zeros((nz, N))
    d = np.zeros(nz)
    E[:n, :n], d[:n] = np.eye(n), problem.z0
    for t in range(T):
        rows = slice((t + 1) * n, (t + 2) * n)
        E[rows, (t + 1) * n : (t + 2) * n] = np.eye(n)
        E[rows, t * n : (t + 1) * n] = -problem.A[t]
        E[rows, nz + t * m : nz + (t + 1) * m] = -problem.B[t]
    kkt = np.block([[H, E.T], [E, np.zeros((nz, nz))]])
    x = np.linalg.solve(kkt, np.concatenate((-c, d)))
    return x[:nz].reshape(T + 1, n), x[nz:N].reshape(T, m)


def tail(problem: LQProblem, t: int, z_t: np.ndarray, linear: bool = True) -> LQProblem:
    """The problem from time t on, started at z_t (with or without the linear terms)."""
    keep = 1.0 if linear else 0.0
    return LQProblem(
        A=problem.A[t:], B=problem.B[t:], Q=problem.Q[t:], q=keep * problem.q[t:],
        R=problem.R[t:], r=keep * problem.r[t:], z0=z_t,
    )  # fmt: skip


def random_problem(rng, T, n, m, *, singular_q=False) -> LQProblem:
    A = rng.standard_normal((T, n, n)) / np.sqrt(n)
    B = rng.standard_normal((T, n, m))
    L = rng.standard_normal((T + 1, n, n - 1 if singular_q and n > 1 else n))
    Q = L @ np.swapaxes(L, 1, 2)
    L = rng.standard_normal((T, m, m))
    R = L @ np.swapaxes(L, 1, 2) + 0.5 * np.eye(m)
    return LQProblem(
        A=A, B=B, Q=Q, q=rng.standard_normal((T + 1, n)), R=R,
        r=rng.standard_normal((T, m)), z0=rng.standard_normal(n),
    )  # fmt: skip


# --- closed forms -------------------------------------------------------------------------------
def test_closed_form_oracle_reproduces_fibonacci_ratios():
    # a = b = q = r = qf = 1: P_{T-k} = F_{2k+2} / F_{2k+1}, K_{T-k-1} = -F_{2k+2} / F_{2k+3}.
    T = 12
    F = [0, 1]
    while len(F) < 2 * T + 4:
        F.append(F[-1] + F[-2])
    P, K = scalar_riccati_closed_form(1.0, 1.0, 1.0, 1.0, 1.0, T)
    k = np.arange(T + 1)
    np.testing.assert_allclose(P[T - k], [F[2 * j + 2] / F[2 * j + 1] for j in k], rtol=1e-13)
    j = np.arange(T)
    np.testing.assert_allclose(K[T - j - 1], [-F[2 * i + 2] / F[2 * i + 3] for i in j], rtol=1e-13)


@pytest.mark.parametrize("name", ALL)
@pytest.mark.parametrize(
    "a, b, q, r, qf",
    [(1.0, 1.0, 1.0, 1.0, 1.0), (1.3, 0.4, 2.0, 0.5, 7.0), (0.6, -2.0, 0.3, 3.0, 0.0)],
)
def test_scalar_problem_matches_closed_form(name, a, b, q, r, qf):
    _require(name)
    T, z0 = 15, 1.7
    P_cf, K_cf = scalar_riccati_closed_form(a, b, q, r, qf, T)
    Q = np.full((T + 1, 1, 1), q)
    Q[T] = qf
    problem = LQProblem(
        A=np.full((T, 1, 1), a), B=np.full((T, 1, 1), b), Q=Q, q=np.zeros((T + 1, 1)),
        R=np.full((T, 1, 1), r), r=np.zeros((T, 1)), z0=[z0],
    )  # fmt: skip
    sol = solve_lq(problem, solver=name)
    # With no linear terms the closed loop is z_{t+1} = (a + b K_t) z_t and V_0 = P_0 z0^2 / 2.
    z_cf = z0 * np.concatenate(([1.0], np.cumprod(a + b * K_cf)))
    assert_close(sol.z[:, 0], z_cf, name)
    assert_close(sol.v[:, 0], K_cf * z_cf[:-1], name)
    assert_close(sol.K[:, 0, 0], K_cf, name)
    assert_close(sol.P[:, 0, 0], P_cf, name)
    assert_close(sol.objective, 0.5 * P_cf[0] * z0**2, name, "f")


@pytest.mark.parametrize("name", ALL)
def test_rotated_decoupled_2d_problem_matches_closed_form(name):
    _require(name)
    T = 20
    rot = lambda th: np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])  # noqa: E731
    U, W = rot(0.7), rot(-1.9)
    pars = [(1.1, 0.5, 1.0, 0.2, 3.0), (0.8, 1.5, 0.1, 2.0, 0.5)]  # (a, b, q, r, qf) per axis
    cf = [scalar_riccati_closed_form(*p, T) for p in pars]
    diag = lambda i: np.diag([pars[0][i], pars[1][i]])  # noqa: E731
    A, B = U @ diag(0) @ U.T, U @ diag(1) @ W.T
    Q, Qf, R = U @ diag(2) @ U.T, U @ diag(4) @ U.T, W @ diag(3) @ W.T
    z0 = np.array([0.4, -1.2])
    problem = LQProblem(
        A=np.broadcast_to(A, (T, 2, 2)), B=np.broadcast_to(B, (T, 2, 2)),
        Q=np.concatenate((np.broadcast_to(Q, (T, 2, 2)), Qf[None])), q=np.zeros((T + 1, 2)),
        R=np.broadcast_to(R, (T, 2, 2)), r=np.zeros((T, 2)), z0=z0,
    )  # fmt: skip
    sol = solve_lq(problem, solver=name)
    K_cf = np.einsum("ij,tj,kj->tik", W, np.stack([cf[0][1], cf[1][1]], axis=1), U)
    P_cf = np.einsum("ij,tj,kj->tik", U, np.stack([cf[0][0], cf[1][0]], axis=1), U)
    zt = U.T @ z0  # rotated coordinates evolve independently
    gains = np.stack([pars[i][0] + pars[i][1] * cf[i][1] for i in range(2)], axis=1)
    z_rot = zt * np.concatenate((np.ones((1, 2)), np.cumprod(gains, axis=0)))
    assert_close(sol.K, K_cf, name)
    assert_close(sol.P, P_cf, name)
    assert_close(sol.z, z_rot @ U.T, name)
    assert_close(sol.objective, 0.5 * z0 @ P_cf[0] @ z0, name, "f")


# --- infinite horizon ---------------------------------------------------------------------------
@pytest.mark.parametrize("n, m", [(2, 2), (3, 1), (4, 2)])
def test_long_horizon_gains_converge_to_dare(n, m):
    rng = np.random.default_rng(10 + n + m)
    A = rng.standard_normal((n, n))  # typically unstable; (A, B) controllable with probability 1
    B = rng.standard_normal((n, m))
    Q = np.eye(n) + 0.1 * np.ones((n, n))
    R = np.diag(rng.uniform(0.5, 2.0, m))
    P_inf = sla.solve_discrete_are(A, B, Q, R)
    K_inf = -np.linalg.solve(R + B.T @ P_inf @ B, B.T @ P_inf @ A)
    T = 400
    K, P = riccati_gains(
        np.broadcast_to(A, (T, n, n)), np.broadcast_to(B, (T, n, m)),
        np.broadcast_to(Q, (T + 1, n, n)), np.broadcast_to(R, (T, m, m)),
    )  # fmt: skip
    np.testing.assert_allclose(K[0], K_inf, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(P[0], P_inf, rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize("name", ALL)
def test_long_horizon_first_control_is_dare_feedback(name):
    """The optimal first control of a long problem is the stationary LQR feedback K_inf z0."""
    _require(name)
    rng = np.random.default_rng(3)
    n = m = 2
    A = np.array([[1.0, 0.2], [0.0, 1.05]])
    B = np.array([[0.0, 0.1], [0.3, 0.2]])
    Q, R = np.diag([1.0, 0.5]), np.diag([0.2, 0.4])
    P_inf = sla.solve_discrete_are(A, B, Q, R)
    K_inf = -np.linalg.solve(R + B.T @ P_inf @ B, B.T @ P_inf @ A)
    T, z0 = 120, rng.standard_normal(n)
    problem = LQProblem(
        A=np.broadcast_to(A, (T, n, n)), B=np.broadcast_to(B, (T, n, m)),
        Q=np.broadcast_to(Q, (T + 1, n, n)), q=np.zeros((T + 1, n)),
        R=np.broadcast_to(R, (T, m, m)), r=np.zeros((T, m)), z0=z0,
    )  # fmt: skip
    sol = solve_lq(problem, solver=name)
    assert_close(sol.v[0], K_inf @ z0, name)
    assert_close(sol.objective, 0.5 * z0 @ P_inf @ z0, name, "f")


# --- dense KKT of random problems ---------------------------------------------------------------
@pytest.mark.parametrize("name", ALL)
@pytest.mark.parametrize(
    "T, n, m, singular", [(1, 1, 1, False), (6, 3, 2, True), (25, 2, 2, False), (9, 2, 3, True)]
)
def test_random_problem_matches_dense_kkt(name, T, n, m, singular):
    _require(name)
    rng = np.random.default_rng(100 * T + 10 * n + m)
    problem = random_problem(rng, T, n, m, singular_q=singular)
    z, v = dense_kkt(problem)
    sol = solve_lq(problem, solver=name)
    assert sol.status.value == "optimal"
    assert_close(sol.z, z, name)
    assert_close(sol.v, v, name)
    assert_close(sol.objective, problem.objective(z, v), name, "f")
    # the affine policy reproduces the solution
    np.testing.assert_allclose(np.einsum("tij,tj->ti", sol.K, sol.z[:-1]) + sol.k, sol.v, atol=1e-9)


def test_gains_and_feedforward_match_tail_problems():
    """K_t z + k_t is the optimal first control of the problem from t on, started at z."""
    rng = np.random.default_rng(7)
    problem = random_problem(rng, 8, 3, 2)
    sol = solve_lq(problem)
    for t in (0, 3, 7):
        for j in range(3):  # column j of K_t: start at e_j with no linear terms
            _, v = dense_kkt(tail(problem, t, np.eye(3)[j], linear=False))
            np.testing.assert_allclose(sol.K[t][:, j], v[0], rtol=1e-9, atol=1e-11)
        _, v = dense_kkt(tail(problem, t, np.zeros(3)))  # k_t: start at zero with the linear terms
        np.testing.assert_allclose(sol.k[t], v[0], rtol=1e-9, atol=1e-11)


def test_gp_pto_descent_problem_matches_dense_kkt():
    rng = np.random.default_rng(11)
    T, h = 21, 1.0
    a, b = 50 * rng.standard_normal((T + 1, 2)), rng.standard_normal((T, 2))
    problem = descent_problem(
        a, b, np.broadcast_to(np.eye(2), (T, 2, 2)), h * np.broadcast_to(np.eye(2), (T, 2, 2))
    )
    z, v = dense_kkt(problem)
    for name in available_solvers():
        sol = solve_lq(problem, solver=name)
        assert_close(sol.z, z, name)
        assert_close(sol.v, v, name)


# --- box bounds ---------------------------------------------------------------------------------
def _hand_checked_problem(v_min, v_max) -> LQProblem:
    # Axis 0: f = v0^2 + (v0+v1)^2/2 + v1^2/2 - 3 (v0+v1); axis 1: the same with +3 (mirrored).
    T = 2
    q = np.zeros((T + 1, 2))
    q[2] = [-3.0, 3.0]
    eye = np.broadcast_to(np.eye(2), (T, 2, 2))
    return LQProblem(
        A=eye, B=eye, Q=np.broadcast_to(np.eye(2), (T + 1, 2, 2)), q=q, R=eye,
        r=np.zeros((T, 2)), v_min=v_min, v_max=v_max,
    )  # fmt: skip


@pytest.mark.parametrize("name", QP)
def test_box_bounded_case_matches_hand_checked_active_set(name):
    """Unconstrained: v = (3/5, 6/5) on axis 0. With v <= 1 the active set is {v_1 upper}:
    stationarity in v_0 gives 3 v_0 + 1 - 3 = 0, v_0 = 2/3, and the multiplier of v_1 <= 1 is
    3 - v_0 - 2 = 1/3 > 0. Axis 1 is the mirror image with v >= -1. Objective 2 * (-8/3)."""
    _require(name)
    v_max = np.array([[10.0, np.inf], [1.0, np.inf]])  # v_0 bound inactive, v_1 bound active
    v_min = np.array([[-np.inf, -10.0], [-np.inf, -1.0]])
    sol = solve_lq(_hand_checked_problem(v_min, v_max), solver=name)
    v = np.array([[2 / 3, -2 / 3], [1.0, -1.0]])
    assert_close(sol.v, v, name)
    assert_close(sol.z, np.array([[0.0, 0.0], [2 / 3, -2 / 3], [5 / 3, -5 / 3]]), name)
    assert_close(sol.objective, -16 / 3, name, "f")
    # inactive bounds give the unconstrained solution
    loose = solve_lq(
        _hand_checked_problem(np.full((2, 2), -5.0), np.full((2, 2), 5.0)), solver=name
    )
    assert_close(loose.v, [[0.6, -0.6], [1.2, -1.2]], name)


def _bvls_oracle(problem: LQProblem) -> np.ndarray:
    """Exact box-constrained minimiser over v of the condensed problem, by scipy's BVLS."""
    T, n, m = problem.T, problem.n, problem.m
    G = np.zeros(((T + 1) * n, T * m))  # z = Phi z0 + G v
    Phi = np.zeros(((T + 1) * n, n))
    Phi[:n] = np.eye(n)
    for t in range(T):
        rows = slice((t + 1) * n, (t + 2) * n)
        G[rows] = problem.A[t] @ G[t * n : (t + 1) * n]
        G[rows, t * m : (t + 1) * m] += problem.B[t]
        Phi[rows] = problem.A[t] @ Phi[t * n : (t + 1) * n]
    Qb = sla.block_diag(*problem.Q)
    H = G.T @ Qb @ G + sla.block_diag(*problem.R)
    g = G.T @ (Qb @ Phi @ problem.z0 + problem.q.ravel()) + problem.r.ravel()
    L = np.linalg.cholesky(H)  # f = 1/2 |L' v + L^-1 g|^2 + const
    lo, hi = problem.bounds()
    res = lsq_linear(
        L.T, -np.linalg.solve(L, g), bounds=(lo.ravel(), hi.ravel()), method="bvls", tol=1e-14
    )
    return res.x.reshape(T, m)


@pytest.mark.parametrize("name", QP)
@pytest.mark.parametrize("seed", [0, 1])
def test_random_box_bounded_problem_matches_bvls(name, seed):
    _require(name)
    rng = np.random.default_rng(seed)
    T, n, m = 10, 2, 2
    base = random_problem(rng, T, n, m)
    v_free = dense_kkt(base)[1]
    spread = np.abs(v_free).max()
    v_min = np.where(rng.random((T, m)) < 0.7, -0.3 * spread, -np.inf)  # some active, some absent
    v_max = np.where(rng.random((T, m)) < 0.7, 0.3 * spread, np.inf)
    problem = LQProblem(
        **{k: getattr(base, k) for k in "A B Q q R r z0".split()}, v_min=v_min, v_max=v_max
    )
    v = _bvls_oracle(problem)
    assert np.any(np.isclose(np.abs(v), 0.3 * spread)), "the oracle should have active bounds"
    sol = solve_lq(problem, solver=name)
    assert_close(sol.v, v, name)
    assert np.all(sol.v >= v_min - 1e-6 * spread) and np.all(sol.v <= v_max + 1e-6 * spread)
    np.testing.assert_allclose(np.einsum("tij,tj->ti", sol.K, sol.z[:-1]) + sol.k, sol.v, atol=1e-9)
