"""Damaged records met by the commands themselves: a FIFO in place of a record under ``report``
and ``bench`` (each in its own process, under a timeout, so that a hang fails the test instead of
stopping the suite), deeply nested JSON or a 5000-digit integer under ``bench``, ``report``,
``plot`` and ``animate``, and a point at 1e300 under ``plot``.

Each test reproduces an input that once hung a command or gave a traceback without naming the
file, and checks the one-line error (exit 2) that names it, or the rerun that repairs it.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from aippms_opt.cli import main
from aippms_opt.record import check_record, load_record_dict

TESTS = Path(__file__).parent
REL = "records/test-line/b30_s0.5/seed1.json"

pytestmark = pytest.mark.usefixtures("sweep_planners")


def bench_args(out: Path) -> list[str]:
    return ["bench", "--methods", "test-line", "--budgets", "30", "--sigmas", "0.5"] + [
        "--trials",
        "2",
        "--out",
        str(out),
        "--no-progress",
    ]


@pytest.fixture
def sweep(tmp_path) -> Path:
    out = tmp_path / "sweep"
    assert main(bench_args(out)) == 0
    return out


def one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert err.startswith("aippms: error: ") and "Traceback" not in err, err
    assert len(err.splitlines()) == 1, err
    return err


def aippms(argv: list[str], cwd: Path) -> subprocess.CompletedProcess:
    """``aippms`` in its own process (``bench`` with the test planners registered); a hang is a
    failure."""
    register = ["--register", "test-line=_sweep_planners:LinePlanner"] if argv[0] == "bench" else []
    env = dict(os.environ, PYTHONPATH=str(TESTS))
    return subprocess.run(
        [sys.executable, "-m", "aippms_opt", *argv[:1], *register, *argv[1:]],
        capture_output=True,
        text=True,
        env=env,
        cwd=cwd,
        timeout=180,
    )


# ---------------------------------------------------------------- a FIFO in place of a record
@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs FIFOs")
def test_a_fifo_in_place_of_a_record_neither_hangs_report_nor_bench(sweep, tmp_path):
    record = sweep / REL
    record.unlink()
    os.mkfifo(record)
    report = aippms(["report", str(sweep), "--out", str(tmp_path / "r.md")], tmp_path)
    assert report.returncode == 2, report.stderr
    assert f"1 corrupt record(s): {REL}" in report.stderr and "Traceback" not in report.stderr
    assert not (tmp_path / "r.md").exists()
    # bench names it and runs it again: a whole record then stands where the FIFO was
    rerun = aippms(bench_args(sweep), tmp_path)
    assert rerun.returncode == 0, rerun.stderr
    assert "not a regular file" in rerun.stderr and "Traceback" not in rerun.stderr
    assert "1 corrupt record(s) found and run again: test-line/b30_s0.5/seed1" in rerun.stdout
    assert record.is_file()
    check_record(load_record_dict(record))


# --------------------------------------------------- JSON no record has, under every command
DEEP = "[" * 100_000 + "]" * 100_000
HUGE = '{"method": "test-line", "case": {"seed": ' + "9" * 5000 + "}}"
UNREADABLE = pytest.mark.parametrize(
    "text, reason",
    [(DEEP, "nests its JSON too deeply"), (HUGE, "holds a value no record has")],
    ids=["nested", "5000 digits"],
)


@UNREADABLE
@pytest.mark.parametrize("command", ["report", "plot"])
def test_report_and_plot_name_a_record_of_unreadable_json(sweep, capsys, command, text, reason):
    (sweep / REL).write_text(text)
    capsys.readouterr()
    assert main([command, str(sweep), *(["--dpi", "30"] if command == "plot" else [])]) == 2
    err = capsys.readouterr().err
    assert f"1 corrupt record(s): {REL}" in err and reason in err and "Traceback" not in err
    assert not (sweep / "report.md").exists()


@UNREADABLE
def test_bench_names_a_record_of_unreadable_json_and_runs_it_again(sweep, capsys, text, reason):
    (sweep / REL).write_text(text)
    capsys.readouterr()
    assert main(bench_args(sweep)) == 0
    cap = capsys.readouterr()
    assert reason in cap.err and "seed1.json" in cap.err and "Traceback" not in cap.err
    assert "1 corrupt record(s) found and run again: test-line/b30_s0.5/seed1" in cap.out
    check_record(load_record_dict(sweep / REL))


@UNREADABLE
def test_animate_names_an_episode_of_unreadable_json(tmp_path, capsys, text, reason):
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / "episode.json").write_text(text)
    assert main(["animate", str(folder)]) == 2
    err = one_line_error(capsys)
    assert "episode.json" in err and reason in err
    assert not (folder / "episode.gif").exists()


# ------------------------------------------------------------------ a point at 1e300 in plot
def test_plot_refuses_a_record_with_a_point_at_1e300(sweep, tmp_path, capsys):
    data = json.loads((sweep / REL).read_text())
    data["trajectory"][2] = [1e300, 0.5]
    data["observations"][1]["x"] = [1e300, 0.5]
    (sweep / REL).write_text(json.dumps(data))
    capsys.readouterr()
    assert main(["plot", str(sweep), "--figures", str(tmp_path / "figs"), "--dpi", "30"]) == 2
    err = capsys.readouterr().err
    assert f"1 corrupt record(s): {REL}" in err and "outside the domain" in err
    assert "Traceback" not in err
    assert not (tmp_path / "figs").exists() or not any((tmp_path / "figs").iterdir())
