"""Numerical building blocks of the GP algebra: input validators, Cholesky with an escalating
jitter, triangular solves and inverses.

Pure functions with no knowledge of beliefs or objectives, shared by :mod:`aippms_opt.kernels`,
:mod:`aippms_opt.gp`, :mod:`aippms_opt.gp_objective`, :mod:`aippms_opt.metrics`, the optimiser's
terms and the sensing module (all re-exported by :mod:`aippms_opt.gp`).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import lapack

from aippms_opt.errors import BeliefError

__all__ = [
    "MAX_JITTER_FACTOR",
    "check_scalar",
    "check_points",
    "check_vector",
    "cholesky_escalating",
    "tri_inverse",
    "tri_solve",
]

MAX_JITTER_FACTOR = 1e-6  # the escalating jitter stops at this multiple of the signal variance


def check_scalar(
    name: str, value: object, *, minimum: float | None = None, strict: bool = False
) -> float:
    """Return ``value`` as a finite float, ``> minimum`` (``strict``) or ``>= minimum``."""
    try:
        out = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError) as exc:
        raise BeliefError(f"{name} must be a finite number, got {value!r}.") from exc
    if not math.isfinite(out):
        raise BeliefError(f"{name} must be a finite number, got {out!r}.")
    if minimum is not None and (out <= minimum if strict else out < minimum):
        relation = ">" if strict else ">="
        raise BeliefError(f"{name} must be {relation} {minimum:g}, got {out!r}.")
    return out


def check_points(name: str, X: object, dim: int | None) -> np.ndarray:
    """Return ``X`` as a finite float array ``[k, dim]`` (a single point ``[dim]`` is accepted)."""
    try:
        arr = np.asarray(X, dtype=float)
    except (TypeError, ValueError) as exc:
        raise BeliefError(f"{name} must be an array of points [k, d], got {X!r}.") from exc
    if arr.ndim == 1 and dim is not None:  # a single point
        arr = arr[None, :]
    if arr.ndim != 2:
        raise BeliefError(
            f"{name} must have shape [k, d] (one point a row), got shape {arr.shape}."
        )
    if dim is not None and arr.shape[1] != dim:
        raise BeliefError(
            f"{name} has points of dimension {arr.shape[1]} but {dim} is expected; "
            f"pass points of shape [k, {dim}] (or build the belief with dim={arr.shape[1]})."
        )
    if not np.all(np.isfinite(arr)):
        raise BeliefError(f"{name} must be finite; it contains NaN or inf.")
    return arr


def check_vector(name: str, v: object, k: int, *, nonnegative: bool = False) -> np.ndarray:
    """Return ``v`` as a finite float array ``[k]``; a scalar is broadcast."""
    try:
        arr = np.asarray(v, dtype=float)
    except (TypeError, ValueError) as exc:
        raise BeliefError(f"{name} must be a number or an array of {k} numbers.") from exc
    if arr.ndim == 0:
        arr = np.full(k, float(arr))
    if arr.shape != (k,):
        raise BeliefError(f"{name} must have shape [{k}] (or be a scalar), got shape {arr.shape}.")
    if not np.all(np.isfinite(arr)):
        raise BeliefError(f"{name} must be finite; it contains NaN or inf.")
    if nonnegative and np.any(arr < 0):
        raise BeliefError(
            f"{name} must be >= 0 (a variance), got minimum {arr.min():g}; use 1e-9 for an exact "
            "sensor such as the drill."
        )
    return arr


def cholesky_escalating(
    A: np.ndarray, jitter: float, scale: float, *, what: str = "the kernel matrix"
) -> tuple[np.ndarray, float]:
    """Lower Cholesky factor of ``A + e I`` with the smallest ``e`` in the ladder that works.

    The ladder is ``0, 10 j, 100 j, ...`` with ``j = max(jitter, 1e-12 scale)``, stopping at
    ``1e-6 scale``. ``A`` (symmetric, only its lower triangle is read) is not modified.

    Returns
    -------
    L, e
        The factor (C-contiguous, upper triangle zero) and the extra diagonal ``e`` that was added.

    Raises
    ------
    BeliefError
        If ``A`` is not positive definite even with the largest jitter.
    """
    base = max(jitter, 1e-12 * scale)
    ladder = [0.0]
    while ladder[-1] < MAX_JITTER_FACTOR * scale or len(ladder) < 2:
        ladder.append(base * 10.0 ** len(ladder))
    info = 0
    for extra in ladder:
        M = A if extra == 0.0 else A + extra * np.eye(A.shape[0])
        # Fortran LAPACK on the transpose: a C-order array read as Fortran is A^T = A, and its upper
        # factor U (U^T U = A) transposed is the C-order lower factor, without copying to F order.
        U, info = lapack.dpotrf(M.T, lower=0, clean=1, overwrite_a=0)
        if info == 0:
            return U.T, extra
    raise BeliefError(
        f"Cholesky of {what} ({A.shape[0]} x {A.shape[0]}) failed even with jitter "
        f"{ladder[-1]:.1e} added to the diagonal (leading minor {info} not positive). The points "
        "are probably coincident with zero noise, or the kernel/noise values are extreme; give "
        "every observation a noise variance of at least 1e-9 or raise `jitter`."
    )


def tri_inverse(L: np.ndarray) -> np.ndarray:
    """``L^{-1}`` (C-contiguous, lower) of a lower-triangular ``L`` with positive diagonal.

    For the small factors here, an explicit triangular inverse and matrix products are faster than
    OpenBLAS's triangular solve (``dtrsm``) and, in practice, as accurate: the tests check the
    objective built on it against a 40-digit reference in an ill-conditioned drill case.
    """
    Ui, info = lapack.dtrtri(L.T, lower=0)
    if info != 0:  # pragma: no cover - only for a singular factor, which potrf never returns
        raise BeliefError(
            f"triangular inverse failed (LAPACK info {info}); the factor is singular."
        )
    return Ui.T


def tri_solve(L: np.ndarray, B: np.ndarray, *, trans: bool = False) -> np.ndarray:
    """Solve ``L X = B`` (or ``L^T X = B`` with ``trans``) for lower-triangular ``L``."""
    # L^T is F-contiguous (upper), so LAPACK reads it in place: L X = B is (L^T)^T X = B.
    X, info = lapack.dtrtrs(L.T, B, lower=0, trans=0 if trans else 1)
    if info != 0:  # pragma: no cover - only for a singular factor, which potrf never returns
        raise BeliefError(f"triangular solve failed (LAPACK info {info}); the factor is singular.")
    return X
