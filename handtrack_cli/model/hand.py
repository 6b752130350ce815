"""The hand model: 22-DOF kinematics, the 37-primitive shape, 21 keypoints (thesis 3.3).

Pose vector (formats.md 2, thesis table 3.2), 23 numbers::

    0-3  qx qy qz qw   unit quaternion, scalar last: rotates hand-local into camera coordinates
    4-6  tx ty tz      the wrist joint in the OpenCV camera frame, metres
    7-22 16 joint angles, radians (thumb CMC AA/FE, thumb MCP FE, thumb IP FE,
         then MCP AA, MCP FE, PIP FE of the index, middle, ring, little finger)

DIP flexion is not a parameter: DIP = 2/3 PIP (eq. 3.15, the equality case).

Hand-local frame (right hand, identity quaternion, zero angles = the open
hand): origin at the wrist joint, +x towards the thumb (radial side), +y
towards the forearm, so the fingers point along -y, and +z out of the back of
the hand, so the palm normal is -z. Seen from a camera with identity
orientation the palm faces the camera, the fingers point up in the image
(-y) and the thumb is on the image's +x side. The frame is right-handed and
coincides with the camera frame at identity orientation.

Joint angles, every joint's pose matrix P = R_Z(AA) R_X(FE) (eq. 3.18, 3.19):

* FE is a rotation about the joint's local +x axis. Positive FE is flexion
  towards the palm: a finger pointing along -y swings towards -z, so with the
  palm facing the camera the fingertips come towards the camera.
* AA is a rotation about the joint's local +z axis (the palm normal for the
  four fingers). Positive AA turns a finger towards the thumb (radial
  deviation), the same direction for every finger; at zero AA the four
  fingers are parallel. So the signed angle between adjacent fingers is
  Theta = AA(radial finger) - AA(ulnar finger), negative when they cross:
  :func:`abduction_differences` computes it for F3 (eq. 3.32). Spreading the
  hand means index AA > 0, ring and little AA < 0.
* Thumb: its CMC frame rests turned by ``rest_abduction_deg`` (40 deg) about
  +z towards the radial side, tilted by ``rest_palmar_deg`` (15 deg) out of
  the palm plane towards the palm, and rotated by ``torsion_deg`` (45 deg)
  about the thumb's own axis (thesis 2.3.1: the thumb joints' frames are
  rotated about their torsion axes by one equal amount). The MCP and IP
  frames inherit that torsion, so thumb flexion (CMC FE, MCP FE, IP FE > 0)
  sweeps the thumb across the palm towards the little finger and towards the
  palm side; CMC AA > 0 abducts it away from the index. The angles are in
  the hand's data file (``data/hand_right.toml``).

Static limits (thesis table 2.1): MCP AA -15..15 deg, MCP FE 0..90, PIP
0..110 (so DIP 0..73.3 <= 90); thumb CMC like an MCP, thumb MCP FE like a
PIP (0..110), thumb IP 0..90.

Forward kinematics (eqs. 3.16, 3.17): G_i = G_(i-1) L_i P_i, with G_0 the
rotation of the quaternion and the wrist translation. The full tree (fig.
3.9) has 38 nodes: the wrist node (which carries the palm cylinder), the
two palm caps, the thumb CMC joint (inside the palm, a node of its own with
no shape) and its thenar base ellipsoid, and for the thumb and each finger
one node per remaining primitive; the joint spheres are the joint nodes
themselves. Only 16 nodes are articulated (wrist, thumb CMC, MCP, IP, and
MCP, PIP, DIP of four fingers); the others are rigid children (eq. 3.17), so
:meth:`HandModel.forward` evaluates the 16 joints one tree level at a time
(three batched matrix products over all fingers and all poses) and then
every primitive in one product G_joint @ S_primitive.

Left hands are mirrors: x -> -x in the hand frame, applied right after the
global pose, so every transform of a left hand has a negative determinant
(the renderer draws without face culling).
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
import trimesh

from ..errors import FormatError, HandtrackError
from ..pose import DIP_PER_PIP, FINGERS, KEYPOINT_NAMES, MIDDLE_TIP, N_POSE, POSE_LOWER, POSE_UPPER
from ..rotations import (
    joint_pose_matrix,
    quaternion_to_matrix,
    rotation_x,
    rotation_y,
    rotation_z,
)
from .dimensions import HAND_FORMAT, read_dimensions
from .primitives import CYLINDER, KIND_NAMES, SPHERE, primitive_mesh

N_PRIMITIVES = 37
N_NODES = 38
N_JOINTS = 16
# tree levels below the wrist: (joint indices, one per finger thumb..little)
_LEVELS = ((1, 4, 7, 10, 13), (2, 5, 8, 11, 14), (3, 6, 9, 12, 15))
_L1_AA = np.array([7, 11, 14, 17, 20])  # CMC / MCP AA
_L1_FE = np.array([8, 12, 15, 18, 21])  # CMC / MCP FE
_L2_FE = np.array([9, 13, 16, 19, 22])  # thumb MCP / PIP FE
_L3_FE = np.array([10, 13, 16, 19, 22])  # thumb IP / (PIP, times 2/3 = DIP)
_TIP_KEYPOINTS = np.array([4, 8, 12, 16, 20])
_JOINT_KEYPOINTS = np.array([i for i, n in enumerate(KEYPOINT_NAMES) if not n.endswith("_tip")])
_FINGER_KEYPOINTS = 1 + 4 * np.arange(5)[:, None] + np.arange(4)  # (5, 4): CMC/MCP .. tip of each finger


def _angle_entries() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Where the four joint kinds' turns go in the angle block of the keypoint Jacobian: per kind (AA and
    FE of the CMC/MCPs, the thumb MCP's and the PIPs' FE, the thumb IP's and the DIPs' FE), finger and
    finger keypoint, the keypoint (4, 5, 4), the angle column (4, 5, 4) (a DIP's is its PIP's: the two
    turns add), and whether the keypoint lies before the joint and stays (4, 5, 4) bool; and which
    (kind, finger) pairs have a column of their own (4, 5) bool (all but the DIPs)."""
    columns = np.stack([_L1_AA, _L1_FE, _L2_FE, _L3_FE]) - 7  # (4, 5)
    keypoint = np.broadcast_to(_FINGER_KEYPOINTS, (4, 5, 4))
    column = np.broadcast_to(columns[:, :, None], (4, 5, 4))
    level = np.array([0, 0, 1, 2])
    before = np.arange(4)[None, None, :] < level[:, None, None]
    own = np.ones((4, 5), bool)
    own[3, 1:] = False
    return keypoint, column, np.broadcast_to(before, (4, 5, 4)).copy(), own


_TURN_KEYPOINT, _TURN_COLUMN, _TURN_BEFORE, _TURN_OWN = _angle_entries()
_TURN_OWN_KEYPOINT, _TURN_OWN_COLUMN = _TURN_KEYPOINT[_TURN_OWN], _TURN_COLUMN[_TURN_OWN]  # (16, 4) each
_LEVEL_JOINTS = np.array(_LEVELS)  # (3, 5): the joints of each tree level, one per finger
# the joints in their order from [the wrist, level 1, level 2, level 3], and the keypoints from [the 16 joints,
# the 5 tips]
_JOINT_ORDER = np.argsort(np.concatenate([[0], _LEVEL_JOINTS.ravel()]))
_KEYPOINT_ORDER = np.argsort(np.concatenate([_JOINT_KEYPOINTS, _TIP_KEYPOINTS]))

# --- the 37 primitives and the 38-node tree (fig. 3.9) -------------------------------------------
_FINGER_PARTS = (("mcp", SPHERE), ("proximal", CYLINDER), ("pip", SPHERE), ("middle", CYLINDER),
                 ("dip", SPHERE), ("distal", CYLINDER), ("tip", SPHERE))
PRIMITIVE_NAMES = (
    ("palm", "palm_cap_proximal", "palm_cap_distal",
     "thumb_base", "thumb_mcp", "thumb_proximal", "thumb_ip", "thumb_distal", "thumb_tip")
    + tuple(f"{f}_{part}" for f in FINGERS[1:] for part, _ in _FINGER_PARTS)
)
_PRIMITIVE_KIND = np.array(
    [CYLINDER, SPHERE, SPHERE, SPHERE, SPHERE, CYLINDER, SPHERE, CYLINDER, SPHERE]
    + [k for _ in FINGERS[1:] for _, k in _FINGER_PARTS], dtype=np.uint8)
# the articulated joint whose frame each primitive hangs from
_PRIMITIVE_JOINT = np.array(
    [0, 0, 0, 1, 2, 2, 3, 3, 3]
    + [j for f in range(4) for j in (4 + 3 * f, 4 + 3 * f, 5 + 3 * f, 5 + 3 * f, 6 + 3 * f, 6 + 3 * f, 6 + 3 * f)])
# the 38 nodes: node 0 is the wrist (carries primitive 0, the palm), node 1 the thumb CMC joint
# (no primitive); node k >= 2 carries primitive k - 1.
NODE_NAMES = ("wrist", "thumb_cmc") + PRIMITIVE_NAMES[1:]


def _node_parents() -> tuple[int, ...]:
    idx = {n: i for i, n in enumerate(NODE_NAMES)}
    parent = {"wrist": -1, "thumb_cmc": "wrist", "palm_cap_proximal": "wrist", "palm_cap_distal": "wrist",
              "thumb_base": "thumb_cmc", "thumb_mcp": "thumb_cmc", "thumb_proximal": "thumb_mcp",
              "thumb_ip": "thumb_mcp", "thumb_distal": "thumb_ip", "thumb_tip": "thumb_ip"}
    for f in FINGERS[1:]:
        parent.update({f"{f}_mcp": "wrist", f"{f}_proximal": f"{f}_mcp", f"{f}_pip": f"{f}_mcp",
                       f"{f}_middle": f"{f}_pip", f"{f}_dip": f"{f}_pip", f"{f}_distal": f"{f}_dip",
                       f"{f}_tip": f"{f}_dip"})
    return tuple(-1 if parent[n] == -1 else idx[parent[n]] for n in NODE_NAMES)


NODE_PARENTS = _node_parents()
MIRROR_X = np.diag([-1.0, 1.0, 1.0, 1.0])


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b of vectors (..., 3), broadcast (``np.cross`` without its axis bookkeeping, which costs more
    than the product at these sizes)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    np.subtract(a1 * b2, a2 * b1, out=out[..., 0])
    np.subtract(a2 * b0, a0 * b2, out=out[..., 1])
    np.subtract(a0 * b1, a1 * b0, out=out[..., 2])
    return out


def _translation(x: float, y: float, z: float) -> np.ndarray:
    m = np.eye(4)
    m[:3, 3] = (x, y, z)
    return m


def _scaled(diag: Sequence[float], offset: Sequence[float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    """An axis-aligned ellipsoid/sphere: translate(offset) @ diag(semi-axes)."""
    m = np.diag([*diag, 1.0])
    m[:3, 3] = offset
    return m


def _cone_along_minus_y(y0: float, length: float, rx: float, rz: float) -> np.ndarray:
    """Maps the unit cylinder (axis +z, base radius 1 at z = 0) onto the segment from
    (0, y0, 0) to (0, y0 - length, 0): local x -> x * rx, local y -> z * rz, local z -> -y * length."""
    return np.array([[rx, 0.0, 0.0, 0.0], [0.0, 0.0, -length, y0], [0.0, rz, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])


# --- the model -----------------------------------------------------------------------------------
@dataclass(eq=False)
class Kinematics:
    """Result of :meth:`HandModel.forward` for P poses (OpenCV camera frame, metres).

    ``primitive_transforms`` (P, 37, 4, 4) float64 (primitive-local -> camera) is computed when first
    read: the inverse kinematics needs only the keypoints, and the 37 primitives are a quarter of a
    forward pass's cost.
    """

    keypoints: np.ndarray  # (P, 21, 3) float64, formats.md order
    joint_transforms: np.ndarray  # (P, 16, 4, 4) float64: joint frames (JOINT_NAMES) -> camera
    primitive_shapes: np.ndarray  # (37, 4, 4) float64: unit primitive -> its joint's frame

    @cached_property
    def primitive_transforms(self) -> np.ndarray:
        # primitive-major: one (4 P, 4) @ (4, 4) product per primitive (37) instead of one (4, 4) product per
        # primitive and pose (37 P), whose per-product overhead is the cost; the same numbers
        p = len(self.joint_transforms)
        frames = self.joint_transforms.transpose(1, 0, 2, 3)[_PRIMITIVE_JOINT].reshape(-1, 4 * p, 4)
        return np.ascontiguousarray((frames @ self.primitive_shapes).reshape(-1, p, 4, 4).transpose(1, 0, 2, 3))


class HandModel:
    """The 37-primitive hand on its kinematic tree; immutable after construction.

    Build it with :meth:`load` or :meth:`from_config`. Attributes for the renderer:
    ``primitive_kind`` (37,) uint8 (``primitives.SPHERE``/``CYLINDER``), ``primitive_taper``
    (37,) float32 (top/base radius of a cylinder, 1 for spheres), ``primitive_names`` (37 str);
    ``lower``/``upper`` (23,) the bounds of every pose component.
    ``dip_per_pip``: DIP flexion per PIP flexion of the four fingers (eq. 3.15's 2/3 unless a
    synthetic hand that is not the tracker's model asks for another coupling).
    """

    primitive_names = PRIMITIVE_NAMES
    node_names = NODE_NAMES
    node_parents = NODE_PARENTS

    def __init__(self, dimensions: dict, source: str = "", hand_scale: float = 1.0,
                 finger_scales: Mapping[str, float] | Sequence[float] | None = None,
                 handedness: str = "right", dip_per_pip: float = DIP_PER_PIP):
        if not (isinstance(dip_per_pip, numbers.Real) and 0.0 <= dip_per_pip <= 1.5):
            raise HandtrackError(f"DIP/PIP coupling must be a number in 0..1.5, got {dip_per_pip!r}")
        if not (isinstance(hand_scale, numbers.Real) and math.isfinite(hand_scale) and hand_scale > 0):
            raise HandtrackError(f"hand scale must be a number > 0, got {hand_scale!r}")
        if handedness not in ("right", "left"):
            raise HandtrackError(f"handedness must be 'right' or 'left', got {handedness!r}")
        if finger_scales is None:
            scales = dict.fromkeys(FINGERS, 1.0)
        elif isinstance(finger_scales, Mapping):
            unknown = set(finger_scales) - set(FINGERS)
            if unknown:
                raise HandtrackError(f"unknown finger(s) {sorted(unknown)} in finger scales; fingers: {FINGERS}")
            scales = {f: float(finger_scales.get(f, 1.0)) for f in FINGERS}
        else:
            if len(finger_scales) != 5:
                raise HandtrackError("finger scales: expected 5 numbers (thumb, index, middle, ring, little)")
            scales = {f: float(s) for f, s in zip(FINGERS, finger_scales)}
        if not all(math.isfinite(s) and s > 0 for s in scales.values()):
            raise HandtrackError(f"finger scales must be > 0, got {scales}")
        self.dimensions = dimensions
        self.source = source
        self.hand_scale = float(hand_scale)
        self.finger_scales = scales
        self.handedness = handedness
        self.dip_per_pip = float(dip_per_pip)
        self._l3_gain = np.array([1.0] + [self.dip_per_pip] * 4)
        self._turn_gain = np.ones((4, 5))  # per joint kind and finger: a DIP turns by dip_per_pip of its PIP
        self._turn_gain[3] = self._l3_gain
        self.primitive_kind = _PRIMITIVE_KIND.copy()
        self.lower = POSE_LOWER.copy()
        self.upper = POSE_UPPER.copy()
        self._build(dimensions, source)

    # -- construction --
    @classmethod
    def load(cls, path: str | Path | None = None, hand_scale: float = 1.0,
             finger_scales: Mapping[str, float] | Sequence[float] | None = None,
             handedness: str = "right") -> "HandModel":
        """The hand of a dimensions file (None = the packaged adult right hand)."""
        dims, source = read_dimensions(path)
        return cls(dims, source, hand_scale, finger_scales, handedness)

    @classmethod
    def from_config(cls, hand_cfg) -> "HandModel":
        """The hand of a :class:`~handtrack_cli.config.HandConfig` section."""
        return cls.load(hand_cfg.model or None, hand_cfg.hand_scale,
                        {f: getattr(hand_cfg, f"{f}_scale") for f in FINGERS}, hand_cfg.side)

    def _build(self, d: dict, source: str) -> None:
        s = self.hand_scale * 1e-3  # mm -> m, times the global scale
        rest = np.tile(np.eye(4), (N_JOINTS, 1, 1))  # L_i of eq. 3.16, relative to the parent joint
        shape = np.tile(np.eye(4), (N_PRIMITIVES, 1, 1))  # primitive-local -> joint frame
        taper = np.ones(N_PRIMITIVES)
        tips = np.zeros((5, 3))  # tip keypoint in the frame of the last joint of each finger

        palm = d["palm"]
        y0, y1 = palm["proximal_y_mm"] * s, palm["distal_y_mm"] * s
        (ax, az), (bx, _) = palm["proximal_semi_axes_mm"], palm["distal_semi_axes_mm"]
        shape[0] = _cone_along_minus_y(y0, y0 - y1, ax * s, az * s)
        taper[0] = bx / ax
        shape[1] = _scaled(np.multiply(palm["proximal_cap_mm"], s), (0.0, y0, 0.0))
        shape[2] = _scaled(np.multiply(palm["distal_cap_mm"], s), (0.0, y1, 0.0))

        th = d["thumb"]
        k = self.finger_scales["thumb"]
        lm, lp, ld = np.multiply(th["segment_lengths_mm"], s * k)
        r_mcp, r_ip, r_tip = np.multiply(th["radii_mm"], s)
        if r_tip >= ld:
            raise FormatError("thumb: the tip radius must be shorter than the distal segment", source)
        orient = (rotation_z(math.radians(th["rest_abduction_deg"])) @ rotation_x(math.radians(th["rest_palmar_deg"]))
                  @ rotation_y(math.radians(th["torsion_deg"])))
        rest[1] = _translation(*np.multiply(th["cmc_mm"], s)) @ orient
        rest[2] = _translation(0.0, -lm, 0.0)
        rest[3] = _translation(0.0, -lp, 0.0)
        shape[3] = _scaled(np.multiply(th["base_semi_axes_mm"], s), np.multiply(th["base_offset_mm"], s))
        shape[4] = _scaled([r_mcp] * 3)
        shape[5] = _cone_along_minus_y(0.0, lp, r_mcp, r_mcp)
        taper[5] = r_ip / r_mcp
        shape[6] = _scaled([r_ip] * 3)
        shape[7] = _cone_along_minus_y(0.0, ld - r_tip, r_ip, r_ip)
        taper[7] = r_tip / r_ip
        shape[8] = _scaled([r_tip] * 3, (0.0, -(ld - r_tip), 0.0))
        tips[0] = (0.0, -ld, 0.0)

        for fi, f in enumerate(FINGERS[1:]):
            fd = d["fingers"][f]
            k = self.finger_scales[f]
            lp, lmid, ld = np.multiply(fd["segment_lengths_mm"], s * k)
            r0, r1, r2, r3 = np.multiply(fd["radii_mm"], s)
            if r3 >= ld:
                raise FormatError(f"fingers.{f}: the tip radius must be shorter than the distal segment", source)
            j = 4 + 3 * fi
            rest[j] = _translation(*np.multiply(fd["mcp_mm"], s))
            rest[j + 1] = _translation(0.0, -lp, 0.0)
            rest[j + 2] = _translation(0.0, -lmid, 0.0)
            b = 9 + 7 * fi
            shape[b] = _scaled([r0] * 3)
            shape[b + 1] = _cone_along_minus_y(0.0, lp, r0, r0)
            taper[b + 1] = r1 / r0
            shape[b + 2] = _scaled([r1] * 3)
            shape[b + 3] = _cone_along_minus_y(0.0, lmid, r1, r1)
            taper[b + 3] = r2 / r1
            shape[b + 4] = _scaled([r2] * 3)
            shape[b + 5] = _cone_along_minus_y(0.0, ld - r3, r2, r2)
            taper[b + 5] = r3 / r2
            shape[b + 6] = _scaled([r3] * 3, (0.0, -(ld - r3), 0.0))
            tips[fi + 1] = (0.0, -ld, 0.0)

        self._rest = rest
        self._shape = shape
        self._tips = tips
        assert not tips[:, [0, 2]].any()  # (forward: a tip is its last joint's y axis times its offset)
        self._tip_offsets = tips[:, 1].copy()
        self.primitive_taper = taper.astype(np.float32)
        self._rest_levels = tuple(rest[list(level)] for level in _LEVELS)  # (5, 4, 4) each

    # -- kinematics --
    def forward(self, poses: np.ndarray) -> Kinematics:
        """Batched forward kinematics (eqs. 3.16-3.18) of P poses.

        ``poses`` (P, 23) or (23,) float, the layout of formats.md; angles are used as given
        (call :func:`project_to_pose_space` to enforce the limits), the quaternion is normalised.
        Returns :class:`Kinematics` with ``primitive_transforms`` (P, 37, 4, 4) mapping each
        unit primitive into the camera frame in metres, ``keypoints`` (P, 21, 3) metres and
        ``joint_transforms`` (P, 16, 4, 4). No Python loop over poses: three batched products,
        one per tree level, over all fingers and poses.
        """
        p = np.asarray(poses, dtype=np.float64)
        if p.ndim == 1:
            p = p[None]
        if p.ndim != 2 or p.shape[1] != N_POSE:
            raise ValueError(f"poses must have shape (P, {N_POSE}), got {np.shape(poses)}")
        n = p.shape[0]
        g0 = np.zeros((n, 4, 4))
        quaternion_to_matrix(p[:, :4], out=g0[:, :3, :3])
        g0[:, :3, 3] = p[:, 4:7]
        g0[:, 3, 3] = 1.0
        if self.handedness == "left":
            g0 = g0 @ MIRROR_X
        l1, l2, l3 = self._rest_levels
        g1 = g0[:, None] @ (l1 @ joint_pose_matrix(p[:, _L1_AA], p[:, _L1_FE]))  # CMC, MCPs
        g2 = g1 @ (l2 @ rotation_x(p[:, _L2_FE]))  # thumb MCP, PIPs
        g3 = g2 @ (l3 @ rotation_x(p[:, _L3_FE] * self._l3_gain))  # thumb IP, DIPs = 2/3 PIP (3.15)
        joints = np.concatenate([g0[:, None], g1, g2, g3], axis=1)[:, _JOINT_ORDER]
        # the tips lie on their last joint's y axis: R (0, -l, 0) + t, without a product's sum
        tips = g3[:, :, :3, 1] * self._tip_offsets[:, None] + g3[:, :, :3, 3]
        keypoints = np.concatenate([joints[:, :, :3, 3], tips], axis=1)[:, _KEYPOINT_ORDER]
        return Kinematics(keypoints, joints, self._shape)

    def keypoints(self, poses: np.ndarray) -> np.ndarray:
        """Only the keypoints: (P, 21, 3) metres, camera frame."""
        return self.forward(poses).keypoints

    def keypoint_jacobian(self, kin: Kinematics) -> np.ndarray:
        """Exact derivatives of the keypoints of ``kin`` (a :meth:`forward` result of P poses).

        Returns (P, 21, 3, 22) metres per unit of: a small rotation vector applied in the camera frame
        before the hand's orientation (3, radians: the quaternion becomes ``q(dr) q``), the wrist
        position (3, metres), and the 16 joint angles in pose order (radians; a PIP angle moves its
        DIP too, by ``dip_per_pip``). A joint turning by d(theta) about its world axis a through its
        centre c moves every point x beyond it by d(theta) a x (x - c); a left hand's mirrored frames
        turn that cross product's sign.
        """
        kp, joints = kin.keypoints, kin.joint_transforms
        p = len(kp)
        jac = np.zeros((p, 21, 3, 22))
        d = kp - joints[:, None, 0, :3, 3]  # from the wrist
        # q(dr) q: x -> wrist + dr x (x - wrist); column i of -[d]x is e_i x d
        jac[..., 0, 1], jac[..., 0, 2] = d[..., 2], -d[..., 1]
        jac[..., 1, 0], jac[..., 1, 2] = -d[..., 2], d[..., 0]
        jac[..., 2, 0], jac[..., 2, 1] = d[..., 1], -d[..., 0]
        jac[..., [0, 1, 2], [3, 4, 5]] = 1.0
        sign = -1.0 if self.handedness == "left" else 1.0
        finger_kp = kp[:, _FINGER_KEYPOINTS]  # (P, 5, 4, 3)
        g = joints[:, _LEVEL_JOINTS]  # (P, 3, 5, 4, 4): the joints of levels 1-3
        # the four joint kinds, in the columns' order: AA about the z axis of the frame before R_Z(AA) R_X(FE)
        # (g0 L1's), then FE about the x axis of each level's own frame
        axes = np.empty((p, 4, 5, 3))
        axes[:, 0] = np.einsum("pij,fj->pfi", joints[:, 0, :3, :3], self._rest_levels[0][:, :3, 2])
        axes[:, 1:] = g[..., :3, 0]
        centres = g[..., :3, 3][:, [0, 0, 1, 2]]  # (P, 4, 5, 3)
        turn = _cross(axes[:, :, :, None], finger_kp[:, None] - centres[:, :, :, None])  # (P, 4, 5, 4, 3)
        turn *= self._turn_gain[:, :, None, None] if sign > 0 else -self._turn_gain[:, :, None, None]
        turn[:, _TURN_BEFORE] = 0.0  # the keypoints before the joint stay
        turn[:, 2, 1:] += turn[:, 3, 1:]  # a PIP's angle turns its DIP too
        turn += 0.0  # no negative zeros, as in a block summed from +0
        block = np.zeros((p, 21, 16, 3))
        block[:, _TURN_OWN_KEYPOINT, _TURN_OWN_COLUMN] = turn[:, _TURN_OWN]
        jac[..., 6:] = block.transpose(0, 1, 3, 2)
        return jac

    # -- meshes and descriptions --
    def mesh(self, pose: np.ndarray, resolution: int = 3) -> trimesh.Trimesh:
        """The posed hand as one triangle mesh in the camera frame (metres).

        The 37 primitives, each a closed surface, concatenated (they overlap; no boolean
        union). ``resolution`` 3 = export quality (1280-triangle spheres, 36-section cones).
        """
        t = self.forward(np.asarray(pose, dtype=np.float64).reshape(-1, N_POSE)[:1]).primitive_transforms[0]
        parts = []
        for i in range(N_PRIMITIVES):  # 37 primitives of one pose: a loop over shapes, not particles
            m = primitive_mesh(int(self.primitive_kind[i]), float(self.primitive_taper[i]), resolution)
            m.apply_transform(t[i])
            parts.append(m)
        return trimesh.util.concatenate(parts)

    def rest_keypoints_local(self) -> np.ndarray:
        """The 21 keypoints of the zero pose in the hand frame (identity orientation, wrist at 0), (21, 3) m."""
        z = np.zeros(N_POSE)
        z[3] = 1.0
        return self.forward(z).keypoints[0]

    def hand_length_m(self) -> float:
        """Wrist to middle fingertip of the open model (the zero pose), metres: the hand's size."""
        return float(np.linalg.norm(self.rest_keypoints_local()[MIDDLE_TIP]))

    def segment_lengths(self) -> dict[str, list[float]]:
        """Distances between consecutive keypoints of each finger, metres (from the wrist for
        the thumb CMC and the MCPs)."""
        kp = self.rest_keypoints_local()
        out = {}
        for fi, f in enumerate(FINGERS):
            chain = [0] + list(range(1 + 4 * fi, 5 + 4 * fi))
            out[f] = [float(np.linalg.norm(kp[b] - kp[a])) for a, b in zip(chain[:-1], chain[1:])]
        return out

    def to_dict(self) -> dict:
        """A JSON-able description (the ``hand_model`` attribute of poses.h5)."""
        return {
            "format": HAND_FORMAT, "version": 1, "source": self.source,
            "name": self.dimensions.get("name", ""), "handedness": self.handedness,
            "hand_scale": self.hand_scale, "finger_scales": dict(self.finger_scales),
            "dimensions": self.dimensions, "dip_per_pip": self.dip_per_pip,
            "primitives": [{"name": n, "kind": KIND_NAMES[int(k)], "taper": float(t)}
                           for n, k, t in zip(PRIMITIVE_NAMES, self.primitive_kind, self.primitive_taper)],
            "lower": [None if not np.isfinite(v) else float(v) for v in self.lower],
            "upper": [None if not np.isfinite(v) else float(v) for v in self.upper],
        }

    def __repr__(self) -> str:
        return (f"HandModel({self.source!r}, handedness={self.handedness!r}, hand_scale={self.hand_scale:g}, "
                f"finger_scales={self.finger_scales})")
