"""Bad inputs at every boundary: a clear refusal (the message, exit status 2), never a
traceback, and nothing changed on disk.

One section per class of issue 17: runs that lose data, inputs that are silently wrong,
inputs that used to end in a traceback. Each case checks the message and that the files
involved are byte for byte what they were (:func:`_snapshot`).
"""

from __future__ import annotations

import errno
import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from urplanner_core.agents.policy import PolicyError, load_policy
from urplanner_core.bags.analyze import analyze_bag
from urplanner_core.bags.writer import BagWriter
from urplanner_core.cli import main
from urplanner_core.scene.scene import SceneError, load_scene, scene_from_dict

REPO = Path(__file__).resolve().parents[2]
DEFAULT_SCENE = REPO / "models" / "scenes" / "default.yaml"
DEFAULT_POLICY = REPO / "models" / "policies" / "default.pt"
JOINTS = [f"panda_joint{i}" for i in range(1, 8)]
Q_START = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]
Q_GOAL = [0.3, -0.2, 0.0, -2.2, 0.0, 2.0, 0.8]
#: A tiny run: 4 episodes of 5 steps, a checkpoint after each.
RUN = ["--episodes", "4", "--max-steps", "5", "--critics", "1", "--checkpoint-every", "1"]


def _snapshot(root: Path) -> dict[str, bytes]:
    """Every file under ``root`` (relative path → bytes); ``{}`` if it does not exist."""
    if root.is_file():
        return {root.name: root.read_bytes()}
    if not root.exists():
        return {}
    return {str(p.relative_to(root)): p.read_bytes() for p in root.rglob("*") if p.is_file()}


def _main(argv: list[object]) -> int:
    return main([str(a) for a in argv])


def _refused(argv: list[object], capsys: pytest.CaptureFixture[str], *fragments: str) -> str:
    """``urplanner ARGV`` exits 2 (a message or an argparse error, no traceback) and its
    stderr holds every fragment."""
    try:
        status = _main(argv)
    except SystemExit as exc:  # argparse refuses the value at parse time
        status = exc.code
    err = capsys.readouterr().err
    assert status == 2, err
    assert "Traceback" not in err
    for fragment in fragments:
        assert fragment in err, f"{fragment!r} not in {err!r}"
    return err


def _scene_file(tmp_path: Path, data: dict[str, object], name: str = "cell.yaml") -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _default_dict() -> dict[str, object]:
    return yaml.safe_load(DEFAULT_SCENE.read_text())


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A finished 4-episode run (checkpoint at episode 4), copied by the tests that use it."""
    out = tmp_path_factory.mktemp("run") / "run"
    assert _main(["train", *RUN, "--out", str(out), "--no-progress"]) == 0
    return out


@pytest.fixture
def run_copy(trained_run: Path, tmp_path: Path) -> Path:
    out = tmp_path / "run"
    shutil.copytree(trained_run, out)
    return out


def _episodes(run: Path) -> list[int]:
    lines = (run / "metrics.jsonl").read_text().splitlines()
    return [json.loads(line)["episode"] for line in lines]


# --- data loss --------------------------------------------------------------------------


def test_existing_run_is_refused_without_resume(run_copy, capsys):
    before = _snapshot(run_copy)
    _refused(
        ["train", *RUN, "--out", run_copy, "--no-progress"],
        capsys,
        f"{run_copy}: already holds a training run (metrics.jsonl, checkpoint.pt, policy.pt); "
        "pass --resume to continue it, --overwrite to replace it, or choose another --out",
    )
    assert _snapshot(run_copy) == before


def test_overwrite_replaces_the_run_explicitly(run_copy, capsys):
    (run_copy / "metrics.corrupt.jsonl").write_text("{old\n")
    assert _main(["train", *RUN, "--episodes", "2", "--out", run_copy, "--overwrite",
                 "--no-progress"]) == 0  # fmt: skip
    assert _episodes(run_copy) == [1, 2]
    assert not (run_copy / "metrics.corrupt.jsonl").exists()


def test_resume_keeps_every_intact_row_and_sets_the_corrupt_one_aside(run_copy, capsys):
    lines = (run_copy / "metrics.jsonl").read_text().splitlines()
    assert len(lines) == 4
    torn = lines[1][: len(lines[1]) // 2]
    lines[1] = torn
    (run_copy / "metrics.jsonl").write_text("\n".join(lines) + "\n")
    assert _main(["train", *RUN, "--episodes", "5", "--out", run_copy, "--resume",
                 "--no-progress"]) == 0  # fmt: skip
    err = capsys.readouterr().err
    assert (
        f"{run_copy / 'metrics.jsonl'}: 1 unreadable line(s) (line 2) moved to "
        f"{run_copy / 'metrics.corrupt.jsonl'}"
    ) in err
    assert _episodes(run_copy) == [1, 3, 4, 5]  # rows after the torn one are kept
    assert (run_copy / "metrics.corrupt.jsonl").read_text() == torn + "\n"


@pytest.mark.parametrize(
    ("flag", "value", "expected"),
    [
        ("--zeta", "5", "env.zeta 1.0 → 5.0 (--zeta)"),
        ("--reward", "car", "env.obstacle_reward 'uoar' → 'car' (--reward)"),
        ("--seed", "3", "seed 0 → 3 (--seed)"),
        ("--max-steps", "6", "env.max_steps 5 → 6 (--max-steps)"),
    ],
)
def test_resume_refuses_other_settings_naming_them(run_copy, capsys, flag, value, expected):
    before = _snapshot(run_copy)
    _refused(
        ["train", *RUN, flag, value, "--episodes", "6", "--out", run_copy, "--resume"],
        capsys,
        f"{run_copy / 'checkpoint.pt'}: --resume with settings that differ from the "
        f"checkpoint's: {expected}. Resume with the run's settings",
    )
    assert _snapshot(run_copy) == before


def test_unreadable_checkpoint_is_a_message(run_copy, capsys):
    (run_copy / "checkpoint.pt").write_bytes(b"PK\x03\x04 not a zip")
    before = _snapshot(run_copy)
    _refused(
        ["train", *RUN, "--episodes", "5", "--out", run_copy, "--resume"],
        capsys,
        f"{run_copy / 'checkpoint.pt'}: unreadable checkpoint",
    )
    assert _snapshot(run_copy) == before


def test_resume_and_overwrite_exclude_each_other(run_copy, capsys):
    before = _snapshot(run_copy)
    _refused(["train", "--out", run_copy, "--resume", "--overwrite"], capsys, "not allowed with")
    assert _snapshot(run_copy) == before


def test_checkpoint_every_zero_is_refused_before_training(tmp_path, capsys):
    _refused(
        ["train", "--checkpoint-every", "0", "--out", tmp_path / "r"],
        capsys,
        "argument --checkpoint-every: must be >= 1, got 0",
    )
    assert not (tmp_path / "r").exists()


def _moveit_files(tmp_path: Path, pose: object = None, start: list[object] | None = None):
    pose = pose or {"position": [-1.0, -1.0, 0.5], "orientation": [0.0, 0.0, 0.0, 1.0]}
    box = {
        "id": "wall",
        "primitives": [{"type": "box", "dimensions": [0.1, 0.1, 1.0]}],
        "primitive_poses": [pose],
    }
    scene = tmp_path / "ps.yaml"
    scene.write_text(yaml.safe_dump({"world": {"collision_objects": [box]}}))
    request = tmp_path / "req.yaml"
    constraints = [{"joint_name": j, "position": q} for j, q in zip(JOINTS, Q_GOAL, strict=True)]
    request.write_text(
        yaml.safe_dump(
            {
                "start_state": {"joint_state": {"name": JOINTS, "position": start or Q_START}},
                "goal_constraints": [{"joint_constraints": constraints}],
            }
        )
    )
    return scene, request


def test_import_moveit_into_an_existing_directory(tmp_path, capsys):
    scene, request = _moveit_files(tmp_path)
    (tmp_path / "out").mkdir()
    before = _snapshot(tmp_path)
    _refused(
        ["scene", "import-moveit", scene, "--request", request, "--out", tmp_path / "out"],
        capsys,
        f"{tmp_path / 'out'}: --out is a directory; give the scene YAML file to write",
    )
    assert _snapshot(tmp_path) == before  # no *.tmp left behind
    assert _main(["scene", "import-moveit", scene, "--request", request, "--out",
                 tmp_path / "out" / "cell.yaml"]) == 0  # fmt: skip
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["cell.yaml"]


# --- silently wrong: scenes -------------------------------------------------------------


def _start_in_collision() -> dict[str, object]:
    """The default scene with a small box on the middle of the start's forearm."""
    scene = load_scene("default")
    p_start, p_end, _ = scene.robot.segment_points(scene.start_configuration)
    lengths = np.linalg.norm(p_end - p_start, axis=1)
    seg = int(np.argmax(lengths))
    centre = scene.world_T_base[:3, :3] @ (0.5 * (p_start[seg] + p_end[seg]))
    data = _default_dict()
    data["obstacles"].append(
        {"name": "intruder", "center": (centre + scene.world_T_base[:3, 3]).tolist(),
         "size": [0.02, 0.02, 0.02]}
    )  # fmt: skip
    return data


def _region_in_box() -> dict[str, object]:
    data = _default_dict()
    centre = data["target_region"]["center"]
    data["obstacles"].append({"name": "block", "center": centre, "size": [0.3, 0.3, 0.1]})
    return data


def _region_out_of_reach() -> dict[str, object]:
    data = _default_dict()
    data["target_region"]["center"] = [3.0, 0.0, 0.5]
    return data


@pytest.mark.parametrize(
    ("build", "fragments"),
    [
        (
            _start_in_collision,
            ["key 'start_configuration': in collision: link segment",
             "m inside obstacle 'intruder' expanded by a_r + a_o = 0.115 m"],
        ),
        (
            _region_in_box,
            ["key 'target_region': the planner service accepts no goal of it: of its centre, "
             "8 corners and 256 sampled goals, 265 inside an obstacle ('block': least depth"],
        ),
        (
            _region_out_of_reach,
            ["key 'target_region': the planner service accepts no goal of it",
             "265 beyond the arm's reach (nearest 2.", "reach 1.090 m)"],
        ),
    ],
    ids=["start-in-collision", "region-inside-obstacle", "region-out-of-reach"],
)  # fmt: skip
def test_scene_that_cannot_be_planned_in_is_refused(tmp_path, capsys, build, fragments):
    path = _scene_file(tmp_path, build())
    before = _snapshot(tmp_path)
    _refused(["scene", "check", path], capsys, str(path), *fragments)
    _refused(["train", "--scene", path, "--out", tmp_path / "run"], capsys, *fragments)
    assert _snapshot(tmp_path) == before


def test_region_partly_inside_an_obstacle_is_accepted(tmp_path, capsys):
    data = _default_dict()
    centre = data["target_region"]["center"]
    data["obstacles"].append(
        {"name": "shelf", "center": [centre[0] + 0.1, centre[1], centre[2]],
         "size": [0.1, 0.4, 0.1]}
    )  # fmt: skip
    assert _main(["scene", "check", _scene_file(tmp_path, data)]) == 0
    assert "refused:" in capsys.readouterr().out


def test_every_shipped_scene_passes_the_checks():
    for path in sorted((REPO / "models" / "scenes").glob("*.yaml")):
        load_scene(path)


@pytest.mark.parametrize(
    ("edit", "fragment"),
    [
        (lambda t: t + "safety_offset: 0.5\n",
         "found duplicate key 'safety_offset' (first on line 8)"),
        (lambda t: t.replace("obstacles:", "obstacle:"),
         "key 'obstacle': unknown key (did you mean 'obstacles'?)"),
        (lambda t: t.replace("size: [1.3", "sise: [1.3"),
         "key 'obstacles[0].sise': unknown key (did you mean 'size'?)"),
        (lambda t: t.replace("tolerances: {position", "tolerances: {positon"),
         "key 'tolerances.positon': unknown key (did you mean 'position'?)"),
        (lambda t: t.replace("safety_offset: 0.05", "safety_offset: " + "9" * 400),
         "key 'safety_offset': must be finite, got a 400-digit number"),
        (lambda t: t.replace("safety_offset: 0.05", "safety_offset: .nan"),
         "key 'safety_offset': must be finite"),
        (lambda t: t + "max_steps: 1000000000\n", "key 'max_steps': must be <= 100000"),
    ],
    ids=["duplicate", "obstacle", "sise", "positon", "400-digits", "nan", "max-steps"],
)  # fmt: skip
def test_scene_key_errors_name_the_key(tmp_path, capsys, edit, fragment):
    path = tmp_path / "cell.yaml"
    path.write_text(edit(DEFAULT_SCENE.read_text()))
    before = _snapshot(tmp_path)
    _refused(["scene", "check", path], capsys, f"{path}: ", fragment)
    assert _snapshot(tmp_path) == before


@pytest.mark.parametrize(
    ("content", "fragment"),
    [
        (lambda: os.urandom(64).replace(b"\x00", b"\xff") + b"\xff\xfe",
         "scene is not UTF-8 text"),
        (lambda: DEFAULT_SCENE.read_text().encode("utf-16"), "scene is not UTF-8 text (byte 0"),
        (lambda: b"name: [unclosed\n", "invalid YAML (scene)"),
        (lambda: b"!!python/object/apply:os.system ['true']\n", "invalid YAML (scene)"),
    ],
    ids=["binary", "utf-16", "invalid", "python-tag"],
)  # fmt: skip
def test_unreadable_scene_files(tmp_path, capsys, content, fragment):
    path = tmp_path / "cell.yaml"
    path.write_bytes(content())
    _refused(["scene", "check", path], capsys, f"{path}: ", fragment)


@pytest.mark.slow
def test_hundred_thousand_obstacles_validate_and_name_the_duplicate():
    data = _default_dict()
    far = [{"name": f"b{i}", "center": [5.0 + 1e-3 * i, 5.0, 0.0], "size": [1e-3] * 3}
           for i in range(100_000)]  # fmt: skip
    data["obstacles"] = far
    assert scene_from_dict(data).obstacles.count == 100_000
    data["obstacles"] = [*far, {**far[7], "center": [9.0, 9.0, 0.0]}]
    with pytest.raises(SceneError, match=r"obstacles\[100000\].name': duplicate obstacle name "
                       r"'b7' \(also obstacles\[7\]\)"):  # fmt: skip
        scene_from_dict(data)


# --- silently wrong: options ------------------------------------------------------------


@pytest.mark.parametrize(
    ("argv", "fragment"),
    [
        (["--critics", "0"], "argument --critics: must be in [1, 64], got 0"),
        (["--episodes", "0"], "argument --episodes: must be in [1, 10000000], got 0"),
        (["--stop-success", "nan"], "argument --stop-success: must be finite, got nan"),
        (["--stop-success", "1.5"], "argument --stop-success: must be in (0, 1], got 1.5"),
        (["--zeta", "nan"], "argument --zeta: must be finite, got nan"),
        (["--zeta", "inf"], "argument --zeta: must be finite, got inf"),
        (["--max-steps", "0"], "argument --max-steps: must be in [1, 100000], got 0"),
        (["--threads", "-1"], "argument --threads: must be in [0, 1024], got -1"),
        (["--seed", "-1"], "argument --seed: must be in [0, 4294967295], got -1"),
        (["--eval-goals", "0"], "argument --eval-goals: must be in [1, 100000], got 0"),
        (["--set", "bogus=1"], "--set bogus: not an AgentConfig field (actor_q, anchor, anchor_"),
        (["--set", "batch_size=0"], "--set batch_size=0: AgentConfig.memory_capacity must be"),
        (["--set", "critics=3"], "--set critics: chosen by --algo and --critics"),
        (["--call", "moving_share=NaN"], "--call moving_share=nan: must be finite"),
        (["--call", "moving_share=x"], "--call moving_share='x': expected a number"),
    ],
)
def test_train_options_are_refused_at_the_boundary(tmp_path, capsys, argv, fragment):
    _refused(["train", *argv, "--out", tmp_path / "r"], capsys, fragment)
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize(
    ("out", "fragment"),
    [
        (lambda d: d / "file", "--out exists and is not a directory"),
        (lambda d: d / "file" / "run", "cannot create the output directory:"),
    ],
)
def test_out_that_cannot_be_a_run_directory(tmp_path, capsys, out, fragment):
    (tmp_path / "file").write_text("keep me")
    target = out(tmp_path)
    _refused(["train", "--out", target], capsys, f"{target}: {fragment}")
    assert (tmp_path / "file").read_text() == "keep me"


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only directories")
def test_unwritable_out_is_a_message(tmp_path, capsys):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        _refused(["train", "--out", locked / "run"], capsys, "cannot write the output directory")
    finally:
        locked.chmod(0o700)


@pytest.mark.parametrize(
    ("argv", "fragment"),
    [
        (["--n", "0"], "argument --n: must be in [1, 100000], got 0"),
        (["--n", "1000000000"], "argument --n: must be in [1, 100000], got 1000000000"),
        (["--n", "1e9"], "argument --n: invalid int value: '1e9'"),
        (["--position-tolerance", "nan"], "--position-tolerance: must be finite, got nan"),
        (["--orientation-tolerance", "-1"], "--orientation-tolerance: must be >= 0, got -1.0"),
    ],
)
def test_eval_options_are_refused_before_any_work(capsys, argv, fragment):
    _refused(["eval", "--policy", DEFAULT_POLICY, *argv], capsys, fragment)


# --- silently wrong: policies -----------------------------------------------------------


def _policy(tmp_path: Path, change: dict[str, object]) -> Path:
    payload = torch.load(DEFAULT_POLICY, map_location="cpu", weights_only=True)
    payload.update(change)
    path = tmp_path / "policy.pt"
    torch.save(payload, path)
    return path


def test_nan_weights_are_refused(tmp_path, capsys):
    payload = torch.load(DEFAULT_POLICY, map_location="cpu", weights_only=True)
    actor = dict(payload["actor"])
    key = next(k for k in actor if k.endswith("weight"))
    actor[key] = actor[key].clone()
    actor[key][0, 0] = math.nan
    path = _policy(tmp_path, {"actor": actor})
    with pytest.raises(PolicyError, match=rf"corrupt policy: actor\.{key} has 1 non-finite"):
        load_policy(path)
    _refused(["eval", "--policy", path, "--n", "1"], capsys, "non-finite values")


def test_max_joint_step_that_the_rollout_would_not_use_is_refused(tmp_path):
    path = _policy(tmp_path, {"max_joint_step": 0.1})
    with pytest.raises(PolicyError, match=r"records max_joint_step 0\.1 rad, but its rollout in "
                       r"scene 'default' would step 0\.05 rad"):  # fmt: skip
        load_policy(path, load_scene("default"))


def test_max_joint_step_is_in_the_scene_hash():
    data = _default_dict()
    base = scene_from_dict(data).content_hash
    assert scene_from_dict({**data, "max_joint_step": 0.04}).content_hash != base


def test_policy_scene_is_a_name_never_a_path(tmp_path, capsys):
    secret = tmp_path / "secret.yaml"
    secret.write_text("SECRET-CONTENT: [\n")
    path = _policy(tmp_path, {"scene": str(secret)})
    err = _refused(
        ["eval", "--policy", path, "--n", "1"],
        capsys,
        # the name is cut at 80 characters (a path in the file can be any length)
        f"policy policy: its scene '{str(secret)[:80]}' is not a shipped scene "
        "(models/scenes); pass --scene",
    )
    assert "SECRET" not in err


# --- silently wrong: MoveIt import ------------------------------------------------------


def test_partial_pose_mapping_is_refused(tmp_path, capsys):
    pose = {"position": {"x": 0.5}, "orientation": [0.0, 0.0, 0.0, 1.0]}
    scene, request = _moveit_files(tmp_path, pose=pose)
    _refused(
        ["scene", "import-moveit", scene, "--request", request, "--out", tmp_path / "c.yaml"],
        capsys,
        f"{scene}: key 'world.collision_objects[0].primitive_poses[0].position': needs x, y, "
        "z (missing y, z)",
    )
    assert not (tmp_path / "c.yaml").exists()


@pytest.mark.parametrize(
    ("start", "fragment"),
    [
        ([*Q_START[:6], math.nan], "key 'start_state.joint_state.position': must be finite"),
        (Q_START[:6], "key 'start_state.joint_state.position': 6 positions for 7 joint names"),
        ([*Q_START[:6], "a"], "key 'start_state.joint_state.position': must be a list of num"),
    ],
    ids=["nan", "short", "string"],
)
def test_request_errors_name_the_request_file(tmp_path, capsys, start, fragment):
    scene, request = _moveit_files(tmp_path, start=start)
    _refused(
        ["scene", "import-moveit", scene, "--request", request, "--out", tmp_path / "c.yaml"],
        capsys,
        f"{request}: {fragment}",
    )
    assert not (tmp_path / "c.yaml").exists()


def test_utf16_moveit_file_is_a_message(tmp_path, capsys):
    scene, request = _moveit_files(tmp_path)
    scene.write_bytes(scene.read_text().encode("utf-16"))
    _refused(
        ["scene", "import-moveit", scene, "--out", tmp_path / "c.yaml"],
        capsys,
        f"{scene}: MoveIt YAML is not UTF-8 text",
    )


# --- bags -------------------------------------------------------------------------------


def _trajectory_bag(path: Path, count: int) -> None:
    with BagWriter(path) as bag:
        types = bag.typestore.types
        bag.add_topic("/x/planned_trajectory", "trajectory_msgs/msg/JointTrajectory")
        scene = load_scene("default")
        header = types["std_msgs/msg/Header"](
            stamp=types["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id=""
        )
        points = [
            types["trajectory_msgs/msg/JointTrajectoryPoint"](
                positions=scene.start_configuration + 0.01 * t, velocities=np.zeros(0),
                accelerations=np.zeros(0), effort=np.zeros(0),
                time_from_start=types["builtin_interfaces/msg/Duration"](
                    sec=t, nanosec=0),
            )
            for t in range(3)
        ]  # fmt: skip
        msg = types["trajectory_msgs/msg/JointTrajectory"](
            header=header, joint_names=list(scene.robot.joint_names), points=points
        )
        for i in range(count):
            bag.write_message("/x/planned_trajectory", 100 + i, msg)
            if i % 10 == 9:
                bag.checkpoint()


def test_truncated_bag_says_what_was_lost(tmp_path, capsys):
    bag = tmp_path / "bag"
    _trajectory_bag(bag, 88)
    mcap = bag / "bag.mcap"
    os.truncate(mcap, int(mcap.stat().st_size * 0.6))
    before = _snapshot(bag)
    analysis = analyze_bag(bag, load_scene("default"))
    found, listed = analysis.missing["/x/planned_trajectory"]
    assert listed == 88 and 0 < found < 88
    assert len(analysis.trajectories) == found
    (recovery,) = analysis.recovered
    assert recovery.file == mcap and recovery.dropped_bytes > 0
    assert _main(["bag", "analyze", bag, "--out", tmp_path / "a"]) == 0
    out = capsys.readouterr().out
    assert f"warning: {mcap}: recovered (not closed or cut short): kept " in out
    assert (
        f"warning: /x/planned_trajectory: {88 - found} of the 88 messages metadata.yaml lists "
        f"are missing (the bag was truncated); {found} analysed"
    ) in out
    assert _snapshot(bag) == before


def test_intact_bag_has_no_warning(tmp_path):
    _trajectory_bag(tmp_path / "bag", 12)
    analysis = analyze_bag(tmp_path / "bag", load_scene("default"))
    assert analysis.integrity_lines() == [] and len(analysis.trajectories) == 12


@pytest.mark.parametrize(
    ("content", "fragment"),
    [
        (b"\x00\x01garbage" * 100, "not an MCAP file (no MCAP magic at its start)"),
        (b"\x89MCAP0\r\n" + bytes(range(256)) * 8, "unreadable bag"),
    ],
    ids=["random", "magic-then-garbage"],
)
def test_non_mcap_bag_is_a_message(tmp_path, capsys, content, fragment):
    path = tmp_path / "x.mcap"
    path.write_bytes(content)
    _refused(["bag", "analyze", path, "--out", tmp_path / "a"], capsys, f"{path}: {fragment}")
    assert path.read_bytes() == content


# --- issue 23: inputs that hang or read without bound -----------------------------------

LIBRARY = REPO / "models" / "libraries" / "desk"
WORKCELL = REPO / "models" / "workcells" / "desk.yaml"
#: Runs ``urplanner`` once per argv list (JSON in argv[1]) and prints, as its last line, the
#: exit status and stderr of each.
_CLI_CASES = """
import contextlib, io, json, sys
from urplanner_core.cli import main
results = []
for argv in json.loads(sys.argv[1]):
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        try:
            status = main(argv)
        except SystemExit as exc:
            status = exc.code
    results.append({"status": status, "err": err.getvalue()})
print("\\n" + json.dumps(results))
"""


def _listing(root: Path) -> list[str]:
    """Every path under ``root``, FIFOs included (:func:`_snapshot` reads only files)."""
    return sorted(str(p.relative_to(root)) for p in root.rglob("*"))


def _sparse(path: Path, size: int) -> Path:
    """A file of ``size`` bytes that uses no disk."""
    path.touch()
    os.truncate(path, size)
    return path


@pytest.mark.slow
def test_fifo_inputs_are_refused_instead_of_blocking(tmp_path):
    """Every kind of input given as a FIFO: exit 2 with the reason, in a subprocess with a
    timeout so that a read that blocks fails the test instead of hanging it."""
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    for name in ("arm.urdf", "spec.yaml"):
        os.mkfifo(tmp_path / name)
    robot_scenes = {}
    for robot in ("arm.urdf", "spec.yaml"):
        data = _default_dict()
        data["robot"] = robot
        robot_scenes[robot] = _scene_file(tmp_path, data, f"with_{robot.replace('.', '_')}.yaml")
    library_fifo_policy = tmp_path / "lib_policy"
    shutil.copytree(LIBRARY, library_fifo_policy)
    (library_fifo_policy / "desk_region2.pt").unlink()
    os.mkfifo(library_fifo_policy / "desk_region2.pt")
    library_fifo_scene = tmp_path / "lib_scene"
    shutil.copytree(LIBRARY, library_fifo_scene)
    (library_fifo_scene / "desk_region1.yaml").unlink()
    os.mkfifo(library_fifo_scene / "desk_region1.yaml")
    library_fifo_manifest = tmp_path / "lib_manifest"
    library_fifo_manifest.mkdir()
    os.mkfifo(library_fifo_manifest / "library.yaml")
    run = tmp_path / "run"
    run.mkdir()
    os.mkfifo(run / "checkpoint.pt")
    bag = tmp_path / "bag"
    bag.mkdir()
    os.mkfifo(bag / "metadata.yaml")
    cases = [
        (["scene", "check", fifo], f"{fifo}: scene is not a regular file (a FIFO)"),
        (["train", "--scene", fifo, "--out", tmp_path / "r"], f"{fifo}: scene is not a regular"),
        (["eval", "--policy", fifo], f"{fifo}: policy file is not a regular file (a FIFO)"),
        (["scene", "check", robot_scenes["arm.urdf"]], "arm.urdf: URDF is not a regular file"),
        (["scene", "check", robot_scenes["spec.yaml"]], "spec.yaml: robot spec is not a regular"),
        # The library's own path rules refuse an entry file that is not a regular file
        # (library.py, "no such file in the library folder"); either way, never a hang.
        (["library", "list", library_fifo_policy], "entries[1] (desk_region2): 'policy' "),
        (["library", "check", library_fifo_scene], "entries[0] (desk_region1): 'scene' "),
        (["library", "list", library_fifo_manifest],
         "library.yaml: library manifest is not a regular file (a FIFO)"),
        (["library", "build", fifo, "--out", tmp_path / "lib"],
         f"{fifo}: workcell file is not a regular file (a FIFO)"),
        (["scene", "import-moveit", fifo, "--out", tmp_path / "c.yaml"],
         f"{fifo}: MoveIt YAML is not a regular file (a FIFO)"),
        (["train", *RUN, "--out", run, "--resume"],
         "checkpoint.pt: training checkpoint is not a regular file (a FIFO)"),
        (["bag", "analyze", bag, "--out", tmp_path / "a"],
         "metadata.yaml: rosbag2 metadata is not a regular file (a FIFO)"),
        (["bag", "analyze", fifo, "--out", tmp_path / "a"],
         f"{fifo}: bag storage file is not a regular file (a FIFO)"),
        (["ed2", "train", "--demos", fifo, "--out", tmp_path / "m.pt"],
         f"{fifo}: demonstrations file is not a regular file (a FIFO)"),
    ]  # fmt: skip
    before = (_listing(tmp_path), _snapshot(tmp_path))
    proc = subprocess.run(
        [sys.executable, "-c", _CLI_CASES, json.dumps([[str(a) for a in c] for c, _ in cases])],
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert proc.returncode == 0, proc.stderr
    results = json.loads(proc.stdout.strip().splitlines()[-1])
    for (argv, fragment), result in zip(cases, results, strict=True):
        assert result["status"] == 2, (argv, result["err"])
        assert fragment in result["err"] and "Traceback" not in result["err"], (argv, result)
    assert (_listing(tmp_path), _snapshot(tmp_path)) == before


@pytest.mark.parametrize(
    ("argv", "fragment"),
    [
        (["scene", "check", "/dev/zero"],
         "/dev/zero: scene is not a regular file (a character device)"),
        (["train", "--scene", "/dev/zero", "--out", "{tmp}/r"], "/dev/zero: scene is not a"),
        (["scene", "import-moveit", "/dev/zero", "--out", "{tmp}/c.yaml"],
         "/dev/zero: MoveIt YAML is not a regular file (a character device)"),
        (["library", "build", "/dev/zero", "--out", "{tmp}/lib"],
         "/dev/zero: workcell file is not a regular file (a character device)"),
        (["eval", "--policy", "/dev/zero"], "/dev/zero: policy file is not a regular file"),
        (["bag", "analyze", "/dev/zero", "--out", "{tmp}/a"],
         "/dev/zero: bag storage file is not a regular file (a character device)"),
        (["ed2", "train", "--demos", "/dev/zero", "--out", "{tmp}/m.pt"],
         "/dev/zero: demonstrations file is not a regular file"),
        (["ed2", "train", "--demos", "{tmp}", "--out", "{tmp}/m.pt"],
         ": demonstrations file is a directory, not a file"),
    ],
    ids=["scene", "train", "moveit", "workcell", "policy", "bag", "demos", "demos-dir"],
)  # fmt: skip
def test_devices_and_directories_are_refused(tmp_path, capsys, argv, fragment):
    _refused([a.format(tmp=tmp_path) for a in argv], capsys, fragment)
    assert _listing(tmp_path) == []


@pytest.mark.parametrize(
    ("name", "size", "argv", "fragment"),
    [
        ("cell.yaml", 65 << 20, ["scene", "check", "{file}"],
         "scene is too large: 65 MiB (68,157,440 bytes); the limit for a scene is 64 MiB"),
        ("desk.yaml", 65 << 20, ["library", "build", "{file}", "--out", "{tmp}/lib"],
         "workcell file is too large: 65 MiB"),
        ("p.pt", 513 << 20, ["eval", "--policy", "{file}"],
         "policy file is too large: 513 MiB (537,919,488 bytes); the limit for a policy file "
         "is 512 MiB"),
    ],
    ids=["scene", "workcell", "policy"],
)  # fmt: skip
def test_oversized_inputs_are_refused_unread(tmp_path, capsys, name, size, argv, fragment):
    path = _sparse(tmp_path / name, size)
    _refused([a.format(file=path, tmp=tmp_path) for a in argv], capsys, f"{path}: {fragment}")
    assert _listing(tmp_path) == [name]


@pytest.mark.parametrize("command", ["list", "check"])
def test_binary_library_manifest_is_a_message(tmp_path, capsys, command):
    library = tmp_path / "lib"
    shutil.copytree(LIBRARY, library)
    (library / "library.yaml").write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe" * 8)
    before = _snapshot(library)
    manifest = library / "library.yaml"
    _refused(["library", command, library], capsys,
             f"{manifest}: library manifest is not UTF-8 text (byte 0")  # fmt: skip
    assert _snapshot(library) == before


def _workcell(tmp_path: Path, train: list[object] | str) -> Path:
    data = yaml.safe_load(WORKCELL.read_text())
    data["scene"] = str(WORKCELL.parent / data["scene"])
    data["train"] = train
    path = tmp_path / "cell.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.mark.parametrize(
    ("content", "fragment"),
    [
        (lambda t: b"\x00\xff\xfe" + os.urandom(32), "workcell file is not UTF-8 text"),
        (lambda t: _workcell(t, ["--episodes", "abc"]).read_bytes(),
         "key 'train': argument --episodes: invalid int value: 'abc'"),
        (lambda t: _workcell(t, ["--episodes", "0"]).read_bytes(),
         "key 'train': argument --episodes: must be in [1, 10000000], got 0"),
        (lambda t: _workcell(t, ["--bogus"]).read_bytes(),
         "key 'train': unrecognized arguments: --bogus"),
        (lambda t: _workcell(t, "a-recipe").read_bytes(),
         "key 'train' must be a list of urplanner train options or one of sub-policy"),
        (lambda t: _workcell(t, ["--set", "batch_size=0"]).read_bytes(),
         "key 'train': --set batch_size=0: AgentConfig.memory_capacity must be"),
        (lambda t: _workcell(t, ["--out", "elsewhere"]).read_bytes(),
         "key 'train': --out is set by the job itself, not a training option"),
        (lambda t: _workcell(t, ["--ou", "elsewhere"]).read_bytes(),
         "key 'train': --out, --scene, --resume and --overwrite are set by the job itself"),
    ],
    ids=["binary", "abc", "zero", "unknown", "preset", "set", "out", "abbreviated-out"],
)  # fmt: skip
def test_workcell_is_refused_before_any_training(tmp_path, capsys, content, fragment):
    path = tmp_path / "cell.yaml"
    path.write_bytes(content(tmp_path))
    _refused(["library", "build", path, "--out", tmp_path / "lib"], capsys, f"{path}: ", fragment)
    assert not (tmp_path / "lib").exists()


def test_workcell_train_options_that_train_accepts_pass(tmp_path):
    from urplanner_core.library.build import load_workcell

    assert load_workcell(WORKCELL).train[:2] == ("--critics", "1")
    cell = load_workcell(_workcell(tmp_path, ["--episodes", 3, "--zeta", 5.0]))
    assert cell.train == ("--episodes", "3", "--zeta", "5.0")


def test_the_sub_policy_recipe_is_named_once(tmp_path):
    """The desk workcell, auto-train and the transfer bench train with the one recipe; its
    options are the strings the job identities of built libraries hash."""
    from urplanner_core.library.auto_train import DEFAULT_TRAIN_ARGS
    from urplanner_core.library.build import load_workcell
    from urplanner_core.training.recipe import SUB_POLICY, TrainRecipe

    spelled = ("--critics", "1", "--zeta", "5", "--episodes", "300", "--eval-every", "50",
               "--eval-goals", "15", "--threads", "1")  # fmt: skip
    assert SUB_POLICY.args() == spelled == DEFAULT_TRAIN_ARGS
    assert load_workcell(WORKCELL).train == spelled  # "train: sub-policy"
    assert load_workcell(_workcell(tmp_path, "sub-policy")).train == spelled
    assert TrainRecipe(zeta=2.5, threads=None).args()[2:4] == ("--zeta", "2.5")
    assert "--threads" not in TrainRecipe(threads=None).args()
    with pytest.raises(ValueError, match="episodes"):
        TrainRecipe(episodes=0)


@pytest.mark.parametrize(
    ("out", "fragment"),
    [
        (lambda d: d / "file", "file: --out exists and is not a directory"),
        (lambda d: Path("/dev/null"), "/dev/null: --out exists and is not a directory"),
        (lambda d: d / "file" / "lib", "cannot create the library folder: "),
    ],
    ids=["file", "dev-null", "under-a-file"],
)
def test_library_build_out_that_cannot_be_a_folder(tmp_path, capsys, out, fragment):
    (tmp_path / "file").write_text("keep me")
    _refused(["library", "build", WORKCELL, "--out", out(tmp_path)], capsys, fragment)
    assert _listing(tmp_path) == ["file"] and (tmp_path / "file").read_text() == "keep me"


def test_bench_library_without_a_library_is_a_message(tmp_path, capsys):
    _refused(["bench", "library", WORKCELL, "--library", tmp_path], capsys,
             f"{tmp_path}: no library.yaml: not a policy library")  # fmt: skip


@pytest.mark.parametrize(
    ("argv", "fragment"),
    [
        (["demo", "--waypoints", "3000000"], "argument --waypoints: must be in [2, 10000], got"),
        (["demo", "--waypoints", "0"], "argument --waypoints: must be in [2, 10000], got 0"),
        (["demo", "--waypoints", "-5"], "argument --waypoints: must be in [2, 10000], got -5"),
        (["demo", "--seed", "-1"], "argument --seed: must be in [0, 4294967295], got -1"),
        (["ed2", "demos", "--k", "0", "--out", "x.npz"],
         "argument --k: must be in [1, 10000], got 0"),
        (["ed2", "train", "--demos", "x", "--out", "x.pt", "--ed2-steps", "0"],
         "argument --ed2-steps: must be in [1, 10000000], got 0"),
        (["ed2", "sample", "--model", "m", "--out", "o", "--n", "0"],
         "argument --n: must be in [1, 1000000], got 0"),
        (["bench", "planners", "--trials", "0"], "argument --trials: must be in [1, 10000]"),
        (["bench", "planners", "--time-limit", "inf"], "argument --time-limit: must be finite"),
        (["bench", "env", "--interactions", "0"],
         "argument --interactions: must be in [1, 100000], got 0"),
        (["bench", "env", "--repeats", "0"], "argument --repeats: must be in [1, 1000], got 0"),
        (["bench", "env", "--obstacles", "4,x"], "--obstacles '4,x': expected comma-separated"),
        (["bench", "env", "--obstacles", "5"], "--obstacles: no scaling scene for [5]"),
        (["bench", "env", "--rewards", "uoar,nope"], "--rewards: unknown ['nope']"),
        (["bench", "library", WORKCELL, "--library", LIBRARY, "--goals", "0"],
         "argument --goals: must be in [1, 100000], got 0"),
    ],
)  # fmt: skip
def test_counts_are_bounded_at_the_boundary(capsys, argv, fragment):
    _refused(argv, capsys, fragment)


def test_train_on_a_full_disk_keeps_the_checkpoint_and_leaves_no_temporary(
    run_copy, capsys, monkeypatch
):
    before = (run_copy / "checkpoint.pt").read_bytes()

    def full_disk(obj: object, path: object, *args: object, **kwargs: object) -> None:
        Path(path).write_bytes(b"\x00" * 258)  # what torch.save had written when it failed
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(torch, "save", full_disk)
    _refused(
        ["train", *RUN, "--episodes", "5", "--out", run_copy, "--resume", "--no-progress"],
        capsys,
        f"{run_copy / 'checkpoint.pt'}: cannot write the training checkpoint: No space left on "
        f"device (",
        f"free on {run_copy})",
    )
    assert (run_copy / "checkpoint.pt").read_bytes() == before
    assert not [p for p in run_copy.iterdir() if p.name.endswith(".tmp")]


def test_resume_names_the_episodes_missing_from_the_metrics(run_copy, capsys):
    lines = (run_copy / "metrics.jsonl").read_text().splitlines()
    (run_copy / "metrics.jsonl").write_text("\n".join([lines[0], lines[3]]) + "\n")
    assert _main(["train", *RUN, "--episodes", "5", "--out", run_copy, "--resume",
                  "--no-progress"]) == 0  # fmt: skip
    assert (
        f"{run_copy / 'metrics.jsonl'}: no row for 2 of the checkpoint's 4 episodes (episode "
        "2, 3): they stay missing, the run continues at episode 5"
    ) in capsys.readouterr().err
    assert _episodes(run_copy) == [1, 4, 5]


def test_infinite_timeout_is_refused_in_words_that_agree():
    from urplanner_core.planning.pipeline import PlanningPipeline, PlanningRequest

    scene = load_scene("default")
    region = scene.target_region
    goal = scene.goal_in_base(region.center, region.rotation)
    response = PlanningPipeline(scene, {}).plan(
        PlanningRequest(goal, scene.start_configuration, timeout=math.inf)
    )
    assert not response.success
    assert "timeout must be a finite number >= 0 s, got inf" in response.message


# --- issue 23: bags ----------------------------------------------------------------------


def _rewrite_metadata(bag: Path, edit: object) -> None:
    meta = bag / "metadata.yaml"
    data = yaml.safe_load(meta.read_text())
    edit(data["rosbag2_bagfile_information"])
    meta.write_text(yaml.safe_dump(data))


def _topic_entry(info: dict[str, object]) -> dict[str, object]:
    return info["topics_with_message_count"][0]


def test_bag_metadata_that_lists_more_messages_is_a_warning(tmp_path, capsys):
    _trajectory_bag(tmp_path / "bag", 3)
    _rewrite_metadata(tmp_path / "bag", lambda i: _topic_entry(i).update(message_count=999999999))
    assert _main(["bag", "analyze", tmp_path / "bag", "--out", tmp_path / "a"]) == 0
    out = capsys.readouterr().out
    assert "bag " + str(tmp_path / "bag") + ": /x/planned_trajectory (JointTrajectory, 3)" in out
    assert (
        "warning: /x/planned_trajectory: metadata.yaml lists 999999999 messages, the storage "
        "files hold 3; the 3 stored are analysed"
    ) in out
    assert "trajectories: 3, successful: 3" in out


def test_bag_metadata_that_lists_fewer_messages_is_a_warning(tmp_path):
    _trajectory_bag(tmp_path / "bag", 3)
    _rewrite_metadata(tmp_path / "bag", lambda i: _topic_entry(i).update(message_count=1))
    analysis = analyze_bag(tmp_path / "bag", load_scene("default"))
    assert analysis.integrity_lines() == [
        "/x/planned_trajectory: metadata.yaml lists 1 messages, the storage files hold 3; the "
        "3 stored are analysed"
    ]
    assert len(analysis.trajectories) == 3


@pytest.mark.parametrize("count", [-3, "3", 1.5, True])
def test_bag_metadata_with_a_count_that_is_no_count_is_refused(tmp_path, capsys, count):
    _trajectory_bag(tmp_path / "bag", 3)
    _rewrite_metadata(tmp_path / "bag", lambda i: _topic_entry(i).update(message_count=count))
    before = _snapshot(tmp_path)
    _refused(["bag", "analyze", tmp_path / "bag", "--out", tmp_path / "a"], capsys,
             f"{tmp_path / 'bag' / 'metadata.yaml'}: topics_with_message_count[0] "
             "(/x/planned_trajectory): message_count must be an integer >= 0, got "
             f"{count!r}")  # fmt: skip
    assert _snapshot(tmp_path) == before


def test_bag_metadata_with_another_type_is_a_warning_and_the_storage_type_is_used(
    tmp_path, capsys
):
    _trajectory_bag(tmp_path / "bag", 3)
    _rewrite_metadata(
        tmp_path / "bag", lambda i: _topic_entry(i)["topic_metadata"].update(type="foo/msg/Bar")
    )
    assert _main(["bag", "analyze", tmp_path / "bag", "--out", tmp_path / "a"]) == 0
    out = capsys.readouterr().out
    assert (
        "warning: /x/planned_trajectory: metadata.yaml gives the type foo/msg/Bar, the storage "
        "files trajectory_msgs/msg/JointTrajectory (the storage's type is used)"
    ) in out
    assert "trajectories: 3, successful: 3" in out


def test_planned_trajectory_topic_of_another_type_is_named(tmp_path):
    with BagWriter(tmp_path / "bag") as bag:
        bag.add_topic("/x/planned_trajectory", "geometry_msgs/msg/PoseStamped")
    analysis = analyze_bag(tmp_path / "bag", load_scene("default"))
    assert analysis.integrity_lines() == [
        "/x/planned_trajectory: a planned-trajectory topic of type "
        "geometry_msgs/msg/PoseStamped, not trajectory_msgs/msg/JointTrajectory: not analysed"
    ]


@pytest.mark.parametrize(
    ("argv", "fragment"),
    [
        (["--topic", "/nonexistent"],
         "--topic /nonexistent: no such topic in {bag}; its topics: /x/goal "
         "(geometry_msgs/msg/PoseStamped), /x/planned_trajectory "
         "(trajectory_msgs/msg/JointTrajectory)"),
        (["--topic", "/x/goal"],
         "--topic /x/goal: its type geometry_msgs/msg/PoseStamped is not "
         "trajectory_msgs/msg/JointTrajectory; the bag's trajectory_msgs/msg/JointTrajectory "
         "topics: /x/planned_trajectory"),
        (["--goal-topic", "/x/planned_trajectory"],
         "--goal-topic /x/planned_trajectory: its type trajectory_msgs/msg/JointTrajectory is "
         "not geometry_msgs/msg/PoseStamped; the bag's geometry_msgs/msg/PoseStamped topics: "
         "/x/goal"),
    ],
    ids=["missing", "not-a-trajectory", "goal-not-a-pose"],
)  # fmt: skip
def test_bag_topic_options_name_the_bags_topics(tmp_path, capsys, argv, fragment):
    bag = tmp_path / "bag"
    with BagWriter(bag) as writer:
        writer.add_topic("/x/goal", "geometry_msgs/msg/PoseStamped")
        writer.add_topic("/x/planned_trajectory", "trajectory_msgs/msg/JointTrajectory")
    before = _snapshot(tmp_path)
    _refused(["bag", "analyze", bag, *argv, "--out", tmp_path / "a"], capsys,
             fragment.format(bag=bag))  # fmt: skip
    assert _snapshot(tmp_path) == before and not (tmp_path / "a").exists()


def test_bag_out_that_is_a_file_is_refused_before_the_analysis(tmp_path, capsys, monkeypatch):
    import urplanner_core.bags.analyze as bag_analyze

    _trajectory_bag(tmp_path / "bag", 2)
    (tmp_path / "out").write_text("keep me")

    def never(*args: object, **kwargs: object) -> None:
        raise AssertionError("the bag was analysed before --out was checked")

    monkeypatch.setattr(bag_analyze, "analyze_bag", never)
    _refused(["bag", "analyze", tmp_path / "bag", "--out", tmp_path / "out"], capsys,
             f"{tmp_path / 'out'}: --out exists and is not a directory")  # fmt: skip
    assert (tmp_path / "out").read_text() == "keep me"


def test_bag_message_over_the_cap_is_reported_not_read(tmp_path, capsys, monkeypatch):
    import urplanner_core.bags.analyze as bag_analyze

    _trajectory_bag(tmp_path / "bag", 3)
    analysis = analyze_bag(tmp_path / "bag", load_scene("default"), max_message_bytes=100)
    assert analysis.trajectories == []
    (line,) = analysis.integrity_lines()
    assert line.startswith("/x/planned_trajectory: 3 message(s) not analysed: ")
    assert line.endswith(
        " B (the largest) is over the 100 B cap on one message (--max-message-mb raises it)"
    )
    uncapped = analyze_bag(tmp_path / "bag", load_scene("default"))
    assert len(uncapped.trajectories) == 3 and uncapped.integrity_lines() == []
    # The flag sets the cap (in MiB: a MiB made 100 bytes here keeps the bag small).
    monkeypatch.setattr(bag_analyze, "MIB", 100)
    assert _main(["bag", "analyze", tmp_path / "bag", "--max-message-mb", "1", "--out",
                  tmp_path / "a"]) == 0  # fmt: skip
    out = capsys.readouterr().out
    assert "warning: /x/planned_trajectory: 3 message(s) not analysed" in out
    assert "trajectories: 0, successful: 0" in out


def test_bag_max_message_flag_is_bounded(tmp_path, capsys):
    _refused(["bag", "analyze", tmp_path, "--max-message-mb", "0"], capsys,
             "argument --max-message-mb: must be in [1, 4096], got 0")  # fmt: skip


def test_topic_of_an_unknown_type_is_named_and_skipped(tmp_path, monkeypatch):
    """A type neither the bag nor the typestore defines (simulated: the reader's typestore
    loses TrainingStatus) is named, not read, and the rest is analysed."""
    from contextlib import contextmanager

    from rosbags.typesys import Stores, get_typestore

    import urplanner_core.bags.analyze as bag_analyze
    from urplanner_core.bags.types import TRAINING_STATUS

    bag = tmp_path / "bag"
    _trajectory_bag(bag, 2)
    with BagWriter(tmp_path / "status") as writer:
        writer.add_topic("/status", TRAINING_STATUS)
    shutil.copy(tmp_path / "status" / "status.mcap", bag / "status.mcap")
    real = bag_analyze.open_bag

    @contextmanager
    def without_status(*args: object, **kwargs: object):
        with real(*args, **kwargs) as reader:
            store = get_typestore(Stores.EMPTY)
            store.register(
                {k: v for k, v in reader.typestore.fielddefs.items() if k != TRAINING_STATUS}
            )
            reader.typestore = store
            yield reader

    monkeypatch.setattr(bag_analyze, "open_bag", without_status)
    shutil.rmtree(tmp_path / "status")
    (bag / "metadata.yaml").unlink()  # a bare folder of .mcap files
    analysis = analyze_bag(bag, load_scene("default"))
    assert analysis.integrity_lines() == [
        f"/status: type {TRAINING_STATUS} is unknown (defined neither in the bag nor in ROS 2 "
        "Jazzy or URPlanner's interfaces): not read"
    ]
    assert len(analysis.trajectories) == 2 and analysis.training == []
