"""The planner interface shared by every method.

A planner sees the world's public facts (:class:`~aippms_opt.problems.WorldFacts`) and the current
belief, never the true map; it returns a :class:`Plan`, a sequence of :class:`Step` s. The simulator
(:mod:`aippms_opt.simulate`) executes the first step (or all of them when ``plan.open_loop``), takes
the reading, conditions the belief and asks again.

Energy model of a step (docs/method.md §1): a step moves the rover to ``position`` and takes a
reading there with ``sensor``; it costs ``cost`` energy units. A GP-PTO step costs 1 (+3 with the
drill); a grid move costs 1 or sqrt(2), a grid drill 3 (no motion). The simulator enforces the
speed limit on the energy spent on motion, the cost less the sensor's own cost:
``|position - previous| <= max_speed * (cost - sensor cost) / step_cost``.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field, is_dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from aippms_opt.errors import PlannerError
from aippms_opt.problems import SENSOR_NAMES
from aippms_opt.settings import flatten

if TYPE_CHECKING:  # pragma: no cover - typing only
    from aippms_opt.gp import GPBelief
    from aippms_opt.problems import WorldFacts

__all__ = ["SENSORS", "Step", "Plan", "RoverState", "Planner", "check_rng", "noise_variances"]

SENSORS = SENSOR_NAMES  # ("spectrometer", "drill"), the names the world knows


def noise_variances(facts: WorldFacts, belief: GPBelief) -> tuple[float, float]:
    """The spectrometer's and the drill's noise variances a planner values future readings with.

    The spectrometer's is the belief's learned one when the belief learns it
    (``BeliefSettings(learn_noise=True)``, docs/method.md §2), else the world's sensor's; the
    drill's is the world's (exact). One rule for every planner: GP-PTO's variance objective and
    drill selection, the coverage baselines' pattern choice, Ergodic-GP's variance term.
    """
    learned = getattr(belief, "learned_noise", None)
    spec = facts.spectrometer.noise_var if learned is None else learned
    return float(spec), float(facts.drill.noise_var)


@dataclass(frozen=True)
class Step:
    """One executed step: move to ``position`` [2], read with ``sensor``, pay ``cost``."""

    position: np.ndarray
    sensor: str
    cost: float

    def __post_init__(self) -> None:
        pos = np.asarray(self.position, dtype=float).reshape(-1)
        if pos.shape != (2,) or not np.all(np.isfinite(pos)):
            raise PlannerError(
                f"Step.position must be 2 finite numbers [x, y], got {self.position!r}."
            )
        if self.sensor not in SENSORS:
            raise PlannerError(f"Step.sensor must be one of {SENSORS}, got {self.sensor!r}.")
        if not np.isfinite(self.cost) or self.cost <= 0:
            raise PlannerError(f"Step.cost must be a positive finite number, got {self.cost!r}.")
        object.__setattr__(self, "position", pos)
        object.__setattr__(self, "cost", float(self.cost))


@dataclass(frozen=True)
class Plan:
    """A planned sequence of steps from the current state.

    Attributes
    ----------
    steps
        The steps, first one next.
    open_loop
        Execute every step without replanning (offline methods).
    info
        Free-form diagnostics (e.g. the full planned trajectory ``"trajectory"`` [T+1, 2], the
        planned drill indices ``"drills"``, optimiser history) for plots; not used by the simulator.
    """

    steps: tuple[Step, ...]
    open_loop: bool = False
    info: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_trajectory(
        cls,
        x: np.ndarray,
        drills: np.ndarray | list[int] | tuple[int, ...] = (),
        *,
        step_cost: float = 1.0,
        drill_cost: float = 3.0,
        open_loop: bool = False,
        info: dict[str, Any] | None = None,
    ) -> Plan:
        """Plan of a continuous trajectory ``x`` [T+1, 2] whose row 0 is the current position.

        Step t (t = 1..T) moves to ``x[t]`` and reads there; it uses the drill when ``t`` is in
        ``drills`` and then costs ``step_cost + drill_cost``.
        """
        x = np.asarray(x, dtype=float)
        if x.ndim != 2 or x.shape[1] != 2:
            raise PlannerError(f"trajectory must have shape [T+1, 2], got {x.shape}.")
        drill_set = {int(d) for d in drills}
        bad = [d for d in drill_set if not 1 <= d < len(x)]
        if bad:
            raise PlannerError(
                f"drill indices {sorted(bad)} are outside 1..{len(x) - 1} (row 0 is the current "
                "position, which has already been read)."
            )
        steps = tuple(
            Step(
                x[t],
                "drill" if t in drill_set else "spectrometer",
                step_cost + (drill_cost if t in drill_set else 0.0),
            )
            for t in range(1, len(x))
        )
        return cls(steps, open_loop=open_loop, info=dict(info or {}))

    @property
    def cost(self) -> float:
        """Total energy of the plan."""
        return float(sum(s.cost for s in self.steps))

    def __len__(self) -> int:
        return len(self.steps)


@dataclass(frozen=True)
class RoverState:
    """What the rover knows about itself when it plans.

    Attributes
    ----------
    position
        Current position [2].
    budget_spent
        Energy spent so far.
    budget
        The total budget b.
    step
        Number of steps executed so far.
    trajectory
        Positions visited so far, [step+1, 2] (row 0 is the start).
    """

    position: np.ndarray
    budget_spent: float
    budget: float
    step: int
    trajectory: np.ndarray

    @property
    def budget_left(self) -> float:
        return float(self.budget - self.budget_spent)


def check_rng(rng: object) -> np.random.Generator:
    """``rng`` if it is a :class:`numpy.random.Generator`; otherwise :class:`PlannerError`."""
    if not isinstance(rng, np.random.Generator):
        raise PlannerError(
            f"rng must be a numpy.random.Generator (e.g. RoverProblem.planner_rng()), got "
            f"{type(rng).__name__}."
        )
    return rng


class Planner(abc.ABC):
    """Base class of every planning method.

    Subclasses set ``name`` and implement :meth:`reset` and :meth:`plan`. ``plan`` must treat the
    belief as read-only (copy it before conditioning on hypothetical readings).
    """

    name: str = "planner"

    @abc.abstractmethod
    def reset(self, facts: WorldFacts, rng: np.random.Generator) -> None:
        """Start an episode in a world with these public facts, using ``rng`` for every choice."""

    @abc.abstractmethod
    def plan(self, state: RoverState, belief: GPBelief) -> Plan:
        """Return the plan from ``state`` given ``belief``; an empty plan ends the episode."""

    def settings_dict(self) -> dict[str, Any]:
        """The planner's settings, for the episode record: one flat dict (nested settings by
        their own names, :func:`aippms_opt.settings.flatten`) of its JSON-ready values."""
        settings = getattr(self, "settings", None)
        if settings is None or not is_dataclass(settings) or isinstance(settings, type):
            return {}
        return {k: v for k, v in flatten(settings).items() if _jsonable(v)}


def _jsonable(v: Any) -> bool:
    if isinstance(v, dict):
        return all(isinstance(k, str) and _jsonable(x) for k, x in v.items())
    if isinstance(v, (list, tuple)):
        return all(_jsonable(x) for x in v)
    return isinstance(v, (int, float, str, bool, type(None)))
