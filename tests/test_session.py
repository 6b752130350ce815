"""Session format v1: reader, writer, `handtrack info` and its one-line errors."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from conftest import check_format, write_session
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from handtrack_cli.cli import cli, main
from handtrack_cli.errors import SessionError
from handtrack_cli.io import BadFrame, Session, session_stats


def run(args, capsys):
    code = main(args)
    out = capsys.readouterr()
    return code, out.out, out.err


def test_written_session_passes_the_contract_and_reads_back(tmp_path):
    path = write_session(tmp_path / "s", frames=4, width=32, height=24, seed=3)
    check_format("session", path)
    s = Session(path)
    assert len(s) == 4 and s.size == (32, 24)
    f = s.read(2)
    assert f.rgb.shape == (24, 32, 3) and f.rgb.dtype == np.uint8
    assert f.depth.shape == (24, 32) and f.depth.dtype == np.uint16
    # the rgb PNG is stored BGR by OpenCV, the Frame holds RGB
    bgr = cv2.imread(str(path / "rgb" / "000002.png"))
    assert np.array_equal(f.rgb, bgr[..., ::-1])
    assert f.timestamp_s == pytest.approx(2 / 30)


def test_depth_statistics_are_exact(tmp_path):
    path = write_session(tmp_path / "s", frames=1, width=4, height=2)
    depth = np.array([[0, 500, 600, 700], [800, 0, 0, 900]], dtype=np.uint16)
    cv2.imwrite(str(path / "depth" / "000000.png"), depth)
    st_ = session_stats(Session(path))
    assert (st_.depth_min_mm, st_.depth_median_mm, st_.depth_max_mm) == (500, 700, 900)
    assert st_.missing_percent == pytest.approx(37.5)


def test_info_prints_the_session(small_session, capsys):
    code, out, _ = run(["-q", "info", str(small_session)], capsys)
    assert code == 0
    assert "3 good, 0 bad" in out and "64x48" in out and "fx=57.6" in out
    code, out, _ = run(["info", "--json", str(small_session)], capsys)
    data = json.loads(out)
    assert data["frame_count"] == 3 and data["bad_frames"] == [] and 400 <= data["depth_median_mm"] < 900


def test_a_single_bad_frame_is_listed_not_fatal(small_session, capsys):
    (small_session / "depth" / "000001.png").write_bytes(b"not a png")
    code, out, _ = run(["info", "--json", str(small_session)], capsys)
    assert code == 0
    bad = json.loads(out)["bad_frames"]
    assert [b["index"] for b in bad] == [1] and bad[0]["file"].endswith("depth/000001.png")
    frames = list(Session(small_session).frames())
    assert isinstance(frames[1], BadFrame) and not isinstance(frames[0], BadFrame)


def test_a_depth_only_session_with_a_frame_missing_is_read_with_that_bad_frame(small_session, capsys):
    import shutil
    shutil.rmtree(small_session / "rgb")
    _edit_meta(small_session, streams=["depth"])
    (small_session / "depth" / "000001.png").unlink()
    code, out, _ = run(["info", "--json", str(small_session)], capsys)
    assert code == 0 and [b["index"] for b in json.loads(out)["bad_frames"]] == [1]


@pytest.mark.parametrize("streams", [("rgb", "depth"), ("depth",)])
def test_a_session_whose_last_frame_is_missing_is_read_with_that_bad_frame(small_session, capsys, streams):
    """The last frame gone from every stream (a recording cut short) is a bad frame, as any other."""
    import shutil
    if streams == ("depth",):
        shutil.rmtree(small_session / "rgb")
        _edit_meta(small_session, streams=["depth"])
    for stream in streams:
        (small_session / stream / "000002.png").unlink()
    code, out, _ = run(["info", "--json", str(small_session)], capsys)
    assert code == 0 and [b["index"] for b in json.loads(out)["bad_frames"]] == [2]
    assert isinstance(list(Session(small_session).frames())[2], BadFrame)


def test_a_session_without_any_frame_file_is_one_line_exit_2(small_session, capsys):
    for stream in ("rgb", "depth"):
        for f in (small_session / stream).iterdir():
            f.unlink()
    code, _, err = run(["info", str(small_session)], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1 and "no stream holds a frame file" in err


def test_frames_beyond_frame_count_are_not_part_of_the_session(small_session, capsys):
    """Files past session.json's count (a recorder killed between two of its flushes) are ignored and counted."""
    _edit_meta(small_session, frame_count=2, timestamps_s=[0, 1])
    assert len(Session(small_session)) == 2 and len(list(Session(small_session).frames())) == 2
    code, out, _ = run(["info", "--json", str(small_session)], capsys)
    data = json.loads(out)
    assert code == 0 and data["frame_count"] == 2 and data["bad_frames"] == []
    assert data["frames_beyond_frame_count"] == {"rgb": 1, "depth": 1}
    code, out, _ = run(["info", str(small_session)], capsys)
    assert code == 0 and "1 file(s) in depth/ beyond frame_count 2" in out


def test_a_bad_first_frame_is_a_bad_frame_not_a_bad_session(small_session):
    cv2.imwrite(str(small_session / "depth" / "000000.png"), np.zeros((10, 10), np.uint16))
    frames = list(Session(small_session).frames())
    assert isinstance(frames[0], BadFrame) and not isinstance(frames[1], BadFrame)


def test_a_png_cut_short_is_a_bad_frame_without_libpngs_own_error_line(small_session, capfd):
    path = small_session / "depth" / "000001.png"
    depth = np.random.default_rng(0).integers(400, 900, (480, 640)).astype(np.uint16)  # libpng's size
    data = cv2.imencode(".png", depth)[1].tobytes()
    path.write_bytes(data[: len(data) // 2])
    assert main(["info", str(small_session)]) == 0
    assert "libpng" not in capfd.readouterr().err


def _edit_meta(path, **changes):
    meta = json.loads((path / "session.json").read_text())
    meta.update(changes)
    (path / "session.json").write_text(json.dumps(meta))


def _break(case, path):
    if case == "no session.json":
        (path / "session.json").unlink()
        return "session.json"
    if case == "not json":
        (path / "session.json").write_text("{nope")
        return "session.json"
    if case == "unknown format":
        _edit_meta(path, format="something-else")
        return "session.json"
    if case == "unknown version":
        _edit_meta(path, version=7)
        return "session.json"
    if case == "rgb/depth size mismatch":
        for i in range(3):
            cv2.imwrite(str(path / "depth" / f"{i:06d}.png"), np.zeros((10, 10), np.uint16))
        return "depth/000000.png"
    if case == "8-bit depth":
        for i in range(3):
            cv2.imwrite(str(path / "depth" / f"{i:06d}.png"), np.zeros((48, 64), np.uint8))
        return "depth/000000.png"
    if case == "unreadable png":
        for i in range(3):
            (path / "rgb" / f"{i:06d}.png").write_bytes(b"\x89PNG garbage")
        return "rgb/000000.png"
    if case == "device not a string":
        _edit_meta(path, device=None)
        return "session.json"
    if case == "timestamps not finite":
        _edit_meta(path, timestamps_s=[0.0, float("nan"), 0.2])
        return "session.json"
    if case == "missing intrinsics":
        meta = json.loads((path / "session.json").read_text())
        del meta["intrinsics"]
        (path / "session.json").write_text(json.dumps(meta))
        return "session.json"
    raise AssertionError(case)


BROKEN = ["no session.json", "not json", "unknown format", "unknown version", "rgb/depth size mismatch", "8-bit depth",
          "unreadable png", "missing intrinsics", "device not a string", "timestamps not finite"]


@pytest.mark.parametrize("case", BROKEN)
def test_broken_session_is_one_line_exit_2(case, small_session, capsys):
    names = _break(case, small_session)
    code, out, err = run(["info", str(small_session)], capsys)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert names in lines[0], lines[0]


def test_traceback_only_with_verbose(small_session):
    (small_session / "session.json").unlink()
    result = CliRunner().invoke(cli, ["-v", "info", str(small_session)])
    assert isinstance(result.exception, SessionError)


def test_missing_directory(tmp_path, capsys):
    code, _, err = run(["info", str(tmp_path / "nowhere")], capsys)
    assert code == 2 and "nowhere: no such session directory" in err
    (tmp_path / "a_file").write_text("x")
    code, _, err = run(["info", str(tmp_path / "a_file")], capsys)
    assert code == 2 and "a_file: is a file, not a session directory" in err


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(meta=st.dictionaries(st.sampled_from(["format", "version", "device", "frame_count", "fps", "width",
                                             "height", "depth_unit", "intrinsics", "timestamps_s"]),
                            st.one_of(st.none(), st.booleans(), st.integers(-5, 5), st.floats(), st.text(max_size=5),
                                      st.lists(st.integers(0, 3), max_size=4),
                                      st.dictionaries(st.sampled_from(["fx", "fy", "cx", "cy"]),
                                                      st.floats(allow_nan=True)))))
def test_session_json_reader_never_crashes(tmp_path_factory, meta):
    """Any session.json either opens or gives a one-line SessionError naming the session."""
    path = tmp_path_factory.mktemp("fuzz")
    (path / "rgb").mkdir()
    (path / "depth").mkdir()
    (path / "session.json").write_text(json.dumps(meta))
    try:
        Session(path)
    except SessionError as e:
        assert str(path) in str(e) and "\n" not in str(e)


@settings(max_examples=40, deadline=None)
@given(data=st.binary(max_size=200))
def test_garbage_frames_are_bad_frames(tmp_path_factory, data):
    """Bytes that are no 6x8 16-bit PNG make that frame a BadFrame naming its file; the other frame reads."""
    path = write_session(tmp_path_factory.mktemp("fz") / "s", frames=2, width=8, height=6)
    (path / "depth" / "000001.png").write_bytes(data)
    frames = list(Session(path).frames())
    assert not isinstance(frames[0], BadFrame)
    assert isinstance(frames[1], BadFrame) and frames[1].index == 1 and "000001.png" in str(frames[1])


def test_info_says_when_the_ground_truth_cannot_be_read(small_session, capsys):
    (small_session / "ground_truth.h5").write_bytes(b"not hdf5")
    code, out, _ = run(["info", str(small_session)], capsys)
    assert code == 0 and "ground truth yes, but unreadable: not a readable HDF5 file" in out
