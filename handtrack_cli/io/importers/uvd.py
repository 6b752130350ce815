"""``import uvd``: a folder of 16-bit depth images plus per-frame joint (u, v, d) labels (issue 15).

Most public hand data sets are depth only and label each frame with the
pixel coordinates and depth of J joints (MSRA 2015, CVAR, ICVL, NYU's
14-joint test subset, HANDS2017). This importer reads

* ``DEPTH_DIR``: 16-bit single-channel images, in natural name order (or
  named by the labels file's first column), in device units
  (``depth_scale`` units per metre: 1000 = mm, 8000 = 0.125 mm); pixels
  equal to ``background`` (e.g. 32001 in ICVL and MSRA) or 0 are "no
  measurement";
* ``LABELS``: a text file, one line per frame, ``3 J`` numbers ``u v d`` per
  joint in the layout's order (``d`` in ``label_scale`` units per metre,
  default the depth's), optionally preceded by the image's file name; blank
  lines and ``#`` comments are skipped, and a first line holding one
  integer (MSRA's frame count) is checked against the number of frames;

and writes a depth-only session (formats.md 1, ``streams = ["depth"]``)
with ``ground_truth.h5``: each joint of the layout that is one of our 21
keypoints back-projected with the given intrinsics (the others NaN). The
layouts and their orders are :data:`LAYOUTS`, documented in
``docs/uvd-layouts.md``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ...camera import Intrinsics
from ...errors import FormatError, HandtrackError, read_user_file
from ...pose import KEYPOINT_NAMES
from ..frames import parse_frame_range
from ..session import SessionWriter
from .common import ImportResult, Progress, _plain, close_with_truth
from .images import list_images, read_depth_units


@dataclass(frozen=True)
class JointLayout:
    """A labels file's joint order: ``joints`` the file's names in order, ``keypoints`` for each
    the formats.md keypoint it is (None: no keypoint of ours, e.g. a palm centre)."""

    name: str
    description: str
    joints: tuple[str, ...]
    keypoints: tuple[str | None, ...]

    def keypoint_index(self) -> np.ndarray:
        """(21,) int: for each of our keypoints, its joint's column in the file, -1 when absent."""
        index = np.full(len(KEYPOINT_NAMES), -1, dtype=np.int64)
        for j, kp in enumerate(self.keypoints):
            if kp is not None:
                index[KEYPOINT_NAMES.index(kp)] = j
        return index


def _chain(finger: str, joints) -> list[str]:
    return [f"{finger}_{j}" for j in joints]


_MSRA_JOINTS = ["wrist"] + [n for f in ("index", "middle", "ring", "little")
                            for n in _chain(f, ("mcp", "pip", "dip", "tip"))] + _chain("thumb", ("cmc", "mcp", "ip", "tip"))
_ICVL_JOINTS = (["palm"] + _chain("thumb", ("root", "mid", "tip"))
                + [n for f in ("index", "middle", "ring", "little") for n in _chain(f, ("root", "mid", "tip"))])
_ICVL_MAP = {"palm": None, "thumb_root": "thumb_mcp", "thumb_mid": "thumb_ip", "thumb_tip": "thumb_tip"}
for _f in ("index", "middle", "ring", "little"):
    _ICVL_MAP.update({f"{_f}_root": f"{_f}_mcp", f"{_f}_mid": f"{_f}_pip", f"{_f}_tip": f"{_f}_tip"})
_NYU14_JOINTS = ("little_tip", "little_mid", "ring_tip", "ring_mid", "middle_tip", "middle_mid", "index_tip",
                 "index_mid", "thumb_tip", "thumb_mid", "thumb_root", "palm_1", "palm_2", "palm_3")
_NYU14_MAP = {"little_tip": "little_tip", "ring_tip": "ring_tip", "middle_tip": "middle_tip",
              "index_tip": "index_tip", "thumb_tip": "thumb_tip"}

#: The joint layouts ``--layout`` knows (docs/uvd-layouts.md).
LAYOUTS: dict[str, JointLayout] = {
    "msra": JointLayout(
        "msra", "MSRA 2015 / CVAR: 21 joints, wrist, then index, middle, ring, little (MCP, PIP, DIP, tip), "
                "then thumb (CMC, MCP, IP, tip)", tuple(_MSRA_JOINTS), tuple(_MSRA_JOINTS)),
    "icvl": JointLayout(
        "icvl", "ICVL (Tang et al. 2014): 16 joints, palm centre, thumb (root, mid, tip), then index, middle, "
                "ring, little (root, mid, tip)", tuple(_ICVL_JOINTS), tuple(_ICVL_MAP[j] for j in _ICVL_JOINTS)),
    "nyu14": JointLayout(
        "nyu14", "NYU's 14-joint evaluation subset (indices 0 3 6 9 12 15 18 21 24 25 27 30 31 32 of its 36): "
                 "only the five tips are keypoints of ours", _NYU14_JOINTS,
        tuple(_NYU14_MAP.get(j) for j in _NYU14_JOINTS)),
}
LAYOUTS["cvar"] = LAYOUTS["msra"]


def layout_named(name: str) -> JointLayout:
    """The layout called ``name``; a one-line error listing the known ones otherwise."""
    try:
        return LAYOUTS[name.lower()]
    except KeyError:
        raise HandtrackError(f"unknown joint layout {name!r} (choose from {', '.join(sorted(LAYOUTS))})") from None


@dataclass
class Labels:
    """A labels file read: ``uvd`` (N, J, 3) float64 (u, v pixels, d in the file's units) and
    ``names`` (N,) the image file named on each line, or None when lines name none."""

    uvd: np.ndarray
    names: list[str] | None
    lines: list[int]  # the file's line number (1-based) of each frame


def read_labels(path: Path, joints: int) -> Labels:
    """Parse a labels file for ``joints`` joints per frame; one-line errors name the file and line."""
    text = read_user_file(path, "labels file", FormatError)
    rows, names, lines = [], [], []
    count_line = None
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        fields = re.split(r"[\s,]+", line)
        if not rows and count_line is None and len(fields) == 1 and fields[0].isdigit():
            count_line = (number, int(fields[0]))
            continue
        name = None
        if len(fields) == 3 * joints + 1:
            name, fields = fields[0], fields[1:]
        elif len(fields) != 3 * joints:
            raise FormatError(f"line {number}: {len(fields)} columns, want {3 * joints} (u v d for {joints} "
                              f"joints), optionally after an image name", path)
        try:
            values = [float(f) for f in fields]
        except ValueError:
            bad = next(f for f in fields if not _is_number(f))
            raise FormatError(f"line {number}: {bad!r} is not a number", path) from None
        if not all(np.isfinite(values)):
            raise FormatError(f"line {number}: not every value is finite", path)
        rows.append(values)
        names.append(name)
        lines.append(number)
    if not rows:
        raise FormatError("holds no labelled frames", path)
    if count_line is not None and count_line[1] != len(rows):
        raise FormatError(f"line {count_line[0]}: says {count_line[1]} frames but {len(rows)} follow", path)
    if any(n is None for n in names) and any(n is not None for n in names):
        first = lines[next(i for i, n in enumerate(names) if n is None)]
        raise FormatError(f"line {first}: no image name, unlike other lines", path)
    uvd = np.asarray(rows, dtype=np.float64).reshape(len(rows), joints, 3)
    return Labels(uvd, None if names[0] is None else names, lines)


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def uvd_keypoints(uvd: np.ndarray, layout: JointLayout, intrinsics: Intrinsics, label_scale: float) -> np.ndarray:
    """(N, 21, 3) camera-frame metres of labels ``uvd`` (N, J, 3) (``d`` in ``label_scale`` units per
    metre); NaN for keypoints the layout lacks and for joints with d <= 0."""
    index = layout.keypoint_index()
    picked = uvd[:, np.maximum(index, 0), :]
    z = picked[..., 2] / label_scale
    xyz = intrinsics.backproject(picked[..., 0], picked[..., 1], z)
    xyz[:, index < 0, :] = np.nan
    xyz[z <= 0] = np.nan
    return xyz


def units_to_mm(raw: np.ndarray, depth_scale: float, background: int | None) -> np.ndarray:
    """Depth image in device units (H, W) uint16 -> (H, W) uint16 mm; ``background`` and 0 -> 0."""
    raw = np.asarray(raw)
    mm = np.floor(raw.astype(np.float64) * (1000.0 / depth_scale) + 0.5)
    mm = np.clip(mm, 0, 65535).astype(np.uint16)
    if background is not None:
        mm[raw == background] = 0
    return mm


def import_uvd(depth_dir: str | Path, labels: str | Path, out: str | Path, layout: str, intrinsics: Intrinsics,
               depth_scale: float = 1000.0, label_scale: float | None = None, background: int | None = None,
               fps: float = 30.0, frames: str | None = None, progress: Progress = _plain,
               overwrite: bool = False) -> ImportResult:
    """Import ``depth_dir`` + ``labels`` (joint order ``layout``) into the depth-only session ``out``.

    Frame j of the session is labels line j (of the ``frames`` selection
    ``A:B``); its image is the one the line names, else the j-th image in
    natural order. Bad input raises :class:`FormatError` naming the file
    (and the line); the frames written before it stay a valid session.
    """
    lay = layout_named(layout)
    if not depth_scale > 0 or not np.isfinite(depth_scale):
        raise HandtrackError(f"--depth-scale must be > 0 (depth units per metre), got {depth_scale}")
    label_scale = depth_scale if label_scale is None else label_scale
    if not label_scale > 0 or not np.isfinite(label_scale):
        raise HandtrackError(f"--label-scale must be > 0 (label depth units per metre), got {label_scale}")
    if not fps > 0:
        raise HandtrackError(f"--fps must be > 0, got {fps}")
    depth_dir, labels, out = Path(depth_dir), Path(labels), Path(out)
    lab = read_labels(labels, len(lay.joints))
    images = list_images(depth_dir)
    if lab.names is not None:
        paths = [depth_dir / n if not Path(n).is_absolute() else Path(n) for n in lab.names]
    else:
        if len(images) != len(lab.uvd):  # line j is image j: another count leaves the pairing unknown
            raise FormatError(f"{len(lab.uvd)} labelled frames but {depth_dir} holds {len(images)} images (lines "
                              "without image names pair with the images in order: the counts must agree)", labels)
        paths = images
    selection = parse_frame_range(frames, len(paths))
    first = read_depth_units(paths[selection[0]])
    h, w = first.shape
    keypoints = uvd_keypoints(lab.uvd[selection.start:selection.stop], lay, intrinsics, label_scale)
    writer = SessionWriter(out, w, h, intrinsics, fps=fps, device="uvd", overwrite=overwrite, streams=("depth",),
                           notes=f"imported from {depth_dir.resolve()} and {labels.resolve()} (layout {lay.name}), "
                                 f"frames {selection.start}:{selection.stop}, depth scale {depth_scale:g} units/m, "
                                 f"background {background}")
    try:
        for j, i in enumerate(progress(selection, total=len(selection), desc="importing uvd")):
            units = first if j == 0 else read_depth_units(paths[i])
            if units.shape != (h, w):
                raise FormatError(f"size {units.shape[1]}x{units.shape[0]} differs from the first depth image's "
                                  f"{w}x{h} (labels line {lab.lines[i]})", paths[i])
            writer.write(None, units_to_mm(units, depth_scale, background))
    finally:
        close_with_truth(writer, out, keypoints, lambda n: (
            f"{labels.name} (layout {lay.name}: {lay.description}), frames {selection.start}:{selection.start + n}; "
            "docs/uvd-layouts.md"))
    return ImportResult(out, writer.info.frame_count, True)
