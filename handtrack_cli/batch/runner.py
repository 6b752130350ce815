"""The batch: plan sessions and tasks, send them to an executor, keep the manifest current, join chunks.

:func:`run_batch` is the whole of ``handtrack batch`` below the CLI. A
session whose output ``OUTDIR/<name>.h5`` exists is finished and skipped
(the name appears only when the result is whole); every other task is sent,
and a task's worker resumes its ``.part`` file where one exists. The
manifest is rewritten after every finished task, and on Ctrl-C before the
interruption is raised, so it is always current.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from ..config import Config
from ..errors import HandtrackError, Interrupted
from ..interrupts import DeferredInterrupts
from ..io import Session, count_rows, read_poses, utc_now
from .execution import TaskResult, config_differences, foreign_output, summarise
from .joining import join_chunks
from .manifest import DONE, FAILED, PENDING, RUNNING, Manifest, SessionEntry, load_manifest
from .planning import Task, assign_names, chunk_output, expand_sources, lock_path, plan_chunks


class BatchFailed(HandtrackError):
    """Some sessions of a batch failed (each with its error in the manifest); the others finished."""


@dataclass
class BatchOutcome:
    """What a run did: the manifest, and the frames it tracked (0 on a re-run of a finished batch)."""

    manifest: Manifest
    manifest_path: Path
    frames_tracked: int
    tasks_run: int
    wall_s: float


def _open_manifest(outdir: Path, cfg: Config, chunk_frames: int | None, overlap: int) -> Manifest:
    m = load_manifest(outdir)
    if m is None:
        return Manifest(config=cfg.to_dict(), chunk_frames=chunk_frames, overlap=overlap)
    where = outdir / "batch.json"
    diff = config_differences(cfg, m.config)
    if diff:
        raise HandtrackError(f"this batch was run with another configuration ({'; '.join(diff[:3])}); "
                             "use another output folder", where)
    if (m.chunk_frames, m.overlap) != (chunk_frames, overlap):
        raise HandtrackError(f"this batch was run with --chunk {m.chunk_frames} --overlap {m.overlap}; "
                             "use the same or another output folder", where)
    return m


def plan_batch(sources: list[str], outdir: str | Path, cfg: Config, chunk_frames: int | None = None,
               overlap: int = 0, cwd=None) -> tuple[Manifest, list[SessionEntry]]:
    """The manifest (an earlier one continued) and the entries of the sessions named now, each
    opened: a session that cannot be read is FAILED with its one-line error."""
    outdir = Path(outdir)
    m = _open_manifest(outdir, cfg, chunk_frames, overlap)
    paths = expand_sources(sources, cwd)
    names = assign_names(paths, {s.session: s.name for s in m.sessions})
    by_path = {s.session: s for s in m.sessions}
    entries = []
    for p in paths:
        entry = by_path.get(str(p))
        if entry is None:
            entry = SessionEntry(name=names[str(p)], session=str(p))
            m.sessions.append(entry)
        entries.append(entry)
        if (outdir / entry.output_name).exists():  # whole by construction (renamed when finished)
            if entry.state == DONE:  # read again: a file damaged since (a copy cut short) must not pass as done
                try:
                    _read_result(outdir / entry.output_name)
                except HandtrackError as e:
                    entry.state, entry.error = FAILED, str(e)
                continue
            try:  # not marked done: e.g. finished by a worker after an interruption
                _check_output(outdir / entry.output_name, cfg, entry.session)
            except HandtrackError as e:  # not this session's result: it fails alone, the others go on
                entry.state, entry.error, entry.chunks = FAILED, str(e), []
                continue
            _finish_session(outdir, entry)
            for c in entry.chunks:
                c.state, c.error = DONE, ""
            continue
        entry.error = entry.warning = ""
        try:
            n = len(Session(p))
        except HandtrackError as e:
            entry.state, entry.error, entry.frames, entry.chunks = FAILED, str(e), 0, []
            continue
        if n == 0:
            entry.state, entry.error, entry.frames, entry.chunks = FAILED, "has no frames", 0, []
            continue
        planned = plan_chunks(n, chunk_frames, overlap)
        if entry.frames != n or [(c.first, c.end, c.tracked_from) for c in entry.chunks] != \
                [(c.first, c.end, c.tracked_from) for c in planned]:
            entry.frames, entry.chunks = n, planned
        entry.state = PENDING
        for c in entry.chunks:  # a chunk is done when its file exists (renamed when whole)
            finished = chunk_output(outdir, entry.name, c, len(entry.chunks) > 1).exists()
            c.state, c.error = (DONE, c.error) if finished else (PENDING, "")
    return m, entries


def _read_result(path: Path):
    """A session's result in the output folder, read; one that cannot be read says how to track it again."""
    try:
        return read_poses(path)
    except HandtrackError as e:
        raise HandtrackError(f"{e.message} (remove it to track the session again)", e.path) from None


def _check_output(path: Path, cfg: Config, session: str) -> None:
    why = foreign_output(_read_result(path), cfg, session)
    if why:
        raise HandtrackError(f"already exists, {why}; use another output folder", path)


def _finish_session(outdir: Path, entry: SessionEntry) -> None:
    """All chunks done: join them (chunked), read the summary, mark the session DONE."""
    output = outdir / entry.output_name
    chunked = len(entry.chunks) > 1
    files = [chunk_output(outdir, entry.name, c, chunked) for c in entry.chunks]
    if chunked:
        join_chunks(files, entry.chunks, output)
        for f in files:
            f.unlink(missing_ok=True)
    for f in files:  # every task of the session has ended: its lock file can go
        lock_path(f).unlink(missing_ok=True)
    if chunked:
        try:
            files[0].parent.rmdir()
            files[0].parent.parent.rmdir()
        except OSError:
            pass
    poses = read_poses(output)
    entry.rows = len(poses)
    _, entry.status_counts = summarise(poses)
    warnings = []
    if entry.status_counts.get("no hand", 0) == len(poses):
        warnings.append("no hand in any frame")
    if entry.status_counts.get("bad frame", 0):  # a missing or unreadable file (`handtrack info` lists them)
        warnings.append(f"{entry.status_counts['bad frame']} bad frames (missing or unreadable files: "
                        f"handtrack info {entry.session} lists them)")
    entry.warning = "; ".join(warnings)
    entry.state = DONE


def run_batch(sources: list[str], outdir: str | Path, cfg: Config, executor, chunk_frames: int | None = None,
              overlap: int = 0, progress=None, cwd=None) -> BatchOutcome:
    """Track every session of ``sources`` into ``outdir`` with ``executor`` (serial or Dask).

    ``progress(total, initial)`` makes a tqdm-like bar over the frames of all
    tasks (warm-up frames of chunks included). Raises :class:`Interrupted` on
    Ctrl-C and :class:`BatchFailed` when a session failed, both after the
    manifest is written.
    """
    outdir = Path(outdir).resolve()  # tasks run elsewhere: every path they get is absolute
    outdir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    started = utc_now()
    m, entries = plan_batch(sources, outdir, cfg, chunk_frames, overlap, cwd)
    m.executor = executor.description
    config_json = cfg.to_json()
    tasks: list[Task] = []
    for e in entries:
        if e.state != PENDING:
            continue
        chunked = len(e.chunks) > 1
        for c in e.chunks:
            if c.state != DONE:
                tasks.append(Task(e.name, c.index, e.session, c.tracked_from, c.first, c.end,
                                  str(chunk_output(outdir, e.name, c, chunked)), config_json))
    by_name = {e.name: e for e in entries}
    keys = {(t.name, t.chunk): t.key for t in tasks}
    for e in entries:  # sessions whose chunks were all done before an interruption
        if e.state == PENDING and all(c.state == DONE for c in e.chunks):
            _finish_session(outdir, e)
    total = sum(t.frames for t in tasks)
    in_flight = {t.key: 0 for t in tasks}
    for t in tasks:
        in_flight[t.key] = count_rows(t.partial) or 0
    finished_frames = 0  # frames of finished tasks (for the bar)
    tracked = 0  # frames tracked by this run in finished tasks
    bar = progress(total, sum(in_flight.values())) if progress and tasks else None
    start_rows = dict(in_flight)

    def tracked_in_flight() -> int:
        return sum(max(0, rows - start_rows[k]) for k, rows in in_flight.items())

    def show():
        if bar is not None:
            bar.n = finished_frames + sum(in_flight.values())
            bar.refresh()

    def on_row(task, rows):
        in_flight[task.key] = rows
        show()

    for t in tasks:
        by_name[t.name].state = RUNNING
        by_name[t.name].chunks[t.chunk].state = RUNNING
    path = m.save(outdir)
    try:
        with DeferredInterrupts() as interrupts:  # Ctrl-C lands here, between two items, never in a callback
            for item in executor.run(tasks, on_row=on_row):
                interrupts.check()
                if item is None:
                    for t in tasks:
                        if t.key in in_flight:
                            rows = count_rows(t.partial)
                            if rows is not None:
                                in_flight[t.key] = rows
                    show()
                    continue
                task, result = item
                if result.stopped:  # (only after an interruption) the task's .part resumes on a re-run
                    in_flight[task.key] = result.rows
                    continue
                _record(by_name[task.name], task, result)
                in_flight.pop(task.key, None)
                finished_frames += task.frames
                if not result.error:
                    tracked += max(0, result.rows - result.resumed_from)
                entry = by_name[task.name]
                if entry.state == RUNNING and all(c.state == DONE for c in entry.chunks):
                    try:
                        _finish_session(outdir, entry)
                    except HandtrackError as e:
                        entry.state, entry.error = FAILED, str(e)
                show()
                m.save(outdir)
    except KeyboardInterrupt:
        try:
            for task, result in executor.stop():  # running tasks stop at their next row
                in_flight[task.key] = result.rows
                if not result.stopped and not result.error:
                    entry = by_name[task.name]
                    _record(entry, task, result)
                    if all(c.state == DONE for c in entry.chunks):
                        try:
                            _finish_session(outdir, entry)
                        except HandtrackError as e:
                            entry.state, entry.error = FAILED, str(e)
        except KeyboardInterrupt:
            pass  # a second Ctrl-C: do not wait for the workers
        _adopt_finished_files(outdir, entries)
        for e in entries:
            if e.state == RUNNING:
                e.state = PENDING
                for c in e.chunks:
                    if c.state == RUNNING:
                        c.state = PENDING
                        c.rows = in_flight.get(keys.get((e.name, c.index)), c.rows)
        _record_run(m, started, t0, tracked + tracked_in_flight())
        m.save(outdir)
        done = sum(e.state == DONE for e in entries)
        raise Interrupted(f"interrupted; {done} of {len(entries)} sessions finished, the others resume on a "
                          "re-run of the same command", path) from None
    finally:
        if bar is not None:
            bar.close()
    wall = time.perf_counter() - t0
    _record_run(m, started, t0, tracked)
    m.save(outdir)
    failed = [e for e in entries if e.state == FAILED]
    if failed:
        first = failed[0]
        raise BatchFailed(f"{len(failed)} of {len(entries)} sessions failed ({first.name}: {first.error}); "
                          "the others finished", path)
    return BatchOutcome(m, path, tracked, len(tasks), wall)


def _adopt_finished_files(outdir: Path, entries: list[SessionEntry]) -> None:
    """After an interruption: a task whose file was renamed whole but whose result never reached this
    process (it ended between the last result read and the stop) is DONE, so that batch.json says what
    the files are."""
    for e in entries:
        if e.state not in (RUNNING, PENDING):
            continue
        chunked = len(e.chunks) > 1
        for c in e.chunks:
            f = chunk_output(outdir, e.name, c, chunked)
            if c.state != DONE and f.exists():
                c.state, c.rows = DONE, count_rows(f)
        if all(c.state == DONE for c in e.chunks):
            try:
                _finish_session(outdir, e)
            except HandtrackError as err:
                e.state, e.error = FAILED, str(err)


def _record(entry: SessionEntry, task: Task, result: TaskResult) -> None:
    c = entry.chunks[task.chunk]
    c.rows, c.seconds, c.tracking_s, c.worker = result.rows, result.seconds, result.tracking_s, result.worker
    entry.seconds = sum(x.seconds for x in entry.chunks)
    if result.error:
        c.state, c.error = FAILED, result.error
        entry.state, entry.error = FAILED, result.error
    else:
        c.state = DONE


def _record_run(m: Manifest, started: str, t0: float, frames: int) -> None:
    wall = time.perf_counter() - t0
    m.runs.append({"started": started, "executor": m.executor, "wall_s": round(wall, 3), "frames": frames,
                   "frames_per_s": round(frames / wall, 3) if wall > 0 else 0.0})
