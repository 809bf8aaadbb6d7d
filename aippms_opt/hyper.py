"""Type-II maximum likelihood of the belief's kernel hyperparameters (docs/method.md §2).

The log marginal likelihood of readings ``y`` at ``X`` under the constant prior mean ``m0``, kernel
``k_theta`` and per-reading noise ``sigma_n^2``::

    log p(y | theta) = -1/2 r^T A^{-1} r - sum_i log L_ii - k/2 log(2 pi),
    A = K_theta(X, X) + diag(sigma_n^2) + jitter I,     r = y - m0,     L L^T = A,

and its gradient ``d/d theta_p = 1/2 tr((a a^T - A^{-1}) dA/d theta_p)`` with ``a = A^{-1} r``.
The parameters are optimised on their logarithms (L-BFGS-B within log bounds): the length scale(s)
(one, or one per axis for an ARD kernel), the signal variance and, when asked, one noise variance
shared by every reading that is not exact (the spectrometer's; the drill's 1e-9 stays). Any
:class:`~aippms_opt.kernels.StationaryKernel` (SE, Matern 1/2, 3/2, 5/2) gives the kernel
gradients. Optional priors are normal on the log-parameters (a MAP estimate). The first start is
the current kernel (a warm start); ``restarts`` more are drawn log-uniformly within the bounds, as
scikit-learn's ``GaussianProcessRegressor`` does, whose optimum this is on the same kernel family
and bounds.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, cast

import numpy as np
from scipy.linalg import cho_solve
from scipy.optimize import minimize

from aippms_opt.errors import BeliefError
from aippms_opt.kernels import StationaryKernel

__all__ = ["HyperparameterFit", "log_marginal_likelihood", "fit_hyperparameters", "EXACT_NOISE"]

#: Readings with a noise variance at most this are exact (the drill) and keep their noise.
EXACT_NOISE = 1e-6
_PRIOR_NAMES = ("length_scale", "variance", "noise_var")


@dataclass(frozen=True)
class HyperparameterFit:
    """The result of a fit: the fitted kernel and noise, the objective there, how it went.

    ``log_marginal_likelihood`` includes the log prior densities (up to a constant) when priors
    were given.
    """

    kernel: StationaryKernel
    noise_var: float | None
    log_marginal_likelihood: float
    starts: int
    success: bool

    @property
    def length_scale(self) -> float | tuple[float, ...]:
        return self.kernel.length_scale

    @property
    def variance(self) -> float:
        return self.kernel.variance


def _check_bounds(name: str, bounds: object) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in cast(Any, bounds))
    except (TypeError, ValueError) as exc:
        raise BeliefError(f"{name} must be a pair (low, high), got {bounds!r}.") from exc
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= hi):
        raise BeliefError(f"{name} must satisfy 0 < low <= high (finite), got ({lo!r}, {hi!r}).")
    return lo, hi


def _kernel_at(kernel: StationaryKernel, theta: np.ndarray) -> StationaryKernel:
    p = kernel.n_length_scales
    ls = np.exp(theta[:p])
    length = float(ls[0]) if not isinstance(kernel.length_scale, tuple) else tuple(ls.tolist())
    return kernel.with_parameters(length, float(np.exp(theta[p])))


def log_marginal_likelihood(
    theta: np.ndarray,
    X: np.ndarray,
    r: np.ndarray,
    noise: np.ndarray,
    jitter: float,
    noisy: np.ndarray | None,
    kernel: StationaryKernel,
) -> tuple[float, np.ndarray]:
    """Log marginal likelihood and its gradient in ``theta``.

    ``theta = [log l_1, ..., log l_p, log variance]`` (then ``log noise_var`` when ``noisy``, a
    boolean mask ``[k]`` of the readings whose noise is learned, is given); ``kernel`` gives the
    family (its own values are not used); ``r = y - m0``.
    """
    p = kernel.n_length_scales
    K, dK = _kernel_at(kernel, theta).parameter_gradients(X)
    diag = noise.copy()
    if noisy is not None:
        diag[noisy] = math.exp(theta[p + 1])
    A = K + np.diag(diag + jitter)
    try:
        L = np.linalg.cholesky(A)
    except np.linalg.LinAlgError:
        return -math.inf, np.zeros_like(theta)
    a = cho_solve((L, True), r)
    k = len(r)
    lml = -0.5 * float(r @ a) - float(np.log(np.diag(L)).sum()) - 0.5 * k * math.log(2 * math.pi)
    W = np.outer(a, a) - cho_solve((L, True), np.eye(k))
    grad = np.empty_like(theta)
    for d in range(p):
        grad[d] = 0.5 * float(np.sum(W * dK[d]))
    grad[p] = 0.5 * float(np.sum(W * K))
    if noisy is not None:
        grad[p + 1] = 0.5 * float(np.sum(np.diag(W)[noisy])) * math.exp(theta[p + 1])
    return lml, grad


def fit_hyperparameters(
    kernel: StationaryKernel,
    X: np.ndarray,
    y: np.ndarray,
    noise: np.ndarray,
    *,
    prior_mean: float = 0.0,
    jitter: float = 1e-10,
    length_scale_bounds: tuple[float, float] = (1e-2, 1e1),
    variance_bounds: tuple[float, float] = (1e-2, 1e2),
    learn_noise: bool = False,
    noise_bounds: tuple[float, float] = (1e-6, 1e1),
    restarts: int = 2,
    priors: Mapping[str, tuple[float, float]] | None = None,
    rng: np.random.Generator | int | None = 0,
) -> HyperparameterFit:
    """Maximise the (penalised) log marginal likelihood over the kernel's log-parameters.

    Parameters
    ----------
    kernel
        The family and the start (warm start; clipped into the bounds).
    X, y, noise
        Readings ``[k, d]``, ``[k]`` and their noise variances ``[k]``.
    length_scale_bounds, variance_bounds, noise_bounds
        ``(low, high)`` of each parameter (the same for every length scale of an ARD kernel).
    learn_noise
        Learn one noise variance for the readings with noise above 1e-6 (the drill keeps its own).
    restarts
        Extra starts drawn log-uniformly in the bounds from ``rng``.
    priors
        ``{"length_scale": (mu, sigma), ...}``: a normal prior on the natural log of a parameter
        (of every length scale of an ARD kernel).

    Returns
    -------
    HyperparameterFit
        The best of the starts.
    """
    if not isinstance(kernel, StationaryKernel):
        raise BeliefError(
            "fitting hyperparameters needs a stationary kernel (SquaredExponential or Matern), "
            f"got {type(kernel).__name__}."
        )
    k = len(y)
    if k < 2:
        raise BeliefError(
            f"fitting hyperparameters needs at least 2 readings, got {k}; take more readings or "
            "keep the hyperparameters fixed."
        )
    if isinstance(restarts, bool) or not isinstance(restarts, int) or restarts < 0:
        raise BeliefError(f"restarts must be an integer >= 0, got {restarts!r}.")
    p = kernel.n_length_scales
    ls_b = _check_bounds("length_scale_bounds", length_scale_bounds)
    bounds = [ls_b] * p + [_check_bounds("variance_bounds", variance_bounds)]
    start = [*np.atleast_1d(np.asarray(kernel.length_scale, dtype=float)), kernel.variance]
    noisy = None
    if learn_noise:
        noisy = noise > EXACT_NOISE
        if not noisy.any():
            raise BeliefError(
                "learn_noise needs noisy readings; every reading here is exact (the drill)."
            )
        bounds.append(_check_bounds("noise_bounds", noise_bounds))
        start.append(float(np.median(noise[noisy])))
    log_bounds = np.log(np.array(bounds))
    prior_mu, prior_w = np.zeros(len(bounds)), np.zeros(len(bounds))
    allowed = _PRIOR_NAMES[: 3 if learn_noise else 2]
    for name, spec in dict(priors or {}).items():
        if name not in allowed:
            raise BeliefError(
                f"unknown prior {name!r}; priors are on {allowed} (noise_var only with "
                "learn_noise=True)."
            )
        try:
            mu, sigma = (float(v) for v in spec)
        except (TypeError, ValueError) as exc:
            raise BeliefError(f"prior {name} must be (mu, sigma) on log({name}).") from exc
        if not (math.isfinite(mu) and math.isfinite(sigma) and sigma > 0):
            raise BeliefError(f"prior {name} needs a finite mu and sigma > 0, got {spec!r}.")
        idx = range(p) if name == "length_scale" else [p + _PRIOR_NAMES.index(name) - 1]
        for i in idx:
            prior_mu[i], prior_w[i] = mu, 1.0 / sigma**2
    r = np.asarray(y, dtype=float) - prior_mean
    X = np.asarray(X, dtype=float)

    def objective(theta: np.ndarray) -> tuple[float, np.ndarray]:
        lml, grad = log_marginal_likelihood(theta, X, r, noise, jitter, noisy, kernel)
        if not math.isfinite(lml):
            return 1e25, np.zeros_like(theta)
        dev = theta - prior_mu
        return -(lml - 0.5 * float(np.sum(prior_w * dev * dev))), -(grad - prior_w * dev)

    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    starts = [np.clip(np.log(np.maximum(start, 1e-300)), log_bounds[:, 0], log_bounds[:, 1])]
    starts += [gen.uniform(log_bounds[:, 0], log_bounds[:, 1]) for _ in range(restarts)]
    best = None
    for theta0 in starts:
        res = minimize(objective, theta0, jac=True, method="L-BFGS-B", bounds=log_bounds)
        if best is None or res.fun < best.fun:
            best = res
    assert best is not None
    return HyperparameterFit(
        kernel=_kernel_at(kernel, best.x),
        noise_var=float(math.exp(best.x[p + 1])) if learn_noise else None,
        log_marginal_likelihood=float(-best.fun),
        starts=len(starts),
        success=bool(best.success),
    )
