"""io.truth."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from ..errors import FormatError
from ..pose import KEYPOINT_NAMES
from .hdf5 import _check_header, _check_names, _open_h5, _str, first_out_of_order

TRUTH_FORMAT = "handtrack-ground-truth"


@dataclass
class GroundTruth:
    """The contents of ``ground_truth.h5``."""

    frame_index: np.ndarray  # (N,) int
    keypoints: np.ndarray  # (N, 21, 3) metres, NaN where unknown
    poses: np.ndarray | None  # (N, 23) or None
    source: str


def write_ground_truth(path: str | Path, frame_index: np.ndarray, keypoints: np.ndarray,
                       poses: np.ndarray | None = None, source: str = "") -> None:
    """Write ``ground_truth.h5``: keypoints (N, 21, 3) m, optional poses (N, 23)."""
    frame_index = np.asarray(frame_index, dtype=np.int32)
    keypoints = np.asarray(keypoints, dtype=np.float32)
    if keypoints.shape != (len(frame_index), 21, 3):
        raise ValueError(f"keypoints must be ({len(frame_index)}, 21, 3), got {keypoints.shape}")
    with h5py.File(path, "w") as f:
        f.create_dataset("frame_index", data=frame_index)
        f.create_dataset("keypoints", data=keypoints)
        if poses is not None:
            f.create_dataset("poses", data=np.asarray(poses, dtype=np.float32).reshape(len(frame_index), 23))
        f.attrs["format"] = TRUTH_FORMAT
        f.attrs["version"] = 1
        f.attrs["keypoint_names"] = list(KEYPOINT_NAMES)
        f.attrs["source"] = source


#: The farthest a ground-truth keypoint may lie from the camera, metres: beyond it the file is in other units.
MAX_TRUTH_Z_M = 10.0


def truth_problem(frame_index: np.ndarray, keypoints: np.ndarray) -> str | None:
    """What makes ground truth unusable (formats.md 3), or None: ``frame_index`` (N,) not strictly
    increasing (a frame twice is ambiguous), or a finite keypoint of ``keypoints`` (N, 21, 3) not in front
    of the camera within :data:`MAX_TRUTH_Z_M` (millimetres written as metres put the hand hundreds of
    metres away)."""
    at = first_out_of_order(frame_index)
    if at is not None:
        return f"frame_index must be strictly increasing (row {at}: {int(frame_index[at])} after {int(frame_index[at - 1])})"
    z = keypoints[..., 2][np.isfinite(keypoints).all(axis=-1)]
    if len(z) and not ((z > 0) & (z <= MAX_TRUTH_Z_M)).all():
        bad = z[~((z > 0) & (z <= MAX_TRUTH_Z_M))]
        hint = (" (millimetres? keypoints are in metres)" if bad.max() > MAX_TRUTH_Z_M else
                " (0 for an unknown joint? write NaN)" if (bad == 0).all() else "")
        return f"keypoints' z must lie in (0, {MAX_TRUTH_Z_M:g}] m, found {float(bad[np.argmax(np.abs(bad))]):g}{hint}"
    return None


def read_ground_truth(path: str | Path) -> GroundTruth:
    """Read and validate ``ground_truth.h5``."""
    path = Path(path)
    with _open_h5(path) as f:
        _check_header(f, TRUTH_FORMAT, path)
        for name in ("frame_index", "keypoints"):
            if name not in f or not isinstance(f[name], h5py.Dataset):
                raise FormatError(f"missing dataset {name!r}", path)
        idx = f["frame_index"][()].astype(np.int64)
        kp = f["keypoints"][()].astype(np.float64)
        if idx.ndim != 1 or kp.shape != (len(idx), 21, 3):
            raise FormatError(f"keypoints has shape {kp.shape}, want ({len(idx)}, 21, 3)", path)
        problem = truth_problem(idx, kp)
        if problem:
            raise FormatError(problem, path)
        poses = None
        if "poses" in f:
            poses = f["poses"][()].astype(np.float64)
            if poses.shape != (len(idx), 23):
                raise FormatError(f"poses has shape {poses.shape}, want ({len(idx)}, 23)", path)
        _check_names(f, path, "keypoint_names", KEYPOINT_NAMES)
        source = _str(f.attrs.get("source", ""))
    return GroundTruth(idx, kp, poses, source)
