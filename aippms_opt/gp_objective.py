r"""GP-PTO's variance objective (docs/method.md §3), its exact gradient, and expected improvement.

The objective is the summed posterior variance at query points ``Xq`` (``[q, d]``, the 121 lattice
points) after the belief is additionally conditioned on a batch of *candidate* points ``Xc``
(``[m, d]``, the planned trajectory and drills) with noise variances ``s`` (``[m]``). Values at the
candidates are not needed: a GP's posterior covariance does not depend on them.

Derivation
----------
With the belief's data ``X`` (``[k, d]``), ``A = K_XX + diag(noise) + jitter I = L L^T`` and

.. math::

    V_q = L^{-1} K_{Xq},\quad V_c = L^{-1} K_{Xc},\quad M_q = A^{-1} K_{Xq} = L^{-T} V_q,
    \quad M_c = L^{-T} V_c,

the current posterior covariances are ``B = Sigma_cq = K_cq - V_c^T V_q`` (``[m, q]``) and
``Sigma_cc = K_cc - V_c^T V_c``. Let ``C = Sigma_cc + diag(s) + jitter I = L_c L_c^T``. Then

.. math::

    J(X_c, s) = \operatorname{tr}\Sigma_{qq} - \operatorname{tr}(B^T C^{-1} B)
              = t_0 - \lVert L_c^{-1} B \rVert_F^2 .

This equals conditioning jointly on ``[X; Xc]``: ``C`` is the Schur complement in the joint
Cholesky factor. With ``W = C^{-1} B`` (``[m, q]``) and ``P = W W^T`` (``[m, m]``),

.. math::

    dJ = -2\langle W, dB\rangle + \langle P, dC\rangle,
    \qquad \frac{\partial J}{\partial s_i} = P_{ii} = \textstyle\sum_j W_{ij}^2 \;\ge 0 .

Through ``B = K_cq - K_cX M_q`` and ``C = K_cc - K_cX M_c + diag(s)``, the gradients of ``J`` with
respect to the kernel blocks (row ``i`` of each depends only on candidate ``x_i``) are

.. math::

    G_{cq} = -2W,\qquad G_{cc} = P \ \text{(entering twice: row and column)},\qquad
    G_{cX} = 2\,(W M_q^T - P M_c^T).

For a block ``K_cZ`` with gradient ``G``, since ``dk(x, z)/dx = -k(x, z)(x - z)/l^2``,

.. math::

    \frac{\partial}{\partial x_i}\sum_j G_{ij} k(x_i, z_j)
      = -\frac{1}{l^2}\Big(\big(\textstyle\sum_j E_{ij}\big) x_i - (E Z)_i\Big),
    \qquad E = G\circ K_{cZ},

and, writing ``D(G, K, Z)`` for that ``[m, d]`` array,
``dJ/dXc = D(-2W, K_cq, Xq) + D(2P, K_cc, Xc) + D(G_cX, K_cX, X)``: elementwise and matrix
products only, no loop over points (the ``K_cc`` diagonal terms cancel, as ``dk(x, x)/dx = 0``).

Implementation: :class:`TraceObjective` precomputes ``V_q``, ``M_q``, ``L^{-1}`` and ``t_0``,
which depend only on the data and ``Xq``. Per evaluation: kernel rows of the candidates against
``[Xq; X]`` and against themselves, one ``m x m`` Cholesky and triangular inverse (in place, with
the escalating-jitter fallback of :func:`~aippms_opt.gp.cholesky_escalating`), then matrix
products, ``O(m q (m + k) + m k^2 + m^3)`` in all, in scratch arrays reused between calls (so an
objective is not thread-safe: use one per thread).

Performance note: these matrices are small; run them under
``threadpoolctl.threadpool_limits(1)`` (multithreaded OpenBLAS is ~20x slower here, docs/method.md
§7).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, cast

import numpy as np
from scipy.linalg import lapack
from scipy.special import ndtr

from aippms_opt.errors import BeliefError
from aippms_opt.linalg import (
    check_points,
    check_vector,
    cholesky_escalating,
    tri_inverse,
    tri_solve,
)

if TYPE_CHECKING:  # pragma: no cover - the belief module imports this one, not the reverse
    from aippms_opt.gp import GPBelief

__all__ = [
    "TraceGradient",
    "TraceObjective",
    "posterior_trace",
    "trace_and_grad",
    "expected_improvement",
]


@dataclass(frozen=True)
class TraceGradient:
    """Value of the trace objective and its gradient w.r.t. candidate locations and noises."""

    value: float
    d_x: np.ndarray  # [mc, d]
    d_noise: np.ndarray  # [mc]


_BELIEF_ATTRIBUTES = ("kernel", "X", "cholesky", "jitter", "n_obs", "dim", "posterior_trace")


def _check_belief(belief: object) -> None:
    # duck-typed: this module sits below aippms_opt.gp in the import order (no circle)
    if not all(hasattr(belief, a) for a in _BELIEF_ATTRIBUTES):
        raise BeliefError(f"belief must be a GPBelief, got {type(belief).__name__}.")


class TraceObjective:
    """Precomputes everything that depends only on (belief, Xq), so repeated evaluations for new
    candidates are fast.

    The belief is snapshotted: observations added to it later do not change this objective.
    Candidates get the belief's ``jitter`` on top of ``noise_c``, like observations. Scratch arrays
    are reused between calls, so one objective must not be shared between threads.

    Weighted mode: :meth:`variances` gives the posterior variance at every query point and
    ``value_and_grad(..., weights=w)`` the value and exact gradient of ``sum_j w_j var_j`` for
    weights chosen per call (e.g. ``dEI/dvar`` of
    :class:`~aippms_opt.optim.ExpectedImprovementTerm`); with ``w_j = 1`` it is the trace. Both
    reuse the forward pass of the same inputs.

    Parameters
    ----------
    belief
        The current GP belief (may be empty).
    Xq
        Query points ``[q, d]`` whose posterior variances are summed.
    """

    def __init__(self, belief: GPBelief, Xq: np.ndarray) -> None:
        _check_belief(belief)
        self.kernel = belief.kernel
        self.Xq = np.array(check_points("Xq", Xq, belief.dim))  # a private copy
        self.Xq.flags.writeable = False
        self.dim = belief.dim
        self.length_scale = cast(Any, belief.kernel).length_scale  # a stationary kernel
        self.variance = belief.kernel.variance
        self.jitter = belief.jitter
        self.n_obs = k = belief.n_obs
        q = self.Xq.shape[0]
        var = np.full(q, self.variance)
        # Z = [Xq; X]: every candidate's kernel row against the fixed points is one cdist + exp.
        self._Z = np.ascontiguousarray(np.vstack([self.Xq, belief.X]))
        if k:
            L = np.array(belief.cholesky)
            Kxq = self.kernel.matrix(np.asarray(belief.X), self.Xq)
            self._Vq = np.ascontiguousarray(tri_solve(L, Kxq))  # L^{-1} K_Xq, [k, q]
            self._Mq_T = np.ascontiguousarray(tri_solve(L, self._Vq, trans=True).T)  # [q, k]
            self._Linv = tri_inverse(L)  # [k, k]
            self._Linv_T = np.ascontiguousarray(self._Linv.T)
            self._L_diag = np.diagonal(L).copy()
            var -= np.einsum("kq,kq->q", self._Vq, self._Vq)
        self._finish_init(var)

    def _finish_init(self, var: np.ndarray) -> None:
        self._var0 = var.copy()  # prior variance per query point (unclipped), weighted mode
        self._var0.flags.writeable = False
        self.prior_trace = float(np.maximum(var, 0.0).sum())  # t_0: the trace with no candidates
        self._workspaces: dict[int, _Workspace] = {}

    def extended(self, belief: GPBelief) -> TraceObjective:
        """This objective for ``belief``, which holds this objective's observations plus new ones
        at the end (the online loop's next step), by a bordered update.

        With ``L_new = [[L, 0], [L21, L22]]`` (the belief's factor grows by rows; ``j`` new
        observations): ``L_new^{-1} = [[L^{-1}, 0], [R, L22^{-1}]]`` with
        ``R = -L22^{-1} L21 L^{-1}``, ``V_q`` gains the rows ``V_n = L22^{-1} (K_nq - L21 V_q)``
        and ``M_q`` becomes ``[M_q + R^T V_n; L22^{-T} V_n]``: ``O(j k^2 + j k q)`` instead of
        the ``O(k^3 + k^2 q)`` of a rebuild, equal to it to round-off
        (tests/test_gp_pto_horizon.py). A belief that is not such an extension (another kernel
        or jitter, other first observations) gets a fresh :class:`TraceObjective`.
        """
        _check_belief(belief)
        k, kn, q = self.n_obs, belief.n_obs, self.Xq.shape[0]
        same = (
            belief.kernel == self.kernel
            and belief.jitter == self.jitter
            and belief.dim == self.dim
            and kn >= k
            and np.array_equal(np.asarray(belief.X)[:k], self._Z[q:])
            and (k == 0 or np.array_equal(np.diagonal(belief.cholesky)[:k], self._L_diag))
        )
        if not same:
            return TraceObjective(belief, self.Xq)
        if kn == k:
            return self
        out = object.__new__(TraceObjective)
        out.kernel, out.Xq, out.dim = self.kernel, self.Xq, self.dim
        out.length_scale, out.variance, out.jitter = self.length_scale, self.variance, self.jitter
        out.n_obs = kn
        X = np.asarray(belief.X)
        out._Z = np.ascontiguousarray(np.vstack([self.Xq, X]))
        L = np.asarray(belief.cholesky)
        out._L_diag = np.diagonal(L).copy()
        L21, L22inv = L[k:, :k], tri_inverse(np.array(L[k:, k:]))
        Knq = self.kernel.matrix(X[k:], self.Xq)  # [j, q]
        if k:
            Vn = L22inv @ (Knq - L21 @ self._Vq)  # [j, q]
            R = -(L22inv @ (L21 @ self._Linv))  # [j, k]
            Linv = np.zeros((kn, kn))
            Linv[:k, :k] = self._Linv
            Linv[k:, :k] = R
            Linv[k:, k:] = L22inv
            Mq_T = np.empty((q, kn))
            Mq_T[:, :k] = self._Mq_T + Vn.T @ R
            Mq_T[:, k:] = Vn.T @ L22inv
            out._Vq = np.ascontiguousarray(np.vstack([self._Vq, Vn]))
        else:
            Linv = L22inv
            out._Vq = np.ascontiguousarray(L22inv @ Knq)
            Mq_T = out._Vq.T @ L22inv
        out._Mq_T = np.ascontiguousarray(Mq_T)
        out._Linv = Linv
        out._Linv_T = np.ascontiguousarray(Linv.T)
        var = np.full(q, self.variance) - np.einsum("kq,kq->q", out._Vq, out._Vq)
        out._finish_init(var)
        return out

    @property
    def n_query(self) -> int:
        """Number of query points ``q``."""
        return self.Xq.shape[0]

    def _check(self, Xc: object, noise_c: object) -> tuple[np.ndarray, np.ndarray]:
        X = check_points("Xc", Xc, self.dim)
        return X, check_vector("noise_c", noise_c, X.shape[0], nonnegative=True)

    def value(self, Xc: np.ndarray, noise_c: np.ndarray | float) -> float:
        """``J``: the summed posterior variance at ``Xq`` after conditioning on ``Xc``."""
        return self._evaluate(*self._check(Xc, noise_c), grad=False).value

    def value_and_grad(
        self,
        Xc: np.ndarray,
        noise_c: np.ndarray | float,
        weights: np.ndarray | None = None,
    ) -> TraceGradient:
        """``J`` with ``dJ/dXc`` (``[m, d]``) and ``dJ/dnoise_c`` (``[m]``), exact.

        With ``weights`` (``[q]``), ``J_w = sum_j w_j var_j`` and its gradient instead: the
        algebra of the module docstring with ``G_cq = -2 W diag(w)`` and ``P = W diag(w) W^T``.
        """
        X, nc = self._check(Xc, noise_c)
        if weights is None:
            return self._evaluate(X, nc, grad=True)
        w = check_vector("weights", weights, self.n_query)
        if X.shape[0] == 0:
            return TraceGradient(float(w @ self._var0), np.zeros((0, self.dim)), np.zeros(0))
        ws = self._workspace(X.shape[0])
        self._ensure_forward(X, nc, ws)
        value = float(w @ self._posterior_var(ws))
        return self._gradient(X, ws, value, w)

    def variances(self, Xc: np.ndarray, noise_c: np.ndarray | float) -> np.ndarray:
        """Posterior variance at every query point after conditioning on ``Xc``, ``[q]``."""
        X, nc = self._check(Xc, noise_c)
        if X.shape[0] == 0:
            return self._var0.copy()
        ws = self._workspace(X.shape[0])
        self._ensure_forward(X, nc, ws)
        return self._posterior_var(ws)

    def _posterior_var(self, ws: _Workspace) -> np.ndarray:
        return self._var0 - np.einsum("ij,ij->j", ws.V, ws.V)

    def _ensure_forward(self, Xc: np.ndarray, nc: np.ndarray, ws: _Workspace) -> float:
        if ws.key_X is not None and np.array_equal(ws.key_X, Xc):
            if ws.key_n is not None and np.array_equal(ws.key_n, nc):
                return ws.value
            if ws.has_B:
                # the same points with other noises (a drill moved, e.g. the drill refinement):
                # the kernel rows and the posterior covariances are still in the scratch arrays
                return self._factor(Xc, nc, ws)
        return self._forward(Xc, nc, ws)

    def _workspace(self, m: int) -> _Workspace:
        ws = self._workspaces.get(m)
        if ws is None:
            if len(self._workspaces) >= 4:  # m changes only when drills are added or dropped
                self._workspaces.pop(next(iter(self._workspaces)))
            ws = self._workspaces[m] = _Workspace(m, self.Xq.shape[0], self.n_obs)
        return ws

    def _evaluate(self, Xc: np.ndarray, nc: np.ndarray, *, grad: bool) -> TraceGradient:
        if Xc.shape[0] == 0:
            return TraceGradient(self.prior_trace, np.zeros((0, self.dim)), np.zeros(0))
        ws = self._workspace(Xc.shape[0])
        # the forward pass of exactly these inputs may still be in the scratch arrays (the line
        # search values the accepted candidate last, then the optimiser asks its gradient)
        value = self._ensure_forward(Xc, nc, ws)
        if not grad:
            return TraceGradient(value, np.zeros((0, self.dim)), np.zeros(0))
        return self._gradient(Xc, ws, value)

    def _forward(self, Xc: np.ndarray, nc: np.ndarray, ws: _Workspace) -> float:
        """Kernels, the candidates' posterior covariance, its inverse factor and ``J``."""
        q = self.Xq.shape[0]
        Kz, Kcc, B, C = ws.Kz, ws.Kcc, ws.B, ws.C
        ws.key_X = None  # the scratch arrays are about to change
        self.kernel.matrix(Xc, self._Z, out=Kz)  # [m, q + k] = [K_cq | K_cX]
        self.kernel.matrix(Xc, Xc, out=Kcc)
        if self.n_obs:
            Vc_T = np.matmul(Kz[:, q:], self._Linv_T, out=ws.Vc_T)  # (L^{-1} K_Xc)^T, [m, k]
            np.subtract(Kz[:, :q], np.matmul(Vc_T, self._Vq, out=B), out=B)  # Sigma_cq
            np.subtract(Kcc, np.matmul(Vc_T, Vc_T.T, out=C), out=C)  # Sigma_cc
        else:
            np.copyto(B, Kz)
            np.copyto(C, Kcc)
        np.copyto(ws.C_diag, C.diagonal())  # Sigma_cc's diagonal, for _factor with other noises
        ws.has_B = True
        return self._factor(Xc, nc, ws)

    def _factor(self, Xc: np.ndarray, nc: np.ndarray, ws: _Workspace) -> float:
        """The noise-dependent rest of the forward pass: ``C = Sigma_cc + diag(nc + jitter)``, its
        inverse factor, ``V`` and ``J``, from the covariances ``_forward`` left in ``ws``."""
        m = Xc.shape[0]
        C, Lc, V, B = ws.C, ws.Lc, ws.V, ws.B
        ws.key_X = None  # the scratch arrays are about to change
        C.flat[:: m + 1] = ws.C_diag + (nc + self.jitter)
        # In-place Cholesky and triangular inverse on the transposed (Fortran-order) buffer.
        np.copyto(Lc, C)
        _, info = lapack.dpotrf(Lc.T, lower=0, clean=1, overwrite_a=1)
        if info != 0:  # coincident candidates with tiny noise: escalate the jitter
            what = "the candidates' posterior covariance"
            np.copyto(Lc, cholesky_escalating(C, self.jitter, self.variance, what=what)[0])
        lapack.dtrtri(Lc.T, lower=0, overwrite_c=1)  # Lc now holds L_c^{-1}
        np.matmul(Lc, B, out=V)  # L_c^{-1} B
        value = self.prior_trace - float(np.einsum("ij,ij->", V, V))
        ws.key_X, ws.key_n, ws.value = Xc.copy(), nc.copy(), value
        return value

    def _gradient(
        self, Xc: np.ndarray, ws: _Workspace, value: float, weights: np.ndarray | None = None
    ) -> TraceGradient:
        """``dJ/dXc`` and ``dJ/dnoise_c`` (of ``J_w`` with ``weights``) from the forward pass held
        in ``ws``."""
        q = self.Xq.shape[0]
        Kz, Kcc, Lc, V = ws.Kz, ws.Kcc, ws.Lc, ws.V
        W = np.matmul(Lc.T, V, out=ws.W)  # C^{-1} B, [m, q]
        if weights is not None:
            ws.has_B = False  # B is free now: it takes the weighted W
        Ww = W if weights is None else np.multiply(W, weights, out=ws.B)
        P = np.matmul(Ww, W.T, out=ws.P)  # [m, m]
        # Half the block gradients: E = [-Ww | Ww M_q^T - P M_c^T] o [K_cq | K_cX], E_c = P o K_cc.
        E, Ec = ws.E, ws.Ec
        np.negative(Ww, out=E[:, :q])
        if self.n_obs:
            np.matmul(Ww, self._Mq_T, out=E[:, q:])
            Mc_T = np.matmul(ws.Vc_T, self._Linv, out=ws.Mc_T)  # M_c^T = V_c^T L^{-1}
            E[:, q:] -= np.matmul(P, Mc_T, out=ws.PMc_T)
        np.copyto(Ec, P)
        d_x = self.kernel.grad_first(Xc, ((E, Kz, self._Z), (Ec, Kcc, Xc)), scale=2.0)
        return TraceGradient(value, d_x, P.diagonal().copy())


class _Workspace:
    """Scratch arrays for one candidate count ``m``: reusing them avoids the page faults of
    allocating ~100 kB arrays on every evaluation (about a third of the run time otherwise)."""

    def __init__(self, m: int, q: int, k: int) -> None:
        self.Kz, self.E = np.empty((m, q + k)), np.empty((m, q + k))
        self.B, self.V, self.W = np.empty((m, q)), np.empty((m, q)), np.empty((m, q))
        self.Kcc, self.C, self.Lc = np.empty((m, m)), np.empty((m, m)), np.empty((m, m))
        self.P, self.Ec = np.empty((m, m)), np.empty((m, m))
        self.C_diag = np.empty(m)
        self.has_B = False  # B holds Sigma_cq of key_X (a weighted gradient overwrites it)
        self.Vc_T, self.Mc_T, self.PMc_T = np.empty((m, k)), np.empty((m, k)), np.empty((m, k))
        # inputs of the forward pass the arrays hold (None: nothing reusable)
        self.key_X: np.ndarray | None = None
        self.key_n: np.ndarray | None = None
        self.value = 0.0


def trace_and_grad(
    belief: GPBelief, Xq: np.ndarray, Xc: np.ndarray, noise_c: np.ndarray | float
) -> TraceGradient:
    """One-off :meth:`TraceObjective.value_and_grad` (build a :class:`TraceObjective` to reuse)."""
    return TraceObjective(belief, Xq).value_and_grad(Xc, noise_c)


def posterior_trace(
    belief: GPBelief,
    Xq: np.ndarray,
    Xc: np.ndarray | None = None,
    noise_c: np.ndarray | float | None = None,
) -> float:
    """Sum of posterior variances at ``Xq`` after additionally conditioning on candidate points
    ``Xc`` with noise ``noise_c`` (their values are not needed). Without ``Xc``: the current trace.
    """
    if Xc is None:
        if noise_c is not None:
            raise BeliefError("noise_c was given without Xc; pass the candidate points Xc too.")
        _check_belief(belief)
        return belief.posterior_trace(Xq)
    if noise_c is None:
        raise BeliefError("Xc was given without noise_c; pass one noise variance per candidate.")
    return TraceObjective(belief, Xq).value(Xc, noise_c)


def expected_improvement(mean: object, var: object, y_min: float) -> np.ndarray:
    """Expected improvement for minimisation (docs/method.md §2).

    ``EI = (y_min - mu) Phi(z) + sigma phi(z)`` with ``z = (y_min - mu) / sigma``. Where
    ``sigma = 0`` the limit ``max(y_min - mu, 0)`` is returned; the result is clipped at 0 (the
    formula can round to ``-1e-17`` deep in the lower tail). With no observations (``y_min = inf``)
    every value is ``inf``.

    Parameters
    ----------
    mean, var
        Posterior mean and marginal variance at the query points, same shape. Variances down to
        ``-1e-10`` (round-off) are treated as 0.
    y_min
        The smallest observed value.
    """
    try:
        mu = np.asarray(mean, dtype=float)
        v = np.asarray(var, dtype=float)
    except (TypeError, ValueError) as exc:
        raise BeliefError("mean and var must be arrays of numbers.") from exc
    if mu.shape != v.shape:
        raise BeliefError(f"mean and var must have the same shape, got {mu.shape} and {v.shape}.")
    if not (np.all(np.isfinite(mu)) and np.all(np.isfinite(v))):
        raise BeliefError("mean and var must be finite; they contain NaN or inf.")
    if np.any(v < -1e-10):
        raise BeliefError(f"var must be >= 0 (a variance), got minimum {v.min():g}.")
    try:
        y_min = float(y_min)
    except (TypeError, ValueError) as exc:
        raise BeliefError(f"y_min must be a number, got {y_min!r}.") from exc
    if math.isnan(y_min):
        raise BeliefError("y_min must be a number (the smallest observed value), got nan.")
    if y_min == math.inf:
        return np.full(mu.shape, math.inf)
    if y_min == -math.inf:
        return np.zeros(mu.shape)
    sigma = np.sqrt(np.maximum(v, 0.0))
    diff = y_min - mu
    ei = np.maximum(diff, 0.0)
    pos = sigma > 0.0
    if np.any(pos):
        s, dd = sigma[pos], diff[pos]
        with np.errstate(over="ignore", under="ignore"):  # z = +-inf for subnormal sigma is fine
            z = dd / s
            ei[pos] = dd * ndtr(z) + s * np.exp(-0.5 * z * z) / math.sqrt(2.0 * math.pi)
    return np.maximum(ei, 0.0)
