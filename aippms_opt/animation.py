"""An episode as a film: :func:`animate_episode` (``aippms animate DIR``).

One frame per executed step, and one for the start: the rover moving over the posterior mean
(left) and the posterior variance (middle) after the readings taken so far, its readings (small
dots, coloured by value) and drills (green) appearing, the obstacles, the plan it was following
(dashed, when the record kept its plans: ``run_episode(..., keep_plans=True)`` / ``aippms run
--keep-plans``), and the Tr(Sigma) curve against budget spent growing on the right. The posteriors
are those of the evaluation (docs/method.md §2), replayed from the record, on the record's own
domain and in its units, in the figure style of :mod:`aippms_opt.plotting`.

Memory is bounded by a frame, not by the episode: the posteriors of every frame are computed a
block of grid points at a time into a temporary file (float32, on disk), and the frames are
written to the file one at a time as they are drawn (GIF by a streaming writer on Pillow's GIF
encoder, ``.mp4`` piped to ``ffmpeg``, which must be on the PATH). What stays in memory is one
frame, one block of the posteriors and the Cholesky factor of the readings.
"""

from __future__ import annotations

import io
import os
import shutil
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any, cast

import numpy as np

from aippms_opt.errors import RecordError, UsageError
from aippms_opt.metrics import (
    DEFAULT_EVALUATION,
    EvaluationSettings,
    domain_evaluation,
    evaluation_grid,
    prefix_posteriors,
    record_bounds,
)
from aippms_opt.plotting import (
    DRILL_COLOR,
    PATH_COLOR,
    VALUE_CMAP,
    VARIANCE_CMAP,
    _mpl,
    check_drawable,
    colorbar_extend,
    draw_obstacles,
    figure_style,
    fit_suptitle,
    label_domain_axes,
    legend_below,
    plural,
    value_scale,
    value_units,
)

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.figure import Figure

    from aippms_opt.record import EpisodeRecord

__all__ = [
    "animate_episode",
    "film_frame",
    "ANIMATION_FORMATS",
    "ffmpeg_available",
    "GifStreamWriter",
]

ANIMATION_FORMATS = ("gif", "mp4")

#: bytes of posterior blocks held in memory at once while the frames' posteriors are computed
POSTERIOR_BLOCK_BYTES = 64 * 2**20


def ffmpeg_available() -> bool:
    """Whether an ``ffmpeg`` program is on the PATH (needed for MP4)."""
    return shutil.which("ffmpeg") is not None


class GifStreamWriter:
    """A matplotlib movie writer that appends each frame to the GIF file as it is grabbed.

    matplotlib's ``PillowWriter`` keeps every frame in memory until the end; this one quantises a
    frame to its own 256-colour palette and writes it at once (Pillow's GIF encoder), so memory is
    one frame whatever the number of frames. The file loops forever.
    """

    def __init__(self, fps: float) -> None:
        self.fps = float(fps)
        self.frame_count = 0
        self._file: IO[bytes] | None = None
        self._fig: Figure | None = None
        self._dpi = 100.0

    def setup(self, fig: Figure, outfile: str | os.PathLike[str], dpi: float | None = None) -> None:
        self._fig = fig
        self._dpi = float(dpi if dpi is not None else fig.dpi)
        self._file = open(outfile, "wb")  # noqa: SIM115 - closed in finish()

    def grab_frame(self, **savefig_kwargs: Any) -> None:
        """Append the figure as it is now (rendered again in full)."""
        from PIL import Image

        if self._fig is None:
            raise UsageError("GifStreamWriter.grab_frame before setup().")
        buf = io.BytesIO()
        self._fig.savefig(buf, format="rgba", dpi=self._dpi, **savefig_kwargs)
        w, h = (int(v * self._dpi) for v in self._fig.get_size_inches())
        self._write(Image.frombuffer("RGBA", (w, h), buf.getvalue(), "raw", "RGBA", 0, 1))

    def add_rgba(self, rgba: Any, size: tuple[int, int]) -> None:
        """Append a frame given as RGBA bytes of ``size = (width, height)`` (a canvas buffer)."""
        from PIL import Image

        frame = Image.frombuffer("RGBA", size, rgba, "raw", "RGBA", 0, 1)
        self._write(frame)

    def _write(self, frame: Any) -> None:
        from PIL import GifImagePlugin, Image

        if self._file is None:
            raise UsageError("GifStreamWriter: a frame before setup().")
        frame = frame.convert("RGB").quantize(colors=256, method=Image.Quantize.FASTOCTREE)
        duration = int(round(1000.0 / self.fps))
        if self.frame_count == 0:
            header, _ = GifImagePlugin.getheader(frame.copy(), info={"loop": 0})
            for chunk in header:
                self._file.write(chunk)
        for chunk in GifImagePlugin.getdata(frame, duration=duration, include_color_table=True):
            self._file.write(chunk)
        self._file.flush()  # the frame is on disk now, not in a buffer
        self.frame_count += 1

    def finish(self) -> None:
        if self._file is not None:
            self._file.write(b";")  # the GIF trailer
            self._file.close()
            self._file = None

    def close(self) -> None:
        """Close the file without finishing it (after an error)."""
        if self._file is not None:
            self._file.close()
            self._file = None


def _film_legend(fig: Figure, ax: Any, *, has_plan: bool) -> None:
    """The film's legend below the panels: its markers drawn as in the frames (the artists of
    the first frame are empty, so they cannot stand for themselves)."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    cmap = _mpl().get_cmap(VALUE_CMAP)
    handles: list[Any] = [
        Line2D([], [], ls="", marker="*", color="gold", mec="k", ms=12),
        Line2D([], [], ls="-", color=PATH_COLOR, lw=2),
        Line2D([], [], ls="", marker="o", color=cmap(0.6), mec="white", ms=5),
        Line2D([], [], ls="", marker="o", color=DRILL_COLOR, mec="k", ms=7),
        Line2D([], [], ls="", marker="o", color="white", mec="k", ms=7),
    ]
    labels = ["goal", "trajectory", "reading", "drill", "rover"]
    if has_plan:
        handles.insert(1, Line2D([], [], ls="--", color="0.4", lw=1.2))
        labels.insert(1, "plan")
    if any(isinstance(p, Patch) and p.get_label() == "obstacle" for p in ax.patches):
        handles.append(Patch(fc="0.35", ec="k", alpha=0.85))
        labels.append("obstacle")
    legend_below(fig, [], handles=handles, labels=labels)


def _plan_at(record: EpisodeRecord, k: int) -> dict | None:
    """The latest plan made at or before step ``k`` (None when the record kept none)."""
    latest = None
    for entry in record.planned or ():
        if entry["step"] <= k:
            latest = entry
    return latest


class _FramePosteriors:
    """The evaluation's posterior mean and variance on ``grid`` after each prefix of the readings,
    computed a block of grid points at a time into temporary float32 files; ``frame(k)`` reads the
    k-th (0: the prior). Also the range of the means and the Tr(Sigma) of every frame."""

    def __init__(
        self,
        X: np.ndarray,
        y: np.ndarray,
        noise: np.ndarray,
        grid: np.ndarray,
        evaluation: EvaluationSettings,
        folder: str,
    ) -> None:
        k, g = len(X), len(grid)
        self.shape = (k + 1, g)
        self._mean = np.lib.format.open_memmap(
            os.path.join(folder, "mean.npy"), mode="w+", dtype=np.float32, shape=self.shape
        )
        self._var = np.lib.format.open_memmap(
            os.path.join(folder, "var.npy"), mode="w+", dtype=np.float32, shape=self.shape
        )
        self.trace = np.zeros(k + 1)
        self.mean_range = (np.inf, -np.inf)
        # four float64 arrays of [k+1, block] live at once (kernel, solve, mean, variance)
        block = max(64, int(POSTERIOR_BLOCK_BYTES // (4 * 8 * (k + 1))))
        for start in range(0, g, block):
            cols = slice(start, min(start + block, g))
            mean, var = prefix_posteriors(X, y, noise, grid[cols], evaluation)
            self._mean[:, cols] = mean
            self._var[:, cols] = var
            self.trace += var.sum(axis=1)
            self.mean_range = (
                min(self.mean_range[0], float(mean.min())),
                max(self.mean_range[1], float(mean.max())),
            )
        self._mean.flush()
        self._var.flush()

    def frame(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        return np.array(self._mean[k], dtype=float), np.array(self._var[k], dtype=float)

    def close(self) -> None:
        del self._mean, self._var


def _checked(record: EpisodeRecord) -> None:
    check_drawable(record)
    steps = len(record.trajectory) - 1
    if len(record.observations) != steps:
        raise RecordError(
            f"the record has {len(record.observations)} readings for {steps} steps; an "
            "animation needs one reading per executed step (an aippms episode record)."
        )


def film_frame(
    record: EpisodeRecord,
    step: int | None = None,
    *,
    evaluation: EvaluationSettings = DEFAULT_EVALUATION,
) -> Figure:
    """One frame of the film of ``record`` as a figure (a still for a slide): after ``step``
    executed steps (default the last). Parameters as for :func:`animate_episode`.

    Raises
    ------
    UsageError
        A step outside ``0..len(record.trajectory) - 1``.
    """
    _checked(record)
    last = len(record.trajectory) - 1
    k = last if step is None else step
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 0 <= k <= last:
        raise UsageError(f"step must be an integer from 0 to {last}, got {step!r}.")
    X, y, noise, _ = record.observation_arrays()
    bounds = record_bounds(record)
    evaluation = domain_evaluation(evaluation, bounds)
    grid = evaluation_grid(evaluation.grid, bounds)
    with tempfile.TemporaryDirectory(prefix="aippms-frame-") as scratch:
        posteriors = _FramePosteriors(X, y, noise, grid, evaluation, scratch)
        try:
            fig, draw = _film(record, evaluation, posteriors)
            draw(int(k))
        finally:
            posteriors.close()
    return fig


def animate_episode(
    record: EpisodeRecord,
    path: str | os.PathLike[str],
    *,
    fps: float = 4.0,
    dpi: int = 80,
    evaluation: EvaluationSettings = DEFAULT_EVALUATION,
    progress: bool | None = None,
) -> Path:
    """Write the film of ``record`` to ``path`` (``.gif``, or ``.mp4`` when ffmpeg exists).

    Parameters
    ----------
    record
        An episode record (e.g. ``EpisodeRecord.load("out/episode.json")``), on any domain.
    path
        Output file; its suffix picks the format (``.gif``: Pillow; ``.mp4``: ffmpeg).
    fps
        Frames per second (> 0); there are ``len(record.trajectory)`` frames.
    dpi
        Resolution of the frames (an integer >= 10).
    evaluation
        How the posteriors are replayed (default: the evaluation's GP on the 101 x 101 grid,
        its length scale in the domain's units as for the metrics).
    progress
        Show a progress bar on stderr (tqdm, frames written of all, ETA); default: when stderr is
        a terminal.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    UsageError
        An unknown format, a non-positive ``fps`` or ``dpi``, MP4 without ffmpeg.
    RecordError
        A record without one reading per step, or with points that cannot be drawn.
    """
    path = Path(path)
    fmt = path.suffix.lstrip(".").lower()
    if fmt not in ANIMATION_FORMATS:
        raise UsageError(f"animations are .gif or .mp4 files, got {path.name!r}.")
    if isinstance(fps, bool) or not (
        isinstance(fps, (int, float)) and np.isfinite(fps) and fps > 0
    ):
        raise UsageError(f"fps must be a positive number, got {fps!r}.")
    if isinstance(dpi, bool) or not isinstance(dpi, (int, np.integer)) or not 10 <= dpi <= 1000:
        raise UsageError(f"dpi must be an integer from 10 to 1000, got {dpi!r}.")
    if fmt == "mp4" and not ffmpeg_available():
        raise UsageError(
            "MP4 needs ffmpeg on the PATH, which was not found; install it or write a .gif."
        )
    _checked(record)
    X, y, noise, _ = record.observation_arrays()
    if progress is None:
        progress = sys.stderr.isatty()
    bounds = record_bounds(record)
    evaluation = domain_evaluation(evaluation, bounds)
    grid = evaluation_grid(evaluation.grid, bounds)
    path.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="aippms-animate-") as scratch:
        posteriors = _FramePosteriors(X, y, noise, grid, evaluation, scratch)
        try:
            _write_film(record, path, fmt, fps, dpi, evaluation, posteriors, bool(progress))
        finally:
            posteriors.close()
    return path


def _film(
    record: EpisodeRecord, evaluation: EvaluationSettings, posteriors: _FramePosteriors
) -> tuple[Figure, Callable[[int], None]]:
    """The film's figure and the function that draws its frame ``k`` into it."""
    plt = _mpl()
    size = evaluation.grid
    bounds = record_bounds(record)
    X, y, _, spent = record.observation_arrays()
    traj = record.trajectory
    n_frames = len(traj)
    drills = sorted(set(record.drills))
    budget_axis = np.concatenate([[0.0], spent])
    units = value_units(record)
    length_units = record.case.get("length_units")
    lo, hi = value_scale(record.true_map)
    goal = record.case.get("goal", (bounds[0][1], bounds[1][1]))
    (x0, x1), (y0, y1) = bounds
    mean0, var0 = posteriors.frame(0)
    mean_extend = colorbar_extend(np.array(posteriors.mean_range), lo, hi)

    with figure_style():
        fig, axes = plt.subplots(1, 3, figsize=(15.0, 4.8), layout="constrained")
        fig.get_layout_engine().set(w_pad=0.08, wspace=0.06)
        images = []
        for ax, data, cmap, vmin, vmax, label, extend in (
            (axes[0], mean0, VALUE_CMAP, lo, hi, f"posterior mean: {units}", mean_extend),
            (
                axes[1],
                var0,
                VARIANCE_CMAP,
                0.0,
                evaluation.signal_variance,
                "posterior variance" if units == "value" else f"variance of {units}",
                "neither",
            ),
        ):
            im = ax.imshow(
                data.reshape(size, size).T,
                origin="lower",
                extent=(x0, x1, y0, y1),
                cmap=cmap,
                vmin=vmin,
                vmax=vmax,
                interpolation="nearest",
            )
            fig.colorbar(im, ax=ax, shrink=0.8, label=label, extend=extend)
            label_domain_axes(ax, bounds, length_units)
            draw_obstacles(ax, record.case.get("obstacles"))
            ax.plot(*goal, "*", color="gold", mec="k", ms=12, label="goal")
            images.append(im)
        artists = []
        for ax in axes[:2]:
            (planned,) = ax.plot([], [], "--", color="white", lw=1.2, alpha=0.8, label="plan")
            (path_line,) = ax.plot([], [], "-", color=PATH_COLOR, lw=2, label="trajectory")
            readings = ax.scatter(
                [], [], s=16, c=[], cmap=VALUE_CMAP, vmin=lo, vmax=hi, zorder=3,
                edgecolors="white", linewidths=0.6, label="reading",
            )  # fmt: skip
            (drill_dots,) = ax.plot([], [], "o", color=DRILL_COLOR, mec="k", ms=7, label="drill")
            (rover,) = ax.plot([], [], "o", color="white", mec="k", ms=7, label="rover")
            artists.append((planned, path_line, readings, drill_dots, rover))
        _film_legend(fig, axes[0], has_plan=bool(record.planned))
        ax_tr = axes[2]
        (curve,) = ax_tr.plot([], [], "-", color="C0", lw=2)
        ax_tr.set_xlim(0, max(record.budget, 1e-9))
        ax_tr.set_ylim(0, float(posteriors.trace.max()) * 1.05 or 1.0)
        ax_tr.set_xlabel("budget spent")
        ax_tr.set_ylabel(r"Tr($\Sigma$)")
        ax_tr.grid(alpha=0.3)
        c = record.case
        head = f"{record.method}: b = {c['budget']:g}, sigma_s = {c['sigma_s']:g}, seed {c['seed']}"
        fit_suptitle(fig, head)

    def draw(k: int) -> None:
        mean, var = posteriors.frame(k)
        images[0].set_data(mean.reshape(size, size).T)
        images[1].set_data(var.reshape(size, size).T)
        done = traj[: k + 1]
        drilled = traj[[i for i in drills if i <= k]].reshape(-1, 2)
        plan = _plan_at(record, k)
        for planned, path_line, readings, drill_dots, rover in artists:
            if plan is not None:
                planned.set_data(plan["trajectory"][:, 0], plan["trajectory"][:, 1])
            path_line.set_data(done[:, 0], done[:, 1])
            readings.set_offsets(X[:k] if k else np.zeros((0, 2)))
            readings.set_array(y[:k])
            drill_dots.set_data(drilled[:, 0], drilled[:, 1])
            rover.set_data([traj[k, 0]], [traj[k, 1]])
        curve.set_data(budget_axis[: k + 1], posteriors.trace[: k + 1])
        ax_tr.set_title(
            f"step {k}/{n_frames - 1}, spent {budget_axis[k]:.1f}, {plural(len(drilled), 'drill')}",
            fontsize=9,
        )

    draw(0)
    return fig, draw


def _write_film(
    record: EpisodeRecord,
    path: Path,
    fmt: str,
    fps: float,
    dpi: int,
    evaluation: EvaluationSettings,
    posteriors: _FramePosteriors,
    progress: bool,
) -> None:
    from matplotlib import animation
    from tqdm.auto import tqdm

    plt = _mpl()
    n_frames = len(record.trajectory)
    fig, draw = _film(record, evaluation, posteriors)
    fig.set_dpi(dpi)
    fig.canvas.draw()  # lay the figure out once; the frames only change data, not the layout
    fig.set_layout_engine("none")
    bar = tqdm(
        total=n_frames, desc="frames", unit="frame", disable=not progress, dynamic_ncols=True
    )
    try:
        if fmt == "gif":
            _write_gif(fig, draw, path, fps, n_frames, bar)
        else:
            writer = animation.FFMpegWriter(fps=cast(int, fps))  # any number of frames per second
            with writer.saving(fig, str(path), dpi):
                for k in range(n_frames):
                    draw(k)
                    writer.grab_frame()
                    bar.update(1)
    finally:
        bar.close()
        plt.close(fig)


def _animated_artists(fig: Figure) -> list[Any]:
    """What is drawn again in each frame, in matplotlib's drawing order (by z-order, ties in
    the order of ``Axes.get_children``): everything inside the two map panels (the images, and
    the obstacles, paths and markers over them; their axes and spines stay in the background,
    which the images do not reach within the axes' margins) and, in the Tr(Sigma) panel, the
    curve with everything matplotlib draws over or under it there (grid, spines, title)."""
    maps, curve_ax = fig.axes[:2], fig.axes[2]
    out: list[Any] = []
    for ax in maps:
        fixed = {ax.xaxis, ax.yaxis, ax.patch, ax.title, *_side_titles(ax)}
        fixed.update(ax.spines.values())
        out.extend(sorted((a for a in ax.get_children() if a not in fixed), key=_zorder))
    out.extend(sorted((a for a in curve_ax.get_children() if a is not curve_ax.patch), key=_zorder))
    return out


def _side_titles(ax: Any) -> tuple[Any, Any]:
    """The left and right titles of ``ax`` (matplotlib keeps them beside ``ax.title``)."""
    return ax._left_title, ax._right_title


def _zorder(artist: Any) -> float:
    return float(artist.get_zorder())


def _write_gif(
    fig: Figure, draw: Callable[[int], None], path: Path, fps: float, n_frames: int, bar: Any
) -> None:
    """The GIF by blitting: the fixed parts (axes, ticks, colour bars, legend, titles) are drawn
    once, and each frame draws only what changes over them, then goes to the file."""
    animated = _animated_artists(fig)
    for artist in animated:
        artist.set_animated(True)
    canvas = fig.canvas
    canvas.draw()  # the background, without the animated artists
    background = canvas.copy_from_bbox(fig.bbox)  # type: ignore[attr-defined]
    writer = GifStreamWriter(fps)
    writer.setup(fig, str(path), fig.dpi)
    try:
        for k in range(n_frames):
            canvas.restore_region(background)  # type: ignore[attr-defined]
            draw(k)
            for artist in animated:
                fig.draw_artist(artist)
            writer.add_rgba(canvas.buffer_rgba(), canvas.get_width_height())  # type: ignore[attr-defined]
            bar.update(1)
        writer.finish()
    except BaseException:
        writer.close()
        raise
