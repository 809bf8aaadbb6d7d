"""Fields from data: loaders, bad inputs, domains, the Jacksboro family, scale-free episodes."""

from __future__ import annotations

import json

import numpy as np
import pytest

from aippms_opt.errors import ProblemError
from aippms_opt.metrics import lattice_value
from aippms_opt.problems import (
    UNIT_BOUNDS,
    Field,
    RoverProblem,
    check_bounds,
    field_from_array,
    generate_gp_map,
    jacksboro_field,
    load_field,
    nearest_cells,
)
from aippms_opt.record import EpisodeRecord
from aippms_opt.simulate import run_episode

VALUES = np.arange(12.0).reshape(4, 3) / 10  # [nx = 4, ny = 3]: values[i, j] = (3 i + j) / 10


# ------------------------------------------------------------------------------- loaders


def test_npy_npz_csv_round_trips(tmp_path):
    np.save(tmp_path / "f.npy", VALUES)
    np.savez(tmp_path / "many.npz", depth=VALUES, other=np.zeros(3))
    np.savetxt(tmp_path / "f.csv", VALUES, delimiter=",")
    for f in (
        load_field(tmp_path / "f.npy"),
        load_field(tmp_path / "many.npz", key="depth"),
        load_field(tmp_path / "f.csv"),
    ):
        np.testing.assert_array_equal(f.values, VALUES)
        assert f.bounds == UNIT_BOUNDS
    assert load_field(tmp_path / "f.csv").source == "f.csv"
    # Field.save keeps bounds and source
    field = Field(VALUES, ((2.0, 5.0), (-1.0, 1.0)), source="survey 7")
    back = load_field(field.save(tmp_path / "saved.npz"))
    np.testing.assert_array_equal(back.values, VALUES)
    assert back.bounds == ((2.0, 5.0), (-1.0, 1.0)) and back.source == "survey 7"
    # explicit bounds win over the file's
    assert load_field(tmp_path / "saved.npz", bounds=(0, 1, 0, 2)).bounds == ((0, 1), (0, 2))
    # the dictionary form (JSON) round trips too
    again = Field.from_dict(json.loads(json.dumps(field.to_dict())))
    np.testing.assert_array_equal(again.values, VALUES)
    assert again.bounds == field.bounds


def test_geotiff_round_trip_with_geo_bounds(tmp_path):
    tifffile = pytest.importorskip("tifffile")
    image = VALUES[:, ::-1].T.astype(np.float32)  # rows are y from the top, columns x
    # pixel size 10 x 20 m, top-left pixel corner at (1000, 5000)
    tifffile.imwrite(
        tmp_path / "dem.tif",
        image,
        extratags=[
            (33550, "d", 3, (10.0, 20.0, 0.0)),
            (33922, "d", 6, (0.0, 0.0, 0.0, 1000.0, 5000.0, 0.0)),
        ],
    )
    f = load_field(tmp_path / "dem.tif")
    np.testing.assert_allclose(f.values, VALUES, rtol=1e-6)
    # pixel centres: x from 1005 to 1035 (4 columns), y from 4950 down to 4990 (3 rows)
    assert f.bounds == ((1005.0, 1035.0), (4950.0, 4990.0))
    # image orientation: the top-left pixel is the smallest x and the largest y
    assert f.value_at([1005.0, 4990.0]) == pytest.approx(image[0, 0])


def test_orientation_image_flips_rows():
    image = np.array([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]])  # 3 rows (y, top first), 2 columns (x)
    f = field_from_array(image, orientation="image")
    assert f.shape == (2, 3)
    assert f.value_at([0.0, 1.0]) == 1.0  # top-left
    assert f.value_at([1.0, 0.0]) == 6.0  # bottom-right


@pytest.mark.parametrize(
    ("values", "match"),
    [
        ([[1.0, 2.0], [3.0]], "ragged"),
        (np.zeros((0, 3)), "empty"),
        (np.zeros(5), "2-D grid"),
        (np.zeros((2, 2, 2)), "2-D grid"),
        (np.zeros((1, 5)), "at least 2 grid points"),
        (
            np.array([[0.0, np.nan], [1.0, 2.0]]),
            r"1 of 4 values are NaN or inf \(the first at \[0, 1\]\)",
        ),
        ([["a", "b"], ["c", "d"]], "ragged or not numeric"),
    ],
)
def test_bad_values_get_clear_errors(values, match):
    with pytest.raises(ProblemError, match=match):
        field_from_array(values)


def test_bad_files_get_clear_errors(tmp_path):
    (tmp_path / "ragged.csv").write_text("1,2,3\n4,5\n")
    with pytest.raises(ProblemError, match="ragged: row 0 has 3 values but row 1 has 2"):
        load_field(tmp_path / "ragged.csv")
    (tmp_path / "header.csv").write_text("x,y\n1,2\n")
    with pytest.raises(ProblemError, match="not a number"):
        load_field(tmp_path / "header.csv")
    (tmp_path / "empty.csv").write_text("\n")
    with pytest.raises(ProblemError, match="holds no values"):
        load_field(tmp_path / "empty.csv")
    np.savez(tmp_path / "two.npz", a=VALUES, b=VALUES)
    with pytest.raises(ProblemError, match=r"holds the arrays \['a', 'b'\]; name the field"):
        load_field(tmp_path / "two.npz")
    with pytest.raises(ProblemError, match="no field file"):
        load_field(tmp_path / "missing.npy")
    (tmp_path / "f.txt").write_text("1")
    with pytest.raises(ProblemError, match="unknown field file type '.txt'"):
        load_field(tmp_path / "f.txt")
    np.save(tmp_path / "nan.npy", np.full((3, 3), np.inf))
    with pytest.raises(ProblemError, match=r"nan.npy\) must be finite"):
        load_field(tmp_path / "nan.npy")


@pytest.mark.parametrize(
    "bounds", [(1.0, 0.0), ((0, 1), (2, 2)), (0, 1, 0), ((0, np.inf), (0, 1)), "square"]
)
def test_bad_bounds(bounds):
    with pytest.raises(ProblemError, match="bounds must"):
        check_bounds(bounds)


# ------------------------------------------------------------------------------- domains


def test_grid_lookup_matches_the_lattice_rule_on_the_unit_square():
    rng = np.random.default_rng(0)
    x = np.vstack([rng.uniform(-0.1, 1.1, (500, 2)), np.round(rng.uniform(0, 1, (200, 2)), 2)])
    m = generate_gp_map(11, 3)
    idx = nearest_cells(x, 11)
    np.testing.assert_array_equal(lattice_value(m, x), m[idx[:, 0], idx[:, 1]])
    np.testing.assert_array_equal(Field(m).value_at(x), m[idx[:, 0], idx[:, 1]])


def test_field_on_a_domain_maps_points_to_its_grid():
    f = Field(VALUES, ((10.0, 40.0), (0.0, 2.0)))
    assert f.value_at([10.0, 0.0]) == VALUES[0, 0]
    assert f.value_at([40.0, 2.0]) == VALUES[3, 2]
    assert f.value_at([20.0, 1.0]) == VALUES[1, 1]
    assert f.value_at([24.9, 1.4]) == VALUES[1, 1]  # nearest grid point (20, 1)
    assert f.value_at([100.0, -5.0]) == VALUES[3, 0]  # clamped into the domain


def test_problem_on_a_field_records_field_bounds_and_source():
    f = Field(generate_gp_map(15, 1), ((0.0, 3.0), (0.0, 2.0)), source="mine.npy")
    p = RoverProblem(budget=40, field=f, n=11, max_speed=0.3, goal=None)
    assert p.goal == (3.0, 2.0)
    facts = p.make_facts()
    assert facts.domain == ((0.0, 3.0), (0.0, 2.0))
    assert facts.lattice[-1].tolist() == [3.0, 2.0]
    r = run_episode(p, "random", evaluate=True)
    assert r.case["bounds"] == [[0.0, 3.0], [0.0, 2.0]] and r.case["field_source"] == "mine.npy"
    np.testing.assert_array_equal(r.true_map, f.values)
    back = EpisodeRecord.from_dict(json.loads(r.to_json()))
    assert back.true_map.shape == (15, 15)
    assert np.all((r.trajectory >= [0, 0]) & (r.trajectory <= [3, 2]))
    # the readings are the field's values at the visited points (sigma_s small)
    X, y, _, _ = r.observation_arrays()
    np.testing.assert_allclose(y, f.value_at(X), atol=5 * p.sigma_s)
    with pytest.raises(ProblemError, match=r"lies outside the domain \[0, 3\] x \[0, 2\]"):
        RoverProblem(field=f, goal=(1.0, 2.5))
    with pytest.raises(ProblemError, match="field must be a Field"):
        RoverProblem(field=[[1, 2], [3, 4]])


@pytest.mark.parametrize(
    ("method", "settings", "L", "off"),
    [
        # online GP-PTO's 50-iteration replans amplify round-off (a near-tie of the Armijo test
        # goes the other way), so it is held to a scaling that is exact in binary
        ("gp-pto", {"max_iters": 10}, 4.0, 0.0),
        ("gp-pto-offline", {"max_iters": 30}, 3.0, 0.7),
        ("mcts-dpw", {"n_iterations": 30}, 3.0, 0.7),
        ("random", {}, 3.0, 0.7),
        ("ergodic", {"max_iters": 20}, 3.0, 0.7),
        ("ergodic-gp", {"max_iters": 5}, 3.0, 0.7),
    ],
)
def test_non_unit_domain_gives_the_scaled_episode(method, settings, L, off):
    """The same field on [off, off + L]^2 with speed and lattice scaled by L is the unit-square
    episode scaled by L and shifted by off (to round-off), readings and metrics included."""
    values = generate_gp_map(11, 5)
    unit = RoverProblem(budget=20, seed=2, field=Field(values), start=(0.05, 0.1))
    big = RoverProblem(
        budget=20,
        seed=2,
        field=Field(values, ((off, off + L), (off, off + L))),
        start=(off + 0.05 * L, off + 0.1 * L),
        max_speed=0.1 * L,
        goal=None,
    )
    ra = run_episode(unit, method, planner_settings=settings)
    rb = run_episode(big, method, planner_settings=settings)
    assert ra.trajectory.shape == rb.trajectory.shape and len(ra.trajectory) > 5
    np.testing.assert_allclose((rb.trajectory - off) / L, ra.trajectory, atol=1e-9)
    assert ra.drills == rb.drills
    np.testing.assert_allclose(
        [o.value for o in rb.observations], [o.value for o in ra.observations], atol=1e-12
    )
    for key in ("final_rmse", "final_trace", "variance_reduction"):
        assert rb.metrics[key] == pytest.approx(ra.metrics[key], rel=1e-8, abs=1e-9)
    assert rb.goal_reached == ra.goal_reached


def test_rectangular_domain_runs_every_grid_and_pto_planner():
    f = Field(generate_gp_map(11, 4), ((0.0, 2.0), (0.0, 1.0)))
    p = RoverProblem(budget=40, field=f, n=21, max_speed=0.1, goal=None, start=(0.05, 0.05))
    for method in ("gp-pto", "mcts-dpw", "random", "ergodic", "ergodic-gp"):
        few = {"max_iters": 5} if method in ("gp-pto", "ergodic-gp") else {}
        r = run_episode(p, method, planner_settings=few)
        # five iterations per replan may end GP-PTO short of the goal region; the others reach it
        assert r.status == "completed" or (method == "gp-pto" and r.status == "goal_missed")
        assert np.all(r.trajectory <= [2.0, 1.0]) and np.all(r.trajectory >= 0)


def test_ergodic_basis_on_a_rectangle_against_quadrature():
    from aippms_opt.optim.ergodic import (
        basis_values,
        ergodic_metric_and_gradient,
        lattice_coefficients,
        uniform_coefficients,
    )

    box = ((0.0, 2.0), (1.0, 1.5))
    # the basis is orthonormal on the rectangle (midpoint rule on a fine grid)
    g = 400
    xs = np.linspace(0, 2, g, endpoint=False) + 1 / g
    ys = 1.0 + np.linspace(0, 0.5, g, endpoint=False) + 0.25 / g
    pts = np.column_stack([np.repeat(xs, g), np.tile(ys, g)])
    F = basis_values(pts, 3, box).reshape(len(pts), -1)
    gram = F.T @ F * (2.0 * 0.5 / len(pts))
    np.testing.assert_allclose(gram, np.eye(16), atol=1e-3)
    # a uniform target on the lattice is the uniform density
    np.testing.assert_allclose(
        lattice_coefficients(np.ones((11, 11)), 3, box), uniform_coefficients(3, box), atol=1e-12
    )
    # the exact gradient against central differences
    rng = np.random.default_rng(0)
    x = np.column_stack([rng.uniform(0, 2, 8), rng.uniform(1, 1.5, 8)])
    phi = lattice_coefficients(rng.uniform(0, 1, (11, 11)), 3, box)
    _, grad = ergodic_metric_and_gradient(x, phi, 3, box)
    h = 1e-6
    for t in range(8):
        for k in range(2):
            e = np.zeros_like(x)
            e[t, k] = h
            fd = (
                ergodic_metric_and_gradient(x + e, phi, 3, box)[0]
                - ergodic_metric_and_gradient(x - e, phi, 3, box)[0]
            ) / (2 * h)
            assert grad[t, k] == pytest.approx(fd, rel=1e-5, abs=1e-8)


# ------------------------------------------------------------------------------- Jacksboro


def test_jacksboro_field_and_family():
    f = jacksboro_field()
    assert f.shape == (403, 344) and f.source == "jacksboro"
    assert f.values.min() == 0.0 and f.values.max() == pytest.approx(0.9)
    a = RoverProblem(map_family="jacksboro", seed=3, n=11).make_map()
    b = RoverProblem(map_family="jacksboro", seed=3, n=11).make_map()
    c = RoverProblem(map_family="jacksboro", seed=4, n=11).make_map()
    np.testing.assert_array_equal(a, b)
    assert a.shape == (11, 11) and not np.array_equal(a, c)
    assert a.min() == 0.0 and a.max() == pytest.approx(0.9)
    # a window of the real terrain: neighbouring lattice values are strongly correlated
    assert np.corrcoef(a[:-1].ravel(), a[1:].ravel())[0, 1] > 0.5


def test_cli_run_and_bench_on_a_field_file(tmp_path):
    from aippms_opt.cli import main

    np.savetxt(tmp_path / "f.csv", generate_gp_map(15, 2), delimiter=",")
    field = ["--field", str(tmp_path / "f.csv"), "--bounds", "0,600,0,500", "--start", "10,10"]
    out = tmp_path / "run"
    argv = ["run", "--method", "random", *field, "--budget", "30", "--sigma", "0.1"]
    assert main([*argv, "--hyperparameters", "learn", "--no-plot", "--out", str(out)]) == 0
    r = EpisodeRecord.load(out / "episode.json")
    assert r.case["bounds"] == [[0.0, 600.0], [0.0, 500.0]] and r.case["field_source"] == "f.csv"
    assert r.case["max_speed"] == 60.0  # 0.1 of the longer side by default
    assert r.case["goal"] == [600.0, 500.0] and r.goal_reached
    assert r.settings["hyperparameters"] == "learn" and r.true_map.shape == (15, 15)
    assert any(e["refit"] for e in r.hyperparameters)
    sweep = tmp_path / "sweep"
    bench = ["bench", "--methods", "random", "--budgets", "30", "--sigmas", "0.1", "--trials", "2"]
    assert main([*bench, *field, "--no-progress", "--out", str(sweep)]) == 0
    recs = sorted((sweep / "records" / "random").glob("*/seed*.json"))
    assert len(recs) == 2
    assert EpisodeRecord.load(recs[0]).case["bounds"] == [[0.0, 600.0], [0.0, 500.0]]
    assert main([*argv, "--bounds", "0,1,0", "--out", str(out)]) == 2  # a clear one-line error


def test_unreadable_or_pickled_npy_npz_get_clear_errors(tmp_path):
    (tmp_path / "junk.npy").write_bytes(b"junk")
    with pytest.raises(ProblemError, match=r"cannot read junk.npy as a numpy array"):
        load_field(tmp_path / "junk.npy")
    np.save(tmp_path / "obj.npy", np.array([[1.0, "a"]], dtype=object), allow_pickle=True)
    with pytest.raises(ProblemError, match=r"cannot read obj.npy as a numpy array"):
        load_field(tmp_path / "obj.npy")
    (tmp_path / "junk.npz").write_bytes(b"junk")
    with pytest.raises(ProblemError, match=r"cannot read junk.npz as a numpy array"):
        load_field(tmp_path / "junk.npz")
    np.savez(tmp_path / "objs.npz", values=np.array([[1.0, "a"]], dtype=object))
    with pytest.raises(ProblemError, match=r"cannot read the array 'values' of objs.npz"):
        load_field(tmp_path / "objs.npz")


def test_complex_field_is_refused_not_silently_cast():
    with pytest.raises(ProblemError, match="complex"):
        field_from_array(np.ones((3, 3)) + 1j)


def test_cli_unreadable_field_is_a_one_line_error(tmp_path, capsys):
    from aippms_opt.cli import main

    (tmp_path / "junk.npy").write_bytes(b"junk")
    argv = ["run", "--method", "random", "--field", str(tmp_path / "junk.npy"), "--budget", "20"]
    assert main([*argv, "--no-plot", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cannot read junk.npy" in err[0]


def test_cli_takes_negative_coordinates_without_equals(tmp_path):
    """A domain with negative coordinates (a projected map centred on 0): --bounds -3,0,-2,0 must
    not be taken for an option (argparse's "expected one argument")."""
    from aippms_opt.cli import main

    np.save(tmp_path / "f.npy", generate_gp_map(15, 2))
    out = tmp_path / "neg"
    argv = ["run", "--method", "random", "--field", str(tmp_path / "f.npy"), "--budget", "40"]
    coords = ["--bounds", "-3,0,-2,0", "--start", "-2.9,-1.9", "--goal", "-.1,-0.1"]
    assert main([*argv, *coords, "--no-plot", "--out", str(out)]) == 0
    r = EpisodeRecord.load(out / "episode.json")
    assert r.case["bounds"] == [[-3.0, 0.0], [-2.0, 0.0]]
    assert r.case["start"] == [-2.9, -1.9] and r.case["goal"] == [-0.1, -0.1]
