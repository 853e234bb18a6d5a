"""replanner as a subprocess with fake_arm: publishing rate, stale joint states, hold.

The test node publishes a fixed goal and listens to the command topic and ``~/status``.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy", reason="rclpy not importable: ROS 2 wheels missing")
pytest.importorskip("urplanner_ros.replanner", reason="urplanner_ros not built")

from geometry_msgs.msg import PoseStamped  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from ros_processes import Executables, module_domain, wait_for  # noqa: E402
from std_msgs.msg import String  # noqa: E402
from trajectory_msgs.msg import JointTrajectory  # noqa: E402

from urplanner_core.scene.scene import load_scene  # noqa: E402
from urplanner_ros.conversions import matrix_to_pose  # noqa: E402

RATE = 50.0
STATE_TIMEOUT = 0.5
SCENE = load_scene("default")
COMMAND = "/joint_trajectory_controller/joint_trajectory"


@pytest.fixture(scope="module")
def graph(tmp_path_factory):
    domain = module_domain(__name__)
    exes = Executables(domain, tmp_path_factory.mktemp("logs"))
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    node = rclpy.create_node("test_replanner", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    state = {"commands": [], "status": []}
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
    node.create_subscription(
        String, "/replanner/status", lambda m: state["status"].append(m.data), latched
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

    try:
        yield exes, state, spin, publish_goal
    finally:
        exes.stop_all()
        executor.shutdown()
        node.destroy_node()
        context.try_shutdown()


def test_rate_stale_and_hold(graph):
    exes, state, spin, publish_goal = graph
    region = SCENE.target_region
    goal = SCENE.goal_in_base(region.center, region.rotation)
    # Publish until the replanner has a plan and commands flow.
    end = time.monotonic() + 40.0
    while not state["commands"] and time.monotonic() < end:
        publish_goal(goal)
        wait_for(lambda: bool(state["commands"]), 0.5, spin)
    assert state["commands"], "replanner never published a command:\n" + exes.log("replanner")

    # Rate over 3 s.
    wait_for(lambda: False, 0.5, spin)
    start = len(state["commands"])
    t0 = time.monotonic()
    wait_for(lambda: False, 3.0, spin)
    stamps = [t for t, _ in state["commands"][start:] if t >= t0]
    rate = (len(stamps) - 1) / (stamps[-1] - stamps[0])
    print(f"replanner command rate {rate:.1f} Hz (configured {RATE:g} Hz)")
    # Commands keep flowing while plans are made in the worker process. The rate itself is
    # measured by `urplanner bench replanner` on an idle machine; on a busy CI machine the
    # receiving test process is as starved as the replanner, so only half is required.
    assert rate >= 0.5 * RATE, f"{rate:.1f} Hz < 50% of {RATE} Hz"
    last = state["commands"][-1][1]
    assert last.header.stamp.sec == 0 and last.header.stamp.nanosec == 0
    assert last.points[0].time_from_start.sec == 0 and last.points[0].time_from_start.nanosec == 0
    assert list(last.joint_names) == list(SCENE.robot.joint_names)

    # Stale: stop the arm; within the timeout (+ a tick) the commands stop.
    exes.stop("fake_arm")
    t_stop = time.monotonic()
    wait_for(lambda: False, STATE_TIMEOUT + 1.5, spin)
    late = [t for t, _ in state["commands"] if t > t_stop + STATE_TIMEOUT + 0.3]
    assert not late, f"{len(late)} commands after joint states stopped"
    assert any(s.startswith("stale") for s in state["status"]), state["status"]
    assert wait_for(lambda: "stale joint states" in exes.log("replanner"), 2.0, spin)

    # Unreachable goal with fresh states again: hold (single point at the measured state).
    exes.start("fake_arm")
    far = np.eye(4)
    far[:3, 3] = [2.0, 0.0, 0.5]
    n = len(state["commands"])
    end = time.monotonic() + 30.0
    while not any(s.startswith("hold") for s in state["status"]) and time.monotonic() < end:
        publish_goal(far)
        wait_for(lambda: False, 0.2, spin)
    assert any(s.startswith("hold") for s in state["status"]), state["status"]
    assert wait_for(lambda: len(state["commands"]) > n + 5, 5.0, spin)
    hold = state["commands"][-1][1]
    assert len(hold.points) == 1
    assert "goal unreachable" in exes.log("replanner")
