"""``urplanner train``: train DDPG / TD3 / E3AC / APE2 on a scene.

With ``--expert ed2|rl`` an expert memory is built first (and cached in ``OUT/expert``):
``--use dc`` mixes it into the batches (Eq. 5.6), ``--use bc`` trains a BC network on it and
runs the hybrid policy of Eq. 5.5.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import fields, replace
from pathlib import Path

from urplanner_core.agents.config import ALGORITHMS
from urplanner_core.env.reach_env import OBSTACLE_REWARDS, EnvConfig
from urplanner_core.scene.scene import load_scene
from urplanner_core.training.calls import CallConfig
from urplanner_core.training.experiment import ExperimentConfig, build_trainer
from urplanner_core.training.trainer import TrainConfig


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``urplanner train``."""
    parser = sub.add_parser("train", help="train a policy in a scene's parameterized space")
    parser.add_argument("--scene", default="default", help="scene name or YAML path")
    parser.add_argument("--algo", choices=ALGORITHMS, default="ape2")
    parser.add_argument("--critics", type=int, help="K (APE2: 1 → on DDPG, 2 → TD3, 5 → E3AC)")
    parser.add_argument("--episodes", type=int, default=300)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument("--resume", action="store_true", help="continue from out/checkpoint.pt")
    parser.add_argument("--checkpoint-every", type=int, default=25)
    parser.add_argument("--reward", choices=OBSTACLE_REWARDS, default="uoar")
    parser.add_argument("--max-steps", type=int, help="steps per episode (default: the scene's)")
    parser.add_argument("--zeta", type=float, default=EnvConfig.zeta, help="ζ of Eq. 3.10")
    parser.add_argument(
        "--stop-success",
        type=float,
        help="stop once the rolling-100 success rate reaches this (0–1)",
    )
    parser.add_argument(
        "--eval-every",
        type=int,
        default=0,
        help="evaluate on seen goals every N episodes and keep the best as policy_best.pt",
    )
    parser.add_argument("--eval-goals", type=int, default=20, help="goals per evaluation")
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override an AgentConfig field, e.g. --set batch_size=32",
    )
    parser.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch threads for training (0: one per core; default 1, so runs can share a "
        "machine); the expert memory is built with all cores",
    )
    parser.add_argument(
        "--init-from",
        type=Path,
        help="start from this policy's networks (transfer learning; same robot and shape)",
    )
    parser.add_argument("--no-progress", action="store_true")
    calls = parser.add_argument_group("call distribution (urplanner_core.training.calls)")
    calls.add_argument(
        "--calls",
        choices=("workcell", "paper"),
        default="workcell",
        help="workcell (default): start-state mixture, grown region, moving goals; paper: "
        "the scene's start toward the region's goals",
    )
    calls.add_argument(
        "--call",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override a CallConfig field, e.g. --call moving_share=0.3",
    )
    expert = parser.add_argument_group("expert data (Sec. V)")
    expert.add_argument(
        "--expert",
        choices=("ed2", "rl"),
        help="fill an expert memory: ED2-diffused trajectories or rollouts of --expert-policy",
    )
    expert.add_argument(
        "--use", choices=("dc", "bc"), default="dc", help="data compensation or BC hybrid"
    )
    expert.add_argument(
        "--demos-per-area",
        type=int,
        help="k demonstrations per sub-area (ed2, default 1) / rollouts (rl, default 32)",
    )
    expert.add_argument(
        "--expert-samples", type=int, default=800, help="trajectories ED2 generates"
    )
    expert.add_argument("--expert-policy", default="default", help="policy rolled out for rl")
    expert.add_argument(
        "--expert-period", type=float, default=TrainConfig.expert_period, help="T_B of Eq. 5.6"
    )
    expert.add_argument(
        "--expert-max", type=int, default=TrainConfig.expert_max, help="B_EM_max of Eq. 5.6"
    )
    expert.add_argument("--bc-phi", type=float, default=0.1, help="φ of Eq. 5.5 (Table I)")
    expert.add_argument(
        "--bc-steps", type=int, help="steps with the BC base action (default: --n-d)"
    )
    expert.add_argument("--bc-train-steps", type=int, default=3000, help="BC gradient steps")
    from urplanner_core.diffusion.cli import add_ed2_options

    add_ed2_options(expert)
    parser.set_defaults(func=run)


def _overrides(items: list[str]) -> dict[str, object]:
    out: dict[str, object] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep:
            raise ValueError(f"--set {item!r}: expected FIELD=VALUE")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
        if isinstance(out[key], list):
            out[key] = tuple(out[key])
    return out


def call_config(args: argparse.Namespace) -> CallConfig:
    """The CallConfig of ``--calls`` and ``--call FIELD=VALUE``."""
    base = CallConfig.paper() if getattr(args, "calls", "workcell") == "paper" else CallConfig()
    values = _overrides(getattr(args, "call", []))
    known = {f.name for f in fields(CallConfig)}
    for key, value in values.items():
        if key not in known:
            raise ValueError(f"--call {key}: not a CallConfig field ({', '.join(sorted(known))})")
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ValueError(f"--call {key}={value!r}: expected a number")
    return replace(base, **values)


def train_config(args: argparse.Namespace) -> TrainConfig:
    """The TrainConfig that ``urplanner train``'s options describe."""
    return TrainConfig(
        calls=call_config(args),
        algo=args.algo,
        critics=args.critics,
        episodes=args.episodes,
        seed=args.seed,
        out=args.out,
        checkpoint_every=args.checkpoint_every,
        env=EnvConfig(obstacle_reward=args.reward, zeta=args.zeta, max_steps=args.max_steps),
        agent_overrides=_overrides(args.set),
        stop_success=args.stop_success,
        eval_every=getattr(args, "eval_every", 0),
        eval_goals=getattr(args, "eval_goals", 20),
        expert_period=getattr(args, "expert_period", TrainConfig.expert_period),
        expert_max=getattr(args, "expert_max", TrainConfig.expert_max),
        expert=getattr(args, "expert", None),
        use=getattr(args, "use", "dc"),
        demos_per_area=getattr(args, "demos_per_area", None) or 1,
        threads=getattr(args, "threads", 1),
        init_from=getattr(args, "init_from", None),
    )


def experiment_config(args: argparse.Namespace) -> ExperimentConfig:
    """The experiment that ``urplanner train``'s options describe."""
    train = train_config(args)
    if train.expert is None:
        return ExperimentConfig(train)
    from urplanner_core.diffusion.build import ExpertSetup
    from urplanner_core.diffusion.cli import ed2_config

    setup = ExpertSetup(
        source=train.expert,
        demos_per_area=args.demos_per_area,
        samples=args.expert_samples,
        policy=args.expert_policy,
        ed2=ed2_config(args, args.seed),
        seed=args.seed,
    )
    return ExperimentConfig(
        replace(train, expert=None),
        expert=setup,
        bc_phi=args.bc_phi,
        bc_steps=args.bc_steps,
        bc_train_steps=args.bc_train_steps,
    )


def run(args: argparse.Namespace) -> int:
    """Train and print where the outputs are."""
    scene = load_scene(args.scene)
    trainer = build_trainer(scene, experiment_config(args), progress=not args.no_progress)
    metrics = trainer.run(resume=args.resume, progress=not args.no_progress)
    last = metrics[-1] if metrics else {}
    print(
        f"{trainer.agent.config.name} on {scene.name}: {trainer.episode} episodes, "
        f"{trainer.elapsed:.0f} s, rolling success {last.get('rolling_success', 0):.2f}"
    )
    print(
        f"policy {args.out / 'policy.pt'}; metrics {trainer.metrics_path}; "
        f"plot {args.out / 'training.png'}"
    )
    return 0
