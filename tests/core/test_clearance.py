"""Exact clearance (pinocchio + coal) against independent references, and the robot specs.

References: hand-computed capsule/cylinder-box distances, sampled-segment and
subdivided-mesh point-box distances (numpy only), coal directly on the STL meshes, and DH
tables from the robot specs evaluated with plain numpy.
"""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace

import coal
import numpy as np
import pinocchio as pin
import pytest
import trimesh
import yaml

from urplanner_core.clearance import ClearanceResult, ExactClearance, densify_with_waypoints

REPO = Path(__file__).resolve().parents[2]
ROBOTS = REPO / "models" / "robots"
PLANAR = REPO / "tests" / "data" / "planar_2link.urdf"
PANDA_URDF = ROBOTS / "panda_description" / "urdf" / "panda.urdf"
IIWA_URDF = ROBOTS / "iiwa14_description" / "urdf" / "iiwa14.urdf"
PANDA_JOINTS = [f"panda_joint{i}" for i in range(1, 8)]
PANDA_FINGERS = {"panda_finger_joint1": 0.04, "panda_finger_joint2": 0.04}
IIWA_JOINTS = [f"iiwa_joint_{i}" for i in range(1, 8)]


def boxes(centers, half_extents, rotations=None, names=None) -> SimpleNamespace:
    """Boxes-like obstacles: (G, 3) centres, (G, 3) half extents, optional (G, 3, 3)."""
    centers = np.atleast_2d(np.asarray(centers, dtype=float))
    count = len(centers)
    world_T_box = np.tile(np.eye(4), (count, 1, 1))
    world_T_box[:, :3, 3] = centers
    if rotations is not None:
        world_T_box[:, :3, :3] = rotations
    return SimpleNamespace(
        names=tuple(names or (f"box{g}" for g in range(count))),
        world_T_box=world_T_box,
        half_extents=np.atleast_2d(np.asarray(half_extents, dtype=float)),
    )


def point_box_distance(points: np.ndarray, world_T_box: np.ndarray, half: np.ndarray):
    """Signed distance of world points (N, 3) to one box."""
    local = (points - world_T_box[:3, 3]) @ world_T_box[:3, :3]
    excess = np.abs(local) - half
    return np.linalg.norm(np.maximum(excess, 0.0), axis=1) + np.minimum(excess.max(axis=1), 0)


def rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


# ---------------------------------------------------------------- (a) planar 2-link arm

PLANAR_CAPSULES = [
    ("link1", np.zeros(3), np.array([0.5, 0.0, 0.0]), 0.05),
    ("link2", np.zeros(3), np.array([0.4, 0.0, 0.0]), 0.05),
]


def planar(obstacles, **kwargs) -> ExactClearance:
    return ExactClearance(PLANAR, [], ["joint1", "joint2"], {}, np.eye(4), obstacles, **kwargs)


def test_planar_capsules_hand_computed():
    clearance = planar(boxes([0.0, 1.0, 0.0], [0.2, 0.1, 0.2]), capsules=PLANAR_CAPSULES)
    d = clearance.distances(np.array([[0.0, 0.0], [np.pi / 2, 0.0], [np.pi / 2, -np.pi / 2]]))
    # Arm along x: gap 0.9 - r; along +y the tip sphere enters the face y = 0.9 by r;
    # elbow at (0, 0.5), forearm along +x: gap 0.4 - r to the face y = 0.9.
    np.testing.assert_allclose(d, [0.85, -0.05, 0.35], atol=1e-6)


def test_planar_capsules_match_sampled_segments():
    rng = np.random.default_rng(3)
    s = np.linspace(0.0, 1.0, 2001)[:, None]
    for _ in range(20):
        center = rng.uniform(-1.0, 1.0, 3) * [1.0, 1.0, 0.2]
        half = rng.uniform(0.05, 0.3, 3)
        rot = rot_z(rng.uniform(-np.pi, np.pi))
        obstacle = boxes(center, half, rot[None])
        clearance = planar(obstacle, capsules=PLANAR_CAPSULES)
        q = rng.uniform(-np.pi, np.pi, (1, 2))
        elbow = 0.5 * np.array([np.cos(q[0, 0]), np.sin(q[0, 0]), 0.0])
        tip = elbow + 0.4 * np.array([np.cos(q[0].sum()), np.sin(q[0].sum()), 0.0])
        pts = np.concatenate([s * elbow, elbow + s * (tip - elbow)])
        ref = point_box_distance(pts, obstacle.world_T_box[0], half).min() - 0.05
        if ref <= 0.0:
            continue  # sampled points give the exact distance only for separated pairs
        assert clearance.distances(q)[0] == pytest.approx(ref, abs=3e-4)


def test_planar_urdf_cylinders_and_ignored_base():
    # Obstacle beside link 1 and a table whose top (z = -0.09) enters the base cube by 1 cm.
    obstacles = boxes(
        [[0.25, 0.3, 0.0], [0.0, 0.0, -0.19]],
        [[0.1, 0.1, 0.1], [1.0, 1.0, 0.1]],
        names=["side", "table"],
    )
    q = np.zeros((1, 2))
    result = planar(obstacles).check_path(q)
    # The flat side of the link-1 cylinder faces the box: gap 0.3 - 0.1 - 0.05; the link
    # cylinders clear the table by 0.09 - 0.05.
    assert result.min_distance == pytest.approx(0.04, abs=1e-6)
    assert result.obstacle == "table"
    side_only = planar(boxes([0.25, 0.3, 0.0], [0.1, 0.1, 0.1]))
    assert side_only.distances(q)[0] == pytest.approx(0.15, abs=1e-6)
    with_base = planar(obstacles, ignore_links=())
    assert with_base.distances(q)[0] == pytest.approx(-0.01, abs=1e-6)


def test_validation_errors():
    obstacle = boxes([0.0, 1.0, 0.0], [0.1, 0.1, 0.1])
    with pytest.raises(ValueError, match="neither actuated nor locked"):
        ExactClearance(PLANAR, [], ["joint1"], {}, np.eye(4), obstacle)
    with pytest.raises(ValueError, match="not in the URDF"):
        ExactClearance(PLANAR, [], ["joint1", "nope"], {}, np.eye(4), obstacle)
    with pytest.raises(ValueError, match="unknown frame"):
        planar(obstacle, capsules=[("nope", np.zeros(3), np.ones(3), 0.1)])
    with pytest.raises(ValueError, match="half extents"):
        planar(boxes([0.0, 1.0, 0.0], [0.1, 0.0, 0.1]))
    clearance = planar(obstacle)
    with pytest.raises(ValueError, match=r"q must be \(T, 2\)"):
        clearance.distances(np.zeros(2))
    with pytest.raises(ValueError, match="max_step"):
        clearance.check_path(np.zeros((2, 2)), max_step=0.0)


def test_densify_attribution():
    q = np.array([[0.0, 0.0], [0.05, 0.0], [0.05, 0.01]])
    dense, owner, is_waypoint = densify_with_waypoints(q, 0.02)
    assert len(dense) == 1 + 3 + 1
    np.testing.assert_array_equal(owner, [0, 1, 1, 1, 2])
    np.testing.assert_array_equal(dense[is_waypoint], q)
    assert np.abs(np.diff(dense, axis=0)).max() <= 0.02 + 1e-12


# ---------------------------------------------------------------------- (b) Panda meshes


@pytest.fixture(scope="module")
def panda_reference():
    """Reduced Panda model and its collision geometry as subdivided local point clouds."""
    full = pin.buildModelFromUrdf(str(PANDA_URDF))
    geom = pin.buildGeomFromUrdf(
        full, str(PANDA_URDF), pin.GeometryType.COLLISION, package_dirs=[str(ROBOTS)]
    )
    q_ref = pin.neutral(full)
    locks = [full.getJointId(n) for n in PANDA_FINGERS]
    for jid in locks:
        q_ref[full.joints[jid].idx_q] = 0.04
    model, geom = pin.buildReducedModel(full, geom, locks, q_ref)
    clouds = []
    for obj in geom.geometryObjects:
        if isinstance(obj.geometry, coal.Box):
            mesh = trimesh.creation.box(extents=2.0 * np.asarray(obj.geometry.halfSide))
        else:
            mesh = trimesh.load(obj.meshPath)
        verts, _ = trimesh.remesh.subdivide_to_size(mesh.vertices, mesh.faces, max_edge=0.004)
        clouds.append(np.asarray(verts))
    return model, geom, clouds


def panda_points(reference, q: np.ndarray, skip_base: bool = True) -> np.ndarray:
    """World points of the subdivided collision geometry at one configuration (N, 3)."""
    model, geom, clouds = reference
    data, gdata = model.createData(), geom.createData()
    pin.updateGeometryPlacements(model, data, geom, gdata, q)
    pts = []
    for gid, obj in enumerate(geom.geometryObjects):
        if skip_base and model.frames[obj.parentFrame].name == "panda_link0":
            continue
        placement = gdata.oMg[gid]
        pts.append(clouds[gid] @ placement.rotation.T + placement.translation)
    return np.concatenate(pts)


def panda(obstacles, world_T_base=None) -> ExactClearance:
    return ExactClearance(
        PANDA_URDF,
        [ROBOTS],
        PANDA_JOINTS,
        PANDA_FINGERS,
        np.eye(4) if world_T_base is None else world_T_base,
        obstacles,
    )


def random_panda_q(rng: np.random.Generator, model: pin.Model, count: int = 1) -> np.ndarray:
    return rng.uniform(model.lowerPositionLimit, model.upperPositionLimit, (count, 7))


def test_panda_far_box_matches_mesh_references(panda_reference):
    model, geom, _ = panda_reference
    rng = np.random.default_rng(7)
    checked = 0
    while checked < 8:
        q = random_panda_q(rng, model)
        center = rng.uniform([-0.9, -0.9, 0.0], [0.9, 0.9, 1.2])
        half = rng.uniform(0.03, 0.2, 3)
        obstacle = boxes(center, half, rot_z(rng.uniform(-np.pi, np.pi))[None])
        ref = point_box_distance(
            panda_points(panda_reference, q[0]), obstacle.world_T_box[0], half
        ).min()
        if ref < 0.01:
            continue
        clearance = panda(obstacle)
        result = clearance.check_path(q)
        # Mesh points are points of the robot: the exact distance cannot exceed theirs,
        # and 4 mm subdivision brings them within a few mm of it.
        assert result.min_distance <= ref + 1e-6
        assert ref - result.min_distance < 3e-3
        # coal on the STL's BVH (not the convex hull used inside) for the closest link.
        gid = next(
            i
            for i, o in enumerate(geom.geometryObjects)
            if model.frames[o.parentFrame].name == result.link
        )
        data, gdata = model.createData(), geom.createData()
        pin.updateGeometryPlacements(model, data, geom, gdata, q[0])
        request, answer = coal.DistanceRequest(), coal.DistanceResult()
        box_tf = coal.Transform3s(obstacle.world_T_box[0][:3, :3], center)
        link_tf = coal.Transform3s(gdata.oMg[gid].rotation, gdata.oMg[gid].translation)
        box = coal.Box(*(2.0 * half))
        coal.distance(geom.geometryObjects[gid].geometry, link_tf, box, box_tf, request, answer)
        assert answer.min_distance == pytest.approx(result.min_distance, abs=1e-5)
        checked += 1


def test_panda_world_base_transform_is_consistent(panda_reference):
    model = panda_reference[0]
    rng = np.random.default_rng(11)
    q = random_panda_q(rng, model, 5)
    obstacles = boxes([[0.6, 0.2, 0.4], [-0.3, 0.5, 0.8]], [[0.1, 0.2, 0.3], [0.2, 0.1, 0.1]])
    world_T_base = np.eye(4)
    world_T_base[:3, :3] = rot_z(0.7)
    world_T_base[:3, 3] = [1.0, -2.0, 0.5]
    moved = boxes(
        (obstacles.world_T_box[:, :3, 3] @ world_T_base[:3, :3].T) + world_T_base[:3, 3],
        obstacles.half_extents,
        world_T_base[:3, :3] @ obstacles.world_T_box[:, :3, :3],
    )
    np.testing.assert_allclose(
        panda(moved, world_T_base).distances(q), panda(obstacles).distances(q), atol=1e-9
    )


def test_panda_first_collision_moving_into_box(panda_reference):
    model = panda_reference[0]
    q_goal = np.array([0.0, 0.3, 0.0, -2.0, 0.0, 2.3, 0.785])
    data = model.createData()
    pin.framesForwardKinematics(model, data, q_goal)
    hand = data.oMf[model.getFrameId("panda_hand")]
    obstacle = boxes(hand.act(np.array([0.0, 0.0, 0.05])), [0.06, 0.06, 0.06], hand.rotation[None])
    path = np.tile(q_goal, (31, 1))
    path[:, 0] += np.linspace(-0.6, 0.0, 31)  # joint 1 sweeps the hand into the box
    result = panda(obstacle).check_path(path)
    ref = np.array(
        [
            point_box_distance(
                panda_points(panda_reference, q), obstacle.world_T_box[0], obstacle.half_extents[0]
            ).min()
            for q in path
        ]
    )
    k_ref = int(np.flatnonzero(ref <= 0.0)[0])
    assert result.first_collision == k_ref
    assert result.per_waypoint.shape == (31,)
    assert result.per_waypoint[k_ref - 1] > 0.0 and result.per_waypoint[k_ref] <= 0.0
    assert result.min_distance < 0.0 and result.obstacle == "box0"
    # Mesh points bound the exact distance from above at every waypoint.
    assert np.all(result.per_waypoint <= ref + 1e-6)


def test_panda_densification_catches_collision_between_free_waypoints(panda_reference):
    model = panda_reference[0]
    q_mid = np.array([0.0, 0.3, 0.0, -2.0, 0.0, 2.3, 0.785])
    data = model.createData()
    pin.framesForwardKinematics(model, data, q_mid)
    tcp = data.oMf[model.getFrameId("panda_hand_tcp")].translation
    obstacle = boxes(tcp, [0.03, 0.03, 0.03])
    path = np.stack([q_mid, q_mid])
    path[0, 0] -= 0.5
    path[1, 0] += 0.5
    clearance = panda(obstacle)
    result = clearance.check_path(path, max_step=0.02)
    assert isinstance(result, ClearanceResult)
    assert np.all(result.per_waypoint > 0.05)
    assert result.first_collision == 1 and result.waypoint == 1
    assert result.min_distance < 0.0
    coarse = clearance.check_path(path, max_step=2.0)
    assert coarse.first_collision is None and coarse.min_distance > 0.05
    assert not clearance.is_collision_free(path)
    assert clearance.is_collision_free(path, max_step=2.0)
    assert not clearance.is_collision_free(path, max_step=2.0, margin=1.0)


def test_panda_with_boxes_class(panda_reference):
    geometry = pytest.importorskip("urplanner_core.geometry.boxes")
    obstacles = geometry.Boxes.from_center_size(
        ["a", "b"], [[0.6, 0, 0.4], [0, 0.6, 0.4]], [[0.1, 0.4, 0.8], [0.4, 0.1, 0.8]]
    )
    plain = boxes(obstacles.world_T_box[:, :3, 3], obstacles.half_extents)
    q = random_panda_q(np.random.default_rng(5), panda_reference[0], 4)
    np.testing.assert_allclose(panda(obstacles).distances(q), panda(plain).distances(q))


def test_panda_from_urdf_text_is_the_checker_of_its_file(panda_reference):
    """A robot_description has no file: the checker built from the text is the same."""
    obstacles = boxes([[0.5, 0.0, 0.4], [0.0, -0.5, 0.3]], [[0.1, 0.3, 0.4], [0.3, 0.1, 0.3]])
    from_text = ExactClearance(
        None,
        [ROBOTS],
        PANDA_JOINTS,
        PANDA_FINGERS,
        np.eye(4),
        obstacles,
        urdf_xml=PANDA_URDF.read_text(),
    )
    assert from_text.robot_links == panda(obstacles).robot_links
    q = random_panda_q(np.random.default_rng(11), panda_reference[0], 6)
    np.testing.assert_array_equal(from_text.distances(q), panda(obstacles).distances(q))
    for path, text in ((None, None), (PANDA_URDF, PANDA_URDF.read_text())):
        with pytest.raises(ValueError, match="one URDF"):
            ExactClearance(
                path, [ROBOTS], PANDA_JOINTS, PANDA_FINGERS, np.eye(4), obstacles, urdf_xml=text
            )


# ------------------------------------------------------------- (c), (d) specs and DH tables


def dh_fk(dh: dict, q: np.ndarray) -> np.ndarray:
    """Flange pose (4, 4) of a robot.yaml DH table, written out with numpy only."""

    def rx(a):
        c, s = np.cos(a), np.sin(a)
        return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])

    def rz(a):
        c, s = np.cos(a), np.sin(a)
        return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])

    def tr(x=0.0, z=0.0):
        out = np.eye(4)
        out[0, 3], out[2, 3] = x, z
        return out

    alphas, offsets = np.deg2rad(dh["alpha_deg"]), np.deg2rad(dh["theta_offset_deg"])
    rows = zip(dh["a"], dh["d"], alphas, offsets, strict=True)
    pose = np.eye(4)
    for qi, (a, d, alpha, offset) in zip(q, rows, strict=True):
        if dh["convention"] == "modified":
            pose = pose @ rx(alpha) @ tr(x=a) @ rz(qi + offset) @ tr(z=d)
        else:
            pose = pose @ rz(qi + offset) @ tr(z=d) @ tr(x=a) @ rx(alpha)
    if "flange" in dh:
        f = dh["flange"]
        pose = pose @ rx(np.deg2rad(f["alpha_deg"])) @ tr(x=f["a"])
        pose = pose @ rz(np.deg2rad(f["theta_offset_deg"])) @ tr(z=f["d"])
    return pose


def check_dh_against_urdf(spec_name: str, urdf: Path, flange: str, locked: dict) -> None:
    spec = yaml.safe_load((ROBOTS / spec_name / "robot.yaml").read_text())
    full = pin.buildModelFromUrdf(str(urdf))
    q_ref = pin.neutral(full)
    locks = [full.getJointId(n) for n in locked]
    for n, v in locked.items():
        q_ref[full.joints[full.getJointId(n)].idx_q] = v
    model = pin.buildReducedModel(full, locks, q_ref)
    assert [model.names[i] for i in range(1, model.njoints)] == spec["joints"]
    data = model.createData()
    fid = model.getFrameId(flange)
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.uniform(model.lowerPositionLimit, model.upperPositionLimit)
        pin.framesForwardKinematics(model, data, q)
        np.testing.assert_allclose(dh_fk(spec["dh"], q), data.oMf[fid].homogeneous, atol=1e-9)


def test_iiwa_urdf_published_data():
    model = pin.buildModelFromUrdf(str(IIWA_URDF))
    assert model.nq == 7
    assert list(model.names)[1:] == IIWA_JOINTS
    limits = np.deg2rad([170, 120, 170, 120, 170, 120, 175])
    np.testing.assert_allclose(model.upperPositionLimit, limits, atol=1e-6)
    np.testing.assert_allclose(model.lowerPositionLimit, -limits, atol=1e-6)
    np.testing.assert_allclose(
        model.velocityLimit, np.deg2rad([85, 85, 100, 75, 130, 135, 135]), atol=1e-6
    )
    np.testing.assert_allclose(model.effortLimit, [320, 320, 176, 176, 110, 40, 40])
    data = model.createData()
    pin.framesForwardKinematics(model, data, np.zeros(7))
    heights = [
        data.oMf[model.getFrameId(f)].translation[2]
        for f in ("iiwa_link_2", "iiwa_link_4", "iiwa_link_6", "iiwa_tcp")
    ]
    np.testing.assert_allclose(heights, [0.36, 0.78, 1.18, 1.306], atol=1e-12)
    geom = pin.buildGeomFromUrdf(model, str(IIWA_URDF), pin.GeometryType.COLLISION)
    assert geom.ngeoms >= 8


def test_iiwa_dh_matches_urdf():
    check_dh_against_urdf("iiwa14", IIWA_URDF, "iiwa_link_ee", {})


def test_panda_modified_dh_matches_urdf_flange():
    check_dh_against_urdf("panda", PANDA_URDF, "panda_link8", PANDA_FINGERS)


def test_iiwa_spec_capsules_contain_urdf_primitives():
    """Capsules built from the spec's segments and a_r enclose the URDF primitives."""
    spec = yaml.safe_load((ROBOTS / "iiwa14" / "robot.yaml").read_text())
    model = pin.buildModelFromUrdf(str(IIWA_URDF))
    data = model.createData()
    pin.framesForwardKinematics(model, data, np.zeros(7))
    capsules = []
    for seg in spec["segments"]:
        # All joint origins lie on the joint axes, so each segment is rigid in its 'from' frame.
        world_T_from = data.oMf[model.getFrameId(seg["from"]["frame"])]
        world_to = data.oMf[model.getFrameId(seg["to"]["frame"])].act(
            np.asarray(seg["to"]["xyz"], float)
        )
        p_from, p_to = np.asarray(seg["from"]["xyz"], float), world_T_from.actInv(world_to)
        capsules.append((seg["from"]["frame"], p_from, p_to, spec["link_radius"]))
    rng = np.random.default_rng(2)
    centers = rng.uniform([-1.0, -1.0, 0.2], [1.0, 1.0, 1.4], (6, 3))
    obstacles = boxes(centers, rng.uniform(0.05, 0.2, (6, 3)))
    q = rng.uniform(model.lowerPositionLimit, model.upperPositionLimit, (30, 7))
    exact = ExactClearance(IIWA_URDF, [ROBOTS], IIWA_JOINTS, {}, np.eye(4), obstacles)
    caps = ExactClearance(
        IIWA_URDF,
        [ROBOTS],
        IIWA_JOINTS,
        {},
        np.eye(4),
        obstacles,
        capsules=capsules,
        ignore_links=(),
    )
    d_exact, d_caps = exact.distances(q), caps.distances(q)
    assert np.all(d_caps <= d_exact + 1e-6)
    # Only the hemispherical end caps (at most a_r beyond a primitive) and the thinner wrist
    # cylinders (0.05 m, 0.065 m) make the capsules larger.
    separated = d_exact > 0.0
    assert separated.sum() > 10
    assert np.all(d_exact[separated] - d_caps[separated] <= spec["link_radius"] + 1e-6)


def test_min_clearance_branch_and_bound_equals_the_full_check():
    """min_clearance (branch and bound over configurations) == check_path's minimum, on
    free and colliding paths of the default scene."""
    from urplanner_core.planning.ompl_planner import OmplPlanner
    from urplanner_core.scene.scene import load_scene
    from urplanner_core.verify import new_exact_clearance

    scene = load_scene("default")
    checker = new_exact_clearance(scene)
    rng = np.random.default_rng(11)
    paths = []
    pos, _ = scene.target_region.sample(rng, 3)
    rot = np.broadcast_to(scene.target_region.rotation, (3, 3, 3))  # the nominal grasp
    for goal in scene.goal_in_base(pos, rot):
        result = OmplPlanner().plan(scene, goal, scene.start_configuration, rng)
        assert result.success, result.message
        paths.append(result.path.positions)  # collision-free
    for _ in range(5):  # random straight lines, most of them through the divider
        a, b = (scene.robot.clip(scene.start_configuration + rng.normal(0, 0.8, 7)) for _ in "ab")
        paths.append(np.stack([a, b]))
    colliding = 0
    for path in paths:
        full = checker.check_path(path, 0.02)
        fast = checker.min_clearance(path, 0.02)
        assert fast.min_distance == pytest.approx(full.min_distance, abs=1e-12)
        assert (fast.waypoint, fast.link, fast.obstacle) == (
            full.waypoint,
            full.link,
            full.obstacle,
        )
        colliding += full.min_distance <= 0.0
    assert 0 < colliding < len(paths)


@pytest.mark.parametrize("scene_name", ["default", "scenario1_kuka"])
def test_batched_fk_sphere_bounds_equal_pinocchio_placements(scene_name):
    """The robot model's batched FK gives the same sphere centres as pinocchio's
    placements (Panda meshes, iiwa), so the lower bounds and results are unchanged."""
    from urplanner_core.scene.scene import load_scene
    from urplanner_core.verify import new_exact_clearance

    scene = load_scene(scene_name)
    fast = new_exact_clearance(scene)
    assert fast._joint_frames is not None
    slow = new_exact_clearance(scene)
    slow._joint_frames = None
    rng = np.random.default_rng(3)
    q = rng.uniform(scene.robot.lower, scene.robot.upper, (40, scene.robot.dof))
    q_model = fast._to_model_q(q)
    np.testing.assert_allclose(
        fast._sphere_centres(q_model), slow._sphere_centres(q_model), atol=1e-9
    )
    path = np.stack([scene.start_configuration, q[0]])
    a, b = fast.check_path(path), slow.check_path(path)
    assert a.min_distance == pytest.approx(b.min_distance, abs=1e-12)
    np.testing.assert_allclose(a.per_waypoint, b.per_waypoint, atol=1e-12)


@pytest.mark.parametrize("scene_name", ["default", "scenario1_kuka", "scenario3_panda_complex"])
def test_compiled_sphere_bounds_equal_their_numpy_definition(scene_name):
    from urplanner_core.scene.scene import load_scene
    from urplanner_core.verify import new_exact_clearance

    scene = load_scene(scene_name)
    checker = new_exact_clearance(scene)
    rng = np.random.default_rng(0)
    q = rng.uniform(scene.robot.lower, scene.robot.upper, (64, scene.robot.dof))
    q_model = checker._to_model_q(q)
    compiled = checker._lower_bounds(q_model)
    reference = checker._lower_bounds_numpy(checker._sphere_centres(q_model))
    np.testing.assert_allclose(compiled, reference, atol=1e-12)


def test_the_cached_checker_serves_threads_at_once():
    """The cached checker holds the immutable model and keeps its work data per thread:
    threads checking paths at once get what each path gets alone (to coal's GJK
    tolerance: its warm start makes the last digits depend on the previous queries)."""
    import threading
    from concurrent.futures import ThreadPoolExecutor

    from urplanner_core.scene.scene import load_scene
    from urplanner_core.verify import exact_clearance

    scene = load_scene("default")
    checker = exact_clearance(scene)
    assert exact_clearance(scene) is checker
    rng = np.random.default_rng(5)
    paths = []
    for _ in range(6):  # random straight lines, some through the divider
        a, b = (scene.robot.clip(scene.start_configuration + rng.normal(0, 0.8, 7)) for _ in "ab")
        paths.append(np.stack([a, b]))
    alone = [checker.check_path(p, 0.02) for p in paths]
    with ThreadPoolExecutor(4) as pool:
        together = list(pool.map(lambda p: checker.check_path(p, 0.02), paths * 4))
    for got, ref in zip(together, alone * 4, strict=True):
        assert got.min_distance == pytest.approx(ref.min_distance, abs=1e-5)
        assert got.first_collision == ref.first_collision
        np.testing.assert_allclose(got.per_waypoint, ref.per_waypoint, atol=1e-5)
    lines = [np.linspace(p[0], p[1], 50) for p in paths]
    alone = [checker.distances(q) for q in lines]
    with ThreadPoolExecutor(4) as pool:
        together = list(pool.map(checker.distances, lines * 8))
    for got, ref in zip(together, alone * 8, strict=True):
        np.testing.assert_allclose(got, ref, atol=1e-5)
    # Each thread has its own work data; a thread reuses its own.
    other = []
    worker = threading.Thread(target=lambda: other.append(checker._scratch()))
    worker.start()
    worker.join()
    assert checker._scratch() is checker._scratch()
    assert all(a is not b for a, b in zip(other[0], checker._scratch(), strict=True))


def test_bounding_box_holds_its_points():
    from urplanner_core.clearance import bounding_box

    rng = np.random.default_rng(2)
    rot = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    points = (rng.normal(size=(200, 3)) * [0.3, 0.1, 0.05]) @ rot.T + [1.0, -2.0, 0.5]
    axes, centre, half = bounding_box(points)
    np.testing.assert_allclose(axes.T @ axes, np.eye(3), atol=1e-12)
    assert np.linalg.det(axes) == pytest.approx(1.0)
    local = (points - centre) @ axes
    assert np.all(np.abs(local) <= half + 1e-12)
    # Elongated points get their principal box, much smaller than the frame-aligned one.
    aligned = np.prod(points.max(axis=0) - points.min(axis=0))
    assert np.prod(2 * half) < 0.8 * aligned


@pytest.mark.parametrize("scene_name", ["default", "scenario1_kuka", "shelf_cell"])
def test_box_refined_bounds_stay_below_the_exact_distances(scene_name):
    """The separating-axis bounds of the geometries' oriented bounding boxes are lower
    bounds of coal's distance for every separated pair (and <= 0 for every touching one),
    never looser than the sphere bounds, and tighter on average; a threshold leaves the
    pairs at or above it alone."""
    import pinocchio as pin

    from urplanner_core.scene.scene import load_scene
    from urplanner_core.verify import new_exact_clearance

    scene = load_scene(scene_name)
    checker = new_exact_clearance(scene)
    rng = np.random.default_rng(8)
    q = rng.uniform(scene.robot.lower, scene.robot.upper, (60, scene.robot.dof))
    q_model = checker._to_model_q(q)
    frames = checker._geometry_frames(q_model)
    spheres = checker._lower_bounds(q_model, frames)
    refined = spheres.copy()
    checker._refine(refined, math.inf, frames)
    partly = spheres.copy()
    checker._refine(partly, 0.05, frames)
    assert np.all(refined >= spheres)
    assert refined.mean() > spheres.mean() + 0.005
    np.testing.assert_array_equal(partly[spheres >= 0.05], spheres[spheres >= 0.05])
    assert np.all(partly[spheres < 0.05] >= np.minimum(refined[spheres < 0.05], 0.05))
    data, gdata = checker._scratch()
    check = checker._pair_check()
    flat = refined.reshape(len(q), -1)
    for k in range(len(q)):
        pin.updateGeometryPlacements(
            checker.model, data, checker.geometry_model, gdata, q_model[k]
        )
        check.placed(gdata)
        exact = np.array([check.distance(j) for j in range(flat.shape[1])])
        separated = exact > 0.0
        assert np.all(flat[k][separated] <= exact[separated] + 1e-9)
        assert np.all(flat[k][~separated] <= 0.0)


@pytest.mark.parametrize(
    "shape",
    [
        coal.Sphere(0.07),
        coal.Cylinder(0.06, 0.3),
        coal.Capsule(0.05, 0.2),
        coal.Box(0.1, 0.2, 0.3),
    ],
    ids=["sphere", "cylinder", "capsule", "box"],
)
def test_support_points_bound_and_attain_the_shape(shape):
    """The support of each shape kind along a direction is the largest projection of its
    surface (sampled by coal's own distance to far points) and is attained by the point
    returned, which lies on the shape."""
    from urplanner_core.clearance import _support_data, _support_point

    kind, params, points, counts = _support_data([shape])
    rng = np.random.default_rng(4)
    request, result = coal.DistanceRequest(), coal.DistanceResult()
    for d in rng.normal(size=(20, 3)):
        d /= np.linalg.norm(d)
        h, *x = _support_point(int(kind[0]), params[0], points[0], int(counts[0]), *d)
        x = np.array(x)
        # A far plane normal to d: the shape's distance to it is 10 - h.
        far = coal.Box(100.0, 100.0, 1e-3)
        rot = pin.Quaternion.FromTwoVectors(np.array([0.0, 0.0, 1.0]), d).matrix()
        result.clear()
        coal.distance(
            shape, coal.Transform3s(), far, coal.Transform3s(rot, 10.0 * d), request, result
        )
        assert result.min_distance == pytest.approx(10.0 - 5e-4 - h, abs=1e-6)
        assert float(np.dot(x, d)) == pytest.approx(h, abs=1e-9)
        result.clear()
        coal.distance(
            shape, coal.Transform3s(), coal.Sphere(1e-9), coal.Transform3s(np.eye(3), np.array(x)),
            request, result,
        )  # fmt: skip
        assert abs(result.min_distance) < 1e-6  # on the surface


@pytest.mark.parametrize("mode", ["panda meshes + held box", "iiwa primitives", "capsules"])
def test_support_refined_bounds_are_lower_bounds_and_tight(mode):
    """The projection-gap bounds (the shapes' own support functions) stay below coal's
    signed distance of every pair, separated or touching, and are within a micrometre of it
    for most pairs near a box; min_clearance, pruned by them, still finds check_path's
    minimum."""
    rng = np.random.default_rng(12)
    centers = rng.uniform([-0.8, -0.8, 0.1], [0.8, 0.8, 1.2], (8, 3))
    rotations = np.array([rot_z(a) for a in rng.uniform(-np.pi, np.pi, 8)])
    obstacles = boxes(centers, rng.uniform(0.03, 0.25, (8, 3)), rotations)
    if mode == "panda meshes + held box":
        hold = np.eye(4)
        hold[2, 3] = 0.1
        checker = ExactClearance(
            PANDA_URDF, [ROBOTS], PANDA_JOINTS, PANDA_FINGERS, np.eye(4), obstacles,
            attached=[("part", "panda_hand", hold, np.array([0.03, 0.04, 0.05]))],
        )  # fmt: skip
    elif mode == "iiwa primitives":
        checker = ExactClearance(IIWA_URDF, [ROBOTS], IIWA_JOINTS, {}, np.eye(4), obstacles)
    else:
        capsules = [
            ("iiwa_link_2", np.zeros(3), np.array([0.0, 0.0, 0.2]), 0.07),
            ("iiwa_link_4", np.zeros(3), np.array([0.0, 0.2, 0.0]), 0.07),
            ("iiwa_link_7", np.zeros(3), np.zeros(3), 0.06),  # a sphere
        ]
        checker = ExactClearance(
            IIWA_URDF, [ROBOTS], IIWA_JOINTS, {}, np.eye(4), obstacles, capsules=capsules,
            ignore_links=(),
        )  # fmt: skip
    lower, upper = checker.model.lowerPositionLimit, checker.model.upperPositionLimit
    q = rng.uniform(lower[checker._q_index], upper[checker._q_index], (80, checker.dof))
    q_model = checker._to_model_q(q)
    frames = checker._geometry_frames(q_model)
    bounds = checker._lower_bounds(q_model, frames)
    checker._refine(bounds, math.inf, frames)
    data, gdata = checker._scratch()
    check = checker._pair_check()
    flat = bounds.reshape(len(q), -1)
    slack = []
    for k in range(len(q)):
        pin.updateGeometryPlacements(
            checker.model, data, checker.geometry_model, gdata, q_model[k]
        )
        check.placed(gdata)
        exact = np.array([check.distance(j) for j in range(flat.shape[1])])
        assert np.all(flat[k] <= exact + 1e-9)
        near = (exact > 0.0) & (exact < 0.3)
        slack.extend(exact[near] - flat[k][near])
    assert len(slack) > 50
    assert np.median(slack) < 1e-6
    for a, b in zip(q[:-1:8], q[1::8], strict=True):
        path = np.stack([a, b])
        full, fast = checker.check_path(path, 0.05), checker.min_clearance(path, 0.05)
        assert fast.min_distance == pytest.approx(full.min_distance, abs=1e-12)
        assert (fast.link, fast.obstacle) == (full.link, full.obstacle)
