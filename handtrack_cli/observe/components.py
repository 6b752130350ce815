"""observe.components."""

from __future__ import annotations

import cv2
import numpy as np

from .skin_model import SKIN_STRONG, SKIN_WEAK

# --------------------------------------------------------------------------------------------
# Hysteresis (section 3.2.3, "Blob generation")
# --------------------------------------------------------------------------------------------

def skin_components(classes: np.ndarray, dilate_radius: int = 0):
    """8-connected components of (dilated strong OR weak) skin, and which of them hold strong skin.

    ``classes`` (H, W) uint8 of :meth:`SkinModel.classify`; strong pixels are
    dilated with a circular mask of radius ``dilate_radius`` pixels (0 = no
    dilation). Returns ``(labels (H, W) int32, stats (N, 5) int32, centroids
    (N, 2) float64, has_strong (N,) bool)`` as ``cv2.connectedComponentsWithStats``
    gives them (label 0 = background; ``has_strong[0]`` is False). A weak
    region survives hysteresis only where its component ``has_strong``.
    """
    strong = (classes == SKIN_STRONG).view(np.uint8)
    grown = strong
    if dilate_radius > 0:
        d = 2 * int(dilate_radius) + 1
        grown = cv2.dilate(strong, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (d, d)))
    candidates = grown | (classes == SKIN_WEAK).view(np.uint8)
    n, labels, stats, centroids = cv2.connectedComponentsWithStats(candidates, connectivity=8, ltype=cv2.CV_32S)
    has_strong = np.zeros(n, dtype=bool)
    has_strong[labels[strong.view(bool)]] = True
    has_strong[0] = False
    return labels, stats, centroids, has_strong


def hysteresis(classes: np.ndarray, dilate_radius: int = 0) -> np.ndarray:
    """(H, W) bool skin mask: strong skin plus every weak pixel 8-connected to strong skin.

    With ``dilate_radius`` > 0 strong skin is first dilated by a circular mask
    (section 3.2.3); the dilated pixels belong to the mask.
    """
    labels, _, _, has_strong = skin_components(classes, dilate_radius)
    return has_strong[labels]
