"""Stage order from evidence: the evidence file, the order it gives, and the pipeline's use
of it (planning.evidence, evaluation.stage_evidence)."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from urplanner_core.planning.chain import default_chain
from urplanner_core.planning.evidence import (
    MIN_SKIP,
    STOP_FLOOR,
    STOP_MARGIN,
    EvidenceError,
    Miss,
    StageEvidence,
    evidence_path,
    file_sha256,
    load_evidence,
    write_evidence,
)
from urplanner_core.planning.pipeline import PipelineConfig, PlanningPipeline, PlanningRequest
from urplanner_core.robot.model import models_dir
from urplanner_core.scene.scene import load_scene

KEYS = list(default_chain(PipelineConfig()).keys)


def _evidence(runs: dict[str, list[tuple[bool, float]]], direct: int = 5, sha: str = "s",
              scene_hash: str = "h", direct_s: float = 0.01) -> StageEvidence:
    """Evidence whose misses are the columns of ``runs`` (stage → one run per miss)."""
    n = len(next(iter(runs.values())))
    missed = tuple(Miss(direct_s, {k: runs[k][i] for k in runs}) for i in range(n))
    return StageEvidence(sha, scene_hash, direct + n, direct, missed, ("seen",), 0)


def test_the_chain_keys_are_unique_and_name_every_stage():
    assert len(set(KEYS)) == len(KEYS)
    assert KEYS[0] == "rollouts" and KEYS[-1] == "fallback"
    assert {"via", "via+nominal", "retreat 0.05", "retreat 0.1+nominal", "servo"} <= set(KEYS)


def test_order_puts_the_least_expected_time_to_an_answer_first():
    # via: 50 ms per try, answers 1 of 4; home: 10 ms, answers 2 of 4; servo answers none.
    runs = {
        "via": [(True, 0.05), (False, 0.05), (False, 0.05), (False, 0.05)],
        "home": [(True, 0.01), (True, 0.01), (False, 0.01), (False, 0.01)],
        "servo": [(False, 0.001)] * 4,
    }
    evidence = _evidence(runs)
    order, skipped = evidence.order(KEYS, fallback=False)
    assert order[0] == "rollouts" and order[-1] == "fallback"
    assert order[1:3] == ["home", "via"]
    assert sorted(order) == sorted(KEYS) and skipped == []
    # Then the unmeasured stages in the chain's order, and last the one that never answered.
    rest = [k for k in KEYS if k not in ("rollouts", "fallback", "home", "via", "servo")]
    assert order[3:-1] == [*rest, "servo"]
    # Too few misses to skip the one that never answered: with the fallback on it runs.
    assert evidence.order(KEYS, fallback=True)[1] == []


def test_a_stage_that_never_answers_is_skipped_only_with_the_fallback_on():
    runs = {
        "via": [(i == 0, 0.02) for i in range(MIN_SKIP)],
        "servo": [(False, 0.001)] * MIN_SKIP,
    }
    evidence = _evidence(runs)
    order, skipped = evidence.order(KEYS, fallback=True)
    assert skipped == ["servo"] and "servo" not in order
    order, skipped = evidence.order(KEYS, fallback=False)
    assert skipped == [] and "servo" in order and order.index("servo") > order.index("via")


def test_too_few_misses_keep_the_chain_order():
    evidence = _evidence({"via": [(True, 0.01), (True, 0.01)]})
    assert evidence.order(KEYS, fallback=True) == (KEYS, [])
    assert evidence.stop_after(KEYS) is None


def test_stop_after_is_a_margin_over_the_latest_answer_in_that_order():
    runs = {
        "home": [(True, 0.1), (False, 0.1), (False, 0.1)],
        "via": [(False, 0.2), (True, 0.2), (False, 0.2)],
    }
    evidence = _evidence(runs, direct_s=0.05)
    order, _ = evidence.order(KEYS, fallback=True)
    assert order[1:3] == ["home", "via"]
    # The second miss: direct 0.05 + home 0.1 + via 0.2; the third is never answered.
    assert evidence.answered_by(order) == pytest.approx(0.35)
    assert evidence.stop_after(order) == pytest.approx(STOP_MARGIN * 0.35)
    quick = _evidence({"home": [(True, 0.001)] * 3}, direct_s=0.001)
    assert quick.stop_after(KEYS) == STOP_FLOOR
    never = _evidence({"home": [(False, 0.01)] * 3})
    assert never.stop_after(KEYS) is None


def test_the_file_round_trips_and_refuses_what_is_malformed(tmp_path):
    evidence = _evidence({"via": [(True, 0.01), (False, 0.02), (True, 0.03)]})
    path = write_evidence(tmp_path / "p" / "stages.json", evidence)
    again = StageEvidence.from_dict(json.loads(path.read_text()))
    assert again == evidence
    good = evidence.to_dict()
    cases = {
        "not a stage evidence file": {**good, "format": "other"},
        "'direct'": {**good, "direct": good["calls"] + 1},
        "'missed'": {**good, "missed": good["missed"][:1]},
        "stages.via must be": {
            **good, "missed": [{"direct_s": 0.1, "stages": {"via": [1, 0.1]}}] * 3
        },
        "direct_s must be finite": {**good, "missed": [{"direct_s": -1.0, "stages": {}}] * 3},
        "'calls' must be an integer": {**good, "calls": "7"},
    }
    for expected, data in cases.items():
        with pytest.raises(EvidenceError, match="stages.json") as info:
            StageEvidence.from_dict(data)
        assert expected in str(info.value), (expected, str(info.value))


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    """The shipped default policy in a folder of its own (its evidence is written there)."""
    folder = tmp_path_factory.mktemp("policies")
    shutil.copyfile(models_dir() / "policies" / "default.pt", folder / "default.pt")
    return folder


def test_load_evidence_says_why_it_is_not_used(library):
    scene = load_scene("default")
    policy = library / "default.pt"
    target = evidence_path(policy)
    assert target == library / "default" / "stages.json"
    target.unlink(missing_ok=True)
    assert load_evidence(policy, scene.content_hash)[0] is None
    runs = {"via": [(True, 0.01)] * 3}
    write_evidence(target, _evidence(runs, sha="0" * 64, scene_hash=scene.content_hash))
    evidence, note = load_evidence(policy, scene.content_hash)
    assert evidence is None and "another policy file" in note
    write_evidence(target, _evidence(runs, sha=file_sha256(policy), scene_hash="x"))
    assert "another version of the scene" in load_evidence(policy, scene.content_hash)[1]
    target.write_text("{not json")
    evidence, note = load_evidence(policy, scene.content_hash)
    assert evidence is None and "not JSON" in note
    # A pipeline with a broken evidence file still loads, in the chain's order.
    pipeline = PlanningPipeline(scene, library, PipelineConfig(fallback=False))
    assert "default" in pipeline.evidence_notes
    assert pipeline.stages_for("default") == pipeline.chain.stages
    target.unlink()


def test_the_pipeline_runs_the_stages_in_the_evidence_order(library):
    scene = load_scene("default")
    policy = library / "default.pt"
    runs = {
        "retreat 0.1": [(True, 0.01)] * MIN_SKIP,
        "servo": [(False, 0.001)] * MIN_SKIP,
    }
    evidence = _evidence(runs, sha=file_sha256(policy), scene_hash=scene.content_hash)
    write_evidence(evidence_path(policy), evidence)
    try:
        on = PlanningPipeline(scene, library, PipelineConfig(fallback=True))
        keys = [getattr(s, "key", s.name) for s in on.stages_for("default")]
        assert keys[:2] == ["rollouts", "retreat 0.1"] and "servo" not in keys
        assert keys[-1] == "fallback"
        assert on._ordered("default", False)[1] == STOP_FLOOR  # 3 x 0.02 s is below it
        # A joint goal and stage_order off keep the chain's order.
        assert on.stages_for("default", joint_goal=True) == on.chain.stages
        plain = PlanningPipeline(scene, library, PipelineConfig(stage_order=False))
        assert plain.stages_for("default") == plain.chain.stages
        # Fallback off: every stage runs, the one that never answered last.
        off = PlanningPipeline(scene, library, PipelineConfig(fallback=False))
        keys = [getattr(s, "key", s.name) for s in off.stages_for("default")]
        assert keys[1] == "retreat 0.1" and keys[-2:] == ["servo", "fallback"]
        assert off._ordered("default", False)[1] is None
        # A request is still answered and verified.
        region = scene.target_region
        goal = scene.goal_in_base(region.center, region.rotation)
        response = on.plan(PlanningRequest(goal, scene.start_configuration),
                           np.random.default_rng(0))
        assert response.success, response.message
    finally:
        evidence_path(policy).unlink()


def test_measure_stages_writes_evidence_the_pipeline_then_uses(library):
    from urplanner_core.evaluation.stage_evidence import measure_and_store

    scene = load_scene("default")
    evidence, target, text = measure_and_store(scene, library, n=2, classes=("seen",))
    assert target == library / "default" / "stages.json"
    assert evidence.calls == 2 and evidence.policy_sha256 == file_sha256(library / "default.pt")
    assert len(evidence.missed) == evidence.misses
    assert "direct rollouts answered" in text
    pipeline = PlanningPipeline(scene, library, PipelineConfig())
    assert pipeline.evidence["default"] == evidence and not pipeline.evidence_notes
    target.unlink()
