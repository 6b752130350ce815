"""One task on a worker: track a session (or a chunk of one) into a temporary file, renamed when whole.

:func:`run_task` is what a Dask worker (or the serial loop) calls. It builds
its own :class:`~handtrack_cli.tracker.Tracker`, so each worker process
creates and owns its GL context, and it reads everything from the task and
shared storage. It follows ``track --resume``: an existing ``.part`` file
written with the same configuration is continued from its last row (the
tracker's per-frame random streams make the rows those of an uninterrupted
run); an unreadable one (a worker killed while writing it) is started afresh.
When the last frame is written the file is renamed to its final name, so a
finished name always holds a whole result.

Errors of the input (:class:`~handtrack_cli.errors.HandtrackError`: a corrupt
session, a bad skin model) are returned as the task's one-line error, not
raised, so Dask does not retry what cannot succeed; anything else raises
and Dask retries it (``retries``) or reruns it elsewhere when its worker dies.

GPU workers: with ``render.backend = "egl"``, a worker whose environment sets
``EGL_DEVICE_ID`` renders on that EGL device (``render.egl_device``), so each
``dask worker`` of a multi-GPU machine can be given its own GPU.
"""

from __future__ import annotations

import fcntl
import json
import os
import socket
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..config import Config, from_dict
from ..errors import FormatError, HandtrackError
from ..io import STATUS_NAMES, Poses, PosesWriter, Session, count_rows, read_poses, same_session
from ..observe import SkinModel
from ..track import STAGES, Tracker, plan_resume, track_session
from .planning import Task

EGL_DEVICE_VARIABLE = "EGL_DEVICE_ID"
# keys that choose hardware, not results: a file written on another GPU is still resumable
HARDWARE_KEYS = (("render", "egl_device"),)


@dataclass
class TaskResult:
    """What a task reports back (small, picklable)."""

    rows: int = 0  # rows in the task's file
    seconds: float = 0.0  # wall time of the task, s
    tracking_s: float = 0.0  # sum of the rows' timing/total, s
    resumed_from: int = 0  # rows that were already there
    status_counts: dict[str, int] = field(default_factory=dict)
    worker: str = ""
    error: str = ""  # one line, when the task failed
    stopped: bool = False  # stopped at a row boundary because the batch was interrupted


def config_differences(cfg: Config, stored: dict) -> list[str]:
    """What differs between ``cfg`` and a stored configuration, hardware choices left out."""
    return cfg.differences(stored, ignore=HARDWARE_KEYS)


def foreign_output(done: Poses, cfg: Config, session: str) -> str:
    """Why a poses file the batch finds where a session's output goes is not that session's under ``cfg``
    ("" when it is): another configuration (the first differences) or another session."""
    diff = config_differences(cfg, done.config)
    if diff:
        return f"written with another configuration ({'; '.join(diff[:3])})"
    written = str(done.attrs.get("session", ""))
    if written and not same_session(written, session):
        return f"written for session {written!r}, not {session!r}"
    return ""


def worker_config(cfg: Config, environ=os.environ) -> Config:
    """``cfg`` with this worker's EGL device (``EGL_DEVICE_ID``) when it renders with EGL."""
    device = environ.get(EGL_DEVICE_VARIABLE, "").strip()
    if cfg.render.backend == "egl" and device:
        try:
            return cfg.override({"render.egl_device": int(device)})
        except ValueError:
            raise HandtrackError(f"{EGL_DEVICE_VARIABLE}={device!r} on worker {worker_name()} is not an integer") from None
    return cfg


def worker_name() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def summarise(poses: Poses) -> tuple[float, dict[str, int]]:
    """(summed timing/total s, rows per status name) of a result."""
    total = float(np.sum(poses.timing.get("total", np.zeros(0))))
    values, counts = np.unique(poses.status, return_counts=True)
    return total, {STATUS_NAMES.get(int(v), str(int(v))): int(c) for v, c in zip(values, counts)}


def run_task(task: Task, on_row=None, stop_event: str | None = None) -> TaskResult:
    """Track ``task`` (see the module docstring); ``on_row(rows)`` is told of each written row.

    With ``stop_event`` (the name of a ``distributed.Event``), the task stops
    at the next row boundary once the event is set (the batch was interrupted):
    its ``.part`` file is whole up to that row and the result says ``stopped``.
    """
    t0 = time.perf_counter()
    should_stop = _event_checker(stop_event) if stop_event else None
    try:
        return _run(task, on_row, t0, should_stop)
    except HandtrackError as e:
        return TaskResult(seconds=time.perf_counter() - t0, worker=worker_name(), error=str(e))


def _event_checker(name: str, every_s: float = 0.1):
    """A function telling whether the Dask event ``name`` is set, asking the scheduler at most every ``every_s``."""
    from distributed import Event

    event, last, state = Event(name), [0.0], [False]

    def should_stop() -> bool:
        now = time.monotonic()
        if not state[0] and now - last[0] >= every_s:
            last[0] = now
            try:
                state[0] = event.is_set()
            except Exception:  # the scheduler is gone: the batch's client will not read this result anyway
                state[0] = True
        return state[0]

    return should_stop


def _run(task: Task, on_row, t0: float, should_stop) -> TaskResult:
    Path(task.output).parent.mkdir(parents=True, exist_ok=True)
    with open(task.lock, "a") as lock:
        # one writer per task: a task that an earlier, disconnected client left running elsewhere holds
        # the lock until it ends (the kernel releases it when its process dies, killed or not)
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            return _run_locked(task, on_row, t0, should_stop)
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def _run_locked(task: Task, on_row, t0: float, should_stop) -> TaskResult:
    final, part = Path(task.output), Path(task.partial)
    if should_stop is not None and should_stop():  # started after the batch was interrupted
        return TaskResult(count_rows(part) or 0, time.perf_counter() - t0, worker=worker_name(), stopped=True)
    cfg = worker_config(from_dict(json.loads(task.config_json)))
    if final.exists():  # finished by an earlier attempt whose report was lost
        done = read_poses(final)
        why = foreign_output(done, cfg, task.session)
        if why:
            raise HandtrackError(f"already exists, {why}; use another output folder", final)
        tracking_s, counts = summarise(done)
        return TaskResult(len(done), time.perf_counter() - t0, tracking_s, len(done), counts, worker_name())
    session = Session(task.session)
    if task.end > len(session):
        raise HandtrackError(f"has {len(session)} frames, the batch planned {task.end} (changed since?)",
                             task.session)
    frames = list(range(task.tracked_from, task.end))
    skin_model = SkinModel.from_config(cfg.skin)
    resume, state, already, learned = False, (None, None), 0, None
    if part.exists():
        unreadable = (FormatError, OSError, KeyError, ValueError, RuntimeError)
        try:
            done = read_poses(part)
        except unreadable:
            done = None
        # rows another configuration or session wrote are not thrown away (track --resume refuses them too)
        why = "" if done is None else foreign_output(done, cfg, task.session)
        if why:
            raise HandtrackError(f"holds {len(done)} rows {why}; remove it to track the task afresh", part)
        plan = None
        if done is not None:
            try:
                plan = plan_resume(done)  # rows a backward pass changed: from its start again
            except unreadable:
                pass
        if plan is None:
            part.unlink()  # a file a killed worker left unreadable: track the task afresh
        else:
            if plan.last_frame is not None:
                frames = [i for i in frames if i > plan.last_frame]
            resume, state, already, learned = True, plan.state, plan.keep, plan.learned
    tracker = Tracker(cfg, session.size, session.intrinsics, skin_model=skin_model)
    if learned:  # the hand the interrupted task had learned from the landmarks by its last row (issue 16)
        tracker.restore_hand(*learned)
    writer = None
    try:
        attrs = {"config": cfg.to_json(), "skin_model": skin_model.to_json(), "session": task.session,
                 **tracker.hand_attributes(),
                 "batch_task": json.dumps({"name": task.name, "chunk": task.chunk, "tracked_from": task.tracked_from,
                                           "first": task.first, "end": task.end})}
        writer = PosesWriter(part, STAGES, attrs, resume=resume, keep_rows=already, landmarks=cfg.landmarks.enabled,
                             skin=cfg.adapt.enabled)
        rows, stopped = len(writer), False

        def counted(frames_):
            nonlocal rows, stopped
            for i in frames_:
                if should_stop is not None and should_stop():
                    stopped = True
                    return
                yield i
                rows += 1
                if on_row:
                    on_row(rows)

        track_session(session, cfg, frames, writer=writer, resume=state, tracker=tracker,
                      progress=counted if (on_row or should_stop) else None)
    finally:
        tracker.close()
        if writer is not None:
            writer.close()
    done = read_poses(part)
    if stopped:
        tracking_s, counts = summarise(done)
        return TaskResult(len(done), time.perf_counter() - t0, tracking_s, already, counts, worker_name(),
                          stopped=True)
    if len(done) != task.frames or int(done.frame_index[-1]) != task.end - 1:
        raise RuntimeError(f"{part}: {len(done)} rows after tracking, want {task.frames}")
    os.replace(part, final)
    tracking_s, counts = summarise(done)
    return TaskResult(len(done), time.perf_counter() - t0, tracking_s, already, counts, worker_name())
