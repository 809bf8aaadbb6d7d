"""An episode as a film: :func:`animate_episode` (``aippms animate DIR``).

One frame per executed step, and one for the start: the rover moving over the posterior mean
(left) and the posterior variance (middle) after the readings taken so far, its readings (small
dots, coloured by value) and drills (green) appearing, the plan it was following (dashed, when the
record kept its plans: ``run_episode(..., keep_plans=True)`` / ``aippms run --keep-plans``), and
the Tr(Sigma) curve against budget spent growing on the right. The posteriors are those of the
evaluation (docs/method.md §2), replayed from the record.

GIF files are written with matplotlib's Pillow writer (no external program); ``.mp4`` needs
``ffmpeg`` on the PATH.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from aippms_opt.errors import RecordError, UsageError
from aippms_opt.metrics import (
    DEFAULT_EVALUATION,
    EvaluationSettings,
    evaluation_grid,
    prefix_posteriors,
)
from aippms_opt.plotting import DRILL_COLOR, PATH_COLOR, _mpl, colorbar_extend, fit_suptitle

if TYPE_CHECKING:  # pragma: no cover
    from aippms_opt.record import EpisodeRecord

__all__ = ["animate_episode", "ANIMATION_FORMATS", "ffmpeg_available"]

ANIMATION_FORMATS = ("gif", "mp4")


def ffmpeg_available() -> bool:
    """Whether an ``ffmpeg`` program is on the PATH (needed for MP4)."""
    return shutil.which("ffmpeg") is not None


def _plan_at(record: EpisodeRecord, k: int) -> dict | None:
    """The latest plan made at or before step ``k`` (None when the record kept none)."""
    latest = None
    for entry in record.planned or ():
        if entry["step"] <= k:
            latest = entry
    return latest


def animate_episode(
    record: EpisodeRecord,
    path: str | os.PathLike[str],
    *,
    fps: float = 4.0,
    dpi: int = 80,
    evaluation: EvaluationSettings = DEFAULT_EVALUATION,
) -> Path:
    """Write the film of ``record`` to ``path`` (``.gif``, or ``.mp4`` when ffmpeg exists).

    Parameters
    ----------
    record
        An episode record (e.g. ``EpisodeRecord.load("out/episode.json")``).
    path
        Output file; its suffix picks the format (``.gif``: Pillow; ``.mp4``: ffmpeg).
    fps
        Frames per second (> 0); there are ``len(record.trajectory)`` frames.
    dpi
        Resolution of the frames.
    evaluation
        How the posteriors are replayed (default: the evaluation's GP on the 101 x 101 grid).

    Returns
    -------
    Path
        ``path``.
    """
    path = Path(path)
    fmt = path.suffix.lstrip(".").lower()
    if fmt not in ANIMATION_FORMATS:
        raise UsageError(f"animations are .gif or .mp4 files, got {path.name!r}.")
    if not (isinstance(fps, (int, float)) and np.isfinite(fps) and fps > 0):
        raise UsageError(f"fps must be a positive number, got {fps!r}.")
    plt = _mpl()
    from matplotlib import animation

    if fmt == "mp4":
        if not ffmpeg_available():
            raise UsageError(
                "MP4 needs ffmpeg on the PATH, which was not found; install it or write a .gif."
            )
        writer = animation.FFMpegWriter(fps=fps)
    else:
        writer = animation.PillowWriter(fps=fps)

    size = evaluation.grid
    grid = evaluation_grid(size)
    X, y, noise, spent = record.observation_arrays()
    mean, var = prefix_posteriors(X, y, noise, grid, evaluation)
    traj = record.trajectory
    n_frames = len(traj)
    if len(X) != n_frames - 1:
        raise RecordError(
            f"the record has {len(X)} readings for {n_frames - 1} steps; an animation needs one "
            "reading per executed step (an aippms episode record)."
        )
    drills = set(record.drills)
    trace = var.sum(axis=1)
    budget_axis = np.concatenate([[0.0], spent])
    vmax = max(float(np.max(record.true_map)), 1e-9)
    goal = record.case.get("goal", (1.0, 1.0))

    fig, axes = plt.subplots(1, 3, figsize=(14.5, 4.4), layout="constrained")
    images = []
    for ax, data, cmap, top, label in (
        (axes[0], mean, "viridis", vmax, "posterior mean"),
        (axes[1], var, "magma", evaluation.signal_variance, "posterior variance"),
    ):
        im = ax.imshow(
            data[0].reshape(size, size).T,
            origin="lower",
            extent=(0, 1, 0, 1),
            cmap=cmap,
            vmin=0,
            vmax=top,
            interpolation="nearest",
        )
        fig.colorbar(im, ax=ax, shrink=0.8, label=label, extend=colorbar_extend(data, 0, top))
        ax.set_xlabel("x")
        ax.set_ylabel("y")
        ax.set_xlim(-0.02, 1.02)
        ax.set_ylim(-0.02, 1.02)
        ax.plot(*goal, "*", color="gold", mec="k", ms=12)
        images.append(im)
    artists = []
    for ax in axes[:2]:
        (planned,) = ax.plot([], [], "--", color="white", lw=1.2, alpha=0.8, label="plan")
        (path_line,) = ax.plot([], [], "-", color=PATH_COLOR, lw=2, label="trajectory")
        readings = ax.scatter(
            [], [], s=16, c=[], cmap="viridis", vmin=0, vmax=vmax, zorder=3,
            edgecolors="white", linewidths=0.6,
        )  # fmt: skip
        (drill_dots,) = ax.plot([], [], "o", color=DRILL_COLOR, mec="k", ms=7, label="drill")
        (rover,) = ax.plot([], [], "o", color="white", mec="k", ms=7, label="rover")
        artists.append((planned, path_line, readings, drill_dots, rover))
    axes[1].legend(loc="upper left", fontsize=7, framealpha=0.8)
    ax_tr = axes[2]
    (curve,) = ax_tr.plot([], [], "-", color="C0", lw=2)
    ax_tr.set_xlim(0, max(record.budget, 1e-9))
    ax_tr.set_ylim(0, float(trace[0]) * 1.05)
    ax_tr.set_xlabel("budget spent")
    ax_tr.set_ylabel(r"Tr($\Sigma$)")
    ax_tr.grid(alpha=0.3)
    c = record.case
    head = f"{record.method}: b = {c['budget']:g}, sigma_s = {c['sigma_s']:g}, seed {c['seed']}"
    fit_suptitle(fig, head)

    def draw(k: int):
        images[0].set_data(mean[k].reshape(size, size).T)
        images[1].set_data(var[k].reshape(size, size).T)
        done = traj[: k + 1]
        drilled = np.array([traj[i] for i in sorted(drills) if i <= k]).reshape(-1, 2)
        read = X[:k]
        plan = _plan_at(record, k)
        for planned, path_line, readings, drill_dots, rover in artists:
            if plan is not None:
                planned.set_data(plan["trajectory"][:, 0], plan["trajectory"][:, 1])
            path_line.set_data(done[:, 0], done[:, 1])
            readings.set_offsets(read if len(read) else np.zeros((0, 2)))
            readings.set_array(y[:k])
            drill_dots.set_data(drilled[:, 0], drilled[:, 1])
            rover.set_data([traj[k, 0]], [traj[k, 1]])
        curve.set_data(budget_axis[: k + 1], trace[: k + 1])
        ax_tr.set_title(
            f"step {k}/{n_frames - 1}, spent {budget_axis[k]:.1f}, drills {len(drilled)}",
            fontsize=9,
        )

    draw(0)
    fig.canvas.draw()  # lay the figure out once; the frames only change data, not the layout
    fig.set_layout_engine("none")
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        with writer.saving(fig, str(path), dpi):
            for k in range(n_frames):
                draw(k)
                writer.grab_frame()
    finally:
        plt.close(fig)
    return path
