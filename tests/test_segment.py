"""Hand detection and isolation on drawn frames, and the `segment` command's files.

The drawn scenes test the thesis's skin-blob isolation (``segment.isolation = "skin"``); the depth-first
isolation has its own tests in test_observe_depth.py.
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from handtrack_cli.bench import benchmark_segment
from handtrack_cli.camera import Intrinsics
from handtrack_cli.cli import main
from handtrack_cli.config import SegmentConfig
from handtrack_cli.io import Frame, Session, SessionWriter
from handtrack_cli.observe import (
    SKIN_NON,
    SKIN_STRONG,
    SKIN_WEAK,
    Segmenter,
    SkinModel,
    colours_of_class,
    median_filtered,
)

H, W = 120, 160
K = Intrinsics(fx=150.0, fy=150.0, cx=79.5, cy=59.5)
MODEL = SkinModel.load()


def _colour(cls):
    """A colour of class ``cls`` (the middle one of the RGB grid that has it)."""
    c = colours_of_class(MODEL, cls)
    return c[len(c) // 2]


STRONG, WEAK, NON = _colour(SKIN_STRONG), _colour(SKIN_WEAK), _colour(SKIN_NON)


def scene(hand_mm=600, face_mm=700):
    """A big strong-skin hand rectangle, a smaller face disc, weak pixels joined and isolated."""
    rgb = np.tile(NON, (H, W, 1)).astype(np.uint8)
    depth = np.full((H, W), 1500, np.uint16)
    rgb[30:90, 20:70] = STRONG                 # hand: 3000 px
    depth[30:90, 20:70] = hand_mm
    rgb[90:100, 20:70] = WEAK                  # weak strip touching the hand
    depth[90:100, 20:70] = hand_mm
    cv2.circle(rgb, (120, 40), 18, STRONG.tolist(), -1)  # face: ~1000 px
    cv2.circle(depth, (120, 40), 18, int(face_mm), -1)
    rgb[105:115, 100:150] = WEAK               # isolated weak region
    return rgb, depth


def observe(rgb, depth, cfg=None, previous=None):
    cfg = cfg or SegmentConfig(median_ksize=1, dilate_radius=0, min_blob_pixels=100)
    seg = Segmenter(MODEL, dataclasses.replace(cfg, isolation="skin"))
    return seg.observe(Frame(0, rgb, depth), K, previous)


def test_colours_have_the_classes_they_claim():
    assert MODEL.classify(np.array([[STRONG, WEAK, NON]], np.uint8)).tolist() == [[SKIN_STRONG, SKIN_WEAK,
                                                                                    SKIN_NON]]


def test_largest_blob_is_the_hand_and_joined_weak_is_kept():
    rgb, depth = scene()
    obs = observe(rgb, depth)
    assert obs.hand_found and obs.reason == ""
    assert obs.blobs == 2
    assert obs.mask[30:100, 20:70].all()                        # hand + its weak strip
    assert obs.mask.sum() == 70 * 50                            # nothing else
    assert not obs.mask[105:115, 100:150].any()                 # isolated weak dropped
    assert not obs.mask[40, 120]                                # the face is not the hand
    assert obs.bbox == (20, 30, 70, 100)
    np.testing.assert_allclose(obs.centroid_uv, [44.5, 64.5])
    assert set(np.unique(obs.skin)) == {SKIN_NON, SKIN_WEAK, SKIN_STRONG}
    np.testing.assert_array_equal(obs.depth_mm[obs.mask], 600)
    assert (obs.depth_mm[~obs.mask] == 0).all()
    # centre: per-coordinate median of the back-projected points at z = 0.6 m
    np.testing.assert_allclose(obs.centroid_m, [(44.5 - 79.5) * 0.6 / 150, (64.5 - 59.5) * 0.6 / 150, 0.6])
    assert set(obs.timing) == {"preprocess", "skin", "isolate"}


def test_nearest_blob_follows_the_previous_hand_and_largest_ignores_it():
    rgb, depth = scene()
    face_centre = K.backproject(120, 40, 0.7)
    obs = observe(rgb, depth, previous=face_centre)
    assert obs.hand_found and obs.mask[40, 120] and not obs.mask[50, 40]
    assert np.linalg.norm(obs.centroid_m - face_centre) < 0.01
    largest = observe(rgb, depth, SegmentConfig(median_ksize=1, dilate_radius=0, min_blob_pixels=100,
                                                blob_choice="largest"),
                      previous=face_centre)
    assert largest.mask[50, 40]
    # the 25 cm filter: from the face's centre the hand (about 0.53 m away) has no depth left
    assert not largest.hand_found and largest.reason.startswith("no valid depth")
    assert largest.mask.any() and not largest.depth_mm.any()


def test_depth_range_holes_and_hand_radius():
    rgb, depth = scene()
    depth[30:40, 20:70] = 0        # holes
    depth[40:50, 20:70] = 950      # beyond z_max = 0.9 m
    depth[50:60, 20:70] = 350      # nearer than z_min = 0.4 m
    depth[60:70, 20:70] = 880      # in range, but 28 cm behind the centre
    obs = observe(rgb, depth)
    assert obs.hand_found
    d = obs.depth_mm
    assert (d[30:60, 20:70] == 0).all() and (d[60:70, 20:70] == 880).all() and (d[70:100, 20:70] == 600).all()
    centre = np.array([obs.centroid_m[0], obs.centroid_m[1], 0.6])
    near = observe(rgb, depth, previous=centre)
    assert (near.depth_mm[60:70, 20:70] == 0).all() and (near.depth_mm[70:100, 20:70] == 600).all()


def test_no_hand_is_not_an_error():
    rgb = np.tile(NON, (H, W, 1)).astype(np.uint8)
    depth = np.full((H, W), 600, np.uint16)
    obs = observe(rgb, depth)
    assert not obs.hand_found and obs.reason == "no skin blob" and not obs.mask.any() and obs.centroid_m is None
    rgb2, depth2 = scene(hand_mm=1200, face_mm=1300)  # all skin out of range
    obs = observe(rgb2, depth2)
    assert not obs.hand_found and obs.mask.any() and obs.centroid_m is None
    small = observe(*scene(), SegmentConfig(median_ksize=1, dilate_radius=0, min_blob_pixels=5000))
    assert not small.hand_found and small.reason == "no skin blob"


def test_median_filter_removes_isolated_pixels_and_rounds_corners():
    rgb, depth = scene()
    rgb[10, 100] = STRONG                      # a speck of strong skin, 0.6 m
    depth[10, 100] = 600
    cfg = SegmentConfig(median_ksize=5, dilate_radius=0, min_blob_pixels=1)
    obs = observe(rgb, depth, cfg)
    assert obs.skin[10, 100] == SKIN_NON and obs.blobs == 2
    assert not obs.mask[30, 20] and obs.mask[31, 22] and obs.mask[60, 20]   # corner pixel gone, edges kept
    raw = observe(rgb, depth, SegmentConfig(median_ksize=1, dilate_radius=0, min_blob_pixels=1))
    assert raw.skin[10, 100] == SKIN_STRONG and raw.blobs == 3


def test_dilation_grows_the_mask_by_the_radius():
    rgb, depth = scene()
    obs = observe(rgb, depth, SegmentConfig(median_ksize=1, dilate_radius=5, min_blob_pixels=100,
                                            mask_dilated=True))
    assert obs.mask[25, 44] and obs.mask[30:90, 15].all() and not obs.mask[24, 44]
    assert not obs.mask[25, 15]                # round mask: the box corner is 5 sqrt(2) away
    assert not obs.mask[30:90, 14].any()


def test_by_default_the_mask_is_the_blobs_skin_without_the_ring():
    rgb, depth = scene()
    ringed = observe(rgb, depth, SegmentConfig(median_ksize=1, dilate_radius=5, mask_dilated=True))
    obs = observe(rgb, depth, SegmentConfig(median_ksize=1, dilate_radius=5))
    assert not obs.mask[25, 44] and ringed.mask[25, 44]           # ring pixel: not skin
    assert (obs.mask == (ringed.mask & (obs.skin != 0))).all()
    assert (obs.depth_mm[~obs.mask] == 0).all()


def test_segment_command_writes_what_observe_returns(tmp_path, capsys):
    session = tmp_path / "s"
    frames = [scene(), scene(hand_mm=1200, face_mm=1300), scene(), scene()]
    with SessionWriter(session, W, H, K) as w:
        for rgb, depth in frames:
            w.write(rgb, depth)
    (session / "depth" / "000002.png").write_bytes(b"broken")
    out = tmp_path / "out"
    assert main(["segment", str(session), "-o", str(out), "--end", "4"]) == 0
    err = capsys.readouterr().err
    assert "bad frame      2" in err
    assert main(["segment", str(session), "-o", str(tmp_path / "none"), "--start", "3", "--end", "1"]) == 2
    assert "--start 3 is not before --end 1" in capsys.readouterr().err
    s = Session(session)
    seg = Segmenter(MODEL, SegmentConfig())
    previous = None
    for i in (0, 1, 3):
        obs = seg.observe(s.read(i), s.intrinsics, previous)
        previous = obs.centroid_m if obs.hand_found else None
        name = f"{i:06d}.png"
        np.testing.assert_array_equal(cv2.imread(str(out / "skin" / name), cv2.IMREAD_UNCHANGED), obs.skin)
        np.testing.assert_array_equal(cv2.imread(str(out / "mask" / name), cv2.IMREAD_UNCHANGED),
                                      obs.mask.astype(np.uint8) * 255)
        depth = cv2.imread(str(out / "depth" / name), cv2.IMREAD_UNCHANGED)
        assert depth.dtype == np.uint16
        np.testing.assert_array_equal(depth, obs.depth_mm.astype(np.uint16))
    assert not (out / "skin" / "000002.png").exists()
    sheet = cv2.imread(str(out / "contact_sheet.png"))
    assert sheet is not None and sheet.shape[0] > 0
    assert sorted(p.name for p in out.iterdir()) == ["contact_sheet.png", "depth", "mask", "skin"]


def test_segment_command_errors(tmp_path, capsys):
    assert main(["segment", str(tmp_path / "nope"), "-o", str(tmp_path / "o")]) == 2
    assert "no such session directory" in capsys.readouterr().err
    session = tmp_path / "s"
    with SessionWriter(session, W, H, K) as w:
        w.write(*scene())
    (tmp_path / "m.json").write_text("{}")
    assert main(["segment", str(session), "-o", str(tmp_path / "o"), "--skin", str(tmp_path / "m.json")]) == 2
    assert "m.json" in capsys.readouterr().err


def test_benchmark_reports_ms_per_frame_of_the_tracking_benchmarks_sequence(tmp_path):
    """bench segment isolates the frames of the sequence bench track tracks (made under its root, rendered),
    each given the previous centre, and reports ms per frame, overall and per stage."""
    b = benchmark_segment(tmp_path, frames=3, passes=1)
    assert (b["width"], b["height"], b["frames"]) == (640, 480, 3) and b["sequence"].startswith("wave-s11-")
    assert (tmp_path / b["sequence"] / "session.json").exists()
    assert {"frame_ms", "preprocess_ms", "skin_ms", "isolate_ms"} <= set(b)
    assert all(b[k] > 0 for k in ("frame_ms", "preprocess_ms", "skin_ms", "isolate_ms"))


@pytest.mark.parametrize("seed", [0, 1])
def test_observe_on_random_frames_never_raises(seed):
    rng = np.random.default_rng(seed)
    rgb = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    depth = rng.integers(0, 2000, (H, W)).astype(np.uint16)
    obs = Segmenter(MODEL).observe(Frame(0, rgb, depth), K, np.array([0.0, 0.0, 0.6]))
    assert obs.mask.shape == (H, W) and obs.depth_mm.dtype == np.float32
    assert (obs.depth_mm[~obs.mask] == 0).all()


@pytest.mark.parametrize("ksize", [1, 5, 7])
def test_the_median_filter_of_a_box_is_that_box_of_the_whole_frame_filter(ksize):
    """median_filtered on a box (inside the image or on its border) gives, pixel for pixel, that box of
    the whole frame's median filter."""
    rgb = np.random.default_rng(3).integers(0, 256, (H, W, 3), dtype=np.uint8)
    whole = median_filtered(rgb, ksize)
    for box in [(slice(20, 70), slice(30, 100)), (slice(0, 40), slice(120, W)), (slice(0, H), slice(0, W))]:
        assert np.array_equal(median_filtered(rgb, ksize, box), whole[box])
