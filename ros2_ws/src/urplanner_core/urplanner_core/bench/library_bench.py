"""``urplanner bench library``: new layouts of a workcell answered by retrieved sub-policies.

The paper's Fig. 8.3 check. Each layout puts a goal region ``r`` (cycling through the
workcell's regions) and 1–2 random boxes (5–15 cm sides, random yaw, standing on the
support surface) into each *other* region's volume; a box is redrawn until its expanded
box lies in the expanded volume (the library's containment rule, so a sub-policy trained
with that volume can apply). Every layout's goals (random, in region ``r``'s target) are
planned from the scene's start by :class:`~urplanner_core.library.live.LivePlanner` with
the fallback off: a success is an answer of the retrieved sub-policy that the exact check
passes against the layout's real boxes (re-checked here with
:func:`~urplanner_core.verify.check_path`).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from urplanner_core.bench.env_bench import write_section
from urplanner_core.config_fields import bounded
from urplanner_core.errors import UserError
from urplanner_core.geometry.boxes import Boxes
from urplanner_core.library.build import Workcell, load_workcell
from urplanner_core.library.library import LibraryError, PolicyLibrary
from urplanner_core.library.live import LivePlanner
from urplanner_core.library.occupancy import containment
from urplanner_core.planning.pipeline import PlanningRequest
from urplanner_core.planning.service_planner import service_config
from urplanner_core.scene.scene import Scene, scene_from_dict
from urplanner_core.verify import check_path


def _volume(region_volume: dict[str, object], name: str) -> Boxes:
    return Boxes.from_center_size([name], [region_volume["center"]], [region_volume["size"]])


def random_layout(
    workcell: Workcell, goal_region: int, rng: np.random.Generator, name: str
) -> Scene:
    """The base scene with random boxes in every region but ``goal_region`` (module doc)."""
    base = workcell.scene
    margin = base.robot.max_radius + base.safety_offset
    data = base.to_dict()
    boxes = list(data["obstacles"])
    target = workcell.regions[goal_region]
    for k, region in enumerate(workcell.regions):
        if k == goal_region:
            continue
        volume = _volume(region.volume, region.name).expanded(margin)
        centre = np.asarray(region.volume["center"], dtype=float)
        half = np.asarray(region.volume["size"], dtype=float) / 2.0
        for j in range(int(rng.integers(1, 3))):
            for _ in range(1000):
                size = rng.uniform(0.05, 0.15, 3)
                xy = centre[:2] + rng.uniform(-1.0, 1.0, 2) * half[:2]
                z = centre[2] - half[2] + size[2] / 2.0
                yaw = rng.uniform(-np.pi, np.pi)
                quat = [0.0, 0.0, np.sin(yaw / 2.0), np.cos(yaw / 2.0)]
                box = Boxes.from_center_size(["b"], [[*xy, z]], [size], [quat])
                if containment(box.expanded(margin), volume)[0, 0]:
                    break
            else:
                raise ValueError(f"no box fits region {region.name}'s volume")
            boxes.append(
                {
                    "name": f"{region.name}_box{j}",
                    "center": [*xy.tolist(), float(z)],
                    "size": size.tolist(),
                    "orientation": quat,
                }
            )
    data.update(obstacles=boxes, target_region=dict(target.target), name=name)
    return scene_from_dict(data, base.source, name=name, robot=base.robot)


def run_layouts(
    workcell: Workcell, library: PolicyLibrary, layouts: int, goals: int, seed: int
) -> list[dict[str, object]]:
    """One row per layout: goal region, boxes, retrieved entry, learned success, clearance."""
    rng = np.random.default_rng(seed)
    config = service_config()
    rows = []
    for k in range(layouts):
        region = k % len(workcell.regions)
        layout = random_layout(workcell, region, rng, f"layout{k + 1}")
        planner = LivePlanner(layout, None, config, library)
        positions, rotations = layout.target_region.sample(rng, goals)
        ok, used, clearances, times = 0, set(), [], []
        for p, r in zip(positions, rotations, strict=True):
            goal = layout.goal_in_base(p, r)
            response = planner.plan(
                PlanningRequest(goal, layout.start_configuration), np.random.default_rng(0)
            )
            best, _ = library.retrieve(layout, goal)
            used.add(best.name if best is not None else "none")
            if response.success and best is not None and response.policy_used == best.name:
                exact = check_path(layout, response.trajectory.positions).min_distance
                if exact > 0.0:
                    ok += 1
                    clearances.append(exact)
                    times.append(response.planning_time)
        rows.append(
            {
                "layout": layout.name,
                "goal_region": workcell.regions[region].name,
                "boxes": layout.obstacles.count - workcell.scene.obstacles.count,
                "retrieved": ", ".join(sorted(used)),
                "success": ok / goals,
                "min_clearance": min(clearances) if clearances else float("nan"),
                "mean_time": float(np.mean(times)) if times else float("nan"),
            }
        )
    return rows


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``urplanner bench library``."""
    parser = sub.add_parser("library", help="new workcell layouts answered by a library")
    parser.add_argument("workcell", type=Path)
    parser.add_argument("--library", type=Path, required=True)
    parser.add_argument("--layouts", type=bounded(int, 1, 10_000), default=6)
    parser.add_argument(
        "--goals", type=bounded(int, 1, 100_000), default=20, help="goals per layout"
    )
    parser.add_argument("--seed", type=bounded(int, 0, 2**32 - 1), default=0)
    parser.add_argument("--out", type=Path, help="Markdown file for the result section")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Plan every layout's goals and print the table."""
    try:
        workcell = load_workcell(args.workcell)
        library = PolicyLibrary.load(args.library)
    except LibraryError as exc:
        raise UserError(str(exc)) from None
    rows = run_layouts(workcell, library, args.layouts, args.goals, args.seed)
    lines = [
        f"Library `{args.library}` ({', '.join(library.names())}); {args.goals} random goals "
        "per layout from the scene's start, fallback off; success = answered by the retrieved "
        "sub-policy and exact-checked against the layout's real boxes.",
        "",
        "| layout | goal region | random boxes | retrieved | learned success | "
        "min exact clearance | mean planning time |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['layout']} | {r['goal_region']} | {r['boxes']} | {r['retrieved']} | "
            f"{100 * r['success']:.0f} % | {100 * r['min_clearance']:.1f} cm | "
            f"{1e3 * r['mean_time']:.0f} ms |"
        )
    body = "\n".join(lines)
    print(body)
    if args.out is not None:
        command = "urplanner bench library " + " ".join(sys.argv[3:])
        write_section(args.out, "bench library", command.strip(), body)
    return 0
