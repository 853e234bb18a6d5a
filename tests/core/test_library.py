"""Policy library: containment edge cases, applicability, retrieval order, the manifest,
obstacle updates (all or nothing) and the live planner's atomic scene swap."""

from __future__ import annotations

import threading

import numpy as np
import pytest
import yaml

from urplanner_core.agents.agent import ActorCriticAgent
from urplanner_core.agents.config import algorithm_config
from urplanner_core.agents.policy import save_policy
from urplanner_core.env.reach_env import EnvConfig, ReachEnv
from urplanner_core.geometry.boxes import Boxes
from urplanner_core.library.library import LibraryError, PolicyLibrary
from urplanner_core.library.live import LivePlanner
from urplanner_core.library.occupancy import containment, uncovered
from urplanner_core.library.updates import ObstacleUpdate, SceneUpdateError, apply_updates
from urplanner_core.planning.pipeline import PipelineConfig, PlanningRequest
from urplanner_core.scene.scene import load_scene, scene_from_dict
from urplanner_core.verify import check_path

QUARTER_Z = [0.0, 0.0, np.sin(np.pi / 8), np.cos(np.pi / 8)]  # 45° about z


def _box(center, size, quat=None, name="b"):
    return Boxes.from_center_size([name], [center], [size], None if quat is None else [quat])


# -- containment -------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("inner", "expected"),
    [
        (_box([0, 0, 0], [0.2, 0.2, 0.2]), True),  # well inside
        (_box([0.4, 0, 0], [0.2, 0.2, 0.2]), True),  # flush with the +x face (touching)
        (_box([0, 0, 0], [1.0, 1.0, 1.0]), True),  # the same box
        (_box([0.6, 0, 0], [0.2, 0.2, 0.2]), False),  # touching from outside
        (_box([0.45, 0, 0], [0.2, 0.2, 0.2]), False),  # partly outside
        (_box([0, 0, 0], [1.0, 1.0, 1.0 + 1e-4]), False),  # 50 µm too tall
        (_box([0, 0, 0], [0.6, 0.6, 0.2], QUARTER_Z), True),  # rotated, corners inside
        (_box([0, 0, 0], [0.8, 0.8, 0.2], QUARTER_Z), False),  # rotated, corners poke out
    ],
)
def test_containment_edge_cases(inner, expected):
    outer = _box([0, 0, 0], [1.0, 1.0, 1.0])
    assert bool(containment(inner, outer)[0, 0]) is expected


def test_rotated_occupancy_and_single_box_rule():
    # An axis-aligned cube inside a rotated one only if its corners are.
    rotated = _box([0, 0, 0], [1.0, 1.0, 1.0], QUARTER_Z)
    assert containment(_box([0, 0, 0], [0.7, 0.7, 0.5]), rotated)[0, 0]
    assert not containment(_box([0, 0, 0], [0.75, 0.75, 0.5]), rotated)[0, 0]
    # Two adjacent occupancy boxes: a box across both is in their union but in neither.
    pair = Boxes.from_center_size(["l", "r"], [[-0.5, 0, 0], [0.5, 0, 0]], [[1, 1, 1]] * 2)
    across = _box([0, 0, 0], [0.2, 0.2, 0.2], name="across")
    assert uncovered(across, pair) == ["across"]
    assert uncovered(_box([0.5, 0, 0], [0.2, 0.2, 0.2]), pair) == []


# -- library fixtures --------------------------------------------------------------------


@pytest.fixture(scope="module")
def scene():
    return load_scene("default")


def _with(scene, extra, name, region=None, safety_offset=None):
    """``scene`` with extra obstacles (dicts), optionally another target region / a_o."""
    data = scene.to_dict()
    data["obstacles"] = data["obstacles"] + extra
    if region is not None:
        data["target_region"] = {**data["target_region"], **region}
    if safety_offset is not None:
        data["safety_offset"] = safety_offset
    return scene_from_dict(data, scene.source, name=name, robot=scene.robot)


def _policy(scene, path):
    env = ReachEnv(scene, EnvConfig(), np.random.default_rng(0))
    offset, scale = env.observation_normalization()
    config = algorithm_config("ape2", 1, hidden=(16,))
    agent = ActorCriticAgent(env.obs_dim, env.action_dim, config, 0, offset, scale)
    return save_policy(path, agent, scene, EnvConfig(), env.max_joint_step)


BLOCK = {"name": "block", "center": [0.3, 0.45, 0.15], "size": [0.2, 0.2, 0.3]}
BIG_BLOCK = {"name": "big_block", "center": [0.3, 0.45, 0.2], "size": [0.3, 0.3, 0.4]}


@pytest.fixture(scope="module")
def library(scene, tmp_path_factory):
    """Entries: ``tight`` (default + block), ``loose`` (default + a larger block around it),
    ``elsewhere`` (default + block, target region moved 30 cm)."""
    root = tmp_path_factory.mktemp("library")
    lib = PolicyLibrary.load(root, create=True)
    cells = {
        "tight": _with(scene, [BLOCK], "tight"),
        "loose": _with(scene, [BIG_BLOCK], "loose"),
        "elsewhere": _with(scene, [BLOCK], "elsewhere", {"center": [0.55, 0.0, 0.52]}),
    }
    for name, cell in cells.items():
        lib.add(name, _policy(cell, root / "src" / f"{name}.pt"), cell)
    return lib


def _goal(scene, offset=(0.0, 0.0, 0.0), rot=None):
    region = scene.target_region
    return scene.goal_in_base(
        region.center + np.asarray(offset), region.rotation if rot is None else rot
    )


# -- applicability and retrieval ----------------------------------------------------------


def test_retrieval_picks_tightest_applicable(scene, library):
    small = {"name": "new_box", "center": [0.3, 0.45, 0.1], "size": [0.1, 0.1, 0.1]}
    current = _with(scene, [small], "current")
    best, judged = library.retrieve(current, _goal(current))
    assert best is not None and best.name == "tight"
    assert [j.entry.name for j in judged if j.applies] == ["tight", "loose"]
    assert "outside the target region" in next(j for j in judged if not j.applies).reason


def test_box_only_the_loose_entry_covers(scene, library):
    # Inside big_block, but 5 cm above block: only ``loose`` covers it.
    box = {"name": "tall", "center": [0.3, 0.45, 0.3], "size": [0.1, 0.1, 0.1]}
    best, judged = library.retrieve(_with(scene, [box], "c"), _goal(scene))
    assert best.name == "loose"
    tight = next(j for j in judged if j.entry.name == "tight")
    assert not tight.applies and "'tall' outside its occupancy" in tight.reason


def test_no_entry_for_a_box_outside_every_occupancy(scene, library):
    box = {"name": "stray", "center": [0.0, 0.5, 0.3], "size": [0.1, 0.1, 0.1]}
    best, judged = library.retrieve(_with(scene, [box], "c"), _goal(scene))
    assert best is None and len(judged) == 3 and not any(j.applies for j in judged)


def test_target_space_edges(scene, library):
    entry = next(e for e in library.entries if e.name == "tight")
    half = scene.target_region.size / 2 + entry.goal_margin
    inside = _goal(scene, (half[0] - 1e-4, 0.0, 0.0))
    outside = _goal(scene, (half[0] + 1e-3, 0.0, 0.0))
    assert entry.goal_refusal(scene, inside) is None
    assert "along x" in entry.goal_refusal(scene, outside)
    # The range's edge: 0.005 rad beyond the yaw range is within the slack, 0.05 rad is not.
    edge = float(scene.target_region.orientation_range[2])
    for angle, ok in ((edge + 0.005, True), (edge + 0.05, False)):
        c, s = np.cos(angle), np.sin(angle)
        yaw = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        refusal = entry.goal_refusal(scene, _goal(scene, rot=scene.target_region.rotation @ yaw))
        assert (refusal is None) is ok


def test_safety_offset_enters_through_the_expansion(scene, library):
    # The training obstacles themselves, but a larger a_o now: every expanded box pokes
    # out of its training box by 1 cm, so no entry applies.
    current = _with(scene, [BLOCK], "c", safety_offset=scene.safety_offset + 0.01)
    best, judged = library.retrieve(current, _goal(current))
    assert best is None
    assert "'table'" in next(j for j in judged if j.entry.name == "tight").reason
    # A smaller a_o: everything fits again.
    current = _with(scene, [BLOCK], "c", safety_offset=scene.safety_offset - 0.01)
    assert library.retrieve(current, _goal(current))[0].name == "tight"


def test_other_robot_never_applies(library):
    kuka = load_scene("scenario1_kuka")
    region = kuka.target_region
    best, judged = library.retrieve(kuka, kuka.goal_in_base(region.center, region.rotation))
    assert best is None and all("trained for robot" in j.reason for j in judged)


# -- manifest ------------------------------------------------------------------------------


def test_manifest_round_trip_and_corruption(library, tmp_path):
    again = PolicyLibrary.load(library.root)
    assert again.names() == ["tight", "loose", "elsewhere"]
    data = yaml.safe_load((library.root / "library.yaml").read_text())
    assert data["entries"][0]["occupancy"][-1] == "block"
    # A manifest whose scene hash disagrees with the scene file is refused.
    data["entries"][0]["scene_hash"] = "0" * 64
    (tmp_path / "library.yaml").write_text(yaml.safe_dump(data))
    for name in ("tight", "loose", "elsewhere"):
        for ext in ("pt", "yaml"):
            (tmp_path / f"{name}.{ext}").write_bytes((library.root / f"{name}.{ext}").read_bytes())
    with pytest.raises(LibraryError, match="scene_hash does not match"):
        PolicyLibrary.load(tmp_path)
    (tmp_path / "library.yaml").write_text("format: something-else\n")
    with pytest.raises(LibraryError, match="not a policy library manifest"):
        PolicyLibrary.load(tmp_path)


def test_add_refuses_a_policy_of_another_scene(scene, library, tmp_path):
    before = (library.root / "library.yaml").read_text()
    other = _with(scene, [BLOCK], "other", {"center": [0.5, 0.1, 0.3]})
    with pytest.raises(LibraryError, match="trained for scene"):
        library.add("bad", library.root / "tight.pt", other)
    assert (library.root / "library.yaml").read_text() == before
    assert not (library.root / "bad.pt").exists()


# -- obstacle updates ------------------------------------------------------------------------


def test_updates_add_move_remove_and_cylinder(scene):
    updated = apply_updates(
        scene,
        [
            ObstacleUpdate("add", "crate", "box", (0.1, 0.2, 0.3), (0.3, 0.4, 0.2)),
            ObstacleUpdate("add", "post", "cylinder", (0.4, 0.05), (0.2, -0.4, 0.2)),
            ObstacleUpdate("move", "crate", position=(0.3, 0.45, 0.2)),
            ObstacleUpdate("remove", "bin_left"),
        ],
    )
    names = updated.obstacles.names
    assert "bin_left" not in names and names[-2:] == ("crate", "post")
    crate, post = names.index("crate"), names.index("post")
    np.testing.assert_allclose(updated.obstacles.half_extents[crate], [0.05, 0.1, 0.15])
    np.testing.assert_allclose(updated.obstacles.world_T_box[crate][:3, 3], [0.3, 0.45, 0.2])
    np.testing.assert_allclose(updated.obstacles.half_extents[post], [0.05, 0.05, 0.2])
    assert scene.obstacles.count == 5  # the original is unchanged


@pytest.mark.parametrize(
    ("update", "match"),
    [
        (ObstacleUpdate("add", "x", "box", (0.1, float("nan"), 0.1)), "NaN"),
        (ObstacleUpdate("add", "x", "box", (0.1, 0.0, 0.1)), "must be > 0"),
        (ObstacleUpdate("add", "x", "box", (0.1, 0.1)), "needs 3 dimensions"),
        (ObstacleUpdate("add", "x", "sphere", (0.1,)), "not supported"),
        (ObstacleUpdate("add", "x", "box", (0.1,) * 3, orientation=(0, 0, 0, 2)), "norm"),
        (ObstacleUpdate("move", "x", position=(float("inf"), 0, 0)), "no obstacle"),
        (ObstacleUpdate("move", "table", position=(float("inf"), 0, 0)), "NaN or inf"),
        (ObstacleUpdate("remove", "nothing_here"), "no obstacle of that name"),
        (ObstacleUpdate("paint", "table"), "unknown operation"),
        (ObstacleUpdate("add", " ", "box", (0.1,) * 3), "non-empty name"),
    ],
)
def test_refused_updates_change_nothing(scene, update, match):
    planner = LivePlanner(scene, None, PipelineConfig(retries=0))
    good = ObstacleUpdate("add", "fine", "box", (0.1, 0.1, 0.1), (0.3, 0.5, 0.3))
    with pytest.raises(SceneUpdateError, match=match):
        planner.update([good, update])  # the good one is not applied either
    assert planner.version == 0 and planner.scene is scene


# -- live planner --------------------------------------------------------------------------


def test_one_routing_rule_for_the_live_planner_and_the_worker_pool(scene, library):
    """A named policy, a policy trained for the scene, or no library: the live scene's own
    pipeline answers (and, before any update, a worker built from the same arguments may);
    otherwise the library retrieves, which the workers cannot."""
    with_library = LivePlanner(scene, None, PipelineConfig(retries=0), library=library)
    assert with_library.pipeline.default_policy is None
    assert not with_library.route("").direct and not with_library.route("").poolable
    assert with_library.route("tight").direct and with_library.route("tight").poolable
    alone = LivePlanner(scene, None, PipelineConfig(retries=0))
    assert alone.route("").direct and alone.route("").poolable
    alone.update([ObstacleUpdate("add", "crate", "box", (0.05,) * 3, (0.3, 0.5, 0.3))])
    route = alone.route("")
    assert route.direct and not route.poolable and route.state.version == 1


def test_live_update_retrieval_and_exact_check(scene, library):
    planner = LivePlanner(scene, None, PipelineConfig(retries=0), library=library)
    box = ObstacleUpdate("add", "new_box", "box", (0.1, 0.1, 0.1), (0.3, 0.45, 0.1))
    result = planner.update([box])
    assert result.version == 1 and result.obstacles == 6
    # A generous timeout: the request takes ~0.5 s here, but a fresh clone's loaded test run
    # once spent all of 20 s in it (the learned stages' 2 s, then the fallback's IK and
    # search) and answered TIMED_OUT; what is tested is the retrieval and the fallback.
    request = PlanningRequest(_goal(scene), scene.start_configuration, timeout=120.0)
    response = planner.plan(request, np.random.default_rng(0))
    assert "sub-policy 'tight' retrieved" in response.message
    assert "[scene version 1]" in response.message
    assert response.success, response.message  # the untrained policy fails: the fallback
    assert response.used_fallback and "answered by the fallback" in response.message
    # Verified against the updated scene's real boxes, new box included.
    assert check_path(planner.scene, response.path.positions).min_distance > 0.0
    stray = ObstacleUpdate("add", "stray", "box", (0.1, 0.1, 0.1), (0.0, 0.5, 0.4))
    planner.update([stray])
    response = planner.plan(request, np.random.default_rng(0))
    assert "no sub-policy applies" in response.message and response.policy_used == "rrtconnect"


def test_request_during_update_sees_old_or_new_scene(scene, library, monkeypatch):
    """A request that starts while an update builds its state plans (and is verified) in the
    old scene; the update swaps the whole state at once; the next request plans in the new
    one."""
    from urplanner_core.planning import pipeline as pipeline_module

    cls = pipeline_module.PlanningPipeline
    planner = LivePlanner(scene, None, PipelineConfig(retries=0), library=library)
    seen: list[tuple[str, ...]] = []
    building, release = threading.Event(), threading.Event()
    original_warm_up, original_plan = cls.warm_up, cls.plan

    def slow_warm_up(self):
        building.set()
        release.wait(30)
        return original_warm_up(self)

    def recording_plan(self, request, rng=None):
        seen.append(self.scene.obstacles.names)
        return original_plan(self, request, rng)

    monkeypatch.setattr(cls, "warm_up", slow_warm_up)
    monkeypatch.setattr(cls, "plan", recording_plan)
    box = ObstacleUpdate("add", "stray", "box", (0.1, 0.1, 0.1), (0.0, 0.5, 0.4))
    updater = threading.Thread(target=planner.update, args=([box],))
    updater.start()
    assert building.wait(30)
    request = PlanningRequest(_goal(scene), scene.start_configuration, timeout=20.0)
    during = planner.plan(request, np.random.default_rng(0))
    release.set()
    updater.join(30)
    assert seen == [scene.obstacles.names] and "[scene version 0]" in during.message
    assert "sub-policy 'tight' retrieved" in during.message  # retrieval: the old scene too
    assert planner.version == 1 and "stray" in planner.scene.obstacles.names
    after = planner.plan(request, np.random.default_rng(0))
    assert seen[-1] == planner.scene.obstacles.names and "[scene version 1]" in after.message
    assert "no sub-policy applies" in after.message


# -- CLI -----------------------------------------------------------------------------------


def test_cli_list_check_and_errors(library, tmp_path, capsys):
    from urplanner_core.cli import main

    assert main(["library", "list", str(library.root)]) == 0
    assert "3 sub-policies" in capsys.readouterr().out
    # The default scene, its target centre: 'tight' (default + block) is the tightest.
    code = main(
        [
            "library",
            "check",
            str(library.root),
            "--scene",
            "default",
            "--goal",
            "0.55",
            "0",
            "0.22",
        ]
    )
    out = capsys.readouterr().out
    assert code == 0 and "retrieved: tight" in out and "elsewhere: goal is" in out
    code = main(
        ["library", "check", str(library.root), "--scene", "default", "--goal", "0", "0", "0.9"]
    )
    assert code == 1 and "retrieved: none" in capsys.readouterr().out
    assert main(["library", "list", str(tmp_path)]) == 2
    assert "not a policy library" in capsys.readouterr().err
    assert main(["library", "check", str(library.root), "--scene", "default"]) == 2
    assert "go together" in capsys.readouterr().err


def test_background_cell_holds_the_goal(scene, library, tmp_path):
    from urplanner_core.library.auto_train import SubPolicyTrainer

    trainer = SubPolicyTrainer(library, tmp_path)
    name, path = trainer._cell(scene, _goal(scene, (0.05, 0.0, 0.0)))
    cell = load_scene(path)
    np.testing.assert_allclose(cell.target_region.center, scene.target_region.center)
    assert name.startswith("auto_") and cell.content_hash == scene.content_hash  # same cell
    far = _goal(scene, (0.0, 0.3, 0.2))
    _, path = trainer._cell(scene, far)
    moved = load_scene(path)
    np.testing.assert_allclose(
        moved.target_region.center, scene.target_region.center + [0, 0.3, 0.2]
    )
    # The cell's own sub-policy would apply to that goal (same obstacles, goal inside).
    assert uncovered(scene.expanded_obstacles, moved.expanded_obstacles) == []


# -- what a manifest may name ------------------------------------------------------------


def _copy(library, folder):
    """The library's files and manifest copied into ``folder``; the manifest as data."""
    folder.mkdir(parents=True, exist_ok=True)
    for path in library.root.iterdir():
        if path.is_file():
            (folder / path.name).write_bytes(path.read_bytes())
    return yaml.safe_load((folder / "library.yaml").read_text())


def _default_policy_entry(tmp_path):
    """An entry naming the shipped default policy and scene by absolute paths."""
    from urplanner_core.robot.model import models_dir

    default = load_scene("default")
    return {
        "policy": str(models_dir() / "policies" / "default.pt"),
        "scene": str(models_dir() / "scenes" / "default.yaml"),
        "scene_hash": default.content_hash,
    }


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ("absolute", "'scene' /.*default.yaml is an absolute path"),
        ("dotdot", r"'policy' \.\./tight.pt resolves to .*, outside the library folder"),
        ("symlink", "'policy' link.pt resolves to .*outside.pt, outside the library folder"),
        ("no_hash", "'scene_hash' is required"),
        ("name", "'name' '../../../escape' is not a plain name"),
        ("shipped_scene_name", "'scene' default: no such file in the library folder"),
    ],
)
def test_manifest_entries_stay_inside_the_library(library, tmp_path, change, match):
    root = tmp_path / "lib"
    data = _copy(library, root)
    item = data["entries"][0]
    if change == "absolute":  # 'tight' serving the default scene's policy
        item.update(_default_policy_entry(tmp_path))
    elif change == "dotdot":
        (tmp_path / "tight.pt").write_bytes((root / "tight.pt").read_bytes())
        item["policy"] = "../tight.pt"
    elif change == "symlink":
        (tmp_path / "outside.pt").write_bytes((root / "tight.pt").read_bytes())
        (root / "link.pt").symlink_to(tmp_path / "outside.pt")
        item["policy"] = "link.pt"
    elif change == "no_hash":
        del item["scene_hash"]
    elif change == "name":
        item["name"] = "../../../escape"
    elif change == "shipped_scene_name":
        item["scene"] = "default"  # load_scene would fall back to models/scenes
    (root / "library.yaml").write_text(yaml.safe_dump(data, sort_keys=False))
    files = {p.name: p.read_bytes() for p in root.iterdir() if p.is_file()}
    with pytest.raises(LibraryError, match=match):
        PolicyLibrary.load(root)
    assert {p.name: p.read_bytes() for p in root.iterdir() if p.is_file()} == files


def test_entry_files_in_a_subfolder_or_linked_inside_are_kept(library, tmp_path):
    root = tmp_path / "lib"
    data = _copy(library, root)
    (root / "sub").mkdir()
    (root / "tight.pt").rename(root / "sub" / "tight.pt")
    (root / "loose_link.pt").symlink_to(root / "loose.pt")
    data["entries"][0]["policy"] = "sub/tight.pt"
    data["entries"][1]["policy"] = "loose_link.pt"
    (root / "library.yaml").write_text(yaml.safe_dump(data, sort_keys=False))
    copy = PolicyLibrary.load(root)
    assert copy.names() == ["tight", "loose", "elsewhere"]
    # Rewriting the manifest (another entry added) keeps the entries' own files.
    cell = copy.entries[2].scene
    copy.add("more", root / "elsewhere.pt", cell)
    again = yaml.safe_load((root / "library.yaml").read_text())
    assert [e["policy"] for e in again["entries"]][:2] == ["sub/tight.pt", "loose_link.pt"]
    assert PolicyLibrary.load(root).names() == ["tight", "loose", "elsewhere", "more"]


def test_a_file_is_not_a_library(library, tmp_path):
    manifest = library.root / "library.yaml"
    for create in (False, True):
        with pytest.raises(LibraryError, match="is a file, not a policy library folder"):
            PolicyLibrary.load(manifest, create=create)


def test_add_evicts_in_the_same_manifest_write(library, tmp_path):
    root = tmp_path / "lib"
    _copy(library, root)
    copy = PolicyLibrary.load(root)
    cell = copy.entries[0].scene
    before = (root / "library.yaml").read_bytes()
    with pytest.raises(LibraryError, match="cannot evict 'nothing'"):
        copy.add("new", root / "tight.pt", cell, evict=["nothing"])
    with pytest.raises(LibraryError, match="entry name 'a/b' is not a plain name"):
        copy.add("a/b", root / "tight.pt", cell)
    assert (root / "library.yaml").read_bytes() == before and not (root / "new.pt").exists()
    copy.add("new", root / "tight.pt", cell, evict=["loose"])
    assert copy.names() == ["tight", "elsewhere", "new"]
    assert PolicyLibrary.load(root).names() == copy.names()
    assert not (root / "loose.pt").exists() and not (root / "loose.yaml").exists()
