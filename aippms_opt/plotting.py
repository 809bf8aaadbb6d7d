"""Pictures of an episode: the paper's trajectory figure for one run.

:func:`plot_episode` draws, side by side, the true map, the final posterior mean and the final
posterior variance on the evaluation grid, with the executed trajectory (pink line) and the drill
sites (green dots) over the last two, as in the paper's trajectory figure, on the record's own
domain and in its units, with its obstacles.

The style every figure of the library shares (the episode picture, the film of
:mod:`aippms_opt.animation` and the sweep's figures): :data:`FIGURE_STYLE` (applied by
:func:`figure_style`), the colours :data:`PATH_COLOR` and :data:`DRILL_COLOR`, colour bars labelled
with the field's units (:func:`value_units`, :func:`value_scale`), axes in the domain's units
(:func:`label_domain_axes`), legends outside the data (:func:`legend_below`) and counted nouns
(:func:`plural`). The helpers: :func:`colorbar_extend` (a colour scale says when it clips, with
extend arrows, and draws none when it does not), :func:`fit_suptitle` (a figure title wrapped to
the figure's width, whatever the number of panels), :func:`check_drawable` (a record whose points
cannot be drawn is refused with the reason) and :func:`save_figure` (one file per requested
format: png, svg, pdf).
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from aippms_opt.errors import RecordError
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
    from matplotlib.image import AxesImage
    from matplotlib.legend import Legend
    from matplotlib.text import Text

    from aippms_opt.problems.fields import Bounds
    from aippms_opt.record import EpisodeRecord

__all__ = [
    "plot_episode",
    "draw_field",
    "draw_path",
    "draw_obstacles",
    "colorbar_extend",
    "fit_suptitle",
    "save_figure",
    "FIGURE_STYLE",
    "PATH_COLOR",
    "DRILL_COLOR",
    "figure_style",
    "value_units",
    "value_scale",
    "label_domain_axes",
    "legend_below",
    "plural",
    "check_drawable",
]

#: the executed trajectory
PATH_COLOR = "#ff3fa4"
#: the drill sites
DRILL_COLOR = "#1fbf3f"
#: the value maps (true map, posterior mean, readings) and the variance maps
VALUE_CMAP = "viridis"
VARIANCE_CMAP = "magma"
#: matplotlib settings of every figure of the library (:func:`figure_style`)
FIGURE_STYLE: dict[str, Any] = {
    "font.size": 9.0,
    "axes.titlesize": 10.0,
    "axes.labelsize": 9.0,
    "xtick.labelsize": 8.0,
    "ytick.labelsize": 8.0,
    "legend.fontsize": 8.0,
    "legend.frameon": False,
    "figure.titlesize": 12.0,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "image.interpolation": "nearest",
    "savefig.bbox": "standard",
}


@contextlib.contextmanager
def figure_style() -> Iterator[None]:
    """Draw inside ``with figure_style():`` to get the library's figure style
    (:data:`FIGURE_STYLE`); every figure function of the library does."""
    plt = _mpl()
    with plt.rc_context(FIGURE_STYLE):
        yield


def plural(n: int, noun: str, nouns: str | None = None) -> str:
    """``"1 drill"``, ``"2 drills"``, ``"0 drills"``: ``n`` and the noun in the right number
    (``nouns`` for an irregular plural; default ``noun + "s"``)."""
    return f"{n} {noun if n == 1 else (nouns or noun + 's')}"


def value_units(record: EpisodeRecord) -> str:
    """What the map's values measure, for colour-bar labels: the record's
    ``case["field_units"]`` (kept from the field's ``units``), else ``"value"``."""
    units = record.case.get("field_units")
    return str(units) if isinstance(units, str) and units.strip() else "value"


def value_scale(*arrays: object) -> tuple[float, float]:
    """The colour scale ``(vmin, vmax)`` covering the finite values of ``arrays``, negative
    values included (a constant map gets a scale of width 1 around its value)."""
    finite = [np.asarray(a, dtype=float).ravel() for a in arrays]
    v = np.concatenate(finite) if finite else np.zeros(0)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return 0.0, 1.0
    lo, hi = float(v.min()), float(v.max())
    if hi - lo <= 1e-12 * max(abs(lo), abs(hi), 1.0):
        return lo - 0.5, hi + 0.5
    return lo, hi


def label_domain_axes(ax: Axes, bounds: object = None, length_units: str | None = None) -> None:
    """Label ``ax`` "x" and "y" (with ``length_units`` when known, e.g. "x (m)"), limit it to
    the domain ``bounds`` with a 2 % margin, and keep the domain's aspect ratio."""
    (x0, x1), (y0, y1) = cast("Bounds", ((0.0, 1.0), (0.0, 1.0)) if bounds is None else bounds)
    suffix = f" ({length_units})" if length_units else ""
    ax.set_xlabel("x" + suffix)
    ax.set_ylabel("y" + suffix)
    ax.set_xlim(x0 - 0.02 * (x1 - x0), x1 + 0.02 * (x1 - x0))
    ax.set_ylim(y0 - 0.02 * (y1 - y0), y1 + 0.02 * (y1 - y0))
    ax.set_aspect("equal", adjustable="box")


def legend_below(fig: Figure, axes: Sequence[Axes] | None = None, **kwargs: Any) -> Legend | None:
    """One legend for the figure, below the panels (outside the data), from the labelled artists
    of ``axes`` (default all), each label once, after any ``handles=`` and ``labels=`` given.
    None when nothing is labelled."""
    handles: dict[str, Any] = {}
    given = kwargs.pop("handles", None), kwargs.pop("labels", None)
    if given[0] is not None:
        handles = dict(zip(given[1], given[0], strict=True))
    for ax in fig.axes if axes is None else axes:
        for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
            handles.setdefault(label, handle)
    if not handles:
        return None
    options: dict[str, Any] = {
        "loc": "outside lower center",
        "ncol": min(len(handles), 7),
        "frameon": False,
    }
    options.update(kwargs)
    return fig.legend(list(handles.values()), list(handles), **options)


def check_drawable(record: EpisodeRecord) -> None:
    """Refuse a record whose trajectory or readings cannot be drawn on its domain: a point that
    is not finite or lies far outside the domain (more than the domain's size beyond it).

    Raises
    ------
    RecordError
        Naming the first such point.
    """
    (x0, x1), (y0, y1) = record_bounds(record)
    span = max(x1 - x0, y1 - y0)
    lo = np.array([x0, y0]) - span
    hi = np.array([x1, y1]) + span
    X = record.observation_arrays()[0]
    for what, pts in (("trajectory row", record.trajectory), ("reading", X)):
        pts = np.asarray(pts, dtype=float).reshape(-1, 2)
        bad = ~np.all(np.isfinite(pts) & (pts >= lo) & (pts <= hi), axis=1)
        if bad.any():
            k = int(np.argmax(bad))
            raise RecordError(
                f"the record's {what} {k} is at ({pts[k, 0]:.6g}, {pts[k, 1]:.6g}), far outside "
                f"its domain [{x0:g}, {x1:g}] x [{y0:g}, {y1:g}]; the record is damaged or of "
                "another domain (case['bounds']), so it cannot be drawn."
            )


def _mpl() -> Any:
    import matplotlib

    if os.environ.get("MPLBACKEND") is None:
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def colorbar_extend(values: object, vmin: float | None, vmax: float | None) -> str:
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


def fit_suptitle(fig: Figure, text: str, *, fontsize: float = 12.0, **kwargs: Any) -> Text:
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
    vmin: float | None = None,
    vmax: float | None = None,
    bounds: object = ((0.0, 1.0), (0.0, 1.0)),
    length_units: str | None = None,
) -> AxesImage:
    """Draw grid values [size*size] (row k = i*size + j at (i, j)) with x right and y up, over
    the domain ``bounds`` (default the unit square), axes labelled in ``length_units``."""
    (x0, x1), (y0, y1) = cast("Bounds", bounds)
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
    label_domain_axes(ax, ((x0, x1), (y0, y1)), length_units)
    return im


def draw_obstacles(ax: Axes, obstacles: object) -> None:
    """Draw keep-out discs and polygons (objects or their dictionaries), grey with a black edge;
    the first is labelled "obstacle" for a legend."""
    from matplotlib.patches import Circle
    from matplotlib.patches import Polygon as PolygonPatch

    from aippms_opt.problems import Disc, obstacle_from_dict

    for k, item in enumerate(cast(Iterable[Any], obstacles or ())):
        ob = obstacle_from_dict(item)
        label = "obstacle" if k == 0 else None
        style: dict[str, Any] = {
            "fill": True,
            "fc": "0.35",
            "ec": "k",
            "alpha": 0.85,
            "label": label,
        }
        patch: Circle | PolygonPatch
        if isinstance(ob, Disc):
            patch = Circle(tuple(ob.center), ob.radius, **style)
        else:
            patch = PolygonPatch(ob.vertices, closed=True, **style)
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
    and RMSE against budget spent (when the record has metrics), on the record's domain in its
    units (``case["bounds"]``), with its obstacles, one legend below the panels. The true map and
    the posterior mean share one colour scale, the true map's range (negative values included),
    labelled with the field's units (:func:`value_units`); the colour bars carry extend arrows
    when the posterior leaves that range.

    Raises
    ------
    RecordError
        A record whose points cannot be drawn (:func:`check_drawable`).
    """
    check_drawable(record)
    plt = _mpl()
    size = evaluation.grid
    bounds = record_bounds(record)
    evaluation = domain_evaluation(evaluation, bounds)
    grid = evaluation_grid(size, bounds)
    X, y, s, _ = record.observation_arrays()
    mean, var = prefix_posteriors(X, y, s, grid, evaluation)
    truth = lattice_value(record.true_map, grid, bounds)
    units = value_units(record)
    length_units = record.case.get("length_units")
    obstacles = record.case.get("obstacles")
    has_hist = bool(record.metrics.get("trace"))
    ncols = 4 if has_hist else 3
    with figure_style():
        fig, axes = plt.subplots(1, ncols, figsize=(4.3 * ncols, 4.6), layout="constrained")
        lo, hi = value_scale(record.true_map)
        panels = (
            (truth, "true map", VALUE_CMAP, lo, hi, units, False),
            (mean[-1], "posterior mean", VALUE_CMAP, lo, hi, units, True),
            (
                var[-1],
                "posterior variance",
                VARIANCE_CMAP,
                0.0,
                evaluation.signal_variance,
                f"variance of {units}" if units != "value" else "variance",
                True,
            ),
        )
        for ax, (data, title, cmap, vmin, vmax, label, path_on) in zip(axes, panels, strict=False):
            im = draw_field(
                ax,
                data,
                size,
                title=title,
                cmap=cmap,
                vmin=vmin,
                vmax=vmax,
                bounds=bounds,
                length_units=length_units,
            )
            draw_obstacles(ax, obstacles)
            if path_on:
                draw_path(ax, record)
            fig.colorbar(
                im, ax=ax, shrink=0.8, label=label, extend=colorbar_extend(data, vmin, vmax)
            )
        if has_hist:
            ax = axes[3]
            trace = np.asarray(record.metrics["trace"])
            rmse = np.asarray(record.metrics["rmse"])
            b = np.arange(len(trace))
            ax.plot(b, trace, color="C0")
            ax.set_xlabel("budget spent")
            ax.set_ylabel(r"Tr($\Sigma$)", color="C0")
            ax2 = ax.twinx()
            ax2.spines["right"].set_visible(True)
            ax2.plot(b, rmse, color="C3")
            ax2.set_ylabel(f"RMSE ({units})" if units != "value" else "RMSE", color="C3")
            vr = record.metrics.get("variance_reduction", 0.0)
            ax.set_title(f"variance reduction {100 * vr:.1f}%")
        legend_below(fig, axes[:3])
        c = record.case
        fit_suptitle(
            fig,
            f"{record.method}: b = {c['budget']:g}, sigma_s = {c['sigma_s']:g}, seed {c['seed']}, "
            f"{plural(record.n_drills, 'drill')}",
        )
    if path is not None:
        save_figure(fig, path, formats=formats, dpi=dpi)
    return fig
