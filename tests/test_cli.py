"""The command line as a user meets it: --version, --register (on run, methods, bench), methods
NAME, --dry-run, --format, --keep-plans and animate; exit codes and one-line errors."""

from __future__ import annotations

import ast
import dataclasses
import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from aippms_opt import __version__
from aippms_opt.cli import main
from aippms_opt.planners.describe import attribute_docs, planner_settings
from aippms_opt.planners.mcts import MCTSSettings
from aippms_opt.record import EpisodeRecord

ROOT = Path(__file__).resolve().parents[1]


def run_cli(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def one_line_error(err: str) -> str:
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, f"expected one error line, got {err!r}"
    assert lines[0].startswith("aippms: error: ") and "Traceback" not in err
    return lines[0]


@pytest.fixture(scope="module")
def user_module(tmp_path_factory):
    """An importable module with a user planner (a Random walk under another name)."""
    folder = tmp_path_factory.mktemp("user_planners")
    (folder / "my_planners.py").write_text(
        textwrap.dedent(
            """
            from aippms_opt.planners.random_walk import RandomPlanner

            class MyPlanner(RandomPlanner):
                name = "mine"

            class NotAPlanner:
                pass
            """
        )
    )
    sys.path.insert(0, str(folder))
    yield folder
    sys.path.remove(str(folder))
    sys.modules.pop("my_planners", None)


# ---------------------------------------------------------------------------------- --version
def test_version_prints_the_package_version(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f"aippms {__version__}"


# --------------------------------------------------------------------------------- --register
@pytest.mark.parametrize("command", [["run", "--no-plot"], ["methods"], ["bench", "--dry-run"]])
def test_register_a_file_path_says_to_pass_a_module(capsys, tmp_path, command):
    argv = [*command, "--register", "mine=planners/my_planners.py:MyPlanner"]
    if command[0] == "bench":
        argv += ["--out", tmp_path / "sweep"]
    code, _, err = run_cli(capsys, *argv)
    assert code == 2
    line = one_line_error(err)
    assert "takes a module" in line and "mine=planners.my_planners:MyPlanner" in line


@pytest.mark.parametrize(
    ("target", "words"),
    [
        ("no_such_module_xyz:Cls", "cannot import module 'no_such_module_xyz'"),
        ("my_planners:Missing", "has no 'Missing'; its planner classes: MyPlanner"),
        ("my_planners:NotAPlanner", "is not a subclass of aippms_opt.planners.Planner"),
        ("my_planners", "takes NAME=MODULE:CLASS"),
    ],
)
@pytest.mark.parametrize("command", ["run", "methods"])
def test_register_errors_are_one_line_with_exit_2(capsys, user_module, command, target, words):
    code, _, err = run_cli(capsys, command, "--register", f"mine={target}")
    assert code == 2
    assert words in one_line_error(err)


def test_register_a_module_that_fails_to_import_is_one_line(capsys, tmp_path, monkeypatch):
    (tmp_path / "broken_planners.py").write_text("raise RuntimeError('half written')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    code, _, err = run_cli(capsys, "methods", "--register", "x=broken_planners:P")
    assert code == 2
    assert "RuntimeError: half written" in one_line_error(err)


def test_run_and_methods_take_a_registered_planner(capsys, user_module, tmp_path):
    code, out, _ = run_cli(capsys, "methods", "--register", "mine=my_planners:MyPlanner")
    assert code == 0 and "mine" in out
    code, out, _ = run_cli(
        capsys,
        "run",
        "--register",
        "mine=my_planners:MyPlanner",
        "--method",
        "mine",
        "--budget",
        20,
        "--no-plot",
        "--out",
        tmp_path,
    )
    assert code == 0, out
    record = EpisodeRecord.load(tmp_path / "episode.json")
    assert record.method == "mine" and record.goal_reached


# ------------------------------------------------------------------------------ methods NAME
def test_methods_name_lists_every_setting_with_its_default_and_doc(capsys):
    code, out, _ = run_cli(capsys, "methods", "mcts-dpw")
    assert code == 0
    lines = out.splitlines()
    for f in dataclasses.fields(MCTSSettings):
        row = next(line for line in lines if line.split()[:1] == [f.name])
        assert row.split()[1] == repr(f.default)
        assert len(row.split()) > 2, f"{f.name} has no documentation line"
    assert "UCB constant" in out


def test_methods_name_shows_the_planners_own_defaults(capsys):
    rows = {r.name: r for r in planner_settings("gp-pto-offline")}
    assert rows["max_iters"].default == 5000  # the offline planner's, not GPPTOSettings' 50
    code, out, _ = run_cli(capsys, "methods", "gp-pto-offline")
    assert code == 0 and any(line.split()[:2] == ["max_iters", "5000"] for line in out.split("\n"))


def test_methods_unknown_name_is_exit_2(capsys):
    code, _, err = run_cli(capsys, "methods", "no-such-planner")
    assert code == 2 and "known methods" in one_line_error(err)


def test_attribute_docs_reads_numpy_attributes_and_borrows_as_in():
    class Base:
        """Settings.

        Attributes
        ----------
        a, b : float
            Two weights (1 and 2). More text.
        c
            A flag
            on two lines, e.g. True. Not this.

        Notes
        -----
        d : int
            Not an attribute.
        """

    class Derived:
        """Attributes
        ----------
        a : float
            As in :class:`Base`, with another default.
        """

    docs = attribute_docs(Base)
    assert docs == {"a": "Two weights (1 and 2).", "b": "Two weights (1 and 2).", "c": docs["c"]}
    assert docs["c"] == "A flag on two lines, e.g. True."
    import types

    module = types.ModuleType("fake_settings")
    module.Base, module.Derived = Base, Derived
    Base.__module__ = Derived.__module__ = "fake_settings"
    sys.modules["fake_settings"] = module
    try:
        assert attribute_docs(Derived) == {"a": "Two weights."}  # defaults of Base dropped
    finally:
        del sys.modules["fake_settings"]


# ---------------------------------------------------------------------------------- --dry-run
def test_run_dry_run_checks_and_writes_nothing(capsys, tmp_path):
    code, out, _ = run_cli(capsys, "run", "--dry-run", "--out", tmp_path / "o", "-O", "max_iters=3")
    assert code == 0 and "dry run" in out
    assert list((tmp_path / "o").iterdir()) == []
    code, _, err = run_cli(capsys, "run", "--dry-run", "--out", tmp_path, "-O", "nope=1")
    assert code == 2 and "unknown GPPTOSettings setting" in one_line_error(err)


@pytest.mark.parametrize("dry", [True, False])
def test_run_refuses_format_with_no_plot_and_a_bad_format(capsys, tmp_path, dry):
    extra = ["--dry-run"] if dry else []
    code, _, err = run_cli(capsys, "run", *extra, "--no-plot", "--format", "svg", "--out", tmp_path)
    assert code == 2 and "--no-plot" in one_line_error(err)
    code, _, err = run_cli(capsys, "run", *extra, "--format", "png,gif", "--out", tmp_path)
    assert code == 2 and "--format" in one_line_error(err)
    assert not (tmp_path / "episode.json").exists()


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    """A one-run sweep folder (random, b = 30, sigma_s = 0.5, seed 0)."""
    out = tmp_path_factory.mktemp("sweep") / "s"
    code = main(
        [
            "bench",
            "--methods",
            "random",
            "--budgets",
            "30",
            "--sigmas",
            "0.5",
            "--trials",
            "1",
            "--out",
            str(out),
            "--no-progress",
        ]
    )
    assert code == 0
    return out


def _bench(sweep_dir, *extra):
    base = ["bench", "--methods", "random", "--budgets", "30", "--sigmas", "0.5", "--trials", "1"]
    return [*base, "--out", sweep_dir, "--no-progress", *extra]


def test_bench_dry_run_reports_what_the_run_would_refuse(capsys, sweep):
    before = (sweep / "sweep.json").read_text()
    code, out, _ = run_cli(capsys, *_bench(sweep, "--dry-run"))
    assert code == 0 and "1 done" in out
    conflict = ["-O", "random:allow_wait=false", "--workers", "0"]
    code, _, err = run_cli(capsys, *_bench(sweep, "--dry-run", *conflict))
    assert code == 2
    assert "2 problems" in err and "--workers" in err and "allow_wait" in err
    assert (sweep / "sweep.json").read_text() == before  # the dry run wrote nothing
    # the real run refuses the same options
    code, _, err = run_cli(capsys, *_bench(sweep, "-O", "random:allow_wait=false"))
    assert code == 2 and "options" in err
    code, _, err = run_cli(capsys, *_bench(sweep, "--world", "p_g=0.9", "--dry-run"))
    assert code == 2 and "world settings" in err


# ---------------------------------------------------------------------------------- --format
MAGIC = {"png": b"\x89PNG", "pdf": b"%PDF", "svg": b"<?xml"}


def test_run_format_writes_each_file(capsys, tmp_path):
    code, out, _ = run_cli(
        capsys, "run", "--method", "random", "--budget", 20, "--format", "png,svg,pdf",
        "--out", tmp_path,
    )  # fmt: skip
    assert code == 0
    for fmt, magic in MAGIC.items():
        path = tmp_path / f"episode.{fmt}"
        assert path.read_bytes().startswith(magic), fmt
        assert f"wrote {path}" in out


def test_plot_format_writes_each_figure_in_each_format(capsys, sweep, tmp_path):
    figs = tmp_path / "figs"
    code, _, _ = run_cli(
        capsys, "plot", sweep, "--figures", figs, "--report", tmp_path / "r.md", "--format",
        "svg,pdf",
    )  # fmt: skip
    assert code == 0
    stems = {"trace_vs_budget", "rmse_vs_budget", "ei_vs_budget", "drill_fractions"}
    stems |= {"drill_positions", "examples"}
    shown = [p for p in figs.iterdir() if not p.name.startswith(".")]  # not the folder's marker
    assert {p.name for p in shown} == {f"{s}.{f}" for s in stems for f in ("svg", "pdf")}
    for p in shown:
        assert p.read_bytes().startswith(MAGIC[p.suffix[1:]])
    assert "examples.svg" in (tmp_path / "r.md").read_text()  # no PNG: the report links the SVG


# ------------------------------------------------------------------- --keep-plans and animate
def test_keep_plans_and_animate_write_a_gif_with_one_frame_per_step(capsys, tmp_path):
    PIL = pytest.importorskip("PIL.Image")
    code, _, _ = run_cli(
        capsys, "run", "--budget", 14, "--keep-plans", "--no-plot", "--out", tmp_path,
        "-O", "max_iters=10",
    )  # fmt: skip
    assert code == 0
    data = json.loads((tmp_path / "episode.json").read_text())
    assert len(data["planned"]) == len(data["trajectory"]) - 1  # gp-pto replans every step
    code, out, _ = run_cli(capsys, "animate", tmp_path, "--fps", 10, "--dpi", 40)
    assert code == 0 and "episode.gif" in out
    with PIL.open(tmp_path / "episode.gif") as gif:
        assert gif.n_frames == len(data["trajectory"])


def test_animate_without_a_record_is_exit_2(capsys, tmp_path):
    code, _, err = run_cli(capsys, "animate", tmp_path)
    assert code == 2 and "aippms run" in one_line_error(err)


# ------------------------------------------------------------------------- the import circle
def test_experiments_cli_does_not_import_the_top_level_cli():
    tree = ast.parse((ROOT / "aippms_opt" / "experiments" / "cli.py").read_text())
    imported = {
        n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module is not None
    }
    assert "aippms_opt.cli" not in imported
    code = "import sys, aippms_opt.experiments.cli; print('aippms_opt.cli' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_planned_positions_are_the_plans_the_rover_followed(tmp_path):
    from aippms_opt.problems import RoverProblem
    from aippms_opt.simulate import run_episode

    problem = RoverProblem(budget=16, sigma_s=0.5, seed=2)
    plain = run_episode(problem, "gp-pto", planner_settings={"max_iters": 5})
    kept = run_episode(problem, "gp-pto", planner_settings={"max_iters": 5}, keep_plans=True)
    assert plain.planned is None and "planned" not in plain.to_dict()
    np.testing.assert_array_equal(plain.trajectory, kept.trajectory)  # keeping changes nothing
    for entry in kept.planned:
        k = entry["step"]
        np.testing.assert_array_equal(entry["trajectory"][0], kept.trajectory[k])
        np.testing.assert_allclose(entry["trajectory"][1], kept.trajectory[k + 1], atol=1e-12)
    loaded = EpisodeRecord.load(kept.save(tmp_path / "e.json"))
    assert [e["step"] for e in loaded.planned] == [e["step"] for e in kept.planned]
    for a, b in zip(loaded.planned, kept.planned, strict=True):
        np.testing.assert_array_equal(a["trajectory"], b["trajectory"])
        assert a["drills"] == b["drills"]


@pytest.mark.parametrize(
    "method", ["gp-pto", "gp-pto-offline", "mcts-dpw", "ergodic", "ergodic-gp"]
)
def test_every_setting_of_a_built_in_planner_has_a_documentation_line(method):
    rows = planner_settings(method)
    assert rows, f"{method} shows no settings"
    assert [r.name for r in rows if not r.doc] == [], "document it in the settings' Attributes"


def test_every_sweep_figure_of_a_one_case_sweep_keeps_its_title_inside(sweep):
    """One method, one budget, one sigma: the narrowest figures; no title may be cut off."""
    import matplotlib.pyplot as plt

    from aippms_opt.experiments import figures
    from aippms_opt.experiments.table import load_tables

    tables = load_tables(sweep)
    drawn = [
        figures.plot_metric_panels(tables, "trace"),
        figures.plot_drill_fractions(tables),
        figures.plot_drill_positions(tables),
        figures.plot_examples(sweep, tables),
    ]
    for fig in drawn:
        fig.canvas.draw()
        box = fig._suptitle.get_window_extent(fig.canvas.get_renderer())
        assert box.x0 >= -0.5 and box.x1 <= fig.bbox.width + 0.5, fig._suptitle.get_text()
        for ax in fig.axes:
            if ax.get_label() == "<colorbar>":
                continue
            if ax.get_subplotspec() is not None and ax.get_subplotspec().is_last_row():
                assert ax.get_xlabel(), f"{fig._suptitle.get_text()}: an x axis without label"
        plt.close(fig)
