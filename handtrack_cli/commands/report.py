"""``handtrack report``: one self-contained HTML page about a tracking run."""

from __future__ import annotations

import logging
from pathlib import Path

import click

from ..analysis.report import FILMSTRIP_FRAMES, WORST_FRAMES, FramePictures, build_report, frame_pictures
from ..errors import HandtrackError, RenderError, SessionError
from ..io.poses import Poses, read_poses, recorded_session
from ..io.session import Session
from ..io.truth import read_ground_truth
from ._common import echo, guard_output
from .evaluate import evaluate_files

log = logging.getLogger("handtrack")


def find_session(poses: Poses, poses_path: Path, session: Path | None) -> Path | None:
    """The session of a run: ``--session``, else the one recorded in poses.h5 if it still exists.

    The recorded ``session`` attribute is tried as given and relative to the
    poses file's folder; a recorded session that no longer exists is not an
    error (the report is drawn without pictures and errors).
    """
    return session if session is not None else recorded_session(poses.attrs, poses_path)


def find_ground_truth(poses: Poses, poses_path: Path, session: Path | None) -> Path | None:
    """The ground truth of a run: the ``ground_truth.h5`` of its session (:func:`find_session`), if any."""
    found = find_session(poses, poses_path, session)
    if found is None:
        return None
    path = Session(found).ground_truth_path if session is not None else found / "ground_truth.h5"
    return path if path.is_file() else None


def open_session(session_path: Path | None) -> tuple[Session | None, str]:
    """The run's session, or None and a one-line note saying why there is none (not found, unreadable)."""
    if session_path is None:
        return None, ("No session to draw the frames from: the one recorded in the run was not found "
                      "(give it with --session).")
    try:
        return Session(session_path), ""
    except SessionError as e:
        return None, f"The session's frames cannot be read ({e})."


def run_pictures(poses: Poses, poses_path: Path, session: Session | None, note: str, truth, filmstrip: int,
                 worst: int, backend: str | None) -> FramePictures:
    """The report's frame pictures over ``session`` (:func:`open_session`), or a one-line note saying why
    there are none (``note`` when there is no session, no OpenGL: the rest of the report is written all the
    same)."""
    from ..analysis.overlay import run_config, run_skin_model

    if filmstrip <= 0 and worst <= 0:
        return FramePictures(note="Pictures turned off (--filmstrip 0 --worst 0).")
    if session is None:
        return FramePictures(note=note)
    cfg = run_config(poses, poses_path).override({"render.backend": backend})
    try:
        return frame_pictures(poses, session, cfg, run_skin_model(poses, cfg, poses_path), truth, filmstrip, worst)
    except RenderError as e:
        log.warning("no pictures in the report: %s", e)
        return FramePictures(note=f"The frames could not be drawn ({e}).")


@click.command("report")
@click.argument("poses_path", metavar="POSES.h5", type=click.Path(path_type=Path))
@click.option("--session", type=click.Path(path_type=Path),
              help="Session of the run: its frames for the pictures, its ground_truth.h5 for the errors "
                   "(default: the one recorded in POSES.h5).")
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="HTML file to write.")
@click.option("--filmstrip", type=click.IntRange(min=0), default=FILMSTRIP_FRAMES, show_default=True,
              help="Evenly spaced frames shown with the model over the image (0: none).")
@click.option("--worst", type=click.IntRange(min=0), default=WORST_FRAMES, show_default=True,
              help="Frames with the largest error shown beside their ground truth (0: none).")
@click.option("--gl", "backend", type=click.Choice(["osmesa", "egl"]), default=None,
              help="OpenGL platform of the pictures (default: the run's render.backend).")
@click.option("--screenshot", type=click.Path(dir_okay=False, path_type=Path),
              help="Also write a PNG of the page's top as headless Chromium shows it in a 1280-pixel-wide window.")
def report_command(poses_path, session, output, filmstrip, worst, backend, screenshot):
    """One self-contained HTML page (pictures and plots embedded) about a tracking run.

    A summary table; a filmstrip of frames with the model and keypoints over
    the image; with ground truth, the worst frames beside their ground truth,
    the error per frame and per keypoint and the success curve; the score and
    status, the keypoint trajectories and the time per frame per stage; the
    configuration, hand model and skin model folded away.
    """
    if not output.parent.is_dir():
        raise HandtrackError("no such directory for the report", output.parent)
    if screenshot is not None and not screenshot.parent.is_dir():
        raise HandtrackError("no such directory for the screenshot", screenshot.parent)
    poses = read_poses(poses_path)
    session_path = find_session(poses, poses_path, session)
    guard_output(output, "html", poses_path, session_path)
    if screenshot is not None:
        guard_output(screenshot, "png", poses_path, session_path, output)
    truth_path = find_ground_truth(poses, poses_path, session)
    evaluation = truth = None
    if truth_path is not None:
        truth = read_ground_truth(truth_path)
        evaluation = evaluate_files(poses, truth)
    opened, note = open_session(session_path)
    if opened is None and (filmstrip > 0 or worst > 0):
        log.warning("%s: no pictures in the report: %s", poses_path, note)
    pictures = run_pictures(poses, poses_path, opened, note, truth, filmstrip, worst, backend)
    page = build_report(poses, "handtrack report", evaluation, None if truth_path is None else str(truth_path),
                        truth, pictures, subtitle=str(poses_path),
                        session_path=None if session_path is None else str(session_path),
                        intrinsics=None if opened is None else opened.intrinsics)
    tmp = output.with_name(output.name + ".tmp")
    try:
        tmp.write_text(page, encoding="utf-8")
        tmp.replace(output)
    except OSError as e:  # a full disk: no half page left behind, the report there before (if any) kept
        tmp.unlink(missing_ok=True)
        raise HandtrackError(f"cannot write the report ({e.strerror or e})", output) from None
    echo(f"wrote {output} ({len(page) / 1e3:.0f} kB; ground truth: {truth_path or 'none'})")
    if screenshot is not None:
        from ..analysis.browser import screenshot as take_screenshot

        take_screenshot(output, screenshot)
        echo(f"wrote {screenshot}")


COMMANDS = [report_command]
