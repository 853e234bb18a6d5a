"""The robot from ``robot_description``: the latched topic (as robot_state_publisher offers
it) or the node's parameter, the topic winning when both exist.

:func:`wait_for_description` listens on the relative ``robot_description`` topic (reliable,
transient local: the last message published before the node started arrives too) for up
to ``robot_description_timeout`` s at start-up. A description that arrives later, or
changes, is logged with a warning: the nodes build their robot once (the planner's
policies, collision model and worker process depend on it); restart them to use it.

:func:`scene_with_robot` builds the robot from URDF text
(:func:`~urplanner_core.robot.model.robot_from_description`) keeping the scene robot's spec
(segments, link radius, TCP, acceleration limits) when the URDF has its joints and frames:
the same URDF then gives the same robot, so the policies trained for it still plan, while a
URDF whose joints, position limits or kinematics differ changes the scene's content hash,
and the pipeline refuses those policies (the fallback still plans);
:func:`robot_differences` says what differs, for the message.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

from urplanner_core.robot.model import RobotModel, RobotModelError
from urplanner_core.scene.scene import (  # noqa: F401  (re-exported)
    ROBOT_DESCRIPTION_REF,
    Scene,
    SceneError,
    scene_with_robot,
)
from urplanner_ros.params import Param

#: The topic robot_state_publisher publishes (relative: a namespace applies).
TOPIC = "robot_description"
#: Its QoS: reliable, transient local, the last message.
QOS = QoSProfile(
    depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
)

#: The parameter every node that builds the robot declares.
TIMEOUT_PARAM = Param(
    1.0,
    "Seconds to wait at start-up for a robot_description message (topic, transient local); "
    "it replaces the robot_description parameter and the scene's robot. 0 = do not listen.",
    low=0.0,
)


def resolve(node: Node, scene: Scene, parameter: str, timeout: float) -> tuple[Scene, str, str]:
    """``scene`` with the robot of the ``robot_description`` topic (waited for up to
    ``timeout`` s), else of the ``parameter`` text, else its own; also the URDF text used
    ("" = none) and where the robot came from ("robot_description topic", "robot_description
    parameter", "scene"). A topic description that does not build a robot (or does not suit
    the scene's start) is logged as an error and skipped; a bad parameter raises, as any
    bad parameter does at start-up."""
    topic = wait_for_description(node, timeout)
    if topic:
        try:
            return scene_with_robot(scene, "", topic), topic, "robot_description topic"
        except (RobotModelError, SceneError) as exc:
            node.get_logger().error(f"robot_description topic not used: {exc}")
    if parameter:
        return scene_with_robot(scene, "", parameter), parameter, "robot_description parameter"
    return scene, "", "scene"


def robot_differences(a: RobotModel, b: RobotModel) -> list[str]:
    """What differs between two robots, as far as a policy cares: joints, position limits,
    kinematics (and velocity limits, which only the timing uses)."""
    if a.joint_names != b.joint_names:
        return [f"joints {', '.join(b.joint_names)} instead of {', '.join(a.joint_names)}"]
    out = []
    for i, name in enumerate(a.joint_names):
        if not np.allclose([a.lower[i], a.upper[i]], [b.lower[i], b.upper[i]], atol=1e-9):
            out.append(
                f"{name} limits [{b.lower[i]:.4g}, {b.upper[i]:.4g}] instead of "
                f"[{a.lower[i]:.4g}, {a.upper[i]:.4g}] rad"
            )
    if not np.allclose(a.chain.parent_T_joint, b.chain.parent_T_joint, atol=1e-9):
        out.append("joint placements (kinematics)")
    if not np.allclose(a.velocity_limits, b.velocity_limits, atol=1e-9):
        out.append("velocity limits (timing only)")
    return out


def wait_for_description(
    node: Node, timeout: float, on_late: Callable[[str], None] | None = None
) -> str:
    """The ``robot_description`` message's text if one arrives within ``timeout`` s, else "".

    Spins ``node`` on a temporary executor (call it before the node is added to its own);
    the subscription stays: a later or changed description goes to ``on_late`` (default: a
    warning that the node must be restarted to use it).
    """
    if timeout <= 0:
        return ""
    got: list[str] = []

    def warn(text: str) -> None:
        node.get_logger().warning(
            f"a new robot_description arrived ({len(text)} characters) after start-up: "
            f"restart {node.get_name()} to use it"
        )

    late = on_late or warn

    def receive(msg: String) -> None:
        if not started:
            got.append(msg.data)
        elif not got or msg.data != got[-1]:
            got.append(msg.data)
            late(msg.data)

    started = False
    node.create_subscription(String, TOPIC, receive, QOS)
    executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    try:
        end = time.monotonic() + timeout
        while not got and time.monotonic() < end:
            executor.spin_once(timeout_sec=min(0.05, max(0.0, end - time.monotonic())))
    finally:
        executor.remove_node(node)
        executor.shutdown()
    started = True
    return got[-1] if got else ""
