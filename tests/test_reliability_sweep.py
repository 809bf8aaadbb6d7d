"""Reliability of sweeps and commands: what a sweep ran on, runs that crash their process, files a
command did not write, and every misuse a one-line error.

Each test reproduces a way a sweep or a command can go wrong (two maps mixed in one table, a
sweep killed by one run, a project file overwritten, a traceback) and checks that it does not.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from aippms_opt.cli import main
from aippms_opt.experiments.store import load_manifest

TESTS = Path(__file__).parent
ROOT = TESTS.parent
sys.path.insert(0, str(TESTS))  # worker processes inherit sys.path
import _sweep_planners  # noqa: E402


@pytest.fixture(autouse=True)
def _test_planners(monkeypatch):
    import aippms_opt.planners as planners

    monkeypatch.setattr(planners, "PLANNERS", dict(planners.PLANNERS))
    _sweep_planners.register()


def bench(out: Path, *extra: str, methods: str = "test-line", trials: str = "2") -> list[str]:
    return _sweep_planners.bench_argv(out, methods, None if "--seeds" in extra else trials, *extra)


def one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert err.startswith("aippms: error: ") and "Traceback" not in err, err
    return err


@pytest.fixture
def field_file(tmp_path) -> Path:
    path = tmp_path / "map.npy"
    xx, yy = np.meshgrid(np.linspace(0, 1, 12), np.linspace(0, 1, 9), indexing="ij")
    np.save(path, 0.5 * xx + 0.3 * yy)
    return path


# ----------------------------------------------------------------------- what a sweep ran on
def test_a_field_that_changes_between_sessions_is_refused(tmp_path, field_file, capsys):
    out = tmp_path / "sweep"
    assert main(bench(out, "--field", str(field_file))) == 0
    pinned = load_manifest(out)["inputs"]
    assert pinned["field"]["sha256"] and pinned["field"]["path"] == str(field_file.resolve())
    assert pinned["code_version"] and load_manifest(out)["sessions"][0]["code_version"]
    capsys.readouterr()
    np.save(field_file, np.load(field_file) * 50)  # the same path, another map
    assert main(bench(out, "--field", str(field_file), trials="3")) == 2
    err = one_line_error(capsys)
    assert "has changed since the runs" in err and "new --out folder" in err
    assert not (out / "records" / "test-line" / "b30_s0.5" / "seed2.json").exists()


def test_report_and_plot_of_a_field_sweep_without_goal(tmp_path, field_file, capsys):
    out = tmp_path / "sweep"
    assert main(bench(out, "--field", str(field_file))) == 0
    assert main(["report", str(out)]) == 0
    assert main(["plot", str(out), "--dpi", "30"]) == 0
    assert "foreign" not in capsys.readouterr().err


# -------------------------------------------------------------------- in-process runs contained
@pytest.mark.parametrize("workers", ["1", "2"])
def test_a_run_that_kills_its_process_is_contained_with_one_worker_too(tmp_path, capsys, workers):
    # seed 2 is the last run: with two workers it used to run in the sweep's own process
    out = tmp_path / "sweep"
    argv = bench(out, "-O", "test-die:die_seeds=[2]", "--workers", workers, methods="test-die")
    assert main([*argv[:-2], "--trials", "3", *argv[-2:]]) == 0
    failed = json.loads((out / "records" / "test-die" / "b30_s0.5" / "seed2.json").read_text())
    assert failed["status"] == "error" and failed["error"].startswith("WorkerDied")
    done = json.loads((out / "records" / "test-die" / "b30_s0.5" / "seed1.json").read_text())
    assert done["status"] == "completed"
    assert "(1 failed)" in capsys.readouterr().out


def test_a_metric_that_overflows_is_an_error_record_not_rewritten_forever(tmp_path, capsys):
    path = tmp_path / "huge.npy"
    np.save(path, np.full((6, 6), 1e300) * np.arange(1, 7)[:, None])
    out = tmp_path / "sweep"
    assert main(bench(out, "--field", str(path), trials="1")) == 1  # every run failed
    data = json.loads((out / "records" / "test-line" / "b30_s0.5" / "seed0.json").read_text())
    assert data["status"] == "error" and data["error"].startswith("InvalidRecord")
    capsys.readouterr()
    assert main(bench(out, "--field", str(path), trials="1")) == 1
    text = capsys.readouterr().out
    assert "0 runs done" in text and "corrupt" not in text


def test_aippms_run_with_an_overflowing_metric_exits_2_with_an_error_record(tmp_path, capsys):
    path = tmp_path / "huge.npy"
    np.save(path, np.full((6, 6), 1e300) * np.arange(1, 7)[:, None])
    out = tmp_path / "run"
    argv = ["run", "--method", "test-line", "--field", str(path), "--budget", "30", "--out"]
    assert main([*argv, str(out), "--no-plot"]) == 2
    assert "fails the record checks" in one_line_error(capsys)
    assert json.loads((out / "episode.json").read_text())["status"] == "error"


# ------------------------------------------------------------------------- damaged sweep.json
@pytest.mark.parametrize(
    "field, value", [("sessions", "oops"), ("sessions", [1, 2]), ("targets", ["x"])]
)
def test_damaged_sessions_or_targets_in_sweep_json_are_one_line(tmp_path, capsys, field, value):
    out = tmp_path / "sweep"
    assert main(bench(out)) == 0
    manifest = json.loads((out / "sweep.json").read_text())
    manifest[field] = value
    (out / "sweep.json").write_text(json.dumps(manifest))
    capsys.readouterr()
    for argv in (bench(out), ["report", str(out)]):
        assert main(argv) == 2
        assert f"is damaged: {field} should" in one_line_error(capsys)


def test_stale_temporary_files_of_a_killed_writer_are_removed(tmp_path):
    out = tmp_path / "sweep"
    assert main(bench(out)) == 0
    stale = out / ".sweep.json.abc123.tmp"
    stale.write_text("{")
    rec_tmp = out / "records" / "test-line" / "b30_s0.5" / ".seed0.json.xyz.tmp"
    rec_tmp.write_text("{")
    assert main(bench(out)) == 0
    assert not stale.exists() and not rec_tmp.exists()


# -------------------------------------------------------------------- misuse: one-line errors
def test_an_unknown_solver_is_refused_up_front_and_by_dry_run(tmp_path, capsys):
    out = tmp_path / "sweep"
    argv = bench(out, "-O", "gp-pto:solver=nosuch", methods="gp-pto", trials="1")
    for extra in (["--dry-run"], []):
        assert main([*argv, *extra]) == 2
        err = one_line_error(capsys)
        assert "solver 'nosuch' is not an installed LQ backend" in err
    assert not (out / "records").exists()
    run = ["run", "--method", "gp-pto", "-O", "solver=nosuch", "--out", str(tmp_path / "r")]
    assert main(run) == 2
    assert "solver 'nosuch'" in one_line_error(capsys)


def test_dry_run_says_when_the_folder_cannot_be_written(tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    assert main(bench(blocker / "sweep", "--dry-run")) == 2
    assert "cannot write into" in one_line_error(capsys)


def test_scheduler_that_is_not_an_address_is_refused_at_once(tmp_path, capsys):
    t0 = time.perf_counter()
    assert main(bench(tmp_path / "s", "--scheduler", "notanaddress")) == 2
    assert "--scheduler takes a Dask scheduler address" in one_line_error(capsys)
    assert time.perf_counter() - t0 < 10  # not after a connection timeout (generous bound)


def test_a_dask_cluster_without_workers_times_out_with_a_message(tmp_path, monkeypatch, capsys):
    dd = pytest.importorskip("dask.distributed")
    import aippms_opt.experiments.sweep as sweep

    monkeypatch.setattr(sweep, "DASK_WORKER_TIMEOUT", 2.0)
    with dd.LocalCluster(n_workers=0, processes=False, dashboard_address=None) as cluster:
        assert main(bench(tmp_path / "s", "--scheduler", cluster.scheduler_address)) == 2
    err = capsys.readouterr().err
    assert "has no workers yet; waiting up to 2 s" in err  # said at once, not a silent wait
    assert "aippms: error: the Dask cluster at" in err and "has no workers (waited 2 s" in err
    assert "Traceback" not in err


@pytest.mark.parametrize(
    "target, expect",
    [
        ("_exit_at_import:X", "called sys.exit(3) at import"),
        ("_bad_plugins:NeedsArguments", "bad settings for method 'bad'"),
        ("_bad_plugins:RaisesInReset", "RuntimeError: the plug-in's own bug"),
        ("_bad_plugins:ReturnsNone", "does its plan() return a Plan?"),
    ],
)
def test_a_broken_plug_in_in_aippms_run_is_one_line(tmp_path, capsys, target, expect):
    argv = ["run", "--register", f"bad={target}", "--method", "bad", "--budget", "30"]
    assert main([*argv, "--out", str(tmp_path / "r"), "--no-plot"]) == 2
    assert expect in one_line_error(capsys)


def test_a_plug_in_returning_nan_names_the_nan(tmp_path, capsys):
    argv = ["run", "--register", "bad=_bad_plugins:ReturnsNaN", "--method", "bad"]
    assert main([*argv, "--budget", "30", "--out", str(tmp_path / "r"), "--no-plot"]) == 2
    err = one_line_error(capsys)
    assert "nan" in err.lower() and "got shape" not in err


@pytest.mark.parametrize("flag, value", [("--dpi", "0"), ("--fps", "0")])
def test_animate_refuses_a_zero_dpi_or_fps(tmp_path, capsys, flag, value):
    out = tmp_path / "r"
    assert (
        main(["run", "--method", "test-line", "--budget", "30", "--out", str(out), "--no-plot"])
        == 0
    )
    capsys.readouterr()
    assert main(["animate", str(out), flag, value]) == 2
    assert flag in one_line_error(capsys)


# ------------------------------------------------------------- no overwriting of other files
@pytest.fixture
def small_sweep(tmp_path) -> Path:
    out = tmp_path / "sweep"
    assert main(bench(out)) == 0
    return out


def test_report_refuses_a_file_it_did_not_write(small_sweep, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    mine = tmp_path / "REPRODUCTION.md"
    mine.write_text("# my own notes\n")
    capsys.readouterr()
    assert main(["report", str(small_sweep), "--out", "REPRODUCTION.md"]) == 2
    assert "was not written by aippms" in one_line_error(capsys)
    assert mine.read_text() == "# my own notes\n"
    assert main(["report", str(small_sweep), "--out", "REPRODUCTION.md", "--force"]) == 0
    # now it is a report of aippms: rerunning overwrites it without --force
    assert main(["report", str(small_sweep), "--out", "REPRODUCTION.md"]) == 0


def test_the_readme_example_refuses_the_projects_own_reproduction(small_sweep, capsys, monkeypatch):
    from aippms_opt.experiments.report import REPORT_MARKER

    reproduction = ROOT / "REPRODUCTION.md"
    assert REPORT_MARKER not in reproduction.read_text()
    before = reproduction.read_bytes()
    monkeypatch.chdir(ROOT)
    assert main(["report", str(small_sweep), "--out", "REPRODUCTION.md"]) == 2
    assert reproduction.read_bytes() == before
    assert "REPRODUCTION.md exists and was not written by aippms" in one_line_error(capsys)


def test_plot_refuses_a_foreign_figure_folder_and_report(small_sweep, tmp_path, capsys):
    figs = tmp_path / "figs"
    figs.mkdir()
    (figs / "trace_vs_budget.png").write_bytes(b"someone else's picture")
    assert main(["plot", str(small_sweep), "--figures", str(figs), "--dpi", "30"]) == 2
    assert "--figures folder" in one_line_error(capsys)
    assert (figs / "trace_vs_budget.png").read_bytes() == b"someone else's picture"
    argv = ["plot", str(small_sweep), "--figures", str(figs), "--dpi", "30", "--force"]
    assert main(argv) == 0
    assert main(argv[:-1]) == 0  # the folder is marked as aippms's figures now
    notes = tmp_path / "notes.md"
    notes.write_text("mine")
    assert main(["plot", str(small_sweep), "--report", str(notes), "--dpi", "30"]) == 2
    assert notes.read_text() == "mine"


def test_run_refuses_an_episode_file_it_did_not_write(tmp_path, capsys):
    out = tmp_path / "r"
    out.mkdir()
    (out / "episode.json").write_text('{"my": "data"}')
    argv = ["run", "--method", "test-line", "--budget", "30", "--out", str(out), "--no-plot"]
    assert main(argv) == 2
    assert "episode.json exists and was not written by aippms" in one_line_error(capsys)
    assert main([*argv, "--force"]) == 0
    assert main(argv) == 0  # its own record: overwritten
    (out / "episode.png").write_bytes(b"x")
    (out / "episode.json").unlink()
    assert main(argv[:-1]) == 2  # a picture beside no aippms record
    assert (out / "episode.png").read_bytes() == b"x"


# ------------------------------------------------------------------------------- chosen seeds
def test_bench_on_chosen_seeds(tmp_path, capsys):
    out = tmp_path / "sweep"
    assert main(bench(out, "--seeds", "101-102,7")) == 0
    names = sorted(p.name for p in (out / "records" / "test-line" / "b30_s0.5").glob("*.json"))
    assert names == ["seed101.json", "seed102.json", "seed7.json"]
    spec = load_manifest(out)["spec"]
    assert spec["seeds"] == [7, 101, 102] and spec["trials"] == 3
    assert main(["report", str(out)]) == 0
    report = (out / "report.md").read_text()
    assert "3 trials (seeds 7, 101..102)" in report
    # extending with more seeds keeps the first ones, and a dry run counts them
    capsys.readouterr()
    assert main(bench(out, "--seeds", "101-103", "--dry-run")) == 0
    assert "3 runs: 2 done" in capsys.readouterr().out
    assert main(bench(out, "--seeds", "103")) == 0
    assert load_manifest(out)["spec"]["seeds"] == [7, 101, 102, 103]


@pytest.mark.parametrize("text", ["5-2", "a-b", "1,,2", "-3", "1,1"])
def test_bad_seeds_are_one_line(tmp_path, capsys, text):
    assert main(bench(tmp_path / "s", f"--seeds={text}")) == 2
    assert "--seeds" in one_line_error(capsys)


def test_seeds_zero_to_k_are_the_same_sweep_as_trials(tmp_path):
    out = tmp_path / "sweep"
    assert main(bench(out, trials="2")) == 0
    assert main(bench(out, "--seeds", "0-1")) == 0
    assert "seeds" not in load_manifest(out)["spec"]


def test_aippms_subprocess_plug_in_exit_is_not_silent(tmp_path):
    env = {"PYTHONPATH": str(TESTS), "PATH": "/usr/bin:/bin"}
    proc = subprocess.run(
        [sys.executable, "-m", "aippms_opt", "methods", "--register", "x=_exit_at_import:X"],
        capture_output=True,
        text=True,
        env=env,
        cwd=tmp_path,
        timeout=120,
    )
    assert proc.returncode == 2 and "called sys.exit(3) at import" in proc.stderr
