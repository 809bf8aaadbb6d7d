"""The Rover Exploration world (docs/method.md §1): settings, public facts and the true world.

- :class:`RoverProblem` holds the settings of one world (budget, sigma_s, seed, map parameters,
  costs) and is validated when built; :meth:`RoverProblem.make_world` draws the world.
- :class:`WorldFacts` is everything a planner may know: start, goal, budget, sensors, lattice; never
  the true map.
- :class:`RoverWorld` owns the true map and answers readings; only the simulator should hold it.

Seeding: see :mod:`~aippms_opt.problems.seeding`; the map, the start jitter, the reading noise and
the planner each have their own stream of the seed.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, fields
from dataclasses import field as dc_field
from typing import Any, cast

import numpy as np

from aippms_opt.errors import ProblemError

from ._checks import check_float, check_int, check_point, frozen_array
from .fields import (
    UNIT_BOUNDS,
    Bounds,
    Field,
    check_bounds,
    domain_scale,
    grid_indices,
    jacksboro_window,
    load_field,
)
from .maps import MAP_FAMILIES, generate_gp_map, generate_map, lattice_points
from .obstacles import (
    Disc,
    Polygon,
    check_obstacles,
    inside_any,
    obstacle_from_dict,
    path_length,
    shortest_path,
)
from .seeding import stream_rng
from .sensors import DRILL, DRILL_NOISE_VAR, SENSOR_NAMES, SPECTROMETER, Sensor, drill, spectrometer

__all__ = [
    "START_BASE",
    "START_JITTER_STD",
    "generate_map",
    "lattice_points",
    "jittered_start",
    "WorldFacts",
    "RoverProblem",
    "RoverWorld",
]

#: Start rule (docs/method.md §1): x0 = START_BASE + |N(0, START_JITTER_STD^2)| per coordinate.
START_BASE: tuple[float, float] = (0.003, 0.01)
START_JITTER_STD = 0.01
_BOUNDS = (0.0, 1.0)


def jittered_start(seed: int, bounds: Bounds = UNIT_BOUNDS) -> np.ndarray:
    """The paper's start of seed ``seed``: ``(0.003, 0.01) + |N(0, 0.01^2)|`` ("start" stream).

    On another domain the same relative position: ``lower + u * (upper - lower)``.
    """
    jitter = np.abs(stream_rng(seed, "start").normal(0.0, START_JITTER_STD, size=2))
    u = np.minimum(np.asarray(START_BASE) + jitter, _BOUNDS[1])
    if tuple(bounds) == UNIT_BOUNDS:
        return u
    lo, span = _lower_span(bounds)
    return lo + u * span


def _lower_span(bounds: Bounds) -> tuple[np.ndarray, np.ndarray]:
    (x0, x1), (y0, y1) = bounds
    return np.array([x0, y0]), np.array([x1 - x0, y1 - y0])


@dataclass(frozen=True, eq=False)
class WorldFacts:
    """Everything a planner may know about a world (no true map).

    Attributes
    ----------
    start, goal
        ``[2]`` points in the domain.
    budget
        Energy budget b.
    sigma_s
        Spectrometer noise standard deviation.
    spectrometer, drill
        The two sensors (noise variance, cost on top of the step).
    step_cost, drill_cost, max_speed
        Energy of a step (1), extra energy of a drill (3), largest move per step (0.1).
    n
        Lattice size; ``lattice`` is ``lattice_points(n)``, ``[n*n, 2]``.
    seed
        The world seed (planners draw from ``RoverProblem.planner_rng``, not from this).
    bounds
        The domain, given as ``((x_min, x_max), (y_min, y_max))`` or ``(lo, hi)`` for the square
        ``[lo, hi]^2``. Kept as ``(lo, hi)`` on a square (so ``BoundaryTerm(*facts.bounds)`` works)
        and as the pair of intervals otherwise; :attr:`domain` is always the pair of intervals.
    obstacles
        Keep-out :class:`~aippms_opt.problems.Disc` s and
        :class:`~aippms_opt.problems.Polygon` s; no step may cross one.
    """

    start: np.ndarray
    goal: np.ndarray
    budget: float
    sigma_s: float
    spectrometer: Sensor
    drill: Sensor
    step_cost: float
    drill_cost: float
    max_speed: float
    n: int
    lattice: np.ndarray
    seed: int
    bounds: Bounds = UNIT_BOUNDS
    obstacles: tuple[Disc | Polygon, ...] = ()
    domain: Bounds = dc_field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        bounds = check_bounds(self.bounds)
        object.__setattr__(self, "domain", bounds)
        object.__setattr__(self, "bounds", bounds[0] if bounds[0] == bounds[1] else bounds)
        for name in ("start", "goal"):
            point = check_point(name, getattr(self, name), bounds)
            object.__setattr__(self, name, frozen_array(point))
        object.__setattr__(self, "obstacles", check_obstacles(self.obstacles, bounds))
        for name in ("budget", "step_cost", "max_speed"):
            value = check_float(name, getattr(self, name), minimum=0.0, strict_min=True)
            object.__setattr__(self, name, value)
        object.__setattr__(self, "sigma_s", check_float("sigma_s", self.sigma_s, minimum=0.0))
        object.__setattr__(
            self, "drill_cost", check_float("drill_cost", self.drill_cost, minimum=0)
        )
        object.__setattr__(self, "n", check_int("n", self.n, minimum=2))
        object.__setattr__(self, "seed", check_int("seed", self.seed, minimum=0))
        for name, kind in (("spectrometer", SPECTROMETER), ("drill", DRILL)):
            sensor = getattr(self, name)
            if not isinstance(sensor, Sensor) or sensor.name != kind:
                raise ProblemError(
                    f"WorldFacts.{name} must be a Sensor named {kind!r}, got {sensor!r}."
                )
        lattice = np.asarray(self.lattice, dtype=float)
        if lattice.shape != (self.n * self.n, 2):
            raise ProblemError(
                f"WorldFacts.lattice must have shape [{self.n * self.n}, 2] for n = {self.n}, "
                f"got {lattice.shape}; use lattice_points(n)."
            )
        object.__setattr__(self, "lattice", frozen_array(lattice))

    @property
    def lower(self) -> np.ndarray:
        """``[x_min, y_min]``."""
        return np.array([self.domain[0][0], self.domain[1][0]])

    @property
    def upper(self) -> np.ndarray:
        """``[x_max, y_max]``."""
        return np.array([self.domain[0][1], self.domain[1][1]])

    @property
    def scale(self) -> float:
        """The longer side of the domain (1 on the unit square): the unit of the default belief
        and evaluation length scales."""
        return domain_scale(self.domain)

    @property
    def box(self) -> tuple[float, float] | tuple[np.ndarray, np.ndarray]:
        """``(lo, hi)`` for a boundary penalty: two numbers on a square ``[lo, hi]^2``, else the
        arrays :attr:`lower` and :attr:`upper`."""
        (x0, x1), (y0, y1) = self.domain
        if (x0, x1) == (y0, y1):
            return (x0, x1)
        return (self.lower, self.upper)

    @property
    def square_bounds(self) -> tuple[float, float]:
        """``(lo, hi)`` of a square domain ``[lo, hi]^2``; raises for another rectangle."""
        (x0, x1), (y0, y1) = self.domain
        if (x0, x1) != (y0, y1):
            raise ProblemError(
                f"this method needs a square domain [lo, hi]^2, got {self.domain}; give the field "
                "square bounds (e.g. --bounds 0,1,0,1) or use another planner."
            )
        return (x0, x1)

    def sensor(self, name: str) -> Sensor:
        """The sensor called ``name`` ("spectrometer" or "drill")."""
        if name == SPECTROMETER:
            return self.spectrometer
        if name == DRILL:
            return self.drill
        raise ProblemError(f"unknown sensor {name!r}; known sensors are {SENSOR_NAMES}.")

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dictionary (the lattice is left out: it is ``lattice_points(n)``)."""
        return {
            "start": self.start.tolist(),
            "goal": self.goal.tolist(),
            "budget": self.budget,
            "sigma_s": self.sigma_s,
            "spectrometer": self.spectrometer.to_dict(),
            "drill": self.drill.to_dict(),
            "step_cost": self.step_cost,
            "drill_cost": self.drill_cost,
            "max_speed": self.max_speed,
            "n": self.n,
            "seed": self.seed,
            "bounds": list(self.bounds)
            if self.domain == UNIT_BOUNDS
            else [list(b) for b in self.domain],
            "obstacles": [ob.to_dict() for ob in self.obstacles],
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> WorldFacts:
        """Rebuild facts from :meth:`to_dict` output."""
        data = dict(data)
        try:
            data["spectrometer"] = Sensor.from_dict(data["spectrometer"])
            data["drill"] = Sensor.from_dict(data["drill"])
            data["bounds"] = check_bounds(data.get("bounds", _BOUNDS))
            data["obstacles"] = tuple(obstacle_from_dict(o) for o in data.get("obstacles", ()))
            data["lattice"] = lattice_points(data["n"], data["bounds"])
            return cls(**data)
        except (KeyError, TypeError) as exc:
            raise ProblemError(f"malformed WorldFacts dictionary: {exc}.") from exc

    def __repr__(self) -> str:
        return (
            f"WorldFacts(start=({self.start[0]:.4f}, {self.start[1]:.4f}), "
            f"goal=({self.goal[0]:g}, {self.goal[1]:g}), budget={self.budget:g}, "
            f"sigma_s={self.sigma_s:g}, step_cost={self.step_cost:g}, "
            f"drill_cost={self.drill_cost:g}, drill_noise_var={self.drill.noise_var:g}, "
            f"max_speed={self.max_speed:g}, n={self.n}, seed={self.seed})"
        )


@dataclass(frozen=True)
class RoverProblem:
    """Settings of one Rover Exploration world (docs/method.md §1 defaults), validated when built.

    Parameters
    ----------
    budget
        Energy budget b (finite, > 0, at least :attr:`min_budget`).
    sigma_s
        Spectrometer noise standard deviation (finite, >= 0).
    seed
        World seed (integer >= 0); trial i of a benchmark uses seed i.
    n, beta, p_g
        Planning lattice size (>= 2; ``n x n`` points over the domain), number of measurement levels
        (>= 1), neighbour-mean probability [0, 1].
    map_family
        "paper" (the paper's rule, :func:`generate_map`), "gp" (a smooth GP draw,
        :func:`generate_gp_map`; ``beta`` and ``p_g`` are then unused) or "jacksboro" (a random
        window of the Jacksboro fault elevation model, :func:`jacksboro_window`). Ignored when
        ``field`` is given.
    step_cost, drill_cost, max_speed, drill_noise_var
        Energy per step (> 0), extra energy per drill (> 0), largest move per step (> 0), drill GP
        noise variance (>= 0).
    goal
        Goal point in the domain; ``None`` for the domain's top-right corner (``(1, 1)`` on the
        unit square, the default).
    start
        Start point in the domain, or ``None`` for the paper's jitter rule
        (:func:`jittered_start`, placed relative to the domain).
    map_offset, map_scale
        The true map is ``map_offset + map_scale * values`` (default 0 and 1: the values as drawn
        or given), for worlds whose mean and variance differ from the belief's prior.
    gp_length_scale
        Length scale of the "gp" map family (> 0, relative to the unit square); the belief's 0.1
        by default.
    field
        A :class:`~aippms_opt.problems.Field` (a map from data) used as the true map, a path
        (``"map.npy"``, ``"map.npz::key"``) read with :func:`~aippms_opt.problems.load_field`, or
        ``None`` to draw one from ``map_family``. Start, goal and ``max_speed`` are in its units.
    bounds
        The domain ``((x_min, x_max), (y_min, y_max))``; default the field's bounds, else the unit
        square. A field is placed on these bounds.
    obstacles
        Keep-out discs and polygons (:class:`~aippms_opt.problems.Disc`,
        :class:`~aippms_opt.problems.Polygon` or their dictionaries). A world whose goal cannot be
        reached within the budget around them is refused here, with the shortest path's length.
    """

    budget: float = 60.0
    sigma_s: float = 0.5
    seed: int = 0
    n: int = 11
    beta: int = 10
    p_g: float = 0.95
    map_family: str = "paper"
    step_cost: float = 1.0
    drill_cost: float = 3.0
    max_speed: float = 0.1
    drill_noise_var: float = DRILL_NOISE_VAR
    goal: tuple[float, float] | None = (1.0, 1.0)
    start: tuple[float, float] | None = None
    gp_length_scale: float = 0.1
    map_offset: float = 0.0
    map_scale: float = 1.0
    field: Field | None = None
    bounds: Bounds | None = None
    obstacles: tuple[Disc | Polygon, ...] = ()
    _start_point: tuple[float, float] = dc_field(init=False, repr=False, compare=False)
    _bounds: Bounds = dc_field(init=False, repr=False, compare=False)
    _path_length: float = dc_field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        put = object.__setattr__
        put(self, "budget", check_float("budget", self.budget, minimum=0.0, strict_min=True))
        put(self, "sigma_s", check_float("sigma_s", self.sigma_s, minimum=0.0))
        put(self, "seed", check_int("seed", self.seed, minimum=0))
        put(self, "n", check_int("n", self.n, minimum=2))
        put(self, "beta", check_int("beta", self.beta, minimum=1))
        put(self, "p_g", check_float("p_g", self.p_g, minimum=0.0, maximum=1.0))
        if self.map_family not in MAP_FAMILIES:
            raise ProblemError(
                f"unknown map_family {self.map_family!r}; choose one of {MAP_FAMILIES}."
            )
        put(self, "map_offset", check_float("map_offset", self.map_offset))
        for name in ("step_cost", "drill_cost", "max_speed", "gp_length_scale", "map_scale"):
            put(self, name, check_float(name, getattr(self, name), minimum=0.0, strict_min=True))
        put(
            self, "drill_noise_var", check_float("drill_noise_var", self.drill_noise_var, minimum=0)
        )
        if self.field is not None and not isinstance(self.field, Field):
            if isinstance(self.field, dict):
                put(self, "field", Field.from_dict(self.field))
            elif isinstance(self.field, (str, os.PathLike)):
                # "path" or "path::key" (an .npz array); the file's own bounds unless given
                path, _, key = str(self.field).partition("::")
                put(self, "field", load_field(path, key=key or None))
            else:
                raise ProblemError(
                    f"field must be a Field (see load_field, field_from_array), got "
                    f"{type(self.field).__name__}."
                )
        if self.bounds is not None:
            put(self, "bounds", check_bounds(self.bounds))
        bounds = self.bounds or (self.field.bounds if self.field is not None else UNIT_BOUNDS)
        put(self, "_bounds", bounds)
        if self.field is not None and self.field.bounds != bounds:
            put(self, "field", self.field.with_bounds(bounds))
        goal = self.goal if self.goal is not None else (bounds[0][1], bounds[1][1])
        goal = check_point("goal", goal, bounds)
        put(self, "goal", goal)
        if self.start is not None:
            put(self, "start", check_point("start", self.start, bounds))
            put(self, "_start_point", self.start)
        else:
            put(self, "_start_point", tuple(float(v) for v in jittered_start(self.seed, bounds)))
        obstacles = check_obstacles(self.obstacles, bounds)
        put(self, "obstacles", obstacles)
        put(self, "_path_length", math.dist(self._start_point, goal))
        if obstacles:
            self._check_obstacle_path(obstacles, bounds)
        if self.budget < self.min_budget - 1e-9:
            detour = " around the obstacles" if obstacles else ""
            raise ProblemError(
                f"budget {self.budget:g} is too small to reach the goal {self.goal} from the start "
                f"({self._start_point[0]:.4f}, {self._start_point[1]:.4f}): the shortest feasible "
                f"path{detour}, of length {self._path_length:.4f}, needs {self.min_steps} steps of "
                f"at most {self.max_speed:g} at {self.step_cost:g} each, so the budget must be >= "
                f"{self.min_budget:g}. Raise the budget or move the start, goal or obstacles"
                + (
                    f" (max_speed is in the domain's units: {self.max_speed:g} per step here)."
                    if bounds != UNIT_BOUNDS
                    else "."
                )
            )

    def _check_obstacle_path(self, obstacles: tuple, bounds: Bounds) -> None:
        goal = cast(tuple[float, float], self.goal)  # set by __post_init__
        for name, point in (("start", self._start_point), ("goal", goal)):
            k = inside_any(np.asarray(point), obstacles)
            if k is not None:
                raise ProblemError(
                    f"the {name} ({point[0]:g}, {point[1]:g}) lies inside obstacle {k} "
                    f"({obstacles[k]!r}); move the {name} or the obstacle."
                )
        path = shortest_path(self._start_point, self.goal, obstacles, bounds)
        if path is None:
            raise ProblemError(
                f"the obstacles {list(obstacles)} cut the start {self._start_point} off from the "
                f"goal {self.goal}: no feasible path exists. Move or shrink an obstacle."
            )
        object.__setattr__(self, "_path_length", path_length(path))

    @property
    def domain(self) -> Bounds:
        """The domain ``((x_min, x_max), (y_min, y_max))`` (``bounds``, the field's, or the unit
        square)."""
        return self._bounds

    @property
    def shortest_path(self) -> np.ndarray:
        """The shortest feasible path ``[m, 2]`` from the start to the goal round the obstacles."""
        path = shortest_path(self._start_point, self.goal, self.obstacles, self._bounds)
        assert path is not None  # checked when built
        return path

    @property
    def start_point(self) -> np.ndarray:
        """The start ``[2]``: ``start`` if given, otherwise the seed's jittered start."""
        return np.array(self._start_point)

    @property
    def start_cell(self) -> tuple[int, int]:
        """The lattice cell of the start (set to 0.0 by the paper's map rule)."""
        i, j = grid_indices(self.start_point, (self.n, self.n), self._bounds)
        return (int(i), int(j))

    @property
    def min_steps(self) -> int:
        """Fewest steps of length ``max_speed`` along the shortest feasible path to the goal."""
        return max(0, math.ceil(self._path_length / self.max_speed - 1e-9))

    @property
    def min_budget(self) -> float:
        """Smallest budget reaching the goal: ``ceil(path length / max_speed) * step_cost`` (the
        path is the straight segment without obstacles)."""
        return self.min_steps * self.step_cost

    def make_map(self) -> np.ndarray:
        """The true map of this seed: the field's values ``[nx, ny]`` when a field is given,
        otherwise ``[n, n]`` from the seed's "map" stream.

        It depends only on the seed, the map parameters and :attr:`start_cell`; the jittered start
        lies in cell (0, 0) unless a jitter exceeds 4.7 standard deviations.
        """
        if self.field is not None:
            values = np.array(self.field.values)
        else:
            rng = stream_rng(self.seed, "map")
            if self.map_family == "gp":
                values = generate_gp_map(self.n, rng, length_scale=self.gp_length_scale)
            elif self.map_family == "jacksboro":
                values = jacksboro_window(self.n, rng)
            else:
                values = generate_map(self.n, self.beta, self.p_g, rng, self.start_cell)
        if self.map_offset != 0.0 or self.map_scale != 1.0:
            values = self.map_offset + self.map_scale * values
        return values

    def make_facts(self) -> WorldFacts:
        """The public facts of the world (cheap: no map is drawn)."""
        return WorldFacts(
            start=self.start_point,
            goal=np.asarray(self.goal),
            budget=self.budget,
            sigma_s=self.sigma_s,
            spectrometer=spectrometer(self.sigma_s),
            drill=drill(self.drill_cost, self.drill_noise_var),
            step_cost=self.step_cost,
            drill_cost=self.drill_cost,
            max_speed=self.max_speed,
            n=self.n,
            lattice=lattice_points(self.n, self._bounds),
            seed=self.seed,
            bounds=self._bounds,
            obstacles=self.obstacles,
        )

    def make_world(self, true_map: np.ndarray | None = None) -> RoverWorld:
        """Draw the world of this seed, or wrap a given ``true_map`` in these settings.

        A given map must be a finite 2-D grid (at least 2 x 2) spanning the domain; the start,
        goal and sensors are still those of these settings.
        """
        true_map = self.make_map() if true_map is None else true_map
        facts = self.make_facts()
        return RoverWorld(self, true_map, facts.start, facts.goal, facts)

    def planner_rng(self) -> np.random.Generator:
        """A fresh generator of the seed's "planner" stream (independent of map, start, noise)."""
        return stream_rng(self.seed, "planner")

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dictionary of the settings; :meth:`from_dict` inverts it.

        ``field``, ``bounds``, ``obstacles``, ``map_offset`` and ``map_scale`` appear only when
        set (so the dictionary of a unit-square world is what it always was).
        """
        data = {f.name: getattr(self, f.name) for f in fields(self) if f.init}
        data["goal"] = list(cast(tuple[float, float], self.goal))  # set by __post_init__
        data["start"] = None if self.start is None else list(self.start)
        for key in ("field", "bounds", "obstacles"):
            del data[key]
        for key, default in (("map_offset", 0.0), ("map_scale", 1.0)):
            if data[key] == default:
                del data[key]
        if self.field is not None:
            data["field"] = self.field.to_dict()
        if self._bounds != UNIT_BOUNDS:
            data["bounds"] = [list(b) for b in self._bounds]
        if self.obstacles:
            data["obstacles"] = [ob.to_dict() for ob in self.obstacles]
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> RoverProblem:
        """Rebuild settings from :meth:`to_dict` output; unknown keys are rejected."""
        known = {f.name for f in fields(cls) if f.init}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ProblemError(
                f"unknown RoverProblem keys {unknown}; known keys are {sorted(known)}."
            )
        data = dict(data)
        for key in ("goal", "start"):
            if data.get(key) is not None:
                data[key] = tuple(data[key])
        if data.get("field") is not None:
            data["field"] = Field.from_dict(data["field"])
        if data.get("obstacles"):
            data["obstacles"] = tuple(obstacle_from_dict(o) for o in data["obstacles"])
        return cls(**data)


@dataclass(frozen=True, eq=False)
class RoverWorld:
    """One drawn world: settings, true map ``[nx, ny]`` over the domain (``[n, n]`` for the drawn
    families), start ``[2]``, goal ``[2]`` and its facts."""

    problem: RoverProblem
    true_map: np.ndarray
    start: np.ndarray
    goal: np.ndarray
    facts: WorldFacts

    def __post_init__(self) -> None:
        n = self.problem.n
        true_map = np.asarray(self.true_map, dtype=float)
        if true_map.ndim != 2 or min(true_map.shape) < 2 or not np.all(np.isfinite(true_map)):
            raise ProblemError(
                f"true_map must be a finite 2-D grid of at least 2 x 2 values (e.g. [{n}, {n}]), "
                f"got shape {true_map.shape}."
            )
        object.__setattr__(self, "true_map", frozen_array(true_map))
        bounds = self.facts.domain
        for name in ("start", "goal"):
            point = check_point(name, getattr(self, name), bounds)
            object.__setattr__(self, name, frozen_array(point))
        if self.facts.n != n:
            raise ProblemError(f"facts.n = {self.facts.n} does not match problem.n = {n}.")

    @property
    def lattice(self) -> np.ndarray:
        """``[n*n, 2]`` planning lattice points (``true_map.ravel()`` lines up with them for the
        drawn families)."""
        return self.facts.lattice

    @property
    def field(self) -> Field:
        """The true map as a :class:`~aippms_opt.problems.Field` over the domain."""
        own = self.problem.field
        source = own.source if own is not None else "generated"
        return Field(self.true_map, self.facts.domain, source, own.units if own is not None else "")

    @property
    def spectrometer(self) -> Sensor:
        return self.facts.spectrometer

    @property
    def drill(self) -> Sensor:
        return self.facts.drill

    def true_value(self, x: np.ndarray) -> float | np.ndarray:
        """True value at ``x`` (``[2]`` -> float, ``[k, 2]`` -> ``[k]``): the nearest grid point of
        the true map.

        Ties round up (``i = floor(u (nx-1) + 0.5)`` with ``u`` the relative position); points
        outside the domain are clamped to it.
        """
        x = np.asarray(x, dtype=float)
        if x.ndim not in (1, 2) or x.shape[-1] != 2 or not np.all(np.isfinite(x)):
            raise ProblemError(
                f"x must be a finite point [2] or points [k, 2], got shape {x.shape}."
            )
        cells = grid_indices(x, self.true_map.shape, self.facts.domain)
        values = self.true_map[cells[..., 0], cells[..., 1]]
        return float(values) if x.ndim == 1 else values

    def noise_rng(self) -> np.random.Generator:
        """A FRESH generator of the seed's "noise" stream, for the readings of one episode."""
        return stream_rng(self.problem.seed, "noise")

    def read(self, x: np.ndarray, sensor: str, rng: np.random.Generator) -> tuple[float, float]:
        """A reading at ``x`` [2]: ``(value, noise_var)``.

        The spectrometer gives the true value plus ``N(0, sigma_s^2)`` (one ``standard_normal`` draw
        from ``rng``, also when sigma_s = 0); the drill gives the true value exactly, with the noise
        variance the belief should use (1e-9), and draws nothing.
        """
        if not isinstance(rng, np.random.Generator):
            raise ProblemError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}.")
        x = np.asarray(x, dtype=float)
        if x.shape != (2,):
            raise ProblemError(f"read takes one point x of shape [2], got shape {x.shape}.")
        spec = self.facts.sensor(sensor)
        value = self.true_value(x)
        if sensor == SPECTROMETER:
            value += math.sqrt(spec.noise_var) * float(rng.standard_normal())
        return float(value), spec.noise_var

    def __repr__(self) -> str:
        return f"RoverWorld(problem={self.problem!r})"
