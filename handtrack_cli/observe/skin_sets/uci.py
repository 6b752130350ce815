"""UCI Skin Segmentation (Bhatt & Dhall): ``Skin_NonSkin.txt``, rows of B G R label (1 skin, 2 non-skin)."""

from __future__ import annotations

from pathlib import Path

from .base import Dataset, SkinDataError

NAME = "uci"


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


def detect(path: Path) -> bool:
    """A UCI text file, or a folder holding ``Skin_NonSkin.txt``."""
    return (path.is_file() and _looks_like_uci(path)) or (path / "Skin_NonSkin.txt").is_file()


def open_layout(path: Path, invert: bool = False) -> Dataset:
    """The UCI rows of ``path`` (the text file or its folder); ``invert`` does not apply (labels)."""
    file = path / "Skin_NonSkin.txt" if path.is_dir() else path
    if not file.is_file():
        raise SkinDataError("no Skin_NonSkin.txt in this folder", path)
    rows = _count_lines(file)
    if rows == 0:
        raise SkinDataError("empty UCI skin file", file)
    return Dataset(NAME, file, uci_rows=rows)
