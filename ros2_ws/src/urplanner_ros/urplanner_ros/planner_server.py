"""``planner_server``: the URPlanner node (``urplanner``): ``~/plan`` and ``~/move_to_pose``.

A thin node: PlanToPose request → :mod:`urplanner_ros.conversions` → the core's
:class:`~urplanner_core.planning.pipeline.PlanningPipeline` → response. The pipeline runs
in ``workers`` processes (:class:`~urplanner_core.execution.planner_pool.PlannerPool`, each
rebuilt from the same scene, robot, robot_description text, policies and settings), so
concurrent requests use every core. The two plan services (``~/plan``,
``~/plan_cartesian``) live on a node of their own in the same process,
:attr:`PlannerServer.request_node` (``<name>_requests``: no parameter services, no rosout,
no global arguments; the service names are this node's, remapping included), spun by
:func:`serve` on a multi-threaded executor
(:class:`~urplanner_ros.executors.PooledExecutor`) of its own: rclpy 7.1 rebuilds an
executor's wait set from every entity of its nodes on each wake, and the planner node has
~20 (parameter services, the action, the subscription, publisher events): the server's CPU
per request fell by 0.05-1.2 ms (mean 2.96 → 2.39 ms, 8 clients, four alternated runs,
``docs/benchmarks.md``). Each of its ``threads`` threads waits for a worker without holding
the GIL, so up to ``threads`` requests are in flight at once and a slow one blocks neither
the others nor the joint_states subscription. A worker that dies mid-request gives that
request a FAILURE answer; a replacement starts and the node keeps serving. The trajectory
message is built once for the response and the ``~/planned_trajectory`` topic (published
only while a subscriber is matched); the scene's markers are built once and each plan adds
its TCP path and goal (at most every 0.1 s, the latest plan's). Both are published by a
thread of their own (:mod:`urplanner_ros.plan_publisher`) after the response has been sent,
so the caller does not wait for them.
With no arguments it serves ``models/scenes/default.yaml`` with the policies of
``models/policies`` (the one trained for the scene is chosen automatically).
``~/update_scene`` (``UpdateScene``) adds, moves and removes obstacles between requests
(in its own callback group, at a cost linear in the boxes; refused beyond ``max_obstacles``,
outside the workspace bound, or into the start state; every answer names the scene version),
and with the ``library`` parameter a policy library answers scenes no policy was trained
for (:mod:`urplanner_ros.scene_updates`, :mod:`urplanner_core.library.live`); its ATTACH
and DETACH make an obstacle a part of the robot, held in the tool frame, and put it back.
``~/plan_cartesian`` (``PlanCartesian``, like MoveIt's ``compute_cartesian_path``) moves the
tool along straight lines, with the obstacles a request allows the hand to touch
(:mod:`urplanner_ros.cartesian_service`); PlanToPose's ``goal_joint_state`` is a joint-space
goal.

The ``MoveToPose`` action (:mod:`urplanner_ros.move_action`) plans a goal the same way,
executes it on ``command_topic`` and monitors it. The robot comes from the latched
``robot_description`` topic, else the parameter, else the scene
(:mod:`urplanner_ros.description`); goals in other frames go through
:mod:`urplanner_ros.frames` (tf2 where installed); ``/diagnostics`` reports the policy, the
scene version and the planning statistics, WARN/ERROR from the failure share and the
workers (:mod:`urplanner_ros.diagnostics`). Topic names are relative.

Parameters (:data:`PARAMETERS`, declared with ranges by :mod:`urplanner_ros.params`): the
request defaults and bounds (``default_*_scaling``, ``timeout``, ``default_*_tolerance``,
``min_*_tolerance``) may be changed while it serves (``ros2 param set``), validated as
``PipelineConfig`` does and used from the next request, in every worker; a change to any
other parameter is refused with the reason (they are read at start-up).
"""

from __future__ import annotations

from urplanner_core.execution import forkserver

# The planner workers' fork server imports the planning core beside this module's imports.
forkserver.prestart()

import os
import threading
import traceback
from collections.abc import Sequence

import numpy as np
from geometry_msgs.msg import Pose
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import JointState
from std_msgs.msg import Header
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import MarkerArray

from urplanner_core.agents.policy import Policy, PolicyError, load_policy_library
from urplanner_core.execution.heap import frozen_heap
from urplanner_core.execution.monitor import Tolerances
from urplanner_core.execution.planner_pool import PlannerPool, default_workers
from urplanner_core.execution.planner_process import PipelineSpec
from urplanner_core.planning import errors
from urplanner_core.planning.cartesian import CartesianResponse
from urplanner_core.planning.pipeline import (
    PipelineConfig,
    PlanningRequest,
    PlanningResponse,
)
from urplanner_core.robot.model import models_dir
from urplanner_core.scene.scene import Scene, load_scene
from urplanner_msgs_py.action import MoveToPose
from urplanner_msgs_py.srv import PlanCartesian, PlanToPose, UpdateScene
from urplanner_ros import (
    cartesian_service,
    conversions,
    diagnostics,
    params,
    scene_updates,
    shutdown,
)
from urplanner_ros import description as robot_description
from urplanner_ros.description import (  # noqa: F401  (re-exported: the robot_description API)
    ROBOT_DESCRIPTION_REF,
    robot_differences,
    scene_with_robot,
    wait_for_description,
)
from urplanner_ros.executors import PooledExecutor
from urplanner_ros.frames import TF_TIMEOUT_PARAM, FrameResolver, tf_buffer
from urplanner_ros.move_action import ExecutionSettings, MoveToPoseServer
from urplanner_ros.params import Param, from_field
from urplanner_ros.plan_publisher import PlanPublisher
from urplanner_ros.qos import SERVICE_QOS  # noqa: F401  (re-exported for clients)

#: Seconds the callbacks still running at shutdown get to finish before the clean-up.
STOP_WAIT_S = 2.0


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
        "URDF text replacing the scene's robot (the robot_description topic wins when both "
        "exist). With the scene robot's joints and frames it keeps its spec (segments, TCP); "
        "policies plan only if joints, position limits and kinematics match their robot.",
    ),
    "robot_description_timeout": robot_description.TIMEOUT_PARAM,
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
    "stages": from_field(
        PipelineConfig,
        "stages",
        note="['none'] turns every optional stage off (a ROS string array is never empty).",
    ),
    "stage_order": from_field(PipelineConfig, "stage_order"),
    "joint_name_map": Param(
        [""], "Entries 'external:internal' mapping joint names of messages to the robot's joints."
    ),
    "static_transforms": Param(
        [""],
        "Entries 'FRAME x y z qx qy qz qw': FRAME's pose in the base frame, so goals may be "
        "given in FRAME. The scene's world frame is always known; other frames come from tf2 "
        "where tf2_ros is installed.",
    ),
    "tf_timeout": TF_TIMEOUT_PARAM,
    "workers": Param(
        0,
        "Planner worker processes, each planning one request at a time (0 = one per CPU core "
        "this process may use).",
        low=0,
    ),
    "threads": Param(
        16,
        "Threads of each executor that runs the callbacks (main() only; the plan services "
        "have their own): up to this many requests and MoveToPose goals are in flight at "
        "once, the rest wait in the queue.",
        low=1,
    ),
    "command_topic": Param(
        "joint_trajectory_controller/joint_trajectory",
        "JointTrajectory topic of the controller that executes MoveToPose goals.",
    ),
    "path_tolerance": from_field(Tolerances, "path_tolerance", low=0.0),
    "goal_tolerance": from_field(Tolerances, "goal_tolerance", low=0.0, low_open=True),
    "stopped_velocity_tolerance": from_field(Tolerances, "stopped_velocity_tolerance", low=0.0),
    "goal_time_tolerance": from_field(Tolerances, "goal_time_tolerance", low=0.0),
    "start_delay": Param(
        0.1,
        "MoveToPose trajectories (and stop trajectories) are stamped this far in the future (s), "
        "so controller and monitor agree on their start despite message latency.",
        low=0.0,
    ),
    "stop_deceleration_scaling": Param(
        1.0,
        "Fraction of the acceleration limits a canceled or preempted goal brakes with.",
        low=0.0,
        high=1.0,
        low_open=True,
    ),
    "state_timeout": Param(
        0.5,
        "A MoveToPose goal is aborted when joint states are older than this (s).",
        low=0.0,
        low_open=True,
    ),
    "diagnostics_period": Param(
        1.0, "Seconds between /diagnostics messages.", low=0.0, low_open=True
    ),
    "feedback_rate": Param(
        20.0, "MoveToPose feedback (and monitoring) rate (Hz).", low=0.0, low_open=True
    ),
    "max_obstacles": Param(
        5000,
        "Most obstacles the live scene may hold: an ~/update_scene that would leave more is "
        "refused (the message names this cap) and changes nothing.",
        low=1,
    ),
    # Live scene updates and the policy library (urplanner_ros.scene_updates).
    **scene_updates.PARAMETERS,
}


def _fits(policy: Policy, scene: Scene) -> bool:
    """Whether ``policy`` was trained for ``scene`` (robot and workcell)."""
    try:
        policy.check_scene(scene)
    except PolicyError:
        return False
    return True


def pipeline_stages(values: list[str]) -> tuple[str, ...]:
    """The ``stages`` parameter as ``PipelineConfig.stages`` (``none`` and empty entries
    dropped: ``['none']`` is no optional stage)."""
    return tuple(v for v in values if v.strip() not in ("", "none"))


class PlannerServer(Node):
    """Serves PlanToPose on ``~/plan``; publishes plans and markers (see module docs)."""

    def __init__(self, **kwargs: object) -> None:
        super().__init__("urplanner", **kwargs)
        p = params.declare(
            self, PARAMETERS, self._apply_parameters, applied="from the next request"
        )

        scene_robot = scene_with_robot(load_scene(p["scene"]), p["robot"], "")
        scene, text, self.robot_source = robot_description.resolve(
            self, scene_robot, p["robot_description"], p["robot_description_timeout"]
        )
        self.scene = scene
        self.base_frame = p["base_frame"] or scene.robot.base_frame
        self.joint_map = conversions.parse_joint_name_map([e for e in p["joint_name_map"] if e])
        self.reverse_map = {v: k for k, v in self.joint_map.items()}
        self.frames = conversions.parse_static_transforms([e for e in p["static_transforms"] if e])
        self.frames.setdefault(scene.frame_id, scene.base_T_world)
        self.resolver = FrameResolver(
            self.base_frame, self.frames, tf_buffer(self), p["tf_timeout"]
        )
        config = params.build(PipelineConfig, p, PARAMETERS, stages=pipeline_stages(p["stages"]))
        library = p["policy"] or str(models_dir() / "policies")
        policies = library if os.path.exists(library) else None
        # The live planner (urplanner_ros.scene_updates) keeps the scene as updated at
        # runtime and the policy library, in this process; requests on the scene the node
        # started with (no update applied, no library retrieval) go to the worker pool.
        # The workers load while this process builds and warms up its own pipeline.
        spec = PipelineSpec(p["scene"], policies, config, p["robot"], text)
        self.planner = PlannerPool(spec, p["workers"] or default_workers(), wait=False)
        try:
            self.live = scene_updates.live_planner(
                scene, policies, config, p, self.get_logger().info, self.get_logger().warning
            )
            self.live.pipeline.warm_up()
            self.planner.wait_ready()
        except BaseException:  # (a signal too: the node is not built, nothing closes it)
            self.planner.close()
            raise
        info = self.planner.info
        if info.content_hash != scene.content_hash:  # the same arguments, another scene
            self.planner.close()
            raise RuntimeError(
                f"the planner workers built scene hash {info.content_hash[:12]} with robot "
                f"{info.robot}, not {scene.content_hash[:12]} ({scene.robot.name})"
            )
        self.get_logger().debug(
            f"{self.planner.size} planner workers, warmed up in {info.warm_up * 1e3:.0f} ms"
        )
        for line in info.notes:
            self.get_logger().info(line)
        for name, why in info.skipped.items():
            if name in info.for_other_scenes:
                self.get_logger().info(f"policy {name} is for another workcell: {why}")
            else:
                self.get_logger().warning(f"policy {name} not used: {why}")
        self.description_note = ""
        trained = []
        if text and info.default_policy is None and policies is not None:
            library, _ = load_policy_library(policies)
            trained = [n for n, pol in library.items() if _fits(pol, scene_robot)]
        if trained:
            differences = robot_differences(scene_robot.robot, scene.robot)
            self.description_note = (
                f"the {self.robot_source} differs from the robot policy "
                f"{', '.join(sorted(trained))} was trained for "
                f"({'; '.join(differences) or 'robot model'}): learned planning disabled, "
                "planning with the fallback"
            )
            self.get_logger().warning(self.description_note)
        elif info.default_policy is None:
            self.get_logger().warning(
                f"no policy for scene '{scene.name}' in {library}: planning with the fallback"
            )

        self.stats = diagnostics.PlanStats()
        self.max_obstacles = int(p["max_obstacles"])
        self._restarts = diagnostics.CounterWindow(self.stats.window)
        self._state_lock = threading.Lock()
        self._latest_state: JointState | None = None
        self._plan_group = ReentrantCallbackGroup()
        self._io_group = MutuallyExclusiveCallbackGroup()
        self.create_subscription(
            JointState,
            "joint_states",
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
        # The plan services on a node of their own, with this node's service names (module
        # docs): its executor's wait set holds them alone.
        self.request_node = Node(
            f"{self.get_name()}_requests",
            namespace=self.get_namespace(),
            context=self.context,
            use_global_arguments=False,
            enable_rosout=False,
            start_parameter_services=False,
            parameter_overrides=[Parameter("start_type_description_service", value=False)],
        )
        requests = ReentrantCallbackGroup()
        # Deeper than the default 10, so a burst of concurrent clients queues, not drops.
        self.service = self.request_node.create_service(
            PlanToPose,
            self.resolve_service_name("~/plan"),
            self._on_plan,
            qos_profile=SERVICE_QOS,
            callback_group=requests,
        )
        self.cartesian_service = self.request_node.create_service(
            PlanCartesian,
            self.resolve_service_name("~/plan_cartesian"),
            self._on_plan_cartesian,
            qos_profile=SERVICE_QOS,
            callback_group=requests,
        )
        # Its own group on the multi-threaded executor: a long update (the build runs in
        # its callback, holding no lock requests need) delays neither plans nor the
        # parameter services; updates wait for each other.
        self.update_service = self.create_service(
            UpdateScene,
            "~/update_scene",
            self._on_update_scene,
            qos_profile=SERVICE_QOS,
            callback_group=MutuallyExclusiveCallbackGroup(),
        )
        # The scene's markers after an update, built once the answer has gone out (10,000
        # boxes take ~2 s of message construction), in a group of their own so that the
        # joint_states subscription does not wait for them.
        self._markers_scene: Scene | None = scene
        self._scene_markers_trigger = self.create_guard_condition(
            self._publish_scene_markers, callback_group=MutuallyExclusiveCallbackGroup()
        )
        self.move_action = MoveToPoseServer(
            self,
            scene.robot,
            self.answer,
            self.latest_state,
            self._state_q,
            ExecutionSettings(
                tolerances=params.build(Tolerances, p, PARAMETERS),
                start_delay=p["start_delay"],
                stop_deceleration_scaling=p["stop_deceleration_scaling"],
                state_timeout=p["state_timeout"],
                feedback_rate=p["feedback_rate"],
            ),
            p["command_topic"],
            self._plan_group,
        )
        self.diagnostics_pub = self.create_publisher(
            diagnostics.DiagnosticArray, diagnostics.TOPIC, 10
        )
        self.create_timer(
            p["diagnostics_period"], self._publish_diagnostics, callback_group=self._io_group
        )
        self._scene_markers = conversions.scene_markers(scene, self.base_frame).markers
        self.marker_pub.publish(MarkerArray(markers=self._scene_markers))
        # Answered plans go out from a thread of their own, not from an executor callback
        # (urplanner_ros.plan_publisher): the response does not wait for them.
        self._plan_publisher: PlanPublisher[JointTrajectory, tuple] = PlanPublisher(
            self.trajectory_pub.publish,
            lambda: self.trajectory_pub.get_subscription_count() > 0,
            self._publish_plan_markers,
            on_error=lambda exc: self.get_logger().warning(f"publishing a plan failed: {exc!r}"),
            name="urplanner_plans",
        )
        self.get_logger().info(
            f"serving scene '{scene.name}' (policy: {info.default_policy or 'none'}, "
            f"base frame {self.base_frame}, {self.planner.size} planner workers) on "
            f"{self.service.srv_name}"
        )

    def close(self) -> None:
        """Stop the plan publisher and the planner workers (also done by
        :meth:`destroy_node`)."""
        self._plan_publisher.close()
        self.live.close()
        self.planner.close()

    def nodes(self) -> tuple[Node, Node]:
        """This node and :attr:`request_node`: an executor that spins the planner spins
        both (:func:`serve` gives each an executor of its own)."""
        return self, self.request_node

    def destroy_node(self) -> None:
        """Stop serving requests, stop the planner workers, then destroy the node."""
        self.request_node.destroy_node()
        self.close()
        super().destroy_node()

    @property
    def default_policy(self) -> str | None:
        """The policy the workers plan with by default (``None``: the fallback alone)."""
        return self.planner.info.default_policy

    def _policy_note(self) -> str:
        """Why no learned policy plans ("" when one does)."""
        if self.default_policy is not None:
            return ""
        if self.description_note:
            return self.description_note
        why = "; ".join(self.planner.info.skipped.values())
        return "no learned policy for this robot and scene: fallback only" + (
            f" ({why})" if why else ""
        )

    def _publish_diagnostics(self) -> None:
        note = self._policy_note()
        pool = self.planner.status()
        requests, failed = self.stats.counts()
        live = self.live
        values = {
            "policy loaded": self.default_policy or "none",
            "robot": self.scene.robot.name,
            "robot source": self.robot_source,
            "scene version": live.version,
            "obstacles": live.scene.obstacles.count,
            **self.stats.values(),
            "planner workers": f"{pool.running} of {pool.size} ({pool.busy} planning)",
            "planner workers starting": pool.starting,
            "failed worker starts": pool.failed_starts,
            "requests waiting for a worker": pool.waiting,
            "worker restarts": pool.restarts,
        }
        if pool.last_failure:
            values["last worker failure"] = pool.last_failure
        if note:
            values["policy note"] = note
        level, message = diagnostics.planning_level(
            requests,
            failed,
            pool.running,
            pool.size,
            self._restarts.increase(pool.restarts),
            self.stats.window,
            note,
        )
        diagnostics.publish(
            self,
            self.diagnostics_pub,
            [
                diagnostics.status(
                    self,
                    "planning",
                    self.scene.robot.name,
                    level,
                    message or f"policy {self.default_policy}",
                    values,
                )
            ],
        )

    def _apply_parameters(self, changes: dict[str, params.ParamValue]) -> None:
        """The request defaults (``runtime`` parameters), from the next request on."""
        config = self.live.set_request_defaults(
            **params.field_values(PipelineConfig, changes, PARAMETERS)
        )
        self.planner.set_request_defaults(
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

    def latest_state(self) -> JointState | None:
        """The latest joint state message (``None`` before the first)."""
        with self._state_lock:
            return self._latest_state

    def _state_q(self, msg: JointState) -> np.ndarray:
        robot = self.scene.robot
        return conversions.joint_state_to_q(
            msg, robot.joint_names, self.joint_map, tuple(robot.locked_joints)
        )

    def _start_q(self, msg: JointState) -> np.ndarray:
        """The request's start state, else the latest joint_states, else the scene's."""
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
        self.answer(request, response)
        return response

    def answer(
        self,
        request: PlanToPose.Request | MoveToPose.Goal,
        response: PlanToPose.Response | MoveToPose.Result,
    ) -> tuple[np.ndarray | None, PlanningResponse]:
        """Plan a service request or action goal into its response (same fields); a plan
        also goes to ``~/planned_trajectory`` and the markers. Returns ``base_T_goal``
        (``None`` if unusable) and the pipeline's answer; never raises."""
        base_T_goal, result = self.plan(request)
        self._fill(result, response)
        if result.success:
            self._plan_publisher.add(response.trajectory, (result.tcp_path, base_T_goal))
        else:
            self.get_logger().info(
                f"request answered {errors.name(result.error_code)}: {result.message}"
            )
        return base_T_goal, result

    def plan(
        self, request: PlanToPose.Request | MoveToPose.Goal
    ) -> tuple[np.ndarray | None, PlanningResponse]:
        """``base_T_goal`` (``None`` if the goal is unusable) and the answer to a service
        request or action goal (same fields); never raises."""
        try:
            base_T_goal, result = self._plan(request)
        except conversions.ConversionError as exc:
            base_T_goal, result = None, PlanningResponse(exc.code, str(exc))
        except Exception as exc:  # the node must answer every request and keep serving
            self.get_logger().error(f"request failed: {traceback.format_exc()}")
            base_T_goal = None
            result = PlanningResponse(errors.FAILURE, f"internal error: {exc!r}")
        self.stats.add(
            float(result.planning_time),
            result.success,
            bool(result.used_fallback),
            f"{errors.name(result.error_code)}: {result.message}",
        )
        return base_T_goal, result

    def _plan(
        self, request: PlanToPose.Request | MoveToPose.Goal
    ) -> tuple[np.ndarray, PlanningResponse]:
        waypoints = list(getattr(request, "cartesian_waypoints", ()))
        if waypoints:
            base_T_goal, answer, version = self._cartesian(
                request.goal.header, request.start_state, waypoints, request.allowed_contacts,
                path_tolerance=request.position_tolerance,
                velocity_scaling=request.max_velocity_scaling_factor,
                acceleration_scaling=request.max_acceleration_scaling_factor,
                timeout=request.timeout,
            )  # fmt: skip
            robot = self.live.scene.robot
            return base_T_goal, cartesian_service.as_planning_response(answer, robot, version)
        q_goal = self._goal_q(request.goal_joint_state)
        if q_goal is None:
            base_T_goal = self.resolver.to_base(request.goal)
        else:
            base_T_goal = self.scene.robot.tcp_pose(q_goal)
        q_start = self._start_q(request.start_state)
        # The workers built the scene the node started with: they answer what the live
        # planner would answer with that scene's own pipeline (LivePlanner.route).
        planner = self.planner if self.live.route(request.policy).poolable else self.live
        result = planner.plan(
            PlanningRequest(
                base_T_goal=base_T_goal,
                q_start=q_start,
                policy=request.policy,
                velocity_scaling=request.max_velocity_scaling_factor,
                acceleration_scaling=request.max_acceleration_scaling_factor,
                position_tolerance=request.position_tolerance,
                orientation_tolerance=request.orientation_tolerance,
                timeout=request.timeout,
                q_goal=q_goal,
            )
        )
        return base_T_goal, result

    def _goal_q(self, msg: JointState) -> np.ndarray | None:
        """A joint-space goal's configuration (``None``: the message is empty, a pose
        goal); ConversionError (INVALID_GOAL_CONSTRAINTS) for names that do not match."""
        if not (msg.name or msg.position):
            return None
        robot = self.scene.robot
        return conversions.joint_state_to_q(
            msg, robot.joint_names, self.joint_map, tuple(robot.locked_joints),
            what="goal joint state", code=errors.INVALID_GOAL_CONSTRAINTS,
        )  # fmt: skip

    def _cartesian(
        self,
        header: Header,
        start_state: JointState,
        waypoints: list[Pose],
        allowed_contacts: Sequence[str],
        **settings: float | bool,
    ) -> tuple[np.ndarray, CartesianResponse, int]:
        """Plan a straight-line motion in the live scene's current state: the last
        waypoint (base frame), the core's answer and the scene version it was planned in.
        ``settings``: the request's other fields
        (:func:`~urplanner_ros.cartesian_service.cartesian_request`)."""
        poses = cartesian_service.waypoints_to_base(header, waypoints, self.resolver.to_base)
        request = cartesian_service.cartesian_request(
            poses, self._start_q(start_state), allowed_contacts, **settings
        )
        state = self.live.route("").state
        return poses[-1], state.pipeline.plan_cartesian(request), state.version

    def _on_plan_cartesian(
        self, request: PlanCartesian.Request, response: PlanCartesian.Response
    ) -> PlanCartesian.Response:
        """``~/plan_cartesian``: the achieved part of a straight-line tool motion (never
        raises: an unexpected error is answered FAILURE and the node keeps serving)."""
        try:
            base_T_goal, answer, version = self._cartesian(
                request.header, request.start_state, list(request.waypoints),
                request.allowed_contacts, max_step=request.max_step,
                jump_threshold=request.jump_threshold, path_tolerance=request.path_tolerance,
                avoid_collisions=request.avoid_collisions,
                velocity_scaling=request.max_velocity_scaling_factor,
                acceleration_scaling=request.max_acceleration_scaling_factor,
                timeout=request.timeout,
            )  # fmt: skip
        except conversions.ConversionError as exc:
            response.error_code, response.message = int(exc.code), str(exc)
            return response
        except Exception as exc:  # the node must answer every request and keep serving
            self.get_logger().error(f"Cartesian request failed: {traceback.format_exc()}")
            response.error_code, response.message = errors.FAILURE, f"internal error: {exc!r}"
            return response
        cartesian_service.fill(
            answer, response, self.base_frame, self.external_joint_names(), version
        )
        self.stats.add(
            float(answer.planning_time),
            answer.success,
            False,
            f"{errors.name(answer.error_code)}: {answer.message}",
        )
        if answer.trajectory is not None:
            path = cartesian_service.tcp_path(self.live.scene.robot, answer)
            self._plan_publisher.add(response.trajectory, (path, base_T_goal))
        return response

    def _on_update_scene(
        self, request: UpdateScene.Request, response: UpdateScene.Response
    ) -> UpdateScene.Response:
        """Obstacle updates between requests (:func:`urplanner_ros.scene_updates.handle`):
        the start state they must keep free is the latest joint_states (else the scene's
        start), the cap ``max_obstacles``; the log line is the answer's summary."""
        try:
            q_start = self._start_q(JointState())
        except conversions.ConversionError:
            q_start = None  # unusable joint states: the scene's start configuration
        scene_updates.handle(
            self.live,
            request,
            response,
            self.base_frame,
            self.frames,
            q_start,
            self.max_obstacles,
        )
        self.get_logger().info(response.message)
        if response.success and self.live.scene is not self._markers_scene:
            self._scene_markers_trigger.trigger()
        return response

    def _publish_scene_markers(self) -> None:
        """The current scene's markers on ``~/markers`` (after an update was answered)."""
        scene = self.live.scene
        if scene is self._markers_scene:
            return  # already published (updates in quick succession)
        self._scene_markers = conversions.scene_markers(scene, self.base_frame).markers
        self._markers_scene = scene
        self.marker_pub.publish(MarkerArray(markers=self._scene_markers))

    def external_joint_names(self) -> list[str]:
        """The robot's joints as the messages name them (``joint_name_map`` reversed)."""
        return [self.reverse_map.get(n, n) for n in self.scene.robot.joint_names]

    def _fill(
        self, result: PlanningResponse, response: PlanToPose.Response | MoveToPose.Result
    ) -> None:
        response.error_code = int(result.error_code)
        response.message = result.message
        response.planning_time = float(result.planning_time)
        response.policy_used = result.policy_used
        response.used_fallback = bool(result.used_fallback)
        response.scene_version = int(result.scene_version)
        if result.trajectory is not None:
            response.trajectory = conversions.trajectory_to_msg(
                result.trajectory, self.base_frame, self.external_joint_names()
            )
            response.path_length = float(result.path_length)
            response.min_clearance = float(result.min_clearance)
            response.position_error = float(result.position_error)
            response.orientation_error = float(result.orientation_error)

    def _publish_plan_markers(self, plan: tuple) -> None:
        """The scene with a plan's TCP path and goal on ``~/markers`` (latched), from the
        plan publisher's thread (at most every ``plan_publisher.MARKER_PERIOD`` s, the
        latest plan's)."""
        tcp_path, base_T_goal = plan
        markers = conversions.plan_markers(self.base_frame, tcp_path, base_T_goal)
        self.marker_pub.publish(MarkerArray(markers=self._scene_markers + markers))


def serve(node: PlannerServer) -> None:
    """Spin ``node`` on a :class:`PooledExecutor` of its ``threads`` and its
    :attr:`~PlannerServer.request_node` on another, in a thread, with the heap frozen
    (:func:`~urplanner_core.planning.pipeline.frozen_heap`), until shutdown. On the way out
    the callbacks still running (a plan, a scene update) get ``STOP_WAIT_S`` to finish; the
    node's clean-up then runs regardless (:mod:`urplanner_ros.shutdown` bounds the rest)."""
    threads = int(node.get_parameter("threads").value)
    executor = PooledExecutor(threads, context=node.context)
    requests = PooledExecutor(threads, context=node.context)
    failed: list[BaseException] = []

    def spin_requests() -> None:
        try:
            requests.spin()
        except BaseException as exc:  # noqa: BLE001 (re-raised by serve, as a spin's would be)
            failed.append(exc)
            executor.shutdown(timeout_sec=0.0)  # the node stops with it

    spinner = threading.Thread(target=spin_requests, name="urplanner_requests", daemon=True)
    try:
        executor.add_node(node)
        requests.add_node(node.request_node)
        with frozen_heap():
            spinner.start()
            executor.spin()
    finally:
        # Both at once: the callbacks still running get STOP_WAIT_S in all.
        stopper = threading.Thread(target=requests.shutdown, args=(STOP_WAIT_S,), daemon=True)
        stopper.start()
        executor.shutdown(timeout_sec=STOP_WAIT_S)
        stopper.join(STOP_WAIT_S)
        if spinner.ident is not None:  # a signal may come before it started
            spinner.join(STOP_WAIT_S)
    if failed:
        raise failed[0]


def main(args: list[str] | None = None) -> None:
    """Entry point of ``planner_server``."""
    shutdown.main(PlannerServer, args, run=serve)


if __name__ == "__main__":
    main()
