"""Obstacles at the edges: the fast shortest path against a brute-force visibility graph, bad
obstacle input named clearly, and a record with a point off the map refused by ``animate``."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.sparse.csgraph import dijkstra

from aippms_opt.cli import main
from aippms_opt.errors import ProblemError
from aippms_opt.problems import (
    Disc,
    Polygon,
    RoverProblem,
    first_crossing,
    path_length,
    shortest_path,
)
from aippms_opt.problems.obstacles import _scene, _tangent, inside_any

UNIT = ((0.0, 1.0), (0.0, 1.0))


def _brute_force_length(s, g, obstacles, bounds):
    """Every pair of graph vertices (the obstacles' polygons inside the domain and outside every
    obstacle, the start and the goal) joined when the segment crosses nothing; Dijkstra."""
    (x0, x1), (y0, y1) = bounds
    verts = [
        v
        for ob in obstacles
        for v in ob.polygon()
        if x0 <= v[0] <= x1 and y0 <= v[1] <= y1 and inside_any(v, obstacles) is None
    ]
    nodes = np.array([s, g, *verts])
    n = len(nodes)
    w = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1, n):
            if first_crossing(nodes[i], nodes[j], obstacles) is None:
                w[i, j] = w[j, i] = max(np.linalg.norm(nodes[i] - nodes[j]), 1e-300)
    return float(dijkstra(w, indices=0)[1])


def _random_world(seed):
    rng = np.random.default_rng(seed)
    obstacles = []
    while len(obstacles) < 4:
        c, r = rng.uniform(0.15, 0.85, 2), float(rng.uniform(0.04, 0.12))
        if min(np.linalg.norm(c), np.linalg.norm(c - 1)) > r + 0.1:
            obstacles.append(Disc(c, r))
    lo = rng.uniform(0.2, 0.6, 2)
    obstacles.append(Polygon([lo, lo + [0.2, 0.05], lo + [0.1, 0.2]]))
    return tuple(obstacles)


@pytest.mark.parametrize("seed", range(4))
def test_shortest_path_equals_the_brute_force_visibility_graph(seed):
    obstacles = _random_world(seed)
    s, g = np.array([0.02, 0.03]), np.array([0.98, 0.97])
    path = shortest_path(s, g, obstacles, UNIT)
    assert path is not None
    for a, b in zip(path[:-1], path[1:], strict=True):
        assert first_crossing(a, b, obstacles) is None
    assert path_length(path) == pytest.approx(_brute_force_length(s, g, obstacles, UNIT), rel=1e-9)


def test_shortest_path_round_many_discs_is_feasible_and_not_longer_than_brute_force():
    rng = np.random.default_rng(5)
    obstacles = tuple(Disc(rng.uniform(0.1, 0.9, 2), 0.03) for _ in range(12))
    s, g = np.array([0.0, 0.5]), np.array([1.0, 0.5])
    path = shortest_path(s, g, obstacles, UNIT)
    assert path is not None
    assert path_length(path) == pytest.approx(_brute_force_length(s, g, obstacles, UNIT), rel=1e-9)


def test_a_string_for_obstacles_is_named_as_a_string():
    with pytest.raises(ProblemError, match="got the string 'disc'"):
        RoverProblem(obstacles="disc")


def test_an_unknown_obstacle_kind_is_named():
    with pytest.raises(ProblemError, match="obstacle kind 'disk' is not known"):
        RoverProblem(obstacles=[{"kind": "disk", "center": [0.5, 0.5], "radius": 0.1}])


@pytest.mark.parametrize(
    "vertices",
    [
        [[0.0, 0.0], [1.0, 1.0], [1.0, 0.0], [0.0, 1.0]],  # symmetric: zero signed area
        [[0.0, 0.0], [2.0, 2.0], [2.0, 0.0], [0.0, 1.0]],  # lopsided: a non-zero area
    ],
)
def test_a_bowtie_polygon_is_called_self_intersecting(vertices):
    with pytest.raises(ProblemError, match="cross each other"):
        Polygon(vertices)


def test_simple_polygons_are_still_accepted():
    assert len(Polygon([[0, 0], [1, 0], [1, 1], [0.5, 0.5], [0, 1]]).vertices) == 5  # concave
    with pytest.raises(ProblemError, match="collinear"):
        Polygon([[0, 0], [1, 0], [2, 0]])


def test_animate_refuses_a_record_with_a_point_far_off_the_map(tmp_path, capsys):
    out = tmp_path / "ep"
    args = ["run", "--method", "random", "--budget", "15", "--out", str(out), "--no-plot"]
    assert main(args) == 0
    data = json.loads((out / "episode.json").read_text())
    data["trajectory"][2] = [1e300, 0.5]
    data["observations"][1]["x"] = [1e300, 0.5]
    (out / "episode.json").write_text(json.dumps(data))
    capsys.readouterr()
    assert main(["animate", str(out), "--out", str(tmp_path / "a.gif")]) == 2
    err = capsys.readouterr().err
    assert "outside the domain" in err and "Traceback" not in err
    assert not (tmp_path / "a.gif").exists()


@pytest.mark.parametrize("seed", range(3))
def test_tangent_candidates_hold_every_tangent_vertex_of_a_crowded_scene(seed):
    """The pruned candidates (a grid of cells, then the discs in the wedge, then +-2 vertices of
    each circumscribed circle's tangents) against every graph vertex tested one by one."""
    rng = np.random.default_rng(seed)
    obstacles = tuple(
        Disc(rng.uniform(0.0, 1.0, 2), float(rng.uniform(0.008, 0.03))) for _ in range(300)
    )
    scene = _scene(obstacles)
    V, prev, nxt, _, usable = scene.graph(UNIT)
    assert len(scene._cell_discs) > 16  # the grid of cells is in use
    for j in rng.choice(np.flatnonzero(usable), 40, replace=False):
        p = V[j]
        fast = set(scene.tangent_vertices(p, UNIT, (prev[j], nxt[j])).tolist())
        every = np.flatnonzero(_tangent(p, V, prev, nxt) & _tangent(V, p, prev[j], nxt[j]) & usable)
        missing = set(every.tolist()) - fast - {int(j)}
        assert not missing
        # and without the wedge (the start and the goal), every vertex tangent at its end
        q = rng.uniform(0.0, 1.0, 2)
        every = set(np.flatnonzero(_tangent(q, V, prev, nxt)).tolist())
        assert every <= set(scene.tangent_vertices(q, UNIT).tolist())


@pytest.mark.parametrize("start", [(0.4, 0.5), (0.5, 0.4), (0.45, 0.5 - math.sqrt(0.0075))])
def test_a_start_on_a_disc_between_it_and_its_outline_finds_the_path(start):
    """A lattice point on a disc's edge lies inside the disc's 64-gon: the search from it sees
    no tangent vertex of that outline and must try them all (the brute force does)."""
    obstacles = (Disc((0.5, 0.5), 0.1),)
    s, g = np.array(start), np.array([1.0, 1.0])
    assert inside_any(s, obstacles) is None
    path = shortest_path(s, g, obstacles, UNIT)
    assert path is not None
    for a, b in zip(path[:-1], path[1:], strict=True):
        assert first_crossing(a, b, obstacles) is None
    assert path_length(path) == pytest.approx(_brute_force_length(s, g, obstacles, UNIT), rel=1e-9)
