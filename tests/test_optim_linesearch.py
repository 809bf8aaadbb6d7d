"""The fast line-search trials give the reference path's iterates exactly.

Oracle: the reference evaluator (``Dynamics.project`` on the candidate arrays, then
``Objective.term_values_below``), run through the same ``optimize`` with
``PTOSettings(fast_line_search=False)``. Compared: projected arrays bit for bit, every early
rejection against the reference decision, and whole runs (accepted steps, trial counts, values,
directional derivatives, final x/u) on GP-PTO-shaped problems, down to a full planner episode.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from _problems import gp_problem as _gp_problem
from threadpoolctl import threadpool_info

from aippms_opt.errors import ProblemError
from aippms_opt.optim import (
    BoundaryTerm,
    CallableTerm,
    ControlTerm,
    GoalTerm,
    PTOSettings,
    SingleIntegrator,
    Unicycle,
    descent_direction,
    optimize,
)
from aippms_opt.optim.linesearch import PlanarTrial, ReferenceTrial, make_trial
from aippms_opt.optim.pto import single_threaded_blas
from aippms_opt.solvers import available_solvers


def _assert_same_run(a, b):
    assert a.status == b.status and a.iterations == b.iterations
    assert a.best_iteration == b.best_iteration and a.value == b.value
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.u, b.u)
    for ra, rb in zip(a.history, b.history, strict=True):
        assert (ra.step, ra.accepted, ra.n_evals, ra.value) == (
            rb.step,
            rb.accepted,
            rb.n_evals,
            rb.value,
        )
        assert ra.terms == rb.terms and ra.perturbed == rb.perturbed
        np.testing.assert_array_equal(ra.directional_derivative, rb.directional_derivative)


def _run_both(dyn, J, x0, u0, **settings):
    fast = optimize(dyn, J, x0, u0, PTOSettings(fast_line_search=True, **settings))
    ref = optimize(dyn, J, x0, u0, PTOSettings(fast_line_search=False, **settings))
    return fast, ref


# ------------------------------------------------------------------------------- whole runs


@pytest.mark.parametrize(
    "T, n_obs, seed, line_search",
    [
        (21, 0, 0, "halving"),
        (21, 10, 1, "halving"),
        (51, 10, 2, "halving"),
        (91, 10, 0, "halving"),
        (51, 5, 3, "expand"),
        (51, 5, 4, "warm"),
    ],
)
def test_fast_search_gives_the_reference_iterates(T, n_obs, seed, line_search):
    dyn, J, x0, u0 = _gp_problem(T, n_obs, seed)
    fast, ref = _run_both(dyn, J, x0, u0, line_search=line_search)
    _assert_same_run(fast, ref)
    assert fast.iterations >= 10 and fast.value < fast.history[0].value  # a real run


@pytest.mark.parametrize("T", [21, 51, 91])
@pytest.mark.parametrize("line_search", ["halving", "expand", "warm"])
def test_fast_search_gives_the_reference_iterates_grid(T, line_search):
    for seed, n_obs in ((1, 0), (2, 10)):  # near the corner, and from the middle with data
        mid = np.random.default_rng(seed).uniform(0.2, 0.8, size=2) if seed == 2 else None
        dyn, J, x0, u0 = _gp_problem(T, n_obs, seed, x0=mid)
        _assert_same_run(*_run_both(dyn, J, x0, u0, line_search=line_search))


@pytest.mark.parametrize("solver", [s for s in ("clarabel", "osqp") if s in available_solvers()])
def test_fast_search_with_another_lq_backend(solver):
    # iterative backends return z_0 ~ 0 (not exactly): the prefix tolerance then matters
    dyn, J, x0, u0 = _gp_problem(31, 5, 1)
    _assert_same_run(*_run_both(dyn, J, x0, u0, solver=solver, max_iters=15))


def test_fast_search_with_perturbation_and_no_boundary_term():
    dyn, J, x0, u0 = _gp_problem(31, 4, 5)

    def drill_once(it, x, u, objective):
        if it != 4:
            return None
        u2 = u[:-3]
        var = objective["variance"].with_drills((3, 9, 20))
        return dyn.rollout(x0, u2), u2, objective.replace("variance", var)

    settings = {"max_iters": 20}
    fast = optimize(dyn, J, x0, u0, PTOSettings(**settings), perturb=drill_once)
    ref = optimize(
        dyn, J, x0, u0, PTOSettings(fast_line_search=False, **settings), perturb=drill_once
    )
    _assert_same_run(fast, ref)
    assert fast.history[4].perturbed
    no_box = J.replace("boundary", CallableTerm(lambda x, u: 0.0, name="boundary"))
    _assert_same_run(*_run_both(dyn, no_box, x0, u0, max_iters=15))


def test_gp_pto_episode_is_unchanged(monkeypatch):
    from aippms_opt.planners.gp_pto import GPPTOPlanner, GPPTOSettings
    from aippms_opt.problems import RoverProblem
    from aippms_opt.simulate import run_episode

    problem = RoverProblem(budget=30.0, sigma_s=0.5, seed=1)
    fast = run_episode(problem, GPPTOPlanner(), evaluate=False)
    orig = GPPTOSettings.pto
    monkeypatch.setattr(
        GPPTOSettings,
        "pto",
        lambda self, *a, **k: dataclasses.replace(orig(self, *a, **k), fast_line_search=False),
    )
    ref = run_episode(problem, GPPTOPlanner(), evaluate=False)
    np.testing.assert_array_equal(fast.trajectory, ref.trajectory)
    assert fast.drills == ref.drills and len(fast.plan_times) == len(ref.plan_times) > 5
    assert [o.value for o in fast.observations] == [o.value for o in ref.observations]


# ------------------------------------------------------------------------------- single trials


def _direction(T, seed, max_speed=0.1, h=1.0):
    """A GP-PTO descent direction at a random feasible plan (z_0 = 0, Riccati gains)."""
    dyn = SingleIntegrator(h=h, max_speed=max_speed)
    _, J, x0, _ = _gp_problem(T, 6, seed, x0=np.random.default_rng(seed).uniform(0.05, 0.95, 2))
    u = np.random.default_rng(seed + 100).normal(scale=0.03, size=(T, 2))
    x = dyn.rollout(x0, u)
    u = dyn.clamp_control(u)
    _, gx, gu = J.term_values_and_gradient(x, u)
    sol = descent_direction(dyn, x, u, gx, gu)
    return (
        dyn,
        J,
        x0,
        x,
        u,
        sol.z,
        sol.v,
        sol.K,
        J.value(x, u),
        float(np.vdot(gx, sol.z) + np.vdot(gu, sol.v)),
    )


@pytest.mark.parametrize(
    "T, seed, max_speed, h",
    [(25, 0, 0.1, 1.0), (60, 1, 0.1, 1.0), (40, 2, None, 1.0), (30, 3, 0.05, 0.5)],
)
def test_trials_match_the_reference_projection_bit_for_bit(T, seed, max_speed, h):
    dyn, J, x0, x, u, z, v, K, Jx, dd = _direction(T, seed, max_speed, h)
    fast = make_trial(dyn, J, x0, x, u, z, v, K)
    ref = ReferenceTrial(dyn, x0, x, u, z, v, K)
    assert isinstance(fast, PlanarTrial)
    kinds = set()
    for k in range(51):
        g = 100.0 * 0.5**k
        limit = Jx + 1e-6 * g * dd
        got, want = fast(g, limit), ref(g, limit)
        if got is None:  # rejected early: the reference must reject it too
            assert J.term_values_below(want[0], want[1], limit) is None
            kinds.add("early")
            continue
        np.testing.assert_array_equal(got[0], want[0])
        np.testing.assert_array_equal(got[1], want[1])
        clamped = np.linalg.norm(got[1], axis=1) >= (max_speed or np.inf) * (1 - 1e-12)
        kinds.add("clamped" if clamped.any() else "free")
    # the cases exercise the clamp, the open-loop prefix and (with a box in reach) early rejection
    assert "clamped" in kinds or max_speed is None
    assert "free" in kinds or "clamped" in kinds


def test_trials_match_with_general_gains_and_inconsistent_candidates():
    # the rover's Riccati gains are multiples of I; full gains and a direction that does not
    # satisfy the dynamics exercise every product of the feedback and the tolerance test
    rng = np.random.default_rng(7)
    dyn = SingleIntegrator()
    T = 40
    x0 = np.array([0.4, 0.6])
    u = dyn.clamp_control(rng.normal(scale=0.03, size=(T, 2)))
    x = dyn.rollout(x0, u)
    z, v = rng.normal(scale=0.2, size=(T + 1, 2)), rng.normal(scale=0.2, size=(T, 2))
    z[0] = 0.0
    K = rng.normal(scale=0.4, size=(T, 2, 2))
    fast = PlanarTrial(dyn, BoundaryTerm() + GoalTerm((1, 1)), x0, x, u, z, v, K)
    ref = ReferenceTrial(dyn, x0, x, u, z, v, K)
    for g in 2.0 ** -np.arange(0, 30, 3):
        got, want = fast(g, np.inf), ref(g, np.inf)
        np.testing.assert_array_equal(got[0], want[0])
        np.testing.assert_array_equal(got[1], want[1])


def test_the_clamp_rounds_like_the_reference():
    # cap / s2**0.5 (libm pow) and cap / sqrt(s2) differ in the last bit for ~0.1% of inputs;
    # the fast trial must round like SingleIntegrator.project does
    rng = np.random.default_rng(0)
    while True:
        mu0 = rng.uniform(0.05, 0.2, size=2)
        s2 = float(mu0 @ mu0)
        if s2 > 0.01 and 0.1 / s2**0.5 != 0.1 / np.sqrt(s2):
            break
    dyn = SingleIntegrator()
    u = np.vstack([mu0, np.zeros((4, 2))])  # the current controls, clamped by the projection
    x0 = np.array([0.5, 0.5])
    x, z, v, K = dyn.rollout(x0, u), np.zeros((6, 2)), np.zeros((5, 2)), -0.5 * np.ones((5, 2, 2))
    got = PlanarTrial(dyn, GoalTerm((1, 1)) + ControlTerm(), x0, x, u, z, v, K)(1.0, np.inf)
    want = ReferenceTrial(dyn, x0, x, u, z, v, K)(1.0, np.inf)
    np.testing.assert_array_equal(got[1], want[1])
    np.testing.assert_array_equal(got[0], want[0])


def test_long_open_loop_prefixes_match():
    # a feasible candidate (z_{t+1} = z_t + h v_t) is open loop until mu_t exceeds the speed limit
    dyn = SingleIntegrator()
    T, x0 = 40, np.array([0.2, 0.3])
    u, v = np.full((T, 2), 0.01), np.full((T, 2), 0.001)
    v[25] = (0.5, 0.0)  # mu_25 = u_25 + g v_25 is clamped once g > ~0.2
    x = dyn.rollout(x0, u)
    z = np.vstack([np.zeros(2), np.cumsum(v, axis=0)])
    K = np.broadcast_to(-0.6 * np.eye(2), (T, 2, 2)).copy()
    J = BoundaryTerm() + GoalTerm((1, 1)) + ControlTerm()
    fast, ref = PlanarTrial(dyn, J, x0, x, u, z, v, K), ReferenceTrial(dyn, x0, x, u, z, v, K)
    for g, t0 in ((1e-3, T), (1.0, 25), (50.0, 25)):
        got, want = fast(g, np.inf), ref(g, np.inf)
        np.testing.assert_array_equal(got[0], want[0])
        np.testing.assert_array_equal(got[1], want[1])
        mu = u + g * v
        assert np.array_equal(got[1][:t0], mu[:t0])  # open loop up to t0, feedback from there
        assert t0 == T or not np.array_equal(got[1][t0], mu[t0])
    # x + 50 z leaves the box during the open loop: rejected early, as by the reference
    limit = J.value(x, u)
    assert fast(50.0, limit) is None
    assert J.term_values_below(*ref(50.0, limit), limit) is None


def test_trial_with_a_nonzero_first_direction_uses_the_prefix_tolerance():
    # other backends return z_0 ~ 1e-16 instead of 0: then the tolerance decides the prefix
    dyn, J, x0, x, u, z, v, K, Jx, dd = _direction(20, 4)
    z = z.copy()
    for z00 in (1e-15, 1e-3):
        z[0] = (z00, -z00)
        fast, ref = PlanarTrial(dyn, J, x0, x, u, z, v, K), ReferenceTrial(dyn, x0, x, u, z, v, K)
        for g in (1e-6, 1e-3, 1.0):
            got, want = fast(g, np.inf), ref(g, np.inf)
            np.testing.assert_array_equal(got[0], want[0])
            np.testing.assert_array_equal(got[1], want[1])
    # just inside and just outside the tolerance 1e-12 (1 + max |x + g z|)
    z, v = np.zeros_like(z), np.zeros_like(v)
    tol = 1e-12 * (1.0 + np.abs(x).max())
    for d, inside in ((0.9 * tol, True), (1.1 * tol, False)):
        z[0] = (d, -d)
        got = PlanarTrial(dyn, J, x0, x, u, z, v, K)(1.0, np.inf)
        want = ReferenceTrial(dyn, x0, x, u, z, v, K)(1.0, np.inf)
        np.testing.assert_array_equal(got[0], want[0])
        np.testing.assert_array_equal(got[1], want[1])
        assert np.array_equal(got[1][0], u[0]) == inside  # open loop, or feedback from t = 0


def test_early_rejection_needs_a_plain_boundary_term_and_nonnegative_terms():
    dyn, J, x0, x, u, z, v, K, Jx, dd = _direction(30, 5)
    trial = PlanarTrial(dyn, J, x0, x, u, z, v, K)
    assert trial.box == (0.0, 1.0, 1e5)
    assert trial(100.0, Jx) is None  # a step of 100 leaves the unit box at once
    assert trial(100.0, np.inf) is not None  # nothing is rejected below an infinite limit
    negative = CallableTerm(lambda x, u: 0.0, name="neg")
    negative.lower_bound = -1.0
    weighted = J.replace("boundary", 2.0 * BoundaryTerm())
    for obj in (J + negative, weighted):
        assert PlanarTrial(dyn, obj, x0, x, u, z, v, K).box is None
        assert PlanarTrial(dyn, obj, x0, x, u, z, v, K)(100.0, Jx) is not None


def test_the_fast_trial_is_used_only_where_it_is_exact():
    dyn, J, x0, x, u, z, v, K, *_ = _direction(10, 6)

    class Custom(SingleIntegrator):
        def project(self, x0, alpha, mu, K):  # a model of its own: must not be bypassed
            return super().project(x0, alpha, mu, K)

    assert isinstance(make_trial(dyn, J, x0, x, u, z, v, K), PlanarTrial)
    assert isinstance(make_trial(dyn, J, x0, x, u, z, v, K, fast=False), ReferenceTrial)
    assert isinstance(make_trial(Custom(), J, x0, x, u, z, v, K), ReferenceTrial)
    dyn3 = SingleIntegrator(dim=3)
    x3, u3 = np.zeros((11, 3)), np.zeros((10, 3))
    assert isinstance(make_trial(dyn3, J, np.zeros(3), x3, u3, x3, u3, K), ReferenceTrial)
    uni = Unicycle()
    assert isinstance(make_trial(uni, J, np.zeros(3), x3, u, x3, u, K), ReferenceTrial)


def test_fast_line_search_setting_is_validated():
    with pytest.raises(ProblemError, match="fast_line_search"):
        PTOSettings(fast_line_search="yes")
    assert PTOSettings().fast_line_search is True


def test_single_threaded_blas_limits_and_nests():
    def threads():
        return {lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"}

    before = threads()
    with single_threaded_blas():
        assert threads() == {1}
        with single_threaded_blas():
            assert threads() == {1}
        assert threads() == {1}
    assert threads() == before
