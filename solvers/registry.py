"""One function, many backends: the solver registry and :func:`solve_lq`.

Every backend is a module with ``check_options(options) -> dict`` (unknown names raise
:class:`CapabilityError`) and ``solve(problem, warm_start, settings) -> LQSolution``. The registry
below declares each backend's capabilities; which backends are *available* is derived from what
imports, never kept by hand.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from types import ModuleType
from typing import Any

import numpy as np

from aippms_opt.errors import CapabilityError, ProblemError, SolverNotAvailableError

from .problem import (
    CONSTRAINT_KINDS,
    DEFAULT_BALL_SIDES,
    LQProblem,
    ball_as_polygon,
    polygon_rows,
)
from .solution import LQSolution, LQSolveError, LQStatus

__all__ = [
    "BackendInfo",
    "available_solvers",
    "capable_solvers",
    "check_capabilities",
    "check_solver_options",
    "register_solver",
    "solver_info",
    "solve_lq",
]


@dataclass(frozen=True)
class BackendInfo:
    """What a backend can do.

    Attributes
    ----------
    name : str
        Registry name (lowercase), the ``solver=`` argument of :func:`solve_lq`.
    module : str
        Module implementing it, relative to this package.
    requires : tuple of str
        Packages it imports (install hint on failure).
    bounds : bool
        Handles box bounds on the controls.
    warm_start : bool
        Uses a warm start (other backends ignore one).
    native_gains : bool
        Produces the feedback gains itself; otherwise they come from a Riccati pass on the same
        ``A, B, Q, R``.
    description : str
        One line for listings.
    linear : bool
        Handles the linear rows ``E_t v_t <= e_t`` and ``F_t z_t <= f_t``.
    soc : str
        How it takes the norm ball ``|v_t - c_t| <= rho_t``: ``"native"`` (a second-order cone),
        ``"polygon"`` (the inscribed regular polygon of ``ball_sides`` sides, conservative by
        ``1 - cos(pi / ball_sides)`` of the radius; needs ``linear``) or ``"none"``.
    """

    name: str
    module: str
    requires: tuple[str, ...]
    bounds: bool
    warm_start: bool
    native_gains: bool
    description: str
    linear: bool = False
    soc: str = "none"

    @property
    def box(self) -> bool:
        """Handles box bounds on the controls (the same as ``bounds``)."""
        return self.bounds

    def handles(self, kind: str) -> bool:
        """Whether the backend takes constraint ``kind`` ("box", "linear" or "soc")."""
        if kind == "box":
            return self.bounds
        if kind == "linear":
            return self.linear
        if kind == "soc":
            return self.soc in ("native", "polygon")
        raise ProblemError(f"unknown constraint kind {kind!r}; kinds are {CONSTRAINT_KINDS}")


_REGISTRY: dict[str, BackendInfo] = {
    info.name: info
    for info in (
        BackendInfo(
            "riccati", ".riccati", ("scipy",), False, False, True,
            "backward Riccati sweep and banded forward rollout (numpy/LAPACK); no constraints",
        ),
        BackendInfo(
            "osqp", ".osqp_backend", ("osqp",), True, True, False,
            "sparse QP through OSQP's own API, set up once per pattern, updated, warm-started",
            linear=True, soc="polygon",
        ),
        BackendInfo(
            "clarabel", ".clarabel_backend", ("clarabel",), True, False, False,
            "sparse conic program through Clarabel (interior point), set up once, updated",
            linear=True, soc="native",
        ),
        BackendInfo(
            "cvxpy", ".cvxpy_backend", ("cvxpy",), True, True, False,
            "DPP-parametrised cvxpy problem built once per shape; inner solver selectable",
            linear=True, soc="native",
        ),
        BackendInfo(
            "casadi", ".casadi_backend", ("casadi",), True, True, False,
            "CasADi conic (qpsol) Function built once per pattern; plugin selectable",
            linear=True, soc="polygon",
        ),
        BackendInfo(
            "piqp", ".piqp_backend", ("piqp",), True, False, False,
            "PIQP proximal interior point, stage-wise variables, multistage KKT solver",
            linear=True, soc="polygon",
        ),
    )
}  # fmt: skip

_loaded: dict[str, ModuleType | Exception] = {}


def _load(name: str) -> ModuleType:
    """Import a backend module once; raise SolverNotAvailableError if its package is missing."""
    info = solver_info(name)
    if name not in _loaded:
        try:
            _loaded[name] = importlib.import_module(info.module, __package__)
        except ImportError as exc:
            _loaded[name] = exc
    mod = _loaded[name]
    if isinstance(mod, Exception):
        others = ", ".join(n for n in available_solvers() if n != name) or "none"
        raise SolverNotAvailableError(
            f"solver {name!r} needs the package(s) {', '.join(info.requires)}, which do not import "
            f"here ({mod}). Install with `pip install {' '.join(info.requires)}`, or use one of "
            f"the available solvers: {others}"
        ) from mod
    return mod


def register_solver(
    name: str,
    backend: Any,
    *,
    bounds: bool = False,
    warm_start: bool = False,
    native_gains: bool = False,
    description: str = "user backend",
    replace: bool = False,
    linear: bool = False,
    soc: str = "none",
) -> BackendInfo:
    """Add a backend of your own under ``name``; :func:`solve_lq` and ``optimize`` then take it.

    Parameters
    ----------
    name : str
        Lowercase registry name (the ``solver=`` argument).
    backend : module or object
        Anything with ``check_options(options: dict) -> dict`` (raise :class:`CapabilityError` on
        unknown names) and ``solve(problem, warm_start, settings) -> LQSolution``, where
        ``warm_start`` is ``None`` or a pair ``(z, v)``. Gains for the projection step can come from
        :func:`aippms_opt.solvers.riccati_gains` on the same ``A, B, Q, R``.
    bounds, warm_start, native_gains, linear : bool
        Declared capabilities (see :class:`BackendInfo`); a problem with bounds is refused unless
        ``bounds`` is True, one with linear rows unless ``linear`` is True.
    soc : {"none", "native", "polygon"}
        How the backend takes a norm ball: with ``"polygon"`` :func:`solve_lq` hands it the
        problem with the ball replaced by polygon rows (so it needs ``linear``).
    description : str
        One line for listings.
    replace : bool
        Allow re-registering an existing name.
    """
    if not isinstance(name, str) or not name or name != name.lower() or not name.isidentifier():
        raise ProblemError(f"solver names are lowercase identifiers (e.g. 'my_qp'), got {name!r}")
    if name in _REGISTRY and not replace:
        raise ProblemError(
            f"a solver named {name!r} is already registered; pass replace=True to override it"
        )
    missing = [a for a in ("check_options", "solve") if not callable(getattr(backend, a, None))]
    if missing:
        raise ProblemError(
            f"backend for {name!r} lacks {', '.join(missing)}; a backend provides "
            "check_options(options) -> dict and solve(problem, warm_start, settings) -> LQSolution"
        )
    if soc not in ("none", "native", "polygon") or (soc == "polygon" and not linear):
        raise ProblemError(
            f"soc must be 'none', 'native' or 'polygon' (the last needs linear=True); got {soc!r}"
        )
    info = BackendInfo(
        name,
        getattr(backend, "__name__", type(backend).__name__),
        (),
        bool(bounds),
        bool(warm_start),
        bool(native_gains),
        description,
        bool(linear),
        soc,
    )
    _REGISTRY[name] = info
    _loaded[name] = backend
    return info


def solver_info(name: str) -> BackendInfo:
    """The declared capabilities of a backend.

    Raises
    ------
    SolverNotAvailableError
        If ``name`` is not a registered backend (the message lists the known names).
    """
    if not isinstance(name, str) or name.lower() not in _REGISTRY:
        raise SolverNotAvailableError(
            f"unknown solver {name!r}; known solvers are {', '.join(_REGISTRY)} "
            f"(installed here: {', '.join(available_solvers())})"
        )
    return _REGISTRY[name.lower()]


def available_solvers() -> tuple[str, ...]:
    """Names of the registered backends whose packages import, in registry order."""
    names = []
    for name, info in _REGISTRY.items():
        if name not in _loaded:
            try:
                _loaded[name] = importlib.import_module(info.module, __package__)
            except ImportError as exc:
                _loaded[name] = exc
        if not isinstance(_loaded[name], Exception):
            names.append(name)
    return tuple(names)


def _warm_start_arrays(problem: LQProblem, warm_start: Any) -> tuple[np.ndarray, np.ndarray]:
    if isinstance(warm_start, LQSolution):
        z, v = warm_start.z, warm_start.v
    elif isinstance(warm_start, tuple | list) and len(warm_start) == 2:
        z, v = (np.asarray(x, dtype=np.float64) for x in warm_start)
    else:
        raise ProblemError(
            "warm_start must be an LQSolution or a pair (z [T+1, n], v [T, m]); "
            f"got {type(warm_start).__name__}"
        )
    T, n, m = problem.T, problem.n, problem.m
    if z.shape != (T + 1, n) or v.shape != (T, m):
        raise ProblemError(
            f"warm_start has shapes z {z.shape}, v {v.shape}; this problem needs "
            f"z {(T + 1, n)} and v {(T, m)}"
        )
    if not (np.isfinite(z).all() and np.isfinite(v).all()):
        raise ProblemError("warm_start has non-finite entries")
    return z, v


_WHAT = {
    "box": "finite bounds v_min/v_max on v",
    "linear": "linear rows E v <= e or F z <= f",
    "soc": "a norm ball |v_t - c_t| <= rho_t (a second-order cone)",
}


def capable_solvers(kinds: Any) -> tuple[str, ...]:
    """The available backends that take every constraint kind in ``kinds``."""
    kinds = tuple(kinds)
    return tuple(n for n in available_solvers() if all(_REGISTRY[n].handles(k) for k in kinds))


def check_capabilities(solver: str, kinds: Any) -> None:
    """Raise :class:`CapabilityError`, naming the backends that can, if ``solver`` cannot take
    every constraint kind in ``kinds`` (a subset of "box", "linear", "soc")."""
    info = solver_info(solver)
    missing = [k for k in CONSTRAINT_KINDS if k in set(kinds) and not info.handles(k)]
    if missing:
        capable = capable_solvers(kinds)
        raise CapabilityError(
            f"solver {info.name!r} cannot take {'; '.join(_WHAT[k] for k in missing)}, which "
            f"this problem has; use one of {', '.join(capable) or 'none installed'} (they take "
            f"every constraint kind present: {', '.join(sorted(kinds))})"
        )


def check_solver_options(name: str, options: dict[str, Any] | Any) -> dict[str, Any]:
    """The options ``solve_lq(..., solver=name, **options)`` would hand its backend, checked
    now: the backend's defaults merged in, ``ball_sides`` checked and taken out.

    Raises
    ------
    SolverNotAvailableError
        For an unknown name or a backend whose package is missing.
    CapabilityError
        For options the backend does not take (the message lists those it does).
    ProblemError
        For a ``ball_sides`` that is not an integer >= 3.
    """
    info = solver_info(name)
    options = dict(options)
    polygon_rows(options.pop("ball_sides", DEFAULT_BALL_SIDES))
    return _load(info.name).check_options(options)


def solve_lq(
    problem: LQProblem,
    *,
    solver: str = "riccati",
    warm_start: LQSolution | tuple[np.ndarray, np.ndarray] | None = None,
    raise_on_failure: bool = True,
    **options: Any,
) -> LQSolution:
    """Solve an LQ problem with the named backend.

    Parameters
    ----------
    problem : LQProblem
        The problem (validated when it was built).
    solver : str, default "riccati"
        A name from :func:`available_solvers`.
    warm_start : LQSolution or (z, v), optional
        A starting point, used by backends that declare ``warm_start`` and ignored by the others
        (Riccati is direct; Clarabel is an interior-point method).
    raise_on_failure : bool, default True
        Raise :class:`LQSolveError` when the status is infeasible, max iterations or solver
        error. With False the solution is returned with its status (``z``, ``v`` may be NaN).
        An ``INACCURATE`` solution is always returned, flagged as such.
    **options
        Backend settings (e.g. ``eps_abs`` for OSQP, ``inner`` for cvxpy, ``plugin`` for CasADi);
        unknown names raise :class:`CapabilityError` listing the accepted ones. Every backend also
        takes ``ball_sides`` (default 16): the sides of the inscribed polygon that a backend with
        ``soc="polygon"`` solves in place of a norm ball, conservative by
        ``1 - cos(pi / ball_sides)`` of the radius (1.9 % at 16 sides); native backends ignore it.

    Returns
    -------
    LQSolution

    Raises
    ------
    ProblemError
        If ``problem`` is not an LQProblem or ``warm_start`` does not fit it.
    SolverNotAvailableError
        For an unknown name or a backend whose package is missing.
    CapabilityError
        Before solving, for a constraint kind the backend cannot take (the message names the
        backends that can), or for unknown options.
    LQSolveError
        If the backend returned no usable solution (and ``raise_on_failure``).
    """
    if not isinstance(problem, LQProblem):
        raise ProblemError(f"solve_lq needs an LQProblem; got {type(problem).__name__}")
    info = solver_info(solver)
    check_capabilities(info.name, problem.constraint_kinds)
    sides = options.pop("ball_sides", DEFAULT_BALL_SIDES)
    polygon_rows(sides)  # checks it (an integer >= 3) whether or not a ball is present
    if problem.has_ball and info.soc == "polygon":
        problem = ball_as_polygon(problem, sides)
    backend = _load(info.name)
    settings = backend.check_options(options)
    ws = None if warm_start is None else _warm_start_arrays(problem, warm_start)
    solution = backend.solve(problem, ws, settings)
    if raise_on_failure and not solution.ok:
        others = ", ".join(n for n in available_solvers() if n != info.name)
        if solution.status is LQStatus.INFEASIBLE:
            advice = (
                "the constraints admit no solution: check that the bounds, the rows E v <= e and "
                "F z <= f (a row at t = 0 must hold at z0) and the ball can hold together"
            )
        else:
            advice = f"loosen or raise its limits (e.g. max_iter), or try another solver ({others})"
        raise LQSolveError(
            f"solver {info.name!r} returned status {solution.status.value!r} after "
            f"{solution.iterations} iterations; {advice}. Pass raise_on_failure=False to inspect "
            "the result.",
            solution=solution,
        )
    return solution
