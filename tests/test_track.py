"""``handtrack track`` end to end on real synthetic sessions (issue 7).

The sessions are made by the real ``handtrack synth`` (6 frames of a waving
hand, 320x240, Kinect noise); every poses.h5 the CLI writes goes through
``handtrack check poses`` (and ../shared's checker where it exists).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import REPO, check_format

from handtrack_cli.cli import main
from handtrack_cli.config import Config
from handtrack_cli.errors import FormatError
from handtrack_cli.io import PosesWriter, read_ground_truth, read_poses
from handtrack_cli.track import STAGES, Objective

FRAMES = 6
ROW_DATASETS = ("frame_index", "poses", "keypoints", "score", "energy", "status")


@pytest.fixture(scope="module")
def session(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("track") / "wave"
    assert main(["-q", "synth", str(out), "--motion", "wave", "--frames", str(FRAMES), "--seed", "1",
                 "--size", "320x240"]) == 0
    return out


@pytest.fixture(scope="module")
def full(session) -> Path:
    """An uninterrupted run over the whole session, one render process."""
    out = session.parent / "full.h5"
    assert main(["-q", "track", str(session), "-o", str(out), "--workers", "1"]) == 0
    return out


@pytest.fixture(scope="module")
def short_window(session) -> Path:
    """A configuration whose backward pass covers 2 frames (the default's 35 would hold back all 6 rows)."""
    path = session.parent / "window2.toml"
    path.write_text("[tracking]\nbackward_frames = 2\n")
    return path


@pytest.fixture(scope="module")
def full_window2(session, short_window) -> Path:
    """An uninterrupted run with :func:`short_window`: rows 0-1 tracked again backwards from frame 2."""
    out = session.parent / "full_window2.h5"
    assert main(["-q", "track", str(session), "-o", str(out), "--workers", "1", "--config", str(short_window)]) == 0
    return out


def cli_subprocess(*args, **kw):
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return [sys.executable, "-m", "handtrack_cli.cli", "-q", *map(str, args)], dict(cwd=REPO, env=env, **kw)


def assert_same_rows(a, b, rows=None):
    """Every row dataset equal bit for bit (NaN = NaN), the stored landmarks and adapted skin colour too; timings
    exist for the same stages and rows."""
    rows = slice(None) if rows is None else rows
    for name in ROW_DATASETS + ("landmarks_uv", "landmarks_presence", "skin_updates", "skin_uv_mean",
                                "skin_uv_second_moment"):
        x, y = getattr(a, name)[rows], getattr(b, name)
        assert x.dtype == y.dtype and np.array_equal(x, y, equal_nan=True), name
    assert sorted(a.timing) == sorted(b.timing) == sorted(STAGES)
    assert all(len(b.timing[s]) == len(b) for s in STAGES)


def one_line_error(capsys, *words):
    err = capsys.readouterr().err.strip()
    assert err.startswith("handtrack: error: ") and "\n" not in err and "Traceback" not in err, err
    for w in words:
        assert w in err, err
    return err


# --- end to end -------------------------------------------------------------------------------------

def test_a_synthetic_sequence_is_tracked_with_a_bounded_error(session, full):
    check_format("poses", full)
    p, truth = read_poses(full), read_ground_truth(session / "ground_truth.h5")
    assert p.frame_index.tolist() == list(range(FRAMES))
    assert p.status.tolist() == [2] + [0] * (FRAMES - 1)  # placed at the blob, then tracked
    error_mm = 1000 * np.linalg.norm(p.keypoints - truth.keypoints[p.frame_index], axis=2)  # (N, 21)
    # measured on this session: 4.8-5.6 mm mean, < 8.1 mm worst keypoint
    assert error_mm.mean(axis=1).max() < 12.0, error_mm.mean(axis=1)
    assert error_mm.max() < 25.0
    assert np.all(np.isfinite(p.poses)) and np.allclose(np.linalg.norm(p.poses[:, :4], axis=1), 1, atol=1e-6)
    # the stored score is F (eq. 3.33) of the stored energies
    assert p.score == pytest.approx(Objective().score(p.energy.astype(np.float64)), rel=1e-5)
    assert np.all(p.score < 0.5) and np.all(p.energy[:, 2] >= 0)
    cfg = json.loads(p.attrs["config"])
    assert cfg == Config().override({"tracking.workers": 1}).to_dict()
    assert p.attrs["session"] == str(session) and json.loads(p.attrs["hand_model"])
    assert all(np.all(p.timing[s] >= 0) for s in STAGES) and np.all(p.timing["render"] > 0)
    # each row's stage times are its own frame's: the forward search's stages lie inside its total
    forward = p.timing["total"] - p.timing["backward"]
    assert np.all(p.timing["render"] + p.timing["objective"] + p.timing["optimise"] <= forward)


def test_the_landmark_networks_answer_is_stored_beside_each_row(session, full):
    """poses.h5 holds the landmarks the network found on every frame, near the tracked keypoints' projection."""
    from handtrack_cli.io import Session

    p, min_presence = read_poses(full), Config().landmarks.min_presence
    assert p.landmarks_uv.shape == (FRAMES, 21, 2) and p.landmarks_presence.shape == (FRAMES,)
    assert np.all(p.landmarks_presence >= min_presence)
    offset_px = np.linalg.norm(Session(session).intrinsics.project(p.keypoints) - p.landmarks_uv, axis=2)
    assert np.median(offset_px) < 6.0, np.median(offset_px, axis=1)


def test_stdout_output_is_a_valid_hdf5_file(session, full_window2, short_window, tmp_path):
    cmd, kw = cli_subprocess("track", session, "--workers", "1", "--end", 3, "--config", short_window)
    r = subprocess.run(cmd, capture_output=True, timeout=120, **kw)
    assert r.returncode == 0, r.stderr.decode()
    assert r.stdout[:8] == b"\x89HDF\r\n\x1a\n"
    out = tmp_path / "stdout.h5"
    out.write_bytes(r.stdout)
    check_format("poses", out)
    p = read_poses(out)
    assert len(p) == 3
    # the same seed gives the same rows (rows 0-1 were tracked again backwards from frame 2 in both)
    assert_same_rows(read_poses(full_window2), p, slice(0, 3))


def test_two_render_workers_give_the_rows_of_one(session, full_window2, short_window, tmp_path):
    """--workers 2 splits each generation between two GL contexts whose tile atlases differ in
    layout (rounding of the rendered depth), so rows agree closely, not bit for bit."""
    out = tmp_path / "w2.h5"
    assert main(["-q", "track", str(session), "-o", str(out), "--workers", "2", "--end", "3",
                 "--config", str(short_window)]) == 0
    check_format("poses", out)
    a, b = read_poses(full_window2), read_poses(out)
    assert b.frame_index.tolist() == [0, 1, 2] and b.status.tolist() == a.status[:3].tolist()
    assert np.abs(b.keypoints - a.keypoints[:3]).max() < 0.005
    assert b.score == pytest.approx(a.score[:3], abs=0.01)


def test_reading_ahead_changes_no_row(session, tmp_path):
    """Without the look-ahead, tracking.prefetch off (every frame read in turn, in one thread) gives the rows
    of a run that reads the next frame in a second thread."""
    rows = []
    for prefetch in ("true", "false"):
        config, out = tmp_path / f"prefetch-{prefetch}.toml", tmp_path / f"prefetch-{prefetch}.h5"
        config.write_text(f"[tracking]\nlookahead = false\nprefetch = {prefetch}\n")
        assert main(["-q", "track", str(session), "-o", str(out), "--workers", "1", "--config", str(config)]) == 0
        rows.append(read_poses(out))
    assert_same_rows(*rows)


def test_save_swarm_stores_the_last_generation_best_first(session, full_window2, short_window, tmp_path):
    out = tmp_path / "swarm.h5"
    assert main(["-q", "track", str(session), "-o", str(out), "--workers", "1", "--end", "3", "--save-swarm",
                 "--config", str(short_window)]) == 0
    check_format("poses", out)
    p = read_poses(out)
    particles = Config().pso.particles
    assert p.swarm_hypotheses.shape == (3, particles, 23) and p.swarm_scores.shape == (3, particles)
    assert (np.diff(p.swarm_scores, axis=1) >= 0).all()  # frame 0's initialisation swarm cut to p, best first
    assert_same_rows(read_poses(full_window2), p, slice(0, 3))  # storing the swarm changes no row


# --- interrupt and resume -----------------------------------------------------------------------------

def _interrupt_after_first_rows(cmd, kw, out: Path, signum=signal.SIGINT, group: bool = False) -> tuple[int, str]:
    """Run ``cmd``, send ``signum`` once ``out`` has a row (``group``: to its whole process group, as a
    terminal's Ctrl-C does); the return code and stderr."""
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=group, **kw)
    try:
        deadline = time.monotonic() + 120
        rows = 0
        while rows < 1 and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.05)
            try:
                rows = len(read_poses(out))
            except (FormatError, OSError):
                rows = 0  # not created yet, or caught between two writes
        if group:
            os.killpg(proc.pid, signum)
        else:
            proc.send_signal(signum)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    return proc.returncode, err.decode().strip()


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_interrupt_then_resume_gives_the_rows_of_an_uninterrupted_run(session, full_window2, short_window, tmp_path,
                                                                      signum):
    """Ctrl-C, or SIGTERM (a cluster's time limit), keeps the rows written; --resume completes them."""
    full = full_window2
    out = tmp_path / "part.h5"
    cmd, kw = cli_subprocess("track", session, "-o", out, "--workers", "1", "--config", short_window)
    for _ in range(3):  # the run may finish its last frames before the signal lands: then interrupt it again
        out.unlink(missing_ok=True)
        returncode, err = _interrupt_after_first_rows(cmd, kw, out, signum)
        if not (returncode == 0 and len(read_poses(out)) == FRAMES):
            break
    assert returncode == 130, err
    assert "\n" not in err and "Traceback" not in err, err  # one line naming the file
    assert str(out) in err and "interrupted" in err and "--resume" in err, err
    check_format("poses", out)
    part = read_poses(out)
    assert 1 <= len(part) < FRAMES, "the run ended before the interrupt; nothing was resumed"
    assert_same_rows(read_poses(full), part, slice(0, len(part)))

    assert main(["-q", "track", str(session), "-o", str(out), "--workers", "1", "--resume",
                 "--config", str(short_window)]) == 0
    check_format("poses", out)
    resumed = read_poses(out)
    assert_same_rows(read_poses(full), resumed)
    assert resumed.attrs["config"] == part.attrs["config"]


def test_a_ctrl_c_to_the_process_group_with_two_render_workers_keeps_the_rows(session, short_window, tmp_path):
    """A terminal's Ctrl-C reaches the second render process too: it renders on until the frame is done, and
    the run stops with its rows kept (exit 130), not with a render error."""
    out = tmp_path / "w2.h5"
    cmd, kw = cli_subprocess("track", session, "-o", out, "--workers", "2", "--config", short_window)
    for _ in range(3):  # the run may finish its last frames before the signal lands: then interrupt it again
        out.unlink(missing_ok=True)
        returncode, err = _interrupt_after_first_rows(cmd, kw, out, group=True)
        if not (returncode == 0 and len(read_poses(out)) == FRAMES):
            break
    assert returncode == 130, err
    assert "rows kept" in err and "render" not in err


def _first_rows(done, k: int, path: Path, skin: bool = True) -> Path:
    """The first k rows of ``done`` written by PosesWriter into a new file ``path`` (``skin`` False: without the
    skin datasets, as before 0.8.4)."""
    attrs = {key: done.attrs[key] for key in ("config", "skin_model", "hand_model", "hand_estimate", "session")}
    with PosesWriter(path, STAGES, attrs, landmarks=True, skin=skin) as w:
        for i in range(k):
            w.append(done.row(i))
    return path


@pytest.mark.parametrize("k", [1, 3, 5])
def test_resume_of_a_file_cut_to_its_first_rows(session, full, tmp_path, k):
    """The first k rows of a full run, then --resume: all 6 rows lie in the start-up's backward window, so
    they are tracked again (k = 5: after the hand's scale was learned from the landmarks and refined by the
    depth, both replayed)."""
    done = read_poses(full)
    cut = _first_rows(done, k, tmp_path / f"first{k}.h5")
    assert main(["-q", "track", str(session), "-o", str(cut), "--workers", "1", "--resume"]) == 0
    check_format("poses", cut)
    assert_same_rows(done, read_poses(cut))


@pytest.fixture(scope="module")
def long_window2(session, short_window) -> tuple[Path, Path]:
    """A 16-frame session and its uninterrupted run with :func:`short_window`."""
    path = session.parent / "wave16"
    assert main(["-q", "synth", str(path), "--motion", "wave", "--frames", "16", "--seed", "1",
                 "--size", "320x240"]) == 0
    out = session.parent / "wave16.h5"
    assert main(["-q", "track", str(path), "-o", str(out), "--workers", "1", "--config", str(short_window)]) == 0
    return path, out


@pytest.mark.parametrize("k, kept", [(3, 0), (11, 0), (12, 12), (14, 14)])
def test_resume_keeps_the_rows_whose_history_no_backward_pass_changed(long_window2, short_window, tmp_path, k, kept):
    """With a 2-frame backward window, rows 0-1 are changed by the backward pass: a file cut while they are
    among its last 10 rows (the forward pass's history) is tracked again from its start; one cut later
    keeps its rows untouched; both give the uninterrupted rows."""
    session, full = long_window2
    done = read_poses(full)
    assert (done.timing["backward"][:2] > 0).all() and not done.timing["backward"][2:].any()
    cut = _first_rows(done, k, tmp_path / f"first{k}.h5")
    assert main(["-q", "track", str(session), "-o", str(cut), "--workers", "1", "--resume",
                 "--config", str(short_window)]) == 0
    resumed = read_poses(cut)
    assert_same_rows(done, resumed)
    assert np.array_equal(resumed.timing["total"][:kept], done.timing["total"][:kept])  # kept rows untouched
    assert kept == k or not np.array_equal(resumed.timing["total"][:k], done.timing["total"][:k])



def test_a_file_without_the_skin_datasets_resumes_without_them(long_window2, short_window, tmp_path):
    """A file written before poses.h5 stored the adapted skin colour resumes as it did then: its kept rows are
    untouched, the rest tracked, the skin learned again, and the file keeps to its own datasets."""
    session, full = long_window2
    done = read_poses(full)
    cut = _first_rows(done, 12, tmp_path / "old.h5", skin=False)
    assert main(["-q", "track", str(session), "-o", str(cut), "--workers", "1", "--resume",
                 "--config", str(short_window)]) == 0
    check_format("poses", cut)
    resumed = read_poses(cut)
    assert len(resumed) == len(done) and resumed.skin_updates is None
    assert np.array_equal(resumed.poses[:12], done.poses[:12], equal_nan=True)

def test_resume_of_a_complete_file_adds_nothing(session, full, tmp_path):
    copy = tmp_path / "complete.h5"
    shutil.copy(full, copy)
    assert main(["-q", "track", str(session), "-o", str(copy), "--workers", "1", "--resume"]) == 0
    check_format("poses", copy)
    assert_same_rows(read_poses(full), read_poses(copy))


# --- tracking.lookahead: the next frame seen in a second thread ------------------------------------------

@pytest.fixture(scope="module")
def lookahead(session, long_window2) -> tuple[Path, Path, Path, Path]:
    """A configuration with tracking.lookahead and a 2-frame backward window; the 16-frame session's run with
    it; a copy of the 6-frame session with a frame without a hand (1) and one that does not decode (3), and
    its run with it."""
    config = session.parent / "lookahead.toml"
    config.write_text("[tracking]\nbackward_frames = 2\nlookahead = true\n")
    out = session.parent / "wave16-lookahead.h5"
    assert main(["-q", "track", str(long_window2[0]), "-o", str(out), "--workers", "1", "--config", str(config)]) == 0
    broken = _broken_copy(session, session.parent / "broken-lookahead")
    broken_out = session.parent / "broken-lookahead.h5"
    assert main(["-q", "track", str(broken), "-o", str(broken_out), "--workers", "1", "--config", str(config)]) == 0
    return config, out, broken, broken_out


def test_lookahead_tracks_with_a_bounded_error(long_window2, lookahead):
    """Seeing each frame from the pose one frame older still tracks the waving hand, every frame."""
    out = read_poses(lookahead[1])
    assert (out.status[1:] == 0).all()
    truth = read_ground_truth(long_window2[0] / "ground_truth.h5")
    assert 1000 * np.linalg.norm(out.keypoints - truth.keypoints, axis=2).mean() < 12.0


@pytest.mark.parametrize("k", [3, 12])
def test_lookahead_resumes_to_the_rows_of_an_uninterrupted_run(long_window2, lookahead, tmp_path, k):
    """A file cut to its first k rows and resumed with tracking.lookahead gives the uninterrupted rows: the
    frame after the last row is seen from the pose before it, as it was then."""
    config, full = lookahead[:2]
    done = read_poses(full)
    cut = _first_rows(done, k, tmp_path / f"first{k}.h5")
    assert main(["-q", "track", str(long_window2[0]), "-o", str(cut), "--workers", "1", "--resume",
                 "--config", str(config)]) == 0
    assert_same_rows(done, read_poses(cut))


def test_lookahead_resumes_right_after_the_frame_whose_search_refined_the_hand_scale(long_window2, tmp_path):
    """The frame after the scale's refinement is isolated with the refined model in both runs (its isolation
    waits for that search), so a file cut there resumes to the uninterrupted rows; a tight hand radius makes
    the isolation depend on the model's hand centre."""
    config = tmp_path / "refine.toml"
    config.write_text("[tracking]\nbackward_frames = 0\nlookahead = true\n\n[segment]\nhand_radius_m = 0.07\n")
    full = tmp_path / "full.h5"
    session = long_window2[0]
    assert main(["-q", "track", str(session), "-o", str(full), "--workers", "1", "--config", str(config)]) == 0
    done = read_poses(full)
    refined = json.loads(done.attrs["hand_estimate"])["scale_refined"][0]
    cut = _first_rows(done, int(np.flatnonzero(done.frame_index == refined)[0]) + 1, tmp_path / "cut.h5")
    assert main(["-q", "track", str(session), "-o", str(cut), "--workers", "1", "--resume",
                 "--config", str(config)]) == 0
    assert_same_rows(done, read_poses(cut))


@pytest.mark.parametrize("k", [2, 3, 4])
def test_lookahead_resumes_after_a_frame_without_a_hand_or_a_bad_frame(lookahead, tmp_path, k):
    """Cut after the frame without a hand (k = 2), the frame after it (3) or the bad frame (4): the rows
    of the uninterrupted run, whose statuses are those without lookahead."""
    config, _, broken, full = lookahead
    done = read_poses(full)
    assert done.status.tolist() == [2, 1, 2, 3, 2, 0]
    cut = _first_rows(done, k, tmp_path / f"first{k}.h5")
    assert main(["-q", "track", str(broken), "-o", str(cut), "--workers", "1", "--resume",
                 "--config", str(config)]) == 0
    assert_same_rows(done, read_poses(cut))


# --- frames without a hand, unreadable frames -----------------------------------------------------------

def _broken_copy(session: Path, broken: Path) -> Path:
    """A copy of ``session`` whose frame 1 is a plain blue-grey wall 2.5 m away (no skin and no hand in depth
    anywhere) and whose frame 3's depth PNG does not decode."""
    shutil.copytree(session, broken)
    ok, png = cv2.imencode(".png", np.full((240, 320, 3), (150, 90, 60), np.uint8))  # BGR
    (broken / "rgb" / "000001.png").write_bytes(png.tobytes())
    ok, png = cv2.imencode(".png", np.full((240, 320), 2500, np.uint16))
    (broken / "depth" / "000001.png").write_bytes(png.tobytes())
    (broken / "depth" / "000003.png").write_bytes(b"\x89PNG\r\n\x1a\n not really")
    return broken


def test_frames_without_a_hand_and_bad_frames_get_their_status_rows(session, tmp_path, capsys):
    broken = _broken_copy(session, tmp_path / "broken")
    out = tmp_path / "broken.h5"
    assert main(["-q", "track", str(broken), "-o", str(out), "--workers", "1", "--end", "5"]) == 0
    assert "bad frame 3" in capsys.readouterr().err
    check_format("poses", out)
    p = read_poses(out)
    assert p.frame_index.tolist() == [0, 1, 2, 3, 4]
    # after a frame without a hand or an unreadable one, the hand is found again from its blob
    assert p.status.tolist() == [2, 1, 2, 3, 2]
    for i in (1, 3):
        assert np.isnan(p.poses[i]).all() and np.isnan(p.keypoints[i]).all()
        assert np.isnan(p.score[i]) and np.isnan(p.energy[i]).all()
    assert np.isfinite(p.poses[[0, 2, 4]]).all() and np.isfinite(p.score[[0, 2, 4]]).all()
    assert np.isnan(p.landmarks_uv[[1, 3]]).all() and np.isnan(p.landmarks_presence[[1, 3]]).all()
    assert np.isfinite(p.landmarks_uv[[0, 2, 4]]).all()
    truth = read_ground_truth(session / "ground_truth.h5")
    error_mm = 1000 * np.linalg.norm(p.keypoints[[0, 2, 4]] - truth.keypoints[[0, 2, 4]], axis=2)
    assert error_mm.mean(axis=1).max() < 12.0


# --- user errors: one line, exit 2 ----------------------------------------------------------------------

def test_budget_and_particles_together_is_a_user_error(session, tmp_path, capsys):
    out = tmp_path / "p.h5"
    assert main(["track", str(session), "-o", str(out), "--budget", "medium", "--particles", "8"]) == 2
    one_line_error(capsys, "--budget", "--particles")
    assert not out.exists()


def test_resume_with_another_configuration_is_a_user_error(session, full, tmp_path, capsys):
    copy = tmp_path / "other.h5"
    shutil.copy(full, copy)
    before = copy.read_bytes()
    assert main(["track", str(session), "-o", str(copy), "--workers", "1", "--resume", "--particles", "8"]) == 2
    one_line_error(capsys, str(copy), "resume", "pso.particles")
    assert copy.read_bytes() == before  # nothing already computed is lost


def test_resume_of_a_file_from_before_a_configuration_key_is_a_user_error(session, full, tmp_path, capsys):
    """A file whose stored configuration lacks a key (written by an older version: tracking.lookahead) is
    not continued with that key's new default, which would mix two ways of tracking in one file."""
    import h5py

    old = tmp_path / "old.h5"
    shutil.copy(full, old)
    with h5py.File(old, "r+") as f:
        stored = json.loads(f.attrs["config"])
        del stored["tracking"]["lookahead"]
        f.attrs["config"] = json.dumps(stored)
    assert main(["track", str(session), "-o", str(old), "--workers", "1", "--resume"]) == 2
    one_line_error(capsys, str(old), "resume", "tracking.lookahead")


def test_an_output_in_a_missing_directory_is_a_user_error(session, tmp_path, capsys):
    assert main(["track", str(session), "-o", str(tmp_path / "missing" / "p.h5"), "--end", "1"]) == 2
    one_line_error(capsys, "no such directory", str(tmp_path / "missing"))


def test_an_empty_frame_range_is_a_user_error_that_writes_nothing(session, tmp_path, capsys):
    out = tmp_path / "p.h5"
    assert main(["track", str(session), "-o", str(out), "--start", "4", "--end", "2"]) == 2
    one_line_error(capsys, str(session), "no frame selected", "--start 4 is not before --end 2")
    assert main(["track", str(session), "-o", str(out), "--start", "100"]) == 2
    one_line_error(capsys, "--start 100 is beyond the last frame")
    assert not out.exists()


def test_a_negative_seed_is_a_user_error(session, tmp_path, capsys):
    assert main(["track", str(session), "-o", str(tmp_path / "p.h5"), "--seed", "-5"]) == 2
    assert "Invalid value for '--seed'" in capsys.readouterr().err  # click's usage error
    toml = tmp_path / "c.toml"
    toml.write_text("[pso]\nseed = -1\n")
    assert main(["track", str(session), "-o", str(tmp_path / "p.h5"), "--config", str(toml)]) == 2
    one_line_error(capsys, "pso.seed", "must be >= 0")


def test_resume_needs_an_output_file(session, capsys):
    # under pytest stdout is not a terminal: without -o the file would go to stdout
    assert main(["track", str(session), "--workers", "1", "--resume"]) == 2
    one_line_error(capsys, "--resume", "-o")


@pytest.mark.parametrize("damage", ["garbage json", "missing json", "no directory", "no depth folder"])
def test_a_corrupt_session_is_a_user_error(session, tmp_path, capsys, damage):
    bad = tmp_path / "bad"
    if damage != "no directory":
        shutil.copytree(session, bad)
    if damage == "garbage json":
        (bad / "session.json").write_text("{ not json")
    elif damage == "missing json":
        (bad / "session.json").unlink()
    elif damage == "no depth folder":
        shutil.rmtree(bad / "depth")
    out = tmp_path / "p.h5"
    assert main(["track", str(bad), "-o", str(out), "--workers", "1"]) == 2
    one_line_error(capsys, str(bad))
    assert not out.exists()


def test_a_corrupt_file_to_resume_is_a_user_error(session, tmp_path, capsys):
    out = tmp_path / "p.h5"
    out.write_bytes(b"not an HDF5 file at all")
    assert main(["track", str(session), "-o", str(out), "--workers", "1", "--resume"]) == 2
    one_line_error(capsys, str(out))
    assert out.read_bytes() == b"not an HDF5 file at all"


@pytest.mark.parametrize("args, words", [
    (["--start", "-1"], ["--start"]),
    (["--step", "0"], ["--step"]),
    (["--particles", "1"], ["pso.particles"]),
    (["--workers", "0"], ["tracking.workers"]),
])
def test_impossible_parameters_are_user_errors(session, tmp_path, capsys, args, words):
    assert main(["track", str(session), "-o", str(tmp_path / "p.h5"), *args]) == 2
    one_line_error(capsys, *words)
    assert not (tmp_path / "p.h5").exists()



class _InterruptingEnergy:
    """An energy row that sends SIGINT to this process when h5py converts it to an array: a
    Ctrl-C that arrives while PosesWriter.append is between two datasets of the row."""

    def __init__(self, energy):
        self.energy = np.asarray(energy)

    def __array__(self, dtype=None, copy=None):
        os.kill(os.getpid(), signal.SIGINT)
        return np.asarray(self.energy, dtype=dtype)


def test_a_ctrl_c_in_the_middle_of_a_row_leaves_whole_rows(session, full, tmp_path):
    """track_session holds SIGINT back while a row is written, and stops after it: the file stays readable and resumable."""
    from handtrack_cli.io import Session
    from handtrack_cli.track import Tracker, track_session

    cfg = Config().override({"tracking.workers": 1})
    s = Session(session)
    out = tmp_path / "mid.h5"

    class Writer(PosesWriter):
        def append(self, row):
            if len(self) == 1:
                row.energy = _InterruptingEnergy(row.energy)
            super().append(row)

    first3 = tmp_path / "first3.h5"  # an uninterrupted run over the same frames
    assert main(["-q", "track", str(session), "-o", str(first3), "--workers", "1", "--end", "3"]) == 0
    done = read_poses(first3)
    writer = Writer(out, STAGES, {key: done.attrs[key] for key in ("config", "skin_model", "hand_model", "session")},
                    landmarks=True, skin=True)
    with pytest.raises(KeyboardInterrupt):
        track_session(s, cfg, range(3), writer=writer, tracker=Tracker(cfg, s.size, s.intrinsics))
    writer.close()
    p = read_poses(out)  # every dataset has the same number of rows
    assert p.frame_index.tolist() == [0, 1]  # the interrupted row was finished, then the run stopped
    check_format("poses", out)
    assert main(["-q", "track", str(session), "-o", str(out), "--workers", "1", "--resume", "--end", "3"]) == 0
    assert_same_rows(done, read_poses(out))


def test_a_left_hand_is_tracked_with_left(tmp_path):
    session = tmp_path / "left"
    assert main(["-q", "synth", str(session), "--motion", "static", "--frames", "3", "--seed", "2", "--left",
                 "--size", "320x240"]) == 0
    out = tmp_path / "left.h5"
    assert main(["-q", "track", str(session), "-o", str(out), "--workers", "1", "--left", "--landmarks", "off"]) == 0
    check_format("poses", out)
    p, gt = read_poses(out), read_ground_truth(session / "ground_truth.h5")
    assert json.loads(p.attrs["config"])["hand"]["handedness"] == "left"
    error_mm = 1000 * np.linalg.norm(p.keypoints - gt.keypoints[p.frame_index], axis=2)
    assert np.nanmean(error_mm) < 12


def test_an_existing_result_is_kept_unless_overwrite(session, full, tmp_path, capsys):
    out = tmp_path / "kept.h5"
    shutil.copy(full, out)
    before = out.read_bytes()
    assert main(["-q", "track", str(session), "-o", str(out), "--workers", "1", "--end", "1"]) == 2
    one_line_error(capsys, str(out), "already exists", "--resume", "--overwrite")
    assert out.read_bytes() == before
    assert main(["-q", "track", str(session), "-o", str(out), "--workers", "1", "--end", "1", "--overwrite"]) == 0
    assert len(read_poses(out)) == 1
