"""``urplanner bench transfer``: the case scenes and the time-to-stable rule."""

from __future__ import annotations

import numpy as np
import pytest

from urplanner_core.bench.transfer_bench import case_scene, time_to_stable
from urplanner_core.scene.scene import load_scene


def test_case_scenes():
    base = load_scene("default")
    raised, lowered = case_scene(base, "raised"), case_scene(base, "lowered")
    dz = raised.target_region.center - base.target_region.center
    np.testing.assert_allclose(dz, [0, 0, 0.1])
    np.testing.assert_allclose(lowered.target_region.center[2], base.target_region.center[2] - 0.1)
    table = base.obstacles.names.index("table")
    wall = base.obstacles.names.index("divider")
    smaller, larger = case_scene(base, "smaller"), case_scene(base, "larger")
    np.testing.assert_allclose(
        smaller.obstacles.half_extents[table], base.obstacles.half_extents[table]
    )
    np.testing.assert_allclose(
        smaller.obstacles.half_extents[wall], 0.8 * base.obstacles.half_extents[wall]
    )
    h0, h1 = base.obstacles.half_extents[wall, 2], larger.obstacles.half_extents[wall, 2]
    assert h1 == pytest.approx(1.3 * h0)
    bottom = lambda s: s.obstacles.world_T_box[wall][2, 3] - s.obstacles.half_extents[wall, 2]  # noqa: E731
    assert bottom(larger) == pytest.approx(bottom(base))  # stretched upwards
    with pytest.raises(ValueError, match="unknown transfer case"):
        case_scene(base, "sideways")


def test_time_to_stable_needs_every_later_evaluation():
    rows = [{"episode": e, "wall_time": 2.0 * e} for e in range(1, 9)]
    for episode, success in ((2, 0.95), (4, 0.5), (6, 0.92), (8, 1.0)):
        rows[episode - 1]["eval_success"] = success
    assert time_to_stable(rows, 0.9) == {"time_s": 12.0, "episode": 6, "last_success": 1.0}
    rows[7]["eval_success"] = 0.8  # the last evaluation drops: never stable
    assert time_to_stable(rows, 0.9)["time_s"] is None



def test_time_to_stable_counts_a_stable_base_as_episode_zero(tmp_path):
    from urplanner_core.bench.transfer_bench import _base_validation

    rows = [{"episode": e, "wall_time": 2.0 * e} for e in range(1, 5)]
    rows[1]["eval_success"], rows[3]["eval_success"] = 0.95, 0.92
    assert time_to_stable(rows, 0.9, base=0.97) == {
        "time_s": 0.0, "episode": 0, "last_success": 0.92
    }
    assert time_to_stable(rows, 0.9, base=0.5)["episode"] == 2  # an unstable base is not
    rows[3]["eval_success"] = 0.6  # a later drop: the base does not count either
    assert time_to_stable(rows, 0.9, base=0.97)["time_s"] is None
    (tmp_path / "summary.json").write_text('{"init_from_validation": 0.9}')
    assert _base_validation(tmp_path) == 0.9
    (tmp_path / "summary.json").write_text("{broken")
    assert _base_validation(tmp_path) is None
    assert _base_validation(tmp_path / "missing") is None

def test_desk_layouts_fit_the_other_regions_volumes():
    from urplanner_core.bench.library_bench import random_layout
    from urplanner_core.library.build import load_workcell
    from urplanner_core.library.occupancy import uncovered
    from urplanner_core.robot.model import models_dir

    workcell = load_workcell(models_dir() / "workcells" / "desk.yaml")
    rng = np.random.default_rng(0)
    for goal_region in range(3):
        layout = random_layout(workcell, goal_region, rng, "l")
        # Covered by the goal region's sub-policy cell (the other volumes as occupancy) ...
        cell = workcell.cell(workcell.regions[goal_region])
        assert uncovered(layout.expanded_obstacles, cell.expanded_obstacles) == []
        # ... and no box stands in the goal region's own volume.
        own = workcell.regions[goal_region].name
        extra = layout.obstacles.names[workcell.scene.obstacles.count :]
        assert extra and not any(n.startswith(own) for n in extra)


def test_shipped_desk_library_retrieves_the_goal_regions_sub_policy():
    from urplanner_core.bench.library_bench import random_layout
    from urplanner_core.library.build import load_workcell
    from urplanner_core.library.library import PolicyLibrary
    from urplanner_core.robot.model import models_dir

    library = PolicyLibrary.load(models_dir() / "libraries" / "desk")
    assert library.names() == ["desk_region1", "desk_region2", "desk_region3"]
    workcell = load_workcell(models_dir() / "workcells" / "desk.yaml")
    rng = np.random.default_rng(1)
    for k, region in enumerate(workcell.regions):
        layout = random_layout(workcell, k, rng, "l")
        goal = layout.goal_in_base(layout.target_region.center, layout.target_region.rotation)
        best, judged = library.retrieve(layout, goal)
        assert best is not None and best.name == f"desk_{region.name}"
        assert sum(j.applies for j in judged) == 1


def test_bench_transfer_table_from_finished_runs(tmp_path, capsys):
    """Finished runs are not retrained; the table counts the base's episode 0, gives the
    first trained stable policy beside it, and bounds the ratio by scratch's whole time
    when scratch never got stable."""
    import json

    from urplanner_core.cli import main

    def finished(folder, evals, base=None):
        folder.mkdir(parents=True)
        rows = [{"episode": e, "wall_time": 10.0 * e} for e in range(1, 5)]
        for episode, success in evals.items():
            rows[episode - 1]["eval_success"] = success
        (folder / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
        summary = {} if base is None else {"init_from_validation": base}
        (folder / "summary.json").write_text(json.dumps(summary))
        (folder / "job.json").write_text('{"status": "done"}')

    work = tmp_path / "work"
    finished(work / "raised" / "scratch", {2: 0.5, 4: 0.6})
    finished(work / "raised" / "transfer", {2: 0.95, 4: 1.0}, base=0.97)
    out = tmp_path / "bench.md"
    assert main(["bench", "transfer", "--cases", "raised", "--episodes", "4",
                 "--eval-every", "2", "--work", str(work), "--out", str(out)]) == 0
    row = next(line for line in out.read_text().splitlines() if line.startswith("| raised"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[2] == "not stable in 4 episodes"
    assert cells[3:8] == ["0 s (0)", "< 0.00", "0.97", "20 s (2)", "< 0.50"]
    assert cells[8] == "0.60 / 1.00"
    assert "lr_actor=2e-4, anchor=0.5" in out.read_text()
