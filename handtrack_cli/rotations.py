"""The one rotation module: quaternions (``qx qy qz qw``, scalar last) and rotation matrices.

Batched: every function takes (..., 4) quaternions or (..., 3, 3) matrices
and broadcasts over the leading axes. Angles in radians unless a name says
degrees. Homogeneous (4, 4) elementary rotations are the thesis's eq. 3.19.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np


# --- rotations (eq. 3.19) ------------------------------------------------------------------------
def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of quaternions (..., 4) ``qx qy qz qw`` (scalar last).

    The quaternion is normalised first; a zero quaternion is the identity.
    """
    q = np.asarray(q, dtype=np.float64)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    q = np.where(n > 1e-12, q / np.where(n > 1e-12, n, 1.0), np.array([0.0, 0.0, 0.0, 1.0]))
    x, y, z, w = np.moveaxis(q, -1, 0)
    xx, yy, zz, xy, xz, yz, wx, wy, wz = x * x, y * y, z * z, x * y, x * z, y * z, w * x, w * y, w * z
    r = np.stack([1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy),
                  2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx),
                  2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy)], axis=-1)
    return r.reshape(q.shape[:-1] + (3, 3))


def matrix_to_quaternion(r: np.ndarray) -> np.ndarray:
    """Quaternions (..., 4) ``qx qy qz qw`` with qw >= 0 of rotation matrices (..., 3, 3)."""
    r = np.asarray(r, dtype=np.float64)
    m = r.reshape(-1, 3, 3)
    tr = np.trace(m, axis1=1, axis2=2)
    cand = np.stack([  # 4 q_i^2 for i = w, x, y, z; use the largest for stability
        1 + tr, 1 + m[:, 0, 0] - m[:, 1, 1] - m[:, 2, 2],
        1 - m[:, 0, 0] + m[:, 1, 1] - m[:, 2, 2], 1 - m[:, 0, 0] - m[:, 1, 1] + m[:, 2, 2]], axis=1)
    k = np.argmax(cand, axis=1)
    s = np.sqrt(np.maximum(cand[np.arange(len(m)), k], 1e-300)) * 2  # 4 |q_k|
    w = np.choose(k, [s / 4, (m[:, 2, 1] - m[:, 1, 2]) / s, (m[:, 0, 2] - m[:, 2, 0]) / s, (m[:, 1, 0] - m[:, 0, 1]) / s])
    x = np.choose(k, [(m[:, 2, 1] - m[:, 1, 2]) / s, s / 4, (m[:, 0, 1] + m[:, 1, 0]) / s, (m[:, 0, 2] + m[:, 2, 0]) / s])
    y = np.choose(k, [(m[:, 0, 2] - m[:, 2, 0]) / s, (m[:, 0, 1] + m[:, 1, 0]) / s, s / 4, (m[:, 1, 2] + m[:, 2, 1]) / s])
    z = np.choose(k, [(m[:, 1, 0] - m[:, 0, 1]) / s, (m[:, 0, 2] + m[:, 2, 0]) / s, (m[:, 1, 2] + m[:, 2, 1]) / s, s / 4])
    q = np.stack([x, y, z, w], axis=1)
    q *= np.where(q[:, 3:4] < 0, -1.0, 1.0)
    return q.reshape(r.shape[:-2] + (4,))


def rotation_x(theta: np.ndarray) -> np.ndarray:
    """R_X(theta) of eq. 3.19 as homogeneous matrices (..., 4, 4); theta in radians."""
    c, s = np.cos(theta), np.sin(theta)
    m = np.zeros(np.shape(theta) + (4, 4))
    m[..., 0, 0] = 1.0
    m[..., 1, 1], m[..., 1, 2], m[..., 2, 1], m[..., 2, 2] = c, -s, s, c
    m[..., 3, 3] = 1.0
    return m


def rotation_y(theta: np.ndarray) -> np.ndarray:
    """R_Y(theta) as homogeneous matrices (..., 4, 4).

    The standard right-handed rotation [[c, 0, s], [0, 1, 0], [-s, 0, c]]; the
    R_Y printed in eq. 3.19 (with -sin and sin on the diagonal) is a typo.
    """
    c, s = np.cos(theta), np.sin(theta)
    m = np.zeros(np.shape(theta) + (4, 4))
    m[..., 0, 0], m[..., 0, 2], m[..., 2, 0], m[..., 2, 2] = c, s, -s, c
    m[..., 1, 1] = m[..., 3, 3] = 1.0
    return m


def rotation_z(theta: np.ndarray) -> np.ndarray:
    """R_Z(theta) of eq. 3.19 as homogeneous matrices (..., 4, 4); theta in radians."""
    c, s = np.cos(theta), np.sin(theta)
    m = np.zeros(np.shape(theta) + (4, 4))
    m[..., 0, 0], m[..., 0, 1], m[..., 1, 0], m[..., 1, 1] = c, -s, s, c
    m[..., 2, 2] = m[..., 3, 3] = 1.0
    return m


def joint_pose_matrix(aa: np.ndarray, fe: np.ndarray) -> np.ndarray:
    """The pose matrix P = R_Z(aa) R_X(fe) of eq. 3.18, (..., 4, 4), in closed form."""
    ca, sa, cf, sf = np.cos(aa), np.sin(aa), np.cos(fe), np.sin(fe)
    m = np.zeros(np.shape(aa) + (4, 4))
    m[..., 0, 0], m[..., 0, 1], m[..., 0, 2] = ca, -sa * cf, sa * sf
    m[..., 1, 0], m[..., 1, 1], m[..., 1, 2] = sa, ca * cf, -ca * sf
    m[..., 2, 1], m[..., 2, 2] = sf, cf
    m[..., 3, 3] = 1.0
    return m


def quat_from_axis_degrees(axis: Sequence[float], degrees: float) -> np.ndarray:
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    h = math.radians(degrees) / 2
    return np.array([*(a * math.sin(h)), math.cos(h)])


# ============================================================================================
# Quaternions (scalar last, as the pose vector)
# ============================================================================================

def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a b`` of quaternions (..., 4), scalar last: rotation b, then a."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack([aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw,
                     aw * bw - ax * bx - ay * by - az * bz], axis=-1)


def quat_from_axis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Unit quaternions (..., 4) of rotations by ``angle`` (..., rad) about ``axis`` (..., 3)."""
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    half = 0.5 * np.asarray(angle, dtype=np.float64)[..., None]
    return np.concatenate([axis * np.sin(half), np.cos(half)], axis=-1)


def quat_slerp(a: np.ndarray, b: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Spherical linear interpolation from ``a`` (s = 0) to ``b`` (s = 1) along the shorter arc.

    ``a``, ``b`` (..., 4) unit quaternions, ``s`` (...,) -> (..., 4) unit quaternions.
    """
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    s = np.asarray(s, dtype=np.float64)[..., None]
    dot = np.sum(a * b, axis=-1, keepdims=True)
    b = np.where(dot < 0, -b, b)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin_t = np.sin(theta)
    near = sin_t < 1e-9
    wa = np.where(near, 1.0 - s, np.sin((1.0 - s) * theta) / np.where(near, 1.0, sin_t))
    wb = np.where(near, s, np.sin(s * theta) / np.where(near, 1.0, sin_t))
    out = wa * a + wb * b
    return out / np.linalg.norm(out, axis=-1, keepdims=True)
