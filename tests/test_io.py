"""poses.h5 and ground_truth.h5: contract, flush per row, resume, untrusted input."""

from __future__ import annotations

import subprocess
import sys

import h5py
import numpy as np
import pytest
from conftest import check_format
from hypothesis import given, settings
from hypothesis import strategies as st

from handtrack_cli.errors import FormatError
from handtrack_cli.io import (
    PoseRow,
    PosesWriter,
    read_ground_truth,
    read_poses,
    write_ground_truth,
)

ATTRS = {"config": "{}", "skin_model": "{}", "hand_model": "{}", "session": "s"}
STAGES = ("load", "render")


def row(i, swarm=False):
    pose = np.zeros(23, np.float32)
    pose[3] = 1.0
    pose[6] = 0.5 + i
    return PoseRow(frame_index=i, pose=pose, keypoints=np.full((21, 3), i, np.float32), score=0.1 * i,
                   energy=np.array([i, 0.5, 0], np.float32), status=0, timing={"load": 0.01, "render": 0.02 * i},
                   swarm_hypotheses=np.tile(pose, (4, 1)) if swarm else None,
                   swarm_scores=np.arange(4, dtype=np.float32) if swarm else None)


def test_rows_round_trip_and_pass_the_contract(tmp_path):
    p = tmp_path / "poses.h5"
    with PosesWriter(p, STAGES, ATTRS) as w:
        for i in (0, 2, 5):
            w.append(row(i))
    check_format("poses", p)
    got = read_poses(p)
    assert list(got.frame_index) == [0, 2, 5]
    assert got.poses[2, 6] == pytest.approx(5.5)
    assert got.timing["render"][1] == pytest.approx(0.04)
    assert got.swarm_hypotheses is None


def test_file_is_readable_while_open(tmp_path):
    p = tmp_path / "poses.h5"
    w = PosesWriter(p, STAGES, ATTRS)
    w.append(row(0))
    w.append(row(1))
    assert len(read_poses(p)) == 2  # another reader sees every flushed row
    w.close()


def test_resume_appends_after_the_last_row(tmp_path):
    p = tmp_path / "poses.h5"
    with PosesWriter(p, STAGES, ATTRS) as w:
        w.append(row(0))
    with PosesWriter(p, STAGES, ATTRS, resume=True) as w:
        assert w.done == {0} and w.last_frame == 0
        w.append(row(1))
        with pytest.raises(ValueError):
            w.append(row(1))
    assert list(read_poses(p).frame_index) == [0, 1]


def test_resume_can_keep_only_the_first_rows(tmp_path):
    """keep_rows drops the rows after the first n from every dataset; the next row follows them."""
    p = tmp_path / "poses.h5"
    with PosesWriter(p, STAGES, ATTRS, swarm_particles=4) as w:
        for i in range(5):
            w.append(row(i, swarm=True))
    with PosesWriter(p, STAGES, ATTRS, resume=True, keep_rows=2) as w:
        assert w.done == {0, 1} and w.last_frame == 1 and len(w) == 2
        w.append(row(2, swarm=True))
    check_format("poses", p)
    got = read_poses(p)
    assert list(got.frame_index) == [0, 1, 2] and got.swarm_scores.shape == (3, 4)
    assert got.head(2).timing["render"].tolist() == got.timing["render"][:2].tolist()


def test_resume_refuses_another_session(tmp_path):
    p = tmp_path / "poses.h5"
    with PosesWriter(p, STAGES, ATTRS) as w:
        w.append(row(0))
    with pytest.raises(FormatError, match="cannot resume"):
        PosesWriter(p, STAGES, {**ATTRS, "session": "other"}, resume=True)


def test_resume_takes_another_spelling_of_the_same_session_folder(tmp_path, monkeypatch):
    (tmp_path / "s60").mkdir()
    monkeypatch.chdir(tmp_path)
    p = tmp_path / "poses.h5"
    with PosesWriter(p, STAGES, {**ATTRS, "session": "s60"}) as w:
        w.append(row(0))
    for spelling in ("./s60/", str(tmp_path / "s60")):
        with PosesWriter(p, STAGES, {**ATTRS, "session": spelling}, resume=True) as w:
            assert w.done == {0}


def test_a_writer_killed_before_its_first_row_leaves_a_file_resume_opens(tmp_path):
    import subprocess
    import sys
    p = tmp_path / "poses.h5"
    code = ("import os; from handtrack_cli.io import PosesWriter; "
            f"w = PosesWriter({str(p)!r}, {STAGES!r}, {ATTRS!r}); os._exit(9)")
    assert subprocess.run([sys.executable, "-c", code]).returncode == 9
    with PosesWriter(p, STAGES, ATTRS, resume=True) as w:
        assert w.done == set()


def test_a_folder_given_as_an_hdf5_file_is_a_one_line_error(tmp_path):
    with pytest.raises(FormatError, match="is a folder") as e:
        read_poses(tmp_path)
    assert "\n" not in str(e.value)


def test_landmark_datasets_round_trip_and_resume(tmp_path):
    """landmarks/uv and landmarks/presence hold each row's landmarks (NaN where none), pass the contract and
    are carried on by a resumed writer."""
    p = tmp_path / "poses.h5"
    uv = np.arange(42, dtype=np.float32).reshape(21, 2)
    with PosesWriter(p, STAGES, ATTRS, landmarks=True) as w:
        w.append(PoseRow(**{**vars(row(0)), "landmarks_uv": uv, "landmarks_presence": 0.9}))
        w.append(row(1))  # the network did not run
    with PosesWriter(p, STAGES, ATTRS, resume=True) as w:
        w.append(PoseRow(**{**vars(row(2)), "landmarks_uv": uv + 1, "landmarks_presence": 0.5}))
    check_format("poses", p)
    got = read_poses(p)
    assert np.array_equal(got.landmarks_uv[0], uv) and np.isnan(got.landmarks_uv[1]).all()
    assert np.array_equal(got.landmarks_uv[2], uv + 1)
    assert np.allclose(got.landmarks_presence, [0.9, np.nan, 0.5], equal_nan=True)
    assert got.head(1).landmarks_uv.shape == (1, 21, 2)



def test_skin_datasets_round_trip_and_resume(tmp_path):
    """skin/updates, skin/uv_mean and skin/uv_second_moment hold the adapted skin colour after each row (0 and
    NaN before the first adaptation), in float64 to the bit, pass the contract and are carried on by a
    resumed writer."""
    p = tmp_path / "poses.h5"
    mean, second = np.array([107.38332563, 131.09716974]), np.array([[11533.7015, 14077.5708], [14077.5708, 17186.97]])
    with PosesWriter(p, STAGES, ATTRS, skin=True) as w:
        w.append(row(0))  # not adapted yet
        w.append(PoseRow(**{**vars(row(1)), "skin_updates": 1, "skin_uv_mean": mean, "skin_uv_second_moment": second}))
    with PosesWriter(p, STAGES, ATTRS, resume=True) as w:
        w.append(PoseRow(**{**vars(row(2)), "skin_updates": 2, "skin_uv_mean": mean + 1,
                            "skin_uv_second_moment": second}))
    check_format("poses", p)
    got = read_poses(p)
    assert list(got.skin_updates) == [0, 1, 2] and np.isnan(got.skin_uv_mean[0]).all()
    assert np.array_equal(got.skin_uv_mean[1], mean) and np.array_equal(got.skin_uv_mean[2], mean + 1)
    assert np.array_equal(got.skin_uv_second_moment[1:], [second, second])
    assert got.head(2).skin_uv_second_moment.shape == (2, 2, 2)
    assert got.skin_updates.dtype == np.int32 and got.skin_uv_mean.dtype == np.float64

def test_a_file_without_landmark_datasets_reads_none(tmp_path):
    p = tmp_path / "poses.h5"
    with PosesWriter(p, STAGES, ATTRS) as w:
        w.append(row(0))
    assert read_poses(p).landmarks_uv is None and read_poses(p).landmarks_presence is None
    assert read_poses(p).skin_updates is None and read_poses(p).skin_uv_mean is None


def test_swarm_datasets(tmp_path):
    p = tmp_path / "poses.h5"
    with PosesWriter(p, STAGES, ATTRS, swarm_particles=4) as w:
        w.append(row(0, swarm=True))
        w.append(row(1, swarm=True))
    got = read_poses(p)
    assert got.swarm_hypotheses.shape == (2, 4, 23) and list(got.swarm_scores[1]) == [0, 1, 2, 3]
    check_format("poses", p)


def test_ground_truth_round_trip(tmp_path):
    p = tmp_path / "gt.h5"
    kp = np.random.default_rng(0).normal(size=(3, 21, 3)) * 0.05 + [0.0, 0.0, 0.6]
    kp[1, 4] = np.nan
    write_ground_truth(p, [0, 1, 2], kp, poses=np.zeros((3, 23)), source="test")
    check_format("truth", p)
    gt = read_ground_truth(p)
    assert np.allclose(gt.keypoints, kp.astype(np.float32), equal_nan=True) and gt.source == "test"


@pytest.mark.parametrize("case, message", [
    ("millimetres", "must lie in (0, 10] m, found 600 (millimetres? keypoints are in metres)"),
    ("zeros", "(0 for an unknown joint? write NaN)"),
    ("repeated frame", "frame_index must be strictly increasing (row 2: 1 after 1)"),
])
def test_ground_truth_in_other_units_or_with_a_frame_twice_is_refused(tmp_path, case, message):
    """Both the reader and the check refuse ground truth a comparison would misread."""
    p = tmp_path / "gt.h5"
    kp = np.full((3, 21, 3), 0.6)
    idx = [0, 1, 1] if case == "repeated frame" else [0, 1, 2]
    kp[1] = 600.0 if case == "millimetres" else 0.0 if case == "zeros" else 0.6
    write_ground_truth(p, idx, kp, source="test")
    with pytest.raises(FormatError) as e:
        read_ground_truth(p)
    assert message in str(e.value)
    from handtrack_cli.io.check import check_truth
    assert any(message in line for line in check_truth(p))


def test_wrong_files_are_format_errors(tmp_path):
    p = tmp_path / "x.h5"
    with pytest.raises(FormatError, match="no such file"):
        read_poses(p)
    p.write_bytes(b"hello")
    with pytest.raises(FormatError, match="not a readable HDF5"):
        read_poses(p)
    with h5py.File(p, "w") as f:
        f.attrs["format"] = "handtrack-poses"
        f.attrs["version"] = 1
    with pytest.raises(FormatError, match="missing dataset 'frame_index'"):
        read_poses(p)
    write_ground_truth(p, [0], np.full((1, 21, 3), 0.5))
    with pytest.raises(FormatError, match="want 'handtrack-poses'"):
        read_poses(p)


def _written(tmp_path, rows=3):
    p = tmp_path / "poses.h5"
    with PosesWriter(p, STAGES, ATTRS) as w:
        for i in range(rows):
            w.append(row(i))
    return p


@pytest.mark.parametrize("version", ["1", 1.5, True])
def test_a_version_that_is_not_the_integer_1_is_refused(tmp_path, version):
    p = _written(tmp_path)
    with h5py.File(p, "a") as f:
        f.attrs["version"] = version
    with pytest.raises(FormatError, match="unsupported version"):
        read_poses(p)


def test_a_status_outside_0_to_3_is_refused_not_cast(tmp_path):
    """A uint16 status of 256 would become 0, 'tracked', in the cast to uint8."""
    p = _written(tmp_path)
    with h5py.File(p, "a") as f:
        del f["status"]
        f["status"] = np.array([0, 256, 1], np.uint16)
    with pytest.raises(FormatError, match="status holds values outside 0-3"):
        read_poses(p)
    with h5py.File(p, "a") as f:
        del f["status"]
        f["status"] = np.array([0, 2, 1], np.uint16)
    assert read_poses(p).status.tolist() == [0, 2, 1]


def test_corrupt_hdf5_metadata_is_a_format_error_naming_the_file(tmp_path):
    """Bytes overwritten in a file's metadata (HDF5 raises KeyError, OSError or RuntimeError there) give one
    FormatError; each read runs in a process of its own (a badly broken file can hang HDF5 itself)."""
    good = _written(tmp_path)
    raw = good.read_bytes()
    code = ("import sys\nfrom handtrack_cli.errors import FormatError\nfrom handtrack_cli.io.poses import read_poses\n"
            "try:\n    read_poses(sys.argv[1]); print('read')\nexcept FormatError as e:\n    print('FormatError', e)\n")
    seen = []
    for start in range(1024, 6144, 512):
        p = tmp_path / f"corrupt{start}.h5"
        p.write_bytes(raw[:start] + b"\xff" * 64 + raw[start + 64:])
        try:
            r = subprocess.run([sys.executable, "-c", code, str(p)], capture_output=True, text=True, timeout=60)
        except subprocess.TimeoutExpired:
            continue
        assert r.returncode == 0 and r.stderr == "", r.stderr  # no other exception
        seen.append(r.stdout.strip())
        if seen[-1].startswith("FormatError"):
            assert str(p) in seen[-1] and "\n" not in seen[-1]
    assert any(line.startswith("FormatError") and "unreadable HDF5 data" in line for line in seen), seen


def test_a_writer_stops_before_a_row_the_disk_has_no_room_for_with_the_rows_before_it_readable(tmp_path, monkeypatch):
    """Below MIN_FREE_BYTES free (here: more than the disk has), the next row is a one-line error and not
    begun (HDF5 cut off by a full disk can lose the whole file); the file reads with its rows."""
    import handtrack_cli.io.poses as poses_module
    from handtrack_cli.errors import HandtrackError

    p = tmp_path / "poses.h5"
    w = PosesWriter(p, STAGES, ATTRS)
    w.append(row(0))
    w.append(row(1))
    monkeypatch.setattr(poses_module, "MIN_FREE_BYTES", 2 ** 62)
    with pytest.raises(HandtrackError, match="left on its disk: stopped before row 2") as e:
        w.append(row(2))
    w.close()
    assert "\n" not in str(e.value) and str(p) in str(e.value)
    assert list(read_poses(p).frame_index) == [0, 1]
    with pytest.raises(HandtrackError, match="stopped before writing"):
        PosesWriter(tmp_path / "new.h5", STAGES, ATTRS)
    assert not (tmp_path / "new.h5").exists()


def test_rows_out_of_frame_order_are_refused(tmp_path):
    p = _written(tmp_path)
    with h5py.File(p, "a") as f:
        f["frame_index"][:] = [0, 2, 2]
    with pytest.raises(FormatError, match=r"frame_index must increase strictly \(row 2: 2 after 2\)"):
        read_poses(p)


@pytest.mark.parametrize("group", ["swarm", "landmarks", "skin"])
def test_a_reserved_group_without_all_its_datasets_is_refused(tmp_path, group):
    """The optional groups are all of their datasets or absent: a half one is refused, as check refuses it."""
    p = _written(tmp_path)
    with h5py.File(p, "a") as f:
        f.create_dataset(f"{group}/other", data=np.zeros(3, np.float32))
    with pytest.raises(FormatError, match=f"group {group}/ lacks dataset {group}/"):
        read_poses(p)


def test_a_timing_dataset_shorter_than_frame_index_is_refused(tmp_path):
    p = _written(tmp_path)
    with h5py.File(p, "a") as f:
        f["timing/render"].resize((2,))
    with pytest.raises(FormatError, match="timing/render has 2 rows, frame_index 3"):
        read_poses(p)


@settings(max_examples=50, deadline=None)
@given(data=st.binary(min_size=0, max_size=4096), cut=st.integers(0, 20000))
def test_readers_reject_garbage_and_truncation(tmp_path_factory, data, cut):
    d = tmp_path_factory.mktemp("h5")
    good = d / "good.h5"
    with PosesWriter(good, STAGES, ATTRS) as w:
        w.append(row(0))
    raw = good.read_bytes()
    for blob in (data, raw[:cut] + data):
        p = d / "bad.h5"
        p.write_bytes(blob)
        for reader in (read_poses, read_ground_truth):
            try:
                reader(p)
            except FormatError:
                pass


@settings(max_examples=30, deadline=None)
@given(n=st.integers(0, 4), tail=st.sampled_from([(23,), (22,), (23, 1)]),
       fmt=st.sampled_from(["handtrack-poses", "x"]), version=st.integers(0, 2))
def test_reader_validates_shapes_and_attributes(tmp_path_factory, n, tail, fmt, version):
    p = tmp_path_factory.mktemp("h5") / "p.h5"
    with h5py.File(p, "w") as f:
        f.attrs["format"] = fmt
        f.attrs["version"] = version
        f["frame_index"] = np.arange(n, dtype=np.int32)
        f["poses"] = np.zeros((n, *tail), np.float32)
        f["keypoints"] = np.zeros((n, 21, 3), np.float32)
        f["score"] = np.zeros(n, np.float32)
        f["energy"] = np.zeros((n, 3), np.float32)
        f["status"] = np.zeros(n, np.uint8)
    ok = fmt == "handtrack-poses" and version == 1 and tail == (23,)
    if ok:
        assert len(read_poses(p)) == n
    else:
        with pytest.raises(FormatError):
            read_poses(p)


def test_a_row_cut_short_by_a_killed_writer_is_dropped_and_resume_repairs_the_file(tmp_path):
    p = tmp_path / "poses.h5"
    with PosesWriter(p, STAGES, ATTRS) as w:
        w.append(row(0))
        w.append(row(1))
    with h5py.File(p, "a", locking=False) as f:  # what a SIGKILL between two datasets of row 1 leaves
        f["frame_index"].resize(1, axis=0)
    assert list(read_poses(p).frame_index) == [0] and len(read_poses(p).poses) == 1
    with PosesWriter(p, STAGES, ATTRS, resume=True) as w:
        assert w.last_frame == 0
        w.append(row(1))
    check_format("poses", p)
    assert list(read_poses(p).frame_index) == [0, 1]
