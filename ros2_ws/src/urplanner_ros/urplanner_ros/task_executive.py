"""``task_executive``: moves the arm to a list of goals with the ``MoveToPose`` action.

For ``goal_count`` goals drawn (with ``seed``) from the scene's target region it publishes
the goal on ``~/goal`` (PoseStamped, base frame; for the record) and sends it to the
planner's ``MoveToPose`` action (``action``, default ``urplanner/move_to_pose``, relative: a
namespace applies), which plans from the arm's measured state, executes and monitors the
trajectory. Each result (planning answer, execution outcome, measured final error) is one
row; then it prints one line per goal and exits (status 0 if every goal was executed,
1 otherwise).
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from pathlib import Path

import rclpy
from geometry_msgs.msg import PoseStamped
from rclpy.action import ActionClient
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from urplanner_core.execution.goals import region_goals
from urplanner_core.planning import errors
from urplanner_core.scene.scene import load_scene
from urplanner_msgs_py.action import MoveToPose
from urplanner_ros import conversions, params, shutdown
from urplanner_ros.move_action import OUTCOME_NAMES
from urplanner_ros.params import Param

PARAMETERS: dict[str, Param] = {
    "scene": Param("default", "Scene name or YAML path (goals come from its target region)."),
    "goal_count": Param(10, "Number of goals.", low=0),
    "seed": Param(0, "Seed of the goal draw.", low=0),
    "action": Param("urplanner/move_to_pose", "MoveToPose action of the planner."),
    "velocity_scaling": Param(
        0.0, "max_velocity_scaling_factor of the goals (0 = default).", low=0.0, high=1.0
    ),
    "acceleration_scaling": Param(
        0.0, "max_acceleration_scaling_factor of the goals (0 = default).", low=0.0, high=1.0
    ),
    "goal_timeout": Param(
        60.0,
        "Seconds to wait for one goal's result (planning and execution).",
        low=0.0,
        low_open=True,
    ),
    "service_timeout": Param(60.0, "Seconds to wait for the action server to appear.", low=0.0),
    "goal_subscribers": Param(
        0,
        "Wait (up to service_timeout) until ~/goal has this many subscribers, e.g. a recorder.",
        low=0,
    ),
    "results_path": Param("", "Write one JSON object per goal (code, fallback, times) here."),
}


class TaskExecutive(Node):
    """Sequential MoveToPose goals (see module docs)."""

    def __init__(self, **kwargs: object) -> None:
        super().__init__("task_executive", **kwargs)
        self.p = params.declare(self, PARAMETERS)
        self.scene = load_scene(self.p["scene"])
        self.frame = self.scene.robot.base_frame
        self.goals = region_goals(self.scene, int(self.p["goal_count"]), int(self.p["seed"]))
        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self.goal_pub = self.create_publisher(PoseStamped, "~/goal", reliable)
        self.client = ActionClient(self, MoveToPose, self.p["action"])
        self._feedback: list[MoveToPose.Feedback] = []

    def _spin_until(self, done: Callable[[], bool], timeout: float) -> bool:
        end = time.monotonic() + timeout
        while not done():
            left = end - time.monotonic()
            if left <= 0:
                return False
            rclpy.spin_once(self, timeout_sec=min(0.05, left))
        return True

    def _move(self, goal: PoseStamped) -> tuple[MoveToPose.Result | None, str]:
        """Send one goal and wait for its result (``None`` and why, if there is none)."""
        self._feedback = []
        request = MoveToPose.Goal(
            goal=goal,
            max_velocity_scaling_factor=float(self.p["velocity_scaling"]),
            max_acceleration_scaling_factor=float(self.p["acceleration_scaling"]),
        )
        timeout = float(self.p["goal_timeout"])
        sent = self.client.send_goal_async(
            request, feedback_callback=lambda m: self._feedback.append(m.feedback)
        )
        if not self._spin_until(sent.done, timeout):
            return None, f"{self.p['action']} did not answer the goal within {timeout:g} s"
        handle = sent.result()
        if not handle.accepted:
            return None, "goal rejected"
        result = handle.get_result_async()
        if not self._spin_until(result.done, timeout):
            handle.cancel_goal_async()
            return None, f"no result within {timeout:g} s (goal canceled)"
        return result.result().result, ""

    def run(self) -> list[dict[str, object]]:
        """Move to every goal; returns one result row per goal."""
        log = self.get_logger()
        if not self.client.wait_for_server(timeout_sec=float(self.p["service_timeout"])):
            raise RuntimeError(f"action {self.p['action']} did not appear")
        wanted = int(self.p["goal_subscribers"])
        if not self._spin_until(
            lambda: self.goal_pub.get_subscription_count() >= wanted,
            float(self.p["service_timeout"]),
        ):
            raise RuntimeError(f"{self.goal_pub.topic_name} has fewer than {wanted} subscribers")
        results = []
        for i, base_T_goal in enumerate(self.goals):
            goal = PoseStamped()
            goal.header.stamp = self.get_clock().now().to_msg()
            goal.header.frame_id = self.frame
            goal.pose = conversions.matrix_to_pose(base_T_goal)
            self.goal_pub.publish(goal)
            result, why = self._move(goal)
            row: dict[str, object] = {
                "goal": i, "code": errors.NAMES[errors.TIMED_OUT], "executed": False,
            }  # fmt: skip
            if result is None:
                log.error(f"goal {i}: {why}")
                results.append(row)
                continue
            outcome = OUTCOME_NAMES.get(result.outcome, str(result.outcome))
            row.update(
                code=errors.NAMES.get(result.error_code, str(result.error_code)),
                outcome=outcome,
                executed=result.outcome == MoveToPose.Result.SUCCEEDED,
                planning_time=result.planning_time,
                path_length=result.path_length,
                min_clearance=result.min_clearance,
                policy=result.policy_used,
                fallback=result.used_fallback,
                planned_position_error=result.position_error,
                final_position_error=result.final_position_error,
                feedback=len(self._feedback),
            )
            if result.trajectory.points:
                row["duration"] = conversions.from_duration(
                    result.trajectory.points[-1].time_from_start
                )
            if result.error_code != errors.SUCCESS:
                log.warning(f"goal {i}: {row['code']}: {result.message}")
            else:
                log.info(
                    f"goal {i}: {row['code']} in {result.planning_time * 1e3:.0f} ms "
                    f"({result.policy_used}{', fallback' if result.used_fallback else ''}), "
                    f"{row.get('duration', 0.0):.2f} s trajectory, {outcome}, final error "
                    f"{result.final_position_error * 1e3:.2f} mm"
                    + (f" ({result.message})" if result.message and not row["executed"] else "")
                )
            results.append(row)
        return results


def write_results(path: Path, results: list[dict[str, object]]) -> None:
    """The per-goal rows as JSON lines, written atomically."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text("".join(json.dumps(row) + "\n" for row in results))
    os.replace(tmp, path)


def execute(node: TaskExecutive) -> int:
    """Run the goals, write the results (``results_path``) and log how many were reached;
    the exit status: 0 if every goal was planned and executed, else 1."""
    try:
        results = node.run()
    except RuntimeError as exc:
        node.get_logger().error(str(exc))
        return 1
    path = str(node.p["results_path"])
    if path:
        write_results(Path(path), results)
    done = sum(bool(r["executed"]) for r in results)
    node.get_logger().info(f"{done}/{len(results)} goals planned and executed")
    return 0 if all(r["executed"] for r in results) else 1


def main(args: list[str] | None = None) -> None:
    """Entry point of ``task_executive``; exits 1 unless every goal was reached (an
    interrupted run included)."""
    shutdown.main(TaskExecutive, args, run=execute, interrupted_status=1)


if __name__ == "__main__":
    main()
