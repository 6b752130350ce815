"""The validator of the file-format contract (docs/formats.md): every problem of a file, not the first.

Each ``check_*`` function takes a path and returns a list of problems, one
string per problem, each naming the file it is about (``"PATH: what is
wrong"``); an empty list means the file follows the contract:

* :func:`check_session` -- a session directory (section 1), and its
  ``ground_truth.h5`` when it has one;
* :func:`check_poses` -- a tracking result ``poses.h5`` (section 2, with the
  partial-row rule: ``frame_index`` is extended last, so the other datasets
  may hold one row more);
* :func:`check_truth` -- a ``ground_truth.h5`` (section 3);
* :func:`check_skin` -- a skin model JSON file (section 4).

The readers (:class:`~handtrack_cli.io.Session`, :func:`read_poses`,
:func:`read_ground_truth`, ``SkinModel.load``) stop at the first problem
with a one-line error; a validator goes on and lists them all. When its own
rules find nothing, each check still runs the project's reader on the file
and reports what the reader refuses, so a file that ``check`` accepts is one
that the commands read. A check never raises on a bad file (only on a bug).

``handtrack check session|poses|truth|skin PATH...`` is the command line.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Callable

import h5py
import numpy as np

from ..errors import HandtrackError, check_format_header, read_user_file
from ..pose import KEYPOINT_NAMES, N_KEYPOINTS, N_POSE, POSE_NAMES
from .hdf5 import _first_line, _open_h5, _str, first_out_of_order
from .poses import (
    _LANDMARK_DATASETS,
    _ROW_DATASETS,
    _SKIN_DATASETS,
    POSES_FORMAT,
    STATUS_NAMES,
    STATUS_REINITIALISED,
    STATUS_TRACKED,
    read_poses,
)
from .session import _FRAME_RE, FORMAT, REQUIRED_KEYS, VERSION, Session, read_image
from .truth import TRUTH_FORMAT, read_ground_truth, truth_problem

#: The ``streams`` a session may declare (formats.md 1); absent means the first.
STREAMS = (["rgb", "depth"], ["depth"])

#: Tolerance on |q| - 1 of a tracked row's orientation quaternion (float32 rows).
UNIT_QUATERNION_TOLERANCE = 1e-3

# dtype kinds of the row datasets: the contract's dtypes are what writers write; a reader takes any
# width of the same kind (formats.md 2), as the project's readers and the reference checker do
_KINDS = {"frame_index": "iu", "status": "u", "skin/updates": "iu"}
_KIND_NAMES = {"iu": "an integer", "u": "an unsigned integer", "f": "a float"}


# ---------------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------------

def _is_number(value) -> bool:
    """A finite JSON number (not a boolean)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _is_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _header(tree: dict, fmt: str, version: int, source, problems: list[str]) -> None:
    """``format`` and ``version`` through the one header check; both are reported when both are wrong."""
    try:
        check_format_header(tree, fmt, version, source)
    except HandtrackError as e:
        problems.append(str(e))
        if tree.get("format") != fmt:  # the header check stopped at the format: the version on its own
            try:
                check_format_header({**tree, "format": fmt}, fmt, version, source)
            except HandtrackError as e2:
                problems.append(str(e2))


def _attr(value):
    """An HDF5 attribute as a plain Python value (str for strings, int/float for numeric scalars)."""
    if isinstance(value, (bytes, str)):
        return _str(value)
    if isinstance(value, np.generic):
        return value.item()
    return value


def _names(value) -> list[str] | None:
    try:
        return [_str(v) for v in value]
    except TypeError:
        return None


#: What h5py raises on data it cannot read (a truncated or corrupt file whose header still opens).
_UNREADABLE = (OSError, RuntimeError, KeyError, ValueError)


def _unreadable(path: Path, e: Exception) -> str:
    return f"{path}: unreadable HDF5 data ({e.__class__.__name__}: {_first_line(e)})"


def _gate(problems: list[str], read: Callable[[], object], path: Path) -> list[str]:
    """When the rules found nothing, what the project's reader refuses (its one-line error)."""
    if not problems:
        try:
            read()
        except HandtrackError as e:
            problems.append(str(e))
        except _UNREADABLE as e:
            problems.append(_unreadable(path, e))
    return problems


def _check_hdf5(path: str | Path, rules: Callable[[h5py.File, Path, list[str]], None],
                read: Callable[[Path], object]) -> list[str]:
    """Open ``path``, apply ``rules`` (which append problems), then the reader's gate."""
    path = Path(path)
    problems: list[str] = []
    opened = False
    try:
        with _open_h5(path) as f:  # (HDF5's errors while reading come out as one FormatError)
            opened = True
            try:
                rules(f, path, problems)
            except ValueError as e:
                problems.append(_unreadable(path, e))
    except HandtrackError as e:
        if not opened:
            return [str(e)]
        problems.append(str(e))
    return _gate(problems, lambda: read(path), path)


# ---------------------------------------------------------------------------------------------
# session directories (formats.md 1)
# ---------------------------------------------------------------------------------------------

def _check_session_json(meta_path: Path, meta: dict, problems: list[str]) -> dict:
    """The keys of ``session.json``; returns the values that the frame checks need (None when unusable)."""
    bad = lambda msg: problems.append(f"{meta_path}: {msg}")  # noqa: E731
    _header(meta, FORMAT, VERSION, meta_path, problems)
    for key in REQUIRED_KEYS:
        if key not in meta and key not in ("format", "version"):  # the header check reports those
            bad(f"missing key {key!r}")
    if "depth_unit" in meta and meta["depth_unit"] != "mm":
        bad(f"depth_unit must be 'mm', got {meta['depth_unit']!r}")
    if "device" in meta and not isinstance(meta["device"], str):
        bad(f"device must be a string, got {meta['device']!r}")
    out = {"frame_count": None, "width": None, "height": None}
    for key, smallest in (("frame_count", 0), ("width", 1), ("height", 1)):
        if key in meta:
            if _is_int(meta[key]) and meta[key] >= smallest:
                out[key] = meta[key]
            else:
                bad(f"{key} must be a {'non-negative' if smallest == 0 else 'positive'} integer, got {meta[key]!r}")
    if "fps" in meta and not (_is_number(meta["fps"]) and meta["fps"] > 0):
        bad(f"fps must be a positive number, got {meta['fps']!r}")
    if "intrinsics" in meta:
        k = meta["intrinsics"]
        if not isinstance(k, dict):
            bad(f"intrinsics must be an object {{fx, fy, cx, cy}}, got {k!r}")
        else:
            for key in ("fx", "fy", "cx", "cy"):
                if key not in k:
                    bad(f"missing key intrinsics.{key}")
                elif not _is_number(k[key]) or (key in ("fx", "fy") and k[key] <= 0):
                    bad(f"intrinsics.{key} must be a {'positive ' if key in ('fx', 'fy') else ''}number, "
                        f"got {k[key]!r}")
    if "timestamps_s" in meta:
        ts = meta["timestamps_s"]
        if not isinstance(ts, list):
            bad(f"timestamps_s must be a list of numbers, got {ts!r}")
        else:
            if out["frame_count"] is not None and len(ts) != out["frame_count"]:
                bad(f"{len(ts)} timestamps_s for {out['frame_count']} frames")
            if not all(_is_number(t) for t in ts):
                bad("timestamps_s must be finite numbers")
    for key in ("created", "notes"):
        if key in meta and not isinstance(meta[key], str):
            bad(f"{key} must be a string, got {meta[key]!r}")
    streams = meta.get("streams", STREAMS[0])
    if streams not in STREAMS:
        bad(f'streams must be ["rgb", "depth"] or ["depth"], got {streams!r}')
    out["streams"] = ["depth"] if streams == ["depth"] else ["rgb", "depth"]
    return out


#: Missing frames named one per line in each folder; beyond, one line counts the rest (a typo in
#: frame_count must not print a billion lines).
MISSING_LISTED = 100


def _first_missing(present: list[int], n: int, limit: int) -> list[int]:
    """The first ``limit`` numbers of ``0 .. n - 1`` absent from the sorted list ``present``."""
    out, expect = [], 0
    for i in present + [n]:
        while expect < i and len(out) < limit:
            out.append(expect)
            expect += 1
        if len(out) >= limit:
            break
        expect = i + 1
    return out


def _frame_files(folder: Path) -> set[int]:
    return {int(m.group(1)) for p in folder.iterdir() if (m := _FRAME_RE.match(p.name))}


def _check_image(path: Path, stream: str, size: tuple[int, int] | None, problems: list[str]) -> None:
    """One frame file: decodable, the stream's dtype and channels, the session's ``size`` (H, W)."""
    image = read_image(path)
    if image is None:
        problems.append(f"{path}: unreadable PNG")
        return
    if stream == "rgb" and (image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3):
        channels = 1 if image.ndim == 2 else image.shape[2]
        problems.append(f"{path}: rgb must be 8-bit 3-channel, got {image.dtype.itemsize * 8}-bit "
                        f"{channels}-channel")
        return
    if stream == "depth" and (image.dtype != np.uint16 or image.ndim != 2):
        channels = 1 if image.ndim == 2 else image.shape[2]
        problems.append(f"{path}: depth must be 16-bit single-channel (mm), got {image.dtype.itemsize * 8}-bit "
                        f"{channels}-channel")
        return
    if size is not None and image.shape[:2] != size:
        problems.append(f"{path}: size {image.shape[1]}x{image.shape[0]} differs from session.json's "
                        f"{size[1]}x{size[0]}")


def _json_object(path: Path, what: str) -> dict | list[str]:
    """The JSON object in ``path`` (``what`` names the file in the error), or the one problem (a list of one
    line) that it is missing, unreadable, not JSON or not an object."""
    try:
        text = read_user_file(path, what)
    except HandtrackError as e:
        return [str(e)]
    try:
        value = json.loads(text)
    except ValueError as e:
        return [f"{path}: not valid JSON ({e})"]
    return value if isinstance(value, dict) else [f"{path}: must hold a JSON object"]


def check_session(path: str | Path) -> list[str]:
    """Every problem of the session directory ``path`` (formats.md 1) and of its ``ground_truth.h5``.

    Reads ``session.json`` and every frame file (each must decode and have
    the stream's bit depth, channels and the session's size); frames
    numbered from 0 to ``frame_count - 1`` with none beyond; a depth-only
    session (``streams = ["depth"]``) has no ``rgb/`` to check. Optional
    extras that readers ignore (a synthetic session's ``mask/``) are not
    checked. A missing or unreadable frame is a problem here even though
    readers go on past it as a bad frame; past :data:`MISSING_LISTED`
    missing frames in a folder, one line counts the rest.
    """
    root = Path(path)
    if not root.is_dir():
        return [f"{root}: no such session directory"]
    meta_path = root / "session.json"
    meta = _json_object(meta_path, "session.json (not a session directory?)")
    if isinstance(meta, list):
        return meta
    problems: list[str] = []
    keys = _check_session_json(meta_path, meta, problems)
    n = keys["frame_count"]
    size = (keys["height"], keys["width"]) if keys["width"] and keys["height"] else None
    frames = {st: _frame_files(root / st) for st in keys["streams"] if (root / st).is_dir()}
    if n and frames and all(n - 1 not in found for found in frames.values()):
        # (the reader reads the session, those frames bad: session.json's count is likely wrong)
        problems.append(f"{meta_path}: frame_count is {n} but no stream holds frame {n - 1:06d}.png")
    for stream in keys["streams"]:
        folder = root / stream
        if stream not in frames:
            problems.append(f"{folder}: missing folder {stream}/")
            continue
        found = frames[stream]
        if n is None:
            continue
        beyond = sorted(i for i in found if i >= n)
        if beyond:
            problems.append(f"{folder}: {len(beyond)} frames beyond frame_count {n} (first: {beyond[0]:06d}.png)")
        present = sorted(i for i in found if i < n)
        missing = _first_missing(present, n, MISSING_LISTED)
        for i in sorted(present + missing):
            frame = folder / f"{i:06d}.png"
            if i in found:
                _check_image(frame, stream, size, problems)
            else:
                problems.append(f"{frame}: missing frame")
        more = n - len(present) - len(missing)
        if more:
            problems.append(f"{folder}: {more} more frames missing (of frame_count {n})")
    truth = root / "ground_truth.h5"
    if truth.exists():
        problems.extend(check_truth(truth, frame_count=n))
    return _gate(problems, lambda: Session(root), root)


# ---------------------------------------------------------------------------------------------
# HDF5 rows (formats.md 2, 3)
# ---------------------------------------------------------------------------------------------

def _dataset(f: h5py.File, name: str, path: Path, problems: list[str], required: bool = True):
    """``f[name]`` when it is a dataset; a problem (and None) when it is missing or a group."""
    if name not in f:
        if required:
            problems.append(f"{path}: missing dataset {name!r}")
        return None
    d = f[name]
    if not isinstance(d, h5py.Dataset):
        problems.append(f"{path}: {name} must be a dataset, not a group")
        return None
    return d


def _check_rows(d: h5py.Dataset, name: str, kind: str, tail: tuple[int, ...], n: int | None, extra_row: bool,
                path: Path, problems: list[str]) -> bool:
    """Kind, trailing shape and row count (N, or N + 1 with ``extra_row``) of a row dataset; True if usable."""
    ok = True
    if d.dtype.kind not in kind:
        problems.append(f"{path}: {name} has dtype {d.dtype}, want {_KIND_NAMES[kind]}")
        ok = False
    want = f"(N{''.join(f', {t}' for t in tail)})"
    if len(d.shape) < 1 or tuple(d.shape[1:]) != tail:
        problems.append(f"{path}: {name} has shape {d.shape}, want {want}")
        return False
    if n is not None and d.shape[0] != n and not (extra_row and d.shape[0] == n + 1):
        more = " or N + 1" if extra_row else ""
        problems.append(f"{path}: {name} has {d.shape[0]} rows, want N{more} with N = {n} (frame_index)")
        ok = False
    return ok


def _hdf5_header(f: h5py.File, fmt: str, path: Path, problems: list[str]) -> None:
    tree = {key: _attr(f.attrs[key]) for key in ("format", "version") if key in f.attrs}
    if isinstance(tree.get("version"), np.ndarray):
        tree["version"] = tree["version"].tolist()
    _header(tree, fmt, 1, path, problems)


def _check_keypoint_names(f: h5py.File, path: Path, problems: list[str]) -> None:
    if "keypoint_names" not in f.attrs:
        problems.append(f"{path}: missing attribute 'keypoint_names'")
    elif _names(f.attrs["keypoint_names"]) != list(KEYPOINT_NAMES):
        problems.append(f"{path}: attribute keypoint_names differs from the contract's 21 names in order")


def _frame_index(f: h5py.File, path: Path, problems: list[str]) -> tuple[int | None, np.ndarray | None]:
    """N (the length of ``frame_index``) and its values, or (None, None) when it is unusable."""
    d = _dataset(f, "frame_index", path, problems)
    if d is None:
        return None, None
    if not _check_rows(d, "frame_index", "iu", (), None, False, path, problems):
        return (d.shape[0] if len(d.shape) == 1 else None), None
    idx = d[()].astype(np.int64)
    if len(idx) and idx.min() < 0:
        problems.append(f"{path}: frame_index holds negative frame numbers (first: {int(idx.min())})")
    return len(idx), idx


POSES_ATTRIBUTES = ("pose_names", "keypoint_names", "config", "skin_model", "hand_model", "session",
                    "software_version", "created")


def check_poses(path: str | Path) -> list[str]:
    """Every problem of the tracking result ``path`` (formats.md 2).

    Datasets, their dtype kinds, shapes and row counts (``frame_index`` is
    extended last: the others, timing included, may hold N + 1 rows after a
    writer was killed mid-row); ``timing/<stage>``; the optional
    ``swarm/hypotheses`` (N, P, 23) and ``swarm/scores`` (N, P) of ``track
    --save-swarm``; the optional ``landmarks/uv`` (N, 21, 2) and
    ``landmarks/presence`` (N,); the optional ``skin/updates`` (N,) integers, ``skin/uv_mean`` (N, 2) and
    ``skin/uv_second_moment`` (N, 2, 2); the attributes; on the first N rows: ``frame_index``
    non-negative and strictly increasing, ``status`` one of 0-3, and a
    finite unit quaternion on tracked and re-initialised rows.
    """
    return _check_hdf5(path, _poses_rules, read_poses)


def _poses_rules(f: h5py.File, path: Path, problems: list[str]) -> None:
    _hdf5_header(f, POSES_FORMAT, path, problems)
    n, idx = _frame_index(f, path, problems)
    usable = {}
    for name, (_, tail) in _ROW_DATASETS.items():
        if name == "frame_index":
            continue
        d = _dataset(f, name, path, problems)
        if d is not None and _check_rows(d, name, _KINDS.get(name, "f"), tail, n, True, path, problems):
            usable[name] = d
    timing = f.get("timing")
    if timing is None or not isinstance(timing, h5py.Group) or not len(timing):
        problems.append(f"{path}: no timing/<stage> datasets")
    else:
        for stage in timing:
            d = _dataset(timing, stage, path, problems)
            if d is not None:
                _check_rows(d, f"timing/{stage}", "f", (), n, True, path, problems)
    if "swarm" in f:  # optional: the last generation of each row (track --save-swarm)
        h = _dataset(f, "swarm/hypotheses", path, problems)
        s = _dataset(f, "swarm/scores", path, problems)
        if h is not None and (len(h.shape) != 3 or h.shape[2] != N_POSE):
            problems.append(f"{path}: swarm/hypotheses has shape {h.shape}, want (N, P, {N_POSE})")
        elif h is not None and _check_rows(h, "swarm/hypotheses", "f", h.shape[1:], n, True, path, problems) \
                and s is not None:
            _check_rows(s, "swarm/scores", "f", (h.shape[1],), n, True, path, problems)
    # optional groups: the landmark network's answer of each row (the tracker with landmarks), the adapted
    # skin colour after each row's frame (adapt.enabled)
    for group, datasets in (("landmarks", _LANDMARK_DATASETS), ("skin", _SKIN_DATASETS)):
        if group in f:
            for name, (_, tail) in datasets.items():
                d = _dataset(f, name, path, problems)
                if d is not None:
                    _check_rows(d, name, _KINDS.get(name, "f"), tail, n, True, path, problems)
    for key in POSES_ATTRIBUTES:
        if key not in f.attrs:
            problems.append(f"{path}: missing attribute {key!r}")
    if "pose_names" in f.attrs:
        if _names(f.attrs["pose_names"]) != list(POSE_NAMES):
            problems.append(f"{path}: attribute pose_names differs from the contract's 23 names in order")
    if "keypoint_names" in f.attrs:
        _check_keypoint_names(f, path, problems)
    for key in ("config", "skin_model"):
        if key in f.attrs:
            value = _attr(f.attrs[key])
            try:
                parsed = json.loads(value) if isinstance(value, str) else None
            except ValueError:
                parsed = None
            if not isinstance(parsed, dict):
                problems.append(f"{path}: attribute {key} must be a JSON object")
    for key in ("hand_model", "session", "software_version", "created"):
        if key in f.attrs and not isinstance(_attr(f.attrs[key]), str):
            problems.append(f"{path}: attribute {key} must be a string")
    if idx is not None and n:
        first = first_out_of_order(idx)
        if first is not None:
            problems.append(f"{path}: frame_index is not strictly increasing (row {first}: "
                            f"{int(idx[first - 1])} then {int(idx[first])})")
        if "status" in usable:
            status = usable["status"][:n].astype(np.int64)
            unknown = sorted(set(np.unique(status).tolist()) - set(STATUS_NAMES))
            if unknown:
                problems.append(f"{path}: status values {unknown} are not one of "
                                f"{', '.join(f'{k} {v}' for k, v in STATUS_NAMES.items())}")
            if "poses" in usable:
                rows = np.isin(status, (STATUS_TRACKED, STATUS_REINITIALISED))
                q = usable["poses"][:n, :4][rows].astype(np.float64)
                norm = np.linalg.norm(q, axis=1)
                off = ~(np.abs(norm - 1.0) <= UNIT_QUATERNION_TOLERANCE)  # NaN counts as off
                if off.any():
                    row = int(np.flatnonzero(rows)[np.flatnonzero(off)[0]])
                    problems.append(f"{path}: {int(off.sum())} tracked rows have no unit quaternion in "
                                    f"poses[:, 0:4] (first: row {row}, |q| = {norm[off][0]:.6g})")


def check_truth(path: str | Path, frame_count: int | None = None) -> list[str]:
    """Every problem of the ground truth ``path`` (formats.md 3).

    ``frame_index`` (N,) integers, ``keypoints`` (N, 21, 3) floats (NaN
    allowed: unknown), optional ``poses`` (N, 23), the attributes; with
    ``frame_count`` (the session's) every frame_index must be below it.
    """
    return _check_hdf5(path, lambda f, p, problems: _truth_rules(f, p, problems, frame_count), read_ground_truth)


def _truth_rules(f: h5py.File, path: Path, problems: list[str], frame_count: int | None) -> None:
    _hdf5_header(f, TRUTH_FORMAT, path, problems)
    n, idx = _frame_index(f, path, problems)
    kp = _dataset(f, "keypoints", path, problems)
    if kp is not None:
        _check_rows(kp, "keypoints", "f", (N_KEYPOINTS, 3), n, False, path, problems)
    d = _dataset(f, "poses", path, problems, required=False)
    if d is not None:
        _check_rows(d, "poses", "f", (N_POSE,), n, False, path, problems)
    _check_keypoint_names(f, path, problems)
    if "source" not in f.attrs:
        problems.append(f"{path}: missing attribute 'source'")
    elif not isinstance(_attr(f.attrs["source"]), str):
        problems.append(f"{path}: attribute source must be a string")
    if idx is not None and frame_count is not None and len(idx) and idx.max() >= frame_count:
        problems.append(f"{path}: frame_index {int(idx.max())} is beyond the session's {frame_count} frames")
    if idx is not None and kp is not None and kp.shape == (len(idx), N_KEYPOINTS, 3) and kp.dtype.kind == "f":
        problem = truth_problem(idx, kp[()])
        if problem:
            problems.append(f"{path}: {problem}")


# ---------------------------------------------------------------------------------------------
# skin model (formats.md 4)
# ---------------------------------------------------------------------------------------------

def check_skin(path: str | Path) -> list[str]:
    """Every problem of the skin model file ``path`` (formats.md 4).

    Header, ``color_space = "uv"``, ``mean`` two finite numbers,
    ``covariance`` a symmetric positive definite 2x2 matrix, ``0 <
    strong_probability < weak_probability < 1``; when present, ``samples``
    a non-negative integer, ``datasets`` a list, ``evaluation`` an object.
    """
    from ..observe.skin_model import FORMAT as SKIN_FORMAT  # observe imports io: not at module level
    from ..observe.skin_model import VERSION as SKIN_VERSION
    from ..observe.skin_model import SkinModel

    path = Path(path)
    m = _json_object(path, "skin model file")
    if isinstance(m, list):
        return m
    problems: list[str] = []
    bad = lambda msg: problems.append(f"{path}: {msg}")  # noqa: E731
    _header(m, SKIN_FORMAT, SKIN_VERSION, path, problems)
    if m.get("color_space") != "uv":
        bad(f"color_space must be 'uv', got {m.get('color_space')!r}")
    mean, cov = m.get("mean"), m.get("covariance")
    if not (isinstance(mean, list) and len(mean) == 2 and all(_is_number(x) for x in mean)):
        bad(f"mean must be [u, v], two finite numbers, got {mean!r}")
    if not (isinstance(cov, list) and len(cov) == 2
            and all(isinstance(r, list) and len(r) == 2 and all(_is_number(x) for x in r) for r in cov)):
        bad(f"covariance must be a 2x2 matrix of finite numbers, got {cov!r}")
    else:
        (a, b), (c, d) = cov
        if abs(b - c) > 1e-6 * max(1.0, abs(b)):
            bad(f"covariance is not symmetric ({b!r} and {c!r})")
        elif a <= 0 or a * d - b * c <= 0:
            bad(f"covariance is not positive definite (determinant {a * d - b * c:.6g}, variance of U {a!r})")
    probs = {}
    for key in ("strong_probability", "weak_probability"):
        p = m.get(key)
        if key not in m:
            bad(f"missing key {key!r}")
        elif not (_is_number(p) and 0 < p < 1):
            bad(f"{key} must be a number in (0, 1), got {p!r}")
        else:
            probs[key] = p
    if len(probs) == 2 and probs["strong_probability"] >= probs["weak_probability"]:
        bad(f"strong_probability {probs['strong_probability']} must be below weak_probability "
            f"{probs['weak_probability']}")
    if "samples" in m and not (_is_int(m["samples"]) and m["samples"] >= 0):
        bad(f"samples must be a non-negative integer, got {m['samples']!r}")
    if "datasets" in m and not isinstance(m["datasets"], list):
        bad(f"datasets must be a list, got {m['datasets']!r}")
    if "evaluation" in m and not isinstance(m["evaluation"], dict):
        bad(f"evaluation must be an object, got {m['evaluation']!r}")
    return _gate(problems, lambda: SkinModel.from_dict(m, path), path)


#: ``handtrack check KIND``: the check of each kind of file.
CHECKS: dict[str, Callable[[str | Path], list[str]]] = {
    "session": check_session,
    "poses": check_poses,
    "truth": check_truth,
    "skin": check_skin,
}
