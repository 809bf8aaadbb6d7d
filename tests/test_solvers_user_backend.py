"""A user's own LQ backend plugs into solve_lq and optimize through register_solver."""

from __future__ import annotations

import time

import numpy as np
import pytest

from aippms_opt.errors import CapabilityError, ProblemError
from aippms_opt.optim import ControlTerm, GoalTerm, PTOSettings, SingleIntegrator, optimize
from aippms_opt.solvers import (
    LQProblem,
    LQSolution,
    LQStatus,
    available_solvers,
    register_solver,
    riccati_gains,
    solve_lq,
    solver_info,
)


class DenseKKT:
    """Solve the LQ problem as one dense KKT system (numpy only); gains from Riccati."""

    calls = 0

    @staticmethod
    def check_options(options):
        if options:
            raise CapabilityError(f"dense-kkt takes no options, got {sorted(options)}")
        return {}

    @classmethod
    def solve(cls, p: LQProblem, warm_start, settings) -> LQSolution:
        cls.calls += 1
        t0 = time.perf_counter()
        T, n, m = p.T, p.n, p.m
        N = (T + 1) * n + T * m
        H = np.zeros((N, N))
        g = np.zeros(N)
        zi = lambda t: slice(t * n, (t + 1) * n)  # noqa: E731
        vi = lambda t: slice((T + 1) * n + t * m, (T + 1) * n + (t + 1) * m)  # noqa: E731
        for t in range(T + 1):
            H[zi(t), zi(t)] = p.Q[t]
            g[zi(t)] = p.q[t]
        for t in range(T):
            H[vi(t), vi(t)] = p.R[t]
            g[vi(t)] = p.r[t]
        C = np.zeros(((T + 1) * n, N))
        d = np.zeros((T + 1) * n)
        C[:n, :n] = np.eye(n)
        d[:n] = p.z0
        for t in range(T):
            rows = slice((t + 1) * n, (t + 2) * n)
            C[rows, zi(t + 1)] = np.eye(n)
            C[rows, zi(t)] = -p.A[t]
            C[rows, vi(t)] = -p.B[t]
        kkt = np.block([[H, C.T], [C, np.zeros((len(d), len(d)))]])
        sol = np.linalg.solve(kkt, np.concatenate([-g, d]))[:N]
        z = sol[: (T + 1) * n].reshape(T + 1, n)
        v = sol[(T + 1) * n :].reshape(T, m)
        K, P = riccati_gains(p.A, p.B, p.Q, p.R)
        k = v - np.einsum("tmn,tn->tm", K, z[:-1])
        return LQSolution(
            z=z, v=v, status=LQStatus.OPTIMAL, objective=float(p.objective(z, v)),
            solver="dense_kkt", iterations=1, solve_time=time.perf_counter() - t0, K=K, k=k, P=P,
        )  # fmt: skip


@pytest.fixture
def registered():
    from aippms_opt.solvers import registry

    register_solver("dense_kkt", DenseKKT, description="dense KKT (test)", replace=True)
    yield "dense_kkt"
    registry._REGISTRY.pop("dense_kkt", None)  # keep the global registry as other tests expect
    registry._loaded.pop("dense_kkt", None)


def _problem(T=12, seed=0):
    rng = np.random.default_rng(seed)
    n = m = 2
    A = np.tile(np.eye(n), (T, 1, 1))
    B = np.tile(np.eye(m), (T, 1, 1))
    Q = np.tile(np.eye(n), (T + 1, 1, 1))
    R = np.tile(np.eye(m), (T, 1, 1))
    return LQProblem(A, B, Q, rng.normal(size=(T + 1, n)), R, rng.normal(size=(T, m)), np.zeros(n))


def test_user_backend_matches_riccati(registered):
    assert registered in available_solvers()
    p = _problem()
    a = solve_lq(p, solver=registered)
    b = solve_lq(p, solver="riccati")
    np.testing.assert_allclose(a.z, b.z, atol=1e-10)
    np.testing.assert_allclose(a.v, b.v, atol=1e-10)
    np.testing.assert_allclose(a.K, b.K, atol=1e-12)


def test_user_backend_drives_optimize(registered):
    dyn = SingleIntegrator()
    J = GoalTerm((0.6, 0.4), Q_f=100.0) + ControlTerm()
    x0, u0 = np.zeros(2), np.zeros((10, 2))
    before = DenseKKT.calls
    a = optimize(dyn, J, x0, u0, PTOSettings(max_iters=20, solver=registered))
    b = optimize(dyn, J, x0, u0, PTOSettings(max_iters=20, solver="riccati"))
    assert DenseKKT.calls > before
    np.testing.assert_allclose(a.x, b.x, atol=1e-8)


def test_user_backend_capabilities_and_errors(registered):
    assert solver_info(registered).bounds is False
    p = _problem()
    bounded = LQProblem(p.A, p.B, p.Q, p.q, p.R, p.r, p.z0, v_min=-np.ones((12, 2)))
    with pytest.raises(CapabilityError, match="cannot take finite bounds"):
        solve_lq(bounded, solver=registered)
    with pytest.raises(CapabilityError, match="no options"):
        solve_lq(p, solver=registered, tol=1)
    with pytest.raises(ProblemError, match="already registered"):
        register_solver("riccati", DenseKKT)
    with pytest.raises(ProblemError, match="lowercase identifiers"):
        register_solver("Dense KKT", DenseKKT)
    with pytest.raises(ProblemError, match="lacks check_options"):
        register_solver("broken", object())
