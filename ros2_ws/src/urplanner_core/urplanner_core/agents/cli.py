"""``urplanner train``: train DDPG / TD3 / E3AC / APE2 on a scene."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from urplanner_core.agents.config import ALGORITHMS
from urplanner_core.agents.trainer import TrainConfig, Trainer
from urplanner_core.env.reach_env import OBSTACLE_REWARDS, EnvConfig
from urplanner_core.scene.scene import load_scene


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
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override an AgentConfig field, e.g. --set batch_size=32",
    )
    parser.add_argument("--no-progress", action="store_true")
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


def train_config(args: argparse.Namespace) -> TrainConfig:
    """The TrainConfig that ``urplanner train``'s options describe."""
    return TrainConfig(
        algo=args.algo,
        critics=args.critics,
        episodes=args.episodes,
        seed=args.seed,
        out=args.out,
        checkpoint_every=args.checkpoint_every,
        env=EnvConfig(obstacle_reward=args.reward, zeta=args.zeta, max_steps=args.max_steps),
        agent_overrides=_overrides(args.set),
        stop_success=args.stop_success,
    )


def run(args: argparse.Namespace) -> int:
    """Train and print where the outputs are."""
    scene = load_scene(args.scene)
    trainer = Trainer(scene, train_config(args))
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
