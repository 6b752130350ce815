"""Frame -> Observation: the skin colour model, skin data sets and training, hand isolation (thesis 3.1-3.2).
"""

from __future__ import annotations

from . import skin_sets
from .components import hysteresis, skin_components
from .hand_candidate import HandCandidate, WristCut, depth_components, hand_candidate, wrist_cut
from .segment import (
    Observation,
    Segmenter,
    colours_of_class,
    median_filtered,
    robust_centre,
)
from .skin_adapt import AdaptiveSkin, trimmed_gaussian
from .skin_model import (
    DEFAULT_MODEL_FILE,
    FORMAT,
    SKIN_NON,
    SKIN_STRONG,
    SKIN_WEAK,
    VERSION,
    SkinModel,
    probability_for_radius,
    radius_for_probability,
    rgb_to_uv,
    uv_index,
)
from .skin_sets import (
    FORMATS,
    LAYOUTS,
    UCI_BLOCK_ROWS,
    Dataset,
    MaskRule,
    SkinDataError,
    detect_format,
    open_dataset,
)
from .skin_train import (
    TrainingResult,
    evaluate,
    model_from_histogram,
    plot_histogram,
    train,
)

__all__ = [
    "AdaptiveSkin",
    "HandCandidate",
    "WristCut",
    "depth_components",
    "hand_candidate",
    "trimmed_gaussian",
    "wrist_cut",
    "DEFAULT_MODEL_FILE",
    "Dataset",
    "FORMAT",
    "FORMATS",
    "LAYOUTS",
    "MaskRule",
    "Observation",
    "SKIN_NON",
    "SKIN_STRONG",
    "SKIN_WEAK",
    "Segmenter",
    "SkinDataError",
    "SkinModel",
    "TrainingResult",
    "UCI_BLOCK_ROWS",
    "VERSION",
    "colours_of_class",
    "detect_format",
    "evaluate",
    "hysteresis",
    "median_filtered",
    "model_from_histogram",
    "open_dataset",
    "plot_histogram",
    "probability_for_radius",
    "radius_for_probability",
    "rgb_to_uv",
    "robust_centre",
    "skin_components",
    "skin_sets",
    "train",
    "uv_index",
]
