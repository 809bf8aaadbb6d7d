"""The episode record (JSON contract) and the metrics of docs/method.md §2 on hand-made records."""

from __future__ import annotations

import json

import numpy as np
import pytest

from aippms_opt.errors import RecordError
from aippms_opt.metrics import (
    EvaluationSettings,
    episode_metrics,
    evaluation_grid,
    lattice_value,
    metric_histories,
    prefix_posteriors,
    variance_reduction,
)
from aippms_opt.record import EpisodeRecord, Observation

N = 11


def _record(observations, trajectory, drills=(), budget=10.0, true_map=None):
    true_map = np.zeros((N, N)) if true_map is None else true_map
    return EpisodeRecord(
        method="hand",
        case={"budget": budget, "sigma_s": 0.5, "seed": 0},
        true_map=true_map,
        observations=observations,
        trajectory=np.asarray(trajectory, dtype=float),
        drills=list(drills),
        plan_times=[0.01] * len(observations),
    )


def test_prior_trace_is_grid_size():
    rec = _record([], [[0.0, 0.0]], budget=5)
    h = metric_histories(rec)
    assert h["trace"].shape == (6,)
    np.testing.assert_allclose(h["trace"], 101 * 101)
    assert variance_reduction(h["trace"]) == 0.0


def test_one_exact_drill_at_a_cell():
    # one drill (noise 1e-9) at (0.5, 0.5) after 4 energy units: the trace drops by
    # sum_g k(x, g)^2 / (1 + 1e-9), which for l = 0.1 on a 0.01 grid is ~ pi l^2 / h^2 = 314.16
    x = (0.5, 0.5)
    obs = [Observation(x, 0.0, 1e-9, "drill", 4.0)]
    rec = _record(obs, [[0.4, 0.5], x], drills=[1], budget=10)
    h = metric_histories(rec)
    grid = evaluation_grid(101)
    d2 = np.sum((grid - np.array(x)) ** 2, axis=1)
    drop = np.sum(np.exp(-d2 / 0.1**2)) / (1 + 1e-9 + 1e-10)
    np.testing.assert_allclose(h["trace"][:4], 10201.0)
    np.testing.assert_allclose(h["trace"][4:], 10201.0 - drop, rtol=1e-9)
    assert abs(drop - np.pi * 0.01 / 1e-4) < 0.5
    m = episode_metrics(rec)
    assert m["n_drills"] == 1
    assert m["drill_positions"] == [[0.5, 0.5]]
    np.testing.assert_allclose(m["variance_reduction"], drop / 10201.0)
    # zero map, exact zero reading: the posterior mean is exactly the truth
    np.testing.assert_allclose(m["final_rmse"], 0.0, atol=1e-12)


def test_rmse_of_prior_is_rms_of_map():
    rng = np.random.default_rng(1)
    tm = np.round(rng.uniform(0, 0.9, (N, N)), 1)
    rec = _record([], [[0.0, 0.0]], true_map=tm, budget=2)
    truth = lattice_value(tm, evaluation_grid(101))
    h = metric_histories(rec)
    np.testing.assert_allclose(h["rmse"], np.sqrt(np.mean(truth**2)))


def test_lattice_value_orientation_and_ties():
    tm = np.zeros((N, N))
    tm[3, 7] = 1.0  # the cell at x = 0.3, y = 0.7
    assert lattice_value(tm, [[0.3, 0.7]])[0] == 1.0
    assert lattice_value(tm, [[0.7, 0.3]])[0] == 0.0
    assert lattice_value(tm, [[0.34, 0.66]])[0] == 1.0
    # half-way points go to the upper cell, whatever the float round-off
    assert lattice_value(tm, [[0.25, 0.65]])[0] == 1.0
    assert lattice_value(tm, [[0.1 + 0.15, 0.6 + 0.05]])[0] == 1.0
    assert lattice_value(tm, [[0.35, 0.75]])[0] == 0.0


def test_prefix_posteriors_match_sklearn():
    sklearn = pytest.importorskip("sklearn.gaussian_process")
    from sklearn.gaussian_process.kernels import RBF, ConstantKernel

    rng = np.random.default_rng(0)
    X = rng.uniform(0, 1, (12, 2))
    y = rng.normal(size=12)
    s = rng.choice([1e-9, 0.25, 1.0], size=12)
    Xq = rng.uniform(0, 1, (30, 2))
    mean, var = prefix_posteriors(X, y, s, Xq, EvaluationSettings(jitter=0.0))
    for j in (1, 5, 12):
        gp = sklearn.GaussianProcessRegressor(
            ConstantKernel(1.0, "fixed") * RBF(0.1, "fixed"), alpha=s[:j], optimizer=None
        ).fit(X[:j], y[:j])
        mu, sd = gp.predict(Xq, return_std=True)
        np.testing.assert_allclose(mean[j], mu, atol=1e-6)
        np.testing.assert_allclose(var[j], sd**2, atol=1e-6)


def test_histories_carry_last_value_and_step_with_budget():
    obs = [
        Observation((0.1, 0.0), 0.2, 0.25, "spectrometer", 1.0),
        Observation((0.2, 0.0), 0.1, 0.25, "spectrometer", 2.0),
        Observation((0.2, 0.0), 0.1, 1e-9, "drill", 5.0),
    ]
    rec = _record(obs, [[0, 0], [0.1, 0], [0.2, 0], [0.2, 0]], drills=[3], budget=8)
    h = metric_histories(rec)
    assert len(h["trace"]) == 9
    assert np.all(np.diff(h["trace"]) <= 1e-9)  # variance never grows with more readings
    np.testing.assert_allclose(h["trace"][2], h["trace"][4])  # nothing between 2 and 5
    np.testing.assert_allclose(h["trace"][5:], h["trace"][5])  # carried to b
    assert h["trace"][5] < h["trace"][4]


def test_ei_history_matches_closed_form():
    from scipy.stats import norm

    obs = [Observation((0.5, 0.5), 0.3, 0.25, "spectrometer", 1.0)]
    rec = _record(obs, [[0.45, 0.5], [0.5, 0.5]], budget=2)
    h = metric_histories(rec)
    grid = evaluation_grid(101)
    mean, var = prefix_posteriors(*rec.observation_arrays()[:3], grid)
    sd = np.sqrt(var[1])
    z = (0.3 - mean[1]) / sd
    ei = (0.3 - mean[1]) * norm.cdf(z) + sd * norm.pdf(z)
    np.testing.assert_allclose(h["ei"][1], ei.mean(), rtol=1e-9)


def test_json_round_trip_keeps_contract_keys(tmp_path):
    tm = np.arange(N * N, dtype=float).reshape(N, N) / 100
    obs = [Observation((0.1, 0.0), 0.2, 0.25, "spectrometer", 1.0)]
    rec = _record(obs, [[0, 0], [0.1, 0]], true_map=tm, budget=3)
    rec.metrics = episode_metrics(rec)
    path = rec.save(tmp_path / "sub" / "episode.json")
    data = json.loads(path.read_text())
    for key in (
        "method",
        "case",
        "true_map",
        "observations",
        "trajectory",
        "drills",
        "plan_times",
        "metrics",
    ):
        assert key in data
    assert set(data["case"]) >= {"budget", "sigma_s", "seed"}
    assert data["true_map"][2][5] == tm[2, 5]
    assert set(data["observations"][0]) == {"x", "value", "noise_var", "sensor", "budget_spent"}
    assert set(data["metrics"]) >= {"trace", "rmse", "ei", "variance_reduction"}
    back = EpisodeRecord.load(path)
    np.testing.assert_array_equal(back.true_map, tm)
    assert back.observations == rec.observations
    assert back.metrics == json.loads(json.dumps(rec.metrics))
    assert not list(path.parent.glob(".*tmp"))  # atomic write leaves no temp file


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(x=(0.0,), value=0.0, noise_var=0.1, sensor="drill", budget_spent=1), "two finite"),
        (dict(x=(0, 0), value=np.nan, noise_var=0.1, sensor="drill", budget_spent=1), "value"),
        (dict(x=(0, 0), value=0.0, noise_var=-1, sensor="drill", budget_spent=1), "noise_var"),
        (dict(x=(0, 0), value=0.0, noise_var=0.1, sensor="laser", budget_spent=1), "sensor"),
        (dict(x=(0, 0), value=0.0, noise_var=0.1, sensor="drill", budget_spent=-1), "budget"),
    ],
)
def test_bad_observation(kwargs, match):
    with pytest.raises(RecordError, match=match):
        Observation(**kwargs)


def test_bad_records(tmp_path):
    with pytest.raises(RecordError, match="2-D"):
        _record([], [[0, 0]], true_map=np.zeros(4))
    with pytest.raises(RecordError, match="drill indices"):
        _record([], [[0, 0]], drills=[3])
    with pytest.raises(RecordError, match="missing keys"):
        EpisodeRecord.from_dict({"method": "x"})
    with pytest.raises(RecordError, match="no episode record"):
        EpisodeRecord.load(tmp_path / "nope.json")
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(RecordError, match="not valid JSON"):
        EpisodeRecord.load(tmp_path / "bad.json")
    over = [Observation((0.1, 0.0), 0.2, 0.25, "spectrometer", 12.0)]
    with pytest.raises(RecordError, match="more than its budget"):
        metric_histories(_record(over, [[0, 0], [0.1, 0]], budget=10))


def test_saved_records_get_the_usual_file_mode(tmp_path):
    import os
    import stat

    rec = _record([], [[0, 0]], budget=2)
    path = rec.save(tmp_path / "episode.json")
    mode = stat.S_IMODE(os.stat(path).st_mode)
    umask = os.umask(0)
    os.umask(umask)
    assert mode == 0o666 & ~umask
