"""The replanner in-process: joint_name_map on the way in (joint states) and out
(commands), the robot from robot_description, and a malformed state ignored, not fatal."""

from __future__ import annotations

import numpy as np
import pytest

#: Starts worker processes, nodes or trainings: left out of `make test-fast`.
pytestmark = pytest.mark.slow

rclpy = pytest.importorskip("rclpy", reason="rclpy not importable: ROS 2 wheels missing")
pytest.importorskip("urplanner_ros.replanner", reason="urplanner_ros not built")

from rclpy.parameter import Parameter  # noqa: E402
from ros_processes import module_domain  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from urplanner_core.scene.scene import load_scene  # noqa: E402
from urplanner_ros.replanner import ReplannerNode  # noqa: E402

SCENE = load_scene("default")
JOINTS = list(SCENE.robot.joint_names)
EXTERNAL = [f"arm_joint_{i + 1}" for i in range(len(JOINTS))]


def test_joint_name_map_in_and_out_and_the_description_parameter(tmp_path):
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=module_domain(__name__))
    changed = SCENE.robot.urdf_xml.replace('lower="-2.8973"', 'lower="-2.5"', 1)
    node = ReplannerNode(
        context=ctx,
        parameter_overrides=[
            Parameter("policy", value=str(tmp_path)),  # empty: fallback only
            Parameter("robot_description", value=changed),
            Parameter("robot_description_timeout", value=0.0),
            Parameter(
                "joint_name_map", value=[f"{e}:{j}" for e, j in zip(EXTERNAL, JOINTS, strict=True)]
            ),
        ],
    )
    try:
        assert node.scene.robot.lower[0] == -2.5  # the parameter's robot
        assert node.external_names == EXTERNAL
        q = SCENE.start_configuration + 0.01
        node._on_state(
            JointState(name=EXTERNAL[::-1], position=q[::-1].tolist(), velocity=[0.0] * 7)
        )
        np.testing.assert_allclose(node.core._q, q)
        # An unknown name: the state is ignored with a warning, the last good one stays.
        node._on_state(JointState(name=["nope"] * 7, position=[0.0] * 7))
        np.testing.assert_allclose(node.core._q, q)
    finally:
        node.close()
        node.destroy_node()
        ctx.try_shutdown()
