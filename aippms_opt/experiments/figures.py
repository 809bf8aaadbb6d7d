"""The paper's figures from a sweep's tables and records (matplotlib, Agg).

* :func:`plot_metric_panels` - Tr(Sigma), RMSE or EI against budget spent, one panel per case
  (rows: sigma_s, columns: budget), mean line and +-1 std band per method over the seeds;
* :func:`plot_drill_fractions` - where along the trajectory each method drills (strip per method,
  one panel per sigma_s, coloured by budget, with the mean number of drills per run);
* :func:`plot_drill_positions` - the drill sites in the domain, one panel per method;
* :func:`plot_examples` - one example run per method on the same world (the paper uses b = 60,
  sigma_s = 1.0): true map, then the posterior mean (top) and variance (bottom) with the path;
* :func:`plot_sweep` - all of the above into a folder.

Every figure is drawn in the library's figure style (:func:`aippms_opt.plotting.figure_style`),
with its legend outside the data, the maps on the sweep's own domain and in its units.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from aippms_opt.experiments.spec import case_name
from aippms_opt.experiments.store import SweepFolderError
from aippms_opt.experiments.table import SweepTables, checked_tables
from aippms_opt.metrics import (
    EvaluationSettings,
    domain_evaluation,
    evaluation_grid,
    lattice_value,
    prefix_posteriors,
    record_bounds,
)
from aippms_opt.plotting import (
    VALUE_CMAP,
    VARIANCE_CMAP,
    check_drawable,
    colorbar_extend,
    draw_field,
    draw_obstacles,
    draw_path,
    figure_style,
    fit_suptitle,
    label_domain_axes,
    legend_below,
    plural,
    save_figure,
    value_scale,
    value_units,
)
from aippms_opt.record import EpisodeRecord

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.figure import Figure

__all__ = [
    "METRIC_LABELS",
    "method_colors",
    "plot_metric_panels",
    "plot_drill_fractions",
    "plot_drill_positions",
    "plot_examples",
    "choose_example",
    "plot_sweep",
]

METRIC_LABELS = {"trace": r"Tr($\Sigma$)", "rmse": "RMSE", "ei": "expected improvement"}


def _plt() -> Any:
    import matplotlib

    if os.environ.get("MPLBACKEND") is None:
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _styled(draw: Callable[..., Figure]) -> Callable[..., Figure]:
    """Run a figure function in the library's figure style."""

    @functools.wraps(draw)
    def wrapper(*args: Any, **kwargs: Any) -> Figure:
        with figure_style():
            return draw(*args, **kwargs)

    return wrapper


def method_colors(methods: list[str]) -> dict[str, str]:
    """A fixed colour per method (tab10 in sweep order), the same in every figure."""
    palette = [f"C{i}" for i in range(10)]
    return {m: palette[i % 10] for i, m in enumerate(methods)}


def _methods(tables: SweepTables) -> list[str]:
    return list(dict.fromkeys(tables.runs["method"]))


def _save(fig: Figure, path: str | os.PathLike[str] | None, dpi: int) -> Figure:
    if path is not None:
        save_figure(fig, path, dpi=dpi)
    return fig


def _legend(fig: Figure, methods: list[str], colors: dict[str, str]) -> None:
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color=colors[m], lw=2) for m in methods]
    fig.legend(
        handles, methods, loc="outside lower center", ncol=min(len(methods), 6), frameon=False
    )


@_styled
def plot_metric_panels(
    tables: SweepTables,
    metric: str,
    path: str | os.PathLike[str] | None = None,
    *,
    dpi: int = 110,
) -> Figure:
    """``metric`` ("trace", "rmse" or "ei") against budget spent: rows sigma_s, columns budget."""
    if metric not in METRIC_LABELS:
        raise ValueError(f"metric must be one of {sorted(METRIC_LABELS)}, got {metric!r}.")
    plt = _plt()
    h = tables.histories
    budgets = sorted(tables.runs["budget"].unique())
    sigmas = sorted(tables.runs["sigma_s"].unique())
    methods = _methods(tables)
    colors = method_colors(methods)
    stats = h.groupby(["method", "budget", "sigma_s", "spent"], sort=False)[metric].agg(
        ["mean", "std", "count"]
    )
    fig, axes = plt.subplots(
        len(sigmas),
        len(budgets),
        figsize=(3.6 * len(budgets), 2.7 * len(sigmas) + 0.6),
        squeeze=False,
        sharey="row",
        layout="constrained",
    )
    for r, s in enumerate(sigmas):
        for c, b in enumerate(budgets):
            ax = axes[r, c]
            counts = []
            for m in methods:
                try:
                    st = stats.loc[(m, b, s)]
                except KeyError:
                    continue
                x = st.index.to_numpy(float)
                mean = st["mean"].to_numpy()
                std = np.nan_to_num(st["std"].to_numpy())  # one seed: no band
                ax.plot(x, mean, color=colors[m], lw=1.6)
                ax.fill_between(x, mean - std, mean + std, color=colors[m], alpha=0.15, lw=0)
                counts.append(int(st["count"].max()))
            lo, hi = (min(counts), max(counts)) if counts else (0, 0)
            n = f"{lo}" if lo == hi else f"{lo}-{hi}"
            ax.set_title(rf"b = {b:g}, $\sigma_s$ = {s:g}  (n = {n} seeds)", fontsize=9)
            ax.set_xlim(0, b)
            ax.grid(alpha=0.3)
            if r == len(sigmas) - 1:
                ax.set_xlabel("budget spent")
            if c == 0:
                ax.set_ylabel(METRIC_LABELS[metric])
    fit_suptitle(fig, f"{METRIC_LABELS[metric]} against budget (mean $\\pm$ 1 std over seeds)")
    _legend(fig, methods, colors)
    return _save(fig, path, dpi)


@_styled
def plot_drill_fractions(
    tables: SweepTables, path: str | os.PathLike[str] | None = None, *, dpi: int = 110
) -> Figure:
    """Drill positions as fractions of the trajectory, per method; one panel per sigma_s."""
    plt = _plt()
    methods = _methods(tables)
    sigmas = sorted(tables.runs["sigma_s"].unique())
    budgets = sorted(tables.runs["budget"].unique())
    bcolors = {
        b: plt.get_cmap("viridis")(0.15 + 0.7 * i / max(len(budgets) - 1, 1))
        for i, b in enumerate(budgets)
    }
    ok = tables.runs[tables.runs["status"] != "error"]
    rng = np.random.default_rng(0)  # jitter only, fixed so the picture is reproducible
    fig, axes = plt.subplots(
        1,
        len(sigmas),
        figsize=(4.2 * len(sigmas), 0.55 * len(methods) + 1.6),
        squeeze=False,
        sharey=True,
        layout="constrained",
    )
    for c, s in enumerate(sigmas):
        ax = axes[0, c]
        d = tables.drills[tables.drills["sigma_s"] == s]
        for i, m in enumerate(methods):
            for b in budgets:
                sel = d[(d["method"] == m) & (d["budget"] == b)]
                y = i + rng.uniform(-0.3, 0.3, size=len(sel))
                ax.scatter(sel["fraction"], y, s=7, color=bcolors[b], alpha=0.5, lw=0)
            runs = ok[(ok["method"] == m) & (ok["sigma_s"] == s)]
            mean = float(runs["n_drills"].astype(float).mean()) if len(runs) else float("nan")
            ax.text(1.02, i, f"{mean:.1f}", va="center", fontsize=8)
        ax.set_yticks(range(len(methods)), methods)
        ax.set_ylim(len(methods) - 0.5, -0.5)
        ax.set_xlim(0, 1)
        ax.set_xlabel("fraction of the trajectory")
        if c == 0:
            ax.set_ylabel("method")
        ax.set_title(rf"$\sigma_s$ = {s:g}  (right: mean drills per run)", fontsize=9)
        ax.grid(axis="x", alpha=0.3)
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], ls="", marker="o", color=bcolors[b]) for b in budgets]
    fig.legend(
        handles,
        [f"b = {b:g}" for b in budgets],
        loc="outside lower center",
        ncol=len(budgets),
        frameon=False,
    )
    fit_suptitle(fig, "Drill placements along the trajectory")
    return _save(fig, path, dpi)


@_styled
def plot_drill_positions(
    tables: SweepTables,
    path: str | os.PathLike[str] | None = None,
    *,
    dpi: int = 110,
    bounds: tuple[tuple[float, float], tuple[float, float]] | None = None,
) -> Figure:
    """Drill sites in the domain: rows sigma_s, columns methods (all budgets and seeds pooled).

    Sites closer than 0.01 of the domain's longer side are merged into one dot whose area grows
    with their number, so grid methods (which drill on lattice points) show where they drill
    most. ``bounds`` is the sweep's domain (default the unit square; :func:`plot_sweep` reads it
    from the records).
    """
    plt = _plt()
    methods = _methods(tables)
    sigmas = sorted(tables.runs["sigma_s"].unique())
    domain = ((0.0, 1.0), (0.0, 1.0)) if bounds is None else bounds
    span = max(domain[0][1] - domain[0][0], domain[1][1] - domain[1][0])
    fig, axes = plt.subplots(
        len(sigmas),
        len(methods),
        figsize=(2.3 * len(methods) + 0.4, 2.3 * len(sigmas) + 0.6),
        squeeze=False,
        sharex=True,
        sharey=True,
        layout="constrained",
    )
    colors = method_colors(methods)
    for r, s in enumerate(sigmas):
        for c, m in enumerate(methods):
            ax = axes[r, c]
            d = tables.drills[(tables.drills["method"] == m) & (tables.drills["sigma_s"] == s)]
            step = 0.01 * span
            sites = (
                d.assign(x=(d["x"] / step).round() * step, y=(d["y"] / step).round() * step)
                .groupby(["x", "y"])
                .size()
            )
            if len(sites):
                xy = np.array(sites.index.tolist(), dtype=float)
                ax.scatter(
                    xy[:, 0], xy[:, 1], s=6 * sites.to_numpy(), color=colors[m], alpha=0.5, lw=0
                )
            label_domain_axes(ax, domain)
            ax.grid(alpha=0.3)
            count = plural(len(d), "drill")
            ax.set_title(f"{m}: {count}" if r == 0 else count, fontsize=8)
            if r != len(sigmas) - 1:
                ax.set_xlabel("")
            ax.set_ylabel(rf"$\sigma_s$ = {s:g}" + "\ny" if c == 0 else "")
    fit_suptitle(fig, "Drill sites (all budgets and seeds; dot area ~ number of drills there)")
    return _save(fig, path, dpi)


def choose_example(
    runs: pd.DataFrame, budget: float = 60.0, sigma_s: float = 1.0, seed: int | None = None
) -> tuple[float, float, int]:
    """The (budget, sigma_s, seed) of the example figure: the paper's b = 60, sigma_s = 1.0 when
    the sweep has it, otherwise the case and seed that the most methods finished (lowest first)."""
    ok = runs[runs["status"] != "error"]
    if ok.empty:
        raise SweepFolderError("the sweep has no successful run to show as an example.")
    counts = ok.groupby(["budget", "sigma_s", "seed"])["method"].nunique()
    wanted = counts[
        np.isclose(counts.index.get_level_values("budget"), budget)
        & np.isclose(counts.index.get_level_values("sigma_s"), sigma_s)
    ]
    if seed is not None:
        wanted = wanted[wanted.index.get_level_values("seed") == seed]
    pool = wanted if len(wanted) else counts
    best = pool[pool == pool.max()].index[0]
    return float(best[0]), float(best[1]), int(best[2])


@_styled
def plot_examples(
    out: str | os.PathLike[str],
    tables: SweepTables,
    path: str | os.PathLike[str] | None = None,
    *,
    example: tuple[float, float, int] | None = None,
    dpi: int = 110,
) -> Figure:
    """One run per method on one world: true map, posterior mean (top) and variance (bottom),
    on the world's domain and in its units; the true map and the means share one colour scale
    (the true map's range), one legend below the panels."""
    plt = _plt()
    b, s, seed = example if example is not None else choose_example(tables.runs)
    runs = tables.runs[
        np.isclose(tables.runs["budget"], b)
        & np.isclose(tables.runs["sigma_s"], s)
        & (tables.runs["seed"] == seed)
        & (tables.runs["status"] != "error")
    ]
    if runs.empty:
        raise SweepFolderError(f"no successful run of {case_name(b, s)} seed {seed} to show.")
    records = [EpisodeRecord.load(Path(out) / rel) for rel in runs["record"]]
    for rec in records:
        check_drawable(rec)
    bounds = record_bounds(records[0])
    ev = domain_evaluation(EvaluationSettings(), bounds)
    grid = evaluation_grid(ev.grid, bounds)
    units = value_units(records[0])
    length_units = records[0].case.get("length_units")
    names = [f"m{k}" for k in range(len(records))]
    fig, ax = plt.subplot_mosaic(
        [["truth", *[f"{n}_mean" for n in names]], ["truth", *[f"{n}_var" for n in names]]],
        figsize=(2.9 * (len(records) + 1) + 1.2, 6.4),
        layout="constrained",
    )
    true_map = records[0].true_map
    lo, hi = value_scale(true_map)
    draw_field(
        ax["truth"],
        lattice_value(true_map, grid, bounds),
        ev.grid,
        title="true map",
        cmap=VALUE_CMAP,
        vmin=lo,
        vmax=hi,
        bounds=bounds,
        length_units=length_units,
    )
    obstacles = records[0].case.get("obstacles")
    draw_obstacles(ax["truth"], obstacles)
    ax["truth"].plot(*records[0].trajectory[0], "o", color="white", mec="k", ms=6)
    goal = records[0].case.get("goal", (bounds[0][1], bounds[1][1]))
    ax["truth"].plot(*goal, "*", color="gold", mec="k", ms=12)
    means, variances = [], []
    for n, rec in zip(names, records, strict=True):
        X, y, nv, _ = rec.observation_arrays()
        mean, var = prefix_posteriors(X, y, nv, grid, ev)
        means.append(mean[-1])
        variances.append(var[-1])
        vr = 100 * float(rec.metrics.get("variance_reduction", 0.0))
        mean_im = draw_field(
            ax[f"{n}_mean"],
            mean[-1],
            ev.grid,
            title=rec.method,
            cmap=VALUE_CMAP,
            vmin=lo,
            vmax=hi,
            bounds=bounds,
            length_units=length_units,
        )
        draw_obstacles(ax[f"{n}_mean"], obstacles)
        draw_path(ax[f"{n}_mean"], rec)
        var_im = draw_field(
            ax[f"{n}_var"],
            var[-1],
            ev.grid,
            title=f"variance reduction {vr:.0f}%",
            cmap=VARIANCE_CMAP,
            vmin=0,
            vmax=ev.signal_variance,
            bounds=bounds,
            length_units=length_units,
        )
        draw_obstacles(ax[f"{n}_var"], obstacles)
        draw_path(ax[f"{n}_var"], rec)
        for key in (f"{n}_mean", f"{n}_var"):
            if n != names[0]:
                ax[key].set_ylabel("")
            if key.endswith("_mean"):
                ax[key].set_xlabel("")
            ax[key].title.set_fontsize(9)
    fig.colorbar(
        mean_im,
        ax=[ax["truth"], *[ax[f"{n}_mean"] for n in names]],
        shrink=0.85,
        label=f"{units}: true map and posterior mean",
        extend=colorbar_extend(np.concatenate(means), lo, hi),
    )
    fig.colorbar(
        var_im,
        ax=[ax[f"{n}_var"] for n in names],
        shrink=0.85,
        label="posterior variance" if units == "value" else f"posterior variance of {units}",
        extend=colorbar_extend(np.concatenate(variances), 0, ev.signal_variance),
    )
    legend_below(fig, [ax[f"{n}_mean"] for n in names] + [ax["truth"]])
    fit_suptitle(
        fig,
        rf"Example trajectories: b = {b:g}, $\sigma_s$ = {s:g}, seed {seed}",
    )
    return _save(fig, path, dpi)


def _sweep_bounds(
    out: str | os.PathLike[str], tables: SweepTables
) -> tuple[tuple[float, float], tuple[float, float]]:
    """The domain of the sweep's worlds, read from its first successful record."""
    ok = tables.runs[tables.runs["status"] != "error"]
    return record_bounds(EpisodeRecord.load(Path(out) / ok["record"].iloc[0]))


def plot_sweep(
    out: str | os.PathLike[str],
    fig_dir: str | os.PathLike[str] | None = None,
    *,
    tables: SweepTables | None = None,
    example: tuple[float, float, int] | None = None,
    dpi: int = 110,
    formats: tuple[str, ...] = ("png",),
    allow_partial: bool = False,
) -> dict[str, Path]:
    """Write every figure of the sweep in ``out`` to ``fig_dir`` (default ``out/figures``), once
    per format of ``formats`` (any of "png", "svg", "pdf").

    Without ``tables`` they are built from the valid records; a folder with missing, corrupt,
    duplicated or foreign runs is refused unless ``allow_partial``
    (:func:`~aippms_opt.experiments.table.checked_tables`). Nothing is written into ``out`` when
    ``fig_dir`` is elsewhere.

    Returns ``{name: path}`` for names "trace", "rmse", "ei", "drill_fractions",
    "drill_positions" and "examples": the PNG when one was written (the report embeds it),
    otherwise the file of the first format.
    """
    out = Path(out)
    fig_dir = out / "figures" if fig_dir is None else Path(fig_dir)
    tables = checked_tables(out, allow_partial=allow_partial)[0] if tables is None else tables
    if (tables.runs["status"] != "error").sum() == 0:
        raise SweepFolderError(f"{out} has no successful runs to plot.")
    formats = tuple(formats) or ("png",)
    primary = "png" if "png" in formats else formats[0]
    figures = {
        "trace": ("trace_vs_budget", lambda: plot_metric_panels(tables, "trace")),
        "rmse": ("rmse_vs_budget", lambda: plot_metric_panels(tables, "rmse")),
        "ei": ("ei_vs_budget", lambda: plot_metric_panels(tables, "ei")),
        "drill_fractions": ("drill_fractions", lambda: plot_drill_fractions(tables)),
        "drill_positions": (
            "drill_positions",
            lambda: plot_drill_positions(tables, bounds=_sweep_bounds(out, tables)),
        ),
        "examples": ("examples", lambda: plot_examples(out, tables, example=example)),
    }
    paths = {}
    for name, (stem, draw) in figures.items():
        save_figure(draw(), fig_dir / stem, formats=formats, dpi=dpi)
        paths[name] = fig_dir / f"{stem}.{primary}"
    return paths
