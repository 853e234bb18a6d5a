"""``description_publisher``: the scene robot's URDF on ``robot_description``, latched.

What ``robot_state_publisher`` offers on a full ROS 2 install (without its TF output): one
``std_msgs/String`` with the URDF text on the relative ``robot_description`` topic,
reliable and transient local, so nodes started later get it too. The demo runs it here,
where the pip wheels have no robot_state_publisher; on a full install either one works.
"""

from __future__ import annotations

from rclpy.node import Node
from std_msgs.msg import String

from urplanner_core.scene.scene import load_scene
from urplanner_ros import description, params, shutdown
from urplanner_ros.params import Param

#: name → parameter (all read at start-up).
PARAMETERS: dict[str, Param] = {
    "scene": Param("default", "Scene name or YAML path whose robot's URDF is published."),
    "robot_description": Param("", "URDF text to publish instead of the scene robot's."),
}


class DescriptionPublisher(Node):
    """Publishes the URDF once, latched."""

    def __init__(self, **kwargs: object) -> None:
        super().__init__("description_publisher", **kwargs)
        p = params.declare(self, PARAMETERS)
        text = p["robot_description"]
        if not text:
            robot = load_scene(p["scene"]).robot
            if robot.urdf_xml is None:
                raise ValueError(f"robot '{robot.name}' has no URDF (a DH model)")
            text = robot.urdf_xml
        self.publisher = self.create_publisher(String, description.TOPIC, description.QOS)
        self.publisher.publish(String(data=text))
        self.get_logger().info(
            f"publishing {len(text)} characters on {self.publisher.topic_name} (latched)"
        )


def main(args: list[str] | None = None) -> None:
    """Entry point of ``description_publisher``."""
    shutdown.main(DescriptionPublisher, args)


if __name__ == "__main__":
    main()
