"""The landmark term E_lm of the objective: how far a hypothesis's keypoints project from the landmarks.

For P hypotheses with keypoints X_p (21, 3) and the frame's landmarks l_k
(pixels, weights w_k: the presence score times a per-keypoint weight)::

    E_lm(p) = sum_k w_k min(max(|pi(X_pk) - l_k| / s - tol, 0), cap) / sum_k w_k

with pi the camera's projection and s the hand's size in pixels (its length
at its depth), so E_lm is a fraction of the hand's size, at most ``cap``: a
few wrong landmarks cannot dominate. Distances below ``tol`` cost nothing:
the network's landmarks sit a few pixels from the model's joint centres
(a tip landmark is on the finger pad, not at the end of the finger), and a
good fit should not be pulled onto them. The tracker minimises F + lambda_4 E_lm
(``objective.lambda4``; 0 is the thesis's F).
"""

from __future__ import annotations

import numpy as np

#: Per-keypoint weights (formats.md order). The thumb's CMC is a rotation centre deep in the palm in
#: the model but the base of the thumb's outline for the network: the two agree least.
KEYPOINT_WEIGHTS = np.array([1.0, 0.25, 0.75, 1.0, 1.0] + [1.0] * 16)


def projected_distances(keypoints_m: np.ndarray, intrinsics, landmarks_uv: np.ndarray) -> np.ndarray:
    """(P, 21) pixel distances between keypoints (P, 21, 3) metres projected and landmarks (21, 2)."""
    kp = np.asarray(keypoints_m, dtype=np.float64)
    z = np.maximum(kp[..., 2], 1e-3)
    u = intrinsics.fx * kp[..., 0] / z + intrinsics.cx
    v = intrinsics.fy * kp[..., 1] / z + intrinsics.cy
    return np.hypot(u - landmarks_uv[:, 0], v - landmarks_uv[:, 1])


def landmark_energy(keypoints_m: np.ndarray, intrinsics, landmarks_uv: np.ndarray, weights: np.ndarray,
                    hand_size_px: float, cap: float = 0.3, tolerance: float = 0.0) -> np.ndarray:
    """(P,) E_lm of hypotheses' keypoints (P, 21, 3) metres against landmarks (21, 2) pixels.

    ``weights`` (21,) (0 = ignore a landmark), ``hand_size_px`` the hand's length in pixels, ``cap``
    the largest normalised distance one landmark contributes, ``tolerance`` the normalised distance
    that costs nothing. 0 for all when every weight is 0.
    """
    w = np.asarray(weights, dtype=np.float64)
    total = w.sum()
    if total <= 0:
        return np.zeros(len(keypoints_m))
    d = projected_distances(keypoints_m, intrinsics, landmarks_uv) / max(hand_size_px, 1.0)
    return (np.clip(d - tolerance, 0.0, cap) * w).sum(axis=1) / total
