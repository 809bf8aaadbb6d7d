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
``-D < dd_tol`` ("converged"); the watched term (``stall_term``, the variance) unchanged by
``stall_tol`` for ``stall_iters`` accepted iterations ("stalled"); no acceptable step
("line_search_failed"); the wall-clock ``time_limit`` ("time_limit", anytime: the best plan so far
is returned). The best iterate (lowest total objective) is returned.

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
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np
from threadpoolctl import ThreadpoolController

from aippms_opt.errors import CapabilityError, PlannerError, ProblemError, SettingsError
from aippms_opt.optim import constraints as cons_mod
from aippms_opt.optim.constraints import ConstraintTerm
from aippms_opt.optim.dynamics import Dynamics, SingleIntegrator
from aippms_opt.optim.kkt import kkt_residual, state_row_gradients
from aippms_opt.optim.linesearch import armijo_search, make_trial
from aippms_opt.optim.objectives import Objective, ObjectiveTerm
from aippms_opt.settings import (
    Choice,
    Flag,
    Integer,
    Number,
    Optional,
    Options,
    Text,
    require,
    setting,
    validate,
)
from aippms_opt.solvers import (
    LQProblem,
    LQSolution,
    available_solvers,
    capable_solvers,
    check_capabilities,
    check_solver_options,
    riccati,
    solve_lq,
    solver_info,
)
from aippms_opt.solvers.cache import SetupCache
from aippms_opt.solvers.problem import DEFAULT_BALL_SIDES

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
DESCENTS = ("unconstrained", "constrained", "lbfgs", "sqp")
#: Descents implemented in their own modules (``lbfgs``: :mod:`aippms_opt.optim.quasi_newton`),
#: registered there: ``name -> run(dynamics, objective,
#: x0, u, settings, perturb, callback, constraints)`` returning a ``PTOResult``.
SECOND_ORDER: dict[str, Callable[..., Any]] = {}
#: Constrained descent from an iterate that violates a constraint: the fractions of the violation
#: the direction is asked to remove, tried in turn until the QP is feasible (0 always is when the
#: limits are).
RELAXATIONS = (1.0, 0.5, 0.1, 0.0)
#: Lateral nudges per run of the constrained descents off a violated state constraint whose
#: gradient vanishes (:func:`_escape`), and what counts as vanishing (relative to 1 + |g|).
MAX_ESCAPES = 3
ZERO_GRADIENT = 1e-9
DOMAINS = ("penalty", "constraint")
HESSIANS = ("gauss-newton", "identity")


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
    #: constrained descent: the linearised constraints admit no direction, or the iterate is
    #: stationary while it still violates a constraint (LQStatus's word)
    INFEASIBLE = "infeasible"
    #: constrained descent: the QP backend returned no usable direction (LQStatus's word)
    SOLVER_ERROR = "solver_error"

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
        ``descent="lbfgs"`` takes ``sqrt(Rn) u`` as its variables.
    step0 : float
        Initial Armijo step (> 0; 100).
    armijo_c : float
        Sufficient-decrease constant in [0, 1) (1e-6).
    max_halvings : int
        Halvings of the step before the line search fails (>= 0; 50).
    min_move : float
        Smallest move worth a trial (>= 0; 0, docs/method.md §3: the whole step grid). A search
        tries only the steps ``g`` with ``g max(max|z|, max|v|) >= min_move``, i.e. whose
        candidate ``(x + g z, u + g v)`` moves some state or control by at least ``min_move``;
        when none of them is acceptable the search fails. A warm start (``line_search="warm"`` or
        ``"expand"``) below the cut starts at the smallest step that moves the plan by
        ``min_move`` (the constrained descent keeps its start ``ref``). Steps below the cut do
        not change a plan (``1e-6`` on the unit square is far below the evaluation grid's 0.01),
        yet a failing search tries all of them, each with a full objective evaluation.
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
    descent : {"unconstrained", "constrained", "lbfgs", "sqp"}
        ``"unconstrained"`` (docs/method.md §3, the default): the descent QP has no constraints
        and the projection's clamp enforces the limits. ``"constrained"``: each iteration
        linearises the dynamics' limits, the domain box (with ``domain="constraint"``) and the
        ``constraints=`` of :func:`optimize` into the descent QP
        (:mod:`aippms_opt.optim.constraints`), solved by ``solver``, which must take those
        constraint kinds (not "riccati"; "osqp", "clarabel", "piqp", "cvxpy" and "casadi" do).
        ``solver_options`` may hold ``ball_sides``. ``"sqp"``: the constrained descent with the
        terms' Gauss-Newton curvature in its QP (``hessian``; docs/method.md §3). ``"lbfgs"``:
        L-BFGS-B on the controls (:mod:`aippms_opt.optim.quasi_newton`).
    domain : {"penalty", "constraint"}
        ``"penalty"``: the objective's :class:`BoundaryTerm` stays a penalty. ``"constraint"``
        (constrained descent only): it is dropped from the objective and its box becomes a
        linear constraint on the positions of the descent QP (and part of the merit function).
    constraint_penalty : float
        Initial weight ``rho`` (> 0) of the line search's merit ``J + rho sum max(g, 0)`` over the
        constraints an iterate may violate (domain, state speed, ``ConstraintTerm``); it grows as
        needed (:func:`aippms_opt.optim.constraints.merit_rho`).

    max_evals : int
        ``descent="lbfgs"``: evaluations of value and gradient per call (>= 1; 200).
    memory : int
        ``descent="lbfgs"``: curvature pairs of L-BFGS (>= 1; 10).
    kkt_tol : float
        Stationarity tolerance (>= 0; 1e-6), relative to the first iterate's, of ``"lbfgs"``
        (largest entry of the projected gradient), ``"sqp"`` and ``"constrained"`` (the KKT
        test, docs/method.md §3).
    coarse_steps, coarse_evals : int
        ``descent="lbfgs"``: the first ``coarse_evals`` evaluations optimise controls held for
        ``coarse_steps`` steps each, then the full controls take the rest of ``max_evals``
        (1 and 0: no coarse stage).
    hessian : {"gauss-newton", "identity"}
        ``descent="sqp"``: the descent QP's Hessian (docs/method.md §3); ``"identity"`` is the
        first-order ``Qn I, Rn I`` of ``descent="constrained"``.

    ``stall_iters = 0`` disables the stall rule.
    """

    max_iters: int = setting(50, Integer(0))
    solver: str = setting("riccati", Text('a solve_lq backend name such as "riccati"'))
    solver_options: Mapping[str, Any] = setting({}, Options())
    Qn: float = setting(1.0, Number(0.0, strict_min=True))
    Rn: float = setting(1.0, Number(0.0, strict_min=True))
    step0: float = setting(100.0, Number(0.0, strict_min=True))
    armijo_c: float = setting(1e-6, Number(0.0, 1.0, strict_max=True))
    max_halvings: int = setting(50, Integer(0))
    min_move: float = setting(0.0, Number(0.0))
    dd_tol: float = setting(1e-6, Number(0.0))
    stall_tol: float = setting(1e-7, Number(0.0))
    stall_iters: int = setting(50, Integer(0))
    stall_term: str | None = setting(
        "variance", Optional(Text("the name of an objective term"), "the total objective")
    )
    time_limit: float | None = setting(None, Optional(Number(0.0, strict_min=True), "no limit"))
    line_search: str = setting("halving", Choice(LINE_SEARCHES))
    fast_line_search: bool = setting(True, Flag())
    descent: str = setting("unconstrained", Choice(DESCENTS))
    domain: str = setting("penalty", Choice(DOMAINS))
    constraint_penalty: float = setting(1.0, Number(0.0, strict_min=True))
    max_evals: int = setting(200, Integer(1))
    memory: int = setting(10, Integer(1))
    kkt_tol: float = setting(1e-6, Number(0.0))
    coarse_steps: int = setting(1, Integer(1))
    coarse_evals: int = setting(0, Integer(0))
    hessian: str = setting("gauss-newton", Choice(HESSIANS))

    def __post_init__(self) -> None:
        validate(self)
        require(
            self.domain == "penalty" or self.descent in ("constrained", "sqp"),
            f"PTOSettings.domain must be 'penalty' unless descent is 'constrained' or 'sqp' (got "
            f"domain={self.domain!r}, descent={self.descent!r}): the domain box becomes a "
            "constraint only in a constrained descent; set descent='constrained' or leave domain "
            "out.",
        )
        if self.solver_options and self.solver in available_solvers():
            try:
                check_solver_options(self.solver, self.solver_options)
            except (CapabilityError, ProblemError) as exc:
                raise SettingsError(
                    f"PTOSettings.solver_options: {exc}; give the solver these options are for "
                    "(solver=...) or leave them out."
                ) from None


@dataclass(frozen=True)
class IterationRecord:
    """One iteration of :func:`optimize` (iteration 0 is the initial plan).

    ``value``/``terms`` are the objective after the iteration (after any perturbation), ``step``
    the accepted Armijo step (0 if none), ``directional_derivative`` ``D = sum a'z + b'v`` of the
    descent direction, ``n_evals`` the objective evaluations of the line search, and the ``t_*``
    fields wall-clock seconds: gradient (value and gradient at the linearisation point), descent
    (Jacobians and LQ solve), line search (value evaluations), projection (rollouts).
    ``stationarity`` is the size ``sqrt(Qn |z|^2 + Rn |v|^2)`` of the descent direction: at a
    feasible iterate it is zero exactly when the iterate is a KKT point of the (linearised)
    constrained problem, so it is the stationarity measure of the constrained descent as well
    (for the unconstrained descent it equals ``sqrt(-D)``). ``violation`` is ``sum max(g, 0)``
    over the constraints an iterate may violate (constrained descent; 0 otherwise).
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
    stationarity: float = math.nan
    violation: float = 0.0


@dataclass(frozen=True)
class PTOResult:
    """The best iterate of :func:`optimize` and the run's history.

    ``x [T+1, n]``, ``u [T, m]`` satisfy the dynamics (clamp included) exactly; ``objective`` is
    the objective of the best iterate (a perturbation may have changed it, e.g. its drills).
    ``stationarity`` is the last iteration's (see :class:`IterationRecord`). With the constrained
    descent, ``active_constraints`` counts, per constraint name ("speed", "accel", "turn_rate",
    "domain", a ``ConstraintTerm``'s name), the time steps where it is active at the returned
    trajectory, and ``violation`` is the largest ``g`` there (<= 0 when every constraint holds).
    ``evaluations`` counts the value-and-gradient evaluations of ``descent="lbfgs"`` (its budget,
    ``max_evals``); the other descents leave it 0 (their budget is iterations).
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
    stationarity: float = math.nan
    active_constraints: Mapping[str, int] = field(default_factory=dict)
    violation: float = 0.0
    evaluations: int = 0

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
    *,
    constraints: Mapping[str, np.ndarray] | None = None,
    raise_on_failure: bool = True,
    hessians: tuple[np.ndarray, np.ndarray] | None = None,
    metric: float = 1.0,
) -> LQSolution:
    """The descent direction ``(z, v)`` and Riccati gains ``K`` at ``(x, u)`` (paper eq. descent).

    ``constraints`` are ``LQProblem`` keyword arguments (``v_min``, ``E``, ``F``, ``ball_center``,
    ...; see :func:`aippms_opt.optim.constraints.linearise`). Returns the backend's
    :class:`~aippms_opt.solvers.LQSolution`; if the backend gives no gains, ``K`` is filled from
    the Riccati gains of the same problem (:func:`~aippms_opt.solvers.riccati_gains`).

    ``hessians = (Hx [T+1, n, n], Hu [T, m, m])`` are added to the metric ``metric (Qn I, Rn I)``
    of the descent problem (the SQP descent: ``Objective.stage_hessian``, ``metric = 1/step0``).

    Without constraints, with the built-in "riccati" backend and no solver options, the problem
    is built from per-horizon arrays (:func:`_riccati_descent`) and handed to the backend
    directly: the same numbers as through ``LQProblem(...)`` and ``solve_lq``, without their
    checks of arrays built here.
    """
    plain = hessians is None and metric == 1.0
    fast = None if constraints or not plain else _riccati_descent(dynamics, x, u, gx, gu, settings)
    if fast is not None:
        sol = riccati.solve(fast[0], None, {})
        if sol.ok:
            return sol
    A, B = dynamics.jacobians(x[:-1], u)
    T, n, m = B.shape
    Q = np.broadcast_to(metric * settings.Qn * np.eye(n), (T + 1, n, n))
    R = np.broadcast_to(metric * settings.Rn * np.eye(m), (T, m, m))
    if hessians is not None:
        Q, R = Q + hessians[0], R + hessians[1]
    problem = LQProblem(
        A=A,
        B=B,
        Q=Q,
        q=gx,
        R=R,
        r=gu,
        z0=np.zeros(n),
        **(constraints or {}),
    )
    sol = solve_lq(
        problem,
        solver=settings.solver,
        raise_on_failure=raise_on_failure,
        **settings.solver_options,
    )
    if sol.K is None:  # the gains riccati_gains gives, from the solvers' cache
        sol = dataclasses.replace(sol, K=riccati.cached_gains(problem).K)
    return sol


#: Per-horizon arrays of the unconstrained descent problem: ``(T, n, m, Qn, Rn, jacobians)`` ->
#: ``(A, B, Q, R, z0, gains)``, read-only (``A, B, gains`` only for constant Jacobians).
_HORIZONS: SetupCache[tuple] = SetupCache(64)


def _riccati_descent(
    dynamics: Dynamics, x: np.ndarray, u: np.ndarray, gx: np.ndarray, gu: np.ndarray, s: PTOSettings
) -> tuple[LQProblem, Any] | None:
    """The unconstrained descent problem and its Riccati gains, or None for the checked path.

    Used with the built-in "riccati" backend and no solver options only. ``Q = Qn I``,
    ``R = Rn I`` and ``z0 = 0`` are built once per horizon as ``LQProblem`` would build them
    (the same read-only float64 arrays); so are ``A = I``, ``B = h I`` of the
    :class:`SingleIntegrator` (what its ``jacobians`` returns) and their gains. Other dynamics
    give their Jacobians each call (copied and checked for shape and finiteness like
    ``LQProblem`` does). ``q``, ``r`` are copied; when anything is not finite or has the wrong
    shape, None sends the caller to ``LQProblem(...)`` and ``solve_lq``, which raise the usual
    errors.
    """
    if s.solver_options or s.solver.lower() != "riccati" or solver_info("riccati") != _RICCATI:
        return None
    if not all(isinstance(a, np.ndarray) for a in (x, u, gx, gu)) or u.ndim != 2:
        return None
    T, m = u.shape
    n = dynamics.n
    if x.shape != (T + 1, n) or m != dynamics.m:
        return None
    constant = type(dynamics).jacobians is SingleIntegrator.jacobians
    key = (T, n, m, s.Qn, s.Rn, dynamics.h if constant else None)
    entry = _HORIZONS.get(key)
    if entry is None:
        entry = _horizon_arrays(dynamics, T, n, m, s, constant)
        _HORIZONS.put(key, entry)
    A, B, Q, R, z0, gains = entry
    if constant and not np.isfinite(u).all():  # SingleIntegrator.jacobians refuses it
        return None
    if A is None:
        A, B = dynamics.jacobians(x[:-1], u)
        A, B = _frozen_copy(A), _frozen_copy(B)
        if A.shape != (T, n, n) or B.shape != (T, n, m) or not _finite(A, B):
            return None
    q, r = _frozen_copy(gx), _frozen_copy(gu)
    if q.shape != (T + 1, n) or r.shape != (T, m) or not _finite(q, r):
        return None
    problem = LQProblem._trusted(A=A, B=B, Q=Q, q=q, R=R, r=r, z0=z0)
    return problem, gains


def _horizon_arrays(
    dynamics: Dynamics, T: int, n: int, m: int, s: PTOSettings, constant: bool
) -> tuple:
    Q = _frozen_copy(np.broadcast_to(s.Qn * np.eye(n), (T + 1, n, n)))
    R = _frozen_copy(np.broadcast_to(s.Rn * np.eye(m), (T, m, m)))
    z0 = _frozen_copy(np.zeros(n))
    if not constant:
        return None, None, Q, R, z0, None
    eye = np.broadcast_to(np.eye(n), (T, n, n)).copy()  # SingleIntegrator.jacobians
    A, B = _frozen_copy(eye), _frozen_copy(dynamics.h * eye)
    gains = riccati.cached_gains(LQProblem._trusted(A=A, B=B, Q=Q, R=R))
    return A, B, Q, R, z0, gains


def _frozen_copy(a: np.ndarray) -> np.ndarray:
    """A read-only float64 copy, as ``LQProblem`` stores its arrays."""
    out = np.array(a, dtype=np.float64)
    out.flags.writeable = False
    return out


def _finite(*arrays: np.ndarray) -> bool:
    return all(np.isfinite(a).all() for a in arrays)


_RICCATI = solver_info("riccati")


def _direction(
    dynamics: Dynamics, x: np.ndarray, u: np.ndarray, gx: np.ndarray, gu: np.ndarray, s: PTOSettings
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``z, v, K`` of :func:`descent_direction` (unconstrained), without the LQSolution."""
    fast = _riccati_descent(dynamics, x, u, gx, gu, s)
    if fast is not None:
        problem, gains = fast
        if gains is None:
            gains = riccati.cached_gains(problem)
        z, v, _ = riccati.solve_riccati(problem, gains)
        if np.isfinite(z).all() and np.isfinite(v).all():
            return z, v, gains.K
    sol = descent_direction(dynamics, x, u, gx, gu, s)
    return sol.z, sol.v, cast(np.ndarray, sol.K)  # descent_direction fills in the gains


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
    constraints: Sequence[ConstraintTerm] = (),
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
    constraints : sequence of ConstraintTerm
        Hard constraints ``g <= 0`` (needs ``settings.descent`` "constrained" or "sqp").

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
    cons = _Constraints.build(dynamics, objective, settings, constraints)
    if cons is not None:
        objective = cons.strip(objective)
    if settings.descent in SECOND_ORDER:
        with single_threaded_blas():
            run = SECOND_ORDER[settings.descent]
            return run(dynamics, objective, x0, u, settings, perturb, callback, cons)
    with single_threaded_blas():
        return _optimize(dynamics, objective, x0, u, settings, perturb, callback, cons)


@dataclass
class _Constraints:
    """What the constrained descent linearises, and the merit weight of the run."""

    limits: tuple
    domain: tuple | None
    terms: tuple[ConstraintTerm, ...]
    sides: int
    rho: float
    polygon: bool = False

    @classmethod
    def build(
        cls, dynamics: Dynamics, objective: Objective, s: PTOSettings, terms: Any
    ) -> _Constraints | None:
        terms = tuple(terms or ())
        bad = [t for t in terms if not isinstance(t, ConstraintTerm)]
        if bad:
            raise ProblemError(
                f"optimize: constraints must be ConstraintTerm objects, got {type(bad[0])!r}."
            )
        if s.descent not in ("constrained", "sqp"):
            state_limits = [lim for lim in cons_mod.dynamics_limits(dynamics)
                            if lim.kind == "state_ball"]  # fmt: skip
            if state_limits:
                raise ProblemError(
                    f"optimize: {dynamics!r} has a limit on a state ({state_limits[0].name}), "
                    'which no clamp can enforce; only PTOSettings(descent="constrained") '
                    "takes it (or drop max_speed)."
                )
            if terms:
                raise ProblemError(
                    'optimize: constraints= needs PTOSettings(descent="constrained") (or "sqp") '
                    "and a QP "
                    f"solver that takes them (e.g. {', '.join(capable_solvers({'linear'}))})."
                )
            return None
        limits = cons_mod.dynamics_limits(dynamics)
        domain = cons_mod.domain_box(objective)[0] if s.domain == "constraint" else None
        kinds = set()
        for lim in limits:
            kinds.add({"ball": "soc", "box": "box", "state_ball": "linear"}[lim.kind])
        if domain is not None or terms:
            kinds.add("linear")
        if kinds:
            try:
                check_capabilities(s.solver, kinds)
            except CapabilityError as exc:
                raise CapabilityError(
                    f'optimize with descent="constrained": {exc}. Set PTOSettings(solver=...).'
                ) from exc
        sides = s.solver_options.get("ball_sides", DEFAULT_BALL_SIDES)
        polygon = solver_info(s.solver).soc == "polygon"
        return cls(limits, domain, terms, sides, s.constraint_penalty, polygon)

    def strip(self, objective: Objective) -> Objective:
        """The objective without its boundary penalty when the domain is a constraint."""
        return objective if self.domain is None else cons_mod.domain_box(objective)[1]

    def linearise(self, dynamics: Dynamics, x: np.ndarray, u: np.ndarray) -> cons_mod.Linearisation:
        return cons_mod.linearise(
            dynamics, x, u, limits=self.limits, domain=self.domain, terms=self.terms,
            sides=self.sides, polygon=self.polygon,
        )  # fmt: skip

    def violation(self, x: np.ndarray, u: np.ndarray) -> float:
        return cons_mod.violation(x, u, limits=self.limits, domain=self.domain, terms=self.terms)

    def report(self, x: np.ndarray, u: np.ndarray) -> tuple[dict[str, int], float]:
        return cons_mod.report(x, u, limits=self.limits, domain=self.domain, terms=self.terms)

    @property
    def merit(self) -> bool:
        """Whether an iterate may violate a constraint (so the line search uses the merit)."""
        return bool(
            self.domain is not None
            or self.terms
            or any(lim.kind == "state_ball" for lim in self.limits)
        )


class _ViolationPenalty(ObjectiveTerm):
    """``rho sum max(g, 0)``: the merit's penalty, valued in the line search only."""

    name = "constraint_violation"
    lower_bound = 0.0
    cost = 0.5

    def __init__(self, cons: _Constraints) -> None:
        self.cons = cons

    def value(self, x: np.ndarray, u: np.ndarray) -> float:
        return self.cons.rho * self.cons.violation(x, u)

    def gradient(
        self, x: np.ndarray, u: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover - never linearised
        raise NotImplementedError("the merit penalty is valued, never differentiated")


def _escape(
    dynamics: Dynamics,
    x0: np.ndarray,
    x: np.ndarray,
    u: np.ndarray,
    lq: Mapping[str, np.ndarray],
) -> tuple[np.ndarray, np.ndarray] | None:
    """The plan nudged sideways where a violated state row has no gradient, or None if none has.

    A first guess through the exact centre of a keep-out disc violates the disc at a state where
    the constraint's gradient is zero (and its neighbours' point along the path): the linearised
    rows cannot move it, and the descent would stay inside. The nudge moves the first such state
    ``x_t`` by its step length ``|x_t - x_{t-1}|`` along the state axis least aligned with the
    motion there, made orthogonal to it, through the least-norm control change of first order
    (the adjoint of ``n . x_t``), clamped and rolled out. Deterministic; at most
    :data:`MAX_ESCAPES` per run.
    """
    if "F" not in lq:
        return None
    F, f = lq["F"], lq["f"]
    flat = np.linalg.norm(F, axis=2) <= ZERO_GRADIENT * (1.0 + np.abs(f))
    ts, _ = np.nonzero(flat & (f < -cons_mod.FEAS_TOL))
    if not len(ts):
        return None
    t = int(ts[0])
    T = u.shape[0]
    motion = x[min(t + 1, T)] - x[t - 1]
    size = float(np.linalg.norm(x[t] - x[t - 1])) or 1e-3 * (1.0 + float(np.abs(x[t]).max()))
    if not np.any(motion):
        motion = np.eye(x.shape[1])[0]
    motion = motion / np.linalg.norm(motion)
    n = np.eye(x.shape[1])[int(np.argmin(np.abs(motion)))]
    n = n - (n @ motion) * motion
    n /= np.linalg.norm(n)
    c = state_row_gradients(dynamics, x, u, np.array([t]), n[None, :])[0]
    c2 = float(np.vdot(c, c))
    if c2 <= 0.0:
        return None
    u_new = dynamics.clamp_control(u + (size / c2) * c)
    return dynamics.rollout(x0, u_new), u_new


def _optimize(
    dynamics: Dynamics,
    objective: Objective,
    x0: np.ndarray,
    u: np.ndarray,
    s: PTOSettings,
    perturb: Perturb | None,
    callback: Callable[[IterationRecord], bool | None] | None,
    cons: _Constraints | None = None,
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
    merit = cons is not None and cons.merit
    viol = cons.violation(x, u) if merit else 0.0  # type: ignore[union-attr]
    history = [
        IterationRecord(
            0, J, terms, 0.0, math.nan, False, 1, clock() - t0, 0.0, 0.0, 0.0, violation=viol
        )
    ]
    best = (J + (cons.rho * viol if merit else 0.0), x, u, terms, objective, 0)  # type: ignore
    have_grad = True
    watch, same = _watched(terms, s.stall_term), 0
    status = PTOStatus.MAX_ITERATIONS
    # The SQP with the Gauss-Newton curvature poses its QP in the metric (Qn I, Rn I) / step0
    # plus the curvature and searches from the full (Newton) step 1: without curvature its step
    # 1 would be the constrained descent's step step0. hessian="identity" is that descent.
    gauss_newton = s.descent == "sqp" and s.hessian == "gauss-newton"
    metric = 1.0 / s.step0 if gauss_newton else 1.0
    first = 1.0 if gauss_newton else s.step0
    steps = (first * np.float64(0.5) ** np.arange(s.max_halvings + 1)).tolist()
    last_k: int | None = None  # grid index of the last accepted step (warm_step)
    escapes = 0  # lateral nudges off a violated constraint with no gradient (_escape)
    stat = math.nan
    kkt_scale: float | None = None  # the first feasible iterate's gradient norm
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
        theta = 1.0
        if cons is None:
            z, v, K = _direction(dynamics, x, u, gx, gu, s)
        else:
            # The linearised constraints are imposed on ref (z, v): the search starts at the
            # step ref (twice the last accepted one, step0 at first), so every trial of it stays
            # where they hold (the segment from (x, u) is convex and starts feasible).
            k_ref = 0 if last_k is None else max(0, last_k - 1)
            ref = steps[k_ref]
            # The QP is posed in the step's units, d~ = ref d (gradient ref g, the constraints in
            # physical units): the same direction, better scaled for the QP backends.
            lin = cons.linearise(dynamics, x, u)
            viol = lin.violation if merit else 0.0
            if viol > 0.0 and escapes < MAX_ESCAPES:
                nudged = _escape(dynamics, x0, x, u, lin.lq)
                if nudged is not None:  # a fresh linearisation at the nudged plan
                    escapes += 1
                    x, u = nudged
                    terms, gx, gu = objective.term_values_and_gradient(x, u)
                    J = float(sum(terms.values()))
                    lin = cons.linearise(dynamics, x, u)
                    viol = lin.violation
            ga, gb = ref * gx, ref * gu
            # in the step's units d~ = ref d the QP's cost is ref^2 (g'd + d'Md/2)
            # = ref g'd~ + d~'Md~/2: its curvature M stays as it is
            hess = objective.stage_hessian(x, u) if gauss_newton else None
            infeasible = False
            for theta in RELAXATIONS if viol > 0.0 else (1.0,):
                sol = descent_direction(
                    dynamics, x, u, ga, gb, s, constraints=lin.relax(theta),
                    raise_on_failure=False, hessians=hess, metric=metric,
                )  # fmt: skip
                if sol.ok:
                    break
                infeasible |= sol.status == "infeasible"
            if sol.ok:
                sol = dataclasses.replace(sol, z=sol.z / ref, v=sol.v / ref, k=None)
            z, v, K = sol.z, sol.v, cast(np.ndarray, sol.K)  # filled in as above
        dd = float(np.vdot(gx, z) + np.vdot(gu, v))
        stat = math.sqrt(s.Qn * float(np.vdot(z, z)) + s.Rn * float(np.vdot(v, v)))
        t_desc = clock() - t0
        if cons is not None and not sol.ok:  # Riccati always returns a direction
            history.append(
                IterationRecord(
                    it, J, terms, 0.0, math.nan, False, 0, t_grad, t_desc, 0.0, 0.0,
                    violation=viol,
                )
            )  # fmt: skip
            status = PTOStatus.INFEASIBLE if infeasible else PTOStatus.SOLVER_ERROR
            stat = math.nan
            break
        ls_objective, J_ls, dd_ls = objective, J, dd
        if merit:  # l1 merit J + rho sum max(g, 0) over the constraints an iterate may violate
            # the step ref removes the fraction theta of the violation (to first order)
            gain = theta * viol / ref
            cons.rho = cons_mod.merit_rho(cons.rho, dd, stat * stat, gain)  # type: ignore
            penalty = _ViolationPenalty(cons)  # type: ignore[arg-type]
            ls_objective = Objective((*objective.terms, penalty))
            J_ls, dd_ls = J + cons.rho * viol, dd - cons.rho * gain  # type: ignore[union-attr]
        kkt_stop = False
        if cons is not None and viol <= 0.0:  # the KKT test at a feasible iterate
            res_kkt, g_norm = kkt_residual(dynamics, x, u, gx, gu, lin.lq)
            kkt_scale = max(1.0, g_norm) if kkt_scale is None else kkt_scale
            kkt_stop = res_kkt <= s.kkt_tol * kkt_scale
        if kkt_stop or not math.isfinite(dd_ls) or -dd_ls < s.dd_tol:
            history.append(
                IterationRecord(
                    it, J, terms, 0.0, dd, False, 0, t_grad, t_desc, 0.0, 0.0,
                    stationarity=stat, violation=viol,
                )
            )  # fmt: skip
            status = PTOStatus.CONVERGED if math.isfinite(dd) else PTOStatus.LINE_SEARCH_FAILED
            if viol > 0.0 and math.isfinite(dd):  # stationary for the merit, yet infeasible
                status = PTOStatus.INFEASIBLE
            break
        # Armijo search on the projected candidate (docs/method.md §3).
        k0 = 0 if s.line_search == "halving" or last_k is None else max(0, last_k - 1)
        if cons is not None:
            k0 = max(k0, k_ref)
        trial = make_trial(dynamics, ls_objective, x0, x, u, z, v, K, fast=s.fast_line_search)
        expand = s.line_search == "expand"
        grid = steps
        if s.min_move > 0.0:  # only the steps that move the plan by min_move at least
            reach = max(float(np.abs(z).max(initial=0.0)), float(np.abs(v).max(initial=0.0)))
            grid = [g for g in steps if g * reach >= s.min_move]
            if cons is None and grid:
                # a warm start below the cut starts at the smallest step that moves the plan
                # (under constraints the steps above ref are not covered by the linearisation)
                k0 = min(k0, len(grid) - 1)
        ls = armijo_search(trial, ls_objective, J_ls, dd_ls, s.armijo_c, grid, k0, expand, deadline)
        accepted = ls.k is not None
        step = steps[ls.k] if accepted else 0.0
        n_evals, t_ls, t_proj, timed_out = ls.n_evals, ls.t_value, ls.t_projection, ls.timed_out
        perturbed = False
        if accepted:
            # an accepted step has its trajectory and terms
            last_k, x, u = ls.k, cast(np.ndarray, ls.x), cast(np.ndarray, ls.u)
            terms = cast(dict[str, float], ls.terms)
            if merit:
                pen = terms.pop(_ViolationPenalty.name)
                viol = pen / cons.rho  # type: ignore[union-attr]
            J = float(sum(terms.values()))
            have_grad = False
            rank = J + cons.rho * viol if merit else J  # type: ignore[union-attr]
            if rank < best[0]:
                best = (rank, x, u, terms, objective, it)
            if perturb is not None:
                out = perturb(it, x, u, objective)
                if out is not None:
                    x, u, objective = _adopt(dynamics, x0, out)
                    if cons is not None:
                        objective = cons.strip(objective)
                    terms = objective.term_values(x, u)
                    J = float(sum(terms.values()))
                    if merit:
                        viol = cons.violation(x, u)  # type: ignore[union-attr]
                    perturbed = True
        rec = IterationRecord(
            it, J, terms, step, dd, accepted, n_evals, t_grad, t_desc, t_ls, t_proj, perturbed,
            stat, viol,
        )  # fmt: skip
        history.append(rec)
        rank = J + cons.rho * viol if merit else J  # type: ignore[union-attr]
        if perturbed and rank < best[0]:
            best = (rank, x, u, terms, objective, it)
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
    _, bx, bu, bterms, bobj, bit = best
    active: dict[str, int] = {}
    worst = 0.0
    if cons is not None:
        active, worst = cons.report(bx, bu)
    return PTOResult(
        x=bx,
        u=bu,
        value=float(sum(bterms.values())),
        terms=dict(bterms),
        history=tuple(history),
        status=status,
        iterations=len(history) - 1,
        best_iteration=bit,
        objective=bobj,
        stationarity=stat,
        active_constraints=active,
        violation=worst,
    )
