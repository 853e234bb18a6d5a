"""Smoke-test executable: start a node, log the urplanner_core version, exit.

It proves that the workspace is sourced correctly: rclpy loads, a node joins the
graph, and urplanner_core is importable next to the ROS packages.
"""

from __future__ import annotations

import rclpy
from rclpy.node import Node

import urplanner_core
from urplanner_ros import shutdown


class PingNode(Node):
    """Node that reports the installed urplanner_core version once."""

    def __init__(self) -> None:
        super().__init__("urplanner_ping")
        self.get_logger().info(f"urplanner_core {urplanner_core.__version__}")


def main(args: list[str] | None = None) -> None:
    """Entry point of ``urplanner_ping``; returns after one round of callbacks."""
    shutdown.main(
        PingNode,
        args,
        run=lambda node: rclpy.spin_once(node, timeout_sec=0.0),
    )


if __name__ == "__main__":
    main()
