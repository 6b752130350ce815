"""Shared test helpers: the contract checker and small real sessions on disk."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
CHECK_FORMATS = REPO.parent / "shared" / "tools" / "check_formats.py"


def check_format(kind: str, path) -> None:
    """Assert that ``../shared/tools/check_formats.py KIND PATH`` accepts the file."""
    r = subprocess.run([sys.executable, str(CHECK_FORMATS), kind, str(path)], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.strip() == "ok", f"check_formats {kind} {path}:\n{r.stdout}{r.stderr}"


def write_session(path: Path, frames: int = 3, width: int = 64, height: int = 48, seed: int = 0):
    """A small valid session with random rgb and depth in 400..900 mm (0 holes). Returns the path."""
    from handtrack_cli.camera import Intrinsics
    from handtrack_cli.io import SessionWriter

    rng = np.random.default_rng(seed)
    k = Intrinsics(fx=width * 0.9, fy=width * 0.9, cx=(width - 1) / 2, cy=(height - 1) / 2)
    with SessionWriter(path, width, height, k, fps=30.0, device="test") as w:
        for _ in range(frames):
            rgb = rng.integers(0, 256, (height, width, 3), dtype=np.uint8)
            depth = rng.integers(400, 900, (height, width)).astype(np.uint16)
            depth[rng.random((height, width)) < 0.1] = 0
            w.write(rgb, depth)
    return path


@pytest.fixture
def small_session(tmp_path):
    return write_session(tmp_path / "session")
