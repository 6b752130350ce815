"""Learned hand landmarks in the loop (issue 16): MediaPipe's hand landmark network run with LiteRT,
its landmarks lifted by depth, inverse kinematics onto the hand model, the hand's scale, and the
landmark term of the objective.

Modules (one concept each): :mod:`.models` (the model files: cache, fetch, checksums),
:mod:`.network` (crops, the network, back-projection), :mod:`.lifting` (2D -> 3D by depth),
:mod:`.ik` (least-squares pose fitting), :mod:`.scale` (hand size), :mod:`.energy` (E_lm),
:mod:`.depth_picture` (what the network sees of a frame without colour).
"""

from .depth_picture import depth_picture
from .energy import KEYPOINT_WEIGHTS, landmark_energy, projected_distances
from .ik import IKResult, fit_pose, rigid_start
from .lifting import KEYPOINT_RADIUS_M, lift_landmarks
from .models import (
                     ENV_VAR,
                     HAND_LANDMARK,
                     MODEL_FILES,
                     PALM_DETECTION,
                     ModelFile,
                     ModelFileError,
                     extract_models,
                     fetch_models,
                     missing_models,
                     model_dir,
                     model_path,
)
from .network import CROP_SIZE, HandCrop, LandmarkNetwork, Landmarks, crop_around, crop_from_landmarks, crop_from_mask
from .scale import ScaleEstimate
from .stage import FrameLandmarks, LandmarkStage, network_picture

__all__ = [
    "KEYPOINT_WEIGHTS", "landmark_energy", "projected_distances", "IKResult", "fit_pose", "rigid_start",
    "KEYPOINT_RADIUS_M", "lift_landmarks", "ENV_VAR", "HAND_LANDMARK", "MODEL_FILES", "PALM_DETECTION",
    "ModelFile", "ModelFileError", "extract_models", "fetch_models", "missing_models", "model_dir", "model_path",
    "CROP_SIZE", "HandCrop", "LandmarkNetwork", "Landmarks", "crop_around", "crop_from_landmarks",
    "crop_from_mask", "ScaleEstimate", "FrameLandmarks", "LandmarkStage", "depth_picture",
    "network_picture",
]
