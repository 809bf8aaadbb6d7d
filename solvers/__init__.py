"""Interchangeable LQ/QP backends for the descent-direction subproblem (``aippms_opt.solvers``).

>>> from aippms_opt.solvers import LQProblem, solve_lq, available_solvers
>>> sol = solve_lq(problem, solver="osqp")          # doctest: +SKIP
>>> sol.z, sol.v, sol.K, sol.k, sol.status           # doctest: +SKIP

Backends (see :func:`available_solvers`): ``riccati`` (default, no bounds), ``osqp``, ``clarabel``,
``cvxpy`` (inner solver selectable) and ``casadi`` (plugin selectable). Every backend returns the
same :class:`LQSolution`, with the Riccati feedback gains attached.
"""

from .problem import LQProblem, descent_problem
from .registry import BackendInfo, available_solvers, register_solver, solve_lq, solver_info
from .riccati import riccati_gains
from .solution import LQSolution, LQSolveError, LQStatus

__all__ = [
    "LQProblem",
    "LQSolution",
    "LQStatus",
    "LQSolveError",
    "BackendInfo",
    "descent_problem",
    "solve_lq",
    "available_solvers",
    "register_solver",
    "solver_info",
    "riccati_gains",
]
