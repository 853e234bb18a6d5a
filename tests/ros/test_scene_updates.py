"""planner_server's live scene updates: ~/update_scene adds a box across the path it last
answered, the next answer avoids it (exact check), no sub-policy applies so the fallback
answers and a tiny background training adds one to the library, which the next request
retrieves without a restart; refused updates change nothing.

Issue 23 ("holds under load"): 10,000 boxes answer within seconds (summarized) while plans
and parameter calls are answered, 100,000 are refused at once by ``max_obstacles``; a long
update blocks neither plans nor parameters; boxes outside the workspace bound, a box around
the start state, over-long ids are refused with the reason; an empty update is "no change";
the answers and /diagnostics carry the scene version.

The node runs in-process on its PooledExecutor; its policy is untrained, so the learned
rollouts fail and the fallback produces the trajectories (the test does not depend on a
trained policy, only on who answered and on the exact check).
"""

from __future__ import annotations

import math
import os
import threading
import time

import numpy as np
import pytest
from ros_processes import module_domain

#: Starts worker processes, nodes or trainings: left out of `make test-fast`.
pytestmark = pytest.mark.slow

rclpy = pytest.importorskip("rclpy", reason="rclpy not importable: ROS 2 wheels missing")
pytest.importorskip("urplanner_msgs_py.srv", reason="source ros2_ws/install/setup.bash first")
pytest.importorskip("urplanner_ros.scene_updates", reason="urplanner_ros not built")

from geometry_msgs.msg import Pose, PoseStamped  # noqa: E402
from rcl_interfaces.srv import SetParameters  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from shape_msgs.msg import SolidPrimitive  # noqa: E402
from visualization_msgs.msg import MarkerArray  # noqa: E402

from urplanner_core.agents.agent import ActorCriticAgent  # noqa: E402
from urplanner_core.agents.config import algorithm_config  # noqa: E402
from urplanner_core.agents.policy import save_policy  # noqa: E402
from urplanner_core.env.reach_env import EnvConfig, ReachEnv  # noqa: E402
from urplanner_core.planning import errors  # noqa: E402
from urplanner_core.planning import pipeline as pipeline_module  # noqa: E402
from urplanner_core.planning.pipeline import PlanningResponse  # noqa: E402
from urplanner_core.scene.scene import load_scene  # noqa: E402
from urplanner_core.verify import check_path  # noqa: E402
from urplanner_msgs_py.action import MoveToPose  # noqa: E402
from urplanner_msgs_py.msg import ObstacleUpdate  # noqa: E402
from urplanner_msgs_py.srv import PlanToPose, UpdateScene  # noqa: E402
from urplanner_ros import diagnostics, scene_updates  # noqa: E402
from urplanner_ros.conversions import matrix_to_pose  # noqa: E402
from urplanner_ros.executors import PooledExecutor  # noqa: E402
from urplanner_ros.planner_server import SERVICE_QOS, PlannerServer  # noqa: E402

SCENE = load_scene("default")
BASE = SCENE.robot.base_frame
CALL_TIMEOUT = 60.0
TRAIN_TIMEOUT = 300.0
#: The fixture's cap: above 10,000 boxes (which must be applied), below 100,000.
CAP = 12_000


@pytest.fixture(scope="module")
def ros(tmp_path_factory):
    os.environ["ROS_DOMAIN_ID"] = str(module_domain(__name__))
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env = ReachEnv(SCENE, EnvConfig(), np.random.default_rng(0))
    offset, scale = env.observation_normalization()
    config = algorithm_config("ape2", 1, hidden=(16,))
    agent = ActorCriticAgent(env.obs_dim, env.action_dim, config, 0, offset, scale)
    folder = str(tmp_path_factory.mktemp("live"))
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
            # Train at the first query, and add the (untrained) result without the gate.
            Parameter("auto_train_settle", value=0.0),
            Parameter("auto_train_validation_goals", value=0),
            Parameter("max_obstacles", value=CAP),
        ],
    )
    server_exec = PooledExecutor(4, context=ctx)
    for each in server.nodes():
        server_exec.add_node(each)
    spinner = threading.Thread(target=server_exec.spin, daemon=True)
    spinner.start()
    node = rclpy.create_node("test_scene_updates_client", context=ctx)
    client_exec = SingleThreadedExecutor(context=ctx)
    client_exec.add_node(node)
    plan = node.create_client(PlanToPose, "/urplanner/plan", qos_profile=SERVICE_QOS)
    update = node.create_client(UpdateScene, "/urplanner/update_scene")
    assert plan.wait_for_service(timeout_sec=10.0) and update.wait_for_service(timeout_sec=10.0)
    params = node.create_client(SetParameters, "/urplanner/set_parameters")
    assert params.wait_for_service(timeout_sec=10.0)
    markers: list[MarkerArray] = []
    latched = QoSProfile(
        depth=1,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
        reliability=ReliabilityPolicy.RELIABLE,
    )
    node.create_subscription(MarkerArray, "/urplanner/markers", markers.append, latched)
    yield {
        "server": server,
        "exec": client_exec,
        "plan": plan,
        "update": update,
        "params": params,
        "markers": markers,
    }
    server.live.trainer.join(TRAIN_TIMEOUT)
    client_exec.shutdown()
    server_exec.shutdown()
    node.destroy_node()
    server.destroy_node()
    ctx.try_shutdown()
    spinner.join(timeout=5.0)


def _call(ros, client, request):
    return _wait(ros, client.call_async(request))


def _wait(ros, *futures, timeout: float = CALL_TIMEOUT):
    """Spin the client until every future is answered (within ``timeout``); their results."""
    deadline = time.monotonic() + timeout
    while not all(f.done() for f in futures) and time.monotonic() < deadline:
        ros["exec"].spin_once(timeout_sec=0.05)
    assert all(f.done() for f in futures), "request not answered"
    results = [f.result() for f in futures]
    return results[0] if len(results) == 1 else results


def _plan_request() -> PlanToPose.Request:
    region = SCENE.target_region
    goal = PoseStamped(pose=matrix_to_pose(SCENE.goal_in_base(region.center, region.rotation)))
    goal.header.frame_id = BASE
    start = JointState(
        name=list(SCENE.robot.joint_names),
        position=[float(v) for v in SCENE.start_configuration],
    )
    return PlanToPose.Request(goal=goal, start_state=start, timeout=30.0)


def _plan(ros) -> PlanToPose.Response:
    return _call(ros, ros["plan"], _plan_request())


def _set_timeout_request(ros) -> SetParameters.Request:
    """Set the runtime parameter ``timeout`` to the value it has (the callback runs all the
    same: ``LivePlanner.set_request_defaults``)."""
    value = ros["server"].get_parameter("timeout").value
    return SetParameters.Request(parameters=[Parameter("timeout", value=value).to_parameter_msg()])


def _box(name, center, size, operation=ObstacleUpdate.ADD):
    msg = ObstacleUpdate(id=name, operation=operation)
    msg.primitive = SolidPrimitive(type=SolidPrimitive.BOX, dimensions=[float(s) for s in size])
    msg.pose = Pose()
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(c) for c in center)
    msg.pose.orientation.w = 1.0
    return msg


def _update_request(updates, allow_start_collision: bool = False) -> UpdateScene.Request:
    request = UpdateScene.Request(
        updates=list(updates), allow_start_collision=allow_start_collision
    )
    request.header.frame_id = BASE
    return request


def _update(ros, *updates, allow_start_collision: bool = False):
    return _call(ros, ros["update"], _update_request(updates, allow_start_collision))


def _far_boxes(n: int, tag: str, operation=ObstacleUpdate.ADD) -> list[ObstacleUpdate]:
    """``n`` 2 cm boxes 1.5-4 m from the base (out of reach, inside the workspace bound)."""
    rng = np.random.default_rng(n)
    angle = rng.uniform(0.0, 2.0 * np.pi, n)
    radius = rng.uniform(1.5, 4.0, n)
    height = rng.uniform(0.0, 2.0, n)
    centres = np.stack([radius * np.cos(angle), radius * np.sin(angle), height], axis=1)
    return [_box(f"{tag}{i}", c, (0.02, 0.02, 0.02), operation) for i, c in enumerate(centres)]


class _Timed:
    """Wraps ``scene_updates.handle``: the CPU time (its thread: the work itself, whatever
    else the machine runs) and the wall time of each call."""

    def __init__(self, monkeypatch) -> None:
        self.cpu: list[float] = []
        self.wall: list[float] = []
        original = scene_updates.handle

        def timed(*args, **kwargs):
            cpu, wall = time.thread_time(), time.perf_counter()
            try:
                return original(*args, **kwargs)
            finally:
                self.cpu.append(time.thread_time() - cpu)
                self.wall.append(time.perf_counter() - wall)

        monkeypatch.setattr(scene_updates, "handle", timed)


def _positions(response):
    return np.array([p.positions for p in response.trajectory.points])


def test_box_across_the_path_then_a_trained_sub_policy(ros):
    server = ros["server"]
    first = _plan(ros)
    assert first.error_code == PlanToPose.Response.SUCCESS, first.message
    assert first.scene_version == 0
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
    assert second.scene_version == 1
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


def _unchanged(ros, answer, version, scene):
    server = ros["server"]
    assert not answer.success and "update refused, scene unchanged: " in answer.message
    assert answer.scene_version == version and server.live.version == version
    assert server.live.scene is scene and answer.obstacle_count == scene.obstacles.count
    assert len(answer.message) < 400


@pytest.mark.parametrize(
    ("update", "match"),
    [
        (
            _box("slab", (0.0, 0.0, -5.0), (1e9, 1e9, 0.1)),
            "update 0 (add 'slab'): size [1000000000.0, 1000000000.0, 0.1] m is outside the "
            "workspace bound (every extent at most 10 m)",
        ),
        (
            _box("huge", (2.0, 0.0, 0.0), (1e300, 0.1, 0.1)),
            "size [1e+300, 0.1, 0.1] m is outside the workspace bound",
        ),
        (
            _box("far", (0.0, 30.0, 0.0), (0.1, 0.1, 0.1)),
            "centre [0.0, 30.0, 0.0] is 30 m from the robot base, outside the workspace bound "
            "(10 m)",
        ),
        (
            _box("x" * 5000, (2.0, 0.0, 0.0), (0.1, 0.1, 0.1)),
            "the obstacle id has 5000 characters, more than the 256 allowed",
        ),
        (
            _box("enclosure", (0.0, 0.0, 0.3), (0.6, 0.6, 0.6)),
            "the start state would be in collision: link segment ",
        ),
    ],
)
def test_scene_sanity_refusals_change_nothing(ros, update, match):
    server = ros["server"]
    version, scene = server.live.version, server.live.scene
    answer = _update(ros, update)
    assert match in answer.message, answer.message
    _unchanged(ros, answer, version, scene)


def test_a_start_collision_allowed_and_an_empty_update(ros):
    server = ros["server"]
    version, scene = server.live.version, server.live.scene
    empty = _update(ros)
    assert empty.success and empty.message == (
        f"no change: scene version {version} ({scene.obstacles.count} obstacles)"
    )
    assert empty.scene_version == version and server.live.scene is scene
    enclosure = _box("enclosure", (0.0, 0.0, 0.3), (0.6, 0.6, 0.6))
    answer = _update(ros, enclosure, allow_start_collision=True)
    assert answer.success and answer.scene_version == version + 1, answer.message
    assert "; the start state is in collision: link segment " in answer.message
    assert "inside obstacle 'enclosure'" in answer.message
    removed = _update(ros, _box("enclosure", (0, 0, 0), (1, 1, 1), ObstacleUpdate.REMOVE))
    assert removed.success and removed.scene_version == version + 2, removed.message
    assert server.live.scene.obstacles.names == scene.obstacles.names


def test_ten_thousand_boxes_answer_while_plans_and_parameters_are_served(ros, monkeypatch):
    server = ros["server"]
    timed = _Timed(monkeypatch)
    version, count = server.live.version, server.live.scene.obstacles.count
    boxes = _far_boxes(10_000, "far")
    update = ros["update"].call_async(_update_request(boxes))
    plan = ros["plan"].call_async(_plan_request())
    params = ros["params"].call_async(_set_timeout_request(ros))
    answer, planned, set_result = _wait(ros, update, plan, params, timeout=180.0)
    assert answer.success, answer.message
    assert answer.message == (
        f"scene version {version + 1}: add 10000 (far0, far1, far2, … 9997 more) "
        f"({count + 10_000} obstacles)"
    )
    assert answer.obstacle_count == count + 10_000 and answer.scene_version == version + 1
    # The work of the update (its thread's CPU time: robust to what else runs here).
    assert timed.cpu[0] < 5.0, f"update took {timed.cpu[0]:.2f} s CPU ({timed.wall[0]:.2f} s)"
    assert planned.error_code == PlanToPose.Response.SUCCESS, planned.message
    assert planned.scene_version in (version, version + 1)
    assert set_result.results[0].successful, set_result.results[0].reason
    removals = _far_boxes(10_000, "far", ObstacleUpdate.REMOVE)
    removed = _call(ros, ros["update"], _update_request(removals))
    assert removed.success and removed.obstacle_count == count, removed.message
    assert "remove 10000 (far0, far1, far2, … 9997 more)" in removed.message


def test_a_long_update_blocks_neither_plans_nor_parameters(ros, monkeypatch):
    """The update's build runs in its own callback group and holds no lock a plan or the
    parameter service needs: with it held half-built, both are answered (in the old scene)."""
    server = ros["server"]
    cls = pipeline_module.PlanningPipeline
    building, release = threading.Event(), threading.Event()
    original = cls.warm_up

    def held_warm_up(self):
        if "held" in self.scene.obstacles.names:
            building.set()
            release.wait(120)
        return original(self)

    monkeypatch.setattr(cls, "warm_up", held_warm_up)
    version = server.live.version
    update = ros["update"].call_async(_update_request([_box("held", (2, 0, 0.5), (0.1,) * 3)]))
    try:
        deadline = time.monotonic() + CALL_TIMEOUT
        while not building.is_set() and time.monotonic() < deadline:
            ros["exec"].spin_once(timeout_sec=0.05)
        assert building.is_set(), "the update did not start building"
        planned = _plan(ros)
        assert planned.error_code == PlanToPose.Response.SUCCESS, planned.message
        assert planned.scene_version == version  # the old scene
        set_result = _call(ros, ros["params"], _set_timeout_request(ros))
        assert set_result.results[0].successful, set_result.results[0].reason
        assert not update.done()
    finally:
        release.set()
    answer = _wait(ros, update)
    assert answer.success and answer.scene_version == version + 1, answer.message
    assert _plan(ros).scene_version == version + 1
    removed = _update(ros, _box("held", (0, 0, 0), (1, 1, 1), ObstacleUpdate.REMOVE))
    assert removed.success, removed.message


def test_a_hundred_thousand_boxes_are_refused_at_once(ros, monkeypatch):
    server = ros["server"]
    timed = _Timed(monkeypatch)
    version, scene = server.live.version, server.live.scene
    # The cap is checked on the operations and ids alone, before any pose is converted.
    boxes = [ObstacleUpdate(id=f"b{i}", operation=ObstacleUpdate.ADD) for i in range(100_000)]
    answer = _call(ros, ros["update"], _update_request(boxes))
    assert answer.message == (
        "update refused, scene unchanged: the update would leave "
        f"{scene.obstacles.count + 100_000} obstacles in the scene, more than the cap "
        f"max_obstacles = {CAP}"
    )
    _unchanged(ros, answer, version, scene)
    assert timed.cpu[0] < 1.0, f"refusal took {timed.cpu[0]:.2f} s CPU"


def test_answers_and_diagnostics_carry_the_scene_version(ros, monkeypatch):
    server = ros["server"]
    planned = PlanningResponse(errors.PLANNING_FAILED, "no path", scene_version=7)
    for response in (PlanToPose.Response(), MoveToPose.Result()):
        server._fill(planned, response)
        assert response.scene_version == 7 and response.message == "no path"
    published = []
    monkeypatch.setattr(
        diagnostics, "publish", lambda node, pub, statuses: published.extend(statuses)
    )
    stats = diagnostics.PlanStats()
    for _ in range(10):
        stats.add(0.1, False, False, "PLANNING_FAILED: no path")
    monkeypatch.setattr(server, "stats", stats)
    server._publish_diagnostics()
    (status,) = published
    values = {kv.key: kv.value for kv in status.values}
    assert values["scene version"] == str(server.live.version)
    assert values["obstacles"] == str(server.live.scene.obstacles.count)
    assert status.level == diagnostics.ERROR
    assert "10 of 10 requests failed in the last 60 s (100 %)" in status.message


def test_the_markers_follow_an_update_after_its_answer(ros):
    """The scene's markers are built and published once the update has been answered."""
    server = ros["server"]
    count = server.live.scene.obstacles.count

    def obstacles(array: MarkerArray) -> int:
        return sum(m.ns == "obstacles" for m in array.markers)

    answer = _update(ros, _box("marked", (2.0, 0.0, 0.5), (0.1, 0.1, 0.1)))
    assert answer.success, answer.message
    deadline = time.monotonic() + CALL_TIMEOUT
    while time.monotonic() < deadline and not any(
        obstacles(m) == count + 1 for m in ros["markers"]
    ):
        ros["exec"].spin_once(timeout_sec=0.05)
    assert any(obstacles(m) == count + 1 for m in ros["markers"]), "no markers of the update"
    removed = _update(ros, _box("marked", (0, 0, 0), (1, 1, 1), ObstacleUpdate.REMOVE))
    assert removed.success, removed.message
