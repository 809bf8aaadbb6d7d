"""GP-PTO's plan diagnostics: one typed record (PlanDiagnostics) for every drill strategy,
horizon and start, written into ``Plan.info`` under the keys it has always had."""

from __future__ import annotations

import json

import numpy as np
import pytest

from aippms_opt.errors import PlannerError
from aippms_opt.gp import GPBelief
from aippms_opt.optim import PTOStatus
from aippms_opt.planners import RoverState, make_planner
from aippms_opt.planners.gp_pto_diagnostics import START_KEPT, PlanDiagnostics
from aippms_opt.problems import RoverProblem

#: The plan-info keys of each kind of plan, as the stored plan infos hold them.
OPTIMISER = ["history", "variance", "status", "iterations", "best_iteration", "terms", "start"]
PERTURBATION = OPTIMISER + ["drill_proposals", "drills_accepted", "refine_evaluations"]
SELECTION = ["history", "status", "iterations", "terms", "start", "sensor_selection"]
SELECTION += ["selection_rounds", "selection_changes", "selection_evaluations"]
SELECTION += ["drill_proposals", "drills_accepted"]
KEPT = ["history", "status", "iterations", "terms", "start", "drill_proposals", "drills_accepted"]
PLAN = ["trajectory", "drills"]
FINISH = ["planned_cost", "planned_goal_distance"]
FAST = {"max_iters": 8, "selection_every": 4, "selection_iters": 2}
CASES = [
    ("gp-pto", {"max_iters": 8}, PERTURBATION),
    ("gp-pto", {"max_iters": 8, "horizon": 4, "warm_start": False},
     PERTURBATION + ["horizon", "tail", "coarse_trajectory"]),
    ("gp-pto-joint", {**FAST, "init": "line"}, SELECTION),
    ("gp-pto-joint", {**FAST, "init": "line", "sensor_selection": "relaxed"},
     SELECTION + ["relaxed_bound", "relaxed_trace", "relaxed_drills", "relaxed_points"]),
    ("gp-pto-joint", {**FAST, "init": "line", "sensor_selection": "exact"}, SELECTION + ["exact"]),
    ("gp-pto-joint", {**FAST, "descent": "unconstrained"}, SELECTION + ["global_start"]),
    # one evaluation per descent cannot improve on the best candidate: the candidate is kept
    ("gp-pto-joint", {**FAST, "max_iters": 1}, KEPT + ["global_start"]),
]  # fmt: skip


def first_plan(method: str, settings: dict):
    facts = RoverProblem(budget=30.0, sigma_s=0.5, seed=1).make_facts()
    planner = make_planner(method, **settings)
    planner.reset(facts, np.random.default_rng(0))
    start = np.asarray(facts.start, dtype=float)
    return planner.plan(RoverState(start, 0.0, facts.budget, 0, start[None]), GPBelief())


@pytest.mark.parametrize(("method", "settings", "keys"), CASES)
def test_every_kind_of_plan_writes_one_record_under_its_keys(method, settings, keys):
    info = first_plan(method, settings).info
    assert list(info) == PLAN + keys + FINISH + ["plan_time"]
    diagnostics = PlanDiagnostics.from_info(info)
    assert diagnostics.to_dict() == {k: info[k] for k in keys}
    assert isinstance(diagnostics.status, PTOStatus) or diagnostics.status == START_KEPT
    assert diagnostics.iterations >= 0 and set(diagnostics.terms) >= {"variance", "goal"}
    json.dumps(diagnostics.to_dict(), default=str)  # plain values


def test_a_kept_global_start_candidate_has_the_same_schema():
    kept = PlanDiagnostics("coverage-x-3", START_KEPT, 0, (1.5,), {"variance": 1.0})
    assert list(kept.to_dict()) == [
        "history", "status", "iterations", "terms", "start", "drill_proposals", "drills_accepted"
    ]  # fmt: skip
    assert kept.to_dict()["status"] == "start_kept"


def test_statuses_are_the_optimisers_words():
    d = PlanDiagnostics("warm", "max_iters", 3, (1.0, 0.5), {})  # a record's earlier word
    assert d.status is PTOStatus.MAX_ITERATIONS
    with pytest.raises(PlannerError, match="must be a PTOStatus or 'start_kept', got 'done'"):
        PlanDiagnostics("warm", "done", 3, (1.0,), {})


def test_another_planners_info_is_refused_in_one_line():
    info = first_plan("random", {}).info
    with pytest.raises(PlannerError, match="holds no GP-PTO diagnostics") as err:
        PlanDiagnostics.from_info(info)
    assert "\n" not in str(err.value)
