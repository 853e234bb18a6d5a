"""``urplanner bench env``: cost of environment interactions per obstacle reward.

One interaction = observe + evaluate 7 candidate actions (APE2's M×N+1 with M=2, N=3) in
the parameterized space + step + reward — what Table 7.2's execution-time column times.
The UOAR, PLR and exact-distance (coal capsule–box, CAR) rewards run on the same scenes,
actions and seeds in one run.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from urplanner_core.config_fields import bounded
from urplanner_core.env.reach_env import EnvConfig, ReachEnv
from urplanner_core.errors import UserError
from urplanner_core.safe_io import read_text_bounded
from urplanner_core.scene.scene import Scene, load_scene

#: Scenes per obstacle count (the shipped scaling variants).
SCALING_SCENES = {4: "scaling_4", 8: "scaling_8", 16: "scaling_16", 64: "scaling_64"}
REWARDS = ("uoar", "plr", "car")


def time_interactions(
    scene: Scene, reward: str, interactions: int = 300, candidates: int = 7, seed: int = 0
) -> float:
    """Wall time (s) of ``interactions`` peek-``candidates``-then-step interactions."""
    env = ReachEnv(scene, EnvConfig(obstacle_reward=reward), np.random.default_rng(seed))
    rng = np.random.default_rng(seed + 1)
    actions = rng.uniform(-1.0, 1.0, (interactions, candidates, scene.robot.dof))
    env.reset()
    start = time.perf_counter()
    for i in range(interactions):
        _, immediate = env.peek(actions[i])
        result = env.step(actions[i, int(np.argmax(immediate))])
        if result.terminated or result.truncated:
            env.reset()
    return time.perf_counter() - start


def run_bench(
    counts: Sequence[int], rewards: Sequence[str], interactions: int, repeats: int, seed: int
) -> list[dict[str, object]]:
    """Median-of-``repeats`` timings for each obstacle count × reward."""
    rows = []
    for count in counts:
        scene = load_scene(SCALING_SCENES[count])
        for reward in rewards:
            times = [
                time_interactions(scene, reward, interactions, seed=seed + r)
                for r in range(repeats)
            ]
            rows.append(
                {
                    "obstacles": scene.obstacles.count,
                    "scene": scene.name,
                    "reward": reward,
                    "seconds": float(np.median(times)),
                    "min": float(np.min(times)),
                    "max": float(np.max(times)),
                }
            )
    return rows


def format_table(rows: list[dict[str, object]], interactions: int) -> str:
    """Markdown table: one row per obstacle count, one column per reward."""
    rewards = list(dict.fromkeys(r["reward"] for r in rows))
    counts = list(dict.fromkeys(r["obstacles"] for r in rows))
    head = "| obstacles | " + " | ".join(f"{r.upper()} (s / {interactions})" for r in rewards)
    lines = [head + " |", "|---|" + "---|" * len(rewards)]
    for count in counts:
        cells = []
        for reward in rewards:
            row = next(r for r in rows if r["obstacles"] == count and r["reward"] == reward)
            cells.append(f"{row['seconds']:.3f} [{row['min']:.3f}, {row['max']:.3f}]")
        lines.append(f"| {count} | " + " | ".join(cells) + " |")
    uoar_rows = [r for r in rows if r["reward"] == "uoar"]
    if len(uoar_rows) >= 2:
        growth = uoar_rows[-1]["seconds"] / uoar_rows[0]["seconds"]
        lines.append("")
        lines.append(
            f"UOAR cost growth from {uoar_rows[0]['obstacles']} to "
            f"{uoar_rows[-1]['obstacles']} obstacles: {growth:.2f}x"
        )
    return "\n".join(lines)


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``urplanner bench env``."""
    parser = sub.add_parser("env", help="time 300 interactions per obstacle reward")
    parser.add_argument("--obstacles", default="4,8,16,64", help="comma-separated counts")
    parser.add_argument("--rewards", default=",".join(REWARDS))
    parser.add_argument("--interactions", type=bounded(int, 1, 100_000), default=300)
    parser.add_argument("--repeats", type=bounded(int, 1, 1000), default=3)
    parser.add_argument("--seed", type=bounded(int, 0, 2**32 - 1), default=0)
    parser.add_argument("--out", type=Path, help="Markdown file to write the table into")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the benchmark, print the table and optionally write it with the command."""
    known = ", ".join(str(c) for c in SCALING_SCENES)
    try:
        counts = [int(c) for c in args.obstacles.split(",")]
    except ValueError:
        raise UserError(
            f"--obstacles {args.obstacles!r}: expected comma-separated counts ({known})"
        ) from None
    unknown = [c for c in counts if c not in SCALING_SCENES]
    if unknown:
        raise UserError(f"--obstacles: no scaling scene for {unknown}; use {known}")
    rewards = args.rewards.split(",")
    if wrong := [r for r in rewards if r not in REWARDS]:
        raise UserError(f"--rewards: unknown {wrong}; choose from {', '.join(REWARDS)}")
    rows = run_bench(counts, rewards, args.interactions, args.repeats, args.seed)
    table = format_table(rows, args.interactions)
    print(table)
    if args.out:
        command = (
            f"urplanner bench env --obstacles {args.obstacles} --rewards {args.rewards} "
            f"--interactions {args.interactions} --repeats {args.repeats}"
        )
        write_section(args.out, "bench env", command, table)
        print(f"wrote {args.out}")
    return 0


def write_section(path: Path, key: str, command: str, body: str) -> None:
    """Replace (or append) the section ``key`` of a Markdown file, atomically."""
    begin, end = f"<!-- begin {key} -->", f"<!-- end {key} -->"
    text = read_text_bounded(path, "benchmark file") if path.exists() else "# Benchmarks\n"
    block = f"{begin}\nCommand: `{command}`\n\n{body}\n{end}"
    if begin in text and end in text:
        text = text[: text.index(begin)] + block + text[text.index(end) + len(end) :]
    else:
        text = text.rstrip("\n") + "\n\n" + block + "\n"
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)
