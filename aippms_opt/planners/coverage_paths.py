"""Classic coverage patterns as paths from a start to a goal (docs/method.md §4, "Coverage").

The geometry of the coverage baselines (:mod:`aippms_opt.planners.coverage`) and of GP-PTO's
global start: a pattern's corner points over a rectangle, bent round the obstacles, and resampled
to a fixed number of equal steps.

* :func:`lawnmower_waypoints`: a boustrophedon of ``legs`` parallel legs along ``axis``
  (0: legs along x, 1: along y), evenly spaced across the other axis;
* :func:`spiral_waypoints`: a rectangular spiral of ``legs`` rings;
* :func:`pattern_path`: start, the pattern's corners in their shortest order (of the rectangle's
  mirror images and the reversed tour), goal; with obstacles every segment that enters one is
  replaced by the shortest path round them (grown by a quarter step, as
  :func:`~aippms_opt.planners.obstacle_support.route`), corners inside one are dropped;
* :func:`resample`: ``T`` points at equal arc length along a path, the last the goal;
* :func:`coverage_paths`: every pattern of a family that fits ``T`` steps of ``max_speed``.

Spacing. With ``k`` legs across a side of length ``L`` and inset ``a`` (in units of the spacing),
the legs lie at ``lo + (a + i) d``, ``i = 0..k-1``, with ``d = L / (k - 1 + 2 a)``: ``a = 0.5`` is
the cell-centred pattern (``d = L / k``), ``a = 0`` puts the outer legs on the boundary, larger
``a`` shrinks the pattern towards the centre. The legs end ``min(a d, 0.45 L')`` short of the
boundary along their own axis (``L'`` that side). A spiral of ``k`` rings has its ``2 k`` sides
per axis spaced the same way (``d = L / (2 k - 1 + 2 a)``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.sparse.csgraph import csgraph_from_dense, dijkstra

from aippms_opt.errors import PlannerError
from aippms_opt.problems.obstacles import (
    first_crossing,
    inflated,
    inside_any,
    path_length,
    route_points,
)

__all__ = [
    "PATTERNS",
    "CoveragePath",
    "lawnmower_waypoints",
    "spiral_waypoints",
    "pattern_path",
    "resample",
    "coverage_paths",
    "pattern_candidate",
    "Router",
    "Routes",
    "direct_path",
]

#: The coverage patterns :func:`coverage_paths` knows.
PATTERNS = ("lawnmower", "spiral")

_TOL = 1e-9


@dataclass(frozen=True, eq=False)
class CoveragePath:
    """One coverage pattern from a start to a goal.

    Attributes
    ----------
    pattern : str
        ``"lawnmower"``, ``"spiral"`` or ``"direct"`` (the shortest path, no pattern).
    axis : int
        Lawnmower: 0 for legs along x, 1 along y; spiral: the axis of its first side.
    legs : int
        Legs of the lawnmower, rings of the spiral (0 for ``"direct"``).
    inset : float
        The inset ``a`` of the module docstring.
    path : numpy.ndarray
        The polyline ``[m, 2]`` from the start to the goal (round the obstacles).
    length : float
        Its length.
    """

    pattern: str
    axis: int
    legs: int
    inset: float
    path: np.ndarray
    length: float

    def describe(self) -> dict[str, Any]:
        """The pattern's parameters, JSON-ready (for ``Plan.info``)."""
        return {
            "pattern": self.pattern,
            "axis": "xy"[self.axis],
            "legs": self.legs,
            "inset": self.inset,
            "length": self.length,
        }


def _positions(lo: float, hi: float, count: int, inset: float) -> np.ndarray:
    """``count`` evenly spaced lines across ``[lo, hi]``, the outer ones ``inset`` spacings in."""
    if count == 1:
        return np.array([0.5 * (lo + hi)])
    d = (hi - lo) / (count - 1 + 2 * inset)
    return lo + (inset + np.arange(count)) * d


def lawnmower_waypoints(domain: Any, axis: int, legs: int, inset: float) -> np.ndarray:
    """Corners ``[2 legs, 2]`` of a boustrophedon with ``legs`` legs along ``axis`` (0: x)."""
    (x0, x1), (y0, y1) = domain
    lo_a, hi_a = (x0, x1) if axis == 0 else (y0, y1)
    lo_c, hi_c = (y0, y1) if axis == 0 else (x0, x1)
    cross = _positions(lo_c, hi_c, legs, inset)
    d = (hi_c - lo_c) / max(legs - 1 + 2 * inset, 1.0) if legs > 1 else (hi_c - lo_c) / 2
    e = min(inset * d, 0.45 * (hi_a - lo_a))
    ends = np.array([lo_a + e, hi_a - e])
    pts = []
    for i, c in enumerate(cross):
        a, b = (ends if i % 2 == 0 else ends[::-1]).tolist()
        pts += [(a, c), (b, c)]
    out = np.array(pts, dtype=float)
    return out if axis == 0 else out[:, ::-1].copy()


def spiral_waypoints(domain: Any, axis: int, legs: int, inset: float) -> np.ndarray:
    """Corners of a rectangular spiral of ``legs`` rings inwards from the lower-left corner; its
    first side runs along ``axis``."""
    (x0, x1), (y0, y1) = domain
    if axis == 0:  # build with the first side along y on the swapped box, then swap back
        return spiral_waypoints(((y0, y1), (x0, x1)), 1, legs, inset)[:, ::-1].copy()
    ax = _positions(x0, x1, 2 * legs, inset)
    ay = _positions(y0, y1, 2 * legs, inset)
    a, A = ax[:legs], ax[::-1][:legs]  # left sides inwards, right sides inwards
    b, B = ay[:legs], ay[::-1][:legs]
    pts = [(a[0], b[0])]
    for j in range(legs):
        pts += [(a[j], B[j]), (A[j], B[j]), (A[j], b[j])]
        if j + 1 < legs:
            pts.append((a[j + 1], b[j]))
    return np.array(pts, dtype=float)


def _variants(points: np.ndarray, domain: Any) -> list[np.ndarray]:
    """The pattern's mirror images across the domain's centre lines, each also reversed."""
    (x0, x1), (y0, y1) = domain
    out = []
    for fx in (False, True):
        for fy in (False, True):
            p = points.copy()
            if fx:
                p[:, 0] = x0 + x1 - p[:, 0]
            if fy:
                p[:, 1] = y0 + y1 - p[:, 1]
            out += [p, p[::-1].copy()]
    return out


class Router:
    """Shortest paths round a fixed set of obstacles, many queries: the visibility graph of
    :func:`~aippms_opt.problems.obstacles.shortest_path` (the same nodes and the same edge test:
    the obstacles' vertices, discs as circumscribed 64-gons, inside the domain and outside every
    obstacle) with its vertex-to-vertex edges computed once; a query adds its two end points."""

    def __init__(self, obstacles: tuple, domain: Any) -> None:
        self.obstacles = tuple(obstacles)
        (x0, x1), (y0, y1) = domain
        verts = np.vstack([ob.polygon() for ob in self.obstacles])
        keep = (verts[:, 0] >= x0) & (verts[:, 0] <= x1) & (verts[:, 1] >= y0)
        keep &= verts[:, 1] <= y1
        nodes = [v for v in verts[keep] if inside_any(v, self.obstacles) is None]
        self.nodes = np.array(nodes, dtype=float).reshape(-1, 2)
        V = len(self.nodes)
        self._D = np.full((V + 2, V + 2), np.inf)
        for i in range(V):
            for j in range(i + 1, V):
                if first_crossing(self.nodes[i], self.nodes[j], self.obstacles) is None:
                    d = float(np.linalg.norm(self.nodes[j] - self.nodes[i]))
                    self._D[i + 2, j + 2] = self._D[j + 2, i + 2] = d

    def path(self, a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
        """The shortest path ``[m, 2]`` from ``a`` to ``b`` round the obstacles, or None."""
        a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
        if first_crossing(a, b, self.obstacles) is None:
            return np.array([a, b])
        D = self._D.copy()
        for k, p in ((0, a), (1, b)):
            for i, v in enumerate(self.nodes):
                if first_crossing(p, v, self.obstacles) is None:
                    D[k, i + 2] = D[i + 2, k] = float(np.linalg.norm(v - p))
        graph = csgraph_from_dense(D, null_value=np.inf)
        dist, prev = dijkstra(graph, indices=0, return_predecessors=True)
        if not np.isfinite(dist[1]):
            return None
        order = [1]
        while order[-1] != 0:
            order.append(int(prev[order[-1]]))
        pts = np.vstack([a[None], b[None], self.nodes])
        return pts[order[::-1]]


class Routes:
    """The routers of one world, built on first use: round the obstacles grown by a quarter step,
    and round the obstacles themselves (where the grown ones close the way)."""

    def __init__(self, facts: Any) -> None:
        self.facts = facts
        self.obstacles = tuple(facts.obstacles)
        self.grown = tuple(inflated(ob, 0.25 * facts.max_speed) for ob in facts.obstacles)
        self._routers: dict[str, Router] = {}

    def router(self, which: str) -> Router:
        if which not in self._routers:
            obstacles = self.grown if which == "grown" else self.obstacles
            self._routers[which] = Router(obstacles, self.facts.domain)
        return self._routers[which]


def _detoured(points: np.ndarray, routes: Routes) -> np.ndarray | None:
    """``points`` with every segment that enters an obstacle bent round the obstacles, corners
    inside one dropped (the end points are kept); None where no way round exists."""
    if not routes.obstacles:
        return points
    grown = routes.grown
    inner = [p for p in points[1:-1] if inside_any(p, grown) is None]
    pts = [points[0], *inner, points[-1]]
    out = [pts[0]]
    for a, b in zip(pts[:-1], pts[1:], strict=True):
        if first_crossing(a, b, grown) is None:
            out.append(b)
            continue
        path = None
        if inside_any(a, grown) is None and inside_any(b, grown) is None:
            path = routes.router("grown").path(a, b)
        if path is None:
            path = routes.router("obstacles").path(a, b)
        if path is None:
            return None
        out.extend(path[1:])
    return np.array(out, dtype=float)


def pattern_path(
    waypoints: np.ndarray,
    start: np.ndarray,
    goal: np.ndarray,
    facts: Any,
    routes: Routes | None = None,
) -> np.ndarray | None:
    """Start, the pattern's corners in the order of its shortest variant, goal; round the
    obstacles (module docstring). None when no way round the obstacles exists."""
    start, goal = np.asarray(start, dtype=float), np.asarray(goal, dtype=float)
    best, best_len = None, np.inf
    for v in _variants(np.asarray(waypoints, dtype=float), facts.domain):
        pts = np.vstack([start[None], v, goal[None]])
        length = path_length(pts)
        if length < best_len - _TOL:
            best, best_len = pts, length
    assert best is not None  # eight variants
    return _detoured(best, routes or Routes(facts))


def direct_path(
    start: np.ndarray, goal: np.ndarray, facts: Any, routes: Routes | None = None
) -> np.ndarray | None:
    """The shortest path from ``start`` to ``goal`` round the obstacles (None: no way round)."""
    pts = np.array([start, goal], dtype=float)
    return _detoured(pts, routes or Routes(facts))


def resample(path: np.ndarray, n_steps: int) -> np.ndarray:
    """``n_steps`` points ``[T, 2]`` at equal arc length along ``path`` (the first after its start,
    the last exactly its end)."""
    path = np.asarray(path, dtype=float)
    length = path_length(path)
    pts = route_points(path, length / n_steps, n_steps)
    pts[-1] = path[-1]
    return pts


def crosses(x0: np.ndarray, points: np.ndarray, obstacles: tuple) -> bool:
    """Whether any step ``x0 -> points[0] -> points[1] -> ...`` enters an obstacle."""
    prev = np.asarray(x0, dtype=float)
    for p in points:
        if first_crossing(prev, p, obstacles) is not None:
            return True
        prev = p
    return False


def _waypoints(pattern: str, domain: Any, axis: int, legs: int, inset: float) -> np.ndarray:
    if pattern == "lawnmower":
        return lawnmower_waypoints(domain, axis, legs, inset)
    if pattern == "spiral":
        return spiral_waypoints(domain, axis, legs, inset)
    raise PlannerError(f"unknown coverage pattern {pattern!r}; known: {PATTERNS}.")


def pattern_candidate(
    pattern: str,
    facts: Any,
    start: np.ndarray,
    goal: np.ndarray,
    axis: int,
    legs: int,
    inset: float,
    routes: Routes | None = None,
) -> CoveragePath | None:
    """One ``pattern`` path from ``start`` to ``goal`` (None: no way round the obstacles)."""
    wp = _waypoints(pattern, facts.domain, axis, legs, inset)
    path = pattern_path(wp, start, goal, facts, routes)
    if path is None:
        return None
    return CoveragePath(pattern, axis, legs, float(inset), path, path_length(path))


def coverage_paths(
    pattern: str,
    facts: Any,
    start: np.ndarray,
    goal: np.ndarray,
    n_steps: int,
    *,
    axes: tuple[int, ...] = (0, 1),
    insets: tuple[float, ...] = (0.0, 0.25, 0.5, 0.75, 1.0, 1.5),
    max_legs: int = 40,
    routes: Routes | None = None,
) -> list[CoveragePath]:
    """Every ``pattern`` path (each axis, leg count 1..``max_legs`` and inset) from ``start`` to
    ``goal`` no longer than ``n_steps`` steps of ``facts.max_speed``, round the obstacles.

    Leg counts are tried upwards per axis and inset until two consecutive counts no longer fit (a
    pattern with more legs is longer). The list is in a fixed order (axis, inset, legs).
    """
    if pattern not in PATTERNS:
        raise PlannerError(f"unknown coverage pattern {pattern!r}; known: {PATTERNS}.")
    reach = n_steps * facts.max_speed * (1 - 1e-12)
    start, goal = np.asarray(start, dtype=float), np.asarray(goal, dtype=float)
    routes = routes or Routes(facts)
    out = []
    for axis in axes:
        for inset in insets:
            misses = 0
            for legs in range(1, max_legs + 1):
                cand = pattern_candidate(pattern, facts, start, goal, axis, legs, inset, routes)
                if cand is None:
                    continue
                if cand.length > reach:
                    misses += 1
                    if misses >= 2:  # two in a row too long: more legs are longer still
                        break
                    continue
                misses = 0
                out.append(cand)
    return out
