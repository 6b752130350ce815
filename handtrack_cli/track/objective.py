"""The objective F(h, O) that scores a hypothesis against the observation (thesis 3.5.1).

With D_O the observed and D_R the rendered depth (mm), S_O the skin mask and
the tracking range [z_min, z_max]:

* D_M (modified, 3.5.1): a pixel matches when both depths are in range and
  |D_R - D_O| < tau_M1, or D_R is in range and D_O = 0;
* A_delta = sum min(|D_O - D_R|, tau_M2)          (eq. 3.27)
* A_or    = sum (S_O or D_M)                       (eq. 3.28)
* A_and   = sum (S_O and D_M)                      (eq. 3.29)
* F1 = A_delta / (A_or + epsilon_1)                (eq. 3.30)
* F2 = 1 - 2 A_and / (A_and + A_or)                (eq. 3.31)
* F3 = -sum_p min(Theta(p, h), 0)                  (eq. 3.32)
* F  = lambda_1 F1 + lambda_2 F2 + lambda_3 F3     (eq. 3.33)

Everything is evaluated on the renderer's tile grid: the observation is put on
that grid once per frame (:meth:`Objective.prepare`), then the energies of all
hypotheses of a generation are one array expression (:meth:`Objective.energies`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..camera import Roi
from ..config import ObjectiveConfig
from ..pose import abduction_differences


@dataclass(frozen=True)
class TiledObservation:
    """The observation O = (S_O, D_O) on the tile grid of ``roi``.

    ``depth_mm`` (th, tw) float32 D_O, 0 = none; ``mask`` (th, tw) bool S_O;
    ``in_range`` (th, tw) bool: D_O inside the tracking range; ``no_depth``
    (th, tw) bool: D_O = 0; ``mask_pixels`` |S_O| (the last two once per
    frame, for every generation's :meth:`Objective.accumulators`).
    """

    roi: Roi
    depth_mm: np.ndarray
    mask: np.ndarray
    in_range: np.ndarray
    no_depth: np.ndarray
    mask_pixels: float


class Objective:
    """F(h, O) of eq. 3.33 for every hypothesis of a generation at once.

    ``cfg``: :class:`~handtrack_cli.config.ObjectiveConfig` (lambdas, taus in
    mm, epsilon_1); ``depth_range_m``: (z_min, z_max) tracking range in metres.
    """

    def __init__(self, cfg: ObjectiveConfig | None = None, depth_range_m: tuple[float, float] = (0.4, 0.9)):
        self.cfg = cfg or ObjectiveConfig()
        self.z_min_mm = np.float32(depth_range_m[0] * 1000.0)
        self.z_max_mm = np.float32(depth_range_m[1] * 1000.0)

    def prepare(self, depth_mm: np.ndarray, mask: np.ndarray, roi: Roi, tile: tuple[int, int]) -> TiledObservation:
        """Resample D_O (H, W) mm and S_O (H, W) bool onto the (tile_w, tile_h) grid of ``roi``."""
        tw, th = tile
        d = roi.resample(np.asarray(depth_mm, dtype=np.float32), tw, th, fill=0.0)
        m = roi.resample(np.asarray(mask, dtype=bool), tw, th, fill=False)
        return TiledObservation(roi=roi, depth_mm=d, mask=m, in_range=(d >= self.z_min_mm) & (d <= self.z_max_mm),
                                no_depth=d == 0, mask_pixels=float(np.count_nonzero(m)))

    def accumulators(self, rendered_m: np.ndarray, obs: TiledObservation) -> np.ndarray:
        """(P, 3) float64 A_delta (mm), A_or, A_and (pixels) of eqs. 3.27-3.29.

        ``rendered_m`` (P, th, tw) float32 D_R in metres, 0 = background.
        """
        c = self.cfg
        d_r = rendered_m * np.float32(1000.0)
        d_m = d_r >= self.z_min_mm  # D_R in range ...
        d_m &= d_r <= self.z_max_mm
        diff = np.abs(np.subtract(obs.depth_mm, d_r, out=d_r), out=d_r)  # |D_O - D_R|, in D_R's buffer
        near = diff < np.float32(c.tau_m1_mm)  # ... and near an in-range D_O, or no D_O at all
        near &= obs.in_range
        near |= obs.no_depth
        d_m &= near
        a_delta = np.minimum(diff, np.float32(c.tau_m2_mm), out=diff).sum(axis=(1, 2), dtype=np.float64)
        a_and = (d_m & obs.mask).sum(axis=(1, 2), dtype=np.float64)
        # |S_O or D_M| = |S_O| + |D_M| - |S_O and D_M|: whole pixel counts, exact in float64
        a_or = obs.mask_pixels + d_m.sum(axis=(1, 2), dtype=np.float64) - a_and
        out = np.empty((len(a_delta), 3))
        out[:, 0], out[:, 1], out[:, 2] = a_delta, a_or, a_and
        return out

    def energies(self, rendered_m: np.ndarray, obs: TiledObservation, poses: np.ndarray) -> np.ndarray:
        """(P, 3) float64 F1, F2, F3 (eqs. 3.30-3.32) of P hypotheses ``poses`` (P, 23)."""
        a = self.accumulators(rendered_m, obs)
        return np.column_stack([self.data_terms(a), penalty(poses)])

    def data_terms(self, acc: np.ndarray) -> np.ndarray:
        """(P, 2) F1, F2 from accumulators (P, 3) (eqs. 3.30, 3.31)."""
        a_delta, a_or, a_and = acc[:, 0], acc[:, 1], acc[:, 2]
        f1 = a_delta / (a_or + self.cfg.epsilon1)
        denom = a_and + a_or
        f2 = 1.0 - 2.0 * np.divide(a_and, denom, out=np.zeros_like(a_and), where=denom > 0)
        return np.column_stack([f1, f2])

    def score(self, energies: np.ndarray) -> np.ndarray:
        """(P,) F = lambda_1 F1 + lambda_2 F2 + lambda_3 F3 (eq. 3.33) of energies (P, 3)."""
        c = self.cfg
        return energies @ np.array([c.lambda1, c.lambda2, c.lambda3])


def penalty(poses: np.ndarray) -> np.ndarray:
    """(P,) F3 = -sum over adjacent finger pairs of min(Theta, 0), radians (eq. 3.32)."""
    theta = abduction_differences(np.atleast_2d(poses))
    return -np.minimum(theta, 0.0).sum(axis=1)
