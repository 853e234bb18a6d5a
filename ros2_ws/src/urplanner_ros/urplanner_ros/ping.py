"""Smoke-test executable: start a node, log the urplanner_core version, exit.

It proves that the workspace is sourced correctly: rclpy loads, a node joins the
graph, and urplanner_core is importable next to the ROS packages.
"""

from __future__ import annotations

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

import urplanner_core


class PingNode(Node):
    """Node that reports the installed urplanner_core version once."""

    def __init__(self) -> None:
        super().__init__("urplanner_ping")
        self.get_logger().info(f"urplanner_core {urplanner_core.__version__}")


def main(args: list[str] | None = None) -> None:
    """Entry point of ``urplanner_ping``; returns after one round of callbacks."""
    rclpy.init(args=args)
    node = PingNode()
    try:
        rclpy.spin_once(node, timeout_sec=0.0)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
