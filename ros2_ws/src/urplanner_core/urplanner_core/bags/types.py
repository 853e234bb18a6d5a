"""The message types the bags use: ROS 2 Jazzy's plus ``urplanner_msgs_py/msg/TrainingStatus``.

The TrainingStatus definition is read from its ``.msg`` file (the source tree, or the
``share/urplanner_msgs_py/msg`` folder of a prefix on ``AMENT_PREFIX_PATH``), so the bag's
embedded schema is exactly the interface package's.
"""

from __future__ import annotations

import os
from functools import lru_cache
from pathlib import Path

from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

TRAINING_STATUS = "urplanner_msgs_py/msg/TrainingStatus"
CUSTOM_MSGS = {TRAINING_STATUS: "TrainingStatus.msg"}


def _msg_dirs() -> list[Path]:
    src = Path(__file__).resolve().parents[3] / "urplanner_msgs_py" / "msg"
    dirs = [src]
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        if prefix:
            dirs.append(Path(prefix) / "share" / "urplanner_msgs_py" / "msg")
    return dirs


def msg_definition(msgtype: str) -> str:
    """The ``.msg`` text of one of :data:`CUSTOM_MSGS`."""
    name = CUSTOM_MSGS[msgtype]
    for folder in _msg_dirs():
        path = folder / name
        if path.is_file():
            return path.read_text()
    raise FileNotFoundError(
        f"{name} not found in {', '.join(map(str, _msg_dirs()))}: build and source the "
        "workspace (ros2_ws/install/setup.bash)"
    )


@lru_cache(maxsize=1)
def typestore() -> Typestore:
    """ROS 2 Jazzy message types plus the URPlanner interfaces (cached)."""
    store = get_typestore(Stores.ROS2_JAZZY)
    for msgtype in CUSTOM_MSGS:
        store.register(get_types_from_msg(msg_definition(msgtype), msgtype))
    return store


def qos(
    reliable: bool = True,
    depth: int = 10,
    transient_local: bool = False,
) -> Qos:
    """A QoS profile as rosbag2 stores it in ``offered_qos_profiles``.

    Defaults are rclpy's default profile (reliable, volatile, keep last 10); joint states use
    ``reliable=False`` (sensor data), latched topics such as scene markers
    ``transient_local=True``.
    """
    infinite = QosTime(0, 0)
    return Qos(
        history=QosHistory.KEEP_LAST,
        depth=depth,
        reliability=QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
        durability=QosDurability.TRANSIENT_LOCAL if transient_local else QosDurability.VOLATILE,
        deadline=infinite,
        lifespan=infinite,
        liveliness=QosLiveliness.AUTOMATIC,
        liveliness_lease_duration=infinite,
        avoid_ros_namespace_conventions=False,
    )
