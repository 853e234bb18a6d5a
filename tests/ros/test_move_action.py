"""The MoveToPose action in-process: planner_server + fake_arm, execute, cancel, preempt,
and two namespaced stacks side by side.

The planner plans with the fallback alone (an empty policy folder), so nothing depends on a
trained policy. Nothing depends on the machine's speed: waits bound how long a test may
hang, and the stop is judged by the stop trajectory the server sent and the states the
arm reported afterwards, not by wall time.
"""

from __future__ import annotations

import threading

import numpy as np
import pytest

#: Starts worker processes, nodes or trainings: left out of `make test-fast`.
pytestmark = pytest.mark.slow

rclpy = pytest.importorskip("rclpy", reason="rclpy not importable: ROS 2 wheels missing")
pytest.importorskip("urplanner_msgs_py.action", reason="urplanner_msgs_py not built")
pytest.importorskip("urplanner_ros.move_action", reason="urplanner_ros not built")

from action_msgs.msg import GoalStatus  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from geometry_msgs.msg import PoseStamped  # noqa: E402
from rclpy.action import ActionClient  # noqa: E402
from rclpy.duration import Duration  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from ros_processes import module_domain, wait_for  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from trajectory_msgs.msg import JointTrajectory  # noqa: E402

from urplanner_core.execution.goals import region_goals  # noqa: E402
from urplanner_core.scene.scene import load_scene  # noqa: E402
from urplanner_msgs_py.action import MoveToPose  # noqa: E402
from urplanner_ros.conversions import from_duration, matrix_to_pose  # noqa: E402
from urplanner_ros.executors import PooledExecutor  # noqa: E402
from urplanner_ros.fake_arm import FakeArm  # noqa: E402
from urplanner_ros.planner_server import PlannerServer  # noqa: E402

R = MoveToPose.Result
SCENE = load_scene("default")
JOINTS = list(SCENE.robot.joint_names)
GOALS = region_goals(SCENE, 8, 3)
WAIT = 60.0
COMMAND = "joint_trajectory_controller/joint_trajectory"
SLOW = 0.05
STATE_TIMEOUT = 3.0


class Stack:
    """planner_server and fake_arm in one namespace, each on its own executor thread."""

    def __init__(
        self, ctx: rclpy.Context, namespace: str, policy_dir: str, arm: bool = True
    ) -> None:
        self.server = PlannerServer(
            context=ctx,
            namespace=namespace,
            parameter_overrides=[
                Parameter("policy", value=policy_dir),
                Parameter("workers", value=1),
                # Fallback only (no policies): budgets a loaded machine cannot miss.
                Parameter("fallback_time_limit", value=10.0),
                Parameter("timeout", value=30.0),
                # The fake arm's joint states can come late on a loaded machine (a 0.5 s
                # gap aborted a goal with NO_JOINT_STATES under load): 3 s, as budgets go.
                Parameter("state_timeout", value=STATE_TIMEOUT),
            ],
        )
        self.arm = FakeArm(context=ctx, namespace=namespace) if arm else None
        nodes = [self.server.nodes()] + ([(self.arm,)] if arm else [])
        self.executors = [PooledExecutor(4, context=ctx), SingleThreadedExecutor(context=ctx)]
        self.threads = []
        for executor, group in zip(self.executors, nodes, strict=False):
            for node in group:
                executor.add_node(node)
            thread = threading.Thread(target=executor.spin, daemon=True)
            thread.start()
            self.threads.append(thread)

    def close(self) -> None:
        for executor in self.executors:
            executor.shutdown()
        self.server.destroy_node()
        if self.arm is not None:
            self.arm.destroy_node()
        for thread in self.threads:
            thread.join(timeout=5.0)


class Client:
    """A test node: the action client, the arm's joint states and commands of one stack."""

    def __init__(self, ctx: rclpy.Context, namespace: str, listen: bool = True) -> None:
        self.node = rclpy.create_node("move_client", namespace=namespace, context=ctx)
        self.executor = SingleThreadedExecutor(context=ctx)
        self.executor.add_node(self.node)
        self.action = ActionClient(self.node, MoveToPose, "urplanner/move_to_pose")
        self.states: list[JointState] = []
        self.commands: list[JointTrajectory] = []
        deep = QoSProfile(depth=10000, reliability=ReliabilityPolicy.RELIABLE)
        self.node.create_subscription(JointState, "joint_states", self.states.append, deep)
        if listen:  # (a client that does not listen leaves the command topic unsubscribed)
            self.node.create_subscription(JointTrajectory, COMMAND, self.commands.append, deep)

    def spin(self) -> None:
        self.executor.spin_once(timeout_sec=0.02)

    def until(self, condition, timeout: float = WAIT) -> bool:
        return wait_for(condition, timeout, self.spin)

    def send(self, base_T_goal: np.ndarray, feedback: list | None = None, **fields):
        goal = PoseStamped()
        goal.header.frame_id = SCENE.robot.base_frame
        goal.pose = matrix_to_pose(base_T_goal)
        sent = self.action.send_goal_async(
            MoveToPose.Goal(goal=goal, **fields),
            feedback_callback=None if feedback is None else lambda m: feedback.append(m.feedback),
        )
        assert self.until(sent.done), "goal not answered"
        handle = sent.result()
        assert handle.accepted
        return handle

    def result(self, handle):
        future = handle.get_result_async()
        assert self.until(future.done), "no result"
        return future.result()

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()


@pytest.fixture(scope="module")
def ros(tmp_path_factory):
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=module_domain(__name__))
    empty = str(tmp_path_factory.mktemp("no_policies"))
    stacks = {ns: Stack(ctx, ns, empty) for ns in ("arm1", "arm2")}
    stacks["bare"] = Stack(ctx, "bare", empty, arm=False)  # no controller, no joint states
    clients = {ns: Client(ctx, ns, listen=ns != "bare") for ns in stacks}
    for ns, client in clients.items():
        client.stack = stacks[ns]
        assert client.action.wait_for_server(timeout_sec=WAIT), "action server never appeared"
        if ns != "bare":
            assert client.until(lambda c=client: len(c.states) > 3), "no joint states"
    yield clients
    for client in clients.values():
        client.close()
    for stack in stacks.values():
        stack.close()
    ctx.try_shutdown()


def _q(msg: JointState) -> np.ndarray:
    return np.array([msg.position[list(msg.name).index(j)] for j in JOINTS])


def test_a_goal_executes_with_feedback_and_succeeds_in_its_namespace_only(ros):
    arm1, arm2 = ros["arm1"], ros["arm2"]
    arm2_before = _q(arm2.states[-1])
    feedback: list = []
    handle = arm1.send(GOALS[0], feedback)
    response = arm1.result(handle)
    result = response.result
    assert response.status == GoalStatus.STATUS_SUCCEEDED, result.message
    assert result.outcome == R.SUCCEEDED and result.error_code == 1
    assert result.trajectory.header.frame_id == SCENE.robot.base_frame
    assert result.execution_time > 0.0
    # The ideal arm ends where the plan ends: executed error = planned error.
    assert result.final_joint_error <= 0.01
    assert result.final_position_error == pytest.approx(result.position_error, abs=2e-3)
    assert arm1.until(lambda: len(feedback) and feedback[-1].phase == "succeeded")
    phases = [f.phase for f in feedback]
    assert phases[0] == "planning" and "executing" in phases
    executing = [f for f in feedback if f.phase == "executing"]
    # Time left runs down and the tool approaches the goal.
    assert executing[0].time_left >= executing[-1].time_left
    assert feedback[-1].position_distance < executing[0].position_distance
    assert feedback[-1].planned_position_error == pytest.approx(result.position_error)
    # The command went to arm1's controller topic, stamped to start in the future.
    sent = arm1.commands[-1]
    assert from_duration(sent.points[-1].time_from_start) > 0
    assert sent.header.stamp.sec > 0
    # arm2 (another namespace) did not move and its controller got nothing.
    assert arm2.until(lambda: len(arm2.states) > 5)
    np.testing.assert_allclose(_q(arm2.states[-1]), arm2_before, atol=1e-12)
    assert not arm2.commands


def test_a_cancel_mid_motion_stops_the_arm_with_a_short_decelerating_trajectory(ros):
    arm = ros["arm1"]
    feedback: list = []
    # Slow (5 % of the velocity limits), so the cancel lands mid-motion however busy the
    # machine is.
    handle = arm.send(GOALS[1], feedback, max_velocity_scaling_factor=SLOW)
    assert arm.until(
        lambda: any(f.phase == "executing" and f.time_left > 2.0 for f in feedback)
    ), [f.phase for f in feedback]
    n_commands = len(arm.commands)
    cancel = handle.cancel_goal_async()
    assert arm.until(cancel.done)
    response = arm.result(handle)
    result = response.result
    assert response.status == GoalStatus.STATUS_CANCELED
    assert result.outcome == R.CANCELED and "canceled" in result.message
    assert feedback[-1].phase == "canceled"
    # The stop trajectory: from the commanded state, braking within the acceleration limits
    # to zero velocity in max_j |v_j| / a_j (the documented stopping time after start_delay).
    assert len(arm.commands) == n_commands + 1
    stop = arm.commands[-1]
    times = np.array([from_duration(p.time_from_start) for p in stop.points])
    v = np.array([p.velocities for p in stop.points])
    a_max = SCENE.robot.acceleration_limits
    assert times[-1] == pytest.approx(max(np.max(np.abs(v[0]) / a_max), 0.02), rel=1e-6)
    assert np.max(np.abs(v[0])) > 0.0  # it was moving
    np.testing.assert_array_equal(v[-1], 0.0)
    # (times are whole nanoseconds: a relative slack of 1e-6)
    assert np.all(np.abs(np.diff(v, axis=0)) <= a_max * np.diff(times)[:, None] * (1 + 1e-6))
    # The arm is at rest where the stop trajectory ends, not at the goal.
    end = np.array(stop.points[-1].positions)
    n = len(arm.states)
    assert arm.until(lambda: len(arm.states) > n + 5)
    last = arm.states[-1]
    np.testing.assert_allclose(_q(last), end, atol=1e-9)
    np.testing.assert_allclose(last.velocity, 0.0, atol=1e-12)
    assert result.final_joint_error > 0.01


def test_a_new_goal_preempts_the_running_one(ros):
    arm = ros["arm1"]
    first_feedback: list = []
    first = arm.send(GOALS[2], first_feedback, max_velocity_scaling_factor=SLOW)
    assert arm.until(lambda: any(f.phase == "executing" for f in first_feedback))
    second = arm.send(GOALS[3])
    second_result = arm.result(second)
    first_result = arm.result(first)
    assert first_result.status == GoalStatus.STATUS_ABORTED
    assert first_result.result.outcome == R.PREEMPTED
    assert "preempted" in first_result.result.message
    assert first_feedback[-1].phase == "preempted"
    assert second_result.status == GoalStatus.STATUS_SUCCEEDED, second_result.result.message
    assert second_result.result.outcome == R.SUCCEEDED
    # The second plan starts where the preempted goal's stop brought the arm to rest.
    stop = arm.commands[-2]
    np.testing.assert_allclose(
        second_result.result.trajectory.points[0].positions, stop.points[-1].positions, atol=1e-6
    )


def test_an_unusable_goal_fails_planning_and_sends_nothing(ros):
    arm = ros["arm1"]
    n = len(arm.commands)
    goal = GOALS[4].copy()
    goal[:3, 3] += [5.0, 0.0, 0.0]  # far out of reach
    response = arm.result(arm.send(goal))
    assert response.status == GoalStatus.STATUS_ABORTED
    assert response.result.outcome == R.PLANNING_FAILED
    assert response.result.error_code != 1 and response.result.message
    for _ in range(10):
        arm.spin()
    assert len(arm.commands) == n


def test_the_planner_reports_its_statistics_on_diagnostics(ros):
    """Requests, shares, percentiles and the last error, per node."""
    arm = ros["arm1"]
    assert arm.result(arm.send(GOALS[5])).result.outcome == R.SUCCEEDED
    unreachable = GOALS[6].copy()
    unreachable[:3, 3] += [5.0, 0.0, 0.0]
    assert arm.result(arm.send(unreachable)).result.outcome == R.PLANNING_FAILED
    reports: list = []
    arm.node.create_subscription(
        DiagnosticArray, "/diagnostics", lambda m: reports.extend(m.status), 10
    )
    ours = "/arm1/urplanner: planning"
    assert arm.until(lambda: any(r.name == ours for r in reports)), [r.name for r in reports]
    report = [r for r in reports if r.name == ours][-1]
    values = {kv.key: kv.value for kv in report.values}
    # The policy folder is empty: fallback only, which is a warning saying so.
    assert report.level == DiagnosticStatus.WARN and "fallback only" in report.message
    assert values["policy loaded"] == "none" and report.hardware_id == SCENE.robot.name
    assert int(values["requests (total)"]) >= 2
    assert float(values["fallback share"]) > 0 and float(values["failed share"]) > 0
    assert float(values["learned share"]) == 0
    assert float(values["planning time p95 (ms)"]) >= float(values["planning time p50 (ms)"]) > 0
    assert values["last error"] != "none"


def test_a_goal_no_controller_could_execute_is_aborted_at_once_with_the_reason(ros):
    """Checked before planning and sending: a subscriber of the command topic, and joint
    states newer than state_timeout; otherwise nothing is planned or sent."""
    bare = ros["bare"]
    response = bare.result(bare.send(GOALS[0]))
    assert response.status == GoalStatus.STATUS_ABORTED
    result = response.result
    assert result.outcome == R.NO_CONTROLLER, result.message
    assert f"nothing subscribes to /bare/{COMMAND}" in result.message
    assert result.planning_time == 0.0 and not result.trajectory.points
    # A controller appears, but no joint state has arrived yet.
    sent: list[JointTrajectory] = []
    bare.node.create_subscription(JointTrajectory, COMMAND, sent.append, 10)
    response = bare.result(bare.send(GOALS[0]))
    assert response.result.outcome == R.NO_JOINT_STATES, response.result.message
    assert "no joint states received yet" in response.result.message
    # Only stale joint states (stamped 10 s ago) arrive.
    publisher = bare.node.create_publisher(JointState, "joint_states", 10)
    stale = JointState(name=JOINTS, position=[float(v) for v in SCENE.start_configuration])
    stale.header.stamp = (bare.node.get_clock().now() - Duration(seconds=10.0)).to_msg()
    server = bare.stack.server

    def publish() -> None:
        publisher.publish(stale)
        bare.spin()

    assert wait_for(lambda: server.latest_state() is not None, WAIT, publish)
    response = bare.result(bare.send(GOALS[0]))
    assert response.result.outcome == R.NO_JOINT_STATES, response.result.message
    assert "joint_states is stale" in response.result.message
    assert f"s old (state_timeout {STATE_TIMEOUT:g} s)" in response.result.message
    for _ in range(10):
        bare.spin()
    assert not sent
