"""``urplanner train``: train DDPG / TD3 / E3AC / APE2 on a scene.

With ``--expert ed2|rl`` an expert memory is built first (and cached in ``OUT/expert``):
``--use dc`` mixes it into the batches (Eq. 5.6), ``--use bc`` trains a BC network on it and
runs the hybrid policy of Eq. 5.5.
"""

from __future__ import annotations

import argparse
import builtins
import json
import math
from collections.abc import Callable, Sequence
from dataclasses import fields, replace
from pathlib import Path
from typing import NoReturn

from urplanner_core.agents.config import ALGORITHMS, AgentConfig, algorithm_config
from urplanner_core.config_fields import bounded, field_default, field_help, flag_type
from urplanner_core.env.reach_env import OBSTACLE_REWARDS, EnvConfig
from urplanner_core.errors import UserError
from urplanner_core.lifetime import exit_with_parent
from urplanner_core.scene.scene import load_scene
from urplanner_core.training.calls import CallConfig
from urplanner_core.training.experiment import ExperimentConfig, build_trainer
from urplanner_core.training.trainer import TrainConfig, check_out


def _flag(
    parser: argparse.ArgumentParser | argparse._ArgumentGroup,
    flag: str,
    cls: type,
    attr: str,
    type: Callable[[str], object] | None = None,
    note: str = "",
    **kwargs: object,
) -> None:
    """A flag for dataclass field ``cls.attr``: its default and documentation, once; a
    numeric value outside the field's declared range is refused at parse time."""
    default = field_default(cls, attr)
    convert = type or (None if default is None or "choices" in kwargs else builtins.type(default))
    if convert is not None:
        convert = flag_type(cls, attr, convert)
    text = f"{field_help(cls, attr)} {note}".strip().replace("%", "%%")
    parser.add_argument(flag, type=convert, default=default, help=text, **kwargs)


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``urplanner train``."""
    parser = sub.add_parser("train", help="train a policy in a scene's parameterized space")
    parser.add_argument("--scene", default="default", help="scene name or YAML path")
    _flag(parser, "--algo", TrainConfig, "algo", choices=ALGORITHMS)
    _flag(parser, "--critics", TrainConfig, "critics", type=int)
    _flag(parser, "--episodes", TrainConfig, "episodes")
    _flag(parser, "--seed", TrainConfig, "seed")
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    runs = parser.add_mutually_exclusive_group()
    runs.add_argument(
        "--resume",
        action="store_true",
        help="continue from out/checkpoint.pt (every setting that shapes the run must match "
        "the checkpoint's)",
    )
    runs.add_argument(
        "--overwrite",
        action="store_true",
        help="replace the run already in --out (without it, or --resume, an existing run "
        "is refused)",
    )
    _flag(parser, "--checkpoint-every", TrainConfig, "checkpoint_every")
    _flag(parser, "--reward", EnvConfig, "obstacle_reward", choices=OBSTACLE_REWARDS)
    _flag(parser, "--max-steps", EnvConfig, "max_steps", type=int)
    _flag(parser, "--zeta", EnvConfig, "zeta")
    _flag(parser, "--stop-success", TrainConfig, "stop_success", type=float)
    _flag(parser, "--stop-validation", TrainConfig, "stop_validation", type=float)
    _flag(parser, "--eval-every", TrainConfig, "eval_every")
    _flag(parser, "--eval-goals", TrainConfig, "eval_goals")
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override an AgentConfig field, e.g. --set batch_size=32",
    )
    _flag(parser, "--threads", TrainConfig, "threads", note="The expert memory is built with "
          "all cores.")
    parser.add_argument(
        "--init-from",
        type=Path,
        help="start from this policy's networks (transfer learning; same robot and shape)",
    )
    _flag(parser, "--critic-warmup", TrainConfig, "critic_warmup")
    _flag(parser, "--bc-start", TrainConfig, "bc_start")
    _flag(parser, "--bc-rounds", TrainConfig, "bc_rounds")
    _flag(parser, "--validate-by", TrainConfig, "validate_by", type=float)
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
        choices=("ed2", "rl", "demos"),
        help="fill an expert memory: ED2-diffused trajectories, rollouts of --expert-policy, "
        "or the RRTConnect demonstrations themselves (demos: no diffusion)",
    )
    expert.add_argument(
        "--use", choices=("dc", "bc"), default="dc", help="data compensation or BC hybrid"
    )
    expert.add_argument(
        "--demos-per-area",
        type=bounded(int, 1),
        help="k demonstrations per sub-area (ed2, default 1; demos, default 5) / rollouts "
        "(rl, default 32)",
    )
    expert.add_argument(
        "--demo-budget",
        type=bounded(float, 0, low_open=True),
        help="wall time (s) for the RRTConnect demonstrations: sub-areas take turns and "
        "generation stops when it is spent (default: all of them, however long)",
    )
    expert.add_argument(
        "--independent-demos",
        action="store_true",
        help="each RRTConnect demonstration plans to the IK solution nearest the start on its "
        "own, as in the paper (default: one reference posture and route for all)",
    )
    expert.add_argument(
        "--expert-samples", type=bounded(int, 1), default=800, help="trajectories ED2 generates"
    )
    expert.add_argument("--expert-policy", default="default", help="policy rolled out for rl")
    _flag(expert, "--expert-period", TrainConfig, "expert_period")
    _flag(expert, "--expert-max", TrainConfig, "expert_max")
    expert.add_argument(
        "--bc-phi", type=bounded(float, 0), default=0.1, help="φ of Eq. 5.5 (Table I)"
    )
    expert.add_argument(
        "--bc-steps", type=bounded(int, 0), help="steps with the BC base action (default: --n-d)"
    )
    expert.add_argument(
        "--bc-train-steps", type=bounded(int, 1), default=3000, help="BC gradient steps"
    )
    from urplanner_core.diffusion.cli import add_ed2_options

    add_ed2_options(expert)
    parser.set_defaults(func=run)


class _RefusingParser(argparse.ArgumentParser):
    """An argument parser that raises :class:`UserError` where argparse would print the
    usage and exit."""

    def error(self, message: str) -> NoReturn:
        raise UserError(message)

    def exit(self, status: int = 0, message: str | None = None) -> NoReturn:
        raise UserError((message or f"exit status {status}").strip())


#: Options of ``urplanner train`` that a caller running the job sets itself.
JOB_OPTIONS = ("--out", "--scene", "--resume", "--overwrite", "--help", "-h")


def check_train_options(options: Sequence[object], where: str) -> None:
    """Refuse ``urplanner train`` options (a workcell's ``train:`` list) that the command
    would refuse, before any job starts: parsed with ``urplanner train``'s own parser and
    checked as its configs check them. :class:`UserError` starts with ``where``; the
    options a job sets itself (:data:`JOB_OPTIONS`, also as ``--out=...``) are refused."""
    texts = [str(option) for option in options]
    for text in texts:
        if text.split("=", 1)[0] in JOB_OPTIONS:
            raise UserError(
                f"{where}: {text.split('=', 1)[0]} is set by the job itself, not a training "
                "option"
            )
    root = _RefusingParser(prog="urplanner", add_help=False)
    add_parser(root.add_subparsers(dest="command"))
    try:
        args = root.parse_args(["train", "--out", "job", *texts])
        if args.out != Path("job") or args.scene != "default" or args.resume or args.overwrite:
            raise UserError("--out, --scene, --resume and --overwrite are set by the job itself")
        experiment_config(args)
    except UserError as exc:
        raise UserError(f"{where}: {exc}") from None


def _overrides(items: list[str], flag: str = "--set") -> dict[str, object]:
    out: dict[str, object] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep:
            raise UserError(f"{flag} {item!r}: expected FIELD=VALUE")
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
    values = _overrides(getattr(args, "call", []), "--call")
    known = {f.name for f in fields(CallConfig)}
    for key, value in values.items():
        if key not in known:
            raise UserError(f"--call {key}: not a CallConfig field ({', '.join(sorted(known))})")
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise UserError(f"--call {key}={value!r}: expected a number")
        if isinstance(value, float) and not math.isfinite(value):
            raise UserError(f"--call {key}={value!r}: must be finite")
    try:
        return replace(base, **values)
    except ValueError as exc:
        raise UserError(f"--call: {exc}") from None


def agent_overrides(args: argparse.Namespace) -> dict[str, object]:
    """``--set FIELD=VALUE`` as AgentConfig overrides, checked by building the config."""
    values = _overrides(getattr(args, "set", []))
    known = {f.name for f in fields(AgentConfig)}
    for key in values:
        if key not in known:
            raise UserError(f"--set {key}: not an AgentConfig field ({', '.join(sorted(known))})")
        if key in ("name", "critics"):
            raise UserError(f"--set {key}: chosen by --algo and --critics")
    try:
        algorithm_config(args.algo, args.critics, **values)
    except (TypeError, ValueError) as exc:
        raise UserError(f"--set {', '.join(getattr(args, 'set', []))}: {exc}") from None
    return values


def train_config(args: argparse.Namespace) -> TrainConfig:
    """The TrainConfig that ``urplanner train``'s options describe (:class:`UserError` for
    a combination the configs refuse)."""
    try:
        return _train_config(args)
    except ValueError as exc:
        raise UserError(str(exc)) from None


def _train_config(args: argparse.Namespace) -> TrainConfig:
    return TrainConfig(
        calls=call_config(args),
        algo=args.algo,
        critics=args.critics,
        episodes=args.episodes,
        seed=args.seed,
        out=args.out,
        checkpoint_every=args.checkpoint_every,
        env=EnvConfig(obstacle_reward=args.reward, zeta=args.zeta, max_steps=args.max_steps),
        agent_overrides=agent_overrides(args),
        stop_success=args.stop_success,
        stop_validation=getattr(args, "stop_validation", None),
        eval_every=getattr(args, "eval_every", 0),
        eval_goals=getattr(args, "eval_goals", 20),
        expert_period=getattr(args, "expert_period", TrainConfig.expert_period),
        expert_max=getattr(args, "expert_max", TrainConfig.expert_max),
        expert=getattr(args, "expert", None),
        use=getattr(args, "use", "dc"),
        demos_per_area=getattr(args, "demos_per_area", None) or 1,
        threads=getattr(args, "threads", 1),
        init_from=getattr(args, "init_from", None),
        critic_warmup=getattr(args, "critic_warmup", TrainConfig.critic_warmup),
        bc_start=getattr(args, "bc_start", 0),
        bc_rounds=getattr(args, "bc_rounds", 0),
        validate_by=getattr(args, "validate_by", None),
    )


def experiment_config(args: argparse.Namespace) -> ExperimentConfig:
    """The experiment that ``urplanner train``'s options describe."""
    train = train_config(args)
    if train.expert is None:
        if train.bc_start:
            raise UserError("--bc-start clones expert data: give --expert ed2, rl or demos")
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
        demo_budget_s=getattr(args, "demo_budget", None),
        independent_demos=getattr(args, "independent_demos", False),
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
    exit_with_parent()  # a job's child (training/jobs.py) ends when its parent is gone
    # Every check before anything is built or written: the options, the run directory, the
    # scene (an expert memory takes minutes to build).
    experiment = experiment_config(args)
    check_out(args.out, args.resume, args.overwrite)
    scene = load_scene(args.scene)
    trainer = build_trainer(scene, experiment, progress=not args.no_progress)
    metrics = trainer.run(
        resume=args.resume, progress=not args.no_progress, overwrite=args.overwrite
    )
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
