"""Pratheepan: ``{FacePhoto,FamilyPhoto}/<stem>.jpg`` + ``Ground_Truth/GroundT_<part>/<stem>.png``, skin white."""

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

NAME = "pratheepan"
PARTS = ("FacePhoto", "FamilyPhoto")


def detect(path: Path) -> bool:
    return (path / "Ground_Truth").is_dir()


def open_layout(path: Path, invert: bool = False) -> Dataset:
    pairs = []
    for part in PARTS:
        if (path / part).is_dir():
            pairs += pair_by_stem(images_in(path / part), images_by_stem(path / "Ground_Truth" / f"GroundT_{part}"))
    if not (path / "Ground_Truth").is_dir() or not pairs:
        raise SkinDataError("not a Pratheepan layout (want FacePhoto/, FamilyPhoto/ + Ground_Truth/)", path)
    return Dataset(NAME, path, pairs, MaskRule("white", invert=invert))
