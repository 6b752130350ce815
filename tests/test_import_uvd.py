"""``handtrack import uvd``: depth folders plus joint (u v d) labels in each layout, and its one-line errors."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from conftest import check_format

from handtrack_cli.cli import main
from handtrack_cli.io import Session, read_ground_truth
from handtrack_cli.io.importers import LAYOUTS
from handtrack_cli.pose import KEYPOINT_NAMES

W, H = 80, 60
FX, FY, CX, CY = 240.0, 241.0, 39.5, 29.5
SCALE = 8000.0  # 0.125 mm units
BACKGROUND = 32001


def _keypoints(n: int, seed: int = 0) -> np.ndarray:
    """(n, 21, 3) plausible camera-frame keypoints in metres, in front of the camera."""
    rng = np.random.default_rng(seed)
    base = np.array([0.0, 0.0, 0.5]) + rng.uniform(-0.02, 0.02, (n, 1, 3))
    return base + rng.uniform(-0.06, 0.06, (n, 21, 3)) * np.array([1.0, 1.0, 0.3])


def _fixture(root, layout: str, frames: int = 3, named: bool = False, count_line: bool = False):
    """Depth images in 0.125 mm with background pixels, and a labels file of ``layout`` made from known
    keypoints; returns (depth dir, labels path, keypoints (n, 21, 3), raw depth images)."""
    lay = LAYOUTS[layout]
    kp = _keypoints(frames)
    rng = np.random.default_rng(1)
    ddir = root / "depth"
    ddir.mkdir(parents=True)
    raws, lines = [], []
    if count_line:
        lines.append(str(frames))
    for i in range(frames):
        raw = rng.integers(3200, 8000, (H, W)).astype(np.uint16)
        raw[rng.random((H, W)) < 0.2] = BACKGROUND
        raw[0, 0] = 0
        cv2.imwrite(str(ddir / f"frame{i}.png"), raw)
        raws.append(raw)
        cols = []
        for ours in lay.keypoints:
            if ours is None:
                u, v, d = 40.0, 30.0, 4000.0  # a joint that is no keypoint of ours (a palm point)
            else:
                x, y, z = kp[i, KEYPOINT_NAMES.index(ours)]
                u, v, d = FX * x / z + CX, FY * y / z + CY, z * SCALE
            cols += [f"{u:.6f}", f"{v:.6f}", f"{d:.6f}"]
        lines.append(" ".join(([f"frame{i}.png"] if named else []) + cols))
    labels = root / "labels.txt"
    labels.write_text("# u v d per joint\n" + "\n".join(lines) + "\n")
    return ddir, labels, kp, raws


def _import(ddir, labels, out, layout, *extra):
    return main(["-q", "import", "uvd", str(ddir), str(labels), str(out), "--layout", layout,
                 "--intrinsics", f"{FX},{FY},{CX},{CY}", "--depth-scale", str(SCALE),
                 "--background", str(BACKGROUND), *extra])


@pytest.mark.parametrize("layout", ["msra", "icvl", "nyu14", "cvar"])
def test_each_layout_round_trips(tmp_path, layout):
    """Every layout's labels come back as the keypoints they were made from; depth in mm, background 0."""
    ddir, labels, kp, raws = _fixture(tmp_path, layout, named=layout == "icvl", count_line=layout == "msra")
    out = tmp_path / "session"
    assert _import(ddir, labels, out, layout) == 0
    check_format("session", out)
    check_format("truth", out / "ground_truth.h5")
    s = Session(out)
    assert s.depth_only and len(s) == 3 and not (out / "rgb").exists()
    frame = s.read(1)
    assert frame.rgb is None
    expected = np.floor(raws[1].astype(np.float64) / 8.0 + 0.5).astype(np.uint16)
    expected[raws[1] == BACKGROUND] = 0
    np.testing.assert_array_equal(frame.depth, expected)
    gt = read_ground_truth(out / "ground_truth.h5")
    mapped = [KEYPOINT_NAMES.index(k) for k in LAYOUTS[layout].keypoints if k is not None]
    np.testing.assert_allclose(gt.keypoints[:, mapped], kp[:, mapped], atol=1e-5)
    unmapped = sorted(set(range(21)) - set(mapped))
    assert np.isnan(gt.keypoints[:, unmapped]).all()
    assert len(mapped) == {"msra": 21, "cvar": 21, "icvl": 15, "nyu14": 5}[layout]


def _one_line(capsys, *words):
    err = capsys.readouterr().err.strip()
    assert err.startswith("handtrack: error: ") and "\n" not in err and "Traceback" not in err, err
    for w in words:
        assert w in err, err


def test_unknown_layout_is_one_line(tmp_path, capsys):
    """An unknown joint layout is refused in one line that lists the known ones."""
    ddir, labels, _, _ = _fixture(tmp_path, "msra")
    assert _import(ddir, labels, tmp_path / "s", "hands2017x") == 2
    _one_line(capsys, "unknown joint layout", "'hands2017x'", "msra", "icvl", "nyu14")


def test_wrong_column_count_names_file_and_line(tmp_path, capsys):
    """A labels line with the wrong number of columns is a one-line error naming the file and the line."""
    ddir, labels, _, _ = _fixture(tmp_path, "msra")
    lines = labels.read_text().splitlines()
    lines[2] = " ".join(lines[2].split()[:-3])  # line 3 of the file lacks one joint
    labels.write_text("\n".join(lines) + "\n")
    assert _import(ddir, labels, tmp_path / "s", "msra") == 2
    _one_line(capsys, str(labels), "line 3", "60 columns", "want 63")


def test_depth_image_of_another_size_names_file_and_line(tmp_path, capsys):
    """A depth image whose size differs from the first one's is a one-line error naming it and its labels
    line, and saying that the frames before it stay a valid session; a re-run may replace it."""
    ddir, labels, _, _ = _fixture(tmp_path, "msra")
    cv2.imwrite(str(ddir / "frame2.png"), np.full((H + 2, W), 4000, np.uint16))
    out = tmp_path / "s"
    assert _import(ddir, labels, out, "msra") == 2
    _one_line(capsys, str(ddir / "frame2.png"), f"{W}x{H + 2}", "labels line 4",
              f"(import stopped: {out} holds the 2 frames before it; --overwrite imports again)")
    assert len(Session(out)) == 2
    check_format("session", out)
    assert _import(ddir, labels, out, "msra") == 2
    _one_line(capsys, str(out), "already holds a session", "--overwrite")


def test_not_a_number_and_frame_count_mismatch(tmp_path, capsys):
    """A non-number and a wrong frame-count line are one-line errors naming the line."""
    ddir, labels, _, _ = _fixture(tmp_path, "icvl", count_line=True)
    text = labels.read_text().replace("\n3\n", "\n5\n")
    labels.write_text(text)
    assert _import(ddir, labels, tmp_path / "s", "icvl") == 2
    _one_line(capsys, str(labels), "line 2", "says 5 frames but 3 follow")
    lines = labels.read_text().splitlines()
    lines[1] = "3"
    lines[3] = lines[3].replace(lines[3].split()[4], "x1.5", 1)
    labels.write_text("\n".join(lines) + "\n")
    assert _import(ddir, labels, tmp_path / "s2", "icvl") == 2
    _one_line(capsys, str(labels), "line 4", "'x1.5' is not a number")


def test_fewer_unnamed_labels_lines_than_images_is_a_one_line_error(tmp_path, capsys):
    """Lines without image names pair with the images in order, so a labels file one line short is refused."""
    ddir, labels, _, _ = _fixture(tmp_path, "msra")
    lines = labels.read_text().splitlines()
    labels.write_text("\n".join(lines[:-1]) + "\n")
    assert _import(ddir, labels, tmp_path / "s", "msra") == 2
    _one_line(capsys, str(labels), "2 labelled frames but", "holds 3 images", "the counts must agree")
