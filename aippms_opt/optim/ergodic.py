"""The Fourier-basis ergodic metric of Mathew and Mezic, as used by Miller and by Dressel.

An ergodic trajectory spends time in a region in proportion to a target density ``phi``
(docs/method.md §4, the Ergodic and Ergodic-GP baselines). On the domain ``[lo, hi]^2`` with side
``L = hi - lo`` the metric compares the cosine coefficients of the trajectory with those of ``phi``.

Notation (fixed once, see ARCHITECTURE.md for x, T):

==========  ===============================================================  ==================
symbol      meaning                                                          shape
==========  ===============================================================  ==================
K           largest wave number per axis (5: wave numbers 0..5, 36 terms)
k           wave-number pair (k1, k2), 0 <= k1, k2 <= K
F_k(x)      basis ``cos(k1 pi (x1 - lo) / L) cos(k2 pi (x2 - lo) / L) / h_k``
h_k         normaliser making ``int F_k^2 dx = 1``                          ``[K+1, K+1]``
Lambda_k    weight ``(1 + |k|^2)^(-3/2)`` (``-(d+1)/2`` with d = 2)          ``[K+1, K+1]``
c_k         trajectory coefficients ``1/(T+1) sum_{t=0..T} F_k(x_t)``         ``[K+1, K+1]``
phi_k       target coefficients ``int phi(x) F_k(x) dx`` with ``int phi = 1``  ``[K+1, K+1]``
E           ergodic metric ``sum_k Lambda_k (c_k - phi_k)^2``
==========  ===============================================================  ==================

Choices, each the authors' (Dressel's ErgodicControl.jl) unless said otherwise:

* ``c_k`` averages over all ``T+1`` states, the fixed start included (``decompose``).
* ``h_k`` is the closed form ``L * 2^(-nz/2)`` with ``nz`` the number of non-zero wave numbers;
  the original sums ``cos^2`` over its histogram cells, which approximates the same value.
* A target given on the ``n x n`` lattice is read as the piecewise-constant density that takes the
  value of the nearest lattice point (the map convention of docs/method.md §1: edge cells are half
  cells), and
  ``phi_k`` is its exact integral; the original used the midpoint rule on histogram cells. A
  uniform lattice target therefore gives exactly ``phi_k = delta_k0 / L`` (``phi_0 = 1`` on the
  unit square), as the continuous uniform density does.

The gradient (``dE/dx_t = 2/(T+1) sum_k Lambda_k (c_k - phi_k) grad F_k(x_t)``) is exact; every
function here is pure and vectorised over states and wave numbers (O(T K^2)).
"""

from __future__ import annotations

import math

import numpy as np

from aippms_opt.errors import ProblemError
from aippms_opt.optim.objectives import ObjectiveTerm

__all__ = [
    "DEFAULT_K",
    "basis_weights",
    "basis_norms",
    "basis_values",
    "trajectory_coefficients",
    "lattice_coefficients",
    "uniform_coefficients",
    "ergodic_metric",
    "ergodic_metric_and_gradient",
    "ErgodicTerm",
]

#: Largest wave number per axis of the paper's baselines (36 coefficients).
DEFAULT_K = 5

Bounds = tuple[float, float]
_UNIT: Bounds = (0.0, 1.0)


# ----------------------------------------------------------------------------------------------
# validation


def _check_K(K: object) -> int:
    if isinstance(K, bool) or not isinstance(K, (int, np.integer)) or int(K) < 0:
        raise ProblemError(
            f"K (the largest wave number per axis) must be an integer >= 0, got {K!r}; the paper "
            f"uses {DEFAULT_K}."
        )
    return int(K)


def _check_bounds(bounds: object) -> Bounds:
    try:
        lo, hi = (float(v) for v in bounds)  # type: ignore[union-attr]
    except (TypeError, ValueError) as exc:
        raise ProblemError(f"bounds must be two numbers (lo, hi), got {bounds!r}.") from exc
    if not (math.isfinite(lo) and math.isfinite(hi) and hi > lo):
        raise ProblemError(f"bounds must be finite with hi > lo, got ({lo!r}, {hi!r}).")
    return lo, hi


def _check_states(x: object) -> np.ndarray:
    try:
        arr = np.asarray(x, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ProblemError(f"states x must be an array [T+1, 2], got {x!r}.") from exc
    if arr.ndim != 2 or arr.shape[1] != 2 or arr.shape[0] < 1:
        raise ProblemError(f"states x must have shape [T+1, 2] with T+1 >= 1, got {arr.shape}.")
    if not np.all(np.isfinite(arr)):
        raise ProblemError("states x must be finite; they contain NaN or inf.")
    return arr


def _check_coefficients(phi_k: object, K: int) -> np.ndarray:
    arr = np.asarray(phi_k, dtype=float)
    if arr.shape != (K + 1, K + 1) or not np.all(np.isfinite(arr)):
        raise ProblemError(
            f"target coefficients must be a finite [{K + 1}, {K + 1}] array for K = {K}, got shape "
            f"{arr.shape}; build them with lattice_coefficients or uniform_coefficients."
        )
    return arr


# ----------------------------------------------------------------------------------------------
# the basis


def basis_weights(K: int = DEFAULT_K) -> np.ndarray:
    """``Lambda[k1, k2] = (1 + k1^2 + k2^2)^(-3/2)``, ``[K+1, K+1]``."""
    k = np.arange(_check_K(K) + 1, dtype=float)
    return (1.0 + k[:, None] ** 2 + k[None, :] ** 2) ** -1.5


def basis_norms(K: int = DEFAULT_K, bounds: Bounds = _UNIT) -> np.ndarray:
    """``h[k1, k2]`` with ``int_domain (cos cos / h)^2 = 1``: ``L * 2^(-nz/2)``, ``[K+1, K+1]``."""
    lo, hi = _check_bounds(bounds)
    per_axis = np.where(np.arange(_check_K(K) + 1) == 0, 1.0, math.sqrt(0.5)) * math.sqrt(hi - lo)
    return per_axis[:, None] * per_axis[None, :]


def _cos_sin(x: np.ndarray, K: int, bounds: Bounds) -> tuple[np.ndarray, ...]:
    """``cos`` and ``sin`` of ``k pi (x_axis - lo) / L`` per state and k: four ``[T+1, K+1]``."""
    lo, hi = bounds
    kpi = np.arange(K + 1) * (math.pi / (hi - lo))
    ax = np.outer(x[:, 0] - lo, kpi)
    ay = np.outer(x[:, 1] - lo, kpi)
    return np.cos(ax), np.sin(ax), np.cos(ay), np.sin(ay), kpi


def basis_values(x: np.ndarray, K: int = DEFAULT_K, bounds: Bounds = _UNIT) -> np.ndarray:
    """``F_k(x_t)`` for every state and wave-number pair, ``[T+1, K+1, K+1]``."""
    x = _check_states(x)
    K = _check_K(K)
    bounds = _check_bounds(bounds)
    cx, _, cy, _, _ = _cos_sin(x, K, bounds)
    return cx[:, :, None] * cy[:, None, :] / basis_norms(K, bounds)


def trajectory_coefficients(
    x: np.ndarray, K: int = DEFAULT_K, bounds: Bounds = _UNIT
) -> np.ndarray:
    """``c_k = 1/(T+1) sum_t F_k(x_t)`` of the states ``x`` [T+1, 2], ``[K+1, K+1]``."""
    x = _check_states(x)
    K = _check_K(K)
    bounds = _check_bounds(bounds)
    cx, _, cy, _, _ = _cos_sin(x, K, bounds)
    return (cx.T @ cy) / (len(x) * basis_norms(K, bounds))


def _cell_integrals(n: int, K: int, bounds: Bounds) -> np.ndarray:
    """``A[k, i] = int over lattice cell i of cos(k pi (s - lo) / L) ds``, ``[K+1, n]``.

    Cell i is the set of points whose nearest lattice coordinate is ``lo + i L / (n-1)``.
    """
    lo, hi = bounds
    L = hi - lo
    centres = lo + np.arange(n) * (L / (n - 1))
    a = np.clip(centres - 0.5 * L / (n - 1), lo, hi) - lo
    b = np.clip(centres + 0.5 * L / (n - 1), lo, hi) - lo
    k = np.arange(K + 1)[:, None]
    out = np.empty((K + 1, n))
    out[0] = b - a
    kpi = k[1:] * (math.pi / L)
    out[1:] = (np.sin(kpi * b) - np.sin(kpi * a)) / kpi
    return out


def lattice_coefficients(phi: np.ndarray, K: int = DEFAULT_K, bounds: Bounds = _UNIT) -> np.ndarray:
    """Coefficients ``phi_k`` of a target given on the n x n lattice, ``[K+1, K+1]``.

    Parameters
    ----------
    phi
        Non-negative weights ``[n, n]`` with ``phi[i, j]`` at the lattice point
        ``(lo + i L/(n-1), lo + j L/(n-1))`` (the ARCHITECTURE map convention), not all zero, e.g.
        the posterior variances of the lattice. It is read as a piecewise-constant density on the
        nearest-point cells and normalised to integrate to 1.
    K, bounds
        Largest wave number per axis and the square domain.
    """
    K = _check_K(K)
    bounds = _check_bounds(bounds)
    arr = np.asarray(phi, dtype=float)
    if arr.ndim != 2 or arr.shape[0] != arr.shape[1] or arr.shape[0] < 2:
        raise ProblemError(f"phi must be a square lattice map [n, n] with n >= 2, got {arr.shape}.")
    if not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise ProblemError(
            "phi must be finite and >= 0 (a density up to scale); clip negative posterior "
            "variances at 0 before building the target."
        )
    A = _cell_integrals(arr.shape[0], K, bounds)
    mass = float(A[0] @ arr @ A[0])
    if not mass > 0:
        raise ProblemError("phi is zero everywhere; a target density needs some positive mass.")
    return (A @ arr @ A.T) / (mass * basis_norms(K, bounds))


def uniform_coefficients(K: int = DEFAULT_K, bounds: Bounds = _UNIT) -> np.ndarray:
    """Coefficients of the uniform density ``1/L^2``: ``1/L`` at k = (0, 0), zero elsewhere."""
    K = _check_K(K)
    lo, hi = _check_bounds(bounds)
    out = np.zeros((K + 1, K + 1))
    out[0, 0] = 1.0 / (hi - lo)
    return out


# ----------------------------------------------------------------------------------------------
# the metric


def ergodic_metric(
    x: np.ndarray, phi_k: np.ndarray, K: int = DEFAULT_K, bounds: Bounds = _UNIT
) -> float:
    """``E = sum_k Lambda_k (c_k(x) - phi_k)^2`` of the states ``x`` [T+1, 2]."""
    c = trajectory_coefficients(x, K, bounds)
    d = c - _check_coefficients(phi_k, _check_K(K))
    return float(np.sum(basis_weights(K) * d * d))


def ergodic_metric_and_gradient(
    x: np.ndarray, phi_k: np.ndarray, K: int = DEFAULT_K, bounds: Bounds = _UNIT
) -> tuple[float, np.ndarray]:
    """The metric ``E`` and its exact gradient ``dE/dx`` ``[T+1, 2]`` (every state, x_0 included).

    ``dE/dx_t = 2/(T+1) sum_k Lambda_k (c_k - phi_k) grad F_k(x_t)`` with
    ``grad F_k = -(pi/L) / h_k [k1 sin(k1 a) cos(k2 b), k2 cos(k1 a) sin(k2 b)]``.
    """
    x = _check_states(x)
    K = _check_K(K)
    bounds = _check_bounds(bounds)
    phi_k = _check_coefficients(phi_k, K)
    h = basis_norms(K, bounds)
    cx, sx, cy, sy, kpi = _cos_sin(x, K, bounds)
    d = (cx.T @ cy) / (len(x) * h) - phi_k
    lam = basis_weights(K)
    value = float(np.sum(lam * d * d))
    W = (2.0 / len(x)) * lam * d / h  # [K+1, K+1]
    g = np.empty_like(x)
    g[:, 0] = -np.einsum("ti,ij,tj->t", sx * kpi, W, cy)
    g[:, 1] = -np.einsum("ti,ij,tj->t", cx, W, sy * kpi)
    return value, g


# ----------------------------------------------------------------------------------------------
# the objective term


class ErgodicTerm(ObjectiveTerm):
    """``q * E(x)``: the ergodic metric of the states as a term of the PTO objective.

    Parameters
    ----------
    target
        Target coefficients ``phi_k`` ``[K+1, K+1]`` (from :func:`lattice_coefficients` or
        :func:`uniform_coefficients`); ``None`` for the uniform density. See also
        :meth:`from_lattice`.
    K
        Largest wave number per axis (5).
    q
        Weight of the metric (finite, > 0; 1 as in ErgodicControl.jl).
    bounds
        The square domain ``(lo, hi)``.
    dims
        The two state dimensions that hold the position (``(0, 1)``).
    name
        The term's name in an :class:`~aippms_opt.optim.Objective` ("ergodic").
    """

    def __init__(
        self,
        target: np.ndarray | None = None,
        K: int = DEFAULT_K,
        q: float = 1.0,
        bounds: Bounds = _UNIT,
        dims: tuple[int, int] = (0, 1),
        name: str = "ergodic",
    ) -> None:
        self.K = _check_K(K)
        self.bounds = _check_bounds(bounds)
        self.target = (
            uniform_coefficients(self.K, self.bounds)
            if target is None
            else _check_coefficients(target, self.K)
        )
        q = float(q)
        if not (math.isfinite(q) and q > 0):
            raise ProblemError(f"ErgodicTerm: q must be a finite number > 0, got {q!r}.")
        self.q = q
        dims = tuple(int(d) for d in dims)
        if len(dims) != 2 or dims[0] == dims[1] or min(dims) < 0:
            raise ProblemError(f"ErgodicTerm: dims must be two distinct state indices, got {dims}.")
        self.dims = dims
        self.name = str(name)

    @classmethod
    def from_lattice(cls, phi: np.ndarray, **kwargs: object) -> ErgodicTerm:
        """The term whose target is the lattice map ``phi [n, n]`` (e.g. posterior variances)."""
        K = kwargs.get("K", DEFAULT_K)
        bounds = kwargs.get("bounds", _UNIT)
        return cls(lattice_coefficients(phi, K, bounds), **kwargs)  # type: ignore[arg-type]

    def _positions(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        if x.ndim != 2 or x.shape[1] <= max(self.dims):
            raise ProblemError(
                f"ErgodicTerm: states must be [T+1, n] with n > {max(self.dims)}, got {x.shape}."
            )
        return x[:, list(self.dims)]

    def value(self, x: np.ndarray, u: np.ndarray) -> float:
        return self.q * ergodic_metric(self._positions(x), self.target, self.K, self.bounds)

    def value_and_gradient(
        self, x: np.ndarray, u: np.ndarray
    ) -> tuple[float, np.ndarray, np.ndarray]:
        p = self._positions(x)
        v, g = ergodic_metric_and_gradient(p, self.target, self.K, self.bounds)
        gx = np.zeros(np.shape(x))
        gx[:, list(self.dims)] = self.q * g
        return self.q * v, gx, np.zeros(np.shape(u))

    def gradient(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        _, gx, gu = self.value_and_gradient(x, u)
        return gx, gu
