"""Session directories (formats.md section 1): reading, writing, validation.

A session is ``session.json`` plus ``rgb/NNNNNN.png`` (8-bit RGB) and
``depth/NNNNNN.png`` (16-bit depth along the optical axis in mm, 0 = unknown,
registered to the rgb grid). Whole-session problems raise
:class:`~handtrack_cli.errors.SessionError` naming the file; a single
unreadable frame is a *bad frame*: :meth:`Session.read` raises
:class:`BadFrame`, iteration reports it and goes on.
"""

from __future__ import annotations

import json
import math
import os
import re
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

from ..camera import Intrinsics
from ..errors import SessionError, check_format_header, read_user_file

FORMAT = "handtrack-session"
VERSION = 1
_FRAME_RE = re.compile(r"^(\d{6})\.png$")
REQUIRED_KEYS = ("format", "version", "device", "frame_count", "fps", "width", "height", "depth_unit", "intrinsics")
#: ``streams`` of session.json (formats.md 1): colour and depth (the default), or depth only.
STREAMS_RGBD = ("rgb", "depth")
STREAMS_DEPTH = ("depth",)


@dataclass(frozen=True)
class Frame:
    """One RGB-D frame: ``rgb`` (H, W, 3) uint8 RGB, or None in a depth-only session; ``depth`` (H, W)
    uint16 mm."""

    index: int
    rgb: np.ndarray | None
    depth: np.ndarray
    timestamp_s: float | None = None

    @property
    def depth_m(self) -> np.ndarray:
        """Depth in metres as float32, 0 where unknown."""
        return self.depth.astype(np.float32) * np.float32(0.001)


class BadFrame(Exception):
    """A frame whose rgb or depth file is missing or unreadable."""

    def __init__(self, index: int, path: Path, reason: str):
        self.index, self.path, self.reason = index, path, reason
        super().__init__(f"{path}: {reason}")


@dataclass
class SessionInfo:
    """The contents of ``session.json``."""

    frame_count: int
    width: int
    height: int
    fps: float
    intrinsics: Intrinsics
    device: str = "unknown"
    timestamps_s: list[float] | None = None
    created: str = ""
    notes: str = ""
    extra: dict = field(default_factory=dict)
    streams: tuple[str, ...] = STREAMS_RGBD

    @property
    def depth_only(self) -> bool:
        """True for a depth-only session (``streams = ["depth"]``, no ``rgb/``)."""
        return self.streams == STREAMS_DEPTH

    def to_json(self) -> dict:
        meta = {
            "format": FORMAT,
            "version": VERSION,
            "device": self.device,
            "frame_count": self.frame_count,
            "fps": float(self.fps),
            "width": self.width,
            "height": self.height,
            "depth_unit": "mm",
            "intrinsics": self.intrinsics.to_dict(),
        }
        if self.depth_only:
            meta["streams"] = list(self.streams)
        if self.timestamps_s is not None:
            meta["timestamps_s"] = [float(t) for t in self.timestamps_s]
        meta["created"] = self.created or utc_now()
        meta["notes"] = self.notes
        meta.update(self.extra)
        return meta


def utc_now() -> str:
    return datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


def _number(meta: dict, key: str, path: Path, positive: bool = True) -> float:
    value = meta.get(key)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise SessionError(f"{key} must be a number, got {value!r}", path)
    if positive and value <= 0:
        raise SessionError(f"{key} must be positive, got {value!r}", path)
    return float(value)


def parse_session_json(path: Path) -> SessionInfo:
    """Read and validate ``session.json``; raises :class:`SessionError`."""
    text = read_user_file(path, "session.json (not a session directory?)", SessionError)
    try:
        meta = json.loads(text)
    except ValueError as e:
        raise SessionError(f"not valid JSON ({e})", path) from None
    check_format_header(meta, FORMAT, VERSION, path, SessionError)
    for key in REQUIRED_KEYS:
        if key not in meta:
            raise SessionError(f"missing key {key!r}", path)
    if meta["depth_unit"] != "mm":
        raise SessionError(f"depth_unit must be 'mm', got {meta['depth_unit']!r}", path)
    for key in ("frame_count", "width", "height"):
        if isinstance(meta[key], bool) or not isinstance(meta[key], int) or meta[key] < (0 if key == "frame_count" else 1):
            raise SessionError(f"{key} must be a {'non-negative' if key == 'frame_count' else 'positive'} integer, "
                               f"got {meta[key]!r}", path)
    fps = _number(meta, "fps", path)
    k = meta["intrinsics"]
    if not isinstance(k, dict):
        raise SessionError("intrinsics must be an object {fx, fy, cx, cy}", path)
    try:
        intr = Intrinsics(*(_number(k, key, path, positive=key in ("fx", "fy")) for key in ("fx", "fy", "cx", "cy")))
    except SessionError as e:
        raise SessionError(f"intrinsics.{e.message}", path) from None
    streams = meta.get("streams", list(STREAMS_RGBD))
    if streams not in (list(STREAMS_RGBD), list(STREAMS_DEPTH)):
        raise SessionError(f'streams must be ["rgb", "depth"] or ["depth"], got {streams!r}', path)
    ts = meta.get("timestamps_s")
    if ts is not None:
        if not isinstance(ts, list) or len(ts) != meta["frame_count"]:
            n = len(ts) if isinstance(ts, list) else "non-list"
            raise SessionError(f"{n} timestamps_s for {meta['frame_count']} frames", path)
        if not all(isinstance(t, (int, float)) and not isinstance(t, bool) and math.isfinite(t) for t in ts):
            raise SessionError("timestamps_s must be finite numbers", path)
    if not isinstance(meta["device"], str):
        raise SessionError(f"device must be a string, got {meta['device']!r}", path)
    known = set(REQUIRED_KEYS) | {"timestamps_s", "created", "notes", "streams"}
    return SessionInfo(
        frame_count=meta["frame_count"], width=meta["width"], height=meta["height"], fps=fps,
        intrinsics=intr, device=str(meta["device"]), timestamps_s=ts,
        created=str(meta.get("created", "")), notes=str(meta.get("notes", "")),
        extra={k2: v for k2, v in meta.items() if k2 not in known}, streams=tuple(streams),
    )


def _frame_indices(folder: Path) -> set[int]:
    return {int(m.group(1)) for name in os.listdir(folder) if (m := _FRAME_RE.match(name))}


#: File name suffixes of the images readers accept (sessions, imports, skin data sets), lower case.
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm", ".pgm", ".pnm", ".webp")


#: The first bytes of every PNG file, and the chunk type that ends one.
PNG_SIGNATURE, PNG_END = b"\x89PNG\r\n\x1a\n", b"IEND"


def read_image(path: Path, flags: int = cv2.IMREAD_UNCHANGED) -> np.ndarray | None:
    """An image file decoded by OpenCV (BGR order, as stored), or None when missing or unreadable.

    cv2.imread prints warnings for corrupt files; the bytes are read here and decoded. A PNG without
    its end chunk (a file cut short: an interrupted copy) is unreadable without being decoded, since
    libpng would print its own error line.
    """
    try:
        data = np.fromfile(path, dtype=np.uint8)
    except OSError:
        return None
    if data.size == 0:
        return None
    head = data[:8].tobytes()
    if head == PNG_SIGNATURE[:len(head)] and PNG_END not in data[-64:].tobytes():
        return None
    return cv2.imdecode(data, flags)


def _wxh(shape: tuple[int, ...]) -> str:
    """An image shape (h, w, ...) as 'WxH'."""
    return f"{shape[1]}x{shape[0]}"


#: Frames whose files decode that :class:`Session` checks at most for the session's size and bit depth.
PROBE_FRAMES = 5


class Session:
    """A session directory opened for reading.

    ``Session(path)`` validates ``session.json``, the folders and the frame
    count, and probes the first readable frames for size and bit depth (one of
    them must pass: a bad frame is read as one, :class:`BadFrame`). A
    depth-only session (``streams = ["depth"]``) has no ``rgb/``; its frames'
    ``rgb`` is None.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        if not self.path.is_dir():
            raise SessionError("is a file, not a session directory" if self.path.exists() else
                               "no such session directory", self.path)
        self.info = parse_session_json(self.path / "session.json")
        n = self.info.frame_count
        found = {}
        #: frames of each stream beyond ``frame_count`` (a recorder killed between two of its flushes of
        #: session.json leaves some): not part of the session; ``handtrack check`` lists them
        self.beyond: dict[str, int] = {}
        for sub in self.info.streams:
            folder = self.path / sub
            if not folder.is_dir():
                raise SessionError(f"missing folder {sub}/", folder)
            files = _frame_indices(folder)
            found[sub] = {i for i in files if i < n}
            self.beyond[sub] = len(files) - len(found[sub])
        # a frame missing from a stream is a bad frame (formats.md), whichever frame it is, the last ones too;
        # a session without one frame file is not a session
        if n and not any(found.values()):
            raise SessionError(f"frame_count is {n} but no stream holds a frame file "
                               f"({', '.join(s + '/' for s in self.info.streams)} empty)", self.path)
        self._probe(sorted(found["depth"]) if self.depth_only else sorted(found["rgb"] & found["depth"]))

    # -- validation ---------------------------------------------------------
    def _probe(self, indices: list[int]) -> None:
        """Check size and bit depth on the frames' files: the session is fine when one of the first
        :data:`PROBE_FRAMES` frames that decode passes (a bad frame 0 is a bad frame, not a bad session);
        else the first one's problem is the error."""
        problem, first_bad, tried = None, None, 0
        for i in indices:
            rgb_p, dep_p = self.rgb_path(i), self.depth_path(i)
            dep = read_image(dep_p)
            rgb = None if self.depth_only or dep is None else read_image(rgb_p)
            if dep is None or (rgb is None and not self.depth_only):
                first_bad = first_bad or (dep_p if dep is None else rgb_p)
                continue
            found = self._frame_problem(rgb, dep, rgb_p, dep_p)
            if found is None:
                return
            problem, tried = problem or found, tried + 1
            if tried >= PROBE_FRAMES:
                break
        if problem is not None:
            raise SessionError(*problem)
        if first_bad is not None:
            raise SessionError("unreadable PNG (no frame of the session decodes)", first_bad)

    def _frame_problem(self, rgb: np.ndarray | None, dep: np.ndarray, rgb_p: Path, dep_p: Path
                       ) -> tuple[str, Path] | None:
        """What is wrong with one frame's decoded files (``rgb`` None: depth-only), as (message, file), or None."""
        size = (self.info.height, self.info.width)
        if dep.dtype != np.uint16:
            return f"depth must be 16-bit (mm), got {dep.dtype.itemsize * 8}-bit", dep_p
        if dep.ndim != 2:
            return f"depth must be single-channel, got {dep.shape[2]} channels", dep_p
        if rgb is not None:
            if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
                return f"rgb must be 8-bit 3-channel, got {rgb.dtype} {rgb.shape}", rgb_p
            if rgb.shape[:2] != dep.shape:
                if rgb.shape[:2] == size:  # the depth is the odd one
                    return f"depth is {_wxh(dep.shape)} but rgb {rgb_p.name} and session.json are {_wxh(size)}", dep_p
                if dep.shape == size:
                    return f"rgb is {_wxh(rgb.shape)} but depth {dep_p.name} and session.json are {_wxh(size)}", rgb_p
                return f"rgb is {_wxh(rgb.shape)} but depth {dep_p.name} is {_wxh(dep.shape)}", rgb_p
        if dep.shape != size:
            return f"frame size {_wxh(dep.shape)} differs from session.json's {_wxh(size)}", dep_p
        return None

    # -- access -------------------------------------------------------------
    def __len__(self) -> int:
        return self.info.frame_count

    @property
    def depth_only(self) -> bool:
        """True when the session has no colour (``streams = ["depth"]``)."""
        return self.info.depth_only

    def require_colour(self, what: str) -> None:
        """A one-line :class:`SessionError` naming the session when it is depth-only and ``what`` needs colour."""
        if self.depth_only:
            raise SessionError(f"is a depth-only session (streams = [\"depth\"]); {what} needs colour (rgb/)",
                               self.path)

    @property
    def intrinsics(self) -> Intrinsics:
        return self.info.intrinsics

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels."""
        return self.info.width, self.info.height

    def rgb_path(self, index: int) -> Path:
        return self.path / "rgb" / f"{index:06d}.png"

    def depth_path(self, index: int) -> Path:
        return self.path / "depth" / f"{index:06d}.png"

    @property
    def ground_truth_path(self) -> Path:
        return self.path / "ground_truth.h5"

    def read(self, index: int) -> Frame:
        """Read frame ``index``; raises :class:`BadFrame` if it cannot be used."""
        if not 0 <= index < len(self):
            raise IndexError(index)
        w, h = self.size
        rgb_p, dep_p = self.rgb_path(index), self.depth_path(index)
        rgb = None
        if not self.depth_only:
            bgr = read_image(rgb_p)
            if bgr is None:
                raise BadFrame(index, rgb_p, "missing or unreadable")
            if bgr.ndim != 3 or bgr.shape[2] != 3 or bgr.dtype != np.uint8:
                raise BadFrame(index, rgb_p, f"want 8-bit 3-channel, got {bgr.dtype} {bgr.shape}")
            if bgr.shape[:2] != (h, w):
                raise BadFrame(index, rgb_p, f"size {bgr.shape[1]}x{bgr.shape[0]} differs from {w}x{h}")
            rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        depth = read_image(dep_p)
        if depth is None:
            raise BadFrame(index, dep_p, "missing or unreadable")
        if depth.dtype != np.uint16 or depth.ndim != 2:
            raise BadFrame(index, dep_p, f"want 16-bit single channel, got {depth.dtype} {depth.shape}")
        if depth.shape != (h, w):
            raise BadFrame(index, dep_p, f"size {depth.shape[1]}x{depth.shape[0]} differs from {w}x{h}")
        ts = self.info.timestamps_s[index] if self.info.timestamps_s else index / self.info.fps
        return Frame(index=index, rgb=rgb, depth=depth, timestamp_s=float(ts))

    def frames(self, indices=None) -> Iterator[Frame | BadFrame]:
        """Yield each frame of ``indices`` (default all), or the :class:`BadFrame` in its place."""
        for i in range(len(self)) if indices is None else indices:
            try:
                yield self.read(i)
            except BadFrame as bad:
                yield bad


def _write_png(path: Path, image: np.ndarray) -> None:
    """Encode ``image`` as PNG and write it; a full disk raises OSError (ENOSPC).

    ``cv2.imwrite`` is not used: it reports success even when the disk is full
    (it does not check the buffered writes), leaving a truncated PNG.
    """
    ok, data = cv2.imencode(".png", image)
    if not ok:
        raise OSError(f"{path}: could not encode PNG")
    with open(path, "wb") as f:
        f.write(data.tobytes())


class SessionWriter:
    """Writes a session directory frame by frame.

    ``session.json`` is rewritten atomically (write + rename) by :meth:`flush`
    and :meth:`close`, so the directory is a valid session holding every frame
    written so far at any moment a flush has happened. ``streams =
    ("depth",)`` writes a depth-only session (no ``rgb/``; :meth:`write` takes
    ``rgb = None``).
    """

    def __init__(self, path: str | Path, width: int, height: int, intrinsics: Intrinsics, fps: float = 30.0,
                 device: str = "unknown", notes: str = "", overwrite: bool = False,
                 streams: tuple[str, ...] = STREAMS_RGBD):
        streams = tuple(streams)
        if streams not in (STREAMS_RGBD, STREAMS_DEPTH):
            raise ValueError(f"streams must be {STREAMS_RGBD} or {STREAMS_DEPTH}, got {streams}")
        self.path = Path(path)
        if (self.path / "session.json").exists():
            if not overwrite:
                raise SessionError("already holds a session (choose another directory, or --overwrite)", self.path)
            # overwrite: the old session's frames and ground truth must not outlive it
            for sub in ("rgb", "depth"):
                if (self.path / sub).is_dir():
                    for f in (self.path / sub).glob("[0-9][0-9][0-9][0-9][0-9][0-9].png"):
                        f.unlink()
            (self.path / "ground_truth.h5").unlink(missing_ok=True)
        for sub in streams:
            (self.path / sub).mkdir(parents=True, exist_ok=True)
        self.info = SessionInfo(frame_count=0, width=width, height=height, fps=fps, intrinsics=intrinsics,
                                device=device, timestamps_s=[], created=utc_now(), notes=notes, streams=streams)
        self.flush()

    def write(self, rgb: np.ndarray | None, depth: np.ndarray, timestamp_s: float | None = None) -> int:
        """Append one frame: ``rgb`` (H, W, 3) uint8 RGB (None in a depth-only session), ``depth`` (H, W)
        uint16 mm. Returns its index."""
        h, w = self.info.height, self.info.width
        if self.info.depth_only:
            if rgb is not None:
                raise ValueError("a depth-only session takes rgb = None")
        elif rgb is None or rgb.shape != (h, w, 3) or rgb.dtype != np.uint8:
            raise ValueError(f"rgb must be uint8 {h}x{w}x3, got {getattr(rgb, 'dtype', None)} "
                             f"{getattr(rgb, 'shape', None)}")
        if depth.shape != (h, w) or depth.dtype != np.uint16:
            raise ValueError(f"depth must be uint16 {h}x{w}, got {depth.dtype} {depth.shape}")
        i = self.info.frame_count
        if rgb is not None:
            _write_png(self.path / "rgb" / f"{i:06d}.png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        _write_png(self.path / "depth" / f"{i:06d}.png", depth)
        if timestamp_s is None:
            timestamp_s = i / self.info.fps
        self.info.timestamps_s.append(float(timestamp_s))
        self.info.frame_count = i + 1
        return i

    def flush(self) -> None:
        tmp = self.path / "session.json.tmp"
        tmp.write_text(json.dumps(self.info.to_json(), indent=1))
        os.replace(tmp, self.path / "session.json")

    def close(self) -> None:
        self.flush()

    def __enter__(self) -> "SessionWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass
class SessionStats:
    """What ``handtrack info`` reports."""

    frames: int
    good_frames: int
    bad_frames: list[dict]
    depth_min_mm: float | None
    depth_median_mm: float | None
    depth_max_mm: float | None
    missing_percent: float | None


def session_stats(session: Session, progress=None) -> SessionStats:
    """Depth statistics over all good frames and the list of bad frames.

    The median is that of the per-mm histogram of every valid pixel (exact for
    integer depth). ``progress`` wraps the frame iterator (e.g. tqdm).
    """
    hist = np.zeros(65536, dtype=np.int64)
    missing = total = 0
    bad = []
    it = session.frames()
    for item in progress(it, total=len(session)) if progress else it:
        if isinstance(item, BadFrame):
            bad.append({"index": item.index, "file": str(item.path), "reason": item.reason})
            continue
        d = item.depth
        hist += np.bincount(d.ravel(), minlength=65536)
        total += d.size
    missing = int(hist[0])
    valid = hist.copy()
    valid[0] = 0
    nvalid = int(valid.sum())
    if nvalid:
        nz = np.flatnonzero(valid)
        cdf = np.cumsum(valid)
        median = float(np.searchsorted(cdf, (nvalid + 1) / 2))
        dmin, dmax = float(nz[0]), float(nz[-1])
    else:
        median = dmin = dmax = None
    return SessionStats(
        frames=len(session), good_frames=len(session) - len(bad), bad_frames=bad,
        depth_min_mm=dmin, depth_median_mm=median, depth_max_mm=dmax,
        missing_percent=(100.0 * missing / total) if total else None,
    )
