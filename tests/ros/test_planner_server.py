"""planner_server in-process: service round trips, every bad request, concurrency, topics.

The node runs on its PooledExecutor in a background thread; the test's client node
spins in the test thread. The node plans with a deliberately untrained policy, so valid
requests succeed through the fallback (the tests do not depend on a trained policy).
"""

from __future__ import annotations

import os
import signal
import tempfile
import threading
import time

import numpy as np
import pytest

#: Starts worker processes, nodes or trainings: left out of `make test-fast`.
pytestmark = pytest.mark.slow

rclpy = pytest.importorskip("rclpy", reason="rclpy not importable: ROS 2 wheels missing")
pytest.importorskip(
    "urplanner_msgs_py.srv",
    reason="urplanner_msgs_py not importable: source ros2_ws/install/setup.bash first",
)
pytest.importorskip("urplanner_ros.planner_server", reason="urplanner_ros not built")

from geometry_msgs.msg import PoseStamped  # noqa: E402
from rclpy.exceptions import InvalidParameterValueException  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.parameter_client import AsyncParameterClient  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from ros_processes import module_domain  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from trajectory_msgs.msg import JointTrajectory  # noqa: E402
from visualization_msgs.msg import MarkerArray  # noqa: E402

from urplanner_core.agents.agent import ActorCriticAgent  # noqa: E402
from urplanner_core.agents.config import algorithm_config  # noqa: E402
from urplanner_core.agents.policy import save_policy  # noqa: E402
from urplanner_core.env.reach_env import EnvConfig, ReachEnv  # noqa: E402
from urplanner_core.planning.config import STAGES  # noqa: E402
from urplanner_core.scene.scene import load_scene  # noqa: E402
from urplanner_core.verify import check_path  # noqa: E402
from urplanner_msgs_py.srv import PlanToPose  # noqa: E402
from urplanner_ros.conversions import from_duration, matrix_to_pose  # noqa: E402
from urplanner_ros.executors import PooledExecutor  # noqa: E402
from urplanner_ros.planner_server import (  # noqa: E402
    PARAMETERS,
    ROBOT_DESCRIPTION_REF,
    SERVICE_QOS,
    PlannerServer,
    scene_with_robot,
)

R = PlanToPose.Response
SCENE = load_scene("default")
JOINTS = list(SCENE.robot.joint_names)
BASE = SCENE.robot.base_frame
CALL_TIMEOUT = 20.0


@pytest.fixture(scope="module")
def ros(tmp_path_factory):
    """Context, the server on a background executor, and a client node."""
    os.environ["ROS_DOMAIN_ID"] = str(module_domain(__name__))
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env = ReachEnv(SCENE, EnvConfig(), np.random.default_rng(0))
    offset, scale = env.observation_normalization()
    agent = ActorCriticAgent(
        env.obs_dim, env.action_dim, algorithm_config("ape2", 1, hidden=(16,)), 0, offset, scale
    )
    folder = str(tmp_path_factory.mktemp("policies"))
    save_policy(f"{folder}/untrained.pt", agent, SCENE, EnvConfig(), env.max_joint_step)

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    server = PlannerServer(
        context=ctx,
        parameter_overrides=[
            Parameter("policy", value=folder),
            Parameter("retries", value=1),
            Parameter("static_transforms", value=["table_corner 0.5 0.5 0 0 0 0 1"]),
        ],
    )
    server_exec = PooledExecutor(4, context=ctx)
    for each in server.nodes():
        server_exec.add_node(each)
    spinner = threading.Thread(target=server_exec.spin, daemon=True)
    spinner.start()
    client_node = rclpy.create_node("test_planner_client", context=ctx)
    client_exec = SingleThreadedExecutor(context=ctx)
    client_exec.add_node(client_node)
    client = client_node.create_client(PlanToPose, "/urplanner/plan", qos_profile=SERVICE_QOS)
    assert client.wait_for_service(timeout_sec=10.0), "/urplanner/plan never appeared"
    parameters = AsyncParameterClient(client_node, "/urplanner")
    assert parameters.wait_for_services(timeout_sec=10.0), "parameter services never appeared"
    yield {
        "ctx": ctx,
        "node": client_node,
        "exec": client_exec,
        "client": client,
        "parameters": parameters,
        "server": server,
    }
    client_exec.shutdown()
    server_exec.shutdown()
    client_node.destroy_node()
    server.destroy_node()
    ctx.try_shutdown()
    spinner.join(timeout=5.0)


def goal_msg(position=None, quat=(1.0, 0.0, 0.0, 0.0), frame=BASE) -> PoseStamped:
    region = SCENE.target_region
    base_T_goal = SCENE.goal_in_base(region.center, region.rotation)
    msg = PoseStamped()
    msg.header.frame_id = frame
    msg.pose = matrix_to_pose(base_T_goal)
    if position is not None:
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = position
    if quat is not None:
        o = msg.pose.orientation
        o.x, o.y, o.z, o.w = quat
    return msg


def start_msg(q=None, names=None) -> JointState:
    q = SCENE.start_configuration if q is None else q
    return JointState(name=list(names or JOINTS), position=[float(v) for v in q])


def request(**fields) -> PlanToPose.Request:
    fields.setdefault("goal", goal_msg())
    fields.setdefault("start_state", start_msg())
    return PlanToPose.Request(**fields)


def call(ros, *requests: PlanToPose.Request) -> list[PlanToPose.Response]:
    futures = [ros["client"].call_async(r) for r in requests]
    deadline = time.monotonic() + CALL_TIMEOUT
    while not all(f.done() for f in futures) and time.monotonic() < deadline:
        ros["exec"].spin_once(timeout_sec=0.05)
    assert all(f.done() for f in futures), "a request was not answered"
    return [f.result() for f in futures]


def assert_valid_trajectory(response, q_start, vel=0.25):
    assert response.error_code == R.SUCCESS, response.message
    traj = response.trajectory
    assert traj.header.frame_id == BASE
    assert list(traj.joint_names) == JOINTS
    times = np.array([from_duration(p.time_from_start) for p in traj.points])
    assert times[0] == 0.0 and np.all(np.diff(times) > 0)
    q = np.array([p.positions for p in traj.points])
    v = np.array([p.velocities for p in traj.points])
    a = np.array([p.accelerations for p in traj.points])
    np.testing.assert_allclose(q[0], q_start, atol=1e-12)
    np.testing.assert_array_equal(v[-1], 0.0)
    assert np.all(np.abs(v) <= SCENE.robot.velocity_limits * vel + 1e-6)
    assert a.shape == q.shape
    assert np.all(SCENE.robot.within_limits(q))
    exact = check_path(SCENE, q, 0.01)
    assert exact.min_distance > 0.0, f"{exact.link} hits {exact.obstacle}"
    assert response.min_clearance == pytest.approx(exact.min_distance, abs=5e-3)
    tcp = SCENE.robot.tcp_pose(q[-1])[:3, 3]
    region = SCENE.target_region
    assert np.linalg.norm(tcp - SCENE.goal_in_base(region.center, region.rotation)[:3, 3]) < 0.02
    assert response.path_length > 0.0 and response.planning_time > 0.0
    assert response.policy_used


def test_round_trip(ros):
    (response,) = call(ros, request())
    assert_valid_trajectory(response, SCENE.start_configuration)
    assert response.used_fallback  # the untrained policy cannot reach the bin


def test_goal_in_the_scene_frame_and_faster_scaling(ros):
    (response,) = call(
        ros, request(goal=goal_msg(frame=SCENE.frame_id), max_velocity_scaling_factor=0.5)
    )
    assert_valid_trajectory(response, SCENE.start_configuration, vel=0.5)


def _in_collision_start():
    q = SCENE.start_configuration.copy()
    q[1], q[3] = 1.7, -0.3
    return q


def _out_of_limits_start():
    q = SCENE.start_configuration.copy()
    q[0] = 3.5
    return q


BAD_REQUESTS = {
    "nan in pose": (lambda: request(goal=goal_msg(position=(np.nan, 0.0, 0.3))), -16),
    "non-unit quaternion": (lambda: request(goal=goal_msg(quat=(1.0, 1.0, 0.0, 0.0))), -16),
    "zero quaternion": (lambda: request(goal=goal_msg(quat=(0.0, 0.0, 0.0, 0.0))), -16),
    "far out of reach": (lambda: request(goal=goal_msg(position=(3.0, 0.0, 0.5))), -31),
    "inside an obstacle": (lambda: request(goal=goal_msg(position=(0.8, 0.0, 0.1))), -12),
    "wrong frame": (lambda: request(goal=goal_msg(frame="camera_link")), -21),
    "start in collision": (lambda: request(start_state=start_msg(_in_collision_start())), -10),
    "start out of limits": (lambda: request(start_state=start_msg(_out_of_limits_start())), -26),
    "unknown joint name": (
        lambda: request(start_state=start_msg(names=JOINTS[:6] + ["elbow_joint"])),
        -17,
    ),
    "missing joint names": (
        lambda: request(
            start_state=JointState(name=JOINTS[:5], position=[0.0] * 5),
        ),
        -17,
    ),
    "names without positions": (
        lambda: request(start_state=JointState(name=JOINTS, position=[])),
        -17,
    ),
    "velocity scaling 0.0001": (lambda: request(max_velocity_scaling_factor=0.0001), -16),
    "velocity scaling 7": (lambda: request(max_velocity_scaling_factor=7.0), -16),
    "acceleration scaling 7": (lambda: request(max_acceleration_scaling_factor=7.0), -16),
    "unknown policy": (lambda: request(policy="no_such_policy"), -1),
}


@pytest.mark.parametrize("case", list(BAD_REQUESTS))
def test_bad_request(ros, case):
    make, code = BAD_REQUESTS[case]
    (response,) = call(ros, make())
    assert response.error_code == code, f"{case}: {response.error_code} {response.message}"
    assert response.message
    assert len(response.trajectory.points) == 0


def test_still_serving_after_bad_requests(ros):
    bad = [make() for make, _ in BAD_REQUESTS.values()]
    responses = call(ros, *bad, request())
    assert [r.error_code for r in responses[:-1]] == [c for _, c in BAD_REQUESTS.values()]
    assert_valid_trajectory(responses[-1], SCENE.start_configuration)


def test_static_transform_frame(ros):
    # table_corner sits at (0.5, 0.5, 0) in the base frame: shift the goal into it.
    region = SCENE.target_region
    p = SCENE.goal_in_base(region.center, region.rotation)[:3, 3] - [0.5, 0.5, 0.0]
    (response,) = call(ros, request(goal=goal_msg(position=tuple(p), frame="table_corner")))
    assert_valid_trajectory(response, SCENE.start_configuration)


def wait_until(ros, condition, what: str, timeout: float = 300.0) -> None:
    """Spin the client until ``condition()``; ``timeout`` only guards against a hang."""
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, what
        ros["exec"].spin_once(timeout_sec=0.05)


def test_a_worker_killed_mid_request_answers_it_failed_and_is_replaced(ros):
    """SIGKILL of a planner worker while it plans: that request gets a FAILURE answer
    naming the cause, the requests on the other workers succeed, the node keeps serving,
    a replacement worker starts and every request counts in the statistics."""
    server = ros["server"]
    pool = server.planner
    workers = pool.pids()
    assert len(workers) == pool.size >= 1
    total = server.stats.total
    # Stopped workers cannot answer: each request below is certainly mid-flight at its
    # worker when the victim is killed.
    for pid in workers:
        os.kill(pid, signal.SIGSTOP)
    victim = None
    try:
        futures = [ros["client"].call_async(request()) for _ in workers]
        wait_until(ros, lambda: len(pool.busy_pids()) == len(workers), "workers never busy")
        victim = pool.busy_pids()[0]
        os.kill(victim, signal.SIGKILL)
    finally:
        for pid in workers:
            if pid != victim:
                os.kill(pid, signal.SIGCONT)
    wait_until(ros, lambda: all(f.done() for f in futures), "a request was not answered")
    responses = [f.result() for f in futures]
    failed = [r for r in responses if r.error_code != R.SUCCESS]
    assert len(failed) == 1, [r.message for r in responses]
    assert failed[0].error_code == R.FAILURE and not failed[0].trajectory.points
    assert f"planner worker {victim} killed by SIGKILL" in failed[0].message
    for r in responses:
        if r is not failed[0]:
            assert_valid_trajectory(r, SCENE.start_configuration)
    # Still serving (on the workers left, or the replacement), then at full strength.
    (response,) = call(ros, request())
    assert_valid_trajectory(response, SCENE.start_configuration)
    wait_until(
        ros,
        lambda: len(pool.pids()) == pool.size and victim not in pool.pids(),
        "no replacement worker",
    )
    for r in call(ros, *[request() for _ in range(pool.size + 1)]):
        assert_valid_trajectory(r, SCENE.start_configuration)
    assert server.stats.total == total + len(workers) + 1 + pool.size + 1
    assert "killed by SIGKILL" in server.stats.last_error
    status = pool.status()
    assert status.restarts >= 1 and status.running == pool.size
    assert f"planner worker {victim} killed by SIGKILL" in status.last_failure


def test_two_concurrent_requests(ros):
    # Both in flight at once; call() fails unless both are answered (within CALL_TIMEOUT,
    # a hang guard: how long they take is `urplanner bench service`'s).
    responses = call(ros, request(), request(max_acceleration_scaling_factor=0.5))
    for r in responses:
        assert_valid_trajectory(r, SCENE.start_configuration)


def test_empty_start_uses_the_latest_joint_states(ros):
    node = ros["node"]
    q = SCENE.start_configuration + np.array([0.05, 0.0, 0.0, 0.0, 0.0, 0.0, 0.05])
    pub = node.create_publisher(JointState, "/joint_states", 10)
    state = start_msg(q, JOINTS)
    state.name.append("panda_finger_joint1")  # locked in the model: ignored, not unknown
    state.position.append(0.02)
    try:
        deadline = time.monotonic() + 5.0
        while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            ros["exec"].spin_once(timeout_sec=0.05)
        for _ in range(5):
            pub.publish(state)
            ros["exec"].spin_once(timeout_sec=0.05)
        (response,) = call(ros, request(start_state=JointState()))
        assert_valid_trajectory(response, q)
    finally:
        node.destroy_publisher(pub)


def test_plan_and_markers_are_published(ros):
    node = ros["node"]
    latched = QoSProfile(
        depth=1,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
        reliability=ReliabilityPolicy.RELIABLE,
    )
    got: dict[str, object] = {}
    subs = [
        node.create_subscription(
            JointTrajectory,
            "/urplanner/planned_trajectory",
            lambda m: got.setdefault("traj", m),
            10,
        ),
        node.create_subscription(
            MarkerArray, "/urplanner/markers", lambda m: got.__setitem__("markers", m), latched
        ),
    ]
    try:
        deadline = time.monotonic() + 5.0
        while "markers" not in got and time.monotonic() < deadline:
            ros["exec"].spin_once(timeout_sec=0.05)
        assert "markers" in got, "no latched scene markers"
        (response,) = call(ros, request())
        deadline = time.monotonic() + 5.0
        while "traj" not in got and time.monotonic() < deadline:
            ros["exec"].spin_once(timeout_sec=0.05)
        assert got["traj"] == response.trajectory
        # The plan's markers follow (at most one period of the plan publisher later).
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and "tcp_path" not in {
            m.ns for m in got["markers"].markers
        }:
            ros["exec"].spin_once(timeout_sec=0.05)
        namespaces = {m.ns for m in got["markers"].markers}
        assert {"tcp_path", "goal"} <= namespaces
        assert {"obstacles", "target_region"} <= namespaces
        assert sum(m.ns == "obstacles" for m in got["markers"].markers) == SCENE.obstacles.count
    finally:
        for sub in subs:
            node.destroy_subscription(sub)


# -- parameters ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    "override, match",
    [
        (Parameter("default_velocity_scaling", value=7.0), "out of range"),
        (Parameter("retries", value=-1), "out of range"),
        (Parameter("timeout", value=0.0), "timeout must be > 0"),
    ],
)
def test_out_of_range_parameters_are_refused_at_declaration(override, match):
    # Its own context: a node whose constructor raised cannot be destroyed.
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        with pytest.raises(InvalidParameterValueException, match=match):
            PlannerServer(
                context=ctx, namespace="/declaration_test", parameter_overrides=[override]
            )
    finally:
        ctx.try_shutdown()


def test_the_stages_parameter_switches_the_optional_stages():
    """``stages`` is ``PipelineConfig.stages`` (``['none']``: none); an unknown stage stops
    the node at start-up with the names it knows."""
    from urplanner_ros.planner_server import pipeline_stages

    assert pipeline_stages(["none"]) == () and pipeline_stages(["via", ""]) == ("via",)
    assert PARAMETERS["stages"].default == list(STAGES)
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        with pytest.raises(ValueError, match=r"unknown stages \['warp'\]"):
            PlannerServer(
                context=ctx,
                namespace="/stages_test",
                parameter_overrides=[Parameter("stages", value=["warp"])],
            )
    finally:
        ctx.try_shutdown()


def set_parameters(ros, *parameters: Parameter):
    """``ros2 param set`` through the node's parameter service (atomically)."""
    future = ros["parameters"].set_parameters_atomically(list(parameters))
    deadline = time.monotonic() + CALL_TIMEOUT
    while not future.done() and time.monotonic() < deadline:
        ros["exec"].spin_once(timeout_sec=0.05)
    assert future.done(), "no answer from /urplanner/set_parameters_atomically"
    return future.result().result


def test_start_up_parameters_are_refused_at_runtime_with_the_reason(ros):
    for parameter in (
        Parameter("scene", value="scenario1_kuka"),
        Parameter("fallback", value=False),
        Parameter("sample_period", value=0.1),
    ):
        result = set_parameters(ros, parameter)
        assert not result.successful
        assert f"{parameter.name}: read only at start-up" in result.reason
    result = set_parameters(ros, Parameter("default_velocity_scaling", value=5.0))
    assert not result.successful and "out of range" in result.reason
    # Below min_position_tolerance: PipelineConfig's validation says why.
    result = set_parameters(ros, Parameter("default_position_tolerance", value=5e-5))
    assert not result.successful and "min_position_tolerance" in result.reason


def test_request_defaults_set_at_runtime_change_the_answers(ros):
    try:
        result = set_parameters(
            ros,
            Parameter("min_position_tolerance", value=2e-3),
            Parameter("default_position_tolerance", value=5e-3),
        )
        assert result.successful, result.reason
        (response,) = call(ros, request(position_tolerance=1e-3))
        assert response.error_code == R.INVALID_GOAL_CONSTRAINTS
        assert "smallest the planner reaches reliably, 0.002 m" in response.message
        result = set_parameters(ros, Parameter("default_velocity_scaling", value=0.05))
        assert result.successful, result.reason
        (response,) = call(ros, request())
        assert_valid_trajectory(response, SCENE.start_configuration, vel=0.05)
    finally:
        result = set_parameters(
            ros,
            Parameter("min_position_tolerance", value=1e-4),
            Parameter("default_position_tolerance", value=1e-3),
            Parameter("default_velocity_scaling", value=0.25),
        )
        assert result.successful, result.reason
    (response,) = call(ros, request(position_tolerance=1e-3))
    assert_valid_trajectory(response, SCENE.start_configuration)


def test_the_robot_description_scene_names_its_robot_and_writes_no_file(tmp_path, monkeypatch):
    """robot_description: the robot is built from the text (no temporary URDF), the scene
    names it so, and copies of the scene keep it; a spec name is loaded as in a scene file."""
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    scene = scene_with_robot(SCENE, "", SCENE.robot.urdf_xml)
    assert scene.robot.urdf_xml == SCENE.robot.urdf_xml and scene.robot.urdf_path is None
    assert scene.robot_ref == ROBOT_DESCRIPTION_REF == scene.to_dict()["robot"]
    assert scene.with_safety_offset(0.06).robot is scene.robot
    assert list(tmp_path.iterdir()) == []
    by_name = scene_with_robot(SCENE, "panda", "")
    assert by_name.robot_ref == "panda" and by_name.content_hash == SCENE.content_hash


def test_a_burst_of_fifty_clients_at_the_documented_depth_is_queued_not_dropped(ros):
    """Finding 6 of issue 23: the server's endpoints keep 100 requests (SERVICE_QOS), and a
    burst of 50 clients calling with the depth urplanner_move and the README give them
    (SERVICE_QOS) is answered in full. (Clients of rclpy's default depth 10 lost 9 of 50
    answers here, after another test's plan: a service's replies share one topic, and a
    reader of depth 10 can drop its own among the others'.)"""
    server = ros["server"]
    for service in (server.service, server.update_service):
        assert service.qos_profile.depth >= 100
        assert service.qos_profile.reliability == ReliabilityPolicy.RELIABLE
    clients = [
        ros["node"].create_client(PlanToPose, "/urplanner/plan", qos_profile=SERVICE_QOS)
        for _ in range(50)
    ]
    try:
        for client in clients:
            assert client.wait_for_service(timeout_sec=CALL_TIMEOUT)
        # Refused at once (a start outside the limits): the burst, not planning, is tested.
        futures = [
            c.call_async(request(start_state=start_msg(_out_of_limits_start()))) for c in clients
        ]
        deadline = time.monotonic() + 3 * CALL_TIMEOUT
        while not all(f.done() for f in futures) and time.monotonic() < deadline:
            ros["exec"].spin_once(timeout_sec=0.05)
        answered = sum(f.done() for f in futures)
        assert answered == 50, f"{50 - answered} of 50 clients got no answer"
        assert all(f.result().error_code == R.START_STATE_INVALID for f in futures)
    finally:
        for client in clients:
            ros["node"].destroy_client(client)


def test_the_plan_services_live_on_a_node_of_their_own_with_the_planners_names():
    """``~/plan`` and ``~/plan_cartesian`` are served by ``request_node`` (its executor's
    wait set holds them alone) under the names the planner node resolves them to: its
    namespace and its own remapping rules."""
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        server = PlannerServer(
            context=ctx,
            namespace="/names_test",
            cli_args=["--ros-args", "-r", "~/plan_cartesian:=straight_lines"],
            parameter_overrides=[Parameter("workers", value=0)],
        )
        try:
            requests = server.request_node
            assert server.nodes() == (server, requests)
            assert requests.get_fully_qualified_name() == "/names_test/urplanner_requests"
            assert server.service.srv_name == "/names_test/urplanner/plan"
            assert server.cartesian_service.srv_name == "/names_test/straight_lines"
            # The two services alone: no parameter services on the request node.
            assert sorted(s.srv_name for s in requests.services) == [
                "/names_test/straight_lines",
                "/names_test/urplanner/plan",
            ]
            assert not any(s.srv_name.endswith("/plan") for s in server.services)
        finally:
            server.destroy_node()
    finally:
        ctx.try_shutdown()


def _serve_with(monkeypatch, executor: type, name: str):
    """``serve`` of a bare node ``name`` (``threads`` 2) and its request node
    ``<name>_requests``, each executor an ``executor``; the nodes are destroyed after."""
    from urplanner_ros import planner_server

    monkeypatch.setattr(planner_server, "PooledExecutor", executor)
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        node = rclpy.create_node(name, context=ctx)
        node.declare_parameter("threads", 2)
        node.request_node = rclpy.create_node(f"{name}_requests", context=ctx)
        try:
            planner_server.serve(node)
        finally:
            node.request_node.destroy_node()
            node.destroy_node()
    finally:
        ctx.try_shutdown()


def test_serve_ends_with_an_error_raised_on_the_request_executor(monkeypatch):
    """An error of the request node's executor (its own thread in ``serve``) ends ``serve``
    with that error, as one of the node's executor would, and both executors stop."""
    class Failing(PooledExecutor):
        def spin(self) -> None:
            if any(n.get_name() == "serve_test_requests" for n in self.get_nodes()):
                raise RuntimeError("the request executor failed")
            super().spin()

    executors: list[PooledExecutor] = []

    class Recorded(Failing):
        def __init__(self, *args, **kwargs) -> None:
            super().__init__(*args, **kwargs)
            executors.append(self)

    with pytest.raises(RuntimeError, match="the request executor failed"):
        _serve_with(monkeypatch, Recorded, "serve_test")
    assert not [t for t in threading.enumerate() if t.name == "urplanner_requests"]
    assert len(executors) == 2 and all(e._is_shutdown for e in executors)


def test_serve_stopped_before_the_request_executor_spins_ends_with_that_stop(monkeypatch):
    """A signal that lands in ``serve`` before its request thread started (the services
    are discoverable from the node's construction on) ends it with that interrupt, not with
    an error of the clean-up (a stop trial under load exited 1: "cannot join thread before
    it is started")."""
    class Interrupted(PooledExecutor):
        def add_node(self, node) -> bool:
            if node.get_name() == "serve_stop_requests":
                raise KeyboardInterrupt
            return super().add_node(node)

    with pytest.raises(KeyboardInterrupt):
        _serve_with(monkeypatch, Interrupted, "serve_stop")
