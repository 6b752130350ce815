"""``handtrack model``: export the posed hand mesh and keypoints, describe the model."""

from __future__ import annotations

import json
import math
from pathlib import Path

import click
import numpy as np

from ..errors import HandtrackError
from ..model.hand import HandModel
from ..pose import (
    DIP_PER_PIP,
    FINGERS,
    KEYPOINT_NAMES,
    NAMED_POSES,
    POSE_NAMES,
    POSE_UNITS,
    named_pose,
    parse_pose_vector,
    project_to_pose_space,
)
from ._common import build_config, config_option, echo, emit_json

MESH_FORMATS = {".ply": "ply", ".obj": "obj", ".glb": "glb", ".stl": "stl"}


def _model(config_path: Path | None, hand_scale: float | None, left: bool) -> HandModel:
    overrides = {"hand.hand_scale": hand_scale, "hand.handedness": "left" if left else None}
    return HandModel.from_config(build_config(config_path, overrides).hand)


@click.group("model")
def model_group():
    """The hand model: posed mesh export and a description of its pose layout and dimensions."""


@model_group.command("export")
@click.option("--pose", "pose_name", type=click.Choice(NAMED_POSES), help="A named pose (default open-palm).")
@click.option("--pose-vector", help='23 numbers "qx qy qz qw tx ty tz" + 16 angles (rad), formats.md 2.')
@click.option("--hand-scale", type=float, help="Global scale of every dimension (default: configuration, 1).")
@click.option("--left", is_flag=True, help="A left hand (the mirror image of the right).")
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="Mesh file; the format is taken from the extension: .ply, .obj, .glb, .stl.")
@click.option("--keypoints", "keypoints_path", type=click.Path(dir_okay=False, path_type=Path),
              help='Also write the 21 keypoints as JSON {"names": [...], "keypoints_m": [[x, y, z], ...]}.')
@config_option
def export_command(pose_name, pose_vector, hand_scale, left, output, keypoints_path, config_path):
    """Write the posed hand as a triangle mesh in the camera frame (metres).

    Pose vectors outside the joint limits are projected into the pose space
    (angles clamped, quaternion normalised) and a note says so.
    """
    if pose_name and pose_vector:
        raise HandtrackError("give either --pose or --pose-vector, not both")
    if hand_scale is not None and not (math.isfinite(hand_scale) and hand_scale > 0):
        raise HandtrackError(f"--hand-scale must be > 0, got {hand_scale}")
    fmt = MESH_FORMATS.get(output.suffix.lower())
    if fmt is None:
        raise HandtrackError(f"unknown mesh format {output.suffix or '(no extension)'!r}; "
                             f"use one of {', '.join(MESH_FORMATS)}", output)
    if keypoints_path is not None and keypoints_path.suffix.lower() != ".json":
        raise HandtrackError("the keypoints file must end in .json", keypoints_path)
    for path in (output, keypoints_path):
        if path is not None and not path.resolve().parent.is_dir():
            raise HandtrackError("the folder to write into does not exist", path)
    model = _model(config_path, hand_scale, left)
    pose = parse_pose_vector(pose_vector) if pose_vector else named_pose(pose_name or "open-palm")
    valid = project_to_pose_space(pose, model)
    if not np.allclose(valid, pose, atol=1e-9):
        echo("note: the pose was outside the pose space; angles clamped to their limits, quaternion normalised")
    mesh = model.mesh(valid)
    try:
        mesh.export(output, file_type=fmt)
    except OSError as e:
        raise HandtrackError(f"cannot write the mesh ({e.strerror or e})", output) from None
    echo(f"wrote {output} ({len(mesh.faces)} triangles, {model.handedness} hand)")
    if keypoints_path is not None:
        kp = model.forward(valid).keypoints[0]
        data = {"names": list(KEYPOINT_NAMES), "keypoints_m": kp.round(7).tolist(),
                "pose": valid.tolist(), "pose_names": list(POSE_NAMES), "handedness": model.handedness}
        try:
            keypoints_path.write_text(json.dumps(data, indent=1) + "\n")
        except OSError as e:
            raise HandtrackError(f"cannot write the keypoints ({e.strerror or e})", keypoints_path) from None
        echo(f"wrote {keypoints_path} (21 keypoints, metres, camera frame)")


@model_group.command("info")
@click.option("--hand-scale", type=float, help="Global scale of every dimension.")
@click.option("--left", is_flag=True, help="Describe the left (mirrored) hand.")
@click.option("--json", "as_json", is_flag=True, help="Machine-readable output (the poses.h5 hand_model JSON).")
@config_option
def info_command(hand_scale, left, as_json, config_path):
    """The pose vector's layout with its limits, and the hand's dimensions."""
    if hand_scale is not None and not (math.isfinite(hand_scale) and hand_scale > 0):
        raise HandtrackError(f"--hand-scale must be > 0, got {hand_scale}")
    model = _model(config_path, hand_scale, left)
    if as_json:
        emit_json({**model.to_dict(), "pose_names": list(POSE_NAMES), "keypoint_names": list(KEYPOINT_NAMES),
                   "segment_lengths_m": model.segment_lengths()})
        return
    d = model.dimensions
    click.echo(f"hand model   {model.source}: {d['name']}")
    click.echo(f"             {model.handedness} hand, hand_scale {model.hand_scale:g}, finger scales "
               + ", ".join(f"{f} {s:g}" for f, s in model.finger_scales.items()))
    click.echo(f"             hand length {d['hand_length_mm'] * model.hand_scale:.1f} mm, "
               f"breadth {d['hand_breadth_mm'] * model.hand_scale:.1f} mm; 37 primitives "
               f"({int(np.sum(model.primitive_kind == 0))} spheres, {int(np.sum(model.primitive_kind == 1))} "
               "cylinders) on a 38-node tree")
    click.echo("")
    click.echo("pose vector (23 numbers; DIP = 2/3 PIP is not a parameter)")
    click.echo(f"  {'idx':>3}  {'name':<15} {'unit':<4} {'lower':>10} {'upper':>10}")
    for i, (name, unit) in enumerate(zip(POSE_NAMES, POSE_UNITS)):
        lo, hi = model.lower[i], model.upper[i]
        if unit == "rad":
            limits = f"{math.degrees(lo):9.1f}° {math.degrees(hi):9.1f}°"
        elif math.isinf(lo):
            limits = f"{'-inf':>10} {'inf':>10}"
        else:
            limits = f"{lo:10g} {hi:10g}"
        click.echo(f"  {i:3d}  {name:<15} {unit or '-':<4} {limits}")
    click.echo(f"  DIP flexion = {DIP_PER_PIP:.4f} x PIP flexion (eq. 3.15)")
    click.echo("")
    click.echo("segments (joint centre to joint centre, tip = far end of the last segment), mm")
    lengths = model.segment_lengths()
    for f in FINGERS:
        names = ("wrist-CMC", "metacarpal", "proximal", "distal") if f == "thumb" else \
            ("wrist-MCP", "proximal", "middle", "distal")
        radii = (d["thumb"] if f == "thumb" else d["fingers"][f])["radii_mm"]
        click.echo(f"  {f:<7} " + "  ".join(f"{n} {v * 1e3:5.1f}" for n, v in zip(names, lengths[f]))
                   + "   radii " + " ".join(f"{r * model.hand_scale:.1f}" for r in radii))
    t = d["thumb"]
    click.echo(f"  thumb rest: abduction {t['rest_abduction_deg']:g}°, palmar {t['rest_palmar_deg']:g}°, "
               f"torsion {t['torsion_deg']:g}°")


COMMANDS = [model_group]
