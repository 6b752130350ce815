"""io.importers.nyu."""

from __future__ import annotations

from pathlib import Path
from typing import Iterable

import cv2
import numpy as np

from ...camera import Intrinsics
from ...errors import FormatError, HandtrackError
from ...pose import KEYPOINT_NAMES
from ..frames import parse_frame_range
from ..session import SessionWriter
from .common import ImportResult, Progress, _plain, _read_image, close_with_truth

# --------------------------------------------------------------------------
# NYU Hand Pose Dataset
# --------------------------------------------------------------------------

#: NYU's camera (its convert_uvd_to_xyz.m: fx = 640 / 1.08836710, fy = 480 / 0.817612648,
#: principal point at the image centre).
NYU_INTRINSICS = Intrinsics(fx=588.036865, fy=587.075073, cx=320.0, cy=240.0)
NYU_FPS = 30.0

#: The 36 points of joint_data.mat, in the file's order. F1 = little, F2 = ring,
#: F3 = middle, F4 = index, TH = thumb; per finger KNU3_A is the tip and
#: KNU1_B the most proximal point.
NYU_JOINT_NAMES = tuple(
    f"{finger}_KNU{k}_{ab}" for finger in ("F1", "F2", "F3", "F4", "TH") for k in (3, 2, 1) for ab in ("A", "B")
) + tuple(f"PALM_{i}" for i in range(1, 7))

#: our keypoint name -> the NYU point that is that joint (docs/nyu-mapping.md).
#: Along each finger NYU's chain from the palm is KNU1_B, KNU1_A, KNU2_A, KNU3_A:
#: MCP, PIP, DIP, tip (thumb: CMC, MCP, IP, tip). No NYU point is the wrist's
#: rotation centre, so ``wrist`` stays NaN.
NYU_KEYPOINT_MAP: dict[str, str | None] = {"wrist": None}


def decode_nyu_depth(bgr: np.ndarray) -> np.ndarray:
    """NYU depth PNG as OpenCV decodes it, (H, W, 3) uint8 BGR -> (H, W) uint16 mm = (G << 8) | B."""
    return (bgr[..., 1].astype(np.uint16) << 8) | bgr[..., 0].astype(np.uint16)


def encode_nyu_depth(depth_mm: np.ndarray) -> np.ndarray:
    """Inverse of :func:`decode_nyu_depth`: (H, W) uint16 mm -> (H, W, 3) uint8 BGR (R = 0)."""
    d = np.asarray(depth_mm, dtype=np.uint16)
    return np.stack([(d & 0xFF).astype(np.uint8), (d >> 8).astype(np.uint8), np.zeros_like(d, np.uint8)], axis=-1)


def nyu_keypoint_indices(names: Iterable[str]) -> np.ndarray:
    """(21,) int: for each of our keypoints, its index among ``names`` (NYU's), -1 if unmapped."""
    names = list(names)
    index = []
    for ours in KEYPOINT_NAMES:
        nyu = NYU_KEYPOINT_MAP[ours]
        index.append(names.index(nyu) if nyu is not None and nyu in names else -1)
    return np.array(index, dtype=np.int64)


def uvd_to_keypoints(uvd: np.ndarray, index: np.ndarray, intrinsics: Intrinsics = NYU_INTRINSICS) -> np.ndarray:
    """NYU ``joint_uvd`` (N, J, 3) (pixels u, v; depth d in mm) -> (N, 21, 3) camera-frame metres.

    Pinhole back-projection z = d / 1000, x = (u - cx) z / fx, y = (v - cy) z
    / fy (OpenCV frame, y down; NYU's own ``joint_xyz`` is the same point with
    y up, in mm). Keypoints whose ``index`` is -1 are NaN.
    """
    uvd = np.asarray(uvd, dtype=np.float64)
    picked = uvd[:, np.maximum(index, 0), :]
    xyz = intrinsics.backproject(picked[..., 0], picked[..., 1], picked[..., 2] / 1000.0)
    xyz[:, index < 0, :] = np.nan
    return xyz


def _mat_names(value) -> list[str]:
    """joint_names as scipy.io.loadmat returns a MATLAB cell array of strings."""
    flat = np.asarray(value, dtype=object).ravel()
    out = []
    for v in flat:
        v = np.asarray(v).ravel()
        out.append(str(v[0]) if v.size else "")
    return out


def load_nyu_joints(path: Path, kinect: int) -> tuple[np.ndarray, list[str]]:
    """``joint_uvd`` of one camera, (N, 36, 3) float64, and the 36 joint names.

    ``kinect`` is NYU's 1-based camera number. Raises :class:`FormatError`.
    """
    import scipy.io

    if not path.exists():
        raise FormatError("missing (not an NYU dataset folder?)", path)
    try:
        mat = scipy.io.loadmat(str(path))
    except Exception as e:  # scipy raises ValueError, TypeError, OSError, struct.error ... on bad files
        raise FormatError(f"not a readable MATLAB file ({type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''})",
                          path) from None
    if "joint_uvd" not in mat:
        raise FormatError("has no joint_uvd variable", path)
    uvd = mat["joint_uvd"]
    if not isinstance(uvd, np.ndarray) or uvd.dtype.kind not in "fiu":
        raise FormatError("joint_uvd is not a numeric array", path)
    if uvd.ndim == 3:
        uvd = uvd[None]
    if uvd.ndim != 4 or uvd.shape[3] != 3:
        raise FormatError(f"joint_uvd has shape {uvd.shape}, want (kinects, frames, joints, 3)", path)
    if "joint_names" in mat:
        try:
            names = _mat_names(mat["joint_names"])
        except (TypeError, ValueError):
            raise FormatError("joint_names is not a list of strings", path) from None
    else:
        names = list(NYU_JOINT_NAMES)
    if len(names) != uvd.shape[2]:
        raise FormatError(f"{len(names)} joint_names for {uvd.shape[2]} joints in joint_uvd", path)
    if not 1 <= kinect <= uvd.shape[0]:
        raise HandtrackError(f"--kinect {kinect} does not exist (the file has cameras 1..{uvd.shape[0]})", path)
    return uvd[kinect - 1].astype(np.float64), names


def read_nyu_frame(src: Path, kinect: int, number: int) -> tuple[np.ndarray, np.ndarray]:
    """NYU file number ``number`` (1-based) of camera ``kinect``: (rgb (H, W, 3) uint8 RGB, depth (H, W) uint16 mm)."""
    rgb_p, dep_p = src / f"rgb_{kinect}_{number:07d}.png", src / f"depth_{kinect}_{number:07d}.png"
    dep = _read_image(dep_p)
    if dep.dtype != np.uint8 or dep.ndim != 3 or dep.shape[2] < 3:
        raise FormatError(f"NYU depth must be 8-bit RGB with mm in (G << 8) | B, got {dep.dtype} {dep.shape}", dep_p)
    bgr = _read_image(rgb_p)
    if bgr.dtype != np.uint8 or bgr.ndim != 3 or bgr.shape[2] < 3:
        raise FormatError(f"want 8-bit RGB, got {bgr.dtype} {bgr.shape}", rgb_p)
    if bgr.shape[:2] != dep.shape[:2]:
        raise FormatError(f"size {bgr.shape[1]}x{bgr.shape[0]} differs from its depth's "
                          f"{dep.shape[1]}x{dep.shape[0]}", rgb_p)
    return cv2.cvtColor(bgr[..., :3], cv2.COLOR_BGR2RGB), decode_nyu_depth(dep)


def import_nyu(src: str | Path, out: str | Path, kinect: int = 1, frames: str | None = None,
               progress: Progress = _plain, overwrite: bool = False) -> ImportResult:
    """Import camera ``kinect`` (1-3) of an NYU folder (``train/`` or ``test/``) into session ``out``.

    ``frames`` is ``A:B`` over the zero-based frames of ``joint_data.mat``
    (file number = index + 1). Session frame j is NYU frame A + j; its 21
    keypoints (NaN where NYU has no such joint) go into ``ground_truth.h5``.
    """
    src, out = Path(src), Path(out)
    if not src.is_dir():
        raise FormatError("not a folder", src)
    uvd, names = load_nyu_joints(src / "joint_data.mat", kinect)
    if uvd.shape[0] == 0:
        raise FormatError(f"joint_uvd holds no frames for kinect {kinect}", src / "joint_data.mat")
    selection = parse_frame_range(frames, uvd.shape[0])
    index = nyu_keypoint_indices(names)
    if not (index >= 0).any():  # a ground truth of NaN alone would pass for one
        raise FormatError(f"none of joint_names ({', '.join(names[:3])}, ...) is a NYU joint name this importer "
                          "maps (docs/nyu-mapping.md)", src / "joint_data.mat")
    first_rgb, first_depth = read_nyu_frame(src, kinect, selection[0] + 1)
    h, w = first_depth.shape
    writer = SessionWriter(out, w, h, NYU_INTRINSICS, fps=NYU_FPS, device="nyu", overwrite=overwrite,
                           notes=f"NYU Hand Pose Dataset {src.resolve()}, kinect {kinect}, frames "
                                 f"{selection.start}:{selection.stop} (session frame j = NYU file number "
                                 f"{selection.start + 1} + j)")
    keypoints = uvd_to_keypoints(uvd[selection.start:selection.stop], index)
    try:
        for j, i in enumerate(progress(selection, total=len(selection), desc="importing nyu")):
            rgb, depth = (first_rgb, first_depth) if j == 0 else read_nyu_frame(src, kinect, i + 1)
            if depth.shape != (h, w):
                raise FormatError(f"size {depth.shape[1]}x{depth.shape[0]} differs from the first frame's {w}x{h}",
                                  src / f"depth_{kinect}_{i + 1:07d}.png")
            writer.write(rgb, depth)
    finally:
        close_with_truth(writer, out, keypoints, lambda n: (
            f"NYU Hand Pose Dataset (Tompson et al. 2014), {src.name}/joint_data.mat joint_uvd, kinect {kinect}, "
            f"frames {selection.start}:{selection.start + n}; joint mapping docs/nyu-mapping.md, wrist unknown"))
    return ImportResult(out, writer.info.frame_count, True)
