"""The robust accuracy suite: random hands, random scenes, true hand masks, reproducibility, the bench command."""

from __future__ import annotations

import dataclasses
import json

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from conftest import CHECK_FORMATS, check_format

from handtrack_cli import bench as robust_suite
from handtrack_cli.cli import cli
from handtrack_cli.observe import SkinModel
from handtrack_cli.pose import named_pose
from handtrack_cli.render import ShadedRenderer
from handtrack_cli.rotations import quaternion_to_matrix
from handtrack_cli.synth import (
    CASTS,
    DISTRACTORS,
    FACE_PLACES,
    FOREARMS,
    SCENE_LIGHT,
    SKIN_TONES,
    START_POSES,
    RandomHand,
    SceneSpec,
    draw_scene,
    intrinsics_for_size,
    light_gain,
    open_pose,
    read_true_mask,
    sensor_colour,
    start_pose,
    synthesize,
    tone_table,
    uv_of,
)
from handtrack_cli.synth.random_scene import mahalanobis_radius
from handtrack_cli.synth.scene import _unit_rgb


def _pose_at(distance_m: float) -> np.ndarray:
    p = named_pose("open-palm", (0.0, 0.09, distance_m))
    p[:4] = (0.0, 0.0, 0.0, 1.0)
    return p


def test_two_seeds_give_different_bone_lengths():
    """Two seeds give skeletons whose bone lengths differ by more than 3 % somewhere, within the drawn ranges."""
    a, b = RandomHand(11), RandomHand(12)
    la = np.concatenate([np.array(v) for v in a.skeleton.segment_lengths().values()])
    lb = np.concatenate([np.array(v) for v in b.skeleton.segment_lengths().values()])
    assert np.max(np.abs(la / lb - 1.0)) > 0.03
    for h in (a, b):
        assert 0.8 <= h.scale <= 1.2 and 0.5 <= h.dip_per_pip <= 0.9
        assert np.all(np.abs(np.array(h.factors["lengths"]) - 1) <= 0.1 + 1e-12)
        assert np.all(np.abs(np.array(h.factors["thickness"]) - 1) <= 0.15 + 1e-12)


def test_dip_coupling_of_the_random_skeleton():
    """The random skeleton bends its DIPs by its own coupling, not the tracker's 2/3."""
    h = RandomHand(11)
    p = _pose_at(0.5)
    p[13] = np.radians(90.0)  # index PIP
    j = h.skeleton.forward(p[None]).joint_transforms[0]
    dip_rel = np.linalg.inv(j[5]) @ j[6]           # index PIP frame -> DIP frame
    angle = np.arctan2(dip_rel[2, 1], dip_rel[1, 1])
    assert angle == pytest.approx(h.dip_per_pip * np.radians(90.0), abs=1e-9)


def test_random_surface_differs_from_the_model_on_the_same_skeleton():
    """The skinned smooth surface differs in depth by more than 3 mm from the 37 primitives of the same
    skeleton over a measurable part of the hand, while both cover the same place."""
    h = RandomHand(11)
    intr = intrinsics_for_size(160, 120)
    with ShadedRenderer(160, 120, intr) as r:
        for name in ("open-palm", "fist"):
            p = named_pose(name, (0.0, 0.09, 0.45))
            _, z_mesh = r.render(None, None, extra=[(h.posed_mesh(p), (0.8, 0.6, 0.5), np.eye(4))])
            _, z_model = r.render(h.skeleton, h.skeleton.forward(p[None]).primitive_transforms[0])
            both = (z_mesh > 0) & (z_model > 0)
            either = (z_mesh > 0) | (z_model > 0)
            assert both.sum() > 0.6 * either.sum() > 100          # the same hand, the same place
            differs = np.abs(z_mesh - z_model)[both] > 0.003
            assert differs.mean() > 0.15, f"{name}: only {differs.mean():.0%} of the hand differs by > 3 mm"


def test_fingertip_keypoint_on_the_surface():
    """The ground-truth fingertips lie on the random surface (within a voxel), the joints inside it."""
    h = RandomHand(11)
    p = _pose_at(0.5)
    mesh = h.posed_mesh(p)
    kp = h.keypoints(p[None])[0]
    d = np.min(np.linalg.norm(mesh.vertices[None] - kp[[8, 12, 16, 20], None], axis=-1), axis=1)
    assert np.all(d < 0.003)
    from handtrack_cli.synth.hand_shape import hand_sdf, rest_pose

    kin = h.skeleton.forward(rest_pose()[None])
    inside = hand_sdf(kin.keypoints[0], h.skeleton, kin.joint_transforms[0], kin.keypoints[0])
    joints = [i for i in range(21) if i not in (4, 8, 12, 16, 20)]
    assert np.all(inside[joints] < -0.003) and np.all(np.abs(inside[[4, 8, 12, 16, 20]]) < 0.001)


def test_left_random_hand_is_the_mirror_image():
    """A left random hand is the right one mirrored (x -> -x) in the hand frame, keypoints and surface."""
    right, left = RandomHand(11), RandomHand(11, "left")
    p = _pose_at(0.5)
    p[4] = 0.0
    kr, kl = right.keypoints(p[None])[0], left.keypoints(p[None])[0]
    assert np.allclose(kl * [-1, 1, 1], kr, atol=1e-9)
    assert np.allclose(left.posed_vertices(p) * [-1, 1, 1], right.posed_vertices(p), atol=1e-9)
    assert left.posed_mesh(p).volume > 0


def test_skin_tones_and_casts_land_where_they_should_in_uv():
    """A skin-coloured plate renders at its tone's UV through exposure and cast, casts move U and V the way
    white balance does, and the tones span the skin model from inside to far outside."""
    intr = intrinsics_for_size(64, 48)
    import trimesh

    plate = trimesh.creation.box(extents=(4.0, 3.0, 0.01))
    plate.apply_translation((0.0, 0.0, 1.0))
    with ShadedRenderer(64, 48, intr) as r:
        gain = light_gain(r, SCENE_LIGHT)
        for tone in ("mst2", "mst5", "mst8", "model-mean"):
            rgb8 = SKIN_TONES[tone]
            for cast in ("neutral", "warm", "cool"):
                spec = SceneSpec(seed=0, skin_tone=tone, cast=cast, exposure=0.8)
                img, _ = r.render(None, None, extra=[(plate, _unit_rgb(rgb8, gain), np.eye(4))], light=SCENE_LIGHT)
                seen = sensor_colour(img, spec.gains)[24, 32]
                want = sensor_colour(np.array([[rgb8]], np.uint8), spec.gains)[0, 0]
                assert np.all(np.abs(uv_of(seen) - uv_of(want)) <= 2.0), (tone, cast, uv_of(seen), uv_of(want))
    base = uv_of(np.array(SKIN_TONES["mst5"], np.uint8))
    warm = uv_of(sensor_colour(np.array([[SKIN_TONES["mst5"]]], np.uint8), np.array(CASTS["warm"])))[0, 0]
    cool = uv_of(sensor_colour(np.array([[SKIN_TONES["mst5"]]], np.uint8), np.array(CASTS["cool"])))[0, 0]
    assert warm[0] < base[0] < cool[0] and warm[1] > base[1] > cool[1]   # warm: less blue, more red
    skin = SkinModel.load(None)
    rows = {(t["tone"], t["cast"]): t for t in tone_table(skin)}
    assert rows[("model-mean", "neutral")]["radius"] < 0.1
    assert rows[("mst7", "neutral")]["inside_weak"] and not rows[("mst1", "neutral")]["inside_weak"]
    assert not rows[("mst10", "neutral")]["inside_weak"]
    y = [cv2.cvtColor(np.array([[SKIN_TONES[f"mst{i}"]]], np.uint8), cv2.COLOR_RGB2YUV)[0, 0, 0] for i in (1, 4, 7, 10)]
    assert y == sorted(y, reverse=True)                                  # light to dark
    assert mahalanobis_radius(uv_of(np.array(SKIN_TONES["model-mean"], np.uint8)), skin.mean, skin.covariance) < 0.1


def test_start_poses():
    """The starting poses turn or articulate the open palm: the back of the hand faces the camera, the side
    view is edge-on, fist and point flex the fingers."""
    h = RandomHand(11)
    intr = intrinsics_for_size(160, 120)
    p0 = open_pose(h.skeleton, 0.6, intr, 160, 120)
    normal = lambda p: quaternion_to_matrix(p[:4])[:, 2]  # noqa: E731  (hand +z = back of the hand)
    assert normal(p0)[2] > 0.99                                   # palm faces the camera: the back points away
    assert normal(start_pose(p0, "back", h.skeleton))[2] < -0.99
    assert abs(normal(start_pose(p0, "side", h.skeleton))[2]) < 0.2
    for name in ("fist", "point"):
        p = start_pose(p0, name, h.skeleton)
        assert p[15] > np.radians(60) and np.allclose(p[:7], p0[:7])


def test_draw_scene_is_reproducible_and_fixes_fields():
    """The same seed draws the same scene, fixed fields stay as given, and bad names are one-line errors."""
    assert draw_scene(5) == draw_scene(5)
    assert draw_scene(5, face="touching").face == "touching"
    from handtrack_cli.errors import ConfigError

    with pytest.raises(ConfigError, match="unknown face"):
        SceneSpec(seed=0, face="above")


def test_every_variation_writes_valid_ground_truth_and_true_masks(tmp_path):
    """Sessions of every face place, forearm, distractor, start and side (random hand and scene) and of the
    model hand pass the format checks (``handtrack check``, and the reference checker when ../shared is
    there); the mask marks the visible hand and nothing else."""
    from handtrack_cli.io import check_session, check_truth

    sessions = [synthesize(tmp_path / "model", "wave", 2, 3, size=(96, 72))]
    for i, start in enumerate(START_POSES):
        spec = SceneSpec(seed=40 + i, skin_tone=list(SKIN_TONES)[i], cast=list(CASTS)[i], exposure=0.7 + 0.15 * i,
                         face=FACE_PLACES[i % 3], forearm=FOREARMS[i % 2], distractor=DISTRACTORS[i % 3],
                         start=start, handedness="left" if i % 2 else "right")
        sessions.append(synthesize(tmp_path / f"s{i}", "random", 2, 11, size=(96, 72), hand_shape="random",
                                   scene="random", scene_spec=spec))
    for res in sessions:
        assert check_session(res.path) == [] and check_truth(res.path / "ground_truth.h5") == []
        if CHECK_FORMATS.exists():
            check_format("session", res.path)
            check_format("truth", res.path / "ground_truth.h5")
        info = json.loads((res.path / "synth.json").read_text())
        for i in range(res.frames):
            mask = cv2.imread(str(res.path / "mask" / f"{i:06d}.png"), cv2.IMREAD_UNCHANGED)
            assert np.array_equal(read_true_mask(res.path, i), mask > 0)
            depth = cv2.imread(str(res.path / "depth" / f"{i:06d}.png"), cv2.IMREAD_UNCHANGED)
            assert mask.dtype == np.uint8 and set(np.unique(mask)) <= {0, 255} and mask.shape == depth.shape
            assert (mask > 0).sum() > 30
            uv = intrinsics_for_size(96, 72).project(res.keypoints[i])
            assert np.mean(mask[np.clip(uv[:, 1].round().astype(int), 0, 71),
                                np.clip(uv[:, 0].round().astype(int), 0, 95)] > 0) > 0.4
        if res.hand is not None:
            assert info["hand"]["shape"] == "random" and info["scene"]["start"] == res.scene.start
    import h5py

    with h5py.File(sessions[0].path / "ground_truth.h5") as f:
        assert "poses" in f                                         # the model hand: poses are its own
    with h5py.File(sessions[1].path / "ground_truth.h5") as f:
        assert "poses" not in f                                     # a random hand: keypoints only


def test_mask_with_the_face_behind_the_hand(tmp_path):
    """With the face behind the hand the true mask is the hand's own silhouette, up to the wrist, where nothing
    occludes it."""
    spec = dataclasses.replace(draw_scene(1), face="behind", distractor="none", start="open-palm")
    res = synthesize(tmp_path / "b", "static", 1, 11, size=(96, 72), hand_shape="random", scene="random",
                     scene_spec=spec, noise="none")
    mask = cv2.imread(str(res.path / "mask" / "000000.png"), cv2.IMREAD_UNCHANGED) > 0
    depth = cv2.imread(str(res.path / "depth" / "000000.png"), cv2.IMREAD_UNCHANGED).astype(float)
    kp = res.keypoints[0]
    hand_z = kp[:, 2].mean() * 1000.0
    assert np.all(np.abs(depth[mask] - hand_z) < 60)               # masked pixels are at the hand's depth
    v, u = np.mgrid[0:72, 0:96]
    points = intrinsics_for_size(96, 72).backproject(u, v, depth * 0.001)
    hand_side = (points - kp[0]) @ (kp[9] - kp[0]) >= 0              # not the forearm beyond the wrist
    assert np.sum((np.abs(depth - hand_z) < 25) & ~mask & hand_side) < 0.1 * mask.sum()


def test_contact_shift_is_the_least_move_out_of_every_ellipsoid():
    """``contact_shift`` moves points just out of a sphere along the direction given, past a second one on the
    way, and not at all when they are clear."""
    from handtrack_cli.synth.random_scene import contact_shift

    unit = [(np.zeros(3), (0.1, 0.1, 0.1))]
    points = np.array([[0.05, 0.0, 0.0], [0.0, 0.0, 0.0]])
    assert contact_shift(points, np.array([1.0, 0.0, 0.0]), unit, gap_m=0.0) == pytest.approx(0.1)
    assert contact_shift(points, np.array([1.0, 0.0, 0.0]), unit, gap_m=0.01) == pytest.approx(0.11)
    assert contact_shift(points + [0.3, 0, 0], np.array([1.0, 0.0, 0.0]), unit) == 0.0
    second = unit + [(np.array([0.18, 0.0, 0.0]), (0.05, 0.05, 0.05))]  # the way out leads into another
    assert contact_shift(points, np.array([1.0, 0.0, 0.0]), second, gap_m=0.0) == pytest.approx(0.23)


@pytest.mark.parametrize("name", ["fist-start-random", "other-hand-green-wave"])
def test_suite_hand_never_enters_the_head(name):
    """In the suite's sequences whose drawn motion drives the hand into the face touching it, no frame has the
    hand's surface inside the head: it stops at the cheek, and the frames before that are unchanged."""
    from handtrack_cli.synth import motion_poses
    from handtrack_cli.synth.random_scene import CONTACT_GAP_M, head_centre
    from handtrack_cli.synth.scene import SceneLayout
    from handtrack_cli.synth.writer import _clear_of

    seq = next(s for s in robust_suite.ROBUST_SUITE if s.name == name)
    spec = draw_scene(seq.seed, **seq.scene)
    hand = RandomHand(seq.seed, spec.handedness)
    mirror = -1.0 if spec.handedness == "left" else 1.0
    p0 = start_pose(open_pose(hand.skeleton, 0.6, intrinsics_for_size(640, 480), 640, 480), spec.start,
                    hand.skeleton, mirror)
    poses = motion_poses(seq.motion, 40, 30.0, p0, hand.skeleton, np.random.default_rng([seq.seed, 0]), mirror)
    layout = SceneLayout()
    centre0 = hand.keypoints(poses[:1])[0].mean(axis=0)
    head = head_centre(spec, centre0, layout.head_centre_m, mirror)
    grown = np.asarray(layout.head_radii_m) + CONTACT_GAP_M
    inside = [np.sum(((hand.posed_mesh(p).vertices - head) / grown) ** 2, axis=1) < 1 for p in poses]
    assert spec.face == "touching" and sum(map(np.any, inside)) >= 10       # the drawn motion enters the head
    moved, shift = _clear_of(poses, [(head, layout.head_radii_m)], centre0 - head, lambda p: hand.posed_mesh(p).vertices)
    for p in moved:
        assert not np.any(np.sum(((hand.posed_mesh(p).vertices - head) / grown) ** 2, axis=1) < 1 - 1e-9)
    clear = ~np.array([np.any(i) for i in inside])
    assert np.array_equal(moved[clear], poses[clear]) and np.all(shift[~clear] > 0)
    assert np.max(np.abs(np.diff(shift))) < 0.03                           # it stops, it does not jump


def test_true_mask_ends_at_the_wrist():
    """With the frame's keypoints the true mask leaves out the surface on the forearm's side of the wrist's plane."""
    from handtrack_cli.camera import Intrinsics
    from handtrack_cli.synth import true_hand_mask

    depth = np.full((20, 20), 0.5)
    keypoints = np.zeros((21, 3))
    keypoints[:, 2] = 0.5
    keypoints[9, 1] = -0.05                                         # the fingers point up the image
    mask = true_hand_mask(depth, depth, intrinsics=Intrinsics(100.0, 100.0, 9.5, 9.5), keypoints_m=keypoints)
    assert mask[:10].all() and not mask[10:].any()
    assert true_hand_mask(depth, depth).all()                       # without keypoints: the whole surface


def test_suite_sequences_are_reproducible_bit_for_bit(tmp_path):
    """A suite sequence synthesised twice from its seed gives identical rgb, depth, mask and ground truth files."""
    from handtrack_cli.synth import hand_shape

    seq = next(s for s in robust_suite.ROBUST_SUITE if s.scene.get("distractor") == "ball")
    a = robust_suite.make_robust_sequence(tmp_path / "a", seq, frames=2, size=(96, 72))
    hand_shape._surface.cache_clear()                               # build the surface again from the seed
    b = robust_suite.make_robust_sequence(tmp_path / "b", seq, frames=2, size=(96, 72))
    names = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file() and p.name != "session.json")
    assert any(str(n).startswith("mask/") for n in names) and len(names) >= 8
    for n in names:
        if n.suffix == ".h5":
            import h5py

            with h5py.File(a / n) as fa, h5py.File(b / n) as fb:
                assert np.array_equal(fa["keypoints"][()], fb["keypoints"][()])
                assert fa.attrs["source"] == fb.attrs["source"]
        else:
            assert (a / n).read_bytes() == (b / n).read_bytes(), n


def test_suite_has_enough_fixed_sequences():
    """The robust suite has at least 12 sequences with distinct fixed seeds covering every scene variation."""
    suite = robust_suite.ROBUST_SUITE
    assert len(suite) >= 12 and len({s.seed for s in suite}) == len(suite)
    specs = [draw_scene(s.seed, **s.scene) for s in suite]
    for field, values in (("face", FACE_PLACES), ("forearm", FOREARMS), ("distractor", DISTRACTORS),
                          ("start", START_POSES), ("handedness", ("right", "left"))):
        assert {getattr(sp, field) for sp in specs} == set(values), field
    assert robust_suite.ROBUST_FRAMES >= 60


def test_bench_accuracy_robust_cli(tmp_path):
    """``bench accuracy --suite robust`` on one short sequence: the table, --json with a column per method,
    an unknown method shown as n/a, and --worst pictures."""
    runner = CliRunner()
    args = ["bench", "accuracy", "--suite", "robust", "--sequence", "shape-only-wave", "--frames", "2",
            "--size", "96x72", "--budget", "default", "--workdir", str(tmp_path / "w"), "--method", "tracker",
            "--method", "no-such-method", "--worst", "1", str(tmp_path / "worst"), "--save",
            str(tmp_path / "r.json"), "--plot", str(tmp_path / "p.png")]
    r = runner.invoke(cli, args, catch_exceptions=False)
    assert r.exit_code == 0, r.output
    assert "| shape-only-wave | wave | 1401 |" in r.output and "n/a" in r.output
    result = json.loads((tmp_path / "r.json").read_text())
    assert result["columns"] == ["tracker 16x16", "no-such-method"]
    run = next(x for x in result["runs"] if x["column"] == "tracker 16x16")
    assert len(run["frame_max_error_mm"]) == 2 and 0 <= run["pct_tracked"] <= 100
    pngs = list((tmp_path / "worst" / "shape-only-wave").glob("*.png"))
    assert pngs and cv2.imread(str(pngs[0])).shape[0] == 72
    assert (tmp_path / "p.png").stat().st_size > 1000
    bad = runner.invoke(cli, args[:4] + ["--sequence", "nope"])
    assert bad.exit_code != 0 and "unknown sequence" in str(bad.exception)


def test_bench_observe_robust_reports_the_fitted_mask(tmp_path):
    """``robust_observation_suite`` on a short kind sequence reports the IoU of the S_O the swarm fitted, a frame's
    true mask against what the tracker saw, and shows it in its table."""
    from handtrack_cli.bench.observation import robust_observation_markdown, robust_observation_suite

    r = robust_observation_suite(tmp_path, frames=3, sequences=("shape-only-wave",), depth_track=False)
    row = r["rows"][0]
    assert 0.8 < row["iou_fitted_after"] <= 1.0 and 0.8 < row["iou_after_colour"] <= 1.0
    assert row["error_after_mm"] < 30
    table = robust_observation_markdown(r)
    assert "IoU fitted" in table and f"{row['iou_fitted_after']:.3f}" in table


def test_depth_only_copy_follows_its_source(tmp_path):
    """A depth-only copy is kept while its source's ground truth is the one copied, and made again when the
    source is synthesised again."""
    import os

    from handtrack_cli.bench.observation import depth_only_copy

    src = synthesize(tmp_path / "s", "wave", 2, 3, size=(96, 72)).path
    dst = depth_only_copy(src, tmp_path / "s-depth")
    assert json.loads((dst / "session.json").read_text())["streams"] == ["depth"]
    (dst / "marker").write_text("kept")
    assert depth_only_copy(src, dst) == dst and (dst / "marker").exists()
    os.utime(src / "ground_truth.h5", (1.0, 1.0))                    # the source was made again
    depth_only_copy(src, dst)
    assert not (dst / "marker").exists() and (dst / "ground_truth.h5").stat().st_mtime == 1.0
