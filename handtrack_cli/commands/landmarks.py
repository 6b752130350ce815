"""``handtrack landmarks``: get and check the hand landmark network's model files."""

from __future__ import annotations

from pathlib import Path

import click

from ..landmarks import MODEL_FILES, fetch_models, missing_models, model_dir
from ..landmarks.models import HOW_TO_FETCH, WHEEL_REQUIREMENT, ModelFileError
from ._common import echo, emit_json


@click.group("landmarks")
def landmarks_group():
    """The hand landmark network's model files (MediaPipe's, run with LiteRT; fetched once at setup)."""


_dir_option = click.option("--dir", "directory", type=click.Path(file_okay=False, path_type=Path),
                           help="Model directory (default: $HANDTRACK_MODEL_DIR, else ~/.cache/handtrack/models).")


@landmarks_group.command("fetch")
@_dir_option
@click.option("--wheel", type=click.Path(dir_okay=False, path_type=Path),
              help=f"Extract from this already downloaded {WHEEL_REQUIREMENT} wheel instead of downloading it.")
def fetch_command(directory, wheel):
    """Download the pinned mediapipe wheel with pip (no dependencies), extract the model files, check them.

    Nothing is downloaded when every file is already there with its pinned SHA-256.
    """
    for path in fetch_models(directory, wheel):
        echo(f"ok {path}")


@landmarks_group.command("check")
@_dir_option
@click.option("--json", "as_json", is_flag=True, help="Machine-readable output.")
def check_command(directory, as_json):
    """Check that every model file is present with its pinned SHA-256 (exit 2 if not)."""
    missing = missing_models(directory)
    where = model_dir(directory)
    if as_json:
        emit_json({"directory": str(where), "files": [m.name for m in MODEL_FILES],
                   "missing_or_corrupt": [m.name for m in missing]})
    if missing:
        raise ModelFileError(f"{', '.join(m.name for m in missing)} missing or corrupt; {HOW_TO_FETCH}", where)
    if not as_json:
        echo(f"ok {where}: {', '.join(m.name for m in MODEL_FILES)}")


COMMANDS = [landmarks_group]
