"""The registry, options, statuses, caching and warm starts of the LQ backends; every error path."""

from __future__ import annotations

import json

import numpy as np
import pytest

from aippms_opt.errors import CapabilityError, ProblemError, SolverError, SolverNotAvailableError
from aippms_opt.solvers import (
    LQProblem,
    LQSolveError,
    LQStatus,
    available_solvers,
    descent_problem,
    riccati_gains,
    solve_lq,
    solver_info,
)
from aippms_opt.solvers import registry as reg
from aippms_opt.solvers.registry import _REGISTRY

ALL = list(_REGISTRY)
QP = [name for name in ALL if _REGISTRY[name].bounds]


def _require(name: str) -> None:
    if name not in available_solvers():
        pytest.skip(f"{name} is not installed")


def _problem(T=8, seed=0, bounded=False, n=2, m=2) -> LQProblem:
    rng = np.random.default_rng(seed)
    L = rng.standard_normal((T, m, m))
    box = 0.2 if bounded else np.inf
    return LQProblem(
        A=np.eye(n) + 0.1 * rng.standard_normal((T, n, n)),
        B=rng.standard_normal((T, n, m)),
        Q=np.broadcast_to(np.diag(rng.uniform(0.5, 2, n)), (T + 1, n, n)),
        q=5 * rng.standard_normal((T + 1, n)),
        R=L @ np.swapaxes(L, 1, 2) + np.eye(m),
        r=rng.standard_normal((T, m)),
        z0=rng.standard_normal(n),
        v_min=np.full((T, m), -box),
        v_max=np.full((T, m), box),
    )


def test_available_solvers_lists_the_installed_backends_in_registry_order():
    names = available_solvers()
    assert names[0] == "riccati"
    assert set(names) <= set(ALL)
    assert set(names) == set(ALL)  # every backend's package is a project dependency
    info = solver_info("OSQP")  # case-insensitive
    assert info.name == "osqp" and info.bounds and info.warm_start and not info.native_gains
    assert not solver_info("riccati").bounds


def test_unknown_solver_names_the_known_ones():
    with pytest.raises(
        SolverNotAvailableError, match="unknown solver 'gurobi'; known solvers are riccati, osqp"
    ):
        solve_lq(_problem(), solver="gurobi")
    with pytest.raises(SolverNotAvailableError, match="unknown solver 3"):
        solver_info(3)


def test_missing_package_raises_with_install_hint(monkeypatch):
    monkeypatch.setitem(reg._loaded, "clarabel", ImportError("No module named 'clarabel'"))
    assert "clarabel" not in available_solvers()
    with pytest.raises(
        SolverNotAvailableError, match=r"pip install clarabel.*available solvers: riccati"
    ):
        solve_lq(_problem(), solver="clarabel")
    with pytest.raises(ImportError):  # also an ImportError for callers that catch the builtin
        solve_lq(_problem(), solver="clarabel")


def test_riccati_refuses_bounds_and_names_capable_backends():
    with pytest.raises(
        CapabilityError, match="cannot take finite bounds.*use one of osqp, clarabel"
    ):
        solve_lq(_problem(bounded=True), solver="riccati")


def test_not_a_problem_raises():
    with pytest.raises(ProblemError, match="needs an LQProblem; got dict"):
        solve_lq({"A": 1})


@pytest.mark.parametrize("name", ALL)
def test_unknown_option_is_rejected_with_the_accepted_ones(name):
    _require(name)
    with pytest.raises(
        CapabilityError, match=f"solver '{name}' does not accept option\\(s\\) bogus"
    ):
        solve_lq(_problem(), solver=name, bogus=1)


def test_inner_solver_and_plugin_checks():
    with pytest.raises(SolverNotAvailableError, match="cvxpy inner solver 'NOPE' is not installed"):
        solve_lq(_problem(), solver="cvxpy", inner="NOPE")
    with pytest.raises(CapabilityError, match="solver_options must be a dict"):
        solve_lq(_problem(), solver="cvxpy", solver_options=[1])
    with pytest.raises(SolverNotAvailableError, match="plugin 'nope' is not available; plugins"):
        solve_lq(_problem(), solver="casadi", plugin="nope")
    with pytest.raises(CapabilityError, match="plugin_options must be a dict"):
        solve_lq(_problem(), solver="casadi", plugin_options=3)
    with pytest.raises(CapabilityError, match="could not build a 'qrqp' QP solver"):
        solve_lq(_problem(), solver="casadi", plugin="qrqp", plugin_options={"no_such_opt": 1})


@pytest.mark.parametrize(
    "name, options, match",
    [
        ("osqp", {"eps_abs": -1.0}, "OSQP rejected the settings"),
        ("osqp", {"max_iter": "many"}, "OSQP rejected the settings"),
        ("clarabel", {"max_iter": -3}, "Clarabel rejected the settings"),
        ("clarabel", {"tol_feas": "tight"}, "Clarabel rejected the settings"),
        ("cvxpy", {"solver_options": {"bogus": 1}}, "CLARABEL rejected solver_options"),
    ],
)
def test_invalid_setting_values_raise_capability_error(name, options, match):
    _require(name)
    with pytest.raises(CapabilityError, match=match):
        solve_lq(_problem(T=7, seed=9), solver=name, **options)


@pytest.mark.parametrize("name", ALL)
def test_warm_start_is_checked(name):
    _require(name)
    p = _problem()
    with pytest.raises(ProblemError, match=r"warm_start has shapes z \(3, 2\)"):
        solve_lq(p, solver=name, warm_start=(np.zeros((3, 2)), np.zeros((8, 2))))
    with pytest.raises(ProblemError, match="an LQSolution or a pair"):
        solve_lq(p, solver=name, warm_start=np.zeros(3))
    with pytest.raises(ProblemError, match="non-finite"):
        solve_lq(p, solver=name, warm_start=(np.full((9, 2), np.nan), np.zeros((8, 2))))
    ref = solve_lq(p)
    sol = solve_lq(p, solver=name, warm_start=ref)  # accepted (used or ignored), same answer
    np.testing.assert_allclose(sol.v, ref.v, atol=1e-6)


def test_osqp_warm_start_from_the_solution_saves_iterations():
    p = _problem(T=30, bounded=True, seed=4)
    ref = solve_lq(p, solver="clarabel")
    cold = solve_lq(p, solver="osqp", warm_starting=False)
    warm = solve_lq(p, solver="osqp", warm_start=ref)
    assert warm.iterations < cold.iterations
    np.testing.assert_allclose(warm.v, cold.v, atol=1e-8)


@pytest.mark.parametrize("name", QP)
def test_cached_setup_is_updated_with_new_data(name):
    """Same shape, different A, B, Q, R, q, r, z0 and bounds: no stale data from the cache."""
    _require(name)
    first, second = _problem(T=12, seed=1, bounded=True), _problem(T=12, seed=2, bounded=True)
    other_shape = _problem(T=5, seed=3, bounded=True)
    ref = {k: solve_lq(p, solver="osqp" if name != "osqp" else "clarabel") for k, p in
           (("a", first), ("b", second), ("c", other_shape))}  # fmt: skip
    for key, p in (("a", first), ("b", second), ("c", other_shape), ("a", first), ("b", second)):
        sol = solve_lq(p, solver=name)
        np.testing.assert_allclose(sol.v, ref[key].v, atol=1e-6)
        np.testing.assert_allclose(sol.z, ref[key].z, atol=1e-6)
    unbounded = _problem(T=12, seed=2)  # same shape, no bounds: another pattern
    np.testing.assert_allclose(solve_lq(unbounded, solver=name).v, solve_lq(unbounded).v, atol=1e-6)


def test_riccati_gain_cache_is_keyed_by_content():
    p1, p2 = _problem(seed=1), _problem(seed=2)
    s1, s2 = solve_lq(p1), solve_lq(p2)
    K1, _ = riccati_gains(p1.A, p1.B, p1.Q, p1.R)
    K2, _ = riccati_gains(p2.A, p2.B, p2.Q, p2.R)
    np.testing.assert_allclose(s1.K, K1, rtol=1e-14)
    np.testing.assert_allclose(s2.K, K2, rtol=1e-14)
    assert not np.allclose(K1, K2)
    with pytest.raises(ValueError):
        s1.K[0, 0, 0] = 0.0  # cached gains are shared read-only arrays


def test_riccati_gains_is_pure_and_checks_inputs():
    p = _problem()
    K, P = riccati_gains(p.A, p.B, p.Q, p.R)
    K[0] = 0.0  # the caller owns the result
    K2, _ = riccati_gains(p.A, p.B, p.Q, p.R)
    assert not np.allclose(K2[0], 0.0)
    np.testing.assert_array_equal(P[-1], p.Q[-1])
    with pytest.raises(ProblemError, match=r"B must have shape \[T, n, m\]"):
        riccati_gains(p.A, p.B[0], p.Q, p.R)
    with pytest.raises(ProblemError, match=r"Q has shape \(8, 2, 2\); expected \(9, 2, 2\)"):
        riccati_gains(p.A, p.B, p.Q[1:], p.R)
    with pytest.raises(ProblemError, match="A has non-finite entries"):
        riccati_gains(np.full_like(p.A, np.nan), p.B, p.Q, p.R)


def test_riccati_breakdown_raises_solver_error():
    T = 3
    zero = np.zeros((T, 2, 2))
    with pytest.raises(SolverError, match="non-finite gains"):
        riccati_gains(zero, zero, np.zeros((T + 1, 2, 2)), zero)  # H = R = 0 is singular


# --- failures and statuses ----------------------------------------------------------------------
@pytest.mark.parametrize(
    "name, options",
    [
        ("osqp", {"max_iter": 3, "polishing": False}),
        ("clarabel", {"max_iter": 2}),
        ("casadi", {"plugin_options": {"osqp": {"max_iter": 3, "polish": False}}}),
        ("cvxpy", {"inner": "OSQP", "solver_options": {"max_iter": 3, "polishing": False}}),
    ],
)
def test_iteration_limit_raises_or_is_reported(name, options):
    _require(name)
    p = _problem(T=30, bounded=True, seed=5)
    with pytest.raises(LQSolveError, match="returned status 'max_iterations'.*try another") as info:
        solve_lq(p, solver=name, **options)
    assert info.value.status is LQStatus.MAX_ITERATIONS
    assert isinstance(info.value, SolverError)
    sol = solve_lq(p, solver=name, raise_on_failure=False, **options)
    assert sol.status is LQStatus.MAX_ITERATIONS and not sol.ok and np.isnan(sol.objective)


def test_inaccurate_solve_is_returned_flagged_not_optimal():
    p = _problem(T=30, seed=6)
    sol = solve_lq(p, solver="cvxpy", inner="SCS", solver_options={"max_iters": 20})
    assert sol.status is LQStatus.INACCURATE and sol.ok
    assert sol.status is not LQStatus.OPTIMAL


def test_status_maps_cover_every_native_status():
    import clarabel
    import cvxpy as cp
    import osqp

    from aippms_opt.solvers.casadi_backend import status_from_casadi
    from aippms_opt.solvers.clarabel_backend import status_from_clarabel
    from aippms_opt.solvers.cvxpy_backend import status_from_cvxpy
    from aippms_opt.solvers.osqp_backend import status_from_osqp

    S = osqp.SolverStatus
    assert status_from_osqp(S.OSQP_SOLVED) is LQStatus.OPTIMAL
    assert status_from_osqp(S.OSQP_SOLVED_INACCURATE) is LQStatus.INACCURATE
    assert status_from_osqp(S.OSQP_PRIMAL_INFEASIBLE) is LQStatus.INFEASIBLE
    assert status_from_osqp(S.OSQP_DUAL_INFEASIBLE_INACCURATE) is LQStatus.INFEASIBLE
    assert status_from_osqp(S.OSQP_TIME_LIMIT_REACHED) is LQStatus.MAX_ITERATIONS
    assert status_from_osqp(S.OSQP_NON_CVX) is LQStatus.SOLVER_ERROR
    assert status_from_osqp(-12345) is LQStatus.SOLVER_ERROR
    expected = {
        "Solved": "optimal", "AlmostSolved": "inaccurate", "PrimalInfeasible": "infeasible",
        "AlmostDualInfeasible": "infeasible", "MaxIterations": "max_iterations",
        "MaxTime": "max_iterations", "NumericalError": "solver_error",
        "InsufficientProgress": "solver_error", "Unsolved": "solver_error",
    }  # fmt: skip
    for native, ours in expected.items():
        assert status_from_clarabel(getattr(clarabel.SolverStatus, native)).value == ours
    assert status_from_cvxpy(cp.OPTIMAL_INACCURATE) is LQStatus.INACCURATE
    assert status_from_cvxpy(cp.INFEASIBLE) is LQStatus.INFEASIBLE
    assert status_from_cvxpy(cp.USER_LIMIT) is LQStatus.MAX_ITERATIONS
    assert status_from_cvxpy(None) is LQStatus.SOLVER_ERROR
    assert status_from_casadi({"success": True, "return_status": "solved"}) is LQStatus.OPTIMAL
    assert status_from_casadi({"success": True, "return_status": "solved inaccurate"}).value == (
        "inaccurate"
    )
    assert status_from_casadi(
        {"success": False, "return_status": "primal infeasible inaccurate"}
    ).value == ("infeasible")
    assert status_from_casadi({"success": False, "return_status": "Maximum iterations"}).value == (
        "max_iterations"
    )
    assert status_from_casadi({"success": False}) is LQStatus.SOLVER_ERROR


@pytest.mark.parametrize("name", ALL)
def test_solution_fields_for_every_backend(name):
    _require(name)
    p = descent_problem(
        np.ones((6, 2)), np.ones((5, 2)), np.broadcast_to(np.eye(2), (5, 2, 2)),
        np.broadcast_to(np.eye(2), (5, 2, 2)),
    )  # fmt: skip
    sol = solve_lq(p, solver=name)
    assert sol.solver == name and sol.status is LQStatus.OPTIMAL
    assert sol.z.shape == (6, 2) and sol.v.shape == (5, 2)
    assert sol.K.shape == (5, 2, 2) and sol.k.shape == (5, 2) and sol.P.shape == (6, 2, 2)
    assert sol.solve_time > 0 and sol.iterations >= 0 and sol.raw is not None
    np.testing.assert_allclose(sol.z[0], 0.0, atol=1e-9)
    assert sol.objective < 0  # the zero direction costs 0, so the optimum is below it


def test_setup_cache_keeps_the_most_recently_used_entries_per_thread():
    import threading

    from aippms_opt.solvers.cache import SetupCache

    cache = SetupCache(2)
    for k in "abc":
        cache.put(k, k.upper())
    assert cache.get("a") is None and len(cache) == 2  # the oldest was dropped
    assert cache.get("b") == "B"  # b is now the most recent, so c goes next
    cache.put("d", "D")
    assert cache.get("c") is None and cache.get("b") == "B"
    built = []
    value, hit = cache.get_or_build("e", lambda: built.append(1) or "E")
    assert (value, hit, built) == ("E", False, [1])
    assert cache.get_or_build("e", lambda: built.append(1) or "X") == ("E", True)
    keys = []
    worker = threading.Thread(target=lambda: keys.append(SetupCache.key(1)))
    worker.start()
    worker.join()
    assert keys[0] != SetupCache.key(1) and keys[0][1:] == (1,)


def test_status_vocabularies_share_words_and_read_as_strings():
    from aippms_opt.optim import PTOStatus

    assert PTOStatus.MAX_ITERATIONS == LQStatus.MAX_ITERATIONS == "max_iterations"
    assert PTOStatus("max_iters") is PTOStatus.MAX_ITERATIONS  # records written before
    assert f"{PTOStatus.CONVERGED}" == "converged" and f"{LQStatus.OPTIMAL}" == "optimal"
    assert json.dumps({"s": PTOStatus.STALLED}) == '{"s": "stalled"}'
    with pytest.raises(ValueError):
        PTOStatus("finished")
