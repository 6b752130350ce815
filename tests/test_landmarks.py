"""The landmark stage (issue 16): model files, the real network on rendered hands, lifting, IK."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from handtrack_cli.landmarks import (
    HAND_LANDMARK,
    KEYPOINT_WEIGHTS,
    HandCrop,
    LandmarkNetwork,
    ModelFileError,
    crop_from_mask,
    fetch_models,
    fit_pose,
    landmark_energy,
    lift_landmarks,
    missing_models,
    model_path,
    rigid_start,
)

pytestmark = pytest.mark.xdist_group("landmarks")


def _have_model() -> bool:
    return not missing_models()


needs_model = pytest.mark.skipif(not _have_model(), reason="landmark model not fetched (make setup)")


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """One noise-free synthetic 640x480 frame of an open right hand and one of a left hand."""
    from handtrack_cli.io import Session, read_ground_truth
    from handtrack_cli.synth import synthesize

    out = {}
    for hand in ("right", "left"):
        path = tmp_path_factory.mktemp(hand) / "s"
        synthesize(path, "static", 1, seed=1, handedness=hand, noise="none")
        s = Session(path)
        out[hand] = (s, s.read(0), read_ground_truth(s.ground_truth_path).keypoints[0])
    return out


def _detect(net, session, frame):
    from handtrack_cli.observe import Segmenter, SkinModel

    obs = Segmenter(SkinModel.load()).observe(frame, session.intrinsics)
    return net.detect_refined(frame.rgb, crop_from_mask(obs.mask))


@needs_model
def test_network_finds_landmarks_near_projected_truth(rendered):
    """The real network on a rendered right hand gives 21 landmarks whose median distance to the
    projected ground truth is a few pixels (under 5 % of the hand's 190-pixel length)."""
    s, frame, truth = rendered["right"]
    lm = _detect(LandmarkNetwork(), s, frame)
    assert lm.uv.shape == (1, 21, 2) and lm.presence[0] > 0.5
    err = np.linalg.norm(lm.uv[0] - s.intrinsics.project(truth), axis=1)
    assert np.median(err) < 9.0, err.round(1)
    assert err[[5, 6, 9, 10, 13, 14, 17, 18]].max() < 15.0, err.round(1)  # MCPs and PIPs of the fingers
    assert lm.world_m.shape == (1, 21, 3) and 0.12 < np.linalg.norm(lm.world_m[0, 12] - lm.world_m[0, 0]) < 0.25


@needs_model
def test_handedness_score_tells_left_from_right(rendered):
    """The handedness output is above 0.5 for the rendered right hand and below it for the left one."""
    net = LandmarkNetwork()
    assert _detect(net, *rendered["right"][:2]).right[0] > 0.5
    assert _detect(net, *rendered["left"][:2]).right[0] < 0.5


@needs_model
@pytest.mark.parametrize("hand", ["right", "left"])
def test_network_finds_landmarks_on_the_depth_alone(rendered, hand):
    """Without colour the stage shows the network the shaded depth: 21 landmarks near the projected truth
    (median under 14 px, the fingers' MCPs and PIPs under 16 px), marked as read off the depth."""
    from handtrack_cli.config import Config
    from handtrack_cli.io import Frame
    from handtrack_cli.landmarks import LandmarkStage
    from handtrack_cli.observe import Segmenter, SkinModel

    s, frame, truth = rendered[hand]
    obs = Segmenter(SkinModel.load()).observe(Frame(0, None, frame.depth), s.intrinsics)
    flm = LandmarkStage(Config().landmarks, s.intrinsics).observe(None, frame.depth, obs.mask, 0.19)
    assert flm is not None and flm.found and flm.from_depth and flm.liftable
    err = np.linalg.norm(flm.uv - s.intrinsics.project(truth), axis=1)
    assert np.median(err) < 14.0 and err[[5, 6, 9, 10, 13, 14, 17, 18]].max() < 16.0, err.round(1)


@needs_model
def test_depth_off_shows_no_landmarks_without_colour(rendered):
    """With landmarks.depth_picture off a frame without colour gets no landmarks and no picture."""
    from handtrack_cli.config import Config
    from handtrack_cli.landmarks import LandmarkStage, network_picture

    s, frame, _ = rendered["right"]
    cfg = Config().override({"landmarks.depth_picture": False}).landmarks
    assert LandmarkStage(cfg, s.intrinsics).observe(None, frame.depth, frame.depth > 0, 0.19) is None
    assert network_picture(cfg, s.intrinsics, None, frame.depth, frame.depth > 0) is None


def test_depth_picture_is_lit_where_the_surface_faces_the_camera_and_black_beyond_the_hand():
    """A plane facing the camera is the full skin tone, one turned 60 degrees away lit by the cosine of its
    normal to the line of sight; no depth, depth beyond the hand's far end + KEY_MARGIN_M and pixels outside the box are black."""
    from handtrack_cli.camera import Intrinsics
    from handtrack_cli.landmarks.depth_picture import AMBIENT, KEY_MARGIN_M, SKIN_TONE_RGB, depth_picture

    k = Intrinsics(500.0, 500.0, 49.5, 39.5)
    depth = np.full((80, 100), 600, np.uint16)
    x = (np.arange(100) - k.cx) / k.fx  # X / Z per column
    # columns 60-99: the plane Z = 0.6 + tan(60 deg) (X - X_60) (metres), turned 60 degrees from the camera
    t, x60 = np.tan(np.radians(60.0)), x[60] * 0.6
    depth[:, 60:] = np.round(1000.0 * (0.6 - t * x60) / (1.0 - t * x[60:])).astype(np.uint16)
    lit = abs(t * x[80] - 1.0) / (np.hypot(t, 1.0) * np.hypot(x[80], 1.0))  # |cos| at column 80, row ~ cy
    depth[:, :10] = 2000  # a wall far behind
    depth[30:34, 20:24] = 0  # a hole
    pic = depth_picture(depth, k, 0.65, (slice(0, 70), slice(0, 100)))
    tone = np.array(SKIN_TONE_RGB)
    assert np.abs(pic[20, 30].astype(int) - tone).max() <= 2  # facing the camera
    assert (pic[:, :10] == 0).all() and (pic[32, 22] == 0).all() and (pic[70:] == 0).all()
    tilted = pic[20, 80].astype(float) / tone
    assert np.allclose(tilted, AMBIENT + (1 - AMBIENT) * lit, atol=0.03), (tilted, lit)
    assert not (depth_picture(depth, k, 0.5 - KEY_MARGIN_M)[20, 30]).any()  # beyond the far end + margin


def test_blacked_out_keeps_the_hand_and_a_margin_only():
    """blacked_out keeps the pixels within margin x the mask's extent of the mask and blacks out the rest."""
    from handtrack_cli.landmarks.stage import blacked_out

    rgb = np.full((120, 160, 3), 200, np.uint8)
    mask = np.zeros((120, 160), bool)
    mask[40:80, 60:100] = True  # extent 39 px: margin 0.25 -> 10 px
    out = blacked_out(rgb, mask, 0.25)
    assert (out[mask] == 200).all()
    assert (out[40:80, 51] == 200).all() and (out[40:80, 49] == 0).all()  # 9 px kept, 11 px blacked out
    assert (out[:20] == 0).all() and (out[:, :40] == 0).all()


@needs_model
def test_a_skin_ball_beside_the_hand_is_not_read_as_its_thumb(tmp_path):
    """On the first frame of the robust suite's bare-forearm-face-behind (a left hand, a skin-coloured ball
    beside it) the network sees only the hand mask and puts its landmarks on the hand (median under 9 px);
    shown the whole crop it reads the ball as the thumb (median over 40 px)."""
    from handtrack_cli.bench.robust import ROBUST_SUITE, make_robust_sequence
    from handtrack_cli.config import Config
    from handtrack_cli.io import Session, read_ground_truth
    from handtrack_cli.landmarks.stage import LandmarkStage
    from handtrack_cli.observe import Segmenter

    seq = next(q for q in ROBUST_SUITE if q.name == "bare-forearm-face-behind")
    s = Session(make_robust_sequence(tmp_path, seq, frames=2))
    frame = s.read(0)
    uv = s.intrinsics.project(read_ground_truth(s.ground_truth_path).keypoints[0])
    median = {}
    for blackout in (True, False):
        cfg = Config().override({"landmarks.blackout": blackout})
        obs = Segmenter.from_config(cfg).observe(frame, s.intrinsics)
        flm = LandmarkStage(cfg.landmarks, s.intrinsics).observe(frame.rgb, frame.depth, obs.mask, 0.19)
        assert flm is not None and flm.found
        median[blackout] = float(np.median(np.linalg.norm(flm.uv - uv, axis=1)))
    assert median[True] < 9.0 and median[False] > 40.0, median


def test_crop_maps_crop_pixels_onto_the_image():
    """A rotated crop's affine map sends the crop's centre to its centre and its up direction onto the
    image direction (sin a, -cos a), scaled by side / 224."""
    crop = HandCrop((300.0, 200.0), 112.0, np.pi / 2)
    m = crop.crop_to_image()
    centre = m @ np.array([111.5, 111.5, 1.0])
    up = m @ np.array([111.5, 11.5, 1.0]) - centre  # 100 crop pixels up
    np.testing.assert_allclose(centre, (300.0, 200.0), atol=1e-9)
    np.testing.assert_allclose(up, (50.0, 0.0), atol=1e-9)


def test_lifting_puts_joint_centres_behind_the_surface(rendered):
    """Projected true keypoints lifted by the exact depth land within 10 mm (mean) of the true joints."""
    s, frame, truth = rendered["right"]
    uv = s.intrinsics.project(truth)
    points, measured = lift_landmarks(uv, None, frame.depth, s.intrinsics)
    err = np.linalg.norm(points - truth, axis=1)
    assert measured.sum() >= 19
    assert err.mean() < 0.010, (err * 1000).round(1)


def test_ik_recovers_a_pose_from_its_exact_keypoints():
    """Levenberg-Marquardt IK started from the rigid palm alignment recovers random poses: every
    keypoint within 2 mm, and the hand's scale when it is fitted too."""
    from handtrack_cli.model import HandModel
    from handtrack_cli.pose import named_pose, project_to_pose_space
    from handtrack_cli.rotations import quat_from_axis_angle

    model = HandModel.load()
    rng = np.random.default_rng(3)
    for name in ("open-palm", "fist", "point", "pinch"):
        pose = named_pose(name)
        pose[7:] += rng.uniform(-0.2, 0.2, 16)
        pose[:4] = quat_from_axis_angle(rng.normal(size=3), rng.uniform(0.0, 2.5))
        pose = project_to_pose_space(pose, model)
        truth = model.forward(pose).keypoints[0]
        starts = np.array([rigid_start(model, truth, c * model.upper[7:])[0] for c in (0.0, 0.4, 0.8)])
        fit = fit_pose(model, truth, starts, iterations=30)
        assert fit.errors_m[fit.best].max() < 0.002, (name, fit.errors_m[fit.best].max())
        smaller = HandModel.load(hand_scale=0.9).forward(pose).keypoints[0]
        start, scale0 = rigid_start(model, smaller, None, with_scale=True)
        fit = fit_pose(model, smaller, start[None], fit_scale=True, initial_scale=scale0, iterations=30)
        assert abs(fit.scales[0] - 0.9) < 0.01 and fit.errors_m[0].max() < 0.002


def test_ik_with_the_placement_held_fits_the_joint_angles_alone():
    """With ``hold_placement`` the start's orientation and wrist stay as they are to the bit and only the
    joint angles move: from the true placement with straight fingers every keypoint comes within 2 mm."""
    from handtrack_cli.model import HandModel
    from handtrack_cli.pose import named_pose, project_to_pose_space

    model = HandModel.load()
    for name in ("fist", "point", "pinch"):
        truth_pose = project_to_pose_space(named_pose(name, (0.02, -0.01, 0.5)), model)
        truth = model.forward(truth_pose).keypoints[0]
        start = truth_pose.copy()
        start[7:] = 0.0
        fit = fit_pose(model, truth, start[None], iterations=30, hold_placement=True)
        np.testing.assert_array_equal(fit.poses[0, :7], start[:7])
        assert fit.errors_m[0].max() < 0.002, (name, fit.errors_m[0].max())


def test_landmark_energy_is_a_capped_fraction_of_the_hand_size():
    """E_lm is 0 on the landmarks, the normalised distance for small offsets and at most the cap."""
    from handtrack_cli.camera import KINECT_V1

    kp = np.tile(np.array([0.0, 0.0, 0.5]), (3, 21, 1))
    kp[:, :, 0] += np.linspace(-0.05, 0.05, 21)
    uv = KINECT_V1.project(kp[0])
    kp[1, :, 0] += 0.5 / KINECT_V1.fx  # one pixel at 0.5 m
    kp[2, :, 0] += 1.0
    e = landmark_energy(kp, KINECT_V1, uv, KEYPOINT_WEIGHTS, hand_size_px=100.0, cap=0.3)
    assert e[0] == pytest.approx(0.0, abs=1e-12)
    assert e[1] == pytest.approx(0.01, rel=1e-6)
    assert e[2] == pytest.approx(0.3)


def test_missing_or_corrupt_model_is_a_one_line_error(tmp_path):
    """A missing model file and one with the wrong bytes each give one line naming the file and saying
    how to get it; `handtrack landmarks check` exits 2 with that line."""
    with pytest.raises(ModelFileError) as missing:
        LandmarkNetwork(model_dir=tmp_path)
    assert "missing" in str(missing.value) and "make setup" in str(missing.value)
    assert str(tmp_path / HAND_LANDMARK.name) in str(missing.value) and "\n" not in str(missing.value)
    (tmp_path / HAND_LANDMARK.name).write_bytes(b"not a model")
    with pytest.raises(ModelFileError) as corrupt:
        model_path(HAND_LANDMARK, tmp_path)
    assert "corrupt" in str(corrupt.value) and "\n" not in str(corrupt.value)
    r = subprocess.run([sys.executable, "-m", "handtrack_cli.cli", "landmarks", "check", "--dir", str(tmp_path)],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "missing or corrupt" in r.stderr and len(r.stderr.strip().splitlines()) == 1


@needs_model
def test_fetch_does_nothing_when_the_files_are_there():
    """fetch_models returns the checked paths without downloading when every file passes its checksum."""
    paths = fetch_models()
    assert [p.name for p in paths] == ["hand_landmark_full.tflite"]


@needs_model
def test_the_baseline_is_a_method_of_the_robust_suite(rendered):
    """Loading the robust suite's plugins registers `landmarks`, the landmark-only baseline, which lifts
    the real network's landmarks of a rendered hand to within a few centimetres of the true joints."""
    from handtrack_cli.bench import robust
    from handtrack_cli.config import Config

    robust.load_plugins()
    assert "landmarks" in robust.METHODS
    s, _, truth = rendered["right"]
    out = robust.METHODS["landmarks"].run(s.path, Config(), {})
    assert out.keypoints.shape == (1, 21, 3) and out.status.tolist() == [0]
    assert np.linalg.norm(out.keypoints[0] - truth, axis=1).mean() < 0.03
