"""planner_server's live scene updates: ~/update_scene adds a box across the path it last
answered, the next answer avoids it (exact check), no sub-policy applies so the fallback
answers and a tiny background training adds one to the library, which the next request
retrieves without a restart; refused updates change nothing.

The node runs in-process on its PooledExecutor; its policy is untrained, so the learned
rollouts fail and the fallback produces the trajectories (the test does not depend on a
trained policy, only on who answered and on the exact check).
"""

from __future__ import annotations

import math
import os
import tempfile
import threading
import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy", reason="rclpy not importable: ROS 2 wheels missing")
pytest.importorskip("urplanner_msgs_py.srv", reason="source ros2_ws/install/setup.bash first")
pytest.importorskip("urplanner_ros.scene_updates", reason="urplanner_ros not built")

from geometry_msgs.msg import Pose, PoseStamped  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from shape_msgs.msg import SolidPrimitive  # noqa: E402

from urplanner_core.agents.agent import ActorCriticAgent  # noqa: E402
from urplanner_core.agents.config import algorithm_config  # noqa: E402
from urplanner_core.agents.policy import save_policy  # noqa: E402
from urplanner_core.env.reach_env import EnvConfig, ReachEnv  # noqa: E402
from urplanner_core.scene.scene import load_scene  # noqa: E402
from urplanner_core.verify import check_path  # noqa: E402
from urplanner_msgs_py.msg import ObstacleUpdate  # noqa: E402
from urplanner_msgs_py.srv import PlanToPose, UpdateScene  # noqa: E402
from urplanner_ros.conversions import matrix_to_pose  # noqa: E402
from urplanner_ros.executors import PooledExecutor  # noqa: E402
from urplanner_ros.planner_server import SERVICE_QOS, PlannerServer  # noqa: E402

SCENE = load_scene("default")
BASE = SCENE.robot.base_frame
CALL_TIMEOUT = 60.0
TRAIN_TIMEOUT = 300.0


@pytest.fixture(scope="module")
def ros():
    os.environ["ROS_DOMAIN_ID"] = str(91 + os.getpid() % 5)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env = ReachEnv(SCENE, EnvConfig(), np.random.default_rng(0))
    offset, scale = env.observation_normalization()
    config = algorithm_config("ape2", 1, hidden=(16,))
    agent = ActorCriticAgent(env.obs_dim, env.action_dim, config, 0, offset, scale)
    folder = tempfile.mkdtemp(prefix="urplanner_test_live_")
    save_policy(f"{folder}/untrained.pt", agent, SCENE, EnvConfig(), env.max_joint_step)
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    server = PlannerServer(
        context=ctx,
        parameter_overrides=[
            Parameter("policy", value=folder),
            Parameter("retries", value=0),
            Parameter("library", value=f"{folder}/library"),
            Parameter("auto_train_episodes", value=2),
        ],
    )
    server_exec = PooledExecutor(4, context=ctx)
    server_exec.add_node(server)
    spinner = threading.Thread(target=server_exec.spin, daemon=True)
    spinner.start()
    node = rclpy.create_node("test_scene_updates_client", context=ctx)
    client_exec = SingleThreadedExecutor(context=ctx)
    client_exec.add_node(node)
    plan = node.create_client(PlanToPose, "/urplanner/plan", qos_profile=SERVICE_QOS)
    update = node.create_client(UpdateScene, "/urplanner/update_scene")
    assert plan.wait_for_service(timeout_sec=10.0) and update.wait_for_service(timeout_sec=10.0)
    yield {"server": server, "exec": client_exec, "plan": plan, "update": update}
    server.live.trainer.join(TRAIN_TIMEOUT)
    client_exec.shutdown()
    server_exec.shutdown()
    node.destroy_node()
    server.destroy_node()
    ctx.try_shutdown()
    spinner.join(timeout=5.0)


def _call(ros, client, request):
    future = client.call_async(request)
    deadline = time.monotonic() + CALL_TIMEOUT
    while not future.done() and time.monotonic() < deadline:
        ros["exec"].spin_once(timeout_sec=0.05)
    assert future.done(), "request not answered"
    return future.result()


def _plan(ros) -> PlanToPose.Response:
    region = SCENE.target_region
    goal = PoseStamped(pose=matrix_to_pose(SCENE.goal_in_base(region.center, region.rotation)))
    goal.header.frame_id = BASE
    start = JointState(
        name=list(SCENE.robot.joint_names),
        position=[float(v) for v in SCENE.start_configuration],
    )
    return _call(ros, ros["plan"], PlanToPose.Request(goal=goal, start_state=start, timeout=30.0))


def _box(name, center, size, operation=ObstacleUpdate.ADD):
    msg = ObstacleUpdate(id=name, operation=operation)
    msg.primitive = SolidPrimitive(type=SolidPrimitive.BOX, dimensions=[float(s) for s in size])
    msg.pose = Pose()
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(c) for c in center)
    msg.pose.orientation.w = 1.0
    return msg


def _update(ros, *updates):
    request = UpdateScene.Request(updates=list(updates))
    request.header.frame_id = BASE
    return _call(ros, ros["update"], request)


def _positions(response):
    return np.array([p.positions for p in response.trajectory.points])


def test_box_across_the_path_then_a_trained_sub_policy(ros):
    server = ros["server"]
    first = _plan(ros)
    assert first.error_code == PlanToPose.Response.SUCCESS, first.message
    old_path = _positions(first)
    # A box around the TCP halfway along the answered trajectory: the old path hits it.
    tcp = SCENE.robot.tcp_pose(old_path[len(old_path) // 2])[:3, 3]
    answer = _update(ros, _box("crate", tcp, (0.08, 0.08, 0.08)))
    assert answer.success, answer.message
    assert answer.scene_version == 1 and answer.obstacle_count == SCENE.obstacles.count + 1
    updated = server.live.scene
    assert "crate" in updated.obstacles.names
    assert check_path(updated, old_path).min_distance <= 0.0

    second = _plan(ros)
    assert second.error_code == PlanToPose.Response.SUCCESS, second.message
    assert check_path(updated, _positions(second)).min_distance > 0.0  # avoids the crate
    assert second.used_fallback and second.policy_used == "rrtconnect"
    assert (
        "no sub-policy applies" in second.message and "answered by the fallback" in second.message
    )
    assert "training sub-policy 'auto_" in second.message

    trainer = server.live.trainer
    assert trainer.join(TRAIN_TIMEOUT), "background training did not finish"
    assert trainer.last_error is None, trainer.last_error
    (entry,) = server.live.library.entries
    assert entry.name.startswith("auto_") and "crate" in entry.scene.obstacles.names
    assert (server.live.library.root / "library.yaml").exists()

    third = _plan(ros)  # same server, no restart
    assert third.error_code == PlanToPose.Response.SUCCESS, third.message
    assert f"sub-policy '{entry.name}' retrieved" in third.message
    assert check_path(updated, _positions(third)).min_distance > 0.0
    assert math.isfinite(third.min_clearance) and third.min_clearance > 0.0


@pytest.mark.parametrize(
    ("update", "match"),
    [
        (_box("nan_box", (0.3, 0.5, float("nan")), (0.1, 0.1, 0.1)), "NaN"),
        (_box("flat", (0.3, 0.5, 0.3), (0.1, 0.0, 0.1)), "must be > 0"),
        (_box("ghost", (0, 0, 0), (0.1, 0.1, 0.1), ObstacleUpdate.REMOVE), "no obstacle"),
    ],
)
def test_refused_updates_change_nothing(ros, update, match):
    server = ros["server"]
    version, scene = server.live.version, server.live.scene
    answer = _update(ros, _box("fine", (0.3, 0.5, 0.3), (0.1, 0.1, 0.1)), update)
    assert not answer.success and match in answer.message, answer.message
    assert "scene unchanged" in answer.message
    assert answer.scene_version == version and server.live.scene is scene
