"""``handtrack batch``: many sessions -> ``OUTDIR/<name>.h5`` each, on local processes or a Dask cluster."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import click
from tqdm import tqdm

from ..batch import DaskExecutor, SerialExecutor, TlsFiles, dask_client, run_batch
from ..config import BUDGETS
from ..errors import ConfigError
from ..model import HandModel
from ..observe import SkinModel
from ._common import build_config, config_option, echo, hand_options, hand_overrides, quiet, search_options, state


@click.command("batch")
@click.argument("sessions", nargs=-1, required=True)
@click.option("-o", "--output-dir", "outdir", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="Folder of the results: <session name>.h5 per session and batch.json.")
@click.option("--jobs", "-j", type=click.IntRange(min=1), default=None,
              help="Worker processes on this machine (default: the number of cores); 1 tracks the sessions "
                   "one after another in this process, more start a Dask cluster on 127.0.0.1.")
@click.option("--scheduler", metavar="ADDRESS",
              help="Run on an existing Dask scheduler (tcp://host:port or tls://host:port) instead.")
@click.option("--tls-ca-file", type=click.Path(dir_okay=False, exists=True), help="CA certificate (PEM) for tls://.")
@click.option("--tls-cert", type=click.Path(dir_okay=False, exists=True), help="Client certificate (PEM) for tls://.")
@click.option("--tls-key", type=click.Path(dir_okay=False, exists=True), help="Client private key (PEM) for tls://.")
@click.option("--chunk", "chunk_frames", type=click.IntRange(min=1), default=None,
              help="Cut sessions longer than this many frames into chunks tracked as separate tasks.")
@click.option("--overlap", type=click.IntRange(min=0), default=5, show_default=True,
              help="Warm-up frames tracked before each chunk but the first, dropped when the chunks are joined.")
@search_options
@config_option
@click.option("--skin", "skin_path", type=click.Path(dir_okay=False, path_type=Path),
              help="Skin model JSON (default: the packaged table B.1 c model); workers read it from the same path.")
@click.option("--seed", type=click.IntRange(min=0), help="Random seed (pso.seed).")
@click.option("--gl", "backend", type=click.Choice(["osmesa", "egl"]), help="OpenGL backend (render.backend).")
@click.option("--workers", type=click.IntRange(min=1), default=1, show_default=True,
              help="Render processes per task (tracking.workers); the batch's parallelism is its jobs.")
@hand_options
def batch_command(sessions, outdir, jobs, scheduler, tls_ca_file, tls_cert, tls_key, chunk_frames, overlap,
                  particles, generations, budget, config_path, skin_path, seed, backend, workers, hand_scale, hand,
                  left, landmarks):
    """Track every SESSION (directories, globs, or @FILE listing them) into OUTDIR.

    Writes OUTDIR/<name>.h5 per session (poses.h5, as `track` writes it) and
    OUTDIR/batch.json (sessions, configuration, state, errors, timings). A
    re-run of the same command skips finished sessions and resumes partial
    ones; a session that fails is recorded with its error and the others go on.
    """
    if budget and (particles or generations):
        raise ConfigError("give either --budget or --particles/--generations, not both")
    if budget:
        particles, generations = BUDGETS[budget]
    if scheduler and jobs is not None:
        raise click.UsageError("give either --jobs or --scheduler, not both")
    cfg = build_config(config_path, {"pso.particles": particles, "pso.generations": generations,
                                     "pso.seed": seed, "render.backend": backend, "tracking.workers": workers,
                                     "skin.model": None if skin_path is None else str(skin_path),
                                     **hand_overrides(hand_scale, hand, left, landmarks)})
    # workers run elsewhere (another folder, another machine): the files a configuration names are absolute
    cfg = cfg.override({key: str(Path(value).resolve()) for key, value in
                        (("skin.model", cfg.skin.model), ("hand.model", cfg.hand.model)) if value})
    # the files every task reads, read once here: a bad one is one line before any task, not one per session
    SkinModel.from_config(cfg.skin)
    HandModel.from_config(cfg.hand)
    jobs = jobs or os.cpu_count() or 1
    verbose = bool(state() and state().verbose)

    def bar(total, initial):
        return tqdm(total=total, initial=initial, desc="batch", unit="frame", disable=quiet() or None,
                    file=sys.stderr, dynamic_ncols=True, leave=False)

    kw = dict(chunk_frames=chunk_frames, overlap=overlap, progress=bar)
    if scheduler is None and jobs == 1:
        outcome = run_batch(list(sessions), outdir, cfg, SerialExecutor(), **kw)
    else:
        with dask_client(jobs, scheduler, TlsFiles(tls_ca_file, tls_cert, tls_key), verbose=verbose,
                         render_workers=cfg.tracking.workers) as (client, description):
            outcome = run_batch(list(sessions), outdir, cfg, DaskExecutor(client, description), **kw)
    m = outcome.manifest
    done = sum(s.state == "done" for s in m.sessions)
    warn = [s for s in m.sessions if s.warning]
    for s in warn:
        echo(f"{s.name}: {s.warning}")
    rate = outcome.frames_tracked / outcome.wall_s if outcome.wall_s > 0 else 0.0
    echo(f"{done} of the manifest's {len(m.sessions)} sessions done, {outcome.tasks_run} tasks run, "
         f"{outcome.frames_tracked} frames tracked in "
         f"{outcome.wall_s:.1f} s ({rate:.2f} frames/s) -> {outcome.manifest_path}")


COMMANDS = [batch_command]
