"""``urplanner ed2 demos|train|sample``: demonstrations, the ED2 model, diffused trajectories."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from urplanner_core.config_fields import bounded
from urplanner_core.diffusion.ddpm import ED2Config, build_model, load_ed2, save_ed2, train_ed2
from urplanner_core.diffusion.demos import RRTCONNECT, Demonstrations, make_demonstrations
from urplanner_core.errors import UserError
from urplanner_core.scene.scene import load_scene

#: Seeds (numpy's and torch's generators take any of these).
SEED = bounded(int, 0, 2**32 - 1)
#: Waypoints of a demonstration / an ED2 trajectory (N_D).
WAYPOINTS = bounded(int, 2, 10_000)


def add_ed2_options(parser: argparse.ArgumentParser) -> None:
    """The ED2Config options (shared with ``urplanner train --expert ed2``)."""
    d = ED2Config()
    parser.add_argument(
        "--n-d", type=WAYPOINTS, default=d.horizon, help="waypoints N_D (Table I: 80)"
    )
    parser.add_argument(
        "--timesteps", type=bounded(int, 1, 10_000), default=d.timesteps, help="diffusion steps T"
    )
    parser.add_argument("--schedule", choices=("cosine", "linear"), default=d.schedule)
    parser.add_argument(
        "--dim", type=bounded(int, 1, 4096), default=d.dim, help="U-Net channels, first level"
    )
    parser.add_argument(
        "--dim-mults",
        type=bounded(int, 1, 64),
        nargs="+",
        default=list(d.dim_mults),
        help="U-Net levels",
    )
    parser.add_argument(
        "--ed2-steps", type=bounded(int, 1, 10_000_000), default=d.train_steps,
        help="training steps",
    )  # fmt: skip
    parser.add_argument("--ed2-batch", type=bounded(int, 1, 100_000), default=d.batch_size)
    parser.add_argument("--ed2-lr", type=bounded(float, 0, low_open=True), default=d.lr)


def ed2_config(args: argparse.Namespace, seed: int) -> ED2Config:
    """The ED2Config of :func:`add_ed2_options`' options."""
    return ED2Config(
        horizon=args.n_d,
        timesteps=args.timesteps,
        schedule=args.schedule,
        dim=args.dim,
        dim_mults=tuple(args.dim_mults),
        train_steps=args.ed2_steps,
        batch_size=args.ed2_batch,
        lr=args.ed2_lr,
        seed=seed,
    )


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``urplanner ed2``."""
    parser = sub.add_parser("ed2", help="expert data diffusion: demonstrations, model, samples")
    ed2_sub = parser.add_subparsers(dest="ed2_command", required=True)

    demos = ed2_sub.add_parser("demos", help="k verified demonstrations per sub-area (.npz)")
    demos.add_argument("--scene", default="default")
    demos.add_argument(
        "--k", type=bounded(int, 1, 10_000), default=1, help="demonstrations per sub-area"
    )
    demos.add_argument(
        "--source", default=RRTCONNECT, help="'rrtconnect' or a policy (file or shipped name)"
    )
    demos.add_argument("--n-d", type=WAYPOINTS, default=80, help="waypoints per demonstration")
    demos.add_argument("--seed", type=SEED, default=0)
    demos.add_argument(
        "--independent",
        action="store_true",
        help="each demonstration plans to the IK solution nearest the start on its own, as "
        "in the paper (default: one reference posture and route for all)",
    )
    demos.add_argument("--out", type=Path, required=True, help=".npz to write")
    demos.add_argument("--no-progress", action="store_true")
    demos.set_defaults(func=run_demos)

    train = ed2_sub.add_parser("train", help="train ED2 on demonstrations (Algorithm 1)")
    train.add_argument("--demos", type=Path, required=True)
    train.add_argument("--scene", default="default")
    train.add_argument("--seed", type=SEED, default=0)
    train.add_argument("--out", type=Path, required=True, help="model file (.pt) to write")
    add_ed2_options(train)
    train.add_argument("--no-progress", action="store_true")
    train.set_defaults(func=run_train)

    sample = ed2_sub.add_parser("sample", help="generate, verify, fill an expert memory")
    sample.add_argument("--model", type=Path, required=True)
    sample.add_argument("--scene", default="default")
    sample.add_argument(
        "--n", type=bounded(int, 1, 1_000_000), default=100, help="trajectories to generate"
    )
    sample.add_argument("--seed", type=SEED, default=1)
    sample.add_argument("--demos", type=Path, help="demonstrations to draw beside (the PNG)")
    sample.add_argument("--out", type=Path, required=True, help="output folder")
    sample.add_argument("--no-progress", action="store_true")
    sample.set_defaults(func=run_sample)


def run_demos(args: argparse.Namespace) -> int:
    """``urplanner ed2 demos``."""
    scene = load_scene(args.scene)
    t0 = time.perf_counter()
    demos = make_demonstrations(
        scene,
        args.k,
        args.source,
        args.seed,
        args.n_d,
        progress=not args.no_progress,
        consistent=not args.independent,
    )
    demos.save(args.out)
    elapsed = time.perf_counter() - t0
    print(f"{len(demos)} demonstrations ({args.source}) in {elapsed:.1f} s -> {args.out}")
    return 0


def run_train(args: argparse.Namespace) -> int:
    """``urplanner ed2 train``."""
    scene = load_scene(args.scene)
    try:
        demos = Demonstrations.load(args.demos, scene)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    config = ed2_config(args, args.seed)
    model = build_model(config, scene.robot.lower, scene.robot.upper)
    t0 = time.perf_counter()
    losses = train_ed2(model, demos.trajectories, config, progress=not args.no_progress)
    elapsed = time.perf_counter() - t0
    final = float(np.mean(losses[-50:]))
    save_ed2(
        args.out,
        model,
        config,
        {
            "scene": scene.name,
            "scene_hash": scene.content_hash,
            "demos_source": demos.source,
            "demos_per_area": demos.k,
            "demonstrations": len(demos),
            "training_time_s": elapsed,
            "final_loss": final,
        },
    )
    params = sum(p.numel() for p in model.model.parameters())
    print(
        f"ED2 ({params} parameters) trained on {len(demos)} demonstrations: "
        f"{config.train_steps} steps in {elapsed:.1f} s, loss {losses[0]:.3f} -> {final:.4f}; "
        f"{args.out}"
    )
    return 0


def run_sample(args: argparse.Namespace) -> int:
    """``urplanner ed2 sample``: generate, verify, report yield and coverage, plot."""
    from urplanner_core.diffusion.build import generate
    from urplanner_core.diffusion.expert import fill_expert_memory, save_expert_memory
    from urplanner_core.diffusion.plots import plot_demos_vs_generated

    scene = load_scene(args.scene)
    try:
        model, _, meta = load_ed2(args.model)
        demos = Demonstrations.load(args.demos, scene).trajectories if args.demos else None
    except ValueError as exc:
        raise UserError(str(exc)) from None
    if meta.get("scene_hash") not in (None, scene.content_hash):
        raise UserError(f"{args.model}: ED2 model was trained for another scene")
    t0 = time.perf_counter()
    trajs = generate(
        model, args.n, scene.start_configuration, args.seed, 200, not args.no_progress
    )
    sample_s = time.perf_counter() - t0
    t1 = time.perf_counter()
    memory, stats, kept = fill_expert_memory(scene, trajs)
    verify_s = time.perf_counter() - t1
    args.out.mkdir(parents=True, exist_ok=True)
    np.savez(args.out / "samples.npz", trajectories=trajs, kept=kept)
    save_expert_memory(args.out / "expert_memory.npz", memory)
    report = {**stats.to_dict(), "sample_s": sample_s, "verify_s": verify_s}
    (args.out / "stats.json").write_text(json.dumps(report, indent=2) + "\n")
    demos = trajs[:0] if demos is None else demos
    areas = len(stats.per_area)
    png = plot_demos_vs_generated(scene, demos, trajs, kept, args.out / "ed2.png")
    print(
        f"generated {stats.generated} in {sample_s:.1f} s, kept {stats.kept} "
        f"(yield {stats.yield_:.2f}; slab rejected {stats.rejected_slab}, exact rejected "
        f"{stats.rejected_exact}) in {verify_s:.1f} s; {stats.inside} end in the target "
        f"region, coverage {round(stats.coverage * areas)}/{areas} sub-areas; "
        f"{stats.transitions} transitions; {png}"
    )
    return 0
