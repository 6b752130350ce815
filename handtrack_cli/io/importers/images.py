"""Import existing RGB-D recordings as sessions (formats.md 1 and 3).

* :func:`import_nyu` -- the NYU Hand Pose Dataset (Tompson et al. 2014,
  Kinect v1): ``depth_K_NNNNNNN.png`` (depth in mm packed as (G << 8) | B
  of an 8-bit RGB PNG), ``rgb_K_NNNNNNN.png`` (registered to depth),
  ``joint_data.mat`` (``joint_uvd``, ``joint_xyz``, ``joint_names``; 36
  points per frame and camera). The 20 NYU points that are joints of our
  21-keypoint hand go into ``ground_truth.h5``; the wrist is NaN (see
  docs/nyu-mapping.md).
* :func:`import_images` -- a folder of colour images and a folder of 16-bit
  depth images, with user-given intrinsics and depth scale.

Both write through :class:`~handtrack_cli.session.SessionWriter`; a bad input
file raises :class:`~handtrack_cli.errors.FormatError` naming it, after the
frames already imported have been made a valid session.
"""

from __future__ import annotations

import re
from pathlib import Path

import cv2
import numpy as np

from ...camera import Intrinsics
from ...errors import FormatError, HandtrackError
from ...pose import KEYPOINT_NAMES
from ..frames import parse_frame_range
from ..session import IMAGE_SUFFIXES, SessionWriter
from .common import ImportResult, Progress, _plain, _read_image
from .nyu import NYU_KEYPOINT_MAP

for _ours, _nyu in (("thumb", "TH"), ("index", "F4"), ("middle", "F3"), ("ring", "F2"), ("little", "F1")):
    _joints = ("cmc", "mcp", "ip", "tip") if _ours == "thumb" else ("mcp", "pip", "dip", "tip")
    for _joint, _point in zip(_joints, ("KNU1_B", "KNU1_A", "KNU2_A", "KNU3_A")):
        NYU_KEYPOINT_MAP[f"{_ours}_{_joint}"] = f"{_nyu}_{_point}"
assert tuple(NYU_KEYPOINT_MAP) == tuple(sorted(NYU_KEYPOINT_MAP, key=KEYPOINT_NAMES.index))


# --------------------------------------------------------------------------
# folders of images
# --------------------------------------------------------------------------



def parse_intrinsics(text: str) -> Intrinsics:
    """``fx,fy,cx,cy`` in pixels -> :class:`Intrinsics`."""
    parts = [p.strip() for p in text.split(",")]
    try:
        values = [float(p) for p in parts]
    except ValueError:
        values = []
    if len(values) != 4 or not all(np.isfinite(values)) or values[0] <= 0 or values[1] <= 0:
        raise HandtrackError(f"--intrinsics must be fx,fy,cx,cy with fx, fy > 0 (pixels), got {text!r}")
    return Intrinsics(*values)


def depth_to_mm(raw: np.ndarray, units_per_metre: float) -> np.ndarray:
    """Depth image in device units -> mm: (H, W) uint16 -> (H, W) uint16.

    ``units_per_metre`` is the depth scale (1000 for images in mm, 5000 for
    TUM RGB-D). mm = raw * 1000 / units_per_metre, rounded half up and
    saturated at 65535; 0 stays 0 (no measurement).
    """
    raw = np.asarray(raw)
    if units_per_metre == 1000.0:
        return raw.astype(np.uint16, copy=True)
    mm = np.floor(raw.astype(np.float64) * (1000.0 / units_per_metre) + 0.5)
    return np.clip(mm, 0, 65535).astype(np.uint16)


def _natural_key(path: Path):
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", path.name)]


def list_images(folder: Path) -> list[Path]:
    """Image files of ``folder`` in natural order (frame2 before frame10)."""
    if not folder.is_dir():
        raise FormatError("not a folder", folder)
    return sorted((p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file()),
                  key=_natural_key)


def pair_images(rgb_dir: Path, depth_dir: Path) -> list[tuple[Path, Path]]:
    """Pair colour and depth files: by file stem when the stems agree, else by order."""
    rgb, depth = list_images(rgb_dir), list_images(depth_dir)
    if not rgb:
        raise FormatError("holds no images", rgb_dir)
    if not depth:
        raise FormatError("holds no images", depth_dir)
    by_stem = {p.stem: p for p in depth}
    if len(by_stem) == len(depth) and {p.stem for p in rgb} == set(by_stem):
        return [(p, by_stem[p.stem]) for p in rgb]
    if len(rgb) != len(depth):
        raise FormatError(f"{len(rgb)} colour images but {len(depth)} depth images in {depth_dir}, and their "
                          f"names do not pair", rgb_dir)
    return list(zip(rgb, depth))


def read_colour(path: Path) -> np.ndarray:
    """An 8-bit colour (or grey) image -> (H, W, 3) uint8 RGB."""
    img = _read_image(path)
    if img.dtype != np.uint8:
        raise FormatError(f"colour images must be 8-bit, got {img.dtype}", path)
    if img.ndim == 2:
        return cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
    if img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def read_depth_units(path: Path) -> np.ndarray:
    """A 16-bit single-channel depth image -> (H, W) uint16 in its own units."""
    img = _read_image(path)
    if img.dtype != np.uint16 or img.ndim != 2:
        raise FormatError(f"depth images must be 16-bit single-channel, got {img.dtype} with "
                          f"{1 if img.ndim == 2 else img.shape[2]} channels", path)
    return img


def import_images(src: str | Path, out: str | Path, intrinsics: Intrinsics, depth_scale: float = 1000.0,
                  rgb_dir: str = "rgb", depth_dir: str = "depth", fps: float = 30.0, frames: str | None = None,
                  progress: Progress = _plain, overwrite: bool = False) -> ImportResult:
    """Import ``SRC/rgb_dir`` + ``SRC/depth_dir`` (absolute paths also work) into session ``out``.

    The depth images must already be registered to the colour images (same
    pixel grid); ``depth_scale`` is in depth units per metre (see
    :func:`depth_to_mm`). ``frames`` is ``A:B`` over the pairs in order.
    """
    if not depth_scale > 0 or not np.isfinite(depth_scale):
        raise HandtrackError(f"--depth-scale must be > 0 (depth units per metre), got {depth_scale}")
    if not fps > 0:
        raise HandtrackError(f"--fps must be > 0, got {fps}")
    src, out = Path(src), Path(out)
    if not src.is_dir():
        raise FormatError("not a folder", src)
    pairs = pair_images(src / rgb_dir, src / depth_dir)
    selection = parse_frame_range(frames, len(pairs))
    pairs = [pairs[i] for i in selection]
    first = read_depth_units(pairs[0][1])
    h, w = first.shape
    writer = SessionWriter(out, w, h, intrinsics, fps=fps, device="images", overwrite=overwrite,
                           notes=f"imported from {(src / rgb_dir).resolve()} and {(src / depth_dir).resolve()}, "
                                 f"pairs {selection.start}:{selection.stop}, depth scale {depth_scale:g} units/m")
    try:
        for rgb_p, dep_p in progress(pairs, total=len(pairs), desc="importing images"):
            rgb, units = read_colour(rgb_p), read_depth_units(dep_p)
            if units.shape != (h, w):
                raise FormatError(f"size {units.shape[1]}x{units.shape[0]} differs from the first depth "
                                  f"image's {w}x{h}", dep_p)
            if rgb.shape[:2] != (h, w):
                raise FormatError(f"size {rgb.shape[1]}x{rgb.shape[0]} differs from the depth images' {w}x{h} "
                                  f"(depth must be registered to colour)", rgb_p)
            writer.write(rgb, depth_to_mm(units, depth_scale))
    finally:
        writer.close()
    return ImportResult(out, writer.info.frame_count, False)
