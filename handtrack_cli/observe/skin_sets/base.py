"""What every skin data set layout shares: the data set record, mask rules, image/mask pairing."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ...errors import HandtrackError
from ...io.session import IMAGE_SUFFIXES, read_image


class SkinDataError(HandtrackError):
    """A skin data set that cannot be used (unknown layout, no skin pixels at all)."""


# --------------------------------------------------------------------------------------------
# Training data sets (facts.md, "Skin data sets: how they are laid out")
# --------------------------------------------------------------------------------------------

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


def images_in(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)


def images_by_stem(folder: Path) -> dict[str, Path]:
    return {p.stem: p for p in images_in(folder)} if folder.is_dir() else {}


def pair_by_stem(images: list[Path], masks: dict[str, Path], suffixes=("",)) -> list[tuple[Path, Path | None]]:
    out = []
    for img in images:
        out.append((img, next((masks[img.stem + s] for s in suffixes if img.stem + s in masks), None)))
    return out


def detect_polarity(pairs: list, default: str) -> str:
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




# --------------------------------------------------------------------------------------------
# Streaming over images: per-chunk work that runs in worker processes
# --------------------------------------------------------------------------------------------

def load_pair(image: Path, mask: Path | None, rule: MaskRule):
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


def read_uci_block(path: Path, start: int, rows: int):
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


def uci_test_rows(seed: int, start: int, rows: int, fraction: float) -> np.ndarray:
    """Seeded held-out flags of UCI rows [start, start + rows) (independent of the block size)."""
    out = np.empty(rows, dtype=bool)
    for b in range(start // UCI_BLOCK_ROWS, (start + rows - 1) // UCI_BLOCK_ROWS + 1):
        flags = np.random.default_rng([seed, b]).random(UCI_BLOCK_ROWS) < fraction
        lo, hi = max(start, b * UCI_BLOCK_ROWS), min(start + rows, (b + 1) * UCI_BLOCK_ROWS)
        out[lo - start:hi - start] = flags[lo - b * UCI_BLOCK_ROWS:hi - b * UCI_BLOCK_ROWS]
    return out
