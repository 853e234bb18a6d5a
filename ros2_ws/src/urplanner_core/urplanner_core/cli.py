"""The ``urplanner`` command line.

Subcommands register themselves from their modules (``add_parser(subparsers)``), so this
file only dispatches. Errors in user input (bad scene, robot, path) print one clear line
and exit with status 2 instead of a traceback.

``urplanner bench service|replanner`` start ROS nodes, so they live with the nodes in
``urplanner_ros.bench`` (:data:`ROS_BENCHMARKS`). The core imports no ROS: they are looked
up by module name when the parser is built (those modules load no rclpy either), and
without the ROS package the subcommand says how to get it.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from urplanner_core import __version__
from urplanner_core.errors import UserError

__all__ = ["ROS_BENCHMARKS", "UserError", "build_parser", "main"]

#: ``urplanner bench`` subcommands of the ROS package: name → (module, help).
ROS_BENCHMARKS: dict[str, tuple[str, str]] = {
    "service": ("urplanner_ros.bench.service", "planner service round trips vs RRTConnect"),
    "replanner": (
        "urplanner_ros.bench.replanner",
        "replanner command rate while tracking a basket",
    ),
}


def _add_ros_benchmark(sub: argparse._SubParsersAction, name: str) -> None:
    """Register ``urplanner bench NAME`` from the ROS package, or a stand-in that says why
    it cannot run."""
    module_name, help_text = ROS_BENCHMARKS[name]
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        # Only the ROS package itself missing; a broken install still raises.
        if exc.name is None or not f"{module_name}.".startswith(f"{exc.name}."):
            raise
        # No option prefix: every argument (even --help) lands in `args` and gets the reason.
        parser = sub.add_parser(
            name, help=f"{help_text} (needs the ROS workspace)", prefix_chars="\0", add_help=False
        )
        parser.add_argument("args", nargs="*")

        def unavailable(_args: argparse.Namespace) -> int:
            raise UserError(
                f"`urplanner bench {name}` needs the ROS package urplanner_ros ({module_name} "
                "is not importable): build the workspace (make build) and source "
                "ros2_ws/install/setup.bash"
            )

        parser.set_defaults(func=unavailable)
        return
    module.add_parser(sub)


def build_parser() -> argparse.ArgumentParser:
    """The full ``urplanner`` argument parser."""
    from urplanner_core import demo
    from urplanner_core.bags import analyze as bag_analyze
    from urplanner_core.bench import (
        cells_bench,
        ed2_bench,
        env_bench,
        joint_goal_bench,
        library_bench,
        pipeline_bench,
        planner_bench,
        profile_bench,
        stage_order_bench,
        train_bench,
        transfer_bench,
        update_bench,
        workcell_bench,
    )
    from urplanner_core.diffusion import cli as ed2_cli
    from urplanner_core.evaluation import policy_eval
    from urplanner_core.evaluation import stage_evidence as stages_cli
    from urplanner_core.library import cli as library_cli
    from urplanner_core.robot import radii as robot_cli
    from urplanner_core.scene import cli as scene_cli
    from urplanner_core.training import cli as train_cli
    from urplanner_core.training import fit as fit_cli

    parser = argparse.ArgumentParser(
        prog="urplanner",
        description="URPlanner: learned, IK-free, collision-free motion planning for arms.",
    )
    parser.add_argument("--version", action="version", version=f"urplanner {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    demo.add_parser(sub)
    scene_cli.add_parser(sub)
    train_cli.add_parser(sub)
    fit_cli.add_parser(sub)
    policy_eval.add_parser(sub)
    stages_cli.add_parser(sub)
    ed2_cli.add_parser(sub)
    bag_analyze.add_parser(sub)
    library_cli.add_parser(sub)
    robot_cli.add_parser(sub)
    bench = sub.add_parser("bench", help="benchmarks (timed side by side, not tests)")
    bench_sub = bench.add_subparsers(dest="bench_command", required=True)
    env_bench.add_parser(bench_sub)
    train_bench.add_parser(bench_sub)
    ed2_bench.add_parser(bench_sub)
    planner_bench.add_parser(bench_sub)
    pipeline_bench.add_parser(bench_sub)
    profile_bench.add_parser(bench_sub)
    for name in ROS_BENCHMARKS:
        _add_ros_benchmark(bench_sub, name)
    workcell_bench.add_parser(bench_sub)
    transfer_bench.add_parser(bench_sub)
    library_bench.add_parser(bench_sub)
    update_bench.add_parser(bench_sub)
    cells_bench.add_parser(bench_sub)
    stage_order_bench.add_parser(bench_sub)
    joint_goal_bench.add_parser(bench_sub)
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
