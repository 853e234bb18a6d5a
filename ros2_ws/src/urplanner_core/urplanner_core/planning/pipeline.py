"""The planner service's pipeline: validate → learned rollout → verify → retry → fallback.

One request goes through these stages, each with the MoveIt error code it can end in:

1. validation of the request (goal pose, scaling, tolerances, timeout, start state) and of
   the goal against the scene (reach, inside an obstacle) — no planning yet;
2. the policy's closed-loop rollouts in the parameterized space, in ``rollout_order``:
   by default μ(s) alone (``select="actor"``, what the paper's planner executes and the
   cheapest, ~0.3 ms a step), then APE2's hybrid action selection (``select="ape2"``,
   the best of the M×N+1 candidates by V_HPE, which reaches more goals at ~2× the cost),
   then up to ``retries`` seeded APE2 rollouts;
3. for each rollout, the terminal stage (:mod:`~urplanner_core.planning.terminal`): from
   where the policy stopped (within its training tolerance, or the capture radius) the TCP
   is servoed onto the goal to the request's tolerance (default 1 mm / 0.01 rad), each step
   checked in the parameterized space; then the greedy shortcut
   (:mod:`~urplanner_core.planning.shortcut`) straightens the path;
4. when the direct rollouts fail, further learned stages, each a rollout of the same
   policy kept inside its training distribution (``PipelineConfig.proxy``, ``via``,
   ``home``): toward the goal's *proxy* (the nearest pose of the space the policy was
   trained for; the terminal stage covers the rest), through the region's centre, and from
   the scene's start configuration after a straight joint line back to it, and after
   backing the TCP off along its tool axis (``retreat``);
5. the classical fallback, IK + OMPL RRTConnect, when every learned candidate failed;
6. for each candidate path: final pose within the request's tolerances, TOPP-RA timing
   within the scaled limits, then the exact check (pinocchio + coal, real boxes) of the
   *timed samples* — the spline the controller will follow, not only the planner's
   waypoints. A shortcut path that fails timing or the exact check is replaced by its
   unshortened path. The first candidate that passes is the answer.

The request tolerances are the service's (``PipelineConfig.position_tolerance``, default
1 mm, down to ``min_position_tolerance`` 0.1 mm; the same for orientation, 0.01 rad down to
0.001 rad). The scene's ``tolerances`` are the policy's training target (its reach
radius), not the service's.

The pipeline never returns a trajectory that the exact check finds in contact or that
leaves the joint limits. It is safe to call from several threads at once: rollouts and
timing keep their state per call, the exact checker keeps its work data per thread, and
the OMPL fallback runs under a lock (OMPL seeds one process-wide generator).
"""

from __future__ import annotations

import contextlib
import dataclasses
import gc
import math
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from urplanner_core.agents.policy import Policy, PolicyError, load_policy
from urplanner_core.clearance import ExactClearance
from urplanner_core.env.space import densify, in_collision
from urplanner_core.geometry.pose import rotation_angle
from urplanner_core.planning import errors, interface
from urplanner_core.planning.learned import LearnedPlanner
from urplanner_core.planning.ompl_planner import OmplConfig, OmplPlanner
from urplanner_core.planning.path import JointPath
from urplanner_core.planning.shortcut import SegmentChecker, ShortcutConfig, shortcut
from urplanner_core.planning.terminal import TerminalConfig, terminal_stage
from urplanner_core.planning.timing import (
    TimedTrajectory,
    TimingConfig,
    TimingError,
    time_parameterize,
)
from urplanner_core.scene.goals import GoalCheck
from urplanner_core.scene.scene import Scene
from urplanner_core.verify import new_exact_clearance

FALLBACK_NAME = "rrtconnect"

#: The :class:`PipelineConfig` fields a request's zero fields resolve to and the bounds it
#: is checked against; :meth:`PlanningPipeline.set_request_defaults` may change them.
REQUEST_DEFAULTS = (
    "velocity_scaling",
    "acceleration_scaling",
    "timeout",
    "position_tolerance",
    "orientation_tolerance",
    "min_position_tolerance",
    "min_orientation_tolerance",
)


@dataclass(frozen=True)
class PipelineConfig:
    """Settings of :class:`PlanningPipeline` (the ROS parameters build the same dataclass).

    Attributes:
        velocity_scaling: default fraction of the URDF velocity limits (MoveIt's 0.25).
        acceleration_scaling: default fraction of the spec's acceleration limits (0.25).
        min_scaling: smallest scaling a request may ask for; below it a trajectory takes
            more than 100× its full-speed time, which is nearly always a unit mistake.
        timeout: default wall-clock budget of one request (s).
        rollout_order: the first rollouts, ``"actor"`` (μ(s)) and/or ``"ape2"`` (V_HPE
            selection), in the order tried.
        retries: extra seeded APE2 rollouts after the ``rollout_order`` ones fail.
        seed: seeds the retries (``seed + i``) when the caller passes no generator.
        fallback: use IK + OMPL RRTConnect when every rollout fails.
        fallback_time_limit: RRTConnect's search budget (s), within the request's timeout.
        exact_step: largest joint step (rad) between configurations of the exact check.
        max_joint_step: waypoints are densified to this joint step (rad) before the spline
            of the time parameterization, keeping it near the checked straight lines.
        sample_period: spacing of the trajectory points (s). Each point carries TOPP-RA's
            exact position, velocity and acceleration, which joint_trajectory_controller
            interpolates with splines; 0.05 s keeps the chord between points within ~1.5 mrad
            of the timed spline at the default scaling (~1.5 mm at 1 m; the safety offset is
            5 cm; MoveIt's TOTG resamples at 0.1 s),
            and the exact check verifies the points densified along those chords.
        tcp_step: densification (rad) of the TCP path length.
        grid_per_knot: TOPP-RA grid points per spline segment (2: ~3 % longer trajectories
            than 4 at half the timing cost; the result is scaled into the limits either way).
        corner_span: the spline is densified at ``max_joint_step`` only this far (rad)
            around each waypoint, 4× coarser in the middle of long straight segments
            (:class:`~urplanner_core.planning.timing.TimingConfig`); ``None`` everywhere.
            Shortcut paths are a few long segments: same durations and deviation from the
            checked lines, ~2× less timing cost.
        position_tolerance: default final TCP position tolerance of a request (m); MoveIt's
            default goal tolerance is the same 1 mm.
        orientation_tolerance: default final rotation tolerance of a request (rad).
        min_position_tolerance, min_orientation_tolerance: the tightest a request may ask
            for (m, rad); tighter is INVALID_GOAL_CONSTRAINTS (below the numerical
            resolution the timing and the controller keep).
        terminal: the terminal stage after each rollout (its ``capture_radius`` also sets
            how close a rollout that does not reach must come to be finished by it).
        shortcut: shortcut the learned paths before timing.
        shortcut_config: the shortcut's settings.
        via: after the direct rollouts fail, try two learned legs through the target
            region's centre (its nominal orientation): from the start to the centre, and from
            where that leg stopped to the goal. Both legs are rollouts of the same policy
            (trained from the scene's start and from goal configurations), so a start or a
            goal the policy does not reach directly can still be answered by it; the
            shortcut then removes the detour where it can.
        proxy: a goal outside the space the policy was trained for (the target region
            grown by the policy's ``goal_margin``, orientations within
            ``orientation_range``) is first approached through its *proxy*, the nearest pose
            of that space (position clamped into the grown region, roll/pitch/yaw relative
            to the region's orientation clamped into the range): the rollout stays in its
            training distribution, and the terminal stage covers the rest (a wrist turn, a
            few centimetres), its capture radius widened by the proxy's offset. Tried after
            the direct rollouts, before ``via`` (whose last leg then aims at the proxy).
        nominal: after ``proxy``, a goal turned away from the region's nominal
            orientation is also approached through the pose at the same (clamped) position
            with the nominal orientation, and the terminal stage turns the wrist the rest
            of the way. The nominal orientation is where every policy's goals centre (a
            policy saved for a wider orientation range than its network learned, or one
            whose rollouts toward a turned goal collide, still reaches it upright).
        home: last learned stage: a straight joint line from the start to the scene's start
            configuration (checked like every step) and the policy's rollouts from there,
            the state every policy is trained from. Answers starts the policy does not
            reach from (a changed cell, a start far from any trained one). When that line
            is blocked, the flange joint alone is turned to its home value instead (a start
            that the terminal stage's unwind left a full turn from where rollouts go).
        servo_radius: after the direct rollouts, a goal within this distance (m) of the
            start's TCP is tried by the terminal stage's checked servo from the start itself
            (a short move, e.g. toward a basket that moved a few centimetres, or out of a
            start beside a wall that the rollouts' first steps collide from); 0 = never.
        retreat: after ``home``: the TCP first backs off along its tool axis by each of
            ``retreat_distances`` (the way a grasp is left: up, for a top-down grasp), with
            the terminal stage's checked servo, and the policy's rollouts start from there.
            Answers starts next to an obstacle (the end of a previous plan at a goal beside
            a wall), where the first step of a rollout enters the expanded box.
        retreat_distances: the back-off distances tried (m).
        proxy_max_offset: a proxy farther than this from the goal (m) is not tried.
        learned_budget: with the fallback on, the learned stages start no rollout after
            this many seconds of the request (s), so the fallback keeps the rest of the
            timeout (a goal no learned stage reaches still gets RRTConnect's answer); with
            the fallback off they may use the whole timeout.
    """

    velocity_scaling: float = 0.25
    acceleration_scaling: float = 0.25
    min_scaling: float = 0.01
    timeout: float = 5.0
    rollout_order: tuple[str, ...] = ("actor", "ape2")
    retries: int = 3
    seed: int = 0
    fallback: bool = True
    fallback_time_limit: float = 2.0
    exact_step: float = 0.02
    max_joint_step: float = 0.05
    sample_period: float = 0.05
    tcp_step: float = 0.01
    grid_per_knot: int = 2
    corner_span: float | None = 0.15
    position_tolerance: float = 1e-3
    orientation_tolerance: float = 0.01
    min_position_tolerance: float = 1e-4
    min_orientation_tolerance: float = 1e-3
    terminal: TerminalConfig = field(default_factory=TerminalConfig)
    shortcut: bool = True
    shortcut_config: ShortcutConfig = field(default_factory=ShortcutConfig)
    via: bool = True
    proxy: bool = True
    nominal: bool = True
    home: bool = True
    servo_radius: float = 0.15
    retreat: bool = True
    retreat_distances: tuple[float, ...] = (0.05, 0.1)
    proxy_max_offset: float = 0.15
    learned_budget: float = 2.0

    def __post_init__(self) -> None:
        if self.servo_radius < 0 or min(self.retreat_distances, default=1.0) <= 0:
            raise ValueError("PipelineConfig: servo_radius >= 0 and retreat_distances > 0")
        if self.proxy_max_offset < 0 or self.learned_budget <= 0:
            raise ValueError("PipelineConfig: proxy_max_offset >= 0 and learned_budget > 0")
        if not 0.0 < self.min_scaling <= 1.0:
            raise ValueError("PipelineConfig: min_scaling must be in (0, 1]")
        for label in ("velocity_scaling", "acceleration_scaling"):
            if not self.min_scaling <= getattr(self, label) <= 1.0:
                raise ValueError(f"PipelineConfig: {label} must be in [min_scaling, 1]")
        if self.timeout <= 0 or self.fallback_time_limit <= 0:
            raise ValueError("PipelineConfig: timeout and fallback_time_limit must be > 0")
        if not self.rollout_order or not set(self.rollout_order) <= {"actor", "ape2"}:
            raise ValueError("PipelineConfig: rollout_order must list 'actor' and/or 'ape2'")
        if self.retries < 0:
            raise ValueError("PipelineConfig: retries must be >= 0")
        if min(self.exact_step, self.max_joint_step, self.sample_period, self.tcp_step) <= 0:
            raise ValueError("PipelineConfig: steps and sample_period must be > 0")
        for label in ("position", "orientation"):
            low = getattr(self, f"min_{label}_tolerance")
            if not 0.0 < low <= getattr(self, f"{label}_tolerance"):
                raise ValueError(
                    f"PipelineConfig: 0 < min_{label}_tolerance <= {label}_tolerance needed"
                )

    @property
    def timing(self) -> TimingConfig:
        """The time parameterization settings these fields imply."""
        return TimingConfig(
            sample_period=self.sample_period,
            densify_step=self.max_joint_step,
            grid_per_knot=self.grid_per_knot,
            corner_span=self.corner_span,
        )


@dataclass(frozen=True)
class PlanningRequest:
    """One planning query, already in the robot base frame and joint order.

    Attributes:
        base_T_goal: ``(4, 4)`` goal TCP pose in the robot base frame.
        q_start: ``(dof,)`` start configuration (rad).
        policy: policy name ("" = the one trained for the scene).
        velocity_scaling, acceleration_scaling: fractions of the limits (0 = default).
        position_tolerance: allowed final TCP position error (m; 0 = the pipeline's
            default, 1 mm).
        orientation_tolerance: allowed final rotation angle to the goal (rad; 0 = the
            pipeline's default, 0.01 rad).
        timeout: wall-clock budget (s; 0 = default).
    """

    base_T_goal: np.ndarray
    q_start: np.ndarray
    policy: str = ""
    velocity_scaling: float = 0.0
    acceleration_scaling: float = 0.0
    position_tolerance: float = 0.0
    orientation_tolerance: float = 0.0
    timeout: float = 0.0


@dataclass(frozen=True)
class PlanningResponse:
    """The answer to a :class:`PlanningRequest`.

    Attributes:
        error_code: a MoveIt error code (:mod:`urplanner_core.planning.errors`).
        message: why it failed, or notes on success (e.g. the fallback's reason).
        trajectory: the timed trajectory, ``None`` on failure.
        path: the planner's geometric path, ``None`` on failure.
        planning_time: wall time of the request (s).
        path_length: TCP path length of the trajectory (m).
        min_clearance: exact minimum robot-obstacle distance along the trajectory (m).
        position_error, orientation_error: measured at the last point (m, rad).
        policy_used: policy of the learned rollout, or ``rrtconnect`` for the fallback.
        used_fallback: the classical fallback produced the trajectory.
        attempts: one line per candidate tried, with its outcome.
        tcp_path: ``(N, 3)`` TCP positions along the trajectory (base frame, m), the
            polyline ``path_length`` measures; ``None`` on failure.
        unshortened_length: TCP length (m) of the learned path before the shortcut
            (densified waypoints; NaN for the fallback or without a shortcut).
        scene_version: version of the live scene the answer was planned and checked in
            (:class:`~urplanner_core.library.live.LivePlanner` sets it; 0 otherwise: the
            scene a pipeline was built for).
    """

    error_code: int
    message: str
    trajectory: TimedTrajectory | None = None
    path: JointPath | None = None
    planning_time: float = 0.0
    path_length: float = math.nan
    min_clearance: float = math.nan
    position_error: float = math.nan
    orientation_error: float = math.nan
    policy_used: str = ""
    used_fallback: bool = False
    attempts: tuple[str, ...] = ()
    tcp_path: np.ndarray | None = None
    unshortened_length: float = math.nan
    scene_version: int = 0

    @property
    def success(self) -> bool:
        """A verified trajectory was produced."""
        return self.error_code == errors.SUCCESS


class _Rejected(Exception):
    """A request is answered with ``code`` before any planning."""

    def __init__(self, code: int, message: str) -> None:
        super().__init__(message)
        self.code = code


@dataclass(frozen=True)
class _Resolved:
    """A validated request with its defaults filled in."""

    base_T_goal: np.ndarray
    q_start: np.ndarray
    velocity_scaling: float
    acceleration_scaling: float
    position_tolerance: float
    orientation_tolerance: float
    timeout: float


@dataclass(frozen=True)
class _Clearance:
    """Exact check of a timed trajectory: minimum distance (m), its time (s), the pair."""

    min_distance: float
    time: float
    link: str
    obstacle: str


@contextmanager
def frozen_heap() -> Iterator[None]:
    """Keep the objects alive on entry out of the garbage collector's scans while the block
    runs (``gc.freeze``), as a long-running planner should.

    A process holding torch, numba, pinocchio and OMPL has a large heap; a full collection
    of it stalls the request that triggers it by ~0.2 s on this machine (seen as one
    200 ms timing call in 30). Frozen, collections only scan what requests allocate. The
    heap is unfrozen on exit, so it can be torn down normally.
    """
    gc.collect()
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()


def with_request_defaults(config: PipelineConfig, **values: float) -> PipelineConfig:
    """``config`` with some :data:`REQUEST_DEFAULTS` replaced, validated as
    :class:`PipelineConfig` does (``ValueError`` names what is wrong)."""
    unknown = sorted(set(values) - set(REQUEST_DEFAULTS))
    if unknown:
        raise ValueError(f"set_request_defaults: not a request default: {', '.join(unknown)}")
    return dataclasses.replace(config, **values)


def load_policy_library(source: str | Path) -> tuple[dict[str, Policy], dict[str, str]]:
    """Policies of a ``.pt`` file or of every ``*.pt`` in a folder, by file stem.

    Returns the loaded policies and, for files that failed to load, the reason.
    """
    source = Path(source)
    files = sorted(source.glob("*.pt")) if source.is_dir() else [source]
    loaded: dict[str, Policy] = {}
    skipped: dict[str, str] = {}
    for path in files:
        try:
            loaded[path.stem] = load_policy(path)
        except PolicyError as exc:
            skipped[path.stem] = str(exc)
    return loaded, skipped


class PlanningPipeline:
    """Plans verified, timed trajectories in one scene (see the module docstring).

    Args:
        scene: the workcell.
        policies: policies by name, a policy file or library folder, or ``None`` (the
            fallback alone).
        config: settings.
    """

    def __init__(
        self,
        scene: Scene,
        policies: Mapping[str, Policy] | str | Path | None = None,
        config: PipelineConfig | None = None,
    ) -> None:
        self.scene = scene
        self.config = config or PipelineConfig()
        self.skipped: dict[str, str] = {}
        if policies is None:
            self.policies: dict[str, Policy] = {}
        elif isinstance(policies, str | Path):
            self.policies, self.skipped = load_policy_library(policies)
        else:
            self.policies = dict(policies)
        self._planners: dict[str, tuple[LearnedPlanner, LearnedPlanner]] = {}
        #: Policies that loaded fine but belong to another robot or scene (a library
        #: folder holds one per workcell): skipped, without being an error.
        self.for_other_scenes: set[str] = set()
        for name, policy in self.policies.items():
            try:
                policy.check_scene(scene)
            except PolicyError as exc:
                self.skipped[name] = str(exc)
                self.for_other_scenes.add(name)
                continue
            capture = self.config.terminal.capture_radius
            self._planners[name] = (
                LearnedPlanner(policy, select="actor", capture_radius=capture),
                LearnedPlanner(policy, select="ape2", capture_radius=capture),
            )
        self.default_policy = self._pick_default()
        self._fallback = OmplPlanner(
            OmplConfig(algorithm="rrtconnect", time_limit=self.config.fallback_time_limit)
        )
        self._fallback_lock = threading.Lock()
        # Shared by the request threads: its work data is per thread.
        self._exact: ExactClearance = new_exact_clearance(scene)
        #: The goal acceptance rule the trainer samples its goals through as well.
        self.goal_check = GoalCheck(scene)
        self._segments = SegmentChecker(scene)

    def set_request_defaults(self, **values: float) -> PipelineConfig:
        """Replace some of the :data:`REQUEST_DEFAULTS` (validated as :class:`PipelineConfig`
        does: ``ValueError``, nothing changed); returns the new config.

        Safe while requests run: only the validation reads these fields, from the one
        config it takes at the start of a request, so a request in flight finishes with
        the values it started with and the next one gets the new ones.
        """
        self.config = with_request_defaults(self.config, **values)
        return self.config

    def warm_up(self) -> float:
        """Run every compiled and cached stage once (collision kernel, rollout step, timing,
        exact check), so the first request does not pay for loading them; returns the
        seconds it took. Plans nothing and changes no state."""
        t0 = time.perf_counter()
        robot = self.scene.robot
        q = self.scene.start_configuration
        self._segments.segments_free(q, q[None], self.config.shortcut_config.check_step)
        for actor, _ in self._planners.values():
            actor.plan(self.scene, robot.tcp_pose(q), q, np.random.default_rng(0), 0.5)
            break
        step = np.where(q + 0.01 <= robot.upper, 0.01, -0.01)
        with contextlib.suppress(TimingError):
            trajectory = time_parameterize(
                robot, np.stack([q, q + step]), 0.25, 0.25, self.config.timing
            )
            self._check(trajectory)
        return time.perf_counter() - t0

    def _pick_default(self) -> str | None:
        """The policy trained for this scene: the one named after it, else ``default``,
        else the first by name."""
        usable = sorted(self._planners)
        for name in (self.scene.name, "default"):
            if name in usable:
                return name
        return usable[0] if usable else None

    # -- validation ----------------------------------------------------------------------

    def _resolve(self, request: PlanningRequest) -> _Resolved:
        cfg, scene, robot = self.config, self.scene, self.scene.robot
        goal = np.asarray(request.base_T_goal, dtype=float)
        if goal.shape != (4, 4):
            raise _Rejected(
                errors.INVALID_GOAL_CONSTRAINTS, f"goal pose must be 4x4, not {goal.shape}"
            )
        if not np.all(np.isfinite(goal)):
            raise _Rejected(errors.INVALID_GOAL_CONSTRAINTS, "goal pose has NaN or inf entries")
        rot = goal[:3, :3]
        if (
            np.abs(rot.T @ rot - np.eye(3)).max() > 1e-6
            or np.linalg.det(rot) < 0
            or np.abs(goal[3] - [0, 0, 0, 1]).max() > 1e-12
        ):
            raise _Rejected(
                errors.INVALID_GOAL_CONSTRAINTS, "goal orientation is not a proper rotation"
            )

        def scaling(value: float, default: float, label: str) -> float:
            if value == 0.0:
                return default
            if not cfg.min_scaling <= value <= 1.0:
                raise _Rejected(
                    errors.INVALID_GOAL_CONSTRAINTS,
                    f"{label} {value:g} is outside [{cfg.min_scaling:g}, 1] (a fraction of the "
                    "limits; 0 selects the default)",
                )
            return float(value)

        def nonnegative(value: float, default: float, label: str, unit: str) -> float:
            if not (math.isfinite(value) and value >= 0.0):
                raise _Rejected(
                    errors.INVALID_GOAL_CONSTRAINTS,
                    f"{label} must be a finite number >= 0 {unit}, got {value}",
                )
            return float(value) if value > 0.0 else default

        vel = scaling(
            request.velocity_scaling, cfg.velocity_scaling, "max_velocity_scaling_factor"
        )
        acc = scaling(
            request.acceleration_scaling,
            cfg.acceleration_scaling,
            "max_acceleration_scaling_factor",
        )
        pos_tol = nonnegative(
            request.position_tolerance, cfg.position_tolerance, "position_tolerance", "m"
        )
        rot_tol = nonnegative(
            request.orientation_tolerance,
            cfg.orientation_tolerance,
            "orientation_tolerance",
            "rad",
        )
        for value, low, label, unit in (
            (pos_tol, cfg.min_position_tolerance, "position_tolerance", "m"),
            (rot_tol, cfg.min_orientation_tolerance, "orientation_tolerance", "rad"),
        ):
            if value < low:
                raise _Rejected(
                    errors.INVALID_GOAL_CONSTRAINTS,
                    f"{label} {value:g} {unit} is below the smallest the planner reaches "
                    f"reliably, {low:g} {unit}",
                )
        timeout = nonnegative(request.timeout, cfg.timeout, "timeout", "s")

        q = np.asarray(request.q_start, dtype=float)
        if q.shape != (robot.dof,) or not np.all(np.isfinite(q)):
            raise _Rejected(
                errors.INVALID_ROBOT_STATE,
                f"start state must be {robot.dof} finite joint positions, got shape {q.shape}",
            )
        outside = np.flatnonzero((q < robot.lower - 1e-9) | (q > robot.upper + 1e-9))
        if outside.size:
            j = int(outside[0])
            raise _Rejected(
                errors.START_STATE_INVALID,
                f"start state: {robot.joint_names[j]} = {q[j]:.4f} rad is outside its limits "
                f"[{robot.lower[j]:.4f}, {robot.upper[j]:.4f}]",
            )
        if in_collision(scene, q[None])[0]:
            dist = float(self._exact.distances(q[None]).min())
            raise _Rejected(
                errors.START_STATE_IN_COLLISION,
                "start state overlaps an obstacle expanded by the safety margin a_r + a_o "
                f"(exact clearance {dist:.4f} m)",
            )
        dist = float(self._exact.distances(q[None]).min())
        if dist <= 0.0:
            raise _Rejected(
                errors.START_STATE_IN_COLLISION,
                f"start state is in contact with an obstacle (exact distance {dist:.4f} m)",
            )

        refusal = self.goal_check.refusal(goal[:3, 3], pos_tol)
        if refusal is not None:
            code = errors.NO_IK_SOLUTION if refusal.kind == "reach" else errors.GOAL_IN_COLLISION
            raise _Rejected(code, refusal.message)
        return _Resolved(goal, q, vel, acc, pos_tol, rot_tol, timeout)

    # -- planning ------------------------------------------------------------------------

    def plan(
        self, request: PlanningRequest, rng: np.random.Generator | None = None
    ) -> PlanningResponse:
        """Answer one request (see the module docstring for the stages).

        ``rng`` drives the first rollout and the fallback; the retries use
        ``config.seed + i`` so a failing goal is retried the same way every time.
        """
        t0 = time.perf_counter()
        rng = rng if rng is not None else np.random.default_rng(self.config.seed)

        def answer(code: int, message: str, attempts: tuple[str, ...] = ()) -> PlanningResponse:
            return PlanningResponse(
                code, message, planning_time=time.perf_counter() - t0, attempts=attempts
            )

        try:
            req = self._resolve(request)
        except _Rejected as exc:
            return answer(exc.code, str(exc))

        if request.policy:
            if request.policy not in self.policies:
                known = ", ".join(sorted(self._planners)) or "none"
                return answer(
                    errors.PLANNING_FAILED,
                    f"unknown policy '{request.policy}' (policies for this scene: {known})",
                )
            if request.policy not in self._planners:
                return answer(errors.PLANNING_FAILED, self.skipped[request.policy])
        policy = request.policy or self.default_policy
        deadline = t0 + req.timeout
        # The learned stages stop starting rollouts after ``learned_budget`` when the
        # fallback is on, so it keeps the rest of the timeout.
        learned = deadline
        if self.config.fallback:
            learned = min(deadline, t0 + self.config.learned_budget)
        attempts: list[str] = []
        if policy is None:
            attempts.append("learned: no policy trained for this scene")
        else:
            actor, ape2 = self._planners[policy]
            by_name = {"actor": actor, "ape2": ape2}
            rollouts = [(by_name[name], rng) for name in self.config.rollout_order] + [
                (ape2, np.random.default_rng(self.config.seed + i))
                for i in range(self.config.retries)
            ]
            for planner, planner_rng in rollouts:
                left = learned - time.perf_counter()
                if left <= 0:
                    break
                result = planner.plan(self.scene, req.base_T_goal, req.q_start, planner_rng, left)
                done = self._finish(result, req, planner.name, attempts, t0, policy, False)
                if done is not None:
                    return done
            firsts = rollouts[: len(self.config.rollout_order)]
            servo = self._servo(req)
            if servo is not None:
                wide = dataclasses.replace(
                    self.config.terminal, capture_radius=self.config.servo_radius
                )
                label = f"{actor.name}+servo"
                done = self._finish(servo, req, label, attempts, t0, policy, False, wide)
                if done is not None:
                    return done
            proxy = self.proxy_goal(policy, req.base_T_goal) if self.config.proxy else None
            terminal = self._terminal_for(proxy, req.base_T_goal)
            target = req.base_T_goal if proxy is None else proxy
            # The later learned stages: each a way of calling the same rollouts, tried in
            # this order with each first planner; ``None`` skips the rest of a stage.
            upright = self.nominal_goal(policy, req.base_T_goal) if self.config.nominal else None
            # (label, stage, the terminal stage's settings for its rollouts)
            stages: list[
                tuple[str, Callable[..., interface.PlanResult | None], TerminalConfig]
            ] = []
            if proxy is not None:
                stages.append(("proxy", lambda pl, r: pl.plan(
                    self.scene, proxy, req.q_start, r, learned - time.perf_counter()), terminal))
            aims = [("", target, terminal)]
            if upright is not None:
                aims.append(("+nominal", upright, self._terminal_for(upright, req.base_T_goal)))
                stages.append(("nominal", lambda pl, r: pl.plan(
                    self.scene, upright, req.q_start, r, learned - time.perf_counter()),
                    aims[-1][2]))
            for tag, aim, finish in aims:
                if self.config.via:
                    stages.append((f"via{tag}", lambda pl, r, a=aim: self._via(
                        pl, req, a, r, learned), finish))
                if self.config.home:
                    stages.append((f"home{tag}", lambda pl, r, a=aim: self._home(
                        pl, req, a, r, learned), finish))
                if self.config.retreat:
                    for distance in self.config.retreat_distances:
                        stages.append((f"retreat{tag}", lambda pl, r, d=distance, a=aim: (
                            self._retreat(pl, req, a, r, learned, d)), finish))
            for suffix, stage, finish in stages:
                for planner, planner_rng in firsts:
                    if time.perf_counter() >= learned:
                        break
                    result = stage(planner, planner_rng)
                    if result is None:
                        break
                    label = f"{planner.name}+{suffix}"
                    done = self._finish(
                        result, req, label, attempts, t0, policy, False, finish
                    )
                    if done is not None:
                        return done
            if learned < deadline and time.perf_counter() >= learned:
                attempts.append(
                    f"learned: stopped at its {self.config.learned_budget:g} s budget"
                )

        last_status = interface.PlanStatus.PLANNING_FAILED
        if self.config.fallback and time.perf_counter() < deadline:
            with self._fallback_lock:
                left = deadline - time.perf_counter()
                result = self._fallback.plan(self.scene, req.base_T_goal, req.q_start, rng, left)
            last_status = result.status
            done = self._finish(result, req, FALLBACK_NAME, attempts, t0, FALLBACK_NAME, True)
            if done is not None:
                return done
        elif not self.config.fallback:
            attempts.append("fallback: disabled")

        summary = "; ".join(attempts)
        if time.perf_counter() >= deadline:
            return answer(
                errors.TIMED_OUT,
                f"no verified trajectory within {req.timeout:g} s: {summary}",
                tuple(attempts),
            )
        code = (
            errors.NO_IK_SOLUTION
            if last_status == interface.PlanStatus.NO_IK_SOLUTION
            else errors.PLANNING_FAILED
        )
        return answer(code, f"no verified trajectory: {summary}", tuple(attempts))

    def proxy_goal(self, policy: str, base_T_goal: np.ndarray) -> np.ndarray | None:
        """``(4, 4)`` the nearest goal of the space ``policy`` was trained for (base frame;
        see ``PipelineConfig.proxy``), or ``None`` when ``base_T_goal`` lies in that space
        or its proxy is more than ``proxy_max_offset`` away."""
        scene = self.scene
        region = scene.target_region
        calls = self.policies[policy].metadata.get("calls")
        margin = float(calls.get("goal_margin", 0.0)) if isinstance(calls, dict) else 0.0
        world_T_goal = np.linalg.inv(scene.base_T_world) @ np.asarray(base_T_goal, float)
        position = world_T_goal[:3, 3]
        half = 0.5 * region.size + margin
        clamped = np.clip(position, region.center - half, region.center + half)
        relative = Rotation.from_matrix(region.rotation.T @ world_T_goal[:3, :3])
        rpy = relative.as_euler("xyz")
        limit = region.orientation_range
        bounded = np.clip(rpy, -limit, limit)
        offset = float(np.linalg.norm(clamped - position))
        if offset < 1e-9 and np.abs(rpy - bounded).max() < 1e-9:
            return None
        if offset > self.config.proxy_max_offset:
            return None
        rotation = region.rotation @ Rotation.from_euler("xyz", bounded).as_matrix()
        return scene.goal_in_base(clamped, rotation)

    def nominal_goal(self, policy: str, base_T_goal: np.ndarray) -> np.ndarray | None:
        """``(4, 4)`` the goal's position (clamped like its proxy's) with the region's
        nominal orientation (see ``PipelineConfig.nominal``), or ``None`` when the goal
        has that orientation already, its proxy does, or it is more than
        ``proxy_max_offset`` away."""
        scene = self.scene
        region = scene.target_region
        world_T_goal = np.linalg.inv(scene.base_T_world) @ np.asarray(base_T_goal, float)
        if rotation_angle(world_T_goal[:3, :3], region.rotation) < 1e-6:
            return None
        proxy = self.proxy_goal(policy, base_T_goal)
        base_T_position = np.asarray(base_T_goal, float) if proxy is None else proxy
        world_T_position = np.linalg.inv(scene.base_T_world) @ base_T_position
        if proxy is not None and rotation_angle(world_T_position[:3, :3], region.rotation) < 1e-6:
            return None  # the proxy is upright already
        position = world_T_position[:3, 3]
        if float(np.linalg.norm(position - world_T_goal[:3, 3])) > self.config.proxy_max_offset:
            return None
        return scene.goal_in_base(position, region.rotation)

    def _terminal_for(self, proxy: np.ndarray | None, base_T_goal: np.ndarray) -> TerminalConfig:
        """The terminal stage's settings for rollouts aimed at ``proxy`` (``None``: the
        goal itself): the capture radius grows by the proxy's distance to the goal."""
        cfg = self.config.terminal
        if proxy is None:
            return cfg
        offset = float(np.linalg.norm(proxy[:3, 3] - np.asarray(base_T_goal)[:3, 3]))
        return dataclasses.replace(cfg, capture_radius=cfg.capture_radius + offset)

    def _home(
        self,
        planner: LearnedPlanner,
        req: _Resolved,
        target: np.ndarray,
        rng: np.random.Generator,
        deadline: float,
    ) -> interface.PlanResult | None:
        """A joint line from the start to the scene's start configuration (or, blocked, of
        the flange joint alone to its home value), then a rollout of ``planner`` to
        ``target`` (see ``PipelineConfig.home``); ``None`` when the start is there already
        or both lines are blocked."""
        t0 = time.perf_counter()
        home = self.scene.start_configuration
        step = self.config.shortcut_config.check_step
        if not self._segments.segments_free(req.q_start, home[None], step)[0]:
            # Blocked: the flange joint alone turned to its home value (a start the
            # terminal stage's unwind left a turn away from where rollouts arrive).
            home = req.q_start.copy()
            home[-1] = self.scene.start_configuration[-1]
            if not self._segments.segments_free(req.q_start, home[None], step)[0]:
                return None
        if np.abs(req.q_start - home).max() < 1e-3:
            return None
        leg = planner.plan(self.scene, target, home, rng, max(deadline - t0, 1e-3))
        if leg.path is None:
            message = f"rollout from the scene's start: {leg.message}"
            return interface.PlanResult(
                None, message, time.perf_counter() - t0, interface.PlanStatus.PLANNING_FAILED
            )
        elapsed = time.perf_counter() - t0
        joined = np.vstack([req.q_start[None], leg.path.positions])
        path = JointPath(leg.path.joint_names, joined, f"{planner.name}+home", elapsed)
        return interface.PlanResult(path, "", elapsed)

    def _servo(self, req: _Resolved) -> interface.PlanResult | None:
        """The start alone as a "rollout" for the terminal stage to finish, when the goal is
        within ``servo_radius`` of the start's TCP (``None`` otherwise); ``_finish`` runs
        the servo with its capture radius widened to that distance."""
        radius = self.config.servo_radius
        if radius <= 0:
            return None
        tcp = self.scene.robot.tcp_pose(req.q_start)[:3, 3]
        gap = float(np.linalg.norm(tcp - req.base_T_goal[:3, 3]))
        if gap > radius:
            return None
        path = JointPath(self.scene.robot.joint_names, req.q_start[None], "servo", 0.0)
        return interface.PlanResult(path, "", 0.0)

    def _retreat(
        self,
        planner: LearnedPlanner,
        req: _Resolved,
        target: np.ndarray,
        rng: np.random.Generator,
        deadline: float,
        distance: float,
    ) -> interface.PlanResult | None:
        """The TCP backed off ``distance`` along its tool axis by the checked servo, then a
        rollout of ``planner`` to ``target`` (see ``PipelineConfig.retreat``); ``None`` when
        the servo cannot back off (blocked, limits)."""
        t0 = time.perf_counter()
        robot = self.scene.robot
        base_T_tcp = robot.tcp_pose(req.q_start)
        back = base_T_tcp.copy()
        back[:3, 3] -= distance * base_T_tcp[:3, 2]
        servo = dataclasses.replace(self.config.terminal, capture_radius=distance + 0.01)
        off = terminal_stage(self.scene, req.q_start, back, 0.005, 0.05, servo, self._segments)
        if not off.reached or len(off.waypoints) == 0:
            return None
        leg = planner.plan(self.scene, target, off.waypoints[-1], rng, max(deadline - t0, 1e-3))
        if leg.path is None:
            message = f"rollout after backing off {distance:g} m: {leg.message}"
            return interface.PlanResult(
                None, message, time.perf_counter() - t0, interface.PlanStatus.PLANNING_FAILED
            )
        elapsed = time.perf_counter() - t0
        joined = np.vstack([req.q_start[None], off.waypoints, leg.path.positions[1:]])
        path = JointPath(leg.path.joint_names, joined, f"{planner.name}+retreat", elapsed)
        return interface.PlanResult(path, "", elapsed)

    def _via(
        self,
        planner: LearnedPlanner,
        req: _Resolved,
        target: np.ndarray,
        rng: np.random.Generator,
        deadline: float,
    ) -> interface.PlanResult:
        """Two rollouts of ``planner``: start → the region's centre → ``target`` (the goal
        or its proxy; see ``PipelineConfig.via``); the joined path, or a failure naming the
        leg."""
        t0 = time.perf_counter()
        region = self.scene.target_region
        base_T_via = self.scene.goal_in_base(region.center, region.rotation)
        first = planner.plan(
            self.scene, base_T_via, req.q_start, rng, max(deadline - t0, 1e-3)
        )
        if first.path is None:
            message = f"leg to the region's centre: {first.message}"
            return interface.PlanResult(
                None, message, time.perf_counter() - t0, interface.PlanStatus.PLANNING_FAILED
            )
        second = planner.plan(
            self.scene,
            target,
            first.path.end,
            rng,
            max(deadline - time.perf_counter(), 1e-3),
        )
        if second.path is None:
            message = f"leg from the region's centre: {second.message}"
            return interface.PlanResult(
                None, message, time.perf_counter() - t0, interface.PlanStatus.PLANNING_FAILED
            )
        elapsed = time.perf_counter() - t0
        joined = np.vstack([first.path.positions, second.path.positions[1:]])
        path = JointPath(first.path.joint_names, joined, f"{planner.name}+via", elapsed)
        return interface.PlanResult(path, "", elapsed)

    def _finish(
        self,
        result: interface.PlanResult,
        req: _Resolved,
        label: str,
        attempts: list[str],
        t0: float,
        policy_used: str,
        used_fallback: bool,
        terminal_config: TerminalConfig | None = None,
    ) -> PlanningResponse | None:
        """Finish, verify and time one candidate: the response if it passes, else ``None``.

        A learned candidate goes through the terminal stage (``terminal_config``, default
        ``config.terminal``) and the shortcut first.
        """
        if result.path is None:
            attempts.append(f"{label}: {result.message}")
            return None
        path = result.path
        candidates = [path.positions]
        if not used_fallback:
            terminal = terminal_stage(
                self.scene,
                path.end,
                req.base_T_goal,
                req.position_tolerance,
                req.orientation_tolerance,
                terminal_config or self.config.terminal,
                self._segments,
            )
            if not terminal.reached:
                attempts.append(f"{label}: {terminal.message}")
                return None
            full = np.vstack([path.positions, terminal.waypoints])
            candidates = [full]
            if self.config.shortcut:
                short = shortcut(self._segments, full, self.config.shortcut_config)
                if len(short) < len(full):
                    candidates = [short, full]
        q_end = candidates[0][-1]
        base_T_tcp = self.scene.robot.tcp_pose(q_end)
        pos_err = float(np.linalg.norm(base_T_tcp[:3, 3] - req.base_T_goal[:3, 3]))
        rot_err = float(rotation_angle(base_T_tcp[:3, :3], req.base_T_goal[:3, :3]))
        if pos_err > req.position_tolerance or rot_err > req.orientation_tolerance:
            attempts.append(
                f"{label}: final pose off by {pos_err:.4f} m / {rot_err:.4f} rad (tolerance "
                f"{req.position_tolerance:g} m / {req.orientation_tolerance:g} rad)"
            )
            return None
        failures: list[str] = []
        for k, q_path in enumerate(candidates):
            which = "shortcut path" if k == 0 and len(candidates) == 2 else "path"
            try:
                trajectory = time_parameterize(
                    self.scene.robot,
                    q_path,
                    req.velocity_scaling,
                    req.acceleration_scaling,
                    self.config.timing,
                )
            except TimingError as exc:
                failures.append(f"{which}: time parameterization failed: {exc}")
                continue
            check = self._check(trajectory)
            if check.min_distance <= 0.0:
                at = check.time
                failures.append(
                    f"{which}: exact check: {check.link} touches {check.obstacle} at "
                    f"t = {at:.2f} s"
                )
                continue
            break
        else:
            attempts.append(f"{label}: " + "; ".join(failures))
            return None
        tcp = self.scene.robot.tcp_pose(densify(trajectory.positions, self.config.tcp_step)[0])
        unshortened = math.nan
        if not used_fallback and self.config.shortcut:
            # At the rollout's waypoints (steps of at most max_joint_step): cheap, and the
            # arcs between them are nearly straight.
            full_tcp = self.scene.robot.tcp_pose(candidates[-1])
            unshortened = float(
                np.linalg.norm(np.diff(full_tcp[:, :3, 3], axis=0), axis=1).sum()
            )
        attempts.append(f"{label}: verified" + (f" ({'; '.join(failures)})" if failures else ""))
        notes = [a for a in attempts[:-1]]
        return PlanningResponse(
            errors.SUCCESS,
            "; ".join(notes),
            trajectory=trajectory,
            path=JointPath(path.joint_names, q_path, path.planner, path.planning_time),
            planning_time=time.perf_counter() - t0,
            path_length=float(np.linalg.norm(np.diff(tcp[:, :3, 3], axis=0), axis=1).sum()),
            min_clearance=float(check.min_distance),
            position_error=pos_err,
            orientation_error=rot_err,
            policy_used=policy_used,
            used_fallback=used_fallback,
            attempts=tuple(attempts),
            tcp_path=tcp[:, :3, 3],
            unshortened_length=unshortened,
        )

    def _check(self, trajectory: TimedTrajectory) -> _Clearance:
        """Exact clearance of the timed samples, densified to ``exact_step``.

        Samples closer together than ``exact_step`` are thinned first (a slow trajectory
        has many): the check then densifies the kept ones back to ``exact_step``, so the
        resolution along the curve is the same at a fraction of the cost.
        """
        q = trajectory.positions
        travel = np.concatenate([[0.0], np.cumsum(np.abs(np.diff(q, axis=0)).max(axis=1))])
        bucket = np.floor(travel / self.config.exact_step)
        keep = np.concatenate([[True], bucket[1:] != bucket[:-1]])
        keep[-1] = True
        result = self._exact.min_clearance(q[keep], self.config.exact_step)
        at = float(trajectory.times[np.flatnonzero(keep)[result.waypoint]])
        return _Clearance(result.min_distance, at, result.link, result.obstacle)
