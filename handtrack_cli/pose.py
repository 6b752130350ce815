"""The one pose layout: the 23-number pose vector, the 21 keypoints, limits, named poses.

Pose vector (formats.md 2, thesis table 3.2), 23 numbers::

    0-3  qx qy qz qw   unit quaternion, scalar last: rotates hand-local into camera coordinates
    4-6  tx ty tz      the wrist joint in the OpenCV camera frame, metres
    7-22 16 joint angles, radians (thumb CMC AA/FE, thumb MCP FE, thumb IP FE,
         then MCP AA, MCP FE, PIP FE of the index, middle, ring, little finger)

DIP flexion is not a parameter: DIP = 2/3 PIP (eq. 3.15). The 21 keypoints
follow MediaPipe Hands / OpenPose order (formats.md 2). Index constants name
slots of these arrays (``pose[POS]``, ``keypoints[WRIST]``); every module
uses them instead of literal numbers (smplx's ``joint_names.py`` idea: name
tables as data).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Sequence

import numpy as np

from .errors import HandtrackError
from .rotations import quat_from_axis_degrees

if TYPE_CHECKING:
    from .model import HandModel

POSE_NAMES = (
    "qx", "qy", "qz", "qw", "tx", "ty", "tz",
    "thumb_cmc_aa", "thumb_cmc_fe", "thumb_mcp_fe", "thumb_ip_fe",
    "index_mcp_aa", "index_mcp_fe", "index_pip_fe",
    "middle_mcp_aa", "middle_mcp_fe", "middle_pip_fe",
    "ring_mcp_aa", "ring_mcp_fe", "ring_pip_fe",
    "little_mcp_aa", "little_mcp_fe", "little_pip_fe",
)
KEYPOINT_NAMES = (
    "wrist",
    "thumb_cmc", "thumb_mcp", "thumb_ip", "thumb_tip",
    "index_mcp", "index_pip", "index_dip", "index_tip",
    "middle_mcp", "middle_pip", "middle_dip", "middle_tip",
    "ring_mcp", "ring_pip", "ring_dip", "ring_tip",
    "little_mcp", "little_pip", "little_dip", "little_tip",
)
FINGERS = ("thumb", "index", "middle", "ring", "little")

#: Lengths of the pose vector and of the keypoint list.
N_POSE = len(POSE_NAMES)
N_KEYPOINTS = len(KEYPOINT_NAMES)

# --- slots of the pose vector ---------------------------------------------------------------------
QUAT = slice(0, 4)  # orientation quaternion qx qy qz qw
POS = slice(4, 7)  # wrist position, metres
ANGLES = slice(7, 23)  # the 16 joint angles, radians
THUMB_CMC_AA, THUMB_CMC_FE, THUMB_MCP_FE, THUMB_IP_FE = 7, 8, 9, 10
FINGER_AA = np.array([11, 14, 17, 20])  # MCP abduction of index, middle, ring, little
FINGER_MCP = np.array([12, 15, 18, 21])  # MCP flexion
FINGER_PIP = np.array([13, 16, 19, 22])  # PIP flexion (DIP follows, eq. 3.15)
THUMB_FE = np.array([THUMB_CMC_FE, THUMB_MCP_FE, THUMB_IP_FE])
FE_INDICES = np.concatenate([THUMB_FE, FINGER_MCP, FINGER_PIP])  # every flexion angle
#: the joint angles of each finger, thumb to little: what moves that finger and nothing else
FINGER_ANGLES = ((7, 8, 9, 10), (11, 12, 13), (14, 15, 16), (17, 18, 19), (20, 21, 22))

# --- slots of the keypoint list -------------------------------------------------------------------
WRIST = 0
THUMB_TIP, INDEX_TIP, MIDDLE_TIP, RING_TIP, LITTLE_TIP = 4, 8, 12, 16, 20
INDEX_MCP, MIDDLE_MCP, RING_MCP, LITTLE_MCP = 5, 9, 13, 17
FINGERTIPS = (THUMB_TIP, INDEX_TIP, MIDDLE_TIP, RING_TIP, LITTLE_TIP)

# --- static limits, thesis table 2.1 (degrees) --------------------------------------------------
_LIMITS_DEG = {
    "thumb_cmc_aa": (-15.0, 15.0), "thumb_cmc_fe": (0.0, 90.0),
    "thumb_mcp_fe": (0.0, 110.0), "thumb_ip_fe": (0.0, 90.0),
    **{f"{f}_{j}": lim for f in FINGERS[1:]
       for j, lim in (("mcp_aa", (-15.0, 15.0)), ("mcp_fe", (0.0, 90.0)), ("pip_fe", (0.0, 110.0)))},
}
DIP_PER_PIP = 2.0 / 3.0  # eq. 3.15
POSE_LOWER = np.array([-1.0] * 4 + [-np.inf] * 3 + [math.radians(_LIMITS_DEG[n][0]) for n in POSE_NAMES[7:]])
POSE_UPPER = np.array([1.0] * 4 + [np.inf] * 3 + [math.radians(_LIMITS_DEG[n][1]) for n in POSE_NAMES[7:]])
POSE_UNITS = ("",) * 4 + ("m",) * 3 + ("rad",) * 16

# Pose indices of the MCP AA angles of adjacent fingers, (radial finger, ulnar finger): the
# three pairs Q of eq. 3.32 (index-middle, middle-ring, ring-little).
ADJACENT_FINGER_PAIRS = ((11, 14), (14, 17), (17, 20))

# --- the 16 articulated joints, in keypoint order without the tips --------------------------------
JOINT_NAMES = tuple(n for n in KEYPOINT_NAMES if not n.endswith("_tip"))


# --- pose-space helpers --------------------------------------------------------------------------
def project_to_pose_space(poses: np.ndarray, model: "HandModel | None" = None) -> np.ndarray:
    """The nearest valid pose of each row: angles clamped to their limits (table 2.1), the
    quaternion normalised (a zero quaternion becomes the identity ``0 0 0 1``).

    ``poses`` (P, 23) or (23,) -> same shape, float64; the input is not modified. Position is
    left as it is. ``model`` supplies the bounds (``model.lower``/``upper``); None = table 2.1.
    """
    p = np.array(poses, dtype=np.float64, copy=True)
    lower = POSE_LOWER if model is None else model.lower
    upper = POSE_UPPER if model is None else model.upper
    p[..., ANGLES] = np.clip(p[..., ANGLES], lower[ANGLES], upper[ANGLES])
    q = p[..., :4]
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    ok = n > 1e-12
    p[..., :4] = np.where(ok, q / np.where(ok, n, 1.0), np.array([0.0, 0.0, 0.0, 1.0]))
    return p


def abduction_differences(poses: np.ndarray) -> np.ndarray:
    """Theta(p, h) of eq. 3.32 for the three adjacent finger pairs, radians.

    ``poses`` (P, 23) -> (P, 3): AA(radial finger) - AA(ulnar finger) for index-middle,
    middle-ring and ring-little; negative values are crossed fingers (F3 = -sum(min(Theta, 0))).
    """
    p = np.asarray(poses, dtype=np.float64)
    return np.stack([p[..., a] - p[..., b] for a, b in ADJACENT_FINGER_PAIRS], axis=-1)


def finger_curl(poses: np.ndarray) -> np.ndarray:
    """How closed the four fingers are: (...,) mean of their MCP and PIP flexions as fractions of the
    upper limits, 0 open, 1 a full fist, for ``poses`` (..., 23)."""
    p = np.asarray(poses, dtype=np.float64)
    flex = np.concatenate([FINGER_MCP, FINGER_PIP])
    return (p[..., flex] / POSE_UPPER[flex]).mean(axis=-1)


def finger_straightness(keypoints: np.ndarray) -> np.ndarray:
    """How straight the four fingers are: (...,) mean over index .. little of the distance from the MCP to
    the tip over the length of the finger's three segments, for ``keypoints`` (..., 21, 3) (any unit; the
    keypoint order above). 1 a straight finger; the model's fist 0.37, its point 0.53 (the robust suite's
    landmarks: 0.88-0.99 on its open hands, 0.46-0.58 on its fist and its pointing hand)."""
    k = np.asarray(keypoints, dtype=np.float64)
    chains = np.array([INDEX_MCP, MIDDLE_MCP, RING_MCP, LITTLE_MCP])[:, None] + np.arange(4)  # (4, 4) MCP .. tip
    pts = k[..., chains, :]  # (..., 4 fingers, 4 joints, 3)
    length = np.linalg.norm(np.diff(pts, axis=-2), axis=-1).sum(axis=-1)
    reach = np.linalg.norm(pts[..., 3, :] - pts[..., 0, :], axis=-1)
    return (reach / np.maximum(length, 1e-12)).mean(axis=-1)


# --- named poses ---------------------------------------------------------------------------------
# Joint angles in degrees, in pose-vector order (thumb CMC AA, CMC FE, MCP FE, IP FE, then
# MCP AA, MCP FE, PIP FE of index, middle, ring, little) and a hand orientation (axis, degrees)
# applied in the camera frame. Positions: DEFAULT_POSITION_M unless given.
_NAMED_ANGLES_DEG: dict[str, tuple[tuple[float, ...], tuple[tuple[float, float, float], float]]] = {
    # fig. 3.10 / B.1: palm to the camera, fingers extended and slightly spread
    "open-palm": ((5, 0, 0, 0, 8, 0, 0, 1, 0, 0, -5, 0, 0, -10, 0, 0), ((0, 0, 1), 0.0)),
    # thumb tip resting on the middle phalanges of the index and middle fingers
    "fist": ((10, 12, 35, 80, 0, 88, 105, 0, 90, 105, -3, 90, 105, -8, 88, 105), ((0, 0, 1), 0.0)),
    # index extended, thumb tip on the middle and ring fingers
    "point": ((6, 20, 42, 81, 3, 0, 0, 0, 90, 105, -3, 90, 105, -8, 88, 105), ((0, 0, 1), 0.0)),
    # thumb and index fingertips touching (17 mm between the tip keypoints = the two tip radii),
    # the other fingers nearly extended
    "pinch": ((4.4, 24.5, 28.7, 22.4, 0, 48.4, 46.4, 0, 10, 10, -3, 10, 10, -8, 10, 10), ((0, 0, 1), 0.0)),
    "spread": ((15, 0, 0, 0, 15, 0, 0, 2, 0, 0, -12, 0, 0, -15, 0, 0), ((0, 0, 1), 0.0)),
    # fist with the thumb extended, the hand turned 40 deg about the optical axis so the thumb
    # points up in the image
    "thumbs-up": ((-5, 0, 0, 0, 0, 88, 105, 0, 90, 105, -3, 90, 105, -8, 88, 105), ((0, 0, 1), -40.0)),
}
NAMED_POSES = tuple(_NAMED_ANGLES_DEG)
DEFAULT_POSITION_M = (0.0, 0.09, 0.5)  # the wrist; the hand's centre is then near the optical axis


def named_pose(name: str, position_m: Sequence[float] | None = None) -> np.ndarray:
    """The 23-number pose vector of a named pose (``NAMED_POSES``), float64 (23,).

    ``position_m``: the wrist in the camera frame, metres (default ``DEFAULT_POSITION_M``,
    about 0.5 m in front of the camera with the hand centred in the image).
    """
    if name not in _NAMED_ANGLES_DEG:
        raise HandtrackError(f"unknown pose {name!r}; named poses: {', '.join(NAMED_POSES)}")
    angles, (axis, degrees) = _NAMED_ANGLES_DEG[name]
    pose = np.empty(N_POSE)
    pose[QUAT] = quat_from_axis_degrees(axis, degrees)
    pose[POS] = DEFAULT_POSITION_M if position_m is None else position_m
    pose[ANGLES] = np.radians(angles)
    return pose


def parse_pose_vector(text: str, source: str = "--pose-vector") -> np.ndarray:
    """23 numbers separated by spaces or commas -> (23,) float64 (HandtrackError otherwise)."""
    parts = text.replace(",", " ").split()
    try:
        values = np.array([float(v) for v in parts], dtype=np.float64)
    except ValueError:
        raise HandtrackError(f"{source}: not a list of numbers: {text!r}") from None
    if values.shape != (N_POSE,):
        raise HandtrackError(f"{source}: expected {N_POSE} numbers ({' '.join(POSE_NAMES)}), got {len(values)}")
    if not np.all(np.isfinite(values)):
        raise HandtrackError(f"{source}: every number must be finite")
    return values
