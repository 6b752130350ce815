"""Lifting 2D landmarks into 3D joint centres with the measured depth.

The network gives no metric depth of its own (only a depth relative to the
wrist, in the scale of its x). Each landmark is lifted robustly:

1. the **nearest hand surface around it**: within a disc of
   ``window_m`` (metres, converted to pixels at the hand's depth) around the
   landmark, the ``surface_percentile``-th percentile of the valid depths
   (the near side: a fingertip's window also sees the wall behind it);
2. the **joint centre behind the surface**: that depth plus the radius of
   the finger there (``radius_m``, per keypoint);
3. a **consistency check** against the network's own relative depth: the
   lifted depths minus the network's relative depths (converted to metres)
   should agree on one offset (the wrist's depth); a landmark whose depth
   is missing or more than ``outlier_m`` from that median offset takes the
   offset plus its relative depth instead.

The point is the landmark's pixel ray at that depth (the camera's
:meth:`~handtrack_cli.session.Intrinsics.backproject`). Arrays in, arrays
out; no loop over pixels.
"""

from __future__ import annotations

import numpy as np

from .._reductions import row_percentiles

#: Radius (m) of the hand at each keypoint (formats.md order): the wrist and palm are thicker than
#: the fingers, the tips thinner. Joint centres lie this far behind the visible surface.
KEYPOINT_RADIUS_M = np.array([0.015,
                              0.014, 0.010, 0.009, 0.008,
                              0.011, 0.009, 0.008, 0.007,
                              0.011, 0.009, 0.008, 0.007,
                              0.010, 0.009, 0.008, 0.007,
                              0.009, 0.008, 0.007, 0.006])


def lift_landmarks(uv: np.ndarray, z_rel_px: np.ndarray, depth_mm: np.ndarray, intrinsics,
                   window_m: float = 0.012, surface_percentile: float = 25.0, outlier_m: float = 0.03,
                   radius_m: np.ndarray = KEYPOINT_RADIUS_M, depth_range_m: tuple[float, float] = (0.1, 4.0)
                   ) -> tuple[np.ndarray, np.ndarray]:
    """3D joint centres of landmarks, camera frame, metres.

    ``uv`` (21, 2) image pixels; ``z_rel_px`` (21,) the network's depth
    relative to the wrist in image pixels (None: no consistency check);
    ``depth_mm`` (H, W) measured depth in mm, 0 = none (the raw frame, or
    the observation's D_O); ``intrinsics`` the camera. Returns
    ``(points (21, 3) m, measured (21,) bool)``: ``measured`` is False where
    the depth came from the network's relative depth instead of the sensor.
    All NaN when no landmark has valid depth around it.
    """
    uv = np.asarray(uv, dtype=np.float64)
    depth = np.asarray(depth_mm, dtype=np.float32)
    h, w = depth.shape
    lo_mm, hi_mm = depth_range_m[0] * 1000.0, depth_range_m[1] * 1000.0
    # the hand's depth, for the window's size in pixels
    u0 = np.clip(np.round(uv[:, 0]).astype(int), 0, w - 1)
    v0 = np.clip(np.round(uv[:, 1]).astype(int), 0, h - 1)
    r0 = 6
    dy, dx = np.mgrid[-r0:r0 + 1, -r0:r0 + 1]
    coarse = depth[np.clip(v0[:, None] + dy.ravel(), 0, h - 1), np.clip(u0[:, None] + dx.ravel(), 0, w - 1)]
    valid = (coarse >= lo_mm) & (coarse <= hi_mm)
    if not valid.any():
        return np.full((21, 3), np.nan), np.zeros(21, bool)
    z_hand = float(np.median(coarse[valid])) * 1e-3
    r = int(np.clip(round(window_m * intrinsics.fx / z_hand), 1, 40))
    dy, dx = np.mgrid[-r:r + 1, -r:r + 1]
    disc = (dx * dx + dy * dy) <= r * r
    dy, dx = dy[disc], dx[disc]
    vv, uu = v0[:, None] + dy, u0[:, None] + dx
    inside = (vv >= 0) & (vv < h) & (uu >= 0) & (uu < w)
    samples = depth[np.clip(vv, 0, h - 1), np.clip(uu, 0, w - 1)].astype(np.float64)
    ok = inside & (samples >= lo_mm) & (samples <= hi_mm)
    samples = np.where(ok, samples, np.nan)
    measured = ok.any(axis=1)
    surface = np.full(21, np.nan)
    if measured.any():
        surface[measured] = row_percentiles(samples[measured], surface_percentile) * 1e-3
    z = surface + radius_m
    if z_rel_px is not None:
        z_rel_m = np.asarray(z_rel_px, dtype=np.float64) * z_hand / intrinsics.fx
        offset = np.nanmedian(z[measured] - z_rel_m[measured]) if measured.any() else np.nan
        if np.isfinite(offset):
            predicted = offset + z_rel_m
            bad = ~measured | (np.abs(z - predicted) > outlier_m)
            z = np.where(bad, predicted, z)
            measured = measured & ~bad
    points = intrinsics.backproject(uv[:, 0], uv[:, 1], z)
    return points, measured

