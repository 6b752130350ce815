"""io.importers.common."""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from ...errors import FormatError, HandtrackError
from ..session import read_image


def parse_frame_range(text: str | None, count: int) -> range:
    """``A:B`` (zero-based, B exclusive, either may be empty) -> range within [0, count)."""
    if text is None:
        return range(count)
    m = re.fullmatch(r"\s*(\d*)\s*:\s*(\d*)\s*", text)
    if not m:
        raise HandtrackError(f"--frames must be A:B (zero-based, B exclusive), got {text!r}")
    a = int(m.group(1)) if m.group(1) else 0
    b = int(m.group(2)) if m.group(2) else count
    if not 0 <= a < b <= count:
        raise HandtrackError(f"--frames {text} is outside the {count} frames available (0:{count})")
    return range(a, b)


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
