"""fake_arm follows a short trajectory; recorder writes a bag that the analysis reads."""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy", reason="rclpy not importable: ROS 2 wheels missing")
pytest.importorskip("urplanner_ros.fake_arm", reason="urplanner_ros not built")

from builtin_interfaces.msg import Duration  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data  # noqa: E402
from ros_processes import Executables, module_domain, wait_for  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint  # noqa: E402

from urplanner_core.scene.scene import load_scene  # noqa: E402

SCENE = load_scene("default")
COMMAND = "/joint_trajectory_controller/joint_trajectory"
PLANNED = "/test/planned_trajectory"


def test_fake_arm_follows_and_recorder_bag_analyses(tmp_path):
    domain = module_domain(__name__)
    exes = Executables(domain, tmp_path)
    bag = tmp_path / "bag"
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    node = rclpy.create_node("test_fake_arm", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    states = []
    node.create_subscription(
        JointState,
        "/joint_states",
        lambda m: states.append((time.monotonic(), np.array(m.position))),
        qos_profile_sensor_data,
    )
    reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    command_pub = node.create_publisher(JointTrajectory, COMMAND, reliable)
    planned_pub = node.create_publisher(JointTrajectory, PLANNED, reliable)

    def spin():
        executor.spin_once(timeout_sec=0.01)

    try:
        exes.start(
            "recorder",
            "--ros-args",
            "-p",
            f"topics:=['/joint_states','{PLANNED}']",
            "-p",
            f"output:={bag}",
        )
        exes.start("fake_arm")
        assert wait_for(lambda: len(states) > 5, 30.0, spin), exes.log("fake_arm")
        q0 = SCENE.start_configuration
        assert np.allclose(states[-1][1], q0)
        # Wait until the recorder subscribed to both topics (it logs each).
        assert wait_for(lambda: exes.log("recorder").count("recording /") >= 2, 15.0, spin)

        q1 = q0 + np.array([0.3, -0.2, 0.1, 0.2, 0.0, 0.0, 0.1])
        traj = JointTrajectory(joint_names=list(SCENE.robot.joint_names))
        for t in np.linspace(0.0, 1.0, 11):
            s = 3 * t**2 - 2 * t**3
            point = JointTrajectoryPoint(positions=(q0 + s * (q1 - q0)).tolist())
            point.velocities = ((6 * t - 6 * t**2) * (q1 - q0)).tolist()
            point.time_from_start = Duration(sec=int(t), nanosec=int(round(t % 1 * 1e9)))
            traj.points.append(point)
        n = len(states)
        command_pub.publish(traj)
        planned_pub.publish(traj)
        t_sent = time.monotonic()
        wait_for(lambda: False, 1.5, spin)
        during = [(t - t_sent, q) for t, q in states[n:] if t - t_sent < 1.0]
        assert np.allclose(states[-1][1], q1, atol=1e-6), states[-1][1] - q1
        # In between, joint 1 moves monotonically from q0 to q1.
        j1 = np.array([q[0] for _, q in during])
        # (100 Hz nominal; a busy machine delivers fewer, and the rate is not the point.)
        assert len(j1) > 10 and np.all(np.diff(j1) >= -1e-9) and j1[0] < j1[-1]
        assert q0[0] < j1[len(j1) // 2] < q1[0]
        exes.stop("recorder")
    finally:
        exes.stop_all()
        executor.shutdown()
        node.destroy_node()
        context.try_shutdown()

    result = subprocess.run(
        [sys.executable, "-m", "urplanner_core.cli", "bag", "analyze", str(bag),
         "--out", str(tmp_path / "analysis")],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert PLANNED in result.stdout and "trajectories: 1, successful: 1" in result.stdout
    assert (tmp_path / "analysis" / "trajectories.png").is_file()
    lines = (tmp_path / "analysis" / "trajectories.csv").read_text().splitlines()
    assert len(lines) == 2 and lines[1].startswith(PLANNED)
