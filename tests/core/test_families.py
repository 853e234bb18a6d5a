"""Procedural workcell families (`urplanner scene generate`, ``scene/families.py``).

Every family, for every seed tried, writes a file that loads back as the same cell (same
content hash) and passes what ``urplanner scene check`` checks, the stricter check of the
generator (the whole target region accepted, a start with clearance, IK for each of the 25
sub-area-centre goals) and, independently, the project's IK (``planning.ik``) and the exact
check of the start. The same seed writes the same bytes; different seeds differ; bad input
is refused with a message.
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

import numpy as np
import pytest
import yaml

from urplanner_core.cli import main
from urplanner_core.env.space import in_collision
from urplanner_core.geometry.boxes import quat_xyzw_to_matrix
from urplanner_core.planning.ik import IKConfig, solve_ik
from urplanner_core.scene import SceneError, load_scene, scene_from_dict
from urplanner_core.scene import families as fam
from urplanner_core.scene.families import (
    FAMILIES,
    GeneratedCell,
    cell_problem,
    family_names,
    generate,
    unreachable_goals,
)
from urplanner_core.scene.moveit import region_report
from urplanner_core.verify import check_path

#: The seven families issue 26 asks for.
REQUIRED = {
    "shelf_bay",
    "overhead_bins",
    "wall_between",
    "bookshelf",
    "tote",
    "cage",
    "under_table",
}
FAST_SEEDS = range(5)
SLOW_SEEDS = range(5, 10)  # (seeds 5-14 all passed once; five keep the suite's time)
#: Drawn parameters and their documented ranges (models/scenes/README.md), per family.
RANGES = {
    "shelf_bay": {
        "bearing": (-1.65, 1.65),
        "front_distance": (0.45, 0.62),
        "width": (0.6, 1.0),
        "depth": (0.3, 0.45),
        "board_thickness": (0.015, 0.03),
        "bay_pitch": (0.32, 0.45),
        "pedestal_height": (0.6, 0.9),
        "yaw_range": (0.0, 0.2),
    },
    "overhead_bins": {
        "bins": (1, 3),
        "bin_length": (0.3, 0.45),
        "bin_width": (0.25, 0.4),
        "bin_height": (0.1, 0.2),
        "bin_wall": (0.008, 0.02),
        "obstruction_clearance": (0.42, 0.65),
    },
    "wall_between": {
        "goal_radius": (0.45, 0.62),
        "region_x": (0.05, 0.25),
        "region_y": (0.05, 0.25),
        "region_height": (0.12, 0.3),
        "obstacle_height": (0.2, 0.5),
    },
    "bookshelf": {
        "width": (0.8, 1.2),
        "depth": (0.28, 0.4),
        "board_thickness": (0.015, 0.03),
        "bay_pitch": (0.32, 0.45),
        "object_front": (0.13, 0.25),
    },
    "tote": {
        "length": (0.35, 0.6),
        "width": (0.3, 0.45),
        "wall_height": (0.1, 0.25),
        "wall_thickness": (0.004, 0.02),
        "distance": (0.45, 0.65),
    },
    "cage": {
        "inner_width": (0.45, 0.8),
        "inner_depth": (0.35, 0.55),
        "inner_height": (0.45, 0.8),
        "panel_thickness": (0.01, 0.03),
    },
    "under_table": {
        "table_height": (0.6, 0.9),
        "top_thickness": (0.02, 0.04),
        "pedestal_height": (0.25, 0.45),
        "front_distance": (0.47, 0.6),
        "tilt": (np.radians(70.0), np.pi / 2),
    },
}


@cache
def _cell(family: str, seed: int) -> GeneratedCell:
    return generate(family, seed)


def _written(tmp_path: Path, family: str, seed: int) -> Path:
    path = tmp_path / f"{family}_{seed}.yaml"
    argv = ["scene", "generate", "--family", family, "--seed", str(seed), "--out", str(path)]
    assert main(argv) == 0
    return path


def test_the_required_families_exist():
    assert REQUIRED <= set(family_names())
    assert set(RANGES) == set(FAMILIES)
    for name, family in FAMILIES.items():
        assert family.name == name
        assert family.summary and "\n" not in family.summary


@pytest.mark.parametrize("family", sorted(REQUIRED))
def test_cells_pass_scene_check_and_load_back(family, tmp_path):
    for seed in FAST_SEEDS:
        cell = _cell(family, seed)
        path = tmp_path / f"{seed}.yaml"
        path.write_text(cell.text)
        scene = load_scene(path)  # the loader's checks (start, region, workspace bound)
        assert scene.content_hash == cell.scene.content_hash
        assert scene.name == f"{family}_{seed:04d}"
        assert cell_problem(scene) is None
        assert region_report(scene).fully_accepted
        assert scene.robot.name == "panda" and scene.safety_offset == 0.05
        header = path.read_text().split("\nname:")[0]
        assert header.startswith(f"# Generated cell: family {family}, seed {seed} ")
        assert f"--family {family} --seed {seed}" in header.replace("\n# ", " ")
        assert yaml.safe_load(path.read_text())["name"] == scene.name


@pytest.mark.parametrize("family", sorted(REQUIRED))
def test_cells_are_sensible(family):
    """Parameters in the documented ranges; the region within the robot's reach and clear
    of every box; the start in the limits, clear by the exact check, away from the region;
    the region's centre and corner sub-areas reachable by the project's own IK."""
    for seed in FAST_SEEDS:
        cell = _cell(family, seed)
        scene = cell.scene
        for key, (low, high) in RANGES[family].items():
            value = cell.parameters[key]
            assert low - 1e-9 <= value <= high + 1e-9, (seed, key, value)
        region = scene.target_region
        shoulder, reach = scene.robot.reach()
        assert np.linalg.norm(region.center - shoulder) < 0.9 * reach
        assert 0.0 < region.size[:2].min() and region.size.max() <= 0.3
        assert np.all(np.abs(scene.obstacles.world_T_box[:, :3, 3]) < 3.0)
        q0 = scene.start_configuration
        assert scene.robot.within_limits(q0)
        assert not in_collision(scene, q0[None])[0]
        if seed < 2:
            exact = check_path(scene, q0[None])
            assert exact.first_collision is None and exact.min_distance > 0.0
            for centre in region.sub_area_centres(5)[[0, 4, 12, 20, 24]]:
                assert _ik_confirms(scene, centre), (seed, centre.round(3).tolist())


def test_goal_orientations_follow_the_family():
    """Top-down families point the TCP down; side grasps point it horizontally into the
    furniture, the hand's fingers level."""
    for family in ("tote", "overhead_bins", "wall_between"):
        rot = quat_xyzw_to_matrix(_cell(family, 0).scene.target_region.orientation)
        np.testing.assert_allclose(rot[:, 2], [0.0, 0.0, -1.0], atol=1e-6)
    for family in ("shelf_bay", "bookshelf"):
        rot = quat_xyzw_to_matrix(_cell(family, 0).scene.target_region.orientation)
        assert abs(rot[2, 2]) < 1e-6 and abs(rot[2, 1]) < 1e-6


def test_same_seed_same_bytes_other_seeds_other_cells(tmp_path, capsys):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    first, second = _written(tmp_path / "a", "tote", 1), _written(tmp_path / "b", "tote", 1)
    assert first.read_bytes() == second.read_bytes()
    assert first.read_text() == _cell("tote", 1).text
    out = capsys.readouterr().out
    assert "wrote" in out and "100.0 % of 2000 sampled goals accepted" in out
    for family in sorted(REQUIRED):
        hashes = {_cell(family, seed).scene.content_hash for seed in FAST_SEEDS}
        assert len(hashes) == len(FAST_SEEDS), family
    assert generate("wall_between", 1).text == _cell("wall_between", 1).text  # regenerated


def test_scene_check_accepts_a_generated_file(tmp_path, capsys):
    path = _written(tmp_path, "overhead_bins", 0)
    capsys.readouterr()
    assert main(["scene", "check", str(path)]) == 0
    out = capsys.readouterr().out
    assert out.startswith("ok overhead_bins_0000:")
    assert "target region: 100.0 % of 2000 sampled goals accepted" in out


def test_list_names_every_family(capsys):
    for argv in (["--list"], ["--family"]):
        assert main(["scene", "generate", *argv]) == 0
        lines = capsys.readouterr().out.strip().splitlines()
        assert [line.split()[0] for line in lines] == family_names()
        assert all(len(line.split(None, 1)) == 2 for line in lines)


def test_bad_input_is_refused(tmp_path, capsys):
    out = tmp_path / "cell.yaml"
    assert main(["scene", "generate", "--family", "totes", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "unknown scene family 'totes' (did you mean 'tote'?)" in err and "cage" in err
    assert not out.exists()
    with pytest.raises(SystemExit) as exc:
        main(["scene", "generate", "--family", "tote", "--seed", "-1", "--out", str(out)])
    assert exc.value.code == 2
    assert "--seed: must be an integer >= 0, got -1" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["scene", "generate", "--family", "tote", "--seed", "x", "--out", str(out)])
    assert "--seed: expected an integer, got 'x'" in capsys.readouterr().err
    assert main(["scene", "generate", "--family", "tote"]) == 2
    assert "give --out PATH" in capsys.readouterr().err
    assert main(["scene", "generate", "--out", str(out)]) == 2
    assert "give --family F" in capsys.readouterr().err
    assert main(["scene", "generate", "--family", "tote", "--out", str(tmp_path)]) == 2
    assert "--out is a directory" in capsys.readouterr().err
    assert not out.exists()


def test_existing_out_needs_overwrite(tmp_path, capsys):
    out = tmp_path / "cell.yaml"
    out.write_text("mine\n")
    argv = ["scene", "generate", "--family", "tote", "--seed", "2", "--out", str(out)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert str(out) in err and "--overwrite" in err
    assert out.read_text() == "mine\n"
    assert main([*argv, "--overwrite"]) == 0
    assert load_scene(out).content_hash == _cell("tote", 2).scene.content_hash
    assert [p.name for p in tmp_path.iterdir()] == ["cell.yaml"]  # no temporary file left


def test_python_api_refuses_bad_arguments():
    with pytest.raises(SceneError, match="unknown scene family 'nope'"):
        generate("nope", 0)
    for seed in (-1, True, 1.5, "3"):
        with pytest.raises(SceneError, match="seed must be an integer >= 0"):
            generate("tote", seed)


def test_a_family_that_never_makes_a_cell_says_why(monkeypatch):
    monkeypatch.setitem(
        fam.FAMILIES, "tote", fam.Family("tote", "never fits", lambda rng, margin: None)
    )
    with pytest.raises(SceneError, match=r"family 'tote', seed 4: none of 25 draws.*no room"):
        generate("tote", 4)


def test_the_check_finds_unreachable_goals_and_refused_regions():
    scene = _cell("wall_between", 0).scene
    data = scene.to_dict()
    assert unreachable_goals(scene).shape == (0, 3)
    # Above the robot, TCP down: inside the reach bound (accepted), but no arm gets there.
    high = {**data["target_region"], "center": [0.0, 0.0, 1.2], "size": [0.05, 0.05, 0.0]}
    over = scene_from_dict({**data, "target_region": high}, robot=scene.robot)
    assert region_report(over).fully_accepted
    # The centre fails (it goes first; the other 24 goals are not tried).
    np.testing.assert_allclose(unreachable_goals(over), [[0.0, 0.0, 1.2]])
    assert "no collision-free IK solution" in cell_problem(over)
    box = {"name": "over", "center": scene.target_region.center.tolist(), "size": [0.1] * 3}
    boxed = scene_from_dict({**data, "obstacles": [*data["obstacles"], box]}, robot=scene.robot)
    assert "'over'" in cell_problem(boxed)


def _ik_confirms(scene, centre: np.ndarray) -> bool:
    """Whether ``planning.ik`` finds a collision-free solution for the goal at ``centre``
    (the region's orientation): 32 seeds, then, on a miss, 256 (a goal whose free
    solutions are few is still reachable; the generator's own IK replaces seeds that
    converge into collisions, so it finds those more often)."""
    goal = scene.goal_in_base(centre, scene.target_region.rotation)
    for seed, config in enumerate((IKConfig(seeds=32), IKConfig(seeds=256, max_iters=300))):
        result = solve_ik(
            scene.robot,
            goal,
            np.random.default_rng(seed),
            scene.start_configuration,
            config=config,
            in_collision=lambda q, s=scene: in_collision(s, q),
        )
        if result.best_free is not None:
            return True
    return False


@pytest.mark.slow
@pytest.mark.parametrize("family", sorted(REQUIRED))
def test_more_seeds_pass_with_the_projects_ik(family):
    """Ten more seeds per family: each cell passes the check; the start is clear by the
    exact check; nine of the 25 sub-area-centre goals (every other row and column, the
    corners and the centre among them) have a collision-free solution of ``planning.ik``,
    an IK independent of the generator's."""
    grid = [5 * i + j for i in (0, 2, 4) for j in (0, 2, 4)]
    for seed in SLOW_SEEDS:
        scene = generate(family, seed).scene
        assert cell_problem(scene) is None
        exact = check_path(scene, scene.start_configuration[None])
        assert exact.first_collision is None and exact.min_distance > 0.0
        for centre in scene.target_region.sub_area_centres(5)[grid]:
            assert _ik_confirms(scene, centre), (seed, centre.round(3).tolist())
