"""IBTD (Zhu et al. 2004): ``NNNN.jpg`` + ``Mask/NNNN.bmp``; non-skin is pure white, skin any other colour."""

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

NAME = "ibtd"


def detect(path: Path) -> bool:
    return (path / "Mask").is_dir()


def open_layout(path: Path, invert: bool = False) -> Dataset:
    if not (path / "Mask").is_dir():
        raise SkinDataError("not an IBTD layout (want NNNN.jpg + Mask/NNNN.bmp)", path)
    pairs = pair_by_stem(images_in(path), images_by_stem(path / "Mask"))
    return Dataset(NAME, path, pairs, MaskRule("not_white", invert=invert))
