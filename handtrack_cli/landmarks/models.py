"""The landmark network's model files: where they live, how they are fetched, how they are checked.

MediaPipe's hand landmark model (``hand_landmark_full.tflite``, Apache 2.0)
ships inside the ``mediapipe`` wheels up to 0.10.21
(0.10.35 and later carry none). handtrack does not depend on ``mediapipe``
(it pulls jax and ``opencv-contrib-python``, whose ``cv2`` would replace
``opencv-python-headless``'s): at setup, :func:`fetch_models` downloads the
one pinned wheel with ``pip download --no-deps`` (the ordinary registry
client, no hub at run time), checks the wheel's SHA-256, extracts the model
file and checks its SHA-256. ``make setup`` runs it (``handtrack landmarks
fetch``).

The directory (:func:`model_dir`): the configured ``landmarks.model_dir``,
else ``$HANDTRACK_MODEL_DIR``, else ``$XDG_CACHE_HOME/handtrack/models``
(``~/.cache/handtrack/models``). A missing or corrupt file is a one-line
:class:`ModelFileError` that says how to get it.
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path

from ..errors import HandtrackError

ENV_VAR = "HANDTRACK_MODEL_DIR"

#: The wheel the files come from: mediapipe 0.10.14, CPython 3.11, manylinux x86_64 (on PyPI).
WHEEL_REQUIREMENT = "mediapipe==0.10.14"
WHEEL_NAME = "mediapipe-0.10.14-cp311-cp311-manylinux_2_17_x86_64.manylinux2014_x86_64.whl"
WHEEL_SHA256 = "a807328339e7356fda0bb14df12fedbf1d33bdf81649c5f8666b0026b1cc30b4"
_PIP_PLATFORM = ("--platform", "manylinux_2_17_x86_64", "--python-version", "3.11", "--implementation", "cp",
                 "--abi", "cp311", "--only-binary=:all:")

HOW_TO_FETCH = "run `make setup` or `handtrack landmarks fetch`"


class ModelFileError(HandtrackError):
    """A landmark model file that is missing, unreadable or not the pinned one."""


@dataclass(frozen=True)
class ModelFile:
    """One model file: its name in the cache, its path inside the wheel, its SHA-256 and size in bytes."""

    name: str
    member: str
    sha256: str
    size: int


HAND_LANDMARK = ModelFile("hand_landmark_full.tflite", "mediapipe/modules/hand_landmark/hand_landmark_full.tflite",
                          "11c272b891e1a99ab034208e23937a8008388cf11ed2a9d776ed3d01d0ba00e3", 5478917)
#: The palm detector of the same wheel (not fetched: the skin blob and the previous pose give the crops;
#: listed so that a palm-detector fallback has its pinned checksum in one place).
PALM_DETECTION = ModelFile("palm_detection_full.tflite",
                           "mediapipe/modules/palm_detection/palm_detection_full.tflite",
                           "1b14e9422c6ad006cde6581a46c8b90dd573c07ab7f3934b5589e7cea3f89a54", 2339846)
#: The files :func:`fetch_models` extracts.
MODEL_FILES = (HAND_LANDMARK,)


def model_dir(configured: str | Path | None = None) -> Path:
    """The model directory: ``configured`` if given, else ``$HANDTRACK_MODEL_DIR``, else the user cache."""
    if configured:
        return Path(configured).expanduser()
    if os.environ.get(ENV_VAR):
        return Path(os.environ[ENV_VAR]).expanduser()
    cache = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(cache) / "handtrack" / "models"


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def model_path(model: ModelFile = HAND_LANDMARK, directory: str | Path | None = None) -> Path:
    """The checked path of ``model`` in ``directory`` (see :func:`model_dir`).

    Raises :class:`ModelFileError` (one line, naming the file and how to get
    it) when the file is missing, unreadable or its SHA-256 is not the pinned one.
    """
    path = model_dir(directory) / model.name
    try:
        digest = _sha256(path)
    except FileNotFoundError:
        raise ModelFileError(f"landmark model missing; {HOW_TO_FETCH}", path) from None
    except OSError as e:
        raise ModelFileError(f"landmark model unreadable ({e.strerror or e}); {HOW_TO_FETCH}", path) from None
    if digest != model.sha256:
        raise ModelFileError(f"landmark model corrupt (SHA-256 {digest[:12]}..., want {model.sha256[:12]}...); "
                             f"delete it and {HOW_TO_FETCH}", path)
    return path


def missing_models(directory: str | Path | None = None) -> list[ModelFile]:
    """The model files that are absent or fail their checksum in ``directory``."""
    out = []
    for m in MODEL_FILES:
        try:
            model_path(m, directory)
        except ModelFileError:
            out.append(m)
    return out


def download_wheel(dest: Path) -> Path:
    """``pip download --no-deps`` the pinned mediapipe wheel into ``dest``; returns its checked path."""
    cmd = [sys.executable, "-m", "pip", "download", "--no-deps", "--quiet", *_PIP_PLATFORM, "-d", str(dest),
           WHEEL_REQUIREMENT]
    r = subprocess.run(cmd, capture_output=True, text=True)
    wheel = dest / WHEEL_NAME
    if r.returncode != 0 or not wheel.exists():
        last = (r.stderr.strip().splitlines() or ["no output"])[-1]
        raise ModelFileError(f"pip download {WHEEL_REQUIREMENT} failed: {last}")
    return wheel


def extract_models(wheel: str | Path, directory: str | Path | None = None) -> list[Path]:
    """Extract :data:`MODEL_FILES` from the mediapipe ``wheel`` into ``directory``, checking every SHA-256.

    Each file is written to a temporary name and renamed, so a partial file is never left under the
    real name.
    """
    wheel = Path(wheel)
    try:
        digest = _sha256(wheel)
    except OSError as e:
        raise ModelFileError(f"cannot read the wheel ({e.strerror or e})", wheel) from None
    if digest != WHEEL_SHA256:
        raise ModelFileError(f"not the pinned {WHEEL_NAME} (SHA-256 {digest[:12]}...)", wheel)
    out_dir = model_dir(directory)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    with zipfile.ZipFile(wheel) as z:
        for m in MODEL_FILES:
            data = z.read(m.member)
            if hashlib.sha256(data).hexdigest() != m.sha256:
                raise ModelFileError(f"{m.member} in the wheel does not have the pinned SHA-256", wheel)
            tmp = out_dir / f".{m.name}.part"
            tmp.write_bytes(data)
            tmp.replace(out_dir / m.name)
            paths.append(out_dir / m.name)
    return paths


def fetch_models(directory: str | Path | None = None, wheel: str | Path | None = None) -> list[Path]:
    """Make sure every model file is in ``directory``: nothing is downloaded when all pass their checksum.

    ``wheel``: an already downloaded mediapipe wheel to extract from (offline); otherwise it is
    fetched with :func:`download_wheel` into a temporary folder that is removed afterwards.
    Returns the paths of the model files.
    """
    if not missing_models(directory):
        return [model_path(m, directory) for m in MODEL_FILES]
    if wheel is not None:
        extract_models(wheel, directory)
    else:
        with tempfile.TemporaryDirectory(prefix="handtrack-wheel-") as tmp:
            extract_models(download_wheel(Path(tmp)), directory)
    return [model_path(m, directory) for m in MODEL_FILES]
