"""``handtrack check``: it accepts every file the commands write and rejects broken ones, one line per problem.

Where ``../shared/tools/check_formats.py`` (the reference checker) is beside
the clone, the ``test_second_opinion_*`` tests run it on the same files: both
must accept the files the commands write and both must reject the broken
fixtures; without it those tests are skipped (with the reason) and the rest
still runs. Rules of docs/formats.md that the reference checker does not test
are the ``*_STRICTER`` cases: only our verdict is asserted there.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import h5py
import numpy as np
import pytest
from conftest import (
    HAVE_SECOND_OPINION,
    NO_SECOND_OPINION,
    REPO,
    handtrack_check,
    second_opinion,
    write_session,
)
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_session import BROKEN, _break, _edit_meta

from handtrack_cli.cli import main
from handtrack_cli.errors import FormatError
from handtrack_cli.io import (
    CHECKS,
    PoseRow,
    PosesWriter,
    check_poses,
    check_session,
    check_skin,
    check_truth,
    write_ground_truth,
)
from handtrack_cli.io.check import MISSING_LISTED
from handtrack_cli.observe import SkinModel

second_opinion_only = pytest.mark.skipif(not HAVE_SECOND_OPINION, reason=NO_SECOND_OPINION)

ATTRS = {"config": "{}", "skin_model": "{}", "hand_model": "{}", "session": "s"}
STAGES = ("load", "render")


def cli_check(kind: str, *paths) -> subprocess.CompletedProcess:
    """The real command in its own process: ``python -m handtrack_cli.cli check KIND PATHS...``."""
    return subprocess.run([sys.executable, "-m", "handtrack_cli.cli", "check", kind, *map(str, paths)],
                          capture_output=True, text=True, cwd=REPO, env={**os.environ, "PYTHONUNBUFFERED": "1"})


def assert_rejected(kind: str, path, lines: int | None = None, naming: str | None = None) -> list[str]:
    """``handtrack check`` exits 2 with one line per problem (``lines`` of them), each naming a file."""
    code, out = handtrack_check(kind, path)
    got = out.strip().splitlines()
    assert code == 2, out
    assert got == CHECKS[kind](path), "the command prints exactly the validator's problems"
    assert "Traceback" not in out and "ok" not in got, out
    if lines is not None:
        assert len(got) == lines, out
    for line in got:
        assert line.startswith(str(path)) or line.startswith(str(Path(path).parent)), line
    if naming is not None:
        assert all(naming in line for line in got), out
    return got


def assert_second_opinion_accepts(kind: str, path) -> None:
    r = second_opinion(kind, path)
    assert r.returncode == 0 and r.stdout.strip() == "ok", f"check_formats {kind} {path}:\n{r.stdout}{r.stderr}"


# --- files the commands write ---------------------------------------------------------------------

def _image_folders(src: Path, n: int = 3, w: int = 40, h: int = 30) -> Path:
    """A folder of colour images and one of 16-bit depth images (TUM-style units of 1/5000 m)."""
    (src / "rgb").mkdir(parents=True)
    (src / "depth").mkdir(parents=True)
    for i in range(n):
        cv2.imwrite(str(src / "rgb" / f"{i}.png"), np.full((h, w, 3), 40 * i, np.uint8))
        cv2.imwrite(str(src / "depth" / f"{i}.png"), np.full((h, w), 3000 + 100 * i, np.uint16))
    return src


def _skin_pairs(root: Path) -> Path:
    """Two image/mask pairs whose skin pixels have three colours (a proper Gaussian)."""
    for i, colours in enumerate([[(200, 150, 120), (180, 120, 90)], [(160, 110, 90), (200, 150, 120)]]):
        rgb = np.full((8, 8, 3), (20, 200, 20), np.uint8)
        mask = np.zeros((8, 8), np.uint8)
        rgb[0, :4], rgb[1, :4] = colours
        mask[:2, :4] = 1
        (root / "img").mkdir(parents=True, exist_ok=True)
        (root / "lab").mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(root / "img" / f"p{i}.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        cv2.imwrite(str(root / "lab" / f"p{i}.png"), mask)
    return root


@pytest.fixture(scope="module")
def written(tmp_path_factory) -> dict[str, list[Path]]:
    """Files written by the real commands: sessions (synth, import images, record), poses.h5 (track, and
    track --save-swarm), ground truth (synth), a skin model (train-skin); and the repository's own files."""
    root = tmp_path_factory.mktemp("written")
    synth = root / "synth"
    assert main(["-q", "synth", str(synth), "--motion", "wave", "--frames", "3", "--seed", "2",
                 "--size", "160x120"]) == 0
    imported = root / "imported"
    assert main(["-q", "import", "images", str(_image_folders(root / "images")), str(imported),
                 "--intrinsics", "50,50,19.5,14.5", "--depth-scale", "5000"]) == 0
    recorded = root / "recorded"
    assert main(["-q", "record", str(recorded), "--driver-factory", "test_record:SyntheticCamera",
                 "--driver-options", json.dumps({"realtime": False}), "--frames", "3"]) == 0
    poses = root / "poses.h5"
    assert main(["-q", "track", str(synth), "-o", str(poses), "--particles", "8", "--generations", "3",
                 "--workers", "1"]) == 0
    swarm = root / "swarm.h5"
    assert main(["-q", "track", str(synth), "-o", str(swarm), "--particles", "8", "--generations", "3",
                 "--workers", "1", "--end", "2", "--save-swarm"]) == 0
    skin = root / "skin.json"
    assert main(["-q", "train-skin", f"pairs:{_skin_pairs(root / 'pairs')}/img,{root / 'pairs'}/lab",
                 "--skin-value", "1", "-o", str(skin), "--workers", "1"]) == 0
    example = REPO / "examples" / "session"
    return {"session": [synth, imported, recorded, example],
            "poses": [poses, swarm],
            "truth": [synth / "ground_truth.h5", example / "ground_truth.h5"],
            "skin": [skin, REPO / "handtrack_cli" / "data" / "default_skin.json"]}


def _depth_only(tmp_path: Path) -> Path:
    """A session with ``streams = ["depth"]`` and no rgb/ folder."""
    path = write_session(tmp_path / "depth_only", frames=2, width=32, height=24)
    shutil.rmtree(path / "rgb")
    _edit_meta(path, streams=["depth"])
    return path


def _with_extras(tmp_path: Path) -> Path:
    """A session with a synthetic session's optional mask/ folder and an unknown session.json key."""
    path = write_session(tmp_path / "extras", frames=2, width=32, height=24)
    (path / "mask").mkdir()
    cv2.imwrite(str(path / "mask" / "000000.png"), np.zeros((24, 32), np.uint8))
    _edit_meta(path, synthetic={"seed": 3})
    return path


def _poses_file(tmp_path: Path) -> Path:
    """A valid three-row poses.h5 written by PosesWriter."""
    p = tmp_path / "poses.h5"
    with PosesWriter(p, STAGES, ATTRS) as w:
        for i in (0, 1, 3):
            pose = np.zeros(23, np.float32)
            pose[3], pose[6] = 1.0, 0.5
            w.append(PoseRow(i, pose, np.zeros((21, 3), np.float32), 0.1, np.zeros(3, np.float32), 0,
                             {"load": 0.01, "render": 0.02}))
    return p


def _killed_mid_row(tmp_path: Path) -> Path:
    """What a writer killed in its fourth row leaves: every dataset but frame_index has the row."""
    p = _poses_file(tmp_path)
    with h5py.File(p, "a", locking=False) as f:
        for name in ("poses", "keypoints", "score", "energy", "status", "timing/load"):
            f[name].resize(4, axis=0)
    return p


def _truth_file(tmp_path: Path) -> Path:
    """ground_truth.h5 of three frames with unknown (NaN) keypoints in one of them."""
    p = tmp_path / "ground_truth.h5"
    kp = np.full((3, 21, 3), 0.5)
    kp[1, 4] = np.nan
    write_ground_truth(p, [0, 1, 2], kp, poses=np.zeros((3, 23)), source="test")
    return p


MADE_HERE = {  # valid files made in the test: (kind, maker)
    "depth-only session": ("session", _depth_only),
    "session with extras": ("session", _with_extras),
    "poses.h5": ("poses", _poses_file),
    "poses.h5 with a partial row": ("poses", _killed_mid_row),
    "ground truth with NaN": ("truth", _truth_file),
}


@pytest.mark.parametrize("kind", ["session", "poses", "truth", "skin"])
def test_the_command_accepts_every_file_the_commands_write(written, kind):
    """`handtrack check KIND A B ...` prints "PATH: ok" for each file and exits 0."""
    paths = written[kind]
    code, out = handtrack_check(kind, *paths)
    assert code == 0, out
    assert out.splitlines() == [f"{p}: ok" for p in paths]


def test_the_command_in_its_own_process_prints_ok(written):
    """The installed entry point (`python -m handtrack_cli.cli check poses FILE`) prints "ok" and exits 0."""
    r = cli_check("poses", written["poses"][0])
    assert (r.returncode, r.stdout, r.stderr) == (0, "ok\n", "")


@pytest.mark.parametrize("case", MADE_HERE)
def test_valid_files_made_here_are_accepted(case, tmp_path):
    """Depth-only sessions, ignored extras, the partial-row rule and NaN ground truth follow the contract."""
    kind, make = MADE_HERE[case]
    path = make(tmp_path)
    assert CHECKS[kind](path) == []


def test_landmark_datasets_of_the_wrong_shape_are_named(tmp_path):
    """poses.h5's optional landmarks/uv must be (N, 21, 2): one line naming the dataset and its shape."""
    p = _poses_file(tmp_path)
    with h5py.File(p, "a", locking=False) as f:
        f.create_dataset("landmarks/uv", data=np.zeros((3, 20, 2), np.float32))
        f.create_dataset("landmarks/presence", data=np.zeros(3, np.float32))
    assert_rejected("poses", p, lines=1, naming="landmarks/uv")



def test_skin_datasets_of_the_wrong_kind_or_shape_are_named(tmp_path):
    """poses.h5's optional skin/updates must be integers and skin/uv_second_moment (N, 2, 2): one line each."""
    p = _poses_file(tmp_path)
    with h5py.File(p, "a", locking=False) as f:
        f.create_dataset("skin/updates", data=np.zeros(3, np.float32))
        f.create_dataset("skin/uv_mean", data=np.zeros((3, 2)))
        f.create_dataset("skin/uv_second_moment", data=np.zeros((3, 4)))
    assert_rejected("poses", p, lines=2, naming="skin/")

def test_a_depth_only_session_still_needs_its_depth_frames(tmp_path):
    """A depth-only session is checked frame by frame like any other (its last frame gone, session.json's
    count is wrong too, as the reader says)."""
    path = _depth_only(tmp_path)
    (path / "depth" / "000001.png").unlink()
    got = assert_rejected("session", path, lines=2, naming="000001.png")
    assert got[0].endswith("session.json: frame_count is 2 but no stream holds frame 000001.png")
    assert got[1].endswith("depth/000001.png: missing frame")


@second_opinion_only
def test_second_opinion_accepts_the_same_files(written, tmp_path):
    """The reference checker accepts every file that the commands write and that handtrack check accepts."""
    for kind, paths in written.items():
        for p in paths:
            assert_second_opinion_accepts(kind, p)
    for case, (kind, make) in MADE_HERE.items():
        folder = tmp_path / case.replace(" ", "_")
        folder.mkdir()
        path = make(folder)
        assert CHECKS[kind](path) == []
        assert_second_opinion_accepts(kind, path)


# --- sessions: the broken fixtures of test_session.py ---------------------------------------------

# case -> (number of problems, what each line names) for write_session's 3-frame 64x48 session
SESSION_PROBLEMS = {
    "no session.json": (1, "session.json"),
    "not json": (1, "session.json"),
    "unknown format": (1, "session.json"),
    "unknown version": (1, "session.json"),
    "frame count mismatch": (5, "0000"),  # session.json's count; rgb/ and depth/ 000003.png, 000004.png missing
    "frames beyond frame_count": (2, "frames beyond frame_count 2"),  # one line for rgb/, one for depth/
    "rgb/depth size mismatch": (3, "depth/00000"),  # each 10x10 depth frame
    "8-bit depth": (3, "depth/00000"),
    "unreadable png": (3, "rgb/00000"),
    "missing intrinsics": (1, "session.json"),
    "device not a string": (1, "session.json"),
    "timestamps not finite": (1, "session.json"),
}


def _broken_session(case: str, tmp_path: Path) -> Path:
    path = write_session(tmp_path / "session")
    _break(case, path)
    return path


@pytest.mark.parametrize("case", BROKEN)
def test_broken_sessions_are_rejected_with_one_line_per_problem(case, tmp_path):
    """Each broken session of test_session.py: exit 2, one line per problem naming the file."""
    lines, naming = SESSION_PROBLEMS[case]
    assert_rejected("session", _broken_session(case, tmp_path), lines=lines, naming=naming)


def test_every_problem_is_reported_not_only_the_first(small_session):
    """Several problems in one session: each gets its own line (the readers stop at the first)."""
    meta = json.loads((small_session / "session.json").read_text())
    del meta["device"]
    meta.update(version=2, fps=-1, streams=["rgb"], intrinsics={"fx": 0, "fy": 50, "cx": "a"})
    (small_session / "session.json").write_text(json.dumps(meta))
    cv2.imwrite(str(small_session / "depth" / "000002.png"), np.zeros((48, 64), np.uint8))
    got = assert_rejected("session", small_session, lines=8)
    for words in ("unsupported version 2", "missing key 'device'", "fps must be a positive number",
                  "intrinsics.fx must be a positive number", "intrinsics.cx must be a number",
                  "missing key intrinsics.cy", "streams must be", "depth/000002.png: depth must be 16-bit"):
        assert sum(words in line for line in got) == 1, (words, got)


def test_a_huge_frame_count_names_the_first_missing_frames_and_counts_the_rest(small_session):
    """frame_count = 10**9 on a 3-frame session: 100 missing frames named per folder, one line for the rest."""
    _edit_meta(small_session, frame_count=10**9, timestamps_s=None)
    got = [line for line in check_session(small_session) if "timestamps_s" not in line]
    for stream in ("rgb", "depth"):
        named = [line for line in got if f"/{stream}/" in line]
        assert len(named) == MISSING_LISTED and named[0].endswith(f"{stream}/000003.png: missing frame")
        assert f"{small_session / stream}: {10**9 - 3 - MISSING_LISTED} more frames missing" in "\n".join(got)
    assert len(got) == 2 * (MISSING_LISTED + 1) + 1  # and session.json's count


def test_the_command_prints_ok_and_problems_per_path_in_its_own_process(tmp_path):
    """With a good and a broken session the real command prints "GOOD: ok", the problems, and exits 2."""
    good = write_session(tmp_path / "good", frames=1, width=16, height=12)
    broken = write_session(tmp_path / "broken", frames=2, width=16, height=12)
    (broken / "rgb" / "000001.png").write_bytes(b"\x89PNG garbage")
    r = cli_check("session", good, broken, tmp_path / "nowhere")
    assert r.returncode == 2 and r.stderr == "", r.stderr
    assert r.stdout.splitlines() == [f"{good}: ok", f"{broken / 'rgb' / '000001.png'}: unreadable PNG",
                                     f"{tmp_path / 'nowhere'}: no such session directory"]


def _truth_beyond_the_session(tmp_path: Path) -> Path:
    path = write_session(tmp_path / "session")
    write_ground_truth(path / "ground_truth.h5", [0, 1, 3], np.full((3, 21, 3), 0.5), source="test")
    return path


def test_ground_truth_of_a_session_is_checked_against_its_frame_count(tmp_path):
    """A session's ground_truth.h5 is checked too, and may not name frames the session does not have."""
    path = _truth_beyond_the_session(tmp_path)
    assert check_truth(path / "ground_truth.h5") == []
    assert_rejected("session", path, lines=1, naming="ground_truth.h5: frame_index 3 is beyond")


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(meta=st.dictionaries(st.sampled_from(["format", "version", "device", "frame_count", "fps", "width",
                                             "height", "depth_unit", "intrinsics", "timestamps_s", "streams"]),
                            st.one_of(st.none(), st.booleans(), st.integers(-5, 5), st.floats(), st.text(max_size=5),
                                      st.lists(st.integers(0, 3), max_size=4),
                                      st.lists(st.sampled_from(["rgb", "depth"]), max_size=2),
                                      st.dictionaries(st.sampled_from(["fx", "fy", "cx", "cy"]),
                                                      st.floats(allow_nan=True)))))
def test_the_session_check_never_raises(tmp_path_factory, meta):
    """Whatever session.json holds, the check returns problems naming the session's files."""
    path = tmp_path_factory.mktemp("fuzz")
    (path / "rgb").mkdir()
    (path / "depth").mkdir()
    (path / "session.json").write_text(json.dumps(meta))
    problems = check_session(path)
    assert problems and all(p.startswith(str(path)) for p in problems)


# --- poses.h5 -------------------------------------------------------------------------------------

def _replace(f, name, data):
    del f[name]
    f[name] = data


# case -> (edit of a valid file, number of problems, words in each line)
POSES_BROKEN = {
    "missing dataset": (lambda f: f.__delitem__("score"), 1, "missing dataset 'score'"),
    "wrong shape": (lambda f: _replace(f, "poses", np.zeros((3, 22), np.float32)), 1, "poses has shape"),
    "integer keypoints": (lambda f: _replace(f, "keypoints", np.zeros((3, 21, 3), np.int32)), 1,
                          "keypoints has dtype"),
    "two rows more": (lambda f: f["energy"].resize(5, axis=0), 1, "energy has 5 rows"),
    "unknown format": (lambda f: f.attrs.__setitem__("format", "other"), 1, "unknown format 'other'"),
    "unknown version": (lambda f: f.attrs.__setitem__("version", 3), 1, "unsupported version 3"),
    "format and version": (lambda f: (f.attrs.__setitem__("format", "x"), f.attrs.__setitem__("version", 2)), 2,
                           "poses.h5: "),
    "missing attribute": (lambda f: f.attrs.__delitem__("created"), 1, "missing attribute 'created'"),
    "keypoint order": (lambda f: f.attrs.__setitem__("keypoint_names", ["x"] * 21), 1, "keypoint_names differs"),
    "config not JSON": (lambda f: f.attrs.__setitem__("config", "{nope"), 1, "config must be a JSON object"),
    "no timing": (lambda f: f.__delitem__("timing"), 1, "no timing/<stage> datasets"),
    "short timing": (lambda f: f["timing/load"].resize(2, axis=0), 1, "timing/load has 2 rows"),
    "frame_index not increasing": (lambda f: f["frame_index"].__setitem__(2, 1), 1, "not strictly increasing"),
    "not a unit quaternion": (lambda f: f["poses"].__setitem__((1, 3), 0.5), 1, "no unit quaternion"),
}
POSES_STRICTER = {
    "unknown status": (lambda f: f["status"].__setitem__(1, 7), 1, "status values [7]"),
    "NaN quaternion": (lambda f: f["poses"].__setitem__((0, 0), np.nan), 1, "no unit quaternion"),
    "negative frame": (lambda f: f["frame_index"].__setitem__(0, -1), 1, "negative frame numbers"),
    "skin_model not JSON": (lambda f: f.attrs.__setitem__("skin_model", "fsd"), 1, "skin_model must be a JSON"),
}


def _broken_poses(case: str, tmp_path: Path) -> Path:
    p = _poses_file(tmp_path)
    with h5py.File(p, "a", locking=False) as f:
        {**POSES_BROKEN, **POSES_STRICTER}[case][0](f)
    return p


@pytest.mark.parametrize("case", list(POSES_BROKEN) + list(POSES_STRICTER))
def test_broken_poses_are_rejected_with_one_line_per_problem(case, tmp_path):
    """Each broken poses.h5: exit 2, one line per problem naming the file."""
    _, lines, words = {**POSES_BROKEN, **POSES_STRICTER}[case]
    assert_rejected("poses", _broken_poses(case, tmp_path), lines=lines, naming=words)


def test_missing_and_garbage_hdf5_files_are_one_problem(tmp_path):
    """A missing file or one that is not HDF5 is one line, for poses and ground truth alike."""
    (tmp_path / "x.h5").write_bytes(b"hello")
    for kind in ("poses", "truth"):
        assert_rejected(kind, tmp_path / "nowhere.h5", lines=1, naming="no such file")
        assert_rejected(kind, tmp_path / "x.h5", lines=1, naming="not a readable HDF5 file")


@settings(max_examples=30, deadline=None)
@given(data=st.binary(max_size=2048), cut=st.integers(0, 20000))
def test_the_hdf5_checks_never_raise_on_garbage_or_truncation(tmp_path_factory, data, cut):
    """A cut-off or garbled poses.h5 gives problems naming the file, never an exception."""
    folder = tmp_path_factory.mktemp("h5")
    raw = _poses_file(folder).read_bytes()
    bad = folder / "bad.h5"
    bad.write_bytes(raw[:cut] + data)
    for check in (check_poses, check_truth):
        problems = check(bad)
        assert all(p.startswith(str(bad)) for p in problems)
        if check is check_truth or cut < len(raw):
            assert problems


# --- ground_truth.h5 ------------------------------------------------------------------------------

TRUTH_BROKEN = {
    "missing keypoints": (lambda f: f.__delitem__("keypoints"), 1, "missing dataset 'keypoints'"),
    "keypoints rows": (lambda f: _replace(f, "keypoints", np.zeros((2, 21, 3), np.float32)), 1, "keypoints has 2"),
    "poses shape": (lambda f: _replace(f, "poses", np.zeros((3, 22), np.float32)), 1, "poses has shape"),
    "no source": (lambda f: f.attrs.__delitem__("source"), 1, "missing attribute 'source'"),
    "no keypoint names": (lambda f: f.attrs.__delitem__("keypoint_names"), 1, "keypoint_names"),
    "unknown format": (lambda f: f.attrs.__setitem__("format", "handtrack-poses"), 1, "unknown format"),
}


def _broken_truth(case: str, tmp_path: Path) -> Path:
    p = _truth_file(tmp_path)
    with h5py.File(p, "a", locking=False) as f:
        TRUTH_BROKEN[case][0](f)
    return p


@pytest.mark.parametrize("case", TRUTH_BROKEN)
def test_broken_ground_truth_is_rejected_with_one_line_per_problem(case, tmp_path):
    """Each broken ground_truth.h5: exit 2, one line per problem naming the file."""
    _, lines, words = TRUTH_BROKEN[case]
    assert_rejected("truth", _broken_truth(case, tmp_path), lines=lines, naming=words)


# --- skin models ----------------------------------------------------------------------------------

SKIN_BROKEN = {
    "not json": ("{nope", 1, "not valid JSON"),
    "unknown format": ({"format": "handtrack-skins"}, 1, "unknown format"),
    "not positive definite": ({"covariance": [[78.4, 120.0], [120.0, 165.5]]}, 1, "not positive definite"),
    "negative variance": ({"covariance": [[-1.0, 0.0], [0.0, 1.0]]}, 1, "not positive definite"),
    "not symmetric": ({"covariance": [[78.4, -83.0], [-80.0, 165.5]]}, 1, "not symmetric"),
    "covariance 3x3": ({"covariance": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}, 1, "covariance must be a 2x2"),
    "mean of three": ({"mean": [1.0, 2.0, 3.0]}, 1, "mean must be [u, v]"),
    "strong above weak": ({"strong_probability": 0.8}, 1, "must be below weak_probability"),
    "probability 1": ({"weak_probability": 1.0}, 1, "weak_probability must be a number in (0, 1)"),
    "color space": ({"color_space": "rgb"}, 1, "color_space must be 'uv'"),
    "two problems": ({"color_space": "hsv", "mean": [1.0]}, 2, "skin.json: "),
}
SKIN_STRICTER = {
    "mean of strings": ({"mean": ["a", "b"]}, 1, "mean must be [u, v]"),
    "negative samples": ({"samples": -3}, 1, "samples must be a non-negative integer"),
}


def _skin_file(tmp_path: Path, change) -> Path:
    p = tmp_path / "skin.json"
    if isinstance(change, str):
        p.write_text(change)
    else:
        p.write_text(json.dumps({**SkinModel.load().to_dict(), **change}))
    return p


@pytest.mark.parametrize("case", list(SKIN_BROKEN) + list(SKIN_STRICTER))
def test_broken_skin_models_are_rejected_with_one_line_per_problem(case, tmp_path):
    """Each broken skin model (covariance not positive definite among them): exit 2, one line per problem."""
    change, lines, words = {**SKIN_BROKEN, **SKIN_STRICTER}[case]
    assert_rejected("skin", _skin_file(tmp_path, change), lines=lines, naming=words)


def test_optional_skin_keys_of_a_wrong_type_are_problems_as_for_the_reader(tmp_path):
    """A skin model whose ``datasets`` is not a list is refused by SkinModel.load and by the check."""
    p = _skin_file(tmp_path, {"datasets": "fsd"})
    with pytest.raises(FormatError):
        SkinModel.load(p)
    assert check_skin(p) == [f"{p}: datasets must be a list, got 'fsd'"]


# --- the second opinion on the broken files -------------------------------------------------------

#: Broken sessions ../shared/tools/check_formats.py lets pass (it does not look at these fields' types);
#: handtrack's own check and reader refuse them.
SECOND_OPINION_LENIENT = {"device not a string", "timestamps not finite"}

BROKEN_FILES = (
    [("session", c, _broken_session) for c in BROKEN if c not in SECOND_OPINION_LENIENT]
    + [("session", "ground truth beyond the session", lambda c, t: _truth_beyond_the_session(t))]
    + [("poses", c, _broken_poses) for c in POSES_BROKEN]
    + [("truth", c, _broken_truth) for c in TRUTH_BROKEN]
    + [("skin", c, lambda c, t: _skin_file(t, SKIN_BROKEN[c][0])) for c in SKIN_BROKEN]
)


@second_opinion_only
@pytest.mark.parametrize("kind,case,make", BROKEN_FILES, ids=[f"{k}-{c}" for k, c, _ in BROKEN_FILES])
def test_second_opinion_rejects_the_same_broken_files(kind, case, make, tmp_path):
    """The reference checker rejects each broken file that handtrack check rejects."""
    path = make(case, tmp_path)
    assert CHECKS[kind](path)
    r = second_opinion(kind, path)
    assert r.returncode != 0 and r.stdout.strip() != "ok", f"check_formats accepts the broken {kind} {path}"
