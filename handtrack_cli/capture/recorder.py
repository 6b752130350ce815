"""Live capture of RGB-D sessions (formats.md 1) from Kinect v1 and Intel RealSense.

Three pieces:

* :class:`Driver` -- the hardware boundary. A driver delivers
  :class:`CapturedFrame` objects (RGB on the colour grid, depth in mm
  registered to it) and raises :class:`DeviceLost` when the camera stops
  delivering. :class:`KinectDriver` (libfreenect, ``FREENECT_DEPTH_REGISTERED``)
  and :class:`RealSenseDriver` (pyrealsense2, depth aligned to colour) are the
  real ones; :func:`open_driver` picks one by name.
* :class:`Recorder` -- the capture pipeline. A capture thread reads the
  driver and offers each frame to a bounded queue without ever blocking (a
  full queue drops the frame and counts it); a writer thread encodes the PNGs
  through :class:`~handtrack_cli.session.SessionWriter` and keeps
  ``session.json`` current (atomic rewrite at most every
  ``flush_interval_s``). Whatever ends the recording -- the frame or time
  limit, Ctrl-C, a lost device, a full disk -- the directory is left a valid
  session holding every frame written.
* :func:`load_driver_factory` -- the explicit test hook: ``record
  --driver-factory MODULE:CALLABLE`` builds the driver from any importable
  callable. The test suite uses it to run the real CLI against a synthetic
  camera (the only fake in the project, at the hardware boundary).

Drivers are optional extras: ``pip install 'handtrack[kinect]'`` (needs
Debian's ``libfreenect-dev`` to build) and ``pip install
'handtrack[realsense]'``. Without one, :func:`open_driver` raises a one-line
:class:`~handtrack_cli.errors.DeviceError` with the install command.
"""

from __future__ import annotations

import errno
import logging
import queue
import signal
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from ..errors import HandtrackError
from ..io.session import SessionWriter
from .drivers import CapturedFrame, DeviceLost, Driver

log = logging.getLogger("handtrack.record")


# --------------------------------------------------------------------------
# the capture pipeline
# --------------------------------------------------------------------------

STOP_FRAMES, STOP_SECONDS, STOP_INTERRUPTED, STOP_DEVICE_LOST, STOP_DISK = (
    "frame limit", "time limit", "interrupted", "device lost", "write failed")


@dataclass
class RecordResult:
    """What a recording did. Counts are frames; ``duration_s`` is wall time."""

    path: Path
    written: int  # frames in the session
    captured: int  # frames the driver delivered
    dropped: int  # frames discarded because the writer queue was full
    duration_s: float
    stop_reason: str  # one of the STOP_* strings
    detail: str = ""  # the device's or the disk's error message, if any

    @property
    def lost_to_write_error(self) -> int:
        """Frames accepted into the queue but not in the session (after a write failure)."""
        return self.captured - self.dropped - self.written


class _Interrupt:
    """SIGINT handler for the duration of a recording: the first Ctrl-C asks
    the capture to stop cleanly, a second one raises KeyboardInterrupt."""

    def __init__(self, stop: threading.Event):
        self.stop = stop
        self.previous = None

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            self.previous = signal.signal(signal.SIGINT, self._handle)
        return self

    def _handle(self, signum, frame):
        if self.stop.is_set():
            raise KeyboardInterrupt
        self.stop.set()

    def __exit__(self, *exc):
        if self.previous is not None:
            signal.signal(signal.SIGINT, self.previous)


class Recorder:
    """Bounded-queue capture of a :class:`Driver` into a session directory.

    ``driver`` must be started (its size, fps and intrinsics known). The
    session is created at once (``SessionWriter``); ``queue_frames`` bounds
    the frames waiting for the disk (each costs W x H x 5 bytes);
    ``flush_interval_s`` is the longest time ``session.json`` lags behind
    the frames on disk while recording.
    """

    def __init__(self, driver: Driver, out: str | Path, queue_frames: int = 64, flush_interval_s: float = 0.5,
                 notes: str = "", overwrite: bool = False):
        if queue_frames < 1:
            raise HandtrackError(f"--queue-frames must be >= 1, got {queue_frames}")
        self.driver = driver
        self.out = Path(out)
        self.queue: queue.Queue = queue.Queue(maxsize=queue_frames)
        self.flush_interval_s = float(flush_interval_s)
        self.notes = notes
        self.writer = SessionWriter(self.out, driver.width, driver.height, driver.intrinsics, fps=driver.fps,
                                    device=driver.device, notes=notes, overwrite=overwrite)
        self.stop = threading.Event()
        self.captured = 0
        self.accepted = 0
        self.dropped = 0
        self.latest: CapturedFrame | None = None  # for a preview
        self._t0: float | None = None
        self._reason: str | None = None
        self._detail = ""
        self._flushed_count = 0

    # -- threads ------------------------------------------------------------
    def _end(self, reason: str, detail: str = "") -> None:
        # the first reason wins, except that a write failure (frames were lost) is always reported
        if self._reason is None or (reason == STOP_DISK and self._reason != STOP_DISK):
            self._reason, self._detail = reason, detail
        self.stop.set()

    def _capture(self, max_frames: int | None, max_seconds: float | None) -> None:
        try:
            while not self.stop.is_set():
                try:
                    frame = self.driver.read()
                except DeviceLost as e:
                    self._end(STOP_DEVICE_LOST, str(e))
                    return
                if self._t0 is None:
                    self._t0 = frame.timestamp_s
                t = frame.timestamp_s - self._t0
                if max_seconds is not None and t >= max_seconds:
                    self._end(STOP_SECONDS)
                    return
                self.captured += 1
                self.latest = frame
                try:
                    self.queue.put_nowait((frame, t))
                    self.accepted += 1
                except queue.Full:
                    self.dropped += 1
                if max_frames is not None and self.accepted >= max_frames:
                    self._end(STOP_FRAMES)
                    return
        except BaseException as e:  # a driver bug must not leave the writer waiting forever
            self._end(STOP_DEVICE_LOST, f"{type(e).__name__}: {e}")

    def _write(self) -> None:
        last_flush = time.monotonic()
        failed = False
        while True:
            item = self.queue.get()
            if item is None:
                return
            if failed:
                continue  # drain: the disk is gone, keep the capture thread from blocking
            frame, t = item
            try:
                self.writer.write(frame.rgb, frame.depth, timestamp_s=t)
                if time.monotonic() - last_flush >= self.flush_interval_s:
                    self.writer.flush()
                    self._flushed_count = self.writer.info.frame_count
                    last_flush = time.monotonic()
            except (OSError, ValueError) as e:
                failed = True
                self._remove_frames_from(self.writer.info.frame_count)
                self._end(STOP_DISK, _describe_write_error(e))

    # -- finishing ----------------------------------------------------------
    def _remove_frames_from(self, index: int) -> None:
        """Delete the files of frames >= ``index`` that ``session.json`` will not list."""
        for sub in ("rgb", "depth"):
            for p in (self.out / sub).glob("*.png"):
                if p.stem.isdigit() and int(p.stem) >= index:
                    p.unlink(missing_ok=True)

    def _finish(self) -> None:
        """Write the final ``session.json``; on a full disk, give back the newest
        frames one by one until it fits (never below the last good flush)."""
        info = self.writer.info
        while True:
            dropped_note = (f"{self.dropped} frames dropped (writer queue full)" if self.dropped
                            else "no frames dropped")
            info.notes = "; ".join(x for x in (self.notes, f"recorded by handtrack record: {info.frame_count} "
                                                          f"frames, {dropped_note}") if x)
            try:
                self.writer.flush()
                self._flushed_count = info.frame_count
                return
            except OSError as e:
                (self.out / "session.json.tmp").unlink(missing_ok=True)
                if info.frame_count <= self._flushed_count:
                    self._end(STOP_DISK, _describe_write_error(e))
                    return  # the session.json on disk is the last good one
                info.frame_count -= 1
                del info.timestamps_s[info.frame_count:]
                self._remove_frames_from(info.frame_count)
                self._end(STOP_DISK, _describe_write_error(e))

    def run(self, max_frames: int | None = None, max_seconds: float | None = None,
            on_tick: Callable[["Recorder"], None] | None = None, tick_s: float = 0.1) -> RecordResult:
        """Record until a limit, Ctrl-C, a lost device or a write failure.

        ``on_tick(recorder)`` is called on the calling thread about every
        ``tick_s`` seconds (progress bar, preview). Always leaves a valid
        session; returns what happened.
        """
        if max_frames is not None and max_frames < 1:
            raise HandtrackError(f"--frames must be >= 1, got {max_frames}")
        if max_seconds is not None and not max_seconds > 0:
            raise HandtrackError(f"--seconds must be > 0, got {max_seconds}")
        started = time.monotonic()
        capture = threading.Thread(target=self._capture, args=(max_frames, max_seconds), name="capture",
                                   daemon=True)
        writer = threading.Thread(target=self._write, name="writer", daemon=True)
        writer.start()
        capture.start()
        try:
            with _Interrupt(self.stop):
                while capture.is_alive():
                    capture.join(tick_s)
                    if on_tick is not None:
                        on_tick(self)
                if self.stop.is_set() and self._reason is None:
                    self._reason = STOP_INTERRUPTED
        except KeyboardInterrupt:
            self._end(STOP_INTERRUPTED)
        finally:
            self.stop.set()
            capture.join(2.0)  # a driver stuck in read() is abandoned (daemon thread)
            self.queue.put(None)  # the writer drains what was accepted, then ends
            writer.join()
            try:
                self.driver.stop()
            except Exception as e:  # a driver that fails to stop must not cost the session
                log.warning("camera did not stop cleanly: %s", e)
            self._finish()
        if self._reason is None:
            self._reason = STOP_INTERRUPTED
        return RecordResult(path=self.out, written=self.writer.info.frame_count, captured=self.captured,
                            dropped=self.dropped, duration_s=time.monotonic() - started,
                            stop_reason=self._reason, detail=self._detail)


def _describe_write_error(e: BaseException) -> str:
    if isinstance(e, OSError) and e.errno == errno.ENOSPC:
        return "no space left on device"
    return str(e)
