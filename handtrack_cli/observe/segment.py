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

That is ``segment.isolation = "skin"``. Beyond the thesis (issue 15), the
default ``"depth+skin"`` starts from depth, so a face the hand touches in the
image, a body or a table is never the hand, and a colour cast does not lose it:

1. ``isolate``: the depth-first hand candidate
   (:func:`~handtrack_cli.observe.hand_candidate.hand_candidate`: depth-aware
   blobs, the nearest hand-sized one, the arm cut at the wrist from its width
   profile, the previous hand preferred) and the working range from it,
   bounded by [z_Tmin, z_Tmax];
2. ``preprocess`` and ``skin``: the median filter (in the candidate's box only,
   where skin matters) and the skin model adapted to the session from the candidate's
   pixels (:class:`~handtrack_cli.observe.skin_adapt.AdaptiveSkin`), blended
   with the prior; strong / weak classes and hysteresis as above;
3. S_O = the candidate's skin pixels (skin refines the silhouette: a sleeve,
   a shadow; a non-skin rim no thicker than ``skin_rim_px``, where the hand's
   colour blends with the background, stays), or the candidate itself when skin covers less than
   ``min_skin_fraction`` of it (the colour cannot be trusted on that frame);
   D_O = the depth inside S_O within the working range (and ``hand_radius_m``
   of the previous hand).

``"depth"`` (and every depth-only session, whose frames have ``rgb = None``)
uses the candidate alone. Where no depth candidate is found but colour is
there, ``"depth+skin"`` falls back to the skin blobs.

Everything is OpenCV / numpy over whole images; the only Python loops run over
the few candidate blobs.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from .._reductions import column_medians
from ..camera import Intrinsics
from ..config import AdaptConfig, CandidateConfig, SegmentConfig
from ..io.session import Frame
from ..timing import StageTimer
from .components import hysteresis, skin_components
from .hand_candidate import hand_candidate
from .skin_adapt import AdaptiveSkin
from .skin_model import SkinModel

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
    or None; ``bbox`` (x0, y0, x1, y1) pixel box of S_O (x1, y1 exclusive; D_O lies in it too) or
    None; ``timing`` seconds per stage (``preprocess``, ``skin``, ``isolate``);
    ``blobs`` the number of skin blobs that passed hysteresis and tau_B (or
    of depth blobs examined); ``reason`` why no hand was found ("" when one
    was). Depth-first isolation also gives ``candidate`` (H, W) bool the
    depth candidate before skin refined it (None: skin isolation or none
    found), ``range_m`` (near, far) the working range of D_O, metres, and
    ``colour`` how S_O was made: "skin" (skin blobs), "refined" (candidate
    and skin), "depth" (candidate alone: no colour, isolation "depth", or
    skin covering too little of it). ``skin`` is all zeros when no colour was
    classified; with a depth candidate it is classified only in the
    candidate's box (grown by ``dilate_radius`` + :data:`SKIN_BOX_PAD_PX`).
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
    candidate: np.ndarray | None = None
    range_m: tuple[float, float] | None = None
    colour: str = "skin"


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


#: With depth-first isolation, skin is classified in the candidate's box grown by the dilation radius and this
#: many pixels (the rest of the frame's classes stay 0).
SKIN_BOX_PAD_PX = 8


def _box_around(mask: np.ndarray, pad: int) -> tuple[slice, slice]:
    """The (row, column) slices of ``mask``'s bounding box grown by ``pad`` pixels (inside the image)."""
    h, w = mask.shape
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    return (slice(max(0, int(rows[0]) - pad), min(h, int(rows[-1]) + pad + 1)),
            slice(max(0, int(cols[0]) - pad), min(w, int(cols[-1]) + pad + 1)))


def _thick(mask: np.ndarray, radius_px: int) -> np.ndarray:
    """The parts of ``mask`` (h, w) bool that a disc of ``radius_px`` pixels fits in (its morphological
    opening): a sleeve or a shadow, not a rim one or two pixels wide. ``radius_px`` 0: ``mask`` itself."""
    if radius_px <= 0:
        return mask
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius_px + 1, 2 * radius_px + 1))
    return cv2.morphologyEx(np.ascontiguousarray(mask).view(np.uint8), cv2.MORPH_OPEN, disc).view(bool)


def median_filtered(rgb: np.ndarray, ksize: int, box: tuple[slice, slice] | None = None) -> np.ndarray:
    """The ``ksize`` x ``ksize`` median filter of ``rgb`` (H, W, 3) uint8 (thesis 3.1; none when ksize <= 1),
    of the whole frame or only of its ``box`` (row, column slices; returned box-sized). The box is filtered
    with its surroundings, so its pixels are those of the whole frame's filter."""
    if box is None:
        rgb = np.ascontiguousarray(rgb)
        return cv2.medianBlur(rgb, ksize) if ksize > 1 else rgb
    if ksize <= 1:
        return np.ascontiguousarray(rgb[box])
    h, w = rgb.shape[:2]
    r = ksize // 2
    (rows, cols) = box
    y0, y1 = max(0, rows.start - r), min(h, rows.stop + r)
    x0, x1 = max(0, cols.start - r), min(w, cols.stop + r)
    out = cv2.medianBlur(np.ascontiguousarray(rgb[y0:y1, x0:x1]), ksize)
    return out[rows.start - y0:rows.stop - y0, cols.start - x0:cols.stop - x0]


def robust_centre(points: np.ndarray) -> np.ndarray | None:
    """Per-coordinate median (3,) of camera-frame points (n, 3), or None when n = 0."""
    return None if len(points) == 0 else column_medians(points)


class Segmenter:
    """Turns the frames of one session into observations.

    ``skin_model`` the prior skin model; ``cfg`` the :class:`SegmentConfig`,
    ``candidate_cfg`` the :class:`CandidateConfig` and ``adapt_cfg`` the
    :class:`AdaptConfig` (defaults when None). Stateful: the skin model adapts
    to the frames seen (:attr:`adaptive`), so use one Segmenter per session,
    frames in order.
    """

    def __init__(self, skin_model: SkinModel | None = None, cfg: SegmentConfig | None = None,
                 candidate_cfg: CandidateConfig | None = None, adapt_cfg: AdaptConfig | None = None):
        self.skin_model = skin_model if skin_model is not None else SkinModel.load()
        self.cfg = cfg if cfg is not None else SegmentConfig()
        self.candidate_cfg = candidate_cfg if candidate_cfg is not None else CandidateConfig()
        self.adapt_cfg = adapt_cfg if adapt_cfg is not None else AdaptConfig()
        self.adaptive = AdaptiveSkin(self.skin_model, self.adapt_cfg)
        r = int(self.cfg.dilate_radius)
        self._dilate_radius = r

    @classmethod
    def from_config(cls, cfg, skin_model: SkinModel | None = None) -> "Segmenter":
        """The Segmenter of a whole :class:`~handtrack_cli.config.Config` (skin model from ``cfg.skin``
        unless given)."""
        return cls(skin_model if skin_model is not None else SkinModel.from_config(cfg.skin), cfg.segment,
                   cfg.candidate, cfg.adapt)

    def observe(self, frame: Frame, intrinsics: Intrinsics, previous_centre_m: np.ndarray | None = None,
                previous_curl: float | None = None) -> Observation:
        """The observation O = (S_O, D_O) of ``frame``; never raises for a frame without a hand.

        ``previous_centre_m`` (3,) is the previous hand centre (camera frame,
        metres) or None (first frame, lost track): it picks the blob under
        ``blob_choice = 'nearest'`` (the candidate within ``track_gate_m``) and
        limits D_O to ``hand_radius_m`` around it. ``previous_curl``: how closed
        the previous pose's fingers were (:func:`~handtrack_cli.pose.finger_curl`)
        or None (no previous pose); below ``candidate.merge_max_curl`` the depth
        candidate may join the parts of a split (``merge_width_ratio``). A frame
        whose ``rgb`` is None (a depth-only session) is isolated from depth alone.
        """
        isolation = self.cfg.isolation if frame.rgb is not None else "depth"
        if isolation == "skin":
            return self._observe_skin(frame, intrinsics, previous_centre_m)
        return self._observe_depth(frame, intrinsics, previous_centre_m, isolation, previous_curl)

    def _observe_skin(self, frame: Frame, intrinsics: Intrinsics, previous_centre_m) -> Observation:
        """Thesis 3.2.3: skin blobs, the fixed skin model."""
        cfg = self.cfg
        clock = StageTimer(("preprocess", "skin", "isolate"))
        with clock("preprocess"):
            rgb = median_filtered(frame.rgb, cfg.median_ksize)
        with clock("skin"):
            classes = self.skin_model.classify(rgb)
        with clock("isolate"):
            obs = self._isolate(classes, frame.depth, intrinsics, previous_centre_m)
        obs.timing = clock.seconds
        return obs

    def _observe_depth(self, frame: Frame, intrinsics: Intrinsics, previous_centre_m, isolation: str,
                       previous_curl: float | None = None) -> Observation:
        """Depth-first: the hand candidate, refined by adapted skin when ``isolation`` is 'depth+skin'."""
        cfg = self.cfg
        clock = StageTimer(("preprocess", "skin", "isolate"))
        use_skin = isolation == "depth+skin"
        rgb = None
        depth = frame.depth
        h, w = depth.shape
        with clock("isolate"):
            join = previous_curl is not None and previous_curl < self.candidate_cfg.merge_max_curl
            cand = hand_candidate(depth, intrinsics, self.candidate_cfg, (cfg.depth_min_m, cfg.depth_max_m),
                                  previous_centre_m, join=join)
        # skin matters only around the candidate: filtered and classified in its box (the skin-blob
        # fallback, without a candidate, looks at the whole frame)
        box = _box_around(cand.mask, self._dilate_radius + SKIN_BOX_PAD_PX) if cand.found else None
        with clock("preprocess"):
            if use_skin:
                rgb = median_filtered(frame.rgb, cfg.median_ksize, box)
        with clock("skin"):
            classes = np.zeros((h, w), np.uint8)
            if use_skin:
                classify = self.adaptive.classify if self.adapt_cfg.enabled else self.skin_model.classify
                if box is not None:
                    if self.adapt_cfg.enabled:
                        self.adaptive.update(rgb, cand.mask[box])
                    classes[box] = classify(rgb)
                else:
                    classes = classify(rgb)
        with clock("isolate"):
            if not cand.found:
                if use_skin:  # no depth candidate: the skin blobs, as the thesis does
                    obs = self._isolate(classes, depth, intrinsics, previous_centre_m)
                    obs.reason = obs.reason and f"{cand.reason}; {obs.reason}"
                else:
                    obs = Observation(classes, np.zeros((h, w), bool), np.zeros((h, w), np.float32), False,
                                      blobs=cand.blobs, reason=cand.reason, colour="depth")
            else:
                obs = self._from_candidate(cand, classes, depth, intrinsics, previous_centre_m, use_skin, box)
        obs.timing = clock.seconds
        return obs

    def _from_candidate(self, cand, classes: np.ndarray, depth: np.ndarray, intrinsics: Intrinsics,
                        previous, use_skin: bool, box) -> Observation:
        cfg = self.cfg
        h, w = depth.shape
        # everything below runs in the candidate's bounding box ``win`` (S_O and D_O are empty outside it)
        win = _box_around(cand.mask, 0)
        y0, x0 = win[0].start, win[1].start
        mask, colour = cand.mask[win], "depth"
        d = depth[win]
        if use_skin:
            skin = np.zeros((h, w), dtype=bool)
            skin[box] = hysteresis(classes[box], self._dilate_radius)
            skin = skin[win]
            if not cfg.mask_dilated:
                skin &= classes[win] != 0
            refined = mask & ~_thick(mask & ~skin, cfg.skin_rim_px)
            if refined.sum() >= cfg.min_skin_fraction * mask.sum():
                mask, colour = refined, "refined"
        lo_mm, hi_mm = 1000.0 * cand.range_m[0], 1000.0 * cand.range_m[1]
        sel = mask & (d >= lo_mm) & (d <= hi_mm)
        vs, us = np.nonzero(sel)
        points = intrinsics.backproject(us + x0, vs + y0, d[vs, us] * 0.001)
        if previous is not None and len(points):
            near = np.linalg.norm(points - np.asarray(previous, dtype=np.float64).reshape(3), axis=1) \
                <= cfg.hand_radius_m
            if not near.all():
                sel[vs[~near], us[~near]] = False
                points = points[near]
        depth_mm = np.zeros((h, w), np.float32)
        depth_mm[win] = np.where(sel, d, 0)
        mv, mu = np.nonzero(mask)
        mv, mu = mv + y0, mu + x0
        bbox = (int(mu.min()), int(mv.min()), int(mu.max()) + 1, int(mv.max()) + 1)
        centroid_uv = np.array([mu.mean(), mv.mean()])
        full = np.zeros((h, w), dtype=bool)
        full[win] = mask
        found = len(points) > 0
        return Observation(classes, full, depth_mm, found, robust_centre(points) if found else None, centroid_uv,
                           bbox, blobs=cand.blobs, reason="" if found else "no valid depth in range on the hand",
                           candidate=cand.mask, range_m=cand.range_m, colour=colour)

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
