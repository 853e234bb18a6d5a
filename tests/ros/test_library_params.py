"""planner_server's library parameters (urplanner_ros.scene_updates.live_planner): the shipped
library is served read-only (auto-training off with a warning, nothing written), a file or
a torn manifest refuses the start with the file named (nothing written), the auto-train
bounds reach the trainer, and PlannerServer.close() stops the trainer."""

from __future__ import annotations

import os
import shutil

import pytest

rclpy = pytest.importorskip("rclpy", reason="rclpy not importable: ROS 2 wheels missing")
pytest.importorskip("urplanner_msgs_py.srv", reason="source ros2_ws/install/setup.bash first")
pytest.importorskip("urplanner_ros.scene_updates", reason="urplanner_ros not built")

from rclpy.parameter import Parameter  # noqa: E402
from ros_processes import module_domain  # noqa: E402

from urplanner_core.errors import UserError  # noqa: E402
from urplanner_core.library.library import LibraryError  # noqa: E402
from urplanner_core.planning.pipeline import PipelineConfig  # noqa: E402
from urplanner_core.robot.model import models_dir  # noqa: E402
from urplanner_core.scene.scene import load_scene  # noqa: E402
from urplanner_ros.scene_updates import PARAMETERS, live_planner  # noqa: E402

DESK = models_dir() / "libraries" / "desk"
DESK_SCENE = models_dir() / "workcells" / "desk_scene.yaml"
CONFIG = PipelineConfig(retries=0)


def _values(**changes: object) -> dict[str, object]:
    return {name: p.default for name, p in PARAMETERS.items()} | changes


def _files(root):
    return {p: p.read_bytes() for p in root.rglob("*") if p.is_file()}


def test_the_shipped_library_is_served_read_only_with_a_warning():
    before = _files(DESK)
    infos: list[str] = []
    warnings: list[str] = []
    planner = live_planner(
        load_scene(DESK_SCENE), None, CONFIG, _values(library=str(DESK)), infos.append,
        warnings.append,
    )  # fmt: skip
    assert planner.library.names() == ["desk_region1", "desk_region2", "desk_region3"]
    assert planner.trainer is None
    assert len(warnings) == 1 and warnings[0].startswith("auto_train is off: the library ")
    assert "name a writable library directory" in warnings[0]
    assert _files(DESK) == before and not (DESK / "auto_runs").exists()


def test_a_file_or_a_torn_manifest_refuses_the_start(tmp_path):
    scene = load_scene(DESK_SCENE)
    manifest = DESK / "library.yaml"
    with pytest.raises(LibraryError, match="parameter 'library': .*library.yaml: is a file, not"):
        live_planner(scene, None, CONFIG, _values(library=str(manifest)), print)
    copy = tmp_path / "desk"
    shutil.copytree(DESK, copy)
    text = (copy / "library.yaml").read_text()
    (copy / "library.yaml").write_text(text[: text.index("scene_hash") + 20])
    before = _files(copy)
    with pytest.raises(LibraryError, match=f"parameter 'library': {copy}/library.yaml") as info:
        live_planner(scene, None, CONFIG, _values(library=str(copy)), print)
    assert isinstance(info.value, UserError)  # reported without a traceback
    assert _files(copy) == before and not (copy / "auto_runs").exists()


def test_the_auto_train_bounds_reach_the_trainer(tmp_path):
    values = _values(
        library=str(tmp_path / "lib"), auto_train_settle=3.5, auto_train_max_entries=2,
        auto_train_validation_goals=7, auto_train_episodes=11,
    )  # fmt: skip
    planner = live_planner(load_scene("default"), None, CONFIG, values, print)
    trainer = planner.trainer
    assert (trainer.settle_s, trainer.max_entries, trainer.validation_goals) == (3.5, 2, 7)
    assert trainer.workdir == tmp_path / "lib" / "auto_runs" and trainer.config is CONFIG
    assert trainer.train_args[trainer.train_args.index("--episodes") + 1] == "11"
    planner.close()
    assert trainer.closed
    assert not (tmp_path / "lib").exists()  # nothing written before a sub-policy is added


@pytest.mark.slow
def test_planner_server_close_stops_the_trainer(tmp_path):
    from urplanner_ros.planner_server import PlannerServer

    os.environ["ROS_DOMAIN_ID"] = str(module_domain(__name__))
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        server = PlannerServer(
            context=ctx,
            parameter_overrides=[
                Parameter("library", value=str(tmp_path / "lib")),
                Parameter("workers", value=1),
            ],
        )
        try:
            assert not server.live.trainer.closed
            server.close()
            assert server.live.trainer.closed
        finally:
            server.destroy_node()
        torn = tmp_path / "torn"
        torn.mkdir()
        (torn / "library.yaml").write_text("format: urplanner-policy-library\nversion: [\n")
        with pytest.raises(LibraryError, match=f"parameter 'library': {torn}/library.yaml"):
            PlannerServer(context=ctx, parameter_overrides=[Parameter("library", value=str(torn))])
    finally:
        ctx.try_shutdown()
