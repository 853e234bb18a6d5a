"""``fake_arm``: an ideal arm that executes JointTrajectory commands (like mock hardware).

Subscribes ``command_topic`` (default ``joint_trajectory_controller/joint_trajectory``,
relative, the topic interface of ros2_control's joint_trajectory_controller): each message
replaces the trajectory in progress; a zero stamp starts it now, a later stamp at that time
(the running one continues until then). The robot comes from ``robot_description``
(:mod:`urplanner_ros.description`) or the scene. Publishes ``joint_states`` at ``rate_hz``
(default 100) with the positions and velocities the trajectory prescribes
(:class:`urplanner_core.execution.follower.TrajectoryFollower`), as ros2_control's mock
hardware with joint_state_broadcaster does.
"""

from __future__ import annotations

import time

import numpy as np
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from urplanner_core.execution.follower import TrajectoryFollower
from urplanner_core.scene.scene import load_scene
from urplanner_ros import conversions, description, params, shutdown
from urplanner_ros.params import Param

#: name → parameter (all read at start-up).
PARAMETERS: dict[str, Param] = {
    "scene": Param("default", "Scene name or YAML path: the robot's joints and start pose."),
    "robot_description": Param(
        "", "URDF text replacing the scene's robot (the robot_description topic wins)."
    ),
    "robot_description_timeout": description.TIMEOUT_PARAM,
    "rate_hz": Param(100.0, "Joint state publishing rate (Hz).", low=0.0, low_open=True),
    "command_topic": Param(
        "joint_trajectory_controller/joint_trajectory",
        "JointTrajectory topic to execute.",
    ),
    "initial_positions": Param(
        [0.0],
        "Joint positions before any command (rad); a one-element list = the scene's start.",
    ),
}


class FakeArm(Node):
    """Executes trajectories and publishes the resulting joint states."""

    def __init__(self, **kwargs: object) -> None:
        super().__init__("fake_arm", **kwargs)
        p = params.declare(self, PARAMETERS)
        scene, _, source = description.resolve(
            self, load_scene(p["scene"]), p["robot_description"], p["robot_description_timeout"]
        )
        robot = scene.robot
        initial = np.asarray(p["initial_positions"], dtype=float)
        if len(initial) != robot.dof:
            initial = scene.start_configuration
        self.joint_names = robot.joint_names
        self.follower = TrajectoryFollower(robot.joint_names, robot.clip(initial))
        self.state_pub = self.create_publisher(
            JointState,
            "joint_states",
            QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE),
        )
        self.create_subscription(
            JointTrajectory,
            p["command_topic"],
            self._on_command,
            QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE),
        )
        self.timer = self.create_timer(1.0 / p["rate_hz"], self._publish)
        self.get_logger().info(
            f"fake arm {robot.name} (robot from the {source}): executing "
            f"{self.resolve_topic_name(p['command_topic'])}, "
            f"{self.resolve_topic_name('joint_states')} at {p['rate_hz']:g} Hz"
        )

    def _on_command(self, msg: JointTrajectory) -> None:
        now = time.monotonic()
        if not msg.points:
            self.follower.command(
                self.joint_names, np.zeros(1), self.follower.state(now)[0][None], None, now, now
            )
            return
        stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        start = now
        if stamp > 0:
            start = now + (stamp - self.get_clock().now().nanoseconds * 1e-9)
        pts = msg.points
        times = np.array([conversions.from_duration(pt.time_from_start) for pt in pts])
        positions = np.array([pt.positions for pt in pts], dtype=float)
        has_vel = all(len(pt.velocities) == len(msg.joint_names) for pt in pts)
        velocities = np.array([pt.velocities for pt in pts], dtype=float) if has_vel else None
        try:
            self.follower.command(list(msg.joint_names), times, positions, velocities, start, now)
        except ValueError as exc:
            self.get_logger().error(f"rejected trajectory: {exc}")

    def _publish(self) -> None:
        q, qd = self.follower.state(time.monotonic())
        msg = JointState(name=list(self.joint_names), position=q.tolist(), velocity=qd.tolist())
        msg.header.stamp = self.get_clock().now().to_msg()
        self.state_pub.publish(msg)


def main(args: list[str] | None = None) -> None:
    """Entry point of ``fake_arm``."""
    shutdown.main(FakeArm, args)


if __name__ == "__main__":
    main()
