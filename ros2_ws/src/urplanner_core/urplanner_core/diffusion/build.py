"""Fill the expert memory for training: demonstrations → ED2 → verified samples → EM.

``ed2``: k RRTConnect demonstrations per sub-area train ED2 (Algorithm 1), which then
generates ``samples`` trajectories; the verified ones fill EM. ``rl``: k rollouts of a
trained policy per sub-area fill EM directly (the paper's DC-RL). ``demos``: the k
RRTConnect demonstrations per sub-area fill EM themselves, without ED2 (each is verified
like every EM trajectory; where ED2's samples mostly collide, as in obstacle-dense cells,
the demonstrations are the expert data that is left, and they cost no diffusion training).
Every intermediate is written to a cache folder (``demos.npz``, ``ed2.pt``, ``samples.npz``,
``expert_memory.npz``, ``expert.json``), and a run with the same settings on the same
scene reuses it (so ``urplanner train --resume`` does not rebuild the EM).
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from urplanner_core.agents.buffer import ReplayBuffer
from urplanner_core.diffusion.ddpm import ED2Config, build_model, save_ed2, train_ed2
from urplanner_core.diffusion.demos import GOAL_RULE, RRTCONNECT, make_demonstrations
from urplanner_core.diffusion.expert import (
    fill_expert_memory,
    load_expert_memory,
    save_expert_memory,
)
from urplanner_core.env.reach_env import EnvConfig
from urplanner_core.scene.scene import Scene

#: Where expert data comes from (``urplanner train --expert``).
SOURCES = ("ed2", "rl", "demos")


@dataclass(frozen=True)
class ExpertSetup:
    """How the EM is built.

    Attributes:
        source: ``ed2`` (diffused from RRTConnect demonstrations), ``rl`` (policy rollouts)
            or ``demos`` (the RRTConnect demonstrations themselves).
        demos_per_area: k (``ed2``: demonstrations per sub-area; ``rl``: rollouts per
            sub-area, 32 × 25 = 800 by default like the paper's 800 diffused trajectories).
        samples: trajectories ED2 generates (the paper: 800).
        policy: the policy rolled out for ``rl`` (file or shipped name).
        ed2: the ED2 model and its training.
        seed: seeds demonstrations and sampling.
        sample_batch: trajectories per reverse-process batch.
        demo_budget_s: wall time (s) for the RRTConnect demonstrations
            (:func:`~urplanner_core.diffusion.demos.make_demonstrations`'s
            ``time_budget``); ``None``: all ``per_axis² · k`` of them, however long.
        independent_demos: each RRTConnect demonstration plans to the IK solution closest
            to the start on its own (the paper's demonstrations) instead of sharing one
            reference posture and route (``make_demonstrations``' ``consistent``).
    """

    source: str = "ed2"
    demos_per_area: int | None = None
    samples: int = 800
    policy: str = "default"
    ed2: ED2Config = field(default_factory=ED2Config)
    seed: int = 0
    sample_batch: int = 200
    demo_budget_s: float | None = None
    independent_demos: bool = False

    def __post_init__(self) -> None:
        if self.source not in SOURCES:
            raise ValueError(
                f"ExpertSetup.source must be one of {', '.join(SOURCES)}, got '{self.source}'"
            )
        if self.samples < 1 or self.sample_batch < 1:
            raise ValueError("ExpertSetup: samples and sample_batch must be >= 1")
        if self.demos_per_area is not None and self.demos_per_area < 1:
            raise ValueError("ExpertSetup: demos_per_area must be >= 1")
        if self.demo_budget_s is not None and not self.demo_budget_s > 0:
            raise ValueError("ExpertSetup: demo_budget_s must be > 0")

    @property
    def k(self) -> int:
        """k with its default resolved (1 for ``ed2``, 5 for ``demos``, 32 for ``rl``)."""
        if self.demos_per_area is not None:
            return self.demos_per_area
        return {"ed2": 1, "demos": 5}.get(self.source, 32)


def generate(
    model: torch.nn.Module, n: int, q_start: np.ndarray, seed: int, batch: int, progress: bool
) -> np.ndarray:
    """``n`` ED2 trajectories ``(n, horizon, dof)`` in batches of ``batch``."""
    from tqdm import tqdm

    gen = torch.Generator().manual_seed(seed)
    parts = []
    with tqdm(total=n, desc="ED2 sample", disable=not progress, unit="traj") as bar:
        while sum(len(p) for p in parts) < n:
            m = min(batch, n - sum(len(p) for p in parts))
            parts.append(model.sample(m, q_start, gen))
            bar.update(m)
    return np.concatenate(parts)


def build_expert(
    scene: Scene,
    setup: ExpertSetup,
    env_config: EnvConfig,
    cache: Path,
    progress: bool = False,
) -> tuple[ReplayBuffer, dict[str, object]]:
    """The EM for ``setup`` and a JSON-ready report (timings, yield, coverage)."""
    key = {
        "scene_hash": scene.content_hash,
        "env_config": asdict(env_config),
        "setup": json.loads(json.dumps(asdict(setup))),
        "demo_goal_rule": GOAL_RULE,
    }
    report_path = cache / "expert.json"
    memory_path = cache / "expert_memory.npz"
    if report_path.exists() and memory_path.exists():
        report = json.loads(report_path.read_text())
        if report.get("key") == key:
            return load_expert_memory(memory_path), report["report"]
    cache.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    source = setup.policy if setup.source == "rl" else RRTCONNECT
    demos = make_demonstrations(
        scene,
        setup.k,
        source,
        setup.seed,
        setup.ed2.horizon,
        progress=progress,
        time_budget=setup.demo_budget_s,
        consistent=not setup.independent_demos,
    )
    demos.save(cache / "demos.npz")
    report: dict[str, object] = {
        "source": setup.source,
        "demos_per_area": setup.k,
        "demonstrations": len(demos),
        "demos_s": time.perf_counter() - t0,
    }
    trajectories = demos.trajectories
    if setup.source == "ed2":
        t1 = time.perf_counter()
        robot = scene.robot
        model = build_model(setup.ed2, robot.lower, robot.upper)
        losses = train_ed2(model, demos.trajectories, setup.ed2, progress)
        report["ed2_train_s"] = time.perf_counter() - t1
        report["ed2_final_loss"] = float(np.mean(losses[-50:]))
        save_ed2(cache / "ed2.pt", model, setup.ed2, {"scene_hash": scene.content_hash})
        t2 = time.perf_counter()
        trajectories = generate(
            model,
            setup.samples,
            scene.start_configuration,
            setup.seed + 1,
            setup.sample_batch,
            progress,
        )
        report["ed2_sample_s"] = time.perf_counter() - t2
    t3 = time.perf_counter()
    memory, stats, kept = fill_expert_memory(scene, trajectories, env_config)
    report["verify_s"] = time.perf_counter() - t3
    report.update(stats.to_dict())
    np.savez(cache / "samples.npz", trajectories=trajectories, kept=kept)
    save_expert_memory(memory_path, memory)
    report_path.write_text(json.dumps({"key": key, "report": report}, indent=2) + "\n")
    if setup.source == "ed2":
        from urplanner_core.diffusion.plots import plot_demos_vs_generated

        plot_demos_vs_generated(scene, demos.trajectories, trajectories, kept, cache / "ed2.png")
    return memory, report
