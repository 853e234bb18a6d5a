"""Boxes no segment can reach are skipped by the collision tests, with identical answers:
the reach bound holds for every configuration, and ``in_collision`` with the reachable
boxes equals the overlap test over every box."""

from __future__ import annotations

import numpy as np
import pytest

from urplanner_core.env.space import in_collision, overlaps
from urplanner_core.geometry.boxes import Boxes
from urplanner_core.robot.model import load_robot
from urplanner_core.scene.scene import load_scene, scene_with_obstacles


@pytest.mark.parametrize("name", ["panda", "iiwa14"])
def test_every_segment_point_stays_within_the_reach_bound(name):
    robot = load_robot(name)
    centre, radius = robot.segment_reach()
    q = np.random.default_rng(0).uniform(robot.lower, robot.upper, (4000, robot.dof))
    p_start, p_end, _ = robot.segment_points(q)
    reach = np.linalg.norm(np.concatenate([p_start, p_end], axis=1) - centre, axis=-1)
    assert reach.max() <= radius + 1e-9
    assert reach.max() > 0.8 * radius  # a bound, not a gross over-estimate


def test_far_boxes_are_skipped_and_collisions_are_the_same():
    scene = load_scene("default")
    rng = np.random.default_rng(1)
    n, near = 400, 20
    centres = np.concatenate(
        [
            rng.uniform([-0.8, -0.8, 0.0], [0.8, 0.8, 1.0], (near, 3)),  # some reachable
            rng.uniform([2.0, -4.0, 0.0], [4.0, 4.0, 2.0], (n - near, 3)),  # none reachable
        ]
    )
    sizes = rng.uniform(0.02, 0.1, (n, 3))
    boxes = Boxes.from_center_size([f"b{i}" for i in range(n)], centres, sizes)
    crowded = scene_with_obstacles(scene, boxes, name="crowded")
    kept = set(crowded.reachable_obstacles.names)
    assert {f"b{i}" for i in range(near, n)}.isdisjoint(kept)
    assert len(kept) > near // 2  # most of the near ones
    q = rng.uniform(scene.robot.lower, scene.robot.upper, (3000, scene.robot.dof))
    full, _, _ = overlaps(crowded, q)
    assert np.array_equal(in_collision(crowded, q), np.any(full > 0.0, axis=(-2, -1)))
    assert in_collision(crowded, q).any() and not in_collision(crowded, q).all()
