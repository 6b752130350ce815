"""``handtrack track``: session directory -> ``poses.h5``."""

from __future__ import annotations

import shutil
import sys
import tempfile
import time
from pathlib import Path

import click
from tqdm import tqdm

from ..config import BUDGETS, from_dict
from ..errors import ConfigError, HandtrackError, Interrupted
from ..io.frames import select_frames
from ..io.poses import PosesWriter, read_poses
from ..io.session import Session
from ..observe.skin_model import SkinModel
from ..track.tracker import STAGES, Tracker, plan_resume, track_session
from ._common import build_config, config_option, echo, guard_output, hand_options, hand_overrides, progress, search_options


@click.command("track")
@click.argument("session", type=click.Path(path_type=Path))
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path),
              help="poses.h5 to write (default: stdout when it is not a terminal, else ./poses.h5).")
@click.option("--start", type=int, default=0, show_default=True, help="First frame.")
@click.option("--end", type=int, default=None, help="Stop before this frame (default: the last frame).")
@click.option("--step", type=int, default=1, show_default=True, help="Track every STEP-th frame.")
@search_options
@config_option
@click.option("--skin", "skin_path", type=click.Path(dir_okay=False, path_type=Path),
              help="Skin model JSON (default: the packaged table B.1 c model).")
@click.option("--seed", type=click.IntRange(min=0),
              help="Random seed (pso.seed); runs with the same seed and --workers are reproducible bit for bit.")
@click.option("--gl", "backend", type=click.Choice(["osmesa", "egl"]), help="OpenGL backend (render.backend).")
@click.option("--workers", type=int, help="Render processes (tracking.workers; default 1: llvmpipe already uses both cores).")
@hand_options
@click.option("--resume", is_flag=True, help="Continue an interrupted OUTPUT from its last row (from the start of a "
              "backward pass over a start whose rows are among the last 10: tracking.backward_frames).")
@click.option("--overwrite", is_flag=True, help="Replace an existing OUTPUT (without it, an existing file is kept).")
@click.option("--save-swarm", is_flag=True, help="Also store each frame's last generation (for render-overlay --swarm).")
def track_command(session, output, start, end, step, particles, generations, budget, config_path, skin_path,
                  seed, backend, workers, hand_scale, hand, left, landmarks, resume, overwrite, save_swarm):
    """Track the hand through SESSION and write poses.h5 (formats.md 2), one flushed row per frame."""
    if budget and (particles or generations):
        raise ConfigError("give either --budget or --particles/--generations, not both")
    if budget:
        particles, generations = BUDGETS[budget]
    cfg = build_config(config_path, {"pso.particles": particles, "pso.generations": generations,
                                     "pso.seed": seed, "render.backend": backend, "tracking.workers": workers,
                                     "skin.model": None if skin_path is None else str(skin_path),
                                     **hand_overrides(hand_scale, hand, left, landmarks)})
    s = Session(session)
    if cfg.segment.isolation == "skin":
        s.require_colour("segment.isolation = 'skin' (skin blobs)")
    frames = select_frames(len(s), start, end, step, s.path)
    skin_model = SkinModel.from_config(cfg.skin)

    to_stdout = output is None and not sys.stdout.isatty()
    if to_stdout and resume:
        raise HandtrackError("--resume needs -o FILE (a file on stdout cannot be continued)")
    tmpdir = tempfile.mkdtemp(prefix="handtrack-") if to_stdout else None
    path = Path(tmpdir) / "poses.h5" if to_stdout else (output or Path("poses.h5"))

    if not path.parent.is_dir():
        raise HandtrackError("no such directory for poses.h5", path.parent)
    guard_output(path, None, s.path, skin_path, config_path)
    if path.exists() and not (resume or overwrite or to_stdout):
        raise HandtrackError("already exists; --resume continues it, --overwrite replaces it", path)
    keep = state = learned = None
    if resume and path.exists():
        done = read_poses(path)
        stored = done.config
        from_dict(stored)  # (a stored configuration this version cannot read is an error of its own)
        # a key the file lacks differs (a file of an older version, which behaved as that key's off)
        diff = cfg.differences(stored)
        if diff:
            raise HandtrackError(f"cannot resume: written with another configuration ({'; '.join(diff[:3])})", path)
        # rows a backward pass changed are tracked again from its start, unless no frame is left to track
        plan = plan_resume(done, track_again=bool(len(done)) and any(i > int(done.frame_index[-1]) for i in frames))
        keep, state, learned = plan.keep, plan.state, plan.learned
        if plan.last_frame is not None:
            frames = [i for i in frames if i > plan.last_frame]
    attrs = {"config": cfg.to_json(), "skin_model": skin_model.to_json(), "session": str(session)}

    tracker = Tracker(cfg, s.size, s.intrinsics, skin_model=skin_model)
    if learned:  # the hand an interrupted run had learned from the data by its last row
        tracker.restore_hand(*learned)
    attrs.update(tracker.hand_attributes())
    t0 = time.perf_counter()
    writer = None
    try:
        writer = PosesWriter(path, STAGES, attrs, resume=resume, keep_rows=keep,
                             swarm_particles=cfg.pso.particles if save_swarm else None,
                             landmarks=cfg.landmarks.enabled, skin=cfg.adapt.enabled)
        track_session(s, cfg, frames, writer=writer, resume=state,
                      save_swarm=save_swarm,
                      progress=lambda it: progress(it, total=len(frames), desc="tracking"), tracker=tracker,
                      on_bad_frame=lambda bad: tqdm.write(f"bad frame {bad.index}: {bad}", file=sys.stderr))
    except KeyboardInterrupt:
        done = len(writer) if writer is not None else 0  # (a PosesWriter's truth value is its row count)
        if writer is not None:
            writer.close()
        if to_stdout:
            _copy_to_stdout(path, tmpdir)
            raise Interrupted(f"interrupted; stdout holds {done} rows") from None
        raise Interrupted(f"interrupted; {done} rows kept (continue with --resume)", path) from None
    finally:
        tracker.close()
        if writer is not None:
            writer.close()
    n_done = len(frames)
    if to_stdout:
        _copy_to_stdout(path, tmpdir)
    else:
        elapsed = time.perf_counter() - t0
        echo(f"{n_done} frames in {elapsed:.1f} s ({n_done / max(elapsed, 1e-9):.2f} frames/s) -> {path}")


def _copy_to_stdout(path: Path, tmpdir: str) -> None:
    with open(path, "rb") as f:
        shutil.copyfileobj(f, sys.stdout.buffer)
    sys.stdout.buffer.flush()
    shutil.rmtree(tmpdir, ignore_errors=True)


COMMANDS = [track_command]
