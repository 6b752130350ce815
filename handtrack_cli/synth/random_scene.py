"""Random scenes that are not kind to the tracker (issue 14, ``synth --scene random``).

Today's synthetic scene is kind: the hand has the skin model's mean colour,
the light is white and even, the face is far away on the thumb side, a
sleeve starts 3 cm above the wrist and the hand starts open, palm to the
camera. A :class:`SceneSpec` drawn by :func:`draw_scene` from a seed varies
each of those:

* **skin tone** (:data:`SKIN_TONES`): the ten tones of the Monk Skin Tone
  scale (Monk 2019; Google's published swatches, lightest ``mst1`` to
  darkest ``mst10``) and the default skin model's mean colour. Their UV
  (BT.601, OpenCV's ``COLOR_RGB2YUV``) and Mahalanobis radius under the
  default skin model are tabulated by :func:`tone_table`: only the middle
  tones (mst7, mst8) fall inside the model's weak radius; light and dark
  tones lie outside it, as real light and dark skin does for a single
  Gaussian trained on FSD + IBTD.
* **exposure and white balance** (:data:`CASTS`, :func:`sensor_colour`):
  the linear image times an exposure in 0.55..1.4 and per-channel gains of
  an auto white balance gone wrong (warm tungsten, cool daylight, green
  fluorescent, magenta), as a cheap sensor does, applied before the 2.2
  gamma.
* **the face** (:data:`FACE_PLACES`): beside the hand (today's layout),
  behind it (the hand in front of the face in the image), or touching the
  hand's thumb side; the face has the hand's skin tone (one person).
* **the forearm** (:data:`FOREARMS`): a sleeve 3 cm above the wrist, or
  bare skin up to the elbow.
* **another skin-coloured thing in view** (:data:`DISTRACTORS`): none, the
  person's other hand (a random hand of the other side, a different seed),
  or a skin-coloured ball.
* **the starting pose** (:data:`START_POSES`): open palm, back of the hand
  to the camera, side view, fist, pointing; and the side (left or right
  hand).

Depth noise is :func:`~handtrack_cli.synth.kinect_depth`, as for every
synthetic session. A spec is plain data (:meth:`SceneSpec.to_dict` goes into
the session's ``hand_shape.json`` / notes); the same seed gives the same
spec.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import cv2
import numpy as np
import trimesh

from ..errors import ConfigError

#: Monk Skin Tone scale swatches (sRGB), light to dark, and the default skin model's mean colour.
SKIN_TONES: dict[str, tuple[int, int, int]] = {
    "mst1": (246, 237, 228), "mst2": (243, 231, 219), "mst3": (247, 234, 208), "mst4": (234, 218, 186),
    "mst5": (215, 189, 150), "mst6": (160, 126, 86), "mst7": (130, 92, 67), "mst8": (96, 65, 52),
    "mst9": (58, 49, 42), "mst10": (41, 36, 32), "model-mean": (183, 139, 119),
}
#: linear per-channel white-balance gains (R, G, B) of a sensor's auto white balance gone wrong
CASTS: dict[str, tuple[float, float, float]] = {
    "neutral": (1.0, 1.0, 1.0), "warm": (1.30, 1.0, 0.65), "cool": (0.78, 1.0, 1.35),
    "green": (0.85, 1.18, 0.85), "magenta": (1.18, 0.82, 1.12),
}
EXPOSURE_RANGE = (0.55, 1.4)
#: the renderer's light for random scenes: a white surface facing it shows as 252, so the lightest
#: tones (channels up to 247) are reached before exposure and cast (the default light 2.0 tops out at 237)
SCENE_LIGHT = 2.4
FACE_PLACES = ("beside", "behind", "touching")
FOREARMS = ("sleeve", "bare")
DISTRACTORS = ("none", "other-hand", "ball")
START_POSES = ("open-palm", "back", "side", "fist", "point")
HANDEDNESS = ("right", "left")


@dataclass(frozen=True)
class SceneSpec:
    """One drawn scene (see the module docstring); every field a name from the tables above or a number."""

    seed: int
    skin_tone: str = "model-mean"
    exposure: float = 1.0
    cast: str = "neutral"
    face: str = "beside"
    forearm: str = "sleeve"
    distractor: str = "none"
    start: str = "open-palm"
    handedness: str = "right"

    def __post_init__(self):
        for name, value, allowed in (("skin tone", self.skin_tone, tuple(SKIN_TONES)), ("cast", self.cast, tuple(CASTS)),
                                     ("face", self.face, FACE_PLACES), ("forearm", self.forearm, FOREARMS),
                                     ("distractor", self.distractor, DISTRACTORS), ("start", self.start, START_POSES),
                                     ("handedness", self.handedness, HANDEDNESS)):
            if value not in allowed:
                raise ConfigError(f"unknown {name} {value!r} (choose from {', '.join(allowed)})")
        if not (0.2 <= self.exposure <= 3.0):
            raise ConfigError(f"exposure {self.exposure!r} outside 0.2..3")

    @property
    def skin_rgb(self) -> tuple[int, int, int]:
        return SKIN_TONES[self.skin_tone]

    @property
    def gains(self) -> np.ndarray:
        """Linear gains (3,) of the sensor: exposure times the white-balance cast."""
        return self.exposure * np.asarray(CASTS[self.cast], dtype=np.float64)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def label(self) -> str:
        return (f"{self.skin_tone} x{self.exposure:.2f} {self.cast}, face {self.face}, {self.forearm}, "
                f"{self.distractor}, start {self.start}, {self.handedness}")


def draw_scene(seed: int, **fixed) -> SceneSpec:
    """A random :class:`SceneSpec` from ``seed`` (``default_rng([seed, 11])``); ``fixed`` fields are kept as given."""
    rng = np.random.default_rng([int(seed), 11])
    drawn = {
        "skin_tone": str(rng.choice([t for t in SKIN_TONES if t != "model-mean"])),
        "exposure": float(np.round(rng.uniform(*EXPOSURE_RANGE), 3)),
        "cast": str(rng.choice(list(CASTS))),
        "face": str(rng.choice(FACE_PLACES)),
        "forearm": str(rng.choice(FOREARMS)),
        "distractor": str(rng.choice(DISTRACTORS)),
        "start": str(rng.choice(START_POSES)),
        "handedness": str(rng.choice(HANDEDNESS)),
    }
    drawn.update({k: v for k, v in fixed.items() if v is not None})
    return SceneSpec(seed=int(seed), **drawn)


def sensor_colour(rgb: np.ndarray, gains: np.ndarray) -> np.ndarray:
    """``rgb`` (H, W, 3) uint8 sRGB-like (2.2 gamma) through linear per-channel ``gains`` (3,) -> uint8.

    ``out = 255 ((rgb / 255)^2.2 gains)^(1/2.2)``, i.e. ``rgb gains^(1/2.2)``, clipped.
    """
    g = np.asarray(gains, dtype=np.float32) ** np.float32(1.0 / 2.2)
    return np.clip(np.round(np.asarray(rgb, dtype=np.float32) * g), 0, 255).astype(np.uint8)


def uv_of(rgb: np.ndarray) -> np.ndarray:
    """OpenCV BT.601 (U, V) of RGB colours (..., 3) uint8 -> (..., 2) float."""
    a = np.asarray(rgb, dtype=np.uint8).reshape(-1, 1, 3)
    yuv = cv2.cvtColor(a, cv2.COLOR_RGB2YUV).reshape(np.shape(rgb)[:-1] + (3,))
    return yuv[..., 1:].astype(np.float64)


def mahalanobis_radius(uv: np.ndarray, mean, covariance) -> np.ndarray:
    """Mahalanobis radius of (U, V) points (..., 2) under a Gaussian skin model."""
    d = np.asarray(uv, dtype=np.float64) - np.asarray(mean, dtype=np.float64)
    ci = np.linalg.inv(np.asarray(covariance, dtype=np.float64))
    return np.sqrt(np.einsum("...i,ij,...j->...", d, ci, d))


def tone_table(skin_model, exposure: float = 1.0) -> list[dict]:
    """Where every tone x cast lands for ``skin_model``: rows of tone, cast, rgb, (U, V), radius, inside (weak)."""
    rows = []
    for tone, rgb in SKIN_TONES.items():
        for cast, gains in CASTS.items():
            seen = sensor_colour(np.array([[rgb]], np.uint8), exposure * np.asarray(gains))[0, 0]
            uv = uv_of(seen)
            r = float(mahalanobis_radius(uv, skin_model.mean, skin_model.covariance))
            rows.append({"tone": tone, "cast": cast, "rgb": [int(c) for c in seen], "uv": [float(x) for x in uv],
                         "radius": r, "inside_weak": r <= skin_model.weak_radius})
    return rows


# ============================================================================================
# Geometry of the scene (camera frame, metres), given the first frame's hand
# ============================================================================================

def head_centre(spec: SceneSpec, hand_centre_m: np.ndarray, default_m, mirror: float) -> np.ndarray:
    """Centre of the head for ``spec.face`` given the first frame's hand keypoint centroid (3,) m.

    ``beside``: ``default_m`` (today's layout, x mirrored for a left hand);
    ``behind``: 0.25 m straight behind the hand (the hand covers the face in
    the image); ``touching``: the cheek against the hand's thumb side
    (10 cm to the side, 6 cm behind the hand's centre, so the face's front
    lies 3 cm in front of it).
    """
    c = np.asarray(hand_centre_m, dtype=np.float64)
    if spec.face == "behind":
        return c + np.array([0.0, -0.01, 0.25])
    if spec.face == "touching":
        return c + np.array([0.10 * mirror, 0.0, 0.06])
    d = np.array(default_m, dtype=np.float64)
    d[0] *= mirror
    return d


#: the gap (m) left between the hand and a face or ball it would otherwise enter
CONTACT_GAP_M = 0.002
#: the ball's radius (m)
BALL_RADIUS_M = 0.04


def ball_centre(hand_centre_m: np.ndarray, mirror: float) -> np.ndarray:
    """Centre (3,) m of the skin-coloured ball: below the hand on the little-finger side, 5 cm farther."""
    return np.asarray(hand_centre_m, dtype=np.float64) + np.array([-0.13 * mirror, 0.11, 0.05])


def contact_shift(points_m: np.ndarray, direction: np.ndarray, ellipsoids, gap_m: float = CONTACT_GAP_M) -> float:
    """How far (m) to move ``points_m`` (P, 3) along the unit ``direction`` (3,) so that none lies inside any of
    ``ellipsoids`` (pairs of centre (3,) and radii (3,) m, each grown by ``gap_m``); 0 when none does.

    A solid hand cannot enter a head or a ball: where the drawn motion would
    put it there, the hand stops at the surface instead (touching it). The
    shift is the least ``t >= 0`` outside every point's interval of ``t``
    inside an ellipsoid, so a point that would enter one on the way is
    counted too; it varies continuously with the points, so a smooth motion
    stays smooth.
    """
    p = np.asarray(points_m, dtype=np.float64)
    d = np.asarray(direction, dtype=np.float64)
    starts, ends = [], []
    for centre, radii in ellipsoids:   # a few obstacles; the points are vectorised
        r = np.asarray(radii, dtype=np.float64) + gap_m
        q, e = (p - np.asarray(centre, dtype=np.float64)) / r, d / r
        a, b, c = e @ e, 2.0 * (q @ e), np.einsum("ij,ij->i", q, q) - 1.0
        disc = b * b - 4.0 * a * c
        hit = disc > 0
        root = np.sqrt(disc[hit])
        starts.append((-b[hit] - root) / (2 * a))
        ends.append((-b[hit] + root) / (2 * a))
    t0, t1 = np.concatenate(starts), np.concatenate(ends)
    keep = t1 > 0
    t0, t1 = t0[keep], t1[keep]
    candidates = np.concatenate([[0.0], t1])
    free = ~np.any((t0[None] < candidates[:, None]) & (candidates[:, None] < t1[None]), axis=1)
    return float(candidates[free].min())   # the largest end is always free


def ball_mesh(spec: SceneSpec, hand_centre_m: np.ndarray, mirror: float) -> trimesh.Trimesh:
    """A skin-coloured ball (:data:`BALL_RADIUS_M`) at :func:`ball_centre`."""
    m = trimesh.creation.icosphere(subdivisions=3, radius=BALL_RADIUS_M)
    m.apply_translation(ball_centre(hand_centre_m, mirror))
    return m


def other_hand_place(hand_centre_m: np.ndarray, mirror: float) -> np.ndarray:
    """Where the person's other hand's wrist is: on the little-finger side, lower, 12 cm farther (3,) m."""
    return np.asarray(hand_centre_m, dtype=np.float64) + np.array([-0.17 * mirror, 0.14, 0.12])


__all__ = ["SKIN_TONES", "CASTS", "EXPOSURE_RANGE", "FACE_PLACES", "FOREARMS", "DISTRACTORS", "START_POSES",
           "HANDEDNESS", "SCENE_LIGHT", "SceneSpec", "draw_scene", "sensor_colour", "uv_of", "mahalanobis_radius", "tone_table",
           "head_centre", "CONTACT_GAP_M", "BALL_RADIUS_M", "ball_centre", "contact_shift", "ball_mesh", "other_hand_place"]
