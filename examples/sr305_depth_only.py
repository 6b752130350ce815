"""The depth-only path on the real RealSense SR305 frames: writes docs/sr305-depth-only.png and
docs/sr305-depth-landmarks.png.

Usage: ``python examples/sr305_depth_only.py [SR305_DIR] [OUT_PNG]`` (defaults: ``../shared/data/sr305-depth``
beside the clone, ``docs/sr305-depth-only.png``; the landmarks' sheet goes beside it). Per frame, the first
sheet: the depth in grey, the depth-first hand candidate in green (arm and body cut away), the wrist cut as a
red line. The second: what the landmark network sees of the frame without colour (the shaded depth, the
background beyond the hand black, blacked out off the hand) and the 21 landmarks it found, with their
presence. Repo code only; the second sheet needs the landmark model (``make setup``).
"""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np

from handtrack_cli.analysis import depth_image, draw_skeleton
from handtrack_cli.camera import Intrinsics
from handtrack_cli.config import Config
from handtrack_cli.io import Frame
from handtrack_cli.landmarks import LandmarkStage, network_picture
from handtrack_cli.observe import Segmenter, SkinModel, hand_candidate

REPO = Path(__file__).resolve().parents[1]
#: The SR305's camera (its readme.txt): fx = fy = 476.007 px, principal point (313.683, 242.755); 0.125 mm units.
SR305_INTRINSICS = Intrinsics(476.007, 476.007, 313.683, 242.755)


def _frames(src: Path):
    """(path, depth (H, W) uint16 mm) of the SR305 frames, in recording order (stored in 0.125 mm units)."""
    for path in sorted(src.glob("*/*.png"), key=lambda p: (p.parent.name, int(p.stem))):
        raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        yield path, (raw.astype(np.float64) * 0.125 + 0.5).astype(np.uint16)


def _sheet(tiles: list[np.ndarray], columns: int, out: Path) -> None:
    while len(tiles) % columns:
        tiles.append(np.zeros_like(tiles[0]))
    sheet = np.vstack([np.hstack(tiles[i:i + columns]) for i in range(0, len(tiles), columns)])
    out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out), sheet):
        raise SystemExit(f"{out}: could not write")
    print(f"wrote {out} ({len([t for t in tiles if t.any()])} frames)")


def _tile(image_bgr: np.ndarray, label: str, thumb: int) -> np.ndarray:
    tile = cv2.resize(image_bgr, (thumb, thumb * image_bgr.shape[0] // image_bgr.shape[1]), interpolation=cv2.INTER_AREA)
    cv2.putText(tile, label, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
    return tile


def main(src: Path, out: Path, columns: int = 5, thumb: int = 208) -> None:
    cfg = Config()
    tiles = []
    for path, depth in _frames(src):
        cand = hand_candidate(depth, SR305_INTRINSICS, cfg.candidate, (cfg.segment.depth_min_m, cfg.segment.depth_max_m))
        tile = depth_image(depth, 1e3 * cfg.segment.depth_min_m, 1e3 * cfg.segment.depth_max_m)[..., ::-1].copy()
        tile[cand.mask] = (0.35 * tile[cand.mask] + (0, 165, 0)).astype(np.uint8)
        if cand.wrist is not None and cand.wrist.cut:
            # the cut line: through the cut point, across the hand's axis, drawn at the hand's depth
            z = float(cand.centre_m[2])
            p = np.array([*cand.wrist.point_m, z])
            across = np.array([-cand.wrist.direction[1], cand.wrist.direction[0], 0.0]) * 0.05
            a, b = SR305_INTRINSICS.project(np.stack([p - across, p + across]))
            cv2.line(tile, tuple(int(x) for x in a), tuple(int(x) for x in b), (0, 0, 255), 3)
        label = f"{path.parent.name[-6:]}/{path.stem}: {cand.area_m2 * 1e4:.0f} cm2" if cand.found else "no hand"
        tiles.append(_tile(tile, label, thumb))
    _sheet(tiles, columns, out)
    landmarks_sheet(src, out.with_name("sr305-depth-landmarks.png"), cfg, columns, thumb)


def _square(image: np.ndarray) -> np.ndarray:
    """The square of ``image`` around what is not black in it, black where it leaves the image."""
    c0, r0, bw, bh = cv2.boundingRect(image.any(axis=2).view(np.uint8))
    r1, c1 = r0 + bh, c0 + bw
    side = max(r1 - r0, c1 - c0)
    top, left = (r0 + r1 - side) // 2, (c0 + c1 - side) // 2
    out = np.zeros((side, side, 3), image.dtype)
    h, w = image.shape[:2]
    rs, cs = slice(max(0, top), min(h, top + side)), slice(max(0, left), min(w, left + side))
    out[rs.start - top:rs.stop - top, cs.start - left:cs.stop - left] = image[rs, cs]
    return out


def landmarks_sheet(src: Path, out: Path, cfg: Config, columns: int, thumb: int) -> None:
    """Each frame's depth picture as the network saw it, with the landmarks found on it."""
    segmenter = Segmenter(SkinModel.from_config(cfg.skin), cfg.segment)
    stage = LandmarkStage(cfg.landmarks, SR305_INTRINSICS)
    tiles = []
    for path, depth in _frames(src):
        obs = segmenter.observe(Frame(0, None, depth), SR305_INTRINSICS)
        picture = np.zeros((thumb, thumb, 3), np.uint8)
        label = f"{path.parent.name[-6:]}/{path.stem}: no hand"
        if obs.hand_found:
            picture = network_picture(cfg.landmarks, SR305_INTRINSICS, None, depth, obs.mask)
            stage.reset()
            flm = stage.observe(None, depth, obs.mask, 0.19)
            if flm is not None:
                draw_skeleton(picture, flm.uv, thickness=2)
                label = f"{path.parent.name[-6:]}/{path.stem}: presence {flm.presence:.2f}"
            picture = _square(picture)
        tiles.append(_tile(picture[..., ::-1].copy(), label, thumb))
    _sheet(tiles, columns, out)


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else REPO.parent / "shared" / "data" / "sr305-depth",
         Path(sys.argv[2]) if len(sys.argv) > 2 else REPO / "docs" / "sr305-depth-only.png")
