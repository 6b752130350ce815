"""synth.scene."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from ..pose import POS, QUAT
from ..rotations import quaternion_to_matrix

#: The colour of skin: RGB whose OpenCV U, V is the default skin model's mean (112.8, 157.0) at Y = 150.
SKIN_RGB = (183, 139, 119)


# ============================================================================================
# The scene
# ============================================================================================

@dataclass(frozen=True)
class SceneLayout:
    """Where the person and the room are, camera frame (m), for a right hand (x mirrors for a left one).

    The person faces the camera holding up the right hand, so their body lies
    on the thumb side (+x). The face (skin) is farther (front at 1.11 m) and
    smaller in the image than the hand; everything else is clearly non-skin.
    """

    wall_z_m: float = 2.5
    wall_rgb: tuple[int, int, int] = (150, 165, 185)       # pale blue-grey paint
    torso_centre_m: tuple[float, float, float] = (0.26, 0.36, 1.38)
    torso_size_m: tuple[float, float, float] = (0.42, 0.70, 0.24)
    torso_rgb: tuple[int, int, int] = (40, 60, 120)        # navy shirt
    head_centre_m: tuple[float, float, float] = (0.27, -0.20, 1.20)
    head_radii_m: tuple[float, float, float] = (0.07, 0.095, 0.09)
    face_rgb: tuple[int, int, int] = (176, 131, 112)
    hair_offset_m: tuple[float, float, float] = (0.0, -0.035, 0.02)
    hair_radii_m: tuple[float, float, float] = (0.078, 0.085, 0.092)
    hair_rgb: tuple[int, int, int] = (25, 28, 40)
    hand_rgb: tuple[int, int, int] = SKIN_RGB
    elbow_offset_m: tuple[float, float, float] = (0.06, 0.24, 0.20)   # elbow minus the first frame's wrist
    wrist_radii_m: tuple[float, float] = (0.030, 0.021)              # across, through the forearm at the wrist
    elbow_radii_m: tuple[float, float] = (0.042, 0.038)
    bare_wrist_m: float = 0.03                                        # skin between the wrist and the sleeve
    sleeve_rgb: tuple[int, int, int] = (45, 95, 80)                   # dark green sleeve
    sleeve_scale: float = 1.2


def _unit_rgb(rgb8, gain: float = 1.0) -> tuple[float, float, float]:
    """The renderer's 0..1 linear base colour that shows as 8-bit sRGB ``rgb8`` on a surface facing the light.

    The renderer writes ``(gain * base)^(1/2.2)`` for such a surface (pyrender's
    PBR shader ends with a 2.2 gamma); ``gain`` is measured by
    :func:`light_gain`.
    """
    return tuple(float(np.clip((c / 255.0) ** 2.2 / gain, 0.0, 1.0)) for c in rgb8)


def light_gain(renderer, light: float = 2.0) -> float:
    """Linear brightness (``(out / 255)^2.2``) the renderer gives a white surface facing the camera at 1 m
    under a directional light of intensity ``light`` (the renderer's default 2.0: 0.85, white shows as 237)."""
    plate = trimesh.creation.box(extents=(8.0, 6.0, 0.02))
    plate.apply_translation((0.0, 0.0, 1.0))
    rgb, _ = renderer.render(None, None, extra=[(plate, (1.0, 1.0, 1.0), np.eye(4))], light=light)
    h, w = rgb.shape[:2]
    return float((rgb[h // 2, w // 2].mean() / 255.0) ** 2.2)


def _ellipsoid(centre, radii) -> trimesh.Trimesh:
    m = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    m.apply_scale(np.asarray(radii, dtype=np.float64))
    m.apply_translation(np.asarray(centre, dtype=np.float64))
    return m


def _mirror(v, mirror: float) -> np.ndarray:
    v = np.array(v, dtype=np.float64)
    v[0] *= mirror
    return v


def scene_meshes(layout: SceneLayout, mirror: float = 1.0, gain: float = 1.0
                 ) -> list[tuple[trimesh.Trimesh, tuple, np.ndarray]]:
    """The static scene: wall, torso, face and hair as ``(mesh, rgb 0..1, pose 4x4)`` in the camera frame (m).

    ``mirror`` -1 puts the body on the other side (a left hand); ``gain`` see :func:`light_gain`.
    """
    eye = np.eye(4)
    wall = trimesh.creation.box(extents=(8.0, 6.0, 0.02))
    wall.apply_translation((0.0, 0.0, layout.wall_z_m + 0.01))
    torso = trimesh.creation.box(extents=layout.torso_size_m)
    torso.apply_translation(_mirror(layout.torso_centre_m, mirror))
    head_c = _mirror(layout.head_centre_m, mirror)
    head = _ellipsoid(head_c, layout.head_radii_m)
    hair = _ellipsoid(head_c + np.asarray(layout.hair_offset_m), layout.hair_radii_m)
    return [(wall, _unit_rgb(layout.wall_rgb, gain), eye), (torso, _unit_rgb(layout.torso_rgb, gain), eye),
            (head, _unit_rgb(layout.face_rgb, gain), eye), (hair, _unit_rgb(layout.hair_rgb, gain), eye)]


def _elliptic_frustum(start, end, axis_u, radii0, radii1, sections: int = 24) -> trimesh.Trimesh:
    """A closed tube from ``start`` to ``end`` (m) with elliptic ends: semi-axes ``radii0`` -> ``radii1``
    along ``axis_u`` and the third direction."""
    start, end = np.asarray(start, float), np.asarray(end, float)
    a = end - start
    length = np.linalg.norm(a)
    a = a / length
    u = np.asarray(axis_u, float) - np.dot(axis_u, a) * a
    u = u / np.linalg.norm(u)
    v = np.cross(a, u)
    t = np.linspace(0.0, 2.0 * np.pi, sections, endpoint=False)
    ring = lambda c, r: c + np.outer(np.cos(t) * r[0], u) + np.outer(np.sin(t) * r[1], v)  # noqa: E731
    verts = np.vstack([ring(start, radii0), ring(end, radii1), start, end])
    i = np.arange(sections)
    j = (i + 1) % sections
    n = sections
    faces = np.concatenate([np.stack([i, j, n + j], 1), np.stack([i, n + j, n + i], 1),
                            np.stack([np.full(n, 2 * n), j, i], 1), np.stack([np.full(n, 2 * n + 1), n + i, n + j], 1)])
    return trimesh.Trimesh(verts, faces, process=False)


def forearm_meshes(pose: np.ndarray, elbow_m: np.ndarray, layout: SceneLayout, gain: float = 1.0
                   ) -> list[tuple[trimesh.Trimesh, tuple, np.ndarray]]:
    """The forearm of one frame: bare skin from the wrist, then the sleeve, up to the fixed elbow.

    ``pose`` (23,) the hand's pose (its wrist and thumb direction orient the
    tube's elliptic section), ``elbow_m`` (3,) camera frame. Returns
    ``(mesh, rgb, pose 4x4)`` items in the camera frame.
    """
    wrist = np.asarray(pose[POS], dtype=np.float64)
    across = quaternion_to_matrix(pose[QUAT])[:, 0]
    axis = elbow_m - wrist
    length = float(np.linalg.norm(axis))
    f = min(layout.bare_wrist_m / length, 0.95)  # a bare forearm: skin nearly to the elbow
    r0, r1 = np.asarray(layout.wrist_radii_m), np.asarray(layout.elbow_radii_m)
    r_cuff = r0 + f * (r1 - r0)
    cuff = wrist + f * axis
    skin = _elliptic_frustum(wrist, cuff + 0.01 * axis / length, across, r0, r_cuff)
    sleeve = _elliptic_frustum(cuff, elbow_m, across, r_cuff * layout.sleeve_scale, r1 * layout.sleeve_scale)
    eye = np.eye(4)
    return [(skin, _unit_rgb(layout.hand_rgb, gain), eye), (sleeve, _unit_rgb(layout.sleeve_rgb, gain), eye)]
