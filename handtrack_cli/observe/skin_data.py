"""observe.skin_data."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ..errors import HandtrackError
from ..io.session import read_image


class SkinDataError(HandtrackError):
    """A skin data set that cannot be used (unknown layout, no skin pixels at all)."""


# --------------------------------------------------------------------------------------------
# Training data sets (facts.md, "Skin data sets: how they are laid out")
# --------------------------------------------------------------------------------------------

IMAGE_EXTENSIONS = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".ppm", ".pgm", ".webp")
FORMATS = ("fsd", "ibtd", "hgr", "pratheepan", "uci", "pairs")
UCI_BLOCK_ROWS = 32768

# How a mask's pixels become skin (True) / non-skin (False):
#   "white": grey >= 128 is skin;  "black": grey < 128 is skin;
#   "not_white": skin unless every channel > 245 (IBTD's colour masks);
#   "value": grey == the rule's value (label masks).
_RULES = ("white", "black", "not_white", "value")
_INVERSE = {"white": "black", "black": "white"}


@dataclass(frozen=True)
class MaskRule:
    """Which mask pixels are skin: ``kind`` in ("white", "black", "not_white", "value"), ``invert``."""

    kind: str
    value: int = 255
    invert: bool = False

    def skin(self, mask: np.ndarray) -> np.ndarray:
        """(H, W) bool skin of a decoded mask (H, W) or (H, W, C) of any bit depth."""
        if mask.dtype == np.uint16:
            mask = (mask >> 8).astype(np.uint8)
        if mask.ndim == 3 and mask.shape[2] == 4:
            mask = mask[..., :3]
        if self.kind == "not_white":
            chans = mask if mask.ndim == 3 else mask[..., None]
            skin = ~np.all(chans > 245, axis=-1)
        else:
            grey = cv2.cvtColor(mask, cv2.COLOR_BGR2GRAY) if mask.ndim == 3 else mask
            if self.kind == "white":
                skin = grey >= 128
            elif self.kind == "black":
                skin = grey < 128
            else:
                skin = grey == self.value
        return ~skin if self.invert else skin

    def describe(self) -> str:
        text = {"white": "white = skin", "black": "black = skin", "not_white": "non-white = skin",
                "value": f"grey {self.value} = skin"}[self.kind]
        return text + (" (inverted)" if self.invert else "")


@dataclass
class Dataset:
    """One training or test data set: image/mask ``pairs`` (mask None = missing) or a UCI text file."""

    name: str
    path: Path
    pairs: list = field(default_factory=list)
    rule: MaskRule | None = None
    uci_rows: int = 0

    @property
    def is_uci(self) -> bool:
        return self.name == "uci"

    @property
    def size(self) -> int:
        """Images (or UCI rows)."""
        return self.uci_rows if self.is_uci else len(self.pairs)


def _images(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_EXTENSIONS)


def _by_stem(folder: Path) -> dict[str, Path]:
    return {p.stem: p for p in _images(folder)} if folder.is_dir() else {}


def _pair(images: list[Path], masks: dict[str, Path], suffixes=("",)) -> list[tuple[Path, Path | None]]:
    out = []
    for img in images:
        out.append((img, next((masks[img.stem + s] for s in suffixes if img.stem + s in masks), None)))
    return out


def _detect_polarity(pairs: list, default: str) -> str:
    """'white' or 'black' skin for a FSD copy: skin is the minority of mask pixels (23 % in FSD).

    Looks at up to 24 masks spread over the data set; falls back to ``default``.
    """
    masks = [m for _, m in pairs if m is not None]
    if not masks:
        return default
    picks = [masks[i] for i in np.linspace(0, len(masks) - 1, min(24, len(masks))).astype(int)]
    bright = total = 0
    for m in picks:
        a = read_image(m, cv2.IMREAD_GRAYSCALE)
        if a is not None:
            bright += int(np.count_nonzero(a >= 128))
            total += a.size
    if total == 0:
        return default
    return "black" if bright / total > 0.5 else "white"


def _count_lines(path: Path) -> int:
    n, last = 0, b"\n"
    with open(path, "rb") as f:
        while chunk := f.read(1 << 20):
            n += chunk.count(b"\n")
            last = chunk[-1:]
    return n + (last != b"\n")


def _looks_like_uci(path: Path) -> bool:
    try:
        with open(path, "r") as f:
            fields = f.readline().split()
        return len(fields) == 4 and all(x.isdigit() for x in fields)
    except (OSError, UnicodeDecodeError):
        return False


def detect_format(path: Path) -> str:
    """The layout of a bare data set PATH, or :class:`SkinDataError`."""
    if path.is_file():
        if _looks_like_uci(path):
            return "uci"
        raise SkinDataError("not a UCI skin text file (B G R label rows); name the format as FORMAT:PATH", path)
    if not path.is_dir():
        raise SkinDataError("no such data set", path)
    if (path / "Skin_NonSkin.txt").is_file():
        return "uci"
    if ((path / "origin_images").is_dir() and (path / "skin_masks").is_dir()) or \
            ((path / "Original").is_dir() and (path / "Skin").is_dir()):
        return "fsd"
    if (path / "original_images").is_dir() and (path / "skin_masks").is_dir():
        return "hgr"
    if (path / "Ground_Truth").is_dir():
        return "pratheepan"
    if (path / "Mask").is_dir():
        return "ibtd"
    raise SkinDataError("cannot tell the data set's layout (fsd, ibtd, hgr, pratheepan, uci); "
                        "write FORMAT:PATH or pairs:IMAGES_DIR,MASKS_DIR", path)


def open_dataset(spec: str, skin_value: int | None = None, invert_masks: bool = False) -> Dataset:
    """A data set from ``FORMAT:PATH``, a bare ``PATH`` (format detected) or
    ``pairs:IMAGES_DIR,MASKS_DIR``.

    ``skin_value`` is the grey level of skin in ``pairs`` masks (default 255:
    white = skin; 0: black = skin; any other: exactly that level);
    ``invert_masks`` swaps skin and non-skin in every image data set.
    Raises :class:`SkinDataError` naming the path.
    """
    fmt, sep, rest = spec.partition(":")
    if sep and fmt.lower() in FORMATS:
        fmt = fmt.lower()
        path = Path(rest)
    else:
        fmt, path = None, Path(spec)
    if fmt == "pairs":
        return _open_pairs(rest, skin_value, invert_masks)
    if fmt is None:
        fmt = detect_format(path)
    if not path.exists():
        raise SkinDataError("no such data set", path)

    if fmt == "uci":
        file = path / "Skin_NonSkin.txt" if path.is_dir() else path
        if not file.is_file():
            raise SkinDataError("no Skin_NonSkin.txt in this folder", path)
        rows = _count_lines(file)
        if rows == 0:
            raise SkinDataError("empty UCI skin file", file)
        return Dataset("uci", file, uci_rows=rows)

    if fmt == "fsd":
        if (path / "origin_images").is_dir():
            pairs = _pair(_images(path / "origin_images"), _by_stem(path / "skin_masks"))
            default = "white"
        elif (path / "Original").is_dir():
            pairs = _pair(_images(path / "Original"), _by_stem(path / "Skin"), ("_s", ""))
            default = "black"
        else:
            raise SkinDataError("not an FSD layout (want origin_images/ + skin_masks/ or Original/ + Skin/)", path)
        rule = MaskRule(_detect_polarity(pairs, default), invert=invert_masks)
    elif fmt == "ibtd":
        if not (path / "Mask").is_dir():
            raise SkinDataError("not an IBTD layout (want NNNN.jpg + Mask/NNNN.bmp)", path)
        pairs = _pair(_images(path), _by_stem(path / "Mask"))
        rule = MaskRule("not_white", invert=invert_masks)
    elif fmt == "hgr":
        if not (path / "original_images").is_dir():
            raise SkinDataError("not an HGR layout (want original_images/ + skin_masks/)", path)
        pairs = _pair(_images(path / "original_images"), _by_stem(path / "skin_masks"))
        rule = MaskRule("black", invert=invert_masks)
    elif fmt == "pratheepan":
        pairs = []
        for part in ("FacePhoto", "FamilyPhoto"):
            if (path / part).is_dir():
                pairs += _pair(_images(path / part), _by_stem(path / "Ground_Truth" / f"GroundT_{part}"))
        if not (path / "Ground_Truth").is_dir() or not pairs:
            raise SkinDataError("not a Pratheepan layout (want FacePhoto/, FamilyPhoto/ + Ground_Truth/)", path)
        rule = MaskRule("white", invert=invert_masks)
    else:  # pragma: no cover - FORMATS is exhaustive
        raise SkinDataError(f"unknown data set format {fmt!r}", path)
    if not pairs:
        raise SkinDataError(f"no images found ({fmt} layout)", path)
    return Dataset(fmt, path, pairs, rule)


def _open_pairs(rest: str, skin_value: int | None, invert: bool) -> Dataset:
    # Folder names may hold commas: take the first split whose two sides are folders.
    splits = [(rest[:i], rest[i + 1:]) for i, ch in enumerate(rest) if ch == ","]
    good = [(Path(a), Path(b)) for a, b in splits if Path(a).is_dir() and Path(b).is_dir()]
    if not good:
        raise SkinDataError("pairs wants two existing folders, IMAGES_DIR,MASKS_DIR", rest or "pairs:")
    images, masks = good[0]
    value = 255 if skin_value is None else int(skin_value)
    if not 0 <= value <= 255:
        raise SkinDataError(f"--skin-value must be 0..255, got {value}", masks)
    kind = "white" if value == 255 else "black" if value == 0 else "value"
    pairs = _pair(_images(images), _by_stem(masks), ("", "_s", "_mask", "-mask", "_skin", "_gt"))
    if not pairs:
        raise SkinDataError("no images found", images)
    return Dataset("pairs", images, pairs, MaskRule(kind, value, invert))


# --------------------------------------------------------------------------------------------
# Streaming over images: per-chunk work that runs in worker processes
# --------------------------------------------------------------------------------------------

def _load_pair(image: Path, mask: Path | None, rule: MaskRule):
    """(rgb (H, W, 3) uint8, skin (H, W) bool) or a skip reason string."""
    if mask is None:
        return f"{image}: no mask"
    bgr = read_image(image, cv2.IMREAD_UNCHANGED)
    if bgr is None:
        return f"{image}: unreadable image"
    if bgr.dtype != np.uint8 or bgr.ndim != 3 or bgr.shape[2] not in (3, 4):
        return f"{image}: not an 8-bit colour image ({bgr.dtype}, shape {bgr.shape})"
    m = read_image(mask, cv2.IMREAD_UNCHANGED)
    if m is None:
        return f"{mask}: unreadable mask"
    if m.shape[:2] != bgr.shape[:2]:
        return f"{mask}: mask is {m.shape[1]}x{m.shape[0]} but image is {bgr.shape[1]}x{bgr.shape[0]}"
    rgb = cv2.cvtColor(bgr, cv2.COLOR_BGRA2RGB if bgr.shape[2] == 4 else cv2.COLOR_BGR2RGB)
    return rgb, rule.skin(m)


def _read_uci_block(path: Path, start: int, rows: int):
    """(rgb (n, 3) uint8, skin (n,) bool, offsets (n,) of the parsed rows in the block, bad line
    numbers) of rows [start, start + rows)."""
    import itertools

    with open(path, "r") as f:
        lines = list(itertools.islice(f, start, start + rows))
    values, bad = [], []
    for i, line in enumerate(lines):  # 32768 rows of text per block; parsing is not a pixel hot path
        fields = line.split()
        try:
            b, g, r, label = (int(x) for x in fields)
        except ValueError:
            if fields:
                bad.append(start + i + 1)
            continue
        if not (0 <= b <= 255 and 0 <= g <= 255 and 0 <= r <= 255 and label in (1, 2)):
            bad.append(start + i + 1)
            continue
        values.append((r, g, b, label, i))
    a = np.array(values, dtype=np.int64).reshape(-1, 5)
    return a[:, :3].astype(np.uint8), a[:, 3] == 1, a[:, 4], bad


def _uci_test_rows(seed: int, start: int, rows: int, fraction: float) -> np.ndarray:
    """Seeded held-out flags of UCI rows [start, start + rows) (independent of the block size)."""
    out = np.empty(rows, dtype=bool)
    for b in range(start // UCI_BLOCK_ROWS, (start + rows - 1) // UCI_BLOCK_ROWS + 1):
        flags = np.random.default_rng([seed, b]).random(UCI_BLOCK_ROWS) < fraction
        lo, hi = max(start, b * UCI_BLOCK_ROWS), min(start + rows, (b + 1) * UCI_BLOCK_ROWS)
        out[lo - start:hi - start] = flags[lo - b * UCI_BLOCK_ROWS:hi - b * UCI_BLOCK_ROWS]
    return out
