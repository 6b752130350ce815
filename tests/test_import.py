"""``handtrack import``: NYU Hand Pose Dataset and folders of images, on small fixtures in those layouts."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import scipy.io
from conftest import check_format
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from handtrack_cli.cli import main
from handtrack_cli.errors import FormatError, HandtrackError
from handtrack_cli.io import Session, parse_frame_range, read_ground_truth
from handtrack_cli.io.importers import (
    NYU_INTRINSICS,
    NYU_JOINT_NAMES,
    NYU_KEYPOINT_MAP,
    decode_nyu_depth,
    depth_to_mm,
    encode_nyu_depth,
    load_nyu_joints,
    nyu_keypoint_indices,
    read_depth_units,
    uvd_to_keypoints,
)
from handtrack_cli.pose import KEYPOINT_NAMES

W, H = 40, 30


# --- an NYU fixture ---------------------------------------------------------------

def nyu_depth(k: int, i: int) -> np.ndarray:
    """Depth in mm of camera k (1-based), zero-based frame i: spans both bytes of (G << 8) | B."""
    u = np.arange(W)[None, :]
    v = np.arange(H)[:, None]
    d = (300 * k + 7 * i + 5 * u + 257 * v).astype(np.uint16)
    d[0, 0] = 0
    return d


def nyu_rgb(k: int, i: int) -> np.ndarray:
    rgb = np.zeros((H, W, 3), np.uint8)
    rgb[..., 0] = 10 * k + i
    rgb[..., 1] = np.arange(W)[None, :]
    rgb[..., 2] = np.arange(H)[:, None]
    return rgb


def nyu_uvd(kinects: int, frames: int) -> np.ndarray:
    rng = np.random.default_rng(1)
    uvd = np.empty((kinects, frames, 36, 3))
    uvd[..., 0] = rng.uniform(0, 640, uvd.shape[:3])
    uvd[..., 1] = rng.uniform(0, 480, uvd.shape[:3])
    uvd[..., 2] = rng.uniform(500, 1200, uvd.shape[:3])
    return uvd


def make_nyu(folder: Path, kinects: int = 3, frames: int = 5) -> np.ndarray:
    folder.mkdir(parents=True, exist_ok=True)
    for k in range(1, kinects + 1):
        for i in range(frames):
            cv2.imwrite(str(folder / f"depth_{k}_{i + 1:07d}.png"), encode_nyu_depth(nyu_depth(k, i)))
            cv2.imwrite(str(folder / f"rgb_{k}_{i + 1:07d}.png"), cv2.cvtColor(nyu_rgb(k, i), cv2.COLOR_RGB2BGR))
    uvd = nyu_uvd(kinects, frames)
    z = uvd[..., 2]
    xyz = np.stack([(uvd[..., 0] - 320) * z / NYU_INTRINSICS.fx, (240 - uvd[..., 1]) * z / NYU_INTRINSICS.fy, z], -1)
    names = np.empty((1, 36), dtype=object)
    names[0, :] = list(NYU_JOINT_NAMES)
    scipy.io.savemat(str(folder / "joint_data.mat"), {"joint_uvd": uvd, "joint_xyz": xyz, "joint_names": names})
    return uvd


# --- exact math ------------------------------------------------------------------

def test_decode_nyu_depth_exact():
    bgr = np.array([[[0x34, 0x12, 0x99], [0xFF, 0xFF, 0], [1, 0, 0]]], np.uint8)  # B, G, R
    assert decode_nyu_depth(bgr).tolist() == [[0x1234, 65535, 1]]
    assert decode_nyu_depth(bgr).dtype == np.uint16


def test_nyu_joint_names_and_mapping():
    assert NYU_JOINT_NAMES[:6] == ("F1_KNU3_A", "F1_KNU3_B", "F1_KNU2_A", "F1_KNU2_B", "F1_KNU1_A", "F1_KNU1_B")
    assert NYU_JOINT_NAMES[24] == "TH_KNU3_A" and NYU_JOINT_NAMES[30:] == tuple(f"PALM_{i}" for i in range(1, 7))
    index = nyu_keypoint_indices(NYU_JOINT_NAMES)
    expected = {"wrist": -1, "thumb_cmc": 29, "thumb_mcp": 28, "thumb_ip": 26, "thumb_tip": 24,
                "index_mcp": 23, "index_pip": 22, "index_dip": 20, "index_tip": 18,
                "middle_mcp": 17, "middle_tip": 12, "ring_pip": 10, "little_mcp": 5, "little_dip": 2,
                "little_tip": 0}
    for name, want in expected.items():
        assert index[KEYPOINT_NAMES.index(name)] == want, name
    assert len(set(index[index >= 0])) == 20 and set(NYU_KEYPOINT_MAP) == set(KEYPOINT_NAMES)


def test_uvd_to_keypoints_exact():
    uvd = np.zeros((1, 36, 3))
    k = NYU_INTRINSICS
    uvd[0, 24] = [k.cx + k.fx, k.cy + 2 * k.fy, 500.0]  # thumb_tip: one focal length right, two down, 0.5 m
    uvd[0, 18] = [k.cx, k.cy, 1000.0]  # index_tip on the optical axis at 1 m
    kp = uvd_to_keypoints(uvd, nyu_keypoint_indices(NYU_JOINT_NAMES))
    assert kp.shape == (1, 21, 3)
    np.testing.assert_allclose(kp[0, KEYPOINT_NAMES.index("thumb_tip")], [0.5, 1.0, 0.5], atol=1e-12)
    np.testing.assert_allclose(kp[0, KEYPOINT_NAMES.index("index_tip")], [0.0, 0.0, 1.0], atol=1e-12)
    assert np.isnan(kp[0, 0]).all()


def test_depth_to_mm_exact():
    raw = np.array([[0, 1, 3, 5000, 65535]], np.uint16)
    assert depth_to_mm(raw, 1000.0).tolist() == [[0, 1, 3, 5000, 65535]]
    # TUM: 5000 units per metre -> 0.2 mm per unit; 3 -> 0.6 -> 1 mm
    assert depth_to_mm(raw, 5000.0).tolist() == [[0, 0, 1, 1000, 13107]]
    assert depth_to_mm(raw, 100.0).tolist() == [[0, 10, 30, 50000, 65535]]  # cm -> saturates


def test_parse_frame_range():
    assert parse_frame_range(None, 5) == range(5)
    assert parse_frame_range("1:3", 5) == range(1, 3)
    assert parse_frame_range(":2", 5) == range(0, 2)
    assert parse_frame_range("3:", 5) == range(3, 5)
    for bad in ("3:3", "4:9", "a:b", "2"):
        with pytest.raises(HandtrackError, match="--frames"):
            parse_frame_range(bad, 5)


# --- property tests of the readers of untrusted files ---------------------------------

@given(arrays(np.uint16, st.tuples(st.integers(1, 8), st.integers(1, 8))))
def test_nyu_depth_roundtrip(depth):
    np.testing.assert_array_equal(decode_nyu_depth(encode_nyu_depth(depth)), depth)


@settings(max_examples=40, suppress_health_check=[HealthCheck.function_scoped_fixture], deadline=None)
@given(st.binary(max_size=600))
def test_joint_data_garbage_is_format_error(tmp_path, data):
    p = tmp_path / "joint_data.mat"
    p.write_bytes(data)
    with pytest.raises(FormatError) as e:
        load_nyu_joints(p, 1)
    assert str(p) in str(e.value)


@settings(max_examples=40, suppress_health_check=[HealthCheck.function_scoped_fixture], deadline=None)
@given(st.binary(max_size=300))
def test_depth_image_garbage_is_format_error(tmp_path, data):
    p = tmp_path / "d.png"
    p.write_bytes(b"\x89PNG\r\n\x1a\n" + data)
    with pytest.raises(FormatError):
        read_depth_units(p)


@settings(max_examples=25, suppress_health_check=[HealthCheck.function_scoped_fixture], deadline=None)
@given(st.sampled_from(["joint_uvd", "joint_names"]), st.one_of(
    st.just(np.zeros((2, 3))), st.just(np.zeros((1, 2, 36, 2))), st.just("text"),
    st.just(np.zeros((1, 2, 35, 3)))))
def test_joint_data_wrong_contents_is_format_error(tmp_path, key, value):
    p = tmp_path / "joint_data.mat"
    contents = {"joint_uvd": np.zeros((1, 2, 36, 3))}
    contents[key] = value
    scipy.io.savemat(str(p), contents)
    try:
        uvd, names = load_nyu_joints(p, 1)
    except FormatError as e:
        assert str(p) in str(e)
    else:  # only a well-formed file may load
        assert uvd.shape[1:] == (36, 3) and len(names) == 36


# --- the CLI -------------------------------------------------------------------

def test_import_nyu(tmp_path):
    src = tmp_path / "train"
    uvd = make_nyu(src)
    out = tmp_path / "s"
    assert main(["-q", "import", "nyu", str(src), str(out), "--kinect", "2", "--frames", "1:4"]) == 0
    check_format("session", out)
    s = Session(out)
    assert len(s) == 3 and s.info.device == "nyu" and s.intrinsics == NYU_INTRINSICS
    for j in range(3):
        f = s.read(j)
        np.testing.assert_array_equal(f.depth, nyu_depth(2, j + 1))
        np.testing.assert_array_equal(f.rgb, nyu_rgb(2, j + 1))
    gt = read_ground_truth(out / "ground_truth.h5")
    assert gt.frame_index.tolist() == [0, 1, 2] and "NYU" in gt.source
    assert np.isnan(gt.keypoints[:, 0]).all() and not np.isnan(gt.keypoints[:, 1:]).any()
    # matches NYU's own joint_xyz (mm, y up) for the same joints
    xyz = scipy.io.loadmat(str(src / "joint_data.mat"))["joint_xyz"][1, 1:4]
    index = nyu_keypoint_indices(NYU_JOINT_NAMES)
    want = xyz[:, index[1:]] * np.array([1, -1, 1]) / 1000.0
    np.testing.assert_allclose(gt.keypoints[:, 1:], want, atol=1e-6)
    thumb_tip = uvd[1, 2, 24]
    z = thumb_tip[2] / 1000
    np.testing.assert_allclose(gt.keypoints[1, 4], [(thumb_tip[0] - 320) * z / 588.036865,
                                                     (thumb_tip[1] - 240) * z / 587.075073, z], atol=1e-6)


def test_import_nyu_missing_frame_keeps_what_was_imported(tmp_path, capsys):
    src = tmp_path / "test"
    make_nyu(src, kinects=1, frames=5)
    (src / "depth_1_0000004.png").unlink()
    out = tmp_path / "s"
    assert main(["-q", "import", "nyu", str(src), str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "depth_1_0000004.png: missing" in err[0]
    check_format("session", out)
    assert len(Session(out)) == 3 and len(read_ground_truth(out / "ground_truth.h5").frame_index) == 3


@pytest.mark.parametrize("args, message", [
    (["--kinect", "4"], "--kinect 4 does not exist"),
    (["--frames", "2:9"], "outside the 5 frames"),
    (["--frames", "x"], "--frames must be A:B"),
])
def test_import_nyu_bad_options(tmp_path, capsys, args, message):
    src = tmp_path / "train"
    make_nyu(src, kinects=3, frames=5)
    assert main(["import", "nyu", str(src), str(tmp_path / "s"), *args]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err
    assert not (tmp_path / "s").exists()


def test_import_nyu_with_joint_names_it_does_not_know_is_refused_not_an_empty_truth(tmp_path, capsys):
    src = tmp_path / "train"
    make_nyu(src, kinects=1, frames=2)
    mat = scipy.io.loadmat(str(src / "joint_data.mat"))
    names = np.empty((1, 36), dtype=object)
    names[0, :] = [f"J{i}" for i in range(36)]
    scipy.io.savemat(str(src / "joint_data.mat"), {"joint_uvd": mat["joint_uvd"], "joint_names": names})
    assert main(["import", "nyu", str(src), str(tmp_path / "s")]) == 2
    err = capsys.readouterr().err.strip()
    assert "joint_data.mat: none of joint_names (J0, J1, J2, ...)" in err and "\n" not in err, err


def test_import_nyu_not_a_dataset(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    assert main(["import", "nyu", str(tmp_path / "empty"), str(tmp_path / "s")]) == 2
    assert "joint_data.mat: missing" in capsys.readouterr().err


def _write_images(src: Path, n: int = 4, rgb_names=None, depth_names=None):
    (src / "rgb").mkdir(parents=True)
    (src / "depth").mkdir(parents=True)
    rgb_names = rgb_names or [f"{i}.png" for i in range(n)]
    depth_names = depth_names or [f"{i}.png" for i in range(n)]
    for i, (rn, dn) in enumerate(zip(rgb_names, depth_names)):
        cv2.imwrite(str(src / "rgb" / rn), cv2.cvtColor(nyu_rgb(1, i), cv2.COLOR_RGB2BGR))
        raw = np.full((H, W), 5000 * (i + 1), np.uint16)
        raw[0, :3] = [0, 1, 3]
        cv2.imwrite(str(src / "depth" / dn), raw)


def test_import_images_pairs_by_name_and_scales_depth(tmp_path):
    src = tmp_path / "rec"
    # natural order: 2 before 10; stems pair across folders
    names = ["frame2.png", "frame10.png", "frame1.png"]
    _write_images(src, rgb_names=names, depth_names=names)
    out = tmp_path / "s"
    assert main(["-q", "import", "images", str(src), str(out), "--intrinsics", "500,501,19.5,14.5",
                 "--depth-scale", "5000", "--fps", "15"]) == 0
    check_format("session", out)
    s = Session(out)
    assert len(s) == 3 and s.intrinsics.fx == 500 and s.intrinsics.cy == 14.5 and s.info.fps == 15
    # frame1 (i=2), frame2 (i=0), frame10 (i=1): raw 5000 (i + 1) units = (i + 1) m
    for j, i in enumerate([2, 0, 1]):
        f = s.read(j)
        assert f.rgb[5, 5, 0] == 10 + i
        assert f.depth[5, 5] == 1000 * (i + 1)
        assert f.depth[0, :3].tolist() == [0, 0, 1]


def test_import_images_pairs_by_order_and_frames(tmp_path):
    src = tmp_path / "rec"
    _write_images(src, rgb_names=[f"c{i}.png" for i in range(4)], depth_names=[f"d{i}.png" for i in range(4)])
    out = tmp_path / "s"
    assert main(["-q", "import", "images", str(src), str(out), "--intrinsics", "500,500,20,15",
                 "--frames", "1:3"]) == 0
    s = Session(out)
    assert len(s) == 2 and s.read(0).depth[5, 5] == 10000 and s.read(1).rgb[0, 0, 0] == 12
    check_format("session", out)


def test_import_images_errors(tmp_path, capsys):
    src = tmp_path / "rec"
    _write_images(src, n=3)
    cv2.imwrite(str(src / "depth" / "1.png"), np.zeros((H, W), np.uint8))
    out = tmp_path / "s"
    assert main(["import", "images", str(src), str(out), "--intrinsics", "500,500,20,15"]) == 2
    err = capsys.readouterr().err.strip()
    assert "depth/1.png: depth images must be 16-bit" in err and "\n" not in err
    check_format("session", out)
    assert len(Session(out)) == 1
    for args, message in [(["--intrinsics", "1,2,3"], "--intrinsics must be fx,fy,cx,cy"),
                          (["--intrinsics", "500,500,20,15", "--depth-scale", "0"], "--depth-scale must be > 0"),
                          (["--intrinsics", "500,500,20,15", "--rgb-dir", "nope"], "nope: not a folder")]:
        assert main(["import", "images", str(src), str(tmp_path / "t"), *args]) == 2
        assert message in capsys.readouterr().err


def test_import_images_count_mismatch(tmp_path, capsys):
    src = tmp_path / "rec"
    _write_images(src, n=3, rgb_names=["a.png", "b.png", "c.png"], depth_names=["x.png", "y.png", "z.png"])
    (src / "depth" / "z.png").unlink()
    assert main(["import", "images", str(src), str(tmp_path / "s"), "--intrinsics", "1,1,0,0"]) == 2
    assert "3 colour images but 2 depth images" in capsys.readouterr().err
