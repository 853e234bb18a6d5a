"""The distribution of calls a policy trains on: start states, goals and moving goals.

The paper trains every episode from one start configuration toward goals of one orientation
inside one region. Callers send more: a task executive plans each move from where the last
one ended, a replanner re-plans from mid-motion states toward a goal that moves, and goals
come rotated about the tool axis and a little outside the region. :class:`CallSampler`
draws episodes from that distribution:

- **start state**, a mixture (weights of :class:`CallConfig`): the scene's start
  configuration; a configuration the arm holds at a goal of the target space, so
  goal-to-goal moves are trained (the end states of successful episodes, kept in a bounded
  pool, or, for ``ik_share`` of these draws and while the pool is empty, a collision-free
  IK solution of a fresh goal, seeded from the scene's start: a policy early in training
  reaches few goals, and a pool of its own end states alone would leave this share to the
  scene's start for most of the run); or a random collision-free configuration near the
  scene's start or a pool state (uniform within ``near_radius`` per joint). Every start
  lies inside the environment's joint bounds and is collision-free in the parameterized
  space.
- **goal**: a pose from the target region grown by ``goal_margin`` on every side, with the
  orientation spread of ``target_region.orientation_range``; goals the planner service
  would refuse are redrawn (:mod:`urplanner_core.scene.goals`).
- **moving goal**: in a ``moving_share`` of episodes the goal position moves, at
  ``moving_speed`` per step, in a straight line toward a second goal of the grown region at
  most ``moving_distance`` away, then stays (the basket of the replanner demo).

``CallConfig.paper()`` is the paper's distribution (scene start, region as is, no motion).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np

from urplanner_core.planning.config import PipelineConfig
from urplanner_core.planning.ik import IKConfig, solve_ik
from urplanner_core.scene.escape import planning_start
from urplanner_core.scene.goals import GoalCheck
from urplanner_core.scene.scene import Scene

#: Draws before a sampler gives up on a mostly refused region or a crowded start.
DRAWS = 1000


@dataclass(frozen=True)
class CallConfig:
    """Mixture weights, margin and motion of the training calls.

    Attributes:
        start_scene: weight of the scene's start configuration.
        start_goal: weight of a configuration held at a goal (the pool, or IK).
        ik_share: share of the ``start_goal`` draws made by IK instead of from the pool
            (all of them while the pool is empty).
        start_near: weight of a random collision-free configuration within ``near_radius``
            of the scene's start or a pool state (chosen alike).
        near_radius: half-width (rad per joint) of the ``start_near`` draws.
        goal_margin: the target region grows by this on every side for goals (m).
        moving_share: share of episodes whose goal moves.
        moving_speed: goal motion per step in a moving episode (m).
        moving_distance: farthest a moving goal travels (m).
        pool_size: end states kept (the oldest are replaced).
    """

    start_scene: float = 0.3
    start_goal: float = 0.4
    start_near: float = 0.3
    ik_share: float = 0.5
    near_radius: float = 0.25
    goal_margin: float = 0.05
    moving_share: float = 0.2
    moving_speed: float = 0.002
    moving_distance: float = 0.1
    pool_size: int = 512

    def __post_init__(self) -> None:
        weights = (self.start_scene, self.start_goal, self.start_near)
        if min(weights) < 0 or sum(weights) <= 0 or not np.all(np.isfinite(weights)):
            raise ValueError("CallConfig: start weights must be >= 0 with a positive sum")
        for name in ("near_radius", "goal_margin", "moving_speed", "moving_distance"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"CallConfig.{name} must be finite and >= 0, got {value}")
        if not 0.0 <= self.ik_share <= 1.0:
            raise ValueError(f"CallConfig.ik_share must be in [0, 1], got {self.ik_share}")
        if not 0.0 <= self.moving_share <= 1.0:
            raise ValueError(f"CallConfig.moving_share must be in [0, 1], got {self.moving_share}")
        if self.pool_size < 1:
            raise ValueError("CallConfig.pool_size must be >= 1")

    @classmethod
    def paper(cls) -> CallConfig:
        """The paper's distribution: the scene's start, the region as is, fixed goals."""
        return cls(start_scene=1.0, start_goal=0.0, start_near=0.0, goal_margin=0.0,
                   moving_share=0.0)

    def as_dict(self) -> dict[str, float]:
        """Plain values for metadata and summaries."""
        return {k: float(v) for k, v in asdict(self).items()}


@dataclass(frozen=True)
class Episode:
    """One training call.

    Attributes:
        q_start: ``(dof,)`` start configuration.
        base_T_goal: ``(4, 4)`` goal at the start of the episode, base frame.
        start_kind: ``scene`` | ``goal`` (a pool state) | ``ik`` (an IK solution at a goal)
            | ``near``.
        goal_end: ``(3,)`` where a moving goal's position goes (base frame), else ``None``.
    """

    q_start: np.ndarray
    base_T_goal: np.ndarray
    start_kind: str
    goal_end: np.ndarray | None = None

    def goal_at(self, step: int, speed: float) -> np.ndarray:
        """The goal after ``step`` steps: ``(4, 4)`` (the start goal if it does not move)."""
        if self.goal_end is None:
            return self.base_T_goal
        p0 = self.base_T_goal[:3, 3]
        span = self.goal_end - p0
        dist = float(np.linalg.norm(span))
        frac = 1.0 if dist == 0.0 else min(1.0, step * speed / dist)
        out = self.base_T_goal.copy()
        out[:3, 3] = p0 + frac * span
        return out


class CallSampler:
    """Draws :class:`Episode` s; ``record`` grows the pool of goal configurations.

    Args:
        scene: the workcell.
        config: the distribution.
        bounds: ``(dof,)`` lower/upper joint bounds every start must lie within (the
            environment's, :attr:`ReachEnv.joint_bounds`).
        in_collision: ``(B, dof) -> (B,)`` collision flags in the parameterized space.
    """

    def __init__(
        self,
        scene: Scene,
        config: CallConfig,
        bounds: tuple[np.ndarray, np.ndarray],
        in_collision: Callable[[np.ndarray], np.ndarray],
    ) -> None:
        self.scene = scene
        self.config = config
        self.low, self.high = (np.asarray(b, dtype=float) for b in bounds)
        self.in_collision = in_collision
        dof = scene.robot.dof
        self.pool = np.zeros((config.pool_size, dof))
        self.pool_count = 0  # states ever recorded; the pool holds the last pool_size
        self._check: GoalCheck | None = None
        region = scene.target_region
        self.low_goal = region.center - 0.5 * region.size - config.goal_margin
        self.high_goal = region.center + 0.5 * region.size + config.goal_margin

    # -- state for checkpoints -------------------------------------------------------------
    def state_dict(self) -> dict[str, object]:
        """The pool, for an exact resume."""
        return {"pool": self.pool.copy(), "pool_count": self.pool_count}

    def load_state_dict(self, state: dict[str, object]) -> None:
        """Restore :meth:`state_dict` output."""
        pool = np.asarray(state["pool"], dtype=float)
        if pool.shape != self.pool.shape:
            raise ValueError(f"call pool shape {pool.shape}, expected {self.pool.shape}")
        self.pool = pool.copy()
        self.pool_count = int(state["pool_count"])

    @property
    def pool_states(self) -> np.ndarray:
        """``(n, dof)`` the goal configurations held now."""
        return self.pool[: min(self.pool_count, len(self.pool))]

    def record(self, q: np.ndarray) -> None:
        """Keep ``q (dof,)``, a configuration held at a goal, for later starts."""
        self.pool[self.pool_count % len(self.pool)] = q
        self.pool_count += 1

    # -- sampling -------------------------------------------------------------------------
    def sample_goal(self, rng: np.random.Generator) -> np.ndarray:
        """A goal the service accepts from the grown region: ``(4, 4)`` base frame."""
        if self._check is None:
            self._check = GoalCheck(self.scene)
        region = self.scene.target_region
        for _ in range(DRAWS):
            _, rot = region.sample(rng, 1)
            pos = rng.uniform(self.low_goal, self.high_goal)
            goal = self.scene.goal_in_base(pos, rot[0])
            if self._check.accepts(goal[None, :3, 3])[0] and self._pose_ok(goal):
                return goal
        raise ValueError(
            f"scene '{self.scene.name}': no goal the planner service accepts in {DRAWS} "
            "draws from the target region (see `urplanner scene check`)"
        )

    def _pose_ok(self, goal: np.ndarray) -> bool:
        """The service's pose rule at its default tolerances: no goal whose pose alone puts
        the hand in an obstacle (no configuration reaches it; the service refuses it)."""
        assert self._check is not None
        tolerances = (PipelineConfig.position_tolerance, PipelineConfig.orientation_tolerance)
        return self._check.pose_refusal(goal, *tolerances) is None

    def _moving_end(self, rng: np.random.Generator, goal: np.ndarray) -> np.ndarray | None:
        """Where a moving goal goes: an accepted position of the grown region within
        ``moving_distance`` (``None`` when no draw is close enough)."""
        cfg = self.config
        p0 = goal[:3, 3]
        for _ in range(50):
            other = self.sample_goal(rng)[:3, 3]
            span = other - p0
            dist = float(np.linalg.norm(span))
            if dist <= 1e-9:
                continue
            if dist > cfg.moving_distance:
                other = p0 + span * (cfg.moving_distance * rng.random() / dist)
                if not self._check.accepts(other[None])[0]:
                    continue
            return other
        return None

    def goal_configuration(self, rng: np.random.Generator) -> np.ndarray | None:
        """A collision-free configuration within the bounds whose TCP is at a goal of the
        grown region (IK seeded from the scene's start), or ``None`` if IK finds none."""
        goal = self.sample_goal(rng)
        result = solve_ik(
            self.scene.robot,
            goal,
            rng,
            planning_start(self.scene),
            IKConfig(seeds=8, max_iters=100, position_tolerance=1e-3,
                     orientation_tolerance=1e-2),
            self.in_collision,
        )
        inside = np.all((result.solutions >= self.low) & (result.solutions <= self.high), axis=1)
        ok = np.flatnonzero(result.collision_free & inside)
        return result.solutions[ok[0]].copy() if ok.size else None

    def sample_start(self, rng: np.random.Generator) -> tuple[np.ndarray, str]:
        """A start configuration and its kind (``scene`` | ``goal`` | ``ik`` | ``near``)."""
        cfg = self.config
        pool = self.pool_states
        weights = np.array([cfg.start_scene, cfg.start_goal, cfg.start_near], dtype=float)
        kind = ("scene", "goal", "near")[rng.choice(3, p=weights / weights.sum())]
        start = np.clip(planning_start(self.scene), self.low, self.high)
        if kind == "scene":
            return start, kind
        if kind == "goal":
            if len(pool) == 0 or rng.random() < cfg.ik_share:
                q = self.goal_configuration(rng)
                return (start, "scene") if q is None else (q, "ik")
            return pool[rng.integers(len(pool))].copy(), kind
        for _ in range(DRAWS // 10):
            centre = start if len(pool) == 0 or rng.random() < 0.5 else pool[
                rng.integers(len(pool))
            ]
            q = centre + rng.uniform(-cfg.near_radius, cfg.near_radius, centre.shape)
            q = np.clip(q, self.low, self.high)
            if not self.in_collision(q[None])[0]:
                return q, kind
        return start, "scene"  # the neighbourhood is crowded: fall back to the start

    def sample(self, rng: np.random.Generator) -> Episode:
        """One training call."""
        q_start, kind = self.sample_start(rng)
        goal = self.sample_goal(rng)
        end = None
        if self.config.moving_share > 0 and rng.random() < self.config.moving_share:
            end = self._moving_end(rng, goal)
        return Episode(q_start, goal, kind, end)
