"""``task_executive``: plans to a list of goals with ``/urplanner/plan`` and executes each.

For ``goal_count`` goals drawn (with ``seed``) from the scene's target region it publishes
the goal on ``~/goal`` (PoseStamped, base frame; for the record), calls the PlanToPose
service from the arm's latest ``/joint_states``, sends the trajectory to ``command_topic``
(stamp 0) and waits until the arm has settled at its last point. Then it prints one line
per goal and exits (status 0 if every goal succeeded, 1 otherwise).
"""

from __future__ import annotations

import json
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import rclpy
from geometry_msgs.msg import PoseStamped
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from urplanner_core.execution.goals import region_goals
from urplanner_core.planning import errors
from urplanner_core.scene.scene import load_scene
from urplanner_msgs_py.srv import PlanToPose
from urplanner_ros import conversions, params, shutdown
from urplanner_ros.params import Param

PARAMETERS: dict[str, Param] = {
    "scene": Param("default", "Scene name or YAML path (goals come from its target region)."),
    "goal_count": Param(10, "Number of goals.", low=0),
    "seed": Param(0, "Seed of the goal draw.", low=0),
    "service": Param("/urplanner/plan", "PlanToPose service."),
    "command_topic": Param(
        "/joint_trajectory_controller/joint_trajectory",
        "JointTrajectory topic the arm's controller executes.",
    ),
    "velocity_scaling": Param(
        0.0, "max_velocity_scaling_factor of the requests (0 = default).", low=0.0, high=1.0
    ),
    "acceleration_scaling": Param(
        0.0, "max_acceleration_scaling_factor of the requests (0 = default).", low=0.0, high=1.0
    ),
    "settle_tolerance": Param(
        0.01, "Arm counts as arrived when every joint is this close (rad).", low=0.0
    ),
    "settle_timeout": Param(
        5.0, "Extra seconds after the trajectory's duration to arrive.", low=0.0
    ),
    "service_timeout": Param(60.0, "Seconds to wait for the service to appear.", low=0.0),
    "goal_subscribers": Param(
        0,
        "Wait (up to service_timeout) until ~/goal has this many subscribers, e.g. a recorder.",
        low=0,
    ),
    "results_path": Param("", "Write one JSON object per goal (code, fallback, times) here."),
}


class TaskExecutive(Node):
    """Sequential plan → execute → settle over the goals (see module docs)."""

    def __init__(self, **kwargs: object) -> None:
        super().__init__("task_executive", **kwargs)
        self.p = params.declare(self, PARAMETERS)
        self.scene = load_scene(self.p["scene"])
        self.joint_names = self.scene.robot.joint_names
        self.frame = self.scene.robot.base_frame
        self.goals = region_goals(self.scene, int(self.p["goal_count"]), int(self.p["seed"]))
        self.state: JointState | None = None
        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self.create_subscription(
            JointState, "/joint_states", self._on_state, qos_profile_sensor_data
        )
        self.goal_pub = self.create_publisher(PoseStamped, "~/goal", reliable)
        self.command_pub = self.create_publisher(
            JointTrajectory, self.p["command_topic"], reliable
        )
        self.client = self.create_client(PlanToPose, self.p["service"])

    def _on_state(self, msg: JointState) -> None:
        self.state = msg

    def _spin_until(self, done: Callable[[], bool], timeout: float) -> bool:
        end = time.monotonic() + timeout
        while not done():
            left = end - time.monotonic()
            if left <= 0:
                return False
            rclpy.spin_once(self, timeout_sec=min(0.05, left))
        return True

    def _arrived(self, q_final: np.ndarray) -> Callable[[], bool]:
        tol = float(self.p["settle_tolerance"])
        return lambda: float(np.max(np.abs(self._q() - q_final))) <= tol

    def _q(self) -> np.ndarray:
        return conversions.joint_state_to_q(self.state, self.joint_names)

    def run(self) -> list[dict[str, object]]:
        """Plan and execute every goal; returns one result row per goal."""
        log = self.get_logger()
        if not self.client.wait_for_service(timeout_sec=float(self.p["service_timeout"])):
            raise RuntimeError(f"service {self.p['service']} did not appear")
        if not self._spin_until(lambda: self.state is not None, 10.0):
            raise RuntimeError("no /joint_states within 10 s")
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
            request = PlanToPose.Request(
                goal=goal,
                start_state=JointState(name=list(self.joint_names), position=self._q().tolist()),
                max_velocity_scaling_factor=float(self.p["velocity_scaling"]),
                max_acceleration_scaling_factor=float(self.p["acceleration_scaling"]),
            )
            future = self.client.call_async(request)
            rclpy.spin_until_future_complete(self, future, timeout_sec=30.0)
            response = future.result() if future.done() else None
            row = {"goal": i, "code": errors.NAMES[errors.TIMED_OUT], "executed": False}
            if response is None:
                log.error(f"goal {i}: no answer from {self.p['service']} within 30 s")
                results.append(row)
                continue
            row.update(
                code=errors.NAMES.get(response.error_code, str(response.error_code)),
                planning_time=response.planning_time,
                path_length=response.path_length,
                min_clearance=response.min_clearance,
                policy=response.policy_used,
                fallback=response.used_fallback,
            )
            if response.error_code != PlanToPose.Response.SUCCESS:
                log.warning(f"goal {i}: {row['code']}: {response.message}")
                results.append(row)
                continue
            traj = response.trajectory
            traj.header.stamp.sec, traj.header.stamp.nanosec = 0, 0
            self.command_pub.publish(traj)
            duration = conversions.from_duration(traj.points[-1].time_from_start)
            cols = [list(traj.joint_names).index(j) for j in self.joint_names]
            row["executed"] = self._spin_until(
                self._arrived(np.array(traj.points[-1].positions)[cols]),
                duration + float(self.p["settle_timeout"]),
            )
            row["duration"] = duration
            log.info(
                f"goal {i}: {row['code']} in {response.planning_time * 1e3:.0f} ms "
                f"({response.policy_used}{', fallback' if response.used_fallback else ''}), "
                f"{duration:.2f} s trajectory, {'executed' if row['executed'] else 'NOT settled'}"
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
    sys.exit(
        shutdown.run_node(
            TaskExecutive, args, run=execute, rclpy_signals=True, interrupted_status=1
        )
    )


if __name__ == "__main__":
    main()
