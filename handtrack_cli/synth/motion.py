"""synth.motion."""

from __future__ import annotations

from typing import Callable, Iterable

import numpy as np

from ..camera import Intrinsics
from ..errors import ConfigError
from ..model.hand import HandModel
from ..pose import (
    ANGLES,
    FINGER_AA,
    FINGER_MCP,
    FINGER_PIP,
    POS,
    QUAT,
    THUMB_CMC_AA,
    THUMB_CMC_FE,
    THUMB_FE,
    THUMB_IP_FE,
    THUMB_MCP_FE,
    named_pose,
    project_to_pose_space,
)
from ..rotations import (
    quat_from_axis_angle,
    quat_multiply,
    quat_slerp,
    quaternion_to_matrix,
)

MOTIONS = ("wave", "fist", "rotate", "pinch", "count", "static", "random")

def rotate_poses_about(poses: np.ndarray, pivot: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """Rotate whole hands rigidly about a camera-frame point.

    ``poses`` (..., 23), ``pivot`` (3,) metres, ``rotation`` (..., 4) quaternion in
    the camera frame -> (..., 23): orientation ``rotation * q``, wrist
    ``pivot + R (t - pivot)``; joint angles unchanged.
    """
    poses = np.array(poses, dtype=np.float64)
    rot = np.broadcast_to(np.asarray(rotation, dtype=np.float64), poses.shape[:-1] + (4,))
    r = quaternion_to_matrix(rot)
    pivot = np.asarray(pivot, dtype=np.float64)
    poses[..., POS] = pivot + np.einsum("...ij,...j->...i", r, poses[..., POS] - pivot)
    poses[..., QUAT] = quat_multiply(rot, poses[..., QUAT])
    return poses


# ============================================================================================
# Minimum-jerk interpolation between key poses
# ============================================================================================

def minimum_jerk(s: np.ndarray) -> np.ndarray:
    """Minimum-jerk profile ``10 s^3 - 15 s^4 + 6 s^5`` of normalised time ``s`` (clipped to [0, 1]).

    Flash & Hogan (1985): the point-to-point movement that minimises the
    integrated squared jerk; velocity and acceleration are zero at both ends,
    peak velocity is 1.875 x the mean at ``s = 0.5``. Shape preserved.
    """
    s = np.clip(np.asarray(s, dtype=np.float64), 0.0, 1.0)
    return s * s * s * (10.0 + s * (-15.0 + 6.0 * s))


def interpolate_poses(key_times_s: np.ndarray, key_poses: np.ndarray, times_s: np.ndarray) -> np.ndarray:
    """Poses (N, 23) at ``times_s`` (N,) seconds on a minimum-jerk path through key poses.

    ``key_times_s`` (K,) strictly increasing seconds, ``key_poses`` (K, 23). Between
    keys k and k+1 every component follows :func:`minimum_jerk`; the orientation
    is slerped (:func:`quat_slerp`), the rest blended linearly. Before the first
    key the first pose holds, after the last key the last one.
    """
    key_times_s = np.asarray(key_times_s, dtype=np.float64)
    key_poses = np.asarray(key_poses, dtype=np.float64)
    times_s = np.asarray(times_s, dtype=np.float64)
    if key_poses.ndim != 2 or key_poses.shape[1] != 23 or len(key_times_s) != len(key_poses):
        raise ValueError(f"want (K,) key times and (K, 23) key poses, got {key_times_s.shape}, {key_poses.shape}")
    if len(key_times_s) == 1:
        return np.repeat(key_poses, len(times_s), axis=0)
    if np.any(np.diff(key_times_s) <= 0):
        raise ValueError("key times must be strictly increasing")
    k = np.clip(np.searchsorted(key_times_s, times_s, side="right") - 1, 0, len(key_times_s) - 2)
    s = minimum_jerk((times_s - key_times_s[k]) / (key_times_s[k + 1] - key_times_s[k]))
    a, b = key_poses[k], key_poses[k + 1]
    out = a + (b - a) * s[:, None]
    out[:, QUAT] = quat_slerp(a[:, QUAT], b[:, QUAT], s)
    return out


class KeySchedule:
    """Key poses in time: :meth:`move` to a pose over some seconds, :meth:`hold` it."""

    def __init__(self, start: np.ndarray):
        self.times = [0.0]
        self.poses = [np.asarray(start, dtype=np.float64).copy()]

    @property
    def end_s(self) -> float:
        return self.times[-1]

    def move(self, pose: np.ndarray, seconds: float) -> "KeySchedule":
        self.times.append(self.times[-1] + float(seconds))
        self.poses.append(np.asarray(pose, dtype=np.float64).copy())
        return self

    def hold(self, seconds: float) -> "KeySchedule":
        return self.move(self.poses[-1], seconds) if seconds > 0 else self

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """(K,) key times in seconds and (K, 23) key poses."""
        return np.array(self.times), np.stack(self.poses)


# ============================================================================================
# Key poses (articulations) of the hand
# ============================================================================================

def flexion(fraction: np.ndarray, index: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """Flexion angles (rad) at ``fraction`` (0 = extended, 1 = fully flexed) of the limits of ``index``."""
    return lower[index] + np.asarray(fraction, dtype=np.float64) * (upper[index] - lower[index])


def fist_pose(open_pose: np.ndarray, model: HandModel, extended: Iterable[int] = ()) -> np.ndarray:
    """The hand model's named ``fist`` articulation on ``open_pose``'s orientation and position.

    ``extended``: fingers (0 index .. 3 little) kept as in ``open_pose``, as
    when counting. Angles projected into ``model``'s limits.
    """
    pose = np.array(open_pose, dtype=np.float64)
    pose[ANGLES] = named_pose("fist")[ANGLES]
    for f in extended:
        for idx in (FINGER_AA, FINGER_MCP, FINGER_PIP):
            pose[idx[f]] = open_pose[idx[f]]
    return project_to_pose_space(pose, model)


def pinch_pose(model, open_pose: np.ndarray) -> np.ndarray:
    """Thumb tip on index tip: the index half flexed, the thumb angles that bring its tip nearest.

    The thumb's four angles are searched on a grid within the static limits
    (every candidate through one ``model.forward`` call), then on a finer grid
    around the best; middle, ring and little fingers relax slightly.
    """
    lower, upper = np.asarray(model.lower, dtype=np.float64), np.asarray(model.upper, dtype=np.float64)
    base = np.array(open_pose, dtype=np.float64)
    base[FINGER_MCP] = flexion(np.array([0.45, 0.2, 0.2, 0.2]), FINGER_MCP, lower, upper)
    base[FINGER_PIP] = flexion(np.array([0.35, 0.15, 0.15, 0.15]), FINGER_PIP, lower, upper)
    thumb = np.array([THUMB_CMC_AA, THUMB_CMC_FE, THUMB_MCP_FE, THUMB_IP_FE])
    lo, hi = lower[thumb], upper[thumb]
    centre, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    for steps in (9, 7, 7):
        axes = [np.linspace(c - h, c + h, steps) for c, h in zip(centre, half)]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 4)
        grid = np.clip(grid, lo, hi)
        cand = np.repeat(base[None], len(grid), axis=0)
        cand[:, thumb] = grid
        kp = model.forward(cand).keypoints
        gap = np.linalg.norm(kp[:, 4] - kp[:, 8], axis=-1)
        best = grid[int(np.argmin(gap))]
        centre, half = best, half * (2.0 / (steps - 1))
    base[thumb] = best
    return base


def open_pose(model, distance_m: float, intrinsics: Intrinsics, width: int, height: int) -> np.ndarray:
    """The open palm facing the camera, its keypoint centroid on the ray of the image centre.

    Identity orientation and the hand model's named ``open-palm`` angles
    (fingers extended, slightly spread), projected into the limits: fingers up,
    thumb out (the hand-local frame of formats.md 2). The centroid of
    the 21 keypoints lies at depth ``distance_m`` on the ray through pixel
    ((W-1)/2, (H-1)/2).
    """
    pose = np.zeros(23)
    pose[3] = 1.0
    pose[6] = distance_m
    pose[ANGLES] = named_pose("open-palm")[ANGLES]
    pose = project_to_pose_space(pose, model)
    centroid = model.forward(pose[None]).keypoints[0].mean(axis=0)
    target = intrinsics.backproject((width - 1) / 2.0, (height - 1) / 2.0, distance_m)
    pose[POS] += target - centroid
    return pose


# ============================================================================================
# Motions
# ============================================================================================

def _hand_axes(pose: np.ndarray) -> np.ndarray:
    """(3, 3) camera-frame columns of the hand-local x (thumb side), y (towards the wrist), z (into the palm)."""
    return quaternion_to_matrix(pose[QUAT])


def _wave(s: KeySchedule, p0: np.ndarray, until: float, **_) -> None:
    """Side-to-side waving: +-25 deg about the palm normal, pivot 10 cm down the forearm."""
    axes = _hand_axes(p0)
    pivot = p0[POS] + 0.10 * axes[:, 1]
    side = [rotate_poses_about(p0, pivot, quat_from_axis_angle(axes[:, 2], np.radians(a))) for a in (25.0, -25.0)]
    s.hold(0.3).move(side[0], 0.25)
    while s.end_s < until:
        s.move(side[1], 0.45).hold(0.05).move(side[0], 0.45).hold(0.05)


def _fist(s: KeySchedule, p0: np.ndarray, until: float, model, **_) -> None:
    """Open palm -> fist -> open palm, 0.7 s each way (peak MCP flexion speed about 230 deg/s)."""
    fist = fist_pose(p0, model)
    s.hold(0.4)
    while s.end_s < until:
        s.move(fist, 0.7).hold(0.3).move(p0, 0.7).hold(0.4)


def _rotate(s: KeySchedule, p0: np.ndarray, until: float, mirror: float, **_) -> None:
    """The palm turning towards edge-on (85 deg about the hand's long axis) and back: the thesis's failure case."""
    axes = _hand_axes(p0)
    edge = rotate_poses_about(p0, p0[POS], quat_from_axis_angle(axes[:, 1], np.radians(85.0) * mirror))
    s.hold(0.4)
    while s.end_s < until:
        s.move(edge, 1.0).hold(0.3).move(p0, 1.0).hold(0.4)


def _pinch(s: KeySchedule, p0: np.ndarray, until: float, model, **_) -> None:
    """Thumb and index tips meet and part, 0.8 s each way."""
    pinch = pinch_pose(model, p0)
    s.hold(0.3)
    while s.end_s < until:
        s.move(pinch, 0.8).hold(0.4).move(p0, 0.8).hold(0.3)


def _count(s: KeySchedule, p0: np.ndarray, until: float, model, **_) -> None:
    """Counting: close to a fist, then index, middle, ring, little and thumb extend one by one (0.6 s each,
    peak PIP extension about 330 deg/s)."""
    steps = [fist_pose(p0, model, extended=range(k)) for k in range(5)]
    s.hold(0.3)
    while s.end_s < until:
        s.move(steps[0], 0.6).hold(0.3)
        for pose in steps[1:]:
            s.move(pose, 0.6).hold(0.35)
        s.move(p0, 0.6).hold(0.4)


def _static(s: KeySchedule, p0: np.ndarray, **_) -> None:
    """The open palm held still (for jitter): one key, no motion."""


def _random(s: KeySchedule, p0: np.ndarray, until: float, model, lower, upper, rng: np.random.Generator,
            **_) -> None:
    """A smooth random walk in the pose space within natural limits.

    Every 0.5-1.0 s a new key pose: a bounded random step (reflected at the
    bounds) of the orientation (yaw +-55 deg, pitch and roll +-35 deg from
    facing the camera; steps up to 25 deg), the wrist position (+-8 cm across,
    +-6 cm vertically, +-15 cm in depth; steps up to 5 cm), one curl per finger
    (steps up to 0.45 of the range) with small per-joint deviations, and the
    abductions (within 60 % of their limits); held 0-0.3 s.
    """
    def reflect(x, lo, hi):
        span = hi - lo
        y = np.mod(x - lo, 2 * span)
        return lo + np.where(y > span, 2 * span - y, y)

    axes = _hand_axes(p0)
    euler, euler_lim = np.zeros(3), np.radians([35.0, 55.0, 35.0])   # pitch (x), yaw (y), roll (z)
    offset, offset_lim = np.zeros(3), np.array([0.08, 0.06, 0.15])
    curl = np.zeros(5)   # thumb, index, middle, ring, little
    aa = np.zeros(5)
    aa_idx = np.concatenate([[THUMB_CMC_AA], FINGER_AA])
    aa_lo, aa_hi = 0.6 * lower[aa_idx], 0.6 * upper[aa_idx]
    z0 = p0[6]
    offset_lo = np.array([-offset_lim[0], -offset_lim[1], max(-offset_lim[2], 0.45 - z0)])
    offset_hi = np.array([offset_lim[0], offset_lim[1], min(offset_lim[2], 0.75 - z0)])
    s.hold(0.3)
    while s.end_s < until:
        euler = reflect(euler + rng.uniform(-1, 1, 3) * np.radians(25.0), -euler_lim, euler_lim)
        offset = reflect(offset + rng.uniform(-1, 1, 3) * 0.05, offset_lo, offset_hi)
        curl = reflect(curl + rng.uniform(-1, 1, 5) * 0.45, 0.0, 0.95)
        aa = reflect(aa + rng.uniform(-1, 1, 5) * 0.5 * (aa_hi - aa_lo), aa_lo, aa_hi)
        pose = p0.copy()
        pose[aa_idx] = aa
        # each joint deviates a little from its finger's curl
        pose[FINGER_MCP] = flexion(np.clip(curl[1:] + rng.normal(0.0, 0.08, 4), 0, 1), FINGER_MCP, lower, upper)
        pose[FINGER_PIP] = flexion(np.clip(curl[1:] + rng.normal(0.0, 0.08, 4), 0, 1), FINGER_PIP, lower, upper)
        pose[THUMB_FE] = flexion(np.clip(curl[0] + rng.normal(0.0, 0.08, 3), 0, 1), THUMB_FE, lower, upper)
        pose = project_to_pose_space(pose, model)
        q = quat_multiply(quat_from_axis_angle(axes[:, 2], euler[2]),
                          quat_multiply(quat_from_axis_angle(axes[:, 1], euler[1]),
                                        quat_from_axis_angle(axes[:, 0], euler[0])))
        pose = rotate_poses_about(pose, p0[POS], q)
        pose[POS] += offset
        s.move(pose, rng.uniform(0.5, 1.0)).hold(rng.uniform(0.0, 0.3))


_MOTION_BUILDERS: dict[str, Callable] = {
    "wave": _wave, "fist": _fist, "rotate": _rotate, "pinch": _pinch,
    "count": _count, "static": _static, "random": _random,
}


def motion_keys(motion: str, duration_s: float, start_pose: np.ndarray, model,
                rng: np.random.Generator, mirror: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Key times (K,) s and key poses (K, 23) of ``motion`` covering ``duration_s``; key 0 is ``start_pose``.

    ``mirror`` is -1 for a left hand (turns that depend on the side mirror).
    """
    if motion not in _MOTION_BUILDERS:
        raise ConfigError(f"unknown motion {motion!r} (choose from {', '.join(MOTIONS)})")
    builder = _MOTION_BUILDERS[motion]
    lower, upper = np.asarray(model.lower, dtype=np.float64), np.asarray(model.upper, dtype=np.float64)
    s = KeySchedule(start_pose)
    builder(s, np.asarray(start_pose, dtype=np.float64), until=duration_s, lower=lower, upper=upper, model=model,
            rng=rng, mirror=mirror)
    return s.arrays()


def motion_poses(motion: str, frames: int, fps: float, start_pose: np.ndarray, model,
                 rng: np.random.Generator, mirror: float = 1.0) -> np.ndarray:
    """Ground-truth poses (frames, 23) of ``motion`` sampled at ``fps``, starting at ``start_pose``.

    Quaternions are unit length; joint angles within the model's limits (the
    minimum-jerk blend of poses inside the box stays inside it).
    """
    times = np.arange(frames) / float(fps)
    key_t, key_p = motion_keys(motion, float(times[-1]) if frames else 0.0, start_pose, model, rng, mirror)
    return interpolate_poses(key_t, key_p, times)


def start_pose(p0: np.ndarray, start: str, model, mirror: float = 1.0) -> np.ndarray:
    """The first pose for a starting pose name (:data:`~handtrack_cli.synth.random_scene.START_POSES`).

    ``p0`` is :func:`open_pose`; ``back`` turns it 180 deg about the hand's long
    axis through the keypoint centroid (the back of the hand to the camera),
    ``side`` 80 deg (the thumb towards the camera), ``fist`` and ``point``
    take the hand model's named articulations.
    """
    p0 = np.asarray(p0, dtype=np.float64)
    if start == "open-palm":
        return p0.copy()
    if start in ("back", "side"):
        centre = model.forward(p0[None]).keypoints[0].mean(axis=0)
        angle = 180.0 if start == "back" else 80.0 * mirror
        return rotate_poses_about(p0, centre, quat_from_axis_angle(_hand_axes(p0)[:, 1], np.radians(angle)))
    if start not in ("fist", "point"):
        raise ConfigError(f"unknown start pose {start!r} (choose from open-palm, back, side, fist, point)")
    pose = p0.copy()
    pose[ANGLES] = named_pose(start)[ANGLES]
    return project_to_pose_space(pose, model)

