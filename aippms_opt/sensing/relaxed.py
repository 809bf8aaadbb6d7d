r"""Drill selection by a convex relaxation of the mixed-integer problem (A-optimal design).

The mixed-integer problem. Binary ``w_i`` (drill at point ``i``) and, with ``shorten``, binary
``s_i`` (point ``i`` is visited, a prefix): ``w <= s``, ``s_{i+1} <= s_i``,
``step_cost sum(s) + drill_cost sum(w) <= budget`` (without ``shorten``: ``s = 1`` and
``N step_cost + drill_cost sum(w) <= budget``). Point ``i`` is observed with precision

.. math::  \lambda_i = s_i / \sigma_s^2 + w_i (1/\sigma_d^2 - 1/\sigma_s^2),

and with ``Sigma`` the belief's covariance over the points ``P`` and queries ``q``,
``Sigma_PP = L L^T`` and ``G = L^{-1} Sigma_Pq`` (the whitened basis), the summed query variance is

.. math::

    f(\lambda) = \operatorname{tr}\Sigma_{qq} - \lVert G\rVert_F^2
                 + \operatorname{tr}\big(G^T (I + L^T \operatorname{diag}(\lambda) L)^{-1} G\big),

convex in ``lambda`` (``matrix_frac``), hence in the relaxed ``w, s in [0, 1]``. cvxpy solves it
(Clarabel or SCS, with ``G G^T = F F^T`` reduced to rank ``r <= N`` so the cone is
``(N + r) x (N + r)``).

Certified bound. The solver's reported value is not trusted: at its point ``x`` the exact ``f`` and
gradient are evaluated in numpy and the Frank-Wolfe inequality
``min f >= f(x) + min_{x' feasible} grad f(x)^T (x' - x)`` (an LP, HiGHS) gives a lower bound that
holds whatever the solver's accuracy; a few Frank-Wolfe steps then tighten it.

Honest caveat. The drill's precision is ``1e9``, so ``w_i = 1e-6`` already makes point ``i`` almost
exact: the relaxation spreads tiny weights over every point and its value is close to the trivial
bound "every visited point drilled". A second, much tighter bound is therefore also computed, the
*spectral bound*: given the spectrometer readings, ``k`` exact readings of *any* linear functionals
of ``f_P`` remove at most the sum of the ``k`` largest eigenvalues of ``G_1 G_1^T`` (``G_1`` the
whitened cross-covariance after the spectrometer readings), and point drills are such functionals.
``DrillSelection.bound`` is the larger of the two; both are in ``info``.

Rounding and repair. For every drill count ``k`` the ``k`` largest weights inside the kept prefix
are drilled; the best of these, refined by the bounded neighbour search of
:func:`~aippms_opt.sensing.perturbation.refine_drills`, is returned.
"""

from __future__ import annotations

import time
import warnings

import numpy as np
from scipy.optimize import linprog

from aippms_opt.errors import ProblemError, SolverError, SolverNotAvailableError
from aippms_opt.gp import cholesky_escalating, tri_solve
from aippms_opt.sensing.perturbation import cached_trace, refine_selection
from aippms_opt.sensing.problem import (
    DrillProblem,
    DrillSelection,
    finish_selection,
    single_threaded,
    trace_given_noise,
)

__all__ = [
    "RELAXED_SOLVERS",
    "relaxed_value_and_grad",
    "spectral_bound",
    "whitened_form",
    "select_relaxed",
]

#: Solvers of the relaxation: cvxpy backends, or ``"frank-wolfe"`` (numpy and HiGHS only).
RELAXED_SOLVERS = ("auto", "clarabel", "scs", "frank-wolfe")
#: With ``solver="auto"``: Clarabel up to this many points, Frank-Wolfe beyond (an interior-point
#: solve of the matrix-fraction cone grows steeply: ~0.3 s at 20 points, minutes at 50, while the
#: Frank-Wolfe steps give the same certified bound in about a second there).
AUTO_CONE_MAX_POINTS = 24
_SOLVER_PRECISION_CAP = 1e4  # drill precision the cvxpy model sees, times 1 / signal variance
_LAMBDA_FLOOR = 1e-12  # precisions below this (relative to 1/noise_var) count as "not observed"


def _chol(problem: DrillProblem, A: np.ndarray) -> np.ndarray:
    return cholesky_escalating(A, problem.belief.jitter, problem.belief.kernel.variance)[0]


def relaxed_value_and_grad(problem: DrillProblem, lam: np.ndarray) -> tuple[float, np.ndarray]:
    """``f(lambda)`` and ``df/dlambda_i = -|Sigma_post(q, i)|^2`` for precisions ``lam`` [N] >= 0.

    Evaluated in the noise form ``Sigma_qq - Sigma_qO (Sigma_OO + diag(1/lam_O))^{-1} Sigma_Oq``
    over the observed points ``O`` (``lam > 0``); the gradient is the rank-one update formula.
    """
    n, S = problem.n_points, problem.covariance
    obs = np.flatnonzero(lam > _LAMBDA_FLOOR / problem.noise_var)
    if obs.size == 0:
        cross = S[n:, :n]
        return problem.prior_trace, -np.einsum("qi,qi->i", cross, cross)
    L = _chol(problem, S[np.ix_(obs, obs)] + np.diag(1.0 / lam[obs]))
    V = tri_solve(L, np.ascontiguousarray(S[obs, :]))  # [|O|, N + q]
    cross = S[n:, :n] - V[:, n:].T @ V[:, :n]  # posterior cov(query, points) [q, N]
    value = problem.prior_trace - float(np.einsum("ij,ij->", V[:, n:], V[:, n:]))
    return value, -np.einsum("qi,qi->i", cross, cross)


def spectral_bound(problem: DrillProblem) -> float:
    """Lower bound on ``min F``: spectrometer everywhere kept, then ``k`` best exact functionals.

    For each drill count ``k``: ``max(F_spec - sum of top-k eigenvalues, F_all_drilled)``; the
    minimum over ``k`` (see the module docstring).
    """
    n, S, best = problem.n_points, problem.covariance, np.inf
    for k in range(problem.max_drills + 1):
        m = problem.n_keep(k)
        if m <= 0:
            best = min(best, problem.prior_trace)
            continue
        L = _chol(problem, S[:m, :m] + problem.noise_var * np.eye(m))
        V = tri_solve(L, np.ascontiguousarray(S[:m, :]))  # [m, N + q]
        post_pp = S[:m, :m] - V[:, :m].T @ V[:, :m]
        post_pq = S[:m, n:] - V[:, :m].T @ V[:, n:]
        f_spec = problem.prior_trace - float(np.einsum("ij,ij->", V[:, n:], V[:, n:]))
        G = tri_solve(_chol(problem, 0.5 * (post_pp + post_pp.T)), np.ascontiguousarray(post_pq))
        eig = np.sort(np.linalg.eigvalsh(G @ G.T))[::-1]
        f_all = trace_given_noise(problem, np.full(m, problem.drill_var))
        best = min(best, max(f_spec - float(eig[:k].sum()), f_all))
    return float(best)


def whitened_form(problem: DrillProblem) -> tuple[np.ndarray, np.ndarray, float]:
    """``(L, F, c0)`` with ``f(lambda) = c0 + tr(F^T (I + L^T diag(lambda) L)^{-1} F)``.

    ``L`` is the lower Cholesky factor of ``Sigma_PP`` (``[N, N]``, with the belief's escalating
    jitter), ``F`` (``[N, r]``) a rank-reduced factor of ``G G^T``, ``G = L^{-1} Sigma_Pq``, and
    ``c0 = tr Sigma_qq - |G|_F^2`` (module docstring).
    """
    n, S = problem.n_points, problem.covariance
    L = _chol(problem, np.array(S[:n, :n]))
    G = tri_solve(L, np.ascontiguousarray(S[:n, n:]))
    e, U = np.linalg.eigh(G @ G.T)
    keep = e > 1e-12 * max(e.max(), 1e-300)
    F = U[:, keep] * np.sqrt(e[keep])  # G G^T = F F^T, [N, r]
    c0 = problem.prior_trace - float(np.einsum("ij,ij->", G, G))
    return L, F, c0


class _Polytope:
    """The relaxed feasible set of ``z = [w, s]`` (``s`` only with ``shorten``) as LP data."""

    def __init__(self, problem: DrillProblem) -> None:
        n, sc, dc = problem.n_points, problem.step_cost, problem.drill_cost
        self.n, self.shorten = n, problem.shorten
        w_hi = np.zeros(n)
        w_hi[list(problem.candidates)] = 1.0
        if self.shorten:
            rows = [np.r_[np.full(n, dc), np.full(n, sc)]]
            rhs = [problem.budget]
            for i in range(n):  # w_i - s_i <= 0
                r = np.zeros(2 * n)
                r[i], r[n + i] = 1.0, -1.0
                rows.append(r)
                rhs.append(0.0)
            for i in range(n - 1):  # s_{i+1} - s_i <= 0
                r = np.zeros(2 * n)
                r[n + i + 1], r[n + i] = 1.0, -1.0
                rows.append(r)
                rhs.append(0.0)
            self.bounds = [(0.0, h) for h in w_hi] + [(0.0, 1.0)] * n
        else:
            rows, rhs = [np.full(n, dc)], [problem.budget - n * sc]
            self.bounds = [(0.0, h) for h in w_hi]
        self.A, self.b = np.array(rows), np.array(rhs)
        inv_s = 1.0 / problem.noise_var
        self.delta = (1.0 / max(problem.drill_var, 1e-300)) - inv_s
        self.inv_s = inv_s

    def lam(self, z: np.ndarray) -> np.ndarray:
        n = self.n
        s = z[n:] if self.shorten else np.ones(n)
        return np.maximum(s * self.inv_s + z[:n] * self.delta, 0.0)

    def grad_z(self, g_lam: np.ndarray) -> np.ndarray:
        gw = g_lam * self.delta
        return np.r_[gw, g_lam * self.inv_s] if self.shorten else gw

    def vertex(self, c: np.ndarray) -> np.ndarray:
        """``argmin c^T z`` over the polytope."""
        res = linprog(c, A_ub=self.A, b_ub=self.b, bounds=self.bounds, method="highs")
        if res.status != 0:  # pragma: no cover - the polytope always contains z = 0 (s = 1)
            raise SolverError(f"the relaxation's linear minimisation failed: {res.message}")
        return res.x

    def start(self) -> np.ndarray:
        """A feasible point: no drills, every affordable point visited."""
        z = np.zeros(len(self.bounds))
        if self.shorten:
            keep = int(min(self.n, np.floor(self.b[0] / self.A[0, -1] + 1e-9)))
            z[self.n : self.n + keep] = 1.0
        return z


def _solve_cvxpy(problem: DrillProblem, poly: _Polytope, solver: str) -> np.ndarray:
    try:
        import cvxpy as cp
    except ImportError as exc:  # pragma: no cover - cvxpy is a dependency
        raise SolverNotAvailableError(
            "the relaxed selection needs cvxpy (pip install cvxpy), or use solver='frank-wolfe'."
        ) from exc
    n = problem.n_points
    L, F, _ = whitened_form(problem)
    z = cp.Variable(len(poly.bounds))
    lo, hi = np.array(poly.bounds).T
    s = z[n:] if poly.shorten else np.ones(n)
    # Conditioning: the solver sees the drill's precision capped (point variance >= 1e-4 of the
    # signal variance instead of 1e-9); the certificate below uses the true precision.
    delta = min(poly.delta, _SOLVER_PRECISION_CAP / problem.belief.kernel.variance)
    lam = s * poly.inv_s + z[:n] * delta
    info = np.eye(n) + L.T @ cp.diag(lam) @ L
    cons = [z >= lo, z <= hi, poly.A @ z <= poly.b]
    prob = cp.Problem(cp.Minimize(cp.matrix_frac(F, 0.5 * (info + info.T))), cons)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "solution may be inaccurate": certified below
            prob.solve(solver=solver.upper())
    except cp.error.SolverError as exc:
        raise SolverError(
            f"cvxpy/{solver} failed on the relaxation ({exc}); try solver='scs' or 'frank-wolfe'."
        ) from exc
    if z.value is None:
        raise SolverError(
            f"cvxpy/{solver} returned no solution (status {prob.status}); try another solver."
        )
    return np.clip(z.value, lo, hi)


def _round(
    problem: DrillProblem, w: np.ndarray, refine_evals: int
) -> tuple[tuple[int, ...], float, int]:
    evaluate, cache = cached_trace(problem)

    order = sorted(problem.candidates, key=lambda i: (-w[i], i))
    best: tuple[float, tuple[int, ...]] = (evaluate(()), ())
    for k in range(1, problem.max_drills + 1):
        keep = problem.n_keep(k)
        d = tuple(sorted([i for i in order if i < keep][:k]))
        best = min(best, (evaluate(d), d))
    value, drills = best
    drills, value, _ = refine_selection(problem, drills, value, evaluate, refine_evals)
    return drills, value, len(cache)


@single_threaded
def select_relaxed(
    problem: DrillProblem,
    *,
    solver: str = "auto",
    fw_iters: int = 20,
    refine_evals: int = 50,
) -> DrillSelection:
    """Relax, solve, certify a bound, round and repair (see the module docstring).

    Parameters
    ----------
    problem
        The selection problem (``drill_var > 0``).
    solver
        One of :data:`RELAXED_SOLVERS`; ``"auto"`` picks Clarabel for up to
        :data:`AUTO_CONE_MAX_POINTS` points and Frank-Wolfe for longer paths.
    fw_iters
        Frank-Wolfe steps after the solve (the only steps with ``"frank-wolfe"``), >= 0.
    refine_evals
        Evaluation cap of the neighbour refinement after rounding, >= 0.
    """
    if solver not in RELAXED_SOLVERS:
        raise ProblemError(f"unknown solver {solver!r}; choose one of {RELAXED_SOLVERS}.")
    for name, count in (("fw_iters", fw_iters), ("refine_evals", refine_evals)):
        if isinstance(count, bool) or not isinstance(count, int) or count < 0:
            raise ProblemError(f"{name} must be an integer >= 0, got {count!r}.")
    if problem.drill_var <= 0:
        raise ProblemError("the relaxation needs drill_var > 0 (paper: 1e-9); got 0.")
    t0 = time.perf_counter()
    if solver == "auto":
        solver = "clarabel" if problem.n_points <= AUTO_CONE_MAX_POINTS else "frank-wolfe"
    poly = _Polytope(problem)
    z = poly.start() if solver == "frank-wolfe" else _solve_cvxpy(problem, poly, solver)
    best_bound, best_z, best_f = -np.inf, z, np.inf
    for it in range(fw_iters + 1):
        f, g_lam = relaxed_value_and_grad(problem, poly.lam(z))
        g = poly.grad_z(g_lam)
        vertex = poly.vertex(g)
        best_bound = max(best_bound, f + float(g @ (vertex - z)))
        if f < best_f:
            best_f, best_z = f, z
        if it == fw_iters:
            break
        # exact line search on [0, 1] by golden section (f is convex along the segment)
        a, b = 0.0, 1.0
        for _ in range(30):
            m1, m2 = a + 0.382 * (b - a), a + 0.618 * (b - a)
            f1 = relaxed_value_and_grad(problem, poly.lam(z + m1 * (vertex - z)))[0]
            f2 = relaxed_value_and_grad(problem, poly.lam(z + m2 * (vertex - z)))[0]
            a, b = (a, m2) if f1 <= f2 else (m1, b)
        z = z + 0.5 * (a + b) * (vertex - z)
    spec = spectral_bound(problem)
    drills, value, evals = _round(problem, best_z[: problem.n_points], refine_evals)
    bound = max(best_bound, spec)
    return finish_selection(
        problem,
        drills,
        value,
        bound=bound,
        method="relaxed",
        t0=t0,
        info={
            "solver": solver,
            "relaxed_value": best_f,
            "bound_relaxation": best_bound,
            "bound_spectral": spec,
            "weights": best_z[: problem.n_points].copy(),
            "visited": best_z[problem.n_points :].copy() if problem.shorten else None,
            "evaluations": evals,
        },
    )
