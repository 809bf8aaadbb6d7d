"""Contracts of the world, baselines and experiment/CLI layer.

Each test guards one defect (named in its docstring): drill motion, drill-fraction errors, CLI
messages for bad input, sweep resume, locking and a breaking pool; and the episode JSON is checked
against the world it came from.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np
import pytest

from aippms_opt.cli import main
from aippms_opt.errors import PlannerError
from aippms_opt.experiments import SweepSpec, run_sweep
from aippms_opt.planners import Plan, Planner, Step
from aippms_opt.planners.ergodic import ErgodicGPSettings, ErgodicSettings
from aippms_opt.planners.grid_common import build_settings
from aippms_opt.problems import RoverProblem
from aippms_opt.simulate import run_episode


def _one_error_line(err: str) -> str:
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("aippms: error:") and "Traceback" not in err
    return lines[0]


# ------------------------------------------------------------------------ the episode JSON
def test_episode_json_matches_the_world_it_came_from(tmp_path, capsys):
    """The contract of docs/method.md §2 / record.py, checked on a real ``aippms run`` file.

    ``true_map[i][j]`` is the value at (x = i/(n-1), y = j/(n-1)): every drill reading (exact)
    equals the map at its nearest lattice cell, read with that orientation, and equals the
    world's own true value there.
    """
    out = tmp_path / "rev"
    # Random drills often; seed 3 at b = 60 drills several times at distinct off-diagonal cells
    argv = ["run", "--method", "random", "--budget", "60", "--sigma", "0.5", "--seed", "3"]
    assert main([*argv, "--out", str(out), "--no-plot"]) == 0
    capsys.readouterr()
    d = json.loads((out / "episode.json").read_text())
    for key in ("method", "case", "true_map", "observations", "trajectory", "drills"):
        assert key in d
    assert d["method"] == "random"
    assert (d["case"]["budget"], d["case"]["sigma_s"], d["case"]["seed"]) == (60.0, 0.5, 3)
    tm = np.array(d["true_map"])
    assert tm.shape == (11, 11)
    np.testing.assert_array_equal(tm, RoverProblem(budget=60, sigma_s=0.5, seed=3).make_map())
    obs, traj = d["observations"], np.array(d["trajectory"])
    assert len(traj) == len(obs) + 1
    for o in obs:
        assert set(o) == {"x", "value", "noise_var", "sensor", "budget_spent"}
    drills = [k for k, o in enumerate(obs, 1) if o["sensor"] == "drill"]
    assert drills and d["drills"] == drills
    off_diagonal = 0
    for k in drills:
        x = np.array(obs[k - 1]["x"])
        np.testing.assert_array_equal(x, traj[k])
        i, j = (int(v) for v in np.floor(x * 10 + 0.5))
        assert obs[k - 1]["value"] == tm[i][j] and obs[k - 1]["noise_var"] == 1e-9
        off_diagonal += tm[i][j] != tm[j][i]
    assert off_diagonal >= 1, "pick a seed whose drills can tell x from y"
    spent = [o["budget_spent"] for o in obs]
    assert spent[-1] <= 60 + 1e-9 and np.all(np.diff(spent) > 0)
    m = d["metrics"]
    assert len(m["trace"]) == len(m["rmse"]) == len(m["ei"]) == 61
    assert m["trace"][0] == pytest.approx(10201.0)
    assert m["variance_reduction"] == pytest.approx((max(m["trace"]) - min(m["trace"])) / 10201)


# --------------------------------------------------------------- simulate: the speed rule
class _Mover(Planner):
    """One step from the start: moves ``dist`` towards the goal with ``sensor`` at ``cost``."""

    name = "mover-test"

    def __init__(self, dist: float, sensor: str, cost: float) -> None:
        self.dist, self.sensor, self.cost = dist, sensor, cost

    def reset(self, facts, rng):
        self.facts, self.done = facts, False

    def plan(self, state, belief):
        if self.done:
            return Plan(())
        self.done = True
        d = self.facts.goal - state.position
        target = state.position + d / np.linalg.norm(d) * self.dist
        return Plan((Step(target, self.sensor, self.cost),))


@pytest.mark.parametrize(("dist", "cost"), [(0.3, 4.0), (0.15, 4.0), (0.05, 3.0)])
def test_a_drill_buys_no_extra_motion(dist, cost):
    """Bug in simulate.py: the drill's 3 units were counted as motion energy, so a continuous
    planner could move 0.4 in one drill step (and a grid drill, which must stay put, 0.3)."""
    with pytest.raises(PlannerError, match="speed limit"):
        run_episode(RoverProblem(budget=30, seed=0), _Mover(dist, "drill", cost), evaluate=False)


def test_legal_drill_and_spectrometer_steps_still_pass():
    """(The mover stops after its one step: the goal guard, which would walk it to the goal, is
    off so that the one step is all the episode holds.)"""
    world = RoverProblem(budget=30, seed=0)
    for sensor, cost in (("drill", 4.0), ("spectrometer", 1.0)):
        rec = run_episode(world, _Mover(0.1, sensor, cost), goal_guard=False)
        assert len(rec.observations) == 1 and rec.observations[0].sensor == sensor
    rec = run_episode(world, _Mover(0.0, "drill", 3.0), goal_guard=False)
    assert rec.n_drills == 1


# ------------------------------------------------------------------- settings validation
@pytest.mark.parametrize("cls", [ErgodicSettings, ErgodicGPSettings])
def test_non_sequence_drill_fractions_are_a_planner_error(cls):
    """Bug in ergodic.py: ``drill_fractions=5`` raised a bare TypeError (a CLI traceback)."""
    with pytest.raises(PlannerError, match="drill_fractions"):
        cls(drill_fractions=5)


def test_build_settings_turns_type_errors_into_planner_errors():
    """Bug in grid_common.build_settings: a settings class that chokes on a value's type."""

    @dataclass(frozen=True)
    class Fussy:
        items: tuple = ()

        def __post_init__(self) -> None:
            object.__setattr__(self, "items", tuple(self.items))

    with pytest.raises(PlannerError, match="Fussy"):
        build_settings(Fussy, None, {"items": 3})
    assert build_settings(Fussy, None, {"items": [1, 2]}).items == (1, 2)


def test_cli_bad_drill_fractions_is_a_message(tmp_path, capsys):
    argv = ["run", "--method", "ergodic", "-O", "drill_fractions=5", "--budget", "30"]
    assert main([*argv, "--out", str(tmp_path / "o"), "--no-plot"]) == 2
    assert "drill_fractions" in _one_error_line(capsys.readouterr().err)


# -------------------------------------------------------------------- CLI: output folders
def test_unwritable_run_out_fails_before_the_episode(tmp_path, capsys, monkeypatch):
    """Bug in cli.py: an --out under a file gave a NotADirectoryError traceback, after the run."""
    import aippms_opt.simulate as simulate

    def no_run(*args, **kwargs):
        raise AssertionError("the episode ran before the output folder was checked")

    monkeypatch.setattr(simulate, "run_episode", no_run)
    (tmp_path / "file").write_text("x")
    argv = ["run", "--method", "random", "--budget", "30", "--no-plot"]
    assert main([*argv, "--out", str(tmp_path / "file" / "sub")]) == 2
    assert "file" in _one_error_line(capsys.readouterr().err)


def test_unwritable_bench_out_is_a_message(tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    argv = ["bench", "--methods", "random", "--budgets", "30", "--sigmas", "0.5", "--trials", "1"]
    assert main([*argv, "--out", str(tmp_path / "file" / "sub"), "--no-progress"]) == 2
    _one_error_line(capsys.readouterr().err)


def test_bad_run_arguments_do_not_create_the_out_folder(tmp_path, capsys):
    out = tmp_path / "never"
    for bad in (["--budget", "-5"], ["--method", "nope"], ["-O", "bogus=1"]):
        argv = ["run", "--method", "random", "--budget", "30", *bad, "--out", str(out)]
        assert main([*argv, "--no-plot"]) == 2
        _one_error_line(capsys.readouterr().err)
    assert not out.exists()


def test_goal_guard_is_reported_on_stderr(tmp_path, capsys, sweep_planners):
    """A planner that stops at the start would miss the goal: the episode loop's goal guard walks
    the rover there, and ``aippms run`` says so on stderr (the record keeps where it stepped in).
    Without the guard the same run ends ``goal_missed`` (tests/test_reliability.py)."""
    argv = ["run", "--method", "test-stop", "--budget", "14", "--out", str(tmp_path), "--no-plot"]
    assert main(argv) == 0
    err = capsys.readouterr().err
    assert "goal guard walked the rover" in err and "step 0, stopped" in err
    assert len(err.strip().splitlines()) == 1
    record = json.loads((tmp_path / "episode.json").read_text())
    assert record["goal_reached"] is True and record["goal_guard"] == [
        {"step": 0, "action": "stopped"}
    ]


def test_reached_goal_gives_no_warning(tmp_path, capsys):
    argv = ["run", "--method", "random", "--budget", "30", "--out", str(tmp_path), "--no-plot"]
    assert main(argv) == 0
    assert capsys.readouterr().err == ""


# ---------------------------------------------------------------------------- the sweep
def test_sweep_with_tuple_settings_resumes(tmp_path, sweep_planners):
    """Bug in store.py: tuples in world settings or planner options came back from sweep.json
    as lists, so the rerun of the *same* command was refused as "other settings"."""
    common = {"budgets": (30,), "sigmas": (0.5,), "world": {"goal": (1.0, 1.0)}}
    opts = {"test-fail": {"fail_seeds": (7,)}}
    first = SweepSpec(methods=("test-fail",), trials=1, options=opts, **common)
    run_sweep(first, tmp_path, progress=False)
    again = SweepSpec(methods=("test-fail",), trials=2, options=opts, **common)
    summary = run_sweep(again, tmp_path, progress=False)
    assert (summary.skipped, summary.ran, summary.failed) == (1, 1, [])


def test_world_a_planner_cannot_run_on_fails_before_any_run(tmp_path, capsys):
    """Bug in spec.check_planners: grid planners on an n = 5 lattice failed in every run (exit
    0, one error record per run) instead of once, before the sweep."""
    spec = SweepSpec(methods=("random",), budgets=(30,), sigmas=(0.5,), trials=2, world={"n": 5})
    with pytest.raises(PlannerError, match="lattice spacing"):
        run_sweep(spec, tmp_path / "s", progress=False)
    assert not (tmp_path / "s").exists()
    argv = ["bench", "--methods", "random", "--budgets", "30", "--sigmas", "0.5", "--trials", "1"]
    assert main([*argv, "--n", "5", "--out", str(tmp_path / "c"), "--no-progress"]) == 2
    assert "lattice spacing" in _one_error_line(capsys.readouterr().err)


def test_a_second_sweep_in_a_busy_folder_is_refused(tmp_path, sweep_planners):
    """Bug in sweep.py/store.py: two sweeps in one folder ran the same tasks twice and raced on
    sweep.json (read, append a session, rewrite). Now the folder is locked while a sweep runs."""
    from aippms_opt.experiments import SweepFolderError
    from aippms_opt.experiments.store import folder_lock

    spec = SweepSpec(methods=("test-line",), budgets=(30,), sigmas=(0.5,), trials=1)
    with folder_lock(tmp_path):  # another sweep holds the folder
        with pytest.raises(SweepFolderError, match="another 'aippms bench'"):
            run_sweep(spec, tmp_path, progress=False)
        assert not (tmp_path / "records").exists()
    summary = run_sweep(spec, tmp_path, progress=False)  # free again once the holder is done
    assert summary.ran == 1
    manifest = json.loads((tmp_path / "sweep.json").read_text())
    assert len(manifest["sessions"]) == 1


class _RacyPool:
    """A stand-in for ProcessPoolExecutor that reproduces a race of the real one.

    In the first pool, run 1 finishes, the worker of run 2 dies, and the executor notices before
    wait() reports run 2: the next submit() raises BrokenProcessPool. Later pools run normally.
    """

    pools = 0

    def __init__(self, *args, **kwargs) -> None:
        from concurrent.futures import Future

        self._future = Future
        self.index, self.calls, self.pending = _RacyPool.pools, 0, None
        _RacyPool.pools += 1

    def submit(self, fn, task):
        from concurrent.futures.process import BrokenProcessPool

        self.calls += 1
        fut = self._future()
        if self.index == 0 and self.calls == 2:
            self.pending = fut  # this worker is dying
            return fut
        if self.index == 0 and self.calls == 3:
            raise BrokenProcessPool("a child process terminated abruptly")
        fut.set_result(fn(task))
        return fut

    def shutdown(self, wait=True, cancel_futures=False):
        from concurrent.futures.process import BrokenProcessPool

        if self.pending is not None and not self.pending.done():
            self.pending.set_exception(BrokenProcessPool("a child process terminated abruptly"))


def test_a_pool_that_breaks_between_two_submits_does_not_stop_the_sweep(
    tmp_path, sweep_planners, monkeypatch
):
    """Bug in sweep._run_processes: a worker dying while another run finished made the next
    ``pool.submit`` raise BrokenProcessPool, which aborted the whole sweep (seen as a flaky
    test_a_worker_that_dies_is_recorded_and_the_others_finish)."""
    import aippms_opt.experiments.sweep as sweep_mod

    monkeypatch.setattr(sweep_mod, "ProcessPoolExecutor", _RacyPool)
    _RacyPool.pools = 0
    spec = SweepSpec(methods=("test-line",), budgets=(30,), sigmas=(0.5,), trials=4)
    summary = run_sweep(spec, tmp_path, workers=2, progress=False)
    assert (summary.ran, summary.failed) == (4, [])
    states = [json.loads(p.read_text())["status"] for p in sorted(tmp_path.glob("records/*/*/*"))]
    assert states == ["completed"] * 4
    # the run whose worker died was retried on a fresh pool, not lost or recorded as failed
    assert _RacyPool.pools >= 2
