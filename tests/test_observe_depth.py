"""Depth-aware hand isolation, adaptive skin and depth-only sessions (issue 15), on drawn, synthetic and
real (SR305) frames."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import REPO, check_format

from handtrack_cli.camera import Intrinsics
from handtrack_cli.cli import main
from handtrack_cli.config import Config
from handtrack_cli.io import Frame, Session, SessionWriter, read_ground_truth
from handtrack_cli.landmarks import missing_models
from handtrack_cli.observe import Segmenter, SkinModel, depth_components, hand_candidate
from handtrack_cli.synth import SKIN_RGB

SR305 = REPO.parent / "shared" / "data" / "sr305-depth"
W, H = 320, 240
K = Intrinsics(fx=288.65, fy=289.7, cx=159.5, cy=119.5)


def _px(metres: float, z: float) -> int:
    return int(round(metres * K.fx / z))


def hand_scene(hand_z=0.5, face_z=0.85, face_touches=True, rgb_face=SKIN_RGB):
    """A drawn RGB-D frame: an open hand (palm, five fingers) with a forearm reaching the bottom edge at
    ``hand_z``, a skin-coloured face at ``face_z`` touching the thumb in the image, a navy body behind.

    Returns (rgb, depth mm, true hand mask (H, W) bool: palm and fingers, no forearm)."""
    rgb = np.zeros((H, W, 3), np.uint8)
    rgb[:] = (150, 165, 185)
    depth = np.full((H, W), 2500, np.uint16)
    cx, cy = 130, 120
    hand = np.zeros((H, W), np.uint8)
    cv2.ellipse(hand, (cx, cy), (_px(0.045, hand_z), _px(0.05, hand_z)), 0, 0, 360, 1, -1)
    for dx, length in ((-0.03, 0.07), (-0.01, 0.08), (0.01, 0.075), (0.03, 0.06)):
        x = cx + _px(dx, hand_z)
        cv2.rectangle(hand, (x - _px(0.008, hand_z), cy - _px(0.04 + length, hand_z)),
                      (x + _px(0.008, hand_z), cy - _px(0.03, hand_z)), 1, -1)
    thumb_tip = (cx + _px(0.085, hand_z), cy - _px(0.03, hand_z))
    cv2.line(hand, (cx + _px(0.03, hand_z), cy + _px(0.02, hand_z)), thumb_tip, 1, _px(0.02, hand_z))
    arm = np.zeros((H, W), np.uint8)
    cv2.rectangle(arm, (cx - _px(0.028, hand_z), cy + _px(0.045, hand_z)), (cx + _px(0.028, hand_z), H - 1), 1, -1)
    arm &= ~hand
    body = np.zeros((H, W), np.uint8)
    cv2.rectangle(body, (200, 150), (W - 1, H - 1), 1, -1)
    face = np.zeros((H, W), np.uint8)
    r = _px(0.08, face_z)
    centre = (thumb_tip[0] + r + (0 if face_touches else 25), thumb_tip[1] - 10)
    cv2.circle(face, centre, r, 1, -1)
    for m, colour, z in ((body, (40, 60, 120), face_z + 0.15), (face, rgb_face, face_z),
                         (arm, (45, 95, 80), hand_z + 0.01), (hand, SKIN_RGB, hand_z)):
        rgb[m.astype(bool)] = colour
        depth[m.astype(bool)] = int(z * 1000)
    # fingers a little nearer than the palm, and the arm receding towards the elbow
    ys = np.arange(H)[:, None] * np.ones((1, W))
    depth[arm.astype(bool)] = (hand_z * 1000 + 10 + 0.4 * (ys[arm.astype(bool)] - cy))
    return rgb, depth, hand.astype(bool)


def iou(a, b):
    return float((a & b).sum() / max((a | b).sum(), 1))


def segmenter(**segment):
    cfg = Config()
    cfg = cfg.override({f"segment.{k}": v for k, v in segment.items()})
    return Segmenter(SkinModel.from_config(cfg.skin), cfg.segment, cfg.candidate, cfg.adapt)


def test_depth_components_break_at_depth_jumps():
    """Touching regions 0.35 m apart in depth are two components; a continuous slope stays one."""
    d = np.zeros((40, 60), np.float32)
    d[:, :30] = 500
    d[:, 30:] = 850
    d[:20, :] += np.linspace(0, 40, 60)[None]  # a gentle slope: no jump
    n, labels = depth_components(d, d > 0, 30.0)
    assert n - 1 == 2
    assert len(set(labels[:, :30].ravel())) == 1 and len(set(labels[:, 30:].ravel())) == 1
    assert labels[0, 0] != labels[0, 59]
    assert (labels > 0).all()  # pixels at the jump went back to their own side


def test_percentile_and_column_medians_are_numpys():
    """The candidate's one-partition percentile is ``np.percentile`` (to the input's precision: numpy
    interpolates float32 in float32) and its column medians ``np.median(axis=0)`` exactly, on float32 and
    float64 values of any length."""
    from handtrack_cli._reductions import column_medians, percentile

    rng = np.random.default_rng(3)
    for n in (1, 2, 3, 10, 101, 4000):
        for dtype in (np.float32, np.float64):
            z = (rng.random(n) * 0.5 + 0.4).astype(dtype)
            for q in (0.0, 1.0, 2.0, 50.0, 99.0, 100.0):
                rel = 1e-6 if dtype == np.float32 else 1e-12
                assert percentile(z, q) == pytest.approx(float(np.percentile(z, q)), rel=rel, abs=0), (n, q)
            pts = rng.random((n, 3)).astype(dtype)
            np.testing.assert_array_equal(column_medians(pts), np.median(pts, axis=0))



def test_row_percentiles_are_numpys_nanpercentile_to_the_bit():
    """row_percentiles equals ``np.nanpercentile(axis=1)`` exactly on rows with any number of NaNs, one finite
    value or none missing, at every percentile the lifting might be configured with."""
    from handtrack_cli._reductions import row_percentiles

    rng = np.random.default_rng(5)
    for trial in range(300):
        rows, k = int(rng.integers(1, 25)), int(rng.integers(1, 300))
        x = np.round(rng.random((rows, k)) * 3000 + 300) if trial % 2 else rng.normal(size=(rows, k))
        x[rng.random((rows, k)) < rng.random()] = np.nan
        x[np.isnan(x).all(axis=1), 0] = 7.0  # every row keeps a value
        for q in (0.0, 12.5, 25.0, 30.0, 50.0, 100.0):
            np.testing.assert_array_equal(row_percentiles(x, q), np.nanpercentile(x, q, axis=1))

def test_face_touching_the_hand_is_not_in_the_hand_mask():
    """A skin face touching the thumb in the image, 0.35 m behind the hand: S_O holds the hand, not the face."""
    rgb, depth, truth = hand_scene()
    # 2D skin blobs alone merge them (the thesis's isolation):
    old = segmenter(isolation="skin").observe(Frame(0, rgb, depth), K)
    assert old.mask[depth == 850].sum() > 500
    for isolation in ("depth+skin", "depth"):
        obs = segmenter(isolation=isolation).observe(Frame(0, rgb if isolation != "depth" else None, depth), K)
        assert obs.hand_found, obs.reason
        assert obs.mask[depth == 850].sum() == 0, isolation
        assert iou(obs.mask, truth) > 0.85, (isolation, iou(obs.mask, truth))
        assert (obs.depth_mm[obs.mask] > 0).all() and obs.depth_mm[~obs.mask].max() == 0


def test_face_at_the_hands_own_depth_is_split_off_at_the_thumb():
    """A face touching the thumb at the hand's own depth (no depth jump to break at): the blob is split at the
    thumb, and S_O holds the hand, not the face."""
    rgb, depth, truth = hand_scene(face_z=0.5)
    face = (depth == 500) & ~truth & (np.arange(W)[None] > 130 + _px(0.09, 0.5))
    assert face.sum() > 2000
    for isolation in ("depth+skin", "depth"):
        obs = segmenter(isolation=isolation).observe(Frame(0, rgb if isolation != "depth" else None, depth), K)
        assert obs.hand_found, obs.reason
        assert obs.mask[face].mean() < 0.02, isolation
        assert iou(obs.mask, truth) > 0.8, (isolation, iou(obs.mask, truth))


def test_a_hand_split_across_itself_against_a_face_is_joined_again_when_it_was_open():
    """A hand with a crease across it touching a face 1 cm nearer: the split at the necks cuts the hand in two
    as well; S_O holds both halves but not the face when the previous pose was open (``merge_max_curl``), and
    only the half at the previous hand for a fist, without a previous pose, or with ``merge_width_ratio`` 0."""
    depth = np.full((H, W), 2500, np.uint16)
    z = 0.5
    upper, lower, face = (np.zeros((H, W), np.uint8) for _ in range(3))
    cv2.ellipse(upper, (100, 95), (_px(0.045, z), _px(0.035, z)), 0, 0, 360, 1, -1)  # knuckles and fingers
    cv2.ellipse(lower, (100, 95 + _px(0.075, z)), (_px(0.042, z), _px(0.032, z)), 0, 0, 360, 1, -1)  # palm
    cv2.rectangle(upper, (94, 95), (106, 95 + _px(0.075, z)), 1, -1)  # the crease: 1.2 cm wide
    cv2.circle(face, (100 + _px(0.131, z), 95), _px(0.09, z), 1, -1)  # overlapping the knuckles by 4 mm
    depth[face.astype(bool)] = 490
    depth[(upper | lower).astype(bool)] = 500
    lower, face = lower.astype(bool), face.astype(bool) & ~(upper | lower).astype(bool)
    for ratio, curl, joined in ((1.5, 0.0, True), (1.5, 0.3, True), (1.5, 0.9, False), (1.5, None, False),
                                (0.0, 0.0, False)):
        cfg = Config().override({"segment.isolation": "depth", "candidate.merge_width_ratio": ratio})
        obs = Segmenter(SkinModel.from_config(cfg.skin), cfg.segment, cfg.candidate, cfg.adapt).observe(
            Frame(0, None, depth), K, K.backproject(100, 95, z), curl)  # tracking: the previous hand at the knuckles
        assert obs.hand_found, obs.reason
        assert obs.mask[face].mean() < 0.1, (ratio, curl, obs.mask[face].mean())
        assert (obs.mask[lower].mean() > 0.9) == joined, (ratio, curl, obs.mask[lower].mean())


def test_the_blended_rim_of_the_hand_stays_in_s_o_and_a_sleeves_cuff_does_not():
    """A hand whose outermost pixel ring blends its colour with the background, and a sleeve's cuff over the
    base of the palm: with ``skin_rim_px`` 1, S_O keeps the rim and drops the cuff; counting the rim as
    non-skin (0, the default) puts the skin below ``min_skin_fraction`` of the candidate, and S_O falls back
    to it, cuff and all."""
    rgb, depth, truth = hand_scene(face_touches=False)
    rim = truth & ~cv2.erode(truth.view(np.uint8), np.ones((3, 3), np.uint8)).view(bool)
    rgb[rim] = (rgb[rim].astype(np.int32) + (150, 165, 185)) // 2  # half hand, half background
    cuff = truth & ~rim & (np.arange(H)[:, None] >= 140)  # the palm's lowest 9 rows
    rgb[cuff] = (45, 95, 80)  # the sleeve's green
    obs = segmenter(skin_rim_px=1).observe(Frame(0, rgb, depth), K)
    assert obs.colour == "refined" and obs.mask[rim].mean() > 0.8 and obs.mask[cuff].mean() < 0.1
    assert iou(obs.mask, truth & ~cuff) > 0.95
    rimless = segmenter().observe(Frame(0, rgb, depth), K)
    assert rimless.colour == "depth" and rimless.mask[cuff].all()


def test_the_forearm_is_cut_at_the_wrist_from_depth_alone():
    """Depth only: the forearm reaching the image edge is cut off near the wrist (sleeve or bare)."""
    rgb, depth, truth = hand_scene(face_touches=False)
    obs = segmenter(isolation="depth").observe(Frame(0, None, depth), K)
    ys = np.nonzero(obs.mask)[0]
    wrist_row = 120 + _px(0.05, 0.5)
    assert ys.max() < wrist_row + _px(0.03, 0.5)    # at most 3 cm of forearm kept
    assert obs.mask[truth].mean() > 0.9


def test_nearest_hand_sized_blob_unless_tracking_prefers_the_previous_hand():
    """Two hand-sized blobs: the nearer wins on a fresh start, the one at the previous hand when tracking;
    a blob far too large (a wall-sized board in range) is never the hand."""
    depth = np.full((H, W), 2500, np.uint16)
    depth[150:, :] = 700                                     # a board across the bottom, in range
    cv2.ellipse(depth, (80, 80), (_px(0.045, 0.5), _px(0.07, 0.5)), 0, 0, 360, 500, -1)
    cv2.ellipse(depth, (240, 80), (_px(0.045, 0.6), _px(0.07, 0.6)), 0, 0, 360, 600, -1)
    seg = segmenter(isolation="depth")
    first = seg.observe(Frame(0, None, depth), K)
    assert first.hand_found and abs(first.centroid_uv[0] - 80) < 5
    at_second = K.backproject(240, 80, 0.6)
    tracked = seg.observe(Frame(1, None, depth), K, at_second)
    assert tracked.hand_found and abs(tracked.centroid_uv[0] - 240) < 5
    assert not tracked.mask[150:].any()


def test_when_tracking_the_hand_merged_with_a_face_is_followed_not_the_other_hand():
    """A palm overlapping a face at its own depth (one blob, too wide for a hand, no neck) and a hand-sized
    blob elsewhere: a fresh start takes the other blob, tracking keeps the blob at the previous hand."""
    depth = np.full((H, W), 2500, np.uint16)
    cv2.ellipse(depth, (90, 130), (_px(0.045, 0.5), _px(0.06, 0.5)), 0, 0, 360, 500, -1)  # the palm
    cv2.circle(depth, (90 + _px(0.06, 0.5), 110), _px(0.075, 0.5), 505, -1)                 # a face behind it
    cv2.ellipse(depth, (260, 70), (_px(0.045, 0.6), _px(0.07, 0.6)), 0, 0, 360, 600, -1)   # the other hand
    seg = segmenter(isolation="depth")
    fresh = seg.observe(Frame(0, None, depth), K)
    assert fresh.hand_found and abs(fresh.centroid_uv[0] - 260) < 5
    palm = K.backproject(90, 130, 0.5)
    tracked = seg.observe(Frame(1, None, depth), K, palm)
    assert tracked.hand_found and tracked.mask[130, 90] and not tracked.mask[70, 260]


def test_egocentric_range_hand_at_30_cm():
    """A hand 0.3 m from the camera is found when the configured range is the egocentric 0.25-0.45 m."""
    rgb, depth, truth = hand_scene(hand_z=0.3, face_z=0.4, face_touches=False)
    seg = segmenter(isolation="depth", depth_min_m=0.25, depth_max_m=0.45)
    obs = seg.observe(Frame(0, None, depth), K)
    assert obs.hand_found and iou(obs.mask, truth) > 0.8
    lo, hi = obs.range_m
    assert 0.25 <= lo < 0.3 < hi <= 0.45


def _cast(rgb: np.ndarray) -> np.ndarray:
    """Gains 0.7 / 1.0 / 1.4 on R, G, B and half the brightness."""
    return np.clip(rgb.astype(np.float32) * np.array([0.7, 1.0, 1.4]) * 0.5, 0, 255).astype(np.uint8)


@pytest.fixture(scope="module")
def wave(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("observe") / "wave"
    assert main(["-q", "synth", str(out), "--motion", "wave", "--frames", "6", "--seed", "2",
                 "--size", f"{W}x{H}"]) == 0
    return out


def test_colour_cast_still_gives_the_hand_mask(wave):
    """With a blue cast at half brightness the adapted skin still gives S_O with IoU >= 0.85 against the
    uncast session's (the fixed prior alone loses most of the hand)."""
    s = Session(wave)
    plain, cast = segmenter(), segmenter()
    prior_only = segmenter(isolation="skin")
    for frame in s.frames():
        a = plain.observe(frame, s.intrinsics)
        b = cast.observe(dataclasses.replace(frame, rgb=_cast(frame.rgb)), s.intrinsics)
        c = prior_only.observe(dataclasses.replace(frame, rgb=_cast(frame.rgb)), s.intrinsics)
        assert a.hand_found and b.hand_found
        assert iou(a.mask, b.mask) >= 0.85, (frame.index, iou(a.mask, b.mask))
        assert iou(a.mask, c.mask) < 0.5
    assert cast.adaptive.updates == len(s)
    # the adapted mean moved towards the cast skin's colour
    u, v = cv2.cvtColor(_cast(np.array([[SKIN_RGB]], np.uint8)), cv2.COLOR_RGB2YUV)[0, 0, 1:]
    assert np.linalg.norm(cast.adaptive.model.mean - [u, v]) < np.linalg.norm(cast.skin_model.mean - [u, v]) / 3


_SR305_CAMERA = Intrinsics(476.007, 476.007, 313.683, 242.755)  # the set's readme.txt


def _sr305_frames():
    """(path, depth (480, 640) uint16 mm) of the 19 real SR305 frames (stored in 0.125 mm units)."""
    assert "476.007" in (SR305 / "readme.txt").read_text()
    files = sorted(SR305.glob("*/*.png"))
    assert len(files) == 19
    for path in files:
        raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        yield path, (raw.astype(np.float64) * 0.125 + 0.5).astype(np.uint16)


@pytest.mark.skipif(not SR305.is_dir(), reason="../shared/data/sr305-depth not present beside the clone")
@pytest.mark.skipif(bool(missing_models()), reason="landmark model not fetched (make setup)")
@pytest.mark.xdist_group("landmarks")
def test_sr305_real_depth_frames_landmarks_found_on_the_hand():
    """On all 19 real SR305 depth frames the network, shown the shaded depth alone, finds the hand
    (presence >= 0.9) with at least 19 of its 21 landmarks on the hand's mask (grown by 4 pixels)."""
    from handtrack_cli.landmarks import LandmarkStage

    cfg = Config()
    segmenter = Segmenter(SkinModel.load(), cfg.segment)
    stage = LandmarkStage(cfg.landmarks, _SR305_CAMERA)
    for path, depth in _sr305_frames():
        obs = segmenter.observe(Frame(0, None, depth), _SR305_CAMERA)
        assert obs.hand_found, path
        stage.reset()
        flm = stage.observe(None, depth, obs.mask, 0.19)
        assert flm is not None and flm.found and flm.presence >= 0.9, (path, flm and flm.presence)
        grown = cv2.dilate(obs.mask.astype(np.uint8), np.ones((9, 9), np.uint8)) > 0
        u, v = np.round(flm.uv).astype(int).T
        inside = (u >= 0) & (u < 640) & (v >= 0) & (v < 480)
        assert grown[v[inside], u[inside]].sum() >= 19, (path, flm.uv.round())


@pytest.mark.skipif(not SR305.is_dir(), reason="../shared/data/sr305-depth not present beside the clone")
def test_sr305_real_depth_frames_hand_found_arm_and_body_excluded():
    """On all 19 real SR305 depth frames the hand is found, hand-sized, nearer than the body, with the
    arm cut off (its extent at most a hand's) and the body outside it."""
    k = _SR305_CAMERA
    cfg = Config()
    for path, depth in _sr305_frames():
        cand = hand_candidate(depth, k, cfg.candidate, (cfg.segment.depth_min_m, cfg.segment.depth_max_m))
        assert cand.found, (path, cand.reason)
        vs, us = np.nonzero(cand.mask)
        z = depth[vs, us] * 0.001
        pts = k.backproject(us, vs, z)
        extent = np.ptp(pts[:, :2], axis=0)
        assert np.hypot(*extent) < 0.28 and max(extent) < 0.24, (path, extent)  # a hand, not hand + forearm
        assert 0.006 < cand.area_m2 < 0.025, (path, cand.area_m2)
        body = depth[(depth > 0) & ~cand.blob]
        assert np.median(z) < np.median(body) * 0.001  # the body is behind, and not in the mask
        assert cand.mask.sum() < 0.5 * (depth > 0).sum()


def _depth_only_copy(src: Path, out: Path) -> None:
    """``src``'s depth and ground truth as a depth-only session, through ``import uvd`` (MSRA order)."""
    from handtrack_cli.io.importers import LAYOUTS
    from handtrack_cli.pose import KEYPOINT_NAMES

    s = Session(src)
    k = s.intrinsics
    gt = read_ground_truth(s.ground_truth_path)
    raw = out.parent / (out.name + "_raw")
    (raw / "depth").mkdir(parents=True)
    lines = []
    for i in range(len(s)):
        cv2.imwrite(str(raw / "depth" / f"{i:05d}.png"), s.read(i).depth)
        cols = []
        for name in LAYOUTS["msra"].keypoints:
            x, y, z = gt.keypoints[i, KEYPOINT_NAMES.index(name)]
            cols += [f"{k.fx * x / z + k.cx:.4f}", f"{k.fy * y / z + k.cy:.4f}", f"{z * 1000:.3f}"]
        lines.append(" ".join(cols))
    (raw / "joints.txt").write_text("\n".join(lines) + "\n")
    assert main(["-q", "import", "uvd", str(raw / "depth"), str(raw / "joints.txt"), str(out), "--layout", "msra",
                 "--intrinsics", f"{k.fx},{k.fy},{k.cx},{k.cy}"]) == 0


def test_depth_only_session_end_to_end_through_the_cli(wave, tmp_path, capsys):
    """A depth-only session: info, segment (its sheet showing the network's view), track, evaluate (bounded
    error), render-overlay and report all work."""
    session = tmp_path / "depth_only"
    _depth_only_copy(wave, session)
    check_format("session", session)
    assert json.loads((session / "session.json").read_text())["streams"] == ["depth"]
    capsys.readouterr()
    assert main(["info", str(session), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["streams"] == ["depth"] and info["frame_count"] == 6
    assert main(["-q", "segment", str(session), "-o", str(tmp_path / "obs")]) == 0
    sheet = cv2.imread(str(tmp_path / "obs" / "contact_sheet.png"))
    assert sheet[20:170, 480:720].any()  # its third column: the network's view of the shaded depth, not black skin
    assert len(list((tmp_path / "obs" / "mask").glob("*.png"))) == 6
    poses = tmp_path / "poses.h5"
    assert main(["-q", "track", str(session), "-o", str(poses), "--workers", "1"]) == 0
    check_format("poses", poses)
    capsys.readouterr()
    assert main(["evaluate", str(poses), str(session), "--json"]) == 0
    ev = json.loads(capsys.readouterr().out)
    assert ev["mean_mm"] < 25.0, ev["mean_mm"]
    assert main(["-q", "render-overlay", str(session), str(poses), "-o", str(tmp_path / "o.mp4")]) == 0
    assert (tmp_path / "o.mp4").stat().st_size > 1000
    assert main(["-q", "report", str(poses), "--session", str(session), "-o", str(tmp_path / "r.html")]) == 0
    assert (tmp_path / "r.html").stat().st_size > 1000


def test_colour_only_commands_say_so_on_a_depth_only_session(tmp_path, capsys):
    """Asking a depth-only session for colour is one line naming the session."""
    out = tmp_path / "d"
    with SessionWriter(out, 32, 24, K, streams=("depth",)) as w:
        w.write(None, np.full((24, 32), 500, np.uint16))
    s = Session(out)
    assert s.read(0).rgb is None
    capsys.readouterr()
    assert main(["-q", "segment", str(out), "-o", str(tmp_path / "o"), "--isolation", "skin"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("handtrack: error: ") and "\n" not in err and "colour" in err and str(out) in err
    (tmp_path / "skin.toml").write_text('[segment]\nisolation = "skin"\n')
    assert main(["-q", "track", str(out), "-o", str(tmp_path / "p.h5"), "--config", str(tmp_path / "skin.toml")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("handtrack: error: ") and "\n" not in err and "needs colour" in err


def test_a_session_without_colour_or_landmarks_has_its_own_forearm_cut(wave, tmp_path):
    """Without colour and without landmarks the tracker cuts the forearm at ``tracking.forearm_cut_depth_only_m``;
    with colour, or without it but with the depth picture's landmarks, at ``forearm_cut_m`` (moved towards
    ``forearm_cut_fist_m`` by the frame-0 pose's curl): the S_O the swarm fitted on frame 1 is the candidate
    cut at the frame-0 wrist by that margin."""
    from handtrack_cli.pose import finger_curl
    from handtrack_cli.track import Tracker
    from handtrack_cli.track.policies import cut_forearm, forearm_margin

    session = tmp_path / "depth_only"
    _depth_only_copy(wave, session)
    margins = {"tracking.workers": 1, "tracking.forearm_cut_m": -0.03, "tracking.forearm_cut_depth_only_m": 0.02,
               "tracking.forearm_cut_fist_m": 0.04}
    without = Config().override({**margins, "landmarks.enabled": False})
    runs = [(session, without, False), (wave, without, True)]
    if not missing_models():
        runs.append((session, Config().override(margins), True))  # the depth picture's landmarks: the colour cut
    for path, cfg, curl_rule in runs:
        s = Session(path)
        with Tracker(cfg, s.size, s.intrinsics) as tracker:
            first = tracker.track(s.read(0))
            margin = forearm_margin(float(finger_curl(first.pose)), -0.03, 0.04) if curl_rule else 0.02
            assert margin < 0.0 or not curl_rule  # the wave's open hand: inside the palm
            prev_centre = tracker.hand_centre(first.keypoints.astype(np.float64))
            tracker.track(s.read(1))
            fitted = tracker.last_observation
            seen = tracker.segmenter.observe(s.read(1), s.intrinsics, prev_centre)
        expected = cut_forearm(seen, first.keypoints.astype(np.float64), s.intrinsics, margin)
        assert np.array_equal(fitted.mask, expected.mask), path
