"""Reliability: damaged sweep folders, the worker pool, worlds beyond 11 x 11, library messages.

Each test reproduces a failure the library guards against (a report built silently from the
runs that parse, orphaned workers, GP-PTO off the goal at n = 21, ...) and checks the guard.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import stat
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from aippms_opt.cli import main
from aippms_opt.errors import PlannerError, ProblemError, RecordError
from aippms_opt.experiments import SweepSpec, run_sweep
from aippms_opt.experiments.store import folder_lock, record_state
from aippms_opt.gp import GPBelief, InconsistentReadingsWarning
from aippms_opt.planners import make_planner
from aippms_opt.problems import RoverProblem
from aippms_opt.record import EpisodeRecord, check_record, load_record_dict
from aippms_opt.simulate import EpisodeInterrupted, run_episode

TESTS = Path(__file__).parent
import _sweep_planners  # noqa: E402  (tests/ is on sys.path through conftest.py)

pytestmark = pytest.mark.usefixtures("sweep_planners")


bench_args = _sweep_planners.bench_argv


@pytest.fixture(scope="module")
def clean_sweep(tmp_path_factory) -> Path:
    """test-line and test-fail (no failures), b = 30, sigma_s = 0.5, seeds 0..2: 6 valid runs."""
    out = tmp_path_factory.mktemp("clean")
    with _sweep_planners.registered():
        spec = SweepSpec(methods=("test-line", "test-fail"), budgets=(30,), sigmas=(0.5,), trials=3)
        run_sweep(spec, out, progress=False)
    return out


@pytest.fixture
def sweep(clean_sweep, tmp_path) -> Path:
    out = tmp_path / "sweep"
    shutil.copytree(clean_sweep, out)
    return out


def rec(out: Path, method: str = "test-line", seed: int = 1) -> Path:
    return out / "records" / method / "b30_s0.5" / f"seed{seed}.json"


def edit(path: Path, change) -> None:
    data = json.loads(path.read_text())
    change(data)
    path.write_text(json.dumps(data))


# ------------------------------------------------------------------------ the record validator
def test_a_real_record_passes_the_checks_and_each_damage_is_named(clean_sweep):
    path = rec(clean_sweep)
    good = load_record_dict(path, expect={"method": "test-line", "seed": 1})
    check_record(good)

    def broken(change):
        data = json.loads(json.dumps(good))
        change(data)
        with pytest.raises(RecordError) as info:
            check_record(data, expect={"method": "test-line", "budget": 30.0, "seed": 1})
        return str(info.value)

    assert "missing keys" in broken(lambda d: [d.pop(k) for k in ("true_map", "trajectory")])
    assert "'variance_reduction' = 7.5 is outside" in broken(
        lambda d: d["metrics"].update(variance_reduction=7.5)
    )
    assert "'final_rmse' must be a finite number, got 'abc'" in broken(
        lambda d: d["metrics"].update(final_rmse="abc")
    )
    assert "has 30 values, but budget 30 needs 31" in broken(
        lambda d: d["metrics"].update(trace=d["metrics"]["trace"][:-1])
    )
    assert "its path says seed = 1" in broken(lambda d: d["case"].update(seed=2))
    assert "status must be one of" in broken(lambda d: d.update(status="done"))
    assert "trajectory has" in broken(lambda d: d.update(trajectory=d["trajectory"][:-1]))
    assert "goal_reached must be true, false or null, got 'no'" in broken(
        lambda d: d.update(goal_reached="no")
    )
    assert "metrics.goal_reached must be" in broken(lambda d: d["metrics"].update(goal_reached=1))
    assert "non-finite coordinate" in broken(lambda d: d["trajectory"][1].__setitem__(1, math.inf))
    assert "more than its budget" in broken(
        lambda d: d["observations"][-1].update(budget_spent=31.0)
    )


def test_binary_bytes_in_a_record_are_a_record_error(tmp_path):
    path = tmp_path / "seed0.json"
    path.write_bytes(b"\x80\x81\xfe{")
    with pytest.raises(RecordError, match="not text"):
        EpisodeRecord.load(path)


# ------------------------------------------------------------------- plot and report refuse
DAMAGE = {
    "truncated": lambda p: p.write_text(p.read_text()[:200]),
    "garbage": lambda p: p.write_bytes(os.urandom(64) + b"\xff"),
    "stub": lambda p: p.write_text(
        json.dumps({"method": "test-line", "case": json.loads(p.read_text())["case"]})
    ),
    "string metric": lambda p: edit(p, lambda d: d["metrics"].update(final_rmse="0.1")),
    "impossible": lambda p: edit(p, lambda d: d["metrics"].update(variance_reduction=7.5)),
    # a string goal flag ("no" is truthy) and a NaN position
    "string goal": lambda p: edit(p, lambda d: d.update(goal_reached="no")),
    "nan position": lambda p: edit(p, lambda d: d["trajectory"][2].__setitem__(0, math.nan)),
}


@pytest.mark.parametrize("damage", sorted(DAMAGE))
def test_report_and_plot_refuse_a_corrupt_record_and_name_it(sweep, tmp_path, capsys, damage):
    DAMAGE[damage](rec(sweep))
    before = (sweep / "table.csv").read_bytes()
    assert main(["report", str(sweep)]) == 2
    err = capsys.readouterr().err
    assert "1 corrupt record(s): records/test-line/b30_s0.5/seed1.json" in err
    assert "--allow-partial" in err and "Traceback" not in err
    assert main(["plot", str(sweep), "--dpi", "30"]) == 2
    assert "corrupt" in capsys.readouterr().err
    assert (sweep / "table.csv").read_bytes() == before  # nothing rewritten with 5 rows
    assert not (sweep / "report.md").exists()
    # with --allow-partial: a report on the 5 valid runs that says so, and its n
    report = tmp_path / "partial.md"
    assert main(["report", str(sweep), "--out", str(report), "--allow-partial"]) == 0
    text = report.read_text()
    assert "Incomplete sweep: this report is based on 5 runs of the 6" in text
    assert "| b = 30, σ_s = 0.5 | 2-3 |" in text and "(n = 2)" in text


def test_allow_partial_with_no_valid_run_writes_no_report(sweep, tmp_path, capsys):
    for path in (sweep / "records").glob("*/*/*.json"):
        path.unlink()
    report = tmp_path / "empty.md"
    assert main(["report", str(sweep), "--out", str(report), "--allow-partial"]) == 2
    assert "has no valid runs to report on" in capsys.readouterr().err
    assert not report.exists()  # not a report of empty, broken tables


def test_a_folder_without_sweep_json_is_not_reported_as_complete(sweep, tmp_path, capsys):
    (sweep / "sweep.json").unlink()
    rec(sweep, seed=1).unlink()  # a missing run nobody could list without sweep.json
    assert main(["report", str(sweep), "--out", str(tmp_path / "r.md")]) == 2
    err = capsys.readouterr().err
    assert "not a complete sweep (5 valid runs)" in err and "no sweep.json" in err
    assert main(["plot", str(sweep), "--figures", str(tmp_path / "f"), "--dpi", "30"]) == 2
    report = tmp_path / "partial.md"
    assert main(["report", str(sweep), "--out", str(report), "--allow-partial"]) == 0
    assert "no sweep.json" in report.read_text()


def test_a_record_copied_over_another_seed_is_listed_as_duplicated(sweep, capsys):
    shutil.copy(rec(sweep, seed=0), rec(sweep, seed=1))
    assert main(["report", str(sweep)]) == 2
    err = capsys.readouterr().err
    assert (
        "1 duplicated record(s): records/test-line/b30_s0.5/seed1.json (a copy of the record "
        "of test-line/b30_s0.5/seed0)"
    ) in err


def test_missing_runs_and_foreign_records_make_no_silent_report(sweep, capsys):
    rec(sweep, seed=2).unlink()
    extra = rec(sweep, seed=5)  # a valid record of a seed the sweep does not have
    shutil.copy(rec(sweep, seed=0), extra)
    edit(extra, lambda d: d["case"].update(seed=5))
    assert main(["report", str(sweep)]) == 2
    err = capsys.readouterr().err
    assert "1 missing run(s): test-line/b30_s0.5/seed2" in err
    assert "1 foreign (not of this sweep) record(s): records/test-line/b30_s0.5/seed5.json" in err


def test_records_of_other_settings_or_partial_runs_are_not_mixed_in(sweep, capsys):
    edit(rec(sweep, seed=0), lambda d: d["settings"].update(drills=5))  # another experiment's run
    edit(rec(sweep, "test-fail", 1), lambda d: d.update(status="interrupted"))  # a partial record
    assert main(["report", str(sweep)]) == 2
    err = capsys.readouterr().err
    assert (
        "seed0.json (planner settings differ from the other runs of test-line: drills = 5 " in err
    )
    assert "test-fail/b30_s0.5/seed1.json (the partial record of an interrupted run)" in err
    assert main(bench_args(sweep, "test-line,test-fail")) == 0  # bench redoes the partial one
    assert "1 corrupt record(s) found and run again: test-fail/b30_s0.5/seed1" in (
        capsys.readouterr().out
    )


def test_a_record_of_an_older_version_without_a_later_setting_is_not_foreign(sweep, capsys):
    # written before a setting existed: the record lacks it, its other settings are the sweep's
    edit(rec(sweep, seed=0), lambda d: d["settings"].pop("drills"))
    assert main(["report", str(sweep)]) == 0, capsys.readouterr().err


def test_outputs_elsewhere_leave_the_sweep_folder_untouched(sweep, tmp_path, capsys):
    def snapshot():
        return sorted(
            (p.relative_to(sweep).as_posix(), p.stat().st_mtime_ns, p.stat().st_size)
            for p in sweep.rglob("*")
        )

    before = snapshot()
    modes = {p: p.stat().st_mode for p in sweep.rglob("*")}
    for p in sorted(modes, key=lambda p: -len(p.parts)):
        p.chmod(modes[p] & ~0o222)
    sweep.chmod(sweep.stat().st_mode & ~0o222)
    try:
        assert main(["report", str(sweep), "--out", str(tmp_path / "r.md")]) == 0
        args = ["plot", str(sweep), "--figures", str(tmp_path / "figs"), "--dpi", "30"]
        assert main([*args, "--report", str(tmp_path / "p.md")]) == 0
    finally:
        sweep.chmod(sweep.stat().st_mode | 0o200)
        for p, mode in modes.items():
            p.chmod(mode)
    assert snapshot() == before
    assert (tmp_path / "figs" / "examples.png").exists() and (tmp_path / "p.md").exists()


def test_a_report_during_a_running_sweep_says_it_is_incomplete(sweep, tmp_path, capsys):
    with folder_lock(sweep):  # as an 'aippms bench' in progress holds it
        assert main(["report", str(sweep), "--out", str(tmp_path / "r.md")]) == 2
        assert f"the sweep is still running (aippms bench, process {os.getpid()})" in (
            capsys.readouterr().err
        )
        assert main(["report", str(sweep), "--out", str(tmp_path / "r.md"), "--allow-partial"]) == 0
    assert "the sweep is still running" in (tmp_path / "r.md").read_text()


@pytest.mark.parametrize("where", ["bench", "plot", "report"])
def test_binary_bytes_in_sweep_json_are_a_clear_error(sweep, capsys, where):
    (sweep / "sweep.json").write_bytes(b"\x89PNG\r\n\x1a\n\x00\xff")
    argv = bench_args(sweep, "test-line,test-fail") if where == "bench" else [where, str(sweep)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "sweep.json is not text (binary bytes at offset 0)" in err and "Traceback" not in err


@pytest.mark.parametrize("where", ["bench", "plot", "report"])
@pytest.mark.parametrize(
    "field, value", [("trials", "x"), ("budgets", None), ("methods", "test-line"), ("world", [])]
)
def test_damaged_fields_of_sweep_json_are_a_clear_error(sweep, capsys, where, field, value):
    data = json.loads((sweep / "sweep.json").read_text())
    data["spec"][field] = value
    (sweep / "sweep.json").write_text(json.dumps(data))
    argv = bench_args(sweep, "test-line,test-fail") if where == "bench" else [where, str(sweep)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert f"sweep.json is damaged: spec.{field} should be" in err and "Traceback" not in err


# ------------------------------------------------------------------------------------ bench
def test_bench_says_what_it_found_corrupt_and_redid(sweep, capsys):
    DAMAGE["stub"](rec(sweep, seed=1))
    DAMAGE["truncated"](rec(sweep, "test-fail", seed=2))
    assert record_state(sweep, next(iter(_tasks(sweep, 1)))) == "corrupt"
    assert main(bench_args(sweep, "test-line,test-fail")) == 0
    cap = capsys.readouterr()
    assert "2 record(s) in" in cap.err and "are corrupt and will be run again" in cap.err
    assert "missing keys" in cap.err and "not valid JSON" in cap.err
    assert "2 runs done" in cap.out
    assert "2 corrupt record(s) found and run again: test-line/b30_s0.5/seed1" in cap.out
    check_record(load_record_dict(rec(sweep, seed=1)))


def _tasks(out: Path, seed: int):
    spec = SweepSpec(methods=("test-line",), budgets=(30,), sigmas=(0.5,), trials=3)
    return [t for t in spec.tasks() if t.seed == seed]


def test_rerun_names_the_failed_runs_and_retry_failed(tmp_path, capsys):
    argv = bench_args(tmp_path, "test-fail", 3, "-O", "test-fail:fail_seeds=[1,2]")
    assert main(argv) == 0
    capsys.readouterr()
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "0 runs done" in out
    assert "3 already there (2 of them recorded as failed; rerun with --retry-failed" in out


def test_a_bench_where_every_run_failed_exits_non_zero(tmp_path, capsys):
    argv = bench_args(tmp_path, "test-fail", 2, "-O", "test-fail:fail_seeds=[0,1]")
    assert main(argv) == 1
    out = capsys.readouterr().out
    assert "every run of the sweep failed (2 error records)" in out
    assert "1 x RuntimeError: planned failure on seed 0" in out and "--retry-failed" in out
    assert main(argv) == 1  # still nothing to show on a plain rerun


def test_a_worker_death_is_reported(tmp_path, capsys):
    argv = bench_args(tmp_path, "test-die", 3, "-O", "test-die:die_seeds=[1]", "--workers", "2")
    assert main(argv) == 0
    cap = capsys.readouterr()
    assert "a worker process died while running" in cap.err
    assert "running them again one at a time" in cap.err
    assert "were in flight when a worker process died" in cap.out
    assert main(argv) == 0
    assert "1 of them recorded as failed; rerun with --retry-failed" in capsys.readouterr().out


def test_tables_get_the_usual_file_mode_like_the_records(clean_sweep):
    mode = stat.S_IMODE(rec(clean_sweep).stat().st_mode)
    assert mode == 0o666 & ~_umask()
    for name in ("table.csv", "table.parquet", "histories.parquet", "drills.parquet"):
        assert stat.S_IMODE((clean_sweep / name).stat().st_mode) == mode, name


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


# ------------------------------------------------------------------------- the worker pool
def _children() -> dict[int, list[int]]:
    kids: dict[int, list[int]] = {}
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            try:
                ppid = int((p / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            kids.setdefault(ppid, []).append(int(p.name))
    return kids


def _descendants(pid: int) -> list[int]:
    kids, out, todo = _children(), [], [pid]
    while todo:
        for c in kids.get(todo.pop(), []):
            out.append(c)
            todo.append(c)
    return out


def _running(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state not in ("Z", "X")  # an orphaned zombie (no reaper in a container) is dead


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL], ids=["SIGTERM", "SIGKILL"])
def test_killing_the_bench_leaves_no_process_behind(tmp_path, sig):
    out = tmp_path / "sweep"
    log = tmp_path / "log.txt"
    env = dict(os.environ, PYTHONPATH=str(TESTS))
    argv = [sys.executable, "-m", "aippms_opt", *bench_args(out, "test-slow", 4)]
    argv += ["--workers", "2", "--register", "test-slow=_sweep_planners:SlowPlanner"]
    with open(log, "w") as fh:
        proc = subprocess.Popen(argv, env=env, stdout=fh, stderr=subprocess.STDOUT)
    pool: list[int] = []
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:  # forkserver, resource tracker, 2 workers
            pool = _descendants(proc.pid)
            if len(pool) >= 4:
                break
            time.sleep(0.1)
        time.sleep(1.0)  # the workers are inside their (minute-long) runs
        pool = _descendants(proc.pid)
        assert len(pool) >= 4, log.read_text()
        proc.send_signal(sig)
        proc.wait(timeout=30)
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline and any(_running(p) for p in pool):
            time.sleep(0.1)
        left = [p for p in pool if _running(p)]
    finally:
        for p in _descendants(proc.pid) + pool:  # never leave them, even when the test fails
            if _running(p):
                os.kill(p, signal.SIGKILL)
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert left == [], f"still running after the bench died: {left}"
    if sig == signal.SIGTERM:  # SIGTERM stops the sweep as Ctrl-C does, with the same message
        assert proc.returncode == 130
        assert "aippms: interrupted; 0 of 4 runs are saved" in log.read_text()


# -------------------------------------------------------------------- worlds beyond 11 x 11
@pytest.mark.parametrize("n", [21, 31])
def test_gp_pto_reaches_the_goal_on_finer_lattices(n):
    for seed in (0, 1, 2):
        record = run_episode(RoverProblem(budget=30, sigma_s=0.5, seed=seed, n=n), "gp-pto")
        assert record.goal_reached and record.status == "completed", (n, seed)
        assert record.metrics["goal_distance"] <= 0.05


def test_the_variance_weight_is_exactly_q_at_n_11():
    from aippms_opt.planners.gp_pto import variance_weight

    for q in (1.0, 0.3, 7.0, 1 / 3):
        assert variance_weight(q, 121) == q  # bit for bit: the paper's episodes are unchanged
    assert variance_weight(1.0, 441) == pytest.approx(121 / 441)
    facts = RoverProblem(budget=30, seed=0).make_facts()
    planner = make_planner("gp-pto")
    planner.reset(facts, np.random.default_rng(0))
    term = planner.build_objective(facts, GPBelief(), ())["variance"]
    assert term.q == 1.0


def test_a_run_that_ends_off_the_goal_says_so_in_its_status():
    """Without the goal guard (which would walk the stopped rover to the goal) a run that ends
    off the goal is recorded as ``goal_missed``; with it, the walk finishes the mission."""
    record = run_episode(RoverProblem(budget=30, seed=0), "test-stop", goal_guard=False)
    assert not record.goal_reached and record.status == "goal_missed"
    check_record(record.to_dict())
    guarded = run_episode(RoverProblem(budget=30, seed=0), "test-stop")
    assert guarded.goal_reached and guarded.goal_guard
    check_record(guarded.to_dict())


@pytest.mark.parametrize("method", ["random", "mcts-dpw"])
def test_grid_planners_refuse_a_budget_below_the_lattice_path(method):
    facts = RoverProblem(budget=30, sigma_s=0.5, seed=0, n=51).make_facts()
    with pytest.raises(PlannerError, match=r"costs 69\.30 energy units at n = 51") as info:
        make_planner(method).reset(facts, np.random.default_rng(0))
    assert "14.14" not in str(info.value)
    with pytest.raises(PlannerError, match="cannot run on the worlds of this sweep"):
        SweepSpec(methods=(method,), budgets=(30,), sigmas=(0.5,), trials=1,
                  world={"n": 51}).check_planners()  # fmt: skip
    make_planner(method).reset(  # the cheapest path is affordable: accepted
        RoverProblem(budget=69.3, seed=0, n=51).make_facts(), np.random.default_rng(0)
    )


def test_aippms_run_refuses_an_unreachable_grid_world(tmp_path, capsys):
    argv = ["run", "--method", "random", "--n", "51", "--budget", "30", "--out", str(tmp_path)]
    assert main(argv) == 2
    assert "out of reach for a grid planner" in capsys.readouterr().err
    assert not (tmp_path / "episode.json").exists()


def test_long_episodes_show_progress_and_an_interrupt_keeps_a_partial_record(
    tmp_path, capsys, monkeypatch
):
    run_episode(RoverProblem(budget=30, seed=0), "random", progress=True, evaluate=False)
    bar = capsys.readouterr().err
    assert "energy" in bar and "/30 energy" in bar and "step " in bar

    from aippms_opt.planners.random_walk import RandomPlanner

    calls = {"n": 0}
    plan = RandomPlanner.plan

    def interrupted(self, state, belief):
        calls["n"] += 1
        if calls["n"] > 5:
            raise KeyboardInterrupt
        return plan(self, state, belief)

    monkeypatch.setattr(RandomPlanner, "plan", interrupted)
    with pytest.raises(EpisodeInterrupted) as info:
        run_episode(RoverProblem(budget=30, seed=0), "random")
    assert info.value.record.status == "interrupted" and len(info.value.record.observations) == 5
    calls["n"] = 0
    argv = ["run", "--method", "random", "--budget", "30", "--out", str(tmp_path), "--no-plot"]
    assert main(argv) == 130
    assert "interrupted after 5 steps; the partial record (status 'interrupted')" in (
        capsys.readouterr().err
    )
    data = load_record_dict(tmp_path / "episode.json")  # a whole, valid record ...
    assert data["status"] == "interrupted" and len(data["trajectory"]) == 6  # ... marked partial


# ----------------------------------------------------------------------- the belief and APIs
def test_two_exact_readings_of_different_values_warn_and_the_posterior_stays_sound():
    x = np.array([0.3, 0.6])
    belief = GPBelief()
    belief.add(x, 0.2, 1e-9)
    with pytest.warns(InconsistentReadingsWarning, match=r"same point \(0\.3, 0\.6\)"):
        belief.add(x, 0.9, 1e-9)
    mean, var = belief.predict(x[None, :])
    # oracle: two readings y_i = f + e_i, e_i ~ N(0, v + jitter), prior f ~ N(0, 1)
    v = np.array([1e-9, 1e-9]) + belief.jitter_used
    precision = 1.0 + np.sum(1 / v)
    assert var[0] == pytest.approx(1 / precision, rel=1e-3) and var[0] > 0
    assert mean[0] == pytest.approx(np.sum(np.array([0.2, 0.9]) / v) / precision, rel=1e-6)
    with warnings.catch_warnings():  # consistent readings (spectrometer noise) do not warn
        warnings.simplefilter("error")
        GPBelief().add_many([x, x], [0.2, 0.9], 0.25)
        GPBelief().add_many([x, x], [0.5, 0.5], 1e-9)


def test_optimize_names_the_nan_and_its_index():
    from aippms_opt.optim import SingleIntegrator, optimize
    from aippms_opt.optim.objectives import GoalTerm

    dyn, goal = SingleIntegrator(h=1.0, max_speed=0.1), GoalTerm([1.0, 1.0])
    with pytest.raises(ProblemError, match=r"x0\[1\] is nan"):
        optimize(dyn, goal, np.array([0.0, math.nan]), np.zeros((3, 2)))
    u = np.zeros((3, 2))
    u[2, 0] = math.inf
    with pytest.raises(ProblemError, match=r"u\[2, 0\] is inf"):
        optimize(dyn, goal, np.zeros(2), u)
    with pytest.raises(ProblemError, match="Q_f must be a finite scalar .* got nan"):
        GoalTerm([1.0, 1.0], Q_f=math.nan)
    with pytest.raises(ProblemError, match=r"Q_f must be finite; entry \[0, 1\] is nan"):
        GoalTerm([1.0, 1.0], Q_f=np.array([[1.0, math.nan], [math.nan, 1.0]]))


def test_select_drills_with_a_budget_below_one_step_is_an_error():
    from aippms_opt.sensing import DrillProblem, select_drills

    rng = np.random.default_rng(0)
    problem = DrillProblem(
        points=rng.random((5, 2)),
        query=rng.random((4, 2)),
        noise_var=0.25,
        budget=0.5,
        shorten=True,
    )
    with pytest.raises(ProblemError, match="budget 0.5 is below one step"):
        select_drills(problem)
