"""Problems shared by the optimiser's test files (importable: tests/ is on sys.path).

``LATTICE`` is the paper's 11 x 11 lattice; :func:`gp_problem` docs/method.md §3's online
objective (variance over the lattice with 3 drills, goal, control and boundary terms) on the
rover's single integrator.
"""

from __future__ import annotations

import numpy as np

from aippms_opt.gp import GPBelief
from aippms_opt.optim import BoundaryTerm, ControlTerm, GoalTerm, GPVarianceTerm, SingleIntegrator

LATTICE = np.array([(a, b) for a in np.linspace(0, 1, 11) for b in np.linspace(0, 1, 11)])


def gp_problem(T: int = 21, n_obs: int = 0, seed: int = 0, x0=None):
    """``(dynamics, objective, x0, u0)``: from a near-corner (or the given) start to (1, 1).

    ``n_obs`` random readings (noise 0.25) are in the belief; drills at 1/4, 1/2, 3/4 of ``T``;
    ``u0`` is the straight line to the goal.
    """
    rng = np.random.default_rng(seed)
    belief = GPBelief()
    if n_obs:
        belief.add_many(rng.uniform(0, 1, size=(n_obs, 2)), rng.uniform(size=n_obs), 0.25)
    if x0 is None:
        x0 = np.array([0.003, 0.01]) + np.abs(rng.normal(scale=0.01, size=2))
    xf = np.array([1.0, 1.0])
    u0 = np.tile((xf - x0) / T, (T, 1))
    drills = [round(f * T) for f in (0.25, 0.5, 0.75)]
    J = (
        GPVarianceTerm(belief, LATTICE, noise_var=0.25, drills=drills)
        + GoalTerm(xf)
        + ControlTerm()
        + BoundaryTerm()
    )
    return SingleIntegrator(), J, np.asarray(x0, dtype=float), u0
