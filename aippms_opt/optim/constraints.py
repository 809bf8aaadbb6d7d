"""Constraints of the constrained descent (``PTOSettings(descent="constrained")``).

Each iteration of :func:`~aippms_opt.optim.optimize` linearises every constraint at the current
trajectory ``(x, u)`` and hands the linear (or conic) pieces to the descent QP, so the direction
``(z, v)`` respects them to first order instead of being clamped afterwards:

* the limits of the dynamics (:func:`dynamics_limits`): the speed ball of
  :class:`~aippms_opt.optim.SingleIntegrator` (``|u_t + v_t| <= max_speed``, the ball around
  ``-u_t``), the acceleration ball and the speed limit of
  :class:`~aippms_opt.optim.DoubleIntegrator` (the speed, a state, as the inscribed polygon of
  its ball on the velocity rows), the speed and turn-rate box of
  :class:`~aippms_opt.optim.Unicycle`;
* the domain box of the positions (``domain="constraint"``, in place of the boundary penalty);
* every :class:`ConstraintTerm` ``g <= 0``: ``g(x_t) + G_t z_t <= 0`` on the states or
  ``g(u_t) + G_t v_t <= 0`` on the controls.

Limits that the dynamics' clamp enforces (speed, acceleration, turn rate) always hold along a
projected trajectory; the others (domain, state speed, user constraints) may be violated by an
iterate and then enter the line search's merit function ``J + rho sum max(g, 0)``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from aippms_opt.errors import ProblemError
from aippms_opt.optim.dynamics import DoubleIntegrator, Dynamics, SingleIntegrator, Unicycle
from aippms_opt.solvers import polygon_rows

__all__ = ["ConstraintTerm", "Linearisation", "dynamics_limits", "linearise", "report"]

#: A constraint counts as active where ``g > -ACTIVE_TOL * (1 + scale)``.
ACTIVE_TOL = 1e-6
#: Violations up to this (absolute) are round-off: they neither enter the merit nor are repaired.
FEAS_TOL = 1e-9


def _excess(g: np.ndarray) -> float:
    """``sum max(g - FEAS_TOL, 0)``: the violation beyond round-off."""
    return float(np.maximum(np.asarray(g) - FEAS_TOL, 0.0).sum())


class ConstraintTerm:
    """A hard constraint ``g <= 0`` of the constrained descent, per time step.

    Parameters
    ----------
    g : callable
        Without ``jacobian``: a CasADi builder, ``g(s) -> expression`` of ``k`` entries for an
        ``d x 1`` symbol ``s`` (the state, ``d = n``, or the control, ``d = m``); its Jacobian
        comes by automatic differentiation. With ``jacobian``: a numpy function, batched over
        time, ``g(S [N, d]) -> [N, k]``.
    jacobian : callable, optional
        ``jacobian(S [N, d]) -> [N, k, d]``, the Jacobian of the numpy ``g``.
    on : {"state", "control"}
        ``"state"``: ``g(x_t) <= 0`` for ``t = 1..T`` (``x_0`` is fixed); ``"control"``:
        ``g(u_t) <= 0`` for ``t = 0..T-1``. A constraint mixing states and controls is not
        supported (write it on one of them).
    name : str
        Key in ``PTOResult.active_constraints``.

    Examples
    --------
    A keep-out disc of radius 0.15 around (0.5, 0.5) on the positions:

    >>> keep_out = ConstraintTerm(lambda x: 0.15**2 - (x[0] - 0.5)**2 - (x[1] - 0.5)**2,
    ...                           name="keep_out")
    """

    def __init__(
        self,
        g: Callable[..., Any],
        *,
        jacobian: Callable[[np.ndarray], np.ndarray] | None = None,
        on: str = "state",
        name: str = "constraint",
    ) -> None:
        if not callable(g) or (jacobian is not None and not callable(jacobian)):
            raise ProblemError("ConstraintTerm: g (and jacobian if given) must be callable.")
        if on not in ("state", "control"):
            raise ProblemError(f'ConstraintTerm: on must be "state" or "control", got {on!r}.')
        self.g, self.jacobian, self.on, self.name = g, jacobian, on, str(name)
        self._fns: dict[int, Any] = {}

    def __repr__(self) -> str:
        return f"ConstraintTerm(name={self.name!r}, on={self.on!r})"

    def _points(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        return np.asarray(x[1:] if self.on == "state" else u, dtype=float)

    def _casadi(self, d: int) -> Any:
        if d not in self._fns:
            import casadi as ca

            s = ca.SX.sym("s", d)
            try:
                expr = ca.vec(ca.SX(self.g(s)))
            except Exception as exc:
                raise ProblemError(
                    f"ConstraintTerm {self.name!r}: g failed on a CasADi symbol of {d} entries "
                    f"({exc}); write it with casadi operations, or pass a numpy g with its "
                    "jacobian"
                ) from exc
            self._fns[d] = ca.Function(self.name, [s], [expr, ca.jacobian(expr, s)])
        return self._fns[d]

    def evaluate(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``g [N, k]`` and its Jacobian ``[N, k, d]`` at the states ``x_1..x_T`` or the
        controls ``u_0..u_{T-1}`` (``N = T``)."""
        S = self._points(x, u)
        N, d = S.shape
        if self.jacobian is None:
            fn = self._casadi(d)
            vals, jac = fn.map(N)(S.T)
            k = vals.shape[0]
            vals = np.asarray(vals).T.reshape(N, k)
            jac = np.asarray(jac).reshape(k, N, d).transpose(1, 0, 2)
        else:
            vals = np.asarray(self.g(S), dtype=float)
            vals = vals.reshape(N, -1)
            jac = np.asarray(self.jacobian(S), dtype=float)
            if jac.shape != (N, vals.shape[1], d):
                raise ProblemError(
                    f"ConstraintTerm {self.name!r}: jacobian must return shape "
                    f"{(N, vals.shape[1], d)} for g of shape {vals.shape}; got {jac.shape}"
                )
        if not (np.isfinite(vals).all() and np.isfinite(jac).all()):
            raise ProblemError(f"ConstraintTerm {self.name!r}: g or its Jacobian is not finite")
        return vals, np.ascontiguousarray(jac)

    def residual(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """``g`` at the trajectory, ``[T, k]`` (feasible where <= 0)."""
        return self.evaluate(x, u)[0]


@dataclass(frozen=True)
class _Limit:
    """A limit of the dynamics: ``kind`` "ball" (controls), "box" (controls) or "state_ball"
    (the velocity states ``dims`` of a double integrator)."""

    name: str
    kind: str
    cap: float | np.ndarray
    dims: tuple[int, ...] = ()


def dynamics_limits(dynamics: Dynamics) -> tuple[_Limit, ...]:
    """The limits of the built-in models that the constrained descent linearises."""
    out: list[_Limit] = []
    if isinstance(dynamics, SingleIntegrator) and dynamics.max_speed is not None:
        out.append(_Limit("speed", "ball", dynamics.max_speed))
    elif isinstance(dynamics, DoubleIntegrator):
        if dynamics.max_accel is not None:
            out.append(_Limit("accel", "ball", dynamics.max_accel))
        if dynamics.max_speed is not None:
            d = dynamics.dim
            out.append(_Limit("speed", "state_ball", dynamics.max_speed, tuple(range(d, 2 * d))))
    elif isinstance(dynamics, Unicycle):
        if dynamics.max_speed is not None:
            out.append(_Limit("speed", "box", np.array([dynamics.max_speed, np.inf])))
        if dynamics.max_turn_rate is not None:
            out.append(_Limit("turn_rate", "box", np.array([np.inf, dynamics.max_turn_rate])))
    return tuple(out)


@dataclass(frozen=True)
class Linearisation:
    """The constraint data of one descent QP (keyword arguments of ``LQProblem``) and the
    violation of the nonlinear constraints at the linearisation point."""

    lq: dict[str, np.ndarray]
    violation: float

    def relax(self, theta: float) -> dict[str, np.ndarray]:
        """The QP data with every violated row asked to remove the fraction ``theta`` of its
        violation (1: all of it at the full step; 0: only not to grow, which ``z = v = 0``
        satisfies, so the relaxed QP is feasible whenever the limits are)."""
        if theta >= 1.0:
            return self.lq
        out = dict(self.lq)
        for key in ("e", "f"):
            if key in out:
                out[key] = _relaxed(out[key], theta)
        return out


def _relaxed(rhs: np.ndarray, theta: float) -> np.ndarray:
    """``rhs = -g`` of rows ``G d <= -g``, with each violated row (``g > 0``) asked to remove
    only the fraction ``theta`` of its violation (``theta = 0``: not to grow)."""
    return np.where(rhs < -FEAS_TOL, theta * rhs, rhs)


def _state_rows(
    x: np.ndarray,
    limits: Sequence[_Limit],
    domain: tuple | None,
    terms: Sequence[ConstraintTerm],
    sides: int,
) -> tuple[list[np.ndarray], list[np.ndarray], float]:
    """Rows ``F_t z_t <= f_t`` (blocks over ``t = 1..T``) and the summed positive violation."""
    T1, n = x.shape
    F_blocks, f_blocks, viol = [], [], 0.0
    X = x[1:]
    if domain is not None:
        lo, hi, dims = domain
        k = len(dims)
        F = np.zeros((T1 - 1, 2 * k, n))
        for i, d in enumerate(dims):
            F[:, i, d], F[:, k + i, d] = 1.0, -1.0
        f = np.concatenate((hi - X[:, dims], X[:, dims] - lo), axis=1)
        F_blocks.append(F)
        f_blocks.append(f)
        viol += _excess(-f)
    for lim in limits:
        if lim.kind != "state_ball":
            continue
        dims = list(lim.dims)
        if len(dims) == 1:
            normals, inradius = np.array([[1.0], [-1.0]]), 1.0
        elif len(dims) == 2:
            normals, inradius = polygon_rows(sides)
        else:
            raise ProblemError(
                f"the constrained descent takes a speed limit on 1 or 2 velocity states, got "
                f"{len(dims)}"
            )
        F = np.zeros((T1 - 1, len(normals), n))
        F[:, :, dims] = normals
        f = float(lim.cap) * inradius - X[:, dims] @ normals.T
        F_blocks.append(F)
        f_blocks.append(f)
        speed = np.linalg.norm(X[:, dims], axis=1)
        viol += _excess(speed - float(lim.cap))
    for term in terms:
        if term.on != "state":
            continue
        g, G = term.evaluate(x, None)  # type: ignore[arg-type]
        F_blocks.append(G)
        f_blocks.append(-g)
        viol += _excess(g)
    return F_blocks, f_blocks, viol


def linearise(
    dynamics: Dynamics,
    x: np.ndarray,
    u: np.ndarray,
    *,
    limits: Sequence[_Limit],
    domain: tuple | None,
    terms: Sequence[ConstraintTerm],
    sides: int,
    step: float = 1.0,
    polygon: bool = False,
) -> Linearisation:
    """The constraints of the descent QP at ``(x, u)`` as ``LQProblem`` keyword arguments.

    They are imposed on ``step * (z, v)``: the line search tries steps up to ``step`` (``step0``),
    and along the whole segment from ``(x, u)`` to ``(x + step z, u + step v)`` the linearised
    constraints then hold (the segment is convex and its first end satisfies them).
    :meth:`Linearisation.relax` asks the rows that ``(x, u)`` violates to remove only a fraction
    of their violation.

    With ``polygon`` (a backend that takes balls as polygons) a control ball becomes linear rows
    here: the regular ``sides``-gon inscribed in the ball, turned so that ``u_t`` (on the circle
    when the limit is active) is one of its vertices. Then ``v = 0`` stays feasible, which the
    fixed polygon of :func:`~aippms_opt.solvers.ball_as_polygon` would not allow for a ``u_t`` on
    the circle between two vertices (the direction would first have to slow the rover down).
    """
    T, m = u.shape
    n = x.shape[1]
    scale = 1.0 / step
    lq: dict[str, np.ndarray] = {}
    viol = 0.0
    lo = np.full((T, m), -np.inf)
    hi = np.full((T, m), np.inf)
    ball_E: list[np.ndarray] = []
    ball_e: list[np.ndarray] = []
    for lim in limits:
        if lim.kind == "ball" and polygon and m == 2:
            normals, inradius = polygon_rows(sides)
            phi = np.arctan2(u[:, 1], u[:, 0])  # vertex k = 0 of the polygon sits at angle 0
            c, s_ = np.cos(phi)[:, None], np.sin(phi)[:, None]
            rot = np.stack((c * normals[:, 0] - s_ * normals[:, 1],
                            s_ * normals[:, 0] + c * normals[:, 1]), axis=2)  # fmt: skip
            ball_E.append(rot)
            # u_t is a vertex: the rows through it are tight up to round-off, which must not
            # exclude v = 0
            ball_e.append(
                np.maximum(inradius * float(lim.cap) - np.einsum("tki,ti->tk", rot, u), 0)
            )
        elif lim.kind == "ball":
            lq["ball_center"] = -scale * u
            lq["ball_radius"] = np.full(T, scale * float(lim.cap))
        elif lim.kind == "box":
            cap = np.asarray(lim.cap, dtype=float)
            hi = np.minimum(hi, cap - u)
            lo = np.maximum(lo, -cap - u)
    if np.isfinite(lo).any() or np.isfinite(hi).any():
        # the clamp keeps |u| <= cap; round-off must not make the box empty at v = 0
        lq["v_min"], lq["v_max"] = scale * np.minimum(lo, 0.0), scale * np.maximum(hi, 0.0)
    E_blocks, e_blocks = ball_E, ball_e
    for term in terms:
        if term.on == "control":
            g, G = term.evaluate(x, u)
            E_blocks.append(G)
            e_blocks.append(-g)
            viol += _excess(g)
    if E_blocks:
        lq["E"] = np.concatenate(E_blocks, axis=1)
        lq["e"] = scale * np.concatenate(e_blocks, axis=1)
    F_blocks, f_blocks, v_state = _state_rows(x, limits, domain, terms, sides)
    viol += v_state
    if F_blocks:
        F = np.concatenate(F_blocks, axis=1)
        f = np.concatenate(f_blocks, axis=1)
        # z_0 = 0 is fixed: its rows are 0 <= 0
        lq["F"] = np.concatenate((np.zeros((1, F.shape[1], n)), F), axis=0)
        lq["f"] = scale * np.concatenate((np.zeros((1, f.shape[1])), f), axis=0)
    return Linearisation(lq, viol)


def violation(
    x: np.ndarray,
    u: np.ndarray,
    *,
    limits: Sequence[_Limit],
    domain: tuple | None,
    terms: Sequence[ConstraintTerm],
) -> float:
    """``sum max(g, 0)`` over the constraints the clamp does not enforce (the merit's part)."""
    viol = 0.0
    X = x[1:]
    if domain is not None:
        lo, hi, dims = domain
        P = X[:, list(dims)]
        viol += _excess(P - hi) + _excess(lo - P)
    for lim in limits:
        if lim.kind == "state_ball":
            speed = np.linalg.norm(X[:, list(lim.dims)], axis=1)
            viol += _excess(speed - float(lim.cap))
    for term in terms:
        viol += _excess(term.residual(x, u))
    return viol


def report(
    x: np.ndarray,
    u: np.ndarray,
    *,
    limits: Sequence[_Limit],
    domain: tuple | None,
    terms: Sequence[ConstraintTerm],
) -> tuple[dict[str, int], float]:
    """Active stages per constraint name at ``(x, u)`` and the largest violation.

    A stage counts once per name however many of its rows are active (e.g. the speed ball is
    active at ``t`` when ``|u_t|`` is within ``ACTIVE_TOL`` of the limit).
    """
    active: dict[str, int] = {}
    worst = 0.0

    def add(name: str, g: np.ndarray, scale: float) -> None:
        nonlocal worst
        g = np.asarray(g, dtype=float).reshape(g.shape[0], -1)
        tol = ACTIVE_TOL * (1.0 + scale)
        active[name] = active.get(name, 0) + int((g > -tol).any(axis=1).sum())
        if g.size:
            worst = max(worst, float(np.nanmax(g)))

    X = x[1:]
    for lim in limits:
        cap = np.asarray(lim.cap, dtype=float)
        if lim.kind == "ball":
            add(lim.name, np.linalg.norm(u, axis=1) - float(cap), float(cap))
        elif lim.kind == "box":
            finite = np.isfinite(cap)
            add(lim.name, np.abs(u[:, finite]) - cap[finite], float(cap[finite].max()))
        else:
            speed = np.linalg.norm(X[:, list(lim.dims)], axis=1)
            add(lim.name, speed - float(cap), float(cap))
    if domain is not None:
        lo, hi, dims = domain
        P = X[:, list(dims)]
        scale = float(np.max(np.abs(np.concatenate((np.ravel(lo), np.ravel(hi))))))
        add("domain", np.concatenate((P - hi, lo - P), axis=1), scale)
    for term in terms:
        add(term.name, term.residual(x, u), 0.0)
    return active, worst


def domain_box(
    objective: Any,
) -> tuple[tuple[float | np.ndarray, float | np.ndarray, tuple[int, ...]], Any]:
    """The box of the objective's :class:`BoundaryTerm` and the objective without it."""
    from aippms_opt.optim.objectives import BoundaryTerm, Objective

    boxes = [t for t in objective.terms if isinstance(t, BoundaryTerm)]
    if not boxes:
        raise ProblemError(
            'PTOSettings(domain="constraint") takes the domain box from the objective\'s '
            "BoundaryTerm, and this objective has none; add BoundaryTerm(lo, hi) or use "
            'domain="penalty"'
        )
    b = boxes[0]
    rest = [t for t in objective.terms if not isinstance(t, BoundaryTerm)]
    return (b.lo, b.hi, tuple(b.dims)), Objective(rest)


def merit_rho(rho: float, dd: float, step_norm2: float, viol: float) -> float:
    """The penalty weight of the l1 merit: large enough that the direction descends it.

    With ``D`` the objective's directional derivative and ``|d|^2`` the direction's squared norm,
    ``rho >= (D + |d|^2 / 2) / (viol / 2)`` makes the merit's derivative ``D - rho viol`` at most
    ``-(|d|^2 + rho viol) / 2 < 0`` (Nocedal & Wright, eq. 18.36); rho never decreases.
    """
    if viol <= 0.0 or not math.isfinite(dd):
        return rho
    return max(rho, (dd + 0.5 * step_norm2) / (0.5 * viol))
