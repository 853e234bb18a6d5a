"""The reaching MDP of Sec. II in the parameterized space, with a batched peek for APE2.

State (Eq. 2.2): ``s = [q, p_T, p_G, Δp, Δo, D]`` where poses are position + the first two
columns of the rotation matrix (the continuous 6-D rotation representation; quaternions
have a sign ambiguity a network would have to learn) in the robot base frame,
``Δp = p_G − p_T`` (m), ``Δo`` the roll/pitch/yaw of the TCP relative to the goal (rad)
and ``D`` the within-tolerance flag, plus ``C``, whether the episode has collided so far
(see ``EnvConfig.collision_voids_goal``). Actions (Eq. 2.3) are
joint increments ``a ∈ [−1, 1]^dof`` scaled by ``max_joint_step`` (rad per step); the
result is clipped into the joint limits. The reward is Eq. 3.10 with the chosen obstacle
term (UOAR by default; PLR / CAR / COR for the Sec. VII-B1 comparison).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import numpy as np

from urplanner_core.config_fields import check_ranges, in_range
from urplanner_core.env import kernels
from urplanner_core.geometry.pose import angle_of, euler_of, relative_rotation
from urplanner_core.geometry.rewards import (
    CapsuleBoxDistance,
    RewardConfig,
    aux_reward,
    box_surface_points,
    car_reward,
    cor_reward,
    integrative_reward,
    plr_reward,
    reached,
)
from urplanner_core.geometry.slab import segment_box_overlap, uoar
from urplanner_core.scene.escape import planning_start
from urplanner_core.scene.goals import GoalCheck
from urplanner_core.scene.scene import Scene

OBSTACLE_REWARDS = ("uoar", "plr", "car", "cor")
#: Draws of :meth:`ReachEnv.sample_goal` before it gives up on a mostly refused region.
GOAL_DRAWS = 1000


def pose_features(base_T: np.ndarray) -> np.ndarray:
    """``(B, 4, 4)`` poses → ``(B, 9)``: position and the first two rotation columns."""
    return np.concatenate([base_T[:, :3, 3], base_T[:, :3, 0], base_T[:, :3, 1]], axis=-1)


def pose_from_features(features: np.ndarray) -> np.ndarray:
    """The inverse of :func:`pose_features`: ``(B, 9)`` → ``(B, 4, 4)`` poses."""
    f = np.asarray(features, dtype=float)
    out = np.zeros((len(f), 4, 4))
    out[:, 3, 3] = 1.0
    out[:, :3, 3] = f[:, :3]
    out[:, :3, 0] = f[:, 3:6]
    out[:, :3, 1] = f[:, 6:9]
    out[:, :3, 2] = np.cross(f[:, 3:6], f[:, 6:9])
    return out


@dataclass(frozen=True)
class EnvConfig:
    """Environment settings (defaults follow Table I and the scene).

    Attributes:
        obstacle_reward: ``uoar`` (Eq. 3.8) or a Sec. VII-B1 comparison: ``plr`` (CAR's
            function on the segment–surface-point distance), ``car``/``cor`` (linear /
            quadratic in the exact capsule–box distance from coal).
        max_steps: step cap per episode (``None`` = the scene's).
        max_joint_step: action bound, rad per step per joint (``None`` = the scene's).
        position_scale: normalizes e_p in Eq. 3.9 (m).
        zeta: ζ of Eq. 3.10, the weight of the obstacle term.
        hold_steps: the episode ends (truncated, so values still bootstrap) once the TCP has
            stayed within tolerance, collision-free, for this many consecutive steps. Reaching
            is not a terminal state: as in Sec. V-B the agent learns to stay at the goal
            without a termination signal, and a terminal goal would make hovering just
            outside the tolerance (collecting φ_aux) pay more than arriving.
        collision_voids_goal: once the episode has collided, φ_aux and φ_G are withheld
            (and the state's collision flag C is set), so the reward agrees with success,
            which needs a collision-free way to the goal. Off = the paper's Eq. 3.10 as is.
        terminate_on_collision: end the episode at the first overlap (default: keep going
            and let UOAR's dense penalty teach avoidance; the episode can no longer succeed).
        d_safe: distance (m) below which PLR/CAR/COR penalize; default a_r + a_o.
        plr_spacing: spacing of PLR's box surface points (m).
        limit_margin: steps keep every joint this far inside its position limits (rad).
            A path whose waypoints ride exactly on a limit makes the cubic spline of the
            time parameterization overshoot it (by up to ~3 mrad); with the margin the
            spline stays inside (the timing still falls back to a shape-preserving
            interpolant where it would not). Policies saved before the field existed load
            with this default.
    """

    obstacle_reward: str = "uoar"
    max_steps: int | None = field(default=None, metadata=in_range(1, 100_000))
    max_joint_step: float | None = field(
        default=None, metadata=in_range(0, math.pi, low_open=True)
    )
    position_scale: float = field(default=1.0, metadata=in_range(0, low_open=True))
    zeta: float = field(default=1.0, metadata=in_range(0))
    hold_steps: int = field(default=5, metadata=in_range(1))
    collision_voids_goal: bool = True
    terminate_on_collision: bool = False
    d_safe: float | None = field(default=None, metadata=in_range(0))
    plr_spacing: float = field(default=0.04, metadata=in_range(0, low_open=True))
    limit_margin: float = field(default=0.01, metadata=in_range(0, 0.1, high_open=True))

    def __post_init__(self) -> None:
        if self.obstacle_reward not in OBSTACLE_REWARDS:
            raise ValueError(
                f"obstacle_reward must be one of {', '.join(OBSTACLE_REWARDS)}, "
                f"got '{self.obstacle_reward}'"
            )
        if self.max_steps is not None and self.max_steps <= 0:
            raise ValueError("max_steps must be > 0")
        if self.hold_steps < 1:
            raise ValueError("hold_steps must be >= 1")
        if self.max_joint_step is not None and self.max_joint_step <= 0:
            raise ValueError("max_joint_step must be > 0")
        if not 0.0 <= self.limit_margin < 0.1:
            raise ValueError("limit_margin must be in [0, 0.1) rad")
        check_ranges(self)


@dataclass(frozen=True)
class Evaluation:
    """Batched evaluation of configurations against one goal (all arrays ``(B, …)``).

    Attributes:
        q: configurations.
        obs: observations.
        reward: Eq. 3.10 rewards.
        position_error: TCP–goal distance e_p (m).
        euler_error: e_o of Eq. 3.9, the sum of the absolute roll/pitch/yaw of the TCP
            relative to the goal (rad): what the reward penalizes.
        orientation_error: the rotation angle between TCP and goal orientation (rad): what
            success and every reported orientation error measure.
        collided: the configuration overlaps an expanded box.
        reached: within the scene's tolerances.
        base_T_tcp: ``(B, 4, 4)`` TCP poses.
    """

    q: np.ndarray
    obs: np.ndarray
    reward: np.ndarray
    position_error: np.ndarray
    euler_error: np.ndarray
    orientation_error: np.ndarray
    collided: np.ndarray
    reached: np.ndarray
    base_T_tcp: np.ndarray = field(repr=False)


#: The array fields of :class:`Evaluation`, in order.
EVALUATION_FIELDS = tuple(f.name for f in fields(Evaluation))


@dataclass(frozen=True)
class StepResult:
    """One environment step."""

    obs: np.ndarray
    reward: float
    terminated: bool
    truncated: bool
    success: bool
    collided: bool
    position_error: float
    orientation_error: float


class ReachEnv:
    """Reach a goal pose in the scene without overlapping an expanded obstacle box.

    The scene is immutable; the environment holds only the episode state (``q``, goal,
    step count, collision flag). ``peek`` never changes that state; it keeps its last
    evaluation (keyed by the configuration and the candidates), which ``step`` of one of
    those candidates reuses: a cache, the result of ``step`` is the same without it.
    """

    def __init__(
        self, scene: Scene, config: EnvConfig | None = None, rng: np.random.Generator | None = None
    ) -> None:
        self.scene = scene
        self.config = config or EnvConfig()
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.robot = scene.robot
        self.max_steps = self.config.max_steps or scene.max_steps
        self.max_joint_step = self.config.max_joint_step or scene.max_joint_step
        self.reward_config = RewardConfig(
            position_scale=self.config.position_scale,
            zeta=self.config.zeta,
            position_tolerance=scene.position_tolerance,
            orientation_tolerance=scene.orientation_tolerance,
        )
        self.boxes = scene.expanded_obstacles
        margin = np.minimum(self.config.limit_margin, 0.25 * (self.robot.upper - self.robot.lower))
        self._q_low, self._q_high = self.robot.lower + margin, self.robot.upper - margin
        self._goal_check: GoalCheck | None = None  # built by the first sample_goal
        self.d_safe = self.config.d_safe or (self.robot.link_radius + scene.safety_offset)
        self._plr_points = None
        self._distance = None
        if self.config.obstacle_reward == "plr":
            self._plr_points = box_surface_points(
                scene.obstacles.transformed(scene.base_T_world), self.config.plr_spacing
            )
        elif self.config.obstacle_reward in ("car", "cor"):
            self._distance = CapsuleBoxDistance(
                scene.obstacles.transformed(scene.base_T_world), self.robot.link_radius
            )
        # UOAR evaluations run compiled (kernels.py); the NumPy path is their definition.
        self._kernel: kernels.KernelData | None = None
        self._kernel_boxes = None
        self.obs_dim = self.robot.dof + 9 + 9 + 3 + 3 + 2
        self.action_dim = self.robot.dof
        self.q = planning_start(scene).copy()
        self.base_T_goal = np.eye(4)
        self.steps = 0
        self.collided = False
        self.hold = 0
        self.episode_success = False
        self._obs = np.zeros(self.obs_dim)
        self._peeked: tuple[np.ndarray, np.ndarray, Evaluation] | None = None

    def goal_poses(self, obs: np.ndarray) -> np.ndarray:
        """``(B, 4, 4)`` ``base_T_goal`` of observations ``(B, obs_dim)`` (their goal
        features, laid out as :meth:`evaluate` writes them)."""
        dof = self.action_dim
        return pose_from_features(np.asarray(obs)[:, dof + 9 : dof + 18])

    def observation_normalization(self) -> tuple[np.ndarray, np.ndarray]:
        """Fixed ``(offset, scale)`` ``(obs_dim,)`` mapping observations to roughly [−1, 1].

        Joint angles by their limits, positions about the target-region centre over 0.5 m,
        rotation columns as they are, Δp over 0.25 m, Δo over π/2, D and C as they are.
        """
        centre = (self.scene.base_T_world @ np.append(self.scene.target_region.center, 1.0))[:3]
        pose_off = np.concatenate([centre, np.zeros(6)])
        pose_scale = np.concatenate([np.full(3, 0.5), np.ones(6)])
        offset = np.concatenate(
            [(self.robot.lower + self.robot.upper) / 2, pose_off, pose_off, np.zeros(8)]
        )
        scale = np.concatenate(
            [
                (self.robot.upper - self.robot.lower) / 2,
                pose_scale,
                pose_scale,
                np.full(3, 0.25),
                np.full(3, np.pi / 2),
                [1.0, 1.0],
            ]
        )
        return offset, scale

    # -- episode control ---------------------------------------------------------------
    def sample_goal(self) -> np.ndarray:
        """A random goal from the target region that the planner service accepts:
        ``base_T_goal (4, 4)``.

        Goals the service would refuse (:mod:`urplanner_core.scene.goals`: inside an
        obstacle or its safety margin, out of reach) are redrawn, so training sees the
        distribution of goals callers can send.
        """
        if self._goal_check is None:
            self._goal_check = GoalCheck(self.scene)
        for _ in range(GOAL_DRAWS):
            pos, rot = self.scene.target_region.sample(self.rng, 1)
            base_T_goal = self.scene.goal_in_base(pos[0], rot[0])
            if self._goal_check.accepts(base_T_goal[None, :3, 3])[0]:
                return base_T_goal
        raise ValueError(
            f"scene '{self.scene.name}': no goal the planner service accepts in "
            f"{GOAL_DRAWS} draws from the target region (see `urplanner scene check`)"
        )

    def reset(
        self, base_T_goal: np.ndarray | None = None, q_start: np.ndarray | None = None
    ) -> np.ndarray:
        """Start an episode (random goal unless given; the scene's start unless given)."""
        self.base_T_goal = np.asarray(
            self.sample_goal() if base_T_goal is None else base_T_goal, dtype=float
        )
        start = planning_start(self.scene) if q_start is None else np.asarray(q_start)
        if start.shape != (self.robot.dof,):
            raise ValueError(f"q_start must have {self.robot.dof} joints")
        self.q = self.robot.clip(start.astype(float))
        self.steps = 0
        self.hold = 0
        self.episode_success = False
        self._peeked = None
        ev = self.evaluate(self.q[None])
        self.collided = bool(ev.collided[0])
        self._obs = ev.obs[0]
        return self._obs.copy()

    def move_goal(self, base_T_goal: np.ndarray) -> np.ndarray:
        """Move the goal mid-episode (a moving target); returns the new observation.

        The configuration, step count and collision flag stay; the hold count restarts,
        since the arm has to reach the goal where it is now.
        """
        self.base_T_goal = np.asarray(base_T_goal, dtype=float)
        self._peeked = None
        ev = self.evaluate(self.q[None], collided_before=self.collided)
        self.hold = 0
        self._obs = ev.obs[0]
        return self._obs.copy()

    @property
    def obs(self) -> np.ndarray:
        """Current observation ``(obs_dim,)``."""
        return self._obs.copy()

    @property
    def joint_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """``(dof,)`` lower and upper bounds of the steps: the limits less ``limit_margin``."""
        return self._q_low, self._q_high

    @property
    def kernel_data(self) -> kernels.KernelData:
        """The compiled evaluation's constants of this scene and reward (UOAR only)."""
        if self.config.obstacle_reward != "uoar":
            raise ValueError("the compiled evaluation covers the UOAR reward only")
        if self._kernel_boxes is not self.boxes:
            self._kernel = kernels.KernelData.of(
                self.robot, self.boxes, self.reward_config, self.config.collision_voids_goal
            )
            self._kernel_boxes = self.boxes
        return self._kernel

    def share_kernel_data(self, other: ReachEnv) -> None:
        """Take ``other``'s compiled-evaluation constants when they are this environment's
        (the same robot, boxes, reward settings and goal rule), rather than building them
        on first use: a planner builds one environment per rollout, and the constants cost
        more than its first evaluation."""
        if (
            other._kernel is not None
            and other._kernel_boxes is self.boxes
            and other.robot is self.robot
            and other.reward_config == self.reward_config
            and other.config.collision_voids_goal == self.config.collision_voids_goal
        ):
            self._kernel, self._kernel_boxes = other._kernel, other._kernel_boxes

    # -- dynamics ---------------------------------------------------------------------
    def next_q(self, q: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """``q (dof,) or (B, dof)`` + bounded ``actions (B, dof)`` → ``(B, dof)`` within the
        limits less ``limit_margin``."""
        # minimum/maximum rather than np.clip: the same values, a third of its call cost on
        # the small arrays of a rollout step.
        a = np.minimum(np.maximum(np.asarray(actions, dtype=float), -1.0), 1.0)
        return np.minimum(np.maximum(q + a * self.max_joint_step, self._q_low), self._q_high)

    def evaluate(
        self,
        q: np.ndarray,
        base_T_goal: np.ndarray | None = None,
        collided_before: bool | np.ndarray = False,
    ) -> Evaluation:
        """Observations, rewards and flags of configurations ``q (B, dof)``.

        ``collided_before`` (scalar or ``(B,)``) says whether the episode already collided
        on the way to ``q``; with ``collision_voids_goal`` such states earn no φ_aux/φ_G.
        The UOAR reward runs compiled (:mod:`urplanner_core.env.kernels`), the others
        through :meth:`evaluate_numpy`, which defines both.
        """
        goal = self.base_T_goal if base_T_goal is None else base_T_goal
        q = np.asarray(q, dtype=float)
        if self.config.obstacle_reward != "uoar":
            return self.evaluate_numpy(q, goal, collided_before)
        data = self.kernel_data  # built on first use and if boxes change
        if np.ndim(collided_before) == 0:
            before = np.full(q.shape[0], bool(collided_before))
        else:
            before = np.broadcast_to(np.asarray(collided_before, dtype=bool), q.shape[:1])
        obs, reward, e_p, e_o, angle, collided, done, tcp = kernels.evaluate_uoar(
            data, q, goal, before
        )
        return Evaluation(
            q=q,
            obs=obs,
            reward=reward,
            position_error=e_p,
            euler_error=e_o,
            orientation_error=angle,
            collided=collided,
            reached=done,
            base_T_tcp=tcp,
        )

    def evaluate_numpy(
        self,
        q: np.ndarray,
        base_T_goal: np.ndarray | None = None,
        collided_before: bool | np.ndarray = False,
    ) -> Evaluation:
        """:meth:`evaluate` as NumPy array operations, for every obstacle reward."""
        goal = self.base_T_goal if base_T_goal is None else base_T_goal
        q = np.asarray(q, dtype=float)
        p_start, p_end, tcp = self.robot.segment_points(q)
        overlap = segment_box_overlap(p_start, p_end, self.boxes, self.scene.segment_pad)
        collided = np.any(overlap > 0.0, axis=(-2, -1))
        r_obstacle = self._obstacle_reward(p_start, p_end, overlap)
        delta_p = goal[:3, 3] - tcp[:, :3, 3]
        e_p = np.linalg.norm(delta_p, axis=-1)
        rel = relative_rotation(tcp[:, :3, :3], goal[:3, :3])
        delta_o = euler_of(rel)
        e_o = np.abs(delta_o).sum(-1)
        angle = angle_of(rel)
        cfg = self.reward_config
        done = reached(e_p, angle, cfg)
        dirty = np.logical_or(collided_before, collided)
        # Eq. 3.9, r_pose = -(e_p + e_o) + φ_aux + φ_G (as pose_reward), with the bonuses
        # withheld after a collision when collision_voids_goal is set.
        bonus = aux_reward(e_p, e_o, cfg) + np.where(done, cfg.goal_bonus, 0.0)
        if self.config.collision_voids_goal:
            bonus = np.where(dirty, 0.0, bonus)
        r_pose = -(e_p / cfg.position_scale + e_o / cfg.orientation_scale) + bonus
        reward = integrative_reward(r_pose, r_obstacle, cfg)
        batch = q.shape[0]
        goal_vec = pose_features(goal[None])[0]
        obs = np.concatenate(
            [
                q,
                pose_features(tcp),
                np.broadcast_to(goal_vec, (batch, 9)),
                delta_p,
                delta_o,
                done[:, None].astype(float),
                dirty[:, None].astype(float),
            ],
            axis=1,
        )
        return Evaluation(
            q=q,
            obs=obs,
            reward=reward,
            position_error=e_p,
            euler_error=e_o,
            orientation_error=angle,
            collided=collided,
            reached=done,
            base_T_tcp=tcp,
        )

    def _obstacle_reward(
        self, p_start: np.ndarray, p_end: np.ndarray, overlap: np.ndarray
    ) -> np.ndarray:
        kind = self.config.obstacle_reward
        if kind == "uoar":
            return uoar(overlap, np.linalg.norm(p_end - p_start, axis=-1))
        if kind == "plr":
            return plr_reward(
                p_start, p_end, self._plr_points, self.robot.link_radius, self.d_safe
            )
        distance = self._distance.min_distances(p_start, p_end)
        if kind == "car":
            return car_reward(distance, self.d_safe)
        return cor_reward(distance, self.d_safe)

    def peek(self, actions: np.ndarray, horizon: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """Next observations and immediate returns of candidate actions, without stepping.

        Args:
            actions: ``(K, dof)`` candidates from the current state.
            horizon: H of Eq. 4.4; each candidate is held for H steps and the rewards summed.

        Returns:
            ``next_obs (K, obs_dim)`` after the first step and ``R_IR (K,)``.
        """
        if horizon < 1:
            raise ValueError("horizon must be >= 1")
        actions = np.clip(np.asarray(actions, dtype=float), -1.0, 1.0)
        q = self.next_q(self.q, actions)
        ev = self.evaluate(q, collided_before=self.collided)
        # The chosen candidate is usually stepped next: keep its evaluation for step().
        self._peeked = (self.q.copy(), actions, ev)
        first_obs, total = ev.obs, ev.reward.copy()
        dirty = ev.collided | self.collided
        for _ in range(horizon - 1):
            q = self.next_q(q, actions)
            later = self.evaluate(q, collided_before=dirty)
            total += later.reward
            dirty = dirty | later.collided
        return first_obs, total

    def peeked_collided(self) -> np.ndarray | None:
        """``(K,)``: which candidates of the last :meth:`peek` from the current ``q`` would
        overlap an expanded box at their first step (``None`` without such a peek)."""
        if self._peeked is None or not np.array_equal(self._peeked[0], self.q):
            return None
        return self._peeked[2].collided.copy()

    def _from_peek(self, action: np.ndarray) -> Evaluation | None:
        """The peeked evaluation of ``action`` from the current ``q``, if there is one."""
        if self._peeked is None:
            return None
        q0, actions, ev = self._peeked
        if not np.array_equal(q0, self.q):
            return None
        rows = np.flatnonzero(np.all(actions == action, axis=1))
        if rows.size == 0:
            return None
        i = rows[:1]
        return Evaluation(**{k: getattr(ev, k)[i] for k in EVALUATION_FIELDS})

    def step(self, action: np.ndarray) -> StepResult:
        """Apply one action ``(dof,)``.

        ``success`` is True at a step where the TCP is within tolerance and no step of the
        episode so far collided; :attr:`episode_success` remembers whether that happened.
        """
        action = np.minimum(np.maximum(np.asarray(action, dtype=float), -1.0), 1.0)
        ev = self._from_peek(action)
        if ev is None:
            ev = self.evaluate(self.next_q(self.q, action[None]), collided_before=self.collided)
        self._peeked = None
        self.q = ev.q[0]
        self.steps += 1
        self._obs = ev.obs[0]
        self.collided = self.collided or bool(ev.collided[0])
        success = bool(ev.reached[0]) and not self.collided
        self.hold = self.hold + 1 if success else 0
        self.episode_success = self.episode_success or success
        terminated = self.config.terminate_on_collision and self.collided
        truncated = not terminated and (
            self.steps >= self.max_steps or self.hold >= self.config.hold_steps
        )
        return StepResult(
            obs=self._obs.copy(),
            reward=float(ev.reward[0]),
            terminated=terminated,
            truncated=truncated,
            success=success,
            collided=bool(ev.collided[0]),
            position_error=float(ev.position_error[0]),
            orientation_error=float(ev.orientation_error[0]),
        )
