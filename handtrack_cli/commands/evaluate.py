"""``handtrack evaluate``: accuracy of a tracking result against ground truth."""

from __future__ import annotations

import logging
from pathlib import Path

import click

from ..analysis.evaluate import STILL_MM, Evaluation, evaluate, plot_success_curve
from ..errors import FormatError, HandtrackError
from ..io.poses import Poses, read_poses, recorded_session, same_session
from ..io.session import Session
from ..io.truth import GroundTruth, read_ground_truth
from ._common import echo, emit_json, guard_output

log = logging.getLogger("handtrack")


def resolve_ground_truth(path: Path) -> Path:
    """``ground_truth.h5`` itself, or a session directory's ``SESSION/ground_truth.h5``."""
    path = Path(path)
    if path.is_dir():
        session = Session(path)
        if not session.ground_truth_path.exists():
            raise FormatError("session has no ground_truth.h5", path)
        return session.ground_truth_path
    return path


def evaluate_files(poses: Poses, truth: GroundTruth, still_mm: float = STILL_MM) -> Evaluation:
    """:func:`handtrack_cli.evaluate.evaluate` on the contents of poses.h5 and ground_truth.h5."""
    return evaluate(poses.frame_index, poses.keypoints, poses.status, truth.frame_index, truth.keypoints,
                    poses.timing, still_mm=still_mm)


def _mm(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.1f} mm"


def _print(ev: Evaluation, poses_path: Path, truth_path: Path) -> None:
    statuses = ", ".join(f"{n} {name}" for name, n in ev.status.items())
    echo(f"poses         {poses_path} ({ev.rows} rows: {statuses or 'none'})")
    echo(f"ground truth  {truth_path} ({ev.truth_rows} frames)")
    echo(f"matched       {ev.matched} frames: {ev.tracked} tracked or re-initialised, {ev.not_tracked} not tracked; "
         f"{ev.frames_without_truth} rows without ground truth; {ev.evaluated} evaluated")
    echo(f"error         mean {_mm(ev.mean_mm)}, median {_mm(ev.median_mm)}")
    echo(f"fingertips    mean {_mm(ev.fingertip_mean_mm)}, median {_mm(ev.fingertip_median_mm)}")
    marks = [t for t in (10.0, 20.0, 40.0, 80.0) if t in ev.thresholds_mm]
    within = ", ".join(f"{ev.success[ev.thresholds_mm.index(t)] * 100:.0f}% <= {t:g} mm" for t in marks)
    echo(f"success       max keypoint error: {within} (area {ev.success_area:.3f})")
    jit = "n/a (no still ground truth)" if ev.jitter_mm is None else f"{ev.jitter_mm:.2f} mm"
    echo(f"jitter        {jit} over {ev.still_pairs} consecutive frame pairs with ground truth moving "
         f"< {ev.still_mm:g} mm")
    echo(f"speed         {'n/a' if ev.fps is None else f'{ev.fps:.3g} fps'} (from the timings)")
    echo("per joint     mean / median (mm)")
    for name, mean in ev.per_joint_mean_mm.items():
        med = ev.per_joint_median_mm[name]
        echo(f"  {name:12s} {'n/a' if mean is None else f'{mean:6.1f}'} / {'n/a' if med is None else f'{med:6.1f}'}")


@click.command("evaluate")
@click.argument("poses_path", metavar="POSES.h5", type=click.Path(path_type=Path))
@click.argument("truth", metavar="SESSION|GROUND_TRUTH.h5", type=click.Path(path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="Machine-readable output.")
@click.option("--plot", "plot_path", type=click.Path(dir_okay=False, path_type=Path),
              help="Write the success curve (frames within 0-80 mm) as a PNG.")
@click.option("--still-mm", type=float, default=STILL_MM, show_default=True,
              help="Ground truth moving less than this between frames counts as still (for jitter).")
def evaluate_command(poses_path, truth, as_json, plot_path, still_mm):
    """Keypoint error of POSES.h5 against ground truth.

    Mean and median error over the 21 keypoints, over the fingertips and per
    joint (mm); the success curve (fraction of frames whose largest keypoint
    error is within 0-80 mm); jitter on frames where the ground truth is
    still; frames tracked and frames per second. Rows are matched by
    frame_index; unknown (NaN) ground truth is skipped; only rows with status
    tracked or re-initialised count for the errors.
    """
    if not still_mm > 0:
        raise HandtrackError(f"--still-mm must be > 0, got {still_mm}")
    if plot_path is not None and not plot_path.parent.is_dir():
        raise HandtrackError("no such directory for --plot", plot_path.parent)
    if plot_path is not None:
        guard_output(plot_path, "png", poses_path, truth)
    poses = read_poses(poses_path)
    truth_path = resolve_ground_truth(truth)
    gt = read_ground_truth(truth_path)
    tracked_from = recorded_session(poses.attrs, poses_path)
    truth_session = truth_path.parent if (truth_path.parent / "session.json").is_file() else None  # (or a file alone)
    if tracked_from is not None and truth_session is not None and not same_session(str(tracked_from),
                                                                                   str(truth_session)):
        log.warning("%s was tracked from the session %s, not %s: its ground truth is another recording's?",
                    poses_path, tracked_from, truth_path.parent)
    ev = evaluate_files(poses, gt, still_mm)
    if len(poses) and ev.matched == 0:
        raise FormatError(f"none of its {ev.truth_rows} frames is among the {ev.rows} frames of {poses_path}",
                          truth_path)
    if plot_path is not None:
        plot_success_curve({poses_path.name: ev}, plot_path)
    if as_json:
        emit_json({"poses": str(poses_path), "ground_truth": str(truth_path), **ev.to_dict(),
                   **({"plot": str(plot_path)} if plot_path else {})})
        return
    _print(ev, poses_path, truth_path)
    if plot_path is not None:
        echo(f"plot          {plot_path}")


COMMANDS = [evaluate_command]
