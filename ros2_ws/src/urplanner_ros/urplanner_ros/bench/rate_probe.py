"""Probe for ``urplanner bench replanner``: receive times of JointTrajectory topics.

Run by the benchmark as ``python -m urplanner_ros.bench.rate_probe OUT.json --seconds T
--topic A --topic B`` with the workspace sourced. It waits until every topic has delivered a first
message (or ``--wait`` passes), then records ``time.monotonic()`` of every message for
``--seconds`` and writes ``{"topics": {topic: [t, ...]}, "started": bool}``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from trajectory_msgs.msg import JointTrajectory


def main(argv: list[str] | None = None) -> None:
    """Record receive times and write them as JSON."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("out", type=Path)
    parser.add_argument("--topic", action="append", required=True)
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--wait", type=float, default=60.0, help="seconds to wait for data")
    args = parser.parse_args(argv)
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("urplanner_rate_probe", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    times: dict[str, list[float]] = {topic: [] for topic in args.topic}
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    for topic in args.topic:
        node.create_subscription(
            JointTrajectory, topic, lambda _msg, t=topic: times[t].append(time.monotonic()), qos
        )
    try:
        deadline = time.monotonic() + args.wait
        while not all(times.values()) and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        started = all(times.values())
        for values in times.values():
            values.clear()
        end = time.monotonic() + (args.seconds if started else 0.0)
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.01)
    finally:
        executor.shutdown()
        node.destroy_node()
        context.try_shutdown()
    args.out.write_text(json.dumps({"topics": times, "started": started}))


if __name__ == "__main__":
    main()
