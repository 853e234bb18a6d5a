"""Held objects (MoveIt's attached collision objects): the enclosing capsules, attach and
detach, the parameterized space and the exact check with a held box, and live updates."""

from __future__ import annotations

import numpy as np
import pytest

from urplanner_core.env.space import in_collision, path_is_free
from urplanner_core.geometry.boxes import Boxes
from urplanner_core.library.live import LivePlanner
from urplanner_core.library.updates import ObstacleUpdate, SceneUpdateError, apply_updates
from urplanner_core.planning.pipeline import PipelineConfig, PlanningRequest
from urplanner_core.robot.model import AttachedObject
from urplanner_core.scene.attached import attach, detach, enclosing_segments, world_pose
from urplanner_core.scene.scene import SceneError, load_scene, scene_with_obstacles
from urplanner_core.verify import new_exact_clearance

BOOKSHELF = "models/scenes/bookshelf_small_0001.yaml"


def _point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    t = np.clip(((p - a) @ ab) / max(float(ab @ ab), 1e-12), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=1)


@pytest.mark.parametrize("half", [(0.03, 0.03, 0.07), (0.1, 0.075, 0.015), (0.2, 0.01, 0.01)])
def test_the_capsules_contain_the_box(half: tuple[float, float, float]) -> None:
    rng = np.random.default_rng(3)
    rot, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    rot *= np.sign(np.linalg.det(rot))
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = rot, [0.01, -0.02, 0.1]
    obj = AttachedObject("thing", "tcp", pose, np.array(half))
    segments = enclosing_segments(obj)
    assert all(s.attached == "thing" and s.from_frame == "tcp" for s in segments)
    # Corners and random points of the box, in the frame.
    corners = np.array(np.meshgrid(*[[-1, 1]] * 3)).reshape(3, -1).T * half
    inside = rng.uniform(-1, 1, size=(2000, 3)) * half
    points = np.vstack([corners, inside]) @ rot.T + pose[:3, 3]
    best = np.full(len(points), np.inf)
    for s in segments:
        d = _point_segment_distance(points, np.array(s.from_xyz), np.array(s.to_xyz))
        best = np.minimum(best, d - s.radius)
    assert best.max() <= 1e-9
    # Tight: the box's corners lie on the capsules' surfaces.
    np.testing.assert_allclose(best[: len(corners)], 0.0, atol=1e-9)


def test_attach_then_detach_puts_the_box_back() -> None:
    scene = load_scene(BOOKSHELF)
    q = scene.start_configuration
    held = attach(scene, "Can3", q)
    assert "Can3" not in held.obstacles.names
    assert held.robot.n_segments == scene.robot.n_segments + 1
    assert [o.name for o in held.robot.attached] == ["Can3"]
    # The held box moves with the hand: at another configuration it is elsewhere.
    q2 = q.copy()
    q2[0] += 0.3
    moved = world_pose(held, held.robot.attached[0], q2)
    g = scene.obstacles.names.index("Can3")
    assert np.linalg.norm(moved[:3, 3] - scene.obstacles.world_T_box[g][:3, 3]) > 0.05
    back = detach(held, "Can3", q)
    k = back.obstacles.names.index("Can3")
    np.testing.assert_allclose(back.obstacles.world_T_box[k], scene.obstacles.world_T_box[g],
                               atol=1e-12)
    assert back.robot.n_segments == scene.robot.n_segments and not back.robot.attached
    with pytest.raises(SceneError, match="holds no 'Can3'"):
        detach(back, "Can3", q)
    with pytest.raises(SceneError, match="no obstacle 'Nope'"):
        attach(scene, "Nope", q)


def _rod_scene() -> tuple:
    """The bookshelf scene emptied but for a low block under the hand, a rod 0.3 m long
    held along the tool axis, and a joint path that moves the hand across above the block:
    the hand clears it, the rod sweeps through it."""
    base = load_scene(BOOKSHELF)
    scene = scene_with_obstacles(base, Boxes.empty())
    robot = scene.robot
    q0 = scene.start_configuration.copy()
    q1 = q0.copy()
    q1[0] += 1.2
    path = np.linspace(q0, q1, 41)
    tcp = robot.tcp_pose(path)
    mid = tcp[20]
    axis = mid[:3, 2]  # the tool's approach axis
    # A block 0.2 m beyond the TCP along the tool axis, under the middle of the path.
    centre = mid[:3, 3] + 0.2 * axis
    block = Boxes.from_center_size(
        ["block"], (scene.world_T_base[:3, :3] @ centre + scene.world_T_base[:3, 3])[None],
        np.array([[0.08, 0.08, 0.08]]),
    )
    free = scene_with_obstacles(scene, block)
    rod = np.eye(4)
    rod[:3, 3] = [0.0, 0.0, 0.15]
    rod_world = free.world_T_base @ robot.tcp_pose(q0) @ rod
    added = apply_updates(free, [
        ObstacleUpdate("add", "rod", "box", (0.02, 0.02, 0.3), tuple(rod_world[:3, 3]),
                       _quat(rod_world)),
    ])  # fmt: skip
    holding = apply_updates(added, [ObstacleUpdate("attach", "rod")], q=q0)
    return free, holding, path


def _quat(pose: np.ndarray) -> tuple[float, float, float, float]:
    from urplanner_core.geometry.boxes import matrix_to_quat_xyzw

    return tuple(float(v) for v in matrix_to_quat_xyzw(pose[:3, :3]))


def test_a_held_rod_that_sweeps_through_an_obstacle_is_refused() -> None:
    free, holding, path = _rod_scene()
    assert [o.name for o in holding.robot.attached] == ["rod"]
    assert holding.obstacles.names == ("block",)
    # Without the rod the path is clear, in the parameterized space and exactly.
    assert path_is_free(free, path)
    assert new_exact_clearance(free).check_path(path).min_distance > 0.05
    # Holding it, both checks refuse it: the rod is a part of the robot.
    assert not path_is_free(holding, path)
    exact = new_exact_clearance(holding)
    result = exact.check_path(path)
    assert result.first_collision is not None
    assert result.link == "attached:rod" and result.obstacle == "block"
    # At the start the rod is clear of the block.
    assert not in_collision(holding, path[:1])[0]


def test_apply_updates_refuses_bad_attach_and_detach() -> None:
    scene = load_scene(BOOKSHELF)
    q = scene.start_configuration
    with pytest.raises(SceneUpdateError, match="needs the robot's configuration"):
        apply_updates(scene, [ObstacleUpdate("attach", "Can3")])
    with pytest.raises(SceneUpdateError, match="no obstacle of that name"):
        apply_updates(scene, [ObstacleUpdate("attach", "Nope")], q=q)
    with pytest.raises(SceneUpdateError, match="holds no such object"):
        apply_updates(scene, [ObstacleUpdate("detach", "Can3")], q=q)
    with pytest.raises(SceneUpdateError, match="finite joint positions"):
        apply_updates(scene, [ObstacleUpdate("attach", "Can3")], q=q[:3])
    held = apply_updates(scene, [ObstacleUpdate("attach", "Can3")], q=q)
    with pytest.raises(SceneUpdateError, match="holds an object of that name"):
        apply_updates(held, [ObstacleUpdate("add", "Can3", "box", (0.1, 0.1, 0.1))], q=q)
    # Attach and detach in one batch: back where it was.
    both = apply_updates(
        scene, [ObstacleUpdate("attach", "Can3"), ObstacleUpdate("detach", "Can3")], q=q
    )
    assert not both.robot.attached and "Can3" in both.obstacles.names


def test_a_live_attach_keeps_the_learned_policy_and_checks_the_held_box() -> None:
    scene = load_scene(BOOKSHELF)
    live = LivePlanner(scene, "models/policies", PipelineConfig(fallback=False))
    policy = live.pipeline.default_policy
    assert policy == scene.name
    q = scene.start_configuration
    result = live.update([ObstacleUpdate("attach", "Can1")], q_start=q)
    assert result.version == 1 and "attach 1 (Can1)" in result.message
    assert live.pipeline.default_policy == policy  # adopted: the workcell is the same
    assert [o.name for o in live.scene.robot.attached] == ["Can1"]
    back = live.update([ObstacleUpdate("detach", "Can1")], q_start=q)
    assert back.version == 2 and not live.scene.robot.attached
    assert live.pipeline.default_policy == policy
    # An obstacle update is not an attach: the policy of the old workcell no longer applies.
    live.update([ObstacleUpdate("remove", "Can2")], q_start=q)
    assert live.pipeline.default_policy is None
    rng = np.random.default_rng(0)
    goal = scene.goal_in_base(*scene.target_region.sample(rng, 1))[0]
    answer = live.plan(PlanningRequest(goal, q))
    assert answer.scene_version == 3
