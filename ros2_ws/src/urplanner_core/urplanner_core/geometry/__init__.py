"""Pure-numpy geometry of the parameterized task space: boxes, overlaps, pose errors, rewards.

No ROS imports; every function is batched over leading dims (configurations x segments x
boxes), see each docstring for shapes.
"""

from __future__ import annotations

from urplanner_core.geometry.boxes import Boxes, matrix_to_quat_xyzw, quat_xyzw_to_matrix
from urplanner_core.geometry.pose import (
    euler_delta,
    orientation_error_euler,
    position_error,
    relative_rotation,
    rotation_angle,
)
from urplanner_core.geometry.rewards import (
    CapsuleBoxDistance,
    RewardConfig,
    aux_reward,
    box_surface_points,
    car_reward,
    cor_reward,
    integrative_reward,
    plr_reward,
    points_segments_min_distance,
    pose_reward,
    reached,
)
from urplanner_core.geometry.slab import (
    segment_box_overlap,
    segment_lengths,
    segments_collide,
    uoar,
)

__all__ = [
    "Boxes",
    "CapsuleBoxDistance",
    "RewardConfig",
    "aux_reward",
    "box_surface_points",
    "car_reward",
    "cor_reward",
    "euler_delta",
    "integrative_reward",
    "matrix_to_quat_xyzw",
    "orientation_error_euler",
    "plr_reward",
    "points_segments_min_distance",
    "pose_reward",
    "position_error",
    "quat_xyzw_to_matrix",
    "reached",
    "relative_rotation",
    "rotation_angle",
    "segment_box_overlap",
    "segment_lengths",
    "segments_collide",
    "uoar",
]
