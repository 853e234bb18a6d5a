"""``Scene.content_hash`` covers everything a policy depends on, and nothing else.

Each change a policy would notice (robot kinematics, limits, segments, a_r, TCP; base pose,
a_o, obstacles, target region with its orientation range, start, tolerances, steps) gives
another hash; a new scene name, a comment, another world frame name or another way of
naming the same robot gives the same one. ``check_scene`` then refuses a policy for a
robot_description that only shares the joint names.
"""

from __future__ import annotations

import copy
import dataclasses
import xml.etree.ElementTree as ET
from collections.abc import Callable
from functools import cache

import pytest

from urplanner_core.agents.agent import ActorCriticAgent
from urplanner_core.agents.config import algorithm_config
from urplanner_core.agents.policy import PolicyError, load_policy, save_policy
from urplanner_core.env.reach_env import EnvConfig, ReachEnv
from urplanner_core.robot.model import RobotModel, models_dir, robot_from_urdf
from urplanner_core.scene.scene import Scene, load_scene, robot_content, scene_from_dict


@cache
def _default() -> Scene:
    return load_scene("default")


def _with(change: Callable[[dict], None]) -> Scene:
    data = copy.deepcopy(_default().to_dict())
    change(data)
    return scene_from_dict(data, _default().source)


def _set(path: str, value: object) -> Callable[[dict], None]:
    def change(data: dict) -> None:
        *keys, last = path.split(".")
        node = data
        for key in keys:
            node = node[int(key)] if key.isdigit() else node[key]
        node[int(last) if last.isdigit() else last] = value

    return change


def _add_obstacle(data: dict) -> None:
    data["obstacles"].append({"name": "post", "center": [0.2, 0.4, 0.3], "size": [0.05] * 3})


SCENE_CHANGES: dict[str, Callable[[dict], None]] = {
    "base position": _set("base_pose.position", [0.0, 0.0, 0.01]),
    "base orientation": _set("base_pose.orientation", [0.0, 0.0, 0.0087265, 0.9999619]),
    "safety offset": _set("safety_offset", 0.04),
    "obstacle centre": _set("obstacles.1.center", [0.81, 0.0, 0.10]),
    "obstacle size": _set("obstacles.1.size", [0.05, 0.7, 0.20]),
    "obstacle orientation": _set("obstacles.1.orientation", [0.0, 0.0, 0.0087265, 0.9999619]),
    "obstacle added": _add_obstacle,
    "region centre": _set("target_region.center", [0.55, 0.01, 0.22]),
    "region size": _set("target_region.size", [0.2, 0.3, 0.0]),
    "region orientation": _set("target_region.orientation", [0.9999619, 0.0087265, 0.0, 0.0]),
    "region orientation range": _set("target_region.orientation_range", [0.0, 0.0, 0.5]),
    "start configuration": _set(
        "start_configuration", [-0.349, 0.525, -0.821, -1.319, 0.378, 1.686, -0.35]
    ),
    "position tolerance": _set("tolerances.position", 0.01),
    "orientation tolerance": _set("tolerances.orientation", 0.05),
    "max steps": _set("max_steps", 100),
    "max joint step": _set("max_joint_step", 0.04),
}


@pytest.mark.parametrize("case", list(SCENE_CHANGES))
def test_each_scene_change_changes_the_hash(case):
    assert _with(SCENE_CHANGES[case]).content_hash != _default().content_hash


def test_what_no_policy_depends_on_keeps_the_hash(tmp_path):
    scene = _default()
    assert _with(_set("name", "renamed")).content_hash == scene.content_hash
    assert _with(_set("frame_id", "map")).content_hash == scene.content_hash
    spec = str(models_dir() / "robots" / "panda" / "robot.yaml")
    assert _with(_set("robot", spec)).content_hash == scene.content_hash
    text = scene.source.read_text()
    commented = tmp_path / "other_name.yaml"
    commented.write_text("# another comment\n" + text.replace("\n", "  # note\n", 3))
    assert load_scene(commented).name == "default"  # the file's name key, not its stem
    assert load_scene(commented).content_hash == scene.content_hash


# -- the robot ------------------------------------------------------------------------------


def _urdf_robot(edit: Callable[[ET.Element], None] | None = None) -> RobotModel:
    """The default scene's Panda rebuilt from (edited) URDF text, the rest as its spec."""
    spec = _default().robot
    tree = ET.fromstring(spec.urdf_xml)
    if edit is not None:
        edit(tree)
    return robot_from_urdf(
        ET.tostring(tree, encoding="unicode"),
        name=spec.name,
        joint_names=spec.joint_names,
        base_frame=spec.base_frame,
        tcp_frame=spec.tcp_frame,
        locked_joints=spec.locked_joints,
        segments=spec.segments,
        link_radius=spec.link_radius,
        acceleration_limits=spec.acceleration_limits,
        package_dirs=spec.package_dirs,
    )


def _joint(tree: ET.Element, name: str) -> ET.Element:
    return next(j for j in tree.iter("joint") if j.get("name") == name)


def _origin_xyz(tree: ET.Element) -> None:
    _joint(tree, "panda_joint4").find("origin").set("xyz", "0.0825 0 0.01")


def _axis(tree: ET.Element) -> None:
    _joint(tree, "panda_joint6").find("axis").set("xyz", "0 0 -1")


def _lower_limit(tree: ET.Element) -> None:
    _joint(tree, "panda_joint2").find("limit").set("lower", "-1.5")


def _tcp_offset(tree: ET.Element) -> None:
    _joint(tree, "panda_hand_tcp_joint").find("origin").set("xyz", "0 0 0.12")


def _velocity_limit(tree: ET.Element) -> None:
    _joint(tree, "panda_joint1").find("limit").set("velocity", "1.0")


def _scene_with(robot: RobotModel) -> Scene:
    return dataclasses.replace(_default(), robot=robot)


def test_the_same_robot_from_urdf_text_hashes_the_same():
    robot = _urdf_robot()
    assert robot_content(robot) == robot_content(_default().robot)
    assert _scene_with(robot).content_hash == _default().content_hash


@pytest.mark.parametrize(
    "edit", [_origin_xyz, _axis, _lower_limit, _tcp_offset], ids=lambda f: f.__name__[1:]
)
def test_each_kinematic_change_of_the_urdf_changes_the_hash(edit):
    robot = _urdf_robot(edit)
    assert robot.joint_names == _default().robot.joint_names
    assert _scene_with(robot).content_hash != _default().content_hash


def test_velocity_limits_are_for_the_timing_not_the_policy():
    robot = _urdf_robot(_velocity_limit)
    assert robot.velocity_limits[0] == 1.0 != _default().robot.velocity_limits[0]
    assert _scene_with(robot).content_hash == _default().content_hash


def test_link_radius_and_segments_change_the_hash():
    robot = _default().robot
    radius = dataclasses.replace(robot, link_radius=robot.link_radius + 0.005)
    fewer = dataclasses.replace(robot, segments=robot.segments[:-1])
    first = robot.segments[0]
    moved = dataclasses.replace(
        robot,
        segments=(dataclasses.replace(first, from_xyz=(0.0, 0.0, -0.18)), *robot.segments[1:]),
    )
    hashes = {_scene_with(r).content_hash for r in (robot, radius, fewer, moved)}
    assert len(hashes) == 4


def test_a_policy_for_another_robot_description_with_the_same_joints_is_refused(tmp_path):
    scene = _default()
    env = ReachEnv(scene, EnvConfig())
    offset, scale = env.observation_normalization()
    agent = ActorCriticAgent(
        env.obs_dim, env.action_dim, algorithm_config("ddpg", 1, hidden=(8,)), 0, offset, scale
    )
    path = save_policy(tmp_path / "p.pt", agent, scene, env.config, env.max_joint_step)
    policy = load_policy(path, scene)
    other = _scene_with(_urdf_robot(_axis))
    with pytest.raises(PolicyError, match="trained for scene"):
        policy.check_scene(other)
