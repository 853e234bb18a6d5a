"""``recorder``: writes chosen topics, serialized as received, to a rosbag2 MCAP bag.

A small ``ros2 bag record`` for installs without rosbag2: subscribes (raw, no
deserialization) to each topic in ``topics`` once a publisher of it appears (the graph is
polled every ``discovery_period`` s), with a QoS compatible with its publishers (best
effort if any publisher is, transient local if all are), and stores each message with its
receive time and the publishers' offered QoS in a :class:`~urplanner_core.bags.writer.BagWriter`
bag (checkpointed every ``checkpoint_period`` s, so a killed recorder leaves a readable
bag). Message definitions come from ROS 2 Jazzy's types plus TrainingStatus.
"""

from __future__ import annotations

import importlib
import time
from datetime import datetime
from pathlib import Path

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from urplanner_core.bags.types import qos as bag_qos
from urplanner_core.bags.writer import BagWriter
from urplanner_ros import params, shutdown
from urplanner_ros.params import Param

#: name → parameter (all read at start-up).
PARAMETERS: dict[str, Param] = {
    "topics": Param([""], "Topics to record (fully qualified names)."),
    "output": Param("", "Bag directory to create (empty = out/bags/rosbag2_<date-time>)."),
    "discovery_period": Param(
        0.2, "Seconds between looks for publishers of unrecorded topics.", low=0.0, low_open=True
    ),
    "checkpoint_period": Param(
        1.0, "Seconds between checkpoints of the bag.", low=0.0, low_open=True
    ),
}


def message_class(msgtype: str) -> type:
    """The Python class of ``pkg/msg/Name``, or of an action's topic type
    (``pkg/action/Name_FeedbackMessage``, ``..._Feedback``, ``..._Goal``, ``..._Result``)."""
    package, kind, name = msgtype.split("/")
    module = importlib.import_module(f"{package}.{kind}")
    if kind == "action" and not hasattr(module, name) and "_" in name:
        action, part = name.rsplit("_", 1)
        cls = getattr(module, action)
        return getattr(cls.Impl, part) if part == "FeedbackMessage" else getattr(cls, part)
    return getattr(module, name)


class Recorder(Node):
    """Subscribes raw to the chosen topics and writes what arrives."""

    def __init__(self, **kwargs: object) -> None:
        super().__init__("recorder", **kwargs)
        p = params.declare(self, PARAMETERS)
        self.wanted = [t for t in p["topics"] if t]
        if not self.wanted:
            raise ValueError("recorder: parameter 'topics' names no topic")
        stamp = datetime.now().strftime("%Y_%m_%d-%H_%M_%S")
        output = Path(p["output"] or f"out/bags/rosbag2_{stamp}")
        output.parent.mkdir(parents=True, exist_ok=True)
        self.bag = BagWriter(output, checkpoint_period=p["checkpoint_period"])
        self.subscriptions_by_topic: dict[str, object] = {}
        self.counts: dict[str, int] = {}
        self.discovery = self.create_timer(p["discovery_period"], self._discover)
        self.checkpoints = self.create_timer(p["checkpoint_period"], self.bag.checkpoint)
        self.get_logger().info(f"recording {', '.join(self.wanted)} to {output}")

    def _discover(self) -> None:
        types = dict(self.get_topic_names_and_types())
        for topic in self.wanted:
            if topic in self.subscriptions_by_topic or topic not in types:
                continue
            infos = self.get_publishers_info_by_topic(topic)
            if not infos:
                continue
            msgtype = types[topic][0]
            try:
                cls = message_class(msgtype)
                best_effort = any(
                    i.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for i in infos
                )
                latched = all(
                    i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos
                )
                offered = [
                    bag_qos(
                        reliable=i.qos_profile.reliability != ReliabilityPolicy.BEST_EFFORT,
                        depth=max(1, int(i.qos_profile.depth)),
                        transient_local=i.qos_profile.durability
                        == DurabilityPolicy.TRANSIENT_LOCAL,
                    )
                    for i in infos
                ]
                self.bag.add_topic(topic, msgtype, offered)
            except Exception as exc:  # one unrecordable type must not stop the recording
                self.get_logger().error(f"cannot record {topic} ({msgtype}): {exc}")
                self.subscriptions_by_topic[topic] = None
                continue
            qos = QoSProfile(
                depth=100,
                reliability=(
                    ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE
                ),
                durability=(
                    DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE
                ),
            )
            self.counts[topic] = 0
            self.subscriptions_by_topic[topic] = self.create_subscription(
                cls, topic, lambda data, t=topic: self._on_message(t, data), qos, raw=True
            )
            self.get_logger().info(f"recording {topic} ({msgtype})")

    def _on_message(self, topic: str, data: bytes) -> None:
        self.bag.write(topic, time.time_ns(), data)
        self.counts[topic] += 1

    def close(self) -> None:
        """Close the bag and log what it holds."""
        self.bag.close()
        summary = ", ".join(f"{t}: {n}" for t, n in self.counts.items()) or "nothing"
        self.get_logger().info(f"bag {self.bag.path} closed ({summary})")


def main(args: list[str] | None = None) -> None:
    """Entry point of ``recorder``."""
    shutdown.main(Recorder, args)


if __name__ == "__main__":
    main()
