"""Riccati backend: backward sweep for the gains, banded triangular solves for the rest.

The unconstrained LQ problem (see :mod:`.problem`) is solved by dynamic programming. With the
cost-to-go ``V_t(z) = 1/2 z' P_t z + p_t' z + const`` and, for each t (backward from ``P_T = Q_T``):

    H_t = R_t + B_t' P_{t+1} B_t,          G_t = B_t' P_{t+1} A_t
    K_t = -H_t^{-1} G_t,                   P_t = Q_t + A_t' P_{t+1} A_t + G_t' K_t
    k_t = -H_t^{-1} (r_t + B_t' p_{t+1}),  p_t = q_t + K_t' r_t + (A_t + B_t K_t)' p_{t+1}

and the rollout ``z_{t+1} = (A_t + B_t K_t) z_t + B_t k_t``, ``v_t = K_t z_t + k_t``.

Only the gain sweep (``H, K, P``) is nonlinear and sequential; it depends on ``A, B, Q, R`` alone
and is cached by content, since the optimiser re-solves with the same dynamics and Hessians and new
linear terms every iteration. For ``n = m = 2`` it runs on Python floats with the explicit 2x2
inverse (numpy costs a microsecond per call on a 2x2 block, more than the arithmetic). The two
linear recursions (for ``p`` and for ``z``) are unit block-bidiagonal systems, solved in one LAPACK
banded triangular solve each (``dtbtrs``), and everything else is batched over the horizon.
"""

from __future__ import annotations

import functools
import time
from typing import Any, NamedTuple

import numpy as np
from scipy.linalg.lapack import dtbtrs

from aippms_opt.errors import ProblemError, SolverError

from .cache import SetupCache
from .options import merge_options
from .problem import LQProblem
from .solution import LQSolution, LQStatus

__all__ = ["riccati_gains", "solve_riccati"]

GAIN_CACHE_SIZE = 32


class Gains(NamedTuple):
    """Everything the sweep yields that depends on ``A, B, Q, R`` only (read-only arrays)."""

    K: np.ndarray  # [T, m, n] feedback gains
    P: np.ndarray  # [T+1, n, n] cost-to-go Hessians
    M: np.ndarray  # [T, n, n] closed loop A_t + B_t K_t
    S: np.ndarray  # [T, m, n] H_t^{-1} B_t'
    Hinv: np.ndarray  # [T, m, m]
    #: LAPACK band storage of the two linear recursions of :func:`solve_riccati` (``p`` backward
    #: with ``M_t'``, ``z`` forward with ``M_t``); they depend on the gains alone, so they are
    #: built once with them (None: built per solve)
    band_p: np.ndarray | None = None
    band_z: np.ndarray | None = None


def _sweep_2x2(
    A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray
) -> tuple[list, list, list]:
    """Gain sweep for n = m = 2 on Python floats; returns K [T,4], P [T+1,4], Hinv [T,4] lists."""
    T = B.shape[0]
    Al, Bl = A.reshape(T, 4).tolist(), B.reshape(T, 4).tolist()
    Ql, Rl = Q.reshape(T + 1, 4).tolist(), R.reshape(T, 4).tolist()
    P00, P01, _, P11 = Ql[T]
    Ks: list = [None] * T
    Ps: list = [None] * (T + 1)
    Hs: list = [None] * T
    Ps[T] = (P00, P01, P01, P11)
    for t in range(T - 1, -1, -1):
        a00, a01, a10, a11 = Al[t]
        b00, b01, b10, b11 = Bl[t]
        # X = P B
        x00, x01 = P00 * b00 + P01 * b10, P00 * b01 + P01 * b11
        x10, x11 = P01 * b00 + P11 * b10, P01 * b01 + P11 * b11
        r00, r01, r10, r11 = Rl[t]
        # H = R + B' X (symmetric part of R; R is symmetric to round-off)
        h00 = r00 + b00 * x00 + b10 * x10
        h01 = 0.5 * (r01 + r10) + b00 * x01 + b10 * x11
        h11 = r11 + b01 * x01 + b11 * x11
        # G = X' A
        g00, g01 = x00 * a00 + x10 * a10, x00 * a01 + x10 * a11
        g10, g11 = x01 * a00 + x11 * a10, x01 * a01 + x11 * a11
        det = h00 * h11 - h01 * h01
        i00, i01, i11 = h11 / det, -h01 / det, h00 / det
        K00, K01 = -(i00 * g00 + i01 * g10), -(i00 * g01 + i01 * g11)
        K10, K11 = -(i01 * g00 + i11 * g10), -(i01 * g01 + i11 * g11)
        # P <- Q + A' P A + G' K, with Y = P A
        y00, y01 = P00 * a00 + P01 * a10, P00 * a01 + P01 * a11
        y10, y11 = P01 * a00 + P11 * a10, P01 * a01 + P11 * a11
        q00, q01, q10, q11 = Ql[t]
        P00 = q00 + a00 * y00 + a10 * y10 + g00 * K00 + g10 * K10
        P01 = 0.5 * (q01 + q10) + a00 * y01 + a10 * y11 + g00 * K01 + g10 * K11
        P11 = q11 + a01 * y01 + a11 * y11 + g01 * K01 + g11 * K11
        Ks[t] = (K00, K01, K10, K11)
        Hs[t] = (i00, i01, i01, i11)
        Ps[t] = (P00, P01, P01, P11)
    return Ks, Ps, Hs


def _sweep_general(
    A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gain sweep for any n, m with numpy per step; returns K, P, Hinv arrays."""
    T, n, m = B.shape
    K = np.empty((T, m, n))
    Hinv = np.empty((T, m, m))
    P = np.empty((T + 1, n, n))
    P[T] = Q[T]
    eye = np.eye(m)
    for t in range(T - 1, -1, -1):
        At, Bt, Pn = A[t], B[t], P[t + 1]
        BtP = Bt.T @ Pn
        H = R[t] + BtP @ Bt
        G = BtP @ At
        X = np.linalg.solve(H, np.concatenate((G, eye), axis=1))
        K[t] = -X[:, :n]
        Hinv[t] = X[:, n:]
        Pt = Q[t] + At.T @ Pn @ At + G.T @ K[t]
        P[t] = 0.5 * (Pt + Pt.T)
    return K, P, Hinv


def _check_gain_inputs(A: object, B: object, Q: object, R: object) -> tuple[np.ndarray, ...]:
    A, B, Q, R = (np.asarray(x, dtype=np.float64) for x in (A, B, Q, R))
    if B.ndim != 3:
        raise ProblemError(f"riccati_gains: B must have shape [T, n, m]; got {B.shape}")
    T, n, m = B.shape
    for name, arr, shape in (
        ("A", A, (T, n, n)),
        ("Q", Q, (T + 1, n, n)),
        ("R", R, (T, m, m)),
    ):
        if arr.shape != shape:
            raise ProblemError(f"riccati_gains: {name} has shape {arr.shape}; expected {shape}")
    for name, arr in (("A", A), ("B", B), ("Q", Q), ("R", R)):
        if not np.isfinite(arr).all():
            raise ProblemError(f"riccati_gains: {name} has non-finite entries")
    return A, B, Q, R


def _compute_gains(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> Gains:
    T, n, m = B.shape
    breakdown = (
        "Riccati sweep produced non-finite gains (R + B'PB became singular); "
        "check that R is positive definite and well conditioned, or use solver='clarabel'"
    )
    try:
        if n == 2 and m == 2:
            Ks, Ps, Hs = _sweep_2x2(A, B, Q, R)
            K = np.array(Ks).reshape(T, 2, 2)
            P = np.array(Ps).reshape(T + 1, 2, 2)
            Hinv = np.array(Hs).reshape(T, 2, 2)
        else:
            K, P, Hinv = _sweep_general(A, B, Q, R)
    except (ZeroDivisionError, np.linalg.LinAlgError) as exc:
        raise SolverError(breakdown) from exc
    if not (np.isfinite(K).all() and np.isfinite(P).all()):
        raise SolverError(breakdown)
    M = A + B @ K
    S = Hinv @ np.swapaxes(B, 1, 2)
    for arr in (K, P, M, S, Hinv):
        arr.flags.writeable = False
    band_p = band_matrix(np.swapaxes(M, 1, 2)[::-1])
    band_z = band_matrix(M)
    band_p.flags.writeable = band_z.flags.writeable = False
    return Gains(K=K, P=P, M=M, S=S, Hinv=Hinv, band_p=band_p, band_z=band_z)


def riccati_gains(
    A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Finite-horizon LQR gains and cost-to-go Hessians (pure function, no cache).

    Parameters
    ----------
    A : array ``[T, n, n]``
    B : array ``[T, n, m]``
    Q : array ``[T+1, n, n]``, symmetric positive semidefinite
    R : array ``[T, m, m]``, symmetric positive definite

    Returns
    -------
    K : array ``[T, m, n]``
        ``K_t = -(R_t + B_t' P_{t+1} B_t)^{-1} B_t' P_{t+1} A_t``, so that ``v_t = K_t z_t + k_t``.
    P : array ``[T+1, n, n]``
        Cost-to-go Hessians, ``P_T = Q_T``.

    Raises
    ------
    ProblemError
        On inconsistent shapes or non-finite entries.
    SolverError
        If the sweep breaks down (``R_t + B_t' P_{t+1} B_t`` singular).
    """
    gains = _compute_gains(*_check_gain_inputs(A, B, Q, R))
    return gains.K.copy(), gains.P.copy()


_cache: SetupCache[Gains] = SetupCache(GAIN_CACHE_SIZE)


def cached_gains(problem: LQProblem) -> Gains:
    """The gains of ``problem``'s ``A, B, Q, R``, from a small content-keyed LRU cache."""
    key = b"".join(
        (np.array(problem.B.shape).tobytes(), problem.A.tobytes(), problem.B.tobytes())
        + (problem.Q.tobytes(), problem.R.tobytes())
    )
    gains, _ = _cache.get_or_build(
        key, lambda: _compute_gains(problem.A, problem.B, problem.Q, problem.R)
    )
    return gains


@functools.lru_cache(maxsize=64)
def _band_index(T: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Row/column of ``-M_t[i, j]`` in LAPACK lower band storage of the stacked recursion."""
    t, i, j = np.meshgrid(np.arange(T), np.arange(n), np.arange(n), indexing="ij")
    rows, cols = (t + 1) * n + i, t * n + j
    return (rows - cols).ravel(), cols.ravel()


def band_matrix(M: np.ndarray) -> np.ndarray:
    """LAPACK lower band storage ``[2n, (T+1)n]`` of the unit block-bidiagonal matrix of the
    recursion ``x_{t+1} = M_t x_t + c_t`` (``M [T, n, n]``), for :func:`linear_recursion`."""
    T, n, _ = M.shape
    rows, cols = _band_index(T, n)
    ab = np.zeros((2 * n, (T + 1) * n), order="F")
    ab[rows, cols] = -M.ravel()
    return ab


def linear_recursion(
    M: np.ndarray, c: np.ndarray, x0: np.ndarray, band: np.ndarray | None = None
) -> np.ndarray:
    """Solve ``x_{t+1} = M_t x_t + c_t`` from ``x_0`` in one banded triangular solve.

    Parameters
    ----------
    M : array ``[T, n, n]``
    c : array ``[T, n]``
    x0 : array ``[n]``
    band : array, optional
        ``band_matrix(M)`` when the caller has it already (the same solve, without rebuilding).

    Returns
    -------
    array ``[T+1, n]``
    """
    T, n, _ = M.shape
    ab = band_matrix(M) if band is None else band
    rhs = np.concatenate((x0, c.ravel()))[:, None]
    x, info = dtbtrs(ab, rhs, uplo="L", diag="U")
    if info != 0:  # pragma: no cover - a unit triangular system cannot be singular
        raise SolverError(f"LAPACK dtbtrs failed with info={info}")
    return x.reshape(T + 1, n)


def solve_riccati(problem: LQProblem, gains: Gains | None = None) -> tuple[np.ndarray, ...]:
    """Solve the unconstrained problem; returns ``z, v, k`` (bounds are ignored here)."""
    g = cached_gains(problem) if gains is None else gains
    q, r = problem.q, problem.r
    # p_t = c_t + M_t' p_{t+1}, run forward in reversed time.
    c = q[:-1] + np.einsum("tji,tj->ti", g.K, r)
    p_rev = linear_recursion(np.swapaxes(g.M, 1, 2)[::-1], c[::-1], q[-1], g.band_p)
    p_next = p_rev[-2::-1]  # p_{t+1} for t = 0 .. T-1
    k = -np.einsum("tij,tj->ti", g.Hinv, r) - np.einsum("tij,tj->ti", g.S, p_next)
    z = linear_recursion(g.M, np.einsum("tij,tj->ti", problem.B, k), problem.z0, g.band_z)
    v = np.einsum("tij,tj->ti", g.K, z[:-1]) + k
    return z, v, k


def check_options(options: dict[str, Any]) -> dict[str, Any]:
    """Riccati takes no options (it is exact up to round-off)."""
    return merge_options("riccati", options, {})


def solve(problem: LQProblem, warm_start: Any, options: dict[str, Any]) -> LQSolution:
    """Backend entry point (see :func:`aippms_opt.solvers.solve_lq`); no options, no warm start."""
    t0 = time.perf_counter()
    gains = cached_gains(problem)
    z, v, k = solve_riccati(problem, gains)
    status = LQStatus.OPTIMAL
    if not (np.isfinite(z).all() and np.isfinite(v).all()):
        status = LQStatus.SOLVER_ERROR
    for arr in (z, v, k):  # fresh arrays: freezing them spares LQSolution a copy
        arr.flags.writeable = False
    return LQSolution(
        z=z,
        v=v,
        status=status,
        objective=problem.objective(z, v) if status is LQStatus.OPTIMAL else np.nan,
        solver="riccati",
        iterations=1,
        solve_time=time.perf_counter() - t0,
        K=gains.K,
        k=k,
        P=gains.P,
        raw=gains,
    )
