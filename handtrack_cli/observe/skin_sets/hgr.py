"""HGR: ``original_images/<stem>.jpg`` + ``skin_masks/<stem>.bmp``, hand black on white."""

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

NAME = "hgr"


def detect(path: Path) -> bool:
    return (path / "original_images").is_dir() and (path / "skin_masks").is_dir()


def open_layout(path: Path, invert: bool = False) -> Dataset:
    if not (path / "original_images").is_dir():
        raise SkinDataError("not an HGR layout (want original_images/ + skin_masks/)", path)
    pairs = pair_by_stem(images_in(path / "original_images"), images_by_stem(path / "skin_masks"))
    return Dataset(NAME, path, pairs, MaskRule("black", invert=invert))
