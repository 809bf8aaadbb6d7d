"""Planners: the shared interface and a registry from method name to planner class.

Every method of the paper is a :class:`~aippms_opt.planners.base.Planner` registered under its CLI
name (``aippms run --method NAME``). The registry maps names to ``"module:Class"`` so that importing
this package stays cheap; :func:`make_planner` imports the module on first use.
"""

from __future__ import annotations

import importlib
from typing import Any

from aippms_opt.errors import PlannerError
from aippms_opt.planners.base import SENSORS, Plan, Planner, RoverState, Step

__all__ = [
    "SENSORS",
    "Plan",
    "Planner",
    "RoverState",
    "Step",
    "PLANNERS",
    "BUILTIN_PLANNERS",
    "available_planners",
    "make_planner",
    "register_planner",
]

PLANNERS: dict[str, str] = {
    "gp-pto": "aippms_opt.planners.gp_pto:GPPTOPlanner",
    "gp-pto-offline": "aippms_opt.planners.gp_pto:GPPTOOfflinePlanner",
    "gp-pto-joint": "aippms_opt.planners.gp_pto:GPPTOJointPlanner",
    "mcts-dpw": "aippms_opt.planners.mcts:MCTSDPWPlanner",
    "ergodic": "aippms_opt.planners.ergodic:ErgodicPlanner",
    "ergodic-gp": "aippms_opt.planners.ergodic:ErgodicGPPlanner",
    "random": "aippms_opt.planners.random_walk:RandomPlanner",
    "lawnmower": "aippms_opt.planners.coverage:LawnmowerPlanner",
    "spiral": "aippms_opt.planners.coverage:SpiralPlanner",
}

BUILTIN_PLANNERS: tuple[str, ...] = tuple(PLANNERS)
"""The names this package registers itself, in the registry's order (without the planners added
by :func:`register_planner`)."""


def register_planner(name: str, target: str | type[Planner], *, replace: bool = False) -> None:
    """Register a planner class (or ``"module:Class"`` path) under ``name`` (lowercase).

    A name already registered for another class is refused (as
    :func:`~aippms_opt.solvers.register_solver` refuses a solver's), unless ``replace=True``;
    registering the same class under its name again changes nothing.

    Raises
    ------
    PlannerError
        For a name that is not a non-empty lowercase string, and for a name already taken by
        another class without ``replace=True``.
    """
    if not isinstance(name, str) or not name or name != name.lower():
        raise PlannerError(f"planner names are non-empty lowercase strings, got {name!r}.")
    if isinstance(target, type):
        target = f"{target.__module__}:{target.__qualname__}"
    current = PLANNERS.get(name)
    if current is not None and current != target and not replace:
        raise PlannerError(
            f"a planner named {name!r} is already registered ({current}); choose another name, "
            "or pass replace=True to override it."
        )
    PLANNERS[name] = target


def _load(name: str) -> type[Planner]:
    try:
        target = PLANNERS[name]
    except KeyError:
        raise PlannerError(
            f"unknown method {name!r}; known methods: {', '.join(sorted(PLANNERS))}."
        ) from None
    module_name, _, cls_name = target.partition(":")
    module = importlib.import_module(module_name)
    return getattr(module, cls_name)


def available_planners() -> list[str]:
    """Names of the registered planners whose module imports."""
    names = []
    for name in PLANNERS:
        try:
            _load(name)
        except (ImportError, AttributeError):
            continue
        names.append(name)
    return names


def make_planner(name: str, **settings: Any) -> Planner:
    """Build the planner registered as ``name`` with keyword ``settings`` (unknown: rejected)."""
    cls = _load(name)
    return cls(**settings)
