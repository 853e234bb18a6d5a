"""One experiment = a training run and the expert data behind it; one factory builds it.

``urplanner train``, the ROS ``trainer`` node and the benchmarks all describe a run as an
:class:`ExperimentConfig` and get their :class:`~urplanner_core.training.trainer.Trainer`
from :func:`build_trainer`. The factory fills the run's provenance (expert source, k, the
build report) from the expert data it actually uses, so the policy file's metadata cannot
disagree with it, and records the whole experiment in the policy file
(``metadata["experiment"]``).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path

from urplanner_core.agents.bc import BCPolicy, HybridPolicy, train_bc
from urplanner_core.agents.buffer import ReplayBuffer
from urplanner_core.diffusion.build import ExpertSetup, build_expert
from urplanner_core.env.reach_env import ReachEnv
from urplanner_core.scene.scene import Scene
from urplanner_core.training.trainer import TrainConfig, Trainer


@dataclass(frozen=True)
class ExperimentConfig:
    """A training run and its expert data.

    Attributes:
        train: the run. Its ``expert``/``demos_per_area``/``expert_info`` are filled by
            :func:`build_trainer` from ``expert``; ``use`` picks data compensation (``dc``)
            or the BC hybrid (``bc``).
        expert: how the expert memory is built (``None``: no expert data).
        bc_phi: φ of Eq. 5.5 (BC hybrid).
        bc_steps: steps with the BC base action (``None``: the ED2 horizon N_D).
        bc_train_steps: gradient steps of μ_BC.
    """

    train: TrainConfig
    expert: ExpertSetup | None = None
    bc_phi: float = 0.1
    bc_steps: int | None = None
    bc_train_steps: int = 3000

    def __post_init__(self) -> None:
        if self.expert is None and self.train.expert is not None:
            raise ValueError(
                "ExperimentConfig: train.expert is set but no expert setup describes the data"
            )
        if self.bc_steps is not None and self.bc_steps < 1:
            raise ValueError("ExperimentConfig.bc_steps must be >= 1")
        if self.bc_train_steps < 1:
            raise ValueError("ExperimentConfig.bc_train_steps must be >= 1")

    def as_dict(self) -> dict[str, object]:
        """JSON values of every field (paths as strings), for the policy's metadata."""
        return json.loads(json.dumps(asdict(self), default=str))


def build_trainer(
    scene: Scene,
    experiment: ExperimentConfig,
    on_episode: Callable[[dict[str, object]], None] | None = None,
    progress: bool = True,
    expert_data: tuple[ReplayBuffer, dict[str, object]] | None = None,
    bc: BCPolicy | None = None,
) -> Trainer:
    """The :class:`Trainer` of ``experiment`` with its expert memory / BC hybrid.

    Args:
        scene: the workcell.
        experiment: the run and its expert data.
        on_episode: called with every episode's metrics row.
        progress: progress bars while building expert data.
        expert_data: an already built ``(memory, report)`` of ``experiment.expert`` (the
            benchmarks share one per setup); ``None`` builds it into ``train.out/expert``.
        bc: an already fitted μ_BC for ``use="bc"`` (``None``: fitted here).
    """
    train = experiment.train
    record = experiment.as_dict()
    if experiment.expert is None:
        return Trainer(scene, train, on_episode=on_episode, experiment=record)
    setup = experiment.expert
    if expert_data is None:
        expert_data = build_expert(
            scene, setup, train.env, Path(train.out) / "expert", progress
        )
    memory, report = expert_data
    info = {k: v for k, v in report.items() if isinstance(v, int | float | str)}
    train = replace(train, expert=setup.source, demos_per_area=setup.k, expert_info=info)
    if train.use == "dc":
        return Trainer(scene, train, expert=memory, on_episode=on_episode, experiment=record)
    if bc is None:
        offset, scale = ReachEnv(scene, train.env).observation_normalization()
        bc, _ = train_bc(
            memory,
            offset,
            scale,
            train.agent_config().hidden,
            steps=experiment.bc_train_steps,
            seed=train.seed,
            progress=progress,
        )
    hybrid = HybridPolicy(bc, experiment.bc_phi, experiment.bc_steps or setup.ed2.horizon)
    return Trainer(scene, train, on_episode=on_episode, hybrid=hybrid, experiment=record)
