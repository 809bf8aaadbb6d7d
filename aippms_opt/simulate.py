"""The episode loop: plan, execute, observe, update the belief, record.

The simulator is the only place that touches the true map. It hands the planner the world's public
facts and the current belief, executes the first step of the returned plan (every step when the plan
is open-loop), takes the reading from the true map with the world's seeded noise, conditions the
belief, and asks again, until the planner returns an empty plan or no step fits the budget left.

Guarantees, whatever the planner does:

* the energy spent never exceeds the budget b (a step that would overspend ends the episode with
  ``status = "budget_stop"`` instead of being executed);
* positions are clipped into the domain (the rover cannot leave the map);
* a step whose segment enters an obstacle is refused: the episode ends with
  ``status = "obstacle_stop"`` and ``record.error`` naming the planner and the obstacle (every
  reading taken so far is kept);
* a step never moves faster than the world's speed limit for the energy it spends on motion,
  its cost less the sensor's own cost (``|dx| <= max_speed * (cost - sensor.cost) / step_cost``:
  a drill's 3 units buy no motion); a planner that tries raises :class:`PlannerError`;
* the readings come from a stream seeded by the world's seed alone, so every method sees the same
  world and the same command gives the same numbers;
* the rover ends inside the goal region (within ``goal_tolerance`` times the domain's longer side
  of the goal) whenever the budget allows it: every plan passes through the goal guard
  (:class:`~aippms_opt.planners.goal.GoalGuard`), which replaces a step that would put the goal
  region out of reach, and finishes a plan that stops outside it, by the walk to the goal
  (``record.goal_guard`` says where); a world whose goal region even that walk cannot reach from
  the start is refused with the reason (``goal_guard=False`` turns both off);
* the status says how the episode ended: ``completed`` (the planner stopped at the goal),
  ``goal_missed`` (it stopped outside the goal region), ``budget_stop``, ``obstacle_stop``,
  ``max_steps``, or ``interrupted`` (Ctrl-C: :class:`EpisodeInterrupted` carries the partial
  record).
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from aippms_opt.belief import LEGACY_KEYS, BeliefLayer, BeliefSettings, split_belief_options
from aippms_opt.errors import PlannerError
from aippms_opt.gp import GPBelief, SquaredExponential
from aippms_opt.metrics import DEFAULT_EVALUATION, EvaluationSettings, episode_metrics
from aippms_opt.planners import Planner, RoverState, make_planner
from aippms_opt.planners.goal import GoalGuard
from aippms_opt.problems import UNIT_BOUNDS, RoverProblem, RoverWorld, first_crossing, stream_rng
from aippms_opt.record import EpisodeRecord, Observation

__all__ = [
    "run_episode",
    "make_belief",
    "EpisodeInterrupted",
    "BeliefSettings",
    "HyperparameterSettings",
    "HYPERPARAMETER_KEYS",
]


class EpisodeInterrupted(KeyboardInterrupt):
    """Ctrl-C during :func:`run_episode`; ``record`` is the partial record (``status =
    "interrupted"``, the steps executed so far, metrics over them)."""

    def __init__(self, record: EpisodeRecord) -> None:
        super().__init__(f"episode interrupted after {len(record.observations)} steps")
        self.record = record


_EPS = 1e-9

#: The deprecated flat belief-layer keys of ``planner_settings`` (see :data:`LEGACY_KEYS`).
HYPERPARAMETER_KEYS = tuple(LEGACY_KEYS)
#: Deprecated alias of :class:`~aippms_opt.belief.BeliefSettings`.
HyperparameterSettings = BeliefSettings


def make_belief(
    length_scale: float = 0.1, variance: float = 1.0, prior_mean: float = 0.0
) -> GPBelief:
    """The planning belief of docs/method.md §2: SE kernel (0.1, 1), zero prior mean, no
    readings."""
    return GPBelief(SquaredExponential(length_scale, variance), prior_mean=prior_mean)


def run_episode(
    problem: RoverProblem | RoverWorld,
    planner: Planner | str,
    *,
    planner_settings: dict[str, Any] | None = None,
    belief: GPBelief | None = None,
    max_steps: int | None = None,
    evaluate: bool = True,
    evaluation: EvaluationSettings = DEFAULT_EVALUATION,
    on_step: Callable[[RoverState, EpisodeRecord], None] | None = None,
    single_thread: bool = True,
    progress: bool = False,
    keep_plans: bool = False,
    hyperparameters: str | BeliefSettings | None = None,
    refit_every: int | None = None,
    belief_settings: BeliefSettings | None = None,
    goal_guard: bool = True,
) -> EpisodeRecord:
    """Run one episode of ``planner`` on the world of ``problem`` and return its record.

    Parameters
    ----------
    problem
        The world's settings (budget, sigma_s, seed, field, obstacles, ...), or a world built with
        :meth:`RoverProblem.make_world` (e.g. on a map of your own).
    planner
        A planner instance or a registry name (see :func:`aippms_opt.planners.available_planners`).
    planner_settings
        Keyword settings for the planner when ``planner`` is a name. Belief settings riding here
        (a ``belief`` entry, ``belief_<field>`` keys or the deprecated keys
        :data:`HYPERPARAMETER_KEYS`) are taken out and applied by the simulator
        (:func:`~aippms_opt.belief.split_belief_options`).
    belief
        The initial belief (default: the one ``belief_settings`` describe: SE kernel, length
        scale 0.1 of the domain's longer side, zero mean). It is copied, never mutated; its own
        kernel and mean model are used.
    max_steps
        Safety limit on executed steps (default: enough for the whole budget at the cheapest step).
    evaluate
        Compute the metrics of docs/method.md §2 into ``record.metrics``.
    on_step
        Called after every executed step with the new state and the record so far.
    single_thread
        Run BLAS single-threaded (small matrices are ~20x faster so; see BENCHMARKS.md).
    progress
        Show a progress bar on stderr (tqdm): energy spent of the budget, steps, ETA.
    keep_plans
        Keep every planning call's plan in ``record.planned`` (the positions from the rover's
        position and the drilled ones; for animations). Off by default: records stay small.

    belief_settings
        The belief layer (:class:`~aippms_opt.belief.BeliefSettings`: mean model, fixed or learned
        hyperparameters, refit policy, bounds and priors), the same for every planner.
    hyperparameters, refit_every
        Shortcuts for those two fields (``hyperparameters`` may also be a whole
        :class:`BeliefSettings`).
    goal_guard
        Pass every plan through the goal guard (:class:`~aippms_opt.planners.goal.GoalGuard`,
        with the evaluation's goal tolerance), so that the episode ends inside the goal region
        whenever the budget allows it, and refuse a world where it cannot (default). ``False``
        executes the planner's plans as they are (to measure what a planner does by itself).

    Raises
    ------
    ProblemError
        With ``goal_guard``, when the walk from the start round the obstacles cannot reach the
        goal region on the budget.
    EpisodeInterrupted
        On Ctrl-C (a ``KeyboardInterrupt``), carrying the partial record marked
        ``status = "interrupted"``.
    """
    method = planner if isinstance(planner, str) else None
    hyper, planner_settings = split_belief_options(planner_settings)
    if isinstance(hyperparameters, BeliefSettings):
        belief_settings, hyperparameters = hyperparameters, None
    if belief_settings is not None:
        if not isinstance(belief_settings, BeliefSettings):
            raise PlannerError(
                f"belief_settings must be a BeliefSettings, got {type(belief_settings).__name__}."
            )
        if not hyper.is_default and hyper != belief_settings:
            raise PlannerError(
                "belief settings given twice (in planner_settings and as belief_settings); "
                "give them once."
            )
        hyper = belief_settings
    if hyperparameters is not None or refit_every is not None:
        hyper = replace(
            hyper,
            hyperparameters=hyperparameters or hyper.hyperparameters,
            refit_every=refit_every or hyper.refit_every,
        )
    if isinstance(planner, str):
        planner = make_planner(planner, **planner_settings)
    elif planner_settings:
        raise PlannerError("planner_settings apply only when the planner is given by name.")
    if isinstance(problem, RoverWorld):
        world, problem = problem, problem.problem
    else:
        world = problem.make_world()
    facts = world.facts
    guard = GoalGuard(facts, evaluation.goal_tolerance) if goal_guard else None
    if guard is not None:
        guard.check_world()
    layer = BeliefLayer(hyper, facts, stream_rng(problem.seed, "hyper") if hyper.learn else None)
    belief = layer.make_belief() if belief is None else belief.copy()
    noise_rng = world.noise_rng()
    min_cost = min(facts.step_cost, facts.drill_cost)
    if max_steps is None:
        max_steps = int(np.ceil(facts.budget / min_cost)) + 1

    case: dict[str, Any] = {"budget": facts.budget, "sigma_s": facts.sigma_s, "seed": facts.seed}
    case.update({k: v for k, v in problem.to_dict().items() if k not in case and k != "field"})
    case["goal"] = [float(v) for v in facts.goal]
    case["start"] = [float(v) for v in facts.start]
    if facts.domain != UNIT_BOUNDS:
        case["bounds"] = [list(b) for b in facts.domain]
    if problem.field is not None:
        case["field_source"] = problem.field.source
        if problem.field.units:
            case["field_units"] = problem.field.units
    name = method or planner.name
    record = EpisodeRecord(method=name, case=case, true_map=world.true_map)
    positions = [np.asarray(facts.start, dtype=float)]
    spent = 0.0
    status = "completed"
    t_start = time.perf_counter()

    limiter = threadpool_limits(1) if single_thread else contextlib.nullcontext()
    bar = _progress_bar(facts.budget) if progress else None
    interrupted = False
    try:
        with limiter:
            planner.reset(facts, problem.planner_rng())
            while len(positions) - 1 < max_steps:
                if facts.budget - spent < min_cost - _EPS:
                    break
                state = RoverState(
                    position=positions[-1].copy(),
                    budget_spent=spent,
                    budget=facts.budget,
                    step=len(positions) - 1,
                    trajectory=np.array(positions),
                )
                entry, fit_time = layer.before_plan(belief, len(positions) - 1)
                record.hyperparameters.append(entry)
                t0 = time.perf_counter()
                plan = planner.plan(state, layer.planning_belief(belief))
                record.plan_times.append(time.perf_counter() - t0 + fit_time)
                if guard is not None:
                    plan = guard.guard(state, plan)
                    if "goal_guard" in plan.info:
                        record.goal_guard.append(
                            {"step": state.step, "action": plan.info["goal_guard"]}
                        )
                if len(plan.steps) == 0:
                    break
                if keep_plans:
                    record.planned = (record.planned or []) + [_plan_entry(state, plan)]
                steps = plan.steps if plan.open_loop else plan.steps[:1]
                stop = False
                for step in steps:
                    if spent + step.cost > facts.budget + _EPS:
                        status = "budget_stop"
                        stop = True
                        break
                    _check_speed(positions[-1], step, facts)
                    # the rover cannot leave the mapped domain: a plan that grazes the border (the
                    # boundary penalty is soft) is executed at the nearest point inside it
                    position = np.clip(step.position, facts.lower, facts.upper)
                    hit = first_crossing(positions[-1], position, facts.obstacles)
                    if hit is not None:
                        status, stop = "obstacle_stop", True
                        record.error = (
                            f"planner {name!r} asked at step {len(positions)} to move from "
                            f"({positions[-1][0]:.4g}, {positions[-1][1]:.4g}) to "
                            f"({position[0]:.4g}, {position[1]:.4g}) across obstacle {hit} "
                            f"({facts.obstacles[hit]!r}); the step was refused and the episode "
                            "ended there (the readings so far are kept)."
                        )
                        break
                    value, noise_var = world.read(position, step.sensor, noise_rng)
                    belief.add(position, value, noise_var)
                    spent += step.cost
                    positions.append(position)
                    if step.sensor == "drill":
                        record.drills.append(len(positions) - 1)
                    record.observations.append(
                        Observation(
                            position, value, noise_var, step.sensor, min(spent, facts.budget)
                        )
                    )
                    if bar is not None:
                        bar.update(step.cost)
                        bar.set_postfix_str(f"step {len(positions) - 1}", refresh=False)
                    if on_step is not None:
                        record.trajectory = np.array(positions)
                        on_step(
                            RoverState(
                                positions[-1],
                                spent,
                                facts.budget,
                                len(positions) - 1,
                                np.array(positions),
                            ),
                            record,
                        )
                if stop or plan.open_loop:
                    break
            else:
                status = "max_steps"
    except KeyboardInterrupt:
        status, interrupted = "interrupted", True
        # keep what was fully executed: one trajectory row per reading (plus the start)
        del positions[len(record.observations) + 1 :]
        record.drills = [d for d in record.drills if d < len(positions)]
    finally:
        if bar is not None:
            bar.close()

    layer.finish(belief)
    record.trajectory = np.array(positions)
    record.status = status
    record.settings = planner.settings_dict()
    record.settings.update(hyper.to_options())
    record.wall_time = time.perf_counter() - t_start
    goal_distance = float(np.linalg.norm(record.trajectory[-1] - facts.goal))
    record.goal_reached = goal_distance <= evaluation.goal_tolerance * facts.scale
    if status == "completed" and not record.goal_reached:
        record.status = "goal_missed"  # the planner stopped, but outside the goal region
    if evaluate:
        record.metrics = episode_metrics(record, evaluation)
    if interrupted:
        raise EpisodeInterrupted(record)
    return record


def _progress_bar(budget: float) -> Any:
    """A tqdm bar over the energy budget (steps in the postfix; tqdm adds rate and ETA)."""
    from tqdm.auto import tqdm

    return tqdm(
        total=budget,
        desc="energy",
        unit="energy",
        dynamic_ncols=True,
        bar_format="{l_bar}{bar}| {n:.1f}/{total:g} energy [{elapsed}<{remaining}{postfix}]",
    )


def _plan_entry(state: RoverState, plan: Any) -> dict[str, Any]:
    """A plan as ``record.planned`` keeps it: positions from the rover's, drilled indices."""
    positions = [state.position] + [s.position for s in plan.steps]
    drills = [i + 1 for i, s in enumerate(plan.steps) if s.sensor == "drill"]
    return {"step": state.step, "trajectory": np.array(positions), "drills": drills}


def _check_speed(prev: np.ndarray, step: Any, facts: Any) -> None:
    """Refuse a step that moves faster than its motion energy allows (docs/method.md §1: 0.1 per
    step).

    The motion energy is the step's cost less its sensor's own cost: a continuous drill step
    (1 + 3) may move 0.1, a grid drill (3, no motion) not at all, a diagonal grid move (sqrt 2)
    0.1 sqrt 2, as the grid model of docs/method.md §1 prices it.
    """
    dist = float(np.linalg.norm(np.asarray(step.position) - prev))
    motion = max(step.cost - facts.sensor(step.sensor).cost, 0.0)
    limit = facts.max_speed * motion / facts.step_cost
    if dist > limit * (1 + 1e-6) + 1e-9:
        raise PlannerError(
            f"the planner asked to move {dist:.6g} in one {step.sensor} step of cost "
            f"{step.cost:.6g}, but the speed limit allows {limit:.6g} (max_speed "
            f"{facts.max_speed} per step cost {facts.step_cost}; the {step.sensor}'s own cost "
            f"{facts.sensor(step.sensor).cost:g} buys no motion); clamp the controls to the "
            "world's max_speed."
        )
