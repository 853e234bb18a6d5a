"""``urplanner scene``: list, check, import and generate scenes."""

from __future__ import annotations

import argparse
import contextlib
import os
import tempfile
from pathlib import Path

import numpy as np
import yaml

from urplanner_core.errors import UserError
from urplanner_core.scene.escape import planning_start
from urplanner_core.scene.families import FAMILIES, generate
from urplanner_core.scene.goals import pose_acceptance
from urplanner_core.scene.moveit import (
    CHECK_SAMPLES,
    PREGRASP_MAX,
    PREGRASP_STEP,
    import_moveit,
    region_report,
)
from urplanner_core.scene.scene import Scene, SceneError, available_scenes, load_scene


def _pregrasp_arg(text: str) -> float | str:
    if text.strip().lower() == "auto":
        return "auto"
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected a distance in metres or 'auto', got {text!r}"
        ) from None
    if not value >= 0.0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a finite distance >= 0 m, got {text!r}")
    return value


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def _seed_arg(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {value}")
    return value


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``urplanner scene list|check|import-moveit|generate``."""
    parser = sub.add_parser("scene", help="list, validate, import and generate scenes")
    scene_sub = parser.add_subparsers(dest="scene_command", required=True)
    lister = scene_sub.add_parser("list", help="scenes shipped in models/scenes")
    lister.set_defaults(func=_list)
    check = scene_sub.add_parser(
        "check",
        help="validate scene files, summarize them and report the share of the target "
        "region the planner service accepts",
    )
    check.add_argument("scenes", nargs="+", help="scene names or YAML paths")
    check.add_argument(
        "--samples",
        type=_positive_int,
        default=CHECK_SAMPLES,
        help=f"goals sampled from each target region (default {CHECK_SAMPLES})",
    )
    check.set_defaults(func=_check)
    imp = scene_sub.add_parser(
        "import-moveit", help="convert a moveit_msgs/PlanningScene YAML into a scene"
    )
    imp.add_argument("planning_scene", type=Path)
    imp.add_argument("--request", type=Path, help="MotionPlanRequest YAML (start + goal)")
    imp.add_argument("--robot", default="panda")
    imp.add_argument("--safety-offset", type=float, default=0.05)
    imp.add_argument("--name", help="scene name (default: the planning scene's file stem)")
    imp.add_argument(
        "--pregrasp",
        type=_pregrasp_arg,
        default=None,
        metavar="D|auto",
        help="back the goal TCP off by D metres along its tool (z) axis and centre the "
        "target region there; 'auto': the smallest distance, in "
        f"{PREGRASP_STEP * 1000:.0f} mm steps up to {PREGRASP_MAX:.2f} m, at which the "
        "planner service accepts the whole region (default: auto with --grasp-object, "
        "else 0)",
    )
    imp.add_argument(
        "--grasp-object",
        action="append",
        default=[],
        dest="grasp_objects",
        metavar="ID",
        help="collision object id that is the grasp target (repeatable); it stays an obstacle",
    )
    imp.add_argument("--out", type=Path, required=True, help="scene YAML to write")
    imp.set_defaults(func=_import)
    gen = scene_sub.add_parser(
        "generate",
        help="write a cell drawn from a procedural workcell family (--list names them)",
        description="Draw a workcell from a family (a distribution of cells: dimensions, "
        "placement, target region and start drawn from the seed) and write it as a scene "
        "YAML that passes `urplanner scene check` with the whole target region accepted.",
    )
    gen.add_argument(
        "--family",
        nargs="?",
        const="",
        metavar="F",
        help="the family to draw from; without a value, list the families",
    )
    gen.add_argument("--list", action="store_true", help="list the families, one line each")
    gen.add_argument(
        "--seed",
        type=_seed_arg,
        default=0,
        help="integer >= 0 (default 0); the same family and seed write the same file",
    )
    gen.add_argument("--out", type=Path, help="scene YAML to write")
    gen.add_argument(
        "--overwrite",
        action="store_true",
        help="replace --out if it exists (without it an existing file is refused)",
    )
    gen.set_defaults(func=_generate)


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
        scene = load_scene(ref)
        start = planning_start(scene)  # SceneError: a start within the margin without escape
        print("ok", summary(scene))
        if start is not scene.start_configuration:
            turn = float(np.abs(start - scene.start_configuration).max())
            print(
                "  start within the safety margin a_r + a_o: planning begins with a "
                f"{turn:.3f} rad joint line out of it (the trainer starts at its end)"
            )
        print("  " + region_report(scene, samples=args.samples).line())
        share = pose_acceptance(scene, samples=args.samples)
        if share < 1.0:
            print(
                f"  goal poses: {100 * (1 - share):.1f} % of the accepted positions' sampled "
                "poses put the hand in an obstacle (refused, GOAL_IN_COLLISION: no "
                "configuration reaches them)"
            )
    return 0


def _write_scene(scene: Scene, path: Path, text: str | None = None) -> None:
    """Write ``scene`` to ``path`` all-or-nothing: a temporary file next to it is written
    (``text``, the scene's YAML; default: a plain dump of :meth:`Scene.to_dict`), re-loaded
    and compared, then renamed over ``path``; on any error it is removed."""
    target = Path(path)
    if target.is_dir():
        raise SceneError(f"{target}: --out is a directory; give the scene YAML file to write")
    if not target.parent.is_dir():
        raise SceneError(f"{target}: cannot write scene: directory {target.parent} missing")
    fd, tmp_name = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    tmp = Path(tmp_name)
    try:
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes it 0600; give it a normal mode
        with os.fdopen(fd, "w") as handle:
            handle.write(
                yaml.safe_dump(scene.to_dict(), sort_keys=False) if text is None else text
            )
        if load_scene(tmp).content_hash != scene.content_hash:
            raise SceneError(f"{target}: the written scene does not read back identically")
        os.replace(tmp, target)
    except OSError as exc:
        raise SceneError(f"{target}: cannot write scene: {exc.strerror or exc}") from exc
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _import(args: argparse.Namespace) -> int:
    pregrasp = args.pregrasp
    if pregrasp is None:
        pregrasp = "auto" if args.grasp_objects else 0.0
    result = import_moveit(
        args.planning_scene,
        args.request,
        robot=args.robot,
        safety_offset=args.safety_offset,
        name=args.name,
        pregrasp=pregrasp,
        grasp_objects=args.grasp_objects,
    )
    _write_scene(result.scene, args.out)
    print(f"wrote {args.out}: {summary(result.scene)}")
    print(result.summary())
    return 0


def _generate(args: argparse.Namespace) -> int:
    if args.list or args.family == "":
        width = max(len(name) for name in FAMILIES)
        for family in FAMILIES.values():
            print(f"{family.name:<{width}}  {family.summary}")
        return 0
    if args.family is None:
        raise UserError(
            "scene generate: give --family F (`urplanner scene generate --list` names them)"
        )
    if args.out is None:
        raise UserError("scene generate: give --out PATH, the scene YAML to write")
    if args.out.is_dir():
        raise UserError(f"{args.out}: --out is a directory; give the scene YAML file to write")
    if args.out.exists() and not args.overwrite:
        raise UserError(
            f"{args.out}: --out exists; pass --overwrite to replace it, or choose another --out"
        )
    cell = generate(args.family, args.seed)
    _write_scene(cell.scene, args.out, cell.text)
    print(f"wrote {args.out}: {summary(cell.scene)}")
    print(f"  {cell.description}" + (f" (draw {cell.draws})" if cell.draws > 1 else ""))
    print("  " + region_report(cell.scene).line())
    return 0
