"""The result of an LQ solve, its status vocabulary and the error raised on failure."""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from aippms_opt.errors import SolverError

__all__ = ["LQStatus", "LQSolution", "LQSolveError"]


class LQStatus(str, enum.Enum):
    """The one status vocabulary shared by every backend.

    ``OPTIMAL`` and ``INACCURATE`` carry a usable solution (``LQSolution.ok``); an inaccurate solve
    is always reported as ``INACCURATE``, never as ``OPTIMAL``. A solver's time limit is reported as
    ``MAX_ITERATIONS`` (a work limit was reached before convergence).
    """

    OPTIMAL = "optimal"
    INACCURATE = "inaccurate"
    INFEASIBLE = "infeasible"
    MAX_ITERATIONS = "max_iterations"
    SOLVER_ERROR = "solver_error"

    def __str__(self) -> str:
        return self.value

    @property
    def ok(self) -> bool:
        """Whether a solution with this status may be used."""
        return self in (LQStatus.OPTIMAL, LQStatus.INACCURATE)


def _frozen(name: str, value: Any, shape: tuple[int, ...] | None) -> np.ndarray | None:
    if value is None:
        return None
    arr = np.asarray(value, dtype=np.float64)
    if shape is not None and arr.shape != shape:
        raise SolverError(f"LQSolution.{name} has shape {arr.shape}; expected {shape}")
    if arr.flags.writeable:  # copy so that no caller-held reference can change the solution
        arr = arr.copy()
        arr.flags.writeable = False
    return arr


@dataclass(frozen=True, eq=False)
class LQSolution:
    """The solution of an :class:`~aippms_opt.solvers.LQProblem`.

    Attributes
    ----------
    z : array ``[T+1, n]``
        Optimal states (``z[0] == problem.z0``).
    v : array ``[T, m]``
        Optimal controls.
    status : LQStatus
        Outcome in the shared vocabulary.
    objective : float
        The problem's cost at ``(z, v)``, computed the same way for every backend
        (:meth:`LQProblem.objective`, constant terms included).
    solver : str
        Registry name of the backend that produced it.
    iterations : int
        Iterations the backend reported (1 for the direct Riccati pass).
    solve_time : float
        Wall-clock seconds spent in ``solve_lq`` (setup or update included).
    K : array ``[T, m, n]`` or None
        LQR feedback gains, ``v_t = K_t z_t + k_t`` with ``K_t = -(R_t + B_t' P_{t+1} B_t)^{-1}
        B_t' P_{t+1} A_t``. QP backends obtain them from a Riccati pass on the same ``A, B, Q, R``
        (these are the unconstrained gains even when bounds are active).
    k : array ``[T, m]`` or None
        Affine feedback terms. Always ``v - K z`` along the returned solution, so the policy
        reproduces it; for an unconstrained problem this equals the Riccati feedforward term.
    P : array ``[T+1, n, n]`` or None
        Cost-to-go Hessians of the unconstrained problem (``P[T] = Q[T]``).
    raw : Any
        The backend's own result object (for inspection; not part of the contract).
    """

    z: np.ndarray
    v: np.ndarray
    status: LQStatus
    objective: float
    solver: str
    iterations: int = 0
    solve_time: float = 0.0
    K: np.ndarray | None = None
    k: np.ndarray | None = None
    P: np.ndarray | None = None
    raw: Any = field(default=None, repr=False)

    def __post_init__(self) -> None:
        put = object.__setattr__
        z = _frozen("z", self.z, None)
        v = _frozen("v", self.v, None)
        if z is None or v is None or z.ndim != 2 or v.ndim != 2 or z.shape[0] != v.shape[0] + 1:
            shapes = f"{np.shape(self.z)} and {np.shape(self.v)}"
            raise SolverError(f"LQSolution needs z [T+1, n] and v [T, m]; got {shapes}")
        (T, m), n = v.shape, z.shape[1]
        put(self, "z", z)
        put(self, "v", v)
        put(self, "K", _frozen("K", self.K, (T, m, n)))
        put(self, "k", _frozen("k", self.k, (T, m)))
        put(self, "P", _frozen("P", self.P, (T + 1, n, n)))
        put(self, "status", LQStatus(self.status))
        put(self, "objective", float(self.objective))
        put(self, "iterations", int(self.iterations))
        put(self, "solve_time", float(self.solve_time))

    @property
    def ok(self) -> bool:
        """Whether the solution may be used (status optimal or inaccurate)."""
        return self.status.ok


class LQSolveError(SolverError):
    """A backend returned no usable solution; ``status`` and ``solution`` say what it returned."""

    def __init__(self, message: str, solution: LQSolution | None = None) -> None:
        super().__init__(message)
        self.solution = solution
        self.status = None if solution is None else solution.status
