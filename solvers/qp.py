"""The LQ problem as one sparse QP, shared by the QP backends.

The decision vector stacks the states and then the controls,
``x = [z_0, ..., z_T, v_0, ..., v_{T-1}]`` (length ``(T+1) n + T m``), and

    minimise 1/2 x' H x + c' x,   H = blockdiag(Q_0 .. Q_T, R_0 .. R_{T-1}),  c = [q; r]
    subject to  z_0 = z0,   z_{t+1} - A_t z_t - B_t v_t = 0           ((T+1) n equality rows)
                optional rows  +v_i  (upper or two-sided bounds),  -v_i  (lower bounds),
                then the control rows E_t v_t (T p), the state rows F_t z_t ((T+1) r), and per
                stage the m + 1 rows (0; -v_t) of a second-order cone (the ball, in Clarabel's
                ``b - A x`` in the cone form: (rho_t; v_t - c_t)).

Sparsity patterns are built once per shape and bound mask (explicit zeros kept, so the pattern is
fixed however the data change); each stored entry remembers which problem value it holds (``src``),
so new data is a single gather ``values[src]`` in the solver's own CSC order.
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .problem import LQProblem
from .riccati import cached_gains, linear_recursion
from .solution import LQSolution, LQStatus

__all__ = ["Pattern", "cost_pattern", "constraint_pattern", "finish"]


@dataclass(frozen=True, eq=False)
class Pattern:
    """A fixed CSC sparsity pattern whose entries are gathered from a value vector."""

    shape: tuple[int, int]
    indptr: np.ndarray
    indices: np.ndarray
    src: np.ndarray

    @classmethod
    def from_entries(
        cls, rows: np.ndarray, cols: np.ndarray, src: np.ndarray, shape: tuple[int, int]
    ) -> Pattern:
        rows, cols, src = (np.asarray(x, dtype=np.int64).ravel() for x in (rows, cols, src))
        order = np.lexsort((rows, cols))  # column-major, rows ascending within a column
        indptr = np.zeros(shape[1] + 1, dtype=np.int64)
        np.cumsum(np.bincount(cols, minlength=shape[1]), out=indptr[1:])
        return cls(shape, indptr, rows[order], src[order])

    @property
    def nnz(self) -> int:
        return int(self.src.size)

    def data(self, values: np.ndarray) -> np.ndarray:
        """The stored entries, in CSC order, for the value vector ``values``."""
        return values[self.src]

    def entries(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``rows, cols, src`` of the stored entries (CSC order)."""
        cols = np.repeat(np.arange(self.shape[1]), np.diff(self.indptr))
        return self.indices, cols, self.src

    def remapped(self, row_map: np.ndarray, col_map: np.ndarray, shape: tuple[int, int]) -> Pattern:
        """The pattern with row ``i`` moved to ``row_map[i]`` and column ``j`` to ``col_map[j]``;
        entries whose row maps to -1 are dropped (a row slice, a reordering of variables)."""
        rows, cols, src = self.entries()
        new_rows = row_map[rows]
        keep = new_rows >= 0
        return Pattern.from_entries(new_rows[keep], col_map[cols[keep]], src[keep], shape)

    def csc(self, data: np.ndarray) -> sp.csc_matrix:
        """The matrix whose stored entries (CSC order) are ``data``; explicit zeros kept."""
        return sp.csc_matrix((data, self.indices, self.indptr), shape=self.shape)


def sizes(T: int, n: int, m: int) -> tuple[int, int]:
    """Number of state entries and of decision variables."""
    nz = (T + 1) * n
    return nz, nz + T * m


@functools.lru_cache(maxsize=64)
def cost_pattern(T: int, n: int, m: int, upper: bool) -> Pattern:
    """Pattern of ``H`` (upper triangle only if ``upper``); values are ``cost_values``."""
    nz, N = sizes(T, n, m)
    entries = []
    for blocks, k, off, val_off in ((T + 1, n, 0, 0), (T, m, nz, (T + 1) * n * n)):
        t, i, j = np.meshgrid(np.arange(blocks), np.arange(k), np.arange(k), indexing="ij")
        keep = (i <= j) if upper else np.ones_like(i, dtype=bool)
        rows, cols = off + t * k + i, off + t * k + j
        src = val_off + t * k * k + i * k + j
        entries.append((rows[keep], cols[keep], src[keep]))
    rows, cols, src = (np.concatenate(x) for x in zip(*entries, strict=True))
    return Pattern.from_entries(rows, cols, src, (N, N))


@functools.lru_cache(maxsize=64)
def stage_order(T: int, n: int, m: int) -> np.ndarray:
    """``pos[j]``: the position of variable ``j`` of ``[z_0..z_T, v_0..v_{T-1}]`` in the stage-wise
    order ``[z_0, v_0, z_1, v_1, ..., z_T]`` that multistage (structure-exploiting) solvers need."""
    nz, N = sizes(T, n, m)
    pos = np.empty(N, dtype=np.int64)
    t, i = np.divmod(np.arange(nz), n)
    pos[:nz] = t * (n + m) + i
    t, k = np.divmod(np.arange(N - nz), m)
    pos[nz:] = t * (n + m) + n + k
    return pos


def cost_values(problem: LQProblem) -> np.ndarray:
    return np.concatenate((problem.Q.ravel(), problem.R.ravel()))


def linear_cost(problem: LQProblem) -> np.ndarray:
    return np.concatenate((problem.q.ravel(), problem.r.ravel()))


@functools.lru_cache(maxsize=64)
def constraint_pattern(
    T: int, n: int, m: int, plus: bytes, minus: bytes, p: int = 0, r: int = 0, ball: bool = False
) -> Pattern:
    """Pattern of the dynamics rows, then ``+v_i`` rows for ``plus``, ``-v_i`` for ``minus``,
    ``p`` control rows and ``r`` state rows per stage, and the cone rows of a ball.

    ``plus`` and ``minus`` are the ``int64`` bytes of flat indices into ``v [T, m]``. The value
    vector is ``constraint_values`` = ``[1, -1, -A.ravel(), -B.ravel(), E.ravel(), F.ravel()]``.
    """
    nz, N = sizes(T, n, m)
    plus_idx = np.frombuffer(plus, dtype=np.int64)
    minus_idx = np.frombuffer(minus, dtype=np.int64)
    a_off, b_off = 2, 2 + T * n * n
    # identity on z_0 .. z_T (row block t <-> z_t), src 0 (= +1)
    eye = np.arange(nz)
    rows, cols, src = [eye], [eye], [np.zeros(nz, dtype=np.int64)]
    t, i, j = np.meshgrid(np.arange(T), np.arange(n), np.arange(n), indexing="ij")
    rows.append((t + 1) * n + i)
    cols.append(t * n + j)
    src.append(a_off + t * n * n + i * n + j)
    t, i, k = np.meshgrid(np.arange(T), np.arange(n), np.arange(m), indexing="ij")
    rows.append((t + 1) * n + i)
    cols.append(nz + t * m + k)
    src.append(b_off + t * n * m + i * m + k)
    n_plus, n_minus = plus_idx.size, minus_idx.size
    rows += [nz + np.arange(n_plus), nz + n_plus + np.arange(n_minus)]
    cols += [nz + plus_idx, nz + minus_idx]
    src += [np.zeros(n_plus, dtype=np.int64), np.ones(n_minus, dtype=np.int64)]
    base = nz + n_plus + n_minus
    e_off = b_off + T * n * m
    f_off = e_off + T * p * m
    t, i, k = np.meshgrid(np.arange(T), np.arange(p), np.arange(m), indexing="ij")
    rows.append(base + t * p + i)
    cols.append(nz + t * m + k)
    src.append(e_off + t * p * m + i * m + k)
    base += T * p
    t, i, j = np.meshgrid(np.arange(T + 1), np.arange(r), np.arange(n), indexing="ij")
    rows.append(base + t * r + i)
    cols.append(t * n + j)
    src.append(f_off + t * r * n + i * n + j)
    base += (T + 1) * r
    if ball:  # row t (m + 1) holds nothing (the radius); then -v_t
        tb, kb = np.meshgrid(np.arange(T), np.arange(m), indexing="ij")
        rows.append(base + tb * (m + 1) + 1 + kb)
        cols.append(nz + tb * m + kb)
        src.append(np.ones_like(tb))
        base += T * (m + 1)
    r_all, c_all, s_all = (np.concatenate([x.ravel() for x in part]) for part in (rows, cols, src))
    return Pattern.from_entries(r_all, c_all, s_all, (base, N))


def constraint_values(problem: LQProblem) -> np.ndarray:
    parts = [np.array([1.0, -1.0]), -problem.A.ravel(), -problem.B.ravel()]
    if problem.E is not None:
        parts.append(problem.E.ravel())
    if problem.F is not None:
        parts.append(problem.F.ravel())
    return np.concatenate(parts)


def row_shape(problem: LQProblem) -> tuple[int, int, bool]:
    """``(p, r, ball)``: the rows per stage of the pattern beyond the dynamics and bounds."""
    return problem.p_rows, problem.r_rows, problem.has_ball


def linear_rhs(problem: LQProblem) -> np.ndarray:
    """Upper limits of the control rows then the state rows: ``[e.ravel(), f.ravel()]``."""
    parts = [np.zeros(0)]
    if problem.e is not None:
        parts.append(problem.e.ravel())
    if problem.f is not None:
        parts.append(problem.f.ravel())
    return np.concatenate(parts)


def ball_rhs(problem: LQProblem) -> np.ndarray:
    """``b`` of the cone rows: per stage ``(rho_t, -c_t)`` (so ``b - A x = (rho_t, v_t - c_t)``)."""
    c, rho = problem.ball_center, problem.ball_radius
    if c is None or rho is None:
        return np.zeros(0)
    return np.concatenate((rho[:, None], -c), axis=1).ravel()


def dynamics_rhs(problem: LQProblem) -> np.ndarray:
    """Right-hand side of the equality rows: ``[z0, 0, ..., 0]``."""
    return np.concatenate((problem.z0, np.zeros(problem.T * problem.n)))


def flat_bounds(problem: LQProblem) -> tuple[np.ndarray, np.ndarray]:
    """The bounds ``lo, hi`` flattened to ``[T m]``, with infinities where absent."""
    lo, hi = problem.bounds()
    return lo.ravel(), hi.ravel()


def index_key(mask: np.ndarray) -> bytes:
    """The ``int64`` bytes of the flat indices where ``mask`` holds (a hashable cache key)."""
    return np.flatnonzero(mask).astype(np.int64).tobytes()


def stack(z: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.concatenate((np.ravel(z), np.ravel(v)))


def dual_estimate(
    problem: LQProblem, z: np.ndarray, v: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Multipliers that make ``(z, v)`` stationary: ``H x + c + A' y = 0`` in OSQP's convention.

    For the dynamics rows (costates) ``y_T = -(Q_T z_T + q_T)`` and
    ``y_t = A_t' y_{t+1} - (Q_t z_t + q_t)``; for the control rows, the residual of stationarity in
    ``v``: ``mu_t = B_t' y_{t+1} - (R_t v_t + r_t)`` (zero where no bound is active). Returns
    ``y [(T+1) n]`` and ``mu [T, m]``; with the optimal ``(z, v)`` these are the optimal duals.
    """
    grad_z = np.einsum("tij,tj->ti", problem.Q, z) + problem.q
    y_rev = linear_recursion(np.swapaxes(problem.A, 1, 2)[::-1], -grad_z[-2::-1], -grad_z[-1])
    y = y_rev[::-1]
    mu = np.einsum("tji,tj->ti", problem.B, y[1:]) - (
        np.einsum("tij,tj->ti", problem.R, v) + problem.r
    )
    return y.ravel(), mu


def finish(
    problem: LQProblem,
    x: np.ndarray | None,
    status: LQStatus,
    *,
    solver: str,
    iterations: int,
    t0: float,
    raw: object,
) -> LQSolution:
    """Unstack a QP solution and attach the Riccati gains of the same ``A, B, Q, R``.

    ``k = v - K z`` makes the affine policy reproduce the returned solution exactly. A missing or
    non-finite ``x`` turns a usable status into ``SOLVER_ERROR`` (``z``, ``v`` are then NaN).
    """
    T, n, m = problem.T, problem.n, problem.m
    nz, N = sizes(T, n, m)
    if x is None or np.shape(x) != (N,) or not np.isfinite(x).all():
        if status.ok:
            status = LQStatus.SOLVER_ERROR
        x = np.full(N, np.nan)
    z = np.asarray(x[:nz], dtype=np.float64).reshape(T + 1, n)
    v = np.asarray(x[nz:], dtype=np.float64).reshape(T, m)
    gains = cached_gains(problem)
    k = v - np.einsum("tij,tj->ti", gains.K, z[:-1])
    z, v = z.copy(), v.copy()  # own the data (x may be a view of a solver's buffer)
    for arr in (z, v, k):  # freezing them spares LQSolution another copy
        arr.flags.writeable = False
    return LQSolution(
        z=z,
        v=v,
        status=status,
        objective=problem.objective(z, v) if status.ok else np.nan,
        solver=solver,
        iterations=iterations,
        solve_time=time.perf_counter() - t0,
        K=gains.K,
        k=k,
        P=gains.P,
        raw=raw,
    )
