"""A planner over a live scene: obstacle updates at runtime, policy-library retrieval, and
sub-policies trained in the background when none applies.

:class:`LivePlanner` serves requests in a scene that changes between them:

- :meth:`LivePlanner.update` applies a batch of obstacle updates
  (:mod:`urplanner_core.library.updates`; all or nothing) and swaps in a new *state*: the
  scene and its pipeline, built before the swap. A request reads the state once when it
  starts, so it plans and is verified in either the old scene or the new one, never a mix;
  the next request after an update sees the new obstacles; its answer carries the version
  (:attr:`PlanningResponse.scene_version`). A refused update changes nothing; so does an
  empty one, or one that leaves the obstacles as they were ("no change", version kept).
  The build takes time linear in the obstacles and holds no lock that requests or
  :meth:`LivePlanner.set_request_defaults` wait for (updates wait for each other). An
  update that would put the start state's capsules into an obstacle it adds or moves
  (:func:`~urplanner_core.scene.scene.start_collision` against the boxes expanded by the
  radii only) is refused (:class:`StartCollisionError`) unless the caller allows it; one
  that only brings an obstacle within the safety margin a_o is applied, and plans from
  there escape the margin first (:mod:`urplanner_core.scene.escape`).
- Each request is answered, in this order, by a policy trained for exactly the current
  scene (content hash, as :class:`~urplanner_core.planning.pipeline.PlanningPipeline`
  picks them), else by the sub-policy the library retrieves for the goal
  (:mod:`urplanner_core.library.library`), planned in the entry's training cell with the
  current obstacles (its target region, the current real and expanded boxes, the current
  a_o), else by the fallback alone. Whatever answers, the exact check runs against the
  current real obstacles. The response message says which answered and why.
- With a trainer (:class:`~urplanner_core.library.auto_train.SubPolicyTrainer`), a query
  no sub-policy applies to asks it to train one (the current obstacles as occupancy, a
  target region around the goal) in the background; one that passes its validation gate
  joins the library and the next request can retrieve it. The trainer hears of every new
  layout (:meth:`BackgroundTrainer.observe`), and :meth:`LivePlanner.close` stops it.
"""

from __future__ import annotations

import dataclasses
import threading
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from urplanner_core.agents.policy import Policy
from urplanner_core.geometry.boxes import Boxes
from urplanner_core.library.library import LibraryEntry, PolicyLibrary
from urplanner_core.library.updates import (
    ObstacleUpdate,
    SceneUpdateError,
    apply_updates,
    describe,
    touched_names,
)
from urplanner_core.planning.pipeline import (
    PipelineConfig,
    PlanningPipeline,
    PlanningRequest,
    PlanningResponse,
)
from urplanner_core.scene.scene import Scene, capsule_boxes, scene_from_dict, start_collision


class BackgroundTrainer(Protocol):
    """What :class:`LivePlanner` asks of its trainer
    (:class:`~urplanner_core.library.auto_train.SubPolicyTrainer`)."""

    def observe(self, scene: Scene) -> None:
        """The planner's scene is now ``scene`` (at the start and after each update)."""

    def request(self, scene: Scene, base_T_goal: np.ndarray) -> str:
        """A query in ``scene`` no sub-policy applies to; what happened, for the message."""

    def close(self) -> bool:
        """Stop background work (a running training included)."""


@dataclass(frozen=True, eq=False)
class _State:
    """What one request plans in: the scene version, the scene and its pipeline."""

    version: int
    scene: Scene
    pipeline: PlanningPipeline


@dataclass(frozen=True)
class Route:
    """Where a request goes: the one routing rule of :meth:`LivePlanner.plan` and the
    service's worker pool (:meth:`LivePlanner.route`).

    Attributes:
        state: the live state the request plans in (scene version, scene, pipeline).
        direct: the state's own pipeline answers (a named policy, a policy trained for the
            scene, or no library); else the library retrieves a sub-policy for the goal.
    """

    state: _State
    direct: bool

    @property
    def poolable(self) -> bool:
        """A pipeline of the scene the live planner started with may answer it (a worker
        process built from the same arguments): direct, and no update applied yet."""
        return self.direct and self.state.version == 0


@dataclass(frozen=True)
class UpdateResult:
    """An applied update: the new scene version, its obstacle count and a message;
    ``changed`` is false for an update that changed nothing (the version is kept), and
    ``start_collision`` says why the start state is in collision when the caller allowed
    that (else "")."""

    version: int
    obstacles: int
    message: str
    changed: bool = True
    start_collision: str = ""


class StartCollisionError(SceneUpdateError):
    """The update would put the start state in collision; nothing was changed."""


def planning_scene(entry: LibraryEntry, scene: Scene) -> Scene:
    """The cell an entry plans in for ``scene``: the entry's training scene (target region,
    start, tolerances) with ``scene``'s obstacles (moved into the entry's world frame
    through the shared base frame) and ``scene``'s safety offset."""
    to_entry = entry.scene.world_T_base @ scene.base_T_world
    boxes = scene.obstacles.transformed(to_entry)
    data = entry.scene.to_dict()
    data["safety_offset"] = scene.safety_offset
    data["obstacles"] = [
        {
            "name": n,
            "center": t[:3, 3].tolist(),
            "size": (2 * h).tolist(),
            "orientation": _quat(t),
        }
        for n, t, h in zip(boxes.names, boxes.world_T_box, boxes.half_extents, strict=True)
    ]
    name = f"{scene.name}@{entry.name}"
    return scene_from_dict(data, entry.scene.source, name=name, robot=entry.scene.robot)


def _quat(world_T_box: np.ndarray) -> list[float]:
    from urplanner_core.geometry.boxes import matrix_to_quat_xyzw

    return matrix_to_quat_xyzw(world_T_box[:3, :3]).tolist()


def adopted(policy: Policy, scene: Scene) -> Policy:
    """``policy`` marked as usable in ``scene`` (the library decided it applies): its scene
    hash becomes ``scene``'s, so the pipeline's per-rollout scene check accepts it."""
    return dataclasses.replace(policy, scene_hash=scene.content_hash, scene_name=scene.name)


class LivePlanner:
    """Plans in a scene that obstacle updates change at runtime (module docstring).

    Args:
        scene: the scene at start.
        policies: policies for exact scenes (as :class:`PlanningPipeline` takes them).
        config: the pipeline settings (every state's pipeline uses them).
        library: the policy library (``None``: no retrieval).
        trainer: trains sub-policies for queries no entry applies to (``None``: never).
    """

    def __init__(
        self,
        scene: Scene,
        policies: Mapping[str, Policy] | str | Path | None = None,
        config: PipelineConfig | None = None,
        library: PolicyLibrary | None = None,
        trainer: BackgroundTrainer | None = None,
    ) -> None:
        self.config = config or PipelineConfig()
        base = PlanningPipeline(scene, policies, self.config)
        self._policies = dict(base.policies)
        self.library = library
        self.trainer = trainer
        self._state = _State(0, scene, base)
        self._update_lock = threading.Lock()
        self._build_lock = threading.Lock()  # one update builds at a time (LivePlanner.update)
        self._cache_lock = threading.Lock()
        self._entry_pipelines: dict[tuple[int, str], PlanningPipeline] = {}
        if trainer is not None:
            trainer.observe(scene)

    def close(self) -> None:
        """Stop what runs in the background: the trainer's training, if any (its child
        process is ended and its thread joined)."""
        if self.trainer is not None:
            self.trainer.close()

    @property
    def scene(self) -> Scene:
        """The current scene."""
        return self._state.scene

    @property
    def version(self) -> int:
        """Scene version: 0 at start, +1 per applied update."""
        return self._state.version

    @property
    def pipeline(self) -> PlanningPipeline:
        """The current scene's pipeline (exact-scene policies and the fallback)."""
        return self._state.pipeline

    def set_request_defaults(self, **values: float) -> PipelineConfig:
        """:meth:`PlanningPipeline.set_request_defaults` on the current and later states."""
        with self._update_lock:
            self.config = self._state.pipeline.set_request_defaults(**values)
            with self._cache_lock:
                for pipe in self._entry_pipelines.values():
                    pipe.set_request_defaults(**values)
            return self.config

    def update(
        self,
        updates: Sequence[ObstacleUpdate],
        q_start: np.ndarray | None = None,
        allow_start_collision: bool = False,
        max_obstacles: int | None = None,
    ) -> UpdateResult:
        """Apply ``updates`` (all or nothing; :class:`~urplanner_core.library.updates.
        SceneUpdateError` on a bad one, the state unchanged) and swap in the new state.

        Args:
            updates: the batch, applied in order.
            q_start: the robot's configuration: the start state the obstacles it adds or
                moves must keep clear of its capsules, and where the hand is for
                attach and detach (default: the scene's start configuration);
                :class:`StartCollisionError` otherwise, unless ``allow_start_collision``.
            allow_start_collision: apply it anyway (the message says so).
            max_obstacles: the most obstacles the scene may hold afterwards (``None``: no
                cap).
        """
        with self._build_lock:
            old = self._state
            count = old.scene.obstacles.count
            if not updates:
                return UpdateResult(
                    old.version, count, f"no change: scene version {old.version} "
                    f"({count} obstacles)", changed=False,
                )  # fmt: skip
            q_now = old.scene.start_configuration if q_start is None else q_start
            scene = apply_updates(old.scene, updates, max_obstacles, q_now)
            if _same_obstacles(old.scene.obstacles, scene.obstacles):
                return UpdateResult(
                    old.version, count, f"no change ({describe(updates)} leaves the "
                    f"obstacles as they were): scene version {old.version} ({count} obstacles)",
                    changed=False,
                )  # fmt: skip
            collision = self._start_collision(scene, updates, q_start)
            if collision and not allow_start_collision:
                raise StartCollisionError(
                    f"the start state would be {collision} (set allow_start_collision to "
                    "apply it anyway)"
                )
            policies = self._held_policies(old, updates, scene)
            pipeline = PlanningPipeline(scene, policies, self.config)
            pipeline.warm_up()
            version = old.version + 1
            with self._update_lock:
                # Request defaults set while the pipeline was built apply to it as well.
                pipeline.config = self.config
                self._state = _State(version, scene, pipeline)
            with self._cache_lock:
                self._entry_pipelines = {
                    k: v for k, v in self._entry_pipelines.items() if k[0] == version
                }
            if self.trainer is not None:
                self.trainer.observe(scene)  # auto-training's settle time starts again
            message = (
                f"scene version {version}: {describe(updates)} "
                f"({scene.obstacles.count} obstacles)"
            )
            if collision:
                message += f"; the start state is {collision} (allow_start_collision)"
            return UpdateResult(
                version, scene.obstacles.count, message, start_collision=collision or ""
            )

    def _held_policies(
        self, old: _State, updates: Sequence[ObstacleUpdate], scene: Scene
    ) -> dict[str, Policy]:
        """The policies of the new state: those for exact scenes, and, when the batch only
        attaches or detaches objects, the policies the old state planned with, adopted for
        the new scene (the workcell the policy learned is the same; the held object is a
        part of the robot in its rollouts' collision tests, and the exact check of every
        answer)."""
        if not all(u.operation in ("attach", "detach") for u in updates):
            return self._policies
        usable = {name: old.pipeline.policies[name] for name in old.pipeline.planners}
        return {**self._policies, **{n: adopted(p, scene) for n, p in usable.items()}}

    @staticmethod
    def _start_collision(
        scene: Scene, updates: Sequence[ObstacleUpdate], q_start: np.ndarray | None
    ) -> str | None:
        """Why ``q_start`` (else the scene's start) overlaps an obstacle ``updates`` added or
        moved, expanded by the capsules' radii (a_o = 0); ``None`` when it does not. An
        obstacle that only comes within the safety margin is applied: plans from there
        begin with a line out of the margin (:mod:`urplanner_core.scene.escape`)."""
        robot = scene.robot
        q = scene.start_configuration if q_start is None else np.asarray(q_start, float)
        if q.shape != (robot.dof,) or not np.all(np.isfinite(q)):
            raise SceneUpdateError(
                f"the start state must be {robot.dof} finite joint positions, got "
                f"{np.shape(q_start)}"
            )
        touched = touched_names(updates, scene)
        if not touched:
            return None
        index = {name: g for g, name in enumerate(scene.obstacles.names)}
        rows = np.array([index[name] for name in touched])
        capsules = capsule_boxes(scene)
        boxes = Boxes(tuple(touched), capsules.world_T_box[rows], capsules.half_extents[rows])
        return start_collision(scene, q, boxes, offset=0.0)

    def _entry_pipeline(self, state: _State, entry: LibraryEntry) -> PlanningPipeline:
        key = (state.version, entry.name)
        with self._cache_lock:
            pipe = self._entry_pipelines.get(key)
        if pipe is not None:
            return pipe
        cell = planning_scene(entry, state.scene)
        pipe = PlanningPipeline(cell, {entry.name: adopted(entry.policy, cell)}, self.config)
        with self._cache_lock:
            if state.version == self._state.version:
                self._entry_pipelines.setdefault(key, pipe)
        return pipe

    def route(self, policy: str) -> Route:
        """Where a request naming ``policy`` ("" = none) goes, in the current state."""
        state = self._state
        direct = bool(policy) or state.pipeline.default_policy is not None
        return Route(state, direct or self.library is None)

    def plan(
        self, request: PlanningRequest, rng: np.random.Generator | None = None
    ) -> PlanningResponse:
        """Answer ``request`` in the scene of the state it starts with (module docstring)."""
        route = self.route(request.policy)
        state = route.state
        base = state.pipeline
        if route.direct:
            return dataclasses.replace(base.plan(request, rng), scene_version=state.version)
        goal = np.asarray(request.base_T_goal, dtype=float)
        if goal.shape != (4, 4) or not np.all(np.isfinite(goal)):
            # The pipeline rejects it with the reason.
            return dataclasses.replace(base.plan(request, rng), scene_version=state.version)
        entry, judged = self.library.retrieve(state.scene, goal)
        if entry is not None:
            pipe = self._entry_pipeline(state, entry)
            result = pipe.plan(request, rng)
            note = f"library: sub-policy '{entry.name}' retrieved (tightest applicable)"
            if result.used_fallback:
                note += "; its rollouts failed: answered by the fallback"
            return _noted(result, note, state.version)
        result = base.plan(request, rng)
        reasons = "; ".join(j.line() for j in judged) or "the library is empty"
        note = f"library: no sub-policy applies ({reasons}): answered by the fallback"
        if self.trainer is not None:
            note += "; " + self.trainer.request(state.scene, goal)
        return _noted(result, note, state.version)


def _noted(result: PlanningResponse, note: str, version: int) -> PlanningResponse:
    message = f"{note} [scene version {version}]"
    if result.message:
        message += f"; {result.message}"
    return dataclasses.replace(result, message=message, scene_version=version)


def _same_obstacles(a: Boxes, b: Boxes) -> bool:
    """Whether two obstacle sets are identical (names in order, poses, extents)."""
    return (
        a.names == b.names
        and np.array_equal(a.world_T_box, b.world_T_box)
        and np.array_equal(a.half_extents, b.half_extents)
    )
