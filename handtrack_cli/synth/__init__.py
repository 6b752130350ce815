"""Synthetic sessions with exact ground truth: motions, Kinect v1 sensor noise, the scene, the writer.
"""

from __future__ import annotations

from .motion import (
    MOTIONS,
    KeySchedule,
    fist_pose,
    flexion,
    interpolate_poses,
    minimum_jerk,
    motion_keys,
    motion_poses,
    open_pose,
    pinch_pose,
    rotate_poses_about,
)
from .noise import (
    NOISE_MODELS,
    KinectNoise,
    axial_sigma_m,
    depth_edges,
    exact_depth,
    kinect_depth,
    projector_shadow,
    quantise_disparity,
    sensor_rgb,
    surface_slope_deg,
)
from .scene import SKIN_RGB, SceneLayout, forearm_meshes, light_gain, scene_meshes
from .writer import SynthResult, intrinsics_for_size, synthesize

__all__ = [
    "KeySchedule",
    "KinectNoise",
    "MOTIONS",
    "NOISE_MODELS",
    "SKIN_RGB",
    "SceneLayout",
    "SynthResult",
    "axial_sigma_m",
    "depth_edges",
    "exact_depth",
    "fist_pose",
    "flexion",
    "forearm_meshes",
    "interpolate_poses",
    "intrinsics_for_size",
    "kinect_depth",
    "light_gain",
    "minimum_jerk",
    "motion_keys",
    "motion_poses",
    "open_pose",
    "pinch_pose",
    "projector_shadow",
    "quantise_disparity",
    "rotate_poses_about",
    "scene_meshes",
    "sensor_rgb",
    "surface_slope_deg",
    "synthesize",
]
