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
  at that point, so the tail's variance reduction is approximated, the window's is exact); with
  ``tail_readings = r`` the macro-step is valued by ``min(n_j, r)`` readings of noise
  ``sigma^2 min(n_j, r) / n_j`` spread along its segment. A drilled macro-state's own reading is
  a drill reading;
* with ``tail_route = "kept"`` (gp-pto-joint's) the readings lie where the unit route the plan was
  coarsened from runs (:func:`route_offsets`) and the expansion keeps that route's shape
  (:func:`expand_kept`); with ``"straight"`` a macro-step is the segment at its mean control.

After optimisation the plan is expanded back to unit steps (each macro-step's control repeated
``n_j`` times, or its kept route moved to the same displacement), so the executed plan and its
cost are those of a full-horizon plan of ``T`` steps: ``T step_cost + k drill_cost <= energy
left``. The next plan warm-starts from the rest of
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

import dataclasses
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from aippms_opt.optim.dynamics import Dynamics
from aippms_opt.optim.stepwise import StepwiseIntegrator, StepwiseTrial
from aippms_opt.planners.gp_pto_diagnostics import PlanDiagnostics, RecedingDiagnostics, points
from aippms_opt.planners.gp_pto_drills import DrillStrategy, PerturbationDrills
from aippms_opt.planners.gp_pto_pipeline import PlanOutcome, PlanWorld, variance_term
from aippms_opt.planners.gp_pto_settings import GPPTOSettings
from aippms_opt.sensing import propose_drill, snap_drills

if TYPE_CHECKING:  # pragma: no cover
    from aippms_opt.optim import Objective
    from aippms_opt.optim.pto import PTOResult

__all__ = [
    "StepwiseIntegrator",
    "StepwiseTrial",
    "Coarse",
    "coarsen",
    "expand",
    "tail_sizes",
    "CoarseWorld",
    "FullHorizon",
    "RecedingHorizon",
    "horizon_part",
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

    def spread(self, readings: int) -> np.ndarray:
        """Readings per coarse state along its segment: 1 in the window, ``min(h_t, readings)``
        in the tail (:meth:`~aippms_opt.optim.gp_terms.GPVarianceTerm.with_noise`)."""
        return np.minimum(self.h, max(int(readings), 1)).astype(int)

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


def route_offsets(c: Coarse, x_unit: np.ndarray, readings: int) -> np.ndarray:
    """Where the unit route ``x_unit [sum h + 1, d]`` (the plan ``c`` was coarsened from) runs
    at each spread reading of ``c`` (:meth:`Coarse.spread`), relative to the straight segment of
    its macro-step: ``x(a + f h) - (x(a) + f (x(a + h) - x(a)))`` at fraction ``f`` of the
    macro-step from unit state ``a`` of duration ``h`` (the route between unit states is straight).
    Zero in the window and wherever the route is straight."""
    r = c.spread(readings)
    h = np.repeat(c.h.astype(int), r)
    a = np.repeat(c.ends - c.h.astype(int), r)
    first = np.repeat(np.cumsum(r) - r, r)
    f = (np.arange(int(r.sum())) - first + 1) / np.repeat(r, r)
    s = a + f * h
    lo = np.minimum(np.floor(s).astype(int), len(x_unit) - 1)
    hi = np.minimum(lo + 1, len(x_unit) - 1)
    p = x_unit[lo] + (s - lo)[:, None] * (x_unit[hi] - x_unit[lo])
    chord = x_unit[a] + f[:, None] * (x_unit[a + h] - x_unit[a])
    return p - chord


def expand_kept(
    c: Coarse, u_ref: np.ndarray, max_speed: float
) -> tuple[np.ndarray, tuple[int, ...]]:
    """Like :func:`expand`, but each macro-step keeps the shape of the unit controls ``u_ref``
    it was coarsened from, with the same displacement ``h_j w_j`` exactly.

    Macro-step ``j``'s unit controls are ``(1 - l_j) (u_ref_t + w_j - mean_j u_ref) + l_j w_j``:
    the reference moved by the macro-control's change, blended towards the constant ``w_j`` by
    the smallest ``l_j`` in ``[0, 1]`` that holds every one to ``|u_t| <= max_speed`` (at
    ``l_j = 1`` the straight expansion, within the limit since ``|w_j|`` is). Every blend sums
    to ``h_j w_j``, so the macro-states, and with them the goal's reachability, are the coarse
    plan's."""
    reps = c.h.astype(int)
    n = int(reps.sum())
    ref = np.asarray(u_ref, dtype=float)[:n]
    starts = np.concatenate([[0], np.cumsum(reps)[:-1]])
    means = np.add.reduceat(ref, starts, axis=0) / reps[:, None]
    a = ref + np.repeat(c.u - means, reps, axis=0)
    b = np.repeat(c.u, reps, axis=0)
    d = b - a
    v2 = max_speed**2
    aa, ad, dd = np.sum(a * a, axis=1), np.sum(a * d, axis=1), np.sum(d * d, axis=1)
    over = aa > v2
    lam = np.zeros(n)
    if np.any(over):  # the smaller root of |a + l d|^2 = v^2, in (0, 1] where |a| > v
        disc = np.maximum(ad[over] ** 2 - dd[over] * (aa[over] - v2), 0.0)
        lam[over] = np.clip((-ad[over] - np.sqrt(disc)) / np.maximum(dd[over], 1e-300), 0.0, 1.0)
    lam = np.repeat(np.maximum.reduceat(lam, starts), reps)
    u = a + lam[:, None] * d
    norm = np.linalg.norm(u, axis=1)  # round-off only: the blend is within the limit
    u *= np.minimum(1.0, max_speed / np.maximum(norm, 1e-300))[:, None]
    ends = c.ends
    return u, tuple(int(ends[d - 1]) for d in c.drills)


def _reference(route: str, dynamics: Dynamics, x0: np.ndarray, u: np.ndarray) -> np.ndarray | None:
    """The unit route the tail's readings follow: ``u``'s states with ``tail_route="kept"``,
    None (the straight segments) otherwise."""
    return dynamics.rollout(x0, u) if route == "kept" else None


def _expand_as(
    route: str, c: Coarse, u_ref: np.ndarray, max_speed: float
) -> tuple[np.ndarray, tuple[int, ...]]:
    """:func:`expand_kept` with ``tail_route="kept"``, else :func:`expand`."""
    return expand_kept(c, u_ref, max_speed) if route == "kept" else expand(c)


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


def _objective(
    base: Objective,
    c: Coarse,
    spec_var: float,
    readings: int,
    x_unit: np.ndarray | None = None,
) -> Objective:
    """``base`` (the full planner's objective) with the tail's noises, each macro-step's readings
    spread over ``min(n_j, readings)`` points of its segment, and with ``x_unit`` (the unit route
    ``c`` came from: ``tail_route="kept"``) where that route runs (:func:`route_offsets`). Its
    control term, on the scaled controls of :class:`StepwiseIntegrator`, is already the unit
    steps' control cost."""
    offsets = None if x_unit is None else route_offsets(c, x_unit, readings)
    spread = c.spread(readings)
    if offsets is not None and np.all(spread == 1):
        offsets = None
    term = variance_term(base).with_noise(
        c.noise(spec_var), c.drills, spread=spread, offsets=offsets
    )
    return base.replace("variance", term)


@dataclass(frozen=True)
class CoarseWorld(PlanWorld):
    """The plan's world seen through the receding horizon, for the selection strategies: they
    keep planning unit steps (routes, drill counts, payments), while every optimisation runs on
    the plan coarsened to ``window`` unit steps and ``tail_points`` macro-steps (and expanded
    back), and every value is the coarse plan's objective (:func:`_objective`)."""

    window: int = 1
    tail_points: int = 8
    tail_readings: int = 1
    tail_route: str = "straight"

    def _coarse(
        self, objective: Objective, u: np.ndarray
    ) -> tuple[Coarse, Objective, StepwiseIntegrator]:
        c = coarsen(u, variance_term(objective).drills, self.window, self.tail_points)
        dyn = StepwiseIntegrator(c.h, self.facts.max_speed)
        x_unit = _reference(self.tail_route, self.dynamics, self.x0, u)
        coarse = _objective(objective, c, float(self.noise[0]), self.tail_readings, x_unit)
        return c, coarse, dyn

    def term_values(self, objective: Objective, x: np.ndarray, u: np.ndarray) -> dict[str, float]:
        c, coarse, dyn = self._coarse(objective, u)
        w = dyn.controls(c.u)
        return coarse.term_values(dyn.rollout(self.x0, w), w)

    def value(self, objective: Objective, x: np.ndarray, u: np.ndarray) -> float:
        return float(sum(self.term_values(objective, x, u).values()))

    def optimize(
        self,
        objective: Objective,
        u: np.ndarray,
        *,
        max_iters: int | None = None,
        budget: int | None = None,
        perturb: Any = None,
        dynamics: Dynamics | None = None,
    ) -> PTOResult:
        """The coarse plan's optimisation (no ``perturb``), returned on unit steps: ``x``, ``u``
        expanded, ``objective`` the unit one; values and history are the coarse objective's."""
        c, coarse, dyn = self._coarse(objective, u)
        res = PlanWorld.optimize(
            self, coarse, dyn.controls(c.u), max_iters=max_iters, budget=budget, dynamics=dyn
        )
        c_out = Coarse(dyn.velocities(res.u), c.h, c.drills, c.window)
        u_out, _ = _expand_as(self.tail_route, c_out, u, self.facts.max_speed)
        x_out = self.dynamics.rollout(self.x0, u_out)
        return dataclasses.replace(res, x=x_out, u=u_out, objective=objective)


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

    def view(self, world: PlanWorld, T: int) -> PlanWorld:
        """The world as plans of ``T`` steps are valued: the world itself."""
        return world


class RecedingHorizon:
    """The next ``window`` steps in detail, the rest as ``tail_points`` macro-steps (module
    docstring); with at most ``window`` steps left exactly :class:`FullHorizon`.

    Parameters
    ----------
    window, tail_points : int
        ``GPPTOSettings.horizon`` and ``tail_points``.
    tail_readings : int
        ``GPPTOSettings.tail_readings``: readings a tail macro-step is valued by.
    tail_route : str
        ``GPPTOSettings.tail_route``: ``"straight"`` or ``"kept"``.
    """

    name = "receding"

    def __init__(
        self, window: int, tail_points: int, tail_readings: int = 1, tail_route: str = "straight"
    ) -> None:
        self.window, self.tail_points = int(window), int(tail_points)
        self.tail_readings, self.tail_route = int(tail_readings), str(tail_route)

    def view(self, world: PlanWorld, T: int) -> PlanWorld:
        """The world as plans of ``T`` steps are valued: its coarse view (:class:`CoarseWorld`)
        when ``T`` exceeds the window, else the world itself."""
        if T <= self.window:
            return world
        fields = {f.name: getattr(world, f.name) for f in dataclasses.fields(PlanWorld)}
        return CoarseWorld(
            **fields,
            window=self.window,
            tail_points=self.tail_points,
            tail_readings=self.tail_readings,
            tail_route=self.tail_route,
        )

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
            out = strategy.optimise(self.view(world, len(u)), u, drills, start)
            c = coarsen(out.u, out.drills, self.window, self.tail_points)
            w = StepwiseIntegrator(c.h, world.facts.max_speed).controls(c.u)
            coarse_x = StepwiseIntegrator(c.h, world.facts.max_speed).rollout(world.x0, w)
            tail = tuple(c.h[c.window :].astype(int).tolist())
            receding = RecedingDiagnostics(c.window, tail, points(coarse_x))
            return dataclasses.replace(out, diagnostics=out.diagnostics.replace(receding=receding))
        f, s, rng, x0 = world.facts, world.settings, world.rng, world.x0
        spec_var = float(world.noise[0])
        c = coarsen(u, drills, self.window, self.tail_points)
        base = world.objective(c.drills)
        x_unit = _reference(self.tail_route, world.dynamics, x0, u)
        objective = _objective(base, c, spec_var, self.tail_readings, x_unit)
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
                trial_obj = _objective(base, trial_c, spec_var, self.tail_readings, x_unit)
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
        u_out, drills_out = _expand_as(self.tail_route, c, u, f.max_speed)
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
    return RecedingHorizon(
        settings.horizon, settings.tail_points, settings.tail_readings, settings.tail_route
    )
