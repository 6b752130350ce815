"""The hand landmark network run locally with LiteRT: rotated square crops in, 21 landmarks out.

MediaPipe's ``hand_landmark_full.tflite`` (input ``input_1`` float32 (1, 224,
224, 3), an RGB crop scaled to [0, 1]; outputs ``Identity`` (1, 63) = 21 x
(x, y, z) in crop pixels with z relative to the wrist in the scale of x,
``Identity_1`` (1, 1) hand presence, ``Identity_2`` (1, 1) handedness,
``Identity_3`` (1, 63) world landmarks in metres) is executed with the LiteRT
interpreter (``ai-edge-litert``), never with the mediapipe package.

A crop (:class:`HandCrop`) is a rotated square of the image: its centre
(u, v) in pixels, its side in pixels and its angle (radians; the crop's "up",
from which the network expects the fingers to point, is the image direction
(sin a, -cos a)). :func:`crop_from_mask` makes one from the observation's skin
blob (its principal axis: both directions), :func:`crop_from_landmarks` from
the previous frame's landmarks. :meth:`LandmarkNetwork.detect` warps each crop
out of the frame with one affine warp, runs the network and maps the
landmarks back into image pixels.

Pixel convention: pixel (u, v) = (column, row) with integer values at pixel
centres, as everywhere in handtrack (the network's crop coordinates are
edge-based: 0 is the left edge of the crop's first pixel).
"""

from __future__ import annotations

import contextlib
import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..errors import HandtrackError
from .models import HAND_LANDMARK, HOW_TO_FETCH, ModelFileError, model_path

CROP_SIZE = 224  # the network's input side, pixels
N_LANDMARKS = 21


@contextlib.contextmanager
def _native_stderr_silenced():
    """Native code's writes to file descriptor 2 go to /dev/null inside the block (Python's
    ``sys.stderr`` object is untouched; errors are raised as exceptions anyway)."""
    try:
        saved = os.dup(2)
    except OSError:  # no fd 2 (a daemon): nothing to silence
        yield
        return
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


@dataclass(frozen=True)
class HandCrop:
    """A rotated square region of the image: ``centre`` (2,) pixels, ``side`` pixels, ``angle`` radians.

    The crop's up direction (towards which the network expects the fingers)
    is the image direction (sin angle, -cos angle); angle 0 = an upright crop.
    """

    centre: tuple[float, float]
    side: float
    angle: float

    def crop_to_image(self, size: int = CROP_SIZE) -> np.ndarray:
        """(2, 3) affine map from crop pixel centres (x, y) to image pixel centres (u, v)."""
        s = self.side / size
        c, n = np.cos(self.angle), np.sin(self.angle)
        a = s * np.array([[c, -n], [n, c]])
        mid = (size - 1) / 2.0
        b = np.asarray(self.centre, dtype=np.float64) - a @ np.array([mid, mid])
        return np.column_stack([a, b])


def _rotation(angle: float) -> np.ndarray:
    c, n = np.cos(angle), np.sin(angle)
    return np.array([[c, -n], [n, c]])


def crop_around(points_uv: np.ndarray, angle: float, scale: float, min_side: float = 16.0) -> HandCrop:
    """The square crop at ``angle`` whose side is ``scale`` times the extent of ``points_uv`` (n, 2)
    measured along the crop's axes, centred on that extent."""
    r = _rotation(angle)
    local = np.asarray(points_uv, dtype=np.float64) @ r  # coordinates along the crop's x and y axes
    lo, hi = local.min(axis=0), local.max(axis=0)
    centre = r @ ((lo + hi) / 2.0)
    side = max(float(np.max(hi - lo)) * scale, min_side)
    return HandCrop((float(centre[0]), float(centre[1])), side, float(angle))


def direction_angle(direction_uv: np.ndarray) -> float:
    """The crop angle whose up direction (sin a, -cos a) is ``direction_uv`` (2,)."""
    return float(np.arctan2(direction_uv[0], -direction_uv[1]))


def crop_from_mask(mask: np.ndarray, scale: float = 1.8, max_points: int = 4000) -> list[HandCrop]:
    """Crops of a hand blob ``mask`` (H, W) bool: along its principal axis, both directions (image-up
    first), or one upright crop for a round blob; [] for an empty mask. ``scale``: side / extent."""
    vs, us = np.nonzero(mask)
    if len(us) < 3:
        return []
    step = max(1, len(us) // max_points)
    pts = np.column_stack([us[::step], vs[::step]]).astype(np.float64)
    evals, evecs = np.linalg.eigh(np.cov((pts - pts.mean(axis=0)).T))
    d = evecs[:, -1]
    if d[1] > 0:
        d = -d  # fingers up in the image first
    if evals[-1] <= 1.5 * max(evals[0], 1e-9):
        return [crop_around(pts, 0.0, scale)]
    a = direction_angle(d)
    return [crop_around(pts, a, scale), crop_around(pts, a + np.pi, scale)]


def crop_from_landmarks(uv: np.ndarray, scale: float = 1.8) -> HandCrop:
    """The crop of the next frame from landmarks (21, 2) pixels: oriented wrist -> middle MCP, the
    side ``scale`` times their extent along that orientation."""
    uv = np.asarray(uv, dtype=np.float64)
    return crop_around(uv, direction_angle(uv[9] - uv[0]), scale)


@dataclass
class Landmarks:
    """The network's answer for B crops (B = 1 after :meth:`best`).

    ``uv`` (B, 21, 2) image pixels; ``z_px`` (B, 21) depth relative to the
    wrist in image pixels (positive = farther from the camera; multiply by
    z / fx for metres); ``presence`` (B,) hand presence in [0, 1];
    ``right`` (B,) the handedness score, the probability of a right hand in
    a non-mirrored camera image; ``world_m`` (B, 21, 3) MediaPipe's metric
    "world" landmarks, metres, about the hand's centre, axes turned into the
    image's (x right, y down); ``crops`` the B crops.
    """

    uv: np.ndarray
    z_px: np.ndarray
    presence: np.ndarray
    right: np.ndarray
    world_m: np.ndarray
    crops: list[HandCrop]

    def __len__(self) -> int:
        return len(self.presence)

    def best(self) -> "Landmarks":
        """The crop with the highest presence, as a batch of one."""
        i = int(np.argmax(self.presence))
        return Landmarks(self.uv[i:i + 1], self.z_px[i:i + 1], self.presence[i:i + 1], self.right[i:i + 1],
                         self.world_m[i:i + 1], [self.crops[i]])


class LandmarkNetwork:
    """MediaPipe's hand landmark model on the LiteRT interpreter (``threads`` CPU threads).

    ``path``: the .tflite file (default: the checked file in the model
    directory, :func:`~handtrack_cli.landmarks.models.model_path`). A missing
    or corrupt file is a one-line :class:`ModelFileError`.
    """

    def __init__(self, path: str | Path | None = None, threads: int = 1, model_dir: str | Path | None = None):
        self.path = Path(path) if path is not None else model_path(HAND_LANDMARK, model_dir)
        try:
            from ai_edge_litert.interpreter import Interpreter
        except ImportError as e:  # pragma: no cover - a broken install
            raise HandtrackError(f"the LiteRT interpreter (ai-edge-litert) is not installed ({e})") from None
        try:
            with _native_stderr_silenced():  # LiteRT prints an INFO line about its CPU delegate on fd 2
                self._interp = Interpreter(model_path=str(self.path), num_threads=int(threads))
                self._interp.allocate_tensors()
        except (ValueError, RuntimeError) as e:
            raise ModelFileError(f"not a valid landmark model ({str(e).splitlines()[0]}); {HOW_TO_FETCH}",
                                 self.path) from None
        inp = self._interp.get_input_details()
        outs = {d["name"]: d["index"] for d in self._interp.get_output_details()}
        want = ("Identity", "Identity_1", "Identity_2", "Identity_3")
        if (len(inp) != 1 or tuple(inp[0]["shape"]) != (1, CROP_SIZE, CROP_SIZE, 3)
                or any(n not in outs for n in want)):
            raise ModelFileError(f"not MediaPipe's hand landmark model (tensors differ); {HOW_TO_FETCH}", self.path)
        self._input = inp[0]["index"]
        self._outputs = [outs[n] for n in want]

    def run(self, crops: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The raw outputs of B crops (B, 224, 224, 3) float32 RGB in [0, 1]: landmarks (B, 21, 3) crop
        pixels, presence (B,), handedness (B,), world landmarks (B, 21, 3) metres (crop axes)."""
        crops = np.asarray(crops, dtype=np.float32)
        out = [[], [], [], []]
        for crop in crops:  # the model's batch is 1: a handful of crops per frame
            self._interp.set_tensor(self._input, crop[None])
            self._interp.invoke()
            for k, idx in enumerate(self._outputs):
                out[k].append(self._interp.get_tensor(idx).copy())
        lm, presence, right, world = (np.concatenate(o) if o else np.zeros((0,)) for o in out)
        n = len(crops)
        return (lm.reshape(n, N_LANDMARKS, 3).astype(np.float64), presence.reshape(n).astype(np.float64),
                right.reshape(n).astype(np.float64), world.reshape(n, N_LANDMARKS, 3).astype(np.float64))

    def detect(self, rgb: np.ndarray, crops: list[HandCrop]) -> Landmarks:
        """Landmarks of the hand in each crop of ``rgb`` (H, W, 3) uint8, mapped back into image pixels."""
        maps = [c.crop_to_image() for c in crops]
        images = np.stack([cv2.warpAffine(rgb, m, (CROP_SIZE, CROP_SIZE), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                          borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0)) for m in maps]) \
            if crops else np.zeros((0, CROP_SIZE, CROP_SIZE, 3), np.uint8)
        lm, presence, right, world = self.run(images.astype(np.float32) * np.float32(1.0 / 255.0))
        a = np.stack([m[:, :2] for m in maps]) if crops else np.zeros((0, 2, 2))
        b = np.stack([m[:, 2] for m in maps]) if crops else np.zeros((0, 2))
        # the network's x, y are edge-based crop coordinates: pixel centre = x - 0.5
        uv = np.einsum("bij,bkj->bki", a, lm[..., :2] - 0.5) + b[:, None, :]
        scale = np.array([c.side / CROP_SIZE for c in crops]).reshape(-1, 1)
        z_px = lm[..., 2] * scale
        rot = a / scale[:, :, None]  # pure rotations
        world_img = world.copy()
        world_img[..., :2] = np.einsum("bij,bkj->bki", rot, world[..., :2])
        return Landmarks(uv, z_px, presence, right, world_img, list(crops))

    def detect_refined(self, rgb: np.ndarray, crops: list[HandCrop], scale: float = 1.8) -> Landmarks:
        """The best of ``crops``, then once more from a crop made of its own landmarks
        (:func:`crop_from_landmarks`, as MediaPipe tracks): the answer with the higher presence (B = 1)."""
        first = self.detect(rgb, crops).best()
        second = self.detect(rgb, [crop_from_landmarks(first.uv[0], scale)])
        return second if second.presence[0] > first.presence[0] else first
