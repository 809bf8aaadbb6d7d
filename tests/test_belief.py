"""The belief's mean models, every hyperparameter learned online, any units, typed settings.

References: scikit-learn's GaussianProcessRegressor (a constant-mean fit is the zero-mean fit of
the readings less the learned constant, so scikit-learn on ``y - beta`` must find the same kernel,
likelihood and predictions), closed-form GLS, a brute-force maximisation over the constant, a
known noise recovered from GP draws.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy.optimize import minimize_scalar
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF
from sklearn.gaussian_process.kernels import ConstantKernel as C

from aippms_opt.belief import BeliefLayer, BeliefMismatchWarning, BeliefSettings
from aippms_opt.cli import main
from aippms_opt.errors import BeliefError, PlannerError
from aippms_opt.gp import GPBelief, SquaredExponential
from aippms_opt.hyper import HyperparameterBoundWarning, log_marginal_likelihood
from aippms_opt.problems import RoverProblem
from aippms_opt.simulate import HyperparameterSettings, run_episode


def _data(k=40, noise=0.01, offset=3.0, seed=1):
    rng = np.random.default_rng(seed)
    X = rng.uniform(0, 1, (k, 2))
    f = offset + np.sin(6 * X[:, 0]) + np.cos(4 * X[:, 1])
    return X, f + np.sqrt(noise) * rng.standard_normal(k)


@pytest.mark.parametrize("normalise", [False, True])
def test_constant_mean_fit_equals_scikit_learn_on_the_centred_readings(normalise):
    X, y = _data()
    belief = GPBelief(SquaredExponential(0.1, 1.0), mean="constant")
    belief.add_many(X, y, 0.01)
    fit = belief.fit_hyperparameters(restarts=2, rng=0, normalise=normalise)
    (beta,) = fit.mean_coefficients
    gpr = GaussianProcessRegressor(
        C(1.0, (1e-2, 1e2)) * RBF(0.1, (1e-2, 1e1)),
        alpha=0.01 + belief.jitter,
        n_restarts_optimizer=2,
        random_state=0,
    ).fit(X, y - beta)
    assert fit.log_marginal_likelihood == pytest.approx(
        gpr.log_marginal_likelihood_value_, abs=1e-5
    )
    theta_sk = np.exp(gpr.kernel_.theta)
    assert fit.variance == pytest.approx(theta_sk[0], rel=2e-3)
    assert fit.length_scale == pytest.approx(theta_sk[1], rel=2e-3)
    mean, var = belief.predict(X[:6])
    m_sk, s_sk = gpr.predict(X[:6], return_std=True)
    np.testing.assert_allclose(mean, m_sk + beta, atol=1e-5)
    np.testing.assert_allclose(var, s_sk**2, atol=1e-5)
    # the belief's own GLS constant is the fit's, and it maximises the likelihood in the constant
    assert belief.mean_coefficients[0] == pytest.approx(beta, rel=1e-7)
    theta = np.log([fit.length_scale, fit.variance])
    noise = np.full(len(y), 0.01)

    def neg(c):
        return -log_marginal_likelihood(theta, X, y - c, noise, 1e-10, None, fit.kernel)[0]

    brute = minimize_scalar(neg, bounds=(0.0, 6.0), method="bounded", options={"xatol": 1e-10})
    assert brute.x == pytest.approx(beta, abs=1e-6)


def test_normalising_does_not_move_the_optimum_and_follows_the_units():
    X, y = _data()
    fits = []
    for scale in (1.0, 2500.0):
        belief = GPBelief(SquaredExponential(0.1, scale**2), mean="constant")
        belief.add_many(X, scale * y, 0.01 * scale**2)
        fits.append(
            belief.fit_hyperparameters(
                restarts=2,
                rng=0,
                normalise=True,
                variance_bounds=(1e-2 * scale**2, 1e2 * scale**2),
            )
        )
    a, b = fits
    # the same optimum up to L-BFGS-B's stopping tolerance (the two runs' last digits differ)
    assert b.length_scale == pytest.approx(a.length_scale, rel=1e-6)
    assert b.variance == pytest.approx(2500.0**2 * a.variance, rel=1e-6)
    assert b.mean_coefficients[0] == pytest.approx(2500.0 * a.mean_coefficients[0], rel=1e-6)


def test_linear_mean_is_the_closed_form_gls_and_incremental_equals_batch():
    rng = np.random.default_rng(3)
    X = rng.uniform(0, 1, (30, 2))
    y = 1.0 + 2.0 * X[:, 0] - 0.5 * X[:, 1] + 0.1 * rng.standard_normal(30)
    kernel = SquaredExponential(0.2, 0.3)
    batch = GPBelief(kernel, mean="linear")
    batch.add_many(X, y, 0.01)
    inc = GPBelief(kernel, mean="linear")
    for i in range(0, 30, 7):
        inc.add_many(X[i : i + 7], y[i : i + 7], 0.01)
    A = kernel(X, X) + np.diag(np.full(30, 0.01 + 1e-10))
    H = np.column_stack([np.ones(30), X])
    Ai = np.linalg.inv(A)
    beta = np.linalg.solve(H.T @ Ai @ H, H.T @ Ai @ y)
    np.testing.assert_allclose(batch.mean_coefficients, beta, rtol=1e-8)
    np.testing.assert_allclose(inc.mean_coefficients, beta, rtol=1e-8)
    Q = rng.uniform(0, 1, (10, 2))
    Hq = np.column_stack([np.ones(10), Q])
    dense = Hq @ beta + kernel(Q, X) @ Ai @ (y - H @ beta)
    np.testing.assert_allclose(batch.predict(Q)[0], dense, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(inc.predict(Q)[0], dense, rtol=1e-8, atol=1e-10)
    # the plug-in mean leaves the posterior variance the zero-mean one
    zero = GPBelief(kernel)
    zero.add_many(X, y, 0.01)
    np.testing.assert_allclose(batch.predict(Q)[1], zero.predict(Q)[1], rtol=1e-12)
    # the whitened residual's squares are the sequential standardised errors
    assert np.sum(batch.whitened_residual**2) == pytest.approx(
        float((y - H @ beta) @ Ai @ (y - H @ beta)), rel=1e-8
    )


def test_learned_noise_recovers_a_known_noise_on_400_readings():
    rng = np.random.default_rng(7)
    X = rng.uniform(0, 1, (400, 2))
    truth = SquaredExponential(0.15, 0.5)
    f = np.linalg.cholesky(truth(X, X) + 1e-8 * np.eye(400)) @ rng.standard_normal(400)
    noise = 0.04
    y = 2.0 + f + np.sqrt(noise) * rng.standard_normal(400)
    belief = GPBelief(SquaredExponential(0.1, 1.0), mean="constant")
    belief.add_many(X, y, 0.25)  # a wrong nominal noise, learned back
    fit = belief.fit_hyperparameters(learn_noise=True, restarts=1, normalise=True)
    assert fit.noise_var == pytest.approx(noise, rel=0.2)
    assert belief.learned_noise == fit.noise_var
    assert fit.length_scale == pytest.approx(0.15, rel=0.25)


def test_a_fit_on_a_bound_names_the_parameter_and_the_bound():
    X, y = _data(k=20)
    belief = GPBelief(SquaredExponential(0.1, 1.0), mean="constant")
    belief.add_many(X, 1000.0 * y, 0.01)
    with pytest.warns(HyperparameterBoundWarning, match=r"upper bound of variance \(10\)"):
        fit = belief.fit_hyperparameters(variance_bounds=(0.01, 10.0), warn_at_bounds=True)
    assert ("variance", "upper", 10.0) in [(n, s, round(v, 9)) for n, s, v in fit.at_bounds]
    with pytest.raises(BeliefError, match="mean must be one of"):
        GPBelief(mean="quadratic")


# -------------------------------------------------------------------------------- settings


def test_belief_settings_validate_once_and_keep_the_old_keys():
    with pytest.raises(PlannerError, match="'fixed' or 'learn'"):
        BeliefSettings(hyperparameters="sometimes")
    with pytest.raises(PlannerError, match="mean must be one of"):
        BeliefSettings(mean="cubic")
    with pytest.raises(PlannerError, match="refit_every must be an integer >= 1"):
        BeliefSettings(refit_every=0)
    with pytest.raises(PlannerError, match="unknown belief setting 'colour'"):
        BeliefSettings.from_dict({"colour": 1})
    old = {"hyperparameters": "learn", "refit_every": 4, "belief_length_scale": 0.2, "n": 3}
    settings, rest = HyperparameterSettings.split(old)
    assert settings == BeliefSettings(hyperparameters="learn", refit_every=4, length_scale=0.2)
    assert rest == {"n": 3}
    new = BeliefSettings(hyperparameters="learn", mean="constant", learn_noise=True)
    assert new.to_options() == {
        "hyperparameters": "learn",
        "belief_mean": "constant",
        "belief_learn_noise": True,
    }
    assert BeliefSettings.split(new.to_options())[0] == new
    assert BeliefSettings.split({"belief": new.to_dict()})[0] == new


def test_run_episode_takes_the_settings_once_and_records_them():
    p = RoverProblem(budget=20, sigma_s=0.1, seed=2)
    settings = BeliefSettings(hyperparameters="learn", mean="constant", learn_noise=True)
    r = run_episode(p, "random", belief_settings=settings)
    same = run_episode(p, "random", planner_settings=settings.to_options())
    assert r.hyperparameters == same.hyperparameters
    assert r.settings["belief_mean"] == "constant" and r.settings["hyperparameters"] == "learn"
    last = r.hyperparameters[-1]
    assert {"noise", "mean", "mean_model", "length_scale", "variance"} <= set(last)
    assert last["mean_model"] == "constant" and last["noise"] != 0.01  # learned
    assert any(e["refit"] for e in r.hyperparameters)
    assert "belief_variance_reduction" in r.metrics and "belief_final_rmse" in r.metrics
    with pytest.raises(PlannerError, match="given twice"):
        run_episode(
            p,
            "random",
            planner_settings={"hyperparameters": "learn", "refit_every": 3},
            belief_settings=settings,
        )


def test_refit_policy_every_k_readings_and_on_misfit():
    p = RoverProblem(budget=30, sigma_s=0.1, seed=4)
    facts = p.make_facts()
    layer = BeliefLayer(BeliefSettings(hyperparameters="learn", refit_every=50), facts, None)
    belief = layer.make_belief()
    rng = np.random.default_rng(0)
    X = rng.uniform(0, 1, (20, 2))
    belief.add_many(X[:3], 0.4 + 0.1 * rng.standard_normal(3), 0.01)
    assert layer.refit_due(belief)  # the first fit as soon as min_readings are in
    layer.refit(belief)
    for x, c in zip(X[3:6], (0.8, -1.1, 1.0), strict=True):  # readings the model expects
        m, v = belief.predict(x[None])
        belief.add(x, float(m[0] + c * np.sqrt(v[0] + 0.01)), 0.01)
    assert not layer.refit_due(belief)
    belief.add_many(X[6:7], [belief.predict(X[6:7])[0][0] + 50.0], 0.01)  # a surprise
    assert layer.refit_due(belief)
    off = BeliefLayer(
        BeliefSettings(hyperparameters="learn", refit_every=50, refit_on_misfit=False), facts, None
    )
    off.last_fit = 6
    assert not off.refit_due(belief)


def test_the_first_learned_prior_follows_the_sensor_noise():
    unit = RoverProblem(budget=20, sigma_s=0.1, seed=0).make_facts()
    metres = RoverProblem(budget=20, sigma_s=80.0, seed=0).make_facts()
    learn = BeliefSettings(hyperparameters="learn")
    assert BeliefLayer(learn, unit, None).initial_variance == pytest.approx(1.0)
    assert BeliefLayer(learn, metres, None).initial_variance == pytest.approx(100 * 80.0**2)
    assert BeliefLayer(BeliefSettings(), metres, None).initial_variance == 1.0


def _metres_and_unit(tmp_path):
    rng = np.random.default_rng(5)
    values = rng.uniform(0, 1, (12, 12)).cumsum(axis=0).cumsum(axis=1)
    lo, hi = values.min(), values.max()
    metres = 236.0 + (values - lo) / (hi - lo) * 796.0  # an elevation range in metres
    np.save(tmp_path / "m.npy", metres)
    np.save(tmp_path / "u.npy", (metres - metres.min()) / (metres.max() - metres.min()))
    bounds = [[0.0, 3000.0], [0.0, 3000.0]]
    common = {"budget": 20, "seed": 3, "bounds": bounds, "goal": None, "max_speed": 300.0}
    return (
        RoverProblem(field=str(tmp_path / "m.npy"), sigma_s=79.6, **common),
        RoverProblem(field=str(tmp_path / "u.npy"), sigma_s=0.1, **common),
    )


@pytest.mark.parametrize("mean", ["zero", "constant", "linear"])
def test_a_rescaled_belief_is_the_belief_of_the_rescaled_readings(mean):
    X, y = _data(k=25)
    noise = np.r_[np.full(20, 0.01), np.full(5, 1e-9)]
    belief = GPBelief(SquaredExponential(0.2, 0.7), prior_mean=0.3, mean=mean)
    belief.add_many(X, y, noise)
    belief.learned_noise = 0.02
    c = 37.5
    view = belief.rescaled(c)
    # the independent reference: a fresh belief on the readings divided by c
    ref = GPBelief(SquaredExponential(0.2, 0.7 / c**2), prior_mean=0.3 / c, jitter=1e-10 / c**2)
    ref = GPBelief(ref.kernel, prior_mean=ref.prior_mean, jitter=ref.jitter, mean=mean)
    ref.add_many(X, y / c, noise / c**2)
    Xq = np.random.default_rng(0).uniform(size=(30, 2))
    for got, want in zip(view.predict(Xq, True), ref.predict(Xq, True), strict=True):
        np.testing.assert_allclose(got, want, rtol=1e-7, atol=1e-12 * np.abs(want).max())
    np.testing.assert_allclose(view.whitened_residual, ref.whitened_residual, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(view.mean_coefficients, ref.mean_coefficients, rtol=1e-7)
    assert view.kernel.variance == pytest.approx(0.7 / c**2, rel=1e-12)
    assert view.learned_noise == pytest.approx(0.02 / c**2, rel=1e-12)
    # the belief itself is untouched, and the view conditions on like any belief
    np.testing.assert_array_equal(belief.y, y)
    view.add(np.array([0.5, 0.5]), 0.1, 1e-4)
    assert view.n_obs == 26 and belief.n_obs == 25
    with pytest.raises(BeliefError, match="scale must be > 0"):
        belief.rescaled(0.0)


@pytest.mark.parametrize(
    "method", ["random", "lawnmower", "mcts-dpw", "ergodic-gp", "gp-pto", "gp-pto-joint"]
)
def test_a_map_in_metres_reads_the_same_places_as_the_rescaled_map(tmp_path, method):
    in_metres, rescaled = _metres_and_unit(tmp_path)
    settings = BeliefSettings(hyperparameters="learn", mean="constant")
    a = run_episode(in_metres, method, belief_settings=settings)
    b = run_episode(rescaled, method, belief_settings=settings)
    assert a.drills == b.drills
    # the fits agree to L-BFGS-B's tolerance (1e-6), the continuous plans (GP-PTO's 50 descent
    # steps per call) to 2e-5 of the side: 1e-4 of it here
    np.testing.assert_allclose(a.trajectory, b.trajectory, rtol=0, atol=0.3)
    # the same variance reduction under the learned model (acceptance: within 1 point; 0.01 here)
    assert a.metrics["belief_variance_reduction"] == pytest.approx(
        b.metrics["belief_variance_reduction"], abs=1e-4
    )
    assert a.hyperparameters[-1]["length_scale"] == pytest.approx(
        b.hyperparameters[-1]["length_scale"], rel=1e-4
    )


def test_a_fixed_belief_on_a_map_in_metres_warns(tmp_path):
    in_metres, rescaled = _metres_and_unit(tmp_path)
    with pytest.warns(BeliefMismatchWarning, match="--hyperparameters learn --belief-mean"):
        run_episode(in_metres, "random")
    with warnings.catch_warnings():
        warnings.simplefilter("error", BeliefMismatchWarning)
        run_episode(rescaled, "random")
        run_episode(RoverProblem(budget=30, sigma_s=1.0, seed=1), "random")


def test_cli_belief_flags(tmp_path, capsys):
    code = main(
        ["run", "--method", "random", "--budget", "20", "--sigma", "0.1", "--no-plot"]
        + ["--hyperparameters", "learn", "--belief-mean", "constant", "--learn-noise"]
        + ["--out", str(tmp_path)]
    )
    assert code == 0
    from aippms_opt.record import EpisodeRecord

    record = EpisodeRecord.load(tmp_path / "episode.json")
    assert record.settings["belief_mean"] == "constant"
    assert record.settings["belief_learn_noise"] is True
    capsys.readouterr()
    code = main(["run", "--method", "random", "--belief-variance", "-1", "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert code == 2 and "variance must be a finite number > 0" in err


@pytest.mark.parametrize("method", ["gp-pto", "gp-pto-joint"])
def test_the_planners_objective_follows_the_beliefs_signal_variance(method):
    from aippms_opt.optim import SingleIntegrator
    from aippms_opt.planners import make_planner
    from aippms_opt.planners.gp_pto import straight_controls

    problem = RoverProblem(budget=30.0, sigma_s=0.5, seed=1)
    facts = problem.make_facts()
    planner = make_planner(method)
    planner.reset(facts, problem.planner_rng())
    rng = np.random.default_rng(1)
    X, y = rng.uniform(size=(4, 2)), rng.normal(size=4)
    x0 = np.array([0.3, 0.2])
    u = straight_controls(x0, np.asarray(facts.goal), 8, 0.1)
    x = SingleIntegrator(h=1.0, max_speed=facts.max_speed).rollout(x0, u)
    values = []
    for s2 in (1.0, 4.0):
        belief = GPBelief(SquaredExponential(0.1, s2))
        belief.add_many(X, y, 0.25)
        term = planner.build_objective(facts, belief, ())["variance"]
        # the independent reference: the belief conditioned on the path's readings, predicted
        post = belief.conditioned(x[1:], np.zeros(len(x) - 1), np.full(len(x) - 1, 0.25))
        if method == "gp-pto":  # the lattice trace
            dense = float(post.predict(facts.lattice)[1].sum())
            assert term.value(x, u) == pytest.approx(term.q * dense, rel=1e-9)
        else:  # the integral over the unit square: a 300 x 300 midpoint rule
            g = (np.arange(300) + 0.5) / 300
            grid = np.column_stack([np.repeat(g, 300), np.tile(g, 300)])
            dense = float(post.predict(grid)[1].mean())
            assert term.value(x, u) == pytest.approx(term.q * dense, rel=1e-4)
        values.append(dense)
    # a larger signal variance against the same noise: each reading is worth more, but the prior
    # is 4 times larger, so the trace grows (by less than 4 times)
    assert values[0] < values[1] < 4 * values[0]


def test_the_planners_value_readings_with_the_beliefs_learned_noise():
    from aippms_opt.optim import SingleIntegrator
    from aippms_opt.planners import make_planner
    from aippms_opt.planners.base import noise_variances
    from aippms_opt.planners.coverage import CoverageSettings, best_coverage
    from aippms_opt.planners.gp_pto import straight_controls

    problem = RoverProblem(budget=30.0, sigma_s=0.5, seed=1)
    facts = problem.make_facts()
    rng = np.random.default_rng(2)
    X, y = rng.uniform(size=(4, 2)), rng.normal(size=4)
    belief = GPBelief(SquaredExponential(0.1, 1.0))
    belief.add_many(X, y, 0.25)
    assert noise_variances(facts, belief) == (0.25, facts.drill.noise_var)
    belief.learned_noise = 0.04  # as a fit with learn_noise leaves it
    assert noise_variances(facts, belief) == (0.04, facts.drill.noise_var)
    # GP-PTO's variance term: the lattice trace after readings of noise 0.04, not the sensor's 0.25
    planner = make_planner("gp-pto")
    planner.reset(facts, problem.planner_rng())
    x0 = np.array([0.3, 0.2])
    u = straight_controls(x0, np.asarray(facts.goal), 8, 0.1)
    x = SingleIntegrator(h=1.0, max_speed=facts.max_speed).rollout(x0, u)
    term = planner.build_objective(facts, belief, ())["variance"]
    post = belief.conditioned(x[1:], np.zeros(len(x) - 1), np.full(len(x) - 1, 0.04))
    dense = float(post.predict(facts.lattice)[1].sum())
    assert term.value(x, u) == pytest.approx(term.q * dense, rel=1e-9)
    # the lawnmower's pattern choice: every candidate valued with the learned noise
    best, scored = best_coverage(
        "lawnmower", facts, belief, x0, 20, CoverageSettings(variance_objective="lattice")
    )
    for c in scored[:3]:
        ref = belief.conditioned(c.points, np.zeros(20), np.full(20, 0.04))
        assert c.value == pytest.approx(float(ref.predict(facts.lattice)[1].sum()), rel=1e-9)


def test_a_fields_units_reach_the_record_and_the_colour_bars(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    from aippms_opt.plotting import plot_episode, value_units
    from aippms_opt.problems import field_from_array, load_field

    rng = np.random.default_rng(4)
    values = 236.0 + 796.0 * rng.uniform(size=(12, 12))
    field = field_from_array(values, bounds=((0.0, 3000.0), (0.0, 3000.0)), units="m")
    path = field.save(tmp_path / "dem.npz")
    assert load_field(path).units == "m"  # kept in the file
    assert load_field(path, units="ft").units == "ft"  # or given
    assert load_field(path).with_bounds(((0.0, 1.0), (0.0, 1.0))).units == "m"
    assert field.normalised().units == ""  # rescaled values are in no unit
    problem = RoverProblem(
        budget=20, sigma_s=79.6, seed=1, field=str(path), goal=None, max_speed=300.0
    )
    assert problem.make_world().field.units == "m"
    record = run_episode(
        problem, "random", belief_settings=BeliefSettings(hyperparameters="learn", mean="constant")
    )
    assert record.case["field_units"] == "m" and value_units(record) == "m"
    fig = plot_episode(record)
    truth = fig.axes[0].images[0]
    # the true map's colour scale covers its whole range (236 to 1032 m here), labelled in metres
    lo, hi = truth.get_clim()
    assert lo <= values.min() and hi >= values.max()
    labels = [ax.get_ylabel() for ax in fig.axes if ax.get_ylabel()]
    assert "m" in labels
    plt.close(fig)
    # a field without units keeps the records as they were
    plain = run_episode(RoverProblem(budget=15, sigma_s=0.1, seed=1), "random")
    assert "field_units" not in plain.case
