"""The offline start-up (``tracking.backward_frames``): the frames after a (re-)initialisation tracked
again backwards, on the bundled example with real rendering."""

from __future__ import annotations

import dataclasses
import os
import signal
from pathlib import Path

import numpy as np
import pytest

from handtrack_cli.config import Config
from handtrack_cli.io import STATUS_NO_HAND as N
from handtrack_cli.io import STATUS_REINITIALISED as R
from handtrack_cli.io import STATUS_TRACKED as T
from handtrack_cli.io import Poses, Session, read_ground_truth
from handtrack_cli.landmarks import missing_models
from handtrack_cli.pose import POS
from handtrack_cli.track import Tracker, resumable_rows, track_session

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "session"
needs_model = pytest.mark.skipif(bool(missing_models()), reason="landmark model not fetched (make setup)")
pytestmark = pytest.mark.xdist_group("landmarks")


def _rows(cfg: Config, frames: int):
    s = Session(EXAMPLE)
    return track_session(s, cfg, range(frames))


@needs_model
def test_the_backward_pass_changes_no_row_after_its_window():
    """With a 4-frame window, frames 4-9 get the rows of a forward-only run bit for bit (the forward pass's
    state, landmarks included, is as it was after the backward pass); frames 0-3 were searched twice."""
    base = Config().override({"tracking.workers": 1})
    forward = _rows(base.override({"tracking.backward_frames": 0}), 10)
    both = _rows(base.override({"tracking.backward_frames": 4}), 10)
    assert [r.frame_index for r in both] == list(range(10))
    assert [r.status for r in both] == [r.status for r in forward]
    for a, b in zip(forward[4:], both[4:]):
        assert np.array_equal(a.pose, b.pose) and a.score == b.score and "backward" not in b.timing
    assert all(r.timing["backward"] > 0 and r.timing["total"] > r.timing["backward"] for r in both[:4])
    assert any(not np.array_equal(a.pose, b.pose) for a, b in zip(forward[:4], both[:4]))


@needs_model
def test_a_ctrl_c_during_the_backward_pass_stops_it_at_its_next_search():
    """SIGINT while the backward pass searches its first frame: the pass stops before its second search
    (a long pass at a large budget would otherwise run to its end first)."""
    cfg = Config().override({"tracking.workers": 1, "tracking.backward_frames": 4})
    searched = []

    class Counting(Tracker):
        def _search(self, sight, prev_kp, timing, t_start, forward_pose=None):
            if forward_pose is not None:  # a backward search
                searched.append(sight.frame_index)
                if len(searched) == 1:
                    os.kill(os.getpid(), signal.SIGINT)
            return super()._search(sight, prev_kp, timing, t_start, forward_pose=forward_pose)

    s = Session(EXAMPLE)
    tracker = Counting(cfg, s.size, s.intrinsics)
    try:
        with pytest.raises(KeyboardInterrupt):
            track_session(s, cfg, range(8), tracker=tracker)
    finally:
        tracker.close()
    assert len(searched) == 1


@pytest.mark.parametrize("generations", [0, 4])
def test_a_displaced_start_is_pulled_back_by_the_backward_pass(generations):
    """Rows 0-4 put 4 cm to the side, then tracked again backwards from frame 5's good pose (with the forward
    search's generations, and with 4): every row comes back within 10 mm of the ground truth, and the tracker's
    forward state (its adapted skin too: the frames are not observed again) is as it was."""
    cfg = Config().override({"tracking.workers": 1, "landmarks.enabled": False, "tracking.backward_frames": 0,
                             "tracking.backward_generations": generations})
    s, truth = Session(EXAMPLE), read_ground_truth(EXAMPLE / "ground_truth.h5").keypoints
    frames = [s.read(i) for i in range(5)]
    with Tracker(cfg, s.size, s.intrinsics) as tracker:
        good, sightings = [], []
        for f in frames:
            good.append(tracker.track(f))
            sightings.append(tracker.last_sighting)
        good.append(tracker.track(s.read(5)))
        displaced = []
        for r in good[:5]:
            pose = r.pose.copy()
            pose[POS] += np.float32([0.04, 0.0, 0.0])
            kp = tracker.model.forward(pose.astype(np.float64)).keypoints[0].astype(np.float32)
            displaced.append(dataclasses.replace(r, pose=pose, keypoints=kp))
        previous, skin = tracker.previous.copy(), tracker.segmenter.adaptive.state()
        kept = tracker.track_backward(sightings, displaced, good[5].pose)
        assert np.array_equal(tracker.previous, previous)
        after = tracker.segmenter.adaptive.state()
        assert after[0] == skin[0] and np.array_equal(after[1], skin[1]) and after[3] is skin[3]  # skin: as it was
    err = lambda rows: [1000 * np.linalg.norm(r.keypoints - truth[i], axis=1).mean()  # noqa: E731
                        for i, r in enumerate(rows)]
    assert min(err(displaced)) > 30
    assert max(err([r for r, _ in kept])) < 10
    assert [r.status for r, _ in kept] == [r.status for r in displaced]
    assert all(obs is not None and obs.mask.any() for _, obs in kept)


def _poses(status, changed) -> Poses:
    n = len(status)
    timing = {"backward": np.array([0.1 if c == "b" else 0.0 for c in changed], np.float32)}
    return Poses(np.arange(n), np.zeros((n, 23), np.float32), np.zeros((n, 21, 3), np.float32), np.zeros(n),
                 np.zeros((n, 3)), np.array(status, np.uint8), timing, {})


@pytest.mark.parametrize("status, changed, kept", [
    ([R, T, T], "bb.", 0),  # rows a backward pass changed in the last row's history: from its start again
    ([R] + [T] * 11, "bb" + "." * 10, 12),  # ten unchanged rows since: exact, kept
    ([R] + [T] * 10, "bb" + "." * 9, 0),
    ([R, T, N, R, T, T], "bb..b.", 3),  # the last pass's start; a frame without a hand reset the history
    ([R, T, T, N], "bb..", 4),
    ([R, T, T] + [T] * 8 + [R, T], "bb." + "." * 8 + "b.", 0),  # the second pass's start has the first's in its history
    ([R, T, T], "...", 3),  # no backward pass
    ([T, T], "..", 2),
])
def test_resumable_rows_go_back_to_an_exact_state(status, changed, kept):
    """A resumed run keeps the rows up to the last one whose history (the last 10 tracked rows) no backward
    pass changed, and tracks the rest again from that pass's start."""
    assert resumable_rows(_poses(status, changed)) == kept


def test_backward_generations_reach_the_backward_search():
    """The same sightings searched backwards with 1 generation instead of pso.generations give other rows, and
    the forward pass's state is as it was after either."""
    cfg = Config().override({"tracking.workers": 1, "landmarks.enabled": False, "tracking.backward_frames": 0})
    s = Session(EXAMPLE)
    with Tracker(cfg, s.size, s.intrinsics) as tracker:
        rows, sightings = [], []
        for i in range(4):
            rows.append(tracker.track(s.read(i)))
            sightings.append(tracker.last_sighting)
        anchor = tracker.track(s.read(4)).pose
        previous = tracker.previous.copy()
        full = tracker.track_backward(sightings, rows, anchor)
        tracker.cfg = cfg.override({"tracking.backward_generations": 1})
        short = tracker.track_backward(sightings, rows, anchor)
        assert np.array_equal(tracker.previous, previous)
    assert any(not np.array_equal(a.pose, b.pose) for (a, _), (b, _) in zip(full, short))
