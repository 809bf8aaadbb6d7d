"""The Armijo line search of :func:`~aippms_opt.optim.optimize` and its trial evaluators.

For trial steps ``g = steps[k]`` (``steps[k] = step0 2^-k``), a trial projects the candidate
``(x + g z, u + g v)`` (paper eq. projection) and asks whether the projected trajectory satisfies
the Armijo condition ``J(P) <= limit = J + c g D``. Two evaluators give the same answers on the
same arrays:

* :class:`ReferenceTrial` (any dynamics): ``Dynamics.project`` on the candidate arrays, then
  :meth:`Objective.term_values_below` (cheap terms first, early rejection by lower bounds).
* :class:`PlanarTrial` (the rover, :class:`SingleIntegrator` with ``dim = 2``): the same
  projection arithmetic as ``SingleIntegrator.project`` on Python floats, with the candidate formed
  per time step (``x_t + g z_t`` and ``u_t + g v_t`` rounded exactly as numpy rounds them), so a
  trial builds no arrays until it survives; and a rollout that leaves the objective's
  :class:`BoundaryTerm` box is rejected as soon as the boundary penalty of its states so far
  exceeds ``limit`` (by a relative margin of 1e-9, far above the round-off of summing the penalty
  in another order). Such a candidate is one that ``term_values_below`` rejects too: the early
  rejection is used only when every term's ``lower_bound`` is >= 0, so the total is at least the
  boundary penalty (a term must honour its declared bound, as ``term_values_below`` already
  assumes). Survivors are evaluated by ``term_values_below`` on bit-identical arrays, so the
  accepted step, its trajectory and its term values are those of the reference path
  (tests/test_optim_linesearch.py).

Why not project many step sizes at once: a rollout vectorised over the steps still loops over
``t`` and pays numpy's per-call overhead (~20 small array operations per time step), which costs as
much as 10-20 float rollouts, while only 2-9 of the ~20 trials of a GP-PTO search get past the
first few states (the others leave the box). Measured in benchmarks/bench_optim.py.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from aippms_opt.optim.dynamics import Dynamics, SingleIntegrator
from aippms_opt.optim.objectives import BoundaryTerm, Objective

__all__ = ["ReferenceTrial", "PlanarTrial", "make_trial", "SearchResult", "armijo_search"]

#: Relative margin of the early rejection by the partial boundary penalty.
EARLY_REJECT_RTOL = 1e-9


class ReferenceTrial:
    """``trial(g, limit) -> (x [T+1, n], u [T, m])``: ``Dynamics.project`` of the candidate."""

    def __init__(
        self,
        dynamics: Dynamics,
        x0: np.ndarray,
        x: np.ndarray,
        u: np.ndarray,
        z: np.ndarray,
        v: np.ndarray,
        K: np.ndarray,
    ) -> None:
        self.dynamics, self.x0, self.x, self.u, self.z, self.v, self.K = dynamics, x0, x, u, z, v, K

    def __call__(self, g: float, limit: float) -> tuple[np.ndarray, np.ndarray]:
        return self.dynamics.project(self.x0, self.x + g * self.z, self.u + g * self.v, self.K)


def _box(objective: Objective) -> tuple[float, float, float] | None:
    """``(lo, hi, c)`` of a plain planar BoundaryTerm when the partial penalty bounds the total."""
    if not all(t.lower_bound >= 0.0 for t in objective.terms):  # NaN or negative: no bound
        return None
    for t in objective.terms:
        scalar = isinstance(t, BoundaryTerm) and isinstance(t.lo, float)
        if type(t) is BoundaryTerm and scalar and sorted(t.dims) == [0, 1] and t.c > 0.0:
            return float(t.lo), float(t.hi), t.c
    return None


class PlanarTrial:
    """Trial evaluator for the planar single integrator; ``None`` means rejected early.

    Same arithmetic as ``SingleIntegrator.project`` (``dynamics._project_si2``):
    the open-loop prefix while the candidate is feasible (``|x_t - alpha_t| <= tol``, speed within
    the clamp), accumulated like ``numpy.cumsum``; then the Riccati-gain feedback with the clamp.
    Subclasses for other planar integrators give per-step constants (:meth:`step_constants`) and
    the clamp's rounding (:attr:`sqrt_clamp`) of their own projection.
    """

    #: The clamp as ``StepwiseIntegrator.project`` rounds it (``|u| > cap``, scale ``cap / |u|``
    #: with ``|u| = sqrt(|u|^2)``) instead of ``SingleIntegrator.project``'s (``|u|^2 > cap^2``,
    #: scale ``cap / (|u|^2)**0.5``): the two differ in the last bit for some inputs.
    sqrt_clamp = False

    def __init__(
        self,
        dynamics: Dynamics,
        objective: Objective,
        x0: np.ndarray,
        x: np.ndarray,
        u: np.ndarray,
        z: np.ndarray,
        v: np.ndarray,
        K: np.ndarray,
    ) -> None:
        T = u.shape[0]
        self.T = T
        self.x, self.z = x, z
        self.x0 = (float(x0[0]), float(x0[1]))
        # one row per step: x_t, z_t, u_t, v_t, K_t (row-major), then the step's constants, as
        # Python floats
        data = np.concatenate((x[:-1], z[:-1], u, v, K.reshape(T, 4)), axis=1).tolist()
        steps = self.step_constants(dynamics, T)
        self.rows = [(*r, *c) for r, c in zip(data, steps, strict=True)]
        self.box = _box(objective)

    def step_constants(self, dynamics: Dynamics, T: int) -> list[tuple[float, float, float]]:
        """Per step ``(h_t, bound on |mu_t|^2 of the open-loop prefix, clamp radius)``."""
        h = float(dynamics.h)
        speed = dynamics.max_speed  # type: ignore[attr-defined]
        cap = math.inf if speed is None else float(speed)
        return [(h, cap * cap, cap)] * T

    def __call__(self, g: float, limit: float) -> tuple[np.ndarray, np.ndarray] | None:
        sqrt_clamp = self.sqrt_clamp
        tol = -1.0  # the feasibility tolerance of the projection, computed when first needed
        if self.box is None:
            lo, hi, room = -math.inf, math.inf, math.inf
        else:
            lo, hi, c = self.box
            room = (limit + EARLY_REJECT_RTOL * abs(limit)) / c  # penalty / c that rejects
        x0a, x0b = self.x0
        px, py = x0a, x0b
        c0 = c1 = pen = 0.0
        X = [px, py]
        U: list[float] = []
        free = True
        for xa, xb, za, zb, ua, ub, va, vb, k0, k1, k2, k3, h, thr, cap in self.rows:
            a0 = xa + g * za  # alpha_t
            a1 = xb + g * zb
            ux = ua + g * va  # mu_t
            uy = ub + g * vb
            if free:
                if ux * ux + uy * uy > thr:
                    free = False
                else:
                    if tol < 0.0:  # from the whole candidate x + g z, as the projection does
                        tol = 1e-12 * (1.0 + float(np.abs(self.x + g * self.z).max(initial=0.0)))
                    free = not (abs(px - a0) > tol or abs(py - a1) > tol)
            if free:  # open loop: x_{t+1} = x0 + cumsum(h mu)
                c0 += h * ux
                c1 += h * uy
                px = c0 + x0a
                py = c1 + x0b
            else:  # u_t = clamp(mu_t + K_t (x_t - alpha_t))
                ex = px - a0
                ey = py - a1
                ux = ux + k0 * ex + k1 * ey
                uy = uy + k2 * ex + k3 * ey
                s2 = ux * ux + uy * uy
                if sqrt_clamp:
                    norm = math.sqrt(s2)
                    if norm > cap:
                        ux, uy = ux * (cap / norm), uy * (cap / norm)
                elif s2 > thr:
                    s = cap / s2**0.5
                    ux *= s
                    uy *= s
                px += h * ux
                py += h * uy
            U.append(ux)
            U.append(uy)
            X.append(px)
            X.append(py)
            if px < lo or px > hi or py < lo or py > hi:
                for p in (px, py):
                    if p > hi:
                        pen += (p - hi) * (p - hi)
                    elif p < lo:
                        pen += (lo - p) * (lo - p)
                if pen > room:
                    return None
        return np.array(X).reshape(self.T + 1, 2), np.array(U).reshape(self.T, 2)


def make_trial(
    dynamics: Dynamics,
    objective: Objective,
    x0: np.ndarray,
    x: np.ndarray,
    u: np.ndarray,
    z: np.ndarray,
    v: np.ndarray,
    K: np.ndarray,
    *,
    fast: bool = True,
) -> ReferenceTrial | PlanarTrial:
    """The trial evaluator of one line search: :class:`PlanarTrial` when ``fast`` and the
    dynamics project exactly like the planar single integrator; the dynamics' own
    ``fast_trial(objective, x0, x, u, z, v, K)`` when ``fast`` and it has one (a trial evaluator
    with :class:`PlanarTrial`'s contract: the reference projection's numbers, ``None`` only for a
    candidate the reference would reject); else :class:`ReferenceTrial`."""
    own = getattr(dynamics, "fast_trial", None)
    if fast and own is not None:
        return own(objective, x0, x, u, z, v, K)
    planar = (
        isinstance(dynamics, SingleIntegrator)
        and type(dynamics).project is SingleIntegrator.project
        and dynamics.n == 2
    )
    if fast and planar:
        return PlanarTrial(dynamics, objective, x0, x, u, z, v, K)
    return ReferenceTrial(dynamics, x0, x, u, z, v, K)


@dataclass
class SearchResult:
    """Outcome of :func:`armijo_search`: the accepted grid index ``k`` (None if none) with its
    trajectory and term values, the trials made, and the seconds spent projecting and valuing."""

    k: int | None = None
    x: np.ndarray | None = None
    u: np.ndarray | None = None
    terms: dict[str, float] | None = None
    n_evals: int = 0
    t_value: float = 0.0
    t_projection: float = 0.0
    timed_out: bool = False


def armijo_search(
    trial: ReferenceTrial | PlanarTrial,
    objective: Objective,
    J: float,
    dd: float,
    armijo_c: float,
    steps: list[float],
    k0: int,
    expand: bool,
    deadline: float,
) -> SearchResult:
    """Armijo search ``J(P(x + g z, u + g v)) <= J + c g D`` over ``g = steps[k]``, ``k >= k0``.

    Accepts the first acceptable step from ``k0`` on; with ``expand``, if that is ``k0`` itself,
    keeps doubling (``k - 1``) while the doubled step is also acceptable.
    """
    clock = time.perf_counter
    out = SearchResult()
    k = k0
    while 0 <= k < len(steps):
        g = steps[k]
        limit = J + armijo_c * g * dd
        t0 = clock()
        cand = trial(g, limit)
        t1 = clock()
        # cheap terms first, early rejection: same decision as the full value
        tc = None if cand is None else objective.term_values_below(cand[0], cand[1], limit)
        t2 = clock()
        out.t_projection += t1 - t0
        out.t_value += t2 - t1
        out.n_evals += 1
        if tc is not None:
            out.k, out.x, out.u, out.terms = k, cand[0], cand[1], tc  # type: ignore[index]
            if not (expand and k > 0):
                break
            k -= 1  # expanding and every trial so far accepted: try the doubled step
        elif out.k is not None:  # the doubled step failed: keep the last accepted one
            break
        else:
            expand = False
            k += 1
        if t2 >= deadline:
            out.timed_out = out.k is None
            break
    return out
