"""``handtrack report``: one self-contained HTML page about a tracking run."""

from __future__ import annotations

from pathlib import Path

import click

from ..analysis.report import build_report
from ..errors import HandtrackError
from ..io.poses import Poses, read_poses
from ..io.session import Session
from ..io.truth import read_ground_truth
from ._common import echo
from .evaluate import evaluate_files


def find_ground_truth(poses: Poses, poses_path: Path, session: Path | None) -> Path | None:
    """The ground truth of a run: ``--session``'s, else that of the session recorded in poses.h5, if any.

    The recorded ``session`` attribute is tried as given and relative to the
    poses file's folder; a recorded session that no longer exists is not an
    error (the report is drawn without errors).
    """
    if session is not None:
        path = Session(session).ground_truth_path
        return path if path.exists() else None
    recorded = str(poses.attrs.get("session", "") or "")
    if not recorded:
        return None
    for base in (Path(recorded), poses_path.parent / recorded):
        if (base / "ground_truth.h5").is_file():
            return base / "ground_truth.h5"
    return None


@click.command("report")
@click.argument("poses_path", metavar="POSES.h5", type=click.Path(path_type=Path))
@click.option("--session", type=click.Path(path_type=Path),
              help="Session whose ground_truth.h5 to compare with (default: the one recorded in POSES.h5).")
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="HTML file to write.")
def report_command(poses_path, session, output):
    """One self-contained HTML page (plots embedded) about a tracking run.

    Score and status per frame, time per frame per stage and per optimisation
    phase, error per frame and the success curve when ground truth exists, and
    a summary table (frames, fps, mean error, configuration).
    """
    if not output.parent.is_dir():
        raise HandtrackError("no such directory for the report", output.parent)
    poses = read_poses(poses_path)
    truth_path = find_ground_truth(poses, poses_path, session)
    evaluation = None
    if truth_path is not None:
        evaluation = evaluate_files(poses, read_ground_truth(truth_path))
    page = build_report(poses, f"handtrack report: {poses_path}", evaluation,
                        None if truth_path is None else str(truth_path))
    tmp = output.with_name(output.name + ".tmp")
    tmp.write_text(page, encoding="utf-8")
    tmp.replace(output)
    echo(f"wrote {output} ({len(page) / 1e3:.0f} kB; ground truth: {truth_path or 'none'})")


COMMANDS = [report_command]
