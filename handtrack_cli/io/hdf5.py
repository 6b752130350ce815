"""io.hdf5."""

from __future__ import annotations

from pathlib import Path

import h5py

from ..errors import FormatError


def _str(value) -> str:
    return value.decode() if isinstance(value, bytes) else str(value)


def _open_h5(path: Path) -> h5py.File:
    if not path.exists():
        raise FormatError("no such file", path)
    try:
        return h5py.File(path, "r", locking=False)
    except OSError as e:
        raise FormatError(f"not a readable HDF5 file ({e.__class__.__name__}: {str(e).split(';')[0]})",
                          path) from None


def _check_names(f: h5py.File, path: Path, key: str, want: tuple[str, ...]) -> None:
    if key in f.attrs and [_str(v) for v in f.attrs[key]] != list(want):
        raise FormatError(f"attribute {key} differs from the contract's order", path)
