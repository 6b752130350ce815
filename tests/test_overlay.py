"""handtrack render-overlay: a real OpenGL render over a real session, encoded as H.264 and decoded back."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import av
import cv2
import h5py
import numpy as np
import pytest
from conftest import check_format, write_session

from handtrack_cli.analysis import (
    OverlayComposer,
    blend_model,
    depth_difference,
    depth_image,
    energy_image,
    even_size,
    paint_mask,
)
from handtrack_cli.camera import Intrinsics, Roi
from handtrack_cli.cli import main
from handtrack_cli.config import Config
from handtrack_cli.io import Frame, PoseRow, PosesWriter, Session, SessionWriter
from handtrack_cli.model import HandModel
from handtrack_cli.observe import SKIN_NON, SKIN_STRONG, SkinModel, colours_of_class
from handtrack_cli.pose import named_pose
from handtrack_cli.render import ShadedRenderer

W, H = 160, 120
K = Intrinsics(fx=577.3 / 4, fy=579.4 / 4, cx=(W - 1) / 2, cy=(H - 1) / 2)
BACKGROUND_MM = 1500


# -- pure image functions ---------------------------------------------------------------------------------------

def test_blend_and_mask_are_exact():
    rgb = np.full((2, 2, 3), 100, np.uint8)
    model = np.full((2, 2, 3), 200, np.uint8)
    depth = np.array([[0.5, 0.0], [0.0, 0.7]], np.float32)
    out = blend_model(rgb, model, depth, 0.25)
    np.testing.assert_array_equal(out[:, :, 0], [[125, 100], [100, 125]])
    painted = paint_mask(rgb, np.array([[True, False], [False, False]]), colour=(0, 100, 200), opacity=0.5)
    np.testing.assert_array_equal(painted[0, 0], [50, 100, 150])
    np.testing.assert_array_equal(painted[1, 1], [100, 100, 100])


def test_depth_image_and_difference():
    grey = depth_image(np.array([[0, 400, 900, 2000]], np.uint16), 400.0, 900.0)[0, :, 0]
    np.testing.assert_array_equal(grey, [0, 255, 40, 40])
    d = depth_difference(np.array([[0.0, 500.0, 500.0, 0.0]]), np.array([[0.0, 0.51, 0.0, 0.6]]), 40.0)
    assert np.isnan(d[0, 0])
    np.testing.assert_allclose(d[0, 1:], [10.0, 40.0, 40.0], atol=1e-3)  # eq. 3.27 clamps at tau_M2
    img = energy_image(d, 40.0)
    np.testing.assert_array_equal(img[0, 0], [0, 0, 0])
    assert img[0, 2, 0] > img[0, 2, 2]  # tau: the red end of the colour map


def test_roi_warp_maps_the_box_onto_the_tile_and_even_size_pads():
    """Roi.warp puts the box's content on the tile (outside black); even_size pads to even sides."""
    image = np.zeros((40, 60, 3), np.uint8)
    image[10:20, 30:40] = 255
    tile = Roi(29.5, 9.5, 39.5, 19.5).warp(image, 20, 20)
    assert tile.shape == (20, 20, 3) and tile[1:-1, 1:-1].min() == 255
    assert Roi(59.5, 39.5, 69.5, 49.5).warp(image, 8, 8).max() == 0
    assert even_size(np.zeros((5, 7, 3), np.uint8)).shape == (6, 8, 3)


# -- the command on real files ------------------------------------------------------------------------------------

def hand_pose(x: float = 0.0) -> np.ndarray:
    return named_pose("open-palm", position_m=(x, 0.09, 0.5))


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A 3-frame 160x120 session showing the rendered model hand, and a poses.h5 for it.

    Frame 0 tracked at the true pose, frame 1 "no hand", frame 2 re-initialised
    2 cm to the right. The session's rgb is a strong-skin colour where the
    model covers a pixel and a non-skin grey elsewhere; depth is the model's
    depth in mm, 1500 mm behind it.
    """
    root = tmp_path_factory.mktemp("overlay")
    skin = SkinModel.load()
    strong = colours_of_class(skin, SKIN_STRONG)[len(colours_of_class(skin, SKIN_STRONG)) // 2]
    grey = np.array([90, 90, 90], np.uint8)
    assert skin.classify(grey[None, None])[0, 0] == SKIN_NON
    model = HandModel.load()
    poses = [hand_pose(), hand_pose(), hand_pose(0.02)]
    with ShadedRenderer(W, H, K) as r, SessionWriter(root / "session", W, H, K, fps=15.0, device="test") as w:
        for p in poses:
            _, depth = r.render(model, model.forward(p).primitive_transforms[0])
            rgb = np.where((depth > 0)[..., None], strong, grey).astype(np.uint8)
            depth_mm = np.where(depth > 0, np.rint(depth * 1000), BACKGROUND_MM).astype(np.uint16)
            w.write(rgb, depth_mm)
    write_run(root / "poses.h5", root / "session", model, poses)
    check_format("session", root / "session")
    check_format("poses", root / "poses.h5")
    return root, model, poses


def write_run(path, session, model, poses, swarm=None, landmarks_uv=None):
    """poses.h5 of the fixture's run (statuses tracked, no hand, re-initialised); ``swarm`` = (hypotheses
    (N, P, 23), scores (N, P)) is saved as ``track --save-swarm`` does, ``landmarks_uv`` (N, 21, 2) as the
    tracker stores the landmark network's answer."""
    attrs = {"config": json.dumps(Config().to_dict()), "skin_model": json.dumps(SkinModel.load().to_dict()),
             "hand_model": "default", "session": str(session)}
    stages = ("load", "render", "total")
    with PosesWriter(path, stages, attrs, swarm_particles=None if swarm is None else swarm[0].shape[1],
                     landmarks=landmarks_uv is not None) as pw:
        for i, (p, status) in enumerate(zip(poses, (0, 1, 2))):
            kp = model.forward(p).keypoints[0]
            pw.append(PoseRow(i, p.astype(np.float32), kp.astype(np.float32), 0.125 * (i + 1),
                              np.zeros(3, np.float32), status, {s: 0.1 for s in stages},
                              *((None, None) if swarm is None else (swarm[0][i], swarm[1][i])),
                              landmarks_uv=None if landmarks_uv is None else landmarks_uv[i], landmarks_presence=0.9))
    return path


def decode(path):
    """(codec name, frames as (H, W, 3) uint8 RGB) of a video file, decoded with PyAV."""
    with av.open(str(path)) as c:
        stream = c.streams.video[0]
        codec = stream.codec_context.name
        frames = [f.to_ndarray(format="rgb24") for f in c.decode(stream)]
    return codec, frames


def test_overlay_mp4_is_h264_with_every_frame_and_the_model_where_it_projects(run, tmp_path):
    root, model, poses = run
    out, png = tmp_path / "overlay.mp4", tmp_path / "png"
    assert main(["-q", "render-overlay", str(root / "session"), str(root / "poses.h5"), "-o", str(out),
                 "--png", str(png), "--keypoints"]) == 0
    codec, frames = decode(out)
    assert codec == "h264"
    assert len(frames) == 3  # the "no hand" frame is shown, not skipped
    assert all(f.shape == (H, 2 * W, 3) for f in frames)
    with av.open(str(out)) as c:
        assert c.streams.video[0].average_rate == 15
        assert c.streams.video[0].codec_context.pix_fmt == "yuv420p"
    session_rgb = [cv2.cvtColor(cv2.imread(str(root / "session" / "rgb" / f"{i:06d}.png")), cv2.COLOR_BGR2RGB)
                   for i in range(3)]
    images = [cv2.cvtColor(cv2.imread(str(png / f"{i:06d}.png")), cv2.COLOR_BGR2RGB) for i in range(3)]
    assert len(list(png.iterdir())) == 3
    for i in (0, 2):
        # the centre of the palm: halfway between the wrist and the middle finger's MCP, inside the model
        kp = model.forward(poses[i]).keypoints[0]
        u, v = np.rint(K.project((kp[0] + kp[9]) / 2)).astype(int)
        drawn, raw = images[i][v, u].astype(int), session_rgb[i][v, u].astype(int)
        assert np.abs(drawn - raw).max() > 30, (i, drawn, raw)
        assert drawn[2] > raw[2]  # tinted towards the model's blue
        # the video shows the same (up to compression)
        assert np.abs(frames[i][v, u].astype(int) - drawn).max() < 40
        # far from the hand (right edge, mid height) the frame is untouched
        np.testing.assert_array_equal(images[i][H // 2, W - 3], session_rgb[i][H // 2, W - 3])
        # the depth panel paints the skin mask over the hand: not grey there
        right = images[i][v, W + u].astype(int)
        assert right[0] - right[1] > 30, right
    # frame 1 (no hand): no model over the palm
    kp = model.forward(poses[1]).keypoints[0]
    u, v = np.rint(K.project((kp[0] + kp[9]) / 2)).astype(int)
    np.testing.assert_array_equal(images[1][v, u], session_rgb[1][v, u])
    # the shifted pose of frame 2 moves the overlay: at frame 0's left palm edge frame 2 differs from frame 0
    assert not np.array_equal(images[0][:, :W], images[2][:, :W])


def test_overlay_energy_swarm_and_range(run, tmp_path):
    root, model, poses = run
    rng = np.random.default_rng(0)
    hyp = np.repeat(np.stack(poses)[:, None], 4, axis=1)  # (3 rows, 4 particles, 23)
    hyp[:, 1:, 4] += rng.uniform(-0.02, 0.02, (3, 3))
    hyp[1] = np.nan  # a row without a swarm ("no hand": the tracker ran no generation)
    poses_path = write_run(tmp_path / "poses_swarm.h5", root / "session", model, poses,
                           (hyp.astype(np.float32), rng.uniform(0, 1, (3, 4)).astype(np.float32)))
    check_format("poses", poses_path)
    out = tmp_path / "full.mp4"
    assert main(["-q", "render-overlay", str(root / "session"), str(poses_path), "-o", str(out), "--energy",
                 "--swarm", "--start", "1", "--end", "3", "--fps", "10"]) == 0
    codec, frames = decode(out)
    # three panels of 160 wide; a swarm strip of 4 miniatures 120 x 90 below
    assert codec == "h264" and len(frames) == 2 and frames[0].shape == (H + 90, 3 * W, 3)
    assert frames[0][H:].max() < 20  # frame 1: no miniatures
    assert frames[1][H:].std() > 10  # the miniatures of frame 2 are drawn
    # the energy panel at the palm: frame 1 has no model, D_R = 0, so the difference is clamped at tau;
    # frame 2 is drawn at the pose the session was rendered from, so |D_O - D_R| is a few mm at most
    tau = Config().objective.tau_m2_mm
    for shown, (i, expected_mm) in enumerate(((1, tau), (2, 0.0))):
        kp = model.forward(poses[i]).keypoints[0]
        u, v = np.rint(K.project((kp[0] + kp[9]) / 2)).astype(int)
        want = energy_image(np.array([[expected_mm]]), tau)[0, 0].astype(int)
        got = frames[shown][v, 2 * W + u].astype(int)
        assert np.abs(got - want).max() < 35, (i, got, want)


def test_overlay_shows_bad_frames(run, tmp_path):
    root, _, _ = run
    session = tmp_path / "session"
    shutil.copytree(root / "session", session)
    (session / "depth" / "000001.png").write_bytes(b"not a png")
    out = tmp_path / "bad.mp4"
    assert main(["-q", "render-overlay", str(session), str(root / "poses.h5"), "-o", str(out)]) == 0
    codec, frames = decode(out)
    assert len(frames) == 3
    assert np.abs(frames[1][H // 2, W // 2].astype(int) - 40).max() < 8  # the grey "bad frame" panel


def test_overlay_on_egl_with_both_renderers(run, tmp_path):
    """The second backend, in its own process (PyOpenGL binds one platform per process)."""
    root, _, _ = run
    out = tmp_path / "egl.mp4"
    r = subprocess.run([sys.executable, "-m", "handtrack_cli.cli", "-q", "render-overlay", str(root / "session"),
                        str(root / "poses.h5"), "-o", str(out), "--gl", "egl", "--energy", "--keypoints"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    codec, frames = decode(out)
    assert codec == "h264" and len(frames) == 3 and frames[0].shape == (H, 3 * W, 3)


def test_overlay_shows_the_frames_with_a_row(tmp_path):
    """A 12-row poses.h5 of a 20-frame session gives a 12-frame video; --all-frames gives 20, --start/--end select
    (an --end beyond the session is clipped, as track clips it)."""
    model = HandModel.load()
    session = write_session(tmp_path / "session", frames=20, width=64, height=48)
    rows = [1, 2, 3, 5, 7, 8, 10, 11, 13, 16, 18, 19]
    attrs = {"config": json.dumps(Config().to_dict()), "session": str(session)}
    pose = named_pose("open-palm", position_m=(0.0, 0.0, 0.6))
    kp = model.forward(pose).keypoints[0].astype(np.float32)
    with PosesWriter(tmp_path / "poses.h5", ("total",), attrs) as pw:
        for i in rows:
            pw.append(PoseRow(i, pose.astype(np.float32), kp, 0.1, np.zeros(3, np.float32), 0, {"total": 0.1}))
    s, p = str(session), str(tmp_path / "poses.h5")
    for extra, frames in (([], 12), (["--all-frames"], 20), (["--start", "4", "--end", "12"], 5),
                          (["--start", "4", "--end", "12", "--all-frames"], 8), (["--start", "15", "--end", "99"], 3)):
        out = tmp_path / "o.mp4"
        assert main(["-q", "render-overlay", s, p, "-o", str(out), *extra]) == 0, extra
        assert len(decode(out)[1]) == frames, extra
    assert main(["render-overlay", s, p, "-o", str(tmp_path / "o.mp4"), "--start", "14", "--end", "16"]) == 2


def test_picture_of_a_depth_only_frame_and_of_a_box(run):
    """Without a colour image the model is drawn over the grey depth; a box shows that part of the frame."""
    root, model, poses = run
    frame = Session(root / "session").read(0)
    depth_only = Frame(0, None, frame.depth)
    cfg = Config()
    composer = OverlayComposer(model, cfg, K, (W, H), SkinModel.load())
    try:
        grey = composer.background(depth_only)
        assert grey.shape == (H, W, 3) and np.array_equal(grey[..., 0], grey[..., 2]) and grey.std() > 5
        picture = composer.picture(depth_only, poses[0])
        kp = model.forward(poses[0]).keypoints[0]
        u, v = np.rint(K.project((kp[0] + kp[9]) / 2)).astype(int)
        assert int(picture[v, u, 2]) > int(picture[v, u, 0]) + 30 and grey[v, u, 0] == grey[v, u, 2]  # blue over grey
        np.testing.assert_array_equal(picture[H // 2, W - 3], grey[H // 2, W - 3])  # untouched away from the hand
        roi = Roi.around(K.project(kp), 0.2, (W, H), aspect=4 / 3)
        box = composer.picture(frame, poses[0], kp, roi=roi, size=(120, 90))
        assert box.shape == (90, 120, 3)
        # the palm centre lands where the box's camera projects it, and the model is drawn there
        bu, bv = np.rint(roi.camera(K, 120, 90).project((kp[0] + kp[9]) / 2)).astype(int)
        plain = composer.picture(frame, roi=roi, size=(120, 90))
        np.testing.assert_array_equal(plain, roi.warp(frame.rgb, 120, 90))
        assert int(box[bv, bu, 2]) > int(plain[bv, bu, 2]) + 15
    finally:
        composer.close()


def test_overlay_draws_the_stored_landmarks(run, tmp_path, capsys):
    """--landmarks rings each stored landmark in yellow (here 8 px beside the fitted keypoint it belongs to);
    a file without landmarks/uv is a one-line error."""
    from handtrack_cli.analysis import LANDMARK_COLOUR

    root, model, poses = run
    uv = np.stack([K.project(model.forward(p).keypoints[0]) for p in poses]) + [8.0, 0.0]
    uv[1] = np.nan  # the "no hand" frame: the network did not run
    marked = write_run(tmp_path / "marked.h5", root / "session", model, poses, landmarks_uv=uv)
    png = tmp_path / "png"
    assert main(["-q", "render-overlay", str(root / "session"), str(marked), "-o", str(tmp_path / "m.mp4"),
                 "--png", str(png), "--landmarks"]) == 0
    for i in (0, 2):
        image = cv2.cvtColor(cv2.imread(str(png / f"{i:06d}.png")), cv2.COLOR_BGR2RGB)
        u, v = np.rint(uv[i, 12]).astype(int)  # the middle fingertip's landmark: a ring around it
        ring = image[v - 4:v + 5, u - 4:u + 5].reshape(-1, 3).astype(int)
        assert (np.abs(ring - LANDMARK_COLOUR).max(axis=1) < 60).any(), i
    assert main(["render-overlay", str(root / "session"), str(root / "poses.h5"), "-o", str(tmp_path / "n.mp4"),
                 "--landmarks"]) == 2
    err = capsys.readouterr().err.strip()
    assert "no landmarks/uv" in err and len(err.splitlines()) == 1, err


def test_overlay_errors_are_one_line(run, tmp_path, capsys):
    root, _, _ = run
    s, p = str(root / "session"), str(root / "poses.h5")
    bad = tmp_path / "bad.h5"
    bad.write_bytes(b"\x89HDF\r\n garbage")
    cases = [
        ([s, p, "-o", str(tmp_path / "o.mp4"), "--swarm"], "no swarm/hypotheses"),
        ([s, p, "-o", str(tmp_path / "o.mp4"), "--start", "9"], "--start 9 is beyond the last frame"),
        ([s, p, "-o", str(tmp_path / "o.mp4"), "--start", "2", "--end", "1"], "--start 2 is not before --end 1"),
        ([s, p, "-o", str(tmp_path / "o.mp4"), "--fps", "0"], "--fps must be > 0"),
        ([str(tmp_path / "nowhere"), p, "-o", str(tmp_path / "o.mp4")], "no such session directory"),
        ([s, str(bad), "-o", str(tmp_path / "o.mp4")], "bad.h5: not a readable HDF5 file"),
        ([s, p, "-o", str(tmp_path / "no" / "o.mp4")], "no such directory"),
        ([s, p, "-o", str(tmp_path / "o.avi")], "must be an .mp4"),
    ]
    for args, message in cases:
        assert main(["render-overlay", *args]) == 2, args
        err = capsys.readouterr().err.strip()
        assert message in err and len(err.splitlines()) == 1, err


@pytest.mark.parametrize("shapes, message", [
    (((3, 4, 22), (3, 4)), "(3, 4, 22)"),
    (((3, 4, 23), (3, 5)), "(3, 5)"),
])
def test_overlay_rejects_malformed_swarm(run, tmp_path, capsys, shapes, message):
    root, _, _ = run
    poses_path = tmp_path / "poses.h5"
    poses_path.write_bytes((root / "poses.h5").read_bytes())
    with h5py.File(poses_path, "a") as f:
        f.create_dataset("swarm/hypotheses", data=np.zeros(shapes[0], np.float32))
        f.create_dataset("swarm/scores", data=np.zeros(shapes[1], np.float32))
    assert main(["render-overlay", str(root / "session"), str(poses_path), "-o", str(tmp_path / "o.mp4"),
                 "--swarm"]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "poses.h5" in err and len(err.splitlines()) == 1, err
