"""Any two folders of images and masks: ``pairs:IMAGES_DIR,MASKS_DIR``, masks paired by file stem."""

from __future__ import annotations

from pathlib import Path

from .base import (
    Dataset,
    MaskRule,
    SkinDataError,
    images_by_stem,
    images_in,
    pair_by_stem,
)

NAME = "pairs"
MASK_SUFFIXES = ("", "_s", "_mask", "-mask", "_skin", "_gt")


def open_pairs(rest: str, skin_value: int | None, invert: bool) -> Dataset:
    """The pairs of ``IMAGES_DIR,MASKS_DIR``; ``skin_value`` the grey level of skin (default 255)."""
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
    pairs = pair_by_stem(images_in(images), images_by_stem(masks), MASK_SUFFIXES)
    if not pairs:
        raise SkinDataError("no images found", images)
    return Dataset("pairs", images, pairs, MaskRule(kind, value, invert))


