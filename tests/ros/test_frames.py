"""Goal frames: configured transforms first, then tf2 (a stand-in buffer here: the pip
wheels have no tf2_ros), else FRAME_TRANSFORM_FAILURE naming the frame."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("rclpy", reason="rclpy not importable: ROS 2 wheels missing")
pytest.importorskip("urplanner_ros.frames", reason="urplanner_ros not built")

from geometry_msgs.msg import PoseStamped, TransformStamped  # noqa: E402

from urplanner_core.planning import errors  # noqa: E402
from urplanner_ros.conversions import ConversionError, matrix_to_pose  # noqa: E402
from urplanner_ros.frames import FrameResolver, transform_to_matrix  # noqa: E402


class FakeBuffer:
    """tf2_ros.Buffer's lookup_transform for one known frame (camera: 1 m up, turned 90°
    about z); any other raises as tf2 does."""

    def __init__(self) -> None:
        self.calls: list[tuple[str, str]] = []

    def lookup_transform(self, target, source, time, timeout=None):
        self.calls.append((target, source))
        if source != "camera":
            raise LookupError(f'"{source}" passed to lookupTransform does not exist')
        out = TransformStamped()
        out.transform.translation.z = 1.0
        out.transform.rotation.z = np.sin(np.pi / 4)
        out.transform.rotation.w = np.cos(np.pi / 4)
        return out


def _goal(frame: str, xyz=(0.1, 0.0, 0.0)) -> PoseStamped:
    pose = np.eye(4)
    pose[:3, 3] = xyz
    msg = PoseStamped()
    msg.header.frame_id = frame
    msg.pose = matrix_to_pose(pose)
    return msg


def test_tf2_resolves_a_camera_frame_and_configured_frames_need_no_lookup():
    table = np.eye(4)
    table[:3, 3] = [0.5, 0.0, 0.0]
    buffer = FakeBuffer()
    resolver = FrameResolver("base", {"table": table}, buffer)
    in_camera = resolver.to_base(_goal("camera"))
    np.testing.assert_allclose(in_camera[:3, 3], [0.0, 0.1, 1.0], atol=1e-12)
    np.testing.assert_allclose(resolver.to_base(_goal("table"))[:3, 3], [0.6, 0.0, 0.0])
    np.testing.assert_allclose(resolver.to_base(_goal(""))[:3, 3], [0.1, 0.0, 0.0])
    assert buffer.calls == [("base", "camera")]
    with pytest.raises(ConversionError, match="goal frame 'gripper'.*tf2") as info:
        resolver.to_base(_goal("gripper"))
    assert info.value.code == errors.FRAME_TRANSFORM_FAILURE


def test_without_tf2_an_unknown_frame_names_the_known_ones():
    resolver = FrameResolver("base", {"table": np.eye(4)}, None)
    with pytest.raises(ConversionError, match=r"known: base, table") as info:
        resolver.to_base(_goal("camera"))
    assert info.value.code == errors.FRAME_TRANSFORM_FAILURE


def test_transform_to_matrix_normalises_the_quaternion():
    msg = TransformStamped().transform
    msg.rotation.w = 2.0
    np.testing.assert_allclose(transform_to_matrix(msg), np.eye(4))
