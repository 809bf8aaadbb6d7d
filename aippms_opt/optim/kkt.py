"""The KKT stationarity test of the constrained descents (docs/method.md §3).

At a trajectory ``(x, u)`` of the dynamics, with the objective's gradient in the controls ``g``
(:func:`adjoint_gradient`) and the gradients
``n_i`` in the controls of the constraints that are active or nearly so (slack ``s_i``), the
residual is

.. math::

    r = \\min_{\\lambda \\ge 0} \\Big( \\lVert g + \\textstyle\\sum_i \\lambda_i n_i \\rVert^2
        + \\textstyle\\sum_i (\\lambda_i s_i)^2 \\Big)^{1/2},

stationarity and complementarity in one non-negative least-squares problem: ``r = 0`` exactly at
a KKT point of the control-parametrised problem. Unlike the size of a descent direction it does
not depend on the descent QP's metric or the step units the QP is posed in. The constraint rows
are those of :func:`~aippms_opt.optim.constraints.linearise` at step 1 (physical units): the
control ball (gradient ``u_t / |u_t|``), control boxes and rows ``E_t v_t <= e_t``, and state rows
``F_t z_t <= f_t`` carried to the controls by the dynamics' Jacobians.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
from scipy.optimize import nnls

from aippms_opt.optim.dynamics import Dynamics, SingleIntegrator

__all__ = ["NEAR_ACTIVE", "adjoint_gradient", "kkt_residual", "state_row_gradients"]

#: Constraints with a slack up to this (relative to 1 + the row's scale) enter the test.
NEAR_ACTIVE = 1e-3


def adjoint_gradient(
    dynamics: Dynamics, x: np.ndarray, uc: np.ndarray, gx: np.ndarray, gu: np.ndarray
) -> np.ndarray:
    """``dJ/dc [T, m]``: the gradient of ``J(rollout(x0, c), c)`` in the (clamped) controls.

    The adjoint recursion of the module docstring; for :class:`SingleIntegrator` it is
    ``gu_t + h sum_{s > t} gx_s``.
    """
    if type(dynamics).jacobians is SingleIntegrator.jacobians:
        tail = np.cumsum(gx[:0:-1], axis=0)[::-1]  # sum_{s >= t+1} gx_s, [T, n]
        return gu + dynamics.h * tail
    A, B = dynamics.jacobians(x[:-1], uc)
    T = uc.shape[0]
    out = np.empty_like(uc)
    lam = gx[T].copy()
    for t in range(T - 1, -1, -1):
        out[t] = gu[t] + B[t].T @ lam
        lam = gx[t] + A[t].T @ lam
    return out


def state_row_gradients(
    dynamics: Dynamics, x: np.ndarray, u: np.ndarray, t: np.ndarray, rows: np.ndarray
) -> np.ndarray:
    """Gradients in the controls ``[k, T, m]`` of the state rows ``rows[i] . z_{t[i]}``."""
    T, m = u.shape
    out = np.zeros((len(t), T, m))
    if type(dynamics).jacobians is SingleIntegrator.jacobians:
        for i, (ti, row) in enumerate(zip(t, rows, strict=True)):
            out[i, :ti] = dynamics.h * row  # z_t = h sum_{s < t} v_s
        return out
    zero_u = np.zeros_like(u)
    for i, (ti, row) in enumerate(zip(t, rows, strict=True)):
        gx = np.zeros_like(x)
        gx[ti] = row
        out[i] = adjoint_gradient(dynamics, x, u, gx, zero_u)
    return out


def kkt_residual(
    dynamics: Dynamics,
    x: np.ndarray,
    u: np.ndarray,
    gx: np.ndarray,
    gu: np.ndarray,
    lq: Mapping[str, np.ndarray],
) -> tuple[float, float]:
    """``(r, |g|)``: the KKT residual of the module docstring and the gradient's norm.

    ``lq`` holds the constraint rows of :func:`~aippms_opt.optim.constraints.linearise` at
    ``(x, u)`` with ``step = 1``.
    """
    g = adjoint_gradient(dynamics, x, u, gx, gu)
    T, m = u.shape
    cols: list[np.ndarray] = []
    slack: list[float] = []

    def add(col: np.ndarray, s: float, scale: float) -> None:
        if s <= NEAR_ACTIVE * (1.0 + scale):
            cols.append(col.ravel())
            slack.append(max(s, 0.0))

    if "ball_center" in lq:
        radius = np.asarray(lq["ball_radius"])
        center = np.asarray(lq["ball_center"])
        for t in range(T):
            d = -center[t]  # the ball is |v + u_t| <= radius: its normal at v = 0 is u_t / |u_t|
            norm = float(np.linalg.norm(d))
            if norm > 0.0:
                col = np.zeros((T, m))
                col[t] = d / norm
                add(col, float(radius[t]) - norm, float(radius[t]))
    for key, sign in (("v_max", 1.0), ("v_min", -1.0)):
        if key in lq:
            bound = np.asarray(lq[key])
            for t, i in zip(*np.nonzero(np.isfinite(bound)), strict=True):
                col = np.zeros((T, m))
                col[t, i] = sign
                add(col, sign * float(bound[t, i]), abs(float(bound[t, i])))
    if "E" in lq:
        E, e = np.asarray(lq["E"]), np.asarray(lq["e"])
        for t in range(T):
            for k in range(E.shape[1]):
                col = np.zeros((T, m))
                col[t] = E[t, k]
                add(col, float(e[t, k]), float(np.abs(E[t, k]).max(initial=0.0)))
    if "F" in lq:
        F, f = np.asarray(lq["F"]), np.asarray(lq["f"])
        ts, ks = np.nonzero(f[1:] <= NEAR_ACTIVE * (1.0 + np.abs(F[1:]).max(axis=2)))
        ts = ts + 1
        if len(ts):
            grads = state_row_gradients(dynamics, x, u, ts, F[ts, ks])
            for i in range(len(ts)):
                scale = float(np.abs(F[ts[i], ks[i]]).max(initial=0.0))
                add(grads[i], float(f[ts[i], ks[i]]), scale)
    gnorm = float(np.linalg.norm(g))
    if not cols:
        return gnorm, gnorm
    N = np.column_stack(cols)
    k = N.shape[1]
    A = np.vstack((N, np.diag(slack)))
    b = np.concatenate((-g.ravel(), np.zeros(k)))
    _, r = nnls(A, b, maxiter=50 * k)
    return (float(r) if math.isfinite(r) else math.inf), gnorm
