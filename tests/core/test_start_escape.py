"""A start within the safety margin: the scene loads, and planning escapes the margin first.

The fitted Panda at a_o = 2 cm beside a wall: its start keeps 2 cm and more from the wall's
mesh distance but lies within r_k + a_o of it. Before, such a cell was refused as "start in
collision"; now it loads, the service's answer begins with a short joint line out of the
margin (checked exactly) and the trainer starts where that line ends.
"""

from __future__ import annotations

import numpy as np
import pytest

from urplanner_core.env.reach_env import ReachEnv
from urplanner_core.env.space import in_collision
from urplanner_core.geometry.boxes import Boxes
from urplanner_core.planning import errors
from urplanner_core.planning.cartesian import CartesianRequest
from urplanner_core.planning.pipeline import PipelineConfig, PlanningPipeline, PlanningRequest
from urplanner_core.scene.escape import escape_path, margin_overlap, planning_start
from urplanner_core.scene.scene import (
    Scene,
    SceneError,
    check_scene_semantics,
    load_scene,
    scene_with_obstacles,
    start_collision,
)
from urplanner_core.verify import check_path, new_exact_clearance

A_O = 0.02


@pytest.fixture(scope="module")
def fitted() -> Scene:
    return load_scene("default").with_robot("panda_fitted").with_safety_offset(A_O)


def _wall(scene: Scene, gap: float) -> Scene:
    """``scene`` with only a wall ``gap`` m beside the start's TCP (world -y)."""
    q = scene.start_configuration
    tcp = scene.world_T_base @ scene.robot.tcp_pose(q)
    centre = tcp[:3, 3] + np.array([0.0, -gap, 0.0])
    wall = Boxes.from_center_size(["wall"], centre[None], np.array([[0.4, 0.02, 0.4]]))
    return scene_with_obstacles(scene, wall, name="wall")


def _clearance(scene: Scene) -> float:
    q = scene.start_configuration
    return float(new_exact_clearance(scene).distances(q[None]).min())


def _near_wall(fitted: Scene, low: float, high: float) -> Scene:
    """The wall at the first gap (5 mm steps) whose start clearance is in [low, high)."""
    for gap in np.arange(0.10, 0.20, 0.005):
        scene = _wall(fitted, float(gap))
        if low <= _clearance(scene) < high:
            return scene
    raise AssertionError(f"no wall gap gives a start clearance in [{low}, {high})")


def test_a_start_2_cm_from_the_meshes_loads_and_is_planned_from(fitted: Scene):
    scene = _near_wall(fitted, 0.020, 0.025)
    q = scene.start_configuration
    assert start_collision(scene, q) is not None  # within r_k + a_o: the old rule refused it
    check_scene_semantics(scene)  # ... now it loads
    start = planning_start(scene)
    assert not margin_overlap(scene, start[None])[0]
    assert 0 < np.abs(start - q).max() <= 0.5
    assert planning_start(scene) is start  # computed once

    pipeline = PlanningPipeline(scene, None, PipelineConfig(fallback=True))
    goal = scene.robot.tcp_pose(q + np.array([0.3, 0.0, 0.0, 0.2, 0.0, 0.0, 0.0]))
    response = pipeline.plan(PlanningRequest(goal, q), np.random.default_rng(0))
    assert response.success, response.message
    assert response.attempts[0].startswith("escape: the start is within the safety margin")
    positions = response.trajectory.positions
    np.testing.assert_allclose(positions[0], q, atol=1e-9)  # it starts where the robot is
    assert check_path(scene, positions, 0.005).min_distance > 0.0
    assert response.min_clearance > 0.0


def test_a_start_whose_capsules_reach_into_the_wall_escapes_by_the_exact_check(fitted: Scene):
    scene = _near_wall(fitted, 0.004, 0.012)  # the hand's capsule overlaps the wall itself
    q = scene.start_configuration
    assert escape_path(scene, q) is None  # no line by the capsule rule
    start = planning_start(scene)  # the exact rule
    assert not in_collision(scene, start[None])[0]
    pipeline = PlanningPipeline(scene, None, PipelineConfig(fallback=True))
    goal = scene.robot.tcp_pose(q + np.array([0.3, 0.0, 0.0, 0.2, 0.0, 0.0, 0.0]))
    response = pipeline.plan(PlanningRequest(goal, q), np.random.default_rng(0))
    assert response.success, response.message
    assert check_path(scene, response.trajectory.positions, 0.005).min_distance > 0.0


def test_a_start_in_contact_is_refused_with_its_distance(fitted: Scene):
    scene = _near_wall(fitted, -0.02, -0.001)
    q = scene.start_configuration
    pipeline = PlanningPipeline(scene, None, PipelineConfig(fallback=True))
    response = pipeline.plan(PlanningRequest(scene.robot.tcp_pose(q), q))
    assert response.error_code == errors.START_STATE_IN_COLLISION
    assert "in contact" in response.message and "exact distance" in response.message
    with pytest.raises(SceneError, match="in contact"):
        planning_start(scene)


def test_a_start_with_a_link_axis_inside_an_obstacle_does_not_load(fitted: Scene):
    scene = _wall(fitted, 0.0)  # the wall through the hand
    with pytest.raises(SceneError, match="axis runs .* inside obstacle 'wall' itself"):
        check_scene_semantics(scene)


def test_the_trainer_starts_where_the_escape_ends(fitted: Scene):
    scene = _near_wall(fitted, 0.020, 0.025)
    env = ReachEnv(scene)
    np.testing.assert_array_equal(env.q, planning_start(scene))
    env.reset(scene.robot.tcp_pose(scene.start_configuration))
    np.testing.assert_array_equal(env.q, planning_start(scene))
    assert not in_collision(scene, env.q[None])[0]


def test_the_escape_is_deterministic(fitted: Scene):
    scene = _near_wall(fitted, 0.020, 0.025)
    q = scene.start_configuration
    np.testing.assert_array_equal(escape_path(scene, q), escape_path(scene, q))


def test_a_straight_tool_line_gets_no_escape(fitted: Scene):
    scene = _near_wall(fitted, 0.020, 0.025)
    q = scene.start_configuration
    pipeline = PlanningPipeline(scene, None, PipelineConfig(fallback=True))
    target = scene.robot.tcp_pose(q).copy()
    target[2, 3] += 0.05
    response = pipeline.plan_cartesian(CartesianRequest(q_start=q, waypoints=[target]))
    assert response.error_code == errors.START_STATE_IN_COLLISION
    assert "safety margin" in response.message


def test_scene_check_reports_the_escape(fitted: Scene, tmp_path, capsys):
    import yaml

    from urplanner_core.cli import main

    scene = _near_wall(fitted, 0.020, 0.025)
    path = tmp_path / "wall.yaml"
    path.write_text(yaml.safe_dump(scene.to_dict()))
    assert main(["scene", "check", str(path)]) == 0
    assert "start within the safety margin a_r + a_o" in capsys.readouterr().out
    contact = _near_wall(fitted, -0.02, -0.001)
    path.write_text(yaml.safe_dump(contact.to_dict()))
    assert main(["scene", "check", str(path)]) != 0
    assert "in contact" in capsys.readouterr().err


def test_a_live_update_into_the_margin_only_is_applied_and_planned_from():
    from urplanner_core.library.live import LivePlanner, StartCollisionError
    from urplanner_core.library.updates import ObstacleUpdate
    from urplanner_core.scene.scene import capsule_boxes

    scene = scene_with_obstacles(load_scene("default"), Boxes.empty(), name="open")
    q = scene.start_configuration
    tcp = scene.world_T_base @ scene.robot.tcp_pose(q)

    def centre(gap: float) -> np.ndarray:
        return tcp[:3, 3] + np.array([0.0, -gap, 0.0])

    def wall(gap: float) -> ObstacleUpdate:
        return ObstacleUpdate("add", "wall", dimensions=(0.4, 0.02, 0.4),
                              position=tuple(centre(gap).tolist()))

    def kind(gap: float) -> str:
        walled = _wall(scene, gap)
        if start_collision(walled, q, capsule_boxes(walled), 0.0):
            return "capsules"
        return "margin" if start_collision(walled, q) else "free"

    gaps = np.arange(0.05, 0.30, 0.005)
    into = next(g for g in gaps if kind(g) == "capsules")
    margin = next(g for g in gaps if kind(g) == "margin")
    planner = LivePlanner(scene, None, PipelineConfig(fallback=True))
    # Into the capsules: refused, nothing changed.
    with pytest.raises(StartCollisionError, match=r"expanded by a_r \(its capsule\)"):
        planner.update([wall(into)])
    # Within a_r + a_o of the arm but clear of its capsules: applied, and planned from.
    result = planner.update([wall(margin)])
    assert result.version == 1 and not result.start_collision
    goal = scene.robot.tcp_pose(q + np.array([0.3, 0.0, 0.0, 0.2, 0.0, 0.0, 0.0]))
    response = planner.plan(PlanningRequest(goal, q))
    assert response.success, response.message
    assert response.attempts[0].startswith("escape: ")
    np.testing.assert_allclose(response.trajectory.positions[0], q, atol=1e-9)
