"""handtrack evaluate: exact metrics on hand-computed arrays, and the CLI on real HDF5 files."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from conftest import check_format, write_session
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from handtrack_cli.analysis import (
    curve_area,
    error_summary,
    evaluate,
    frames_per_second,
    jitter,
    keypoint_errors,
    match_frames,
    max_joint_error,
    mean_frame_error,
    status_counts,
    still_pairs,
    success_curve,
    tracked_mask,
)
from handtrack_cli.cli import cli, main
from handtrack_cli.io import PoseRow, PosesWriter, write_ground_truth

STAGES = ("load", "preprocess", "skin", "isolate", "kinematics", "render", "objective", "optimise", "total")


def base_keypoints(n: int) -> np.ndarray:
    """(n, 21, 3) metres: a fixed, distinct layout of 21 points around (0, 0, 0.5)."""
    k = np.arange(21, dtype=np.float64)
    one = np.stack([0.01 * np.cos(k), 0.01 * np.sin(k), 0.5 + 0.002 * k], axis=-1)
    return np.repeat(one[None], n, axis=0)


def write_poses(path: Path, frame_index, keypoints, status, totals=None, scores=None, config=None) -> Path:
    """A real poses.h5 written with io.PosesWriter; ``totals`` (N,) seconds per frame."""
    n = len(frame_index)
    totals = np.full(n, 0.5) if totals is None else np.asarray(totals)
    scores = np.linspace(0.1, 0.5, n) if scores is None else np.asarray(scores)
    attrs = {"config": json.dumps(config or {"pso": {"particles": 16, "generations": 16}}),
             "skin_model": "{}", "hand_model": "default", "session": "session"}
    with PosesWriter(path, STAGES, attrs) as w:
        for i in range(n):
            timing = {s: float(totals[i]) / 10 for s in STAGES[:-1]}
            timing["total"] = float(totals[i])
            pose = np.zeros(23, dtype=np.float32)
            pose[3] = 1.0
            w.append(PoseRow(int(frame_index[i]), pose, np.asarray(keypoints[i], dtype=np.float32), float(scores[i]),
                             np.array([0.1, 0.2, 0.0], dtype=np.float32), int(status[i]), timing))
    return path


# -- exact math -----------------------------------------------------------------------------------------------

def test_keypoint_errors_are_euclidean_millimetres():
    pred = np.zeros((1, 2, 3))
    truth = np.array([[[0.003, 0.004, 0.0], [np.nan, 0.0, 0.0]]])
    e = keypoint_errors(pred, truth)
    assert e.shape == (1, 2)
    assert e[0, 0] == pytest.approx(5.0, abs=1e-12)
    assert math.isnan(e[0, 1])


def test_error_summary_mean_median_fingertips_per_joint():
    errors = np.zeros((2, 21))
    errors[0] = np.arange(21)  # 0..20 mm
    errors[1] = 2 * np.arange(21)  # 0..40 mm
    errors[1, 0] = np.nan  # unknown wrist in frame 1
    s = error_summary(errors)
    valid = np.concatenate([np.arange(21), 2 * np.arange(1, 21)])
    assert s["mean_mm"] == pytest.approx(valid.mean())
    assert s["median_mm"] == pytest.approx(np.median(valid))
    tips = np.array([4, 8, 12, 16, 20, 8, 16, 24, 32, 40], dtype=float)
    assert s["fingertip_mean_mm"] == pytest.approx(tips.mean())  # 18.0
    assert s["fingertip_mean_mm"] == pytest.approx(18.0)
    assert s["fingertip_median_mm"] == pytest.approx(16.0)
    assert s["per_joint_mean_mm"][0] == 0.0  # only frame 0 knows the wrist
    assert s["per_joint_mean_mm"][4] == pytest.approx(6.0)  # (4 + 8) / 2
    assert s["per_joint_median_mm"][20] == pytest.approx(30.0)
    assert s["keypoints_evaluated"] == 41


def test_error_summary_of_nothing_is_none():
    s = error_summary(np.full((3, 21), np.nan))
    assert s["mean_mm"] is None and s["fingertip_median_mm"] is None
    assert np.isnan(s["per_joint_mean_mm"]).all() and np.isnan(s["per_joint_median_mm"]).all()
    assert error_summary(np.zeros((0, 21)))["mean_mm"] is None


def test_max_and_mean_frame_error_skip_unknown():
    errors = np.array([[1.0, 7.0, np.nan], [np.nan, np.nan, np.nan], [3.0, 2.0, 4.0]])
    np.testing.assert_array_equal(max_joint_error(errors), [7.0, np.nan, 4.0])
    np.testing.assert_allclose(mean_frame_error(errors), [4.0, np.nan, 3.0])


def test_success_curve_counts_frames_within_each_threshold():
    worst = np.array([5.0, 10.0, 30.0, np.nan])
    f = success_curve(worst, np.array([0, 4.9, 5, 10, 29, 30, 80.0]))
    np.testing.assert_allclose(f, [0, 0, 1 / 3, 2 / 3, 2 / 3, 1, 1])
    assert success_curve(np.array([np.nan]), np.array([0.0, 1.0])).tolist() == [0.0, 0.0]


def test_curve_area_is_normalised_trapezoid():
    assert curve_area(np.array([0.0, 1.0]), np.array([0.0, 10.0])) == pytest.approx(0.5)
    assert curve_area(np.ones(81)) == pytest.approx(1.0)
    # every frame at exactly 40 mm: the curve steps 0 -> 1 at 40 on a 1 mm grid
    f = success_curve(np.array([40.0]))
    assert curve_area(f) == pytest.approx(40.5 / 80)


def test_still_pairs_and_jitter():
    truth = base_keypoints(5)
    truth[3] += 0.01  # ground truth moves 10 mm between frames 2 and 3 (also 3 -> 4)
    truth[4] = truth[3]
    truth[1, :, :] = np.nan  # frame 1 unknown
    frames = np.array([0, 1, 2, 3, 5])  # 3 -> 5 is not consecutive
    pairs = still_pairs(frames, truth, still_mm=1.0)
    np.testing.assert_array_equal(pairs, [False, False, False, False])
    truth[1] = truth[0]
    frames = np.array([0, 1, 2, 3, 4])
    np.testing.assert_array_equal(still_pairs(frames, truth, 1.0), [True, True, False, True])
    pred = base_keypoints(5)
    pred[1, :, 0] += 0.003  # 3 mm shake on frame 1: pairs (0,1) and (1,2) each move 3 mm
    pred[4, :, 1] += 0.001  # 1 mm on pair (3,4)
    assert jitter(pred, np.array([True, True, False, True])) == pytest.approx((3 + 3 + 1) / 3)
    assert jitter(pred, np.zeros(4, dtype=bool)) is None


def test_match_frames_by_frame_index():
    pr, tr = match_frames(np.array([2, 3, 5, 7]), np.array([7, 0, 1, 2, 3, 4, 5]))
    np.testing.assert_array_equal(pr, [0, 1, 2, 3])
    np.testing.assert_array_equal(tr, [3, 4, 6, 0])


def test_status_and_fps():
    status = np.array([0, 0, 1, 2, 3], dtype=np.uint8)
    np.testing.assert_array_equal(tracked_mask(status), [True, True, False, True, False])
    assert status_counts(status) == {"tracked": 2, "no hand": 1, "re-initialised": 1, "bad frame": 1}
    assert frames_per_second({"total": np.array([0.5, 0.5, 1.0]), "load": np.array([9.0, 9, 9])}) == 1.5
    assert frames_per_second({"a": np.array([0.25, 0.25]), "b": np.array([0.25, 0.25])}) == 2.0
    assert frames_per_second({}) is None
    assert frames_per_second({"total": np.zeros(3)}) is None


def test_evaluate_counts_only_tracked_rows_and_skips_nan():
    truth = base_keypoints(4)
    pred = truth.copy()
    pred[0, :, 0] += 0.010  # 10 mm everywhere
    pred[1, :, 2] += 0.020  # 20 mm everywhere, but status "no hand": ignored
    pred[2, 4, 1] += 0.030  # thumb tip off by 30 mm
    truth[3] = np.nan  # frame 3 unknown
    ev = evaluate(np.arange(4), pred, np.array([0, 1, 2, 0]), np.arange(4), truth,
                  {"total": np.array([1.0, 1.0, 1.0, 1.0])})
    assert (ev.matched, ev.tracked, ev.not_tracked, ev.evaluated) == (4, 3, 1, 2)
    assert ev.mean_mm == pytest.approx((21 * 10 + 30) / 42)
    assert ev.median_mm == pytest.approx(10.0)  # sorted: 20 zeros, 21 tens, one 30; 21st and 22nd are 10
    assert ev.fingertip_mean_mm == pytest.approx((50 + 30) / 10)
    assert ev.per_joint_mean_mm["thumb_tip"] == pytest.approx(20.0)
    assert ev.per_joint_mean_mm["wrist"] == pytest.approx(5.0)
    # frame errors 10 and 30 mm up to rounding: test thresholds away from them
    assert ev.success[ev.thresholds_mm.index(9.0)] == 0.0
    assert ev.success[ev.thresholds_mm.index(11.0)] == pytest.approx(0.5)
    assert ev.success[ev.thresholds_mm.index(29.0)] == pytest.approx(0.5)
    assert ev.success[ev.thresholds_mm.index(31.0)] == pytest.approx(1.0)
    assert ev.fps == pytest.approx(1.0)
    assert ev.still_pairs == 0  # (0,1): frame 1 not tracked; (1,2) likewise; (2,3): frame 3 unknown
    np.testing.assert_array_equal(ev.frame_index, [0, 2])
    np.testing.assert_allclose(ev.frame_max_mm, [10.0, 30.0])


@settings(max_examples=60, deadline=None)
@given(st.lists(st.one_of(st.floats(0, 200), st.just(float("nan"))), min_size=0, max_size=30))
def test_success_curve_properties(values):
    worst = np.array(values, dtype=np.float64)
    f = success_curve(worst)
    assert f.shape == (81,)
    assert np.all((f >= 0) & (f <= 1))
    assert np.all(np.diff(f) >= 0)
    known = worst[np.isfinite(worst)]
    if known.size and known.max() <= 80:
        assert f[-1] == 1.0
    assert 0.0 <= curve_area(f) <= 1.0


# -- the CLI on real files ------------------------------------------------------------------------------------

@pytest.fixture
def tracked_files(tmp_path):
    """A session with ground truth for frames 0..5 and a poses.h5 for frames 0..5, errors known exactly."""
    session = write_session(tmp_path / "session", frames=6, width=32, height=24)
    truth = base_keypoints(6)
    truth[5, :10] = np.nan  # partially unknown
    write_ground_truth(session / "ground_truth.h5", np.arange(6), truth, source="test")
    pred = truth.copy()
    pred[5, :10] = base_keypoints(1)[0, :10]
    pred[0, :, 0] += 0.004  # 4 mm
    pred[1, :, 0] += 0.005  # 5 mm; frame 0 -> 1 is still ground truth: jitter 1 mm
    pred[2, :, 0] += 0.050  # 50 mm but not tracked
    status = np.array([0, 0, 1, 0, 0, 2])
    poses = write_poses(tmp_path / "poses.h5", np.arange(6), pred, status, totals=[0.25] * 6)
    check_format("poses", poses)
    check_format("truth", session / "ground_truth.h5")
    check_format("session", session)
    return poses, session


def test_cli_json_against_session_and_file(tracked_files, tmp_path):
    poses, session = tracked_files
    plot = tmp_path / "curve.png"
    r = CliRunner().invoke(cli, ["evaluate", str(poses), str(session), "--json", "--plot", str(plot)])
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)
    assert d["ground_truth"] == str(session / "ground_truth.h5")
    assert (d["rows"], d["matched"], d["tracked"], d["not_tracked"], d["evaluated"]) == (6, 6, 5, 1, 5)
    # 21 x 4 mm + 21 x 5 mm + 21 x 0 + 21 x 0 + 11 x 0 over 95 keypoints
    assert d["mean_mm"] == pytest.approx((84 + 105) / 95, abs=1e-3)
    assert d["median_mm"] == pytest.approx(0.0, abs=1e-3)
    assert d["per_joint_mean_mm"]["wrist"] == pytest.approx(9 / 4, abs=1e-3)  # frame 5 wrist unknown
    assert d["fps"] == pytest.approx(4.0)
    # frames' largest errors 4, 5, 0, 0, 0 mm (up to float32 rounding)
    assert d["success"][3] == pytest.approx(0.6) and d["success"][6] == 1.0
    assert d["still_pairs"] == 3  # (0,1), (3,4), (4,5); pairs touching frame 2 are not tracked
    assert d["jitter_mm"] == pytest.approx(1.0 / 3, abs=1e-3)
    assert len(d["thresholds_mm"]) == 81 and d["thresholds_mm"][-1] == 80.0
    img = cv2.imread(str(plot))
    assert img is not None and img.shape[0] > 100 and img.std() > 0
    r2 = CliRunner().invoke(cli, ["evaluate", str(poses), str(session / "ground_truth.h5"), "--json"])
    assert r2.exit_code == 0
    assert json.loads(r2.stdout)["mean_mm"] == d["mean_mm"]


def test_cli_text_output(tracked_files):
    poses, session = tracked_files
    r = CliRunner().invoke(cli, ["evaluate", str(poses), str(session)])
    assert r.exit_code == 0, r.output
    assert "1 not tracked" in r.output and "fps" in r.output and "thumb_tip" in r.output


def test_cli_errors_are_one_line(tracked_files, tmp_path, capsys):
    poses, session = tracked_files
    bare = write_session(tmp_path / "bare", frames=1, width=8, height=8)
    garbage = tmp_path / "garbage.h5"
    garbage.write_bytes(b"not hdf5 at all")
    other = tmp_path / "other_truth.h5"
    write_ground_truth(other, np.arange(100, 103), base_keypoints(3))
    cases = [
        ([str(tmp_path / "missing.h5"), str(session)], "missing.h5: no such file"),
        ([str(poses), str(bare)], "session has no ground_truth.h5"),
        ([str(garbage), str(session)], "garbage.h5: not a readable HDF5 file"),
        ([str(poses), str(garbage)], "garbage.h5: not a readable HDF5 file"),
        ([str(poses), str(other)], "none of its 3 frames"),
        ([str(poses), str(session), "--plot", str(tmp_path / "nodir" / "x.png")], "no such directory"),
        ([str(poses), str(session), "--still-mm", "0"], "--still-mm must be > 0"),
    ]
    for args, message in cases:
        assert main(["evaluate", *args]) == 2, args
        err = capsys.readouterr().err.strip()
        assert message in err and len(err.splitlines()) == 1, err


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.binary(min_size=0, max_size=2048))
def test_cli_untrusted_truth_file_never_crashes(tmp_path_factory, data):
    d = tmp_path_factory.mktemp("fuzz")
    truth = d / "ground_truth.h5"
    truth.write_bytes(data)
    poses = write_poses(d / "poses.h5", np.arange(2), base_keypoints(2), [0, 0])
    assert main(["-q", "evaluate", str(poses), str(truth), "--json"]) == 2
