"""The urplanner_msgs_py interfaces: CDR round-trip and one in-process service call.

Needs the colcon workspace sourced (``make test`` does it); skips otherwise.
"""

import pytest

rclpy = pytest.importorskip("rclpy", reason="rclpy not importable: ROS 2 wheels missing")
msgs = pytest.importorskip(
    "urplanner_msgs_py.srv",
    reason="urplanner_msgs_py not importable: source ros2_ws/install/setup.bash first",
)

from geometry_msgs.msg import PoseStamped  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from trajectory_msgs.msg import JointTrajectoryPoint  # noqa: E402

from urplanner_msgs_py.msg import TrainingStatus  # noqa: E402

PlanToPose = msgs.PlanToPose

MOVEIT_ERROR_CODES = {
    "SUCCESS": 1,
    "PLANNING_FAILED": -1,
    "TIMED_OUT": -6,
    "START_STATE_IN_COLLISION": -10,
    "GOAL_IN_COLLISION": -12,
    "INVALID_GOAL_CONSTRAINTS": -16,
    "INVALID_ROBOT_STATE": -17,
    "FRAME_TRANSFORM_FAILURE": -21,
    "START_STATE_INVALID": -26,
    "NO_IK_SOLUTION": -31,
}


def make_request() -> PlanToPose.Request:
    goal = PoseStamped()
    goal.header.frame_id = "panda_link0"
    goal.pose.position.x = 0.4
    goal.pose.position.y = -0.1
    goal.pose.position.z = 0.5
    goal.pose.orientation.x = 1.0
    goal.pose.orientation.w = 0.0
    start = JointState(name=[f"panda_joint{i}" for i in range(1, 8)])
    start.position = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]
    return PlanToPose.Request(
        goal=goal,
        start_state=start,
        policy="td3",
        max_velocity_scaling_factor=0.5,
        max_acceleration_scaling_factor=0.25,
        position_tolerance=0.005,
        orientation_tolerance=0.02,
        timeout=2.0,
    )


def test_request_cdr_round_trip():
    request = make_request()
    data = serialize_message(request)
    assert isinstance(data, bytes) and len(data) > 0

    back = deserialize_message(data, PlanToPose.Request)

    assert back == request
    assert back.goal.header.frame_id == "panda_link0"
    assert (back.goal.pose.position.x, back.goal.pose.position.z) == (0.4, 0.5)
    assert list(back.start_state.name) == [f"panda_joint{i}" for i in range(1, 8)]
    assert list(back.start_state.position) == pytest.approx(request.start_state.position)
    assert back.policy == "td3"
    assert back.max_velocity_scaling_factor == 0.5
    assert back.timeout == 2.0


def test_response_error_code_constants_follow_moveit():
    for name, value in MOVEIT_ERROR_CODES.items():
        assert getattr(PlanToPose.Response, name) == value
    response = PlanToPose.Response(error_code=PlanToPose.Response.NO_IK_SOLUTION)
    back = deserialize_message(serialize_message(response), PlanToPose.Response)
    assert back.error_code == -31
    assert back.used_fallback is False


def test_training_status_round_trip():
    status = TrainingStatus(run_id="r1", algorithm="td3", episode=3, total_episodes=10)
    status.rolling_success_rate = 0.75
    back = deserialize_message(serialize_message(status), TrainingStatus)
    assert back == status


@pytest.fixture
def context():
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    yield ctx
    ctx.try_shutdown()


def test_service_call_in_process(context):
    """An echo server and a client in one node; one real call through the middleware."""
    node = rclpy.create_node("test_plan_to_pose", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)

    def echo(request: PlanToPose.Request, response: PlanToPose.Response) -> PlanToPose.Response:
        response.error_code = PlanToPose.Response.SUCCESS
        response.message = f"frame {request.goal.header.frame_id}"
        response.policy_used = request.policy
        response.position_error = request.goal.pose.position.x
        response.trajectory.joint_names = list(request.start_state.name)
        response.trajectory.points = [
            JointTrajectoryPoint(positions=list(request.start_state.position))
        ]
        return response

    try:
        node.create_service(PlanToPose, "plan_to_pose", echo)
        client = node.create_client(PlanToPose, "plan_to_pose")
        assert client.wait_for_service(timeout_sec=10.0), "service never appeared"

        future = client.call_async(make_request())
        executor.spin_until_future_complete(future, timeout_sec=10.0)

        assert future.done(), "no response within 10 s"
        response = future.result()
        assert response.error_code == PlanToPose.Response.SUCCESS
        assert response.message == "frame panda_link0"
        assert response.policy_used == "td3"
        assert response.position_error == 0.4
        assert len(response.trajectory.joint_names) == 7
        assert response.trajectory.points[0].positions[3] == pytest.approx(-2.356)
    finally:
        executor.shutdown()
        node.destroy_node()
