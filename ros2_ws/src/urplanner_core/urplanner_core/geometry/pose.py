"""Pose errors between the tool centre point (TCP) and the goal (paper Sec. III-B).

Euler convention used throughout: roll-pitch-yaw as in ROS / URDF ``rpy``, i.e.
R = Rz(gamma) @ Ry(beta) @ Rx(alpha) (extrinsic x-y-z, equivalently intrinsic z-y'-x'').
alpha (roll) and gamma (yaw) lie in [-pi, pi], beta (pitch) in [-pi/2, pi/2]. Near
beta = +-pi/2 (gimbal lock) roll and yaw are not unique; we then report yaw = 0.
"""

from __future__ import annotations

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
