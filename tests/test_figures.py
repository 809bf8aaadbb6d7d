"""Figures as users expect them: titles inside the figure whatever the number of panels, labelled
axes, colour scales that say when they clip, and an animation with one frame per step."""

from __future__ import annotations

import numpy as np
import pytest

matplotlib = pytest.importorskip("matplotlib")
matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from aippms_opt.errors import AippmsError  # noqa: E402
from aippms_opt.plotting import colorbar_extend, fit_suptitle, plot_episode  # noqa: E402
from aippms_opt.problems import RoverProblem  # noqa: E402
from aippms_opt.record import EpisodeRecord, Observation  # noqa: E402
from aippms_opt.simulate import run_episode  # noqa: E402


def test_colorbar_extend_names_the_clipped_sides():
    assert colorbar_extend([0.0, 0.5, 0.8], 0, 0.8) == "neither"
    assert colorbar_extend([0.0, 0.5, 1.18], 0, 0.8) == "max"
    assert colorbar_extend([-0.1, 0.5], 0, 0.8) == "min"
    assert colorbar_extend([-0.1, 1.18], 0, 0.8) == "both"
    assert colorbar_extend([0.8 + 1e-13], 0, 0.8) == "neither"  # rounding is not clipping
    assert colorbar_extend([np.nan, 0.3], 0, 0.8) == "neither"
    assert colorbar_extend([5.0], None, None) == "neither"


def _inside(fig, text) -> bool:
    fig.canvas.draw()
    box = text.get_window_extent(fig.canvas.get_renderer())
    width, height = fig.bbox.width, fig.bbox.height
    return box.x0 >= -0.5 and box.x1 <= width + 0.5 and box.y1 <= height + 0.5


@pytest.mark.parametrize("panels", [1, 2, 6])
def test_fitted_title_stays_inside_the_figure(panels):
    fig, _ = plt.subplots(1, panels, figsize=(3.6 * panels, 3), layout="constrained")
    long = r"Tr($\Sigma$) against budget (mean $\pm$ 1 std over seeds), a title that runs on"
    title = fit_suptitle(fig, long)
    assert _inside(fig, title)
    assert title.get_text().replace("\n", " ") == long
    plain = fig.suptitle(long) if panels == 1 else None  # the old way cuts it off at one panel
    if plain is not None:
        assert not _inside(fig, plain)
    plt.close(fig)


def _record(readings):
    """A record on world seed 0 with the given ``(x, y, value)`` readings (noise 1e-9)."""
    world = RoverProblem(budget=30, sigma_s=0.5, seed=0).make_world()
    obs = [
        Observation(np.array([x, y]), v, 1e-9, "drill", i + 1)
        for i, (x, y, v) in enumerate(readings)
    ]  # noqa: E501
    traj = [world.facts.start] + [np.array([x, y]) for x, y, _ in readings]
    return EpisodeRecord(
        method="test",
        case={"budget": 30.0, "sigma_s": 0.5, "seed": 0},
        true_map=world.true_map,
        observations=obs,
        trajectory=np.array(traj),
    )


def _colorbars(fig):
    return [im.colorbar for ax in fig.axes for im in ax.images if im.colorbar is not None]


def test_episode_colour_scales_extend_only_when_they_clip():
    fig = plot_episode(_record([]))  # prior: mean 0, variance 1, both inside their scales
    assert [cb.extend for cb in _colorbars(fig)] == ["neither"] * 3
    plt.close(fig)
    record = _record([(0.5, 0.5, 1.5)])  # an exact reading above the map's largest value
    fig = plot_episode(record)
    truth, mean, var = (cb.extend for cb in _colorbars(fig))
    assert (truth, var) == ("neither", "neither")
    assert mean == "max" and record.true_map.max() < 1.5
    plt.close(fig)


def test_drill_positions_label_every_outer_axis():
    import pandas as pd

    from aippms_opt.experiments.figures import plot_drill_positions
    from aippms_opt.experiments.table import SweepTables

    runs = pd.DataFrame(
        {"method": ["a", "b"], "sigma_s": [0.5, 0.5], "budget": [30.0, 30.0], "status": ["ok"] * 2}
    )
    drills = pd.DataFrame(
        {"method": ["a"], "sigma_s": [0.5], "budget": [30.0], "x": [0.3], "y": [0.4]}
    )
    empty = pd.DataFrame()
    tables = SweepTables(runs=runs, histories=empty, plan_times=empty, drills=drills)
    fig = plot_drill_positions(tables)
    grid = np.array(fig.axes).reshape(1, 2)
    assert all(ax.get_xlabel() == "x" for ax in grid[-1])
    assert grid[0, 0].get_ylabel().endswith("y")
    plt.close(fig)


def test_animation_has_one_frame_per_step_and_refuses_unknown_formats(tmp_path, monkeypatch):
    PIL = pytest.importorskip("PIL.Image")
    from aippms_opt import animation

    record = run_episode(RoverProblem(budget=15, sigma_s=0.5, seed=1), "random")
    path = animation.animate_episode(record, tmp_path / "e.gif", dpi=30)
    with PIL.open(path) as gif:
        assert gif.n_frames == len(record.trajectory)
    with pytest.raises(AippmsError, match=".gif or .mp4"):
        animation.animate_episode(record, tmp_path / "e.avi")
    monkeypatch.setattr(animation.shutil, "which", lambda name: None)
    with pytest.raises(AippmsError, match="ffmpeg"):
        animation.animate_episode(record, tmp_path / "e.mp4")
