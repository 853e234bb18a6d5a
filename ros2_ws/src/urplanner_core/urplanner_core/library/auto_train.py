"""Sub-policies trained in the background for queries no library entry applies to.

:class:`SubPolicyTrainer` is the trainer of :class:`~urplanner_core.library.live.
LivePlanner`: a query no entry applies to asks it (:meth:`SubPolicyTrainer.request`) for a
sub-policy of the current scene (its obstacles as occupancy, a target region holding the
goal). It trains one at a time, as a ``urplanner train`` child process
(:mod:`urplanner_core.training.jobs`), within bounds:

- **Settle time.** A training starts only for a layout that has held still: the scene
  (content hash) unchanged for ``settle_s`` seconds since the planner got it (an update,
  or the start: :meth:`SubPolicyTrainer.observe`). A box that keeps moving starts nothing
  until it stops. The clock is injected (``clock``).
- **Validation gate.** A finished sub-policy joins the library only if, on
  ``validation_goals`` feasible goals of its cell (seeded draws from its target region,
  planned from the cell's start through the learned-only service pipeline), it answers more
  than what answered them before: the entry the library retrieves for each goal in the
  cell, planned as the live planner plans it, else the fallback, which gives no learned
  answer (:func:`validate_sub_policy`). One that does not beat it is not added (the message
  gives both counts), and its query is not trained again while the trainer lives.
- **Cap.** At most ``max_entries`` auto entries (``info: {auto: true}``): one more evicts
  the oldest auto entry (manifest order) in the same manifest write. Entries built by hand
  or by ``library build`` are never evicted.
- **Where it writes.** Only into the library folder and the run folder it is given, never
  under the shipped ``models/`` (:func:`write_refusal`; refused at construction with
  :class:`~urplanner_core.library.library.LibraryError`).
- **Stopping.** :meth:`SubPolicyTrainer.close` takes no new trainings, ends a running child
  (SIGTERM, SIGKILL after ``grace_s``) and joins the thread; the run keeps its checkpoint,
  so the same query resumes it later.
"""

from __future__ import annotations

import hashlib
import json
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from urplanner_core.agents.policy import Policy, PolicyError, load_policy
from urplanner_core.evaluation.workcell import Feasibility
from urplanner_core.library.library import (
    DEFAULT_GOAL_MARGIN,
    ORIENTATION_SLACK,
    LibraryEntry,
    LibraryError,
    PolicyLibrary,
    rotation_rpy,
)
from urplanner_core.library.live import adopted, planning_scene
from urplanner_core.planning.pipeline import PipelineConfig, PlanningPipeline, PlanningRequest
from urplanner_core.planning.service_planner import learned_pipeline
from urplanner_core.robot.model import RobotModelError, models_dir
from urplanner_core.scene.scene import Scene, SceneError, load_scene, save_scene, scene_from_dict
from urplanner_core.training.jobs import (
    STOP_GRACE_S,
    JobError,
    JobStopped,
    TrainJob,
    job_identity,
    run_jobs,
)
from urplanner_core.training.recipe import SUB_POLICY

#: ``urplanner train`` options of a background sub-policy (the sub-policy recipe).
DEFAULT_TRAIN_ARGS: tuple[str, ...] = SUB_POLICY.args()
#: Seconds a layout must hold still before a query trains for it.
DEFAULT_SETTLE_S = 10.0
#: Auto entries a library keeps at most (the oldest is evicted for a new one).
DEFAULT_MAX_ENTRIES = 4
#: Goals of the validation gate.
DEFAULT_VALIDATION_GOALS = 5
#: Seconds :meth:`SubPolicyTrainer.close` waits for the training thread.
CLOSE_TIMEOUT_S = 10.0


def write_refusal(path: str | Path, what: str) -> str | None:
    """Why background training may not write into ``path`` (``None``: it may): a folder
    under the shipped ``models/`` (:func:`~urplanner_core.robot.model.models_dir`)."""
    try:
        shipped = models_dir().resolve()
    except RobotModelError:
        return None
    resolved = Path(path).resolve()
    if resolved == shipped or resolved.is_relative_to(shipped):
        return (
            f"the {what} {path} is part of the models shipped with URPlanner ({shipped}), "
            "which background training never writes: name a writable library directory of "
            "your own (copy this library there to start from its entries)"
        )
    return None


@dataclass(frozen=True)
class Validation:
    """The gate's verdict on a new sub-policy.

    Attributes:
        goals: validation goals planned (0: no gate).
        new: those the new sub-policy answered (learned-only service pipeline).
        before: those what answered before answered learned.
        answered_before: per goal, the entry that answered before, or ``"the fallback"``.
    """

    goals: int
    new: int
    before: int
    answered_before: tuple[str, ...] = ()

    @property
    def passed(self) -> bool:
        """It beats what answered before (or there was no gate)."""
        return self.goals == 0 or self.new > self.before

    def text(self) -> str:
        """Both counts in words."""
        if self.goals == 0:
            return "no validation gate"
        who = ", ".join(sorted(set(self.answered_before)))
        return (
            f"it answered {self.new} of {self.goals} validation goals learned, what answered "
            f"them before ({who}) {self.before}"
        )

    def record(self) -> dict[str, object]:
        """The manifest's ``info.validation``."""
        return {
            "goals": self.goals,
            "new": self.new,
            "before": self.before,
            "answered_before": sorted(set(self.answered_before)),
        }


def validate_sub_policy(
    library: PolicyLibrary,
    name: str,
    cell: Scene,
    policy: Policy,
    goals: int,
    config: PipelineConfig | None = None,
    seed: int = 0,
    stop: threading.Event | None = None,
) -> Validation:
    """The validation gate (module docstring): ``policy`` (sub-policy ``name``, trained
    for ``cell``) against what ``library`` answers in ``cell``, on ``goals`` feasible goals
    drawn with ``default_rng(seed)``, each planned from the cell's start with the fallback
    off (``config``'s other settings). ``stop`` ends it early (the counts so far).
    Raises ``ValueError`` when the cell's target region has no feasible goal."""
    if goals == 0:
        return Validation(0, 0, 0)
    fresh = learned_pipeline(cell, {name: policy}, config)
    feasible = Feasibility(cell)
    rng = np.random.default_rng(seed)
    pipelines: dict[str, PlanningPipeline] = {}
    new = before = 0
    who: list[str] = []
    for g in range(goals):
        if stop is not None and stop.is_set():
            break
        goal = _feasible_goal(cell, rng, feasible)
        start = cell.start_configuration
        answer = fresh.plan(PlanningRequest(goal, start, policy=name), np.random.default_rng(g))
        new += bool(answer.success)
        entry, _ = library.retrieve(cell, goal)
        if entry is None:
            who.append("the fallback")
            continue
        who.append(entry.name)
        pipe = pipelines.get(entry.name)
        if pipe is None:
            scene = planning_scene(entry, cell)
            pipe = learned_pipeline(scene, {entry.name: adopted(entry.policy, scene)}, config)
            pipelines[entry.name] = pipe
        old = pipe.plan(PlanningRequest(goal, start, policy=entry.name), np.random.default_rng(g))
        before += bool(old.success)
    return Validation(len(who), new, before, tuple(who))


def _feasible_goal(cell: Scene, rng: np.random.Generator, feasible: Feasibility) -> np.ndarray:
    region = cell.target_region
    for _ in range(200):
        pos, rot = region.sample(rng, 1)
        goal = cell.goal_in_base(pos[0], rot[0])
        if feasible(goal, rng):
            return goal
    raise ValueError(f"cell '{cell.name}': no feasible validation goal in 200 draws")


class SubPolicyTrainer:
    """Trains one sub-policy at a time in the background and adds it to ``library``
    (module docstring).

    Args:
        library: where finished sub-policies go.
        workdir: run folders (``workdir/NAME/ID``; a killed server's run resumes there).
        train_args: ``urplanner train`` options of each run.
        on_added: called (from the training thread) with each entry added.
        on_error: called with the message of a failed run.
        address: a Ray address for the job (``None``: a local child process).
        settle_s: seconds a layout must hold still before a query trains for it.
        max_entries: auto entries kept at most (>= 1).
        validation_goals: goals of the validation gate (0: every finished one joins).
        config: the pipeline settings the gate plans with (fallback off).
        on_note: called with what else happened (not added by the gate, evictions).
        clock: seconds, monotonic (the settle time).
        grace_s: seconds a stopped child has between SIGTERM and SIGKILL.

    Raises :class:`LibraryError` for a library or run folder it may not write
    (:func:`write_refusal`) and ``ValueError`` for a setting out of range.
    """

    def __init__(
        self,
        library: PolicyLibrary,
        workdir: str | Path,
        train_args: Sequence[str] = DEFAULT_TRAIN_ARGS,
        on_added: Callable[[LibraryEntry], None] | None = None,
        on_error: Callable[[str], None] | None = None,
        address: str | None = None,
        *,
        settle_s: float = DEFAULT_SETTLE_S,
        max_entries: int = DEFAULT_MAX_ENTRIES,
        validation_goals: int = DEFAULT_VALIDATION_GOALS,
        config: PipelineConfig | None = None,
        on_note: Callable[[str], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
        grace_s: float = STOP_GRACE_S,
    ) -> None:
        if not (math.isfinite(settle_s) and settle_s >= 0):
            raise ValueError(f"SubPolicyTrainer: settle_s must be >= 0 s, got {settle_s}")
        if max_entries < 1:
            raise ValueError(f"SubPolicyTrainer: max_entries must be >= 1, got {max_entries}")
        if validation_goals < 0:
            raise ValueError(
                f"SubPolicyTrainer: validation_goals must be >= 0, got {validation_goals}"
            )
        for what, folder in (("library", library.root), ("run folder", Path(workdir))):
            refusal = write_refusal(folder, what)
            if refusal is not None:
                raise LibraryError(refusal)
        self.library = library
        self.workdir = Path(workdir)
        self.train_args = tuple(train_args)
        self.on_added = on_added
        self.on_error = on_error
        self.on_note = on_note
        self.address = address
        self.settle_s = float(settle_s)
        self.max_entries = int(max_entries)
        self.validation_goals = int(validation_goals)
        self.config = config
        self.grace_s = grace_s
        self._clock = clock
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._closed = False
        self._thread: threading.Thread | None = None
        self._running: str | None = None
        self._layout: str | None = None
        self._since = clock()
        self._rejected: dict[str, str] = {}
        self.last_error: str | None = None
        self.last_note: str | None = None

    @property
    def running(self) -> str | None:
        """Name of the sub-policy in training, ``None`` when idle."""
        return self._running

    @property
    def closed(self) -> bool:
        """:meth:`close` was called: no training starts any more."""
        return self._closed

    def join(self, timeout: float | None = None) -> bool:
        """Wait for the running training; ``True`` when none is running afterwards."""
        thread = self._thread
        if thread is not None:
            thread.join(timeout)
        return self._running is None

    def close(self, timeout: float = CLOSE_TIMEOUT_S) -> bool:
        """Stop: no new trainings; a running child is ended (SIGTERM, SIGKILL after
        ``grace_s``) and the thread joined within ``timeout``. ``True`` when no training
        runs afterwards. Idempotent."""
        with self._lock:
            self._closed = True
        self._stop.set()
        return self.join(timeout)

    def observe(self, scene: Scene) -> None:
        """The planner's scene is now ``scene``: when its layout (content hash) differs
        from the last one, the settle time starts again."""
        with self._lock:
            self._observe(scene)

    def _observe(self, scene: Scene) -> None:
        if scene.content_hash != self._layout:
            self._layout = scene.content_hash
            self._since = self._clock()

    def request(self, scene: Scene, base_T_goal: np.ndarray) -> str:
        """Start training a sub-policy for ``scene`` and the goal, unless the layout has
        not held still for ``settle_s``, one is running, or this query was trained
        already; returns what happened, for the response message."""
        with self._lock:
            if self._closed:
                return "background training is stopped (the trainer was closed)"
            self._observe(scene)
            held = self._clock() - self._since
            if held < self.settle_s:
                return (
                    f"no sub-policy trains yet: the scene changed {held:.1f} s ago, and "
                    f"training starts for a layout unchanged for {self.settle_s:g} s"
                )
            if self._running is not None:
                return f"sub-policy '{self._running}' is being trained already"
            try:
                name, cell = self._cell(scene, base_T_goal)
            except (SceneError, OSError, ValueError) as exc:
                return f"no sub-policy can be trained for this scene ({exc})"
            if name in self.library.names():
                return f"sub-policy '{name}' was trained for this query already"
            if name in self._rejected:
                return (
                    f"sub-policy '{name}' was trained for this query already and not added: "
                    f"{self._rejected[name]}"
                )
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

    def _evictions(self) -> list[str]:
        """The oldest auto entries to drop so that one more keeps ``max_entries``."""
        auto = [e.name for e in self.library.entries if e.auto]
        return auto[: max(0, len(auto) + 1 - self.max_entries)]

    def _note(self, message: str) -> None:
        self.last_note = message
        if self.on_note is not None:
            self.on_note(message)

    def _train(self, name: str, scene_path: Path) -> None:
        evicted: list[str] = []
        try:
            cell = load_scene(scene_path)
            folder = self.workdir / name / job_identity(cell.content_hash, self.train_args)[:16]
            job = TrainJob(name, scene_path, folder, self.train_args)
            (result,) = run_jobs(
                [job], address=self.address, stop=self._stop, grace_s=self.grace_s
            )
            policy = load_policy(result.policy, cell)
            verdict = validate_sub_policy(
                self.library, name, cell, policy, self.validation_goals, self.config,
                stop=self._stop,
            )  # fmt: skip
            if self._stop.is_set():
                return
            if not verdict.passed:
                with self._lock:
                    self._rejected[name] = verdict.text()
                self._note(f"sub-policy '{name}' trained but not added: {verdict.text()}")
                return
            evicted = self._evictions()
            info = {
                "training_time_s": round(result.training_time_s, 1),
                "auto": True,
                "validation": verdict.record(),
            }
            entry = self.library.add(name, result.policy, cell, info=info, evict=evicted)
        except JobStopped:
            return
        except (JobError, LibraryError, SceneError, PolicyError, OSError, ValueError) as exc:
            self.last_error = str(exc)
            if self.on_error is not None:
                self.on_error(str(exc))
        else:
            if evicted:
                self._note(
                    f"evicted the oldest auto sub-policies {', '.join(evicted)} (at most "
                    f"{self.max_entries} auto entries)"
                )
            if self.on_added is not None:
                self.on_added(entry)
        finally:
            with self._lock:
                self._running = None
