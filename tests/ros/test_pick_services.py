"""The pick-and-place services of planner_server in process: ``~/plan_cartesian`` (the
achieved fraction, allowed contacts), PlanToPose's ``goal_joint_state`` and UpdateScene's
ATTACH / DETACH, on the bookshelf scene."""

from __future__ import annotations

import os
import threading
import time

import numpy as np
import pytest
from ros_processes import module_domain

rclpy = pytest.importorskip("rclpy", reason="rclpy not importable: ROS 2 wheels missing")
pytest.importorskip("urplanner_msgs_py.srv", reason="source ros2_ws/install/setup.bash first")

from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from urplanner_core.execution.pick_cycle import load_pick_task  # noqa: E402
from urplanner_core.planning import errors  # noqa: E402
from urplanner_core.scene.scene import load_scene  # noqa: E402
from urplanner_msgs_py.msg import ObstacleUpdate  # noqa: E402
from urplanner_msgs_py.srv import PlanCartesian, PlanToPose, UpdateScene  # noqa: E402
from urplanner_ros.conversions import matrix_to_pose  # noqa: E402
from urplanner_ros.executors import PooledExecutor  # noqa: E402
from urplanner_ros.planner_server import SERVICE_QOS, PlannerServer  # noqa: E402

SCENE_PATH = "models/scenes/bookshelf_small_0001.yaml"
SCENE = load_scene(SCENE_PATH)
TASK = load_pick_task("models/tasks/bookshelf_pick.yaml")
CALL_TIMEOUT = 60.0


@pytest.fixture(scope="module")
def ros():
    os.environ["ROS_DOMAIN_ID"] = str(module_domain(__name__))
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    server = PlannerServer(
        context=ctx,
        parameter_overrides=[Parameter("scene", value=SCENE_PATH), Parameter("workers", value=0)],
    )
    server_exec = PooledExecutor(4, context=ctx)
    for each in server.nodes():
        server_exec.add_node(each)
    spinner = threading.Thread(target=server_exec.spin, daemon=True)
    spinner.start()
    node = rclpy.create_node("test_pick_services_client", context=ctx)
    client_exec = SingleThreadedExecutor(context=ctx)
    client_exec.add_node(node)
    clients = {
        "cartesian": node.create_client(
            PlanCartesian, "/urplanner/plan_cartesian", qos_profile=SERVICE_QOS
        ),
        "plan": node.create_client(PlanToPose, "/urplanner/plan", qos_profile=SERVICE_QOS),
        "update": node.create_client(UpdateScene, "/urplanner/update_scene"),
    }
    for client in clients.values():
        assert client.wait_for_service(timeout_sec=10.0)
    yield {"server": server, "exec": client_exec, **clients}
    client_exec.shutdown()
    server_exec.shutdown()
    node.destroy_node()
    server.destroy_node()
    ctx.try_shutdown()
    spinner.join(timeout=5.0)


def _call(ros, client, request):
    future = ros[client].call_async(request)
    deadline = time.monotonic() + CALL_TIMEOUT
    while not future.done() and time.monotonic() < deadline:
        ros["exec"].spin_once(timeout_sec=0.05)
    assert future.done(), "request not answered"
    return future.result()


def _joints(q: np.ndarray) -> JointState:
    return JointState(name=list(SCENE.robot.joint_names), position=[float(v) for v in q])


def test_a_joint_goal_in_collision_is_goal_in_collision(ros) -> None:
    request = PlanToPose.Request()
    request.goal_joint_state = _joints(TASK.grasp_configuration)  # the hand at the can
    answer = _call(ros, "plan", request)
    assert answer.error_code == errors.GOAL_IN_COLLISION, answer.message
    request.goal_joint_state = JointState(name=["panda_joint1"], position=[0.0])
    answer = _call(ros, "plan", request)
    assert answer.error_code == errors.INVALID_GOAL_CONSTRAINTS
    assert "goal joint state lacks joints" in answer.message


def test_the_approach_needs_its_allowed_contacts_then_attach_and_detach(ros) -> None:
    segments = TASK.segments(SCENE)
    pre = segments[0].q_goal
    grasp = segments[1].waypoints[0]
    request = PlanCartesian.Request()
    request.start_state = _joints(pre)
    request.waypoints = [matrix_to_pose(grasp)]
    request.path_tolerance = 0.003
    request.avoid_collisions = True
    blocked = _call(ros, "cartesian", request)
    assert blocked.error_code == errors.SUCCESS and 0.0 < blocked.fraction < 1.0
    assert "Can3" in blocked.message or "shelf_bottom" in blocked.message
    request.allowed_contacts = ["Can3", "shelf_bottom"]
    done = _call(ros, "cartesian", request)
    assert done.error_code == errors.SUCCESS and done.fraction == 1.0, done.message
    assert sorted(done.allowed_contacts) == ["Can3", "shelf_bottom"]
    assert done.trajectory.points and done.min_clearance > 0.0
    request.allowed_contacts = ["Nope"]
    bad = _call(ros, "cartesian", request)
    assert bad.error_code == errors.INVALID_GOAL_CONSTRAINTS and "'Nope'" in bad.message
    # ATTACH and DETACH: the scene version moves, the can leaves and comes back.
    update = UpdateScene.Request()
    update.updates = [ObstacleUpdate(id="Can3", operation=ObstacleUpdate.ATTACH)]
    attached = _call(ros, "update", update)
    assert attached.success, attached.message
    assert attached.obstacle_count == SCENE.obstacles.count - 1
    assert [o.name for o in ros["server"].live.scene.robot.attached] == ["Can3"]
    update.updates = [ObstacleUpdate(id="Can3", operation=ObstacleUpdate.DETACH)]
    detached = _call(ros, "update", update)
    assert detached.success and detached.obstacle_count == SCENE.obstacles.count
    assert detached.scene_version == attached.scene_version + 1
    update.updates = [ObstacleUpdate(id="Can3", operation=ObstacleUpdate.DETACH)]
    refused = _call(ros, "update", update)
    assert not refused.success and "holds no such object" in refused.message
