"""The ``MoveToPose`` action of ``planner_server``: plan, execute, monitor, stop.

:class:`MoveToPoseServer` serves ``~/move_to_pose`` (``/urplanner/move_to_pose``) on the
planner node. A goal is planned with the node's pipeline (the PlanToPose request fields),
its trajectory is sent to ``command_topic`` stamped ``start_delay`` s in the future (so the
controller and this monitor agree on when it starts, whatever the message's latency), and
the measured ``joint_states`` are judged against it by
:class:`~urplanner_core.execution.monitor.ExecutionMonitor` (path and goal tolerances, as
joint_trajectory_controller does). Feedback (phase, time left, tool distance to the goal)
goes out at ``feedback_rate``; one last feedback carries the outcome, so a recording of the
feedback topic has every goal's result.

Cancel: the arm is stopped by a decelerating trajectory
(:func:`~urplanner_core.execution.monitor.stop_trajectory`) that continues from the
commanded state ``start_delay`` s later and brakes every joint at ``stop_deceleration_scaling``
of its acceleration limit: the arm is at rest ``start_delay + max_j |q̇_j| / a_j`` s after the
cancel is handled (at most 0.17 s at the default 0.25 velocity scaling on the panda), the result
says CANCELED. A cancel while planning takes effect when the plan returns (nothing is sent).

Concurrent goals: a new goal preempts the running one, which is stopped the same way and
aborted with outcome PREEMPTED; the new goal is planned from where the arm came to rest.
"""

from __future__ import annotations

import copy
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from rclpy.action import ActionServer, CancelResponse
from rclpy.action.server import ServerGoalHandle
from rclpy.callback_groups import CallbackGroup
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.time import Time
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from urplanner_core.execution import monitor as mon
from urplanner_core.geometry.pose import rotation_angle
from urplanner_core.planning import errors
from urplanner_core.planning.pipeline import PlanningResponse
from urplanner_core.robot.model import RobotModel
from urplanner_msgs_py.action import MoveToPose
from urplanner_ros import conversions

R = MoveToPose.Result

#: Monitor status → result outcome.
_OUTCOMES = {
    mon.SUCCEEDED: R.SUCCEEDED,
    mon.PATH_TOLERANCE_VIOLATED: R.PATH_TOLERANCE_VIOLATED,
    mon.GOAL_TOLERANCE_VIOLATED: R.GOAL_TOLERANCE_VIOLATED,
}
#: Result outcome → the phase of the last feedback (any other outcome: "aborted").
_FINAL_PHASES = {R.SUCCEEDED: "succeeded", R.CANCELED: "canceled", R.PREEMPTED: "preempted"}

#: Result outcome constant → name (for logs and the task executive's rows).
OUTCOME_NAMES = {
    getattr(R, name): name
    for name in (
        "SUCCEEDED",
        "PLANNING_FAILED",
        "PATH_TOLERANCE_VIOLATED",
        "GOAL_TOLERANCE_VIOLATED",
        "CANCELED",
        "PREEMPTED",
        "NO_JOINT_STATES",
        "NO_CONTROLLER",
    )
}
#: Seconds a goal waits for a subscriber of the command topic to be discovered before it is
#: aborted with NO_CONTROLLER (discovery of a controller that just started takes a moment).
CONTROLLER_WAIT_S = 1.0


@dataclass(frozen=True)
class ExecutionSettings:
    """The node's execution parameters (see ``planner_server.PARAMETERS``)."""

    tolerances: mon.Tolerances
    start_delay: float
    stop_deceleration_scaling: float
    state_timeout: float
    feedback_rate: float


@dataclass
class _Run:
    """One goal in progress: a preemption request and its end, for the next goal."""

    handle: ServerGoalHandle
    preempt: threading.Event = field(default_factory=threading.Event)
    done: threading.Event = field(default_factory=threading.Event)


class MoveToPoseServer:
    """The action on ``node`` (see the module docs).

    Args:
        node: the planner node.
        robot: the planning robot (joint order of every array here).
        answer: plans a goal into a result (as the service answers a request): returns
            ``base_T_goal`` and the planning response.
        latest_state: the latest joint state message, or ``None``.
        to_q: a JointState → ``q (dof,)`` (names mapped; ConversionError if unusable).
        settings: the execution parameters.
        command_topic: the controller's JointTrajectory topic.
        callback_group: where the action's callbacks run (reentrant: goals may overlap).
    """

    def __init__(
        self,
        node: Node,
        robot: RobotModel,
        answer: Callable[[MoveToPose.Goal, R], tuple[np.ndarray | None, PlanningResponse]],
        latest_state: Callable[[], JointState | None],
        to_q: Callable[[JointState], np.ndarray],
        settings: ExecutionSettings,
        command_topic: str,
        callback_group: CallbackGroup,
    ) -> None:
        self.node = node
        self.robot = robot
        self._answer = answer
        self._latest_state, self._to_q = latest_state, to_q
        self.settings = settings
        self._lock = threading.Lock()
        self._current: _Run | None = None
        self.command_pub = node.create_publisher(JointTrajectory, command_topic, 10)
        self.server = ActionServer(
            node,
            MoveToPose,
            "~/move_to_pose",
            self._execute,
            cancel_callback=lambda _: CancelResponse.ACCEPT,
            callback_group=callback_group,
        )

    def destroy(self) -> None:
        """Destroy the action server."""
        self.server.destroy()

    # -- one goal --------------------------------------------------------------------
    def _execute(self, handle: ServerGoalHandle) -> R:
        run = _Run(handle)
        with self._lock:
            previous, self._current = self._current, run
        try:
            if previous is not None:
                previous.preempt.set()
                self._feedback(handle, "waiting")
                previous.done.wait()
            return self._run(run)
        except Exception as exc:  # the server must end every goal and keep serving
            self.node.get_logger().error(f"goal failed: {exc!r}")
            result = R(
                outcome=R.PLANNING_FAILED,
                error_code=errors.FAILURE,
                message=f"internal error: {exc!r}",
            )
            return self._end(handle, result)
        finally:
            run.done.set()
            with self._lock:
                if self._current is run:
                    self._current = None

    def _run(self, run: _Run) -> R:
        handle, result = run.handle, R()
        refusal = self._not_executable()
        if refusal is not None:
            result.outcome, result.message = refusal
            return self._end(handle, result)
        self._feedback(handle, "planning")
        base_T_goal, planned = self._answer(handle.request, result)
        if not planned.success:
            result.outcome = R.PLANNING_FAILED
            return self._end(handle, result)
        if handle.is_cancel_requested or run.preempt.is_set():
            result.message = "ended before execution: " + (
                "canceled" if handle.is_cancel_requested else "preempted by a newer goal"
            )
            return self._stopped_end(handle, result)
        trajectory = result.trajectory
        cols = [list(trajectory.joint_names).index(j) for j in self._external_names()]
        times = np.array([conversions.from_duration(p.time_from_start) for p in trajectory.points])
        positions = np.array([p.positions for p in trajectory.points])[:, cols]
        velocities = np.array([p.velocities for p in trajectory.points])[:, cols]
        monitor = mon.ExecutionMonitor(times, positions, velocities, self.settings.tolerances)
        result.trajectory = trajectory = copy.deepcopy(trajectory)  # (the plan is published)
        refusal = self._not_executable()
        if refusal is not None:
            result.outcome, result.message = refusal
            return self._end(handle, result)
        start = self._send(trajectory, self.settings.start_delay)
        sent_at = time.monotonic()
        period = 1.0 / self.settings.feedback_rate
        planned_error = float(planned.position_error)
        while True:
            time.sleep(period)
            state = self._fresh_state()
            if state is None:
                result.message = (
                    f"no joint states newer than {self.settings.state_timeout:g} s while "
                    "executing; stopping the arm"
                )
                self._stop(monitor, start, None)
                result.outcome = R.NO_JOINT_STATES
                break
            q, qd, stamp = state
            t = (stamp - start).nanoseconds * 1e-9
            check = monitor.check(t, q, qd)
            position, orientation = self._distances(q, base_T_goal)
            self._feedback(
                handle, "executing", check.time_left, position, orientation, planned_error
            )
            if handle.is_cancel_requested or run.preempt.is_set():
                self._stop(monitor, start, None)
                result.message = (
                    "canceled: the arm was stopped"
                    if handle.is_cancel_requested
                    else "preempted by a newer goal: the arm was stopped"
                )
                result.execution_time = time.monotonic() - sent_at
                self._final_errors(result, base_T_goal, positions[-1])
                return self._stopped_end(handle, result)
            if check.status == mon.EXECUTING:
                continue
            result.outcome = _OUTCOMES[check.status]
            if check.status != mon.SUCCEEDED:
                result.message = check.message
                self._stop(monitor, start, (q, qd))
            break
        result.execution_time = time.monotonic() - sent_at
        self._final_errors(result, base_T_goal, positions[-1])
        return self._end(handle, result)

    # -- helpers ---------------------------------------------------------------------
    def _not_executable(self) -> tuple[int, str] | None:
        """Why a trajectory cannot be executed now (outcome, message), else ``None``:
        nothing subscribes to the command topic (after ``CONTROLLER_WAIT_S`` for one to be
        discovered), or no joint states / only stale ones."""
        topic = self.command_pub.topic_name
        end = time.monotonic() + CONTROLLER_WAIT_S
        while self.command_pub.get_subscription_count() == 0:
            if time.monotonic() > end:
                return R.NO_CONTROLLER, (
                    f"nothing subscribes to {topic}: no controller to execute the trajectory; "
                    "nothing was sent"
                )
            time.sleep(0.02)
        msg = self._latest_state()
        if msg is None:
            return R.NO_JOINT_STATES, "no joint states received yet; nothing was sent"
        if self._fresh_state() is None:
            stamp = Time.from_msg(msg.header.stamp, clock_type=self.node.get_clock().clock_type)
            age = (self.node.get_clock().now() - stamp).nanoseconds * 1e-9
            return R.NO_JOINT_STATES, (
                f"the latest joint state is {age:.2f} s old (state_timeout "
                f"{self.settings.state_timeout:g} s): joint_states is stale; nothing was sent"
            )
        return None

    def _external_names(self) -> list[str]:
        return self.node.external_joint_names()

    def _send(self, trajectory: JointTrajectory, delay: float) -> Time:
        """Publish ``trajectory`` stamped ``delay`` s from now; returns that start time."""
        start = self.node.get_clock().now() + _duration(delay)
        trajectory.header.stamp = start.to_msg()
        self.command_pub.publish(trajectory)
        return start

    def _fresh_state(self) -> tuple[np.ndarray, np.ndarray | None, Time] | None:
        """``q, q̇ (or None), stamp`` of the latest joint state, unless it is too old."""
        msg = self._latest_state()
        if msg is None:
            return None
        stamp = Time.from_msg(msg.header.stamp, clock_type=self.node.get_clock().clock_type)
        if stamp.nanoseconds == 0:
            stamp = self.node.get_clock().now()
        age = (self.node.get_clock().now() - stamp).nanoseconds * 1e-9
        if age > self.settings.state_timeout:
            return None
        q = self._to_q(msg)
        qd = None
        if len(msg.velocity) == len(msg.name) and msg.name:
            by_name = dict(zip(self._to_internal(msg.name), msg.velocity, strict=True))
            if all(j in by_name for j in self.robot.joint_names):
                qd = np.array([by_name[j] for j in self.robot.joint_names])
        return q, qd, stamp

    def _to_internal(self, names: list[str]) -> list[str]:
        mapping = self.node.joint_map
        return [mapping.get(n, n) for n in names]

    def _stop(
        self,
        monitor: mon.ExecutionMonitor,
        start: Time,
        measured: tuple[np.ndarray, np.ndarray | None] | None,
    ) -> None:
        """Send the decelerating stop trajectory and wait (bounded) until the arm rests.

        ``measured`` = brake from the measured state (after a tolerance violation: the arm
        is not where the trajectory says); ``None`` = continue from the commanded state.
        """
        delay = self.settings.start_delay
        stop_at = self.node.get_clock().now() + _duration(delay)
        if measured is None:
            q0, qd0 = monitor.desired((stop_at - start).nanoseconds * 1e-9)
        else:
            q0 = measured[0]
            qd0 = np.zeros_like(q0) if measured[1] is None else measured[1]
        decel = self.robot.acceleration_limits * self.settings.stop_deceleration_scaling
        times, positions, velocities = mon.stop_trajectory(q0, qd0, decel)
        msg = JointTrajectory(joint_names=self._external_names())
        msg.header.frame_id = self.node.base_frame
        msg.points = conversions.trajectory_points(times, positions, velocities)
        msg.header.stamp = stop_at.to_msg()
        self.command_pub.publish(msg)
        settle = mon.ExecutionMonitor(times, positions, velocities, self.settings.tolerances)
        end = time.monotonic() + delay + times[-1] + self.settings.tolerances.goal_time_tolerance
        while time.monotonic() < end:
            time.sleep(1.0 / self.settings.feedback_rate)
            state = self._fresh_state()
            if state is None:
                continue
            q, qd, stamp = state
            if settle.check((stamp - stop_at).nanoseconds * 1e-9, q, qd).status != mon.EXECUTING:
                return

    def _stopped_end(self, handle: ServerGoalHandle, result: R) -> R:
        """End a canceled or preempted goal."""
        result.outcome = R.CANCELED if handle.is_cancel_requested else R.PREEMPTED
        return self._end(handle, result)

    def _final_errors(self, result: R, base_T_goal: np.ndarray, q_end: np.ndarray) -> None:
        state = self._fresh_state()
        if state is None:
            return
        q = state[0]
        result.final_position_error, result.final_orientation_error = self._distances(
            q, base_T_goal
        )
        result.final_joint_error = float(np.max(np.abs(q - q_end)))

    def _distances(self, q: np.ndarray, base_T_goal: np.ndarray) -> tuple[float, float]:
        tcp = self.robot.tcp_pose(q[None])[0]
        position = float(np.linalg.norm(tcp[:3, 3] - base_T_goal[:3, 3]))
        orientation = float(rotation_angle(tcp[:3, :3], base_T_goal[:3, :3]))
        return position, orientation

    def _feedback(
        self,
        handle: ServerGoalHandle,
        phase: str,
        time_left: float = 0.0,
        position: float = 0.0,
        orientation: float = 0.0,
        planned: float = 0.0,
    ) -> None:
        handle.publish_feedback(
            MoveToPose.Feedback(
                phase=phase,
                time_left=float(time_left),
                position_distance=float(position),
                orientation_distance=float(orientation),
                planned_position_error=float(planned),
            )
        )

    def _end(self, handle: ServerGoalHandle, result: R) -> R:
        """The last feedback (the outcome), the terminal state, a log line."""
        outcome = result.outcome
        phase = _FINAL_PHASES.get(outcome, "aborted")
        self._feedback(
            handle,
            phase,
            0.0,
            result.final_position_error,
            result.final_orientation_error,
            result.position_error,
        )
        if outcome == R.SUCCEEDED:
            handle.succeed()
        elif outcome == R.CANCELED:
            handle.canceled()
        else:
            handle.abort()
        name = OUTCOME_NAMES.get(outcome, str(outcome))
        text = f"goal {phase}: {name}" + (f" ({result.message})" if result.message else "")
        if outcome == R.SUCCEEDED:
            self.node.get_logger().info(
                f"{text}, final error {result.final_position_error * 1e3:.2f} mm"
            )
        else:
            self.node.get_logger().info(text)
        return result


def _duration(seconds: float) -> Duration:
    return Duration(nanoseconds=int(round(seconds * 1e9)))
