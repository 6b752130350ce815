"""io.importers.common."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from ...errors import FormatError
from ..session import read_image


def _read_image(path: Path) -> np.ndarray:
    """:func:`session.read_image`, with a one-line error naming the file when it fails."""
    img = read_image(path)
    if img is None:
        raise FormatError("missing" if not Path(path).exists() else "not a readable image", path)
    return img


@dataclass
class ImportResult:
    path: Path
    frames: int
    ground_truth: bool


Progress = Callable[..., Iterable]


def _plain(iterable, total=None, desc=None):
    return iterable
