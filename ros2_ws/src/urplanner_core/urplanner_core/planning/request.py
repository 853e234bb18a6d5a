"""A planning request, its validation (:func:`resolve`) and the response."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from urplanner_core.clearance import ExactClearance
from urplanner_core.env.segments import SegmentChecker
from urplanner_core.env.space import in_collision
from urplanner_core.planning import errors
from urplanner_core.planning.config import PipelineConfig
from urplanner_core.planning.ik import IKConfig
from urplanner_core.planning.path import JointPath
from urplanner_core.planning.timing import TimedTrajectory
from urplanner_core.scene.escape import ESCAPE_STEP, escape_path, escape_refusal
from urplanner_core.scene.goals import GoalCheck
from urplanner_core.scene.scene import Scene, start_collision


@dataclass(frozen=True)
class PlanningRequest:
    """One planning query, already in the robot base frame and joint order.

    The goal is a TCP pose (``base_T_goal``) or, as MoveIt's joint constraints give it, a
    joint configuration (``q_goal``): with ``q_goal`` set, ``base_T_goal`` is ignored (it may
    be ``None``), the goal pose is the forward kinematics of ``q_goal`` and the answer's last
    point is ``q_goal`` itself (:mod:`~urplanner_core.planning.joint_servo`).

    Attributes:
        base_T_goal: ``(4, 4)`` goal TCP pose in the robot base frame (``None`` or ignored
            with ``q_goal``).
        q_start: ``(dof,)`` start configuration (rad).
        policy: policy name ("" = the one trained for the scene).
        velocity_scaling, acceleration_scaling: fractions of the limits (0 = default).
        position_tolerance: allowed final TCP position error (m; 0 = the pipeline's
            default, 1 mm).
        orientation_tolerance: allowed final rotation angle to the goal (rad; 0 = the
            pipeline's default, 0.01 rad).
        timeout: wall-clock budget (s; 0 = default).
        q_goal: ``(dof,)`` goal configuration (rad), or ``None`` for a pose goal. It must be
            finite, within the joint limits (INVALID_GOAL_CONSTRAINTS, naming the joint) and
            out of contact in the parameterized and the exact check (GOAL_IN_COLLISION).
    """

    base_T_goal: np.ndarray | None
    q_start: np.ndarray
    policy: str = ""
    velocity_scaling: float = 0.0
    acceleration_scaling: float = 0.0
    position_tolerance: float = 0.0
    orientation_tolerance: float = 0.0
    timeout: float = 0.0
    q_goal: np.ndarray | None = None


@dataclass(frozen=True)
class PlanningResponse:
    """The answer to a :class:`PlanningRequest`.

    Attributes:
        error_code: a MoveIt error code (:mod:`urplanner_core.planning.errors`).
        message: why it failed, or notes on success (e.g. the fallback's reason).
        trajectory: the timed trajectory, ``None`` on failure.
        path: the planner's geometric path, ``None`` on failure.
        planning_time: wall time of the request (s).
        path_length: TCP path length of the trajectory (m).
        min_clearance: exact minimum robot-obstacle distance along the trajectory (m).
        position_error, orientation_error: measured at the last point (m, rad).
        policy_used: policy of the learned rollout, ``joint line`` for the direct joint
            line of a joint goal, or ``rrtconnect`` for the fallback.
        used_fallback: the classical fallback produced the trajectory.
        attempts: one line per candidate tried, with its outcome.
        tcp_path: ``(N, 3)`` TCP positions along the trajectory (base frame, m), the
            polyline ``path_length`` measures; ``None`` on failure.
        unshortened_length: TCP length (m) of the learned path before the shortcut
            (densified waypoints; NaN for the fallback or without a shortcut).
        scene_version: version of the live scene the answer was planned and checked in
            (:class:`~urplanner_core.library.live.LivePlanner` sets it; 0 otherwise: the
            scene a pipeline was built for).
    """

    error_code: int
    message: str
    trajectory: TimedTrajectory | None = None
    path: JointPath | None = None
    planning_time: float = 0.0
    path_length: float = math.nan
    min_clearance: float = math.nan
    position_error: float = math.nan
    orientation_error: float = math.nan
    policy_used: str = ""
    used_fallback: bool = False
    attempts: tuple[str, ...] = ()
    tcp_path: np.ndarray | None = None
    unshortened_length: float = math.nan
    scene_version: int = 0

    @property
    def success(self) -> bool:
        """A verified trajectory was produced."""
        return self.error_code == errors.SUCCESS


class Rejected(Exception):
    """A request is answered with ``code`` before any planning."""

    def __init__(self, code: int, message: str) -> None:
        super().__init__(message)
        self.code = code


@dataclass(frozen=True)
class Resolved:
    """A validated request with its defaults filled in.

    ``base_T_goal`` is always the goal pose (for a joint goal, the TCP pose of ``q_goal``);
    ``q_goal`` is the validated goal configuration, ``None`` for a pose goal.
    """

    base_T_goal: np.ndarray
    q_start: np.ndarray
    velocity_scaling: float
    acceleration_scaling: float
    position_tolerance: float
    orientation_tolerance: float
    timeout: float
    q_goal: np.ndarray | None = None
    #: ``(2, dof)`` for a start within the safety margin: the request's start and the
    #: configuration out of the margin that ``q_start`` then is
    #: (:func:`~urplanner_core.scene.escape.escape_path`); every answer begins with it.
    escape: np.ndarray | None = None
    #: The request's start's exact clearance (m) when it needed an escape.
    escape_clearance: float = math.nan
    #: A pose goal whose pose itself puts a segment rigid in the TCP frame in the safety
    #: margin (to within IK's convergence tolerances), though a pose within the request's
    #: tolerance may be free: why (the goal rule's message), else ``None``. Only the first
    #: rollout tries such a goal (:func:`tight_goal`).
    tight_goal: str | None = None


#: IK's convergence tolerances (m, rad): a pose refused at these has no collision-free IK
#: solution, so IK + RRTConnect (the fallback and the baseline) cannot answer it.
TIGHT_GOAL_TOLERANCES = (IKConfig().position_tolerance, IKConfig().orientation_tolerance)


def tight_goal(goal_check: GoalCheck, base_T_goal: np.ndarray) -> str | None:
    """Why the pose ``base_T_goal`` itself leaves no collision-free configuration (the goal
    pose rule at IK's tolerances, :data:`TIGHT_GOAL_TOLERANCES`), or ``None``.

    The request's tolerance takes such a goal past the rule (a pose off it by up to the
    tolerance may keep the hand out of the margin), but it is a sliver: on the 1,500 bench
    goals of the default, Scenario 3 and shelf_cell scenes, 17 goals were such, the policy's
    first rollout answered 2 and no later stage answered one, at ~0.5 s each. The pipeline
    therefore tries only its first rollout (no retries, later stages or fallback) and
    answers GOAL_IN_COLLISION with this reason when it misses.
    """
    refusal = goal_check.pose_refusal(base_T_goal, *TIGHT_GOAL_TOLERANCES)
    return None if refusal is None else refusal.message


def resolve(
    request: PlanningRequest,
    config: PipelineConfig,
    scene: Scene,
    goal_check: GoalCheck,
    exact: ExactClearance,
    segments: SegmentChecker | None = None,
) -> Resolved:
    """``request`` validated against ``config``'s bounds and the scene, its zero fields
    replaced by ``config``'s defaults; :class:`Rejected` (with the MoveIt code) if it
    cannot be planned.

    A joint goal (``request.q_goal``) is checked as a configuration instead of by the goal
    pose rule (:class:`GoalCheck`): its TCP is reachable by construction, and the
    configuration check of every link segment covers the TCP's own segment.

    ``segments``: the scene's compiled segment check, for the start's margin test (the
    same test as :func:`~urplanner_core.env.space.in_collision`, ~10× cheaper).
    """
    if request.q_goal is not None:
        q_goal: np.ndarray | None = _joint_goal(request.q_goal, scene)
        goal = scene.robot.tcp_pose(q_goal)
    elif request.base_T_goal is None:
        raise Rejected(
            errors.INVALID_GOAL_CONSTRAINTS, "the request has no goal (neither pose nor joints)"
        )
    else:
        q_goal, goal = None, _goal_pose(request.base_T_goal)
    vel, acc, pos_tol, rot_tol, timeout = _limits(request, config)
    q, escape, clearance = _start_state(request.q_start, scene, exact, segments)
    tight = None
    if q_goal is not None:
        _joint_goal_free(q_goal, scene, exact)
    else:
        refusal = goal_check.refusal(goal[:3, 3], pos_tol)
        if refusal is not None:
            code = errors.NO_IK_SOLUTION if refusal.kind == "reach" else errors.GOAL_IN_COLLISION
            raise Rejected(code, refusal.message)
        tight = tight_goal(goal_check, goal)
        # The rule at the request's tolerances shrinks the boxes at least as much as at
        # IK's (TIGHT_GOAL_TOLERANCES): a pose that the tight test clears, it clears too.
        tight_pos, tight_rot = TIGHT_GOAL_TOLERANCES
        if tight is not None or pos_tol < tight_pos or rot_tol < tight_rot:
            refusal = goal_check.pose_refusal(goal, pos_tol, rot_tol)
            if refusal is not None:
                raise Rejected(errors.GOAL_IN_COLLISION, refusal.message)
    return Resolved(
        goal, q, vel, acc, pos_tol, rot_tol, timeout, q_goal, escape, clearance, tight
    )


def _goal_pose(base_T_goal: np.ndarray) -> np.ndarray:
    """The goal as a ``(4, 4)`` float pose with a proper rotation."""
    goal = np.asarray(base_T_goal, dtype=float)
    if goal.shape != (4, 4):
        raise Rejected(errors.INVALID_GOAL_CONSTRAINTS, f"goal pose must be 4x4, not {goal.shape}")
    if not np.all(np.isfinite(goal)):
        raise Rejected(errors.INVALID_GOAL_CONSTRAINTS, "goal pose has NaN or inf entries")
    if not _proper_pose(np.array(goal)):
        raise Rejected(
            errors.INVALID_GOAL_CONSTRAINTS, "goal orientation is not a proper rotation"
        )
    return goal


@numba.njit(cache=True, nogil=True)
def _proper_pose(goal: np.ndarray) -> bool:  # pragma: no cover - compiled; tested
    """Whether the finite ``(4, 4)`` ``goal`` is a rigid transform: ``RᵀR`` within 1e-6 of
    the identity, ``det R >= 0`` and the last row ``[0, 0, 0, 1]`` within 1e-12."""
    for i in range(3):
        for j in range(3):
            dot = goal[0, i] * goal[0, j] + goal[1, i] * goal[1, j] + goal[2, i] * goal[2, j]
            if abs(dot - (1.0 if i == j else 0.0)) > 1e-6:
                return False
    det = (
        goal[0, 0] * (goal[1, 1] * goal[2, 2] - goal[1, 2] * goal[2, 1])
        - goal[0, 1] * (goal[1, 0] * goal[2, 2] - goal[1, 2] * goal[2, 0])
        + goal[0, 2] * (goal[1, 0] * goal[2, 1] - goal[1, 1] * goal[2, 0])
    )
    if det < 0.0:
        return False
    last = (0.0, 0.0, 0.0, 1.0)
    for j in range(4):
        if abs(goal[3, j] - last[j]) > 1e-12:
            return False
    return True


def _limits(
    request: PlanningRequest, cfg: PipelineConfig
) -> tuple[float, float, float, float, float]:
    """The request's velocity and acceleration scaling, position and orientation
    tolerances and timeout, defaults filled in and checked against ``cfg``'s bounds."""

    def scaling(value: float, default: float, label: str) -> float:
        if value == 0.0:
            return default
        if not cfg.min_scaling <= value <= 1.0:
            raise Rejected(
                errors.INVALID_GOAL_CONSTRAINTS,
                f"{label} {value:g} is outside [{cfg.min_scaling:g}, 1] (a fraction of the "
                "limits; 0 selects the default)",
            )
        return float(value)

    def nonnegative(value: float, default: float, label: str, unit: str) -> float:
        if not (math.isfinite(value) and value >= 0.0):
            raise Rejected(
                errors.INVALID_GOAL_CONSTRAINTS,
                f"{label} must be a finite number >= 0 {unit}, got {value}",
            )
        return float(value) if value > 0.0 else default

    vel = scaling(request.velocity_scaling, cfg.velocity_scaling, "max_velocity_scaling_factor")
    acc = scaling(
        request.acceleration_scaling,
        cfg.acceleration_scaling,
        "max_acceleration_scaling_factor",
    )
    pos_tol = nonnegative(
        request.position_tolerance, cfg.position_tolerance, "position_tolerance", "m"
    )
    rot_tol = nonnegative(
        request.orientation_tolerance,
        cfg.orientation_tolerance,
        "orientation_tolerance",
        "rad",
    )
    for value, low, label, unit in (
        (pos_tol, cfg.min_position_tolerance, "position_tolerance", "m"),
        (rot_tol, cfg.min_orientation_tolerance, "orientation_tolerance", "rad"),
    ):
        if value < low:
            raise Rejected(
                errors.INVALID_GOAL_CONSTRAINTS,
                f"{label} {value:g} {unit} is below the smallest the planner reaches "
                f"reliably, {low:g} {unit}",
            )
    timeout = nonnegative(request.timeout, cfg.timeout, "timeout", "s")
    return vel, acc, pos_tol, rot_tol, timeout


def _start_state(
    q_start: np.ndarray,
    scene: Scene,
    exact: ExactClearance,
    segments: SegmentChecker | None = None,
) -> tuple[np.ndarray, np.ndarray | None, float]:
    """The start planning begins from, checked: finite, within the limits, out of contact;
    for a start within the safety margin, its escape (:mod:`urplanner_core.scene.escape`):
    ``(q, escape, exact clearance)``, the escape ``None`` and the clearance ``nan`` when the
    start is out of the margin."""
    robot = scene.robot
    q = np.asarray(q_start, dtype=float)
    if q.shape != (robot.dof,) or not np.all(np.isfinite(q)):
        raise Rejected(
            errors.INVALID_ROBOT_STATE,
            f"start state must be {robot.dof} finite joint positions, got shape {q.shape}",
        )
    outside = _outside_limits(q, scene)
    if outside:
        raise Rejected(errors.START_STATE_INVALID, f"start state: {outside}")
    dist = float(exact.distances(q[None]).min())
    if dist <= 0.0:
        raise Rejected(
            errors.START_STATE_IN_COLLISION,
            f"start state is in contact with an obstacle (exact distance {dist:.4f} m)",
        )
    check = in_collision if segments is None else lambda _, qq: segments.collides(qq)
    if check(scene, q[None])[0]:
        # The capsule rule first (the scene's own start escapes the same way for training),
        # then lines that the exact mesh check clears.
        escape = escape_path(scene, q)
        if escape is None:
            escape = escape_path(
                scene, q, lambda line: exact.is_collision_free(line, max_step=ESCAPE_STEP)
            )
        if escape is None:
            raise Rejected(
                errors.START_STATE_IN_COLLISION,
                "start state overlaps an obstacle expanded by the safety margin a_r + a_o "
                f"(exact clearance {dist:.4f} m), and {escape_refusal(scene, q)}",
            )
        return escape[-1].copy(), escape, dist
    return q, None, math.nan


def _joint_goal(q_goal: np.ndarray, scene: Scene) -> np.ndarray:
    """The goal configuration, checked: ``dof`` finite values within the joint limits
    (INVALID_GOAL_CONSTRAINTS, as MoveIt answers joint constraints it cannot meet)."""
    robot = scene.robot
    q = np.asarray(q_goal, dtype=float)
    if q.shape != (robot.dof,):
        raise Rejected(
            errors.INVALID_GOAL_CONSTRAINTS,
            f"joint goal must be {robot.dof} joint positions ({', '.join(robot.joint_names)}), "
            f"got shape {q.shape}",
        )
    bad = np.flatnonzero(~np.isfinite(q))
    if bad.size:
        j = int(bad[0])
        raise Rejected(
            errors.INVALID_GOAL_CONSTRAINTS,
            f"joint goal: {robot.joint_names[j]} = {q[j]} is not a finite number",
        )
    outside = _outside_limits(q, scene)
    if outside:
        raise Rejected(errors.INVALID_GOAL_CONSTRAINTS, f"joint goal: {outside}")
    return q


def _outside_limits(q: np.ndarray, scene: Scene) -> str | None:
    """``panda_joint2 = 1.9000 rad is outside its limits [...]`` for the first joint of
    ``q`` outside its position limits; ``None`` when all are within them."""
    robot = scene.robot
    outside = np.flatnonzero((q < robot.lower - 1e-9) | (q > robot.upper + 1e-9))
    if not outside.size:
        return None
    j = int(outside[0])
    return (
        f"{robot.joint_names[j]} = {q[j]:.4f} rad is outside its limits "
        f"[{robot.lower[j]:.4f}, {robot.upper[j]:.4f}]"
    )


def _joint_goal_free(q_goal: np.ndarray, scene: Scene, exact: ExactClearance) -> None:
    """GOAL_IN_COLLISION unless the goal configuration is out of the expanded obstacles
    (a_r + a_o, the parameterized space every path is planned in) and out of contact."""
    dist = float(exact.distances(q_goal[None]).min())
    if in_collision(scene, q_goal[None])[0]:
        why = start_collision(scene, q_goal)
        raise Rejected(
            errors.GOAL_IN_COLLISION,
            f"goal configuration {why or 'overlaps an obstacle expanded by a_r + a_o'} "
            f"(exact clearance {dist:.4f} m)",
        )
    if dist <= 0.0:
        raise Rejected(
            errors.GOAL_IN_COLLISION,
            f"goal configuration is in contact with an obstacle (exact distance {dist:.4f} m)",
        )
