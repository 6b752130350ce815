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
def quaternion_to_matrix(q: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of quaternions (..., 4) ``qx qy qz qw`` (scalar last).

    The quaternion is normalised first; a zero quaternion is the identity. ``out``: an array to
    write the matrices into (any (..., 3, 3) view, such as the rotation block of (..., 4, 4)
    transforms). The kinematics calls this for every swarm generation and every inverse-kinematics
    step, where numpy's per-call overhead is the cost, so the nine entries come from one table of
    the quaternion's products (:data:`_MATRIX_TERMS`) in a few calls: ``1 - 2 (yy + zz)``,
    ``2 (xy - wz)``, ... each computed in that order, as written out.
    """
    q = np.asarray(q, dtype=np.float64)
    sq = q * q
    n = np.sqrt(sq[..., 0] + sq[..., 1] + sq[..., 2] + sq[..., 3])  # np.linalg.norm's sum, in its order
    ok = n > 1e-12
    if not ok.all():
        q = np.where(ok[..., None], q, [0.0, 0.0, 0.0, 1.0])
        n = np.where(ok, n, 1.0)
    qn = q / n[..., None]
    products = (qn[..., :, None] * qn[..., None, :]).reshape(q.shape[:-1] + (16,))  # q_i q_j at 4 i + j
    first, second, sign = _MATRIX_TERMS
    r = 2.0 * (products[..., first] + sign * products[..., second])  # 2 (a +- b), row by row
    r[..., _MATRIX_DIAGONAL] = 1.0 - r[..., _MATRIX_DIAGONAL]  # 1 - 2 (a + b)
    out = np.empty(q.shape[:-1] + (3, 3)) if out is None else out
    out[...] = r.reshape(q.shape[:-1] + (3, 3))
    return out


# the rotation matrix of a unit quaternion, row by row: entry = 2 (first + sign * second) (minus from 1 on the
# diagonal), of the products q_i q_j (x y z w = 0 1 2 3) at 4 i + j
_X, _Y, _Z, _W = range(4)
_MATRIX_TERMS = (
    np.array([4 * _Y + _Y, 4 * _X + _Y, 4 * _X + _Z, 4 * _X + _Y, 4 * _X + _X, 4 * _Y + _Z, 4 * _X + _Z,
              4 * _Y + _Z, 4 * _X + _X]),  # yy, xy, xz | xy, xx, yz | xz, yz, xx
    np.array([4 * _Z + _Z, 4 * _W + _Z, 4 * _W + _Y, 4 * _W + _Z, 4 * _Z + _Z, 4 * _W + _X, 4 * _W + _Y,
              4 * _W + _X, 4 * _Y + _Y]),  # zz, wz, wy | wz, zz, wx | wy, wx, yy
    np.array([1.0, -1.0, 1.0, 1.0, 1.0, -1.0, -1.0, 1.0, 1.0]),
)
_MATRIX_DIAGONAL = np.array([0, 4, 8])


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
    ax, ay, az, aw = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bx, by, bz, bw = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = aw * bx + ax * bw + ay * bz - az * by
    out[..., 1] = aw * by - ax * bz + ay * bw + az * bx
    out[..., 2] = aw * bz + ax * by - ay * bx + az * bw
    out[..., 3] = aw * bw - ax * bx - ay * by - az * bz
    return out


def vector_norm(v: np.ndarray) -> np.ndarray:
    """Euclidean lengths (...,) of 3-vectors (..., 3): ``np.linalg.norm(v, axis=-1)`` to the bit (its sum,
    in its order), without its per-call overhead."""
    v = np.asarray(v, dtype=np.float64)
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    return np.sqrt(x * x + y * y + z * z)


def quat_from_axis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Unit quaternions (..., 4) of rotations by ``angle`` (..., rad) about ``axis`` (..., 3)."""
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / vector_norm(axis)[..., None]
    half = 0.5 * np.asarray(angle, dtype=np.float64)
    out = np.empty(np.broadcast_shapes(axis.shape[:-1], half.shape) + (4,))
    out[..., :3] = axis * np.sin(half)[..., None]
    out[..., 3] = np.cos(half)
    return out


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
