"""Throughput of ``handtrack batch``: frames/s over a whole batch for several ways of running it.

:func:`benchmark_batch` makes ``sessions`` synthetic sessions (different
motions and seeds) and tracks all of them, in one run of this function, with
each way of running: ``--jobs 1`` (serial, this process), ``--jobs N``
(a local Dask cluster of N processes) and ``--scheduler`` on a separately
started ``dask scheduler`` with ``dask_workers`` ``dask worker`` processes.
Every way tracks into a fresh folder, so nothing is skipped.

Reported per way: wall time of the batch (cluster start excluded, given
apart, with the workers' imports of the tracker), frames/s, speed-up and efficiency (speed-up / processes) against the
serial rate, and two overheads per task: *in task* (the task's wall time in
its worker minus the per-frame times of its rows: session opening, tracker
and GL context creation, the first task's imports, file rename) and *outside
tasks* (processes x batch wall time minus the summed task wall times, per
task: scheduling, transfers, result reading and the idle tail at the end).
"""

from __future__ import annotations

import importlib
import shutil
import time
from contextlib import contextmanager
from pathlib import Path

from ..batch import DaskExecutor, DaskProcesses, SerialExecutor, dask_client, run_batch
from ..config import Config
from .suites import make_sequence

MOTIONS = ("wave", "fist", "rotate", "pinch", "count", "random")


def make_sessions(root: Path, sessions: int, frames: int, size: tuple[int, int]) -> list[Path]:
    """``sessions`` synthetic sessions under ``root`` (made once, reused)."""
    return [make_sequence(root, MOTIONS[i % len(MOTIONS)], 10 + i, 1.0, frames, size) for i in range(sessions)]


def _warm(client) -> None:
    """Import the tracker in every worker (counted in the cluster's start, not in the first tasks)."""
    client.run(importlib.import_module, "handtrack_cli.batch")


def _measure(label: str, processes: int, paths: list[Path], out: Path, cfg: Config, executor,
             startup_s: float) -> dict:
    shutil.rmtree(out, ignore_errors=True)
    outcome = run_batch([str(p) for p in paths], out, cfg, executor)
    chunks = [c for s in outcome.manifest.sessions for c in s.chunks]
    task_s = sum(c.seconds for c in chunks)
    in_task = sum(c.seconds - c.tracking_s for c in chunks) / len(chunks)
    outside = max(0.0, processes * outcome.wall_s - task_s) / len(chunks)
    return {"label": label, "processes": processes, "frames": outcome.frames_tracked, "tasks": len(chunks),
            "wall_s": outcome.wall_s, "frames_per_s": outcome.frames_tracked / outcome.wall_s,
            "startup_s": startup_s, "in_task_overhead_s": in_task, "outside_task_overhead_s": outside}


@contextmanager
def _way(kind: str, n: int, cfg: Config, root: Path):
    """(executor, start-up seconds) of one way of running, torn down on exit."""
    t0 = time.perf_counter()
    if kind == "serial":
        yield SerialExecutor(), 0.0
    elif kind == "jobs":
        with dask_client(n, render_workers=cfg.tracking.workers) as (client, description):
            _warm(client)
            yield DaskExecutor(client, description), time.perf_counter() - t0
    else:
        with DaskProcesses(root / "dask", n) as procs, dask_client(0, procs.address) as (client, description):
            _warm(client)
            yield DaskExecutor(client, description), time.perf_counter() - t0


def benchmark_batch(root: str | Path, cfg: Config, sessions: int = 6, frames: int = 20,
                    size: tuple[int, int] = (320, 240), jobs=(1, 2, 4), dask_workers: int = 2, repeats: int = 1,
                    progress=None) -> dict:
    """Measure every way of running (see the module docstring); returns a plain dict of rows.

    With ``repeats`` R > 1 the ways are measured R times in turn, forwards
    then backwards (so a drift in the machine's load does not favour one way),
    and each way's fastest run is reported, with all its rates.
    """
    root = Path(root)
    paths = make_sessions(root / "sessions", sessions, frames, size)
    ways = [("serial" if n == 1 else "jobs", n, "--jobs 1 (serial, this process)" if n == 1 else
             f"--jobs {n} (local Dask cluster)") for n in jobs]
    if dask_workers:
        ways.append(("scheduler", dask_workers, f"--scheduler, {dask_workers} `dask worker` processes"))
    runs: dict[str, list[dict]] = {label: [] for _, _, label in ways}
    for r in range(repeats):
        for kind, n, label in (ways if r % 2 == 0 else ways[::-1]):
            if progress:
                progress(f"{label}, run {r + 1} of {repeats}")
            with _way(kind, n, cfg, root) as (executor, startup):
                runs[label].append(_measure(label, n, paths, root / f"out-{kind}{n}", cfg, executor, startup))
    rows = []
    for _, _, label in ways:
        best = dict(max(runs[label], key=lambda x: x["frames_per_s"]))
        best["all_frames_per_s"] = [x["frames_per_s"] for x in runs[label]]
        rows.append(best)
    serial = next((r["frames_per_s"] for r in rows if r["processes"] == 1), None)
    for r in rows:
        r["speedup"] = r["frames_per_s"] / serial if serial else None
        r["efficiency"] = r["speedup"] / r["processes"] if serial else None
    return {"sessions": sessions, "frames_per_session": frames, "size": list(size), "repeats": repeats,
            "budget": [cfg.pso.particles, cfg.pso.generations], "init": [cfg.init.particles, cfg.init.generations],
            "render_workers": cfg.tracking.workers, "backend": cfg.render.backend, "rows": rows}


def batch_markdown(result: dict) -> str:
    """The result as a Markdown table with the conditions above it."""
    w, h = result["size"]
    lines = [f"{result['sessions']} synthetic sessions of {result['frames_per_session']} frames, {w}x{h}, "
             f"budget {result['budget'][0]} x {result['budget'][1]} (initialisation {result['init'][0]} x "
             f"{result['init'][1]}), {result['render_workers']} render process per task, {result['backend']}; "
             "one task per session; all ways measured in one run"
             + (f", each {result['repeats']} times in turn (forwards, then backwards), the fastest shown "
                "(all rates in the last column)" if result.get("repeats", 1) > 1 else "") + ".", "",
             "| way | processes | frames/s | speed-up | efficiency | wall s | cluster start s | "
             "overhead in task s | overhead outside tasks s | all runs, frames/s |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in result["rows"]:
        lines.append(f"| {r['label']} | {r['processes']} | {r['frames_per_s']:.2f} | {r['speedup']:.2f}x | "
                     f"{100 * r['efficiency']:.0f} % | {r['wall_s']:.1f} | {r['startup_s']:.1f} | "
                     f"{r['in_task_overhead_s']:.2f} | {r['outside_task_overhead_s']:.2f} | "
                     f"{', '.join(f'{x:.2f}' for x in r.get('all_frames_per_s', [r['frames_per_s']]))} |")
    return "\n".join(lines)
