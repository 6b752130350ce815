"""``handtrack info``: what a session holds."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import click

from ..errors import HandtrackError
from ..io.session import Session, session_stats
from ..io.truth import read_ground_truth
from ._common import emit_json, progress


@click.command("info")
@click.argument("session", type=click.Path(path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="Machine-readable output.")
def info_command(session, as_json):
    """Frame count, size, fps, intrinsics, depth statistics and bad frames of SESSION."""
    s = Session(session)
    stats = session_stats(s, progress=lambda it, total: progress(it, total=total, desc="reading"))
    k = s.intrinsics
    if as_json:
        emit_json({
            "session": str(s.path), "device": s.info.device, "frame_count": len(s),
            "width": s.info.width, "height": s.info.height, "fps": s.info.fps,
            "intrinsics": k.to_dict(), "streams": list(s.info.streams),
            "has_ground_truth": s.ground_truth_path.exists(),
            "frames_beyond_frame_count": dict(s.beyond),
            **dataclasses.asdict(stats),
        })
        return
    fmt = lambda v, unit="": "n/a" if v is None else f"{v:.0f}{unit}"  # noqa: E731
    click.echo(f"session      {s.path}")
    click.echo(f"device       {s.info.device}")
    click.echo(f"frames       {len(s)} ({stats.good_frames} good, {len(stats.bad_frames)} bad)")
    click.echo(f"size         {s.info.width}x{s.info.height} at {s.info.fps:g} fps")
    click.echo(f"streams      {' + '.join(s.info.streams)}" + (" (depth only: no colour)" if s.depth_only else ""))
    click.echo(f"intrinsics   fx={k.fx:g} fy={k.fy:g} cx={k.cx:g} cy={k.cy:g}")
    click.echo(f"depth        min {fmt(stats.depth_min_mm, ' mm')}, median {fmt(stats.depth_median_mm, ' mm')}, "
               f"max {fmt(stats.depth_max_mm, ' mm')}, "
               f"missing {'n/a' if stats.missing_percent is None else f'{stats.missing_percent:.1f}%'}")
    click.echo(f"ground truth {_truth_state(s.ground_truth_path)}")
    for bad in stats.bad_frames:
        click.echo(f"bad frame    {bad['index']:6d}  {bad['file']}: {bad['reason']}")
    for stream, count in s.beyond.items():
        if count:
            click.echo(f"ignored      {count} file(s) in {stream}/ beyond frame_count {len(s)} (not part of the session)")


def _truth_state(path: Path) -> str:
    """'no', 'yes (N frames)' or 'yes, but unreadable: ...' for a session's ground_truth.h5."""
    if not path.exists():
        return "no"
    try:
        return f"yes ({len(read_ground_truth(path).frame_index)} frames)"
    except HandtrackError as e:
        return f"yes, but unreadable: {e.message}"


COMMANDS = [info_command]
