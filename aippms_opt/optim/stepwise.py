"""The rover's single integrator with a duration per step (:class:`StepwiseIntegrator`), the
model of the receding horizon's macro-steps (docs/method.md §3, "Receding horizon";
:mod:`aippms_opt.planners.gp_pto_receding`), and its line-search trial evaluator."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from aippms_opt.errors import ProblemError
from aippms_opt.optim.dynamics import Dynamics, displacement_rollout, norm_clamp
from aippms_opt.optim.linesearch import PlanarTrial

if TYPE_CHECKING:  # pragma: no cover
    from aippms_opt.optim import Objective

__all__ = ["StepwiseIntegrator", "StepwiseTrial"]


class StepwiseIntegrator(Dynamics):
    """The rover's single integrator with a duration ``h_t`` per step, in scaled controls.

    The control of step ``t`` is ``w_t = sqrt(h_t) u_t`` with ``u_t`` the velocity:
    ``x_{t+1} = x_t + sqrt(h_t) w_t`` and ``|w_t| <= sqrt(h_t) max_speed`` (the speed limit per unit
    time). In these controls the control cost ``1/2 sum_t h_t u_t^T R u_t`` of the unit steps a
    macro-step stands for (its velocity repeated ``h_t`` times) is the plain ``1/2 sum_t w_t^T R
    w_t`` of :class:`~aippms_opt.optim.ControlTerm`, and the optimiser's metric ``|dw_t|^2 = h_t
    |du_t|^2`` is that of the repeated unit controls, so a descent step moves a long macro-step as
    much as its unit steps would move. ``h_t = 1`` is a unit step (``w_t = u_t``). Planar
    (``n = m = 2``); controls must have exactly ``len(h)`` rows.

    Parameters
    ----------
    h : array [T]
        Durations, each > 0.
    max_speed : float
        Norm bound on the velocity (> 0).
    """

    n = m = 2
    h: np.ndarray  # type: ignore[assignment]  # one duration per step, not the base's one h

    def __init__(self, h: np.ndarray, max_speed: float) -> None:
        try:
            hh = np.array(h, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ProblemError(f"StepwiseIntegrator: h must be durations, got {h!r}.") from exc
        if hh.ndim != 1 or not np.all(np.isfinite(hh)) or np.any(hh <= 0):
            raise ProblemError(
                f"StepwiseIntegrator: h must be a 1-d array of durations > 0, got {h!r}."
            )
        hh.flags.writeable = False
        self.h = hh
        if not (isinstance(max_speed, (int, float)) and math.isfinite(max_speed) and max_speed > 0):
            raise ProblemError(
                f"StepwiseIntegrator: max_speed must be a number > 0, got {max_speed!r}."
            )
        self.max_speed = float(max_speed)
        self.scale = np.sqrt(hh)  # w_t = scale_t u_t
        self._S = self.scale[:, None]

    def __repr__(self) -> str:
        return f"StepwiseIntegrator(T={len(self.h)}, max_speed={self.max_speed})"

    def _check_length(self, T: int) -> None:
        if T != len(self.h):
            raise ProblemError(
                f"StepwiseIntegrator: controls have {T} rows but the model has {len(self.h)} "
                "durations; build the model for this horizon."
            )

    def controls(self, velocity: np.ndarray) -> np.ndarray:
        """Scaled controls ``w = sqrt(h) u`` of velocities ``u [T, 2]``."""
        return self._S * np.asarray(velocity, dtype=float)

    def velocities(self, w: np.ndarray) -> np.ndarray:
        """Velocities ``u = w / sqrt(h)`` of scaled controls ``w [T, 2]``."""
        return np.asarray(w, dtype=float) / self._S

    def transition(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Batched over the horizon: ``x [T, 2]``, ``w [T, 2]`` (row ``t`` uses ``h_t``)."""
        x, u = np.asarray(x, dtype=float), np.asarray(u, dtype=float)
        self._check_length(u.shape[0] if u.ndim == 2 else -1)
        return x + self._S * u

    def ball_radii(self, T: int) -> np.ndarray:
        """The clamp's radius per step, ``sqrt(h_t) max_speed`` (``[T]``; the quasi-Newton
        descent's bounds, :func:`~aippms_opt.optim.quasi_newton.control_limits`)."""
        self._check_length(T)
        return self.scale * self.max_speed

    def clamp_control(self, u: np.ndarray) -> np.ndarray:
        """Row ``t`` onto the ball of radius ``sqrt(h_t) max_speed`` (``[T, 2]``)."""
        u = np.asarray(u, dtype=float)
        self._check_length(u.shape[0] if u.ndim == 2 else -1)
        return self._S * norm_clamp(u / self._S, self.max_speed)

    def jacobians(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x, u = self._check_batch(x, u)
        self._check_length(u.shape[0])
        A = np.broadcast_to(np.eye(2), (len(self.h), 2, 2)).copy()
        return A, A * self.scale[:, None, None]

    def rollout(self, x0: np.ndarray, u: np.ndarray) -> np.ndarray:
        return displacement_rollout(self, x0, u, self._S)

    def fast_trial(
        self,
        objective: Objective,
        x0: np.ndarray,
        x: np.ndarray,
        u: np.ndarray,
        z: np.ndarray,
        v: np.ndarray,
        K: np.ndarray,
    ) -> StepwiseTrial:
        """The line search's trial evaluator for these dynamics (:class:`StepwiseTrial`)."""
        return StepwiseTrial(self, objective, x0, x, u, z, v, K)

    def project(
        self, x0: np.ndarray, alpha: np.ndarray, mu: np.ndarray, K: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        T = mu.shape[0]
        self._check_length(T)
        # As SingleIntegrator's projection: on the prefix where the candidate is already feasible
        # (x_t == alpha_t to round-off) and unclamped the feedback vanishes and the projection is
        # the open-loop rollout (vectorised); from the first other step on, a loop on Python
        # floats (numpy calls on length-2 vectors cost more in overhead than the work).
        free = np.empty((T + 1, 2))
        free[0] = x0
        np.cumsum(self._S * mu, axis=0, out=free[1:])
        free[1:] += x0
        tol = 1e-12 * (1.0 + float(np.abs(alpha).max(initial=0.0)))
        bad = np.abs(free[:-1] - alpha[:-1]).max(axis=1) > tol
        bad |= np.einsum("ti,ti->t", mu, mu) > self.h * self.max_speed**2
        t0 = int(np.argmax(bad)) if bad.any() else T
        if t0 == T:
            return free, np.array(mu, dtype=float)
        al, mul, Kl = alpha.tolist(), mu.tolist(), K.reshape(T, 4).tolist()
        sl = self.scale.tolist()
        px, py = float(free[t0, 0]), float(free[t0, 1])
        xs, us = free[: t0 + 1].ravel().tolist(), mu[:t0].ravel().tolist()
        for t in range(t0, T):
            ex, ey = px - al[t][0], py - al[t][1]
            k, m_ = Kl[t], mul[t]
            ux = m_[0] + k[0] * ex + k[1] * ey
            uy = m_[1] + k[2] * ex + k[3] * ey
            st = sl[t]
            cap = st * self.max_speed
            norm = math.sqrt(ux * ux + uy * uy)
            if norm > cap:
                ux, uy = ux * (cap / norm), uy * (cap / norm)
            px += st * ux
            py += st * uy
            xs += (px, py)
            us += (ux, uy)
        return np.array(xs).reshape(T + 1, 2), np.array(us).reshape(T, 2)


class StepwiseTrial(PlanarTrial):
    """Line-search trial evaluator of :class:`StepwiseIntegrator` (``make_trial``'s fast path).

    :class:`~aippms_opt.optim.linesearch.PlanarTrial` with :meth:`StepwiseIntegrator.project`'s
    arithmetic: the step ``sqrt(h_t) w_t``, the open-loop prefix while ``|w_t|^2 <= h_t
    max_speed^2`` and the clamp ``sqrt(h_t) max_speed / |w_t|``, so the trajectory is that of
    the reference evaluator bit for bit, with the same early rejection of rollouts that leave the
    boundary box.
    """

    sqrt_clamp = True

    def step_constants(self, dynamics: Dynamics, T: int) -> list[tuple[float, float, float]]:
        assert isinstance(dynamics, StepwiseIntegrator)
        dynamics._check_length(T)
        ms = dynamics.max_speed
        ms2 = ms**2
        return [
            (s, h * ms2, s * ms)
            for s, h in zip(dynamics.scale.tolist(), dynamics.h.tolist(), strict=True)
        ]
