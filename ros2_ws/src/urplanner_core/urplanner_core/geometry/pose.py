"""Pose errors between the tool centre point (TCP) and the goal (paper Sec. III-B).

Euler convention used throughout: roll-pitch-yaw as in ROS / URDF ``rpy``, i.e.
R = Rz(gamma) @ Ry(beta) @ Rx(alpha) (extrinsic x-y-z, equivalently intrinsic z-y'-x'').
alpha (roll) and gamma (yaw) lie in [-pi, pi], beta (pitch) in [-pi/2, pi/2]. Near
beta = +-pi/2 (gimbal lock) roll and yaw are not unique; we then report yaw = 0.
"""

from __future__ import annotations

import math

import numpy as np


def position_error(p_tcp: np.ndarray, p_goal: np.ndarray) -> np.ndarray:
    """e_p = |p_goal - p_tcp| (m). p_tcp, p_goal: (..., 3). Returns (...,)."""
    delta = np.asarray(p_goal, dtype=float) - np.asarray(p_tcp, dtype=float)
    return np.sqrt(np.einsum("...i,...i->...", delta, delta))


def relative_rotation(R_tcp: np.ndarray, R_goal: np.ndarray) -> np.ndarray:
    """goal_R_tcp = R_goal^T R_tcp, the TCP orientation seen from the goal frame.

    R_tcp, R_goal: (..., 3, 3) world <- frame. Returns (..., 3, 3).
    """
    return np.einsum("...ki,...kj->...ij", np.asarray(R_goal, float), np.asarray(R_tcp, float))


def euler_delta(R_tcp: np.ndarray, R_goal: np.ndarray) -> np.ndarray:
    """(alpha, beta, gamma) roll-pitch-yaw of R_goal^T R_tcp (module convention).

    R_tcp, R_goal: (..., 3, 3). Returns (..., 3) in rad; zero when the poses coincide.
    """
    return euler_of(relative_rotation(R_tcp, R_goal))


def euler_of(rel: np.ndarray) -> np.ndarray:
    """Roll-pitch-yaw (module convention) of rotations ``rel (..., 3, 3)``: ``(..., 3)``."""
    r00, r10, r20 = rel[..., 0, 0], rel[..., 1, 0], rel[..., 2, 0]
    r21, r22 = rel[..., 2, 1], rel[..., 2, 2]
    r01, r11 = rel[..., 0, 1], rel[..., 1, 1]
    cos_beta = np.hypot(r00, r10)
    locked = cos_beta < 1e-9
    beta = np.arctan2(-r20, cos_beta)
    alpha = np.where(locked, np.arctan2(-r20 * r01, r11), np.arctan2(r21, r22))
    gamma = np.where(locked, 0.0, np.arctan2(r10, r00))
    return np.stack([alpha, beta, gamma], axis=-1)


def orientation_error_euler(R_tcp: np.ndarray, R_goal: np.ndarray) -> np.ndarray:
    """e_o = |alpha| + |beta| + |gamma| of :func:`euler_delta` (rad), as in the paper.

    R_tcp, R_goal: (..., 3, 3). Returns (...,) in [0, 2.5 pi].
    """
    return np.abs(euler_delta(R_tcp, R_goal)).sum(axis=-1)


def rotation_angle(R_a: np.ndarray, R_b: np.ndarray) -> np.ndarray:
    """Geodesic angle between two orientations, arccos((tr(R_a^T R_b) - 1) / 2).

    R_a, R_b: (..., 3, 3). Returns (...,) in [0, pi]. Evaluated as atan2(|axis part|, cos),
    which equals the clipped arccos but stays accurate for angles near 0 and pi.
    """
    return angle_of(relative_rotation(R_b, R_a))


def angle_of(rel: np.ndarray) -> np.ndarray:
    """Rotation angle of ``rel (..., 3, 3)`` in [0, π] (see :func:`rotation_angle`)."""
    cos = 0.5 * (rel[..., 0, 0] + rel[..., 1, 1] + rel[..., 2, 2] - 1.0)
    sx = rel[..., 2, 1] - rel[..., 1, 2]
    sy = rel[..., 0, 2] - rel[..., 2, 0]
    sz = rel[..., 1, 0] - rel[..., 0, 1]
    sin = 0.5 * np.sqrt(sx * sx + sy * sy + sz * sz)
    return np.arctan2(sin, np.clip(cos, -1.0, 1.0))


def _rotvec_single(r: np.ndarray) -> np.ndarray | None:
    """:func:`rotvec_of` of one matrix with scalar arithmetic (``None`` near π)."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = r.tolist()
    wx, wy, wz = r21 - r12, r02 - r20, r10 - r01
    sin = 0.5 * math.sqrt(wx * wx + wy * wy + wz * wz)
    angle = math.atan2(sin, min(1.0, max(-1.0, 0.5 * (r00 + r11 + r22 - 1.0))))
    if angle >= math.pi - 1e-3:
        return None
    factor = 0.5 + angle * angle / 12.0 if angle < 1e-4 else angle / (2.0 * math.sin(angle))
    return np.array([factor * wx, factor * wy, factor * wz])


def rotvec_of(rel: np.ndarray) -> np.ndarray:
    """Rotation vector (axis × angle) of ``rel (..., 3, 3)``: ``(..., 3)``, angle in [0, π].

    The same as scipy's ``Rotation.from_matrix(rel).as_rotvec()`` for proper rotations, at
    a fraction of its per-call cost on the single matrices of a servo loop. Near π, where
    the skew part vanishes, the axis comes from the symmetric part.
    """
    rel = np.asarray(rel, dtype=float)
    if rel.shape[-2:] == (3, 3) and rel.size == 9:
        single = _rotvec_single(rel.reshape(3, 3))
        if single is not None:
            return single.reshape(rel.shape[:-1])
    w = np.stack(
        [
            rel[..., 2, 1] - rel[..., 1, 2],
            rel[..., 0, 2] - rel[..., 2, 0],
            rel[..., 1, 0] - rel[..., 0, 1],
        ],
        axis=-1,
    )
    angle = angle_of(rel)
    sin = np.sin(angle)
    # Regular: w = 2 sin(θ) a. Small angles: θ / (2 sin θ) → 1/2 (+ θ²/12).
    small = angle < 1e-4
    with np.errstate(divide="ignore", invalid="ignore"):
        factor = np.where(small, 0.5 + angle * angle / 12.0, angle / (2.0 * sin))
    out = factor[..., None] * w
    if not np.any(angle >= np.pi - 1e-3):
        return out
    out = out.reshape(-1, 3)
    rel, w, angle = rel.reshape(-1, 3, 3), w.reshape(-1, 3), angle.reshape(-1)
    near_pi = angle >= np.pi - 1e-3
    if np.any(near_pi):
        r = rel[near_pi]
        cos = np.cos(angle[near_pi])
        # (R + Rᵀ)/2 = cos θ I + (1 − cos θ) a aᵀ: the column of the largest diagonal.
        sym = 0.5 * (r + np.swapaxes(r, -1, -2)) - cos[:, None, None] * np.eye(3)
        sym /= (1.0 - cos)[:, None, None]
        k = np.argmax(np.diagonal(sym, axis1=-2, axis2=-1), axis=-1)
        axis = sym[np.arange(len(k)), :, k]
        axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
        sign = np.where(np.sum(axis * w[near_pi], axis=-1) < 0.0, -1.0, 1.0)
        out[near_pi] = (sign * angle[near_pi])[:, None] * axis
    return out.reshape(factor.shape + (3,))
