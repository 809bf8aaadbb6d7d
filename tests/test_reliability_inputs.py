"""Reliability of what is read: records that lie about their meaning, files that are not files,
sizes that do not fit, fields that are damaged.

Each test reproduces an input that was once accepted (or hung, or ran out of memory, or gave a
traceback) and checks that it is now refused with one clear message.
"""

from __future__ import annotations

import json
import os
import sys
import threading
import zipfile
from pathlib import Path

import numpy as np
import pytest

from aippms_opt.errors import ProblemError, RecordError
from aippms_opt.problems import RoverProblem, load_field
from aippms_opt.record import EpisodeRecord, check_record, load_record_dict
from aippms_opt.simulate import run_episode

TESTS = Path(__file__).parent
sys.path.insert(0, str(TESTS))
import _sweep_planners  # noqa: E402


@pytest.fixture(autouse=True)
def _test_planners(monkeypatch):
    import aippms_opt.planners as planners

    monkeypatch.setattr(planners, "PLANNERS", dict(planners.PLANNERS))
    _sweep_planners.register()


@pytest.fixture(scope="module")
def good() -> dict:
    """A real record: test-line (one drill, straight to the goal) at b = 30, sigma_s = 0.5."""
    import aippms_opt.planners as planners

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(planners, "PLANNERS", dict(planners.PLANNERS))
        _sweep_planners.register()
        record = run_episode(RoverProblem(budget=30, sigma_s=0.5, seed=1), "test-line")
    data = record.to_dict()
    assert record.status == "completed" and record.drills  # the checks below need both
    return json.loads(json.dumps(data))


def broken(good: dict, change) -> str:
    data = json.loads(json.dumps(good))
    change(data)
    with pytest.raises(RecordError) as info:
        check_record(data)
    return str(info.value)


# -------------------------------------------------------------- the validator checks meaning
def test_a_real_record_passes(good):
    check_record(good)


def test_an_observation_moved_off_its_trajectory_row_is_refused(good):
    def move(d):
        d["observations"][4]["x"][0] += 0.01

    assert "observation 4 was taken at" in broken(good, move)


def test_a_drill_on_a_spectrometer_row_is_refused(good):
    drill = good["drills"][0]
    other = 2 if drill != 2 else 3
    assert "are not the rows read with the drill" in broken(
        good, lambda d: d.update(drills=[other])
    )


@pytest.mark.parametrize("bad", ["5", 5.4, True])
def test_drills_must_be_integer_indices(good, bad):
    assert "integer row indices" in broken(good, lambda d: d.update(drills=[bad]))


def test_a_step_beyond_the_speed_limit_is_refused(good):
    def jump(d):
        # move rows 3.. (and their readings) 0.3 further: step 3 then jumps 0.3 + its 0.0x
        for row in d["trajectory"][3:6]:
            row[1] = min(row[1] + 0.3, 1.0)
        for o in d["observations"][2:5]:
            o["x"][1] = min(o["x"][1] + 0.3, 1.0)

    assert "beyond the speed limit" in broken(good, jump)


def test_a_trajectory_outside_the_domain_is_refused(good):
    def out(d):
        d["trajectory"][0] = [-0.5, 0.0]
        d["case"]["start"] = [-0.5, 0.0]

    assert "outside the domain" in broken(good, out)


def test_completed_far_from_the_goal_is_refused(good):
    def far(d):
        d["case"]["goal"] = [1.0, 0.1]

    assert "outside its radius 0.05" in broken(good, far)


def test_budget_spent_that_disagrees_with_the_observations_is_refused(good):
    assert "last observation's budget_spent" in broken(
        good, lambda d: d["metrics"].update(budget_spent=d["metrics"]["budget_spent"] - 3)
    )


def test_an_energy_that_buys_no_such_move_is_refused(good):
    def cheap(d):
        # every reading after the first claims no energy: the moves are then too fast
        first = d["observations"][0]["budget_spent"]
        for o in d["observations"]:
            o["budget_spent"] = first
        d["metrics"]["budget_spent"] = first

    assert "beyond the speed limit" in broken(good, cheap)


# ------------------------------------------------------------------------ bounded record reads
def test_a_fifo_in_place_of_a_record_is_refused_without_hanging(tmp_path):
    path = tmp_path / "seed0.json"
    os.mkfifo(path)
    result: list[BaseException] = []

    def read():
        try:
            load_record_dict(path)
        except BaseException as exc:  # noqa: BLE001 - collected for the assertion
            result.append(exc)

    t = threading.Thread(target=read, daemon=True)
    t.start()
    t.join(10)
    assert not t.is_alive(), "reading a FIFO hung"
    assert isinstance(result[0], RecordError) and "not a regular file" in str(result[0])


def test_a_record_symlinked_to_dev_zero_is_refused(tmp_path):
    path = tmp_path / "seed0.json"
    path.symlink_to("/dev/zero")
    with pytest.raises(RecordError, match="not a regular file"):
        load_record_dict(path)


def test_a_record_over_the_size_limit_is_refused_unread(tmp_path, monkeypatch):
    import aippms_opt.record as record

    path = tmp_path / "seed0.json"
    path.write_text(" " * 2000)
    monkeypatch.setattr(record, "MAX_RECORD_BYTES", 1000)
    with pytest.raises(RecordError, match="2000 bytes, more than the 1000"):
        load_record_dict(path)


def test_deeply_nested_json_and_huge_integers_name_the_file(tmp_path):
    deep = tmp_path / "deep.json"
    deep.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(RecordError, match="deep.json nests its JSON too deeply"):
        load_record_dict(deep)
    huge = tmp_path / "huge.json"
    huge.write_text('{"method": "x", "case": {"seed": ' + "9" * 5000 + "}}")
    with pytest.raises(RecordError, match="huge.json holds a value no record has"):
        EpisodeRecord.load(huge)


# ------------------------------------------------------------------------------- damaged fields
def test_non_utf8_csv_is_one_clear_error(tmp_path):
    path = tmp_path / "map.csv"
    path.write_bytes(b"0.1,0.2\n0.3,\xff\xfe\n")
    with pytest.raises(ProblemError, match="not UTF-8 text"):
        load_field(path)


def test_a_csv_cell_over_the_reader_limit_is_one_clear_error(tmp_path):
    path = tmp_path / "map.csv"
    path.write_text("0.1,0.2\n0.3," + "1" * 140_000 + "\n")
    with pytest.raises(ProblemError, match="not a grid of numbers .*field larger than"):
        load_field(path)


@pytest.mark.parametrize("member", ["bounds", "source"])
def test_object_arrays_in_npz_bounds_or_source_are_one_clear_error(tmp_path, member):
    path = tmp_path / "map.npz"
    extra = {member: np.array([{"a": 1}, None], dtype=object)}
    np.savez(path, values=np.zeros((3, 3)), **extra)
    with pytest.raises(
        ProblemError, match=f"the array .{member}. of map.npz: it is an object array"
    ):
        load_field(path)


def test_an_npz_whose_members_claim_a_huge_size_is_refused_unread(tmp_path):
    # a zip bomb: 2 GiB of zeros compress to a few MB; the member header says so first
    path = tmp_path / "bomb.npz"
    header = np.lib.format.header_data_from_array_1_0(np.zeros((2, 2)))
    header["shape"] = (16384, 16384)
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        with zf.open("values.npy", "w", force_zip64=True) as fh:
            np.lib.format.write_array_header_1_0(fh, header)
            chunk = bytes(2**24)
            for _ in range(16384 * 16384 * 8 // len(chunk)):
                fh.write(chunk)
    assert path.stat().st_size < 8 * 2**20
    with pytest.raises(ProblemError, match="more than the 1073741824 a field may have"):
        load_field(path)


def test_an_npy_header_claiming_a_huge_array_is_refused(tmp_path):
    path = tmp_path / "big.npy"
    header = np.lib.format.header_data_from_array_1_0(np.zeros((2, 2)))
    header["shape"] = (10**6, 10**6)
    with path.open("wb") as fh:
        np.lib.format.write_array_header_1_0(fh, header)
        fh.write(bytes(64))
    with pytest.raises(ProblemError, match="a field may have"):
        load_field(path)


def test_a_fifo_or_device_in_place_of_a_field_is_refused(tmp_path):
    fifo = tmp_path / "map.npy"
    os.mkfifo(fifo)
    with pytest.raises(ProblemError, match="no field file"):
        load_field(fifo)
    dev = tmp_path / "zero.csv"
    dev.symlink_to("/dev/zero")
    with pytest.raises(ProblemError, match="no field file"):
        load_field(dev)


def test_a_multi_page_tiff_is_refused_unless_a_page_is_chosen(tmp_path):
    tifffile = pytest.importorskip("tifffile")
    path = tmp_path / "pages.tif"
    with tifffile.TiffWriter(path) as tw:
        tw.write(np.full((4, 5), 1.0, dtype=np.float32))
        tw.write(np.full((4, 5), 2.0, dtype=np.float32))
    with pytest.raises(ProblemError, match="holds 2 pages"):
        load_field(path)
    assert float(load_field(path, key="1").values.mean()) == 2.0
    assert float(load_field(path, key="0").values.mean()) == 1.0
    with pytest.raises(ProblemError, match="pages 0..1, got page 2"):
        load_field(path, key="2")


def test_a_corrupt_tiff_is_one_clear_error(tmp_path):
    pytest.importorskip("tifffile")
    path = tmp_path / "bad.tif"
    path.write_bytes(b"II*\x00" + bytes(range(7, 71)))
    with pytest.raises(ProblemError, match="cannot read bad.tif as a TIFF"):
        load_field(path)
