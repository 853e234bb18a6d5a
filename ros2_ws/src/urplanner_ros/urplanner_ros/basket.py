"""``basket``: publishes a goal pose moving around the scene's target region.

A basket on a conveyor-like circle (:func:`urplanner_core.execution.goals.basket_goal`):
``/urplanner/goal`` (geometry_msgs/PoseStamped, robot base frame) at ``rate_hz``.
"""

from __future__ import annotations

import time

import rclpy
from geometry_msgs.msg import PoseStamped
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from urplanner_core.execution.goals import basket_goal
from urplanner_core.scene.scene import load_scene
from urplanner_ros import conversions, shutdown

PARAMETERS: dict[str, tuple[object, str]] = {
    "scene": ("default", "Scene name or YAML path (its target region is the basket's track)."),
    "rate_hz": (20.0, "Goal publishing rate (Hz)."),
    "period": (12.0, "Seconds per lap of the basket's circle."),
    "fraction": (0.8, "Fraction of the target region's x-y extent the circle spans."),
    "goal_topic": ("/urplanner/goal", "PoseStamped topic of the moving goal."),
    "start_delay": (
        0.0,
        "Seconds between creating the publisher and the first goal (lets recorders subscribe).",
    ),
}


class Basket(Node):
    """Publishes the basket's pose at a fixed rate."""

    def __init__(self, **kwargs: object) -> None:
        super().__init__("basket", **kwargs)
        for name, (default, description) in PARAMETERS.items():
            self.declare_parameter(name, default, ParameterDescriptor(description=description))
        p = {name: self.get_parameter(name).value for name in PARAMETERS}
        if p["rate_hz"] <= 0:
            raise ValueError("basket: rate_hz must be > 0")
        self.scene = load_scene(p["scene"])
        self.period = float(p["period"])
        self.fraction = float(p["fraction"])
        basket_goal(self.scene, 0.0, self.period, self.fraction)  # validates period, fraction
        self.frame = self.scene.robot.base_frame
        self.pub = self.create_publisher(
            PoseStamped,
            p["goal_topic"],
            QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE),
        )
        self.t0 = time.monotonic() + float(p["start_delay"])
        self.timer = self.create_timer(1.0 / p["rate_hz"], self._publish)
        self.get_logger().info(
            f"basket on {p['goal_topic']}: {self.period:g} s laps in scene '{self.scene.name}'"
        )

    def _publish(self) -> None:
        t = time.monotonic() - self.t0
        if t < 0:
            return
        base_T_goal = basket_goal(self.scene, t, self.period, self.fraction)
        msg = PoseStamped()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = self.frame
        msg.pose = conversions.matrix_to_pose(base_T_goal)
        self.pub.publish(msg)


def main(args: list[str] | None = None) -> None:
    """Entry point of ``basket``."""
    shutdown.init(args)
    node = None
    try:
        node = Basket()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
