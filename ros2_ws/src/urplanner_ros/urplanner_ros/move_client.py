"""``urplanner_move``: one PlanToPose call or MoveToPose goal from the command line.

What ``ros2 service call`` / ``ros2 action send_goal --feedback`` do on a full install, for
this set-up without the ``ros2`` tool: ``urplanner_move X Y Z [QX QY QZ QW]`` sends a goal
(tool pose in ``--frame``, default the robot base; the quaternion defaults to the scene's
target orientation) to ``--action`` (``urplanner/move_to_pose``), prints each feedback
phase change and the result; ``--cancel-after S`` cancels it S s after it was accepted;
``--plan-only`` calls the ``--service`` (``urplanner/plan``) instead and prints the answer.
Exit status 0 when the goal succeeded (or the plan was found).
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
import rclpy
from geometry_msgs.msg import PoseStamped
from rclpy.action import ActionClient
from rclpy.node import Node

from urplanner_core.planning import errors
from urplanner_core.scene.scene import load_scene
from urplanner_msgs_py.action import MoveToPose
from urplanner_msgs_py.srv import PlanToPose
from urplanner_ros import conversions
from urplanner_ros.move_action import OUTCOME_NAMES
from urplanner_ros.qos import SERVICE_QOS


def build_parser() -> argparse.ArgumentParser:
    """Command-line options."""
    parser = argparse.ArgumentParser(prog="urplanner_move", description=__doc__.split("\n")[0])
    parser.add_argument("pose", type=float, nargs="+", help="X Y Z [QX QY QZ QW]")
    parser.add_argument("--frame", default="", help="goal frame (default: the robot base)")
    parser.add_argument("--scene", default="default", help="scene (default orientation)")
    parser.add_argument("--action", default="urplanner/move_to_pose")
    parser.add_argument("--service", default="urplanner/plan")
    parser.add_argument("--plan-only", action="store_true", help="call the service only")
    parser.add_argument("--cancel-after", type=float, help="cancel S s after acceptance")
    parser.add_argument("--timeout", type=float, default=60.0, help="seconds to wait")
    return parser


def goal_message(args: argparse.Namespace) -> PoseStamped:
    """The goal pose of the arguments; ``ValueError`` for a wrong count."""
    if len(args.pose) not in (3, 7):
        raise ValueError(f"need X Y Z or X Y Z QX QY QZ QW, got {len(args.pose)} numbers")
    scene = load_scene(args.scene)
    pose = np.eye(4)
    pose[:3, :3] = scene.goal_in_base(scene.target_region.center, scene.target_region.rotation)[
        :3, :3
    ]
    pose[:3, 3] = args.pose[:3]
    msg = PoseStamped()
    msg.header.frame_id = args.frame
    msg.pose = conversions.matrix_to_pose(pose)
    if len(args.pose) == 7:
        o = msg.pose.orientation
        o.x, o.y, o.z, o.w = args.pose[3:]
    return msg


def _wait(node: Node, future: object, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while not future.done() and time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.05)
    return future.done()


def plan_only(node: Node, args: argparse.Namespace, goal: PoseStamped) -> int:
    client = node.create_client(PlanToPose, args.service, qos_profile=SERVICE_QOS)
    if not client.wait_for_service(timeout_sec=args.timeout):
        print(f"service {args.service} did not appear", file=sys.stderr)
        return 1
    future = client.call_async(PlanToPose.Request(goal=goal))
    if not _wait(node, future, args.timeout):
        print("no answer", file=sys.stderr)
        return 1
    r = future.result()
    print(
        f"{errors.name(r.error_code)}: {len(r.trajectory.points)} points, planning "
        f"{r.planning_time * 1e3:.0f} ms, policy {r.policy_used or '-'}"
        f"{' (fallback)' if r.used_fallback else ''}, position error "
        f"{r.position_error * 1e3:.2f} mm, frame {r.trajectory.header.frame_id or '-'}"
        + (f" ({r.message})" if r.message else "")
    )
    return 0 if r.error_code == errors.SUCCESS else 1


def move(node: Node, args: argparse.Namespace, goal: PoseStamped) -> int:
    client = ActionClient(node, MoveToPose, args.action)
    if not client.wait_for_server(timeout_sec=args.timeout):
        print(f"action {args.action} did not appear", file=sys.stderr)
        return 1
    phase = [""]

    def on_feedback(msg: object) -> None:
        fb = msg.feedback
        if fb.phase != phase[0]:
            phase[0] = fb.phase
            print(
                f"feedback: {fb.phase}, {fb.time_left:.2f} s left, tool "
                f"{fb.position_distance * 1e3:.1f} mm from the goal"
            )

    sent = client.send_goal_async(MoveToPose.Goal(goal=goal), feedback_callback=on_feedback)
    if not _wait(node, sent, args.timeout) or not sent.result().accepted:
        print("goal not accepted", file=sys.stderr)
        return 1
    handle = sent.result()
    result = handle.get_result_async()
    if args.cancel_after is not None:
        _wait(node, result, args.cancel_after)
        if not result.done():
            _wait(node, handle.cancel_goal_async(), args.timeout)
    if not _wait(node, result, args.timeout):
        print("no result", file=sys.stderr)
        return 1
    r = result.result().result
    print(
        f"result: {OUTCOME_NAMES.get(r.outcome, r.outcome)} (planning "
        f"{errors.name(r.error_code)}), final error {r.final_position_error * 1e3:.2f} mm "
        f"(planned {r.position_error * 1e3:.2f} mm), executed {r.execution_time:.2f} s"
        + (f": {r.message}" if r.message else "")
    )
    return 0 if r.outcome == MoveToPose.Result.SUCCEEDED else 1


def main(argv: list[str] | None = None) -> None:
    """Entry point of ``urplanner_move``."""
    argv = sys.argv[1:] if argv is None else argv
    ros = argv.index("--ros-args") if "--ros-args" in argv else len(argv)
    args = build_parser().parse_args(argv[:ros])
    try:
        goal = goal_message(args)
    except ValueError as exc:
        build_parser().error(str(exc))
    rclpy.init(args=["urplanner_move", *argv[ros:]])
    node = rclpy.create_node("urplanner_move")
    try:
        status = plan_only(node, args, goal) if args.plan_only else move(node, args, goal)
    except KeyboardInterrupt:
        status = 130
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    sys.exit(status)


if __name__ == "__main__":
    main()
