"""``basket``: publishes a goal pose moving around the scene's target region.

A basket on a conveyor-like circle (:func:`urplanner_core.execution.goals.basket_goal`):
``urplanner/goal`` (relative; geometry_msgs/PoseStamped, robot base frame) at ``rate_hz``. With
``min_subscribers`` it waits (up to ``subscriber_timeout``) until that many subscriptions
have matched before the basket starts moving, so a recorder misses none of its goals.
"""

from __future__ import annotations

import time

from geometry_msgs.msg import PoseStamped
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from urplanner_core.execution.goals import basket_goal
from urplanner_core.scene.scene import load_scene
from urplanner_ros import conversions, params, shutdown
from urplanner_ros.params import Param

#: name → parameter (all read at start-up).
PARAMETERS: dict[str, Param] = {
    "scene": Param(
        "default", "Scene name or YAML path (its target region is the basket's track)."
    ),
    "rate_hz": Param(20.0, "Goal publishing rate (Hz).", low=0.0, low_open=True),
    "period": Param(12.0, "Seconds per lap of the basket's circle.", low=0.0, low_open=True),
    "fraction": Param(
        0.8, "Fraction of the target region's x-y extent the circle spans.", low=0.0, high=1.0
    ),
    "goal_topic": Param("urplanner/goal", "PoseStamped topic of the moving goal."),
    "start_delay": Param(
        0.0,
        "Seconds between creating the publisher and the first goal (lets recorders subscribe).",
        low=0.0,
    ),
    "min_subscribers": Param(
        0,
        "Matched subscriptions (e.g. replanner + recorder) to wait for before the first goal.",
        low=0,
    ),
    "subscriber_timeout": Param(
        10.0,
        "Seconds to wait for min_subscribers; then the basket starts anyway, with a warning.",
        low=0.0,
    ),
}


class Basket(Node):
    """Publishes the basket's pose at a fixed rate."""

    def __init__(self, **kwargs: object) -> None:
        super().__init__("basket", **kwargs)
        p = params.declare(self, PARAMETERS)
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
        self.start_delay = float(p["start_delay"])
        self.min_subscribers = int(p["min_subscribers"])
        self.wait_until = time.monotonic() + float(p["subscriber_timeout"])
        self.t0: float | None = None
        self.timer = self.create_timer(1.0 / p["rate_hz"], self._publish)
        self.get_logger().info(
            f"basket on {p['goal_topic']}: {self.period:g} s laps in scene '{self.scene.name}'"
        )

    def _publish(self) -> None:
        now = time.monotonic()
        if self.t0 is None:
            matched = self.pub.get_subscription_count()
            if matched < self.min_subscribers and now < self.wait_until:
                return
            if matched < self.min_subscribers:
                self.get_logger().warning(
                    f"only {matched} of {self.min_subscribers} subscribers matched: "
                    "starting anyway"
                )
            self.t0 = now + self.start_delay
        t = now - self.t0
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
    shutdown.main(Basket, args)


if __name__ == "__main__":
    main()
