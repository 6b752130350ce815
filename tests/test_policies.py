"""The tracker's decisions on their own: motion prediction, swarm seeding, loss detection, blob placement,
forearm cut (handtrack_cli.track.policies)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from handtrack_cli.camera import Intrinsics
from handtrack_cli.config import InitConfig, TrackingConfig
from handtrack_cli.model import HandModel
from handtrack_cli.observe import Observation
from handtrack_cli.pose import ANGLES, POS, POSE_LOWER, POSE_UPPER, QUAT, finger_curl, finger_straightness, named_pose
from handtrack_cli.rotations import quaternion_to_matrix
from handtrack_cli.track import disturbance_amplitudes
from handtrack_cli.track.policies import (
    JOINT_DEPTH_BEHIND_SKIN_M,
    blob_poses,
    cut_at_landmarks,
    cut_forearm,
    forearm_margin,
    predict_pose,
    reach_blob_end,
    seed_swarm,
    track_lost,
)

K = Intrinsics(fx=500.0, fy=500.0, cx=79.5, cy=59.5)


@pytest.fixture(scope="module")
def model():
    return HandModel.load()


def test_prediction_extrapolates_at_constant_velocity():
    """The predicted pose is 2 previous - before for position and angles."""
    before, previous = named_pose("open-palm", (0.0, 0.0, 0.5)), named_pose("open-palm", (0.01, 0.0, 0.5))
    previous[12] += 0.1
    p = predict_pose(previous, before)
    np.testing.assert_allclose(p[POS], [0.02, 0.0, 0.5])
    assert p[12] == pytest.approx(before[12] + 0.2)


def test_prediction_takes_the_quaternion_on_the_previous_side_of_the_sphere():
    """A quaternion of the same rotation with the opposite sign predicts no rotation change, not a flip."""
    previous = named_pose("open-palm")
    before = previous.copy()
    before[QUAT] = -before[QUAT]
    p = predict_pose(previous, before)
    np.testing.assert_allclose(quaternion_to_matrix(p[QUAT]), quaternion_to_matrix(previous[QUAT]), atol=1e-12)


def test_prediction_stays_inside_the_joint_limits():
    """Extrapolating past a joint limit clamps the angle to it."""
    before, previous = named_pose("open-palm"), named_pose("open-palm")
    previous[12] = POSE_UPPER[12]
    before[12] = POSE_UPPER[12] - 0.5
    assert predict_pose(previous, before)[12] == POSE_UPPER[12]


def test_seeding_keeps_the_pose_first_and_the_copies_within_the_amplitudes():
    """S_0's first particle is the pose; the others differ by at most amplitude x spread and are valid poses."""
    pose = named_pose("fist")
    amp = disturbance_amplitudes(InitConfig())
    s = seed_swarm(pose, 32, amp, 0.3, np.random.default_rng(0))
    assert s.shape == (32, 23)
    np.testing.assert_allclose(s[0], pose)
    assert np.all(np.abs(s[1:, ANGLES] - pose[ANGLES]) <= 0.3 * amp[ANGLES] + 1e-12)
    assert np.all(s[:, ANGLES] >= POSE_LOWER[ANGLES]) and np.all(s[:, ANGLES] <= POSE_UPPER[ANGLES])
    np.testing.assert_allclose(np.linalg.norm(s[:, QUAT], axis=1), 1.0)


def test_seeding_with_a_prediction_puts_it_second():
    """With a predicted pose it is the second particle."""
    pose, predicted = named_pose("open-palm"), named_pose("open-palm", (0.02, 0.09, 0.5))
    s = seed_swarm(pose, 16, disturbance_amplitudes(InitConfig()), 0.3, np.random.default_rng(1), predicted=predicted)
    np.testing.assert_allclose(s[1], predicted)


def test_loss_fires_on_a_bad_score_or_a_model_far_from_the_blob():
    """Lost when F exceeds loss_score or the model is farther than loss_distance_m from the blob; no blob: by score."""
    cfg = TrackingConfig()
    here = np.array([0.0, 0.0, 0.5])
    assert not track_lost(cfg.loss_score - 0.01, here, here, cfg)
    assert track_lost(cfg.loss_score + 0.01, here, here, cfg)
    assert track_lost(0.0, here + [cfg.loss_distance_m + 0.01, 0, 0], here, cfg)
    assert not track_lost(0.0, here + [cfg.loss_distance_m - 0.01, 0, 0], here, cfg)
    assert not track_lost(0.0, here, None, cfg)


def _template(model):
    template = named_pose("open-palm", (0.0, 0.0, 0.0))
    return template, model.forward(template).keypoints[0].mean(axis=0)


def test_blob_placement_follows_an_elongated_blob_both_ways_fingers_up_first(model):
    """A tilted elongated blob gives two poses along its axis, the first with the fingers up in the image."""
    mask = np.zeros((120, 160), bool)
    vs, us = np.mgrid[0:120, 0:160]
    d = np.array([np.sin(0.4), -np.cos(0.4)])  # 0.4 rad clockwise from image-up
    along, across = (us - 80) * d[0] + (vs - 60) * d[1], (us - 80) * d[1] - (vs - 60) * d[0]
    mask[(np.abs(along) < 40) & (np.abs(across) < 10)] = True
    centroid = np.array([0.0, 0.0, 0.5])
    template, centre = _template(model)
    poses = blob_poses(mask, centroid, template, centre)
    assert len(poses) == 2
    kp = model.forward(np.array(poses)).keypoints
    for k in kp:  # the hand's keypoint centre sits behind the blob's centroid
        np.testing.assert_allclose(k.mean(axis=0), centroid + [0, 0, JOINT_DEPTH_BEHIND_SKIN_M], atol=1e-9)
    fingers = kp[:, 12, :2] - kp[:, 0, :2]  # wrist -> middle tip, image plane
    assert fingers[0] @ d > 0 and fingers[1] @ d < 0  # up along the axis first, then the other way
    assert abs(fingers[0] @ np.array([d[1], -d[0]])) < 0.1 * np.linalg.norm(fingers[0])


def test_blob_placement_of_a_round_blob_is_one_upright_pose(model):
    """A blob without a principal direction gives one pose, fingers up."""
    vs, us = np.mgrid[0:120, 0:160]
    mask = (us - 80) ** 2 + (vs - 60) ** 2 < 30 ** 2
    template, centre = _template(model)
    poses = blob_poses(mask, np.array([0.0, 0.0, 0.5]), template, centre)
    assert len(poses) == 1
    np.testing.assert_allclose(poses[0][QUAT], template[QUAT])


def _observation(mask):
    return Observation(skin=np.zeros(mask.shape, np.uint8), mask=mask,
                       depth_mm=np.where(mask, 500.0, 0.0).astype(np.float32), hand_found=True,
                       centroid_m=np.array([0.0, 0.0, 0.5]), bbox=(0, 0, mask.shape[1], mask.shape[0]))


def test_reaching_the_blob_end_moves_the_hand_along_its_axis_to_the_fingers_end(model):
    """A blob along the hand's axis (wrist -> middle MCP in the image) that runs 60 px beyond its fingers moves
    the hand about that far along the axis (the blob's end read as its 99th percentile), parallel to the image
    and with the same orientation and angles; a blob that ends at the fingers leaves it where it is."""
    k = Intrinsics(fx=500.0, fy=500.0, cx=319.5, cy=239.5)
    pose = named_pose("open-palm", (0.0, 0.1, 0.6))
    kp = model.forward(pose).keypoints[0]
    uv = k.project(kp)
    d = (uv[9] - uv[0]) / np.linalg.norm(uv[9] - uv[0])
    reach = (uv - uv[0]) @ d  # px along the axis from the wrist

    def capsule(beyond_px):  # pixels within 8 px of the axis from 40 px below the wrist to beyond the fingers
        vs, us = np.mgrid[0:480, 0:640]
        t = (us - uv[0, 0]) * d[0] + (vs - uv[0, 1]) * d[1]
        off = np.abs((us - uv[0, 0]) * d[1] - (vs - uv[0, 1]) * d[0])
        return (off <= 8) & (t >= -40) & (t <= reach.max() + beyond_px)

    for beyond, low, high in ((60, 55, 61), (0, -5, 1)):
        moved = reach_blob_end(pose, kp, capsule(beyond), k)
        shift_px = (moved[POS] - pose[POS])[:2] * k.fx / kp[:, 2].mean()
        assert low < shift_px @ d < high and abs(shift_px @ [d[1], -d[0]]) < 0.5
        assert moved[6] == pose[6] and np.array_equal(moved[QUAT], pose[QUAT]) and np.array_equal(moved[7:], pose[7:])


def test_forearm_cut_drops_skin_beyond_the_wrist_only():
    """Pixels farther than the margin beyond the wrist, along wrist -> middle MCP, leave S_O and D_O."""
    mask = np.ones((120, 160), bool)
    keypoints = np.zeros((21, 3))
    keypoints[:, 2] = 0.5
    keypoints[0, :2] = [0.0, 0.0]  # wrist at the image centre
    keypoints[9, :2] = [0.0, -0.05]  # middle MCP above it: the forearm is below
    out = cut_forearm(_observation(mask), keypoints, K, margin_m=0.01)
    margin_px = 0.01 * K.fx / 0.5
    rows = np.nonzero(out.mask.any(axis=1))[0]
    assert rows.max() == int(np.floor(K.cy + margin_px))
    assert np.all(out.depth_mm[rows.max() + 1:] == 0) and np.all(out.depth_mm[:rows.max() + 1] == 500.0)


def test_forearm_cut_inside_the_palm_with_a_negative_margin():
    """A negative margin puts the cut that far before the wrist, towards the fingers."""
    mask = np.ones((120, 160), bool)
    keypoints = np.zeros((21, 3))
    keypoints[:, 2] = 0.5
    keypoints[9, :2] = [0.0, -0.05]
    out = cut_forearm(_observation(mask), keypoints, K, margin_m=-0.005)
    rows = np.nonzero(out.mask.any(axis=1))[0]
    assert rows.max() == int(np.floor(K.cy - 0.005 * K.fx / 0.5))
    assert np.all(out.depth_mm[rows.max() + 1:] == 0)


def test_forearm_margin_moves_from_the_open_hand_to_the_fist_with_the_curl():
    """The cut's margin is the open hand's at curl 0, the fist's at curl 1 and beyond, linear between."""
    assert forearm_margin(0.0, -0.01, 0.005) == -0.01 and forearm_margin(-0.2, -0.01, 0.005) == -0.01
    assert forearm_margin(1.0, -0.01, 0.005) == 0.005 and forearm_margin(1.3, -0.01, 0.005) == 0.005
    assert np.isclose(forearm_margin(0.6, -0.01, 0.005), 0.4 * -0.01 + 0.6 * 0.005)
    assert forearm_margin(float(finger_curl(named_pose("fist"))), -0.01, 0.005) > 0.004  # a fist: beyond the wrist


def _forearm_observation(h=100, w=80):
    mask = np.ones((h, w), bool)
    mask[:, :5] = False
    return _observation(mask)


def test_forearm_cut_removes_the_pixels_beyond_the_wrist_along_either_axis():
    """Beyond the wrist by the margin along wrist -> middle MCP (pointing up, then right), S_O and D_O go and
    the rest is kept; the input is not changed."""
    intr = Intrinsics(fx=500.0, fy=500.0, cx=40.0, cy=50.0)
    # wrist at pixel (40, 60), middle MCP at (40, 30): the hand points up, the forearm lies below
    keypoints = np.zeros((21, 3))
    keypoints[:, 2] = 0.5
    keypoints[0, :2] = intr.backproject(np.array(40.0), np.array(60.0), np.array(0.5))[:2]
    keypoints[9, :2] = intr.backproject(np.array(40.0), np.array(30.0), np.array(0.5))[:2]
    assert np.allclose(intr.project(keypoints[[0, 9]]), [[40, 60], [40, 30]])
    obs = _forearm_observation()
    # margin 1 cm at 0.5 m = 10 pixels: rows v <= 70 stay, v > 70 (the forearm) go
    cut = cut_forearm(obs, keypoints, intr, 0.01)
    assert np.array_equal(cut.mask[:71], obs.mask[:71]) and not cut.mask[71:].any()
    assert np.array_equal(cut.depth_mm[:71], obs.depth_mm[:71]) and not cut.depth_mm[71:].any()
    assert cut.skin is obs.skin and cut.hand_found
    assert obs.mask[71:, 5:].all() and obs.depth_mm[71:, 5:].all()  # the input is not changed
    # the centre the loss test and a re-initialisation use is that of the hand left, not of the forearm cut off
    vs, us = np.nonzero(cut.depth_mm)
    assert np.allclose(cut.centroid_m, np.median(intr.backproject(us, vs, cut.depth_mm[vs, us] / 1e3), axis=0))
    # the same hand pointing right (MCP at (70, 60)): the columns u < 30 are beyond its wrist
    keypoints[9, :2] = intr.backproject(np.array(70.0), np.array(60.0), np.array(0.5))[:2]
    cut = cut_forearm(obs, keypoints, intr, 0.01)
    assert np.array_equal(cut.mask[:, 30:], obs.mask[:, 30:]) and not cut.mask[:, :30].any()


def test_a_start_is_cut_at_the_landmarks_wrist_only_when_they_were_found_with_open_fingers():
    """Without a previous pose, S_O is cut beyond the lifted landmarks' wrist by ``start_cut_m`` (as
    ``cut_forearm`` cuts at a pose's) when their fingers are open; landmarks not found, a wrist not lifted,
    curled fingers (a fist keeps its stub of arm), or ``start_cut`` off: no cut."""
    from handtrack_cli.landmarks import FrameLandmarks

    intr = Intrinsics(fx=500.0, fy=500.0, cx=40.0, cy=50.0)
    points = np.full((21, 3), 0.5)
    points[0] = intr.backproject(np.array(40.0), np.array(60.0), np.array(0.5))  # the wrist at pixel (40, 60)
    points[9] = intr.backproject(np.array(40.0), np.array(30.0), np.array(0.5))  # the middle MCP above it
    world = np.zeros((21, 3))  # the network's metric landmarks: four straight fingers, 2 cm segments
    for i, mcp in enumerate((5, 9, 13, 17)):
        world[mcp:mcp + 4] = [[0.02 * i, -0.08 - 0.02 * j, 0.0] for j in range(4)]
    flm = FrameLandmarks(intr.project(points), 0.95, 0.9, points, np.ones(21, bool), world, True, np.ones(21), 120.0)
    obs, tc = _forearm_observation(), TrackingConfig()
    cut = cut_at_landmarks(obs, flm, intr, tc)
    rows = 60 + int(round(tc.start_cut_m * intr.fx / 0.5))  # the last row kept
    assert np.array_equal(cut.mask[:rows + 1], obs.mask[:rows + 1]) and not cut.mask[rows + 1:].any()
    assert np.array_equal(cut.mask, cut_forearm(obs, points, intr, tc.start_cut_m).mask)
    unlifted = points.copy()
    unlifted[0] = np.nan
    fist = world.copy()
    fist[[8, 12, 16, 20]] = fist[[5, 9, 13, 17]] + [0.0, 0.0, 0.01]  # each tip folded back beside its MCP
    assert finger_straightness(fist) < 0.2
    for flm_, tc_ in ((None, tc), (dataclasses.replace(flm, found=False), tc),
                      (dataclasses.replace(flm, points_m=unlifted), tc), (dataclasses.replace(flm, world_m=fist), tc),
                      (flm, TrackingConfig(start_cut=False))):
        assert cut_at_landmarks(obs, flm_, intr, tc_) is obs


def test_forearm_cut_leaves_the_observation_when_it_cannot_tell():
    """A hand pointing at the camera, or a cut that would leave no skin, gives the observation back."""
    intr = Intrinsics(fx=500.0, fy=500.0, cx=40.0, cy=50.0)
    obs = _forearm_observation()
    keypoints = np.zeros((21, 3))
    keypoints[:, 2] = 0.5
    keypoints[9, 2] = 0.6  # the hand points at the camera: wrist and MCP project 4 pixels apart (< 10)
    keypoints[0, :2] = intr.backproject(np.array(40.0), np.array(60.0), np.array(0.5))[:2]
    keypoints[9, :2] = intr.backproject(np.array(40.0), np.array(64.0), np.array(0.6))[:2]
    assert cut_forearm(obs, keypoints, intr, 0.01) is obs
    # a wrist above the whole blob with the hand pointing up would leave no skin: keep all
    keypoints[0, :2] = intr.backproject(np.array(40.0), np.array(-40.0), np.array(0.5))[:2]
    keypoints[9, :2] = intr.backproject(np.array(40.0), np.array(-70.0), np.array(0.5))[:2]
    keypoints[9, 2] = 0.5
    assert cut_forearm(obs, keypoints, intr, 0.01) is obs
