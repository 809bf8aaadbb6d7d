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


def test_plural_counts_in_the_right_number():
    from aippms_opt.plotting import plural

    assert [plural(n, "drill") for n in (0, 1, 2)] == ["0 drills", "1 drill", "2 drills"]
    assert plural(1, "seed") == "1 seed" and plural(3, "axis", "axes") == "3 axes"


def _own_domain_record(drills=(2,), units=None):
    """A run over a map of negative and positive values on [-100, 300] x [50, 350], with a disc."""
    from test_animation import _record

    disc = {"kind": "disc", "center": [100.0, 200.0], "radius": 40.0}
    return _record(drills=drills, obstacles=[disc], units=units)


def test_episode_picture_on_its_own_domain_in_its_units():
    from aippms_opt.metrics import EvaluationSettings

    record = _own_domain_record(units="elevation (m)")
    fig = plot_episode(record, evaluation=EvaluationSettings(grid=21))
    truth_ax, mean_ax, var_ax = fig.axes[:3]
    for ax in (truth_ax, mean_ax, var_ax):
        assert ax.get_xlim() == pytest.approx((-108.0, 308.0))
        assert ax.get_ylim() == pytest.approx((44.0, 356.0))
        assert (ax.get_xlabel(), ax.get_ylabel()) == ("x", "y")
        (disc,) = [p for p in ax.patches if p.get_label() == "obstacle"]
        assert disc.center == (100.0, 200.0)
    # the true map's scale is its own range, negative values included: no clipping at 0
    assert truth_ax.images[0].get_clim() == (-3.0, 3.0)
    assert mean_ax.images[0].get_clim() == (-3.0, 3.0)
    assert var_ax.images[0].get_clim() == (0.0, 1.0)
    bars = _colorbars(fig)
    assert [cb.ax.get_ylabel() for cb in bars] == [
        "elevation (m)", "elevation (m)", "variance of elevation (m)"
    ]  # fmt: skip
    assert bars[0].extend == "neither"
    assert len(fig.axes) == 6  # three panels (no metrics in this record) and their colour bars
    assert fig._suptitle.get_text().endswith("1 drill")
    (legend,) = fig.legends
    assert [t.get_text() for t in legend.get_texts()] == [
        "obstacle", "trajectory", "start", "drill", "goal"
    ]  # fmt: skip
    fig.canvas.draw()
    top = legend.get_window_extent().y1
    assert all(top <= ax.get_window_extent().y0 + 0.5 for ax in fig.axes)  # below the data
    plt.close(fig)


def test_episode_picture_default_units_and_plural_title():
    from aippms_opt.metrics import EvaluationSettings

    fig = plot_episode(_own_domain_record(drills=(1, 3)), evaluation=EvaluationSettings(grid=21))
    assert [cb.ax.get_ylabel() for cb in _colorbars(fig)] == ["value", "value", "variance"]
    assert fig._suptitle.get_text().endswith("2 drills")
    plt.close(fig)


def test_episode_picture_refuses_a_point_it_cannot_draw():
    from test_animation import _record

    with pytest.raises(AippmsError, match="far outside its domain"):
        plot_episode(_record(far=(150.0, -1e300)))
    record = _record()
    record.trajectory[1] = (np.inf, 100.0)  # a row without its reading's check
    with pytest.raises(AippmsError, match=r"trajectory row 1 is at \(inf, 100\)"):
        plot_episode(record)


def test_drill_positions_in_the_sweep_domain_with_counted_titles():
    import pandas as pd

    from aippms_opt.experiments.figures import plot_drill_positions
    from aippms_opt.experiments.table import SweepTables

    runs = pd.DataFrame(
        {"method": ["a", "b"], "sigma_s": [0.5, 0.5], "budget": [30.0, 30.0], "status": ["ok"] * 2}
    )
    drills = pd.DataFrame(
        {"method": ["a"], "sigma_s": [0.5], "budget": [30.0], "x": [120.0], "y": [180.0]}
    )
    empty = pd.DataFrame()
    tables = SweepTables(runs=runs, histories=empty, plan_times=empty, drills=drills)
    fig = plot_drill_positions(tables, bounds=((-100.0, 300.0), (50.0, 350.0)))
    a, b = fig.axes
    assert a.get_title() == "a: 1 drill" and b.get_title() == "b: 0 drills"
    assert a.get_xlim() == pytest.approx((-108.0, 308.0))
    np.testing.assert_allclose(a.collections[0].get_offsets(), [[120.0, 180.0]])
    plt.close(fig)
