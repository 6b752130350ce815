"""A picture of the depth surface for the landmark network, on frames without colour.

The network was trained on colour photographs, but a hand's shape is most
of what it reads: the depth surface lit from the camera (Lambertian
shading, a skin tone) is found about as often as the camera's colour
(robust suite, every third frame: 88 % found from the blob, 95 % from the
previous hand, against 81 / 82 % for the colour frames). Everything
farther than the hand's working range is black, as the blackout makes the
rest of a colour frame: a body or a wall behind the hand does not show.

Pixel convention as everywhere: (u, v) = (column, row), integer values at
pixel centres; depth in millimetres, 0 = no measurement.
"""

from __future__ import annotations

import cv2
import numpy as np

#: Median filter (pixels) over the raw depth before the normals: the sensor's speckle and holes.
MEDIAN_KSIZE = 5
#: Gaussian smoothing (pixels, standard deviation) of the filtered depth before the normals.
SMOOTH_SIGMA_PX = 1.2
#: Brightness of a surface seen edge-on (the ambient light); one facing the camera is 1.
AMBIENT = 0.25
#: The colour (RGB) of a surface facing the camera: a mid skin tone.
SKIN_TONE_RGB = (224, 172, 140)
#: Brightness level (0-255) -> colour: the level's fraction of :data:`SKIN_TONE_RGB` (level 0: black).
_TONE_LUT = np.round(np.arange(256, dtype=np.float64)[:, None] / 255.0 * np.asarray(SKIN_TONE_RGB)).astype(
    np.uint8).reshape(256, 1, 3)
#: Pixels deeper than the hand's far end (its 99th percentile) by more than this are black, metres.
KEY_MARGIN_M = 0.09


def depth_picture(depth_mm: np.ndarray, intrinsics, far_m: float, box: tuple[slice, slice] | None = None
                  ) -> np.ndarray:
    """(H, W, 3) uint8 RGB: the surface of ``depth_mm`` (H, W) uint16 mm lit from the camera (its
    cosine to the line of sight: :data:`AMBIENT` edge-on, 1 facing), in :data:`SKIN_TONE_RGB`; black
    where there is no depth or it lies beyond ``far_m`` + :data:`KEY_MARGIN_M` (metres), and outside
    ``box`` (rows, columns) when given (only the region the network's crops see is shaded)."""
    h, w = depth_mm.shape
    rows, cols = box if box is not None else (slice(0, h), slice(0, w))
    r0, r1, _ = rows.indices(h)
    c0, c1, _ = cols.indices(w)
    out = np.zeros((h, w, 3), np.uint8)
    if r1 - r0 < 3 or c1 - c0 < 3:
        return out
    raw = np.ascontiguousarray(depth_mm[r0:r1, c0:c1], dtype=np.uint16)
    z = cv2.GaussianBlur(cv2.medianBlur(raw, MEDIAN_KSIZE).astype(np.float32) * np.float32(0.001), (0, 0),
                         SMOOTH_SIGMA_PX)
    # The surface P(u, v) = z (u - cx, v - cy, f)/f has the normal (-fx z_u, -fy z_v, (u - cx) z_u +
    # (v - cy) z_v + z) (the cross product of its tangents, times fx fy / z), and that normal's dot product
    # with the line of sight r = ((u - cx) / fx, (v - cy) / fy, 1) is z: |cos| = z / (|n| |r|).
    du = (np.arange(c0, c1, dtype=np.float32) - np.float32(intrinsics.cx))[None, :]
    dv = (np.arange(r0, r1, dtype=np.float32) - np.float32(intrinsics.cy))[:, None]
    z_v, z_u = np.gradient(z)
    nx, ny = np.float32(intrinsics.fx) * z_u, np.float32(intrinsics.fy) * z_v
    nz = du * z_u + dv * z_v + z
    sight = np.sqrt((du / np.float32(intrinsics.fx)) ** 2 + (dv / np.float32(intrinsics.fy)) ** 2 + np.float32(1.0))
    norms = np.sqrt(nx * nx + ny * ny + nz * nz) * sight
    lit = np.divide(z, norms, out=np.zeros_like(z), where=norms > 0)
    shade = np.float32(AMBIENT) + np.float32(1.0 - AMBIENT) * np.clip(lit, 0.0, 1.0)
    level = cv2.convertScaleAbs(shade, alpha=255.0)  # rounded to uint8; >= AMBIENT x 255, so 0 is free for black
    level[(raw == 0) | (raw >= np.float32(1000.0 * (far_m + KEY_MARGIN_M)))] = 0
    out[r0:r1, c0:c1] = cv2.LUT(cv2.cvtColor(level, cv2.COLOR_GRAY2RGB), _TONE_LUT)
    return out
