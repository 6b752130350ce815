"""Least-squares inverse kinematics: the 23-number pose (and optionally the hand's scale) that puts
the model's 21 keypoints on 21 target points.

Minimises, per variant b, ``sum_k w_k |FK(h_b)_k - x_k|^2`` (metres squared)
plus a weak prior ``(prior_m_per_rad |theta - theta_0|)^2`` that keeps the
joint angles near the start where the targets do not tell them apart, by
Levenberg-Marquardt on the project's batched forward kinematics
(:meth:`~handtrack_cli.model.HandModel.forward`): the Jacobian is exact
(:meth:`~handtrack_cli.model.HandModel.keypoint_jacobian`, from the same
forward call as the residuals), the step is solved for all variants at once, rotations are
updated multiplicatively (a small rotation vector in the camera frame), and
every step is projected into the pose space (angles clamped to their limits;
parameters pinned at a limit by the gradient are held there).

With ``fit_scale`` the model's keypoints are scaled about the wrist,
``x_k = t + s (FK(h)_k - t)``, which is exactly the hand model at
``hand_scale`` times ``s`` (every dimension scales with ``hand_scale``).

:func:`rigid_start` gives the starting orientation and position: a
Umeyama/Kabsch similarity alignment of the model's palm keypoints (wrist and
the four finger MCPs) to the targets.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model.hand import Kinematics
from ..pose import ANGLES, N_POSE, project_to_pose_space
from ..rotations import matrix_to_quaternion, quat_from_axis_angle, quat_multiply, vector_norm

PALM_KEYPOINTS = np.array([0, 5, 9, 13, 17])


@dataclass
class IKResult:
    """Fitted poses (B, 23), scales (B,) (1 without ``fit_scale``), per-keypoint distances (B, 21) m
    and the weighted RMS distance (B,) m, of B variants; ``best`` is the index of the lowest RMS."""

    poses: np.ndarray
    scales: np.ndarray
    errors_m: np.ndarray
    rms_m: np.ndarray

    @property
    def best(self) -> int:
        return int(np.nanargmin(self.rms_m)) if np.isfinite(self.rms_m).any() else 0


def _rotvec_quaternion(rv: np.ndarray) -> np.ndarray:
    """Quaternions (..., 4) of rotation vectors (..., 3) (axis times angle, radians)."""
    angle = vector_norm(rv)
    axis = np.where(angle[..., None] > 1e-12, rv / np.where(angle > 1e-12, angle, 1.0)[..., None], [1.0, 0.0, 0.0])
    return quat_from_axis_angle(axis, angle)


def _apply(poses: np.ndarray, scales: np.ndarray, delta: np.ndarray, fit_scale: bool):
    """Poses (..., 23) and scales (...,) moved by parameter steps (..., 22 or 23)."""
    out = poses.copy()
    out[..., :4] = quat_multiply(_rotvec_quaternion(delta[..., :3]), poses[..., :4])
    out[..., 4:7] = poses[..., 4:7] + delta[..., 3:6]
    out[..., ANGLES] = poses[..., ANGLES] + delta[..., 6:22]
    s = scales + delta[..., 22] if fit_scale else scales
    return out, s


def _scaled(kp: np.ndarray, poses: np.ndarray, scales: np.ndarray) -> np.ndarray:
    """Keypoints ``kp`` (B, 21, 3) of poses (B, 23) with the hand scaled by ``scales`` (B,) about the wrist."""
    wrist = poses[:, None, 4:7]
    return wrist + scales[:, None, None] * (kp - wrist)


def _jacobian(model, kin, poses: np.ndarray, scales: np.ndarray, sw: np.ndarray, prior: np.ndarray,
              fit_scale: bool) -> np.ndarray:
    """(B, n, 63 + 16): derivatives of the weighted residuals (keypoints, then the angle prior) with respect
    to the n = 22 (23 with ``fit_scale``) parameters of :func:`_apply`, at ``kin`` = the forward kinematics of
    ``poses`` (B, 23) with ``scales`` (B,) and square-root weights ``sw`` (B, 21, 1); ``prior`` (B, n, 16) the
    angle prior's rows, the same at every step."""
    b = len(poses)
    n = 23 if fit_scale else 22
    jac = np.empty((b, 21, 3, n))
    jac[..., :22] = model.keypoint_jacobian(kin)
    # scaled about the wrist: rotations and angles scale, the wrist's own position does not
    jac[..., :3] *= scales[:, None, None, None]
    jac[..., 6:22] *= scales[:, None, None, None]
    if fit_scale:
        jac[..., 22] = kin.keypoints - poses[:, None, 4:7]
    return np.concatenate([(sw[..., None] * jac).reshape(b, 63, n).transpose(0, 2, 1), prior], axis=2)


def fit_pose(model, targets: np.ndarray, initial: np.ndarray, weights: np.ndarray | None = None,
             iterations: int = 20, fit_scale: bool = False, initial_scale: np.ndarray | float = 1.0,
             prior_m_per_rad: float = 0.002, tolerance_m: float = 1e-5, hold_placement: bool = False) -> IKResult:
    """Fit B variants: ``targets`` (21, 3) or (B, 21, 3) metres (NaN rows are ignored),
    ``initial`` (B, 23) start poses, ``weights`` (21,) or (B, 21) per keypoint (default 1).

    ``fit_scale`` also fits the hand's scale (relative to ``model``), starting at
    ``initial_scale``; ``iterations`` LM steps at most; stops when no variant's RMS improves by
    ``tolerance_m``. ``hold_placement`` keeps each start's orientation and wrist position (only the joint
    angles, and the scale with ``fit_scale``, are fitted).
    """
    init = project_to_pose_space(np.atleast_2d(np.asarray(initial, dtype=np.float64)), model)
    b = len(init)
    x = np.broadcast_to(np.asarray(targets, dtype=np.float64), (b, 21, 3)).copy()
    w = np.ones((b, 21)) if weights is None else np.broadcast_to(np.asarray(weights, dtype=np.float64), (b, 21)).copy()
    missing = ~np.isfinite(x).all(axis=2)
    w[missing] = 0.0
    x[missing] = 0.0
    sw = np.sqrt(w)[..., None]  # (B, 21, 1)
    n = 23 if fit_scale else 22
    theta0 = init[:, ANGLES].copy()
    mu = prior_m_per_rad

    def residuals(poses, scales):
        kin = model.forward(poses)
        r = (sw * (_scaled(kin.keypoints, poses, scales) - x)).reshape(len(poses), -1)
        return np.concatenate([r, mu * (poses[:, ANGLES] - theta0)], axis=1), kin

    poses = init
    scales = np.broadcast_to(np.asarray(initial_scale, dtype=np.float64), (b,)).copy()
    lam = np.full(b, 1e-3)
    r, kin = residuals(poses, scales)
    cost = (r * r).sum(axis=1)
    eye = np.eye(n)
    prior = np.zeros((b, n, 16))  # d (mu (theta - theta_0)) / d theta: the prior's part of the Jacobian
    prior[:, np.arange(6, 22), np.arange(16)] = mu
    lower, upper = model.lower[ANGLES], model.upper[ANGLES]
    enough = tolerance_m ** 2 * max(1.0, w.sum(axis=1).max())  # an improvement below this stops the fit
    for _ in range(iterations):
        jac = _jacobian(model, kin, poses, scales, sw, prior, fit_scale)  # (B, n, m), exact
        g = np.einsum("bnm,bm->bn", jac, r)
        # angles at a limit that the gradient pushes further out are held
        ang = poses[:, ANGLES]
        held = np.zeros((b, n), bool)
        held[:, :6] = hold_placement
        held[:, 6:22] = ((ang <= lower + 1e-9) & (g[:, 6:22] > 0)) | ((ang >= upper - 1e-9) & (g[:, 6:22] < 0))
        jac = np.where(held[..., None], 0.0, jac)
        g = np.where(held, 0.0, g)
        jtj = np.einsum("bnm,bkm->bnk", jac, jac)
        diag = np.einsum("bnn->bn", jtj)
        a = jtj + (lam[:, None] * (diag + 1e-9))[:, :, None] * eye + held[:, :, None] * eye
        step = -np.linalg.solve(a, g[..., None])[..., 0]
        cand_p, cand_s = _apply(poses, scales, step, fit_scale)
        cand_p = project_to_pose_space(cand_p, model)
        cand_s = np.clip(cand_s, 0.5, 2.0)
        r_c, kin_c = residuals(cand_p, cand_s)
        cost_c = (r_c * r_c).sum(axis=1)
        better = cost_c < cost
        improvement = np.where(better, cost - cost_c, 0.0)
        poses = np.where(better[:, None], cand_p, poses)
        scales = np.where(better, cand_s, scales)
        r = np.where(better[:, None], r_c, r)
        kin = Kinematics(np.where(better[:, None, None], kin_c.keypoints, kin.keypoints),
                         np.where(better[:, None, None, None], kin_c.joint_transforms, kin.joint_transforms),
                         kin.primitive_shapes)
        cost = np.where(better, cost_c, cost)
        lam = np.where(better, lam / 3.0, lam * 4.0)
        if np.all(improvement < enough) and np.all(better | (lam > 1e6)):
            break
    kp = _scaled(kin.keypoints, poses, scales)
    err = np.where(missing, np.nan, np.linalg.norm(kp - x, axis=2))
    wsum = w.sum(axis=1)
    rms = np.sqrt(np.nansum(w * np.nan_to_num(err) ** 2, axis=1) / np.maximum(wsum, 1e-12))
    rms = np.where(wsum > 0, rms, np.nan)  # no target at all: no fit
    return IKResult(poses, scales, err, rms)


def rigid_start(model, targets: np.ndarray, angles: np.ndarray | None = None, with_scale: bool = False
                ) -> tuple[np.ndarray, float]:
    """A start pose (23,) for :func:`fit_pose`: joint ``angles`` (16,) (default 0) and the similarity
    (rotation, wrist position, and scale when ``with_scale``) that best maps the model's palm keypoints
    (wrist, four MCPs) onto ``targets`` (21, 3) (Umeyama 1991). Returns ``(pose, scale)``; the
    identity orientation at the targets' wrist when fewer than three palm targets are finite."""
    pose = np.zeros(N_POSE)
    pose[3] = 1.0
    if angles is not None:
        pose[ANGLES] = angles
    x = np.asarray(targets, dtype=np.float64)[PALM_KEYPOINTS]
    ok = np.isfinite(x).all(axis=1)
    local = model.forward(pose).keypoints[0][PALM_KEYPOINTS]  # wrist at the origin, identity orientation
    if ok.sum() < 3:
        finite = np.asarray(targets, dtype=np.float64)
        finite = finite[np.isfinite(finite).all(axis=1)]
        pose[4:7] = finite.mean(axis=0) if len(finite) else (0.0, 0.0, 0.5)
        return pose, 1.0
    a, y = local[ok], x[ok]
    ma, my = a.mean(axis=0), y.mean(axis=0)
    cov = (y - my).T @ (a - ma) / len(a)
    u, d, vt = np.linalg.svd(cov)
    sign = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt)) or 1.0])
    rot = u @ sign @ vt
    scale = float(np.trace(np.diag(d) @ sign) / ((a - ma) ** 2).sum(axis=1).mean()) if with_scale else 1.0
    t = my - scale * rot @ ma
    # the model's wrist is the hand-frame origin, so with the scale about the wrist the pose's t is t
    pose[:4] = matrix_to_quaternion(rot)
    pose[4:7] = t
    return pose, scale
