"""Pose, integrative and comparison obstacle rewards (paper Eqs. 3.9-3.10, Sec. VII-B1).

UOAR itself lives in :mod:`urplanner_core.geometry.slab`. The comparison rewards replace
only Eq. 3.8: CAR (linear in the minimum distance MD), COR (quadratic in MD), both on the
exact capsule-box distance from coal, and PLR (CAR's function on the MD between the links'
segments and points sampled on the box surfaces).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import coal
import numpy as np

from urplanner_core.geometry.boxes import Boxes


@dataclass(frozen=True)
class RewardConfig:
    """Weights and tolerances of the integrative reward r = r_pose + zeta r_UOAR."""

    zeta: float = 1.0
    """Weight of the UOAR in Eq. 3.10 (Table I: 1)."""
    position_scale: float = 1.0
    """Length (m) that normalises e_p in Eq. 3.9; about the arm's reach."""
    orientation_scale: float = math.pi
    """Angle (rad) that normalises the Euler-sum e_o in Eq. 3.9."""
    position_tolerance: float = 0.01
    """phi_G needs e_p <= this (m)."""
    orientation_tolerance: float = 0.05
    """phi_G needs the geodesic angle to the goal <= this (rad). The paper tests e_o; the
    geodesic angle is used instead because the Euler sum is not a metric (it jumps at the
    +-pi wrap and near gimbal lock), which would make the success test depend on the goal."""
    aux_weight: float = 0.5
    """Peak value of phi_aux, reached at zero pose error."""
    aux_position_scale: float = 0.05
    """Decay length (m) of the position term of phi_aux."""
    aux_orientation_scale: float = 0.2
    """Decay angle (rad) of the orientation term of phi_aux."""
    goal_bonus: float = 1.0
    """phi_G when the goal is reached (the paper: one)."""

    def __post_init__(self) -> None:
        for name in (
            "position_scale",
            "orientation_scale",
            "position_tolerance",
            "orientation_tolerance",
            "aux_position_scale",
            "aux_orientation_scale",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"RewardConfig.{name} must be finite and > 0, got {value}")
        for name in ("zeta", "aux_weight", "goal_bonus"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"RewardConfig.{name} must be finite and >= 0, got {value}")


def reached(e_p: np.ndarray, angle: np.ndarray, cfg: RewardConfig) -> np.ndarray:
    """Goal test D: e_p (...,) m and geodesic angle (...,) rad within tolerance -> bool (...,)."""
    return (np.asarray(e_p) <= cfg.position_tolerance) & (
        np.asarray(angle) <= cfg.orientation_tolerance
    )


def aux_reward(e_p: np.ndarray, e_o: np.ndarray, cfg: RewardConfig) -> np.ndarray:
    """phi_aux = aux_weight * (exp(-e_p / s_p) + exp(-e_o / s_o)) / 2. e_p, e_o: (...,).

    Our stand-in: the paper takes phi_aux from eqs. (12)-(13) of another paper that we do not
    have, saying only that it further reduces the pose error. The linear term of Eq. 3.9 has
    the same slope everywhere; this bounded term adds slope that grows as the error shrinks,
    so small residual errors still pay off, and it never outweighs phi_G.
    """
    e_p = np.asarray(e_p, dtype=float)
    e_o = np.asarray(e_o, dtype=float)
    return (
        cfg.aux_weight
        * 0.5
        * (np.exp(-e_p / cfg.aux_position_scale) + np.exp(-e_o / cfg.aux_orientation_scale))
    )


def pose_reward(
    e_p: np.ndarray, e_o: np.ndarray, angle: np.ndarray, cfg: RewardConfig
) -> np.ndarray:
    """r_pose = -(e_p / s_p + e_o / s_o) + phi_aux + phi_G, Eq. 3.9.

    e_p: (...,) position error (m); e_o: (...,) Euler-sum orientation error (rad);
    angle: (...,) geodesic angle (rad), used only by the goal test. Returns (...,).
    """
    e_p = np.asarray(e_p, dtype=float)
    e_o = np.asarray(e_o, dtype=float)
    linear = -(e_p / cfg.position_scale + e_o / cfg.orientation_scale)
    phi_goal = np.where(reached(e_p, angle, cfg), cfg.goal_bonus, 0.0)
    return linear + aux_reward(e_p, e_o, cfg) + phi_goal


def integrative_reward(r_pose: np.ndarray, r_uoar: np.ndarray, cfg: RewardConfig) -> np.ndarray:
    """r = r_pose + zeta r_UOAR, Eq. 3.10. r_pose, r_uoar: (...,). Returns (...,)."""
    return np.asarray(r_pose, dtype=float) + cfg.zeta * np.asarray(r_uoar, dtype=float)


def _check_d_safe(d_safe: float) -> None:
    if not (math.isfinite(d_safe) and d_safe > 0.0):
        raise ValueError(f"d_safe must be finite and > 0, got {d_safe}")


def car_reward(d: np.ndarray, d_safe: float) -> np.ndarray:
    """CAR-style linear repulsion -max(0, d_safe - d) / d_safe. d: (...,) MD (m).

    0 when clear by d_safe, -1 at contact, below -1 when penetrating (d < 0).
    """
    _check_d_safe(d_safe)
    return -np.maximum(0.0, d_safe - np.asarray(d, dtype=float)) / d_safe


def cor_reward(d: np.ndarray, d_safe: float) -> np.ndarray:
    """COR-style quadratic repulsion -(max(0, d_safe - d) / d_safe)^2. d: (...,) MD (m).

    Only COR's repulsive part: its attraction part pulls towards the goal, which r_pose
    already does when this term replaces Eq. 3.8.
    """
    _check_d_safe(d_safe)
    return -np.square(np.maximum(0.0, d_safe - np.asarray(d, dtype=float)) / d_safe)


def box_surface_points(boxes: Boxes, spacing: float) -> np.ndarray:
    """Points on the box surfaces at equal intervals <= spacing, world frame: (P, 3).

    Each box gets a lattice with n_i = ceil(2 h_i / spacing) intervals per axis (corners
    included); its surface nodes are kept. Pass expanded boxes to sample expanded surfaces.
    """
    if not (math.isfinite(spacing) and spacing > 0.0):
        raise ValueError(f"spacing must be finite and > 0, got {spacing}")
    clouds = [np.zeros((0, 3))]
    for world_T_box, half in zip(boxes.world_T_box, boxes.half_extents, strict=True):
        counts = np.maximum(np.ceil(2.0 * half / spacing).astype(int), 1)
        axes = [np.arange(n + 1) for n in counts]
        idx = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        on_surface = np.any((idx == 0) | (idx == counts), axis=-1)
        local = (idx[on_surface] / counts * 2.0 - 1.0) * half
        clouds.append(local @ world_T_box[:3, :3].T + world_T_box[:3, 3])
    return np.concatenate(clouds, axis=0)


def points_segments_min_distance(
    p_start: np.ndarray, p_end: np.ndarray, points: np.ndarray
) -> np.ndarray:
    """Smallest distance between any point and any segment (m).

    p_start, p_end: (..., S, 3); points: (P, 3). Returns (...,); inf when P = 0.
    Expanded squared distances (all terms by matmul) keep the (..., S, P) work vectorized.
    """
    p_start = np.asarray(p_start, dtype=float)
    p_end = np.asarray(p_end, dtype=float)
    points = np.asarray(points, dtype=float)
    if points.shape[0] == 0:
        return np.full(np.broadcast_shapes(p_start.shape, p_end.shape)[:-2], np.inf)
    delta = p_end - p_start
    len_sq = np.einsum("...i,...i->...", delta, delta)[..., None]
    start_sq = np.einsum("...i,...i->...", p_start, p_start)[..., None]
    points_sq = np.einsum("pi,pi->p", points, points)
    w_dot_d = delta @ points.T - np.einsum("...i,...i->...", p_start, delta)[..., None]
    w_sq = points_sq - 2.0 * (p_start @ points.T) + start_sq
    lam = np.clip(w_dot_d / np.where(len_sq > 0.0, len_sq, 1.0), 0.0, 1.0)
    dist_sq = w_sq - 2.0 * lam * w_dot_d + lam * lam * len_sq
    return np.sqrt(np.maximum(dist_sq.min(axis=(-2, -1)), 0.0))


def plr_reward(
    p_start: np.ndarray, p_end: np.ndarray, points: np.ndarray, radius: float, d_safe: float
) -> np.ndarray:
    """Points-to-line reward (Sec. VII-B1): CAR's function of the points-to-segments MD.

    p_start, p_end: (..., S, 3); points: (P, 3) from :func:`box_surface_points`.
    MD = min point-segment distance - radius, with radius the link radius (use 0 when the
    points lie on boxes already expanded by it). Returns (...,). Like the paper's PLR, it
    only sees the surface: a segment deep inside a large box can look clear.
    """
    md = points_segments_min_distance(p_start, p_end, points) - radius
    return car_reward(md, d_safe)


def _z_to_direction(unit: np.ndarray) -> np.ndarray:
    """A rotation taking the local z axis onto ``unit`` (3,)."""
    c = float(unit[2])
    if c < -1.0 + 1e-12:
        return np.diag([1.0, -1.0, -1.0])
    v = np.array([-unit[1], unit[0], 0.0])  # z x unit
    vx = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return np.eye(3) + vx + vx @ vx / (1.0 + c)


class CapsuleBoxDistance:
    """Exact signed distance between capsule links and boxes, via coal (for CAR / COR).

    Built once from unexpanded boxes and the link radius a_r; each link is the capsule of
    its segment (axis along the capsule's local z). Negative distances are penetration depths.
    """

    def __init__(self, boxes: Boxes, radius: float) -> None:
        if not (math.isfinite(radius) and radius >= 0.0):
            raise ValueError(f"radius must be finite and >= 0, got {radius}")
        self.radius = float(radius)
        self.objects = [
            coal.CollisionObject(
                coal.Box(*(2.0 * half)), np.array(world_T_box[:3, :3]), world_T_box[:3, 3]
            )
            for world_T_box, half in zip(boxes.world_T_box, boxes.half_extents, strict=True)
        ]
        self._request = coal.DistanceRequest()
        self._request.enable_signed_distance = True
        self._result = coal.DistanceResult()

    def min_distance(self, p_start: np.ndarray, p_end: np.ndarray) -> float:
        """Minimum capsule-box distance (m) for one configuration; inf without boxes.

        p_start, p_end: (S, 3) world.
        """
        p_start = np.asarray(p_start, dtype=float).reshape(-1, 3)
        p_end = np.asarray(p_end, dtype=float).reshape(-1, 3)
        best = math.inf
        for start, end in zip(p_start, p_end, strict=True):
            axis = end - start
            length = float(np.linalg.norm(axis))
            rot = _z_to_direction(axis / length) if length > 0.0 else np.eye(3)
            capsule = coal.CollisionObject(
                coal.Capsule(self.radius, length), rot, 0.5 * (start + end)
            )
            for obj in self.objects:
                self._result.clear()
                best = min(best, coal.distance(capsule, obj, self._request, self._result))
        return best

    def min_distances(self, p_start: np.ndarray, p_end: np.ndarray) -> np.ndarray:
        """Batched :meth:`min_distance`. p_start, p_end: (B, S, 3). Returns (B,)."""
        return np.array([self.min_distance(s, e) for s, e in zip(p_start, p_end, strict=True)])
