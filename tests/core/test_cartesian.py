"""Cartesian (straight-line) tool motion with allowed contacts, and the exact check's
allowed pairs (:meth:`ExactClearance.allowing`).

Every scene is the default workcell's Panda and start (TCP at (0.4, -0.55, 0.4) m, pointing
down) on its table, with test boxes of its own.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from urplanner_core.env.space import in_collision
from urplanner_core.geometry.boxes import Boxes
from urplanner_core.geometry.pose import rotation_angle
from urplanner_core.planning import cartesian, errors
from urplanner_core.planning.cartesian import (
    CartesianRequest,
    hand_links,
    hand_segments,
    plan_cartesian,
)
from urplanner_core.planning.pipeline import PipelineConfig, PlanningPipeline
from urplanner_core.scene.scene import load_scene, scene_with_obstacles
from urplanner_core.verify import new_exact_clearance

TABLE = ("table", [0.35, 0.0, -0.025], [1.3, 1.4, 0.05])
#: Top of a block under the TCP, 3 mm below the Panda's fingertips (measured with the exact
#: check) at the end of the 15 cm descent of :func:`descent`.
TOP = 0.237
TOLERANCE = PipelineConfig().position_tolerance


@pytest.fixture(scope="module")
def base():
    return load_scene("default")


def workcell(base, *boxes):
    """The default scene's robot and start on its table with ``boxes`` (name, centre, size),
    and its exact checker."""
    names, centres, sizes = zip(TABLE, *boxes, strict=True)
    scene = scene_with_obstacles(base, Boxes.from_center_size(names, centres, sizes))
    return scene, new_exact_clearance(scene)


def shifted(base, offset):
    """The start's TCP pose moved by ``offset`` (m, base frame)."""
    pose = base.robot.tcp_pose(base.start_configuration).copy()
    pose[:3, 3] += offset
    return pose


def descent(base, **kwargs):
    """A 15 cm straight approach down from the start."""
    return CartesianRequest(shifted(base, [0, 0, -0.15]), base.start_configuration, **kwargs)


def block(name, top=TOP):
    """A 20 cm square block on the table under the start's TCP, up to ``top``."""
    return (name, [0.4, -0.55, top / 2], [0.2, 0.2, top])


def distance_to_polyline(points, corners):
    """Distance of each point (N, 3) to the polyline through ``corners`` (K, 3)."""
    best = np.full(len(points), np.inf)
    for a, b in zip(corners[:-1], corners[1:], strict=True):
        d = b - a
        s = np.clip((points - a) @ d / (d @ d), 0.0, 1.0)
        best = np.minimum(best, np.linalg.norm(points - (a + s[:, None] * d), axis=1))
    return best


def assert_timed_and_safe(scene, exact, response):
    """The trajectory is timed (rest to rest, within the limits) and out of contact."""
    robot, trajectory = scene.robot, response.trajectory
    assert trajectory is not None and response.path is not None
    assert trajectory.times[0] == 0.0 and np.all(np.diff(trajectory.times) > 0)
    np.testing.assert_array_equal(trajectory.positions[0], response.path.positions[0])
    np.testing.assert_allclose(trajectory.positions[-1], response.path.positions[-1])
    assert not trajectory.velocities[[0, -1]].any()
    assert robot.within_limits(trajectory.positions).all()
    v_max = robot.velocity_limits * PipelineConfig().velocity_scaling
    assert np.all(np.abs(trajectory.velocities) <= v_max * (1 + 1e-6))
    assert response.min_clearance > 0.0
    hand = hand_links(robot, exact)
    allowed = exact.allowing(hand, response.allowed)
    assert allowed.check_path(trajectory.positions, 0.01).min_distance > 0.0


# -- the hand ------------------------------------------------------------------------------


def test_the_hand_is_the_rigid_body_of_the_last_joint(base):
    scene, exact = workcell(base)
    assert hand_links(scene.robot, exact) == (
        "panda_link7",
        "panda_hand",
        "panda_leftfinger",
        "panda_rightfinger",
    )
    labels = [
        (s.from_frame, s.to_frame)
        for s, hand in zip(scene.robot.segments, hand_segments(scene.robot), strict=True)
        if hand
    ]
    assert labels == [("panda_link7", "panda_hand_tcp"), ("panda_hand", "panda_hand")]
    # The iiwa's last segment runs from the wrist centre, on the flange axis, to the TCP.
    kuka = load_scene("scenario1_kuka")
    assert hand_links(kuka.robot, new_exact_clearance(kuka)) == ("iiwa_link_7",)
    assert hand_segments(kuka.robot).tolist() == [False, False, False, True]


# -- straight lines ------------------------------------------------------------------------


def test_a_free_line_is_followed_to_the_end(base):
    scene, exact = workcell(base)
    q = base.start_configuration
    goal = shifted(base, [0.1, 0.0, 0.0])
    response = plan_cartesian(scene, exact, CartesianRequest(goal, q))
    assert response.success and response.complete, response.message
    assert response.fraction == 1.0 and response.stopped_by == "" and response.message == ""
    assert len(response.path) >= 11  # 1 cm steps (halved where the midpoint leaves the line)
    assert_timed_and_safe(scene, exact, response)
    tcp = scene.robot.tcp_pose(response.trajectory.positions)
    start = scene.robot.tcp_pose(q)
    corners = np.stack([start[:3, 3], goal[:3, 3]])
    assert distance_to_polyline(tcp[:, :3, 3], corners).max() <= TOLERANCE
    assert rotation_angle(tcp[:, :3, :3], goal[:3, :3]).max() <= 0.01
    assert response.path_deviation <= TOLERANCE
    assert response.position_error <= TOLERANCE and response.orientation_error <= 0.01


def test_waypoints_with_a_turn_are_followed_line_by_line(base):
    scene, exact = workcell(base)
    q = base.start_configuration
    first = shifted(base, [0.05, 0.0, 0.0])
    second = shifted(base, [0.05, 0.05, 0.0])
    second[:3, :3] = first[:3, :3] @ Rotation.from_rotvec([0.0, 0.0, 0.3]).as_matrix()
    response = plan_cartesian(scene, exact, CartesianRequest(np.stack([first, second]), q))
    assert response.complete, response.message
    assert_timed_and_safe(scene, exact, response)
    tcp = scene.robot.tcp_pose(response.trajectory.positions)
    corners = np.stack([scene.robot.tcp_pose(q)[:3, 3], first[:3, 3], second[:3, 3]])
    assert distance_to_polyline(tcp[:, :3, 3], corners).max() <= TOLERANCE
    # The orientation turns (slerp) along the second line only: 0.3 rad in 0.05 rad steps.
    path_tcp = scene.robot.tcp_pose(response.path.positions)
    turned = rotation_angle(path_tcp[:, :3, :3], first[:3, :3])
    assert turned[:6].max() <= 0.01
    np.testing.assert_allclose(turned[6:], np.linspace(0.05, 0.3, 6), atol=0.01)
    assert rotation_angle(tcp[-1, :3, :3], second[:3, :3]) <= 0.01


def test_a_box_across_the_line_stops_it_half_way(base):
    # 40 cm toward -x; a wall across the line at x = 0.05 m (the safety margin a_r + a_o is
    # 0.115 m, so the tool stops about half way).
    scene, exact = workcell(base, ("wall", [0.05, -0.55, 0.3], [0.02, 0.3, 0.3]))
    q = base.start_configuration
    response = plan_cartesian(scene, exact, CartesianRequest(shifted(base, [-0.4, 0, 0]), q))
    assert response.success and not response.complete
    assert 0.3 <= response.fraction <= 0.7
    assert response.stopped_by == "collision" and "'wall'" in response.message
    assert_timed_and_safe(scene, exact, response)
    assert not in_collision(scene, response.path.positions).any()
    # The fraction is the TCP travel achieved.
    end = scene.robot.tcp_pose(response.trajectory.positions[-1])[:3, 3]
    travel = scene.robot.tcp_pose(q)[0, 3] - end[0]
    assert travel / 0.4 == pytest.approx(response.fraction, abs=2e-3)


def test_the_pipeline_plans_cartesian_paths_in_its_scene(base):
    scene, _ = workcell(base)
    pipeline = PlanningPipeline(scene)
    response = pipeline.plan_cartesian(
        CartesianRequest(shifted(base, [0.0, 0.0, 0.05]), base.start_configuration)
    )
    assert response.complete and response.trajectory is not None


def test_a_path_out_of_reach_stops_where_the_ik_does(base):
    scene, exact = workcell(base)
    response = plan_cartesian(
        scene, exact, CartesianRequest(shifted(base, [0.6, 0, 0]), base.start_configuration)
    )
    assert response.success and 0.0 < response.fraction < 1.0
    assert response.stopped_by in ("no_ik", "joint_limit"), response.message
    assert_timed_and_safe(scene, exact, response)


def test_the_relative_jump_test_cuts_before_the_jump():
    q = np.cumsum(np.full((13, 2), 0.01), axis=0)
    q[7:] += 0.2  # the step from waypoint 6 to 7 is a jump
    kept, stop = cartesian._jump(q, 3.0)
    assert kept == 7 and stop.kind == "jump"
    assert cartesian._jump(q, 0.0) is None  # off
    assert cartesian._jump(q[:8], 3.0) is None  # too few steps for the test (MoveIt's 10)


# -- allowed contacts ----------------------------------------------------------------------


def test_an_allowed_contact_lets_the_hand_reach_the_box(base):
    scene, exact = workcell(base, block("A"))
    refused = plan_cartesian(scene, exact, descent(base))
    assert refused.success and refused.fraction < 0.5
    assert refused.stopped_by == "collision" and "'A'" in refused.message
    assert refused.allowed == () and math.isnan(refused.contact_clearance)

    allowed = plan_cartesian(scene, exact, descent(base, allowed_contacts=("A",)))
    assert allowed.complete, allowed.message
    assert allowed.allowed == ("A",)
    assert len(allowed.allowed_used) == 1 and allowed.allowed_used[0].endswith("/A")
    assert "allowed contacts used" in allowed.message
    assert 0.0 < allowed.contact_clearance < 0.01  # the fingertips end ~3 mm above A
    assert_timed_and_safe(scene, exact, allowed)


def test_an_obstacle_that_is_not_allowed_still_stops_the_hand(base):
    scene, exact = workcell(base, block("B"), ("A", [-0.4, 0.5, 0.1], [0.1, 0.1, 0.2]))
    response = plan_cartesian(scene, exact, descent(base, allowed_contacts=("A",)))
    assert response.success and response.fraction < 0.5
    assert response.stopped_by == "collision" and "'B'" in response.message
    assert response.allowed_used == ()


def test_an_allowed_obstacle_still_blocks_the_arm(base):
    # A tall block whose face is 4 cm from the TCP: the hand starts within the safety margin
    # (a start the allowance accepts), and the descent brings the forearm near its top.
    scene, exact = workcell(base, ("A", [0.54, -0.55, 0.225], [0.2, 0.4, 0.45]))
    refused = plan_cartesian(scene, exact, descent(base))
    assert refused.error_code == errors.START_STATE_IN_COLLISION
    response = plan_cartesian(scene, exact, descent(base, allowed_contacts=("A",)))
    assert response.success and 0.0 < response.fraction < 1.0
    assert response.stopped_by == "collision" and "'A'" in response.message
    why = response.message.split(";")[0]  # before the note of the allowed contacts used
    assert "segment" in why and not any(f in why for f in ("panda_hand", "panda_link7 ->"))
    assert response.allowed_used  # the hand did come close
    assert_timed_and_safe(scene, exact, response)


def test_without_collision_avoidance_the_exact_check_still_refuses_contact(base):
    # A block 2 cm higher than the fingertips' end height: the descent would push into it.
    scene, exact = workcell(base, block("A", TOP + 0.023))
    response = plan_cartesian(scene, exact, descent(base, avoid_collisions=False))
    assert response.success and 0.5 < response.fraction < 1.0
    assert response.stopped_by == "contact" and "'A'" in response.message
    assert_timed_and_safe(scene, exact, response)
    assert exact.check_path(response.trajectory.positions, 0.01).min_distance > 0.0
    allowed = plan_cartesian(
        scene, exact, descent(base, avoid_collisions=False, allowed_contacts=("A",))
    )
    assert allowed.complete and allowed.contact_clearance < 0.0  # allowed: it touches


# -- bad requests --------------------------------------------------------------------------


def _nan_second(base):
    poses = np.stack([shifted(base, [0.05, 0, 0])] * 2)
    poses[1, 0, 3] = np.nan
    return poses


def _sheared(base):
    pose = shifted(base, [0.05, 0, 0])
    pose[0, 1] += 0.1
    return pose


@pytest.mark.parametrize(
    "change, code, words",
    [
        ({"allowed_contacts": ("A", "nope")}, errors.INVALID_GOAL_CONSTRAINTS, "'nope'"),
        ({"waypoints": _nan_second}, errors.INVALID_GOAL_CONSTRAINTS, "waypoint 1 has NaN"),
        ({"waypoints": _sheared}, errors.INVALID_GOAL_CONSTRAINTS, "not a proper rotation"),
        ({"waypoints": np.zeros((0, 4, 4))}, errors.INVALID_GOAL_CONSTRAINTS, "K >= 1"),
        ({"max_step": 0.0}, errors.INVALID_GOAL_CONSTRAINTS, "max_step"),
        ({"jump_threshold": -1.0}, errors.INVALID_GOAL_CONSTRAINTS, "jump_threshold"),
        ({"path_tolerance": 1e-6}, errors.INVALID_GOAL_CONSTRAINTS, "path_tolerance"),
        ({"velocity_scaling": 2.0}, errors.INVALID_GOAL_CONSTRAINTS, "velocity"),
        ({"q_start": np.zeros(3)}, errors.INVALID_ROBOT_STATE, "start state"),
        ({"q_start": np.full(7, 5.0)}, errors.START_STATE_INVALID, "outside its limits"),
    ],
)
def test_bad_requests_are_answered_with_a_clear_error(base, change, code, words):
    scene, exact = workcell(base, block("A", 0.1))
    fields = {"waypoints": shifted(base, [0.05, 0, 0]), "q_start": base.start_configuration}
    fields.update({k: v(base) if callable(v) else v for k, v in change.items()})
    response = plan_cartesian(scene, exact, CartesianRequest(**fields))
    assert response.error_code == code, response.message
    assert words in response.message
    assert response.trajectory is None and response.fraction == 0.0


# -- ExactClearance.allowing ---------------------------------------------------------------


def test_allowing_skips_exactly_the_allowed_pairs(base):
    q = base.start_configuration[None]
    # A 5 mm below the fingertips, B 5 cm above the elbow.
    scene, exact = workcell(
        base, ("A", [0.4, -0.55, 0.36], [0.1, 0.1, 0.05]), ("B", [0.3, -0.15, 0.8], [0.1] * 3)
    )
    _, without_a = workcell(base, ("B", [0.3, -0.15, 0.8], [0.1] * 3))
    full = exact.check_path(q)
    assert full.obstacle == "A" and full.link in hand_links(scene.robot, exact)
    before = exact.distances(q)

    hand = hand_links(scene.robot, exact)
    view = exact.allowing(hand, ["A"])
    others = [link for link in exact.robot_links if link not in hand]
    np.testing.assert_allclose(
        view.allowing(others, ["A"]).distances(q), without_a.distances(q), rtol=0, atol=1e-12
    )
    masked = view.check_path(q)
    assert masked.obstacle != "A" or masked.link not in hand
    assert masked.min_distance > full.min_distance
    # A's pairs with the arm remain: the view's minimum is over them, the table and B.
    arm_a = exact.allowing(hand, ["A"]).allowing(exact.robot_links, ["table", "B"])
    expected = min(arm_a.distances(q)[0], without_a.distances(q)[0])
    assert view.distances(q)[0] == pytest.approx(expected, abs=1e-12)
    path = np.linspace(q[0], q[0] + 0.1, 5)
    assert view.min_clearance(path).min_distance == pytest.approx(
        view.check_path(path).min_distance, abs=1e-12
    )
    # Everything allowed: nothing to check.
    assert exact.allowing(exact.robot_links, exact.obstacle_names).distances(q)[0] == math.inf
    # The checker itself is unchanged.
    np.testing.assert_array_equal(exact.distances(q), before)
    with pytest.raises(ValueError, match="unknown obstacles nope"):
        exact.allowing(hand, ["nope"])
    with pytest.raises(ValueError, match="unknown links no_such_link"):
        exact.allowing(["no_such_link"], ["A"])
