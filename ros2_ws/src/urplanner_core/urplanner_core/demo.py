"""``urplanner demo``: the core demo on a scene, with no ROS.

Loads the scene, takes the straight joint-space line from the start configuration to an IK
solution of the target-region centre (the naive plan a learned planner must beat), and
prints, per waypoint sample, the collisions with the expanded boxes, the UOAR and the exact
clearance to the real boxes.
"""

from __future__ import annotations

import argparse

import numpy as np

from urplanner_core.config_fields import bounded
from urplanner_core.env.space import first_collision, overlaps
from urplanner_core.errors import UserError
from urplanner_core.geometry.slab import uoar
from urplanner_core.planning.ik import solve_ik
from urplanner_core.scene.scene import Scene, load_scene
from urplanner_core.verify import exact_clearance

#: ``--waypoints`` at most (each costs about 8 KB; the table shows ten).
MAX_WAYPOINTS = 10_000


def straight_line_report(scene: Scene, waypoints: int = 41, seed: int = 0) -> dict[str, object]:
    """Roll the straight joint line start → IK(target centre) and measure it.

    Returns a dict with the path ``q (T, dof)``, per-waypoint ``uoar (T,)``, ``collides
    (T,)`` (segments overlapping expanded boxes), exact ``clearance (T,)`` (m), the first
    colliding waypoint in the parameterized space and by the exact check, and the goal.
    """
    rng = np.random.default_rng(seed)
    region = scene.target_region
    base_T_goal = scene.goal_in_base(region.center, region.rotation)
    ik = solve_ik(scene.robot, base_T_goal, rng, scene.start_configuration)
    if not ik.found:
        raise ValueError(f"scene '{scene.name}': no IK solution for the target-region centre")
    q_goal = ik.solutions[0]
    q_path = np.linspace(scene.start_configuration, q_goal, waypoints)
    ovl, lengths, _ = overlaps(scene, q_path)
    exact = exact_clearance(scene).check_path(q_path)
    return {
        "q": q_path,
        "uoar": uoar(ovl, lengths),
        "collides": np.any(ovl > 0, axis=(-2, -1)),
        "clearance": exact.per_waypoint,
        "first_collision_space": first_collision(scene, q_path),
        "first_collision_exact": exact.first_collision,
        "min_clearance": exact.min_distance,
        "closest": (exact.link, exact.obstacle),
        "goal": base_T_goal,
    }


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``urplanner demo``."""
    parser = sub.add_parser("demo", help="core demo: straight joint line in a scene")
    parser.add_argument("--scene", default="default", help="scene name or YAML path")
    parser.add_argument(
        "--waypoints",
        type=bounded(int, 2, MAX_WAYPOINTS),
        default=41,
        help=f"samples of the straight line, 2 to {MAX_WAYPOINTS}",
    )
    parser.add_argument("--seed", type=bounded(int, 0, 2**32 - 1), default=0, help="IK seed")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Print the straight-line report."""
    scene = load_scene(args.scene)
    try:
        report = straight_line_report(scene, args.waypoints, args.seed)
    except ValueError as exc:  # no IK solution for the region's centre
        raise UserError(str(exc)) from None
    robot = scene.robot
    print(
        f"scene {scene.name}: robot {robot.name} ({robot.dof} joints, {robot.n_segments} "
        f"segments, a_r {robot.link_radius} m), {scene.obstacles.count} boxes, "
        f"a_o {scene.safety_offset} m"
    )
    goal = report["goal"][:3, 3]
    print(f"straight joint line start -> IK(target centre {np.round(goal, 3).tolist()})")
    print(f"{'waypoint':>8} {'collides':>9} {'UOAR':>9} {'clearance_cm':>13}")
    step = max(1, len(report["q"]) // 10)
    for i in range(0, len(report["q"]), step):
        print(
            f"{i:>8} {str(bool(report['collides'][i])):>9} {report['uoar'][i] + 0.0:>9.4f} "
            f"{100 * report['clearance'][i]:>13.2f}"
        )
    print(
        f"waypoints colliding (expanded boxes): {int(report['collides'].sum())}/"
        f"{len(report['q'])}; first: {report['first_collision_space']}"
    )
    link, obstacle = report["closest"]
    print(
        f"exact min clearance {100 * report['min_clearance']:.2f} cm ({link} vs {obstacle}); "
        f"first exact collision: {report['first_collision_exact']}"
    )
    return 0
