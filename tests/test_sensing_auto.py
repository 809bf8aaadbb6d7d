"""The relaxed selection picks its solver: the cone solver for short paths, Frank-Wolfe beyond."""

from __future__ import annotations

import numpy as np
import pytest

from aippms_opt.problems import lattice_points
from aippms_opt.sensing import DrillProblem, select_drills
from aippms_opt.sensing.relaxed import AUTO_CONE_MAX_POINTS


@pytest.mark.parametrize("n_points", [8, AUTO_CONE_MAX_POINTS + 6])
def test_auto_solver_choice_and_bound(n_points):
    t = np.linspace(0.05, 0.95, n_points)
    points = np.column_stack([t, 0.5 + 0.3 * np.sin(6 * t)])
    problem = DrillProblem(points, lattice_points(6), noise_var=0.25, budget=n_points + 6.0)
    sel = select_drills(problem, method="relaxed")
    expected = "clarabel" if n_points <= AUTO_CONE_MAX_POINTS else "frank-wolfe"
    assert sel.info["solver"] == expected
    assert sel.bound <= sel.trace + 1e-9
    greedy = select_drills(problem, method="greedy")
    assert sel.bound <= greedy.trace + 1e-9  # the bound holds for any feasible selection
