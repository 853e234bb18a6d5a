"""``pick_place``: a task executive that runs one pick-and-place cycle on the planner node.

It reads a task file (``task``, default ``models/tasks/bookshelf_pick.yaml``: the scene,
the object, its grasp), builds the cycle's segments with
:func:`~urplanner_core.execution.pick_cycle.pick_cycle` (pre-grasp, approach, attach,
retreat, carry, place, detach, depart, home) and runs them in order: the motions as
``MoveToPose`` goals (a joint goal, a straight tool line with the allowed contacts, or a
pose), executed and monitored by the planner node on the arm; ATTACH and DETACH as
``UpdateScene`` calls (``update_service``). Each segment's row (code, who answered, the
fraction, execution outcome) goes to ``~/pick_cycle`` as JSON (std_msgs/String, for the
bag) and to ``results_path``; it stops at the first segment that fails, and exits 0 only
when the whole cycle ran with no learned segment answered by the fallback.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path

import rclpy
from rclpy.action import ActionClient
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from urplanner_core.execution import pick_cycle as pc
from urplanner_core.planning import errors
from urplanner_core.robot.model import models_dir
from urplanner_core.scene.scene import load_scene
from urplanner_msgs_py.action import MoveToPose
from urplanner_msgs_py.msg import ObstacleUpdate
from urplanner_msgs_py.srv import UpdateScene
from urplanner_ros import conversions, params, shutdown
from urplanner_ros.move_action import OUTCOME_NAMES
from urplanner_ros.params import Param
from urplanner_ros.task_executive import write_results

PARAMETERS: dict[str, Param] = {
    "task": Param(
        str(models_dir() / "tasks" / "bookshelf_pick.yaml"), "Pick-and-place task file."
    ),
    "action": Param("urplanner/move_to_pose", "MoveToPose action of the planner."),
    "update_service": Param("urplanner/update_scene", "UpdateScene service of the planner."),
    "goal_timeout": Param(
        60.0, "Seconds to wait for one segment (planning and execution).", low=0.0,
        low_open=True,
    ),  # fmt: skip
    "service_timeout": Param(60.0, "Seconds to wait for the planner to appear.", low=0.0),
    "row_subscribers": Param(
        0, "Wait (up to service_timeout) until ~/pick_cycle has this many subscribers.", low=0
    ),
    "results_path": Param("", "Write one JSON object per segment here."),
}

_OPERATION = {pc.ATTACH: ObstacleUpdate.ATTACH, pc.DETACH: ObstacleUpdate.DETACH}


class PickPlace(Node):
    """One pick-and-place cycle (module docs)."""

    def __init__(self, **kwargs: object) -> None:
        super().__init__("pick_place", **kwargs)
        self.p = params.declare(self, PARAMETERS)
        self.task = pc.load_pick_task(self.p["task"])
        scene_ref = self.task.scene
        if not scene_ref.endswith((".yaml", ".yml")):
            scene_ref = str(models_dir() / "scenes" / f"{scene_ref}.yaml")
        self.scene = load_scene(scene_ref)
        self.segments = self.task.segments(self.scene)
        self.frame = self.scene.robot.base_frame
        latched = QoSProfile(
            depth=20, durability=DurabilityPolicy.TRANSIENT_LOCAL,
            reliability=ReliabilityPolicy.RELIABLE,
        )  # fmt: skip
        self.row_pub = self.create_publisher(String, "~/pick_cycle", latched)
        self.client = ActionClient(self, MoveToPose, self.p["action"])
        self.update = self.create_client(UpdateScene, self.p["update_service"])

    def _spin_until(self, done: Callable[[], bool], timeout: float) -> bool:
        end = time.monotonic() + timeout
        while not done():
            left = end - time.monotonic()
            if left <= 0:
                return False
            rclpy.spin_once(self, timeout_sec=min(left, 0.1))
        return True

    def _goal(self, seg: pc.Segment) -> MoveToPose.Goal:
        goal = MoveToPose.Goal()
        goal.goal.header.frame_id = self.frame
        if seg.kind == pc.POSE:
            goal.goal.pose = conversions.matrix_to_pose(seg.target)
        elif seg.kind == pc.JOINT:
            goal.goal_joint_state = JointState(
                name=list(self.scene.robot.joint_names), position=seg.q_goal.tolist()
            )
        else:
            goal.cartesian_waypoints = [conversions.matrix_to_pose(w) for w in seg.waypoints]
            goal.allowed_contacts = list(seg.allowed)
            goal.position_tolerance = float(seg.path_tolerance)
        return goal

    def _move(self, seg: pc.Segment) -> dict[str, object]:
        timeout = float(self.p["goal_timeout"])
        row: dict[str, object] = {
            "name": seg.name, "kind": seg.kind, "learned": seg.learned, "ok": False,
        }  # fmt: skip
        sent = self.client.send_goal_async(self._goal(seg))
        if not self._spin_until(sent.done, timeout) or not sent.result().accepted:
            return {**row, "code": "TIMED_OUT", "message": "the goal was not accepted"}
        handle = sent.result()
        future = handle.get_result_async()
        if not self._spin_until(future.done, timeout):
            handle.cancel_goal_async()
            return {**row, "code": "TIMED_OUT", "message": f"no result within {timeout:g} s"}
        result = future.result().result
        executed = result.outcome == MoveToPose.Result.SUCCEEDED
        fallback = bool(result.used_fallback)
        row.update(
            code=errors.NAMES.get(result.error_code, str(result.error_code)),
            message=result.message,
            outcome=OUTCOME_NAMES.get(result.outcome, str(result.outcome)),
            policy=result.policy_used,
            fallback=fallback,
            planning_time=result.planning_time,
            fraction=1.0 if seg.kind == pc.CARTESIAN and executed else None,
            min_clearance=result.min_clearance,
            final_position_error=result.final_position_error,
            ok=executed and not (seg.learned and fallback),
        )
        return row

    def _scene_update(self, seg: pc.Segment) -> dict[str, object]:
        timeout = float(self.p["goal_timeout"])
        request = UpdateScene.Request()
        request.header.frame_id = self.frame
        request.updates = [ObstacleUpdate(id=seg.obj, operation=_OPERATION[seg.kind])]
        future = self.update.call_async(request)
        row: dict[str, object] = {"name": seg.name, "kind": seg.kind, "learned": False}
        if not self._spin_until(future.done, timeout):
            return {**row, "code": "TIMED_OUT", "ok": False, "message": "no answer"}
        answer = future.result()
        return {
            **row, "code": "SUCCESS" if answer.success else "REFUSED", "ok": answer.success,
            "message": answer.message, "scene_version": answer.scene_version,
        }  # fmt: skip

    def run(self) -> list[dict[str, object]]:
        """Run the segments in order (stopping at the first failure); a row per segment."""
        log = self.get_logger()
        wait = float(self.p["service_timeout"])
        if not self.client.wait_for_server(timeout_sec=wait):
            raise RuntimeError(f"action {self.p['action']} did not appear")
        if not self.update.wait_for_service(timeout_sec=wait):
            raise RuntimeError(f"service {self.p['update_service']} did not appear")
        wanted = int(self.p["row_subscribers"])
        if not self._spin_until(lambda: self.row_pub.get_subscription_count() >= wanted, wait):
            raise RuntimeError(f"{self.row_pub.topic_name} has fewer than {wanted} subscribers")
        rows = []
        for seg in self.segments:
            row = self._move(seg) if seg.kind not in _OPERATION else self._scene_update(seg)
            rows.append(row)
            self.row_pub.publish(String(data=json.dumps(row)))
            line = (
                f"{seg.name}: {row['code']}"
                + (f" by {row['policy']}" if row.get("policy") else "")
                + (" (fallback)" if row.get("fallback") else "")
                + (f", {row['outcome']}" if row.get("outcome") else "")
            )
            if row["ok"]:
                log.info(line)
            else:
                log.error(f"{line}: {row.get('message', '')}")
                break
        return rows


def execute(node: PickPlace) -> int:
    """Run the cycle, write the rows; exit status 0 when every segment passed."""
    try:
        rows = node.run()
    except RuntimeError as exc:
        node.get_logger().error(str(exc))
        return 1
    path = str(node.p["results_path"])
    if path:
        write_results(Path(path), rows)
    done = sum(bool(r["ok"]) for r in rows)
    node.get_logger().info(f"pick cycle: {done}/{len(node.segments)} segments done")
    return 0 if done == len(node.segments) else 1


def main(args: list[str] | None = None) -> None:
    """Entry point of ``pick_place``."""
    shutdown.main(PickPlace, args, run=execute, interrupted_status=1)


if __name__ == "__main__":
    main()
