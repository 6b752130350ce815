"""What a batch tracks: sessions from paths, globs and ``@list.txt``; their output names; their tasks.

A session argument is a session directory, a glob (``'data/*'``, expanded
here so it also works when the shell did not) or ``@FILE``: a text file of
paths or globs, one per line, relative to the file's folder (blank lines and
``#`` comments skipped). A session named twice is tracked once.

Each session's output is ``OUTDIR/<name>.h5`` with ``name`` its folder's
name; sessions sharing a name get their parent folders' names joined in
front (``a/wave``, ``b/wave`` -> ``a_wave``, ``b_wave``), and names a batch
already gave keep them on a re-run.

A session is one task, or with ``chunk_frames`` C it is cut into chunks of C
frames ``[first, first + C)``; a chunk after the first is tracked from
``first - overlap`` (re-initialised there from the blob, as after a loss),
and the warm-up rows before ``first`` are dropped when the chunks are joined.
"""

from __future__ import annotations

import glob
import os
from dataclasses import dataclass
from pathlib import Path

from ..errors import HandtrackError, read_user_file
from .manifest import ChunkEntry

_GLOB_CHARS = set("*?[")


def _expand_one(text: str, base: Path, origin: str) -> list[Path]:
    path = Path(os.path.expanduser(text))
    if not path.is_absolute():
        path = base / path
    if _GLOB_CHARS & set(text):
        found = sorted(Path(p) for p in glob.glob(str(path)) if Path(p).is_dir())
        if not found:
            raise HandtrackError(f"{origin}: {text!r} matches no directory")
        return found
    return [path]


def expand_sources(sources: list[str], cwd: str | Path | None = None) -> list[Path]:
    """Absolute session paths (not yet opened) from the command's arguments, in order, each once."""
    cwd = Path(cwd or os.getcwd())
    paths: list[Path] = []
    for arg in sources:
        if arg.startswith("@"):
            listing = Path(os.path.expanduser(arg[1:]))
            listing = listing if listing.is_absolute() else cwd / listing
            text = read_user_file(listing, "session list")
            for number, line in enumerate(text.splitlines(), 1):
                line = line.split("#", 1)[0].strip()
                if line:
                    paths += _expand_one(line, listing.parent, f"{listing}:{number}")
        else:
            paths += _expand_one(arg, cwd, "session argument")
    if not paths:
        raise HandtrackError("no sessions given")
    unique: dict[str, Path] = {}
    for p in paths:
        unique.setdefault(os.path.normpath(os.path.abspath(p)), Path(os.path.normpath(os.path.abspath(p))))
    return list(unique.values())


def _safe(text: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in text).strip(".") or "session"


def assign_names(paths: list[Path], known: dict[str, str] | None = None) -> dict[str, str]:
    """``{absolute path: output name}``: the folder's name, made unique with parent folder names.

    ``known`` (path -> name, from an earlier run's manifest) is kept as it is;
    a new session never takes a name already given, and one whose folder name
    an earlier session had gets its parents' names too.
    """
    known = dict(known or {})
    names = {str(p): known[str(p)] for p in paths if str(p) in known}
    taken = set(known.values())
    new = [p for p in paths if str(p) not in names]
    depth = {str(p): 1 for p in new}
    known_folders = {Path(k).name for k in known}  # a folder name an earlier session had is ambiguous too

    def candidate(p: Path) -> str:
        parts = p.parts[-depth[str(p)]:]
        return _safe("_".join(x for x in parts if x != os.sep))

    for _ in range(64):
        cands = {str(p): candidate(p) for p in new}
        counts: dict[str, int] = {}
        for c in cands.values():
            counts[c] = counts.get(c, 0) + 1
        clash = [p for p in new if counts[cands[str(p)]] > 1 or cands[str(p)] in taken
                 or (depth[str(p)] == 1 and p.name in known_folders)]
        if not clash:
            break
        grown = False
        for p in clash:
            if depth[str(p)] < len(p.parts) - 1:
                depth[str(p)] += 1
                grown = True
        if not grown:
            break
    for p in new:
        name, k = candidate(p), 2
        base = name
        while name in taken:  # still a clash after every parent folder: number it
            name, k = f"{base}-{k}", k + 1
        names[str(p)] = name
        taken.add(name)
    return names


def plan_chunks(frames: int, chunk_frames: int | None, overlap: int) -> list[ChunkEntry]:
    """The tasks of a session of ``frames`` frames: one, or chunks of ``chunk_frames`` with
    ``overlap`` warm-up frames before each chunk but the first."""
    if chunk_frames is None or chunk_frames >= frames:
        return [ChunkEntry(0, 0, frames, 0)]
    if chunk_frames < 1 or overlap < 0:
        raise HandtrackError(f"--chunk must be >= 1 and --overlap >= 0 (got {chunk_frames}, {overlap})")
    return [ChunkEntry(k, a, min(a + chunk_frames, frames), max(0, a - overlap))
            for k, a in enumerate(range(0, frames, chunk_frames))]


@dataclass(frozen=True)
class Task:
    """One unit of work sent to a worker: track ``session`` frames ``[tracked_from, end)`` into
    ``partial`` (resumed if it exists), renamed to ``output`` when whole.

    Everything a worker needs is in here (paths on shared storage, the
    configuration as JSON), so a task is pure: the same task gives the same rows
    on any worker, also when it is rerun after a worker died.
    """

    name: str  # the session's output name
    chunk: int  # chunk index (0 for an unchunked session)
    session: str  # absolute session path
    tracked_from: int
    first: int  # first frame whose row the session's output keeps
    end: int
    output: str  # the finished file: OUTDIR/<name>.h5, or the chunk's file under OUTDIR/.chunks/
    config_json: str

    @property
    def partial(self) -> str:
        """The file written while the task runs."""
        return self.output + ".part"

    @property
    def lock(self) -> str:
        """A file locked (flock) while a worker runs the task, so only one ever writes ``partial``."""
        return str(lock_path(self.output))

    @property
    def frames(self) -> int:
        return self.end - self.tracked_from

    @property
    def key(self) -> str:
        return f"handtrack-{self.name}-{self.chunk}"


CHUNK_DIR = ".chunks"


def lock_path(output: str | Path) -> Path:
    """The lock file of the task whose finished file is ``output``."""
    return Path(f"{output}.lock")


def chunk_output(outdir: str | Path, name: str, chunk: ChunkEntry, chunked: bool) -> Path:
    """Where a task's finished file goes: the session's output, or ``OUTDIR/.chunks/<name>/NNNN.h5``."""
    outdir = Path(outdir)
    if not chunked:
        return outdir / f"{name}.h5"
    return outdir / CHUNK_DIR / name / f"{chunk.index:04d}.h5"
