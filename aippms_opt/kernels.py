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
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial.distance import cdist

from aippms_opt.linalg import check_points, check_scalar

__all__ = ["Kernel", "SquaredExponential", "se_kernel"]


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


@dataclass(frozen=True)
class SquaredExponential(Kernel):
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

    def matrix(self, X1: np.ndarray, X2: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        return se_kernel(X1, X2, self.length_scale, self.variance, out=out)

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
        # dk(x, y)/dx = -k(x, y) (x - y) / l^2, so with E = G o K the gradient of row i is
        # ((E Y)_i - (sum_j E_ij) x_i) / l^2: elementwise and matrix products, no loop over points.
        row: np.ndarray | None = None
        d_x: np.ndarray | None = None
        for G, K, Y in blocks:
            G *= K
            if row is None:
                row, d_x = G.sum(axis=1), G @ Y
            else:
                row += G.sum(axis=1)
                d_x += G @ Y
        if row is None or d_x is None:
            return np.zeros_like(X)
        d_x -= row[:, None] * X
        d_x *= scale / (self.length_scale * self.length_scale)
        return d_x
