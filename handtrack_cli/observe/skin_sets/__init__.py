"""Skin data set layouts, one module each, registered in :data:`LAYOUTS` (trimesh's ``exchange/`` idea).

A layout module has ``NAME``, ``detect(path) -> bool`` and ``open_layout(path,
invert) -> Dataset``; :func:`open_dataset` reads ``FORMAT:PATH`` or detects
the layout of a bare ``PATH`` (facts.md, "Skin data sets: how they are laid out").
"""

from __future__ import annotations

from pathlib import Path

from . import fsd, hgr, ibtd, pairs, pratheepan, uci
from .base import UCI_BLOCK_ROWS, Dataset, MaskRule, SkinDataError

#: Layouts in the order :func:`detect_format` tries them.
LAYOUTS = {m.NAME: m for m in (uci, fsd, hgr, pratheepan, ibtd)}
#: Every FORMAT a spec may name.
FORMATS = (*LAYOUTS, pairs.NAME)


def detect_format(path: Path) -> str:
    """The layout of a bare data set PATH, or :class:`SkinDataError`."""
    if path.is_file():
        if uci.detect(path):
            return uci.NAME
        raise SkinDataError("not a UCI skin text file (B G R label rows); name the format as FORMAT:PATH", path)
    if not path.is_dir():
        raise SkinDataError("no such data set", path)
    for name, layout in LAYOUTS.items():
        if layout.detect(path):
            return name
    raise SkinDataError(f"cannot tell the data set's layout ({', '.join(LAYOUTS)}); "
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
        fmt, path = fmt.lower(), Path(rest)
    else:
        fmt, path = None, Path(spec)
    if fmt == pairs.NAME:
        return pairs.open_pairs(rest, skin_value, invert_masks)
    if fmt is None:
        fmt = detect_format(path)
    if not path.exists():
        raise SkinDataError("no such data set", path)
    dataset = LAYOUTS[fmt].open_layout(path, invert_masks)
    if not dataset.is_uci and not dataset.pairs:
        raise SkinDataError(f"no images found ({fmt} layout)", path)
    return dataset


__all__ = ["FORMATS", "LAYOUTS", "UCI_BLOCK_ROWS", "Dataset", "MaskRule", "SkinDataError", "detect_format",
           "open_dataset"]
