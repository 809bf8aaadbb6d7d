"""Pictures of an episode: the paper's trajectory figure for one run.

:func:`plot_episode` draws, side by side, the true map, the final posterior mean and the final
posterior variance on the evaluation grid, with the executed trajectory (pink line) and the drill
sites (green dots) over the last two, as in the paper's trajectory figure.

The helpers every figure of the library uses: :func:`colorbar_extend` (a colour scale says when it
clips, with extend arrows, and draws none when it does not), :func:`fit_suptitle` (a figure title
wrapped to the figure's width, whatever the number of panels) and :func:`save_figure` (one file
per requested format: png, svg, pdf).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from aippms_opt.metrics import (
    DEFAULT_EVALUATION,
    EvaluationSettings,
    domain_evaluation,
    evaluation_grid,
    lattice_value,
    prefix_posteriors,
    record_bounds,
)

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from aippms_opt.record import EpisodeRecord

__all__ = [
    "plot_episode",
    "draw_field",
    "draw_path",
    "draw_obstacles",
    "colorbar_extend",
    "fit_suptitle",
    "save_figure",
]

PATH_COLOR = "#ff3fa4"
DRILL_COLOR = "#1fbf3f"


def _mpl():
    import matplotlib

    if os.environ.get("MPLBACKEND") is None:
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def colorbar_extend(values, vmin: float | None, vmax: float | None) -> str:
    """The colour bar ``extend`` for ``values`` drawn on ``[vmin, vmax]``: "neither", "min",
    "max" or "both", by which side the values leave the scale (beyond rounding)."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return "neither"
    lo = float(v.min()) if vmin is None else vmin
    hi = float(v.max()) if vmax is None else vmax
    tol = 1e-9 * max(abs(hi - lo), abs(hi), abs(lo), 1.0)
    below = vmin is not None and float(v.min()) < vmin - tol
    above = vmax is not None and float(v.max()) > vmax + tol
    return {(False, False): "neither", (True, False): "min", (False, True): "max"}.get(
        (below, above), "both"
    )


def fit_suptitle(fig: Figure, text: str, *, fontsize: float = 12.0, **kwargs):
    """``fig.suptitle(text)`` wrapped onto as many lines as the figure's width needs.

    The width is estimated at 0.6 em per character, a safe bound for the default sans-serif fonts
    (mathtext such as ``$\\sigma_s$`` counts by its source, which is longer than what it draws).
    """
    import textwrap

    width_pt = fig.get_figwidth() * 72.0
    chars = max(int(width_pt / (0.6 * fontsize)), 12)
    wrapped = "\n".join(textwrap.wrap(text, chars)) if len(text) > chars else text
    return fig.suptitle(wrapped, fontsize=fontsize, **kwargs)


def save_figure(
    fig: Figure,
    path: str | os.PathLike[str],
    *,
    formats: tuple[str, ...] | None = None,
    dpi: int = 110,
    close: bool = True,
) -> list[Path]:
    """Save ``fig`` once per format (``path`` with each suffix; default: ``path``'s own suffix,
    else png) and close it (unless ``close=False``). Returns the paths written."""
    path = Path(path)
    suffix = path.suffix.lstrip(".").lower()
    known = suffix in ("png", "svg", "pdf", "jpg", "jpeg", "eps", "ps", "tif", "tiff", "webp")
    base = path.with_suffix("") if known else path  # "b60_s0.5" keeps its ".5"
    if formats is None:
        formats = (suffix if known else "png",)
    path.parent.mkdir(parents=True, exist_ok=True)
    written = []
    for fmt in formats:
        target = base.with_name(f"{base.name}.{fmt}")
        fig.savefig(target, dpi=dpi, format=fmt)
        written.append(target)
    if close:
        _mpl().close(fig)
    return written


def draw_field(
    ax: Axes,
    values: np.ndarray,
    size: int,
    *,
    title: str,
    cmap: str,
    vmin=None,
    vmax=None,
    bounds=((0.0, 1.0), (0.0, 1.0)),
):
    """Draw grid values [size*size] (row k = i*size + j at (i, j)) with x right and y up, over
    the domain ``bounds`` (default the unit square)."""
    (x0, x1), (y0, y1) = bounds
    img = np.asarray(values).reshape(size, size).T  # [j, i]: rows are y
    im = ax.imshow(
        img,
        origin="lower",
        extent=(x0, x1, y0, y1),
        cmap=cmap,
        vmin=vmin,
        vmax=vmax,
        interpolation="nearest",
    )
    ax.set_title(title)
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_xlim(x0 - 0.02 * (x1 - x0), x1 + 0.02 * (x1 - x0))
    ax.set_ylim(y0 - 0.02 * (y1 - y0), y1 + 0.02 * (y1 - y0))
    return im


def draw_obstacles(ax: Axes, obstacles) -> None:
    """Outline keep-out discs and polygons (objects or their dictionaries) in black."""
    from matplotlib.patches import Circle
    from matplotlib.patches import Polygon as PolygonPatch

    from aippms_opt.problems import obstacle_from_dict

    for ob in obstacles or ():
        ob = obstacle_from_dict(ob)
        if ob.kind == "disc":
            patch = Circle(tuple(ob.center), ob.radius, fill=True, fc="0.25", ec="k", alpha=0.8)
        else:
            patch = PolygonPatch(ob.vertices, closed=True, fc="0.25", ec="k", alpha=0.8)
        ax.add_patch(patch)


def draw_path(ax: Axes, record: EpisodeRecord, *, show_goal: bool = True) -> None:
    """Overlay the executed trajectory, the drill sites, the start and the goal."""
    traj = record.trajectory
    if len(traj):
        ax.plot(traj[:, 0], traj[:, 1], "-", color=PATH_COLOR, lw=2, label="trajectory")
        ax.plot(*traj[0], "o", color="white", mec="k", ms=6, label="start")
    if record.drills:
        d = traj[record.drills]
        ax.plot(d[:, 0], d[:, 1], "o", color=DRILL_COLOR, mec="k", ms=7, label="drill")
    if show_goal:
        goal = record.case.get("goal", (1.0, 1.0))
        ax.plot(*goal, "*", color="gold", mec="k", ms=12, label="goal")


def plot_episode(
    record: EpisodeRecord,
    path: str | os.PathLike[str] | None = None,
    *,
    evaluation: EvaluationSettings = DEFAULT_EVALUATION,
    dpi: int = 110,
    formats: tuple[str, ...] | None = None,
) -> Figure:
    """The trajectory figure of one episode; saved to ``path`` when given (once per format of
    ``formats``, e.g. ``("png", "svg", "pdf")``; default: the suffix of ``path``).

    Panels: true map | posterior mean with the path | posterior variance with the path | Tr(Sigma)
    and RMSE against budget spent (when the record has metrics). Colour bars carry extend arrows
    when the posterior leaves the true map's range.
    """
    plt = _mpl()
    size = evaluation.grid
    bounds = record_bounds(record)
    evaluation = domain_evaluation(evaluation, bounds)
    grid = evaluation_grid(size, bounds)
    X, y, s, _ = record.observation_arrays()
    mean, var = prefix_posteriors(X, y, s, grid, evaluation)
    truth = lattice_value(record.true_map, grid, bounds)
    has_hist = bool(record.metrics.get("trace"))
    ncols = 4 if has_hist else 3
    fig, axes = plt.subplots(1, ncols, figsize=(4.3 * ncols, 4.2), constrained_layout=True)
    vmax = max(float(np.max(record.true_map)), 1e-9)
    im = draw_field(
        axes[0], truth, size, title="true map", cmap="viridis", vmin=0, vmax=vmax, bounds=bounds
    )
    draw_obstacles(axes[0], record.case.get("obstacles"))
    fig.colorbar(im, ax=axes[0], shrink=0.8, extend=colorbar_extend(truth, 0, vmax))
    im = draw_field(
        axes[1],
        mean[-1],
        size,
        title="posterior mean",
        cmap="viridis",
        vmin=0,
        vmax=vmax,
        bounds=bounds,
    )
    draw_obstacles(axes[1], record.case.get("obstacles"))
    draw_path(axes[1], record)
    fig.colorbar(im, ax=axes[1], shrink=0.8, extend=colorbar_extend(mean[-1], 0, vmax))
    im = draw_field(
        axes[2],
        var[-1],
        size,
        title="posterior variance",
        cmap="magma",
        vmin=0,
        vmax=evaluation.signal_variance,
        bounds=bounds,
    )
    draw_obstacles(axes[2], record.case.get("obstacles"))
    draw_path(axes[2], record)
    fig.colorbar(
        im,
        ax=axes[2],
        shrink=0.8,
        extend=colorbar_extend(var[-1], 0, evaluation.signal_variance),
    )
    axes[2].legend(loc="upper left", fontsize=7, framealpha=0.8)
    if has_hist:
        ax = axes[3]
        trace = np.asarray(record.metrics["trace"])
        rmse = np.asarray(record.metrics["rmse"])
        b = np.arange(len(trace))
        ax.plot(b, trace, color="C0")
        ax.set_xlabel("budget spent")
        ax.set_ylabel("Tr(Sigma)", color="C0")
        ax2 = ax.twinx()
        ax2.plot(b, rmse, color="C3")
        ax2.set_ylabel("RMSE", color="C3")
        vr = record.metrics.get("variance_reduction", 0.0)
        ax.set_title(f"variance reduction {100 * vr:.1f}%")
    c = record.case
    fit_suptitle(
        fig,
        f"{record.method}: b = {c['budget']:g}, sigma_s = {c['sigma_s']:g}, seed {c['seed']}, "
        f"{record.n_drills} drills",
    )
    if path is not None:
        save_figure(fig, path, formats=formats, dpi=dpi)
    return fig
