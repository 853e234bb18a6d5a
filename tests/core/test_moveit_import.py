"""MoveIt import of grasp problems (pre-grasp back-off, grasp objects, the service's goal
check) and ``urplanner scene check``'s report of the target region the service accepts."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import yaml

from urplanner_core.cli import main
from urplanner_core.geometry.boxes import matrix_to_quat_xyzw
from urplanner_core.robot.model import load_robot
from urplanner_core.scene import SceneError, load_scene, scene_from_dict
from urplanner_core.scene.goals import GoalCheck, region_acceptance
from urplanner_core.scene.moveit import (
    PREGRASP_MAX,
    PREGRASP_STEP,
    import_moveit,
    import_moveit_scene,
    region_report,
)

REPO = Path(__file__).resolve().parents[2]
MBM = REPO.parent / "shared" / "data" / "motionbenchmaker"
needs_mbm = pytest.mark.skipif(
    not MBM.is_dir(), reason=f"MotionBenchMaker data not found at {MBM} (../shared missing)"
)

#: The joint goal of MotionBenchMaker's table_pick_panda/request0001.yaml (a side grasp).
Q_GOAL = [-1.451140183264752, -0.9510103288438848, 2.419034489081648, -1.139058262758865,
          -2.647403722074262, 2.824576369312635, 0.8869533207576928]  # fmt: skip
Q_START = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]

#: The grasp problems the lead trains on: (family, index, grasp object, a_o, pregrasp).
PROBLEMS = {
    "table_pick": ("table_pick_panda", 4, "Can1", 0.04, 0.19),
    "bookshelf_small": ("bookshelf_small_panda", 1, "Can3", 0.05, 0.27),
}


def _pinocchio_tcp(q: np.ndarray) -> np.ndarray:
    """Panda ``base_T_tcp`` by pinocchio from the URDF (fingers locked), not our own FK."""
    robot = load_robot("panda")
    full = pin.buildModelFromUrdf(str(robot.urdf_path))
    q_ref = pin.neutral(full)
    lock = []
    for j in range(1, full.njoints):
        if full.names[j] not in robot.joint_names:
            lock.append(j)
            q_ref[full.idx_qs[j]] = robot.locked_joints.get(full.names[j], 0.0)
    model = pin.buildReducedModel(full, lock, q_ref)
    data = model.createData()
    pin.framesForwardKinematics(model, data, np.asarray(q, dtype=float))
    base = data.oMf[model.getFrameId(robot.base_frame)]
    return (base.inverse() * data.oMf[model.getFrameId(robot.tcp_frame)]).homogeneous


GOAL_TCP = _pinocchio_tcp(np.array(Q_GOAL))


def _box(name: str, center: np.ndarray, size: list[float], rotation: np.ndarray) -> dict:
    return {
        "id": name,
        "primitives": [{"type": "box", "dimensions": list(size)}],
        "primitive_poses": [
            {
                "position": np.asarray(center, dtype=float).tolist(),
                "orientation": matrix_to_quat_xyzw(rotation).tolist(),
            }
        ],
    }


def _problem(tmp_path: Path, objects: list[dict]) -> tuple[Path, Path]:
    """A PlanningScene with ``objects`` and a request with the side-grasp goal."""
    scene = tmp_path / "scene.yaml"
    scene.write_text(yaml.safe_dump({"world": {"collision_objects": objects}}))
    request = tmp_path / "request.yaml"
    joints = [f"panda_joint{i}" for i in range(1, 8)]
    request.write_text(
        yaml.safe_dump(
            {
                "start_state": {"joint_state": {"name": joints, "position": Q_START}},
                "goal_constraints": [
                    {
                        "joint_constraints": [
                            {"joint_name": j, "position": q}
                            for j, q in zip(joints, Q_GOAL, strict=True)
                        ]
                    }
                ],
            }
        )
    )
    return scene, request


def _far_wall() -> dict:
    return _box("far_wall", np.array([-1.0, -1.0, 0.5]), [0.1, 0.1, 1.0], np.eye(3))


def _can_at_goal() -> dict:
    """A box in the TCP frame around the goal: the back-off along the tool axis leaves its
    expanded box at distance half_z + a_r + a_o = 0.1475 m."""
    return _box("can", GOAL_TCP[:3, 3], [0.06, 0.06, 0.065], GOAL_TCP[:3, :3])


# --- pregrasp back-off ------------------------------------------------------------------


@pytest.mark.parametrize("distance", [0.0, 0.05, 0.123, 0.2])
def test_pregrasp_moves_region_centre_along_tool_axis(tmp_path, distance):
    scene_path, request_path = _problem(tmp_path, [_far_wall()])
    scene = import_moveit_scene(scene_path, request_path, pregrasp=distance)
    region = scene.target_region
    expected = GOAL_TCP[:3, 3] - distance * GOAL_TCP[:3, 2]
    np.testing.assert_allclose(region.center, expected, atol=1e-9)
    np.testing.assert_allclose(region.rotation, GOAL_TCP[:3, :3], atol=1e-9)
    moved = GOAL_TCP[:3, 3] - region.center
    assert np.linalg.norm(moved) == pytest.approx(distance, abs=1e-9)
    # Along the region's own tool axis (its orientation's z column), i.e. backwards.
    np.testing.assert_allclose(moved, distance * region.rotation[:, 2], atol=1e-9)
    # A string distance is the same as the number.
    again = import_moveit_scene(scene_path, request_path, pregrasp=str(distance))
    assert again.content_hash == scene.content_hash


def test_auto_pregrasp_is_the_smallest_clearing_step(tmp_path):
    scene_path, request_path = _problem(tmp_path, [_far_wall(), _can_at_goal()])
    result = import_moveit(
        scene_path, request_path, region_size=(0, 0, 0), grasp_objects=["can"], pregrasp="auto"
    )
    # The goal point clears the expanded can only beyond 0.0325 + a_r + a_o = 0.1475 m.
    assert result.pregrasp == pytest.approx(0.15)
    assert result.pregrasp_auto
    assert result.grasp_objects == ("can",)
    np.testing.assert_allclose(
        result.scene.target_region.center, GOAL_TCP[:3, 3] - 0.15 * GOAL_TCP[:3, 2], atol=1e-9
    )
    assert region_acceptance(result.scene)[0] == 1.0
    assert result.region.fully_accepted
    # The grasp object is still an obstacle, and the goal itself lies inside it.
    assert "can" in result.scene.obstacles.names
    check = GoalCheck(result.scene)
    assert check.refusal(GOAL_TCP[:3, 3]).kind == "obstacle"
    assert result.grasp_distance[0] == pytest.approx(0.0)
    assert result.grasp_distance[1] == pytest.approx(0.15 - 0.0325, abs=1e-9)


def test_too_small_pregrasp_names_the_needed_distance(tmp_path):
    scene_path, request_path = _problem(tmp_path, [_far_wall(), _can_at_goal()])
    with pytest.raises(SceneError) as info:
        import_moveit_scene(scene_path, request_path, region_size=(0, 0, 0), pregrasp=0.145)
    message = str(info.value)
    assert str(scene_path) in message
    assert "100.0 % of 2000 sampled goals refused" in message
    assert "within the safety margin a_r + a_o" in message
    assert "'can'" in message
    assert "--pregrasp 0.150" in message
    # Just enough: accepted.
    import_moveit_scene(scene_path, request_path, region_size=(0, 0, 0), pregrasp=0.15)


def test_no_pregrasp_default_refuses_goal_inside_object(tmp_path):
    scene_path, request_path = _problem(tmp_path, [_far_wall(), _can_at_goal()])
    with pytest.raises(SceneError, match=r"inside an obstacle \('can' .*--pregrasp 0\.150"):
        import_moveit_scene(scene_path, request_path, region_size=(0, 0, 0))


def test_auto_pregrasp_fails_naming_the_obstacle_that_still_refuses(tmp_path):
    # A wall along the whole back-off line (0.05 .. 0.5 m behind the goal, in the TCP frame).
    behind = GOAL_TCP[:3, 3] - 0.275 * GOAL_TCP[:3, 2]
    wall = _box("back_wall", behind, [0.3, 0.3, 0.45], GOAL_TCP[:3, :3])
    scene_path, request_path = _problem(tmp_path, [_can_at_goal(), wall])
    with pytest.raises(SceneError) as info:
        import_moveit_scene(scene_path, request_path, grasp_objects=["can"], pregrasp="auto")
    message = str(info.value)
    assert f"no pregrasp up to {PREGRASP_MAX:.2f} m" in message
    assert "'back_wall'" in message
    assert "'can' (grasp object)" not in message.split("still")[-1]


def test_unknown_grasp_object_names_it_and_the_known_ids(tmp_path):
    scene_path, request_path = _problem(tmp_path, [_far_wall(), _can_at_goal()])
    with pytest.raises(SceneError) as info:
        import_moveit_scene(scene_path, request_path, grasp_objects=["can", "mug"])
    message = str(info.value)
    assert "unknown grasp object id 'mug'" in message
    assert "far_wall, can" in message
    assert str(scene_path) in message


@pytest.mark.parametrize("bad", [-0.01, "far", float("nan"), True])
def test_bad_pregrasp_values(tmp_path, bad):
    scene_path, request_path = _problem(tmp_path, [_far_wall()])
    with pytest.raises(SceneError, match="pregrasp"):
        import_moveit_scene(scene_path, request_path, pregrasp=bad)


def test_pregrasp_needs_a_request(tmp_path):
    scene_path, _ = _problem(tmp_path, [_far_wall()])
    with pytest.raises(SceneError, match="--request"):
        import_moveit_scene(scene_path, pregrasp="auto")
    with pytest.raises(SceneError, match="--request"):
        import_moveit_scene(scene_path, grasp_objects=["far_wall"])
    assert import_moveit_scene(scene_path).obstacles.count == 1


# --- CLI --------------------------------------------------------------------------------


def test_cli_import_refused_region_writes_nothing(tmp_path, capsys):
    scene_path, request_path = _problem(tmp_path, [_far_wall(), _can_at_goal()])
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    out = out_dir / "imported.yaml"
    argv = ["scene", "import-moveit", str(scene_path), "--request", str(request_path)]
    assert main([*argv, "--pregrasp", "0.05", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "would refuse part of the target region (pregrasp 0.050 m)" in err
    assert "--pregrasp 0." in err
    assert main([*argv, "--grasp-object", "mug", "--out", str(out)]) == 2
    assert "unknown grasp object id 'mug'" in capsys.readouterr().err
    assert list(out_dir.iterdir()) == []


def test_cli_import_grasp_object_defaults_to_auto(tmp_path, capsys):
    scene_path, request_path = _problem(tmp_path, [_far_wall(), _can_at_goal()])
    out = tmp_path / "imported.yaml"
    argv = ["scene", "import-moveit", str(scene_path), "--request", str(request_path)]
    assert main([*argv, "--grasp-object", "can", "--name", "grasp", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    direct = import_moveit(scene_path, request_path, grasp_objects=["can"], pregrasp="auto")
    assert direct.pregrasp > 0.15  # the 0.1 m square region needs more than the point
    assert f"pregrasp: {direct.pregrasp:.3f} m (auto" in text
    assert "target region: 100.0 % of 2000 sampled goals accepted by the planner service" in text
    written = load_scene(out)
    assert written.name == "grasp"
    assert written.content_hash == direct.scene.content_hash
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_cli_check_reports_target_region_acceptance(capsys):
    assert main(["scene", "check", "default", "scenario2_panda_simple"]) == 0
    out = capsys.readouterr().out
    # (the pose rule's line, tested in test_pose_refusal.py, left out here)
    lines = [line for line in out.splitlines() if not line.strip().startswith("goal poses:")]
    assert lines[0].startswith("ok default")
    assert lines[1].strip() == (
        "target region: 100.0 % of 2000 sampled goals accepted by the planner service"
    )
    accepted, refused = region_acceptance(load_scene("scenario2_panda_simple"), 2000, 0)
    assert 0.0 < accepted < 1.0 and refused["margin"] > 0.0
    assert lines[2].startswith("ok scenario2_panda_simple")
    expected = (
        f"target region: {100 * accepted:.1f} % of 2000 sampled goals accepted by the "
        f"planner service; refused: {100 * refused['margin']:.1f} % within the safety "
        "margin a_r + a_o of an obstacle ("
    )
    assert lines[3].strip().startswith(expected)
    assert "'crate'" in lines[3]


def _crowded_scene():
    """The default scene with boxes in its target region (obstacle and margin refusals)."""
    data = load_scene("default").to_dict()
    data["obstacles"] = [
        {"name": "post", "center": [0.55, 0.05, 0.22], "size": [0.04, 0.04, 0.3]},
        {"name": "block", "center": [0.62, -0.07, 0.2], "size": [0.08, 0.06, 0.1]},
        {"name": "far", "center": [-0.8, 0.0, 0.2], "size": [0.1, 0.1, 0.1]},
    ]
    return scene_from_dict(data)


def test_region_report_matches_goal_check():
    scene = _crowded_scene()
    report = region_report(scene, samples=500, seed=3)
    accepted, refused = region_acceptance(scene, 500, 3)
    assert report.accepted == accepted and dict(report.refused) == refused
    assert refused["obstacle"] > 0 and refused["margin"] > 0
    # Per-obstacle breakdown: the obstacle GoalCheck.refusal names for each refused sample.
    pos, _ = scene.target_region.sample(np.random.default_rng(3), 500)
    check = GoalCheck(scene)
    counts: dict[str, dict[str, int]] = {}
    for p in pos:
        why = check.refusal(p)
        if why is None or why.kind == "reach":
            continue
        name = why.message.split("'")[1]
        counts.setdefault(why.kind, {}).setdefault(name, 0)
        counts[why.kind][name] += 1
    expected = {
        kind: sorted(((n, c / 500) for n, c in per.items()), key=lambda t: (-t[1], t[0]))
        for kind, per in counts.items()
    }
    assert {k: list(v) for k, v in report.by_obstacle.items()} == expected
    for kind, per in report.by_obstacle.items():
        assert sum(share for _, share in per) == pytest.approx(refused[kind])
    line = report.line()
    listed = ", ".join(f"'{n}' {100 * v:.1f} %" for n, v in expected["obstacle"])
    assert f"{100 * refused['obstacle']:.1f} % inside an obstacle ({listed})" in line
    assert "'far'" not in line


# --- MotionBenchMaker grasp problems ----------------------------------------------------


@needs_mbm
@pytest.mark.parametrize("problem", sorted(PROBLEMS))
def test_motionbenchmaker_auto_pregrasp_region_fully_accepted(problem, tmp_path, capsys):
    family, index, grasp, safety, distance = PROBLEMS[problem]
    scene_path = MBM / family / f"scene{index:04d}.yaml"
    request_path = MBM / family / f"request{index:04d}.yaml"
    # Without a pregrasp the goal is in contact with its object: refused, naming it.
    with pytest.raises(SceneError, match=f"'{grasp}'"):
        import_moveit_scene(scene_path, request_path, safety_offset=safety)
    # The grasp object is the collision object nearest the goal TCP (the TCP is in it).
    plain = import_moveit(
        scene_path, request_path, safety_offset=safety, grasp_objects=[grasp], pregrasp="auto"
    )
    assert plain.grasp_distance[0] == pytest.approx(0.0)
    assert plain.pregrasp == pytest.approx(distance)
    assert plain.pregrasp <= PREGRASP_MAX
    assert plain.pregrasp / PREGRASP_STEP == pytest.approx(round(plain.pregrasp / PREGRASP_STEP))
    accepted, refused = region_acceptance(plain.scene, 2000, 0)
    assert accepted == 1.0 and not any(refused.values())
    assert region_acceptance(plain.scene, 5000, 7)[0] == 1.0
    assert grasp in plain.scene.obstacles.names
    # Smallest: one step less is refused, and the error names the distance found.
    with pytest.raises(SceneError, match=f"--pregrasp {distance:.3f}"):
        import_moveit_scene(
            scene_path, request_path, safety_offset=safety, pregrasp=distance - PREGRASP_STEP
        )
    # The CLI line the lead trains with.
    out = tmp_path / f"{problem}.yaml"
    argv = ["scene", "import-moveit", str(scene_path), "--request", str(request_path)]
    argv += ["--grasp-object", grasp, "--safety-offset", str(safety), "--out", str(out)]
    assert main(argv) == 0
    assert f"pregrasp: {distance:.3f} m" in capsys.readouterr().out
    assert load_scene(out).content_hash == plain.scene.content_hash


@needs_mbm
def test_motionbenchmaker_table_pick_needs_smaller_safety_offset():
    # The side grasp's TCP is 0.104 m above the table top: within a_r + a_o = 0.115 m.
    scene_path = MBM / "table_pick_panda" / "scene0004.yaml"
    request_path = MBM / "table_pick_panda" / "request0004.yaml"
    with pytest.raises(SceneError) as info:
        import_moveit_scene(scene_path, request_path, grasp_objects=["Can1"], pregrasp="auto")
    message = str(info.value)
    assert "no pregrasp up to 0.30 m" in message
    assert "'table_top'" in message.split("still")[-1]
    assert "--safety-offset 0.0" in message
