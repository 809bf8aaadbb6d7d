"""Keep-out regions of a world: discs and polygons, part of its public facts.

A step *crosses* an obstacle when the straight segment it moves along enters the obstacle's
interior (touching the boundary is allowed). The simulator refuses such a step; grid planners drop
blocked cells and edges; the continuous planners add :class:`~aippms_opt.optim.ObstacleTerm`, a
penalty on the signed distance, and start from the shortest path around the obstacles.

:func:`shortest_path` is exact for polygons (a visibility graph over the vertices); a disc enters it
as its circumscribed 64-gon, so the length it gives around a disc is at most 0.12% long.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any, cast

import numpy as np

from aippms_opt.errors import ProblemError

from ._checks import check_float, frozen_array
from .fields import Bounds

__all__ = [
    "Disc",
    "Polygon",
    "Obstacle",
    "obstacle_from_dict",
    "check_obstacles",
    "first_crossing",
    "shortest_path",
    "path_length",
]

_DISC_SIDES = 64
_EPS = 1e-9


def _point(name: str, value: object) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ProblemError(f"{name} must be a point (x, y), got {value!r}.") from exc
    if arr.shape != (2,) or not np.all(np.isfinite(arr)):
        raise ProblemError(f"{name} must be a finite point (x, y), got {value!r}.")
    return arr


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance from points ``p [k, 2]`` to segments ``a -> b`` (``[m, 2]``): ``[k, m]`` and the
    nearest points ``[k, m, 2]``."""
    ab = b - a
    denom = np.maximum(np.einsum("md,md->m", ab, ab), 1e-300)
    t = np.clip(np.einsum("kmd,md->km", p[:, None, :] - a[None], ab) / denom, 0.0, 1.0)
    near = a[None] + t[..., None] * ab[None]
    return np.linalg.norm(p[:, None, :] - near, axis=-1), near


@dataclass(frozen=True, eq=False)
class Disc:
    """A keep-out disc: ``|x - center| < radius`` is forbidden."""

    center: np.ndarray
    radius: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", frozen_array(_point("Disc center", self.center)))
        r = check_float("Disc radius", self.radius, minimum=0.0, strict_min=True)
        object.__setattr__(self, "radius", r)

    kind = "disc"

    def signed_distance(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Signed distance ``[k]`` (negative inside) of points ``x [k, 2]`` and its gradient."""
        d = x - self.center
        norm = np.linalg.norm(d, axis=1)
        grad = d / np.maximum(norm, 1e-300)[:, None]
        return norm - self.radius, grad

    def crosses(self, a: np.ndarray, b: np.ndarray) -> bool:
        """Whether the segment ``a -> b`` enters the open disc."""
        dist, _ = _segment_distance(self.center[None], a[None], b[None])
        return bool(dist[0, 0] < self.radius * (1 - 1e-9))

    def polygon(self) -> np.ndarray:
        """The circumscribed regular 64-gon ``[64, 2]`` (used by :func:`shortest_path`)."""
        ang = 2 * math.pi * np.arange(_DISC_SIDES) / _DISC_SIDES
        r = self.radius / math.cos(math.pi / _DISC_SIDES) * (1 + 1e-7)
        return self.center + r * np.column_stack([np.cos(ang), np.sin(ang)])

    def to_dict(self) -> dict[str, Any]:
        return {"kind": "disc", "center": self.center.tolist(), "radius": self.radius}

    def __repr__(self) -> str:
        return f"Disc(center=({self.center[0]:g}, {self.center[1]:g}), radius={self.radius:g})"


def _point_in_polygon(p: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Even-odd rule for points ``p [k, 2]`` in the polygon ``v [m, 2]``."""
    x, y = p[:, 0:1], p[:, 1:2]
    x1, y1 = v[:, 0][None], v[:, 1][None]
    x2, y2 = np.roll(v[:, 0], -1)[None], np.roll(v[:, 1], -1)[None]
    straddle = (y1 > y) != (y2 > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xint = x1 + (y - y1) * (x2 - x1) / (y2 - y1)
    return (np.sum(straddle & (x < xint), axis=1) % 2) == 1


@dataclass(frozen=True, eq=False)
class Polygon:
    """A keep-out simple polygon (vertices in order, either orientation, at least 3)."""

    vertices: np.ndarray

    kind = "polygon"

    def __post_init__(self) -> None:
        try:
            v = np.asarray(self.vertices, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ProblemError(
                f"Polygon vertices must be a list of points [[x, y], ...], got {self.vertices!r}."
            ) from exc
        if v.ndim != 2 or v.shape[1] != 2 or v.shape[0] < 3 or not np.all(np.isfinite(v)):
            raise ProblemError(
                "Polygon vertices must be at least 3 finite points [[x, y], ...], got shape "
                f"{v.shape}."
            )
        area = 0.5 * float(np.sum(v[:, 0] * np.roll(v[:, 1], -1) - np.roll(v[:, 0], -1) * v[:, 1]))
        if abs(area) <= 1e-12:
            raise ProblemError("Polygon has zero area (collinear vertices); give a real region.")
        if area < 0:
            v = v[::-1].copy()  # counter-clockwise
        object.__setattr__(self, "vertices", frozen_array(v))

    def _edges(self) -> tuple[np.ndarray, np.ndarray]:
        return self.vertices, np.roll(self.vertices, -1, axis=0)

    def contains(self, x: np.ndarray) -> np.ndarray:
        """Whether points ``x [k, 2]`` lie strictly inside (farther than 1e-9 from the boundary)."""
        a, b = self._edges()
        dist, _ = _segment_distance(x, a, b)
        return _point_in_polygon(x, self.vertices) & (dist.min(axis=1) > _EPS)

    def signed_distance(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Signed distance ``[k]`` (negative inside) of points ``x [k, 2]`` and its gradient."""
        a, b = self._edges()
        dist, near = _segment_distance(x, a, b)
        m = dist.argmin(axis=1)
        d = dist[np.arange(len(x)), m]
        diff = x - near[np.arange(len(x)), m]
        inside = _point_in_polygon(x, self.vertices)
        sign = np.where(inside, -1.0, 1.0)
        grad = sign[:, None] * diff / np.maximum(d, 1e-300)[:, None]
        return sign * d, grad

    def crosses(self, a: np.ndarray, b: np.ndarray) -> bool:
        """Whether the segment ``a -> b`` enters the polygon's interior."""
        p, q = self._edges()
        r, s = b - a, q - p
        denom = r[0] * s[:, 1] - r[1] * s[:, 0]
        ap = p - a
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (ap[:, 0] * s[:, 1] - ap[:, 1] * s[:, 0]) / denom
            u = (ap[:, 0] * r[1] - ap[:, 1] * r[0]) / denom
        ok = np.isfinite(t) & (t >= -_EPS) & (t <= 1 + _EPS) & (u >= -_EPS) & (u <= 1 + _EPS)
        ts = np.concatenate([[0.0, 1.0], np.clip(t[ok], 0.0, 1.0)])
        ts = np.unique(ts)
        mids = np.concatenate([ts, 0.5 * (ts[:-1] + ts[1:])])
        return bool(np.any(self.contains(a + mids[:, None] * r)))

    def polygon(self) -> np.ndarray:
        """The vertices pushed out by 1e-7 of the polygon's size (used by :func:`shortest_path`)."""
        v = self.vertices
        centre = v.mean(axis=0)
        size = float(np.ptp(v, axis=0).max())
        out = v - centre
        return centre + out * (1 + 1e-7) + np.sign(out) * 1e-9 * size

    def to_dict(self) -> dict[str, Any]:
        return {"kind": "polygon", "vertices": self.vertices.tolist()}

    def __repr__(self) -> str:
        return f"Polygon({len(self.vertices)} vertices)"


Obstacle = Disc | Polygon


def obstacle_from_dict(data: object) -> Disc | Polygon:
    """An obstacle from ``{"kind": "disc", "center": [x, y], "radius": r}`` or
    ``{"kind": "polygon", "vertices": [[x, y], ...]}`` (an obstacle is returned as is)."""
    if isinstance(data, (Disc, Polygon)):
        return data
    if not isinstance(data, dict) or data.get("kind") not in ("disc", "polygon"):
        raise ProblemError(
            "an obstacle is a Disc, a Polygon or a dict {'kind': 'disc', 'center': [x, y], "
            "'radius': r} / {'kind': 'polygon', 'vertices': [[x, y], ...]}, got " + f"{data!r}."
        )
    try:
        if data["kind"] == "disc":
            return Disc(data["center"], data["radius"])
        return Polygon(data["vertices"])
    except KeyError as exc:
        raise ProblemError(f"obstacle {data!r} is missing the key {exc}.") from exc


def check_obstacles(obstacles: object, bounds: Bounds) -> tuple[Disc | Polygon, ...]:
    """The obstacles as a tuple of :class:`Disc` / :class:`Polygon`, each touching the domain."""
    if obstacles is None:
        return ()
    if isinstance(obstacles, (Disc, Polygon, dict)):
        obstacles = [obstacles]
    try:
        items = tuple(obstacle_from_dict(o) for o in cast(Iterable[Any], obstacles))
    except TypeError as exc:
        raise ProblemError(f"obstacles must be a list of obstacles, got {obstacles!r}.") from exc
    (x0, x1), (y0, y1) = bounds
    for k, ob in enumerate(items):
        pts = ob.polygon()
        if (
            pts[:, 0].max() < x0
            or pts[:, 0].min() > x1
            or pts[:, 1].max() < y0
            or (pts[:, 1].min() > y1)
        ):
            raise ProblemError(
                f"obstacle {k} ({ob!r}) lies wholly outside the domain {bounds}; drop it or fix "
                "its coordinates (they are in the domain's units)."
            )
    return items


def inside_any(x: np.ndarray, obstacles: tuple[Disc | Polygon, ...]) -> int | None:
    """Index of the first obstacle whose interior holds point ``x [2]``, or None."""
    for k, ob in enumerate(obstacles):
        sd, _ = ob.signed_distance(np.asarray(x, dtype=float)[None])
        if sd[0] < -_EPS * max(1.0, float(np.abs(x).max())):
            return k
    return None


def first_crossing(
    a: np.ndarray, b: np.ndarray, obstacles: tuple[Disc | Polygon, ...]
) -> int | None:
    """Index of the first obstacle the segment ``a -> b`` enters, or None."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    for k, ob in enumerate(obstacles):
        if ob.crosses(a, b):
            return k
    return None


def _visible(a: np.ndarray, b: np.ndarray, polys: list[np.ndarray]) -> bool:
    for poly in polys:
        if Polygon(poly).crosses(a, b):
            return False
    return True


def shortest_path(
    start: object, goal: object, obstacles: tuple[Disc | Polygon, ...], bounds: Bounds
) -> np.ndarray | None:
    """The shortest path ``[m, 2]`` from ``start`` to ``goal`` around the obstacles, or None.

    A visibility graph over the obstacles' vertices (discs as circumscribed 64-gons) inside the
    domain, searched with Dijkstra. Without obstacles in the way it is the straight segment.
    """
    s, g = _point("start", start), _point("goal", goal)
    if not obstacles or first_crossing(s, g, obstacles) is None:
        return np.array([s, g])
    polys = [ob.polygon() for ob in obstacles]
    (x0, x1), (y0, y1) = bounds
    verts = np.vstack(polys)
    keep = (verts[:, 0] >= x0) & (verts[:, 0] <= x1) & (verts[:, 1] >= y0) & (verts[:, 1] <= y1)
    verts = verts[keep]
    # drop vertices inside another obstacle
    verts = np.array([v for v in verts if inside_any(v, obstacles) is None], dtype=float).reshape(
        -1, 2
    )
    nodes = np.vstack([s, g, verts])
    m = len(nodes)
    dist = np.full(m, math.inf)
    prev = np.full(m, -1)
    dist[0] = 0.0
    done = np.zeros(m, dtype=bool)
    heap = [(0.0, 0)]
    while heap:
        d, i = heapq.heappop(heap)
        if done[i]:
            continue
        done[i] = True
        if i == 1:
            break
        for j in range(m):
            if done[j]:
                continue
            nd = d + float(np.linalg.norm(nodes[j] - nodes[i]))
            if nd < dist[j] and first_crossing(nodes[i], nodes[j], obstacles) is None:
                dist[j], prev[j] = nd, i
                heapq.heappush(heap, (nd, j))
    if not math.isfinite(dist[1]):
        return None
    path = [1]
    while path[-1] != 0:
        path.append(int(prev[path[-1]]))
    return nodes[path[::-1]]


def path_length(path: np.ndarray) -> float:
    """Length of a polyline ``[m, 2]``."""
    return float(np.linalg.norm(np.diff(np.asarray(path, dtype=float), axis=0), axis=1).sum())


def route_points(path: np.ndarray, step: float, count: int) -> np.ndarray:
    """``count`` points along the polyline ``path`` spaced ``step`` apart in arc length (the last
    point repeated once the path ends): the straight-line start of the continuous planners bent
    round the obstacles."""
    path = np.asarray(path, dtype=float)
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    s = np.minimum(np.arange(1, count + 1) * step, cum[-1])
    k = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1)
    frac = np.where(seg[k] > 0, (s - cum[k]) / np.maximum(seg[k], 1e-300), 0.0)
    return path[k] + frac[:, None] * (path[k + 1] - path[k])


def inflated(ob: Disc | Polygon, margin: float) -> Disc | Polygon:
    """The obstacle grown by ``margin`` (a disc's radius; a polygon's edges pushed out, mitred)."""
    if margin <= 0:
        return ob
    if isinstance(ob, Disc):
        return Disc(ob.center, ob.radius + margin)
    v = ob.vertices  # counter-clockwise
    e_in = v - np.roll(v, 1, axis=0)
    e_out = np.roll(v, -1, axis=0) - v
    n_in = np.column_stack([e_in[:, 1], -e_in[:, 0]]) / np.linalg.norm(e_in, axis=1)[:, None]
    n_out = np.column_stack([e_out[:, 1], -e_out[:, 0]]) / np.linalg.norm(e_out, axis=1)[:, None]
    bis = n_in + n_out
    cos_half = np.maximum(
        np.einsum("kd,kd->k", bis, n_out) / np.maximum(np.linalg.norm(bis, axis=1), 1e-300), 0.2
    )
    bis = bis / np.maximum(np.linalg.norm(bis, axis=1), 1e-300)[:, None]
    return Polygon(v + bis * (margin / cos_half)[:, None])
