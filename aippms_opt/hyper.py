"""Type-II maximum likelihood of the belief's hyperparameters (docs/method.md §2).

The log marginal likelihood of readings ``y`` at ``X`` under the mean ``m(x) = h(x)^T beta``,
kernel ``k_theta`` and per-reading noise ``sigma_n^2``::

    log p(y | theta, beta) = -1/2 r^T A^{-1} r - sum_i log L_ii - k/2 log(2 pi),
    A = K_theta(X, X) + diag(sigma_n^2) + jitter I,     r = y - H beta,     L L^T = A,

and its gradient ``d/d theta_p = 1/2 tr((a a^T - A^{-1}) dA/d theta_p)`` with ``a = A^{-1} r``.
The mean models (:data:`MEAN_MODELS`) are ``"zero"`` (``H`` empty, ``beta`` the fixed prior mean
``m0``: the paper's), ``"constant"`` (``h(x) = 1``) and ``"linear"`` (``h(x) = (1, x_1, ...,
x_d)``). For the last two ``beta`` is profiled out: at every ``theta`` it is the generalised least
squares estimate ``beta(theta) = (H^T A^{-1} H)^{-1} H^T A^{-1} y``, the maximiser of the
likelihood in ``beta``, so the gradient above (taken at ``r = y - H beta(theta)``) is the profile
likelihood's gradient (``d log p / d beta = 0`` there). The joint optimum in ``(theta, beta)`` is
therefore the optimum in ``theta`` of a zero-mean GP on ``y - H beta*``.

The parameters are optimised on their logarithms (L-BFGS-B within log bounds): the length scale(s)
(one, or one per axis for an ARD kernel), the signal variance and, when asked, one noise variance
shared by every reading that is not exact (the spectrometer's; the drill's 1e-9 stays). Any
:class:`~aippms_opt.kernels.StationaryKernel` (SE, Matern 1/2, 3/2, 5/2) gives the kernel
gradients. Optional priors are normal on the log-parameters (a MAP estimate). The first start is
the current kernel (a warm start); ``restarts`` more are drawn log-uniformly within the bounds, as
scikit-learn's ``GaussianProcessRegressor`` does, whose optimum this is on the same kernel family
and bounds.

With ``normalise=True`` the fit runs on standardised readings ``(y - c) / s`` (``c`` the readings'
mean, 0 for the zero mean; ``s`` their root-mean-square deviation from ``c``), the variances and
their bounds and priors divided by ``s^2``; the result is mapped back. The optimum is the same; the
arithmetic is then the same for readings in any units (metres or a [0, 1] rescaling), so a belief
in physical units fits the same model as a rescaled one.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, cast

import numpy as np
from scipy.linalg import cho_solve
from scipy.optimize import minimize

from aippms_opt.errors import BeliefError
from aippms_opt.kernels import StationaryKernel

__all__ = [
    "HyperparameterFit",
    "HyperparameterBoundWarning",
    "log_marginal_likelihood",
    "fit_hyperparameters",
    "mean_basis",
    "gls_coefficients",
    "warn_bounds",
    "check_bounds",
    "EXACT_NOISE",
    "MEAN_MODELS",
]

#: Readings with a noise variance at most this are exact (the drill) and keep their noise.
EXACT_NOISE = 1e-6
#: The belief's mean models: the paper's fixed constant, a learned constant, a linear trend.
MEAN_MODELS = ("zero", "constant", "linear")
_PRIOR_NAMES = ("length_scale", "variance", "noise_var")


class HyperparameterBoundWarning(UserWarning):
    """A hyperparameter fit ended on a bound: the bound, not the readings, chose that value."""


def mean_basis(mean: str, X: np.ndarray) -> np.ndarray:
    """The mean model's regressors ``H`` ``[k, p]`` at points ``X`` ``[k, d]`` (``p = 0`` for
    ``"zero"``, 1 for ``"constant"``, ``1 + d`` for ``"linear"``)."""
    X = np.asarray(X, dtype=float)
    if mean == "zero":
        return np.zeros((len(X), 0))
    if mean == "constant":
        return np.ones((len(X), 1))
    if mean == "linear":
        return np.column_stack([np.ones(len(X)), X])
    raise BeliefError(f"mean must be one of {MEAN_MODELS}, got {mean!r}.")


def gls_coefficients(Hw: np.ndarray, yw: np.ndarray) -> np.ndarray:
    """The generalised least squares coefficients from whitened regressors and readings.

    ``Hw = L^{-1} H`` ``[k, p]`` and ``yw = L^{-1} y`` ``[k]``: ``beta`` minimises
    ``|yw - Hw beta|^2`` (the minimum-norm solution when the readings do not determine every
    coefficient, e.g. a linear trend from readings on one line).
    """
    if Hw.shape[1] == 0:
        return np.zeros(0)
    beta, *_ = np.linalg.lstsq(Hw, yw, rcond=1e-10)
    return beta


@dataclass(frozen=True)
class HyperparameterFit:
    """The result of a fit: the fitted kernel, noise and mean, the objective there, how it went.

    ``log_marginal_likelihood`` includes the log prior densities (up to a constant) when priors
    were given, in the readings' own units. ``mean_coefficients`` is ``beta`` of the mean model
    (empty for ``"zero"``); ``at_bounds`` names the parameters that ended on a bound, as
    ``(name, "lower" | "upper", bound)``.
    """

    kernel: StationaryKernel
    noise_var: float | None
    log_marginal_likelihood: float
    starts: int
    success: bool
    mean: str = "zero"
    mean_coefficients: tuple[float, ...] = ()
    at_bounds: tuple[tuple[str, str, float], ...] = ()

    @property
    def length_scale(self) -> float | tuple[float, ...]:
        return self.kernel.length_scale

    @property
    def variance(self) -> float:
        return self.kernel.variance


def check_bounds(
    name: str, bounds: object, error: type[Exception] = BeliefError
) -> tuple[float, float]:
    """``bounds`` as a pair ``0 < low <= high`` (finite), else ``error`` naming ``name``."""
    try:
        lo, hi = (float(v) for v in cast(Any, bounds))
    except (TypeError, ValueError) as exc:
        raise error(f"{name} must be a pair (low, high), got {bounds!r}.") from exc
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= hi):
        raise error(f"{name} must satisfy 0 < low <= high (finite), got ({lo!r}, {hi!r}).")
    return lo, hi


def _kernel_at(
    kernel: StationaryKernel, theta: np.ndarray, var_scale: float = 1.0
) -> StationaryKernel:
    p = kernel.n_length_scales
    ls = np.exp(theta[:p])
    length = float(ls[0]) if not isinstance(kernel.length_scale, tuple) else tuple(ls.tolist())
    return kernel.with_parameters(length, float(np.exp(theta[p])) * var_scale)


def _noise_diagonal(
    theta: np.ndarray, noise: np.ndarray, noisy: np.ndarray | None, p: int
) -> np.ndarray:
    """The readings' noise variances at ``theta``: ``noise`` with the learned ones (``noisy``)
    set to ``exp(theta[p + 1])``."""
    diag = noise.copy()
    if noisy is not None:
        diag[noisy] = math.exp(theta[p + 1])
    return diag


def _gls_coefficients(L: np.ndarray, H: np.ndarray, r: np.ndarray) -> np.ndarray:
    """The GLS estimate of the mean coefficients of ``r`` on ``H`` given the lower Cholesky factor
    ``L`` of the covariance."""
    AiH = cho_solve((L, True), H)
    beta, *_ = np.linalg.lstsq(H.T @ AiH, AiH.T @ r, rcond=1e-10)
    return beta


def log_marginal_likelihood(
    theta: np.ndarray,
    X: np.ndarray,
    r: np.ndarray,
    noise: np.ndarray,
    jitter: float,
    noisy: np.ndarray | None,
    kernel: StationaryKernel,
    H: np.ndarray | None = None,
) -> tuple[float, np.ndarray]:
    """Log marginal likelihood and its gradient in ``theta``.

    ``theta = [log l_1, ..., log l_p, log variance]`` (then ``log noise_var`` when ``noisy``, a
    boolean mask ``[k]`` of the readings whose noise is learned, is given); ``kernel`` gives the
    family (its own values are not used); ``r = y - m0``. With regressors ``H`` ``[k, p]`` the mean
    coefficients are profiled out (their GLS estimate at ``theta``, module docstring).
    """
    p = kernel.n_length_scales
    K, dK = _kernel_at(kernel, theta).parameter_gradients(X)
    A = K + np.diag(_noise_diagonal(theta, noise, noisy, p) + jitter)
    try:
        L = np.linalg.cholesky(A)
    except np.linalg.LinAlgError:
        return -math.inf, np.zeros_like(theta)
    if H is not None and H.shape[1]:
        r = r - H @ _gls_coefficients(L, H, r)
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
    mean: str = "zero",
    normalise: bool = False,
    warn_at_bounds: bool = False,
) -> HyperparameterFit:
    """Maximise the (penalised) log marginal likelihood over the kernel's log-parameters.

    Parameters
    ----------
    kernel
        The family and the start (warm start; clipped into the bounds).
    X, y, noise
        Readings ``[k, d]``, ``[k]`` and their noise variances ``[k]``.
    prior_mean
        ``m0`` of the ``"zero"`` mean model (ignored by the others, which learn their mean).
    length_scale_bounds, variance_bounds, noise_bounds
        ``(low, high)`` of each parameter (the same for every length scale of an ARD kernel), in
        the readings' own units.
    learn_noise
        Learn one noise variance for the readings with noise above 1e-6 (the drill keeps its own).
    restarts
        Extra starts drawn log-uniformly in the bounds from ``rng``.
    priors
        ``{"length_scale": (mu, sigma), ...}``: a normal prior on the natural log of a parameter
        (of every length scale of an ARD kernel), in the readings' own units.
    mean
        The mean model, one of :data:`MEAN_MODELS`; ``"constant"`` and ``"linear"`` are learned
        with the kernel (profiled GLS coefficients).
    normalise
        Run the optimiser on standardised readings (module docstring): the same optimum, the same
        arithmetic in any units of the readings.
    warn_at_bounds
        Warn (:class:`HyperparameterBoundWarning`) when a parameter ends on a bound.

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
    if mean not in MEAN_MODELS:
        raise BeliefError(f"mean must be one of {MEAN_MODELS}, got {mean!r}.")
    k = len(y)
    if k < 2:
        raise BeliefError(
            f"fitting hyperparameters needs at least 2 readings, got {k}; take more readings or "
            "keep the hyperparameters fixed."
        )
    if isinstance(restarts, bool) or not isinstance(restarts, int) or restarts < 0:
        raise BeliefError(f"restarts must be an integer >= 0, got {restarts!r}.")
    y = np.asarray(y, dtype=float)
    X = np.asarray(X, dtype=float)
    noise = np.asarray(noise, dtype=float)
    # the readings' centre and spread: the units the optimiser works in
    centre = 0.0 if mean == "zero" else float(np.mean(y))
    offset = prior_mean if mean == "zero" else centre
    spread = float(np.sqrt(np.mean((y - offset) ** 2))) if normalise else 1.0
    if not (math.isfinite(spread) and spread > 0):
        spread = 1.0
    s2 = spread * spread
    log_s2 = math.log(s2)
    p = kernel.n_length_scales
    ls_b = check_bounds("length_scale_bounds", length_scale_bounds)
    var_b = check_bounds("variance_bounds", variance_bounds)
    bounds = [ls_b] * p + [(var_b[0] / s2, var_b[1] / s2)]
    start = [*np.atleast_1d(np.asarray(kernel.length_scale, dtype=float)), kernel.variance / s2]
    noisy = None
    if learn_noise:
        noisy = noise > EXACT_NOISE
        if not noisy.any():
            raise BeliefError(
                "learn_noise needs noisy readings; every reading here is exact (the drill)."
            )
        nb = check_bounds("noise_bounds", noise_bounds)
        bounds.append((nb[0] / s2, nb[1] / s2))
        start.append(float(np.median(noise[noisy])) / s2)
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
            shift = 0.0 if name == "length_scale" else log_s2
            prior_mu[i], prior_w[i] = mu - shift, 1.0 / sigma**2
    H = None if mean == "zero" else mean_basis(mean, X)
    r = (y - offset) / spread
    noise_n = noise / s2
    jitter_n = jitter / s2 if normalise else jitter

    def objective(theta: np.ndarray) -> tuple[float, np.ndarray]:
        lml, grad = log_marginal_likelihood(theta, X, r, noise_n, jitter_n, noisy, kernel, H)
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
    if best is None:  # pragma: no cover - there is always the warm start
        raise BeliefError("no start for the hyperparameter fit.")
    theta = best.x
    coefficients: tuple[float, ...] = ()
    if H is not None:
        # the GLS coefficients at theta (in the units of r), then in the readings' units
        K = _kernel_at(kernel, theta).matrix(X, X)
        L = np.linalg.cholesky(K + np.diag(_noise_diagonal(theta, noise_n, noisy, p) + jitter_n))
        beta = _gls_coefficients(L, H, r) * spread
        beta[0] += offset
        coefficients = tuple(float(v) for v in beta)
    at_bounds = _at_bounds(theta, log_bounds, p, s2)
    if warn_at_bounds:
        warn_bounds(at_bounds)
    # back to the readings' units: the likelihood of y is that of (y - c) / s less k log s
    lml = float(-best.fun) - k * math.log(spread)
    return HyperparameterFit(
        kernel=_kernel_at(kernel, theta, s2),
        noise_var=float(math.exp(theta[p + 1]) * s2) if learn_noise else None,
        log_marginal_likelihood=lml,
        starts=len(starts),
        success=bool(best.success),
        mean=mean,
        mean_coefficients=coefficients,
        at_bounds=at_bounds,
    )


_BOUND_NAMES = ("length_scale", "variance", "noise_var")


def _at_bounds(
    theta: np.ndarray, log_bounds: np.ndarray, p: int, s2: float
) -> tuple[tuple[str, str, float], ...]:
    """The parameters within 1e-6 (in log) of a bound, with the bound in the readings' units."""
    out = []
    for i, t in enumerate(theta):
        name = _BOUND_NAMES[0] if i < p else _BOUND_NAMES[i - p + 1]
        if name == "length_scale" and p > 1:
            name = f"length_scale[{i}]"
        scale = 1.0 if i < p else s2
        for side, b in (("lower", log_bounds[i, 0]), ("upper", log_bounds[i, 1])):
            if abs(t - b) <= 1e-6 and log_bounds[i, 0] < log_bounds[i, 1]:
                out.append((name, side, float(math.exp(b) * scale)))
    return tuple(out)


def warn_bounds(at_bounds: tuple[tuple[str, str, float], ...], stacklevel: int = 3) -> None:
    """One :class:`HyperparameterBoundWarning` per parameter that ended on a bound."""
    for name, side, value in at_bounds:
        warnings.warn(
            f"the hyperparameter fit ended on the {side} bound of {name} ({value:.4g}): the "
            "readings ask for a value outside the bounds. Widen the bounds, or check the "
            "readings' units (a map in physical units: learn the mean and signal variance, "
            "docs/method.md §2).",
            HyperparameterBoundWarning,
            stacklevel=stacklevel,
        )
