"""The camera: pinhole intrinsics and the one image-region type, :class:`Roi`.

Camera model (thesis eqs. 3.20-3.26, OpenCV convention): a camera-frame
point (X, Y, Z) in metres (x right, y down, z forward) projects to pixel
``u = fx X / Z + cx``, ``v = fy Y / Z + cy``, the centre of pixel (i, j)
being the integer point (i, j). :class:`Roi` is every image box of the
project: the renderer's zoomed tile camera, the objective's resampled
observation and the overlay's crops.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import RenderError


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole camera in pixels (OpenCV convention: pixel (u, v) centre at integer u, v)."""

    fx: float
    fy: float
    cx: float
    cy: float

    def to_dict(self) -> dict[str, float]:
        return {"fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy}

    def project(self, points: np.ndarray) -> np.ndarray:
        """Pixel coordinates (..., 2) of camera-frame points (..., 3) in metres."""
        points = np.asarray(points, dtype=np.float64)
        z = points[..., 2]
        return np.stack([self.fx * points[..., 0] / z + self.cx, self.fy * points[..., 1] / z + self.cy], axis=-1)

    def backproject(self, u: np.ndarray, v: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Camera-frame points (..., 3) of pixels (u, v) at depth z (metres)."""
        z = np.asarray(z, dtype=np.float64)
        return np.stack([(np.asarray(u) - self.cx) * z / self.fx, (np.asarray(v) - self.cy) * z / self.fy, z], axis=-1)


#: Kinect v1 depth camera, 640x480, 58 x 45 deg (table A.1; formats.md).
KINECT_V1 = Intrinsics(fx=577.3, fy=579.4, cx=319.5, cy=239.5)


# ---------------------------------------------------------------------------
# Region of interest and its zoomed virtual camera
# ---------------------------------------------------------------------------

@dataclass(frozen=True)
class Roi:
    """A continuous pixel box ``[u0, u1] x [v0, v1]`` of the full image.

    OpenCV convention: pixel (i, j) is the unit square centred on the integer
    point (i, j), so the whole W x H image is ``Roi(-0.5, -0.5, W - 0.5, H - 0.5)``.
    Tiles are this box resampled onto ``tile_w x tile_h`` pixels
    (:meth:`camera` for rendering, :meth:`resample` for observations).
    """

    u0: float
    v0: float
    u1: float
    v1: float

    def __post_init__(self):
        for name in ("u0", "v0", "u1", "v1"):
            object.__setattr__(self, name, float(getattr(self, name)))
        if not (np.isfinite([self.u0, self.v0, self.u1, self.v1]).all() and self.u1 > self.u0 and self.v1 > self.v0):
            raise RenderError(f"region of interest must be a non-empty finite box, got {self}")

    @property
    def width(self) -> float:
        return self.u1 - self.u0

    @property
    def height(self) -> float:
        return self.v1 - self.v0

    @property
    def centre(self) -> tuple[float, float]:
        return (0.5 * (self.u0 + self.u1), 0.5 * (self.v0 + self.v1))

    @classmethod
    def full(cls, image_size: tuple[int, int]) -> "Roi":
        """The whole image of ``image_size`` (w, h)."""
        w, h = image_size
        return cls(-0.5, -0.5, w - 0.5, h - 0.5)

    @classmethod
    def around(cls, points_uv: np.ndarray, padding: float, image_size: tuple[int, int], aspect: float = 1.0,
               min_size: float = 8.0) -> "Roi":
        """The box around projected points, padded and widened to ``aspect`` (width / height).

        ``points_uv`` (N, 2) pixels (e.g. the previous pose's projected
        keypoints or primitive centres; non-finite rows ignored). The box
        covering those pixels is clipped to the image (the thesis's full-frame
        render sees nothing beyond it either), each side is padded by
        ``padding`` times the box size (FORTH: 10 %), each side is at least
        ``min_size`` pixels, and the shorter side grows about the centre until
        width / height = ``aspect``. With no point inside the image the
        unclipped box is used; with no finite point at all, the whole image.
        """
        if padding < 0 or aspect <= 0 or min_size <= 0:
            raise RenderError(f"ROI padding must be >= 0 and aspect, min_size > 0 "
                              f"(got {padding}, {aspect}, {min_size})")
        w, h = image_size
        p = np.asarray(points_uv, dtype=np.float64).reshape(-1, 2)
        p = p[np.isfinite(p).all(axis=1)]
        if len(p) == 0:
            box = np.array([-0.5, -0.5, w - 0.5, h - 0.5])
        else:
            box = np.concatenate([p.min(axis=0) - 0.5, p.max(axis=0) + 0.5])
            clipped = np.concatenate([np.maximum(box[:2], -0.5), np.minimum(box[2:], [w - 0.5, h - 0.5])])
            if (clipped[2:] > clipped[:2]).all():
                box = clipped
        size = box[2:] - box[:2]
        size = np.maximum(size * (1.0 + 2.0 * padding), min_size)
        if size[0] / size[1] < aspect:
            size[0] = size[1] * aspect
        else:
            size[1] = size[0] / aspect
        c = 0.5 * (box[:2] + box[2:])
        return cls(*(float(x) for x in np.concatenate([c - 0.5 * size, c + 0.5 * size])))

    def camera(self, intrinsics: Intrinsics, tile_w: int, tile_h: int) -> Intrinsics:
        """The virtual camera zoomed onto this box, in tile pixels (eqs. 3.20-3.26 with a scaled K).

        Tile pixel coordinate ``t = s (u - u0) - 0.5`` with ``s = tile_w / width``:
        ``fx' = s fx``, ``cx' = s (cx - u0) - 0.5`` (same for y).
        """
        sx, sy = tile_w / self.width, tile_h / self.height
        return Intrinsics(fx=intrinsics.fx * sx, fy=intrinsics.fy * sy,
                          cx=(intrinsics.cx - self.u0) * sx - 0.5, cy=(intrinsics.cy - self.v0) * sy - 0.5)

    def sample_points(self, tile_w: int, tile_h: int) -> tuple[np.ndarray, np.ndarray]:
        """Full-image pixel coordinates (tile_w,), (tile_h,) of the tile pixels' centres."""
        u = self.u0 + (np.arange(tile_w) + 0.5) * (self.width / tile_w)
        v = self.v0 + (np.arange(tile_h) + 0.5) * (self.height / tile_h)
        return u, v

    def resample(self, image: np.ndarray, tile_w: int, tile_h: int, fill=0) -> np.ndarray:
        """``image`` (H, W[, C]) on the tile grid: (tile_h, tile_w[, C]), nearest neighbour.

        Tile pixel (j, i) takes the image pixel nearest to the point its centre
        shows (:meth:`sample_points`), exactly the point the tile camera
        renders there; points outside the image get ``fill``.
        """
        image = np.asarray(image)
        h, w = image.shape[:2]
        u, v = self.sample_points(tile_w, tile_h)
        iu, iv = np.floor(u + 0.5).astype(np.int64), np.floor(v + 0.5).astype(np.int64)
        inside_u, inside_v = (iu >= 0) & (iu < w), (iv >= 0) & (iv < h)
        out = image[np.clip(iv, 0, h - 1)[:, None], np.clip(iu, 0, w - 1)[None, :]]
        outside = ~(inside_v[:, None] & inside_u[None, :])
        if outside.any():
            out = out.copy()
            out[outside] = fill
        return out

    def warp(self, image: np.ndarray, tile_w: int, tile_h: int) -> np.ndarray:
        """``image`` (H, W[, C]) scaled onto the tile grid (tile_h, tile_w[, C]) with area averaging.

        The same pixel mapping as :meth:`camera` and :meth:`resample`, for
        pictures (overlay crops); outside the image is black.
        """
        import cv2

        sx, sy = tile_w / self.width, tile_h / self.height
        m = np.array([[sx, 0.0, -self.u0 * sx - 0.5], [0.0, sy, -self.v0 * sy - 0.5]])
        return cv2.warpAffine(np.ascontiguousarray(image), m, (int(tile_w), int(tile_h)), flags=cv2.INTER_AREA,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=0)

    def contains(self, points_uv: np.ndarray) -> np.ndarray:
        """(N,) bool: which points (N, 2) lie inside the box."""
        p = np.asarray(points_uv, dtype=np.float64).reshape(-1, 2)
        return (p[:, 0] >= self.u0) & (p[:, 0] <= self.u1) & (p[:, 1] >= self.v0) & (p[:, 1] <= self.v1)

    def union(self, other: "Roi") -> "Roi":
        return Roi(min(self.u0, other.u0), min(self.v0, other.v0), max(self.u1, other.u1), max(self.v1, other.v1))

    def grow(self, factor: float) -> "Roi":
        """The box scaled by ``factor`` about its centre."""
        cu, cv = self.centre
        hw, hh = 0.5 * self.width * factor, 0.5 * self.height * factor
        return Roi(cu - hw, cv - hh, cu + hw, cv + hh)
