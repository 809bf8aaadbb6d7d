"""Interchangeable LQ/QP backends for the descent-direction subproblem (``aippms_opt.solvers``).

>>> from aippms_opt.solvers import LQProblem, solve_lq, available_solvers
>>> sol = solve_lq(problem, solver="osqp")          # doctest: +SKIP
>>> sol.z, sol.v, sol.K, sol.k, sol.status           # doctest: +SKIP

Backends (see :func:`available_solvers`): ``riccati`` (default, no constraints), ``osqp``,
``clarabel``, ``cvxpy`` (inner solver selectable), ``casadi`` (plugin selectable) and ``piqp``
(multistage interior point). Constraints: box bounds, linear rows on controls and states, and a
norm ball on the controls (native in clarabel and cvxpy, an inscribed polygon in the others).
Every backend returns the same :class:`LQSolution`, with the Riccati feedback gains attached.
"""

from .problem import LQProblem, ball_as_polygon, descent_problem, polygon_rows
from .registry import (
    BackendInfo,
    available_solvers,
    capable_solvers,
    check_capabilities,
    check_solver_options,
    register_solver,
    solve_lq,
    solver_info,
)
from .riccati import riccati_gains
from .solution import LQSolution, LQSolveError, LQStatus

__all__ = [
    "LQProblem",
    "LQSolution",
    "LQStatus",
    "LQSolveError",
    "BackendInfo",
    "descent_problem",
    "ball_as_polygon",
    "polygon_rows",
    "capable_solvers",
    "check_capabilities",
    "check_solver_options",
    "solve_lq",
    "available_solvers",
    "register_solver",
    "solver_info",
    "riccati_gains",
]
