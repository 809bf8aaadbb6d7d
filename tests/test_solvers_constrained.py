"""Constrained LQ problems (box, linear rows on controls and states, the norm ball) against
independent oracles; every backend is its own test id.

Oracles: a problem whose optimum and active set are known by construction (KKT conditions with
chosen multipliers, checked by a dense KKT solve); cvxpy + Clarabel at tight tolerance on a
formulation written here (dense, one variable vector), with the polygon built here from its
vertices; the polygon's conservatism in closed form.
"""

from __future__ import annotations

import cvxpy as cp
import numpy as np
import pytest

from aippms_opt.errors import CapabilityError, ProblemError
from aippms_opt.solvers import (
    LQProblem,
    LQSolveError,
    LQStatus,
    available_solvers,
    ball_as_polygon,
    capable_solvers,
    polygon_rows,
    solve_lq,
    solver_info,
)
from aippms_opt.solvers.registry import _REGISTRY

LINEAR = [n for n in _REGISTRY if _REGISTRY[n].linear]
SOC = [n for n in _REGISTRY if _REGISTRY[n].soc != "none"]
# Relative tolerance on z, v per backend (interior-point methods stop just inside active cones).
TOL = {"osqp": 1e-6, "clarabel": 2e-5, "cvxpy": 1e-5, "casadi": 1e-6, "piqp": 2e-5}


def _require(name: str) -> None:
    if name not in available_solvers():
        pytest.skip(f"{name} is not installed")


def _random(rng, T=8, n=3, m=2, p=2, r=2, kinds=("box", "linear", "soc")) -> LQProblem:
    L = rng.standard_normal((T, m, m))
    kw = {}
    if "box" in kinds:
        kw.update(v_min=np.full((T, m), -0.3), v_max=np.full((T, m), 0.3))
    if "linear" in kinds:
        kw.update(
            E=rng.standard_normal((T, p, m)),
            e=0.1 + 0.1 * rng.random((T, p)),
            F=rng.standard_normal((T + 1, r, n)),
            f=0.2 + rng.random((T + 1, r)),
        )
    if "soc" in kinds:
        kw.update(
            ball_center=0.1 * rng.standard_normal((T, m)),
            ball_radius=0.2 + 0.1 * rng.random(T),
        )
    return LQProblem(
        A=np.eye(n) + 0.1 * rng.standard_normal((T, n, n)),
        B=rng.standard_normal((T, n, m)),
        Q=np.broadcast_to(np.eye(n), (T + 1, n, n)),
        q=3 * rng.standard_normal((T + 1, n)),
        R=L @ np.swapaxes(L, 1, 2) + np.eye(m),
        r=rng.standard_normal((T, m)),
        z0=np.zeros(n),
        **kw,
    )


def _polygon_from_vertices(sides: int) -> tuple[np.ndarray, np.ndarray]:
    """Rows ``a_k' w <= b_k`` of the regular polygon through the points ``exp(2 pi i k / s)``,
    computed from consecutive vertices (independent of ``polygon_rows``)."""
    ang = 2 * np.pi * np.arange(sides + 1) / sides
    V = np.stack((np.cos(ang), np.sin(ang)), axis=1)
    edge = V[1:] - V[:-1]
    normal = np.stack((edge[:, 1], -edge[:, 0]), axis=1)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    return normal, np.einsum("ki,ki->k", normal, V[:-1])


def _reference(problem: LQProblem, polygon: int | None = None):
    """cvxpy + Clarabel at tight tolerance on a formulation written here."""
    T, n, m = problem.T, problem.n, problem.m
    z, v = cp.Variable((T + 1, n)), cp.Variable((T, m))
    cost = 0
    cons = [z[0] == problem.z0]
    for t in range(T + 1):
        cost += 0.5 * cp.quad_form(z[t], problem.Q[t]) + problem.q[t] @ z[t]
        if problem.F is not None:
            cons.append(problem.F[t] @ z[t] <= problem.f[t])
    for t in range(T):
        cost += 0.5 * cp.quad_form(v[t], problem.R[t]) + problem.r[t] @ v[t]
        cons.append(z[t + 1] == problem.A[t] @ z[t] + problem.B[t] @ v[t])
        if problem.has_bounds:
            lo, hi = problem.bounds()
            cons += [v[t] <= hi[t], v[t] >= lo[t]]
        if problem.E is not None:
            cons.append(problem.E[t] @ v[t] <= problem.e[t])
        if problem.has_ball:
            w = v[t] - problem.ball_center[t]
            if polygon is None:
                cons.append(cp.norm(w, 2) <= problem.ball_radius[t])
            else:
                a, b = _polygon_from_vertices(polygon)
                cons.append(a @ w <= b * problem.ball_radius[t])
    prob = cp.Problem(cp.Minimize(cost), cons)
    prob.solve(solver="CLARABEL", tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10)
    assert prob.status == "optimal"
    return z.value, v.value


def _err(sol, z, v) -> float:
    scale = max(1.0, float(np.abs(z).max()), float(np.abs(v).max()))
    return max(float(np.abs(sol.z - z).max()), float(np.abs(sol.v - v).max())) / scale


# --- the polygon -------------------------------------------------------------------------------
@pytest.mark.parametrize("sides", [3, 8, 16, 33])
def test_polygon_is_inscribed_and_conservative_by_one_minus_cos(sides):
    a, b = polygon_rows(sides)
    a_ref, b_ref = _polygon_from_vertices(sides)
    ang = 2 * np.pi * np.arange(sides) / sides
    vertices = np.stack((np.cos(ang), np.sin(ang)), axis=1)
    # every vertex lies on the unit circle and on the polygon (two rows tight, none violated)
    slack = b - vertices @ a.T
    assert slack.min() > -1e-12 and ((np.abs(slack) < 1e-12).sum(axis=1) == 2).all()
    # the same set as the one built from the vertices: each row of one is a row of the other
    match = np.abs(a @ a_ref.T - 1) < 1e-12
    assert match.sum() == sides and np.allclose(b, b_ref[np.argmax(match, axis=1)])
    # the largest disc inside has radius cos(pi / sides): a disc 1e-9 larger pokes out
    phi = np.linspace(0, 2 * np.pi, 2001)
    circle = np.stack((np.cos(phi), np.sin(phi)), axis=1)
    inner = np.cos(np.pi / sides)
    assert ((inner * circle) @ a.T <= b + 1e-12).all()
    assert (((inner + 1e-9) * a) @ a.T > b + 1e-10).any()
    assert 1 - inner == pytest.approx(1 - np.cos(np.pi / sides))
    assert 1 - polygon_rows(16)[1] == pytest.approx(0.0192147, abs=1e-7)


@pytest.mark.parametrize("sides", [2, 0, 2.5, True, "16"])
def test_ball_sides_must_be_an_integer_of_at_least_three(sides):
    with pytest.raises(ProblemError, match="ball_sides must be an integer >= 3"):
        polygon_rows(sides)


def test_ball_on_more_than_two_controls_has_no_polygon():
    rng = np.random.default_rng(1)
    p = _random(rng, n=3, m=3, kinds=("soc",))
    with pytest.raises(CapabilityError, match="use a backend that takes second-order cones"):
        ball_as_polygon(p)


@pytest.mark.parametrize("name", SOC)
def test_the_polygon_costs_at_most_one_minus_cos_of_the_radius(name):
    """A pull far out along a facet normal: native backends reach the circle, polygon backends
    the facet, at cos(pi / sides) of the radius (the documented worst case)."""
    _require(name)
    T, sides = 3, 16
    a, inner = polygon_rows(sides)
    eye = np.broadcast_to(np.eye(2), (T, 2, 2))
    p = LQProblem(
        A=eye, B=eye, Q=np.zeros((T + 1, 2, 2)), q=np.zeros((T + 1, 2)),
        R=eye, r=np.tile(-100 * a[3], (T, 1)),
        ball_center=np.zeros((T, 2)), ball_radius=np.full(T, 0.5),
    )  # fmt: skip
    sol = solve_lq(p, solver=name, ball_sides=sides)
    ratio = np.linalg.norm(sol.v, axis=1) / 0.5
    expected = inner if solver_info(name).soc == "polygon" else 1.0
    assert np.allclose(ratio, expected, atol=1e-6)
    assert np.allclose(sol.v / np.linalg.norm(sol.v, axis=1, keepdims=True), a[3], atol=1e-6)


# --- known optimum and active set --------------------------------------------------------------
def _known_optimum(rng, T=6, n=3, m=2, p=2, r=2):
    """A problem built around (z*, v*) with chosen active rows and multipliers: by the KKT
    conditions (sufficient for a strictly convex QP) (z*, v*) is its unique optimum."""
    A = np.eye(n) + 0.2 * rng.standard_normal((T, n, n))
    B = rng.standard_normal((T, n, m))
    v = rng.uniform(-0.2, 0.2, (T, m))
    z = np.zeros((T + 1, n))
    for t in range(T):
        z[t + 1] = A[t] @ z[t] + B[t] @ v[t]
    E, F = rng.standard_normal((T, p, m)), rng.standard_normal((T + 1, r, n))
    # at most one active row per stage and kind, so the active rows are linearly independent
    act_e = np.zeros((T, p), dtype=bool)
    act_e[np.arange(T), rng.integers(0, p, T)] = rng.random(T) < 0.6
    act_e[1] = False  # t = 1 has the active box bound instead
    act_f = np.zeros((T + 1, r), dtype=bool)
    act_f[np.arange(T + 1), rng.integers(0, r, T + 1)] = rng.random(T + 1) < 0.6
    act_f[0] = False  # rows on the fixed z_0 carry no information
    e = np.einsum("tij,tj->ti", E, v) + np.where(act_e, 0.0, rng.uniform(0.1, 1, (T, p)))
    f = np.einsum("tij,tj->ti", F, z) + np.where(act_f, 0.0, rng.uniform(0.1, 1, (T + 1, r)))
    f[0] = np.maximum(f[0], 0.1)
    # box: active at the upper bound of control 0 at t = 1, else slack
    hi = np.full((T, m), np.inf)
    hi[1, 0] = v[1, 0]
    act_box = np.isfinite(hi)
    lam_e = np.where(act_e, rng.uniform(0.5, 2, (T, p)), 0.0)
    lam_f = np.where(act_f, rng.uniform(0.5, 2, (T + 1, r)), 0.0)
    lam_box = np.where(act_box, 1.3, 0.0)
    y = rng.standard_normal((T + 1, n))  # multipliers of z_{t} - A z_{t-1} - B v_{t-1} = 0
    Qm = np.broadcast_to(np.eye(n), (T + 1, n, n))
    L = rng.standard_normal((T, m, m))
    Rm = L @ np.swapaxes(L, 1, 2) + np.eye(m)
    # stationarity: Q z + q + y_t - A_t' y_{t+1} + F' lam_f = 0;  R v + r - B' y_{t+1} + ... = 0
    q = -(np.einsum("tij,tj->ti", Qm, z) + y + np.einsum("tji,tj->ti", F, lam_f))
    q[:-1] += np.einsum("tji,tj->ti", A, y[1:])
    r_ = -(np.einsum("tij,tj->ti", Rm, v) + np.einsum("tji,tj->ti", E, lam_e) + lam_box)
    r_ += np.einsum("tji,tj->ti", B, y[1:])
    prob = LQProblem(A, B, Qm, q, Rm, r_, np.zeros(n), v_max=hi, E=E, e=e, F=F, f=f)
    chosen = np.concatenate((lam_e[act_e], lam_f[act_f], lam_box[act_box]))
    return prob, z, v, (act_e, act_f, act_box), chosen


def _dense_kkt(problem: LQProblem, active) -> tuple[np.ndarray, np.ndarray]:
    """Solve the equality-constrained QP with the active rows as equalities (dense)."""
    T, n, m = problem.T, problem.n, problem.m
    nz, N = (T + 1) * n, (T + 1) * n + T * m
    H = np.zeros((N, N))
    for t in range(T + 1):
        H[t * n : (t + 1) * n, t * n : (t + 1) * n] = problem.Q[t]
    for t in range(T):
        H[nz + t * m : nz + (t + 1) * m, nz + t * m : nz + (t + 1) * m] = problem.R[t]
    c = np.concatenate((problem.q.ravel(), problem.r.ravel()))
    rows, rhs = [], []
    for i in range(n):
        row = np.zeros(N)
        row[i] = 1.0
        rows.append(row)
        rhs.append(problem.z0[i])
    for t in range(T):
        for i in range(n):
            row = np.zeros(N)
            row[(t + 1) * n + i] = 1.0
            row[t * n : (t + 1) * n] = -problem.A[t, i]
            row[nz + t * m : nz + (t + 1) * m] = -problem.B[t, i]
            rows.append(row)
            rhs.append(0.0)
    act_e, act_f, act_box = active
    for t, i in zip(*np.nonzero(act_e), strict=True):
        row = np.zeros(N)
        row[nz + t * m : nz + (t + 1) * m] = problem.E[t, i]
        rows.append(row)
        rhs.append(problem.e[t, i])
    for t, i in zip(*np.nonzero(act_f), strict=True):
        row = np.zeros(N)
        row[t * n : (t + 1) * n] = problem.F[t, i]
        rows.append(row)
        rhs.append(problem.f[t, i])
    for t, k in zip(*np.nonzero(act_box), strict=True):
        row = np.zeros(N)
        row[nz + t * m + k] = 1.0
        rows.append(row)
        rhs.append(problem.v_max[t, k])
    C = np.array(rows)
    K = np.block([[H, C.T], [C, np.zeros((len(rows), len(rows)))]])
    sol = np.linalg.solve(K, np.concatenate((-c, rhs)))
    x, mult = sol[:N], sol[N:]
    return x[:nz].reshape(T + 1, n), x[nz:].reshape(T, m), mult


@pytest.mark.parametrize("name", LINEAR)
@pytest.mark.parametrize("seed", [0, 1])
def test_known_active_set_matches_the_dense_kkt_solve(name, seed):
    _require(name)
    prob, z_star, v_star, active, chosen = _known_optimum(np.random.default_rng(seed))
    z_kkt, v_kkt, mult = _dense_kkt(prob, active)
    assert np.abs(z_kkt - z_star).max() < 1e-9 and np.abs(v_kkt - v_star).max() < 1e-9
    n_dyn = (prob.T + 1) * prob.n
    assert chosen.size >= 3 and np.allclose(mult[n_dyn:], chosen)  # the multipliers we chose
    sol = solve_lq(prob, solver=name)
    assert _err(sol, z_star, v_star) < TOL[name]
    assert prob.max_violation(sol.z, sol.v) < 1e-6


# --- cvxpy reference on random instances ---------------------------------------------------------
KINDS = [("box",), ("linear",), ("soc",), ("box", "linear", "soc")]


@pytest.mark.parametrize("name", SOC)
@pytest.mark.parametrize("kinds", KINDS, ids=["+".join(k) for k in KINDS])
def test_random_constrained_instances_match_the_cvxpy_reference(name, kinds):
    _require(name)
    rng = np.random.default_rng(7 + len(kinds))
    prob = _random(rng, kinds=kinds)
    polygon = 16 if solver_info(name).soc == "polygon" else None
    z_ref, v_ref = _reference(prob, polygon)
    sol = solve_lq(prob, solver=name)
    assert sol.ok and _err(sol, z_ref, v_ref) < TOL[name], (name, _err(sol, z_ref, v_ref))
    assert prob.max_violation(sol.z, sol.v) < 1e-6
    assert sol.objective == pytest.approx(prob.objective(z_ref, v_ref), rel=1e-5, abs=1e-7)
    # the reference is really constrained: the unconstrained optimum violates the constraints
    free = LQProblem(prob.A, prob.B, prob.Q, prob.q, prob.R, prob.r, prob.z0)
    free_sol = solve_lq(free)
    assert prob.max_violation(free_sol.z, free_sol.v) > 1e-2


@pytest.mark.parametrize("sides", [8, 32])
def test_ball_sides_reaches_the_polygon_backends(sides):
    _require("osqp")
    prob = _random(np.random.default_rng(3), kinds=("soc",))
    z_ref, v_ref = _reference(prob, sides)
    sol = solve_lq(prob, solver="osqp", ball_sides=sides)
    assert _err(sol, z_ref, v_ref) < 1e-6


# --- refusals and infeasibility ----------------------------------------------------------------
@pytest.mark.parametrize("kinds", KINDS, ids=["+".join(k) for k in KINDS])
def test_riccati_refuses_constraints_naming_the_backends_that_take_them(kinds):
    prob = _random(np.random.default_rng(0), kinds=kinds)
    capable = capable_solvers(kinds)
    assert "riccati" not in capable and "osqp" in capable and "clarabel" in capable
    with pytest.raises(CapabilityError, match=f"use one of {', '.join(capable)}") as info:
        solve_lq(prob, solver="riccati")
    words = {"box": "v_min/v_max", "linear": "linear rows", "soc": "norm ball"}
    assert all(words[k] in str(info.value) for k in kinds)


def test_a_user_backend_without_soc_is_refused_a_ball(monkeypatch):
    from aippms_opt.solvers import register_solver
    from aippms_opt.solvers import riccati as ric

    monkeypatch.setattr("aippms_opt.solvers.registry._REGISTRY", dict(_REGISTRY))
    register_solver("lin_only", ric, bounds=True, linear=True)
    with pytest.raises(CapabilityError, match="cannot take a norm ball"):
        solve_lq(_random(np.random.default_rng(0), kinds=("soc",)), solver="lin_only")
    with pytest.raises(ProblemError, match="needs linear=True"):
        register_solver("bad", ric, soc="polygon")


@pytest.mark.parametrize("name", LINEAR)
def test_infeasible_rows_give_an_infeasible_status_never_a_direction(name):
    _require(name)
    T = 4
    eye = np.broadcast_to(np.eye(2), (T, 2, 2))
    E = np.broadcast_to(np.array([[1.0, 0.0], [-1.0, 0.0]]), (T, 2, 2))
    e = np.tile([-1.0, -1.0], (T, 1))  # v_0 <= -1 and v_0 >= 1
    prob = LQProblem(eye, eye, np.broadcast_to(np.eye(2), (T + 1, 2, 2)), np.zeros((T + 1, 2)),
                     eye, np.zeros((T, 2)), E=E, e=e)  # fmt: skip
    sol = solve_lq(prob, solver=name, raise_on_failure=False)
    assert not sol.ok and sol.status in (LQStatus.INFEASIBLE, LQStatus.SOLVER_ERROR)
    assert np.isnan(sol.v).all() and np.isnan(sol.objective)
    with pytest.raises(LQSolveError) as info:
        solve_lq(prob, solver=name)
    if sol.status is LQStatus.INFEASIBLE:  # no advice to raise max_iter for a certificate
        assert "the constraints admit no solution" in str(info.value)
        assert "max_iter" not in str(info.value)


def test_constraint_fields_are_checked_when_built():
    rng = np.random.default_rng(0)
    p = _random(rng, T=4, kinds=())
    base = dict(A=p.A, B=p.B, Q=p.Q, q=p.q, R=p.R, r=p.r)
    with pytest.raises(ProblemError, match="E and LQProblem.e come together"):
        LQProblem(**base, E=np.zeros((4, 1, 2)))
    with pytest.raises(ProblemError, match=r"LQProblem.e has shape \(4, 2\); expected \(4, 1\)"):
        LQProblem(**base, E=np.zeros((4, 1, 2)), e=np.zeros((4, 2)))
    with pytest.raises(ProblemError, match=r"LQProblem.F has shape"):
        LQProblem(**base, F=np.zeros((4, 1, 3)), f=np.zeros((4, 1)))
    with pytest.raises(ProblemError, match="ball_radius\\[2\\] = -0.1 is negative"):
        LQProblem(**base, ball_center=np.zeros((4, 2)), ball_radius=[1, 1, -0.1, 1])
    with pytest.raises(ProblemError, match="ball_center and LQProblem.ball_radius"):
        LQProblem(**base, ball_radius=np.ones(4))
    with pytest.raises(ProblemError, match="non-finite entry"):
        LQProblem(**base, E=np.zeros((4, 1, 2)), e=np.full((4, 1), np.inf))
    # a string or a ragged list is named as a ProblemError, not numpy's bare ValueError
    with pytest.raises(ProblemError, match="LQProblem.E must be a real array"):
        LQProblem(**base, E="abc", e=np.zeros((4, 1)))
    with pytest.raises(ProblemError, match="LQProblem.F must be a real array"):
        LQProblem(**base, F=[[[1.0, 0.0]], [[1.0]]], f=np.zeros((5, 1)))
    full = _random(rng, T=4)
    assert full.constraint_kinds == {"box", "linear", "soc"} and full.has_constraints
    assert not p.has_constraints and p.constraint_kinds == frozenset()


@pytest.mark.parametrize("kinds", KINDS, ids=["+".join(k) for k in KINDS])
def test_casadi_hpipm_plugin_in_the_stage_wise_layout_matches_the_reference(kinds):
    import casadi as ca

    if not ca.has_conic("hpipm"):
        pytest.skip("this CasADi has no HPIPM plugin")
    prob = _random(np.random.default_rng(11 + len(kinds)), kinds=kinds)
    z_ref, v_ref = _reference(prob, 16 if prob.has_ball else None)
    sol = solve_lq(prob, solver="casadi", plugin="hpipm")
    assert sol.ok and _err(sol, z_ref, v_ref) < 1e-5  # HPIPM's residual tolerance is 1e-6
    assert prob.max_violation(sol.z, sol.v) < 1e-6
