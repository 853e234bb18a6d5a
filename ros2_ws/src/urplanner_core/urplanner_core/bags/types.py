"""The message types the bags use: ROS 2 Jazzy's plus URPlanner's (TrainingStatus,
ReplannerStatus and the MoveToPose action's feedback).

Their definitions are read from the interface files (the source tree, or the
``share/urplanner_msgs_py/msg`` folder of a prefix on ``AMENT_PREFIX_PATH``), so the bag's
embedded schema is exactly the interface package's.
"""

from __future__ import annotations

import os
import re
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
REPLANNER_STATUS = "urplanner_msgs_py/msg/ReplannerStatus"
#: The feedback inside it. Named as a message type: rosbags writes nested types of a schema
#: only as ``pkg/msg/Name`` (the CDR layout, all a reader uses, is the same).
MOVE_FEEDBACK = "urplanner_msgs_py/msg/MoveToPose_Feedback"
#: The type of the MoveToPose action's feedback topic (``.../_action/feedback``).
MOVE_FEEDBACK_MESSAGE = "urplanner_msgs_py/action/MoveToPose_FeedbackMessage"
#: type → (interface folder, file, section): the section of a ``.action`` file is 0 goal,
#: 1 result, 2 feedback; ``None`` is the whole file.
CUSTOM_MSGS: dict[str, tuple[str, str, int | None]] = {
    TRAINING_STATUS: ("msg", "TrainingStatus.msg", None),
    REPLANNER_STATUS: ("msg", "ReplannerStatus.msg", None),
    MOVE_FEEDBACK: ("action", "MoveToPose.action", 2),
}
#: Types defined from the ones above (the action's wrapped feedback), in registration order.
DERIVED_MSGS = {
    MOVE_FEEDBACK_MESSAGE: f"unique_identifier_msgs/UUID goal_id\n{MOVE_FEEDBACK} feedback\n",
}


def _msg_dirs(kind: str = "msg") -> list[Path]:
    src = Path(__file__).resolve().parents[3] / "urplanner_msgs_py" / kind
    dirs = [src]
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        if prefix:
            dirs.append(Path(prefix) / "share" / "urplanner_msgs_py" / kind)
    return dirs


def msg_definition(msgtype: str) -> str:
    """The ``.msg`` text of one of :data:`CUSTOM_MSGS` (or :data:`DERIVED_MSGS`)."""
    if msgtype in DERIVED_MSGS:
        return DERIVED_MSGS[msgtype]
    kind, name, section = CUSTOM_MSGS[msgtype]
    for folder in _msg_dirs(kind):
        path = folder / name
        if path.is_file():
            text = path.read_text()
            if section is None:
                return text
            return re.split(r"^---\s*$", text, flags=re.MULTILINE)[section]
    raise FileNotFoundError(
        f"{name} not found in {', '.join(map(str, _msg_dirs(kind)))}: build and source the "
        "workspace (ros2_ws/install/setup.bash)"
    )


@lru_cache(maxsize=1)
def typestore() -> Typestore:
    """ROS 2 Jazzy message types plus the URPlanner interfaces (cached)."""
    store = get_typestore(Stores.ROS2_JAZZY)
    for msgtype in (*CUSTOM_MSGS, *DERIVED_MSGS):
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


def cdr_length(store: Typestore, msgtype: str, data: bytes | memoryview) -> int:
    """Bytes that the CDR message ``data`` of ``msgtype`` really uses (header included).

    ``rclpy.serialization.serialize_message`` with the rmw_fastrtps of the pip wheels
    returns a buffer some bytes longer than the message (uninitialized tail); messages
    taken from the network are exact. rosbags refuses more than 3 trailing bytes.
    """
    msgdef = store.get_msgdef(msgtype)
    func = msgdef.deserialize_cdr_le if data[1] else msgdef.deserialize_cdr_be
    _, pos = func(bytes(data[4:]), 0, msgdef.cls, store)
    return 4 + pos


def exact_cdr(store: Typestore, msgtype: str, data: bytes | memoryview) -> bytes:
    """``data`` cut to :func:`cdr_length` (what strict readers such as rosbags accept)."""
    return bytes(data[: cdr_length(store, msgtype, data)])


def deserialize_cdr(store: Typestore, msgtype: str, data: bytes | memoryview) -> object:
    """Deserialize like ``store.deserialize_cdr`` but ignoring trailing bytes."""
    msgdef = store.get_msgdef(msgtype)
    func = msgdef.deserialize_cdr_le if data[1] else msgdef.deserialize_cdr_be
    return func(bytes(data[4:]), 0, msgdef.cls, store)[0]
