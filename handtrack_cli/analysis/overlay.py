"""Overlay videos of a tracking run (``handtrack render-overlay``), as the thesis's visualisation (4.1).

Each video frame shows, side by side:

* the RGB frame (a depth-only session: its depth image in grey) with the
  hand model rendered in the tracked pose (a real, shaded OpenGL render with
  the session's intrinsics) blended over it as a transparent coloured
  overlay, optionally with the 21-keypoint skeleton and the landmark
  network's 21 landmarks as the tracker stored them (``landmarks/uv``: where
  the network and the fitted model disagree); the objective score in
  the bottom-left corner, the frame number and the status at the top
  (:meth:`OverlayComposer.picture` draws this panel, and the pictures of
  ``handtrack report``);
* the depth frame with the skin mask S_O of the observation painted over it;
* optionally (``energy``) the per-pixel depth difference
  ``min(|D_O - D_R|, tau_M2)`` whose sum is the accumulator A_delta of eq.
  3.27 (fig. 4.1b), D_O the observation's depth and D_R the depth the
  tracker's :class:`~handtrack_cli.render.DepthRenderer` renders;
* optionally (``swarm``) a strip of miniatures of the last generation's
  hypotheses, best first (fig. 4.1a), from the ``swarm/*`` datasets that
  ``track --save-swarm`` writes.

By default the video shows the session frames that have a row in
``poses.h5`` (:func:`overlay_frames`; ``all_frames`` shows every frame of
the range). Frames whose status is "no hand", bad frames and, with
``all_frames``, frames without a row are drawn without a model, never
skipped. The video is H.264 in MP4 (yuv420p, even size) written with
PyAV: OpenCV's wheels cannot encode H.264 (facts.md, Video).
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import cv2
import numpy as np

from ..camera import Intrinsics, Roi
from ..config import Config, from_dict
from ..errors import ConfigError, FormatError, HandtrackError
from ..io.frames import select_frames
from ..io.poses import STATUS_NAMES, Poses
from ..io.session import BadFrame, Frame, Session

log = logging.getLogger("handtrack")

#: Bones of the 21-keypoint skeleton (formats.md 2 order): the five finger chains from the wrist, and the palm.
BONES = (
    (0, 1), (1, 2), (2, 3), (3, 4),
    (0, 5), (5, 6), (6, 7), (7, 8),
    (0, 9), (9, 10), (10, 11), (11, 12),
    (0, 13), (13, 14), (14, 15), (15, 16),
    (0, 17), (17, 18), (18, 19), (19, 20),
    (5, 9), (9, 13), (13, 17),
)
#: Colour of each finger's bones and keypoints (RGB): palm/wrist, thumb, index, middle, ring, little.
FINGER_COLOURS = ((255, 255, 255), (255, 80, 80), (255, 200, 40), (80, 220, 80), (60, 160, 255), (200, 90, 255))
#: Swarm tiles: the crop around a hypothesis's keypoints, padded by this fraction of its size, at least this many pixels.
CROP_PADDING = 0.15
CROP_MIN_PX = 16.0
MODEL_COLOUR = (0.25, 0.75, 1.0)  # RGB 0..1 of the rendered model
MASK_COLOUR = np.array([255, 60, 200], dtype=np.float32)  # skin mask painted over depth
LANDMARK_COLOUR = (255, 255, 0)  # RGB of the network's landmarks (hollow rings, apart from the skeleton's dots)


@dataclass(frozen=True)
class OverlayOptions:
    """What a frame of the overlay shows beyond the two main panels."""

    keypoints: bool = False  # the 21-keypoint skeleton over the RGB panel
    landmarks: bool = False  # the landmark network's 21 landmarks (poses.h5 landmarks/uv) over the RGB panel
    swarm: bool = False  # miniatures of the last generation's hypotheses
    energy: bool = False  # the per-pixel depth-difference map (eq. 3.27)
    alpha: float = 0.55  # opacity of the rendered model over the RGB frame
    swarm_columns: int = 8  # miniatures per row of the swarm strip


# ---------------------------------------------------------------------------
# Pure image functions (arrays in, arrays out)
# ---------------------------------------------------------------------------

def blend_model(rgb: np.ndarray, model_rgb: np.ndarray, model_depth_m: np.ndarray, alpha: float) -> np.ndarray:
    """The frame with the rendered model blended over it where the model covers a pixel.

    ``rgb`` (H, W, 3) uint8 frame, ``model_rgb`` (H, W, 3) uint8 shaded
    render, ``model_depth_m`` (H, W) float metres (0 = background),
    ``alpha`` in [0, 1]. Returns (H, W, 3) uint8: ``(1 - alpha) rgb + alpha
    model`` on covered pixels, ``rgb`` elsewhere.
    """
    covered = (np.asarray(model_depth_m) > 0)[..., None]
    mixed = (1.0 - alpha) * rgb.astype(np.float32) + alpha * model_rgb.astype(np.float32)
    return np.where(covered, np.clip(np.rint(mixed), 0, 255).astype(np.uint8), rgb)


def depth_image(depth_mm: np.ndarray, near_mm: float, far_mm: float) -> np.ndarray:
    """Grey (H, W, 3) uint8 image of a depth map in mm: ``near_mm`` white, ``far_mm`` and beyond dark grey, 0 black.

    Grey level ``255 - 215 (d - near) / (far - near)`` clipped to [40, 255] for
    measured pixels (d > 0); unknown depth (0) is black.
    """
    d = np.asarray(depth_mm, dtype=np.float32)
    grey = 255.0 - 215.0 * (d - near_mm) / max(far_mm - near_mm, 1e-6)
    grey = np.where(d > 0, np.clip(grey, 40.0, 255.0), 0.0).astype(np.uint8)
    return np.repeat(grey[..., None], 3, axis=2)


def paint_mask(image: np.ndarray, mask: np.ndarray, colour=MASK_COLOUR, opacity: float = 0.5) -> np.ndarray:
    """``image`` (H, W, 3) uint8 with ``mask`` (H, W) bool pixels mixed with ``colour`` (RGB) at ``opacity``."""
    mixed = (1.0 - opacity) * image.astype(np.float32) + opacity * np.asarray(colour, dtype=np.float32)
    return np.where(np.asarray(mask, dtype=bool)[..., None], np.rint(mixed).astype(np.uint8), image)


def depth_difference(observed_mm: np.ndarray, rendered_m: np.ndarray, tau_mm: float) -> np.ndarray:
    """Per-pixel term of the accumulator A_delta (eq. 3.27): ``min(|D_O - D_R|, tau_M2)`` in mm.

    ``observed_mm`` (H, W) D_O in mm (0 = none), ``rendered_m`` (H, W) D_R in
    metres (0 = background), ``tau_mm`` the clamp tau_M2. Returns (H, W)
    float32 mm, NaN where neither map has depth (no pixel of either).
    """
    o = np.asarray(observed_mm, dtype=np.float32)
    r = np.asarray(rendered_m, dtype=np.float32) * np.float32(1000.0)
    diff = np.minimum(np.abs(o - r), np.float32(tau_mm))
    return np.where((o > 0) | (r > 0), diff, np.float32(np.nan))


def energy_image(difference_mm: np.ndarray, tau_mm: float) -> np.ndarray:
    """Colour (H, W, 3) uint8 RGB of :func:`depth_difference` on the turbo map: 0 mm dark violet, through blue,
    green and yellow, to dark red at ``tau_mm``; NaN (no depth in either map) black."""
    d = np.asarray(difference_mm, dtype=np.float32)
    level = np.clip(np.nan_to_num(d, nan=0.0) / np.float32(tau_mm) * 255.0, 0, 255).astype(np.uint8)
    rgb = cv2.cvtColor(cv2.applyColorMap(level, cv2.COLORMAP_TURBO), cv2.COLOR_BGR2RGB)
    rgb[~np.isfinite(d)] = 0
    return rgb


def draw_skeleton(image: np.ndarray, keypoints_uv: np.ndarray, thickness: int = 1) -> np.ndarray:
    """``image`` (H, W, 3) uint8 RGB with the 21-keypoint skeleton drawn in place; ``keypoints_uv`` (21, 2) pixels.

    Bones are :data:`BONES`, coloured per finger; non-finite keypoints are skipped.
    """
    uv = np.asarray(keypoints_uv, dtype=np.float64)
    ok = np.all(np.isfinite(uv), axis=1)
    pts = np.zeros((len(uv), 2), dtype=np.int32)
    pts[ok] = np.rint(uv[ok]).astype(np.int32)
    finger = lambda k: 0 if k == 0 else (k - 1) // 4 + 1  # noqa: E731
    for a, b in BONES:
        if ok[a] and ok[b]:
            cv2.line(image, tuple(map(int, pts[a])), tuple(map(int, pts[b])), FINGER_COLOURS[finger(b)], thickness,
                     cv2.LINE_AA)
    radius = max(1, thickness + 1)
    for k in np.flatnonzero(ok):
        cv2.circle(image, tuple(map(int, pts[k])), radius, FINGER_COLOURS[finger(k)], -1, cv2.LINE_AA)
    return image


def draw_landmarks(image: np.ndarray, landmarks_uv: np.ndarray, radius: int = 3) -> np.ndarray:
    """``image`` (H, W, 3) uint8 RGB with ``landmarks_uv`` (21, 2) pixels drawn in place as rings of
    :data:`LANDMARK_COLOUR` with a dark rim; non-finite landmarks are skipped."""
    uv = np.asarray(landmarks_uv, dtype=np.float64)
    for u, v in uv[np.all(np.isfinite(uv), axis=1)]:
        centre = (int(round(u)), int(round(v)))
        cv2.circle(image, centre, radius + 1, (0, 0, 0), 1, cv2.LINE_AA)
        cv2.circle(image, centre, radius, LANDMARK_COLOUR, 1, cv2.LINE_AA)
    return image


def put_text(image: np.ndarray, text: str, corner: str) -> np.ndarray:
    """``text`` drawn in place at the ``'top-left'`` or ``'bottom-left'`` corner of ``image``, on a dark box."""
    h = image.shape[0]
    scale = max(0.3, h / 480.0 * 0.6)
    thick = 1 if scale < 0.8 else 2
    (tw, th), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, thick)
    pad = max(2, int(4 * scale))
    y = pad + th if corner == "top-left" else h - pad - base
    cv2.rectangle(image, (0, y - th - pad), (tw + 2 * pad, y + base + pad // 2), (0, 0, 0), -1)
    cv2.putText(image, text, (pad, y), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), thick, cv2.LINE_AA)
    return image


def even_size(image: np.ndarray) -> np.ndarray:
    """``image`` padded with black to even width and height (yuv420p needs both even)."""
    h, w = image.shape[:2]
    if h % 2 == 0 and w % 2 == 0:
        return image
    return cv2.copyMakeBorder(image, 0, h % 2, 0, w % 2, cv2.BORDER_CONSTANT, value=(0, 0, 0))


# ---------------------------------------------------------------------------
# Files: the optional swarm datasets, the H.264 writer
# ---------------------------------------------------------------------------

def swarm_of(poses: Poses, path: Path) -> tuple[np.ndarray, np.ndarray]:
    """The last generation of every row, (N, P, 23) hypotheses and (N, P) scores, as ``track --save-swarm``
    writes them (``swarm/*`` datasets, read by :func:`~handtrack_cli.io.read_poses`).

    Rows missing from the swarm datasets (an interrupted write) are NaN, i.e.
    drawn without miniatures. Raises :class:`FormatError` naming the file
    when the run saved no swarm.
    """
    if poses.swarm_hypotheses is None or poses.swarm_scores is None:
        raise FormatError("no swarm/hypotheses and swarm/scores datasets (track with --save-swarm)", path)
    h = np.asarray(poses.swarm_hypotheses, dtype=np.float64)
    s = np.asarray(poses.swarm_scores, dtype=np.float64)
    missing = len(poses) - h.shape[0]
    if missing > 0:
        h = np.concatenate([h, np.full((missing, *h.shape[1:]), np.nan)])
        s = np.concatenate([s, np.full((missing, s.shape[1]), np.nan)])
    return h, s


class H264Writer:
    """An H.264 (yuv420p) MP4 that browsers play, one RGB frame at a time, written with PyAV (libx264).

    ``width`` and ``height`` must be even. The file is finalised by
    :meth:`close` (also on an exception inside ``with``), so an interrupted
    run leaves a playable video of the frames written so far.
    """

    def __init__(self, path: str | Path, width: int, height: int, fps: float, crf: int = 20):
        import av

        if width % 2 or height % 2:
            raise ValueError(f"H.264 yuv420p needs an even size, got {width}x{height}")
        self.path, self.width, self.height = Path(path), width, height
        try:
            self._container = av.open(str(self.path), mode="w", format="mp4", options={"movflags": "+faststart"})
        except (OSError, av.error.FFmpegError) as e:
            raise HandtrackError(f"cannot create ({e})", self.path) from None
        self._stream = self._container.add_stream("libx264", rate=Fraction(fps).limit_denominator(1001))
        self._stream.width, self._stream.height = width, height
        self._stream.pix_fmt = "yuv420p"
        self._stream.options = {"crf": str(crf), "preset": "veryfast"}
        self.frames = 0

    def write(self, rgb: np.ndarray) -> None:
        """Append one (height, width, 3) uint8 RGB frame."""
        import av

        if rgb.shape != (self.height, self.width, 3):
            raise ValueError(f"frame must be {self.height}x{self.width}x3, got {rgb.shape}")
        frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24")
        for packet in self._stream.encode(frame):
            self._container.mux(packet)
        self.frames += 1

    def close(self) -> None:
        if self._container is None:
            return
        try:
            for packet in self._stream.encode():
                self._container.mux(packet)
        finally:
            self._container.close()
            self._container = None

    def __enter__(self) -> "H264Writer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# ---------------------------------------------------------------------------
# Composition of one video frame
# ---------------------------------------------------------------------------

def run_config(poses: Poses, path: Path) -> Config:
    """The configuration a run used (its ``config`` attribute); the defaults if it recorded none."""
    text = poses.attrs.get("config", "")
    if not text:
        log.warning("%s: no config attribute; drawing with the default configuration", path)
        return Config()
    try:
        return from_dict(json.loads(text), "config attribute")
    except (ValueError, ConfigError) as e:
        raise FormatError(f"config attribute unusable ({e})", path) from None


def run_skin_model(poses: Poses, cfg: Config, path: Path):
    """The skin model a run used: its ``skin_model`` attribute (formats.md 4 JSON), else ``cfg.skin.model``."""
    from ..observe.skin_model import SkinModel

    text = poses.attrs.get("skin_model", "")
    if text:
        try:
            return SkinModel.from_dict(json.loads(text), f"{path} (skin_model attribute)")
        except (ValueError, HandtrackError) as e:
            log.warning("%s: skin_model attribute unusable (%s); using %s", path, e, cfg.skin.model or "the default")
    return SkinModel.load(cfg.skin.model or None)


def run_hand_model(poses: Poses, cfg: Config):
    """The hand model a run tracked with: ``cfg.hand`` with the handedness and scale of its ``hand_model``
    attribute (which the tracker updates when it learns them from the data)."""
    import dataclasses

    from ..model.hand import HandModel

    hand = cfg.hand
    try:
        stored = json.loads(poses.attrs.get("hand_model", "") or "{}")
    except ValueError:
        stored = {}
    if isinstance(stored, dict) and stored.get("handedness") in ("right", "left"):
        hand = dataclasses.replace(hand, handedness=stored["handedness"])
    if isinstance(stored, dict) and isinstance(stored.get("hand_scale"), (int, float)) and stored["hand_scale"] > 0:
        hand = dataclasses.replace(hand, hand_scale=float(stored["hand_scale"]))
    return HandModel.from_config(hand)


class OverlayComposer:
    """Draws the overlay video frames of one session and one tracking run.

    ``model`` is the :class:`~handtrack_cli.hand_model.HandModel` the run
    used, ``cfg`` its configuration (render backend, segmentation, tau_M2),
    ``intrinsics`` and ``size`` (width, height) the session's camera.
    :meth:`compose` returns one (H_out, W_out, 3) uint8 RGB frame;
    :attr:`size` is (W_out, H_out), even, the same for every frame.
    """

    def __init__(self, model, cfg: Config, intrinsics: Intrinsics, size: tuple[int, int], skin_model,
                 options: OverlayOptions = OverlayOptions(), swarm_particles: int = 0):
        from ..observe.segment import Segmenter
        from ..render.shaded import ShadedRenderer

        self.model, self.cfg, self.intrinsics, self.options = model, cfg, intrinsics, options
        self.width, self.height = size
        self.renderer = ShadedRenderer(self.width, self.height, intrinsics, backend=cfg.render.backend,
                                       z_near=cfg.render.z_near_m, z_far=cfg.render.z_far_m,
                                       egl_device=cfg.render.egl_device)
        self.segmenter = Segmenter.from_config(cfg, skin_model)
        # the energy map compares D_O with the depth the objective sees: the tracker's own depth renderer
        self.depth_renderer = None
        if options.energy:
            from ..render.depth import DepthRenderer

            self.depth_renderer = DepthRenderer(model, self.width, self.height, intrinsics, max_tiles=1,
                                                backend=cfg.render.backend, z_near=cfg.render.z_near_m,
                                                z_far=cfg.render.z_far_m, egl_device=cfg.render.egl_device)
        self._previous_centre = None
        panels = 3 if options.energy else 2
        self.panel_width = panels * self.width
        self.particles = swarm_particles if options.swarm else 0
        if self.particles:
            self.columns = min(self.particles, max(1, options.swarm_columns))
            self.tile_w = max(8, self.panel_width // self.columns)
            self.tile_h = max(6, round(self.tile_w * self.height / self.width))
            self.tile_rows = math.ceil(self.particles / self.columns)
        else:
            self.columns = self.tile_w = self.tile_h = self.tile_rows = 0
        raw_h = self.height + self.tile_rows * self.tile_h
        self.size = (self.panel_width + self.panel_width % 2, raw_h + raw_h % 2)

    def close(self) -> None:
        """Free both renderers' GL contexts."""
        if self.depth_renderer is not None:
            self.depth_renderer.close()
        self.renderer.close()

    def depth_picture(self, depth_mm: np.ndarray) -> np.ndarray:
        """(H, W, 3) uint8 grey image of a depth frame in mm, white at the tracking range's near end."""
        seg = self.cfg.segment
        return depth_image(depth_mm, seg.depth_min_m * 1e3, seg.depth_max_m * 1e3)

    def background(self, frame: Frame) -> np.ndarray:
        """(H, W, 3) uint8 RGB the model is drawn over: the frame's colour image, or for a frame without one (a
        depth-only session) its depth in grey (:meth:`depth_picture`). A new array."""
        return frame.rgb.copy() if frame.rgb is not None else self.depth_picture(frame.depth)

    def picture(self, frame: Frame | BadFrame, pose: np.ndarray | None = None, keypoints_m: np.ndarray | None = None,
                roi: Roi | None = None, size: tuple[int, int] | None = None) -> np.ndarray:
        """The frame's image with the model in ``pose`` blended over it and the skeleton of ``keypoints_m``.

        The image is :meth:`background` (colour, or grey depth for a
        depth-only session); a bad frame is a dark grey panel. ``pose`` (23,)
        draws the shaded model (skipped when None or not finite);
        ``keypoints_m`` (21, 3) camera-frame metres draw the 21-keypoint
        skeleton. ``roi`` (a box of the full image) shows only that box,
        scaled onto ``size`` (w, h) pixels (:meth:`Roi.warp`) with the
        skeleton drawn at that resolution; None shows the whole frame.
        Returns (h, w, 3) uint8 RGB, no text.
        """
        w, h = self.width, self.height
        if isinstance(frame, BadFrame):
            image = np.full((h, w, 3), 40, dtype=np.uint8)
        else:
            image = self.background(frame)
            if pose is not None and np.all(np.isfinite(pose)):
                transforms = self.model.forward(np.asarray(pose, dtype=np.float64)[None]).primitive_transforms[0]
                model_rgb, model_depth = self.renderer.render(self.model, transforms, color=MODEL_COLOUR)
                image = blend_model(image, model_rgb, model_depth, self.options.alpha)
        camera = self.intrinsics
        if roi is not None:
            w, h = size
            image = roi.warp(image, w, h)
            camera = roi.camera(self.intrinsics, w, h)
        if keypoints_m is not None and not isinstance(frame, BadFrame):
            draw_skeleton(image, camera.project(keypoints_m), thickness=max(1, round(h / 240)))
        return image

    def compose(self, frame: Frame | BadFrame, index: int, row: dict | None,
                swarm: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        """One video frame for session frame ``index``.

        ``frame``: the session frame, or the :class:`BadFrame` in its place;
        ``row``: the poses.h5 row of this frame as ``{"pose" (23,), "keypoints"
        (21, 3) m, "score", "status"}`` and, with the ``landmarks`` option,
        ``"landmarks_uv"`` (21, 2) pixels, or None (not processed);
        ``swarm``: the row's last generation (P, 23) and scores (P,), or None.
        """
        w, h, cfg = self.width, self.height, self.cfg
        out = np.zeros((self.size[1], self.size[0], 3), dtype=np.uint8)
        status = None if row is None else int(row["status"])
        draw_model = row is not None and status in (0, 2) and np.all(np.isfinite(row["pose"]))
        if isinstance(frame, BadFrame):
            right = np.full((h, w, 3), 40, dtype=np.uint8)
            observed = None
            put_text(right, "bad frame", "bottom-left")
        else:
            obs = self.segmenter.observe(frame, self.intrinsics, self._previous_centre)
            if obs.hand_found:
                self._previous_centre = obs.centroid_m
            observed = obs.depth_mm
            right = paint_mask(self.depth_picture(frame.depth), obs.mask)
        left = self.picture(frame, row["pose"] if draw_model else None,
                            row["keypoints"] if draw_model and self.options.keypoints else None)
        if self.options.landmarks and row is not None and row.get("landmarks_uv") is not None:
            draw_landmarks(left, row["landmarks_uv"], radius=max(2, round(h / 160)))
        label = STATUS_NAMES.get(status, f"status {status}") if row is not None else "not tracked"
        put_text(left, f"frame {index:06d}  {label}", "top-left")
        if draw_model:
            put_text(left, f"F = {float(row['score']):.4f}", "bottom-left")
        out[:h, :w] = left
        out[:h, w:2 * w] = right
        if self.options.energy:
            if observed is None:
                energy = np.zeros((h, w, 3), dtype=np.uint8)
            else:
                rendered = (np.zeros((h, w), np.float32) if not draw_model else self.depth_renderer.render_full(
                    self.model.forward(np.asarray(row["pose"], dtype=np.float64)[None]).primitive_transforms[0]))
                tau = cfg.objective.tau_m2_mm
                energy = energy_image(depth_difference(observed, rendered, tau), tau)
            put_text(energy, f"min(|D_O - D_R|, {cfg.objective.tau_m2_mm:g} mm)", "bottom-left")
            out[:h, 2 * w:3 * w] = energy
        if self.particles:
            self._draw_swarm(out, frame, swarm)
        return out

    def _draw_swarm(self, out: np.ndarray, frame: Frame | BadFrame, swarm) -> None:
        """Miniatures of the hypotheses, best (lowest score) first, each over the observed crop (:meth:`background`)."""
        if swarm is None or isinstance(frame, BadFrame):
            return
        hyp, scores = swarm
        keep = np.all(np.isfinite(hyp), axis=1)
        if not keep.any():
            return
        order = np.flatnonzero(keep)[np.argsort(np.nan_to_num(scores[keep], nan=np.inf), kind="stable")]
        kin = self.model.forward(hyp[order])
        uv = self.intrinsics.project(kin.keypoints).reshape(-1, 2)
        if not np.isfinite(uv).all(axis=1).any():
            return
        box = Roi.around(uv, CROP_PADDING, (frame.depth.shape[1], frame.depth.shape[0]), aspect=self.tile_w / self.tile_h,
                         min_size=CROP_MIN_PX)
        for slot, (p, transforms) in enumerate(zip(order, kin.primitive_transforms)):
            rgb, depth = self.renderer.render(self.model, transforms, color=MODEL_COLOUR)
            tile = box.warp(blend_model(self.background(frame), rgb, depth, 0.7), self.tile_w, self.tile_h)
            put_text(tile, f"{slot + 1}: {scores[p]:.3f}", "bottom-left")
            if slot == 0:
                cv2.rectangle(tile, (0, 0), (self.tile_w - 1, self.tile_h - 1), (255, 220, 0), 1)
            r, c = divmod(slot, self.columns)
            y, x = self.height + r * self.tile_h, c * self.tile_w
            out[y:y + self.tile_h, x:x + self.tile_w] = tile


def rows_by_frame(poses: Poses, frames: int, path: Path) -> np.ndarray:
    """(frames,) int: the poses.h5 row of each session frame, -1 where none. Raises for rows beyond the session."""
    idx = np.asarray(poses.frame_index, dtype=np.int64)
    beyond = (idx < 0) | (idx >= frames)
    if beyond.any():
        raise FormatError(f"holds frame {int(idx[beyond][0])} but the session has {frames} frames "
                          "(tracked from another session?)", path)
    lookup = np.full(frames, -1, dtype=np.int64)
    lookup[idx[::-1]] = np.arange(len(idx))[::-1]  # the first row of a frame wins
    return lookup


def overlay_frames(lookup: np.ndarray, start: int, end: int, all_frames: bool = False) -> np.ndarray:
    """(K,) int: the session frames ``start`` .. ``end - 1`` the overlay shows, in order.

    ``lookup`` is :func:`rows_by_frame`'s (frames,) row per session frame (-1
    = none). By default only frames with a poses.h5 row; ``all_frames``: every
    frame of the range.
    """
    frames = np.arange(start, end, dtype=np.int64)
    return frames if all_frames else frames[np.asarray(lookup)[start:end] >= 0]


def render_overlay(session: Session, poses: Poses, poses_path: Path, output: Path, start: int = 0,
                   end: int | None = None, fps: float | None = None, options: OverlayOptions = OverlayOptions(),
                   png_dir: Path | None = None, progress=None, backend: str | None = None,
                   all_frames: bool = False) -> int:
    """Write the overlay MP4 of session frames ``start`` .. ``end - 1``; returns the number of frames written.

    Only frames with a row in ``poses`` are drawn unless ``all_frames``
    (:func:`overlay_frames`). ``progress`` wraps the frame iterator (e.g.
    tqdm). With ``png_dir`` every frame is also saved as
    ``png_dir/NNNNNN.png`` (lossless). ``backend`` overrides the run's
    ``render.backend`` ('osmesa' or 'egl').
    """

    n = len(session)
    frames = select_frames(n, start, end, path=session.path)  # (an --end beyond the session is clipped)
    start, end = frames.start, frames.stop
    fps = session.info.fps if fps is None else fps
    if not (math.isfinite(fps) and fps > 0):
        raise HandtrackError(f"--fps must be > 0, got {fps}")
    cfg = run_config(poses, poses_path).override({"render.backend": backend})
    lookup = rows_by_frame(poses, n, poses_path)
    shown = overlay_frames(lookup, start, end, all_frames)
    if len(shown) == 0:
        raise HandtrackError(f"no row in frames {start}..{end} (end exclusive; --all-frames draws them without "
                             "a model)", poses_path)
    swarm = swarm_of(poses, poses_path) if options.swarm else None
    if options.landmarks and poses.landmarks_uv is None:
        raise FormatError("no landmarks/uv dataset (written by track with the landmark network, since 0.8.3)",
                          poses_path)
    model = run_hand_model(poses, cfg)
    composer = OverlayComposer(model, cfg, session.intrinsics, session.size, run_skin_model(poses, cfg, poses_path),
                               options, swarm_particles=0 if swarm is None else swarm[0].shape[1])
    if png_dir is not None:
        png_dir.mkdir(parents=True, exist_ok=True)
    frames = session.frames(int(i) for i in shown)
    if progress is not None:
        frames = progress(frames, len(shown))
    try:
        with H264Writer(output, *composer.size, fps=fps) as video:
            for index, frame in zip(shown.tolist(), frames):
                r = int(lookup[index])
                row = None if r < 0 else {"pose": poses.poses[r], "keypoints": poses.keypoints[r],
                                          "score": poses.score[r], "status": poses.status[r],
                                          "landmarks_uv": None if poses.landmarks_uv is None else poses.landmarks_uv[r]}
                image = composer.compose(frame, index, row, None if swarm is None or r < 0
                                         else (swarm[0][r], swarm[1][r]))
                video.write(image)
                if png_dir is not None:
                    target = png_dir / f"{index:06d}.png"
                    ok, data = cv2.imencode(".png", cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
                    if not ok:
                        raise HandtrackError("cannot encode PNG", target)
                    target.write_bytes(data.tobytes())
            return video.frames
    finally:
        composer.close()
