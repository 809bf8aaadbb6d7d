"""Fixtures shared by the test files.

``sweep_planners``
    The tiny deterministic planners of ``tests/_sweep_planners.py`` (``test-line``,
    ``test-fail``, ``test-die``, ``test-slow``, ``test-stop``) registered in a copy of the planner
    registry for one test; the registry as it was afterwards. Module-scoped fixtures use
    ``_sweep_planners.registered()`` directly.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))  # worker processes inherit sys.path
import _sweep_planners  # noqa: E402


@pytest.fixture
def sweep_planners():
    with _sweep_planners.registered():
        yield
