"""Inverse kinematics for redundant arms: batched damped least squares over many seeds.

Used by the classical baseline (IK + OMPL), by scene feasibility checks and by tests —
URPlanner itself is IK-free. All seeds iterate together as one batch, with the geometric
Jacobian of the same chain as the batched FK (checked against pinocchio in the tests).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from urplanner_core.geometry.pose import rotvec_of
from urplanner_core.robot.chain import joint_poses
from urplanner_core.robot.model import RobotModel


@dataclass(frozen=True)
class IKConfig:
    """Damped-least-squares IK settings.

    Attributes:
        seeds: random seeds iterated together (plus the start configuration, if given).
        max_iters: iterations per solve.
        damping: λ of (JᵀJ + λ²I)⁻¹Jᵀ; larger is more robust near singularities.
        step_limit: largest joint change per iteration (rad).
        position_tolerance: convergence threshold on the TCP position error (m).
        orientation_tolerance: convergence threshold on the rotation angle (rad).
        orientation_weight: weight of the rotation error (m/rad) in the stacked residual.
    """

    seeds: int = 24
    max_iters: int = 200
    damping: float = 0.05
    step_limit: float = 0.3
    position_tolerance: float = 1e-5
    orientation_tolerance: float = 1e-4
    orientation_weight: float = 0.3

    def __post_init__(self) -> None:
        if self.seeds < 1 or self.max_iters < 1:
            raise ValueError("IKConfig: seeds and max_iters must be >= 1")
        if min(self.damping, self.step_limit, self.position_tolerance) <= 0:
            raise ValueError("IKConfig: damping, step_limit and tolerances must be > 0")


@dataclass(frozen=True)
class IKResult:
    """Converged IK solutions, best first.

    Attributes:
        solutions: ``(n, dof)`` within joint limits; collision-free ones first, then by
            joint-space distance to the start configuration.
        collision_free: ``(n,)`` flags from the collision function (all True without one).
        position_errors, orientation_errors: ``(n,)`` residuals (m, rad).
    """

    solutions: np.ndarray
    collision_free: np.ndarray
    position_errors: np.ndarray
    orientation_errors: np.ndarray

    @property
    def found(self) -> bool:
        """At least one converged solution."""
        return len(self.solutions) > 0

    @property
    def best_free(self) -> np.ndarray | None:
        """The best collision-free solution, or ``None``."""
        idx = np.flatnonzero(self.collision_free)
        return self.solutions[idx[0]] if idx.size else None


def pose_residual(
    robot: RobotModel, q: np.ndarray, base_T_goal: np.ndarray, tcp_idx: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Position error (B, 3), rotation-vector error (B, 3) in the base frame, joint poses.

    ``q (B, dof)``; the third result ``(B, dof + 1, 4, 4)`` holds the joint poses and the TCP
    pose last, the input of :func:`geometric_jacobian`.
    """
    joints = joint_poses(robot.chain, q)
    # The TCP from the joint poses just computed (frame_poses would redo the chain).
    j = int(robot.chain.frame_joint[tcp_idx])
    parent = joints[:, j] if j >= 0 else np.eye(4)
    tcp = parent @ robot.chain.joint_T_frame[tcp_idx]
    e_pos = base_T_goal[:3, 3] - tcp[:, :3, 3]
    r_err = base_T_goal[:3, :3] @ np.transpose(tcp[:, :3, :3], (0, 2, 1))
    e_rot = rotvec_of(r_err)
    return e_pos, e_rot, np.concatenate([joints, tcp[:, None]], axis=1)


def geometric_jacobian(robot: RobotModel, poses: np.ndarray) -> np.ndarray:
    """Geometric Jacobian (B, 6, dof) in the base frame from joint poses + TCP (last)."""
    joints = poses[:, :-1]
    p_tcp = poses[:, -1, :3, 3]
    axes = np.einsum("bjik,jk->bji", joints[:, :, :3, :3], robot.chain.axes)
    lin = np.cross(axes, p_tcp[:, None, :] - joints[:, :, :3, 3])
    return np.concatenate([np.transpose(lin, (0, 2, 1)), np.transpose(axes, (0, 2, 1))], 1)


def solve_ik(
    robot: RobotModel,
    base_T_goal: np.ndarray,
    rng: np.random.Generator,
    q_start: np.ndarray | None = None,
    config: IKConfig | None = None,
    in_collision: Callable[[np.ndarray], np.ndarray] | None = None,
) -> IKResult:
    """Solve ``tcp_pose(q) = base_T_goal`` from random seeds (and ``q_start``).

    Args:
        robot: the arm.
        base_T_goal: ``(4, 4)`` goal TCP pose in the base frame.
        rng: source of the random seeds.
        q_start: ``(dof,)`` start configuration: used as a seed and to rank solutions.
        config: solver settings.
        in_collision: ``(B, dof) -> (B,) bool``; collision-free solutions are ranked first.

    Returns:
        The distinct converged solutions (duplicates within 1e-3 rad merged).
    """
    cfg = config or IKConfig()
    base_T_goal = np.asarray(base_T_goal, dtype=float)
    if base_T_goal.shape != (4, 4) or not np.all(np.isfinite(base_T_goal)):
        raise ValueError("base_T_goal must be a finite (4, 4) pose")
    lo, hi = robot.lower, robot.upper
    seeds = rng.uniform(lo, hi, (cfg.seeds, robot.dof))
    if q_start is not None:
        seeds = np.vstack([robot.clip(np.asarray(q_start, dtype=float)), seeds])
    q = seeds.copy()
    tcp_idx = robot.chain.frame_index(robot.tcp_frame)
    weight = np.array([1.0, 1.0, 1.0] + [cfg.orientation_weight] * 3)
    eye = np.eye(6) * cfg.damping**2
    for _ in range(cfg.max_iters):
        e_pos, e_rot, poses = pose_residual(robot, q, base_T_goal, tcp_idx)
        pos_err = np.linalg.norm(e_pos, axis=1)
        rot_err = np.linalg.norm(e_rot, axis=1)
        done = (pos_err < cfg.position_tolerance) & (rot_err < cfg.orientation_tolerance)
        if np.all(done):
            break
        jac = geometric_jacobian(robot, poses) * weight[None, :, None]
        err = np.concatenate([e_pos, e_rot], axis=1) * weight
        jjt = jac @ np.transpose(jac, (0, 2, 1)) + eye
        dq = np.einsum("bji,bj->bi", jac, np.linalg.solve(jjt, err[..., None])[..., 0])
        scale = np.maximum(1.0, np.max(np.abs(dq), axis=1) / cfg.step_limit)
        dq = dq / scale[:, None]
        dq[done] = 0.0
        q = np.clip(q + dq, lo, hi)
    e_pos, e_rot, _ = pose_residual(robot, q, base_T_goal, tcp_idx)
    pos_err = np.linalg.norm(e_pos, axis=1)
    rot_err = np.linalg.norm(e_rot, axis=1)
    ok = (pos_err < cfg.position_tolerance * 10) & (rot_err < cfg.orientation_tolerance * 10)
    q, pos_err, rot_err = q[ok], pos_err[ok], rot_err[ok]
    keep: list[int] = []
    for i in range(len(q)):
        if all(np.max(np.abs(q[i] - q[k])) > 1e-3 for k in keep):
            keep.append(i)
    q, pos_err, rot_err = q[keep], pos_err[keep], rot_err[keep]
    free = ~in_collision(q) if (in_collision is not None and len(q)) else np.ones(len(q), bool)
    ref = robot.clip(np.asarray(q_start, dtype=float)) if q_start is not None else None
    dist = np.linalg.norm(q - ref, axis=1) if ref is not None else np.zeros(len(q))
    order = np.lexsort((dist, ~free))
    return IKResult(q[order], free[order], pos_err[order], rot_err[order])
