"""The belief layer of the simulator: how the planning belief is built and learned online.

:class:`BeliefSettings` is the one typed, validated description of the planning belief (kernel
family and initial values, mean model, fixed or learned hyperparameters, the refit policy and the
fit's bounds and priors); :func:`~aippms_opt.simulate.run_episode` takes it as ``belief_settings``
for every planner. :class:`BeliefLayer` applies it during one episode: before each planning call it
decides whether to refit (docs/method.md §2) and records the values the planner planned with.

The older flat planner-settings keys (``hyperparameters``, ``refit_every``,
``belief_length_scale``, ``belief_variance``, ``belief_kernel``, ``hyper_restarts``) are
deprecated aliases that keep working (sweeps and records written with them still load and run);
every other field can also ride as ``belief_<field>`` or as one ``belief`` entry holding a
:class:`BeliefSettings` or its dict.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields, replace
from typing import Any, cast

import numpy as np
from scipy.spatial import cKDTree
from scipy.stats import chi2

from aippms_opt.errors import PlannerError
from aippms_opt.gp import GPBelief
from aippms_opt.hyper import MEAN_MODELS, check_bounds, warn_bounds
from aippms_opt.kernels import KERNELS, make_kernel

__all__ = [
    "BeliefSettings",
    "BeliefLayer",
    "BeliefMismatchWarning",
    "LEGACY_KEYS",
    "BELIEF_KEY",
    "split_belief_options",
    "final_belief",
]

#: The deprecated flat planner-settings keys and the :class:`BeliefSettings` field each sets.
LEGACY_KEYS = {
    "hyperparameters": "hyperparameters",
    "refit_every": "refit_every",
    "belief_length_scale": "length_scale",
    "belief_variance": "variance",
    "belief_kernel": "kernel",
    "hyper_restarts": "restarts",
}
#: The planner-settings key that may hold a whole :class:`BeliefSettings` (or its dict).
BELIEF_KEY = "belief"
_FIELD_KEYS = {v: k for k, v in LEGACY_KEYS.items()}

#: Signal-to-noise ratio of the learned belief's first prior, before any reading: the paper's at
#: sigma_s = 0.1 (signal variance 1 against noise variance 0.01).
_INITIAL_SNR2 = 100.0


class BeliefMismatchWarning(UserWarning):
    """The readings' spread does not match a fixed belief's prior (e.g. a map in metres)."""


def _positive(name: str, value: object, allow_none: bool) -> None:
    if value is None and allow_none:
        return
    number = isinstance(value, (int, float)) and not isinstance(value, bool)
    if not (number and isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise PlannerError(f"{name} must be a finite number > 0, got {value!r}.")


@dataclass(frozen=True)
class BeliefSettings:
    """The planning belief and how it is learned (every planner takes these; docs/method.md §2).

    Parameters
    ----------
    hyperparameters
        ``"fixed"`` (the initial kernel throughout: the paper's) or ``"learn"``: type-II maximum
        likelihood (:meth:`GPBelief.fit_hyperparameters`) before a planning call when the refit
        policy asks for it, warm-started from the current values.
    mean
        The mean model: ``"zero"`` (the paper's), ``"constant"`` or ``"linear"`` (GLS coefficients
        from the readings; with ``"learn"`` profiled out of the marginal likelihood).
    kernel
        The kernel family: ``"se"`` (the paper's), ``"matern12"``, ``"matern32"``, ``"matern52"``.
    length_scale
        The initial length scale (default 0.1 of the domain's longer side); a sequence gives one
        per axis (ARD).
    variance
        The initial signal variance. Default: 1 with fixed hyperparameters (the paper's); when
        learning, 100 times the spectrometer's noise variance (1 if it is exact), so that the first
        plans, before any reading, are the same in any units of the map.
    learn_noise
        Also learn the spectrometer's noise variance (the drill's stays exact).
    refit_every
        Refit once this many new readings have come in since the last fit (>= 1).
    refit_on_misfit
        Also refit as soon as the readings since the last fit are improbable under the current
        model: their sequential standardised errors (:attr:`GPBelief.whitened_residual`) have a
        sum of squares outside the two-sided ``misfit_level`` chi-square interval.
    misfit_level
        The test's level (0 < level < 1).
    min_readings
        No fit before this many readings (>= 2).
    restarts
        Random restarts per fit besides the warm start (from the seed's "hyper" stream).
    length_scale_bounds
        The length scale's bounds relative to the domain's longer side. With
        ``spacing_bounds`` they are narrowed to the readings: at least half their median
        nearest-neighbour spacing (shorter is not resolved) and at most twice their extent
        (longer is not seen), so that early fits do not run off to long length scales.
    variance_bounds, noise_bounds
        Bounds of the signal and noise variance: with ``units="readings"`` relative to the
        readings' mean square about the mean model (so they hold in any units), else absolute.
    length_scale_prior
        Standard deviation of a normal prior on the log length scale around the initial length
        scale (``None``: no prior).
    variance_prior
        Standard deviation of a normal prior on the log signal variance around the readings'
        mean square (``units="readings"``) or the initial variance (``None``: no prior).
    noise_prior
        With ``learn_noise``, the standard deviation of a normal prior on the log noise variance
        around the spectrometer's nominal one (``None``: no prior).
    units
        ``"readings"``: bounds, priors and the optimiser's arithmetic follow the readings' spread
        (the same fit for a map in metres as for the map rescaled); ``"absolute"``: as given.
    """

    hyperparameters: str = "fixed"
    mean: str = "zero"
    kernel: str = "se"
    length_scale: float | tuple[float, ...] | None = None
    variance: float | None = None
    learn_noise: bool = False
    refit_every: int = 5
    refit_on_misfit: bool = True
    misfit_level: float = 0.01
    min_readings: int = 3
    restarts: int = 2
    length_scale_bounds: tuple[float, float] = (0.02, 2.0)
    spacing_bounds: bool = True
    variance_bounds: tuple[float, float] = (0.01, 10.0)
    noise_bounds: tuple[float, float] = (1e-4, 1.0)
    length_scale_prior: float | None = 1.0
    variance_prior: float | None = 2.0
    noise_prior: float | None = 1.0
    units: str = "readings"

    def __post_init__(self) -> None:
        if self.hyperparameters not in ("fixed", "learn"):
            raise PlannerError(
                f"hyperparameters must be 'fixed' or 'learn', got {self.hyperparameters!r}."
            )
        if self.mean not in MEAN_MODELS:
            raise PlannerError(f"mean must be one of {MEAN_MODELS}, got {self.mean!r}.")
        if self.kernel not in KERNELS:
            raise PlannerError(f"kernel must be one of {sorted(KERNELS)}, got {self.kernel!r}.")
        if self.units not in ("readings", "absolute"):
            raise PlannerError(f"units must be 'readings' or 'absolute', got {self.units!r}.")
        for name, low in (("refit_every", 1), ("restarts", 0), ("min_readings", 2)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < low:
                raise PlannerError(f"{name} must be an integer >= {low}, got {v!r}.")
        for name in ("learn_noise", "refit_on_misfit", "spacing_bounds"):
            if not isinstance(getattr(self, name), bool):
                raise PlannerError(f"{name} must be true or false, got {getattr(self, name)!r}.")
        ls = self.length_scale
        if isinstance(ls, (list, tuple)):
            object.__setattr__(self, "length_scale", tuple(ls))
            for x in ls:
                _positive("length_scale", x, False)
        else:
            _positive("length_scale", ls, True)
        for name in ("variance", "length_scale_prior", "variance_prior", "noise_prior"):
            _positive(name, getattr(self, name), True)
        if not (0 < self.misfit_level < 1):
            raise PlannerError(f"misfit_level must be in (0, 1), got {self.misfit_level!r}.")
        for name in ("length_scale_bounds", "variance_bounds", "noise_bounds"):
            object.__setattr__(self, name, check_bounds(name, getattr(self, name), PlannerError))

    @property
    def learn(self) -> bool:
        return self.hyperparameters == "learn"

    @property
    def is_default(self) -> bool:
        return self == BeliefSettings()

    @classmethod
    def split(cls, settings: Mapping[str, Any] | None) -> tuple[BeliefSettings, dict[str, Any]]:
        """:func:`split_belief_options` (the belief settings out of planner settings)."""
        return split_belief_options(settings)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> BeliefSettings:
        """From field names (or the ``belief_<field>`` and legacy planner-settings names)."""
        known = {f.name for f in fields(cls)}
        out: dict[str, Any] = {}
        for key, value in data.items():
            name = _field_of(key)
            if name not in known:
                raise PlannerError(
                    f"unknown belief setting {key!r}; the settings are {sorted(known)}."
                )
            out[name] = value
        return cls(**out)

    def to_dict(self, defaults_too: bool = False) -> dict[str, Any]:
        """The fields (the non-default ones unless ``defaults_too``), JSON-ready."""
        out = asdict(self)
        for k, v in out.items():
            if isinstance(v, tuple):
                out[k] = list(v)
        if defaults_too:
            return out
        base = asdict(BeliefSettings())
        return {k: v for k, v in out.items() if asdict(self)[k] != base[k]}

    def to_options(self) -> dict[str, Any]:
        """The non-default fields as flat planner-settings keys (legacy names where there is one,
        else ``belief_<field>``): how a record's settings keep them."""
        return {_FIELD_KEYS.get(k, f"belief_{k}"): v for k, v in self.to_dict().items()}


def split_belief_options(
    settings: Mapping[str, Any] | None,
) -> tuple[BeliefSettings, dict[str, Any]]:
    """The belief settings out of a planner-settings dict (a ``belief`` entry, ``belief_<field>``
    keys, the legacy keys), and the rest for the planner."""
    rest = dict(settings or {})
    whole = rest.pop(BELIEF_KEY, None)
    flat = {
        k: rest.pop(k)
        for k in list(rest)
        if k in LEGACY_KEYS or (k.startswith("belief_") and k[7:] in _FIELD_NAMES)
    }
    if isinstance(whole, BeliefSettings):
        base = whole
    elif whole is None:
        base = BeliefSettings()
    elif isinstance(whole, Mapping):
        base = BeliefSettings.from_dict(whole)
    else:
        raise PlannerError(
            f"the {BELIEF_KEY!r} setting must be a BeliefSettings or a dict, got {whole!r}."
        )
    if flat:
        base = replace(base, **{_field_of(k): v for k, v in flat.items()})
    return base, rest


def _field_of(key: str) -> str:
    return LEGACY_KEYS.get(key, key[7:] if key.startswith("belief_") else key)


_FIELD_NAMES = frozenset(f.name for f in fields(BeliefSettings))


class BeliefLayer:
    """One episode's belief layer: the initial belief, the refits, the recorded values.

    Parameters
    ----------
    settings
        The belief settings.
    facts
        The world's public facts (domain scale, the spectrometer's noise), or ``None`` with
        ``scale`` and ``sensor_noise`` given.
    rng
        The generator of the fit's restarts (the seed's "hyper" stream).
    """

    def __init__(
        self,
        settings: BeliefSettings,
        facts: Any,
        rng: np.random.Generator | None,
        *,
        scale: float | None = None,
        sensor_noise: float | None = None,
    ):
        self.settings = settings
        self.scale = float(facts.scale if scale is None else scale)
        self.sensor_noise = float(
            facts.spectrometer.noise_var if sensor_noise is None else sensor_noise
        )
        self.rng = rng
        self.last_fit = 0
        self.fit_time = 0.0
        self._warned: set[tuple[str, str]] = set()
        self._checked_mismatch = False
        ls = settings.length_scale
        self.initial_length_scale = ls if ls is not None else 0.1 * self.scale
        if settings.variance is not None:
            self.initial_variance = float(settings.variance)
        elif settings.learn and self.sensor_noise > 1e-6:
            self.initial_variance = _INITIAL_SNR2 * self.sensor_noise
        else:
            self.initial_variance = 1.0

    def make_belief(self) -> GPBelief:
        """The initial belief of the settings (no readings)."""
        kernel = make_kernel(self.settings.kernel, self.initial_length_scale, self.initial_variance)
        return GPBelief(kernel, mean=self.settings.mean)

    # -- the refit policy -----------------------------------------------------------------------

    def refit_due(self, belief: GPBelief) -> bool:
        """Whether to refit before this planning call (docs/method.md §2's policy)."""
        s, n = self.settings, belief.n_obs
        if not s.learn or n < s.min_readings:
            return False
        new = n - self.last_fit
        if new <= 0:
            return False
        if new >= s.refit_every or self.last_fit == 0:
            return True
        if not s.refit_on_misfit:
            return False
        z = np.asarray(belief.whitened_residual)[self.last_fit :]
        stat = float(z @ z)
        return stat > chi2.isf(s.misfit_level / 2, new) or stat < chi2.ppf(s.misfit_level / 2, new)

    def fit_options(self, belief: GPBelief) -> tuple[dict[str, Any], dict[str, float]]:
        """The keyword arguments of :meth:`GPBelief.fit_hyperparameters` for the readings so
        far, and the data-driven length-scale bounds (not warned about)."""
        s = self.settings
        X, y = np.asarray(belief.X), np.asarray(belief.y)
        lo, hi = (v * self.scale for v in s.length_scale_bounds)
        narrowed: dict[str, float] = {}
        if s.spacing_bounds and len(X) >= 2:
            dist, _ = cKDTree(X).query(X, k=2)
            spacing = float(np.median(dist[:, 1]))
            extent = float(np.max(np.ptp(X, axis=0)))
            if 0.5 * spacing > lo:
                lo = 0.5 * spacing
                narrowed["lower"] = lo
            if 0 < 2.0 * extent < hi:
                hi = 2.0 * extent
                narrowed["upper"] = hi
            hi = max(hi, lo)
        centre = belief.prior_mean if s.mean == "zero" else float(np.mean(y))
        spread2 = float(np.mean((y - centre) ** 2))
        if not (math.isfinite(spread2) and spread2 > 0):
            spread2 = max(self.sensor_noise, 1e-12)
        rel = spread2 if s.units == "readings" else 1.0
        priors: dict[str, tuple[float, float]] = {}
        if s.length_scale_prior is not None:
            ls0 = float(np.exp(np.mean(np.log(np.atleast_1d(self.initial_length_scale)))))
            priors["length_scale"] = (math.log(ls0), s.length_scale_prior)
        if s.variance_prior is not None:
            v0 = spread2 if s.units == "readings" else self.initial_variance
            priors["variance"] = (math.log(v0), s.variance_prior)
        learn_noise = s.learn_noise and bool(np.any(np.asarray(belief.noise_var) > 1e-6))
        if learn_noise and s.noise_prior is not None and self.sensor_noise > 1e-6:
            priors["noise_var"] = (math.log(self.sensor_noise), s.noise_prior)
        options: dict[str, Any] = {
            "length_scale_bounds": (lo, hi),
            "variance_bounds": tuple(v * rel for v in s.variance_bounds),
            "learn_noise": learn_noise,
            "noise_bounds": tuple(v * rel for v in s.noise_bounds),
            "restarts": s.restarts,
            "priors": priors,
            "rng": self.rng,
            "normalise": s.units == "readings",
        }
        return options, narrowed

    def refit(self, belief: GPBelief) -> None:
        """Fit the hyperparameters to the readings; warn once per episode for each parameter that
        ends on one of the settings' bounds."""
        options, narrowed = self.fit_options(belief)
        fit = belief.fit_hyperparameters(**options)
        self.last_fit = belief.n_obs
        new = []
        for name, side, value in fit.at_bounds:
            data_bound = name.startswith("length_scale") and side in narrowed
            if not data_bound and (name, side) not in self._warned:
                self._warned.add((name, side))
                new.append((name, side, value))
        warn_bounds(tuple(new), stacklevel=5)

    def check_mismatch(self, belief: GPBelief, at_least: int = 10) -> None:
        """With fixed hyperparameters, warn once (at ten readings) when the readings' mean square
        about the prior mean is more than 25 times, or less than 1/1000 of, what the prior predicts
        (signal variance plus noise), or their variance less the noise is more than 25 times the
        signal variance: the prior's scale is off by more than 5 in standard deviation, as for a
        map in physical units."""
        if self.settings.learn or self._checked_mismatch or belief.n_obs < at_least:
            return
        self._checked_mismatch = True
        y = np.asarray(belief.y)
        centre = belief.prior_mean_at(belief.X)
        s2, noise = belief.kernel.variance, float(np.mean(belief.noise_var))
        ratio = float(np.mean((y - centre) ** 2)) / (s2 + noise)
        # the readings' own variance less the noise estimates the field's variance
        signal = float(np.var(y)) - noise
        if (1e-3 <= ratio <= 25 and signal <= 25 * s2) or np.ptp(y) == 0:
            return  # (readings all equal say nothing about the scale)
        warnings.warn(
            f"the readings do not match the belief's prior: they spread over "
            f"[{y.min():.4g}, {y.max():.4g}] (variance {np.var(y):.4g}, mean square about the "
            f"prior mean {ratio:.3g} times what the prior predicts) against a signal variance "
            f"{s2:g} and a noise variance {noise:.4g}. Learn the belief (--hyperparameters learn "
            "--belief-mean constant; hyperparameters='learn', mean='constant'), or rescale the "
            "map's values to about [0, 1] (FIELDS.md).",
            BeliefMismatchWarning,
            stacklevel=4,
        )

    def finish(self, belief: GPBelief) -> None:
        """At the episode's end: the mismatch check if no planning call made it (open-loop
        plans), on at least 5 readings."""
        self.check_mismatch(belief, at_least=5)

    def before_plan(self, belief: GPBelief, step: int) -> tuple[dict[str, Any], float]:
        """Refit if due; return the record's entry for this planning call and the fit's time."""
        refit = self.refit_due(belief)
        fit_time = 0.0
        if refit:
            t0 = time.perf_counter()
            self.refit(belief)
            fit_time = time.perf_counter() - t0
        self.check_mismatch(belief)
        return self.entry(step, belief, refit), fit_time

    def planning_belief(self, belief: GPBelief) -> GPBelief:
        """The belief a planner plans on.

        With a learned belief in the readings' units (``units="readings"``): the belief in units
        of its own signal standard deviation (:meth:`GPBelief.rescaled`: signal variance 1, the
        noise and the readings relative to it, the spectrometer's future noise as
        ``learned_noise``), so that a plan is the same for a map in metres as for the map
        rescaled, and a planner's weights (tuned on the paper's signal variance 1) keep their
        balance. Else the belief itself (the paper's).
        """
        s = self.settings
        if not s.learn or s.units != "readings" or belief.kernel.variance == 1.0:
            return belief
        view = belief.rescaled(math.sqrt(belief.kernel.variance))
        if view.learned_noise is None:  # the spectrometer's future readings, in the same units
            view.learned_noise = self.sensor_noise / belief.kernel.variance
        return view

    def entry(self, step: int, belief: GPBelief, refit: bool) -> dict[str, Any]:
        """The values the planner plans with (``record.hyperparameters``, one per call)."""
        noise = belief.learned_noise if belief.learned_noise is not None else self.sensor_noise
        beta = belief.mean_coefficients
        if belief.mean == "zero" or not belief.n_obs:
            mean: float | list[float] = float(belief.prior_mean)
        elif belief.mean == "constant":
            mean = float(beta[0])
        else:
            mean = [float(v) for v in beta]
        return {
            "step": step,
            "n_obs": belief.n_obs,
            "length_scale": cast(Any, belief.kernel).length_scale,  # a stationary kernel
            "variance": belief.kernel.variance,
            "refit": bool(refit),
            "noise": noise,
            "mean": mean,
            "mean_model": belief.mean,
        }


def final_belief(
    settings: BeliefSettings,
    X: np.ndarray,
    y: np.ndarray,
    noise_var: np.ndarray,
    *,
    scale: float,
    sensor_noise: float,
    seed: int = 0,
) -> GPBelief:
    """The belief of ``settings`` on all of an episode's readings, learned from them all (one fit
    with the layer's bounds and priors, its restarts from ``seed``) when the settings learn: the
    model the episode's readings end up supporting, under which the metrics' ``belief_*``
    statistics are computed."""
    layer = BeliefLayer(
        settings, None, np.random.default_rng(seed), scale=scale, sensor_noise=sensor_noise
    )
    belief = layer.make_belief()
    if len(y):
        belief.add_many(X, y, noise_var)
    if settings.learn and belief.n_obs >= settings.min_readings:
        options, _ = layer.fit_options(belief)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            belief.fit_hyperparameters(**options)
    return belief
