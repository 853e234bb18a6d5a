"""MoveIt's ``moveit_msgs/MoveItErrorCodes`` numbers, as the planner service answers them.

The core speaks these plain ints so that the service, the benchmark and the tests agree on
one table without importing ROS; ``urplanner_msgs_py/srv/PlanToPose`` carries the same
constants (tested). :func:`from_status` maps the outcome of a
:class:`~urplanner_core.planning.interface.PlanResult` (a
:class:`~urplanner_core.planning.interface.PlanStatus` string) onto them.
"""

from __future__ import annotations

from urplanner_core.planning.interface import PlanStatus

SUCCESS = 1
PLANNING_FAILED = -1
TIMED_OUT = -6
START_STATE_IN_COLLISION = -10
GOAL_IN_COLLISION = -12
INVALID_GOAL_CONSTRAINTS = -16
INVALID_ROBOT_STATE = -17
FRAME_TRANSFORM_FAILURE = -21
START_STATE_INVALID = -26
NO_IK_SOLUTION = -31
#: MoveIt's catch-all: an unexpected internal error (the service still answers).
FAILURE = 99999

#: Code → MoveIt's name, for messages and logs.
NAMES: dict[int, str] = {
    SUCCESS: "SUCCESS",
    PLANNING_FAILED: "PLANNING_FAILED",
    TIMED_OUT: "TIMED_OUT",
    START_STATE_IN_COLLISION: "START_STATE_IN_COLLISION",
    GOAL_IN_COLLISION: "GOAL_IN_COLLISION",
    INVALID_GOAL_CONSTRAINTS: "INVALID_GOAL_CONSTRAINTS",
    INVALID_ROBOT_STATE: "INVALID_ROBOT_STATE",
    FRAME_TRANSFORM_FAILURE: "FRAME_TRANSFORM_FAILURE",
    START_STATE_INVALID: "START_STATE_INVALID",
    NO_IK_SOLUTION: "NO_IK_SOLUTION",
    FAILURE: "FAILURE",
}

_FROM_STATUS = {
    PlanStatus.SUCCESS: SUCCESS,
    PlanStatus.START_INVALID: START_STATE_INVALID,
    PlanStatus.NO_IK_SOLUTION: NO_IK_SOLUTION,
    PlanStatus.TIMED_OUT: TIMED_OUT,
    PlanStatus.PLANNING_FAILED: PLANNING_FAILED,
}


def from_status(status: PlanStatus) -> int:
    """The MoveIt error code of a :class:`~urplanner_core.planning.interface.PlanStatus`."""
    try:
        return _FROM_STATUS[status]
    except KeyError:
        raise ValueError(f"unknown PlanResult status '{status}'") from None


def name(code: int) -> str:
    """MoveIt's name of ``code`` (``"UNKNOWN(<code>)"`` for others)."""
    return NAMES.get(code, f"UNKNOWN({code})")
