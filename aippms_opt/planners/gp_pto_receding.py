"""GP-PTO's horizon parts: the full horizon and the receding horizon (``GPPTOSettings.horizon``;
docs/method.md §3, "Receding horizon").

:func:`horizon_part` gives the part of the settings: :class:`FullHorizon` (every affordable step
optimised, the default) or :class:`RecedingHorizon` (below). Both take the plan's
:class:`~aippms_opt.planners.gp_pto_pipeline.PlanWorld` and a drill strategy and return a
unit-step :class:`~aippms_opt.planners.gp_pto_pipeline.PlanOutcome`.

The full-horizon planner optimises every one of the ``T`` affordable steps to the goal, and each
planned state is a candidate reading of the variance objective, so a plan's cost grows with the
energy left (cubic in ``T``). With ``horizon = H`` the plan keeps ``T`` *unit* steps (the budget
rule is unchanged) but the optimiser sees them coarsened:

* the first ``H`` steps (the *window*) are unit steps, as in the full planner;
* the remaining ``T - H`` steps (the *tail*) are grouped into ``tail_points`` macro-steps of
  ``n_j`` consecutive unit steps (``sum n_j = T - H`` exactly, sizes as equal as possible; a
  drill planned in the tail closes its macro-step, so drills stay on unit states). A macro-step
  is one step of duration ``h_j = n_j`` of the single integrator ``x_{t+1} = x_t + h_t u_t`` with
  the same speed limit ``|u_t| <= max_speed`` per unit time, so a macro-step covers exactly what its
  ``n_j`` unit steps at the constant control ``u_t`` cover, and the goal is reachable in the coarse
  model exactly when it is in the full one. The control cost is ``1/2 sum h_t u_t^T R u_t``: that
  of the ``n_j`` repeated unit controls. The optimiser works on ``w_t = sqrt(h_t) u_t``
  (:class:`StepwiseIntegrator`), in which that cost is the usual control term and the descent
  metric is that of the repeated unit controls;
* each tail macro-state is one reading of noise ``sigma^2 / n_j`` (``n`` readings at one point are
  one reading of ``1/n`` the variance; the ``n_j`` readings of a macro-step lie on a segment ending
  at that point, so the tail's variance reduction is approximated, the window's is exact). A
  drilled macro-state is a drill reading.

After optimisation the plan is expanded back to unit steps (each macro-step's control repeated
``n_j`` times), so the executed plan and its cost are those of a full-horizon plan of ``T``
steps: ``T step_cost + k drill_cost <= energy left``. The next plan warm-starts from the rest of
the expanded plan and coarsens it again (the window moves one step on; the first macro-step gives
up its first unit step; macro-controls are the means of their unit controls, which keeps every
displacement). When ``T <= H`` nothing is coarsened: the planner is then exactly the
full-horizon planner (same arithmetic, same random draws).

Drills: as in the full planner the initial plan's drills sit at fractions of ``T`` (in the tail
they are drill readings of their macro-states); proposals (probability ``drill_probability`` per
optimiser iteration, drawn after the optimisation since a proposal changes the tail's durations,
hence the dynamics of the optimiser) are placed in the window only and paid for by the last unit
steps of the tail (``drill_payment="end"``); the refinement moves window drills only.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from aippms_opt.errors import PlannerError, ProblemError
from aippms_opt.optim.dynamics import Dynamics, displacement_rollout, norm_clamp
from aippms_opt.optim.linesearch import PlanarTrial
from aippms_opt.planners.gp_pto_diagnostics import PlanDiagnostics, RecedingDiagnostics, points
from aippms_opt.planners.gp_pto_drills import DrillStrategy, PerturbationDrills
from aippms_opt.planners.gp_pto_pipeline import PlanOutcome, PlanWorld, variance_term
from aippms_opt.planners.gp_pto_settings import GPPTOSettings
from aippms_opt.sensing import propose_drill, snap_drills

if TYPE_CHECKING:  # pragma: no cover
    from aippms_opt.optim import Objective

__all__ = [
    "StepwiseIntegrator",
    "StepwiseTrial",
    "Coarse",
    "coarsen",
    "expand",
    "tail_sizes",
    "FullHorizon",
    "RecedingHorizon",
    "horizon_part",
]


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


def tail_sizes(n_tail: int, points: int, cuts: tuple[int, ...] = ()) -> np.ndarray:
    """Durations of the tail's macro-steps: ``n_tail`` unit steps in ``points`` near-equal groups
    (the longer ones first), each group also split after every tail-relative index in ``cuts``
    (``1..n_tail``: a drilled unit state ends its macro-step). Sums to ``n_tail`` exactly."""
    if n_tail <= 0:
        return np.zeros(0, dtype=int)
    p = min(points, n_tail)
    base, extra = divmod(n_tail, p)
    ends = set(np.cumsum([base + 1] * extra + [base] * (p - extra)).tolist())
    ends.update(int(c) for c in cuts if 1 <= c <= n_tail)
    return np.diff([0, *sorted(ends)]).astype(int)


class Coarse:
    """A unit-step plan coarsened to window + tail (see the module docstring).

    Attributes
    ----------
    u : array [H + P, 2]
        Window controls, then the macro-steps' mean controls.
    h : array [H + P]
        Durations (1 in the window, ``n_j`` in the tail); ``h.sum()`` is the unit plan's length.
    drills : tuple of int
        Drilled coarse states (1-based).
    window : int
        ``H``: the number of unit steps at the front.
    """

    def __init__(self, u: np.ndarray, h: np.ndarray, drills: tuple[int, ...], window: int) -> None:
        self.u, self.h, self.drills, self.window = u, h, drills, window

    @property
    def ends(self) -> np.ndarray:
        """The unit-step index of every coarse state (``ends[i]`` for coarse state ``i + 1``)."""
        return np.cumsum(self.h).astype(int)

    def noise(self, spec_var: float) -> np.ndarray:
        """Spectrometer noise per coarse state: ``sigma^2 / h_t`` (``sigma^2`` in the window)."""
        return spec_var / self.h

    def with_tail(self, h_tail: np.ndarray, u_tail: np.ndarray) -> Coarse:
        return Coarse(
            np.vstack([self.u[: self.window], u_tail]),
            np.concatenate([self.h[: self.window], h_tail]),
            self.drills,
            self.window,
        )


def coarsen(u: np.ndarray, drills: tuple[int, ...], window: int, points: int) -> Coarse:
    """Coarsen unit controls ``u [T, 2]`` with drilled unit states ``drills`` (1..T): the first
    ``window`` steps stay, the rest become at most ``points`` macro-steps (plus one per tail
    drill), each with the mean of its unit controls (the same displacement)."""
    T = len(u)
    H = min(window, T)
    sizes = tail_sizes(T - H, points, tuple(d - H for d in drills if d > H))
    h = np.concatenate([np.ones(H), sizes.astype(float)])
    bounds = np.concatenate([[0], np.cumsum(sizes)]) + H
    tail = [u[a:b].mean(axis=0) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]
    uc = np.vstack([u[:H], *tail]) if tail else np.array(u[:H], dtype=float)
    ends = np.cumsum(h).astype(int)
    where = {int(e): i + 1 for i, e in enumerate(ends)}
    return Coarse(uc, h, tuple(where[d] for d in drills), H)


def expand(c: Coarse) -> tuple[np.ndarray, tuple[int, ...]]:
    """Unit controls ``[sum h, 2]`` (every coarse control repeated ``h_t`` times) and the drills
    as unit states (a drilled coarse state's last unit state)."""
    reps = c.h.astype(int)
    ends = c.ends
    return np.repeat(c.u, reps, axis=0), tuple(int(ends[d - 1]) for d in c.drills)


def _pay_tail(c: Coarse, n_pay: int) -> Coarse | None:
    """``c`` with its last ``n_pay`` unit steps removed from the tail (None if the tail is too
    short or a drilled macro-step would shrink or go: its drill would move); macro-controls keep
    their values."""
    h = c.h[c.window :].astype(int).copy()
    u = c.u[c.window :]
    k = len(h)
    while n_pay > 0 and k > 0:
        if c.window + k in c.drills:
            return None
        take = min(n_pay, h[k - 1])
        h[k - 1] -= take
        n_pay -= take
        if h[k - 1] == 0:
            k -= 1
    if n_pay > 0:
        return None
    return c.with_tail(h[:k].astype(float), u[:k])


def _objective(base: Objective, c: Coarse, spec_var: float) -> Objective:
    """``base`` (the full planner's objective) with the tail's noises (its control term, on the
    scaled controls of :class:`StepwiseIntegrator`, is already the unit steps' control cost)."""
    return base.replace("variance", variance_term(base).with_noise(c.noise(spec_var), c.drills))


class FullHorizon:
    """Every affordable step optimised: the drill strategy's own full-horizon plan."""

    name = "full"

    def plan(
        self,
        world: PlanWorld,
        strategy: DrillStrategy,
        u: np.ndarray,
        drills: tuple[int, ...],
        start: str,
    ) -> PlanOutcome:
        """The optimised plan from the unit-step start ``(u, drills)``."""
        return strategy.optimise(world, u, drills, start)


class RecedingHorizon:
    """The next ``window`` steps in detail, the rest as ``tail_points`` macro-steps (module
    docstring); with at most ``window`` steps left exactly :class:`FullHorizon`.

    Parameters
    ----------
    window, tail_points : int
        ``GPPTOSettings.horizon`` and ``tail_points``.
    """

    name = "receding"

    def __init__(self, window: int, tail_points: int) -> None:
        self.window, self.tail_points = int(window), int(tail_points)

    def plan(
        self,
        world: PlanWorld,
        strategy: DrillStrategy,
        u: np.ndarray,
        drills: tuple[int, ...],
        start: str,
    ) -> PlanOutcome:
        """The optimised plan from the unit-step start ``(u, drills)``, expanded to unit steps."""
        if len(u) <= self.window:
            return strategy.optimise(world, u, drills, start)
        if not isinstance(strategy, PerturbationDrills):
            raise PlannerError(
                "the receding horizon needs the perturbation drill strategy, got "
                f"{strategy.name!r}."
            )
        f, s, rng, x0 = world.facts, world.settings, world.rng, world.x0
        spec_var = float(world.noise[0])
        c = coarsen(u, drills, self.window, self.tail_points)
        base = world.objective(c.drills)
        objective = _objective(base, c, spec_var)
        dyn = StepwiseIntegrator(c.h, f.max_speed)
        res = world.optimize(objective, dyn.controls(c.u), dynamics=dyn)
        c = Coarse(dyn.velocities(res.u), c.h, c.drills, c.window)
        x, w, obj = res.x, res.u, res.objective
        value = strategy.result_score(res)
        window = range(1, c.window + 1)
        proposed = accepted = 0
        if s.drill_probability > 0.0:
            # as many proposals as the full planner draws (one chance per iteration)
            for _ in range(max(res.iterations, 1)):
                if rng.random() >= s.drill_probability:
                    continue
                T_new = world.horizon(len(c.drills) + 1)
                n_pay = int(c.h.sum()) - T_new
                trial_c = _pay_tail(c, n_pay) if T_new >= c.window else None
                if trial_c is None:
                    continue
                proposed += 1
                trial = snap_drills((*c.drills, propose_drill(window, rng)), range(1, len(c.h) + 1))
                if len(trial) != len(c.drills) + 1:
                    continue
                trial_c = Coarse(trial_c.u, trial_c.h, trial, c.window)
                trial_obj = _objective(base, trial_c, spec_var)
                trial_dyn = StepwiseIntegrator(trial_c.h, f.max_speed)
                w_new = trial_dyn.controls(trial_c.u)
                x_new = trial_dyn.rollout(x0, w_new)
                v_new = strategy.score(trial_obj, x_new, w_new)
                if strategy.accept(v_new, value):
                    c, x, w, obj, value = trial_c, x_new, w_new, trial_obj, v_new
                    accepted += 1
        refined = 0
        if s.refine_evals and c.drills:
            d, refined = strategy.refine(
                world, obj, x, w, c.drills, variance_term(obj).value(x, w), window
            )
            c = Coarse(c.u, c.h, d, c.window)
        u_out, drills_out = expand(c)
        x_out = world.dynamics.rollout(x0, u_out)
        receding = RecedingDiagnostics(
            c.window, tuple(c.h[c.window :].astype(int).tolist()), points(x)
        )
        diagnostics = PlanDiagnostics.from_result(
            res,
            start=start,
            terms=obj.term_values(x, w),
            drill_proposals=proposed,
            drills_accepted=accepted,
            refine_evaluations=refined,
            receding=receding,
        )
        return PlanOutcome(x_out, u_out, drills_out, diagnostics)


def horizon_part(settings: GPPTOSettings) -> FullHorizon | RecedingHorizon:
    """The horizon part of ``settings``: receding with ``horizon`` set, else full."""
    if settings.horizon is None:
        return FullHorizon()
    return RecedingHorizon(settings.horizon, settings.tail_points)
