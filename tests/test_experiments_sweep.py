"""The benchmark sweep: end to end, resume, failures, parallel and Dask executions agree."""

from __future__ import annotations

import json
import sys

import numpy as np
import pandas as pd
import pytest

from aippms_opt.errors import AippmsError, PlannerError, ProblemError
from aippms_opt.experiments import (
    RUN_COLUMNS,
    TIMING_COLUMNS,
    DaskNotAvailableError,
    SweepFolderError,
    SweepSpec,
    build_tables,
    record_path,
    run_sweep,
)
from aippms_opt.experiments.sweep import WORKER_DIED
from aippms_opt.planners import available_planners, register_planner
from aippms_opt.problems import RoverProblem
from aippms_opt.record import EpisodeRecord
from aippms_opt.simulate import run_episode

pytestmark = pytest.mark.usefixtures("sweep_planners")


OTHER = "random" if "random" in available_planners() else "test-fail"


def tiny(methods=("test-line", OTHER), trials=2, **kw) -> SweepSpec:
    return SweepSpec(methods=methods, budgets=(30,), sigmas=(0.5,), trials=trials, **kw)


def comparable(df: pd.DataFrame) -> pd.DataFrame:
    return df.drop(columns=list(TIMING_COLUMNS)).reset_index(drop=True)


def run(spec, out, **kw):
    return run_sweep(spec, out, progress=False, **kw)


# ----------------------------------------------------------------------------------- end to end
def test_tiny_sweep_end_to_end(tmp_path):
    spec = tiny()
    summary = run(spec, tmp_path)
    assert (summary.total, summary.ran, summary.skipped, summary.failed) == (4, 4, 0, [])
    for task in spec.tasks():
        path = tmp_path / "records" / task.method / "b30_s0.5" / f"seed{task.seed}.json"
        assert record_path(tmp_path, task) == path and path.exists()
    runs = pd.read_csv(tmp_path / "table.csv")
    assert list(runs.columns) == list(RUN_COLUMNS)
    assert list(zip(runs["method"], runs["seed"], strict=True)) == [
        ("test-line", 0),
        ("test-line", 1),
        (OTHER, 0),
        (OTHER, 1),
    ]
    parquet = pd.read_parquet(tmp_path / "table.parquet")
    pd.testing.assert_frame_equal(comparable(parquet), comparable(build_tables(tmp_path).runs))
    # oracle: the same episode run directly, outside the sweep machinery
    for row in runs.itertuples():
        rec = run_episode(RoverProblem(budget=30, sigma_s=0.5, seed=row.seed), row.method)
        m = rec.metrics
        assert row.final_trace == pytest.approx(m["final_trace"], rel=1e-12)
        assert row.final_rmse == pytest.approx(m["final_rmse"], rel=1e-12)
        assert row.variance_reduction == pytest.approx(m["variance_reduction"], rel=1e-12)
        assert row.n_drills == m["n_drills"] and row.n_plans == len(rec.plan_times)
        assert bool(row.goal_reached) == rec.goal_reached
    # the long tables line up with the records
    tables = build_tables(tmp_path)
    rec = EpisodeRecord.load(tmp_path / runs["record"][0])
    h = tables.histories.query("method == 'test-line' and seed == 0")
    np.testing.assert_array_equal(h["trace"], rec.metrics["trace"])
    np.testing.assert_array_equal(h["spent"], np.arange(31.0))
    d = tables.drills.query("method == 'test-line' and seed == 0")
    assert list(d["index"]) == rec.drills
    manifest = json.loads((tmp_path / "sweep.json").read_text())
    assert manifest["spec"]["methods"] == ["test-line", OTHER]
    assert manifest["sessions"][-1]["ran"] == 4


def test_rerun_skips_finished_runs(tmp_path):
    run(tiny(), tmp_path)
    first = (tmp_path / "records/test-line/b30_s0.5/seed0.json").stat().st_mtime_ns
    summary = run(tiny(), tmp_path)
    assert (summary.ran, summary.skipped) == (0, 4)
    assert (tmp_path / "records/test-line/b30_s0.5/seed0.json").stat().st_mtime_ns == first


def test_extending_a_sweep_keeps_what_is_done(tmp_path):
    run(tiny(methods=("test-line",)), tmp_path)
    summary = run(tiny(methods=("test-line", OTHER), trials=3), tmp_path)
    assert (summary.skipped, summary.ran) == (2, 4)
    assert len(build_tables(tmp_path).runs) == 6


# ------------------------------------------------------------------------------------- resume
class Interrupt:
    """``on_result`` hook that presses Ctrl-C after ``after`` records are written."""

    def __init__(self, after: int) -> None:
        self.after, self.seen = after, 0

    def __call__(self, task, record) -> None:
        self.seen += 1
        if self.seen >= self.after:
            raise KeyboardInterrupt


@pytest.mark.parametrize("workers", [1, 2])
def test_resume_after_interrupt_gives_the_uninterrupted_table(tmp_path, workers):
    spec = tiny(trials=3)
    run(spec, tmp_path / "whole")
    with pytest.raises(KeyboardInterrupt):
        run(spec, tmp_path / "cut", workers=workers, on_result=Interrupt(2))
    cut = tmp_path / "cut"
    assert 2 <= len(list(cut.glob("records/*/*/*.json"))) < 6
    assert not list(cut.rglob("*.tmp")), "no half-written file may survive"
    partial = pd.read_csv(cut / "table.csv")  # the tables of what is done are written
    assert len(partial) == len(list(cut.glob("records/*/*/*.json")))
    summary = run(spec, cut)
    assert summary.ran + summary.skipped == 6 and summary.ran >= 1
    pd.testing.assert_frame_equal(
        comparable(pd.read_csv(cut / "table.csv")),
        comparable(pd.read_csv(tmp_path / "whole" / "table.csv")),
    )


def test_half_written_and_corrupt_files_are_not_finished_runs(tmp_path):
    spec = tiny()
    run(spec, tmp_path)
    rec = tmp_path / "records/test-line/b30_s0.5/seed1.json"
    rec.write_text('{"method": "test-line", "case": ')  # a truncated record
    (rec.parent / ".seed0.json.abc.tmp").write_text("{")  # a leftover temporary file
    summary = run(spec, tmp_path)
    assert summary.ran == 1
    assert EpisodeRecord.load(rec).method == "test-line"
    assert len(build_tables(tmp_path).runs) == 4


# ----------------------------------------------------------------------------------- failures
def test_a_failing_run_is_recorded_and_the_sweep_goes_on(tmp_path):
    spec = tiny(
        methods=("test-line", "test-fail"), trials=3, options={"test-fail": {"fail_seeds": [1]}}
    )
    summary = run(spec, tmp_path)
    assert summary.failed == ["test-fail/b30_s0.5/seed1"] and summary.ran == 6
    rec = EpisodeRecord.load(tmp_path / "records/test-fail/b30_s0.5/seed1.json")
    assert rec.status == "error"
    assert rec.error.startswith("RuntimeError: planned failure on seed 1")
    assert "Traceback" in rec.error and "_sweep_planners.py" in rec.error
    runs = build_tables(tmp_path).runs
    bad = runs[runs["status"] == "error"]
    assert list(bad["seed"]) == [1]
    assert bad["error"].iloc[0] == "RuntimeError: planned failure on seed 1"
    assert bad[["final_trace", "final_rmse", "variance_reduction"]].isna().all(axis=None)
    assert (runs["status"] != "error").sum() == 5
    # a rerun keeps the error record; --retry-failed runs it again
    assert run(spec, tmp_path).ran == 0
    again = run(spec, tmp_path, retry_failed=True)
    assert again.ran == 1 and again.failed == ["test-fail/b30_s0.5/seed1"]


def test_a_worker_that_dies_is_recorded_and_the_others_finish(tmp_path):
    spec = tiny(methods=("test-die",), trials=3, options={"test-die": {"die_seeds": [1]}})
    summary = run(spec, tmp_path, workers=2)
    assert summary.failed == ["test-die/b30_s0.5/seed1"] and summary.ran == 3
    rec = EpisodeRecord.load(tmp_path / "records/test-die/b30_s0.5/seed1.json")
    assert rec.status == "error" and rec.error == WORKER_DIED
    runs = build_tables(tmp_path).runs
    assert list(runs["status"]) == ["completed", "error", "completed"]


# ------------------------------------------------------------------------- parallel and Dask
def test_serial_and_process_pool_give_identical_rows(tmp_path):
    spec = tiny(trials=3)
    run(spec, tmp_path / "serial")
    run(spec, tmp_path / "pool", workers=2)
    a = pd.read_parquet(tmp_path / "serial" / "table.parquet")
    b = pd.read_parquet(tmp_path / "pool" / "table.parquet")
    pd.testing.assert_frame_equal(comparable(a), comparable(b))
    ha = build_tables(tmp_path / "serial").histories
    hb = build_tables(tmp_path / "pool").histories
    pd.testing.assert_frame_equal(ha, hb)


def test_dask_local_cluster_gives_identical_rows(tmp_path):
    distributed = pytest.importorskip("distributed")
    spec = tiny()
    run(spec, tmp_path / "serial")
    with distributed.LocalCluster(
        processes=False,
        n_workers=1,
        threads_per_worker=1,
        host="127.0.0.1",
        protocol="tcp",
        dashboard_address=None,
    ) as cluster:
        summary = run(spec, tmp_path / "dask", scheduler=cluster.scheduler_address)
    assert summary.ran == 4
    pd.testing.assert_frame_equal(
        comparable(pd.read_csv(tmp_path / "dask" / "table.csv")),
        comparable(pd.read_csv(tmp_path / "serial" / "table.csv")),
    )
    session = json.loads((tmp_path / "dask" / "sweep.json").read_text())["sessions"][-1]
    assert session["scheduler"].startswith("tcp://127.0.0.1")


def test_scheduler_without_dask_says_how_to_install(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "dask.distributed", None)
    with pytest.raises(DaskNotAvailableError, match=r'pip install "aippms_opt\[dask\]"'):
        run(tiny(), tmp_path, scheduler="tcp://127.0.0.1:8786")
    assert not (tmp_path / "sweep.json").exists()


def test_unreachable_scheduler_is_a_clear_error(tmp_path):
    pytest.importorskip("distributed")
    from aippms_opt.experiments.sweep import _connect

    with pytest.raises(AippmsError, match="could not connect to the Dask scheduler"):
        _connect("tcp://127.0.0.1:9", timeout=0.5)


# ------------------------------------------------------------------- validation and the folder
@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"methods": ()}, PlannerError, "at least one method"),
        ({"methods": ("test-line", "test-line")}, PlannerError, "duplicates"),
        ({"methods": ("Bad Name",)}, PlannerError, "record folder"),
        ({"budgets": (30, -1)}, ProblemError, "budgets must be > 0"),
        ({"budgets": (30, 30)}, ProblemError, "duplicates"),
        ({"budgets": ()}, ProblemError, "must not be empty"),
        ({"sigmas": (float("nan"),)}, ProblemError, "finite"),
        ({"trials": 0}, ProblemError, "trials must be an integer >= 1"),
        ({"options": {"random": {}}}, PlannerError, "not in the sweep"),
        ({"world": {"seed": 3}}, ProblemError, "may not set"),
        ({"world": {"bogus": 1}}, ProblemError, "bogus"),
        ({"budgets": (5,)}, ProblemError, "too small"),
        ({"options": {"test-line": {"drills": object()}}}, AippmsError, "plain JSON"),
    ],
)
def test_spec_validation(kwargs, error, match):
    base = {"methods": ("test-line",), "budgets": (30,), "sigmas": (0.5,), "trials": 1}
    with pytest.raises(error, match=match):
        SweepSpec(**{**base, **kwargs})


def test_unknown_method_and_bad_settings_fail_before_any_run(tmp_path):
    with pytest.raises(PlannerError, match="unknown method 'nope'"):
        run(tiny(methods=("nope",)), tmp_path / "a")
    with pytest.raises(PlannerError, match="drills"):
        run(tiny(methods=("test-line",), options={"test-line": {"drills": -1}}), tmp_path / "b")
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_planner_defined_in_main_is_refused(tmp_path):
    register_planner("test-main", "__main__:Foo")
    with pytest.raises(PlannerError, match="cannot import"):
        run(tiny(methods=("test-main",)), tmp_path)


def test_planners_with_unimportable_modules_are_refused(tmp_path):
    register_planner("test-missing", "no_such_module_xyz:Planner")
    with pytest.raises(PlannerError, match="does not import"):
        run(tiny(methods=("test-missing",)), tmp_path)


def test_other_options_in_the_same_folder_are_refused(tmp_path):
    run(tiny(methods=("test-line",), options={"test-line": {"drills": 1}}), tmp_path)
    with pytest.raises(SweepFolderError, match="new --out folder"):
        run(tiny(methods=("test-line",), options={"test-line": {"drills": 2}}), tmp_path)
    with pytest.raises(SweepFolderError, match="world settings"):
        run(
            tiny(methods=("test-line",), options={"test-line": {"drills": 1}}, world={"n": 21}),
            tmp_path,
        )


def test_foreign_records_are_detected(tmp_path):
    spec = tiny(methods=("test-line",))
    run(spec, tmp_path)
    a = tmp_path / "records/test-line/b30_s0.5/seed0.json"
    b = tmp_path / "records/test-line/b30_s0.5/seed1.json"
    a.write_text(b.read_text())  # seed 1's record under seed 0's name
    with pytest.raises(SweepFolderError, match="edited by hand"):
        run(spec, tmp_path)
    (tmp_path / "sweep.json").unlink()
    with pytest.raises(SweepFolderError, match="not made by 'aippms bench'"):
        run(spec, tmp_path)


def test_bad_workers_and_missing_folder(tmp_path):
    with pytest.raises(AippmsError, match="workers"):
        run(tiny(), tmp_path, workers=0)
    with pytest.raises(SweepFolderError, match="no records/ folder"):
        build_tables(tmp_path / "nothing")


def test_world_overrides_reach_the_runs(tmp_path):
    run(tiny(methods=("test-line",), trials=1, world={"n": 6, "map_family": "gp"}), tmp_path)
    rec = EpisodeRecord.load(tmp_path / "records/test-line/b30_s0.5/seed0.json")
    assert rec.true_map.shape == (6, 6) and rec.case["map_family"] == "gp"
