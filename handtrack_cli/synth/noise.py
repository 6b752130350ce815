"""synth.noise."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..camera import Intrinsics

NOISE_MODELS = ("kinect", "none")


# ============================================================================================
# Kinect v1 depth
# ============================================================================================

@dataclass(frozen=True)
class KinectNoise:
    """Parameters of the Kinect v1 depth model (:func:`kinect_depth`).

    Axial noise: Nguyen, Izadi & Lovell (2012), sigma_z = a + b (z - z0)^2
    (1.2 mm at 0.4 m, 1.4 mm at 0.7 m, 6.6 mm at 2.1 m). Disparity: the 7.5 cm
    projector-camera baseline (appendix A) and 1/8-pixel disparity steps
    (Khoshelham & Elberink 2012: depth resolution z^2 / (8 f b)).
    """

    baseline_m: float = 0.075         # projector offset along +x of the camera (shadows fall on the left)
    disparity_steps_per_px: float = 8.0
    sigma_a_m: float = 0.0012
    sigma_b_per_m: float = 0.0019
    sigma_z0_m: float = 0.4
    edge_jump_m: float = 0.03         # a 3x3 depth range above this marks a depth edge
    edge_dropout: float = 0.5         # probability that an edge pixel is missing
    grazing_start_deg: float = 70.0   # surfaces steeper than this start losing pixels ...
    grazing_full_deg: float = 86.0    # ... and lose grazing_dropout of them beyond this
    grazing_dropout: float = 0.9
    hole_rate: float = 0.0015         # seeds of scattered holes per pixel (each grows to 1-5 pixels)
    near_m: float = 0.4               # working range (appendix A: 0.4-3.5 m nominal; 4 m in practice)
    far_m: float = 4.0
    rgb_sigma: float = 2.0            # colour sensor noise, 8-bit levels


def axial_sigma_m(z_m: np.ndarray, p: KinectNoise = KinectNoise()) -> np.ndarray:
    """Standard deviation (m) of Kinect v1 depth noise at depth ``z_m`` (m), any shape.

    Nguyen et al. 2012 eq. 5: ``sigma_z = 0.0012 + 0.0019 (z - 0.4)^2``.
    """
    z = np.asarray(z_m, dtype=np.float64)
    return p.sigma_a_m + p.sigma_b_per_m * (z - p.sigma_z0_m) ** 2


def quantise_disparity(z_m: np.ndarray, fx: float, p: KinectNoise = KinectNoise()) -> np.ndarray:
    """Depth (m) after rounding the disparity ``fx b / z`` to 1/8 pixel; 0 stays 0. Shape preserved.

    The step is ``z^2 / (8 fx b)``: about 1 mm at 0.6 m, 18 mm at 2.5 m.
    """
    z = np.asarray(z_m, dtype=np.float64)
    fb = fx * p.baseline_m
    valid = z > 0
    d = np.where(valid, fb / np.where(valid, z, 1.0), 0.0)
    dq = np.round(d * p.disparity_steps_per_px) / p.disparity_steps_per_px
    return np.where(valid & (dq > 0), fb / np.where(dq > 0, dq, 1.0), 0.0)


def projector_shadow(z_m: np.ndarray, fx: float, baseline_m: float = 0.075) -> np.ndarray:
    """Pixels (H, W) bool that the projector cannot light: occluded by nearer surfaces on the same row.

    The projector sits ``baseline_m`` along +x of the camera (rectified, as the
    Kinect's). A point at column u and depth z has projector column
    ``u_p = u - fx b / z``; it is shadowed when a pixel to its right has a
    smaller ``u_p`` (a nearer surface on the same projector ray). One reversed
    cumulative minimum per row, no loop over pixels. Background (z = 0) casts no
    shadow and is never reported.
    """
    z = np.asarray(z_m, dtype=np.float64)
    h, w = z.shape
    valid = z > 0
    up = np.where(valid, np.arange(w, dtype=np.float64)[None, :] - fx * baseline_m / np.where(valid, z, 1.0), np.inf)
    right_min = np.minimum.accumulate(up[:, ::-1], axis=1)[:, ::-1]
    beyond = np.concatenate([right_min[:, 1:], np.full((h, 1), np.inf)], axis=1)   # min over u' > u
    return valid & (beyond < up - 0.25)


def depth_edges(z_m: np.ndarray, jump_m: float) -> np.ndarray:
    """Pixels (H, W) bool whose 3x3 neighbourhood spans more than ``jump_m`` of depth (valid pixels only)."""
    z = np.asarray(z_m, dtype=np.float32)
    valid = z > 0
    kernel = np.ones((3, 3), np.uint8)
    zmax = cv2.dilate(z, kernel)
    zmin = cv2.erode(np.where(valid, z, np.float32(np.inf)).astype(np.float32), kernel)
    return valid & (zmax - zmin > jump_m)


def surface_slope_deg(z_m: np.ndarray, fx: float, fy: float) -> np.ndarray:
    """Angle (deg, (H, W)) between the surface normal and the optical axis, from depth gradients.

    ``tan(angle) = |grad z| / pixel footprint`` with footprint ``z / f`` (m per pixel).
    """
    z = np.asarray(z_m, dtype=np.float64)
    dz_dv, dz_du = np.gradient(z)
    safe = np.where(z > 0, z, 1.0)
    tan = np.hypot(dz_du * fx / safe, dz_dv * fy / safe)
    return np.degrees(np.arctan(tan))


def kinect_depth(z_m: np.ndarray, intrinsics: Intrinsics, rng: np.random.Generator,
                 p: KinectNoise = KinectNoise()) -> np.ndarray:
    """Kinect-v1-like depth (H, W) uint16 mm, 0 = no measurement, from exact depth ``z_m`` (H, W) metres.

    In order: projector shadows (:func:`projector_shadow`), Gaussian axial
    noise (:func:`axial_sigma_m`), disparity quantisation
    (:func:`quantise_disparity`), millimetre rounding, then missing pixels on
    depth edges (``edge_dropout``), at grazing angles (linear from
    ``grazing_start_deg`` to ``grazing_full_deg``), scattered holes of 1-5
    pixels, and outside the working range.
    """
    z = np.asarray(z_m, dtype=np.float64)
    valid = (z > 0) & ~projector_shadow(z, intrinsics.fx, p.baseline_m)
    noisy = z + rng.standard_normal(z.shape) * axial_sigma_m(z, p)
    noisy = quantise_disparity(np.where(valid, noisy, 0.0), intrinsics.fx, p)
    mm = np.round(noisy * 1000.0)
    edges = depth_edges(z, p.edge_jump_m)
    drop = edges & (rng.random(z.shape) < p.edge_dropout)
    slope = surface_slope_deg(z, intrinsics.fx, intrinsics.fy)
    grazing = np.clip((slope - p.grazing_start_deg) / (p.grazing_full_deg - p.grazing_start_deg), 0.0, 1.0)
    drop |= ~edges & (rng.random(z.shape) < grazing * p.grazing_dropout)
    seeds = (rng.random(z.shape) < p.hole_rate).astype(np.uint8)
    grow = (rng.random(z.shape) < 0.5).astype(np.uint8)
    holes = seeds | (cv2.dilate(seeds, np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]], np.uint8)) & grow)
    drop |= holes.astype(bool)
    in_range = (mm >= p.near_m * 1000.0) & (mm <= p.far_m * 1000.0)
    return np.where(valid & in_range & ~drop, mm, 0).astype(np.uint16)


def exact_depth(z_m: np.ndarray) -> np.ndarray:
    """Noise-free depth (H, W) uint16 mm: ``z`` rounded to the millimetre, 0 where nothing was rendered."""
    z = np.asarray(z_m, dtype=np.float64)
    return np.where(z > 0, np.clip(np.round(z * 1000.0), 0, 65535), 0).astype(np.uint16)


def sensor_rgb(rgb: np.ndarray, rng: np.random.Generator, sigma: float) -> np.ndarray:
    """``rgb`` (H, W, 3) uint8 plus Gaussian sensor noise of ``sigma`` levels, clipped to 0..255."""
    if sigma <= 0:
        return np.asarray(rgb, dtype=np.uint8)
    noisy = np.asarray(rgb, dtype=np.float32) + rng.standard_normal(rgb.shape, dtype=np.float32) * np.float32(sigma)
    return np.clip(np.round(noisy), 0, 255).astype(np.uint8)
