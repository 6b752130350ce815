"""``handtrack segment``: what the tracker will see of each frame (skin classes, S_O, D_O)."""

from __future__ import annotations

from pathlib import Path

import click
import cv2
import numpy as np

from ..analysis.overlay import depth_image
from ..config import ISOLATIONS
from ..io.frames import select_frames
from ..io.session import BadFrame, Frame, Session
from ..landmarks import network_picture
from ..observe.segment import Observation, Segmenter
from ..observe.skin_model import SkinModel
from ._common import build_config, config_option, echo, guard_output, progress

SHEET_FRAMES = 8
THUMB_W = 240


def write_observation(out: Path, index: int, obs: Observation) -> None:
    """``skin/``, ``mask/`` and ``depth/`` PNGs of one frame (0/128/255, 0/255, uint16 mm)."""
    name = f"{index:06d}.png"
    for sub, image in (("skin", obs.skin), ("mask", obs.mask.astype(np.uint8) * 255),
                       ("depth", np.round(obs.depth_mm).astype(np.uint16))):
        path = out / sub / name
        if not cv2.imwrite(str(path), image):
            raise OSError(f"{path}: could not write")


#: The contact sheet's columns, left to right.
SHEET_COLUMNS = ("frame + S_O", "depth candidate", "adapted skin", "final S_O", "D_O")


def _label(tile: np.ndarray, text: str, row: int = 1) -> None:
    cv2.putText(tile, text, (4, 14 * row), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA)


def sheet_tile(frame: Frame, obs: Observation, index: int, depth_range_m: tuple[float, float],
               network_view: np.ndarray | None = None) -> np.ndarray:
    """One contact-sheet row (BGR), the stages of :data:`SHEET_COLUMNS`: the frame (without colour, its
    depth in grey: white at ``depth_range_m``'s near end, metres) with S_O outlined; the depth candidate in
    green over the grey depth, with its working range; the skin classes of the adapted model (black when
    no colour was classified), or ``network_view`` (H, W, 3) RGB when given (a frame without colour: what
    the landmark network is shown, :func:`~handtrack_cli.landmarks.network_picture`); the final S_O (white;
    red: candidate pixels that skin took out) and how it was made; D_O in colour."""
    h, w = obs.skin.shape
    th = max(1, round(THUMB_W * h / w))
    grey = depth_image(frame.depth, 1e3 * depth_range_m[0], 1e3 * depth_range_m[1])  # RGB, near white
    picture = cv2.cvtColor(frame.rgb if frame.rgb is not None else grey, cv2.COLOR_RGB2BGR)
    contours, _ = cv2.findContours(obs.mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    cv2.drawContours(picture, contours, -1, (0, 255, 0), max(1, w // 160))
    cand = grey[..., ::-1].copy()
    if obs.candidate is not None:
        cand[obs.candidate] = (0.4 * cand[obs.candidate] + (0, 150, 0)).astype(np.uint8)
    skin = cv2.cvtColor(obs.skin, cv2.COLOR_GRAY2BGR) if network_view is None else network_view[..., ::-1]
    final = np.zeros((h, w, 3), np.uint8)
    final[obs.mask] = 255
    if obs.candidate is not None:
        final[obs.candidate & ~obs.mask] = (0, 0, 200)
    d = obs.depth_mm
    valid = d > 0
    depth = np.zeros((h, w, 3), np.uint8)
    if valid.any():
        lo, hi = float(d[valid].min()), float(d[valid].max())
        scaled = np.clip((d - lo) / max(hi - lo, 1.0) * 255, 0, 255).astype(np.uint8)
        depth = cv2.applyColorMap(255 - scaled, cv2.COLORMAP_JET)
        depth[~valid] = 0
    tiles = [cv2.resize(t, (THUMB_W, th), interpolation=cv2.INTER_AREA)
             for t in (picture, cand, skin, final, depth)]
    status = "hand" if obs.hand_found else obs.reason or "no hand"
    _label(tiles[0], f"{index:06d} {status}")
    names = list(SHEET_COLUMNS[1:])
    if network_view is not None:
        names[1] = "network's view (depth)"
    for tile, name in zip(tiles[1:], names):
        _label(tile, name)
    if obs.range_m is not None:
        _label(tiles[1], f"range {obs.range_m[0]:.2f}-{obs.range_m[1]:.2f} m", 2)
    _label(tiles[3], {"refined": "candidate & skin", "depth": "depth alone", "skin": "skin blobs"}.get(
        obs.colour, obs.colour), 2)
    return np.hstack(tiles)


@click.command("segment")
@click.argument("session", type=click.Path(path_type=Path))
@click.option("-o", "--output", type=click.Path(file_okay=False, path_type=Path), required=True,
              help="Output folder: skin/, mask/, depth/ PNGs per frame and contact_sheet.png.")
@click.option("--skin", "skin_path", type=click.Path(dir_okay=False, path_type=Path),
              help="Skin model JSON (default: the configuration's, else the packaged table B.1 c).")
@click.option("--start", type=click.IntRange(min=0), default=0, show_default=True, help="First frame.")
@click.option("--end", type=click.IntRange(min=0), default=None, help="Stop before this frame (default: all).")
@click.option("--isolation", type=click.Choice(ISOLATIONS), default=None,
              help="segment.isolation: depth candidate refined by skin (default), depth alone, or 2D skin blobs "
                   "(needs colour).")
@config_option
def segment_command(session, output, skin_path, start, end, isolation, config_path):
    """Write the observation O = (S_O, D_O) of every frame of SESSION, as the tracker sees it.

    Per frame: skin/NNNNNN.png (0 non-skin, 128 weak, 255 strong),
    mask/NNNNNN.png (S_O, 0/255) and depth/NNNNNN.png (D_O, uint16 mm); plus
    contact_sheet.png (per row: the frame with S_O, the depth candidate, the
    adapted skin classes, the final S_O, D_O). Each frame's blob choice and
    depth filter use the hand centre observed in the previous frame (none
    after a frame without a hand). A depth-only session is isolated from
    depth alone (its skin/ PNGs are black); its sheet shows, instead of the
    skin, what the landmark network is shown (the shaded depth).
    """
    cfg = build_config(config_path, {"skin.model": str(skin_path) if skin_path else None,
                                     "segment.isolation": isolation})
    s = Session(session)
    guard_output(output, None, s.path, skin_path, config_path)
    if cfg.segment.isolation == "skin":
        s.require_colour("segment.isolation = 'skin' (skin classes)")
    frames = select_frames(len(s), start, end, path=s.path)
    start, end = frames.start, frames.stop
    seg = Segmenter.from_config(cfg, SkinModel.from_config(cfg.skin))
    for sub in ("skin", "mask", "depth"):
        (output / sub).mkdir(parents=True, exist_ok=True)
    indices = list(range(start, end))
    sheet_at = set(np.linspace(start, end - 1, min(SHEET_FRAMES, len(indices))).round().astype(int).tolist()) \
        if indices else set()
    rows, bad, found = [], [], 0
    previous = None
    for item in progress(s.frames(indices), total=len(indices), desc="segmenting"):
        if isinstance(item, BadFrame):
            bad.append(item)
            previous = None
            continue
        obs = seg.observe(item, s.intrinsics, previous)
        previous = obs.centroid_m if obs.hand_found else None
        found += obs.hand_found
        write_observation(output, item.index, obs)
        if item.index in sheet_at:
            view = None  # without colour, what the landmark network is shown (None with the depth picture off)
            if item.rgb is None and cfg.landmarks.enabled and obs.hand_found:
                view = network_picture(cfg.landmarks, s.intrinsics, None, item.depth, obs.mask)
            rows.append(sheet_tile(item, obs, item.index, (cfg.segment.depth_min_m, cfg.segment.depth_max_m),
                                   view))
    if rows:
        sheet = output / "contact_sheet.png"
        if not cv2.imwrite(str(sheet), np.vstack(rows)):
            raise OSError(f"{sheet}: could not write")
    echo(f"segmented    {len(indices) - len(bad)} frames of {s.path} into {output}")
    echo(f"hand found   {found} frames, no hand in {len(indices) - len(bad) - found}")
    for b in bad:
        click.echo(f"handtrack: warning: bad frame {b.index:6d} skipped: {b.path}: {b.reason}", err=True)


COMMANDS = [segment_command]
