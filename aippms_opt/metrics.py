"""Metrics of an episode, as docs/method.md §2 defines them.

Evaluation replays a method's observations, in order, into a fresh GP (squared-exponential kernel,
length scale 0.1, signal variance 1, zero prior mean) and predicts on the 101 x 101 evaluation grid
(spacing 0.01), comparing with the true map there (nearest lattice cell). On another domain
(``case["bounds"]``) the grid spans it and the length scale is 0.1 of its longer side. Histories
have one value per budget unit u = 0..floor(b): the value after every observation with
``budget_spent <= u``; the last value is carried to b.

All prefixes come from one Cholesky factorisation: with ``L L^T = K_oo + diag(noise)`` in the order
the readings were taken, the leading j x j block of ``L`` is the factor of the first j readings, so
with ``V = L^{-1} K_og`` and ``w = L^{-1} (y - m)`` the posterior after j readings is

    var_j = diag(K_gg) - sum_{i<j} V_i^2,        mean_j = m + sum_{i<j} w_i V_i,

which makes the whole history cost one triangular solve (docs/method.md §2's Tr(Sigma), RMSE and
EI).

* ``trace``: sum of posterior variances over the grid (prior value 10201 on 101 x 101);
* ``rmse``: root-mean-square error of the posterior mean against the true map on the grid;
* ``ei``: mean over the grid of the expected improvement (minimisation form) with ``y_min`` the
  smallest value observed so far (the prior mean before any reading);
* ``integrated_variance``: the posterior variance integrated over the domain in closed form
  (:mod:`aippms_opt.gp_integrated`; on the unit square the limit of ``trace / 101^2`` as the grid
  is refined), with ``integrated_variance_reduction`` its (max - min) / max;
* ``variance_reduction``: (max - min) / max of the trace history;
* ``n_drills``, ``drill_positions``, plan-time statistics and ``goal_reached``;
* with a learned or learned-mean belief (the record's settings say ``hyperparameters="learn"`` or
  a ``belief_mean`` other than ``"zero"``), also ``belief_variance_reduction`` and
  ``belief_final_rmse``: the same statistics under the model the belief learns from all the
  episode's readings (its kernel, signal variance, noise and mean; :func:`belief_metrics`).
  Variance reduction is a ratio, so under a belief whose signal variance follows the readings it
  is the same for a map in any units.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.linalg import solve_triangular

from aippms_opt.belief import LEGACY_KEYS, final_belief, split_belief_options
from aippms_opt.errors import BeliefError, RecordError
from aippms_opt.gp import SquaredExponential, cholesky_escalating, expected_improvement
from aippms_opt.gp_integrated import box_product_integral
from aippms_opt.gp_integrated import check_bounds as check_box
from aippms_opt.problems import UNIT_BOUNDS, check_bounds, domain_points, domain_scale, grid_indices

if TYPE_CHECKING:  # pragma: no cover
    from aippms_opt.record import EpisodeRecord

__all__ = [
    "EvaluationSettings",
    "DEFAULT_EVALUATION",
    "evaluation_grid",
    "lattice_value",
    "record_bounds",
    "domain_evaluation",
    "prefix_posteriors",
    "prefix_integrated_variance",
    "metric_histories",
    "variance_reduction",
    "episode_metrics",
    "belief_metrics",
]


@dataclass(frozen=True)
class EvaluationSettings:
    """How episodes are scored (docs/method.md §2 defaults)."""

    grid: int = 101
    length_scale: float = 0.1
    signal_variance: float = 1.0
    prior_mean: float = 0.0
    jitter: float = 1e-10
    goal_tolerance: float = 0.05

    def __post_init__(self) -> None:
        if not (isinstance(self.grid, (int, np.integer)) and self.grid >= 2):
            raise RecordError(f"evaluation grid must be an integer >= 2, got {self.grid!r}.")
        for name in ("length_scale", "signal_variance"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise RecordError(f"{name} must be finite and > 0, got {v!r}.")


DEFAULT_EVALUATION = EvaluationSettings()


def record_bounds(record: EpisodeRecord) -> tuple[tuple[float, float], tuple[float, float]]:
    """The domain of a record's world: ``case["bounds"]``, else the unit square."""
    bounds = record.case.get("bounds")
    return UNIT_BOUNDS if bounds is None else check_bounds(bounds)


def domain_evaluation(settings: EvaluationSettings, bounds: object) -> EvaluationSettings:
    """``settings`` with the length scale and the goal region in the domain's units: times the
    domain's longer side (unchanged on the unit square)."""
    scale = domain_scale(check_bounds(bounds))
    if scale == 1.0:
        return settings
    return replace(
        settings,
        length_scale=settings.length_scale * scale,
        goal_tolerance=settings.goal_tolerance * scale,
    )


def evaluation_grid(size: int = 101, bounds: object = None) -> np.ndarray:
    """The ``size`` x ``size`` grid over the unit square (or the domain ``bounds``),
    [size*size, 2], row k = (i, j) with k = i*size + j at (i/(size-1), j/(size-1))."""
    if bounds is not None and check_bounds(bounds) != UNIT_BOUNDS:
        return domain_points((size, size), check_bounds(bounds))
    g = np.linspace(0.0, 1.0, size)
    gx, gy = np.meshgrid(g, g, indexing="ij")
    return np.column_stack([gx.ravel(), gy.ravel()])


def lattice_value(true_map: np.ndarray, X: np.ndarray, bounds: object = None) -> np.ndarray:
    """Value of the nearest grid point of ``true_map`` [nx, ny] (spanning ``bounds``, default the
    unit square) at points ``X`` [k, 2].

    Ties (a point exactly half-way between two cells) go to the upper cell; coordinates are rounded
    to 9 decimals first so that 0.15 and 0.1 + 0.05 fall in the same cell.
    """
    true_map = np.asarray(true_map, dtype=float)
    domain = UNIT_BOUNDS if bounds is None else check_bounds(bounds)
    idx = grid_indices(np.asarray(X, dtype=float).reshape(-1, 2), true_map.shape, domain)
    return true_map[idx[:, 0], idx[:, 1]]


def _factor(
    kernel: SquaredExponential, X: np.ndarray, noise_var: np.ndarray, settings: EvaluationSettings
) -> np.ndarray:
    """Lower Cholesky factor of the observations' covariance, in the order they were taken."""
    K = kernel(X, X) + np.diag(noise_var + settings.jitter)
    try:  # the belief's own factorisation: the same jitter ladder as GPBelief
        L, _ = cholesky_escalating(
            K, settings.jitter, settings.signal_variance, what="the observation covariance"
        )
    except BeliefError as exc:
        raise RecordError(
            f"{exc} The record's observations are degenerate (check the noise variances)."
        ) from exc
    return L


def prefix_integrated_variance(
    X: np.ndarray,
    noise_var: np.ndarray,
    settings: EvaluationSettings = DEFAULT_EVALUATION,
    bounds: tuple[object, object] = (0.0, 1.0),
) -> np.ndarray:
    """The posterior variance integrated over the box ``bounds = (lo, hi)`` (numbers for a square,
    or one value per axis) after each prefix, ``[k+1]``.

    ``IV_j = s^2 |box| - tr(A_j^{-1} W_j)``; with ``Y = L^{-1} W L^{-T}`` the leading ``j x j``
    block of ``Y`` is ``L_j^{-1} W_j L_j^{-T}`` (``L^{-1}`` is lower triangular), so every prefix
    is a cumulative sum of ``diag(Y)``.
    """
    kernel = SquaredExponential(settings.length_scale, settings.signal_variance)
    box = check_box(bounds, 2)
    full = settings.signal_variance * float(np.prod(box[1] - box[0]))
    out = np.full(len(X) + 1, full)
    if len(X) == 0:
        return out
    L = _factor(kernel, np.asarray(X, dtype=float), noise_var, settings)
    W = box_product_integral(kernel, np.asarray(X, dtype=float), np.asarray(X, dtype=float), box)
    Z = solve_triangular(L, W, lower=True, check_finite=False)
    Y = solve_triangular(L, Z.T, lower=True, check_finite=False)
    out[1:] = np.maximum(full - np.cumsum(np.diag(Y)), 0.0)
    return out


def prefix_posteriors(
    X: np.ndarray,
    y: np.ndarray,
    noise_var: np.ndarray,
    grid: np.ndarray,
    settings: EvaluationSettings = DEFAULT_EVALUATION,
) -> tuple[np.ndarray, np.ndarray]:
    """Posterior mean and variance on ``grid`` after each prefix of the observations.

    Returns
    -------
    mean, var
        Arrays [k+1, g]; row j is the posterior after the first j observations (row 0: the prior).
    """
    kernel = SquaredExponential(settings.length_scale, settings.signal_variance)
    k = len(X)
    prior_var = kernel.diag(grid)
    mean = np.empty((k + 1, len(grid)))
    var = np.empty((k + 1, len(grid)))
    mean[0] = settings.prior_mean
    var[0] = prior_var
    if k == 0:
        return mean, var
    L = _factor(kernel, X, noise_var, settings)
    V = solve_triangular(L, kernel(X, grid), lower=True, check_finite=False)
    w = solve_triangular(L, y - settings.prior_mean, lower=True, check_finite=False)
    mean[1:] = settings.prior_mean + np.cumsum(w[:, None] * V, axis=0)
    var[1:] = np.maximum(prior_var - np.cumsum(V * V, axis=0), 0.0)
    return mean, var


def variance_reduction(trace: np.ndarray) -> float:
    """(max - min) / max of a Tr(Sigma) history: the paper's "up to 85%" statistic."""
    trace = np.asarray(trace, dtype=float)
    if trace.size == 0 or trace.max() <= 0:
        return 0.0
    return float((trace.max() - trace.min()) / trace.max())


def metric_histories(
    record: EpisodeRecord, settings: EvaluationSettings = DEFAULT_EVALUATION
) -> dict[str, np.ndarray]:
    """Tr(Sigma), RMSE and EI per budget unit 0..floor(b) of an episode record."""
    X, y, s, spent = record.observation_arrays()
    if np.any(np.diff(spent) < -1e-9):
        raise RecordError("observations' budget_spent must be non-decreasing (in execution order).")
    budget = record.budget
    if len(spent) and spent[-1] > budget + 1e-6:
        raise RecordError(
            f"the record spends {spent[-1]:.6g} energy units, more than its budget {budget:.6g}."
        )
    bounds = record_bounds(record)
    settings = domain_evaluation(settings, bounds)
    grid = evaluation_grid(settings.grid, bounds)
    truth = lattice_value(record.true_map, grid, bounds)
    mean, var = prefix_posteriors(X, y, s, grid, settings)
    trace_p = var.sum(axis=1)
    rmse_p = np.sqrt(np.mean((mean - truth) ** 2, axis=1))
    running_min = np.minimum.accumulate(y) if len(y) else np.zeros(0)
    y_min = np.concatenate([[settings.prior_mean], running_min])
    ei_p = np.array(
        [expected_improvement(mean[j], var[j], y_min[j]).mean() for j in range(len(y_min))]
    )
    (x0, x1), (y0, y1) = bounds
    iv_p = prefix_integrated_variance(X, s, settings, ((x0, y0), (x1, y1)))
    units = np.arange(int(np.floor(budget + 1e-9)) + 1, dtype=float)
    # number of observations taken with budget_spent <= u (tolerate float round-off)
    counts = np.searchsorted(spent, units + 1e-9, side="right")
    return {
        "budget": units,
        "trace": trace_p[counts],
        "rmse": rmse_p[counts],
        "ei": ei_p[counts],
        "integrated_variance": iv_p[counts],
    }


def episode_metrics(
    record: EpisodeRecord, settings: EvaluationSettings = DEFAULT_EVALUATION
) -> dict[str, Any]:
    """Every metric of docs/method.md §2 for one record, as plain JSON-ready values."""
    h = metric_histories(record, settings)
    settings = domain_evaluation(settings, record_bounds(record))
    traj = record.trajectory
    goal = np.asarray(record.case.get("goal", (1.0, 1.0)), dtype=float)
    goal_reached = bool(len(traj) and np.linalg.norm(traj[-1] - goal) <= settings.goal_tolerance)
    times = np.asarray(record.plan_times, dtype=float)
    extra = belief_metrics(record, settings) if _belief_learned(record) else {}
    return extra | {
        "trace": h["trace"].tolist(),
        "rmse": h["rmse"].tolist(),
        "ei": h["ei"].tolist(),
        "integrated_variance": h["integrated_variance"].tolist(),
        "variance_reduction": variance_reduction(h["trace"]),
        "integrated_variance_reduction": variance_reduction(h["integrated_variance"]),
        "final_trace": float(h["trace"][-1]),
        "final_rmse": float(h["rmse"][-1]),
        "final_ei": float(h["ei"][-1]),
        "n_drills": record.n_drills,
        "drill_positions": [traj[d].tolist() for d in record.drills],
        "drill_fractions": [d / max(len(traj) - 1, 1) for d in record.drills],
        "budget_spent": record.budget_spent,
        "goal_reached": goal_reached,
        "goal_distance": float(np.linalg.norm(traj[-1] - goal)) if len(traj) else None,
        "plan_time_mean": float(times.mean()) if times.size else 0.0,
        "plan_time_median": float(np.median(times)) if times.size else 0.0,
        "plan_time_p90": float(np.percentile(times, 90)) if times.size else 0.0,
        "plan_time_max": float(times.max()) if times.size else 0.0,
    }


def _belief_learned(record: EpisodeRecord) -> bool:
    """Whether the record's belief was learned or had a learned mean (its settings say so)."""
    st = record.settings
    return st.get("hyperparameters") == "learn" or st.get("belief_mean", "zero") != "zero"


def belief_metrics(
    record: EpisodeRecord, settings: EvaluationSettings = DEFAULT_EVALUATION
) -> dict[str, float]:
    """Variance reduction and final RMSE under the belief's model (module docstring).

    The model is :func:`aippms_opt.belief.final_belief` of the record's belief settings (its
    ``settings``) on all the record's readings: with ``hyperparameters="learn"`` the kernel,
    signal variance, noise and mean learned from them all; otherwise the fixed kernel with the
    mean model's GLS coefficients. The readings are replayed in order for the variance history.
    """
    bounds = record_bounds(record)
    settings = domain_evaluation(settings, bounds)
    grid = evaluation_grid(settings.grid, bounds)
    truth = lattice_value(record.true_map, grid, bounds)
    X, y, s, spent = record.observation_arrays()
    belief_settings, _ = split_belief_options(
        {k: v for k, v in record.settings.items() if k in LEGACY_KEYS or k.startswith("belief_")}
    )
    belief = final_belief(
        belief_settings,
        X,
        y,
        s,
        scale=domain_scale(bounds),
        sensor_noise=float(record.case["sigma_s"]) ** 2,
        seed=int(record.case["seed"]),
    )
    kernel = belief.kernel
    prior = kernel.diag(grid)
    trace = np.full(len(X) + 1, float(prior.sum()))
    if len(X):
        V = solve_triangular(belief.cholesky, kernel.matrix(X, grid), lower=True)
        trace[1:] = np.maximum(prior - np.cumsum(V * V, axis=0), 0.0).sum(axis=1)
    mean = belief.predict(grid)[0]
    units = np.arange(int(np.floor(record.budget + 1e-9)) + 1, dtype=float)
    counts = np.searchsorted(spent, units + 1e-9, side="right")
    return {
        "belief_variance_reduction": variance_reduction(trace[counts]),
        "belief_final_rmse": float(np.sqrt(np.mean((mean - truth) ** 2))),
    }
