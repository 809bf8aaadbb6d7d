"""Objective terms on the GP belief: variance reduction (GP-PTO) and expected improvement.

Both terms treat the trajectory's positions as hypothetical observations ("candidates"): every
observed state is a spectrometer reading with noise ``noise_var``, and every state index in
``drills`` is a drill reading with noise ``drill_var`` (docs/method.md §3: 1e-9). Drill positions
move with their states, and the gradient is exact for that model (the discrete drill assignment is
held fixed, the drill's position is not).

Observed states are ``x[1:]`` (the rover reads at each new position; docs/method.md §1), or
``x[0:]`` with ``include_x0=True``.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Iterable, Sequence
from typing import TypeVar

import numpy as np
from scipy.special import ndtr

from aippms_opt.errors import BeliefError, ProblemError
from aippms_opt.gp import GPBelief, check_points
from aippms_opt.gp_integrated import (
    IntegratedVarianceObjective,
    QuadratureVarianceObjective,
    integrated_variance_objective,
)
from aippms_opt.gp_objective import TraceObjective
from aippms_opt.optim.objectives import (
    ObjectiveTerm,
    _check_dims,
    _check_state_dims,
    _finite_float,
)

__all__ = ["GPVarianceTerm", "GPIntegratedVarianceTerm", "ExpectedImprovementTerm"]


def _float_array(value: object, message: str) -> np.ndarray:
    """``value`` as a float array, or a :class:`ProblemError` with ``message``."""
    try:
        return np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ProblemError(message) from exc


class _CandidateTerm(ObjectiveTerm):
    """Shared mapping from a trajectory to candidate observations ``(Xc [mc, d], noise [mc])``."""

    def _setup_candidates(
        self,
        noise_var: float | np.ndarray,
        drills: Iterable[int],
        drill_var: float,
        include_x0: bool,
        position_dims: Sequence[int],
        dim: int,
        spread: np.ndarray | None = None,
        offsets: np.ndarray | None = None,
    ) -> None:
        what = type(self).__name__
        self.position_dims = _check_dims(position_dims, what)
        if len(self.position_dims) != dim:
            raise ProblemError(
                f"{what}: position_dims {self.position_dims} must name {dim} state "
                f"dims, one per dimension of the belief's domain."
            )
        try:
            nv = np.array(noise_var, dtype=float)  # a copy: the caller's array may change later
        except (TypeError, ValueError) as exc:
            raise ProblemError(
                f"{what}: noise_var must be a variance >= 0 (scalar, or one per observed state), "
                f"got {noise_var!r}."
            ) from exc
        if not np.all(np.isfinite(nv)) or np.any(nv < 0) or nv.ndim > 1:
            raise ProblemError(
                f"{what}: noise_var must be a finite variance >= 0 (scalar, or one "
                f"per observed state), got {noise_var!r}."
            )
        nv.flags.writeable = False
        dv = _finite_float("drill_var", drill_var, what)
        if dv < 0:
            raise ProblemError(f"{what}: drill_var must be >= 0, got {drill_var!r}.")
        self.noise_var, self.drill_var, self.include_x0 = nv, dv, bool(include_x0)
        self.drills = self._check_drills(drills)
        self._start = 0 if self.include_x0 else 1
        self._idx = list(self.position_dims)
        self._noise_cache: dict[int, np.ndarray] = {}
        r = self._check_spread(spread)
        # all ones is stored as None (the readings at the states), its length kept for the check
        # against the trajectory in _candidates
        self._spread_len = None if r is None else len(r)
        self.spread = None if r is None or np.all(r == 1) else r
        self.offsets = self._check_offsets(offsets, dim)
        self._segments: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    def _check_offsets(self, offsets: np.ndarray | None, dim: int) -> np.ndarray | None:
        """``None`` or one fixed displacement ``[dim]`` per spread reading (per observed state
        without ``spread``); the count is checked against the trajectory in :meth:`_candidates`."""
        if offsets is None:
            return None
        what = type(self).__name__
        bad = (
            f"{what}: offsets must be an array [n, {dim}] of finite displacements, one per "
            f"spread reading, got {offsets!r}."
        )
        o = _float_array(offsets, bad)
        n = None if self.spread is None else int(self.spread.sum())
        if o.ndim != 2 or o.shape[1] != dim or not np.all(np.isfinite(o)):
            raise ProblemError(bad)
        if n is not None and o.shape[0] != n:
            raise ProblemError(
                f"{what}: offsets has {o.shape[0]} rows but spread gives {n} readings; give one "
                "displacement per reading."
            )
        o.flags.writeable = False
        return o

    def _check_spread(self, spread: np.ndarray | None) -> np.ndarray | None:
        """``None`` or one whole reading count ``>= 1`` per observed state (see
        :meth:`with_noise`), as an int array."""
        if spread is None:
            return None
        what = type(self).__name__
        bad = (
            f"{what}: spread must give one whole reading count >= 1 per observed state, got "
            f"{spread!r}."
        )
        r = _float_array(spread, bad)
        listed: tuple[object, ...] = tuple(spread) if isinstance(spread, (list, tuple)) else ()
        bools = np.asarray(spread).dtype == bool or any(isinstance(v, bool) for v in listed)
        if bools or r.ndim != 1 or r.size == 0 or not np.all(np.isfinite(r)) or np.any(r < 1):
            raise ProblemError(bad)
        if np.any(r != np.round(r)):
            raise ProblemError(f"{what}: spread must be whole reading counts, got {spread!r}.")
        r = r.astype(int)
        if self.include_x0 and r[0] != 1:
            raise ProblemError(
                f"{what}: the first observed state x[0] has no segment before it; its spread "
                f"must be 1 (got {r[0]})."
            )
        r.flags.writeable = False
        return r

    def _check_drills(self, drills: Iterable[int]) -> tuple[int, ...]:
        out = []
        try:
            drills = list(drills)
        except TypeError as exc:
            raise ProblemError(
                f"{type(self).__name__}: drills must be an iterable of state indices, got "
                f"{drills!r}."
            ) from exc
        for d in drills:
            try:
                bad = isinstance(d, bool) or int(d) != d
            except (TypeError, ValueError):
                bad = True
            if bad:
                raise ProblemError(
                    f"{type(self).__name__}: drills must be state indices, got {d!r}."
                )
            out.append(int(d))
        lo = 0 if self.include_x0 else 1
        if out and min(out) < lo:
            raise ProblemError(
                f"{type(self).__name__}: drill index {min(out)} is not an observed state; observed "
                f"states are x[{lo}:] (include_x0={self.include_x0})."
            )
        if len(set(out)) != len(out):
            raise ProblemError(
                f"{type(self).__name__}: drills {sorted(out)} repeat an index; merge coincident "
                "drills (and give their budget back) before building the term."
            )
        return tuple(sorted(out))

    def _candidates(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        _check_state_dims(x, self.position_dims, type(self).__name__)
        T1 = x.shape[0]
        if self.drills and self.drills[-1] >= T1:
            raise ProblemError(
                f"{type(self).__name__}: drill index {self.drills[-1]} is beyond the trajectory's "
                f"last state {T1 - 1}; rebuild the term with with_drills() after shortening."
            )
        noise = self._noise_cache.get(T1)
        mc = T1 - self._start
        if noise is None:
            if self.noise_var.ndim == 1 and self.noise_var.shape[0] != mc:
                raise ProblemError(
                    f"{type(self).__name__}: noise_var has {self.noise_var.shape[0]} entries but "
                    f"the trajectory has {mc} observed states; pass a scalar or one per state."
                )
            if self._spread_len is not None and self._spread_len != mc:
                raise ProblemError(
                    f"{type(self).__name__}: spread has {self._spread_len} entries but "
                    f"the trajectory has {mc} observed states; give one per state."
                )
            if self.offsets is not None and self.spread is None and len(self.offsets) != mc:
                raise ProblemError(
                    f"{type(self).__name__}: offsets has {len(self.offsets)} rows but the "
                    f"trajectory has {mc} observed states; give one per reading."
                )
            noise = np.broadcast_to(self.noise_var, (mc,)).copy()
            if self.spread is not None:
                noise = np.repeat(noise * self.spread, self.spread)
                ends = np.cumsum(self.spread) - 1  # a state's own reading: its segment's last
                noise[ends[[d - self._start for d in self.drills]]] = self.drill_var
            else:
                noise[[d - self._start for d in self.drills]] = self.drill_var
            self._noise_cache[T1] = noise
        if self.spread is None:
            Xs = x[self._start :, self._idx]
            return (Xs if self.offsets is None else Xs + self.offsets), noise
        prev, cur, frac = self._segment(T1)
        p = x[:, self._idx]
        Xc = p[prev] + frac[:, None] * (p[cur] - p[prev])
        return (Xc if self.offsets is None else Xc + self.offsets), noise

    def _segment(self, T1: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per spread reading: the states its segment runs between and its fraction along it."""
        seg = self._segments.get(T1)
        if seg is None:
            assert self.spread is not None
            r = self.spread
            cur = np.repeat(np.arange(self._start, T1), r)
            first = np.cumsum(r) - r  # index of each state's first reading
            frac = (np.arange(len(cur)) - np.repeat(first, r) + 1) / np.repeat(r, r)
            seg = (np.maximum(cur - 1, 0), cur, frac.astype(float))
            self._segments[T1] = seg
        return seg

    def _scatter(self, x: np.ndarray, d_x: np.ndarray, scale: float) -> np.ndarray:
        gx = np.zeros_like(x)
        if self.spread is None:
            gx[self._start :, self._idx] = scale * d_x
            return gx
        prev, cur, frac = self._segment(x.shape[0])
        g = np.zeros((x.shape[0], len(self._idx)))
        np.add.at(g, cur, (scale * frac)[:, None] * d_x)
        np.add.at(g, prev, (scale * (1.0 - frac))[:, None] * d_x)
        if not self.include_x0:
            g[0] = 0.0  # x[0] is not observed: it is where the first segment starts
        gx[:, self._idx] = g
        return gx

    def gradient(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        _, gx, gu = self.value_and_gradient(x, u)
        return gx, gu


_V = TypeVar("_V", bound="_VarianceTerm")


class _VarianceTerm(_CandidateTerm):
    """A weight ``q`` times a candidate objective (``value`` / ``value_and_grad`` of candidate
    points and noises) of the trajectory's readings; subclasses set ``self._objective``."""

    name = "variance"
    lower_bound = 0.0  # a sum or an integral of variances
    cost = 100.0
    _objective: TraceObjective | IntegratedVarianceObjective | QuadratureVarianceObjective

    def _setup_weight(self, belief: GPBelief, q: float) -> None:
        what = type(self).__name__
        if not isinstance(belief, GPBelief):
            raise ProblemError(f"{what}: belief must be a GPBelief, got {type(belief)!r}.")
        self.q = _finite_float("q", q, what)
        if self.q <= 0:
            raise ProblemError(f"{what}: q must be a finite positive weight, got {q!r}.")
        self.belief = belief

    def with_drills(self: _V, drills: Iterable[int]) -> _V:
        """The same term with another drill set (shares the precomputed objective)."""
        out = copy.copy(self)
        out.drills = self._check_drills(drills)
        out._noise_cache = {}
        return out

    def with_noise(
        self: _V,
        noise_var: float | np.ndarray,
        drills: Iterable[int] = (),
        spread: np.ndarray | None = None,
        offsets: np.ndarray | None = None,
    ) -> _V:
        """The same term with other spectrometer noises (scalar or one per observed state) and
        drills (shares the precomputed objective; the receding horizon's tail readings).

        ``spread`` (one count ``r_i >= 1`` per observed state, or None: all 1) spreads state
        ``i``'s reading over ``r_i`` readings on the segment from the state before it, at the
        fractions ``1/r_i, 2/r_i, ..., 1``, each of noise ``r_i`` times the state's (the same
        information as one reading at the state when they coincide); a drilled state's own
        reading (the last) is the drill. The gradient moves both ends of every segment but
        x[0]'s: x[0] is the fixed start of the plan, its gradient is left at zero (with
        ``include_x0=False``). ``offsets`` (one fixed displacement per reading: per spread
        reading, or per observed state without ``spread``) moves each reading off its segment:
        a route of that shape between the same two states.
        """
        out = copy.copy(self)
        out._setup_candidates(
            noise_var,
            drills,
            self.drill_var,
            self.include_x0,
            self.position_dims,
            len(self._idx),
            spread,
            offsets,
        )
        return out

    def value(self, x: np.ndarray, u: np.ndarray) -> float:
        return self.q * self._objective.value(*self._candidates(x))

    def value_and_gradient(
        self, x: np.ndarray, u: np.ndarray
    ) -> tuple[float, np.ndarray, np.ndarray]:
        res = self._objective.value_and_grad(*self._candidates(x))
        return self.q * res.value, self._scatter(x, res.d_x, self.q), np.zeros_like(u)


class GPVarianceTerm(_VarianceTerm):
    """``q * Tr(Sigma_post(query))`` after observing the trajectory (docs/method.md §3, paper eq.
    objective).

    Minimising it maximises the variance reduction; ``q`` is the paper's weight (1). The value is
    the posterior trace itself (not the reduction), so it is comparable across drill choices.

    Parameters
    ----------
    belief : GPBelief
        Current belief (snapshotted: later ``add`` calls do not change the term).
    query : array [k, d]
        Points whose variances are summed (the 121 lattice points).
    q : float
        Weight (> 0).
    noise_var : float or array
        Spectrometer noise variance per observed state (sigma_s^2).
    drills : iterable of int
        State indices read by the drill instead.
    drill_var : float
        Drill noise variance (1e-9).
    include_x0 : bool
        Also observe ``x[0]``.
    position_dims : tuple of int
        State dims that are the position (``(0, 1)`` for the rover).
    """

    def __init__(
        self,
        belief: GPBelief,
        query: np.ndarray,
        *,
        q: float = 1.0,
        noise_var: float | np.ndarray,
        drills: Iterable[int] = (),
        drill_var: float = 1e-9,
        include_x0: bool = False,
        position_dims: Sequence[int] = (0, 1),
        _trace: TraceObjective | None = None,
    ) -> None:
        self._setup_weight(belief, q)
        self.trace = TraceObjective(belief, query) if _trace is None else _trace
        self._objective = self.trace
        self.query = self.trace.Xq
        self._setup_candidates(noise_var, drills, drill_var, include_x0, position_dims, belief.dim)


class GPIntegratedVarianceTerm(_VarianceTerm):
    """``q * integral over the box of the posterior variance`` after observing the trajectory.

    The closed form of :mod:`aippms_opt.gp_integrated` (squared-exponential kernel with one
    length scale; its box integrals by the Gauss-Legendre rule of
    :class:`~aippms_opt.gp_integrated.GaussLegendreVarianceObjective`) with exact gradients; it
    matches an evaluation on a dense grid, where the
    lattice trace of :class:`GPVarianceTerm` over-counts an exact reading on a lattice point.
    Other kernels (Matern, per-axis length scales) integrate by Gauss-Legendre quadrature with
    ``quadrature_nodes`` points per axis (:class:`~aippms_opt.gp_integrated.
    QuadratureVarianceObjective`, its error documented there). Parameters are those of
    :class:`GPVarianceTerm` without ``query``, plus ``bounds``: the box ``(lo, hi)`` (numbers or
    one per axis; the rover's domain is ``(0, 1)``). The value is the integral itself (not its
    reduction); ``q`` scales it (a planner on the 121-point lattice uses ``q = 121 / |box|`` for
    the same weight as the trace).
    """

    def __init__(
        self,
        belief: GPBelief,
        bounds: object = (0.0, 1.0),
        *,
        q: float = 1.0,
        noise_var: float | np.ndarray,
        drills: Iterable[int] = (),
        drill_var: float = 1e-9,
        include_x0: bool = False,
        position_dims: Sequence[int] = (0, 1),
        quadrature_nodes: int = 32,
    ) -> None:
        self._setup_weight(belief, q)
        self.integral = integrated_variance_objective(belief, bounds, quadrature_nodes)
        self._objective = self.integral
        self.bounds = self.integral.bounds
        self._setup_candidates(noise_var, drills, drill_var, include_x0, position_dims, belief.dim)


class ExpectedImprovementTerm(_CandidateTerm):
    """Expected improvement left at ``query`` after the plan: ``w * sum_j EI(mu_j, sigma_j)``.

    ``EI(mu, sigma) = (y_min - mu) Phi(z) + sigma phi(z)``, ``z = (y_min - mu) / sigma``
    (minimisation, docs/method.md §2). ``sigma_j`` is the posterior standard deviation at query
    point ``j`` after observing the trajectory (as in :class:`GPVarianceTerm`); ``mu_j`` is the
    current posterior mean, which is the expectation of the future mean over the unseen readings. EI
    grows with ``sigma``, so minimising this term sends the rover to reduce uncertainty where the
    map could still beat ``y_min``: a variance reduction weighted by ``dEI/dvar``. The exact
    gradient is the weighted-trace gradient with weights ``w phi(z_j) / (2 sigma_j)``.

    Parameters are those of :class:`GPVarianceTerm`, with ``weight`` instead of ``q`` and
    ``y_min`` (default: the belief's smallest observation; required when it is empty).
    """

    name = "ei"
    lower_bound = 0.0  # EI >= 0 and weight > 0
    cost = 100.0

    def __init__(
        self,
        belief: GPBelief,
        query: np.ndarray,
        *,
        weight: float = 1.0,
        noise_var: float | np.ndarray,
        drills: Iterable[int] = (),
        drill_var: float = 1e-9,
        include_x0: bool = False,
        position_dims: Sequence[int] = (0, 1),
        y_min: float | None = None,
        min_std: float = 1e-6,
    ) -> None:
        if not isinstance(belief, GPBelief):
            raise ProblemError(
                f"ExpectedImprovementTerm: belief must be a GPBelief, got {type(belief)!r}."
            )
        self.weight = _finite_float("weight", weight, "ExpectedImprovementTerm")
        if self.weight <= 0:
            raise ProblemError(f"ExpectedImprovementTerm: weight must be > 0, got {weight!r}.")
        try:
            self.y_min = float(belief.y_min if y_min is None else y_min)
        except (TypeError, ValueError) as exc:
            raise ProblemError(
                f"ExpectedImprovementTerm: y_min must be a number, got {y_min!r}."
            ) from exc
        if not math.isfinite(self.y_min):
            raise BeliefError(
                "ExpectedImprovementTerm: y_min is not finite (the belief has no observations); "
                "pass y_min explicitly or add an observation first."
            )
        self.min_std = _finite_float("min_std", min_std, "ExpectedImprovementTerm")
        if self.min_std <= 0:
            raise ProblemError(
                f"ExpectedImprovementTerm: min_std must be > 0 (the floor on the posterior "
                f"standard deviation, default 1e-6), got {min_std!r}."
            )
        self.belief = belief
        self.query = np.array(check_points("query", query, belief.dim))  # a private copy
        self.query.flags.writeable = False
        self._post = TraceObjective(belief, self.query)  # weighted mode: per-point variances
        self.mean = belief.predict(self.query)[0]
        self._setup_candidates(noise_var, drills, drill_var, include_x0, position_dims, belief.dim)

    def _ei(self, var: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """EI per query point and dEI/dvar."""
        s = np.sqrt(np.maximum(var, self.min_std**2))
        d = self.y_min - self.mean
        z = d / s
        pdf = np.exp(-0.5 * z * z) / math.sqrt(2.0 * math.pi)
        ei = d * ndtr(z) + s * pdf
        return ei, np.where(var > self.min_std**2, pdf / (2.0 * s), 0.0)

    def value(self, x: np.ndarray, u: np.ndarray) -> float:
        var = self._post.variances(*self._candidates(x))
        return self.weight * float(self._ei(var)[0].sum())

    def value_and_gradient(
        self, x: np.ndarray, u: np.ndarray
    ) -> tuple[float, np.ndarray, np.ndarray]:
        Xc, nc = self._candidates(x)
        var = self._post.variances(Xc, nc)
        ei, dvar = self._ei(var)
        d_x = self._post.value_and_grad(Xc, nc, weights=dvar).d_x
        return self.weight * float(ei.sum()), self._scatter(x, d_x, self.weight), np.zeros_like(u)
