"""``handtrack import FORMAT SRC OUT``: existing recordings as sessions."""

from __future__ import annotations

from pathlib import Path

import click

from ..errors import HandtrackError
from ..io.importers import IMPORTERS, parse_intrinsics
from ..io.session import Session
from ._common import echo, progress

_src = click.argument("src", type=click.Path(path_type=Path))
_out = click.argument("out", type=click.Path(file_okay=False, path_type=Path))
_frames = click.option("--frames", "frames", default=None, metavar="A:B",
                       help="Zero-based frame range, B exclusive (either side may be empty).")
_overwrite = click.option("--overwrite", is_flag=True, help="Replace a session already in OUT.")


def _importing(importer, out: Path, *args, **kwargs):
    """``importer(*args, **kwargs)`` (writing the session OUT); a failed import keeps the frames it wrote as a
    valid session (a data set of hours must not be lost for one bad file at its end), and its one-line error
    says so, so the partial session is not taken for the whole recording."""
    meta = Path(out) / "session.json"
    before = meta.read_bytes() if meta.is_file() else None
    try:
        return importer(*args, **kwargs)
    except HandtrackError as e:
        if not meta.is_file() or meta.read_bytes() == before:
            raise
        try:
            kept = len(Session(out))
        except HandtrackError:
            raise e from None
        raise type(e)(f"{e.message} (import stopped: {out} holds the {kept} frames before it; --overwrite "
                      "imports again)", e.path) from None


@click.group("import")
def import_group():
    """Convert an existing recording into a session (formats.md 1)."""


@import_group.command("nyu")
@_src
@_out
@click.option("--kinect", type=int, default=1, show_default=True, help="NYU camera 1 (front), 2 or 3 (sides).")
@_frames
@_overwrite
def import_nyu_command(src, out, kinect, frames, overwrite):
    """The NYU Hand Pose Dataset: SRC is its train/ or test/ folder.

    Reads depth_K_NNNNNNN.png (mm as (G << 8) | B), rgb_K_NNNNNNN.png and
    joint_data.mat; writes the session with NYU's camera (fx 588.04,
    fy 587.08, cx 320, cy 240) and ground_truth.h5 with the 20 NYU joints
    that are keypoints of ours (wrist NaN; docs/nyu-mapping.md).
    """
    result = _importing(IMPORTERS["nyu"], out, src, out, kinect=kinect, frames=frames, overwrite=overwrite,
                        progress=lambda it, total, desc: progress(it, total=total, desc=desc))
    echo(f"wrote {result.path}: {result.frames} frames with ground truth")


@import_group.command("images")
@_src
@_out
@click.option("--intrinsics", required=True, metavar="FX,FY,CX,CY",
              help="Pinhole intrinsics of the colour grid, pixels.")
@click.option("--depth-scale", type=float, default=1000.0, show_default=True,
              help="Depth units per metre (1000: depth images in mm; 5000: TUM RGB-D).")
@click.option("--rgb-dir", default="rgb", show_default=True, help="Colour image folder, relative to SRC.")
@click.option("--depth-dir", default="depth", show_default=True,
              help="16-bit depth image folder (registered to colour), relative to SRC.")
@click.option("--fps", type=float, default=30.0, show_default=True, help="Frame rate of the recording.")
@_frames
@_overwrite
def import_images_command(src, out, intrinsics, depth_scale, rgb_dir, depth_dir, fps, frames, overwrite):
    """A folder of colour images and one of 16-bit depth images.

    Images pair by file name (stem) when both folders use the same names,
    else by natural sort order.
    """
    result = _importing(IMPORTERS["images"], out, src, out, parse_intrinsics(intrinsics), depth_scale=depth_scale,
                        rgb_dir=rgb_dir, depth_dir=depth_dir, fps=fps, frames=frames, overwrite=overwrite,
                        progress=lambda it, total, desc: progress(it, total=total, desc=desc))
    echo(f"wrote {result.path}: {result.frames} frames")


@import_group.command("uvd")
@click.argument("depth_dir", type=click.Path(path_type=Path))
@click.argument("labels", type=click.Path(dir_okay=False, path_type=Path))
@_out
@click.option("--layout", required=True, metavar="NAME",
              help="Joint order of LABELS: msra (= cvar), icvl or nyu14 (docs/uvd-layouts.md).")
@click.option("--intrinsics", required=True, metavar="FX,FY,CX,CY", help="Pinhole intrinsics of the depth camera.")
@click.option("--depth-scale", type=float, default=1000.0, show_default=True,
              help="Depth units per metre of the images (1000: mm; 8000: 0.125 mm, e.g. RealSense SR305).")
@click.option("--label-scale", type=float, default=None,
              help="Units per metre of the labels' d column (default: the depth scale).")
@click.option("--background", type=int, default=None,
              help="Depth value meaning 'no measurement' besides 0 (ICVL and MSRA write 32001).")
@click.option("--fps", type=float, default=30.0, show_default=True, help="Frame rate of the recording.")
@_frames
@_overwrite
def import_uvd_command(depth_dir, labels, out, layout, intrinsics, depth_scale, label_scale, background, fps,
                       frames, overwrite):
    """A folder of 16-bit depth images plus a labels file of per-frame joint u v d: a depth-only session.

    LABELS holds one line per frame: 3 J numbers (u, v in pixels, d in depth
    units) in the --layout's joint order, optionally after the image's file
    name (else images pair with lines in natural name order). The joints
    that are keypoints of ours go into ground_truth.h5.
    """
    result = _importing(IMPORTERS["uvd"], out, depth_dir, labels, out, layout, parse_intrinsics(intrinsics),
                        depth_scale=depth_scale, label_scale=label_scale, background=background, fps=fps,
                        frames=frames, overwrite=overwrite,
                        progress=lambda it, total, desc: progress(it, total=total, desc=desc))
    echo(f"wrote {result.path}: {result.frames} depth-only frames with ground truth")


COMMANDS = [import_group]
