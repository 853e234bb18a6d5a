"""Every shipped policy loads safely, matches its scene, and is documented with its metrics."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from urplanner_core.agents.policy import load_policy
from urplanner_core.robot.model import models_dir
from urplanner_core.scene.scene import load_scene

POLICIES = sorted((models_dir() / "policies").glob("*.pt"))


def test_the_default_policy_is_shipped():
    assert "default.pt" in {p.name for p in POLICIES}


@pytest.mark.parametrize(
    "scene", ["default", "scenario1_kuka", "scenario2_panda_simple", "scenario3_panda_complex"]
)
def test_every_paper_scene_has_a_policy_the_service_picks(scene):
    from urplanner_core.planning.pipeline import PlanningPipeline

    pipeline = PlanningPipeline(load_scene(scene), str(models_dir() / "policies"))
    assert pipeline.default_policy is not None
    assert load_policy(POLICIES[0].parent / f"{pipeline.default_policy}.pt").scene_name == scene


@pytest.mark.parametrize("path", POLICIES, ids=lambda p: p.stem)
def test_shipped_policy_loads_and_is_documented(path: Path):
    torch.load(path, map_location="cpu", weights_only=True)  # no pickled code
    policy = load_policy(path)
    policy.check_scene(load_scene(policy.scene_name))
    folder = path.with_suffix("")
    for name in ("summary.json", "training.png"):
        assert (folder / name).stat().st_size > 0, f"{folder / name} missing"
    if (folder / "metrics.jsonl").stat().st_size == 0:
        # A fit whose behaviour clone answered the cell trained no episode: its record is
        # the episode-0 validation and the fit's report.
        assert json.loads((folder / "validation.json").read_text())["episode"] == 0
        assert json.loads((folder / "fit.json").read_text())["status"] == "answered"
    readme = (path.parent / "README.md").read_text()
    assert f"`{path.name}`" in readme


@pytest.mark.slow
@pytest.mark.parametrize("path", POLICIES, ids=lambda p: p.stem)
def test_shipped_policy_succeeds_through_the_service(path: Path):
    """Counted as the planner service counts (fallback off, 1 mm / 0.01 rad, timed,
    exact-checked), not by its rollout, on feasible goals (a collision-free IK solution
    exists: no planner reaches the others); the full numbers are in the policies README."""
    from urplanner_core.evaluation.harness import generalization_goals
    from urplanner_core.evaluation.pipeline_eval import evaluate_pipeline
    from urplanner_core.evaluation.workcell import Feasibility

    policy = load_policy(path)
    scene = load_scene(policy.scene_name)
    feasible, rng = Feasibility(scene), np.random.default_rng(0)
    drawn = generalization_goals(scene, 16, 1000, ["seen"])["seen"]
    goals = [g for g in drawn if feasible(g.in_base(scene), rng)][:10]
    assert len(goals) == 10
    ev = evaluate_pipeline(scene, policy, goals, seed=1000)
    assert ev.pipeline_success >= 0.9, ev.reasons
    assert ev.position_errors.max() <= 1e-3 and ev.orientation_errors.max() <= 0.01
