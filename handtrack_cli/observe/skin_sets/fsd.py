"""FSD / ECU (Phung et al. 2005): ``origin_images/`` + ``skin_masks/`` (white = skin) or
``Original/`` + ``Skin/<stem>_s.*`` (black = skin in that copy); the polarity is detected."""

from __future__ import annotations

from pathlib import Path

from .base import (
    Dataset,
    MaskRule,
    SkinDataError,
    detect_polarity,
    images_by_stem,
    images_in,
    pair_by_stem,
)

NAME = "fsd"


def detect(path: Path) -> bool:
    return ((path / "origin_images").is_dir() and (path / "skin_masks").is_dir()) or \
        ((path / "Original").is_dir() and (path / "Skin").is_dir())


def open_layout(path: Path, invert: bool = False) -> Dataset:
    if (path / "origin_images").is_dir():
        pairs = pair_by_stem(images_in(path / "origin_images"), images_by_stem(path / "skin_masks"))
        default = "white"
    elif (path / "Original").is_dir():
        pairs = pair_by_stem(images_in(path / "Original"), images_by_stem(path / "Skin"), ("_s", ""))
        default = "black"
    else:
        raise SkinDataError("not an FSD layout (want origin_images/ + skin_masks/ or Original/ + Skin/)", path)
    return Dataset(NAME, path, pairs, MaskRule(detect_polarity(pairs, default), invert=invert))
