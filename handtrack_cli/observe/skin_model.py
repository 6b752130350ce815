"""Gaussian skin colour model in the UV chrominance plane (thesis 3.2.1-3.2.2, appendix B/C).

A pixel's colour ``c = [u, v]`` (U and V of 8-bit BT.601 YUV as OpenCV's
``COLOR_RGB2YUV`` computes them, formats.md 4) is whitened by the model's
mean and covariance (eq. 3.6); its Mahalanobis radius ``r = |z|`` classifies
it (section 3.2.1, "Classification"):

* strong skin if ``r <= r_S``, weak skin if ``r_S < r <= r_W``, else non-skin,

with the radii given by cumulative probabilities through eq. 3.12,
``a = sqrt(-2 ln(1 - p))`` (appendix C proves its inverse, eq. 3.11).
Appendix B's defaults are ``p_S = 0.40`` (``r_S = 1.0108``; the thesis's
quoted 1.18 is an erratum, see facts.md) and ``p_W = 0.65`` (``r_W = 1.449``).

Classification is one table lookup per pixel: :meth:`SkinModel.lut` holds the
class of each of the 256 x 256 (U, V) colours.

Training (:func:`train`) accumulates an exact int64 histogram of the skin
pixels' (U, V) over every image (streamed, both cores) and takes the maximum
likelihood mean and covariance of eqs. 3.13-3.14 from it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from functools import cached_property
from importlib import resources
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ..errors import FormatError, check_format_header, read_user_file

FORMAT = "handtrack-skin"
VERSION = 1

#: Pixel classes of :meth:`SkinModel.classify` (also the grey levels of ``segment``'s skin PNGs).
SKIN_NON, SKIN_WEAK, SKIN_STRONG = 0, 128, 255

DEFAULT_MODEL_FILE = "default_skin.json"


# --------------------------------------------------------------------------------------------
# Thresholds: eqs. 3.11 and 3.12
# --------------------------------------------------------------------------------------------

def radius_for_probability(p):
    """Mahalanobis radius ``a`` enclosing probability ``p`` of a 2D Gaussian (eq. 3.12).

    ``a = sqrt(-2 ln(1 - p))``; ``p`` in [0, 1) (scalar or array), ``a`` in
    standard deviations. ``radius_for_probability(0.40) = 1.0108``,
    ``radius_for_probability(0.65) = 1.4490``.
    """
    p = np.asarray(p, dtype=np.float64)
    if np.any((p < 0) | (p >= 1)) or np.any(~np.isfinite(p)):
        raise ValueError(f"probability must be in [0, 1), got {p}")
    a = np.sqrt(-2.0 * np.log1p(-p))
    return float(a) if a.ndim == 0 else a


def probability_for_radius(a):
    """Cumulative probability inside Mahalanobis radius ``a`` of a 2D Gaussian (eq. 3.11, appendix C).

    ``p = 1 - exp(-a^2 / 2)``; the inverse of :func:`radius_for_probability`.
    """
    a = np.asarray(a, dtype=np.float64)
    if np.any(a < 0) or np.any(~np.isfinite(a)):
        raise ValueError(f"radius must be a finite number >= 0, got {a}")
    p = -np.expm1(-0.5 * a * a)
    return float(p) if p.ndim == 0 else p


# --------------------------------------------------------------------------------------------
# Colour conversion
# --------------------------------------------------------------------------------------------

def rgb_to_uv(rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """U and V planes (each shaped like ``rgb[..., 0]``, uint8) of 8-bit RGB ``rgb`` (..., 3).

    OpenCV's ``COLOR_RGB2YUV`` (BT.601, U and V offset by 128), as formats.md 4 fixes.
    """
    rgb = np.ascontiguousarray(rgb, dtype=np.uint8)
    shape = rgb.shape[:-1]
    yuv = cv2.cvtColor(rgb.reshape(-1, 1, 3) if rgb.ndim != 3 else rgb, cv2.COLOR_RGB2YUV)
    yuv = yuv.reshape(*shape, 3)
    return yuv[..., 1], yuv[..., 2]


def uv_index(rgb: np.ndarray) -> np.ndarray:
    """Flat UV-plane index ``256 u + v`` (uint16, shaped like ``rgb[..., 0]``) of each RGB pixel."""
    return index_of_uv(*rgb_to_uv(rgb))


def index_of_uv(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Flat UV-plane index ``256 u + v`` (uint16) of uint8 planes ``u``, ``v``."""
    idx = u.astype(np.uint16) << 8
    idx |= v
    return idx


# --------------------------------------------------------------------------------------------
# The model
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class SkinModel:
    """A 2D Gaussian over (U, V) with strong / weak probability thresholds.

    ``mean`` (2,) and ``covariance`` (2, 2) are in 8-bit U, V units;
    ``samples`` is the number of skin pixels the estimate came from (0 when
    unknown, as for the published default); ``datasets`` and ``evaluation``
    are the training record of formats.md 4.
    """

    mean: np.ndarray
    covariance: np.ndarray
    strong_probability: float = 0.40
    weak_probability: float = 0.65
    samples: int = 0
    datasets: list = field(default_factory=list)
    evaluation: dict = field(default_factory=dict)
    source: str = ""

    def __post_init__(self):
        mean = np.asarray(self.mean, dtype=np.float64).reshape(-1)
        cov = np.asarray(self.covariance, dtype=np.float64)
        if mean.shape != (2,) or not np.all(np.isfinite(mean)):
            raise ValueError(f"mean must be 2 finite numbers, got {self.mean!r}")
        if not ((0 <= mean) & (mean <= 255)).all() or mean.max() <= 1:
            # U and V of 8-bit YUV; no colour has both at most 1 (a model fitted on 0..1 values)
            raise ValueError(f"mean {mean.tolist()} is not 8-bit U, V (0..255)"
                             + ("; 0..1 units?" if mean.max() <= 1 else ""))
        if cov.shape != (2, 2) or not np.all(np.isfinite(cov)):
            raise ValueError(f"covariance must be a finite 2x2 matrix, got {self.covariance!r}")
        if abs(cov[0, 1] - cov[1, 0]) > 1e-6 * max(1.0, abs(cov[0, 1])):
            raise ValueError("covariance must be symmetric")
        if cov[0, 0] <= 0 or np.linalg.det(cov) <= 0:
            raise ValueError("covariance must be positive definite")
        if not 0 < self.strong_probability < self.weak_probability < 1:
            raise ValueError(f"probabilities must satisfy 0 < strong < weak < 1, got "
                             f"{self.strong_probability} and {self.weak_probability}")
        object.__setattr__(self, "mean", mean)
        object.__setattr__(self, "covariance", 0.5 * (cov + cov.T))
        object.__setattr__(self, "strong_probability", float(self.strong_probability))
        object.__setattr__(self, "weak_probability", float(self.weak_probability))
        object.__setattr__(self, "samples", int(self.samples))

    # -- thresholds -------------------------------------------------------------------------
    @property
    def strong_radius(self) -> float:
        """r_S, Mahalanobis radius of the strong-skin ellipse (eq. 3.12)."""
        return radius_for_probability(self.strong_probability)

    @property
    def weak_radius(self) -> float:
        """r_W, Mahalanobis radius of the weak-skin ellipse (eq. 3.12)."""
        return radius_for_probability(self.weak_probability)

    def with_thresholds(self, strong_probability: float | None = None,
                        weak_probability: float | None = None) -> "SkinModel":
        """A copy with other thresholds (``None`` keeps the current one)."""
        return replace(self,
                       strong_probability=self.strong_probability if strong_probability is None
                       else strong_probability,
                       weak_probability=self.weak_probability if weak_probability is None else weak_probability)

    # -- geometry ---------------------------------------------------------------------------
    @cached_property
    def whitening(self) -> np.ndarray:
        """The (2, 2) matrix ``Lambda^(-1/2) V^T`` of eq. 3.6: ``z = W (c - mean)``."""
        lam, vec = np.linalg.eigh(self.covariance)
        return (vec / np.sqrt(lam)).T

    def radius(self, uv: np.ndarray) -> np.ndarray:
        """Mahalanobis radius ``r = |z|`` (eqs. 3.6, 3.9) of colours ``uv`` (..., 2) -> (...) float64."""
        uv = np.asarray(uv, dtype=np.float64)
        return np.sqrt(self._radius2(uv[..., 0], uv[..., 1]))

    def _radius2(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """``r^2 = |W (c - mean)|^2`` of colours ``u``, ``v`` (same shape), elementwise, float64."""
        w, m = self.whitening, self.mean
        du, dv = np.asarray(u, dtype=np.float64) - m[0], np.asarray(v, dtype=np.float64) - m[1]
        z0, z1 = du * w[0, 0] + dv * w[0, 1], du * w[1, 0] + dv * w[1, 1]
        return z0 * z0 + z1 * z1

    def ellipse(self, radius: float, points: int = 200) -> np.ndarray:
        """(points, 2) (U, V) outline of the ellipse ``r = radius`` (the boundary of eq. 3.10)."""
        t = np.linspace(0.0, 2.0 * np.pi, points)
        circle = radius * np.stack([np.cos(t), np.sin(t)], axis=1)
        return circle @ np.linalg.inv(self.whitening).T + self.mean

    # -- classification ---------------------------------------------------------------------
    def classify_uv(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Classes (uint8, shaped like ``u``) of colours ``u``, ``v`` (same shape, any numeric type):
        the LUT's entries for those colours, computed elementwise (no table: for a model that changes
        every frame, a hand's pixels cost less than the 65 536 colours)."""
        r2 = self._radius2(u, v)
        out = np.full(r2.shape, SKIN_NON, dtype=np.uint8)
        out[r2 <= self.weak_radius ** 2] = SKIN_WEAK
        out[r2 <= self.strong_radius ** 2] = SKIN_STRONG
        return out

    @cached_property
    def _lut(self) -> np.ndarray:
        u, v = np.meshgrid(np.arange(256.0), np.arange(256.0), indexing="ij")
        lut = self.classify_uv(u, v)
        lut.setflags(write=False)
        return lut

    def lut(self) -> np.ndarray:
        """(256, 256) uint8 class of every colour, indexed ``[u, v]`` (read-only, cached)."""
        return self._lut

    def classify_index(self, idx: np.ndarray) -> np.ndarray:
        """Classes (uint8, same shape) of flat UV indices ``256 u + v`` (see :func:`uv_index`)."""
        return self._lut.ravel().take(idx)

    def classify(self, rgb: np.ndarray) -> np.ndarray:
        """Classes of an RGB image: ``rgb`` (H, W, 3) uint8 RGB -> (H, W) uint8 in
        {SKIN_NON, SKIN_WEAK, SKIN_STRONG}."""
        rgb = np.asarray(rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"classify wants (H, W, 3) uint8 RGB, got {rgb.dtype} {rgb.shape}")
        return self.classify_index(uv_index(rgb))

    # -- files ------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """The formats.md 4 JSON object."""
        d = {
            "format": FORMAT,
            "version": VERSION,
            "color_space": "uv",
            "mean": [float(x) for x in self.mean],
            "covariance": [[float(x) for x in row] for row in self.covariance],
            "samples": self.samples,
            "strong_probability": self.strong_probability,
            "weak_probability": self.weak_probability,
            "datasets": list(self.datasets),
            "evaluation": dict(self.evaluation),
        }
        if self.source:
            d["source"] = self.source
        return d

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2)

    def save(self, path: str | Path) -> None:
        """Write the model file (atomically: write + rename)."""
        path = Path(path)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(self.to_json() + "\n")
        tmp.replace(path)

    @classmethod
    def from_dict(cls, d: Any, source: str | Path = "skin model") -> "SkinModel":
        """Validate a formats.md 4 object; raises :class:`FormatError` naming ``source``."""
        check_format_header(d, FORMAT, VERSION, source, FormatError)
        if d.get("color_space") != "uv":
            raise FormatError(f"color_space must be 'uv', got {d.get('color_space')!r}", source)
        for key in ("mean", "covariance", "strong_probability", "weak_probability"):
            if key not in d:  # (as check says: the thresholds are part of the model, not defaults)
                raise FormatError(f"missing key {key!r}", source)
        try:
            mean = np.array(d["mean"], dtype=np.float64)
            cov = np.array(d["covariance"], dtype=np.float64)
        except (TypeError, ValueError):
            raise FormatError("mean and covariance must be numbers", source) from None
        probs = {}
        for key in ("strong_probability", "weak_probability"):
            p = d[key]
            if isinstance(p, bool) or not isinstance(p, (int, float)):
                raise FormatError(f"{key} must be a number, got {p!r}", source)
            probs[key] = float(p)
        samples = d.get("samples", 0)
        if isinstance(samples, bool) or not isinstance(samples, int) or samples < 0:
            raise FormatError(f"samples must be a non-negative integer, got {samples!r}", source)
        datasets, evaluation = d.get("datasets", []), d.get("evaluation", {})
        if not isinstance(datasets, list) or not isinstance(evaluation, dict):
            raise FormatError("datasets must be a list and evaluation an object", source)
        try:
            return cls(mean=mean, covariance=cov, samples=samples, datasets=datasets, evaluation=evaluation,
                       source=str(d.get("source", "")), **probs)
        except ValueError as e:
            raise FormatError(str(e), source) from None

    @classmethod
    def load(cls, path: str | Path | None = None) -> "SkinModel":
        """Read a model file; ``None`` (or "") is the packaged default (table B.1 c)."""
        if path is None or str(path) == "":
            text = resources.files("handtrack_cli.data").joinpath(DEFAULT_MODEL_FILE).read_text()
            return cls.from_dict(json.loads(text), f"<packaged {DEFAULT_MODEL_FILE}>")
        path = Path(path)
        text = read_user_file(path, "skin model file", FormatError)
        try:
            d = json.loads(text)
        except ValueError as e:
            raise FormatError(f"not valid JSON ({e})", path) from None
        return cls.from_dict(d, path)

    @classmethod
    def from_config(cls, skin_cfg) -> "SkinModel":
        """The model of a :class:`~handtrack_cli.config.SkinConfig`.

        Precedence as everywhere: the model file's thresholds, unless the
        configuration sets probabilities other than its defaults.
        """
        from ..config import SkinConfig

        model = cls.load(skin_cfg.model or None)
        defaults = SkinConfig()
        strong = None if skin_cfg.strong_probability == defaults.strong_probability else skin_cfg.strong_probability
        weak = None if skin_cfg.weak_probability == defaults.weak_probability else skin_cfg.weak_probability
        if strong is None and weak is None:
            return model
        try:
            return model.with_thresholds(strong, weak)
        except ValueError as e:
            raise FormatError(f"thresholds of the configuration do not fit the model: {e}",
                              skin_cfg.model or None) from None
