"""The landmark stage of the tracker: one frame's landmarks, lifted, and the poses they suggest.

Per frame, :meth:`LandmarkStage.observe` (on a frame without colour: on a
shaded picture of the depth, :mod:`.depth_picture`) blacks out everything off the
observation's hand mask (dilated; a skin-coloured ball beside the hand is
otherwise read as its thumb), crops the hand (from the previous
frame's landmarks when they were confident, else from the observation's skin
blob, both directions of its axis), runs the network, keeps the crop with
the highest presence, lifts the landmarks by the frame's depth and returns
:class:`FrameLandmarks` (landmarks, presence, handedness, lifted 3D points,
the weights of the landmark term and the hand's size in pixels).
:meth:`LandmarkStage.initial_poses` fits the hand model to the lifted
points by inverse kinematics from a few starts and returns the fitted poses,
best first, with the scale each fit suggests.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..timing import StageTimer
from .depth_picture import depth_picture
from .energy import KEYPOINT_WEIGHTS
from .ik import fit_pose, rigid_start
from .lifting import lift_landmarks
from .network import LandmarkNetwork, crop_from_landmarks, crop_from_mask

#: Landmarks with a 3D point needed before the pose is fitted to them.
MIN_LIFTED = 10

#: Residual (m) at which a landmark's weight in the robust refit of the inverse kinematics halves.
ROBUST_SCALE_M = 0.012

#: Joint-angle starts of the inverse kinematics (fractions of each angle's upper limit): open, half
#: closed, nearly closed.
_START_CURLS = (0.0, 0.4, 0.8)


@dataclass
class FrameLandmarks:
    """The landmarks of one frame.

    ``uv`` (21, 2) pixels; ``presence``; ``right`` (probability of a right
    hand); ``points_m`` (21, 3) lifted joint centres, camera frame, metres;
    ``measured`` (21,) bool (depth from the sensor, not from the network);
    ``world_m`` (21, 3) the network's metric landmarks; ``found``: presence
    at least the configured minimum; ``weights`` (21,) of the landmark term
    (presence times :data:`KEYPOINT_WEIGHTS`, 0 when not found);
    ``hand_size_px`` the hand's length in pixels at its depth; ``from_depth``:
    read off the shaded depth (:mod:`.depth_picture`), not colour, so
    ``right`` says little (a flat hand's palm and back look alike there).
    :attr:`liftable`: at least :data:`MIN_LIFTED` landmarks have a 3D point (the fit needs them).
    """

    uv: np.ndarray
    presence: float
    right: float
    points_m: np.ndarray
    measured: np.ndarray
    world_m: np.ndarray
    found: bool
    weights: np.ndarray
    hand_size_px: float
    from_depth: bool = False

    @property
    def liftable(self) -> bool:
        return self.found and int(np.isfinite(self.points_m).all(axis=1).sum()) >= MIN_LIFTED


def _blackout_box(mask: np.ndarray, margin: float) -> tuple[tuple[slice, slice], int]:
    """The box (rows, columns) of ``mask`` (H, W) bool grown by ``margin`` times its extent (the longer
    side of its box, pixels), and that growth in pixels."""
    h, w = mask.shape
    u0, v0, bw, bh = cv2.boundingRect(np.ascontiguousarray(mask, dtype=bool).view(np.uint8))  # its box
    r = int(np.ceil(margin * max(bw - 1, bh - 1)))
    return (slice(max(0, v0 - r), min(h, v0 + bh + r)), slice(max(0, u0 - r), min(w, u0 + bw + r))), r


def blacked_out(rgb: np.ndarray, mask: np.ndarray, margin: float) -> np.ndarray:
    """``rgb`` (H, W, 3) uint8 with every pixel farther than ``margin`` times the extent of ``mask``
    (H, W) bool (the longer side of its box, pixels) from the mask set to black."""
    box, r = _blackout_box(mask, margin)
    near = cv2.distanceTransform((~mask[box]).view(np.uint8), cv2.DIST_L2, 3) <= r
    out = np.zeros_like(rgb)
    np.copyto(out[box], rgb[box], where=near[..., None])
    return out


def hand_far_m(depth_mm: np.ndarray, mask: np.ndarray) -> float:
    """The far end of the hand's depth, metres: the 99th percentile of ``depth_mm`` (H, W) mm over the
    measured pixels of ``mask`` (H, W) bool (NaN when none is measured)."""
    d = depth_mm[mask]
    d = d[d > 0]
    return float(np.percentile(d, 99.0)) * 0.001 if len(d) else float("nan")


def network_picture(cfg, intrinsics, rgb: np.ndarray | None, depth_mm: np.ndarray, mask: np.ndarray | None
                    ) -> np.ndarray | None:
    """What the network is shown of a frame, (H, W, 3) uint8 RGB: ``rgb``, or without colour (``rgb`` None)
    the :func:`~handtrack_cli.landmarks.depth_picture.depth_picture` of ``depth_mm`` (H, W) mm, blacked out
    off the hand mask ``mask`` (H, W) bool (``cfg``: the ``landmarks`` section; ``blackout``). None for a
    frame without colour when ``cfg.depth_picture`` is off or there is no mask with measured depth."""
    has_mask = mask is not None and mask.any()
    if rgb is None:  # no colour (a depth-only session): the depth surface, shaded
        if not cfg.depth_picture or not has_mask:
            return None
        box = _blackout_box(mask, cfg.blackout_margin)[0]  # all of the mask, and what the blackout keeps
        far = hand_far_m(depth_mm[box], mask[box])
        if not np.isfinite(far):
            return None
        rgb = depth_picture(depth_mm, intrinsics, far, box if cfg.blackout else None)
    if cfg.blackout and has_mask:
        rgb = blacked_out(rgb, mask, cfg.blackout_margin)
    return rgb


class LandmarkStage:
    """Runs the landmark network on the frames of one session (``cfg``: the ``landmarks`` section)."""

    def __init__(self, cfg, intrinsics, network: LandmarkNetwork | None = None):
        self.cfg = cfg
        self.intrinsics = intrinsics
        self.network = network or LandmarkNetwork(threads=cfg.threads, model_dir=cfg.model_dir or None)
        self.previous_uv: np.ndarray | None = None
        self.clock = StageTimer(("landmarks", "ik"))  # seconds: network + lifting, inverse kinematics

    def reset(self) -> None:
        """Forget the previous frame's landmarks (the next crop comes from the blob)."""
        self.previous_uv = None

    def observe(self, rgb: np.ndarray, depth_mm: np.ndarray, mask: np.ndarray | None,
                hand_length_m: float, hint_uv: np.ndarray | None = None) -> FrameLandmarks | None:
        """The landmarks of a frame: ``rgb`` (H, W, 3) uint8, ``depth_mm`` (H, W) the frame's depth in mm,
        ``mask`` (H, W) bool the hand blob (or None), ``hand_length_m`` the model's wrist-to-middle-tip
        length, ``hint_uv`` (21, 2) the tracked model's projected keypoints (the crop when given; else the
        previous call's landmarks when confident; else the blob). ``rgb`` None (no colour: a depth-only
        session): the network sees :func:`~handtrack_cli.landmarks.depth_picture.depth_picture` of the
        hand's depth (``landmarks.depth_picture``; off: None). None when there is nothing to crop."""
        with self.clock("landmarks"):
            return self._observe(rgb, depth_mm, mask, hand_length_m, hint_uv)

    def _observe(self, rgb, depth_mm, mask, hand_length_m, hint_uv):
        c = self.cfg
        from_depth = rgb is None
        rgb = network_picture(c, self.intrinsics, rgb, depth_mm, mask)
        if rgb is None:
            return None
        lm = None
        previous = hint_uv if hint_uv is not None else self.previous_uv
        if previous is not None and np.isfinite(previous).all():
            lm = self.network.detect(rgb, [crop_from_landmarks(previous, c.crop_scale)])
        if (lm is None or lm.presence[0] < c.min_presence) and mask is not None and mask.any():
            blob = self.network.detect_refined(rgb, crop_from_mask(mask, c.crop_scale), c.crop_scale)
            if lm is None or (len(blob) and blob.presence.max() > lm.presence[0]):
                lm = blob
        if lm is None or len(lm) == 0:
            self.previous_uv = None
            return None
        lm = lm.best()
        uv, presence = lm.uv[0], float(lm.presence[0])
        found = presence >= c.min_presence
        self.previous_uv = uv if found else None
        points, measured = lift_landmarks(uv, lm.z_px[0], depth_mm, self.intrinsics, window_m=c.lift_window_m)
        z = np.nanmedian(points[:, 2]) if np.isfinite(points).any() else np.nan
        size_px = float(hand_length_m * self.intrinsics.fx / z) if np.isfinite(z) and z > 0 else float(
            np.ptp(uv, axis=0).max())
        weights = presence * KEYPOINT_WEIGHTS if found else np.zeros(21)
        return FrameLandmarks(uv, presence, float(lm.right[0]), points, measured, lm.world_m[0], found, weights,
                              size_px, from_depth)

    def initial_poses(self, model, flm: FrameLandmarks, fit_scale: bool = False
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Poses (V, 23) fitted to the lifted landmarks from V starts, best (lowest RMS) first, with the
        scale (V,) relative to ``model`` each fit suggests (1 without ``fit_scale``) and the RMS (V,) m."""
        with self.clock("ik"):
            return self._initial_poses(model, flm, fit_scale)

    def tracking_pose(self, model, flm: FrameLandmarks, previous: np.ndarray) -> np.ndarray:
        """The pose (23,) fitted to the lifted landmarks from ``previous`` (23,), the last frame's pose (its
        joint angles are the fit's prior), in ``track_fit_iterations`` steps: a particle of the frame's swarm."""
        with self.clock("ik"):
            return self._robust_fit(model, flm, np.asarray(previous, dtype=np.float64)[None], False, 1.0,
                                    self.cfg.track_fit_iterations).poses[0]

    def fingers_on_palm(self, model, flm: FrameLandmarks, pose: np.ndarray) -> np.ndarray:
        """``pose`` (23,) with its joint angles fitted to the lifted landmarks and its orientation and wrist
        held, in ``track_fit_iterations`` steps and a robust refit: the landmarks' fingers on the tracked
        palm. A fist's lifted knuckles can lie centimetres off the hand's surface while its fingertips are
        right, and the whole-hand fit follows the knuckles."""
        with self.clock("ik"):
            return self._robust_fit(model, flm, np.asarray(pose, dtype=np.float64)[None], False, 1.0,
                                    self.cfg.track_fit_iterations, hold_placement=True).poses[0]

    def _initial_poses(self, model, flm: FrameLandmarks, fit_scale: bool):
        starts, scales = [], []
        for curl in _START_CURLS:
            pose, s = rigid_start(model, flm.points_m, curl * model.upper[7:], with_scale=fit_scale)
            starts.append(pose)
            scales.append(s)
        r = self._robust_fit(model, flm, np.array(starts), fit_scale, np.array(scales), self.cfg.ik_iterations)
        order = np.argsort(r.rms_m, kind="stable")
        return r.poses[order], r.scales[order], r.rms_m[order]

    def _robust_fit(self, model, flm: FrameLandmarks, starts: np.ndarray, fit_scale: bool, scales,
                    iterations: int, hold_placement: bool = False):
        """The inverse kinematics from ``starts`` (V, 23), then one robust refit, ``iterations`` steps each
        (``hold_placement``: :func:`~handtrack_cli.landmarks.ik.fit_pose`'s)."""
        r = fit_pose(model, flm.points_m, starts, weights=KEYPOINT_WEIGHTS, fit_scale=fit_scale,
                     initial_scale=scales, iterations=iterations, hold_placement=hold_placement)
        # robust refit (one IRLS step, Cauchy weights): a landmark the hand model cannot reach (the
        # network's thumb on an unusual hand, a lifted point on the wrong surface) loses its pull
        c = ROBUST_SCALE_M
        weights = KEYPOINT_WEIGHTS / (1.0 + (np.nan_to_num(r.errors_m, nan=0.0) / c) ** 2)
        return fit_pose(model, flm.points_m, r.poses, weights=weights, fit_scale=fit_scale, initial_scale=r.scales,
                        iterations=iterations, hold_placement=hold_placement)
