"""The terminal stage of a joint-space goal: a checked joint line onto the goal configuration.

A request with a goal configuration (``PlanningRequest.q_goal``, MoveIt's joint constraints)
is planned by the learned stages toward its TCP pose, as a pose goal is; the candidate then
ends near that pose, but in *some* configuration, not necessarily the requested one. The
joint servo closes the gap in joint space: a straight line from the candidate's last
configuration to ``q_goal``, densified to ``check_step`` and checked in the parameterized
space with the pipeline's :class:`~urplanner_core.env.segments.SegmentChecker` (every link
segment against the boxes expanded by a_r + a_o), as each step of the TCP servo is. The
shortcut, the timing and the exact check follow as for every candidate.

A rollout reaches the goal's TCP pose, not its configuration: a 7-joint arm reaches a pose
along a one-parameter *self-motion* (the elbow's swivel, the TCP held), and on several
branches of it. The line from the end is taken at once when it is free and the path has
brought the arm at least halfway to ``q_goal`` in joint space (``progress``: the end's line
at most half the start's). Otherwise the servo first moves the arm along its self-motion
toward ``q_goal`` (damped-least-squares steps: the TCP held on the goal pose, the Jacobian's
null space pulled toward ``q_goal``; each step checked, at most ``self_motion_steps``,
ending when a step gains less than 1 mrad) until the line from there is free and halfway
short, and joins that line: the learned approach, the swivel, the last line.

Where the self-motion does not get there (another branch: a wrist flipped, an elbow down),
the servo joins the line from an earlier waypoint that is halfway there: the latest of up
to ``probes`` of them (spread along the path, one batched check) whose line is free, so the
answer keeps as much of the learned approach as it can. A path that made no such progress
reached the goal's TCP pose on another branch: its end's line, when free, is joined only
where the direct joint line from the start is blocked; where that line is free, the
candidate is refused, as the direct joint line is the servo stage's own candidate
(:mod:`~urplanner_core.planning.stages.servo`), answered under its own name and shorter in
joint space than any path joined to the goal. A one-waypoint path (that candidate) is
joined from its start.

The result's last waypoint is ``q_goal`` exactly: the final pose errors are those of
``q_goal``'s own TCP pose, 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from urplanner_core.env.segments import SegmentChecker
from urplanner_core.env.space import densify
from urplanner_core.planning.ik import geometric_jacobian, pose_residual

#: Earlier waypoints whose lines are checked at most when the end's line is blocked.
PROBES = 32
#: A waypoint is joined only when its joint distance to the goal is at most this fraction of
#: the start's (the path made progress toward the goal configuration).
PROGRESS = 0.5
#: Self-motion steps at most (TCP held, the redundancy moved toward the goal configuration).
SELF_MOTION_STEPS = 100
#: Largest joint change of a self-motion step (rad).
SELF_MOTION_STEP = 0.05
#: A self-motion step that brings the arm less than this closer (rad) ends it.
SELF_MOTION_GAIN = 1e-3


@dataclass(frozen=True)
class JointServoResult:
    """Outcome of :func:`joint_servo`.

    Attributes:
        path: ``(T, dof)`` the path kept up to the joined waypoint, then the joint line
            (densified) to the goal configuration; ``None`` when no line is free.
        joined: index in the candidate's path of the waypoint kept last (the line or the
            self-motion starts there; ``-1`` without a path).
        self_motion: self-motion steps before the line (0: none).
        distance: joint-space length of the line (rad, Euclidean; NaN without a path).
        message: why it failed, or a note on what it joined (for the response's
            ``attempts``).
    """

    path: np.ndarray | None
    joined: int
    distance: float
    message: str
    self_motion: int = 0

    @property
    def reached(self) -> bool:
        """A free joint line ends the path on the goal configuration."""
        return self.path is not None


def joint_servo(
    checker: SegmentChecker,
    path: np.ndarray,
    q_goal: np.ndarray,
    check_step: float,
    waypoint_step: float,
    probes: int = PROBES,
    progress: float = PROGRESS,
    self_motion_steps: int = SELF_MOTION_STEPS,
) -> JointServoResult:
    """End ``path (T, dof)`` on ``q_goal (dof,)`` with a checked straight joint line
    (module docstring).

    Args:
        checker: the scene's parameterized-space segment check.
        path: the candidate's waypoints, start first.
        q_goal: the goal configuration (validated: within limits, collision-free).
        check_step: the line is checked densified to this joint step (rad).
        waypoint_step: the line is added as waypoints this far apart (rad per joint, the
            pipeline's ``max_joint_step``, as the rollouts' steps are).
        probes: waypoints whose lines are checked at most (after the end's own).
        progress: only waypoints at most this fraction of the start's joint distance from
            ``q_goal`` are joined.
        self_motion_steps: self-motion steps at most (0: no self-motion).
    """
    if probes < 1 or self_motion_steps < 0 or not 0.0 < progress <= 1.0:
        raise ValueError(
            "joint_servo: probes >= 1, self_motion_steps >= 0 and progress in (0, 1] needed"
        )
    q = np.atleast_2d(np.asarray(path, dtype=float))
    goal = np.asarray(q_goal, dtype=float)
    n = len(q)
    lines = np.linalg.norm(goal - q, axis=1)
    if n == 1:
        if checker.segments_free(goal, q, check_step)[0]:
            return _joined(q, goal, 0, waypoint_step)
        return _refused(
            "the direct joint line from the start passes through an obstacle expanded by a_r + a_o"
        )
    end_free = bool(checker.segments_free(goal, q[-1][None], check_step)[0])
    if end_free and lines[-1] <= progress * lines[0]:
        return _joined(q, goal, n - 1, waypoint_step)
    swivel = _self_motion(checker, q[-1], goal, check_step, progress * lines[0], self_motion_steps)
    if swivel is not None:
        joined = _joined(np.vstack([q, swivel]), goal, n + len(swivel) - 1, waypoint_step)
        return JointServoResult(
            joined.path,
            n - 1,
            joined.distance,
            f"joint servo from its end: {len(swivel)} self-motion steps (TCP held), then "
            f"{joined.distance:.3f} rad",
            len(swivel),
        )
    # Earlier waypoints (not the start) the path brought ``progress`` of the way there.
    closer = np.flatnonzero(lines[1:-1] <= progress * lines[0]) + 1
    pick = np.round(np.linspace(0, len(closer) - 1, min(len(closer), probes))).astype(int)
    probe = np.unique(closer[pick]) if closer.size else closer
    if probe.size:
        free = probe[checker.segments_free(goal, q[probe], check_step)]
        if free.size:
            return _joined(q, goal, int(free[-1]), waypoint_step)
    far = (
        f"the path ends {lines[-1]:.3f} rad from the goal configuration (the start: "
        f"{lines[0]:.3f} rad)"
    )
    if end_free:
        # Another arm branch: its long line only where the direct joint line is blocked.
        if not checker.segments_free(goal, q[:1], check_step)[0]:
            return _joined(q, goal, n - 1, waypoint_step)
        return _refused(
            f"{far}, on another arm branch; the direct joint line from the start is free "
            "and shorter (the servo stage's candidate)"
        )
    earlier = (
        f"and so do those from {len(probe)} earlier waypoints at least halfway there"
        if probe.size
        else "and no earlier waypoint is halfway there"
    )
    return _refused(
        f"{far}; its joint line passes through an obstacle expanded by a_r + a_o, {earlier}"
    )


def _self_motion(
    checker: SegmentChecker,
    q_end: np.ndarray,
    goal: np.ndarray,
    check_step: float,
    within: float,
    steps: int,
) -> np.ndarray | None:
    """``(k, dof)`` self-motion steps from ``q_end`` toward ``goal`` (module docstring), the
    last one with a free line to ``goal`` at most ``within`` long; ``None`` when a step is
    blocked or gains too little before that."""
    robot = checker.scene.robot
    tcp_idx = robot.chain.frame_index(robot.tcp_frame)
    base_T_goal = robot.tcp_pose(goal)
    eye = np.eye(6) * 1e-4
    q, out = q_end, []
    distance = float(np.linalg.norm(goal - q))
    for _ in range(steps):
        e_pos, e_rot, poses = pose_residual(robot, q[None], base_T_goal, tcp_idx)
        jac = geometric_jacobian(robot, poses)[0]
        pinv = jac.T @ np.linalg.inv(jac @ jac.T + eye)
        null = np.eye(robot.dof) - pinv @ jac
        dq = pinv @ np.concatenate([e_pos[0], e_rot[0]]) + null @ (goal - q)
        dq /= max(1.0, float(np.abs(dq).max()) / SELF_MOTION_STEP)
        q_new = np.clip(q + dq, robot.lower, robot.upper)
        new = float(np.linalg.norm(goal - q_new))
        if new > distance - SELF_MOTION_GAIN:
            return None
        if not checker.segments_free(q, q_new[None], check_step)[0]:
            return None
        q, distance = q_new, new
        out.append(q)
        if distance <= within and checker.segments_free(goal, q[None], check_step)[0]:
            return np.array(out)
    return None


def _refused(why: str) -> JointServoResult:
    return JointServoResult(None, -1, math.nan, f"joint servo refused: {why}")


def _joined(q: np.ndarray, goal: np.ndarray, k: int, waypoint_step: float) -> JointServoResult:
    """``q`` up to waypoint ``k``, then the line to ``goal`` densified to ``waypoint_step``
    (its last point ``goal`` exactly)."""
    n = len(q)
    distance = float(np.linalg.norm(goal - q[k]))
    line = densify(np.stack([q[k], goal]), waypoint_step)[0][1:]
    joined = np.vstack([q[: k + 1], line]) if distance > 0.0 else q[: k + 1].copy()
    joined[-1] = goal
    where = "the start" if k == 0 else ("its end" if k == n - 1 else f"waypoint {k} of {n}")
    return JointServoResult(joined, k, distance, f"joint servo from {where} ({distance:.3f} rad)")
