"""Random synthetic hands that are not the tracker's model (issue 14).

The tracker fits 37 spheres and cones with fixed proportions and the DIP =
2/3 PIP coupling of eq. 3.15. A synthetic hand made of exactly those
primitives puts the optimum of the objective on the ground truth and flatters
the tracker. :class:`RandomHand` draws, from a seed, a hand that differs in
every respect the tracker assumes:

* **Skeleton** (:func:`random_dimensions`): every phalanx and metacarpal
  length times U(0.9, 1.1) (+-10 %), the knuckle line and the palm's length
  and breadth +-10 %, finger and palm thickness (every radius, the palm's
  depth) times U(0.85, 1.15) per finger (+-15 %), an overall scale
  U(0.8, 1.2), and the DIP/PIP coupling U(0.5, 0.9). The skeleton is a
  :class:`~handtrack_cli.model.HandModel` of those dimensions (its
  kinematic tree, joint limits and pose vector are the tracker's, so a
  motion written as pose vectors drives both).
* **Surface** (:func:`hand_sdf`, :meth:`RandomHand.rest_mesh`): not the 37
  primitives but the zero level set of a smooth union (polynomial smooth
  minimum) of tapered capsules along the varied bones, a palm that is a
  rounded, tapering slab bulging on both faces, thenar and hypothenar pads
  and a wrist, extracted by marching cubes (scikit-image) on a 1.5 mm grid.
  The smooth minimum between neighbouring fingers and the palm fills the
  crotches between the fingers with webbing.
* **Posing** (:meth:`RandomHand.posed_vertices`): linear blend skinning of
  the rest mesh on the skeleton's 16 joint frames, weights from the inverse
  sixth power of each vertex's distance to each bone (the three nearest
  bones kept), all vertices and bones in one array expression.

Ground truth (:meth:`RandomHand.keypoints`) is the varied skeleton's 21
keypoints (formats.md 2 order): the wrist, the thumb CMC, MCP and IP, and
every finger's MCP, PIP and DIP are joint rotation centres, each on the axis
of its surface's capsules (inside the surface); a ``*_tip`` is the most
distal point of the distal capsule, on its axis: on the surface of the
fingertip.

Everything is a function of the seed (numpy's ``default_rng([seed, 7])``,
a stream apart from the motion's and the noise's): the same seed gives the
same hand bit for bit.
"""

from __future__ import annotations

import copy
import functools
import math
from dataclasses import dataclass

import numpy as np
import trimesh

from ..model import HandModel, read_dimensions
from ..pose import DIP_PER_PIP, FINGERS

#: half-width of the uniform bone-length factor (+-10 %)
BONE_LENGTH_SPREAD = 0.10
#: half-width of the uniform thickness factor of fingers and palm (+-15 %)
THICKNESS_SPREAD = 0.15
#: range of the overall scale
SCALE_RANGE = (0.8, 1.2)
#: range of the DIP/PIP coupling (the tracker assumes 2/3)
DIP_PER_PIP_RANGE = (0.5, 0.9)
#: the articulation the rest mesh is built in: fingers spread (MCP AA, deg: index, middle, ring, little)
REST_SPREAD_DEG = (10.0, 0.0, -10.0, -22.0)
#: marching-cubes grid step of the rest surface, mm before scaling
VOXEL_MM = 1.5
#: half-width of the narrow band evaluated exactly, in coarse-cell diagonals
BAND_FACTOR = 1.0   # gives the same mesh as 2.0 (checked on seeds 3, 1401, 1409), 0.75 does not

# smooth-minimum widths (mm before scaling)
_K_FINGER = 3.0     # between the capsules of one finger (rounded joints)
_K_WEB = 5.0        # between fingers (webbing)
_K_PALM = 9.0       # between palm, pads and wrist
_K_HAND = 7.0       # fingers and thumb into the palm


def _uniform(rng: np.random.Generator, spread: float, size=None) -> np.ndarray:
    return rng.uniform(1.0 - spread, 1.0 + spread, size)


def random_dimensions(rng: np.random.Generator, base: dict | None = None) -> tuple[dict, dict]:
    """Varied hand dimensions (the :func:`~handtrack_cli.model.read_dimensions` table, mm, deg).

    Returns ``(dimensions, factors)``; ``factors`` records every draw
    (``lengths`` (5, 3) per finger and segment, ``thickness`` (5,) per finger,
    ``palm_length``, ``palm_breadth``, ``palm_thickness``).
    """
    d = copy.deepcopy(base if base is not None else read_dimensions(None)[0])
    lengths = _uniform(rng, BONE_LENGTH_SPREAD, (5, 3))
    thickness = _uniform(rng, THICKNESS_SPREAD, 5)
    palm_length, palm_breadth = _uniform(rng, BONE_LENGTH_SPREAD, 2)
    palm_thickness = float(_uniform(rng, THICKNESS_SPREAD))
    palm = d["palm"]
    palm["proximal_y_mm"] *= palm_length
    palm["distal_y_mm"] *= palm_length
    for key in ("proximal_semi_axes_mm", "distal_semi_axes_mm"):
        palm[key] = [palm[key][0] * palm_breadth, palm[key][1] * palm_thickness]
    for key in ("proximal_cap_mm", "distal_cap_mm"):
        x, y, z = palm[key]
        palm[key] = [x * palm_breadth, y * palm_length, z * palm_thickness]
    th = d["thumb"]
    th["cmc_mm"] = [th["cmc_mm"][0] * palm_breadth, th["cmc_mm"][1] * palm_length, th["cmc_mm"][2]]
    th["segment_lengths_mm"] = list(np.multiply(th["segment_lengths_mm"], lengths[0]))
    th["radii_mm"] = list(np.multiply(th["radii_mm"], thickness[0]))
    th["base_semi_axes_mm"] = list(np.multiply(th["base_semi_axes_mm"], [thickness[0], lengths[0, 0], palm_thickness]))
    th["base_offset_mm"] = list(np.multiply(th["base_offset_mm"], [1.0, lengths[0, 0], 1.0]))
    for fi, f in enumerate(FINGERS[1:], start=1):
        fd = d["fingers"][f]
        x, y, z = fd["mcp_mm"]
        fd["mcp_mm"] = [x * palm_breadth, y * palm_length, z]
        fd["segment_lengths_mm"] = list(np.multiply(fd["segment_lengths_mm"], lengths[fi]))
        fd["radii_mm"] = list(np.multiply(fd["radii_mm"], thickness[fi]))
    d["name"] = "random synthetic hand (handtrack hand_shape)"
    d["hand_length_mm"] = float(-d["fingers"]["middle"]["mcp_mm"][1] + sum(d["fingers"]["middle"]["segment_lengths_mm"]))
    d["hand_breadth_mm"] = float(2.0 * palm["distal_semi_axes_mm"][0])
    factors = {"lengths": lengths.tolist(), "thickness": thickness.tolist(), "palm_length": float(palm_length),
               "palm_breadth": float(palm_breadth), "palm_thickness": palm_thickness}
    return d, factors


# ============================================================================================
# Signed distances (metres; negative inside), vectorised over points (..., 3)
# ============================================================================================

def smooth_min(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Polynomial smooth minimum of two distance fields (Quilez): equals ``min`` where they differ by > ``k``."""
    if k <= 0:
        return np.minimum(a, b)
    h = np.maximum(k - np.abs(a - b), 0.0) / k
    return np.minimum(a, b) - h * h * k * 0.25


def smooth_union(fields: list[np.ndarray], k: float) -> np.ndarray:
    out = fields[0]
    for f in fields[1:]:
        out = smooth_min(out, f, k)
    return out


def tapered_capsule(p: np.ndarray, a: np.ndarray, b: np.ndarray, ra: float, rb: float) -> np.ndarray:
    """Distance (approximate, exact on the axis's normal planes) from ``p`` (..., 3) to a capsule from
    ``a`` (radius ``ra``) to ``b`` (radius ``rb``); negative inside."""
    ab = b - a
    t = np.clip(((p - a) @ ab) / float(ab @ ab), 0.0, 1.0)
    closest = a + t[..., None] * ab
    return np.linalg.norm(p - closest, axis=-1) - (ra + (rb - ra) * t)


def ellipsoid(p: np.ndarray, centre: np.ndarray, rotation: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Approximate distance to an ellipsoid (semi-axes ``radii`` along the columns of ``rotation``)."""
    q = (p - centre) @ rotation / radii
    return (np.linalg.norm(q, axis=-1) - 1.0) * float(np.min(radii))


def palm_slab(p: np.ndarray, y_wrist: float, y_knuckle: float, half_width_wrist: float, half_width_knuckle: float,
              half_depth: float, exponent: float = 4.0) -> np.ndarray:
    """Approximate distance to the palm: a superellipsoid, boxy in the palm plane (``exponent``) and
    elliptic through it (bulging on both faces), tapering in width from the wrist to the knuckles."""
    yc, b = 0.5 * (y_wrist + y_knuckle), 0.5 * abs(y_wrist - y_knuckle)
    s = np.clip((p[..., 1] - y_knuckle) / (y_wrist - y_knuckle), 0.0, 1.0)
    a = half_width_knuckle + (half_width_wrist - half_width_knuckle) * s
    inplane = (np.abs(p[..., 0] / a) ** exponent + np.abs((p[..., 1] - yc) / b) ** exponent) ** (2.0 / exponent)
    r = np.sqrt(inplane + (p[..., 2] / half_depth) ** 2)
    return (r - 1.0) * half_depth


# ============================================================================================
# The hand
# ============================================================================================

def rest_pose() -> np.ndarray:
    """The pose (23,) the rest mesh is built in: identity orientation, wrist at 0, fingers extended and spread."""
    p = np.zeros(23)
    p[3] = 1.0
    p[[11, 14, 17, 20]] = np.radians(REST_SPREAD_DEG)
    return p


@dataclass
class HandSurface:
    """The rest mesh and its skinning: ``vertices`` (V, 3) m in the hand frame of :func:`rest_pose`,
    ``faces`` (F, 3), ``bones`` (V, 3) joint indices and ``weights`` (V, 3) summing to 1."""

    vertices: np.ndarray
    faces: np.ndarray
    bones: np.ndarray
    weights: np.ndarray


def _bone_segments(kp: np.ndarray) -> list[tuple[int, np.ndarray, np.ndarray]]:
    """(joint, start, end) of every bone segment a joint frame moves, rest keypoints ``kp`` (21, 3)."""
    segs = [(0, kp[0], kp[0] + np.array([0.0, 0.025, 0.0]) * 1.0), (0, kp[0], kp[1])]
    segs += [(0, kp[0], kp[m]) for m in (5, 9, 13, 17)]
    segs += [(1, kp[1], kp[2]), (2, kp[2], kp[3]), (3, kp[3], kp[4])]
    for f in range(4):
        base = 5 + 4 * f
        for k in range(3):
            segs.append((4 + 3 * f + k, kp[base + k], kp[base + k + 1]))
    return segs


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    t = np.clip(((p - a) @ ab) / max(float(ab @ ab), 1e-12), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=-1)


def skin_weights(vertices: np.ndarray, rest_keypoints: np.ndarray, nearest: int = 3, power: float = 6.0,
                 eps_m: float = 0.002) -> tuple[np.ndarray, np.ndarray]:
    """Skinning weights of ``vertices`` (V, 3) on the 16 joints: (V, nearest) joint indices and weights.

    A joint's weight is ``1 / (d + eps)^power`` with ``d`` the distance to the
    nearest bone segment it moves (the wrist moves the palm: segments from the
    wrist to the thumb CMC and the four MCPs); the ``nearest`` largest are kept
    and normalised.
    """
    d = np.full((len(vertices), 16), np.inf)
    for j, a, b in _bone_segments(rest_keypoints):   # 22 segments: a loop over bones, not vertices
        d[:, j] = np.minimum(d[:, j], _segment_distance(vertices, a, b))
    w = 1.0 / (d + eps_m) ** power
    bones = np.argsort(-w, axis=1)[:, :nearest]
    wk = np.take_along_axis(w, bones, axis=1)
    return bones.astype(np.int64), wk / wk.sum(axis=1, keepdims=True)


def hand_sdf(points: np.ndarray, model: HandModel, joints: np.ndarray, kp: np.ndarray) -> np.ndarray:
    """Signed distance (m, negative inside) of ``points`` (N, 3) to the smooth hand surface.

    ``model`` gives the dimensions (radii, palm) and scale; ``joints`` (16, 4, 4)
    and ``kp`` (21, 3) are its joint frames and keypoints in the rest pose.
    """
    d = model.dimensions
    s = model.hand_scale * 1e-3
    fingers = []
    for fi, f in enumerate(FINGERS[1:]):
        r = np.multiply(d["fingers"][f]["radii_mm"], s)
        b = 5 + 4 * fi
        tip_dir = kp[b + 3] - kp[b + 2]
        tip_end = kp[b + 3] - tip_dir / np.linalg.norm(tip_dir) * r[3]
        caps = [tapered_capsule(points, kp[b], kp[b + 1], r[0], r[1]),
                tapered_capsule(points, kp[b + 1], kp[b + 2], r[1], r[2]),
                tapered_capsule(points, kp[b + 2], tip_end, r[2], r[3])]
        fingers.append(smooth_union(caps, _K_FINGER * s))
    th = d["thumb"]
    tr = np.multiply(th["radii_mm"], s)
    tip_dir = kp[4] - kp[3]
    tip_end = kp[4] - tip_dir / np.linalg.norm(tip_dir) * tr[2]
    thumb = smooth_union([tapered_capsule(points, kp[1], kp[2], 1.15 * tr[0], tr[0]),
                          tapered_capsule(points, kp[2], kp[3], tr[0], tr[1]),
                          tapered_capsule(points, kp[3], tip_end, tr[1], tr[2])], _K_FINGER * s)
    palm = d["palm"]
    y_wrist, y_knuckle = 0.0, float(np.mean(kp[[5, 9, 13, 17], 1]))
    half_depth = 0.5 * (palm["proximal_semi_axes_mm"][1] + palm["distal_semi_axes_mm"][1]) * s * 1.05
    slab = palm_slab(points, y_wrist, y_knuckle, palm["proximal_semi_axes_mm"][0] * s * 0.95,
                     palm["distal_semi_axes_mm"][0] * s * 0.92, half_depth)
    cmc = joints[1]
    thenar = ellipsoid(points, cmc[:3, 3] + cmc[:3, :3] @ (np.multiply(th["base_offset_mm"], s)), cmc[:3, :3],
                       np.multiply(th["base_semi_axes_mm"], s) * np.array([1.0, 0.95, 0.9]))
    ulnar_x = kp[17, 0]
    hypothenar = ellipsoid(points, np.array([ulnar_x * 0.85, 0.45 * y_knuckle, -0.45 * half_depth]), np.eye(3),
                           np.array([0.45 * abs(ulnar_x), 0.33 * abs(y_knuckle), 0.75 * half_depth]))
    wrist = ellipsoid(points, np.array([0.0, 0.012 * model.hand_scale, 0.0]), np.eye(3),
                      np.array([0.030, 0.024, 0.020]) * model.hand_scale)
    knuckles = [tapered_capsule(points, np.array([kp[m, 0] * 0.6, 0.45 * y_knuckle, 0.0]), kp[m], r0, r0)
                for m, r0 in zip((5, 9, 13, 17), (np.multiply(d["fingers"][f]["radii_mm"][0], s) for f in FINGERS[1:]))]
    body = smooth_union([slab, thenar, hypothenar, wrist] + knuckles, _K_PALM * s)
    digits = smooth_union(fingers, _K_WEB * s)
    return smooth_min(smooth_min(body, digits, _K_HAND * s), thumb, _K_HAND * s)


def _marching_cubes(volume: np.ndarray, spacing: float, origin: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    from skimage.measure import marching_cubes

    verts, faces, _, _ = marching_cubes(volume, level=0.0, spacing=(spacing,) * 3)
    return verts + origin, faces.astype(np.int64)


def build_surface(model: HandModel, voxel_mm: float = VOXEL_MM) -> HandSurface:
    """The rest mesh of ``model``'s (right-handed) skeleton in :func:`rest_pose`, with skinning weights."""
    kin = model.forward(rest_pose()[None])
    joints, kp = kin.joint_transforms[0], kin.keypoints[0]
    h = voxel_mm * 1e-3 * model.hand_scale
    margin = 0.03 * model.hand_scale
    lo, hi = kp.min(axis=0) - margin, kp.max(axis=0) + margin
    lo[1], hi[2], lo[2] = lo[1], max(hi[2], 0.03 * model.hand_scale), min(lo[2], -0.03 * model.hand_scale)
    hi[1] = max(hi[1], 0.045 * model.hand_scale)
    n = np.ceil((hi - lo) / h).astype(int) + 1
    axes = [lo[i] + h * np.arange(n[i]) for i in range(3)]
    # narrow band: the field on a 4x coarser grid first, exact values only where the surface may pass
    step = 4
    coarse_axes = [a[::step] for a in axes]
    coarse = hand_sdf(np.stack(np.meshgrid(*coarse_axes, indexing="ij"), axis=-1).reshape(-1, 3), model, joints,
                      kp).reshape([len(a) for a in coarse_axes])
    sdf = np.repeat(np.repeat(np.repeat(coarse, step, 0), step, 1), step, 2)[:n[0], :n[1], :n[2]]
    # a fine point lies within (step - 1) h sqrt(3) of its coarse sample; the approximate fields change
    # at most about twice as fast as the distance (the flattest ellipsoid), hence the factor 2
    near = np.abs(sdf) < BAND_FACTOR * step * h * math.sqrt(3.0)
    idx = np.nonzero(near)
    sdf = sdf.copy()
    sdf[idx] = hand_sdf(np.stack([axes[i][idx[i]] for i in range(3)], axis=-1), model, joints, kp)
    sdf[[0, -1]] = sdf[:, [0, -1]] = sdf[:, :, [0, -1]] = h   # closed at the box's faces
    verts, faces = _marching_cubes(sdf.astype(np.float32), h, lo)
    mesh = trimesh.Trimesh(verts, faces, process=True)
    if mesh.volume < 0:
        mesh.invert()
    verts, faces = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    bones, weights = skin_weights(verts, kp)
    return HandSurface(verts, faces, bones, weights)


@functools.lru_cache(maxsize=8)
def _surface(seed: int, voxel_mm: float) -> HandSurface:
    """The right-handed rest surface of seed ``seed`` (cached: a suite or a test reuses its hands)."""
    hand = RandomHand(seed, "right", voxel_mm)
    return build_surface(hand._right, voxel_mm)


class RandomHand:
    """A random hand drawn from ``seed`` (see the module docstring); ``handedness`` 'right' or 'left'.

    Attributes: ``skeleton`` (a :class:`HandModel` of the varied dimensions,
    scale and coupling: its keypoints are the ground truth), ``scale``,
    ``dip_per_pip``, ``factors`` (the draws), ``surface`` (:class:`HandSurface`
    of the right-handed rest mesh, built on first use) and
    ``tracker_hand_scale``: the ratio of this hand's length (wrist to the
    middle fingertip, extended) to the tracker's default hand's, rounded to
    0.01 -- what a user who measured their hand would pass as ``--hand-scale``.
    """

    def __init__(self, seed: int, handedness: str = "right", voxel_mm: float = VOXEL_MM):
        self.seed, self.handedness, self.voxel_mm = int(seed), handedness, float(voxel_mm)
        rng = np.random.default_rng([self.seed, 7])
        dims, self.factors = random_dimensions(rng)
        self.scale = float(rng.uniform(*SCALE_RANGE))
        self.dip_per_pip = float(rng.uniform(*DIP_PER_PIP_RANGE))
        source = f"handtrack hand_shape random seed={self.seed}"
        self.skeleton = HandModel(dims, source, hand_scale=self.scale, handedness=handedness,
                                  dip_per_pip=self.dip_per_pip)
        self._right = HandModel(dims, source, hand_scale=self.scale, handedness="right", dip_per_pip=self.dip_per_pip)
        self._rest_inverse = np.linalg.inv(self.skeleton.forward(rest_pose()[None]).joint_transforms[0])
        length = lambda m: float(np.linalg.norm(m.rest_keypoints_local()[12] - m.rest_keypoints_local()[0]))  # noqa: E731
        self.hand_length_m = length(self._right)
        self.tracker_hand_scale = round(self.hand_length_m / length(HandModel.load()), 2)

    @functools.cached_property
    def surface(self) -> HandSurface:
        return _surface(self.seed, self.voxel_mm)

    @functools.cached_property
    def _rest_vertices(self) -> np.ndarray:
        mirror = np.array([-1.0, 1.0, 1.0]) if self.handedness == "left" else np.ones(3)
        return self.surface.vertices * mirror

    @functools.cached_property
    def _faces(self) -> np.ndarray:
        return self.surface.faces[:, ::-1].copy() if self.handedness == "left" else self.surface.faces

    def keypoints(self, poses: np.ndarray) -> np.ndarray:
        """Ground-truth keypoints (N, 21, 3) m, camera frame, of pose vectors ``poses`` (N, 23)."""
        return self.skeleton.forward(np.asarray(poses, dtype=np.float64).reshape(-1, 23)).keypoints

    def posed_vertices(self, pose: np.ndarray) -> np.ndarray:
        """Surface vertices (V, 3) m, camera frame, of one pose (23,): linear blend skinning."""
        joints = self.skeleton.forward(np.asarray(pose, dtype=np.float64).reshape(1, 23)).joint_transforms[0]
        t = joints @ self._rest_inverse                                   # (16, 4, 4) rest -> posed
        sel = t[self.surface.bones]                                       # (V, k, 4, 4)
        v = self._rest_vertices
        moved = np.einsum("vkab,vb->vka", sel[..., :3, :3], v) + sel[..., :3, 3]
        return np.einsum("vk,vka->va", self.surface.weights, moved)

    def posed_mesh(self, pose: np.ndarray) -> trimesh.Trimesh:
        """The posed surface as a mesh in the camera frame (m)."""
        return trimesh.Trimesh(self.posed_vertices(pose), self._faces, process=False)

    def describe(self) -> dict:
        """JSON-able description of the draw (``hand_shape.json`` of a synthetic session)."""
        return {"format": "handtrack-hand-shape", "version": 1, "shape": "random", "seed": int(self.seed),
                "handedness": self.handedness, "scale": self.scale, "dip_per_pip": self.dip_per_pip,
                "tracker_dip_per_pip": DIP_PER_PIP, "tracker_hand_scale": self.tracker_hand_scale,
                "hand_length_m": self.hand_length_m, "factors": self.factors,
                "segment_lengths_m": self.skeleton.segment_lengths(),
                "dimensions_mm": self.skeleton.dimensions, "vertices": int(len(self.surface.vertices)),
                "faces": int(len(self.surface.faces)),
                "keypoints": "joint rotation centres of the varied skeleton (inside the surface); tips on the "
                             "fingertip surface, on the distal capsule's axis"}


__all__ = ["RandomHand", "HandSurface", "random_dimensions", "hand_sdf", "build_surface", "skin_weights",
           "smooth_min", "smooth_union", "tapered_capsule", "ellipsoid", "palm_slab", "rest_pose",
           "BONE_LENGTH_SPREAD", "THICKNESS_SPREAD", "SCALE_RANGE", "DIP_PER_PIP_RANGE"]
