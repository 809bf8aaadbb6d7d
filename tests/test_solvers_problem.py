"""LQProblem / LQSolution construction: validation, immutability, helpers."""

from __future__ import annotations

import numpy as np
import pytest

from aippms_opt.errors import ProblemError, SolverError
from aippms_opt.solvers import LQProblem, LQSolution, LQStatus, descent_problem


def _data(T=3, n=2, m=2):
    rng = np.random.default_rng(0)
    return dict(
        A=rng.standard_normal((T, n, n)),
        B=rng.standard_normal((T, n, m)),
        Q=np.broadcast_to(np.eye(n), (T + 1, n, n)).copy(),
        q=rng.standard_normal((T + 1, n)),
        R=np.broadcast_to(np.eye(m), (T, m, m)).copy(),
        r=rng.standard_normal((T, m)),
    )


def _stack(M, count):
    M = np.asarray(M, dtype=float)
    return np.broadcast_to(M, (count, *M.shape))


def test_valid_problem_has_sizes_defaults_and_is_read_only():
    d = _data(T=4, n=3, m=2)
    p = LQProblem(**d)
    assert (p.T, p.n, p.m) == (4, 3, 2)
    np.testing.assert_array_equal(p.z0, np.zeros(3))
    assert not p.has_bounds
    lo, hi = p.bounds()
    assert np.isneginf(lo).all() and np.isposinf(hi).all() and lo.shape == (4, 2)
    with pytest.raises(ValueError):
        p.A[0, 0, 0] = 1.0  # a copy, read-only
    d["A"][0, 0, 0] = 123.0  # the caller's array is not aliased
    assert p.A[0, 0, 0] != 123.0
    with pytest.raises(AttributeError):
        p.A = d["A"]  # frozen


def test_objective_matches_explicit_sum():
    d = _data()
    p = LQProblem(**d)
    rng = np.random.default_rng(1)
    z, v = rng.standard_normal((4, 2)), rng.standard_normal((3, 2))
    expected = sum(0.5 * z[t] @ d["Q"][t] @ z[t] + d["q"][t] @ z[t] for t in range(4))
    expected += sum(0.5 * v[t] @ d["R"][t] @ v[t] + d["r"][t] @ v[t] for t in range(3))
    assert p.objective(z, v) == pytest.approx(expected, rel=1e-14)


def test_all_infinite_bounds_are_no_bounds():
    d = _data()
    p = LQProblem(**d, v_min=np.full((3, 2), -np.inf), v_max=np.full((3, 2), np.inf))
    assert not p.has_bounds
    p = LQProblem(**d, v_max=np.where(np.eye(3, 2) > 0, 1.0, np.inf))
    assert p.has_bounds


@pytest.mark.parametrize(
    "change, match",
    [
        (dict(B=np.ones((3, 2))), r"B must have shape \[T, n, m\]"),
        (dict(B=np.ones((0, 2, 2))), r"T, n, m >= 1"),
        (dict(A=np.ones((3, 2, 3))), r"A has shape \(3, 2, 3\); expected \(3, 2, 2\)"),
        (dict(Q=np.ones((3, 2, 2))), r"Q has shape"),
        (dict(q=np.ones((3, 2))), r"q has shape"),
        (dict(R=np.ones((3, 3, 3))), r"R has shape"),
        (dict(r=np.ones((3,))), r"r has shape"),
        (dict(z0=np.ones(3)), r"z0 has shape"),
        (dict(q=np.full((4, 2), np.nan)), r"q has a non-finite entry at index \(0, 0\)"),
        (dict(A=np.full((3, 2, 2), np.inf)), r"A has a non-finite entry"),
        (dict(z0="ab"), r"z0 must be a real array"),
        (dict(Q=_stack([[1.0, 0.5], [0.0, 1.0]], 4)), r"Q\[0\] is not symmetric"),
        (dict(Q=_stack(np.diag([1.0, -1.0]), 4)), r"Q\[0\] must be positive semidefinite"),
        (dict(R=_stack(np.diag([1.0, 0.0]), 3)), r"R\[0\] must be positive definite"),
        (dict(v_min=np.ones((3, 2)), v_max=np.zeros((3, 2))), r"v_min\[\(0, 0\)\] = 1.0 exceeds"),
        (dict(v_min=np.full((3, 2), np.inf)), r"v_min has a \+inf entry"),
        (dict(v_max=np.full((3, 2), -np.inf)), r"v_max has a -inf entry"),
        (dict(v_max=np.full((3, 2), np.nan)), r"v_max has a NaN entry"),
        (dict(v_min=np.zeros((2, 2))), r"v_min has shape"),
    ],
)
def test_invalid_problem_raises_problem_error(change, match):
    d = _data()
    d.update(change)
    with pytest.raises(ProblemError, match=match):
        LQProblem(**d)


def test_definiteness_checks_in_higher_dimension_use_eigenvalues():
    d = _data(n=3, m=3)
    M = np.diag([2.0, 1.0, -1e-3])
    d["Q"] = np.broadcast_to(M, (4, 3, 3))
    with pytest.raises(ProblemError, match="smallest eigenvalue is -0.001"):
        LQProblem(**d)
    d["Q"] = np.broadcast_to(np.diag([2.0, 1.0, 0.0]), (4, 3, 3))  # singular Q is allowed
    LQProblem(**d)
    d["R"] = np.broadcast_to(np.diag([2.0, 1.0, 0.0]), (3, 3, 3))
    with pytest.raises(ProblemError, match="positive definite"):
        LQProblem(**d)


def test_2x2_definiteness_closed_form_agrees_with_eigvalsh():
    from aippms_opt.solvers.problem import _extreme_eigenvalues

    rng = np.random.default_rng(5)
    L = rng.standard_normal((50, 2, 2))
    M = L + np.swapaxes(L, 1, 2)
    low, high = _extreme_eigenvalues(M)
    eig = np.linalg.eigvalsh(M)
    np.testing.assert_allclose(low, eig[:, 0], atol=1e-12)
    np.testing.assert_allclose(high, eig[:, -1], atol=1e-12)


def test_descent_problem_is_the_gp_pto_subproblem():
    rng = np.random.default_rng(2)
    T = 5
    a, b = rng.standard_normal((T + 1, 2)), rng.standard_normal((T, 2))
    A, B = np.broadcast_to(np.eye(2), (T, 2, 2)), 0.5 * np.broadcast_to(np.eye(2), (T, 2, 2))
    p = descent_problem(a, b, A, B)
    np.testing.assert_array_equal(p.Q, np.broadcast_to(np.eye(2), (T + 1, 2, 2)))
    np.testing.assert_array_equal(p.R, np.broadcast_to(np.eye(2), (T, 2, 2)))
    np.testing.assert_array_equal(p.q, a)
    np.testing.assert_array_equal(p.r, b)
    np.testing.assert_array_equal(p.z0, np.zeros(2))
    assert descent_problem(a, b, A, B, Q_n=2.0).Q[0, 0, 0] == 2.0
    with pytest.raises(ProblemError, match="Q_n and R_n must be finite and > 0"):
        descent_problem(a, b, A, B, R_n=0.0)
    with pytest.raises(ProblemError, match=r"B must have shape \[T, n, m\]"):
        descent_problem(a, b, A, B[0])


def test_solution_is_read_only_and_checks_shapes():
    z, v = np.zeros((4, 2)), np.ones((3, 2))
    sol = LQSolution(z=z, v=v, status="optimal", objective=1, solver="x")
    assert sol.status is LQStatus.OPTIMAL and sol.ok and isinstance(sol.objective, float)
    with pytest.raises(ValueError):
        sol.v[0, 0] = 5.0
    v[0, 0] = 7.0  # no aliasing of the caller's array
    assert sol.v[0, 0] == 1.0
    with pytest.raises(SolverError, match=r"z \[T\+1, n\] and v \[T, m\]"):
        LQSolution(z=np.zeros((3, 2)), v=v, status="optimal", objective=0, solver="x")
    with pytest.raises(SolverError, match=r"K has shape \(3, 2\); expected \(3, 2, 2\)"):
        LQSolution(z=z, v=v, status="optimal", objective=0, solver="x", K=np.zeros((3, 2)))
    with pytest.raises(ValueError):
        LQSolution(z=z, v=v, status="fine", objective=0, solver="x")


def test_status_vocabulary():
    assert [s.value for s in LQStatus] == [
        "optimal", "inaccurate", "infeasible", "max_iterations", "solver_error",
    ]  # fmt: skip
    assert {s for s in LQStatus if s.ok} == {LQStatus.OPTIMAL, LQStatus.INACCURATE}
