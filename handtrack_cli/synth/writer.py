"""Synthetic RGB-D sessions with exact ground truth (issue 8, part 1).

The thesis could not measure its accuracy ("no annotated data set", section
1.3); the reference evaluated on synthetic sequences without saying how it
made them. This module makes them:

1. **Motion** (:func:`motion_poses`): a schedule of key poses of the
   project's hand model (open palm, fist, counting, pinch, palm turned
   edge-on, ...) joined by minimum-jerk interpolation (Flash & Hogan 1985),
   with durations that give the speeds of real hands at 30 fps (peak joint
   speed up to about 330 deg/s, hand rotation up to about 210 deg/s,
   fingertips up to about 1 m/s; the thesis quotes 5 m/s and 400 deg/s as
   the extremes, 5.1.2).
   Every sequence starts in the open-palm pose with the hand centred on the
   optical axis, 0.4-0.8 m from the camera.
2. **Scene** (:class:`SceneLayout`, :func:`scene_meshes`,
   :func:`forearm_meshes`): the hand with a forearm (bare wrist, then a
   sleeve), a head (skin-coloured face, hair) and torso farther away
   (1.1-1.4 m), and a background wall, shaded by
   :class:`~handtrack_cli.render.ShadedRenderer`. Skin is the default skin
   model's mean colour (table B.1 c: U 112.8, V 157.0); every other colour is
   far from it (Mahalanobis radius > 2.3 at any shading).
3. **Kinect v1 depth** (:func:`kinect_depth`): projector shadows, axial noise
   growing with z^2, 1/8-pixel disparity quantisation, millimetre rounding,
   missing pixels along depth edges and at grazing angles, scattered holes,
   and the 0.4-4 m working range.

:func:`synthesize` writes the session (formats.md 1) and its
``ground_truth.h5`` (formats.md 3, keypoints and poses of the exact poses).

Hands and scenes that are not kind (issue 14): ``hand_shape="random"``
renders a :class:`~handtrack_cli.synth.hand_shape.RandomHand` (not the
tracker's 37 primitives; ground truth = its own skeleton's keypoints, no
poses) and ``scene="random"`` a
:class:`~handtrack_cli.synth.random_scene.SceneSpec` (skin tone, exposure and
colour cast, face, forearm, distractor, starting pose, side). Every session
also gets ``mask/NNNNNN.png``, the true hand mask (:func:`true_hand_mask`:
the hand rendered alone, where it is the visible surface of the whole
scene), and ``synth.json``, what was drawn.

Pose vectors follow formats.md 2: ``qx qy qz qw`` (scalar last), wrist
position in the OpenCV camera frame (m), 16 joint angles (rad). Array
functions take and return numpy arrays; nothing loops over pixels.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import cv2
import numpy as np

from .. import __version__
from ..camera import KINECT_V1, Intrinsics
from ..config import HandConfig
from ..errors import ConfigError, SessionError
from ..io.session import SessionWriter
from ..io.truth import write_ground_truth
from ..model.hand import HandModel
from ..pose import POS, named_pose
from .hand_shape import RandomHand
from .motion import MOTIONS, motion_poses, open_pose, start_pose
from .noise import NOISE_MODELS, KinectNoise, exact_depth, kinect_depth, sensor_rgb
from .random_scene import (
    BALL_RADIUS_M,
    SCENE_LIGHT,
    ball_centre,
    ball_mesh,
    contact_shift,
    draw_scene,
    head_centre,
    other_hand_place,
    sensor_colour,
)
from .scene import (
    SceneLayout,
    _mirror,
    _unit_rgb,
    forearm_meshes,
    light_gain,
    scene_meshes,
)

# ============================================================================================
# The session
# ============================================================================================

def intrinsics_for_size(width: int, height: int) -> Intrinsics:
    """The Kinect v1 camera (formats.md 1) scaled to a ``width`` x ``height`` image (same field of view)."""
    sx, sy = width / 640.0, height / 480.0
    k = KINECT_V1
    return Intrinsics(fx=k.fx * sx, fy=k.fy * sy, cx=(k.cx + 0.5) * sx - 0.5, cy=(k.cy + 0.5) * sy - 0.5)


HAND_SHAPES = ("model", "random")
SCENES = ("default", "random")
#: folder of a synthetic session's true hand masks (an optional synthetic extra beside rgb/ and depth/)
MASK_DIR = "mask"
#: what the synthesiser drew (hand shape, scene), beside session.json
SYNTH_INFO = "synth.json"
#: ``synth.json``'s version: 2 since a hand no longer enters the face or the ball (the contact rule) and the
#: true mask ends at the wrist
SYNTH_VERSION = 2


@dataclass
class SynthResult:
    """What :func:`synthesize` wrote: the session path, poses (N, 23) and keypoints (N, 21, 3) metres.

    ``hand`` is the :class:`~handtrack_cli.synth.hand_shape.RandomHand` of a random
    hand shape (None for the model), ``scene`` the drawn
    :class:`~handtrack_cli.synth.random_scene.SceneSpec` (None for the default scene).
    """

    path: Path
    frames: int
    poses: np.ndarray
    keypoints: np.ndarray
    source: str
    hand: object = None
    scene: object = None


def _check(ok: bool, what: str) -> None:
    if not ok:
        raise ConfigError(what)


def _write_mask(out: Path, index: int, mask: np.ndarray) -> None:
    folder = out / MASK_DIR
    folder.mkdir(exist_ok=True)
    path = folder / f"{index:06d}.png"
    if not cv2.imwrite(str(path), np.where(mask, 255, 0).astype(np.uint8)):
        raise SessionError(f"cannot write {path}", out)


def true_hand_mask(scene_depth_m: np.ndarray, hand_depth_m: np.ndarray, tolerance_m: float = 5e-4,
                   intrinsics: Intrinsics | None = None, keypoints_m: np.ndarray | None = None) -> np.ndarray:
    """Pixels (H, W) bool where the hand is the visible surface: rendered alone it is there, and the
    whole scene's depth is the hand's (nothing in front of it).

    With ``intrinsics`` and the frame's ``keypoints_m`` (21, 3), the hand ends
    at the wrist: surface points on the forearm's side of the plane through
    the wrist keypoint normal to the palm's axis (wrist to middle MCP) are
    left out, as the tracker's model ends there (a random hand's surface
    runs on 2-4 cm into the forearm).
    """
    mask = (hand_depth_m > 0) & (np.abs(scene_depth_m - hand_depth_m) <= tolerance_m)
    if intrinsics is None or keypoints_m is None:
        return mask
    v, u = np.nonzero(mask)
    points = intrinsics.backproject(u.astype(np.float64), v.astype(np.float64), hand_depth_m[v, u].astype(np.float64))
    forearm = (points - keypoints_m[0]) @ (keypoints_m[9] - keypoints_m[0]) < 0
    mask[v[forearm], u[forearm]] = False
    return mask


def read_true_mask(session_dir: str | Path, index: int) -> np.ndarray | None:
    """The true hand mask (H, W) bool of frame ``index`` of a synthetic session, None when it has none.

    ``mask/NNNNNN.png`` (8-bit, 255 = hand) is an optional extra of synthetic
    sessions: what a hand-isolation stage is measured against (IoU).
    """
    path = Path(session_dir) / MASK_DIR / f"{int(index):06d}.png"
    if not path.exists():
        return None
    mask = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if mask is None or mask.ndim != 2:
        raise SessionError(f"{path.name}: not an 8-bit single-channel mask", path.parent)
    return mask > 127


def _clear_of(poses: np.ndarray, obstacles, away: np.ndarray, surface: Callable) -> tuple[np.ndarray, np.ndarray]:
    """``poses`` (N, 23) with each frame's hand moved along ``away`` (3,) just out of the ``obstacles``
    (ellipsoids: centre, radii m) it would enter (:func:`~handtrack_cli.synth.random_scene.contact_shift`),
    and the shifts (N,) m; ``surface(pose)`` gives the posed hand's surface points (P, 3) m. Frames clear of
    them are unchanged."""
    direction = np.asarray(away, dtype=np.float64) / np.linalg.norm(away)
    shift = np.array([contact_shift(surface(pose), direction, obstacles) for pose in poses])  # a loop over frames
    out = np.array(poses, dtype=np.float64, copy=True)
    out[shift > 0, POS] += shift[shift > 0, None] * direction
    return out, shift


def synthesize(out: str | Path, motion: str, frames: int, seed: int, *, hand_scale: float = 1.0,
               handedness: str | None = None, noise: str = "kinect", fps: float = 30.0,
               size: tuple[int, int] = (640, 480), distance_m: float = 0.6, hand_config=None,
               backend: str = "osmesa", layout: SceneLayout = SceneLayout(),
               kinect: KinectNoise = KinectNoise(), overwrite: bool = False,
               progress: Callable | None = None, hand_shape: str = "model", scene: str = "default",
               scene_spec=None, hand_seed: int | None = None) -> SynthResult:
    """Render a synthetic session of ``motion`` into ``out`` with ``ground_truth.h5``.

    ``frames`` at ``fps``; ``seed`` fixes the random motion and the noise (the
    same arguments give the same files); ``size`` (W, H) pixels with the Kinect
    v1 field of view; ``distance_m`` the depth of the hand's centre in the first
    frame (0.4-0.8 m); ``hand_config`` a :class:`~handtrack_cli.config.HandConfig`
    (its scale and handedness are replaced by ``hand_scale`` and
    ``handedness``). ``progress(iterable, total)`` wraps the loop over frames.
    Frames are written as they are rendered; the ground truth of every frame
    written is saved even if the run is interrupted.

    ``hand_shape``: ``model`` renders the tracker's 37 primitives (ground truth
    with poses); ``random`` a :class:`~handtrack_cli.synth.hand_shape.RandomHand` of
    ``hand_seed`` (default ``seed``; ``hand_scale`` is then ignored: the scale
    is drawn), whose ground truth is its own skeleton's keypoints (no poses:
    formats.md 3 keeps poses for the project's own hand model).
    ``scene``: ``default`` today's kind layout; ``random`` a
    :class:`~handtrack_cli.synth.random_scene.SceneSpec` (``scene_spec``, or drawn
    from ``seed``): skin tone, exposure and colour cast, face, forearm,
    distractor, starting pose and side. ``handedness`` None = right for the
    default scene, the spec's for a random one.

    Besides the session, writes ``mask/NNNNNN.png`` (8-bit, 255 where the
    hand is the visible surface, :func:`true_hand_mask`) and ``synth.json``
    (what was drawn).
    """
    from ..render.shaded import ShadedRenderer  # OpenGL only when rendering

    _check(motion in MOTIONS, f"unknown motion {motion!r} (choose from {', '.join(MOTIONS)})")
    _check(noise in NOISE_MODELS, f"unknown noise model {noise!r} (choose from {', '.join(NOISE_MODELS)})")
    _check(hand_shape in HAND_SHAPES, f"unknown hand shape {hand_shape!r} (choose from {', '.join(HAND_SHAPES)})")
    _check(scene in SCENES, f"unknown scene {scene!r} (choose from {', '.join(SCENES)})")
    _check(isinstance(frames, int) and frames >= 1, f"frames must be a positive integer, got {frames!r}")
    _check(fps > 0 and np.isfinite(fps), f"fps must be positive, got {fps!r}")
    _check(0.5 <= hand_scale <= 1.6, f"hand scale {hand_scale!r} is not a human hand (want 0.5..1.6)")
    _check(handedness in (None, "right", "left"), f"handedness must be 'right' or 'left', got {handedness!r}")
    _check(0.4 <= distance_m <= 0.8, f"distance {distance_m!r} m outside the tracking range 0.4..0.8 m")
    width, height = size
    _check(64 <= width <= 1920 and 48 <= height <= 1440, f"image size {width}x{height} outside 64x48..1920x1440")
    out = Path(out)
    if (out / "session.json").exists():
        if not overwrite:
            raise SessionError("already holds a session (choose another directory or --overwrite)", out)

    spec = None
    if scene == "random":
        spec = scene_spec if scene_spec is not None else draw_scene(seed)
        if handedness is not None and handedness != spec.handedness:
            spec = dataclasses.replace(spec, handedness=handedness)
        handedness = spec.handedness
    handedness = handedness or "right"
    hand_cfg = dataclasses.replace(hand_config or HandConfig(), hand_scale=float(hand_scale), handedness=handedness)
    model = HandModel.from_config(hand_cfg)
    hand = RandomHand(seed if hand_seed is None else int(hand_seed), handedness) if hand_shape == "random" else None
    skeleton = hand.skeleton if hand is not None else model
    mirror = -1.0 if handedness == "left" else 1.0
    intr = intrinsics_for_size(width, height)
    motion_rng = np.random.default_rng([seed, 0])
    noise_rng = np.random.default_rng([seed, 1])

    p0 = open_pose(skeleton, distance_m, intr, width, height)
    if spec is not None:
        p0 = start_pose(p0, spec.start, skeleton, mirror)
    poses = motion_poses(motion, frames, fps, p0, skeleton, motion_rng, mirror)
    centre0 = (hand.keypoints(poses[:1]) if hand is not None else model.forward(poses[:1]).keypoints)[0].mean(axis=0)
    head = (head_centre(spec, centre0, layout.head_centre_m, mirror) if spec is not None
            else _mirror(layout.head_centre_m, mirror))
    obstacles = [(head, layout.head_radii_m), (head + np.asarray(layout.hair_offset_m), layout.hair_radii_m)]
    if spec is not None and spec.distractor == "ball":
        obstacles.append((ball_centre(centre0, mirror), (BALL_RADIUS_M,) * 3))
    surface = ((lambda pose: hand.posed_mesh(pose).vertices) if hand is not None
               else (lambda pose: model.mesh(pose, resolution=1).vertices))
    poses, contact = _clear_of(poses, obstacles, centre0 - head, surface)
    if hand is not None:
        keypoints, transforms = hand.keypoints(poses), None
    else:
        kinematics = model.forward(poses)
        keypoints, transforms = kinematics.keypoints, kinematics.primitive_transforms
    if spec is not None:
        tone = np.asarray(spec.skin_rgb, dtype=np.float64)
        layout = dataclasses.replace(layout, hand_rgb=tuple(int(c) for c in tone),
                                     face_rgb=tuple(int(c) for c in np.round(tone * 0.96)),
                                     head_centre_m=tuple(float(c) for c in _mirror(head, mirror)),  # mirrored back
                                     bare_wrist_m=1.0 if spec.forearm == "bare" else layout.bare_wrist_m)
    elbow = p0[POS] + _mirror(layout.elbow_offset_m, mirror)
    source = (f"handtrack {__version__} synth: motion={motion} frames={frames} seed={seed} fps={fps:g} "
              f"hand_scale={hand_scale if hand is None else hand.scale:g} handedness={handedness} noise={noise} "
              f"size={width}x{height} distance={distance_m:g}m hand_shape={hand_shape}"
              + (f" hand_seed={hand.seed}" if hand is not None else "")
              + (f" scene=random({spec.label()})" if spec is not None else " scene=default"))

    renderer = ShadedRenderer(width, height, intr, backend=backend)
    written = 0
    try:
        light = SCENE_LIGHT if spec is not None else 2.0
        gain = light_gain(renderer, light)
        hand_rgb = _unit_rgb(layout.hand_rgb, gain)
        static = scene_meshes(layout, mirror, gain)
        if spec is not None and spec.distractor == "ball":
            static.append((ball_mesh(spec, centre0, mirror), _unit_rgb(layout.hand_rgb, gain), np.eye(4)))
        elif spec is not None and spec.distractor == "other-hand":
            other_side = "left" if handedness == "right" else "right"
            other = RandomHand((seed if hand_seed is None else int(hand_seed)) + 7919, other_side)
            other_pose = named_pose("open-palm" if seed % 2 else "fist", other_hand_place(centre0, mirror))
            static.append((other.posed_mesh(other_pose), hand_rgb, np.eye(4)))
        info = {"format": "handtrack-synth", "version": SYNTH_VERSION, "source": source, "hand_shape": hand_shape,
                "hand": hand.describe() if hand is not None else {"shape": "model", "hand_scale": float(hand_scale),
                                                                  "handedness": handedness},
                "scene": spec.to_dict() if spec is not None else {"scene": "default"},
                "mask": f"{MASK_DIR}/NNNNNN.png: 8-bit, 255 where the hand (wrist to fingertips, no forearm) is the "
                        "visible surface; it ends at the plane through the wrist keypoint normal to the line from "
                        "the wrist to the middle finger's MCP",
                "contact": {"frames_moved": int(np.count_nonzero(contact)), "max_shift_m": float(contact.max()),
                            "rule": "a hand that would enter the face or the ball is moved out along the line from "
                                    "the face to the first frame's hand, to touch it"}}
        with SessionWriter(out, width, height, intr, fps=fps, device="synthetic", notes=source,
                           overwrite=overwrite) as writer:
            (out / SYNTH_INFO).write_text(json.dumps(info, indent=1, default=float))
            indices = range(frames)
            for i in (progress(indices, total=frames) if progress else indices):
                extra = static + forearm_meshes(poses[i], elbow, layout, gain)
                if hand is not None:
                    hand_item = (hand.posed_mesh(poses[i]), hand_rgb, np.eye(4))
                    rgb, z = renderer.render(None, None, extra=extra + [hand_item], light=light)
                    _, z_hand = renderer.render(None, None, extra=[hand_item], light=light)
                else:
                    rgb, z = renderer.render(model, transforms[i], hand_rgb, extra=extra, light=light)
                    _, z_hand = renderer.render(model, transforms[i], hand_rgb, light=light)
                if spec is not None:
                    rgb = sensor_colour(rgb, spec.gains)
                if noise == "kinect":
                    depth = kinect_depth(z, intr, noise_rng, kinect)
                    rgb = sensor_rgb(rgb, noise_rng, kinect.rgb_sigma)
                else:
                    depth = exact_depth(z)
                writer.write(rgb, depth, timestamp_s=i / fps)
                _write_mask(out, i, true_hand_mask(z, z_hand, intrinsics=intr, keypoints_m=keypoints[i]))
                written += 1
                if written % 10 == 0:
                    writer.flush()
    finally:
        if written:
            write_ground_truth(out / "ground_truth.h5", np.arange(written), keypoints[:written],
                               poses[:written] if hand is None else None, source=source)
        close = getattr(renderer, "close", None)
        if close:
            close()
    return SynthResult(out, written, poses, keypoints, source, hand, spec)
