"""The tracker's decisions, each a pure function of plain arrays (tested on their own).

* :func:`predict_pose` -- constant-velocity motion prediction from the last two poses;
* :func:`seed_swarm` -- a frame's initial swarm S_0 (thesis 3.5.2, appendix B amplitudes);
* :func:`track_lost` -- loss detection from the score and the model-to-blob distance;
* :func:`blob_poses` -- (re-)initialisation poses placed at the observed blob, along its axis;
* :func:`cut_forearm` -- the observation without the skin beyond the wrist;
* :func:`cut_at_landmarks` -- the same cut at the landmarks' wrist, on a frame without a previous pose;
* :func:`far_from_landmarks`, :func:`score_jumped` -- loss detection with learned landmarks (issue 16);
* :func:`orientation_poses` -- start poses at the blob in many orientations (no landmarks);
* :func:`reach_blob_end` -- a start pose moved along its axis until its fingers reach the blob's end.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..camera import Intrinsics
from ..config import TrackingConfig
from ..observe import Observation, robust_centre
from ..pose import MIDDLE_MCP, POS, QUAT, WRIST, finger_straightness, project_to_pose_space
from ..rotations import quat_from_axis_angle, quat_multiply, quaternion_to_matrix
from .pso import disturbed_copies

#: Joints sit about this far behind the skin that the blob's points lie on, metres.
JOINT_DEPTH_BEHIND_SKIN_M = 0.01
#: A blob is elongated (its principal axis means something) above this eigenvalue ratio.
ELONGATED_RATIO = 1.5
#: The blob's end along a direction: this percentile of its pixels' projections (robust to stray pixels).
BLOB_END_PERCENTILE = 99.0


def predict_pose(previous: np.ndarray, before: np.ndarray, model=None) -> np.ndarray:
    """Constant-velocity prediction (23,) ``2 previous - before``, projected into the pose space.

    ``previous``, ``before`` (23,): the poses of the last two tracked frames.
    ``before``'s quaternion is flipped onto ``previous``'s side of the
    quaternion sphere first (the same rotation), so the extrapolation does not
    pass through the opposite rotation. ``model`` supplies the joint limits.
    """
    prev, before = np.asarray(previous, np.float64).copy(), np.asarray(before, np.float64).copy()
    if np.dot(prev[QUAT], before[QUAT]) < 0:
        before[QUAT] = -before[QUAT]
    return project_to_pose_space(2.0 * prev - before, model)


def seed_swarm(pose: np.ndarray, particles: int, amplitudes: np.ndarray, spread: float,
               rng: np.random.Generator, model=None, predicted: np.ndarray | None = None) -> np.ndarray:
    """S_0 of a frame (particles, 23): ``pose`` first, then disturbed copies (3.5.2), projected.

    ``amplitudes`` (23,) the per-DOF disturbance amplitudes (appendix B),
    scaled by U[0, ``spread``] per copy. With a ``predicted`` pose it is the
    second particle and the centre of half of the disturbed copies.
    """
    p = int(particles)
    pose = np.asarray(pose, dtype=np.float64)
    if predicted is None:
        rows = [pose[None], disturbed_copies(pose, p - 1, amplitudes, spread, rng)]
    else:
        n_pred = (p - 2) // 2
        rows = [pose[None], predicted[None], disturbed_copies(predicted, n_pred, amplitudes, spread, rng),
                disturbed_copies(pose, p - 2 - n_pred, amplitudes, spread, rng)]
    return project_to_pose_space(np.vstack(rows), model)


def track_lost(score: float, model_centre_m: np.ndarray, blob_centre_m: np.ndarray | None,
               cfg: TrackingConfig) -> bool:
    """Whether the frame's best hypothesis says the track is lost.

    Lost when its score F exceeds ``cfg.loss_score`` or the centre of the
    model's keypoints (3,) lies more than ``cfg.loss_distance_m`` metres
    from the observed blob's centroid (3,) (None: no blob centre, not lost
    by distance).
    """
    if score > cfg.loss_score:
        return True
    if blob_centre_m is None:
        return False
    return float(np.linalg.norm(np.asarray(model_centre_m) - blob_centre_m)) > cfg.loss_distance_m


def blob_poses(mask: np.ndarray, centroid_m: np.ndarray, template: np.ndarray,
               template_centre_m: np.ndarray) -> list[np.ndarray]:
    """Poses (23,) of ``template`` placed at the blob and turned about the optical axis onto its axis.

    ``mask`` (H, W) bool: the blob (S_O); ``centroid_m`` (3,) its 3D
    centroid; ``template`` (23,) a pose with the wrist at the origin whose
    keypoint centre is ``template_centre_m`` (3,). For an elongated blob
    the fingers go along its principal axis, both directions (first the
    one pointing up in the image); otherwise one upright pose. The hand's
    centre goes :data:`JOINT_DEPTH_BEHIND_SKIN_M` behind the blob's centroid.
    """
    vs, us = np.nonzero(mask)
    angles = [0.0]
    if len(us) >= 3:
        pts = np.column_stack([us, vs]).astype(np.float64)
        cov = np.cov((pts - pts.mean(axis=0)).T)
        evals, evecs = np.linalg.eigh(cov)
        d = evecs[:, -1]
        if d[1] > 0:
            d = -d  # fingers up in the image first
        if evals[-1] > ELONGATED_RATIO * max(evals[0], 1e-9):
            a = float(np.arctan2(d[0], -d[1]))  # rotation taking image-up (0, -1) onto d
            angles = [a, a + np.pi]
    centre = np.array(centroid_m, copy=True)  # its own dtype, as the blob gives it
    centre[2] += JOINT_DEPTH_BEHIND_SKIN_M
    poses = []
    for a in angles:
        q = np.array([0.0, 0.0, np.sin(a / 2), np.cos(a / 2)])  # rotation by a about the optical axis
        rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1.0]])
        pose = np.array(template, dtype=np.float64)
        pose[QUAT] = q
        pose[POS] = centre - rz @ template_centre_m
        poses.append(pose)
    return poses


def cut_forearm(obs: Observation, keypoints: np.ndarray, intrinsics: Intrinsics, margin_m: float) -> Observation:
    """The observation without the skin beyond the wrist (a bare forearm), beyond the thesis.

    The hand model has no forearm, so forearm skin in S_O pulls the silhouette
    term towards the elbow. With the previous pose's keypoints (21, 3), pixels
    farther than ``margin_m`` beyond the wrist along the wrist -> middle MCP
    axis (measured in the image at the wrist's depth) leave S_O and D_O, and
    ``centroid_m`` becomes the centre of the D_O left (what the loss test and a
    re-initialisation compare the model with: an arm stub the isolation kept
    drags the whole blob's centre down the arm, most as the hand turns edge-on);
    a negative ``margin_m`` puts the cut that far inside the palm (so a wrist
    that slid down the arm is not kept there by the stub the cut leaves).
    Nothing is cut when the axis points at the camera (shorter than 10 pixels).
    The work is done in ``obs.bbox``, where S_O and D_O lie (the whole image without one).
    """
    uv = intrinsics.project(keypoints[[0, 9]])
    axis = uv[1] - uv[0]
    length = float(np.hypot(*axis))
    if length < 10.0 or keypoints[0, 2] <= 0:
        return obs
    axis /= length
    margin_px = margin_m * intrinsics.fx / keypoints[0, 2]
    h, w = obs.mask.shape
    x0, y0, x1, y1 = obs.bbox if obs.bbox is not None else (0, 0, w, h)
    box = (slice(y0, y1), slice(x0, x1))
    along = ((np.arange(x0, x1)[None, :] - uv[0, 0]) * axis[0] + (np.arange(y0, y1)[:, None] - uv[0, 1]) * axis[1])
    keep = along >= -margin_px
    kept = obs.mask[box] & keep
    if not kept.any():
        return obs
    mask, depth_mm = np.zeros_like(obs.mask), np.zeros_like(obs.depth_mm)
    mask[box] = kept
    depth_mm[box] = np.where(keep, obs.depth_mm[box], np.float32(0.0))
    vs, us = np.nonzero(depth_mm[box])
    centre = robust_centre(intrinsics.backproject(us + x0, vs + y0, depth_mm[box][vs, us].astype(np.float64) * 1e-3))
    return dataclasses.replace(obs, mask=mask, depth_mm=depth_mm,
                               centroid_m=obs.centroid_m if centre is None else centre)


def cut_at_landmarks(obs: Observation, flm, intrinsics: Intrinsics, tc: TrackingConfig) -> Observation:
    """The observation of a frame without a previous pose (a start, a re-initialisation) cut beyond the
    landmarks' wrist (:func:`cut_forearm` with the lifted landmarks ``flm.points_m`` as the keypoints, at
    ``tc.start_cut_m``), when ``tc`` (the tracking configuration) has ``start_cut``, the landmarks ``flm``
    (or None) were found with the wrist and the middle MCP lifted, and their fingers are open (the
    :func:`~handtrack_cli.pose.finger_straightness` of the network's metric landmarks ``flm.world_m`` at
    least ``tc.start_cut_straightness``); else ``obs`` as it is. The depth's wrist cut (the candidate's
    width profile) leaves a stub of arm where the wrist is no neck; a fist is left its stub, as the
    forearm cut leaves it one (:func:`forearm_margin`): cut, it has nothing to hold the model to it."""
    if not tc.start_cut or flm is None or not flm.found or not np.isfinite(flm.points_m[[WRIST, MIDDLE_MCP]]).all():
        return obs
    if not finger_straightness(flm.world_m) >= tc.start_cut_straightness:  # (NaN landmarks: no cut either)
        return obs
    return cut_forearm(obs, flm.points_m, intrinsics, tc.start_cut_m)


def forearm_margin(curl: float, open_m: float, fist_m: float) -> float:
    """:func:`cut_forearm`'s margin, metres, for a previous pose whose fingers are ``curl`` closed
    (:func:`~handtrack_cli.pose.finger_curl`, clipped to 0..1): ``open_m`` for an open hand, ``fist_m`` for
    a fist, linear between. A fist has no fingers reaching away from the cut to hold the model, so a cut
    inside its palm lets the model slide up the hand frame after frame (robust suite, fist-start-random:
    the tracked wrist 44 mm up the palm by frame 27 with the cut 1 cm inside it)."""
    c = min(max(float(curl), 0.0), 1.0)
    return (1.0 - c) * open_m + c * fist_m


def far_from_landmarks(keypoints_m: np.ndarray, intrinsics: Intrinsics, landmarks_uv: np.ndarray,
                       weights: np.ndarray, hand_size_px: float, threshold: float) -> bool:
    """Whether the model's keypoints (21, 3) m project far from confident landmarks (21, 2) pixels:
    the median distance over landmarks with ``weights`` > 0, in units of the hand's size in pixels,
    above ``threshold``. False when no landmark has weight."""
    use = np.asarray(weights) > 0
    if not use.any():
        return False
    uv = intrinsics.project(np.asarray(keypoints_m, dtype=np.float64))
    d = np.linalg.norm(uv - landmarks_uv, axis=1)[use] / max(float(hand_size_px), 1.0)
    return float(np.median(d)) > threshold


def score_jumped(score: float, recent_scores, ratio: float, margin: float = 0.12) -> bool:
    """Whether a frame's score F jumped against the last tracked frames': above ``ratio`` times their
    median and at least ``margin`` above it (needs three of them; ``ratio`` 0 = never)."""
    recent = list(recent_scores)
    if ratio <= 0 or len(recent) < 3:
        return False
    typical = float(np.median(recent))
    return score > ratio * typical and score - typical > margin


def orientation_poses(poses: list[np.ndarray], centre_m: np.ndarray, rolls: int) -> list[np.ndarray]:
    """Each pose (23,) rolled about the hand's long axis by ``rolls`` evenly spaced angles (0, 360 /
    ``rolls``, ... degrees: 0 and 180 = palm towards and away when ``rolls`` is even), about ``centre_m``
    (3,): ``rolls`` poses per input, the joint angles kept."""
    out = []
    centre = np.asarray(centre_m, dtype=np.float64)
    for base in poses:
        base = np.asarray(base, dtype=np.float64)
        axis = quaternion_to_matrix(base[QUAT])[:, 1]  # the hand's long axis (towards the wrist)
        for roll in 2.0 * np.pi * np.arange(rolls) / rolls:
            q = quat_from_axis_angle(axis, roll)
            r = quaternion_to_matrix(q)
            pose = base.copy()
            pose[POS] = centre + r @ (base[POS] - centre)
            pose[QUAT] = quat_multiply(q, base[QUAT])
            out.append(pose)
    return out


def reach_blob_end(pose: np.ndarray, keypoints_m: np.ndarray, mask: np.ndarray, intrinsics: Intrinsics
                   ) -> np.ndarray:
    """``pose`` (23,) moved parallel to the image plane along its long axis (wrist -> middle MCP in the
    image) until its farthest keypoint in that direction reaches the blob's end there.

    ``keypoints_m`` (21, 3) are ``pose``'s, ``mask`` (H, W) bool the blob. The end is the
    :data:`BLOB_END_PERCENTILE` percentile of the blob's pixels projected on the direction, so a blob
    that runs on down the forearm (no neck at the wrist to cut at) does not pull the hand off its
    fingers. The shift in pixels becomes metres at the keypoints' mean depth.
    """
    out = np.asarray(pose, dtype=np.float64).copy()
    uv = intrinsics.project(keypoints_m)
    d = uv[MIDDLE_MCP] - uv[WRIST]
    norm = float(np.hypot(d[0], d[1]))
    vs, us = np.nonzero(mask)
    if norm < 1e-6 or len(us) == 0:
        return out
    d = d / norm
    shift_px = float(np.percentile(us * d[0] + vs * d[1], BLOB_END_PERCENTILE)) - float(np.max(uv @ d))
    z = float(np.mean(keypoints_m[:, 2]))
    out[POS] += (shift_px * d[0] * z / intrinsics.fx, shift_px * d[1] * z / intrinsics.fy, 0.0)
    return out
