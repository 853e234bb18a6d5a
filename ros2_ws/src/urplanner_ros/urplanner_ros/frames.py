"""Goal frames: the base frame, configured transforms, and tf2 where it is installed.

:class:`FrameResolver` turns a goal (PoseStamped) into ``base_T_goal``: a goal in the base
frame as it is; one in a configured frame (the scene's world frame, the node's
``static_transforms``) through that transform; any other frame through tf2
(``tf2_ros.Buffer`` + ``TransformListener``, the latest transform, waiting up to
``tf_timeout``) when ``tf2_ros`` is importable, as on a full ROS 2 install (the pip wheels
here have no tf2). A frame none of these knows is FRAME_TRANSFORM_FAILURE, naming the
known frames and whether tf2 was asked.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from geometry_msgs.msg import PoseStamped, Transform
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.time import Time

from urplanner_core.planning import errors
from urplanner_ros import conversions
from urplanner_ros.params import Param

#: The parameter of the nodes that accept goals.
TF_TIMEOUT_PARAM = Param(
    0.2,
    "Seconds to wait for a tf2 transform of a goal frame (when tf2_ros is installed).",
    low=0.0,
)


def transform_to_matrix(transform: Transform) -> np.ndarray:
    """``(4, 4)`` of a geometry_msgs/Transform (its quaternion normalised)."""
    t, r = transform.translation, transform.rotation
    norm = float(np.sqrt(r.x**2 + r.y**2 + r.z**2 + r.w**2))
    out = np.eye(4)
    out[:3, :3] = conversions.quat_to_matrix(r.x / norm, r.y / norm, r.z / norm, r.w / norm)
    out[:3, 3] = [t.x, t.y, t.z]
    return out


def tf_buffer(node: Node) -> object | None:
    """A tf2 buffer filled by a listener on ``node``, or ``None`` without tf2_ros."""
    try:
        import tf2_ros
    except ImportError:
        return None
    buffer = tf2_ros.Buffer()
    node._urplanner_tf_listener = tf2_ros.TransformListener(buffer, node)  # keep it alive
    return buffer


class FrameResolver:
    """``base_T_goal`` of goals in any frame the node knows (see the module docs).

    Args:
        base_frame: the planning frame.
        frames: configured frames → ``base_T_frame``.
        buffer: a tf2 buffer (``lookup_transform(target, source, time, timeout)``) or
            ``None``.
        timeout: seconds a tf2 lookup may wait.
    """

    def __init__(
        self,
        base_frame: str,
        frames: Mapping[str, np.ndarray],
        buffer: object | None = None,
        timeout: float = 0.2,
    ) -> None:
        self.base_frame = base_frame
        self.frames = dict(frames)
        self.buffer = buffer
        self.timeout = timeout

    def to_base(self, msg: PoseStamped) -> np.ndarray:
        """``base_T_goal (4, 4)``; ConversionError for a bad pose or an unknown frame."""
        frame = msg.header.frame_id or self.base_frame
        if frame == self.base_frame or frame in self.frames or self.buffer is None:
            return conversions.goal_to_base(msg, self.base_frame, self.frames)
        frame_goal = conversions.pose_to_matrix(msg.pose)
        try:
            stamped = self.buffer.lookup_transform(
                self.base_frame, frame, Time(), timeout=Duration(seconds=self.timeout)
            )
        except Exception as exc:  # tf2's Lookup/Connectivity/Extrapolation exceptions
            known = ", ".join(sorted({self.base_frame, *self.frames}))
            raise conversions.ConversionError(
                errors.FRAME_TRANSFORM_FAILURE,
                f"no transform from goal frame '{frame}' to base frame '{self.base_frame}': "
                f"tf2: {exc} (configured: {known})",
            ) from None
        return transform_to_matrix(stamped.transform) @ frame_goal
