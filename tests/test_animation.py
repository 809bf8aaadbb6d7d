"""The film of an episode (``aippms animate``): on the record's own domain, in its units, with its
obstacles; frames streamed to the file one at a time; posteriors equal to the evaluation's."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

matplotlib = pytest.importorskip("matplotlib")
matplotlib.use("Agg")
PIL = pytest.importorskip("PIL.Image")
import matplotlib.pyplot as plt  # noqa: E402

from aippms_opt import animation  # noqa: E402
from aippms_opt.cli import main  # noqa: E402
from aippms_opt.errors import RecordError, UsageError  # noqa: E402
from aippms_opt.metrics import EvaluationSettings, evaluation_grid, prefix_posteriors  # noqa: E402
from aippms_opt.record import EpisodeRecord, Observation  # noqa: E402

SMALL = EvaluationSettings(grid=21)
BOUNDS = ((-100.0, 300.0), (50.0, 350.0))  # 400 x 300, off the origin


def _record(
    steps: int = 4, *, bounds=BOUNDS, drills=(2,), obstacles=None, units=None, far=None
) -> EpisodeRecord:
    """A straight run across ``bounds`` with one reading per step over a map of negative and
    positive values; ``far`` replaces the last position by that point."""
    (x0, x1), (y0, y1) = bounds
    t = np.linspace(0.05, 0.95, steps + 1)
    traj = np.column_stack([x0 + t * (x1 - x0), y0 + t * (y1 - y0)])
    if far is not None:
        traj[-1] = far
    true_map = np.add.outer(np.linspace(-3.0, 2.0, 11), np.linspace(0.0, 1.0, 11))
    obs = [
        Observation(traj[k], float(np.sin(k)), 1e-9 if k in drills else 0.25,
                    "drill" if k in drills else "spectrometer", float(k))
        for k in range(1, steps + 1)
    ]  # fmt: skip
    case = {"budget": float(steps), "sigma_s": 0.5, "seed": 0, "bounds": [list(b) for b in bounds]}
    case["goal"] = list(traj[-1])
    if obstacles is not None:
        case["obstacles"] = obstacles
    if units is not None:
        case["field_units"] = units
    return EpisodeRecord(
        method="test",
        case=case,
        true_map=true_map,
        observations=obs,
        trajectory=traj,
        drills=list(drills),
    )


def test_film_is_drawn_on_the_record_domain_with_its_obstacles_and_units():
    disc = {"kind": "disc", "center": [100.0, 200.0], "radius": 40.0}
    record = _record(obstacles=[disc], units="elevation (m)")
    fig = animation.film_frame(record, evaluation=SMALL)
    mean_ax, var_ax, trace_ax = fig.axes[:3]
    for ax in (mean_ax, var_ax):
        x_lo, x_hi = ax.get_xlim()
        y_lo, y_hi = ax.get_ylim()
        assert x_lo == pytest.approx(-108.0) and x_hi == pytest.approx(308.0)  # 2 % margins
        assert y_lo == pytest.approx(44.0) and y_hi == pytest.approx(356.0)
        assert ax.images[0].get_extent() == [-100.0, 300.0, 50.0, 350.0]
        (circle,) = [p for p in ax.patches if p.get_label() == "obstacle"]
        assert circle.center == (100.0, 200.0) and circle.radius == 40.0
        # the last frame's path is the whole trajectory, in the domain's coordinates
        (path_line,) = [ln for ln in ax.lines if ln.get_label() == "trajectory"]
        np.testing.assert_array_equal(path_line.get_xydata(), record.trajectory)
    # the value scale is the true map's range, negative values included (no clipping at 0)
    assert mean_ax.images[0].get_clim() == (-3.0, 3.0)
    assert var_ax.images[0].get_clim() == (0.0, 1.0)
    labels = [ax.get_ylabel() for ax in fig.axes[3:]]  # the two colour bars
    assert labels == ["posterior mean: elevation (m)", "variance of elevation (m)"]
    assert trace_ax.get_xlim() == (0.0, 4.0)
    assert trace_ax.get_title() == "step 4/4, spent 4.0, 1 drill"
    (legend,) = fig.legends
    assert [t.get_text() for t in legend.get_texts()] == [
        "goal", "trajectory", "reading", "drill", "rover", "obstacle"
    ]  # fmt: skip
    fig.canvas.draw()  # the legend sits below every panel: outside the data
    below = legend.get_window_extent().y1
    assert all(below <= ax.get_window_extent().y0 + 0.5 for ax in (mean_ax, var_ax, trace_ax))
    plt.close(fig)


def test_film_frame_counts_drills_in_the_right_number():
    fig = animation.film_frame(_record(drills=(1, 3)), 1, evaluation=SMALL)
    assert fig.axes[2].get_title() == "step 1/4, spent 1.0, 1 drill"
    plt.close(fig)
    fig = animation.film_frame(_record(drills=(1, 3)), 3, evaluation=SMALL)
    assert fig.axes[2].get_title() == "step 3/4, spent 3.0, 2 drills"
    plt.close(fig)
    fig = animation.film_frame(_record(drills=()), 0, evaluation=SMALL)
    assert fig.axes[2].get_title() == "step 0/4, spent 0.0, 0 drills"
    plt.close(fig)
    with pytest.raises(UsageError, match="step must be an integer from 0 to 4"):
        animation.film_frame(_record(), 5, evaluation=SMALL)


def test_frame_posteriors_equal_the_evaluation_in_blocks(tmp_path, monkeypatch):
    """The block-wise posteriors on disk are those of one prefix_posteriors call on the whole
    grid (float32 storage), whatever the block size."""
    record = _record(steps=6)
    X, y, noise, _ = record.observation_arrays()
    grid = evaluation_grid(21, BOUNDS)
    ev = EvaluationSettings(grid=21, length_scale=40.0)
    mean, var = prefix_posteriors(X, y, noise, grid, ev)
    monkeypatch.setattr(animation, "POSTERIOR_BLOCK_BYTES", 1)  # blocks of 64 grid points
    post = animation._FramePosteriors(X, y, noise, grid, ev, str(tmp_path))
    for k in range(len(X) + 1):
        m, v = post.frame(k)
        np.testing.assert_allclose(m, mean[k], rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(v, var[k], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(post.trace, var.sum(axis=1), rtol=1e-6)
    assert post.mean_range == (pytest.approx(mean.min()), pytest.approx(mean.max()))
    post.close()


def test_gif_frames_are_written_as_they_are_grabbed(tmp_path):
    """Memory bounded by a frame: each grab appends the frame to the file at once."""
    fig, ax = plt.subplots(figsize=(2, 1.5))
    (line,) = ax.plot([0, 1], [0, 1])
    writer = animation.GifStreamWriter(fps=5)
    target = tmp_path / "f.gif"
    writer.setup(fig, target, dpi=40)
    sizes = []
    for k in range(3):
        line.set_ydata([0, k])
        writer.grab_frame()
        sizes.append(target.stat().st_size)
    writer.finish()
    plt.close(fig)
    assert sizes[0] > 0 and sizes[0] < sizes[1] < sizes[2]
    with PIL.open(target) as gif:
        assert gif.n_frames == 3 and gif.size == (80, 60)
        assert gif.info["duration"] == 200 and gif.info["loop"] == 0


def test_animation_has_one_frame_per_step_and_a_progress_bar(tmp_path, capsys):
    record = _record(steps=5, obstacles=[{"kind": "disc", "center": [0.0, 300.0], "radius": 30.0}])
    path = animation.animate_episode(
        record, tmp_path / "e.gif", dpi=30, evaluation=SMALL, progress=True
    )
    with PIL.open(path) as gif:
        assert gif.n_frames == len(record.trajectory) == 6
    assert "6/6" in capsys.readouterr().err  # the bar counted every frame
    animation.animate_episode(record, tmp_path / "quiet.gif", dpi=30, evaluation=SMALL)
    assert "frames" not in capsys.readouterr().err  # no terminal: no bar


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [({"dpi": 0}, "dpi must be an integer"), ({"fps": 0}, "fps must be a positive number")],
)
def test_animation_refuses_bad_settings(tmp_path, kwargs, message):
    with pytest.raises(UsageError, match=message):
        animation.animate_episode(_record(), tmp_path / "e.gif", **kwargs)


def test_a_point_far_outside_the_domain_is_a_one_line_error(tmp_path, capsys):
    record = _record(far=(1e300, 200.0))
    with pytest.raises(RecordError, match=r"trajectory row 4 is at \(1e\+300, 200\)"):
        animation.film_frame(record, evaluation=SMALL)
    folder = tmp_path / "run"
    folder.mkdir()
    record.save(folder / "episode.json")
    assert main(["animate", str(folder)]) == 2
    err = capsys.readouterr().err  # the record's check names the row before animate draws it
    assert "trajectory row 4" in err and "outside the domain" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    assert not (folder / "episode.gif").exists()


def test_gif_frames_drawn_over_the_fixed_background_equal_full_drawings(tmp_path, monkeypatch):
    """The GIF draws the fixed parts once and each frame only what changes over them: every
    frame's pixels equal those of the same frame drawn in full (film_frame at the same dpi),
    plan, obstacle, drills and the Tr(Sigma) curve over its axes included."""
    record = _record(steps=5, obstacles=[{"kind": "disc", "center": [0.0, 300.0], "radius": 30.0}])
    plans = [{"step": 0, "trajectory": record.trajectory[::2]}, {"step": 3, "trajectory": [[0, 0]]}]
    record = dataclasses.replace(record, planned=plans)
    grabbed = []
    add_rgba = animation.GifStreamWriter.add_rgba

    def keep(self, rgba, size):
        grabbed.append(np.asarray(rgba).copy())
        add_rgba(self, rgba, size)

    monkeypatch.setattr(animation.GifStreamWriter, "add_rgba", keep)
    animation.animate_episode(record, tmp_path / "e.gif", dpi=40, evaluation=SMALL)
    assert len(grabbed) == 6
    for k, frame in enumerate(grabbed):
        fig = animation.film_frame(record, k, evaluation=SMALL)
        fig.set_dpi(40)
        fig.canvas.draw()
        fig.set_layout_engine("none")  # as the film: laid out once
        fig.canvas.draw()
        full = np.asarray(fig.canvas.buffer_rgba())
        plt.close(fig)
        assert frame.shape == full.shape
        np.testing.assert_array_equal(frame, full, err_msg=f"frame {k}")
    # the frames differ from one another (the film moves)
    assert not np.array_equal(grabbed[0], grabbed[-1])
