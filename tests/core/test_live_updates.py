"""Bounded live scene updates (issue 23): the update's cost is linear in the obstacles, the
exact check is the same as before, scene sanity at the boundary (the workspace bound and the
start state, the rules of scene files), summaries instead of name lists, a cap, "no change"
without a version bump, the scene version in every answer, and request defaults that do
not wait for a long update."""

from __future__ import annotations

import threading
import time

import coal
import numpy as np
import pinocchio as pin
import pytest
import yaml

from urplanner_core.bench.update_bench import far_boxes
from urplanner_core.library.live import LivePlanner, StartCollisionError
from urplanner_core.library.updates import (
    MAX_NAME_LENGTH,
    ObstacleUpdate,
    SceneUpdateError,
    apply_updates,
    count_after,
    describe,
)
from urplanner_core.planning.pipeline import PipelineConfig, PlanningRequest
from urplanner_core.scene.scene import (
    MAX_OBSTACLE_DISTANCE,
    MAX_OBSTACLE_SIZE,
    SceneError,
    load_scene,
)
from urplanner_core.verify import new_exact_clearance

SCENE = load_scene("default")


def _far_boxes(n: int, tag: str = "b") -> list[ObstacleUpdate]:
    """``n`` small boxes 1.5–4 m from the base: outside the arm's reach, inside the bound."""
    return far_boxes(n, n, tag)


def _planner() -> LivePlanner:
    return LivePlanner(SCENE, None, PipelineConfig(retries=0))


def _goal() -> np.ndarray:
    region = SCENE.target_region
    return SCENE.goal_in_base(region.center, region.rotation)


# -- the exact check and the build cost -------------------------------------------------


@pytest.mark.parametrize("scene_name", ["default", "scenario1_kuka", "scenario3_panda_complex"])
def test_exact_distances_equal_pinocchio_collision_pairs(scene_name):
    """The checker computes each robot geometry / box pair with coal itself; the result is
    bit for bit that of pinocchio's collision pairs (the former implementation) on a fresh
    geometry data, for every pair and every configuration."""
    scene = load_scene(scene_name)
    exact = new_exact_clearance(scene)
    robot_ids = exact._robot_ids
    geom = pin.GeometryModel()
    for gid in robot_ids:
        geom.addGeometryObject(exact.geometry_model.geometryObjects[gid])
    base_T_box = scene.base_T_world @ scene.obstacles.world_T_box
    boxes = [
        geom.addGeometryObject(
            pin.GeometryObject(
                f"obstacle/{name}", 0, 0, pin.SE3(t[:3, :3], t[:3, 3]), coal.Box(*(2.0 * h))
            )
        )
        for name, t, h in zip(
            scene.obstacles.names, base_T_box, scene.obstacles.half_extents, strict=True
        )
    ]
    for r in range(len(robot_ids)):
        for b in boxes:
            geom.addCollisionPair(pin.CollisionPair(r, b))
    robot = scene.robot
    qs = np.random.default_rng(0).uniform(robot.lower, robot.upper, size=(25, robot.dof))
    data = exact.model.createData()
    model_data, placements = exact._scratch()
    for q in qs:
        q_model = exact._to_model_q(q[None])[0]
        fresh = geom.createData()
        for request in fresh.distanceRequests:
            request.enable_signed_distance = True
        pin.updateGeometryPlacements(exact.model, data, geom, fresh, q_model)
        reference = np.array(
            [
                pin.computeDistance(geom, fresh, k).min_distance
                for k in range(len(boxes) * len(robot_ids))
            ]
        )
        pin.updateGeometryPlacements(
            exact.model, model_data, exact.geometry_model, placements, q_model
        )
        check = exact._pair_check()
        check.placed(placements)
        mine = np.array([check.distance(k) for k in range(len(reference))])
        assert np.array_equal(mine, reference)
        assert exact.distances(q[None])[0] == reference.min()


def test_the_checker_holds_no_pair_per_box():
    """The pinocchio geometry model holds the robot alone: no object or collision pair per
    box, whose construction was superlinear (13 s of 17.6 s for 2,000 boxes)."""
    scene = apply_updates(SCENE, _far_boxes(2000))
    exact, few = new_exact_clearance(scene), new_exact_clearance(SCENE)
    assert exact.geometry_model.ngeoms == few.geometry_model.ngeoms
    assert len(exact.geometry_model.collisionPairs) == 0
    assert len(exact.obstacle_names) == scene.obstacles.count == 2005


def _update_cpu_seconds(n: int) -> float:
    """CPU time (this thread; robust to other load) of one update adding ``n`` boxes, the
    lesser of two runs."""
    best = np.inf
    for _ in range(2):
        planner = _planner()
        updates = _far_boxes(n)
        start = time.thread_time()
        planner.update(updates)
        best = min(best, time.thread_time() - start)
    return best


def test_update_cost_is_linear_in_the_boxes():
    """Four times the boxes cost well under 16 times as much (the quadratic build: 4 s for
    1,000 boxes, 58 s for 3,000), and 4,000 boxes take well under the 5 s the issue asks."""
    small, large = _update_cpu_seconds(1000), _update_cpu_seconds(4000)
    assert large < 8.0 * small + 0.05, (small, large)
    assert large < 5.0, large


# -- validation at the boundary -----------------------------------------------------------


def test_untouched_boxes_keep_their_poses_and_order():
    updated = apply_updates(
        SCENE,
        [
            ObstacleUpdate("remove", "bin_front"),
            ObstacleUpdate("add", "table", "box", (1.0, 1.0, 0.05), (0.3, 0.0, -0.03)),
            ObstacleUpdate("add", "crate", "box", (0.1, 0.1, 0.1), (0.3, 0.4, 0.2)),
            ObstacleUpdate("add", "bin_front", "box", (0.04, 0.7, 0.2), (0.8, 0.0, 0.1)),
            ObstacleUpdate("move", "crate", position=(0.3, 0.45, 0.2)),
        ],
    )
    # A replaced box keeps its place; a removed and re-added one goes to the end.
    assert updated.obstacles.names == (
        "table", "bin_back", "bin_left", "divider", "crate", "bin_front",
    )  # fmt: skip
    for name in ("bin_back", "bin_left", "divider"):
        old, new = SCENE.obstacles.names.index(name), updated.obstacles.names.index(name)
        assert np.array_equal(updated.obstacles.world_T_box[new], SCENE.obstacles.world_T_box[old])
        assert np.array_equal(
            updated.obstacles.half_extents[new], SCENE.obstacles.half_extents[old]
        )
    np.testing.assert_allclose(updated.obstacles.world_T_box[4][:3, 3], [0.3, 0.45, 0.2])
    np.testing.assert_allclose(updated.obstacles.half_extents[4], [0.05, 0.05, 0.05])
    assert updated.content_hash != SCENE.content_hash and updated.robot is SCENE.robot


def test_summary_names_counts_and_the_first_names():
    updates = [ObstacleUpdate("add", f"box_{i}", "box", (0.1,) * 3) for i in (1, 2, 3)]
    updates += [ObstacleUpdate("remove", f"b{i}") for i in range(1000)]
    assert describe(updates) == (
        "add 3 (box_1, box_2, box_3), remove 1000 (b0, b1, b2, … 997 more)"
    )
    assert describe([]) == "no change"
    assert count_after(["a", "b"], [("add", "c"), ("add", "a"), ("remove", "b")]) == 2


@pytest.mark.parametrize(
    ("update", "match"),
    [
        (
            ObstacleUpdate("add", "huge", "box", (1e300, 0.1, 0.1), (2.0, 0.0, 0.0)),
            f"update 1 (add 'huge'): size [1e+300, 0.1, 0.1] m is outside the workspace bound "
            f"(every extent at most {MAX_OBSTACLE_SIZE:g} m)",
        ),
        (
            ObstacleUpdate("add", "slab", "box", (1e9, 1e9, 0.1), (0.0, 0.0, -5.0)),
            "outside the workspace bound (every extent at most 10 m)",
        ),
        (
            ObstacleUpdate("add", "post", "cylinder", (12.0, 0.05), (2.0, 0.0, 0.0)),
            "update 1 (add 'post'): size [0.1, 0.1, 12.0] m is outside the workspace bound",
        ),
        (
            ObstacleUpdate("add", "far", "box", (0.1, 0.1, 0.1), (30.0, 40.0, 0.0)),
            f"update 1 (add 'far'): centre [30.0, 40.0, 0.0] is 50 m from the robot base, "
            f"outside the workspace bound ({MAX_OBSTACLE_DISTANCE:g} m)",
        ),
        (
            ObstacleUpdate("move", "table", position=(0.0, 0.0, 11.0)),
            "update 1 (move 'table'): centre [0.0, 0.0, 11.0] is 11 m from the robot base",
        ),
        (
            ObstacleUpdate("add", "x" * 5000, "box", (0.1, 0.1, 0.1)),
            f"update 1 (add '{'x' * 40}…'): the obstacle id has 5000 characters, more than the "
            f"{MAX_NAME_LENGTH} allowed",
        ),
    ],
)
def test_out_of_bounds_updates_are_refused_and_change_nothing(update, match):
    planner = _planner()
    fine = ObstacleUpdate("add", "fine", "box", (0.1, 0.1, 0.1), (0.3, 0.5, 0.3))
    with pytest.raises(SceneUpdateError) as info:
        planner.update([fine, update])
    assert match in str(info.value)
    assert len(str(info.value)) < 300
    assert planner.version == 0 and planner.scene is SCENE


def test_an_unknown_name_lists_the_first_obstacles_only():
    scene = apply_updates(SCENE, _far_boxes(1000))
    with pytest.raises(SceneUpdateError) as info:
        apply_updates(scene, [ObstacleUpdate("remove", "ghost")])
    message = str(info.value)
    assert "update 0 (remove 'ghost'): no obstacle of that name (obstacles: table, " in message
    assert "… 1002 more)" in message and len(message) < 200


def test_a_scene_file_outside_the_workspace_bound_is_refused(tmp_path):
    """The same rule as updates (one function): ``urplanner scene check`` refuses it."""
    from urplanner_core.cli import main

    data = yaml.safe_load(SCENE.source.read_text())
    data["obstacles"].append({"name": "slab", "center": [0.0, 0.0, -5.0], "size": [1e9, 1e9, 1]})
    path = tmp_path / "huge.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(SceneError) as info:
        load_scene(path)
    assert (
        "key 'obstacles': obstacle 'slab': size [1000000000.0, 1000000000.0, 1.0] m is outside "
        "the workspace bound (every extent at most 10 m)"
    ) in str(info.value)
    assert main(["scene", "check", str(path)]) != 0
    for name in ("default", "scenario3_panda_complex", "shelf_cell"):
        load_scene(name)  # the shipped scenes are inside it


# -- the live planner -----------------------------------------------------------------------


def test_the_cap_refuses_before_anything_changes():
    planner = _planner()
    with pytest.raises(SceneUpdateError) as info:
        planner.update(_far_boxes(10), max_obstacles=12)
    assert str(info.value) == (
        "the update would leave 15 obstacles in the scene, more than the cap max_obstacles = 12"
    )
    assert planner.version == 0 and planner.scene is SCENE
    result = planner.update(_far_boxes(7), max_obstacles=12)  # exactly the cap
    assert result.version == 1 and result.obstacles == 12


def test_empty_or_idle_update_changes_nothing():
    planner = _planner()
    result = planner.update([])
    assert not result.changed and result.version == 0 and planner.scene is SCENE
    assert result.message == "no change: scene version 0 (5 obstacles)"
    table = SCENE.obstacles.world_T_box[0][:3, 3]
    same = ObstacleUpdate("move", "table", position=tuple(float(v) for v in table))
    result = planner.update([same])
    assert not result.changed and planner.version == 0 and planner.scene is SCENE
    assert result.message.startswith("no change (move 1 (table) leaves the obstacles as")


def test_a_box_enclosing_the_start_is_refused_unless_allowed():
    planner = _planner()
    enclosure = ObstacleUpdate("add", "enclosure", "box", (0.6, 0.6, 0.6), (0.0, 0.0, 0.3))
    with pytest.raises(StartCollisionError) as info:
        planner.update([enclosure])
    message = str(info.value)
    assert message.startswith("the start state would be in collision: link segment ")
    assert "inside obstacle 'enclosure' expanded by a_r (its capsule) = " in message
    assert message.endswith("(set allow_start_collision to apply it anyway)")
    assert planner.version == 0 and planner.scene is SCENE
    result = planner.update([enclosure], allow_start_collision=True)
    assert result.version == 1 and "enclosure" in planner.scene.obstacles.names
    assert "; the start state is in collision: link segment " in result.message
    assert result.start_collision.startswith("in collision")
    # Removing it (or touching other boxes) is never refused for the start.
    assert planner.update([ObstacleUpdate("remove", "enclosure")]).version == 2


def test_the_start_state_given_is_the_one_kept_free():
    planner = _planner()
    q_other = SCENE.start_configuration.copy()
    q_other[0] += 1.2
    tcp = SCENE.robot.tcp_pose(q_other)[:3, 3]
    box = ObstacleUpdate("add", "at_tcp", "box", (0.05, 0.05, 0.05), tuple(tcp.tolist()))
    with pytest.raises(StartCollisionError, match="inside obstacle 'at_tcp'"):
        planner.update([box], q_start=q_other)
    assert planner.version == 0
    assert planner.update([box]).version == 1  # free for the scene's start configuration
    with pytest.raises(SceneUpdateError, match="must be 7 finite joint positions"):
        planner.update([ObstacleUpdate("remove", "at_tcp")], q_start=np.full(7, np.nan))
    assert planner.version == 1


def test_answers_carry_the_scene_version():
    planner = _planner()
    request = PlanningRequest(_goal(), SCENE.start_configuration, timeout=20.0)
    first = planner.plan(request, np.random.default_rng(0))
    assert first.scene_version == 0
    planner.update([ObstacleUpdate("add", "crate", "box", (0.05,) * 3, (0.0, 0.6, 0.6))])
    rejected = planner.plan(
        PlanningRequest(np.full((4, 4), np.nan), SCENE.start_configuration),
        np.random.default_rng(0),
    )
    assert not rejected.success and rejected.scene_version == 1
    second = planner.plan(request, np.random.default_rng(0))
    assert second.scene_version == 1


def test_request_defaults_do_not_wait_for_an_update(monkeypatch):
    """An update holds no lock that ``set_request_defaults`` (the parameter service) or a
    request needs while it builds; the defaults set meanwhile apply to the new state."""
    from urplanner_core.planning import pipeline as pipeline_module

    cls = pipeline_module.PlanningPipeline
    planner = _planner()
    building, release = threading.Event(), threading.Event()
    original = cls.warm_up

    def held_warm_up(self):
        if self.scene is not SCENE:
            building.set()
            assert release.wait(60)
        return original(self)

    monkeypatch.setattr(cls, "warm_up", held_warm_up)
    box = ObstacleUpdate("add", "crate", "box", (0.05,) * 3, (0.0, 0.6, 0.6))
    updater = threading.Thread(target=planner.update, args=([box],), daemon=True)
    updater.start()
    try:
        assert building.wait(60)
        setter = threading.Thread(
            target=planner.set_request_defaults, kwargs={"timeout": 7.5}, daemon=True
        )
        setter.start()
        setter.join(10)
        assert not setter.is_alive(), "set_request_defaults waited for the update"
        assert planner.version == 0 and planner.pipeline.config.timeout == 7.5
    finally:
        release.set()
        updater.join(60)
    assert planner.version == 1 and planner.pipeline.config.timeout == 7.5
