"""Keep-out regions of a world: discs and polygons, part of its public facts.

A step *crosses* an obstacle when the straight segment it moves along enters the obstacle's
interior (touching the boundary is allowed). The simulator refuses such a step; grid planners drop
blocked cells and edges; the continuous planners add :class:`~aippms_opt.optim.ObstacleTerm`, a
penalty on the signed distance, and start from the shortest path around the obstacles.

:func:`shortest_path` is exact for polygons (a visibility graph over the vertices); a disc enters it
as its circumscribed 64-gon, so the length it gives around a disc is at most 0.12% long.
"""

from __future__ import annotations

import bisect
import functools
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


def _edges_crossing(v: np.ndarray) -> tuple[int, int] | None:
    """The first pair ``(i, j)`` of non-adjacent edges of the closed polyline ``v [m, 2]`` (edge
    ``i`` runs ``v[i] -> v[i+1]``) that properly cross, or None."""
    m = len(v)
    a, b = v, np.roll(v, -1, axis=0)
    i, j = np.triu_indices(m, k=2)
    keep = (j - i) % m != m - 1  # the first and the last edge share a vertex
    i, j = i[keep], j[keep]

    def side(p: np.ndarray, q: np.ndarray, r: np.ndarray) -> np.ndarray:
        return (q[:, 0] - p[:, 0]) * (r[:, 1] - p[:, 1]) - (q[:, 1] - p[:, 1]) * (r[:, 0] - p[:, 0])

    scale = float(np.ptp(v, axis=0).max()) ** 2 * 1e-12
    d1, d2 = side(a[i], b[i], a[j]), side(a[i], b[i], b[j])
    d3, d4 = side(a[j], b[j], a[i]), side(a[j], b[j], b[i])
    hit = (d1 * d2 < -(scale**2)) & (d3 * d4 < -(scale**2))
    k = np.flatnonzero(hit)
    return (int(i[k[0]]), int(j[k[0]])) if len(k) else None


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
        crossing = _edges_crossing(v)
        if crossing is not None:
            i, j = crossing
            raise ProblemError(
                f"Polygon edges {i} and {j} cross each other (a self-intersecting polygon such as "
                "a bowtie); give the vertices in order round a simple region, or split it into "
                "several polygons."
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
    if isinstance(data, dict) and data.get("kind") not in ("disc", "polygon"):
        raise ProblemError(
            f"obstacle kind {data.get('kind')!r} is not known: an obstacle is a Disc, a Polygon "
            f"or a dict of kind 'disc' (with 'center' and 'radius') or 'polygon' (with "
            f"'vertices'), got {data!r}."
        )
    if not isinstance(data, dict):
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
    if isinstance(obstacles, (str, bytes)):
        raise ProblemError(
            f"obstacles must be a list of obstacles (Disc, Polygon or dicts such as {{'kind': "
            f"'disc', 'center': [x, y], 'radius': r}}), got the string {obstacles!r}."
        )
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


class _Scene:
    """The obstacles of a world as arrays, built once per obstacle tuple (:func:`_scene`).

    Discs are tested all at once (the distance of a segment to every centre); polygons one by
    one behind a bounding-box test. The vertices of the shortest-path graph (discs as their
    circumscribed 64-gons, polygons pushed out a little: ``polygon()``) carry their neighbours
    on their own obstacle, so that only tangent edges enter the search.
    """

    def __init__(self, obstacles: tuple[Disc | Polygon, ...]) -> None:
        self.obstacles = obstacles
        disc = [k for k, ob in enumerate(obstacles) if isinstance(ob, Disc)]
        self.disc_index = np.array(disc, dtype=np.intp)
        discs = [cast(Disc, obstacles[k]) for k in disc]
        self.centers = np.array([d.center for d in discs], dtype=float).reshape(-1, 2)
        self.radii = np.array([d.radius for d in discs], dtype=float)
        self.poly_index = [k for k, ob in enumerate(obstacles) if not isinstance(ob, Disc)]
        polys = [cast(Polygon, obstacles[k]) for k in self.poly_index]
        boxes = [(p.vertices.min(axis=0), p.vertices.max(axis=0)) for p in polys]
        self.poly_lo = np.array([b[0] for b in boxes], dtype=float).reshape(-1, 2)
        self.poly_hi = np.array([b[1] for b in boxes], dtype=float).reshape(-1, 2)
        self._x_order = np.argsort(self.centers[:, 0], kind="stable")
        self._x_list = self.centers[self._x_order, 0].tolist()  # for bisect
        self._y_by_x = self.centers[self._x_order, 1]
        self._rmax = float(self.radii.max()) if len(self.radii) else 0.0
        self._rc = self.radii / math.cos(math.pi / _DISC_SIDES) * (1 + 1e-7)  # the 64-gon's
        self._build_cells()
        self._graph: dict[Bounds, tuple[np.ndarray, ...]] = {}

    def _build_cells(self) -> None:
        """A square grid over the disc centres, about four discs a cell: each cell's discs and
        the circle (cell centre, half diagonal plus the largest ``rc``) that holds their
        circumscribed circles (:meth:`_in_wedge`)."""
        n = len(self.radii)
        if n == 0:
            self._cell_centers, self._cell_radius, self._cell_discs = np.zeros((0, 2)), 0.0, []
            return
        lo, hi = self.centers.min(axis=0), self.centers.max(axis=0)
        per_axis = max(1, math.isqrt(max(n // 4, 1)))
        size = np.maximum((hi - lo) / per_axis, 1e-12)
        ij = np.minimum(((self.centers - lo) / size).astype(np.intp), per_axis - 1)
        key = ij[:, 0] * per_axis + ij[:, 1]
        order = np.argsort(key, kind="stable")
        used, first = np.unique(key[order], return_index=True)
        self._cell_discs = np.split(order, first[1:])
        cell_ij = np.column_stack([used // per_axis, used % per_axis])
        self._cell_centers = lo + (cell_ij + 0.5) * size
        self._cell_radius = 0.5 * math.hypot(size[0], size[1]) + float(self._rc.max())

    # ------------------------------------------------------------------ crossing tests
    def inside(self, x: np.ndarray) -> int | None:
        """Index of the first obstacle whose interior holds ``x [2]`` (as :func:`inside_any`)."""
        tol = _EPS * max(1.0, float(np.abs(x).max()))
        hits = []
        if len(self.radii):
            sd = np.linalg.norm(self.centers - x, axis=1) - self.radii
            inner = np.flatnonzero(sd < -tol)
            if len(inner):
                hits.append(int(self.disc_index[inner[0]]))
        for i, k in enumerate(self.poly_index):
            if hits and k > hits[0]:
                break
            if np.all(x >= self.poly_lo[i]) and np.all(x <= self.poly_hi[i]):
                sd, _ = self.obstacles[k].signed_distance(x[None])
                if sd[0] < -tol:
                    hits.append(k)
                    break
        return min(hits) if hits else None

    def inside_mask(self, x: np.ndarray) -> np.ndarray:
        """Whether each point of ``x [k, 2]`` lies inside some obstacle (as :meth:`inside`).

        Discs through a k-d tree of the points (only pairs closer than the largest radius are
        looked at), polygons each on the points in its bounding box."""
        from scipy.spatial import cKDTree

        tol = _EPS * np.maximum(1.0, np.abs(x).max(axis=1))
        hit = np.zeros(len(x), dtype=bool)
        if len(self.radii) and len(x):
            pairs = cKDTree(x).sparse_distance_matrix(
                cKDTree(self.centers), float(self.radii.max()), output_type="ndarray"
            )
            i, j = pairs["i"], pairs["j"]
            dist = np.linalg.norm(x[i] - self.centers[j], axis=1)  # not the tree's rounding
            hit[i[dist - self.radii[j] < -tol[i]]] = True
        for n, k in enumerate(self.poly_index):
            box = np.all(x >= self.poly_lo[n], axis=1) & np.all(x <= self.poly_hi[n], axis=1)
            idx = np.flatnonzero(box & ~hit)
            if len(idx):
                sd, _ = self.obstacles[k].signed_distance(x[idx])
                hit[idx[sd < -tol[idx]]] = True
        return hit

    def crossing(self, a: np.ndarray, b: np.ndarray) -> int | None:
        """Index of the first obstacle the segment ``a -> b`` enters (as :func:`first_crossing`)."""
        hits = []
        if len(self.radii):
            # only discs whose centre lies within the largest radius of the segment's box
            ax, ay, bx, by = float(a[0]), float(a[1]), float(b[0]), float(b[1])
            i0 = bisect.bisect_left(self._x_list, min(ax, bx) - self._rmax)
            i1 = bisect.bisect_right(self._x_list, max(ax, bx) + self._rmax)
            near = self._x_order[i0:i1]
            if len(near):
                cy = self._y_by_x[i0:i1]
                near = near[(cy > min(ay, by) - self._rmax) & (cy < max(ay, by) + self._rmax)]
            if len(near):
                abx, aby = bx - ax, by - ay
                denom = max(abx * abx + aby * aby, 1e-300)
                cx, cy = self.centers[near, 0] - ax, self.centers[near, 1] - ay
                t = np.minimum(np.maximum((cx * abx + cy * aby) / denom, 0.0), 1.0)
                dist = np.hypot(cx - t * abx, cy - t * aby)
                crossed = near[dist < self.radii[near] * (1 - 1e-9)]
                if len(crossed):
                    hits.append(int(self.disc_index[crossed.min()]))
        if self.poly_index:
            lo, hi = np.minimum(a, b), np.maximum(a, b)
            near = np.flatnonzero(
                np.all(self.poly_hi >= lo - _EPS, axis=1)
                & np.all(self.poly_lo <= hi + _EPS, axis=1)
            )
            for i in near:
                k = self.poly_index[i]
                if hits and k > hits[0]:
                    break
                if self.obstacles[k].crosses(a, b):
                    hits.append(k)
                    break
        return min(hits) if hits else None

    # ------------------------------------------------------------------- the search graph
    def graph(self, bounds: Bounds) -> tuple[np.ndarray, ...]:
        """``(verts [V, 2], prev [V, 2], next [V, 2], owner [V], usable [V])`` of the vertices
        inside ``bounds`` and outside every other obstacle."""
        if bounds not in self._graph:
            verts, prev, nxt, owner, convex = [], [], [], [], []
            for k, ob in enumerate(self.obstacles):
                v = ob.polygon()
                a, c = np.roll(v, 1, axis=0), np.roll(v, -1, axis=0)
                turn = (v[:, 0] - a[:, 0]) * (c[:, 1] - v[:, 1]) - (v[:, 1] - a[:, 1]) * (
                    c[:, 0] - v[:, 0]
                )
                verts.append(v)
                prev.append(a)
                nxt.append(c)
                owner.append(np.full(len(v), k))
                convex.append(turn > 0)  # counter-clockwise: a shortest path bends only here
            V = np.vstack(verts)
            (x0, x1), (y0, y1) = bounds
            usable = np.concatenate(convex) & (V[:, 0] >= x0) & (V[:, 0] <= x1)
            usable &= (V[:, 1] >= y0) & (V[:, 1] <= y1)
            usable[np.flatnonzero(usable)] &= ~self.inside_mask(V[usable])
            self._graph[bounds] = (
                V,
                np.vstack(prev),
                np.vstack(nxt),
                np.concatenate(owner),
                usable,
            )
            starts = np.cumsum([0] + [len(v) for v in verts])
            self._starts = starts
            self._disc_first = starts[self.disc_index] if len(self.disc_index) else starts[:0]
            self._poly_verts = (
                np.concatenate([np.arange(starts[k], starts[k + 1]) for k in self.poly_index])
                if self.poly_index
                else np.zeros(0, dtype=np.intp)
            )
        return self._graph[bounds]

    def _in_wedge(self, p: np.ndarray, a: np.ndarray, c: np.ndarray) -> np.ndarray:
        """Indices of the discs whose circumscribed circle meets the double wedge of the lines
        through ``p`` that touch the obstacle whose boundary runs ``a -> p -> c`` (convex).

        The line along the wedge's bisector ``m`` and the line to a centre at distance ``d``
        make an angle ``off``; a circle of radius ``rc`` meets the wedge when ``off <=
        asin(rc / d) + ext / 2``, tested on cosines: ``|u . m| / d >= cos(asin(s)) cos(ext / 2)
        - s sin(ext / 2)``, ``s = rc / d``. The same test on the cells of a grid of the centres
        (each cell a circle holding its discs' circles) first, so that only the discs of the
        cells it keeps are looked at."""
        e1, e2 = p - a, c - p
        e1 = e1 / max(math.hypot(e1[0], e1[1]), 1e-300)
        e2 = e2 / max(math.hypot(e2[0], e2[1]), 1e-300)
        m = e1 + e2
        m = m / max(math.hypot(m[0], m[1]), 1e-300)
        ce = float(m @ e1)  # cos(ext / 2), ext the wedge's opening (below pi)
        se = math.sqrt(max(1.0 - ce * ce, 0.0))

        def meets(centers: np.ndarray, radii: np.ndarray | float) -> np.ndarray:
            u = centers - p
            d = np.maximum(np.hypot(u[:, 0], u[:, 1]), 1e-300)
            sn = np.minimum(radii / d, 1.0)
            return np.abs(u @ m) / d >= np.sqrt(1.0 - sn * sn) * ce - sn * se - 1e-7

        cells = np.flatnonzero(meets(self._cell_centers, self._cell_radius))
        idx = np.concatenate([self._cell_discs[k] for k in cells]) if len(cells) else cells
        return np.sort(idx[meets(self.centers[idx], self._rc[idx])])

    def outline_vertices(self, p: np.ndarray, bounds: Bounds) -> np.ndarray:
        """The vertices of every outline (a disc's circumscribed 64-gon, a polygon's
        ``polygon()``) whose bounding circle or box holds ``p``: a point between an obstacle
        and its outline (the rover may stand there) sees no tangent vertex of that outline, so
        the search from it tries them all."""
        V = self.graph(bounds)[0]
        groups = [np.zeros(0, dtype=np.intp)]
        if len(self.radii):
            d = np.hypot(*(p - self.centers).T)
            for i in np.flatnonzero(d <= self._rc * (1 + 1e-6)):
                groups.append(self._disc_first[i] + np.arange(_DISC_SIDES))
        for k in self.poly_index:
            idx = np.arange(self._starts[k], self._starts[k + 1])
            lo, hi = V[idx].min(axis=0), V[idx].max(axis=0)
            if np.all(p >= lo) and np.all(p <= hi):
                groups.append(idx)
        return np.concatenate(groups)

    def tangent_vertices(
        self, p: np.ndarray, bounds: Bounds, wedge: tuple[np.ndarray, np.ndarray] | None = None
    ) -> np.ndarray:
        """Indices of the graph's vertices ``w`` at which the line ``p -> w`` touches the
        obstacle (:func:`_tangent`), found without testing every vertex.

        A disc's 64-gon is touched within two vertices of where its circumscribed circle's
        tangents from ``p`` touch (all 64 are tested when ``p`` lies within that circle); a
        polygon's vertices are all tested. With ``wedge = (a, c)``, the neighbours of ``p`` on its
        own obstacle, only discs whose circle meets the double wedge of lines that touch that
        obstacle at ``p`` are looked at (a superset of the vertices :func:`_tangent` keeps)."""
        V, prev, nxt, _, _ = self.graph(bounds)
        groups = [self._poly_verts]
        if len(self.radii):
            idx = np.arange(len(self.radii)) if wedge is None else self._in_wedge(p, *wedge)
            diff = p - self.centers[idx]
            d = np.hypot(diff[:, 0], diff[:, 1])
            phi = np.arctan2(diff[:, 1], diff[:, 0])
            far = d > self._rc[idx] * (1 + 1e-6)
            alpha = np.arccos(np.minimum(self._rc[idx][far] / d[far], 1.0))
            step = 2 * math.pi / _DISC_SIDES
            at = np.concatenate([phi[far] + alpha, phi[far] - alpha]) / step
            k = np.rint(at).astype(np.intp)[:, None] + np.arange(-2, 3)[None]
            first = np.concatenate([self._disc_first[idx][far]] * 2)[:, None]
            groups.append((first + k % _DISC_SIDES).ravel())
            near = self._disc_first[idx][~far]
            if len(near):
                groups.append((near[:, None] + np.arange(_DISC_SIDES)[None]).ravel())
        cand = np.concatenate(groups)
        return cand[_tangent(p, V[cand], prev[cand], nxt[cand])]


@functools.lru_cache(maxsize=64)
def _scene(obstacles: tuple[Disc | Polygon, ...]) -> _Scene:
    return _Scene(obstacles)


def inside_any(x: np.ndarray, obstacles: tuple[Disc | Polygon, ...]) -> int | None:
    """Index of the first obstacle whose interior holds point ``x [2]``, or None."""
    if not obstacles:
        return None
    return _scene(tuple(obstacles)).inside(np.asarray(x, dtype=float))


def first_crossing(
    a: np.ndarray, b: np.ndarray, obstacles: tuple[Disc | Polygon, ...]
) -> int | None:
    """Index of the first obstacle the segment ``a -> b`` enters, or None."""
    if not obstacles:
        return None
    return _scene(tuple(obstacles)).crossing(np.asarray(a, dtype=float), np.asarray(b, dtype=float))


def _cross(d: np.ndarray, e: np.ndarray) -> np.ndarray:
    return d[..., 0] * e[..., 1] - d[..., 1] * e[..., 0]


def _tangent(p: np.ndarray, w: np.ndarray, a: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Whether the line ``p -> w`` touches, at ``w``, the obstacle whose boundary runs
    ``a -> w -> c``: both neighbours on one side (or on the line)."""
    d, da, dc = w - p, a - w, c - w
    s1, s2 = _cross(d, da), _cross(d, dc)
    scale = np.maximum(np.hypot(d[..., 0], d[..., 1]), 1e-300) * np.maximum(
        np.hypot(da[..., 0], da[..., 1]) + np.hypot(dc[..., 0], dc[..., 1]), 1e-300
    )
    return s1 * s2 >= -1e-12 * scale**2


def shortest_path(
    start: object, goal: object, obstacles: tuple[Disc | Polygon, ...], bounds: Bounds
) -> np.ndarray | None:
    """The shortest path ``[m, 2]`` from ``start`` to ``goal`` around the obstacles, or None.

    The visibility graph over the obstacles' vertices (discs as circumscribed 64-gons) inside the
    domain, searched with A* (the straight-line distance to the goal as the heuristic). Only
    tangent edges are generated (a shortest path leaves and meets each obstacle tangentially and
    bends only at convex vertices), and an edge's visibility is tested only when the search
    reaches it, so the cost grows with the obstacles near the path rather than with the square
    of all vertices. Without obstacles in the way it is the straight segment.
    """
    s, g = _point("start", start), _point("goal", goal)
    if not obstacles:
        return np.array([s, g])
    scene = _scene(tuple(obstacles))
    if scene.crossing(s, g) is None:
        return np.array([s, g])
    key = cast(Bounds, tuple(tuple(float(v) for v in b) for b in bounds))
    V, prev, nxt, owner, usable = scene.graph(key)
    m = len(V)
    nodes = np.vstack([V, s, g])
    S, G = m, m + 1
    dist = np.full(m + 2, math.inf)
    parent = np.full(m + 2, -1)
    done = np.zeros(m + 2, dtype=bool)
    done[:m] = ~usable
    dist[S] = 0.0
    heap: list[tuple[float, float, int, int]] = [(float(np.linalg.norm(g - s)), 0.0, S, S)]
    h = np.linalg.norm(V - g, axis=1)
    while heap:
        _, d, j, i = heapq.heappop(heap)
        if done[j]:
            continue
        if i != j and scene.crossing(nodes[i], nodes[j]) is not None:
            continue  # the edge is blocked: this entry dies, another may reach j
        done[j], dist[j], parent[j] = True, d, i
        if j == G:
            break
        p = nodes[j]
        cand = scene.tangent_vertices(p, key, (prev[j], nxt[j]) if j < m else None)
        if j == S:  # a start inside an outline but outside its obstacle sees no tangent there
            cand = np.union1d(cand, scene.outline_vertices(p, key))
        cand = cand[~done[cand]]
        if j < m:  # leave j's own obstacle tangentially too
            cand = cand[_tangent(V[cand], p, prev[j], nxt[j]) & (cand != j)]
        step = np.linalg.norm(V[cand] - p, axis=1)
        for w, c, f in zip(
            cand.tolist(), (d + step).tolist(), (d + step + h[cand]).tolist(), strict=True
        ):
            heapq.heappush(heap, (f, c, w, j))
        to_goal = d + float(np.linalg.norm(g - p))
        heapq.heappush(heap, (to_goal, to_goal, G, j))
    if not done[G]:
        return None
    path = [G]
    while path[-1] != S:
        path.append(int(parent[path[-1]]))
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
