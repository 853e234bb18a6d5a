"""A planner over a live scene: obstacle updates at runtime, policy-library retrieval, and
sub-policies trained in the background when none applies.

:class:`LivePlanner` serves requests in a scene that changes between them:

- :meth:`LivePlanner.update` applies a batch of obstacle updates
  (:mod:`urplanner_core.library.updates`; all or nothing) and swaps in a new *state*: the
  scene and its pipeline, built before the swap. A request reads the state once when it
  starts, so it plans and is verified in either the old scene or the new one, never a mix;
  the next request after an update sees the new obstacles. A refused update changes
  nothing.
- Each request is answered, in this order, by a policy trained for exactly the current
  scene (content hash, as :class:`~urplanner_core.planning.pipeline.PlanningPipeline`
  picks them), else by the sub-policy the library retrieves for the goal
  (:mod:`urplanner_core.library.library`), planned in the entry's training cell with the
  current obstacles (its target region, the current real and expanded boxes, the current
  a_o), else by the fallback alone. Whatever answers, the exact check runs against the
  current real obstacles. The response message says which answered and why.
- With a :class:`SubPolicyTrainer`, a query no sub-policy applies to starts the training
  of one (the current obstacles as occupancy, a target region around the goal) in the
  background; when it finishes it joins the library and the next request can retrieve it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from urplanner_core.agents.policy import Policy
from urplanner_core.library.library import (
    DEFAULT_GOAL_MARGIN,
    ORIENTATION_SLACK,
    LibraryEntry,
    LibraryError,
    PolicyLibrary,
    rotation_rpy,
)
from urplanner_core.library.updates import ObstacleUpdate, apply_updates, describe
from urplanner_core.planning.pipeline import (
    PipelineConfig,
    PlanningPipeline,
    PlanningRequest,
    PlanningResponse,
)
from urplanner_core.scene.scene import Scene, SceneError, load_scene, save_scene, scene_from_dict
from urplanner_core.training.jobs import JobError, TrainJob, run_jobs

#: ``urplanner train`` options of a background sub-policy (the recipe of the README).
DEFAULT_TRAIN_ARGS: tuple[str, ...] = (
    "--critics", "1", "--zeta", "5", "--episodes", "300", "--eval-every", "50",
    "--eval-goals", "15", "--threads", "1",
)  # fmt: skip


@dataclass(frozen=True, eq=False)
class _State:
    """What one request plans in: the scene version, the scene and its pipeline."""

    version: int
    scene: Scene
    pipeline: PlanningPipeline


@dataclass(frozen=True)
class UpdateResult:
    """An applied update: the new scene version, its obstacle count and a message."""

    version: int
    obstacles: int
    message: str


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
        trainer: SubPolicyTrainer | None = None,
    ) -> None:
        self.config = config or PipelineConfig()
        base = PlanningPipeline(scene, policies, self.config)
        self._policies = dict(base.policies)
        self.library = library
        self.trainer = trainer
        self._state = _State(0, scene, base)
        self._update_lock = threading.Lock()
        self._cache_lock = threading.Lock()
        self._entry_pipelines: dict[tuple[int, str], PlanningPipeline] = {}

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

    def update(self, updates: Sequence[ObstacleUpdate]) -> UpdateResult:
        """Apply ``updates`` (all or nothing; :class:`~urplanner_core.library.updates.
        SceneUpdateError` on a bad one, the state unchanged) and swap in the new state."""
        with self._update_lock:
            old = self._state
            scene = apply_updates(old.scene, updates)
            pipeline = PlanningPipeline(scene, self._policies, self.config)
            pipeline.warm_up()
            self._state = _State(old.version + 1, scene, pipeline)
            with self._cache_lock:
                self._entry_pipelines = {
                    k: v for k, v in self._entry_pipelines.items() if k[0] == old.version + 1
                }
            return UpdateResult(
                old.version + 1,
                scene.obstacles.count,
                f"scene version {old.version + 1}: {describe(updates)} "
                f"({scene.obstacles.count} obstacles)",
            )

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

    def plan(
        self, request: PlanningRequest, rng: np.random.Generator | None = None
    ) -> PlanningResponse:
        """Answer ``request`` in the scene of the state it starts with (module docstring)."""
        state = self._state
        base = state.pipeline
        if request.policy or base.default_policy is not None or self.library is None:
            return base.plan(request, rng)
        goal = np.asarray(request.base_T_goal, dtype=float)
        if goal.shape != (4, 4) or not np.all(np.isfinite(goal)):
            return base.plan(request, rng)  # the pipeline rejects it with the reason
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
    return dataclasses.replace(result, message=message)


class SubPolicyTrainer:
    """Trains one sub-policy at a time in the background and adds it to ``library``.

    Args:
        library: where finished sub-policies go.
        workdir: run folders (``workdir/NAME``; a killed server's run resumes there).
        train_args: ``urplanner train`` options of each run.
        on_added: called (from the training thread) with each entry added.
        on_error: called with the message of a failed run.
        address: a Ray address for the job (``None``: a local child process).
    """

    def __init__(
        self,
        library: PolicyLibrary,
        workdir: str | Path,
        train_args: Sequence[str] = DEFAULT_TRAIN_ARGS,
        on_added: Callable[[LibraryEntry], None] | None = None,
        on_error: Callable[[str], None] | None = None,
        address: str | None = None,
    ) -> None:
        self.library = library
        self.workdir = Path(workdir)
        self.train_args = tuple(train_args)
        self.on_added = on_added
        self.on_error = on_error
        self.address = address
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._running: str | None = None
        self.last_error: str | None = None

    @property
    def running(self) -> str | None:
        """Name of the sub-policy in training, ``None`` when idle."""
        return self._running

    def join(self, timeout: float | None = None) -> bool:
        """Wait for the running training; ``True`` when none is running afterwards."""
        thread = self._thread
        if thread is not None:
            thread.join(timeout)
        return self._running is None

    def request(self, scene: Scene, base_T_goal: np.ndarray) -> str:
        """Start training a sub-policy for ``scene`` and the goal unless one is running;
        returns what happened, for the response message."""
        with self._lock:
            if self._running is not None:
                return f"sub-policy '{self._running}' is being trained already"
            try:
                name, cell = self._cell(scene, base_T_goal)
            except (SceneError, OSError, ValueError) as exc:
                return f"no sub-policy can be trained for this scene ({exc})"
            if name in self.library.names():
                return f"sub-policy '{name}' was trained for this query already"
            self._running = name
            self._thread = threading.Thread(
                target=self._train, args=(name, cell), name=f"train-{name}", daemon=True
            )
            self._thread.start()
            return f"training sub-policy '{name}' in the background"

    def _cell(self, scene: Scene, base_T_goal: np.ndarray) -> tuple[str, Path]:
        """The training cell: ``scene`` with a target region holding the goal (the scene's
        region if the goal is in its target space, grown by 5 cm; else one of its size
        centred on the goal, with the goal's orientation), saved as YAML."""
        data = scene.to_dict()
        region = dict(data["target_region"])
        world_T_goal = scene.world_T_base @ np.asarray(base_T_goal, dtype=float)
        centre = np.asarray(region["center"])
        half = np.asarray(region["size"]) / 2.0 + DEFAULT_GOAL_MARGIN
        rpy = rotation_rpy(scene.target_region.rotation.T @ world_T_goal[:3, :3])
        turned = np.abs(rpy) > scene.target_region.orientation_range + ORIENTATION_SLACK
        if np.any(np.abs(world_T_goal[:3, 3] - centre) > half) or np.any(turned):
            from urplanner_core.geometry.boxes import matrix_to_quat_xyzw

            region["center"] = world_T_goal[:3, 3].tolist()
            region["orientation"] = matrix_to_quat_xyzw(world_T_goal[:3, :3]).tolist()
        data["target_region"] = region
        key = json.dumps([scene.content_hash, region], sort_keys=True, default=str)
        name = f"auto_{hashlib.sha256(key.encode()).hexdigest()[:10]}"
        data["name"] = name
        folder = self.workdir / name
        folder.mkdir(parents=True, exist_ok=True)
        cell = scene_from_dict(data, scene.source, name=name, robot=scene.robot)
        path = folder / "scene.yaml"
        save_scene(cell, path)
        if load_scene(path).content_hash != cell.content_hash:
            raise SceneError(f"robot '{scene.robot_ref}' cannot be saved in a scene file")
        return name, path

    def _train(self, name: str, scene_path: Path) -> None:
        job = TrainJob(name, scene_path, self.workdir / name / "run", self.train_args)
        try:
            (result,) = run_jobs([job], address=self.address)
            info = {"training_time_s": round(result.training_time_s, 1), "auto": True}
            entry = self.library.add(name, result.policy, load_scene(scene_path), info=info)
        except (JobError, LibraryError, SceneError, OSError) as exc:
            self.last_error = str(exc)
            if self.on_error is not None:
                self.on_error(str(exc))
        else:
            if self.on_added is not None:
                self.on_added(entry)
        finally:
            with self._lock:
                self._running = None
