"""Robot model: FK against pinocchio, DH tables, URDF strings, spec errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from pin_reference import pin_reduced

from urplanner_core.robot import (
    DHRow,
    RobotModelError,
    available_robots,
    load_robot,
    models_dir,
    robot_from_dh,
    robot_from_urdf,
)


@pytest.mark.parametrize("name", ["panda", "iiwa14"])
def test_batched_fk_matches_pinocchio(name):
    robot = load_robot(name)
    model = pin_reduced(robot)
    data = model.createData()
    rng = np.random.default_rng(1)
    q = rng.uniform(robot.lower, robot.upper, (64, robot.dof))
    frames = sorted({s.from_frame for s in robot.segments} | {robot.tcp_frame})
    base_id = model.getFrameId(robot.base_frame)
    batched = {f: robot.frame_pose(q, f) for f in frames}
    for b in range(len(q)):
        pin.framesForwardKinematics(model, data, q[b])
        base_inv = data.oMf[base_id].inverse()
        for f in frames:
            ref = (base_inv * data.oMf[model.getFrameId(f)]).homogeneous
            np.testing.assert_allclose(batched[f][b], ref, atol=1e-9, rtol=0)


def test_panda_facts():
    robot = load_robot("panda")
    assert robot.joint_names == tuple(f"panda_joint{i}" for i in range(1, 8))
    assert robot.tcp_frame == "panda_hand_tcp"
    np.testing.assert_allclose(robot.upper[0], 2.8973)
    np.testing.assert_allclose(robot.velocity_limits[:4], 2.175)
    assert np.all(robot.acceleration_limits > 0)
    # panda_hand_tcp sits 0.1034 m beyond panda_hand along its z axis.
    q = np.zeros(7)
    hand = robot.frame_pose(q, "panda_hand") if "panda_hand" in robot.chain.frame_names else None
    if hand is not None:
        tcp = robot.tcp_pose(q)
        np.testing.assert_allclose(tcp[:3, 3] - hand[:3, 3], 0.1034 * hand[:3, 2], atol=1e-12)


def test_segments_shapes_and_single_config():
    robot = load_robot("panda")
    q = np.zeros((3, 7))
    start, end, tcp = robot.segment_points(q)
    assert start.shape == end.shape == (3, robot.n_segments, 3)
    assert tcp.shape == (3, 4, 4)
    s1, e1, t1 = robot.segment_points(np.zeros(7))
    np.testing.assert_allclose(s1, start[0])
    np.testing.assert_allclose(t1, tcp[0])
    lengths = robot.segment_lengths(np.random.default_rng(0).uniform(-1, 1, (5, 7)))
    np.testing.assert_allclose(lengths, lengths[:1].repeat(5, 0), atol=1e-12)  # rigid links


def test_joint_origins_chain():
    robot = load_robot("panda")
    origins = robot.joint_origins(np.zeros((1, 7)))
    assert origins.shape == (1, 8, 3)
    np.testing.assert_allclose(origins[0, 0], 0.0)
    np.testing.assert_allclose(origins[0, 1], [0, 0, 0.333], atol=1e-12)


def test_urdf_string_auto_segments_consolidate_coincident_origins():
    path = models_dir() / "robots/panda_description/urdf/panda.urdf"
    robot = robot_from_urdf(
        path.read_text(),
        tcp_frame="panda_hand_tcp",
        locked_joints={"panda_finger_joint1": 0.04, "panda_finger_joint2": 0.04},
    )
    assert robot.dof == 7
    # Joint 1/2, 5/6 and 6/7-style coincident origins are merged: fewer segments than joints.
    assert robot.n_segments < robot.dof + 1
    q = np.random.default_rng(3).uniform(robot.lower, robot.upper, (4, 7))
    ref = load_robot("panda")
    np.testing.assert_allclose(robot.tcp_pose(q), ref.tcp_pose(q), atol=1e-12)


def test_modified_dh_matches_panda_urdf_flange():
    robot = load_robot("panda")
    deg = np.pi / 2
    rows = [
        DHRow(0, 0, 0.333),
        DHRow(0, -deg, 0),
        DHRow(0, deg, 0.316),
        DHRow(0.0825, deg, 0),
        DHRow(-0.0825, -deg, 0.384),
        DHRow(0, deg, 0),
        DHRow(0.088, deg, 0),
    ]
    dh = robot_from_dh(
        rows,
        name="panda_dh",
        convention="modified",
        lower=robot.lower,
        upper=robot.upper,
        velocity_limits=robot.velocity_limits,
        acceleration_limits=robot.acceleration_limits,
        link_radius=0.06,
        flange=DHRow(0, 0, 0.107),
    )
    q = np.random.default_rng(4).uniform(robot.lower, robot.upper, (20, 7))
    urdf_flange = robot_from_urdf(
        robot.urdf_xml,
        joint_names=robot.joint_names,
        tcp_frame="panda_link8",
        locked_joints=robot.locked_joints,
    ).tcp_pose(q)
    np.testing.assert_allclose(dh.frame_pose(q, "dh_flange"), urdf_flange, atol=1e-9)
    assert dh.n_segments >= 3


def test_standard_dh_planar_arm_closed_form():
    dh = robot_from_dh(
        [DHRow(0.5, 0, 0), DHRow(0.3, 0, 0)],
        name="planar",
        convention="standard",
        lower=[-3, -3],
        upper=[3, 3],
        velocity_limits=[1, 1],
        acceleration_limits=[1, 1],
        link_radius=0.05,
    )
    q = np.array([[0.3, -0.7]])
    tcp = dh.tcp_pose(q)[0]
    expected = [0.5 * np.cos(0.3) + 0.3 * np.cos(-0.4), 0.5 * np.sin(0.3) + 0.3 * np.sin(-0.4)]
    np.testing.assert_allclose(tcp[:2, 3], expected, atol=1e-12)
    assert dh.n_segments == 2


def test_unknown_robot_and_bad_spec(tmp_path: Path):
    with pytest.raises(RobotModelError, match="unknown robot 'nope'"):
        load_robot("nope")
    assert {"panda", "iiwa14"} <= set(available_robots())
    spec = tmp_path / "bad" / "robot.yaml"
    spec.parent.mkdir()
    spec.write_text("name: bad\nurdf: missing.urdf\njoints: [a]\n")
    with pytest.raises(RobotModelError, match="key 'urdf'"):
        load_robot(spec)
    with pytest.raises(RobotModelError, match="cannot parse URDF"):
        robot_from_urdf("<robot name='x'><link name='a'/>")


def test_bad_joint_list_is_named():
    path = models_dir() / "robots/panda_description/urdf/panda.urdf"
    with pytest.raises(RobotModelError, match="not in the URDF: nope"):
        robot_from_urdf(path.read_text(), joint_names=["panda_joint1", "nope"])


@pytest.mark.parametrize(
    "name,flange_frame", [("iiwa14", "iiwa_link_ee"), ("panda", "panda_link8")]
)
def test_spec_dh_table_matches_urdf(name, flange_frame):
    from urplanner_core.robot import load_robot_dh

    urdf = load_robot(name)
    dh = load_robot_dh(name)
    assert dh.joint_names == urdf.joint_names and dh.collision == "capsules"
    flange = robot_from_urdf(
        urdf.urdf_xml,
        joint_names=urdf.joint_names,
        tcp_frame=flange_frame,
        locked_joints=urdf.locked_joints,
    )
    q = np.random.default_rng(7).uniform(urdf.lower, urdf.upper, (20, urdf.dof))
    last = "dh_flange" if "dh_flange" in dh.chain.frame_names else dh.tcp_frame
    np.testing.assert_allclose(
        dh.frame_pose(q, last)[:, :3, 3], flange.tcp_pose(q)[:, :3, 3], atol=1e-9
    )


def test_robot_from_description_keeps_the_spec_for_the_same_urdf():
    """The same URDF text gives the same robot as the spec (so its policies apply); changed
    limits give another; a URDF without the spec's frames is built bare."""
    from urplanner_core.robot.model import robot_from_description
    from urplanner_core.scene.scene import robot_content

    panda = load_robot("panda")
    same = robot_from_description(panda, panda.urdf_xml)
    assert robot_content(same) == robot_content(panda) and same.urdf_path is None
    np.testing.assert_array_equal(same.acceleration_limits, panda.acceleration_limits)
    changed_xml = panda.urdf_xml.replace('lower="-2.8973"', 'lower="-2.5"', 1)
    changed = robot_from_description(panda, changed_xml)
    assert changed.lower[0] == -2.5 and robot_content(changed) != robot_content(panda)
    bare_xml = panda.urdf_xml.replace(panda.tcp_frame, "renamed_tcp")
    bare = robot_from_description(panda, bare_xml)
    assert bare.tcp_frame != panda.tcp_frame and bare.joint_names == panda.joint_names
    with pytest.raises(RobotModelError, match="cannot parse URDF"):
        robot_from_description(panda, "<robot")


@pytest.mark.parametrize("name", ["panda", "iiwa14"])
def test_compiled_joint_frames_equal_their_numpy_definition(name):
    from urplanner_core.robot.chain import joint_frames, joint_frames_numpy

    robot = load_robot(name)
    q = np.random.default_rng(4).uniform(robot.lower, robot.upper, (50, robot.dof))
    pairs = zip(joint_frames(robot.chain, q), joint_frames_numpy(robot.chain, q), strict=True)
    for got, want in pairs:
        np.testing.assert_allclose(got, want, atol=1e-12, rtol=0)
    with pytest.raises(ValueError, match="joints"):
        joint_frames(robot.chain, q[:, :-1])
