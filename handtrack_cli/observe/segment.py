"""Hand detection and isolation: a session frame -> the observation O = (S_O, D_O).

Thesis 3.1 (median filter), 3.2.3 (skin blobs, hysteresis, blob choice) and
2.3.3 (the reference's depth filter around the previous hand):

1. ``preprocess``: 5 x 5 median filter of the RGB frame (3.1);
2. ``skin``: strong / weak / non-skin classes by the UV Gaussian (3.2.1);
3. ``isolate``: strong skin dilated with a circular mask of radius 5; 8-connected
   components of (dilated strong OR weak); a component survives only when it
   holds strong skin (hysteresis) and at least ``min_blob_pixels`` pixels
   (tau_B); the hand blob is the largest (thesis) or the one nearest the
   previous hand (reference); S_O = that blob; D_O = the depth inside S_O within
   the tracking range [z_Tmin, z_Tmax] and, given a previous hand centre,
   within ``hand_radius_m`` of it (2.3.3, which the thesis skipped).

Everything is OpenCV / numpy over whole images; the only Python loop runs over
the few candidate blobs when choosing the nearest.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from ..camera import KINECT_V1, Intrinsics
from ..config import SegmentConfig
from ..io.session import Frame
from ..timing import StageTimer
from .components import skin_components
from .skin_model import SKIN_STRONG, SKIN_WEAK, SkinModel

_AREA, _LEFT, _TOP, _WIDTH, _HEIGHT = (cv2.CC_STAT_AREA, cv2.CC_STAT_LEFT, cv2.CC_STAT_TOP,
                                       cv2.CC_STAT_WIDTH, cv2.CC_STAT_HEIGHT)


@dataclass
class Observation:
    """What the tracker sees of one frame.

    ``skin`` (H, W) uint8 classes (0 non-skin, 128 weak, 255 strong);
    ``mask`` (H, W) bool S_O (the hand blob); ``depth_mm`` (H, W) float32 D_O
    in millimetres, 0 = no observation or filtered out; ``hand_found``;
    ``centroid_m`` (3,) camera-frame centre of D_O's points in metres
    (per-coordinate median) or None; ``centroid_uv`` (2,) pixel centroid of S_O
    or None; ``bbox`` (x0, y0, x1, y1) pixel box of S_O (x1, y1 exclusive) or
    None; ``timing`` seconds per stage (``preprocess``, ``skin``, ``isolate``);
    ``blobs`` the number of skin blobs that passed hysteresis and tau_B;
    ``reason`` why no hand was found ("" when one was).
    """

    skin: np.ndarray
    mask: np.ndarray
    depth_mm: np.ndarray
    hand_found: bool
    centroid_m: np.ndarray | None = None
    centroid_uv: np.ndarray | None = None
    bbox: tuple[int, int, int, int] | None = None
    timing: dict[str, float] = field(default_factory=dict)
    blobs: int = 0
    reason: str = ""


def _blob_points(labels: np.ndarray, label: int, stats: np.ndarray, depth: np.ndarray, lo_mm: float,
                 hi_mm: float, intrinsics: Intrinsics, skin: np.ndarray | None = None):
    """Pixels of blob ``label`` inside its box with depth in [lo_mm, hi_mm] (and ``skin`` != 0 if given).

    Returns ``(sel (h, w) bool over the box, points (n, 3) metres, (x0, y0))``.
    """
    x0, y0, w, h = stats[label, _LEFT], stats[label, _TOP], stats[label, _WIDTH], stats[label, _HEIGHT]
    box_labels = labels[y0:y0 + h, x0:x0 + w]
    box_depth = depth[y0:y0 + h, x0:x0 + w]
    sel = (box_labels == label) & (box_depth >= lo_mm) & (box_depth <= hi_mm)
    if skin is not None:
        sel &= skin[y0:y0 + h, x0:x0 + w] != 0
    vs, us = np.nonzero(sel)
    points = intrinsics.backproject(us + x0, vs + y0, box_depth[vs, us] * 0.001)
    return sel, points, (x0, y0)


def robust_centre(points: np.ndarray) -> np.ndarray | None:
    """Per-coordinate median (3,) of camera-frame points (n, 3), or None when n = 0."""
    return None if len(points) == 0 else np.median(points, axis=0)


class Segmenter:
    """Turns frames into observations with one skin model and one :class:`SegmentConfig`."""

    def __init__(self, skin_model: SkinModel | None = None, cfg: SegmentConfig | None = None):
        self.skin_model = skin_model if skin_model is not None else SkinModel.load()
        self.cfg = cfg if cfg is not None else SegmentConfig()
        r = int(self.cfg.dilate_radius)
        self._dilate_radius = r

    def observe(self, frame: Frame, intrinsics: Intrinsics, previous_centre_m: np.ndarray | None = None
                ) -> Observation:
        """The observation O = (S_O, D_O) of ``frame``; never raises for a frame without a hand.

        ``previous_centre_m`` (3,) is the previous hand centre (camera frame,
        metres) or None (first frame, lost track): it picks the blob under
        ``blob_choice = 'nearest'`` and limits D_O to ``hand_radius_m`` around it.
        """
        cfg = self.cfg
        clock = StageTimer(("preprocess", "skin", "isolate"))
        with clock("preprocess"):
            rgb = np.ascontiguousarray(frame.rgb)
            if cfg.median_ksize > 1:
                rgb = cv2.medianBlur(rgb, cfg.median_ksize)
        with clock("skin"):
            classes = self.skin_model.classify(rgb)
        with clock("isolate"):
            obs = self._isolate(classes, frame.depth, intrinsics, previous_centre_m)
        obs.timing = clock.seconds
        return obs

    # -- stage 3 ---------------------------------------------------------------------------
    def _isolate(self, classes: np.ndarray, depth: np.ndarray, intrinsics: Intrinsics,
                 previous: np.ndarray | None) -> Observation:
        cfg = self.cfg
        h, w = classes.shape
        labels, stats, centroids, has_strong = skin_components(classes, self._dilate_radius)
        area = stats[:, _AREA]
        candidates = np.flatnonzero(has_strong & (area >= max(cfg.min_blob_pixels, 1)))
        empty_depth = np.zeros((h, w), dtype=np.float32)
        if len(candidates) == 0:
            return Observation(classes, np.zeros((h, w), dtype=bool), empty_depth, False,
                               reason="no skin blob")
        lo_mm, hi_mm = 1000.0 * cfg.depth_min_m, 1000.0 * cfg.depth_max_m
        prev = None if previous is None else np.asarray(previous, dtype=np.float64).reshape(3)

        chosen_points = None
        skin = None if cfg.mask_dilated else classes  # S_O: the blob's skin pixels, without the dilation ring
        if cfg.blob_choice == "largest" or prev is None or len(candidates) == 1:
            label = int(candidates[np.argmax(area[candidates])])
        else:
            # Nearest blob: in 3D where a blob has depth in range, else in the image.
            dist3 = np.full(len(candidates), np.inf)
            found = {}
            for i, k in enumerate(candidates):  # a handful of blobs, not pixels
                found[k] = _blob_points(labels, int(k), stats, depth, lo_mm, hi_mm, intrinsics, skin)
                c = robust_centre(found[k][1])
                if c is not None:
                    dist3[i] = np.linalg.norm(c - prev)
            if np.isfinite(dist3).any():
                label = int(candidates[np.argmin(dist3)])
            elif prev[2] > 0:
                uv_prev = intrinsics.project(prev)
                label = int(candidates[np.argmin(np.linalg.norm(centroids[candidates] - uv_prev, axis=1))])
            else:
                label = int(candidates[np.argmax(area[candidates])])
            chosen_points = found[label]

        mask = labels == label
        if skin is not None:
            mask &= skin != 0
        x0, y0 = int(stats[label, _LEFT]), int(stats[label, _TOP])
        bbox = (x0, y0, x0 + int(stats[label, _WIDTH]), y0 + int(stats[label, _HEIGHT]))
        centroid_uv = centroids[label].astype(np.float64)
        sel, points, _ = chosen_points or _blob_points(labels, label, stats, depth, lo_mm, hi_mm, intrinsics,
                                                        skin)
        if prev is not None and len(points):
            near = np.linalg.norm(points - prev, axis=1) <= cfg.hand_radius_m
            if not near.all():
                keep = np.zeros_like(sel)
                keep[sel] = near
                sel, points = keep, points[near]
        depth_mm = empty_depth
        box = (slice(bbox[1], bbox[3]), slice(bbox[0], bbox[2]))
        depth_mm[box][sel] = depth[box][sel]
        blobs = len(candidates)
        if len(points) == 0:
            return Observation(classes, mask, depth_mm, False, None, centroid_uv, bbox, blobs=blobs,
                               reason="no valid depth in range on the hand blob")
        return Observation(classes, mask, depth_mm, True, robust_centre(points), centroid_uv, bbox, blobs=blobs)


# --------------------------------------------------------------------------------------------
# Benchmark
# --------------------------------------------------------------------------------------------

def colours_of_class(model: SkinModel, cls: int, step: int = 4) -> np.ndarray:
    """(n, 3) uint8 RGB colours (an RGB grid of ``step``) that ``model`` classifies as ``cls``."""
    g = np.arange(0, 256, step, dtype=np.uint8)
    cube = np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 1, 3)
    return cube[model.classify(cube)[:, 0] == cls, 0]


def synthetic_frame(model: SkinModel | None = None, width: int = 640, height: int = 480, seed: int = 0
                    ) -> tuple[Frame, Intrinsics]:
    """A test scene (RGB-D frame and intrinsics): a hand-sized strong-skin ellipse with a weak rim
    at 0.6 m, a smaller face disc at 1.2 m, a background of non-skin patches at 1.5 m and 5 %
    depth holes."""
    model = model or SkinModel.load()
    rng = np.random.default_rng(seed)
    strong, weak, non = (colours_of_class(model, c) for c in (SKIN_STRONG, SKIN_WEAK, 0))
    # Background: 16 x 16 patches of non-skin colours (a median filter keeps patches, unlike pixel noise).
    patches = non[rng.integers(0, len(non), ((height + 15) // 16, (width + 15) // 16))]
    rgb = np.repeat(np.repeat(patches, 16, axis=0), 16, axis=1)[:height, :width].copy()
    depth = np.full((height, width), 1500, dtype=np.uint16)
    s = width / 640
    hand = np.zeros((height, width), np.uint8)
    cv2.ellipse(hand, (int(250 * s), int(260 * s)), (int(70 * s), int(100 * s)), 20, 0, 360, 1, -1)
    rim = cv2.dilate(hand, np.ones((7, 7), np.uint8)).astype(bool) & ~hand.astype(bool)
    face = np.zeros((height, width), np.uint8)
    cv2.circle(face, (int(480 * s), int(150 * s)), int(45 * s), 1, -1)
    rgb[hand.astype(bool) | face.astype(bool)] = strong[len(strong) // 2]
    rgb[rim] = weak[len(weak) // 2]
    depth[hand.astype(bool) | rim] = 600
    depth[face.astype(bool)] = 1200
    depth[rng.random((height, width)) < 0.05] = 0
    k = Intrinsics(KINECT_V1.fx * s, KINECT_V1.fy * s, (width - 1) / 2, (height - 1) / 2)
    return Frame(0, np.ascontiguousarray(rgb), depth), k
