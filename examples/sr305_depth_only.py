"""The depth-only hand isolation on the real RealSense SR305 frames: writes docs/sr305-depth-only.png.

Usage: ``python examples/sr305_depth_only.py [SR305_DIR] [OUT_PNG]`` (defaults: ``../shared/data/sr305-depth``
beside the clone, ``docs/sr305-depth-only.png``). Per frame: the depth in grey, the depth-first hand
candidate in green (arm and body cut away), the wrist cut as a red line. Repo code only.
"""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np

from handtrack_cli.analysis import depth_image
from handtrack_cli.camera import Intrinsics
from handtrack_cli.config import Config
from handtrack_cli.observe import hand_candidate

REPO = Path(__file__).resolve().parents[1]
#: The SR305's camera (its readme.txt): fx = fy = 476.007 px, principal point (313.683, 242.755); 0.125 mm units.
SR305_INTRINSICS = Intrinsics(476.007, 476.007, 313.683, 242.755)


def main(src: Path, out: Path, columns: int = 5, thumb: int = 208) -> None:
    cfg = Config()
    tiles = []
    for path in sorted(src.glob("*/*.png"), key=lambda p: (p.parent.name, int(p.stem))):
        raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        depth = (raw.astype(np.float64) * 0.125 + 0.5).astype(np.uint16)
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
        tile = cv2.resize(tile, (thumb, thumb * tile.shape[0] // tile.shape[1]), interpolation=cv2.INTER_AREA)
        cv2.putText(tile, label, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
        tiles.append(tile)
    while len(tiles) % columns:
        tiles.append(np.zeros_like(tiles[0]))
    sheet = np.vstack([np.hstack(tiles[i:i + columns]) for i in range(0, len(tiles), columns)])
    out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out), sheet):
        raise SystemExit(f"{out}: could not write")
    print(f"wrote {out} ({len([t for t in tiles if t.any()])} frames)")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else REPO.parent / "shared" / "data" / "sr305-depth",
         Path(sys.argv[2]) if len(sys.argv) > 2 else REPO / "docs" / "sr305-depth-only.png")
