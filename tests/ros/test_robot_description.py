"""planner_server's robot from robot_description: the latched topic wins over the
parameter; the same URDF as the scene's robot keeps its policies, one with changed limits
plans with the fallback only and says why (log, diagnostics)."""

from __future__ import annotations

import pytest

#: Starts worker processes, nodes or trainings: left out of `make test-fast`.
pytestmark = pytest.mark.slow

rclpy = pytest.importorskip("rclpy", reason="rclpy not importable: ROS 2 wheels missing")
pytest.importorskip("urplanner_ros.description", reason="urplanner_ros not built")

from rclpy.parameter import Parameter  # noqa: E402
from ros_processes import module_domain  # noqa: E402
from std_msgs.msg import String  # noqa: E402

from urplanner_core.planning.pipeline import PlanningRequest  # noqa: E402
from urplanner_core.robot.model import models_dir, robot_from_description  # noqa: E402
from urplanner_core.scene.scene import load_scene  # noqa: E402
from urplanner_ros import description  # noqa: E402
from urplanner_ros.planner_server import PlannerServer  # noqa: E402

SCENE = load_scene("default")
URDF = SCENE.robot.urdf_xml
ORIGINAL = 'lower="-2.8973" upper="2.8973" velocity="2.175"'
CHANGED = URDF.replace(ORIGINAL, 'lower="-2.5" upper="2.8973" velocity="2.175"', 1)


@pytest.fixture
def ctx():
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=module_domain(__name__))
    yield context
    context.try_shutdown()


def _server(ctx, namespace: str, topic_text: str | None, parameter_text: str = ""):
    """A planner in ``namespace`` with a latched robot_description publisher if asked."""
    publisher_node = rclpy.create_node("description", namespace=namespace, context=ctx)
    if topic_text is not None:
        pub = publisher_node.create_publisher(String, description.TOPIC, description.QOS)
        pub.publish(String(data=topic_text))
    overrides = [
        Parameter("policy", value=str(models_dir() / "policies")),
        Parameter("robot_description", value=parameter_text),
        Parameter("robot_description_timeout", value=30.0),
        Parameter("workers", value=1),
    ]
    try:
        return PlannerServer(context=ctx, namespace=namespace, parameter_overrides=overrides)
    finally:
        publisher_node.destroy_node()


def test_changed_limits_on_the_topic_disable_learned_planning_with_a_message(ctx):
    assert CHANGED != URDF
    server = _server(ctx, "changed", CHANGED, parameter_text=URDF)
    try:
        assert server.robot_source == "robot_description topic"  # the topic won
        assert server.scene.robot.lower[0] == -2.5
        assert server.default_policy is None
        note = server.description_note
        assert "learned planning disabled" in note and "panda_joint1 limits [-2.5" in note
        assert server._policy_note() == note  # what /diagnostics reports
        goal = SCENE.goal_in_base(SCENE.target_region.center, SCENE.target_region.rotation)
        # The workers plan with the topic's robot (its scene hash, its joint limit).
        assert server.planner.info.content_hash == server.scene.content_hash
        assert server.planner.info.content_hash != SCENE.content_hash
        answer = server.planner.plan(PlanningRequest(goal, SCENE.start_configuration))
        assert answer.success and answer.used_fallback, answer.message
        assert answer.trajectory.positions[:, 0].min() >= -2.5
    finally:
        server.destroy_node()


def test_the_same_urdf_on_the_topic_keeps_the_policies_over_a_changed_parameter(ctx):
    server = _server(ctx, "same", URDF, parameter_text=CHANGED)
    try:
        assert server.robot_source == "robot_description topic"
        assert server.scene.content_hash == SCENE.content_hash
        assert server.default_policy is not None and not server.description_note
    finally:
        server.destroy_node()


def test_without_a_topic_the_parameter_is_used(ctx):
    overrides = [
        Parameter("policy", value=str(models_dir() / "policies")),
        Parameter("robot_description", value=CHANGED),
        Parameter("robot_description_timeout", value=0.5),
        Parameter("workers", value=1),
    ]
    server = PlannerServer(context=ctx, namespace="param", parameter_overrides=overrides)
    try:
        assert server.robot_source == "robot_description parameter"
        assert server.scene.robot.lower[0] == -2.5 and server.description_note
    finally:
        server.destroy_node()


def test_robot_differences_name_what_differs():
    changed = robot_from_description(SCENE.robot, CHANGED)
    assert description.robot_differences(SCENE.robot, SCENE.robot) == []
    assert description.robot_differences(SCENE.robot, changed) == [
        "panda_joint1 limits [-2.5, 2.897] instead of [-2.897, 2.897] rad"
    ]
