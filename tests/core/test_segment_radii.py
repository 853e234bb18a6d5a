"""Per-segment capsule radii: the spec key, the slab test and the compiled kernel with a
radius per segment, the start and goal rules, the fitted Panda and ``robot fit-radii``."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from urplanner_core.env import EnvConfig
from urplanner_core.env.reach_env import ReachEnv
from urplanner_core.geometry.boxes import Boxes
from urplanner_core.geometry.slab import segment_box_overlap
from urplanner_core.robot.model import RobotModelError, load_robot, load_robot_spec, models_dir
from urplanner_core.scene.scene import load_scene, start_collision


@pytest.fixture(scope="module")
def fitted():
    return load_robot("panda_fitted")


def test_the_fitted_panda_has_a_radius_per_segment_and_keeps_the_kinematics(fitted):
    panda = load_robot("panda")
    assert fitted.per_segment_radii and not panda.per_segment_radii
    assert fitted.segment_radii.shape == (panda.n_segments,)
    assert np.all(fitted.segment_radii <= panda.link_radius)
    assert fitted.max_radius == pytest.approx(fitted.segment_radii.max())
    assert np.all(fitted.radius_pad <= 0.0) and fitted.radius_pad.max() == 0.0
    np.testing.assert_array_equal(panda.radius_pad, np.zeros(panda.n_segments))
    q = np.random.default_rng(0).uniform(panda.lower, panda.upper, (5, panda.dof))
    for a, b in zip(panda.segment_points(q), fitted.segment_points(q), strict=True):
        np.testing.assert_allclose(a, b)


def test_a_bad_segment_radius_is_refused_naming_the_segment(tmp_path):
    spec = yaml.safe_load((models_dir() / "robots" / "panda" / "robot.yaml").read_text())
    spec["urdf"] = str(models_dir() / "robots" / spec["urdf"])
    spec["package_dirs"] = [str(models_dir() / "robots")]
    for bad, why in ((-0.01, "must be in"), ("wide", "must be a number"), (2.0, "must be in")):
        spec["segments"][3]["radius"] = bad
        path = tmp_path / "bad" / "robot.yaml"
        path.parent.mkdir(exist_ok=True)
        path.write_text(yaml.safe_dump(spec))
        with pytest.raises(RobotModelError, match=rf"segments\[3\].radius': {why}"):
            load_robot_spec(path)
    # A spec with one link_radius still loads (every segment gets it).
    del spec["segments"][3]["radius"]
    path.write_text(yaml.safe_dump(spec))
    robot = load_robot_spec(path)
    assert not robot.per_segment_radii and robot.max_radius == robot.link_radius


def test_the_slab_pad_shrinks_the_boxes_of_thinner_segments():
    box = Boxes.from_center_size(["b"], np.array([[0.0, 0.0, 0.0]]), np.array([[0.2] * 3]))
    # Two segments parallel to the box face x = 0.1, at x = 0.11 and 0.13 from its centre.
    p_start = np.array([[0.11, -0.05, 0.0], [0.13, -0.05, 0.0]])
    p_end = p_start + [0.0, 0.1, 0.0]
    grown = box.expanded(0.05)  # half extent 0.15 on x: both segments inside
    np.testing.assert_allclose(segment_box_overlap(p_start, p_end, grown)[:, 0], [0.1, 0.1])
    pad = np.array([0.0, -0.03])  # the second segment's radius is 3 cm smaller
    out = segment_box_overlap(p_start, p_end, grown, pad)[:, 0]
    np.testing.assert_allclose(out, [0.1, 0.0])
    with pytest.raises(ValueError, match="pad must be"):
        segment_box_overlap(p_start, p_end, grown, np.zeros(3))


def _fitted_scene(name: str = "default"):
    return load_scene(name).with_robot("panda_fitted")


def test_kernel_matches_numpy_with_per_segment_radii():
    scene = _fitted_scene("scenario3_panda_complex")
    env = ReachEnv(scene, EnvConfig(zeta=5.0), np.random.default_rng(0))
    rng = np.random.default_rng(1)
    robot = scene.robot
    q = robot.lower + rng.random((400, robot.dof)) * (robot.upper - robot.lower)
    goal = env.sample_goal()
    before = rng.random(len(q)) < 0.3
    compiled = env.evaluate(q, goal, before)
    reference = env.evaluate_numpy(q, goal, before)
    np.testing.assert_allclose(compiled.reward, reference.reward, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(compiled.collided, reference.collided)
    assert 0 < compiled.collided.mean() < 1
    # Thinner capsules collide less often than the single radius, never more.
    single = ReachEnv(load_scene("scenario3_panda_complex"), EnvConfig(zeta=5.0),
                      np.random.default_rng(0)).evaluate(q, goal, before)
    assert np.all(compiled.collided <= single.collided)
    assert compiled.collided.sum() < single.collided.sum()


def test_a_start_the_single_radius_refuses_is_accepted_with_fitted_radii():
    scene = load_scene("default")
    fitted = scene.with_robot("panda_fitted")
    q = scene.start_configuration
    p_start, p_end, _ = scene.robot.segment_points(q)
    # A box beside the forearm segment, 1.5 cm beyond the fitted radius + a_o but within
    # the single one (6.5 cm + a_o).
    k = int(np.argmin(fitted.robot.segment_radii))
    mid = 0.5 * (p_start[k] + p_end[k])
    axis = (p_end[k] - p_start[k]) / np.linalg.norm(p_end[k] - p_start[k])
    side = np.cross(axis, [0.0, 0.0, 1.0])
    side /= np.linalg.norm(side)
    gap = fitted.robot.segment_radii[k] + scene.safety_offset + 0.005
    half = 0.01
    centre = mid + side * (gap + half)
    world = scene.world_T_base[:3, :3] @ centre + scene.world_T_base[:3, 3]
    extra = Boxes.from_center_size(["probe"], world[None], np.array([[2 * half] * 3]))
    base = extra.transformed(scene.base_T_world)
    single = start_collision(scene, q, base.expanded(scene.robot.max_radius
                                                     + scene.safety_offset))
    assert single is not None and "probe" in single
    thin = start_collision(fitted, q, base.expanded(fitted.robot.max_radius
                                                    + fitted.safety_offset))
    if thin is not None:  # another, thicker segment may pass closer to the probe
        assert f"link segment {k} " not in thin
    # The goal rule's margin is the radius of the hand's segments plus a_o.
    assert fitted.goal_margin <= scene.goal_margin
    assert scene.goal_margin == pytest.approx(scene.robot.link_radius + scene.safety_offset)


def test_one_radius_scenes_keep_their_content_hash():
    scene = load_scene("default")
    fitted = scene.with_robot("panda_fitted")
    assert fitted.content_hash != scene.content_hash
    assert scene.segment_pad is None and fitted.segment_pad is not None


@pytest.mark.slow
def test_fit_radii_writes_a_spec_whose_capsules_hold_every_vertex(tmp_path, capsys):
    from urplanner_core.cli import main
    from urplanner_core.robot.radii import _distances, _Geometry, fit_radii

    out = tmp_path / "robots" / "panda_small"
    argv = ["robot", "fit-radii", "panda", "--out", str(out), "--configurations", "6"]
    assert main(argv) == 0
    robot = load_robot_spec(out / "robot.yaml")
    assert robot.name == "panda_small" and robot.per_segment_radii
    assert "inside" in capsys.readouterr().out
    # The written radii hold every vertex on the fit's own configurations.
    fit = fit_radii(load_robot("panda"), 6, 0)
    np.testing.assert_allclose(robot.segment_radii, np.round(fit.radii, 4))
    q = np.random.default_rng(0).uniform(robot.lower, robot.upper, (6, robot.dof))
    d = _distances(robot, _Geometry(robot), q)
    assert np.all(np.any(d <= robot.segment_radii + 1e-9, axis=1))
    assert fit.contained == 1.0 and fit.single <= load_robot("panda").link_radius
    assert main(argv) == 2  # exists: refused without --overwrite
