"""Data set importers, one module per data set, registered in :data:`IMPORTERS` (trimesh's ``exchange/`` idea).

Each importer turns an existing recording into a session directory
(docs/formats.md 1), with ``ground_truth.h5`` where the data set has labels,
and returns an :class:`ImportResult`. ``handtrack import NAME`` runs
``IMPORTERS[NAME]``.
"""

from __future__ import annotations

from .common import ImportResult, Progress
from .images import (
    depth_to_mm,
    import_images,
    list_images,
    pair_images,
    parse_intrinsics,
    read_colour,
    read_depth_units,
)
from .nyu import (
    NYU_FPS,
    NYU_INTRINSICS,
    NYU_JOINT_NAMES,
    NYU_KEYPOINT_MAP,
    decode_nyu_depth,
    encode_nyu_depth,
    import_nyu,
    load_nyu_joints,
    nyu_keypoint_indices,
    read_nyu_frame,
    uvd_to_keypoints,
)
from .uvd import LAYOUTS, JointLayout, Labels, import_uvd, layout_named, read_labels, units_to_mm, uvd_keypoints

#: data set name -> import function ``(src, out, ..., frames=None, overwrite=False, progress=None) -> ImportResult``.
IMPORTERS = {"nyu": import_nyu, "images": import_images, "uvd": import_uvd}

__all__ = [
    "IMPORTERS",
    "ImportResult",
    "JointLayout",
    "LAYOUTS",
    "Labels",
    "NYU_FPS",
    "NYU_INTRINSICS",
    "NYU_JOINT_NAMES",
    "NYU_KEYPOINT_MAP",
    "Progress",
    "decode_nyu_depth",
    "depth_to_mm",
    "encode_nyu_depth",
    "import_images",
    "import_nyu",
    "list_images",
    "load_nyu_joints",
    "nyu_keypoint_indices",
    "pair_images",
    "parse_intrinsics",
    "read_colour",
    "read_depth_units",
    "read_nyu_frame",
    "units_to_mm",
    "uvd_keypoints",
    "uvd_to_keypoints",
    "import_uvd",
    "layout_named",
    "read_labels",
]
