"""Shipped scenes (validity, feasibility, non-triviality), scene validation, MoveIt import.

Every YAML in ``models/scenes`` must have a start configuration within the limits and clear
of the expanded boxes (and of the real boxes, by the exact pinocchio + coal check), a
collision-free IK solution for each of the 25 sub-area-centre goals, and, for at least half
of those goals, a straight joint-space line from the start that collides — otherwise the
scene tests nothing a planner has to do.
"""

from __future__ import annotations

import dataclasses
import importlib.util
from collections.abc import Callable
from functools import cache
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import yaml

from urplanner_core.cli import main
from urplanner_core.env.space import in_collision, path_is_free
from urplanner_core.geometry.boxes import Boxes, quat_xyzw_to_matrix
from urplanner_core.planning.ik import IKConfig, solve_ik
from urplanner_core.robot.model import load_robot, robot_from_urdf
from urplanner_core.scene import (
    Scene,
    SceneError,
    import_moveit_scene,
    load_scene,
    planning_scene_boxes,
    scene_from_dict,
    scene_with_obstacles,
)
from urplanner_core.verify import check_path

REPO = Path(__file__).resolve().parents[2]
SCENES_DIR = REPO / "models" / "scenes"
SCENE_FILES = sorted(SCENES_DIR.glob("*.yaml"))
MBM = REPO.parent / "shared" / "data" / "motionbenchmaker"
MBM_FAMILIES = ("table_pick_panda", "bookshelf_small_panda")
#: Fewer seeds and iterations than the default IKConfig: enough for these goals, 2x faster.
IK = IKConfig(seeds=16, max_iters=150)
SCALING = {"scaling_4": 4, "scaling_8": 8, "scaling_16": 16, "scaling_64": 64}

needs_mbm = pytest.mark.skipif(
    not MBM.is_dir(), reason=f"MotionBenchMaker data not found at {MBM} (../shared missing)"
)


def _goal_solutions(scene: Scene) -> list[np.ndarray | None]:
    """Best collision-free IK solution per sub-area-centre goal (``None`` if none)."""
    rng = np.random.default_rng(0)
    rotation = scene.target_region.rotation
    out = []
    for centre in scene.target_region.sub_area_centres(5):
        result = solve_ik(
            scene.robot,
            scene.goal_in_base(centre, rotation),
            rng,
            scene.start_configuration,
            config=IK,
            in_collision=lambda q: in_collision(scene, q),
        )
        out.append(result.best_free)
    return out


@cache
def _scene_and_goals(stem: str) -> tuple[Scene, list[np.ndarray | None]]:
    scene = load_scene(SCENES_DIR / f"{stem}.yaml")
    return scene, _goal_solutions(scene)


SCENE_IDS = [p.stem for p in SCENE_FILES]
#: Scenes imported from MotionBenchMaker problems (`scene import-moveit`), with the safety
#: offset each was imported at; the others are designed after the paper's conventions.
IMPORTED = {"bookshelf_small_0001": 0.05, "table_pick_0004": 0.04}
DESIGNED_IDS = [s for s in SCENE_IDS if s not in IMPORTED]


# --- shipped scenes -------------------------------------------------------------------


def test_shipped_scene_set():
    expected = {
        "default",
        "scenario1_kuka",
        "scenario2_panda_simple",
        "scenario3_panda_complex",
        *SCALING,
    }
    assert expected <= set(SCENE_IDS)


@pytest.mark.parametrize("stem", SCENE_IDS)
def test_start_valid_and_free(stem):
    scene, _ = _scene_and_goals(stem)
    q0 = scene.start_configuration
    assert q0.shape == (scene.robot.dof,)
    assert scene.robot.within_limits(q0)
    assert not in_collision(scene, q0[None])[0]
    exact = check_path(scene, q0[None])
    assert exact.first_collision is None
    assert exact.min_distance > 0.0


@pytest.mark.parametrize("stem", SCENE_IDS)
def test_scene_conventions(stem):
    scene, _ = _scene_and_goals(stem)
    assert scene.safety_offset == pytest.approx(IMPORTED.get(stem, 0.05))
    if stem in IMPORTED:
        header = (SCENES_DIR / f"{stem}.yaml").read_text().split("\nname:")[0]
        assert "urplanner scene import-moveit" in header and "MotionBenchMaker" in header
    assert scene.name == stem
    assert len(scene.target_region.sub_area_centres(5)) == 25
    if stem != "default":
        assert (SCENES_DIR / f"{stem}.yaml").read_text().startswith("#"), "header comment"


@pytest.mark.parametrize("stem", SCENE_IDS)
def test_every_goal_has_collision_free_ik(stem):
    scene, solutions = _scene_and_goals(stem)
    centres = scene.target_region.sub_area_centres(5)
    missing = [c.round(3).tolist() for c, q in zip(centres, solutions, strict=True) if q is None]
    assert not missing, f"goals without collision-free IK: {missing}"
    for q in solutions:
        assert scene.robot.within_limits(q)
        assert not in_collision(scene, q[None])[0]


@pytest.mark.parametrize("stem", [s for s in DESIGNED_IDS if s != "shelf_cell"])
def test_straight_lines_mostly_collide(stem):
    """The designed scenes put obstacles in the way (imported problems are what they are;
    shelf_cell tests the training recipe on a new cell: its cabinet is open toward the
    start, so straight joint lines into it are mostly free)."""
    scene, solutions = _scene_and_goals(stem)
    q0 = scene.start_configuration
    lines = [np.stack([q0, q]) for q in solutions if q is not None]
    colliding = sum(not path_is_free(scene, line) for line in lines)
    assert colliding >= len(solutions) / 2, f"only {colliding}/{len(solutions)} collide"


def _load_tool(name: str):
    spec = importlib.util.spec_from_file_location(name, REPO / "tools" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_scaling_scenes_match_default_and_generator():
    default = load_scene("default")
    tool = _load_tool("make_scaling_scenes")
    raw_default = yaml.safe_load((SCENES_DIR / "default.yaml").read_text())
    previous: list[str] = []
    for stem, count in SCALING.items():
        scene = load_scene(stem)
        assert scene.obstacles.count == count
        assert scene.robot.name == default.robot.name
        np.testing.assert_array_equal(scene.start_configuration, default.start_configuration)
        np.testing.assert_array_equal(scene.world_T_base, default.world_T_base)
        for field in ("center", "size", "orientation", "orientation_range"):
            np.testing.assert_array_equal(
                getattr(scene.target_region, field), getattr(default.target_region, field)
            )
        generated = scene_from_dict(tool.scaling_scene(raw_default, count))
        assert generated.content_hash == scene.content_hash, f"{stem}.yaml is stale"
        names = list(scene.obstacles.names)
        if count > default.obstacles.count:
            assert names[: len(previous)] == previous, "larger variants only add boxes"
            previous = names


# --- validation -----------------------------------------------------------------------


def _default_dict() -> dict:
    return yaml.safe_load((SCENES_DIR / "default.yaml").read_text())


def _set(path: tuple, value: object) -> Callable[[dict], None]:
    def apply(data: dict) -> None:
        node = data
        for part in path[:-1]:
            node = node[part]
        node[path[-1]] = value

    return apply


def _delete(path: tuple) -> Callable[[dict], None]:
    def apply(data: dict) -> None:
        node = data
        for part in path[:-1]:
            node = node[part]
        del node[path[-1]]

    return apply


BROKEN = {
    "missing tolerances": (_delete(("tolerances",)), "tolerances"),
    "missing obstacle size": (_delete(("obstacles", 0, "size")), "obstacles[0].size"),
    "missing region center": (_delete(("target_region", "center")), "target_region.center"),
    "missing base position": (_delete(("base_pose", "position")), "base_pose.position"),
    "size as string": (_set(("obstacles", 1, "size"), "0.04 0.7 0.2"), "obstacles[1].size"),
    "center with 2 numbers": (_set(("obstacles", 2, "center"), [0.3, 0.0]), "obstacles[2].center"),
    "center entry a string": (
        _set(("obstacles", 2, "center"), [0.3, "a", 0.1]),
        "obstacles[2].center[1]",
    ),
    "negative size": (_set(("obstacles", 0, "size"), [1.3, -1.4, 0.05]), "obstacles[0].size"),
    "zero size": (_set(("obstacles", 4, "size"), [0.54, 0.0, 0.35]), "obstacles[4].size"),
    "obstacles not a list": (_set(("obstacles",), {"table": 1}), "obstacles"),
    "duplicate obstacle name": (_set(("obstacles", 1, "name"), "table"), "obstacles[1].name"),
    "base quaternion not unit": (
        _set(("base_pose", "orientation"), [0.0, 0.0, 0.0, 2.0]),
        "base_pose.orientation",
    ),
    "obstacle quaternion not unit": (
        _set(("obstacles", 3, "orientation"), [0.1, 0.2, 0.3, 0.4]),
        "obstacles[3].orientation",
    ),
    "region quaternion not unit": (
        _set(("target_region", "orientation"), [1.0, 1.0, 0.0, 0.0]),
        "target_region.orientation",
    ),
    "region quaternion wxyz length 3": (
        _set(("target_region", "orientation"), [1.0, 0.0, 0.0]),
        "target_region.orientation",
    ),
    "negative region size": (
        _set(("target_region", "size"), [0.2, -0.2, 0.0]),
        "target_region.size",
    ),
    "negative orientation range": (
        _set(("target_region", "orientation_range"), [0.0, -0.1, 0.0]),
        "target_region.orientation_range",
    ),
    "start outside limits": (
        _set(("start_configuration",), [-0.349, 0.525, -0.821, 0.5, 0.378, 1.686, -0.358]),
        "start_configuration",
    ),
    "start wrong length": (_set(("start_configuration",), [0.0] * 6), "start_configuration"),
    "unknown robot": (_set(("robot",), "no_such_robot"), "robot"),
    "negative safety offset": (_set(("safety_offset",), -0.05), "safety_offset"),
    "bool as number": (_set(("tolerances", "position"), True), "tolerances.position"),
    "zero orientation tolerance": (
        _set(("tolerances", "orientation"), 0.0),
        "tolerances.orientation",
    ),
    "max_steps not an int": (_set(("max_steps",), 2.5), "max_steps"),
    "negative max_joint_step": (_set(("max_joint_step",), -0.05), "max_joint_step"),
    "empty frame_id": (_set(("frame_id",), ""), "frame_id"),
}


def _expect_scene_error(path: Path, *fragments: str) -> None:
    result = sentinel = object()
    with pytest.raises(SceneError) as info:
        result = load_scene(path)
    assert result is sentinel, "nothing may be returned"
    message = str(info.value)
    assert str(path) in message
    for fragment in fragments:
        assert fragment in message, f"{fragment!r} not in {message!r}"


@pytest.mark.parametrize("case", list(BROKEN))
def test_broken_scene_names_file_and_key(case, tmp_path):
    mutate, key = BROKEN[case]
    data = _default_dict()
    mutate(data)
    path = tmp_path / "broken.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    _expect_scene_error(path, f"key '{key}'")


def test_start_outside_limits_names_the_joint(tmp_path):
    data = _default_dict()
    data["start_configuration"][3] = 0.5
    path = tmp_path / "limits.yaml"
    path.write_text(yaml.safe_dump(data))
    _expect_scene_error(path, "'start_configuration'", "panda_joint4=0.5000")


def test_invalid_yaml_names_file_and_line(tmp_path):
    text = (SCENES_DIR / "default.yaml").read_text().splitlines()
    index = next(i for i, line in enumerate(text) if line.startswith("tolerances:"))
    text[index] = "tolerances: {position: 0.02, orientation: 0.1"
    path = tmp_path / "invalid.yaml"
    path.write_text("\n".join(text) + "\n")
    _expect_scene_error(path, "invalid YAML")


def test_missing_file_and_non_mapping(tmp_path):
    _expect_scene_error(tmp_path / "absent.yaml", "cannot read scene")
    path = tmp_path / "list.yaml"
    path.write_text("- 1\n- 2\n")
    _expect_scene_error(path, "mapping")


def test_valid_variant_loads(tmp_path):
    """The broken cases fail for their key alone: the untouched default loads from tmp_path."""
    path = tmp_path / "fine.yaml"
    path.write_text(yaml.safe_dump(_default_dict(), sort_keys=False))
    scene = load_scene(path)
    assert scene.content_hash == load_scene("default").content_hash
    assert scene.max_steps == 200
    assert scene.max_joint_step == pytest.approx(0.05)
    np.testing.assert_array_equal(scene.target_region.orientation_range, [0.0, 0.0, 0.7854])


# --- copies of a scene ----------------------------------------------------------------


def test_a_robot_without_a_file_survives_every_copy():
    """A robot built from URDF text (planner_server's robot_description) has no file; the
    scene names where it came from, its copies keep it, and the exact check reads the text."""
    scene = load_scene("default")
    robot = dataclasses.replace(scene.robot, urdf_path=None)  # the same robot, from its text
    assert robot.urdf_xml and robot.urdf_path is None
    copy = scene.with_robot("robot_description", robot)
    assert copy.robot is robot and copy.robot_ref == "robot_description"
    assert copy.to_dict()["robot"] == "robot_description"
    assert copy.content_hash == scene.content_hash
    for derived in (copy.with_safety_offset(0.07), scene_with_obstacles(copy, Boxes.empty())):
        assert derived.robot is robot and derived.robot_ref == "robot_description"
    assert copy.with_safety_offset(0.07).safety_offset == 0.07
    q_path = np.linspace(scene.start_configuration, scene.start_configuration + 0.4, 5)
    assert check_path(copy, q_path).min_distance == check_path(scene, q_path).min_distance


def test_a_robot_description_alone_gets_an_exact_check():
    """URDF text with no spec (planner_server's robot_description): the joints it does not
    actuate (the Panda's prismatic fingers) are locked, so the exact check can be built."""
    scene = load_scene("default")
    robot = robot_from_urdf(scene.robot.urdf_xml, package_dirs=scene.robot.package_dirs)
    assert dict(robot.locked_joints) == {"panda_finger_joint1": 0.0, "panda_finger_joint2": 0.0}
    assert robot.urdf_path is None and robot.collision == "meshes"
    q_path = np.stack([scene.start_configuration] * 2)
    assert check_path(scene.with_robot("robot_description", robot), q_path).min_distance > 0


def test_with_robot_by_name_loads_it_and_checks_the_start_configuration():
    scene = load_scene("default")
    again = scene.with_robot(scene.robot_ref)
    assert again.robot is not scene.robot and again.content_hash == scene.content_hash
    planar = robot_from_urdf((REPO / "tests" / "data" / "planar_2link.urdf").read_text())
    with pytest.raises(SceneError, match="start_configuration"):
        scene.with_robot("planar", planar)


def test_a_replaced_field_survives_a_rebuild():
    """The fields are the whole scene: a dataclasses.replace copy rebuilds as it is."""
    scene = load_scene("default")
    moved = dataclasses.replace(scene.target_region, center=scene.target_region.center + 0.05)
    variant = dataclasses.replace(scene, target_region=moved).with_safety_offset(0.07)
    np.testing.assert_array_equal(variant.target_region.center, moved.center)
    assert variant.robot is scene.robot


# --- MoveIt import --------------------------------------------------------------------


def _mbm_scene_files() -> list[Path]:
    if not MBM.is_dir():
        return []
    return [p for fam in MBM_FAMILIES for p in sorted((MBM / fam).glob("scene*.yaml"))]


def _raw(path: Path) -> dict:
    loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
    return yaml.load(path.read_text(), Loader=loader)


@needs_mbm
def test_every_motionbenchmaker_scene_loads():
    files = _mbm_scene_files()
    assert len(files) == 200
    for path in files:
        objects = _raw(path)["world"]["collision_objects"]
        primitives = sum(len(obj["primitives"]) for obj in objects)
        assert len(planning_scene_boxes(path)) == primitives, path.name


def _same_rotation(quat_a: list[float], quat_b: list[float]) -> bool:
    return np.allclose(quat_xyzw_to_matrix(np.array(quat_a)), quat_xyzw_to_matrix(quat_b))


@needs_mbm
def test_box_and_cylinder_mapping():
    path = MBM / "table_pick_panda" / "scene0001.yaml"
    boxes = {b["name"]: b for b in planning_scene_boxes(path)}
    objects = _raw(path)["world"]["collision_objects"]
    kinds = set()
    for obj in objects:
        (prim,), (pose,) = obj["primitives"], obj["primitive_poses"]
        box = boxes[obj["id"]]
        np.testing.assert_allclose(box["center"], pose["position"], atol=1e-12)
        assert _same_rotation(box["orientation"], pose["orientation"])
        dims = prim["dimensions"]
        if prim["type"] == "box":
            np.testing.assert_allclose(box["size"], dims)
        else:
            assert prim["type"] == "cylinder"
            height, radius = dims
            np.testing.assert_allclose(box["size"], [2 * radius, 2 * radius, height])
        kinds.add(prim["type"])
    assert kinds == {"box", "cylinder"}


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
    pin.framesForwardKinematics(model, data, q)
    base = data.oMf[model.getFrameId(robot.base_frame)]
    return (base.inverse() * data.oMf[model.getFrameId(robot.tcp_frame)]).homogeneous


@needs_mbm
def test_request_goal_becomes_target_region():
    # A grasp goal touches its object (Can1): the region is backed off by the pre-grasp
    # distance along the TCP's tool axis (see tests/core/test_moveit_import.py).
    scene_path = MBM / "table_pick_panda" / "scene0004.yaml"
    request_path = MBM / "table_pick_panda" / "request0004.yaml"
    scene = import_moveit_scene(
        scene_path, request_path, safety_offset=0.04, grasp_objects=["Can1"], pregrasp=0.19
    )
    request = _raw(request_path)
    goal = {
        c["joint_name"]: c["position"] for c in request["goal_constraints"][0]["joint_constraints"]
    }
    q_goal = np.array([goal[f"panda_joint{i}"] for i in range(1, 8)])
    base_T_tcp = _pinocchio_tcp(q_goal)
    pregrasp = base_T_tcp[:3, 3] - 0.19 * base_T_tcp[:3, 2]
    np.testing.assert_allclose(scene.target_region.center, pregrasp, atol=1e-6)
    np.testing.assert_allclose(scene.target_region.rotation, base_T_tcp[:3, :3], atol=1e-6)
    start = request["start_state"]["joint_state"]["position"][:7]
    np.testing.assert_allclose(scene.start_configuration, start)
    assert scene.obstacles.count == len(planning_scene_boxes(scene_path))


def _object(**fields: object) -> dict:
    obj = {
        "id": "thing",
        "primitives": [{"type": "box", "dimensions": [0.1, 0.2, 0.3]}],
        "primitive_poses": [{"position": [0.5, 0.0, 0.2], "orientation": [0, 0, 0, 1]}],
    }
    obj.update(fields)
    return obj


PRIM = "world.collision_objects[0].primitives[0]"
BROKEN_MOVEIT = {
    "mesh object": (
        _object(meshes=[{"triangles": [], "vertices": []}], mesh_poses=[{}]),
        "world.collision_objects[0].meshes",
    ),
    "unknown primitive type": (
        _object(primitives=[{"type": "torus", "dimensions": [0.1, 0.2]}]),
        f"{PRIM}.type",
    ),
    "sphere unsupported": (_object(primitives=[{"type": 2, "dimensions": [0.1]}]), PRIM),
    "box with 2 dims": (_object(primitives=[{"type": "box", "dimensions": [0.1, 0.2]}]), PRIM),
    "cylinder with 3 dims": (
        _object(primitives=[{"type": "cylinder", "dimensions": [0.1, 0.2, 0.3]}]),
        PRIM,
    ),
    "negative dims": (
        _object(primitives=[{"type": "box", "dimensions": [0.1, -0.2, 0.3]}]),
        f"{PRIM}.dimensions",
    ),
    "poses count differs": (_object(primitive_poses=[]), "world.collision_objects[0]"),
    "pose quaternion not unit": (
        _object(primitive_poses=[{"position": [0, 0, 0], "orientation": [0, 0, 0, 3]}]),
        "world.collision_objects[0].primitive_poses[0].orientation",
    ),
}


@pytest.mark.parametrize("case", list(BROKEN_MOVEIT))
def test_malformed_planning_scene_names_key(case, tmp_path):
    obj, key = BROKEN_MOVEIT[case]
    path = tmp_path / "scene.yaml"
    path.write_text(yaml.safe_dump({"world": {"collision_objects": [obj]}}))
    result = sentinel = object()
    with pytest.raises(SceneError) as info:
        result = planning_scene_boxes(path)
    assert result is sentinel
    assert str(path) in str(info.value)
    assert f"key '{key}'" in str(info.value)


def test_planning_scene_without_world(tmp_path):
    path = tmp_path / "scene.yaml"
    path.write_text(yaml.safe_dump({"robot_state": {}}))
    with pytest.raises(SceneError, match=r"world\.collision_objects"):
        planning_scene_boxes(path)


def test_non_numeric_dims_name_key(tmp_path):
    path = tmp_path / "scene.yaml"
    obj = _object(primitives=[{"type": "box", "dimensions": ["a", "b", "c"]}])
    path.write_text(yaml.safe_dump({"world": {"collision_objects": [obj]}}))
    with pytest.raises(SceneError, match=str(path)) as err:
        planning_scene_boxes(path)
    assert "dimensions" in str(err.value)


# --- CLI ------------------------------------------------------------------------------


def test_cli_scene_check(capsys):
    assert main(["scene", "check", "default"]) == 0
    assert "ok default" in capsys.readouterr().out


def test_cli_scene_check_reports_bad_file(tmp_path, capsys):
    path = tmp_path / "bad.yaml"
    path.write_text("name: [unclosed\n")
    assert main(["scene", "check", str(path)]) == 2
    assert str(path) in capsys.readouterr().err


@needs_mbm
def test_cli_import_moveit_round_trip(tmp_path, capsys):
    scene_path = MBM / "table_pick_panda" / "scene0004.yaml"
    request_path = MBM / "table_pick_panda" / "request0004.yaml"
    out = tmp_path / "imported.yaml"
    argv = ["scene", "import-moveit", str(scene_path), "--request", str(request_path)]
    argv += ["--grasp-object", "Can1", "--safety-offset", "0.04"]
    assert main([*argv, "--out", str(out)]) == 0
    assert str(out) in capsys.readouterr().out
    scene = load_scene(out)
    expected = planning_scene_boxes(scene_path)
    assert list(scene.obstacles.names) == [b["name"] for b in expected]
    for box, world_T_box, half in zip(
        expected, scene.obstacles.world_T_box, scene.obstacles.half_extents, strict=True
    ):
        np.testing.assert_allclose(world_T_box[:3, 3], box["center"], atol=1e-9)
        np.testing.assert_allclose(2 * half, box["size"], atol=1e-9)
        rotation = quat_xyzw_to_matrix(np.array(box["orientation"]))
        np.testing.assert_allclose(world_T_box[:3, :3], rotation, atol=1e-9)
    direct = import_moveit_scene(
        scene_path, request_path, safety_offset=0.04, grasp_objects=["Can1"], pregrasp="auto"
    )
    assert scene.content_hash == direct.content_hash
