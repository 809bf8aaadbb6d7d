"""Projection-based trajectory optimisation: dynamics, composable objective terms, ``optimize``.

>>> from aippms_opt.optim import SingleIntegrator, GoalTerm, ControlTerm, optimize
>>> import numpy as np
>>> dyn = SingleIntegrator()
>>> res = optimize(dyn, GoalTerm((0.5, 0.5)) + ControlTerm(), np.zeros(2), np.zeros((10, 2)))
>>> bool(np.linalg.norm(res.x[-1] - 0.5) < 0.05)
True
"""

from __future__ import annotations

from aippms_opt.optim.constraints import ConstraintTerm
from aippms_opt.optim.dynamics import (
    CasadiDynamics,
    DoubleIntegrator,
    Dynamics,
    SingleIntegrator,
    Unicycle,
    norm_clamp,
)
from aippms_opt.optim.ergodic import ErgodicTerm, ergodic_metric
from aippms_opt.optim.gp_terms import (
    ExpectedImprovementTerm,
    GPIntegratedVarianceTerm,
    GPVarianceTerm,
)
from aippms_opt.optim.objectives import (
    BoundaryTerm,
    CallableTerm,
    CasadiTerm,
    ControlTerm,
    GoalTerm,
    Objective,
    ObjectiveTerm,
    WeightedTerm,
    central_difference,
)
from aippms_opt.optim.pto import (
    IterationRecord,
    PTOResult,
    PTOSettings,
    PTOStatus,
    descent_direction,
    optimize,
    project,
    single_threaded_blas,
)
from aippms_opt.optim.quasi_newton import lbfgs_descent

__all__ = [
    "Dynamics",
    "SingleIntegrator",
    "DoubleIntegrator",
    "Unicycle",
    "CasadiDynamics",
    "norm_clamp",
    "ObjectiveTerm",
    "WeightedTerm",
    "Objective",
    "GoalTerm",
    "ControlTerm",
    "BoundaryTerm",
    "CallableTerm",
    "CasadiTerm",
    "ConstraintTerm",
    "central_difference",
    "GPVarianceTerm",
    "ErgodicTerm",
    "ergodic_metric",
    "ExpectedImprovementTerm",
    "GPIntegratedVarianceTerm",
    "PTOSettings",
    "PTOStatus",
    "single_threaded_blas",
    "IterationRecord",
    "PTOResult",
    "descent_direction",
    "project",
    "optimize",
    "lbfgs_descent",
]
