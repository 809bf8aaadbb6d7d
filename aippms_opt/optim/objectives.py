"""Objective terms that compose by addition (paper eq. "objective").

Every term maps a trajectory ``x [T+1, n]``, ``u [T, m]`` to a scalar and gives its gradients
``gx [T+1, n]`` and ``gu [T, m]`` (``gx[0]`` is returned for completeness; the optimiser never moves
``x_0``). Terms add into an :class:`Objective` and scale by a float::

    J = GPVarianceTerm(belief, lattice, noise_var=0.25) + GoalTerm((1, 1)) + ControlTerm() \
        + BoundaryTerm()
    hazard = CasadiTerm(lambda x, u: 50 * ca.sumsqr(ca.fmax(0, 0.2 - dist(x))), name="hazard")
    J = J + hazard

A new term subclasses :class:`ObjectiveTerm` and implements ``value`` and ``gradient`` (override
``value_and_gradient`` when both share work), or is written as a CasADi expression
(:class:`CasadiTerm`, exact gradient by AD) or as a Python callable (:class:`CallableTerm`).
"""

from __future__ import annotations

import abc
import math
from collections.abc import Callable, Iterable, Sequence
from typing import Any

import numpy as np

from aippms_opt.checks import check_float
from aippms_opt.errors import ProblemError

__all__ = [
    "ObjectiveTerm",
    "WeightedTerm",
    "Objective",
    "GoalTerm",
    "ControlTerm",
    "BoundaryTerm",
    "CallableTerm",
    "CasadiTerm",
    "as_weight_matrix",
    "central_difference",
]


def _finite_float(name: str, value: object, what: str) -> float:
    """``value`` as a finite float, or a :class:`ProblemError` naming it (not a bare ValueError)."""
    return check_float(name, value, what=what)


def _psd_lower_bound(W: np.ndarray) -> float:
    """0 for a positive semidefinite weight (the quadratic form is >= 0), ``-inf`` otherwise."""
    scale = max(1.0, float(np.abs(W).max(initial=0.0)))
    return 0.0 if np.linalg.eigvalsh(W).min(initial=0.0) >= -1e-12 * scale else -math.inf


def as_weight_matrix(W: float | np.ndarray, d: int, what: str) -> np.ndarray:
    """A scalar or ``[d, d]`` weight as a symmetric ``[d, d]`` matrix (validated, finite, copied).

    The result is a new array: later changes to the caller's array do not reach the term.
    """
    try:
        W = np.array(W, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ProblemError(
            f"{what} must be a finite scalar or a [{d}, {d}] matrix, got {W!r}."
        ) from exc
    if W.ndim == 0:
        if not math.isfinite(float(W)):
            raise ProblemError(f"{what} must be a finite scalar or a [{d}, {d}] matrix, got {W}.")
        W = float(W) * np.eye(d)
    if W.shape != (d, d):
        raise ProblemError(
            f"{what} must be a finite scalar or a [{d}, {d}] matrix, got shape {W.shape}."
        )
    if not np.all(np.isfinite(W)):
        bad = tuple(int(i) for i in np.argwhere(~np.isfinite(W))[0])
        raise ProblemError(f"{what} must be finite; entry [{bad[0]}, {bad[1]}] is {W[bad]}.")
    if not np.allclose(W, W.T, rtol=1e-10, atol=1e-12):
        raise ProblemError(
            f"{what} must be symmetric; pass (W + W.T) / 2 if that is what you mean."
        )
    return W


def _check_state_dims(x: np.ndarray, dims: tuple[int, ...], what: str) -> None:
    """Raise a :class:`ProblemError` when a term's state ``dims`` do not exist in ``x [T+1, n]``."""
    if x.ndim != 2 or max(dims) >= x.shape[1]:
        raise ProblemError(
            f"{what} reads state dims {dims} but the states have shape {x.shape}; pass dims that "
            "index the position inside the state vector."
        )


def _check_dims(dims: Sequence[int], what: str) -> tuple[int, ...]:
    try:
        dims = tuple(int(d) for d in dims)
    except (TypeError, ValueError) as exc:
        raise ProblemError(f"{what}: dims must be state indices (integers), got {dims!r}.") from exc
    if not dims or len(set(dims)) != len(dims) or min(dims) < 0:
        raise ProblemError(f"{what}: dims must be distinct non-negative state indices, got {dims}.")
    return dims


class ObjectiveTerm(abc.ABC):
    """One additive term of the trajectory objective.

    Subclasses set ``name`` (unique within an :class:`Objective`; the optimiser's history is keyed
    by it) and implement :meth:`value` and :meth:`gradient`.
    """

    name: str = "term"
    #: A number the value never goes below (``-inf`` if unknown). The line search uses it to
    #: reject a candidate without evaluating the remaining (expensive) terms.
    lower_bound: float = -math.inf
    #: Relative evaluation cost; the line search evaluates cheap terms first.
    cost: float = 1.0

    @abc.abstractmethod
    def value(self, x: np.ndarray, u: np.ndarray) -> float:
        """The term's value at states ``x [T+1, n]`` and controls ``u [T, m]``."""

    @abc.abstractmethod
    def gradient(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Gradients ``(d/dx [T+1, n], d/du [T, m])``."""

    def value_and_gradient(
        self, x: np.ndarray, u: np.ndarray
    ) -> tuple[float, np.ndarray, np.ndarray]:
        """``(value, gx, gu)``; override when value and gradient share work."""
        gx, gu = self.gradient(x, u)
        return self.value(x, u), gx, gu

    def stage_hessian(
        self, x: np.ndarray, u: np.ndarray
    ) -> tuple[np.ndarray | None, np.ndarray | None] | None:
        """A positive semidefinite per-step curvature ``(Hx [T+1, n, n], Hu [T, m, m])`` of the
        term (the Gauss-Newton part of its Hessian), either part None when zero; None when the
        term has no known curvature (the SQP descent's metric then stands in for it)."""
        return None

    def __add__(self, other: ObjectiveTerm | Objective) -> Objective:
        return Objective((self,)) + other

    def __radd__(self, other: Any) -> Objective:
        if other == 0:  # sum([...]) starts at 0
            return Objective((self,))
        return NotImplemented

    def __mul__(self, w: float) -> WeightedTerm:
        return WeightedTerm(self, w)

    __rmul__ = __mul__

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r})"


class WeightedTerm(ObjectiveTerm):
    """``w * term``; keeps the inner term's name unless ``name`` is given."""

    def __init__(self, term: ObjectiveTerm, w: float, name: str | None = None) -> None:
        if not isinstance(term, ObjectiveTerm):
            raise ProblemError(f"WeightedTerm: term must be an ObjectiveTerm, got {type(term)!r}.")
        self.term, self.w = term, _finite_float("weight", w, "WeightedTerm")
        self._name = name
        self.name = term.name if name is None else str(name)

    @property
    def lower_bound(self) -> float:  # type: ignore[override]
        lb = self.term.lower_bound
        if self.w == 0.0:
            return 0.0
        return self.w * lb if self.w > 0 and math.isfinite(lb) else -math.inf

    @property
    def cost(self) -> float:  # type: ignore[override]
        return self.term.cost

    def value(self, x: np.ndarray, u: np.ndarray) -> float:
        return self.w * self.term.value(x, u)

    def gradient(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        gx, gu = self.term.gradient(x, u)
        return self.w * gx, self.w * gu

    def value_and_gradient(
        self, x: np.ndarray, u: np.ndarray
    ) -> tuple[float, np.ndarray, np.ndarray]:
        v, gx, gu = self.term.value_and_gradient(x, u)
        return self.w * v, self.w * gx, self.w * gu

    def stage_hessian(
        self, x: np.ndarray, u: np.ndarray
    ) -> tuple[np.ndarray | None, np.ndarray | None] | None:
        H = self.term.stage_hessian(x, u) if self.w >= 0.0 else None
        if H is None:
            return None
        return tuple(None if h is None else self.w * h for h in H)  # type: ignore[return-value]

    def __getattr__(self, attr: str) -> Any:  # e.g. .drills of a weighted variance term
        if attr.startswith("__") or attr in ("term", "w", "_name"):
            raise AttributeError(attr)
        value = getattr(self.term, attr)
        if attr.startswith("with_") and callable(value):
            # Builders such as GPVarianceTerm.with_drills return a new term: keep it weighted, or
            # w * term would silently lose its weight when a planner swaps the drill set.
            def rebuilt(*args: Any, **kwargs: Any) -> Any:
                out = value(*args, **kwargs)
                return (
                    WeightedTerm(out, self.w, self._name) if isinstance(out, ObjectiveTerm) else out
                )

            return rebuilt
        return value


class Objective:
    """A sum of uniquely named :class:`ObjectiveTerm` s."""

    def __init__(self, terms: Iterable[ObjectiveTerm]) -> None:
        terms = tuple(terms)
        for t in terms:
            if not isinstance(t, ObjectiveTerm):
                raise ProblemError(
                    f"Objective: every term must be an ObjectiveTerm, got {type(t)!r}."
                )
        names = [t.name for t in terms]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ProblemError(
                f"Objective: term names must be unique, {dup} appear more than once; give one of "
                "them another name (e.g. CasadiTerm(..., name='hazard2'))."
            )
        if not terms:
            raise ProblemError("Objective: needs at least one term.")
        self.terms: tuple[ObjectiveTerm, ...] = terms
        self._order = sorted(range(len(terms)), key=lambda i: terms[i].cost)
        # lower bound of the terms not yet evaluated, after each evaluation in that order (-inf if
        # one is unbounded), for term_values_below
        order = self._order
        self._rest = [sum(terms[j].lower_bound for j in order[k + 1 :]) for k in range(len(order))]

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(t.name for t in self.terms)

    def __getitem__(self, name: str) -> ObjectiveTerm:
        for t in self.terms:
            if t.name == name:
                return t
        raise KeyError(f"no term named {name!r}; the objective has {list(self.names)}")

    def __contains__(self, name: object) -> bool:
        return name in self.names

    def __add__(self, other: ObjectiveTerm | Objective) -> Objective:
        if isinstance(other, Objective):
            return Objective(self.terms + other.terms)
        if isinstance(other, ObjectiveTerm):
            return Objective(self.terms + (other,))
        return NotImplemented

    def __radd__(self, other: Any) -> Objective:
        if other == 0:
            return self
        return NotImplemented

    def __repr__(self) -> str:
        return "Objective(" + " + ".join(repr(t) for t in self.terms) + ")"

    def replace(self, name: str, term: ObjectiveTerm) -> Objective:
        """A new objective with the term called ``name`` replaced by ``term``."""
        self[name]  # raises KeyError naming the terms
        return Objective(term if t.name == name else t for t in self.terms)

    # ------------------------------------------------------------------ evaluation
    def _check(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        if x.ndim != 2 or u.ndim != 2 or x.shape[0] != u.shape[0] + 1:
            raise ProblemError(
                f"Objective: states must be [T+1, n] and controls [T, m]; got {x.shape}, {u.shape}."
            )
        return x, u

    def term_values(self, x: np.ndarray, u: np.ndarray) -> dict[str, float]:
        """Every term's value, keyed by name (the total is their sum)."""
        x, u = self._check(x, u)
        return {t.name: float(t.value(x, u)) for t in self.terms}

    def value(self, x: np.ndarray, u: np.ndarray) -> float:
        return float(sum(self.term_values(x, u).values()))

    def term_values_below(
        self, x: np.ndarray, u: np.ndarray, limit: float
    ) -> dict[str, float] | None:
        """Term values if the total can be ``<= limit``, else None (possibly before every term is
        evaluated).

        Terms are evaluated cheap first (:attr:`ObjectiveTerm.cost`); once the values so far plus
        the remaining terms' :attr:`~ObjectiveTerm.lower_bound` exceed ``limit`` the candidate is
        rejected. The decision is the same as ``value(x, u) <= limit``; only the work differs.
        """
        terms, order, rest = self.terms, self._order, self._rest
        total = 0.0
        vals: dict[str, float] = {}
        for k, i in enumerate(order):
            t = terms[i]
            v = float(t.value(x, u))
            vals[t.name] = v
            total += v
            if not total + rest[k] <= limit:  # NaN rejects
                return None
        return {t.name: vals[t.name] for t in terms}

    def term_values_and_gradient(
        self, x: np.ndarray, u: np.ndarray
    ) -> tuple[dict[str, float], np.ndarray, np.ndarray]:
        """``(term values, gx [T+1, n], gu [T, m])`` with the gradients of the total."""
        x, u = self._check(x, u)
        gx = np.zeros_like(x)
        gu = np.zeros_like(u)
        vals = {}
        for t in self.terms:
            v, tx, tu = t.value_and_gradient(x, u)
            vals[t.name] = float(v)
            gx += tx
            gu += tu
        return vals, gx, gu

    def value_and_gradient(
        self, x: np.ndarray, u: np.ndarray
    ) -> tuple[float, np.ndarray, np.ndarray]:
        vals, gx, gu = self.term_values_and_gradient(x, u)
        return float(sum(vals.values())), gx, gu

    def gradient(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        _, gx, gu = self.term_values_and_gradient(x, u)
        return gx, gu

    def stage_hessian(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The summed :meth:`ObjectiveTerm.stage_hessian` of the terms that know theirs,
        ``(Hx [T+1, n, n], Hu [T, m, m])`` (zeros where none does)."""
        x, u = self._check(x, u)
        Hx = np.zeros((x.shape[0], x.shape[1], x.shape[1]))
        Hu = np.zeros((u.shape[0], u.shape[1], u.shape[1]))
        for t in self.terms:
            H = t.stage_hessian(x, u)
            if H is None:
                continue
            if H[0] is not None:
                Hx += H[0]
            if H[1] is not None:
                Hu += H[1]
        return Hx, Hu


class GoalTerm(ObjectiveTerm):
    """Goal penalty ``(x_T - x_f)^T Q_f (x_T - x_f)`` on the state dims ``dims`` (docs/method.md
    §3)."""

    name = "goal"
    lower_bound = 0.0

    def __init__(
        self,
        goal: Sequence[float] | np.ndarray,
        Q_f: float | np.ndarray = 1000.0,
        dims: Sequence[int] = (0, 1),
    ) -> None:
        self.dims = _check_dims(dims, "GoalTerm")
        try:
            self.goal = np.array(goal, dtype=float).reshape(-1)  # a copy of the caller's goal
        except (TypeError, ValueError) as exc:
            raise ProblemError(f"GoalTerm: goal must be numbers, got {goal!r}.") from exc
        if self.goal.shape != (len(self.dims),) or not np.all(np.isfinite(self.goal)):
            raise ProblemError(
                f"GoalTerm: goal must be finite with one entry per dim {self.dims}, got {goal!r}."
            )
        self.goal.flags.writeable = False
        self.Q_f = as_weight_matrix(Q_f, len(self.dims), "GoalTerm: Q_f")
        self.Q_f.flags.writeable = False
        # The early rejection of the line search trusts this bound: an indefinite Q_f has none.
        self.lower_bound = _psd_lower_bound(self.Q_f)
        self._idx = list(self.dims)

    def value(self, x: np.ndarray, u: np.ndarray) -> float:
        _check_state_dims(x, self.dims, "GoalTerm")
        e = x[-1, self._idx] - self.goal
        return float(e @ self.Q_f @ e)

    def gradient(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        _check_state_dims(x, self.dims, "GoalTerm")
        gx = np.zeros_like(x)
        gx[-1, self._idx] = 2.0 * self.Q_f @ (x[-1, self._idx] - self.goal)
        return gx, np.zeros_like(u)

    def value_and_gradient(
        self, x: np.ndarray, u: np.ndarray
    ) -> tuple[float, np.ndarray, np.ndarray]:
        """Value and gradient from one residual ``e = x_T - x_f`` (the arithmetic of
        :meth:`value` and :meth:`gradient`: the same numbers to the bit)."""
        _check_state_dims(x, self.dims, "GoalTerm")
        e = x[-1, self._idx] - self.goal
        gx = np.zeros_like(x)
        gx[-1, self._idx] = 2.0 * self.Q_f @ e
        return float(e @ self.Q_f @ e), gx, np.zeros_like(u)

    def stage_hessian(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, None] | None:
        if self.lower_bound < 0.0:  # an indefinite Q_f has no Gauss-Newton part
            return None
        n = x.shape[1]
        Hx = np.zeros((x.shape[0], n, n))
        Hx[-1][np.ix_(self._idx, self._idx)] = 2.0 * self.Q_f
        return Hx, None


class ControlTerm(ObjectiveTerm):
    """Control effort ``1/2 h sum_t u_t^T R u_t`` (docs/method.md §3: R = 0.1 I, h = 1)."""

    name = "control"
    lower_bound = 0.0

    def __init__(self, R: float | np.ndarray = 0.1, h: float = 1.0) -> None:
        self.h = check_float("h", h, minimum=0.0, strict_min=True, what="ControlTerm")
        try:
            R_in = np.array(R, dtype=float)  # a copy of the caller's weight
        except (TypeError, ValueError) as exc:
            raise ProblemError(
                f"ControlTerm: R must be a scalar or an [m, m] matrix, got {R!r}."
            ) from exc
        if R_in.ndim not in (0, 2) or (R_in.ndim == 2 and R_in.shape[0] != R_in.shape[1]):
            raise ProblemError(f"ControlTerm: R must be a scalar or an [m, m] matrix, got {R!r}.")
        # validated now (finite, symmetric), not at the first evaluation
        d = 1 if R_in.ndim == 0 else R_in.shape[0]
        checked = as_weight_matrix(R_in, d, "ControlTerm: R")
        self._R_in = R_in
        # The early rejection of the line search trusts this bound: an indefinite R has none.
        self.lower_bound = _psd_lower_bound(checked)
        self._R: dict[int, np.ndarray] = {}

    def R(self, m: int) -> np.ndarray:
        if m not in self._R:
            self._R[m] = as_weight_matrix(self._R_in, m, "ControlTerm: R")
        return self._R[m]

    def value(self, x: np.ndarray, u: np.ndarray) -> float:
        return float(0.5 * self.h * np.einsum("ti,ij,tj->", u, self.R(u.shape[1]), u))

    def gradient(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return np.zeros_like(x), self.h * u @ self.R(u.shape[1])

    def value_and_gradient(
        self, x: np.ndarray, u: np.ndarray
    ) -> tuple[float, np.ndarray, np.ndarray]:
        """Value and gradient with one look-up of ``R`` (the numbers of :meth:`value` and
        :meth:`gradient` to the bit)."""
        R = self.R(u.shape[1])
        value = float(0.5 * self.h * np.einsum("ti,ij,tj->", u, R, u))
        return value, np.zeros_like(x), self.h * u @ R

    def stage_hessian(self, x: np.ndarray, u: np.ndarray) -> tuple[None, np.ndarray] | None:
        if self.lower_bound < 0.0:
            return None
        return None, np.broadcast_to(self.h * self.R(u.shape[1]), (u.shape[0],) + (u.shape[1],) * 2)


class BoundaryTerm(ObjectiveTerm):
    """Boundary penalty ``c * sum_t sum_d dist(x_t[d], [lo, hi])^2`` (docs/method.md §3: c = 1e5,
    unit box). ``lo`` and ``hi`` may also be one value per dimension in ``dims`` (a rectangle)."""

    name = "boundary"
    lower_bound = 0.0

    def __init__(
        self,
        lo: float | Sequence[float] | np.ndarray = 0.0,
        hi: float | Sequence[float] | np.ndarray = 1.0,
        c: float = 1e5,
        dims: Sequence[int] = (0, 1),
    ) -> None:
        what = "BoundaryTerm"
        self.lo: float | np.ndarray
        self.hi: float | np.ndarray
        if np.ndim(lo) == 0 and np.ndim(hi) == 0:
            self.lo, self.hi = _finite_float("lo", lo, what), _finite_float("hi", hi, what)
        else:  # one interval per dimension
            try:
                self.lo = np.array(np.broadcast_to(np.asarray(lo, dtype=float), (len(dims),)))
                self.hi = np.array(np.broadcast_to(np.asarray(hi, dtype=float), (len(dims),)))
            except (TypeError, ValueError) as exc:
                raise ProblemError(
                    f"BoundaryTerm: lo and hi must be numbers or one per dimension of {dims}, got "
                    f"lo={lo!r}, hi={hi!r}."
                ) from exc
        self.c = _finite_float("c", c, what)
        if not (np.all(np.isfinite(self.lo)) and np.all(np.isfinite(self.hi))) or not np.all(
            np.asarray(self.lo) < np.asarray(self.hi)
        ):
            raise ProblemError(f"BoundaryTerm: need finite lo < hi, got lo={lo!r}, hi={hi!r}.")
        if not np.isfinite(self.c) or self.c < 0:
            raise ProblemError(f"BoundaryTerm: c must be finite and >= 0, got {c!r}.")
        self.dims = _check_dims(dims, "BoundaryTerm")
        self._idx = list(self.dims)

    def _excess(self, x: np.ndarray) -> np.ndarray:
        _check_state_dims(x, self.dims, "BoundaryTerm")
        p = x[:, self._idx]
        return np.maximum(p - self.hi, 0.0) - np.maximum(self.lo - p, 0.0)

    def value(self, x: np.ndarray, u: np.ndarray) -> float:
        return float(self.c * np.sum(self._excess(x) ** 2))

    def gradient(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        gx = np.zeros_like(x)
        gx[:, self._idx] = 2.0 * self.c * self._excess(x)
        return gx, np.zeros_like(u)

    def value_and_gradient(
        self, x: np.ndarray, u: np.ndarray
    ) -> tuple[float, np.ndarray, np.ndarray]:
        """Value and gradient from one excess (distance outside the box; the numbers of
        :meth:`value` and :meth:`gradient` to the bit)."""
        ex = self._excess(x)
        gx = np.zeros_like(x)
        gx[:, self._idx] = 2.0 * self.c * ex
        return float(self.c * np.sum(ex**2)), gx, np.zeros_like(u)

    def stage_hessian(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, None]:
        """``2 c`` on the diagonal of each coordinate outside the box (the one-sided quadratic's
        curvature there)."""
        n = x.shape[1]
        Hx = np.zeros((x.shape[0], n, n))
        out = self._excess(x) != 0.0
        for j, d in enumerate(self._idx):
            Hx[:, d, d] = np.where(out[:, j], 2.0 * self.c, 0.0)
        return Hx, None


class CallableTerm(ObjectiveTerm):
    """A term from Python callables ``fn(x, u) -> float`` and ``grad(x, u) -> (gx, gu)``.

    Without ``grad`` the gradient is taken by central finite differences with step ``fd_step``:
    ``2 ((T+1) n + T m)`` calls of ``fn`` per gradient, so slow for long horizons. Prefer an
    analytic ``grad`` or :class:`CasadiTerm`.
    """

    def __init__(
        self,
        fn: Callable[[np.ndarray, np.ndarray], float],
        grad: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]] | None = None,
        name: str = "callable",
        fd_step: float = 1e-6,
    ) -> None:
        if not callable(fn) or (grad is not None and not callable(grad)):
            raise ProblemError("CallableTerm: fn (and grad if given) must be callable.")
        step = _finite_float("fd_step", fd_step, "CallableTerm")
        if step <= 0:
            raise ProblemError(f"CallableTerm: fd_step must be positive, got {fd_step!r}.")
        self.fn, self.grad, self.name, self.fd_step = fn, grad, str(name), step

    def value(self, x: np.ndarray, u: np.ndarray) -> float:
        return float(self.fn(x, u))

    def gradient(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self.grad is not None:
            gx, gu = self.grad(x, u)
            gx, gu = np.asarray(gx, dtype=float), np.asarray(gu, dtype=float)
            if gx.shape != x.shape or gu.shape != u.shape:
                raise ProblemError(
                    f"CallableTerm {self.name!r}: grad must return arrays shaped like x {x.shape} "
                    f"and u {u.shape}, got {gx.shape} and {gu.shape}."
                )
            return gx, gu
        return central_difference(self.fn, x, u, self.fd_step)


def central_difference(
    fn: Callable[[np.ndarray, np.ndarray], float], x: np.ndarray, u: np.ndarray, eps: float = 1e-6
) -> tuple[np.ndarray, np.ndarray]:
    """Central finite-difference gradient of ``fn(x, u)`` (reference and fallback)."""
    out = []
    for which in (0, 1):
        base = (np.array(x, dtype=float), np.array(u, dtype=float))
        arr = base[which]
        g = np.zeros_like(arr)
        for idx in np.ndindex(arr.shape):
            old = arr[idx]
            arr[idx] = old + eps
            fp = fn(*base)
            arr[idx] = old - eps
            fm = fn(*base)
            arr[idx] = old
            g[idx] = (fp - fm) / (2 * eps)
        out.append(g)
    return out[0], out[1]


class CasadiTerm(ObjectiveTerm):
    """A term written as a CasADi expression; exact gradient by automatic differentiation.

    ``builder(x, u)`` receives CasADi ``SX`` matrices ``x ((T+1) x n)`` and ``u (T x m)`` and
    returns a scalar expression. A CasADi ``Function`` is built once per shape and cached, so a
    change of horizon (e.g. a drill shortening the plan) costs one rebuild.
    """

    def __init__(self, builder: Callable[[Any, Any], Any], name: str = "casadi") -> None:
        if not callable(builder):
            raise ProblemError(f"CasadiTerm: builder must be callable, got {type(builder)!r}.")
        self.builder, self.name = builder, str(name)
        self._fns: dict[tuple[int, int, int], tuple[Any, Any]] = {}

    def _functions(self, x: np.ndarray, u: np.ndarray) -> tuple[Any, Any]:
        key = (x.shape[0], x.shape[1], u.shape[1])
        if key not in self._fns:
            import casadi as ca

            xs = ca.SX.sym("x", x.shape[0], x.shape[1])
            us = ca.SX.sym("u", u.shape[0], u.shape[1])
            try:
                J = ca.SX(self.builder(xs, us))
            except Exception as exc:
                raise ProblemError(
                    f"CasadiTerm {self.name!r}: the builder failed on symbols x {x.shape} and "
                    f"u {u.shape}: {exc}. Write it with casadi operations."
                ) from exc
            if J.shape != (1, 1):
                raise ProblemError(
                    f"CasadiTerm {self.name!r}: the builder must return a scalar, got {J.shape}."
                )
            f = ca.Function(self.name + "_f", [xs, us], [J])
            fg = ca.Function(
                self.name + "_fg", [xs, us], [J, ca.gradient(J, xs), ca.gradient(J, us)]
            )
            self._fns[key] = (f, fg)
        return self._fns[key]

    def value(self, x: np.ndarray, u: np.ndarray) -> float:
        f, _ = self._functions(x, u)
        return float(f(x, u))

    def value_and_gradient(
        self, x: np.ndarray, u: np.ndarray
    ) -> tuple[float, np.ndarray, np.ndarray]:
        _, fg = self._functions(x, u)
        J, gx, gu = fg(x, u)
        return float(J), np.asarray(gx).reshape(x.shape), np.asarray(gu).reshape(u.shape)

    def gradient(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        _, gx, gu = self.value_and_gradient(x, u)
        return gx, gu
