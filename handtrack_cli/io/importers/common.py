"""io.importers.common."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from ...errors import FormatError
from ..session import read_image
from ..truth import write_ground_truth


def _read_image(path: Path) -> np.ndarray:
    """:func:`session.read_image`, with a one-line error naming the file when it fails."""
    img = read_image(path)
    if img is None:
        raise FormatError("missing" if not Path(path).exists() else "not a readable image", path)
    return img


def close_with_truth(writer, out: Path, keypoints: np.ndarray, source: Callable[[int], str]) -> int:
    """Close the session ``writer`` and write ``out``/ground_truth.h5 for the n frames it holds
    (``keypoints`` (N, 21, 3) metres, the first n kept; ``source(n)`` describes them); returns n. Called
    in a ``finally``: an import stopped half-way keeps the ground truth of the frames it wrote."""
    writer.close()
    n = writer.info.frame_count
    if n:
        write_ground_truth(out / "ground_truth.h5", np.arange(n), keypoints[:n], source=source(n))
    return n


@dataclass
class ImportResult:
    path: Path
    frames: int
    ground_truth: bool


Progress = Callable[..., Iterable]


def _plain(iterable, total=None, desc=None):
    return iterable
