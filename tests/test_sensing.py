"""Sensor selection: objective against GPBelief, budget accounting, the four rules against oracles
(perturbation, greedy, relaxed, exact)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from aippms_opt.errors import ProblemError
from aippms_opt.gp import GPBelief
from aippms_opt.sensing import (
    RELAXED_SOLVERS,
    DrillProblem,
    DrillSelection,
    count_selections,
    propose_drill,
    refine_drills,
    relaxed_value_and_grad,
    select_drills,
    select_exact,
    select_greedy,
    select_perturbation,
    select_relaxed,
    selection_trace,
    snap_drills,
    spectral_bound,
    whitened_form,
)

LATTICE = np.array([[a, b] for a in np.linspace(0, 1, 11) for b in np.linspace(0, 1, 11)])
REL = 1e-9  # relative tolerance of the trace identities


def _path(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.linspace(0.05, 0.95, n)
    return np.c_[t, 0.3 + 0.4 * t**2] + 0.02 * rng.standard_normal((n, 2))


def _belief_with_data(seed: int = 3) -> GPBelief:
    rng = np.random.default_rng(seed)
    b = GPBelief()
    b.add_many(rng.random((5, 2)), rng.random(5), np.r_[0.25, 0.25, 1e-9, 0.25, 0.25])
    return b


def _oracle_trace(problem: DrillProblem, drills) -> float:
    """Independent evaluation: condition a GPBelief on the kept points and sum the variances."""
    keep = problem.n_keep(len(drills))
    noise = np.full(keep, problem.noise_var)
    noise[list(drills)] = problem.drill_var
    b = problem.belief.conditioned(problem.points[:keep], np.zeros(keep), noise)
    return b.posterior_trace(problem.query)


# ---------------------------------------------------------------- objective and accounting


@pytest.mark.parametrize("shorten", [False, True])
@pytest.mark.parametrize("with_data", [False, True])
def test_selection_trace_matches_gp_belief(shorten, with_data):
    belief = _belief_with_data() if with_data else None
    pr = DrillProblem(_path(9), LATTICE, 0.25, 12.0 if shorten else 15.0, belief, shorten=shorten)
    for drills in [(), (0,), (2, 4)] if not shorten else [(), (1,)]:
        assert selection_trace(pr, drills) == pytest.approx(_oracle_trace(pr, drills), rel=REL)


def test_budget_accounting_closed_form():
    fixed = DrillProblem(_path(12), LATTICE, 0.25, 18.0)  # 12 steps + 2 drills of 3
    assert [fixed.n_keep(k) for k in range(4)] == [12, 12, 12, -1]
    assert fixed.max_drills == 2
    short = DrillProblem(_path(12), LATTICE, 0.25, 12.0, shorten=True)  # each drill: 3 steps
    assert [short.n_keep(k) for k in range(5)] == [12, 9, 6, 3, 0]
    assert short.max_drills == 3  # 3 drills in the first 3 points; 4 would leave no point
    assert short.is_feasible((0, 1, 2)) and not short.is_feasible((0, 1, 3))
    assert short.energy((0, 1, 2)) == 12.0 and fixed.energy((0, 5)) == 18.0
    assert count_selections(fixed) == 1 + 12 + 66
    assert count_selections(short) == 1 + 9 + 15 + 1


def test_candidates_restrict_selection():
    pr = DrillProblem(_path(8), LATTICE, 1.0, 14.0, candidates=[1, 6])
    best = select_exact(pr)
    assert set(best.drills) <= {1, 6}
    assert count_selections(pr) == 4


# ---------------------------------------------------------------- the relaxation's algebra


@pytest.mark.parametrize("with_data", [False, True])
def test_relaxed_function_matches_gp_belief_at_fractional_precisions(with_data):
    belief = _belief_with_data() if with_data else None
    pr = DrillProblem(_path(7), LATTICE, 0.25, 13.0, belief)
    lam = np.array([4.0, 0.0, 1e3, 7.5, 4.0, 1e9, 0.3])
    f, _ = relaxed_value_and_grad(pr, lam)
    obs = lam > 0
    b = pr.belief.conditioned(pr.points[obs], np.zeros(obs.sum()), 1.0 / lam[obs])
    assert f == pytest.approx(b.posterior_trace(LATTICE), rel=REL)
    # the whitened precision form handed to cvxpy is the same function
    L, F, c0 = whitened_form(pr)
    info = np.eye(7) + L.T @ np.diag(lam) @ L
    assert c0 + np.trace(F.T @ np.linalg.solve(info, F)) == pytest.approx(f, rel=1e-6)


def test_relaxed_gradient_finite_differences():
    pr = DrillProblem(_path(6), LATTICE, 0.25, 12.0, _belief_with_data())
    lam = np.array([4.0, 0.0, 10.0, 2.5, 4.0, 0.7])
    _, g = relaxed_value_and_grad(pr, lam)
    for i in range(6):
        h = 1e-4 * max(lam[i], 1.0)
        lo = lam.copy()
        hi = lam.copy()
        hi[i] += h
        if lam[i] > h:
            lo[i] -= h
            fd = (relaxed_value_and_grad(pr, hi)[0] - relaxed_value_and_grad(pr, lo)[0]) / (2 * h)
        else:  # one-sided at the boundary lambda = 0
            fd = (relaxed_value_and_grad(pr, hi)[0] - relaxed_value_and_grad(pr, lam)[0]) / h
        assert g[i] == pytest.approx(fd, rel=1e-3, abs=1e-9)
    assert np.all(g <= 0)  # more precision never raises the variance


def test_relaxed_function_is_convex_along_segments():
    pr = DrillProblem(_path(8), LATTICE, 1.0, 14.0)
    rng = np.random.default_rng(5)
    for _ in range(20):
        a, b = rng.random(8) * 100, rng.random(8) * 100
        fa, fb = relaxed_value_and_grad(pr, a)[0], relaxed_value_and_grad(pr, b)[0]
        fm = relaxed_value_and_grad(pr, 0.5 * (a + b))[0]
        assert fm <= 0.5 * (fa + fb) + 1e-9


# ---------------------------------------------------------------- methods against the oracle


def _brute_force(problem: DrillProblem) -> float:
    best = np.inf
    for k in range(problem.n_points + 1):
        for d in itertools.combinations(range(problem.n_points), k):
            if problem.is_feasible(d):
                best = min(best, _oracle_trace(problem, d))
    return best


@pytest.mark.parametrize("shorten", [False, True])
def test_exact_equals_brute_force_with_gp_belief(shorten):
    pr = DrillProblem(_path(7), LATTICE, 1.0, 13.0 if not shorten else 10.0, shorten=shorten)
    best = select_exact(pr)
    assert best.trace == pytest.approx(_brute_force(pr), rel=REL)
    assert best.bound == best.trace and best.gap == 0.0


CASES = [
    (n, spec, shorten, extra)
    for n in (7, 10)
    for spec in (0.01, 0.25, 1.0)
    for shorten, extra in ((False, 6.0), (False, 9.0), (True, 0.0), (True, 3.0))
]


@pytest.mark.parametrize(("n", "spec", "shorten", "extra"), CASES)
def test_exact_below_the_heuristics_and_bound_below_exact(n, spec, shorten, extra):
    pr = DrillProblem(_path(n, seed=n), LATTICE, spec, n + extra, shorten=shorten)
    best = select_drills(pr, "exact")
    perturbation = select_drills(pr, "perturbation", rng=np.random.default_rng(1))
    greedy = select_drills(pr, "greedy")
    relaxed = select_drills(pr, "relaxed", solver="frank-wolfe", fw_iters=5)
    tol = 1e-9 * best.trace
    for sel in (perturbation, greedy, relaxed):
        assert pr.is_feasible(sel.drills) and sel.energy <= pr.budget + 1e-9
        assert sel.trace == pytest.approx(selection_trace(pr, sel.drills), rel=REL)
        assert best.trace <= sel.trace + tol
    assert relaxed.bound <= best.trace + tol
    assert relaxed.info["bound_relaxation"] <= best.trace + tol
    assert relaxed.info["bound_spectral"] <= best.trace + tol
    assert relaxed.bound == max(relaxed.info["bound_relaxation"], relaxed.info["bound_spectral"])


@pytest.mark.parametrize("solver", [s for s in RELAXED_SOLVERS if s != "frank-wolfe"])
def test_relaxed_cvxpy_backends(solver):
    pr = DrillProblem(_path(6), LATTICE, 0.25, 12.0)
    best = select_exact(pr)
    sel = select_relaxed(pr, solver=solver, fw_iters=3)
    assert sel.bound <= best.trace + 1e-9 * best.trace <= sel.trace + 2e-9 * best.trace
    # the solver's point certifies (nearly) the relaxation's optimum: Frank-Wolfe from the
    # trivial start cannot find a much lower relaxed value
    fw = select_relaxed(pr, solver="frank-wolfe", fw_iters=30)
    assert sel.info["relaxed_value"] <= fw.info["relaxed_value"] + 1e-3 * best.trace


def test_bound_is_tight_when_no_drill_is_affordable():
    pr = DrillProblem(_path(8), LATTICE, 0.25, 10.0)  # 8 steps, 2 units left: no drill
    sel = select_relaxed(pr, solver="frank-wolfe", fw_iters=2)
    assert sel.drills == () and sel.bound == pytest.approx(sel.trace, rel=1e-9)


def test_spectral_bound_beats_trivial_all_drilled_bound():
    pr = DrillProblem(_path(10), LATTICE, 1.0, 16.0)
    all_drilled = float(relaxed_value_and_grad(pr, np.full(10, 1e9))[0])
    assert all_drilled < spectral_bound(pr) <= select_exact(pr).trace


# ---------------------------------------------------------------- perturbation, greedy, helpers


def test_snap_drills_merges_and_clamps():
    assert snap_drills([5, 5, 9, 0], range(1, 8)) == (1, 5, 7)
    assert snap_drills([4], [1, 3, 5, 7]) == (3,)  # tie: the lower index
    assert snap_drills([3], []) == ()


def test_propose_drill_is_uniform_over_allowed():
    rng = np.random.default_rng(0)
    draws = [propose_drill(range(1, 11), rng) for _ in range(5000)]
    counts = np.bincount(draws, minlength=11)[1:]
    assert set(draws) <= set(range(1, 11))
    # interior points collect a full unit of the fraction line, the two ends half of one
    assert counts[1:-1].min() > 400 and 150 < counts[0] < 400 and 150 < counts[-1] < 400


def test_refine_drills_moves_to_a_local_minimum_within_its_budget():
    target = {2, 7}

    def f(d):
        return float(sum(min(abs(i - t) for t in target) for i in d))

    drills, value, evals = refine_drills((0, 9), f((0, 9)), range(10), f, max_evals=100)
    assert drills == (2, 7) and value == 0.0
    _, _, capped = refine_drills((0, 9), f((0, 9)), range(10), f, max_evals=3)
    assert capped == 3


def test_perturbation_is_deterministic_and_never_worse_than_its_start():
    pr = DrillProblem(_path(10), LATTICE, 1.0, 19.0)
    a = select_perturbation(pr, rng=np.random.default_rng(7), iterations=30)
    b = select_perturbation(pr, rng=np.random.default_rng(7), iterations=30)
    assert a.drills == b.drills and a.trace == b.trace
    assert a.method == "perturbation"
    start = select_perturbation(pr, iterations=0, initial=(4,), refine_evals=0)
    assert start.drills == (4,)
    assert select_perturbation(pr, initial=(4,), rng=np.random.default_rng(1)).trace <= start.trace


@pytest.mark.parametrize("select", [select_perturbation, select_greedy])
def test_selection_in_shorten_mode_pays_with_steps(select):
    pr = DrillProblem(_path(12), LATTICE, 1.0, 12.0, shorten=True)
    sel = select(pr)
    assert sel.n_keep == 12 - 3 * len(sel.drills)
    assert all(d < sel.n_keep for d in sel.drills)


def _brute_force_greedy(problem: DrillProblem) -> tuple[int, ...]:
    """Marginal-gain greedy written out on the independent oracle (fixed trajectory)."""
    chosen: tuple[int, ...] = ()
    value = _oracle_trace(problem, chosen)
    while problem.n_keep(len(chosen) + 1) >= 0:
        trials = [tuple(sorted((*chosen, c))) for c in range(problem.n_points) if c not in chosen]
        if not trials:
            break
        best = min(trials, key=lambda d: _oracle_trace(problem, d))
        if not _oracle_trace(problem, best) < value:
            break
        chosen, value = best, _oracle_trace(problem, best)
    return chosen


@pytest.mark.parametrize(("spec", "extra"), [(0.25, 6.0), (1.0, 9.0), (1.0, 12.0)])
def test_greedy_equals_a_brute_force_greedy(spec, extra):
    """On a fixed trajectory every round adds the drill a brute force over all points ranks
    first, until none lowers the variance (no refinement)."""
    pr = DrillProblem(_path(9, seed=4), LATTICE, spec, 9 + extra)
    sel = select_greedy(pr, refine_evals=0)
    assert sel.drills == _brute_force_greedy(pr)
    assert sel.method == "greedy"
    assert sel.trace == pytest.approx(_oracle_trace(pr, sel.drills), rel=REL)
    refined = select_greedy(pr)
    assert refined.trace <= sel.trace and refined.drills == select_greedy(pr).drills


def test_greedy_under_the_coupling_drills_where_a_brute_force_does():
    """Under the coupling (a drill shortens the path) with room for one drill: the greedy drills
    the best single point of a brute force, exactly when that lowers the variance."""
    for noise_var, drills in ((4.0, True), (0.05, False)):
        # 12 points, a drill costs 3 steps; candidates 6..8 leave room for one drill only
        candidates = (6, 7, 8)
        pr = DrillProblem(
            _path(12, seed=5), LATTICE, noise_var, 12.0, shorten=True, candidates=candidates
        )
        assert pr.max_drills == 1
        best = min(candidates, key=lambda c: _oracle_trace(pr, (c,)))
        pays = _oracle_trace(pr, (best,)) < _oracle_trace(pr, ())
        assert pays == drills  # both branches are exercised
        sel = select_greedy(pr, refine_evals=0)
        assert sel.drills == ((best,) if pays else ())


# ---------------------------------------------------------------- error paths


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"points": np.zeros((0, 2))}, "points"),
        ({"points": np.full((3, 2), np.nan)}, "finite"),
        ({"query": np.zeros((4, 3))}, "query"),
        ({"noise_var": 0.0}, "noise_var"),
        ({"noise_var": "a"}, "noise_var"),
        ({"drill_var": 1.0, "noise_var": 0.5}, "drill_var"),
        ({"budget": -1.0}, "budget"),
        ({"budget": 2.0}, "fixed trajectory"),
        ({"candidates": [0, 9]}, "candidates"),
        ({"candidates": ["x"]}, "candidates"),
        ({"shorten": "yes"}, "shorten"),
        ({"belief": object()}, "belief"),
        ({"step_cost": 0.0}, "step_cost"),
    ],
)
def test_problem_validation(kwargs, match):
    args = {"points": _path(4), "query": LATTICE, "noise_var": 0.25, "budget": 10.0}
    args.update(kwargs)
    with pytest.raises(ProblemError, match=match):
        DrillProblem(**args)


def test_selection_errors():
    pr = DrillProblem(_path(5), LATTICE, 0.25, 8.0)
    with pytest.raises(ProblemError, match="infeasible"):
        selection_trace(pr, (0, 1))
    with pytest.raises(ProblemError, match="unknown method"):
        select_drills(pr, "magic")
    with pytest.raises(ProblemError, match="unknown options"):
        select_drills(pr, "exact", iterations=3)
    with pytest.raises(ProblemError, match="deterministic"):
        select_drills(pr, "relaxed", rng=np.random.default_rng(0))
    with pytest.raises(ProblemError, match="DrillProblem"):
        select_drills("not a problem")
    with pytest.raises(ProblemError, match="max_subsets"):
        select_exact(pr, max_subsets=2)
    with pytest.raises(ProblemError, match="max_subsets"):
        select_exact(pr, max_subsets=0)
    with pytest.raises(ProblemError, match="probability"):
        select_perturbation(pr, p=1.5)
    with pytest.raises(ProblemError, match="probability"):
        select_perturbation(pr, p="x")
    with pytest.raises(ProblemError, match="iterations"):
        select_perturbation(pr, iterations=-1)
    with pytest.raises(ProblemError, match="Generator"):
        select_perturbation(pr, rng=3)
    with pytest.raises(ProblemError, match="perturbation"):  # the random rule has another name
        select_drills(pr, "greedy", rng=np.random.default_rng(0))
    with pytest.raises(ProblemError, match="unknown options"):
        select_drills(pr, "greedy", iterations=3)
    with pytest.raises(ProblemError, match="refine_evals"):
        select_greedy(pr, refine_evals=-1)
    with pytest.raises(ProblemError, match="unknown solver"):
        select_relaxed(pr, solver="gurobi")
    with pytest.raises(ProblemError, match="fw_iters"):
        select_relaxed(pr, fw_iters=-2)
    exact_drill = DrillProblem(_path(5), LATTICE, 0.25, 8.0, drill_var=0.0)
    with pytest.raises(ProblemError, match="drill_var > 0"):
        select_relaxed(exact_drill)


def test_selection_result_validation():
    with pytest.raises(ProblemError, match="exceeds"):
        DrillSelection((), 1.0, 2.0, "exact", 3, 3.0, 0.0)
    with pytest.raises(ProblemError, match="finite"):
        DrillSelection((), float("nan"), None, "greedy", 3, 3.0, 0.0)


def test_spec_var_is_a_deprecated_alias_of_noise_var():
    with pytest.warns(DeprecationWarning, match="noise_var") as caught:
        old = DrillProblem(_path(6), LATTICE, spec_var=0.25, budget=12.0)
    assert caught[0].filename == __file__  # the warning points at the caller
    new = DrillProblem(_path(6), LATTICE, noise_var=0.25, budget=12.0)
    assert old.noise_var == new.noise_var == 0.25
    with pytest.warns(DeprecationWarning, match="noise_var") as caught:
        assert new.spec_var == 0.25
    assert caught[0].filename == __file__
    for method in ("perturbation", "greedy", "relaxed", "exact"):
        extra = [
            {"rng": np.random.default_rng(0)} if method == "perturbation" else {} for _ in "ab"
        ]
        a, b = (select_drills(p, method, **kw) for p, kw in zip((old, new), extra, strict=True))
        assert a.drills == b.drills and a.trace == b.trace  # the same numbers
    with pytest.raises(ProblemError, match="once"), pytest.warns(DeprecationWarning):
        DrillProblem(_path(6), LATTICE, 0.25, 12.0, spec_var=0.25)
    with pytest.raises(ProblemError, match="needs noise_var"):
        DrillProblem(_path(6), LATTICE, budget=12.0)
    with pytest.raises(ProblemError, match="needs budget"):
        DrillProblem(_path(6), LATTICE, 0.25)
