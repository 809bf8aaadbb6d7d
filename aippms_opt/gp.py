"""The Gaussian-process belief over the map (docs/method.md §2).

Notation (fixed once):

==========  ==========================================================  ==========
symbol      meaning                                                     shape
==========  ==========================================================  ==========
k           number of observations in the belief                        ``n_obs``
d           dimension of the domain (2 for the rover)
X, y        observed points and values                                  ``[k, d]``, ``[k]``
sigma_n^2   one noise variance per observation (``noise_var``)          ``[k]``
k(x, x')    squared-exponential kernel  s^2 exp(-|x - x'|^2 / (2 l^2))
m0          constant prior mean (``prior_mean``)
A           K_XX + diag(sigma_n^2) + jitter I                           ``[k, k]``
L           lower Cholesky factor of A (kept, grown by appending rows)  ``[k, k]``
z           L^{-1} (y - m0)                                             ``[k]``
==========  ==========================================================  ==========

Posterior at query points Xq (``[q, d]``), with V = L^{-1} K_Xq (``[k, q]``)::

    mean = m0 + V^T z,        cov = K_qq - V^T V,        var = diag(cov) clipped at 0.

Adding observations appends rows to L (block Cholesky): with ``L21^T = L^{-1} K_X,new`` and
``S = K_new,new + diag(noise) + jitter I - L21 L21^T``, the factor becomes
``[[L, 0], [L21, chol(S)]]``: O(k^2) per point instead of an O(k^3) refit. If ``chol(S)`` fails
(coincident points with tiny noise) the jitter on the new block's diagonal is raised tenfold, up to
``1e-6 s^2``; the amount added per observation is kept in :attr:`GPBelief.jitter_used`, so the
incremental factor is always the batch factor of the same matrix.

The building blocks (``se_kernel``, ``cholesky_escalating``, ``tri_solve``, ``tri_inverse`` and the
``check_*`` validators) are public: other modules build their own GP algebra on them.

The trace objective of GP-PTO and its gradient live in :mod:`aippms_opt.gp_objective` and are
re-exported here (``posterior_trace``, ``TraceObjective``, ``TraceGradient``, ``trace_and_grad``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.linalg import lapack
from scipy.spatial.distance import cdist

from aippms_opt.errors import BeliefError

if TYPE_CHECKING:  # pragma: no cover
    from aippms_opt.gp_objective import (
        TraceGradient,
        TraceObjective,
        expected_improvement,
        posterior_trace,
        trace_and_grad,
    )

__all__ = [
    "SquaredExponential",
    "GPBelief",
    "expected_improvement",
    "posterior_trace",
    "TraceGradient",
    "TraceObjective",
    "trace_and_grad",
    # numerical building blocks, shared with gp_objective, optim and sensing
    "se_kernel",
    "cholesky_escalating",
    "tri_solve",
    "tri_inverse",
    "check_points",
    "check_vector",
    "check_scalar",
]

_OBJECTIVE_NAMES = (
    "posterior_trace",
    "TraceGradient",
    "TraceObjective",
    "trace_and_grad",
    "expected_improvement",
)
_MAX_JITTER_FACTOR = 1e-6  # the escalating jitter stops at this multiple of the signal variance


def __getattr__(name: str) -> Any:
    # Lazy re-export (PEP 562): gp_objective imports this module, so importing it eagerly here would
    # be circular whichever module a user imports first.
    if name in _OBJECTIVE_NAMES:
        from aippms_opt import gp_objective

        return getattr(gp_objective, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


# ----------------------------------------------------------------------------------------------
# validation helpers (shared with gp_objective)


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


# ----------------------------------------------------------------------------------------------
# kernel and linear algebra (pure functions)


def se_kernel(
    X1: np.ndarray,
    X2: np.ndarray,
    length_scale: float,
    variance: float,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """``s^2 exp(-|x1 - x2|^2 / (2 l^2))`` for all pairs, ``[a, b]``; no validation (hot path).

    ``out`` (C-contiguous float ``[a, b]``) receives the result without a new allocation.
    """
    K = cdist(X1, X2, "sqeuclidean", out=out)
    K *= -0.5 / (length_scale * length_scale)
    np.exp(K, out=K)
    if variance != 1.0:
        K *= variance
    return K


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
    while ladder[-1] < _MAX_JITTER_FACTOR * scale or len(ladder) < 2:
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


@dataclass(frozen=True)
class SquaredExponential:
    """Squared-exponential kernel ``k(x, x') = variance * exp(-|x - x'|^2 / (2 length_scale^2))``.

    Defaults are docs/method.md §2 (length scale 0.1 on the unit square, signal variance 1); the
    same kernel as scikit-learn's ``ConstantKernel(variance) * RBF(length_scale)``.
    """

    length_scale: float = 0.1
    variance: float = 1.0

    def __post_init__(self) -> None:
        for name in ("length_scale", "variance"):
            value = check_scalar(name, getattr(self, name), minimum=0.0, strict=True)
            object.__setattr__(self, name, value)

    def __call__(self, X1: np.ndarray, X2: np.ndarray) -> np.ndarray:
        """Kernel matrix ``[a, b]`` between points ``X1 [a, d]`` and ``X2 [b, d]``."""
        A = check_points("X1", X1, None)
        B = check_points("X2", X2, A.shape[1])
        return se_kernel(A, B, self.length_scale, self.variance)

    def diag(self, X: np.ndarray) -> np.ndarray:
        """``k(x, x)`` for every row of ``X [a, d]``: the signal variance, ``[a]``."""
        return np.full(check_points("X", X, None).shape[0], self.variance)


class GPBelief:
    """A GP posterior over the map, conditioned incrementally (one Cholesky row per observation).

    Parameters
    ----------
    kernel
        The covariance function (paper defaults: length scale 0.1, variance 1).
    prior_mean
        Constant prior mean ``m0`` (paper: 0).
    jitter
        Added to every diagonal entry of ``A`` on top of the observation's noise variance, >= 0.
    dim
        Dimension ``d`` of the domain (2 for the rover).

    Notes
    -----
    Observations are never removed. Growth uses capacity doubling, so :meth:`add` costs O(k^2)
    amortised (one triangular solve with the current factor). :meth:`copy` copies the arrays
    (O(k^2), no refactorisation).
    """

    def __init__(
        self,
        kernel: SquaredExponential = SquaredExponential(),  # noqa: B008 - frozen, immutable
        prior_mean: float = 0.0,
        jitter: float = 1e-10,
        *,
        dim: int = 2,
    ) -> None:
        if not isinstance(kernel, SquaredExponential):
            raise BeliefError(f"kernel must be a SquaredExponential, got {type(kernel).__name__}.")
        if isinstance(dim, bool) or not isinstance(dim, int) or dim < 1:
            raise BeliefError(f"dim must be an integer >= 1 (2 for the rover), got {dim!r}.")
        self.kernel = kernel
        self.prior_mean = check_scalar("prior_mean", prior_mean)
        self.jitter = check_scalar("jitter", jitter, minimum=0.0)
        self.dim = dim
        self._k = 0
        self._allocate(16)

    # -- storage ------------------------------------------------------------------------------

    def _allocate(self, capacity: int, source: GPBelief | None = None) -> None:
        """New arrays of ``capacity`` rows holding the observations of ``source`` (or self)."""
        src = self if source is None else source
        k, d = src._k, self.dim
        X, L = np.zeros((capacity, d)), np.zeros((capacity, capacity))
        y, noise, jit, z = (np.zeros(capacity) for _ in range(4))
        if k:
            X[:k], L[:k, :k], y[:k] = src._X[:k], src._L[:k, :k], src._y[:k]
            noise[:k], jit[:k], z[:k] = src._noise[:k], src._jit[:k], src._z[:k]
        self._X, self._L, self._y, self._noise, self._jit, self._z = X, L, y, noise, jit, z
        self._k = k

    @staticmethod
    def _readonly(a: np.ndarray) -> np.ndarray:
        view = a.view()
        view.flags.writeable = False
        return view

    @property
    def n_obs(self) -> int:
        """Number of observations ``k``."""
        return self._k

    @property
    def X(self) -> np.ndarray:
        """Observed points ``[k, d]`` (read-only view)."""
        return self._readonly(self._X[: self._k])

    @property
    def y(self) -> np.ndarray:
        """Observed values ``[k]`` (read-only view)."""
        return self._readonly(self._y[: self._k])

    @property
    def noise_var(self) -> np.ndarray:
        """Noise variance of every observation ``[k]`` (read-only view)."""
        return self._readonly(self._noise[: self._k])

    @property
    def jitter_used(self) -> np.ndarray:
        """Diagonal added on top of each observation's noise: ``jitter`` plus any escalation."""
        return self._readonly(self._jit[: self._k])

    @property
    def cholesky(self) -> np.ndarray:
        """Lower factor ``L`` of ``A = K_XX + diag(noise_var + jitter_used)``, ``[k, k]``."""
        return self._readonly(self._L[: self._k, : self._k])

    @property
    def whitened_residual(self) -> np.ndarray:
        """``z = L^{-1} (y - prior_mean)``, ``[k]``."""
        return self._readonly(self._z[: self._k])

    @property
    def y_min(self) -> float:
        """Smallest observed value (``inf`` when there are no observations)."""
        return float(self._y[: self._k].min()) if self._k else math.inf

    def __repr__(self) -> str:
        return (
            f"GPBelief(n_obs={self._k}, kernel={self.kernel!r}, prior_mean={self.prior_mean!r}, "
            f"jitter={self.jitter!r}, dim={self.dim})"
        )

    # -- conditioning -------------------------------------------------------------------------

    def add(self, x: object, y: float, noise_var: float) -> None:
        """Condition on one observation ``y = f(x) + N(0, noise_var)``; O(k^2)."""
        xa = check_points("x", x, self.dim)
        if xa.shape[0] != 1:
            raise BeliefError(
                f"x must be one point of shape [{self.dim}], got {xa.shape[0]} points."
            )
        self.add_many(xa, [check_scalar("y", y)], [check_scalar("noise_var", noise_var, minimum=0)])

    def add_many(self, X: object, y: object, noise_var: object) -> None:
        """Condition on a batch ``X [b, d]``, ``y [b]``, ``noise_var [b]`` (or a scalar noise)."""
        Xn = check_points("X", X, self.dim)
        b = Xn.shape[0]
        yn = check_vector("y", y, b)
        nn = check_vector("noise_var", noise_var, b, nonnegative=True)
        if b == 0:
            return
        k, ls, s2 = self._k, self.kernel.length_scale, self.kernel.variance
        S = se_kernel(Xn, Xn, ls, s2)
        S[np.diag_indices(b)] += nn + self.jitter
        r = yn - self.prior_mean
        if k:
            L = self._L[:k, :k]
            L21t = tri_solve(L, se_kernel(self._X[:k], Xn, ls, s2))  # [k, b] = L^{-1} K_X,new
            S -= L21t.T @ L21t
            r -= L21t.T @ self._z[:k]
        L22, extra = cholesky_escalating(S, self.jitter, s2, what="the new observations' block")
        z_new = tri_solve(L22, r)
        if k + b > self._X.shape[0]:
            self._allocate(max(2 * self._X.shape[0], k + b))
        new = slice(k, k + b)
        self._X[new], self._y[new], self._noise[new] = Xn, yn, nn
        self._jit[new] = self.jitter + extra
        if k:
            self._L[new, :k] = L21t.T
        self._L[new, new] = L22
        self._z[new] = z_new
        self._k = k + b

    def copy(self) -> GPBelief:
        """An independent copy (arrays copied, nothing refactorised)."""
        out = GPBelief.__new__(GPBelief)
        out.kernel, out.prior_mean, out.jitter, out.dim = (
            self.kernel, self.prior_mean, self.jitter, self.dim)  # fmt: skip
        out._allocate(self._k + 16, source=self)  # headroom for a few more observations
        return out

    def conditioned(self, X: object, y: object, noise_var: object) -> GPBelief:
        """A copy conditioned additionally on ``(X, y, noise_var)``; ``self`` is unchanged."""
        out = self.copy()
        out.add_many(X, y, noise_var)
        return out

    # -- hyperparameters ----------------------------------------------------------------------

    def fit_hyperparameters(
        self,
        *,
        length_scale_bounds: tuple[float, float] = (1e-2, 1e1),
        variance_bounds: tuple[float, float] = (1e-2, 1e2),
        learn_noise: bool = False,
        noise_bounds: tuple[float, float] = (1e-6, 1e1),
        restarts: int = 2,
        priors: dict[str, tuple[float, float]] | None = None,
        rng: np.random.Generator | int | None = 0,
    ):
        """Type-II maximum likelihood of the kernel on the readings; the belief is refitted.

        Maximises the log marginal likelihood over the log length scale and log signal variance
        (and, with ``learn_noise``, one log noise variance shared by the non-exact readings) with
        L-BFGS-B within the bounds, from the current kernel (warm start) and ``restarts`` log-uniform
        starts from ``rng``; ``priors`` ``{"length_scale": (mu, sigma), ...}`` add normal priors on
        the log-parameters (MAP). The same optimum as scikit-learn's ``GaussianProcessRegressor``
        with ``ConstantKernel * RBF`` (and ``+ WhiteKernel``) on the same bounds. See
        :mod:`aippms_opt.hyper`.

        Returns
        -------
        aippms_opt.hyper.HyperparameterFit
            The fitted values and the log marginal likelihood; :attr:`kernel` (and the noise of the
            noisy readings) now hold them and the factor is rebuilt.
        """
        from aippms_opt.hyper import EXACT_NOISE, fit_se_hyperparameters

        k = self._k
        noise = np.array(self._noise[:k])
        fit = fit_se_hyperparameters(
            self._X[:k],
            self._y[:k],
            noise,
            length_scale=self.kernel.length_scale,
            variance=self.kernel.variance,
            prior_mean=self.prior_mean,
            jitter=self.jitter,
            length_scale_bounds=length_scale_bounds,
            variance_bounds=variance_bounds,
            learn_noise=learn_noise,
            noise_bounds=noise_bounds,
            restarts=restarts,
            priors=priors,
            rng=rng,
        )
        if fit.noise_var is not None:
            noise[noise > EXACT_NOISE] = fit.noise_var
        self.refit(SquaredExponential(fit.length_scale, fit.variance), noise_var=noise)
        return fit

    def refit(self, kernel: SquaredExponential, noise_var: object | None = None) -> None:
        """Use ``kernel`` (and optionally new noise variances ``[k]``) and rebuild the factor."""
        if not isinstance(kernel, SquaredExponential):
            raise BeliefError(f"kernel must be a SquaredExponential, got {type(kernel).__name__}.")
        k = self._k
        X, y = np.array(self._X[:k]), np.array(self._y[:k])
        noise = np.array(self._noise[:k]) if noise_var is None else noise_var
        noise = check_vector("noise_var", noise, k, nonnegative=True)
        self.kernel = kernel
        self._k = 0
        self._allocate(max(16, self._X.shape[0]))
        self.add_many(X.reshape(k, self.dim), y, noise)

    # -- prediction ---------------------------------------------------------------------------

    def predict(self, Xq: object, full_cov: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Posterior mean ``[q]`` and marginal variance ``[q]`` (or covariance ``[q, q]``).

        Variances are clipped at 0 (round-off near drilled points); a full covariance is
        symmetrised and its diagonal clipped at 0.
        """
        Q = check_points("Xq", Xq, self.dim)
        q, k, s2 = Q.shape[0], self._k, self.kernel.variance
        mean = np.full(q, self.prior_mean)
        if k:
            V = tri_solve(self._L[:k, :k], se_kernel(self._X[:k], Q, self.kernel.length_scale, s2))
            mean += V.T @ self._z[:k]
        if full_cov:
            cov = se_kernel(Q, Q, self.kernel.length_scale, s2)
            if k:
                cov -= V.T @ V
                cov = 0.5 * (cov + cov.T)
            idx = np.diag_indices(q)
            cov[idx] = np.maximum(cov[idx], 0.0)
            return mean, cov
        var = np.full(q, s2)
        if k:
            var -= np.einsum("kq,kq->q", V, V)
        return mean, np.maximum(var, 0.0)

    def posterior_trace(self, Xq: object) -> float:
        """Sum of posterior variances at ``Xq`` (the paper's Tr(Sigma); 10201 for the prior on
        101^2)."""
        return float(self.predict(Xq)[1].sum())

    def expected_improvement(self, Xq: object) -> np.ndarray:
        """Expected improvement (minimisation, docs/method.md §2) at ``Xq`` against
        :attr:`y_min`."""
        from aippms_opt.gp_objective import expected_improvement

        mean, var = self.predict(Xq)
        return expected_improvement(mean, var, self.y_min)
