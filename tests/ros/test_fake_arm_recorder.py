"""fake_arm follows a short trajectory; recorder writes a bag that the analysis reads.

Nothing here depends on how fast the machine is: the waits only bound how long a test may
hang, and the joint states are compared with the commanded path, not counted per second.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

#: Starts worker processes, nodes or trainings: left out of `make test-fast`.
pytestmark = pytest.mark.slow

rclpy = pytest.importorskip("rclpy", reason="rclpy not importable: ROS 2 wheels missing")
pytest.importorskip("urplanner_ros.fake_arm", reason="urplanner_ros not built")

from builtin_interfaces.msg import Duration  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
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
    # Reliable and deep: no joint state is dropped while the test process waits for the CPU.
    node.create_subscription(
        JointState,
        "/joint_states",
        lambda m: states.append(np.array(m.position)),
        QoSProfile(depth=10000, reliability=ReliabilityPolicy.RELIABLE),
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
        assert np.allclose(states[-1], q0)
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
        assert wait_for(lambda: np.allclose(states[-1], q1, atol=1e-6), 30.0, spin), (
            states[-1] - q1
        )
        # Up to the first state at q1, the arm moved along the commanded straight line
        # q0 + s (q1 - q0), with s rising from 0 to 1, through states in between.
        reached = n + next(k for k, q in enumerate(states[n:]) if np.allclose(q, q1, atol=1e-6))
        moving = np.array(states[n : reached + 1])
        s = (moving[:, 0] - q0[0]) / (q1[0] - q0[0])
        np.testing.assert_allclose(moving, q0 + s[:, None] * (q1 - q0), atol=1e-9)
        assert np.all(np.diff(s) >= -1e-9), s
        assert np.any((s > 0.01) & (s < 0.99)), f"no joint state between q0 and q1: {s}"
        # And it stays there.
        k = len(states)
        assert wait_for(lambda: len(states) > k + 5, 30.0, spin)
        assert np.allclose(np.array(states[k:]), q1, atol=1e-6), np.array(states[k:]) - q1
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
