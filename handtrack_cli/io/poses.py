"""HDF5 files of the contract: ``poses.h5`` (formats.md 2) and ``ground_truth.h5`` (3).

:class:`PosesWriter` appends one row per frame and flushes it at once, so an
interrupted run keeps every finished frame and ``--resume`` continues from
the last row. Files are opened without HDF5 file locking so that
``evaluate`` or ``report`` can read a file that ``track`` is still writing. :func:`read_poses` and
:func:`read_ground_truth` validate what they read and raise
:class:`~handtrack_cli.errors.FormatError` naming the file.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable

import h5py
import numpy as np

from .. import __version__
from ..errors import FormatError, HandtrackError
from ..pose import KEYPOINT_NAMES, POSE_NAMES
from .hdf5 import _check_header, _check_names, _open_h5, _str, first_out_of_order
from .session import utc_now

STATUS_TRACKED, STATUS_NO_HAND, STATUS_REINITIALISED, STATUS_BAD_FRAME = 0, 1, 2, 3
STATUS_NAMES = {0: "tracked", 1: "no hand", 2: "re-initialised", 3: "bad frame"}

POSES_FORMAT = "handtrack-poses"

_ROW_DATASETS = {
    "frame_index": (np.int32, ()),
    "poses": (np.float32, (23,)),
    "keypoints": (np.float32, (21, 3)),
    "score": (np.float32, ()),
    "energy": (np.float32, (3,)),
    "status": (np.uint8, ()),
}

#: Integer row datasets whose values have a meaning: (lowest, highest), what they mean (read_poses refuses others).
_VALUE_RANGES = {"status": ((STATUS_TRACKED, STATUS_BAD_FRAME),
                            ", ".join(f"{code} {name}" for code, name in STATUS_NAMES.items()))}

#: Free space (bytes) on a poses.h5's disk below which its writer stops before the next row (PosesWriter).
MIN_FREE_BYTES = 16 * 2 ** 20

#: Optional per-row datasets of the landmark network's answer (written when the tracker runs it): the 21
#: landmarks in image pixels and the presence score, NaN where the network did not run on the frame.
_LANDMARK_DATASETS = {
    "landmarks/uv": (np.float32, (21, 2)),
    "landmarks/presence": (np.float32, ()),
}

#: Optional per-row datasets of the session's adapted skin colour after the row's frame (written when the
#: skin adapts, ``adapt.enabled``): how many frames it has adapted to (0: the prior alone), the running mean
#: of the hand's (U, V) colour and its second moment, NaN before the first adaptation. ``--resume`` goes on
#: from them, so a resumed run classifies skin as an uninterrupted one.
_SKIN_DATASETS = {
    "skin/updates": (np.int32, ()),
    "skin/uv_mean": (np.float64, (2,)),
    "skin/uv_second_moment": (np.float64, (2, 2)),
}


@dataclass
class PoseRow:
    """One tracked frame, as written to ``poses.h5``."""

    frame_index: int
    pose: np.ndarray  # (23,)
    keypoints: np.ndarray  # (21, 3) metres, camera frame
    score: float
    energy: np.ndarray  # (3,) F1, F2, F3
    status: int
    timing: dict[str, float] = field(default_factory=dict)  # seconds per stage
    swarm_hypotheses: np.ndarray | None = None  # (P, 23) last generation (``track --save-swarm``)
    swarm_scores: np.ndarray | None = None  # (P,) their scores F
    landmarks_uv: np.ndarray | None = None  # (21, 2) the network's landmarks, pixels (None: it did not run)
    landmarks_presence: float = float("nan")  # their presence score
    skin_updates: int = 0  # frames the session's skin colour has adapted to after this one (0: the prior)
    skin_uv_mean: np.ndarray | None = None  # (2,) the adapted (U, V) mean (None: not adapted)
    skin_uv_second_moment: np.ndarray | None = None  # (2, 2) its second moment


def same_session(written: str, given: str) -> bool:
    """Whether two spellings of a session's path (as two runs were given them) name the same folder: the
    same text, or the same existing folder from here (``s60``, ``./s60/``, ``/abs/s60``)."""
    if written == given:
        return True
    try:
        return os.path.samefile(written, given)
    except OSError:
        return False


def recorded_session(attrs: dict, poses_path: Path) -> Path | None:
    """The session a poses.h5 (its attributes ``attrs``, at ``poses_path``) was tracked from, when it still
    exists: its ``session`` attribute as given (from here) or relative to the file's folder, whichever holds a
    ``session.json`` or ``ground_truth.h5``; None otherwise (the attribute is the path as ``track`` was given it)."""
    recorded = str(attrs.get("session", "") or "")
    if not recorded:
        return None
    for base in (Path(recorded), Path(poses_path).parent / recorded):
        if (base / "session.json").is_file() or (base / "ground_truth.h5").is_file():
            return base
    return None


class PosesWriter:
    """Append-only writer of ``poses.h5`` with one flush per row.

    ``stages`` names the ``timing/<stage>`` datasets (fixed for the file).
    ``attrs`` are the file attributes of formats.md 2 (``config``,
    ``skin_model``, ``hand_model``, ``session``); ``format``, ``version``,
    the name lists, ``software_version`` and ``created`` are added here.
    With ``swarm_particles`` P, each row also stores the last generation's
    hypotheses in ``swarm/hypotheses`` (N, P, 23) and ``swarm/scores`` (N, P).
    With ``landmarks``, each row also stores the landmark network's answer in
    ``landmarks/uv`` (N, 21, 2) pixels and ``landmarks/presence`` (N,), NaN
    where it did not run. With ``skin``, each row also stores the adapted
    skin colour after its frame (``skin/updates``, ``skin/uv_mean``,
    ``skin/uv_second_moment``). With ``resume=True`` an existing file is
    opened and extended; its rows are available as :attr:`done` (set of
    frame indices); with ``keep_rows`` only its first that many rows are
    kept (the rest are tracked again).
    """

    def __init__(self, path: str | Path, stages: Iterable[str], attrs: dict[str, str], resume: bool = False,
                 swarm_particles: int | None = None, keep_rows: int | None = None, landmarks: bool = False,
                 skin: bool = False):
        self.path = Path(path)
        self.stages = tuple(stages)
        self.swarm_particles = swarm_particles
        self.landmarks = landmarks
        self.skin = skin
        self._ensure_space(None)
        if resume and self.path.exists():
            self._open_existing(attrs, keep_rows)
        else:
            self._create(attrs)

    def _ensure_space(self, row: int | None) -> None:
        """Stop before row ``row`` (None: before opening the file) while every row written is still readable: with less than
        :data:`MIN_FREE_BYTES` free on the file's disk (HDF5 cut off mid-write by a full disk can lose the
        whole file), a one-line error; the rows before it are kept and ``--resume`` continues them."""
        try:
            st = os.statvfs(self.path.parent)
        except (OSError, AttributeError):  # (no statvfs: Windows)
            return
        free = st.f_bavail * st.f_frsize
        if free < MIN_FREE_BYTES:
            where = "before writing" if row is None else f"before row {row}"
            raise HandtrackError(f"only {free / 2 ** 20:.1f} MiB left on its disk: stopped {where} (the rows written "
                                 "are kept; free some space, then --resume)", self.path)

    def _create(self, attrs: dict[str, str]) -> None:
        try:
            f = h5py.File(self.path, "w", locking=False)
        except OSError as e:
            raise FormatError(f"cannot create ({e})", self.path) from None
        for name, (dtype, tail) in _ROW_DATASETS.items():
            f.create_dataset(name, shape=(0, *tail), maxshape=(None, *tail), dtype=dtype, chunks=(64, *tail))
        for stage in self.stages:
            f.create_dataset(f"timing/{stage}", shape=(0,), maxshape=(None,), dtype=np.float32, chunks=(64,))
        if self.swarm_particles:
            p = self.swarm_particles
            f.create_dataset("swarm/hypotheses", shape=(0, p, 23), maxshape=(None, p, 23), dtype=np.float32,
                             chunks=(1, p, 23))
            f.create_dataset("swarm/scores", shape=(0, p), maxshape=(None, p), dtype=np.float32, chunks=(1, p))
        optional = {**(_LANDMARK_DATASETS if self.landmarks else {}), **(_SKIN_DATASETS if self.skin else {})}
        for name, (dtype, tail) in optional.items():
            f.create_dataset(name, shape=(0, *tail), maxshape=(None, *tail), dtype=dtype, chunks=(64, *tail))
        f.attrs["format"] = POSES_FORMAT
        f.attrs["version"] = 1
        f.attrs["pose_names"] = list(POSE_NAMES)
        f.attrs["keypoint_names"] = list(KEYPOINT_NAMES)
        f.attrs["software_version"] = __version__
        f.attrs["created"] = utc_now()
        for key, value in attrs.items():
            f.attrs[key] = value
        f.flush()  # a run killed before its first row leaves a file --resume can open
        self.file = f
        self.done: set[int] = set()
        self.last_frame: int | None = None

    def _open_existing(self, attrs: dict[str, str], keep_rows: int | None = None) -> None:
        read_poses(self.path)  # validates
        try:
            f = h5py.File(self.path, "a", locking=False)
        except OSError as e:
            raise FormatError(f"cannot reopen for --resume ({e})", self.path) from None
        missing = [s for s in self.stages if f"timing/{s}" not in f]
        if missing:
            f.close()
            raise FormatError(f"cannot resume: no timing/{missing[0]} dataset (written by another version?)",
                              self.path)
        written = _str(f.attrs.get("session", ""))
        if "session" in attrs and not same_session(written, attrs["session"]):
            f.close()
            raise FormatError(f"cannot resume: written for session {written!r}, not {attrs['session']!r}",
                              self.path)
        if self.swarm_particles and "swarm/hypotheses" not in f:
            f.close()
            raise FormatError("cannot resume with --save-swarm: the file has no swarm datasets", self.path)
        if "swarm/hypotheses" in f:
            self.swarm_particles = f["swarm/hypotheses"].shape[1]
        self.landmarks = all(name in f for name in _LANDMARK_DATASETS)
        self.skin = all(name in f for name in _SKIN_DATASETS)  # a file without them goes on without them
        rows = f["frame_index"].shape[0] if keep_rows is None else min(keep_rows, f["frame_index"].shape[0])
        f["frame_index"].resize(rows, axis=0)  # first: frame_index's length counts the complete rows
        f.visititems(lambda name, d: d.resize(rows, axis=0) if isinstance(d, h5py.Dataset) else None)
        self.file = f
        idx = f["frame_index"][()]
        self.done = set(int(i) for i in idx)
        self.last_frame = int(idx[-1]) if len(idx) else None

    def __len__(self) -> int:
        """Complete rows: ``frame_index`` is written last of a row's datasets."""
        return self.file["frame_index"].shape[0]

    def append(self, row: PoseRow) -> None:
        """Write one row and flush it to disk."""
        if self.last_frame is not None and row.frame_index <= self.last_frame:
            raise ValueError(f"frame_index {row.frame_index} not after {self.last_frame}")
        n = len(self)
        values = {
            "poses": row.pose, "keypoints": row.keypoints, "score": row.score, "energy": row.energy,
            "status": row.status, **{f"timing/{stage}": row.timing.get(stage, 0.0) for stage in self.stages},
        }
        if self.swarm_particles:
            p = self.swarm_particles
            values["swarm/hypotheses"] = (np.full((p, 23), np.nan, np.float32) if row.swarm_hypotheses is None
                                          else row.swarm_hypotheses)
            values["swarm/scores"] = np.full(p, np.nan, np.float32) if row.swarm_scores is None else row.swarm_scores
        if self.landmarks:
            values["landmarks/uv"] = np.full((21, 2), np.nan, np.float32) if row.landmarks_uv is None \
                else row.landmarks_uv
            values["landmarks/presence"] = row.landmarks_presence
        if self.skin:
            adapted = row.skin_updates > 0 and row.skin_uv_mean is not None
            values["skin/updates"] = row.skin_updates if adapted else 0
            values["skin/uv_mean"] = row.skin_uv_mean if adapted else np.full(2, np.nan)
            values["skin/uv_second_moment"] = row.skin_uv_second_moment if adapted else np.full((2, 2), np.nan)
        values["frame_index"] = row.frame_index  # last: frame_index's length counts the complete rows
        self._ensure_space(n)
        try:
            for name, value in values.items():
                d = self.file[name]
                d.resize(n + 1, axis=0)
                d[n] = value
            self.file.flush()
        except (OSError, RuntimeError) as e:  # the disk filled faster than the check above saw
            raise HandtrackError(f"cannot write row {n} ({e.__class__.__name__}: {' '.join(str(e).split())[:160]})",
                                 self.path) from None
        self.last_frame = row.frame_index
        self.done.add(row.frame_index)

    def set_attributes(self, attrs: dict[str, str]) -> None:
        """Replace file attributes (e.g. ``hand_model`` once the tracker has learned the hand) and flush."""
        for key, value in attrs.items():
            self.file.attrs[key] = value
        self.file.flush()

    def close(self) -> None:
        if getattr(self, "file", None) is not None and self.file.id.valid:
            self.file.close()

    def __enter__(self) -> "PosesWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass
class Poses:
    """The contents of a ``poses.h5`` file."""

    frame_index: np.ndarray  # (N,) int
    poses: np.ndarray  # (N, 23)
    keypoints: np.ndarray  # (N, 21, 3)
    score: np.ndarray  # (N,)
    energy: np.ndarray  # (N, 3)
    status: np.ndarray  # (N,) uint8
    timing: dict[str, np.ndarray]  # stage -> (N,) seconds
    attrs: dict[str, object]
    swarm_hypotheses: np.ndarray | None = None  # (N, P, 23) when written with --save-swarm
    swarm_scores: np.ndarray | None = None  # (N, P)
    landmarks_uv: np.ndarray | None = None  # (N, 21, 2) pixels, when the tracker ran the landmark network
    landmarks_presence: np.ndarray | None = None  # (N,)
    skin_updates: np.ndarray | None = None  # (N,) int32, when the skin colour adapted (adapt.enabled)
    skin_uv_mean: np.ndarray | None = None  # (N, 2) float64, NaN before the first adaptation
    skin_uv_second_moment: np.ndarray | None = None  # (N, 2, 2) float64

    def __len__(self) -> int:
        return len(self.frame_index)

    @property
    def config(self) -> dict:
        return json.loads(self.attrs.get("config", "{}"))

    def json_attr(self, key: str):
        """The attribute ``key`` parsed as JSON; None when absent or not JSON."""
        text = self.attrs.get(key, "")
        try:
            return json.loads(text) if text else None
        except (TypeError, ValueError):
            return None

    def row(self, i: int) -> PoseRow:
        """Row ``i`` as a :class:`PoseRow` (to write it into another file): every dataset the file has, its
        timings included."""
        marks, skin = self.landmarks_uv is not None, self.skin_updates is not None
        return PoseRow(int(self.frame_index[i]), self.poses[i], self.keypoints[i], float(self.score[i]), self.energy[i],
                       int(self.status[i]), {s: float(t[i]) for s, t in self.timing.items()},
                       None if self.swarm_hypotheses is None else self.swarm_hypotheses[i],
                       None if self.swarm_scores is None else self.swarm_scores[i],
                       self.landmarks_uv[i] if marks else None,
                       float(self.landmarks_presence[i]) if marks else float("nan"),
                       int(self.skin_updates[i]) if skin else 0, self.skin_uv_mean[i] if skin else None,
                       self.skin_uv_second_moment[i] if skin else None)

    def head(self, n: int) -> "Poses":
        """The first ``n`` rows (the same attributes)."""
        cut = lambda a: None if a is None else a[:n]  # noqa: E731
        return Poses(self.frame_index[:n], self.poses[:n], self.keypoints[:n], self.score[:n], self.energy[:n],
                     self.status[:n], {k: v[:n] for k, v in self.timing.items()}, self.attrs,
                     cut(self.swarm_hypotheses), cut(self.swarm_scores), cut(self.landmarks_uv),
                     cut(self.landmarks_presence), cut(self.skin_updates), cut(self.skin_uv_mean),
                     cut(self.skin_uv_second_moment))


def count_rows(path: str | Path) -> int | None:
    """Complete rows of a ``poses.h5`` that may still be being written (``frame_index``'s length);
    None when the file is missing or cannot be read now. Cheap: reads no data."""
    try:
        with h5py.File(path, "r", locking=False) as f:
            return int(f["frame_index"].shape[0])
    except (OSError, KeyError, ValueError, TypeError):
        return None


def _read_rows(f: h5py.File, name: str, dtype, tail: tuple[int, ...], n: int, path: Path) -> np.ndarray:
    """The first ``n`` rows of dataset ``name`` (N, *tail) as ``dtype``; it may hold one more (the
    partial-row rule). Raises :class:`FormatError` when it is missing or of another shape."""
    if name not in f or not isinstance(f[name], h5py.Dataset):
        raise FormatError(f"missing dataset {name!r}", path)
    d = f[name]
    if len(d.shape) < 1 or tuple(d.shape[1:]) != tail:
        raise FormatError(f"dataset {name} has shape {d.shape}, want (N, {', '.join(map(str, tail))})", path)
    if d.shape[0] not in (n, n + 1):
        raise FormatError(f"dataset {name} has {d.shape[0]} rows, frame_index {n}", path)
    rows = d[:n]
    if name in _VALUE_RANGES:  # checked before the cast: a uint16 status of 256 must not become 0, 'tracked'
        (low, high), meaning = _VALUE_RANGES[name]
        if rows.dtype.kind not in "ui" or ((rows < low) | (rows > high)).any():
            held = f"values outside {low}-{high}" if rows.dtype.kind in "ui" else rows.dtype
            raise FormatError(f"dataset {name} holds {held}, want {meaning}", path)
    return rows.astype(dtype)


def read_poses(path: str | Path) -> Poses:
    """Read and validate ``poses.h5``."""
    path = Path(path)
    with _open_h5(path) as f:
        _check_header(f, POSES_FORMAT, path)
        data = {}
        if "frame_index" not in f or not isinstance(f["frame_index"], h5py.Dataset):
            raise FormatError("missing dataset 'frame_index'", path)
        n = f["frame_index"].shape[0]  # complete rows; a killed writer may have left one more elsewhere
        for name, (dtype, tail) in _ROW_DATASETS.items():
            data[name] = _read_rows(f, name, dtype, tail, n, path)
        at = first_out_of_order(data["frame_index"])
        if at is not None:  # each frame's row once, in order (what evaluate and --resume rely on)
            raise FormatError(f"frame_index must increase strictly (row {at}: {int(data['frame_index'][at])} "
                              f"after {int(data['frame_index'][at - 1])})", path)
        timing = {}
        if "timing" in f:
            for stage in f["timing"]:
                # rows beyond frame_index are an append a killed writer did not finish; fewer is a broken file
                timing[stage] = _read_rows(f, f"timing/{stage}", np.float32, (), n, path)
        _check_names(f, path, "pose_names", POSE_NAMES)
        _check_names(f, path, "keypoint_names", KEYPOINT_NAMES)
        attrs = {k: (_str(v) if isinstance(v, (bytes, str)) else v) for k, v in f.attrs.items()}
        for group, names in (("swarm", ("swarm/hypotheses", "swarm/scores")), ("landmarks", _LANDMARK_DATASETS),
                             ("skin", _SKIN_DATASETS)):
            lacking = [name for name in names if name not in f]
            if group in f and lacking:  # a reserved group is all of its datasets or absent (as check says)
                raise FormatError(f"group {group}/ lacks dataset {lacking[0]}", path)
        swarm_h = swarm_s = None
        if "swarm" in f:
            swarm_h = f["swarm/hypotheses"][:n].astype(np.float32)
            swarm_s = f["swarm/scores"][:n].astype(np.float32)
            if swarm_h.ndim != 3 or swarm_h.shape[2] != 23 or swarm_s.shape != swarm_h.shape[:2]:
                raise FormatError(f"swarm datasets have shapes {swarm_h.shape} and {swarm_s.shape}", path)
        extra = {}
        for group in (_LANDMARK_DATASETS, _SKIN_DATASETS):  # optional, all of a group or none (above)
            if all(name in f for name in group):
                extra.update({name: _read_rows(f, name, dtype, tail, n, path) for name, (dtype, tail) in group.items()})
    return Poses(data["frame_index"], data["poses"], data["keypoints"], data["score"], data["energy"],
                 data["status"], timing, attrs, swarm_h, swarm_s, extra.get("landmarks/uv"),
                 extra.get("landmarks/presence"), extra.get("skin/updates"), extra.get("skin/uv_mean"),
                 extra.get("skin/uv_second_moment"))
