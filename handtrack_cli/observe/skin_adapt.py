"""Skin colour adapted per session from the pixels depth says are the hand (issue 15).

A fixed Gaussian fitted on web photos (table B.1 c) does not transfer to a
real sensor's dim, cast, low-contrast colour. Following the online
adaptation of Argyros & Lourakis (ECCV 2004), which FORTH's tracker used,
the skin model of a session is re-estimated from pixels known to be the
hand and blended with what came before:

* **Which pixels.** The depth-first hand candidate (:mod:`hand_candidate`),
  eroded by ``erode_px`` so edge pixels mixing hand and background do not
  count (later, where the tracker has a good fit, the model's silhouette
  would serve the same way).
* **The frame's estimate.** A trimmed Gaussian fit in (U, V): start at the
  per-channel median with a MAD-scaled spread, then three times keep the
  pixels within Mahalanobis radius ``trim_radius`` and refit the mean and
  covariance. The sleeve or a shadow inside the candidate are outliers and
  fall out. The estimate is used only when at least ``min_pixels`` pixels
  and ``min_inlier_fraction`` of them are inliers.
* **Over time** (Argyros & Lourakis's ``P_t = gamma P_(t-1) + (1 - gamma)
  P_w``): the session's first and second moments move towards the frame's
  by ``rate`` (a running mean over the first ``1 / rate`` frames, so the
  first frame already counts fully).
* **The adapted model**: the session's mean and covariance, the covariance
  scaled by ``covariance_scale`` (a hand's own colour spread is far tighter
  than the web-photo prior's; the thresholds' 0.40 / 0.65 probabilities
  would otherwise leave a third of the hand non-skin) and floored at
  ``min_std`` per channel, with the prior's thresholds.
* **Blended with the prior** (:meth:`AdaptiveSkin.classify`): a pixel's
  class is the stronger of the prior's and the adapted model's, so the
  session's colours are added to what the prior knows (under a strong cast
  the prior marks nothing and the adapted model decides; in plain light the
  prior's wide ellipse keeps the hand's shaded rims). Depth, not colour,
  keeps a face or a wooden table out of the hand (:mod:`segment`).

Arrays in, arrays out: ``rgb`` (H, W, 3) uint8 RGB, masks (H, W) bool; U, V
in 8-bit units (formats.md 4).
"""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np

from .._reductions import column_medians
from .skin_model import SkinModel, index_of_uv, rgb_to_uv


def trimmed_gaussian(uv: np.ndarray, trim_radius: float, iterations: int = 3
                     ) -> tuple[np.ndarray, np.ndarray, float] | None:
    """Mean (2,), covariance (2, 2) and inlier fraction of colours ``uv`` (n, 2), trimmed at
    Mahalanobis radius ``trim_radius``; None when fewer than 3 colours remain."""
    uv = np.asarray(uv, dtype=np.float64)
    if len(uv) < 3:
        return None
    mean = column_medians(uv)
    mad = column_medians(np.abs(uv - mean)) * 1.4826
    cov = np.diag(np.maximum(mad, 1.0) ** 2)
    inliers = np.ones(len(uv), dtype=bool)
    for _ in range(iterations):
        diff = uv - mean
        r2 = np.einsum("ni,ij,nj->n", diff, np.linalg.inv(cov), diff)
        inliers = r2 <= trim_radius ** 2
        if inliers.sum() < 3:
            return None
        mean = uv[inliers].mean(axis=0)
        cov = np.cov(np.ascontiguousarray(uv[inliers].T)) + 1e-6 * np.eye(2)  # rows: fast reductions
    return mean, cov, float(inliers.mean())


class AdaptiveSkin:
    """The skin model of one session, adapted frame by frame (see the module doc).

    ``prior``: the :class:`~handtrack_cli.skin.SkinModel` to start from and
    blend with; ``cfg``: a :class:`~handtrack_cli.config.AdaptConfig`.
    :attr:`model` is the adapted model (the prior before any update);
    :meth:`classify` blends it with the prior.
    """

    def __init__(self, prior: SkinModel, cfg):
        self.prior, self.cfg = prior, cfg
        self.updates = 0
        self._m1: np.ndarray | None = None  # session estimate: E[c] (2,)
        self._m2: np.ndarray | None = None  # E[c c^T] (2, 2)
        self.model = prior

    def reset(self) -> None:
        """Forget the session's estimate (back to the prior)."""
        self.updates, self._m1, self._m2, self.model = 0, None, None, self.prior

    def state(self) -> tuple:
        """What the frames seen so far taught it: (updates, first and second moments, model, adapted once)."""
        return self.updates, self._m1, self._m2, self.model, self.updates > 0

    def moments(self) -> tuple[int, np.ndarray | None, np.ndarray | None]:
        """The whole of what the frames seen so far taught it, as ``poses.h5`` stores it (``skin/*``):
        (updates, the session's (U, V) mean (2,), its second moment E[c c^T] (2, 2)), None before any update."""
        if self._m1 is None:
            return self.updates, None, None
        return self.updates, self._m1.copy(), self._m2.copy()  # copies: rows held back keep their own

    def restore(self, updates: int, mean: np.ndarray | None, second_moment: np.ndarray | None) -> None:
        """Go on from :meth:`moments` of an earlier run (``--resume``): the same model, to the bit."""
        if int(updates) <= 0 or mean is None or second_moment is None:
            self.reset()
            return
        self.updates = int(updates)
        self._m1 = np.array(mean, dtype=np.float64).reshape(2)
        self._m2 = np.array(second_moment, dtype=np.float64).reshape(2, 2)
        self.model = self._adapted()

    def update(self, rgb: np.ndarray, hand_mask: np.ndarray) -> bool:
        """Adapt to the colours of ``rgb`` under ``hand_mask``; returns whether the model changed."""
        cfg = self.cfg
        mask = hand_mask.astype(np.uint8)
        if cfg.erode_px > 0:
            k = 2 * cfg.erode_px + 1
            mask = cv2.erode(mask, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))
        sel = mask.view(bool)
        if int(sel.sum()) < cfg.min_pixels:
            return False
        u, v = rgb_to_uv(rgb)
        uv = np.column_stack([u[sel], v[sel]])
        if len(uv) > cfg.max_pixels:  # evenly strided: a hand's colours do not need every pixel
            uv = uv[:: -(-len(uv) // cfg.max_pixels)]
        fit = trimmed_gaussian(uv, cfg.trim_radius)
        if fit is None or fit[2] < cfg.min_inlier_fraction:
            return False
        mean, cov, _ = fit
        m1, m2 = mean, cov + np.outer(mean, mean)
        rate = max(cfg.rate, 1.0 / (self.updates + 1))
        if self._m1 is None:
            self._m1, self._m2 = m1, m2
        else:
            self._m1 = (1 - rate) * self._m1 + rate * m1
            self._m2 = (1 - rate) * self._m2 + rate * m2
        self.updates += 1
        self.model = self._adapted()
        return True

    def _adapted(self) -> SkinModel:
        cfg = self.cfg
        mean = self._m1
        cov = (self._m2 - np.outer(mean, mean)) * cfg.covariance_scale
        cov = 0.5 * (cov + cov.T) + np.eye(2) * cfg.min_std ** 2
        return replace(self.prior, mean=mean, covariance=cov, samples=0, datasets=[], evaluation={},
                       source=f"adapted to this session from {self.updates} frames")

    def classify(self, rgb: np.ndarray) -> np.ndarray:
        """(H, W) uint8 classes of ``rgb`` (H, W, 3) uint8: the stronger of the prior's and the adapted
        model's class per pixel (the prior's alone before any update)."""
        if self.updates == 0:  # no frame adapted it yet
            return self.prior.classify(rgb)
        u, v = rgb_to_uv(rgb)
        return np.maximum(self.prior.classify_index(index_of_uv(u, v)), self.model.classify_uv(u, v))
