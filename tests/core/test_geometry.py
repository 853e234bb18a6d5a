"""Tests of urplanner_core.geometry against hand-worked cases and independent references."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from urplanner_core.geometry import (
    Boxes,
    CapsuleBoxDistance,
    RewardConfig,
    box_surface_points,
    car_reward,
    cor_reward,
    euler_delta,
    integrative_reward,
    matrix_to_quat_xyzw,
    orientation_error_euler,
    plr_reward,
    points_segments_min_distance,
    pose_reward,
    position_error,
    quat_xyzw_to_matrix,
    reached,
    rotation_angle,
    segment_box_overlap,
    segment_lengths,
    segments_collide,
    uoar,
)
from urplanner_core.geometry.slab import BROAD_PHASE_PAIRS

SETTINGS = settings(max_examples=60, deadline=None)


def unit_cube() -> Boxes:
    return Boxes.from_center_size(["cube"], [[0.0, 0.0, 0.0]], [[1.0, 1.0, 1.0]])


def rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def overlap_one(p_start, p_end, boxes: Boxes) -> float:
    return float(segment_box_overlap(np.array([p_start]), np.array([p_end]), boxes)[0, 0])


def sampled_overlap(p_start: np.ndarray, p_end: np.ndarray, box: Boxes, n: int = 2000) -> float:
    """Midpoint-rule reference: fraction of samples inside the box times segment length."""
    lam = (np.arange(n) + 0.5) / n
    pts = p_start + lam[:, None] * (p_end - p_start)
    local = (pts - box.world_T_box[0, :3, 3]) @ box.world_T_box[0, :3, :3]
    inside = np.all(np.abs(local) <= box.half_extents[0], axis=-1)
    return inside.mean() * float(np.linalg.norm(p_end - p_start))


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    quat = rng.normal(size=4)
    return quat_xyzw_to_matrix(quat / np.linalg.norm(quat))


coords = st.floats(-2.0, 2.0, allow_nan=False, width=64)
points3 = arrays(np.float64, (3,), elements=coords)
sizes3 = arrays(np.float64, (3,), elements=st.floats(0.1, 2.0, width=64))
quats = arrays(np.float64, (4,), elements=st.floats(-1.0, 1.0, width=64)).filter(
    lambda q: np.linalg.norm(q) > 0.1
)


def box_from(center, size, quat) -> Boxes:
    return Boxes.from_center_size(["b"], [center], [size], [quat / np.linalg.norm(quat)])


# ---------------------------------------------------------------- hand-worked overlap cases


@pytest.mark.parametrize(
    ("p_start", "p_end", "expected"),
    [
        ((-1.5, 0.0, 0.0), (1.5, 0.0, 0.0), 1.0),  # through the centre along x
        ((0.0, 0.0, 0.0), (2.0, 0.0, 0.0), 0.5),  # one endpoint inside
        ((-0.2, 0.1, 0.0), (0.2, -0.1, 0.3), math.sqrt(0.16 + 0.04 + 0.09)),  # fully inside
        ((-2.0, 0.3, 0.2), (2.0, 0.3, 0.2), 1.0),  # parallel to y, z faces, inside both slabs
        ((-2.0, 0.7, 0.2), (2.0, 0.7, 0.2), 0.0),  # parallel, outside the y slab
        ((-2.0, 0.5, 0.0), (2.0, 0.5, 0.0), 0.0),  # lying in the face y = 0.5: touching
        ((-2.0, -0.5, 0.0), (2.0, -0.5, 0.0), 0.0),  # lying in the face y = -0.5
        ((-0.5, 0.0, 0.0), (-0.5, 0.0, 2.0), 0.0),  # lying in the face x = -0.5, from inside
        ((0.0, 1.0, 0.0), (1.0, 0.0, 0.0), 0.0),  # touches the edge x = y = 0.5 only
        ((0.5, 0.5, 0.5), (1.5, 1.5, 1.5), 0.0),  # starts on a corner, leaves
        ((0.1, 0.1, 0.1), (0.1, 0.1, 0.1), 0.0),  # zero length, inside
        ((-1.5, -1.5, 0.0), (1.5, 1.5, 0.0), math.sqrt(2.0)),  # diagonal through the centre
        ((3.0, 0.0, 0.0), (2.0, 0.0, 0.0), 0.0),  # beyond a face
    ],
)
def test_overlap_hand_cases(p_start, p_end, expected) -> None:
    assert overlap_one(p_start, p_end, unit_cube()) == pytest.approx(expected, abs=1e-12)


def test_overlap_rotated_box_matches_manually_rotated_segment() -> None:
    quat = matrix_to_quat_xyzw(rot_z(math.pi / 4))
    rotated = Boxes.from_center_size(["r"], [[1.0, 2.0, 0.0]], [[1.0, 1.0, 1.0]], [quat])
    # Along world x through the centre, the 45-degree box is crossed along its diagonal.
    got = overlap_one((-1.0, 2.0, 0.0), (3.0, 2.0, 0.0), rotated)
    assert got == pytest.approx(math.sqrt(2.0), abs=1e-12)
    # Same segment, expressed in the box frame by hand, against the axis-aligned cube.
    start = rot_z(-math.pi / 4) @ (np.array([-1.0, 2.0, 0.0]) - [1.0, 2.0, 0.0])
    end = rot_z(-math.pi / 4) @ (np.array([3.0, 2.0, 0.0]) - [1.0, 2.0, 0.0])
    assert overlap_one(start, end, unit_cube()) == pytest.approx(got, abs=1e-12)
    # Parallel to the rotated faces, just outside: no overlap; just inside: full width.
    normal = rot_z(math.pi / 4) @ [0.0, 1.0, 0.0]
    along = rot_z(math.pi / 4) @ [1.0, 0.0, 0.0]
    centre = np.array([1.0, 2.0, 0.0])
    for offset, expected in ((0.51, 0.0), (0.49, 1.0)):
        p = centre + offset * normal
        assert overlap_one(p - 2 * along, p + 2 * along, rotated) == pytest.approx(expected)


def test_overlap_shapes_broadcast_and_no_warnings() -> None:
    rng = np.random.default_rng(3)
    boxes = Boxes.from_center_size(
        ["a", "b", "c"], rng.uniform(-1, 1, (3, 3)), rng.uniform(0.1, 1, (3, 3))
    )
    p_start = rng.uniform(-1, 1, (2, 4, 5, 3))
    p_end = p_start.copy()
    p_end[..., 0] += 1.0  # direction with exact zeros in y and z
    with np.errstate(all="raise"):
        out = segment_box_overlap(p_start, p_end, boxes)
    assert out.shape == (2, 4, 5, 3)
    assert segments_collide(p_start, p_end, boxes).shape == (2, 4)
    assert segment_box_overlap(p_start, p_end, Boxes.empty()).shape == (2, 4, 5, 0)
    assert not segments_collide(p_start, p_end, Boxes.empty()).any()


def test_uoar_known_configuration() -> None:
    boxes = Boxes.from_center_size(
        ["a", "b"], [[0.0, 0.0, 0.0], [3.0, 0.0, 0.0]], [[1.0, 1.0, 1.0], [2.0, 2.0, 2.0]]
    )
    p_start = np.array([[[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0]], [[0.0, 5.0, 0.0], [0, 6, 0]]])
    p_end = np.array([[[1.0, 0.0, 0.0], [5.0, 0.0, 0.0]], [[0.0, 6.0, 0.0], [0, 7, 0]]])
    overlaps = segment_box_overlap(p_start, p_end, boxes)
    # Chain 0: link 1 crosses cube a (|x| <= 0.5) for 1, link 2 (x in [1, 5]) crosses b
    # (x in [2, 4]) for 2: UOAR = -3 / (2 + 4). Chain 1 is clear.
    np.testing.assert_allclose(overlaps[0], [[1.0, 0.0], [0.0, 2.0]])
    lengths = segment_lengths(p_start, p_end)
    np.testing.assert_allclose(uoar(overlaps, lengths), [-3.0 / 6.0, 0.0])
    np.testing.assert_array_equal(segments_collide(p_start, p_end, boxes), [True, False])
    assert uoar(np.zeros((2, 1)), np.zeros(2)) == 0.0


# ------------------------------------------------------------------ overlap properties


@SETTINGS
@given(points3, points3, points3, sizes3, quats)
def test_overlap_bounded_symmetric_and_matches_sampling(a, b, center, size, quat) -> None:
    box = box_from(center, size, quat)
    forward = overlap_one(a, b, box)
    backward = overlap_one(b, a, box)
    length = float(np.linalg.norm(b - a))
    assert 0.0 <= forward <= length + 1e-12
    assert forward == pytest.approx(backward, abs=1e-9)
    assert abs(forward - sampled_overlap(a, b, box)) <= 2.0 * length / 2000 + 1e-12


@SETTINGS
@given(
    arrays(np.float64, (2, 2), elements=st.floats(-3.0, 3.0, width=64)),
    st.floats(0.0, 2.0, width=64),
    st.floats(0.0, 2.0, width=64),
    st.integers(0, 5),
    sizes3,
)
def test_overlap_zero_beyond_one_face(transverse, gap_a, gap_b, face, size) -> None:
    half = size / 2
    axis, sign = face // 2, 1.0 if face % 2 else -1.0
    others = [i for i in range(3) if i != axis]
    ends = np.zeros((2, 3))
    ends[:, others] = transverse
    ends[:, axis] = sign * (half[axis] + 1e-9 + np.array([gap_a, gap_b]))
    box = Boxes.from_center_size(["b"], [[0.0, 0.0, 0.0]], [size])
    assert overlap_one(ends[0], ends[1], box) == 0.0


@SETTINGS
@given(points3, points3, points3, sizes3, quats, st.integers(0, 2**32 - 1))
def test_overlap_invariant_under_rigid_transform(a, b, center, size, quat, seed) -> None:
    rng = np.random.default_rng(seed)
    new_T_old = np.eye(4)
    new_T_old[:3, :3] = random_rotation(rng)
    new_T_old[:3, 3] = rng.uniform(-5, 5, 3)
    box = box_from(center, size, quat)
    moved = box.transformed(new_T_old)
    a2 = new_T_old[:3, :3] @ a + new_T_old[:3, 3]
    b2 = new_T_old[:3, :3] @ b + new_T_old[:3, 3]
    length = float(np.linalg.norm(b - a))
    expected = overlap_one(a, b, box)
    assert overlap_one(a2, b2, moved) == pytest.approx(expected, abs=1e-9 * (1.0 + length))


# ---------------------------------------------------------------------------- boxes


def test_boxes_validation_and_helpers() -> None:
    with pytest.raises(ValueError, match="'bad'"):
        Boxes.from_center_size(["ok", "bad"], np.zeros((2, 3)), [[1, 1, 1], [1, 0, 1]])
    with pytest.raises(ValueError, match="'tilted'"):
        Boxes.from_center_size(["tilted"], np.zeros((1, 3)), np.ones((1, 3)), [[0, 0, 0, 2.0]])
    with pytest.raises(ValueError, match="centers"):
        Boxes.from_center_size(["a"], np.zeros((2, 3)), np.ones((1, 3)))
    boxes = Boxes.from_center_size(["a"], [[1.0, 2.0, 3.0]], [[0.2, 0.4, 0.6]])
    np.testing.assert_allclose(boxes.expanded(0.05).half_extents, [[0.15, 0.25, 0.35]])
    np.testing.assert_allclose(boxes.box_T_world[0] @ boxes.world_T_box[0], np.eye(4))
    assert boxes.count == 1 and Boxes.empty().count == 0
    with pytest.raises(ValueError):
        boxes.world_T_box[0, 0, 0] = 2.0  # read-only


@SETTINGS
@given(quats)
def test_quaternion_round_trip(quat) -> None:
    quat = quat / np.linalg.norm(quat)
    rot = quat_xyzw_to_matrix(quat)
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-12)
    back = matrix_to_quat_xyzw(rot)
    assert min(np.abs(back - quat).max(), np.abs(back + quat).max()) < 1e-9


# ------------------------------------------------------------------------ pose errors


def test_pose_errors_identity_and_z_rotation() -> None:
    eye = np.eye(3)
    assert orientation_error_euler(eye, eye) == 0.0
    assert rotation_angle(eye, eye) == 0.0
    assert position_error(np.zeros(3), np.array([3.0, 4.0, 0.0])) == pytest.approx(5.0)
    goal = rot_z(0.7)
    tcp = goal @ rot_z(0.3)
    np.testing.assert_allclose(euler_delta(tcp, goal), [0.0, 0.0, 0.3], atol=1e-12)
    assert orientation_error_euler(tcp, goal) == pytest.approx(0.3)
    assert rotation_angle(tcp, goal) == pytest.approx(0.3)
    assert rotation_angle(rot_z(math.pi), eye) == pytest.approx(math.pi)


@SETTINGS
@given(st.floats(-math.pi, math.pi), st.floats(-1.5, 1.5), st.floats(-math.pi, math.pi))
def test_euler_delta_inverts_rpy(roll, pitch, yaw) -> None:
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rel = rot_z(yaw) @ ry @ rx
    got = euler_delta(rel, np.eye(3))
    np.testing.assert_allclose(quat_xyzw_to_matrix(matrix_to_quat_xyzw(rel)), rel, atol=1e-12)
    cg, cb, ca = math.cos(got[2]), math.cos(got[1]), math.cos(got[0])
    sg, sb, sa = math.sin(got[2]), math.sin(got[1]), math.sin(got[0])
    rebuilt = (
        np.array([[cg, -sg, 0], [sg, cg, 0], [0, 0, 1]])
        @ np.array([[cb, 0, sb], [0, 1, 0], [-sb, 0, cb]])
        @ np.array([[1, 0, 0], [0, ca, -sa], [0, sa, ca]])
    )
    np.testing.assert_allclose(rebuilt, rel, atol=1e-9)


# ---------------------------------------------------------------------------- rewards


@pytest.mark.parametrize(
    "field",
    [
        "position_scale",
        "orientation_scale",
        "position_tolerance",
        "orientation_tolerance",
        "aux_position_scale",
        "aux_orientation_scale",
    ],
)
@pytest.mark.parametrize("value", [0.0, -1.0, math.nan])
def test_reward_config_rejects_non_positive_scales(field, value) -> None:
    with pytest.raises(ValueError, match=field):
        RewardConfig(**{field: value})


def test_reward_config_rejects_negative_weights() -> None:
    with pytest.raises(ValueError, match="zeta"):
        RewardConfig(zeta=-1.0)


def test_pose_and_integrative_reward() -> None:
    cfg = RewardConfig(position_scale=2.0, orientation_scale=4.0, aux_weight=0.0)
    assert pose_reward(np.array(1.0), np.array(2.0), np.array(1.0), cfg) == pytest.approx(-1.0)
    at_goal = pose_reward(np.array(0.0), np.array(0.0), np.array(0.0), RewardConfig())
    assert at_goal == pytest.approx(RewardConfig().aux_weight + RewardConfig().goal_bonus)
    np.testing.assert_array_equal(
        reached(np.array([0.005, 0.005, 0.5]), np.array([0.01, 0.5, 0.01]), RewardConfig()),
        [True, False, False],
    )
    assert integrative_reward(np.array(-1.0), np.array(-0.5), RewardConfig(zeta=2.0)) == -2.0
    far = pose_reward(np.array([0.5, 0.4]), np.array([1.0, 1.0]), np.ones(2), RewardConfig())
    assert far[1] > far[0]


def test_car_cor_rewards() -> None:
    d = np.array([0.2, 0.1, 0.05, 0.0, -0.05])
    np.testing.assert_allclose(car_reward(d, 0.1), [0.0, 0.0, -0.5, -1.0, -1.5])
    np.testing.assert_allclose(cor_reward(d, 0.1), [0.0, 0.0, -0.25, -1.0, -2.25])
    with pytest.raises(ValueError):
        car_reward(d, 0.0)


def test_box_surface_points_and_plr() -> None:
    points = box_surface_points(unit_cube(), 0.5)
    assert points.shape == (26, 3)  # 3x3x3 lattice minus its centre
    assert np.all(np.isclose(np.abs(points).max(axis=1), 0.5))
    p_start = np.array([[[2.0, -1.0, 0.0]], [[0.0, 0.0, 0.0]]])
    p_end = np.array([[[2.0, 1.0, 0.0]], [[0.0, 0.0, 0.0]]])
    md = points_segments_min_distance(p_start, p_end, points)
    np.testing.assert_allclose(md, [1.5, math.sqrt(0.25)])
    # MD - radius: 1.5 - 1.4 = 0.1 -> -0.5; 0.5 - 1.4 < 0 -> -(0.2 + 0.9) / 0.2.
    np.testing.assert_allclose(plr_reward(p_start, p_end, points, 1.4, 0.2), [-0.5, -5.5])


def test_points_segments_distance_matches_brute_force() -> None:
    rng = np.random.default_rng(7)
    p_start, p_end = rng.uniform(-1, 1, (2, 3, 4, 3))
    points = rng.uniform(-1, 1, (50, 3))
    lam = np.linspace(0.0, 1.0, 4001)
    samples = p_start[..., None, :] + lam[:, None] * (p_end - p_start)[..., None, :]
    ref = np.linalg.norm(samples[..., None, :] - points, axis=-1).min(axis=(1, 2, 3))
    got = points_segments_min_distance(p_start, p_end, points)
    np.testing.assert_allclose(got, ref, atol=1e-3)
    assert np.all(got <= ref + 1e-12)


# ------------------------------------------------------------------------------- coal


def point_box_distance(points: np.ndarray, center: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Closed-form distance from points (N, 3) to an axis-aligned box (outside only)."""
    return np.linalg.norm(np.maximum(np.abs(points - center) - half, 0.0), axis=-1)


@settings(max_examples=40, deadline=None)
@given(points3, points3, points3, sizes3, st.floats(0.0, 0.2))
def test_capsule_box_distance_matches_sampling(a, b, center, size, radius) -> None:
    boxes = Boxes.from_center_size(["b"], [center], [size])
    lam = np.linspace(0.0, 1.0, 20001)
    ref = point_box_distance(a + lam[:, None] * (b - a), center, size / 2).min() - radius
    assume(ref > 1e-2)  # sampling is only a reference outside the box
    got = CapsuleBoxDistance(boxes, radius).min_distance(a[None], b[None])
    assert got == pytest.approx(ref, abs=1e-3)


def test_capsule_box_distance_batch_and_penetration() -> None:
    boxes = Boxes.from_center_size(
        ["a", "b"], [[0.0, 0.0, 0.0], [0.0, 0.0, 3.0]], [[1.0, 2.0, 3.0], [1.0, 1.0, 1.0]]
    )
    dist = CapsuleBoxDistance(boxes, 0.1)
    p_start = np.array([[[2.0, 0.0, -0.5]], [[0.0, 0.0, -0.5]], [[0.3, 0.0, 0.0]]])
    p_end = np.array([[[2.0, 0.0, 0.5]], [[0.0, 0.0, 0.5]], [[0.3, 0.0, 0.0]]])
    # Beside the box: 2 - 0.5 - 0.1; through the centre along z: penetration 0.5 + 0.1;
    # a sphere (zero-length capsule) 0.2 inside the x face: -(0.2 + 0.1).
    np.testing.assert_allclose(dist.min_distances(p_start, p_end), [1.4, -0.6, -0.3], atol=1e-6)
    assert CapsuleBoxDistance(Boxes.empty(), 0.1).min_distance(p_start[0], p_end[0]) == math.inf


def test_broad_phase_matches_per_box_results() -> None:
    rng = np.random.default_rng(11)
    count = 40
    quats = rng.normal(size=(count, 4))
    boxes = Boxes.from_center_size(
        [f"b{g}" for g in range(count)],
        rng.uniform(-2.5, 2.5, (count, 3)),
        rng.uniform(0.3, 1.2, (count, 3)),
        quats / np.linalg.norm(quats, axis=1, keepdims=True),
    )
    p_start = rng.uniform(-0.8, 0.8, (12, 10, 3))
    p_end = p_start + rng.normal(scale=0.5, size=(12, 10, 3))
    # 40 boxes x 120 segments take the broad phase; each single box alone does not.
    assert count * 120 > BROAD_PHASE_PAIRS >= 120
    got = segment_box_overlap(p_start, p_end, boxes)
    for g in range(count):
        single = Boxes(
            boxes.names[g : g + 1], boxes.world_T_box[g : g + 1], boxes.half_extents[g : g + 1]
        )
        np.testing.assert_allclose(
            got[..., g], segment_box_overlap(p_start, p_end, single)[..., 0]
        )
    assert (got > 0).any() and (got == 0).all(axis=(0, 1)).any()  # some near, some culled


def test_rotvec_of_matches_scipy_everywhere():
    from scipy.spatial.transform import Rotation

    from urplanner_core.geometry.pose import rotvec_of

    rng = np.random.default_rng(3)
    unit = rng.normal(size=(300, 3))
    unit /= np.linalg.norm(unit, axis=1, keepdims=True)
    angles = np.concatenate(
        [rng.uniform(0, np.pi, 300), rng.uniform(0, 1e-5, 300), np.pi - rng.uniform(0, 2e-3, 300)]
    )
    rv = np.tile(unit, (3, 1)) * angles[:, None]
    mats = Rotation.from_rotvec(rv).as_matrix()
    for got in (rotvec_of(mats), np.array([rotvec_of(m) for m in mats])):
        back = Rotation.from_rotvec(got).as_matrix()
        np.testing.assert_allclose(back, mats, atol=1e-9)
        np.testing.assert_allclose(np.linalg.norm(got, axis=1), angles, atol=1e-9)
