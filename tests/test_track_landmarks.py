"""The tracker with learned landmarks in the loop (issue 16), through the real CLI and the Tracker."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from handtrack_cli.landmarks import missing_models

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "examples" / "session"
BEFORE = REPO / "tests" / "data" / "tracker_before_landmarks.npz"

pytestmark = pytest.mark.xdist_group("landmarks")
needs_model = pytest.mark.skipif(bool(missing_models()), reason="landmark model not fetched (make setup)")


def _handtrack(*args, env=None):
    return subprocess.run([sys.executable, "-m", "handtrack_cli.cli", *map(str, args)], capture_output=True,
                          text=True, env={**os.environ, **(env or {})})


def test_landmarks_off_gives_the_rows_of_the_tracker_before_landmarks(tmp_path):
    """`track --landmarks off` reproduces, bit for bit, the rows the tracker wrote before issue 16 on the
    bundled example (frames 0-9, one worker, seed 0; tests/data/make_tracker_before_landmarks.py)."""
    from handtrack_cli.io import read_poses

    out = tmp_path / "off.h5"
    # the observation and rendering as they were then too: skin blobs, no adaptation (issue 15 made depth-first
    # the default), meshes (0.4.0 made ray-casting the default), the forearm cut 5 mm beyond the wrist (0.5.0
    # moved it 1 cm inside the palm for an open hand), no backward pass over the start (0.8.0), each frame
    # isolated around the previous frame's pose (0.10.6 isolates it during the frame before's search)
    before_15 = tmp_path / "skin_isolation.toml"
    before_15.write_text('[segment]\nisolation = "skin"\n\n[adapt]\nenabled = false\n\n[render]\nraycast = false\n'
                         '\n[tracking]\nforearm_cut_m = 0.005\nbackward_frames = 0\nlookahead = false\n')
    r = _handtrack("-q", "track", EXAMPLE, "-o", out, "--end", 10, "--workers", 1, "--landmarks", "off",
                   "--config", before_15,
                   env={"HANDTRACK_MODEL_DIR": str(tmp_path / "no-models")})  # off needs no model file
    assert r.returncode == 0, r.stderr
    ref, rows = np.load(BEFORE), read_poses(out)
    for name in ("frame_index", "poses", "keypoints", "score", "energy", "status"):
        assert np.array_equal(getattr(rows, name), ref[name]), name


def test_missing_model_is_one_line_when_tracking_with_landmarks(tmp_path):
    """`track` with landmarks on and no model file stops with one line saying how to get the model."""
    r = _handtrack("track", EXAMPLE, "-o", tmp_path / "x.h5", "--end", 2,
                   env={"HANDTRACK_MODEL_DIR": str(tmp_path / "no-models")})
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "hand_landmark_full.tflite" in lines[0] and "make setup" in lines[0]


@needs_model
def test_auto_hand_picks_left_for_a_left_hand(tmp_path):
    """`--hand auto` (the default) tracks a synthetic left hand with the left model, and poses.h5 records
    the learned handedness and a plausible estimated scale (the true one is 1)."""
    from handtrack_cli.io import read_ground_truth, read_poses
    from handtrack_cli.synth import synthesize

    session = tmp_path / "left"
    synthesize(session, "static", 5, seed=2, handedness="left", size=(320, 240))
    out = tmp_path / "left.h5"
    r = _handtrack("-q", "track", session, "-o", out, "--workers", 1)
    assert r.returncode == 0, r.stderr
    rows = read_poses(out)
    model = json.loads(rows.attrs["hand_model"])
    learned = json.loads(rows.attrs["hand_estimate"])
    assert model["handedness"] == "left" and learned["handedness"] == "left" and learned["right_score"] < 0.5
    assert 0.85 < learned["hand_scale"] < 1.15 and model["hand_scale"] == pytest.approx(learned["hand_scale"], rel=0.006)
    truth = read_ground_truth(session / "ground_truth.h5").keypoints
    err = np.linalg.norm(rows.keypoints - truth, axis=2).mean(axis=1)
    assert err.mean() < 0.02, err


@needs_model
def test_the_landmarks_hand_scale_is_refined_by_the_depth(tmp_path):
    """On the model hand at scale 1.05, which the landmarks read a few % small, the depth's refinement of
    the scale (recorded in poses.h5's hand_estimate) lands within 4 % of the truth (rendering the meshes the
    synthesiser draws: exact spheres are rounder than its 80-triangle ones). It was within 2 % with the forearm
    cut beyond the wrist; 0.5.0's cut 1 cm inside the palm takes away palm the model's own hand has there, and
    the refined scale then spreads over 1.015-1.08 between syntheses that differ in a pixel or two. Since
    0.10.1 within 5 %: frames 2-4's crops follow the tracked pose, whose last digits the exact inverse-
    kinematics Jacobian changed, and on one synthesis the landmarks then read 0.981 instead of 0.995 and the
    refinement gave 1.000 instead of 1.015 (the same factor, 1.02; over the robust suite the refined scale
    is 2.5-2.8 % off on average either way). Without landmarks.finger_fit: with it the refinement stays at
    the landmarks' 0.981 on about half the syntheses (2 of 4 and 1 of 3 measured; a known cost of 0.10.3, in
    docs/benchmarks.md)."""
    from handtrack_cli.io import read_poses
    from handtrack_cli.synth import synthesize

    session = tmp_path / "big"
    synthesize(session, "static", 6, seed=7, hand_scale=1.05)
    out = tmp_path / "big.h5"
    meshes = tmp_path / "meshes.toml"
    meshes.write_text("[render]\nraycast = false\n[landmarks]\nfinger_fit = false\n")
    r = _handtrack("-q", "track", session, "-o", out, "--workers", 1, "--config", meshes)
    assert r.returncode == 0, r.stderr
    learned = json.loads(read_poses(out).attrs["hand_estimate"])
    frame, refined = learned["scale_refined"]
    assert frame <= 5 and learned["hand_scale"] == refined
    assert abs(refined - 1.05) < 0.05 and abs(refined - 1.05) < abs(learned["scale_landmarks"] - 1.05), learned


@needs_model
def test_curled_fingers_do_not_set_the_hand_scale(tmp_path):
    """A hand closing into a fist, tracked from its closed end back to the open palm: only frames whose fit is
    open enough (landmarks.scale_max_curl) count towards the scale (none truly more than half closed); the
    landmarks' estimate refined by the depth lands within 6 % of the truth (1.010 measured; 0.5.0 cut 1 cm
    inside a fist's palm too and landed at 1.11; the cut now moves beyond the wrist as the fingers close).
    Without landmarks.finger_fit: with it the refinement stays at the landmarks' 0.965 (a known cost of
    0.10.3, in docs/benchmarks.md)."""
    from handtrack_cli.config import Config
    from handtrack_cli.io import Session, read_ground_truth
    from handtrack_cli.pose import finger_curl
    from handtrack_cli.synth import synthesize
    from handtrack_cli.track import Tracker, track_session

    synthesize(tmp_path / "fist", "fist", 30, seed=3, hand_scale=1.05)
    s = Session(tmp_path / "fist")
    truth_curl = finger_curl(read_ground_truth(s.ground_truth_path).poses)
    assert truth_curl[29] > 0.5  # the run starts on a curled hand
    cfg = Config().override({"tracking.workers": 1, "render.raycast": False,  # the synthesiser's meshes
                             "landmarks.finger_fit": False})
    with Tracker(cfg, s.size, s.intrinsics) as tracker:
        track_session(s, cfg, range(29, -1, -1), tracker=tracker)
        learned = tracker.hand_estimate
    frames = [f for f, _ in learned["scale_history"]]
    assert len(frames) == 5 and truth_curl[frames].max() < 0.5, (frames, truth_curl[frames])
    assert abs(learned["hand_scale"] - 1.05) < 0.06, learned


def _flipped_start():
    """The example session, its ground truth, frame 1's true pose (23,) and that pose turned palm-away about
    the hand's long axis through its keypoints' centre (a wrong basin the depth terms alone keep)."""
    from handtrack_cli.io import Session, read_ground_truth
    from handtrack_cli.rotations import quat_from_axis_angle, quaternion_to_matrix
    from handtrack_cli.synth import rotate_poses_about

    s = Session(EXAMPLE)
    gt = read_ground_truth(s.ground_truth_path)
    truth = gt.poses[1].astype(np.float64)
    axis = quaternion_to_matrix(truth[:4])[:, 1]
    return s, gt, truth, rotate_poses_about(truth, gt.keypoints[1].mean(axis=0), quat_from_axis_angle(axis, np.pi))


@needs_model
def test_a_flipped_initial_guess_is_corrected_with_landmarks():
    """Started from the true pose turned palm-away (a wrong basin the depth terms alone keep), the tracker
    with landmarks puts the landmarks' own fit into the swarm and lands within 15 mm in that frame's search
    (status 0); with that off it detects the loss and re-initialises from the landmarks (status 2, < 15 mm);
    without landmarks it stays far off."""
    from handtrack_cli.config import Config
    from handtrack_cli.track import Tracker

    s, gt, truth, flipped = _flipped_start()
    errors = {}
    for name, over in (("fit", {}), ("reinit", {"landmarks.track_fit": False}), ("off", {"landmarks.enabled": False})):
        cfg = Config().override({"tracking.workers": 1, "hand.estimate_scale": False, **over})
        with Tracker(cfg, s.size, s.intrinsics) as tracker:
            tracker.resume_from(flipped.astype(np.float32))
            result = tracker.track(s.read(1))
        errors[name] = (float(np.linalg.norm(result.keypoints - gt.keypoints[1], axis=1).mean()), result.status)
    assert errors["fit"][1] == 0 and errors["fit"][0] < 0.015, errors
    assert errors["reinit"][1] == 2 and errors["reinit"][0] < 0.015, errors
    assert errors["off"][0] > 0.03, errors


@needs_model
def test_a_fit_stuck_in_a_wrong_basin_is_searched_again_from_the_blob():
    """Started from the true pose turned palm-away, with no landmarks found (min_presence 1) so neither their
    fit nor a loss test can help, the frame's high F has it also searched from the blob's orientations, and
    that search's pose is kept (status 2, < 20 mm); with landmarks.probe_above = 0 the track stays far off."""
    from handtrack_cli.config import Config
    from handtrack_cli.track import Tracker

    s, gt, truth, flipped = _flipped_start()
    out = {}
    for name, above in (("probe", 0.25), ("off", 0.0)):
        cfg = Config().override({"tracking.workers": 1, "hand.estimate_scale": False, "landmarks.min_presence": 1.0,
                                 "landmarks.probe_above": above, "landmarks.probe_every": 1})
        with Tracker(cfg, s.size, s.intrinsics) as tracker:
            tracker.resume_from(flipped.astype(np.float32))
            result = tracker.track(s.read(1))
        out[name] = (float(np.linalg.norm(result.keypoints - gt.keypoints[1], axis=1).mean()), result.status,
                     float(result.score))
    assert out["probe"][1] == 2 and out["probe"][0] < 0.02, out
    assert out["off"][1] == 0 and out["off"][0] > 0.03 and out["off"][2] > 0.25, out


def _curled(pose: np.ndarray, model, finger: int) -> np.ndarray:
    """``pose`` (23,) with finger ``finger`` (pose.FINGER_ANGLES' order)'s MCP and PIP flexed to their limits."""
    from handtrack_cli.pose import FINGER_ANGLES

    out = pose.copy()
    flexion = list(FINGER_ANGLES[finger][1:])
    out[flexion] = model.upper[flexion]
    return out


@needs_model
def test_a_finger_left_wrong_by_the_search_is_taken_from_the_landmarks_fit_finger_by_finger():
    """A best pose with the index finger curled and a landmarks' fit with the middle finger curled instead (each
    wrong where the other is right): trying the fit's fingers one at a time gives the true index and keeps the
    true middle finger, so the pose lands on the truth, which neither whole pose is near."""
    from handtrack_cli.config import Config
    from handtrack_cli.pose import FINGER_ANGLES, KEYPOINT_NAMES
    from handtrack_cli.track import Tracker
    from handtrack_cli.track.pso import Swarm

    s, gt, truth, _ = _flipped_start()
    # the fit's own fingers (landmarks.finger_fit off: the swap's mechanics with a given fit)
    cfg = Config().override({"tracking.workers": 1, "hand.estimate_scale": False, "landmarks.finger_fit": False})
    with Tracker(cfg, s.size, s.intrinsics) as tracker:
        tracker.resume_from(truth.astype(np.float32))
        tracker.track(s.read(1))  # what the tracker saw of frame 1: its S_O and landmarks
        obs, flm = tracker.last_observation, tracker.last_sighting.landmarks
        curled = {finger: _curled(truth, tracker.model, finger) for finger in (1, 2)}  # index, middle
        swarm = Swarm.start(curled[1][None], np.zeros(1))
        best = tracker._swap_fingers(swarm, curled[2], obs, flm).best
        error = {name: np.linalg.norm(tracker.model.forward(p).keypoints[0] - gt.keypoints[1], axis=1)
                 for name, p in (("index curled", curled[1]), ("middle curled", curled[2]), ("swapped", best))}
    tip = {f: KEYPOINT_NAMES.index(f"{f}_tip") for f in ("index", "middle")}
    assert error["index curled"][tip["index"]] > 0.04 and error["middle curled"][tip["middle"]] > 0.04
    assert error["swapped"][tip["index"]] < 0.01 and error["swapped"][tip["middle"]] < 0.01, error
    np.testing.assert_array_equal(best[list(FINGER_ANGLES[2])], truth[list(FINGER_ANGLES[2])])


@needs_model
def test_a_finger_the_landmarks_fit_also_has_wrong_is_fitted_on_the_tracked_palm():
    """A best pose with the index finger curled and a landmarks' fit just as wrong: the fit's own fingers
    cannot mend it, the fingers fitted to the landmarks on the best pose's palm (landmarks.finger_fit) do."""
    from handtrack_cli.config import Config
    from handtrack_cli.pose import KEYPOINT_NAMES
    from handtrack_cli.track import Tracker
    from handtrack_cli.track.pso import Swarm

    s, gt, truth, _ = _flipped_start()
    tip = KEYPOINT_NAMES.index("index_tip")
    for finger_fit, mended in ((False, False), (True, True)):
        cfg = Config().override({"tracking.workers": 1, "hand.estimate_scale": False,
                                 "landmarks.finger_fit": finger_fit})
        with Tracker(cfg, s.size, s.intrinsics) as tracker:
            tracker.resume_from(truth.astype(np.float32))
            tracker.track(s.read(1))
            obs, flm = tracker.last_observation, tracker.last_sighting.landmarks
            curled = _curled(truth, tracker.model, 1)  # the index finger
            best = tracker._swap_fingers(Swarm.start(curled[None], np.zeros(1)), curled, obs, flm).best
            error = np.linalg.norm(tracker.model.forward(best).keypoints[0][tip] - gt.keypoints[1][tip])
        assert (error < 0.015) == mended, (finger_fit, error)
        np.testing.assert_array_equal(best[:7], curled[:7])  # the palm is the best pose's


@needs_model
def test_confident_wrong_landmarks_do_not_carry_a_good_fit_away():
    """The network's landmarks replaced by those of the hand turned palm-away (presence kept): the landmarks'
    fit does not join the swarm, since the depth prefers the last pose, and the frame stays within 15 mm."""
    import dataclasses

    from handtrack_cli.config import Config
    from handtrack_cli.track import Tracker

    s, gt, truth, flipped = _flipped_start()
    cfg = Config().override({"tracking.workers": 1, "hand.estimate_scale": False})
    with Tracker(cfg, s.size, s.intrinsics) as tracker:
        wrong_kp = tracker.model.forward(flipped).keypoints[0]
        real_observe = tracker.landmarks.observe

        def observe(*args, **kwargs):  # the network runs; its answer is swapped for the wrong hand's
            flm = real_observe(*args, **kwargs)
            return dataclasses.replace(flm, uv=s.intrinsics.project(wrong_kp), points_m=wrong_kp, found=True)

        tracker.landmarks.observe = observe
        fits = []
        real_fit = tracker.landmarks.tracking_pose
        tracker.landmarks.tracking_pose = lambda *a: fits.append(real_fit(*a)) or fits[-1]
        tracker.resume_from(truth.astype(np.float32))
        result = tracker.track(s.read(1))
    assert len(fits) == 1 and np.linalg.norm(tracker.model.forward(fits[0]).keypoints[0] - wrong_kp, axis=1).mean() < 0.02
    assert np.linalg.norm(result.keypoints - gt.keypoints[1], axis=1).mean() < 0.015


@needs_model
def test_auto_hand_without_colour_is_decided_by_the_depth_fits(tmp_path):
    """On a depth-only left hand, `--hand auto` takes the side from the votes of the depth fits of the first
    landmarks.depth_handedness_frames frames (recorded in hand_estimate), not from the network, and tracks it."""
    from handtrack_cli.bench.observation import depth_only_copy
    from handtrack_cli.io import read_ground_truth, read_poses
    from handtrack_cli.synth import synthesize

    colour = tmp_path / "left"
    synthesize(colour, "static", 5, seed=2, handedness="left", size=(320, 240))
    session = depth_only_copy(colour, tmp_path / "left-depth")
    out = tmp_path / "left.h5"
    r = _handtrack("-q", "track", session, "-o", out, "--workers", 1)
    assert r.returncode == 0, r.stderr
    rows = read_poses(out)
    learned = json.loads(rows.attrs["hand_estimate"])
    assert json.loads(rows.attrs["hand_model"])["handedness"] == "left" and learned["handedness"] == "left"
    votes = learned["handedness_votes"]
    assert len(votes) == 3 and learned["handedness_frame"] == votes[-1][0] and learned["right_score"] < 0.5
    truth = read_ground_truth(session / "ground_truth.h5").keypoints
    assert np.linalg.norm(rows.keypoints - truth, axis=2).mean() < 0.02


@needs_model
def test_resume_replays_the_handedness_votes_so_far():
    """A resumed run takes up the depth fits' votes an earlier run had cast up to its last frame (the decision
    still open), and a decided side with the votes behind it."""
    from handtrack_cli.config import Config
    from handtrack_cli.io import Session
    from handtrack_cli.track import Tracker

    s = Session(EXAMPLE)
    estimate = {"handedness_votes": [[0, "left"], [4, "left"], [9, "right"]]}
    with Tracker(Config().override({"tracking.workers": 1}), s.size, s.intrinsics) as tracker:
        tracker.restore_hand(estimate, last_frame=5)
        assert not tracker.handedness_known and tracker.hand_estimate["handedness_votes"] == [[0, "left"], [4, "left"]]
        assert tracker.model.handedness == "right"
    decided = {**estimate, "handedness": "left", "handedness_frame": 9, "right_score": 1 / 3}
    with Tracker(Config().override({"tracking.workers": 1}), s.size, s.intrinsics) as tracker:
        tracker.restore_hand(decided, last_frame=12)
        assert tracker.handedness_known and tracker.model.handedness == "left"
        assert tracker.hand_estimate["handedness_votes"] == estimate["handedness_votes"]


@needs_model
def test_without_landmarks_the_start_is_searched_from_many_orientations():
    """With landmarks.blob_orientations and no landmarks (presence never reaches min_presence = 1), the
    first frame is searched from sixteen orientations (2 axis directions x 8 rolls) at the blob and still lands on the hand (status 2,
    < 20 mm)."""
    from handtrack_cli.config import Config
    from handtrack_cli.io import Session, read_ground_truth
    from handtrack_cli.track import Tracker

    s = Session(EXAMPLE)
    truth = read_ground_truth(s.ground_truth_path).keypoints[0]
    cfg = Config().override({"tracking.workers": 1, "landmarks.min_presence": 1.0,
                             "landmarks.blob_orientations": True})
    with Tracker(cfg, s.size, s.intrinsics) as tracker:
        frame = s.read(0)
        obs = tracker.segmenter.observe(frame, s.intrinsics)
        assert len(tracker.orientation_poses(obs)) == 16
        result = tracker.track(frame)
    assert result.status == 2 and tracker.hand_estimate == {}
    assert np.linalg.norm(result.keypoints - truth, axis=1).mean() < 0.02


@needs_model
def test_without_landmarks_every_articulation_is_tried_in_every_orientation():
    """landmarks.blob_articulations = "open-palm, fist" gives 32 starts: the 16 orientations of the open
    palm, then the same 16 with the fist's joint angles, each centred on the blob."""
    from handtrack_cli.config import Config
    from handtrack_cli.io import Session
    from handtrack_cli.pose import named_pose
    from handtrack_cli.track import Tracker

    s = Session(EXAMPLE)
    cfg = Config().override({"tracking.workers": 1, "landmarks.blob_articulations": "open-palm, fist"})
    with Tracker(cfg, s.size, s.intrinsics) as tracker:
        obs = tracker.segmenter.observe(s.read(0), s.intrinsics)
        starts = tracker.orientation_poses(obs)
        centres = [tracker.hand_centre(tracker.model.forward(p).keypoints[0]) for p in starts]
    assert len(starts) == 32
    assert all(np.allclose(p[7:], named_pose("open-palm")[7:]) for p in starts[:16])
    assert all(np.allclose(p[7:], named_pose("fist")[7:]) for p in starts[16:])
    assert np.linalg.norm(np.array(centres) - centres[0], axis=1).max() < 0.01


@needs_model
def test_with_blob_reach_end_every_start_reaches_the_blob_end_along_its_axis():
    """landmarks.blob_reach_end moves each of the 16 starts until its farthest keypoint along its wrist -> middle
    MCP axis is within 2.5 px of the blob's end there (99th percentile); centred, the example's starts fall up
    to 12 px short."""
    from handtrack_cli.config import Config
    from handtrack_cli.io import Session
    from handtrack_cli.track import Tracker

    s = Session(EXAMPLE)

    def gaps_px(reach):
        cfg = Config().override({"tracking.workers": 1, "landmarks.blob_reach_end": reach})
        with Tracker(cfg, s.size, s.intrinsics) as tracker:
            obs = tracker.segmenter.observe(s.read(0), s.intrinsics)
            vs, us = np.nonzero(obs.mask)
            out = []
            for pose in tracker.orientation_poses(obs):
                uv = s.intrinsics.project(tracker.model.forward(pose).keypoints[0])
                d = (uv[9] - uv[0]) / np.linalg.norm(uv[9] - uv[0])
                out.append(np.percentile(us * d[0] + vs * d[1], 99) - (uv @ d).max())
        return np.array(out)

    assert np.abs(gaps_px(True)).max() < 2.5 and gaps_px(False).max() > 8


def test_landmark_loss_policies():
    """far_from_landmarks fires only when the median projected distance exceeds the threshold;
    score_jumped needs three recent scores, the ratio and the margin; orientation_poses gives six
    evenly spaced rolls per start that keep the hand's centre and its joint angles."""
    from handtrack_cli.camera import KINECT_V1
    from handtrack_cli.model import HandModel
    from handtrack_cli.pose import named_pose
    from handtrack_cli.track.policies import far_from_landmarks, orientation_poses, score_jumped

    model = HandModel.load()
    pose = named_pose("open-palm", (0.0, 0.05, 0.5))
    kp = model.forward(pose).keypoints[0]
    uv = KINECT_V1.project(kp)
    w = np.ones(21)
    assert not far_from_landmarks(kp, KINECT_V1, uv + 10.0, w, 200.0, 0.15)  # 14 px of 200: 0.07
    assert far_from_landmarks(kp, KINECT_V1, uv + 30.0, w, 200.0, 0.15)  # 42 px: 0.21
    assert not far_from_landmarks(kp, KINECT_V1, uv + 30.0, np.zeros(21), 200.0, 0.15)
    assert not score_jumped(0.5, [0.1, 0.1], 2.5)
    assert score_jumped(0.5, [0.1, 0.1, 0.12], 2.5) and not score_jumped(0.2, [0.1, 0.1, 0.12], 2.5)
    centre = kp.mean(axis=0)
    turned = orientation_poses([pose], centre, 6)
    assert len(turned) == 6
    for p in turned:
        k = model.forward(p).keypoints[0]
        assert np.allclose(k.mean(axis=0), centre, atol=0.02) and np.allclose(p[7:], pose[7:])
    palm_away = model.forward(turned[3]).keypoints[0]  # turned by 180 deg about the hand's long axis
    assert np.sign(palm_away[4, 0] - palm_away[0, 0]) != np.sign(kp[4, 0] - kp[0, 0])  # the thumb changed side
