"""``planner_server``: the URPlanner service node (``urplanner``, ``/urplanner/plan``).

A thin node: PlanToPose request → :mod:`urplanner_ros.conversions` → the core's
:class:`~urplanner_core.planning.pipeline.PlanningPipeline` → response. The service has its
own reentrant callback group on a multi-threaded executor
(:class:`~urplanner_ros.executors.PooledExecutor`), so concurrent requests run side by side
and a slow one blocks neither the others nor the /joint_states subscription. The
trajectory message is built once for the response and the ``~/planned_trajectory``
topic; the scene's markers are built once and each plan adds its TCP path and goal.
Both are published by a guard-condition callback after the response has been sent, so
the caller does not wait for them.
With no arguments it serves ``models/scenes/default.yaml`` with the policies of
``models/policies`` (the one trained for the scene is chosen automatically).
``~/update_scene`` (``UpdateScene``) adds, moves and removes obstacles between requests,
and with the ``library`` parameter a policy library answers scenes no policy was trained
for (:mod:`urplanner_ros.scene_updates`, :mod:`urplanner_core.library.live`).

Parameters (:data:`PARAMETERS`, declared with ranges by :mod:`urplanner_ros.params`): the
request defaults and bounds (``default_*_scaling``, ``timeout``, ``default_*_tolerance``,
``min_*_tolerance``) may be changed while it serves (``ros2 param set``), validated as
``PipelineConfig`` does and used from the next request; a change to any other parameter is
refused with the reason (they are read at start-up).
"""

from __future__ import annotations

import collections
import os
import sys
import threading
import traceback

import numpy as np
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import MarkerArray

from urplanner_core.planning import errors
from urplanner_core.planning.pipeline import (
    PipelineConfig,
    PlanningRequest,
    PlanningResponse,
    frozen_heap,
)
from urplanner_core.robot.model import models_dir, robot_from_urdf
from urplanner_core.scene.scene import Scene, load_scene
from urplanner_msgs_py.srv import PlanToPose, UpdateScene
from urplanner_ros import conversions, params, scene_updates, shutdown
from urplanner_ros.executors import PooledExecutor
from urplanner_ros.params import Param, from_field

#: Service QoS: reliable, volatile, keep the last 100 requests/responses per endpoint.
SERVICE_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)


def _request_default(attr: str, low: float, high: float | None = None) -> Param:
    """A :data:`~urplanner_core.planning.pipeline.REQUEST_DEFAULTS` field of PipelineConfig:
    a runtime parameter (> ``low``, or in [``low``, ``high``])."""
    note = "Used when a request says 0." if not attr.startswith("min_") else ""
    return from_field(
        PipelineConfig, attr, note=note, low=low, high=high, low_open=high is None, runtime=True
    )


#: name → parameter; those of PipelineConfig fields take its defaults and descriptions.
PARAMETERS: dict[str, Param] = {
    "scene": Param("default", "Scene name under models/scenes or a scene YAML path."),
    "robot": Param(
        "", "Robot spec name under models/robots (or a spec path) replacing the scene's."
    ),
    "robot_description": Param(
        "",
        "URDF text replacing the scene's robot (segments from the joint origins; meshes "
        "resolve against the scene robot's package folders). Policies must match it.",
    ),
    "policy": Param(
        "",
        "Policy file or folder of *.pt policies (empty = models/policies). Requests name a "
        "policy by file stem; an empty request policy picks the one trained for the scene.",
    ),
    "base_frame": Param(
        "", "Planning frame of goals and trajectories (empty = the robot's base)."
    ),
    "default_velocity_scaling": _request_default(
        "velocity_scaling", PipelineConfig.min_scaling, 1.0
    ),
    "default_acceleration_scaling": _request_default(
        "acceleration_scaling", PipelineConfig.min_scaling, 1.0
    ),
    "timeout": _request_default("timeout", 0.0),
    "rollout_order": from_field(PipelineConfig, "rollout_order"),
    "retries": from_field(PipelineConfig, "retries", low=0),
    "fallback": from_field(PipelineConfig, "fallback"),
    "fallback_time_limit": from_field(
        PipelineConfig, "fallback_time_limit", low=0.0, low_open=True
    ),
    "sample_period": from_field(PipelineConfig, "sample_period", low=0.0, low_open=True),
    "default_position_tolerance": _request_default("position_tolerance", 0.0),
    "default_orientation_tolerance": _request_default("orientation_tolerance", 0.0),
    "min_position_tolerance": _request_default("min_position_tolerance", 0.0),
    "min_orientation_tolerance": _request_default("min_orientation_tolerance", 0.0),
    "shortcut": from_field(PipelineConfig, "shortcut"),
    "joint_name_map": Param(
        [""], "Entries 'external:internal' mapping joint names of messages to the robot's joints."
    ),
    "static_transforms": Param(
        [""],
        "Entries 'FRAME x y z qx qy qz qw': FRAME's pose in the base frame, so goals may be "
        "given in FRAME. The scene's world frame is always known.",
    ),
    "threads": Param(4, "Threads of the executor that runs the callbacks (main() only).", low=1),
    # Live scene updates and the policy library (urplanner_ros.scene_updates).
    **scene_updates.PARAMETERS,
}


#: :attr:`~urplanner_core.scene.scene.Scene.robot_ref` of a robot from ``robot_description``.
ROBOT_DESCRIPTION_REF = "robot_description"


def scene_with_robot(scene: Scene, robot: str, robot_description: str) -> Scene:
    """The scene with its robot replaced by a spec name and/or by URDF text (which wins;
    its meshes resolve against the package folders of the robot it replaces). Built from
    the text, no file: the exact check reads the same text."""
    if robot:
        scene = scene.with_robot(robot)
    if robot_description:
        model = robot_from_urdf(robot_description, package_dirs=scene.robot.package_dirs)
        scene = scene.with_robot(ROBOT_DESCRIPTION_REF, model)
    return scene


class PlannerServer(Node):
    """Serves PlanToPose on ``~/plan``; publishes plans and markers (see module docs)."""

    def __init__(self, **kwargs: object) -> None:
        super().__init__("urplanner", **kwargs)
        p = params.declare(
            self, PARAMETERS, self._apply_parameters, applied="from the next request"
        )

        scene = scene_with_robot(load_scene(p["scene"]), p["robot"], p["robot_description"])
        self.scene = scene
        self.base_frame = p["base_frame"] or scene.robot.base_frame
        self.joint_map = conversions.parse_joint_name_map([e for e in p["joint_name_map"] if e])
        self.reverse_map = {v: k for k, v in self.joint_map.items()}
        self.frames = conversions.parse_static_transforms([e for e in p["static_transforms"] if e])
        self.frames.setdefault(scene.frame_id, scene.base_T_world)
        config = params.build(PipelineConfig, p, PARAMETERS)
        library = p["policy"] or str(models_dir() / "policies")
        policies = library if os.path.exists(library) else None
        # The live planner (urplanner_ros.scene_updates): scene updates, library retrieval.
        self.live = scene_updates.live_planner(
            scene, policies, config, p, self.get_logger().info
        )
        self.pipeline = self.live.pipeline
        warm = self.pipeline.warm_up()
        self.get_logger().debug(f"pipeline warmed up in {warm * 1e3:.0f} ms")
        for name, why in self.pipeline.skipped.items():
            if name in self.pipeline.for_other_scenes:
                self.get_logger().info(f"policy {name} is for another workcell: {why}")
            else:
                self.get_logger().warning(f"policy {name} not used: {why}")
        if self.pipeline.default_policy is None:
            self.get_logger().warning(
                f"no policy for scene '{scene.name}' in {library}: planning with the fallback"
            )

        self._state_lock = threading.Lock()
        self._latest_state: JointState | None = None
        # Plans to publish once their response has gone out (see _on_plan).
        self._to_publish: collections.deque = collections.deque()
        self._plan_group = ReentrantCallbackGroup()
        self._io_group = MutuallyExclusiveCallbackGroup()
        self.create_subscription(
            JointState,
            "/joint_states",
            self._on_joint_state,
            qos_profile_sensor_data,
            callback_group=self._io_group,
        )
        self.trajectory_pub = self.create_publisher(JointTrajectory, "~/planned_trajectory", 10)
        latched = QoSProfile(
            depth=1,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
            reliability=ReliabilityPolicy.RELIABLE,
        )
        self.marker_pub = self.create_publisher(MarkerArray, "~/markers", latched)
        # Deeper than the default 10, so a burst of concurrent clients queues, not drops.
        self.service = self.create_service(
            PlanToPose,
            "~/plan",
            self._on_plan,
            qos_profile=SERVICE_QOS,
            callback_group=self._plan_group,
        )
        self.update_service = self.create_service(
            UpdateScene,
            "~/update_scene",
            self._on_update_scene,
            callback_group=MutuallyExclusiveCallbackGroup(),
        )
        self._publish_trigger = self.create_guard_condition(
            self._publish_pending, callback_group=self._io_group
        )
        self._scene_markers = conversions.scene_markers(scene, self.base_frame).markers
        self.marker_pub.publish(MarkerArray(markers=self._scene_markers))
        self.get_logger().info(
            f"serving scene '{scene.name}' (policy: {self.pipeline.default_policy or 'none'}, "
            f"base frame {self.base_frame}) on {self.service.srv_name}"
        )

    def _apply_parameters(self, changes: dict[str, params.ParamValue]) -> None:
        """The request defaults (``runtime`` parameters), from the next request on."""
        config = self.live.set_request_defaults(
            **params.field_values(PipelineConfig, changes, PARAMETERS)
        )
        self.get_logger().info(
            "request defaults now: "
            + ", ".join(f"{name} {value}" for name, value in sorted(changes.items()))
            + f" (position tolerance {config.position_tolerance:g} m)"
        )

    def _on_joint_state(self, msg: JointState) -> None:
        with self._state_lock:
            self._latest_state = msg

    def _start_q(self, msg: JointState) -> np.ndarray:
        """The request's start state, else the latest /joint_states, else the scene's."""
        robot = self.scene.robot
        ignored = tuple(robot.locked_joints)
        if msg.name or msg.position:
            return conversions.joint_state_to_q(msg, robot.joint_names, self.joint_map, ignored)
        with self._state_lock:
            latest = self._latest_state
        if latest is None:
            return self.scene.start_configuration.copy()
        return conversions.joint_state_to_q(latest, robot.joint_names, self.joint_map, ignored)

    def _on_plan(
        self, request: PlanToPose.Request, response: PlanToPose.Response
    ) -> PlanToPose.Response:
        base_T_goal = None
        try:
            base_T_goal, result = self._plan(request)
        except conversions.ConversionError as exc:
            result = PlanningResponse(exc.code, str(exc))
        except Exception as exc:  # the node must answer every request and keep serving
            self.get_logger().error(f"request failed: {traceback.format_exc()}")
            result = PlanningResponse(errors.FAILURE, f"internal error: {exc!r}")
        self._fill(result, response)
        if result.success:
            # Published by another callback, so the response does not wait for it.
            self._to_publish.append((result.tcp_path, response.trajectory, base_T_goal))
            self._publish_trigger.trigger()
        else:
            self.get_logger().info(
                f"request answered {errors.name(result.error_code)}: {result.message}"
            )
        return response

    def _plan(self, request: PlanToPose.Request) -> tuple[np.ndarray, PlanningResponse]:
        base_T_goal = conversions.goal_to_base(request.goal, self.base_frame, self.frames)
        q_start = self._start_q(request.start_state)
        result = self.live.plan(
            PlanningRequest(
                base_T_goal=base_T_goal,
                q_start=q_start,
                policy=request.policy,
                velocity_scaling=request.max_velocity_scaling_factor,
                acceleration_scaling=request.max_acceleration_scaling_factor,
                position_tolerance=request.position_tolerance,
                orientation_tolerance=request.orientation_tolerance,
                timeout=request.timeout,
            )
        )
        return base_T_goal, result

    def _on_update_scene(
        self, request: UpdateScene.Request, response: UpdateScene.Response
    ) -> UpdateScene.Response:
        """Obstacle updates between requests (:func:`urplanner_ros.scene_updates.handle`)."""
        scene_updates.handle(self.live, request, response, self.base_frame, self.frames)
        self.get_logger().info(response.message)
        if response.success:
            self._scene_markers = conversions.scene_markers(
                self.live.scene, self.base_frame
            ).markers
            self.marker_pub.publish(MarkerArray(markers=self._scene_markers))
        return response

    def _joint_names_out(self) -> list[str]:
        return [self.reverse_map.get(n, n) for n in self.scene.robot.joint_names]

    def _fill(self, result: PlanningResponse, response: PlanToPose.Response) -> None:
        response.error_code = int(result.error_code)
        response.message = result.message
        response.planning_time = float(result.planning_time)
        response.policy_used = result.policy_used
        response.used_fallback = bool(result.used_fallback)
        if result.trajectory is not None:
            response.trajectory = conversions.trajectory_to_msg(
                result.trajectory, self.base_frame, self._joint_names_out()
            )
            response.path_length = float(result.path_length)
            response.min_clearance = float(result.min_clearance)
            response.position_error = float(result.position_error)
            response.orientation_error = float(result.orientation_error)

    def _publish_pending(self) -> None:
        """Each answered plan on ``~/planned_trajectory``, and the scene with its TCP path."""
        while self._to_publish:
            tcp_path, trajectory, base_T_goal = self._to_publish.popleft()
            plan = conversions.plan_markers(self.base_frame, tcp_path, base_T_goal)
            # One callback of the mutually exclusive io group at a time: no lock needed.
            self.trajectory_pub.publish(trajectory)
            self.marker_pub.publish(MarkerArray(markers=self._scene_markers + plan))


def serve(node: PlannerServer) -> None:
    """Spin ``node`` on a :class:`PooledExecutor` of its ``threads``, with the heap frozen
    (:func:`~urplanner_core.planning.pipeline.frozen_heap`), until shutdown."""
    executor = PooledExecutor(int(node.get_parameter("threads").value))
    try:
        executor.add_node(node)
        with frozen_heap():
            executor.spin()
    finally:
        executor.shutdown()


def main(args: list[str] | None = None) -> None:
    """Entry point of ``planner_server``."""
    sys.exit(shutdown.run_node(PlannerServer, args, run=serve, rclpy_signals=True))


if __name__ == "__main__":
    main()
