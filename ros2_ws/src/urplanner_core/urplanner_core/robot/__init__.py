"""Robot models: URDF / spec / DH loading, link segments and batched forward kinematics."""

from urplanner_core.robot.chain import DHRow, KinematicChain, frame_poses, joint_poses
from urplanner_core.robot.model import (
    RobotModel,
    RobotModelError,
    SegmentSpec,
    available_robots,
    load_robot,
    load_robot_dh,
    load_robot_spec,
    models_dir,
    robot_from_dh,
    robot_from_urdf,
)

__all__ = [
    "DHRow",
    "KinematicChain",
    "RobotModel",
    "RobotModelError",
    "SegmentSpec",
    "available_robots",
    "frame_poses",
    "joint_poses",
    "load_robot",
    "load_robot_dh",
    "load_robot_spec",
    "models_dir",
    "robot_from_dh",
    "robot_from_urdf",
]
