"""handtrack synth: exact math of the motion and noise models, and real sessions rendered with OpenGL."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from conftest import check_format

from handtrack_cli import rotations, synth
from handtrack_cli.camera import Intrinsics
from handtrack_cli.cli import cli, main
from handtrack_cli.io import PoseRow, PosesWriter, Session, read_ground_truth
from handtrack_cli.model import HandModel
from handtrack_cli.observe import SkinModel, rgb_to_uv

TIPS = [4, 8, 12, 16, 20]
DIPS = [3, 7, 11, 15, 19]
JOINTS = [j for j in range(21) if j not in TIPS]
SMALL = (320, 240)


@pytest.fixture(scope="module")
def model():
    return HandModel.load()


@pytest.fixture(scope="module")
def start(model):
    return synth.open_pose(model, 0.6, synth.intrinsics_for_size(640, 480), 640, 480)


# -- minimum jerk and quaternions: exact values ---------------------------------------------------------------

def test_minimum_jerk_exact_values():
    s = np.array([-1.0, 0.0, 0.25, 0.5, 0.75, 1.0, 2.0])
    # 10 s^3 - 15 s^4 + 6 s^5 at 1/4: 10/64 - 15/256 + 6/1024 = 106/1024
    want = np.array([0.0, 0.0, 106 / 1024, 0.5, 1 - 106 / 1024, 1.0, 1.0])
    np.testing.assert_allclose(synth.minimum_jerk(s), want, rtol=0, atol=1e-15)


def test_minimum_jerk_starts_and_stops_at_rest():
    h = 1e-4
    for s0 in (0.0, 1.0 - 2 * h):
        x = synth.minimum_jerk(np.array([s0, s0 + h, s0 + 2 * h]))
        assert abs(x[1] - x[0]) / h < 1e-6  # velocity 30 s^2 (1-s)^2 ~ 0
    peak = (synth.minimum_jerk(0.5 + h) - synth.minimum_jerk(0.5 - h)) / (2 * h)
    assert peak == pytest.approx(1.875, abs=1e-6)  # 30 / 16


def test_quaternion_helpers_exact():
    qz90 = rotations.quat_from_axis_angle([0, 0, 1], math.pi / 2)
    np.testing.assert_allclose(qz90, [0, 0, math.sqrt(0.5), math.sqrt(0.5)], atol=1e-15)
    np.testing.assert_allclose(rotations.quaternion_to_matrix(qz90) @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    half = rotations.quat_slerp(np.array([0, 0, 0, 1.0]), qz90, 0.5)
    np.testing.assert_allclose(half, [0, 0, math.sin(math.pi / 8), math.cos(math.pi / 8)], atol=1e-15)
    # the shorter arc: -q is the same rotation
    np.testing.assert_allclose(rotations.quat_slerp(np.array([0, 0, 0, 1.0]), -qz90, 0.5), half, atol=1e-15)
    np.testing.assert_allclose(rotations.quat_multiply(qz90, qz90), [0, 0, 1, 0], atol=1e-15)


def test_rotate_poses_about_a_pivot():
    pose = np.zeros(23)
    pose[3], pose[4:7] = 1.0, (0.1, 0.0, 0.5)
    out = synth.rotate_poses_about(pose, np.array([0.0, 0.0, 0.5]), rotations.quat_from_axis_angle([0, 0, 1], math.pi))
    np.testing.assert_allclose(out[4:7], [-0.1, 0.0, 0.5], atol=1e-15)
    np.testing.assert_allclose(np.abs(out[:4]), [0, 0, 1, 0], atol=1e-15)


def test_interpolate_poses_follows_minimum_jerk_and_holds_outside():
    a, b = np.zeros(23), np.zeros(23)
    a[3] = b[3] = 1.0
    b[4:7] = (0.1, -0.2, 0.4)
    b[12] = 1.0
    out = synth.interpolate_poses(np.array([1.0, 3.0]), np.stack([a, b]), np.array([0.0, 1.0, 1.5, 2.0, 3.0, 9.0]))
    frac = np.array([0.0, 0.0, 106 / 1024, 0.5, 1.0, 1.0])
    np.testing.assert_allclose(out[:, 12], frac, atol=1e-15)
    np.testing.assert_allclose(out[:, 4:7], frac[:, None] * b[4:7], atol=1e-15)
    with pytest.raises(ValueError):
        synth.interpolate_poses(np.array([0.0, 0.0]), np.stack([a, b]), np.array([0.0]))


# -- motions ---------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("motion", synth.MOTIONS)
def test_motion_is_plausible(model, start, motion):
    fps = 30.0
    poses = synth.motion_poses(motion, 240, fps, start, model, np.random.default_rng(7))
    assert poses.shape == (240, 23)
    np.testing.assert_array_equal(poses[0], start)  # every sequence starts in the open palm
    np.testing.assert_allclose(np.linalg.norm(poses[:, :4], axis=1), 1.0, atol=1e-12)
    assert np.all(poses[:, 7:] >= model.lower[7:] - 1e-12) and np.all(poses[:, 7:] <= model.upper[7:] + 1e-12)
    kp = model.forward(poses).keypoints
    assert 0.4 <= kp[..., 2].min() and kp[..., 2].max() <= 0.8  # the hand 0.4-0.8 m from the camera
    # speeds of real hands (thesis 5.1.2: at most 5 m/s and 400 deg/s)
    joint_speed = np.degrees(np.abs(np.diff(poses[:, 7:], axis=0))).max() * fps
    dot = np.clip(np.abs(np.sum(poses[1:, :4] * poses[:-1, :4], axis=1)), 0, 1)
    turn_speed = np.degrees(2 * np.arccos(dot)).max() * fps
    tip_speed = np.linalg.norm(np.diff(kp, axis=0), axis=2).max() * fps
    assert joint_speed < 400 and turn_speed < 400 and tip_speed < 2.0
    # smooth: no jump in velocity between frames (minimum jerk keeps the acceleration bounded)
    accel = np.abs(np.diff(kp, n=2, axis=0)).max() * fps * fps
    assert accel < 40.0  # m/s^2
    if motion == "static":
        assert np.all(poses == start)
    else:
        assert np.abs(poses - start).max() > 0.05


def test_motion_is_a_function_of_time_not_frame_rate(model, start):
    at30 = synth.motion_poses("count", 60, 30.0, start, model, np.random.default_rng(0))
    at60 = synth.motion_poses("count", 119, 60.0, start, model, np.random.default_rng(0))
    np.testing.assert_allclose(at60[::2], at30, atol=1e-12)


def test_random_motion_depends_on_the_seed_only(model, start):
    a = synth.motion_poses("random", 90, 30.0, start, model, np.random.default_rng(1))
    b = synth.motion_poses("random", 90, 30.0, start, model, np.random.default_rng(1))
    c = synth.motion_poses("random", 90, 30.0, start, model, np.random.default_rng(2))
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 0.01


def test_start_pose_is_centred_open_palm(model, start):
    k = synth.intrinsics_for_size(640, 480)
    kp = model.forward(start).keypoints[0]
    np.testing.assert_allclose(k.project(kp.mean(axis=0)), [319.5, 239.5], atol=1e-9)
    assert kp.mean(axis=0)[2] == pytest.approx(0.6)
    np.testing.assert_array_equal(start[:4], [0, 0, 0, 1])
    assert kp[4, 0] > kp[20, 0]  # right hand, palm to the camera: thumb on +x
    assert kp[12, 1] < kp[0, 1]  # fingers up


def test_key_poses_reach_their_targets(model, start):
    pinch = synth.pinch_pose(model, start)
    kp = model.forward(pinch).keypoints[0]
    assert np.linalg.norm(kp[4] - kp[8]) < 0.015  # thumb tip on index tip
    fist = synth.fist_pose(start, model)
    kpf = model.forward(fist).keypoints[0]
    kpo = model.forward(start).keypoints[0]
    palm = kpo[[0, 5, 9, 13, 17]].mean(axis=0)
    # the fingertips fold in towards the palm
    assert np.all(np.linalg.norm(kpf[TIPS[1:]] - palm, axis=1) < 0.6 * np.linalg.norm(kpo[TIPS[1:]] - palm, axis=1))
    two = synth.fist_pose(start, model, extended=range(2))
    np.testing.assert_array_equal(two[11:17], start[11:17])  # index and middle as in the open hand
    np.testing.assert_array_equal(two[17:23], fist[17:23])  # ring and little as in the fist
    times, keys = synth.motion_keys("rotate", 3.0, start, model, np.random.default_rng(0))
    normals = rotations.quaternion_to_matrix(keys[:, :4])[:, :, 2]
    assert np.abs(normals[:, 2]).min() == pytest.approx(math.cos(math.radians(85)), abs=1e-9)  # edge-on
    with pytest.raises(Exception, match="unknown motion"):
        synth.motion_keys("moonwalk", 1.0, start, model, np.random.default_rng(0))


# -- Kinect depth: exact values --------------------------------------------------------------------------------

def test_axial_sigma_grows_with_z_squared():
    np.testing.assert_allclose(synth.axial_sigma_m(np.array([0.4, 1.4, 2.4])),
                               [0.0012, 0.0012 + 0.0019, 0.0012 + 0.0019 * 4], rtol=0, atol=1e-15)


def test_disparity_quantisation_exact():
    fb = 577.3 * 0.075  # 43.2975 px m
    # z = 0.6 m: disparity 72.1625 px -> 577.3 eighths -> 577 -> 72.125 px
    z = synth.quantise_disparity(np.array([0.6, 0.0]), 577.3)
    assert z[0] == pytest.approx(fb / 72.125, abs=1e-12)
    assert z[1] == 0.0
    step = synth.quantise_disparity(np.array([2.5]), 577.3)[0]
    assert abs(step - 2.5) <= 2.5 ** 2 / (8 * fb) / 2 + 1e-12  # within half a step of z^2 / (8 f b)


def test_projector_shadow_falls_left_of_a_near_object():
    # wall at 2 m, a bar at 0.5 m in columns 40..59; fx = 100 px, baseline 7.5 cm:
    # wall: u_p = u - 3.75; bar: u_p = u - 15 >= 25; wall pixel u shadowed iff 25 < u - 3.75 - 0.25 -> u = 30..39
    z = np.full((4, 100), 2.0)
    z[:, 40:60] = 0.5
    shadow = synth.projector_shadow(z, fx=100.0, baseline_m=0.075)
    want = np.zeros(100, bool)
    want[30:40] = True
    for row in shadow:
        np.testing.assert_array_equal(row, want)
    z[:, 70:] = 0.0  # background casts no shadow and is never shadowed
    assert not synth.projector_shadow(z, 100.0)[:, 60:].any()


def test_depth_edges_and_slope():
    z = np.full((5, 8), 1.0)
    z[:, 4:] = 1.1
    edges = synth.depth_edges(z, 0.03)
    np.testing.assert_array_equal(edges[2], [0, 0, 0, 1, 1, 0, 0, 0])
    ramp = 1.0 + 0.01 * np.arange(8)[None, :].repeat(5, 0)  # 1 cm per pixel
    slope = synth.surface_slope_deg(ramp, fx=100.0, fy=100.0)
    np.testing.assert_allclose(slope[2, 3], math.degrees(math.atan(0.01 * 100.0 / ramp[2, 3])), atol=1e-9)
    assert np.all(synth.surface_slope_deg(np.full((4, 4), 0.7), 500.0, 500.0) == 0)


def test_kinect_depth_statistics_on_a_wall():
    k = Intrinsics(577.3, 579.4, 159.5, 119.5)
    z = np.full((240, 320), 1.0)
    d = synth.kinect_depth(z, k, np.random.default_rng(0))
    assert d.dtype == np.uint16
    valid = d > 0
    missing = 1 - valid.mean()
    assert 0.001 < missing < 0.01  # scattered holes only
    err = d[valid].astype(float) - 1000.0
    sigma = synth.axial_sigma_m(1.0) * 1000  # 1.884 mm
    assert abs(err.mean()) < 0.2
    step = 1.0 / (8 * 577.3 * 0.075) * 1000  # 2.9 mm disparity step at 1 m
    assert sigma < err.std() < math.sqrt(sigma ** 2 + step ** 2 / 12 + 1 / 12) + 0.3
    z = np.repeat(np.array([[0.3, 0.3, 5.0, 5.0, 0.0, 0.0, 1.0, 1.0]]), 3, axis=0)
    out = synth.kinect_depth(z, Intrinsics(100, 100, 3.5, 1), np.random.default_rng(0),
                             synth.KinectNoise(hole_rate=0.0, edge_dropout=0.0))
    assert list(out[1, :6]) == [0] * 6 and out[1, 7] > 0  # outside 0.4..4 m: no measurement


def test_exact_depth_rounds_to_mm():
    np.testing.assert_array_equal(synth.exact_depth(np.array([[0.0, 0.6004, 0.6006, 2.5]])), [[0, 600, 601, 2500]])


def test_scene_colours_skin_and_non_skin():
    skin = SkinModel.load()

    def radius(rgb, k):
        u, v = rgb_to_uv((np.array(rgb, float) * k).astype(np.uint8)[None])
        return float(skin.radius(np.stack([u, v], -1).astype(float))[0])

    layout = synth.SceneLayout()
    for k in (1.0, 0.6, 0.35):  # shading by the light
        for rgb in (layout.hand_rgb, layout.face_rgb):
            assert radius(rgb, k) < skin.weak_radius
        for rgb in (layout.wall_rgb, layout.torso_rgb, layout.hair_rgb, layout.sleeve_rgb):
            assert radius(rgb, k) > 2.3


# -- real sessions ---------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def wave(tmp_path_factory):
    """8 frames of waving at 10 fps, 320x240, exact and Kinect depth (same motion)."""
    root = tmp_path_factory.mktemp("synth")
    out = {}
    for noise in ("none", "kinect"):
        path = root / f"wave-{noise}"
        r = main(["-q", "synth", str(path), "--motion", "wave", "--frames", "8", "--seed", "3", "--fps", "10",
                  "--size", "320x240", "--noise", noise])
        assert r == 0
        out[noise] = path
    return out


def test_session_passes_the_contract_and_info(wave):
    for path in wave.values():
        check_format("session", path)
        check_format("truth", path / "ground_truth.h5")
        r = CliRunner().invoke(cli, ["info", str(path), "--json"])
        assert r.exit_code == 0, r.output
        info = json.loads(r.output)
        assert info["frame_count"] == 8 and info["has_ground_truth"] and info["device"] == "synthetic"
        assert (info["width"], info["height"]) == SMALL and info["bad_frames"] == []


def test_ground_truth_is_the_models_keypoints(wave, model):
    gt = read_ground_truth(wave["none"] / "ground_truth.h5")
    np.testing.assert_array_equal(gt.frame_index, np.arange(8))
    np.testing.assert_allclose(gt.keypoints, model.forward(gt.poses).keypoints, atol=2e-6)  # float32 storage
    assert "motion=wave" in gt.source and "seed=3" in gt.source
    same = read_ground_truth(wave["kinect"] / "ground_truth.h5")
    np.testing.assert_array_equal(same.keypoints, gt.keypoints)  # the noise does not move the hand


def test_keypoints_project_onto_the_rendered_hand(wave):
    """Depth at each projected visible keypoint equals its z within the surface offset and the noise.

    Fingertips are the most distal points of the tip spheres, on the silhouette; the pixel
    of the point 4 mm back along the finger lies on the tip sphere, whose surface there is
    at most its radius (< 10 mm) in front of the tip. Joint centres lie at most a joint
    radius (< 20 mm) behind the surface.
    """
    for noise, slack_mm in (("none", 1.0), ("kinect", 5.0)):
        s = Session(wave[noise])
        gt = read_ground_truth(wave[noise] / "ground_truth.h5")
        hits = total = 0
        for i in range(len(s)):
            depth = s.read(i).depth.astype(np.float64)
            kp = gt.keypoints[i].astype(np.float64)
            axis = kp[TIPS] - kp[DIPS]
            inside = kp[TIPS] - 0.004 * axis / np.linalg.norm(axis, axis=1, keepdims=True)
            for points, z_mm, most in ((inside, kp[TIPS, 2] * 1000, 10.0), (kp[JOINTS], kp[JOINTS, 2] * 1000, 20.0)):
                uv = np.rint(s.intrinsics.project(points)).astype(int)
                d = depth[uv[:, 1], uv[:, 0]]
                ok = d > 0
                total += len(d)
                hits += ok.sum()
                offset = z_mm[ok] - d[ok]
                assert np.all(offset > -slack_mm) and np.all(offset < most + slack_mm), (noise, i, offset)
        assert hits == total if noise == "none" else hits >= 0.85 * total


def test_scene_hand_face_background(wave):
    s = Session(wave["none"])
    f = s.read(0)
    classes = SkinModel.load().classify(f.rgb)
    z = f.depth.astype(np.float64) / 1000
    skin = classes > 0
    hand = skin & (z > 0.4) & (z < 0.8)
    face = skin & (z > 0.9) & (z < 1.3)
    assert face.sum() > 200 and hand.sum() > 2 * face.sum()  # the face is smaller in the image than the hand
    assert np.median(z[face]) > 1.1  # and farther
    assert (skin & (z > 1.3)).sum() < 0.002 * z.size  # torso and wall are not skin
    gt = read_ground_truth(wave["none"] / "ground_truth.h5")
    palm_uv = np.rint(s.intrinsics.project(gt.keypoints[0, [0, 5, 9, 13, 17]])).astype(int)
    assert hand[palm_uv[:, 1], palm_uv[:, 0]].all()  # the palm keypoints are on skin pixels
    assert np.nonzero(face)[1].mean() > palm_uv[:, 0].mean()  # the body stands on the thumb side


def test_kinect_session_has_shadows_noise_and_holes(wave):
    exact = Session(wave["none"]).read(0).depth.astype(np.float64)
    noisy = Session(wave["kinect"]).read(0).depth.astype(np.float64)
    both = (exact > 0) & (noisy > 0)
    assert 0.0 < np.abs(noisy[both] - exact[both]).mean() < 20.0
    missing = (noisy == 0) & (exact > 0)
    assert 0.02 < missing.mean() < 0.3
    # the projector shadow: wall pixels just left of the hand are missing, right of it they are not
    hand = (exact > 0) & (exact < 800)
    row = int(np.median(np.nonzero(hand)[0]))
    cols = np.nonzero(hand[row])[0]
    left = cols.min()
    assert (noisy[row, left - 12:left - 2] == 0).mean() > 0.8
    assert exact[row, left - 12:left - 2].min() > 1000  # (that is background, farther than the hand)
    rgb0, rgb1 = Session(wave["none"]).read(0).rgb, Session(wave["kinect"]).read(0).rgb
    diff = rgb1.astype(int) - rgb0.astype(int)
    assert 1.0 < diff.std() < 3.0


@pytest.mark.parametrize("shift_mm, error_mm", [((0, 0, 0), 0.0), ((3, 0, 4), 5.0)])
def test_evaluate_against_the_synthetic_ground_truth(wave, tmp_path, shift_mm, error_mm):
    """The ground truth as a tracking result scores 0 mm; shifted by (3, 0, 4) mm it scores exactly 5 mm."""
    gt = read_ground_truth(wave["none"] / "ground_truth.h5")
    poses_h5 = tmp_path / "poses.h5"
    attrs = {"config": "{}", "skin_model": "{}", "hand_model": "default", "session": str(wave["none"])}
    shifted = gt.keypoints + np.array(shift_mm) / 1000.0
    with PosesWriter(poses_h5, ("total",), attrs) as w:
        for i in range(len(gt.frame_index)):
            w.append(PoseRow(int(gt.frame_index[i]), gt.poses[i].astype(np.float32), shifted[i].astype(np.float32),
                             0.0, np.zeros(3, np.float32), 0, {"total": 0.1}))
    r = CliRunner().invoke(cli, ["evaluate", str(poses_h5), str(wave["none"]), "--json"])
    assert r.exit_code == 0, r.output
    ev = json.loads(r.output)
    assert ev["evaluated"] == 8
    assert ev["mean_mm"] == pytest.approx(error_mm, abs=1e-3)  # float32 keypoints
    assert ev["fingertip_median_mm"] == pytest.approx(error_mm, abs=1e-3)


def test_left_hand_mirrors_the_scene(tmp_path, model):
    out = tmp_path / "left"
    assert main(["-q", "synth", str(out), "--motion", "static", "--frames", "1", "--left", "--size", "160x120",
                 "--noise", "none", "--hand-scale", "0.9"]) == 0
    gt = read_ground_truth(out / "ground_truth.h5")
    kp = gt.keypoints[0]
    assert kp[4, 0] < kp[20, 0]  # a left hand, palm to the camera: thumb on -x
    left = HandModel.load(hand_scale=0.9, handedness="left")
    np.testing.assert_allclose(kp, left.forward(gt.poses[0]).keypoints[0], atol=2e-6)
    f = Session(out).read(0)
    face = (SkinModel.load().classify(f.rgb) > 0) & (f.depth > 900)
    assert np.nonzero(face)[1].mean() < 80  # the person stands on the thumb side, now the image's left


def test_same_seed_same_files(tmp_path):
    paths = [tmp_path / "a", tmp_path / "b"]
    for p in paths:
        assert main(["-q", "synth", str(p), "--motion", "random", "--frames", "2", "--seed", "5",
                     "--size", "160x120"]) == 0
    for i in range(2):
        fa, fb = Session(paths[0]).read(i), Session(paths[1]).read(i)
        np.testing.assert_array_equal(fa.depth, fb.depth)
        np.testing.assert_array_equal(fa.rgb, fb.rgb)


def test_bad_arguments_are_one_line_errors(tmp_path, capsys):
    out = tmp_path / "s"
    assert main(["-q", "synth", str(out), "--motion", "static", "--frames", "1", "--size", "160x120"]) == 0
    capsys.readouterr()
    assert main(["synth", str(out), "--motion", "static", "--frames", "1", "--size", "160x120"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(out) in err and "already holds a session" in err
    for args in (["--motion", "moonwalk", "--frames", "1"], ["--motion", "wave", "--frames", "0"],
                 ["--motion", "wave", "--frames", "2", "--hand-scale", "3"],
                 ["--motion", "wave", "--frames", "2", "--size", "12x5"],
                 ["--motion", "wave", "--frames", "2", "--distance", "2"]):
        assert main(["synth", str(tmp_path / "t"), *args]) == 2, args
        assert "Traceback" not in capsys.readouterr().err
    with pytest.raises(Exception, match="hand scale"):
        synth.synthesize(tmp_path / "u", "wave", 1, 0, hand_scale=5.0)


def test_overwrite_replaces_a_longer_session(tmp_path):
    out = tmp_path / "s"
    assert main(["-q", "synth", str(out), "--motion", "fist", "--frames", "3", "--size", "160x120"]) == 0
    assert main(["-q", "synth", str(out), "--motion", "wave", "--frames", "2", "--size", "160x120",
                 "--overwrite"]) == 0
    s = Session(out)
    assert len(s) == 2 and len(read_ground_truth(out / "ground_truth.h5").frame_index) == 2
    check_format("session", out)


def test_interrupted_run_keeps_frames_and_ground_truth(tmp_path):
    out = tmp_path / "s"

    def stop_after_two(it, total):
        for i in it:
            if i == 2:
                raise KeyboardInterrupt
            yield i

    with pytest.raises(KeyboardInterrupt):
        synth.synthesize(out, "fist", 5, 0, size=(160, 120), progress=stop_after_two)
    assert len(Session(out)) == 2
    assert len(read_ground_truth(out / "ground_truth.h5").frame_index) == 2
    check_format("session", out)


def test_intrinsics_keep_the_kinect_field_of_view():
    k = synth.intrinsics_for_size(320, 240)
    assert (k.fx, k.fy, k.cx, k.cy) == pytest.approx((577.3 / 2, 579.4 / 2, 159.5, 119.5))
    assert synth.intrinsics_for_size(640, 480) == Intrinsics(577.3, 579.4, 319.5, 239.5)


def test_example_script_exists_and_uses_synth():
    script = Path(__file__).resolve().parents[1] / "examples" / "make_example.sh"
    text = script.read_text()
    assert '"$1" synth' in text or '"$HT" synth' in text
