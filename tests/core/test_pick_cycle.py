"""The pick-and-place cycle of the shipped bookshelf task, in process, fallback off."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from urplanner_core.execution.pick_cycle import (
    ATTACH,
    CARTESIAN,
    DETACH,
    load_pick_task,
    run_pick_cycle,
    supports,
)
from urplanner_core.library.live import LivePlanner
from urplanner_core.planning.pipeline import PipelineConfig
from urplanner_core.scene.scene import SceneError, load_scene
from urplanner_core.verify import new_exact_clearance

TASK = Path("models/tasks/bookshelf_pick.yaml")


def test_the_bookshelf_pick_cycle_runs_through_without_the_fallback() -> None:
    task = load_pick_task(TASK)
    scene = load_scene(f"models/scenes/{task.scene}.yaml")
    assert supports(scene, "Can3") == ("shelf_bottom",)
    segments = task.segments(scene)
    assert [s.name for s in segments] == [
        "pre_grasp", "approach", "attach", "retreat", "carry", "place", "detach", "depart",
        "home",
    ]  # fmt: skip
    live = LivePlanner(scene, "models/policies", PipelineConfig(fallback=False))
    rows = run_pick_cycle(live, segments)
    assert [r.name for r in rows] == [s.name for s in segments], [r.message for r in rows]
    for row in rows:
        assert row.ok, f"{row.name}: {row.message}"
        assert not row.used_fallback
        if row.kind == CARTESIAN:
            assert row.fraction == 1.0
    # The can stands where it was put down: beside its old place, on the same board.
    final = live.scene
    assert not final.robot.attached and "Can3" in final.obstacles.names
    g0 = scene.obstacles.names.index("Can3")
    g1 = final.obstacles.names.index("Can3")
    moved = final.obstacles.world_T_box[g1][:3, 3] - scene.obstacles.world_T_box[g0][:3, 3]
    assert 0.03 < np.linalg.norm(moved) < 0.2 and abs(moved[2]) < 0.005
    assert supports(final, "Can3") == ("shelf_bottom",)
    # The attach and detach rows say what happened to the scene.
    kinds = {r.name: r for r in rows}
    assert kinds["attach"].kind == ATTACH and "attach 1 (Can3)" in kinds["attach"].message
    assert kinds["detach"].kind == DETACH and "detach 1 (Can3)" in kinds["detach"].message
    assert new_exact_clearance(final).distances(scene.start_configuration[None])[0] > 0


def test_bad_task_files_are_refused_with_the_reason(tmp_path: Path) -> None:
    bad = tmp_path / "t.yaml"
    for text, why in (
        ("- 1\n", "must be a YAML mapping"),
        ("scene: x\n", "'object' must be a non-empty string"),
        ("scene: x\nobject: y\nlift: -1\n", "'lift' must be a number >= 0"),
        ("scene: x\nobject: y\ngrasp_configuration: [a]\n", "must be numbers"),
        ("scene: x\nobject: y\nextra: 1\n", "unknown keys"),
    ):
        bad.write_text(text)
        with pytest.raises(SceneError, match=why):
            load_pick_task(bad)
    scene = load_scene("models/scenes/bookshelf_small_0001.yaml")
    task = load_pick_task(TASK)
    with pytest.raises(SceneError, match="no obstacle 'Nope'"):
        type(task)(task.scene, "Nope").segments(scene)
