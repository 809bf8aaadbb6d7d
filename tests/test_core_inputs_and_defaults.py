"""Contracts of the core (belief, terms, dynamics, sensing, solvers): inputs and paper defaults.

The first part guards one defect per test (named in it): lower bounds of indefinite weights,
weighted terms with drills, copied inputs, our exceptions on bad input, DrillProblem as a value.
The last part pins the paper's defaults (docs/method.md §3) and planner invariants (the budget
horizon, the belief left untouched).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from aippms_opt.errors import ProblemError
from aippms_opt.gp import GPBelief, SquaredExponential
from aippms_opt.optim import (
    BoundaryTerm,
    CallableTerm,
    CasadiDynamics,
    ControlTerm,
    DoubleIntegrator,
    ExpectedImprovementTerm,
    GoalTerm,
    GPVarianceTerm,
    Objective,
    PTOSettings,
    SingleIntegrator,
    Unicycle,
    WeightedTerm,
    optimize,
)
from aippms_opt.sensing import DrillProblem, propose_drill, select_drills
from aippms_opt.solvers import descent_problem

GRID = np.stack(np.meshgrid(np.linspace(0, 1, 6), np.linspace(0, 1, 6), indexing="ij"), -1).reshape(
    -1, 2
)


def _trajectory(T: int = 8) -> tuple[np.ndarray, np.ndarray]:
    u = np.tile([0.06, 0.05], (T, 1))
    x = np.vstack([[0.1, 0.1], 0.1 + np.cumsum(u, axis=0)])
    return x, u


def _belief() -> GPBelief:
    b = GPBelief()
    b.add_many([[0.3, 0.6], [0.7, 0.2]], [0.4, 0.1], [0.25, 1e-9])
    return b


# ------------------------------------------------------------------ early rejection (lower bounds)


def test_term_values_below_is_exact_with_an_indefinite_weight():
    # An indefinite R or Q_f has no lower bound; claiming 0 made the line search's early rejection
    # refuse a candidate whose total is below the limit.
    x, u = np.zeros((3, 2)), np.ones((2, 2))
    J = Objective([GoalTerm((0.1, 0.0), Q_f=1.0), ControlTerm(R=-1.0)])
    total = J.value(x, u)
    assert total == pytest.approx(0.01 - 2.0)
    assert J.term_values_below(x, u, 0.0) == pytest.approx(J.term_values(x, u))
    assert J.term_values_below(x, u, total - 1e-9) is None
    assert ControlTerm(R=-1.0).lower_bound == -math.inf
    assert GoalTerm((1, 1), Q_f=np.diag([1.0, -1.0])).lower_bound == -math.inf
    # positive semidefinite weights keep the cheap bound 0
    assert GoalTerm((1, 1)).lower_bound == 0.0 and ControlTerm().lower_bound == 0.0
    assert GoalTerm((1, 1), Q_f=np.diag([1.0, 0.0])).lower_bound == 0.0


# ------------------------------------------------------------------ weighted terms


def test_weighted_with_drills_keeps_the_weight():
    x, u = _trajectory()
    base = GPVarianceTerm(_belief(), GRID, noise_var=0.5)
    weighted = 2.0 * base
    drilled = weighted.with_drills((4,))
    assert isinstance(drilled, WeightedTerm) and drilled.name == "variance"
    assert drilled.drills == (4,)  # attributes still reach the inner term
    assert drilled.value(x, u) == pytest.approx(2.0 * base.with_drills((4,)).value(x, u))
    # the planner's swap of the drill set keeps the objective it is comparing against
    J = weighted + GoalTerm((1, 1))
    J2 = J.replace("variance", J["variance"].with_drills((4,)))
    expected = 2.0 * base.with_drills((4,)).value(x, u) + GoalTerm((1, 1)).value(x, u)
    assert J2.value(x, u) == pytest.approx(expected)


# ------------------------------------------------------------------ inputs are copied


def test_terms_do_not_alias_the_callers_arrays():
    x, u = _trajectory()
    goal, Qf, R = np.array([1.0, 1.0]), 1000.0 * np.eye(2), 0.1 * np.eye(2)
    g, c = GoalTerm(goal, Q_f=Qf), ControlTerm(R=R)
    g_ref, c_ref = GoalTerm((1, 1)).value(x, u), ControlTerm().value(x, u)
    goal[:] = 0.0
    Qf[:] = 0.0
    R[:] = 5.0
    assert g.value(x, u) == pytest.approx(g_ref) and c.value(x, u) == pytest.approx(c_ref)

    noise = np.full(len(x) - 1, 0.25)
    v = GPVarianceTerm(_belief(), GRID, noise_var=noise)
    v_ref = GPVarianceTerm(_belief(), GRID, noise_var=0.25).value(x, u)
    noise[:] = 4.0  # changed before the first evaluation: must not reach the term
    assert v.value(x, u) == pytest.approx(v_ref)

    query = GRID.copy()
    ei = ExpectedImprovementTerm(_belief(), query, noise_var=0.25)
    ei_ref = ExpectedImprovementTerm(_belief(), GRID, noise_var=0.25).value(x, u)
    query += 0.3  # the precomputed posterior and the per-call kernels must stay consistent
    assert ei.value(x, u) == pytest.approx(ei_ref)


# ------------------------------------------------------------------ our exceptions, not numpy's


def _bel_term(**kw):
    return GPVarianceTerm(GPBelief(), GRID, **{"noise_var": 0.25, **kw})


def _ei(**kw):
    return ExpectedImprovementTerm(GPBelief(), GRID, **{"noise_var": 0.25, "y_min": 0.0, **kw})


def _problem():
    return DrillProblem(np.array([[0.1, 0.1], [0.2, 0.2], [0.3, 0.3]]), GRID, 0.25, budget=6.0)


X3, U2 = np.zeros((3, 2)), np.zeros((2, 2))
X3_1D, U2_1D = np.zeros((3, 1)), np.zeros((2, 1))


@pytest.mark.parametrize(
    ("build", "match"),
    [
        (lambda: SingleIntegrator(dim="a"), "dim"),
        (lambda: SingleIntegrator(dim=None), "dim"),
        (lambda: SingleIntegrator(h="x"), "h"),
        (lambda: DoubleIntegrator(dim="a"), "dim"),
        (lambda: Unicycle(max_speed="fast"), "max_speed"),
        (lambda: CasadiDynamics(lambda x, u: x + u, n="two", m=2), "n must"),
        (lambda: SingleIntegrator().rollout("ab", np.zeros((2, 2))), "x0"),
        (lambda: optimize(SingleIntegrator(), GoalTerm((1, 1)), "ab", U2), "x0"),
        (lambda: GoalTerm("ab"), "goal"),
        (lambda: GoalTerm((1, 1), Q_f="a"), "Q_f"),
        (lambda: GoalTerm((1, 1), dims="ab"), "dims"),
        (lambda: GoalTerm((1, 1)).value(X3_1D, U2_1D), "dims"),
        (lambda: GoalTerm((1, 1)).gradient(X3_1D, U2_1D), "dims"),
        (lambda: BoundaryTerm(lo="a"), "lo"),
        (lambda: BoundaryTerm().value(X3_1D, U2_1D), "dims"),
        (lambda: ControlTerm(R="a"), "R"),
        (lambda: ControlTerm(R=math.nan), "R"),
        (lambda: ControlTerm(R=np.ones((2, 2, 2))), "R"),
        (lambda: ControlTerm(h="a"), "h"),
        (lambda: WeightedTerm(GoalTerm((1, 1)), "a"), "weight"),
        (lambda: CallableTerm(lambda x, u: 0.0, fd_step="a"), "fd_step"),
        (lambda: _bel_term(noise_var="x"), "noise_var"),
        (lambda: _bel_term(q="x"), "q"),
        (lambda: _bel_term(drill_var="x"), "drill_var"),
        (lambda: _bel_term(drills=["a"]), "drills"),
        (lambda: _bel_term(drills=5), "drills"),
        (lambda: _bel_term().value(X3_1D, U2_1D), "dims"),
        (lambda: _ei(min_std="a"), "min_std"),
        (lambda: _ei(min_std=-1.0), "min_std"),
        (lambda: _ei(min_std=math.nan), "min_std"),
        (lambda: _ei(y_min="a"), "y_min"),
        (lambda: DrillProblem("ab", GRID, 0.25, budget=3.0), "points"),
        (lambda: _problem().check(["a"]), "drills"),
        (lambda: _problem().check([1.5]), "drills"),
        (lambda: _problem().is_feasible(["a"]), "drills"),
        (lambda: select_drills(_problem(), initial=["a"]), "drills"),
        (lambda: propose_drill([], np.random.default_rng(0)), "allowed"),
        (lambda: propose_drill([1, 2], 0), "Generator"),
        (lambda: descent_problem(X3, U2, np.ones((2, 2, 2)), np.ones((2, 2, 2)), Q_n="a"), "Q_n"),
    ],
)
def test_bad_inputs_raise_problem_error(build, match):
    with pytest.raises(ProblemError, match=match):
        build()


# ------------------------------------------------------------------ DrillProblem as a value


def test_drill_problem_compares_and_hashes_without_numpy_errors():
    p, q = _problem(), _problem()
    assert p == p and p != q  # identity: the generated __eq__ compared arrays and raised
    assert len({p, q}) == 2  # the generated __hash__ hashed arrays and raised


# ------------------------------------------------------------------ guards: paper numbers


def test_paper_defaults_of_gp_pto_are_the_library_defaults():
    from aippms_opt.planners.gp_pto import GPPTOOfflinePlanner, GPPTOPlanner, GPPTOSettings

    s = PTOSettings()
    assert (s.max_iters, s.step0, s.armijo_c, s.max_halvings) == (50, 100.0, 1e-6, 50)
    assert (s.dd_tol, s.stall_tol, s.stall_iters, s.Qn, s.Rn) == (1e-6, 1e-7, 50, 1.0, 1.0)
    assert (s.solver, s.line_search, s.stall_term, s.time_limit) == (
        "riccati", "halving", "variance", None)  # fmt: skip
    g = GPPTOSettings()
    assert (g.q, g.Q_f, g.R, g.boundary_c) == (1.0, 1000.0, 0.1, 1e5)
    assert g.drill_fractions == (0.25, 0.5, 0.75) and g.drill_probability == 0.1
    assert g.max_iters == 50 and g.drill_payment == "end"
    assert GPPTOPlanner().settings.max_iters == 50
    assert GPPTOOfflinePlanner().settings.max_iters == 5000
    assert np.allclose(GoalTerm((1, 1)).Q_f, 1000.0 * np.eye(2))
    assert np.allclose(ControlTerm().R(2), 0.1 * np.eye(2)) and ControlTerm().h == 1.0
    b = BoundaryTerm()
    assert (b.lo, b.hi, b.c) == (0.0, 1.0, 1e5)
    assert SquaredExponential() == SquaredExponential(0.1, 1.0) and GPBelief().prior_mean == 0.0
    dyn = SingleIntegrator()
    assert (dyn.h, dyn.max_speed) == (1.0, 0.1)


# ------------------------------------------------------------------ guards: the online planner


def test_online_horizon_rule_and_the_belief_is_left_untouched():
    from aippms_opt.planners.base import RoverState
    from aippms_opt.planners.gp_pto import GPPTOPlanner
    from aippms_opt.problems import RoverProblem

    facts = RoverProblem(budget=30.0, sigma_s=0.5, seed=0).make_world().facts
    belief = _belief()
    before = (belief.X.copy(), belief.y.copy(), belief.cholesky.copy())
    planner = GPPTOPlanner(max_iters=3, drill_probability=0.0, refine_evals=0)
    planner.reset(facts, np.random.default_rng(0))
    pos = np.asarray(facts.start, dtype=float)
    state = RoverState(pos, 0.0, facts.budget, 0, pos[None])
    plan = planner.plan(state, belief)
    assert len(plan) == 30 - 9  # paper: b - 9 steps, 3 drills
    spent, executed, trail = 0.0, 0, [pos]
    for step in range(1, 7):
        first = plan.steps[0]
        spent += first.cost
        executed += first.sensor == "drill"
        trail.append(first.position)
        state = RoverState(first.position, spent, facts.budget, step, np.array(trail))
        plan = planner.plan(state, belief)
        remaining = len(plan.info["drills"])
        # paper: b - 3 (remaining drills) - steps taken, less 3 per drill already paid for
        assert len(plan) == 30 - 3 * remaining - step - 3 * executed
        assert plan.cost <= facts.budget - spent + 1e-9
    assert executed >= 1  # the loop crossed a drill, so the "already paid" case was exercised
    for a, b in zip(before, (belief.X, belief.y, belief.cholesky), strict=True):
        np.testing.assert_array_equal(a, b)
