"""Discrete-time robot dynamics for projection-based trajectory optimisation.

Notation (ARCHITECTURE.md): states ``x`` are ``[T+1, n]``, controls ``u`` are ``[T, m]``, the
linearisation of the discrete map is ``A [T, n, n]``, ``B [T, n, m]`` (paper eq. "Linearize":
``A~_t = I + A_t dt``, ``B~_t = B_t dt``; here the discrete Jacobians are returned directly).

Every model is a discrete map ``x_{t+1} = f(x_t, clamp(u_t))``. ``clamp_control`` is the model's
actuator limit (identity when it has none) and is applied whenever a control is integrated
(``step``, ``rollout``, ``project``). ``jacobians`` is the derivative of the *unclamped* map
evaluated at the clamped control: the clamp is treated as part of the projection, not of the
linearisation (docs/method.md §3: for the rover ``A = I``, ``B = h I``). Differentiating through
an active norm clamp would zero the radial component of ``B`` and stall the descent at full speed.

A model that gives no Jacobians gets them from CasADi automatic differentiation: implement
``symbolic(x, u)`` returning the next state as a CasADi expression (or use :class:`CasadiDynamics`).
"""

from __future__ import annotations

import abc
import math
from collections.abc import Callable
from typing import Any

import numpy as np

from aippms_opt.checks import check_float
from aippms_opt.errors import ProblemError

__all__ = [
    "Dynamics",
    "SingleIntegrator",
    "DoubleIntegrator",
    "Unicycle",
    "CasadiDynamics",
    "norm_clamp",
    "displacement_rollout",
    "project_trajectory",
]


def norm_clamp(u: np.ndarray, max_norm: float) -> np.ndarray:
    """Scale every row of ``u [..., m]`` whose Euclidean norm exceeds ``max_norm`` onto the ball."""
    u = np.asarray(u, dtype=float)
    norm = np.linalg.norm(u, axis=-1, keepdims=True)
    scale = np.minimum(1.0, max_norm / np.maximum(norm, 1e-300))
    return u * scale


def _positive(name: str, value: float, what: str) -> float:
    return check_float(name, value, minimum=0.0, strict_min=True, what=what)


def _dimension(name: str, value: object, what: str) -> int:
    """``value`` as an integer >= 1, or a :class:`ProblemError` (never a bare TypeError)."""
    try:
        out = int(value)  # type: ignore[call-overload]
        ok = not isinstance(value, bool) and out == value and out >= 1
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ProblemError(f"{what}: {name} must be a positive integer, got {value!r}.")
    return out


class Dynamics(abc.ABC):
    """A discrete-time model ``x_{t+1} = f(x_t, clamp(u_t))`` with ``n`` states and ``m`` controls.

    Subclasses implement :meth:`transition` (batched, unclamped, numpy) and either
    :meth:`jacobians` or :meth:`symbolic` (CasADi expression; Jacobians then come by AD).
    """

    n: int
    m: int
    h: float

    # ------------------------------------------------------------------ the model
    @abc.abstractmethod
    def transition(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Unclamped discrete map, batched: ``x [..., n]``, ``u [..., m]`` -> ``[..., n]``."""

    def clamp_control(self, u: np.ndarray) -> np.ndarray:
        """Actuator limit applied before integration, ``[..., m]`` -> ``[..., m]`` (identity)."""
        return np.asarray(u, dtype=float)

    def symbolic(self, x: Any, u: Any) -> Any:
        """Next state as a CasADi expression of ``x (n x 1)`` and ``u (m x 1)`` (unclamped).

        Override this to get :meth:`jacobians` by automatic differentiation.
        """
        raise NotImplementedError(
            f"{type(self).__name__} defines neither jacobians() nor symbolic(); implement one of "
            "them (symbolic() returns the next state as a CasADi expression and gives Jacobians by "
            "automatic differentiation)."
        )

    # ------------------------------------------------------------------ derived
    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """One step ``x [n]``, ``u [m]`` -> ``[n]`` with the clamp applied first."""
        return self.transition(np.asarray(x, dtype=float), self.clamp_control(u))

    def jacobians(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Jacobians of the discrete map at ``(x_t, clamp(u_t))``: ``x [T,n]``, ``u [T,m]``.

        Returns ``A [T, n, n]`` and ``B [T, n, m]``. The default uses CasADi AD of
        :meth:`symbolic`; the CasADi function is built once per model.
        """
        x, u = self._check_batch(x, u)
        fn = getattr(self, "_ad_jacobian_fn", None)
        if fn is None:
            fn = _build_ad_jacobians(self.symbolic, self.n, self.m)
            self._ad_jacobian_fn = fn
        return _eval_ad_jacobians(fn, x, self.clamp_control(u), self.n, self.m)

    def rollout(self, x0: np.ndarray, u: np.ndarray) -> np.ndarray:
        """States ``[T+1, n]`` from ``x0 [n]`` under controls ``u [T, m]`` (clamp applied)."""
        x0 = self._check_state(x0)
        u = self._check_controls(u)
        uc = self.clamp_control(u)
        x = np.empty((u.shape[0] + 1, self.n))
        x[0] = x0
        for t in range(u.shape[0]):
            x[t + 1] = self.transition(x[t], uc[t])
        return x

    def project(
        self, x0: np.ndarray, alpha: np.ndarray, mu: np.ndarray, K: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Projection operator of the paper (Hauser 2002): a feasible trajectory near a candidate.

        ``u_t = clamp(mu_t + K_t (x_t - alpha_t))``, ``x_{t+1} = f(x_t, u_t)``, ``x_0 = x0``, with
        ``K [T, m, n]`` the LQR gains in the solvers' convention ``v_t = K_t z_t + k_t``
        (``K_t = -(R + B'PB)^{-1} B'PA``). The paper writes ``mu_t + K_t (alpha_t - x_t)`` with the
        opposite sign convention of the gain (``u = -K x``); both are the stabilising feedback.
        Returns ``(x [T+1, n], u [T, m])``; the returned controls are the clamped ones, so
        ``x == rollout(x0, u)`` exactly.
        """
        T = mu.shape[0]
        x = np.empty((T + 1, self.n))
        u = np.empty((T, self.m))
        x[0] = x0
        for t in range(T):
            ut = self.clamp_control(mu[t] + K[t] @ (x[t] - alpha[t]))
            u[t] = ut
            x[t + 1] = self.transition(x[t], ut)
        return x, u

    # ------------------------------------------------------------------ validation
    def _as_float_array(self, name: str, value: object) -> np.ndarray:
        try:
            return np.asarray(value, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ProblemError(
                f"{type(self).__name__}: {name} must be an array of numbers, got {value!r}."
            ) from exc

    def _check_state(self, x0: np.ndarray) -> np.ndarray:
        x0 = self._as_float_array("x0", x0)
        if x0.shape != (self.n,):
            raise ProblemError(
                f"{type(self).__name__}: x0 must be a finite vector of shape ({self.n},), "
                f"got shape {x0.shape}."
            )
        if not np.all(np.isfinite(x0)):
            raise ProblemError(f"{type(self).__name__}: x0 must be finite; {nonfinite('x0', x0)}.")
        return x0

    def _check_controls(self, u: np.ndarray) -> np.ndarray:
        u = self._as_float_array("controls", u)
        if u.ndim != 2 or u.shape[1] != self.m:
            raise ProblemError(
                f"{type(self).__name__}: controls must be a finite array of shape [T, {self.m}], "
                f"got shape {u.shape}."
            )
        if not np.all(np.isfinite(u)):
            raise ProblemError(
                f"{type(self).__name__}: controls must be finite; {nonfinite('u', u)}."
            )
        return u

    def _check_batch(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x = self._as_float_array("x", x)
        u = self._check_controls(u)
        if x.shape != (u.shape[0], self.n):
            raise ProblemError(
                f"{type(self).__name__}.jacobians: x must have shape [T, {self.n}] with the same "
                f"T as u [T, {self.m}]; got x {x.shape} and u {u.shape} (pass x[:-1] of a "
                "trajectory)."
            )
        return x, u


def nonfinite(name: str, arr: np.ndarray) -> str:
    """``"x0[1] is nan"``: the first non-finite entry of ``arr`` and its index (and how many)."""
    bad = np.argwhere(~np.isfinite(arr))
    if not len(bad):
        return f"{name} is finite"
    idx = tuple(int(i) for i in bad[0])
    where = ", ".join(str(i) for i in idx)
    more = f" ({len(bad)} non-finite entries in all)" if len(bad) > 1 else ""
    return f"{name}[{where}] is {arr[idx]}{more}"


def _build_ad_jacobians(builder: Callable[[Any, Any], Any], n: int, m: int) -> Any:
    """CasADi ``Function(x, u) -> (f, df/dx, df/du)`` from an expression builder."""
    import casadi as ca

    xs = ca.SX.sym("x", n)
    us = ca.SX.sym("u", m)
    try:
        fx = ca.vec(ca.SX(builder(xs, us)))
    except NotImplementedError:
        raise
    except Exception as exc:  # the builder is user code
        raise ProblemError(
            f"the symbolic dynamics could not be built from x ({n} x 1) and u ({m} x 1): {exc}. "
            "Write the builder with casadi operations (ca.cos, ca.vertcat, ...)."
        ) from exc
    if fx.shape != (n, 1):
        raise ProblemError(
            f"the symbolic dynamics must return the next state with {n} entries, got {fx.shape}."
        )
    return ca.Function("f_jac", [xs, us], [fx, ca.jacobian(fx, xs), ca.jacobian(fx, us)])


def _eval_ad_jacobians(
    fn: Any, x: np.ndarray, u: np.ndarray, n: int, m: int
) -> tuple[np.ndarray, np.ndarray]:
    T = x.shape[0]
    if T == 0:
        return np.zeros((0, n, n)), np.zeros((0, n, m))
    mapped = fn.map(T)
    _, A, B = mapped(x.T, u.T)  # A: n x (T*n), blocks side by side
    A = np.asarray(A).reshape(n, T, n).transpose(1, 0, 2)
    B = np.asarray(B).reshape(n, T, m).transpose(1, 0, 2)
    return np.ascontiguousarray(A), np.ascontiguousarray(B)


class SingleIntegrator(Dynamics):
    """The rover of the paper: ``x_{t+1} = x_t + h clamp(u_t)``, ``|u_t| <= max_speed`` (norm).

    Parameters
    ----------
    h : float
        Time step (docs/method.md §1: 1).
    max_speed : float or None
        Norm bound on the velocity (docs/method.md §1: 0.1); ``None`` for no clamp.
    dim : int
        Dimension of the position (2 for the rover); ``n = m = dim``.
    """

    def __init__(self, h: float = 1.0, max_speed: float | None = 0.1, dim: int = 2) -> None:
        self.h = _positive("h", h, "SingleIntegrator")
        self.max_speed = (
            None if max_speed is None else _positive("max_speed", max_speed, "SingleIntegrator")
        )
        self.n = self.m = _dimension("dim", dim, "SingleIntegrator")

    def __repr__(self) -> str:
        return f"SingleIntegrator(h={self.h}, max_speed={self.max_speed}, dim={self.n})"

    def transition(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        return np.asarray(x, dtype=float) + self.h * np.asarray(u, dtype=float)

    def clamp_control(self, u: np.ndarray) -> np.ndarray:
        if self.max_speed is None:
            return np.asarray(u, dtype=float)
        return norm_clamp(u, self.max_speed)

    def symbolic(self, x: Any, u: Any) -> Any:
        return x + self.h * u

    def jacobians(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x, u = self._check_batch(x, u)
        T, n = x.shape
        A = np.broadcast_to(np.eye(n), (T, n, n)).copy()
        return A, self.h * A.copy()

    def rollout(self, x0: np.ndarray, u: np.ndarray) -> np.ndarray:
        return displacement_rollout(self, x0, u, self.h)

    def project(
        self, x0: np.ndarray, alpha: np.ndarray, mu: np.ndarray, K: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        if self.n == 2:
            return _project_si2(x0, alpha, mu, K, self.h, self.max_speed)
        return super().project(x0, alpha, mu, K)


def displacement_rollout(dyn: Dynamics, x0: np.ndarray, u: np.ndarray, scale: Any) -> np.ndarray:
    """The rollout of an integrator ``x_{t+1} = x_t + scale_t clamp(u)_t`` (``scale`` a number or
    one per step, ``[T, 1]``): the cumulative sum of the steps, checked like
    :meth:`Dynamics.rollout`."""
    x0 = dyn._check_state(x0)
    u = dyn._check_controls(u)
    steps = scale * dyn.clamp_control(u)
    return np.vstack([x0, x0 + np.cumsum(steps, axis=0)])


def _project_si2(
    x0: np.ndarray,
    alpha: np.ndarray,
    mu: np.ndarray,
    K: np.ndarray,
    h: float,
    max_speed: float | None,
) -> tuple[np.ndarray, np.ndarray]:
    """Projection for the planar single integrator on Python floats (the line-search hot loop).

    Same arithmetic as :meth:`Dynamics.project`; numpy calls on length-2 vectors cost more in
    overhead than the work, so the loop runs on lists.
    """
    T = mu.shape[0]
    cap = math.inf if max_speed is None else max_speed
    cap2 = cap * cap
    # Prefix where the candidate is already feasible (x_t == alpha_t to round-off) and unclamped:
    # there the feedback term vanishes and the projection is the open-loop rollout (vectorised).
    free = np.empty((T + 1, 2))
    free[0] = x0
    np.cumsum(h * mu, axis=0, out=free[1:])
    free[1:] += x0
    tol = 1e-12 * (1.0 + float(np.abs(alpha).max(initial=0.0)))
    bad = np.abs(free[:-1] - alpha[:-1]).max(axis=1) > tol
    bad |= np.einsum("ti,ti->t", mu, mu) > cap2
    t0 = int(np.argmax(bad)) if bad.any() else T
    if t0 == T:
        return free, np.array(mu, dtype=float)
    x = free[: t0 + 1].ravel().tolist() + [0.0] * (2 * (T - t0))
    u = mu[:t0].ravel().tolist() + [0.0] * (2 * (T - t0))
    al = alpha.tolist()
    mul = mu.tolist()
    Kl = K.reshape(T, 4).tolist()
    px, py = x[2 * t0], x[2 * t0 + 1]
    for t in range(t0, T):
        ex = px - al[t][0]
        ey = py - al[t][1]
        k = Kl[t]
        m_ = mul[t]
        ux = m_[0] + k[0] * ex + k[1] * ey
        uy = m_[1] + k[2] * ex + k[3] * ey
        s2 = ux * ux + uy * uy
        if s2 > cap2:
            s = cap / s2**0.5
            ux *= s
            uy *= s
        u[2 * t] = ux
        u[2 * t + 1] = uy
        px += h * ux
        py += h * uy
        x[2 * t + 2] = px
        x[2 * t + 3] = py
    return np.array(x).reshape(T + 1, 2), np.array(u).reshape(T, 2)


def project_trajectory(
    dynamics: Dynamics, x0: np.ndarray, alpha: np.ndarray, mu: np.ndarray, K: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Functional form of :meth:`Dynamics.project`."""
    return dynamics.project(np.asarray(x0, dtype=float), alpha, mu, K)


class DoubleIntegrator(Dynamics):
    """Point mass with acceleration control: state ``[p (dim), v (dim)]``, control ``a (dim)``.

    ``p+ = p + h v + h^2/2 a``, ``v+ = v + h a`` (exact zero-order-hold discretisation), with
    ``|a| <= max_accel`` (norm clamp) when ``max_accel`` is given. Positions are state dims
    ``0..dim-1``, so position-based objective terms use ``dims=(0, 1)`` unchanged.

    ``max_speed`` (optional) limits the velocity ``|v_t|``, a state: no clamp can enforce it, so
    only the constrained descent (``PTOSettings(descent="constrained")``) takes it, as linear rows
    on the velocity states (the inscribed polygon of the speed ball) and in its merit function.
    """

    def __init__(
        self,
        h: float = 1.0,
        max_accel: float | None = None,
        dim: int = 2,
        max_speed: float | None = None,
    ) -> None:
        self.h = _positive("h", h, "DoubleIntegrator")
        self.max_accel = (
            None if max_accel is None else _positive("max_accel", max_accel, "DoubleIntegrator")
        )
        self.max_speed = (
            None if max_speed is None else _positive("max_speed", max_speed, "DoubleIntegrator")
        )
        d = _dimension("dim", dim, "DoubleIntegrator")
        self.dim, self.n, self.m = d, 2 * d, d
        eye = np.eye(d)
        self._A = np.block([[eye, self.h * eye], [np.zeros((d, d)), eye]])
        self._B = np.vstack([0.5 * self.h**2 * eye, self.h * eye])

    def __repr__(self) -> str:
        speed = "" if self.max_speed is None else f", max_speed={self.max_speed}"
        return f"DoubleIntegrator(h={self.h}, max_accel={self.max_accel}, dim={self.dim}{speed})"

    def transition(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        return np.asarray(x, dtype=float) @ self._A.T + np.asarray(u, dtype=float) @ self._B.T

    def clamp_control(self, u: np.ndarray) -> np.ndarray:
        if self.max_accel is None:
            return np.asarray(u, dtype=float)
        return norm_clamp(u, self.max_accel)

    def symbolic(self, x: Any, u: Any) -> Any:
        return self._A @ x + self._B @ u

    def jacobians(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x, u = self._check_batch(x, u)
        T = x.shape[0]
        return (
            np.broadcast_to(self._A, (T, self.n, self.n)).copy(),
            np.broadcast_to(self._B, (T, self.n, self.m)).copy(),
        )


class Unicycle(Dynamics):
    """Kinematic unicycle: state ``[p_x, p_y, theta]``, control ``[speed, turn rate]``.

    ``p+ = p + h s [cos theta, sin theta]``, ``theta+ = theta + h w`` (forward Euler), with
    ``|s| <= max_speed`` and ``|w| <= max_turn_rate`` (box clamp) when given.
    """

    n = 3
    m = 2

    def __init__(
        self, h: float = 1.0, max_speed: float | None = 0.1, max_turn_rate: float | None = None
    ) -> None:
        self.h = _positive("h", h, "Unicycle")
        self.max_speed = (
            None if max_speed is None else _positive("max_speed", max_speed, "Unicycle")
        )
        self.max_turn_rate = (
            None if max_turn_rate is None else _positive("max_turn_rate", max_turn_rate, "Unicycle")
        )
        hi = np.array(
            [
                np.inf if self.max_speed is None else self.max_speed,
                np.inf if self.max_turn_rate is None else self.max_turn_rate,
            ]
        )
        self._hi = hi

    def __repr__(self) -> str:
        return (
            f"Unicycle(h={self.h}, max_speed={self.max_speed}, max_turn_rate={self.max_turn_rate})"
        )

    def transition(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        th, s, w = x[..., 2], u[..., 0], u[..., 1]
        return np.stack(
            [
                x[..., 0] + self.h * s * np.cos(th),
                x[..., 1] + self.h * s * np.sin(th),
                th + self.h * w,
            ],
            axis=-1,
        )

    def clamp_control(self, u: np.ndarray) -> np.ndarray:
        return np.clip(np.asarray(u, dtype=float), -self._hi, self._hi)

    def symbolic(self, x: Any, u: Any) -> Any:
        import casadi as ca

        return ca.vertcat(
            x[0] + self.h * u[0] * ca.cos(x[2]),
            x[1] + self.h * u[0] * ca.sin(x[2]),
            x[2] + self.h * u[1],
        )

    def jacobians(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x, u = self._check_batch(x, u)
        u = self.clamp_control(u)
        T = x.shape[0]
        c, s = np.cos(x[:, 2]), np.sin(x[:, 2])
        A = np.broadcast_to(np.eye(3), (T, 3, 3)).copy()
        A[:, 0, 2] = -self.h * u[:, 0] * s
        A[:, 1, 2] = self.h * u[:, 0] * c
        B = np.zeros((T, 3, 2))
        B[:, 0, 0] = self.h * c
        B[:, 1, 0] = self.h * s
        B[:, 2, 1] = self.h
        return A, B


class CasadiDynamics(Dynamics):
    """Dynamics from a CasADi expression builder; Jacobians by automatic differentiation.

    Parameters
    ----------
    builder : callable
        ``builder(x, u) -> x_next`` with ``x`` an ``n x 1`` and ``u`` an ``m x 1`` CasADi symbol
        (write it with ``casadi`` operations). With ``continuous=True`` it returns ``dx/dt`` and the
        map is forward Euler ``x + h dx/dt`` (the paper's ``x_{t+1} = x_t + h(x_t, u_t) dt``).
    n, m : int
        State and control dimensions.
    h : float
        Time step.
    clamp : callable, optional
        ``clamp(u [..., m]) -> [..., m]`` in numpy, the actuator limit (default: none).
    continuous : bool
        Interpret the builder as a vector field and integrate with forward Euler.

    Examples
    --------
    >>> import casadi as ca
    >>> def car(x, u):
    ...     return ca.vertcat(u[0] * ca.cos(x[2]), u[0] * ca.sin(x[2]), u[1])
    >>> dyn = CasadiDynamics(car, n=3, m=2, h=0.5, continuous=True)
    """

    def __init__(
        self,
        builder: Callable[[Any, Any], Any],
        n: int,
        m: int,
        h: float = 1.0,
        *,
        clamp: Callable[[np.ndarray], np.ndarray] | None = None,
        continuous: bool = False,
    ) -> None:
        import casadi as ca

        if not callable(builder):
            raise ProblemError(f"CasadiDynamics: builder must be callable, got {type(builder)!r}.")
        self.n = _dimension("n", n, "CasadiDynamics")
        self.m = _dimension("m", m, "CasadiDynamics")
        self.h = _positive("h", h, "CasadiDynamics")
        self._clamp = clamp
        hstep = self.h
        if continuous:
            self._builder = lambda x, u: x + hstep * builder(x, u)
        else:
            self._builder = builder
        self._ad_jacobian_fn = _build_ad_jacobians(self._builder, self.n, self.m)
        xs, us = ca.SX.sym("x", self.n), ca.SX.sym("u", self.m)
        self._f = ca.Function("f", [xs, us], [ca.vec(ca.SX(self._builder(xs, us)))])

    def symbolic(self, x: Any, u: Any) -> Any:
        return self._builder(x, u)

    def transition(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        if x.ndim == 1:
            return np.asarray(self._f(x, u)).reshape(self.n)
        lead = x.shape[:-1]
        xf = x.reshape(-1, self.n)
        uf = np.broadcast_to(u, lead + (self.m,)).reshape(-1, self.m)
        out = np.asarray(self._f.map(xf.shape[0])(xf.T, uf.T)).T
        return out.reshape(lead + (self.n,))

    def clamp_control(self, u: np.ndarray) -> np.ndarray:
        u = np.asarray(u, dtype=float)
        return u if self._clamp is None else np.asarray(self._clamp(u), dtype=float)
