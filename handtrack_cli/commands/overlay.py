"""``handtrack render-overlay``: an H.264 MP4 of the tracked model over the recording (thesis 4.1)."""

from __future__ import annotations

from pathlib import Path

import click

from ..analysis.overlay import OverlayOptions, render_overlay
from ..errors import HandtrackError
from ..io.poses import read_poses
from ..io.session import Session
from ._common import echo, guard_output, progress


@click.command("render-overlay")
@click.argument("session_path", metavar="SESSION", type=click.Path(path_type=Path))
@click.argument("poses_path", metavar="POSES.h5", type=click.Path(path_type=Path))
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="MP4 file to write (H.264, plays in browsers).")
@click.option("--start", type=int, default=0, show_default=True, help="First session frame.")
@click.option("--end", type=int, default=None, help="Frame after the last one (default: the session's end).")
@click.option("--all-frames", is_flag=True,
              help="Every session frame of --start..--end, those without a row in POSES.h5 drawn without a model "
                   "(default: only the frames POSES.h5 has a row for).")
@click.option("--fps", type=float, default=None, help="Frame rate of the video (default: the session's).")
@click.option("--keypoints", is_flag=True, help="Draw the 21-keypoint skeleton.")
@click.option("--landmarks", is_flag=True,
              help="Draw the landmark network's 21 landmarks as the tracker stored them (yellow rings).")
@click.option("--swarm", is_flag=True, help="A strip of the last generation's hypotheses (needs track --save-swarm).")
@click.option("--energy", is_flag=True, help="A panel of the per-pixel depth difference min(|D_O - D_R|, tau_M2).")
@click.option("--png", "png_dir", type=click.Path(file_okay=False, path_type=Path),
              help="Also save every frame as DIR/NNNNNN.png.")
@click.option("--gl", "backend", type=click.Choice(["osmesa", "egl"]), default=None,
              help="OpenGL platform (default: the run's render.backend).")
def overlay_command(session_path, poses_path, output, start, end, all_frames, fps, keypoints, landmarks, swarm, energy,
                    png_dir, backend):
    """Video of POSES.h5 over SESSION: the model rendered in the tracked pose over
    the RGB frame (a depth-only session: over its depth image), the skin mask
    over the depth frame, the score, frame number and status. One video frame
    per row of POSES.h5 (--all-frames: per session frame); frames without a
    hand are shown without a model."""
    if not output.parent.is_dir():
        raise HandtrackError("no such directory for the video", output.parent)
    if output.suffix.lower() != ".mp4":
        raise HandtrackError("the video must be an .mp4 file", output)
    guard_output(output, "mp4", session_path, poses_path)
    if png_dir is not None:
        guard_output(png_dir, None, session_path, poses_path)
    session = Session(session_path)
    poses = read_poses(poses_path)
    options = OverlayOptions(keypoints=keypoints, landmarks=landmarks, swarm=swarm, energy=energy)
    written = render_overlay(session, poses, poses_path, output, start, end, fps, options, png_dir,
                             progress=lambda it, total: progress(it, total=total, desc="overlay"), backend=backend,
                             all_frames=all_frames)
    echo(f"wrote {output} ({written} frames)" + (f" and {png_dir}/" if png_dir else ""))


COMMANDS = [overlay_command]
