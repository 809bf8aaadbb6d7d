"""Tiny deterministic planners for the sweep tests (importable by worker processes).

``LinePlanner`` drives straight from the start to the goal at constant speed, open-loop, with
``drills`` drills at indices drawn from the planner stream (so its record depends on the seed
through the rng the simulator hands it, as a real planner's does). ``FailingPlanner`` is a
LinePlanner that raises on the seeds in ``fail_seeds``; ``DyingPlanner`` kills its own process on
``die_seeds`` when it runs inside a worker process (never in the test process itself).
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import aippms_opt.planners as planners
from aippms_opt.errors import PlannerError
from aippms_opt.planners import Plan, Planner, register_planner


@dataclass(frozen=True)
class LineSettings:
    drills: int = 1
    fail_seeds: tuple[int, ...] = ()
    die_seeds: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        if not isinstance(self.drills, int) or self.drills < 0:
            raise PlannerError(f"drills must be an integer >= 0, got {self.drills!r}.")
        object.__setattr__(self, "fail_seeds", tuple(self.fail_seeds))
        object.__setattr__(self, "die_seeds", tuple(self.die_seeds))


class LinePlanner(Planner):
    name = "test-line"

    def __init__(self, **settings: object) -> None:
        self.settings = LineSettings(**settings)

    def reset(self, facts, rng: np.random.Generator) -> None:
        self.facts = facts
        self.rng = rng

    def _check(self) -> None:
        pass

    def plan(self, state, belief) -> Plan:
        self._check()
        f = self.facts
        k = self.settings.drills
        T = int(np.floor((f.budget - k * f.drill_cost) / f.step_cost + 1e-9))
        t = np.linspace(0.0, 1.0, T + 1)[:, None]
        x = (1 - t) * np.asarray(f.start) + t * np.asarray(f.goal)
        drills = self.rng.choice(np.arange(1, T + 1), size=k, replace=False) if k else []
        return Plan.from_trajectory(
            x,
            sorted(int(d) for d in drills),
            step_cost=f.step_cost,
            drill_cost=f.drill_cost,
            open_loop=True,
        )


class FailingPlanner(LinePlanner):
    name = "test-fail"

    def _check(self) -> None:
        if self.facts.seed in self.settings.fail_seeds:
            raise RuntimeError(f"planned failure on seed {self.facts.seed}")


class DyingPlanner(LinePlanner):
    name = "test-die"

    def _check(self) -> None:
        in_worker = multiprocessing.parent_process() is not None
        if in_worker and self.facts.seed in self.settings.die_seeds:
            os._exit(13)


class SlowPlanner(LinePlanner):
    """A LinePlanner that sleeps a minute before planning (for killing a sweep mid-run)."""

    name = "test-slow"

    def _check(self) -> None:
        import time

        time.sleep(60.0)


class StopPlanner(LinePlanner):
    """Stops at once, at the start: the episode ends off the goal."""

    name = "test-stop"

    def plan(self, state, belief) -> Plan:
        return Plan(())


def register() -> None:
    register_planner("test-line", LinePlanner)
    register_planner("test-fail", FailingPlanner)
    register_planner("test-die", DyingPlanner)
    register_planner("test-slow", SlowPlanner)
    register_planner("test-stop", StopPlanner)


@contextmanager
def registered() -> Iterator[None]:
    """The test planners registered in a copy of the planner registry, restored on exit."""
    saved = planners.PLANNERS
    planners.PLANNERS = dict(saved)
    try:
        register()
        yield
    finally:
        planners.PLANNERS = saved


def bench_argv(
    out: Path, methods: str = "test-line", trials: int | str | None = 3, *extra: str
) -> list[str]:
    """``aippms bench`` of ``methods`` at b = 30, sigma_s = 0.5 into ``out``, without progress
    output, with ``trials`` seeds (no ``--trials`` when None) and ``extra`` arguments."""
    return [
        "bench",
        "--methods",
        methods,
        "--budgets",
        "30",
        "--sigmas",
        "0.5",
        *(["--trials", str(trials)] if trials is not None else []),
        "--out",
        str(out),
        "--no-progress",
        *extra,
    ]
