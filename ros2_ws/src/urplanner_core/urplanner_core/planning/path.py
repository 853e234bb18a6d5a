"""The joint path every planner returns: waypoints in the robot's joint order.

A plain geometric path (no timing); the planner service time-parameterizes it. The classical
baseline (IK + OMPL) and the learned planners return the same type, so verification,
metrics and plots treat them alike.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from urplanner_core.env.space import densify
from urplanner_core.scene.scene import Scene


@dataclass(frozen=True)
class JointPath:
    """A collision-checked joint path.

    Attributes:
        joint_names: ``(dof,)`` joints, in the order of the columns of ``positions``.
        positions: ``(T, dof)`` waypoints (rad), start first; read-only.
        planner: name of the planner that produced it.
        planning_time: wall time spent producing it (s), IK included where used.
    """

    joint_names: tuple[str, ...]
    positions: np.ndarray
    planner: str
    planning_time: float

    def __post_init__(self) -> None:
        positions = np.array(self.positions, dtype=float)
        if positions.ndim != 2 or len(positions) == 0:
            raise ValueError("JointPath: positions must be (T, dof) with T >= 1")
        if positions.shape[1] != len(self.joint_names):
            raise ValueError(
                f"JointPath: {positions.shape[1]} columns for {len(self.joint_names)} joints"
            )
        if not np.all(np.isfinite(positions)):
            raise ValueError("JointPath: positions must be finite")
        if self.planning_time < 0:
            raise ValueError("JointPath: planning_time must be >= 0")
        positions.setflags(write=False)
        object.__setattr__(self, "joint_names", tuple(self.joint_names))
        object.__setattr__(self, "positions", positions)

    def __len__(self) -> int:
        return len(self.positions)

    @property
    def start(self) -> np.ndarray:
        """``(dof,)`` first waypoint."""
        return self.positions[0]

    @property
    def end(self) -> np.ndarray:
        """``(dof,)`` last waypoint."""
        return self.positions[-1]

    def joint_length(self) -> float:
        """Joint-space length: sum of the Euclidean norms of the waypoint steps (rad)."""
        return float(np.linalg.norm(np.diff(self.positions, axis=0), axis=1).sum())

    def dense(self, max_step: float = 0.01) -> np.ndarray:
        """``(T', dof)`` the path linearly interpolated to at most ``max_step`` rad per joint."""
        return densify(self.positions, max_step)[0]

    def tcp_path(self, scene: Scene, max_step: float | None = 0.01) -> np.ndarray:
        """``(T', 3)`` TCP positions in the robot base frame.

        Args:
            scene: the workcell whose robot executes the path.
            max_step: densify first (rad per joint); ``None`` uses the waypoints only.
        """
        if tuple(scene.robot.joint_names) != self.joint_names:
            raise ValueError(f"JointPath: joints do not match robot '{scene.robot.name}'")
        q = self.positions if max_step is None else self.dense(max_step)
        return scene.robot.tcp_pose(q)[:, :3, 3]

    def tcp_length(self, scene: Scene, max_step: float = 0.01) -> float:
        """TCP path length (m) of the densified path: the arcs between waypoints count."""
        tcp = self.tcp_path(scene, max_step)
        return float(np.linalg.norm(np.diff(tcp, axis=0), axis=1).sum())
