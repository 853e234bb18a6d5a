"""Training loop (Algorithm 2): episodes in the parameterized space, metrics, checkpoints.

Outputs in ``out``: ``metrics.jsonl`` (one JSON object per episode), ``checkpoint.pt``
(agent, optimizers, replay memory, every RNG state; written atomically every
``checkpoint_every`` episodes), ``policy.pt`` (see :mod:`urplanner_core.agents.policy`),
``training.png`` and ``summary.json``. With an expert memory (EM), batches mix in
B_EM = clip(⌊t/T_B⌋, 0, B_EM_max) expert rows (data compensation, Eq. 5.6); with a
:class:`~urplanner_core.agents.bc.HybridPolicy` the executed action is Eq. 5.5's
μ_BC(s) + φ ā (then φ ā after N_D steps) while IM stores the agent's ā (Algorithm 2), and
the policy file carries the hybrid. ``resume=True`` continues from the checkpoint,
dropping metrics rows written after it, so a run killed at any point (even SIGKILL)
resumes to exactly the metrics of an uninterrupted run.

Nothing of a run is lost or silently changed: a directory that already holds a run is
refused unless the run is resumed or explicitly overwritten (:func:`check_out`); resuming
refuses settings that differ from the checkpoint's (naming each differing field); a metrics
line that does not parse is reported and moved to ``metrics.corrupt.jsonl``, never
dropped; every file is written atomically (a temporary file renamed over the target).
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from urplanner_core.agents.agent import ActorCriticAgent
from urplanner_core.agents.bc import HybridPolicy
from urplanner_core.agents.buffer import ReplayBuffer, expert_count, sample_mixed
from urplanner_core.agents.config import AgentConfig, algorithm_config
from urplanner_core.agents.policy import save_policy
from urplanner_core.config_fields import check_ranges, in_range
from urplanner_core.demonstrations import DEMOS_FILE, Demonstrations
from urplanner_core.env.reach_env import EnvConfig, ReachEnv
from urplanner_core.env.space import in_collision
from urplanner_core.errors import UserError
from urplanner_core.safe_io import (
    CHECKPOINT_LIMIT,
    InputFileError,
    OutputFileError,
    open_bounded,
    read_bytes_bounded,
    write_atomically,
)
from urplanner_core.scene.scene import Scene
from urplanner_core.training.calls import CallConfig, CallSampler

CHECKPOINT_FORMAT = "urplanner-checkpoint"
#: Files whose presence makes a directory a training run.
RUN_MARKERS = ("metrics.jsonl", "checkpoint.pt", "policy.pt")
#: Everything a run writes in its directory (``overwrite`` removes these first; the
#: expert cache ``expert/`` and bags are kept).
RUN_FILES = (
    *RUN_MARKERS,
    "metrics.corrupt.jsonl",
    "policy_best.pt",
    "policy_best.json",
    "summary.json",
    "training.png",
)
#: Settings keys → the ``urplanner train`` flag that sets them (for resume mismatches).
SETTING_FLAGS = {
    "algorithm": "--algo/--critics",
    "seed": "--seed",
    "env.zeta": "--zeta",
    "env.obstacle_reward": "--reward",
    "env.max_steps": "--max-steps",
    "expert": "--expert",
    "use": "--use",
    "init_from": "--init-from",
    "bc_start": "--bc-start",
    "bc_rounds": "--bc-rounds",
}


class RunError(UserError, ValueError):
    """A run cannot start or resume as asked (output directory, checkpoint, settings)."""


def check_out(out: Path, resume: bool, overwrite: bool = False) -> None:
    """Refuse an output directory a run may not use, before anything is built or written.

    ``out`` must be a writable directory, or one that can be created (its nearest existing
    ancestor a writable directory). Without ``resume`` it must not hold a run
    (:data:`RUN_MARKERS`) unless ``overwrite``; with ``resume`` it must hold
    ``checkpoint.pt``. Raises :class:`RunError`; changes nothing on disk.
    """
    out = Path(out)
    if resume and overwrite:
        raise RunError("--resume and --overwrite exclude each other")
    if out.exists() and not out.is_dir():
        raise RunError(f"{out}: --out exists and is not a directory")
    existing = out
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise RunError(f"{out}: cannot create the output directory: {existing} is a file")
    try:
        with tempfile.TemporaryFile(dir=existing):
            pass
    except OSError as exc:
        why = exc.strerror or exc
        raise RunError(f"{out}: cannot write the output directory ({existing}): {why}") from None
    found = [name for name in RUN_MARKERS if (out / name).exists()]
    if resume:
        if not (out / "checkpoint.pt").exists():
            raise RunError(f"{out / 'checkpoint.pt'}: no checkpoint to resume from")
    elif found and not overwrite:
        raise RunError(
            f"{out}: already holds a training run ({', '.join(found)}); pass --resume to "
            "continue it, --overwrite to replace it, or choose another --out"
        )


def write_atomic(path: Path, data: str | bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file renamed over it
    (:class:`~urplanner_core.safe_io.OutputFileError` when the disk is full: no temporary
    file is left and ``path`` is unchanged)."""
    path = Path(path)
    raw = data.encode() if isinstance(data, str) else data
    write_atomically(
        path, lambda tmp: tmp.write_bytes(raw), "file", path.with_name(f".{path.name}.tmp")
    )


def _read_run_file(path: Path, what: str) -> bytes:
    """A file of the run directory, read bounded (:class:`RunError` for a FIFO, a device or
    an unreadable file)."""
    try:
        return read_bytes_bounded(path, what, CHECKPOINT_LIMIT)
    except InputFileError as exc:
        raise RunError(str(exc)) from None
    except OSError as exc:
        raise RunError(f"{path}: cannot read the {what}: {exc.strerror or exc}") from None


def _flat(value: object, prefix: str = "") -> dict[str, object]:
    """Nested mappings → ``{"a.b": leaf}``."""
    if isinstance(value, dict):
        out: dict[str, object] = {}
        for key, item in value.items():
            out.update(_flat(item, f"{prefix}.{key}" if prefix else str(key)))
        return out
    return {prefix: value}


@dataclass(frozen=True)
class TrainConfig:
    """One training run.

    Attributes:
        algo: ``ddpg`` | ``td3`` | ``e3ac`` | ``ape2``.
        critics: K (``None`` = the algorithm's default; for APE2 it also picks the base).
        episodes: number of episodes to train.
        seed: seeds the networks, exploration, goals and replay sampling.
        out: output directory.
        checkpoint_every: episodes between checkpoints.
        env: environment settings.
        calls: the distribution of start states, goals and moving goals episodes are drawn
            from (:mod:`urplanner_core.training.calls`; ``CallConfig.paper()`` is the paper's:
            the scene's start toward fixed goals of the region).
        agent_overrides: AgentConfig fields to override (e.g. ``{"batch_size": 32}``).
        stop_success: stop early once the rolling success rate reaches this (``None``: never).
        stop_validation: with ``eval_every``, stop early once a validation's success reaches
            this (``None``: never); the validated policy is ``policy_best.pt``
            (``urplanner fit`` stops a run whose policy answers the cell's calls).
        rolling_window: episodes in the rolling success rate.
        expert_period: T_B of Eq. 5.6 (interaction steps per extra expert row).
        expert_max: B_EM_max of Eq. 5.6.
        expert: where the EM came from, recorded in the policy's metadata: ``None`` (no
            expert data), ``ed2`` (trajectories diffused by ED2), ``rl`` (rollouts of a
            trained policy, DC-RL) or ``demos`` (the RRTConnect demonstrations themselves).
            The caller builds the EM / BC network and passes them to :class:`Trainer`
            (``urplanner train --expert`` does).
        use: ``dc`` (data compensation, Eq. 5.6) or ``bc`` (BC hybrid policy, Eq. 5.5).
        demos_per_area: k, demonstrations per sub-area behind the EM (provenance).
        expert_info: further provenance (ED2 settings, yield, …) for metadata and summary.
        eval_every: every this many episodes (0 = never) the current policy is evaluated
            on ``eval_goals`` calls of each validation class (:meth:`Trainer.
            validation_classes`) through the planner service's pipeline (fallback off,
            request tolerance 1 mm / 0.01 rad, timed, exact-checked), and kept as
            ``policy_best.pt`` (+ ``policy_best.json``) when it beats the best so far
            (ties: the shorter mean TCP path). These validation goals are drawn with
            :data:`VALIDATION_SEED`, not the test goals of ``urplanner eval`` (seed 1000), so
            choosing the best policy does not select on the test set. DRL runs are not
            monotone: a later policy can be worse than an earlier one. The evaluation has its
            own generators (training is unchanged by it) and its wall time is not counted in
            the training time.
        eval_goals: goals of each evaluation.
        init_from: a policy file whose networks the run starts from (transfer learning: same
            robot, algorithm shape and observation; the scene may differ). ``None``: from
            scratch. With ``eval_every``, the base policy is validated before the first
            episode (as episode 0), so ``policy_best.pt`` is never worse than the base.
        critic_warmup: with ``init_from``, the first this many updates train the critics
            alone (the actor stays the base's): the base's critics valued another cell, and
            full actor updates through them undo a policy that already works (a transfer
            run without it fell from 93 % to 40 % validation by episode 75). 0 = none;
            with ``bc_start`` the same for the cloned actor; otherwise it does nothing.
        bc_start: with an expert memory used for data compensation, this many gradient
            steps of behaviour cloning (:mod:`urplanner_core.training.clone`: MSE on EM's
            demonstrations at full speed and noisy copies labelled back onto them) before
            the first episode: the actor starts as μ_BC, its anchor
            (``AgentConfig.anchor``) is μ_BC, the first ``critic_warmup`` updates train the
            critics alone, and μ_BC is validated as episode 0 (with ``eval_every``), so
            ``policy_best.pt`` is never worse than the clone. DC alone leaves the actor to
            find the demonstrated way through the critics; on generated shelf cells 50
            APE2:5C episodes with DC validated 0 % where μ_BC alone validated 73 %. The
            clone is seeded by ``seed``, so a resume rebuilds the anchor (the same without
            ``bc_rounds``; the expert's plans are time-limited). 0 = off.
        bc_rounds: with ``bc_start``, correction rounds before the run: μ_BC is rolled
            out on training calls, IK + RRTConnect plans from where it fails join the
            expert memory, and μ_BC is fitted again (DAgger-style,
            :mod:`urplanner_core.training.clone`). 0 = the clone of EM alone.
        validate_by: with ``bc_rounds``, the wall-clock time (``time.time()``) by which the
            clone should be validated: a correction round starts only if its longest time
            (its plans' budget and a fit) ends before then, so a run given a deadline
            (``urplanner fit``: the budget's end less one validation cycle) validates its
            clone in time rather than being stopped in its rounds with nothing validated.
            When, not what: not among the settings a resume checks. ``None``: every round.
        threads: torch intra-op threads of the run (0 = one per CPU core). The default, 1,
            lets several runs share a machine; on an otherwise idle machine more threads
            make each update faster (APE2:5C on 2 cores: ~1.3x per interaction). Results
            can differ in the last bits between thread counts (parallel reductions).
    """

    algo: str = "ape2"
    critics: int | None = field(default=None, metadata=in_range(1, 64))
    episodes: int = field(default=300, metadata=in_range(1, 10_000_000))
    seed: int = field(default=0, metadata=in_range(0, 2**32 - 1))
    out: Path = Path("runs/train")
    checkpoint_every: int = field(default=25, metadata=in_range(1))
    env: EnvConfig = field(default_factory=EnvConfig)
    calls: CallConfig = field(default_factory=CallConfig)
    agent_overrides: dict[str, object] = field(default_factory=dict)
    stop_success: float | None = field(default=None, metadata=in_range(0, 1, low_open=True))
    stop_validation: float | None = field(
        default=None, metadata=in_range(0, 1, low_open=True)
    )
    rolling_window: int = field(default=100, metadata=in_range(1))
    expert_period: float = field(default=2e3, metadata=in_range(0, low_open=True))
    expert_max: int = field(default=32, metadata=in_range(0))
    expert: str | None = None
    use: str = "dc"
    demos_per_area: int = field(default=1, metadata=in_range(1))
    expert_info: dict[str, object] = field(default_factory=dict)
    eval_every: int = field(default=0, metadata=in_range(0))
    eval_goals: int = field(default=20, metadata=in_range(1, 100_000))
    threads: int = field(default=1, metadata=in_range(0, 1024))
    init_from: Path | None = None
    critic_warmup: int = field(default=2000, metadata=in_range(0))
    bc_start: int = field(default=0, metadata=in_range(0, 10_000_000))
    bc_rounds: int = field(default=0, metadata=in_range(0, 100))
    validate_by: float | None = None

    def __post_init__(self) -> None:
        if self.threads < 0:
            raise ValueError(f"TrainConfig.threads must be >= 0 (0: all cores): {self.threads}")
        if self.expert not in (None, "ed2", "rl", "demos"):
            raise ValueError(
                f"TrainConfig.expert must be None, 'ed2', 'rl' or 'demos': {self.expert!r}"
            )
        if self.use not in ("dc", "bc"):
            raise ValueError(f"TrainConfig.use must be 'dc' or 'bc', got {self.use!r}")
        if self.expert_period <= 0 or self.expert_max < 0 or self.demos_per_area < 1:
            raise ValueError(
                "TrainConfig: expert_period must be > 0, expert_max >= 0, demos_per_area >= 1"
            )
        if self.eval_every < 0 or self.eval_goals < 1:
            raise ValueError("TrainConfig: eval_every must be >= 0 and eval_goals >= 1")
        if self.bc_start and self.use != "dc":
            raise ValueError("TrainConfig.bc_start needs --use dc (data compensation)")
        check_ranges(self)

    def agent_config(self) -> AgentConfig:
        """The AgentConfig this run trains."""
        return algorithm_config(self.algo, self.critics, **self.agent_overrides)


#: Seed of the goals the periodic evaluation validates on (``urplanner eval`` tests on 1000).
VALIDATION_SEED = 4242


def _rng_state(rng: np.random.Generator) -> dict[str, object]:
    return rng.bit_generator.state


def _set_rng_state(rng: np.random.Generator, state: dict[str, object]) -> None:
    rng.bit_generator.state = state


def set_threads(threads: int) -> None:
    """Use ``threads`` torch intra-op threads (0: one per CPU core)."""
    torch.set_num_threads(threads or os.cpu_count() or 1)


class Trainer:
    """Trains one agent on one scene; ``run()`` returns the per-episode metrics."""

    def __init__(
        self,
        scene: Scene,
        config: TrainConfig,
        expert: ReplayBuffer | None = None,
        on_episode: Callable[[dict[str, object]], None] | None = None,
        hybrid: HybridPolicy | None = None,
        experiment: dict[str, object] | None = None,
    ) -> None:
        """``experiment``: the experiment this run belongs to (JSON values), recorded in
        the policy's metadata (:func:`urplanner_core.training.experiment.build_trainer`
        passes it)."""
        set_threads(config.threads)
        self.experiment = experiment
        self.scene = scene
        self.config = config
        self.out = Path(config.out)
        self.env = ReachEnv(scene, config.env, np.random.default_rng(config.seed + 1))
        self.rng = np.random.default_rng(config.seed)
        self.calls = CallSampler(
            scene,
            config.calls,
            self.env.joint_bounds,
            lambda q: in_collision(scene, q),
        )
        offset, scale = self.env.observation_normalization()
        self.agent = ActorCriticAgent(
            self.env.obs_dim,
            self.env.action_dim,
            config.agent_config(),
            config.seed,
            offset,
            scale,
        )
        self.base_metadata: dict[str, object] = {}
        if config.init_from is not None:
            self._init_from(Path(config.init_from))
        self.memory = ReplayBuffer(
            self.agent.config.memory_capacity, self.env.obs_dim, self.env.action_dim
        )
        self.expert = expert
        self._expert_given = expert.size() if expert is not None else 0
        self.hybrid = hybrid
        self.on_episode = on_episode
        self.episode = 0
        self.total_steps = 0
        self.elapsed = 0.0
        self.metrics: list[dict[str, object]] = []
        #: Where run notes go (a resume's recovered metrics lines); default: stderr.
        self.note: Callable[[str], None] = lambda text: print(
            f"urplanner: train: {text}", file=sys.stderr
        )
        if config.bc_start:
            if expert is None or expert.size() == 0:
                raise RunError("--bc-start needs expert data (--expert ed2, rl or demos)")
            self._clone_expert()

    def _init_from(self, path: Path) -> None:
        from urplanner_core.agents.policy import PolicyError, load_policy

        base = load_policy(path)
        robot = self.scene.robot
        if base.robot != robot.name or base.joint_names != tuple(robot.joint_names):
            raise PolicyError(f"{path}: trained for robot '{base.robot}', not '{robot.name}'")
        try:
            self.agent.init_from(base.agent)
        except ValueError as exc:
            raise PolicyError(f"{path}: {exc}") from None
        self.base_metadata = {
            "init_from": str(path),
            "init_from_scene": base.scene_name,
            "init_from_training_time_s": float(base.metadata.get("training_time_s", 0.0)),
        }

    # -- checkpoints -------------------------------------------------------------------
    @property
    def checkpoint_path(self) -> Path:
        """``out/checkpoint.pt``."""
        return self.out / "checkpoint.pt"

    @property
    def metrics_path(self) -> Path:
        """``out/metrics.jsonl``."""
        return self.out / "metrics.jsonl"

    @property
    def corrupt_metrics_path(self) -> Path:
        """``out/metrics.corrupt.jsonl``: metrics lines a resume could not parse."""
        return self.out / "metrics.corrupt.jsonl"

    def settings(self) -> dict[str, object]:
        """Every setting that shapes the run's episodes and updates, as JSON data: recorded
        in each checkpoint, and a resume must match it (:meth:`load_checkpoint`). Not the
        episode count, checkpoint period, early stop, validation or threads."""
        cfg = self.config
        agent = {
            f.name: list(v) if isinstance(v := getattr(self.agent.config, f.name), tuple) else v
            for f in dataclasses.fields(self.agent.config)
        }
        return {
            "algorithm": self.agent.config.name,
            "agent": agent,
            "seed": cfg.seed,
            "env": dataclasses.asdict(cfg.env),
            "calls": cfg.calls.as_dict(),
            "rolling_window": cfg.rolling_window,
            "expert": cfg.expert,
            "use": cfg.use,
            "demos_per_area": cfg.demos_per_area,
            "expert_period": cfg.expert_period,
            "expert_max": cfg.expert_max,
            # The memory as given: bc_rounds' corrections are planned again on a resume.
            "expert_transitions": self._expert_given,
            "hybrid": (
                {"phi": self.hybrid.phi, "n_d": self.hybrid.n_d} if self.hybrid else None
            ),
            "init_from": str(cfg.init_from) if cfg.init_from is not None else None,
            "critic_warmup": cfg.critic_warmup if self._warm_start else 0,
            "bc_start": cfg.bc_start,
            "bc_rounds": cfg.bc_rounds,
        }

    @property
    def _warm_start(self) -> bool:
        """Whether the actor starts from a working policy (a base or μ_BC)."""
        return self.config.init_from is not None or self.config.bc_start > 0

    def _clone_expert(self) -> None:
        """``bc_start``: μ_BC of the expert memory (after ``bc_rounds`` correction rounds,
        which grow the memory) becomes the actor, its target and its anchor
        (:class:`TrainConfig`, :mod:`urplanner_core.training.clone`)."""
        import copy

        from urplanner_core.training.clone import clone_expert

        bc, self.expert, report = clone_expert(
            self.scene,
            self.env,
            self.expert,
            self.calls,
            self.agent.config.hidden,
            self.config.bc_start,
            self.config.seed,
            self.config.bc_rounds,
            report=self.note,
            deadline=self.config.validate_by,
        )
        agent = self.agent
        agent.actor.load_state_dict(bc.actor.state_dict())
        agent.actor_target.load_state_dict(bc.actor.state_dict())
        if agent.config.anchor > 0:
            agent.anchor_actor = copy.deepcopy(agent.actor).requires_grad_(False)
        self.base_metadata.update(report.to_dict())

    def _check_settings(self, recorded: object) -> None:
        """Refuse a resume whose settings differ from the checkpoint's, naming them."""
        where = self.checkpoint_path
        if not isinstance(recorded, str):
            raise RunError(
                f"{where}: the checkpoint records no run settings (written by an older "
                "version), so a resume cannot be checked; start a new run"
            )
        try:
            then = _flat(json.loads(recorded))
        except json.JSONDecodeError:
            raise RunError(f"{where}: the checkpoint's run settings are corrupt") from None
        now = _flat(json.loads(json.dumps(self.settings())))
        differ = []
        for key in sorted(set(then) | set(now)):
            if then.get(key, "(unset)") != now.get(key, "(unset)"):
                flag = SETTING_FLAGS.get(key)
                differ.append(
                    f"{key} {then.get(key, '(unset)')!r} → {now.get(key, '(unset)')!r}"
                    + (f" ({flag})" if flag else "")
                )
        if differ:
            raise RunError(
                f"{where}: --resume with settings that differ from the checkpoint's: "
                f"{'; '.join(differ)}. Resume with the run's settings, or start a new run "
                "(--overwrite or another --out)"
            )

    def save_checkpoint(self) -> None:
        """Write the full training state atomically."""
        memory = {
            k: torch.from_numpy(v) if isinstance(v, np.ndarray) else v
            for k, v in self.memory.state_dict().items()
        }
        state = {
            "format": CHECKPOINT_FORMAT,
            "scene_hash": self.scene.content_hash,
            "algorithm": self.agent.config.name,
            "settings": json.dumps(self.settings(), sort_keys=True),
            "episode": self.episode,
            "total_steps": self.total_steps,
            "elapsed": self.elapsed,
            "agent": self.agent.state_dict(),
            "base_metadata": json.dumps(self.base_metadata, sort_keys=True),
            "memory": memory,
            "rng": _rng_state(self.rng),
            "env_rng": _rng_state(self.env.rng),
            "calls": {
                k: torch.from_numpy(v) if isinstance(v, np.ndarray) else v
                for k, v in self.calls.state_dict().items()
            },
        }
        write_atomically(
            self.checkpoint_path, lambda tmp: torch.save(state, tmp), "training checkpoint"
        )

    def load_checkpoint(self) -> None:
        """Restore :meth:`save_checkpoint` output and the metrics rows it covers.

        Raises :class:`RunError` for a missing, unreadable or foreign checkpoint, or one
        whose run settings differ from this run's (:meth:`settings`). Metrics lines that do
        not parse are moved to :attr:`corrupt_metrics_path` and reported.
        """
        where = self.checkpoint_path
        try:
            with open_bounded(where, "training checkpoint", CHECKPOINT_LIMIT) as handle:
                state = torch.load(handle, map_location="cpu", weights_only=True)
        except FileNotFoundError:
            raise RunError(f"{where}: no checkpoint to resume from") from None
        except InputFileError as exc:
            raise RunError(str(exc)) from None
        except Exception as exc:  # torch raises many types for truncated/corrupt archives
            raise RunError(f"{where}: unreadable checkpoint ({exc})") from None
        if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
            raise RunError(f"{where}: not a URPlanner checkpoint")
        if state.get("scene_hash") != self.scene.content_hash:
            raise RunError(f"{where}: checkpoint is for another scene")
        if state.get("algorithm") != self.agent.config.name:
            raise RunError(
                f"{where}: checkpoint trains {state.get('algorithm')}, not "
                f"{self.agent.config.name} (--algo/--critics)"
            )
        self._check_settings(state.get("settings"))
        try:
            self._restore(state)
        except (KeyError, TypeError, ValueError, RuntimeError) as exc:
            raise RunError(f"{where}: malformed checkpoint ({exc})") from None
        self._recover_metrics()

    def _restore(self, state: dict[str, object]) -> None:
        self.agent.load_state_dict(state["agent"])
        if isinstance(state.get("base_metadata"), str):
            self.base_metadata.update(json.loads(state["base_metadata"]))
        self.memory.load_state_dict(
            {
                k: v.numpy() if isinstance(v, torch.Tensor) else v
                for k, v in state["memory"].items()
            }
        )
        _set_rng_state(self.rng, state["rng"])
        _set_rng_state(self.env.rng, state["env_rng"])
        if "calls" in state:
            calls = state["calls"]
            self.calls.load_state_dict(
                {k: v.numpy() if isinstance(v, torch.Tensor) else v for k, v in calls.items()}
            )
        self.episode = int(state["episode"])
        self.total_steps = int(state["total_steps"])
        self.elapsed = float(state["elapsed"])

    def _recover_metrics(self) -> None:
        """The metrics rows up to the checkpoint's episode; rows after it are run again
        (reported), lines that do not parse go to :attr:`corrupt_metrics_path`."""
        rows: list[dict[str, object]] = []
        corrupt: list[str] = []
        numbers: list[int] = []
        later = 0
        text = ""
        if self.metrics_path.exists():
            raw = _read_run_file(self.metrics_path, "metrics file")
            text = raw.decode("utf-8", errors="replace")
        for number, line in enumerate(text.splitlines(), 1):
            if not line.strip():
                continue
            try:
                row = json.loads(line)
            except json.JSONDecodeError:
                row = None
            episode = row.get("episode") if isinstance(row, dict) else None
            if isinstance(episode, bool) or not isinstance(episode, int):
                corrupt.append(line)
                numbers.append(number)
            elif episode <= self.episode:
                rows.append(row)
            else:
                later += 1
        if corrupt:
            kept = ""
            if self.corrupt_metrics_path.exists():
                raw = _read_run_file(self.corrupt_metrics_path, "metrics file")
                kept = raw.decode("utf-8", errors="replace")
            write_atomic(self.corrupt_metrics_path, kept + "".join(c + "\n" for c in corrupt))
            shown = ", ".join(str(n) for n in numbers[:10]) + (", …" if len(numbers) > 10 else "")
            self.note(
                f"{self.metrics_path}: {len(corrupt)} unreadable line(s) (line {shown}) moved "
                f"to {self.corrupt_metrics_path}"
            )
        if later:
            self.note(
                f"{self.metrics_path}: {later} row(s) after the checkpoint's episode "
                f"{self.episode} are trained again"
            )
        self.metrics = rows[: self.episode]
        have = {row["episode"] for row in self.metrics}
        gaps = [e for e in range(1, self.episode + 1) if e not in have]
        if gaps:
            shown = ", ".join(str(e) for e in gaps[:10]) + (", …" if len(gaps) > 10 else "")
            self.note(
                f"{self.metrics_path}: no row for {len(gaps)} of the checkpoint's "
                f"{self.episode} episodes (episode {shown}): they stay missing, the run "
                f"continues at episode {self.episode + 1}"
            )
        self._rewrite_metrics()

    def _rewrite_metrics(self) -> None:
        write_atomic(self.metrics_path, "".join(json.dumps(r) + "\n" for r in self.metrics))

    # -- training ----------------------------------------------------------------------
    def _batch_expert_rows(self) -> int:
        if self.expert is None:
            return 0
        cfg = self.config
        return expert_count(
            self.total_steps, self.agent.config.batch_size, cfg.expert_period, cfg.expert_max
        )

    def run_episode(self) -> dict[str, object]:
        """One episode of Algorithm 2; returns its metrics row."""
        env, agent, cfg = self.env, self.agent, self.agent.config
        start = time.perf_counter()
        call = self.calls.sample(env.rng)
        obs = env.reset(call.base_T_goal, call.q_start)
        speed = self.config.calls.moving_speed
        total, collisions = 0.0, 0
        critic_losses, actor_losses = [], []
        while True:
            peek = env.peek
            if self.hybrid is not None:
                peek = self.hybrid.peek(env.peek, obs, env.steps)
            action = agent.act(obs, self.rng, explore=True, peek=peek)
            executed = action
            if self.hybrid is not None:
                executed = self.hybrid.action(obs, action, env.steps)
            result = env.step(executed)
            next_obs = result.obs
            if call.goal_end is not None:
                # The goal moved during the step: s' is the state with the goal where it is.
                next_obs = env.move_goal(call.goal_at(env.steps, speed))
            # Algorithm 2 stores the agent's ā_t, also under the hybrid policy.
            self.memory.add(obs, action, result.reward, next_obs, result.terminated)
            obs = next_obs
            total += result.reward
            collisions += int(result.collided)
            self.total_steps += 1
            if self.memory.size() >= cfg.warmup_steps:
                for _ in range(cfg.updates_per_step):
                    batch = sample_mixed(
                        self.memory,
                        self.expert,
                        self.rng,
                        cfg.batch_size,
                        self._batch_expert_rows(),
                    )
                    warm = self._warm_start and agent.updates < self.config.critic_warmup
                    info = agent.update(batch, actor=not warm)
                    critic_losses.append(info["critic_loss"])
                    if "actor_loss" in info:
                        actor_losses.append(info["actor_loss"])
            if result.terminated or result.truncated:
                break
        if result.success:
            self.calls.record(env.q)  # the arm holds this goal: a later start
        self.elapsed += time.perf_counter() - start
        self.episode += 1
        window = [r["success"] for r in self.metrics[-(self.config.rolling_window - 1) :]]
        window.append(env.episode_success)
        row = {
            "episode": self.episode,
            "reward": total,
            "success": bool(env.episode_success),
            "steps": env.steps,
            "collisions": collisions,
            "position_error": result.position_error,
            "orientation_error": result.orientation_error,
            "wall_time": self.elapsed,
            "critic_loss": float(np.mean(critic_losses)) if critic_losses else None,
            "actor_loss": float(np.mean(actor_losses)) if actor_losses else None,
            "eta": agent.eta,
            "rolling_success": float(np.mean(window)),
            "total_steps": self.total_steps,
            "start": call.start_kind,
            "moving": call.goal_end is not None,
        }
        if self.expert is not None:
            row["expert_rows"] = self._batch_expert_rows()
        return row

    def run(
        self, resume: bool = False, progress: bool = True, overwrite: bool = False
    ) -> list[dict[str, object]]:
        """Train ``config.episodes`` episodes (continuing a checkpoint with ``resume``).

        An output directory holding a run is refused (:class:`RunError`) unless
        ``resume`` (continue it) or ``overwrite`` (remove its :data:`RUN_FILES` first).
        """
        from tqdm import tqdm

        check_out(self.out, resume, overwrite)
        self.out.mkdir(parents=True, exist_ok=True)
        answered = False
        if resume:
            self.load_checkpoint()
        else:
            for name in RUN_FILES:
                (self.out / name).unlink(missing_ok=True)
            self.metrics = []
            self._rewrite_metrics()
            if self._warm_start and self.config.eval_every:
                # Transfer or μ_BC: the starting policy is validated first, so the kept
                # policy is never worse on the validation calls than the one the run
                # started from; its success is recorded (episode 0 of the time to a stable
                # policy).
                key = "init_from" if self.config.init_from is not None else "bc_start"
                first = self.evaluate_and_keep_best()
                self.base_metadata[f"{key}_validation"] = first
                target = self.config.stop_validation
                answered = target is not None and first >= target
        bar = tqdm(
            total=self.config.episodes,
            initial=self.episode,
            disable=not progress,
            desc=self.agent.config.name,
            unit="ep",
            dynamic_ncols=True,
        )
        # The starting policy (transfer base, μ_BC) may already answer: no episode then.
        while self.episode < self.config.episodes and not answered:
            row = self.run_episode()
            self.metrics.append(row)
            every = self.config.eval_every
            validated = None
            if every and self.episode % every == 0:
                validated = self.evaluate_and_keep_best()
            self._append_metrics(row)
            if self.on_episode is not None:
                self.on_episode(row)
            bar.update(1)
            bar.set_postfix(
                success=f"{row['rolling_success']:.2f}",
                reward=f"{row['reward']:.1f}",
                elapsed=f"{self.elapsed:.0f}s",
            )
            if self.episode % self.config.checkpoint_every == 0:
                self.save_checkpoint()
            stop = self.config.stop_success
            if (
                stop is not None
                and row["rolling_success"] >= stop
                and (self.episode >= self.config.rolling_window)
            ):
                break
            target = self.config.stop_validation
            if target is not None and validated is not None and validated >= target:
                break
        bar.close()
        self.save_checkpoint()
        self.finish()
        return self.metrics

    def _append_metrics(self, row: dict[str, object]) -> None:
        """One line onto ``metrics.jsonl`` (:class:`OutputFileError` when the disk is full:
        a torn line is set aside by a later resume)."""
        try:
            with self.metrics_path.open("a") as log:
                log.write(json.dumps(row) + "\n")
        except OSError as exc:
            raise OutputFileError(
                f"{self.metrics_path}: cannot write the metrics: {exc.strerror or exc}"
            ) from None

    def validation_classes(self) -> tuple[str, ...]:
        """The call classes validation measures (:mod:`urplanner_core.evaluation.workcell`):
        ``seen`` goals from the scene's start, a ``sequence`` of goals each from where the
        last ended, and ``jittered`` starts. The same whatever the training distribution:
        callers send all three."""
        return ("seen", "sequence", "jittered")

    def evaluate_and_keep_best(self) -> float:
        """Success of the current policy on validation calls; kept if the best so far.

        Success is the planner service's (fallback off; ``eval_goals`` calls of each of
        :meth:`validation_classes`, drawn with :data:`VALIDATION_SEED`); ties are broken by
        the share the policy's own rollout answered (no later stage: the faster plans),
        then by the shorter mean TCP path.

        Returns the success rate. ``policy_best.json`` records the episode and the result.
        """
        from urplanner_core.agents.policy import load_policy
        from urplanner_core.evaluation.workcell import run_class, summarize
        from urplanner_core.planning.service_planner import learned_pipeline

        best_json = self.out / "policy_best.json"
        best = (-1.0, -1.0, -np.inf)
        if best_json.exists():
            try:
                record = json.loads(best_json.read_text())
                best = (
                    float(record["success_rate"]),
                    float(record.get("rollout_share") or 0.0),  # none before it was recorded
                    -(record.get("tcp_length_m") or np.inf),
                )
            except (ValueError, KeyError, TypeError) as exc:
                raise RunError(f"{best_json}: unreadable ({exc})") from None
        tmp = self.out / "policy_eval.pt.tmp"
        self._save_policy(tmp)
        policy = load_policy(tmp, self.scene)
        demos = self._validation_demos()
        by_name = None if demos is None else {policy.name: demos}
        pipeline = learned_pipeline(self.scene, {policy.name: policy}, demos=by_name)
        classes: dict[str, dict[str, float | str]] = {}
        lengths: list[float] = []
        for label in self.validation_classes():
            try:
                calls = run_class(
                    self.scene, label, self.config.eval_goals, pipeline, None, VALIDATION_SEED
                )
            except ValueError as exc:  # the cell has no such calls (e.g. no free jitter)
                classes[label] = {"queries": 0.0, "note": str(exc)}
                continue
            classes[label] = summarize(calls)
            lengths += [c.learned.path_length for c in calls if c.learned.success]
        rates = [c["learned_success"] for c in classes.values() if c["queries"]]
        success = float(np.mean(rates)) if rates else 0.0
        shares = [c["rollout_share"] for c in classes.values() if c["queries"]]
        direct = float(np.mean(shares)) if shares else 0.0
        tcp = float(np.mean(lengths)) if lengths else np.inf
        if (success, direct, -tcp) > best:
            os.replace(tmp, self.out / "policy_best.pt")
            record = {
                "episode": self.episode,
                "success_rate": success,
                "rollout_share": direct,
                "tcp_length_m": tcp if np.isfinite(tcp) else None,
                "classes": classes,
            }
            write_atomic(best_json, json.dumps(record, indent=2) + "\n")
        else:
            tmp.unlink()
        if self.metrics:
            self.metrics[-1]["eval_success"] = success
        return success

    def _validation_demos(self) -> Demonstrations | None:
        """The expert cache's demonstrations (``OUT/expert/demos.npz``, written with
        ``--expert demos`` or ``ed2``): ``urplanner fit`` installs them beside the policy,
        so the service's ``demos`` stage has them, and validation measures that service.
        ``None`` without them (or when they do not load: noted once)."""
        if not hasattr(self, "_demos"):
            source = self.out / "expert" / DEMOS_FILE
            self._demos: Demonstrations | None = None
            if source.exists():
                try:
                    self._demos = Demonstrations.load(source, self.scene)
                except ValueError as exc:
                    print(f"urplanner: train: validation without demonstrations: {exc}")
        return self._demos

    def _save_policy(self, path: Path) -> None:
        save_policy(
            path,
            self.agent,
            self.scene,
            self.config.env,
            self.env.max_joint_step,
            metadata={
                "episodes": self.episode,
                "seed": self.config.seed,
                "training_time_s": self.elapsed,
                "total_steps": self.total_steps,
                "eta": self.agent.eta,
                "calls": self.config.calls.as_dict(),
                **self.base_metadata,
                **self._expert_metadata(),
                **({"experiment": self.experiment} if self.experiment else {}),
            },
            hybrid=self.hybrid,
        )

    def finish(self) -> None:
        """Write the policy, the summary and the training plots."""
        from urplanner_core.agents.plots import plot_training

        self._save_policy(self.out / "policy.pt")
        summary = {
            "algorithm": self.agent.config.name,
            "scene": self.scene.name,
            "episodes": self.episode,
            "total_steps": self.total_steps,
            "training_time_s": self.elapsed,
            "final_rolling_success": self.metrics[-1]["rolling_success"] if self.metrics else 0,
            "calls": self.config.calls.as_dict(),
            **self.base_metadata,
            **self._expert_metadata(),
        }
        write_atomic(self.out / "summary.json", json.dumps(summary, indent=2) + "\n")
        write_atomically(
            self.out / "training.png",
            lambda tmp: plot_training(self.metrics, tmp, title=summary["algorithm"]),
            "training plot",
            self.out / ".training.tmp.png",
        )

    def _expert_metadata(self) -> dict[str, object]:
        """Where the expert data came from and how it was used (empty without any)."""
        if self.expert is None and self.hybrid is None:
            return {}
        cfg = self.config
        out: dict[str, object] = {
            "expert": cfg.expert or "",
            "expert_use": "bc" if self.hybrid is not None else "dc",
            "demos_per_area": cfg.demos_per_area,
            "expert_transitions": self.expert.size() if self.expert is not None else 0,
            "expert_period": cfg.expert_period,
            "expert_max": cfg.expert_max,
            "bc_hybrid": self.hybrid is not None,
        }
        if self.hybrid is not None:
            out.update(bc_phi=self.hybrid.phi, bc_n_d=self.hybrid.n_d)
        out.update({f"expert_{k}": v for k, v in cfg.expert_info.items()})
        return out
