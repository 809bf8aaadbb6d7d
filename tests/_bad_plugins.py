"""Planner plug-ins that misbehave, for the ``--register`` tests (importable by name)."""

from __future__ import annotations

import numpy as np

from aippms_opt.planners import Plan, Planner


class NeedsArguments(Planner):
    """A planner whose constructor needs an argument ``aippms`` cannot give."""

    name = "needs-args"

    def __init__(self, weights: list[float]) -> None:
        self.weights = weights

    def reset(self, facts, rng) -> None:
        self.facts = facts

    def plan(self, state, belief) -> Plan:
        return Plan(())


class RaisesInReset(NeedsArguments):
    def __init__(self, **settings: object) -> None:
        pass

    def reset(self, facts, rng) -> None:
        raise RuntimeError("the plug-in's own bug")


class ReturnsNone(RaisesInReset):
    def reset(self, facts, rng) -> None:
        self.facts = facts

    def plan(self, state, belief):  # noqa: ANN201 - returns None on purpose
        return None


class ReturnsNaN(ReturnsNone):
    def plan(self, state, belief) -> Plan:
        x = np.array([state.position, [np.nan, 0.5]])
        return Plan.from_trajectory(x)
