"""replanner as a subprocess with fake_arm: commands from the measured state, stale joint
states, hold.

The test node publishes a fixed goal and listens to the command topic, ``~/status`` and
``/joint_states``. Nothing here depends on how fast the machine is: the publishing rate is
``urplanner bench replanner``'s; the waits below only bound how long a test may hang.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

#: Starts worker processes, nodes or trainings: left out of `make test-fast`.
pytestmark = pytest.mark.slow

rclpy = pytest.importorskip("rclpy", reason="rclpy not importable: ROS 2 wheels missing")
pytest.importorskip("urplanner_ros.replanner", reason="urplanner_ros not built")

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import PoseStamped  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.parameter_client import AsyncParameterClient  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from ros_processes import Executables, module_domain, wait_for  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from trajectory_msgs.msg import JointTrajectory  # noqa: E402

from urplanner_core.scene.scene import load_scene  # noqa: E402
from urplanner_msgs_py.msg import ReplannerStatus  # noqa: E402
from urplanner_ros.conversions import matrix_to_pose  # noqa: E402

RATE = 50.0
STATE_TIMEOUT = 0.5
SCENE = load_scene("default")
COMMAND = "/joint_trajectory_controller/joint_trajectory"  # relative names, no namespace


@pytest.fixture(scope="module")
def graph(tmp_path_factory):
    domain = module_domain(__name__)
    exes = Executables(domain, tmp_path_factory.mktemp("logs"))
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    node = rclpy.create_node("test_replanner", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    state = {"commands": [], "status": [], "states": [], "typed": [], "diagnostics": []}
    node.create_subscription(
        JointTrajectory,
        COMMAND,
        lambda m: state["commands"].append((time.monotonic(), m)),
        QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE),
    )
    latched = QoSProfile(
        depth=1,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
    )

    def on_status(msg: ReplannerStatus) -> None:
        state["typed"].append(msg)
        state["status"].append(msg.status)

    node.create_subscription(ReplannerStatus, "/replanner/status", on_status, latched)
    node.create_subscription(
        DiagnosticArray,
        "/diagnostics",
        lambda m: state["diagnostics"].extend(
            s for s in m.status if s.name.startswith("/replanner")
        ),
        10,
    )
    # Every joint state fake_arm publishes (reliable, deep: none is dropped while the test
    # process waits for the CPU), to compare the commands' first points with.
    node.create_subscription(
        JointState,
        "/joint_states",
        lambda m: state["states"].append(np.array(m.position)),
        QoSProfile(depth=10000, reliability=ReliabilityPolicy.RELIABLE),
    )
    goal_pub = node.create_publisher(
        PoseStamped,
        "/urplanner/goal",
        QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE),
    )
    exes.start("fake_arm")
    exes.start(
        "replanner",
        "--ros-args",
        "-p",
        f"rate_hz:={RATE}",
        "-p",
        f"state_timeout:={STATE_TIMEOUT}",
    )

    def spin():
        executor.spin_once(timeout_sec=0.01)

    def publish_goal(base_T_goal):
        msg = PoseStamped()
        msg.header.frame_id = SCENE.robot.base_frame
        msg.pose = matrix_to_pose(base_T_goal)
        goal_pub.publish(msg)

    state["parameters"] = AsyncParameterClient(node, "/replanner")
    try:
        yield exes, state, spin, publish_goal
    finally:
        exes.stop_all()
        executor.shutdown()
        node.destroy_node()
        context.try_shutdown()


def _measured_at(first_points: list[np.ndarray], states: list[np.ndarray]) -> list[int]:
    """For each command's first point, in order, the index of a joint state it equals, no
    earlier than the previous command's (``-1`` where there is none): each command starts
    at a state the arm reported, and never at an older one than the command before."""
    measured = np.array(states)
    out, lo = [], 0
    for q in first_points:
        hits = np.flatnonzero(np.all(measured[lo:] == q, axis=1)) if len(measured) else []
        if not len(hits):
            out.append(-1)
            continue
        lo += int(hits[0])
        out.append(lo)
    return out


def _settled(items: list, seconds: float):
    """A condition for :func:`wait_for`: ``items`` did not grow for ``seconds``."""
    last = [len(items), time.monotonic()]

    def condition() -> bool:
        if len(items) != last[0]:
            last[:] = [len(items), time.monotonic()]
        return time.monotonic() - last[1] >= seconds

    return condition


def test_commands_from_the_measured_state_stale_and_hold(graph):
    exes, state, spin, publish_goal = graph
    region = SCENE.target_region
    goal = SCENE.goal_in_base(region.center, region.rotation)
    # Publish until the replanner has a plan and commands flow.
    end = time.monotonic() + 40.0
    while not state["commands"] and time.monotonic() < end:
        publish_goal(goal)
        wait_for(lambda: bool(state["commands"]), 0.5, spin)
    assert state["commands"], "replanner never published a command:\n" + exes.log("replanner")

    # Commands keep coming while the worker process plans, each one starting at a joint
    # state the arm reported, never at an older one than the command before it.
    start = len(state["commands"])
    assert wait_for(lambda: len(state["commands"]) >= start + 50, 60.0, spin), (
        f"{len(state['commands']) - start} of 50 commands:\n" + exes.log("replanner")
    )
    commands = [m for _, m in state["commands"][start : start + 50]]
    firsts = [np.array(m.points[0].positions) for m in commands]
    # A command can overtake the joint state it started at: wait for that state.
    assert wait_for(lambda: -1 not in _measured_at(firsts, state["states"]), 10.0, spin), (
        "a command starts at a state the arm never reported: "
        f"{_measured_at(firsts, state['states'])}"
    )
    last = commands[-1]
    assert last.header.stamp.sec == 0 and last.header.stamp.nanosec == 0
    assert last.points[0].time_from_start.sec == 0 and last.points[0].time_from_start.nanosec == 0
    assert list(last.joint_names) == list(SCENE.robot.joint_names)

    # Diagnostics: the rate it holds and the age of the joint states.
    assert wait_for(lambda: len(state["diagnostics"]) >= 2, 10.0, spin), "no /diagnostics"
    report = state["diagnostics"][-1]
    values = {kv.key: kv.value for kv in report.values}
    assert report.name == "/replanner: tracking" and values["status"] == "tracking"
    assert values["rate_hz (set)"] == f"{RATE:g}" and float(values["rate (held, Hz)"]) > 0
    assert values["rate held"] in ("yes", "no") and float(values["state age (s)"]) >= 0
    assert int(values["plans"]) >= 1
    tracking = [m for m in state["typed"] if m.status == ReplannerStatus.TRACKING][-1]
    assert tracking.has_goal and tracking.state_age >= 0 and tracking.header.stamp.sec > 0

    # Stale: stop the arm; the replanner reports it and publishes nothing more.
    exes.stop("fake_arm")
    assert wait_for(lambda: any(s.startswith("stale") for s in state["status"]), 20.0, spin), (
        state["status"]
    )
    assert wait_for(lambda: "stale joint states" in exes.log("replanner"), 10.0, spin)
    # Commands published before the stale decision may still be on their way.
    assert wait_for(_settled(state["commands"], 0.5), 20.0, spin), "commands did not stop"
    n = len(state["commands"])
    wait_for(lambda: False, STATE_TIMEOUT + 1.0, spin)
    assert len(state["commands"]) == n, f"{len(state['commands']) - n} commands while stale"

    # Unreachable goal with fresh states again: hold (single point at the measured state).
    since = len(state["states"])
    exes.start("fake_arm")
    far = np.eye(4)
    far[:3, 3] = [2.0, 0.0, 0.5]
    n = len(state["commands"])
    end = time.monotonic() + 30.0
    while not any(s.startswith("hold") for s in state["status"]) and time.monotonic() < end:
        publish_goal(far)
        wait_for(lambda: False, 0.2, spin)
    assert any(s.startswith("hold") for s in state["status"]), state["status"]
    assert wait_for(lambda: len(state["commands"]) > n + 5, 20.0, spin)
    hold = state["commands"][-1][1]
    assert len(hold.points) == 1
    held = [np.array(hold.points[0].positions)]
    assert wait_for(lambda: _measured_at(held, state["states"][since:]) != [-1], 10.0, spin)
    assert "goal unreachable" in exes.log("replanner")


def test_tracking_parameters_change_at_runtime_the_others_are_refused(graph):
    exes, state, spin, _ = graph
    client = state["parameters"]
    assert wait_for(lambda: client.services_are_ready(), 30.0, spin), exes.log("replanner")

    def set_parameter(name, value):
        future = client.set_parameters([Parameter(name, value=value)])
        assert wait_for(future.done, 20.0, spin), f"no answer setting {name}"
        return future.result().results[0]

    result = set_parameter("velocity_scaling", 0.5)  # the worker process's: fixed
    assert not result.successful and "velocity_scaling: read only at start-up" in result.reason
    result = set_parameter("rate_hz", 0.0)
    assert not result.successful and "rate_hz must be > 0" in result.reason
    result = set_parameter("retry_period", 2.5)
    assert result.successful, result.reason
    assert wait_for(lambda: "now retry_period 2.5" in exes.log("replanner"), 10.0, spin)
    result = set_parameter("rate_hz", 25.0)
    assert result.successful, result.reason
    assert wait_for(lambda: "now rate_hz 25.0" in exes.log("replanner"), 10.0, spin)
