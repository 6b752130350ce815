"""``handtrack synth``: a synthetic RGB-D session with exact ground truth (issue 8)."""

from __future__ import annotations

from pathlib import Path

import click

from ..synth import HAND_SHAPES, MOTIONS, NOISE_MODELS, SCENES, synthesize
from ._common import build_config, config_option, echo, parse_size, progress


def _size(ctx, param, value: str) -> tuple[int, int]:
    return parse_size(value, (64, 48), (1920, 1440))


@click.command("synth")
@click.argument("out", type=click.Path(file_okay=False, path_type=Path))
@click.option("--motion", type=click.Choice(MOTIONS), required=True,
              help="wave, fist, rotate (palm to edge-on and back), pinch, count (fingers one by one), "
                   "static (for jitter) or random (smooth random walk in the pose space).")
@click.option("--frames", type=click.IntRange(min=1), required=True, help="Number of frames.")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True, help="Seed of the random motion and the noise.")
@click.option("--hand-scale", type=click.FloatRange(0.5, 1.6), default=None,
              help="Global scale of the hand (default: the configuration's hand.hand_scale, 1).")
@click.option("--left", is_flag=True, help="A left hand (the mirror image; the person stands on the other side).")
@click.option("--noise", type=click.Choice(NOISE_MODELS), default="kinect", show_default=True,
              help="kinect: shadows, z^2 noise, quantisation, holes; none: exact depth in mm.")
@click.option("--fps", type=click.FloatRange(min=1.0, max=240.0), default=30.0, show_default=True,
              help="Frame rate (motions keep real-time speeds).")
@click.option("--size", default="640x480", show_default=True, callback=_size, metavar="WxH",
              help="Image size; the Kinect v1 field of view is kept.")
@click.option("--distance", "distance_m", type=click.FloatRange(0.4, 0.8), default=0.6, show_default=True,
              help="Depth of the hand's centre in the first frame, metres.")
@click.option("--backend", type=click.Choice(["osmesa", "egl"]), default=None,
              help="OpenGL platform (default: the configuration's render.backend).")
@click.option("--hand-shape", type=click.Choice(HAND_SHAPES), default="model", show_default=True,
              help="model: the tracker's own 37 primitives; random: a hand drawn from --seed that is not the "
                   "model (bone lengths, thickness, scale, DIP/PIP coupling, a smooth skinned surface).")
@click.option("--scene", type=click.Choice(SCENES), default="default", show_default=True,
              help="default: the kind layout; random: skin tone, exposure and colour cast, face beside/behind/"
                   "touching, sleeve or bare forearm, other hand or a skin-coloured ball, starting pose and side "
                   "drawn from --seed (--left forces a left hand).")
@click.option("--overwrite", is_flag=True, help="Replace a session already in OUT.")
@config_option
def synth_command(out, motion, frames, seed, hand_scale, left, noise, fps, size, distance_m, backend, hand_shape,
                  scene, overwrite, config_path):
    """Render a synthetic session of a hand MOTION into OUT, with ground_truth.h5
    (21 keypoints and the 23-number pose of every frame). The hand starts
    open, palm to the camera, centred, DISTANCE from the camera, in front of
    a person (face, torso, sleeved forearm) and a wall."""
    cfg = build_config(config_path, {"hand.hand_scale": hand_scale,
                                     "hand.handedness": "left" if left else None,
                                     "render.backend": backend})
    handedness = cfg.hand.side if (scene == "default" or left) else None
    result = synthesize(out, motion, frames, seed, hand_scale=cfg.hand.hand_scale, handedness=handedness,
                        noise=noise, fps=fps, size=size, distance_m=distance_m, hand_config=cfg.hand,
                        backend=cfg.render.backend, overwrite=overwrite, hand_shape=hand_shape, scene=scene,
                        progress=lambda it, total: progress(it, total=total, desc="synth"))
    echo(f"wrote {result.path} ({result.frames} frames of {motion}, {size[0]}x{size[1]}, noise {noise}) "
         f"with {result.path / 'ground_truth.h5'}")
    if result.hand is not None:
        echo(f"random hand: scale {result.hand.scale:.2f} (track with --hand-scale {result.hand.tracker_hand_scale:g}), "
             f"DIP/PIP {result.hand.dip_per_pip:.2f}")
    if result.scene is not None:
        echo(f"random scene: {result.scene.label()}")


COMMANDS = [synth_command]
