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
m(x)        prior mean: the constant ``m0`` (``prior_mean``, mean model ``"zero"``) or
            ``h(x)^T beta`` with ``beta`` the GLS estimate (``"constant"``, ``"linear"``)
H           the mean model's regressors at X                            ``[k, p]``
A           K_XX + diag(sigma_n^2) + jitter I                           ``[k, k]``
L           lower Cholesky factor of A (kept, grown by appending rows)  ``[k, k]``
z           L^{-1} (y - m(X))                                           ``[k]``
==========  ==========================================================  ==========

Posterior at query points Xq (``[q, d]``), with V = L^{-1} K_Xq (``[k, q]``)::

    mean = m(Xq) + V^T z,        cov = K_qq - V^T V,        var = diag(cov) clipped at 0.

With a learned mean (``mean="constant"`` or ``"linear"``) the belief keeps ``L^{-1} y`` and
``L^{-1} H`` (grown row by row like ``L``) and ``beta = argmin |L^{-1} y - L^{-1} H beta|`` (the GLS
estimate) after every update. ``beta`` is plugged in (empirical Bayes): its uncertainty is not
integrated out, so the posterior variance is the zero-mean formula above, the one the planners'
variance objective and the metrics use (docs/method.md §2).

Adding observations appends rows to L (block Cholesky): with ``L21^T = L^{-1} K_X,new`` and
``S = K_new,new + diag(noise) + jitter I - L21 L21^T``, the factor becomes
``[[L, 0], [L21, chol(S)]]``: O(k^2) per point instead of an O(k^3) refit. If ``chol(S)`` fails
(coincident points with tiny noise) the jitter on the new block's diagonal is raised tenfold, up to
``1e-6 s^2``; the amount added per observation is kept in :attr:`GPBelief.jitter_used`, so the
incremental factor is always the batch factor of the same matrix.

The kernel lives in :mod:`aippms_opt.kernels` and the building blocks
(``cholesky_escalating``, ``tri_solve``, ``tri_inverse`` and the ``check_*`` validators) in
:mod:`aippms_opt.linalg`; the trace objective of GP-PTO and its gradient live in
:mod:`aippms_opt.gp_objective`. All are re-exported here. Imports flow one way:
``linalg -> kernels -> hyper, gp_objective -> gp``.
"""

from __future__ import annotations

import dataclasses
import math
import warnings

import numpy as np

from aippms_opt.errors import BeliefError
from aippms_opt.gp_objective import (
    TraceGradient,
    TraceObjective,
    expected_improvement,
    posterior_trace,
    trace_and_grad,
)
from aippms_opt.hyper import (
    EXACT_NOISE,
    MEAN_MODELS,
    HyperparameterFit,
    fit_hyperparameters,
    gls_coefficients,
    mean_basis,
)
from aippms_opt.kernels import Kernel, SquaredExponential, se_kernel
from aippms_opt.linalg import (
    check_points,
    check_scalar,
    check_vector,
    cholesky_escalating,
    tri_inverse,
    tri_solve,
)

__all__ = [
    "Kernel",
    "SquaredExponential",
    "GPBelief",
    "expected_improvement",
    "posterior_trace",
    "TraceGradient",
    "TraceObjective",
    "trace_and_grad",
    # numerical building blocks (aippms_opt.kernels, aippms_opt.linalg), shared with optim, sensing
    "se_kernel",
    "cholesky_escalating",
    "tri_solve",
    "tri_inverse",
    "check_points",
    "check_vector",
    "check_scalar",
    "InconsistentReadingsWarning",
]


class InconsistentReadingsWarning(UserWarning):
    """Two readings at the same point differ by more than their noise allows (e.g. two exact
    drill readings of different values): the sensor model is wrong for that point."""


def _warn_inconsistent(
    X: np.ndarray, y: np.ndarray, v: np.ndarray, Xn: np.ndarray, yn: np.ndarray, vn: np.ndarray
) -> None:
    """Warn when a new reading and an earlier one (old or new) at the same point (within 1e-9)
    differ by more than 6 standard deviations of their difference (plus 1e-9).

    The belief still conditions on both: with the drill's noise floor (variance 1e-9) and the
    jitter, the posterior there is their precision-weighted mean with a small positive variance,
    finite and positive semidefinite, but it is only as sound as the readings.
    """
    allX, ally, allv = np.vstack([X, Xn]), np.concatenate([y, yn]), np.concatenate([v, vn])
    k = len(X)
    for i in range(len(Xn)):
        prev = allX[: k + i]
        if not len(prev):
            continue
        same = np.flatnonzero(np.max(np.abs(prev - Xn[i]), axis=1) <= 1e-9)
        if not len(same):
            continue
        gap = np.abs(ally[same] - yn[i])
        allowed = 6.0 * np.sqrt(allv[same] + vn[i]) + 1e-9
        bad = same[gap > allowed]
        if len(bad):
            j = int(bad[0])
            point = ", ".join(f"{c:.6g}" for c in Xn[i])
            sd = math.sqrt(allv[j] + vn[i])
            apart = (
                f"{abs(ally[j] - yn[i]) / sd:.3g} standard deviations apart" if sd else "both exact"
            )
            warnings.warn(
                f"two readings at the same point ({point}) disagree beyond their noise: "
                f"{ally[j]:.6g} (noise variance {allv[j]:.3g}) and {yn[i]:.6g} (noise variance "
                f"{vn[i]:.3g}), {apart}. The posterior there becomes their precision-weighted "
                "mean with a tiny variance; if the sensor is not exact, give its readings their "
                "real noise variance.",
                InconsistentReadingsWarning,
                stacklevel=4,
            )
            return


class GPBelief:
    """A GP posterior over the map, conditioned incrementally (one Cholesky row per observation).

    Parameters
    ----------
    kernel
        The covariance function (paper defaults: length scale 0.1, variance 1).
    prior_mean
        Constant prior mean ``m0`` (paper: 0) of the ``"zero"`` mean model, and the prediction of
        the other models before any reading.
    jitter
        Added to every diagonal entry of ``A`` on top of the observation's noise variance, >= 0.
    dim
        Dimension ``d`` of the domain (2 for the rover).
    mean
        The mean model: ``"zero"`` (the fixed ``prior_mean``, the paper's), ``"constant"`` or
        ``"linear"`` (``beta`` of ``h(x) = 1`` or ``(1, x)`` estimated by generalised least squares
        from the readings, module docstring).

    Notes
    -----
    Observations are never removed. Growth uses capacity doubling, so :meth:`add` costs O(k^2)
    amortised (one triangular solve with the current factor). :meth:`copy` copies the arrays
    (O(k^2), no refactorisation).
    """

    def __init__(
        self,
        kernel: Kernel = SquaredExponential(),  # noqa: B008 - frozen, immutable
        prior_mean: float = 0.0,
        jitter: float = 1e-10,
        *,
        dim: int = 2,
        mean: str = "zero",
    ) -> None:
        if not isinstance(kernel, Kernel):
            raise BeliefError(
                "kernel must be an aippms_opt.kernels.Kernel (SquaredExponential, Matern, ...), "
                f"got {type(kernel).__name__}."
            )
        if isinstance(dim, bool) or not isinstance(dim, int) or dim < 1:
            raise BeliefError(f"dim must be an integer >= 1 (2 for the rover), got {dim!r}.")
        self.kernel = kernel
        self.prior_mean = check_scalar("prior_mean", prior_mean)
        self.jitter = check_scalar("jitter", jitter, minimum=0.0)
        if mean not in MEAN_MODELS:
            raise BeliefError(f"mean must be one of {MEAN_MODELS}, got {mean!r}.")
        self.dim = dim
        self.mean = mean
        self._p = mean_basis(mean, np.zeros((0, dim))).shape[1]
        self._beta = np.zeros(self._p)
        #: The spectrometer's noise variance as last learned (``None``: the sensor's own).
        self.learned_noise: float | None = None
        self._k = 0
        self._allocate(16)

    # -- storage ------------------------------------------------------------------------------

    _X: np.ndarray
    _L: np.ndarray
    _y: np.ndarray
    _noise: np.ndarray
    _jit: np.ndarray
    _z: np.ndarray
    _Hw: np.ndarray

    def _allocate(self, capacity: int, source: GPBelief | None = None) -> None:
        """New arrays of ``capacity`` rows holding the observations of ``source`` (or self)."""
        src = self if source is None else source
        k, d = src._k, self.dim
        X, L = np.zeros((capacity, d)), np.zeros((capacity, capacity))
        y, noise, jit, z = (np.zeros(capacity) for _ in range(4))
        Hw = np.zeros((capacity, self._p))
        if k:
            X[:k], L[:k, :k], y[:k] = src._X[:k], src._L[:k, :k], src._y[:k]
            noise[:k], jit[:k], z[:k] = src._noise[:k], src._jit[:k], src._z[:k]
            Hw[:k] = src._Hw[:k]
        self._X, self._L, self._y, self._noise, self._jit, self._z = X, L, y, noise, jit, z
        self._Hw = Hw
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
        """``z = L^{-1} (y - m(X))``, ``[k]``.

        In reading order its entries are the sequential standardised prediction errors: entry
        ``i`` is ``(y_i - E[y_i | y_<i]) / sd(y_i | y_<i)`` under the current hyperparameters (for
        a learned mean, with ``beta`` from all the readings), so its squares sum to a chi-square
        statistic of the model's fit.
        """
        if not self._p:
            return self._readonly(self._z[: self._k])
        k = self._k
        return self._readonly(self._z[:k] - self._Hw[:k] @ self._beta)

    @property
    def mean_coefficients(self) -> np.ndarray:
        """``beta`` of the mean model (``[p]``; empty for ``"zero"``), a copy."""
        return self._beta.copy()

    def prior_mean_at(self, Xq: object) -> np.ndarray:
        """The prior mean ``m(Xq)`` ``[q]`` (``prior_mean`` before any reading)."""
        Q = check_points("Xq", Xq, self.dim)
        if not self._p or not self._k:
            return np.full(Q.shape[0], self.prior_mean)
        return mean_basis(self.mean, Q) @ self._beta

    @property
    def y_min(self) -> float:
        """Smallest observed value (``inf`` when there are no observations)."""
        return float(self._y[: self._k].min()) if self._k else math.inf

    def __repr__(self) -> str:
        mean = "" if self.mean == "zero" else f", mean={self.mean!r}"
        return (
            f"GPBelief(n_obs={self._k}, kernel={self.kernel!r}, prior_mean={self.prior_mean!r}, "
            f"jitter={self.jitter!r}, dim={self.dim}{mean})"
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
        _warn_inconsistent(
            self._X[: self._k], self._y[: self._k], self._noise[: self._k], Xn, yn, nn
        )
        k, kern, s2 = self._k, self.kernel, self.kernel.variance
        S = kern.matrix(Xn, Xn)
        S[np.diag_indices(b)] += nn + self.jitter
        r = yn - self.prior_mean if not self._p else yn.copy()
        Hn = mean_basis(self.mean, Xn) if self._p else None
        if k:
            L = self._L[:k, :k]
            L21t = tri_solve(L, kern.matrix(self._X[:k], Xn))  # [k, b] = L^{-1} K_X,new
            S -= L21t.T @ L21t
            r -= L21t.T @ self._z[:k]
            if Hn is not None:
                Hn -= L21t.T @ self._Hw[:k]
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
        if Hn is not None:
            self._Hw[new] = tri_solve(L22, Hn)
            self._beta = gls_coefficients(self._Hw[: k + b], self._z[: k + b])

    def copy(self) -> GPBelief:
        """An independent copy (arrays copied, nothing refactorised)."""
        out = GPBelief.__new__(GPBelief)
        out.kernel, out.prior_mean, out.jitter, out.dim = (
            self.kernel, self.prior_mean, self.jitter, self.dim)  # fmt: skip
        out.mean, out._p, out._beta = self.mean, self._p, self._beta.copy()
        out.learned_noise = self.learned_noise
        out._allocate(self._k + 16, source=self)  # headroom for a few more observations
        return out

    def rescaled(self, scale: float) -> GPBelief:
        """The same belief with every value divided by ``scale`` > 0 (its units times ``scale``).

        Readings, prior mean and mean coefficients are divided by ``scale``; the signal variance,
        noise variances and jitters by ``scale^2``; the factor ``L`` by ``scale`` (``A / scale^2
        = (L / scale)(L / scale)^T``), so the whitened residual is unchanged and nothing is
        refactorised. Posterior means come out divided by ``scale``, variances by ``scale^2``.
        """
        c = check_scalar("scale", scale, minimum=0.0)
        if not c > 0:
            raise BeliefError(f"scale must be > 0, got {scale!r}.")
        c2 = c * c
        out = self.copy()
        out.kernel = dataclasses.replace(self.kernel, variance=self.kernel.variance / c2)
        out.prior_mean, out.jitter = self.prior_mean / c, self.jitter / c2
        if self.learned_noise is not None:
            out.learned_noise = self.learned_noise / c2
        k = self._k
        out._y[:k] /= c
        out._noise[:k] /= c2
        out._jit[:k] /= c2
        out._L[:k, :k] /= c
        # L^{-1} y keeps its value (both scale by 1 / c); L^{-1} H grows by c, so beta shrinks
        out._Hw[:k] *= c
        out._beta = self._beta / c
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
        normalise: bool = False,
        warn_at_bounds: bool = False,
    ) -> HyperparameterFit:
        """Type-II maximum likelihood of the kernel on the readings; the belief is refitted.

        Maximises the log marginal likelihood over the log length scale(s) (one per axis for an ARD
        kernel) and log signal variance of the belief's stationary kernel (SE or Matern) (and, with
        ``learn_noise``, one log noise variance shared by the non-exact readings) with
        L-BFGS-B within the bounds, from the current kernel (warm start) and ``restarts``
        log-uniform starts from ``rng``; ``priors`` ``{"length_scale": (mu, sigma), ...}`` add
        normal priors on the log-parameters (MAP). The same optimum as scikit-learn's
        ``GaussianProcessRegressor`` with ``ConstantKernel * RBF`` / ``* Matern`` (and
        ``+ WhiteKernel``) on the same bounds. A learned mean (``"constant"``, ``"linear"``) is
        profiled out: its GLS coefficients at every kernel value. ``normalise`` runs the optimiser
        on standardised readings (the same optimum in any units); ``warn_at_bounds`` warns for each
        parameter that ends on a bound. See :mod:`aippms_opt.hyper`.

        Returns
        -------
        aippms_opt.hyper.HyperparameterFit
            The fitted values and the log marginal likelihood; :attr:`kernel` (and the noise of the
            noisy readings) now hold them and the factor is rebuilt.
        """
        k = self._k
        noise = np.array(self._noise[:k])
        fit = fit_hyperparameters(
            self.kernel,  # type: ignore[arg-type]
            self._X[:k],
            self._y[:k],
            noise,
            prior_mean=self.prior_mean,
            jitter=self.jitter,
            length_scale_bounds=length_scale_bounds,
            variance_bounds=variance_bounds,
            learn_noise=learn_noise,
            noise_bounds=noise_bounds,
            restarts=restarts,
            priors=priors,
            rng=rng,
            mean=self.mean,
            normalise=normalise,
            warn_at_bounds=warn_at_bounds,
        )
        if fit.noise_var is not None:
            noise[noise > EXACT_NOISE] = fit.noise_var
            self.learned_noise = fit.noise_var
        self.refit(fit.kernel, noise_var=noise)
        return fit

    def refit(self, kernel: Kernel, noise_var: object | None = None) -> None:
        """Use ``kernel`` (and optionally new noise variances ``[k]``) and rebuild the factor."""
        if not isinstance(kernel, Kernel):
            raise BeliefError(f"kernel must be a Kernel, got {type(kernel).__name__}.")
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
        if self._p and k:
            mean = mean_basis(self.mean, Q) @ self._beta
            z = self._z[:k] - self._Hw[:k] @ self._beta
        else:
            mean, z = np.full(q, self.prior_mean), self._z[:k]
        if k:
            V = tri_solve(self._L[:k, :k], self.kernel.matrix(self._X[:k], Q))
            mean += V.T @ z
        if full_cov:
            cov = self.kernel.matrix(Q, Q)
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
        mean, var = self.predict(Xq)
        return expected_improvement(mean, var, self.y_min)
