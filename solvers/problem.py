"""The time-varying linear-quadratic problem that every descent direction solves.

Notation (ARCHITECTURE.md): T controls, states ``z_0 .. z_T``; n states, m controls.

    minimise    sum_{t=0}^{T}   (1/2 z_t' Q_t z_t + q_t' z_t)
              + sum_{t=0}^{T-1} (1/2 v_t' R_t v_t + r_t' v_t)
    subject to  z_{t+1} = A_t z_t + B_t v_t,   z_0 = z0,   v_min <= v_t <= v_max,
                E_t v_t <= e_t (control rows),   F_t z_t <= f_t (state rows),
                |v_t - c_t|_2 <= rho_t (a norm ball on the controls: a second-order cone).

Every constraint is optional; :attr:`LQProblem.constraint_kinds` says which are present, and
:func:`aippms_opt.solvers.solve_lq` refuses, before solving, a kind the chosen backend cannot take.
A polyhedral backend takes the ball as the inscribed regular polygon of :func:`ball_as_polygon`.

The descent direction of projection-based trajectory optimisation (GP-PTO, docs/method.md §3) is
this problem with ``Q_t = R_t = I``, ``q_t = a_t = dJ/dx_t``, ``r_t = b_t = dJ/du_t`` and
``z0 = 0``; :func:`descent_problem` builds it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from aippms_opt.errors import CapabilityError, ProblemError

__all__ = ["LQProblem", "descent_problem", "ball_as_polygon", "polygon_rows", "CONSTRAINT_KINDS"]

#: The constraint kinds a backend may declare: box bounds, linear rows (E and F), the norm ball.
CONSTRAINT_KINDS = ("box", "linear", "soc")
#: Sides of the inscribed polygon that stands for a ball on polyhedral backends.
DEFAULT_BALL_SIDES = 16

# Relative tolerances of the construction checks (scaled by the largest entry of each matrix).
SYMMETRY_RTOL = 1e-9
PSD_RTOL = 1e-10


def _as_array(
    name: str, value: object, shape: tuple[int, ...], *, allow_inf: bool = False
) -> np.ndarray:
    """A read-only float64 copy of ``value`` with exactly ``shape``, or a ProblemError."""
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ProblemError(f"LQProblem.{name} must be a real array, got {type(value)!r}") from exc
    if arr.shape != shape:
        raise ProblemError(
            f"LQProblem.{name} has shape {arr.shape}; expected {shape} from B's shape [T, n, m] "
            "(see the notation block in ARCHITECTURE.md)"
        )
    ok = not np.isnan(arr).any() if allow_inf else np.isfinite(arr).all()
    if not ok:
        bad = np.isnan(arr) if allow_inf else ~np.isfinite(arr)
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        kind = "NaN" if allow_inf else "non-finite"
        raise ProblemError(f"LQProblem.{name} has a {kind} entry at index {idx}: {arr[idx]!r}")
    arr.flags.writeable = False
    return arr


def _check_symmetric(name: str, M: np.ndarray) -> None:
    scale = max(1.0, float(np.abs(M).max(initial=0.0)))
    asym = np.abs(M - np.swapaxes(M, -1, -2))
    if asym.max(initial=0.0) > SYMMETRY_RTOL * scale:
        worst = int(np.argmax(asym.max(axis=(-2, -1))))
        raise ProblemError(
            f"LQProblem.{name}[{worst}] is not symmetric (max |M - M'| = {asym[worst].max():.3g}); "
            f"pass 0.5 * (M + M') if the asymmetry is round-off"
        )


def _extreme_eigenvalues(M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Smallest and largest eigenvalue of each symmetric matrix in ``M [T, k, k]``.

    Closed form for k <= 2 (the rover's case, where ``eigvalsh`` would dominate construction).
    """
    k = M.shape[-1]
    if k == 1:
        return M[:, 0, 0], M[:, 0, 0]
    if k == 2:
        mean = 0.5 * (M[:, 0, 0] + M[:, 1, 1])
        radius = np.hypot(0.5 * (M[:, 0, 0] - M[:, 1, 1]), M[:, 0, 1])
        return mean - radius, mean + radius
    eig = np.linalg.eigvalsh(M)
    return eig[:, 0], eig[:, -1]


def _check_definite(name: str, M: np.ndarray, *, strict: bool) -> None:
    low, high = _extreme_eigenvalues(M)
    scale = max(1.0, float(np.abs(high).max()), float(np.abs(low).max()))
    worst = int(np.argmin(low))
    limit = PSD_RTOL * scale
    if (strict and low[worst] <= limit) or (not strict and low[worst] < -limit):
        need = "positive definite" if strict else "positive semidefinite"
        raise ProblemError(
            f"LQProblem.{name}[{worst}] must be {need}; its smallest eigenvalue is "
            f"{low[worst]:.6g} (largest in magnitude {scale:.6g}). "
            + ("Add a small multiple of the identity." if strict else "Check the cost Hessian.")
        )


@dataclass(frozen=True, eq=False)
class LQProblem:
    """A time-varying LQ problem over horizon T with optional box bounds on the controls.

    Parameters
    ----------
    A : array ``[T, n, n]``
        State matrices of ``z_{t+1} = A_t z_t + B_t v_t``.
    B : array ``[T, n, m]``
        Control matrices.
    Q : array ``[T+1, n, n]``
        State cost Hessians, symmetric positive semidefinite (``Q[T]`` is the terminal cost).
    q : array ``[T+1, n]``
        State cost linear terms.
    R : array ``[T, m, m]``
        Control cost Hessians, symmetric positive definite.
    r : array ``[T, m]``
        Control cost linear terms.
    z0 : array ``[n]``, optional
        Initial state (zero for a descent direction, the default).
    v_min, v_max : array ``[T, m]``, optional
        Box bounds on the controls; ``-inf`` / ``+inf`` entries mean no bound on that entry.
    E, e : arrays ``[T, p, m]``, ``[T, p]``, optional (both or neither)
        Linear rows on the controls, ``E_t v_t <= e_t``.
    F, f : arrays ``[T+1, r, n]``, ``[T+1, r]``, optional (both or neither)
        Linear rows on the states, ``F_t z_t <= f_t`` (a row at ``t = 0`` acts on the fixed
        ``z0``: it must hold there or the problem is infeasible).
    ball_center, ball_radius : arrays ``[T, m]``, ``[T]``, optional (both or neither)
        A norm ball on the controls, ``|v_t - c_t|_2 <= rho_t`` with ``rho_t >= 0``. The
        linearised speed limit of the rover is the ball around ``-u_t`` of radius ``max_speed``.

    Raises
    ------
    ProblemError
        On a wrong shape, a non-finite entry, an asymmetric or indefinite Hessian,
        ``v_min > v_max``, a negative radius, or half of a pair (``E`` without ``e``, ...).

    Notes
    -----
    Every array is copied to a read-only float64 array, so a problem never changes after it is
    built. ``has_bounds`` is True only when some bound entry is finite.
    """

    A: np.ndarray
    B: np.ndarray
    Q: np.ndarray
    q: np.ndarray
    R: np.ndarray
    r: np.ndarray
    z0: np.ndarray = None  # type: ignore[assignment]  # None: zeros (set in __post_init__)
    v_min: np.ndarray | None = None
    v_max: np.ndarray | None = None
    E: np.ndarray | None = None
    e: np.ndarray | None = None
    F: np.ndarray | None = None
    f: np.ndarray | None = None
    ball_center: np.ndarray | None = None
    ball_radius: np.ndarray | None = None

    def __post_init__(self) -> None:
        B = np.asarray(self.B)
        if B.ndim != 3 or min(B.shape) < 1:
            raise ProblemError(
                f"LQProblem.B must have shape [T, n, m] with T, n, m >= 1; got {B.shape}"
            )
        T, n, m = B.shape
        put = object.__setattr__
        put(self, "A", _as_array("A", self.A, (T, n, n)))
        put(self, "B", _as_array("B", self.B, (T, n, m)))
        put(self, "Q", _as_array("Q", self.Q, (T + 1, n, n)))
        put(self, "q", _as_array("q", self.q, (T + 1, n)))
        put(self, "R", _as_array("R", self.R, (T, m, m)))
        put(self, "r", _as_array("r", self.r, (T, m)))
        put(self, "z0", _as_array("z0", np.zeros(n) if self.z0 is None else self.z0, (n,)))
        _check_symmetric("Q", self.Q)
        _check_symmetric("R", self.R)
        _check_definite("Q", self.Q, strict=False)
        _check_definite("R", self.R, strict=True)
        lo = None if self.v_min is None else _as_array("v_min", self.v_min, (T, m), allow_inf=True)
        hi = None if self.v_max is None else _as_array("v_max", self.v_max, (T, m), allow_inf=True)
        if lo is not None and np.isposinf(lo).any():
            raise ProblemError("LQProblem.v_min has a +inf entry: no control could satisfy it")
        if hi is not None and np.isneginf(hi).any():
            raise ProblemError("LQProblem.v_max has a -inf entry: no control could satisfy it")
        if lo is not None and hi is not None and (lo > hi).any():
            idx = tuple(int(i) for i in np.argwhere(lo > hi)[0])
            raise ProblemError(
                f"LQProblem.v_min[{idx}] = {lo[idx]} exceeds v_max[{idx}] = {hi[idx]}: "
                "the bounds are infeasible"
            )
        put(self, "v_min", lo)
        put(self, "v_max", hi)
        for mat, vec, shape in (("E", "e", (T, m)), ("F", "f", (T + 1, n))):
            M, c = getattr(self, mat), getattr(self, vec)
            if (M is None) != (c is None):
                raise ProblemError(
                    f"LQProblem.{mat} and LQProblem.{vec} come together (rows "
                    f"{mat}_t . <= {vec}_t); got only {mat if c is None else vec}"
                )
            if M is None:
                continue
            try:
                M = np.array(M, dtype=np.float64)
            except (TypeError, ValueError) as exc:  # a string or a ragged nested list
                raise ProblemError(
                    f"LQProblem.{mat} must be a real array of shape {(shape[0], 'rows', shape[1])}"
                    f", got {type(M).__name__}: {exc}"
                ) from exc
            rows = M.shape[1] if M.ndim == 3 else -1
            put(self, mat, _as_array(mat, M, (shape[0], rows, shape[1])))
            put(self, vec, _as_array(vec, c, (shape[0], rows)))
        if (self.ball_center is None) != (self.ball_radius is None):
            raise ProblemError(
                "LQProblem.ball_center and LQProblem.ball_radius come together "
                "(|v_t - c_t| <= rho_t); pass both or neither"
            )
        if self.ball_center is not None:
            put(self, "ball_center", _as_array("ball_center", self.ball_center, (T, m)))
            radius = _as_array("ball_radius", self.ball_radius, (T,))
            put(self, "ball_radius", radius)
            if (radius < 0).any():
                t = int(np.argmax(radius < 0))
                raise ProblemError(
                    f"LQProblem.ball_radius[{t}] = {radius[t]} is negative: no control "
                    "lies in the ball; radii must be >= 0"
                )

    @classmethod
    def _trusted(cls, **fields: np.ndarray | None) -> LQProblem:
        """A problem from arrays its caller has already made what ``__post_init__`` makes them
        (read-only float64 of the right shapes, finite, ``Q``/``R`` symmetric and definite):
        no copy, no check. Private fast path of the optimiser's descent step
        (:func:`aippms_opt.optim.pto.descent_direction`), which builds the same arrays every
        iteration; anything built from user input goes through ``LQProblem(...)``."""
        unknown = fields.keys() - _FIELDS.keys()
        if unknown:
            raise TypeError(f"LQProblem._trusted: unknown fields {sorted(unknown)}")
        problem = object.__new__(cls)
        vars(problem).update(_FIELDS, **fields)  # frozen: the instance dict, not __setattr__
        return problem

    # --- sizes -------------------------------------------------------------------------------
    @property
    def T(self) -> int:
        """Horizon: the number of controls."""
        return self.B.shape[0]

    @property
    def n(self) -> int:
        """State dimension."""
        return self.B.shape[1]

    @property
    def m(self) -> int:
        """Control dimension."""
        return self.B.shape[2]

    @property
    def has_bounds(self) -> bool:
        """Whether any control bound entry is finite (an inequality constraint is present)."""
        return bool(
            (self.v_min is not None and np.isfinite(self.v_min).any())
            or (self.v_max is not None and np.isfinite(self.v_max).any())
        )

    @property
    def p_rows(self) -> int:
        """Linear rows on the controls per stage (0 without ``E``)."""
        return 0 if self.E is None else self.E.shape[1]

    @property
    def r_rows(self) -> int:
        """Linear rows on the states per stage (0 without ``F``)."""
        return 0 if self.F is None else self.F.shape[1]

    @property
    def has_ball(self) -> bool:
        """Whether a norm ball on the controls is present."""
        return self.ball_center is not None

    @property
    def constraint_kinds(self) -> frozenset[str]:
        """The kinds present, a subset of :data:`CONSTRAINT_KINDS` ("box", "linear", "soc")."""
        kinds = set()
        if self.has_bounds:
            kinds.add("box")
        if self.p_rows or self.r_rows:
            kinds.add("linear")
        if self.has_ball:
            kinds.add("soc")
        return frozenset(kinds)

    @property
    def has_constraints(self) -> bool:
        """Whether any inequality constraint is present."""
        return bool(self.constraint_kinds)

    def residuals(self, z: np.ndarray, v: np.ndarray) -> dict[str, np.ndarray]:
        """Every constraint as ``g <= 0`` at ``(z, v)``: one array per kind present.

        Keys: ``"box"`` ``[T, m, 2]`` (``v - v_max``, ``v_min - v``), ``"control_rows"``
        ``[T, p]``, ``"state_rows"`` ``[T+1, r]``, ``"ball"`` ``[T]`` (``|v_t - c_t| - rho_t``).
        """
        z = np.asarray(z, dtype=np.float64)
        v = np.asarray(v, dtype=np.float64)
        out: dict[str, np.ndarray] = {}
        if self.has_bounds:
            lo, hi = self.bounds()
            with np.errstate(invalid="ignore"):
                out["box"] = np.stack((v - hi, lo - v), axis=-1)
        if self.E is not None and self.p_rows:
            out["control_rows"] = np.einsum("tij,tj->ti", self.E, v) - self.e
        if self.F is not None and self.r_rows:
            out["state_rows"] = np.einsum("tij,tj->ti", self.F, z) - self.f
        if self.ball_center is not None:
            out["ball"] = np.linalg.norm(v - self.ball_center, axis=1) - self.ball_radius
        return out

    def max_violation(self, z: np.ndarray, v: np.ndarray) -> float:
        """The largest constraint violation at ``(z, v)`` (0 when feasible or unconstrained)."""
        worst = 0.0
        for g in self.residuals(z, v).values():
            if g.size:
                worst = max(worst, float(np.nanmax(g)))
        return worst

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The bounds as two ``[T, m]`` arrays, with ``-inf`` / ``+inf`` where absent."""
        lo = np.full((self.T, self.m), -np.inf) if self.v_min is None else self.v_min
        hi = np.full((self.T, self.m), np.inf) if self.v_max is None else self.v_max
        return lo, hi

    def objective(self, z: np.ndarray, v: np.ndarray) -> float:
        """The cost of states ``z [T+1, n]`` and controls ``v [T, m]`` (dynamics not checked)."""
        z = np.asarray(z, dtype=np.float64)
        v = np.asarray(v, dtype=np.float64)
        quad_z = np.einsum("ti,tij,tj->", z, self.Q, z)
        quad_v = np.einsum("ti,tij,tj->", v, self.R, v)
        return float(0.5 * (quad_z + quad_v) + np.vdot(self.q, z) + np.vdot(self.r, v))


#: Every field of LQProblem, None (the starting values of :meth:`LQProblem._trusted`).
_FIELDS = dict.fromkeys(f.name for f in dataclasses.fields(LQProblem))


def descent_problem(
    a: np.ndarray,
    b: np.ndarray,
    A: np.ndarray,
    B: np.ndarray,
    *,
    Q_n: float = 1.0,
    R_n: float = 1.0,
    v_min: np.ndarray | None = None,
    v_max: np.ndarray | None = None,
    **constraints: np.ndarray | None,
) -> LQProblem:
    """The GP-PTO descent-direction problem (docs/method.md §3).

    ``min sum a_t' z_t + b_t' v_t + 1/2 Q_n |z_t|^2 + 1/2 R_n |v_t|^2`` subject to
    ``z_{t+1} = A_t z_t + B_t v_t``, ``z_0 = 0``.

    Parameters
    ----------
    a : array ``[T+1, n]``
        Gradient of the objective with respect to the states.
    b : array ``[T, m]``
        Gradient of the objective with respect to the controls.
    A, B : arrays ``[T, n, n]``, ``[T, n, m]``
        Linearised dynamics (for the single integrator ``A_t = I``, ``B_t = h I``).
    Q_n, R_n : float, default 1.0
        Scalar weights of the identity Hessians (paper: ``Q_n = R_n = I``); must be > 0.
    v_min, v_max : arrays ``[T, m]``, optional
        Box bounds on the control direction.
    **constraints
        ``E, e, F, f, ball_center, ball_radius`` of :class:`LQProblem`.
    """
    B = np.asarray(B, dtype=np.float64)
    if B.ndim != 3:
        raise ProblemError(f"descent_problem: B must have shape [T, n, m]; got {B.shape}")
    try:
        ok = bool(np.isfinite(Q_n) and Q_n > 0 and np.isfinite(R_n) and R_n > 0)
    except TypeError:  # e.g. a string: numpy's ufunc error would say nothing about the argument
        ok = False
    if not ok:
        raise ProblemError(
            f"descent_problem: Q_n and R_n must be finite and > 0; got {Q_n!r}, {R_n!r}"
        )
    T, n, m = B.shape
    return LQProblem(
        A=A,
        B=B,
        Q=np.broadcast_to(Q_n * np.eye(n), (T + 1, n, n)),
        q=a,
        R=np.broadcast_to(R_n * np.eye(m), (T, m, m)),
        r=b,
        z0=np.zeros(n),
        v_min=v_min,
        v_max=v_max,
        **constraints,
    )


def polygon_rows(sides: int) -> tuple[np.ndarray, float]:
    """Outward unit normals ``[sides, 2]`` of the regular ``sides``-gon inscribed in the unit
    circle, and its inradius ``cos(pi / sides)``.

    The polygon (vertices at angles ``2 pi k / sides``) is ``{w : a_k' w <= cos(pi / sides)}``;
    it lies inside the disc and contains the disc of radius ``cos(pi / sides)``, so as a stand-in
    for the disc it is conservative by at most ``1 - cos(pi / sides)`` of the radius (0.019 for
    16 sides, 0.0048 for 32).
    """
    if isinstance(sides, bool) or not isinstance(sides, (int, np.integer)) or sides < 3:
        raise ProblemError(f"ball_sides must be an integer >= 3, got {sides!r}")
    angles = (2 * np.arange(sides) + 1) * np.pi / sides
    return np.stack((np.cos(angles), np.sin(angles)), axis=1), float(np.cos(np.pi / sides))


def ball_as_polygon(problem: LQProblem, sides: int = DEFAULT_BALL_SIDES) -> LQProblem:
    """``problem`` with its norm ball replaced by linear control rows (for polyhedral backends).

    For ``m = 2`` the ball ``|v_t - c_t| <= rho_t`` becomes the inscribed regular polygon
    ``a_k' v_t <= a_k' c_t + rho_t cos(pi / sides)`` (:func:`polygon_rows`): feasible for the
    ball, conservative by ``1 - cos(pi / sides)`` of the radius. For ``m = 1`` the ball is the
    interval ``c_t - rho_t <= v_t <= c_t + rho_t`` (exact). The rows are appended after ``E``.

    Raises
    ------
    CapabilityError
        For ``m > 2`` (no polygon is built; use a backend that takes the cone natively).
    """
    c, rho = problem.ball_center, problem.ball_radius
    if c is None or rho is None:
        return problem
    T, m = problem.T, problem.m
    if m == 1:
        normals, inradius = np.array([[1.0], [-1.0]]), 1.0
    elif m == 2:
        normals, inradius = polygon_rows(sides)
    else:
        raise CapabilityError(
            f"a norm ball on {m} controls has no polygon stand-in here (m <= 2 only); use a "
            "backend that takes second-order cones natively (clarabel, cvxpy)"
        )
    E_ball = np.broadcast_to(normals, (T, *normals.shape))
    e_ball = c @ normals.T + inradius * rho[:, None]
    E = E_ball if problem.E is None else np.concatenate((problem.E, E_ball), axis=1)
    e = e_ball if problem.e is None else np.concatenate((problem.e, e_ball), axis=1)
    return dataclasses.replace(problem, E=E, e=e, ball_center=None, ball_radius=None)
