"""Settings: one declarative validation, GP-PTO's settings composed of the optimiser's, flat
names kept everywhere (Python, ``-O``, ``aippms methods``, episode records), nested ``-O`` keys.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import pickle
import re

import pytest

from aippms_opt.cli import main
from aippms_opt.cli_options import parse_options
from aippms_opt.errors import PlannerError, ProblemError, SettingsError, UsageError
from aippms_opt.experiments import SweepSpec, build_tables, run_sweep
from aippms_opt.experiments.cli import parse_method_options
from aippms_opt.optim import PTOSettings
from aippms_opt.planners import make_planner
from aippms_opt.planners.describe import planner_settings
from aippms_opt.planners.gp_pto import GPPTOJointPlanner, GPPTOPlanner, GPPTOSettings
from aippms_opt.settings import (
    Choice,
    Flag,
    Fractions,
    FrozenOptions,
    Integer,
    Number,
    Optional,
    Options,
    Text,
    flat_names,
    flatten,
    is_nested,
    rule_of,
    setting,
    validate,
)
from aippms_opt.solvers import available_solvers, check_solver_options

#: The 13 optimiser settings GP-PTO declared itself before it held a PTOSettings, with the
#: defaults it documented (docs/method.md §3): every one of them keeps its flat name.
OLD_OPTIMISER_DEFAULTS = {
    "max_iters": 50,
    "solver": "riccati",
    "descent": "unconstrained",
    "domain": "penalty",
    "line_search": "halving",
    "step0": 100.0,
    "armijo_c": 1e-6,
    "max_halvings": 50,
    "min_move": 0.0,
    "dd_tol": 1e-6,
    "stall_tol": 1e-7,
    "stall_iters": 50,
    "time_limit": None,
}
#: GP-PTO's own settings and their documented defaults (docs/method.md §3).
OWN_DEFAULTS = {
    "q": 1.0,
    "Q_f": 1000.0,
    "R": 0.1,
    "boundary_c": 1e5,
    "drill_fractions": (0.25, 0.5, 0.75),
    "drill_probability": 0.1,
    "refine_evals": 20,
    "warm_start": True,
    "drill_payment": "end",
    "sensor_selection": "perturbation",
    "variance_objective": "lattice",
    "selection_every": 25,
    "selection_iters": 5,
    "reselect": None,
    "reselect_after": 10,
    "max_subsets": 2000,
    "horizon": None,
    "tail_points": 8,
    "tail_readings": 1,
    "tail_route": "straight",
    "trace_update": "rebuild",
    "drill_test": "variance",
    "init": "line",
    "init_keep": 3,
    "init_every": 0,
    "first_evals": None,
}


# ------------------------------------------------------------------ the rules, one message style
@dataclasses.dataclass(frozen=True)
class _Demo:
    n: int = setting(3, Integer(0, 10))
    x: float = setting(0.5, Number(0.0, 1.0, strict_max=True))
    w: str = setting("a", Choice(("a", "b")))
    f: bool = setting(True, Flag())
    name: str = setting("riccati", Text("a backend name"))
    h: int | None = setting(None, Optional(Integer(1), "no limit"))
    fr: tuple[float, ...] = setting((0.5,), Fractions())
    opts: dict = setting({}, Options())

    def __post_init__(self) -> None:
        validate(self)


@pytest.mark.parametrize(
    ("name", "value", "rule"),
    [
        ("n", -1, "an integer >= 0 and <= 10"),
        ("n", 11, "an integer >= 0 and <= 10"),
        ("n", 2.0, "an integer >= 0 and <= 10"),
        ("n", True, "an integer >= 0 and <= 10"),
        ("x", 1.0, "a finite number >= 0 and < 1"),
        ("x", float("nan"), "a finite number >= 0 and < 1"),
        ("x", "0.5", "a finite number >= 0 and < 1"),
        ("w", "c", "one of 'a', 'b'"),
        ("f", 1, "True or False"),
        ("name", "", "a backend name"),
        ("h", 0, "None (no limit) or an integer >= 1"),
        ("fr", (0.5, 1.0), "a sequence of numbers in (0, 1)"),
        ("fr", "0.5", "a sequence of numbers in (0, 1)"),
        ("opts", [("a", 1)], "a mapping of option names to values"),
    ],
)
def test_each_kind_of_bad_value_has_one_message_style(name, value, rule):
    with pytest.raises(SettingsError) as info:
        _Demo(**{name: value})
    default = {f.name: f.default for f in dataclasses.fields(_Demo)}.get(name)
    text = str(info.value)
    assert text.startswith(f"_Demo.{name} must be {rule}")
    assert f"got {value!r}" in text and "leave it out for the default" in text
    assert "\n" not in text
    if default is not dataclasses.MISSING:
        assert repr(default) in text


def test_rules_store_the_normal_form():
    d = _Demo(n=4, x=0, fr=[0.25], opts={"k": 1}, h=7)
    assert type(d.n) is int and type(d.x) is float and d.x == 0.0
    assert d.fr == (0.25,) and d.h == 7
    assert isinstance(d.opts, FrozenOptions) and d.opts == {"k": 1}
    with pytest.raises(TypeError):
        d.opts["k"] = 2
    assert pickle.loads(pickle.dumps(d.opts)) == {"k": 1}


def test_one_error_type_that_both_layers_catchers_know():
    assert issubclass(SettingsError, PlannerError) and issubclass(SettingsError, ProblemError)
    for bad in (lambda: PTOSettings(min_move=-1), lambda: GPPTOSettings(q=0)):
        with pytest.raises(SettingsError):
            bad()


# ------------------------------------------------------------------ composed, not mirrored
def test_gp_pto_declares_none_of_the_optimisers_settings():
    own = {f.name for f in dataclasses.fields(GPPTOSettings)}
    optimiser = {f.name for f in dataclasses.fields(PTOSettings)}
    assert own & optimiser == set()
    assert set(OWN_DEFAULTS) | {"optimiser"} == own


def test_defaults_are_the_documented_ones():
    s = GPPTOSettings()
    assert s.optimiser == PTOSettings()
    for name, value in {**OLD_OPTIMISER_DEFAULTS, **OWN_DEFAULTS}.items():
        assert getattr(s, name) == value, name
    assert s.pto() is s.optimiser and s.pto(max_iters=3).max_iters == 3


def test_flat_names_work_in_python():
    s = GPPTOSettings(min_move=1e-6, max_iters=7, q=2.0)
    assert s.optimiser.min_move == 1e-6 and s.min_move == 1e-6 and s.max_iters == 7
    assert s == GPPTOSettings(optimiser=PTOSettings(min_move=1e-6, max_iters=7), q=2.0)
    assert s == GPPTOSettings(optimiser={"min_move": 1e-6, "max_iters": 7}, q=2.0)
    # a flat name updates a given optimiser; replace() takes flat names too
    assert GPPTOSettings(optimiser=PTOSettings(max_iters=7), min_move=1e-6) == s.__class__(
        optimiser=s.optimiser, q=1.0
    )
    t = dataclasses.replace(s, min_move=0.5)
    assert t.min_move == 0.5 and t.max_iters == 7 and t.q == 2.0
    assert make_planner("gp-pto", max_iters=9, solver_options={}).settings.max_iters == 9
    assert GPPTOPlanner(min_move=1e-6).settings.optimiser.min_move == 1e-6
    joint = GPPTOJointPlanner(max_iters=3).settings  # its own defaults survive an override
    assert joint.min_move == 1e-6 and joint.line_search == "expand" and joint.max_iters == 3
    with pytest.raises(AttributeError):
        _ = s.no_such_setting


def test_settings_pickle_copy_and_hash():
    s = GPPTOSettings(solver="osqp", solver_options={"eps_abs": 1e-6}, min_move=1e-6)
    for other in (pickle.loads(pickle.dumps(s)), copy.deepcopy(s), copy.copy(s)):
        assert other == s and hash(other) == hash(s)
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.q = 3.0  # type: ignore[misc]


def test_an_optimiser_setting_is_validated_once_by_the_optimiser():
    # the same message whether the value comes flat, nested or to PTOSettings itself
    messages = set()
    for build in (
        lambda: GPPTOSettings(min_move=-1.0),
        lambda: GPPTOSettings(optimiser={"min_move": -1.0}),
        lambda: PTOSettings(min_move=-1.0),
        lambda: make_planner("gp-pto", min_move=-1.0),
    ):
        with pytest.raises(SettingsError) as info:
            build()
        messages.add(str(info.value))
    assert messages == {
        "PTOSettings.min_move must be a finite number >= 0, got -1.0 (leave it out for the "
        "default, 0.0)."
    }


def test_unknown_names_are_refused_with_the_valid_ones():
    with pytest.raises(SettingsError, match=r"unknown GPPTOSettings setting\(s\) \['bogus'\]"):
        GPPTOSettings(bogus=1)
    with pytest.raises(SettingsError, match="valid settings are .*'min_move'"):
        make_planner("gp-pto", bogus=1)
    with pytest.raises(SettingsError, match=r"\['bogus'\] in GPPTOSettings.optimiser"):
        GPPTOSettings(optimiser={"bogus": 1})
    with pytest.raises(SettingsError, match="must be a PTOSettings or a mapping"):
        GPPTOSettings(optimiser=3)


def test_combined_rules_say_what_to_change():
    with pytest.raises(SettingsError, match="set descent='constrained' or leave domain out"):
        GPPTOSettings(domain="constraint")
    with pytest.raises(SettingsError, match="riccati' cannot take a norm ball.*-O solver="):
        GPPTOSettings(descent="constrained")
    with pytest.raises(SettingsError, match="riccati' cannot take a norm ball"):
        GPPTOSettings(descent="sqp")
    with pytest.raises(SettingsError, match="horizon=5 needs descent='unconstrained' or 'lbfgs'"):
        GPPTOSettings(horizon=5, descent="constrained", solver="osqp")
    with pytest.raises(SettingsError, match="use drill_payment='end'"):
        GPPTOSettings(horizon=5, drill_payment="slack")
    with pytest.raises(SettingsError, match="use variance_objective='lattice'"):
        GPPTOSettings(trace_update="incremental", variance_objective="integrated")
    GPPTOSettings(horizon=5, sensor_selection="greedy")  # the receding joint: allowed


@pytest.mark.skipif("osqp" not in available_solvers(), reason="needs osqp")
def test_solver_options_are_checked_against_the_backend():
    assert check_solver_options("osqp", {"eps_abs": 1e-6, "ball_sides": 8})["eps_abs"] == 1e-6
    s = GPPTOSettings(solver="osqp", solver_options={"eps_abs": 1e-6})
    assert s.solver_options == {"eps_abs": 1e-6}
    with pytest.raises(SettingsError, match="'osqp' does not accept option.*bogus.*eps_abs"):
        GPPTOSettings(solver="osqp", solver_options={"bogus": 1})
    with pytest.raises(SettingsError, match="'riccati' does not accept option.*solver=..."):
        GPPTOSettings(solver_options={"eps_abs": 1e-6})
    with pytest.raises(SettingsError, match="ball_sides must be an integer >= 3"):
        PTOSettings(solver="osqp", solver_options={"ball_sides": 2})


# ------------------------------------------------------------------ records and `aippms methods`
def test_the_episode_records_settings_keep_every_flat_name():
    flat = make_planner("gp-pto").settings_dict()
    for name, value in {**OLD_OPTIMISER_DEFAULTS, **OWN_DEFAULTS}.items():
        assert flat[name] == value, name
    assert set(flat) == set(flat_names(GPPTOSettings)) - {"optimiser"}
    assert flat["solver_options"] == {} and json.loads(json.dumps(flat))["max_iters"] == 50
    assert flatten(GPPTOSettings(min_move=1e-6))["min_move"] == 1e-6


def test_settings_stored_by_an_older_version_rebuild_the_same_settings():
    # an episode record written before the optimiser's settings were nested held the 13 flat
    # names beside GP-PTO's own (JSON: tuples as lists)
    old = json.loads(json.dumps({**OWN_DEFAULTS, **OLD_OPTIMISER_DEFAULTS, "max_iters": 20}))
    assert GPPTOSettings(**old) == GPPTOSettings(max_iters=20)
    assert make_planner("gp-pto", **old).settings.max_iters == 20


def test_aippms_methods_lists_the_nested_settings_by_their_own_names(capsys):
    rows = {r.name: r for r in planner_settings("gp-pto-joint")}
    assert set(rows) == set(flat_names(GPPTOSettings)) - {"optimiser"}
    assert rows["min_move"].default == 1e-6 and rows["min_move"].doc.startswith("Smallest move")
    assert rows["solver_options"].doc.startswith("Passed to solve_lq")
    assert main(["methods", "gp-pto"]) == 0
    out = capsys.readouterr().out
    assert any(line.split()[:2] == ["min_move", "0.0"] for line in out.splitlines())


# ------------------------------------------------------------------ -O reaches nested settings
def test_dotted_keys_and_dicts_reach_nested_settings():
    assert parse_options(["solver_options.eps_abs=1e-6", "solver-options.max_iter=100"]) == {
        "solver_options": {"eps_abs": 1e-6, "max_iter": 100}
    }
    assert parse_options(['solver_options={"eps_abs": 1e-6}', "solver_options.max_iter=100"]) == {
        "solver_options": {"eps_abs": 1e-6, "max_iter": 100}
    }
    assert parse_options(["optimiser.min_move=1e-6"]) == {"optimiser": {"min_move": 1e-6}}
    merged = parse_method_options(
        ["gp-pto:solver=osqp", "gp-pto:solver_options.eps_abs=1e-6", "gp-pto:solver_options.a=1"],
        ("gp-pto",),
    )
    assert merged == {"gp-pto": {"solver": "osqp", "solver_options": {"eps_abs": 1e-6, "a": 1}}}


@pytest.mark.parametrize("item", ["a..b=1", ".a=1", "a.=1", "=1", "a"])
def test_malformed_keys_are_one_line_errors(item):
    with pytest.raises(UsageError, match="KEY=VALUE or GROUP.KEY=VALUE"):
        parse_options([item])


def test_a_key_set_twice_as_value_and_group_is_refused():
    with pytest.raises(UsageError, match="solver_options is already set to 3"):
        parse_options(["solver_options=3", "solver_options.eps_abs=1e-6"])


@pytest.mark.skipif("osqp" not in available_solvers(), reason="needs osqp")
@pytest.mark.parametrize(
    ("options", "message"),
    [
        (["optimiser.bogus=1"], r"unknown PTOSettings setting\(s\) \['bogus'\]"),
        (["solver=osqp", "solver_options.bogus=1"], "'osqp' does not accept option"),
        (["solver_options.eps_abs=1e-6"], "'riccati' does not accept option"),
        (["max_iters.x=1"], "PTOSettings.max_iters must be an integer"),
        (["min_move=-1"], "PTOSettings.min_move must be a finite number >= 0"),
    ],
)
def test_bad_nested_keys_on_the_command_line_exit_2(capsys, tmp_path, options, message):
    args = ["run", "--method", "gp-pto", "--dry-run", "--out", str(tmp_path)]
    code = main(args + [x for o in options for x in ("-O", o)])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1
    assert re.search(message, err), err


@pytest.mark.skipif("osqp" not in available_solvers(), reason="needs osqp")
def test_solver_options_from_the_command_line_reach_the_optimiser(capsys, tmp_path):
    options = ["solver=osqp", "descent=constrained", "solver_options.eps_abs=1e-7"]
    args = ["run", "--method", "gp-pto", "--dry-run", "--out", str(tmp_path)]
    assert main(args + [x for o in options for x in ("-O", o)]) == 0
    assert "'solver_options': {'eps_abs': 1e-07}" in capsys.readouterr().out
    planner = make_planner("gp-pto", **parse_options(options))
    assert planner.settings.optimiser.solver_options == {"eps_abs": 1e-7}
    assert planner.settings_dict()["solver_options"] == {"eps_abs": 1e-7}


# ------------------------------------------------------------------ every planner, one validation
BUILTIN = ("gp-pto", "gp-pto-offline", "gp-pto-joint", "mcts-dpw", "ergodic", "ergodic-gp")
BUILTIN += ("random", "lawnmower", "spiral")


@pytest.mark.parametrize("method", BUILTIN)
def test_every_setting_of_every_planner_declares_its_rule(method):
    settings = make_planner(method).settings
    for f in dataclasses.fields(settings):
        if is_nested(f):
            value = getattr(settings, f.name)
            assert all(rule_of(type(value), g.name) for g in dataclasses.fields(value)), f.name
        else:
            assert rule_of(type(settings), f.name) is not None, f"{method}: {f.name} has no rule"


@pytest.mark.parametrize(
    ("method", "name", "value"),
    [
        ("mcts-dpw", "depth", 0),
        ("mcts-dpw", "discount", 0.0),
        ("mcts-dpw", "final_action", "best"),
        ("random", "allow_drill", "yes"),
        ("ergodic", "K", 51),
        ("ergodic", "max_iters", -1),
        ("ergodic-gp", "drill_probability", 1.5),
        ("ergodic-gp", "descent", "newton"),
        ("lawnmower", "axes", ("x", "x")),
        ("spiral", "insets", ()),
        ("gp-pto-joint", "sensor_selection", "best"),
    ],
)
def test_a_bad_setting_of_any_planner_is_one_line_in_one_style(method, name, value):
    cls = type(make_planner(method).settings)
    with pytest.raises(SettingsError) as info:
        make_planner(method, **{name: value})
    text = str(info.value)
    assert re.match(rf"{cls.__name__}\.{name} must be .*, got {re.escape(repr(value))} \(", text)
    assert "\n" not in text


def test_the_ergodic_baselines_check_the_optimisers_settings_by_its_rules():
    from aippms_opt.planners.ergodic import ErgodicGPSettings, ErgodicSettings

    for cls in (ErgodicSettings, ErgodicGPSettings):
        assert rule_of(cls, "max_iters") is rule_of(PTOSettings, "max_iters")
        assert rule_of(cls, "solver") is rule_of(PTOSettings, "solver")
    assert rule_of(ErgodicGPSettings, "descent") is rule_of(PTOSettings, "descent")


# ------------------------------------------------------------------ sweeps: sweep.json and records
def test_a_sweep_json_of_flat_options_still_checks(tmp_path):
    # what an older version stored: the optimiser settings flat beside GP-PTO's own
    spec = SweepSpec.from_dict(
        {
            "methods": ["gp-pto"],
            "budgets": [15.0],
            "sigmas": [0.5],
            "trials": 1,
            "options": {"gp-pto": {"min_move": 1e-6, "max_iters": 2, "q": 2.0}},
        }
    )
    spec.check_planners()
    (task,) = spec.tasks()
    assert dict(task.options) == {"min_move": 1e-6, "max_iters": 2, "q": 2.0}


@pytest.mark.skipif("osqp" not in available_solvers(), reason="needs osqp")
def test_nested_options_run_in_a_sweep_and_reach_the_record(tmp_path):
    options = parse_method_options(
        ["gp-pto:solver=osqp", "gp-pto:solver_options.eps_abs=1e-7", "gp-pto:max_iters=2"],
        ("gp-pto",),
    )
    spec = SweepSpec(methods=("gp-pto",), budgets=(15.0,), sigmas=(0.5,), trials=1, options=options)
    run_sweep(spec, tmp_path, progress=False)
    stored = json.loads((tmp_path / "sweep.json").read_text())
    assert stored["spec"]["options"]["gp-pto"]["solver_options"] == {"eps_abs": 1e-7}
    (record,) = (tmp_path / "records" / "gp-pto").rglob("seed*.json")
    settings = json.loads(record.read_text())["settings"]
    assert settings["solver"] == "osqp" and settings["solver_options"] == {"eps_abs": 1e-7}
    assert len(build_tables(tmp_path).runs) == 1  # the record is the sweep's
