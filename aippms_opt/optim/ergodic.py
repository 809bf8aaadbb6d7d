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
  cells), and ``phi_k`` is its exact integral; the original used the midpoint rule on histogram
  cells. A uniform lattice target therefore gives exactly ``phi_k = delta_k0 / L`` (``phi_0 = 1`` on
  the unit square), as the continuous uniform density does.

The gradient (``dE/dx_t = 2/(T+1) sum_k Lambda_k (c_k - phi_k) grad F_k(x_t)``) is exact; every
function here is pure and vectorised over states and wave numbers (O(T K^2)).

Speed: :class:`ErgodicTerm` is valued thousands of times per plan (every line-search
trial), where the checks and constants of the module functions cost more than the arithmetic. The
term therefore checks its settings once, keeps ``Lambda_k``, ``h_k`` and ``k pi / L`` from its
construction, and evaluates the same expressions as :func:`ergodic_metric` and
:func:`ergodic_metric_and_gradient` in the same order (bit-identical values and gradients,
tests/test_ergodic_metric.py); states that are not a finite float ``[T+1, 2]`` array (or
other ``dims``) take the checked module functions, which copy the positions or raise. Its
``lower_bound`` is 0 (``q > 0`` times a sum of non-negative squares), which lets the line search
reject a candidate after the ergodic value alone and the planar trial evaluator reject rollouts
that leave the domain early, without changing any accepted step (docs of
:mod:`aippms_opt.optim.linesearch`).

A rectangle ``((x_lo, x_hi), (y_lo, y_hi))`` may stand for the square ``(lo, hi)`` in every
``bounds``: each axis then has its own side (``L_x``, ``L_y`` in the basis, ``h_k`` the product of
the per-axis normalisers, the uniform coefficient ``1 / sqrt(L_x L_y)``).
"""

from __future__ import annotations

import math
from typing import Any, cast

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

Bounds = tuple[float, float] | tuple[tuple[float, float], tuple[float, float]]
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
    """``(lo, hi)`` of a square, or ``((x_lo, x_hi), (y_lo, y_hi))`` of a rectangle."""
    try:
        arr = np.asarray(bounds, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ProblemError(f"bounds must be two numbers (lo, hi), got {bounds!r}.") from exc
    if arr.shape == (2, 2):
        axes = tuple(_check_bounds(tuple(row)) for row in arr)
        return axes if axes[0] != axes[1] else axes[0]  # type: ignore[return-value]
    try:
        lo, hi = (float(v) for v in cast(Any, bounds))
    except (TypeError, ValueError) as exc:
        raise ProblemError(f"bounds must be two numbers (lo, hi), got {bounds!r}.") from exc
    if not (math.isfinite(lo) and math.isfinite(hi) and hi > lo):
        raise ProblemError(f"bounds must be finite with hi > lo, got ({lo!r}, {hi!r}).")
    return lo, hi


def _axes(bounds: Bounds) -> tuple[tuple[float, float], tuple[float, float]]:
    """The per-axis intervals of checked bounds."""
    if isinstance(bounds[0], tuple):
        return bounds
    return (bounds, bounds)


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
    (x0, x1), (y0, y1) = _axes(_check_bounds(bounds))
    base = np.where(np.arange(_check_K(K) + 1) == 0, 1.0, math.sqrt(0.5))
    return (base * math.sqrt(x1 - x0))[:, None] * (base * math.sqrt(y1 - y0))[None, :]


def _cos_sin(x: np.ndarray, K: int, bounds: Bounds) -> tuple[np.ndarray, ...]:
    """``cos`` and ``sin`` of ``k pi (x_axis - lo) / L`` per state and k: four ``[T+1, K+1]``,
    then ``k pi / L`` of each axis."""
    (x0, x1), (y0, y1) = _axes(bounds)
    kpx = np.arange(K + 1) * (math.pi / (x1 - x0))
    kpy = kpx if (x0, x1) == (y0, y1) else np.arange(K + 1) * (math.pi / (y1 - y0))
    ax = np.outer(x[:, 0] - x0, kpx)
    ay = np.outer(x[:, 1] - y0, kpy)
    return np.cos(ax), np.sin(ax), np.cos(ay), np.sin(ay), kpx, kpy


def basis_values(x: np.ndarray, K: int = DEFAULT_K, bounds: Bounds = _UNIT) -> np.ndarray:
    """``F_k(x_t)`` for every state and wave-number pair, ``[T+1, K+1, K+1]``."""
    x = _check_states(x)
    K = _check_K(K)
    bounds = _check_bounds(bounds)
    cx, _, cy, _, _, _ = _cos_sin(x, K, bounds)
    return cx[:, :, None] * cy[:, None, :] / basis_norms(K, bounds)


def trajectory_coefficients(
    x: np.ndarray, K: int = DEFAULT_K, bounds: Bounds = _UNIT
) -> np.ndarray:
    """``c_k = 1/(T+1) sum_t F_k(x_t)`` of the states ``x`` [T+1, 2], ``[K+1, K+1]``."""
    x = _check_states(x)
    K = _check_K(K)
    bounds = _check_bounds(bounds)
    cx, _, cy, _, _, _ = _cos_sin(x, K, bounds)
    return (cx.T @ cy) / (len(x) * basis_norms(K, bounds))


def _cell_integrals(n: int, K: int, bounds: tuple[float, float]) -> np.ndarray:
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
        Largest wave number per axis and the domain (a square, or a rectangle: then the lattice
        spans each axis).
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
    bx, by = _axes(bounds)
    A = _cell_integrals(arr.shape[0], K, bx)
    B = A if by == bx else _cell_integrals(arr.shape[0], K, by)
    mass = float(A[0] @ arr @ B[0])
    if not mass > 0:
        raise ProblemError("phi is zero everywhere; a target density needs some positive mass.")
    return (A @ arr @ B.T) / (mass * basis_norms(K, bounds))


def uniform_coefficients(K: int = DEFAULT_K, bounds: Bounds = _UNIT) -> np.ndarray:
    """Coefficients of the uniform density ``1/L^2``: ``1/L`` at k = (0, 0), zero elsewhere
    (``1 / sqrt(L_x L_y)`` on a rectangle)."""
    K = _check_K(K)
    (x0, x1), (y0, y1) = _axes(_check_bounds(bounds))
    out = np.zeros((K + 1, K + 1))
    out[0, 0] = 1.0 / (x1 - x0) if (x0, x1) == (y0, y1) else 1.0 / math.sqrt((x1 - x0) * (y1 - y0))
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
    cx, sx, cy, sy, kpx, kpy = _cos_sin(x, K, bounds)
    d = (cx.T @ cy) / (len(x) * h) - phi_k
    lam = basis_weights(K)
    value = float(np.sum(lam * d * d))
    W = (2.0 / len(x)) * lam * d / h  # [K+1, K+1]
    g = np.empty_like(x)
    g[:, 0] = -np.einsum("ti,ij,tj->t", sx * kpx, W, cy)
    g[:, 1] = -np.einsum("ti,ij,tj->t", cx, W, sy * kpy)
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
        The square domain ``(lo, hi)``, or a rectangle ``((x_lo, x_hi), (y_lo, y_hi))``.
    dims
        The two state dimensions that hold the position (``(0, 1)``).
    name
        The term's name in an :class:`~aippms_opt.optim.Objective` ("ergodic").
    """

    #: ``q E >= 0``: a sum of non-negative squares times ``q > 0`` (checked when built).
    lower_bound = 0.0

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
        dims = cast(tuple[int, int], tuple(int(d) for d in dims))  # two (checked below)
        if len(dims) != 2 or dims[0] == dims[1] or min(dims) < 0:
            raise ProblemError(f"ErgodicTerm: dims must be two distinct state indices, got {dims}.")
        self.dims = dims
        self.name = str(name)
        self._constants()

    def _constants(self) -> None:
        """The constants of every evaluation (the expressions of the module functions, computed
        once), for the settings ``(K, bounds, dims)`` they were computed from."""
        (x0, x1), (y0, y1) = _axes(_check_bounds(self.bounds))
        self._lo = (x0, y0)
        self._kpx = np.arange(self.K + 1) * (math.pi / (x1 - x0))
        self._kpy = (
            self._kpx if (x0, x1) == (y0, y1) else np.arange(self.K + 1) * (math.pi / (y1 - y0))
        )
        self._h = basis_norms(self.K, self.bounds)
        self._lam = basis_weights(self.K)
        self._plain = self.dims == (0, 1)
        self._for = (self.K, self.bounds, self.dims)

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

    def _planar(self, x: np.ndarray) -> np.ndarray | None:
        """The positions ``[T+1, 2]`` when ``x`` holds only them and is finite, else None (then
        the checked module functions evaluate, or say what is wrong)."""
        K, bounds, dims = self._for
        if K is not self.K or bounds is not self.bounds or dims is not self.dims:
            self._constants()  # settings reassigned since (identity: no array comparison)
        if (
            self._plain
            and type(x) is np.ndarray
            and x.dtype == np.float64
            and x.ndim == 2
            and x.shape[1] == 2
            and x.shape[0] >= 1
            and math.isfinite(x.sum())  # NaN or inf (or a sum that overflows): the checked path
        ):
            return x
        return None

    def _cos(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``k pi (p_axis - lo) / L`` per state and k of both axes, and their cosines."""
        ax = (p[:, 0] - self._lo[0])[:, None] * self._kpx[None, :]  # = np.outer, as _cos_sin
        ay = (p[:, 1] - self._lo[1])[:, None] * self._kpy[None, :]
        return ax, ay, np.cos(ax), np.cos(ay)

    def value(self, x: np.ndarray, u: np.ndarray) -> float:
        p = self._planar(x)
        if p is None:
            return self.q * ergodic_metric(self._positions(x), self.target, self.K, self.bounds)
        _, _, cx, cy = self._cos(p)
        d = (cx.T @ cy) / (len(p) * self._h) - self.target
        return self.q * float(np.sum(self._lam * d * d))

    def value_and_gradient(
        self, x: np.ndarray, u: np.ndarray
    ) -> tuple[float, np.ndarray, np.ndarray]:
        p = self._planar(x)
        if p is None:
            v, g = ergodic_metric_and_gradient(self._positions(x), self.target, self.K, self.bounds)
        else:  # the expressions of ergodic_metric_and_gradient
            ax, ay, cx, cy = self._cos(p)
            h, n, lam = self._h, len(p), self._lam
            d = (cx.T @ cy) / (n * h) - self.target
            v = float(np.sum(lam * d * d))
            W = (2.0 / n) * lam * d / h
            g = np.empty_like(p)
            g[:, 0] = -np.einsum("ti,ij,tj->t", np.sin(ax) * self._kpx, W, cy)
            g[:, 1] = -np.einsum("ti,ij,tj->t", cx, W, np.sin(ay) * self._kpy)
        gx = np.zeros(np.shape(x))
        gx[:, list(self.dims)] = self.q * g
        return self.q * v, gx, np.zeros(np.shape(u))

    def gradient(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        _, gx, gu = self.value_and_gradient(x, u)
        return gx, gu
