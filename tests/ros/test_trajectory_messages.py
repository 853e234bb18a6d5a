"""conversions.trajectory_points and points_msgs: the messages the generated constructors
make, built by slot assignment on Jazzy's message classes, through serialization unchanged."""

from __future__ import annotations

import array

import numpy as np
import pytest

pytest.importorskip("rclpy", reason="rclpy not importable: ROS 2 wheels missing")
pytest.importorskip("urplanner_ros.conversions", reason="urplanner_ros not built")

from builtin_interfaces.msg import Duration  # noqa: E402
from geometry_msgs.msg import Point  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint  # noqa: E402

from urplanner_ros import conversions  # noqa: E402


def _by_constructor(times, q, v, a):
    out = []
    for i, t in enumerate(times):
        total = int(round(t * 1e9))
        point = JointTrajectoryPoint(
            positions=array.array("d", q[i]),
            velocities=array.array("d", v[i]),
            time_from_start=Duration(sec=total // 10**9, nanosec=total % 10**9),
        )
        if a is not None:
            point.accelerations = array.array("d", a[i])
        out.append(point)
    return out


@pytest.mark.parametrize("n, dof, with_acc", [(1, 7, True), (57, 6, True), (12, 7, False)])
def test_points_equal_the_constructors_and_survive_serialization(n, dof, with_acc):
    # Jazzy's generated classes: the points are filled directly, not by their constructor.
    assert conversions.DIRECT_POINTS
    rng = np.random.default_rng(n)
    times = np.sort(rng.uniform(0.0, 4.0, n))
    times[-1] = 3.9999999999  # nanoseconds rounded up into the next second
    q, v, a = (rng.normal(size=(n, dof)) for _ in range(3))
    points = conversions.trajectory_points(times, q, v, a if with_acc else None)
    expected = _by_constructor(times, q, v, a if with_acc else None)
    assert points == expected
    assert points[-1].time_from_start == Duration(sec=4, nanosec=0)
    for point in points:
        assert isinstance(point.positions, array.array) and point.positions.typecode == "d"
        assert len(point.effort) == 0
    msg = JointTrajectory(joint_names=[f"j{k}" for k in range(dof)], points=points)
    again = deserialize_message(serialize_message(msg), JointTrajectory)
    assert again.points == expected
    # Each point owns its arrays: changing one changes no other.
    points[0].positions[0] += 1.0
    assert len(points) == 1 or points[1].positions[0] == expected[1].positions[0]


def test_mismatched_lengths_are_refused():
    with pytest.raises(ValueError, match="3 times, 2 positions"):
        conversions.trajectory_points(np.zeros(3), np.zeros((2, 7)), np.zeros((3, 7)))
    with pytest.raises(ValueError, match="4 accelerations"):
        conversions.trajectory_points(
            np.zeros(3), np.zeros((3, 7)), np.zeros((3, 7)), np.zeros((4, 7))
        )


def test_points_msgs_equal_the_constructors():
    assert conversions.DIRECT_XYZ
    xyz = np.random.default_rng(3).normal(size=(40, 3))
    points = conversions.points_msgs(xyz)
    assert points == [Point(x=x, y=y, z=z) for x, y, z in xyz.tolist()]
    assert all(type(p.x) is float for p in points)
    assert conversions.points_msgs(np.zeros((0, 3))) == []
    line = conversions.plan_markers("base", xyz)[0]
    assert line.points == points
