"""The planner registry refuses a name already taken by another class (as the solver registry
does), unless asked to replace it; the command line's ``--register`` says so in one line."""

from __future__ import annotations

import pytest

from aippms_opt.cli import main
from aippms_opt.errors import PlannerError
from aippms_opt.planners import PLANNERS, make_planner, register_planner
from aippms_opt.planners.random_walk import RandomPlanner


class OtherPlanner(RandomPlanner):
    name = "other"


@pytest.fixture
def registry():
    saved = dict(PLANNERS)
    yield
    PLANNERS.clear()
    PLANNERS.update(saved)


def test_a_taken_name_is_refused(registry):
    with pytest.raises(PlannerError, match="'gp-pto' is already registered.*replace=True"):
        register_planner("gp-pto", OtherPlanner)
    assert PLANNERS["gp-pto"] == "aippms_opt.planners.gp_pto:GPPTOPlanner"


def test_replace_true_overrides(registry):
    register_planner("gp-pto", OtherPlanner, replace=True)
    assert isinstance(make_planner("gp-pto"), OtherPlanner)


def test_registering_the_same_class_again_changes_nothing(registry):
    register_planner("registry-test-planner", OtherPlanner)
    register_planner("registry-test-planner", f"{OtherPlanner.__module__}:OtherPlanner")
    assert isinstance(make_planner("registry-test-planner"), OtherPlanner)
    with pytest.raises(PlannerError, match="already registered"):
        register_planner("registry-test-planner", RandomPlanner)


def test_register_on_the_command_line_refuses_a_taken_name(registry, capsys):
    code = main(["methods", "--register", "random=aippms_opt.planners.gp_pto:GPPTOPlanner"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1
    assert "'random' is already taken" in err and "another name" in err
