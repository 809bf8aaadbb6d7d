"""Tables, statistics, figures and the CLI of the sweep (on tiny sweeps and hand-made tables)."""

from __future__ import annotations

import math
import re
from pathlib import Path

import _sweep_planners
import numpy as np
import pandas as pd
import pytest

from aippms_opt.cli import main
from aippms_opt.errors import ProblemError
from aippms_opt.experiments import SweepSpec, build_tables, plot_sweep, run_sweep
from aippms_opt.experiments.cli import parse_example, parse_list
from aippms_opt.experiments.figures import (
    choose_example,
    plot_drill_fractions,
    plot_metric_panels,
)
from aippms_opt.experiments.report import (
    markdown_table,
    paired_comparison,
    plan_time_table,
    render_report,
    summary_table,
    write_report,
)
from aippms_opt.record import EpisodeRecord

pytestmark = pytest.mark.usefixtures("sweep_planners")


@pytest.fixture(scope="module")
def sweep(tmp_path_factory) -> Path:
    """2 methods x 2 budgets x 2 sigmas x 2 seeds, one planned failure."""
    out = tmp_path_factory.mktemp("sweep")
    spec = SweepSpec(
        methods=("test-line", "test-fail"),
        budgets=(30, 60),
        sigmas=(0.5, 1.0),
        trials=2,
        options={"test-line": {"drills": 2}, "test-fail": {"fail_seeds": [1]}},
    )
    with _sweep_planners.registered():
        run_sweep(spec, out, progress=False)
    return out


# ------------------------------------------------------------------------------------ tables
def test_table_rows_are_sorted_and_errors_have_no_metrics(sweep):
    runs = build_tables(sweep).runs
    assert len(runs) == 16
    keys = list(zip(runs["method"], runs["budget"], runs["sigma_s"], runs["seed"], strict=True))
    assert keys[:3] == [
        ("test-line", 30.0, 0.5, 0),
        ("test-line", 30.0, 0.5, 1),
        ("test-line", 30.0, 1.0, 0),
    ]
    assert keys[8][0] == "test-fail"
    errors = runs[runs["status"] == "error"]
    assert len(errors) == 4 and set(errors["seed"]) == {1}
    assert errors["n_drills"].isna().all() and errors["goal_reached"].isna().all()
    ok = runs[runs["status"] != "error"]
    assert list(ok.groupby("method", sort=False)["n_drills"].unique().map(list)) == [[2], [1]]


# ------------------------------------------------------------------------------- statistics
def _runs(values: dict[str, list[float]], column="variance_reduction") -> pd.DataFrame:
    rows = []
    for m, vals in values.items():
        for seed, v in enumerate(vals):
            rows.append(
                {
                    "method": m,
                    "budget": 30.0,
                    "sigma_s": 0.5,
                    "seed": seed,
                    "status": "completed",
                    column: v,
                }
            )
    return pd.DataFrame(rows)


def test_summary_table_mean_std_and_best():
    runs = _runs({"a": [0.1, 0.2, 0.3], "b": [0.5, 0.5, 0.5]})
    runs = pd.concat(
        [
            runs,
            pd.DataFrame(
                [
                    {
                        "method": "a",
                        "budget": 30.0,
                        "sigma_s": 0.5,
                        "seed": 3,
                        "status": "error",
                        "variance_reduction": np.nan,
                    }
                ]
            ),
        ]
    )
    t = summary_table(runs, "variance_reduction", scale=100.0)
    assert list(t.columns) == ["case", "n", "a", "b"]
    assert t["a"][0] == "20.0 ± 10.0"  # sample std of (10, 20, 30); the error row is left out
    assert t["b"][0] == "**50.0 ± 0.0**"
    low = summary_table(runs, "variance_reduction", digits=2, higher_is_better=False)
    assert low["a"][0] == "**0.20 ± 0.10**"


def test_paired_comparison_against_the_exact_signed_rank_p():
    base = np.linspace(0.2, 0.4, 10)
    better = base + 0.01 * np.arange(1, 11)  # all 10 differences positive and distinct
    t = paired_comparison(_runs({"ref": list(better), "x": list(base)}), "ref")
    # exact two-sided signed-rank p with every rank on one side: 2 / 2^10
    assert t["p"][0] == pytest.approx(2 / 2**10)
    assert t["verdict"][0] == "win" and t["mean difference"][0] == pytest.approx(0.055)
    worse = paired_comparison(_runs({"ref": list(base), "x": list(better)}), "ref")
    assert worse["verdict"][0] == "loss"
    same = paired_comparison(_runs({"ref": list(base), "x": list(base)}), "ref")
    assert same["verdict"][0] == "tie" and same["p"][0] == 1.0
    few = paired_comparison(_runs({"ref": list(better[:5]), "x": list(base[:5])}), "ref")
    assert few["verdict"][0] == "tie" and math.isnan(few["p"][0])


def test_plan_time_table_pools_calls():
    rng = np.random.default_rng(1)
    t = rng.exponential(0.01, size=200)
    df = pd.DataFrame(
        {"method": "a", "budget": 30.0, "sigma_s": 0.5, "seed": 0, "call": range(200), "seconds": t}
    )
    table = plan_time_table(df, ["a"])
    assert table["calls"][0] == 200
    assert table["mean"][0] == f"{t.mean() * 1e3:.1f} ms"
    assert table["median"][0] == f"{np.median(t) * 1e3:.1f} ms"
    assert table["p90"][0] == f"{np.percentile(t, 90) * 1e3:.1f} ms"


def test_markdown_table_layout():
    text = markdown_table(pd.DataFrame({"x": [1, 22], "long name": ["1.0", "**b ± c**"]}))
    rows = [[c.strip() for c in line.strip("|").split("|")] for line in text.splitlines()]
    assert rows[:1] + rows[2:] == [["x", "long name"], ["1", "1.0"], ["22", "**b ± c**"]]
    assert all(set(cell) == {"-"} for cell in rows[1]) and len(rows[1]) == 2
    assert len({len(line) for line in text.splitlines()}) == 1  # padded columns


def test_report_has_every_section(sweep):
    text = render_report(build_tables(sweep), figures={"trace": "figures/trace_vs_budget.png"})
    for heading in (
        "## Runs",
        "## Variance reduction (%)",
        "## Final RMSE",
        "## Paired comparison: test-line against each method",
        "## Planning time per call",
        "## Figures",
        "## Failed runs (4)",
    ):
        assert heading in text
    assert "![" in text and "RuntimeError: planned failure on seed 1" in text


# ---------------------------------------------------------------------------------- figures
def test_metric_panel_lines_are_the_mean_over_seeds(sweep):
    tables = build_tables(sweep)
    fig = plot_metric_panels(tables, "trace")
    ax = fig.axes[0]  # row sigma 0.5, column budget 30
    traces = [
        EpisodeRecord.load(sweep / f"records/test-line/b30_s0.5/seed{k}.json").metrics["trace"]
        for k in (0, 1)
    ]
    np.testing.assert_allclose(ax.lines[0].get_ydata(), np.mean(traces, axis=0), rtol=1e-12)
    assert len(fig.axes) == 4  # 2 sigmas x 2 budgets
    with pytest.raises(ValueError, match="metric"):
        plot_metric_panels(tables, "nope")


def test_drill_strip_shows_every_drill(sweep):
    tables = build_tables(sweep)
    fig = plot_drill_fractions(tables)
    shown = sum(len(c.get_offsets()) for ax in fig.axes for c in ax.collections)
    assert shown == len(tables.drills)


def test_example_choice_prefers_the_papers_case(sweep):
    runs = build_tables(sweep).runs
    assert choose_example(runs) == (60.0, 1.0, 0)
    assert choose_example(runs, budget=30.0, sigma_s=0.5, seed=1) == (30.0, 0.5, 1)
    assert choose_example(runs, budget=999.0) == (30.0, 0.5, 0)  # not in the sweep: most methods


def test_plot_and_report_files(sweep, tmp_path):
    paths = plot_sweep(sweep, tmp_path / "figs", dpi=50)
    assert set(paths) == {"trace", "rmse", "ei", "drill_fractions", "drill_positions", "examples"}
    for p in paths.values():
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    report = write_report(sweep, tmp_path / "docs" / "REPRODUCTION.md", figures=paths)
    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", report.read_text())
    assert len(links) == 6
    for link in links:
        assert (report.parent / link).resolve().exists()


# -------------------------------------------------------------------------------------- CLI
def test_cli_bench_plot_report(tmp_path, capsys):
    out = tmp_path / "run"
    args = [
        "bench",
        "--methods",
        "test-line,my-line",
        "--budgets",
        "30",
        "--sigmas",
        "0.5",
        "--trials",
        "2",
        "--out",
        str(out),
        "--no-progress",
        "--register",
        "my-line=_sweep_planners:LinePlanner",
        "-O",
        "my-line:drills=0",
        "--n",
        "11",
        "--map-family",
        "paper",
    ]
    assert main(args) == 0
    assert "4 runs done" in capsys.readouterr().out
    runs = pd.read_csv(out / "table.csv")
    assert list(runs.loc[runs["method"] == "my-line", "n_drills"]) == [0, 0]
    assert main([*args, "--dry-run"]) == 0
    assert "4 runs: 4 done, 0 failed, 0 to run" in capsys.readouterr().out
    assert main(["plot", str(out), "--example", "b30_s0.5:1", "--dpi", "40"]) == 0
    assert (out / "report.md").exists() and (out / "figures" / "examples.png").exists()
    assert main(["report", str(out), "--out", str(tmp_path / "R.md"), "--title", "Repro"]) == 0
    assert (tmp_path / "R.md").read_text().startswith("# Repro")


def test_cli_interrupt_says_how_to_resume(tmp_path, capsys, monkeypatch):
    import aippms_opt.experiments.sweep as sweep_mod

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(sweep_mod, "run_sweep", interrupted)
    rc = main(
        [
            "bench",
            "--methods",
            "test-line",
            "--budgets",
            "30",
            "--sigmas",
            "0.5",
            "--trials",
            "1",
            "--out",
            str(tmp_path),
        ]
    )
    assert rc == 130
    assert "Rerun the same command" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["bench", "--methods", "test-line", "--out", "X", "-O", "drills=1"], "METHOD:KEY=VALUE"),
        (["bench", "--methods", "test-line", "--out", "X", "-O", "random:x=1"], "not in --methods"),
        (["bench", "--methods", "test-line", "--out", "X", "--budgets", "a,b"], "numbers"),
        (["bench", "--methods", "test-line", "--out", "X", "--register", "foo"], "NAME=MODULE"),
        (["bench", "--methods", "test-line", "--out", "X", "--world", "seed=1"], "may not set"),
        (["plot", "NO_SUCH_DIR"], "no sweep folder"),
        (["report", "NO_SUCH_DIR"], "no sweep folder"),
    ],
)
def test_cli_errors_are_messages(tmp_path, monkeypatch, capsys, argv, message):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    assert message in capsys.readouterr().err


def test_parsers():
    assert parse_list("30, 60,100", "budgets") == (30.0, 60.0, 100.0)
    assert parse_list("a,b", "methods", str) == ("a", "b")
    with pytest.raises(ProblemError):
        parse_list(" , ", "budgets")
    assert parse_example("b60_s1.0:3") == (60.0, 1.0, 3)
    assert parse_example("b60_s1.0") == (60.0, 1.0, 0)
    assert parse_example(None) is None
    with pytest.raises(ProblemError, match="CASE"):
        parse_example("60:1")
