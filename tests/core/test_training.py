"""Trainer: reproducibility, resume after SIGKILL, policy files."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from urplanner_core.agents import PolicyError, load_policy
from urplanner_core.env import EnvConfig
from urplanner_core.scene import load_scene
from urplanner_core.training.trainer import TrainConfig, Trainer

TINY = {"warmup_steps": 32, "hidden": (32, 32), "batch_size": 16}
CORE = Path(__file__).resolve().parents[2] / "ros2_ws" / "src" / "urplanner_core"


def _rows(path: Path) -> list[dict]:
    rows = [json.loads(line) for line in path.read_text().splitlines()]
    for row in rows:
        row.pop("wall_time")
    return rows


def _train_args(out: Path, episodes: int) -> list[str]:
    return [
        sys.executable,
        "-m",
        "urplanner_core.cli",
        "train",
        "--algo",
        "ape2",
        "--critics",
        "2",
        "--episodes",
        str(episodes),
        "--seed",
        "3",
        "--out",
        str(out),
        "--max-steps",
        "25",
        "--checkpoint-every",
        "2",
        "--no-progress",
        *[f"--set={k}={json.dumps(v)}" for k, v in TINY.items()],
    ]


@pytest.fixture(scope="module")
def scene():
    return load_scene("default")


def _config(out: Path, episodes: int = 4, seed: int = 0) -> TrainConfig:
    return TrainConfig(
        algo="ape2",
        critics=2,
        episodes=episodes,
        seed=seed,
        out=out,
        checkpoint_every=2,
        env=EnvConfig(max_steps=20),
        agent_overrides=TINY,
    )


def test_same_seed_same_metrics(scene, tmp_path):
    a = Trainer(scene, _config(tmp_path / "a")).run(progress=False)
    b = Trainer(scene, _config(tmp_path / "b")).run(progress=False)
    c = Trainer(scene, _config(tmp_path / "c", seed=1)).run(progress=False)
    strip = lambda rows: [{k: v for k, v in r.items() if k != "wall_time"} for r in rows]  # noqa: E731
    assert strip(a) == strip(b)
    assert strip(a) != strip(c)
    out = tmp_path / "a"
    for name in ("metrics.jsonl", "checkpoint.pt", "policy.pt", "training.png", "summary.json"):
        assert (out / name).stat().st_size > 0
    assert len(_rows(out / "metrics.jsonl")) == 4
    assert set(a[0]) >= {
        "reward",
        "success",
        "steps",
        "collisions",
        "position_error",
        "orientation_error",
        "wall_time",
        "critic_loss",
        "actor_loss",
        "eta",
    }


@pytest.mark.slow
def test_resume_after_sigkill_matches_uninterrupted_run(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(CORE)}
    full = tmp_path / "full"
    subprocess.run(_train_args(full, 6), env=env, check=True, capture_output=True, timeout=300)
    killed = tmp_path / "killed"
    proc = subprocess.Popen(
        _train_args(killed, 6), env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    deadline = time.time() + 240
    while time.time() < deadline:
        metrics = killed / "metrics.jsonl"
        if (
            (killed / "checkpoint.pt").exists()
            and metrics.exists()
            and len(metrics.read_text().splitlines()) >= 3
        ):
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert len(_rows(killed / "metrics.jsonl")) < 6, "the run finished before it was killed"
    subprocess.run(
        [*_train_args(killed, 6), "--resume"],
        env=env,
        check=True,
        capture_output=True,
        timeout=300,
    )
    assert _rows(killed / "metrics.jsonl") == _rows(full / "metrics.jsonl")
    pa = torch.load(full / "policy.pt", weights_only=True)
    pb = torch.load(killed / "policy.pt", weights_only=True)
    for key in pa["actor"]:
        torch.testing.assert_close(pa["actor"][key], pb["actor"][key])


def test_policy_roundtrip_and_errors(scene, tmp_path):
    trainer = Trainer(scene, _config(tmp_path / "run", episodes=2))
    trainer.run(progress=False)
    path = tmp_path / "run" / "policy.pt"
    raw = torch.load(path, weights_only=True)  # plain containers and tensors only
    assert raw["format"] == "urplanner-policy" and raw["robot"] == "panda"
    assert raw["scene_hash"] == scene.content_hash and raw["algorithm"] == "APE2:2C"
    policy = load_policy(path, scene)
    obs = trainer.env.reset()
    np.testing.assert_allclose(policy.agent.policy(obs), trainer.agent.policy(obs), atol=1e-6)
    other = load_scene("scenario2_panda_simple")
    with pytest.raises(PolicyError, match="trained for scene 'default'"):
        load_policy(path, other)
    with pytest.raises(PolicyError, match="trained for robot 'panda'"):
        load_policy(path, load_scene("scenario1_kuka"))
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(PolicyError, match="truncated.pt"):
        load_policy(truncated)
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a policy")
    with pytest.raises(PolicyError, match="not a readable policy"):
        load_policy(garbage)
    wrong = tmp_path / "wrong.pt"
    torch.save({"format": "something-else"}, wrong)
    with pytest.raises(PolicyError, match="not a URPlanner policy"):
        load_policy(wrong)
    with pytest.raises(PolicyError, match="not found"):
        load_policy(tmp_path / "missing.pt")


def test_resume_rejects_another_scene(scene, tmp_path):
    Trainer(scene, _config(tmp_path / "run", episodes=2)).run(progress=False)
    other = Trainer(load_scene("scenario2_panda_simple"), _config(tmp_path / "run", episodes=3))
    with pytest.raises(ValueError, match="another scene"):
        other.run(resume=True, progress=False)


def test_periodic_evaluation_keeps_the_best_policy_without_changing_training(scene, tmp_path):
    from dataclasses import replace

    from urplanner_core.training.trainer import Trainer as _Trainer

    plain = Trainer(scene, _config(tmp_path / "plain")).run(progress=False)
    config = replace(_config(tmp_path / "eval"), eval_every=2, eval_goals=3)
    trainer = _Trainer(scene, config)
    scores = []
    original = trainer.evaluate_and_keep_best

    def spy() -> float:
        scores.append((trainer.episode, original()))
        return scores[-1][1]

    trainer.evaluate_and_keep_best = spy
    evaluated = trainer.run(progress=False)
    strip = lambda rows: [  # noqa: E731
        {k: v for k, v in r.items() if k not in ("wall_time", "eval_success")} for r in rows
    ]
    # Evaluation has its own generators: the training itself is the same run.
    assert strip(evaluated) == strip(plain)
    assert [episode for episode, _ in scores] == [2, 4]
    rows = _rows(tmp_path / "eval" / "metrics.jsonl")
    assert [r.get("eval_success") for r in rows] == [None, scores[0][1], None, scores[1][1]]
    best = json.loads((tmp_path / "eval" / "policy_best.json").read_text())
    # The first evaluation is kept (nothing better yet); a later one only if strictly better.
    expect = scores[1] if scores[1][1] > scores[0][1] else scores[0]
    assert (best["episode"], best["success_rate"]) == expect
    # Validation covers the call classes the run trains for, eval_goals calls each.
    assert set(best["classes"]) == {"seen", "sequence", "jittered"}
    assert all(c["queries"] == 3 for c in best["classes"].values())
    policy = load_policy(tmp_path / "eval" / "policy_best.pt", scene)
    assert policy.metadata["episodes"] == expect[0]
    assert not (tmp_path / "eval" / "policy_eval.pt.tmp").exists()
    with pytest.raises(ValueError, match="eval_every"):
        TrainConfig(eval_every=-1)


def test_validation_ties_keep_the_policy_whose_own_rollout_answers_more(
    scene, tmp_path, monkeypatch
):
    """At equal validation success the kept policy is the one the direct rollouts answered
    more calls for (no later stage: the faster plans); success still comes first, and an
    older record without the share loses a tie."""
    from urplanner_core.evaluation import workcell

    config = replace(_config(tmp_path / "t"), eval_every=2, eval_goals=2)
    trainer = Trainer(scene, config)
    trainer.out.mkdir(parents=True)
    outcome = {}
    monkeypatch.setattr(workcell, "run_class", lambda *a, **k: [])
    monkeypatch.setattr(workcell, "summarize", lambda calls: {"queries": 2.0, **outcome})
    best = trainer.out / "policy_best.json"
    kept = []
    for episode, (success, share) in enumerate(
        [(0.5, 0.5), (0.5, 1.0), (0.5, 0.5), (1.0, 0.0), (0.5, 1.0), (1.0, 0.5)]
    ):
        trainer.episode = episode
        outcome.update(learned_success=success, rollout_share=share)
        assert trainer.evaluate_and_keep_best() == success
        kept.append(json.loads(best.read_text())["episode"])
    assert kept == [0, 1, 1, 3, 3, 5]
    record = json.loads(best.read_text())
    assert (record["success_rate"], record["rollout_share"]) == (1.0, 0.5)
    del record["rollout_share"]  # a record written before the share was
    best.write_text(json.dumps(record))
    trainer.episode = 6
    outcome.update(learned_success=1.0, rollout_share=0.1)
    trainer.evaluate_and_keep_best()
    assert json.loads(best.read_text())["episode"] == 6


def test_threads_setting_is_applied_and_validated(scene, tmp_path):
    before = torch.get_num_threads()
    try:
        Trainer(scene, replace(_config(tmp_path / "t2"), threads=2))
        assert torch.get_num_threads() == 2
        Trainer(scene, replace(_config(tmp_path / "t0"), threads=0))
        assert torch.get_num_threads() == (os.cpu_count() or 1)
        Trainer(scene, _config(tmp_path / "t1"))
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(before)
    with pytest.raises(ValueError, match="threads"):
        TrainConfig(threads=-1)


def test_experiment_factory_records_the_experiment_and_its_expert_provenance(scene, tmp_path):
    from urplanner_core.agents.buffer import ReplayBuffer
    from urplanner_core.diffusion.build import ExpertSetup
    from urplanner_core.training.experiment import ExperimentConfig, build_trainer

    plain = ExperimentConfig(_config(tmp_path / "plain", episodes=1))
    build_trainer(scene, plain, progress=False).run(progress=False)
    meta = load_policy(tmp_path / "plain" / "policy.pt", scene).metadata
    assert meta["experiment"]["train"]["episodes"] == 1 and meta["experiment"]["expert"] is None
    # Expert provenance comes from the setup and the data used, not from the TrainConfig.
    trainer = build_trainer(scene, ExperimentConfig(_config(tmp_path / "x")), progress=False)
    env = trainer.env
    memory = ReplayBuffer(100, env.obs_dim, env.action_dim)
    obs = env.reset()
    for _ in range(10):
        memory.add(obs, np.zeros(env.action_dim), 0.0, obs, False)
    setup = ExpertSetup(source="rl", demos_per_area=3)
    experiment = ExperimentConfig(_config(tmp_path / "dc", episodes=1), expert=setup)
    trainer = build_trainer(
        scene, experiment, progress=False, expert_data=(memory, {"transitions": 10, "note": "x"})
    )
    assert trainer.config.expert == "rl" and trainer.config.demos_per_area == 3
    assert trainer.expert is memory
    trainer.run(progress=False)
    meta = load_policy(tmp_path / "dc" / "policy.pt", scene).metadata
    assert meta["expert"] == "rl" and meta["demos_per_area"] == 3
    assert meta["expert_transitions"] == 10 and meta["expert_note"] == "x"
    assert meta["experiment"]["expert"]["source"] == "rl"
    with pytest.raises(ValueError, match="no expert setup"):
        ExperimentConfig(replace(_config(tmp_path / "bad"), expert="ed2"))
