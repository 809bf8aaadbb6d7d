"""Projection-based trajectory optimisation (Hauser 2002; Miller & Murphey 2013; Dressel &
Kochenderfer 2019), as used by GP-PTO (paper section "Methods", docs/method.md §3).

One iteration from a feasible trajectory ``(x, u)`` with objective ``J``:

1. Linearise: ``A_t, B_t`` of the discrete dynamics, ``a_t = dJ/dx_t``, ``b_t = dJ/du_t``.
2. Descent direction: solve the LQ problem (paper eq. descent direction)
   ``min sum a'z + b'v + 1/2 z'Q_n z + 1/2 v'R_n v`` s.t. ``z_{t+1} = A z_t + B v_t``, ``z_0 = 0``
   with any backend of :func:`aippms_opt.solvers.solve_lq`; its Riccati gains ``K`` are kept.
3. Armijo search on the projected candidate: for ``g = step0, step0/2, ...`` (at most
   ``max_halvings`` halvings), project ``(x + g z, u + g v)`` (paper eq. projection,
   :func:`project`) and accept the first ``g`` with ``J(proj) <= J + c g D`` where
   ``D = sum a'z + b'v < 0`` is the directional derivative (:mod:`aippms_opt.optim.linesearch`).

Stopping (docs/method.md §3, statuses :class:`PTOStatus`): ``max_iters`` ("max_iterations");
``-D < dd_tol`` ("converged"); the watched term
(``stall_term``,
the variance) unchanged by ``stall_tol`` for ``stall_iters`` accepted iterations ("stalled"); no
acceptable step ("line_search_failed"); the wall-clock ``time_limit`` ("time_limit", anytime:
the best plan so far is returned). The best iterate (lowest total objective) is returned.

Cost per iteration: one value-and-gradient at the accepted point (reused as the next linearisation),
one LQ solve, and per line-search trial one projection and one value-only evaluation (cheap terms
first; for the planar rover a trial whose rollout leaves the boundary box is rejected during the
rollout, see :class:`~aippms_opt.optim.linesearch.PlanarTrial`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import enum
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np
from threadpoolctl import ThreadpoolController

from aippms_opt.errors import PlannerError, ProblemError
from aippms_opt.optim.dynamics import Dynamics
from aippms_opt.optim.linesearch import armijo_search, make_trial
from aippms_opt.optim.objectives import Objective, ObjectiveTerm
from aippms_opt.solvers import LQProblem, LQSolution, riccati_gains, solve_lq

__all__ = [
    "PTOStatus",
    "PTOSettings",
    "IterationRecord",
    "PTOResult",
    "descent_direction",
    "project",
    "optimize",
    "single_threaded_blas",
]

LINE_SEARCHES = ("halving", "warm", "expand")


class PTOStatus(str, enum.Enum):
    """Why :func:`optimize` stopped (a ``str``: ``res.status == "converged"`` holds).

    The words are those of :class:`~aippms_opt.solvers.LQStatus` where the meaning is the same
    (``"max_iterations"``: the iteration budget was spent). Records written before this vocabulary
    said ``"max_iters"``; ``PTOStatus("max_iters")`` still reads as ``MAX_ITERATIONS``.
    """

    MAX_ITERATIONS = "max_iterations"
    CONVERGED = "converged"
    STALLED = "stalled"
    TIME_LIMIT = "time_limit"
    LINE_SEARCH_FAILED = "line_search_failed"
    CALLBACK = "callback"

    def __str__(self) -> str:
        return self.value

    @classmethod
    def _missing_(cls, value: object) -> PTOStatus | None:
        return _LEGACY_STATUS.get(value) if isinstance(value, str) else None


#: Words of earlier records, still readable through ``PTOStatus(word)``.
_LEGACY_STATUS = {"max_iters": PTOStatus.MAX_ITERATIONS}
STATUSES = tuple(PTOStatus)

Perturb = Callable[
    [int, np.ndarray, np.ndarray, Objective], "tuple[np.ndarray, np.ndarray, Objective] | None"
]


_BLAS: ThreadpoolController | None = None


def single_threaded_blas() -> contextlib.AbstractContextManager:
    """Context that runs BLAS (and OpenMP) single-threaded, cheaply and re-entrantly.

    ``threadpoolctl.threadpool_limits(1)`` scans the loaded libraries on every call (1.5-3 ms, as
    much as a short replan); here the scan is done once, at the first call (numpy's and scipy's
    BLAS are loaded by then), and nothing is done when every pool already runs one thread (an
    enclosing limit, e.g. the planner's around :func:`optimize`).
    """
    global _BLAS
    if _BLAS is None:
        _BLAS = ThreadpoolController()
    if all(lib.num_threads == 1 for lib in _BLAS.lib_controllers):
        return contextlib.nullcontext()
    return _BLAS.limit(limits=1)


def _freeze(d: Mapping[str, Any] | None) -> Mapping[str, Any]:
    return MappingProxyType(dict(d or {}))


@dataclass(frozen=True)
class PTOSettings:
    """Settings of :func:`optimize`; defaults are docs/method.md §3 (online GP-PTO, 50 iterations).

    Attributes
    ----------
    max_iters : int
        Iterations (>= 0; 50 online, 5000 offline).
    solver : str
        ``solve_lq`` backend of the descent direction ("riccati", "osqp", "clarabel", "cvxpy",
        "casadi").
    solver_options : mapping
        Passed to ``solve_lq`` as keyword options.
    Qn, Rn : float
        Weights of the identity Hessians of the descent problem (> 0; paper: 1).
    step0 : float
        Initial Armijo step (> 0; 100).
    armijo_c : float
        Sufficient-decrease constant in [0, 1) (1e-6).
    max_halvings : int
        Halvings of the step before the line search fails (>= 0; 50).
    dd_tol : float
        Stop when ``-D < dd_tol`` (>= 0; 1e-6).
    stall_tol, stall_iters : float, int
        Stop when the watched term changed by less than ``stall_tol`` for ``stall_iters``
        consecutive iterations (1e-7, 50).
    stall_term : str or None
        Name of the watched term; the total objective when ``None`` or absent ("variance").
    time_limit : float or None
        Wall-clock seconds (> 0) after which the best plan so far is returned.
    line_search : str
        Where each search starts on the step grid ``step0 2^-k``, ``k <= max_halvings``:
        ``"halving"`` (docs/method.md §3) starts at ``step0`` and returns the first acceptable step;
        ``"warm"`` starts at ``2 g_prev`` (``g_prev`` the last accepted step, capped at ``step0``)
        and halves; ``"expand"`` starts there too and, if that is accepted, keeps doubling while
        the larger step is also accepted (the largest acceptable step reached from the start).
    fast_line_search : bool
        Evaluate the trials with :class:`~aippms_opt.optim.linesearch.PlanarTrial` when the
        dynamics are the planar single integrator (float rollout, early rejection when the
        rollout leaves the boundary box); False always uses the reference evaluator
        (``Dynamics.project`` and ``Objective.term_values_below``). Both accept the same steps
        and give the same iterates; only the work differs.

    ``stall_iters = 0`` disables the stall rule.
    """

    max_iters: int = 50
    solver: str = "riccati"
    solver_options: Mapping[str, Any] = field(default_factory=dict)
    Qn: float = 1.0
    Rn: float = 1.0
    step0: float = 100.0
    armijo_c: float = 1e-6
    max_halvings: int = 50
    dd_tol: float = 1e-6
    stall_tol: float = 1e-7
    stall_iters: int = 50
    stall_term: str | None = "variance"
    time_limit: float | None = None
    line_search: str = "halving"
    fast_line_search: bool = True

    def __post_init__(self) -> None:
        def bad(name: str, rule: str) -> ProblemError:
            return ProblemError(f"PTOSettings.{name} must be {rule}, got {getattr(self, name)!r}.")

        for name in ("max_iters", "max_halvings", "stall_iters"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
                raise bad(name, "an integer >= 0")
        for name in ("Qn", "Rn", "step0"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise bad(name, "a finite number > 0")
        if not (0.0 <= self.armijo_c < 1.0):
            raise bad("armijo_c", "in [0, 1)")
        for name in ("dd_tol", "stall_tol"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise bad(name, "a finite number >= 0")
        if self.time_limit is not None and not (self.time_limit > 0):
            raise bad("time_limit", "None or a number of seconds > 0")
        if not isinstance(self.solver, str) or not self.solver:
            raise bad("solver", 'a backend name such as "riccati"')
        if self.line_search not in LINE_SEARCHES:
            raise bad("line_search", f"one of {LINE_SEARCHES}")
        if not isinstance(self.fast_line_search, bool):
            raise bad("fast_line_search", "True or False")
        if not isinstance(self.solver_options, Mapping):
            raise bad("solver_options", "a mapping of solve_lq keyword options")
        object.__setattr__(self, "solver_options", _freeze(self.solver_options))


@dataclass(frozen=True)
class IterationRecord:
    """One iteration of :func:`optimize` (iteration 0 is the initial plan).

    ``value``/``terms`` are the objective after the iteration (after any perturbation), ``step``
    the accepted Armijo step (0 if none), ``directional_derivative`` ``D = sum a'z + b'v`` of the
    descent direction, ``n_evals`` the objective evaluations of the line search, and the ``t_*``
    fields wall-clock seconds: gradient (value and gradient at the linearisation point), descent
    (Jacobians and LQ solve), line search (value evaluations), projection (rollouts).
    """

    iteration: int
    value: float
    terms: Mapping[str, float]
    step: float
    directional_derivative: float
    accepted: bool
    n_evals: int
    t_gradient: float
    t_descent: float
    t_linesearch: float
    t_projection: float
    perturbed: bool = False


@dataclass(frozen=True)
class PTOResult:
    """The best iterate of :func:`optimize` and the run's history.

    ``x [T+1, n]``, ``u [T, m]`` satisfy the dynamics (clamp included) exactly; ``objective`` is
    the objective of the best iterate (a perturbation may have changed it, e.g. its drills).
    """

    x: np.ndarray
    u: np.ndarray
    value: float
    terms: Mapping[str, float]
    history: tuple[IterationRecord, ...]
    status: PTOStatus
    iterations: int
    best_iteration: int
    objective: Objective

    def history_array(self, key: str) -> np.ndarray:
        """One history field (or a term name) as an array over iterations, for plots."""
        if self.history and key in self.history[0].terms:
            return np.array([r.terms.get(key, np.nan) for r in self.history])
        return np.array([getattr(r, key) for r in self.history], dtype=float)


def descent_direction(
    dynamics: Dynamics,
    x: np.ndarray,
    u: np.ndarray,
    gx: np.ndarray,
    gu: np.ndarray,
    settings: PTOSettings = PTOSettings(),  # noqa: B008 - frozen
) -> LQSolution:
    """The descent direction ``(z, v)`` and Riccati gains ``K`` at ``(x, u)`` (paper eq. descent).

    Returns the backend's :class:`~aippms_opt.solvers.LQSolution`; if the backend gives no gains,
    ``K`` is filled from :func:`~aippms_opt.solvers.riccati_gains` on the same problem.
    """
    A, B = dynamics.jacobians(x[:-1], u)
    T, n, m = B.shape
    problem = LQProblem(
        A=A,
        B=B,
        Q=np.broadcast_to(settings.Qn * np.eye(n), (T + 1, n, n)),
        q=gx,
        R=np.broadcast_to(settings.Rn * np.eye(m), (T, m, m)),
        r=gu,
        z0=np.zeros(n),
    )
    sol = solve_lq(problem, solver=settings.solver, **settings.solver_options)
    if sol.K is None:
        K, _ = riccati_gains(problem.A, problem.B, problem.Q, problem.R)
        sol = dataclasses.replace(sol, K=K)
    return sol


def project(
    dynamics: Dynamics, x0: np.ndarray, alpha: np.ndarray, mu: np.ndarray, K: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Projection operator (paper eq. projection): ``u_t = clamp(mu_t + K_t (x_t - alpha_t))``,
    ``x_{t+1} = f(x_t, u_t)``, ``x_0 = x0``. Returns the feasible ``(x [T+1, n], u [T, m])``.

    ``K`` is in the solvers' convention ``v = K z`` (``LQSolution.K``); the paper's gain is ``-K``.
    """
    return dynamics.project(np.asarray(x0, dtype=float), alpha, mu, K)


def _as_objective(objective: Objective | ObjectiveTerm) -> Objective:
    if isinstance(objective, ObjectiveTerm):
        return Objective((objective,))
    if not isinstance(objective, Objective):
        raise ProblemError(
            f"optimize: objective must be an Objective or ObjectiveTerm, got {type(objective)!r}."
        )
    return objective


def _watched(terms: Mapping[str, float], name: str | None) -> float:
    if name is not None and name in terms:
        return terms[name]
    return float(sum(terms.values()))


def _adopt(
    dynamics: Dynamics, x0: np.ndarray, out: Any
) -> tuple[np.ndarray, np.ndarray, Objective]:
    """Validate a perturbation's ``(x, u, objective)``: same start, dynamics satisfied."""
    try:
        x, u, objective = out
    except (TypeError, ValueError) as exc:
        raise PlannerError(
            f"perturb must return None or a tuple (x, u, objective), got {type(out)!r}."
        ) from exc
    u = dynamics._check_controls(u)
    x = np.asarray(x, dtype=float)
    feasible = dynamics.rollout(x0, u)
    if x.shape != feasible.shape or not np.allclose(x, feasible, rtol=0.0, atol=1e-9):
        raise PlannerError(
            "perturb returned states that do not follow from x0 and its controls under the "
            f"dynamics (shapes x {x.shape}, u {u.shape}); return x = dynamics.rollout(x0, u)."
        )
    return feasible, dynamics.clamp_control(u), _as_objective(objective)


def optimize(
    dynamics: Dynamics,
    objective: Objective | ObjectiveTerm,
    x0: np.ndarray,
    u_init: np.ndarray,
    settings: PTOSettings = PTOSettings(),  # noqa: B008 - frozen
    *,
    perturb: Perturb | None = None,
    callback: Callable[[IterationRecord], bool | None] | None = None,
) -> PTOResult:
    """Minimise ``objective`` over trajectories of ``dynamics`` from ``x0`` (projection-based).

    Parameters
    ----------
    dynamics : Dynamics
        The robot model; its clamp is applied in every rollout and projection.
    objective : Objective or ObjectiveTerm
        The objective ``J(x, u)``.
    x0 : array [n]
        Fixed start state.
    u_init : array [T, m]
        Initial controls (clamped and rolled out into the initial feasible plan).
    settings : PTOSettings
        Iteration limits, solver, line search, stopping rules.
    perturb : callable, optional
        ``perturb(iteration, x, u, objective) -> None | (x, u, objective)``, called once after every
        accepted step. A returned triple (e.g. a new drill set and a shorter horizon) is adopted:
        its states must equal ``dynamics.rollout(x0, u)``.
    callback : callable, optional
        ``callback(record)`` after every iteration; returning True stops (status "callback").

    Returns
    -------
    PTOResult
        The best iterate (lowest total objective over every iterate seen, each under the objective
        it was evaluated with) and the per-iteration history.
    """
    if not isinstance(settings, PTOSettings):
        raise ProblemError(f"optimize: settings must be PTOSettings, got {type(settings)!r}.")
    if not isinstance(dynamics, Dynamics):
        raise ProblemError(f"optimize: dynamics must be a Dynamics, got {type(dynamics)!r}.")
    objective = _as_objective(objective)
    x0 = dynamics._check_state(x0)
    u = dynamics.clamp_control(dynamics._check_controls(u_init))
    if u.shape[0] < 1:
        raise ProblemError("optimize: u_init must have at least one control (T >= 1).")
    with single_threaded_blas():
        return _optimize(dynamics, objective, x0, u, settings, perturb, callback)


def _optimize(
    dynamics: Dynamics,
    objective: Objective,
    x0: np.ndarray,
    u: np.ndarray,
    s: PTOSettings,
    perturb: Perturb | None,
    callback: Callable[[IterationRecord], bool | None] | None,
) -> PTOResult:
    clock = time.perf_counter
    t_start = clock()
    deadline = math.inf if s.time_limit is None else t_start + s.time_limit
    x = dynamics.rollout(x0, u)
    t0 = clock()
    terms, gx, gu = objective.term_values_and_gradient(x, u)
    J = float(sum(terms.values()))
    if not math.isfinite(J):
        raise ProblemError(f"optimize: the initial plan has a non-finite objective {terms}.")
    history = [IterationRecord(0, J, terms, 0.0, math.nan, False, 1, clock() - t0, 0.0, 0.0, 0.0)]
    best = (J, x, u, terms, objective, 0)
    have_grad = True
    watch, same = _watched(terms, s.stall_term), 0
    status = PTOStatus.MAX_ITERATIONS
    steps = (s.step0 * np.float64(0.5) ** np.arange(s.max_halvings + 1)).tolist()
    last_k: int | None = None  # grid index of the last accepted step (warm_step)
    for it in range(1, s.max_iters + 1):
        if clock() >= deadline:
            status = PTOStatus.TIME_LIMIT
            break
        t_grad = 0.0
        if not have_grad:
            t0 = clock()
            terms, gx, gu = objective.term_values_and_gradient(x, u)
            J = float(sum(terms.values()))
            t_grad = clock() - t0
        t0 = clock()
        sol = descent_direction(dynamics, x, u, gx, gu, s)
        z, v, K = sol.z, sol.v, sol.K
        dd = float(np.vdot(gx, z) + np.vdot(gu, v))
        t_desc = clock() - t0
        if not math.isfinite(dd) or -dd < s.dd_tol:
            history.append(
                IterationRecord(it, J, terms, 0.0, dd, False, 0, t_grad, t_desc, 0.0, 0.0)
            )
            status = PTOStatus.CONVERGED if math.isfinite(dd) else PTOStatus.LINE_SEARCH_FAILED
            break
        # Armijo search on the projected candidate (docs/method.md §3).
        k0 = 0 if s.line_search == "halving" or last_k is None else max(0, last_k - 1)
        trial = make_trial(dynamics, objective, x0, x, u, z, v, K, fast=s.fast_line_search)
        expand = s.line_search == "expand"
        ls = armijo_search(trial, objective, J, dd, s.armijo_c, steps, k0, expand, deadline)
        accepted = ls.k is not None
        step = steps[ls.k] if accepted else 0.0
        n_evals, t_ls, t_proj, timed_out = ls.n_evals, ls.t_value, ls.t_projection, ls.timed_out
        perturbed = False
        if accepted:
            last_k, x, u, terms = ls.k, ls.x, ls.u, ls.terms
            J = float(sum(terms.values()))
            have_grad = False
            if J < best[0]:
                best = (J, x, u, terms, objective, it)
            if perturb is not None:
                out = perturb(it, x, u, objective)
                if out is not None:
                    x, u, objective = _adopt(dynamics, x0, out)
                    terms = objective.term_values(x, u)
                    J = float(sum(terms.values()))
                    perturbed = True
        rec = IterationRecord(
            it, J, terms, step, dd, accepted, n_evals, t_grad, t_desc, t_ls, t_proj, perturbed
        )
        history.append(rec)
        if perturbed and J < best[0]:
            best = (J, x, u, terms, objective, it)
        if not accepted:
            status = PTOStatus.TIME_LIMIT if timed_out else PTOStatus.LINE_SEARCH_FAILED
            break
        w = _watched(terms, s.stall_term)
        same = same + 1 if abs(w - watch) < s.stall_tol else 0
        watch = w
        if callback is not None and callback(rec):
            status = PTOStatus.CALLBACK
            break
        if s.stall_iters and same >= s.stall_iters:
            status = PTOStatus.STALLED
            break
    bJ, bx, bu, bterms, bobj, bit = best
    return PTOResult(
        x=bx,
        u=bu,
        value=bJ,
        terms=dict(bterms),
        history=tuple(history),
        status=status,
        iterations=len(history) - 1,
        best_iteration=bit,
        objective=bobj,
    )
