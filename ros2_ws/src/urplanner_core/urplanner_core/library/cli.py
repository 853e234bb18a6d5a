"""``urplanner library list|check|build``: inspect, query and build policy libraries."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from urplanner_core.errors import UserError
from urplanner_core.geometry.boxes import quat_xyzw_to_matrix
from urplanner_core.library.library import LibraryError, PolicyLibrary
from urplanner_core.safe_io import check_output_dir
from urplanner_core.scene.scene import load_scene


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``urplanner library``."""
    parser = sub.add_parser("library", help="policy libraries: list, check, build")
    lib_sub = parser.add_subparsers(dest="library_command", required=True)

    show = lib_sub.add_parser("list", help="the entries of a library")
    show.add_argument("library", type=Path, help="library folder (with library.yaml)")
    show.set_defaults(func=run_list)

    check = lib_sub.add_parser(
        "check",
        help="load and verify a library; with --scene and --goal, which entry applies",
    )
    check.add_argument("library", type=Path)
    check.add_argument("--scene", help="current scene (name or YAML) to judge the entries in")
    check.add_argument(
        "--goal", type=float, nargs=3, metavar=("X", "Y", "Z"), help="goal position (world)"
    )
    check.add_argument(
        "--quat",
        type=float,
        nargs=4,
        metavar=("QX", "QY", "QZ", "QW"),
        help="goal orientation (default: the scene's target orientation)",
    )
    check.set_defaults(func=run_check)

    build = lib_sub.add_parser(
        "build", help="train the sub-policies of a workcell's regions into a library"
    )
    build.add_argument("workcell", type=Path, help="workcell YAML (urplanner_core.library.build)")
    build.add_argument("--out", type=Path, required=True, help="library folder")
    build.add_argument(
        "--ray",
        metavar="ADDRESS",
        help="run the jobs on a Ray cluster (auto, ray://HOST:PORT, or local); default: "
        "local processes",
    )
    build.add_argument("--parallel", type=int, default=1, help="local jobs at a time")
    build.set_defaults(func=run_build)


def _load(path: Path) -> PolicyLibrary:
    try:
        return PolicyLibrary.load(path)
    except LibraryError as exc:
        raise UserError(str(exc)) from None


def run_list(args: argparse.Namespace) -> int:
    """Print one line per entry."""
    library = _load(args.library)
    print(f"{library.root}: {len(library.entries)} sub-policies")
    for entry in library.entries:
        region = entry.scene.target_region
        print(
            f"  {entry.name}: robot {entry.scene.robot.name}, target centre "
            f"{np.round(region.center, 3).tolist()} size {np.round(region.size, 3).tolist()} "
            f"(±{entry.goal_margin:g} m), occupancy {', '.join(entry.scene.obstacles.names)}"
        )
    return 0


def run_check(args: argparse.Namespace) -> int:
    """Verify the library; with a scene and goal, print every entry's verdict."""
    library = _load(args.library)
    print(f"{library.root}: {len(library.entries)} sub-policies load and match their scenes")
    if args.scene is None and args.goal is None:
        return 0
    if args.scene is None or args.goal is None:
        raise UserError("library check: --scene and --goal go together")
    scene = load_scene(args.scene)
    if args.quat is not None:
        quat = np.asarray(args.quat, dtype=float)
        if not np.all(np.isfinite(quat)) or abs(np.linalg.norm(quat) - 1.0) > 1e-3:
            raise UserError("library check: --quat must be a finite unit quaternion")
        rot = quat_xyzw_to_matrix(quat)
    else:
        rot = scene.target_region.rotation
    if not np.all(np.isfinite(args.goal)):
        raise UserError("library check: --goal must be finite")
    world_T_goal = np.eye(4)
    world_T_goal[:3, :3] = rot
    world_T_goal[:3, 3] = args.goal
    best, judged = library.retrieve(scene, scene.base_T_world @ world_T_goal)
    for verdict in judged:
        print(f"  {verdict.line()}")
    print(f"retrieved: {best.name if best else 'none (the fallback would answer)'}")
    return 0 if best is not None else 1


def run_build(args: argparse.Namespace) -> int:
    """Build (or resume) a workcell's library."""
    from urplanner_core.library.build import build_library, load_workcell
    from urplanner_core.training.jobs import JobError, TrainJob

    if args.parallel < 1:
        raise UserError(f"library build: --parallel must be >= 1, got {args.parallel}")
    check_output_dir(args.out, "library folder")
    try:
        workcell = load_workcell(args.workcell)
    except LibraryError as exc:
        raise UserError(str(exc)) from None

    def progress(job: TrainJob, done: int, total: int) -> None:
        if job.done or done % 25 == 0:
            state = "done" if job.done else f"{done}/{total} episodes"
            print(f"  {job.name}: {state}", flush=True)

    def note(text: str) -> None:
        print(f"  note: {text}", flush=True)

    try:
        library = build_library(workcell, args.out, args.ray, args.parallel, progress, note)
    except (JobError, LibraryError) as exc:  # each says what to do (a stopped job: resume)
        raise UserError(f"library build: {exc}") from None
    print(f"library {library.root / 'library.yaml'}: {', '.join(library.names())}")
    return 0
