"""``urplanner scene``: list, check and import scenes."""

from __future__ import annotations

import argparse
from pathlib import Path

from urplanner_core.scene.moveit import import_moveit_scene
from urplanner_core.scene.scene import Scene, available_scenes, load_scene, save_scene


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``urplanner scene list|check|import-moveit``."""
    parser = sub.add_parser("scene", help="list, validate and import scenes")
    scene_sub = parser.add_subparsers(dest="scene_command", required=True)
    lister = scene_sub.add_parser("list", help="scenes shipped in models/scenes")
    lister.set_defaults(func=_list)
    check = scene_sub.add_parser("check", help="validate scene files and summarize them")
    check.add_argument("scenes", nargs="+", help="scene names or YAML paths")
    check.set_defaults(func=_check)
    imp = scene_sub.add_parser(
        "import-moveit", help="convert a moveit_msgs/PlanningScene YAML into a scene"
    )
    imp.add_argument("planning_scene", type=Path)
    imp.add_argument("--request", type=Path, help="MotionPlanRequest YAML (start + goal)")
    imp.add_argument("--robot", default="panda")
    imp.add_argument("--safety-offset", type=float, default=0.05)
    imp.add_argument("--out", type=Path, required=True, help="scene YAML to write")
    imp.set_defaults(func=_import)


def summary(scene: Scene) -> str:
    """One line describing a scene."""
    region = scene.target_region
    return (
        f"{scene.name}: robot {scene.robot.name}, {scene.obstacles.count} boxes, a_o "
        f"{scene.safety_offset} m, target centre {region.center.round(3).tolist()} size "
        f"{region.size.round(3).tolist()}, hash {scene.content_hash[:12]}"
    )


def _list(args: argparse.Namespace) -> int:
    for name in available_scenes():
        print(summary(load_scene(name)))
    return 0


def _check(args: argparse.Namespace) -> int:
    for ref in args.scenes:
        print("ok", summary(load_scene(ref)))
    return 0


def _import(args: argparse.Namespace) -> int:
    scene = import_moveit_scene(
        args.planning_scene, args.request, robot=args.robot, safety_offset=args.safety_offset
    )
    save_scene(scene, args.out)
    print(f"wrote {args.out}: {summary(scene)}")
    return 0
