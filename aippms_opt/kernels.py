"""Covariance functions of the GP belief (docs/method.md §2).

A kernel is a frozen dataclass deriving from :class:`Kernel`. The belief
(:class:`~aippms_opt.gp.GPBelief`) and the trace objective
(:class:`~aippms_opt.gp_objective.TraceObjective`) use a kernel only through this interface:

* ``kernel(X1, X2)``: the validated kernel matrix ``[a, b]``;
* ``kernel.matrix(X1, X2, out=None)``: the same without validation (the hot path), optionally into
  a preallocated C-contiguous ``out``;
* ``kernel.diag(X)``: ``k(x, x)`` per row, ``[a]``;
* ``kernel.grad_first(X, blocks, scale=1.0)``: for blocks ``(G, K, Y)`` with ``K = matrix(X, Y)``,
  the gradient with respect to the rows of ``X`` of ``scale * sum_blocks sum_ij G_ij k(x_i, y_j)``,
  ``[a, d]`` (a row of ``X`` appearing in ``Y`` too is held fixed there: callers with a symmetric
  block double its weight);
* ``kernel.variance``: the signal variance, the scale of the escalating jitter.

Data flows one way: this module imports only :mod:`aippms_opt.linalg`; the belief, the objective and
the metrics import it.

Stationary kernels (:class:`StationaryKernel`: :class:`SquaredExponential` and :class:`Matern`
with nu = 1/2, 3/2, 5/2) are functions of the scaled squared distance
``r^2 = sum_d (x_d - x'_d)^2 / l_d^2``, with one length scale (isotropic) or one per axis (ARD,
``length_scale=(l_x, l_y)``). Each gives its profile ``k(r^2)`` and ``w(r^2) = -2 dk/d(r^2)``, from
which follow the point gradient ``dk/dx = -w (x - x') / l^2`` of the trace objective and the
hyperparameter gradients ``dk/d log l_d = w (x_d - x'_d)^2 / l_d^2`` of
:mod:`aippms_opt.hyper`. They equal scikit-learn's ``ConstantKernel(variance) * RBF(l)`` and
``ConstantKernel(variance) * Matern(l, nu)`` on the same points.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any, cast

import numpy as np
from scipy.spatial.distance import cdist

from aippms_opt.errors import BeliefError
from aippms_opt.linalg import check_points, check_scalar

__all__ = [
    "Kernel",
    "StationaryKernel",
    "SquaredExponential",
    "Matern",
    "KERNELS",
    "make_kernel",
    "se_kernel",
]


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


class Kernel(ABC):
    """The interface every covariance function of the belief provides (see the module docstring).

    Subclasses are frozen dataclasses with a ``variance`` field (the signal variance).
    """

    variance: float

    def __call__(self, X1: np.ndarray, X2: np.ndarray) -> np.ndarray:
        """Kernel matrix ``[a, b]`` between points ``X1 [a, d]`` and ``X2 [b, d]`` (validated)."""
        A = check_points("X1", X1, None)
        B = check_points("X2", X2, A.shape[1])
        return self.matrix(A, B)

    @abstractmethod
    def matrix(self, X1: np.ndarray, X2: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Kernel matrix without validation; fills ``out`` (C-contiguous ``[a, b]``) if given."""

    @abstractmethod
    def diag(self, X: np.ndarray) -> np.ndarray:
        """``k(x, x)`` for every row of ``X [a, d]``, ``[a]``."""

    @abstractmethod
    def grad_first(
        self,
        X: np.ndarray,
        blocks: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]],
        *,
        scale: float = 1.0,
    ) -> np.ndarray:
        """``d/dX [scale * sum over (G, K, Y) of sum_ij G_ij k(x_i, y_j)]``, ``[a, d]``.

        ``K`` is ``matrix(X, Y)`` (the caller has it already). Every ``G`` is overwritten (it is
        used as scratch); pass a copy to keep it.
        """


def _check_length_scale(value: object) -> float | tuple[float, ...]:
    """A length scale > 0, or a tuple of them (one per axis, ARD)."""
    if isinstance(value, (list, tuple, np.ndarray)):
        try:
            items = [float(v) for v in np.asarray(value, dtype=float).reshape(-1)]
        except (TypeError, ValueError) as exc:
            raise BeliefError(f"length_scale must be numbers > 0, got {value!r}.") from exc
        if not items:
            raise BeliefError("length_scale must hold at least one number (one per axis).")
        for v in items:
            check_scalar("length_scale", v, minimum=0.0, strict=True)
        return items[0] if len(items) == 1 and not isinstance(value, np.ndarray) else tuple(items)
    return check_scalar("length_scale", value, minimum=0.0, strict=True)


def _row_gradients(
    X: np.ndarray, blocks: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]]
) -> np.ndarray | None:
    """``sum over blocks of (E Y)_i - (sum_j E_ij) x_i`` with each block's ``E`` (its first array,
    already weighted by the kernel's derivative profile), ``[a, d]``; ``None`` without blocks."""
    row: np.ndarray | None = None
    d_x: np.ndarray | None = None
    for E, _, Y in blocks:
        if row is None:
            row, d_x = E.sum(axis=1), E @ Y
        else:
            row += E.sum(axis=1)
            d_x += E @ Y
    if row is None or d_x is None:
        return None
    d_x -= row[:, None] * X
    return d_x


class StationaryKernel(Kernel):
    """A kernel of the scaled squared distance ``r^2`` (see the module docstring).

    Subclasses are frozen dataclasses with ``length_scale`` (a number, or one per axis) and
    ``variance``, and give :meth:`profile`.
    """

    length_scale: float | tuple[float, ...]

    @abstractmethod
    def profile(self, r2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``k(r^2)`` and ``w(r^2) = -2 dk/d(r^2)`` for unit variance (``r^2`` is not modified)."""

    @property
    def n_length_scales(self) -> int:
        """1 (isotropic) or the number of axes (ARD)."""
        return len(self.length_scale) if isinstance(self.length_scale, tuple) else 1

    def _inv_l(self) -> float | np.ndarray:
        ls = self.length_scale
        return 1.0 / np.asarray(ls) if isinstance(ls, tuple) else 1.0 / ls

    def _check_dim(self, X: np.ndarray) -> None:
        if isinstance(self.length_scale, tuple) and X.shape[1] != len(self.length_scale):
            raise BeliefError(
                f"the kernel has {len(self.length_scale)} length scales (ARD) but the points have "
                f"dimension {X.shape[1]}; give one length scale per axis."
            )

    def r2(self, X1: np.ndarray, X2: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Scaled squared distances ``[a, b]``."""
        inv = self._inv_l()
        return cdist(X1 * inv, X2 * inv, "sqeuclidean", out=out)

    def matrix(self, X1: np.ndarray, X2: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        self._check_dim(X1)
        K = self.profile(self.r2(X1, X2, out=out))[0]
        if out is not None and K is not out:
            out[...] = K
            K = out
        if self.variance != 1.0:
            K *= self.variance
        return K

    def diag(self, X: np.ndarray) -> np.ndarray:
        """``k(x, x)`` for every row of ``X [a, d]``: the signal variance, ``[a]``."""
        return np.full(check_points("X", X, None).shape[0], self.variance)

    def grad_first(
        self,
        X: np.ndarray,
        blocks: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]],
        *,
        scale: float = 1.0,
    ) -> np.ndarray:
        # dk(x, y)/dx = -w(r^2) (x - y) / l^2: with E = G o W, row i is
        # ((E Y)_i - sum_j E_ij x_i) / l^2
        for G, _, Y in blocks:
            G *= self.profile(self.r2(X, Y))[1]
        d_x = _row_gradients(X, blocks)
        if d_x is not None:
            d_x *= scale * self.variance * self._inv_l() ** 2
        return np.zeros_like(X) if d_x is None else d_x

    def parameter_gradients(self, X: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
        """``K = matrix(X, X)`` and ``dK / d log l_p`` for every length scale (``[k, k]`` each);
        ``dK / d log variance`` is ``K`` itself."""
        self._check_dim(X)
        r2 = self.r2(X, X)
        k, w = self.profile(r2)
        K, W = k * self.variance, w * self.variance
        if not isinstance(self.length_scale, tuple):
            return K, [W * r2]
        inv = cast(np.ndarray, self._inv_l())  # one per axis
        return K, [W * ((X[:, d, None] - X[None, :, d]) * inv[d]) ** 2 for d in range(X.shape[1])]

    def with_parameters(self, length_scale: object, variance: float) -> StationaryKernel:
        """The same kernel family with other values."""
        return replace(cast(Any, self), length_scale=length_scale, variance=variance)


@dataclass(frozen=True)
class SquaredExponential(StationaryKernel):
    """Squared-exponential kernel ``k(x, x') = variance * exp(-|x - x'|^2 / (2 length_scale^2))``.

    Defaults are docs/method.md §2 (length scale 0.1 on the unit square, signal variance 1); the
    same kernel as scikit-learn's ``ConstantKernel(variance) * RBF(length_scale)``. A tuple
    ``length_scale=(l_x, l_y)`` gives one length scale per axis (ARD).
    """

    length_scale: float | tuple[float, ...] = 0.1
    variance: float = 1.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "length_scale", _check_length_scale(self.length_scale))
        value = check_scalar("variance", self.variance, minimum=0.0, strict=True)
        object.__setattr__(self, "variance", value)

    def profile(self, r2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        k = np.exp(-0.5 * r2)
        return k, k

    def matrix(self, X1: np.ndarray, X2: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        if isinstance(self.length_scale, tuple):
            return StationaryKernel.matrix(self, X1, X2, out=out)
        return se_kernel(X1, X2, self.length_scale, self.variance, out=out)

    def grad_first(
        self,
        X: np.ndarray,
        blocks: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]],
        *,
        scale: float = 1.0,
    ) -> np.ndarray:
        if isinstance(self.length_scale, tuple):
            ls2 = np.square(np.asarray(self.length_scale))
        else:
            ls2 = self.length_scale * self.length_scale
        # dk(x, y)/dx = -k(x, y) (x - y) / l^2, so with E = G o K the gradient of row i is
        # ((E Y)_i - (sum_j E_ij) x_i) / l^2: elementwise and matrix products, no loop over points.
        for G, K, _ in blocks:
            G *= K
        d_x = _row_gradients(X, blocks)
        if d_x is not None:
            d_x *= scale / ls2
        return np.zeros_like(X) if d_x is None else d_x


_SQRT3, _SQRT5 = math.sqrt(3.0), math.sqrt(5.0)


@dataclass(frozen=True)
class Matern(StationaryKernel):
    """Matern kernel of smoothness ``nu`` in {1/2, 3/2, 5/2}, with ``r = |x - x'| / l`` (per axis
    with ARD length scales)::

        nu = 1/2:  variance * exp(-r)
        nu = 3/2:  variance * (1 + sqrt(3) r) exp(-sqrt(3) r)
        nu = 5/2:  variance * (1 + sqrt(5) r + 5 r^2 / 3) exp(-sqrt(5) r)

    scikit-learn's ``ConstantKernel(variance) * Matern(length_scale, nu)``. Sample paths are
    continuous (1/2), once (3/2) or twice (5/2) differentiable; the trace objective's gradient
    exists for all three (for 1/2 it is taken as 0 between coincident points).
    """

    nu: float = 1.5
    length_scale: float | tuple[float, ...] = 0.1
    variance: float = 1.0

    def __post_init__(self) -> None:
        if self.nu not in (0.5, 1.5, 2.5):
            raise BeliefError(
                f"Matern nu must be 0.5, 1.5 or 2.5 (the closed forms), got {self.nu!r}."
            )
        object.__setattr__(self, "nu", float(self.nu))
        object.__setattr__(self, "length_scale", _check_length_scale(self.length_scale))
        value = check_scalar("variance", self.variance, minimum=0.0, strict=True)
        object.__setattr__(self, "variance", value)

    def profile(self, r2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r = np.sqrt(np.maximum(r2, 0.0))
        if self.nu == 0.5:
            k = np.exp(-r)
            with np.errstate(divide="ignore", invalid="ignore"):
                w = np.where(r > 0.0, k / np.where(r > 0.0, r, 1.0), 0.0)
            return k, w
        if self.nu == 1.5:
            a = _SQRT3 * r
            e = np.exp(-a)
            return (1.0 + a) * e, 3.0 * e
        a = _SQRT5 * r
        e = np.exp(-a)
        return (1.0 + a + a * a / 3.0) * e, (5.0 / 3.0) * (1.0 + a) * e


#: Kernel families by name (``make_kernel``, the simulator's ``belief_kernel`` setting).
KERNELS: dict[str, tuple[type, dict[str, float]]] = {
    "se": (SquaredExponential, {}),
    "matern12": (Matern, {"nu": 0.5}),
    "matern32": (Matern, {"nu": 1.5}),
    "matern52": (Matern, {"nu": 2.5}),
}


def make_kernel(
    name: str, length_scale: float | tuple[float, ...] = 0.1, variance: float = 1.0
) -> StationaryKernel:
    """The kernel ``name`` (``"se"``, ``"matern12"``, ``"matern32"``, ``"matern52"``)."""
    try:
        cls, extra = KERNELS[name]
    except KeyError:
        raise BeliefError(f"unknown kernel {name!r}; choose one of {sorted(KERNELS)}.") from None
    return cls(length_scale=length_scale, variance=variance, **extra)
