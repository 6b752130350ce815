"""``OUTDIR/batch.json``: what a batch is, how far it got, and what went wrong.

The manifest names every session of a batch (its path, its output name, its
frame count), the configuration the batch runs with, and per session its
state (``pending``, ``running``, ``done``, ``failed``), its one-line error,
its rows so far and its timings; per chunk the same. It is rewritten
atomically (a temporary file in the same folder, then ``os.replace``), so a
reader, a crash or Ctrl-C only ever sees a whole manifest.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

from .. import __version__
from ..errors import FormatError, check_format_header, read_user_file
from ..io import utc_now

MANIFEST_FORMAT = "handtrack-batch"
MANIFEST_VERSION = 1
MANIFEST_NAME = "batch.json"

PENDING, RUNNING, DONE, FAILED = "pending", "running", "done", "failed"
STATES = (PENDING, RUNNING, DONE, FAILED)


@dataclass
class ChunkEntry:
    """One task of a session: the frames ``[first, end)`` it writes, tracked from ``tracked_from``
    (``first`` minus the warm-up overlap, or ``first`` for a session's first chunk)."""

    index: int
    first: int
    end: int
    tracked_from: int
    state: str = PENDING
    rows: int = 0  # rows in the chunk's file (warm-up rows included)
    seconds: float = 0.0  # wall time of the task in its worker, s
    tracking_s: float = 0.0  # sum of the rows' timing/total, s
    worker: str = ""
    error: str = ""

    @property
    def frames(self) -> int:
        """Frames this task tracks (warm-up included)."""
        return self.end - self.tracked_from


@dataclass
class SessionEntry:
    """One session of a batch and its output ``OUTDIR/<name>.h5``."""

    name: str
    session: str  # absolute path
    frames: int = 0  # frames in the session (0 when it could not be opened)
    state: str = PENDING
    error: str = ""  # the one-line error of a failed session
    warning: str = ""  # e.g. no hand in any frame
    rows: int = 0  # rows written to the output
    seconds: float = 0.0  # summed task wall times, s
    status_counts: dict[str, int] = field(default_factory=dict)  # status name -> rows
    chunks: list[ChunkEntry] = field(default_factory=list)

    @property
    def output_name(self) -> str:
        return f"{self.name}.h5"


@dataclass
class Manifest:
    """The contents of ``batch.json`` (see the module docstring)."""

    config: dict
    sessions: list[SessionEntry] = field(default_factory=list)
    chunk_frames: int | None = None  # --chunk, or None: one task per session
    overlap: int = 0  # warm-up frames tracked before a chunk's first frame and dropped
    executor: str = ""  # how the last run executed: serial, local cluster, scheduler address
    created: str = field(default_factory=utc_now)
    updated: str = ""
    runs: list[dict] = field(default_factory=list)  # per invocation: start, wall_s, frames, frames_per_s

    def session(self, name: str) -> SessionEntry:
        return next(s for s in self.sessions if s.name == name)

    def to_dict(self) -> dict:
        d = asdict(self)
        return {"format": MANIFEST_FORMAT, "version": MANIFEST_VERSION, "software_version": __version__, **d}

    def save(self, outdir: str | Path) -> Path:
        """Write ``OUTDIR/batch.json`` atomically; returns its path."""
        self.updated = utc_now()
        path = Path(outdir) / MANIFEST_NAME
        tmp = path.with_name(f".{MANIFEST_NAME}.{os.getpid()}.tmp")
        try:
            with open(tmp, "w") as f:
                json.dump(self.to_dict(), f, indent=1, default=float)
                f.write("\n")
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        return path


def load_manifest(outdir: str | Path) -> Manifest | None:
    """``OUTDIR/batch.json``, or None when there is none; :class:`FormatError` naming it when corrupt."""
    path = Path(outdir) / MANIFEST_NAME
    if not path.exists():
        return None
    text = read_user_file(path, "batch manifest", FormatError)
    try:
        tree = json.loads(text)
    except json.JSONDecodeError as e:
        raise FormatError(f"not valid JSON ({e})", path) from None
    check_format_header(tree, MANIFEST_FORMAT, MANIFEST_VERSION, path, FormatError)
    try:
        sessions = []
        for s in tree["sessions"]:
            s = dict(s)
            chunks = [ChunkEntry(**c) for c in s.pop("chunks", [])]
            sessions.append(SessionEntry(**s, chunks=chunks))
        keys = ("chunk_frames", "overlap", "executor", "created", "updated", "runs")
        return Manifest(config=tree["config"], sessions=sessions, **{k: tree[k] for k in keys if k in tree})
    except (KeyError, TypeError) as e:
        raise FormatError(f"malformed manifest ({e.__class__.__name__}: {e})", path) from None
