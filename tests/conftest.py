"""Shared test helpers: the contract check (ours, and the shared second opinion when present) and
small real sessions on disk."""

from __future__ import annotations

import handtrack_cli  # noqa: F401  (before numpy: it sets numpy's BLAS threads as the CLI runs them)

# isort: split

import contextlib
import io
import logging
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
#: The reference checker beside the clone (CI has it; a bare clone does not): a second opinion only.
CHECK_FORMATS = REPO.parent / "shared" / "tools" / "check_formats.py"
HAVE_SECOND_OPINION = CHECK_FORMATS.exists()
NO_SECOND_OPINION = f"no second opinion: {CHECK_FORMATS} is absent (no ../shared beside the clone)"


def handtrack_check(kind: str, *paths) -> tuple[int, str]:
    """``handtrack check KIND PATHS...`` through the CLI's entry point in this process: (exit code, output)."""
    from handtrack_cli.cli import main

    root = logging.getLogger()
    handlers, level = root.handlers[:], root.level  # main() points logging at the redirected stderr
    out, err = io.StringIO(), io.StringIO()
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = main(["check", kind, *map(str, paths)])
    finally:
        root.handlers[:], root.level = handlers, level
    return code, out.getvalue() + err.getvalue()


def second_opinion(kind: str, path) -> subprocess.CompletedProcess:
    """``../shared/tools/check_formats.py KIND PATH`` (only call when :data:`HAVE_SECOND_OPINION`)."""
    return subprocess.run([sys.executable, str(CHECK_FORMATS), kind, str(path)], capture_output=True, text=True)


def check_format(kind: str, path) -> None:
    """Assert that ``handtrack check KIND PATH`` accepts the file, and the shared checker too where it exists."""
    code, out = handtrack_check(kind, path)
    assert code == 0 and out.strip() == "ok", f"handtrack check {kind} {path}:\n{out}"
    if HAVE_SECOND_OPINION:
        r = second_opinion(kind, path)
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
