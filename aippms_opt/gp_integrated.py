r"""The integrated posterior variance over a box, in closed form, with exact gradients.

For the squared-exponential kernel ``k(x, x') = s^2 exp(-|x - x'|^2 / (2 l^2))`` on the box
``[lo_1, hi_1] x ... x [lo_d, hi_d]``, the integral of a product of two kernel columns is a product
over axes (the IMSE/IMSPE criterion of Binois et al. 2019, hetGP):

.. math::

    W(a, b) = \int_{box} k(x, a) k(x, b)\,dx = s^4 \prod_{t=1}^d w_t(a_t, b_t),\\
    w(a, b) = \frac{\sqrt{\pi} l}{2} e^{-(a - b)^2 / (4 l^2)}
      \Big[\operatorname{erf}\frac{a + b - 2 lo}{2 l}
      + \operatorname{erf}\frac{2 hi - a - b}{2 l}\Big],

and with the observations' ``A = K + diag(noise) = L L^T`` the integrated posterior variance is
``IV = s^2 |box| - tr(A^{-1} W)``.

Candidates. With the belief's data ``X`` fixed and candidates ``Xc`` (``[m, d]``, noise ``s``),
``M_c = A^{-1} K_Xc``, the candidates' posterior covariance ``C = K_cc - K_cX M_c + diag(s)`` and
the integrated outer product of their posterior covariance with the field,

.. math::

    \Omega = \int \Sigma_c(x) \Sigma_c(x)^T dx
           = W_{cc} - W_{cX} M_c - M_c^T W_{Xc} + M_c^T W_{XX} M_c ,

the objective is ``J = IV_0 - tr(C^{-1} Omega)`` (a Schur complement, as for the trace objective of
:mod:`aippms_opt.gp_objective`). With ``P = C^{-1} Omega C^{-1}``,

.. math::

    dJ = -\langle C^{-1}, dW_{cc}\rangle + 2\langle C^{-1} M_c^T, dW_{cX}\rangle
         + \langle P, dK_{cc}\rangle
         + 2\langle C^{-1}(W_{cX} - M_c^T W_{XX}) A^{-1} - P M_c^T, dK_{cX}\rangle
         + \textstyle\sum_i P_{ii}\, ds_i ,

so ``dJ/ds_i = P_ii >= 0`` and the location gradient needs the kernel's ``grad_first`` and the
derivative of ``w`` in its first argument,
``dw/da = -(a - b) w / (2 l^2) + e^{-(a - b)^2/(4 l^2)} (e^{-u^2} - e^{-v^2}) / 2`` with
``u, v`` the two erf arguments. Cost per evaluation: ``O(m (m + k) d)`` erf/exp and
``O(m^2 k + m k^2 + m^3)`` products, with no query points at all.
"""

from __future__ import annotations

import functools
import math
from typing import TYPE_CHECKING, Any, cast

import numpy as np
from scipy.linalg import lapack
from scipy.special import erf

from aippms_opt.errors import BeliefError
from aippms_opt.gp_objective import TraceGradient, TraceObjective, _check_belief
from aippms_opt.kernels import SquaredExponential
from aippms_opt.linalg import check_points, check_vector, cholesky_escalating, tri_inverse

if TYPE_CHECKING:  # pragma: no cover
    from aippms_opt.gp import GPBelief

__all__ = [
    "IntegratedVarianceObjective",
    "GaussLegendreVarianceObjective",
    "QuadratureVarianceObjective",
    "integrated_variance_objective",
    "box_product_integral",
    "check_bounds",
    "integrated_variance",
]

_SQRT_PI = math.sqrt(math.pi)


def check_bounds(bounds: object, dim: int) -> tuple[np.ndarray, np.ndarray]:
    """``(lo [d], hi [d])`` of a box given as ``(lo, hi)`` (scalars or one value per axis)."""
    try:
        lo_in, hi_in = cast(tuple[Any, Any], bounds)
        lo = np.broadcast_to(np.asarray(lo_in, dtype=float), (dim,)).copy()
        hi = np.broadcast_to(np.asarray(hi_in, dtype=float), (dim,)).copy()
    except (TypeError, ValueError) as exc:
        raise BeliefError(
            f"bounds must be (lo, hi) with a number or {dim} numbers each, e.g. (0.0, 1.0) for "
            f"the unit square; got {bounds!r}."
        ) from exc
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(hi > lo)):
        raise BeliefError(f"bounds need finite lo < hi on every axis, got lo={lo}, hi={hi}.")
    lo.flags.writeable = hi.flags.writeable = False
    return lo, hi


def _axis_factors(
    A: np.ndarray, B: np.ndarray, lo: np.ndarray, hi: np.ndarray, ls: float, grad: bool
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Per axis ``w_t(a_t, b_t)`` ``[a, b]`` and (with ``grad``) ``dw_t/da_t``."""
    ws, dws = [], []
    c = 0.5 / ls
    for t in range(A.shape[1]):
        a, b = A[:, t, None], B[None, :, t]
        diff = a - b
        e = np.exp(-(diff * diff) * (c * c))
        u = (a + b - 2.0 * lo[t]) * c
        v = (2.0 * hi[t] - a - b) * c
        w = (0.5 * _SQRT_PI * ls) * e * (erf(u) + erf(v))
        ws.append(w)
        if grad:
            dws.append(-diff * (2.0 * c * c) * w + 0.5 * e * (np.exp(-u * u) - np.exp(-v * v)))
    return ws, dws


def box_product_integral(
    kernel: SquaredExponential,
    A: np.ndarray,
    B: np.ndarray,
    bounds: tuple[np.ndarray, np.ndarray],
) -> np.ndarray:
    """``W_ij = integral over the box of k(x, a_i) k(x, b_j) dx``, ``[a, b]`` (no validation)."""
    lo, hi = bounds
    ls = cast(float, kernel.length_scale)  # one shared by the axes (no validation)
    ws, _ = _axis_factors(A, B, lo, hi, ls, grad=False)
    W = ws[0] * (kernel.variance * kernel.variance)
    for w in ws[1:]:
        W *= w
    return W


def _check_se(belief: object) -> SquaredExponential:
    _check_belief(belief)
    kernel = belief.kernel  # type: ignore[attr-defined]
    if not isinstance(kernel, SquaredExponential):
        raise BeliefError(
            "the integrated variance has a closed form for the squared-exponential kernel only; "
            f"got {type(kernel).__name__} (use the lattice trace objective for other kernels)."
        )
    if isinstance(kernel.length_scale, tuple):
        raise BeliefError(
            "the integrated variance is implemented for one length scale shared by the axes; got "
            f"per-axis length scales {kernel.length_scale} (use the lattice trace objective, "
            'variance_objective="lattice", with an ARD kernel).'
        )
    return kernel


class IntegratedVarianceObjective:
    """``J(Xc, s)``: the posterior variance integrated over ``bounds`` after conditioning the
    belief additionally on candidates ``Xc`` with noise ``s`` (module docstring), with exact
    gradients. The belief is snapshotted; candidates get its ``jitter`` on top of ``s``.

    Same calling convention as :class:`~aippms_opt.gp_objective.TraceObjective`
    (``value``, ``value_and_grad`` returning a :class:`~aippms_opt.gp_objective.TraceGradient`);
    the forward pass of the inputs valued last is reused by the next gradient call. Not
    thread-safe (one objective per thread).

    Parameters
    ----------
    belief
        The current GP belief (squared-exponential kernel).
    bounds
        The box ``(lo, hi)``, each a number or one value per axis (the rover: ``(0, 1)``).
    """

    def __init__(self, belief: GPBelief, bounds: object) -> None:
        self.kernel = _check_se(belief)
        self._ls = cast(float, self.kernel.length_scale)  # one shared by the axes (_check_se)
        self.dim = belief.dim
        self.bounds = check_bounds(bounds, self.dim)
        self.jitter = belief.jitter
        self.n_obs = k = belief.n_obs
        lo, hi = self.bounds
        self.volume = float(np.prod(hi - lo))
        s2 = self.kernel.variance
        self._X = np.array(belief.X)
        self.prior_value = s2 * self.volume  # no data, no candidates
        iv0 = self.prior_value
        if k:
            L = np.array(belief.cholesky)
            self._Linv = tri_inverse(L)
            self._Ainv = self._Linv.T @ self._Linv
            self._Wxx = box_product_integral(self.kernel, self._X, self._X, self.bounds)
            # Y = L^{-1} W_XX L^{-T}: tr(A^{-1} W_XX) = tr(Y), and M_c^T W_XX M_c = V_c^T Y V_c
            self._Y = self._Linv @ self._Wxx @ self._Linv.T
            iv0 -= float(np.trace(self._Y))
        self.base_value = max(iv0, 0.0)  # J with no candidates
        self._key: tuple[np.ndarray, np.ndarray] | None = None
        self._state: dict[str, np.ndarray] = {}
        self._value = 0.0

    def _check(self, Xc: object, noise_c: object) -> tuple[np.ndarray, np.ndarray]:
        X = check_points("Xc", Xc, self.dim)
        return X, check_vector("noise_c", noise_c, X.shape[0], nonnegative=True)

    def value(self, Xc: np.ndarray, noise_c: np.ndarray | float) -> float:
        """``J``: the integrated posterior variance after conditioning on ``Xc``."""
        X, nc = self._check(Xc, noise_c)
        if X.shape[0] == 0:
            return self.base_value
        return self._ensure_forward(X, nc)

    def value_and_grad(self, Xc: np.ndarray, noise_c: np.ndarray | float) -> TraceGradient:
        """``J`` with ``dJ/dXc`` (``[m, d]``) and ``dJ/dnoise_c`` (``[m]``), exact."""
        X, nc = self._check(Xc, noise_c)
        if X.shape[0] == 0:
            return TraceGradient(self.base_value, np.zeros((0, self.dim)), np.zeros(0))
        value = self._ensure_forward(X, nc)
        return self._gradient(X, value)

    def _ensure_forward(self, Xc: np.ndarray, nc: np.ndarray) -> float:
        key = self._key
        if key is not None and np.array_equal(key[0], Xc):
            if np.array_equal(key[1], nc):
                return self._value
            # the same points with other noises (e.g. the drill selection trying drill sets on
            # one route): the kernel integrals and covariances are kept, only C changes
            return self._factor(Xc, nc, self._state)
        self._key = None
        kern = self.kernel
        st: dict[str, Any] = {}
        m, k = Xc.shape[0], self.n_obs
        Z = np.vstack([Xc, self._X]) if k else Xc
        W, aux = self._box_integrals(Xc, Z)
        Kcc = kern.matrix(Xc, Xc)
        C = Kcc.copy()
        Omega = W[:, :m].copy()
        if k:
            Kcx = kern.matrix(Xc, self._X)  # [m, k]
            Vc_T = Kcx @ self._Linv.T  # (L^{-1} K_Xc)^T
            Mc_T = Vc_T @ self._Linv  # (A^{-1} K_Xc)^T, [m, k]
            C -= Vc_T @ Vc_T.T
            T1 = W[:, m:] @ Mc_T.T
            Omega -= T1 + T1.T
            Omega += Vc_T @ self._Y @ Vc_T.T
            st.update(Kcx=Kcx, Mc_T=Mc_T)
        st.update(Kcc=Kcc, C0=C, Omega=Omega, W=W, Z=Z, **aux)
        return self._factor(Xc, nc, st)

    def _box_integrals(self, Xc: np.ndarray, Z: np.ndarray) -> tuple[np.ndarray, dict]:
        """``W [m, m + k]``: the box integrals of the candidates' kernel columns against those of
        ``Z = [Xc; X]``, in closed form, and what :meth:`_box_gradient` needs of them."""
        kern = self.kernel
        m = Xc.shape[0]
        ls, s2 = self._ls, kern.variance
        lo, hi = self.bounds
        # per axis the brackets erf(u) + erf(v) over the pairs (candidate, [candidates;
        # observations]): two erf per pair and axis, the bulk of the cost
        c = 0.5 / ls
        d2 = np.zeros((m, Z.shape[0]))
        brs, axes = [], []
        for t in range(self.dim):
            a, z = Xc[:, t, None], Z[None, :, t]
            diff = a - z
            d2 += diff * diff
            pair_sum = a + z
            u = (pair_sum - 2.0 * lo[t]) * c
            v = (2.0 * hi[t] - pair_sum) * c
            brs.append(erf(u) + erf(v))
            axes.append((u, v))
        W = np.exp(-d2 * (c * c))  # prod over axes of exp(-(a_t - b_t)^2 / (4 l^2))
        e = W.copy()
        scale = s2 * s2 * (0.5 * _SQRT_PI * ls) ** self.dim
        W *= scale
        for br in brs:
            W *= br
        return W, dict(e=e, brs=brs, axes=axes, scale=scale)

    def _box_gradient(self, Xc: np.ndarray, G: np.ndarray, st: dict) -> np.ndarray:
        """``sum_j G_ij dW(c_i, z_j)/dc_i`` ``[m, d]`` (the first argument only)."""
        ls = self._ls
        W, Z, e, brs = st["W"], st["Z"], st["e"], st["brs"]
        GW = G * W
        d_x = np.empty((Xc.shape[0], self.dim))
        # dW/da_t = -(a_t - b_t) W / (2 l^2) + scale e prod_{r != t} br_r dbr_t/da_t, with
        # dbr_t/da_t = (exp(-u_t^2) - exp(-v_t^2)) / (l sqrt(pi))
        for t, (u, v) in enumerate(st["axes"]):
            dbr = np.exp(-u * u)
            dbr -= np.exp(-v * v)
            dbr *= e
            for r, br in enumerate(brs):
                if r != t:
                    dbr *= br
            diff = Xc[:, t, None] - Z[None, :, t]
            d_x[:, t] = np.einsum("ij,ij->i", G, dbr) * (st["scale"] / (ls * _SQRT_PI))
            d_x[:, t] -= np.einsum("ij,ij->i", GW, diff) / (2.0 * ls * ls)
        return d_x

    def _factor(self, Xc: np.ndarray, nc: np.ndarray, st: dict) -> float:
        """The noise-dependent rest of the forward pass from the state ``_ensure_forward`` built:
        ``C = Sigma_cc + diag(nc + jitter)``, ``C^{-1}`` and ``J``."""
        self._key = None
        m = Xc.shape[0]
        C = st["C0"].copy()
        C.flat[:: m + 1] += nc + self.jitter
        s2 = self.kernel.variance
        Lc, _ = cholesky_escalating(C, self.jitter, s2, what="the candidates' posterior covariance")
        Lci, info = lapack.dtrtri(Lc.T, lower=0)  # upper factor of C^{-1} = Lc^{-T} Lc^{-1}
        if info != 0:  # pragma: no cover - potrf never returns a singular factor
            raise BeliefError(f"triangular inverse failed (LAPACK info {info}).")
        Ci = Lci @ Lci.T  # Lci is (Lc^{-1})^T
        value = self.base_value - float(np.einsum("ij,ij->", Ci, st["Omega"]))
        st["Ci"] = Ci
        self._state, self._value = st, value
        self._key = (Xc.copy(), nc.copy())
        return value

    def _gradient(self, Xc: np.ndarray, value: float) -> TraceGradient:
        st, kern = self._state, self.kernel
        m, k = Xc.shape[0], self.n_obs
        Ci, Omega = st["Ci"], st["Omega"]
        P = Ci @ Omega @ Ci
        P = 0.5 * (P + P.T)
        # G = [-2 C^{-1} | 2 C^{-1} M_c^T]: weights of dW(c_i, z_j)/dc_i (the candidates' block
        # counts twice, as a row and as a column, dW(a, a)/da through both arguments)
        G = np.empty((m, m + k))
        np.multiply(Ci, -2.0, out=G[:, :m])
        blocks = [(2.0 * P, st["Kcc"], Xc)]  # K_cc likewise enters as a row and a column
        if k:
            Mc_T = st["Mc_T"]
            np.matmul(Ci, Mc_T, out=G[:, m:])
            G[:, m:] *= 2.0
            Gx = 2.0 * ((Ci @ (st["W"][:, m:] - Mc_T @ self._Wxx)) @ self._Ainv - P @ Mc_T)
            blocks.append((Gx, st["Kcx"], self._X))
        d_x = self._box_gradient(Xc, G, st)
        d_x += kern.grad_first(Xc, blocks)
        return TraceGradient(value, d_x, P.diagonal().copy())


#: Gauss-Legendre nodes per axis of :class:`GaussLegendreVarianceObjective` (at least), and per
#: length scale of the box's side.
GL_NODES = 40
GL_NODES_PER_LENGTH_SCALE = 4.0


@functools.lru_cache(maxsize=32)
def _gauss_legendre(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Nodes and weights of the ``n``-point Gauss-Legendre rule on [-1, 1] (read-only, cached:
    ``leggauss`` costs about 2 ms at n = 40, and a planner builds an objective every plan)."""
    g, w = np.polynomial.legendre.leggauss(n)
    g.flags.writeable = False
    w.flags.writeable = False
    return g, w


class GaussLegendreVarianceObjective(IntegratedVarianceObjective):
    """:class:`IntegratedVarianceObjective` with the box integrals by Gauss-Legendre quadrature.

    The squared-exponential kernel factorises over the axes, so each factor of
    ``W(a, b) = s^4 prod_t w_t(a_t, b_t)`` is a one-dimensional integral of two Gaussians,
    ``w_t(a, b) = sum_q omega_q phi(xi_q - a) phi(xi_q - b)`` with ``phi(r) = exp(-r^2 / (2 l^2))``
    on ``n_t`` Gauss-Legendre nodes ``xi_q`` of the axis: a product ``Phi_c diag(omega) Phi_Z^T``
    of ``n_t`` columns instead of two ``erf`` per pair, and
    ``dw_t/da = sum_q omega_q ((xi_q - a) / l^2) phi(xi_q - a) phi(xi_q - b)``. The columns of the
    fixed observations are computed once. ``n_t = max(nodes, ceil(4 (hi_t - lo_t) / l))``: the
    integrand is smooth on the scale ``l``; on the boxes of the tests (up to 13 length scales a
    side) the value equals the closed form to about 1e-13 relative (tests/test_gp_integrated.py).
    Everything else (the Schur-complement algebra, the gradient) is the closed form's.
    """

    def __init__(self, belief: GPBelief, bounds: object, nodes: int = GL_NODES) -> None:
        super().__init__(belief, bounds)
        if isinstance(nodes, bool) or not isinstance(nodes, (int, np.integer)) or nodes < 2:
            raise BeliefError(f"nodes must be an integer >= 2 per axis, got {nodes!r}.")
        lo, hi = self.bounds
        ls = self._ls
        self._rules = []
        for t in range(self.dim):
            n_t = max(int(nodes), math.ceil(GL_NODES_PER_LENGTH_SCALE * (hi[t] - lo[t]) / ls))
            g, w = _gauss_legendre(n_t)
            xi = lo[t] + (hi[t] - lo[t]) * (g + 1.0) / 2.0
            self._rules.append((xi, w * (hi[t] - lo[t]) / 2.0))
        self.nodes_per_axis = tuple(len(r[0]) for r in self._rules)
        self._phi_X = [self._phi(self._X[:, t], t) for t in range(self.dim)]

    def _phi(self, a: np.ndarray, t: int) -> np.ndarray:
        xi = self._rules[t][0]
        r = xi[None, :] - a[:, None]
        return np.exp(r * r * (-0.5 / (self._ls**2)))

    def _box_integrals(self, Xc: np.ndarray, Z: np.ndarray) -> tuple[np.ndarray, dict]:
        inv_l2 = 1.0 / (self._ls**2)
        ws, dws = [], []
        for t in range(self.dim):
            xi, omega = self._rules[t]
            phi_c = self._phi(Xc[:, t], t)  # [m, n_t]
            phi_Z = np.vstack((phi_c, self._phi_X[t])) if self.n_obs else phi_c
            left = phi_c * omega
            ws.append(left @ phi_Z.T)
            left *= (xi[None, :] - Xc[:, t, None]) * inv_l2
            dws.append(left @ phi_Z.T)
        s4 = self.kernel.variance**2
        W = s4 * ws[0]
        for w in ws[1:]:
            W = W * w
        return W, dict(ws=ws, dws=dws, s4=s4)

    def _box_gradient(self, Xc: np.ndarray, G: np.ndarray, st: dict) -> np.ndarray:
        ws, dws = st["ws"], st["dws"]
        d_x = np.empty((Xc.shape[0], self.dim))
        for t in range(self.dim):
            dW = st["s4"] * dws[t]
            for r, w in enumerate(ws):
                if r != t:
                    dW = dW * w
            d_x[:, t] = np.einsum("ij,ij->i", G, dW)
        return d_x


def integrated_variance(
    belief: GPBelief,
    bounds: object,
    Xc: np.ndarray | None = None,
    noise_c: np.ndarray | float | None = None,
) -> float:
    """The posterior variance integrated over ``bounds`` (after candidates ``Xc`` if given)."""
    if (Xc is None) != (noise_c is None):
        raise BeliefError("pass Xc and noise_c together (one noise variance per candidate).")
    obj = IntegratedVarianceObjective(belief, bounds)
    if Xc is None or noise_c is None:
        return obj.base_value
    return obj.value(Xc, noise_c)


class QuadratureVarianceObjective:
    """The integrated posterior variance by Gauss-Legendre quadrature, for any kernel.

    Kernels without the closed form of :class:`IntegratedVarianceObjective` here (Matern, or
    one length scale per axis) integrate by a tensor Gauss-Legendre rule of ``nodes`` points per
    axis: ``J = sum_q w_q var_post(x_q)``, the weighted mode of
    :class:`~aippms_opt.gp_objective.TraceObjective` on the nodes, so the gradient is the exact
    gradient of the quadrature sum. Its error against the integral shrinks with ``nodes``; measured
    at length scale 0.1 on the unit square (15 readings and 10 candidates, relative to the closed
    form for SE and to 160 nodes for Matern): SE 3e-5 at 16 nodes per axis, 2e-10 at 24, 2e-15 at
    32; at 32 nodes Matern 5/2 3e-6, 3/2 3e-5 and 1/2 (not smooth at the readings) 4e-4. Scale
    ``nodes`` with the domain's side over the length scale (``tests/test_gp_integrated.py``).
    Same interface as :class:`IntegratedVarianceObjective` (``value``, ``value_and_grad``,
    ``bounds``, ``volume``).
    """

    def __init__(self, belief: GPBelief, bounds: object, nodes: int = 32) -> None:
        _check_belief(belief)
        if isinstance(nodes, bool) or not isinstance(nodes, (int, np.integer)) or nodes < 2:
            raise BeliefError(f"nodes must be an integer >= 2 per axis, got {nodes!r}.")
        self.dim = belief.dim
        self.bounds = check_bounds(bounds, self.dim)
        lo, hi = self.bounds
        self.volume = float(np.prod(hi - lo))
        t, w = np.polynomial.legendre.leggauss(int(nodes))
        axes = [lo[i] + (hi[i] - lo[i]) * (t + 1.0) / 2.0 for i in range(self.dim)]
        wts = [w * (hi[i] - lo[i]) / 2.0 for i in range(self.dim)]
        grid = np.meshgrid(*axes, indexing="ij")
        self.nodes = np.column_stack([g.ravel() for g in grid])
        weight = wts[0]
        for wi in wts[1:]:
            weight = np.multiply.outer(weight, wi)
        self.weights = np.ascontiguousarray(weight.ravel())
        self._trace = TraceObjective(belief, self.nodes)

    def value(self, Xc: np.ndarray, noise_c: np.ndarray | float) -> float:
        """``J``: the quadrature of the posterior variance after conditioning on ``Xc``."""
        return float(self.weights @ self._trace.variances(Xc, noise_c))

    def value_and_grad(self, Xc: np.ndarray, noise_c: np.ndarray | float) -> TraceGradient:
        """``J`` with the exact gradient of the quadrature sum."""
        return self._trace.value_and_grad(Xc, noise_c, weights=self.weights)


def integrated_variance_objective(
    belief: GPBelief, bounds: object, nodes: int = 32
) -> IntegratedVarianceObjective | QuadratureVarianceObjective:
    """For a squared-exponential kernel with one length scale, the closed-form algebra with its
    box integrals by the per-axis Gauss-Legendre rule (:class:`GaussLegendreVarianceObjective`,
    equal to the erf closed form to about 1e-13 and cheaper); else the quadrature of the
    posterior variance itself, :class:`QuadratureVarianceObjective` (``nodes`` per axis)."""
    _check_belief(belief)
    kernel = belief.kernel
    if isinstance(kernel, SquaredExponential) and not isinstance(kernel.length_scale, tuple):
        return GaussLegendreVarianceObjective(belief, bounds)
    return QuadratureVarianceObjective(belief, bounds, nodes)
