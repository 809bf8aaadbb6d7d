"""Quasi-Newton descent on the controls: ``PTOSettings(descent="lbfgs")`` (docs/method.md §3).

The plan is parametrised by its controls alone; the states follow from the dynamics, so every
point the method evaluates is a feasible trajectory, ``f(w) = J(rollout(x0, u(w)), u(w))``. The
gradient is exact: the adjoint recursion ``lambda_T = dJ/dx_T``,
``lambda_t = dJ/dx_t + A_t^T lambda_{t+1}``, ``dJ/du_t = dJ/du_t|_x + B_t^T lambda_{t+1}`` (for
the rover ``A = I``, ``B = h I``: a reversed cumulative sum), then the chain rule of ``u(w)``.

The control limits are bounds of L-BFGS-B, never a clamp inside the function (a clamped control
beyond the ball is a flat radial direction, and a control there whose objective wants it slower
would look stationary):

* a speed ball of a planar model (the rover's ``|u_t| <= max_speed``) in polar form,
  ``u_t = s_t (cos theta_t, sin theta_t)`` with the speed ``s_t`` in ``[-cap, cap]`` (a box) and
  the heading free (scaled as ``phi_t = cap theta_t``, so both have the units of a speed). Its
  KKT points are those of the ball-limited problem (a control on the circle is stationary exactly
  when the gradient points along it, outwards), apart from the saddles ``s_t = 0``;
* a ball on one control is the box ``[-cap, cap]``; the unicycle's speed and turn-rate box is
  its box.

The variables are the controls in the descent metric's units, ``sqrt(Rn) u`` (``Rn = 1``: the
controls; on a domain ``L`` times the unit square the planners pass ``Rn = 1 / L^2``, so the
iterates are the unit square's, scaled).

The minimiser is a projected L-BFGS on the box of the bounds (:func:`projected_lbfgs`;
limited-memory BFGS, ``memory`` pairs, on the variables not held at a bound; it replaced
scipy's L-BFGS-B, whose fixed cost per call, about 20 ms on a loaded 2-core machine, exceeded
the few evaluations of an online plan), stopped by

* the projected gradient's largest entry below ``kkt_tol`` times that of the first gradient
  (at least 1) ("converged", a KKT point),
* an objective decrease below ``1e-15`` relative per iteration ("stalled"),
* ``max_evals`` evaluations of value and gradient or ``max_iters`` iterations
  ("max_iterations"), the wall-clock ``time_limit`` ("time_limit"), a line search that finds no
  decrease ("line_search_failed"), or the callback ("callback").

With ``coarse_steps = k > 1`` the first ``coarse_evals`` evaluations optimise macro-controls held
for ``k`` steps each (``w`` per block, gradient summed over the block): a smaller,
better-conditioned problem for a first solve from a straight line; then the full controls take
the rest of the budget.

The returned plan is the best evaluated point (lowest objective, each under the objective it
was evaluated with), so ``x == dynamics.rollout(x0, u)`` exactly and ``u`` is within the limits.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from aippms_opt.errors import ProblemError
from aippms_opt.optim.dynamics import (
    CasadiDynamics,
    DoubleIntegrator,
    Dynamics,
    SingleIntegrator,
    Unicycle,
)
from aippms_opt.optim.kkt import adjoint_gradient
from aippms_opt.optim.objectives import Objective
from aippms_opt.optim.pto import (
    SECOND_ORDER,
    IterationRecord,
    PTOResult,
    PTOSettings,
    PTOStatus,
    _adopt,
)

__all__ = [
    "ControlLimits",
    "LBFGSResult",
    "control_limits",
    "lbfgs_descent",
    "projected_lbfgs",
    "adjoint_gradient",
]

#: Relative distance to a bound within which a start is put on the bound (round-off only).
_SNAP = 1e-12

#: Relative decrease of the objective per iteration below which L-BFGS-B stops ("stalled").
FTOL = 1e-15


@dataclass(frozen=True)
class ControlLimits:
    """The dynamics' control limits as the quasi-Newton descent takes them.

    ``kind`` is ``"polar"`` (a speed ball on two controls, ``cap`` its radius, or ``"per step"``
    for a model with a radius per step, its ``ball_radii(T)``), ``"box"`` (``|u_t[i]| <=
    cap[i]``, ``inf`` for no bound) or ``"none"``.
    """

    kind: str
    cap: Any = None


def control_limits(dynamics: Dynamics) -> ControlLimits:
    """The control limits of a built-in model (or none for a model without a clamp).

    A planar model whose clamp is a ball of its own radius per step (e.g. the receding horizon's
    macro-steps) declares it by a method ``ball_radii(T) -> array [T]``.

    Raises
    ------
    ProblemError
        For a model whose clamp is a user function (its limits are unknown), or a ball on
        more than two controls.
    """
    if isinstance(dynamics, (SingleIntegrator, DoubleIntegrator)):
        cap = dynamics.max_speed if isinstance(dynamics, SingleIntegrator) else dynamics.max_accel
        if cap is None:
            return ControlLimits("none")
        if dynamics.m == 1:
            return ControlLimits("box", np.array([float(cap)]))
        if dynamics.m == 2:
            return ControlLimits("polar", float(cap))
        raise ProblemError(
            f'PTOSettings(descent="lbfgs") takes a ball limit on 1 or 2 controls; {dynamics!r} '
            'has one on more: use descent="unconstrained" or "constrained".'
        )
    radii = getattr(dynamics, "ball_radii", None)
    if callable(radii) and dynamics.m == 2:
        return ControlLimits("polar", "per step")
    if isinstance(dynamics, Unicycle):
        hi = np.array(dynamics._hi, dtype=float)
        return ControlLimits("box", hi) if np.isfinite(hi).any() else ControlLimits("none")
    no_clamp = type(dynamics).clamp_control is Dynamics.clamp_control or (
        isinstance(dynamics, CasadiDynamics) and dynamics._clamp is None
    )
    if no_clamp:
        return ControlLimits("none")
    raise ProblemError(
        f'PTOSettings(descent="lbfgs"): {dynamics!r} has its own clamp_control, whose limits the '
        "descent cannot take as bounds; use a built-in model (SingleIntegrator, DoubleIntegrator, "
        'Unicycle), a model without a clamp, or descent="unconstrained".'
    )


class _Stop(Exception):
    """Ends an L-BFGS-B run from inside the function (budget, deadline)."""

    def __init__(self, status: str) -> None:
        super().__init__(status)
        self.status = status


class _Problem:
    """The function and gradient of one stage (coarse or full) over a fixed objective."""

    def __init__(
        self,
        dynamics: Dynamics,
        objective: Objective,
        x0: np.ndarray,
        T: int,
        block: int,
        limits: Any,
        run: _Run,
        scale: float,
    ) -> None:
        self.dynamics, self.objective, self.x0, self.T = dynamics, objective, x0, T
        self.block, self.limits, self.run = block, limits, run
        self.m = dynamics.m
        self.starts = np.arange(0, T, block)
        self.last: tuple | None = None  # (w, x, u, terms, J, gradient) of the last evaluation
        self.scale = scale  # variables are scale * controls (sqrt(Rn), module docstring)
        # the limits in the variables' units; the ball's radius per variable block (a block of
        # steps takes its smallest radius)
        self.cap: Any = limits.cap
        if isinstance(limits.cap, str):  # "per step"
            radii = np.asarray(getattr(dynamics, "ball_radii")(T), float)  # noqa: B009
            self.cap = np.minimum.reduceat(radii, self.starts)
        if self.cap is not None:
            self.cap = self.cap * scale

    def variables(self, u: np.ndarray) -> np.ndarray:
        """``w`` of controls ``u [T, m]`` (block means first in a coarse stage)."""
        u = u * self.scale
        if self.block > 1:
            counts = np.diff(np.append(self.starts, self.T))[:, None]
            u = np.add.reduceat(u, self.starts, axis=0) / counts
        if self.limits.kind == "polar":
            cap = self.cap
            speed = np.minimum(np.sqrt(np.einsum("ti,ti->t", u, u)), cap)
            return np.column_stack((speed, cap * np.arctan2(u[:, 1], u[:, 0]))).ravel()
        if self.limits.kind == "box":
            u = np.clip(u, -self.cap, self.cap)
        return np.array(u, dtype=float).ravel()

    def controls(self, w: np.ndarray) -> np.ndarray:
        W = w.reshape(-1, self.m)
        if self.limits.kind == "polar":
            theta = W[:, 1] / self.cap
            W = W[:, :1] * np.column_stack((np.cos(theta), np.sin(theta)))
        W = W / self.scale
        return W if self.block == 1 else np.repeat(W, self.block, axis=0)[: self.T]

    def bounds(self) -> list[tuple[float | None, float | None]] | None:
        kind, cap = self.limits.kind, self.cap
        if kind == "polar":
            caps = np.broadcast_to(self.cap, len(self.starts)).tolist()
            return [b for c in caps for b in ((-c, c), (None, None))]
        if kind == "box":
            per = [(-c, c) if math.isfinite(c) else (None, None) for c in cap]
            return per * len(self.starts)
        return None

    def __call__(self, w: np.ndarray) -> tuple[float, np.ndarray]:
        run = self.run
        last = self.last
        if last is not None and np.array_equal(last[0], w):
            return last[4], last[5].copy()
        if run.n_evals >= run.budget:
            raise _Stop("max_iterations")
        if time.perf_counter() >= run.deadline:
            raise _Stop("time_limit")
        t0 = time.perf_counter()
        u = self.controls(w)
        if self.limits.kind == "box":  # bounds hold to round-off: the clamp adds nothing else
            u = np.clip(u, -self.limits.cap, self.limits.cap)
        x = self.dynamics.rollout(self.x0, u)
        terms, gx, gu = self.objective.term_values_and_gradient(x, u)
        J = float(sum(terms.values()))
        g = adjoint_gradient(self.dynamics, x, u, gx, gu) / self.scale
        if self.block > 1:
            g = np.add.reduceat(g, self.starts, axis=0)
        if self.limits.kind == "polar":
            W = w.reshape(-1, 2)
            theta = W[:, 1] / self.cap
            c, s_ = np.cos(theta), np.sin(theta)
            ds = g[:, 0] * c + g[:, 1] * s_
            dphi = (W[:, 0] / self.cap) * (g[:, 1] * c - g[:, 0] * s_)
            g = np.column_stack((ds, dphi))
        run.n_evals += 1
        run.t_eval += time.perf_counter() - t0
        if math.isfinite(J):
            run.offer(J, x, u, terms, self.objective)
        grad = g.ravel()
        self.last = (w.copy(), x, u, terms, J, grad)
        return J, grad


class _Run:
    """Counters and the best plan over every evaluation of one ``lbfgs_descent`` call."""

    def __init__(self, budget: int, deadline: float) -> None:
        self.budget, self.deadline = budget, deadline
        self.n_evals, self.t_eval = 0, 0.0
        self.best: tuple | None = None
        self.iteration = 0

    def offer(
        self,
        J: float,
        x: np.ndarray,
        u: np.ndarray,
        terms: dict[str, float],
        objective: Objective,
        it: int | None = None,
    ) -> None:
        if self.best is None or J < self.best[0]:
            # a point evaluated during iteration i + 1 (its line search) or adopted at its end
            if it is None:
                it = self.iteration + 1 if self.best is not None else 0
            self.best = (J, x, u, terms, objective, it)


@dataclass(frozen=True)
class LBFGSResult:
    """The end of a :func:`projected_lbfgs` run: the last iterate ``x``, its gradient ``jac``
    and why it stopped (``message``: "PROJECTED GRADIENT", "REDUCTION", "LINE SEARCH",
    "ITERATIONS" or "CALLBACK")."""

    x: np.ndarray
    jac: np.ndarray
    message: str


def _limits(bounds: Any, n: int) -> tuple[np.ndarray, np.ndarray]:
    if bounds is None:
        return np.full(n, -np.inf), np.full(n, np.inf)
    lo = np.array([-np.inf if b[0] is None else b[0] for b in bounds], dtype=float)
    hi = np.array([np.inf if b[1] is None else b[1] for b in bounds], dtype=float)
    return lo, hi


def projected_lbfgs(
    fun: Callable[[np.ndarray], tuple[float, np.ndarray]],
    x0: np.ndarray,
    bounds: Any,
    *,
    memory: int = 10,
    gtol: float = 1e-6,
    ftol: float = FTOL,
    max_iters: int = 1000,
    max_backtracks: int = 20,
    callback: Callable[[np.ndarray], Any] | None = None,
) -> LBFGSResult:
    """Minimise ``fun(x) -> (value, gradient)`` over the box ``bounds`` (pairs, None for no
    bound) by projected L-BFGS (Bertsekas' projected quasi-Newton step on the free variables).

    Each iteration: the variables at a bound whose gradient points outwards are held; the
    two-loop recursion over the last ``memory`` curvature pairs gives the direction on the
    others (a steepest-descent step when it is not a descent direction, memory dropped); a
    backtracking Armijo search along the projected path ``clip(x + t d)`` from ``t = 1`` (the
    first iteration: a step of unit length, as scipy's L-BFGS-B) with quadratic interpolation.
    Stops when the projected gradient's largest entry is at most ``gtol``, when an iteration
    lowers the value by at most ``ftol`` relative, after ``max_iters`` iterations, when the
    search fails, or when ``callback(x)`` raises ``StopIteration``. Exceptions of ``fun`` pass
    through. Written for the budgets of online planning (a few evaluations a call), where
    scipy's L-BFGS-B cost more outside the evaluations than the evaluations themselves.
    """
    lo, hi = _limits(bounds, len(x0))
    x = np.clip(np.asarray(x0, dtype=float), lo, hi)
    # a start within round-off of a bound starts on it: which variables are held at the first
    # iteration must not hang on the last bit of how the start was computed (a speed at the cap
    # comes out exactly at it or one rounding below, by CPU and BLAS kernel)
    size = np.maximum(
        np.abs(np.where(np.isfinite(lo), lo, 0.0)), np.abs(np.where(np.isfinite(hi), hi, 0.0))
    )
    near = _SNAP * np.maximum(size, 1.0)
    x = np.where(hi - x <= near, hi, x)
    x = np.where(x - lo <= near, lo, x)
    f, g = fun(x)
    pairs: list[tuple[np.ndarray, np.ndarray, float]] = []
    for _ in range(max_iters):
        if float(np.abs(np.clip(x - g, lo, hi) - x).max(initial=0.0)) <= gtol:
            return LBFGSResult(x, g, "CONVERGENCE: NORM OF PROJECTED GRADIENT <= PGTOL")
        held = ((x <= lo) & (g > 0)) | ((x >= hi) & (g < 0))
        q = np.where(held, 0.0, g)
        alphas = []
        for s_i, y_i, r_i in reversed(pairs):
            a = r_i * float(s_i @ q)
            alphas.append(a)
            q = q - a * y_i
        if pairs:
            s_i, y_i, _ = pairs[-1]
            q = q * (float(s_i @ y_i) / float(y_i @ y_i))
        for (s_i, y_i, r_i), a in zip(pairs, reversed(alphas), strict=True):
            q = q + (a - r_i * float(y_i @ q)) * s_i
        d = -np.where(held, 0.0, q)
        slope = float(g @ d)
        if not pairs or slope >= 0.0:
            pairs.clear()
            d = -np.where(held, 0.0, g)
            slope = float(g @ d)
        t = 1.0 if pairs else 1.0 / max(float(np.linalg.norm(d)), 1e-300)
        for _ in range(max_backtracks):
            x_new = np.clip(x + t * d, lo, hi)
            f_new, g_new = fun(x_new)
            decrease = float(g @ (x_new - x))
            if math.isfinite(f_new) and f_new <= f + 1e-4 * decrease:
                break
            # the minimiser of the quadratic through f, the slope and f_new, within [0.1, 0.5] t
            curve = f_new - f - t * slope
            step = -slope * t * t / (2.0 * curve) if math.isfinite(curve) and curve > 0 else 0.0
            t = min(max(step, 0.1 * t), 0.5 * t)
        else:
            return LBFGSResult(x, g, "ABNORMAL: LINE SEARCH FAILED")
        s_k, y_k = x_new - x, g_new - g
        sy = float(s_k @ y_k)
        if sy > 1e-10 * float(y_k @ y_k):
            pairs.append((s_k, y_k, 1.0 / sy))
            del pairs[:-memory]
        f_old = f
        x, f, g = x_new, f_new, g_new
        if callback is not None:
            try:
                callback(x)
            except StopIteration:
                return LBFGSResult(x, g, "STOP: CALLBACK")
        if f_old - f <= ftol * max(abs(f_old), abs(f), 1.0):
            return LBFGSResult(x, g, "CONVERGENCE: REL_REDUCTION_OF_F <= FACTR*EPSMCH")
    return LBFGSResult(x, g, "STOP: TOTAL NO. OF ITERATIONS REACHED LIMIT")


def _projected_gradient(g: np.ndarray, w: np.ndarray, bounds: Any) -> float:
    """Largest entry of the projected gradient (L-BFGS-B's stationarity measure)."""
    if bounds is None:
        return float(np.abs(g).max(initial=0.0))
    lo = np.array([-np.inf if b[0] is None else b[0] for b in bounds])
    hi = np.array([np.inf if b[1] is None else b[1] for b in bounds])
    step = np.clip(w - g, lo, hi) - w
    return float(np.abs(step).max(initial=0.0))


def lbfgs_descent(
    dynamics: Dynamics,
    objective: Objective,
    x0: np.ndarray,
    u: np.ndarray,
    settings: PTOSettings,
    perturb: Callable[..., Any] | None = None,
    callback: Callable[[IterationRecord], bool | None] | None = None,
    constraints: Any = None,
) -> PTOResult:
    """Minimise ``objective`` over the controls by L-BFGS-B (module docstring).

    Parameters
    ----------
    dynamics, objective, x0
        As for :func:`~aippms_opt.optim.optimize`.
    u : array [T, m]
        Initial controls (already clamped).
    settings : PTOSettings
        ``max_iters``, ``max_evals``, ``memory``, ``kkt_tol``, ``coarse_steps``,
        ``coarse_evals``, ``time_limit``.
    perturb : callable, optional
        ``perturb(iteration, x, u, objective) -> None | (x, u, objective)`` after every
        iteration; a returned triple (validated as :func:`~aippms_opt.optim.optimize` does)
        restarts L-BFGS-B from it (the curvature pairs of the old objective are dropped).
    callback : callable, optional
        Called with each iteration's :class:`~aippms_opt.optim.IterationRecord`; True stops
        ("callback").
    constraints
        Unused (``optimize`` refuses constraints for this descent).
    """
    s = settings
    limits = control_limits(dynamics)
    scale = math.sqrt(s.Rn)
    clock = time.perf_counter
    t_start = clock()
    deadline = math.inf if s.time_limit is None else t_start + s.time_limit
    run = _Run(int(s.max_evals), deadline)
    stage_block = int(s.coarse_steps) if s.coarse_steps > 1 and u.shape[0] > s.coarse_steps else 1
    coarse_left = int(s.coarse_evals) if stage_block > 1 else 0
    t0 = clock()
    first: _Problem | None = None
    if stage_block == 1 and s.max_iters > 0 and s.time_limit is None:
        # the start's value and gradient are the first stage's first evaluation (one, not two)
        first = _Problem(dynamics, objective, x0, u.shape[0], 1, limits, run, scale)
        first(first.variables(u))
        _, x, u, terms, J, _ = first.last  # type: ignore[misc]
    else:
        x = dynamics.rollout(x0, u)
        terms = objective.term_values(x, u)
        J = float(sum(terms.values()))
    if not math.isfinite(J):
        raise ProblemError(f"optimize: the initial plan has a non-finite objective {terms}.")
    run.offer(J, x, u, terms, objective)
    records: list[dict[str, Any]] = [
        dict(iteration=0, value=J, terms=terms, step=0.0, directional_derivative=math.nan,
             accepted=False, n_evals=1, t_gradient=clock() - t0, t_descent=0.0,
             t_linesearch=0.0, t_projection=0.0)
    ]  # fmt: skip
    status, stat = "max_iterations", math.nan
    while True:
        coarse = stage_block > 1
        if first is not None:
            prob, first = first, None
            w = prob.last[0]  # type: ignore[index]
        else:
            prob = _Problem(dynamics, objective, x0, u.shape[0], stage_block, limits, run, scale)
            w = prob.variables(u)
        bounds = prob.bounds()
        stage_budget = run.n_evals + coarse_left if coarse else int(s.max_evals)
        run.budget = min(int(s.max_evals), stage_budget)
        # the stationarity test is relative to the stage's first gradient
        try:
            g0 = prob(w)[1]
        except _Stop as stop:
            status = stop.status
            break
        gtol = float(s.kkt_tol) * max(1.0, float(np.abs(g0).max(initial=0.0)))
        stage_best = run.best[0] if run.best is not None else math.inf
        stage_start = run.n_evals
        marks = {"evals": run.n_evals, "t_eval": run.t_eval, "clock": clock()}
        pending: dict[str, Any] = {}

        def on_iteration(
            xk_w: np.ndarray,
            prob: _Problem = prob,
            marks: dict = marks,
            coarse: bool = coarse,
            pending: dict = pending,
        ) -> None:
            nonlocal status
            run.iteration += 1
            wk = np.asarray(xk_w)
            last = prob.last
            if last is None or not np.array_equal(last[0], wk):
                prob(wk)  # the accepted point's value (rarely needed: it is the last evaluated)
                last = prob.last
            _, xk, uk, tk, Jk, _ = last  # type: ignore[misc]
            now = clock()
            rec = dict(
                iteration=run.iteration, value=Jk, terms=tk, step=1.0,
                directional_derivative=math.nan, accepted=True,
                n_evals=run.n_evals - marks["evals"], t_gradient=run.t_eval - marks["t_eval"],
                t_descent=(now - marks["clock"]) - (run.t_eval - marks["t_eval"]),
                t_linesearch=0.0, t_projection=0.0,
            )  # fmt: skip
            marks.update(evals=run.n_evals, t_eval=run.t_eval, clock=now)
            if perturb is not None and not coarse:
                out = perturb(run.iteration, xk, uk, prob.objective)
                if out is not None:
                    px, pu, pobj = _adopt(dynamics, x0, out)
                    pterms = pobj.term_values(px, pu)
                    pJ = float(sum(pterms.values()))
                    run.offer(pJ, px, pu, pterms, pobj, run.iteration)
                    rec.update(value=pJ, terms=pterms, perturbed=True)
                    pending.update(u=pu, objective=pobj)
            records.append(rec)
            if callback is not None and callback(IterationRecord(**rec)):
                status = "callback"
                raise StopIteration
            if pending:
                raise StopIteration
            if run.iteration >= s.max_iters:
                status = "max_iterations"
                raise StopIteration

        stop_status = None
        res = None
        try:
            res = projected_lbfgs(
                prob,
                w.ravel(),
                bounds,
                memory=int(s.memory),
                gtol=gtol,
                ftol=FTOL,
                max_iters=max(int(s.max_iters), 1),
                callback=on_iteration if s.max_iters > 0 else None,
            )
        except _Stop as stop:
            stop_status = stop.status
        if s.max_iters == 0:
            break
        if stop_status is not None:
            last = prob.last
            if stop_status == "max_iterations" and coarse and run.n_evals < s.max_evals:
                stop_status = None  # the coarse stage's budget is spent: go on with the full one
            else:
                status = stop_status
                if last is not None:
                    stat = _projected_gradient(last[5], last[0], bounds)
                break
        elif res is not None:
            stat = _projected_gradient(np.asarray(res.jac), np.asarray(res.x), bounds)
            msg = str(res.message).upper()
            if status == "callback":
                break
            if pending:
                u, objective = pending["u"], pending["objective"]
                stage_block, coarse_left = 1, 0
                continue
            if "PROJECTED GRADIENT" in msg or stat <= gtol:
                status = "converged"
            elif "REDUCTION" in msg:
                status = "stalled"
                # L-BFGS-B can stall with a poor memory next to a bound; a restart from the
                # best point with no memory goes on, until a restart itself makes no progress
                best = run.best
                assert best is not None  # the stage evaluated its start
                gain = stage_best - best[0]
                progressed = gain > 10.0 * FTOL * max(1.0, abs(best[0]))
                if progressed and run.n_evals < s.max_evals and run.iteration < s.max_iters:
                    if best[4] is objective:
                        u = best[2]
                    coarse_left = max(coarse_left - (run.n_evals - stage_start), 0)
                    continue
            elif "ABNORMAL" in msg or "LINE SEARCH" in msg:
                status = "line_search_failed"
            else:
                status = "max_iterations"
            if not coarse or run.iteration >= s.max_iters or run.n_evals >= s.max_evals:
                break
        # the coarse stage is over: the full controls from its best point
        if run.best is not None and run.best[4] is objective:
            u = run.best[2]
        stage_block, coarse_left = 1, 0
    _, bx, bu, bterms, bobj, bit = run.best  # type: ignore[misc]
    history = tuple(IterationRecord(**rec, stationarity=stat if i == len(records) - 1 else math.nan)
                    for i, rec in enumerate(records))  # fmt: skip
    return PTOResult(
        x=bx, u=bu, value=float(sum(bterms.values())), terms=dict(bterms), history=history,
        status=PTOStatus(status), iterations=len(history) - 1, best_iteration=bit,
        objective=bobj, stationarity=stat, evaluations=run.n_evals,
    )  # fmt: skip


SECOND_ORDER["lbfgs"] = lbfgs_descent
