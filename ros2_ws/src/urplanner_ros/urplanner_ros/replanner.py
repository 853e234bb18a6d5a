"""``replanner``: tracks a moving goal by re-planning from the measured joint state.

Subscribes ``joint_states`` (sensor-data QoS, names through ``joint_name_map``) and
``goal_topic`` (``urplanner/goal``, PoseStamped in the base frame, the scene's world frame
or, with tf2, any frame; :mod:`urplanner_ros.frames`); topic names are relative, so a
namespace applies. The robot comes from ``robot_description`` or the scene. At ``rate_hz``
(default 20) it publishes on ``command_topic`` (default
``joint_trajectory_controller/joint_trajectory``) the not-yet-executed trajectory: stamp 0
("start now"), first point = the measured state.
It re-plans with :class:`~urplanner_core.planning.pipeline.PlanningPipeline` (no service
round trip) when the goal moved or the arm deviated from the plan. The pipeline runs in a
worker process (a :class:`~urplanner_core.execution.planner_pool.PlannerPool` of one, as
the planner service's workers), called from one planning thread: in a thread of this
process the pipeline would hold the GIL for most of each plan and starve the rate loop.
Each new plan is also published whole on ``~/planned_trajectory``, stamped with the stamp
of the goal message it was planned for (so a recording pairs plan and goal exactly).

Joint states older than ``state_timeout`` (by receive time) → publishing stops with a
warning until they resume; a goal that cannot be planned for → the arm is held where it
was, the reason is logged and published on ``~/status`` (``ReplannerStatus``, latched, on
every change: status, message, state age); it is retried when the goal moves or after
``retry_period``. ``/diagnostics`` says once a second whether the rate is held and how old
the joint states are (:mod:`urplanner_ros.diagnostics`).
Decisions are :class:`urplanner_core.execution.replanner.Replanner`'s.

Parameters (:data:`PARAMETERS`, declared with ranges by :mod:`urplanner_ros.params`): the
``ReplannerConfig`` ones (``rate_hz``, ``state_timeout``, the goal and deviation tolerances,
``retry_period``) may be changed while it runs and apply from the next step; a change to
any other parameter (planning settings of the worker process, topics, scene) is refused
with the reason.
"""

from __future__ import annotations

from urplanner_core.execution import forkserver

# The planner worker' fork server imports the planning core beside this module's imports.
forkserver.prestart()

import dataclasses
import os
import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor

import numpy as np
from geometry_msgs.msg import PoseStamped
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from urplanner_core.execution.planner_pool import PlannerPool
from urplanner_core.execution.planner_process import PipelineSpec
from urplanner_core.execution.replanner import (
    HOLD,
    STALE,
    TRACKING,
    Replanner,
    ReplannerConfig,
    ReplanRequest,
)
from urplanner_core.planning import errors
from urplanner_core.planning.pipeline import PipelineConfig, PlanningRequest, PlanningResponse
from urplanner_core.robot.model import models_dir
from urplanner_core.scene.scene import load_scene
from urplanner_msgs_py.msg import ReplannerStatus
from urplanner_ros import conversions, description, diagnostics, params, shutdown
from urplanner_ros.frames import TF_TIMEOUT_PARAM, FrameResolver, tf_buffer
from urplanner_ros.params import Param, from_field


def _tracking(attr: str, low_open: bool) -> Param:
    """A ReplannerConfig field: > 0 (``low_open``) or >= 0; applied from the next step."""
    return from_field(ReplannerConfig, attr, low=0.0, low_open=low_open, runtime=True)


#: name → parameter; those of ReplannerConfig / PipelineConfig fields take its defaults and
#: descriptions. The ReplannerConfig ones change at runtime; planning runs in a worker
#: process started with the PipelineConfig ones, which are fixed.
PARAMETERS: dict[str, Param] = {
    "scene": Param("default", "Scene name or YAML path."),
    "robot_description": Param(
        "", "URDF text replacing the scene's robot (the robot_description topic wins)."
    ),
    "robot_description_timeout": description.TIMEOUT_PARAM,
    "joint_name_map": Param(
        [""], "Entries 'external:internal' mapping joint names of messages to the robot's joints."
    ),
    "policy": Param("", "Policy file or folder of *.pt policies (empty = models/policies)."),
    "rate_hz": _tracking("rate_hz", True),
    "state_timeout": _tracking("state_timeout", True),
    "goal_position_tolerance": _tracking("goal_position_tolerance", False),
    "goal_orientation_tolerance": _tracking("goal_orientation_tolerance", False),
    "deviation_tolerance": _tracking("deviation_tolerance", True),
    "retry_period": _tracking("retry_period", True),
    "velocity_scaling": from_field(
        PipelineConfig, "velocity_scaling", low=PipelineConfig.min_scaling, high=1.0
    ),
    "acceleration_scaling": from_field(
        PipelineConfig, "acceleration_scaling", low=PipelineConfig.min_scaling, high=1.0
    ),
    "planning_timeout": from_field(
        PipelineConfig,
        "timeout",
        default=2.0,
        description="Wall-clock budget of one re-plan (s).",
        low=0.0,
        low_open=True,
    ),
    "fallback": from_field(PipelineConfig, "fallback"),
    "fallback_time_limit": from_field(
        PipelineConfig, "fallback_time_limit", default=0.5, low=0.0, low_open=True
    ),
    "goal_topic": Param("urplanner/goal", "PoseStamped topic of the goal to track."),
    "tf_timeout": TF_TIMEOUT_PARAM,
    "command_topic": Param(
        "joint_trajectory_controller/joint_trajectory",
        "JointTrajectory topic the arm's controller executes.",
    ),
    "diagnostics_period": Param(
        1.0, "Seconds between /diagnostics messages.", low=0.0, low_open=True
    ),
}

#: The rate counts as held at this share of rate_hz or more (diagnostics).
RATE_HELD_SHARE = 0.9


class ReplannerNode(Node):
    """msg → :class:`Replanner` → msg, with planning in a worker process."""

    def __init__(self, **kwargs: object) -> None:
        super().__init__("replanner", **kwargs)
        p = params.declare(self, PARAMETERS, self._apply_parameters, applied="from the next step")
        self.scene, text, _ = description.resolve(
            self, load_scene(p["scene"]), p["robot_description"], p["robot_description_timeout"]
        )
        scene = self.scene
        self.joint_names = scene.robot.joint_names
        self.joint_map = conversions.parse_joint_name_map([e for e in p["joint_name_map"] if e])
        reverse = {v: k for k, v in self.joint_map.items()}
        self.external_names = [reverse.get(n, n) for n in self.joint_names]
        self.base_frame = scene.robot.base_frame
        self.resolver = FrameResolver(
            self.base_frame, {scene.frame_id: scene.base_T_world}, tf_buffer(self), p["tf_timeout"]
        )
        self.core = Replanner(self.joint_names, params.build(ReplannerConfig, p, PARAMETERS))
        library = p["policy"] or str(models_dir() / "policies")
        spec = PipelineSpec(
            p["scene"],
            library if os.path.exists(library) else None,
            params.build(
                PipelineConfig,
                p,
                PARAMETERS,
                retries=1,
                fallback_time_limit=min(p["fallback_time_limit"], p["planning_timeout"]),
            ),
            robot_description=text,
        )
        self.planner = PlannerPool(spec, 1)
        # Plans are asked for one at a time, in order, from this thread (the pool's plan()
        # blocks while the worker plans; the callbacks stay free).
        self._planning = ThreadPoolExecutor(max_workers=1, thread_name_prefix="replan")
        if text and self.planner.info.default_policy is None:
            self.get_logger().warning(
                "no policy matches the robot_description's robot (joints, position limits, "
                "kinematics): tracking with the fallback planner only"
            )
        self._lock = threading.Lock()
        self._status = ""
        self._goal_stamp = None
        self._last_state: float | None = None  # receive time (monotonic)
        self.published = 0
        self.plans = 0
        self.steps = diagnostics.RateStats()

        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self.create_subscription(
            JointState, "joint_states", self._on_state, qos_profile_sensor_data
        )
        self.create_subscription(PoseStamped, p["goal_topic"], self._on_goal, reliable)
        self.command_pub = self.create_publisher(JointTrajectory, p["command_topic"], reliable)
        self.plan_pub = self.create_publisher(JointTrajectory, "~/planned_trajectory", reliable)
        latched = QoSProfile(
            depth=1,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
        )
        self.status_pub = self.create_publisher(ReplannerStatus, "~/status", latched)
        self.diagnostics_pub = self.create_publisher(
            diagnostics.DiagnosticArray, diagnostics.TOPIC, 10
        )
        self.timer = self.create_timer(1.0 / p["rate_hz"], self._step)
        self.create_timer(p["diagnostics_period"], self._publish_diagnostics)
        self.get_logger().info(
            f"replanner: {p['goal_topic']} → {p['command_topic']} at {p['rate_hz']:g} Hz "
            f"(policy {self.planner.info.default_policy or 'none'})"
        )

    def _apply_parameters(self, changes: dict[str, params.ParamValue]) -> None:
        """New ReplannerConfig values (``runtime`` parameters), from the next step on."""
        fields = params.field_values(ReplannerConfig, changes, PARAMETERS)
        with self._lock:
            config = dataclasses.replace(self.core.config, **fields)  # ValueError: refused
            self.core.config = config
        if "rate_hz" in fields:
            self.timer.timer_period_ns = round(1e9 / config.rate_hz)
        self.get_logger().info(
            "now " + ", ".join(f"{name} {value}" for name, value in sorted(changes.items()))
        )

    # -- inputs ----------------------------------------------------------------------
    def _on_state(self, msg: JointState) -> None:
        locked = tuple(self.scene.robot.locked_joints)
        try:
            q = conversions.joint_state_to_q(msg, self.joint_names, self.joint_map, locked)
        except conversions.ConversionError as exc:
            self.get_logger().warning(f"joint state ignored: {exc}", throttle_duration_sec=5.0)
            return
        qd = None
        if len(msg.velocity) == len(msg.name):
            index = {self.joint_map.get(n, n): i for i, n in enumerate(msg.name)}
            qd = np.array([msg.velocity[index[j]] for j in self.joint_names])
        with self._lock:
            self._last_state = time.monotonic()
            self.core.on_state(q, qd, self._last_state)

    def _on_goal(self, msg: PoseStamped) -> None:
        try:
            base_T_goal = self.resolver.to_base(msg)
        except conversions.ConversionError as exc:
            self.get_logger().warning(f"goal ignored: {exc}", throttle_duration_sec=5.0)
            return
        with self._lock:
            self.core.on_goal(base_T_goal, time.monotonic())
            self._goal_stamp = msg.header.stamp

    # -- rate loop and planning --------------------------------------------------------
    def _step(self) -> None:
        self.steps.tick()
        with self._lock:
            step = self.core.step(time.monotonic())
            goal_stamp = self._goal_stamp
        if step.request is not None:
            self._start_plan(step.request, goal_stamp)
        if step.command is not None:
            self.command_pub.publish(
                conversions.trajectory_to_msg(step.command, self.base_frame, self.external_names)
            )
            self.published += 1
        self._report(step.status, step.message)

    def _report(self, status: str, message: str) -> None:
        if status == self._status:
            if status == STALE:
                self.get_logger().warning(
                    f"stale joint states, not publishing: {message}", throttle_duration_sec=2.0
                )
            return
        self._status = status
        text = f"{status}: {message}" if message else status
        msg = ReplannerStatus(
            status=status,
            message=message,
            state_age=self._state_age(),
            has_goal=self._goal_stamp is not None,
        )
        msg.header.stamp = self.get_clock().now().to_msg()
        if status == STALE:
            self.get_logger().warning(f"stale joint states, not publishing: {message}")
        elif status == HOLD:
            self.get_logger().warning(f"goal unreachable, holding the arm: {message}")
        elif status == TRACKING:
            self.get_logger().info("tracking the goal")
        else:
            self.get_logger().info(text)
        self.status_pub.publish(msg)

    def _state_age(self) -> float:
        """Seconds since the latest joint state arrived (-1: none yet)."""
        last = self._last_state
        return -1.0 if last is None else time.monotonic() - last

    def _publish_diagnostics(self) -> None:
        rate = self.steps.rate()
        wanted = self.core.config.rate_hz
        held = rate >= RATE_HELD_SHARE * wanted
        age = self._state_age()
        status = self._status
        problems = []
        if not held:
            problems.append(f"rate {rate:.1f} Hz of {wanted:g} Hz")
        if status in (STALE, HOLD):
            problems.append(status)
        values = {
            "status": status,
            "rate_hz (set)": f"{wanted:g}",
            "rate (held, Hz)": f"{rate:.2f}",
            "rate held": "yes" if held else "no",
            "state age (s)": "none yet" if age < 0 else f"{age:.3f}",
            "plans": str(self.plans),
            "commands published": str(self.published),
        }
        diagnostics.publish(
            self,
            self.diagnostics_pub,
            [
                diagnostics.status(
                    self,
                    "tracking",
                    self.scene.robot.name,
                    diagnostics.WARN if problems else diagnostics.OK,
                    ", ".join(problems) or f"{status}, rate held",
                    values,
                )
            ],
        )

    def _start_plan(self, request: ReplanRequest, goal_stamp: object) -> None:
        stamp = goal_stamp
        if stamp is None or (stamp.sec == 0 and stamp.nanosec == 0):
            stamp = self.get_clock().now().to_msg()
        future = self._planning.submit(
            self.planner.plan, PlanningRequest(request.base_T_goal, request.q_start)
        )
        future.add_done_callback(lambda f: self._on_planned(request, stamp, f))

    def _on_planned(
        self, request: ReplanRequest, stamp: object, future: Future[PlanningResponse]
    ) -> None:
        """Runs in the planning thread when a plan is done (or was cancelled)."""
        if future.cancelled():
            return
        error = future.exception()
        if error is not None:
            trajectory, message = None, f"planner process failed: {error!r}"
        else:
            response = future.result()
            trajectory = response.trajectory if response.success else None
            code = errors.NAMES.get(response.error_code, str(response.error_code))
            message = f"{code}: {response.message}"
        with self._lock:
            self.core.on_plan(request, trajectory, message, time.monotonic())
        if trajectory is not None:
            self.plans += 1
        if trajectory is not None and self.context.ok():
            msg = conversions.trajectory_to_msg(trajectory, self.base_frame, self.external_names)
            msg.header.stamp = stamp
            self.plan_pub.publish(msg)

    def close(self) -> None:
        """Cancel queued plans and stop the planner process (a plan in flight is answered
        as failed)."""
        self._planning.shutdown(wait=False, cancel_futures=True)
        self.planner.close()
        self._planning.shutdown(wait=True)


def main(args: list[str] | None = None) -> None:
    """Entry point of ``replanner``."""
    shutdown.main(ReplannerNode, args)


if __name__ == "__main__":
    main()
