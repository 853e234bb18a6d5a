"""Messages of the straight-line tool motions: ``~/plan_cartesian`` (``PlanCartesian``, like
MoveIt's ``compute_cartesian_path``) and ``MoveToPose`` goals with ``cartesian_waypoints``.

The planning itself is the core's :func:`~urplanner_core.planning.cartesian.plan_cartesian`
in the live scene's current state (held objects included); this module only converts.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from geometry_msgs.msg import Pose, PoseStamped
from std_msgs.msg import Header

from urplanner_core.planning import errors
from urplanner_core.planning.cartesian import CartesianRequest, CartesianResponse
from urplanner_core.planning.pipeline import PlanningResponse
from urplanner_core.robot.model import RobotModel
from urplanner_msgs_py.srv import PlanCartesian
from urplanner_ros import conversions

#: Tool travel between solved poses when a request gives 0 (m), as MoveIt's usual eef_step.
DEFAULT_MAX_STEP = 0.01
#: Most waypoints one request may give.
MAX_WAYPOINTS = 1000


def waypoints_to_base(
    header: Header, waypoints: Sequence[Pose], to_base: Callable[[PoseStamped], np.ndarray]
) -> np.ndarray:
    """``(K, 4, 4)`` base-frame tool poses of the waypoints (frame of ``header``);
    :class:`~urplanner_ros.conversions.ConversionError` for none, too many, or a bad one."""
    if not waypoints:
        raise conversions.ConversionError(
            errors.INVALID_GOAL_CONSTRAINTS, "no waypoints: give at least one tool pose"
        )
    if len(waypoints) > MAX_WAYPOINTS:
        raise conversions.ConversionError(
            errors.INVALID_GOAL_CONSTRAINTS,
            f"{len(waypoints)} waypoints, more than the {MAX_WAYPOINTS} allowed",
        )
    poses = []
    for k, pose in enumerate(waypoints):
        try:
            poses.append(to_base(PoseStamped(header=header, pose=pose)))
        except conversions.ConversionError as exc:
            raise conversions.ConversionError(exc.code, f"waypoint {k}: {exc}") from None
    return np.stack(poses)


def cartesian_request(
    base_T_waypoints: np.ndarray,
    q_start: np.ndarray,
    allowed_contacts: Sequence[str],
    max_step: float = 0.0,
    jump_threshold: float = 0.0,
    path_tolerance: float = 0.0,
    avoid_collisions: bool = True,
    velocity_scaling: float = 0.0,
    acceleration_scaling: float = 0.0,
    timeout: float = 0.0,
) -> CartesianRequest:
    """The core request of a message's fields (0 = defaults)."""
    return CartesianRequest(
        waypoints=base_T_waypoints,
        q_start=q_start,
        max_step=float(max_step) or DEFAULT_MAX_STEP,
        jump_threshold=float(jump_threshold),
        path_tolerance=float(path_tolerance),
        allowed_contacts=tuple(str(n) for n in allowed_contacts),
        avoid_collisions=bool(avoid_collisions),
        velocity_scaling=float(velocity_scaling),
        acceleration_scaling=float(acceleration_scaling),
        timeout=float(timeout),
    )


def tcp_path(robot: RobotModel, answer: CartesianResponse) -> np.ndarray | None:
    """``(N, 3)`` TCP positions along the answer's trajectory (base frame)."""
    if answer.trajectory is None:
        return None
    return robot.tcp_pose(np.asarray(answer.trajectory.positions))[:, :3, 3]


def as_planning_response(
    answer: CartesianResponse, robot: RobotModel, scene_version: int
) -> PlanningResponse:
    """A ``MoveToPose`` goal's answer: only a path achieved in full is a trajectory to
    execute; a partial one is PLANNING_FAILED with the fraction and the reason."""
    if not answer.success:
        return PlanningResponse(
            answer.error_code, answer.message, planning_time=answer.planning_time,
            scene_version=scene_version,
        )  # fmt: skip
    if not answer.complete:
        return PlanningResponse(
            errors.PLANNING_FAILED,
            f"the Cartesian path is achieved only to {answer.fraction:.1%}: {answer.message}",
            planning_time=answer.planning_time,
            scene_version=scene_version,
        )
    path = tcp_path(robot, answer)
    return PlanningResponse(
        errors.SUCCESS,
        answer.message,
        trajectory=answer.trajectory,
        path=answer.path,
        planning_time=answer.planning_time,
        path_length=float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum()),
        min_clearance=answer.min_clearance,
        position_error=answer.position_error,
        orientation_error=answer.orientation_error,
        policy_used="cartesian",
        tcp_path=path,
        scene_version=scene_version,
    )


def fill(
    answer: CartesianResponse,
    response: PlanCartesian.Response,
    base_frame: str,
    joint_names: Sequence[str],
    scene_version: int,
) -> PlanCartesian.Response:
    """``response`` of ``answer``."""
    response.error_code = int(answer.error_code)
    response.message = answer.message
    response.fraction = float(answer.fraction)
    response.planning_time = float(answer.planning_time)
    response.allowed_contacts = list(answer.allowed)
    response.scene_version = int(scene_version)
    if answer.trajectory is not None:
        response.trajectory = conversions.trajectory_to_msg(
            answer.trajectory, base_frame, list(joint_names)
        )
        response.min_clearance = float(answer.min_clearance)
    return response


__all__ = [
    "DEFAULT_MAX_STEP",
    "MAX_WAYPOINTS",
    "as_planning_response",
    "cartesian_request",
    "fill",
    "tcp_path",
    "waypoints_to_base",
]
