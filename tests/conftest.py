"""Fixtures shared by the test files.

``sweep_planners``
    The tiny deterministic planners of ``tests/_sweep_planners.py`` (``test-line``,
    ``test-fail``, ``test-die``, ``test-slow``, ``test-stop``) registered in a copy of the planner
    registry for one test; the registry as it was afterwards. Module-scoped fixtures use
    ``_sweep_planners.registered()`` directly.

Every test also leaves the planner and solver registries as it found them (a test that registers
a user planner, e.g. through ``aippms run --register``, does so for itself only), so the tests
that list the registered methods do not depend on the order the tests ran in.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))  # worker processes inherit sys.path
import _sweep_planners  # noqa: E402

from aippms_opt.planners import PLANNERS  # noqa: E402
from aippms_opt.solvers import registry as solver_registry  # noqa: E402


@pytest.fixture(autouse=True)
def _registries_restored():
    planners, solvers = dict(PLANNERS), dict(solver_registry._REGISTRY)
    yield
    for registry, saved in ((PLANNERS, planners), (solver_registry._REGISTRY, solvers)):
        registry.clear()
        registry.update(saved)


@pytest.fixture
def sweep_planners():
    with _sweep_planners.registered():
        yield
