"""The ``urplanner`` command line.

Subcommands register themselves from their modules (``add_parser(subparsers)``), so this
file only dispatches. Errors in user input (bad scene, robot, path) print one clear line
and exit with status 2 instead of a traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from urplanner_core import __version__
from urplanner_core.errors import UserError

__all__ = ["UserError", "build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    """The full ``urplanner`` argument parser."""
    from urplanner_core import demo
    from urplanner_core.bags import analyze as bag_analyze
    from urplanner_core.bench import (
        ed2_bench,
        env_bench,
        pipeline_bench,
        planner_bench,
        replanner_bench,
        service_bench,
        train_bench,
        workcell_bench,
    )
    from urplanner_core.diffusion import cli as ed2_cli
    from urplanner_core.evaluation import policy_eval
    from urplanner_core.scene import cli as scene_cli
    from urplanner_core.training import cli as train_cli

    parser = argparse.ArgumentParser(
        prog="urplanner",
        description="URPlanner: learned, IK-free, collision-free motion planning for arms.",
    )
    parser.add_argument("--version", action="version", version=f"urplanner {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    demo.add_parser(sub)
    scene_cli.add_parser(sub)
    train_cli.add_parser(sub)
    policy_eval.add_parser(sub)
    ed2_cli.add_parser(sub)
    bag_analyze.add_parser(sub)
    bench = sub.add_parser("bench", help="benchmarks (timed side by side, not tests)")
    bench_sub = bench.add_subparsers(dest="bench_command", required=True)
    env_bench.add_parser(bench_sub)
    train_bench.add_parser(bench_sub)
    ed2_bench.add_parser(bench_sub)
    planner_bench.add_parser(bench_sub)
    pipeline_bench.add_parser(bench_sub)
    service_bench.add_parser(bench_sub)
    replanner_bench.add_parser(bench_sub)
    workcell_bench.add_parser(bench_sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``urplanner`` console script."""
    from urplanner_core.agents.policy import PolicyError
    from urplanner_core.robot.model import RobotModelError
    from urplanner_core.scene.scene import SceneError

    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (UserError, SceneError, RobotModelError, PolicyError, FileNotFoundError) as exc:
        print(f"urplanner: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
