"""What the HDF5 files of the contract share: opening with a one-line error, the header, name tables."""

from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import h5py
import numpy as np

from ..errors import FormatError


def _str(value) -> str:
    return value.decode() if isinstance(value, bytes) else str(value)


@contextmanager
def _open_h5(path: Path) -> Iterator[h5py.File]:
    """The file at ``path`` open for reading, as a context; HDF5's own errors while it is read (a corrupt
    object header: KeyError, a broken chunk: OSError) become one-line :class:`FormatError` s naming it."""
    if not path.exists():
        raise FormatError("no such file", path)
    if path.is_dir():
        raise FormatError("is a folder, not an HDF5 file", path)
    try:
        f = h5py.File(path, "r", locking=False)
    except OSError as e:
        raise FormatError(f"not a readable HDF5 file ({e.__class__.__name__}: {_first_line(e)})", path) from None
    try:
        with f:
            yield f
    except (KeyError, OSError, RuntimeError) as e:
        raise FormatError(f"unreadable HDF5 data ({e.__class__.__name__}: {_first_line(e)})", path) from None


def _first_line(e: BaseException) -> str:
    """h5py's message without its HDF5 error stack (it may span lines)."""
    return " ".join(str(e).strip("'\"").split(";")[0].split())


def first_out_of_order(frame_index: np.ndarray) -> int | None:
    """The first row of ``frame_index`` (N,) that does not come after the row before it (a frame twice, or
    out of order), or None when it increases strictly."""
    steps = np.diff(np.asarray(frame_index))
    return int(np.flatnonzero(steps <= 0)[0]) + 1 if (steps <= 0).any() else None


def _check_names(f: h5py.File, path: Path, key: str, want: tuple[str, ...]) -> None:
    if key in f.attrs and [_str(v) for v in f.attrs[key]] != list(want):
        raise FormatError(f"attribute {key} differs from the contract's order", path)


def _check_header(f: h5py.File, fmt: str, path: Path, version: int = 1) -> None:
    """The file attributes ``format`` and ``version`` must be the contract's (docs/formats.md 2, 3)."""
    if _str(f.attrs.get("format", "")) != fmt:
        raise FormatError(f"attribute format is {f.attrs.get('format')!r}, want {fmt!r}", path)
    found = f.attrs.get("version")
    if not isinstance(found, (int, np.integer)) or isinstance(found, bool) or int(found) != version:
        shown = found.item() if isinstance(found, np.generic) else found
        raise FormatError(f"unsupported version {shown!r} (want the integer {version})", path)
