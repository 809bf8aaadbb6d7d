r"""The drill-selection problem and its result (one problem type, one result type).

A rover will read with the spectrometer at every point of a fixed trajectory ``points`` (``[N, d]``,
in order). It may drill at some of them instead (an exact reading, GP noise variance ``drill_var``)
at ``drill_cost`` energy each. Which points should get the drill so that the summed posterior
variance at the ``query`` points (``[q, d]``) is smallest, within the energy ``budget``?

Budget accounting (docs/method.md §1 and §3). Every point is one step of ``step_cost``; a drill
costs ``drill_cost`` on top. Two modes:

* ``shorten=False`` (a fixed trajectory): all ``N`` points are visited, the drills are paid from
  what is left, ``N * step_cost + k * drill_cost <= budget``.
* ``shorten=True`` (the GP-PTO coupling): each drill shortens the trajectory from its end, the
  rover keeps the longest prefix it can pay for, ``n_keep(k) = min(N, floor((budget - k
  drill_cost) / step_cost))`` points, and every drill must lie in that prefix. With ``budget = N``
  and the paper's costs a drill removes the last 3 points.

The objective of a selection ``S`` (drill indices) is

.. math::

    F(S) = \operatorname{tr}\Sigma_{qq} - \operatorname{tr}\big(\Sigma_{qO}
           (\Sigma_{OO} + D_S)^{-1}\Sigma_{Oq}\big),

where ``Sigma`` is the posterior covariance of the belief's data (the prior when there is none),
``O`` the kept points and ``D_S`` the diagonal noise: ``drill_var`` on ``S``, ``noise_var``
elsewhere (a drill *replaces* the spectrometer reading at its point, as in execution).
:func:`selection_trace` evaluates it.
"""

from __future__ import annotations

import functools
import math
import time
import warnings
from collections.abc import Callable, Iterable
from dataclasses import InitVar, dataclass, field
from functools import cached_property
from typing import Any, TypeVar

import numpy as np
from threadpoolctl import threadpool_limits

from aippms_opt.checks import check_float
from aippms_opt.errors import BeliefError, ProblemError
from aippms_opt.gp import GPBelief, cholesky_escalating, tri_solve

__all__ = ["DrillProblem", "DrillSelection", "selection_trace", "single_threaded"]

_F = TypeVar("_F", bound=Callable[..., Any])

_TOL = 1e-9  # slack on energy comparisons (budgets are sums of floats)


def single_threaded(func: _F) -> _F:
    """Run ``func`` with single-threaded BLAS: these matrices are small (docs/method.md §7)."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        with threadpool_limits(1):
            return func(*args, **kwargs)

    return wrapper  # type: ignore[return-value]


def _positive(name: str, value: object, *, allow_zero: bool = False) -> float:
    return check_float(name, value, minimum=0.0, strict_min=not allow_zero)


def _points(name: str, value: object, dim: int) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ProblemError(f"{name} must be an array of points [k, {dim}], got {value!r}.") from exc
    if arr.ndim != 2 or arr.shape[1] != dim or arr.shape[0] == 0:
        raise ProblemError(
            f"{name} must be a non-empty array of points [k, {dim}], got shape {arr.shape}."
        )
    if not np.all(np.isfinite(arr)):
        raise ProblemError(f"{name} must be finite; it contains NaN or inf.")
    arr = arr.copy()
    arr.flags.writeable = False
    return arr


def _indices(drills: Iterable[int]) -> list[int]:
    """Drill indices as Python ints, or a :class:`ProblemError` (never a bare ValueError)."""
    try:
        out = [int(i) for i in drills]
        bad = [i for i, o in zip(drills, out, strict=True) if isinstance(i, bool) or o != i]
    except (TypeError, ValueError) as exc:
        raise ProblemError(f"drills must be integer point indices, got {drills!r}.") from exc
    if bad:
        raise ProblemError(f"drills must be integer point indices, got {bad!r}.")
    return out


# eq=False: the generated __eq__/__hash__ would compare or hash numpy arrays and raise.
@dataclass(frozen=True, eq=False)
class DrillProblem:
    """Which points of a fixed trajectory get the drill (see the module docstring).

    Parameters
    ----------
    points
        Trajectory points ``[N, d]`` in visiting order; each is read by the spectrometer unless
        drilled. (In GP-PTO: ``x_1..x_T``; the current position ``x_0`` is already read.)
    query
        Points ``[q, d]`` whose summed posterior variance is minimised (paper: the 121 lattice
        points).
    noise_var
        The spectrometer's noise variance per reading, ``sigma_s^2`` (> 0), named as
        ``Sensor.noise_var`` and ``GPVarianceTerm(noise_var=...)`` name it. (``spec_var``, its
        former name, is still accepted as a keyword and an attribute, with a
        ``DeprecationWarning``.)
    budget
        Energy for the steps to these points and the drills, > 0 (required).
    belief
        Data observed so far (copied; not modified). ``None``: the prior of ``GPBelief()`` (paper
        kernel, length scale 0.1, variance 1).
    drill_var
        Drill noise variance, >= 0 (paper: 1e-9), at most ``noise_var``.
    step_cost, drill_cost
        Energy of a step (1) and of a drill on top of its step (3), > 0.
    shorten
        ``True``: drills shorten the trajectory from its end (the GP-PTO coupling);
        ``False``: the trajectory is fixed and ``N * step_cost <= budget`` is required.
    candidates
        Indices that may be drilled (default: all).
    """

    points: np.ndarray
    query: np.ndarray
    # The field types are those after construction; a None default marks an argument not given
    # (__post_init__ fills it in or raises), so the typed attributes are never None.
    noise_var: float = None  # type: ignore[assignment]  # required; None so spec_var= still works
    budget: float = None  # type: ignore[assignment]  # required
    belief: GPBelief = None  # type: ignore[assignment]  # None: the prior of GPBelief()
    drill_var: float = 1e-9
    step_cost: float = 1.0
    drill_cost: float = 3.0
    shorten: bool = False
    candidates: tuple[int, ...] = None  # type: ignore[assignment]  # None: all
    spec_var: InitVar[float | None] = None  # deprecated name of noise_var

    def __post_init__(self, spec_var: float | None) -> None:
        if spec_var is not None:
            _deprecated_spec_var(stacklevel=4)  # user -> __init__ -> __post_init__ -> here
            if self.noise_var is not None:
                raise ProblemError(
                    "pass the spectrometer's noise variance once: noise_var (spec_var is its "
                    "deprecated name)."
                )
            object.__setattr__(self, "noise_var", spec_var)
        for name in ("noise_var", "budget"):
            if getattr(self, name) is None:
                raise ProblemError(f"DrillProblem needs {name} (see its docstring).")
        belief = GPBelief() if self.belief is None else self.belief
        if not isinstance(belief, GPBelief):
            raise ProblemError(
                f"belief must be a GPBelief or None (the prior), got {type(belief).__name__}."
            )
        object.__setattr__(self, "belief", belief.copy())
        object.__setattr__(self, "points", _points("points", self.points, belief.dim))
        object.__setattr__(self, "query", _points("query", self.query, belief.dim))
        spec = _positive("noise_var", self.noise_var)
        drill = _positive("drill_var", self.drill_var, allow_zero=True)
        if drill > spec:
            raise ProblemError(
                f"drill_var ({drill:g}) must not exceed noise_var ({spec:g}): the drill is the "
                "exact sensor (paper: drill_var = 1e-9)."
            )
        object.__setattr__(self, "noise_var", spec)
        object.__setattr__(self, "drill_var", drill)
        for name in ("budget", "step_cost", "drill_cost"):
            object.__setattr__(self, name, _positive(name, getattr(self, name)))
        if not isinstance(self.shorten, (bool, np.bool_)):
            raise ProblemError(f"shorten must be True or False, got {self.shorten!r}.")
        object.__setattr__(self, "shorten", bool(self.shorten))
        n = self.n_points
        if not self.shorten and n * self.step_cost > self.budget + _TOL:
            raise ProblemError(
                f"the fixed trajectory of {n} points costs {n * self.step_cost:g} > budget "
                f"{self.budget:g}; raise the budget, pass fewer points or use shorten=True."
            )
        cand = range(n) if self.candidates is None else self.candidates
        try:
            cand_t = tuple(sorted({int(c) for c in cand}))
        except (TypeError, ValueError) as exc:
            raise ProblemError(f"candidates must be integer indices, got {cand!r}.") from exc
        bad = [c for c in cand_t if not 0 <= c < n]
        if bad:
            raise ProblemError(f"candidates {bad} are outside 0..{n - 1} (one index per point).")
        object.__setattr__(self, "candidates", cand_t)

    # -- budget accounting --------------------------------------------------------------------

    @property
    def n_points(self) -> int:
        """Number of trajectory points ``N``."""
        return int(self.points.shape[0])

    def n_keep(self, k: int) -> int:
        """Points visited with ``k`` drills (``-1`` when ``k`` drills cannot be paid for)."""
        n = self.n_points
        if not self.shorten:
            ok = n * self.step_cost + k * self.drill_cost <= self.budget + _TOL
            return n if ok else -1
        left = self.budget - k * self.drill_cost
        if left < -_TOL:
            return -1
        return min(n, int(math.floor(left / self.step_cost + _TOL)))

    def is_feasible(self, drills: Iterable[int]) -> bool:
        """Whether distinct candidate ``drills`` fit the budget (and lie in the kept prefix)."""
        d = _indices(list(drills))
        if len(set(d)) != len(d) or not set(d) <= set(self.candidates):
            return False
        keep = self.n_keep(len(d))
        return keep >= 0 and all(i < keep for i in d)

    @cached_property
    def max_drills(self) -> int:
        """Largest number of drills of any feasible selection."""
        k = 0
        while True:
            keep = self.n_keep(k + 1)
            if keep < 0 or sum(c < keep for c in self.candidates) < k + 1:
                return k
            k += 1

    def energy(self, drills: Iterable[int]) -> float:
        """Energy spent by a selection: kept steps plus drills."""
        k = len(set(_indices(list(drills))))
        return self.n_keep(k) * self.step_cost + k * self.drill_cost

    def check(self, drills: Iterable[int]) -> tuple[int, ...]:
        """Sorted drills, or :class:`ProblemError` saying why they are infeasible."""
        d = tuple(sorted(_indices(list(drills))))
        if not self.is_feasible(d):
            raise ProblemError(
                f"drills {list(d)} are infeasible: they must be distinct candidates, at most "
                f"{self.max_drills} of them, inside the kept prefix of {self.n_keep(len(d))} "
                f"points (budget {self.budget:g}, step {self.step_cost:g}, drill "
                f"{self.drill_cost:g})."
            )
        return d

    # -- covariance ---------------------------------------------------------------------------

    @cached_property
    def covariance(self) -> np.ndarray:
        """Posterior covariance given the belief over ``[points; query]``, ``[N+q, N+q]``."""
        Z = np.vstack([self.points, self.query])
        try:
            _, cov = self.belief.predict(Z, full_cov=True)
        except BeliefError as exc:  # pragma: no cover - points are validated above
            raise ProblemError(f"cannot evaluate the belief at the points: {exc}") from exc
        cov.flags.writeable = False
        return cov

    @cached_property
    def prior_trace(self) -> float:
        """Summed variance at the query points before any of the trajectory's readings."""
        n = self.n_points
        return float(np.trace(self.covariance[n:, n:]))


def selection_trace(problem: DrillProblem, drills: Iterable[int] = ()) -> float:
    """``F(S)``: summed posterior variance at the query points with drills ``S`` (module docstring).

    Raises :class:`ProblemError` when the selection is infeasible.
    """
    d = problem.check(drills)
    noise = np.full(problem.n_keep(len(d)), problem.noise_var)
    noise[list(d)] = problem.drill_var
    return trace_given_noise(problem, noise)


def trace_given_noise(problem: DrillProblem, noise: np.ndarray) -> float:
    """Summed query variance after readings at the first ``len(noise)`` points with ``noise``."""
    m, n = len(noise), problem.n_points
    if m == 0:
        return problem.prior_trace
    S = problem.covariance
    A = S[:m, :m] + np.diag(noise)
    L, _ = cholesky_escalating(A, problem.belief.jitter, problem.belief.kernel.variance)
    V = tri_solve(L, np.ascontiguousarray(S[:m, n:]))
    return float(problem.prior_trace - np.einsum("ij,ij->", V, V))


@dataclass(frozen=True)
class DrillSelection:
    """Result of :func:`~aippms_opt.sensing.select_drills`.

    Attributes
    ----------
    drills
        Sorted drilled indices into ``problem.points``.
    trace
        ``F(drills)``, the summed posterior variance at the query points.
    bound
        A proven lower bound on ``min_S F(S)`` over every feasible selection (``exact``: the
        optimum itself; ``relaxed``: the convex relaxation's certified value), or ``None``.
    method
        ``"perturbation"``, ``"greedy"``, ``"relaxed"`` or ``"exact"``.
    n_keep
        Points visited (all of them unless ``shorten``).
    energy
        Energy of the selection (steps plus drills), <= the budget.
    solve_time
        Wall-clock seconds of the selection.
    info
        Method-specific diagnostics (iterations, accepted proposals, relaxed weights, ...).
    """

    drills: tuple[int, ...]
    trace: float
    bound: float | None
    method: str
    n_keep: int
    energy: float
    solve_time: float
    info: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not math.isfinite(self.trace):
            raise ProblemError(f"trace must be finite, got {self.trace!r}.")
        if self.bound is not None and not self.bound <= self.trace + 1e-8 * max(1, self.trace):
            raise ProblemError(
                f"bound {self.bound!r} exceeds the selection's trace {self.trace!r}; a lower "
                "bound cannot."
            )

    @property
    def gap(self) -> float | None:
        """``trace - bound``: how far this selection can be from the best one (None: unknown)."""
        return None if self.bound is None else max(self.trace - self.bound, 0.0)


def finish_selection(
    problem: DrillProblem,
    drills: Iterable[int],
    value: float,
    *,
    bound: float | None,
    method: str,
    t0: float,
    info: dict[str, Any],
) -> DrillSelection:
    """The :class:`DrillSelection` of ``drills`` with trace ``value``, timed from ``t0``
    (``time.perf_counter``); ``info`` gains the problem's ``prior_trace``."""
    drills = tuple(drills)
    return DrillSelection(
        drills=drills,
        trace=value,
        bound=bound,
        method=method,
        n_keep=problem.n_keep(len(drills)),
        energy=problem.energy(drills),
        solve_time=time.perf_counter() - t0,
        info={**info, "prior_trace": problem.prior_trace},
    )


def _deprecated_spec_var(stacklevel: int) -> None:
    warnings.warn(
        "DrillProblem's spec_var is now noise_var (the spectrometer's noise variance, as "
        "Sensor.noise_var and GPVarianceTerm name it); spec_var will be removed.",
        DeprecationWarning,
        stacklevel=stacklevel,
    )


def _spec_var(self: DrillProblem) -> float:
    """Deprecated name of :attr:`DrillProblem.noise_var`."""
    _deprecated_spec_var(stacklevel=3)
    return self.noise_var


# set after the class is built: as a class attribute before, dataclass would take the property
# for the default of the spec_var init argument
DrillProblem.spec_var = property(_spec_var)  # type: ignore[attr-defined]
